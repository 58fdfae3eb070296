"""Spectral bands with dispersion in the image pass (birefjax.render.spectral).

References:
- (a) a different decomposition: one scalar-index render per band at that
  band's indices (the pre-spectral code path) against the vmapped
  per-channel render;
- (b) colour-science's D65 white, which the sRGB standard maps to (1, 1, 1);
- (c) birefjax.materials' Sellmeier presets at each band and Hecht,
  *Optics* 4th ed. Table 8.1 for calcite at 589.3 nm;
- (d) the tracing counter of tests/render/test_image.py;
- (e) the strict config loader's one-line errors.
"""

import dataclasses as dc
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import DirectionalLight
from birefjax.materials import birefringence, indices
from birefjax.render import RenderSettings, render_image
from birefjax.render.spectral import (
    band_label,
    band_wavelengths,
    bands_to_srgb,
    bands_to_srgb_matrix,
    dispersive_medium,
    light_spectrum,
    rgb_to_bands_radiance,
    rgb_values_to_bands,
)
from birefjax.render.stages import shade_surface

SETTINGS = RenderSettings(samples_per_ray=4, fresnel="projected")
WL = band_wavelengths(8)


def _spectral_scene(scene, medium, background=None):
    dt = scene.medium.sigma_a.dtype
    E = jnp.asarray(light_spectrum(WL), dt)
    bg = rgb_to_bands_radiance([0.03, 0.03, 0.035], WL) if background is None else background
    return dc.replace(scene, medium=medium, light=DirectionalLight(scene.light.to_light, E), background=jnp.asarray(bg, dt))


def _points(surface_inputs, k=24):
    x, n, d, lit = surface_inputs[1]
    return x[:k], n[:k], d[:k], lit[:k]


shade = eqx.filter_jit(shade_surface)


@pytest.mark.single_pass
@pytest.mark.parametrize("mode, crystal", [("shape", "calcite"), ("crystal", "quartz")])
def test_dispersive_shading_equals_per_band_scalar_renders(small_scene, surface_inputs, mode, crystal):
    """Spectral shading (n_o, Δn, σ of shape (8,), vmapped over bands) equals,
    band by band, the scalar-index shading at that band's indices (one
    channel each): specular, single o, single e and the view transmittance."""
    scene, _ = small_scene
    x, n, d, lit = _points(surface_inputs)
    med = dispersive_medium(scene.medium, WL, crystal=crystal, mode=mode)
    sc = _spectral_scene(scene, med)
    assert med.n_o.shape == med.delta_n.shape == (8,)
    assert np.ptp(np.asarray(med.n_o)) > 5e-3  # really dispersive
    spec = shade(sc, SETTINGS, x, n, d, lit)
    dt = med.sigma_a.dtype
    for k in range(len(WL)):
        mk = dc.replace(med, sigma_a=med.sigma_a[k : k + 1], sigma_s=med.sigma_s[k : k + 1], n_o=med.n_o[k], delta_n=med.delta_n[k])
        sk = dc.replace(sc, medium=mk, light=DirectionalLight(sc.light.to_light, sc.light.irradiance[k : k + 1]),
                        background=sc.background[k : k + 1])
        assert mk.n_o.shape == () and sk.light.irradiance.dtype == dt
        ref = shade(sk, SETTINGS, x, n, d, lit)
        for name in ("specular", "single_o", "single_e", "T_view"):
            np.testing.assert_allclose(np.asarray(getattr(spec, name))[:, k], np.asarray(getattr(ref, name))[:, 0],
                                       rtol=2e-5, atol=1e-8, err_msg=f"{name} band {k}")
    # Dispersion matters: the bands' single-scattering (per unit light) differ.
    s = np.asarray(spec.single_o + spec.single_e) / np.asarray(sc.light.irradiance)
    assert np.ptp(s.mean(0)) > 1e-3 * s.mean()


@pytest.mark.slow  # 14 s in CI; the dispersive shading's per-band equality stays
@pytest.mark.single_pass
def test_dispersive_render_equals_per_band_renders(small_scene, surface_inputs):
    """The whole image pass (specular, single o/e and the multiple-scattering
    gather, whose entry split and η per sample depend on the band's indices)
    for a calcite-shaped 8-band medium equals eight one-channel renders at
    each band's scalar indices (rtol 1e-4: float32 sums in another order)."""
    scene, _ = small_scene
    vis = surface_inputs[0]
    med = dispersive_medium(scene.medium, WL, crystal="calcite", mode="shape")
    sc = _spectral_scene(scene, med)
    st = SETTINGS.for_medium(np.asarray(med.delta_n))
    out = render_image(sc, st, visibility=vis, block=256)
    assert out["total"].shape == (16, 16, 8)
    irr = None
    for k in (0, 3, len(WL) - 1):  # the ends and a middle band (each band is the same program)
        mk = dc.replace(med, sigma_a=med.sigma_a[k : k + 1], sigma_s=med.sigma_s[k : k + 1], n_o=med.n_o[k], delta_n=med.delta_n[k])
        sk = dc.replace(sc, medium=mk, light=DirectionalLight(sc.light.to_light, sc.light.irradiance[k : k + 1]),
                        background=sc.background[k : k + 1])
        ref = render_image(sk, st, visibility=vis, irradiance=irr, block=256)
        irr = ref["irradiance"]
        for term in ("specular", "single_o", "single_e", "multiple", "total"):
            np.testing.assert_allclose(out[term][..., k], ref[term][..., 0], rtol=1e-4, atol=1e-7, err_msg=f"{term} band {k}")
    assert float(out["multiple"].mean()) > 0


@pytest.mark.single_pass
def test_grey_sigma_with_per_band_indices(small_scene, surface_inputs):
    """A medium whose only per-band fields are n_o and Δn (σ grey, one value)
    under a one-value light has per-band shading terms and the same gathered
    bands (entry split and η per band) as the same medium with σ and the
    light repeated per band: the channel count follows the indices too
    (render.single.medium_channels)."""
    from birefjax.render.stages import irradiance_stage, multiple_scattering

    scene, _ = small_scene
    x, n, d, lit = _points(surface_inputs, k=16)
    full = dispersive_medium(scene.medium, WL, crystal="calcite", mode="shape")
    grey = dc.replace(full, sigma_a=full.sigma_a[:1], sigma_s=full.sigma_s[:1])
    assert grey.sigma_a.shape == (1,) and grey.n_o.shape == (8,)
    st = SETTINGS.for_medium(np.asarray(full.delta_n))
    dt = full.sigma_a.dtype
    bg = jnp.asarray(rgb_to_bands_radiance([0.03, 0.03, 0.035], WL), dt)
    lit_scene = lambda med, k: dc.replace(scene, medium=med, light=DirectionalLight(scene.light.to_light, jnp.ones((k,), dt)), background=bg)

    # Shading: the per-band shapes (tracing only; its values per band are test (a)).
    sh = eqx.filter_eval_shape(lambda sc: shade_surface(sc, st, x, n, d, lit), lit_scene(grey, 1))
    assert all(t.shape == (16, 8) for t in sh), [t.shape for t in sh]
    # Gather: the per-band entry split and η for a grey σ, against the broadcast medium.
    T_view = jnp.ones((16, 8), dt)
    ms = eqx.filter_jit(lambda sc: multiple_scattering(sc, st, x, T_view, irradiance_stage(sc)))
    a, b = ms(lit_scene(full, 8)), ms(lit_scene(grey, 1))
    assert a.shape == b.shape == (16, 8)
    assert float(jnp.min(a)) > 0
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-8)



@pytest.mark.slow
def test_spectral_shading_grad_matches_fd_and_f32_agrees(x64, surface_inputs):
    """d/d(n_o, Δn at λ_ref) of the spectral shading (calcite shape) equals
    central finite differences (float64, rtol 1e-5), and the float32 shading
    agrees with float64 within 1e-4 relative. Slow (three compiles, ≈ 25 s)."""
    from birefjax.medium import Medium
    from tests.helpers import check_grad
    from tests.render.conftest import make_scene

    x, n, d, lit = (jnp.asarray(a, jnp.float64) if a.dtype != bool else a for a in _points(surface_inputs, 3))
    outs = {}
    for dt in (jnp.float32, jnp.float64):
        scene, _ = make_scene(dtype=dt)

        def f(p, scene=scene, dt=dt):
            base = Medium(scene.medium.sigma_a, scene.medium.sigma_s, 0.0, p[0], p[1], scene.medium.optic_axis)
            sc = _spectral_scene(scene, dispersive_medium(base, WL, crystal="calcite", mode="shape"))
            pts = [a.astype(dt) if a.dtype != bool else a for a in (x, n, d)]
            sh = shade_surface(sc, SETTINGS, *pts, lit)
            return jnp.sum(sh.single_o + sh.single_e + sh.specular, axis=0)

        p = jnp.asarray([1.61, 0.03], dt)
        outs[dt] = np.asarray(jax.jit(f)(p))
        if dt == jnp.float64:
            g = check_grad(lambda q: jnp.sum(jax.jit(f)(q)), np.asarray(p), rtol=1e-5, atol=1e-9)
            assert np.all(np.isfinite(g)) and np.any(g != 0)
    np.testing.assert_allclose(outs[jnp.float32], outs[jnp.float64], rtol=1e-4)


def test_grey_constant_indices_under_d65_are_neutral(small_scene, surface_inputs):
    """Constant indices and grey σ under the D65 light give equal linear sRGB
    channels within 1.5 % (the 8-band quadrature of the CIE integrals; the
    reference is colour-science's D65 white, which sRGB defines as (1, 1, 1))."""
    import colour

    scene, _ = small_scene
    x, n, d, lit = _points(surface_inputs)
    # A grey environment under the same D65 spectrum (seen in the specular).
    sc = _spectral_scene(scene, dispersive_medium(scene.medium, WL, mode="none"), background=0.03 * light_spectrum(WL))
    sh = shade(sc, SETTINGS, x, n, d, lit)
    total = np.asarray(sh.specular + sh.single_o + sh.single_e)
    rgb = bands_to_srgb(total, WL)
    keep = total.sum(1) > 0
    assert keep.sum() > 10
    rel = rgb[keep] / rgb[keep].mean(1, keepdims=True)
    np.testing.assert_allclose(rel, 1.0, atol=0.015)
    # The outside reference itself: colour's D65 white → sRGB (1, 1, 1).
    with warnings.catch_warnings():  # colour: aligns D65 to the CMF grid
        warnings.simplefilter("ignore")
        xyz = colour.sd_to_XYZ(colour.SDS_ILLUMINANTS["D65"])
    xyz = xyz / xyz[1]
    np.testing.assert_allclose(colour.XYZ_to_sRGB(xyz, apply_cctf_encoding=False), 1.0, atol=2e-3)
    white = light_spectrum(WL) @ bands_to_srgb_matrix(WL)
    np.testing.assert_allclose(white, 1.0, atol=0.015)
    # Equal-energy light: white luminance Y = 1 too (sRGB luminance weights,
    # IEC 61966-2-1), with more red than blue.
    ee = light_spectrum(WL, "equal_energy") @ bands_to_srgb_matrix(WL)
    np.testing.assert_allclose(ee @ np.array([0.2126, 0.7152, 0.0722]), 1.0, rtol=2e-3)
    assert ee[0] > ee[2]


def test_crystal_indices_match_sellmeier_and_published():
    """Crystal mode = birefjax.materials at each band; calcite at 589.3 nm is
    (1.6584, 1.4864) within 5e-4 (Hecht Table 8.1). Shape mode keeps the given
    indices at the reference wavelength and the crystal's differences."""
    from birefjax.medium import Medium

    base = Medium(jnp.asarray([0.014]), jnp.asarray([0.7]), 0.0, 1.61, 0.03)
    wl = np.array([450.0, 500.0, 589.3, 650.0, 700.0, 550.0])
    m = dispersive_medium(base, wl, crystal="calcite", mode="crystal")
    n_o, n_e = (np.asarray(v) for v in indices("calcite", wl))
    np.testing.assert_allclose(np.asarray(m.n_o), n_o, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(m.n_e), n_e, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose([float(m.n_o[2]), float(m.n_e[2])], [1.6584, 1.4864], atol=5e-4)
    sh = dispersive_medium(base, wl, crystal="calcite", mode="shape", reference_nm=589.3)
    np.testing.assert_allclose(float(sh.n_o[2]), 1.61, rtol=1e-6)
    np.testing.assert_allclose(float(sh.delta_n[2]), 0.03, rtol=1e-5)
    n_c, dn_c = (np.asarray(v) for v in birefringence("calcite", wl))
    np.testing.assert_allclose(np.asarray(sh.n_o) - 1.61, n_c - n_c[2], atol=2e-6)
    np.testing.assert_allclose(np.asarray(sh.delta_n) / 0.03, dn_c / dn_c[2], rtol=1e-5)
    assert float(sh.delta_n[0]) > float(sh.delta_n[3]) > 0  # normal dispersion of |Δn|
    none = dispersive_medium(base, wl, mode="none")
    np.testing.assert_allclose(np.asarray(none.n_o), 1.61, rtol=1e-7)
    assert none.sigma_s.shape == (6,)
    with pytest.raises(ValueError, match="sigma_a has 2 values"):
        dispersive_medium(Medium(jnp.asarray([0.1, 0.2]), jnp.asarray([0.7]), 0.0, 1.6, 0.0), wl, mode="none")
    with pytest.raises(ValueError, match="needs a crystal"):
        dispersive_medium(base, wl, mode="shape")


def test_zero_delta_n_in_all_bands_traces_no_e_ray(small_scene, surface_inputs, e_ray_calls):
    """for_medium drops the e-ray only when every band has Δn = 0; then the
    spectral shading traces no refract_extraordinary / fresnel_split."""
    assert not SETTINGS.for_medium((0.0,) * 8).single_e
    assert not SETTINGS.for_medium(np.zeros(8)).single_e
    assert SETTINGS.for_medium((0.0,) * 7 + (1e-4,)).single_e
    assert SETTINGS.for_medium(jnp.asarray([0.0, -0.01])).single_e
    assert SETTINGS.for_medium(0.03).single_e and not SETTINGS.for_medium(0.0).single_e
    scene, _ = small_scene
    x, n, d, lit = _points(surface_inputs, 8)
    med = dispersive_medium(dc.replace(scene.medium, delta_n=jnp.zeros_like(scene.medium.delta_n)), WL, crystal="quartz", mode="shape")
    assert np.all(np.asarray(med.delta_n) == 0) and np.ptp(np.asarray(med.n_o)) > 0
    st = SETTINGS.for_medium(np.asarray(med.delta_n))
    calls = e_ray_calls
    sc = _spectral_scene(scene, med)
    out = jax.eval_shape(lambda s: shade_surface(s, st, x, n, d, lit), sc)
    assert out.single_o.shape == (8, 8)
    assert calls == {"refract_extraordinary": 0, "fresnel_split": 0}


def test_colour_helpers():
    """Band labels, RGB → bands spreading (values at the primaries are kept,
    constant outside), background radiance round trip within 2 % (Mallett &
    Yuksel basis under D65), and the (H, W, bands) → (H, W, 3) conversion
    equals a per-pixel matrix product."""
    assert band_label(450.0) == "spectral.450nm" and band_label(442.857) == "spectral.443nm"
    v = rgb_values_to_bands((0.3, 0.2, 0.1), np.array([400.0, 465.0, 549.0, 612.0, 700.0]))
    np.testing.assert_allclose(v, [0.1, 0.1, 0.2, 0.3, 0.3])
    np.testing.assert_allclose(rgb_values_to_bands((0.5,), WL), 0.5)
    with pytest.raises(ValueError, match="give 1, 3"):
        rgb_values_to_bands((1.0, 2.0), WL)
    rgb = np.array([0.03, 0.03, 0.035])
    np.testing.assert_allclose(bands_to_srgb(rgb_to_bands_radiance(rgb, WL), WL), rgb, rtol=0.02)
    img = np.random.default_rng(0).random((3, 4, 8))
    out = bands_to_srgb(img, WL)
    assert out.shape == (3, 4, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out[1, 2], img[1, 2] @ bands_to_srgb_matrix(WL), rtol=1e-6)
    with pytest.raises(ValueError, match="at least 6"):
        band_wavelengths(4)


# ----------------------------------------------------------------- config


SPECTRAL = {"color": "spectral", "bands": 8}


@pytest.mark.parametrize(
    "raw, key, words",
    [
        ({"render": {"color": "cmyk"}}, "render.color", "one of"),
        ({"render": {**SPECTRAL, "bands": 4}}, "render.bands", ">= 6"),
        ({"render": {**SPECTRAL, "range_nm": [700.0, 400.0]}}, "render.range_nm", "increasing"),
        ({"render": {**SPECTRAL, "range_nm": [150.0, 700.0], "dispersion": "calcite"}}, "render.range_nm", "calcite dispersion range"),
        ({"render": {**SPECTRAL, "dispersion": "quartz", "reference_nm": 3000.0}}, "render.reference_nm", "quartz"),
        ({"render": {**SPECTRAL, "dispersion": "diamond"}}, "render.dispersion", "unknown crystal"),
        ({"render": {**SPECTRAL, "dispersion_mode": "fit"}}, "render.dispersion_mode", "one of"),
        ({"render": {"color": "rgb", "dispersion": "calcite"}}, "render.dispersion", "spectral"),
        ({"render": {**SPECTRAL, "light_spectrum": "d50"}}, "render.light_spectrum", "one of"),
        ({"render": SPECTRAL, "medium": {"sigma_s": [0.7, 0.6]}}, "medium.sigma_s", "1, 3"),
        ({"render": SPECTRAL, "medium": {"sigma_a": [0.01] * 5}}, "medium.sigma_a", "1, 3"),
        ({"render": SPECTRAL, "scene": {"light_irradiance": [1.0, 0.9, 0.8]}}, "scene.light_irradiance", "spectral"),
        ({"medium": {"sigma_a": [0.01] * 8}}, "medium.sigma_a", "rgb mode"),
    ],
)
def test_spectral_config_errors_name_the_field(raw, key, words):
    """Bad spectral fields fail at load time with one line naming the key."""
    from birefjax.config import build
    from birefjax.errors import ConfigError
    from birefjax.scene import SceneSections

    with pytest.raises(ConfigError) as e:
        build(SceneSections, {"experiment": "paper_cup", **raw}, path="f.toml")
    msg = str(e.value)
    assert f": {key}: " in msg and words in msg, msg
    assert "\n" not in msg


def test_configs_load():
    """configs/paper_cup.toml stays RGB; paper_cup_spectral.toml is spectral
    with 8 bands and a dispersion crystal."""
    from birefjax.scene import load_scene_config

    root = Path(__file__).resolve().parents[2] / "configs"
    rgb = load_scene_config(root / "paper_cup.toml")
    spec = load_scene_config(root / "paper_cup_spectral.toml")
    assert rgb.render.color == "rgb" and spec.render.color == "spectral"
    assert spec.render.bands == 8 and spec.render.dispersion in ("quartz", "calcite")


def test_spectral_config_builds_the_dispersive_medium():
    """The spectral config's medium: 8 bands, seed indices at 589.3 nm, σ
    given as RGB spread over the bands by the primaries' wavelengths."""
    from birefjax.config import build
    from birefjax.scene import SceneSections, spectral_medium

    cfg = build(SceneSections, {"experiment": "paper_cup", "medium": {"sigma_s": [0.8, 0.7, 0.6]}, "scene": {"light_irradiance": [1.0]},
                            "render": {"color": "spectral", "bands": 8, "dispersion": "quartz", "dispersion_mode": "shape"}})
    wl, med = spectral_medium(cfg.medium, cfg.render, jnp.zeros(()).dtype)
    assert wl.shape == (8,) and med.n_o.shape == (8,)
    np.testing.assert_allclose(np.asarray(med.sigma_s), rgb_values_to_bands((0.8, 0.7, 0.6), wl), rtol=1e-6)
    np.testing.assert_allclose(np.interp(589.3, wl, np.asarray(med.n_o)), 1.61, atol=2e-4)
