"""Single and batched fits on a test-only analytic model (see _models.py).

References: scipy.optimize.least_squares (an independent trust-region solver)
for the optimum and its Jacobian, from which (JᵀJ)⁻¹ is formed in the test;
the χ² distribution for coverage (68.3 % of 1σ intervals contain the truth).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from birefjax.errors import InputError
from birefjax.fit import SOLVERS, fit_profile, fit_profiles, synthetic_profile

from ._models import START, TOY, TRUE, toy_np

R_GRID = np.linspace(0.1, 10.0, 40)


def _data(key, rel=0.02, n=None):
    r = jnp.asarray(R_GRID)
    if n is None:
        return synthetic_profile(key, TOY, TRUE, r, rel_sigma=rel)
    keys = jax.random.split(key, n)
    return jax.vmap(lambda k: synthetic_profile(k, TOY, TRUE, r, rel_sigma=rel))(keys)


def test_round_trip_and_covariance_vs_scipy(x64, key):
    """Optimum and covariance agree with scipy least_squares + (JᵀJ)⁻¹ built here."""
    y, s = (np.asarray(a) for a in _data(key))
    res = fit_profile(R_GRID, y, s, model=TOY, init=START)
    assert res.success and res.converged and not res.stopped_at_bound
    ref = scipy.optimize.least_squares(lambda th: (toy_np(th, R_GRID) - y) / s, [1.0, 1.0], xtol=1e-14, ftol=1e-14, gtol=1e-14)
    J = ref.jac
    cov_ref = np.linalg.inv(J.T @ J)
    np.testing.assert_allclose([res.params["sigma_a"], res.params["sigma_s_prime"]], ref.x, rtol=1e-7)
    np.testing.assert_allclose(res.covariance, cov_ref, rtol=1e-4)
    np.testing.assert_allclose(res.chi2, 2 * ref.cost, rtol=1e-8)
    assert res.dof == 38 and res.reduced_chi2 == pytest.approx(res.chi2 / 38)
    sd = np.sqrt(np.diag(cov_ref))
    np.testing.assert_allclose(res.correlation[0, 1], cov_ref[0, 1] / (sd[0] * sd[1]), rtol=1e-4)
    for k in TRUE:  # within 4σ of the truth
        assert abs(res.params[k] - TRUE[k]) < 4 * res.stderr[k]


@pytest.mark.parametrize("solver", SOLVERS)
def test_solvers_selectable(x64, key, solver):
    """All four solvers reach scipy's optimum from a reasonable start."""
    y, s = (np.asarray(a) for a in _data(key))
    ref = scipy.optimize.least_squares(lambda th: (toy_np(th, R_GRID) - y) / s, [1.0, 1.0], xtol=1e-14, ftol=1e-14)
    res = fit_profile(R_GRID, y, s, model=TOY, init={"sigma_a": 0.7, "sigma_s_prime": 1.5}, solver=solver, max_steps=512)
    assert res.converged, res.message
    assert res.solver == solver
    np.testing.assert_allclose([res.params["sigma_a"], res.params["sigma_s_prime"]], ref.x, rtol=1e-5)


def test_no_sigma_relative_weights(x64, key):
    """Without σ: relative weights, errors scaled by χ²_red; equals scipy on
    residuals (f−y)/y with cov·χ²_red."""
    y, _ = (np.asarray(a) for a in _data(key, rel=0.03))
    res = fit_profile(R_GRID, y, None, model=TOY, init=START)
    ref = scipy.optimize.least_squares(lambda th: (toy_np(th, R_GRID) - y) / y, [1.0, 1.0], xtol=1e-14, ftol=1e-14)
    red = 2 * ref.cost / (len(y) - 2)
    cov_ref = np.linalg.inv(ref.jac.T @ ref.jac) * red
    assert res.weights == "relative"
    np.testing.assert_allclose(res.covariance, cov_ref, rtol=1e-4)
    # the data's 3 % noise is recovered by χ²_red·(relative weights)
    assert 0.02 < np.sqrt(res.reduced_chi2) < 0.04


def test_failure_is_reported_not_raised(key):
    """Too few steps → result code 'nonlinear_max_steps_reached', success False."""
    y, s = _data(key)
    res = fit_profile(R_GRID, y, s, model=TOY, init={"sigma_a": 5.0, "sigma_s_prime": 0.01}, max_steps=2)
    assert not res.success and not res.converged
    assert res.message == "nonlinear_max_steps_reached"
    assert "NOT OK" in repr(res)


def test_bound_is_reported(x64, key):
    """Data with no absorption (σa = 0, noise-free), so the fit drives log σa → −∞:
    flagged at_bound, stopped_at_bound, success False."""
    r = jnp.asarray(R_GRID)
    y = TOY.fn({"sigma_a": 0.0, "sigma_s_prime": 2.0}, r) * (1 + 0.01 * jnp.cos(7 * r))
    s = 0.01 * y
    res = fit_profile(R_GRID, y, s, model=TOY, init=START, max_steps=400)
    assert res.params["sigma_a"] < 1e-6
    assert res.at_bound["sigma_a"] and res.stopped_at_bound and not res.success


def test_explicit_bounds(x64, key):
    """A (lo, hi) bound keeps the fit inside, and a fit pressed against it is flagged."""
    y, s = _data(key)
    res = fit_profile(R_GRID, y, s, model=TOY, init={"sigma_a": 0.8, "sigma_s_prime": 1.0}, bounds={"sigma_a": (0.6, 2.0)})
    assert 0.6 <= res.params["sigma_a"] < 0.6 * 1.01
    assert res.at_bound["sigma_a"] and not res.success
    ok = fit_profile(R_GRID, y, s, model=TOY, init=START, bounds={"sigma_a": (0.1, 2.0)})
    assert ok.success and abs(ok.params["sigma_a"] - 0.5) < 4 * ok.stderr["sigma_a"]


def test_prior_pulls(x64, key):
    """A tight Gaussian prior on σs′ fixes it near the prior mean and shrinks its error."""
    y, s = _data(key)
    free = fit_profile(R_GRID, y, s, model=TOY, init=START)
    pri = fit_profile(R_GRID, y, s, model=TOY, init=START, priors={"sigma_s_prime": (2.1, 1e-4)})
    assert abs(pri.params["sigma_s_prime"] - 2.1) < 5e-4
    assert pri.stderr["sigma_s_prime"] < 1e-4 * 1.01 < free.stderr["sigma_s_prime"]


def test_spec_errors():
    with pytest.raises(InputError, match="unknown parameter"):
        fit_profile(R_GRID, np.exp(-R_GRID), model=TOY, free=("sigma_x",))
    with pytest.raises(InputError, match="neither free nor fixed"):
        fit_profile(R_GRID, np.exp(-R_GRID), model=TOY, free=("sigma_a",))
    with pytest.raises(InputError, match="both free and fixed"):
        fit_profile(R_GRID, np.exp(-R_GRID), model=TOY, fixed={"sigma_a": 1.0, "sigma_s_prime": 1.0}, free=("sigma_a",))
    with pytest.raises(InputError, match="unknown solver"):
        fit_profile(R_GRID, np.exp(-R_GRID), model=TOY, solver="newton")
    with pytest.raises(InputError, match="mismatched"):
        fit_profile(R_GRID, np.exp(-R_GRID)[:-1], model=TOY)


def test_fixed_parameter(x64, key):
    """Fixing one parameter at its true value fits only the other."""
    y, s = _data(key)
    res = fit_profile(R_GRID, y, s, model=TOY, free=("sigma_a",), fixed={"sigma_s_prime": 2.0}, init={"sigma_a": 1.0})
    assert res.free == ("sigma_a",) and res.params["sigma_s_prime"] == 2.0 and res.dof == 39
    assert res.success and abs(res.params["sigma_a"] - 0.5) < 4 * res.stderr["sigma_a"]


@pytest.mark.single_pass
def test_batch_equals_loop(key):
    """vmap (chunked) batch == one fit at a time, in the current precision."""
    Y, S = _data(key, n=6)
    b = fit_profiles(R_GRID, Y, S, model=TOY, init=START, chunk_size=4)
    tol = 1e-3 if Y.dtype == jnp.float32 else 1e-7
    for i in range(6):
        one = fit_profile(R_GRID, Y[i], S[i], model=TOY, init=START)
        assert bool(b.success[i]) == one.success
        np.testing.assert_allclose(b.params["sigma_a"][i], one.params["sigma_a"], rtol=tol)
        np.testing.assert_allclose(b.stderr["sigma_a"][i], one.stderr["sigma_a"], rtol=10 * tol)


def test_dtype_follows_input(dtype, key):
    """float32 data → float32 fit; float32 and float64 agree within the noise scale."""
    y, s = (np.asarray(a, np.float64) for a in _data(key))
    res = fit_profile(R_GRID, jnp.asarray(y, dtype), jnp.asarray(s, dtype), model=TOY, init=START)
    assert res.model_values.dtype == dtype
    assert res.success
    assert abs(res.params["sigma_a"] - 0.5) < 4 * res.stderr["sigma_a"]


def test_coverage(key):
    """Over 400 noise draws, 68.3 % ± 7 % (3 binomial sd) of the 1σ intervals
    contain the truth, and the pulls have unit spread (Gaussian noise, χ² statistics)."""
    n = 400
    Y, S = _data(key, n=n)
    b = fit_profiles(R_GRID, Y, S, model=TOY, init=START, chunk_size=100)
    assert b.success.all()
    for k in TRUE:
        pull = (b.params[k] - TRUE[k]) / b.stderr[k]
        assert abs(np.mean(np.abs(pull) < 1) - 0.683) < 0.07, k
        assert 0.88 < np.std(pull) < 1.12, k
    assert 0.9 < np.median(b.reduced_chi2) < 1.1


def test_runaway_plateau_is_not_success(x64):
    """From a bad start LM can run to σa → huge, where the model is 0 at every
    r and the gradient vanishes: the solver says 'successful', but the
    Jacobian has dead columns, so the fit is flagged singular, not success."""
    r = jnp.asarray(R_GRID)
    y = TOY.fn({"sigma_a": 0.3, "sigma_s_prime": 2.5}, r)
    res = fit_profile(R_GRID, y, 0.01 * y, model=TOY, init={"sigma_a": 900.0, "sigma_s_prime": 1.0})
    assert res.singular and not res.success


def test_mask_equals_slice(x64, key):
    """mask=False points are ignored: same optimum and errors as slicing them off."""
    y, s = (np.asarray(a) for a in _data(key))
    keep = R_GRID > 2.0
    a = fit_profile(R_GRID, y, s, model=TOY, init=START, mask=keep)
    b = fit_profile(R_GRID[keep], y[keep], s[keep], model=TOY, init=START)
    assert a.dof == b.dof
    np.testing.assert_allclose(a.params["sigma_a"], b.params["sigma_a"], rtol=1e-7)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-5)
