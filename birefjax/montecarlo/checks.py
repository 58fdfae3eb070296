"""Input checks of a mesh Monte Carlo run that need no JAX (for a config's
preflight, ``birefjax check``): :func:`check_mesh_source`.

The same problems :func:`birefjax.montecarlo.simulate_mesh` refuses, with the
same one-line :class:`birefjax.errors.InputError` messages, found with NumPy
(a ray–triangle test against every face: Möller & Trumbore, "Fast, minimum
storage ray-triangle intersection", J. Graph. Tools 2, 21–28 (1997)).
"""

import numpy as np

from ..errors import InputError


def first_hit(mesh, origin, direction):
    """``(t, face)`` of the first face the ray ``origin + t·direction``
    (t > 0) meets, both sides of every triangle; ``(inf, -1)`` on a miss."""
    tri = mesh.triangles()
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - tri[:, 0]
    u = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    if not np.any(hit):
        return np.inf, -1
    t = np.where(hit, t, np.inf)
    f = int(np.argmin(t))
    return float(t[f]), f


def check_mesh_source(mesh, source):
    """Refuse a source :func:`~birefjax.montecarlo.simulate_mesh` cannot run:
    a :class:`~birefjax.montecarlo.PencilBeam` that misses ``mesh`` or starts
    inside it (its first hit meets a face from the inside), a
    :class:`~birefjax.geometry.DirectionalLight` without a direction, any
    other source. ``mesh`` must already be validated
    (:func:`birefjax.geometry.validate_mesh`: closed, outward-wound). Raises
    :class:`~birefjax.errors.InputError` (one line); returns the pencil
    beam's entry point (mm) or None."""
    from ..geometry import DirectionalLight
    from .mesh import PencilBeam

    if isinstance(source, PencilBeam):
        t, f = first_hit(mesh, source.origin, source.direction)
        if f < 0:
            raise InputError("source: the pencil beam misses the mesh")
        if float(mesh.face_normals()[f] @ source.direction) >= 0:
            raise InputError("source: the pencil beam starts inside the mesh (it must hit the surface from outside)")
        return source.origin + t * source.direction
    if isinstance(source, DirectionalLight):
        to_light = np.asarray(source.to_light, np.float64)
        if to_light.shape != (3,) or not np.all(np.isfinite(to_light)) or not np.linalg.norm(to_light) > 0:
            raise InputError("source: DirectionalLight.to_light must be a finite nonzero 3-vector")
        return None
    raise InputError(f"source: expected montecarlo.PencilBeam or geometry.DirectionalLight, got {type(source).__name__}")
