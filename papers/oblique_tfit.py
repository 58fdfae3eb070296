"""Transport-fit harness: 'walk' makes the birefringent walk's map (as experiments/fit_beam_spot.transport_fits) and
saves it; 'fit' fits a saved map with profile mc_table (2 tilt starts + the Δn flip), timing each material."""
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from oblique_cases import spot_cases  # papers/oblique_cases.py, beside this script

from birefjax.fit.beam_spot import fit_beam_spot, optic_axis_from_angles
from birefjax.render import RenderSettings

mode, inc, path = sys.argv[1], float(sys.argv[2]), sys.argv[3]
nph = int(float(sys.argv[4])) if len(sys.argv) > 4 else 10**6
mats, c = spot_cases(inc)
cj = jnp.asarray(c, jnp.float32)
if mode == "walk":
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    out = {}
    for i, (name, t) in enumerate(mats.items()):
        med = Medium(t["sigma_a"], t["sigma_s_prime"] / (1 - t["g"]), t["g"], n_o=t["n_o"], delta_n=t["delta_n"],
                     optic_axis=optic_axis_from_angles(t["axis_theta"], t["axis_phi"]), n_outside=t["n_outside"])
        t0 = time.perf_counter()
        mc = simulate_slab(jax.random.fold_in(jax.random.key(int(sys.argv[5]) if len(sys.argv) > 5 else 0), 100 + i), med,
                           n_photons=nph, birefringent=True, thickness=math.inf, r_edges=np.linspace(0.0, 4.0, 9),
                           incidence_deg=inc, map_half_width=4.0, map_pixels=24, batch=1024, progress=False)
        y = np.asarray(mc.surface_map, np.float64)
        out[name] = y
        out[name + "_sigma"] = np.maximum(np.asarray(mc.surface_map_errors, np.float64), 1e-6 * y.max())
        print(f"walk {name} {inc}: {time.perf_counter()-t0:.1f} s", flush=True)
    np.savez(path, **out)
else:
    d = np.load(path)
    st = RenderSettings(samples_per_ray=16, profile="mc_table")
    for name, t in mats.items():
        init = {"delta_n": 0.5 * t["delta_n"], "axis_theta": math.radians(30.0)}
        t0 = time.perf_counter()
        r = fit_beam_spot(jnp.asarray(d[name], jnp.float32), cj, cj, jnp.asarray(d[name + "_sigma"], jnp.float32),
                          incidence_deg=inc, free=("delta_n", "axis_theta"), fixed=t, init=init, settings=st,
                          supersample=2, n_tilt_starts=2)
        f = r.fit
        print(f"fit {name} {inc}: {time.perf_counter()-t0:.1f} s wall; dn {f.params['delta_n']:+.5f} ± {f.stderr['delta_n']:.2g} "
              f"(true {t['delta_n']:+.5f}, {f.params['delta_n']/t['delta_n']-1:+.2%}), th {math.degrees(f.params['axis_theta']):.2f} ± "
              f"{math.degrees(f.stderr['axis_theta']):.2f}; chi2red {f.reduced_chi2:.3f} adequate {f.adequate} reliable {r.reliable}; "
              f"starts {len(r.branches)}", flush=True)
        for b in r.branches:
            print("   branch", {k: round(v, 4) for k, v in b["start"].items()}, "->", {k: round(v, 4) for k, v in b["params"].items()},
                  f"chi2 {b['chi2']:.1f} ok {b['success']} gn {b['gn_step_sigma']:.2g}", flush=True)
        print(f"   per-start fit.time_s {f.time_s:.1f}", flush=True)
