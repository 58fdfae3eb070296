r"""The wall gather: each pair through the slab between its two points (issue 25).

    M(x_i) = Σ_j w_j K(x_i, n_i, d_i; x_j, n_j, d_j)

with K a slab pair's front R or back T (:mod:`birefjax.scatter.slab`):

- n_i·n_j ≥ 0 (same side): R(|x_i − x_j|; d_ij), the Euclidean distance as
  the semi-infinite gather uses (so a thick wall gives the dipole's sum);
- n_i·n_j < 0 (across a wall): T(r_⊥; d_ij) at the lateral offset
  $r_\perp^2 = |\Delta|^2 - h^2 + (h - d_{ij})^2$, $\Delta = x_j - x_i$,
  $h = \tfrac12\Delta\cdot(n_j - n_i)$ (the depth of x_i below x_j's face,
  exact for antiparallel normals): on a flat wall of thickness d_ij this is
  the distance in the wall's tangent plane; a point on another wall (the
  cup's far side, h far from d_ij) gets the full distance from the foot
  point, so no light tunnels across the cup's hollow.

d_ij = ½(d_i + d_j), the mean of the two points' local thicknesses
(:func:`birefjax.geometry.local_thickness`): symmetric, so the pair sum
stays reciprocal (K(i, j) = K(j, i) for one material). Dense sum, memory
bounded by the chunk sizes as :func:`.dense.gather`.
"""

import jax
import jax.numpy as jnp

from .dense import _pad_rows

__all__ = ["gather_walls", "wall_pair"]


def wall_pair(q, s, kernel_fn, args=()):
    r"""K_ij of one pair (module docstring), broadcasting: ``q`` and ``s`` the
    7 columns (x, y, z, n_x, n_y, n_z, d) of the query and the sample
    points (arrays that broadcast against each other), ``kernel_fn(r2,
    back, d, *args)`` the slab kernel, ``args`` its per-sample arguments.
    The one copy of the pair's geometry: the dense gather and the tree's
    near field (:mod:`.walltree`) both call it."""
    dx, dy, dz = s[0] - q[0], s[1] - q[1], s[2] - q[2]
    r2 = dx * dx + dy * dy + dz * dz
    back = q[3] * s[3] + q[4] * s[4] + q[5] * s[5] < 0
    h = 0.5 * (dx * (s[3] - q[3]) + dy * (s[4] - q[4]) + dz * (s[5] - q[5]))
    d = 0.5 * (q[6] + s[6])
    d_fin = jnp.where(jnp.isinf(d), 0, d)
    lat2 = jnp.maximum(r2 - h * h, 0) + (h - d_fin) ** 2
    return kernel_fn(jnp.where(back, lat2, r2), back, d, *args)


def gather_walls(query_points, query_normals, query_thickness, sample_points, sample_normals, sample_thickness, weights,
                 kernel_fn, *, sample_args: tuple = (), chunk_queries: int = 16, chunk_samples: int = 65536):
    r"""$M_i = \sum_j w_j K_{ij}$ (module docstring), chunked.

    ``query_points``, ``query_normals`` ``(N, 3)`` and ``query_thickness``
    ``(N,)`` (mm); the same for the samples ``(M, ...)``; ``weights`` ``(M,)``;
    ``kernel_fn(r2, back, d, *args)`` the slab kernel
    (:func:`birefjax.scatter.slab_pair_kernel`: squared lateral distance,
    the across-the-wall flag, the pair's thickness, per-sample ``args``).
    Returns ``(N,)``.
    """
    n = query_points.shape[0]
    m = sample_points.shape[0]
    cq = max(1, min(chunk_queries, n))
    cs = max(1, min(chunk_samples, m))
    q = jnp.concatenate([query_points, query_normals, query_thickness[:, None]], axis=1)
    s = jnp.concatenate([sample_points, sample_normals, sample_thickness[:, None]], axis=1)
    q_blocks = _pad_rows(q, cq).reshape(-1, cq, 7)
    s_blocks = jnp.transpose(_pad_rows(s, cs).reshape(-1, cs, 7), (0, 2, 1))  # SoA: (blocks, 7, cs)
    w_blocks = _pad_rows(weights, cs, fill_last=False).reshape(-1, cs)
    args_blocks = tuple(_pad_rows(a, cs).reshape(-1, cs) for a in sample_args)

    def one_query_block(qb):
        qc = [qb[:, k : k + 1] for k in range(7)]  # (cq, 1) columns

        def step(acc, blk):
            sb, wb, ab = blk
            k = wall_pair(qc, [sb[k][None, :] for k in range(7)], kernel_fn, tuple(a[None, :] for a in ab))
            return acc + jnp.sum(k * wb[None, :], axis=1), None

        acc0 = jnp.zeros((cq,), dtype=jnp.result_type(qb, w_blocks))
        if s_blocks.shape[0] == 1:
            return step(acc0, (s_blocks[0], w_blocks[0], tuple(a[0] for a in args_blocks)))[0]
        return jax.lax.scan(step, acc0, (s_blocks, w_blocks, args_blocks))[0]

    out = jax.lax.map(one_query_block, q_blocks) if q_blocks.shape[0] > 1 else one_query_block(q_blocks[0])[None]
    return out.reshape(-1)[:n]
