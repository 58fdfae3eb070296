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
  tallies bitwise (the same key and lane sets give the same walk);
- tree gather: ``birefjax.render.gather_tree`` through the interaction lists
  (``plan_tree_gather``, built once on the host, timed apart) of
  ``tree_queries`` points against ``tree_samples`` samples on a 20 mm sphere
  (the seed material's classical dipole, constants hoisted, quadrupole far
  field, ε default), the lists' query blocks split over the devices →
  queries/s; equality: bitwise;
- cup: the multiple-scattering stage of the default cup scene at
  ``cup_width``² (``render.gather = "tree"``, samples derived from the
  medium), ``birefjax.render.render_image(devices=d)`` on the same
  visibility and irradiance → the gather stage's run time; equality: the
  multiple-scattering image bitwise.

A size of 0 skips that workload (``n_profiles``, ``n_photons``,
``tree_samples``, ``cup_width``).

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

    n_profiles: int = param(1024, doc="dipole profiles fitted per call (0: skip the fits)", ge=0)
    n_points: int = param(32, doc="radial samples per profile", ge=4)
    chunk_size: int = param(128, doc="lanes per vmapped chunk of the fit", ge=1)
    n_photons: int = param(100_000, doc="photons per Monte Carlo call (0: skip the Monte Carlo)", ge=0)
    batch: int = param(2048, doc="photon lanes per lane set", ge=1)
    streams: int = param(2, doc="Monte Carlo lane sets (a multiple of both device counts)", ge=1)
    repeat: int = param(2, doc="timed calls per case (best kept)", ge=1)
    tree_samples: int = param(131072, doc="sphere samples of the tree gather (0: skip it)", ge=0)
    tree_queries: int = param(4096, doc="shading points of the tree gather", ge=1)
    cup_width: int = param(96, doc="cup image side for the gather stage (0: skip it)", ge=0)
    device_counts: tuple[int, ...] = param((1, 2), doc="device counts compared (each ≤ the devices present)", nonempty=True)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.n_profiles": 64, "bench.chunk_size": 16, "bench.n_photons": 4096, "bench.batch": 256, "bench.repeat": 1,
         "bench.tree_samples": 4096, "bench.tree_queries": 256, "bench.cup_width": 16}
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
    import os

    import jax

    b = cfg.bench
    present = len(jax.local_devices())
    counts = [d for d in b.device_counts if d <= present]
    out = {"loadavg_before": os.getloadavg()[0], "devices_present": present, "device_counts": counts}
    if b.n_profiles:
        out["fits"] = _fits(cfg, ctx, counts)
    if b.n_photons:
        out["montecarlo"] = _montecarlo(cfg, ctx, counts, math)
    if b.tree_samples:
        out["tree"] = _tree(cfg, ctx, counts)
    if b.cup_width:
        out["cup"] = _cup(cfg, ctx, counts)
    out["loadavg_after"] = os.getloadavg()[0]
    ctx.write_json("bench_devices.json", out)
    lo, hi = (counts[0], counts[-1]) if len(counts) >= 2 else (None, None)
    row = {  # per workload: how one device count's record prints
        "fits": lambda f: f"{f['fits_per_s']:9.0f} fits/s (compile {f['compile_s']:.1f} s)",
        "montecarlo": lambda m: f"{m['photons_per_s']:9.0f} photons/s (compile+warm {m['compile_and_warm_s']:.1f} s)",
        "tree": lambda t: f"tree gather {t['run_s']:.3f} s (compile {t['compile_s']:.1f} s)",
        "cup": lambda c: f"cup gather stage {c['gather_run_s']:.3f} s (compile {c['gather_compile_s']:.1f} s)",
    }
    for d in counts:
        print(f"{d} device(s): " + ", ".join(fmt(out[k][str(d)]) for k, fmt in row.items() if k in out))
    if lo is not None:
        parts = []
        if "fits" in out:
            parts.append(f"fits ×{out['fits']['speedup']:.2f} (equal to {out['fits']['max_rel_diff']:.1e} rel, "
                         f"{out['fits']['max_diff_over_stderr']:.1e} σ)")
        if "montecarlo" in out:
            parts.append(f"photons ×{out['montecarlo']['speedup']:.2f} (bitwise {out['montecarlo']['bitwise_equal']})")
        for k in ("tree", "cup"):
            if k in out:
                parts.append(f"{k} gather ×{out[k]['speedup']:.2f} (bitwise {out[k]['bitwise_equal']}, "
                             f"max rel diff {out[k]['max_rel_diff']:.1e})")
        print(f"speedup {hi} vs {lo}: " + "; ".join(parts))
    return out


def _fits(cfg, ctx, counts):
    import math

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import scatter
    from birefjax.fit import fit_profiles

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    r = np.geomspace(0.05, 20.0, b.n_points)
    sa = np.exp(rng.uniform(math.log(0.003), math.log(0.3), b.n_profiles))
    sp = np.exp(rng.uniform(math.log(0.5), math.log(3.0), b.n_profiles))
    dt = jnp.zeros(()).dtype
    prof = jax.jit(jax.vmap(lambda a, s: scatter.profile("dipole")(jnp.asarray(r, dt), a, s, 1.3)))
    clean = np.asarray(prof(jnp.asarray(sa, dt), jnp.asarray(sp, dt)), np.float64)
    R = clean * (1 + 0.02 * rng.standard_normal(clean.shape))
    sigma = 0.02 * clean
    out, fits = {}, {}
    for d in counts:
        call = lambda d=d: fit_profiles(r, R, sigma, fixed={"eta": 1.3}, chunk_size=b.chunk_size, devices=d)
        _, res, first, best = _timed(call, b.repeat)
        fits[d] = res
        ctx.timings.add(f"fit.d{d}.compile_s", max(first - best, 0.0))
        ctx.timings.add(f"fit.d{d}.run_s", best)
        out[str(d)] = {"n_devices": res.n_devices, "compile_s": max(first - best, 0.0), "run_s": best,
                       "fits_per_s": b.n_profiles / best, "success": int(res.success.sum())}
        ctx.log(f"fits on {d} device(s): {b.n_profiles / best:.0f} fits/s, first call {first:.1f} s")
    if len(counts) >= 2:
        lo, hi = counts[0], counts[-1]
        a, c = fits[lo], fits[hi]
        ok = a.success & c.success
        out["speedup"] = out[str(hi)]["fits_per_s"] / out[str(lo)]["fits_per_s"]
        out["max_rel_diff"] = max(float(np.max(np.abs(c.params[k][ok] / a.params[k][ok] - 1), initial=0)) for k in a.params)
        out["max_diff_over_stderr"] = max(float(np.max(np.abs(c.params[k][ok] - a.params[k][ok]) / a.stderr[k][ok], initial=0))
                                          for k in a.params)
        out["bitwise_equal"] = all(np.array_equal(a.params[k], c.params[k]) for k in a.params)
    return out


def _montecarlo(cfg, ctx, counts, math):
    import jax
    import numpy as np

    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab

    b = cfg.bench
    out, mc = {}, {}
    kw = dict(medium=Medium(0.01, 1.0, 0.8, n_o=1.4), thickness=math.inf, r_edges=np.geomspace(0.01, 20, 21),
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
        out[str(d)] = {"n_devices": res.n_devices, "n_streams": res.n_streams, "compile_and_warm_s": first,
                       "run_s": best, "photons_per_s": b.n_photons / best}
        ctx.log(f"Monte Carlo on {d} device(s): {b.n_photons / best:.0f} photons/s, compile + warm-up {first:.1f} s")
    if len(counts) >= 2:
        lo, hi = counts[0], counts[-1]
        m0, m1 = mc[lo], mc[hi]
        out["speedup"] = out[str(hi)]["photons_per_s"] / out[str(lo)]["photons_per_s"]
        out["bitwise_equal"] = bool(
            all(np.array_equal(getattr(m0, f), getattr(m1, f)) for f in ("profile_values", "surface_map", "total_reflectance", "absorbed")))
    return out


def _tree(cfg, ctx, counts):
    """gather_tree through its interaction lists, the query blocks split over d devices."""
    import math

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import (
        build_sample_tree,
        gather_compiler_options,
        gather_tree,
        plan_tree_gather,
    )
    from birefjax.scatter import dipole_optical, dipole_optical_constants

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    dt = jnp.zeros(()).dtype
    sphere = lambda n: (lambda v: 20.0 * v / np.linalg.norm(v, axis=1, keepdims=True))(rng.standard_normal((n, 3)))
    sn, qn = sphere(b.tree_samples), sphere(b.tree_queries)
    w = jnp.asarray(rng.uniform(0.5, 1.5, b.tree_samples) * (4 * math.pi * 400.0 / b.tree_samples), dt)
    q = jnp.asarray(qn, dt)
    tree = build_sample_tree(sn, dtype=dt)
    t0 = time.perf_counter()
    plan = plan_tree_gather(qn, tree)
    plan_s = time.perf_counter() - t0
    # the seed material's classical dipole (σa = 0.014, σs′ = 0.7 mm⁻¹, η = 1.61), constants hoisted
    scale, st, mu, zv = dipole_optical_constants(*(jnp.asarray(v, dt) for v in (0.014, 0.7, 1.61)))
    prof = lambda r: scale * dipole_optical((r * st) ** 2, mu, zv)
    out, res = {"n_samples": b.tree_samples, "n_queries": b.tree_queries, "plan_s": plan_s,
                "query_block": plan.query_block, "blocks_per_bucket": [int(x.shape[0]) for x in plan.slots]}, {}
    for d in counts:
        fn = lambda q, tree, w, plan, d=d: gather_tree(q, tree, w, prof, plan=plan, devices=d)
        t0 = time.perf_counter()
        c = jax.jit(fn).lower(q, tree, w, plan).compile(compiler_options=gather_compiler_options() or None)
        compile_s = time.perf_counter() - t0
        res[d], _, _, best = _timed(lambda c=c: jax.block_until_ready(c(q, tree, w, plan)), b.repeat)
        ctx.timings.add(f"tree.d{d}.compile_s", compile_s)
        ctx.timings.add(f"tree.d{d}.run_s", best)
        out[str(d)] = {"compile_s": compile_s, "run_s": best, "queries_per_s": b.tree_queries / best}
        ctx.log(f"tree gather on {d} device(s): {best:.3f} s, compile {compile_s:.1f} s")
    if len(counts) >= 2:
        lo, hi = counts[0], counts[-1]
        out["speedup"] = out[str(lo)]["run_s"] / out[str(hi)]["run_s"]
        a, c = np.asarray(res[lo], np.float64), np.asarray(res[hi], np.float64)
        out["bitwise_equal"] = bool(np.array_equal(a, c))
        out["max_rel_diff"] = float(np.max(np.abs(c - a)) / np.max(np.abs(a)))
    return out


def _cup(cfg, ctx, counts):
    """The default cup's multiple-scattering stage (tree gather) on d devices."""
    import numpy as np

    from birefjax.config import build
    from birefjax.render import render_image
    from birefjax.scene import SceneSections, build_scene, render_settings
    from birefjax.timing import Timings

    b = cfg.bench
    raw = {"experiment": "bench_devices", "camera": {"width": b.cup_width, "height": b.cup_width},
           "render": {"gather": "tree", "single": False, "specular": False, "check_recompile": False}}
    sc = build(SceneSections, raw)
    scene, info = build_scene(sc)
    st = render_settings(sc.render, sc.medium.delta_n)
    out, img, cache = {"width": b.cup_width, "n_samples": info["n_samples"]}, {}, {}
    for d in counts:
        best, compile_s = float("inf"), 0.0
        for k in range(1 + b.repeat):  # the first call compiles
            t = Timings()
            o = render_image(scene, st, timings=t, devices=d, visibility=cache.get("visibility"), irradiance=cache.get("irradiance"))
            cache["visibility"], cache["irradiance"] = o["visibility"], o["irradiance"]
            if k == 0:
                compile_s = t.values.get("gather.compile_s", 0.0)
            else:
                best = min(best, t.values["gather.run_s"])
        img[d] = o
        ctx.timings.add(f"cup.d{d}.gather.compile_s", compile_s)
        ctx.timings.add(f"cup.d{d}.gather.run_s", best)
        out[str(d)] = {"gather_compile_s": compile_s, "gather_run_s": best, "n_visible": int(o["n_visible"]),
                       "gather_method": o["gather_method"]}
        ctx.log(f"cup {b.cup_width}² gather stage on {d} device(s): {best:.3f} s, compile {compile_s:.1f} s")
    if len(counts) >= 2:
        lo, hi = counts[0], counts[-1]
        out["speedup"] = out[str(lo)]["gather_run_s"] / out[str(hi)]["gather_run_s"]
        a, c = (np.asarray(img[k]["multiple"], np.float64) for k in (lo, hi))
        out["bitwise_equal"] = bool(np.array_equal(a, c))
        out["max_rel_diff"] = float(np.max(np.abs(c - a)) / np.max(np.abs(a)))
    return out
