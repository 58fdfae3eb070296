"""Monte Carlo slab simulator against published and independent references.

Statistical tests are z-tests with the simulator's own standard error,
|z| < 3 at the stated photon count (the fixed key makes them reproducible).
Every call shares one static setting (batch, number of bins, map size) so the
walk compiles once per precision and boundary kind.
"""

import math

import iadpython
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from birefjax.errors import InputError
from birefjax.medium import Medium
from birefjax.montecarlo import simulate_slab
from birefjax.montecarlo._kernel import rotate_direction
from birefjax.optics import fresnel_dielectric
from birefjax.optics.uniaxial import refract_extraordinary
from birefjax.scatter.phase import hg_phase, sample_hg_cos, sample_hg_direction
from birefjax.scatter.profiles import pbd_single_profile

R_EDGES = np.linspace(0.0, 2.0, 21)  # 20 annuli
STATIC = dict(batch=1024, map_pixels=32)
Z_MAX = 3.0


def run(key, n, medium, **kw):
    kw.setdefault("r_edges", R_EDGES)
    return simulate_slab(key, medium, n_photons=n, **STATIC, **kw)


def iso(sigma_a, sigma_s, g, eta):
    """An isotropic slab medium of relative index ``eta`` (air outside)."""
    return Medium(sigma_a, sigma_s, g, n_o=eta)


def z(value, ref, err):
    return (float(value) - ref) / float(err)


def iad_reference(albedo, tau, g, n):
    """Adding-doubling (iadpython, Prahl): UR1 includes the specular
    reflection of the first face, UT1 the unscattered transmission."""
    b = 1e4 if math.isinf(tau) else tau
    s = iadpython.Sample(a=albedo, b=b, g=g, n=n, n_above=1.0, n_below=1.0, quad_pts=16)
    ur1, ut1, _, _ = s.rt()
    r_sp = ((n - 1) / (n + 1)) ** 2
    return float(ur1) - r_sp, float(ut1)


# ------------------------------------------------------------------ totals
def test_van_de_hulst_matched_slab(key):
    """a = 0.9, τ = 2, g = 0.75, n = 1: van de Hulst (1980) tables give
    R_d = 0.09739, T_t = 0.66096 — the case MCML was validated on (Wang,
    Jacques & Zheng 1995, Table 4: 0.09734 ± 0.00035, 0.66096 ± 0.00020).
    20 000 photons."""
    r = run(key, 20_000, iso(0.1, 0.9, 0.75, 1.0), thickness=2.0)
    assert abs(z(r.total_reflectance, 0.09739, r.total_reflectance_stderr)) < Z_MAX
    assert abs(z(r.total_transmittance, 0.66096, r.total_transmittance_stderr)) < Z_MAX
    assert float(r.specular) == 0.0


@pytest.mark.parametrize(
    "albedo,tau,g,n",
    [
        (0.9, 2.0, 0.75, 1.5),  # mismatched, thin, forward
        (0.9, 0.5, 0.0, 1.4),  # mismatched, very thin, isotropic
        (0.9, math.inf, 0.0, 1.5),  # mismatched, semi-infinite, isotropic
        (0.9, math.inf, 0.0, 1.0),  # matched, semi-infinite (Chandrasekhar H)
        (0.95, 4.0, 0.9, 1.4),  # thick, g = 0.9
    ],
)
def test_against_adding_doubling(key, albedo, tau, g, n):
    """Total diffuse reflectance (specular removed) and total transmittance
    against adding-doubling computed with iadpython (16 quadrature points),
    20 000 photons, σt = 1 mm⁻¹."""
    R_ref, T_ref = iad_reference(albedo, tau, g, n)
    r = run(key, 20_000, iso(1 - albedo, albedo, g, n), thickness=tau)
    assert abs(z(r.total_reflectance, R_ref, r.total_reflectance_stderr)) < Z_MAX
    if math.isinf(tau):
        assert float(r.total_transmittance) == 0.0
    else:
        assert abs(z(r.total_transmittance, T_ref, r.total_transmittance_stderr)) < Z_MAX
    assert abs(float(r.specular) - ((n - 1) / (n + 1)) ** 2) < 1e-6


def test_energy_conservation_per_batch(key):
    """specular + R + T + A + lost − roulette_net = 1 for the batch (exact
    bookkeeping of every weight change, float rounding only); roulette is
    unbiased: its net weight is 0 within its spread."""
    r = run(key, 5_000, iso(0.05, 5.0, 0.8, 1.4), thickness=3.0)
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10  # walk precision
    assert abs(float(r.energy_balance) - 1.0) < tol
    assert float(r.lost) == 0.0
    assert float(r.absorbed) > 0
    assert abs(float(r.roulette_net)) < 0.01


# ------------------------------------------------------------------ single scattering
def single_reflectance_exact(albedo, g, eta):
    r"""Once-scattered reflectance of a normal pencil beam on a half-space,
    per incident photon:
    $(1-R_{sp})\,\alpha\int_0^1 2\pi\,p(-\mu)\,T(\mu)\,\mu/(1+\mu)\,d\mu$
    (depth z ~ σt e^{−σt z}, exit along cosine μ with e^{−σt z/μ}; T the
    internal Fresnel transmittance; scipy quadrature)."""
    def f(mu):
        T = 1 - float(fresnel_dielectric(mu, eta, 1.0).R)
        return 2 * math.pi * float(hg_phase(-mu, g)) * T * mu / (1 + mu)

    val, _ = integrate.quad(f, 0, 1, limit=200, points=[math.sqrt(1 - 1 / eta**2)] if eta > 1 else None)
    r_sp = ((eta - 1) / (eta + 1)) ** 2
    return (1 - r_sp) * albedo * val


@pytest.mark.parametrize("g", [0.0, 0.7])
def test_single_scattering_total(key, g):
    """Single-scattering tally vs the closed 1-D quadrature (half-space, no
    internal re-reflection can end a once-scattered path there), 20 000
    photons, albedo 0.5, η = 1.4."""
    ref = single_reflectance_exact(0.5, g, 1.4)
    r = run(key, 20_000, iso(0.5, 0.5, g, 1.4), thickness=math.inf)
    assert abs(z(r.single_reflectance, ref, r.single_reflectance_stderr)) < Z_MAX


def test_single_scattering_profile_vs_pbd(key):
    """Once-scattered R(r) against the scattering module's exact PBD single
    term (``pbd_single_profile``, per entering photon), averaged over each
    annulus with scipy; annuli with enough counts, |z| < 3 each."""
    sa, ss, g, eta = 0.5, 0.5, 0.3, 1.4
    r = run(key, 40_000, iso(sa, ss, g, eta), thickness=math.inf)
    t_in = 1 - float(r.specular)
    f = lambda x: 2 * math.pi * x * float(pbd_single_profile(jnp.asarray(x), sa, ss, g, eta, n_samples=400))
    for i in range(0, 12, 2):
        lo, hi = R_EDGES[i], R_EDGES[i + 1]
        ref = t_in * integrate.quad(f, lo, hi)[0] / (math.pi * (hi * hi - lo * lo))
        assert abs(z(r.single_profile_values[i], ref, r.single_profile_errors[i])) < Z_MAX, i


def test_profile_and_map_integrate_to_total(key):
    """R(r) and R(x, y) are densities per mm²: summed over their cells they
    give the reflectance that falls inside the grid (≤ the total)."""
    r = run(key, 5_000, iso(0.3, 3.0, 0.5, 1.3), thickness=math.inf)
    area = np.pi * np.diff(R_EDGES**2)
    inside_r = float(np.sum(r.profile_values * area))
    pix = np.diff(r.map_edges)[0] ** 2
    inside_m = float(np.sum(r.surface_map) * pix)
    total = float(r.total_reflectance)
    assert 0.9 * total < inside_r <= total + 1e-9
    assert 0.9 * total < inside_m <= total + 1e-9


# ------------------------------------------------------------------ JAX contract
def test_same_key_same_result(key):
    """Reproducible from the key (with two concurrent streams: 3 000 photons
    over batch 1024); another key gives another sample."""
    kw = dict(medium=iso(0.2, 2.0, 0.5, 1.4), thickness=1.0)
    a = run(key, 3_000, **kw)
    b = run(key, 3_000, **kw)
    c = run(jax.random.key(7), 3_000, **kw)
    np.testing.assert_array_equal(a.profile_values, b.profile_values)
    assert float(a.total_reflectance) == float(b.total_reflectance)
    assert float(a.total_reflectance) != float(c.total_reflectance)


def test_rotation_matches_hg_direction_sampler():
    """The SoA rotation used in the walk has the same distribution as
    ``birefjax.scatter.phase.sample_hg_direction``: deflection cosine mean g
    and the new z-component's distribution (two-sample KS) for an oblique and
    a polar incoming direction."""
    from scipy import stats

    n, g = 20_000, 0.6
    k1, k2 = jax.random.split(jax.random.key(3))
    u1, u2 = jax.random.uniform(k1, (n,)), jax.random.uniform(k2, (n,))
    ours_fn = jax.jit(lambda w: jnp.stack(rotate_direction(*(jnp.full((n,), c) for c in w), sample_hg_cos(u1, g), u2)))
    theirs_fn = jax.jit(lambda w: jax.vmap(sample_hg_direction, in_axes=(0, 0, None, None))(u1[::-1], u2[::-1], w, g))
    for w in ([0.48, -0.6, 0.64], [0.0, 0.0, -1.0]):
        w = jnp.asarray(w)
        ours, theirs = ours_fn(w), theirs_fn(w)
        np.testing.assert_allclose(np.linalg.norm(np.asarray(ours), axis=0), 1, atol=1e-5)
        cos = np.asarray(w @ ours)
        assert abs(cos.mean() - g) < 3 * cos.std() / math.sqrt(n)
        assert stats.ks_2samp(np.asarray(ours[2]), np.asarray(theirs[:, 2])).pvalue > 1e-3


def test_bad_inputs(key):
    with pytest.raises(ValueError):
        run(key, 10, iso(0.1, 1.0, 0.0, 1.4), thickness=1.0, r_edges=[1.0, 0.5])
    with pytest.raises(TypeError):  # a medium and an old keyword
        run(key, 10, iso(0.1, 1.0, 0.0, 1.4), thickness=1.0, n_o=1.5)
    with pytest.raises(InputError):
        run(key, 10, Medium([0.1, 0.2], 1.0), thickness=1.0)  # not grey
    with pytest.raises(ValueError):
        run(key, 10, iso(0.1, 1.0, 0.0, 1.4), thickness=-1.0)
    with pytest.raises(ValueError):
        run(key, 10, iso(0.1, 1.0, 0.0, 1.4), thickness=1.0, incidence_deg=90.0)


# ------------------------------------------------------------------ birefringent boundary
CALCITE = dict(n_o=1.658, n_e=1.486)  # 589 nm (Ghosh 1999 gives 1.6584, 1.4864)


@pytest.mark.slow
def test_zero_birefringence_equals_isotropic(key):
    """With n_o = n_e the birefringent walk (exact o/e Fresnel split on entry,
    exact exit/internal-reflection solve, o/e re-emission) is statistically
    the isotropic one: R, T and the single tally, tilted axis, 30° beam,
    20 000 photons each, independent keys."""
    kw = dict(thickness=2.0, incidence_deg=30.0)
    iso_ = run(key, 20_000, iso(0.1, 0.9, 0.75, 1.5), **kw)
    bi = run(jax.random.key(11), 20_000, Medium(0.1, 0.9, 0.75, n_o=1.5, optic_axis=(0.3, 0.2, 0.9)), birefringent=True, **kw)
    assert abs(float(iso_.specular) - float(bi.specular)) < 1e-5
    for name in ("total_reflectance", "total_transmittance", "single_reflectance"):
        a, b = getattr(iso_, name), getattr(bi, name)
        ea, eb = getattr(iso_, name + "_stderr"), getattr(bi, name + "_stderr")
        assert abs(float(a - b)) < Z_MAX * math.hypot(float(ea), float(eb)), name
    assert abs(float(bi.energy_balance) - 1) < 1e-5


def test_calcite_walkoff_spot(key):
    """(Fast, in every CI run: it is the suite's one run of the birefringent
    walk's o/e re-emission, which broke unseen while only slow tests ran it.)
    Calcite, optic axis at 45° in the x–z plane, normal beam, 1 mm slab of
    weakly scattering crystal: the unscattered e-ray crosses along its
    Poynting vector and leaves the far face displaced by d·tan ρ
    (|ρ| = 6.23° at θ = 45°, Born & Wolf §15.3; ≈ −0.109 mm for the axis
    (1, 0, −1)/√2 of the renderer's frame), the o-ray at the origin. The
    transmission map shows both spots where predicted (so the walk's frame
    flip of the axis is right), and the e-spot carries the e share of the
    entering light."""
    ax = (math.sqrt(0.5), 0.0, -math.sqrt(0.5))  # renderer frame: outward normal +z, slab below
    d = 1.0
    med = Medium(0.0, 0.02, 0.0, n_o=CALCITE["n_o"], delta_n=CALCITE["n_e"] - CALCITE["n_o"], optic_axis=ax)
    r = run(key, 2048, med, thickness=d, map_half_width=0.4)
    down = jnp.asarray([0.0, 0.0, -1.0])
    e = refract_extraordinary(down, down, jnp.asarray(ax), 1.0, CALCITE["n_o"], CALCITE["n_e"])
    x_pred = d * float(e.ray[0] / -e.ray[2])
    assert x_pred < -0.1
    rho = math.atan2(float(e.ray[0]), float(-e.ray[2]))
    assert abs(abs(math.degrees(rho)) - 6.23) < 0.02  # textbook walk-off, calcite 45°
    edges = r.map_edges
    col = r.transmission_map.sum(axis=0) * np.diff(edges)[0] ** 2  # T per pixel column
    ie = int(np.searchsorted(edges, x_pred) - 1)
    io = int(np.searchsorted(edges, 0.0, side="right") - 1)
    assert ie != io
    spots = col[ie] + col[io]
    assert spots > 0.9 * float(r.total_transmittance)
    # each spot holds about half of the light (o/e split ≈ ½ at normal incidence)
    assert 0.35 < col[ie] / spots < 0.65
    assert abs(float(r.energy_balance) - 1) < 1e-5


# ------------------------------------------------------------------ (radius, k) tally
TALLY_R = np.array([0.0, 0.1, 0.5, 2.0, 1e30])
TALLY_K = np.array([1, 2, 3, 5, 9, 17, 1 << 20])


def test_tally_off_path_unchanged_and_sums_match(key):
    """With a K_max no photon reaches, the tally run is the plain walk (same
    key → the same R, T, A to rounding: the tally draws no random numbers),
    its bins sum to R, and its k = 1 column is the single-scattering tally."""
    kw = dict(medium=iso(0.2, 2.0, 0.5, 1.4), thickness=3.0)
    plain = run(key, 4_000, **kw)
    tal = run(key, 4_000, **kw, tally_r_edges=TALLY_R, tally_k_edges=TALLY_K)
    assert float(tal.truncated) == 0.0
    for name in ("total_reflectance", "total_transmittance", "absorbed", "single_reflectance"):
        assert float(getattr(tal, name)) == pytest.approx(float(getattr(plain, name)), rel=1e-6, abs=1e-9), name
    h = tal.interaction_tally
    assert h.shape == (4, 6, 4)
    assert h[..., 0].sum() / 4_000 == pytest.approx(float(tal.total_reflectance), rel=1e-5)
    assert h[:, 0, 0].sum() / 4_000 == pytest.approx(float(tal.single_reflectance), rel=1e-5)
    # offsets k − k_lo lie inside each bin: 0 ≤ mean ≤ width − 1
    width = np.diff(TALLY_K)[None, :]
    with np.errstate(invalid="ignore"):
        mean = np.where(h[..., 0] > 0, h[..., 2] / h[..., 0], 0)
    assert np.all(mean >= -1e-6) and np.all(mean <= width - 1 + 1e-6)


def test_far_face_tally_adds_the_far_face_and_changes_nothing_else(key):
    """``tally_far_face``: the lit-face tally and every total are bitwise
    those of the lit-face-only tally run (same key; the tally draws no random
    numbers); the far-face bins sum to T minus the ballistic k = 0 light
    (exits with k < 1 are in no bin), their k = 1 column to the single T."""
    kw = dict(medium=iso(0.2, 2.0, 0.5, 1.4), thickness=1.0, tally_r_edges=TALLY_R, tally_k_edges=TALLY_K)
    front = run(key, 4_000, **kw)
    both = run(key, 4_000, **kw, tally_far_face=True)
    assert front.far_interaction_tally is None
    np.testing.assert_array_equal(both.interaction_tally, front.interaction_tally)
    for name in ("total_reflectance", "total_transmittance", "absorbed", "single_transmittance"):
        assert float(getattr(both, name)) == float(getattr(front, name)), name
    h = both.far_interaction_tally
    assert h.shape == (4, 6, 4)
    k0 = float(both.total_transmittance) - h[..., 0].sum() / 4_000  # the ballistic part
    w0 = 1 - float(both.specular)
    f = float(fresnel_dielectric(jnp.float32(1.0), jnp.float32(1.4), jnp.float32(1.0)).R)
    e = math.exp(-2.2 * 1.0)
    assert k0 == pytest.approx(w0 * (1 - f) * e / (1 - f * f * e * e), rel=0.15)  # ≈ 440 photons: 3σ
    assert h[:, 0, 0].sum() / 4_000 == pytest.approx(float(both.single_transmittance), rel=1e-5)
    with pytest.raises(ValueError, match="tally_far_face"):
        run(key, 10, iso(0.0, 1.0, 0.0, 1.0), thickness=1.0, tally_far_face=True)


def test_truncation_booked_in_energy_identity(key):
    """σa = 0 half-space, K_max = 16: every photon either leaves through the
    lit face (with k < 16, at its entering weight) or is stopped and booked as
    truncated; specular + R + truncated = 1 (energy identity), no roulette."""
    r = run(key, 4_000, iso(0.0, 1.0, 0.0, 1.3), thickness=math.inf,
            tally_r_edges=TALLY_R, tally_k_edges=TALLY_K, k_max=16)
    assert float(r.truncated) > 0.05
    assert float(r.roulette_net) == 0.0
    assert abs(float(r.energy_balance) - 1.0) < 1e-5
    h = r.interaction_tally
    assert h[:, 5:, 0].sum() == 0.0  # no exit with k ≥ 17 > K_max
    assert h[..., 0].sum() / 4_000 == pytest.approx(float(r.total_reflectance), rel=1e-5)


def test_tally_bad_inputs(key):
    kw = dict(n_photons=10, thickness=1.0, r_edges=R_EDGES)
    with pytest.raises(ValueError, match="both"):
        simulate_slab(key, iso(0.0, 1.0, 0.0, 1.0), **kw, tally_r_edges=TALLY_R)
    with pytest.raises(ValueError, match="integers"):
        simulate_slab(key, iso(0.0, 1.0, 0.0, 1.0), **kw, tally_r_edges=TALLY_R, tally_k_edges=[0, 1, 2])
    with pytest.raises(ValueError, match="k_max"):
        simulate_slab(key, iso(0.0, 1.0, 0.0, 1.0), **kw, tally_r_edges=TALLY_R, tally_k_edges=TALLY_K, k_max=1 << 21)


# ------------------------------------------------------------------ the deprecated keyword form
def test_deprecated_keywords_warn_and_match_the_medium_form(key):
    """The old form (no medium; σa, σs, g, η keywords; n_o, n_e and an axis
    in the walk's frame, z into the slab) warns and gives bit-identical
    tallies to the Medium form with the mirrored axis (renderer frame), for
    an isotropic and a tilted-axis birefringent slab under an oblique beam
    (the 45° axis, which normalises to the same unit vector either way; in
    general the Medium's normalisation in its dtype can move an axis by an ulp)."""
    h = math.sqrt(0.5)
    kw = dict(thickness=1.5, incidence_deg=20.0, map_pixels=4)
    old_new = [
        (dict(sigma_a=0.05, sigma_s=1.5, g=0.3, eta=1.33), iso(0.05, 1.5, 0.3, 1.33)),
        (dict(sigma_a=0.02, sigma_s=1.0, g=0.0, eta=1.0, eta_out=1.25, n_o=1.544, n_e=1.553, optic_axis=(h, 0.0, h)),
         Medium(0.02, 1.0, 0.0, n_o=1.544, delta_n=1.553 - 1.544, optic_axis=(h, 0.0, -h), n_outside=1.25)),
    ]
    for old, medium in old_new:
        with pytest.warns(DeprecationWarning, match="Medium"):
            a = simulate_slab(key, n_photons=600, r_edges=R_EDGES, batch=256, **old, **kw)
        b = simulate_slab(key, medium, n_photons=600, r_edges=R_EDGES, batch=256, **kw)
        for name in ("total_reflectance", "total_transmittance", "specular", "profile_values", "surface_map", "transmission_map"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
