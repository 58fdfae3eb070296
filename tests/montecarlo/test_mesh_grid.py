"""The mesh walk's grid flight (simulate_mesh's ``grid_max_per_cell``,
geometry.grid) against the safe-ball/BVH flight on a non-convex mesh: both
are exact (a free path is memoryless, so stopping it at a cell wall and
drawing a fresh one there changes no distribution; Amanatides & Woo 1987 for
the cell stepping), so the tallies agree within their Monte Carlo errors.
The hit-for-hit check of one flight against the BVH is
tests/geometry/test_grid.py::test_cell_flight_hits_what_the_bvh_hits."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import cup_mesh
from birefjax.geometry.grid import triangle_grid
from birefjax.medium import Medium
from birefjax.montecarlo import PencilBeam, simulate_mesh

# a coarse cup: the beam enters the outer wall at mid height; light guided
# by the 3 mm wall crosses many cells, some re-enters through the inside
CUP = cup_mesh(n_segments=24, n_rings=3)
MEDIUM = Medium(sigma_a=0.02, sigma_s=1.0, g=0.0, n_o=1.4)
Z = 0.5 * float(CUP.bounds[0, 2] + CUP.bounds[1, 2])
BEAM = PencilBeam((float(CUP.bounds[1, 0]) + 5.0, 0.0, Z), (-1.0, 0.0, 0.0))


@pytest.mark.slow
def test_grid_flight_matches_the_bvh_flight_on_the_cup():
    grid = triangle_grid(CUP, dtype=jnp.float32)
    slot = np.asarray(grid.slot)
    assert np.sum(slot > 0) > 10 * np.sum(slot < 0)  # the grid is used: most cells with faces are sparse
    run = lambda k, **kw: simulate_mesh(jax.random.key(k), CUP, MEDIUM, n_photons=6000, source=BEAM, batch=256,
                                        dtype=jnp.float32, **kw)
    a, b = run(1), run(2, grid_max_per_cell=0)
    for v, e in (("total_reflectance", "total_reflectance_stderr"), ("absorbed", "absorbed_stderr"),
                 ("specular", "specular_stderr")):
        va, vb = float(getattr(a, v)), float(getattr(b, v))
        err = np.hypot(float(getattr(a, e)), float(getattr(b, e)))
        assert abs(va - vb) < 4 * err + 1e-6, (v, va, vb, err)
    # the exitance by face kind (outer wall, inner wall, rim/base tops): the
    # wall-guided light and the re-entered light, where the two flights differ
    n = CUP.face_normals()
    c = CUP.vertices[CUP.faces].mean(1)
    radial = (n[:, 0] * c[:, 0] + n[:, 1] * c[:, 1]) / np.maximum(np.hypot(c[:, 0], c[:, 1]), 1e-9)
    kinds = [radial > 0.5, radial < -0.5, np.abs(n[:, 2]) > 0.5]
    area = a.face_areas
    for sel in kinds:
        ea, eb = (float(np.sum(r.face_exitance[sel] * area[sel])) for r in (a, b))
        err = np.hypot(*(float(np.sqrt(np.sum((r.face_exitance_errors[sel] * area[sel]) ** 2))) for r in (a, b)))
        assert err > 0 and abs(ea - eb) < 4 * err, (ea, eb, err)
    np.testing.assert_allclose(a.energy_balance, 1.0, atol=2e-3)

