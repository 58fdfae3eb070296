"""BVH queries for many lanes at once, in structure-of-arrays form.

The photon walk inside a mesh (:func:`birefjax.montecarlo.simulate_mesh`)
asks, at every flush, thousands of lanes for their nearest-surface distance
and their closest hit along a ray. :func:`nearest_surface_distance` and
:func:`birefjax.geometry.bvh.traverse` are one-ray loops: vmapped, they carry
``(B, 3)`` points and ``(B, L, 3, 3)`` leaf corners whose minor axes of 3
XLA:CPU does not vectorise (measured 14 ms for 2 048 nearest-surface queries
on a 12-triangle cube, ≈ 1 µs per lane and node). Here every lane field is
one ``(B,)`` array, each step gathers a lane's table row (all corners of
its leaf, both child boxes: one contiguous row per lane, transposed into
``(B,)`` rows; measured 2.7× faster than gathering column by column), and
the rest of the step is element-wise arithmetic on ``(B,)`` arrays.

Same tree, same visiting order (depth first, nearer child first, the fixed
stack of ``D + 1`` node ids as one-hot selects) and the same tests
(:func:`birefjax.geometry.bvh.sheared_test`, the watertight test of Woop,
Benthin & Wald, JCGT 2(1), 2013; the point–triangle distance of
:func:`birefjax.geometry.nearest.triangle_distance2`) as the one-ray
functions. A lane that is not ``active`` starts finished (no node visited).
The loop runs until the slowest lane finishes (the lanes share it).
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .bvh import BVH, _box_test, _cast, _safe_inv, ray_setup, sheared_test
from .nearest import box_distance2, triangle_distance2

__all__ = ["LaneBVH", "lane_bvh", "nearest_distance_lanes", "closest_hit_lanes"]


class LaneBVH(eqx.Module):
    """The node tables of a :class:`~birefjax.geometry.bvh.BVH`, one row per node.

    - ``root_lo``, ``root_hi``: ``(3,)`` root box, mm.
    - ``child_boxes``: ``(max(2**D - 1, 1), 12)``: row k holds the boxes
      ``(lo, hi)`` of the children of internal node k (``BVH.child_boxes``).
    - ``leaf_verts``: ``(2**D, 9 L)``: column ``9 j + 3 c + i`` is coordinate
      i of corner c of slot j of each leaf.
    - ``leaf_faces``: ``(2**D, L)`` face ids, ``-1`` padding.
    - ``depth`` (static): ``D``.
    """

    root_lo: jax.Array
    root_hi: jax.Array
    child_boxes: jax.Array
    leaf_verts: jax.Array
    leaf_faces: jax.Array
    depth: int = eqx.field(static=True)

    @property
    def leaf_size(self) -> int:
        return int(self.leaf_faces.shape[1])


def lane_bvh(bvh: BVH, dtype=None) -> LaneBVH:
    """The tables of ``bvh`` in lane form (optionally cast to ``dtype``)."""
    if dtype is not None:
        bvh = _cast(bvh, jnp.dtype(dtype))
    nl, leaf = bvh.leaf_faces.shape
    return LaneBVH(
        root_lo=bvh.node_lo[0], root_hi=bvh.node_hi[0], child_boxes=bvh.child_boxes,
        leaf_verts=bvh.leaf_verts.reshape(nl, 9 * leaf), leaf_faces=bvh.leaf_faces,
        depth=bvh.depth,
    )


def _corners(lb: LaneBVH, v, j):
    """Corners of slot ``j`` from the gathered rows ``v`` (9 L, B): three
    3-tuples of (B,) rows."""
    return tuple(tuple(v[9 * j + 3 * c + i] for i in range(3)) for c in range(3))


def _descend(lb: LaneBVH, live, node, sp, stack, stack_key, h0, h1, k0, k1):
    """Stack update shared by both queries: into the nearer hit child (the
    farther pushed), the only hit child, or pop (``-1`` when empty). ``k0``,
    ``k1``: the children's keys (entry distance, squared box distance)."""
    slots = jnp.arange(lb.depth + 1, dtype=jnp.int32)[:, None]
    c0 = 2 * node + 1
    first = k0 <= k1
    near, far = jnp.where(first, c0, c0 + 1), jnp.where(first, c0 + 1, c0)
    near_k, far_k = jnp.where(first, k0, k1), jnp.where(first, k1, k0)
    both = h0 & h1
    one = h0 ^ h1
    put = both[None] & (slots == sp[None])
    stack = jnp.where(put, far[None], stack)
    stack_key = jnp.where(put, far_k[None], stack_key)
    sp = sp + both.astype(jnp.int32)
    pop = ~(both | one)
    at_top = slots == (sp - 1)[None]
    popped = jnp.max(jnp.where(at_top, stack, -1), axis=0)
    popped_k = jnp.max(jnp.where(at_top, stack_key, -jnp.inf), axis=0)
    sp = sp - (pop & (sp > 0)).astype(jnp.int32)
    node = jnp.where(both, near, jnp.where(one, jnp.where(h0, c0, c0 + 1), popped)).astype(jnp.int32)
    node = jnp.where(live, node, -1)
    node_k = jnp.where(both, near_k, jnp.where(one, jnp.where(h0, k0, k1), popped_k))
    return node, node_k, sp, stack, stack_key


def _init(lb: LaneBVH, start, key0, dtype):
    b = start.shape[0]
    return (
        jnp.where(start, 0, -1).astype(jnp.int32), key0, jnp.zeros((b,), jnp.int32),
        jnp.zeros((lb.depth + 1, b), jnp.int32), jnp.zeros((lb.depth + 1, b), dtype),
    )


def _leaf_rows(lb: LaneBVH, node):
    n_int = 2**lb.depth - 1
    leaf = jnp.clip(node - n_int, 0, lb.leaf_faces.shape[0] - 1)
    return node >= n_int, lb.leaf_verts[leaf].T, lb.leaf_faces[leaf].T


def _child_rows(lb: LaneBVH, node):
    row = lb.child_boxes[jnp.clip(node, 0, lb.child_boxes.shape[0] - 1)].T
    return row[0:3], row[3:6], row[6:9], row[9:12]


class _Query(NamedTuple):
    """One query kind as four lane-wise functions: ``setup`` (inputs → per-lane
    constants), ``init`` (constants, active → state), ``step`` (constants,
    state → state; ``state[0]`` the node, ``-1`` when finished) and
    ``result`` (state → outputs)."""

    setup: Callable
    init: Callable
    step: Callable
    result: Callable


def _nearest_query(lb: LaneBVH) -> _Query:
    def setup(x):
        return tuple(jax.lax.stop_gradient(c) for c in x[:3])

    def init(p, active):
        d_root = box_distance2(lb.root_lo, lb.root_hi, p)
        return _init(lb, active, d_root, p[0].dtype) + (jnp.full_like(d_root, jnp.inf),)

    def step(p, state):
        node, node_d2, sp, stack, stack_d2, best = state
        inf = jnp.asarray(jnp.inf, best.dtype)
        live = node >= 0
        open_ = live & (node_d2 < best)
        is_leaf, v, faces = _leaf_rows(lb, node)
        dmin = inf
        for j in range(lb.leaf_size):
            a, b, c = _corners(lb, v, j)
            dmin = jnp.minimum(dmin, jnp.where(faces[j] >= 0, triangle_distance2(p, a, b, c), inf))
        best = jnp.where(is_leaf & open_, jnp.minimum(best, dmin), best)
        lo0, hi0, lo1, hi1 = _child_rows(lb, node)
        d0, d1 = box_distance2(lo0, hi0, p), box_distance2(lo1, hi1, p)
        inner = ~is_leaf & open_
        node, node_d2, sp, stack, stack_d2 = _descend(
            lb, live, node, sp, stack, stack_d2, inner & (d0 < best), inner & (d1 < best), d0, d1
        )
        return node, node_d2, sp, stack, stack_d2, best

    return _Query(setup, init, step, lambda st: (jnp.sqrt(st[5]),))


def _hit_query(lb: LaneBVH) -> _Query:
    def setup(x):
        o = tuple(jax.lax.stop_gradient(c) for c in x[0:3])
        d = tuple(jax.lax.stop_gradient(c) for c in x[3:6])
        return o, tuple(_safe_inv(c) for c in d), ray_setup(d), x[6]

    def init(consts, active):
        o, inv_d, _, t_max = consts
        t_root, hit_root = _box_test(lb.root_lo, lb.root_hi, o, inv_d, jnp.zeros((), t_max.dtype), t_max)
        return _init(lb, active & hit_root, t_root, t_max.dtype) + (t_max, jnp.full(t_max.shape, -1, jnp.int32))

    def step(consts, state):
        o, inv_d, ray, _ = consts
        node, node_t, sp, stack, stack_t, best_t, best_id = state
        t_min = jnp.zeros((), best_t.dtype)
        live = node >= 0
        open_ = live & (node_t <= best_t)  # a popped node may lie beyond a later hit
        is_leaf, v, faces = _leaf_rows(lb, node)
        hit_leaf = is_leaf & open_
        for j in range(lb.leaf_size):
            a, b, c = (tuple(q[i] - o[i] for i in range(3)) for q in _corners(lb, v, j))
            t, _, _, valid = sheared_test(ray, a, b, c)
            found = hit_leaf & valid & (faces[j] >= 0) & (t > t_min) & (t < best_t)
            best_t = jnp.where(found, t, best_t)
            best_id = jnp.where(found, faces[j], best_id)
        lo0, hi0, lo1, hi1 = _child_rows(lb, node)
        tn0, h0 = _box_test(lo0, hi0, o, inv_d, t_min, best_t)
        tn1, h1 = _box_test(lo1, hi1, o, inv_d, t_min, best_t)
        inner = ~is_leaf & open_
        node, node_t, sp, stack, stack_t = _descend(lb, live, node, sp, stack, stack_t, h0 & inner, h1 & inner, tn0, tn1)
        return node, node_t, sp, stack, stack_t, best_t, best_id

    return _Query(setup, init, step, lambda st: (st[5], st[6]))


def _run(query: _Query, inputs, active):
    """All active lanes side by side until the slowest finishes."""
    c = query.setup(inputs)
    out = jax.lax.while_loop(lambda st: jnp.any(st[0] >= 0), lambda st: query.step(c, st), query.init(c, active))
    return query.result(out)


def _run_queued(query: _Query, inputs, active, width: int, refill_every: int):
    """The active lanes as a queue served by ``width`` query slots with lane
    refilling (as :func:`birefjax.geometry.bvh.traverse_many`): every
    ``refill_every`` steps a finished slot writes its outputs and takes the
    next queued lane, so the loop costs about the summed node visits over
    ``width``, not ``B`` times the slowest lane's. Outputs of lanes not
    active are those of an inactive lane of :func:`_run`."""
    b = active.shape[0]
    w = max(1, min(int(width), b))
    order = jnp.nonzero(active, size=b, fill_value=b - 1)[0]
    count = jnp.sum(active, dtype=jnp.int32)
    parked = jnp.asarray(b + w, jnp.int32)
    gather = lambda q: tuple(x[order[jnp.minimum(q, b - 1)]] for x in inputs)
    pos = jnp.arange(w, dtype=jnp.int32)
    x = gather(pos)
    st = query.init(query.setup(x), pos < count)
    outs = _run(query, inputs, jnp.zeros((b,), bool))  # the inactive outputs
    pos = jnp.where(pos < count, pos, parked)

    def body(carry):
        pos, x, st, nxt, outs = carry
        c = query.setup(x)
        st = jax.lax.fori_loop(0, refill_every, lambda _, s: query.step(c, s), st)
        done = (st[0] < 0) & (pos < count)
        tgt = jnp.where(done, order[jnp.minimum(pos, b - 1)], b)
        outs = tuple(o.at[tgt].set(r, mode="drop") for o, r in zip(outs, query.result(st), strict=True))
        new = nxt + jnp.cumsum(done, dtype=jnp.int32) - 1
        take = done & (new < count)
        pos = jnp.where(done, jnp.where(take, new, parked), pos)
        x = tuple(jnp.where(take, a, y) for a, y in zip(gather(new), x, strict=True))
        fresh = query.init(query.setup(x), take)
        st = jax.tree_util.tree_map(lambda a, y: jnp.where(take, a, y), fresh, st)
        return pos, x, st, nxt + jnp.sum(done, dtype=jnp.int32), outs

    carry = (pos, x, st, jnp.asarray(w, jnp.int32), outs)
    return jax.lax.while_loop(lambda c: jnp.any(c[0] < count), body, carry)[4]


def _dispatch(query, inputs, active, queue_width, refill_every):
    if queue_width is None:
        return _run(query, inputs, active)
    return _run_queued(query, inputs, active, queue_width, refill_every)


def nearest_distance_lanes(lb: LaneBVH, point, active, *, queue_width=None, refill_every: int = 4):
    """Distance (mm) from each lane's point to the nearest triangle
    (:func:`birefjax.geometry.nearest_surface_distance` per lane).

    ``point``: a 3-tuple of ``(B,)`` arrays (or ``(3, B)``); ``active``:
    ``(B,)`` bool, the lanes to query (others return ``inf``). With
    ``queue_width``, the active lanes are served by that many slots with lane
    refilling every ``refill_every`` steps (same results). Not
    differentiable."""
    inputs = tuple(point[i] for i in range(3))
    return _dispatch(_nearest_query(lb), inputs, active, queue_width, refill_every)[0]


def closest_hit_lanes(lb: LaneBVH, origin, direction, t_max, active, *, queue_width=None, refill_every: int = 4):
    """Closest triangle hit ``0 < t < t_max`` along each lane's ray
    (:func:`birefjax.geometry.bvh.traverse` per lane).

    ``origin``, ``direction``: 3-tuples of ``(B,)`` arrays (or ``(3, B)``);
    ``t_max``: scalar or ``(B,)``; ``active``: lanes to cast (others return
    ``(t_max, -1)``); ``queue_width``, ``refill_every``: as
    :func:`nearest_distance_lanes`. Returns ``(t, face)``, ``face = -1`` on a
    miss. Not differentiable."""
    dtype = origin[0].dtype
    t_max = jnp.broadcast_to(jnp.asarray(t_max, dtype), origin[0].shape)
    inputs = tuple(origin[i] for i in range(3)) + tuple(direction[i] for i in range(3)) + (t_max,)
    return _dispatch(_hit_query(lb), inputs, active, queue_width, refill_every)
