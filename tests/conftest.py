"""Shared test setup.

- Strict dtype promotion: implicit float32/float64 mixing raises.
- ``JAX_ENABLE_X64=1`` in the environment runs the suite in float64
  (``.ci/run`` runs both); accuracy tests that need float64 enable it via the
  ``x64`` fixture.
- Markers: ``slow`` (long), ``gpu`` (skipped without an accelerator),
  ``precision_pinned`` (computes the same whatever ``JAX_ENABLE_X64`` says:
  added here to every test that takes the ``x64`` or ``dtype`` fixture, and
  set by hand on in-process CLI runs, which take x64 from their config;
  ``.ci/run``'s float64 pass leaves these out, its float32 pass runs them);
  ``single_pass`` (checks that do not depend on the precision being float64:
  two code paths of the package compared with each other at the default
  precision, e.g. tree vs dense gather, dispersive vs per-band render, batch
  vs loop, Δn = 0 vs the isotropic renderer, set by hand; and every test of
  the CLI/config/cache/IO/export/plot modules in ``SINGLE_PASS_MODULES``:
  CI runs them in the float32 pass only, the float64 pass is for accuracy).
- The CLI runs that tests make in-process use the persistent compilation
  cache; unless ``JAX_COMPILATION_CACHE_DIR`` names one (CI does), it goes to
  a private temporary folder, never the user's ``~/.cache/birefjax``. That
  folder is made once per ``pytest`` run and shared by its xdist workers
  (they inherit the controller's environment), as are the array cache
  beneath it and JAX's persistent cache of every test's programs (JAX's
  own threshold: programs that compile in ≥ 1 s), as CI shares its folder:
  a program or precomputed array one worker made, another loads.
"""

import os
import tempfile

# The suite is compile-bound (hundreds of small programs, each compiled once):
# XLA's CPU backend at optimisation level 0 compiles them faster, and the
# tests' programs run on small shapes. Measured on this 2-core machine
# (2026-12-25, CPU seconds of two compile-heavy and two Monte Carlo test
# sets): 90 → 60 s and 85 → 61 s. The numerics are the same IEEE
# arithmetic (no fast math either way). BIREFJAX_TEST_XLA_OPT=default keeps
# XLA's default level (CI's float64 pass uses it, so the optimised build is
# tested too). Set before JAX starts its backend; the xdist workers and the
# CLI subprocesses inherit it.
if os.environ.get("BIREFJAX_TEST_XLA_OPT", "0") != "default" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402
import pytest

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    # (the xdist workers, started later, inherit both variables and skip this)
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="birefjax-test-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(os.environ["XDG_CACHE_HOME"], "birefjax", "jax-cache")
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])

jax.config.update("jax_numpy_dtype_promotion", "strict")


SINGLE_PASS_MODULES = {"test_cli.py", "test_config.py", "test_cache.py", "test_experiments.py", "test_export.py",
                       "test_viz.py", "test_layering.py", "test_exr.py"}


def pytest_collection_modifyitems(config, items):
    has_gpu = any(d.platform != "cpu" for d in jax.devices())
    skip_gpu = pytest.mark.skip(reason="needs an accelerator")
    pinned = pytest.mark.precision_pinned
    for item in items:
        if "gpu" in item.keywords and not has_gpu:
            item.add_marker(skip_gpu)
        # A test that sets its own precision (the x64 or dtype fixture)
        # computes the same in the float32 and the float64 pass.
        if {"x64", "dtype"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pinned)
        if item.path.name in SINGLE_PASS_MODULES:
            item.add_marker(pytest.mark.single_pass)


@pytest.fixture
def key():
    """A fixed PRNG key: every stochastic test is reproducible."""
    return jax.random.key(20261213)


@pytest.fixture(autouse=True)
def _restore_x64():
    """A CLI run in-process sets jax's x64 flag from its config's precision
    (float32 by default): restore the session's flag after every test, so a
    ``JAX_ENABLE_X64=1`` run stays in float64 for the tests that follow."""
    old = jax.config.jax_enable_x64
    yield
    if jax.config.jax_enable_x64 != old:
        jax.config.update("jax_enable_x64", old)


@pytest.fixture
def x64():
    """Run a test in float64 and restore the previous flag afterwards."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", old)


@pytest.fixture(params=["float32", "float64"])
def dtype(request):
    """Each dtype in turn (float64 under a temporary x64 flag)."""
    import jax.numpy as jnp

    old = jax.config.jax_enable_x64
    if request.param == "float64":
        jax.config.update("jax_enable_x64", True)
    try:
        yield jnp.dtype(request.param)
    finally:
        jax.config.update("jax_enable_x64", old)
