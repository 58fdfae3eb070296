"""Benchmark: the batched entry points on 1 and 2 devices of this machine, one run.

The CLI gives the process one XLA CPU device per core (``HOST_DEVICES``:
``--xla_force_host_platform_device_count``, two on this 2-core machine). Each
workload runs with ``devices=1`` and ``devices=2`` (:mod:`birefjax.parallel`),
compiled once (the first call, reported apart as ``compile_s``), then timed on
a second call with the same shapes (``run_s``, best of ``repeat``):

- fits: ``birefjax.fit.fit_profiles`` on ``n_profiles`` synthetic dipole
  profiles (σa, σs′ log-uniform, η fixed, Gaussian noise) → fits/s; equality:
  the largest relative and σ-scaled parameter difference between the two
  counts (the partitioned program rounds differently: not bitwise);
- Monte Carlo: ``birefjax.montecarlo.simulate_slab`` (semi-infinite slab,
  ``streams`` lane sets, the same on both counts) → photons/s; equality: the
  tallies bitwise (the same key and lane sets give the same walk).

The ratio 2-device / 1-device is measured in the same process. Two forced host
devices share the machine's two cores: the 1-device run already uses both for
large fusions (XLA's intra-op threads), so the gain is what the split adds to
that. Outputs: ``bench_devices.json`` and a printout.
"""

import dataclasses
import time

from birefjax.config import ExperimentConfig, param, section

HOST_DEVICES = True


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Workload sizes."""

    n_profiles: int = param(1024, doc="dipole profiles fitted per call", ge=1)
    n_points: int = param(32, doc="radial samples per profile", ge=4)
    chunk_size: int = param(128, doc="lanes per vmapped chunk of the fit", ge=1)
    n_photons: int = param(100_000, doc="photons per Monte Carlo call", ge=1)
    batch: int = param(2048, doc="photon lanes per lane set", ge=1)
    streams: int = param(2, doc="Monte Carlo lane sets (a multiple of both device counts)", ge=1)
    repeat: int = param(2, doc="timed calls per case (best kept)", ge=1)
    device_counts: tuple[int, ...] = param((1, 2), doc="device counts compared (each ≤ the devices present)", nonempty=True)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.n_profiles": 64, "bench.chunk_size": 16, "bench.n_photons": 4096, "bench.batch": 256, "bench.repeat": 1}
# out["loadavg"]: the 1-minute load average before and after (the machine is shared)


def _timed(call, repeat):
    t0 = time.perf_counter()
    first = call()
    compile_and_run = time.perf_counter() - t0
    best, out = float("inf"), first
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = call()
        best = min(best, time.perf_counter() - t0)
    return first, out, compile_and_run, best


def run(cfg, ctx):
    import math

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import scatter
    from birefjax.fit import fit_profiles
    from birefjax.montecarlo import simulate_slab

    b = cfg.bench
    present = len(jax.local_devices())
    counts = [d for d in b.device_counts if d <= present]
    rng = np.random.default_rng(cfg.seed)
    r = np.geomspace(0.05, 20.0, b.n_points)
    sa = np.exp(rng.uniform(math.log(0.003), math.log(0.3), b.n_profiles))
    sp = np.exp(rng.uniform(math.log(0.5), math.log(3.0), b.n_profiles))
    dt = jnp.zeros(()).dtype
    prof = jax.jit(jax.vmap(lambda a, s: scatter.profile("dipole")(jnp.asarray(r, dt), a, s, 1.3)))
    clean = np.asarray(prof(jnp.asarray(sa, dt), jnp.asarray(sp, dt)), np.float64)
    R = clean * (1 + 0.02 * rng.standard_normal(clean.shape))
    sigma = 0.02 * clean

    import os

    out = {"loadavg_before": os.getloadavg()[0], "devices_present": present, "device_counts": counts, "fits": {}, "montecarlo": {}}
    fits = {}
    for d in counts:
        call = lambda d=d: fit_profiles(r, R, sigma, fixed={"eta": 1.3}, chunk_size=b.chunk_size, devices=d)
        _, res, first, best = _timed(call, b.repeat)
        fits[d] = res
        ctx.timings.add(f"fit.d{d}.compile_s", max(first - best, 0.0))
        ctx.timings.add(f"fit.d{d}.run_s", best)
        out["fits"][str(d)] = {"n_devices": res.n_devices, "compile_s": max(first - best, 0.0), "run_s": best,
                               "fits_per_s": b.n_profiles / best, "success": int(res.success.sum())}
        ctx.log(f"fits on {d} device(s): {b.n_profiles / best:.0f} fits/s, first call {first:.1f} s")
    mc = {}
    kw = dict(sigma_a=0.01, sigma_s=1.0, g=0.8, eta=1.4, thickness=math.inf, r_edges=np.geomspace(0.01, 20, 21),
              map_pixels=8, batch=b.batch, streams=b.streams, progress=False)
    for d in counts:
        warm = lambda d=d: simulate_slab(jax.random.key(cfg.seed), n_photons=b.batch * b.streams, devices=d, **kw)
        t0 = time.perf_counter()
        warm()  # compiles the chunk program of this device count
        first = time.perf_counter() - t0
        call = lambda d=d: simulate_slab(jax.random.key(cfg.seed + 1), n_photons=b.n_photons, devices=d, **kw)
        best = float("inf")
        for _ in range(b.repeat):
            t0 = time.perf_counter()
            res = call()
            best = min(best, time.perf_counter() - t0)
        mc[d] = res
        ctx.timings.add(f"montecarlo.d{d}.compile_s", first)
        ctx.timings.add(f"montecarlo.d{d}.run_s", best)
        out["montecarlo"][str(d)] = {"n_devices": res.n_devices, "n_streams": res.n_streams, "compile_and_warm_s": first,
                                     "run_s": best, "photons_per_s": b.n_photons / best}
        ctx.log(f"Monte Carlo on {d} device(s): {b.n_photons / best:.0f} photons/s, compile + warm-up {first:.1f} s")
    if len(counts) >= 2:
        lo, hi = counts[0], counts[-1]
        a, c = fits[lo], fits[hi]
        ok = a.success & c.success
        out["fits"]["speedup"] = out["fits"][str(hi)]["fits_per_s"] / out["fits"][str(lo)]["fits_per_s"]
        out["fits"]["max_rel_diff"] = max(float(np.max(np.abs(c.params[k][ok] / a.params[k][ok] - 1), initial=0)) for k in a.params)
        out["fits"]["max_diff_over_stderr"] = max(float(np.max(np.abs(c.params[k][ok] - a.params[k][ok]) / a.stderr[k][ok], initial=0))
                                                   for k in a.params)
        out["fits"]["bitwise_equal"] = all(np.array_equal(a.params[k], c.params[k]) for k in a.params)
        m0, m1 = mc[lo], mc[hi]
        out["montecarlo"]["speedup"] = out["montecarlo"][str(hi)]["photons_per_s"] / out["montecarlo"][str(lo)]["photons_per_s"]
        out["montecarlo"]["bitwise_equal"] = bool(
            all(np.array_equal(getattr(m0, f), getattr(m1, f)) for f in ("profile_values", "surface_map", "total_reflectance", "absorbed")))
    out["loadavg_after"] = os.getloadavg()[0]
    ctx.write_json("bench_devices.json", out)
    for d in counts:
        f, m = out["fits"][str(d)], out["montecarlo"][str(d)]
        print(f"{d} device(s): {f['fits_per_s']:9.0f} fits/s (compile {f['compile_s']:.1f} s), "
              f"{m['photons_per_s']:9.0f} photons/s (compile+warm {m['compile_and_warm_s']:.1f} s)")
    if len(counts) >= 2:
        print(f"speedup {counts[-1]} vs {counts[0]}: fits ×{out['fits']['speedup']:.2f}, photons ×{out['montecarlo']['speedup']:.2f}; "
              f"fits equal to {out['fits']['max_rel_diff']:.1e} rel ({out['fits']['max_diff_over_stderr']:.1e} σ), "
              f"Monte Carlo bitwise equal: {out['montecarlo']['bitwise_equal']}")
    return out

