"""Tabulated (scaled Monte Carlo) profiles: estimator, interpolation, shipped tables.

References: exact sums over synthetic biographies (the a^k estimator),
closed-form annulus integrals of a known profile (the ρ̃ interpolation),
independent slab Monte Carlo runs (``simulate_slab``, other seeds) and
adding-doubling (iadpython, S. Prahl; test-only) for half-space totals.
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
from birefjax.montecarlo import default_k_edges, default_rho_edges, simulate_slab
from birefjax.scatter.tables import (
    ProfileTable,
    check_table_range,
    load_grid,
    table_filename,
    tabulated_profile,
    tabulated_profile_exact,
    tabulated_total,
    tabulated_total_exact,
)
from birefjax.scatter.tables.bins import grid_arrays

F64 = jnp.zeros(()).dtype == jnp.float64


def synthetic_table(counts, mean=None, var=None, *, g=0.0, eta=1.0, n=None, rho=None, ks=None):
    rho = default_rho_edges() if rho is None else rho
    ks = default_k_edges() if ks is None else ks
    z = np.zeros((rho.size - 1, ks.size - 1))
    return ProfileTable(
        g=g, eta=eta, rho_edges=rho, k_edges=ks, counts=counts.astype(np.int64),
        k_offset_mean=(z if mean is None else mean).astype(np.float32),
        k_offset_var=(z if var is None else var).astype(np.float32),
        n_photons=int(n if n is not None else counts.sum()), truncated=0, k_max=int(ks[-1]),
    )


def write(tmp_path, table):
    p = tmp_path / table_filename(table.g, table.eta)
    p.write_bytes(table.to_bytes())
    load_grid.cache_clear()
    grid_arrays.cache_clear()
    return p


# ------------------------------------------------------------------ a^k estimator
def test_binned_power_sum_matches_exact_sum(tmp_path):
    """k drawn from the half-space return law P(k) ∝ k^(−3/2) (1…2¹⁸), binned
    as the tables bin it (count, mean and variance of k − k_lo per bin):
    tabulated_total = Σ a^k / N over the biographies to < 1e-3 relative for
    albedo′ 0.3 … 0.999 (the exact sum is computed per photon in float64).
    The multiple part (k ≥ 2): single scattering is not taken from the bins."""
    rng = np.random.default_rng(0)
    ks = default_k_edges()
    rho = default_rho_edges()
    u = rng.random(200_000)
    k = np.floor(1.0 / (1 - u * (1 - 2.0**-9)) ** 2).astype(np.int64)  # P(k ≥ x) ≈ x^(−1/2)
    k = np.clip(k, 1, ks[-1] - 1)
    j = np.searchsorted(ks, k, side="right") - 1
    nk = ks.size - 1
    counts = np.bincount(j, minlength=nk).astype(float)
    off = k - ks[j]
    s1 = np.bincount(j, weights=off, minlength=nk)
    s2 = np.bincount(j, weights=off * off, minlength=nk)
    mean = np.where(counts > 0, s1 / np.maximum(counts, 1), 0)
    var = np.where(counts > 0, s2 / np.maximum(counts, 1) - mean**2, 0)
    C = np.zeros((rho.size - 1, nk))
    M, V = C.copy(), C.copy()
    C[10], M[10], V[10] = counts, mean, var
    write(tmp_path, synthetic_table(C, M, V))
    for alb in (0.3, 0.9, 0.99, 0.999):
        a = alb / (alb + (1 - alb))  # g = 0: a = α′
        exact = float(np.mean(np.where(k >= 2, a ** k.astype(np.float64), 0.0)))
        got = float(tabulated_total(alb, 1.0, g=0.0, part="multiple", folder=tmp_path))
        tol = 1e-3 if F64 else 2e-3
        assert got == pytest.approx(exact, rel=tol), alb


# ------------------------------------------------------------------ ρ̃ interpolation
def smooth_profile(rho):
    """A profile with the shapes the tables hold: 1/ρ near the source, a
    power-law-times-exponential tail (a dipole-like R̃(ρ̃))."""
    d = np.sqrt(rho * rho + 1.0)
    return 0.1 / (rho + 1e-3) * np.exp(-rho) + (1 + 0.3 * d) * np.exp(-0.3 * d) / d**3


def test_interpolation_error_of_annulus_averages(tmp_path):
    """Annulus integrals of a known R̃ (scipy quad) → counts of a table whose
    photons all exit after k = 2 interactions (a = 1 limit); the interpolated
    R̃(ρ̃) matches the known function within 0.5 % for 0.01 ≤ ρ̃ ≤ 20 (the
    measured maximum is in papers/profile-tables.md)."""
    rho = default_rho_edges()
    N = 1e13
    nk = default_k_edges().size - 1
    C = np.zeros((rho.size - 1, nk))
    for i in range(rho.size - 2):
        lo, hi = rho[i], rho[i + 1]
        val = integrate.quad(lambda x: 2 * np.pi * x * smooth_profile(x), lo, hi, limit=200)[0]
        C[i, 1] = round(val * N)
    n = int(C.sum())
    write(tmp_path, synthetic_table(C, n=n))
    x = np.geomspace(0.01, 20, 60)
    # σa → 0 with σs = 1: a → 1, σt = 1, so R = R̃(ρ̃ = r); the k = 2 bins only
    got = np.asarray(tabulated_profile(jnp.asarray(x), 1e-12, 1.0, 1.0, part="multiple", folder=tmp_path))
    err = np.max(np.abs(got / (smooth_profile(x) * N / n) - 1))
    print("max interpolation error", err)
    assert err < (5e-3 if F64 else 6e-3), err


# ------------------------------------------------------------------ errors and contract
def test_bad_files_raise_one_line_input_error(tmp_path):
    """Missing, corrupt and mismatched table files → one-line InputError naming the file."""
    missing = tmp_path / "g0.00_eta1.00.npz"
    with pytest.raises(InputError, match="g0.00_eta1.00.npz.*not found"):
        ProfileTable.load(missing)
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="corrupt.npz.*readable") as e:
        ProfileTable.load(bad)
    assert "\n" not in str(e.value)
    C = np.zeros((default_rho_edges().size - 1, default_k_edges().size - 1))
    C[5, 0] = 10
    p = write(tmp_path, synthetic_table(C, g=0.3, eta=1.2))
    with pytest.raises(InputError, match="g0.30_eta1.20.npz.*built for eta = 1.2, expected 1.4"):
        ProfileTable.load(p, eta=1.4)
    wrong = tmp_path / "g0.50_eta1.20.npz"
    wrong.write_bytes(p.read_bytes())
    with pytest.raises(InputError, match="g0.50_eta1.20.npz.*name mismatch"):
        load_grid(tmp_path)


def test_outside_grid_raises(tmp_path):
    C = np.zeros((default_rho_edges().size - 1, default_k_edges().size - 1))
    C[5, 0] = 10
    for g, e in ((0.0, 1.0), (0.5, 1.0), (0.0, 1.4)):  # (0.5, 1.4) missing
        write(tmp_path, synthetic_table(C, g=g, eta=e))
    with pytest.raises(InputError, match="eta.*1.9 is outside the profile table grid"):
        tabulated_profile(1.0, 0.1, 1.0, 1.9, g=0.0, folder=tmp_path)
    with pytest.raises(InputError, match="g.*0.6 is outside"):
        tabulated_total(0.5, 1.2, g=0.6, folder=tmp_path)
    with pytest.raises(InputError, match="g0.50_eta1.40.npz.*not built"):
        check_table_range(0.25, 1.2, folder=tmp_path)
    check_table_range(0.0, 1.2, folder=tmp_path)  # on an edge of present tables
    with pytest.raises(InputError, match="part"):
        tabulated_profile(1.0, 0.1, 1.0, 1.0, part="both", folder=tmp_path)


# ------------------------------------------------------------------ shipped tables
GRID = load_grid()
G_SHIPPED = tuple(float(g) for g in GRID.g_values)


def test_shipped_grid_complete_for_its_g_rows():
    """Every shipped g row has all eleven η = 1.0, 1.025, 1.05, 1.1 … 1.8 tables
    (the extra nodes at 1.025 and 1.05 and the g = 0.15 row: interpolation
    errors of R_d up to −1.4 % in those cells without them,
    papers/profile-tables.md)."""
    assert list(np.round(GRID.eta_values, 3)) == [1.0, 1.025, 1.05, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8]
    assert list(np.round(GRID.g_values, 2)) == [0.0, 0.15, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95]
    assert GRID.present.all()
    assert 0.0 in G_SHIPPED


def test_finite_values_and_gradients_at_extremes():
    """r = 0 and r → ∞, albedo′ 0 … 0.999, grid edges and between grid points:
    finite values and gradients (σa, σs′, η, g) under jit, vmap and grad."""
    g_mid = 0.5 * (G_SHIPPED[0] + G_SHIPPED[-1])

    def f(r, sa, sp, eta, g):
        return tabulated_profile(r, sa, sp, eta, g=g, part="total")

    jf = jax.jit(jax.vmap(jax.grad(f, argnums=(1, 2, 3, 4)), in_axes=(0, None, None, None, None)))
    r = jnp.asarray([0.0, 1e-6, 0.3, 5.0, 1e4])
    for sa, sp in ((1.0, 0.0), (0.5, 0.5), (0.001, 0.999), (1e-4, 10.0)):
        for eta, g in ((1.0, G_SHIPPED[0]), (1.8, G_SHIPPED[-1]), (1.35, g_mid)):
            v = tabulated_profile(r, sa, sp, eta, g=g)
            assert np.all(np.isfinite(np.asarray(v))) and np.all(np.asarray(v) >= 0)
            for gr in jf(r, sa, sp, eta, g):
                assert np.all(np.isfinite(np.asarray(gr))), (sa, sp, eta, g)
    tot = jax.jit(jax.grad(lambda a: tabulated_total(a, 1.4, g=G_SHIPPED[0])))
    for a in (0.0, 0.5, 0.999):
        assert np.isfinite(float(tot(a)))


@pytest.mark.parametrize("part", ["multiple"])  # the single part is one function on both paths (tables/test_single_part.py)
def test_precomputed_grid_matches_exact_table_sum(part):
    """The fast evaluation (log R̃ precomputed on a (ln ρ̃, ln σa/σs) grid,
    bicubic) against the exact per-call sum over every (ρ̃, k) bin (a different
    computation: tabulated_profile_exact): within 2·10⁻³ relative for
    0.05 ≤ r σt′ ≤ 20 wherever R > 10⁻⁶ of its peak, albedo′ 0.3 … 0.999, g
    and η on and between grid points (the tables' own noise is ≥ 1 %,
    papers/profile-tables.md); totals within 10⁻⁴."""
    g_mid = 0.5 * (G_SHIPPED[0] + G_SHIPPED[1])
    r = jnp.geomspace(0.05, 20.0, 41)  # σt′ = 1
    cases = [(0.3, 0.0, 1.3), (0.9, G_SHIPPED[-1], 1.8), (0.99, g_mid, 1.35), (0.999, G_SHIPPED[1], 1.0)]
    exact = jax.jit(lambda sa, sp, e, g: tabulated_profile_exact(r, sa, sp, e, g=g, part=part))
    for ap, g, eta in cases:
        want = np.asarray(exact(1 - ap, ap, eta, g), np.float64)
        got = np.asarray(tabulated_profile(r, 1 - ap, ap, eta, g=g, part=part), np.float64)
        m = want > 1e-6 * want.max()
        err = np.max(np.abs(got[m] / want[m] - 1))
        print(part, ap, g, eta, "max rel", err)
        assert err < 2e-3, (ap, g, eta, err)
        t_want = float(tabulated_total_exact(ap, eta, g=g, part=part))
        assert float(tabulated_total(ap, eta, g=g, part=part)) == pytest.approx(t_want, rel=1e-4)


def iad_halfspace_total(albedo_prime, g, eta, quad_pts=16):
    """Half-space diffuse reflectance per entering photon from adding-doubling
    (iadpython; UR1 includes the specular reflection R_sp, removed and
    divided out: per entering = (UR1 − R_sp)/(1 − R_sp))."""
    a = albedo_prime / (albedo_prime + (1 - albedo_prime) * (1 - g))
    s = iadpython.Sample(a=a, b=1e4, g=g, n=eta, n_above=1.0, n_below=1.0, quad_pts=quad_pts)
    ur1, _, _, _ = s.rt()
    r_sp = ((eta - 1) / (eta + 1)) ** 2
    return (float(ur1) - r_sp) / (1 - r_sp)


@pytest.mark.parametrize("albedo_prime,eta", [(0.3, 1.0), (0.9, 1.4), (0.99, 1.4), (0.999, 1.0)])
def test_total_against_adding_doubling(albedo_prime, eta):
    """tabulated_total (single + multiple) against iadpython adding-doubling
    for the half-space, g = 0 and the largest shipped g, within 3 table
    standard errors + 0.3 % (adding-doubling's own quadrature error)."""
    for g in (0.0, G_SHIPPED[-1]):
        ref = iad_halfspace_total(albedo_prime, g, eta)
        got = float(tabulated_total(albedo_prime, eta, g=g))
        se = 1.0 / math.sqrt(GRID.tables[0].n_photons)  # bound: per-photon values lie in [0, 1]
        assert abs(got - ref) < 3 * 0.5 * se + 3e-3 * ref, (g, got, ref)


@pytest.mark.parametrize("albedo_prime,g,eta", [(0.5, 0.142, 1.489), (0.8, 0.102, 1.485), (0.9, 0.224, 1.224),
                                                (0.5, 0.082, 1.591)])
def test_total_between_grid_points_against_adding_doubling(albedo_prime, g, eta):
    """Between grid tables (4 corners, g < 0.3) against iadpython adding-doubling
    with 32 quadrature points, within 0.5 % (the issue's R_d target). Measured
    +0.06, −0.18, −0.28, −0.32 %; before the grid gained its g = 0.15 row these
    were −1.38, −0.95, −0.78, −0.85 % (papers/profile-tables.md)."""
    ref = iad_halfspace_total(albedo_prime, g, eta, quad_pts=32)
    got = float(tabulated_total(albedo_prime, eta, g=g))
    assert abs(got / ref - 1) < 5e-3, (got, ref)


def test_profile_against_independent_monte_carlo(key):
    """R(r) and R_d against a direct slab walk (other seed, σa > 0), g and η
    between grid points: annuli of 0.05 ≤ r σt′ ≤ 20, |z| < 4 with both
    errors (table noise estimated from its photon count), 30 000 photons."""
    g = 0.5 * (G_SHIPPED[0] + G_SHIPPED[min(1, len(G_SHIPPED) - 1)])
    eta, sa, sp = 1.35, 0.05, 1.0
    st_p = sa + sp
    edges = np.geomspace(0.05, 20.0, 9) / st_p
    res = simulate_slab(key, Medium(sa, sp / (1 - g), g, n_o=eta), n_photons=30_000,
                        thickness=math.inf, r_edges=edges, map_pixels=1, batch=1024)
    w = 1 - float(res.specular)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        x = np.geomspace(lo, hi, 64)
        m = 0.5 * (x[1:] + x[:-1])
        val = np.asarray(tabulated_profile(jnp.asarray(m), sa, sp, eta, g=g))
        avg = float(np.sum(val * 2 * np.pi * m * np.diff(x)) / (np.pi * (hi * hi - lo * lo)))
        ref, err = res.profile_values[i] / w, res.profile_errors[i] / w
        err_tab = err * math.sqrt(30_000 / GRID.tables[0].n_photons)
        assert abs(avg - ref) < 4 * math.hypot(err, err_tab), (i, avg, ref)
    tot = float(tabulated_total(sp / st_p, eta, g=g))
    z = (tot - float(res.total_reflectance) / w) / (float(res.total_reflectance_stderr) / w)
    assert abs(z) < 4


def test_rebuilt_table_matches_shipped_within_noise(key):
    """A small table rebuilt with another key (build_profile_table, 20 000
    photons) against the shipped g = 0, η = 1.0 table: exit fractions of a
    few aggregated (ρ̃ decade × k range) bins agree, |z| < 4 each."""
    from birefjax.montecarlo import build_profile_table

    shipped = GRID.tables[0]
    assert (shipped.g, shipped.eta) == (0.0, 1.0)
    new = build_profile_table(key, g=0.0, eta=1.0, n_photons=20_000, k_max=shipped.k_max)
    rho = shipped.rho_edges
    groups_r = [(0.0, 0.1), (0.1, 1.0), (1.0, 10.0), (10.0, np.inf)]
    groups_k = [(1, 2), (2, 10), (10, 1 << 30)]
    for rl, rh in groups_r:
        ir = (rho[:-1] >= rl) & (rho[:-1] < rh)
        for kl, kh in groups_k:
            jk = (shipped.k_edges[:-1] >= kl) & (shipped.k_edges[:-1] < kh)
            p1 = shipped.counts[np.ix_(ir, jk)].sum() / shipped.n_photons
            p2 = new.counts[np.ix_(ir, jk)].sum() / new.n_photons
            se = math.sqrt(p1 * (1 - p1) / shipped.n_photons + p2 * (1 - p2) / new.n_photons)
            if p1 + p2 > 0:
                assert abs(p1 - p2) < 4 * se + 1e-12, (rl, kl, p1, p2)


def test_fit_models_recover_parameters_from_independent_monte_carlo(key):
    """fit_profile with "mc_table_total" (g, η fixed) on a direct slab walk's
    R(r) (other seed, 40 000 photons, its standard errors as σ) recovers σa
    and σs′ within 3 standard errors + 3 % (the table's own noise)."""
    from birefjax.fit import fit_profile

    sa, sp, g, eta = 0.02, 1.0, G_SHIPPED[0], 1.4
    # narrow annuli (width ×1.13): the model's point value at the geometric
    # centre stands for the annulus average within 0.1 % (×1.5-wide annuli
    # biased σa by +6 %, ≈ 4 σ, measured)
    edges = np.geomspace(0.1, 15.0, 41)
    res = simulate_slab(key, Medium(sa, sp / (1 - g), g, n_o=eta), n_photons=40_000,
                        thickness=math.inf, r_edges=edges, map_pixels=1, batch=1024)
    w = 1 - float(res.specular)
    r = np.sqrt(edges[1:] * edges[:-1])
    fit = fit_profile(r, res.profile_values / w, res.profile_errors / w, model="mc_table_total",
                      fixed={"g": g, "eta": eta})
    for name, true in (("sigma_a", sa), ("sigma_s_prime", sp)):
        got, se = float(fit.params[name]), float(fit.stderr[name])
        assert abs(got - true) < 3 * se + 0.03 * true, (name, got, se)
