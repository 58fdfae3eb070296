"""Benchmark: re-weighting recorded mesh-walk exits for a new (σa, σs)
(:mod:`birefjax.montecarlo.replay`, issue 28 item 3; target ≤ 1 s per 10⁶
exits, jit warm).

A small walk is recorded on a cube (``[walk]``: plane-set path, pencil
beam); its rows are resampled with replacement to ``bench.n_records`` rows
(the timing depends on the row count and the face count only; resampled rows
are not a valid record of more photons and are used for timing only). Timed,
each compiled once (compile time = first call − fastest later call): the
face exitance and its variance at a new (σa, σs); the same with the gradient
of the total in (σa, σs); and a ``ReplayImageModel`` render of an
``image_size``² face map with its forward-mode Jacobian in (σa, σs′), the
call ``birefjax.fit.fit_image`` makes per step. Also reported, on the real
(not resampled) record: the replay at σ₀ against the walk's own
``face_exitance`` (self-consistency) and the effective sample size at the
timed (σa, σs).
"""

import dataclasses
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class WalkSection:
    """The recorded walk (a cube under a pencil beam)."""

    photons: int = param(4000, doc="photons of the recorded walk", ge=1)
    cube_mm: float = param(4.0, doc="cube edge", unit="mm", gt=0)
    sigma_a: float = param(0.1, doc="recorded σa₀", unit="mm^-1", ge=0)
    sigma_s: float = param(1.0, doc="recorded σs₀", unit="mm^-1", gt=0)
    g: float = param(0.3, doc="HG mean cosine", abs_lt=1)
    n_o: float = param(1.4, doc="refractive index", gt=0)
    batch: int = param(256, doc="walk lanes", ge=1)


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Sizes of the timed re-weighting."""

    n_records: int = param(1_000_000, doc="rows re-weighted per call (resampled from the record)", ge=1)
    sigma_a: float = param(0.13, doc="query σa", unit="mm^-1", ge=0)
    sigma_s: float = param(0.78, doc="query σs", unit="mm^-1", gt=0)
    image_size: int = param(256, doc="side of the face-map image of the image-model timing (0 = skip)", ge=0)
    repeats: int = param(5, doc="timed calls after the compiling one (fastest and median reported)", ge=1)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    walk: WalkSection = section(WalkSection)
    bench: BenchSection = section(BenchSection)


SMOKE = {"walk.photons": 500, "bench.n_records": 20_000, "bench.image_size": 32, "bench.repeats": 2}


def _timed(fn, repeats):
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    best = min(ts)
    return {"compile_s": max(first - best, 0.0), "run_s": best, "run_median_s": sorted(ts)[len(ts) // 2]}


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.geometry import box_mesh
    from birefjax.medium import Medium
    from birefjax.montecarlo import PencilBeam
    from birefjax.montecarlo.replay import (
        ReplayImageModel,
        WalkRecord,
        effective_sample_size,
        record_mesh_walk,
        replay_face_exitance,
    )

    w, b = cfg.walk, cfg.bench
    cube = box_mesh((w.cube_mm,) * 3, center=(0.0, 0.0, w.cube_mm / 2))
    medium = Medium(sigma_a=w.sigma_a, sigma_s=w.sigma_s, g=w.g, n_o=w.n_o)
    t0 = time.perf_counter()
    res, rec = record_mesh_walk(jax.random.key(cfg.seed), cube, medium, n_photons=w.photons,
                                source=PencilBeam((0.0, 0.0, -1.0), (0.0, 0.0, 1.0)), batch=w.batch)
    walk_s = time.perf_counter() - t0
    E0, _ = replay_face_exitance(rec, w.sigma_a, w.sigma_s)
    lit = res.face_exitance > 0
    self_err = float(np.max(np.abs(np.asarray(E0)[lit] / res.face_exitance[lit] - 1))) if lit.any() else 0.0
    _, ess0 = effective_sample_size(rec, w.sigma_a, w.sigma_s)
    _, ess1 = effective_sample_size(rec, b.sigma_a, b.sigma_s)
    ctx.log(f"bench_replay: recorded {rec.n_records} crossings of {w.photons} photons in {walk_s:.1f} s (incl. compile); "
            f"replay at σ₀ vs face_exitance: max rel. diff {self_err:.1e}; ESS {float(ess0):.0f} → {float(ess1):.0f} at the query")

    rng = np.random.default_rng(cfg.seed)
    pick = rng.integers(0, rec.n_records, size=b.n_records)
    big = WalkRecord(
        face=rec.face[pick], k=rec.k[pick], path_length=rec.path_length[pick], weight=rec.weight[pick], face_areas=rec.face_areas,
        sigma_a0=rec.sigma_a0, sigma_s0=rec.sigma_s0, g=rec.g, n_o=rec.n_o, delta_n=rec.delta_n, n_outside=rec.n_outside,
        optic_axis=rec.optic_axis, n_photons=b.n_records, scale=rec.scale, normalisation=rec.normalisation, overflow=0,
        provenance='{"resampled": true}',
    )
    big = jax.device_put(big)
    dtype = jnp.asarray(big.weight).dtype
    sa, ss = jnp.asarray(b.sigma_a, dtype), jnp.asarray(b.sigma_s, dtype)
    areas = jnp.asarray(big.face_areas, dtype)
    value = jax.jit(lambda r, a, s: replay_face_exitance(r, a, s))
    grad = jax.jit(jax.value_and_grad(lambda r, a, s: jnp.sum(replay_face_exitance(r, a, s)[0] * areas), argnums=(1, 2)))
    out = {"n_records": b.n_records, "n_faces": big.n_faces, "dtype": str(dtype), "walk_photons": w.photons,
           "walk_crossings": rec.n_records, "walk_s_incl_compile": walk_s, "self_consistency_max_rel": self_err,
           "ess_sigma0": float(ess0), "ess_query": float(ess1), "timings": {}}
    out["timings"]["exitance"] = _timed(lambda: value(big, sa, ss), b.repeats)
    out["timings"]["exitance_and_grad"] = _timed(lambda: grad(big, sa, ss), b.repeats)
    if b.image_size:
        n = b.image_size
        face = rng.integers(-1, big.n_faces, size=(n, n))
        law = rng.uniform(0.1, 0.3, size=(n, n))
        model = ReplayImageModel(big, face, law)
        g = w.g
        img = jax.jit(lambda a, s: model.render(Medium.from_reduced(a, s, g, n_o=w.n_o)))
        jac = jax.jit(jax.jacfwd(lambda a, s: model.render(Medium.from_reduced(a, s, g, n_o=w.n_o)), argnums=(0, 1)))
        a1, s1 = jnp.asarray([b.sigma_a], dtype), jnp.asarray([b.sigma_s * (1 - g)], dtype)
        out["timings"]["image"] = _timed(lambda: img(a1, s1), b.repeats)
        out["timings"]["image_jacobian"] = _timed(lambda: jac(a1, s1), b.repeats)
    for name, t in out["timings"].items():
        ctx.timings.add(f"{name}.compile_s", t["compile_s"])
        ctx.timings.add(f"{name}.run_s", t["run_s"])
        ctx.log(f"{name:18s} {b.n_records} rows: compile {t['compile_s']:.2f} s, run {t['run_s'] * 1e3:.1f} ms "
                f"(median {t['run_median_s'] * 1e3:.1f} ms)")
    ctx.write_json("bench_replay.json", out)
    return out
