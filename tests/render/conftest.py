"""Small shared scenes for the render tests (kept tiny: compile time dominates)."""

import math

import jax
import jax.numpy as jnp
import pytest


def make_scene(delta_n=0.03, *, segments=24, rings=3, size=16, n_samples=600, dtype=jnp.float32, sigma_s=0.7):
    from birefjax.geometry import (
        DirectionalLight,
        build_bvh,
        centroid_samples,
        cup_mesh,
    )
    from birefjax.medium import Medium
    from birefjax.render import PinholeCamera, Scene

    mesh = cup_mesh(60.0, 30.0, 3.0, 4.0, segments, rings)
    bvh = build_bvh(mesh, dtype=dtype)
    samples = centroid_samples(mesh, n_samples, dtype=dtype)
    med = Medium(jnp.asarray([0.014], dtype), jnp.asarray([sigma_s], dtype), 0.0, 1.61, delta_n, (0.7071067811865476, 0.0, 0.7071067811865476))
    cam = PinholeCamera((0.0, -150.0, 95.0), (0.0, 0.0, 24.0), (0.0, 0.0, 1.0), fov=math.radians(30), width=size, height=size, dtype=dtype)
    light = DirectionalLight(jnp.asarray([0.45, -0.55, 0.7], dtype), jnp.asarray([1.0, 0.97, 0.92], dtype))
    return Scene(med, cam, bvh, samples, light, jnp.asarray(math.radians(3.0), dtype), jnp.asarray([0.03, 0.03, 0.035], dtype)), mesh


@pytest.fixture(scope="session")
def small_scene():
    jax.config.update("jax_numpy_dtype_promotion", "strict")
    return make_scene()


@pytest.fixture(scope="session")
def surface_inputs(small_scene):
    """64 visible surface points of the small scene: (x, n, d, lit)."""
    import numpy as np

    from birefjax.render.stages import primary_visibility

    scene, _ = small_scene
    vis = jax.jit(lambda b, c, l: primary_visibility(b, c, l, block=256))(scene.bvh, scene.camera, scene.light.to_light)
    idx = np.flatnonzero(np.asarray(vis.mask))[:64]
    j = jnp.asarray(idx)
    return vis, (vis.point[j], vis.normal[j], vis.direction[j], vis.lit[j])


@pytest.fixture
def e_ray_calls(monkeypatch):
    """Counts of traced ``refract_extraordinary`` / ``fresnel_split`` calls
    at the optics and scatter.single entry points (a test resets the values
    to 0 between traces): the check that e-ray work is not traced."""
    import birefjax.optics as optics
    import birefjax.scatter.single as scatter_single

    calls = {"refract_extraordinary": 0, "fresnel_split": 0}
    for name in calls:
        for mod in (optics, scatter_single):
            orig = getattr(mod, name)

            def counted(*a, _orig=orig, _name=name, **k):
                calls[_name] += 1
                return _orig(*a, **k)

            monkeypatch.setattr(mod, name, counted)
    return calls
