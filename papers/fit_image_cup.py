"""The seed's cup fitted from mesh Monte Carlo truth images (papers/fit-image.md, issue 28's second bullet).

Data: the 4.5×10⁵-photon mesh walk of ``configs/mesh_truth.toml`` (``/work/truth/cup_1e5/run_4e5``:
its per-face exitance and errors, walked without recording, an independent key) and halves of the
recorded walk of ``configs/replay_truth.toml`` (``--record-chunks``: its chunk folder, seed 1).
Forward models: the replayed record (``montecarlo.replay``; per face group,
:class:`~birefjax.montecarlo.replay.ReplayGroupModel`, and per pixel,
:class:`~birefjax.montecarlo.replay.ReplayImageModel`) and, with ``--renderer``, the renderer at
its accurate setting (``profile = "mc_table"``, ``thickness = "local"``, ``slab_profile =
"mc_table"``, ``entry_distance = "mesh"``, ``bounces``), per pixel of the truth's camera view
(``render.truth.truth_view``; terms single + multiple: the view has no specular, no background).
Every fit starts 40 % off (σ × 1.4). Truth: σa = 0.014, σs′ = 0.7 mm⁻¹ (g = 0, Δn = 0.03).

    python papers/fit_image_cup.py --record-chunks /work/truth/cup_record/chunks \
        --truth /work/truth/cup_1e5/run_4e5/truth_birefringent.npz [--renderer --size 64 --samples 8192]
    # the renderer fits of papers/fit-image.md (host loop; no record needed):
    python papers/fit_image_cup.py --truth /work/truth/cup_1e5/run_4e5/truth_birefringent.npz --no-replay \
        --renderer --fast --ballistic --size 64 --samples 8192 --bounces 2
    python papers/fit_image_cup.py --truth ... --no-replay --renderer --ballistic --model-sigma --size 48 --samples 4096
    # the replay per pixel with σ scaled to the model:
    python papers/fit_image_cup.py --record-chunks ... --truth ... --only-pixels --pearson 2
"""

import argparse
import json
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from birefjax.fit import fit_image  # noqa: E402
from birefjax.fit.image import SUBSURFACE_TERMS  # noqa: E402
from birefjax.medium import Medium  # noqa: E402
from birefjax.montecarlo.replay import (  # noqa: E402
    ReplayGroupModel,
    ReplayImageModel,
    effective_sample_size,
    load_walk_record,
    merge_walk_records,
)
from birefjax.render import face_groups, truth_view  # noqa: E402
from birefjax.scene import build_mesh, build_scene, load_scene_config, render_settings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def cpu_wall():
    return time.process_time(), time.perf_counter()


def row(r, truth, t0):
    c, w = cpu_wall()
    return {"success": bool(r.success), "adequate": r.adequate, "chi2_red": float(r.reduced_chi2), "dof": int(r.dof),
            "rel_error": {k: r.params[k] / v - 1 for k, v in truth.items()},
            "rel_stderr": {k: r.stderr[k] / v for k, v in truth.items()},
            "model_variance": r.model_variance, "steps": int(r.steps), "p_value": r.p_value,
            "wall_s": w - t0[1], "cpu_s": c - t0[0], "warnings": list(r.warnings)}


def group_data(E, e, areas, groups, n_groups):
    P = np.bincount(groups, E * areas, n_groups)
    V = np.bincount(groups, (e * areas) ** 2, n_groups)
    ok = (P > 0) & (V > 0)
    return P.reshape(-1, 1, 1), np.sqrt(np.where(ok, V, 1.0)).reshape(-1, 1, 1), ok.reshape(-1, 1, 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "mesh_truth.toml"))
    ap.add_argument("--record-chunks", default=None, help="replay_truth's chunk folder (chunk_XXXX.npz; not with --no-replay)")
    ap.add_argument("--truth", required=True, help="mesh_truth's truth_birefringent.npz")
    ap.add_argument("--offset", type=float, default=0.4)
    ap.add_argument("--renderer", action="store_true")
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--size", type=int, default=64, help="renderer fit: camera pixels per side")
    ap.add_argument("--samples", type=int, default=8192, help="renderer fit: mesh samples")
    ap.add_argument("--bounces", type=int, default=2)
    ap.add_argument("--ballistic", action="store_true", help="renderer fit: render.ballistic (the light's unscattered paths)")
    ap.add_argument("--loop", default="auto", choices=("auto", "host", "device"), help="fit_image's loop")
    ap.add_argument("--fast", action="store_true", help="also fit with the fast setting (dipole, planar entry, no walls)")
    ap.add_argument("--max-steps", type=int, default=64)
    ap.add_argument("--pearson", type=int, default=0, help="replay per pixel: refits with σ scaled to the model (iterations)")
    ap.add_argument("--model-sigma", action="store_true", help="renderer fits: again with sigma_scaling = 'model'")
    ap.add_argument("--only-pixels", action="store_true", help="replay: the per-pixel fits only")
    ap.add_argument("--out", default=None, help="JSON of all rows")
    a = ap.parse_args()

    cfg = load_scene_config(a.config)
    m = cfg.medium
    sa0, ss0 = float(m.sigma_a[0]), float(m.sigma_s[0])
    med = lambda sa, ss: Medium(sigma_a=sa, sigma_s=ss, g=m.g, n_o=m.n_o, delta_n=m.delta_n, optic_axis=m.optic_axis,
                                n_outside=m.n_outside)
    truth = {"sigma_a": sa0, "sigma_s_prime": ss0 * (1 - m.g)}
    init = {k: (1 + a.offset) * v for k, v in truth.items()}
    mesh = build_mesh(cfg.scene)
    tz = np.load(a.truth)
    E_B, e_B = np.asarray(tz["face_exitance"], np.float64), np.asarray(tz["face_exitance_errors"], np.float64)
    areas = mesh.face_areas()
    assert E_B.shape == (mesh.n_faces,) and np.allclose(tz["areas"], areas), "truth of another mesh"
    # mesh_truth's face groups (3 heights × 6 angles × orientation)
    groups, n_groups = face_groups(np.asarray(mesh.vertices)[np.asarray(mesh.faces)].mean(axis=1), mesh.face_normals(),
                                   n_height=3, n_angle=6)
    out = {"loadavg_start": os.getloadavg(), "truth_photons": int(tz["n_photons"]), "truth": truth, "start": init}
    if not a.no_replay:
        chunks = sorted(Path(a.record_chunks).glob("chunk_*.npz"))
        recs = [load_walk_record(p) for p in chunks]
        half = len(recs) // 2
        A = merge_walk_records(recs)
        A1, A2 = merge_walk_records(recs[:half]), merge_walk_records(recs[half:])
        out.update(record_photons=A.n_photons, record_rows=A.n_records, halves_photons=[A1.n_photons, A2.n_photons],
                   record_sigma=[A.sigma_a0, A.sigma_s0], groups=int(n_groups))
    print(json.dumps(out), flush=True)
    fits = out["fits"] = {}

    def show(name, r):
        fits[name] = r
        print(json.dumps({name: r}), flush=True)

    if not a.no_replay:
        # 1. mesh_truth's independent walk (σ₀) per face group, the whole record as the model
        if not a.only_pixels:
            P, S, ok = group_data(E_B, e_B, areas, groups, n_groups)
            model = ReplayGroupModel(A, groups, n_groups)
            t0 = cpu_wall()
            r = fit_image(med(sa0, ss0), P, S, settings=None, forward=model, init=init, mask=ok)
            show("replay_groups_meshtruth_sigma0", dict(row(r, truth, t0), groups_fitted=int(ok.sum()),
                                                         median_rel_sigma_data=float(np.median(S[ok] / P[ok]))))
        # 2. the same data per pixel (σ from the truth's face tallies; the low-count bias of papers/fit-image.md)
        bvh_scene, _ = build_scene(cfg)
        view = truth_view(bvh_scene.bvh, bvh_scene.camera, med(sa0, ss0), E_B, e_B, face_normals=mesh.face_normals(),
                          birefringent=m.delta_n != 0, fresnel=cfg.render.fresnel)
        data, err = np.asarray(view.radiance), np.asarray(view.stderr)
        okp = np.asarray(view.mask) & (err > 0) & (data > 0)
        t0 = cpu_wall()
        r = fit_image(med(sa0, ss0), data, np.where(okp, err, 1.0), settings=None, forward=ReplayImageModel.from_truth_view(A, view),
                      init=init, mask=okp)
        show("replay_pixels_meshtruth_sigma0", dict(row(r, truth, t0), pixels=int(okp.sum()),
                                                     median_rel_sigma_data=float(np.median(err[okp] / data[okp]))))
        # 2b. the same, σ scaled to the model (a face tally's variance ∝ its mean: σ_p = σ_data,p √(m_p/d_p), iterated from
        #     the fit): weights no longer follow the data's own fluctuations (Neyman's χ² → Pearson's)
        fw = ReplayImageModel.from_truth_view(A, view)
        for it in range(a.pearson):
            mod = np.asarray(r.model_images[0], np.float64).reshape(data.shape)
            err_m = err * np.sqrt(np.clip(np.where(okp, mod, 1.0) / np.where(okp, data, 1.0), 0.05, 20.0))
            t0 = cpu_wall()
            r = fit_image(med(sa0, ss0), data, np.where(okp, err_m, 1.0), settings=None, forward=fw,
                          init={k: r.params[k] for k in truth}, mask=okp)
            show(f"replay_pixels_meshtruth_sigma0_model_sigma_iter{it + 1}", dict(row(r, truth, t0), pixels=int(okp.sum())))
        # 3. the record's halves: half 2 re-weighted to σ₁ (an unbiased walk estimate there) fitted with half 1
        #    (recorded at σ₀ ≠ σ₁); and half 2 at σ₀
        for tag, (sa, ss) in () if a.only_pixels else (("sigma0", (sa0, ss0)), ("sigma1", (1.2 * sa0, 0.9 * ss0))):
            t1 = {"sigma_a": sa, "sigma_s_prime": ss * (1 - m.g)}
            m2 = ReplayGroupModel(A2, groups, n_groups)
            P2 = np.asarray(m2.render(med(sa, ss)), np.float64)
            V2 = np.asarray(m2.variance(med(sa, ss)), np.float64)
            ok2 = (P2 > 0) & (V2 > 0)
            t0 = cpu_wall()
            r = fit_image(med(sa0, ss0), P2, np.sqrt(np.where(ok2, V2, 1.0)), settings=None,
                          forward=ReplayGroupModel(A1, groups, n_groups), init={k: (1 + a.offset) * v for k, v in t1.items()},
                          mask=ok2)
            show(f"replay_groups_halves_{tag}", dict(row(r, t1, t0), truth=t1, groups_fitted=int(ok2.sum()),
                                                     ess_A1=float(effective_sample_size(A1, sa, ss)[1]),
                                                     ess_A1_sigma0=float(effective_sample_size(A1, sa0, ss0)[1])))
    settings_sets = []
    if a.renderer:  # the accurate setting
        settings_sets.append(("renderer_accurate", {
            "render.profile": "mc_table", "render.thickness": "local", "render.slab_profile": "mc_table",
            "render.entry_distance": "mesh", "render.bounces": a.bounces, "render.ballistic": a.ballistic}))
    if a.fast:  # the fast setting: dipole, planar entry, semi-infinite walls, no light between surfaces
        settings_sets.append(("renderer_fast", {"render.profile": "dipole", "render.entry_distance": "planar"}))
    for tag, extra in settings_sets:
        over = {"camera.width": a.size, "camera.height": a.size, "render.n_mesh_samples": a.samples, **extra}
        rcfg = load_scene_config(a.config, over)
        t0 = cpu_wall()
        scene, info = build_scene(rcfg)
        st = render_settings(rcfg.render, rcfg.medium.delta_n)
        view = truth_view(scene.bvh, scene.camera, med(sa0, ss0), E_B, e_B, face_normals=mesh.face_normals(),
                          birefringent=m.delta_n != 0, fresnel=rcfg.render.fresnel)
        data, err = np.asarray(view.radiance), np.asarray(view.stderr)
        okp = np.asarray(view.mask) & (err > 0) & (data > 0)
        # the renderer at the truth's own material against the truth (the bias the fit absorbs)
        # (through the host loop's own model program and keyed cache, so the fit below compiles it no second time)
        from birefjax.fit.image import _host_model, renderer_view
        from birefjax.render.gather import gather_compiler_options
        from birefjax.render.image import compile_stage

        rv = renderer_view(scene, st, terms=SUBSURFACE_TERMS)
        call, c_truth = compile_stage(_host_model, {k: jax.numpy.asarray(v, jax.numpy.float64) for k, v in truth.items()},
                                      (scene.medium, (rv,)), compiler_options=gather_compiler_options())
        t_truth = cpu_wall()
        at_truth = np.asarray(call(), np.float64).reshape(data.shape + (-1,))
        t_truth = [cpu_wall()[i] - t_truth[i] for i in (0, 1)]
        setup = cpu_wall()
        # one channel fitted: the config's 3-value background makes the grey light 3 identical channels of the model
        # (one gather: the light's colour multiplies after it); the data broadcast to them, only channel 0 in the mask
        nch = at_truth.shape[-1]
        m3 = np.zeros(okp.shape + (nch,), bool)
        m3[..., 0] = okp
        at_truth = at_truth[..., 0]
        r = fit_image(scene, data[..., None], np.where(okp, err, 1.0)[..., None], settings=st, terms=SUBSURFACE_TERMS,
                      init=init, mask=m3, loop=a.loop, max_steps=a.max_steps)
        model = r.model_images[0][..., 0]
        show(f"{tag}_pixels_meshtruth_sigma0",
             dict(row(r, truth, setup), pixels=int(okp.sum()), size=a.size, samples=a.samples, overrides=extra,
                  setup_wall_s=setup[1] - t0[1], setup_cpu_s=setup[0] - t0[0], compile_s=r.compile_s, loop=r.loop,
                  model_compile_s_at_truth=c_truth, model_run_s=t_truth[1], model_run_cpu_s=t_truth[0],
                  model_runs=r.model_runs, jacobian_runs=r.jacobian_runs, fitted=dict(r.params),
                  at_truth_over_truth_power=float(np.sum(at_truth[okp]) / np.sum(data[okp])),
                  chi2_red_at_truth=float(np.mean(((at_truth - data)[okp] / err[okp]) ** 2)),
                  fitted_over_truth_power=float(np.sum(model[okp]) / np.sum(data[okp])),
                  median_rel_sigma_data=float(np.median(err[okp] / data[okp]))))
        if a.model_sigma:  # the same fit with σ scaled to the model (fit_image's sigma_scaling; the programs reused)
            t1 = cpu_wall()
            r2 = fit_image(scene, data[..., None], np.where(okp, err, 1.0)[..., None], settings=st, terms=SUBSURFACE_TERMS,
                           init=init, mask=m3, loop=a.loop, max_steps=a.max_steps, sigma_scaling="model")
            show(f"{tag}_pixels_meshtruth_sigma0_model_sigma",
                 dict(row(r2, truth, t1), compile_s=r2.compile_s, loop=r2.loop, model_runs=r2.model_runs,
                      jacobian_runs=r2.jacobian_runs, fitted=dict(r2.params)))
    out["loadavg_end"] = os.getloadavg()
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
