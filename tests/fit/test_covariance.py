"""The covariance does not depend on float32 round-off (issue 29, item 1).

Reference: for a nearly linear least-squares problem the standard error of a
parameter equals the spread of its fitted value over noise draws (Press et
al., Numerical Recipes §15.6). Parameters on very different scales (σs′ = 1e5
against σa = 0.5 here; σa = 100 against σs′ = 0.001 in the issue) made the
float32 normal matrix JᵀJ lose its small direction: σ 10⁹× too small and a
correlation of −1.003. The SVD of the column-scaled Jacobian does not.
"""

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.fit import fit_profile, fit_profiles
from birefjax.fit.solve import covariance_from_jacobian

from ._models import TOY

R_GRID = np.linspace(0.1, 10.0, 40)
TRUTH = {"sigma_a": 0.5, "sigma_s_prime": 1e5}  # column norms ~1e6 apart: JᵀJ spans > 1/eps(float32)


def _float32():
    jax.config.update("jax_enable_x64", False)  # restored after the test (conftest)


def _draws(n, rel=0.01, seed=3):
    y0 = TRUTH["sigma_s_prime"] * np.exp(-TRUTH["sigma_a"] * R_GRID) / (1 + R_GRID) ** 2
    s = rel * y0
    rng = np.random.default_rng(seed)
    return (y0 + s * rng.standard_normal((n, y0.size))).astype(np.float32), s.astype(np.float32)


def test_float32_stderr_matches_the_spread_over_noise_draws():
    _float32()
    Y, s = _draws(64)
    res = fit_profiles(R_GRID.astype(np.float32), Y, s, model=TOY, init={"sigma_a": 1.0, "sigma_s_prime": 5e4})
    ok = res.success
    assert ok.mean() > 0.9
    corr = res.correlation()
    assert np.all(np.abs(corr) <= 1.0)
    for name in TRUTH:
        spread = np.std(res.params[name][ok], ddof=1)
        sd = np.median(res.stderr[name][ok])
        assert 0.7 < sd / spread < 1.4, (name, sd, spread)
    one = fit_profile(R_GRID.astype(np.float32), Y[0], s, model=TOY, init={"sigma_a": 1.0, "sigma_s_prime": 5e4})
    assert one.success and np.all(np.abs(one.correlation) <= 1.0)
    np.testing.assert_allclose(one.stderr["sigma_a"], np.median(res.stderr["sigma_a"][ok]), rtol=0.2)
    assert 0 < one.correlation[0, 1] < 1  # the two parameters' errors are positively correlated here


def test_covariance_is_scale_free_and_flags_rank_deficiency():
    _float32()
    rng = np.random.default_rng(0)
    Jn = rng.standard_normal((30, 2)).astype(np.float32)
    scales = np.array([1e-4, 1e4], np.float32)
    cov, cond = covariance_from_jacobian(jnp.asarray(Jn * scales))
    ref = np.linalg.inv(Jn.astype(np.float64).T @ Jn) / np.outer(scales, scales)
    np.testing.assert_allclose(np.asarray(cov, np.float64), ref, rtol=1e-4)
    assert float(cond) < 10
    # two proportional columns: rank 1 → a huge condition number (the fit's `singular` flag)
    dup = np.stack([Jn[:, 0], 3 * Jn[:, 0]], axis=1)
    cov, cond = covariance_from_jacobian(jnp.asarray(dup))
    assert np.all(np.isfinite(np.asarray(cov))) and float(cond) > 1 / np.sqrt(np.finfo(np.float32).eps)
    # a column of zeros (a parameter without influence): infinite condition number
    _, cond = covariance_from_jacobian(jnp.asarray(np.stack([Jn[:, 0], 0 * Jn[:, 0]], axis=1)))
    assert not np.isfinite(float(cond))
