"""Dipole round trips on the Jensen et al. 2001 measured materials.

Reference: the measured table (birefjax.materials.measured, Jensen 2001
Fig. 5) gives the truth; coverage of 1σ intervals is checked against the
Gaussian 68.3 % (binomial tolerance). Model: birefjax.scatter.dipole_profile.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.fit import fit_profile, fit_profiles, get_model, synthetic_profile
from birefjax.materials import measured
from birefjax.scatter import sigma_tr

MATERIALS = ("Skin1", "Marble", "Ketchup", "Wholemilk", "Potato", "Apple")


def _truths():
    rows = []
    for name in MATERIALS:
        m = measured(name)
        for c in range(3):
            rows.append((name, c, float(m.sigma_a[c]), float(m.sigma_s_prime[c]), float(m.eta)))
    return rows


def _grid(sa, ssp, n=32):
    """From 0.1 mean free path to 6 diffusion lengths (per material)."""
    lo = 0.1 / (sa + ssp)
    hi = 6.0 / float(sigma_tr(sa, ssp))
    return np.geomspace(lo, hi, n)


def test_closed_form_start_is_close():
    """The Jensen–Buhler inversion of a noise-free profile lands within a factor 2
    of the truth for every material channel (it is only a start)."""
    m = get_model("dipole")
    for _, _, sa, ssp, eta in _truths():
        r = jnp.asarray(_grid(sa, ssp))
        y = m.fn({"sigma_a": sa, "sigma_s_prime": ssp, "eta": eta}, r)
        g = m.initial(r, y, {"eta": jnp.asarray(eta, r.dtype)})
        assert 0.5 < float(g["sigma_a"]) / sa < 2.0
        assert 0.5 < float(g["sigma_s_prime"]) / ssp < 2.0


def test_measured_round_trip_coverage(key):
    """6 materials × RGB × 24 noise draws (2 % Gaussian): every fit succeeds and
    the 1σ intervals cover the truth 68.3 % ± 5 % of the time, for σa and σs′."""
    truths = _truths()
    n_draw = 24
    rows = [t for t in truths for _ in range(n_draw)]
    B = len(rows)
    R = np.stack([_grid(t[2], t[3]) for t in rows])
    sa = np.array([t[2] for t in rows])
    ssp = np.array([t[3] for t in rows])
    eta = np.array([t[4] for t in rows])
    dt = jnp.zeros(()).dtype
    keys = jax.random.split(key, B)
    gen = jax.vmap(lambda k, r, a, s, e: synthetic_profile(k, "dipole", {"sigma_a": a, "sigma_s_prime": s, "eta": e}, r, rel_sigma=0.02))
    Y, S = gen(keys, jnp.asarray(R, dt), jnp.asarray(sa, dt), jnp.asarray(ssp, dt), jnp.asarray(eta, dt))
    # one compile: the statistics are under test here, lane compaction in test_lanes.py
    res = fit_profiles(R, Y, S, fixed={"eta": jnp.asarray(eta, dt)}, chunk_size=144, linear_solver="cholesky",
                       compaction=None)
    assert res.success.all(), np.unique(res.result, return_counts=True)
    tol = 3 * np.sqrt(0.683 * 0.317 / B)
    for k, truth in (("sigma_a", sa), ("sigma_s_prime", ssp)):
        pull = (res.params[k] - truth) / res.stderr[k]
        assert abs(np.mean(np.abs(pull) < 1) - 0.683) < tol, (k, np.mean(np.abs(pull) < 1))
    assert 0.85 < np.median(res.reduced_chi2) < 1.15


def test_single_fit_public_signature(key):
    """fit_profile(r, R, sigma) with defaults (dipole, η = 1.3 default) recovers
    Skin1 red within 4σ; fixed={'eta': 1.3} gives the same result."""
    m = measured("Skin1")
    sa, ssp = float(m.sigma_a[0]), float(m.sigma_s_prime[0])
    r = jnp.asarray(_grid(sa, ssp))
    y, s = synthetic_profile(key, "dipole", {"sigma_a": sa, "sigma_s_prime": ssp, "eta": 1.3}, r, rel_sigma=0.02)
    a = fit_profile(r, y, s)
    b = fit_profile(r, y, s, model="dipole", free=("sigma_a", "sigma_s_prime"), fixed={"eta": 1.3})
    assert a.success and b.success
    assert set(a.params) == {"sigma_a", "sigma_s_prime", "eta"} and a.params["eta"] == 1.3
    assert abs(a.params["sigma_a"] - sa) < 4 * a.stderr["sigma_a"]
    assert abs(a.params["sigma_s_prime"] - ssp) < 4 * a.stderr["sigma_s_prime"]
    np.testing.assert_allclose(a.params["sigma_a"], b.params["sigma_a"], rtol=1e-6)
    assert isinstance(a.result, int) and a.covariance.shape == (2, 2)


@pytest.mark.slow
def test_fast_pass_matches_lm(key):
    """The Gauss–Newton fast pass with LM fallback gives the same optimum as LM
    alone (both converge to the χ² minimum)."""
    m = measured("Skin2")
    sa, ssp = float(m.sigma_a[1]), float(m.sigma_s_prime[1])
    r = jnp.asarray(_grid(sa, ssp))
    keys = jax.random.split(key, 16)
    Y, S = jax.vmap(lambda k: synthetic_profile(k, "dipole", {"sigma_a": sa, "sigma_s_prime": ssp, "eta": 1.3}, r, rel_sigma=0.02))(keys)
    a = fit_profiles(r, Y, S, fixed={"eta": 1.3}, chunk_size=16)
    b = fit_profiles(r, Y, S, fixed={"eta": 1.3}, chunk_size=16, fast_steps=3)
    assert a.success.all() and b.success.all()
    tol = 2e-3 if Y.dtype == jnp.float32 else 1e-6
    np.testing.assert_allclose(a.params["sigma_a"], b.params["sigma_a"], rtol=tol)
    np.testing.assert_allclose(a.params["sigma_s_prime"], b.params["sigma_s_prime"], rtol=tol)


@pytest.mark.slow
def test_birefringent_both_signs_of_delta_n(key):
    """Calcite-like boundary (n_o = 1.658, Δn = ±0.172, axis tilted 30° from the
    normal), Skin1 red coefficients: σa, σs′ recovered with 1σ coverage 68 % ± 12 %
    for each sign; the forward model is birefjax.scatter.birefringent_profile."""
    m = measured("Skin1")
    sa, ssp = float(m.sigma_a[0]), float(m.sigma_s_prime[0])
    r = jnp.asarray(_grid(sa, ssp))
    n_each = 48
    dn = np.repeat([0.172, -0.172], n_each)
    dt = r.dtype
    keys = jax.random.split(key, dn.size)
    fixed = {"n_o": 1.658, "axis_theta": np.deg2rad(30.0), "axis_phi": 0.0}
    gen = jax.vmap(lambda k, d: synthetic_profile(k, "birefringent_dipole", {"sigma_a": sa, "sigma_s_prime": ssp, "delta_n": d, **fixed}, r, rel_sigma=0.02))
    Y, S = gen(keys, jnp.asarray(dn, dt))
    assert not np.allclose(np.asarray(Y[0] / S[0]), np.asarray(Y[n_each] / S[n_each]))  # the two signs differ
    res = fit_profiles(r, Y, S, model="birefringent_dipole", fixed={**fixed, "delta_n": jnp.asarray(dn, dt)}, chunk_size=dn.size)
    assert res.success.all()
    tol = 3 * np.sqrt(0.683 * 0.317 / n_each)
    for sign in (slice(0, n_each), slice(n_each, None)):
        for k, truth in (("sigma_a", sa), ("sigma_s_prime", ssp)):
            pull = (res.params[k][sign] - truth) / res.stderr[k][sign]
            assert abs(np.mean(np.abs(pull) < 1) - 0.683) < tol, (k, sign)
