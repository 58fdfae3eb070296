"""Measured beam-spot images through the experiments (CLI in-process, as
tests/test_cli.py does): a synthetic spot written as EXR and as 16-bit PNG is
fitted back; a corrupt image is refused with one line naming it, exit 2.

The data come from the library's own forward models (the dipole profile of
Jensen et al. 2001 for fit_profile, the renderer's beam-spot map for
fit_beam_spot) with NumPy Poisson counts: what is checked is the chain file →
calibration (dark frame, saturation mask, noise model, entry point) → fit →
material TOML, which must recover the known parameters."""

import contextlib
import io
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from birefjax.cli import main
from birefjax.io import write_exr

from .test_spot_image import png16

ROOT = Path(__file__).resolve().parents[2]
# Skin1 (red) of Jensen et al. 2001, Table 2, as in tests/fit/test_experiment.py
SIGMA_A, SIGMA_S_PRIME, ETA = 0.032, 0.74, 1.3


@pytest.fixture(autouse=True)
def _env(tmp_path_factory, monkeypatch):
    from birefjax import cache

    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(ROOT / "experiments"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg")))
    with cache.preserved_setting():
        yield


def _call(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _dipole_spot(n=121, px=0.1):
    import jax.numpy as jnp

    from birefjax.scatter import dipole_profile

    c = (np.arange(n) - (n - 1) / 2) * px
    rr = np.hypot(*np.meshgrid(c, c))
    R = dipole_profile(jnp.asarray(np.maximum(rr, 1e-3).ravel()), SIGMA_A, SIGMA_S_PRIME, ETA)
    return np.asarray(R, np.float64).reshape(n, n), px


def _profile_config(tmp_path, name, data):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text('experiment = "fit_profile"\n[data]\n' + data
                   + 'r_min_mm = 0.2\nr_max_mm = 5.0\nannuli = 48\n[fit]\nfixed = { eta = 1.3 }\nprofile_param = ""\n')
    return cfg


def test_fit_profile_from_exr_and_png_images(tmp_path):
    """A dipole spot (121² px of 0.1 mm, Skin1 red) with Poisson counts
    (4·10⁵ counts per mm⁻², gain 1) as a float EXR in mm⁻² and as a 16-bit PNG
    with a dark frame and a saturated core: `birefjax check` passes, and the
    fits return σa within 1.5 % and σs′ within 0.5 % of the truth (the radial
    average over 48 annuli biases σa by ≈ −0.5 %, the mean of R over an
    annulus is not R at its mean radius; it also lifts χ²_red to 0.9–1.6), with χ²_red < 3; fitted_medium.toml
    carries them."""
    R, px = _dipole_spot()
    rng = np.random.default_rng(7)
    scale = 4e5
    counts = rng.poisson(R * scale)
    write_exr(tmp_path / "spot.exr", {"Y": counts / scale}, {"pixel_size_mm": px})
    dark = rng.integers(150, 250, size=R.shape)
    stored = counts * 4 + dark  # 4 ADU per count: the core exceeds 65535
    assert (stored > 65535).sum() > 0
    png16(tmp_path / "spot.png", np.minimum(stored, 65535))
    png16(tmp_path / "dark.png", dark)
    cases = {
        "exr": f'path = "spot.exr"\ngain = {scale}\nentry_px = [60, 60]\n',
        "png": f'path = "spot.png"\ndark_path = "dark.png"\ngain = 0.25\nscale = {4 * scale}\npixel_size_mm = {px}\n'
               'centroid_threshold = 0.0\n',
    }
    for name, data in cases.items():
        cfg = _profile_config(tmp_path, name, data)
        assert _call(["check", str(cfg)])[0] == 0
        out = tmp_path / f"run_{name}"
        rc, _, err = _call(["run", str(cfg), "--out", str(out), "--quiet"])
        assert rc == 0, err
        rep = json.loads((out / "fit_report.json").read_text())
        assert rep["success"] and rep["reduced_chi2"] < 3, rep
        assert rep["params"]["sigma_a"] == pytest.approx(SIGMA_A, rel=0.015)
        assert rep["params"]["sigma_s_prime"] == pytest.approx(SIGMA_S_PRIME, rel=0.005)
        if name == "png":
            assert rep["image"]["saturated_pixels"] == int((stored >= 65535).sum())
            assert rep["image"]["entry_px"] == pytest.approx([60, 60], abs=0.05)  # the centroid
        med = tomllib.loads((out / "fitted_medium.toml").read_text())["medium"]
        assert med["sigma_a"] == [rep["params"]["sigma_a"]] and med["n_o"] == pytest.approx(ETA)


@pytest.mark.parametrize("experiment", ["fit_profile", "fit_beam_spot"])
@pytest.mark.parametrize("name, content", [
    ("spot.png", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(120))),
    ("spot.exr", b"\x76\x2f\x31\x01" + bytes(100)),
    ("spot.tif", b"II*\x00" + bytes(60)),
])
def test_corrupt_image_one_line_exit_2(tmp_path, experiment, name, content):
    """A corrupt image named by [data] path: `check` and `run` answer one line
    naming the file, exit 2, and leave no run folder."""
    (tmp_path / name).write_bytes(content)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'experiment = "{experiment}"\n[data]\npath = "{name}"\ngain = 1.0\npixel_size_mm = 0.1\n'
                   + ('[fit]\nfree = ["delta_n", "axis_theta", "power"]\n' if experiment == "fit_beam_spot" else ""))
    for cmd in (["check", str(cfg)], ["run", str(cfg), "--quiet", "--out", str(tmp_path / "run")]):
        rc, out, err = _call(cmd)
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert err.startswith("birefjax: error: ") and str(tmp_path / name) in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def _seed_truth():
    from birefjax.fit.beam_spot import medium_params, optic_axis_from_angles
    from birefjax.materials import seed_table2_medium

    ax = tuple(float(v) for v in optic_axis_from_angles(math.radians(60.0), 0.0))
    t = medium_params(seed_table2_medium(ax), incidence=math.radians(45.0))
    t["axis_theta"], t["axis_phi"] = math.radians(60.0), 0.0
    return t


@pytest.mark.slow
def test_fit_beam_spot_from_exr_and_png_images(tmp_path):
    """The seed material's beam-spot map (Table II, Δn = +0.03, axis 60° in
    the plane of incidence, 45° incidence; 12² px of 2/3 mm, 8 samples per
    ray) with Poisson counts (16 per stored unit, entry point given), once as
    an EXR and once as a 16-bit PNG with a dark frame and its two brightest
    pixels saturated (masked): Δn, the tilt and the power come back within 3σ
    (and Δn within 20 %; at this size the tilt's σ is ≈ 6°),
    fitted_medium.toml holds Δn and the optic axis c(θ, 0)."""
    import jax
    import jax.numpy as jnp

    from birefjax.fit.beam_spot import beam_spot_model, synthetic_beam_spot
    from birefjax.render import RenderSettings

    truth = _seed_truth()
    n, px = 12, 8.0 / 12
    xs = jnp.asarray((np.arange(n) - (n - 1) / 2) * px, jnp.zeros(()).dtype)
    model = beam_spot_model(RenderSettings(samples_per_ray=8), supersample=1)
    f = np.asarray(synthetic_beam_spot(jax.random.key(0), truth, xs, xs, noise="none", model=model)[0], np.float64)
    # 16 counts per stored unit; the brightest (±y) pair of pixels saturates, the next pair
    # stays 20 σ below full scale
    P = 60000 / np.sort(f.ravel())[-3]
    rng = np.random.default_rng(11)
    stored = np.round(rng.poisson(16 * P * f) / 16)
    dark = rng.integers(180, 220, size=f.shape)
    write_exr(tmp_path / "spot.exr", {"Y": stored}, {"pixel_size_mm": px})
    png16(tmp_path / "spot.png", np.minimum(stored + dark, 65535), {"pixel_size_mm": px})
    png16(tmp_path / "dark.png", dark)
    common = ('entry_px = [5.5, 5.5]\ngain = 16.0\n[known]\nsigma_a = 0.014\nsigma_s_prime = 0.7\nn_o = 1.61\n'
              'start_delta_n = 0.015\n[grid]\nincidence_deg = 45.0\nsupersample = 1\nsamples = 8\n'
              '[fit]\nfree = ["delta_n", "axis_theta", "power"]\ntilt_starts = 4\n[coverage]\ndraws = 0\n'
              '[scan]\ntheta_points = 0\n')
    for name, data in {"exr": 'path = "spot.exr"\n', "png": 'path = "spot.png"\ndark_path = "dark.png"\n'}.items():
        cfg = tmp_path / f"{name}.toml"
        cfg.write_text('experiment = "fit_beam_spot"\n[data]\n' + data + common)
        out = tmp_path / f"run_{name}"
        rc, _, err = _call(["run", str(cfg), "--out", str(out), "--quiet"])
        assert rc == 0, err
        m = json.loads((out / "fit_beam_spot.json").read_text())["materials"]["measured"]
        assert m["success"], m
        for k, true in (("delta_n", truth["delta_n"]), ("axis_theta", truth["axis_theta"])):
            assert abs(m["fitted"][k] - true) < 3 * m["stderr"][k], (k, m["fitted"][k], m["stderr"][k])
        assert m["fitted"]["delta_n"] == pytest.approx(truth["delta_n"], rel=0.2)
        pw = m["power_data_units"]
        assert abs(pw["value"] - P) < 3 * pw["stderr"] + 1e-3 * P, (pw, P)
        assert m["image"]["masked_pixels"] == (2 if name == "png" else 0)
        med = tomllib.loads((out / "fitted_medium.toml").read_text())["medium"]
        th = m["fitted"]["axis_theta"]
        assert med["delta_n"] == pytest.approx(m["fitted"]["delta_n"])
        np.testing.assert_allclose(med["optic_axis"], [math.sin(th), 0.0, math.cos(th)], atol=1e-6)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(experiment=st.sampled_from(["fit_profile", "fit_beam_spot"]),
       suffix=st.sampled_from(["png", "exr", "tif"]), tail=st.binary(max_size=300))
def test_random_image_bytes_through_check(tmp_path, experiment, suffix, tail):
    """Random bytes behind a valid image signature as [data] path: `check`
    answers exit 0 or one line naming the file, never a traceback."""
    sig = {"png": b"\x89PNG\r\n\x1a\n", "exr": b"\x76\x2f\x31\x01", "tif": b"II*\x00"}[suffix]
    name = f"r.{suffix}"
    (tmp_path / name).write_bytes(sig + tail)
    cfg = tmp_path / f"{experiment}.toml"
    cfg.write_text(f'experiment = "{experiment}"\n[data]\npath = "{name}"\ngain = 1.0\npixel_size_mm = 0.1\n'
                   + ('[fit]\nfree = ["delta_n", "axis_theta", "power"]\n' if experiment == "fit_beam_spot" else ""))
    rc, out, err = _call(["check", str(cfg)])
    if rc != 0:
        assert rc == 2 and len(err.splitlines()) == 1 and name in err and "Traceback" not in err, err
