r"""Finite-slab profile pairs: front reflectance R(r) and back transmittance T(r) of a wall.

A *slab pair* is a function ``f(r, sigma_a, sigma_s_prime, eta, thickness, *,
g=0.0) -> (R, T)``: for a slab of ``thickness`` d (mm) under a normally
incident pencil beam, R is the exitance density (mm⁻², per unit power
entering, after the exit Fresnel: the convention of the semi-infinite
profiles, :mod:`.profile_base`, :mod:`.dipole`) on the lit face at lateral
distance r (mm) from the entry point, and T that on the far face at lateral
offset r. The registry (:func:`slab_profile`, :func:`slab_profile_names`,
:func:`register_slab_profile`) holds them; registering a new pair is one
line. :mod:`birefjax.scatter.tables` registers the transport-exact slab
tables as ``"mc_table"`` (:func:`birefjax.scatter.tables.mc_slab_pair`, with
its per-material pair kernel).

Built in: ``"multipole"``, the diffusion multipole of C. Donner and H. W.
Jensen, "Light diffusion in multi-layered translucent materials", ACM TOG
24(3) (SIGGRAPH 2005), §3 (the slab's R(r) and T(r)): the dipole of Jensen
et al. 2001 mirrored about both extrapolated boundaries, z = −z_b and
z = d + z_b (z_b = 2AD, D = 1/(3σt′), A of :func:`birefjax.scatter.A_coefficient`),
so that the fluence vanishes on both. Pair i (i = −N…N) has a positive
source at z_{r,i} = 2i(d + 2z_b) + z_s and a negative one at
z_{v,i} = 2i(d + 2z_b) − z_s − 2z_b, and

$R(r) = \frac{\alpha'}{4\pi}\sum_i \Big[\frac{z_{r,i}(1+\sigma_{tr}d_{r,i})e^{-\sigma_{tr}d_{r,i}}}{d_{r,i}^3}
 - \frac{z_{v,i}(1+\sigma_{tr}d_{v,i})e^{-\sigma_{tr}d_{v,i}}}{d_{v,i}^3}\Big]$,
$d_{\cdot,i} = \sqrt{r^2 + z_{\cdot,i}^2}$;

$T(r)$ the same with the heights measured from the far face, $z \to d - z$
(and $d_{\cdot,i} = \sqrt{r^2 + (d - z_{\cdot,i})^2}$). Pair 0 is exactly the
semi-infinite dipole (:func:`birefjax.scatter.dipole_profile`), so R → the
dipole as d → ∞. The real source sits at z_s = min(1/σt′, d) (Donner & Jensen
put it at 1/σt′; for a slab thinner than one transport length that would lie
behind the far face). Plane integrals in closed form,
∫2πr·z(1+σtr ρ)e^{−σtr ρ}/ρ³ dr = 2π sgn(z) e^{−σtr|z|}
(:func:`multipole_totals`).

Known error (measured, tests/scatter/test_slab.py, papers/thin-walls.md):
diffusion is poor within a few mean free paths of the source, so the
multipole's totals miss adding-doubling's by several per cent on plates of a
few transport lengths (most at 1 ℓ*, least for thick walls); its thick limit
is the dipole's, with the dipole's error.

Numerics: optical units (ρ = r σt′), as :mod:`.dipole`; a static image count
``n_images`` = N (default :data:`N_IMAGES`); the optical thickness is clipped
to [1e-6, 1e6] (an infinite thickness is the semi-infinite limit, finite
gradients); r = 0 is regular, including a source on the far face.
"""

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_sqrt
from ..errors import InputError
from .dipole import _promote, dipole_optical_constants
from .profile_base import PairKernel

__all__ = [
    "N_IMAGES",
    "multipole_terms",
    "multipole_slab",
    "multipole_totals",
    "slab_profile",
    "slab_profile_names",
    "register_slab_profile",
    "slab_pair_kernel",
    "slab_eta_rows",
]

# Image pairs on each side of the real pair (i = −N…N, 2N + 1 pairs). A pair i ≠ 0 is
# ~2|i|(d + 2 z_b) away, damped by e^{−2|i|(d + 2z_b)σtr}; N = 4 keeps the truncation below
# 1e-3 of R + T for σtr(d + 2z_b) ≥ 1 (tests/scatter/test_slab.py measures it).
N_IMAGES = 4
_D_MIN, _D_MAX = 1e-6, 1e6


def _optical_thickness(thickness, st):
    """σt′ d, with an infinite d mapped to the clip's upper end (finite gradients)."""
    inf = jnp.isinf(thickness)
    return jnp.where(inf, _D_MAX, jnp.where(inf, 0, thickness) * st)


def _flux(rho2, h, mu):
    """h(1 + μρ)e^{−μρ}/ρ³ with ρ² = rho2 + h² (0 where ρ = 0: the source on the exit face at r = 0)."""
    p2 = rho2 + h * h
    pos = p2 > 0
    p2s = jnp.where(pos, p2, jnp.ones_like(p2))
    p = jnp.sqrt(p2s)
    return jnp.where(pos, h * (1 + mu * p) * jnp.exp(-mu * p) / (p2s * p), jnp.zeros_like(p2))


def _image_heights(d_hat, zv, n_images):
    """Optical heights (z_{r,i}, z_{v,i}) for i = −N…N and the source depth ẑ_s (module docstring)."""
    zs = jnp.minimum(1.0, d_hat)
    zb2 = zv - 1  # 2ẑ_b = 4A/3: the dipole's ẑ_v = 1 + 2ẑ_b
    period = 2 * (d_hat + zb2)
    return [(i * period + zs, i * period - zs - zb2) for i in range(-n_images, n_images + 1)]


def multipole_terms(rho2, mu, zv, d_hat, back, *, n_images=N_IMAGES):
    r"""The multipole's optical sum for one exit face (the pair kernel).

    $\hat S = s\sum_i [f(h_{r,i}) - f(h_{v,i})]$, $f(h) = h(1+\mu\rho)e^{-\mu\rho}/\rho^3$,
    $\rho^2 = \rho_\perp^2 + h^2$, with h the source height above the exit
    face: h = z (front, s = 1) or h = z − d̂ (back, s = −1), so that R
    (``back`` False) or T (``back`` True) = σt′²α′/(4π) Ŝ (Donner & Jensen
    2005). ``rho2`` = (r σt′)², ``mu`` = σtr/σt′, ``zv`` = 1 + 4A/3 (as
    :func:`birefjax.scatter.dipole_optical_constants`), ``d_hat`` = σt′ d
    (clipped to [1e-6, 1e6]); ``back`` a bool array (broadcasts): one sum
    per pair, whichever face. ``n_images`` static.
    """
    d_hat = jnp.clip(d_hat, _D_MIN, _D_MAX)
    exit_h = jnp.where(back, d_hat, jnp.zeros_like(d_hat))
    s = 0
    for zr, zvi in _image_heights(d_hat, zv, n_images):
        s = s + _flux(rho2, zr - exit_h, mu) - _flux(rho2, zvi - exit_h, mu)
    return jnp.where(back, -s, s)


@functools.partial(jax.jit, static_argnames=("n_images", "exact_fdr"))
def multipole_slab(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0, n_images=N_IMAGES, exact_fdr=False):
    r"""``(R, T)`` of the Donner–Jensen multipole (module docstring), mm⁻².

    ``r`` lateral distance (mm), ``thickness`` d (mm, inf: semi-infinite),
    σa, σs′ (mm⁻¹), η = n/n_outside (both faces face the same outside);
    ``g`` unused (diffusion sees it through σs′). Broadcasts.
    """
    del g
    r, sigma_a, sigma_s_prime, eta, thickness = _promote(r, sigma_a, sigma_s_prime, eta, thickness)
    scale, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
    rho2 = (r * st) ** 2
    d_hat = _optical_thickness(thickness, st)
    R = scale * multipole_terms(rho2, mu, zv, d_hat, False, n_images=n_images)
    T = scale * multipole_terms(rho2, mu, zv, d_hat, True, n_images=n_images)
    return R, T


@functools.partial(jax.jit, static_argnames=("n_images", "exact_fdr"))
def multipole_totals(sigma_a, sigma_s_prime, eta, thickness, *, n_images=N_IMAGES, exact_fdr=False):
    r"""Plane integrals ``(R_tot, T_tot)`` of :func:`multipole_slab` in closed form:
    $\frac{\alpha'}{2}\sum_i[\operatorname{sgn}(h_{r,i})e^{-\mu|h_{r,i}|} - \operatorname{sgn}(h_{v,i})e^{-\mu|h_{v,i}|}]$
    (h the heights above the exit face; T with the sign flipped)."""
    sigma_a, sigma_s_prime, eta, thickness = _promote(sigma_a, sigma_s_prime, eta, thickness)
    _, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
    alpha = sigma_s_prime / st
    d_hat = jnp.clip(_optical_thickness(thickness, st), _D_MIN, _D_MAX)
    e = lambda h: jnp.sign(h) * jnp.exp(-mu * jnp.abs(h))
    R = T = 0
    for zr, zvi in _image_heights(d_hat, zv, n_images):
        R = R + e(zr) - e(zvi)
        T = T - (e(zr - d_hat) - e(zvi - d_hat))
    return 0.5 * alpha * R, 0.5 * alpha * T


def _multipole_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0, n_images=N_IMAGES):
    """The multipole's :class:`~birefjax.scatter.PairKernel` (:func:`slab_pair_kernel`): σt′²α′/(4π) in the weights, μ per
    material, ẑ_v(η_j) per sample; the pair evaluates one face's sum."""
    del g
    sigma_a, sigma_s_prime, eta = _promote(sigma_a, sigma_s_prime, eta)
    scale, st, mu, zv = dipole_optical_constants(sigma_a, sigma_s_prime, eta)
    st2 = st * st
    fn = lambda r2, back, d, zj: multipole_terms(r2 * st2, mu, zj, _optical_thickness(d, st), back, n_images=n_images)
    return PairKernel(fn, (zv,), scale, squared=True)


def _generic_kernel(pair, sigma_a, sigma_s_prime, eta, *, g=0.0):
    """Any slab pair, pair by pair: both faces evaluated at the pair's distance, the pair's face kept."""

    def fn(r2, back, d, e):
        R, T = pair(safe_sqrt(r2), sigma_a, sigma_s_prime, e, d, g=g)
        return jnp.where(back, T, R)

    return PairKernel(fn, (eta,), None, squared=True)


_SLAB_REGISTRY: dict[str, Callable] = {"multipole": multipole_slab}
_SLAB_KERNELS: dict[str, Callable] = {"multipole": _multipole_kernel}
_SLAB_ETA_ROWS: dict[str, Callable] = {}


def register_slab_profile(name: str, fn: Callable, *, pair_kernel: Callable | None = None,
                          eta_rows: Callable | None = None) -> Callable:
    """Register slab pair ``fn(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0) -> (R, T)``
    under ``name`` (returns ``fn``; a name already taken is replaced), e.g.
    ``register_slab_profile("mc_table", mc_slab_pair, pair_kernel=slab_table_pair_kernel)``. ``pair_kernel``
    (optional): ``(σa, σs′, η, *, g) ->`` :class:`~birefjax.scatter.PairKernel` (:func:`slab_pair_kernel`) with the
    material-only work hoisted (default: ``fn`` pair by pair, both faces). ``eta_rows`` (optional, with a
    ``pair_kernel`` that takes ``eta_rows=``): host ``eta -> int``, the rows of a per-material table over an η
    grid that concrete per-sample η need (:func:`slab_eta_rows`)."""
    if not callable(fn):
        raise InputError(f"register_slab_profile: {name!r} needs a callable, got {type(fn).__name__}", key="slab_profile")
    _SLAB_REGISTRY[str(name)] = fn
    if pair_kernel is None:
        _SLAB_KERNELS.pop(str(name), None)
    else:
        _SLAB_KERNELS[str(name)] = pair_kernel
    if eta_rows is None or pair_kernel is None:
        _SLAB_ETA_ROWS.pop(str(name), None)
    else:
        _SLAB_ETA_ROWS[str(name)] = eta_rows
    return fn


def slab_eta_rows(name, eta) -> int:
    """Host: the static ``eta_rows`` of slab pair ``name``'s kernel for the
    concrete per-sample ``eta`` (0: the pair has no η table, or takes every row)."""
    slab_profile(name)
    f = _SLAB_ETA_ROWS.get(name)
    return 0 if f is None or np.ndim(eta) == 0 else int(f(eta))


def slab_profile(name) -> Callable:
    """The slab pair registered as ``name``; unknown names raise :class:`birefjax.errors.InputError`."""
    try:
        return _SLAB_REGISTRY[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown slab profile {name!r}; choose one of {', '.join(_SLAB_REGISTRY)}", key="slab_profile") from None


def slab_profile_names() -> tuple[str, ...]:
    """The registered slab pairs' names."""
    return tuple(_SLAB_REGISTRY)


def slab_pair_kernel(name, sigma_a, sigma_s_prime, eta, *, g=0.0, eta_rows: int = 0) -> PairKernel:
    r"""The wall gather's kernel of slab pair ``name`` for one material: a
    :class:`birefjax.scatter.PairKernel` whose ``fn(r2, back, d, *args)``
    gives R (``back`` False) or T (``back`` True) at squared lateral distance
    r2 (mm²) for thickness d (mm), ``args`` per sample (η's shape), the
    weights scaled by ``weight_scale``. Hoisted for ``"multipole"`` and
    ``"mc_table"`` (a per-material table), generic (:func:`slab_profile`
    pair by pair) for the others. ``eta_rows`` (static, :func:`slab_eta_rows`):
    the η rows of a per-material table, for the pairs registered with them."""
    slab_profile(name)
    hook = _SLAB_KERNELS.get(name)
    if hook is not None:
        if eta_rows and name in _SLAB_ETA_ROWS:
            return hook(sigma_a, sigma_s_prime, eta, g=g, eta_rows=int(eta_rows))
        return hook(sigma_a, sigma_s_prime, eta, g=g)
    return _generic_kernel(_SLAB_REGISTRY[name], sigma_a, sigma_s_prime, eta, g=g)
