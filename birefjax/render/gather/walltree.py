r"""The wall gather through the cluster tree (``thickness = "local"`` with the tree).

The sum of :mod:`.walls`, M(x_i) = Σ_j w_j K(x_i, n_i, d_i; x_j, n_j, d_j),
with far clusters taken a node at a time as in :mod:`.tree` (Jensen & Buhler
2002 §4). The pair K is a slab pair's front R(|Δ|; d_ij) on one side
(n_i·n_j ≥ 0) and back T(r_⊥; d_ij) across a wall, with
$r_\perp^2 = |\Delta|^2 - 2hd + d^2$, $h = \Delta\cdot m$,
$m = \tfrac12(n_j - n_i)$, d = d_ij = ½(d_i + d_j). Writing
$r_\perp^2 = |\Delta - d\,m|^2 + d^2(1 - |m|^2)$ shows that across a wall
K is radial too, about the *shifted* query x_i + d m with the offset
c² = d²(1 − |m|²): T(√(|x_i + d m − x_j|² + c²)). So a far node is the
semi-infinite tree's far field (:func:`.moments.far_field`, the quadrupole
about the weighted centroid) of the radial function
ρ ↦ R(ρ; d) or ρ ↦ T(√(ρ² + c²); d) at the node's mean normal n̄ and mean
thickness (|w|-weighted, as the per-sample arguments; the thickness as its
harmonic mean, so that an infinite thickness, a ray that left the mesh, is
the mean 1/d = 0). Both means cancel the first-order terms of their
variables, so the error is second order in the node's spread of position,
normal and thickness.

**Which nodes are far** (host, once per camera, light and sample set: the
normals and thicknesses are geometry; :func:`plan_wall_gather`): for a block
of queries (centre b, radius β, normal cone of axis a_b and half-angle β_n)
and a node (centre c, radius ρ, normal cone a, α; thickness range
[d_lo, d_hi]):

- the face is the same for every pair: all on one side when
  ∠(a, a_b) + α + β_n < 90°, all across when ∠(a, a_b) − α − β_n > 90°
  (the kernel switches face at n_i·n_j = 0; a node straddling it is opened);
- the thickness is uniform: ln(d_hi/d_lo) ≤ ``thickness_spread`` (default
  :data:`DEFAULT_THICKNESS_SPREAD`), or every thickness infinite;
- the J&B criterion ρ²/d_min² < ε holds for the point the kernel is radial
  about: one side, |b − c| − β > ρ(1 + 1/√ε) as the semi-infinite lists;
  across, the query is shifted by |d m| ≤ s = ½(d_q,hi + d_hi) and the node
  widened by the spread of its shifts, ρ′ = ρ + ½(d_hi − d_lo) + s α:
  |b − c| − β − s > ρ′(1 + 1/√ε).

Everything else is opened, and the leaves still not far are summed pair by
pair with the dense gather's pair (:func:`.walls.wall_pair`). Tests compare
the sum with :func:`.walls.gather_walls` (tests/render/test_walltree.py).
"""

from __future__ import annotations

import collections
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...errors import InputError
from .build import DEFAULT_ACCURACY, SampleTree
from .lists import (
    _bucket_chunk,
    _key,
    _node_active_counts,
    _pad_blocks,
    pack_lists,
    query_blocks,
    walk_lists,
)
from .moments import cluster_moments, far_field, node_table
from .walls import wall_pair

__all__ = ["DEFAULT_THICKNESS_SPREAD", "WallPlan", "plan_wall_gather", "cached_wall_plan", "gather_walls_tree"]

DEFAULT_THICKNESS_SPREAD = 0.1  # ln(d_hi / d_lo) of a far node: the kernel's d enters through ln(σt d)
_RIGHT = 0.5 * math.pi


class WallPlan(eqx.Module):
    r"""Interaction lists of the wall gather (:func:`plan_wall_gather`): as
    :class:`~birefjax.render.gather.GatherPlan` (per bucket ``slots``,
    ``far`` node-table rows, ``near`` leaves; ``inv``), plus ``far_back``:
    per bucket ``(nb_b, F_b)`` bool, the far node's face (True: across the
    wall, the back T). Static: ``n_queries``, ``query_block``,
    ``accuracy``, ``thickness_spread``, ``tree_fingerprint``, ``n_far``,
    ``n_near`` (list entries × Q), ``n_dropped``."""

    slots: tuple
    far: tuple
    far_back: tuple
    near: tuple
    inv: jax.Array
    n_queries: int = eqx.field(static=True)
    query_block: int = eqx.field(static=True)
    accuracy: float = eqx.field(static=True)
    thickness_spread: float = eqx.field(static=True)
    tree_fingerprint: str = eqx.field(static=True)
    n_far: int = eqx.field(static=True)
    n_near: int = eqx.field(static=True)
    n_dropped: int = eqx.field(static=True)


def _cones(normals, mask):
    """Normal cones of groups ``(G, S, 3)`` (``mask`` ``(G, S)`` real entries):
    unit axis ``(G, 3)`` and half-angle ``(G,)`` (π where the mean normal vanishes)."""
    s = (normals * mask[..., None]).sum(1)
    length = np.sqrt((s * s).sum(-1))
    axis = s / np.maximum(length, 1e-300)[:, None]
    cos = np.einsum("gsc,gc->gs", normals, axis)
    cos = np.where(mask, cos, 1.0).min(1)
    alpha = np.arccos(np.clip(cos, -1.0, 1.0))
    return axis, np.where(length > 1e-9 * np.maximum(mask.sum(1), 1), alpha, math.pi)


def _boxes(normals, mask):
    """Per group the componentwise range ``(lo, hi)`` ``(G, 3)`` of its normals."""
    m = mask[..., None]
    return np.where(m, normals, np.inf).min(1), np.where(m, normals, -np.inf).max(1)


def _dot_range(alo, ahi, blo, bhi):
    """Bounds of a·b over the boxes a ∈ [alo, ahi], b ∈ [blo, bhi] (interval
    arithmetic, exact where a box is a point: two flat faces at right angles
    give exactly 0, the dense pair's "one side")."""
    p = np.stack([alo * blo, alo * bhi, ahi * blo, ahi * bhi])
    return p.min(0).sum(-1), p.max(0).sum(-1)


def _node_walls(tree: SampleTree, normals, thickness):
    """Per level: normal cone (axis, α) of each node's samples, the range
    [d_lo, d_hi] of its finite thicknesses and its counts of finite and
    infinite ones (host, float64)."""
    order = np.asarray(tree.order)
    mask = np.asarray(tree.slot_mask) > 0
    n = np.asarray(normals, np.float64)[order]
    d = np.asarray(thickness, np.float64)[order]
    fin = mask & np.isfinite(d)
    out = []
    for lev in range(tree.n_levels):
        g = tree.n_leaves >> lev
        m, f, dd = mask.reshape(g, -1), fin.reshape(g, -1), d.reshape(g, -1)
        ng = n.reshape(g, -1, 3)
        axis, alpha = _cones(ng, m)
        lo = np.where(f, dd, np.inf).min(1)
        hi = np.where(f, dd, -np.inf).max(1)
        out.append((axis, alpha, lo, hi, f.sum(1), (m & ~f).sum(1)) + _boxes(ng, m))
    return out


def plan_wall_gather(query_points, query_normals, query_thickness, tree: SampleTree, sample_normals, sample_thickness, *,
                     accuracy: float = DEFAULT_ACCURACY, query_block: int | None = None, active=None,
                     thickness_spread: float = DEFAULT_THICKNESS_SPREAD) -> WallPlan:
    r"""The interaction lists of :func:`gather_walls_tree` (host, NumPy; the
    criteria of the module docstring). ``query_*`` ``(N, 3)``, ``(N, 3)``,
    ``(N,)``; ``sample_normals`` ``(M, 3)``, ``sample_thickness`` ``(M,)``
    of the samples ``tree`` was built for (mm; inf: no far face);
    ``accuracy`` ε, ``query_block``, ``active`` as
    :func:`~birefjax.render.gather.plan_tree_gather` (nodes without an active
    sample are left out: their weights must be 0). Geometry only: one plan
    serves every material."""
    q = np.asarray(query_points, dtype=np.float64)
    qn = np.asarray(query_normals, np.float64).reshape(-1, 3)
    slot_q, bc, br, qb = query_blocks(q, tree, query_block, "plan_wall_gather", normals=qn if qn.shape == q.shape else None)
    qd = np.asarray(query_thickness, np.float64).reshape(-1)
    sn = np.asarray(sample_normals, np.float64)
    sd = np.asarray(sample_thickness, np.float64).reshape(-1)
    if qn.shape != q.shape or qd.shape != q.shape[:1]:
        raise InputError(f"plan_wall_gather: query normals {qn.shape} and thickness {qd.shape} must match the points {q.shape}")
    if sn.shape != (tree.n_samples, 3) or sd.shape != (tree.n_samples,):
        raise InputError(f"plan_wall_gather: sample normals {sn.shape} and thickness {sd.shape} must be ({tree.n_samples}, 3), "
                         f"({tree.n_samples},)")
    eps = float(accuracy)
    reach = 1.0 + 1.0 / math.sqrt(eps) if eps > 0 else math.inf
    tau = float(thickness_spread)
    b_axis, b_alpha = _cones(qn[slot_q], np.ones(slot_q.shape, bool))
    b_lo, b_hi = _boxes(qn[slot_q], np.ones(slot_q.shape, bool))
    dq = qd[slot_q]
    b_dhi = np.where(np.isfinite(dq), dq, 0.0).max(1)
    counts = _node_active_counts(tree, active)
    radii = [np.asarray(r, np.float64) for r in tree.radii]
    walls = _node_walls(tree, sn, sd)

    def far_fn(lev, cb, cn, dist):
        axis, alpha, lo, hi, n_fin, n_inf, n_lo, n_hi = (a[cn] for a in walls[lev])
        rho = radii[lev][cn]
        theta = np.arccos(np.clip((axis * b_axis[cb]).sum(-1), -1.0, 1.0))
        spread = alpha + b_alpha[cb]
        dot_lo, dot_hi = _dot_range(n_lo, n_hi, b_lo[cb], b_hi[cb])
        same = (theta + spread < _RIGHT - 1e-9) | (dot_lo >= 0)  # n_i·n_j ≥ 0 for every pair: the front R
        across = ((theta - spread > _RIGHT + 1e-9) | (dot_hi < 0)) & ~same
        all_inf = n_fin == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            uniform = all_inf | ((n_inf == 0) & (np.log(hi / lo) <= tau))
        hi_f = np.where(all_inf, 0.0, hi)
        s = 0.5 * (b_dhi[cb] + hi_f)
        rho_x = rho + 0.5 * np.where(all_inf, 0.0, hi - lo) + s * alpha
        far_same = same & (dist - br[cb] > rho * reach)
        far_across = across & (dist - br[cb] - s > rho_x * reach)
        return uniform & (far_same | far_across), across

    far_b, far_r, far_t, near_b, near_l, dropped = walk_lists(tree, bc, counts, far_fn)
    n_rows = sum(tree.n_leaves >> lev for lev in range(tree.n_levels))
    slots, far, near, back, inv = pack_lists(slot_q, far_b, far_r, near_b, near_l, n_rows, tree, q.shape[0], far_tag=far_t)
    return WallPlan(slots=slots, far=far, far_back=back, near=near, inv=inv, n_queries=q.shape[0], query_block=qb, accuracy=eps,
                    thickness_spread=tau, tree_fingerprint=tree.fingerprint, n_far=int(far_b.size * qb),
                    n_near=int(near_b.size * qb), n_dropped=dropped)


_PLANS: collections.OrderedDict = collections.OrderedDict()
_PLAN_CACHE_SIZE = 8


def cached_wall_plan(x, normals, thickness, tree, sample_normals, sample_thickness, accuracy: float, query_block: int | None,
                     active):
    """:func:`plan_wall_gather`, kept for the last few geometries seen (keyed
    on every array, the tree and the settings)."""
    key = (_key(x, normals, thickness, sample_normals, sample_thickness, active), tree.fingerprint, float(accuracy), query_block)
    plan = _PLANS.get(key)
    if plan is None:
        plan = plan_wall_gather(np.asarray(x), np.asarray(normals), np.asarray(thickness), tree, np.asarray(sample_normals),
                                np.asarray(sample_thickness), accuracy=accuracy, query_block=query_block, active=active)
        _PLANS[key] = plan
        while len(_PLANS) > _PLAN_CACHE_SIZE:
            _PLANS.popitem(last=False)
    else:
        _PLANS.move_to_end(key)
    return plan


def _inverse_thickness(d):
    """1/d, 0 for an infinite d (the harmonic mean's variable)."""
    fin = jnp.isfinite(d)
    return jnp.where(fin, 1 / jnp.where(fin, jnp.maximum(d, jnp.finfo(d.dtype).tiny), 1), 0)


def _wall_tables(tree, weights, normals, thickness, sample_args):
    """``node_stats`` ``(rows + 1, 17 + n_args)``: W, P, D, S and the |w|-means
    of (n (3), 1/d, args) per node, then the all-zero padding row; ``leaves``
    ``(L + 1, 8 + n_args, B)``: x (3), n (3), d, w, args per leaf slot, then
    the all-zero padding leaf."""
    args = (normals[:, 0], normals[:, 1], normals[:, 2], _inverse_thickness(thickness)) + tuple(sample_args)
    node_stats = node_table(cluster_moments(tree, weights, args))
    n_mean = len(args)
    keep = jnp.concatenate([jnp.zeros((1, 1)), jnp.ones((1, 3)), jnp.zeros((1, 9)), jnp.ones((1, n_mean))], axis=1)
    node_stats = jnp.concatenate([node_stats, node_stats[-1:] * keep.astype(node_stats.dtype)], axis=0)
    ws = weights[tree.order] * tree.slot_mask
    cols = [normals[tree.order, k] for k in range(3)] + [thickness[tree.order], ws] + [a[tree.order] for a in sample_args]
    leaves = jnp.concatenate([jnp.moveaxis(tree.leaf_points, 2, 1)] + [c.reshape(tree.n_leaves, 1, -1) for c in cols], axis=1)
    pad_leaf = leaves[:1].at[:, 7, :].set(0)
    return node_stats, jnp.concatenate([leaves, pad_leaf], axis=0)


def _wall_block(xb, nb, db, far_rows, far_back, near_leaves, node_stats, leaves, n_args, kernel_fn, quadrupole):
    """M(x) of one block's queries (``xb``, ``nb`` ``(Q, 3)``, ``db`` ``(Q,)``) from its lists."""
    r = node_stats[far_rows]  # (F, 17 + n_args)
    inv_d = r[:, 16]
    d_node = jnp.where(inv_d > 0, 1 / jnp.where(inv_d > 0, inv_d, 1), jnp.inf)
    d = 0.5 * (db[:, None] + d_node[None, :])  # (Q, F): the pair's thickness at the node's mean
    d_fin = jnp.where(jnp.isinf(d), 0, d)
    back = far_back[None, :]
    m = [0.5 * (r[None, :, 13 + k] - nb[:, k, None]) for k in range(3)]  # ½(n̄ − n_i)
    y = tuple(xb[:, k, None] + jnp.where(back, d_fin * m[k], 0) - r[None, :, 1 + k] for k in range(3))
    c2 = jnp.where(back, d_fin * d_fin * jnp.maximum(1 - (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]), 0), 0)
    abar = (c2, jnp.broadcast_to(back, c2.shape), d) + tuple(r[:, 17 + k] for k in range(n_args))
    radial = lambda rho, c2, bk, dd, *e: kernel_fn(rho * rho + c2, bk, dd, *e)
    val = far_field(y, r[:, 0], r[:, 4:7], r[:, 7:13], abar, radial, quadrupole, jnp.ones(r.shape[:1], bool))
    leaf = leaves[near_leaves]  # (K, 8 + n_args, B)
    qc = [xb[:, k, None, None] for k in range(3)] + [nb[:, k, None, None] for k in range(3)] + [db[:, None, None]]
    kv = wall_pair(qc, [leaf[None, :, k, :] for k in range(7)], kernel_fn, tuple(leaf[None, :, 8 + k, :] for k in range(n_args)))
    return jnp.sum(val, axis=1) + jnp.sum(leaf[None, :, 7, :] * kv, axis=(1, 2))


@functools.partial(jax.jit, static_argnames=("kernel_fn", "chunk_queries", "quadrupole"))
def _wall_lists_gather(q, qn, qd, tree, normals, thickness, weights, sample_args, plan, kernel_fn, chunk_queries, quadrupole):
    n_args = len(sample_args)
    qb = plan.query_block
    zero_row = sum(tree.n_leaves >> lev for lev in range(tree.n_levels))
    node_stats, leaves = jax.lax.optimization_barrier(_wall_tables(tree, weights, normals, thickness, sample_args))
    outs = []
    for slots, far, back, near in zip(plan.slots, plan.far, plan.far_back, plan.near, strict=True):
        cb = _bucket_chunk(slots.shape[0], 1, qb, chunk_queries)
        pad = (-slots.shape[0]) % cb
        slots_p, far_p, near_p = _pad_blocks(slots, far, near, cb, zero_row, tree.n_leaves)
        back_p = jnp.concatenate([back, jnp.zeros((pad, back.shape[1]), bool)], axis=0) if pad else back
        one = jax.vmap(lambda s, f, bk, k: _wall_block(q[s], qn[s], qd[s], f, bk, k, node_stats, leaves, n_args, kernel_fn, quadrupole))
        shape = lambda a, cb=cb: a.reshape((a.shape[0] // cb, cb) + a.shape[1:])
        out = jax.lax.map(lambda blk, one=one: one(*blk), (shape(slots_p), shape(far_p), shape(back_p), shape(near_p)))
        outs.append(out.reshape(-1)[: slots.shape[0] * qb])
    return jnp.concatenate(outs)[plan.inv]


def gather_walls_tree(query_points, query_normals, query_thickness, tree: SampleTree, sample_normals, sample_thickness, weights,
                      kernel_fn, *, plan: WallPlan, sample_args: tuple = (), chunk_queries: int = 256,
                      expansion: str = "quadrupole"):
    r"""$M_i \approx \sum_j w_j K_{ij}$ of :func:`birefjax.render.gather.gather_walls` through ``tree``.

    Arguments as :func:`~birefjax.render.gather.gather_walls` (``weights``
    ``(M,)``; ``kernel_fn(r2, back, d, *args)`` the slab kernel, finite for
    every r2 ≥ 0 and its first two derivatives in √r2 finite for r2 > 0),
    plus ``tree`` (:func:`~birefjax.render.gather.build_sample_tree` of the
    sample points), ``plan`` (:func:`plan_wall_gather` of these query
    points, normals and thicknesses: the far nodes and their faces are
    chosen there, on the host), ``chunk_queries`` (queries per ``lax.map``
    step) and ``expansion`` (``"quadrupole"``, or ``"monopole"``: the far
    node at its centroid only). Differentiable in the weights and in what
    ``kernel_fn`` closes over (the material); the lists are constants.
    Returns ``(N,)``.
    """
    if not isinstance(plan, WallPlan) or plan.tree_fingerprint != tree.fingerprint or plan.n_queries != query_points.shape[0]:
        raise InputError(f"gather_walls_tree: plan must be a WallPlan (plan_wall_gather) of these {query_points.shape[0]} "
                         f"query points and tree {tree.fingerprint}")
    if expansion not in ("monopole", "quadrupole"):
        raise InputError(f"gather_walls_tree: expansion must be 'monopole' or 'quadrupole', got {expansion!r}")
    dt = jnp.result_type(query_points, weights, tree.leaf_points)
    t = jax.tree_util.tree_map(lambda a: a.astype(dt) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    cast = lambda a: jnp.asarray(a).astype(dt)
    return _wall_lists_gather(cast(query_points), cast(query_normals), cast(query_thickness), t, cast(sample_normals),
                              cast(sample_thickness), cast(weights), tuple(cast(a) for a in sample_args), plan, kernel_fn,
                              int(chunk_queries), expansion == "quadrupole")
