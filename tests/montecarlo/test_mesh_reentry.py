"""``simulate_mesh(reentry=False)``: light that has touched the mesh once
escapes for good (the renderer's world, no inter-reflection; issue 15).

References: geometry (a fully shadowed cube receives nothing without
re-entry) and exact bookkeeping (without re-entry every outward crossing
escapes, so the crossing tallies sum to the escape total; energy balance).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import DirectionalLight, Mesh, box_mesh
from birefjax.medium import Medium
from birefjax.montecarlo import simulate_mesh

ETA = 1.4
Z_MAX = 3.0


@pytest.mark.slow
def test_no_reentry_leaves_the_shadowed_cube_dark(key):
    """Two unit cubes on the z axis, light from +z (the upper one shadows the
    lower): with re-entry off the lower cube's faces tally exactly nothing, the
    crossings sum to the escaped diffuse power, the incident power is still the
    one shadowing face (1 mm²) and energy balances; with re-entry on (same key)
    the lower cube is lit and the crossings exceed the escaped power."""
    a = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 2.0))
    b = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0))
    two = Mesh(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + a.n_vertices]))
    light = DirectionalLight((0.0, 0.0, 1.0), 1.0)
    med = Medium(0.5, 2.0, 0.0, n_o=ETA)
    kw = dict(n_photons=6_000, source=light, batch=1024)
    off = simulate_mesh(key, two, med, reentry=False, **kw)
    on = simulate_mesh(key, two, med, **kw)
    crossings = lambda r: float(np.sum(r.face_exitance * r.face_areas))
    assert np.all(off.face_exitance[a.n_faces:] == 0)
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10
    assert abs(crossings(off) - float(off.total_reflectance)) < 1e-4 * float(off.total_reflectance)
    assert abs(float(off.energy_balance) - 1.0) < tol
    assert abs((float(off.incident) - 1.0) / float(off.incident_stderr)) < Z_MAX
    assert np.sum(on.face_exitance[a.n_faces:]) > 0
    assert crossings(on) > float(on.total_reflectance)
