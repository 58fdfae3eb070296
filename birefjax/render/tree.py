r"""Hierarchical point gather (Jensen & Buhler 2002, §4), fixed shapes under jit.

The same sum as :func:`birefjax.render.gather`,

    M(x_i) = Σ_j w_j Rd(|x_i − x_j|; a_j),

but samples far from a shading point are taken a cluster at a time. Jensen &
Buhler (*A Rapid Hierarchical Rendering Technique for Translucent
Materials*, SIGGRAPH 2002, §4) store the sample points in an octree and
treat a node as one point at its irradiance-weighted centroid P with the
summed weight when its solid angle seen from x is small,
ΔΩ = A/|x − P|² < ε; otherwise they descend.

**Our tree** (built once per sample set by :func:`build_sample_tree`; it
holds geometry only, no weights): the samples are sorted along a 3-D Morton
curve and cut into leaves of ``leaf_size`` consecutive samples; the number
of leaves is padded to a power of two, and level ℓ ≥ 1 merges pairs of
level-(ℓ − 1) nodes, so a node is a run of ``leaf_size · 2^ℓ`` consecutive
Morton-ordered samples. Each node stores its bounding sphere (centre c,
radius ρ) around its own samples.

**Per call** (:func:`gather_tree`): node weights W = Σ w_j, centroids
P = Σ|w_j| x_j / Σ|w_j| and per-sample arguments ā = Σ|w_j| a_j / Σ|w_j|
(e.g. the boundary's η_j) are summed level by level from ``weights``: O(M)
work, no rebuild and no recompilation for new light or material.

**Criterion** (conservative form of J&B's): a node is far from x when

    ΔΩ = ρ² / d_min² < ε,   d_min = |x − c| − ρ > 0,

where d_min is the nearest any of its samples can be (J&B use the area A
and the centroid distance; for a flat disc A = πρ², and d_min ≤ |x − P|).
A far node contributes W · Rd(|x − P|; ā). Every node that is not far is
opened; the leaves that are still not far are summed exactly, sample by
sample (the near field). ``accuracy`` is ε.

**Error of one far node** (Taylor expansion about the weighted centroid,
w_j ≥ 0, so the first-order term cancels): with δ_j = x_j − P, |δ_j| ≤ 2ρ,

    |Σ_j w_j Rd(|x − x_j|) − W Rd(|x − P|)| ≤ ½ W · 4ρ² · max|∇²Rd| ≈ 2 W κ ΔΩ Rd(d_min),

with κ = d²|∇²Rd|/Rd of the profile (κ = 12 for a d⁻³ tail, larger when it
also decays exponentially: κ ≈ (σ_tr d)² then, but then Rd(d_min) is small).
The per-sample argument adds ½ W ∂²Rd/∂a² var_w(a) + the mixed term; it is
zero when a is uniform within the node. So the error is first order in ε;
the tests measure it against the dense gather and its decrease with ε.

**Query blocks:** the shading points are sorted along a 3-D Morton curve
(in JAX, so traced points work) and cut into blocks of Q consecutive
points; each block walks the tree once. A node is far for the block when
it is far for every one of its queries (the criterion above, tested per
query as |x − c|² > ρ²(1 + 1/√ε)², no square root); otherwise it is opened
for all of them, so each query sees a partition at least as fine as its own
walk would give (the error bound holds per query). The far nodes are
evaluated for each query of the block, the near leaves as one dense
``(Q, capacity, B)`` block of pairs. Q = 1 is the per-query walk. The walk
reads only the geometry (centres, radii), never the weights: under
``vmap`` over channels or new weights it stays unbatched, so the channels
share one walk. :func:`default_query_block` picks Q from concrete points
(blocks about a leaf across); traced points default to Q = 1.

**Fixed shapes:** each block walks the levels top-down with at most
``capacity`` open nodes per level (``jnp.nonzero(size=capacity)``): a level
costs 2·capacity cluster evaluations per query and the near field capacity ·
``leaf_size`` pair evaluations, so one query costs
O(capacity · (log₂(M/leaf_size) + leaf_size)), independent of M apart from
the logarithm. A node that would open beyond the capacity is taken as a far
node instead (counted: ``return_overflow=True``); the default capacity is
sized from ε so that does not happen on surfaces sampled evenly. With
ε → 0 and capacity ≥ the number of leaves, every leaf is near and the sum
is the dense one (the in-program walk: traced query points, or an explicit
``capacity``).

**Interaction lists** (the fast path: :func:`plan_tree_gather` →
:class:`GatherPlan`, used whenever the query points are concrete or a plan
is passed): the same walk done once on the host in NumPy for all blocks,
with a block's bounding sphere in the test, yielding per block its far
nodes and near leaves. Blocks are grouped into a few buckets by list length
(a dynamic programme minimising the padded work), each padded only to its
own longest list, so the program evaluates the actual lists: no capacity,
no overflow, no wasted slots for opened or empty nodes. Nodes without an
``active`` sample (e.g. unlit) are left out. ``devices``: each bucket's
blocks are split evenly over a device mesh (``shard_map``, padded with
zero blocks), the tree and weights replicated. **Where the time went** in the
walk (cup 256², 31k samples, papers/jensen-buhler-2002.md): the fixed
``2·capacity`` slots of every level, sized for the worst query and mostly
opened or empty, each evaluated with the quadrupole (f, f′, f″ by nested
forward-mode autodiff); the lists evaluate only the far nodes taken (204 per
query on that cup, against 4 levels × 336 slots) and the near leaves (79 per
block of 32 queries).

Differentiable in ``weights`` and in anything ``profile_fn`` closes over
(material): the tree walk only selects indices (from geometry), the sums are
ordinary JAX arithmetic.

**Speed on CPU:** compile the enclosing program with
:func:`birefjax.render.gather_compiler_options` (YNNPACK fusion off), as the
renderer does for its gather stage: the walk ran 3.4× faster that way
(0.19 vs 0.65 s for 1024 queries on 2^16 sphere samples,
experiments/bench_tree.py).
"""

from __future__ import annotations

import functools
import hashlib
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._numerics import default_float
from ..errors import InputError
from ..parallel import batch_mesh, resolve_devices, split_batch

DEFAULT_ACCURACY = 0.2
DEFAULT_LEAF_SIZE = 16
DEFAULT_QUERY_BLOCK = 1  # traced query points (no spacing to measure): one query per walk; see default_query_block


def _morton_codes(points: np.ndarray) -> np.ndarray:
    """3-D Morton codes with 21 bits per axis (uint64)."""
    lo, hi = points.min(0), points.max(0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-300) * (2**21 - 1)).astype(np.uint64)
    code = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(21):
        for ax in range(3):
            code |= ((q[:, ax] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + ax)
    return code


def points_fingerprint(points) -> str:
    """SHA-1 of the points as float64 (identifies the sample set a tree was built for)."""
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    return hashlib.sha1(p.tobytes()).hexdigest()[:16]


class SampleTree(eqx.Module):
    """Geometry of a Morton-ordered binary cluster tree over a sample set.

    Built by :func:`build_sample_tree`; independent of weights, light and
    material. **Attributes:**

    - ``order``: ``(L·B,)`` int32 sample index of each slot in Morton order
      (padding slots repeat index 0); ``slot_mask``: ``(L·B,)`` 1 for a real
      sample, 0 for padding.
    - ``leaf_points``: ``(L, B, 3)`` sample positions per leaf, mm.
    - ``centers``, ``radii``: per level ℓ = 0 … ``n_levels`` − 1, the
      bounding spheres ``(L/2^ℓ, 3)`` and ``(L/2^ℓ,)`` (radius −1: empty).
    - static: ``n_samples`` M, ``leaf_size`` B, ``n_leaves`` L, ``n_levels``,
      ``fingerprint`` of the points (:func:`points_fingerprint`).
    """

    order: jax.Array
    slot_mask: jax.Array
    leaf_points: jax.Array
    centers: tuple
    radii: tuple
    n_samples: int = eqx.field(static=True)
    leaf_size: int = eqx.field(static=True)
    n_leaves: int = eqx.field(static=True)
    n_levels: int = eqx.field(static=True)
    fingerprint: str = eqx.field(static=True)


def build_sample_tree(sample_points, *, leaf_size: int = DEFAULT_LEAF_SIZE, dtype=None) -> SampleTree:
    """Build the cluster tree of ``sample_points`` ``(M, 3)`` (NumPy, once per sample set).

    ``leaf_size`` samples per leaf (static); ``dtype`` of the stored geometry
    defaults to the points' float dtype (or the default float). Cost
    O(M log M) on the host. See the module docstring for the layout.
    """
    pts = np.asarray(sample_points)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1:
        raise InputError(f"build_sample_tree: sample_points must be (M, 3) with M >= 1, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("build_sample_tree: sample_points contain NaN or inf")
    leaf_size = int(leaf_size)
    if leaf_size < 1:
        raise InputError(f"build_sample_tree: leaf_size must be >= 1, got {leaf_size}")
    if dtype is None:
        dtype = pts.dtype if np.issubdtype(pts.dtype, np.floating) else default_float()
    dtype = jnp.dtype(dtype)
    m = pts.shape[0]
    p64 = pts.astype(np.float64)
    perm = np.argsort(_morton_codes(p64), kind="stable")
    n_leaves = 1 << max(0, math.ceil(math.log2(math.ceil(m / leaf_size))))
    slots = n_leaves * leaf_size
    order = np.zeros(slots, dtype=np.int32)
    order[:m] = perm
    mask = np.zeros(slots, dtype=bool)
    mask[:m] = True
    sp = np.full((slots, 3), np.nan)
    sp[:m] = p64[perm]
    leaf_points = np.where(mask[:, None], sp, p64[perm[-1]][None, :]).reshape(n_leaves, leaf_size, 3)
    centers, radii = [], []
    n_levels = int(math.log2(n_leaves)) + 1
    for lev in range(n_levels):
        nodes = n_leaves >> lev
        blk = sp.reshape(nodes, -1, 3)
        has = mask.reshape(nodes, -1).any(1)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN (empty) nodes
            lo, hi = np.nanmin(blk, axis=1), np.nanmax(blk, axis=1)
            c = np.where(has[:, None], 0.5 * (lo + hi), 0.0)
            rad = np.nanmax(np.sqrt(((blk - c[:, None, :]) ** 2).sum(-1)), axis=1)
        # Round the radius up so the bounding sphere holds in the stored dtype too.
        rad = np.where(has, rad * (1 + 8 * np.finfo(dtype).eps) + 8 * np.finfo(dtype).tiny, -1.0)
        centers.append(jnp.asarray(c, dtype))
        radii.append(jnp.asarray(rad, dtype))
    return SampleTree(
        order=jnp.asarray(order),
        slot_mask=jnp.asarray(mask.astype(np.float64), dtype),
        leaf_points=jnp.asarray(leaf_points, dtype),
        centers=tuple(centers),
        radii=tuple(radii),
        n_samples=m,
        leaf_size=leaf_size,
        n_leaves=n_leaves,
        n_levels=n_levels,
        fingerprint=points_fingerprint(pts),
    )


def default_capacity(tree: SampleTree, accuracy: float) -> int:
    """Open nodes kept per level and query: enough for the nodes within
    ρ/√ε + ρ of a point on an evenly sampled surface: 16·(1 + 1/√ε)²
    (the most open nodes of any level, measured on a sphere with 2^15–2^18
    samples and ε = 0.1–0.5, was 8.5–11 × (1 + 1/√ε)²), at least 8, at most
    the number of leaves."""
    eps = float(accuracy)
    if eps <= 0:
        return tree.n_leaves
    k = int(math.ceil(16.0 * (1.0 + 1.0 / math.sqrt(eps)) ** 2))
    return int(min(tree.n_leaves, max(8, k)))


def default_query_block(query_points, tree: SampleTree) -> int:
    """Queries per walk (host, from concrete points): the largest Q in
    32, 16, …, 2 for which the median block of Q Morton-consecutive query
    points fits in a ball of 1.5 × the median leaf radius, else 1.
    A block then spans about a leaf, so the union of its queries' open nodes
    stays near one query's and the capacity holds (measured on the cup at
    256² with 31k samples: Q = 32 ran 1.6× faster than Q = 16, Q = 64
    slower and less accurate, papers/jensen-buhler-2002.md); sparse queries
    (spacing ≫ leaves) walk one at a time."""
    q = np.asarray(query_points, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(tree.radii[0], dtype=np.float64)
    rad = rad[rad > 0]
    if q.shape[0] < 2 or rad.size == 0:
        return 1
    q = q[np.argsort(_morton_codes(q), kind="stable")]
    leaf = float(np.median(rad))
    for qb in (32, 16, 8, 4, 2):
        nb = q.shape[0] // qb
        if nb == 0:
            continue
        blk = q[: nb * qb].reshape(nb, qb, 3)
        r = np.sqrt(((blk - blk.mean(1, keepdims=True)) ** 2).sum(-1)).max(1)
        if np.median(r) <= 1.5 * leaf:
            return qb
    return 1


def _aggregate(tree: SampleTree, w, args):
    """Per-level node sums: W, centroid P (|w|-weighted), argument means ā and
    the centred moments D = Σ w δ (3) and S = Σ w δδᵀ (6: xx yy zz xy xz yz),
    δ = x_j − P. Raw moments are taken about the root centre (less cancellation)."""
    origin = tree.centers[-1][0]
    ws = w[tree.order] * tree.slot_mask
    aw = jnp.abs(ws)
    u = tree.leaf_points.reshape(-1, 3) - origin
    uu = jnp.stack([u[:, 0] * u[:, 0], u[:, 1] * u[:, 1], u[:, 2] * u[:, 2], u[:, 0] * u[:, 1], u[:, 0] * u[:, 2], u[:, 1] * u[:, 2]], 1)
    # columns: W, |W|, |w|u (3), w u (3), w uu (6), |w| a_k; each summed per leaf on its own (a reduction
    # XLA fuses with its producer: the (M, 14) matrix is never formed; formed, it took 0.31 s at 2^20 samples)
    leaf_sum = lambda v: v.reshape((tree.n_leaves, tree.leaf_size) + v.shape[1:]).sum(1)
    cols = [ws[:, None], aw[:, None], aw[:, None] * u, ws[:, None] * u, ws[:, None] * uu] + [(aw * a[tree.order])[:, None] for a in args]
    x = jnp.concatenate([leaf_sum(c) for c in cols], axis=1)
    sums = [x]
    for _ in range(1, tree.n_levels):
        x = x.reshape(x.shape[0] // 2, 2, -1).sum(1)
        sums.append(x)
    out = []
    for lev, x in enumerate(sums):
        W, A = x[:, 0], x[:, 1]
        pos = A > 0
        safe = jnp.where(pos, A, jnp.ones_like(A))
        p = jnp.where(pos[:, None], x[:, 2:5] / safe[:, None], tree.centers[lev] - origin)
        m1, m2 = x[:, 5:8], x[:, 8:14]
        D = m1 - W[:, None] * p
        pp = jnp.stack([p[:, 0] * p[:, 0], p[:, 1] * p[:, 1], p[:, 2] * p[:, 2], p[:, 0] * p[:, 1], p[:, 0] * p[:, 2], p[:, 1] * p[:, 2]], 1)
        mp = jnp.stack(
            [
                2 * m1[:, 0] * p[:, 0], 2 * m1[:, 1] * p[:, 1], 2 * m1[:, 2] * p[:, 2],
                m1[:, 0] * p[:, 1] + p[:, 0] * m1[:, 1], m1[:, 0] * p[:, 2] + p[:, 0] * m1[:, 2], m1[:, 1] * p[:, 2] + p[:, 1] * m1[:, 2],
            ],
            1,
        )  # fmt: skip
        S = m2 - mp + W[:, None] * pp
        abar = tuple(jnp.where(pos, x[:, 14 + k] / safe, jnp.zeros_like(A)) for k in range(len(args)))
        out.append((W, p + origin, D, S, abar))
    return out


def _far_terms(y, W, D, S, abar, profile_fn, quadrupole, use_quad):
    """W f(r) − f′ ŷ·D + ½[f″ ŷᵀSŷ + (f′/r)(tr S − ŷᵀSŷ)], y = x − P (second-order
    Taylor); the correction only where ``use_quad`` (a node taken as far only
    because the capacity was full may be close: the monopole stays bounded).
    ``y``: its components ``(yx, yy, yz)`` (separate arrays: the component
    axis is never the vectorised one); the node moments broadcast against them."""
    yx, yy, yz = y
    r2 = yx * yx + yy * yy + yz * yz
    pos = r2 > 0
    r = jnp.sqrt(jnp.where(pos, r2, jnp.ones_like(r2)))
    g = lambda rr: profile_fn(rr, *abar)
    if not quadrupole:
        return W * g(jnp.where(pos, r, jnp.zeros_like(r)))
    one = jnp.ones_like(r)
    g1 = lambda rr: jax.jvp(g, (rr,), (one,))
    (f, f1), (_, f2) = jax.jvp(g1, (r,), (one,))
    hx, hy, hz = yx / r, yy / r, yz / r
    ySy = (
        S[..., 0] * hx * hx + S[..., 1] * hy * hy + S[..., 2] * hz * hz
        + 2 * (S[..., 3] * hx * hy + S[..., 4] * hx * hz + S[..., 5] * hy * hz)
    )  # fmt: skip
    trS = S[..., 0] + S[..., 1] + S[..., 2]
    yD = hx * D[..., 0] + hy * D[..., 1] + hz * D[..., 2]
    corr = -f1 * yD + 0.5 * (f2 * ySy + (f1 / r) * (trS - ySy))
    return W * f + jnp.where(pos & use_quad, corr, jnp.zeros_like(corr))


def _spread_bits(v):
    """10-bit integers → every third bit (3-D Morton interleave), uint32."""
    v = v.astype(jnp.uint32)
    v = (v | (v << 16)) & jnp.uint32(0x030000FF)
    v = (v | (v << 8)) & jnp.uint32(0x0300F00F)
    v = (v | (v << 4)) & jnp.uint32(0x030C30C3)
    return (v | (v << 2)) & jnp.uint32(0x09249249)


def _query_order(q):
    """Permutation of the query points along a 3-D Morton curve (10 bits per
    axis), so that consecutive queries are close: the walk's query blocks."""
    q = jax.lax.stop_gradient(q)
    lo, hi = jnp.min(q, axis=0), jnp.max(q, axis=0)
    span = jnp.where(hi > lo, hi - lo, jnp.ones_like(hi))
    u = jnp.clip(jnp.floor((q - lo) / span * 1023.0), 0, 1023).astype(jnp.int32)
    code = _spread_bits(u[:, 0]) | (_spread_bits(u[:, 1]) << 1) | (_spread_bits(u[:, 2]) << 2)
    return jnp.argsort(code)


def _walk(xb, geom, stats, offsets, leaves, n_args, eps, profile_fn, capacity, start, n_start, quadrupole):
    """M(x) for the queries ``xb`` ``(Q, 3)`` of one block (Q = 1: one query,
    the walk of the module docstring).

    A node is far for the block when it is far for each of its queries
    (ρ²/d_min² < ε); otherwise it is opened for all of them. ``geom``: one row per node of every level (level ℓ from
    ``offsets[ℓ]``): centre (3), radius — the walk reads nothing else, so it
    does not depend on the weights and channels share it (under ``vmap`` it
    stays unbatched). ``stats``: the same rows' W, P (3), D (3), S (6),
    ā (n_args). ``leaves``: ``(L, B, 4 + n_args)`` positions, weight,
    arguments. The inner levels start … 1 run as one ``lax.scan`` over
    2·capacity candidates, so the compiled program does not grow with depth;
    the near leaves are summed as one dense ``(Q, capacity, B)`` block
    (flattened to ``(Q, capacity · B)`` the walk ran 2.4–9× slower)."""
    dt = xb.dtype
    k2 = 2 * capacity
    xq = jax.lax.stop_gradient(xb)
    reach = jnp.where(eps > 0, (1 + jax.lax.rsqrt(jnp.where(eps > 0, eps, jnp.ones_like(eps)))) ** 2, jnp.full_like(eps, jnp.inf))

    def visit(cand, valid, lev):
        rows = offsets[lev] + cand
        g = geom[rows]  # (2K, 4)
        rad = g[:, 3]
        dc = xq[:, None, :] - g[None, :, 0:3]  # (Q, 2K, 3)
        # ρ²/(|x − c| − ρ)² < ε with |x − c| > ρ  ⇔  |x − c|² > ρ²(1 + 1/√ε)²: no square root
        far = (rad < 0) | jnp.all(jnp.sum(dc * dc, axis=-1) > rad * rad * reach, axis=0)
        opened = valid & ~far
        rank = jnp.cumsum(opened.astype(jnp.int32)) - 1
        overflow = opened & (rank >= capacity)
        take = valid & (far | overflow) & (rad >= 0)
        r = stats[rows]  # (2K, 13 + n_args)
        abar = tuple(r[:, 13 + k] for k in range(n_args))
        y = tuple(xb[:, None, k] - r[None, :, 1 + k] for k in range(3))
        val = _far_terms(y, r[:, 0], r[:, 4:7], r[:, 7:13], abar, profile_fn, quadrupole, far)
        acc = jnp.sum(jnp.where(take[None, :], val, jnp.zeros_like(val)), axis=1)
        keep = opened & ~overflow
        (idx,) = jnp.nonzero(keep, size=capacity, fill_value=0)
        ok = jnp.arange(capacity, dtype=jnp.int32) < jnp.sum(keep, dtype=jnp.int32)
        return acc, jnp.sum(overflow, dtype=jnp.int32), cand[idx], ok

    cand = jnp.minimum(jnp.arange(k2, dtype=jnp.int32), n_start - 1)
    valid = jnp.arange(k2) < n_start

    def step(carry, lev):
        acc, over, cand, valid = carry
        a, o, node, ok = visit(cand, valid, lev)
        cand = jnp.stack([2 * node, 2 * node + 1], axis=1).reshape(-1)
        return (acc + a, over + o, cand, jnp.repeat(ok, 2)), None

    carry = (jnp.zeros(xb.shape[:1], dt), jnp.zeros((), jnp.int32), cand, valid)
    if start > 0:
        carry, _ = jax.lax.scan(step, carry, jnp.arange(start, 0, -1, dtype=jnp.int32))
    acc, over, cand, valid = carry
    a, o, near, ok = visit(cand, valid, 0)
    leaf = leaves[near]  # (K, B, 4 + n_args): the near field, sample by sample
    d = xb[:, None, None, :] - leaf[None, :, :, 0:3]  # (Q, K, B, 3)
    rd = profile_fn(jnp.sqrt(jnp.sum(d * d, axis=-1)), *(leaf[:, :, 4 + k] for k in range(n_args)))
    wl = jnp.where(ok[:, None], leaf[:, :, 3], jnp.zeros_like(leaf[:, :, 3]))
    return acc + a + jnp.sum(wl * rd, axis=(1, 2)), over + o


@functools.partial(jax.jit, static_argnames=("profile_fn", "capacity", "chunk_queries", "quadrupole", "query_block"))
def _gather_tree_kernel(query_points, tree, weights, sample_args, eps, profile_fn, capacity, chunk_queries, quadrupole, query_block):
    stats = _aggregate(tree, weights, sample_args)
    n_args = len(sample_args)
    geom = jnp.concatenate([jnp.concatenate([tree.centers[lev], tree.radii[lev][:, None]], axis=1) for lev in range(tree.n_levels)], axis=0)
    node_stats = jnp.concatenate(
        [jnp.concatenate([W[:, None], P, D, S] + [a[:, None] for a in abar], axis=1) for (W, P, D, S, abar) in stats], axis=0
    )
    ws = weights[tree.order] * tree.slot_mask
    leaves = jnp.concatenate(
        [tree.leaf_points.reshape(-1, 3), ws[:, None]] + [a[tree.order][:, None] for a in sample_args], axis=1
    ).reshape(tree.n_leaves, tree.leaf_size, -1)
    start = 0
    while (tree.n_leaves >> start) > 2 * capacity:  # the first level visited has ≤ 2·capacity nodes
        start += 1
    n_start = tree.n_leaves >> start
    sizes = [tree.n_leaves >> lev for lev in range(tree.n_levels)]
    offsets = jnp.asarray(np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32))
    n = query_points.shape[0]
    qb = max(1, min(query_block, n))
    nb = -(-n // qb)
    cb = max(1, min(chunk_queries // qb, nb))  # blocks per lax.map step
    nb = -(-nb // cb) * cb
    perm = _query_order(query_points)
    q = query_points[perm]
    pad = nb * qb - n
    if pad:
        q = jnp.concatenate([q, jnp.repeat(q[-1:], pad, axis=0)], axis=0)
    blocks = q.reshape(nb, qb, 3)

    def one(xb):
        m, over = _walk(xb, geom, node_stats, offsets, leaves, n_args, eps, profile_fn, capacity, start, n_start, quadrupole)
        return m, jnp.broadcast_to(over, (qb,))

    shape = lambda a: a.reshape((nb // cb, cb) + a.shape[1:])
    out, over = jax.lax.map(jax.vmap(one), shape(blocks))
    inv = jnp.zeros((n,), jnp.int32).at[perm].set(jnp.arange(n, dtype=jnp.int32))
    return out.reshape(-1)[inv], over.reshape(-1)[inv]


def gather_tree(
    query_points,
    tree: SampleTree,
    weights,
    profile_fn,
    *,
    sample_args: tuple = (),
    accuracy: float = DEFAULT_ACCURACY,
    capacity: int | None = None,
    chunk_queries: int = 256,
    expansion: str = "quadrupole",
    query_block: int | None = None,
    sample_points=None,
    return_overflow: bool = False,
    plan: GatherPlan | None = None,
    active=None,
    devices=None,
):
    r"""$M_i \approx \sum_j w_j R_d(\lVert x_i - x_j\rVert; a_j)$ through the cluster tree.

    **Arguments:**

    - ``query_points``: ``(N, 3)`` shading points, mm.
    - ``tree``: :func:`build_sample_tree` of the M sample points.
    - ``weights``: ``(M,)`` sample weights w_j, or ``(M, C)`` (channels
      share ``profile_fn``; for a per-channel profile ``jax.vmap`` over
      channels yourself).
    - ``profile_fn``: ``profile_fn(r, *per_sample)`` elementwise, mm⁻², as in
      :func:`birefjax.render.gather`; finite for every r ≥ 0. Static (hashed
      by identity: pass the same function object to avoid recompiles) —
      material values are best passed through ``sample_args`` or closed
      over inside a jitted caller.
    - ``sample_args``: tuple of ``(M,)`` per-sample profile arguments
      (e.g. η_j); far nodes use their |w|-weighted mean.
    - ``accuracy``: ε of the criterion ρ²/d_min² < ε (module docstring);
      traced (a new value does not recompile when ``capacity`` is given).
      ε ≤ 0 makes every leaf near: the dense sum.
    - ``capacity`` (static): open nodes per level and query; default
      :func:`default_capacity` (from ε).
    - ``chunk_queries`` (static): queries per ``lax.map`` step (memory).
    - ``query_block`` (static): queries per walk (module docstring); None:
      :func:`default_query_block` for concrete points, 1 for traced ones.
    - ``sample_points``: optional ``(M, 3)`` points to check that ``tree``
      was built for them (fingerprint; skipped when traced).
    - ``return_overflow``: also return the ``(N,)`` int32 count of nodes
      taken as far only because the capacity was full (0: the criterion
      held everywhere; always 0 with interaction lists).
    - ``plan``: :func:`plan_tree_gather` of these query points (the lists,
      reused for every material and light; traced query points need it to
      avoid the in-program walk). None: for concrete query points and
      accuracy and no ``capacity``, the lists are built here on the host;
      otherwise the in-program walk with its fixed ``capacity`` runs.
    - ``active``: optional ``(M,)`` bool for the lists built here
      (:func:`plan_tree_gather`): samples outside it must have weight 0.
    - ``devices`` (:func:`birefjax.parallel.resolve_devices`: None →
      all local devices of the default backend, an int n → the first n, or a
      list of ``jax.Device``): the interaction lists' query blocks are split
      evenly over a one-axis device mesh (``jax.shard_map``; each bucket
      padded with zero blocks to a multiple of the device count; the tree,
      weights and query points replicated, the node table built on every
      device). A query's value is the one-device value to a few ulp: each
      block's arithmetic is the same, but XLA compiles a device's share (a
      shorter, possibly narrower ``lax.map``) as its own loop and now and
      then rounds a query 1 ulp apart (measured ≤ 1.2e-7 relative, float32).
      With several processes (``jax.distributed``) the default mesh spans
      the devices of every process: each process passes the same points,
      plan and weights and computes its own devices' blocks; the result is
      a global array (:func:`birefjax.parallel.to_host` gathers it). The
      in-program walk (traced points without a plan, or ``capacity``) is
      not split: it runs where it is called.

    The interaction lists and the walk give the same partition criterion;
    the lists are faster (no capacity slots: each block evaluates exactly
    its far nodes and near leaves).

    **Returns:** ``(N,)`` (or ``(N, C)``) gathered exitance, dtype of the
    inputs; with ``return_overflow`` a pair ``(M, overflow)``.
    """
    if not isinstance(tree, SampleTree):
        raise InputError(f"gather_tree: tree must be a SampleTree (build_sample_tree), got {type(tree).__name__}")
    q = jnp.asarray(query_points)
    if q.ndim != 2 or q.shape[1] != 3:
        raise InputError(f"gather_tree: query_points must be (N, 3), got shape {q.shape}")
    w = jnp.asarray(weights)
    if w.ndim not in (1, 2) or w.shape[0] != tree.n_samples:
        raise InputError(
            f"gather_tree: weights must be (M,) or (M, C) with M = {tree.n_samples} (the tree's sample count), got shape {w.shape}"
        )
    args = tuple(jnp.asarray(a) for a in sample_args)
    for k, a in enumerate(args):
        if a.shape != (tree.n_samples,):
            raise InputError(f"gather_tree: sample_args[{k}] must be ({tree.n_samples},), got shape {a.shape}")
    if sample_points is not None and not isinstance(sample_points, jax.core.Tracer):
        sp = np.asarray(sample_points)
        if sp.shape != (tree.n_samples, 3) or points_fingerprint(sp) != tree.fingerprint:
            raise InputError(
                f"gather_tree: tree was built for other sample points ({tree.n_samples} points, fingerprint "
                f"{tree.fingerprint}; got {sp.shape[0] if sp.ndim else 0} points, fingerprint {points_fingerprint(sp) if sp.ndim == 2 else '-'})"
            )
    if expansion not in ("monopole", "quadrupole"):
        raise InputError(f"gather_tree: expansion must be 'monopole' or 'quadrupole', got {expansion!r}")
    devs = resolve_devices(devices)
    traced = any(isinstance(a, jax.core.Tracer) for a in (query_points, tree.radii[0], accuracy))
    use_walk = plan is None and (traced or capacity is not None)
    if query_block is not None and int(query_block) < 1:
        raise InputError(f"gather_tree: query_block must be >= 1 (or None: automatic), got {query_block!r}")
    if capacity is None and not use_walk:
        capacity = 1  # unused: interaction lists
    if capacity is None:
        if isinstance(accuracy, jax.core.Tracer):
            raise InputError("gather_tree: a traced accuracy needs an explicit capacity")
        capacity = default_capacity(tree, accuracy)
    capacity = int(min(max(1, int(capacity)), tree.n_leaves))
    dt = jnp.result_type(q, w, tree.leaf_points)
    q = q.astype(dt)
    t = jax.tree_util.tree_map(lambda a: a.astype(dt) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    eps = jnp.asarray(accuracy, dt)
    eps = jnp.where(eps > 0, eps, jnp.zeros_like(eps))
    if query_block is None:
        concrete = not any(isinstance(a, jax.core.Tracer) for a in (query_points, tree.radii[0]))
        query_block = default_query_block(query_points, tree) if concrete else DEFAULT_QUERY_BLOCK
    quad = expansion == "quadrupole"
    if plan is not None:
        if not isinstance(plan, GatherPlan) or plan.n_queries != q.shape[0] or plan.tree_fingerprint != tree.fingerprint:
            raise InputError(
                f"gather_tree: plan was built for other points or another tree (plan: {getattr(plan, 'n_queries', '-')} queries, "
                f"tree {getattr(plan, 'tree_fingerprint', '-')}; here {q.shape[0]} queries, tree {tree.fingerprint})"
            )
    elif not use_walk:
        plan = plan_tree_gather(query_points, tree, accuracy=float(accuracy), query_block=query_block, active=active)
    if plan is not None:
        split = devs if len(devs) > 1 else None
        run = lambda wc: _gather_plan_kernel(q, t, wc.astype(dt), args, plan, profile_fn, int(chunk_queries), quad, split)
        over0 = jnp.zeros((q.shape[0],), jnp.int32)
        out = jax.vmap(run, in_axes=1, out_axes=1)(w) if w.ndim == 2 else run(w)
        return (out, over0) if return_overflow else out
    run = lambda wc: _gather_tree_kernel(q, t, wc.astype(dt), args, eps, profile_fn, capacity, int(chunk_queries), quad, int(query_block))
    if w.ndim == 2:
        out, over = jax.vmap(run, in_axes=1, out_axes=(1, 0))(w)
        over = over[0]
    else:
        out, over = run(w)
    return (out, over) if return_overflow else out


# ---------------------------------------------------------------------------
# Interaction lists for concrete shading points (the fast path)
# ---------------------------------------------------------------------------

PLAN_BUCKETS = 4  # blocks grouped by list length, each group padded to its own longest list


class GatherPlan(eqx.Module):
    r"""Interaction lists of concrete shading points against a :class:`SampleTree`.

    The walk of :func:`gather_tree` reads only geometry, so for shading
    points known on the host (a camera's visible pixels) it can be done
    once, in NumPy, and reused for every new material and light: per block
    of Q Morton-consecutive points the far nodes (rows of the per-level
    node table, taken as one cluster) and the near leaves (summed sample by
    sample). Built by :func:`plan_tree_gather`. Blocks are grouped into
    ``PLAN_BUCKETS`` buckets by list length and each bucket is padded to its
    own longest lists, so the fixed shapes follow the actual lists, not a
    worst-case capacity; padding entries point at an all-zero node / leaf.

    - ``slots``: per bucket ``(nb_b, Q)`` int32 query index of each slot;
    - ``far``: per bucket ``(nb_b, F_b)`` int32 node-table rows;
    - ``near``: per bucket ``(nb_b, K_b)`` int32 leaf indices;
    - ``inv``: ``(N,)`` int32 position of each query in the concatenated
      flattened slots;
    - static: ``n_queries``, ``query_block``, ``accuracy``,
      ``tree_fingerprint``, ``n_far`` and ``n_near`` (list entries per query,
      summed over blocks × Q: the work), ``n_dropped`` (nodes left out
      because none of their samples is active).
    """

    slots: tuple
    far: tuple
    near: tuple
    inv: jax.Array
    n_queries: int = eqx.field(static=True)
    query_block: int = eqx.field(static=True)
    accuracy: float = eqx.field(static=True)
    tree_fingerprint: str = eqx.field(static=True)
    n_far: int = eqx.field(static=True)
    n_near: int = eqx.field(static=True)
    n_dropped: int = eqx.field(static=True)


def _node_active_counts(tree: SampleTree, active) -> list:
    """Active samples per node and level (host): an all-true mask counts the samples."""
    mask = np.asarray(tree.slot_mask) > 0
    if active is not None:
        a = np.asarray(active, bool).reshape(-1)
        if a.shape != (tree.n_samples,):
            raise InputError(f"plan_tree_gather: active must be ({tree.n_samples},) bool, got shape {np.shape(active)}")
        mask = mask & a[np.asarray(tree.order)]
    x = mask.reshape(tree.n_leaves, tree.leaf_size).sum(1)
    out = [x]
    for _ in range(1, tree.n_levels):
        x = x.reshape(-1, 2).sum(1)
        out.append(x)
    return out


def plan_tree_gather(query_points, tree: SampleTree, *, accuracy: float = DEFAULT_ACCURACY, query_block: int | None = None,
                     active=None) -> GatherPlan:
    r"""The interaction lists of :func:`gather_tree` for concrete ``query_points`` (host, NumPy).

    Same criterion as the in-program walk (module docstring), tested for a
    whole block at once through its bounding sphere (centre b, radius β):
    a node (c, ρ) is far for every query of the block when
    |b − c| − β > ρ(1 + 1/√ε), since then each query x has
    |x − c| ≥ |b − c| − β, i.e. ρ²/d_min(x)² < ε. Otherwise it is opened
    (its children are tested) or, at the leaves, summed exactly. So each
    query sees a partition at least as fine as its own walk: the error
    bound holds per query, and no node is ever taken as far for lack of
    room (no capacity, no overflow).

    ``active``: optional ``(M,)`` bool; nodes with no active sample are
    left out altogether. Exact when the weights of inactive samples are 0
    (e.g. samples the light does not reach); the caller guarantees that.
    ``query_block``: None → :func:`default_query_block`. Cost O(N/Q · list
    length) host work; the result depends on geometry only (and ``active``),
    so one plan serves every material and light of a camera.
    """
    q = np.asarray(query_points, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3 or q.shape[0] < 1:
        raise InputError(f"plan_tree_gather: query_points must be (N, 3) with N >= 1, got shape {q.shape}")
    eps = float(accuracy)
    qb = default_query_block(q, tree) if query_block is None else int(query_block)
    if qb < 1:
        raise InputError(f"plan_tree_gather: query_block must be >= 1 (or None: automatic), got {query_block!r}")
    n = q.shape[0]
    qb = max(1, min(qb, n))
    perm = np.argsort(_morton_codes(q), kind="stable")
    nb = -(-n // qb)
    slot_q = np.concatenate([perm, np.repeat(perm[-1:], nb * qb - n)]).reshape(nb, qb)
    pts = q[slot_q]  # (nb, Q, 3)
    lo, hi = pts.min(1), pts.max(1)
    bc = 0.5 * (lo + hi)
    br = np.sqrt(((pts - bc[:, None, :]) ** 2).sum(-1)).max(1) * (1 + 1e-12)
    reach = 1.0 + 1.0 / math.sqrt(eps) if eps > 0 else math.inf
    counts = _node_active_counts(tree, active)
    centers = [np.asarray(c, np.float64) for c in tree.centers]
    radii = [np.asarray(r, np.float64) for r in tree.radii]
    sizes = [tree.n_leaves >> lev for lev in range(tree.n_levels)]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    top = tree.n_levels - 1
    cb = np.arange(nb, dtype=np.int64)
    cn = np.zeros(nb, dtype=np.int64)
    far_b, far_r, near_b, near_l = [], [], [], []
    dropped = 0
    for lev in range(top, -1, -1):
        keep = counts[lev][cn] > 0
        dropped += int((~keep).sum())
        cb, cn = cb[keep], cn[keep]
        rho = radii[lev][cn]
        dist = np.sqrt(((bc[cb] - centers[lev][cn]) ** 2).sum(-1))
        far = dist - br[cb] > rho * reach
        far_b.append(cb[far])
        far_r.append(offsets[lev] + cn[far])
        cb, cn = cb[~far], cn[~far]
        if lev == 0:
            near_b.append(cb)
            near_l.append(cn)
        else:
            cb, cn = np.repeat(cb, 2), (2 * cn[:, None] + np.arange(2)).reshape(-1)
    far_b, far_r = np.concatenate(far_b), np.concatenate(far_r)
    near_b, near_l = np.concatenate(near_b), np.concatenate(near_l)
    n_rows = int(sum(sizes))
    nf = np.bincount(far_b, minlength=nb)
    nn = np.bincount(near_b, minlength=nb)
    # Buckets of blocks with similar list lengths (cost per block ≈ far + leaf_size · near pairs per query).
    cost = nf + tree.leaf_size * nn
    order = np.argsort(cost, kind="stable")
    edges = _bucket_edges(cost[order], PLAN_BUCKETS)
    fo = np.argsort(far_b, kind="stable")
    no = np.argsort(near_b, kind="stable")
    f_start = np.concatenate([[0], np.cumsum(nf)])
    n_start = np.concatenate([[0], np.cumsum(nn)])
    far_sorted, near_sorted = far_r[fo], near_l[no]
    slots_t, far_t, near_t = [], [], []
    pos = np.empty(nb * qb, dtype=np.int64)  # position of each (block, slot) in the concatenated output
    base = 0
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        blk = order[a:b]
        F = max(1, int(nf[blk].max()))
        K = max(1, int(nn[blk].max()))
        fa = np.full((blk.size, F), n_rows, dtype=np.int32)  # row n_rows: the all-zero node
        ka = np.full((blk.size, K), tree.n_leaves, dtype=np.int32)  # leaf n_leaves: the all-zero leaf
        for i, j in enumerate(blk):
            fa[i, : nf[j]] = far_sorted[f_start[j] : f_start[j + 1]]
            ka[i, : nn[j]] = near_sorted[n_start[j] : n_start[j + 1]]
        slots_t.append(jnp.asarray(slot_q[blk].astype(np.int32)))
        far_t.append(jnp.asarray(fa))
        near_t.append(jnp.asarray(ka))
        pos[(blk[:, None] * qb + np.arange(qb)).reshape(-1)] = base + np.arange(blk.size * qb)
        base += blk.size * qb
    inv = np.empty(n, dtype=np.int64)
    flat_q = slot_q.reshape(-1)
    inv[flat_q[::-1]] = pos[::-1]  # first slot of each query (padding repeats come later)
    return GatherPlan(
        slots=tuple(slots_t), far=tuple(far_t), near=tuple(near_t), inv=jnp.asarray(inv.astype(np.int32)),
        n_queries=n, query_block=qb, accuracy=eps, tree_fingerprint=tree.fingerprint,
        n_far=int(nf.sum() * qb), n_near=int(nn.sum() * qb), n_dropped=dropped,
    )


def _bucket_edges(sorted_cost, k: int, grid: int = 64) -> np.ndarray:
    """Split points of ascending ``sorted_cost`` into at most ``k`` runs that
    minimise the padded work Σ_runs length × last cost (dynamic programme over
    ``grid`` + 1 candidate cuts): a few long lists (blocks across a Morton
    jump) get a bucket of their own instead of padding a quarter of the blocks."""
    n = sorted_cost.size
    cand = np.unique(np.concatenate([np.linspace(0, n, grid + 1).astype(np.int64), [n]]))
    c = len(cand)
    best = np.full((k + 1, c), np.inf)
    arg = np.zeros((k + 1, c), dtype=np.int64)
    best[0, 0] = 0.0
    for b in range(1, k + 1):
        for j in range(1, c):
            i = np.arange(j)
            v = best[b - 1, i] + (cand[j] - cand[i]) * sorted_cost[cand[j] - 1]
            t = int(np.argmin(v))
            best[b, j], arg[b, j] = v[t], t
    b = int(np.argmin(best[1:, c - 1])) + 1
    cuts, j = [c - 1], c - 1
    while b > 0:
        j = arg[b, j]
        cuts.append(j)
        b -= 1
    return np.unique(cand[np.asarray(cuts)])


def _plan_block(xb, far_rows, near_leaves, node_stats, leaves, n_args, profile_fn, quadrupole):
    """M(x) for the queries ``xb`` ``(Q, 3)`` of one block from its lists."""
    r = node_stats[far_rows]  # (F, 13 + n_args)
    abar = tuple(r[:, 13 + k] for k in range(n_args))
    use = jnp.ones(r.shape[:1], bool)
    y = tuple(xb[:, None, k] - r[None, :, 1 + k] for k in range(3))  # (Q, F) each
    val = _far_terms(y, r[:, 0], r[:, 4:7], r[:, 7:13], abar, profile_fn, quadrupole, use)
    leaf = leaves[near_leaves]  # (K, 4 + n_args, B): columns x, y, z, w, a_k of each leaf
    d2 = sum((xb[:, k, None, None] - leaf[None, :, k, :]) ** 2 for k in range(3))  # (Q, K, B)
    rd = profile_fn(jnp.sqrt(d2), *(leaf[:, 4 + k, :] for k in range(n_args)))
    return jnp.sum(val, axis=1) + jnp.sum(leaf[:, 3, :] * rd, axis=(1, 2))


def _plan_tables(tree, weights, sample_args):
    """The rows the lists index: ``node_stats`` ``(rows + 1, 13 + n_args)``
    (W, P, D, S, ā of every node of every level, then the all-zero padding
    row) and ``leaves`` ``(L + 1, 4 + n_args, B)`` (positions, weight,
    arguments of each leaf, then the all-zero padding leaf)."""
    stats = _aggregate(tree, weights, sample_args)
    n_args = len(sample_args)
    node_stats = jnp.concatenate(
        [jnp.concatenate([W[:, None], P, D, S] + [a[:, None] for a in abar], axis=1) for (W, P, D, S, abar) in stats], axis=0
    )
    # The padding row: a real node's position and arguments (finite profile) with W = D = S = 0.
    pad_row = node_stats[-1:] * jnp.concatenate([jnp.zeros((1, 1)), jnp.ones((1, 3)), jnp.zeros((1, 9)), jnp.ones((1, n_args))], axis=1).astype(node_stats.dtype)
    node_stats = jnp.concatenate([node_stats, pad_row], axis=0)
    ws = weights[tree.order] * tree.slot_mask
    leaves = jnp.concatenate(
        [jnp.moveaxis(tree.leaf_points, 2, 1), ws.reshape(tree.n_leaves, 1, -1)]
        + [a[tree.order].reshape(tree.n_leaves, 1, -1) for a in sample_args], axis=1
    )  # (L, 4 + n_args, B): structure of arrays per leaf
    pad_leaf = leaves[:1].at[:, 3, :].set(0)
    return node_stats, jnp.concatenate([leaves, pad_leaf], axis=0)


def _pad_blocks(slots, far, near, multiple, zero_row, zero_leaf):
    """A bucket's block count padded to a multiple of ``multiple`` with whole
    padding blocks (outputs dropped): query 0 against the zero node / leaf."""
    pad = (-slots.shape[0]) % multiple
    if not pad:
        return slots, far, near
    return (jnp.concatenate([slots, jnp.zeros((pad,) + slots.shape[1:], slots.dtype)], axis=0),
            jnp.concatenate([far, jnp.full((pad, far.shape[1]), zero_row, far.dtype)], axis=0),
            jnp.concatenate([near, jnp.full((pad, near.shape[1]), zero_leaf, near.dtype)], axis=0))


def _bucket_chunk(n_blocks, n_devices, qb, chunk_queries):
    """Blocks per ``lax.map`` step of a bucket of ``n_blocks`` blocks split
    over ``n_devices``: each device's share L = ⌈n_blocks / n_devices⌉ runs
    in T = ⌈L / c⌉ steps (c = ``chunk_queries // qb``) of ⌈L / T⌉ blocks, so
    the padding is under T blocks per device (the last buckets hold few,
    long blocks: padding them to a multiple of devices × c would double
    the costliest work)."""
    share = -(-max(1, n_blocks) // n_devices)
    steps = -(-share // max(1, chunk_queries // qb))
    return -(-share // steps)


def _plan_buckets(query_points, node_stats, leaves, buckets, n_args, profile_fn, quadrupole, chunks):
    """Per bucket ``(slots, far, near)`` (block count a multiple of its entry
    of ``chunks``) → its ``(blocks · Q,)`` sums, ``lax.map`` over ``chunks``
    blocks at a time."""
    outs = []
    for (slots, far, near), cb in zip(buckets, chunks, strict=True):
        one = jax.vmap(lambda s, f, k: _plan_block(query_points[s], f, k, node_stats, leaves, n_args, profile_fn, quadrupole))
        shape = lambda a, cb=cb: a.reshape((a.shape[0] // cb, cb) + a.shape[1:])
        out = jax.lax.map(lambda blk, one=one: one(*blk), (shape(slots), shape(far), shape(near)))
        outs.append(out.reshape(-1))
    return tuple(outs)


@functools.partial(jax.jit, static_argnames=("profile_fn", "chunk_queries", "quadrupole", "devices"))
def _gather_plan_kernel(query_points, tree, weights, sample_args, plan, profile_fn, chunk_queries, quadrupole, devices=None):
    """The lists' sums on one device (``devices`` None) or split over
    ``devices``: each bucket's blocks are padded to a multiple of (devices ×
    blocks per step, :func:`_bucket_chunk`) and cut evenly over a one-axis
    mesh (:func:`birefjax.parallel.split_batch`, ``shard_map``); the node
    table and the leaves are built from the replicated tree and weights
    (O(M), behind an optimisation barrier, replicated: no collective). A
    block's arithmetic is that of one device, so are the sums, to a few
    ulp (a device's ``lax.map`` over its share is its own compiled loop)."""
    n_args = len(sample_args)
    qb = plan.query_block
    zero_row = sum(tree.n_leaves >> lev for lev in range(tree.n_levels))  # the padding row of _plan_tables
    nd = 1 if devices is None else len(devices)
    chunks = tuple(_bucket_chunk(s.shape[0], nd, qb, chunk_queries) for s in plan.slots)
    buckets = tuple(_pad_blocks(s, f, k, nd * cb, zero_row, tree.n_leaves)
                    for s, f, k, cb in zip(plan.slots, plan.far, plan.near, chunks, strict=True))

    tables = jax.lax.optimization_barrier(_plan_tables(tree, weights, sample_args))
    body = lambda q, tab, bk: _plan_buckets(q, *tab, bk, n_args, profile_fn, quadrupole, chunks)
    if devices is None:
        outs = body(query_points, tables, buckets)
    else:
        # replicated in and out: the partitioner neither splits the O(M) tables nor pulls a caller's
        # sharding (e.g. of the per-pixel factors the sums multiply) back into the lists
        rep = NamedSharding(batch_mesh(devices), PartitionSpec())
        query_points, tables = jax.lax.with_sharding_constraint((query_points, tables), rep)
        outs = split_batch(body, devices, (False, False, True))(query_points, tables, buckets)
        outs = jax.lax.with_sharding_constraint(outs, rep)
    return jnp.concatenate([o[: s.shape[0] * qb] for o, s in zip(outs, plan.slots, strict=True)])[plan.inv]
