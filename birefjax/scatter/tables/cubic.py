r"""Cubic convolution on uniform nodes: the interpolation kernels of the precomputed table grids.

Catmull–Rom (cubic convolution, Keys, IEEE Trans. ASSP 29, 1153 (1981))
weights of the 4 nodes i−1 … i+2 around a query, the uniform-node cell
search with ghost nodes (:func:`locate`), one gather of whole windows of a
2-D array (:func:`windows`) and the bicubic sum with a derivative rule that
reuses its window (:func:`bicubic`). Generic: nothing here knows a table.
"""

import jax
import jax.numpy as jnp


def windows(array2d, row, col, size):
    """``array2d[row:row+size[0], col:col+size[1]]`` for every element of the
    (broadcasting, in-range) int arrays ``row``, ``col``: shape
    ``broadcast shape + size``, one gather of whole windows (on this CPU a
    window per index is several times cheaper than ``size`` scalar indices)."""
    row, col = jnp.broadcast_arrays(row, col)
    n_rows, n_cols = array2d.shape
    idx = jnp.stack([jnp.clip(row, 0, n_rows - size[0]).ravel(), jnp.clip(col, 0, n_cols - size[1]).ravel()], axis=-1)
    dn = jax.lax.GatherDimensionNumbers(offset_dims=(1, 2), collapsed_slice_dims=(), start_index_map=(0, 1))
    return jax.lax.gather(array2d, idx, dn, size, mode="clip").reshape(row.shape + size)


def catmull_rom(t):
    """Cubic-convolution weights (…, 4) of nodes i−1 … i+2 at t ∈ [0, 1] and their t-derivatives."""
    t2, t3 = t * t, t * t * t
    w = jnp.stack([(-t3 + 2 * t2 - t) / 2, (3 * t3 - 5 * t2 + 2) / 2, (-3 * t3 + 4 * t2 + t) / 2, (t3 - t2) / 2], axis=-1)
    dw = jnp.stack([(-3 * t2 + 4 * t - 1) / 2, (9 * t2 - 10 * t) / 2, (-9 * t2 + 8 * t + 1) / 2, (3 * t2 - 2 * t) / 2], axis=-1)
    return w, dw


def locate(q, start, h, n):
    """Cell i (1 … n − 3, so nodes i−1 … i+2 exist), fraction t and the
    clamped query of ``q`` on the uniform nodes start + h·j, j < n, whose
    range (without ghosts) is [start + h, start + (n − 2) h]."""
    lo, hi = start + h, start + (n - 2) * h
    qc = jnp.clip(q, lo, hi)
    s = (qc - start) / h
    i = jnp.clip(jnp.floor(s), 1, n - 3)
    return i.astype(jnp.int32), s - i, qc


def safe_log(x):
    """log x, finite (and with a finite gradient) at x = 0: x clamped to the dtype's tiny."""
    return jnp.log(jnp.maximum(x, jnp.finfo(x.dtype).tiny))


def dot4(w, P):
    """Σ_k w[k] P[..., k] for the 4 taps (unrolled: no reduction for XLA to
    hand to a library call, measured slower on CPU)."""
    return w[0] * P[..., 0] + w[1] * P[..., 1] + w[2] * P[..., 2] + w[3] * P[..., 3]


def cr_list(t):
    """The 4 Catmull–Rom weights of :func:`catmull_rom` and their derivatives, as lists."""
    w, dw = catmull_rom(t)
    return [w[..., k] for k in range(4)], [dw[..., k] for k in range(4)]


@jax.custom_jvp
def bicubic(P, tv, tx, ex):
    """Catmull–Rom in both axes of the 4×4 windows ``P`` (…, 4 v, 4 x) at
    fractions ``tv``, ``tx``, continued linearly in v by ``ex`` cells (beyond
    the last v node). Its derivative rule reuses the window (the table is a constant:
    no tangent flows into P)."""
    wv, dwv = cr_list(tv)
    wx, _ = cr_list(tx)
    Lk = jnp.stack([dot4(wx, P[..., k, :]) for k in range(4)], axis=-1)
    return dot4(wv, Lk) + ex * dot4(dwv, Lk)


@bicubic.defjvp
def _bicubic_jvp(primals, tangents):
    P, tv, tx, ex = primals
    _, dtv, dtx, dex = tangents
    wv, dwv = cr_list(tv)
    wx, dwx = cr_list(tx)
    Lk = jnp.stack([dot4(wx, P[..., k, :]) for k in range(4)], axis=-1)
    Dk = jnp.stack([dot4(dwx, P[..., k, :]) for k in range(4)], axis=-1)
    Lv = dot4(dwv, Lk)
    Lx = dot4(wv, Dk) + ex * dot4(dwv, Dk)
    return dot4(wv, Lk) + ex * Lv, Lv * (dtv + dex) + Lx * dtx


__all__ = ["bicubic", "catmull_rom", "cr_list", "dot4", "locate", "safe_log", "windows"]
