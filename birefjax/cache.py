"""Persistent compilation cache: XLA programs compiled once are reused by
later processes.

This is JAX's own persistent cache (``jax_compilation_cache_dir``; entries
are keyed on the lowered program, compile options, XLA flags, backend and
the jax/jaxlib versions, so a changed program or version never reuses a
stale entry). birefjax only chooses its folder and lowers its thresholds so
that the many small programs of a run are cached too (JAX's default skips
programs that compile in under 1 s).

Where the compiled programs live (first match wins):

1. the ``path`` given to :func:`enable_cache`;
2. ``$JAX_COMPILATION_CACHE_DIR`` (JAX's own variable; CI sets it);
3. ``$XDG_CACHE_HOME/birefjax/jax-cache``, else ``~/.cache/birefjax/jax-cache``.

The ``jax-cache`` folder holds compiled programs only; other birefjax
caches (profile tables) live beside it, never in it, so
:func:`clear_cache` (``birefjax cache clear``) removes compiled programs and
nothing else.

The CLI turns the cache on for every run; a library user opts in with
``birefjax.enable_cache()``. Off switches: ``BIREFJAX_CACHE=0`` in the
environment (CLI and :func:`enable_cache`), or ``cache = false`` at the top
of a config (CLI).

Hit and miss counts come from JAX's monitoring events
``/jax/compilation_cache/compile_requests_use_cache`` (a compile that
consulted the cache) and ``/jax/compilation_cache/cache_hits`` (it was found
on disk), counted in this process from the moment the cache is enabled;
``misses`` = requests − hits (programs compiled afresh), ``written`` counts
the ``/jax/compilation_cache/cache_misses`` event (a miss stored to disk).

Beside the persistent cache, :func:`compile_cached` keeps the programs a
process compiled ahead of time, keyed on the function, its static arguments
and its arrays' shapes and dtypes, so new array values (material, light)
never recompile within a run (:func:`compile_cache_info` counts them).

This module imports only the standard library at load; JAX is imported when
a cache is enabled, a program compiled or the counts are read.
"""

import contextlib
import os
import threading
import time
from pathlib import Path

ENV_SWITCH = "BIREFJAX_CACHE"
JAX_ENV_DIR = "JAX_COMPILATION_CACHE_DIR"
SUBDIR = "jax-cache"
# The file names JAX's LRU file cache writes (jax/_src/lru_cache.py, jax 0.10):
# "<key>-cache" (the program), "<key>-atime" (access time), ".lockfile".
_ENTRY_SUFFIX = "-cache"
_OWN_SUFFIXES = ("-cache", "-atime")
# birefjax's own record of the hits and misses of CLI runs in this folder.
STATS_NAME = "birefjax-stats.json"
_OWN_NAMES = (".lockfile", STATS_NAME)

_EVENT_REQUEST = "/jax/compilation_cache/compile_requests_use_cache"
_EVENT_HIT = "/jax/compilation_cache/cache_hits"
_EVENT_WRITE = "/jax/compilation_cache/cache_misses"

_lock = threading.Lock()
_counts = {"requests": 0, "hits": 0, "written": 0}
_state = {"listener": False, "dir": None}


def cache_disabled_by_env() -> bool:
    """True when ``$BIREFJAX_CACHE`` is ``0``/``false``/``no``/``off``."""
    return os.environ.get(ENV_SWITCH, "").strip().lower() in ("0", "false", "no", "off")


def user_cache_root() -> Path:
    """``$XDG_CACHE_HOME/birefjax`` or ``~/.cache/birefjax`` (the folder that
    holds ``jax-cache`` and any other birefjax cache)."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "birefjax"


def default_cache_dir() -> Path:
    """The compiled-program folder used when no path is given:
    ``$JAX_COMPILATION_CACHE_DIR`` if set, else ``user_cache_root()/jax-cache``."""
    env = os.environ.get(JAX_ENV_DIR)
    if env:
        return Path(env).expanduser()
    return user_cache_root() / SUBDIR


def _listener(event: str, **kwargs):
    key = {_EVENT_REQUEST: "requests", _EVENT_HIT: "hits", _EVENT_WRITE: "written"}.get(event)
    if key is not None and _state["dir"] is not None:
        with _lock:
            _counts[key] += 1


def enable_cache(path=None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default
    :func:`default_cache_dir`) with no minimum compile time or entry size.

    Returns the folder, or ``None`` when ``$BIREFJAX_CACHE`` switches the
    cache off. Safe to call again (a different ``path`` re-points the cache;
    the counts restart). Imports JAX.
    """
    if cache_disabled_by_env():
        return None
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    return _use_folder(folder)


def _use_folder(folder: Path) -> Path:
    import jax
    from jax.experimental.compilation_cache import compilation_cache as jcc

    folder = folder.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    if not _state["listener"]:
        jax.monitoring.register_event_listener(_listener)
        _state["listener"] = True
    if _state["dir"] != folder or jax.config.jax_compilation_cache_dir != str(folder):
        # The cache object is built once per process on the first compile;
        # reset it so that a new folder takes effect.
        jcc.reset_cache()
        jax.config.update("jax_compilation_cache_dir", str(folder))
        reset_counts()
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _state["dir"] = folder
    return folder


def disable_cache():
    """Stop using the persistent cache in this process (counts stop), also
    one that ``$JAX_COMPILATION_CACHE_DIR`` turned on. Imports JAX."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as jcc

    jax.config.update("jax_compilation_cache_dir", None)
    jcc.reset_cache()
    _state["dir"] = None


@contextlib.contextmanager
def preserved_setting():
    """Restore this process's cache folder setting (on, with its folder, or
    off) when the block ends: for callers of the CLI's ``main`` in-process
    (tests), whose runs switch the cache. Imports JAX."""
    import jax

    before = jax.config.jax_compilation_cache_dir
    try:
        yield
    finally:
        if jax.config.jax_compilation_cache_dir != before:
            if before:
                _use_folder(Path(before))
            else:
                disable_cache()


def reset_counts():
    """Zero the hit/miss counts of this process (the CLI does so per run)."""
    with _lock:
        for k in _counts:
            _counts[k] = 0


def cache_dir() -> Path | None:
    """The folder in use by this process (``None``: not enabled here)."""
    return _state["dir"]


def cache_stats() -> dict:
    """``{"enabled", "dir", "hits", "misses", "requests", "written"}`` for
    this process since the cache was enabled."""
    with _lock:
        c = dict(_counts)
    return {
        "enabled": _state["dir"] is not None,
        "dir": str(_state["dir"]) if _state["dir"] is not None else None,
        "hits": c["hits"],
        "misses": max(0, c["requests"] - c["hits"]),
        "requests": c["requests"],
        "written": c["written"],
    }


def _own_files(folder: Path):
    if not folder.is_dir():
        return []
    return [
        p for p in folder.iterdir()
        if p.is_file() and not p.is_symlink()
        and (p.name.endswith(_OWN_SUFFIXES) or p.name in _OWN_NAMES)
    ]


def _read_stats(folder: Path) -> dict:
    import json

    try:
        d = json.loads((folder / STATS_NAME).read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def record_run_stats(folder, hits: int, misses: int, label: str = "") -> dict:
    """Add one run's hits and misses to the folder's ``birefjax-stats.json``
    (totals since the last clear, and the last run's). Best effort: a
    failure to write is ignored (the counts are also in the run's run.json)."""
    import json
    import time

    from .atomic import atomic_write_text

    folder = Path(folder)
    d = _read_stats(folder)
    d = {
        "runs": int(d.get("runs", 0)) + 1,
        "hits": int(d.get("hits", 0)) + int(hits),
        "misses": int(d.get("misses", 0)) + int(misses),
        "last": {"hits": int(hits), "misses": int(misses), "run": label,
                 "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
    }
    try:
        atomic_write_text(folder / STATS_NAME, json.dumps(d, indent=1) + "\n")
    except OSError:
        pass
    return d


def cache_info(path=None) -> dict:
    """``{"dir", "exists", "entries", "bytes", "runs", "hits", "misses",
    "last"}`` of a compiled-program folder (default
    :func:`default_cache_dir`): ``entries`` counts stored programs; the
    counts are those of the CLI runs recorded since the last clear."""
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    files = _own_files(folder)
    st = _read_stats(folder)
    return {
        "dir": str(folder),
        "exists": folder.is_dir(),
        "entries": sum(1 for p in files if p.name.endswith(_ENTRY_SUFFIX)),
        "bytes": sum(p.stat().st_size for p in files if p.name != STATS_NAME),
        "runs": st.get("runs", 0),
        "hits": st.get("hits", 0),
        "misses": st.get("misses", 0),
        "last": st.get("last"),
    }


def clear_cache(path=None) -> dict:
    """Delete the compiled programs in ``path`` (default
    :func:`default_cache_dir`): only the files JAX's file cache writes
    (``*-cache``, ``*-atime``, ``.lockfile``) and birefjax's record of their
    hits and misses (``birefjax-stats.json``) directly in that folder; any
    other file or folder there, and every other birefjax cache, is left
    alone. Returns ``{"dir", "removed", "bytes"}``."""
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    removed = freed = 0
    for p in _own_files(folder):
        size = p.stat().st_size
        try:
            p.unlink()
        except FileNotFoundError:
            continue
        freed += size
        removed += p.name.endswith(_ENTRY_SUFFIX)
    return {"dir": str(folder), "removed": removed, "bytes": freed}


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
