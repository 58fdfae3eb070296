"""Stage timings with compile and run kept apart.

:class:`Timings` is the named ledger a run records (``<stage>.compile_s``,
``<stage>.run_s``); :func:`time_jit` compiles through the in-process program
cache (:func:`birefjax.cache.compile_cached`) and times the run;
:func:`run_compiled` times an already compiled program.

Standard library only at load (JAX is imported when a program runs).
"""

import contextlib
import time

from .cache import compile_cached

__all__ = ["Timings", "run_compiled", "time_jit"]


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
