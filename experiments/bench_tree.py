"""Benchmark: the hierarchical gather (``render.gather_tree``) against the dense one.

Run: ``birefjax run configs/bench_tree.toml`` (``--smoke`` for CI).

Points: ``n_queries`` shading points and M = 2^15 … 2^20 sample points,
uniform on a sphere of ``radius`` mm; weights = area per sample × a uniform
random irradiance in [0.5, 1.5); the seed material's classical dipole
(Jensen et al. 2001; σa = 0.014, σs′ = 0.7 mm⁻¹, η = 1.61), its material
constants hoisted out of the pair loop for both paths. In one run, per M:

- ``tree``: ``gather_tree`` at the default accuracy (Jensen & Buhler 2002
  §4 criterion, quadrupole far field) over the interaction lists of these
  points (``plan_tree_gather``, host, timed apart as ``plan_s``; the same
  lists serve every new weight or material), compiled like the dense path
  with ``gather_compiler_options()`` (YNNPACK fusion off), compile (AOT)
  apart from the best-of-``repeat`` run; ``build_s`` is the host-side tree
  build.
- ``dense``: ``gather_dipole`` compiled as the renderer compiles it
  (``gather_compiler_options()``), on whole sample rows (``chunk_samples``
  = M: the fastest dense path on this CPU; the scanned 65536-blocks the
  renderer uses above 65536 samples ran ~10× slower here). Where
  M > ``dense_max_samples`` it is timed on the first ``error_queries``
  queries only and its time for all queries is extrapolated from that
  measured pairs/s at the same M (``dense_extrapolated: true``).
- error: relative L2 of tree vs dense over the first ``error_queries``
  queries (all queries where dense ran on all).
- ``cup`` (``cup_width`` > 0): the multiple-scattering stage of the default
  cup scene (seed material, ``birefjax.scene.build_scene``) rendered with
  ``render.gather = "dense"`` and ``"tree"`` (both over the lit samples
  only, ``birefjax.render.gather_plan``) for each of ``cup_samples``
  (0 = the count derived from the medium): gather compile and run time,
  relative L2 of the two images over the visible pixels.

Then the slope of log(run time) against log(M) (least squares; dense is
1.0), and at M = ``knob_samples`` the error/time curve of the accuracy knob
ε. The machine is shared: the load average is recorded before and after, and
only ratios from this run should be compared.
"""

import dataclasses
import math
import os
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Sizes, accuracy knob and repetitions."""

    n_queries: int = param(2048, doc="shading points N (fixed while M grows)", ge=1)
    sample_counts: tuple[int, ...] = param(
        (32768, 65536, 131072, 262144, 524288, 1048576), doc="sample counts M", ge=16, nonempty=True
    )
    radius: float = param(20.0, doc="sphere radius, mm", gt=0)
    dense_max_samples: int = param(131072, doc="largest M where the dense gather runs on all queries", ge=1)
    error_queries: int = param(512, doc="queries for the error (and the dense extrapolation)", ge=1)
    accuracies: tuple[float, ...] = param((0.5, 0.2, 0.1, 0.05), doc="ε values of the knob curve", gt=0, nonempty=True)
    knob_samples: int = param(131072, doc="M of the knob curve", ge=16)
    leaf_size: int = param(16, doc="samples per leaf", ge=1)
    repeat: int = param(2, doc="timed runs per row (best kept)", ge=1)
    cup_width: int = param(128, doc="cup image side for the renderer comparison (0: skip it)", ge=0)
    cup_samples: tuple[int, ...] = param((32768, 0), doc="cup sample counts (render.n_mesh_samples; 0 = derived from the medium)", ge=0, nonempty=True)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {
    "bench.n_queries": 128,
    "bench.sample_counts": [1024, 4096],
    "bench.dense_max_samples": 1024,
    "bench.error_queries": 64,
    "bench.accuracies": [0.2],
    "bench.knob_samples": 1024,
    "bench.repeat": 1,
    "bench.cup_width": 16,
    "bench.cup_samples": [2048],
}

SIGMA_A, SIGMA_SP, ETA = 0.014, 0.7, 1.61  # seed Table II


def _sphere(n, radius, rng, np):
    v = rng.normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def _slope(ms, ts):
    x, y = [math.log(m) for m in ms], [math.log(t) for t in ts]
    mx, my = sum(x) / len(x), sum(y) / len(y)
    den = sum((a - mx) ** 2 for a in x)
    return sum((a - mx) * (b - my) for a, b in zip(x, y, strict=True)) / den if den > 0 else float("nan")


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import (
        DEFAULT_ACCURACY,
        build_sample_tree,
        gather_compiler_options,
        gather_dipole,
        gather_tree,
        plan_tree_gather,
    )
    from birefjax.scatter import dipole_optical, dipole_optical_constants

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    dt = jnp.zeros(()).dtype
    load0 = os.getloadavg()
    qn = _sphere(b.n_queries, b.radius, rng, np)
    q = jnp.asarray(qn, dt)
    ne = min(b.error_queries, b.n_queries)
    qe = q[:ne]
    sa, ss, eta = (jnp.asarray(v, dt) for v in (SIGMA_A, SIGMA_SP, ETA))
    # The dipole with its material constants hoisted out of the pair loop, as
    # gather_dipole does for the dense path (the same Rd(r), Jensen et al. 2001).
    scale, st, mu, zv = dipole_optical_constants(sa, ss, eta)
    prof = lambda r: scale * dipole_optical((r * st) ** 2, mu, zv)
    fast = gather_compiler_options()

    def timed(fn, args, opts=None):
        t0 = time.perf_counter()
        c = jax.jit(fn).lower(*args).compile(compiler_options=opts or None)
        compile_s = time.perf_counter() - t0
        out = jax.block_until_ready(c(*args))
        best = math.inf
        for _ in range(b.repeat):
            t1 = time.perf_counter()
            out = jax.block_until_ready(c(*args))
            best = min(best, time.perf_counter() - t1)
        return np.asarray(out), compile_s, best

    def rel_l2(a, ref):
        a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
        return float(np.linalg.norm(a - ref) / np.linalg.norm(ref))

    dense_fn = lambda q, s, w: gather_dipole(q, s, w, sa, ss, eta, chunk_samples=s.shape[0])
    sizes = []
    trees = {}
    for m in ctx.progress(list(b.sample_counts), desc="sample counts"):
        sn = _sphere(m, b.radius, rng, np)
        wn = rng.uniform(0.5, 1.5, m) * (4 * math.pi * b.radius**2 / m)
        s, w = jnp.asarray(sn, dt), jnp.asarray(wn, dt)
        t0 = time.perf_counter()
        tree = jax.block_until_ready(build_sample_tree(sn, leaf_size=b.leaf_size, dtype=dt))
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        plan = plan_tree_gather(qn, tree)  # host: interaction lists of these points (once per point set)
        plan_s = time.perf_counter() - t0
        qb = plan.query_block
        tree_fn = lambda q, tree, w, plan: gather_tree(q, tree, w, prof, return_overflow=True, plan=plan)
        (out_t, over), tc, tt = timed(tree_fn, (q, tree, w, plan), fast)
        full = m <= b.dense_max_samples
        out_d, dc, dtm = timed(dense_fn, (q if full else qe, s, w), fast)
        dense_s = dtm if full else dtm * b.n_queries / ne
        err = rel_l2(out_t if full else out_t[:ne], out_d)
        rec = dict(
            n_samples=m, n_leaves=tree.n_leaves, query_block=qb, build_s=build_s, plan_s=plan_s,
            far_per_query=plan.n_far / b.n_queries, near_leaves_per_query=plan.n_near / b.n_queries,
            tree_compile_s=tc, tree_run_s=tt, tree_queries_per_s=b.n_queries / tt,
            dense_compile_s=dc, dense_run_s=dense_s, dense_extrapolated=not full,
            dense_pairs_per_s=(b.n_queries if full else ne) * m / dtm,
            speedup=dense_s / tt, rel_l2=err, error_queries=b.n_queries if full else ne,
            overflow_max=int(np.max(over)),
        )  # fmt: skip
        sizes.append(rec)
        trees[m] = (tree, s, w)
        ctx.timings.add(f"tree.M{m}.compile_s", tc)
        ctx.timings.add(f"tree.M{m}.run_s", tt)
        ctx.log(
            f"M={m}: tree {tt:.3f} s (compile {tc:.1f} s, build {build_s:.2f} s, lists {plan_s:.2f} s, query block {qb}, "
            f"far/near per query {rec['far_per_query']:.0f}/{rec['near_leaves_per_query']:.0f}), dense "
            f"{dense_s:.3f} s{' (extrapolated)' if not full else ''} → ×{dense_s / tt:.1f}, rel L2 {err:.2e}, "
            f"overflow {rec['overflow_max']}"
        )
    out = {"dtype": str(dt), "n_queries": b.n_queries, "radius_mm": b.radius, "leaf_size": b.leaf_size,
           "default_accuracy": DEFAULT_ACCURACY, "sizes": sizes}  # fmt: skip
    if len(sizes) >= 2:
        ms = [r["n_samples"] for r in sizes]
        out["slope_tree"] = _slope(ms, [r["tree_run_s"] for r in sizes])
        out["slope_dense"] = _slope(ms, [r["dense_run_s"] for r in sizes])
        ctx.log(f"log–log slope of run time vs M: tree {out['slope_tree']:.2f}, dense {out['slope_dense']:.2f}")

    # The accuracy knob at one M.
    km = b.knob_samples
    if km not in trees:
        sn = _sphere(km, b.radius, rng, np)
        wn = rng.uniform(0.5, 1.5, km) * (4 * math.pi * b.radius**2 / km)
        trees[km] = (build_sample_tree(sn, leaf_size=b.leaf_size, dtype=dt), jnp.asarray(sn, dt), jnp.asarray(wn, dt))
    tree, s, w = trees[km]
    ref, _, _ = timed(dense_fn, (qe, s, w), fast)
    knob = []
    for eps in b.accuracies:
        plan = plan_tree_gather(qn, tree, accuracy=eps)
        fn = lambda q, tree, w, plan: gather_tree(q, tree, w, prof, return_overflow=True, plan=plan)
        (o, over), tc, tt = timed(fn, (q, tree, w, plan), fast)
        err = rel_l2(o[:ne], ref)
        knob.append(dict(accuracy=eps, far_per_query=plan.n_far / b.n_queries, near_leaves_per_query=plan.n_near / b.n_queries,
                         run_s=tt, compile_s=tc, rel_l2=err, overflow_max=int(np.max(over))))  # fmt: skip
        ctx.log(f"knob M={km} ε={eps}: {tt:.3f} s (compile {tc:.1f} s), rel L2 {err:.2e}")
    out["knob"] = {"n_samples": km, "rows": knob}
    if b.cup_width:
        out["cup"] = _cup_rows(b, ctx, rel_l2)
    out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
    ctx.write_json("bench_tree.json", out)
    summary = {k: out[k] for k in ("slope_tree", "slope_dense") if k in out}
    summary["speedup_by_M"] = {r["n_samples"]: round(r["speedup"], 2) for r in sizes}
    summary["rel_l2_by_M"] = {r["n_samples"]: r["rel_l2"] for r in sizes}
    if "cup" in out:
        summary["cup_speedup_by_samples"] = {r["n_samples"]: round(r["speedup"], 2) for r in out["cup"]}
    return {"summary": summary, "loadavg_before": load0}


def _cup_rows(b, ctx, rel_l2):
    """Gather stage of the default cup, dense vs tree, per sample count."""
    import warnings

    from birefjax.config import build
    from birefjax.scene import (
        CoarseSamplesWarning,
        SceneSections,
        build_scene,
        render_settings,
        render_with_cost,
    )

    rows = []
    for n in b.cup_samples:
        raw = {"experiment": "bench_tree", "camera": {"width": b.cup_width, "height": b.cup_width},
               "render": {"n_mesh_samples": n, "gather": "tree", "single": False, "specular": False, "check_recompile": False}}
        cfg = build(SceneSections, raw)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CoarseSamplesWarning)
            scene, info = build_scene(cfg)
        st = render_settings(cfg.render, cfg.medium.delta_n)
        cache, img, cost = {}, {}, {}
        for method in ("dense", "tree"):
            img[method], cost[method] = render_with_cost(scene, st.replace(gather=method), cache=cache, repeat=b.repeat)
        t = cost["tree"]["stages"]["gather"]
        d = cost["dense"]["stages"]["gather"]
        mask = img["dense"]["mask"] > 0
        err = rel_l2(img["tree"]["multiple"][mask], img["dense"]["multiple"][mask])
        row = dict(n_mesh_samples=n, n_samples=info["n_samples"], sample_spacing_mm=info["sample_spacing_mm"],
                   spacing_target_mm=info["spacing_target_mm"], coarse_warning=bool(caught), width=b.cup_width,
                   n_visible=int(img["dense"]["n_visible"]), dense_gather_run_s=d, tree_gather_run_s=t,
                   dense_gather_compile_s=cost["dense"]["compile_s"], tree_gather_compile_s=cost["tree"]["compile_s"],
                   speedup=d / t, rel_l2=err)  # fmt: skip
        rows.append(row)
        ctx.log(f"cup {b.cup_width}² with {info['n_samples']} samples ({row['n_visible']} visible px): gather dense "
                f"{d:.2f} s, tree {t:.2f} s → ×{d / t:.2f}, rel L2 {err:.2e}")
    return rows
