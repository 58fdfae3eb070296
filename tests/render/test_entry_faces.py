"""The mesh entry distances kept: ``entry_distance = "mesh"`` casts each
single-scattering quadrature point's light ray once
(``render.stages.entry_faces_stage``), and the shading recomputes the
distance on the face hit (``render.single.mesh_entry_on_face``). Checked:
the kept faces give the cast's values and gradients (σa, σs, g, n_o), and
the distance on a face matches the analytic one for a plate (exact, also
for moved points) and a sphere (within the facets' sagitta)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def _unit(v):
    v = np.asarray(v, np.float64)
    return jnp.asarray(v / np.linalg.norm(v), jnp.float32)


def _faces(bvh, rays):
    """The faces the recorded rays (…, 6) hit: one traversal each."""
    from birefjax.geometry import closest_face

    flat = rays.reshape(-1, 6)
    return jax.vmap(lambda r: closest_face(bvh, r[:3], r[3:]))(flat).reshape(rays.shape[:-1])


@pytest.fixture(scope="module")
def plate():
    from birefjax.geometry import build_bvh, slab_mesh

    h = 1.0
    return build_bvh(slab_mesh(40.0, 40.0, h, n_xy=40), dtype=jnp.float32), h


def _plate_term(theta, entry, data=None, record=False):
    from birefjax.scatter import single_scattering

    x0 = jnp.asarray([0.3, -0.2, 0.0], jnp.float32)
    n, w_o, w_i = _unit([0, 0, 1]), _unit([0.3, -0.2, 0.93]), _unit([-0.5, 0.1, 0.86])
    return single_scattering(x0, w_o, n, w_i, *theta, n_samples=8, entry_distance=entry, entry_data=data, record_entry=record)


_THETA = (0.05, 0.9, 0.3, 1.61)  # σa, σs mm⁻¹, g, η


def _ray(xx, w):
    return jnp.concatenate([xx, w])


def test_kept_faces_give_the_plates_distances(plate):
    """On a 1 mm plate (1 mm top cells, so the quadrature points' rays leave
    through several triangles; the deepest point falls past the bottom:
    "far"), the single-scattering term with the faces recorded once
    (``record_entry``, one traversal per point) equals the term with the
    plate's analytic distances (an independent computation): at the
    recorded σt, and at σt × 1.05, where every point has moved and one ray
    now leaves through a neighbouring triangle (the held face's plane is
    the same plane)."""
    from birefjax.render.single import mesh_entry_on_face

    bvh, h = plate
    theta = tuple(jnp.float32(v) for v in _THETA)
    moved = (theta[0] * 1.05, theta[1] * 1.05, theta[2], theta[3])
    record = jax.jit(lambda t: _plate_term(t, _ray, record=True))
    rays, rays_moved = record(theta), record(moved)
    assert rays.shape == (8, 6)
    find = jax.jit(_faces)
    faces = find(bvh, rays)
    inside = np.asarray(rays[:, 2]) > -h
    assert 2 <= inside.sum() < 8 and len(np.unique(np.asarray(faces)[inside])) >= 2  # several top triangles, and points past the bottom
    assert np.array_equal(np.asarray(rays_moved[:, 2]) > -h, inside)  # no point crossed the bottom
    assert np.any(np.asarray(find(bvh, rays_moved))[inside] != np.asarray(faces)[inside])  # one crossed a top edge

    def slab(xx, w):  # the plate analytically: up to z = 0; below z = −h outside (no scatterers)
        return jnp.where(xx[2] > -h, -xx[2] / w[2], jnp.asarray(1e30, xx.dtype))

    kept = jax.jit(lambda t, b, f: _plate_term(t, mesh_entry_on_face(b), f))  # the BVH an argument, not a constant
    ref = jax.jit(lambda t: _plate_term(t, slab))
    for t in (theta, moved):
        np.testing.assert_allclose(float(kept(t, bvh, faces)), float(ref(t)), rtol=2e-5)
    assert float(ref(theta)) > 0


@pytest.mark.slow  # ≈ 30 s at load 9 (the cast's gradient compiles the traversal)
def test_kept_faces_give_the_casts_values_and_gradients(plate):
    """The kept faces' term equals the ray-cast term (``mesh_entry_distance``),
    value and gradient in σa, σs, g and η (the cast's gradient holds its
    face too), and that gradient matches central differences of the kept
    term (faces held: smooth)."""
    from birefjax.render.single import mesh_entry_distance, mesh_entry_on_face

    bvh, _ = plate
    theta = tuple(jnp.float32(v) for v in _THETA)
    faces = jax.jit(_faces)(bvh, jax.jit(lambda t: _plate_term(t, _ray, record=True))(theta))
    cast = lambda b: (lambda xx, w, _: mesh_entry_distance(b)(xx, w))
    value_and_grad = lambda entry: jax.jit(jax.value_and_grad(lambda t, b, f: _plate_term(t, entry(b), f)))
    va, ga = value_and_grad(cast)(theta, bvh, faces)
    vb, gb = value_and_grad(mesh_entry_on_face)(theta, bvh, faces)
    np.testing.assert_allclose(float(vb), float(va), rtol=1e-6)
    kept = jax.jit(lambda t, b, f: _plate_term(t, mesh_entry_on_face(b), f))
    for i, (u, v) in enumerate(zip(ga, gb, strict=True)):
        assert abs(float(u)) > 0
        np.testing.assert_allclose(float(v), float(u), rtol=1e-5)
        e = 1e-2 * abs(_THETA[i])
        up = tuple(jnp.float32(x + (e if j == i else 0)) for j, x in enumerate(_THETA))
        dn = tuple(jnp.float32(x - (e if j == i else 0)) for j, x in enumerate(_THETA))
        fd = (float(kept(up, bvh, faces)) - float(kept(dn, bvh, faces))) / (2 * e)
        assert abs(fd - float(v)) <= 2e-2 * abs(float(v)), (i, fd, float(v))


def test_distance_on_a_sphere_face_matches_the_chord():
    """Points inside an icosphere of radius R (subdivisions 3): the distance
    on the face hit towards w against the analytic sphere's
    t = −p·w + √((p·w)² − |p|² + R²); the inscribed facets lie inside the
    sphere by at most the sagitta R(1 − cos θ) (θ: the largest vertex angle
    from a face centre; ≈ 0.3 % of R here), so the mesh's t is shorter by at
    most sagitta / (n·w) and never longer."""
    from birefjax.geometry import build_bvh, closest_face, sphere_mesh
    from birefjax.render.single import mesh_entry_on_face

    R = 10.0
    mesh = sphere_mesh(R, 3)
    bvh = build_bvh(mesh, dtype=jnp.float32)
    v = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    c = v.mean(axis=1)
    cos_t = np.einsum("fkj,fj->fk", v, c) / (R * np.linalg.norm(c, axis=1))[:, None]
    sag = R * (1 - cos_t.min())
    rng = np.random.default_rng(3)
    p = rng.normal(size=(64, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * (R * rng.uniform(0.0, 0.9, size=(64, 1)))
    w = rng.normal(size=(64, 3))
    w = w / np.linalg.norm(w, axis=1, keepdims=True)
    pj, wj = jnp.asarray(p, jnp.float32), jnp.asarray(w, jnp.float32)
    on_face = lambda bv, a, b: mesh_entry_on_face(bv)(a, b, closest_face(bv, a, b))
    t = np.asarray(jax.jit(jax.vmap(on_face, in_axes=(None, 0, 0)))(bvh, pj, wj), np.float64)
    pw = np.sum(p * w, axis=1)
    t_sphere = -pw + np.sqrt(pw**2 - np.sum(p * p, axis=1) + R * R)
    q = p + t_sphere[:, None] * w  # exit point on the sphere: the facet's normal there is ≈ q/R
    mu = np.sum(q / R * w, axis=1)
    assert np.all(t <= t_sphere + 1e-4 * R)
    assert np.all(t_sphere - t <= sag / mu * 1.05 + 1e-4 * R), (sag, np.max((t_sphere - t) * mu))
    assert math.isclose(float(np.median(t / t_sphere)), 1.0, rel_tol=4e-3)


@pytest.mark.slow  # ≈ 100 s at load 9 (the faces stage and two shading compiles of the small cup)
def test_shading_with_kept_faces_equals_the_cast(small_scene, surface_inputs):
    """The image pass's shading (``shade_surface``, ``entry_distance =
    "mesh"``, birefringent) of 64 cup pixels with the faces from
    ``entry_faces_stage`` equals the shading that casts (0 difference
    measured, shadowed pixels included); σa × 1.002 (the faces kept) too."""
    import dataclasses as dc

    from birefjax.render import RenderSettings
    from birefjax.render.stages import entry_faces_stage, shade_surface

    scene, _ = small_scene
    _, (x, n, d, lit) = surface_inputs
    st = RenderSettings(specular=False, multiple=False, entry_distance="mesh", samples_per_ray=8)
    faces = jax.jit(entry_faces_stage, static_argnums=1)(scene, st, x, n, d, lit)
    assert faces.shape == (64, 1, 2, 2, 8)
    f = jax.jit(shade_surface, static_argnums=1)
    for sc in (scene, dc.replace(scene, medium=dc.replace(scene.medium, sigma_a=scene.medium.sigma_a * 1.1))):
        a, b = f(sc, st, x, n, d, lit), f(sc, st, x, n, d, lit, faces)
        for k in ("single_o", "single_e"):
            np.testing.assert_allclose(np.asarray(getattr(b, k)), np.asarray(getattr(a, k)), rtol=1e-6, atol=1e-9)
        assert float(jnp.max(a.single_o)) > 0
