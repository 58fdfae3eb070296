"""Light between surfaces (birefjax.render.bounce): the transport of exitance to irradiance.

References, independent of the renderer's code:

- Two identical, parallel, directly opposed rectangles a × b at distance c:
  the configuration factor of Hamilton & Morgan (NACA TN 2836, 1952),
  J. R. Howell's *A Catalog of Radiation Heat Transfer Configuration
  Factors*, case C-11 (X = a/c, Y = b/c):
  F = 2/(πXY) [ln √((1+X²)(1+Y²)/(1+X²+Y²)) + X√(1+Y²) atan(X/√(1+Y²))
               + Y√(1+X²) atan(Y/√(1+X²)) − X atan X − Y atan Y].
  A uniform unit exitance on one plate's face gives the opposed face a mean
  irradiance F (reciprocity, equal areas).
- The cavity of a hollow sphere: a chord leaves and meets the sphere at the
  same angle θ to the (inward) normal, and the cavity sees only itself, so
  with a uniform exitance M and Fresnel transmission T(μ) at both ends
  (the renderer's exit law T/(π c), c = 2∫T μ dμ)
  E = M · 2∫₀¹ T(μ)² μ dμ / c — the textbook unpolarised Fresnel formula by
  scipy quadrature; T ≡ 1 (n = 1) gives E = M (closure).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import Mesh, box_mesh, build_bvh, centroid_samples, sphere_mesh
from birefjax.render import RenderSettings, render_image
from birefjax.render.bounce import (
    bounce_geometry,
    bounce_irradiance,
    transport,
    transport_coefficients,
)


def _merge(*meshes):
    v, f, off = [], [], 0
    for m in meshes:
        v.append(m.vertices)
        f.append(m.faces + off)
        off += m.vertices.shape[0]
    return Mesh(np.concatenate(v), np.concatenate(f))


def _howell_c11(X, Y):
    a, b = math.sqrt(1 + X * X), math.sqrt(1 + Y * Y)
    return 2 / (math.pi * X * Y) * (math.log(math.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
                                    + X * b * math.atan(X / b) + Y * a * math.atan(Y / a) - X * math.atan(X) - Y * math.atan(Y))


def test_howell_formula_value():
    assert abs(_howell_c11(1.0, 1.0) - 0.1998) < 1e-4  # the catalog's tabulated value for a square at its side's distance


def test_opposed_plates_view_factor():
    """Unit exitance on plate A's upper face → mean irradiance on plate B's lower face = F (Howell C-11)."""
    a, t, gap = 20.0, 2.0, 12.0
    A = box_mesh((a, a, t), (0.0, 0.0, -(gap + t) / 2), (8, 8, 1))
    B = box_mesh((a, a, t), (0.0, 0.0, (gap + t) / 2), (8, 8, 1))
    mesh = _merge(A, B)
    bvh = build_bvh(mesh, dtype=jnp.float32)
    s = centroid_samples(mesh, 4 * mesh.n_faces, dtype=jnp.float32)
    geom = bounce_geometry(bvh, s, 32)
    pts, nrm, area = np.asarray(s.points), np.asarray(s.normals), np.asarray(s.areas)
    top_a = (nrm[:, 2] > 0.99) & (np.abs(pts[:, 2] + gap / 2) < 1e-3)
    bottom_b = (nrm[:, 2] < -0.99) & (np.abs(pts[:, 2] - gap / 2) < 1e-3)
    assert top_a.sum() == bottom_b.sum() == 8 * 8 * 2 * 4
    M = jnp.asarray(top_a[np.asarray(geom.senders)], jnp.float32)[:, None]  # (Q, 1): unit exitance on A's top only
    coef = jnp.where(geom.hit, 1.0, 0.0)[..., None] / geom.directions.shape[1]  # T ≡ 1, c ≡ 1
    E = np.asarray(transport(coef, geom, M))[:, 0]
    mean_b = np.sum((E * area)[bottom_b]) / np.sum(area[bottom_b])
    F = _howell_c11(a / gap, a / gap)
    assert abs(mean_b / F - 1) < 0.02, (mean_b, F)
    others = ~(bottom_b | top_a)
    assert np.all(E[others] == 0)  # side faces and far faces do not see A's top
    assert np.all(E[top_a] == 0)


def _hollow_sphere():
    outer = sphere_mesh(20.0, 2)
    inner = sphere_mesh(10.0, 2)
    inner = Mesh(inner.vertices, inner.faces[:, ::-1])  # wound inward: the cavity's outward normal points to the centre
    return _merge(outer, inner)


def _fresnel_T(mu, n):
    """Unpolarised Fresnel transmission from outside (index 1) into n at cos θ = μ (textbook formulas)."""
    st = np.sqrt(np.maximum(1 - mu * mu, 0)) / n
    ct = np.sqrt(1 - st * st)
    rs = (mu - n * ct) / (mu + n * ct)
    rp = (n * mu - ct) / (n * mu + ct)
    return 1 - 0.5 * (rs * rs + rp * rp)


def test_sphere_cavity_closed_form():
    """Uniform exitance in a spherical cavity: E/M = 2∫T²μ dμ / 2∫Tμ dμ through the renderer's Fresnel
    factors (n = 1.5); E = M exactly at n = 1 (closure)."""
    import equinox as eqx
    from scipy.integrate import quad

    from birefjax.medium import Medium

    mesh = _hollow_sphere()
    bvh = build_bvh(mesh, dtype=jnp.float32)
    s = centroid_samples(mesh, mesh.n_faces, dtype=jnp.float32)
    geom = bounce_geometry(bvh, s, 32)
    r = np.linalg.norm(np.asarray(s.points), axis=1)
    cavity = r < 15
    assert np.all(np.asarray(geom.receives) == cavity)  # the outer sphere sees nothing; every cavity ray hits
    assert np.all(np.asarray(geom.hit)[cavity])
    a = np.asarray(s.areas)

    @eqx.filter_jit
    def irradiance(n_o):
        med = Medium(jnp.asarray([0.01], jnp.float32), jnp.asarray([1.0], jnp.float32), 0.0, n_o, 0.0, (0.0, 0.0, 1.0))
        coef = transport_coefficients(med, geom, s.normals, birefringent=False)
        return transport(coef, geom, jnp.ones((geom.senders.shape[0], 1), jnp.float32))[:, 0]

    for n_o in (1.5, 1.0):
        E = np.asarray(irradiance(jnp.asarray(n_o, jnp.float32)))
        want = quad(lambda m, n=n_o: _fresnel_T(m, n) ** 2 * m, 0, 1)[0] / quad(lambda m, n=n_o: _fresnel_T(m, n) * m, 0, 1)[0]
        got = np.sum((E * a)[cavity]) / np.sum(a[cavity])
        assert abs(got - want) < 3e-3 * max(want, 1.0), (n_o, got, want)
        assert np.all(E[~cavity] == 0)
        if n_o == 1.0:
            np.testing.assert_allclose(E[cavity], 1.0, rtol=1e-5)  # closure: every cosine-weighted ray meets the cavity


def test_bounce_grad_finite(small_scene):
    """d(exitance)/d(σs, n_o) through the bounce: finite and nonzero (the geometry fixed)."""
    import dataclasses as dc

    import equinox as eqx

    from birefjax.render.stages import gathered_exitance, irradiance_stage

    scene, _ = small_scene
    st = RenderSettings(samples_per_ray=4, fresnel="projected", gather="dense", single_e=False, bounce_directions=8, bounces=1)
    E_lit = irradiance_stage(scene)
    geom = bounce_geometry(scene.bvh, scene.samples, st.bounce_directions)
    x = scene.samples.points[jnp.asarray(np.asarray(geom.senders)[:16])]

    @eqx.filter_jit
    def f(sig, n_o):
        sc = dc.replace(scene, medium=dc.replace(scene.medium, sigma_s=sig, n_o=n_o))
        return jnp.sum(gathered_exitance(sc, st, x, E_lit, E_bounce=bounce_irradiance(sc, st, E_lit, geom)))

    g = jax.grad(f, argnums=(0, 1))(scene.medium.sigma_s, jnp.asarray(scene.medium.n_o, jnp.float32))
    assert all(bool(jnp.all(jnp.isfinite(gi))) and float(jnp.max(jnp.abs(gi))) > 0 for gi in g), g


def test_bounces_zero_is_todays_program_and_bounce_adds_light(small_scene, monkeypatch):
    """bounces = 0: the bounce module is never entered and the gather's jaxpr is the one without E_bounce.
    bounces = 1: more multiple scattering, nowhere less; the surface terms unchanged."""
    import birefjax.render.image as image
    from birefjax.render.stages import irradiance_stage, multiple_scattering

    scene, _ = small_scene
    st = RenderSettings(samples_per_ray=4, fresnel="projected", gather="dense", single_o=False, single_e=False,
                        bounce_directions=8)  # footprint off: its width follows the mean area of the lit subset
    assert RenderSettings().bounces == 0
    E = irradiance_stage(scene)
    x, one = scene.samples.points[:32], jnp.ones((32, 3), jnp.float32)
    j0 = str(jax.make_jaxpr(lambda sc: multiple_scattering(sc, st, x, one, E))(scene))
    j1 = str(jax.make_jaxpr(lambda sc: multiple_scattering(sc, st, x, one, E, E_bounce=None))(scene))
    assert j0 == j1
    with monkeypatch.context() as m:
        m.setattr(image, "bounce_light", lambda *a, **k: (_ for _ in ()).throw(AssertionError("bounce traced")))
        a = render_image(scene, st, block=256)
    b = render_image(scene, st.replace(bounces=1), visibility=a["visibility"], irradiance=a["irradiance"], block=256)
    assert np.all(b["multiple"] >= a["multiple"] * (1 - 1e-5) - 1e-7)  # rounding: the bounce gather sums more samples
    assert float(b["multiple"].sum()) > 1.01 * float(a["multiple"].sum())
    np.testing.assert_array_equal(a["specular"], b["specular"])


def test_closed_series_sums_a_geometric_series():
    """The closure's tail: iterates of a geometric series E^(n) = Σ_{k<n} a qᵏ v (q = 0.35, the cup's
    ratio) closed after 2 or 3 steps give its sum a v/(1 − q) (the series' closed form); a ratio above
    the 0.9 clip is clipped; a step that adds nothing adds no tail."""
    from birefjax.render.bounce import closed_series

    v = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, size=(5, 2)), jnp.float32)
    areas = jnp.asarray([1.0, 2.0, 0.5, 1.0, 3.0], jnp.float32)
    a, q = 0.3, 0.35
    steps = [v * sum(a * q**k for k in range(n)) for n in (1, 2, 3)]
    for n in (2, 3):
        np.testing.assert_allclose(np.asarray(closed_series(steps[:n], areas)), np.asarray(v * a / (1 - q)), rtol=1e-5)
    grow = [v, 3 * v]  # ratio 2: clipped to 0.9, a tail of 9 × the last increment
    np.testing.assert_allclose(np.asarray(closed_series(grow, areas)), np.asarray(3 * v + 2 * v * 9), rtol=1e-5)
    flat = [v, v]
    np.testing.assert_array_equal(np.asarray(closed_series(flat, areas)), np.asarray(v))


@pytest.mark.slow  # ≈ 70 s at load 9 (two bounce programs of the small cup)
def test_bounce_with_coefficients_and_boundary_given(small_scene):
    """bounce_irradiance with the transport coefficients and the samples' boundary computed beforehand
    (what render_image keeps between renders) equals the one computing them in each step; with
    bounce_closure (2 steps) it lies above the 2 steps and below 2 + the first step's light × 0.9/0.1."""
    import equinox as eqx

    from birefjax.render.bounce import bounce_coefficients
    from birefjax.render.stages import gather_boundary, irradiance_stage

    scene, _ = small_scene
    st = RenderSettings(samples_per_ray=4, fresnel="projected", gather="dense", single_e=True, bounce_directions=8, bounces=2)
    E_lit = irradiance_stage(scene)
    geom = bounce_geometry(scene.bvh, scene.samples, st.bounce_directions)
    coef = eqx.filter_jit(bounce_coefficients)(scene, st, geom, E_lit.shape[1:])
    bnd = eqx.filter_jit(gather_boundary)(scene, st, E_lit.shape[1:])
    f = eqx.filter_jit(lambda sc, s, c, b: bounce_irradiance(sc, s, E_lit, geom, coefficients=c, boundary=b))
    a = f(scene, st, None, None)
    b = f(scene, st, coef, bnd)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6, atol=1e-9)
    one = f(scene, st.replace(bounces=1), coef, bnd)
    closed = f(scene, st.replace(bounce_closure=True), coef, bnd)
    assert float(jnp.sum(closed)) > float(jnp.sum(b)) > float(jnp.sum(one)) > 0
    assert float(jnp.sum(closed)) < float(jnp.sum(b)) + 9 * float(jnp.sum(b - one)) + 1e-6
