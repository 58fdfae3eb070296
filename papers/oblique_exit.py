"""Item 2 diagnostic: the birefringent walk's multiple map vs the oblique-table multiple map with candidate exit laws."""
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

import birefjax.scatter as S
from birefjax.fit.beam_spot import optic_axis_from_angles
from birefjax.medium import Medium
from birefjax.montecarlo import simulate_slab
from birefjax.optics.frame import beam_direction
from birefjax.render import RenderSettings, beam_spot_maps
from birefjax.render.slices import beam_entry
from birefjax.scatter import BoundaryModes

nph = int(float(sys.argv[1]))
cases = [(n_o, dn, inc) for (n_o, dn, inc) in eval(sys.argv[2])]
holder = {}
real = S.boundary_modes
S.boundary_modes = lambda *a, **k: BoundaryModes(holder["eta"], holder["w"])
e = np.linspace(-4, 4, 25)
c = jnp.asarray(0.5 * (e[1:] + e[:-1]), jnp.float32)
st = RenderSettings(single_o=False, single_e=True, multiple=True, samples_per_ray=8, profile="mc_table")
def mult(eta, w, med, d):
    holder.update(eta=eta, w=w)
    return beam_spot_maps(d, med, c, c, st, supersample=2)["multiple"]
f = jax.jit(mult)
for i, (n_o, dn, inc) in enumerate(cases):
    ax = optic_axis_from_angles(math.radians(60.0), 0.0)
    med = Medium.from_reduced(0.014, 0.7, 0.0, n_o=n_o, delta_n=dn, optic_axis=ax, n_outside=1.0)
    mc = simulate_slab(jax.random.fold_in(jax.random.key(11), i), med, n_photons=nph, birefringent=True, thickness=math.inf,
                       r_edges=np.linspace(0.0, 4.0, 9), incidence_deg=inc, map_half_width=4.0, map_pixels=24, batch=1024, progress=False)
    walk = np.asarray(mc.surface_map - mc.single_surface_map, np.float64)
    err = np.sqrt(np.maximum(np.asarray(mc.surface_map_errors, np.float64) ** 2 - np.asarray(mc.single_surface_map_errors, np.float64) ** 2, 0))
    nrm = np.linalg.norm(walk)
    noise = np.linalg.norm(err) / nrm
    d = beam_direction(jnp.asarray(math.radians(inc), jnp.float32))
    ent = beam_entry(d, med, birefringent=True, fresnel=st.fresnel)
    normal = jnp.asarray([0.0, 0.0, 1.0])
    eta_o, eta_e = (float(v) for v in S.mode_etas(n_o, dn, ax, normal, 1.0))
    To, Te = float(ent.T_o), float(ent.T_e)
    beyond = lambda m, walk=walk, nrm=nrm, noise=noise: math.sqrt(max((np.linalg.norm(m - walk) / nrm) ** 2 - noise ** 2, 0))
    ev = lambda etas, ws, med=med, d=d, shape=walk.shape: np.asarray(
        f(jnp.asarray(etas, jnp.float32), jnp.asarray(ws, jnp.float32), med, d), np.float64).reshape(shape)
    res = {"mix": ev([0.5 * (eta_o + eta_e)], [1.0]), "independent": ev([eta_o, eta_e], [To / (To + Te), Te / (To + Te)]),
           "half": ev([eta_o, eta_e], [0.5, 0.5]), "eta_o": ev([eta_o], [1.0]), "eta_e": ev([eta_e], [1.0])}
    line = f"n_o {n_o} dn {dn:+.4f} inc {inc:g}: eta_o {eta_o:.4f} eta_e {eta_e:.4f} T_o {To:.3f} T_e {Te:.3f}; noise {noise:.4f}; beyond: " + \
        ", ".join(f"{k} {beyond(m):.4f} (scale {np.sum(m*walk)/np.sum(m*m):.3f})" for k, m in res.items())
    scan = [(eta, beyond(ev([eta], [1.0]))) for eta in np.linspace(1.50, 1.70, 11)]
    best = min(scan, key=lambda t: t[1])
    print(line, flush=True)
    print("   scalar eta scan: " + " ".join(f"{a:.2f}:{b:.4f}" for a, b in scan) + f"  best {best[0]:.2f} {best[1]:.4f}", flush=True)
