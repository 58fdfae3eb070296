"""Walk (1e6) vs model at truth theta=+60 / -60: single, multiple, total rel L2 and chi2 (total, walk sigma)."""
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
from oblique_cases import spot_cases  # papers/oblique_cases.py, beside this script

from birefjax.fit.beam_spot import DEFAULTS, optic_axis_from_angles
from birefjax.medium import Medium
from birefjax.montecarlo import simulate_slab
from birefjax.render import RenderSettings

inc = float(sys.argv[1])
nph = int(float(sys.argv[2]))
mats, c = spot_cases(inc)
c = jnp.asarray(c, jnp.float32)
st = RenderSettings(samples_per_ray=16, profile="mc_table")
f = jax.jit(lambda p: {k: v for k, v in __import__("birefjax").render.beam_spot_maps(
    __import__("birefjax").optics.frame.beam_direction(p["incidence"]),
    Medium.from_reduced(p["sigma_a"], p["sigma_s_prime"], p["g"], n_o=p["n_o"], delta_n=p["delta_n"],
                        optic_axis=optic_axis_from_angles(p["axis_theta"], p["axis_phi"]), n_outside=p["n_outside"]),
    c, c, st, supersample=2).items() if k in ("single_o", "single_e", "multiple", "total")})
rl = lambda a, b: float(np.linalg.norm(a - b) / np.linalg.norm(b))
for i, (name, t) in enumerate(mats.items()):
    med = Medium(t["sigma_a"], t["sigma_s_prime"] / (1 - t["g"]), t["g"], n_o=t["n_o"], delta_n=t["delta_n"],
                 optic_axis=optic_axis_from_angles(t["axis_theta"], t["axis_phi"]), n_outside=t["n_outside"])
    mc = simulate_slab(jax.random.fold_in(jax.random.key(7), i), med, n_photons=nph, birefringent=True, thickness=math.inf,
                       r_edges=np.linspace(0.0, 4.0, 9), incidence_deg=inc, map_half_width=4.0, map_pixels=24, batch=1024, progress=False)
    tot, s1 = np.asarray(mc.surface_map, np.float64), np.asarray(mc.single_surface_map, np.float64)
    sig = np.maximum(np.asarray(mc.surface_map_errors, np.float64), 1e-6 * tot.max())
    s1e = np.asarray(mc.single_surface_map_errors, np.float64)
    mult = tot - s1
    print(f"{name} {inc}: walk noise total {np.linalg.norm(sig)/np.linalg.norm(tot):.4f} single {np.linalg.norm(s1e)/np.linalg.norm(s1):.4f}")
    for th in (60.0, -60.0, 0.0, 89.0):
        p = {k: jnp.asarray(v, jnp.float32) for k, v in {**DEFAULTS, **t, "axis_theta": math.radians(th)}.items()}
        m = {k: np.asarray(v, np.float64).reshape(24, 24) for k, v in f(p).items()}
        chi2 = float(np.sum(((m["total"] - tot) / sig) ** 2)) / 574
        print(f"  theta {th:+.0f}: single {rl(m['single_o'] + m['single_e'], s1):.4f} multiple {rl(m['multiple'], mult):.4f} "
              f"total {rl(m['total'], tot):.4f} chi2_red {chi2:.2f}", flush=True)
