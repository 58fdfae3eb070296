r"""The (g, η) grid of table files: loading, range checks, and the cell weights between grid tables.

Each table holds one (g, η); a request between grid points blends the corner
tables bilinearly (in log R, :mod:`birefjax.scatter.tables.exact` and
:mod:`birefjax.scatter.tables.interp`). This module finds the tables
(:func:`load_grid`), checks a request against them (:func:`check_table_range`:
never extrapolate, never read a missing table) and owns the one cell lookup
of a value on sorted grid nodes, :func:`cell` (JAX, traced values allowed)
with its host twin :func:`cell_np` (concrete values, zero-weight corners
dropped), and the 4-corner blend built from two cells,
:func:`bilinear_corners`.
"""

import functools
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...array_cache import digest
from ...errors import InputError
from .format import ProfileTable, table_filename

PARTS = ("total", "multiple", "single")


def table_dir() -> Path:
    """Folder of the shipped tables (package data)."""
    return Path(str(resources.files("birefjax") / "data" / "profile_tables"))


class TableGrid(eqx.Module):
    """The shipped tables on their (g, η) grid (``present[i, j]``: a table for
    ``g_values[i]``, ``eta_values[j]`` was found)."""

    g_values: np.ndarray
    eta_values: np.ndarray
    present: np.ndarray
    tables: tuple
    folder: str = eqx.field(static=True)


@functools.lru_cache(maxsize=4)
def load_grid(folder=None) -> TableGrid:
    """Load every ``g*_eta*.npz`` table of ``folder`` (default: the shipped
    package data) onto its (g, η) grid. Tables must share their bins."""
    folder = Path(folder) if folder is not None else table_dir()
    files = sorted(folder.glob("g*_eta*.npz")) if folder.is_dir() else []
    if not files:
        raise InputError("no profile tables (g*_eta*.npz) found", path=folder)
    tabs = [ProfileTable.load(f) for f in files]
    for f, t in zip(files, tabs, strict=True):
        if f.name != table_filename(t.g, t.eta):
            raise InputError(f"holds the table for g = {t.g}, eta = {t.eta} (name mismatch)", path=f)
        if t.rho_edges.shape != tabs[0].rho_edges.shape or np.any(t.rho_edges != tabs[0].rho_edges) \
                or t.k_edges.shape != tabs[0].k_edges.shape or np.any(t.k_edges != tabs[0].k_edges):
            raise InputError(f"bins differ from {files[0].name}", path=f)
    gs = np.array(sorted({t.g for t in tabs}))
    es = np.array(sorted({t.eta for t in tabs}))
    present = np.zeros((gs.size, es.size), bool)
    grid = [[None] * es.size for _ in gs]
    for t in tabs:
        i, j = int(np.searchsorted(gs, t.g)), int(np.searchsorted(es, t.eta))
        present[i, j] = True
        grid[i][j] = t
    # missing grid points are filled by a present table (never used: every
    # concrete request that needs one raises, see check_table_range)
    fill = tabs[0]
    ordered = tuple(grid[i][j] or fill for i in range(gs.size) for j in range(es.size))
    return TableGrid(g_values=gs, eta_values=es, present=present, tables=ordered, folder=str(folder))


@functools.lru_cache(maxsize=8)
def tables_digest(folder) -> str:
    """Digest of the table files (names and bytes) of a loaded grid's folder:
    the key of everything precomputed from them."""
    files = sorted(Path(folder).glob("g*_eta*.npz"))
    return digest(*[x for f in files for x in (f.name, f.read_bytes())])


def is_concrete(x) -> bool:
    """Whether ``x`` is a value (not a tracer): concrete values are checked and
    may take host-side shortcuts."""
    return not isinstance(x, jax.core.Tracer)


# ---------------------------------------------------------------- cells on the grid
def cell(values, x):
    """Lower grid index and weight of x on the sorted ``values`` (clamped)."""
    v = jnp.asarray(values, x.dtype)
    if values.size == 1:
        return jnp.zeros(x.shape, jnp.int32), jnp.zeros_like(x)
    i = jnp.clip(jnp.searchsorted(v, x, side="right") - 1, 0, values.size - 2)
    t = jnp.clip((x - v[i]) / (v[i + 1] - v[i]), 0, 1)
    return i.astype(jnp.int32), t


def cell_np(values, x):
    """[(index, weight)] of the linear interpolation of concrete x on sorted
    ``values`` (clamped): the host twin of :func:`cell`."""
    if values.size == 1:
        return [(0, 1.0)]
    i = int(np.clip(np.searchsorted(values, x, side="right") - 1, 0, values.size - 2))
    t = float(np.clip((x - values[i]) / (values[i + 1] - values[i]), 0, 1))
    return [(i, 1 - t), (i + 1, t)]


def bilinear_corners(i, t, n, j, s, m):
    """The 4 corners ``((i, j), weight)`` of the bilinear blend at cell ``i``,
    fraction ``t`` of an axis of ``n`` nodes and cell ``j``, fraction ``s`` of
    one of ``m`` (the upper index clamped, so a one-node axis is its node):
    (i, j), (i, j+1), (i+1, j), (i+1, j+1) with weights (1−t)(1−s), (1−t)s,
    t(1−s), ts."""
    i1, j1 = jnp.minimum(i + 1, n - 1), jnp.minimum(j + 1, m - 1)
    return (((i, j), (1 - t) * (1 - s)), ((i, j1), (1 - t) * s), ((i1, j), t * (1 - s)), ((i1, j1), t * s))


def corner_tables(grid: TableGrid, g, eta):
    """[(flat table index, its g, weight)] of the 4 corner tables, bilinear in (g, η)."""
    ig, tg = cell(grid.g_values, g)
    ie, te = cell(grid.eta_values, eta)
    ng, ne = grid.g_values.size, grid.eta_values.size
    gv = jnp.asarray(grid.g_values, g.dtype)
    return [(gi * ne + ei, gv[gi], w) for (gi, ei), w in bilinear_corners(ig, tg, ng, ie, te, ne)]


def static_corners(grid: TableGrid, g, eta):
    """The corner list of :func:`corner_tables` for concrete scalar g and η
    (Python values, no tracer), without the corners of zero weight: one
    table on a grid node, two on a grid line. None when g or η is traced or
    not a scalar (then all 4 corners are evaluated)."""
    if not (is_concrete(g) and is_concrete(eta)) or np.size(g) != 1 or np.size(eta) != 1:
        return None
    out = []
    ne = grid.eta_values.size
    for (gi, wg) in cell_np(grid.g_values, float(np.asarray(g))):
        for (ei, we) in cell_np(grid.eta_values, float(np.asarray(eta))):
            if wg * we > 0:
                out.append((gi * ne + ei, float(grid.g_values[gi]), wg * we))
    return out


# ---------------------------------------------------------------- range checks
def check_table_range(g, eta, *, folder=None):
    """Raise :class:`InputError` unless every (g, η) lies inside the table grid
    and the grid tables around it are present. Values must be concrete
    (under ``jit`` the evaluators clamp traced g and η to the grid instead;
    call this check outside ``jit``)."""
    grid = load_grid(folder)
    g_np = np.asarray(g, np.float64)
    e_np = np.asarray(eta, np.float64)
    tol = 1e-6
    for name, vals, grid_vals in (("g", g_np.ravel(), grid.g_values), ("eta", e_np.ravel(), grid.eta_values)):
        bad = vals[(vals < grid_vals[0] - tol) | (vals > grid_vals[-1] + tol) | ~np.isfinite(vals)]
        if bad.size:
            raise InputError(
                f"{float(bad[0])} is outside the profile table grid [{grid_vals[0]}, {grid_vals[-1]}] "
                "(no extrapolation)", key=name)
    for gv, ev in sorted({(float(a), float(b)) for a, b in np.broadcast(g_np, e_np)}):
        for i in _needed(grid.g_values, gv):
            for j in _needed(grid.eta_values, ev):
                if not grid.present[i, j]:
                    raise InputError(
                        f"profile table for g = {grid.g_values[i]}, eta = {grid.eta_values[j]} is not built "
                        f"(needed for g = {gv}, eta = {ev})",
                        path=Path(grid.folder) / table_filename(grid.g_values[i], grid.eta_values[j]))


def _needed(values, x, tol=1e-6):
    """Grid indices that weigh more than ``tol`` at concrete x (inside the grid ± tol)."""
    return [k for k, w in cell_np(values, x) if w > tol]


def check_request(part, g, eta, folder):
    """Check a request's ``part`` and, where concrete, its g and η against the
    grid of ``folder`` (:func:`check_table_range`); traced values pass (the
    evaluators clamp them)."""
    if part not in PARTS:
        raise InputError(f"part must be one of {', '.join(PARTS)}, got {part!r}", key="part")
    # a concrete value is checked even when the other one is traced
    grid = load_grid(folder)
    check_table_range(g if is_concrete(g) else grid.g_values[0],
                      eta if is_concrete(eta) else grid.eta_values[0], folder=folder)


__all__ = ["PARTS", "TableGrid", "bilinear_corners", "cell", "cell_np", "check_request", "check_table_range",
           "corner_tables", "is_concrete", "load_grid", "static_corners", "table_dir", "tables_digest"]
