"""The CLI and run records (issue 2): strict configs, exit codes, provenance,
atomic non-overwriting runs. The CLI is run in-process through ``main``,
except where start-up behaviour (no JAX import) is the point."""

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from birefjax import config as C
from birefjax.cli import load_experiment, main, resolve_config

ROOT = Path(__file__).resolve().parent.parent
HELLO = ROOT / "configs" / "hello.toml"


@pytest.fixture(autouse=True)
def _private_compile_cache(tmp_path_factory, monkeypatch):
    """In-process runs switch the compile cache on: keep it out of the user's
    ~/.cache (CI's JAX_COMPILATION_CACHE_DIR still wins) and give later tests
    the setting they had."""
    from birefjax import cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("xdg")))
    with cache.preserved_setting():
        yield


def test_help_does_not_import_jax():
    """`birefjax --help` must answer without starting JAX."""
    code = (
        "import sys\n"
        "from birefjax.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'jax' not in sys.modules, 'jax was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_run_writes_record_and_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(HELLO), "--out", str(out), "--quiet"]) == 0
    rec = json.loads((out / "run.json").read_text())
    for field in ("argv", "config", "config_sha256", "versions", "jax", "dtype", "seed", "git", "wall_s", "compile_s", "run_s", "timings"):
        assert field in rec, field
    assert rec["git"].keys() >= {"commit", "dirty"}
    assert rec["jax"]["backend"] and rec["jax"]["devices"]
    # config.resolved.toml reloads to the same hash
    mod = load_experiment("hello")
    raw = tomllib.loads((out / "config.resolved.toml").read_text())
    assert C.config_hash(C.build(mod.Config, raw)) == rec["config_sha256"]
    # a second run without --overwrite refuses and leaves the first untouched
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["run", str(HELLO), "--out", str(out), "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["run", str(HELLO), "--out", str(out), "--quiet", "--overwrite"]) == 0


def test_misspelled_key_exits_2_naming_it(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('experiment = "hello"\n[medium]\nsigma_aa = 1.0\n')
    assert main(["run", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "medium.sigma_aa" in err and str(bad) in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_negative_coefficient_exits_2_naming_field(tmp_path, capsys):
    assert main(["run", str(HELLO), "--set", "medium.sigma_a=-0.5", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "medium.sigma_a" in err and ">= 0" in err


def test_failed_run_leaves_no_directory(tmp_path, monkeypatch):
    """An exception inside the experiment must not leave a half-written run."""
    mod = load_experiment("hello")

    def boom(cfg, ctx):
        ctx.write_json("partial.json", {})
        raise RuntimeError("boom")

    monkeypatch.setattr(mod, "run", boom)
    monkeypatch.setattr("birefjax.cli.load_experiment", lambda *a, **k: mod)
    with pytest.raises(RuntimeError):
        main(["run", str(HELLO), "--out", str(tmp_path / "r"), "--quiet"])
    assert list(tmp_path.iterdir()) == []


def test_set_values_are_toml_typed():
    _, cfg = resolve_config(HELLO, ["medium.g=0.5", "seed=7", 'description="x y"'], smoke=False)
    assert cfg.medium.g == 0.5 and cfg.seed == 7 and cfg.description == "x y"
    assert isinstance(cfg.seed, int)


def test_unknown_experiment(tmp_path, capsys):
    bad = tmp_path / "e.toml"
    bad.write_text('experiment = "no_such_thing"\n')
    assert main(["run", str(bad)]) == 2
    assert "no_such_thing" in capsys.readouterr().err


def test_every_config_loads():
    """Every shipped config (and its smoke variant) validates against its schema."""
    for cfg_path in sorted((ROOT / "configs").glob("*.toml")):
        for smoke in (False, True):
            resolve_config(cfg_path, [], smoke=smoke)
