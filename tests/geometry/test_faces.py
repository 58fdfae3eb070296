"""birefjax.geometry.triangle_geometry against hand-worked triangles and the
mesh's own face methods."""

import numpy as np

from birefjax.geometry import box_mesh, triangle_geometry


def test_hand_worked_triangles():
    tri = np.array([
        [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 0.0]],  # right triangle in z = 0, legs 2 and 1
        [[0.0, 0.0, 1.0], [0.0, 0.0, 4.0], [0.0, 3.0, 1.0]],  # in x = 0, legs 3 and 3, wound towards −x
        [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]],  # degenerate (collinear)
    ])
    c, n, a = triangle_geometry(tri)
    np.testing.assert_allclose(c, [[2 / 3, 1 / 3, 0.0], [0.0, 1.0, 2.0], [2.0, 2.0, 2.0]])
    np.testing.assert_allclose(n, [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(a, [1.0, 4.5, 0.0])


def test_matches_the_mesh_face_methods():
    m = box_mesh((2.0, 3.0, 5.0))
    c, n, a = triangle_geometry(m.triangles())
    np.testing.assert_array_equal(n, m.face_normals())
    np.testing.assert_array_equal(a, m.face_areas())
    assert a.sum() == 2 * (2 * 3 + 2 * 5 + 3 * 5)
    np.testing.assert_allclose(c, m.triangles().mean(axis=1))
