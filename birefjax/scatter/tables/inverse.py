r"""Inverse of the tabulated total reflectance: albedo′ from R_d (Monte Carlo tables).

The transport-exact counterpart of :func:`birefjax.scatter.albedo_from_total`
(the dipole inversion of Jensen & Buhler 2002, pbrt-v2
``SubsurfaceFromDiffuse``): the reduced albedo α′ with

$$R_d^{\rm tab}(\alpha';\,\eta, g) = \texttt{total},$$

$R_d^{\rm tab}$ = :func:`birefjax.scatter.tables.tabulated_total` (the scaled Monte
Carlo sum $\sum_{\tilde\rho,k} P(\tilde\rho,k)\,a^k$ of Kienle & Patterson
1996, strictly increasing in α′ because every $a^k$ is). Solved by bisection
in the log domain $x = -\ln(1-\alpha')$ ∈ [0, ln 10⁴] (uniform relative
precision in 1 − α′, where $R_d$ is steepest), a fixed iteration count (full
precision of the dtype), gradients by the implicit function theorem
(``jax.custom_jvp``): $d\alpha' = (dR - \partial_\eta R_d\,d\eta -
\partial_g R_d\,dg)/\partial_{\alpha'} R_d$.
"""

import functools
import math

import jax
import jax.numpy as jnp

from ..._numerics import promote_floats
from .evaluate import tabulated_total

# Largest albedo′ the inversion returns (x = ln 10⁴); the shipped tables are
# supported to 0.999 (papers/profile-tables.md: K_max truncation beyond).
ALBEDO_PRIME_MAX = 1.0 - 1e-4
_X_MAX = -math.log1p(-ALBEDO_PRIME_MAX)


def _bisect_x(total, eta, g, part, folder):
    """x = −ln(1 − α′) ∈ [0, x_max] with R_d(α′) = total (R_d increasing in x)."""
    n_iter = int(jnp.finfo(total.dtype).nmant) + 6
    rd = lambda x: tabulated_total(-jnp.expm1(-x), eta, g=g, part=part, folder=folder)

    def body(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        below = rd(mid) < total  # root at larger x
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    zero = jnp.zeros_like(total)
    lo, hi = jax.lax.fori_loop(0, n_iter, body, (zero, jnp.full_like(total, _X_MAX)))
    # R_d is smallest at α′ = 0 (0 for the precomputed totals): a total at or below it is α′ = 0
    return jnp.where(total <= rd(zero), zero, 0.5 * (lo + hi))


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def _albedo(total, eta, g, part, folder):
    return -jnp.expm1(-_bisect_x(total, eta, g, part, folder))


@_albedo.defjvp
def _albedo_jvp(part, folder, primals, tangents):
    total, eta, g = primals
    dt, de, dg = tangents
    al = _albedo(total, eta, g, part, folder)
    rd = lambda a, e, gg: tabulated_total(a, e, g=gg, part=part, folder=folder)
    _, d_al = jax.jvp(lambda a: rd(a, eta, g), (al,), (jnp.ones_like(al),))
    _, d_eg = jax.jvp(lambda e, gg: rd(al, e, gg), (eta, g), (de, dg))
    tiny = jnp.finfo(al.dtype).tiny
    return al, (dt - d_eg) / jnp.maximum(d_al, tiny)


def albedo_from_total_tabulated(total, eta, *, g=0.0, part="total", folder=None):
    r"""Reduced albedo α′ = σs′/(σa + σs′) whose tabulated total diffuse
    reflectance (:func:`birefjax.scatter.tables.tabulated_total`, single + multiple
    for ``part="total"``, per unit entering power) equals ``total``.

    Bisection in x = −ln(1 − α′) (module docstring), implicit gradients in
    ``total``, ``eta`` and ``g``. ``total`` is clipped to
    [0, R_d(:data:`ALBEDO_PRIME_MAX`)]: a total above what the tables give at
    α′ = 1 − 10⁻⁴ returns that α′. g and η as in ``tabulated_total``
    (concrete values outside the grid raise ``InputError``). Broadcasts.
    """
    total, eta, g = promote_floats(total, eta, g)
    shape = jnp.broadcast_shapes(total.shape, eta.shape, g.shape)
    total, eta, g = (jnp.broadcast_to(x, shape) for x in (total, eta, g))
    top = tabulated_total(jnp.full(shape, ALBEDO_PRIME_MAX, total.dtype), eta, g=g, part=part, folder=folder)
    total = jnp.clip(total, 0.0, top)
    return _albedo(total, eta, g, part, folder)


def coefficients_from_total_tabulated(total, diffuse_mfp, eta, *, g=0.0, part="total", folder=None):
    r"""(σa, σs′) in mm⁻¹ from a total diffuse reflectance and a diffuse mean
    free path ℓd (mm): α′ from :func:`albedo_from_total_tabulated` (transport
    exact), σt′ from ℓd by the diffusion relation of Jensen & Buhler 2002
    (ℓd = 1/σtr, σtr = σt′ √(3(1 − α′))): σt′ = 1/(ℓd √(3(1 − α′))),
    σs′ = α′ σt′, σa = (1 − α′) σt′. A start for fits of the tabulated model
    (the far-field decay of the transport profile is close to, not exactly,
    the diffusion σtr)."""
    total, diffuse_mfp, eta, g = promote_floats(total, diffuse_mfp, eta, g)
    al = albedo_from_total_tabulated(total, eta, g=g, part=part, folder=folder)
    one_minus = 1 - al
    st = 1 / (diffuse_mfp * jnp.sqrt(3 * one_minus))
    return st * one_minus, st * al


__all__ = ["ALBEDO_PRIME_MAX", "albedo_from_total_tabulated", "coefficients_from_total_tabulated"]
