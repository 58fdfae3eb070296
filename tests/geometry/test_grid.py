"""The triangle grid (geometry.grid): cell lists and the in-cell flight
against a brute-force float64 ray–triangle test over every face."""

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.geometry import box_mesh, cup_mesh
from birefjax.geometry.grid import (
    cell_flight,
    cell_index,
    in_grid,
    triangle_box_overlap,
    triangle_grid,
)


def _brute_closest(x, d, t_max, verts):
    """Möller–Trumbore over all faces, float64: (t, face) of the closest hit in (0, t_max), or (inf, -1)."""
    e1, e2 = verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("fk,fk->f", e1, p)
    inv = 1 / np.where(det == 0, 1, det)
    s = x - verts[:, 0]
    u = np.einsum("fk,fk->f", s, p) * inv
    q = np.cross(s, e1)
    v = np.einsum("k,fk->f", d, q) * inv
    t = np.einsum("fk,fk->f", e2, q) * inv
    ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < t_max)
    if not ok.any():
        return np.inf, -1
    j = int(np.argmin(np.where(ok, t, np.inf)))
    return float(t[j]), j


def test_triangle_box_overlap_cases():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]] * 3)
    centre = np.array([[0.2, 0.2, 0.0], [0.2, 0.2, 0.6], [2.0, 2.0, 0.0]])
    half = np.full((3, 3), 0.5)
    assert triangle_box_overlap(tri, centre, half).tolist() == [True, False, False]
    # the box touches the hypotenuse's far side only diagonally: separated by the edge axis
    assert not triangle_box_overlap(tri[:1], np.array([[0.9, 0.9, 0.0]]), np.full((1, 3), 0.2))[0]


def test_cell_flight_matches_brute_force():
    rng = np.random.default_rng(3)
    for mesh in (cup_mesh(n_segments=32, n_rings=6), box_mesh((10.0, 10.0, 10.0))):
        grid = triangle_grid(mesh, dtype=jnp.float32)
        lo, hi = mesh.bounds
        b = 1500
        x = rng.uniform(lo, hi, (b, 3))
        d = rng.normal(size=(b, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t_max = rng.exponential(0.5 * float(grid.h), b)
        X = tuple(jnp.asarray(x[:, i], jnp.float32) for i in range(3))
        D = tuple(jnp.asarray(d[:, i], jnp.float32) for i in range(3))
        cell = cell_index(grid, X, D)
        t_hit, face, t_exit, nxt, dense = map(np.asarray, jax.jit(cell_flight)(grid, cell, X, D, jnp.asarray(t_max, jnp.float32)))
        assert np.all(t_exit >= 0) and np.all(t_exit <= np.sqrt(3) * float(grid.h) * 1.001)
        verts = mesh.vertices[mesh.faces]
        checked = hits = 0
        for i in np.nonzero(~dense)[0]:
            t_ref, f_ref = _brute_closest(x[i], d[i], min(t_max[i], t_exit[i]), verts)
            checked += 1
            if f_ref >= 0:
                hits += 1
                assert face[i] == f_ref or abs(t_hit[i] - t_ref) < 1e-4, (i, face[i], f_ref, t_hit[i], t_ref)
            else:
                # a miss, or a hit within rounding of the segment's end
                assert face[i] < 0 or abs(t_hit[i] - min(t_max[i], t_exit[i])) < 1e-4
        assert checked > 1000 and hits > 50
        # the next cell is a face neighbour of the cell
        nx, ny, _ = grid.shape
        ok = nxt >= 0
        a, b_ = np.asarray(cell)[ok], nxt[ok]
        assert np.all(np.abs(_ijk(a, nx, ny) - _ijk(b_, nx, ny)).sum(1) == 1)


def _ijk(c, nx, ny):
    return np.stack([c % nx, (c // nx) % ny, c // (nx * ny)], 1)


def test_grid_lists_every_triangle_of_a_cell():
    """Every face that meets a sparse cell's box is in the cell's list (points sampled on faces)."""
    mesh = cup_mesh(n_segments=24, n_rings=4)
    grid = triangle_grid(mesh, dtype=jnp.float64)
    rng = np.random.default_rng(0)
    f = rng.integers(0, mesh.n_faces, 4000)
    u, v = rng.random((2, 4000))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    tri = mesh.vertices[mesh.faces[f]]
    pts = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    zero = tuple(jnp.zeros(4000) for _ in range(3))
    cell = np.asarray(cell_index(grid, tuple(jnp.asarray(pts[:, i]) for i in range(3)), zero))
    slot = np.asarray(grid.slot)[cell]
    table = np.asarray(grid.table)
    k = grid.max_per_cell
    for i in np.nonzero(slot >= 0)[0]:
        assert f[i] in table[slot[i], 9 * k:].astype(int)


def test_cell_flight_hits_what_the_bvh_hits():
    """For fixed segments inside a sparse cell, the cell's list gives the
    same closest hit (face and t) as the BVH's cast over the whole mesh
    (:func:`birefjax.geometry.closest_hit_lanes`, the walk's query)."""
    from birefjax.geometry import build_bvh, closest_hit_lanes, lane_bvh

    mesh = cup_mesh(n_segments=32, n_rings=6)
    grid = triangle_grid(mesh, dtype=jnp.float32)
    lanes = lane_bvh(build_bvh(mesh, leaf_size=4, dtype=jnp.float32))
    rng = np.random.default_rng(11)
    lo, hi = mesh.bounds
    b = 4000
    x = rng.uniform(lo, hi, (b, 3))
    d = rng.normal(size=(b, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X = tuple(jnp.asarray(x[:, i], jnp.float32) for i in range(3))
    D = tuple(jnp.asarray(d[:, i], jnp.float32) for i in range(3))
    t_max = jnp.asarray(rng.exponential(float(grid.h), b), jnp.float32)
    cell = cell_index(grid, X, D)
    t_hit, face, t_exit, _, dense = jax.jit(cell_flight)(grid, cell, X, D, t_max)
    seg = jnp.minimum(t_max, t_exit)
    t_b, f_b = closest_hit_lanes(lanes, X, D, seg, jnp.ones((b,), bool))
    t_hit, face, dense, t_b, f_b = map(np.asarray, (t_hit, face, dense, t_b, f_b))
    sparse = ~dense
    assert sparse.sum() > 3000 and (sparse & (f_b >= 0)).sum() > 100
    np.testing.assert_array_equal(face[sparse], f_b[sparse])
    hit = sparse & (f_b >= 0)
    np.testing.assert_allclose(t_hit[hit], t_b[hit], rtol=1e-6, atol=1e-6)


def test_a_point_beyond_a_face_leaves_the_grid():
    """A point a hair outside a face of the 100 mm cube (a photon through the
    face by rounding) lies in the grid's padded box but its flight outwards
    ends at the grid's wall with no cell beyond (``next_cell = -1``), and a
    point past the pad is outside the box (``in_grid``), while ``cell_index``
    clips both to a boundary cell: the walk must book such a lane as LEAKED,
    never fly it from the clipped cell (that lane never ended: 2·10⁶ steps,
    the bench_mesh regression of 2026-12-25)."""
    grid = triangle_grid(box_mesh((100.0,) * 3, center=(0.0, 0.0, 50.0)), dtype=jnp.float32)
    pad = float(-50.0 - grid.lo[0])
    assert 0 < pad < 1e-3
    x = jnp.asarray([-50.0 - pad / 2, -50.0 - 2 * pad, 0.0, 10.0], jnp.float32)
    X = (x, jnp.zeros(4, jnp.float32), jnp.full(4, 10.0, jnp.float32))
    D = (jnp.asarray([-1.0, -1.0, -1.0, 1.0], jnp.float32), jnp.zeros(4, jnp.float32), jnp.zeros(4, jnp.float32))
    np.testing.assert_array_equal(np.asarray(in_grid(grid, X)), [True, False, True, True])
    cell = cell_index(grid, X, D)
    assert int(cell[0]) == int(cell[1]) == int(cell[2])  # clipped to the boundary cell
    t_hit, face, t_exit, nxt, dense = cell_flight(grid, cell, X, D, jnp.full(4, 1e3, jnp.float32))
    assert not bool(jnp.any(dense))
    assert int(face[0]) == -1 and int(nxt[0]) == -1 and float(t_exit[0]) < pad  # out through the grid's wall
    assert int(face[2]) >= 0 and abs(float(t_hit[2]) - 50.0) < 1e-4  # from inside: the face x = -50
    assert int(face[3]) == -1 and int(nxt[3]) == int(cell[3]) + 1  # inside, heading +x: into the next cell
