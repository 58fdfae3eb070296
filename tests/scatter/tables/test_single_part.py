"""Exact single scattering of a half-space under a normal pencil beam (the k = 1
part of the tabulated profiles).

References: the closed form (1 − ln 2)/2 of the singly scattered reflectance of
an isotropic, index-matched half-space (Chandrasekhar, *Radiative Transfer*
(1960), §47; van de Hulst, *Multiple Light Scattering* (1980), §12.3); a direct
depth quadrature of the defining integral (scipy, another variable and method);
the shipped tables' own k = 1 exits (independent baseline Monte Carlo runs) and
a fresh slab walk (``simulate_slab``, other seed) between grid points.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from birefjax.medium import Medium
from birefjax.montecarlo import simulate_slab
from birefjax.scatter.tables import load_grid, tabulated_profile, tabulated_total
from birefjax.scatter.tables import single_part as S
from tests.scatter.test_dipole import (
    _fr_internal_np,  # Born & Wolf, written out in numpy
)


def test_isotropic_index_matched_total_closed_form():
    """∫2πρF₁ = (1 − ln 2)/2 for g = 0, η = 1 (Chandrasekhar 1960)."""
    assert S.single_total(0.0, 1.0) == pytest.approx((1 - math.log(2)) / 2, rel=1e-6)


@pytest.mark.parametrize("g,eta", [(0.6, 1.35), (0.9, 1.0)])
def test_kernel_against_depth_quadrature(g, eta):
    """F₁(ρ) from the t-substitution against the defining depth integral
    ∫ e^{−z} p(−μ) μ (1 − F(μ)) e^{−ℓ}/ℓ² dz (scipy quad, its own Fresnel
    formula), and the kernel
    grid (bilinear in (−ln(1 − g), μ_c), Hermite in ln ρ) off its nodes, also
    reduced to one (g, η) node (``kernel_at``)."""
    K = S.kernel_grid(0.0, 0.95, 1.0, 1.8, "float32")
    for rho in (0.01, 0.3, 3.0, 15.0):
        def f(z, rho=rho):
            ell = math.hypot(rho, z)
            mu = z / ell
            p = (1 - g * g) / (4 * math.pi * (1 + g * g + 2 * g * mu) ** 1.5)
            T = 1 - _fr_internal_np(mu, eta)
            return math.exp(-z - ell) * p * mu / ell**2 * T
        want = integrate.quad(f, 0, 60, points=[rho], limit=400, epsabs=0, epsrel=1e-6)[0]
        x, lf, _, _ = S.single_kernel_values(g, eta)
        i = np.searchsorted(x, math.log(rho))
        got_nodes = math.exp(np.interp(math.log(rho), x[i - 1:i + 1], lf[0, 0, i - 1:i + 1]))
        assert got_nodes == pytest.approx(want, rel=3e-3 * max(1.0, rho / 3)), rho  # linear between nodes
        got = float(jnp.exp(S.log_single_kernel(K, jnp.asarray(rho, jnp.float32), g + 0.013, eta + 0.011)))
        near = S.single_kernel_values(g + 0.013, eta + 0.011)
        ref = math.exp(np.interp(math.log(rho), near[0], near[1][0, 0]))
        assert got == pytest.approx(ref, rel=3e-3 * max(1.0, rho / 3)), rho
        # the grid reduced to that (g, η) once on the host (kernel_at, a fit with g, η fixed): same value
        one = S.kernel_at(K, g + 0.013, eta + 0.011)
        got1 = float(jnp.exp(S.log_single_kernel(one, jnp.asarray(rho, jnp.float32), g + 0.013, eta + 0.011)))
        assert got1 == pytest.approx(ref, rel=3e-3 * max(1.0, rho / 3)), rho
        assert got1 == pytest.approx(got, rel=1e-5), rho


@pytest.mark.single_pass  # a counting-statistics check (z of hundreds of exits): not a float64 question
def test_single_part_against_the_tables_own_single_exits():
    """tabulated_profile(part="single") (exact, a = 1 limit) against the k = 1
    exits of every 9th shipped table (independent baseline Monte Carlo runs), on
    groups of 3 radius bins with ≥ 40 expected exits: |z| < 4 each, rms z < 1.5,
    and the totals within 4σ of the tables' single-exit fractions."""
    grid = load_grid(None)
    z_all = []
    for t in grid.tables[::9]:
        rho = t.rho_edges
        for j in range(1, rho.size - 5, 3):
            lo, hi = rho[j], rho[j + 3]
            r = np.geomspace(lo, hi, 97)
            m = 0.5 * (r[1:] + r[:-1])
            f = np.asarray(tabulated_profile(jnp.asarray(m), 1e-9, 1.0 * (1 - t.g), t.eta, g=t.g, part="single"), np.float64)
            pred = float(np.sum(f * 2 * np.pi * m * np.diff(r))) * t.n_photons
            if pred < 40:
                continue
            z = (t.counts[j:j + 3, 0].sum() - pred) / math.sqrt(pred)
            assert abs(z) < 4, (t.g, t.eta, lo, z)
            z_all.append(z)
        c = t.counts[:, 0].sum()
        tot = float(tabulated_total(1 - 1e-9, t.eta, g=t.g, part="single")) * t.n_photons
        assert abs(c - tot) < 4 * math.sqrt(tot), (t.g, t.eta, c, tot)
    assert len(z_all) > 25 and math.sqrt(np.mean(np.square(z_all))) < 1.5


@pytest.mark.slow
def test_single_part_between_grid_points_against_monte_carlo(key):
    """Between grid points (g = 0.85, η = 1.55; g = 0.6, η = 1.35) the exact
    single part against the k = 1 tally of a slab walk stopped at its second
    interaction (σa = 0, 400 000 photons): annuli of 0.05 … 5 mfp, |z| < 4."""
    for g, eta in ((0.85, 1.55), (0.6, 1.35)):
        edges = np.geomspace(0.05, 5.0, 7)
        res = simulate_slab(key, Medium(0.0, 1.0, g, n_o=eta), n_photons=400_000, thickness=math.inf,
                            r_edges=[0.0, 1.0], map_pixels=1, batch=1024, tally_r_edges=np.concatenate([edges, [1e30]]),
                            tally_k_edges=[1, 2, 3], k_max=2)
        w = 1 - float(res.specular)
        for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            n1 = res.interaction_tally[i, 0, 0] / w  # k = 1 exits (weight sums of entering photons)
            r = np.geomspace(lo, hi, 97)
            m = 0.5 * (r[1:] + r[:-1])
            f = np.asarray(tabulated_profile(jnp.asarray(m), 1e-9, 1.0 * (1 - g), eta, g=g, part="single"), np.float64)
            pred = float(np.sum(f * 2 * np.pi * m * np.diff(r))) * 400_000
            assert abs(n1 - pred) < 4 * math.sqrt(pred), (g, eta, lo, n1, pred)
