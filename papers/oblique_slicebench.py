"""beam_spot_maps whole spot (24^2 over ±4 mm, supersample 2, 16 samples/ray, jit, float32): mc_table oblique vs the radial
source (profile_fn=scatter.profile("mc_table")); Δn = 0 and 0.03 (seed, axis 60°, 45°); compile and fastest/median of 5 interleaved."""
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from birefjax import scatter
from birefjax.fit.beam_spot import optic_axis_from_angles
from birefjax.medium import Medium
from birefjax.optics.frame import beam_direction
from birefjax.render import RenderSettings, beam_spot_maps

e = np.linspace(-4, 4, 25)
c = jnp.asarray(0.5 * (e[1:] + e[:-1]), jnp.float32)
st = RenderSettings(samples_per_ray=16, profile="mc_table")
d = beam_direction(jnp.asarray(math.radians(45.0), jnp.float32))
radial = scatter.profile("mc_table")
for dn in (0.0, 0.03):
    med = Medium.from_reduced(0.014, 0.7, 0.0, n_o=1.61, delta_n=dn, optic_axis=optic_axis_from_angles(math.radians(60.0), 0.0))
    fo = jax.jit(lambda m: beam_spot_maps(d, m, c, c, st, supersample=2)["total"])
    fr = jax.jit(lambda m: beam_spot_maps(d, m, c, c, st, profile_fn=radial, supersample=2)["total"])
    comp = {}
    for k, f in (("oblique", fo), ("radial", fr)):
        t0 = time.perf_counter()
        f(med).block_until_ready()
        comp[k] = time.perf_counter() - t0
    ts = {"oblique": [], "radial": []}
    for _ in range(5):
        for k, f in (("oblique", fo), ("radial", fr)):
            t0 = time.perf_counter()
            f(med).block_until_ready()
            ts[k].append(time.perf_counter() - t0)
    mo, mr = (min(ts[k]) * 1e3 for k in ("oblique", "radial"))
    qo, qr = (np.median(ts[k]) * 1e3 for k in ("oblique", "radial"))
    print(f"dn {dn}: compile oblique {comp['oblique']:.1f} s radial {comp['radial']:.1f} s; run oblique {mo:.1f}/{qo:.1f} ms "
          f"radial {mr:.1f}/{qr:.1f} ms (fastest/median): {mo/mr:.2f}x fastest, {qo/qr:.2f}x median", flush=True)
