r"""Per-call cluster moments of the tree and the far-field expansion of one node.

**Per call** (:func:`gather_tree`): node weights W = Σ w_j, centroids
P = Σ|w_j| x_j / Σ|w_j| and per-sample arguments ā = Σ|w_j| a_j / Σ|w_j|
(e.g. the boundary's η_j) are summed level by level from ``weights``: O(M)
work, no rebuild and no recompilation for new light or material.

**Error of one far node** (Taylor expansion about the weighted centroid,
w_j ≥ 0, so the first-order term cancels): with δ_j = x_j − P, |δ_j| ≤ 2ρ,

    |Σ_j w_j Rd(|x − x_j|) − W Rd(|x − P|)| ≤ ½ W · 4ρ² · max|∇²Rd| ≈ 2 W κ ΔΩ Rd(d_min),

with κ = d²|∇²Rd|/Rd of the profile (κ = 12 for a d⁻³ tail, larger when it
also decays exponentially: κ ≈ (σ_tr d)² then, but then Rd(d_min) is small).
The per-sample argument adds ½ W ∂²Rd/∂a² var_w(a) + the mixed term; it is
zero when a is uniform within the node. So the error is first order in ε;
the tests measure it against the dense gather and its decrease with ε.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .build import SampleTree


def cluster_moments(tree: SampleTree, w, args):
    """Per-level node sums: W, centroid P (|w|-weighted), argument means ā and
    the centred moments D = Σ w δ (3) and S = Σ w δδᵀ (6: xx yy zz xy xz yz),
    δ = x_j − P. Raw moments are taken about the root centre (less cancellation)."""
    origin = tree.centers[-1][0]
    ws = w[tree.order] * tree.slot_mask
    aw = jnp.abs(ws)
    u = tree.leaf_points.reshape(-1, 3) - origin
    uu = jnp.stack([u[:, 0] * u[:, 0], u[:, 1] * u[:, 1], u[:, 2] * u[:, 2], u[:, 0] * u[:, 1], u[:, 0] * u[:, 2], u[:, 1] * u[:, 2]], 1)
    # columns: W, |W|, |w|u (3), w u (3), w uu (6), |w| a_k, then (with arguments) the real-sample count
    # and plain a_k sums (the fallback of a node without weight); each summed per leaf on its own (a reduction
    # XLA fuses with its producer: the (M, 14) matrix is never formed; formed, it took 0.31 s at 2^20 samples)
    leaf_sum = lambda v: v.reshape((tree.n_leaves, tree.leaf_size) + v.shape[1:]).sum(1)
    a_slots = [a[tree.order] for a in args]
    cols = [ws[:, None], aw[:, None], aw[:, None] * u, ws[:, None] * u, ws[:, None] * uu] + [(aw * a)[:, None] for a in a_slots]
    if args:
        cols += [tree.slot_mask[:, None]] + [(tree.slot_mask * a)[:, None] for a in a_slots]
    x = jnp.concatenate([leaf_sum(c) for c in cols], axis=1)
    sums = [x]
    # plain mean of each argument over all samples (root of the real-sample sums)
    mean_all = tuple(jnp.sum(x[:, 15 + len(args) + k]) / jnp.maximum(jnp.sum(x[:, 14 + len(args)]), 1) for k in range(len(args)))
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
        out.append((W, p + origin, D, S, _argument_means(x, pos, safe, len(args), mean_all)))
    return out


def _argument_means(x, pos, safe, n_args, mean_all):
    """ā_k = Σ|w| a_k / Σ|w| of each node where its weight is nonzero; else
    (no weight: e.g. every sample unlit) the plain mean of its samples' a_k,
    and the mean over all samples for a node without samples, so that the
    profile is always called inside its domain (a 0 there, e.g. η = 0, gave
    NaN · 0 = NaN). Divisions by a safe 1 on the other branch, so gradients
    stay finite (the safe-where pattern)."""
    n = 14 + n_args
    cnt = x[:, n] if n_args else None
    has = None if cnt is None else cnt > 0
    safe_cnt = None if cnt is None else jnp.where(has, cnt, jnp.ones_like(cnt))
    out = []
    for k in range(n_args):
        plain = jnp.where(has, x[:, n + 1 + k] / safe_cnt, mean_all[k])
        out.append(jnp.where(pos, x[:, 14 + k] / safe, plain))
    return tuple(out)


def far_field(y, W, D, S, abar, profile_fn, quadrupole, use_quad):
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



def node_table(stats):
    """The per-level moments of :func:`cluster_moments` as one table, a row
    per node of every level (level 0 first): W, P (3), D (3), S (6), ā_k."""
    return jnp.concatenate(
        [jnp.concatenate([W[:, None], P, D, S] + [a[:, None] for a in abar], axis=1) for (W, P, D, S, abar) in stats], axis=0
    )
