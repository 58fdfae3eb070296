r"""Classical dipole diffusion profile (Jensen, Marschner, Levoy & Hanrahan 2001).

H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A practical model for
subsurface light transport", SIGGRAPH 2001 (the seed paper's ref. [2]).

Conventions (as Jensen et al. 2001 and pbrt-v3): η = n_medium / n_outside;
σs′ = σs (1 − g), σt′ = σa + σs′, α′ = σs′/σt′; ``R(r)`` (mm⁻²) is the radiant
exitance per unit area per unit power *entering* the medium for a normally
incident pencil beam on a semi-infinite medium with a smooth boundary;
``Rd = ∫ 2πr R(r) dr``. Fresnel quantities "internal" = light inside the
medium hitting the boundary (total internal reflection included).

Public functions are wrapped in ``jax.jit`` (keyword switches static) so that
eager calls are fast; inside a caller's ``jit`` they are simply inlined.

Numerics: everything is evaluated in *optical units* (ρ = r σt′, the unitless
1 − α′ = σa/σt′ formed without subtraction) and rescaled at the boundary, so
σt′ from 1e-4 to 1e4 mm⁻¹ is finite in float32; r = 0 is regular and
r → ∞ underflows to exactly 0 (values and gradients finite).
Equation → function map: ``papers/jensen2001.md``.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import promote_floats, safe_sqrt
from ..optics import fresnel_dielectric
from .profile_base import PairKernel, Profile

__all__ = [
    "fdr",
    "fdr_exact",
    "fresnel_moment",
    "A_coefficient",
    "sigma_tr",
    "z_r",
    "z_v",
    "dipole_profile",
    "dipole_optical",
    "dipole_optical_constants",
    "dipole_total",
    "albedo_from_total",
    "coefficients_from_total",
    "DipoleProfile",
]

_INV_4PI = 0.25 / np.pi
# Beyond this optical radius the profile is returned as exactly 0 (it is
# < 1e-26 σt′² there even without absorption), keeping d³ and its derivatives
# representable in float32.
RHO_MAX = 1e9


def _dt(*xs):
    return jnp.result_type(*[jnp.asarray(x) for x in xs])


# Constants derived from η must carry the precision of r and the coefficients.
_promote = promote_floats


def fdr(eta):
    r"""Internal diffuse Fresnel reflectance, Egan–Hilgeman polynomial fit.

    Jensen 2001 eq. (the $F_{dr}$ of the boundary condition):
    $F_{dr}(\eta) = -1.440/\eta^2 + 0.710/\eta + 0.668 + 0.0636\,\eta$ for
    $\eta \ge 1$; for $\eta < 1$ the companion fit
    $-0.4399 + 0.7099/\eta - 0.3319/\eta^2 + 0.0636/\eta^3$ (as in pbrt-v2
    ``Fdr``; Egan & Hilgeman, *Optical Properties of Inhomogeneous
    Materials*, 1979). Accuracy vs :func:`fdr_exact`: < 2e-3 absolute (1.6e-3 at η = 1, < 1.1e-3 above 1.1) for
    1 ≤ η ≤ 2 (tested).
    """
    eta = jnp.asarray(eta)
    hi = -1.440 / (eta * eta) + 0.710 / eta + 0.668 + 0.0636 * eta
    lo = -0.4399 + 0.7099 / eta - 0.3319 / (eta * eta) + 0.0636 / (eta * eta * eta)
    return jnp.where(eta >= 1, hi, lo)


@functools.lru_cache(maxsize=8)
def _gauss_legendre_01(n):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


@functools.partial(jax.jit, static_argnames=("k", "n_nodes"))
def fresnel_moment(eta, k, *, n_nodes=64):
    r"""Exact internal Fresnel moment $C_k(\eta) = \int_0^1 F_r(\eta,\mu)\,\mu^k\,d\mu$.

    $F_r$ is the unpolarised reflectance of light inside the medium (index η
    relative to the outside) at internal cosine μ
    (:func:`birefjax.optics.fresnel_dielectric` with n1 = η, n2 = 1).
    Below the critical cosine $\mu_c = \sqrt{1 - 1/\eta^2}$ ($F_r = 1$) the
    integral is $\mu_c^{k+1}/(k+1)$; above it the variable is changed to the
    transmitted cosine $\mu_t$ ($\mu\,d\mu = \mu_t\,d\mu_t/\eta^2$), which
    removes the square-root kink at the critical angle, and Gauss–Legendre
    with ``n_nodes`` (static) nodes is used (error < 1e-12 in float64).
    For η < 1 (no TIR) the integral is done directly in μ.
    ``k`` is a static integer ≥ 1. ``fdr_exact = 2 C_1``;
    $C_\phi = \tfrac14(1 - 2C_1)$, $C_E = \tfrac12(1 - 3C_2)$.
    """
    if int(k) < 1:
        raise ValueError("fresnel_moment: k must be an integer >= 1")
    eta = jnp.asarray(eta)
    dtype = _dt(eta) if jnp.issubdtype(eta.dtype, jnp.inexact) else jnp.zeros(()).dtype
    eta = eta.astype(dtype)
    x, w = _gauss_legendre_01(int(n_nodes))
    x = jnp.asarray(x, dtype)
    w = jnp.asarray(w, dtype)
    e = eta[..., None]
    inv_e2 = 1.0 / (e * e)
    # η ≥ 1: TIR part + transmitted-cosine quadrature over μt ∈ [0, 1].
    mu_c2 = jnp.maximum(1 - inv_e2, 0)
    mu_t = x
    mu = safe_sqrt(1 - (1 - mu_t * mu_t) * inv_e2)
    fr = fresnel_dielectric(mu, e, jnp.ones_like(e)).R
    quad_hi = jnp.sum(w * fr * mu ** (k - 1) * mu_t, axis=-1) * inv_e2[..., 0]
    tir = mu_c2[..., 0] if k == 1 else mu_c2[..., 0] * safe_sqrt(mu_c2[..., 0]) ** (k - 1)
    hi = tir / (k + 1) + quad_hi
    # η < 1: no TIR, integrate directly in μ ∈ [0, 1].
    fr_lo = fresnel_dielectric(x, e, jnp.ones_like(e)).R
    lo = jnp.sum(w * fr_lo * x**k, axis=-1)
    return jnp.where(eta >= 1, hi, lo)


@functools.partial(jax.jit, static_argnames=("n_nodes",))
def fdr_exact(eta, *, n_nodes=64):
    r"""Internal diffuse Fresnel reflectance by quadrature, $F_{dr} = 2\int_0^1 F_r\,\mu\,d\mu$.

    The reference against which :func:`fdr` is tested (see :func:`fresnel_moment`).
    """
    return 2 * fresnel_moment(eta, 1, n_nodes=n_nodes)


def A_coefficient(eta, *, exact=False):
    r"""Boundary mismatch factor $A = (1 + F_{dr})/(1 - F_{dr})$ (Jensen 2001).

    ``exact=True`` uses :func:`fdr_exact` instead of the polynomial fit.
    A = 1 at η = 1 (up to the fit error), A(1.3) ≈ 2.6.
    """
    f = fdr_exact(eta) if exact else fdr(eta)
    return (1 + f) / (1 - f)


def sigma_tr(sigma_a, sigma_s_prime):
    r"""Effective transport coefficient $\sigma_{tr} = \sqrt{3\sigma_a\sigma_t'}$, mm⁻¹."""
    return safe_sqrt(3 * sigma_a * (sigma_a + sigma_s_prime))


def z_r(sigma_a, sigma_s_prime):
    r"""Depth of the real source $z_r = 1/\sigma_t'$, mm."""
    return 1 / (sigma_a + sigma_s_prime)


def z_v(sigma_a, sigma_s_prime, eta, *, exact_fdr=False):
    r"""Height of the virtual source above the surface, $z_v = z_r + 4AD = z_r(1 + 4A/3)$, mm.

    ($D = 1/(3\sigma_t')$; the virtual source sits at $-z_v$, Jensen 2001.)
    """
    A = A_coefficient(eta, exact=exact_fdr)
    return z_r(sigma_a, sigma_s_prime) * (1 + 4 * A / 3)


def dipole_optical(rho2, mu, zv):
    r"""The dipole's two source terms in optical units, from the squared radius.

    $\hat R(\rho) = (1+\mu d_r)\frac{e^{-\mu d_r}}{d_r^3}
    + \hat z_v(1+\mu d_v)\frac{e^{-\mu d_v}}{d_v^3}$,
    $d_r = \sqrt{\rho^2 + 1}$, $d_v = \sqrt{\rho^2 + \hat z_v^2}$ (Jensen et al. 2001
    with lengths in units of $1/\sigma_t'$: $\hat z_r = 1$, $\hat z_v = 1 + 4A/3$,
    $\mu = \sigma_{tr}/\sigma_t' = \sqrt{3(1-\alpha')}$), so that
    $R_d(r) = \sigma_t'^2 \frac{\alpha'}{4\pi} \hat R(r\sigma_t')$.

    The pair kernel of the multiple-scattering gather
    (:func:`birefjax.render.gather_dipole`) and of :func:`dipole_profile`:
    two square roots, two exponentials, two divisions and no branch, so XLA
    fuses it into one vectorised loop. ``rho2 = (r σt′)²`` ≥ 0 is taken
    directly (no square root of the distance). Finite for every ρ² ≥ 0
    up to ρ ≈ 1e12 in float32 (d³ overflows beyond; :func:`dipole_profile`
    returns 0 past ρ = 1e9).
    """
    dr = jnp.sqrt(rho2 + 1)
    dv = jnp.sqrt(rho2 + zv * zv)
    return (1 + mu * dr) * jnp.exp(-mu * dr) / (dr * dr * dr) + zv * (1 + mu * dv) * jnp.exp(-mu * dv) / (dv * dv * dv)


def dipole_optical_constants(sigma_a, sigma_s_prime, eta, *, exact_fdr=False):
    r"""``(scale, sigma_t_prime, mu, zv)`` with
    $R_d(r) = \mathrm{scale}\cdot$ :func:`dipole_optical` $((r\sigma_t')^2, \mu, \hat z_v)$:
    scale = σt′² α′/(4π) (mm⁻²), μ = √(3σa/σt′), ẑ_v = 1 + 4A(η)/3.
    Broadcasts; everything a gather needs once per material (and per
    sample for a per-sample η) instead of once per pair."""
    sigma_a, sigma_s_prime, eta = _promote(sigma_a, sigma_s_prime, eta)
    st = sigma_a + sigma_s_prime
    mu = safe_sqrt(3 * (sigma_a / st))  # σtr/σt′, 1 − α′ formed without cancellation
    zv = 1 + 4 * A_coefficient(eta, exact=exact_fdr) / 3
    scale = st * st * (sigma_s_prime / st) * _INV_4PI
    return scale, st, mu, zv


@functools.partial(jax.jit, static_argnames=("exact_fdr",))
def dipole_profile(r, sigma_a, sigma_s_prime, eta, *, exact_fdr=False):
    r"""Diffuse reflectance profile $R_d(r)$ of the classical dipole, mm⁻².

    Jensen et al. 2001 (diffusion dipole with the extrapolated boundary):

    $R_d(r) = \frac{\alpha'}{4\pi}\Big[z_r(1+\sigma_{tr}d_r)\frac{e^{-\sigma_{tr}d_r}}{d_r^3}
    + z_v(1+\sigma_{tr}d_v)\frac{e^{-\sigma_{tr}d_v}}{d_v^3}\Big]$,
    $d_{r,v} = \sqrt{r^2 + z_{r,v}^2}$, $z_r = 1/\sigma_t'$, $z_v = z_r(1+4A/3)$,
    $\sigma_{tr} = \sqrt{3\sigma_a\sigma_t'}$.

    Evaluated as $\sigma_t'^2 R(\rho)$ with ρ = r σt′ (optical units).

    **Arguments:** ``r`` distance between entry and exit points, mm (≥ 0);
    ``sigma_a``, ``sigma_s_prime`` in mm⁻¹ (σt′ > 0); ``eta`` relative index;
    ``exact_fdr`` (static) uses the quadrature F_dr instead of the fit.
    **Returns:** R_d(r) in mm⁻² (per unit entering power); broadcasts.
    Finite for r = 0, underflows to 0 as r → ∞ (exactly 0 for ρ > 1e9).
    """
    r, sigma_a, sigma_s_prime, eta = _promote(r, sigma_a, sigma_s_prime, eta)
    scale, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
    rho = r * st
    far = rho > RHO_MAX
    rho = jnp.where(far, jnp.zeros_like(rho), rho)
    R = scale * dipole_optical(rho * rho, mu, zv)
    return jnp.where(far, jnp.zeros_like(R), R)


def _total_x(alpha, x, A):
    # Rd = (α′/2)(1 + e^{−4Ax/3}) e^{−x},  x = √(3(1 − α′)).
    return 0.5 * alpha * (1 + jnp.exp(-(4.0 / 3.0) * A * x)) * jnp.exp(-x)


@functools.partial(jax.jit, static_argnames=("exact_fdr",))
def dipole_total(albedo_prime, eta, *, exact_fdr=False):
    r"""Total diffuse reflectance of the dipole, $R_d = \int_0^\infty 2\pi r R_d(r)\,dr$.

    Closed form (Jensen 2001; Jensen & Buhler 2002 eq. for $R_d(\alpha')$):
    $R_d = \frac{\alpha'}{2}\left(1 + e^{-\frac43 A\sqrt{3(1-\alpha')}}\right)e^{-\sqrt{3(1-\alpha')}}$.
    Unitless, per unit entering power; 0 at α′ = 0, 1 at α′ = 1.
    """
    alpha, eta = _promote(albedo_prime, eta)
    A = A_coefficient(eta, exact=exact_fdr)
    x = safe_sqrt(3 * (1 - alpha))
    return _total_x(alpha, x, A)


def _total_of_x(x, A):
    return _total_x(1 - x * x / 3, x, A)


def _solve_x(total, A):
    """Bisection for x ∈ [0, √3] with Rd(x) = total (Rd decreasing in x)."""
    dtype = total.dtype
    n_iter = int(jnp.finfo(dtype).nmant) + 6
    lo = jnp.zeros_like(total)
    hi = jnp.full_like(total, np.sqrt(3.0))

    def body(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        above = _total_of_x(mid, A) > total  # root lies at larger x
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = jax.lax.fori_loop(0, n_iter, body, (lo, hi))
    return 0.5 * (lo + hi)


@jax.custom_jvp
def _x_from_total(total, A):
    return _solve_x(total, A)


@_x_from_total.defjvp
def _x_from_total_jvp(primals, tangents):
    total, A = primals
    dt, dA = tangents
    x = _x_from_total(total, A)
    # Implicit function theorem on Rd(x, A) = total; ∂Rd/∂x ≤ −e^{−√3}/√3 < 0.
    _, dRdx = jax.jvp(lambda xx: _total_of_x(xx, A), (x,), (jnp.ones_like(x),))
    _, dRdA = jax.jvp(lambda aa: _total_of_x(x, aa), (A,), (dA,))
    return x, (dt - dRdA) / dRdx


@functools.partial(jax.jit, static_argnames=("exact_fdr",))
def albedo_from_total(total, eta, *, exact_fdr=False):
    r"""Invert :func:`dipole_total`: the reduced albedo α′ with $R_d(\alpha') = $ ``total``.

    As pbrt-v2 ``SubsurfaceFromDiffuse`` / Jensen & Buhler 2002 do, but
    jittable and differentiable: bisection (fixed iteration count, full
    precision of the dtype) in $x = \sqrt{3(1-\alpha')}$ ∈ [0, √3], where
    $R_d$ is smooth and strictly decreasing, and gradients by the implicit
    function theorem (``jax.custom_jvp``); finite at ``total`` → 0 and → 1.
    ``total`` is clipped to [0, 1].
    """
    total, eta = _promote(total, eta)
    A = A_coefficient(eta, exact=exact_fdr)
    total, A = jnp.broadcast_arrays(total, A)
    total = jnp.clip(total, 0.0, 1.0)
    x = _x_from_total(total, A)
    return 1 - x * x / 3


@functools.partial(jax.jit, static_argnames=("exact_fdr",))
def coefficients_from_total(total, diffuse_mfp, eta, *, exact_fdr=False):
    r"""(σa, σs′) in mm⁻¹ from a total diffuse reflectance and a diffuse mean free path.

    Jensen & Buhler 2002 reparameterisation (pbrt-v2 ``SubsurfaceFromDiffuse``):
    α′ from :func:`albedo_from_total`, $\ell_d = 1/\sigma_{tr}$ ⇒
    $\sigma_t' = 1/(\ell_d\sqrt{3(1-\alpha')})$, $\sigma_s' = \alpha'\sigma_t'$,
    $\sigma_a = \sigma_t' - \sigma_s' = \sigma_t'\,x^2/3$ with $x = \sqrt{3(1-\alpha')}$.
    ``diffuse_mfp`` in mm. At total → 1 (x → 0) σt′ → ∞ (returned as inf).
    """
    total, diffuse_mfp, eta = _promote(total, diffuse_mfp, eta)
    A = A_coefficient(eta, exact=exact_fdr)
    total, A = jnp.broadcast_arrays(total, A)
    x = _x_from_total(jnp.clip(total, 0.0, 1.0), A)
    st = 1 / (diffuse_mfp * x)
    return st * x * x / 3, st * (1 - x * x / 3)


class DipoleProfile(Profile):
    r"""The classical dipole as a registered profile (``"dipole"``; final).

    Value :func:`dipole_profile` (g enters only through σs′), total
    :func:`dipole_total`. Its kernels hoist the material and per-sample
    work out of the pair loop: $R_d(r) = s\,\hat R((r\sigma_t')^2; \mu, \hat z_v)$
    with s = σt′²α′/(4π) folded into the weights, μ once per material and
    ẑ_v(η_j) as the per-sample argument (:func:`dipole_optical_constants`),
    the pair evaluating only :func:`dipole_optical` (no branch, no square
    root of the distance in the dense gather). The tree gather averages ẑ_v
    per cluster. Knob ``exact_fdr`` (static): the quadrature F_dr.
    """

    def value(self, r, sigma_a, sigma_s_prime, eta, *, g=0.0, exact_fdr=False):
        del g  # diffusion depends on g only through σs′
        return dipole_profile(r, sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)

    def total(self, sigma_a, sigma_s_prime, eta, *, g=0.0, exact_fdr=False):
        del g
        return dipole_total(sigma_s_prime / (sigma_a + sigma_s_prime), eta, exact_fdr=exact_fdr)

    def pair_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0, exact_fdr=False) -> PairKernel:
        del g
        sigma_a, sigma_s_prime, eta = _promote(sigma_a, sigma_s_prime, eta)
        scale, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
        st2 = st * st
        return PairKernel(lambda r2, zj: dipole_optical(r2 * st2, mu, zj), (zv,), scale, squared=True)

    def radial_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0, exact_fdr=False) -> PairKernel:
        del g
        sigma_a, sigma_s_prime, eta = _promote(sigma_a, sigma_s_prime, eta)
        scale, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
        return PairKernel(lambda r, zj: dipole_optical((r * st) ** 2, mu, zj), (zv,), scale)


DIPOLE = DipoleProfile("dipole", ("exact_fdr",))
