"""Benchmark: BVH ray casting on the procedural cup at ~10k and ~100k triangles.

For each target triangle count: the cup is built (``cup_mesh_for_faces``),
the BVH is built once in NumPy (``build_s``), and two ray sets are cast:

- ``camera``: a pinhole camera's rays in pixel order (coherent), framing the
  cup from the side and above;
- ``random``: rays from random points on a sphere around the cup towards
  random points in its bounding box (incoherent).

Each set is cast by ``jax.vmap(intersect)`` over all rays (``vmap``: every
lane runs as long as the slowest ray) and by ``intersect_many`` with lane
refilling (``lanesW``: W rays in flight, a finished lane takes the next ray).
Compile time (AOT ``lower().compile()``) and run time (best of ``repeat``
blocked calls) are reported apart, with rays/s, the mean and max traversal
steps (nodes visited) per ray and the hit fraction. Baseline in the same run:
a brute-force JAX cast (every ray against every triangle, ``lax.map`` over
rays) on a subset of rays of the smallest mesh, and the growth of the run
time from the smallest to the largest mesh against the growth of the
triangle count (log–log slope; 1 would be linear, 0 constant).
"""

import dataclasses
import math
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Mesh sizes, ray counts and traversal knobs."""

    target_faces: tuple[int, ...] = param((10000, 100000), doc="approximate triangle counts of the cups", ge=20, nonempty=True)
    n_rays: int = param(32768, doc="rays per ray set", ge=1)
    lanes: tuple[int, ...] = param((0, 2048), doc="rays in flight for intersect_many (0 = plain vmap of intersect over all rays)", ge=0, nonempty=True)
    leaf_size: int = param(4, doc="most triangles per BVH leaf", ge=1)
    repeat: int = param(2, doc="timed calls (best is reported)", ge=1)
    brute_force_rays: int = param(1024, doc="rays of the brute-force baseline (smallest mesh); 0 = skip", ge=0)
    report_steps: bool = param(True, doc="also count traversal steps per ray (one more compile per mesh)")


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {
    "bench.target_faces": [500, 2000],
    "bench.n_rays": 1024,
    "bench.lanes": [256],
    "bench.repeat": 1,
    "bench.brute_force_rays": 64,
    "bench.report_steps": False,
}


def _mode(lanes):
    return "vmap" if lanes == 0 else f"lanes{lanes}"


def _camera_rays(n, bounds, np):
    """Pinhole rays in pixel order, framing ``bounds`` from (0, −3 size, 1.2 size)."""
    lo, hi = bounds
    c = 0.5 * (lo + hi)
    size = float(np.max(hi - lo))
    eye = c + np.array([0.0, -3.0 * size, 1.2 * size])
    fwd = (c - eye) / np.linalg.norm(c - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    side = int(math.ceil(math.sqrt(n)))
    half = math.tan(math.radians(12.0))
    u = (np.arange(side) + 0.5) / side * 2 - 1
    uu, vv = np.meshgrid(u, -u)
    d = fwd + half * (uu.reshape(-1, 1) * right + vv.reshape(-1, 1) * up)
    d = d[:n] / np.linalg.norm(d[:n], axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).copy(), d


def _random_rays(n, bounds, rng, np):
    lo, hi = bounds
    c = 0.5 * (lo + hi)
    size = float(np.max(hi - lo))
    o = rng.normal(size=(n, 3))
    o = c + 1.5 * size * o / np.linalg.norm(o, axis=1, keepdims=True)
    t = rng.uniform(lo, hi, size=(n, 3))
    d = (t - o) / np.linalg.norm(t - o, axis=1, keepdims=True)
    return o, d


def _brute_force(tris, o, d, jnp, jax):
    """Closest hit over all triangles (Möller–Trumbore), one ray at a time."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]

    def one(od):
        oi, di = od
        p = jnp.cross(di, e2)
        det = jnp.sum(e1 * p, 1)
        ok = jnp.abs(det) > 0
        inv = 1 / jnp.where(ok, det, 1)
        s = oi - v0
        u = jnp.sum(s * p, 1) * inv
        q = jnp.cross(s, e1)
        v = (q @ di) * inv
        t = jnp.sum(e2 * q, 1) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        return jnp.min(jnp.where(hit, t, jnp.inf))

    return jax.lax.map(one, (o, d))


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.geometry import build_bvh, cup_mesh_for_faces
    from birefjax.geometry.bvh import traverse

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    dtype = jnp.zeros(()).dtype
    out = {"dtype": str(dtype), "n_rays": b.n_rays, "leaf_size": b.leaf_size, "meshes": []}
    steps_fn = jax.jit(jax.vmap(lambda bvh, o, d: traverse(bvh, o, d, 0.0, jnp.inf, with_steps=True)[2], in_axes=(None, 0, 0)))
    for target in b.target_faces:
        t0 = time.perf_counter()
        mesh = cup_mesh_for_faces(target)
        mesh_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        bvh = jax.block_until_ready(build_bvh(mesh, leaf_size=b.leaf_size, dtype=dtype))
        build_s = time.perf_counter() - t0
        rec = {"n_faces": mesh.n_faces, "mesh_s": mesh_s, "build_s": build_s, "depth": bvh.depth, "rays": {}}
        ctx.log(f"cup {mesh.n_faces} faces: mesh {mesh_s:.3f} s, BVH build {build_s:.3f} s (depth {bvh.depth})")
        sets = {
            "camera": _camera_rays(b.n_rays, mesh.bounds, np),
            "random": _random_rays(b.n_rays, mesh.bounds, rng, np),
        }
        sets = {k: (jnp.asarray(o, dtype), jnp.asarray(d, dtype)) for k, (o, d) in sets.items()}
        for kind, (oj, dj) in sets.items():
            rec["rays"][kind] = {"modes": {}}
            if b.report_steps:
                steps = np.asarray(steps_fn(bvh, oj, dj))
                rec["rays"][kind] |= {"steps_mean": float(steps.mean()), "steps_max": int(steps.max())}
        t_last = _time_lane_modes(cfg, ctx, mesh, bvh, sets, rec)
        out["meshes"].append(rec)
        if b.brute_force_rays and len(out["meshes"]) == 1:
            out["brute_force"] = _brute_force_check(cfg, ctx, mesh, sets, t_last)
    if len(out["meshes"]) >= 2:
        _growth(ctx, out)
    ctx.write_json("bench_raycast.json", out)
    return out


def _time_lane_modes(cfg, ctx, mesh, bvh, sets, rec):
    """Each lane mode on each ray set (``rec["rays"][kind]["modes"]``); returns the last mode's hit distances per set."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.cache import compile_cached
    from birefjax.geometry import intersect, intersect_many
    from birefjax.timing import run_compiled

    b = cfg.bench
    t_last = {}
    for lanes in b.lanes:
        if lanes > 0:
            fn = lambda bvh, o, d, w=lanes: intersect_many(bvh, o, d, lanes=w).t
        else:
            fn = lambda bvh, o, d: jax.vmap(intersect, in_axes=(None, 0, 0))(bvh, o, d).t
        _, compile_s = compile_cached(fn, bvh, *sets["camera"])  # same shapes for both sets
        for kind, (oj, dj) in sets.items():
            r = rec["rays"][kind]
            t_hit, _, best = run_compiled(compile_cached(fn, bvh, oj, dj)[0], repeat=b.repeat)
            name = f"{mesh.n_faces}.{kind}.{_mode(lanes)}"
            ctx.timings.add(f"{name}.run_s", best)
            r["modes"][_mode(lanes)] = {"compile_s": compile_s, "run_s": best, "rays_per_s": b.n_rays / best}
            r["hit_fraction"] = float(jnp.mean(jnp.isfinite(t_hit)))
            t_last[kind] = np.asarray(t_hit)
            steps_txt = f" (steps mean {r['steps_mean']:.1f}, max {r['steps_max']})" if b.report_steps else ""
            ctx.log(f"  {kind:6s} {_mode(lanes):10s}: compile {compile_s:.2f} s, run {best:.3f} s, "
                    f"{b.n_rays / best:,.0f} rays/s{steps_txt}")
        ctx.timings.add(f"{mesh.n_faces}.{_mode(lanes)}.compile_s", compile_s)
    return t_last


def _brute_force_check(cfg, ctx, mesh, sets, t_last):
    """Every triangle against every ray (the first ``brute_force_rays`` random rays): speed and agreement with the BVH."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.timing import time_jit

    b = cfg.bench
    nb = min(b.brute_force_rays, b.n_rays)
    oj, dj = (x[:nb] for x in sets["random"])
    tris = jnp.asarray(mesh.triangles(), oj.dtype)
    t_bf, bf_compile, bf_run = time_jit(lambda tr, o, d: _brute_force(tr, o, d, jnp, jax), tris, oj, dj)
    t_bf = np.asarray(t_bf)
    t_bvh = t_last["random"][:nb]
    agree = float(np.mean(np.isclose(t_bf, t_bvh, rtol=1e-4, atol=1e-4) | (np.isinf(t_bf) & np.isinf(t_bvh))))
    ctx.timings.add("brute_force.compile_s", bf_compile)
    ctx.timings.add("brute_force.run_s", bf_run)
    ctx.log(f"  brute force ({nb} random rays): {nb / bf_run:,.0f} rays/s, agreement with BVH {agree:.4f}")
    return {"n_faces": mesh.n_faces, "n_rays": nb, "compile_s": bf_compile, "run_s": bf_run,
            "rays_per_s": nb / bf_run, "agreement_with_bvh": agree}


def _growth(ctx, out):
    """Growth of run time with triangle count (best mode per ray set), first to last mesh."""
    a, z = out["meshes"][0], out["meshes"][-1]
    growth = {"faces_ratio": z["n_faces"] / a["n_faces"]}
    for kind in ("camera", "random"):
        ra = max(c["rays_per_s"] for c in a["rays"][kind]["modes"].values())
        rz = max(c["rays_per_s"] for c in z["rays"][kind]["modes"].values())
        growth[kind] = {"time_ratio": ra / rz, "loglog_slope": math.log(ra / rz) / math.log(growth["faces_ratio"])}
    out["growth"] = growth
    ctx.log(f"growth {a['n_faces']} → {z['n_faces']} faces (×{growth['faces_ratio']:.1f}): "
            + ", ".join(f"{k} time ×{growth[k]['time_ratio']:.2f} (slope {growth[k]['loglog_slope']:.2f})" for k in ("camera", "random")))
    if "brute_force" in out:
        bfr = out["brute_force"]["rays_per_s"]
        best_small = max(c["rays_per_s"] for c in a["rays"]["random"]["modes"].values())
        out["speedup_vs_brute_force"] = best_small / bfr
        ctx.log(f"BVH vs brute force on {a['n_faces']} faces (random rays): ×{best_small / bfr:.1f}")
