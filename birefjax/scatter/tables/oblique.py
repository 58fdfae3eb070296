r"""Transport-exact surface maps of a half-space under an **oblique** pencil beam.

A beam entering the half-space at the origin along the internal polar angle
θ_t (azimuth 0: towards +x) has no length scale but 1/σt either, so one
baseline run per θ_t without absorption gives every (σa, σs′) exactly, as the
normal-incidence tables do (Kienle & Patterson, Phys. Med. Biol. 41, 2221
(1996); :mod:`.evaluate`): the exits are tallied by (ρ̃ = σt r, φ, k),
φ = atan2(|y|, x) in n_φ equal bins over [0, π]
(:class:`~birefjax.scatter.tables.ObliqueTable`,
:func:`birefjax.montecarlo.build_oblique_table`), and

$R(x, y) = \sigma_t^2 \tilde R(\sigma_t r, \varphi; a)$,
$\tilde R(\tilde\rho, \varphi; a) = \sum_j n_\varphi F_j(\tilde\rho; a)\, W_j(\varphi)$,

with $F_j$ the bin tables' R̃ (each a :class:`ProfileTable` over its bin's
exits: the radial machinery of :mod:`.bins` and :mod:`.interp` unchanged —
k moments, pooling, the precomputed (ln ρ̃, ln σa/σs) grid) and $W_j$ the
cosine series of the bin averages up to harmonic M (even in φ, so cosines
only): the bin average of cos mφ is cos(mφ_j)·sinc(mΔ/2), Δ = π/n_φ, so

$n_\varphi W_j(\varphi) = 1 + 2\sum_{m=1}^{M} \cos(m\varphi_j)\cos(m\varphi)/\mathrm{sinc}(m\Delta/2)$

recovers every harmonic m ≤ M exactly from the bins (DCT-II on the bin
centres φ_j = (j + ½)Δ; harmonics above M are dropped, and with them most of
the bins' noise). Between θ_t and η nodes: log-linear per bin (each corner at
the same (σa, σs′)), then the series. Multiple scattering only (k ≥ 2): the
single part has its own exact integral (:func:`birefjax.render.single_scatter_exitance`).

Measurements (interpolation in θ_t against held-out nodes, the maps against
the slab walk at 0°–60°): ``papers/oblique-tables.md``.
"""

import functools
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...array_cache import cached_arrays, digest, source_digest
from ...errors import InputError
from .bins import MIN_BIN_COUNT, bin_arrays
from .cubic import catmull_rom, cr_list, dot4, locate, safe_log, windows
from .format import ObliqueTable, table_filename
from .grid import cell, cell_np, is_concrete
from .interp import (
    V_MAX,
    V_MIN,
    V_STEP,
    InterpGrid,
    ln_a_of_v,
    log_profile,
    profile_rows,
    v_nodes,
    v_of,
)

N_HARMONICS = 8  # default M: cosine harmonics of the azimuth kept


def oblique_table_dir() -> Path:
    """Folder of the shipped oblique tables (package data)."""
    return Path(str(resources.files("birefjax") / "data" / "oblique_tables"))


class ObliqueGrid(eqx.Module):
    """The oblique tables of a folder on their (g, η) grid; every table has
    the same θ_t nodes, azimuth bins and (ρ̃, k) bins. ``tables`` in g-major
    order; stacked bin index ((i_g·n_η + i_η)·n_θ + i_θ)·n_φ + j."""

    g_values: np.ndarray
    eta_values: np.ndarray
    theta_t_deg: np.ndarray
    n_azimuth: int = eqx.field(static=True)
    tables: tuple
    folder: str = eqx.field(static=True)


@functools.lru_cache(maxsize=4)
def load_oblique_grid(folder=None) -> ObliqueGrid:
    """Load every ``g*_eta*.npz`` oblique table of ``folder`` (default: the
    shipped ones). They must fill a (g, η) grid and share θ_t nodes and bins;
    else a one-line :class:`InputError`."""
    folder = Path(folder) if folder is not None else oblique_table_dir()
    files = sorted(folder.glob("g*_eta*.npz")) if folder.is_dir() else []
    if not files:
        raise InputError("no oblique tables (g*_eta*.npz) found", path=folder)
    tabs = [ObliqueTable.load(f) for f in files]
    t0 = tabs[0]
    for f, t in zip(files, tabs, strict=True):
        if f.name != table_filename(t.g, t.eta):
            raise InputError(f"holds the oblique table for g = {t.g}, eta = {t.eta} (name mismatch)", path=f)
        b, b0 = t.nodes[0], t0.nodes[0]
        if (t.n_azimuth != t0.n_azimuth or not np.array_equal(t.theta_t_deg, t0.theta_t_deg)
                or not np.array_equal(b.rho_edges, b0.rho_edges) or not np.array_equal(b.k_edges, b0.k_edges)):
            raise InputError(f"theta_t nodes, azimuth or (rho, k) bins differ from {files[0].name}", path=f)
    gs = np.array(sorted({t.g for t in tabs}))
    es = np.array(sorted({t.eta for t in tabs}))
    by = {(t.g, t.eta): t for t in tabs}
    missing = [(g, e) for g in gs for e in es if (g, e) not in by]
    if missing:
        raise InputError(f"the oblique tables do not fill their (g, eta) grid: none for {missing}", path=folder)
    ordered = tuple(by[(g, e)] for g in gs for e in es)
    return ObliqueGrid(g_values=gs, eta_values=es, theta_t_deg=np.asarray(t0.theta_t_deg, np.float64),
                       n_azimuth=t0.n_azimuth, tables=ordered, folder=str(folder))


@functools.lru_cache(maxsize=8)
def _oblique_digest(folder) -> str:
    files = sorted(Path(folder).glob("g*_eta*.npz"))
    return digest(*[x for f in files for x in (f.name, f.read_bytes())])


_CACHE: dict = {}


def oblique_interp_grid(folder, dtype_name) -> InterpGrid:
    """The precomputed (v, x) grid of every bin table of the oblique grid of
    ``folder`` (multiple part; the rows of :func:`~.interp.profile_rows`),
    built once per grid and dtype and kept on disk by :mod:`birefjax.array_cache`."""
    og = load_oblique_grid(folder)
    key = (folder, dtype_name)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is og:
        return hit[1]
    nodes = [n for t in og.tables for n in t.nodes]
    # every azimuth bin of a θ node pooled by the counts of the node's sum (the
    # azimuthal average's groups, as a radial table's), so the bins share nodes
    sums = [node_sum(t, i) for t in og.tables for i in range(t.theta_t_deg.size)]
    refs = [sums[k // og.n_azimuth] for k in range(len(nodes))]
    dtype = jnp.dtype(dtype_name)

    def build():
        with jax.ensure_compile_time_eval():
            A = bin_arrays(nodes, dtype, "multiple", MIN_BIN_COUNT, pool_with=refs)
            rows, x0, hx = profile_rows([A], len(nodes), jnp.asarray(ln_a_of_v(v_nodes()), dtype), dtype)
        return {"rows": rows, "x0": x0, "hx": hx}

    cache_key = {"tables": _oblique_digest(og.folder), "dtype": dtype_name, "kind": "oblique",
                 "src": source_digest(__name__, *(f"{__package__}.{m}" for m in ("bins", "interp", "format")))}
    d = cached_arrays("oblique-grid", cache_key, build)
    out = InterpGrid(rows=np.asarray(d["rows"], dtype), x0=np.asarray(d["x0"], dtype), hx=np.asarray(d["hx"], dtype),
                     n_v=v_nodes().size, n_x=d["rows"].shape[-1] - 1, n_parts=1, n_tables=len(nodes), single=None)
    _CACHE[key] = (og, out)
    return out


def node_sum(table: ObliqueTable, i):
    """θ node ``i`` of ``table`` summed over azimuth: the :class:`ProfileTable`
    of its azimuthally averaged exits (the radial table of that beam; at
    θ_t = 0 the normal-incidence table's twin)."""
    import dataclasses

    ts = table.node_tables(i)
    C = np.stack([np.asarray(t.counts, np.float64) for t in ts])
    tot = C.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mom = lambda f: np.stack([np.asarray(getattr(t, f), np.float64) for t in ts])
        m = np.where(tot > 0, (C * mom("k_offset_mean")).sum(0) / np.maximum(tot, 1), 0.0)
        e2 = np.where(tot > 0, (C * (mom("k_offset_var") + mom("k_offset_mean") ** 2)).sum(0) / np.maximum(tot, 1), 0.0)
    return dataclasses.replace(ts[0], counts=tot.astype(np.int64), k_offset_mean=m.astype(np.float32),
                               k_offset_var=np.maximum(e2 - m * m, 0).astype(np.float32))


def check_oblique_range(g, eta, *, folder=None):
    """Raise :class:`InputError` unless concrete ``g`` and ``eta`` lie on the
    oblique grid's range (traced values are clamped by the evaluator)."""
    og = load_oblique_grid(folder)
    for name, x, vals in (("g", g, og.g_values), ("eta", eta, og.eta_values)):
        if is_concrete(x):
            a = np.asarray(x, np.float64)
            if np.any(a < vals[0] - 1e-6) or np.any(a > vals[-1] + 1e-6):
                raise InputError(f"{name} = {a} outside the oblique tables' range [{vals[0]}, {vals[-1]}]",
                                 path=og.folder, key=name)


def covers(g, eta, *, folder=None) -> bool:
    """Whether the oblique tables of ``folder`` exist and cover concrete
    ``g``, ``eta`` (traced values: whether the tables exist)."""
    try:
        check_oblique_range(g, eta, folder=folder)
    except InputError:
        return False
    return True


def _axis_corners(values, x):
    """[(index, weight)] of the linear blend of x on the sorted node
    ``values``: host indices for a concrete x (zero weights dropped), traced
    otherwise (clamped to the range)."""
    if is_concrete(x) and np.ndim(x) == 0:
        return [(i, w) for i, w in cell_np(values, float(x)) if w != 0.0] or [(0, 1.0)]
    i, t = cell(values, x)
    if values.size == 1:
        return [(i, 1 - t)]
    return [(i, 1 - t), (jnp.minimum(i + 1, values.size - 1), t)]


def _host_or_traced(v, dtype):
    """A concrete scalar as a Python float (host corners), else the array in ``dtype``."""
    return float(np.asarray(v)) if is_concrete(v) and np.ndim(v) == 0 else jnp.asarray(v, dtype)


def azimuth_weights(phi, n_azimuth: int, n_harmonics: int):
    r"""$n_\varphi W_j(\varphi)$ of the module docstring, shape ``phi.shape +
    (n_azimuth,)``: the cosine series up to ``n_harmonics`` (static, < n_φ)
    of the bin averages (bin centres φ_j = (j + ½)π/n_φ, the box of each bin
    deconvolved by sinc(mΔ/2))."""
    n, M = int(n_azimuth), int(n_harmonics)
    if not 0 <= M < n:
        raise ValueError(f"n_harmonics must be in [0, {n - 1}] for {n} azimuth bins, got {M}")
    delta = np.pi / n
    phij = (np.arange(n) + 0.5) * delta
    m = np.arange(1, M + 1)
    coef = 2 * np.cos(np.outer(m, phij)) / np.sinc(m * delta / (2 * np.pi))[:, None]  # (M, n); np.sinc(x) = sin πx/(πx)
    phi = jnp.asarray(phi)
    c = jnp.cos(phi[..., None] * jnp.asarray(m, phi.dtype))  # (..., M)
    return 1 + c @ jnp.asarray(coef, phi.dtype)


def oblique_profile(x, y, sigma_a, sigma_s_prime, eta, theta_t, *, g=0.0, n_harmonics: int = N_HARMONICS,
                    folder=None):
    r"""Multiple-scattering exitance R(x, y) (mm⁻², per unit power entering)
    of a half-space under a pencil beam entering at the origin along the
    internal polar angle ``theta_t`` (radians), in the x–z plane towards +x.

    **Arguments:** ``x``, ``y`` surface points, mm (any matching shapes);
    ``sigma_a``, ``sigma_s_prime`` (mm⁻¹), ``eta`` (n_medium/n_outside),
    ``theta_t`` (rad), ``g``: broadcast against the points; ``n_harmonics``
    (static) M of :func:`azimuth_weights` (at most n_φ − 1); ``folder`` the tables (default
    shipped). Log-linear per azimuth bin between (g, η, θ_t) nodes (traced
    values clamped to the grid; concrete ones must lie in it,
    :func:`check_oblique_range`), each corner at its own σs = σs′/(1 − g_c).
    Differentiable in every array argument; dtype follows the inputs.

    **Returns:** the shape of the broadcast points and parameters.
    """
    x, y = jnp.asarray(x), jnp.asarray(y)
    return oblique_profile_polar(jnp.sqrt(x * x + y * y), jnp.arctan2(jnp.abs(y), x), sigma_a, sigma_s_prime, eta,
                                 theta_t, g=g, n_harmonics=n_harmonics, folder=folder)


def oblique_profile_polar(r, phi, sigma_a, sigma_s_prime, eta, theta_t, *, g=0.0, n_harmonics: int = N_HARMONICS,
                          folder=None):
    r""":func:`oblique_profile` at surface points given by their distance ``r``
    (mm) from the entry point and azimuth ``phi`` ∈ [0, π] (rad) from the
    beam's plane of incidence (φ = atan2(|y|, x)).

    What is evaluated: per azimuth bin j, log F_j = Σ_c w_c (log R̃_{c,j}(σt r)
    + 2 ln σt_c) over the (g, η, θ_t) corners c (all bins of a corner in one
    vectorised pass), then Σ_j W_j(φ) F_j (module docstring). With scalar
    σa and σs′ (one material, traced or not: a fit of Δn and the axis, a
    grey medium) the v = ln(σa/σs) direction of every bin table is
    interpolated once per call (:func:`material_rows`) and each point reads
    one 4-tap row per bin table instead of a 4 × 4 window (the same value up
    to rounding); per-channel σ's take the 4 × 4 windows
    (:func:`~.interp.log_profile`). Keeping ``r`` apart from ``phi`` lets a
    caller whose points only turn with the parameters (the e-ray's azimuth)
    leave the radius, and with it the radial interpolation, without a tangent.
    """
    og = load_oblique_grid(folder)
    check_oblique_range(g, eta, folder=folder)
    r, phi = jnp.asarray(r), jnp.asarray(phi)
    dtype = jnp.result_type(r, phi, sigma_a, sigma_s_prime, eta, theta_t, float)
    r, phi = r.astype(dtype), phi.astype(dtype)
    na, nt, ne = og.n_azimuth, og.theta_t_deg.size, og.eta_values.size
    shape = jnp.broadcast_shapes(r.shape, phi.shape, *(jnp.shape(a) for a in (sigma_a, sigma_s_prime, eta, theta_t, g)))
    gc = _axis_corners(og.g_values, _host_or_traced(g, dtype))
    ec = _axis_corners(og.eta_values, _host_or_traced(eta, dtype))
    tc = _axis_corners(og.theta_t_deg, _host_or_traced(theta_t, dtype) * (180.0 / np.pi))
    bins = jnp.arange(na, dtype=jnp.int32)
    # a traced index or weight (the parameters' shape) gains the bins' axis
    tail = lambda a: a if isinstance(a, (int, float)) else jnp.asarray(a)[..., None]
    # (stacked indices of the corner's bin tables, its g index, weight)
    corners = [(tail(((ig * ne + ie) * nt + it) * na) + bins, ig, tail(wg * we * wt))
               for ig, wg in gc for ie, we in ec for it, wt in tc]
    W = azimuth_weights(phi, na, min(int(n_harmonics), na - 1))  # phi.shape + (na,)
    G = oblique_interp_grid(folder, jnp.dtype(dtype).name)
    if np.ndim(sigma_a) == 0 and np.ndim(sigma_s_prime) == 0:
        M = material_rows(G, og.g_values, jnp.asarray(sigma_a, dtype), jnp.asarray(sigma_s_prime, dtype))
        n_x = G.n_x
        logF = jnp.zeros(r.shape + (na,), dtype)
        for t, _, w in corners:
            rho = M.sigma_t[t] * r[..., None]
            x0, hx = M.x0[t], M.hx[t]
            jx, tx, _ = locate(safe_log(rho), x0, hx, n_x)
            P = windows(M.rows, jnp.broadcast_to(t, jx.shape), jx - 1, (1, 4))[..., 0, :]
            wx, _ = cr_list(tx)
            L = dot4(wx, P) + jnp.maximum(rho - jnp.exp(x0 + (n_x - 2) * hx), 0) * M.slope[t]
            logF = logF + w * (L + M.log_st2[t])
    else:
        sa, sp = jnp.asarray(sigma_a, dtype)[..., None], jnp.asarray(sigma_s_prime, dtype)[..., None]
        eta_d, g_d = jnp.asarray(eta, dtype)[..., None], jnp.asarray(g, dtype)[..., None]
        g_nodes = jnp.asarray(og.g_values, dtype)
        cj = [(t, tail(g_nodes[ig]) if not isinstance(ig, int) else float(og.g_values[ig]), w) for t, ig, w in corners]
        logF = log_profile(G, None, r[..., None], sa, sp, eta_d, g_d, corners=cj)[0]
    out = jnp.sum(W * jnp.exp(logF), axis=-1)
    return jnp.maximum(jnp.broadcast_to(out, shape), 0.0)


class MaterialRows(NamedTuple):
    """Every bin table of an oblique grid at one material (:func:`material_rows`), stacked (T, ...)."""

    rows: jnp.ndarray  # (T, n_x) log R̃ on the table's x = ln ρ̃ nodes, the v direction interpolated
    slope: jnp.ndarray  # (T,) tail slope d log R̃/dρ̃ beyond the last node (≤ 0)
    x0: jnp.ndarray  # (T,) first (ghost) x node
    hx: jnp.ndarray  # (T,) x node step
    sigma_t: jnp.ndarray  # (T,) σa + σs′/(1 − g_t), mm⁻¹
    log_st2: jnp.ndarray  # (T,) 2 ln σt


def material_rows(G: InterpGrid, g_values, sigma_a, sigma_s_prime) -> MaterialRows:
    r"""The rows of the precomputed grid ``G`` (:func:`oblique_interp_grid`)
    at one material: scalar ``sigma_a``, ``sigma_s_prime`` (mm⁻¹, traced or
    not), each table at σs = σs′/(1 − g) of its own g node (``g_values``,
    g-major stacking). The v = ln(σa/σs) direction of
    :func:`~.cubic.bicubic` done once per table — the same Catmull–Rom
    weights, continued linearly above V_MAX; the tail slope held at its
    V_MAX value there, as :func:`~.interp.log_profile` — so that a point then reads one
    4-tap row per table instead of a 4 × 4 window (the bicubic sum is
    separable: $\sum_k w^v_k \sum_i w^x_i P_{ki} = \sum_i w^x_i \sum_k w^v_k P_{ki}$).
    T·4·(n_x + 1) values gathered per call, whatever the number of points.
    Differentiable in σa, σs′."""
    T, n_v, n_x = G.n_tables, G.n_v, G.n_x
    dtype = jnp.result_type(sigma_a, sigma_s_prime)
    g_t = jnp.asarray(np.repeat(np.asarray(g_values, np.float64), T // np.size(g_values)), dtype)
    sigma_s = sigma_s_prime / (1 - g_t)
    st = sigma_a + sigma_s
    v = v_of(sigma_a, sigma_s)
    jv, tv, _ = locate(v, V_MIN - V_STEP, V_STEP, n_v)
    ex = jnp.maximum(v - V_MAX, 0) / V_STEP
    wv, dwv = catmull_rom(tv)  # (T, 4)
    row = jnp.arange(T, dtype=jnp.int32) * n_v + jv - 1
    win = windows(jnp.asarray(G.rows, dtype), row, jnp.zeros_like(row), (4, n_x + 1))  # (T, 4, n_x + 1)
    line = jnp.einsum("tk,tkx->tx", wv + ex[:, None] * dwv, win[..., :n_x], precision=jax.lax.Precision.HIGHEST)
    slope = jnp.minimum(jnp.sum(wv * win[..., n_x], axis=-1), 0)
    return MaterialRows(line, slope, jnp.asarray(G.x0, dtype), jnp.asarray(G.hx, dtype), st, 2 * safe_log(st))


__all__ = ["N_HARMONICS", "MaterialRows", "ObliqueGrid", "azimuth_weights", "check_oblique_range", "covers", "load_oblique_grid",
           "material_rows", "oblique_interp_grid", "oblique_profile", "oblique_profile_polar",
           "oblique_table_dir"]
