r"""Local wall thickness: the distance through the solid along the inward normal.

For a surface point p with outward normal n, the local thickness is the
distance from p along −n to the next surface hit,
$d(p) = \min\{t > 0 : p - t\,n \in \partial\Omega\}$ (one BVH ray per point,
from an origin nudged just inside, :func:`birefjax.geometry.offset_origin`).
For a plate it is the plate's thickness, for the seed's cup the wall (3 mm)
or the base (4 mm); ``inf`` where the ray leaves without a hit (an open
mesh). Geometry only: computed once per sample set (or per set of shading
points) and reused by every medium (:func:`birefjax.render.with_sample_thickness`).
"""

import jax
import jax.numpy as jnp

from .raycast import intersect_many, offset_origin

__all__ = ["local_thickness"]


def local_thickness(bvh, points, normals, *, lanes: int = 2048):
    """``(N,)`` local thickness (mm) at surface ``points`` ``(N, 3)`` with
    outward unit ``normals`` ``(N, 3)`` (module docstring); ``inf`` on a miss."""
    points = jnp.asarray(points)
    normals = jnp.asarray(normals, points.dtype)
    inward = -normals
    org = jax.vmap(lambda p, n: offset_origin(p, n, -n, scale=bvh.scale))(points, normals)
    hit = intersect_many(bvh, org, inward, lanes=lanes)
    return jnp.where(hit.hit, jnp.sum((hit.point - points) * inward, axis=-1), jnp.inf)
