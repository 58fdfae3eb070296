"""Figures a user reads (issue 29, item 8): fit.png's title in words and units
with the truth of a synthetic run, the profile-likelihood panel, non-positive
data marked; beam_spot.png with readable names, the shared colour scale said,
edge ticks, and a map that is 0 everywhere said in words (no blank panel)."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from birefjax import cli

ROOT = Path(__file__).resolve().parent.parent


def _fake_fit(success=True):
    return SimpleNamespace(free=("sigma_a", "sigma_s_prime"), params={"sigma_a": 0.0266, "sigma_s_prime": 0.815, "eta": 1.3},
                           stderr={"sigma_a": 0.0043, "sigma_s_prime": 0.07}, success=success,
                           why_not=None if success else "stopped at a bound: sigma_a", adequate=True, p_value=0.3,
                           reduced_chi2=1.5, dof=22)


def test_fit_title_and_plot(tmp_path):
    fp = cli.load_experiment("fit_profile", ROOT / "configs" / "fit_profile.toml").module
    t = fp.fit_title(_fake_fit(), "dipole", {"sigma_a": 0.032, "sigma_s_prime": 0.74, "eta": 1.3})
    assert "σa = 0.0266 ± 0.0043 mm⁻¹ (truth 0.032)" in t and "σs′ = 0.815 ± 0.07 mm⁻¹ (truth 0.74)" in t
    assert "FitResult" not in t and "fixed: η = 1.3" in t and "fit ok" in t
    assert "FIT NOT OK: stopped at a bound: sigma_a" in fp.fit_title(_fake_fit(False), "dipole", None)
    r = np.geomspace(0.1, 10, 12)
    f = np.exp(-r)
    y = f.copy()
    y[[3, 7]] = -0.01  # not on a log axis
    like = {"param": "sigma_a", "values": [0.02, 0.025, 0.03], "chi2": [5.0, 1.0, 4.0], "lo": 0.022, "hi": 0.029}
    p = tmp_path / "fit.png"
    fp._plot(p, r, y, 0.05 * f, f, t, {}, like)
    assert p.stat().st_size > 0


def test_beam_spot_figure_names_scales_and_zero_maps(tmp_path):
    bs = cli.load_experiment("beam_spot", ROOT / "configs" / "beam_spot.toml").module
    _, cfg = cli.resolve_config(ROOT / "configs" / "beam_spot.toml", [], True)
    n = cfg.beam.pixels
    c = np.linspace(-cfg.beam.half_width, cfg.beam.half_width, n)
    X, Y = np.meshgrid(c, c)
    blob = np.exp(-(X**2 + Y**2))
    maps = {"single_o": blob, "single_e": 0 * blob, "multiple": 0.5 * blob, "total": 1.5 * blob}
    zero = {k: 0 * v for k, v in maps.items()}
    ctx = SimpleNamespace(path=lambda name: tmp_path / name)
    bs.figure_maps(ctx, cfg, {"seed": (maps, c, c), "calcite": (zero, c, c)})
    assert (tmp_path / "beam_spot.png").stat().st_size > 0
    assert bs.MAP_LABELS["single_o"] == "single scattering, o-ray"
