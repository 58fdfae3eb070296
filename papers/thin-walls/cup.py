"""The seed's cup (configs/mesh_truth.toml) with semi-infinite and local thickness (papers/thin-walls.md).

(1) Per face group (render.face_groups: 3 heights × 6 angles × outer/inner/rim/base),
the renderer's multiple-scattering exitance at a subset of face centroids,
thickness = "local" (multipole) over "semi_infinite" (dipole), dense gather.
(2) Cost: render_image of the cup at SIZE², the semi-infinite table
(profile "mc_table"; auto: the tree, and dense) vs local (slab profile
"mc_table", and "multipole"), back to back, best of 2 runs after a warm-up
compile; then the local "mc_table" re-rendered with a new σa (the
visibility and the sample set kept).

    PYTHONPATH=. nice -n 10 python papers/thin-walls/cup.py OUT.json [--every 8] [--size 128] [--skip-groups]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--skip-groups", action="store_true")
    a = ap.parse_args()
    from birefjax.render import (
        face_groups,
        render_image,
        renderer_exitance,
        with_sample_thickness,
    )
    from birefjax.scene import (
        build_mesh,
        build_scene,
        load_scene_config,
        render_settings,
    )

    root = Path(__file__).resolve().parents[2]
    cfg = load_scene_config(root / "configs/mesh_truth.toml", {"camera.width": a.size, "camera.height": a.size})
    scene, info = build_scene(cfg)
    scene = with_sample_thickness(scene)
    d = np.asarray(scene.sample_thickness)
    out = {"n_samples": info["n_samples"], "sample_thickness_mm": {"p5": float(np.percentile(d, 5)), "median": float(np.median(d)),
                                                                     "p95": float(np.percentile(d, 95))}}
    base = render_settings(cfg.render, cfg.medium.delta_n).replace(single_o=False, specular=False)
    if not a.skip_groups:
        mesh = build_mesh(cfg.scene)
        tri = mesh.triangles()
        cen, nrm = tri.mean(axis=1), mesh.face_normals()
        groups, ng = face_groups(cen, nrm, n_height=3, n_angle=6)  # mesh_truth.toml [mc]
        pick = np.arange(0, mesh.n_faces, a.every)
        res = {}
        for name, st in [("semi_infinite", base.replace(gather="dense")), ("local", base.replace(gather="dense", thickness="local"))]:
            t0 = time.perf_counter()
            ms, _ = renderer_exitance(scene, st, cen[pick], nrm[pick])
            res[name] = ms
            out[f"{name}_exitance_s"] = time.perf_counter() - t0
        g = groups[pick]
        A = mesh.face_areas()[pick]
        rows = []
        for k in range(ng):
            sel = g == k
            if not sel.any():
                continue
            si = float(np.sum(A[sel] * res["semi_infinite"][sel]) / A[sel].sum())
            lo = float(np.sum(A[sel] * res["local"][sel]) / A[sel].sum())
            o, rem = divmod(k, 18)
            h, ang = divmod(rem, 6)
            rows.append({"group": k, "orientation": ["outer", "inner", "up", "down", "other"][o], "height": h,
                         "angle_deg": f"{60 * ang}-{60 * ang + 60}", "semi_infinite": si, "local": lo, "ratio": lo / si if si > 0 else None,
                         "n_faces": int(sel.sum())})
        out["groups"] = rows
        for r in rows:
            print(json.dumps(r), flush=True)
    # cost, back to back
    cost = {}
    tab = base.replace(single_o=True, profile="mc_table")
    variants = [("semi_infinite_auto", tab), ("semi_infinite_dense", tab.replace(gather="dense")),
                ("local", tab.replace(thickness="local", slab_profile="mc_table")),
                ("local_multipole", tab.replace(thickness="local", slab_profile="multipole"))]
    vis = None
    for rep in range(3):
        for name, st in variants:
            t0 = time.perf_counter()
            im = render_image(scene, st, visibility=vis)
            dt = time.perf_counter() - t0
            vis = im["visibility"]
            if rep > 0:
                cost[name] = min(cost.get(name, 1e9), dt)
            print(name, rep, f"{dt:.2f} s", im["gather_method"], flush=True)
    import equinox as eqx
    import jax.numpy as jnp

    med = scene.medium
    for k in range(2):  # new material values: the per-material table rebuilt, nothing recompiled
        scene2 = eqx.tree_at(lambda sc: sc.medium.sigma_a, scene, med.sigma_a * (1.1 + 0.1 * k) + jnp.zeros_like(med.sigma_a))
        t0 = time.perf_counter()
        render_image(scene2, variants[2][1], visibility=vis)
        cost[f"local_new_material_{k}"] = time.perf_counter() - t0
        print("local new material", k, f"{cost[f'local_new_material_{k}']:.2f} s", flush=True)
    out["cost_s"] = cost
    out["cost_ratio_local_vs_auto"] = cost["local"] / cost["semi_infinite_auto"]
    out["cost_ratio_local_vs_dense"] = cost["local"] / cost["semi_infinite_dense"]
    out["size"] = a.size
    print(json.dumps({k: v for k, v in out.items() if k != "groups"}), flush=True)
    Path(a.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
