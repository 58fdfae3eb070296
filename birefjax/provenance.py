"""Provenance of a computation: the git revision of the checkout, the
versions of the packages that shape results, and JAX's backend and flags.

Standard library only (JAX is imported by :func:`jax_environment` when
called), so any room may record where its output came from (a Monte Carlo
table, a run record) without importing the run machinery.
"""

import os
import subprocess
from pathlib import Path

__all__ = ["PACKAGES", "git_revision", "jax_environment", "package_versions"]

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
