"""Oblique-beam tables (``scatter.tables.oblique``, papers/oblique-tables.md).

The evaluator's tests use a synthetic table whose exits follow a known law
(``_synthetic``): the evaluator must give that law back — the σt² scaling,
the azimuth bins' factor, the cosine series (exact for harmonics ≤ M), the k
sums. The shipped tables are checked (slow) against the normal-incidence
tables (checked against MCML) at θ_t = 0 and against an independent slab walk
at 45°. Cheap by default: the format and the azimuth series; the evaluator's
(grid compiles, ≈ 20 s on the loaded machine) are ``slow``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.scatter.tables import ObliqueTable, ProfileTable, table_filename
from birefjax.scatter.tables.oblique import (
    azimuth_weights,
    load_oblique_grid,
    oblique_profile,
)

N = 10**10  # synthetic photons: every bin holds ≥ 10⁴ exits, nothing is pooled
NA = 8  # azimuth bins
P_K = np.array([0.0, 0.3, 0.2, 0.15, 0.1, 0.08, 0.05, 0.04])  # exit probability after k = 1 … 8 interactions
THETAS = (0.0, 40.0)
ALPHA = {0.0: (0.0, 0.0), 40.0: (0.6, 0.2)}  # (cos φ, cos 2φ) amplitudes of the law per θ node


def _law(rho, phi, theta):
    """Exit density per entering photon, per mfp² and per k (sum over k of P_K):
    e^{−ρ}/(2πρ) (1 + α cos φ + β cos 2φ)."""
    a, b = ALPHA[theta]
    return np.exp(-rho) / (2 * np.pi * rho) * (1 + a * np.cos(phi) + b * np.cos(2 * phi))


def _synthetic(folder, eta=1.4):
    """An ObliqueTable whose bins hold N × the law's exact bin integrals."""
    rho = np.concatenate([[0.0], np.geomspace(1e-3, 60.0, 48), [np.inf]])
    ks = np.arange(1, P_K.size + 2)
    phe = np.linspace(0, np.pi, NA + 1)
    radial = np.exp(-rho[:-1]) - np.exp(-rho[1:])  # ∫ e^{−ρ}/(2πρ) 2πρ dρ over each annulus
    nodes = []
    for th in THETAS:
        a, b = ALPHA[th]
        # share of each azimuth bin (both halves of the plane): ∫ (1 + a cos φ + b cos 2φ) dφ / π
        share = (np.diff(phe) + a * np.diff(np.sin(phe)) + 0.5 * b * np.diff(np.sin(2 * phe))) / np.pi
        for j in range(NA):
            c = np.rint(N * radial[:, None] * share[j] * P_K[None, :]).astype(np.int64)
            nodes.append(ProfileTable(g=0.0, eta=eta, rho_edges=rho, k_edges=ks, counts=c,
                                      k_offset_mean=np.zeros(c.shape, np.float32),
                                      k_offset_var=np.zeros(c.shape, np.float32), n_photons=N, truncated=0,
                                      k_max=int(ks[-1]), provenance="{}"))
    t = ObliqueTable(g=0.0, eta=eta, theta_t_deg=np.array(THETAS), n_azimuth=NA, nodes=tuple(nodes))
    path = folder / table_filename(0.0, eta)
    path.write_bytes(t.to_bytes())
    return str(folder)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    return _synthetic(tmp_path_factory.mktemp("oblique"))


def test_format_round_trip(synthetic):
    """The file gives back the nodes; merge sorts θ nodes; bad files raise."""
    from pathlib import Path

    from birefjax.errors import InputError

    t = ObliqueTable.load(Path(synthetic) / table_filename(0.0, 1.4), g=0.0, eta=1.4)
    assert t.n_azimuth == NA and list(t.theta_t_deg) == list(THETAS) and len(t.nodes) == NA * len(THETAS)
    m = ObliqueTable.merge([t.node(1), t.node(0)])
    assert list(m.theta_t_deg) == list(THETAS)
    assert np.array_equal(m.nodes[NA + 3].counts, t.nodes[NA + 3].counts)
    bad = Path(synthetic).parent / "bad.npz"
    bad.write_bytes(b"not a table")
    with pytest.raises(InputError):
        ObliqueTable.load(bad)


def test_azimuth_weights_recover_harmonics():
    """Bin averages of a cosine series of degree ≤ M (exact integrals) give the
    series back at any φ (the sinc deconvolution of the DCT-II)."""
    n, M = 12, 5
    coef = np.array([1.0, 0.5, -0.3, 0.2, 0.1, -0.05])
    e = np.linspace(0, np.pi, n + 1)
    avg = coef[0] + sum(coef[m] * np.diff(np.sin(m * e)) / (m * np.diff(e)) for m in range(1, M + 1))
    phi = np.linspace(0, np.pi, 17)
    want = sum(coef[m] * np.cos(m * phi) for m in range(M + 1))
    got = np.asarray(azimuth_weights(jnp.asarray(phi), n, M)) @ avg / n
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.slow  # the first evaluation builds the synthetic grid: ≈ 20 s of compiles on the loaded 2-core machine
@pytest.mark.parametrize("theta", THETAS)
def test_synthetic_law_recovered(synthetic, theta):
    """R(x, y) = σt² law(σt r, φ) Σ_{k≥2} P_k aᵏ at the θ nodes (the
    multiple part), within the radial interpolation's 1 %."""
    sa, sp = 0.05, 1.3
    st = sa + sp
    a = sp / st
    r = np.array([0.02, 0.1, 0.4, 1.0, 2.5, 5.0])
    phi = np.array([0.0, 0.7, 1.6, 2.5, np.pi])
    R, P = np.meshgrid(r, phi)
    x, y = R * np.cos(P), R * np.sin(P) * np.where(P > 1.5, -1, 1)  # y < 0 too: the law is even in y
    got = np.asarray(oblique_profile(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32), sa, sp, 1.4,
                                     math.radians(theta), folder=synthetic, n_harmonics=4))
    want = st * st * _law(st * R, P, theta) * np.sum(P_K[1:] * a ** np.arange(2, P_K.size + 1))
    np.testing.assert_allclose(got, want, rtol=0.01)


@pytest.mark.slow  # the grids of both dtypes
def test_grads_finite_and_dtypes(synthetic, x64):
    """Gradients in σa, σs′, η and θ_t are finite (at the entry point, at
    θ_t = 0 and at a node); float32 agrees with float64."""
    def f(p, dt):
        x = jnp.asarray([0.0, 0.3, -1.2, 4.0], dt)
        y = jnp.asarray([0.0, 0.2, 0.5, -3.0], dt)
        return jnp.sum(oblique_profile(x, y, p[0], p[1], p[2], p[3], folder=synthetic))

    for p in ([0.05, 1.3, 1.4, 0.0], [1e-6, 0.7, 1.4, math.radians(40.0)], [0.3, 0.1, 1.4, 0.35]):
        p64 = jnp.asarray(p, jnp.float64)
        g = jax.grad(f)(p64, jnp.float64)
        assert np.all(np.isfinite(np.asarray(g))), (p, g)
        v32 = float(f(jnp.asarray(p, jnp.float32), jnp.float32))
        v64 = float(f(p64, jnp.float64))
        assert abs(v32 / v64 - 1) < 2e-4, (p, v32, v64)
        assert jnp.result_type(oblique_profile(jnp.zeros(2, jnp.float32), jnp.ones(2, jnp.float32), 0.1, 1.0, 1.4, 0.2,
                                               folder=synthetic)) == jnp.float32


@pytest.mark.slow
def test_shipped_normal_node_matches_radial_table():
    """θ_t = 0, azimuthal mean (M = 0) against the shipped normal-incidence
    table (checked against MCML, papers/profile-tables.md): the two
    independent Monte Carlo runs agree within their noise over 0.2–6 mfp
    (seed material: σa = 0.014, σs′ = 0.7 mm⁻¹, η = 1.61); the higher
    harmonics of the isotropic beam vanish within the noise."""
    from birefjax.scatter.tables import tabulated_profile

    load_oblique_grid()
    sa, sp = 0.014, 0.7
    r = np.geomspace(0.3, 8.0, 9)
    ref = np.asarray(tabulated_profile(jnp.asarray(r), sa, sp, 1.61, part="multiple"))
    m0 = np.asarray(oblique_profile(jnp.asarray(r), 0 * r, sa, sp, 1.61, 0.0, n_harmonics=0))
    np.testing.assert_allclose(m0, ref, rtol=0.04)
    fwd = np.asarray(oblique_profile(jnp.asarray(r), 0 * r, sa, sp, 1.61, 0.0))
    side = np.asarray(oblique_profile(0 * r, jnp.asarray(r), sa, sp, 1.61, 0.0))
    assert np.sqrt(np.mean((fwd / side - 1) ** 2)) < 0.05


@pytest.mark.slow
def test_slices_match_walk_at_45_degrees(key):
    """The beam-spot slices' multiple map (profile "mc_table": the shipped
    oblique tables) against an independent isotropic slab walk's map (all
    exits minus once-scattered) of the seed material at 45°: rel. L2 within
    the walk's noise + 3 % (the radial source of the normal-incidence tables
    is 0.24 off; papers/oblique-tables.md)."""
    from birefjax.materials import seed_table2_medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.optics.frame import beam_direction
    from birefjax.render import RenderSettings, beam_spot_maps

    med = seed_table2_medium()
    med = type(med)(med.sigma_a, med.sigma_s, med.g, n_o=med.n_o, delta_n=0.0, optic_axis=med.optic_axis,
                    n_outside=med.n_outside)
    h, npx = 4.0, 12
    res = simulate_slab(key, med, n_photons=300_000, r_edges=[0.0, h], incidence_deg=45.0, map_half_width=h,
                        map_pixels=npx, progress=False)
    walk = res.surface_map - res.single_surface_map
    err = np.sqrt(np.maximum(res.surface_map_errors ** 2 - res.single_surface_map_errors ** 2, 0))
    norm = np.sqrt(np.sum(walk ** 2))
    noise = np.sqrt(np.sum(err ** 2)) / norm
    xs = jnp.asarray(np.linspace(-h, h, npx + 1)[:-1] + h / npx)
    st = RenderSettings(single_o=False, single_e=False, multiple=True, profile="mc_table")
    m = np.asarray(beam_spot_maps(beam_direction(math.radians(45.0)), med, xs, xs, st, supersample=2)["multiple"])
    rel = np.sqrt(np.sum((m.reshape(walk.shape) - walk) ** 2)) / norm
    assert rel < noise + 0.03, (rel, noise)


@pytest.mark.slow  # the synthetic grid
def test_material_rows_path_matches_window_path(synthetic):
    """Scalar σa, σs′ (one material: the fits of Δn and the axis) take the
    rows of ``material_rows`` (the bicubic's v sum done once per table); a
    per-channel σa the 4 × 4 windows of ``interp.log_profile``. The two routes
    to the same value agree to rounding, between θ nodes, at the entry
    point, beyond the last radius node and with v = ln(σa/σs) above V_MAX
    (the linear continuation); so do their σa, σs′ and θ_t derivatives.
    (``test_synthetic_law_recovered`` checks the scalar route against the
    synthetic law.)"""
    x = jnp.asarray([0.0, 0.02, 0.3, -1.2, 4.0, 30.0], jnp.float32)
    y = jnp.asarray([0.0, 0.01, 0.2, 0.5, -3.0, 1.0], jnp.float32)
    f = lambda p, sa: jnp.sum(oblique_profile(x, y, sa, p[1], 1.4, p[2], folder=synthetic)[:-1])
    for sa, sp, th in ((0.05, 1.3, 0.3), (0.014, 0.7, 0.0), (5.0, 1e-3, 0.6)):
        rows = np.asarray(oblique_profile(x, y, sa, sp, 1.4, th, folder=synthetic))
        win = np.asarray(oblique_profile(x, y, jnp.asarray([sa], jnp.float32), sp, 1.4, th, folder=synthetic))
        np.testing.assert_allclose(rows, win, rtol=2e-5, atol=1e-30)
        assert np.all(rows[:-1] > 0)
        p = jnp.asarray([sa, sp, th], jnp.float32)
        g_rows = np.asarray(jax.grad(lambda p: f(p, p[0]))(p))
        g_win = np.asarray(jax.grad(lambda p: f(p, p[0:1]))(p))
        np.testing.assert_allclose(g_rows, g_win, rtol=1e-3, atol=1e-6 * np.abs(g_win).max())


def test_material_rows_reproduce_a_linear_v_dependence():
    """``material_rows`` on a hand-made grid whose log R̃ is linear in v =
    ln(σa/σs) (any x dependence): Catmull–Rom reproduces linear functions
    exactly (Keys 1981), and so does the linear continuation above V_MAX,
    so the rows are c_t + α v + β(x) at the material's v; the tail slope
    min(γ + δ v, 0), held at V_MAX above it (as ``interp.log_profile``);
    σt = σa + σs′/(1 − g). Cheap twin of the slow
    comparison with the 4 × 4 window path."""
    from birefjax.scatter.tables.interp import V_MAX, V_MIN, V_STEP, InterpGrid, v_nodes
    from birefjax.scatter.tables.oblique import material_rows

    n_v, n_x, T = v_nodes().size, 7, 2
    v = V_MIN - V_STEP + V_STEP * np.arange(n_v)  # the grid's v nodes (a ghost at each end)
    beta = np.array([0.3, -1.0, 2.0, 0.5, -0.7, 1.1, 0.0])
    c, alpha, gamma, delta = np.array([1.0, -2.0]), -0.8, -0.05, 0.004
    rows = np.zeros((T, n_v, n_x + 1))
    rows[..., :n_x] = c[:, None, None] + alpha * v[None, :, None] + beta
    rows[..., n_x] = gamma + delta * v
    G = InterpGrid(rows=rows.reshape(T * n_v, n_x + 1).astype(np.float32), x0=np.zeros(T, np.float32),
                   hx=np.ones(T, np.float32), n_v=n_v, n_x=n_x, n_parts=1, n_tables=T, single=None)
    for sa, sp in ((0.05, 1.3), (0.014, 0.7), (5.0, 1e-3)):
        M = material_rows(G, np.array([0.0]), jnp.asarray(sa, jnp.float32), jnp.asarray(sp, jnp.float32))
        vq = math.log(sa / sp)
        assert (vq > V_MAX) == (sa == 5.0)  # the continuation is exercised
        np.testing.assert_allclose(np.asarray(M.rows), c[:, None] + alpha * vq + beta, rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(np.asarray(M.slope), np.minimum(gamma + delta * min(vq, V_MAX), 0) * np.ones(T), atol=1e-6)
        np.testing.assert_allclose(np.asarray(M.sigma_t), sa + sp, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(M.log_st2), 2 * math.log(sa + sp), rtol=1e-5, atol=1e-6)
