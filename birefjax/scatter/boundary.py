r"""The birefringent diffusion boundary: per-mode relative indices and weights.

One model, used by every multiple-scattering caller of the package
(:func:`birefjax.scatter.birefringent_profile` and its BSSRDF, the renderer's
gather, the beam-spot slices and the fit models built on them). The choice
was measured against the birefringent slab Monte Carlo
(``experiments/boundary_models.py``; ``papers/birefringent-multiple-scattering.md``):
over 12 cases (seed Table II and calcite; optic axis along the normal,
tilted 45°, in the surface; 0° and 45° beams) the depolarised one-mode model
has the smallest error in the birefringent change of R_d (rms 3.4e-3; the
former beam-spot model T_o R(η_o) + T_e R(n_e/n_out): 1.24e-2).

A diffusion profile of a uniaxial medium is a weighted sum over boundary
modes k of a registered isotropic profile (:mod:`birefjax.scatter.profiles`):

$R(r) = \sum_k w_k\,R_{profile}(r;\ \sigma_a, \sigma_s', \eta_k)$,   $\sum_k w_k = 1$,

per unit power entering (the caller multiplies by the entry transmittance
$T_o + T_e$). :class:`BoundaryModes` holds $(\eta_k, w_k)$ on a last "mode"
axis. Two mixing limits (``mixing``, static):

- ``"depolarized"`` (default): scattering randomises the mode (the Monte
  Carlo's rule: o or e with probability ½ at each event), so there is one
  fluence whose boundary reflects the mode average
  $\tfrac12(F_{dr}(\eta_o) + F_{dr}(\bar\eta_e))$; to first order in Δn that
  is $F_{dr}(\eta_{mix})$, one mode with $\eta_{mix} = \tfrac12(\eta_o + \bar\eta_e)$
  and weight 1.
- ``"independent"``: polarisation-keeping scattering; two modes
  $(\eta_o, \bar\eta_e)$ with the entry shares $w_b = T_b/(T_o + T_e)$ (the
  caller's entry split, default the normal-incidence split).

$\bar\eta_e = \bar n_e/n_{outside}$ with $\bar n_e$ the cosine-weighted
hemisphere average of the e-wave phase index
(:func:`effective_extraordinary_index`). At Δn = 0 both limits give η_o
exactly.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import any_perpendicular, safe_normalize
from .profiles import profile, profile_total

__all__ = [
    "BoundaryModes",
    "boundary_modes",
    "effective_extraordinary_index",
    "internal_diffuse_reflectance",
    "mode_etas",
    "modes_profile",
    "modes_total",
    "MIXINGS",
]

MIXINGS = ("depolarized", "independent")


class BoundaryModes(NamedTuple):
    """Boundary modes of the diffusion model: ``eta`` relative indices and
    ``weight`` shares of the diffuse power (summing to 1), both ``(..., K)``
    with the mode axis last (K = 1 depolarised, 2 independent)."""

    eta: jnp.ndarray
    weight: jnp.ndarray


@functools.lru_cache(maxsize=4)
def _hemisphere_nodes(n_mu, n_phi):
    x, w = np.polynomial.legendre.leggauss(n_mu)
    mu = 0.5 * (x + 1)
    wmu = 0.5 * w
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    wphi = np.full(n_phi, 2 * np.pi / n_phi)
    M, P = np.meshgrid(mu, phi, indexing="ij")
    W = np.outer(wmu, wphi)
    return M.ravel(), P.ravel(), W.ravel()


@functools.partial(jax.jit, static_argnames=("n_mu", "n_phi"))
def effective_extraordinary_index(n_o, delta_n, optic_axis, normal, *, n_mu=12, n_phi=16):
    r"""Cosine-weighted hemisphere average of the e-wave phase index, $\bar n_e$.

    $\bar n_e = \frac1\pi\int_H n(\theta)\,\mu\,d\omega$ with
    $1/n(\theta)^2 = \cos^2\theta/n_o^2 + \sin^2\theta/n_e^2$ (Born & Wolf §15.3),
    θ the angle between the direction ω (taken as wave normal) and the optic
    axis, μ = |ω·normal|. Gauss–Legendre in μ (``n_mu``) × midpoint in φ
    (``n_phi``), both static. Equals n_o exactly when Δn = 0; lies between
    n_o and n_e. Sign of ``normal`` and of the axis irrelevant.
    """
    n_o = jnp.asarray(n_o)
    dtype = jnp.result_type(n_o, jnp.asarray(optic_axis))
    c = safe_normalize(jnp.asarray(optic_axis, dtype))
    N = safe_normalize(jnp.asarray(normal, dtype))
    t1 = any_perpendicular(N)
    t2 = jnp.cross(N, t1)
    mu, phi, w = (jnp.asarray(a, dtype) for a in _hemisphere_nodes(int(n_mu), int(n_phi)))
    sin = jnp.sqrt(jnp.maximum(1 - mu * mu, 0))
    cc = mu * jnp.dot(N, c) + sin * (jnp.cos(phi) * jnp.dot(t1, c) + jnp.sin(phi) * jnp.dot(t2, c))
    cos2 = jnp.clip(cc * cc, 0, 1)
    n_e = n_o + delta_n
    # n(θ) = n_o / sqrt(1 − x), x = (Δ/n_e²) sin²θ, Δ = Δn (n_e + n_o) in product form;
    # n(θ) − n_o = n_o x / (√(1−x) (1 + √(1−x))) is exactly 0 at Δn = 0 and
    # accurate for tiny Δn. Self-normalised weights (Σ w μ = π up to rounding).
    Delta = delta_n * (n_e + n_o)
    x = Delta / (n_e * n_e) * (1 - cos2)
    sq = jnp.sqrt(1 - x)
    excess = n_o * x / (sq * (1 + sq))
    return n_o + jnp.sum(w * mu * excess) / jnp.sum(w * mu)


def _host_frame(normal):
    """(t1, t2, N) float64: an orthonormal frame around the unit ``normal``
    (numpy; exact axes for a coordinate normal)."""
    N = np.asarray(normal, np.float64)
    N = N / np.linalg.norm(N)
    e = np.eye(3)[int(np.argmin(np.abs(N)))]
    t1 = e - np.dot(e, N) * N
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(N, t1), N


def internal_diffuse_reflectance(n_o, delta_n, optic_axis, normal_out, n_outside=1.0, *, n_nodes=48):
    r"""Diffuse internal reflectance of each mode at a crystal → isotropic face:

    $F_b = \frac1\pi\int_H \big(R_o + R_e\big)(\hat s)\,\mu\,d\omega$,   b ∈ {o, e},

    for an internal b-wave whose ray ŝ runs over the outgoing hemisphere H
    (μ = ŝ·``normal_out``, ``normal_out`` the face's outward normal), R_o and
    R_e the energy reflected into the o and e waves by the exact uniaxial
    exit solve (:func:`birefjax.optics.fresnel_exit`, TIR included). At
    Δn = 0 both equal the isotropic $F_{dr}(n_o/n_{outside})$ (Egan &
    Hilgeman; :func:`birefjax.scatter.fdr_exact`) up to the quadrature error.
    It measures what the boundary does to a diffuse o or e population — the
    quantity the two ``mixing`` limits of :func:`boundary_modes` average in
    different ways. Quadrature: Gauss–Legendre in μ × midpoint in φ,
    ``n_nodes`` each (the hemisphere nodes of
    :func:`effective_extraordinary_index`); the directions are formed in
    float64 on the host (``normal_out`` concrete). Returns ``(F_o, F_e)``."""
    from ..optics import fresnel_exit

    M, P, W = _hemisphere_nodes(int(n_nodes), int(n_nodes))
    st = np.sqrt(1 - M**2)
    t1, t2, N = _host_frame(normal_out)
    rays = jnp.asarray((st * np.cos(P))[:, None] * t1 + (st * np.sin(P))[:, None] * t2 + M[:, None] * N)
    n_out = jnp.asarray(N)
    c = jnp.asarray(optic_axis)

    def F(mode):
        ex = jax.vmap(lambda s_: fresnel_exit(s_, n_out, c, n_o, None, n_outside, mode, delta_n=delta_n))(rays)
        return jnp.sum(W * M * (ex.R_o + ex.R_e)) / np.pi

    return F("o"), F("e")


def mode_etas(n_o, delta_n, optic_axis, normal, n_outside=1.0, **kw):
    """Relative indices (η_o, η̄_e) = (n_o, n̄_e) / n_outside of the two modes at the boundary."""
    n_bar = effective_extraordinary_index(n_o, delta_n, optic_axis, normal, **kw)
    return n_o / n_outside, n_bar / n_outside


def _normal_incidence_split(n_o, delta_n, optic_axis, normal, n_outside):
    from ..optics import fresnel_split

    N = safe_normalize(jnp.asarray(normal))
    s = fresnel_split(-N, -N, optic_axis, n_outside, n_o, delta_n=delta_n)
    return s.T_o, s.T_e


def boundary_modes(n_o, delta_n, optic_axis, normal, n_outside=1.0, *, T_o=None, T_e=None, mixing="depolarized") -> BoundaryModes:
    r"""Per-mode relative indices and weights of the diffusion boundary (module docstring).

    **Arguments:** ``n_o``, ``delta_n`` (Δn = n_e − n_o), scalars;
    ``optic_axis`` (3,) and ``normal`` (3,) (either sign); ``n_outside``;
    ``T_o``, ``T_e``: the entry split of the light that feeds the diffusion
    (used by ``"independent"`` only; default the normal-incidence split of
    :func:`birefjax.optics.fresnel_split`); ``mixing`` (static):
    ``"depolarized"`` | ``"independent"``.

    **Returns:** :class:`BoundaryModes` with a mode axis of length 1
    (depolarized) or 2 (independent). Traceable (jit/vmap/grad) in every
    array argument; at Δn = 0 every η_k = n_o/n_outside.
    """
    if mixing not in MIXINGS:
        raise ValueError(f"mixing must be 'depolarized' or 'independent', got {mixing!r}")
    eta_o, eta_e = mode_etas(n_o, delta_n, optic_axis, normal, n_outside)
    if mixing == "depolarized":
        eta = 0.5 * (eta_o + eta_e)
        return BoundaryModes(eta[..., None], jnp.ones_like(eta)[..., None])
    if T_o is None or T_e is None:
        T_o, T_e = _normal_incidence_split(n_o, delta_n, optic_axis, normal, n_outside)
    tot = T_o + T_e
    w_o = T_o / tot
    return BoundaryModes(jnp.stack([eta_o, eta_e], axis=-1), jnp.stack([w_o, 1 - w_o], axis=-1))


def modes_profile(profile_fn, r, sigma_a, sigma_s_prime, modes: BoundaryModes, *, g=0.0, **knobs):
    r"""$\sum_k w_k\,f(r, \sigma_a, \sigma_s', \eta_k; g)$: a registered profile summed over the modes.

    ``profile_fn``: a registry name or a function with the registry
    signature ``f(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs)``;
    ``modes`` with a mode axis of static length K (its leading axes, if any,
    broadcast against ``r``). Returns the shape of ``r`` (broadcast).
    """
    f = profile(profile_fn) if isinstance(profile_fn, str) else profile_fn
    K = modes.eta.shape[-1]
    return sum(modes.weight[..., k] * f(r, sigma_a, sigma_s_prime, modes.eta[..., k], g=g, **knobs) for k in range(K))


def modes_total(profile_name, sigma_a, sigma_s_prime, modes: BoundaryModes, *, g=0.0, **knobs):
    r"""$\sum_k w_k\,R_d(\eta_k)$ with :func:`birefjax.scatter.profile_total` per mode."""
    K = modes.eta.shape[-1]
    return sum(modes.weight[..., k] * profile_total(profile_name, sigma_a, sigma_s_prime, modes.eta[..., k], g=g, **knobs) for k in range(K))
