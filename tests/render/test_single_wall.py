"""The single-scattering term through the back face of a thin wall in the
image pass (``entry_distance="mesh"``): ``render.single.wall_behind`` on the
cup, and shading of a point in shadow whose wall is lit from behind.
The term itself is checked against the layer's flux balance and the slab
walk in ``tests/scatter/test_single_exitance.py``; here the wiring."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def _wall_point(bvh, phi_deg, z):
    """Outer-wall hit point and outward normal at azimuth ``phi_deg``, height ``z`` (ray from outside)."""
    from birefjax.geometry import intersect

    c, s = math.cos(math.radians(phi_deg)), math.sin(math.radians(phi_deg))
    h = intersect(bvh, jnp.asarray([100 * c, 100 * s, z], jnp.float32), jnp.asarray([-c, -s, 0.0], jnp.float32))
    assert bool(h.hit)
    return h.point, h.normal_geometric


@pytest.mark.slow  # 106 s on the shared machine (scene build and two shading compiles)
def test_wall_behind_and_back_lit_shading(small_scene):
    from birefjax.render import RenderSettings
    from birefjax.render.single import wall_behind
    from birefjax.render.stages import shade_surface
    from birefjax.scatter import single_scattering_birefringent

    scene, _ = small_scene
    L = scene.light.to_light
    phi_light = math.degrees(math.atan2(float(L[1]), float(L[0])))
    # the far wall: its outer face is in shadow, its inner face lit through the opening at z = 40 mm
    x, n = _wall_point(scene.bvh, phi_light + 180.0, 40.0)
    t, lit_back = jax.jit(wall_behind)(scene.bvh, x, n, L)
    assert bool(lit_back)
    assert 2.9 < float(t) < 3.3  # the 3 mm wall (24 facets, inner and outer not exactly parallel)
    # the lit wall: its inner face faces away from the light
    x2, n2 = _wall_point(scene.bvh, phi_light, 40.0)
    _, lit2 = jax.jit(wall_behind)(scene.bvh, x2, n2, L)
    assert not bool(lit2)

    d = -n  # looking straight at the far wall's outer face
    shade = lambda st: shade_surface(scene, st, x[None], n[None], d[None], jnp.asarray([False]))
    mesh = shade(RenderSettings(specular=False, multiple=False, entry_distance="mesh"))
    planar = shade(RenderSettings(specular=False, multiple=False, entry_distance="planar"))
    assert float(jnp.sum(planar.single_o + planar.single_e)) == 0.0  # in shadow: nothing without the back face
    got = np.asarray(mesh.single_o + mesh.single_e)[0]
    med = scene.medium
    want = [float(single_scattering_birefringent(x, -d, n, L, med.sigma_a[i], med.sigma_s[i], med.g, med.n_o, med.delta_n,
                                                 med.optic_axis, med.n_outside, irradiance=scene.light.irradiance[i], thickness=t))
            for i in range(3)]
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert np.all(got > 0)
