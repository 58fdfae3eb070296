r"""Per-face geometry of a triangle list: centroids, unit normals, areas.

For corners $v_0, v_1, v_2$ (counter-clockwise seen from outside):
$c = (v_0 + v_1 + v_2)/3$, $\mathbf m = (v_1 - v_0)\times(v_2 - v_0)$,
$A = |\mathbf m|/2$, $\hat n = \mathbf m/|\mathbf m|$ (zero for a degenerate
face), as :meth:`birefjax.geometry.Mesh.face_normals` and
:meth:`~birefjax.geometry.Mesh.face_areas` do for a mesh's faces. Works on
any ``(F, 3, 3)`` array, e.g. a BVH's ``tri_verts`` (faces in the BVH's
order). NumPy, float64.
"""

import numpy as np

__all__ = ["triangle_geometry"]


def triangle_geometry(triangles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(centroids (F, 3), unit normals (F, 3), areas (F,))`` of ``(F, 3, 3)``
    triangle corners (mm; float64)."""
    tri = np.asarray(triangles, np.float64)
    centroids = tri.mean(axis=1)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1, keepdims=True)
    normals = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
    return centroids, normals, 0.5 * norm[:, 0]
