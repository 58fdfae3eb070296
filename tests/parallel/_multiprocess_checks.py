"""One process of the multi-host check (test_multiprocess.py): with
BIREFJAX_COORDINATOR/NUM_PROCESSES/PROCESS_ID set it joins a
``jax.distributed`` run of one CPU device per process; without them it runs
alone on XLA's forced host devices (the reference). Either way it runs the
same Monte Carlo and fits on 2 devices and the tree gather's interaction
lists and the renderer's tree gather on the default devices, and prints
their numbers as JSON."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from birefjax import parallel

parallel.initialize_distributed(parallel.distributed_settings(None))

from _synthetic import noisy_dipole_profiles, sphere_points  # noqa: E402

from birefjax.fit import fit_profiles  # noqa: E402
from birefjax.medium import Medium  # noqa: E402
from birefjax.montecarlo import simulate_slab  # noqa: E402
from birefjax.render import build_sample_tree, gather_tree, plan_tree_gather  # noqa: E402

out = {"processes": jax.process_count(), "process": jax.process_index(), "global": jax.device_count(),
       "local": jax.local_device_count()}
mc = simulate_slab(jax.random.key(3), Medium(0.1, 1.0, 0.5, n_o=1.4), n_photons=2000, thickness=2.0,
                   r_edges=np.linspace(0, 4, 5), map_pixels=4, batch=128, streams=2, devices=2, progress=False)
out["mc_n_devices"] = mc.n_devices
out["mc"] = [np.asarray(getattr(mc, f)).tolist() for f in ("total_reflectance", "total_transmittance", "absorbed",
                                                             "profile_values")]
r, R, sa, sp = noisy_dipole_profiles(8)
fit = fit_profiles(r, R, 0.01 * R, fixed={"eta": 1.4}, chunk_size=4, devices=2)
out["fit_n_devices"] = fit.n_devices
out["fit"] = [np.asarray(fit.params[k]).tolist() for k in ("sigma_a", "sigma_s_prime")] + [fit.chi2.tolist()]
out["fit_truth_err"] = float(np.max(np.abs(np.asarray(fit.params["sigma_a"]) / sa - 1)))
# the tree gather through interaction lists on the default devices
s_pts, q_pts = sphere_points(1200, 1), sphere_points(300, 2)
tree = build_sample_tree(s_pts, leaf_size=8)
w = jnp.asarray(np.random.default_rng(3).uniform(0.5, 1.5, 1200).astype(np.float32))
tg = gather_tree(jnp.asarray(q_pts), tree, w, lambda rr: jnp.exp(-rr) / (1 + rr * rr), plan=plan_tree_gather(q_pts, tree),
                 expansion="monopole")
out["tree"] = parallel.to_host(tg).tolist()
# the renderer's tree gather (interaction lists) on all devices
sys.path.insert(0, ".")
from birefjax.render import RenderSettings, render_image, with_sample_tree  # noqa: E402
from tests.render.conftest import make_scene  # noqa: E402

scene, _ = make_scene(size=12, n_samples=300)
st = RenderSettings(samples_per_ray=2, gather="tree", single_o=False, single_e=False, specular=False)
img = render_image(with_sample_tree(scene, leaf_size=8), st, block=64, fast_compile=True)
out["render_multiple"] = np.asarray(img["multiple"]).tolist()
out["render_n_devices"] = img["n_devices"]
out["stages"] = parallel.devices_used()
print(json.dumps(out))
