r"""The directional light's unscattered paths: through a wall and reflected at entry (``RenderSettings.ballistic``).

The gather's tables hold the light that scattered (k ≥ 1 interactions). Two
parts of the directional light never scatter before they reach another
surface, and the mesh walk (:func:`birefjax.montecarlo.simulate_mesh`)
carries both (papers/thin-walls.md, the cup decomposed):

- **Ballistic transmission** (k = 0). The refracted beam at a lit sample j
  (Snell at n = n_o/n_outside, direction t_j) crosses the wall unscattered
  with probability exp(−σ_t s_j), s_j the path to the face it meets from
  inside (σ_t = σ_a + σ_s, *not* reduced: a forward scattering event is an
  interaction); it leaves with the exit Fresnel transmission. On the cup's
  3 mm wall (σ_t = 0.714 mm⁻¹, θ_i ≈ 45°) that is 9 % of the entering flux,
  against 31 % diffuse transmission (``simulate_slab`` at 45°: T/ent 0.409
  with the ballistic light, 0.31 without).
- **Specular reflection** at entry, R_F(θ_j) of the incident flux.

Each beam is followed to the first face it meets outside (the cup's cavity:
the far wall, the floor) and enters there with the Fresnel transmission: an
irradiance already through the boundary, ``E_coll``, added to the samples'
T_j E_j like the bounce light (:mod:`birefjax.render.bounce`), deposited on
the sample standing for the landing point (the nearest sample whose normal
agrees with the face's, as the bounce's senders):

$$E^{c}_k = \frac{1}{A_k}\sum_{j \to k} A_j E_j \big[(1 - R_j)\,e^{-\sigma_t s_j}\,
            (1 - R^{x}_j) + R_j\big]\,(1 - R^{\ell}_{jk}),$$

and the ballistic power leaving each wall, per unit area, ``X`` (what the
walk's face tally counts as exitance of the far face with k = 0: no
interaction, so not in its k = 1 "single" part). ``X`` is a collimated beam
(the light's own direction through parallel faces): a camera sees it only
looking at the light, so :func:`birefjax.render.render_image` draws none of
it; :func:`birefjax.render.renderer_exitance` adds it to the exitance it
compares with the walk.

Left out: the beam's internal reflection at the exit face and its second
wall (each a further factor ≈ e^{−σ_t s} ≈ 0.1), the o/e split of the
entering beam (isotropic at n_o), reflections after the first.

Geometry (host, once per sample set, light and index; cached): the rays and
landing samples at the concrete n_o. Traced and differentiable: σ_t (the
attenuation), the Fresnel factors at the stored cosines, E and the areas; the
path lengths and directions are constants (as the bounce's rays).
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["CollimatedGeometry", "collimated_geometry", "collimated_light", "diffuse_ballistic_fraction",
           "diffuse_ballistic_exitance", "scattered_share", "oblique_entry_factor"]


class CollimatedGeometry(NamedTuple):
    """The directional light's unscattered rays from every sample (host-built,
    :func:`collimated_geometry`); ``(M,)`` per sample unless noted.

    - ``cos_light``: n_j·ω_light (≤ 0: the sample faces away; nothing leaves it).
    - ``path``: the refracted beam's length inside (mm) to the face it meets; 0 without an exit.
    - ``cos_exit``: the inside cosine at that face (0: none, or total internal reflection).
    - ``exit_owner``: the sample standing for the exit point (int32).
    - ``land_cos``, ``land_owner``: where the beam leaving the wall meets a face
      from outside (cos of incidence there; 0 on a miss).
    - ``refl_cos``, ``refl_owner``: the same for the specularly reflected beam.
    - ``back_path``, ``back_owner``: the wall behind each sample along −n (mm; 0
      without a face from inside) and the sample standing for that far point
      (:func:`diffuse_ballistic_exitance`).
    """

    cos_light: jax.Array
    path: jax.Array
    cos_exit: jax.Array
    exit_owner: jax.Array
    land_cos: jax.Array
    land_owner: jax.Array
    refl_cos: jax.Array
    refl_owner: jax.Array
    back_path: jax.Array | None = None
    back_owner: jax.Array | None = None


def _refract(d, n, eta):
    """Snell, vector form (d unit, n unit on d's incident side, eta = n1/n2):
    ``(t, ok)``; t = η d + (η c − c_t) n with c = −n·d (PBR 3rd ed. §8.2.3)."""
    c = -jnp.sum(n * d, axis=-1, keepdims=True)
    k = 1 - eta * eta * (1 - c * c)
    ok = k[..., 0] > 0
    t = eta * d + (eta * c - jnp.sqrt(jnp.maximum(k, 0))) * n
    return t / jnp.linalg.norm(t, axis=-1, keepdims=True), ok


def _hits(bvh, origins, directions):
    from ..geometry import intersect_many

    h = intersect_many(bvh, origins, directions)
    return h.t, h.hit, h.point, h.normal_geometric


def _offset(bvh, p, n, d):
    from ..geometry import offset_origin

    return jax.vmap(lambda a, b, c: offset_origin(a, b, c, scale=bvh.scale))(p, n, d)


def _cast(bvh, points, normals, to_light, eta):
    """The three casts of :func:`collimated_geometry` (one compiled ray cast, called three times)."""
    global _hits_jit
    import equinox as eqx

    if _hits_jit is None:
        _hits_jit = eqx.filter_jit(_hits)
    w = to_light / jnp.linalg.norm(to_light)
    d = jnp.broadcast_to(-w, points.shape)
    cos_l = normals @ w
    # inside: refract into the wall (n on the incident side is the outward normal)
    t, _ = _refract(d, normals, 1 / eta)
    h_t, h_hit, h_p, h_n = _hits_jit(bvh, _offset(bvh, points, normals, t), t)
    out = h_hit & (jnp.sum(h_n * t, axis=-1) > 0)  # met a face from inside
    # leaving: refract out through that face (incident side: -n_x)
    o_dir, ok = _refract(t, -h_n, eta)
    leaves = out & ok
    cos_x = jnp.where(leaves, jnp.sum(h_n * t, axis=-1), 0)
    _, g_hit, g_p, g_n = _hits_jit(bvh, _offset(bvh, h_p, h_n, o_dir), o_dir)
    land = leaves & g_hit & (jnp.sum(g_n * o_dir, axis=-1) < 0)
    land_cos = jnp.where(land, -jnp.sum(g_n * o_dir, axis=-1), 0)
    # the specular reflection at entry
    r = d + 2 * cos_l[:, None] * normals
    _, f_hit, f_p, f_n = _hits_jit(bvh, _offset(bvh, points, normals, r), r)
    refl = (cos_l > 0) & f_hit & (jnp.sum(f_n * r, axis=-1) < 0)
    refl_cos = jnp.where(refl, -jnp.sum(f_n * r, axis=-1), 0)
    path = jnp.where(leaves, h_t, 0)
    # the wall behind: along −n from inside
    b_t, b_hit, b_p, b_n = _hits_jit(bvh, _offset(bvh, points, normals, -normals), -normals)
    back = b_hit & (jnp.sum(b_n * normals, axis=-1) < 0)
    return (cos_l, path, cos_x, h_p, h_n, land_cos, g_p, g_n, refl_cos, f_p, f_n, jnp.where(back, b_t, 0), b_p, b_n)


def _owners(tree, pts, nrm, q, qn):
    """The nearest sample to each point ``q`` whose normal agrees with ``qn`` (n·n > 0.5; else the nearest)."""
    if q.shape[0] == 0:
        return np.zeros(0, np.int64)
    k = min(8, pts.shape[0])
    _, nb = tree.query(q, k=k)
    nb = nb.reshape(-1, k)
    agree = np.einsum("hkc,hc->hk", nrm[nb], qn) > 0.5
    first = np.where(agree.any(axis=1), np.argmax(agree, axis=1), 0)
    return nb[np.arange(nb.shape[0]), first]


_hits_jit = None
_GEOMETRY: collections.OrderedDict = collections.OrderedDict()
_GEOMETRY_CACHE_SIZE = 4


def collimated_geometry(bvh, samples, to_light, eta: float) -> CollimatedGeometry:
    """:class:`CollimatedGeometry` of ``samples`` in ``bvh`` for the light
    direction ``to_light`` ``(3,)`` and the relative index ``eta`` (a
    concrete float: n_o/n_outside). Host work, kept for the last few calls."""
    from scipy.spatial import cKDTree

    from .gather.lists import _key

    pts = np.asarray(samples.points)
    nrm = np.asarray(samples.normals)
    w = np.asarray(to_light, np.float64)
    key = (_key(pts, nrm, bvh.tri_verts), tuple(np.round(w, 12)), round(float(eta), 12))
    if key in _GEOMETRY:
        _GEOMETRY.move_to_end(key)
        return _GEOMETRY[key]
    dt = samples.points.dtype
    (cos_l, path, cos_x, xp, xn, land_cos, lp, ln, refl_cos, rp, rn, back_t, bp, bn) = (
        np.asarray(a) for a in _cast(bvh, samples.points, samples.normals, jnp.asarray(w, dt), jnp.asarray(eta, dt)))
    tree = cKDTree(pts)
    owner = lambda mask, q, qn: _fill(mask, _owners(tree, pts, nrm, q[mask], qn[mask]))
    geom = CollimatedGeometry(
        cos_light=jnp.asarray(cos_l, dt), path=jnp.asarray(path, dt), cos_exit=jnp.asarray(cos_x, dt),
        exit_owner=jnp.asarray(owner(cos_x > 0, xp, xn), jnp.int32),
        land_cos=jnp.asarray(land_cos, dt), land_owner=jnp.asarray(owner(land_cos > 0, lp, ln), jnp.int32),
        refl_cos=jnp.asarray(refl_cos, dt), refl_owner=jnp.asarray(owner(refl_cos > 0, rp, rn), jnp.int32),
        back_path=jnp.asarray(back_t, dt), back_owner=jnp.asarray(owner(back_t > 0, bp, bn), jnp.int32))
    _GEOMETRY[key] = geom
    while len(_GEOMETRY) > _GEOMETRY_CACHE_SIZE:
        _GEOMETRY.popitem(last=False)
    return geom


def _fill(mask, values):
    out = np.zeros(mask.shape[0], np.int64)
    out[mask] = values
    return out


def collimated_light(medium, geom: CollimatedGeometry, E_lit, areas):
    r"""``(E_coll, X)`` ``(M, ch)`` per unit light irradiance (module docstring):
    the unscattered light entering each sample through its boundary, and the
    ballistic exitance leaving each sample's face. ``medium``: a
    :class:`birefjax.medium.Medium` with channels ``E_lit.shape[1:]``
    (σ_t = σ_a + σ_s per channel; Fresnel at n_o/n_outside);
    ``E_lit`` ``(M, ch)`` the light's shadowed irradiance
    (:func:`birefjax.render.stages.irradiance_stage`); ``areas`` ``(M,)``."""
    from ..optics.fresnel import fresnel_dielectric

    med = medium.channels(E_lit.shape[1:])
    dt = E_lit.dtype
    n_in = jnp.asarray(med.n_o, dt)
    n_out = jnp.asarray(med.n_outside, dt)
    sig_t = jnp.asarray(med.sigma_a + med.sigma_s, dt)  # (ch,)
    A = jnp.asarray(areas, dt)
    col = lambda v: jnp.asarray(v, dt)[:, None]
    T = lambda c, a, b: 1 - fresnel_dielectric(c, a, b).R
    on = col(geom.cos_light > 0)
    R_in = jnp.where(on, 1 - T(col(jnp.clip(geom.cos_light, 0, 1)), n_out, n_in), 0)
    P = A[:, None] * E_lit  # (M, ch) incident power
    ex = col(geom.cos_exit > 0)
    att = jnp.exp(-sig_t * col(geom.path))
    P_bal = jnp.where(ex, P * (1 - R_in) * att * T(col(geom.cos_exit), n_in, n_out), 0)
    land = col(geom.land_cos > 0)
    refl = col(geom.refl_cos > 0)
    m = A.shape[0]
    into_l = jnp.where(land, P_bal * T(col(geom.land_cos), n_out, n_in), 0)
    into_r = jnp.where(refl, P * R_in * T(col(geom.refl_cos), n_out, n_in), 0)
    zeros = jnp.zeros((m,) + P.shape[1:], dt)
    E_coll = (zeros.at[geom.land_owner].add(into_l).at[geom.refl_owner].add(into_r)) / A[:, None]
    X = zeros.at[geom.exit_owner].add(P_bal) / A[:, None]
    return E_coll, X


def diffuse_ballistic_fraction(sigma_t_d, n_rel, *, n_nodes: int = 16):
    r"""τ: the share of diffusely incident light, once through the boundary,
    that crosses a parallel wall of optical thickness ``sigma_t_d`` (σ_t d)
    unscattered and leaves its far face:

    $$\tau = \frac{\int_0^1 T(\mu)\,\mu\,e^{-\sigma_t d/\mu_t}\,T'(\mu_t)\,d\mu}{\int_0^1 T(\mu)\,\mu\,d\mu},$$

    μ the outside cosine (the incident radiance uniform: flux ∝ μ), μ_t the
    refracted one (Snell at ``n_rel``), T and T′ the unpolarised Fresnel
    transmissions in and out (equal at μ ↔ μ_t for a parallel wall);
    ``n_nodes``-point Gauss–Legendre in μ. Broadcasts; dtype follows the inputs."""
    from ..optics.fresnel import fresnel_dielectric

    x = jnp.asarray(sigma_t_d)
    dt = jnp.result_type(x, jnp.asarray(n_rel), float)
    x = jnp.asarray(x, dt)
    n = jnp.asarray(n_rel, dt)
    g, w = np.polynomial.legendre.leggauss(n_nodes)
    mu = jnp.asarray(0.5 * (g + 1), dt).reshape((-1,) + (1,) * x.ndim)
    wt = jnp.asarray(0.5 * w, dt).reshape(mu.shape)
    F = fresnel_dielectric(mu, jnp.ones((), dt), n)
    T = 1 - F.R
    mu_t = F.cos_t
    through = jnp.exp(-x / jnp.maximum(mu_t, jnp.finfo(dt).tiny))
    return jnp.sum(wt * T * mu * through * T, axis=0) / jnp.sum(wt * T * mu, axis=0)


def diffuse_ballistic_exitance(medium, geom: CollimatedGeometry, E_in, areas):
    r"""``X_d`` ``(M, ch)``: the light entering each sample from between
    surfaces (``E_in``, already through the boundary: the bounce light and
    ``E_coll``), the share :func:`diffuse_ballistic_fraction` of it that
    crosses the wall behind (``geom.back_path``) unscattered, leaving the far
    face, per unit area at the far sample (``geom.back_owner``): the bounce
    light's own k = 0 transmission, which the gather's tables (k ≥ 1) hold
    nowhere. Not fed back into the gather (the cup's far faces look out)."""
    med = medium.channels(E_in.shape[1:])
    dt = E_in.dtype
    sig_t = jnp.asarray(med.sigma_a + med.sigma_s, dt)
    n_rel = jnp.asarray(med.n_o, dt) / jnp.asarray(med.n_outside, dt)
    A = jnp.asarray(areas, dt)
    d = jnp.asarray(geom.back_path, dt)[:, None]
    tau = diffuse_ballistic_fraction(sig_t * d, n_rel)
    P = jnp.where(d > 0, A[:, None] * E_in * tau, 0)
    return jnp.zeros_like(P).at[geom.back_owner].add(P) / A[:, None]


def scattered_share(sigma_t_d, mu_t):
    r"""f = (1 − e^{−σ_t d/μ_t}) / (1 − e^{−σ_t d}): the entering beam's share that
    scatters in a wall of optical thickness ``sigma_t_d`` at the refracted
    cosine ``mu_t``, relative to normal incidence. The slab tables are per
    photon entering at normal incidence, of which e^{−σ_t d} cross unscattered
    (in neither R nor T); at μ_t < 1 fewer do (:func:`collimated_light` books
    them) and the scattered response grows by f (first order: the tables'
    depth distribution is kept). d = ∞: 1; σ_t d → 0: 1/μ_t. The slab walk on
    the seed's 3 mm wall (σ_t d = 2.14): (R_ms + T_diffuse)(θ)/(…)(0) = 1.013,
    1.028, 1.043, 1.067 at 30, 45, 60, 75° against f = 1.014, 1.029, 1.044,
    1.055 (papers/thin-walls.md). Dtype follows the inputs; finite gradients
    (expm1, d = ∞ guarded)."""
    x = jnp.asarray(sigma_t_d)
    dt = jnp.result_type(x, jnp.asarray(mu_t), float)
    x = jnp.asarray(x, dt)
    mu = jnp.clip(jnp.asarray(mu_t, dt), jnp.finfo(dt).eps, 1)
    fin = jnp.isfinite(x) & (x > 0)
    xs = jnp.where(fin, x, jnp.ones_like(x))
    f = jnp.expm1(-xs / mu) / jnp.expm1(-xs)
    return jnp.where(fin, f, jnp.where(x > 0, jnp.ones_like(f), 1 / mu))


def oblique_entry_factor(medium, normals, to_light, thickness, channel_shape):
    """``(M, ch)``: :func:`scattered_share` of the directional light at each
    sample (μ_t by Snell at n_o/n_outside from the light's incidence on the
    sample's normal ``(M, 3)``; ``thickness`` ``(M,)`` the local wall, mm;
    σ_t = σ_a + σ_s per channel). 1 where the light is behind the face."""
    med = medium.channels(channel_shape)
    dt = jnp.result_type(normals.dtype, float)
    w = to_light / jnp.linalg.norm(to_light)
    c = jnp.clip(normals @ jnp.asarray(w, dt), 0, 1)[:, None]
    n_rel = jnp.asarray(med.n_o, dt) / jnp.asarray(med.n_outside, dt)
    mu_t = jnp.sqrt(jnp.maximum(1 - (1 - c * c) / (n_rel * n_rel), 0))
    sig_t = jnp.asarray(med.sigma_a + med.sigma_s, dt)
    return scattered_share(sig_t * jnp.asarray(thickness, dt)[:, None], jnp.where(c > 0, mu_t, jnp.ones_like(mu_t)))
