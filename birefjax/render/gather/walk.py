r"""The in-program tree walk (traced query points, fixed shapes under jit).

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
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .moments import cluster_moments, far_field, node_table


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
        val = far_field(y, r[:, 0], r[:, 4:7], r[:, 7:13], abar, profile_fn, quadrupole, far)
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
def walk_gather(query_points, tree, weights, sample_args, eps, profile_fn, capacity, chunk_queries, quadrupole, query_block):
    stats = cluster_moments(tree, weights, sample_args)
    n_args = len(sample_args)
    geom = jnp.concatenate([jnp.concatenate([tree.centers[lev], tree.radii[lev][:, None]], axis=1) for lev in range(tree.n_levels)], axis=0)
    node_stats = node_table(stats)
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

