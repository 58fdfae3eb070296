"""The fit_profile experiment through the CLI: bad data → exit 2 with one
line; a good CSV → fitted_medium.toml that loads back as a MediumConfig."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from birefjax import cli
from birefjax.config import build

ROOT = Path(__file__).resolve().parents[2]


def _config(tmp_path, data_path, extra=""):
    cfg = tmp_path / "fit.toml"
    cfg.write_text(f'experiment = "fit_profile"\n[data]\npath = "{data_path}"\n[fit]\nfixed = {{ eta = 1.3 }}\n{extra}')
    return cfg


@pytest.mark.parametrize(
    "text, what",
    [("r,R\n0.1,1\n0.2,1\n0.3,1\n", "missing header with units"),
     ("r_mm,R_per_mm2\n0.3,1\n0.2,1\n0.1,1\n", "strictly increasing")],
)
def test_bad_data_exit_2(tmp_path, capsys, monkeypatch, text, what):
    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(ROOT / "experiments"))
    bad = tmp_path / "meas.csv"
    bad.write_text(text)
    rc = cli.main(["run", str(_config(tmp_path, "meas.csv")), "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "meas.csv" in err[0] and what in err[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_fit_from_csv_round_trip(tmp_path, monkeypatch):
    """Noise-free dipole data for Skin1 red written as CSV → the fit returns
    σa, σs′ to 1e-3 and the TOML's [medium] table builds a MediumConfig."""
    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(ROOT / "experiments"))
    import jax.numpy as jnp

    from birefjax.fit import Profile, save_profile_csv
    from birefjax.scatter import dipole_profile
    from birefjax.scene import MediumConfig

    r = np.geomspace(0.1, 20, 30)
    y = np.asarray(dipole_profile(jnp.asarray(r), 0.032, 0.74, 1.3), np.float64)
    save_profile_csv(tmp_path / "meas.csv", Profile(r, y, 0.01 * y))
    rc = cli.main(["run", str(_config(tmp_path, "meas.csv")), "--out", str(tmp_path / "run"), "--quiet"])
    assert rc == 0
    rep = json.loads((tmp_path / "run" / "fit_report.json").read_text())
    assert rep["success"] and rep["message"].startswith("successful")
    np.testing.assert_allclose([rep["params"]["sigma_a"], rep["params"]["sigma_s_prime"]], [0.032, 0.74], rtol=1e-3)
    raw = tomllib.loads((tmp_path / "run" / "fitted_medium.toml").read_text())
    med = build(MediumConfig, raw["medium"])
    np.testing.assert_allclose(med.sigma_a[0], rep["params"]["sigma_a"])
    assert (tmp_path / "run" / "fit.png").stat().st_size > 0


@pytest.mark.precision_pinned
def test_inadequate_fit_is_reported(tmp_path, capsys, monkeypatch):
    """The dipole fitted to a transport profile (the tables, η = 1.4, g = 0,
    r 0.3–8 mm, 0.5 % errors): the CLI line, fit_report.json and the TOML
    header say that the model does not describe the data and suggest the
    tabulated model; the [medium] table is still written (marked)."""
    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(ROOT / "experiments"))
    cfg = tmp_path / "fit.toml"
    cfg.write_text('experiment = "fit_profile"\n[synthetic]\nmodel = "mc_table_total"\nsigma_a = 0.02\nsigma_s_prime = 1.0\n'
                   'eta = 1.4\nr_min = 0.3\nr_max = 8.0\nn_points = 24\nrel_sigma = 0.005\n'
                   '[fit]\nmodel = "dipole"\nfixed = { eta = 1.4 }\nprofile_param = ""\n')
    rc = cli.main(["run", str(cfg), "--out", str(tmp_path / "run")])
    assert rc == 0
    err = capsys.readouterr().err
    assert any("WARNING" in ln and "does not describe the data" in ln and "mc_table_total" in ln for ln in err.splitlines())
    rep = json.loads((tmp_path / "run" / "fit_report.json").read_text())
    assert rep["adequate"] is False and rep["chi2_p_value"] < 1e-3
    assert "not the parameters' uncertainty" in rep["adequacy_note"]
    text = (tmp_path / "run" / "fitted_medium.toml").read_text()
    assert "adequate=False" in text and "# WARNING: the model 'dipole' does not describe the data" in text
    assert "sigma_a" in tomllib.loads(text)["medium"]
