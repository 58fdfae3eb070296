"""A recorded mesh-MC truth of the seed's cup (issue 28 item 3): the walk of
``configs/mesh_truth.toml``'s scene recorded once at the config's σ
(``[medium]``, grey), chunk by chunk, for the perturbation-MC replay
(:mod:`birefjax.montecarlo.replay`).

Resumable: chunk i (key ``fold_in(key(seed), i)``, ``record.photons_per_chunk``
photons) is written to ``record.folder`` (relative to the config file, outside
the run folder) as ``chunk_XXXX.npz`` through the atomic writer; a chunk whose
file exists with the same settings is skipped. When every chunk is there, they
are merged (:func:`birefjax.montecarlo.replay.merge_walk_records`) into
``cup_record.npz`` in the run folder, with the truth image of the record at σ₀
and at ``replay.sigma_a`` / ``replay.sigma_s`` (``ReplayImageModel`` over
:func:`birefjax.render.truth.truth_view`'s face and law arrays), photons/s and
the effective sample size. ``record.max_chunks`` > 0 stops after that many new
chunks (run again to go on).
"""

import dataclasses

from birefjax.config import param, section
from birefjax.scene import SceneSections


@dataclasses.dataclass(frozen=True)
class RecordSection:
    """The recorded walk, in chunks."""

    chunks: int = param(20, doc="chunks of the record (total photons = chunks × photons_per_chunk)", ge=1)
    photons_per_chunk: int = param(5000, doc="photons per chunk (one simulate_mesh call, key fold_in(seed, i))", ge=1)
    batch: int = param(512, doc="photon lanes per stream", ge=1)
    streams: int = param(2, doc="concurrent lane sets", ge=1)
    folder: str = param("replay_cup_chunks", doc="chunk folder, relative to the config file (kept between runs: resumable)")
    max_chunks: int = param(0, doc="new chunks in this run at most (0 = all that are missing)", ge=0)


@dataclasses.dataclass(frozen=True)
class ReplaySection:
    """A replayed query beside σ₀."""

    sigma_a: float = param(0.0168, doc="replayed σa", unit="mm^-1", ge=0)
    sigma_s: float = param(0.63, doc="replayed σs", unit="mm^-1", gt=0)


@dataclasses.dataclass(frozen=True)
class Config(SceneSections):
    record: RecordSection = section(RecordSection)
    replay: ReplaySection = section(ReplaySection)


SMOKE = {
    "camera.width": 24,
    "camera.height": 24,
    "scene.cup_segments": 16,
    "scene.cup_rings": 3,
    "record.chunks": 2,
    "record.photons_per_chunk": 64,
    "record.batch": 64,
    "record.folder": "../runs/replay_truth_smoke_chunks",
}


def _medium(cfg, sigma_a=None, sigma_s=None):
    from birefjax.medium import Medium

    m = cfg.medium
    sa = m.sigma_a[0] if sigma_a is None else sigma_a
    ss = m.sigma_s[0] if sigma_s is None else sigma_s
    return Medium(sigma_a=sa, sigma_s=ss, g=m.g, n_o=m.n_o, delta_n=m.delta_n,
                  optic_axis=m.optic_axis, n_outside=m.n_outside)


def run(cfg, ctx):
    import json
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.geometry import DirectionalLight, build_bvh, validate_mesh
    from birefjax.montecarlo.replay import (
        ReplayImageModel,
        effective_sample_size,
        load_walk_record,
        merge_walk_records,
        record_mesh_walk,
        replay_face_exitance,
    )
    from birefjax.render import truth_view
    from birefjax.scene import build_camera, build_mesh

    rc = cfg.record
    mesh = validate_mesh(build_mesh(cfg.scene, ctx.resolve))
    medium = _medium(cfg)
    folder = ctx.resolve(rc.folder)
    folder.mkdir(parents=True, exist_ok=True)
    want = dict(sigma_a=medium.sigma_a.item(), sigma_s=medium.sigma_s.item(), photons=rc.photons_per_chunk, seed=cfg.seed,
                batch=rc.batch, streams=rc.streams, n_faces=mesh.n_faces)
    key = jax.random.key(cfg.seed)
    new, walk_s, walk_photons, times = 0, 0.0, 0, []
    for i in range(rc.chunks):
        path = folder / f"chunk_{i:04d}.npz"
        if path.is_file():
            old = load_walk_record(path)
            tag = json.loads(old.provenance).get("chunk")
            if tag == dict(want, index=i):
                continue
            ctx.log(f"replay_truth: {path.name} has other settings ({tag}); recomputed")
        if rc.max_chunks and new >= rc.max_chunks:
            break
        t0 = time.perf_counter()
        _, rec = record_mesh_walk(jax.random.fold_in(key, i), mesh, medium, n_photons=rc.photons_per_chunk,
                                  source=DirectionalLight(cfg.scene.to_light, 1.0), batch=rc.batch, streams=rc.streams)
        dt = time.perf_counter() - t0
        prov = json.loads(rec.provenance)
        prov["chunk"] = dict(want, index=i)
        rec = dataclasses.replace(rec, provenance=json.dumps(prov))
        rec.save(path)
        new, walk_s, walk_photons = new + 1, walk_s + dt, walk_photons + rc.photons_per_chunk
        times.append(dt)
        ctx.log(f"replay_truth: chunk {i + 1}/{rc.chunks}: {rc.photons_per_chunk} photons in {dt:.1f} s "
                f"({rc.photons_per_chunk / dt:.0f} photons/s incl. compile), {rec.n_records} crossings, overflow {rec.overflow}")
    done = [folder / f"chunk_{i:04d}.npz" for i in range(rc.chunks)]
    # the first new chunk of a process compiles the walk (or loads it from the cache)
    warm = rc.photons_per_chunk * (len(times) - 1) / sum(times[1:]) if len(times) > 1 else None
    out = {"chunks_new": new, "walk_s": walk_s, "photons_per_s_incl_compile": walk_photons / walk_s if walk_s else None,
           "photons_per_s_warm": warm,
           "chunks_done": sum(p.is_file() for p in done), "chunks": rc.chunks, "folder": str(folder)}
    if not all(p.is_file() for p in done):
        ctx.log(f"replay_truth: {out['chunks_done']}/{rc.chunks} chunks recorded; run the same command again to go on")
        ctx.write_json("replay_truth.json", out)
        return out
    rec = merge_walk_records([load_walk_record(p) for p in done])
    rec.save(ctx.path("cup_record.npz"))
    dtype = jnp.zeros(()).dtype
    bvh, camera = build_bvh(mesh, dtype=dtype), build_camera(cfg.camera, dtype)
    bire = medium.delta_n.item() != 0
    E0, V0 = replay_face_exitance(rec, rec.sigma_a0, rec.sigma_s0)
    view = truth_view(bvh, camera, medium, np.asarray(E0), np.sqrt(np.asarray(V0)), face_normals=mesh.face_normals(),
                      birefringent=bire, fresnel=cfg.render.fresnel)
    model = ReplayImageModel.from_truth_view(rec, view)
    q = cfg.replay
    img0 = np.asarray(model.render(medium))
    img1 = np.asarray(model.render(_medium(cfg, q.sigma_a, q.sigma_s)))
    np.save(ctx.path("truth_sigma0.npy"), img0)
    np.save(ctx.path("truth_query.npy"), img1)
    _, ess0 = effective_sample_size(rec, rec.sigma_a0, rec.sigma_s0)
    _, ess1 = effective_sample_size(rec, q.sigma_a, q.sigma_s)
    out.update(n_photons=rec.n_photons, n_records=rec.n_records, overflow=rec.overflow, ess_sigma0=float(ess0), ess_query=float(ess1),
               image_max_rel_diff_sigma0=float(np.max(np.abs(img0[..., 0] - view.radiance) / np.maximum(np.abs(view.radiance), 1e-30))))
    ctx.log(f"replay_truth: {rec.n_photons} photons, {rec.n_records} crossings; ESS {float(ess0):.0f} → {float(ess1):.0f} at the query")
    ctx.write_json("replay_truth.json", out)
    return out
