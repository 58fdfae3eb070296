"""Plates of 1–8 ℓ* under a normal light through the public path (papers/thin-walls.md).

load_scene_config → build_scene → renderer_exitance at the centre of the lit
(front) and far (back) face of a wide plate (a uniform light is a
superposition of pencil beams, so these are the plate's R and T per unit
irradiance), every registered profile semi-infinite and every registered slab profile
with thickness = "local", against adding-doubling (iadpython, 32 quadrature
points; diffuse: less the unscattered beam's share).

    PYTHONPATH=. nice -n 10 python papers/thin-walls/plates.py OUT.json [--taus 1,2,4,8] [--gs 0,0.5,0.9] [--local-only] [--n-samples N] [--at-random M]
"""

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

SA, SP, N = 0.014, 0.7, 1.61  # the seed's material: σt′ = 0.714 mm⁻¹, ℓ* = 1.40 mm
WIDTH, CELLS = 60.0, 40


def iad_diffuse(albedo, tau, g, n):
    import iadpython

    s = iadpython.Sample(a=albedo, b=tau, g=g, n=n, n_above=1.0, n_below=1.0, quad_pts=32)
    ur1, ut1, _, _ = s.rt()
    rf = ((n - 1) / (n + 1)) ** 2
    e = math.exp(-tau)
    tb = (1 - rf) ** 2 * e / (1 - rf**2 * e * e)
    rb = rf + (1 - rf) ** 2 * rf * e * e / (1 - rf**2 * e * e)
    return float(ur1) - rb, float(ut1) - tb


def write_obj(path, mesh):
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    with open(path, "w") as fh:
        fh.writelines(f"v {a:.9g} {b:.9g} {c:.9g}\n" for a, b, c in v)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)


def toml(mesh_path, g, n_samples=0, thickness="semi_infinite"):
    ss = SP / (1 - g)
    return f"""experiment = "thin_walls"
seed = 0
[medium]
sigma_a = [{SA}]
sigma_s = [{ss!r}]
g = {g}
n_o = {N}
delta_n = 0.0
optic_axis = [0.0, 0.0, 1.0]
[scene]
mesh = "{mesh_path}"
to_light = [0.0, 0.0, 1.0]
light_irradiance = [1.0]
background = [0.0, 0.0, 0.0]
[camera]
width = 8
height = 8
[render]
gather = "dense"
n_mesh_samples = {n_samples}
thickness = "{thickness}"
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--taus", default="1,2,4,8")
    ap.add_argument("--gs", default="0,0.5,0.9")
    ap.add_argument("--n-samples", type=int, default=0, help="render.n_mesh_samples (0: derived from the medium)")
    ap.add_argument("--local-only", action="store_true", help="only the thickness = 'local' variants")
    ap.add_argument("--at-random", type=int, default=0,
                    help="also at M uniform points of the central mesh cell (front and back): mean, min, max of R and T")
    a = ap.parse_args()
    import equinox as eqx

    from birefjax.geometry import slab_mesh
    from birefjax.render import renderer_exitance
    from birefjax.scatter import profile_names, slab_profile_names
    from birefjax.scene import (
        build_medium,
        build_scene,
        load_scene_config,
        render_settings,
    )

    ell = 1 / (SA + SP)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="thin-walls-"))
    for tau in [float(t) for t in a.taus.split(",")]:
        d = tau * ell
        obj = tmp / f"plate_{tau:g}.obj"
        write_obj(obj, slab_mesh(WIDTH, WIDTH, d, n_xy=CELLS))
        cfgp = tmp / f"plate_{tau:g}.toml"
        t0 = time.perf_counter()
        # the local rows on the scene of a render.thickness = "local" config (its derived sample set follows
        # the walls too: render.wall_spacing), the semi-infinite rows on the plain one
        scenes = {}
        for th in ("local",) if a.local_only else ("local", "semi_infinite"):
            cfgp.write_text(toml(obj, 0.0, a.n_samples, th))
            scenes[th] = build_scene(load_scene_config(cfgp))
            print(f"tau {tau:g} {th}: {scenes[th][1]['n_samples']} samples, {time.perf_counter() - t0:.0f} s", flush=True)
        pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -d]])
        nrm = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
        if a.at_random:  # the centre is a mesh vertex, the farthest point from the centroid samples around it
            xy = np.random.default_rng(0).uniform(-0.5, 0.5, (a.at_random, 2)) * (WIDTH / CELLS)
            pts = np.concatenate([pts, np.c_[xy, np.zeros(len(xy))], np.c_[xy, np.full(len(xy), -d)]])
            nrm = np.concatenate([nrm, np.tile([0.0, 0.0, 1.0], (len(xy), 1)), np.tile([0.0, 0.0, -1.0], (len(xy), 1))])
        for g in [float(x) for x in a.gs.split(",")]:
            cfgp.write_text(toml(obj, g, a.n_samples))
            cfg = load_scene_config(cfgp)
            scene_of = {th: eqx.tree_at(lambda s: s.medium, sc, build_medium(cfg.medium)) for th, (sc, _) in scenes.items()}
            info = scenes["local"][1]
            base = render_settings(cfg.render, 0.0)
            Ri, Ti = iad_diffuse((SP / (1 - g)) / (SA + SP / (1 - g)), (SA + SP / (1 - g)) * d, g, N)
            _, single = renderer_exitance(scene_of["local"], base.replace(multiple=False), pts, nrm)
            row = {"tau_l": tau, "d_mm": d, "g": g, "iad_R": Ri, "iad_T": Ti, "single_R": float(single[0]),
                   "single_T": float(single[1]), "n_samples": info["n_samples"],
                   "n_samples_semi_infinite": scenes["semi_infinite"][1]["n_samples"] if "semi_infinite" in scenes else None}
            variants = [(f"local+{p}", "local", base.replace(thickness="local", slab_profile=p, single_o=False, single_e=False,
                                                             specular=False)) for p in slab_profile_names()]
            if not a.local_only:
                variants += [(p, "semi_infinite", base.replace(profile=p, single_o=False, single_e=False, specular=False))
                             for p in profile_names()]
            for name, th, st in variants:
                try:
                    ms, _ = renderer_exitance(scene_of[th], st, pts, nrm)
                except Exception as e:  # a table out of its range, say so
                    row[name] = {"error": f"{type(e).__name__}: {e}"[:200]}
                    continue
                R, T = float(ms[0]) + row["single_R"], float(ms[1]) + row["single_T"]
                row[name] = {"R": R, "T": T, "ms_R": float(ms[0]), "ms_T": float(ms[1]), "err_R": R / Ri - 1, "err_T": T / Ti - 1}
                if a.at_random:
                    m = a.at_random
                    Rr = np.asarray(ms[2:2 + m], np.float64) + row["single_R"]
                    Tr = np.asarray(ms[2 + m:2 + 2 * m], np.float64)
                    row[name].update({f"random_{q}_{w}": float(f(v) / ref - 1) for q, v, ref in (("R", Rr, Ri), ("T", Tr, Ti))
                                      for w, f in (("mean", np.mean), ("min", np.min), ("max", np.max))})
            rows.append(row)
            print(json.dumps({k: (v if not isinstance(v, dict) else {q: round(w, 4) if isinstance(w, float) else w for q, w in v.items()})
                              for k, v in row.items()}), flush=True)
        print(f"tau {tau}: {time.perf_counter() - t0:.0f} s", flush=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
