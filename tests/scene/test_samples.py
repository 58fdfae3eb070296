"""The library's mesh sample-set builder (birefjax.scene.build_samples).

Reference: the centroid set is a midpoint quadrature of the surface, exact
for linear integrands, so Σ A_j = mesh area and Σ A_j x_j = Σ_faces A_f c_f
(area times centroid, computed here from the triangles with numpy).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import cup_mesh, validate_mesh
from birefjax.scene import RenderConfig, build_samples


@pytest.fixture(scope="module")
def mesh():
    return validate_mesh(cup_mesh(60.0, 30.0, 3.0, 4.0, 12, 2))


def _face_moments(mesh):
    tris = np.asarray(mesh.triangles(), np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    return area.sum(), (area[:, None] * tris.mean(axis=1)).sum(0)


@pytest.mark.parametrize("n", [10, 400, 5000])
def test_centroid_set_integrates_linear_functions_exactly(mesh, n):
    s = build_samples(mesh, RenderConfig(n_mesh_samples=n, sample_set="centroids"))
    F = mesh.n_faces
    k = max(1, round(np.sqrt(n / F)))
    assert s.n == F * k * k
    area, moment = _face_moments(mesh)
    a = np.asarray(s.areas, np.float64)
    tol = 1e-5 if s.areas.dtype == jnp.float32 else 1e-12
    np.testing.assert_allclose(a.sum(), area, rtol=tol)
    np.testing.assert_allclose((a[:, None] * np.asarray(s.points, np.float64)).sum(0), moment, rtol=tol, atol=tol * area * 30)


def test_stratified_set_is_seeded(mesh):
    r = RenderConfig(n_mesh_samples=300, sample_set="stratified")
    a, b, c = (build_samples(mesh, r, seed=s) for s in (1, 1, 2))
    assert a.n == 300
    np.testing.assert_array_equal(np.asarray(a.points), np.asarray(b.points))
    assert not np.array_equal(np.asarray(a.points), np.asarray(c.points))
    area, _ = _face_moments(mesh)
    np.testing.assert_allclose(float(np.sum(np.asarray(a.areas, np.float64))), area, rtol=1e-5)
