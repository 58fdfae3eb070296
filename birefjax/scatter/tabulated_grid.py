r"""Fast evaluation of the Monte Carlo tables: R̃(ρ̃; a) precomputed on a fixed grid.

The exact table evaluation (:func:`birefjax.scatter.tabulated.tabulated_profile_exact`)
sums every (ρ̃, k) bin per (σa, σs′): $\tilde R(\tilde\rho; a) = \sum_k H(\tilde\rho, k)\,a^k$
(Kienle & Patterson, Phys. Med. Biol. 41, 2221 (1996)). For one table that is a
smooth function of two variables only, so it is sampled once per table at
load time and interpolated afterwards:

- $x = \ln\tilde\rho$ on uniform nodes, at least :data:`X_PER_DECADE` per
  decade, spanning each table's own first to last radius node (so the exact
  evaluator's ends fall on nodes), plus one ghost node on each side;
- $v = \ln(\sigma_a/\sigma_s) = \ln((1-a)/a)$ on uniform nodes of step
  :data:`V_STEP` over [:data:`V_MIN`, :data:`V_MAX`] (+ ghosts). v ≈ ln(1 − a)
  as a → 1, where the tables' aᵏ sums flatten out (below V_MIN: 1 − a <
  8·10⁻¹⁰, (1 − a)·K_max < 10⁻⁴, the value is held constant); v ≈ −ln a as a → 0,
  where log R̃ becomes linear in v (the smallest k dominates): above V_MAX
  it is extrapolated linearly with the end slope.

$\log\tilde R$ is interpolated by bicubic Catmull–Rom (cubic convolution,
Keys, IEEE Trans. ASSP 29, 1153 (1981)) on that grid; beyond the last x node
it decays linearly in ρ̃ with the exact evaluator's slope, below the first
node it is constant. Then $R(r) = \sigma_t^2 \tilde R(\sigma_t r; a)$; the
(g, η) interpolation (log-bilinear per part over the 4 corner tables, each
at its own g) and the part sums are those of the exact evaluator. Totals
$R_d(v)$ are sampled on the same v nodes (1-D Catmull–Rom in log R_d,
bilinear in R_d between grid tables).

Measured interpolation error against the exact sum and speed:
``papers/profile-tables.md``.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .tabulated import (
    _Arrays,
    _cell,
    _grid_arrays,
    _log_bin_probability,
    _log_profile_at,
    _log_profile_nodes,
    load_grid,
)

X_PER_DECADE = 40  # ln ρ̃ nodes per decade
V_MIN, V_MAX, V_STEP = -21.0, 7.0, 0.25  # v = ln(σa/σs) nodes


class InterpGrid(eqx.Module):
    """log R̃ of one part (profiles) or log R_d (totals) of every grid table
    sampled on uniform (v, x) nodes: ``rows`` (n_parts·T·n_v, n_x + 1), row
    (part·T + t)·n_v + j the x nodes of table t (grid order) at v node j, then in the last column
    the tail slope d log R̃/dρ̃ (≤ 0) beyond the last node (n_x = 1 and no
    slope column for totals). Node 0 of each axis is a ghost below the range,
    node n − 1 one above. Each table's x nodes span its own first to last
    radius node (``x0``, ``hx`` per table), so the exact evaluator's ends
    (constant inside, linear decay in ρ̃ outside) fall on nodes, not inside a
    cell."""

    rows: jnp.ndarray
    x0: jnp.ndarray  # (n_parts·T,) first (ghost) x node
    hx: jnp.ndarray  # (n_parts·T,)
    n_v: int = eqx.field(static=True)
    n_x: int = eqx.field(static=True)
    n_parts: int = eqx.field(static=True)  # parts stacked (row blocks of T·n_v)
    n_tables: int = eqx.field(static=True)


def v_nodes():
    """The v = ln(σa/σs) nodes, a ghost on each side of [V_MIN, V_MAX]."""
    n = int(round((V_MAX - V_MIN) / V_STEP))
    return V_MIN + V_STEP * np.arange(-1, n + 2)


def _ln_a_of_v(v):
    """ln a for v = ln((1 − a)/a): −log(1 + eᵛ)."""
    return -np.logaddexp(0.0, v)


def _exact_part_grid(A: _Arrays, ln_a, x):
    """Exact log R̃ (T, n_v, n_x) of each stacked table of ``A`` at ln a
    (n_v,) and ρ̃ = eˣ (x: (T, n_x), per table), the evaluator of ``tabulated``."""
    k_lo = A.k_lo

    def one(fields):
        lc, m, var, area, node, width, pad, xt = fields
        At = _Arrays(log_counts=lc, k_lo=k_lo, mean=m, var=var, log_area=area, log_node=node, log_width=width, n_pad=pad)
        nodes, slopes = jax.vmap(lambda la: _log_profile_nodes(At, la))(ln_a)
        return _log_profile_at(node[None, None, :], nodes[:, None, :], slopes[:, None, :], jnp.exp(xt)[None, :])

    fields = tuple(jnp.asarray(f) for f in (A.log_counts, A.mean, A.var, A.log_area, A.log_node, A.log_width, A.n_pad, x))
    return jax.lax.map(one, fields)


def _exact_total_grid(A: _Arrays, ln_a):
    """Exact log R_d (T, n_v) of each stacked table of ``A`` (raw bins)."""
    k_lo = A.k_lo

    def one(fields):
        lc, m, var = fields
        At = _Arrays(log_counts=lc, k_lo=k_lo, mean=m, var=var, log_area=None, log_node=None, log_width=None, n_pad=None)
        return jax.vmap(lambda la: jax.nn.logsumexp(_log_bin_probability(At, la), axis=-1))(ln_a)

    return jax.lax.map(one, tuple(jnp.asarray(f) for f in (A.log_counts, A.mean, A.var)))


_CACHE: dict = {}


def interp_grid(folder, dtype_name, part, kind="profile") -> InterpGrid:
    """The precomputed grid of ``part`` for the tables of ``folder`` (default:
    shipped), built once per loaded table grid and dtype (computed in the
    evaluation dtype, outside any trace); ``kind`` "profile" or "total". A
    profile grid of ``part="total"`` stacks the single and the multiple part
    (``n_parts`` = 2: each keeps its own bins and radius range, and
    :func:`log_profile` returns both, to be added after the (g, η)
    interpolation as the exact evaluator does)."""
    grid = load_grid(folder)
    key = (folder, dtype_name, part, kind)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is grid:
        return hit[1]
    dtype = jnp.dtype(dtype_name)
    v = v_nodes()
    T = len(grid.tables)
    with jax.ensure_compile_time_eval():
        ln_a = jnp.asarray(_ln_a_of_v(v), dtype)
        if kind == "total":
            _, A = _grid_arrays(folder, dtype_name, part)
            vals = np.asarray(_exact_total_grid(A, ln_a), np.float64)[..., None]
            x0, hx, rows, n_parts = np.zeros(T), np.ones(T), vals.reshape(-1, 1), 1
        else:
            parts = ("single", "multiple") if part == "total" else (part,)
            As = [_grid_arrays(folder, dtype_name, p, pooled=True)[1] for p in parts]
            # the exact evaluator is constant below the last-but-one placeholder node
            # (placeholders repeat the first real node; zero slopes there)
            ends = [(np.asarray(A.log_node, np.float64)[np.arange(T), np.maximum(np.asarray(A.n_pad) - 2, 0)],
                     np.asarray(A.log_node, np.float64)[:, -1]) for A in As]
            n_x = int(math.ceil(max(np.max(hi - lo) for lo, hi in ends) / (math.log(10.0) / X_PER_DECADE))) + 3
            rows, x0, hx = [], [], []
            for A, (first, last) in zip(As, ends, strict=True):
                h = (last - first) / (n_x - 3)
                x = (first - h)[:, None] + h[:, None] * np.arange(n_x)
                vals = np.array(_exact_part_grid(A, ln_a, jnp.asarray(x, dtype)), np.float64)  # a writable copy
                # ghosts continue the inside linearly (the exact ends are kinks)
                vals[..., 0] = 2 * vals[..., 1] - vals[..., 2]
                vals[..., -1] = 2 * vals[..., -2] - vals[..., -3]
                rho_hi = np.exp(last)
                far = np.asarray(_exact_part_grid(A, ln_a, jnp.asarray(np.log(2 * rho_hi)[:, None], dtype)), np.float64)[..., 0]
                tail = np.minimum((far - vals[..., -2]) / rho_hi[:, None], 0)
                rows.append(np.concatenate([vals, tail[..., None]], axis=-1).reshape(T * v.size, -1))
                x0.append(first - h)
                hx.append(h)
            rows, x0, hx, n_parts = np.concatenate(rows), np.concatenate(x0), np.concatenate(hx), len(parts)
    out = InterpGrid(rows=np.asarray(rows, dtype), x0=np.asarray(x0, dtype), hx=np.asarray(hx, dtype),
                     n_v=v.size, n_x=rows.shape[-1] - (kind != "total"), n_parts=n_parts, n_tables=T)
    _CACHE[key] = (grid, out)
    return out


def _windows(array2d, row, col, size):
    """``array2d[row:row+size[0], col:col+size[1]]`` for every element of the
    (same-shaped, in-range) int arrays ``row``, ``col``: shape
    ``row.shape + size``. One clipped gather of whole rows when the window
    spans all columns, else of flat indices (on CPU both are many times
    faster than a ``dynamic_slice`` per element under ``vmap``)."""
    n_rows, n_cols = array2d.shape
    k = jnp.arange(size[0], dtype=row.dtype)
    if size[1] == n_cols:
        return jnp.take(array2d, row[..., None] + k, axis=0, mode="clip")
    idx = ((row[..., None] + k) * n_cols + col[..., None])[..., None] + jnp.arange(size[1], dtype=row.dtype)
    return jnp.take(array2d.ravel(), idx, mode="clip")


def _catmull_rom(t):
    """Cubic-convolution weights (…, 4) of nodes i−1 … i+2 at t ∈ [0, 1] and their t-derivatives."""
    t2, t3 = t * t, t * t * t
    w = jnp.stack([(-t3 + 2 * t2 - t) / 2, (3 * t3 - 5 * t2 + 2) / 2, (-3 * t3 + 4 * t2 + t) / 2, (t3 - t2) / 2], axis=-1)
    dw = jnp.stack([(-3 * t2 + 4 * t - 1) / 2, (9 * t2 - 10 * t) / 2, (-9 * t2 + 8 * t + 1) / 2, (3 * t2 - 2 * t) / 2], axis=-1)
    return w, dw


def _locate(q, start, h, n):
    """Cell i (1 … n − 3, so nodes i−1 … i+2 exist), fraction t and the
    clamped query of ``q`` on the uniform nodes start + h·j, j < n, whose
    range (without ghosts) is [start + h, start + (n − 2) h]."""
    lo, hi = start + h, start + (n - 2) * h
    qc = jnp.clip(q, lo, hi)
    s = (qc - start) / h
    i = jnp.clip(jnp.floor(s), 1, n - 3)
    return i.astype(jnp.int32), s - i, qc


def _safe_log(x):
    return jnp.log(jnp.maximum(x, jnp.finfo(x.dtype).tiny))


def _v_of(sigma_a, sigma_s):
    """v = ln(σa/σs), finite (and with finite gradients) at σa = 0 or σs = 0."""
    return _safe_log(sigma_a) - _safe_log(sigma_s)


def _corner_tables(grid, g, eta):
    """(flat table index, its g, weight) of the 4 corner tables, bilinear in (g, η)."""
    ig, tg = _cell(grid.g_values, g)
    ie, te = _cell(grid.eta_values, eta)
    ng, ne = grid.g_values.size, grid.eta_values.size
    gv = jnp.asarray(grid.g_values, g.dtype)
    out = []
    for gi, wg in ((ig, 1 - tg), (jnp.minimum(ig + 1, ng - 1), tg)):
        for ei, we in ((ie, 1 - te), (jnp.minimum(ie + 1, ne - 1), te)):
            out.append((gi * ne + ei, gv[gi], wg * we))
    return out


def _v_cubic(n_v, v):
    """Cell (1 … n_v − 3), Catmull–Rom weights of nodes cell−1 … cell+2 of
    :func:`v_nodes` (``n_v`` of them), and the weights' part that continues
    linearly above V_MAX, for v."""
    jv, tv, _ = _locate(v, V_MIN - V_STEP, V_STEP, n_v)
    wv, dwv = _catmull_rom(tv)
    return jv, wv, dwv * (jnp.maximum(v - V_MAX, 0) / V_STEP)[..., None]


def log_profile(G: InterpGrid, grid, r, sigma_a, sigma_s_prime, eta, g):
    """log R(r) (mm⁻²) of each stacked part, shape ``(G.n_parts,) + shape``,
    from the precomputed grid: log-bilinear in (g, η) over the 4 corner
    tables, each at its own σs = σs′/(1 − g_corner); ``r`` broadcasts against
    the (broadcast) material parameters.

    When radii share a parameter set (a fit's profile, an image of one
    material) each corner's x row is first interpolated in v once per
    parameter set, then read with one 4-wide window per radius; otherwise
    (parameters that vary per radius) a 4×4 window per radius."""
    sigma_a, sigma_s_prime, eta, g = jnp.broadcast_arrays(sigma_a, sigma_s_prime, eta, g)
    pshape = sigma_a.shape
    shape = jnp.broadcast_shapes(jnp.shape(r), pshape)
    n_p, n_el = math.prod(pshape), math.prod(shape)
    if 4 * n_p > n_el:  # fewer than 4 radii per parameter set
        return _log_profile_elementwise(G, grid, *jnp.broadcast_arrays(r, sigma_a, sigma_s_prime, eta, g))
    q = G.n_parts
    r = jnp.broadcast_to(r, shape)
    rows_all = jnp.asarray(G.rows)
    x0, hx = jnp.asarray(G.x0), jnp.asarray(G.hx)
    part_off = (G.n_tables * jnp.arange(q, dtype=jnp.int32))[:, None]
    pidx = jnp.arange(q * n_p, dtype=jnp.int32).reshape((q,) + pshape)
    pidx = jnp.broadcast_to(pidx.reshape((q,) + (1,) * (len(shape) - len(pshape)) + pshape), (q,) + shape)
    bc = lambda a: jnp.reshape(a, pshape)  # per-parameter values broadcast against r
    bq = lambda a: jnp.reshape(a, (q,) + (1,) * (len(shape) - len(pshape)) + pshape)  # (parts, per parameter)
    out = jnp.zeros((q,) + shape, r.dtype)
    for t, gc, w in _corner_tables(grid, g.ravel(), eta.ravel()):
        tp = t[None, :] + part_off  # (q, n_p) stacked table index
        sigma_s = sigma_s_prime.ravel() / (1 - gc)
        st = sigma_a.ravel() + sigma_s
        jv, wv, dwv_ex = _v_cubic(G.n_v, _v_of(sigma_a.ravel(), sigma_s))
        rows = _windows(rows_all, tp * G.n_v + jv - 1, jnp.zeros_like(tp), (4, G.n_x + 1))  # (q, n_p, 4, n_x + 1)
        # (q, n_p, n_x), linear above V_MAX; einsum (a dot): a broadcast-multiply-reduce is many times slower on CPU
        line = jnp.einsum("pk,qpkx->qpx", wv + dwv_ex, rows[..., :-1])
        S = jnp.minimum(jnp.einsum("pk,qpk->qp", wv, rows[..., -1]), 0)
        rho = bc(st) * r
        jx, tx, _ = _locate(_safe_log(rho), bq(x0[tp]), bq(hx[tp]), G.n_x)
        wx, _ = _catmull_rom(tx)
        L = jnp.sum(wx * _windows(line.reshape(q * n_p, G.n_x), pidx, jx - 1, (1, 4))[..., 0, :], axis=-1)
        rho_hi = jnp.exp(x0[tp] + (G.n_x - 2) * hx[tp])
        L = L + jnp.maximum(rho - bq(rho_hi), 0) * bq(S)  # tail linear in ρ̃ beyond the last node
        out = out + bc(w) * (L + 2 * bc(_safe_log(st)))
    return out


def _log_profile_elementwise(G: InterpGrid, grid, r, sigma_a, sigma_s_prime, eta, g):
    """:func:`log_profile` for parameters of the shape of ``r`` (4×4 window per element)."""
    rows_all = jnp.asarray(G.rows)
    x0, hx = jnp.asarray(G.x0), jnp.asarray(G.hx)
    part_off = (G.n_tables * jnp.arange(G.n_parts, dtype=jnp.int32)).reshape((-1,) + (1,) * r.ndim)
    out = jnp.zeros((G.n_parts,) + r.shape, r.dtype)
    for t, gc, w in _corner_tables(grid, g, eta):
        tp = t[None] + part_off
        sigma_s = sigma_s_prime / (1 - gc)
        st = sigma_a + sigma_s
        rho = st * r
        jx, tx, _ = _locate(_safe_log(rho), x0[tp], hx[tp], G.n_x)
        jv, wv, dwv_ex = _v_cubic(G.n_v, _v_of(sigma_a, sigma_s))
        row = tp * G.n_v + jv - 1
        P = _windows(rows_all, row, jx - 1, (4, 4))
        wx, _ = _catmull_rom(tx)
        L = jnp.sum((wv + dwv_ex) * jnp.sum(P * wx[..., None, :], axis=-1), axis=-1)  # linear above V_MAX
        S = jnp.minimum(jnp.sum(wv * _windows(rows_all, row, jnp.full_like(row, G.n_x), (4, 1))[..., 0], axis=-1), 0)
        rho_hi = jnp.exp(x0[tp] + (G.n_x - 2) * hx[tp])
        L = L + jnp.maximum(rho - rho_hi, 0) * S  # tail linear in ρ̃ beyond the last node
        out = out + w * (L + 2 * _safe_log(st))
    return out


def total_from_grid(G: InterpGrid, grid, albedo_prime, eta, g):
    """R_d from the precomputed totals (bilinear in R_d over the 4 corner
    tables, each at its own g; σt′ = 1), elementwise."""
    albedo_prime, eta, g = jnp.broadcast_arrays(albedo_prime, eta, g)
    vals = jnp.asarray(G.rows)
    out = jnp.zeros_like(albedo_prime)
    for t, gc, w in _corner_tables(grid, g, eta):
        jv, wv, dwv_ex = _v_cubic(G.n_v, _v_of(1 - albedo_prime, albedo_prime / (1 - gc)))
        row = t * G.n_v + jv - 1
        P = _windows(vals, row, jnp.zeros_like(row), (4, 1))[..., 0]
        out = out + w * jnp.exp(jnp.sum((wv + dwv_ex) * P, axis=-1))
    return out
