r"""Fast evaluation of the Monte Carlo tables: R̃(ρ̃; a) precomputed on a fixed grid.

The exact table evaluation (:func:`birefjax.scatter.tables.tabulated_profile_exact`)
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
(g, η) interpolation (log-bilinear over the 4 corner tables, each at its own
g, for the multiple part; the exact single scattering at the requested g, η)
and the part sums are those of the exact evaluator. Totals
$R_d(v)$ are sampled on the same v nodes (1-D Catmull–Rom in log R_d,
log-bilinear in R_d between grid tables, as the profiles).

Measured interpolation error against the exact sum and speed:
``papers/profile-tables.md``.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...array_cache import cached_arrays, source_digest
from .bins import (
    BinArrays,
    grid_arrays,
    log_bin_probability,
    log_profile_at,
    log_profile_nodes,
)
from .cubic import bicubic, catmull_rom, cr_list, dot4, locate, safe_log, windows
from .grid import corner_tables, load_grid, tables_digest
from .single_part import log_single_profile, single_grid, single_part_total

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
    single: object = None  # the exact single-scattering kernel grid (a part after the rows' parts), or None


def v_nodes():
    """The v = ln(σa/σs) nodes, a ghost on each side of [V_MIN, V_MAX]."""
    n = int(round((V_MAX - V_MIN) / V_STEP))
    return V_MIN + V_STEP * np.arange(-1, n + 2)


def ln_a_of_v(v):
    """ln a for v = ln((1 − a)/a): −log(1 + eᵛ)."""
    return -np.logaddexp(0.0, v)


def _exact_part_grid(A: BinArrays, ln_a, x):
    """Exact log R̃ (T, n_v, n_x) of each stacked table of ``A`` at ln a
    (n_v,) and ρ̃ = eˣ (x: (T, n_x), per table), the exact evaluator of :mod:`.bins`."""
    k_lo = A.k_lo

    def one(fields):
        lc, m, var, area, node, width, pad, xt = fields
        At = BinArrays(log_counts=lc, k_lo=k_lo, mean=m, var=var, log_area=area, log_node=node, log_width=width, n_pad=pad)
        nodes, slopes = jax.vmap(lambda la: log_profile_nodes(At, la))(ln_a)
        return log_profile_at(node[None, None, :], nodes[:, None, :], slopes[:, None, :], jnp.exp(xt)[None, :])

    fields = tuple(jnp.asarray(f) for f in (A.log_counts, A.mean, A.var, A.log_area, A.log_node, A.log_width, A.n_pad, x))
    return jax.lax.map(one, fields)


def _exact_total_grid(A: BinArrays, ln_a):
    """Exact log R_d (T, n_v) of each stacked table of ``A`` (raw bins)."""
    k_lo = A.k_lo

    def one(fields):
        lc, m, var = fields
        At = BinArrays(log_counts=lc, k_lo=k_lo, mean=m, var=var, log_area=None, log_node=None, log_width=None, n_pad=None)
        return jax.vmap(lambda la: jax.nn.logsumexp(log_bin_probability(At, la), axis=-1))(ln_a)

    return jax.lax.map(one, tuple(jnp.asarray(f) for f in (A.log_counts, A.mean, A.var)))


_CACHE: dict = {}


def interp_grid(folder, dtype_name, part, kind="profile") -> InterpGrid:
    """The precomputed grid of ``part`` for the tables of ``folder`` (default:
    shipped), built once per loaded table grid and dtype (computed in the
    evaluation dtype, outside any trace); ``kind`` "profile" or "total". Only
    the multiple part has rows (``n_parts`` 1, or 0 for ``part="single"``);
    the single part is the exact integral (``single``: the kernel grid of
    :mod:`birefjax.scatter.tables.single_part`, evaluated at the requested g, η),
    which :func:`log_profile` returns as one more part, to be added after the
    (g, η) interpolation as the exact evaluator does."""
    grid = load_grid(folder)
    key = (folder, dtype_name, part, kind)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is grid:
        return hit[1]
    cache_key = {"tables": tables_digest(grid.folder), "dtype": dtype_name, "part": part, "kind": kind,
                 "src": source_digest(__name__, *(f"{__package__}.{m}" for m in ("bins", "grid", "format")))}
    d = cached_arrays("table-grid", cache_key, lambda: _build_rows(grid, folder, dtype_name, part, kind))
    rows, x0, hx, n_parts = d["rows"], d["x0"], d["hx"], int(d["n_parts"])
    v = v_nodes()
    dtype = jnp.dtype(dtype_name)
    out = InterpGrid(rows=np.asarray(rows, dtype), x0=np.asarray(x0, dtype), hx=np.asarray(hx, dtype),
                     n_v=v.size, n_x=rows.shape[-1] - (kind != "total"), n_parts=n_parts, n_tables=len(grid.tables),
                     single=single_grid(folder, dtype_name) if part != "multiple" else None)
    _CACHE[key] = (grid, out)
    return out


def _build_rows(grid, folder, dtype_name, part, kind):
    """The rows of :func:`interp_grid` (float64 numpy dict; see there)."""
    dtype = jnp.dtype(dtype_name)
    v = v_nodes()
    T = len(grid.tables)
    with jax.ensure_compile_time_eval():
        ln_a = jnp.asarray(ln_a_of_v(v), dtype)
        if kind == "total":
            if part != "single":  # the tables' multiple part, raw bins
                vals = np.asarray(_exact_total_grid(grid_arrays(folder, dtype_name, "multiple")[1], ln_a), np.float64)
                rows, n_parts = vals.reshape(-1, 1), 1
            else:
                rows, n_parts = np.zeros((1, 1)), 0
            x0, hx = np.zeros(T), np.ones(T)
        else:
            parts = ("multiple",) if part != "single" else ()
            rows, x0, hx = profile_rows([grid_arrays(folder, dtype_name, p, pooled=True)[1] for p in parts], T, ln_a,
                                        dtype)
            n_parts = len(parts)
    return {"rows": np.asarray(rows, np.float64), "x0": np.asarray(x0, np.float64), "hx": np.asarray(hx, np.float64),
            "n_parts": np.asarray(n_parts)}


def profile_rows(As, T, ln_a, dtype):
    """The profile rows, ``x0`` and ``hx`` of :class:`InterpGrid` (float64
    numpy) for the stacked pooled tables ``As`` (one :class:`BinArrays` of
    ``T`` tables per part, parts stacked in order) at the v nodes' ln a:
    the exact log R̃ of :mod:`.bins` on each table's own x nodes (common
    count n_x), the ghosts continued linearly, and the tail slope beyond the
    last node (outside any trace)."""
    n_v = int(np.shape(ln_a)[0])
    # the exact evaluator is constant below the last-but-one placeholder node
    # (placeholders repeat the first real node; zero slopes there)
    ends = [(np.asarray(A.log_node, np.float64)[np.arange(T), np.maximum(np.asarray(A.n_pad) - 2, 0)],
             np.asarray(A.log_node, np.float64)[:, -1]) for A in As]
    n_x = int(math.ceil(max((np.max(hi - lo) for lo, hi in ends), default=0.0) / (math.log(10.0) / X_PER_DECADE))) + 3
    rows, x0, hx = [np.zeros((0, n_x + 1))], [np.zeros(0)], [np.zeros(0)]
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
        rows.append(np.concatenate([vals, tail[..., None]], axis=-1).reshape(T * n_v, -1))
        x0.append(first - h)
        hx.append(h)
    return np.concatenate(rows), np.concatenate(x0), np.concatenate(hx)


def v_of(sigma_a, sigma_s):
    """v = ln(σa/σs), finite (and with finite gradients) at σa = 0 or σs = 0."""
    return safe_log(sigma_a) - safe_log(sigma_s)


def v_cubic(n_v, v):
    """Cell (1 … n_v − 3), Catmull–Rom weights of nodes cell−1 … cell+2 of
    :func:`v_nodes` (``n_v`` of them), and the weights' part that continues
    linearly above V_MAX, for v."""
    jv, tv, _ = locate(v, V_MIN - V_STEP, V_STEP, n_v)
    wv, dwv = catmull_rom(tv)
    return jv, wv, dwv * (jnp.maximum(v - V_MAX, 0) / V_STEP)[..., None]


def log_profile(G: InterpGrid, grid, r, sigma_a, sigma_s_prime, eta, g, corners=None):
    """log R(r) (mm⁻²) of each stacked part, shape ``(G.n_parts,) + shape``,
    from the precomputed grid: log-bilinear in (g, η) over the 4 corner
    tables, each at its own σs = σs′/(1 − g_corner); ``r`` broadcasts against
    the (broadcast) material parameters.

    Per corner and part: what depends on the material only (v cell and
    weights, tail slope) at the parameters' shape, then per radius one 4×4
    window of the grid (a single gather) and the bicubic sum of
    :func:`bicubic`, whose derivative reuses that window (forward-mode
    Jacobians gather nothing more). ``corners``: :func:`~birefjax.scatter.tables.grid.static_corners`
    (concrete g and η: the zero-weight corner tables are skipped), or None."""
    sigma_a, sigma_s_prime, eta, g = jnp.broadcast_arrays(sigma_a, sigma_s_prime, eta, g)
    shape = jnp.broadcast_shapes(jnp.shape(r), sigma_a.shape)
    rows_all = jnp.asarray(G.rows)
    x0, hx = jnp.asarray(G.x0), jnp.asarray(G.hx)
    corners = corners if corners is not None else corner_tables(grid, g, eta)
    out = []
    for part in range(G.n_parts):
        acc = jnp.zeros(shape, jnp.result_type(r, sigma_a))
        for t, gc, w in corners:
            tp = t + part * G.n_tables
            sigma_s = sigma_s_prime / (1 - gc)
            st = sigma_a + sigma_s
            v = v_of(sigma_a, sigma_s)
            jv, tv, _ = locate(v, V_MIN - V_STEP, V_STEP, G.n_v)
            ex = jnp.maximum(v - V_MAX, 0) / V_STEP
            row = tp * G.n_v + jv - 1
            wv, _ = cr_list(tv)
            S = jnp.minimum(dot4(wv, windows(rows_all, row, jnp.full_like(row, G.n_x), (4, 1))[..., 0]), 0)
            rho = st * r
            x0t, hxt = x0[tp], hx[tp]
            jx, tx, _ = locate(safe_log(rho), x0t, hxt, G.n_x)
            P = windows(rows_all, row, jx - 1, (4, 4))
            L = bicubic(P, jnp.broadcast_to(tv, shape), tx, jnp.broadcast_to(ex, shape))
            rho_hi = jnp.exp(x0t + (G.n_x - 2) * hxt)
            L = L + jnp.maximum(rho - rho_hi, 0) * S  # tail linear in ρ̃ beyond the last node
            acc = acc + w * (L + 2 * safe_log(st))
        out.append(acc)
    if G.single is not None:  # exact, at the requested (g, η)
        out.append(jnp.broadcast_to(log_single_profile(G.single, r, sigma_a, sigma_s_prime, eta, g), shape))
    return jnp.stack(out)


def total_from_grid(G: InterpGrid, grid, albedo_prime, eta, g):
    """R_d from the precomputed totals (log-bilinear over the 4 corner
    tables, each at its own g, as the profiles; σt′ = 1), elementwise."""
    albedo_prime, eta, g = jnp.broadcast_arrays(albedo_prime, eta, g)
    vals = jnp.asarray(G.rows)
    out = jnp.zeros_like(albedo_prime)
    for part in range(G.n_parts):
        log_rd = jnp.zeros_like(albedo_prime)
        for t, gc, w in corner_tables(grid, g, eta):
            jv, wv, dwv_ex = v_cubic(G.n_v, v_of(1 - albedo_prime, albedo_prime / (1 - gc)))
            row = (t + part * G.n_tables) * G.n_v + jv - 1
            P = windows(vals, row, jnp.zeros_like(row), (4, 1))[..., 0]
            log_rd = log_rd + w * jnp.sum((wv + dwv_ex) * P, axis=-1)
        out = out + jnp.exp(log_rd)
    if G.single is not None:  # exact single scattering at (g, η)
        out = out + single_part_total(G.single, albedo_prime, eta, g)
    return out


__all__ = ["V_MAX", "V_MIN", "V_STEP", "X_PER_DECADE", "InterpGrid", "interp_grid", "ln_a_of_v", "log_profile", "profile_rows",
           "total_from_grid", "v_cubic", "v_nodes", "v_of"]
