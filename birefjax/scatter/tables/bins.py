r"""The exact bin sums of one table: R̃(ρ̃; a) = Σ_k H(ρ̃, k) aᵏ from the tallies.

Evaluation of one table (all in the log domain, so nothing underflows to a
NaN gradient; Kienle & Patterson, Phys. Med. Biol. 41, 2221 (1996);
Martinelli et al., Opt. Express 19, 19627 (2011)):

- k bins: exact for k = 1…64 (k = 1 is the single-scattering part), then
  integer bins 8 per octave up to the table's ``k_edges[-1]``. A bin's a^k
  average uses the count c, the mean m and variance v of k − k_lo in the bin:
  $\langle a^k\rangle \approx a^{k_{lo}}\exp(\min(m\ln a + \tfrac12 v\ln^2 a, 0))$
  (second-order cumulant expansion; the min keeps the bound a^{k−k_lo} ≤ 1).
- ρ̃ bins: an inner disc [0, ρ̃₁), log-spaced annuli (10 per decade) to
  ``rho_edges[-2]`` and an outer annulus to ∞ (counted in totals only). R̃ at
  ρ̃ is interpolated by cubic Hermite in (log ρ̃, log R̃) between the annuli's
  geometric centres, after a second-order correction of each annulus average
  to its centre value (local power law R̃ ∝ ρ̃^p with p from the neighbours:
  mean over the annulus = R̃(ρ̃_c)·2 sinh(qt/2)/(q sinh t), q = p + 2,
  t = ln(ρ̃_hi/ρ̃_lo)); below the disc's node the disc average is used, beyond
  the last annulus the log decays linearly in ρ̃ with the last slope.
- Sparse radius bins of a profile part are pooled with their neighbours
  (:data:`MIN_BIN_COUNT`); totals use the raw bins (pooling moves no count).

These sums are the reference: :mod:`birefjax.scatter.tables.exact` evaluates
them per call, :mod:`birefjax.scatter.tables.interp` samples them once per
table onto the grid it interpolates. Measured errors: ``papers/profile-tables.md``.
"""

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .grid import load_grid

_LOG_FLOOR = math.log(1e-30)  # floor of a per-annulus probability (log domain)
_SLOPE_CLIP = (-30.0, 5.0)  # local log-log slope range used by the centre correction
_CURV_CLIP = 100.0  # |second log-log derivative| used by the centre correction
COLUMNS = {"total": slice(None), "single": slice(0, 1), "multiple": slice(1, None)}  # k columns of each part


class BinArrays(eqx.Module):
    """One table (or a stack of them, leading axis) in evaluation form
    (numpy arrays of the evaluation dtype), for the k columns of one part.
    Each table has its own (pooled) radius bins, padded at the centre to a
    common count: ``n_pad`` leading entries are placeholders that repeat the
    first real node (the profile is constant below it anyway)."""

    log_counts: jnp.ndarray  # (..., n_ρ, n_k) log c − log N (−inf if empty)
    k_lo: jnp.ndarray  # (n_k,)
    mean: jnp.ndarray  # (..., n_ρ, n_k)
    var: jnp.ndarray  # (..., n_ρ, n_k)
    log_area: jnp.ndarray  # (..., n_ρ − 1) log annulus area (mfp²) of the finite bins
    log_node: jnp.ndarray  # (..., n_ρ − 1) log ρ̃ of the nodes (disc: ρ̃₁/2, annuli: geometric centres)
    log_width: jnp.ndarray  # (..., n_ρ − 1) t = ln(ρ̃_hi/ρ̃_lo) (disc and placeholders: 0)
    n_pad: jnp.ndarray  # (...,) placeholders in front of the first real node


# Fewest exits a radius bin of a profile part may rest on (relative noise
# ≤ 1/√400 = 5 %): sparser neighbouring bins of that table are pooled. A part
# with few exits in all (single scattering at large g) pools to at least 16 bins.
MIN_BIN_COUNT = 400


def _pooled_starts(counts, min_count):
    """First bins of groups of consecutive finite ρ̃ bins (``counts``: (n_ρ,)
    exits per bin, the last bin the outer one to ∞, never pooled) such that
    every group holds ≥ ``min_count`` exits: a well-filled bin stays alone,
    sparse ones (the centre, the far tail) pool with their neighbours
    outwards; a short last group joins the one before."""
    n_fin = counts.size - 1
    starts, acc = [0], 0.0
    for i in range(n_fin):
        acc += counts[i]
        if acc >= min_count and i + 1 < n_fin:
            starts.append(i + 1)
            acc = 0.0
    if len(starts) > 1 and acc < min_count:
        starts.pop()
    return np.asarray(starts)


def _effective_exits(C, inv_n, axis=None):
    """Exits a bin (or the whole part) is worth in relative noise when its k
    columns rest on different photon counts: (Σ c/N)² / Σ c/N² (= Σ c for
    one N; the criterion of :data:`MIN_BIN_COUNT`)."""
    s1, s2 = np.sum(C * inv_n, axis=axis), np.sum(C * inv_n * inv_n, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s2 > 0, s1 * s1 / np.where(s2 > 0, s2, 1.0), 0.0)


def _pool_starts(t, cols, min_count):
    """The pooled groups' first bins of one table's part (:func:`_pooled_starts`)."""
    C = np.asarray(t.merged_counts, np.float64)[:, cols]
    inv_n = 1.0 / t.column_photons[cols]
    need = min(min_count, max(25.0, _effective_exits(C, inv_n) / 16))
    return _pooled_starts(_effective_exits(C, inv_n, axis=-1), need)


def _one_table(t, cols, min_count, starts=None):
    """(counts, mean, var, ρ̃ edges) of one table's part, sparse bins pooled
    (counts add; k moments combine exactly: mean of means, var = E[v + m²] − mean²);
    ``starts``: the groups to pool (default: this table's own, :func:`_pool_starts`)."""
    rho = np.asarray(t.rho_edges, np.float64)
    C = np.asarray(t.merged_counts, np.float64)[:, cols]
    M = np.asarray(t.k_offset_mean, np.float64)[:, cols]
    V = np.asarray(t.k_offset_var, np.float64)[:, cols]
    if min_count <= 0:
        return C, M, V, rho
    n_fin = rho.size - 2
    st = _pool_starts(t, cols, min_count) if starts is None else starts
    pool = lambda x: np.concatenate([np.add.reduceat(x[:n_fin], st, axis=0), x[n_fin:]], axis=0)
    s1, s2, C = pool(C * M), pool(C * (V + M * M)), pool(C)
    safe = np.maximum(C, 1)
    M = np.where(C > 0, s1 / safe, 0)
    V = np.where(C > 0, np.maximum(s2 / safe - M * M, 0), 0)
    return C, M, V, np.concatenate([rho[st], rho[-2:]])


def bin_arrays(tables, dtype, part="total", min_count=0, pool_with=None) -> BinArrays:
    """Evaluation arrays of ``tables`` (stacked in order) for the k columns of
    ``part``; ``min_count`` > 0 pools each table's sparse ρ̃ bins
    (:func:`_one_table`), then pads them to a common count at the centre.
    ``pool_with`` (one table per table, optional): pool each table's bins as
    that table's own pooling groups them (the azimuth bins of an oblique node
    pooled alike, by the counts of their sum)."""
    cols = COLUMNS[part]
    refs = [None] * len(tables) if pool_with is None else list(pool_with)
    per = [_one_table(t, cols, min_count, None if ref is None or min_count <= 0 else _pool_starts(ref, cols, min_count))
           for t, ref in zip(tables, refs, strict=True)]
    n = max(c.shape[0] for c, *_ in per)
    out = {k: [] for k in ("lc", "m", "v", "area", "node", "width", "pad")}
    for (C, M, V, rho), t in zip(per, tables, strict=True):
        pad = n - C.shape[0]
        hi, lo = rho[1:-1], rho[:-2]
        node = annulus_log_nodes(rho)
        width = np.concatenate([[0.0], np.log(hi[1:] / lo[1:])])
        area = np.log(np.pi * (hi**2 - lo**2))
        with np.errstate(divide="ignore"):
            lc = np.where(C > 0, np.log(np.maximum(C, 1)) - np.log(t.column_photons[cols]), -np.inf)
        front = lambda x, v, pad=pad: np.concatenate([np.full((pad,) + x.shape[1:], v), x])
        out["lc"].append(front(lc, -np.inf))
        out["m"].append(front(M, 0.0))
        out["v"].append(front(V, 0.0))
        out["area"].append(front(area, 0.0))
        out["node"].append(np.concatenate([node[0] - np.arange(pad, 0, -1.0), node]))  # placeholders e⁻¹ apart
        out["width"].append(front(width, 0.0))
        out["pad"].append(pad)
    f = lambda k: np.asarray(np.stack(out[k]), dtype)
    return BinArrays(
        log_counts=f("lc"), k_lo=np.asarray(np.asarray(tables[0].k_edges[:-1])[cols], dtype), mean=f("m"), var=f("v"),
        log_area=f("area"), log_node=f("node"), log_width=f("width"), n_pad=np.asarray(out["pad"], np.int32),
    )


def take_tables(A: BinArrays, idx) -> BinArrays:
    """The stacked tables ``idx`` (any int array shape) of ``A``."""
    pick = lambda x: jnp.asarray(x)[idx]
    return BinArrays(log_counts=pick(A.log_counts), k_lo=A.k_lo, mean=pick(A.mean), var=pick(A.var),
                   log_area=pick(A.log_area), log_node=pick(A.log_node), log_width=pick(A.log_width),
                   n_pad=pick(A.n_pad))


def log_bin_probability(A: BinArrays, ln_a):
    """log of Σ_k (exit probability in the bin) a^k per ρ̃ bin, (…, n_ρ)."""
    lc, klo, m, v = A.log_counts, A.k_lo, A.mean, A.var
    ln_a = ln_a[..., None, None]
    spread = jnp.minimum(m * ln_a + 0.5 * v * ln_a * ln_a, 0)
    terms = lc + klo * ln_a + spread
    floor = jnp.full(terms.shape[:-1] + (1,), _LOG_FLOOR, terms.dtype)
    return jax.nn.logsumexp(jnp.concatenate([terms, floor], axis=-1), axis=-1)


def _sinhc(x):
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, jnp.ones_like(x), x)
    return jnp.where(small, 1 + x * x / 6, jnp.sinh(xs) / xs)


def _derivatives(x, L):
    """First and second derivative of L(x) at the nodes (x, L: (…, n)) by
    (non-uniform) central differences; one-sided first / zero second
    derivative at the ends."""
    dx = x[..., 1:] - x[..., :-1]
    d = (L[..., 1:] - L[..., :-1]) / dx  # interval slopes
    w = x[..., 2:] - x[..., :-2]
    d1 = (d[..., 1:] * dx[..., :-1] + d[..., :-1] * dx[..., 1:]) / w
    d2 = 2 * (d[..., 1:] - d[..., :-1]) / w
    z = jnp.zeros_like(d[..., :1])
    return (jnp.concatenate([d[..., :1], d1, d[..., -1:]], axis=-1),
            jnp.concatenate([z, d2, z], axis=-1))


def log_profile_nodes(A: BinArrays, ln_a):
    """Node values log R̃ (per mfp², per entering photon) and their log-log
    slopes, each (…, n_ρ − 1): annulus averages corrected to their geometric
    centres; placeholders repeat the first real node."""
    L = log_bin_probability(A, ln_a)[..., :-1] - A.log_area
    n = L.shape[-1]
    n_pad = jnp.asarray(A.n_pad)[..., None]
    first = jnp.take_along_axis(L, n_pad, axis=-1)
    L = jnp.where(jnp.arange(n, dtype=n_pad.dtype) < n_pad, first, L)
    x = A.log_node
    p, c = _derivatives(x, L)
    p = jnp.clip(p, *_SLOPE_CLIP)
    c = jnp.clip(c, -_CURV_CLIP, _CURV_CLIP)
    t = A.log_width
    q = p + 2
    # log of annulus mean / centre value for L = L_c + p u + c u²/2 on
    # u ∈ [−t/2, t/2] with area weight e^{2u}: 2 sinh(qt/2)/(q sinh t)
    # (power law) + c t²/24 (curvature, to second order)
    log_ratio = jnp.log(_sinhc(q * t / 2)) - jnp.log(_sinhc(t)) + c * t * t / 24
    corr = jnp.where(t > 0, log_ratio, jnp.zeros_like(log_ratio))
    Lc = L - corr
    slope, _ = _derivatives(x, Lc)
    return Lc, jnp.clip(slope, *_SLOPE_CLIP)


def log_profile_at(x, nodes, slopes, rho):
    """log R̃ at ρ̃ by cubic Hermite interpolation in (log ρ̃, log R̃) with the
    node slopes (x, nodes, slopes: (…, n) broadcasting with ``rho``'s shape
    plus the node axis); constant below the first node, log-linear decay in
    ρ̃ beyond the last."""
    x, nodes, slopes = jnp.broadcast_arrays(x, nodes, slopes)
    shape = jnp.broadcast_shapes(jnp.shape(rho), x.shape[:-1])
    x, nodes, slopes = (jnp.broadcast_to(a, shape + a.shape[-1:]) for a in (x, nodes, slopes))
    n = x.shape[-1]
    xq = jnp.clip(jnp.log(jnp.maximum(rho, jnp.finfo(x.dtype).tiny)), x[..., 0], x[..., -1])
    i = jnp.clip(jnp.sum(x <= xq[..., None], axis=-1) - 1, 0, n - 2)
    take = lambda f, k: jnp.take_along_axis(f, k[..., None], axis=-1)[..., 0]
    val = _hermite(xq, take, x, nodes, slopes, i)
    return val + _tail(x, nodes, rho)


def _hermite(xq, take, x, nodes, slopes, i):
    """The cubic Hermite of :func:`log_profile_at` in cell ``i`` (``take(f, k)``: f's node k)."""
    x0, x1 = take(x, i), take(x, i + 1)
    h = x1 - x0
    t = (xq - x0) / h
    L0, L1 = take(nodes, i), take(nodes, i + 1)
    m0, m1 = take(slopes, i) * h, take(slopes, i + 1) * h
    t2, t3 = t * t, t * t * t
    return (2 * t3 - 3 * t2 + 1) * L0 + (t3 - 2 * t2 + t) * m0 + (3 * t2 - 2 * t3) * L1 + (t3 - t2) * m1


def _tail(x, nodes, rho):
    """Log-linear decay in ρ̃ beyond the last node (0 up to it)."""
    rho_hi, rho_prev = jnp.exp(x[..., -1]), jnp.exp(x[..., -2])
    slope = jnp.minimum((nodes[..., -1] - nodes[..., -2]) / (rho_hi - rho_prev), 0)
    return slope * jnp.where(rho > rho_hi, rho - rho_hi, jnp.zeros_like(rho))


def log_profile_rows(x, nodes, slopes, rho):
    """:func:`log_profile_at` of T tables at R radii: ``x``, ``nodes``,
    ``slopes`` (T, n) with sorted ``x``, ``rho`` (R,) → (R, T), the same
    values (tested on every shipped slab table). Reads each table's node arrays by index instead of
    broadcasting them to (R, T, n) first: the per-material slab table's
    inner loop (:func:`birefjax.scatter.tables.slab_table_pair_kernel`)."""
    n = x.shape[-1]
    cols = jnp.arange(x.shape[0])[None, :]
    xq = jnp.clip(jnp.log(jnp.maximum(rho, jnp.finfo(x.dtype).tiny))[:, None], x[:, 0], x[:, -1])  # (R, T)
    i = jax.vmap(lambda xt, q: jnp.searchsorted(xt, q, side="right"), in_axes=(0, 1), out_axes=1)(x, xq)
    i = jnp.clip(i - 1, 0, n - 2)
    val = _hermite(xq, lambda f, k: f[cols, k], x, nodes, slopes, i)
    return val + _tail(x, nodes, rho[:, None])


def annulus_log_nodes(rho_edges):
    """log ρ̃ of the nodes of the finite radius bins of ``rho_edges`` (numpy):
    the inner disc at ρ̃₁/2, each annulus at its geometric centre."""
    rho = np.asarray(rho_edges, np.float64)
    hi, lo = rho[1:-1], rho[:-2]
    return np.log(np.concatenate([[hi[0] / 2], np.sqrt(lo[1:] * hi[1:])]))


def ln_albedo(sigma_a, sigma_s):
    """ln a = ln(σs/σt) = log1p(−σa/σt), accurate for a → 1; a ≥ eps."""
    st = sigma_a + sigma_s
    ratio = sigma_a / jnp.where(st > 0, st, jnp.ones_like(st))
    eps = jnp.finfo(ratio.dtype).eps
    return jnp.log1p(-jnp.minimum(ratio, 1 - eps))


@functools.lru_cache(maxsize=16)
def grid_arrays(folder, dtype_name, part="total", pooled=False):
    """The grid of ``folder`` and its evaluation arrays for ``part``: pooled
    radius bins for profiles (``pooled``), the raw bins for totals (pooling
    moves no count)."""
    grid = load_grid(folder)
    A = bin_arrays(grid.tables, jnp.dtype(dtype_name), part, MIN_BIN_COUNT if pooled else 0)
    return grid, A


__all__ = ["COLUMNS", "MIN_BIN_COUNT", "BinArrays", "annulus_log_nodes", "bin_arrays", "grid_arrays", "ln_albedo",
           "log_bin_probability", "log_profile_at", "log_profile_nodes", "log_profile_rows", "take_tables"]
