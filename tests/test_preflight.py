"""`check` refuses what `run` would, before heavy work (issue 29).

The property: for generated configs, ``check`` exits 2 exactly when ``run``
exits 2 before its first compiled program ("heavy work": the first JAX trace,
caught with a ``jax.monitoring`` listener that stops the run), and then the
error is the only line on stderr and no run folder is left. A refusal that
only ``run`` makes (e.g. inside the experiment, after the "running →" line),
or one that ``check`` makes and ``run`` does not, fails it.
"""

import contextlib
import io
import tempfile
from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from birefjax import cli

ROOT = Path(__file__).resolve().parent.parent
CUP = ROOT / "configs" / "paper_cup.toml"


class _Stopped(BaseException):
    """Raised from inside the run at its first JAX trace (not an Exception: no handler swallows it)."""


_ARMED = [False]


def _stop_at_first_trace(event, duration, **kw):
    if _ARMED[0] and "trace" in event:
        _ARMED[0] = False
        raise _Stopped(event)


jax.monitoring.register_event_duration_secs_listener(_stop_at_first_trace)


def _cli(args):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main([str(a) for a in args])
        except _Stopped:
            rc = "stopped"
    return rc, err.getvalue()


def run_until_heavy(args):
    """``birefjax run ARGS`` in-process, stopped at its first JAX trace."""
    jax.clear_caches()  # every example traces afresh (the in-memory caches would skip the trace)
    _ARMED[0] = True
    try:
        return _cli(["run", *args])
    finally:
        _ARMED[0] = False


OVERRIDES = st.fixed_dictionaries({
    "render.profile": st.sampled_from(['"dipole"', '"mc_table"', '"pbd"', '"no_such_profile"']),
    "medium.g": st.sampled_from(["0.0", "0.5", "0.99"]),
    "medium.n_o": st.sampled_from(["1.61", "1.3", "2.5"]),
    "medium.sigma_s": st.sampled_from(["[0.7]", "[0.0]"]),
    "medium.sigma_a": st.sampled_from(["[0.014]", "[0.0]"]),
    "run.devices": st.sampled_from(["0", "1", "64"]),
})


@pytest.mark.precision_pinned
@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
@given(OVERRIDES)
def test_check_refuses_exactly_what_run_refuses(over):
    sets = [a for k, v in over.items() for a in ("--set", f"{k}={v}")]
    rc_check, err_check = _cli(["check", CUP, "--smoke", *sets])
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        rc_run, err_run = run_until_heavy([CUP, "--smoke", "--quiet", "--out", out, *sets])
        assert (rc_check == 2) == (rc_run == 2), (over, rc_check, err_check, rc_run, err_run)
        if rc_run == 2:
            assert len(err_run.strip().splitlines()) == 1 and err_run.startswith("birefjax: error: "), err_run
            assert err_run == err_check
            assert not out.exists() and not list(Path(d).iterdir())
        else:
            assert rc_run == "stopped", (rc_run, err_run)


# ----------------------------------------------------------------- one item each: one line, exit 2, no folder

CONFIGS = ROOT / "configs"


def _one_line_refusal(args, *needles):
    rc, err = _cli(args)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("birefjax: error: "), (rc, err)
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def _write_truth(path, **over):
    import numpy as np

    n = 4
    z = dict(face_exitance=np.ones(n), face_exitance_errors=np.ones(n), single_face_exitance=np.ones(n),
             single_face_exitance_errors=np.ones(n), centroids=np.zeros((n, 3)), normals=np.ones((n, 3)),
             areas=np.ones(n), n_photons=10, delta_n=0.03)
    z.update(over)
    np.savez(path, **{k: v for k, v in z.items() if v is not None})
    return path


@pytest.mark.parametrize("case, needle", [
    ("truncated", "BadZipFile"), ("no_delta_n", "no delta_n"), ("nan_delta_n", "delta_n = nan"),
    ("other_delta_n", "delta_n = 0.5"), ("shapes", "disagree in shape"),
])
def test_broken_truth_file_is_refused_by_check(tmp_path, case, needle):
    """Item 3: ``check`` opens ``cup.truth_file`` and checks its fields."""
    import numpy as np

    p = tmp_path / "truth.npz"
    if case == "truncated":
        _write_truth(p)
        p.write_bytes(p.read_bytes()[:80])
    else:
        over = {"no_delta_n": {"delta_n": None}, "nan_delta_n": {"delta_n": np.nan}, "other_delta_n": {"delta_n": 0.5},
                "shapes": {"areas": np.ones(3)}}[case]
        _write_truth(p, **over)
    (tmp_path / "paper_cup.toml").write_text((CONFIGS / "paper_cup.toml").read_text())
    cfg = tmp_path / "sa.toml"
    cfg.write_text('experiment = "speed_accuracy"\n[beam]\nenabled = false\n[bands]\nenabled = false\n'
                   '[cup]\nconfig = "paper_cup.toml"\ntruth_file = "truth.npz"\n')
    _one_line_refusal(["check", cfg], "cup.truth_file", needle)
    _write_truth(p)  # a good one passes
    assert _cli(["check", cfg])[0] == 0


def test_a_failing_section_fails_the_run(tmp_path, monkeypatch):
    """Item 3: an experiment part that fails (RunFailed) ends the run with one
    line and exit 1, and no run folder is kept."""
    exp = tmp_path / "experiments"
    exp.mkdir()
    (exp / "fails.py").write_text(
        "import dataclasses\nfrom birefjax.config import ExperimentConfig\nfrom birefjax.errors import RunFailed\n"
        "@dataclasses.dataclass(frozen=True)\nclass Config(ExperimentConfig):\n    pass\n"
        "def run(cfg, ctx):\n    raise RunFailed('fails: the cup section failed (KeyError: x)')\n")
    monkeypatch.setenv("BIREFJAX_EXPERIMENTS", str(exp))
    cfg = tmp_path / "f.toml"
    cfg.write_text('experiment = "fails"\ncache = false\n')
    rc, err = _cli(["run", cfg, "--quiet", "--out", tmp_path / "run"])
    assert rc == 1 and len(err.strip().splitlines()) == 1 and "cup section failed" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["experiments", "f.toml"]  # no run, no partial folder
    src = (ROOT / "experiments" / "speed_accuracy.py").read_text()
    assert "cup_error" not in src and "RunFailed" in src  # the cup section no longer swallows its failure


@pytest.mark.parametrize("sets, key", [
    (["render.profile=\"mc_table\"", "medium.g=0.99"], "medium.g"),
    (["render.profile=\"mc_table\"", "medium.n_o=2.5"], "medium.n_o"),
    (["render.profile=\"mc_table\"", "medium.delta_n=0.5"], "medium.delta_n"),
    (["render.profile=\"no_such\""], "render.profile"),
])
def test_tabulated_profile_off_its_grid_is_refused(sets, key):
    """Item 4 (and 6: profile names): no silent clamping of g, η in the renderer."""
    _one_line_refusal(["check", CONFIGS / "paper_cup.toml", *[a for s in sets for a in ("--set", s)]], key)


@pytest.mark.parametrize("sets, key", [
    (["render.thickness=\"local\"", "render.slab_profile=\"mc_table\"", "medium.g=0.95"], "medium.g"),
    (["render.thickness=\"local\"", "render.slab_profile=\"mc_table\"", "medium.n_o=2.5"], "medium.n_o"),
    (["render.thickness=\"local\"", "render.slab_profile=\"no_such\""], "render.slab_profile"),
])
def test_slab_tables_off_their_grid_are_refused(sets, key):
    """Issue 25: the slab profile "mc_table" (g in [0, 0.9] on the slab grid, 0.95 is on the
    half-space grid only) refuses g, η off the slab tables, one line naming the key."""
    line = _one_line_refusal(["check", CONFIGS / "paper_cup.toml", *[a for s in sets for a in ("--set", s)]], key)
    assert ("slab table grid" in line) or ("unknown slab profile" in line), line


def test_beam_spot_media_are_checked_too():
    _one_line_refusal(["check", CONFIGS / "beam_spot.toml", "--set", 'beam.profile="mc_table"', "--set",
                       "calcite.g=0.97"], "calcite.g", "profile table grid")


@pytest.mark.parametrize("config, sets, key", [
    ("profile_tables.toml", ["check.albedo_prime=[1.5]"], "check.albedo_prime[0]"),
    ("paper_cup.toml", ["medium.sigma_a=[0.0]", "medium.sigma_s=[0.0]"], "medium.sigma_s"),
    ("paper_cup.toml", ["run.devices=4096"], "run.devices"),
    ("paper_cup.toml", ["render.gather_accuracy=5"], "render.gather_accuracy"),
    ("beam_spot.toml", ["montecarlo.n_photons=1000000000000"], "montecarlo.n_photons"),
    ("hello.toml", ["=1"], "--set"),
])
def test_impossible_values_are_refused(config, sets, key):
    """Items 5–7: one line naming the key, before anything runs."""
    _one_line_refusal(["check", CONFIGS / config, *[a for s in sets for a in ("--set", s)]], key)


def test_check_estimates_the_monte_carlo_time():
    err = io.StringIO()
    out = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        assert cli.main(["check", str(CONFIGS / "beam_spot.toml"), "--set", "montecarlo.n_photons=1000000000"]) == 0
    assert "Monte Carlo: 1e+09 photons" in out.getvalue() and "days" in out.getvalue()


def test_cache_dir_must_be_a_folder(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    _one_line_refusal(["cache", "info", "--dir", f], "--dir", "not a folder")


def test_corrupt_table_in_the_tables_folder_is_refused(tmp_path):
    """Item 7: never rebuilt over without a word."""
    (tmp_path / "tabs").mkdir()
    (tmp_path / "tabs" / "g0.00_eta1.00.npz").write_text("not a table")
    cfg = tmp_path / "pt.toml"
    cfg.write_text((CONFIGS / "profile_tables.toml").read_text())
    _one_line_refusal(["check", cfg, "--set", 'tables.folder="tabs"'], "g0.00_eta1.00.npz", "delete it")
    _one_line_refusal(["check", cfg, "--set", 'tables.build=false', "--set", "check.n_photons=10", "--set",
                       'check.folder="nowhere"'], "check.folder")


def test_mesh_messages_count_from_one():
    import numpy as np

    from birefjax.errors import InputError
    from birefjax.geometry import validate_mesh
    from birefjax.geometry.mesh import Mesh

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 7]], np.int32)
    with pytest.raises(InputError, match="face 3 refers to vertex 8 but the mesh has 4 vertices"):
        validate_mesh(Mesh(v, f))


def _spot(tmp_path, image, name="spot.exr", **kw):
    from birefjax.fit import load_beam_spot
    from birefjax.io import write_exr

    p = write_exr(tmp_path / name, image, {"pixel_size_mm": 0.05}) if isinstance(image, dict) else image
    return load_beam_spot(p, center_px=(4.0, 4.0), sigma=1.0, **kw)


def test_spot_images_without_signal_or_with_colour_are_refused(tmp_path):
    """Items 5–7: an all-negative image, a dark level above the signal, an
    all-zero image, and an RGB image whose channels differ (no silent R)."""
    import numpy as np
    from PIL import Image

    from birefjax.errors import InputError

    rows, cols = np.indices((9, 9))
    blob = np.exp(-((rows - 4.0) ** 2 + (cols - 4.0) ** 2) / 4.0)
    with pytest.raises(InputError, match="no pixel above the dark level"):
        _spot(tmp_path, {"Y": -blob})
    with pytest.raises(InputError, match="no pixel above the dark level.*dark_level = 2"):
        _spot(tmp_path, {"Y": blob}, dark_level=2.0)
    with pytest.raises(InputError, match="0 everywhere"):
        _spot(tmp_path, {"Y": 0 * blob})
    rgb = np.stack([blob * 200, blob * 100, blob * 50], axis=-1).astype(np.uint8)
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    with pytest.raises(InputError, match="colour image .*give the channel"):
        _spot(tmp_path, tmp_path / "rgb.png", pixel_size_mm=0.05)
    grey = np.repeat((blob * 200).astype(np.uint8)[..., None], 3, axis=-1)
    Image.fromarray(grey).save(tmp_path / "grey.png")
    assert _spot(tmp_path, tmp_path / "grey.png", pixel_size_mm=0.05).meta["channel"] == "R"  # R = G = B: no ambiguity


def test_a_bad_data_file_is_refused_before_jax_loads(tmp_path):
    """Item 7: a NaN in a profile is refused by run and check without importing JAX."""
    import subprocess
    import sys

    (tmp_path / "p.csv").write_text("r_mm,R_per_mm2,sigma_per_mm2\n0.1,1.0,0.1\n0.2,nan,0.1\n0.3,0.5,0.1\n0.4,0.3,0.1\n")
    cfg = tmp_path / "fp.toml"
    cfg.write_text('experiment = "fit_profile"\n[data]\npath = "p.csv"\n')
    code = ("import sys; from birefjax import cli; rc = cli.main(sys.argv[1:]); "
            "print('jax' in sys.modules, rc)")
    for cmd in (["check", str(cfg)], ["run", str(cfg), "--out", str(tmp_path / "o")]):
        p = subprocess.run([sys.executable, "-c", code, *cmd], capture_output=True, text=True, cwd=ROOT, timeout=120,
                           env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
        assert p.stdout.split() == ["False", "2"], (p.stdout, p.stderr)
        assert p.stderr.strip().count("\n") == 0 and "R has a non-finite value (nan) at point 2" in p.stderr
    assert not (tmp_path / "o").exists()


def test_run_folder_and_files_respect_the_umask(tmp_path):
    """Item 7: a run folder is what mkdir gives (0755 under umask 022), its files what open gives (0644)."""
    import os

    old = os.umask(0o022)
    try:
        rc, err = _cli(["run", CONFIGS / "hello.toml", "--quiet", "--out", tmp_path / "run", "--set", "cache=false"])
    finally:
        os.umask(old)
    assert rc == 0, err
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "run" / "run.json").stat().st_mode & 0o777 == 0o644


def test_an_error_is_not_glued_to_a_progress_bar():
    """Item 6: an open (leave=False) bar is closed, clearing its line, before the error line."""
    from tqdm import tqdm

    buf = io.StringIO()
    bar = tqdm(range(10), file=buf, leave=False, desc="tables")
    next(iter(bar))
    cli._close_progress_bars()
    assert len(tqdm._instances) == 0
    assert buf.getvalue().rstrip(" ").endswith("\r")  # the bar's line is blanked: the next print starts clean
