r"""Interaction lists: the tree walk done once on the host for concrete shading points.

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

Host-side preparation of the renderer's gather (once per camera, mesh and
light; reused for every material): before the gather stage compiles,
:func:`birefjax.render.render_image` knows the visible shading points and
the shadowed irradiance E_j of every sample (both concrete, independent of
the material). Two exact reductions follow:

- **Unlit samples are left out.** The gather weight of sample j is
  T_j E_j A_j (Jensen & Buhler 2002, M_o(x) = Σ_j R_d(|x − x_j|) E_j A_j),
  so a sample with E_j = 0 in every channel (facing away from the light or
  in shadow) adds exactly nothing: the dense gather runs over the lit
  subset (:func:`birefjax.render.gather.lit_subset`), the tree gather drops
  every cluster without a lit sample from its interaction lists
  (:func:`plan_tree_gather` ``active=``). On the 256² paper cup 11 003 of
  31 488 samples are lit.
- **The lists are built once** for these points (:func:`cached_plan`, keyed
  on the points, tree, lit mask, ε and block size), so a re-render with new
  material values only aggregates the cluster moments and sums.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from ...errors import InputError
from ...parallel import batch_mesh, split_batch
from .build import DEFAULT_ACCURACY, SampleTree, default_query_block, morton_codes
from .moments import cluster_moments, far_field, node_table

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
    eps = float(accuracy)
    reach = 1.0 + 1.0 / math.sqrt(eps) if eps > 0 else math.inf
    slot_q, bc, br, qb = query_blocks(q, tree, query_block, "plan_tree_gather")
    counts = _node_active_counts(tree, active)
    radii = [np.asarray(r, np.float64) for r in tree.radii]
    far_fn = lambda lev, cb, cn, dist: (dist - br[cb] > radii[lev][cn] * reach, None)
    far_b, far_r, _, near_b, near_l, dropped = walk_lists(tree, bc, counts, far_fn)
    n_rows = sum(tree.n_leaves >> lev for lev in range(tree.n_levels))
    slots_t, far_t, near_t, _, inv = pack_lists(slot_q, far_b, far_r, near_b, near_l, n_rows, tree, q.shape[0])
    return GatherPlan(
        slots=slots_t, far=far_t, near=near_t, inv=inv,
        n_queries=q.shape[0], query_block=qb, accuracy=eps, tree_fingerprint=tree.fingerprint,
        n_far=int(far_b.size * qb), n_near=int(near_b.size * qb), n_dropped=dropped,
    )


def query_blocks(q, tree: SampleTree, query_block, who: str, normals=None):
    """Concrete query points ``q`` ``(N, 3)`` cut into Morton-consecutive
    blocks (with ``normals``: by position and normal, :func:`morton_codes`):
    ``(slot_q (nb, Q) query index per slot, block centres (nb, 3),
    radii (nb,), Q)``; the last block padded by repeating its last query."""
    if q.ndim != 2 or q.shape[1] != 3 or q.shape[0] < 1:
        raise InputError(f"{who}: query_points must be (N, 3) with N >= 1, got shape {q.shape}")
    qb = default_query_block(q, tree) if query_block is None else int(query_block)
    if qb < 1:
        raise InputError(f"{who}: query_block must be >= 1 (or None: automatic), got {query_block!r}")
    n = q.shape[0]
    qb = max(1, min(qb, n))
    perm = np.argsort(morton_codes(q, normals), kind="stable")
    nb = -(-n // qb)
    slot_q = np.concatenate([perm, np.repeat(perm[-1:], nb * qb - n)]).reshape(nb, qb)
    pts = q[slot_q]  # (nb, Q, 3)
    lo, hi = pts.min(1), pts.max(1)
    bc = 0.5 * (lo + hi)
    br = np.sqrt(((pts - bc[:, None, :]) ** 2).sum(-1)).max(1) * (1 + 1e-12)
    return slot_q, bc, br, qb


def walk_lists(tree: SampleTree, bc, counts, far_fn):
    """The host walk, top-down for all blocks at once: at each level the
    (block, node) pairs with an active sample (``counts``) are tested by
    ``far_fn(lev, blocks, nodes, centre distance) -> (far, tag or None)``;
    far nodes go to the lists (node-table row, tag), the others are opened,
    at the leaves summed exactly. Returns ``(far_b, far_r, far_tag or None,
    near_b, near_l, n_dropped)``."""
    nb = bc.shape[0]
    centers = [np.asarray(c, np.float64) for c in tree.centers]
    sizes = [tree.n_leaves >> lev for lev in range(tree.n_levels)]
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    cb = np.arange(nb, dtype=np.int64)
    cn = np.zeros(nb, dtype=np.int64)
    far_b, far_r, far_t, near_b, near_l = [], [], [], [], []
    dropped = 0
    for lev in range(tree.n_levels - 1, -1, -1):
        keep = counts[lev][cn] > 0
        dropped += int((~keep).sum())
        cb, cn = cb[keep], cn[keep]
        dist = np.sqrt(((bc[cb] - centers[lev][cn]) ** 2).sum(-1))
        far, tag = far_fn(lev, cb, cn, dist)
        far_b.append(cb[far])
        far_r.append(offsets[lev] + cn[far])
        if tag is not None:
            far_t.append(tag[far])
        cb, cn = cb[~far], cn[~far]
        if lev == 0:
            near_b.append(cb)
            near_l.append(cn)
        else:
            cb, cn = np.repeat(cb, 2), (2 * cn[:, None] + np.arange(2)).reshape(-1)
    tags = np.concatenate(far_t) if far_t else None
    return np.concatenate(far_b), np.concatenate(far_r), tags, np.concatenate(near_b), np.concatenate(near_l), dropped


def pack_lists(slot_q, far_b, far_r, near_b, near_l, n_rows, tree, n, far_tag=None):
    """The walk's flat lists (block of each far node-table row / near leaf)
    packed into :data:`PLAN_BUCKETS` buckets of blocks with similar list
    lengths, each padded to its own longest lists (row ``n_rows``: the
    all-zero node; leaf ``tree.n_leaves``: the all-zero leaf). ``far_tag``:
    optional per far entry bool packed alike (False in the padding).
    Returns per bucket ``(slots, far, near, tags)`` tuples and ``inv``."""
    nb, qb = slot_q.shape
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
    tag_sorted = None if far_tag is None else np.asarray(far_tag, bool)[fo]
    slots_t, far_t, near_t, tag_t = [], [], [], []
    pos = np.empty(nb * qb, dtype=np.int64)  # position of each (block, slot) in the concatenated output
    base = 0
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        blk = order[a:b]
        F = max(1, int(nf[blk].max()))
        K = max(1, int(nn[blk].max()))
        fa = np.full((blk.size, F), n_rows, dtype=np.int32)  # row n_rows: the all-zero node
        ka = np.full((blk.size, K), tree.n_leaves, dtype=np.int32)  # leaf n_leaves: the all-zero leaf
        ta = np.zeros((blk.size, F), dtype=bool)
        for i, j in enumerate(blk):
            fa[i, : nf[j]] = far_sorted[f_start[j] : f_start[j + 1]]
            ka[i, : nn[j]] = near_sorted[n_start[j] : n_start[j + 1]]
            if tag_sorted is not None:
                ta[i, : nf[j]] = tag_sorted[f_start[j] : f_start[j + 1]]
        slots_t.append(jnp.asarray(slot_q[blk].astype(np.int32)))
        far_t.append(jnp.asarray(fa))
        near_t.append(jnp.asarray(ka))
        tag_t.append(jnp.asarray(ta))
        pos[(blk[:, None] * qb + np.arange(qb)).reshape(-1)] = base + np.arange(blk.size * qb)
        base += blk.size * qb
    inv = np.empty(n, dtype=np.int64)
    flat_q = slot_q.reshape(-1)
    inv[flat_q[::-1]] = pos[::-1]  # first slot of each query (padding repeats come later)
    return tuple(slots_t), tuple(far_t), tuple(near_t), tuple(tag_t), jnp.asarray(inv.astype(np.int32))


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
    val = far_field(y, r[:, 0], r[:, 4:7], r[:, 7:13], abar, profile_fn, quadrupole, use)
    leaf = leaves[near_leaves]  # (K, 4 + n_args, B): columns x, y, z, w, a_k of each leaf
    d2 = sum((xb[:, k, None, None] - leaf[None, :, k, :]) ** 2 for k in range(3))  # (Q, K, B)
    rd = profile_fn(jnp.sqrt(d2), *(leaf[:, 4 + k, :] for k in range(n_args)))
    return jnp.sum(val, axis=1) + jnp.sum(leaf[:, 3, :] * rd, axis=(1, 2))


def _plan_tables(tree, weights, sample_args):
    """The rows the lists index: ``node_stats`` ``(rows + 1, 13 + n_args)``
    (W, P, D, S, ā of every node of every level, then the all-zero padding
    row) and ``leaves`` ``(L + 1, 4 + n_args, B)`` (positions, weight,
    arguments of each leaf, then the all-zero padding leaf)."""
    stats = cluster_moments(tree, weights, sample_args)
    n_args = len(sample_args)
    node_stats = node_table(stats)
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
def lists_gather(query_points, tree, weights, sample_args, plan, profile_fn, chunk_queries, quadrupole, devices=None):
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


# ---------------------------------------------------------------------------
# The renderer's host preparation: lit samples and the plan cache
# ---------------------------------------------------------------------------

_PLANS: collections.OrderedDict = collections.OrderedDict()
_PLAN_CACHE_SIZE = 8


def lit_samples(irradiance) -> np.ndarray:
    """``(M,)`` bool: samples with E_j > 0 in some channel (host)."""
    e = np.asarray(irradiance)
    return np.any(e.reshape(e.shape[0], -1) > 0, axis=1)


def _key(*arrays) -> str:
    h = hashlib.sha1()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.shape, a.dtype)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def cached_plan(x, tree, accuracy: float, query_block: int | None, active):
    """:func:`plan_tree_gather` of ``x`` over ``tree``, kept for the last few
    (points, tree, ε, block, ``active``) seen."""
    key = (_key(x, active), tree.fingerprint, float(accuracy), query_block)
    plan = _PLANS.get(key)
    if plan is None:
        plan = plan_tree_gather(np.asarray(x), tree, accuracy=accuracy, query_block=query_block, active=active)
        _PLANS[key] = plan
        while len(_PLANS) > _PLAN_CACHE_SIZE:
            _PLANS.popitem(last=False)
    else:
        _PLANS.move_to_end(key)
    return plan
