"""Bounding volume hierarchy: built once in NumPy, traversed in jitted JAX.

**Layout.** A complete, implicit binary tree of depth ``D`` (node ``k`` has
children ``2k + 1`` and ``2k + 2``; nodes ``2**D - 1 …`` are the ``2**D``
leaves). It is built top-down by median splits: at every level each node's
triangles are sorted by centroid along the longest axis of the node's
centroid box and cut in half by count, so leaf ``j`` holds the triangles
``[floor(j F / 2**D), floor((j + 1) F / 2**D))`` of the final order and every
leaf has at most ``leaf_size`` triangles. No child pointers are stored, the
tree is balanced (depth ``⌈log2(F / leaf_size)⌉``), and the whole build is a
``D``-fold ``np.lexsort`` (0.4 s for 10⁴ and 2 s for 10⁵ triangles on the
shared 2-core machine, corner normals included).

**Traversal** (:func:`traverse`) is a depth-first, front-to-back walk in one
``lax.while_loop`` with a fixed stack of ``D + 1`` node ids: memory is
``O(D)`` per ray and cost ``O(log F)`` for typical rays, never a dense
rays × triangles array. Each iteration visits one node: a leaf tests its
triangles, an internal node tests its two child boxes (Williams et al. 2005
slab test, with the ``1 + 2γ₃`` far-distance guard of Ize 2013) and descends
into the nearer. :func:`traverse_many` runs many rays with lane refilling
(a finished lane takes the next ray), which avoids the idle lanes of a plain
vmap of the loop.

**Triangle test** (:func:`triangle_test`): the watertight test of Woop,
Benthin & Wald, "Watertight ray/triangle intersection", JCGT 2(1), 2013: the
ray is permuted (largest direction component → z) and sheared to +z, then
the 2-D edge functions ``U, V, W`` of the sheared vertices decide inside
versus outside. Two triangles sharing an edge evaluate that edge's function
from the same sheared vertices with opposite sign, so a ray through a shared
edge or vertex hits at least one of them (no leaks); edge functions within a
few ulps of zero count as zero so the property survives FMA contraction.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import default_float
from .mesh import Mesh

__all__ = ["BVH", "build_bvh", "traverse", "traverse_many", "triangle_test", "sheared_test", "RaySetup", "ray_setup"]


class BVH(eqx.Module):
    """A built BVH (arrays are leaves of the pytree; shapes are static).

    **Attributes:**

    - ``node_lo``, ``node_hi``: ``(2**(D+1) - 1, 3)`` node boxes, mm (padded
      outward by a few ulps so that the slab test is conservative).
    - ``child_boxes``: ``(max(2**D - 1, 1), 12)``: for internal node ``k`` the
      boxes of its children ``(lo, hi)`` of ``2k + 1`` then of ``2k + 2`` in one
      row (one contiguous gather per traversal step).
    - ``leaf_faces``: ``(2**D, L)`` original face ids per leaf, ``-1`` padding.
    - ``leaf_verts``: ``(2**D, L, 3, 3)`` corner positions in leaf order.
    - ``tri_verts``: ``(F, 3, 3)`` corner positions in the mesh's face order.
    - ``tri_normals``: ``(F, 3, 3)`` per-corner shading normals
      (:meth:`Mesh.corner_normals`).
    - ``scale``: scalar, the largest absolute coordinate (for offsets), mm.
    - ``depth`` (static): ``D``; ``n_faces`` (static): ``F``.
    """

    node_lo: jax.Array
    node_hi: jax.Array
    child_boxes: jax.Array
    leaf_faces: jax.Array
    leaf_verts: jax.Array
    tri_verts: jax.Array
    tri_normals: jax.Array
    scale: jax.Array
    depth: int = eqx.field(static=True)
    n_faces: int = eqx.field(static=True)

    @property
    def leaf_size(self) -> int:
        return int(self.leaf_faces.shape[1])

    @property
    def n_internal(self) -> int:
        return 2**self.depth - 1


def build_bvh(
    mesh: Mesh,
    *,
    leaf_size: int = 4,
    dtype=None,
    crease_angle: float = math.radians(40.0),
) -> BVH:
    """Build a :class:`BVH` over ``mesh`` (NumPy; done once per mesh).

    **Arguments:**

    - ``mesh``: the triangle mesh (mm).
    - ``leaf_size``: most triangles per leaf (``≥ 1``).
    - ``dtype``: float dtype of the stored arrays (default: the default
      float under the current x64 flag). Rays of another dtype are handled by
      casting the BVH to the ray dtype inside the jitted caller.
    - ``crease_angle``: radians; see :meth:`Mesh.corner_normals`.
    """
    dtype = jnp.dtype(dtype) if dtype is not None else default_float()
    tris = mesh.triangles()
    F = tris.shape[0]
    if F == 0:
        raise ValueError("build_bvh: mesh has no faces")
    leaf_size = max(int(leaf_size), 1)
    D = max(0, math.ceil(math.log2(F / leaf_size))) if F > leaf_size else 0
    NL = 2**D
    cent = tris.mean(axis=1)
    perm = np.arange(F)
    for d in range(D):
        nseg = 2**d
        bnd = (np.arange(nseg + 1) * F) // nseg
        seg = np.repeat(np.arange(nseg), np.diff(bnd))
        c = cent[perm]
        lo = np.minimum.reduceat(c, bnd[:-1], axis=0)
        hi = np.maximum.reduceat(c, bnd[:-1], axis=0)
        axis = np.argmax(hi - lo, axis=1)
        key = c[np.arange(F), axis[seg]]
        perm = perm[np.lexsort((key, seg))]

    bnd = (np.arange(NL + 1) * F) // NL
    counts = np.diff(bnd)
    L = int(counts.max())
    slot = np.arange(F) - np.repeat(bnd[:-1], counts)
    leaf_of = np.repeat(np.arange(NL), counts)
    leaf_faces = np.full((NL, L), -1, dtype=np.int32)
    leaf_faces[leaf_of, slot] = perm

    tris_c = tris.astype(dtype).astype(np.float64)  # boxes of the stored values
    scale = float(np.max(np.abs(tris_c)))
    pad = 16 * float(np.finfo(dtype).eps) * max(scale, 1.0)
    tlo, thi = tris_c.min(axis=1)[perm], tris_c.max(axis=1)[perm]
    n_nodes = 2 * NL - 1
    node_lo = np.empty((n_nodes, 3))
    node_hi = np.empty((n_nodes, 3))
    node_lo[NL - 1 :] = np.minimum.reduceat(tlo, bnd[:-1], axis=0)
    node_hi[NL - 1 :] = np.maximum.reduceat(thi, bnd[:-1], axis=0)
    for d in range(D - 1, -1, -1):
        idx = 2**d - 1 + np.arange(2**d)
        node_lo[idx] = np.minimum(node_lo[2 * idx + 1], node_lo[2 * idx + 2])
        node_hi[idx] = np.maximum(node_hi[2 * idx + 1], node_hi[2 * idx + 2])
    node_lo -= pad
    node_hi += pad

    if NL > 1:
        child_boxes = np.concatenate(
            [node_lo[1::2], node_hi[1::2], node_lo[2::2], node_hi[2::2]], axis=1
        )
    else:
        child_boxes = np.concatenate([node_lo, node_hi, node_lo, node_hi], axis=1)

    leaf_verts = np.zeros((NL, L, 3, 3))
    leaf_verts[leaf_of, slot] = tris[perm]
    corner_n = mesh.corner_normals(crease_angle)
    as_j = lambda x: jnp.asarray(x, dtype=dtype)
    return BVH(
        node_lo=as_j(node_lo),
        node_hi=as_j(node_hi),
        child_boxes=as_j(child_boxes),
        leaf_faces=jnp.asarray(leaf_faces),
        leaf_verts=as_j(leaf_verts),
        tri_verts=as_j(tris),
        tri_normals=as_j(corner_n),
        scale=as_j(scale),
        depth=D,
        n_faces=F,
    )


# --------------------------------------------------------------------------
# Ray / triangle (Woop, Benthin & Wald 2013)
# --------------------------------------------------------------------------


class RaySetup(eqx.Module):
    """Per-ray constants of the watertight test: permutation and shear."""

    kx: jax.Array
    ky: jax.Array
    kz: jax.Array
    sx: jax.Array
    sy: jax.Array
    sz: jax.Array


def _xyz(v):
    """The three components of a vector: ``v[..., i]`` of an array, or the
    entries of a tuple of arrays (structure-of-arrays lanes)."""
    return tuple(v) if isinstance(v, tuple) else (v[..., 0], v[..., 1], v[..., 2])


def _pick(v, k):
    """``v[..., k]`` for a traced ``k`` in {0, 1, 2} (exact selects); ``v`` an
    array with last axis 3 or a tuple of three arrays."""
    v0, v1, v2 = _xyz(v)
    return jnp.where(k == 0, v0, jnp.where(k == 1, v1, v2))


def ray_setup(direction) -> RaySetup:
    """Permutation (largest |d| component → z, winding kept) and shear
    ``S = (d_x/d_z, d_y/d_z, 1/d_z)`` of Woop et al. 2013, §2. ``direction``:
    ``(3,)`` or a tuple of three equal-shape arrays (one per component)."""
    ad = tuple(jnp.abs(c) for c in _xyz(direction))
    kz = jnp.where((ad[0] >= ad[1]) & (ad[0] >= ad[2]), 0, jnp.where(ad[1] >= ad[2], 1, 2))
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = _pick(direction, kz)
    swap = dz < 0
    kx, ky = jnp.where(swap, ky, kx), jnp.where(swap, kx, ky)
    dz_safe = jnp.where(dz == 0, jnp.ones_like(dz), dz)  # d == 0 only for a zero direction
    return RaySetup(kx, ky, kz, _pick(direction, kx) / dz_safe, _pick(direction, ky) / dz_safe, 1 / dz_safe)


def triangle_test(ray: RaySetup, origin, verts, *, edge_eps: float = 4.0):
    """Watertight ray/triangle test for ``verts`` ``(..., 3, 3)`` (corner, xyz).

    Returns ``(t, b1, b2, valid)`` with ``p = (1 − b1 − b2) v0 + b1 v1 + b2 v2``
    and ``p = origin + t d``; ``valid`` says the ray's line crosses the
    triangle (either side; ``t`` unchecked against a range). An edge function
    with ``|E| ≤ edge_eps · ulp`` of its two products counts as zero (on the
    edge). Near-edge-on triangles (``|det|`` within the same rounding) are
    rejected, which in a closed mesh the neighbouring faces make up for.
    """
    rel = verts - origin[..., None, :]
    return sheared_test(ray, rel[..., 0, :], rel[..., 1, :], rel[..., 2, :], edge_eps=edge_eps)


def sheared_test(ray: RaySetup, a, b, c, *, edge_eps: float = 4.0):
    """:func:`triangle_test` on the corners ``a, b, c`` given relative to the
    ray origin (arrays with last axis 3, or tuples of three arrays)."""
    U, V, W, T, det, valid = _sheared_parts(ray, a, b, c, edge_eps)
    det_safe = jnp.where(valid, det, jnp.ones_like(det))
    t = T / det_safe
    return t, V / det_safe, W / det_safe, valid


def sheared_distance(ray: RaySetup, a, b, c, active, *, edge_eps: float = 4.0):
    """The ``t`` of :func:`sheared_test` where the test is ``valid`` and
    ``active``, ``inf`` elsewhere (the same arithmetic). The division comes
    last, so XLA keeps the test in one fusion with the division rather than
    repeating it in each consumer of the mask."""
    _, _, _, T, det, valid = _sheared_parts(ray, a, b, c, edge_eps)
    ok = valid & active
    return jnp.where(ok, T, jnp.inf) / jnp.where(ok, det, jnp.ones_like(det))


def _sheared_parts(ray: RaySetup, a, b, c, edge_eps):
    """Edge functions ``U, V, W``, ``T``, ``det`` and ``valid`` of the
    watertight test (``t = T / det`` where valid)."""
    eps = edge_eps * jnp.finfo(_xyz(a)[0].dtype).eps

    def shear(p):
        pz = _pick(p, ray.kz)
        return _pick(p, ray.kx) - ray.sx * pz, _pick(p, ray.ky) - ray.sy * pz, ray.sz * pz

    ax, ay, az = shear(a)
    bx, by, bz = shear(b)
    cx, cy, cz = shear(c)
    # Edge functions (2-D cross products), Woop et al. eq. in §3.
    p1, p2 = cx * by, cy * bx
    q1, q2 = ax * cy, ay * cx
    r1, r2 = bx * ay, by * ax
    U, V, W = p1 - p2, q1 - q2, r1 - r2
    eU = eps * (jnp.abs(p1) + jnp.abs(p2))
    eV = eps * (jnp.abs(q1) + jnp.abs(q2))
    eW = eps * (jnp.abs(r1) + jnp.abs(r2))
    neg = (U < -eU) | (V < -eV) | (W < -eW)
    pos = (U > eU) | (V > eV) | (W > eW)
    det = U + V + W
    valid = ~(neg & pos) & (jnp.abs(det) > eU + eV + eW)
    T = U * az + V * bz + W * cz
    return U, V, W, T, det, valid


# --------------------------------------------------------------------------
# Traversal
# --------------------------------------------------------------------------


def _safe_inv(d):
    big = jnp.asarray(jnp.finfo(d.dtype).max ** 0.5, d.dtype)
    nz = d != 0
    return jnp.where(nz, 1 / jnp.where(nz, d, jnp.ones_like(d)), jnp.where(jnp.signbit(d), -big, big))


def _box_test(lo, hi, origin, inv_d, t_min, t_max):
    """Slab test for one box ``(3,)``: ``(t_near, hit)`` for the ray segment
    ``[t_min, t_max]``; the far distance is scaled by ``1 + 2γ₃`` (Ize 2013)
    so that rounding never culls a box the ray touches."""
    # per axis (indexing works alike on (3,) arrays and on 3-tuples / (3, B)
    # rows of lanes)
    t0 = [(lo[i] - origin[i]) * inv_d[i] for i in range(3)]
    t1 = [(hi[i] - origin[i]) * inv_d[i] for i in range(3)]
    mn = [jnp.minimum(a, b) for a, b in zip(t0, t1, strict=True)]
    mx = [jnp.maximum(a, b) for a, b in zip(t0, t1, strict=True)]
    t_near = jnp.maximum(jnp.maximum(mn[0], mn[1]), jnp.maximum(mn[2], t_min))
    t_far = jnp.minimum(jnp.minimum(mx[0], mx[1]), mx[2])
    eps = jnp.finfo(t_far.dtype).eps
    t_far = t_far * (1 + 6 * eps / (1 - 3 * eps))
    return t_near, (t_near <= t_far) & (t_near <= t_max)


def _cast(bvh: BVH, dtype) -> BVH:
    if bvh.node_lo.dtype == dtype:
        return bvh
    return jax.tree_util.tree_map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, bvh
    )


def _init_state(bvh: BVH, origin, inv_d, t_min, t_max):
    """Traversal state of one ray: (node, node_t, sp, stack, stack_t, best_t,
    best_id, steps); the root is entered if the ray meets its box."""
    D = bvh.depth
    t0, hit0 = _box_test(bvh.node_lo[0], bvh.node_hi[0], origin, inv_d, t_min, t_max)
    return (
        jnp.where(hit0, 0, -1).astype(jnp.int32),
        t0,
        jnp.zeros((), jnp.int32),
        jnp.zeros((D + 1,), jnp.int32),
        jnp.zeros((D + 1,), origin.dtype),
        t_max,
        jnp.full((), -1, jnp.int32),
        jnp.zeros((), jnp.int32),
    )


def _step(bvh: BVH, origin, inv_d, ray: RaySetup, t_min, state):
    """One traversal step of one ray: a leaf tests its triangles, an internal
    node tests both child boxes, goes to the nearer and pushes the farther;
    with no child hit the stack is popped (``node = -1`` when empty)."""
    D = bvh.depth
    n_int = bvh.n_internal
    n_rows = bvh.child_boxes.shape[0]
    n_leaves = bvh.leaf_faces.shape[0]
    node, node_t, sp, stack, stack_t, best_t, best_id, steps = state
    live = node >= 0
    active = live & (node_t <= best_t)  # a popped node may lie beyond a later hit
    is_leaf = node >= n_int
    # Leaf: test its triangles.
    leaf = jnp.clip(node - n_int, 0, n_leaves - 1)
    ids = bvh.leaf_faces[leaf]
    t, _, _, valid = triangle_test(ray, origin, bvh.leaf_verts[leaf])
    valid = valid & (ids >= 0) & (t > t_min) & (t < best_t) & is_leaf & active
    t_l = jnp.where(valid, t, jnp.inf)
    j = jnp.argmin(t_l)
    found = valid[j]
    best_t = jnp.where(found, t_l[j], best_t)
    best_id = jnp.where(found, ids[j], best_id)
    # Internal: test both child boxes (one contiguous row).
    row = bvh.child_boxes[jnp.clip(node, 0, n_rows - 1)]
    c0 = 2 * node + 1
    c1 = c0 + 1
    tn0, h0 = _box_test(row[0:3], row[3:6], origin, inv_d, t_min, best_t)
    tn1, h1 = _box_test(row[6:9], row[9:12], origin, inv_d, t_min, best_t)
    h0 = h0 & ~is_leaf & active
    h1 = h1 & ~is_leaf & active
    left_first = tn0 <= tn1
    near = jnp.where(left_first, c0, c1)
    far = jnp.where(left_first, c1, c0)
    near_t = jnp.where(left_first, tn0, tn1)
    far_t = jnp.where(left_first, tn1, tn0)
    both = h0 & h1
    one = h0 ^ h1
    one_id = jnp.where(h0, c0, c1)
    one_t = jnp.where(h0, tn0, tn1)
    # Stack as one-hot selects (a scatter/gather per step is far slower
    # under vmap on CPU).
    slots = jnp.arange(D + 1, dtype=jnp.int32)
    put = both & (slots == sp)
    stack = jnp.where(put, far, stack)
    stack_t = jnp.where(put, far_t, stack_t)
    sp = sp + both.astype(jnp.int32)
    # Otherwise pop.
    pop = ~(both | one)
    at_top = slots == sp - 1
    can_pop = sp > 0
    popped = jnp.max(jnp.where(at_top, stack, -1))  # -1 when empty
    popped_t = jnp.max(jnp.where(at_top, stack_t, -jnp.inf))
    sp = sp - (pop & can_pop).astype(jnp.int32)
    node = jnp.where(both, near, jnp.where(one, one_id, popped)).astype(jnp.int32)
    node = jnp.where(live, node, -1)
    node_t = jnp.where(both, near_t, jnp.where(one, one_t, popped_t))
    return node, node_t, sp, stack, stack_t, best_t, best_id, steps + live.astype(jnp.int32)


def _prepare(bvh, origin, direction, t_min, t_max):
    origin = jax.lax.stop_gradient(origin)
    direction = jax.lax.stop_gradient(direction)
    dtype = origin.dtype
    bvh = _cast(bvh, dtype)
    return bvh, origin, direction, jnp.asarray(t_min, dtype), jnp.asarray(t_max, dtype)


def _done(state, any_hit):
    node, best_id = state[0], state[6]
    done = node < 0
    if any_hit:
        done = done | (best_id >= 0)
    return done


def traverse(
    bvh: BVH, origin, direction, t_min, t_max, *, any_hit: bool = False, with_steps: bool = False
):
    """Closest (or, with ``any_hit``, any) triangle hit with ``t_min < t < t_max``.

    One ray; vmap for many (or use :func:`traverse_many`). Not
    differentiable (the loop runs on ``stop_gradient`` inputs);
    :func:`birefjax.geometry.intersect` recomputes the hit differentiably on
    the returned triangle. Returns ``(t, face_id)``, ``face_id = -1`` and
    ``t = t_max`` on a miss; with ``with_steps`` also the number of loop
    iterations (nodes visited).
    """
    bvh, origin, direction, t_min, t_max = _prepare(bvh, origin, direction, t_min, t_max)
    inv_d = _safe_inv(direction)
    ray = ray_setup(direction)
    init = _init_state(bvh, origin, inv_d, t_min, t_max)
    out = jax.lax.while_loop(
        lambda st: ~_done(st, any_hit),
        lambda st: _step(bvh, origin, inv_d, ray, t_min, st),
        init,
    )
    if with_steps:
        return out[5], out[6], out[7]
    return out[5], out[6]


def traverse_many(
    bvh: BVH,
    origins,
    directions,
    t_min=0.0,
    t_max=jnp.inf,
    *,
    lanes: int = 1024,
    any_hit: bool = False,
    refill_every: int = 4,
):
    """:func:`traverse` for ``(n, 3)`` rays with lane refilling.

    ``lanes`` rays are traversed side by side in one ``while_loop``; when a
    lane finishes, its result is written out and it takes the next unstarted
    ray (in input order), so no lane idles while a slow ray of its batch
    finishes, which is what a plain vmap (every lane runs as many steps as the
    slowest ray) wastes. Lanes are refilled every ``refill_every`` steps
    (a finished lane idles at most that many steps; refilling costs about as
    much as a step). Memory ``O(lanes · depth + n)``. Returns
    ``(t, face_id)`` of shape ``(n,)`` (``t_max`` / ``-1`` on a miss).
    """
    origins = jnp.asarray(origins)
    bvh, origins, directions, t_min, t_max = _prepare(bvh, origins, directions, t_min, t_max)
    n = origins.shape[0]
    t_max = jnp.broadcast_to(t_max, (n,))  # per ray
    W = max(1, min(int(lanes), n))
    vinit = jax.vmap(lambda o, i, tm: _init_state(bvh, o, i, t_min, tm))
    vstep = jax.vmap(lambda o, i, r, st: _step(bvh, o, i, r, t_min, st))
    o0 = origins[:W]
    d0 = directions[:W]
    inv0 = jax.vmap(_safe_inv)(d0)
    carry = (
        jnp.arange(W, dtype=jnp.int32),  # ray id per lane (n = parked)
        o0,
        d0,
        inv0,
        t_max[:W],
        vinit(o0, inv0, t_max[:W]),
        jnp.asarray(W, jnp.int32),  # next unstarted ray
        t_max,
        jnp.full((n,), -1, jnp.int32),
    )

    def cond(c):
        return jnp.any(c[0] < n)

    def body(c):
        ray_id, o, d, inv_d, tm, st, nxt, out_t, out_id = c
        ray = jax.vmap(ray_setup)(d)
        st = jax.lax.fori_loop(0, max(int(refill_every), 1), lambda _, x: vstep(o, inv_d, ray, x), st)
        done = _done(st, any_hit) & (ray_id < n)
        tgt = jnp.where(done, ray_id, n)
        out_t = out_t.at[tgt].set(st[5], mode="drop")
        out_id = out_id.at[tgt].set(st[6], mode="drop")
        # Refill finished lanes with the next rays, in input order.
        rank = jnp.cumsum(done.astype(jnp.int32), dtype=jnp.int32) - 1
        new_id = nxt + rank
        take = done & (new_id < n)
        ray_id = jnp.where(done, jnp.where(take, new_id, n), ray_id)
        src = jnp.clip(new_id, 0, n - 1)
        o = jnp.where(take[:, None], origins[src], o)
        d = jnp.where(take[:, None], directions[src], d)
        tm = jnp.where(take, t_max[src], tm)
        inv_d = jnp.where(take[:, None], jax.vmap(_safe_inv)(d), inv_d)
        fresh = vinit(o, inv_d, tm)
        st = jax.tree_util.tree_map(
            lambda a, b: jnp.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, st
        )
        # Lanes with no ray left stay parked (node = -1).
        st = (jnp.where(ray_id >= n, -1, st[0]),) + st[1:]
        nxt = nxt + jnp.sum(done.astype(jnp.int32), dtype=jnp.int32)
        return ray_id, o, d, inv_d, tm, st, nxt, out_t, out_id

    out = jax.lax.while_loop(cond, body, carry)
    return out[7], out[8]
