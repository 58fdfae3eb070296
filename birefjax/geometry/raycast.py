"""Ray casting against a :class:`~birefjax.geometry.bvh.BVH` (one ray; vmap).

- :func:`intersect`: closest hit → :class:`Hit`; its two halves
  :func:`closest_face` (traversal) and :func:`hit_on_face` (the hit record
  on a given face).
- :func:`occluded`: any hit before ``t_max`` (shadow rays; stops early).
- :func:`distance_to_surface`: distance from a point (e.g. inside the
  solid) to the surface along a direction (light-entry distance).
- :func:`offset_origin`: move a surface point off the surface towards the
  side a new ray leaves on, so it does not re-hit its own triangle.

**Differentiability.** BVH traversal (a ``lax.while_loop``) has no reverse
mode, so it runs on ``stop_gradient`` inputs and only picks the triangle; the
hit is then recomputed on that one triangle with the same watertight test,
so ``t``, the barycentrics and the normals are differentiable with respect
to the ray and to the BVH's vertex arrays (piecewise: the triangle id is
locally constant).

**Conventions.** Directions need not be unit (``t`` is in units of
``|direction|``; unit directions give mm). ``normal_geometric`` is the face's
outward unit normal (not flipped towards the ray: ``dot(n, d) < 0`` means
the ray enters the solid). ``normal_shading`` interpolates the per-corner
normals with the barycentrics. Misses give ``hit = False``, ``t = inf``,
``triangle = -1`` and zero normals.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import safe_normalize
from .bvh import BVH, _cast, ray_setup, traverse, traverse_many, triangle_test

__all__ = [
    "Hit",
    "intersect",
    "closest_face",
    "hit_on_face",
    "intersect_many",
    "occluded_many",
    "occluded",
    "distance_to_surface",
    "offset_origin",
]


class Hit(NamedTuple):
    """Closest intersection of one ray.

    - ``t``: distance along the ray (mm for a unit direction); ``inf`` on a miss.
    - ``triangle``: face index into the mesh's ``faces``; ``-1`` on a miss.
    - ``u``, ``v``: barycentrics, ``p = (1 − u − v) v0 + u v1 + v v2``.
    - ``normal_geometric``: outward unit face normal ``(3,)``.
    - ``normal_shading``: interpolated unit shading normal ``(3,)``.
    - ``hit``: bool.
    - ``point``: hit position from the barycentrics (more accurate than
      ``origin + t d``), mm.
    """

    t: jax.Array
    triangle: jax.Array
    u: jax.Array
    v: jax.Array
    normal_geometric: jax.Array
    normal_shading: jax.Array
    hit: jax.Array
    point: jax.Array


def _inexact(x):
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.zeros(()).dtype)
    return x


def _hit_on_face(bvh: BVH, origin, direction, face) -> Hit:
    """The (differentiable) hit record of a ray on face ``face`` (-1: miss)."""
    hit = face >= 0
    f = jnp.clip(face, 0, bvh.n_faces - 1)
    verts = bvh.tri_verts[f]
    # Differentiable recomputation on the chosen triangle.
    t, b1, b2, _ = triangle_test(ray_setup(direction), origin, verts)
    b0 = 1 - b1 - b2
    point = b0 * verts[0] + b1 * verts[1] + b2 * verts[2]
    n_geo = safe_normalize(jnp.cross(verts[1] - verts[0], verts[2] - verts[0]))
    cn = bvh.tri_normals[f]
    n_sh = safe_normalize(b0 * cn[0] + b1 * cn[1] + b2 * cn[2], fallback=n_geo)
    zero = jnp.zeros_like(origin)
    return Hit(
        t=jnp.where(hit, t, jnp.inf),
        triangle=face,
        u=jnp.where(hit, b1, 0),
        v=jnp.where(hit, b2, 0),
        normal_geometric=jnp.where(hit, n_geo, zero),
        normal_shading=jnp.where(hit, n_sh, zero),
        hit=hit,
        point=jnp.where(hit, point, zero),
    )


def intersect(bvh: BVH, origin, direction, t_min=0.0, t_max=jnp.inf) -> Hit:
    """Closest intersection of the ray ``origin + t direction``,
    ``t_min < t < t_max``, with the mesh (both faces of every triangle).

    One ray: ``origin``, ``direction`` of shape ``(3,)`` (mm); vmap for
    batches, or use :func:`intersect_many` (faster for many rays). Output
    dtype follows ``origin``.
    """
    origin = _inexact(origin)
    direction = jnp.asarray(direction, origin.dtype)
    bvh = _cast(bvh, origin.dtype)
    _, face = traverse(bvh, origin, direction, t_min, t_max)
    return _hit_on_face(bvh, origin, direction, face)


def closest_face(bvh: BVH, origin, direction, t_min=0.0, t_max=jnp.inf):
    """The face :func:`intersect` hits (int, ``-1`` on a miss): the
    traversal alone, no hit record. With :func:`hit_on_face` it splits
    :func:`intersect` into its two halves, so that the face can be found once
    and the (differentiable) hit recomputed on it later, for moved rays too
    (the face then held: exact while the ray still crosses it, else that
    face's plane)."""
    origin = _inexact(origin)
    direction = jnp.asarray(direction, origin.dtype)
    _, face = traverse(_cast(bvh, origin.dtype), origin, direction, t_min, t_max)
    return face


def hit_on_face(bvh: BVH, origin, direction, face) -> Hit:
    """:func:`intersect`'s hit record of the ray on the given ``face``
    (from :func:`closest_face`; ``-1``: a miss): ``intersect(bvh, o, d) ==
    hit_on_face(bvh, o, d, closest_face(bvh, o, d))``. A ray that misses
    the face (moved since the face was found) gets the distance to the
    face's plane (``inf`` when parallel to it); its barycentrics then fall
    outside [0, 1]."""
    origin = _inexact(origin)
    direction = jnp.asarray(direction, origin.dtype)
    bvh = _cast(bvh, origin.dtype)
    h = _hit_on_face(bvh, origin, direction, face)
    verts = bvh.tri_verts[jnp.clip(face, 0, bvh.n_faces - 1)]
    _, _, _, crosses = triangle_test(ray_setup(direction), origin, verts)
    # off the face: the plane's distance (the test's t is only defined where the ray crosses it)
    cr = jnp.cross(verts[1] - verts[0], verts[2] - verts[0])
    den = jnp.dot(direction, cr)
    ok = jnp.abs(den) > jnp.finfo(den.dtype).tiny
    t_plane = jnp.where(ok, jnp.dot(verts[0] - origin, cr) / jnp.where(ok, den, jnp.ones_like(den)), jnp.inf)
    return h._replace(t=jnp.where(crosses | ~h.hit, h.t, t_plane))


def intersect_many(bvh: BVH, origins, directions, t_min=0.0, t_max=jnp.inf, *, lanes: int = 2048) -> Hit:
    """:func:`intersect` for ``(n, 3)`` rays, with lane refilling
    (:func:`birefjax.geometry.bvh.traverse_many`): ``lanes`` rays are in
    flight at once and a finished lane takes the next ray, so no lane idles
    while the slowest ray of a vmapped batch finishes. About 1.5–2× the
    throughput of a plain vmap of :func:`intersect` on CPU
    (``experiments/bench_raycast.py``). Same outputs, shape ``(n, ...)``.
    """
    origins = _inexact(origins)
    directions = jnp.asarray(directions, origins.dtype)
    bvh = _cast(bvh, origins.dtype)
    _, face = traverse_many(bvh, origins, directions, t_min, t_max, lanes=lanes)
    return jax.vmap(lambda o, d, f: _hit_on_face(bvh, o, d, f))(origins, directions, face)


def occluded_many(bvh: BVH, origins, directions, t_max=jnp.inf, t_min=0.0, *, lanes: int = 2048):
    """:func:`occluded` for ``(n, 3)`` rays (``t_max`` scalar or ``(n,)``) with
    lane refilling; returns ``(n,)`` bool."""
    origins = _inexact(origins)
    directions = jnp.asarray(directions, origins.dtype)
    n = origins.shape[0]
    t_max = jnp.broadcast_to(jnp.asarray(t_max, origins.dtype), (n,))
    _, face = traverse_many(bvh, origins, directions, t_min, t_max, lanes=lanes, any_hit=True)
    return face >= 0


def occluded(bvh: BVH, origin, direction, t_max=jnp.inf, t_min=0.0):
    """True if any triangle is hit with ``t_min < t < t_max`` (shadow ray).

    Stops at the first hit found. For a shadow ray from a surface point,
    offset the origin first (:func:`offset_origin`) and, towards a point
    light at distance ``r`` with a unit direction, pass ``t_max = r``.
    """
    origin = _inexact(origin)
    direction = jnp.asarray(direction, origin.dtype)
    _, face = traverse(bvh, origin, direction, t_min, t_max, any_hit=True)
    return face >= 0


def distance_to_surface(bvh: BVH, x_inside, direction, t_min=0.0):
    """Distance from ``x_inside`` to the surface along ``direction`` (mm for a
    unit direction), ``inf`` if no triangle is hit. Differentiable in
    ``x_inside`` and ``direction`` (see the module notes). For a point inside
    a closed mesh this is the light-entry distance s_i towards a light."""
    return intersect(bvh, x_inside, direction, t_min=t_min).t


def offset_origin(p, n, direction, *, scale=None, factor: float = 64.0):
    """``p`` moved along the geometric normal ``n`` to the side ``direction``
    leaves on: ``p + sign(n·d) δ n``, ``δ = factor · ε · max(|p|_∞, scale, 1)``.

    ``ε`` is the machine epsilon of ``p``'s dtype (≈ 0.46 µm for float32 at
    60 mm with the default ``factor``; 64 ulps bounds the rounding of the
    barycentric hit point and of the triangle test near t = 0). Pass
    ``scale = bvh.scale`` to size the offset on the whole scene.
    """
    p = _inexact(p)
    n = jnp.asarray(n, p.dtype)
    direction = jnp.asarray(direction, p.dtype)
    mag = jnp.max(jnp.abs(p))
    if scale is not None:
        mag = jnp.maximum(mag, jnp.asarray(scale, p.dtype))
    delta = factor * jnp.finfo(p.dtype).eps * jnp.maximum(mag, 1)
    side = jnp.where(jnp.dot(n, direction) >= 0, 1, -1).astype(p.dtype)
    return p + jax.lax.stop_gradient(side * delta) * n
