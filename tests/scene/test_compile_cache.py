"""birefjax.cache.compile_cached: one keyed ahead-of-time compile cache.

Reference: the values of ``jax.jit(f)`` (JAX's own dispatch) on the same
inputs; a second call with new values and the same shapes must not compile
(compile_s = 0, a cache hit), a new shape, static value or compiler option
must.
"""

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.cache import compile_cache_info, compile_cached
from birefjax.timing import time_jit


def _poly(x, scale, *, power):
    return scale * x**power


def test_hits_and_misses():
    x = jnp.linspace(0.0, 1.0, 7)
    before = compile_cache_info()
    call, c1 = compile_cached(_poly, x, jnp.asarray(2.0), power=3)
    np.testing.assert_allclose(np.asarray(call()), np.asarray(jax.jit(_poly, static_argnames="power")(x, 2.0, power=3)), rtol=1e-6)
    call2, c2 = compile_cached(_poly, x + 1.0, jnp.asarray(0.5), power=3)
    assert c1 > 0 and c2 == 0.0
    np.testing.assert_allclose(np.asarray(call2()), 0.5 * np.asarray(x + 1.0) ** 3, rtol=1e-6)
    _, c3 = compile_cached(_poly, x, jnp.asarray(2.0), power=2)  # new static value
    _, c4 = compile_cached(_poly, x[:3], jnp.asarray(2.0), power=3)  # new shape
    _, c5 = compile_cached(_poly, x, jnp.asarray(2.0), power=3, compiler_options={"xla_backend_optimization_level": 0})
    assert min(c3, c4, c5) > 0
    after = compile_cache_info()
    assert after["misses"] - before["misses"] == 4 and after["hits"] - before["hits"] == 1


def test_time_jit_records_compile_and_run_apart():
    from birefjax.timing import Timings

    t = Timings()
    f = lambda x: jnp.sin(x) ** 2  # noqa: E731
    x = jnp.linspace(0.0, 3.0, 5)
    out, c1, r1 = time_jit(f, x, name="s", timings=t)
    _, c2, _ = time_jit(f, x * 2, name="s", timings=t)
    np.testing.assert_allclose(np.asarray(out), np.sin(np.asarray(x)) ** 2, rtol=1e-6)
    assert c1 > 0 and c2 == 0.0 and r1 >= 0
    assert t.values["s.compile_s"] == c1
