"""The plates of plates.py against the mesh walk (papers/thin-walls.md, "The plates against the mesh walk").

Two steps:

    # 1. the walks (simulate_mesh, normal pencil beam at the centre of a 60 mm plate, Δn = 0, the
    #    plane-set path of a convex mesh); resumable: plates already in OUT are skipped
    PYTHONPATH=. nice -n 10 python papers/thin-walls/plates_mesh.py walk WALK.json \
        [--plates 1:0,2:0,...,8:0.9] [--photons 400000] [--photons-g 0.9:N]    # 12 plates: ≈ 2 min at load 9
    # 2. the table: the renderer's local rows (plates.py OUT.json --local-only) + the ballistic share
    PYTHONPATH=. python papers/thin-walls/plates_mesh.py table WALK.json PLATES.json

The renderer's R, T (``renderer_exitance`` at the centre of the lit and far face, ``local`` +
slab profile, plus its single scattering in front) hold the scattered light (k ≥ 1) per incident
power; the walk's lit-face and far-face exitance hold every exit, the unscattered beam's too. So
the table adds the ballistic share (1 − F) · ``slab_ballistic`` (per entering power there; F the
normal-incidence Fresnel reflectance) to the renderer's figures. Plate ``TAU:G``: thickness TAU ℓ*
(ℓ* = 1/σt′ of the seed's material, σa = 0.014, σs′ = 0.7 mm⁻¹, η = 1.61) at g = G, σs = σs′/(1 − g).
"""

import argparse
import json
import math
import time
from pathlib import Path

SA, SP, N = 0.014, 0.7, 1.61  # as plates.py
WIDTH = 60.0


def walk(a):
    import jax
    import numpy as np

    from birefjax.geometry import slab_mesh
    from birefjax.medium import Medium
    from birefjax.montecarlo import PencilBeam, simulate_mesh
    from birefjax.montecarlo.mesh import convex_planes

    out = Path(a.out)
    rows = json.loads(out.read_text()) if out.exists() else []
    done = {(r["tau_l"], r["g"]) for r in rows}
    per_g = {float(k): int(v) for k, v in (p.split(":") for p in a.photons_g.split(",") if p)}
    ell = 1 / (SA + SP)
    for p in a.plates.split(","):
        tau, g = (float(x) for x in p.split(":"))
        if (tau, g) in done:
            continue
        n = per_g.get(g, a.photons)
        d = tau * ell
        plate = slab_mesh(WIDTH, WIDTH, d)
        medium = Medium(sigma_a=SA, sigma_s=SP / (1 - g), g=g, n_o=N, delta_n=0.0, optic_axis=(0.0, 0.0, 1.0), n_outside=1.0)
        key = jax.random.fold_in(jax.random.key(a.seed), 1000 * int(round(tau * 10)) + int(round(g * 10)))
        t0 = time.perf_counter()
        res = simulate_mesh(key, plate, medium, n_photons=n, source=PencilBeam((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),
                            r_edges=np.linspace(0.0, 5 * ell, 11))
        dt = time.perf_counter() - t0
        nz = plate.face_normals()[:, 2]
        pf, pe = res.face_exitance * res.face_areas, res.face_exitance_errors * res.face_areas
        part = lambda sel, pf=pf, pe=pe: (float(np.sum(pf[sel])), float(np.sqrt(np.sum(pe[sel] ** 2))))
        R, Re = part(nz > 0.5)
        T, Te = part(nz < -0.5)
        side, _ = part(np.abs(nz) <= 0.5)
        row = {"tau_l": tau, "g": g, "d_mm": d, "photons": n, "seconds": dt, "walk_R": R, "walk_R_err": Re,
               "walk_T": T, "walk_T_err": Te, "walk_side": side, "specular": float(res.specular),
               "energy_balance": float(res.energy_balance),
               "path": "plane-set" if convex_planes(plate, 32) is not None else "BVH/grid"}
        rows.append(row)
        out.write_text(json.dumps(rows, indent=1))
        print(json.dumps({k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()}), flush=True)


def table(a):
    import jax

    jax.config.update("jax_enable_x64", True)
    from birefjax.scatter.tables import slab_ballistic

    walks = json.loads(Path(a.walk).read_text())
    plates = {(r["tau_l"], r["g"]): r for r in json.loads(Path(a.plates).read_text())}
    F = ((N - 1) / (N + 1)) ** 2
    print("| ℓ* | g | photons | walk R | walk T | renderer R | renderer T | R (z) | T (z) | T at random points | ballistic R₀ / T₀ |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    out = []
    for w in walks:
        p = plates.get((w["tau_l"], w["g"]))
        if p is None or a.variant not in p:
            continue
        g = w["g"]
        r0, t0 = (float(x) * (1 - F) for x in slab_ballistic(SA, SP, N, w["d_mm"], g=g))
        R, T = p[a.variant]["R"] + r0, p[a.variant]["T"] + t0
        zR, zT = (R - w["walk_R"]) / w["walk_R_err"], (T - w["walk_T"]) / w["walk_T_err"]
        eR, eT = R / w["walk_R"] - 1, T / w["walk_T"] - 1
        # plates.py --at-random: the mean over uniform points of the central cell (err_* relative to adding-doubling)
        v = p[a.variant]
        Tm = (1 + v["random_T_mean"]) * p["iad_T"] + t0 if "random_T_mean" in v else math.nan
        out.append({**w, "renderer_R": R, "renderer_T": T, "err_R": eR, "err_T": eT, "z_R": zR, "z_T": zT,
                    "ballistic_R": r0, "ballistic_T": t0, "n_samples": p.get("n_samples"), "renderer_T_random_mean": Tm})
        print(f"| {w['tau_l']:g} | {g:g} | {w['photons']} | {w['walk_R']:.4f} ± {w['walk_R_err']:.4f} | "
              f"{w['walk_T']:.4f} ± {w['walk_T_err']:.4f} | {R:.4f} | {T:.4f} | {100 * eR:+.1f} % ({zR:+.1f}) | "
              f"{100 * eT:+.1f} % ({zT:+.1f}) | {100 * (Tm / w['walk_T'] - 1):+.1f} % | {r0:.4f} / {t0:.4f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("walk")
    w.add_argument("out")
    w.add_argument("--plates", default="1:0,2:0,4:0,8:0,1:0.5,2:0.5,4:0.5,8:0.5,1:0.9,2:0.9,4:0.9,8:0.9",
                   help="TAU:G,... (thickness in ℓ*, g)")
    w.add_argument("--photons", type=int, default=400000, help="per plate (4e5: noise 0.2-0.3 %% on R and T)")
    w.add_argument("--photons-g", default="", help="G:N,... photons for plates at g = G")
    w.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("table")
    t.add_argument("walk")
    t.add_argument("plates")
    t.add_argument("--variant", default="local+mc_table")
    t.add_argument("--json", default="")
    a = ap.parse_args()
    walk(a) if a.cmd == "walk" else table(a)


if __name__ == "__main__":
    main()
