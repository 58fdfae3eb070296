"""Beam-spot fits of Δn and the optic axis (birefjax.fit.beam_spot).

Fast tests: exact symmetries of the forward model (axis line c ≡ −c, mirror
planes, the isotropic limit against the renderer's isotropic path),
gradients through ``beam_spot_maps`` against central differences (x64) and
finite at the extremes, helpers and input errors. The round trip + coverage
over Poisson draws needs one fit compile (~45-60 s alone on the loaded
2-core machine: the exact o/e Fresnel split dominates the program), so it is
marked slow.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.fit import ForwardModel
from birefjax.fit.beam_spot import (
    beam_spot_model,
    fit_beam_spot,
    identifiability,
    medium_params,
    optic_axis_from_angles,
    synthetic_beam_spot,
    wrap_axis_angles,
)
from birefjax.materials import birefringence, seed_table2_medium
from birefjax.render import RenderSettings

from ..helpers import fd_grad

ST = RenderSettings(samples_per_ray=8)


def _grid(n, h):
    e = np.linspace(-h, h, n + 1)
    return 0.5 * (e[1:] + e[:-1])


def _seed(theta_deg=60.0, phi_deg=0.0, incidence_deg=45.0):
    ax = tuple(np.asarray(optic_axis_from_angles(math.radians(theta_deg), math.radians(phi_deg))).tolist())
    return medium_params(seed_table2_medium(ax), incidence=math.radians(incidence_deg))


def _calcite(**kw):
    """Calcite at 589.3 nm (Ghosh 1999 Sellmeier via birefjax.materials): Δn ≈ −0.172."""
    n_o, dn = birefringence("calcite", 589.3)
    return dict(_seed(**kw), n_o=float(n_o), delta_n=float(dn))


@functools.lru_cache(maxsize=4)
def _jitted(settings=ST):
    """The model with its fn jitted (one compile per settings and grid shape, shared by the tests)."""
    m = beam_spot_model(settings)
    return ForwardModel(jax.jit(m.fn), m.names, m.defaults, name=m.name)


def _map_fn(settings=ST, n=12, h=3.0):
    m = _jitted(settings)
    c = jnp.asarray(_grid(n, h))
    return lambda p: np.asarray(m.fn({k: jnp.asarray(v, c.dtype) for k, v in p.items()}, (c, c)), np.float64).reshape(n, n)


def test_axis_symmetries():
    """Exact invariances (no reference code needed): the optic axis is a line,
    so (θ, φ) and (π − θ, φ + π) give the same map; the plane of incidence
    (x–z) is a mirror plane, so φ → −φ mirrors the map in y; at normal
    incidence θ → −θ mirrors it in x. Both signs of Δn."""
    f = _map_fn()
    for p in (_seed(50.0, 30.0), _calcite(theta_deg=50.0, phi_deg=30.0)):
        a = f(p)
        scale = a.max()
        b = f(dict(p, axis_theta=math.pi - p["axis_theta"], axis_phi=p["axis_phi"] + math.pi))
        np.testing.assert_allclose(b, a, atol=2e-5 * scale)
        m = f(dict(p, axis_phi=-p["axis_phi"]))
        np.testing.assert_allclose(m, a[::-1, :], atol=2e-5 * scale)
        # the axis matters (otherwise the checks above are empty)
        assert np.abs(f(dict(p, axis_theta=0.3)) - a).max() > 1e-4 * scale
        p0 = dict(p, incidence=0.0, axis_phi=0.0)
        n0 = f(p0)
        np.testing.assert_allclose(f(dict(p0, axis_theta=-p0["axis_theta"])), n0[:, ::-1], atol=2e-5 * n0.max())


def test_isotropic_limit_matches_isotropic_path():
    """Δn = 0: the birefringent map (o and e single scattering + two dipoles)
    equals the renderer's isotropic path (``single_e=False``: one o-ray with
    T = 1 − R of the isotropic interface), for any axis, and is finite."""
    f = _map_fn()
    g = _map_fn(ST.replace(single_e=False))
    p = dict(_seed(40.0, 20.0), delta_n=0.0)
    iso = g(p)
    for th in (0.0, 0.7, math.pi / 2):
        a = f(dict(p, axis_theta=th))
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, iso, rtol=2e-4, atol=1e-6 * iso.max())


@pytest.mark.slow  # 28 s in CI: central differences of the whole spot fit's model
def test_gradients_match_fd_and_are_finite(x64):
    """d/d(Δn, θ, φ) of a weighted sum of the map through ``beam_spot_maps``
    (reverse mode) agrees with central differences for the seed material and
    calcite, and stays finite at the extremes (axis along the normal, axis in
    the surface, Δn = 0, normal incidence). One compile, vmapped over the
    points. Forward mode (what LM uses) is exercised by the slow fit test."""
    m = beam_spot_model(ST)
    c = jnp.asarray(_grid(8, 3.0))
    w = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, 64))

    def scalar(q, base):
        p = dict(base, delta_n=q[0], axis_theta=q[1], axis_phi=q[2])
        return jnp.sum(w * m.fn(p, (c, c)))

    grad = jax.jit(jax.vmap(jax.grad(scalar)))
    qs, bases = [], []
    for truth in (_seed(50.0, 25.0), _calcite(theta_deg=50.0, phi_deg=25.0)):
        q = [truth["delta_n"], truth["axis_theta"], truth["axis_phi"]]
        for dn, th, inc in ((q[0], q[1], truth["incidence"]), (q[0], 0.0, truth["incidence"]),
                            (q[0], math.pi / 2, truth["incidence"]), (0.0, q[1], truth["incidence"]), (q[0], q[1], 0.0)):
            qs.append([dn, th, q[2]])
            bases.append(dict(truth, incidence=inc))
    base = {k: jnp.asarray([b[k] for b in bases], jnp.float64) for k in bases[0]}
    g = np.asarray(grad(jnp.asarray(qs, jnp.float64), base))
    assert np.all(np.isfinite(g)), g
    for i in (0, 5):  # generic point of each material
        b = {k: jnp.asarray(v, jnp.float64) for k, v in bases[i].items()}
        g_fd = fd_grad(lambda qq, b=b: scalar(qq, b), np.asarray(qs[i]))
        np.testing.assert_allclose(g[i], g_fd, rtol=1e-5, atol=1e-9 * np.abs(g_fd).max())
        assert abs(g[i][0]) > 0 and abs(g[i][1]) > 0


def test_poisson_map_sigma(key):
    """Poisson maps: σ = √k/(A N) matches the model's √(f/(A N)) (counting
    statistics) and the map averages to the model (4 standard errors)."""
    c = _grid(12, 3.0)
    p = _seed()
    f = _map_fn()(p)
    A = (c[1] - c[0]) ** 2
    const = ForwardModel(lambda q, x: jnp.asarray(f.ravel(), x[0].dtype), tuple(p))  # the noise model alone
    draw = lambda k: synthetic_beam_spot(k, p, c, c, photons=1e6, model=const)
    y, s = (np.asarray(a, np.float64) for a in jax.vmap(draw)(jax.random.split(key, 64)))
    np.testing.assert_allclose(s.mean(0), np.sqrt(f / (A * 1e6)), rtol=0.05)
    assert np.all(np.abs(y.mean(0) - f) < 4 * y.std(0, ddof=1) / 8 + 1e-12)


def test_helpers_and_errors():
    """Angle wrapping (θ modulo π, or c ≡ −c with φ), medium_params round trip,
    input errors before any compile."""
    assert wrap_axis_angles(math.radians(150)) == pytest.approx(math.radians(-30))
    assert wrap_axis_angles(-math.pi / 2) == pytest.approx(math.pi / 2)
    t, p = wrap_axis_angles(math.radians(120), math.radians(10))
    assert (math.degrees(t), math.degrees(p)) == pytest.approx((60.0, -170.0))
    t, p = wrap_axis_angles(math.radians(-40), 0.0)
    assert (math.degrees(t), math.degrees(p)) == pytest.approx((40.0, 180.0))
    q = _seed(35.0, -20.0)
    assert (math.degrees(q["axis_theta"]), math.degrees(q["axis_phi"])) == pytest.approx((35.0, -20.0), abs=1e-4)
    assert q["delta_n"] == pytest.approx(0.03, abs=1e-6) and q["sigma_s_prime"] == pytest.approx(0.7, rel=1e-6)
    c = _grid(6, 2.0)
    with pytest.raises(InputError, match="does not match"):
        fit_beam_spot(np.ones((5, 6)), c, c, incidence_deg=45, fixed=q, init={"delta_n": 0.02, "axis_theta": 0.5})
    with pytest.raises(InputError, match="init must give"):
        fit_beam_spot(np.ones((6, 6)), c, c, incidence_deg=45, fixed=q)
    with pytest.raises(InputError, match="unknown map term"):
        beam_spot_model(ST, term="halo")
    with pytest.raises(InputError, match="unknown noise"):
        synthetic_beam_spot(jax.random.key(0), q, c, c, noise="laplace")


@pytest.mark.slow
def test_round_trip_and_coverage_both_signs(key):
    """Round trip for calcite (Δn < 0) and the seed material (Δn = +0.03):
    noise-free maps give back Δn and the tilt to ≪ 1σ of the Poisson errors
    (N = 1e8 incident photons); over 20 Poisson draws per material the 1σ
    intervals of Δn and θ hold the truth in about 68 % of the fits (40 draws
    per parameter pooled: binomial 3σ band [19, 36]) and the pulls have sd
    in [0.6, 1.5]. Every draw (two tilt starts each) reuses the single compile. A start on the wrong
    tilt branch is caught by the multi-start (Press et al., NR §15.6: the
    linearised 1σ interval is a 68 % interval for a locally linear model)."""
    st = RenderSettings(samples_per_ray=16)
    c = _grid(24, 4.0)
    cover = {"delta_n": [], "axis_theta": []}
    pulls = {"delta_n": [], "axis_theta": []}
    for truth in (_seed(), _calcite()):
        init = {"delta_n": 0.6 * truth["delta_n"], "axis_theta": math.radians(75.0)}
        f, s = synthetic_beam_spot(key, truth, c, c, noise="none", rel_sigma=0.0, model=beam_spot_model(st, supersample=2))
        _, s = synthetic_beam_spot(key, truth, c, c, photons=1e8, model=beam_spot_model(st, supersample=2))
        r = fit_beam_spot(f, c, c, s, incidence_deg=45.0, fixed=truth, init=init, settings=st, supersample=2,
                          n_tilt_starts=1, flip_delta_n=False)
        assert r.success, r
        for k in cover:
            assert abs(r.params[k] - truth[k]) < 0.1 * r.stderr[k], (k, r)
        # a start on the wrong branch: the multi-start still returns the truth
        rb = fit_beam_spot(f, c, c, s, incidence_deg=45.0, fixed=truth, settings=st, supersample=2,
                           init={"delta_n": 0.5 * truth["delta_n"], "axis_theta": math.radians(30.0)})
        assert rb.success and abs(rb.params["axis_theta"] - truth["axis_theta"]) < 0.1 * rb.stderr["axis_theta"]
        assert len(rb.minima) >= 1 and not rb.ambiguous
        for k in jax.random.split(jax.random.fold_in(key, int(truth["delta_n"] > 0)), 20):
            y, s = synthetic_beam_spot(k, truth, c, c, photons=1e8, model=beam_spot_model(st, supersample=2))
            # two tilt starts (75° and −15°): a single local fit of the seed can land on
            # the near-degenerate branch θ ≈ −11° (papers/fitting.md, beam-spot section)
            r = fit_beam_spot(y, c, c, s, incidence_deg=45.0, fixed=truth, init=init, settings=st, supersample=2,
                              n_tilt_starts=2, flip_delta_n=False)
            assert r.success, r
            for q in cover:
                z = (r.params[q] - truth[q]) / r.stderr[q]
                pulls[q].append(z)
                cover[q].append(abs(z) <= 1)
    for q in cover:
        n_in = int(np.sum(cover[q]))
        assert 19 <= n_in <= 36, (q, n_in, pulls[q])
        assert 0.6 < np.std(pulls[q]) < 1.5, (q, pulls[q])


def test_identifiability_flags():
    """The warnings name what the map cannot pin down (constructed results)."""
    from birefjax.fit.solve import FitResult

    def res(params, stderr, corr, dtype=np.float64):
        return FitResult(params=params, stderr=stderr, covariance=np.eye(2), correlation=np.asarray(corr), free=("delta_n", "axis_theta"),
                         chi2=1.0, dof=1, reduced_chi2=1.0, success=True, converged=True, result=0, message="successful",
                         at_bound={}, stopped_at_bound=False, singular=False, steps=1, time_s=0.0, weights="sigma",
                         model_values=np.zeros(1, dtype), start={})

    ok = res({"delta_n": 0.03, "axis_theta": 1.0}, {"delta_n": 0.001, "axis_theta": 0.02}, [[1, 0.3], [0.3, 1]])
    assert identifiability(ok) == []
    w = identifiability(res({"delta_n": 0.001, "axis_theta": 0.01}, {"delta_n": 0.002, "axis_theta": 0.1}, [[1, 0.99], [0.99, 1]]))
    text = " ".join(w)
    assert "nearly undetermined" not in text  # ρ = 0.99 for two parameters: cond ≈ 200
    bad = identifiability(res({"delta_n": 0.03, "axis_theta": 1.0}, {"delta_n": 0.001, "axis_theta": 0.02},
                              [[1, 0.99999], [0.99999, 1]], np.float32))
    assert any("nearly undetermined" in b for b in bad) and any("not resolved" in b for b in bad)
    assert "strongly correlated" in text and "within 2 sigma of 0: the optic axis" in text and "tilt sign" in text
