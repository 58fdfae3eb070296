"""The CLI and run records (issue 2): strict configs, exit codes, provenance,
atomic non-overwriting runs. The CLI is run in-process through ``main``,
except where start-up behaviour (no JAX import) is the point."""

import dataclasses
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


def _use_hello(monkeypatch, **members):
    """Make the CLI load the hello experiment with ``members`` replaced (its
    checked :class:`~birefjax.experiment.ExperimentSpec`, frozen)."""
    spec = dataclasses.replace(load_experiment("hello"), **members)
    monkeypatch.setattr("birefjax.cli.load_experiment", lambda *a, **k: spec)
    return spec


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
    assert rec["devices"]["available"] == len(rec["jax"]["devices"]) and rec["devices"]["processes"] == 1
    assert rec["devices"]["stages"] == {}  # hello runs no batched stage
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

    def boom(cfg, ctx):
        ctx.write_json("partial.json", {})
        raise RuntimeError("boom")

    _use_hello(monkeypatch, run=boom)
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


# ---- bad input refused early: `birefjax check` and `run` (issue 17) ----

import contextlib  # noqa: E402
import io  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402

import tomli_w  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

SHIPPED = sorted((ROOT / "configs").glob("*.toml"))


def _call(argv):
    """main(argv) in-process → (exit code, stdout, stderr); any exception
    other than SystemExit propagates (a traceback fails the test)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def _assert_ok_or_one_line(rc, out, err, path):
    if rc == 0:
        assert out.strip().startswith(f"ok: {path}") and err == ""
    else:
        assert rc == 2, (rc, err)
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("birefjax: error: "), err
        assert "Traceback" not in err


def _leaf_paths(d, prefix=()):
    for k, v in d.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _leaf_paths(v, prefix + (k,))


TOML_VALUES = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=False, width=32), max_size=4),
    st.lists(st.text(max_size=3), max_size=3),
    st.dictionaries(st.text(min_size=1, max_size=5), st.integers(), max_size=2),
    st.datetimes(),
)


@st.composite
def mutated_config(draw):
    """A shipped config with one mutation: a key dropped, a value of another
    type, a random number in a numeric field, or random bytes as the file."""
    src = draw(st.sampled_from(SHIPPED))
    kind = draw(st.sampled_from(["drop", "retype", "number", "bytes"]))
    if kind == "bytes":
        return src.name, kind, draw(st.binary(max_size=200))
    raw = tomllib.loads(src.read_text())
    paths = list(_leaf_paths(raw))
    if kind == "number":
        numeric = [p for p in paths if isinstance(_get(raw, p), int | float) and not isinstance(_get(raw, p), bool)]
        paths = numeric or paths
    path = draw(st.sampled_from(paths))
    parent = _get(raw, path[:-1])
    if kind == "drop":
        del parent[path[-1]]
    elif kind == "retype":
        parent[path[-1]] = draw(TOML_VALUES.filter(lambda v: type(v) is not type(parent[path[-1]])))
    else:
        parent[path[-1]] = draw(st.one_of(
            st.integers(min_value=-(2**63), max_value=2**63 - 1),
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from([0, -1, 0.0, -0.0, 1e-300, 1e300, 2**31]),
        ))
    return src.name, kind, tomli_w.dumps(raw).encode()


def _get(d, path):
    for p in path:
        d = d[p]
    return d


@pytest.fixture(scope="module")
def config_dir(tmp_path_factory):
    """The shipped configs copied (configs name each other by relative path)."""
    d = tmp_path_factory.mktemp("configs")
    for f in SHIPPED:
        shutil.copy(f, d / f.name)
    return d


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=mutated_config(), smoke=st.booleans())
def test_check_mutated_configs_exit_0_or_one_line(config_dir, case, smoke):
    """Random mutations of every shipped config through `birefjax check`:
    exit 0, or exit 2 with exactly one line on stderr; never a traceback."""
    name, kind, content = case
    path = config_dir / f"mutant-{name}"
    path.write_bytes(content)
    rc, out, err = _call(["check", str(path)] + (["--smoke"] if smoke else []))
    _assert_ok_or_one_line(rc, out, err, path)
    if kind == "bytes" and rc == 0:
        # random bytes that happen to be a valid config (e.g. empty) are
        # impossible: every config needs `experiment`
        pytest.fail("random bytes passed the check")


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), key=st.sampled_from(["scene.mesh", "data.path"]))
def test_random_bytes_as_data_files(config_dir, data, key):
    """A data file of random bytes named by a config: check answers exit 0
    or one line, never a traceback (content checks are the experiment's
    check_inputs hook; existence and readability are checked here)."""
    cfg = {"scene.mesh": "paper_cup.toml", "data.path": "fit_profile.toml"}[key]
    ext = {"scene.mesh": "obj", "data.path": "csv"}[key]
    (config_dir / f"random.{ext}").write_bytes(data)
    rc, out, err = _call(["check", str(config_dir / cfg), "--set", f"{key}=random.{ext}"])
    _assert_ok_or_one_line(rc, out, err, config_dir / cfg)


def test_check_every_shipped_config_and_missing_file(tmp_path):
    for f in SHIPPED:
        rc, out, err = _call(["check", str(f)])
        assert rc == 0 and out.strip().splitlines()[0] == f"ok: {f} ({tomllib.loads(f.read_text())['experiment']})", err
    rc, out, err = _call(["check", str(ROOT / "configs" / "paper_cup.toml"), "--set", "scene.mesh=gone.obj"])
    assert rc == 2 and err.count("\n") == 1 and "scene.mesh: file not found" in err and "gone.obj" in err
    rc, _, err = _call(["check", str(tmp_path / "none.toml")])
    assert rc == 2 and err.strip() == f"birefjax: error: {tmp_path / 'none.toml'}: config file not found"


@pytest.mark.parametrize(
    "content, overrides, words",
    [
        (bytes(range(128, 256)), [], "not UTF-8 text"),
        (HELLO.read_bytes(), ["medium.g=\"half\""], "medium.g: expected a number"),
        ((ROOT / "configs" / "paper_cup.toml").read_bytes(), ["scene.mesh=gone.obj"], "scene.mesh: file not found"),
    ],
)
def test_refused_run_leaves_no_folder(tmp_path, content, overrides, words):
    """A sample through `birefjax run`: refused with one line and exit 2,
    no output folder (nor a partial one) left behind."""
    cfg = tmp_path / "cfg" / "c.toml"
    cfg.parent.mkdir()
    cfg.write_bytes(content)
    outroot = tmp_path / "runs"
    outroot.mkdir()
    rc, out, err = _call(["run", str(cfg), "--quiet", "--out", str(outroot / "r")] + sum((["--set", o] for o in overrides), []))
    assert rc == 2 and len(err.splitlines()) == 1 and words in err
    assert list(outroot.iterdir()) == []


def test_estimate_memory_hook_refuses_before_any_folder(tmp_path, monkeypatch):
    """An experiment's estimate_memory(cfg) above this machine's available
    memory: one line naming the key, exit 2, no output folder."""
    from birefjax import cli

    _use_hello(monkeypatch, estimate_memory=lambda cfg: (math.inf, "camera.width"))
    rc, out, err = _call(["run", str(HELLO), "--quiet", "--out", str(tmp_path / "r")])
    assert rc == 2 and f"{HELLO}: camera.width: needs about inf GiB of memory" in err and len(err.splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    assert cli.available_memory_bytes() > 2**20
    _use_hello(monkeypatch, estimate_memory=lambda cfg: (1024, "camera.width"))
    assert _call(["check", str(HELLO)])[0] == 0


def test_image_too_large_for_memory_refused_naming_the_key(tmp_path):
    """camera.width = 1e9 (issue 17: an XLA out-of-memory traceback before):
    the image alone (1e9 × 256 px × 3 × 4 B = 3.07e12 B = 2861 GiB) cannot fit; one line
    naming the key, exit 2, no output folder, from check and run alike."""
    from birefjax import cli

    cup = ROOT / "configs" / "paper_cup.toml"
    for cmd in ("check", "run"):
        rc, out, err = _call([cmd, str(cup), "--set", "camera.width=1000000000", "--out", str(tmp_path / "r")][: 4 if cmd == "check" else None])
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert f"{cup}: camera.width: asks for an image of at least 2.86e+03 GiB" in err
    assert list(tmp_path.iterdir()) == []
    _, cfg = resolve_config(cup, ["camera.height=4096", "precision='float64'"], smoke=False)
    assert cli.image_memory_lower_bound(cfg) == (256 * 4096 * 3 * 8, "camera.height")


def test_xla_out_of_memory_is_one_line_and_leaves_no_folder(tmp_path, monkeypatch):
    """A real allocation failure inside a run (an 8 TiB array: XLA raises
    JaxRuntimeError RESOURCE_EXHAUSTED) ends as one line, exit 2, no output
    folder; any other runtime error still propagates."""
    import jax
    import jax.numpy as jnp


    def oom(cfg, ctx):
        ctx.write_json("partial.json", {})
        jnp.zeros((2**41,), jnp.float32).block_until_ready()

    _use_hello(monkeypatch, run=oom)
    rc, out, err = _call(["run", str(HELLO), "--quiet", "--out", str(tmp_path / "r")])
    assert rc == 2 and len(err.splitlines()) == 1 and "ran out of memory (RESOURCE_EXHAUSTED" in err
    assert list(tmp_path.iterdir()) == []
    _use_hello(monkeypatch, run=lambda cfg, ctx: (_ for _ in ()).throw(jax.errors.JaxRuntimeError("INTERNAL: other")))
    with pytest.raises(jax.errors.JaxRuntimeError):
        main(["run", str(HELLO), "--quiet", "--out", str(tmp_path / "r")])
    assert list(tmp_path.iterdir()) == []
