"""The persistent compilation cache (issue 17): a second process loads the
programs the first compiled; the off switches work; `cache clear` removes
compiled programs only.

The reference for "a hit" is JAX's own accounting: the monitoring events
``/jax/compilation_cache/cache_hits`` / ``compile_requests_use_cache``
(jax/_src/compiler.py) and the ``<key>-cache`` files its LRU file cache
writes (jax/_src/lru_cache.py); the subprocess runs are independent of the
counting code under test in that the file count is read from disk.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from birefjax import cache
from birefjax.cli import main

ROOT = Path(__file__).resolve().parent.parent
HELLO = ROOT / "configs" / "hello.toml"

PROGRAM = """
import json, sys
import birefjax
folder = birefjax.enable_cache(sys.argv[1] if len(sys.argv) > 1 else None)
import jax, jax.numpy as jnp
from birefjax import cache
f = jax.jit(lambda x: jnp.sin(x) * 2.0 + jnp.cumsum(x))
g = jax.jit(lambda x: (x[:, None] * x[None, :]).sum())
f(jnp.arange(7.0)).block_until_ready(); g(jnp.arange(5.0)).block_until_ready()
print(json.dumps({"folder": None if folder is None else str(folder), **cache.cache_stats()}))
"""


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if k not in (cache.JAX_ENV_DIR, cache.ENV_SWITCH)}
    env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONPATH=str(ROOT), **extra)
    return env


def _program(tmp_path, *args, **extra):
    out = subprocess.run(
        [sys.executable, "-c", PROGRAM, *args], env=_env(tmp_path, **extra),
        capture_output=True, text=True, check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture
def restore_cache_config():
    """In-process CLI runs switch the cache; give the rest of the session the
    setting it had (CI points JAX_COMPILATION_CACHE_DIR at a private folder)."""
    with cache.preserved_setting():
        yield


def test_second_process_hits_tiny_programs(tmp_path):
    """Two tiny jitted programs (far below JAX's default 1 s threshold):
    the first process writes them, the second loads all of them."""
    folder = tmp_path / "cc"
    first = _program(tmp_path, str(folder))
    assert first["enabled"] and Path(first["dir"]) == folder.resolve()
    assert first["misses"] >= 2 and first["hits"] == 0 and first["written"] >= 2
    on_disk = cache.cache_info(folder)["entries"]
    assert on_disk == first["written"]
    second = _program(tmp_path, str(folder))
    assert second["misses"] == 0 and second["hits"] == first["misses"]
    assert cache.cache_info(folder)["entries"] == on_disk


def test_default_folder_written_by_enable_cache(tmp_path):
    """With no path and no JAX variable, enable_cache() writes the programs
    to $XDG_CACHE_HOME/birefjax/jax-cache."""
    r = _program(tmp_path)
    assert Path(r["folder"]) == (tmp_path / "xdg" / "birefjax" / "jax-cache").resolve()
    assert cache.cache_info(r["folder"])["entries"] == r["written"] >= 2


def test_folder_precedence_and_env_switch(tmp_path, monkeypatch):
    """JAX_COMPILATION_CACHE_DIR wins over XDG_CACHE_HOME, which wins over
    ~/.cache; BIREFJAX_CACHE=0 makes enable_cache a no-op (no folder made)."""
    for var in (cache.JAX_ENV_DIR, cache.ENV_SWITCH, "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.default_cache_dir() == tmp_path / "home" / ".cache" / "birefjax" / "jax-cache"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # XDG spec: relative paths are invalid
    assert cache.default_cache_dir() == tmp_path / "home" / ".cache" / "birefjax" / "jax-cache"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.default_cache_dir() == tmp_path / "xdg" / "birefjax" / "jax-cache"
    monkeypatch.setenv(cache.JAX_ENV_DIR, str(tmp_path / "ci"))
    assert cache.default_cache_dir() == tmp_path / "ci"
    for off in ("0", "false", "OFF", "no"):
        monkeypatch.setenv(cache.ENV_SWITCH, off)
        assert cache.cache_disabled_by_env() and cache.enable_cache(tmp_path / "off") is None
    assert not (tmp_path / "off").exists()
    monkeypatch.setenv(cache.ENV_SWITCH, "1")
    assert not cache.cache_disabled_by_env()


def test_import_birefjax_does_not_import_jax():
    code = "import sys, birefjax; birefjax.enable_cache; assert 'jax' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.precision_pinned
def test_cli_second_run_reuses_programs(tmp_path):
    """`birefjax run` twice in fresh processes: the second run's run.json
    records hits and no misses, in the folder `cache info` reports."""
    env = _env(tmp_path)
    recs = []
    for i in range(2):
        out = tmp_path / f"run{i}"
        subprocess.run(
            [sys.executable, "-m", "birefjax.cli", "run", str(HELLO), "--smoke", "--quiet", "--out", str(out)],
            env=env, check=True, capture_output=True, text=True, cwd=tmp_path,
        )
        recs.append(json.loads((out / "run.json").read_text())["compilation_cache"])
    folder = tmp_path / "xdg" / "birefjax" / "jax-cache"
    assert recs[0]["enabled"] and Path(recs[0]["dir"]) == folder.resolve()
    assert recs[0]["entries_before"] == 0 and recs[0]["misses"] > 0 and recs[0]["written"] > 0
    assert recs[1]["hits"] > 0 and recs[1]["misses"] == 0
    assert recs[1]["hits"] == recs[0]["misses"]
    info = subprocess.run(
        [sys.executable, "-m", "birefjax.cli", "cache", "info"], env=env, check=True, capture_output=True, text=True,
    ).stdout
    assert str(folder) in info and f"{recs[0]['entries_after']} compiled programs" in info
    total = recs[0]["hits"] + recs[1]["hits"], recs[0]["misses"] + recs[1]["misses"]
    assert f"{total[0]} / {total[1]} over 2 runs" in info
    assert f"last run {recs[1]['hits']} / 0 ({HELLO} --smoke" in info


@pytest.mark.parametrize("switch", ["config", "env"])
def test_run_off_switches(tmp_path, monkeypatch, switch, restore_cache_config):
    """`cache = false` and BIREFJAX_CACHE=0 each switch the cache off, also
    one that JAX_COMPILATION_CACHE_DIR would turn on."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv(cache.JAX_ENV_DIR, str(tmp_path / "jcd"))
    args = ["run", str(HELLO), "--smoke", "--quiet", "--out", str(tmp_path / "r")]
    if switch == "config":
        args += ["--set", "cache=false"]
    else:
        monkeypatch.setenv(cache.ENV_SWITCH, "0")
    assert main(args) == 0
    rec = json.loads((tmp_path / "r" / "run.json").read_text())["compilation_cache"]
    assert rec["enabled"] is False and ("cache = false" if switch == "config" else "BIREFJAX_CACHE") in rec["off_by"]
    assert jax.config.jax_compilation_cache_dir is None
    assert not (tmp_path / "jcd").exists() and not (tmp_path / "xdg").exists()


def test_cache_key_not_in_config_hash():
    from birefjax.cli import resolve_config
    from birefjax.config import config_hash

    _, on = resolve_config(HELLO, [], smoke=False)
    _, off = resolve_config(HELLO, ["cache=false"], smoke=False)
    assert off.cache is False and config_hash(on) == config_hash(off)


def test_clear_removes_compiled_programs_only(tmp_path, capsys):
    """A real cache folder (written by a subprocess) plus a profile table and
    a run folder beside it and a stray file inside it: `cache clear` removes
    the compiled programs and nothing else."""
    root = tmp_path / "xdg" / "birefjax"
    folder = root / "jax-cache"
    _program(tmp_path, str(folder))
    n = cache.cache_info(folder)["entries"]
    assert n >= 2
    table = root / "tables" / "profile.npz"
    table.parent.mkdir(parents=True)
    table.write_bytes(b"table")
    stray = folder / "notes.txt"
    stray.write_text("mine")
    sub = folder / "runs" / "x-cache"
    sub.parent.mkdir()
    sub.write_text("a run, not a program")
    cache.record_run_stats(folder, 3, 1, "a run")
    assert cache.cache_info(folder)["hits"] == 3
    assert main(["cache", "clear", "--dir", str(folder)]) == 0
    assert f"removed {n} compiled programs" in capsys.readouterr().out
    assert cache.cache_info(folder)["entries"] == 0 and cache.cache_info(folder)["runs"] == 0
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "runs"]
    assert table.read_bytes() == b"table" and sub.read_text() == "a run, not a program"
    # a folder that does not exist: nothing to do, no error
    assert main(["cache", "clear", "--dir", str(tmp_path / "none")]) == 0
    assert "removed 0" in capsys.readouterr().out
