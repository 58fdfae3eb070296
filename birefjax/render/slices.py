"""Beam-spot slices: surface maps R(x, y) of a pencil beam on a flat slab.

Geometry: the medium fills z < 0 below the surface z = 0 (outward normal
+z); a pencil beam of unit power arrives at the origin along ``d``
(``d_z < 0``). It splits into a reflected part R and transmitted ordinary and
extraordinary parts T_o, T_e (``birefjax.optics.fresnel_split``), each
travelling along its ray (energy) direction: the o-ray along the Snell
direction, the e-ray along the Poynting direction ŝ_e, which walks off the
wave normal. The maps are exitances per unit incident power (mm⁻²), as the
Monte Carlo ``surface_map`` tallies them.

- Single scattering, mode k ∈ {o, e}: the exact once-scattered exitance of a
  semi-infinite medium (no internal re-reflection),

      M_k(x) = T_k ∫_0^∞ σs e^{−σt s} p(ŝ_k·ω) e^{−σt ℓ} T_out(μ) μ / ℓ² ds,

  with scattering point p = s ŝ_k, ℓ = |x − p|, ω = (x − p)/ℓ, μ = ω_z, and
  T_out = 1 − F_r(μ; n_o → n_outside) (the scattered light is unpolarised
  again and leaves through the isotropic Fresnel factor of index n_o). The
  phase function is evaluated between energy directions, because the
  scattering event redirects energy, not wave fronts. The s integral is
  done with the substitution u = 1 − e^{−σt s}:
  ∫ σs e^{−σt s} f ds = (σs/σt) ∫_0^1 f(s(u)) du, midpoint rule in u.
- Multiple scattering: a registered diffusion profile (default the classical
  dipole, Jensen et al. 2001) centred at the entry point, with the package's
  one birefringent boundary model (:func:`birefjax.scatter.boundary_modes`,
  the same as the cup's gather and ``scatter.birefringent_profile``):
  M(x) = (T_o + T_e) Σ_k w_k Rd(|x|; η_k); default depolarised, one mode
  η_mix = ½(η_o + η̄_e) at the surface normal +z (Δn = 0 gives the
  isotropic profile at η_o; papers/birefringent-multiple-scattering.md).

Which terms are traced follows :class:`~birefjax.render.RenderSettings`
(``single_e`` off ⇒ no e-ray work at all).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .settings import RenderSettings


class BeamEntry(NamedTuple):
    """The pencil beam after the surface: ray directions and energy splits."""

    ray_o: jnp.ndarray
    ray_e: jnp.ndarray | None
    T_o: jnp.ndarray
    T_e: jnp.ndarray | None
    R: jnp.ndarray


def beam_entry(d, medium, *, birefringent: bool = True, fresnel: str = "exact") -> BeamEntry:
    """Refract a unit-power pencil beam along ``d`` into the slab z < 0.

    With ``birefringent=False`` no e-ray work is traced and the whole
    transmitted power goes to the o-ray (T_o = 1 − R of the isotropic
    interface of index n_o). ``fresnel`` (static) picks the o/e split of
    ``birefjax.optics.fresnel_split``: ``"exact"`` or ``"projected"``.
    """
    from ..optics import fresnel_dielectric, refract_ordinary

    d = jnp.asarray(d)
    normal_in = jnp.zeros_like(d).at[2].set(-1.0)
    ro = refract_ordinary(d, normal_in, medium.n_outside, medium.n_o)
    if not birefringent:
        fr = fresnel_dielectric(-d[2], medium.n_outside, medium.n_o)
        return BeamEntry(ro.direction, None, 1 - fr.R, None, fr.R)
    from ..optics import fresnel_split, refract_extraordinary

    re = refract_extraordinary(d, normal_in, medium.optic_axis, medium.n_outside, medium.n_o, delta_n=medium.delta_n)
    T_o, T_e, R = fresnel_split(d, normal_in, medium.optic_axis, medium.n_outside, medium.n_o, delta_n=medium.delta_n, method=fresnel)
    return BeamEntry(ro.direction, re.ray, T_o, T_e, R)


def single_scatter_exitance(x, y, ray, medium, *, n_samples: int):
    """Once-scattered exitance at surface point (x, y, 0) per unit power
    travelling along ``ray`` from the origin (mm⁻², shape of ``medium.sigma_t``).

    Midpoint rule in u = 1 − e^{−σt s} with ``n_samples`` points (static).
    """
    from ..optics import fresnel_dielectric
    from ..scatter import hg_phase

    dtype = ray.dtype
    sigma_t = jnp.asarray(medium.sigma_t)
    u = (jnp.arange(n_samples, dtype=dtype) + 0.5) / n_samples  # (N,)
    # s per sample and channel: (N, ch) (scalar σt → (N,)).
    s = -jnp.log1p(-u[:, None] if sigma_t.ndim else -u) / sigma_t
    px = s * ray[0]
    py = s * ray[1]
    pz = s * ray[2]  # < 0
    dx, dy, dz = x - px, y - py, -pz
    l2 = dx * dx + dy * dy + dz * dz
    ell = jnp.sqrt(l2)
    mu = dz / ell
    cos_scat = (dx * ray[0] + dy * ray[1] + dz * ray[2]) / ell
    p = hg_phase(cos_scat, medium.g)
    t_out = 1 - fresnel_dielectric(mu, medium.n_o, medium.n_outside).R
    f = p * jnp.exp(-sigma_t * ell) * t_out * mu / l2
    return medium.albedo * jnp.mean(f, axis=0)


def beam_spot_maps(d, medium, xs, ys, settings: RenderSettings, *, profile_fn=None, supersample: int = 1) -> dict:
    """Surface maps of a pencil beam along ``d`` hitting the slab at the origin.

    **Arguments:** ``d`` unit beam direction ``(3,)`` (d_z < 0); ``medium`` a
    :class:`~birefjax.medium.Medium` (per-channel σ's allowed); ``xs``, ``ys``
    1-D pixel-centre coordinates, mm; ``settings`` (``single_o``,
    ``single_e``, ``multiple``, ``samples_per_ray``, ``fresnel``, ``profile`` are used); ``profile_fn``
    ``(r, sigma_a, sigma_s_prime, eta, *, g=0.0) -> Rd`` (registry signature; default: the registry profile
    named by ``settings.profile``); ``supersample`` (static): average over
    ``supersample²`` points per pixel (uniform grids; the once-scattered
    exitance has an integrable 1/ℓ² peak at the beam's path, which pixel
    centres alone under-sample).

    **Returns:** ``{"single_o", "single_e", "multiple", "total"}`` each of
    shape ``(len(ys), len(xs), ch)`` (absent terms are zeros), plus
    ``"R_specular"``, ``"T_o"``, ``"T_e"``.
    """
    ent = beam_entry(d, medium, birefringent=settings.single_e, fresnel=settings.fresnel)
    X, Y = jnp.meshgrid(xs, ys, indexing="xy")
    ss = int(supersample)
    if ss > 1:
        dx = (xs[-1] - xs[0]) / (xs.shape[0] - 1)
        dy = (ys[-1] - ys[0]) / (ys.shape[0] - 1)
        off = (jnp.arange(ss, dtype=X.dtype) + 0.5) / ss - 0.5
        ox, oy = jnp.meshgrid(off, off, indexing="xy")
        X = X[..., None] + dx * ox.reshape(-1)
        Y = Y[..., None] + dy * oy.reshape(-1)
    ch_shape = jnp.shape(medium.sigma_t)
    zeros = jnp.zeros(X.shape + ch_shape, dtype=X.dtype)
    out = {"single_o": zeros, "single_e": zeros, "multiple": zeros}
    one = lambda a, b, ray: single_scatter_exitance(a, b, ray, medium, n_samples=settings.samples_per_ray)
    for _ in range(X.ndim):
        one = jax.vmap(one, (0, 0, None))
    pix = one
    if settings.single_o:
        out["single_o"] = ent.T_o * pix(X, Y, ent.ray_o)
    if settings.single_e:
        out["single_e"] = ent.T_e * pix(X, Y, ent.ray_e)
    if settings.multiple:
        from ..scatter import BoundaryModes, boundary_modes, modes_profile

        if profile_fn is None:
            from .image import resolve_profile

            profile_fn = resolve_profile(settings.profile)
        r = jnp.sqrt(X * X + Y * Y)[..., None] if ch_shape else jnp.sqrt(X * X + Y * Y)
        if settings.single_e:
            normal = jnp.zeros_like(jnp.asarray(d)).at[2].set(1.0)
            modes = boundary_modes(medium.n_o, medium.delta_n, medium.optic_axis, normal, medium.n_outside, T_o=ent.T_o, T_e=ent.T_e)
            T = ent.T_o + ent.T_e
        else:
            eta_o = jnp.asarray(medium.n_o / medium.n_outside)
            modes = BoundaryModes(eta_o[..., None], jnp.ones_like(eta_o)[..., None])
            T = ent.T_o
        out["multiple"] = T * modes_profile(profile_fn, r, medium.sigma_a, medium.sigma_s_prime, modes, g=medium.g)
    if ss > 1:
        # Average the sub-pixel axis (the last before the channels).
        ax = 2
        out = {k: jnp.mean(v, axis=ax) for k, v in out.items()}
    out["total"] = out["single_o"] + out["single_e"] + out["multiple"]
    out["R_specular"] = ent.R
    out["T_o"] = ent.T_o
    out["T_e"] = ent.T_e if ent.T_e is not None else jnp.zeros_like(ent.T_o)
    return out


def radial_profile(image, xs, ys, r_edges, *, center=(0.0, 0.0)):
    """Mean of ``image`` (H, W, ...) in annuli ``r_edges`` around ``center``
    (numpy; for plots). Returns ``(r_mid, mean)``."""
    import numpy as np

    img = np.asarray(image)
    X, Y = np.meshgrid(np.asarray(xs) - center[0], np.asarray(ys) - center[1], indexing="xy")
    r = np.hypot(X, Y).reshape(-1)
    flat = img.reshape((r.size,) + img.shape[2:])
    idx = np.digitize(r, r_edges) - 1
    nb = len(r_edges) - 1
    out = np.full((nb,) + img.shape[2:], np.nan)
    for b in range(nb):
        sel = idx == b
        if sel.any():
            out[b] = flat[sel].mean(axis=0)
    return 0.5 * (np.asarray(r_edges[1:]) + np.asarray(r_edges[:-1])), out


def line_profile(image, xs, ys, *, axis: str = "x", at: float = 0.0):
    """The row (axis="x") or column (axis="y") of ``image`` nearest ``at``."""
    import numpy as np

    img = np.asarray(image)
    if axis == "x":
        i = int(np.argmin(np.abs(np.asarray(ys) - at)))
        return np.asarray(xs), img[i]
    j = int(np.argmin(np.abs(np.asarray(xs) - at)))
    return np.asarray(ys), img[:, j]
