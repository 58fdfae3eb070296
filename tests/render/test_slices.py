"""Beam-spot slice maps.

References:
- once-scattered reflectance of a pencil beam entering a semi-infinite
  medium at internal cosine μ₀, R₁ = T_in (α/2) ∫₀¹ T_out(μ) μ/(μ + μ₀) dμ for
  an isotropic phase function (integrate σs e^{−σt z/μ₀}/μ₀ e^{−σt z/μ} over
  depth; van de Hulst, *Multiple Light Scattering* (1980), ch. 12), evaluated
  with scipy.integrate.quad — independent of the map quadrature;
- the once-scattered exitance at a surface point as a 1-D adaptive
  scipy.integrate.quad along the refracted ray (split at the critical angle);
- the photon Monte Carlo surface map (birefjax.montecarlo.simulate_slab,
  MCML-style random walk) for the whole map.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.medium import Medium
from birefjax.render import RenderSettings, beam_spot_maps, radial_profile
from birefjax.render.slices import single_scatter_exitance

SEED = dict(sigma_a=0.014, sigma_s=0.7, g=0.0, n_o=1.61)


def _fresnel_R(cos_i, n1, n2):
    sin_t = n1 / n2 * math.sqrt(max(1 - cos_i * cos_i, 0))
    if sin_t >= 1:
        return 1.0
    cos_t = math.sqrt(1 - sin_t * sin_t)
    rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
    rp = (n2 * cos_i - n1 * cos_t) / (n2 * cos_i + n1 * cos_t)
    return 0.5 * (rs * rs + rp * rp)


def test_single_scatter_total_matches_quadrature(x64):
    """∫ M₁(r) 2πr dr of the map model equals R₁ from a 1-D scipy quadrature (0.5 %)."""
    from scipy.integrate import quad

    med = Medium(SEED["sigma_a"], SEED["sigma_s"], 0.0, SEED["n_o"], 0.0)
    ray = jnp.asarray([0.0, 0.0, -1.0])
    r = np.geomspace(1e-4, 300.0, 1500)
    f = jax.jit(jax.vmap(lambda x: single_scatter_exitance(x, 0.0, ray, med, n_samples=32)))
    M = np.asarray(f(jnp.asarray(r)))
    lr = np.log(r)
    T_in = 1 - _fresnel_R(1.0, 1.0, SEED["n_o"])
    total = T_in * np.trapezoid(M * 2 * np.pi * r * r, lr)  # the map function is per unit power inside
    n = SEED["n_o"]
    alb = SEED["sigma_s"] / (SEED["sigma_a"] + SEED["sigma_s"])
    ref = T_in * alb / 2 * quad(lambda mu: (1 - _fresnel_R(mu, n, 1.0)) * mu / (mu + 1), 0, 1, limit=200)[0]
    assert abs(total / ref - 1) < 5e-3, (total, ref)


def _hg(c, g):
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * c) ** 1.5)


def _quad_exitance(x, y, ray, sa, ss, g, n):
    """Once-scattered exitance at (x, y, 0) by scipy quad along the ray (reference)."""
    from scipy.integrate import quad

    st = sa + ss
    X = np.array([x, y, 0.0])
    mu_c = math.sqrt(1 - 1 / n**2)

    def f(s):
        D = X - s * ray
        ell = float(np.linalg.norm(D))
        mu = D[2] / ell
        return ss * math.exp(-st * (s + ell)) * _hg(float(D @ ray) / ell, g) * (1 - _fresnel_R(mu, n, 1.0)) * mu / ell**2

    # the escape cone starts where μ(s) = μ_c: bisection
    lo, hi = 0.0, 1e3
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        D = X - mid * ray
        lo, hi = (mid, hi) if D[2] / np.linalg.norm(D) < mu_c else (lo, mid)
    s_c = hi
    near = s_c + 5 * math.hypot(x, y)
    return quad(f, s_c, near, limit=400, epsabs=0, epsrel=1e-10)[0] + quad(f, near, s_c + 80 / st, limit=400, epsabs=0, epsrel=1e-10)[0]


@pytest.mark.parametrize("incidence_deg", [0.0, 45.0])
def test_single_scatter_points_match_adaptive_quadrature(x64, incidence_deg):
    """Point values of the once-scattered exitance (0.01–5 mm from the entry,
    up- and downstream, off the plane of incidence) against scipy quad:
    within 1e-3 at 8 Gauss nodes and 2e-5 at 16 (the map quadrature used to be
    a midpoint rule in 1 − e^{−σt s}: 0.4–1.8× the truth at 8 samples)."""
    sa, ss, g, n = 0.014, 0.7, 0.3, 1.61
    med = Medium(sa, ss, g, n, 0.0)
    th = math.radians(incidence_deg)
    sin_t = math.sin(th) / n
    ray = np.array([sin_t, 0.0, -math.sqrt(1 - sin_t**2)])
    pts = [(0.01, 0.0), (0.05, 0.0), (-0.05, 0.0), (0.3, 0.2), (-1.0, 0.5), (2.0, 0.0), (-3.0, -1.0), (0.0, 4.0)]
    ref = np.array([_quad_exitance(x, y, ray, sa, ss, g, n) for x, y in pts])
    X, Y = (jnp.asarray([p[i] for p in pts]) for i in (0, 1))
    for n_samples, tol in ((8, 1e-3), (16, 2e-5)):
        got = np.asarray(single_scatter_exitance(X, Y, jnp.asarray(ray), med, n_samples=n_samples))
        np.testing.assert_allclose(got, ref, rtol=tol)


@pytest.mark.parametrize("incidence_deg", [0.0, 45.0])
def test_pixel_averaged_map_integrates_to_single_reflectance(x64, incidence_deg):
    """Σ pixel averages × pixel area of a ±30 mm map (1 mm pixels: the entry
    point at a pixel corner, where the exitance diverges like 1/|x|) equals
    the once-scattered reflectance R₁ = T_in (α/2) ∫ T_out μ/(μ + μ₀) dμ of a
    beam entering at internal cosine μ₀ (isotropic phase function; scipy
    quad), within 2e-4; the centre values alone (supersample 1) are 2 % low."""
    from scipy.integrate import quad

    sa, ss, n = 0.014, 0.7, 1.61
    med = Medium(sa, ss, 0.0, n, 0.0)
    th = math.radians(incidence_deg)
    d = jnp.asarray([math.sin(th), 0.0, -math.cos(th)])
    edges = np.linspace(-30.0, 30.0, 61)
    c = jnp.asarray(0.5 * (edges[1:] + edges[:-1]))
    st = RenderSettings(samples_per_ray=16, multiple=False).for_medium(0.0)
    mu0 = math.sqrt(1 - (math.sin(th) / n) ** 2)
    T_in = 1 - _fresnel_R(math.cos(th), 1.0, n)
    ref = T_in * ss / (sa + ss) / 2 * quad(lambda mu: (1 - _fresnel_R(mu, n, 1.0)) * mu / (mu + mu0), 0, 1, limit=200)[0]
    got = {k: float(np.sum(np.asarray(beam_spot_maps(d, med, c, c, st, supersample=k)["single_o"]))) for k in (1, 3)}
    assert got[3] == pytest.approx(ref, rel=2e-4)
    assert got[1] / ref - 1 < -0.01


@pytest.mark.single_pass
def test_birefringent_maps_at_zero_delta_n_equal_isotropic():
    """Δn = 0 with the e-ray traced: single_o + single_e and multiple equal the isotropic maps."""
    axis = (0.6, 0.0, 0.8)
    med = Medium(jnp.float32(0.014), jnp.float32(0.7), 0.0, 1.61, 0.0, axis)
    d = jnp.asarray([math.sin(0.6), 0.0, -math.cos(0.6)], jnp.float32)
    xs = jnp.linspace(-4, 4, 8, dtype=jnp.float32)  # not the entry point itself, where the single part diverges
    st = RenderSettings(samples_per_ray=16)
    a = beam_spot_maps(d, med, xs, xs, st)
    b = beam_spot_maps(d, med, xs, xs, st.for_medium(0.0))
    np.testing.assert_allclose(np.asarray(a["single_o"] + a["single_e"]), np.asarray(b["single_o"]), rtol=2e-4)
    np.testing.assert_allclose(np.asarray(a["multiple"]), np.asarray(b["multiple"]), rtol=2e-4)
    assert float(a["T_o"] + a["T_e"] + a["R_specular"]) == pytest.approx(1.0, abs=1e-5)


def _spot_45(px, settings, key, n_photons, h=6.0):
    """Model maps (pixel averages, supersample 3) and the slab walk's maps of
    the seed material (Δn = 0) under a 45° beam on a ±h mm, px-pixel grid."""
    from birefjax.montecarlo import simulate_slab

    med = Medium(jnp.float32(0.014), jnp.float32(0.7), 0.0, 1.61, 0.0)
    th = math.radians(45)
    d = jnp.asarray([math.sin(th), 0.0, -math.cos(th)], jnp.float32)
    edges = np.linspace(-h, h, px + 1)
    c = jnp.asarray(0.5 * (edges[1:] + edges[:-1]), jnp.float32)
    maps = beam_spot_maps(d, med, c, c, settings.for_medium(0.0), supersample=3)
    mc = simulate_slab(
        jax.random.key(key), Medium(0.014, 0.7, 0.0, n_o=1.61), n_photons=n_photons,
        thickness=math.inf, r_edges=np.linspace(0, h, 7), incidence_deg=45.0,
        map_half_width=h, map_pixels=px, progress=False, dtype=jnp.float32,
    )
    return maps, mc, c


def test_beam_spot_vs_monte_carlo(capsys):
    """Model map (dipole + single) against the MC surface map at 45° incidence.

    The classical dipole is not exact near the source (Jensen 2001; the
    MC is), so the assertion is loose: the annular means at 1.5–6 mm agree
    within a factor 2 and the in-map totals within 35 % (measured: 1.52, 1.07, 0.87, 0.78 and 1.23). The measured
    ratios are printed (see papers/gao-xiao/rendering.md for a larger run).
    """
    h, px = 6.0, 24
    maps, mc, c = _spot_45(px, RenderSettings(samples_per_ray=32), 3, 20000, h)
    model = np.asarray(maps["total"])
    if model.ndim == 3:
        model = model[..., 0]
    ref = np.asarray(mc.surface_map)
    cc = np.asarray(c)
    r_mid, m_mod = radial_profile(model, cc, cc, np.linspace(1.5, 6.0, 5))
    _, m_mc = radial_profile(ref, cc, cc, np.linspace(1.5, 6.0, 5))
    ratio = m_mod / m_mc
    area = (2 * h / px) ** 2
    tot = model.sum() * area / (ref.sum() * area)
    with capsys.disabled():
        print(f"\nbeam spot model/MC annular ratios at r = {np.round(r_mid, 2)} mm: {np.round(ratio, 3)}; in-map total ratio {tot:.3f}")
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert abs(tot - 1) < 0.35  # measured 1.23 (20k photons): the dipole is high near the source


def test_single_scatter_map_vs_monte_carlo_k1(capsys):
    """The once-scattered map (pixel averages) against the walk's k = 1 map
    (birefjax.montecarlo.simulate_slab, 100 000 photons, 45°, isotropic
    boundary; 1 mm pixels): rel. L2 within 3 % plus the MC noise (measured 1.4 % at a noise of 1.7 % with 200 000 photons; the former midpoint quadrature was 0.20 off at 4·10⁶ photons,
    papers/gao-xiao-single-scattering.md)."""
    maps, mc, _ = _spot_45(12, RenderSettings(samples_per_ray=8, multiple=False), 5, 100000)
    model = np.asarray(maps["single_o"], np.float64)
    ref = np.asarray(mc.single_surface_map, np.float64)
    noise = float(np.sqrt(np.sum(np.asarray(mc.single_surface_map_errors, np.float64) ** 2)) / np.linalg.norm(ref))
    rel = float(np.linalg.norm(model - ref) / np.linalg.norm(ref))
    with capsys.disabled():
        print(f"\nsingle map vs MC k=1: rel L2 {rel:.4f} (MC noise {noise:.4f})")
    assert noise < 0.03
    assert rel < 0.03 + noise


def test_e_solid_angle_ratio_against_mapped_triangles():
    """dΩ_k/dΩ_s of the e-wave against an independent numpy estimate: map a
    small spherical triangle of wave normals to rays (ŝ ∝ n_o² k̂ + Δ(k̂·ĉ)ĉ,
    Born & Wolf §15.3) and compare the solid angles (area of the spherical
    triangle by L'Huilier-free vector formula, Van Oosterom & Strackee 1983)."""
    from birefjax.render.slices import e_solid_angle_ratio

    def solid(a, b, c):
        num = abs(np.dot(a, np.cross(b, c)))
        den = 1 + np.dot(a, b) + np.dot(b, c) + np.dot(c, a)
        return 2 * math.atan2(num, den)

    n_o, dn = 1.658, -0.172
    axis = np.array([0.6, 0.0, 0.8])
    Delta = dn * (2 * n_o + dn)
    ray = lambda k: (lambda v: v / np.linalg.norm(v))(n_o**2 * k + Delta * (k @ axis) * axis)
    rng = np.random.default_rng(1)
    for _ in range(5):
        k = rng.normal(size=3)
        k /= np.linalg.norm(k)
        u = np.cross(k, [0.3, 0.5, 0.8])
        u /= np.linalg.norm(u)
        v = np.cross(k, u)
        eps = 1e-4
        tri = [k, (k + eps * u) / np.linalg.norm(k + eps * u), (k + eps * v) / np.linalg.norm(k + eps * v)]
        ratio = solid(*tri) / solid(*[ray(t) for t in tri])
        got = float(e_solid_angle_ratio(jnp.asarray(k), jnp.asarray(axis), n_o, dn))
        assert got == pytest.approx(ratio, rel=1e-3)


@pytest.mark.single_pass
def test_mode_exit_at_zero_delta_n_is_the_isotropic_exit():
    """exit_modes (o/e re-emission through the uniaxial face) at Δn = 0 equals
    the isotropic exit of index n_o (both halves see the same face)."""
    med = Medium(jnp.float32(0.014), jnp.float32(0.7), 0.4, 1.61, 0.0, (0.6, 0.0, 0.8))
    ray = jnp.asarray([0.4, 0.0, -math.sqrt(1 - 0.16)], jnp.float32)
    xs = jnp.linspace(-3, 3, 12, dtype=jnp.float32)
    a = single_scatter_exitance(xs, 0.3 * xs, ray, med, n_samples=8)
    b = single_scatter_exitance(xs, 0.3 * xs, ray, med, n_samples=8, exit_modes=True)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-5)


def test_fresnel_method_reaches_maps():
    """``settings.fresnel`` reaches the beam-spot split: the projected model
    (cheap) and the exact boundary solve (birefjax.optics.fresnel_split)
    give slightly different T_o/T_e and maps, both conserving energy at the
    boundary (T_o + T_e + R = 1, the physical reference) and within 10 %
    of each other for the seed's Δn = 0.03 at 45°."""
    med = Medium(SEED["sigma_a"], SEED["sigma_s"], 0.0, SEED["n_o"], 0.03, (0.7071067811865476, 0.0, 0.7071067811865476))
    s45 = math.sqrt(0.5)
    d = jnp.asarray([s45, 0.0, -s45])
    xs = jnp.linspace(-3.0, 3.0, 9)
    out = {}
    for method in ("exact", "projected"):
        st = RenderSettings(samples_per_ray=16, fresnel=method)
        out[method] = jax.jit(lambda d, m, st=st: beam_spot_maps(d, m, xs, xs, st))(d, med)
    a, b = out["exact"], out["projected"]
    for o in (a, b):
        assert abs(float(o["T_o"] + o["T_e"] + o["R_specular"]) - 1) < 1e-5
    assert abs(float(a["T_o"] - b["T_o"])) > 1e-6 or abs(float(a["T_e"] - b["T_e"])) > 1e-6
    for k in ("single_o", "single_e", "multiple"):
        diff = float(jnp.max(jnp.abs(a[k] - b[k])) / jnp.max(jnp.abs(a[k])))
        assert 0 < diff < 0.1, (k, diff)
