"""birefjax.scene sections → library objects, and their physical validation.

References: the pinhole camera's central ray is the unit vector from eye to
look-at (geometry of the config); a refractive index below 1 is refused
(a dielectric's phase velocity cannot exceed c here); quartz's Sellmeier
indices at 589.3 nm are n_o = 1.5443, n_e = 1.5534 (Ghosh, Opt. Commun.
163, 95 (1999); Hecht, Optics, Table 8.1).
"""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.config import build
from birefjax.errors import ConfigError
from birefjax.scene import (
    CameraConfig,
    MediumConfig,
    RenderConfig,
    SceneSections,
    build_camera,
    build_medium,
    build_scene,
    load_scene_config,
    render_settings,
    spectral_medium,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _err(cls, raw):
    with pytest.raises(ConfigError) as e:
        build(cls, raw, path="f.toml")
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


@pytest.mark.parametrize(
    "raw, key, words",
    [
        ({"n_o": 0.5}, "n_o", ">= 1"),
        ({"n_o": 1.2, "delta_n": -0.3}, "delta_n", "n_e = n_o + delta_n = 0.9"),
        ({"n_outside": 0.99}, "n_outside", ">= 1"),
        ({"sigma_a": [0.1, 0.2], "sigma_s": [0.1, 0.2, 0.3]}, "sigma_s", "bands"),
    ],
)
def test_medium_refuses_unphysical_indices(raw, key, words):
    """One line naming the key for every index below 1 (n_o, n_e, n_outside)."""
    msg = _err(MediumConfig, raw)
    assert f": {key}: " in msg and words in msg, msg


@pytest.mark.parametrize(
    "raw, key, words",
    [
        ({"eye": [0.0, 0.0, 24.0], "look_at": [0.0, 0.0, 24.0]}, "look_at", "must differ from eye"),
        ({"eye": [0.0, 0.0, 100.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 0.0, 1.0]}, "up", "parallel"),
        ({"up": [0.0, 0.0, 0.0]}, "up", "nonzero"),
    ],
)
def test_camera_refuses_degenerate_views(raw, key, words):
    msg = _err(CameraConfig, raw)
    assert f": {key}: " in msg and words in msg, msg


def test_nested_errors_carry_the_section_prefix():
    msg = _err(SceneSections, {"experiment": "x", "medium": {"n_o": 0.5}})
    assert ": medium.n_o: " in msg


def test_medium_and_camera_objects():
    """Config values arrive in the Medium (n_e = n_o + Δn) and the camera
    (fov in radians; central ray along look_at − eye)."""
    mc = MediumConfig(sigma_a=(0.01, 0.02, 0.03), sigma_s=(0.7,), n_o=1.55, delta_n=-0.02, n_outside=1.33)
    m = build_medium(mc, jnp.float32)
    assert m.sigma_a.dtype == jnp.float32 and m.sigma_a.shape == (3,)
    np.testing.assert_allclose(float(m.n_e), 1.53, rtol=1e-6)
    np.testing.assert_allclose(float(m.n_outside), 1.33, rtol=1e-6)
    cc = CameraConfig(eye=(10.0, -20.0, 5.0), look_at=(0.0, 0.0, 1.0), fov_deg=40.0, width=9, height=9)
    cam = build_camera(cc)
    from birefjax.render import pinhole_ray

    _, d = pinhole_ray(cam, 4, 4)  # the central pixel of a 9×9 image
    v = np.subtract(cc.look_at, cc.eye)
    np.testing.assert_allclose(np.asarray(d), v / np.linalg.norm(v), atol=1e-6)
    np.testing.assert_allclose(float(cam.fov), np.radians(40.0), rtol=1e-6)


def test_render_settings_follow_the_medium():
    r = RenderConfig(samples_per_ray=3, profile="better_dipole", fresnel="projected", single=False)
    s = render_settings(r, 0.03)
    assert (s.samples_per_ray, s.profile, s.fresnel, s.single_o, s.single_e, s.multiple) == (3, "better_dipole", "projected", False, True, True)
    assert not render_settings(r, 0.0).single_e
    assert not render_settings(r, 0.03, birefringent=False).single_e
    assert render_settings(r, np.array([0.0, 0.0, 1e-4])).single_e


def test_spectral_medium_quartz_matches_published_indices():
    """Crystal mode: the band at 589.3 nm carries quartz's published indices."""
    cfg = build(SceneSections, {"experiment": "x", "scene": {"light_irradiance": [1.0]},
                                "render": {"color": "spectral", "bands": 6, "range_nm": [589.3, 689.3],
                                           "dispersion": "quartz", "dispersion_mode": "crystal"}})
    wl, med = spectral_medium(cfg.medium, cfg.render, jnp.float32)
    assert wl[0] == pytest.approx(589.3) and med.n_o.shape == (6,) and med.n_o.dtype == jnp.float32
    np.testing.assert_allclose([float(med.n_o[0]), float(med.n_e[0])], [1.5443, 1.5534], atol=5e-4)
    assert float(med.n_o[0]) > float(med.n_o[-1])  # normal dispersion


def test_build_scene_small_cup():
    """A small procedural cup: the sample set covers the mesh area, one light
    value spreads over the three background channels."""
    cfg = build(SceneSections, {"experiment": "x", "scene": {"cup_segments": 8, "cup_rings": 1, "light_irradiance": [0.5]},
                                "camera": {"width": 8, "height": 8}, "render": {"n_mesh_samples": 16}})
    scene, info = build_scene(cfg)
    assert info["n_samples"] == scene.samples.n >= info["n_faces"]
    np.testing.assert_allclose(np.asarray(scene.light.irradiance), [0.5, 0.5, 0.5])
    assert scene.camera.width == 8


def test_load_scene_config_skips_foreign_sections():
    """paper_cup.toml has an [output] table the scene sections do not
    declare: it is left out; overrides apply; bad keys inside a scene section
    still fail."""
    cfg = load_scene_config(CONFIGS / "paper_cup.toml", {"camera.width": 33})
    assert isinstance(cfg, SceneSections) and cfg.camera.width == 33
    with pytest.raises(ConfigError, match="camera.widht"):
        load_scene_config(CONFIGS / "paper_cup.toml", {"camera.widht": 33})
