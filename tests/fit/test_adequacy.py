"""Goodness of fit: ``FitResult.adequate`` / ``BatchFitResult.adequate`` (issue 14,
"honest fits of the wrong model").

References: the χ² survival function of scipy.stats (an independent
implementation) for the p-value; the χ² distribution itself for calibration
(Press et al., Numerical Recipes §15.1-15.2: for the right model with Gaussian
errors the p-values are uniform on [0, 1]); the issue's user scenario (the
dipole fitted to a transport profile, n = 1.4, g = 0.9, r 0.3–8 mm, 0.5 %
errors) for the flag and the report line.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from birefjax.fit import (
    ADEQUACY_P_VALUE,
    FitResult,
    ForwardModel,
    adequacy,
    chi2_p_value,
    fit_profile,
    fit_profiles,
    synthetic_profile,
)

from ._models import START, TOY, TRUE

R_GRID = np.linspace(0.1, 10.0, 40)
F64 = jnp.zeros(()).dtype == jnp.float64


def test_chi2_p_value_matches_scipy():
    """Q(ν/2, χ²/2) (jax gammaincc) against scipy.stats.chi2.sf over small and
    large ν, in the bulk and far in the tail; NaN for ν ≤ 0."""
    chi2 = np.array([0.05, 1.0, 3.0, 20.0, 38.0, 60.0, 150.0, 400.0, 1100.0, 1300.0])
    for dof in (1, 2, 5, 28, 38, 100, 1000):
        ref = scipy.stats.chi2.sf(chi2, dof)
        got = chi2_p_value(chi2, dof)
        ok = ref > 1e-25
        np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-6 if F64 else 2e-3, atol=1e-30)
        assert np.all(got[~ok] < 1e-20)
    assert np.isnan(chi2_p_value(3.0, 0)) and np.isnan(chi2_p_value(np.inf, 10))


def test_adequacy_threshold_and_none_without_sigma():
    """At the χ² that scipy puts at p = 1e-3 ×(1 ± 10 %) the flag flips; relative
    weights give (None, None); a non-finite χ² is inadequate; ν ≤ 0 is None."""
    for dof in (3, 38, 500):
        lo = scipy.stats.chi2.isf(1.1 * ADEQUACY_P_VALUE, dof)
        hi = scipy.stats.chi2.isf(0.9 * ADEQUACY_P_VALUE, dof)
        assert adequacy(lo, dof, False)[1] is True
        assert adequacy(hi, dof, False)[1] is False
    assert adequacy(50.0, 38, True) == (None, None)
    assert adequacy(np.nan, 38, False)[1] is False
    assert adequacy(0.0, 0, False)[1] is None
    p, ok = adequacy(np.array([30.0, 300.0]), np.array([38, 38]), False)
    assert ok.dtype == bool and list(ok) == [True, False] and p.shape == (2,)


def _toy_batch(key, n):
    r = jnp.asarray(R_GRID)
    keys = jax.random.split(key, n)
    return jax.vmap(lambda k: synthetic_profile(k, TOY, TRUE, r, rel_sigma=0.02))(keys)


def test_adequate_is_calibrated_on_the_right_model(key):
    """200 toy data sets with Gaussian errors fitted with the model that made
    them: p-values uniform (Kolmogorov–Smirnov p > 1e-3) and ≥ 98 % adequate
    (expected 99.9 %)."""
    Y, S = _toy_batch(key, 200)
    res = fit_profiles(R_GRID, Y, S, model=TOY, init=START)
    assert res.success.all()
    assert res.p_value.shape == (200,) and res.adequate.dtype == bool
    assert scipy.stats.kstest(res.p_value, "uniform").pvalue > 1e-3
    assert res.adequate.mean() >= 0.98


def _wrong_data(key, rel=0.01):
    """A smooth profile the toy model cannot describe: a 1/(1+r)^2.6 fall-off."""
    y = TRUE["sigma_s_prime"] * np.exp(-TRUE["sigma_a"] * R_GRID) / (1 + R_GRID) ** 2.6
    s = rel * y
    return y + s * np.asarray(jax.random.normal(key, y.shape)), s


def test_wrong_model_is_flagged_inadequate(key):
    """The toy model on data of another shape converges ("success") with small
    standard errors, but adequate is False, the report says why and suggests the
    tabulated model; without σ there is no test (None); in a batch too."""
    y, s = _wrong_data(key)
    res = fit_profile(R_GRID, y, s, model=TOY, init=START)
    assert isinstance(res, FitResult) and res.converged
    assert res.reduced_chi2 > 5
    assert res.adequate is False and res.p_value < ADEQUACY_P_VALUE
    rep = res.summary()
    assert rep["adequate"] is False and rep["chi2_p_value"] == res.p_value
    assert "does not describe the data" in rep["adequacy_note"] and "mc_table_total" in rep["adequacy_note"]
    assert "not the parameters' uncertainty" in rep["adequacy_note"]
    assert "INADEQUATE" in repr(res)
    rel = fit_profile(R_GRID, y, None, model=TOY, init=START)
    assert rel.adequate is None and rel.p_value is None and rel.summary()["adequacy_note"] is None
    b = fit_profiles(R_GRID, np.stack([y, y]), np.stack([s, s]), model=TOY, init=START)
    assert list(b.adequate) == [False, False]
    assert fit_profiles(R_GRID, np.stack([y, y]), None, model=TOY, init=START).adequate is None


def test_model_noise_is_added_to_sigma(key):
    """A model with ``relative_noise`` ε has its noise added to σ in quadrature
    (σ_eff² = σ² + (ε y)²): with ε = 20 % on 1 % data the χ² of the wrong-shape
    data falls by the ratio of the variances (1 + 20² = 401; uniform relative
    weights keep the optimum), and the report carries ε."""
    y, s = _wrong_data(key)
    noisy = ForwardModel(TOY.fn, TOY.names, name="toy_noisy",
                         relative_noise=lambda p, r: jnp.full(jnp.shape(r), 0.2, r.dtype))
    a = fit_profile(R_GRID, y, s, model=TOY, init=START)
    b = fit_profile(R_GRID, y, s, model=noisy, init=START)
    np.testing.assert_allclose(b.model_noise, 0.2, rtol=1e-6)
    assert a.model_noise is None
    assert b.chi2 == pytest.approx(a.chi2 / 401, rel=0.05)
    assert b.params["sigma_a"] == pytest.approx(a.params["sigma_a"], rel=0.02)
    assert b.adequate is True and b.summary()["model_noise_added"]
    # relative weights: no σ to add the noise to
    assert fit_profile(R_GRID, y, None, model=noisy, init=START).model_noise is None


@pytest.mark.slow  # 16 s in CI; test_wrong_model_is_flagged_inadequate stays
def test_dipole_on_transport_profile_is_inadequate(key):
    """The issue's user scenario: a transport profile (the Monte Carlo tables,
    n = 1.4, g = 0.9, r 0.3–8 mm, 0.5 % Gaussian errors) fitted with the dipole:
    σa comes out many of its standard errors off and adequate is False with a
    note suggesting mc_table_total; the tabulated model on the same data is
    adequate and recovers σa, σs′ (the tables' noise is in its σ)."""
    from birefjax.scatter import load_grid, tabulated_profile

    g = 0.9  # the scenario, a shipped grid row
    assert np.any(np.isclose(load_grid().g_values, g))
    r = np.geomspace(0.3, 8.0, 30)
    truth = {"sigma_a": 0.02, "sigma_s_prime": 1.0}
    y0 = np.asarray(tabulated_profile(jnp.asarray(r), truth["sigma_a"], truth["sigma_s_prime"], 1.4, g=g), np.float64)
    s = 0.005 * y0
    y = y0 + s * np.asarray(jax.random.normal(key, y0.shape))
    dip = fit_profile(r, y, s, model="dipole", fixed={"eta": 1.4})
    assert dip.converged
    assert abs(dip.params["sigma_a"] - truth["sigma_a"]) > 10 * dip.stderr["sigma_a"]
    assert dip.adequate is False and dip.reduced_chi2 > 50
    assert 'model = "mc_table_total"' in dip.adequacy_note
    tab = fit_profile(r, y, s, model="mc_table_total", fixed={"eta": 1.4, "g": g})
    assert tab.success and tab.adequate is True
    assert tab.model_noise is not None and np.all((tab.model_noise > 1e-3) & (tab.model_noise < 0.3))
    for k, v in truth.items():
        assert abs(tab.params[k] - v) < 3 * tab.stderr[k] + 1e-3 * v, (k, tab.params[k], tab.stderr[k])
