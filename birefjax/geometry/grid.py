"""A uniform grid of cells, each with the list of triangles that meet it.

The photon walk inside a mesh (:func:`birefjax.montecarlo.simulate_mesh`)
flies from cell to cell: a free flight that stays inside the photon's cell
can only meet the triangles listed for that cell, so its closest hit is an
element-wise test against at most ``max_per_cell`` triangles, with no BVH
traversal (the voxel stepping of Amanatides & Woo, "A fast voxel traversal
algorithm for ray tracing", Eurographics 1987, with the triangle lists of a
uniform grid; Fujimoto, Tanaka & Iwata, "ARTS: accelerated ray-tracing
system", IEEE CG&A 6(4), 16 (1986)).

A cell's list holds every triangle that meets the cell's box grown by a
margin on each side (the separating-axis triangle–box test of
Akenine-Möller, "Fast 3D triangle-box overlap testing", J. Graph. Tools
6(1), 29 (2001)): a superset of the triangles a segment inside the cell can
hit. Cells that meet more than ``max_per_cell`` triangles are *dense*
(``slot = -1``); the walk falls back to the BVH there.
"""

import equinox as eqx
import jax
import numpy as np

from .mesh import Mesh

__all__ = ["TriangleGrid", "triangle_grid", "triangle_box_overlap", "cell_index", "cell_flight", "in_grid"]

# the cell's box is grown by this fraction of the cell size on each side
GRID_MARGIN = 1e-3


class TriangleGrid(eqx.Module):
    """Cells of side ``h`` from ``lo``; ``shape`` (static) cells per axis,
    flat index ``i + nx (j + ny k)``.

    - ``slot`` ``(nx·ny·nz,)`` int32: row of the cell in ``table``, ``-1``
      for a dense cell (more than ``max_per_cell`` triangles); row 0 is the
      empty list.
    - ``table`` ``(S, 10 K)``: per row, K slots of 9 corner coordinates
      (column ``9 j + 3 c + i``: coordinate i of corner c of slot j), then the
      K face ids as floats (``-1`` padding; exact below 2²⁴ faces).
    """

    lo: jax.Array
    h: jax.Array
    slot: jax.Array
    table: jax.Array
    shape: tuple = eqx.field(static=True)
    max_per_cell: int = eqx.field(static=True)


def triangle_box_overlap(tri, centre, half):
    """Separating-axis test, triangles ``tri`` ``(N, 3, 3)`` against boxes of
    centre ``centre`` and half-sizes ``half`` ``(N, 3)`` → ``(N,)`` bool
    (touching counts as overlap). NumPy."""
    v = tri - centre[:, None, :]
    e = half
    ok = np.all(v.min(1) <= e, axis=1) & np.all(v.max(1) >= -e, axis=1)
    edges = (v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2])
    axes = [np.cross(np.broadcast_to(np.eye(3)[i], f.shape), f) for f in edges for i in range(3)]
    axes.append(np.cross(edges[0], edges[1]))  # the triangle's normal
    for a in axes:
        p = np.einsum("nk,nck->nc", a, v)
        r = np.einsum("nk,nk->n", np.abs(a), e)
        ok &= (p.min(1) <= r) & (p.max(1) >= -r)
    return ok


def _cell_lists(vertices, faces, lo, h, shape, margin):
    """(flat cell index, face id) of every overlapping pair."""
    tv = vertices[faces]
    tlo = np.clip(np.floor((tv.min(1) - margin - lo) / h).astype(np.int64), 0, shape - 1)
    thi = np.clip(np.floor((tv.max(1) + margin - lo) / h).astype(np.int64), 0, shape - 1)
    ext = thi - tlo + 1
    cnt = np.prod(ext, axis=1)
    tri = np.repeat(np.arange(len(faces)), cnt)
    off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    e = ext[tri]
    ijk = tlo[tri] + np.stack([off % e[:, 0], (off // e[:, 0]) % e[:, 1], off // (e[:, 0] * e[:, 1])], 1)
    centre = lo + (ijk + 0.5) * h
    keep = triangle_box_overlap(tv[tri], centre, np.full_like(centre, 0.5 * h + margin))
    ijk, tri = ijk[keep], tri[keep]
    return ijk[:, 0] + shape[0] * (ijk[:, 1] + shape[1] * ijk[:, 2]), tri


def _layout(lo, hi, h):
    shape = np.maximum(np.ceil((hi - lo) / h - 1e-9).astype(np.int64), 1)
    return shape


def triangle_grid(mesh: Mesh, *, max_per_cell: int = 8, dense_fraction: float = 0.025,
                  max_cells: int = 2**21, dtype=None) -> TriangleGrid:
    """The grid of ``mesh`` with the largest cells (sides halved from the
    bounding box's longest side, then refined by √2 steps) for which at most
    ``dense_fraction`` of the non-empty cells are dense, within
    ``max_cells`` cells. NumPy build; the arrays in ``dtype``."""
    import jax.numpy as jnp

    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    lo0, hi0 = v.min(0), v.max(0)
    span = float(np.max(hi0 - lo0))
    pad = 1e-6 * max(span, 1.0)
    lo, hi = lo0 - pad, hi0 + pad
    best = None
    h = span * (1 + 1e-6)
    while True:
        shape = _layout(lo, hi, h)
        if int(np.prod(shape)) > max_cells:
            break
        cell, tri = _cell_lists(v, f, lo, h, shape, GRID_MARGIN * h)
        counts = np.bincount(cell, minlength=int(np.prod(shape)))
        nonempty = counts[counts > 0]
        best = (h, shape, cell, tri, counts)
        if nonempty.size and np.mean(nonempty > max_per_cell) <= dense_fraction:
            break
        h /= np.sqrt(2.0)
    h, shape, cell, tri, counts = best
    n_cells = int(np.prod(shape))
    k = int(max_per_cell)
    sparse = (counts > 0) & (counts <= k)
    slot = np.full(n_cells, -1, np.int64)
    slot[counts == 0] = 0
    rows = np.nonzero(sparse)[0]
    slot[rows] = np.arange(1, rows.size + 1)
    table = np.zeros((rows.size + 1, 10 * k), np.float64)
    table[:, 9 * k:] = -1
    order = np.argsort(cell, kind="stable")
    cell, tri = cell[order], tri[order]
    use = sparse[cell]
    cell, tri = cell[use], tri[use]
    first = np.searchsorted(cell, cell, side="left")
    j = np.arange(cell.size) - first
    r = slot[cell]
    corners = v[f[tri]].reshape(-1, 9)
    for c in range(9):
        table[r, 9 * j + c] = corners[:, c]
    table[r, 9 * k + j] = tri
    dt = jnp.dtype(dtype) if dtype is not None else jnp.zeros(()).dtype
    return TriangleGrid(
        lo=jnp.asarray(lo, dt), h=jnp.asarray(h, dt), slot=jnp.asarray(slot, jnp.int32),
        table=jnp.asarray(table, dt), shape=tuple(int(s) for s in shape), max_per_cell=k,
    )


# ---------------------------------------------------------------- lane queries (JAX)
CELL_NUDGE = 1e-4  # a point's cell is looked up this fraction of h ahead along its direction (< GRID_MARGIN)


def _unflat(grid: TriangleGrid, cell):
    nx, ny, _ = grid.shape
    return cell % nx, (cell // nx) % ny, cell // (nx * ny)


def cell_index(grid: TriangleGrid, point, direction):
    """Flat cell of each lane's point (3-tuples of ``(B,)`` arrays), looked up
    ``CELL_NUDGE · h`` ahead along ``direction`` (a point on a cell wall is
    in the cell it is heading into), clipped to the grid."""
    import jax.numpy as jnp

    ijk = []
    for i in range(3):
        q = jnp.floor((point[i] + CELL_NUDGE * grid.h * direction[i] - grid.lo[i]) / grid.h)
        ijk.append(jnp.clip(q, 0, grid.shape[i] - 1).astype(jnp.int32))
    nx, ny, _ = grid.shape
    return ijk[0] + nx * (ijk[1] + ny * ijk[2])


def in_grid(grid: TriangleGrid, point):
    """Whether each lane's point (3-tuple of ``(B,)`` arrays) lies in the
    grid's box (the mesh's bounding box, padded): ``(B,)`` bool. A point
    outside it is outside the mesh, while :func:`cell_index` clips it to a
    boundary cell."""
    import jax.numpy as jnp

    inside = jnp.ones(jnp.shape(point[0]), bool)
    for i in range(3):
        q = (point[i] - grid.lo[i]) / grid.h
        inside &= (q >= 0) & (q <= grid.shape[i])
    return inside


def cell_flight(grid: TriangleGrid, cell, origin, direction, t_max):
    """One lane-wise flight inside the cell ``cell`` (flat, ``(B,)`` int32).

    Returns ``(t_hit, face, t_exit, next_cell, dense)``: the closest hit
    ``0 < t < min(t_max, t_exit)`` among the cell's triangles (the watertight
    test :func:`birefjax.geometry.bvh.sheared_test`; ``t_hit = inf``,
    ``face = -1`` when none), the distance ``t_exit ≥ 0`` to the cell's wall
    along ``direction``, the cell beyond that wall (``-1`` outside the grid),
    and whether ``cell`` is dense (then the hit is not computed: use the BVH).
    """
    import jax.numpy as jnp

    from .bvh import ray_setup, sheared_distance

    dt = origin[0].dtype
    inf = jnp.asarray(jnp.inf, dt)
    slot = grid.slot[cell]
    dense = slot < 0
    row = grid.table[jnp.maximum(slot, 0)].T  # (10 K, B): one row gather per lane
    ijk = _unflat(grid, cell)
    t_exit, axis = inf, jnp.zeros(cell.shape, jnp.int32)
    for i in range(3):
        d = direction[i]
        wall = grid.lo[i] + (ijk[i] + (d > 0).astype(jnp.int32)).astype(dt) * grid.h
        ti = jnp.where(d != 0, (wall - origin[i]) / jnp.where(d != 0, d, 1), inf)
        nearer = ti < t_exit
        t_exit, axis = jnp.where(nearer, ti, t_exit), jnp.where(nearer, i, axis)
    t_exit = jnp.maximum(t_exit, 0)
    nxt = list(ijk)
    for i in range(3):
        sgn = jnp.where(direction[i] > 0, 1, -1).astype(jnp.int32)
        nxt[i] = jnp.where(axis == i, ijk[i] + sgn, ijk[i])
    inside = jnp.ones(cell.shape, bool)
    for i in range(3):
        inside &= (nxt[i] >= 0) & (nxt[i] < grid.shape[i])
    nx, ny, _ = grid.shape
    next_cell = jnp.where(inside, nxt[0] + nx * (nxt[1] + ny * nxt[2]), -1)
    ray = ray_setup(tuple(direction[i] for i in range(3)))
    best_t = jnp.minimum(t_max, t_exit)
    best_f = jnp.full(cell.shape, -1, jnp.int32)
    k = grid.max_per_cell
    for j in range(k):
        a, b, c = (tuple(row[9 * j + 3 * q + i] - origin[i] for i in range(3)) for q in range(3))
        fj = row[9 * k + j]
        t = sheared_distance(ray, a, b, c, fj >= 0)
        found = (t > 0) & (t < best_t)
        best_t = jnp.where(found, t, best_t)
        best_f = jnp.where(found, fj.astype(jnp.int32), best_f)
    t_hit = jnp.where(best_f >= 0, best_t, inf)
    return t_hit, best_f, t_exit, next_cell, dense
