"""Arrays computed once per machine and reused by later processes.

Some evaluators precompute large tables at first use: the single-scattering
kernel grid (:mod:`birefjax.scatter.tables.single_part`) and the interpolation
grids of the Monte Carlo profile tables (:mod:`birefjax.scatter.tables.interp`,
:mod:`birefjax.scatter.tables.noise`). They cost seconds per process and
depend only on their inputs and on the code that computes them, so they are
kept as ``.npz`` files under ``$BIREFJAX_ARRAY_CACHE_DIR`` (default
``user_cache_root()/arrays``, beside the compiled programs of
:mod:`birefjax.cache`, never inside them).

A file is named by the SHA-256 of its key: the caller's inputs (values or
digests of arrays and files), the source text of the modules that compute
it, and the numpy and jax versions, so changed code or inputs never read a
stale entry. A missing, unreadable or mismatched file is rebuilt (the cache
only saves time, it is never a source of truth); files are written
atomically (temp file + rename), so processes that build the same entry at
once leave one whole file. ``BIREFJAX_CACHE=0`` turns it off, as it does the
compile cache.
"""

import hashlib
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes
from .cache import cache_disabled_by_env, user_cache_root

ENV_DIR = "BIREFJAX_ARRAY_CACHE_DIR"
SUBDIR = "arrays"


def array_cache_dir() -> Path | None:
    """The folder of the cached arrays, or None when caching is off."""
    if cache_disabled_by_env():
        return None
    env = os.environ.get(ENV_DIR)
    return Path(env).expanduser() if env else user_cache_root() / SUBDIR


def digest(*items) -> str:
    """SHA-256 (hex) of arrays (their dtype, shape and bytes), bytes and
    JSON-able values, in order."""
    h = hashlib.sha256()
    for x in items:
        if isinstance(x, np.ndarray):
            h.update(f"{x.dtype.str}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).tobytes())
        elif isinstance(x, bytes | bytearray):
            h.update(bytes(x))
        else:
            h.update(json.dumps(x, sort_keys=True, default=str).encode())
    return h.hexdigest()


def source_digest(*module_names) -> str:
    """Digest of the source files of the named modules (a package: every
    ``.py`` file under its folder)."""
    import importlib

    parts = []
    for name in module_names:
        mod = sys.modules.get(name) or importlib.import_module(name)
        path = Path(getattr(mod, "__file__", "") or "")
        files = sorted(path.parent.rglob("*.py")) if path.name == "__init__.py" else [path]
        for f in files:
            parts += [str(f.relative_to(path.parent)).encode(), f.read_bytes()]
    return digest(*parts)


def _versions():
    import jax

    return {"numpy": np.__version__, "jax": jax.__version__}


def cached_arrays(name: str, key, build) -> dict:
    """``build()`` (a dict of numpy arrays), read from the cache when an entry
    for ``key`` (JSON-able; with the versions of numpy and jax added) exists,
    else computed and stored. ``name`` prefixes the file name."""
    folder = array_cache_dir()
    if folder is None:
        return build()
    path = folder / f"{name}-{digest(key, _versions())[:32]}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception:  # missing or unreadable: rebuild
        pass
    out = build()
    try:
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in out.items()})
        atomic_write_bytes(path, buf.getvalue())
    except OSError:  # a read-only or full disk only costs the time
        pass
    return out
