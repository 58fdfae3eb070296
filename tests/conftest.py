"""Shared test setup.

- Strict dtype promotion: implicit float32/float64 mixing raises.
- ``JAX_ENABLE_X64=1`` in the environment runs the suite in float64
  (``.ci/run`` runs both); accuracy tests that need float64 enable it via the
  ``x64`` fixture.
- Markers: ``slow`` (long), ``gpu`` (skipped without an accelerator),
  ``precision_pinned`` (computes the same whatever ``JAX_ENABLE_X64`` says:
  added here to every test that takes the ``x64`` or ``dtype`` fixture, and
  set by hand on in-process CLI runs, which take x64 from their config;
  ``.ci/run``'s float64 pass leaves these out, its float32 pass runs them).
- The CLI runs that tests make in-process use the persistent compilation
  cache; unless ``JAX_COMPILATION_CACHE_DIR`` names one (CI does), it goes to
  a private temporary folder, never the user's ``~/.cache/birefjax``.
"""

import os
import tempfile

import jax
import pytest

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="birefjax-test-cache-")

jax.config.update("jax_numpy_dtype_promotion", "strict")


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
