"""birefjax.fit.fit_image: the material from camera images of a known object.

The renderer's cases use a 10 mm sphere (grey medium: σa = 0.05, σs′ = 1.0
mm⁻¹, η = 1.4, Δn = 0) built through the path an outside user takes,
``load_scene_config`` → ``build_scene`` → ``render_image`` → ``fit_image``,
at 16² px (3 channels) in float64. Their reference is the set of parameters
that rendered the synthetic image: a consistency test of the fit (the
forward model is the one that made the data), not of the physics; the slow
coverage test checks that the reported σ is the scatter over noise draws.
The :class:`ImageModel` protocol is tested with a closed-form stand-in
model (no renderer): Beer–Lambert attenuation times an albedo factor.
"""

import contextlib
import io
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError

pytestmark = pytest.mark.precision_pinned

ROOT = Path(__file__).resolve().parents[2]
TRUTH = {"sigma_a": 0.05, "sigma_s_prime": 1.0}
N = 16


@pytest.fixture(scope="module")
def sphere():
    """(scene, settings, clean image, σ) of the 16² sphere, float64."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        from birefjax.render import render_image
        from birefjax.scene import build_scene, load_scene_config, render_settings

        cfg = load_scene_config(ROOT / "configs" / "fit_image.toml",
                                {"camera.width": N, "camera.height": N, "scene.sphere_subdivisions": 2})
        scene, _ = build_scene(cfg)
        st = render_settings(cfg.render, cfg.medium.delta_n)
        img = np.asarray(render_image(scene, st)["total"], np.float64)
        yield scene, st, img, 0.01 * np.abs(img)
    finally:
        jax.config.update("jax_enable_x64", old)


@pytest.fixture
def x64_on():
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


def _noisy(img, sig, seed):
    return img + sig * np.random.default_rng(seed).standard_normal(img.shape)


def test_round_trip_and_no_recompile(sphere, x64_on):
    """1 % Gaussian noise, start 40 % off: σa and σs′ within 2 % of the
    parameters that rendered the image, adequate, the FitResult contract;
    a second image of the same scene (new noise, new start) reuses the one
    compiled solve (no compile between steps or images)."""
    from birefjax.cache import compile_cache_info
    from birefjax.fit import FitResult, fit_image
    from birefjax.fit.image import fit_image_compiles

    scene, st, img, sig = sphere
    r = fit_image(scene, _noisy(img, sig, 0), sig, settings=st, init={k: 1.4 * v for k, v in TRUTH.items()})
    assert isinstance(r, FitResult) and r.success and r.adequate is True, r
    for k, v in TRUTH.items():
        assert r.params[k] == pytest.approx(v, rel=0.02)
        assert 0 < r.stderr[k] < 0.02 * v
    assert r.free == ("sigma_a", "sigma_s_prime") and r.covariance.shape == (2, 2)
    assert abs(r.correlation[0, 1]) < 1 and r.correlation[0, 0] == pytest.approx(1.0)
    assert r.dof == int(r.masks[0].sum()) - 2 and r.model_images[0].shape == img.shape
    assert r.summary()["adequate"] is True and isinstance(r.warnings, list)
    n_compiles, misses = fit_image_compiles(), compile_cache_info()["misses"]
    r2 = fit_image(scene, _noisy(img, sig, 1), sig, settings=st, init={k: 0.6 * v for k, v in TRUTH.items()})
    assert fit_image_compiles() == n_compiles and compile_cache_info()["misses"] == misses and r2.compile_s == 0.0
    assert r2.success and all(r2.params[k] == pytest.approx(v, rel=0.02) for k, v in TRUTH.items())


@pytest.mark.slow
def test_two_views_in_one_fit(sphere, x64_on):
    """Two lights on the same sphere (one medium): one fit of both images
    recovers the truth, with the degrees of freedom of both (slow: a second
    renderer program; the views' bookkeeping runs by default with the
    stand-in model, test_protocol_views_exposure_and_detector_noise)."""
    from birefjax.fit import fit_image
    from birefjax.geometry import DirectionalLight
    from birefjax.render import render_image

    scene, st, img, sig = sphere
    scene2 = eqx.tree_at(lambda s: s.light, scene, DirectionalLight(jnp.asarray([-0.6, -0.5, 0.6]), scene.light.irradiance))
    img2 = np.asarray(render_image(scene2, st)["total"], np.float64)
    sig2 = 0.01 * np.abs(img2)
    views = [(scene, _noisy(img, sig, 2), sig), (scene2, _noisy(img2, sig2, 3), sig2)]
    r = fit_image(views, None, settings=st, init={k: 1.4 * v for k, v in TRUTH.items()})
    assert r.success and r.adequate and len(r.model_images) == 2
    assert r.dof == int(r.masks[0].sum() + r.masks[1].sum()) - 2
    for k, v in TRUTH.items():
        assert r.params[k] == pytest.approx(v, rel=0.02)


class _Slab(eqx.Module):
    """A closed-form :class:`ImageModel`: I_c = e^{−σa_c L} σs′_c L/(1 + σs′_c L)
    over a map of path lengths L (mm), per channel of the medium (absorption
    sets the decay in L, scattering the rise: both shapes, so an exposure
    factor is separate)."""

    L: jax.Array

    def render(self, medium):
        ssp = medium.sigma_s * (1 - medium.g)
        L = self.L[..., None]
        return jnp.exp(-medium.sigma_a * L) * ssp * L / (1 + ssp * L)


def _slab_case(nch=1, seed=0):
    from birefjax.medium import Medium

    L = jnp.asarray(np.linspace(0.05, 20.0, 12 * 10).reshape(12, 10))
    sa = np.array([0.05, 0.08, 0.12][:nch])
    ssp = np.array([1.0, 0.8, 0.6][:nch])
    truth = Medium(jnp.asarray(sa), jnp.asarray(ssp))
    img = np.asarray(_Slab(L).render(truth))
    sig = 0.002 * np.abs(img)
    return L, truth, img, sig, img + sig * np.random.default_rng(seed).standard_normal(img.shape), sa, ssp


def test_protocol_forward_model_rgb(x64_on):
    """Any object with render(medium) → (H, W, ch) is a forward model
    (ImageModel protocol): per-channel σa, σs′ of an RGB medium are recovered
    from a start 40 % off; a new instance with new arrays of the same shape
    reuses the compile; the parameters are named sigma_a[i]."""
    from birefjax.fit import ImageModel, fit_image
    from birefjax.fit.image import fit_image_compiles

    L, truth, img, sig, data, sa, ssp = _slab_case(3)
    fw = _Slab(L)
    assert isinstance(fw, ImageModel)
    start = eqx.tree_at(lambda m: (m.sigma_a, m.sigma_s), truth, (truth.sigma_a * 1.4, truth.sigma_s * 0.6))
    r = fit_image(start, data, sig, settings=None, forward=fw)
    assert r.success and r.adequate, r
    assert r.free == tuple(f"sigma_a[{i}]" for i in range(3)) + tuple(f"sigma_s_prime[{i}]" for i in range(3))
    np.testing.assert_allclose(r.channel_values("sigma_a"), sa, rtol=0.05)
    np.testing.assert_allclose(r.channel_values("sigma_s_prime"), ssp, rtol=0.05)
    n = fit_image_compiles()
    r2 = fit_image(start, data, sig, settings=None, forward=_Slab(L * 1.0), fixed={"sigma_a": sa}, free=("sigma_s_prime",))
    assert fit_image_compiles() == n + 1  # another spec (free set): its own program
    r3 = fit_image(start, data * 1.0, sig, settings=None, forward=_Slab(L + 0.0), fixed={"sigma_a": sa}, free=("sigma_s_prime",))
    assert fit_image_compiles() == n + 1 and r3.compile_s == 0.0
    np.testing.assert_allclose(r2.channel_values("sigma_s_prime"), ssp, rtol=0.02)


def test_protocol_views_exposure_and_detector_noise(x64_on):
    """Two views of a stand-in model in one fit, an unknown exposure freed,
    σ from the Poisson detector model (gain, read noise, dark frame,
    saturation mask: the beam-spot loader's calibrate_frame)."""
    from birefjax.fit import fit_image
    from birefjax.fit.image import DetectorNoise

    L, truth, img, _, _, sa, ssp = _slab_case(1)
    rng = np.random.default_rng(4)
    gain, expo, dark = 50.0, 300.0, 12.0
    frames, views = [], []
    for k, LL in enumerate((L, L * 0.5)):
        clean = np.asarray(_Slab(LL).render(truth)) * expo
        stored = rng.poisson(clean * gain) / gain + dark + rng.normal(0, 0.5, clean.shape)
        stored[0, 0, 0] = 1e9  # a saturated pixel
        frames.append(stored)
        views.append({"scene": truth, "image": stored, "forward": _Slab(LL), "name": f"v{k}",
                      "sigma": DetectorNoise(gain=gain, read_noise=0.5, dark_level=dark, saturation=1e8)})
    start = eqx.tree_at(lambda m: (m.sigma_a, m.sigma_s), truth, (truth.sigma_a * 1.4, truth.sigma_s * 1.4))
    views[0]["scene"] = views[1]["scene"] = start
    r = fit_image(views, None, settings=None, free=("sigma_a", "sigma_s_prime", "exposure"), init={"exposure": 200.0})
    assert r.success and r.adequate, r
    assert not r.masks[0][0, 0, 0] and r.names == ["v0", "v1"]
    assert r.params["sigma_a"] == pytest.approx(sa[0], rel=0.05)
    assert r.params["sigma_s_prime"] == pytest.approx(ssp[0], rel=0.05)
    assert r.params["exposure"] == pytest.approx(expo, rel=0.05)


def test_medium_from_params():
    """σs = σs′/(1 − g) when σs′ or g is a parameter, η → n_o = η n_outside,
    the rest of the medium as it is."""
    from birefjax.fit.image import medium_from_params, medium_parameters
    from birefjax.medium import Medium

    base = Medium(jnp.asarray([0.1, 0.2]), jnp.asarray([2.0, 3.0]), g=0.5, n_o=1.5, n_outside=1.25)
    p = medium_parameters(base)
    assert p["sigma_s_prime[1]"] == pytest.approx(1.5) and p["eta"] == pytest.approx(1.2)
    f = jnp.float32 if base.sigma_a.dtype == jnp.float32 else jnp.float64
    m = medium_from_params({"sigma_s_prime[0]": f(2.0), "g": f(0.0), "eta": f(1.0)}, base)
    np.testing.assert_allclose(np.asarray(m.sigma_s), [2.0, 1.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.sigma_a), [0.1, 0.2], rtol=1e-6)
    assert float(m.n_o) == pytest.approx(1.25) and float(m.g) == 0.0


def test_bad_input_is_one_input_error(sphere, x64_on):
    """Wrong image shape, NaN, σ ≤ 0 on a fitted pixel, an unknown or doubly
    given parameter, a forward model without render: InputError, before any
    compile."""
    from birefjax.fit import fit_image
    from birefjax.fit.image import fit_image_compiles

    scene, st, img, sig = sphere
    n = fit_image_compiles()
    bad = img.copy()
    bad[3, 3, 0] = np.nan
    cases = [
        (dict(image=img[:-1]), "shape"),
        (dict(image=bad), "non-finite"),
        (dict(sigma=np.zeros_like(sig)), "sigma must be finite and > 0"),
        (dict(free=("sigma_a", "albedo")), "unknown image-fit parameter"),
        (dict(fixed={"sigma_a": 0.05}), "both free and fixed"),
        (dict(forward=object()), "render"),
        (dict(init={"g": 0.1}), "not free"),
    ]
    for kw, words in cases:
        args = dict(image=img, sigma=sig) | kw
        with pytest.raises(InputError, match=words):
            fit_image(scene, args.pop("image"), args.pop("sigma"), settings=st, **args)
    with pytest.raises(InputError, match="variance"):  # the renderer has no variance of its own
        fit_image(scene, img, sig, settings=st, model_variance=True)
    assert fit_image_compiles() == n


@pytest.mark.slow
def test_renderer_view_with_walls_and_bounces_is_render_image(x64_on):
    """The renderer model with walls of local thickness and light between
    surfaces (the accurate setting's physics; before, fit_image refused
    bounces > 0) at the scene's own medium equals ``render_image``'s
    multiple term (the reference: the same stages through its host driver),
    the bounce light is in it (the image without bounces is smaller), and
    its Jacobian in σa, σs′ is finite. Small cup, 12² px, 300 samples."""
    from birefjax.fit.image import medium_from_params, renderer_view
    from birefjax.render import RenderSettings, render_image
    from tests.render.conftest import make_scene

    scene, _ = make_scene(size=12, n_samples=300, dtype=jnp.float64)
    st = RenderSettings(single_o=False, single_e=False, specular=False, gather="dense", thickness="local",
                        slab_profile="multipole", bounce_directions=8, bounces=1)
    ref = np.asarray(render_image(scene, st)["multiple"], np.float64)
    view = renderer_view(scene, st, terms=("multiple",))
    assert view.bounce is not None and len(view.walls) == 2
    f = jax.jit(lambda p: view.render(medium_from_params(p, scene.medium)))
    p0 = {"sigma_a": jnp.asarray(0.014), "sigma_s_prime": jnp.asarray(0.7)}
    got = np.asarray(f(p0), np.float64)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * ref.max())
    flat = np.asarray(render_image(scene, st.replace(bounces=0))["multiple"], np.float64)
    assert got.sum() > flat.sum() * (1 + 1e-3)
    J = jax.jacfwd(f)(p0)
    assert all(np.all(np.isfinite(np.asarray(j))) and np.any(np.asarray(j) != 0) for j in J.values())


@pytest.mark.slow
def test_renderer_view_with_ballistic_light_is_render_image(x64_on):
    """``render.ballistic`` in the renderer model (before, fit_image refused
    it): with walls of local thickness and one bounce, the view at the
    scene's medium equals ``render_image``'s multiple term (the reference:
    the same stages through its host driver, ballistic_light → bounce_light),
    the ballistic light is in it (the image without it differs), and its
    Jacobian in σa, σs′ is finite. Small cup, 12² px, 300 samples."""
    from birefjax.fit.image import medium_from_params, renderer_view
    from birefjax.render import RenderSettings, render_image
    from tests.render.conftest import make_scene

    scene, _ = make_scene(size=12, n_samples=300, dtype=jnp.float64)
    st = RenderSettings(single_o=False, single_e=False, specular=False, gather="dense", thickness="local",
                        slab_profile="multipole", bounce_directions=8, bounces=1, ballistic=True)
    ref = np.asarray(render_image(scene, st)["multiple"], np.float64)
    view = renderer_view(scene, st, terms=("multiple",))
    assert view.ballistic is not None and view.bounce is not None
    f = jax.jit(lambda p: view.render(medium_from_params(p, scene.medium)))
    p0 = {"sigma_a": jnp.asarray(0.014), "sigma_s_prime": jnp.asarray(0.7)}
    got = np.asarray(f(p0), np.float64)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9 * ref.max())
    without = np.asarray(render_image(scene, st.replace(ballistic=False))["multiple"], np.float64)
    assert np.abs(got - without).max() > 1e-3 * ref.max()
    J = jax.jacfwd(f)(p0)
    assert all(np.all(np.isfinite(np.asarray(j))) and np.any(np.asarray(j) != 0) for j in J.values())


def _cli(argv):
    from birefjax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue() + err.getvalue()


def test_experiment_bad_images_exit_2(tmp_path, monkeypatch):
    """configs/fit_image.toml with [data] images: a missing file, a wrong
    size, a NaN pixel → `birefjax check` answers one line, exit 2."""
    from birefjax.io import write_exr

    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(ROOT / "experiments"))
    rgb = lambda a: {"R": a, "G": a, "B": a}  # noqa: E731
    write_exr(tmp_path / "small.exr", rgb(np.ones((8, 8), np.float32)))
    nan = np.ones((48, 48), np.float32)
    nan[4, 4] = np.nan
    write_exr(tmp_path / "nan.exr", rgb(nan))
    write_exr(tmp_path / "ok.exr", rgb(np.full((48, 48), 0.1, np.float32)))
    base = (ROOT / "configs" / "fit_image.toml").read_text()
    for name, words in (("missing.exr", "missing"), ("small.exr", "8x8 px"), ("nan.exr", "non-finite"), ("ok.exr", None)):
        cfg = tmp_path / f"c_{name}.toml"
        cfg.write_text(base.replace("paths = []", f'paths = ["{name}"]\nnoise = "sigma"\nsigma = 0.01'))
        rc, text = _cli(["check", str(cfg)])
        if words is None:
            assert rc == 0, text
        else:
            assert rc == 2 and words in text.lower() and len(text.strip().splitlines()) == 1, text


@pytest.mark.slow
def test_coverage_of_the_reported_sigma(sphere, x64_on):
    """Over 24 noise draws (one compile) the reported 1σ intervals cover the
    truth in 45–90 % of the draws (68 % expected; ±2 binomial sd)."""
    from birefjax.fit import fit_image

    scene, st, img, sig = sphere
    hits = {k: 0 for k in TRUTH}
    for seed in range(24):
        r = fit_image(scene, _noisy(img, sig, 100 + seed), sig, settings=st, init=TRUTH)
        assert r.success
        for k, v in TRUTH.items():
            hits[k] += abs(r.params[k] - v) < r.stderr[k]
    for k in TRUTH:
        assert 0.45 <= hits[k] / 24 <= 0.9, hits
