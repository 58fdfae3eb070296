"""Run records: atomic outputs, provenance and timings.

A run is built in a temporary sibling directory and renamed into place only
when it succeeds, so a failed or interrupted run never touches an earlier
result, and an existing run directory is replaced only with ``overwrite``.
Every file written through :class:`RunContext` is itself atomic
(temp file + ``os.replace``).
"""

import contextlib
import dataclasses
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .errors import InputError
from .io.atomic import atomic_path as atomic_path
from .io.atomic import atomic_write_bytes as atomic_write_bytes
from .io.atomic import atomic_write_text as atomic_write_text
from .io.atomic import umask_mode

PACKAGES = (
    "birefjax",
    "jax",
    "jaxlib",
    "equinox",
    "optimistix",
    "lineax",
    "numpy",
    "colour-science",
    "matplotlib",
    "OpenEXR",
    "trimesh",
)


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


def package_versions() -> dict:
    from importlib import metadata

    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_revision(where=None) -> dict:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout
    holding ``where`` (default: this package's source)."""
    where = Path(where or Path(__file__).resolve().parent)
    try:
        sha = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout
        return {"commit": sha, "dirty": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def jax_environment() -> dict:
    import jax

    return {
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "default_float": str(jax.numpy.zeros(()).dtype),
        "prng_impl": str(jax.config.jax_default_prng_impl),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS"),
    }


class Timings:
    """Named stage timings; compile and run are kept apart by convention
    (``<stage>.compile_s`` and ``<stage>.run_s``)."""

    def __init__(self):
        self.values: dict[str, float] = {}

    def add(self, name: str, seconds: float):
        self.values[name] = self.values.get(name, 0.0) + float(seconds)

    @contextlib.contextmanager
    def timed(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def total(self, suffix: str) -> float:
        return sum(v for k, v in self.values.items() if k.endswith(suffix))


# The ahead-of-time compile cache: one per process, keyed by
# (function, static arguments, array shapes/dtypes, compiler options).
_COMPILED: dict = {}
_COMPILE_STATS = {"hits": 0, "misses": 0, "compile_s": 0.0}


def compile_cached(fn, *args, compiler_options=None, **kw):
    """Ahead-of-time compile ``fn(*args, **kw)`` once, keyed.

    Array leaves of ``(args, kw)`` are traced, everything else is static
    (as ``equinox.filter_jit`` splits them). The compiled program is cached
    on (``fn``, the static parts, the arrays' shapes and dtypes,
    ``compiler_options``, the x64 flag), so new array values (material, light) never
    recompile. Returns ``(call, compile_s)``: ``call()`` runs the program
    on these arguments; ``compile_s`` is the lowering + compile time, 0.0
    when the program came from the cache. Hits, misses and total compile
    time: :func:`compile_cache_info`.
    """
    import equinox as eqx
    import jax

    dyn, stat = eqx.partition((args, kw), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(stat)
    sig = tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves(dyn))
    opts = dict(compiler_options or {})
    # x64 changes how Python scalars and weak types lower: part of the key.
    key = (fn, treedef, tuple(leaves), sig, tuple(sorted(opts.items())), bool(jax.config.jax_enable_x64))
    compile_s = 0.0
    compiled = _COMPILED.get(key)
    if compiled is None:
        def program(dyn):
            a, k = eqx.combine(dyn, stat)
            return fn(*a, **k)

        t0 = time.perf_counter()
        compiled = jax.jit(program).lower(dyn).compile(compiler_options=opts or None)
        compile_s = time.perf_counter() - t0
        _COMPILED[key] = compiled
        _COMPILE_STATS["misses"] += 1
        _COMPILE_STATS["compile_s"] += compile_s
    else:
        _COMPILE_STATS["hits"] += 1
    return (lambda: compiled(dyn)), compile_s


def compile_cache_info() -> dict:
    """``{"programs", "hits", "misses", "compile_s"}`` of :func:`compile_cached`
    in this process."""
    return {"programs": len(_COMPILED), **_COMPILE_STATS}


def time_jit(fn, *args, name: str | None = None, timings: Timings | None = None, repeat: int = 1,
             compiler_options=None):
    """Compile ``fn(*args)`` through :func:`compile_cached` and run it.

    Returns ``(output, compile_s, run_s)`` with the run time the best of
    ``repeat`` blocked calls (``compile_s`` = 0 when the program was cached).
    If ``timings`` and ``name`` are given, records ``name.compile_s`` and
    ``name.run_s``.
    """
    call, compile_s = compile_cached(fn, *args, compiler_options=compiler_options)
    return run_compiled(lambda *_: call(), compile_s=compile_s, name=name, timings=timings, repeat=repeat)


def run_compiled(compiled, *args, compile_s: float = 0.0, name: str | None = None,
                 timings: Timings | None = None, repeat: int = 1):
    """Run an already compiled program ``repeat`` times (blocked) and return
    ``(output, compile_s, best run_s)``; records both in ``timings`` when
    ``name`` is given (``compile_s`` = 0 for a cached program)."""
    import jax

    best = float("inf")
    out = None
    for _ in range(max(1, repeat)):
        t1 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t1)
    if timings is not None and name:
        timings.add(f"{name}.compile_s", compile_s)
        timings.add(f"{name}.run_s", best)
    return out, compile_s, best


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
