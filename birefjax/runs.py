"""Run records: atomic outputs, provenance and timings.

The pieces live on lower floors so that the library can use them without the
run machinery: atomic writes (:mod:`birefjax.atomic`), provenance
(:mod:`birefjax.provenance`), stage timings (:mod:`birefjax.timing`) and the
in-process compile cache (:mod:`birefjax.cache`); this module holds the run
folder and the :class:`RunContext` an experiment receives, and re-exports the
first three.

A run is built in a temporary sibling directory and renamed into place only
when it succeeds, so a failed or interrupted run never touches an earlier
result, and an existing run directory is replaced only with ``overwrite``.
Every file written through :class:`RunContext` is itself atomic
(temp file + ``os.replace``).
"""

import dataclasses
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

from .atomic import atomic_path as atomic_path
from .atomic import atomic_write_bytes as atomic_write_bytes
from .atomic import atomic_write_text as atomic_write_text
from .atomic import umask_mode
from .errors import InputError
from .provenance import PACKAGES as PACKAGES
from .provenance import git_revision as git_revision
from .provenance import jax_environment as jax_environment
from .provenance import package_versions as package_versions
from .timing import Timings as Timings

# Moved to birefjax.cache / birefjax.timing (issue 24): importable from here
# for one release, with a DeprecationWarning.
_MOVED = {"compile_cached": "cache", "compile_cache_info": "cache", "time_jit": "timing", "run_compiled": "timing"}


def __getattr__(name):
    if name in _MOVED:
        import importlib
        import warnings

        warnings.warn(f"birefjax.runs.{name} moved to birefjax.{_MOVED[name]}.{name}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(f"birefjax.{_MOVED[name]}"), name)
    raise AttributeError(f"module 'birefjax.runs' has no attribute {name!r}")


def _json_default(x):
    if dataclasses.is_dataclass(x):
        return dataclasses.asdict(x)
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, set | tuple):
        return list(x)
    return str(x)


def to_json(obj) -> str:
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=True)


def atomic_write_json(path, obj) -> Path:
    return atomic_write_text(path, to_json(obj) + "\n")


@dataclasses.dataclass
class RunContext:
    """What an experiment's ``run(cfg, ctx)`` receives.

    - ``out_dir``: where to write outputs (a temp dir renamed on success);
    - ``final_dir``: where they will end up;
    - ``smoke``: the CI-sized variant was asked for;
    - ``config_path``: the config file (relative paths in it are relative to it);
    - ``timings``: stage timings written to run.json.
    """

    out_dir: Path
    final_dir: Path
    smoke: bool
    config_path: Path | None
    timings: Timings = dataclasses.field(default_factory=Timings)
    extra: dict = dataclasses.field(default_factory=dict)
    quiet: bool = False

    def path(self, name: str) -> Path:
        p = self.out_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_json(self, name: str, obj) -> Path:
        return atomic_write_json(self.path(name), obj)

    def write_text(self, name: str, text: str) -> Path:
        return atomic_write_text(self.path(name), text)

    def resolve(self, rel) -> Path:
        """A path from the config, relative to the config file's folder."""
        p = Path(rel)
        if p.is_absolute() or self.config_path is None:
            return p
        return (self.config_path.parent / p).resolve()

    def log(self, msg: str):
        if not self.quiet:
            print(msg, file=sys.stderr, flush=True)

    def progress(self, iterable, desc: str = "", total=None):
        """A tqdm progress bar on stderr (silent when quiet)."""
        from tqdm.auto import tqdm

        return tqdm(iterable, desc=desc, total=total, disable=self.quiet, file=sys.stderr, leave=False)


def base_record(argv, cfg, cfg_hash: str) -> dict:
    from .config import to_dict

    return {
        "argv": list(argv),
        "config": to_dict(cfg),
        "config_sha256": cfg_hash,
        "experiment": getattr(cfg, "experiment", None),
        "seed": getattr(cfg, "seed", None),
        "precision": getattr(cfg, "precision", None),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "versions": package_versions(),
        "git": git_revision(),
    }


def prepare_run_dir(final_dir: Path, overwrite: bool) -> Path:
    """Check the target and make a temporary sibling to build the run in."""
    final_dir = Path(final_dir)
    if final_dir.exists() and not overwrite:
        raise InputError(
            "run directory already exists; pass --overwrite to replace it or --out to choose another",
            path=final_dir,
        )
    if final_dir.exists() and not final_dir.is_dir():
        raise InputError("exists and is not a folder; give another --out", path=final_dir)
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.partial-", dir=final_dir.parent))
    os.chmod(tmp, umask_mode(0o777))  # mkdtemp's 0700 → what mkdir would give
    return tmp


def commit_run_dir(tmp_dir: Path, final_dir: Path):
    """Move the finished temp dir into place (replacing only when allowed,
    which :func:`prepare_run_dir` already checked)."""
    final_dir = Path(final_dir)
    if final_dir.exists():
        old = final_dir.with_name(f".{final_dir.name}.old-{os.getpid()}")
        os.replace(final_dir, old)
        os.replace(tmp_dir, final_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp_dir, final_dir)
