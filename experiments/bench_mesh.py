"""Benchmark: photons per second of the mesh Monte Carlo against the slab walk.

Case (issue #15): the MCML case of ``bench_montecarlo`` (n = 1.4, μa = 0.01,
μs = 10 mm⁻¹, g = 0.9, normal pencil beam) in a cube of side ``cube_mm``
(far larger than the transport length, 1 mm) with ``simulate_mesh`` (the
convex plane-set path; with ``bvh_photons`` > 0 also the general BVH path,
``max_planes=0``: safe ball + ray casts), and the
semi-infinite slab with ``simulate_slab`` on the same knobs in the same run.
Reported apart for each: ``compile_s`` (a first call on ``batch × streams``
photons minus an identical second call) and ``run_s`` / ``photons_per_s``
(a call on ``n_photons`` photons). ``ratio`` = mesh photons/s over slab
photons/s (issue target ≥ 0.2). The physics cross-check: both diffuse
reflectances with their standard errors. The BVH path runs at
``bvh_leaf_size`` and, with ``bvh_leaf_size_alt`` > 0, again at that leaf
size (the cube's 12 faces in one leaf at 16: the walk's loops then take one
trip). Optionally (``cup_photons`` > 0) the seed's cup
(``geometry.cup_mesh``, 7 872 faces, BVH path) with the seed's Table II
material (σa = 0.014, σs = 0.7 mm⁻¹, g = 0, n = 1.61, Δn = 0) under a
pencil beam on its outer wall at mid height; the BVH path flies cell to
cell through a triangle grid where a cell meets few triangles
(``simulate_mesh(grid_max_per_cell=)``); with ``cup_grid_off`` the cup runs
again with the grid off (safe ball and BVH queries only), side by side.

The machine is shared: the load average is recorded; the ratio measured in
one run is what counts.
"""

import dataclasses
import os
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Photon counts and the walks' knobs."""

    n_photons: int = param(40_000, doc="photons of each timed run", ge=1)
    batch: int = param(2048, doc="photon lanes per stream", ge=1)
    streams: int = param(2, doc="concurrent lane sets (threads)", ge=1)
    slab_flush_every: int = param(32, doc="slab: transport steps between flushes", ge=1)
    mesh_flush_every: int = param(0, doc="mesh: transport steps between flushes (0 = simulate_mesh's default)", ge=0)
    bvh_photons: int = param(4000, doc="photons of the cube run on the general BVH path, max_planes=0 (0 = skip)", ge=0)
    cube_mm: float = param(100.0, doc="cube side, mm", gt=0)
    bvh_leaf_size: int = param(4, doc="BVH leaf size of the BVH-path runs (simulate_mesh's default 4)", ge=1)
    bvh_leaf_size_alt: int = param(16, doc="a second BVH-path cube run at this leaf size (0 = skip)", ge=0)
    query_lanes: int = param(0, doc="BVH path: query slots (0 = simulate_mesh's default, batch/8; the 2026-12-20 full run used batch/4)", ge=0)
    cup_photons: int = param(0, doc="photons of the cup run, seed material (0 = skip)", ge=0)
    cup_grid_off: bool = param(False, doc="also time the cup with the grid flight off (simulate_mesh(grid_max_per_cell=0): safe ball and BVH queries only), side by side")
    cup_batch: int = param(0, doc="photon lanes per stream of the cup run (0 = batch; fewer lanes drain sooner: the cup's longest photons, light guided by the wall, set a chunk's end)", ge=0)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.n_photons": 1024, "bench.batch": 256, "bench.bvh_photons": 0}  # two compiles (slab, mesh)
# the seed's Table II material (papers/gao-xiao), one grey channel, no birefringence
CUP_MATERIAL = dict(sigma_a=0.014, sigma_s=0.7, g=0.0)
CUP_N = 1.61
# one XLA CPU device per core, so the walks' two streams run concurrently
HOST_DEVICES = True
TARGET_RATIO = 0.2


def _timed(fn, n_warm, n, key):
    import jax

    t0 = time.perf_counter()
    fn(key, n_warm)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    fn(key, n_warm)
    compile_s = max(first - (time.perf_counter() - t0), 0.0)
    t0, c0 = time.perf_counter(), time.process_time()
    res = fn(jax.random.fold_in(key, 1), n)
    run_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    return res, {
        "compile_s": compile_s, "run_s": run_s, "photons_per_s": n / run_s, "photons_per_cpu_s": n / cpu_s,
        "total_reflectance": float(res.total_reflectance),
        "total_reflectance_stderr": float(res.total_reflectance_stderr),
        "energy_balance": float(res.energy_balance),
    }


def run(cfg, ctx):
    import math

    import jax
    import numpy as np

    from birefjax.geometry import box_mesh
    from birefjax.medium import Medium
    from birefjax.montecarlo import PencilBeam, simulate_mesh, simulate_slab

    b = cfg.bench
    mat = dict(sigma_a=0.01, sigma_s=10.0, g=0.9)
    r_edges = np.linspace(0.0, 5.0, 51)
    knobs = dict(batch=b.batch, streams=b.streams)
    key = jax.random.key(cfg.seed)
    n_warm = min(b.batch * b.streams, b.n_photons)
    load0 = os.getloadavg()

    medium = Medium(**mat, n_o=1.4)
    slab = lambda k, n: simulate_slab(
        k, medium, n_photons=n, thickness=math.inf, r_edges=r_edges, flush_every=b.slab_flush_every, **knobs
    )
    cube = box_mesh((b.cube_mm,) * 3, center=(0.0, 0.0, b.cube_mm / 2))
    beam = PencilBeam((0.0, 0.0, -1.0), (0.0, 0.0, 1.0))
    fe = b.mesh_flush_every or None
    mesh = lambda k, n, **kw: simulate_mesh(
        k, cube, medium, n_photons=n, source=beam, r_edges=r_edges, flush_every=fe, **knobs, **kw
    )
    _, s = _timed(slab, n_warm, b.n_photons, key)
    ctx.timings.add("slab.compile_s", s["compile_s"])
    ctx.timings.add("slab.run_s", s["run_s"])
    m_res, m = _timed(mesh, n_warm, b.n_photons, key)
    ctx.timings.add("mesh.compile_s", m["compile_s"])
    ctx.timings.add("mesh.run_s", m["run_s"])
    ratio = m["photons_per_s"] / s["photons_per_s"]
    ql = dict(query_lanes=b.query_lanes) if b.query_lanes else {}
    bvh, bvh_alt = _bvh_runs(cfg, ctx, mesh, s, n_warm, key, ql) if b.bvh_photons > 0 else (None, None)
    cup = _cup_run(cfg, ctx, n_warm, key, fe, knobs, ql) if b.cup_photons > 0 else None
    cup_off = _cup_run(cfg, ctx, n_warm, key, fe, knobs, ql, grid=0) if b.cup_photons > 0 and b.cup_grid_off else None
    for c in (cup, cup_off):
        if c:
            c["ratio_over_slab"] = c["photons_per_s"] / s["photons_per_s"]
            c["ratio_over_slab_per_cpu_s"] = c["photons_per_cpu_s"] / s["photons_per_cpu_s"]
    if cup and cup_off:
        cup["speedup_over_grid_off"] = cup["photons_per_s"] / cup_off["photons_per_s"]
    out = {
        "case": f"n=1.4, mu_a=0.01, mu_s=10 /mm, g=0.9, normal pencil beam; cube {b.cube_mm} mm vs semi-infinite slab",
        "dtype": str(jax.numpy.zeros(()).dtype),
        "n_photons": b.n_photons,
        **knobs,
        "slab": {**s, "flush_every": b.slab_flush_every},
        "mesh": {**m, "path": "convex plane set", "leaked": float(m_res.leaked)},
        "mesh_bvh": bvh,
        "mesh_bvh_alt": bvh_alt,
        "ratio_mesh_over_slab": ratio,
        "target_ratio": TARGET_RATIO,
        "meets_target": ratio >= TARGET_RATIO,
        "reflectance_z": (m["total_reflectance"] - s["total_reflectance"])
        / math.hypot(m["total_reflectance_stderr"], s["total_reflectance_stderr"]),
        "cup": cup,
        "cup_grid_off": cup_off,
        "cpu_count": os.cpu_count(),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
    }
    ctx.write_json("bench_mesh.json", out)
    _print_summary(cfg, out, load0)
    return out


def _bvh_runs(cfg, ctx, mesh, s, n_warm, key, ql):
    """The cube through the BVH path (no plane set) at the two leaf sizes: ``(run, run_alt)`` (None when a leaf size is 0)."""
    b = cfg.bench
    runs = []
    for name, leaf in (("mesh_bvh", b.bvh_leaf_size), ("mesh_bvh_alt", b.bvh_leaf_size_alt)):
        if leaf <= 0:
            runs.append(None)
            continue
        r_res, r = _timed(lambda k, n, leaf=leaf: mesh(k, n, max_planes=0, leaf_size=leaf, **ql), n_warm, b.bvh_photons, key)
        r.update(ratio_over_slab=r["photons_per_s"] / s["photons_per_s"], leaf_size=leaf, leaked=float(r_res.leaked))
        ctx.timings.add(f"{name}.compile_s", r["compile_s"])
        ctx.timings.add(f"{name}.run_s", r["run_s"])
        runs.append(r)
    return tuple(runs)


def _cup_run(cfg, ctx, n_warm, key, fe, knobs, ql, grid=None):
    """The default cup (seed material) lit by a horizontal pencil beam on its
    outer wall; ``grid``: simulate_mesh's ``grid_max_per_cell`` (None = its default)."""
    from birefjax.geometry import cup_mesh
    from birefjax.medium import Medium
    from birefjax.montecarlo import PencilBeam, simulate_mesh

    b = cfg.bench
    cm = cup_mesh()
    z = 0.5 * float(cm.bounds[0, 2] + cm.bounds[1, 2])
    x_out = float(cm.bounds[1, 0])
    cup_beam = PencilBeam((x_out + 5.0, 0.0, z), (-1.0, 0.0, 0.0))
    cup_medium = Medium(**CUP_MATERIAL, n_o=CUP_N)
    cup_knobs = dict(knobs, batch=b.cup_batch or knobs["batch"])
    cup_fn = lambda k, n: simulate_mesh(k, cm, cup_medium, n_photons=n, source=cup_beam,
                                        flush_every=fe, leaf_size=b.bvh_leaf_size, grid_max_per_cell=grid, **cup_knobs, **ql)
    cup_res, cup = _timed(cup_fn, n_warm, b.cup_photons, key)
    cup.update(batch=cup_knobs["batch"], n_faces=cm.n_faces, material="seed Table II: " + str(CUP_MATERIAL) + f", n={CUP_N}",
               specular=float(cup_res.specular), leaked=float(cup_res.leaked), leaf_size=b.bvh_leaf_size,
               grid_max_per_cell="default" if grid is None else grid)
    name = "cup" if grid is None else "cup_grid_off"
    ctx.timings.add(f"{name}.compile_s", cup["compile_s"])
    ctx.timings.add(f"{name}.run_s", cup["run_s"])
    return cup


def _print_summary(cfg, out, load0):
    s, m, bvh, bvh_alt, cup, ratio = out["slab"], out["mesh"], out["mesh_bvh"], out["mesh_bvh_alt"], out["cup"], out["ratio_mesh_over_slab"]
    off = out["cup_grid_off"]
    print(
        f"mesh MC: {m['photons_per_s']:.0f} photons/s (compile {m['compile_s']:.1f} s), slab "
        f"{s['photons_per_s']:.0f} photons/s (compile {s['compile_s']:.1f} s): ratio {ratio:.3f} "
        f"(target {TARGET_RATIO}); R mesh {m['total_reflectance']:.4f} ± {m['total_reflectance_stderr']:.4f}, "
        f"slab {s['total_reflectance']:.4f} ± {s['total_reflectance_stderr']:.4f}"
        + (f"; BVH path {bvh['photons_per_s']:.0f} photons/s (ratio {bvh['ratio_over_slab']:.3f}, leaf {bvh['leaf_size']})" if bvh else "")
        + (f"; BVH path {bvh_alt['photons_per_s']:.0f} photons/s (ratio {bvh_alt['ratio_over_slab']:.3f}, leaf {bvh_alt['leaf_size']})" if bvh_alt else "")
        + (f"; cup {cup['photons_per_s']:.0f} photons/s (ratio {cup['ratio_over_slab']:.3f}, per CPU-s "
           f"{cup['ratio_over_slab_per_cpu_s']:.3f}; batch {cup['batch']})" if cup else "")
        + (f"; cup without the grid {off['photons_per_s']:.0f} photons/s (ratio {off['ratio_over_slab']:.3f}; "
           f"grid speed-up {cup['speedup_over_grid_off']:.2f}×)" if off else "")
        + f"; load {load0[0]:.1f}"
    )
