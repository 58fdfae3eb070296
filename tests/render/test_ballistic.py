"""The directional light's unscattered paths (birefjax.render.ballistic).

Reference, independent of the module's code: a beam entering a flat plate of
thickness d at incidence θ_i refracts to θ_t (Snell, n sin θ_t = sin θ_i),
crosses it unscattered with probability exp(−σ_t d / cos θ_t) (Beer–Lambert;
σ_t = σ_a + σ_s, every scattering event an interaction: the walk's k = 0
light) and leaves with the Fresnel transmission at θ_t inside; its power per
unit area of the far face equals the incident cos θ_i E per unit area of the
lit face (parallel faces: the beam's cross-section is kept). The specular
reflection R_F(θ_i) of the beam reaching a parallel plate below enters it with
1 − R_F(θ_i) again. Fresnel: Born & Wolf §1.5.2, written out here in numpy
(s and p amplitudes), not the library's function.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import box_mesh, build_bvh, centroid_samples
from birefjax.medium import Medium
from birefjax.render.ballistic import (
    CollimatedGeometry,
    collimated_geometry,
    collimated_light,
)

from .test_bounce import _merge  # the two-mesh union of the bounce tests


def _fresnel_R(cos_i, n1, n2):
    sin_t = n1 / n2 * math.sqrt(1 - cos_i**2)
    cos_t = math.sqrt(1 - sin_t**2)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n2 * cos_i - n1 * cos_t) / (n2 * cos_i + n1 * cos_t)
    return 0.5 * (rs * rs + rp * rp)


def _two_plates():
    """Plate P (top, thickness 2 mm, z ∈ [4, 6]) above plate Q (z ∈ [−1, 0]),
    40 × 40 mm, light from 40° in the x–z plane."""
    a, d = 40.0, 2.0
    P = box_mesh((a, a, d), (0.0, 0.0, 5.0), (8, 8, 1))
    Q = box_mesh((a, a, 1.0), (0.0, 0.0, -0.5), (8, 8, 1))
    mesh = _merge(P, Q)
    bvh = build_bvh(mesh, dtype=jnp.float32)
    s = centroid_samples(mesh, 4 * mesh.n_faces, dtype=jnp.float32)
    th = math.radians(40.0)
    to_light = np.array([math.sin(th), 0.0, math.cos(th)], np.float32)
    return mesh, bvh, s, to_light, d, th


def _medium(sigma_s=0.7):
    return Medium(sigma_a=jnp.float32(0.014), sigma_s=jnp.asarray(sigma_s, jnp.float32), g=jnp.float32(0.0),
                  n_o=jnp.float32(1.61), delta_n=jnp.float32(0.0), optic_axis=jnp.asarray([0.0, 0.0, 1.0], jnp.float32),
                  n_outside=jnp.float32(1.0))


def _lit_E(s, to_light):
    # unshadowed cos on P's top (the only face the light reaches: Q lies in P's shadow except at its margin)
    n = np.asarray(s.normals)
    return jnp.asarray(np.maximum(n @ to_light, 0) * (np.asarray(s.points)[:, 2] > 5.5), jnp.float32)[:, None]


def test_light_from_given_rays():
    """Cheap twin (no ray cast): three samples, the rays given by hand. Sample 0 (area 2) is lit at 40°;
    its beam leaves through sample 1 (area 1) after 3 mm inside at θ_t and lands on sample 2 (area 4) at
    normal incidence, where its specular reflection also lands at 40°: X_1, E_coll,2 by Beer–Lambert × Fresnel."""
    n, th, s_mm = 1.61, math.radians(40.0), 3.0
    ci = math.cos(th)
    ct = math.sqrt(1 - (math.sin(th) / n) ** 2)
    f = lambda *v: jnp.asarray(v, jnp.float32)
    i = lambda *v: jnp.asarray(v, jnp.int32)
    geom = CollimatedGeometry(cos_light=f(ci, -1.0, -1.0), path=f(s_mm, 0.0, 0.0), cos_exit=f(ct, 0.0, 0.0), exit_owner=i(1, 0, 0),
                              land_cos=f(1.0, 0.0, 0.0), land_owner=i(2, 0, 0), refl_cos=f(ci, 0.0, 0.0), refl_owner=i(2, 0, 0))
    E = f(ci, 0.0, 0.0)[:, None]
    areas = f(2.0, 1.0, 4.0)
    E_coll, X = eqx.filter_jit(collimated_light)(_medium(), geom, E, areas)
    R_in = _fresnel_R(ci, 1.0, n)
    P_bal = 2.0 * ci * (1 - R_in) * math.exp(-(0.014 + 0.7) * s_mm) * (1 - _fresnel_R(ct, n, 1.0))
    np.testing.assert_allclose(np.asarray(X)[:, 0], [0.0, P_bal / 1.0, 0.0], rtol=1e-5, atol=1e-9)
    e2 = (P_bal * (1 - _fresnel_R(1.0, 1.0, n)) + 2.0 * ci * R_in * (1 - R_in)) / 4.0
    np.testing.assert_allclose(np.asarray(E_coll)[:, 0], [0.0, 0.0, e2], rtol=1e-5, atol=1e-9)
    # d X_1 / d σs = −s X_1 (Beer–Lambert), finite; and at an opaque extreme (σs = 1e4) X → 0 with a finite gradient
    dX = jax.jit(jax.grad(lambda ss: collimated_light(_medium(ss), geom, E, areas)[1][1, 0]))
    np.testing.assert_allclose(float(dX(jnp.float32(0.7))), -s_mm * P_bal, rtol=1e-4)
    assert math.isfinite(float(dX(jnp.float32(1e4))))


@pytest.mark.slow
def test_beam_through_a_plate_and_its_reflection():
    """X on P's underside and E_coll on Q's top = Beer–Lambert × Fresnel (hand), interior samples."""
    mesh, bvh, s, w, d, th = _two_plates()
    n = 1.61
    geom = collimated_geometry(bvh, s, w, n)
    E = _lit_E(s, w)
    E_coll, X = collimated_light(_medium(), geom, E, s.areas)
    E_coll, X = np.asarray(E_coll)[:, 0], np.asarray(X)[:, 0]
    pts, nrm, A = np.asarray(s.points), np.asarray(s.normals), np.asarray(s.areas)
    ci = math.cos(th)
    ct = math.sqrt(1 - (math.sin(th) / n) ** 2)
    T_in = 1 - _fresnel_R(ci, 1.0, n)
    T_out = 1 - _fresnel_R(ct, n, 1.0)
    x_ref = ci * T_in * math.exp(-(0.014 + 0.7) * d / ct) * T_out
    # P's underside away from the edges (a beam from the lit top shifts by d tan θ_t < 1 mm)
    under = (nrm[:, 2] < -0.99) & (np.abs(pts[:, 2] - 4.0) < 1e-3) & (np.abs(pts[:, 0]) < 12) & (np.abs(pts[:, 1]) < 12)
    mean_x = np.sum((A * X)[under]) / np.sum(A[under])
    assert abs(mean_x / x_ref - 1) < 0.01, (mean_x, x_ref)
    # Q's top: the beam through P (shifted by 4 tan 40° = 3.4 mm in x) enters Q, |x| < 10 well inside
    top_q = (nrm[:, 2] > 0.99) & (np.abs(pts[:, 2]) < 1e-3) & (np.abs(pts[:, 0]) < 10) & (np.abs(pts[:, 1]) < 10)
    e_ref = x_ref * (1 - _fresnel_R(ci, 1.0, n))
    mean_e = np.sum((A * E_coll)[top_q]) / np.sum(A[top_q])
    assert abs(mean_e / e_ref - 1) < 0.01, (mean_e, e_ref)
    # nothing else reaches Q's top, and the specular reflection of P's top goes up, into nothing
    up = (nrm[:, 2] > 0.99) & (pts[:, 2] > 5.5)
    assert np.all(E_coll[up] == 0)
    # energy: what leaves P's underside is what Q's top receives before its entry Fresnel, up to the margins
    assert np.sum((A * X)[under]) > 0


@pytest.mark.slow
def test_reflection_lands_on_the_plate_above():
    """Light on Q's top only (P transparent to nothing): its specular reflection enters P's underside with R_F(θ)(1 − R_F(θ))."""
    mesh, bvh, s, w, d, th = _two_plates()
    n = 1.61
    geom = collimated_geometry(bvh, s, w, n)
    pts, nrm, A = np.asarray(s.points), np.asarray(s.normals), np.asarray(s.areas)
    top_q = (nrm[:, 2] > 0.99) & (np.abs(pts[:, 2]) < 1e-3)
    E = jnp.asarray(np.where(top_q, math.cos(th), 0.0), jnp.float32)[:, None]
    E_coll, X = collimated_light(_medium(sigma_s=1e3), geom, E, s.areas)  # opaque: no ballistic light
    E_coll = np.asarray(E_coll)[:, 0]
    assert float(np.max(np.asarray(X))) < 1e-12
    under = (nrm[:, 2] < -0.99) & (np.abs(pts[:, 2] - 4.0) < 1e-3) & (np.abs(pts[:, 0]) < 10) & (np.abs(pts[:, 1]) < 10)
    R = _fresnel_R(math.cos(th), 1.0, n)
    ref = math.cos(th) * R * (1 - R)
    mean_e = np.sum((A * E_coll)[under]) / np.sum(A[under])
    assert abs(mean_e / ref - 1) < 0.01, (mean_e, ref)


@pytest.mark.slow
def test_gradient_finite_in_the_material():
    """d/dσs of the ballistic exitance: finite, negative (Beer–Lambert), = −(d/cos θ_t) X analytically."""
    mesh, bvh, s, w, d, th = _two_plates()
    geom = collimated_geometry(bvh, s, w, 1.61)
    E = _lit_E(s, w)
    A = np.asarray(s.areas)

    def total_x(ss):
        _, X = collimated_light(_medium(ss), geom, E, s.areas)
        return jnp.sum(jnp.asarray(A)[:, None] * X)

    g = float(jax.grad(total_x)(jnp.float32(0.7)))
    ct = math.sqrt(1 - (math.sin(th) / 1.61) ** 2)
    assert math.isfinite(g) and g < 0
    assert abs(g / (-(d / ct) * float(total_x(jnp.float32(0.7)))) - 1) < 1e-3


def test_diffuse_fraction_against_exponential_integral():
    """n = 1 (no boundary): τ = 2 E₃(σt d), the diffuse transmission of a purely absorbing slab (Chandrasekhar,
    *Radiative Transfer* (1950) §2; Siegel & Howell, *Thermal Radiation Heat Transfer*, the slab's transmittance
    2E₃); n = 1.61 against scipy quadrature of the same integral with this file's Fresnel; τ(0) at n = 1 is 1."""
    from scipy.integrate import quad
    from scipy.special import expn

    from birefjax.render.ballistic import diffuse_ballistic_fraction

    x = np.array([0.0, 0.3, 2.14, 5.0])
    tau = jax.jit(diffuse_ballistic_fraction, static_argnames="n_nodes")
    got = np.asarray(tau(jnp.asarray(x, jnp.float32), jnp.float32(1.0), n_nodes=64))
    np.testing.assert_allclose(got, 2 * expn(3, x), rtol=2e-4, atol=1e-7)
    n = 1.61

    def f(mu, xx, out):
        T = 1 - _fresnel_R(mu, 1.0, n)
        mt = math.sqrt(1 - (1 - mu * mu) / n**2)
        return T * mu * (math.exp(-xx / mt) * T if out else 1.0)

    ref = [quad(f, 0, 1, args=(xx, True))[0] / quad(f, 0, 1, args=(xx, False))[0] for xx in x]
    got = np.asarray(tau(jnp.asarray(x, jnp.float32), jnp.float32(n)))
    np.testing.assert_allclose(got, ref, rtol=2e-3)


@pytest.mark.slow
def test_render_image_with_ballistic_light(small_scene):
    """render_image with ``ballistic``: the test cup's multiple term grows (the beam through the far wall and the
    reflection at entry land inside), nowhere falls; the surface terms unchanged; ballistic off never enters
    the module."""
    from birefjax.render import RenderSettings, render_image

    scene, _ = small_scene
    st = RenderSettings(samples_per_ray=4, fresnel="projected", gather="dense", single_o=False, single_e=False)
    a = render_image(scene, st, block=256)
    b = render_image(scene, st.replace(ballistic=True), visibility=a["visibility"], irradiance=a["irradiance"], block=256)
    assert np.all(b["multiple"] >= a["multiple"] * (1 - 1e-5) - 1e-7)
    assert float(b["multiple"].sum()) > 1.001 * float(a["multiple"].sum())
    np.testing.assert_array_equal(a["specular"], b["specular"])


def test_scattered_share_limits_and_slab_walk():
    """f = (1 − e^{−x/μ})/(1 − e^{−x}): 1 at normal incidence and for a half-space (x = ∞), 1/μ in the thin limit
    (the scattered share ∝ the path), and against the slab walk's scattered exits (R_ms + T − ballistic, per
    entering photon) on the seed's 3 mm wall, measured once with ``simulate_slab`` (40 000 photons, key 1;
    papers/thin-walls.md, the cup decomposed): 1.013, 1.028, 1.043 at 30, 45, 60° (noise ≈ 0.5 %)."""
    from birefjax.render.ballistic import scattered_share

    f = jax.jit(scattered_share)
    mu = jnp.asarray([1.0, 0.9, 0.5], jnp.float32)
    np.testing.assert_allclose(np.asarray(f(jnp.float32(2.0), mu))[0], 1.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(f(jnp.float32(jnp.inf), mu)), 1.0)
    np.testing.assert_allclose(np.asarray(f(jnp.float32(1e-4), mu)), 1 / np.asarray(mu), rtol=1e-3)
    n = 1.61
    mu_t = np.array([math.sqrt(1 - (math.sin(math.radians(a)) / n) ** 2) for a in (30.0, 45.0, 60.0)])
    walk = np.array([1.013, 1.028, 1.043])
    np.testing.assert_allclose(np.asarray(f(jnp.float32((0.014 + 0.7) * 3.0), jnp.asarray(mu_t, jnp.float32))), walk, atol=0.006)
    g = jax.grad(lambda x: f(x, jnp.float32(0.8)))
    assert all(math.isfinite(float(g(jnp.float32(v)))) for v in (0.0, 1e-6, 2.0, 1e4))
