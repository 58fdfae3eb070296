"""Issue 28's round trip, outside the test suite (papers/fit-image.md).

The issue's path: ``birefjax.scene.load_scene_config`` → ``build_scene`` →
``render_image`` → ``fit_image``, on ``configs/fit_image.toml`` (a 10 mm
sphere, grey medium): one clean image, ``--draws`` Gaussian noise draws of
σ = ``--rel-sigma`` × the pixel value, each fitted from a start ``--offset``
off the truth (even draws above, odd below), in one process (one compile:
every fit after the first reuses the program). Prints one JSON line per fit
and a summary (errors, 1σ coverage, pulls, times: wall and process CPU).

    python papers/fit_image_roundtrip.py                   # 48², 20 draws
    python papers/fit_image_roundtrip.py --size 256 --draws 3 --cache DIR   # the 256² time

``--cache DIR``: JAX's persistent compile cache in DIR (``birefjax.enable_cache``);
run twice, the second process's first fit is the one with a warm compile
cache (its ``compile_s``: the load from disk).

Reference: the parameters that rendered the image (a consistency test of
the fit; the coverage checks the reported σ).
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from birefjax.fit import fit_image  # noqa: E402
from birefjax.fit.image import medium_parameters  # noqa: E402
from birefjax.render import render_image  # noqa: E402
from birefjax.scene import build_scene, load_scene_config, render_settings  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=os.path.join(HERE, "..", "configs", "fit_image.toml"))
    ap.add_argument("--size", type=int, default=48, help="camera width = height (px)")
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--rel-sigma", type=float, default=0.01)
    ap.add_argument("--offset", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=None, help="persistent compile cache folder (default: off)")
    a = ap.parse_args()
    if a.cache:
        import birefjax

        birefjax.enable_cache(a.cache)

    t0 = time.perf_counter()
    cfg = load_scene_config(a.config, {"camera.width": a.size, "camera.height": a.size})
    scene, info = build_scene(cfg)
    settings = render_settings(cfg.render, cfg.medium.delta_n)
    out = render_image(scene, settings)
    img = np.asarray(out["total"], np.float64)
    print(json.dumps({"setup_and_render_s": time.perf_counter() - t0, "scene": info, "gather": out["gather_method"],
                      "object_px": int(np.asarray(out["mask"]).sum()), "shape": list(img.shape)}), flush=True)
    truth = medium_parameters(scene.medium)
    free = ("sigma_a", "sigma_s_prime")
    sig = a.rel_sigma * np.abs(img)
    rng = np.random.default_rng(a.seed)
    rows = []
    for i in range(a.draws):
        data = img + sig * rng.standard_normal(img.shape)
        f = 1 + a.offset if i % 2 == 0 else 1 - a.offset
        w0, c0 = time.perf_counter(), time.process_time()
        r = fit_image(scene, data, sig, settings=settings, free=free, init={n: f * truth[n] for n in free}, mask=sig > 0)
        row = {"draw": i, "start": f, "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
               "compile_s": r.compile_s, "success": bool(r.success), "adequate": r.adequate, "chi2_red": r.reduced_chi2,
               "steps": r.steps, "rel_error": {n: r.params[n] / truth[n] - 1 for n in free},
               "rel_stderr": {n: r.stderr[n] / truth[n] for n in free},
               "pull": {n: (r.params[n] - truth[n]) / r.stderr[n] for n in free}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    pulls = {n: np.array([r["pull"][n] for r in rows]) for n in free}
    summ = {"draws": len(rows), "size": a.size, "all_success": all(r["success"] for r in rows),
            "all_adequate": all(r["adequate"] is True for r in rows),
            "max_abs_rel_error": {n: max(abs(r["rel_error"][n]) for r in rows) for n in free},
            "coverage_1sigma": {n: float(np.mean(np.abs(p) < 1)) for n, p in pulls.items()},
            "pull_mean": {n: float(p.mean()) for n, p in pulls.items()},
            "pull_sd": {n: float(p.std(ddof=1)) if len(p) > 1 else None for n, p in pulls.items()},
            "first_wall_s": rows[0]["wall_s"], "first_cpu_s": rows[0]["cpu_s"], "first_compile_s": rows[0]["compile_s"],
            "refit_wall_s_median": float(np.median([r["wall_s"] for r in rows[1:]])) if len(rows) > 1 else None,
            "refit_cpu_s_median": float(np.median([r["cpu_s"] for r in rows[1:]])) if len(rows) > 1 else None,
            "loadavg": os.getloadavg(), "cache": a.cache}
    print(json.dumps({"summary": summ}), flush=True)


if __name__ == "__main__":
    main()
