"""The mesh boundary without re-entry (internal): light that has touched the
mesh once (left it after entering, or was reflected at entry) escapes even
where its ray would meet the mesh again.

This is the world the renderer draws (no inter-reflection: each surface
point sees the light directly, shadowed, and nothing else), so
``simulate_mesh(..., reentry=False)`` against the default measures what the
renderer misses by leaving inter-reflection out (``papers/mesh-monte-carlo.md``).
It only changes the outside step of :class:`~._mesh_boundary.MeshBoundary`;
a convex mesh (plane-set path) never re-enters anyway.
"""

import dataclasses

import jax.numpy as jnp

from . import _kernel as K
from ._mesh_boundary import MeshBoundary


@dataclasses.dataclass(frozen=True)
class DirectOnlyBoundary(MeshBoundary):
    """:class:`MeshBoundary` whose OUTSIDE lanes that already touched the
    mesh escape without a cast: LEFT_TOP (diffuse) if the photon had
    entered, LEFT_BOTTOM (specular) if not. New photons are cast as before."""

    def _outside(self, static, p, L):
        ex = L.extra
        gone = (L.status == K.OUTSIDE) & (ex.face >= 0)
        L = L._replace(status=jnp.where(gone, jnp.where(ex.entered, K.LEFT_TOP, K.LEFT_BOTTOM), L.status))
        return super()._outside(static, p, L)
