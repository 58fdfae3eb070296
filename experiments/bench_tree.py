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
  only, ``birefjax.render.gather.lists``) for each of ``cup_samples``
  (0 = the count derived from the medium): gather compile and run time,
  relative L2 of the two images over the visible pixels.

``bench.mode = "walls"`` (``--set 'bench.mode="walls"'``; not part of
``"all"``): the cup of ``walls_scene`` (default ``configs/mesh_truth.toml``)
at ``walls_width``² through ``render_image``, one process, interleaved
rounds after a compiling one: the fast setting (``profile = "dipole"``,
semi-infinite), the semi-infinite table (``"mc_table"``, auto: the tree), the
thickness-aware cup (``thickness = "local"``, ``slab_profile = "mc_table"``)
through the tree gather (:mod:`birefjax.render.gather.walltree`) and, with
``walls_dense``, the dense one, and the accurate setting (local walls,
``bounces = 4``, ``ballistic = True``, ``entry_distance = "mesh"``) and the same with two bounces
and the series' geometric tail (``bounce_closure``; its multiple image against the four bounces');
then each re-rendered with a new σa (visibility and the samples' shadowed irradiance kept, geometry
only, as the CLI's ``render.check_recompile`` re-render; the accurate setting's single scattering
with the entry faces kept against faces cast again at the new σa, ``kept_faces_vs_cast``). The
first render's stages (the geometry caches filling: entry faces, bounce coefficients) are kept
as ``first_render``. Run time = the stages' run seconds
(``Timings``, compile apart), best of ``walls_repeat``; the tree's relative
L2 against the dense wall gather over the visible pixels.

Then the slope of log(run time) against log(M) (least squares; dense is
1.0), and at M = ``knob_samples`` the error/time curve of the accuracy knob
ε. The machine is shared: the load average is recorded before and after, and
only ratios from this run should be compared.

``bench.mode = "profiles"`` (``birefjax run configs/bench_tree.toml --set
'bench.mode="profiles"'``; ``"all"`` runs it after the rest) compares the
tabulated Monte Carlo profile with the dipole (issue 14: ≤ 2× the dipole's
time), in one run:

- ``kernels``: pairs/s of the pair kernels alone on ``kernel_pairs`` random
  radii 0…30 mm in steps of 32768 (``lax.map``; about the tree gather's
  near-field block: one flat array of 4M pairs made the table's gathers
  write and read their 32 MB outputs through memory) (the seed material,
  float of the run): the dipole with its
  constants hoisted (as the tree gather calls it, per-sample z_v), the
  table's tree hook ``scatter.profile_radial_kernel("mc_table")`` with a
  per-pair η (1.61…1.64, the birefringent cup's range) and with one scalar η
  (``eta=1.61``: the isotropic medium's one-read form), tables built apart;
  compile apart, best of ``profile_repeat`` interleaved rounds.
- ``cup``: the gather stage of ``profile_scene`` (default the paper cup,
  ``configs/paper_cup.toml``, at ``profile_width``²) with ``render.profile =
  "dipole"`` and ``"mc_table"``, birefringent and isotropic (Δn = 0), through
  ``render_with_cost`` (the renderer's default gather, the tree here);
  compile of each program apart, then ``profile_repeat`` interleaved rounds
  of the four renders, the gather stage's min and median kept and the ratio
  table/dipole of each.
"""

import dataclasses
import math
import os
import time
from typing import Literal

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
    mode: Literal["all", "profiles", "walls"] = param(
        "all", doc="'all': every part but the walls; 'profiles': only the mc_table vs dipole comparison; 'walls': only the wall gather's cup")
    walls_scene: str = param("mesh_truth.toml", doc="scene config of the walls comparison (relative to this config's folder)", file=True)
    walls_width: int = param(256, doc="cup image side of the walls comparison", ge=1)
    walls_repeat: int = param(2, doc="interleaved timed rounds of the walls comparison (best kept)", ge=1)
    walls_dense: bool = param(True, doc="also time the dense wall gather (the reference of the tree's error)")
    profile_scene: str = param("paper_cup.toml", doc="scene config of the profile comparison (relative to this config's folder)", file=True)
    profile_width: int = param(256, doc="cup image side of the profile comparison (0: skip the cup part)", ge=0)
    profile_repeat: int = param(5, doc="interleaved rounds of the profile comparison (min and median kept)", ge=1)
    kernel_pairs: int = param(1 << 22, doc="pairs of the kernel microbenchmark (0: skip it)", ge=0)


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
    "bench.profile_width": 16,
    "bench.profile_repeat": 1,
    "bench.kernel_pairs": 4096,
    "bench.walls_width": 16,
    "bench.walls_repeat": 1,
}

SIGMA_A, SIGMA_SP, ETA = 0.014, 0.7, 1.61  # seed Table II
KERNEL_BLOCK = 32768  # pairs per step of the kernel microbenchmark (about the tree gather's near-field block)


def _sphere(n, radius, rng, np):
    v = rng.normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def _slope(ms, ts):
    x, y = [math.log(m) for m in ms], [math.log(t) for t in ts]
    mx, my = sum(x) / len(x), sum(y) / len(y)
    den = sum((a - mx) ** 2 for a in x)
    return sum((a - mx) * (b - my) for a, b in zip(x, y, strict=True)) / den if den > 0 else float("nan")


def run(cfg, ctx):
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import DEFAULT_ACCURACY

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    dt = jnp.zeros(()).dtype
    load0 = os.getloadavg()
    if b.mode == "walls":
        out = {"dtype": str(dt), "walls": _walls_rows(b, ctx)}
        out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
        ctx.write_json("bench_tree.json", out)
        return {"summary": out["walls"]["summary"], "loadavg_before": load0}
    if b.mode == "profiles":
        out = {"dtype": str(dt), "profiles": _profile_rows(b, ctx, rng)}
        out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
        ctx.write_json("bench_tree.json", out)
        return {"summary": _profile_summary(out["profiles"]), "loadavg_before": load0}
    g = _setup(cfg, rng, dt)
    sizes, trees = _size_rows(cfg, ctx, rng, g)
    out = {"dtype": str(dt), "n_queries": b.n_queries, "radius_mm": b.radius, "leaf_size": b.leaf_size,
           "default_accuracy": DEFAULT_ACCURACY, "sizes": sizes}  # fmt: skip
    if len(sizes) >= 2:
        ms = [r["n_samples"] for r in sizes]
        out["slope_tree"] = _slope(ms, [r["tree_run_s"] for r in sizes])
        out["slope_dense"] = _slope(ms, [r["dense_run_s"] for r in sizes])
        ctx.log(f"log–log slope of run time vs M: tree {out['slope_tree']:.2f}, dense {out['slope_dense']:.2f}")
    out["knob"] = _knob_rows(cfg, ctx, rng, g, trees)
    if b.cup_width:
        out["cup"] = _cup_rows(b, ctx, _rel_l2)
    out["profiles"] = _profile_rows(b, ctx, rng)
    out["loadavg_before"], out["loadavg_after"] = load0, os.getloadavg()
    ctx.write_json("bench_tree.json", out)
    summary = {k: out[k] for k in ("slope_tree", "slope_dense") if k in out}
    summary["speedup_by_M"] = {r["n_samples"]: round(r["speedup"], 2) for r in sizes}
    summary["rel_l2_by_M"] = {r["n_samples"]: r["rel_l2"] for r in sizes}
    if "cup" in out:
        summary["cup_speedup_by_samples"] = {r["n_samples"]: round(r["speedup"], 2) for r in out["cup"]}
    summary.update(_profile_summary(out["profiles"]))
    return {"summary": summary, "loadavg_before": load0}


def _setup(cfg, rng, dt):
    """Query points on the sphere, the dipole kernel and the dense reference gather."""
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import gather_compiler_options, gather_dipole
    from birefjax.scatter import dipole_optical, dipole_optical_constants

    b = cfg.bench
    qn = _sphere(b.n_queries, b.radius, rng, np)
    q = jnp.asarray(qn, dt)
    ne = min(b.error_queries, b.n_queries)
    sa, ss, eta = (jnp.asarray(v, dt) for v in (SIGMA_A, SIGMA_SP, ETA))
    # The dipole with its material constants hoisted out of the pair loop, as
    # gather_dipole does for the dense path (the same Rd(r), Jensen et al. 2001).
    scale, st, mu, zv = dipole_optical_constants(sa, ss, eta)
    prof = lambda r: scale * dipole_optical((r * st) ** 2, mu, zv)
    dense_fn = lambda q, s, w: gather_dipole(q, s, w, sa, ss, eta, chunk_samples=s.shape[0])
    return {"qn": qn, "q": q, "ne": ne, "qe": q[:ne], "prof": prof, "dense_fn": dense_fn,
            "fast": gather_compiler_options(), "dt": dt}


def _timed(cfg, fn, args, opts=None):
    """(output, compile s, best run s of `repeat`) of ``jax.jit(fn)(*args)`` compiled ahead of time."""
    import jax
    import numpy as np

    t0 = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile(compiler_options=opts or None)
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(c(*args))
    best = math.inf
    for _ in range(cfg.bench.repeat):
        t1 = time.perf_counter()
        out = jax.block_until_ready(c(*args))
        best = min(best, time.perf_counter() - t1)
    return np.asarray(out), compile_s, best


def _rel_l2(a, ref):
    import numpy as np

    a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
    return float(np.linalg.norm(a - ref) / np.linalg.norm(ref))


def _size_rows(cfg, ctx, rng, g):
    """Tree vs dense gather at each sample count; returns the rows and the trees built."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import build_sample_tree, gather_tree, plan_tree_gather

    b = cfg.bench
    qn, q, ne, qe, prof, dense_fn, fast, dt = (g[k] for k in ("qn", "q", "ne", "qe", "prof", "dense_fn", "fast", "dt"))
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
        (out_t, over), tc, tt = _timed(cfg, tree_fn, (q, tree, w, plan), fast)
        full = m <= b.dense_max_samples
        out_d, dc, dtm = _timed(cfg, dense_fn, (q if full else qe, s, w), fast)
        dense_s = dtm if full else dtm * b.n_queries / ne
        err = _rel_l2(out_t if full else out_t[:ne], out_d)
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
    return sizes, trees


def _knob_rows(cfg, ctx, rng, g, trees):
    """The accuracy knob ε at one sample count (``knob_samples``)."""
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import build_sample_tree, gather_tree, plan_tree_gather

    b = cfg.bench
    qn, q, ne, qe, prof, dense_fn, fast, dt = (g[k] for k in ("qn", "q", "ne", "qe", "prof", "dense_fn", "fast", "dt"))
    km = b.knob_samples
    if km not in trees:
        sn = _sphere(km, b.radius, rng, np)
        wn = rng.uniform(0.5, 1.5, km) * (4 * math.pi * b.radius**2 / km)
        trees[km] = (build_sample_tree(sn, leaf_size=b.leaf_size, dtype=dt), jnp.asarray(sn, dt), jnp.asarray(wn, dt))
    tree, s, w = trees[km]
    ref, _, _ = _timed(cfg, dense_fn, (qe, s, w), fast)
    knob = []
    for eps in b.accuracies:
        plan = plan_tree_gather(qn, tree, accuracy=eps)
        fn = lambda q, tree, w, plan: gather_tree(q, tree, w, prof, return_overflow=True, plan=plan)
        (o, over), tc, tt = _timed(cfg, fn, (q, tree, w, plan), fast)
        err = _rel_l2(o[:ne], ref)
        knob.append(dict(accuracy=eps, far_per_query=plan.n_far / b.n_queries, near_leaves_per_query=plan.n_near / b.n_queries,
                         run_s=tt, compile_s=tc, rel_l2=err, overflow_max=int(np.max(over))))  # fmt: skip
        ctx.log(f"knob M={km} ε={eps}: {tt:.3f} s (compile {tc:.1f} s), rel L2 {err:.2e}")
    return {"n_samples": km, "rows": knob}


def _profile_summary(p):
    s = {f"kernel_{k}_x_dipole": round(v["x_dipole"], 2) for k, v in p.get("kernels", {}).items() if k != "dipole"}
    s.update({f"cup_{v}_mc_table_x_dipole_median": round(r["ratio_median"], 2) for v, r in p.get("cup", {}).items()})
    return s


def _interleaved(calls, rounds):
    """Best and median wall time of each zero-argument call, ``rounds``
    rounds taking them in turn (a shared machine's load drifts over a run)."""
    import statistics

    times = {k: [] for k in calls}
    for _ in range(rounds):
        for k, c in calls.items():
            t0 = time.perf_counter()
            c()
            times[k].append(time.perf_counter() - t0)
    return {k: (min(v), statistics.median(v)) for k, v in times.items()}


def _profile_rows(b, ctx, rng):
    """The mc_table vs dipole comparison of ``bench.mode = "profiles"`` (module docstring)."""
    out = {}
    if b.kernel_pairs:
        out["kernels"] = _kernel_rows(b, ctx, rng)
    if b.profile_width:
        out["cup"] = _profile_cup_rows(b, ctx)
    return out


def _kernel_rows(b, ctx, rng):
    import jax
    import jax.numpy as jnp

    from birefjax.render import gather_compiler_options
    from birefjax.scatter import (
        dipole_optical,
        dipole_optical_constants,
        profile_radial_kernel,
    )

    dt = jnp.zeros(()).dtype
    n = b.kernel_pairs
    r = jnp.asarray(rng.uniform(0.0, 30.0, n), dt)
    eta = jnp.asarray(rng.uniform(1.61, 1.64, n), dt)
    sa, ss = jnp.asarray(SIGMA_A, dt), jnp.asarray(SIGMA_SP, dt)
    scale, st, mu, zv = dipole_optical_constants(sa, ss, eta)
    hook = profile_radial_kernel("mc_table")
    per_pair = hook(sa, ss, g=0.0)  # tables built here, eagerly: the programs below close over them
    one_eta = hook(sa, ss, g=0.0, eta=jnp.asarray(ETA, dt))
    blk = min(n, KERNEL_BLOCK)
    r, eta, zv = (a[: n - n % blk].reshape(-1, blk) for a in (r, eta, zv))
    n = r.size
    kernels = {
        "dipole": (lambda r, z: jnp.sum(scale * dipole_optical((r * st) ** 2, mu, z)), zv),
        "mc_table_per_pair_eta": (lambda r, e: jnp.sum(per_pair(r, e)), eta),
        "mc_table_one_eta": (lambda r, e: jnp.sum(one_eta(r)), eta),
    }
    opts = gather_compiler_options()
    compiled, rows = {}, {}
    for k, (f, arg) in kernels.items():
        t0 = time.perf_counter()
        blocks = lambda r, a, f=f: jnp.sum(jax.lax.map(lambda ra: f(*ra), (r, a)))
        c = jax.jit(blocks).lower(r, arg).compile(opts)
        rows[k] = {"compile_s": time.perf_counter() - t0}
        jax.block_until_ready(c(r, arg))
        compiled[k] = lambda c=c, arg=arg: jax.block_until_ready(c(r, arg))
    best = _interleaved(compiled, b.profile_repeat)
    for k, (tmin, tmed) in best.items():
        rows[k].update(run_s=tmin, run_median_s=tmed, mpairs_per_s=n / tmin / 1e6, x_dipole=tmin / best["dipole"][0])
        ctx.log(f"kernel {k}: {n / tmin / 1e6:.0f} Mpair/s (best of {b.profile_repeat}; median {n / tmed / 1e6:.0f}), "
                f"×{rows[k]['x_dipole']:.2f} the dipole, compile {rows[k]['compile_s']:.2f} s")
    return rows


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


def _profile_cup_rows(b, ctx):
    """Gather stage of the profile scene, dipole vs mc_table, both variants."""
    import dataclasses as dc

    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import with_sample_tree
    from birefjax.scene import (
        build_scene,
        load_scene_config,
        render_settings,
        render_with_cost,
    )

    path = ctx.resolve(b.profile_scene)
    cfg = load_scene_config(path, {"camera.width": b.profile_width, "camera.height": b.profile_width,
                                   "render.single": False, "render.specular": False, "render.check_recompile": False})
    scene, info = build_scene(cfg, resolve=ctx.resolve)
    scene = with_sample_tree(scene)
    dn = np.asarray(scene.medium.delta_n)
    variants = {"birefringent": scene,
                "isotropic": dc.replace(scene, medium=dc.replace(scene.medium, delta_n=jnp.zeros_like(scene.medium.delta_n)))}
    caches = {v: {} for v in variants}
    calls, compile_s, method = {}, {}, {}
    for v, sc in variants.items():
        for prof in ("dipole", "mc_table"):
            st = render_settings(dc.replace(cfg.render, profile=prof), dn, birefringent=v == "birefringent")
            _, cost = render_with_cost(sc, st, cache=caches[v])  # compiles (timed apart)
            compile_s[v, prof], method[v] = cost["compile_s"], cost["gather"]["method"]
            calls[v, prof] = lambda sc=sc, st=st, v=v: render_with_cost(sc, st, cache=caches[v])[1]["stages"]["gather"]
    times = {k: [] for k in calls}
    for _ in range(b.profile_repeat):
        for k, c in calls.items():
            times[k].append(c())
    rows = {}
    for v in variants:
        d, m = times[v, "dipole"], times[v, "mc_table"]
        rows[v] = dict(gather=method[v], n_samples=info["n_samples"], width=b.profile_width,
                       dipole_gather_s=min(d), dipole_gather_median_s=float(np.median(d)),
                       mc_table_gather_s=min(m), mc_table_gather_median_s=float(np.median(m)),
                       ratio_min=min(m) / min(d), ratio_median=float(np.median(m)) / float(np.median(d)),
                       dipole_compile_s=compile_s[v, "dipole"], mc_table_compile_s=compile_s[v, "mc_table"],
                       dipole_gather_all_s=d, mc_table_gather_all_s=m)  # fmt: skip
        ctx.log(f"cup {b.profile_width}² {v} ({method[v]} gather): mc_table {min(m):.3f} s (median {np.median(m):.3f}) "
                f"vs dipole {min(d):.3f} s (median {np.median(d):.3f}) → ×{rows[v]['ratio_min']:.2f} (median "
                f"×{rows[v]['ratio_median']:.2f}); compile {compile_s[v, 'mc_table']:.1f} vs {compile_s[v, 'dipole']:.1f} s")
    return rows


def _walls_rows(b, ctx):
    """The wall gather's cup (``bench.mode = "walls"``, module docstring)."""
    import dataclasses as dc

    import numpy as np

    from birefjax.render import render_image, with_sample_thickness, with_sample_tree
    from birefjax.scene import build_scene, load_scene_config, render_settings
    from birefjax.timing import Timings

    path = ctx.resolve(b.walls_scene)
    cfg = load_scene_config(path, {"camera.width": b.walls_width, "camera.height": b.walls_width})
    scene, info = build_scene(cfg, resolve=ctx.resolve)
    semi = with_sample_tree(scene)
    local = with_sample_tree(with_sample_thickness(scene), oriented=True)
    base = render_settings(cfg.render, np.asarray(scene.medium.delta_n))
    walls = base.replace(profile="mc_table", thickness="local", slab_profile="mc_table")
    variants = {"dipole": (semi, base.replace(profile="dipole")), "table_semi_infinite": (semi, base.replace(profile="mc_table")),
                "local_tree": (local, walls)}
    if b.walls_dense:
        variants["local_dense"] = (local, walls.replace(gather="dense"))
    variants["accurate"] = (local, walls.replace(bounces=4, ballistic=True, entry_distance="mesh"))  # papers/thin-walls.md, the cup decomposed
    # two bounces and the series' geometric tail against the four (render.bounce.closed_series)
    variants["accurate_b2_closure"] = (local, walls.replace(bounces=2, bounce_closure=True, ballistic=True, entry_distance="mesh"))
    vis, runs, walls_s, compile_s, images, method, first = None, {k: [] for k in variants}, {k: [] for k in variants}, {}, {}, {}, {}
    for rnd in range(b.walls_repeat + 1):
        for k, (sc, st) in variants.items():
            t = Timings()
            t0 = time.perf_counter()
            im = render_image(sc, st, visibility=vis, timings=t)
            wall = time.perf_counter() - t0
            vis, irr = im["visibility"], im["irradiance"]
            if rnd == 0:
                compile_s[k], images[k], method[k] = t.total(".compile_s"), np.asarray(im["multiple"]), im["gather_method"]
                first[k] = {n: round(v, 3) for n, v in t.values.items() if v > 0}  # the first render's stages (geometry caches filled)
                ctx.log(f"walls {k}: compile {compile_s[k]:.1f} s ({method[k]}); first render {first[k]}")
            else:
                runs[k].append(t.total(".run_s") + t.total(".build_s"))
                walls_s[k].append(wall)
    rerender = {}
    for k in ("dipole", "table_semi_infinite", "local_tree", "accurate", "accurate_b2_closure"):
        sc, st = variants[k]
        sc2 = dc.replace(sc, medium=dc.replace(sc.medium, sigma_a=sc.medium.sigma_a * 1.1))
        t = Timings()
        im2 = render_image(sc2, st, visibility=vis, irradiance=irr, timings=t)  # geometry kept, as the CLI's re-render (scene.variants)
        rerender[k] = {"run_s": t.total(".run_s") + t.total(".build_s"), "compile_s": t.total(".compile_s"),
                       "stages": {n: round(v, 3) for n, v in t.values.items() if v > 0}}
        if k == "accurate":  # the entry faces kept from σa × 1 against faces cast at σa × 1.1
            from birefjax.render import image as render_image_module

            render_image_module._ENTRY_FACES.clear()
            t3 = Timings()
            im3 = render_image(sc2, st, visibility=vis, timings=t3)
            m = np.asarray(im3["mask"]) > 0
            one = lambda im, m=m: np.asarray(im["single_o"] + im["single_e"])[m]
            ref = one(im3)
            rerender[k]["kept_faces_vs_cast"] = {"single_rel_l2": float(np.linalg.norm(one(im2) - ref) / np.linalg.norm(ref)),
                                                 "single_rel_total": float(one(im2).sum() / ref.sum() - 1),
                                                 "total_rel_l2": float(np.linalg.norm((im2["total"] - im3["total"])[m]) / np.linalg.norm(im3["total"][m])),
                                                 "recast_stages": {n: round(v, 3) for n, v in t3.values.items() if v > 0}}
        ctx.log(f"walls re-render {k}: run {rerender[k]['run_s']:.2f} s, compile {rerender[k]['compile_s']:.2f} s "
                f"{rerender[k].get('kept_faces_vs_cast', '')}")
    best = {k: min(v) for k, v in runs.items()}
    rows = {k: {"run_s": best[k], "run_all_s": runs[k], "wall_all_s": walls_s[k], "compile_s": compile_s[k], "gather": method[k]}
            for k in variants}
    ref = images.get("local_dense")
    rel = None
    if ref is not None:
        m = ref > 0
        rel = float(np.linalg.norm(images["local_tree"][m] - ref[m]) / np.linalg.norm(ref[m]))
    summary = {"local_over_table": best["local_tree"] / best["table_semi_infinite"],
               "accurate_over_dipole": best["accurate"] / best["dipole"],
               "rerender_dipole_s": rerender["dipole"]["run_s"], "rerender_local_s": rerender["local_tree"]["run_s"],
               "rerender_table_s": rerender["table_semi_infinite"]["run_s"],
               "rerender_local_over_table": rerender["local_tree"]["run_s"] / rerender["table_semi_infinite"]["run_s"],
               "rerender_accurate_s": rerender["accurate"]["run_s"], "rerender_b2_closure_s": rerender["accurate_b2_closure"]["run_s"],
               "rerender_accurate_over_dipole": rerender["accurate"]["run_s"] / rerender["dipole"]["run_s"],
               "kept_faces_vs_cast": rerender["accurate"].get("kept_faces_vs_cast"), "tree_vs_dense_rel_l2": rel,
               "run_s": {k: round(v, 3) for k, v in best.items()}}
    if ref is not None:
        summary["local_dense_over_table"] = best["local_dense"] / best["table_semi_infinite"]
    m4 = images["accurate"] > 0
    summary["b2_closure_over_dipole"] = best["accurate_b2_closure"] / best["dipole"]
    summary["b2_closure_vs_b4_multiple"] = {"rel_l2": float(np.linalg.norm(images["accurate_b2_closure"][m4] - images["accurate"][m4])
                                                               / np.linalg.norm(images["accurate"][m4])),
                                            "sum_ratio": float(images["accurate_b2_closure"][m4].sum() / images["accurate"][m4].sum())}
    ctx.log("walls: " + ", ".join(f"{k} {v:.2f} s" for k, v in best.items()) + f"; local/table ×{summary['local_over_table']:.2f}, "
            f"accurate/dipole ×{summary['accurate_over_dipole']:.2f}, tree vs dense rel. L2 {rel}; two bounces + closure "
            f"×{summary['b2_closure_over_dipole']:.2f}, against four {summary['b2_closure_vs_b4_multiple']}")
    return {"n_samples": info["n_samples"], "width": b.walls_width, "rows": rows, "rerender": rerender, "first_render": first,
            "summary": summary}
