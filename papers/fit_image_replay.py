"""A mesh Monte Carlo truth image fitted with the replayed walk (papers/fit-image.md).

The sphere of ``configs/fit_image.toml`` (10 mm, grey medium σa = 0.05,
σs = 1.0 mm⁻¹, g = 0, η = 1.4, the config's light and camera) walked twice
with recording on, at the same (σa₀, σs₀) and with two keys: walk B is the
data (its camera view through ``render.truth.truth_view``: a mesh-MC truth
image with the face tallies' σ), walk A the forward model
(``ReplayImageModel``, its variance added to σ²). Fits, from a start 40 %
off, of (1) B's image at σ₀ (the plain mesh-MC truth) and (2) B re-weighted
to σ₁ = (1.2 σa₀, 0.85 σs₀) (an unbiased MC image at σ₁, independent of A,
A recorded at σ₀ ≠ σ₁); per pixel and per face group (48 groups by
direction: the power Σ E_f A_f of each); per pixel also with σ from the model (σ² = V_A(θ̂)(1 + n_A/n_B),
not the data's own tallies). With ``--renderer`` also the renderer's fit of (1)
(terms single + multiple, no specular: the truth view has none), whose error
is the renderer's bias against the walk.

    python papers/fit_image_replay.py --photons 20000 [--renderer]
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from birefjax.fit import fit_image  # noqa: E402
from birefjax.fit.image import SUBSURFACE_TERMS  # noqa: E402
from birefjax.geometry import DirectionalLight  # noqa: E402
from birefjax.medium import Medium  # noqa: E402
from birefjax.montecarlo.replay import (  # noqa: E402
    ReplayImageModel,
    effective_sample_size,
    record_mesh_walk,
    replay_face_exitance,
)
from birefjax.render import truth_view  # noqa: E402
from birefjax.scene import build_scene, load_scene_config, render_settings  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


class GroupedReplay(eqx.Module):
    """The replayed walk's power per face group, ``(G, 1)``: Σ_{f∈g} E_f A_f (an ImageModel)."""

    records: object
    groups: np.ndarray
    areas: np.ndarray
    n_groups: int = eqx.field(static=True)

    def _per_face(self, medium):
        sa = jnp.ravel(jnp.asarray(medium.sigma_a))[0]
        ss = jnp.ravel(jnp.asarray(medium.sigma_s))[0]
        return replay_face_exitance(self.records, sa, ss)

    def render(self, medium):
        E, _ = self._per_face(medium)
        return jax.ops.segment_sum(E * self.areas.astype(E.dtype), self.groups, num_segments=self.n_groups).reshape(-1, 1)

    def variance(self, medium):
        _, V = self._per_face(medium)
        return jax.ops.segment_sum(V * (self.areas**2).astype(V.dtype), self.groups, num_segments=self.n_groups).reshape(-1, 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=os.path.join(HERE, "..", "configs", "fit_image.toml"))
    ap.add_argument("--photons", type=int, default=20000, help="photons per walk (A and B each)")
    ap.add_argument("--offset", type=float, default=0.4)
    ap.add_argument("--renderer", action="store_true")
    a = ap.parse_args()

    cfg = load_scene_config(a.config)
    scene, info = build_scene(cfg)
    sa0, ss0 = float(np.ravel(cfg.medium.sigma_a)[0]), float(np.ravel(cfg.medium.sigma_s)[0])
    g, n_o = float(cfg.medium.g), float(cfg.medium.n_o)
    med = lambda sa, ss: Medium(sigma_a=sa, sigma_s=ss, g=g, n_o=n_o)
    light = DirectionalLight(tuple(cfg.scene.to_light), 1.0)
    mesh = scene.mesh if hasattr(scene, "mesh") else None
    if mesh is None:
        from birefjax.scene import build_mesh

        mesh = build_mesh(cfg.scene)
    recs, walk = [], []
    for seed in (1, 2):
        t0 = time.perf_counter()
        _, rec = record_mesh_walk(jax.random.key(seed), mesh, med(sa0, ss0), n_photons=a.photons, source=light)
        walk.append(time.perf_counter() - t0)
        recs.append(rec)
        print(json.dumps({"walk": seed, "s": walk[-1], "rows": rec.n_records, "overflow": rec.overflow}), flush=True)
    A, B = recs
    truth1 = (1.2 * sa0, 0.85 * ss0)
    out = {"photons_per_walk": a.photons, "walk_s": walk, "loadavg_start": os.getloadavg()}
    fits = {}
    for name, (sa, ss) in (("sigma0", (sa0, ss0)), ("sigma1", truth1)):
        E, V = replay_face_exitance(B, sa, ss)
        view = truth_view(scene.bvh, scene.camera, med(sa, ss), np.asarray(E), np.sqrt(np.asarray(V)),
                          face_normals=mesh.face_normals(), birefringent=False, fresnel=cfg.render.fresnel)
        data, err = np.asarray(view.radiance, np.float64), np.asarray(view.stderr, np.float64)
        ok = np.asarray(view.mask, bool) & (err > 0) & (data > 0)
        model = ReplayImageModel.from_truth_view(A, view)
        truth = {"sigma_a": sa, "sigma_s_prime": ss * (1 - g)}
        init = {k: (1 + a.offset) * v for k, v in truth.items()}
        sig = np.where(ok, err, 1.0)
        t0 = time.perf_counter()
        r = fit_image(med(sa0, ss0), data, sig, settings=None, forward=model, init=init, mask=ok)
        row = {"pixels": int(ok.sum()), "median_rel_sigma_data": float(np.median(err[ok] / data[ok])),
               "ess_A": float(effective_sample_size(A, sa, ss)[1]), "ess_B": float(effective_sample_size(B, sa, ss)[1]),
               "wall_s": time.perf_counter() - t0, "success": bool(r.success), "adequate": r.adequate,
               "chi2_red": r.reduced_chi2, "model_variance": r.model_variance,
               "rel_error": {k: r.params[k] / v - 1 for k, v in truth.items()},
               "rel_stderr": {k: r.stderr[k] / v for k, v in truth.items()}}
        fits[f"replay_{name}"] = row
        print(json.dumps({name: row}), flush=True)
        # σ from the model, not the data: σ² = V_A(θ̂)·(1 + n_A/n_B) (A's variance at the fit, B's predicted from it;
        # independent of B's values, so no low-count bias from weights that follow the data), two passes
        th = dict(r.params)
        for _ in range(2):
            m1 = med(th["sigma_a"], th["sigma_s_prime"] / (1 - g))
            vpred = np.asarray(model.variance(m1), np.float64)[..., 0] * (1 + A.n_photons / B.n_photons)
            ok2 = ok & (vpred > 0)
            r2 = fit_image(med(sa0, ss0), data, np.where(ok2, np.sqrt(np.where(ok2, vpred, 1.0)), 1.0), settings=None,
                           forward=model, init=init, mask=ok2, model_variance=False)
            th = dict(r2.params)
        row = {"pixels": int(ok2.sum()), "success": bool(r2.success), "adequate": r2.adequate, "chi2_red": r2.reduced_chi2,
               "rel_error": {k: r2.params[k] / v - 1 for k, v in truth.items()},
               "rel_stderr": {k: r2.stderr[k] / v for k, v in truth.items()}}
        fits[f"replay_{name}_model_sigma"] = row
        print(json.dumps({name + "_model_sigma": row}), flush=True)
        if a.renderer and name == "sigma0":
            settings = render_settings(cfg.render, cfg.medium.delta_n)
            t0 = time.perf_counter()
            rr = fit_image(scene, data[..., None], sig[..., None], settings=settings, terms=SUBSURFACE_TERMS, init=init,
                           mask=ok)
            row = {"wall_s": time.perf_counter() - t0, "success": bool(rr.success), "adequate": rr.adequate,
                   "chi2_red": rr.reduced_chi2, "rel_error": {k: rr.params[k] / v - 1 for k, v in truth.items()},
                   "rel_stderr": {k: rr.stderr[k] / v for k, v in truth.items()}}
            fits["renderer_sigma0"] = row
            print(json.dumps({"renderer_sigma0": row}), flush=True)
    # Face groups: the sphere's faces binned by direction (8 polar bands about the light × 6 azimuth
    # sectors; groups with no exit left out); data and model are each group's power Σ_f E_f A_f
    # (per-face tallies of ~25 crossings are far from Gaussian, and σ from the same tallies biases
    # a χ² fit; a group has hundreds)
    c = np.asarray(mesh.vertices)[np.asarray(mesh.faces)].mean(axis=1)
    u = c / np.linalg.norm(c, axis=1, keepdims=True)
    ell = np.asarray(cfg.scene.to_light, np.float64)
    ell = ell / np.linalg.norm(ell)
    e1 = np.cross(ell, [0.0, 0.0, 1.0])
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(ell, e1)
    th_bin = np.minimum((np.arccos(np.clip(u @ ell, -1, 1)) / np.pi * 8).astype(int), 7)
    ph_bin = np.minimum(((np.arctan2(u @ e2, u @ e1) + np.pi) / (2 * np.pi) * 6).astype(int), 5)
    groups = th_bin * 6 + ph_bin
    areas = np.asarray(mesh.face_areas(), np.float64)
    grouped = GroupedReplay(A, groups, areas, 48)
    for name, (sa, ss) in (("sigma0", (sa0, ss0)), ("sigma1", truth1)):
        E, V = replay_face_exitance(B, sa, ss)
        P = np.bincount(groups, np.asarray(E, np.float64) * areas, minlength=48)
        VP = np.bincount(groups, np.asarray(V, np.float64) * areas**2, minlength=48)
        ok = (P > 0) & (VP > 0)
        truth = {"sigma_a": sa, "sigma_s_prime": ss * (1 - g)}
        init = {k: (1 + a.offset) * v for k, v in truth.items()}
        r = fit_image(med(sa0, ss0), P.reshape(48, 1), np.where(ok, np.sqrt(np.where(ok, VP, 1.0)), 1.0).reshape(48, 1),
                      settings=None, forward=grouped, init=init, mask=ok.reshape(48, 1))
        row = {"groups": int(ok.sum()), "median_rel_sigma_data": float(np.median(np.sqrt(VP[ok]) / P[ok])),
               "success": bool(r.success), "adequate": r.adequate, "chi2_red": r.reduced_chi2,
               "rel_error": {k: r.params[k] / v - 1 for k, v in truth.items()},
               "rel_stderr": {k: r.stderr[k] / v for k, v in truth.items()}}
        fits[f"replay_{name}_groups"] = row
        print(json.dumps({name + "_groups": row}), flush=True)
    out["fits"] = fits
    out["loadavg_end"] = os.getloadavg()
    print(json.dumps({"summary": out}), flush=True)


if __name__ == "__main__":
    main()
