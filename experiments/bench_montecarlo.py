"""Benchmark: photons per second of the Monte Carlo slab walk (the MCML case).

Standard case (issue #5): n = 1.4, μa = 0.01, μs = 10 mm⁻¹, g = 0.9,
semi-infinite, normal pencil beam. Reported apart:

- ``compile_s``: a first call on ``batch × streams`` photons minus an
  identical second call (compile and tracing only);
- ``run_s`` and ``photons_per_s``: a second call on ``n_photons`` photons
  (wall clock), with the process CPU time (``photons_per_cpu_s``);
- baseline in the same run: ``experiments/_mc_baseline.c``, a single-threaded
  C walk with MCML's algorithm (gcc -O2, no fast-math) on ``c_photons``
  photons, as photons per CPU second, and the C diffuse reflectance as a
  physics cross-check. ``target_photons_per_s`` is the issue's target
  (2 × MCML's ≈5.5e3 photons/CPU-s); ``ratio_vs_c_2cores`` is our wall rate
  over twice the C rate per CPU second (what two perfectly used cores of the
  C code would give).

The machine is shared: the load average is recorded; ratios measured in one
run are what count.
"""

import dataclasses
import os
import shutil
import subprocess
import time
from pathlib import Path

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Photon counts and the walk's knobs."""

    n_photons: int = param(100_000, doc="photons of the timed JAX run", ge=1)
    batch: int = param(2048, doc="photon lanes per stream", ge=1)
    streams: int = param(2, doc="lane sets of the walk, split over the devices (a multiple of their count)", ge=1)
    flush_every: int = param(32, doc="transport steps between tally flushes", ge=1)
    c_photons: int = param(20_000, doc="photons of the C baseline (0 = skip)", ge=0)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.n_photons": 2048, "bench.batch": 512, "bench.c_photons": 1000}
# one XLA CPU device per core, so the walk's two streams run concurrently
HOST_DEVICES = True

TARGET = 1.1e4  # photons/s on 2 cores (issue #5)


def _c_baseline(ctx, n):
    src = Path(__file__).with_name("_mc_baseline.c")
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None or n == 0:
        return None
    exe = ctx.path("mc_baseline")
    subprocess.run([cc, "-O2", "-o", str(exe), str(src), "-lm"], check=True, capture_output=True)
    out = subprocess.run([str(exe), str(n)], check=True, capture_output=True, text=True).stdout.split()
    os.unlink(exe)
    photons, cpu_s, rd = int(out[0]), float(out[1]), float(out[2])
    return {"photons": photons, "cpu_s": cpu_s, "photons_per_cpu_s": photons / cpu_s, "total_reflectance": rd}


def run(cfg, ctx):
    import math

    import jax
    import numpy as np

    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab

    b = cfg.bench
    case = dict(medium=Medium(0.01, 10.0, 0.9, n_o=1.4), thickness=math.inf, r_edges=np.linspace(0.0, 5.0, 51))
    knobs = dict(batch=b.batch, streams=b.streams, flush_every=b.flush_every)
    key = jax.random.key(cfg.seed)
    load0 = os.getloadavg()

    # compile: first call minus an identical second call (same static setting)
    n_warm = min(b.batch * b.streams, b.n_photons)
    t0 = time.perf_counter()
    simulate_slab(key, n_photons=n_warm, **case, **knobs)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate_slab(key, n_photons=n_warm, **case, **knobs)
    compile_s = max(first_s - (time.perf_counter() - t0), 0.0)
    ctx.timings.add("walk.compile_s", compile_s)

    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_slab(jax.random.fold_in(key, 1), n_photons=b.n_photons, **case, **knobs, progress=not ctx.quiet and b.n_photons >= 200_000)
    run_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    ctx.timings.add("walk.run_s", run_s)

    c = _c_baseline(ctx, b.c_photons)
    out = {
        "case": "n=1.4, mu_a=0.01, mu_s=10 /mm, g=0.9, semi-infinite, normal pencil beam",
        "dtype": str(jax.numpy.zeros(()).dtype),
        "n_photons": b.n_photons,
        **knobs,
        "compile_s": compile_s,
        "run_s": run_s,
        "photons_per_s": b.n_photons / run_s,
        "photons_per_cpu_s": b.n_photons / cpu_s,
        "steps_per_photon": res.iterations * b.batch / b.n_photons,
        "total_reflectance": float(res.total_reflectance),
        "total_reflectance_stderr": float(res.total_reflectance_stderr),
        "energy_balance": float(res.energy_balance),
        "target_photons_per_s": TARGET,
        "meets_target": b.n_photons / run_s >= TARGET,
        "c_baseline": c,
        "ratio_vs_c_2cores": (b.n_photons / run_s) / (2 * c["photons_per_cpu_s"]) if c else None,
        "cpu_count": os.cpu_count(),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
    }
    ctx.write_json("bench_montecarlo.json", out)
    print(
        f"MC walk: {out['photons_per_s']:.0f} photons/s wall ({out['photons_per_cpu_s']:.0f} /CPU-s), "
        f"compile {compile_s:.1f} s, R = {out['total_reflectance']:.4f} ± {out['total_reflectance_stderr']:.4f}; "
        f"target {TARGET:.0f}/s; C baseline "
        + (f"{c['photons_per_cpu_s']:.0f} /CPU-s (R = {c['total_reflectance']:.4f})" if c else "skipped")
        + f"; load {load0[0]:.1f}"
    )
    return out
