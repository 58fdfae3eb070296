"""fit_image's host loop (``loop="host"``, :mod:`birefjax.fit.hostloop`):
Levenberg–Marquardt steps in numpy over the model and its Jacobian compiled
as two programs, against the one-program optimistix solve (``loop="device"``).

Reference for the cheap cases: the one-program solve on the same data (the
project's established path; both minimise the same χ², so they must land on
the same minimum, with the same (JᵀJ)⁻¹ covariance at it), and the
parameters that made the synthetic data (a closed-form stand-in model:
Beer–Lambert attenuation times an albedo factor, as in test_fit_image.py).
The slow case fits the renderer's own image of a 16² sphere both ways.
"""

from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from tests.fit import test_fit_image as _base

pytestmark = pytest.mark.precision_pinned

ROOT = Path(__file__).resolve().parents[2]


_Slab = _base._Slab  # the closed-form stand-in model: I_c = e^{−σa_c L} σs′_c L/(1 + σs′_c L)
x64_on = _base.x64_on  # the x64 fixture


def _case(nch=1, seed=0, rel=0.002):
    from birefjax.medium import Medium

    L = jnp.asarray(np.linspace(0.05, 20.0, 12 * 10).reshape(12, 10))
    sa = np.array([0.05, 0.08, 0.12][:nch])
    ssp = np.array([1.0, 0.8, 0.6][:nch])
    truth = Medium(jnp.asarray(sa), jnp.asarray(ssp))
    img = np.asarray(_Slab(L).render(truth))
    sig = rel * np.abs(img)
    data = img + sig * np.random.default_rng(seed).standard_normal(img.shape)
    start = eqx.tree_at(lambda m: (m.sigma_a, m.sigma_s), truth, (truth.sigma_a * 1.4, truth.sigma_s * 0.6))
    return _Slab(L), start, data, sig, sa, ssp


def test_host_loop_matches_the_device_solve(x64_on):
    """From a start 40 % off, with an exposure freed (log transform), a
    bound on σs′ (tanh transform) and a model with a variance (the
    two-solve path): the host loop lands on the one-program solve's minimum
    (parameters to 1e-6 relative, χ² to 1e-8) with the same covariance
    (1e-4 relative: J at two points that agree to 1e-6), success and
    adequacy; the result says which loop ran and how often each program
    ran; a second fit of new data with the same model compiles nothing."""
    from birefjax.fit import fit_image
    from birefjax.fit.image import fit_image_compiles

    class _Noisy(_Slab):
        def variance(self, medium):
            return (0.001 * self.render(medium)) ** 2

    fw, start, data, sig, _, _ = _case(1, seed=3)
    kw = dict(settings=None, forward=_Noisy(fw.L), free=("sigma_a", "sigma_s_prime", "exposure"), init={"exposure": 2.0},
              bounds={"sigma_s_prime": (0.1, 5.0)})
    d = fit_image(start, 3.0 * data, 3.0 * sig, loop="device", **kw)
    h = fit_image(start, 3.0 * data, 3.0 * sig, loop="host", **kw)
    assert d.loop == "device" and h.loop == "host" and h.jacobian_runs >= 2 and h.model_runs >= 1
    assert h.model_variance and d.model_variance and h.success and d.success and h.adequate is True, (h, d)
    for k in d.free:
        assert h.params[k] == pytest.approx(d.params[k], rel=1e-6)
    assert h.params["exposure"] == pytest.approx(3.0, rel=0.05)
    assert h.chi2 == pytest.approx(d.chi2, rel=1e-8)
    np.testing.assert_allclose(h.covariance, d.covariance, rtol=1e-4, atol=1e-12 * np.abs(d.covariance).max())
    n = fit_image_compiles()
    h2 = fit_image(start, data[::-1, ::-1] * 3.0, sig[::-1, ::-1] * 3.0, loop="host", **dict(kw, forward=_Noisy(fw.L[::-1, ::-1] + 0.0)))
    assert fit_image_compiles() == n and h2.compile_s == 0.0 and h2.success


def test_host_loop_rgb_round_trip(x64_on):
    """RGB, 6 free parameters, start 40 % off (σa × 1.4, σs′ × 0.6): the
    host loop recovers the material that made the data within 5 %, adequate."""
    from birefjax.fit import fit_image

    fw, start, data, sig, sa, ssp = _case(3)
    h = fit_image(start, data, sig, settings=None, forward=fw, loop="host")
    assert h.success and h.adequate is True, h
    np.testing.assert_allclose(h.channel_values("sigma_a"), sa, rtol=0.05)
    np.testing.assert_allclose(h.channel_values("sigma_s_prime"), ssp, rtol=0.05)


def test_host_loop_refuses_other_solvers(x64_on):
    from birefjax.errors import InputError
    from birefjax.fit import fit_image

    fw, start, data, sig, _, _ = _case(1)
    with pytest.raises(InputError, match="solver"):
        fit_image(start, data, sig, settings=None, forward=fw, loop="host", solver="bfgs")
    with pytest.raises(InputError, match="loop"):
        fit_image(start, data, sig, settings=None, forward=fw, loop="gpu")


@pytest.mark.slow
def test_host_loop_renderer_sphere(x64_on):
    """The renderer's own 16² sphere image (1 % noise), start 40 % off: the
    host loop and the one-program solve agree (parameters 1e-5, covariance
    1e-3 relative), both within 2 % of the rendering material."""
    from birefjax.fit import fit_image
    from birefjax.render import render_image
    from birefjax.scene import build_scene, load_scene_config, render_settings

    cfg = load_scene_config(ROOT / "configs" / "fit_image.toml", {"camera.width": 16, "camera.height": 16,
                                                                   "scene.sphere_subdivisions": 2})
    scene, _ = build_scene(cfg)
    st = render_settings(cfg.render, cfg.medium.delta_n)
    img = np.asarray(render_image(scene, st)["total"], np.float64)
    sig = 0.01 * np.abs(img) + 1e-12
    data = img + sig * np.random.default_rng(0).standard_normal(img.shape)
    init = {"sigma_a": 0.07, "sigma_s_prime": 1.4}
    d = fit_image(scene, data, sig, settings=st, init=init, loop="device")
    h = fit_image(scene, data, sig, settings=st, init=init, loop="host")
    assert h.success and d.success and h.adequate and d.adequate
    for k, v in {"sigma_a": 0.05, "sigma_s_prime": 1.0}.items():
        assert h.params[k] == pytest.approx(d.params[k], rel=1e-5)
        assert h.params[k] == pytest.approx(v, rel=0.02)
    np.testing.assert_allclose(h.covariance, d.covariance, rtol=1e-3)


def test_sigma_scaled_to_the_model_removes_the_low_count_bias(x64_on):
    """Poisson counts of mean ≈ 4–40 per pixel (the stand-in model × 40),
    σ = √counts from the data (Neyman's χ²): the fit is pulled low — its
    total falls short of the data's by ≈ the pixel count (the known bias of
    Neyman's χ², −1 per pixel; Baker & Cousins, NIM 221, 437 (1984)).
    ``sigma_scaling="model"`` (σ² ∝ the model, held fixed, re-solved: the
    fixed point of iteratively reweighted least squares is the Poisson
    maximum likelihood, whose fitted total equals the data's for a free
    scale) brings the total within 0.5 %."""
    from birefjax.fit import fit_image

    _, start, _, _, _, _ = _case(1)
    L = jnp.asarray(np.linspace(0.05, 20.0, 40 * 30).reshape(40, 30))
    fw = _Slab(L)
    from birefjax.medium import Medium

    truth = Medium(jnp.asarray([0.05]), jnp.asarray([1.0]))
    lam = 40.0 * np.asarray(fw.render(truth))
    counts = np.random.default_rng(1).poisson(lam).astype(np.float64)
    ok = counts > 0
    sig = np.sqrt(np.where(ok, counts, 1.0))
    kw = dict(settings=None, forward=fw, free=("sigma_a", "sigma_s_prime", "exposure"), init={"exposure": 30.0}, mask=ok)
    neyman = fit_image(start, counts, sig, loop="host", **kw)
    irls = fit_image(start, counts, sig, loop="host", sigma_scaling="model", sigma_iterations=3, **kw)
    tot = lambda r: float(np.sum(r.model_images[0][ok]) / np.sum(counts[ok]))  # noqa: E731
    assert neyman.success and irls.success and irls.sigma_scaling == "model"
    assert tot(neyman) < 1 - 0.5 * ok.sum() / counts[ok].sum()  # pulled low by about one count per pixel
    assert abs(tot(irls) - 1) < 5e-3
    with pytest.raises(Exception, match="sigma_scaling"):
        fit_image(start, counts, None, sigma_scaling="model", **kw)
