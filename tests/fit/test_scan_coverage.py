"""birefjax.fit.scan (χ² grid, least-squares scale) and birefjax.fit.coverage,
each against an independent computation: numpy brute force, hand-worked
numbers, and the closed-form weighted least squares of a linear amplitude."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.fit import (
    ForwardModel,
    beam_spot_coverage,
    chi2_grid,
    interval_coverage,
    least_squares_scale,
)


def _line(p, x):
    return p["a"] * x + p["b"] * x**2


LINE = ForwardModel(_line, ("a", "b"), name="line")


def test_chi2_grid_matches_a_numpy_double_loop():
    x = jnp.linspace(0.0, 2.0, 7)
    y = 1.5 * x + 0.25 * x**2 + 0.01 * jnp.sin(9 * x)
    w = 1.0 / (0.1 + 0.05 * x)
    a_vals, b_vals = np.linspace(1.0, 2.0, 5), np.linspace(0.0, 0.5, 3)
    got = chi2_grid(LINE, {"a": 0.0, "b": 0.0}, x, y, w, a=a_vals, b=b_vals)
    xn, yn, wn = (np.asarray(v, np.float64) for v in (x, y, w))
    want = np.array([[np.sum(((a * xn + b * xn**2 - yn) * wn) ** 2) for b in b_vals] for a in a_vals])
    assert got.shape == (5, 3)
    np.testing.assert_allclose(got, want, rtol=2e-5 if x.dtype == jnp.float32 else 1e-12)
    one = chi2_grid(LINE, {"a": 0.0, "b": 0.25}, x, y, w, a=a_vals)  # one axis, b held
    np.testing.assert_allclose(one, [np.sum(((a * xn + 0.25 * xn**2 - yn) * wn) ** 2) for a in a_vals], rtol=2e-5)


def test_least_squares_scale_hand_worked():
    # y = 2 f exactly → a = 2
    assert least_squares_scale([2.0, 4.0, 6.0], [1.0, 2.0, 3.0]) == pytest.approx(2.0)
    # weights 1/σ² = (1, 1/4): a = (1·1·1 + 3·1·0.25) / (1 + 0.25) = 1.75/1.25 = 1.4
    assert least_squares_scale([1.0, 3.0], [1.0, 1.0], sigma=[1.0, 2.0]) == pytest.approx(1.4)
    # a masked point takes no part, even a NaN one: a = 5/1 = 5
    assert least_squares_scale([5.0, np.nan], [1.0, 1.0], usable=[True, False]) == pytest.approx(5.0)


def test_interval_coverage_hand_worked():
    # z = (0, 0.5, 2): two of three within 1σ; mean 2.5/3; sd with ddof 1
    c = interval_coverage([1.0, 1.5, 3.0], [1.0, 1.0, 1.0], 1.0)
    assert c["within_1sigma"] == pytest.approx(2 / 3)
    assert c["pull_mean"] == pytest.approx(2.5 / 3)
    assert c["pull_sd"] == pytest.approx(np.sqrt(((0 - 2.5 / 3) ** 2 + (0.5 - 2.5 / 3) ** 2 + (2 - 2.5 / 3) ** 2) / 2))
    assert c["mean_stderr"] == 1.0 and c["sd_of_estimates"] == pytest.approx(np.std([1.0, 1.5, 3.0], ddof=1))
    assert np.isnan(interval_coverage([1.0], [1.0], 1.0)["pull_sd"])


def _spot(p, x):
    xs, ys = x
    r2 = xs[None, :] ** 2 + ys[:, None] ** 2
    return jnp.ravel(p["power"] * jnp.exp(-r2 / 2.0))


SPOT = ForwardModel(_spot, ("power",), name="gauss_spot")


def test_beam_spot_coverage_matches_closed_form_least_squares():
    """A map linear in its one parameter: each lane's fit is the weighted
    least-squares amplitude â = Σ w² y f / Σ w² f², σ̂ = (Σ w² f²)^(-1/2)
    (w = 1/σ of that draw), computed here in numpy from the same draws."""
    from birefjax.fit.beam_spot import synthetic_beam_spot

    xs = jnp.linspace(-2.0, 2.0, 6)
    truth = {"power": 1.0}
    key = jax.random.key(3)
    draws = 12
    noise = {"noise": "poisson", "photons": 2e4}
    got = beam_spot_coverage(key, SPOT, truth, xs, xs, draws=draws, free=("power",), init={"power": 0.8}, chunk_size=draws,
                             **noise)
    assert got["draws"] == draws and got["n_ok"] + got["n_stuck"] <= draws
    Y, S = jax.vmap(lambda k: synthetic_beam_spot(k, truth, xs, xs, model=SPOT, **noise))(jax.random.split(key, draws))
    Y, S = (np.asarray(v, np.float64).reshape(draws, -1) for v in (Y, S))
    f = np.asarray(_spot(truth, (xs, xs)), np.float64)
    w2 = 1.0 / S**2
    est = np.sum(w2 * Y * f, axis=1) / np.sum(w2 * f * f, axis=1)
    err = 1.0 / np.sqrt(np.sum(w2 * f * f, axis=1))
    want = interval_coverage(est, err, 1.0)
    assert got["n_ok"] == draws
    tol = 1e-3 if xs.dtype == jnp.float32 else 1e-6
    assert got["within_1sigma"]["power"] == want["within_1sigma"]
    for stat in ("pull_mean", "pull_sd", "mean_stderr", "sd_of_estimates"):
        assert got[stat]["power"] == pytest.approx(want[stat], rel=tol, abs=tol), stat
