"""The cup at the accurate setting against the 4.5e5-photon mesh MC truth, decomposed (papers/thin-walls.md).

Loads the truth chunks of /work/truth/cup_1e5/chunks (variants ``isotropic`` with re-entry and
``isotropic_no_reentry``; Δn = 0), builds the ``configs/mesh_truth.toml`` scene with a unit grey
light, and evaluates the renderer's multiple-scattering exitance at the 7 872 face centroids
(:func:`birefjax.render.renderer_exitance`, single scattering off) once per named setting; each
setting's per-face exitance is kept in ``OUT/<name>.npz`` (a rerun reuses it). Then it prints the
per-group table (:func:`birefjax.render.compare_groups`) of every setting against both truths.

    PYTHONPATH=. nice -n 10 python papers/thin-walls/cupgap.py OUT [name:key=value,key=value ...]

Keys: RenderSettings fields; ``cfg.section.key`` a config override (a scene of its own);
``jitter=true`` (a measurement, not the library's path): the bounce senders' gather at a uniform
point of a disk of the sample's own area in its tangent plane instead of at the sample itself (whose
own pair sits at r = 0), by a patched ``birefjax.render.bounce.bounce_irradiance``.
``cfg.medium.delta_n=0.03``: the birefringent variant (the e-ray's boundary modes traced; compared
with the walk's ``birefringent`` chunks too). ``every=N`` the renderer at every N-th face only (groups from those faces); ``at=random``
the renderer at one uniformly random point of each face (seed 0) instead of its centroid: with
the ``"centroids"`` sample set one sample sits on every face's centroid, and the gather's sum
there holds that sample's own pair at r = 0 (see papers/thin-walls.md, the cup decomposed);
a random point per face gives each group an unbiased mean of the face averages.

A setting ``b0:bounces=0`` is the accurate setting (mc_table, local walls, mesh entry) with
``bounces = 0``; the default list is ``b0:bounces=0 b2:bounces=2``.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

CHUNKS = Path("/work/truth/cup_1e5/chunks")
KINDS = ("outer", "inner", "up", "down", "other")


def truth(variant):
    from birefjax.montecarlo.mesh_chunks import load_mesh_result, merge_mesh_results
    from birefjax.render import multiple_part

    files = sorted(CHUNKS.glob(f"{variant}-*.npz"))
    files = [f for f in files if f.name.split("-")[0] == variant]
    r = merge_mesh_results([load_mesh_result(f) for f in files])
    fm, fe = multiple_part(r.face_exitance, r.face_exitance_errors, r.single_face_exitance, r.single_face_exitance_errors)
    return {"n": r.n_photons, "multiple": fm, "multiple_err": fe, "total": np.asarray(r.face_exitance, np.float64),
            "total_err": np.asarray(r.face_exitance_errors, np.float64), "single": np.asarray(r.single_face_exitance, np.float64)}


def parse(specs):
    out = []
    for s in specs:
        name, _, kv = s.partition(":")
        d = {}
        for item in filter(None, kv.split(",")):
            k, _, v = item.partition("=")
            d[k] = json.loads(v) if v[:1] in "0123456789-[{tf" else v
        out.append((name, d))
    return out


_ORIGINAL = {}


def _jitter(on):
    """Patch (or restore) ``bounce_irradiance`` so that the senders' query points are jittered over their cells."""
    import jax.numpy as jnp

    import birefjax.render.bounce as bounce

    if "f" not in _ORIGINAL:
        _ORIGINAL["f"] = bounce.bounce_irradiance
    if not on:
        bounce.bounce_irradiance = _ORIGINAL["f"]
        return

    def patched(scene, settings, E_lit, geom, *, plan=None, profile_fn=None, bounces=None, E_extra=None, coefficients=None, boundary=None):
        # bounce.bounce_irradiance with the senders' query points moved (the loop copied; x differs)
        from birefjax.render.stages import gathered_exitance

        s = scene.samples
        pts, nrm, A = s.points[geom.senders], s.normals[geom.senders], s.areas[geom.senders]
        u = np.random.default_rng(1).random((2, geom.senders.shape[0]))  # static count: host constants
        ex = jnp.where(jnp.abs(nrm[:, :1]) < 0.9, jnp.asarray([[1.0, 0, 0]], pts.dtype), jnp.asarray([[0, 1.0, 0]], pts.dtype))
        t1 = jnp.cross(nrm, ex)
        t1 = t1 / jnp.linalg.norm(t1, axis=1, keepdims=True)
        t2 = jnp.cross(nrm, t1)
        rad = jnp.sqrt(A / jnp.pi) * jnp.asarray(np.sqrt(u[0]), pts.dtype)
        phi = jnp.asarray(2 * np.pi * u[1], pts.dtype)
        x = pts + rad[:, None] * (jnp.cos(phi)[:, None] * t1 + jnp.sin(phi)[:, None] * t2)
        med = scene.medium.channels(E_lit.shape[1:])
        coef = bounce.transport_coefficients(med, geom, s.normals, birefringent=settings.single_e, fresnel=settings.fresnel) \
            if coefficients is None else coefficients
        walls = ()
        if settings.thickness == "local":
            walls = (s.normals[geom.senders], jnp.asarray(scene.sample_thickness, x.dtype)[geom.senders])
        E_b = None
        for _ in range(settings.bounces if bounces is None else bounces):
            src = E_b if E_extra is None else (E_extra if E_b is None else E_b + E_extra)
            Mq = gathered_exitance(scene, settings, x, E_lit, *walls, profile_fn=profile_fn, plan=plan, E_bounce=src, boundary=boundary)
            E_b = bounce.transport(coef, geom, Mq)
        return E_b if E_extra is None else (E_extra if E_b is None else E_b + E_extra)  # (no bounce_closure here)

    bounce.bounce_irradiance = patched


def main():
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    specs = parse(sys.argv[2:] or ["b0:bounces=0", "b2:bounces=2"])
    import dataclasses

    import jax.numpy as jnp

    from birefjax.geometry import DirectionalLight
    from birefjax.render import compare_groups, face_groups, renderer_exitance
    from birefjax.scene import (
        build_mesh,
        build_scene,
        load_scene_config,
        render_settings,
    )

    root = Path(__file__).resolve().parents[2]
    over = {"render.profile": "mc_table", "render.thickness": "local", "render.slab_profile": "mc_table",
            "render.bounces": 2, "render.entry_distance": "mesh", "medium.delta_n": 0.0}
    cfg = load_scene_config(root / "configs/mesh_truth.toml", over)
    mesh = build_mesh(cfg.scene)
    cen, nrm, areas = mesh.triangles().mean(axis=1), mesh.face_normals(), mesh.face_areas()
    groups, ng = face_groups(cen, nrm, n_height=3, n_angle=6, z_range=(float(mesh.bounds[0][2]), float(mesh.bounds[1][2])))
    scenes = {}
    res, picks = {}, {}
    for name, kw in specs:
        f = out / f"{name}.npz"
        every = int(kw.pop("every", 1))
        at = kw.pop("at", "centroid")
        _jitter(bool(kw.pop("jitter", False)))
        q = cen
        if at == "random":  # one uniform point per face: u, v uniform in the unit triangle (seed 0)
            uv = np.random.default_rng(0).random((mesh.n_faces, 2))
            flip = uv.sum(axis=1) > 1
            uv[flip] = 1 - uv[flip]
            tri = mesh.triangles()
            q = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
        pick = np.arange(0, mesh.n_faces, every)
        picks[name] = pick
        if f.exists():
            res[name] = np.load(f)["multiple"]
            continue
        over_cfg = {k[4:]: v for k, v in kw.items() if k.startswith("cfg.")}
        kw = {k: v for k, v in kw.items() if not k.startswith("cfg.")}
        key = json.dumps(over_cfg, sort_keys=True)
        if key not in scenes:
            c = load_scene_config(root / "configs/mesh_truth.toml", {**over, **over_cfg})
            scene, _ = build_scene(c)
            light = DirectionalLight(scene.light.to_light, jnp.ones((1,), scene.bvh.node_lo.dtype))
            scenes[key] = (c, dataclasses.replace(scene, light=light, background=jnp.zeros((1,), light.irradiance.dtype)))
        c, scene = scenes[key]
        dn = float(c.medium.delta_n)
        st = render_settings(c.render, dn).replace(specular=False, single_o=False)
        st = (st if dn else st.replace(single_e=False)).replace(**kw)
        t0 = time.perf_counter()
        ms, _ = renderer_exitance(scene, st, q[pick], nrm[pick])
        wall = time.perf_counter() - t0
        np.savez(f, multiple=ms, wall_s=wall, settings=json.dumps(kw), cfg=key, every=every, at=at)
        print(f"{name}: {kw} {key} {wall:.1f} s", flush=True)
        res[name] = ms
    tr = {"reentry": truth("isotropic"), "no_reentry": truth("isotropic_no_reentry")}
    if any("cfg.medium.delta_n" in kw for _, kw in specs):  # Δn ≠ 0 settings: against the birefringent walk too
        tr["birefringent"] = truth("birefringent")
    np.savez(out / "truth.npz", groups=groups, areas=areas, **{f"{k}_{q}": v[q] for k, v in tr.items() for q in ("multiple", "multiple_err", "total", "single")})
    rows = {}
    for tname, t in tr.items():
        for name, ms in res.items():
            p = picks[name]
            tab, summ = compare_groups(t["multiple"], t["multiple_err"], areas, groups, ms, areas[p], groups[p], ng, max_noise=0.2)
            rows[(tname, name)] = tab
            print(f"{name} vs {tname} ({t['n']} photons): ratio {summ['ratio']:.3f}, mean |rel| {summ['mean_abs_rel_error']:.3f}, "
                  f"groups {summ['groups_measured']}")
    ok = np.flatnonzero(rows[("reentry", specs[0][0])]["area"] > 0)
    print("group kind h ang  area  " + "  ".join(f"{n}/re {n}/no" for n in res))
    for g in ok:
        k, rem = divmod(int(g), 18)
        h, a = divmod(rem, 6)
        vals = "  ".join(f"{rows[('reentry', n)]['rel'][g] + 1:6.3f} {rows[('no_reentry', n)]['rel'][g] + 1:6.3f}" for n in res)
        print(f"{g:4d} {KINDS[k]:5s} {h} {60 * a:3d} {rows[('reentry', specs[0][0])]['area'][g]:7.1f} {vals}")


if __name__ == "__main__":
    main()
