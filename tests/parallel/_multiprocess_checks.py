"""One process of the multi-host check (test_multiprocess.py): with
BIREFJAX_COORDINATOR/NUM_PROCESSES/PROCESS_ID set it joins a
``jax.distributed`` run of one CPU device per process; without them it runs
alone on XLA's forced host devices (the reference). Either way it runs the
same Monte Carlo and fits on 2 devices and prints their numbers as JSON."""

import json

import jax
import jax.numpy as jnp
import numpy as np

from birefjax import parallel

parallel.initialize_distributed(parallel.distributed_settings(None))

from birefjax import scatter  # noqa: E402
from birefjax.fit import fit_profiles  # noqa: E402
from birefjax.montecarlo import simulate_slab  # noqa: E402

out = {"processes": jax.process_count(), "process": jax.process_index(), "global": jax.device_count(),
       "local": jax.local_device_count()}
mc = simulate_slab(jax.random.key(3), n_photons=2000, sigma_a=0.1, sigma_s=1.0, g=0.5, eta=1.4, thickness=2.0,
                   r_edges=np.linspace(0, 4, 5), map_pixels=4, batch=128, streams=2, devices=2, progress=False)
out["mc_n_devices"] = mc.n_devices
out["mc"] = [np.asarray(getattr(mc, f)).tolist() for f in ("total_reflectance", "total_transmittance", "absorbed",
                                                             "profile_values")]
r = np.geomspace(0.2, 8.0, 12)
rng = np.random.default_rng(0)
sa, sp = rng.uniform(0.01, 0.05, 8), rng.uniform(0.6, 1.6, 8)
prof = scatter.profile("dipole")
R = np.stack([np.asarray(prof(jnp.asarray(r), a, s, 1.4)) for a, s in zip(sa, sp, strict=True)])
R = R * (1 + 0.01 * rng.standard_normal(R.shape))
fit = fit_profiles(r, R, 0.01 * R, fixed={"eta": 1.4}, chunk_size=4, devices=2)
out["fit_n_devices"] = fit.n_devices
out["fit"] = [np.asarray(fit.params[k]).tolist() for k in ("sigma_a", "sigma_s_prime")] + [fit.chi2.tolist()]
out["fit_truth_err"] = float(np.max(np.abs(np.asarray(fit.params["sigma_a"]) / sa - 1)))
print(json.dumps(out))
