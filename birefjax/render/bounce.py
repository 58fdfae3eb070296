r"""Light between surfaces: the sample set's exitance as irradiance of the samples it reaches.

In a concave solid (the cup) light that leaves one wall enters another. The
renderer's gather lights each sample j by the directional light only,
T_j E_j. Here the exitance M_i of the sample set, gathered at the samples
themselves (:func:`birefjax.render.stages.gathered_exitance`, the
renderer's own gather with the samples as query points), leaves with the
renderer's exit law (:mod:`birefjax.render.exit_law`)

$$L(y, \omega) = \frac{T(\omega; n_y)}{\pi\,c(n_y)}\,M(y),$$

and arrives at sample j from the surface point y(j, ω) its ray meets first
(visibility through the BVH), through the entry boundary:

$$E^{b}_j = \int_{2\pi} T(-\omega; n_j)\,L(y(j,\omega), -\omega)\,\cos\theta\,d\omega
          \approx \frac{1}{K}\sum_{k=1}^{K} T(-\omega_k; n_j)\,
          \frac{T(\omega_k; n_{y_k})}{c(n_{y_k})}\,M(y_k)$$

with K cosine-weighted directions ω_k (pdf cos θ/π, so the π and the cosine
cancel). T is the renderer's Fresnel transmission
(:func:`birefjax.render.single.view_split`: the exact o/e split when the
e-ray is traced, else isotropic at n_o) at both ends. The gather then runs
with T_j E_j + E^b_j, the bounce light given the light's diffusion-mode
weights (one depolarised mode: weight 1). ``bounces`` = n iterates
E^{(b+1)} = E^b[M(T E + E^{(b)})], n transport steps (the Neumann series of
the inter-reflection, truncated after n terms).

Geometry (host, once per sample set and direction count, cached like the
tree's interaction lists: a new material reuses it): K directions per sample
from a Fibonacci lattice on the unit square (u_k = (k + ½)/K, v_k = {k φ⁻¹})
with a per-sample Cranley–Patterson shift (fixed seed), mapped to the
cosine-weighted hemisphere by Malley's method (μ = √(1 − u), φ = 2πv; Pharr,
Jakob & Humphreys, *PBR* 3rd ed. §13.6.3); one ray each from the sample
(offset off its face) through the BVH (:func:`birefjax.geometry.intersect_many`);
a hit on the outside of a face takes the exitance of the nearest sample whose
normal agrees with the hit face's (n·n > 0.5; scipy's k-d tree). What is
material-dependent (the Fresnel factors, c, M) is traced and differentiable;
the directions and hits are constants.

Not included: single scattering of the bounce light (it enters the
diffusion gather only). The specular reflection between surfaces and the
beam through a wall (unscattered) are :mod:`birefjax.render.ballistic`
(``RenderSettings.ballistic``), passed here as ``E_extra``.
"""

from __future__ import annotations

import collections
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["BounceGeometry", "bounce_geometry", "cosine_lattice", "transport_coefficients", "bounce_coefficients", "transport",
           "closed_series", "bounce_irradiance"]

GOLDEN = 0.6180339887498949  # φ⁻¹


class BounceGeometry(NamedTuple):
    """Rays from every sample (host-built, :func:`bounce_geometry`).

    - ``directions`` ``(M, K, 3)``: unit ray directions (outward hemisphere of sample j).
    - ``hit`` ``(M, K)`` bool: the ray meets the outside of a face.
    - ``hit_normal`` ``(M, K, 3)``: the shading normal there (the sender's exit law).
    - ``slot`` ``(M, K)`` int32: index into ``senders`` of the sample standing for the hit point (0 on a miss).
    - ``senders`` ``(Q,)`` int32: the samples some ray reaches (the bounce gather's query points).
    - ``receives`` ``(M,)`` bool: some ray of sample j hits.
    """

    directions: jax.Array
    hit: jax.Array
    hit_normal: jax.Array
    slot: jax.Array
    senders: jax.Array
    receives: np.ndarray


def cosine_lattice(n_directions: int, n_points: int, seed: int = 0):
    """``(mu, phi)`` ``(n_points, n_directions)`` numpy: a Fibonacci lattice in
    the unit square, shifted per point (Cranley–Patterson), mapped to
    cosine-weighted directions (μ = cos θ = √(1 − u), φ = 2πv)."""
    k = np.arange(int(n_directions))
    u = (k + 0.5) / n_directions
    v = np.mod(k * GOLDEN, 1.0)
    shift = np.random.default_rng(seed).random((int(n_points), 2))
    U = np.mod(u[None, :] + shift[:, :1], 1.0)
    V = np.mod(v[None, :] + shift[:, 1:], 1.0)
    return np.sqrt(1.0 - U), 2 * np.pi * V


def _cast(bvh, points, normals, mu, phi):
    from ..geometry import intersect_many, offset_origin
    from .exit_law import outgoing_directions

    d = jax.vmap(outgoing_directions)(normals, mu, phi)  # (M, K, 3)
    o = jax.vmap(lambda p, n: offset_origin(p, n, n, scale=bvh.scale))(points, normals)
    K = mu.shape[1]
    h = intersect_many(bvh, jnp.repeat(o, K, axis=0), d.reshape(-1, 3))
    front = h.hit & (jnp.sum(h.normal_geometric * d.reshape(-1, 3), axis=-1) < 0)
    return d, front, h.point, h.normal_geometric, h.normal_shading


_cast_jit = None
_GEOMETRY: collections.OrderedDict = collections.OrderedDict()
_GEOMETRY_CACHE_SIZE = 4


def bounce_geometry(bvh, samples, n_directions: int, *, seed: int = 0) -> BounceGeometry:
    """:class:`BounceGeometry` of ``samples`` in ``bvh`` with ``n_directions``
    rays per sample (host work; kept for the last few sample sets seen)."""
    global _cast_jit
    import equinox as eqx
    from scipy.spatial import cKDTree

    from .gather.lists import _key  # the interaction lists' array fingerprint

    pts = np.asarray(samples.points)
    nrm = np.asarray(samples.normals)
    key = (_key(pts, nrm, bvh.tri_verts), int(n_directions), int(seed))
    if key in _GEOMETRY:
        _GEOMETRY.move_to_end(key)
        return _GEOMETRY[key]
    if _cast_jit is None:
        _cast_jit = eqx.filter_jit(_cast)
    mu, phi = cosine_lattice(n_directions, pts.shape[0], seed)
    dt = samples.points.dtype
    d, front, hp, hn_geo, hn_sh = (np.asarray(a) for a in
                                   _cast_jit(bvh, samples.points, samples.normals, jnp.asarray(mu, dt), jnp.asarray(phi, dt)))
    M, K = mu.shape
    # the sample standing for each hit point: the nearest whose normal agrees with the hit face's
    kq = min(8, M)
    dist, nb = cKDTree(pts).query(hp[front], k=kq)
    nb = nb.reshape(-1, kq)
    agree = np.einsum("hkc,hc->hk", nrm[nb], hn_geo[front]) > 0.5
    first = np.where(agree.any(axis=1), np.argmax(agree, axis=1), 0)
    owner = np.zeros(M * K, np.int64)
    owner[front] = nb[np.arange(nb.shape[0]), first]
    senders, inverse = np.unique(owner[front], return_inverse=True)
    if senders.size == 0:
        senders = np.zeros(1, np.int64)
    slot = np.zeros(M * K, np.int32)
    slot[front] = inverse.reshape(-1)
    geom = BounceGeometry(
        directions=jnp.asarray(d, dt), hit=jnp.asarray(front.reshape(M, K)),
        hit_normal=jnp.asarray(np.where(front[:, None], hn_sh, nrm.repeat(K, axis=0)).reshape(M, K, 3), dt),
        slot=jnp.asarray(slot.reshape(M, K)), senders=jnp.asarray(senders.astype(np.int32)),
        receives=front.reshape(M, K).any(axis=1))
    _GEOMETRY[key] = geom
    while len(_GEOMETRY) > _GEOMETRY_CACHE_SIZE:
        _GEOMETRY.popitem(last=False)
    return geom


def transport_coefficients(medium, geom: BounceGeometry, receiver_normals, *, birefringent: bool, fresnel: str = "exact"):
    r"""t_jk = T(−ω_k; n_j) T(ω_k; n_{y_k}) / (K c(n_{y_k})) ``(M, K, r)`` (0 on a
    miss; r = 1, or the bands of a dispersive medium): E^b_j = Σ_k t_jk M(y_k)."""
    from .exit_law import exit_law_at
    from .single import view_split

    d = geom.directions
    M, K = d.shape[:2]
    nj = jnp.broadcast_to(receiver_normals[:, None, :], d.shape).reshape(-1, 3)
    ny = geom.hit_normal.reshape(-1, 3)
    df = d.reshape(-1, 3)

    def pair(args):
        dk, a, b = args
        t_in = 1 - view_split(medium, -dk, a, birefringent=birefringent, fresnel=fresnel).R
        t_out = 1 - view_split(medium, dk, b, birefringent=birefringent, fresnel=fresnel).R
        return t_in * t_out

    tt = jax.lax.map(pair, (df, nj, ny), batch_size=8192)  # (M·K,) + R.shape
    c = exit_law_at(medium, ny, birefringent=birefringent, fresnel=fresnel)
    t = (tt / c).reshape(M, K, -1)
    return jnp.where(geom.hit[..., None], t, 0) / K


def transport(coefficients, geom: BounceGeometry, M_senders):
    """E^b ``(M, ch)`` = Σ_k t_jk M(y_k) from the senders' exitance ``(Q, ch)``."""
    return jnp.sum(coefficients * M_senders[geom.slot], axis=1)


def bounce_coefficients(scene, settings, geom: BounceGeometry, channel_shape):
    """:func:`transport_coefficients` of ``scene``'s samples for the bounce
    light ``(M, K, r)``: the Fresnel factors at both ends of every ray and
    the senders' exit-law norm, which depend on the geometry and the
    medium's indices only (not on σa, σs or g): the host driver
    :func:`birefjax.render.image.bounce_light` runs it as a stage of its own,
    kept for the next render, and hands it to :func:`bounce_irradiance`."""
    med = scene.medium.channels(channel_shape)
    return transport_coefficients(med, geom, scene.samples.normals, birefringent=settings.single_e, fresnel=settings.fresnel)


def closed_series(steps, areas):
    r"""The bounce light's Neumann series closed geometrically after its last
    terms: with δ_b = E^{(b)} − E^{(b−1)} (``steps`` the iterates
    E^{(1)} … E^{(n)}, n ≥ 2, each ``(M, ch)``), the ratio of the last two
    increments' area-weighted sums per channel, q = Σ A δ_n / Σ A δ_{n−1}
    (clipped to [0, 0.9]), extends the series by its geometric tail,
    $E^{(\infty)} \approx E^{(n)} + \delta_n\,q/(1-q)$ (each bounce adds a near
    constant share of the last on the cup: 0.346, 0.352;
    papers/light-between-surfaces.md). Smooth in the iterates."""
    d1 = steps[-1] - steps[-2]
    d0 = steps[-2] - (steps[-3] if len(steps) > 2 else jnp.zeros_like(steps[-2]))
    a = areas[:, None]
    num, den = jnp.sum(a * d1, axis=0), jnp.sum(a * d0, axis=0)
    ok = den > 0
    q = jnp.clip(jnp.where(ok, num / jnp.where(ok, den, jnp.ones_like(den)), jnp.zeros_like(num)), 0.0, 0.9)
    return steps[-1] + d1 * (q / (1 - q))


def bounce_irradiance(scene, settings, E_lit, geom: BounceGeometry, *, plan=None, profile_fn=None, bounces=None, E_extra=None,
                      coefficients=None, boundary=None):
    r"""E^b ``(M, ch_medium)`` per unit light irradiance after ``bounces``
    (default ``settings.bounces``) transport steps: M at the senders by
    :func:`birefjax.render.stages.gathered_exitance` (``plan``: the tree's
    interaction lists for ``scene.samples.points[geom.senders]``), then
    :func:`transport`. Traced in the material; ``geom`` fixed.

    ``E_extra`` ``(M, ch_medium)`` or None: light already through the
    boundary from elsewhere (:func:`birefjax.render.ballistic.collimated_light`'s
    ``E_coll``): a source of every step, E^{(b+1)} = 𝒯 M(T E + E_extra + E^{(b)}),
    and returned with the bounce light (E_extra + E^{(n)}).

    ``coefficients``: :func:`bounce_coefficients` computed beforehand (None:
    here); ``boundary``: the samples' :func:`birefjax.render.stages.gather_boundary`
    computed beforehand (None: in each step's gather). Both depend on the
    indices only; given as arrays, the program holds them fixed (exact for
    σa, σs, g; their η derivative is not traced).
    ``settings.bounce_closure`` (n ≥ 2): the series after the n steps
    extended by its geometric tail (:func:`closed_series`)."""
    from .stages import gathered_exitance

    if coefficients is None:
        coef = bounce_coefficients(scene, settings, geom, E_lit.shape[1:])
    else:
        coef = coefficients
    x = scene.samples.points[geom.senders]
    walls = ()
    if settings.thickness == "local":  # the senders' own normals and wall thickness (scene.sample_thickness)
        walls = (scene.samples.normals[geom.senders], jnp.asarray(scene.sample_thickness, x.dtype)[geom.senders])
    E_b, steps = None, []
    n = settings.bounces if bounces is None else bounces
    for _ in range(n):
        src = E_b if E_extra is None else (E_extra if E_b is None else E_b + E_extra)
        Mq = gathered_exitance(scene, settings, x, E_lit, *walls, profile_fn=profile_fn, plan=plan, E_bounce=src, boundary=boundary)
        E_b = transport(coef, geom, Mq)
        steps.append(E_b)
    if settings.bounce_closure and n >= 2:
        E_b = closed_series(steps, scene.samples.areas)
    if E_extra is None:
        return E_b
    return E_extra if E_b is None else E_b + E_extra
