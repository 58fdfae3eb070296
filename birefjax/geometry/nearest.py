"""Nearest-surface distance from a point to a BVH'd triangle mesh.

:func:`nearest_surface_distance` returns the Euclidean distance from a point
to the closest point of any triangle (inside or outside the solid alike): the
radius of the largest ball about the point that no triangle enters. The
photon walk inside a mesh (:func:`birefjax.montecarlo.simulate_mesh`) uses it
as a *safe distance*: a free flight shorter than it cannot reach the surface
and needs no ray cast (the "safe distance" of Fang's mesh Monte Carlo and of
sphere tracing, Hart, "Sphere tracing", Vis. Comput. 12, 527 (1996)).

**Traversal**: the same implicit tree and fixed stack as the ray traversal
(:mod:`birefjax.geometry.bvh`), ordered by the point–box distance instead of
the ray's entry distance: a node is opened only if its box is nearer than the
best triangle found so far, the nearer child first (branch and bound).

**Point–triangle distance** (:func:`point_triangle_distance2`): the squared
distance to the plane where the point projects inside the triangle (all three
edge functions of the projection non-negative), otherwise the smallest
squared distance to the three edges as segments (Ericson, *Real-Time
Collision Detection*, 2005, §5.1.5 gives the same minimum by Voronoi regions).
"""

import jax
import jax.numpy as jnp

from .bvh import BVH, _cast

__all__ = ["nearest_surface_distance", "point_triangle_distance2", "triangle_distance2", "box_distance2"]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _segment_d2(p, a, b):
    e = _sub(b, a)
    t = jnp.clip(_dot(_sub(p, a), e) / jnp.maximum(_dot(e, e), jnp.finfo(e[0].dtype).tiny), 0, 1)
    d = tuple(p[i] - (a[i] + t * e[i]) for i in range(3))
    return _dot(d, d)


def triangle_distance2(p, a, b, c):
    """Squared distance from ``p`` to the triangle ``a, b, c``, each vector a
    tuple of three equal-shape arrays (component form of
    :func:`point_triangle_distance2`, for structure-of-arrays lanes)."""
    n = _cross(_sub(b, a), _sub(c, a))
    nn = jnp.maximum(_dot(n, n), jnp.finfo(n[0].dtype).tiny)
    inside = (
        (_dot(_cross(_sub(b, a), _sub(p, a)), n) >= 0)
        & (_dot(_cross(_sub(c, b), _sub(p, b)), n) >= 0)
        & (_dot(_cross(_sub(a, c), _sub(p, c)), n) >= 0)
    )
    dp = _dot(_sub(p, a), n)
    plane = dp * dp / nn
    edges = jnp.minimum(jnp.minimum(_segment_d2(p, a, b), _segment_d2(p, b, c)), _segment_d2(p, c, a))
    return jnp.where(inside, plane, edges)


def point_triangle_distance2(p, verts):
    """Squared distance from ``p`` ``(3,)`` to triangles ``verts`` ``(..., 3, 3)``."""
    comp = lambda v: (v[..., 0], v[..., 1], v[..., 2])
    return triangle_distance2(tuple(p[i] for i in range(3)), comp(verts[..., 0, :]), comp(verts[..., 1, :]), comp(verts[..., 2, :]))


def box_distance2(lo, hi, p):
    """Squared distance from ``p`` to the box ``[lo, hi]`` (0 inside);
    indexing ``[i]`` alike for (3,) arrays and 3-tuples of lane arrays."""
    d = [jnp.maximum(jnp.maximum(lo[i] - p[i], p[i] - hi[i]), 0) for i in range(3)]
    return d[0] * d[0] + d[1] * d[1] + d[2] * d[2]


def nearest_surface_distance(bvh: BVH, point):
    """Distance (mm) from ``point`` ``(3,)`` to the nearest triangle of the mesh.

    One point; vmap for many. Not differentiable (a ``while_loop`` on
    ``stop_gradient`` inputs). Output dtype follows ``point``.
    """
    p = jax.lax.stop_gradient(jnp.asarray(point))
    bvh = _cast(bvh, p.dtype)
    D = bvh.depth
    n_int = bvh.n_internal
    n_rows = bvh.child_boxes.shape[0]
    n_leaves = bvh.leaf_faces.shape[0]
    slots = jnp.arange(D + 1, dtype=jnp.int32)
    inf = jnp.asarray(jnp.inf, p.dtype)

    def step(state):
        node, node_d2, sp, stack, stack_d2, best = state
        active = node_d2 < best
        is_leaf = node >= n_int
        leaf = jnp.clip(node - n_int, 0, n_leaves - 1)
        d2 = point_triangle_distance2(p, bvh.leaf_verts[leaf])
        d2 = jnp.where(bvh.leaf_faces[leaf] >= 0, d2, inf)
        best = jnp.where(is_leaf & active, jnp.minimum(best, jnp.min(d2)), best)
        row = bvh.child_boxes[jnp.clip(node, 0, n_rows - 1)]
        d0 = box_distance2(row[0:3], row[3:6], p)
        d1 = box_distance2(row[6:9], row[9:12], p)
        inner = ~is_leaf & active
        h0 = inner & (d0 < best)
        h1 = inner & (d1 < best)
        c0 = 2 * node + 1
        left_first = d0 <= d1
        near, far = jnp.where(left_first, c0, c0 + 1), jnp.where(left_first, c0 + 1, c0)
        near_d, far_d = jnp.minimum(d0, d1), jnp.maximum(d0, d1)
        both = h0 & h1
        one = h0 ^ h1
        put = both & (slots == sp)
        stack = jnp.where(put, far, stack)
        stack_d2 = jnp.where(put, far_d, stack_d2)
        sp = sp + both.astype(jnp.int32)
        pop = ~(both | one)
        at_top = slots == sp - 1
        popped = jnp.max(jnp.where(at_top, stack, -1))
        popped_d = jnp.max(jnp.where(at_top, stack_d2, -inf))
        sp = sp - (pop & (sp > 0)).astype(jnp.int32)
        node = jnp.where(both, near, jnp.where(one, jnp.where(h0, c0, c0 + 1), popped)).astype(jnp.int32)
        node_d2 = jnp.where(both, near_d, jnp.where(one, jnp.where(h0, d0, d1), popped_d))
        return node, node_d2, sp, stack, stack_d2, best

    init = (
        jnp.zeros((), jnp.int32),
        box_distance2(bvh.node_lo[0], bvh.node_hi[0], p),
        jnp.zeros((), jnp.int32),
        jnp.zeros((D + 1,), jnp.int32),
        jnp.zeros((D + 1,), p.dtype),
        inf,
    )
    out = jax.lax.while_loop(lambda st: st[0] >= 0, step, init)
    return jnp.sqrt(out[5])
