"""Checks of the device split, run by test_split.py in a subprocess under
XLA_FLAGS=--xla_force_host_platform_device_count=4 (the device count is
fixed when JAX starts, so they cannot run inside the main pytest process).
Default: Monte Carlo, fits, bad input; ``--full`` adds the renderer and the
profile-table builder (slow test).

Reference everywhere: the same call on one device (the brief of issue 16:
the split must not change the numbers). Prints one JSON object of
measured differences; test_split.py holds the thresholds."""

import json
import math
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

T0 = time.perf_counter()
out = {"devices": jax.device_count(), "x64": bool(jax.config.jax_enable_x64)}


def same(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))


# ---- Monte Carlo: 4 lane sets on 1 and 4 devices; the default, one set per device
from birefjax.medium import Medium  # noqa: E402
from birefjax.montecarlo import build_profile_table, simulate_slab  # noqa: E402

kw = dict(medium=Medium(0.1, 1.0, 0.5, n_o=1.4), n_photons=4000, thickness=2.0, r_edges=np.linspace(0, 4, 5),
          map_pixels=4, batch=256, progress=False)
mc = {d: simulate_slab(jax.random.key(3), streams=4, devices=d, **kw) for d in (1, 4)}
fields = ("total_reflectance", "total_transmittance", "absorbed", "profile_values", "surface_map", "transmission_map")
out["mc_streams4_equal"] = same([getattr(mc[1], f) for f in fields], [getattr(mc[4], f) for f in fields]) and \
    mc[1].iterations == mc[4].iterations
out["mc_n_devices"] = [mc[d].n_devices for d in (1, 4)]
own = {1: simulate_slab(jax.random.key(3), devices=1, **kw), 4: mc[4]}  # default: one lane set per device
out["mc_default_streams"] = [own[1].n_streams, simulate_slab(jax.random.key(3), devices=4, **kw).n_streams]
out["mc_default_differs"] = float(own[1].total_reflectance) != float(own[4].total_reflectance)
zs = [(float(getattr(own[1], f)) - float(getattr(own[4], f)))
      / math.hypot(float(getattr(own[1], f + "_stderr")), float(getattr(own[4], f + "_stderr")))
      for f in ("total_reflectance", "total_transmittance", "absorbed")]
out["mc_default_z"] = zs
if "--full" in sys.argv:
    tab = {d: build_profile_table(jax.random.key(5), g=0.5, eta=1.3, n_photons=600, k_max=256, batch=64, streams=2,
                                  devices=d, rho_edges=np.array([0.0, 0.3, 1.0, 3.0, np.inf]),
                                  k_edges=np.array([1, 2, 4, 16, 256])) for d in (1, 2)}
    out["table_equal"] = same((tab[1].counts, tab[1].k_offset_mean, tab[1].k_offset_var),
                              (tab[2].counts, tab[2].k_offset_mean, tab[2].k_offset_var))
    out["table_devices"] = [json.loads(tab[d].provenance)["devices"] for d in (1, 2)]
out["t_mc"] = time.perf_counter() - T0

# ---- fits: 16 dipole profiles, chunks of 4 with lane compaction 2 (the lanes
# still iterating once half a chunk has stopped move on to chunks of 2), on 2
# devices and on 1
from _synthetic import noisy_dipole_profiles, sphere_points  # noqa: E402

from birefjax.fit import fit_profiles  # noqa: E402

t = time.perf_counter()
r, R, sa, sp = noisy_dipole_profiles(16)
# the reference: each device's block (8 lanes, 2 chunks) fitted alone on one
# device (the same chunks as in the split call; same shapes)
fit = lambda Y, d: fit_profiles(r, Y, 0.01 * Y, fixed={"eta": 1.4}, chunk_size=4, devices=d, compaction=2)
split = fit(R, 2)
halves = [fit(R[:8], 1), fit(R[8:], 1)]
cat = lambda f: np.concatenate([getattr(h, f) for h in halves])
out["fit_n_devices"] = [halves[0].n_devices, split.n_devices]
out["fit_success"] = int(split.success.sum())
out["fit_equal"] = same(([np.concatenate([h.params[k] for h in halves]) for k in split.params], cat("covariance"),
                         cat("steps"), cat("chi2")),
                        ([split.params[k] for k in split.params], split.covariance, split.steps, split.chi2))
out["t_fit"] = time.perf_counter() - t
from birefjax.parallel import devices_used  # noqa: E402

out["stages"] = devices_used()  # what run.json's devices.stages reports

# ---- tree gather through interaction lists: 1, 2 and 4 devices (the query blocks split)
from birefjax.render import build_sample_tree, gather_tree, plan_tree_gather  # noqa: E402

t = time.perf_counter()
s_pts, q_pts = sphere_points(1200, 1), sphere_points(300, 2)
tree = build_sample_tree(s_pts, leaf_size=8)
plan = plan_tree_gather(q_pts, tree, accuracy=0.2)
rng = np.random.default_rng(3)
w_tree = jnp.asarray(rng.uniform(0.5, 1.5, 1200).astype(np.float32))  # one channel: vmapped channels compile 3x longer
eta_tree = jnp.asarray(rng.uniform(1.3, 1.5, 1200).astype(np.float32))
prof_tree = lambda rr, e: jnp.exp(-rr / e) / (1 + rr * rr)  # one object: one compile per device count
tg = {d: np.asarray(gather_tree(jnp.asarray(q_pts), tree, w_tree, prof_tree, sample_args=(eta_tree,), plan=plan,
                                expansion="monopole", devices=d)) for d in (1, 2, 4)}
out["tree_lists_equal"] = [bool(np.array_equal(tg[d], tg[1])) for d in (2, 4)]
out["tree_lists_rel"] = [float(np.max(np.abs(tg[d] - tg[1])) / np.max(np.abs(tg[1]))) for d in (2, 4)]
out["eps"] = float(jnp.finfo(jnp.zeros(()).dtype).eps)
out["tree_lists_blocks"] = [int(sl.shape[0]) for sl in plan.slots]  # blocks per bucket (not multiples of 4)
# independent check that the split sums are the gather at all: the dense sum Σ_j w_j f(|x − x_j|; η_j)
d_all = np.sqrt(((q_pts[:, None, :].astype(np.float64) - s_pts[None, :, :]) ** 2).sum(-1))
eta64 = np.asarray(eta_tree, np.float64)
dense = (np.exp(-d_all / eta64) / (1 + d_all ** 2)) @ np.asarray(w_tree, np.float64)
out["tree_lists_rel_l2_dense"] = float(np.linalg.norm(tg[4] - dense) / np.linalg.norm(dense))
out["t_tree"] = time.perf_counter() - t

# ---- bad input
from birefjax.errors import InputError  # noqa: E402
from birefjax.parallel import resolve_devices  # noqa: E402


class OtherBackend:
    platform, id = "gpu", 0

    def __str__(self):
        return "cuda:0"


msgs = {}
for name, bad in (("empty", []), ("other_backend", [OtherBackend()]), ("too_many", 9), ("repeat", [jax.devices()[0]] * 2)):
    try:
        fit(R[:2], bad) if name == "other_backend" else resolve_devices(bad)
        msgs[name] = None
    except InputError as e:
        msgs[name] = str(e)
try:
    simulate_slab(jax.random.key(0), streams=3, devices=2, **kw)
    msgs["streams"] = None
except InputError as e:
    msgs["streams"] = str(e)
for name, bad in (("tree_empty", []), ("tree_other_backend", [OtherBackend()])):
    try:
        gather_tree(jnp.asarray(q_pts), tree, w_tree, prof_tree, sample_args=(eta_tree,), plan=plan, devices=bad)
        msgs[name] = None
    except InputError as e:
        msgs[name] = str(e)
out["errors"] = msgs
# ---- renderer (--full only: its stages compile for ~20 s): shading and dense gather
if "--full" in sys.argv:
    t = time.perf_counter()
    sys.path.insert(0, ".")
    from birefjax.render import RenderSettings, render_image  # noqa: E402
    from tests.render.conftest import make_scene  # noqa: E402

    scene, _ = make_scene(size=12, n_samples=300)
    st = RenderSettings(samples_per_ray=2, fresnel="projected")
    img = {1: render_image(scene, st, block=64, devices=1, fast_compile=True)}
    img[2] = render_image(scene, st, block=64, devices=2, fast_compile=True, visibility=img[1]["visibility"],
                          irradiance=img[1]["irradiance"])
    terms = ("specular", "single_o", "single_e", "multiple")
    out["render_n_devices"] = [img[d]["n_devices"] for d in (1, 2)]
    out["render_equal"] = {k: bool(np.array_equal(img[1][k], img[2][k])) for k in terms}
    out["render_rel"] = {k: float(np.max(np.abs(img[2][k] - img[1][k])) / max(float(np.max(np.abs(img[1][k]))), 1e-30))
                         for k in terms}
    out["render_visible"] = int(img[1]["n_visible"])
    from birefjax.render import with_sample_tree  # noqa: E402

    ts = with_sample_tree(scene, leaf_size=8)
    tt = st.replace(gather="tree", single_o=False, single_e=False, specular=False)
    tree = {d: render_image(ts, tt, block=64, devices=d, fast_compile=True, visibility=img[1]["visibility"],
                            irradiance=img[1]["irradiance"])["multiple"] for d in (1, 2)}
    out["tree_rel"] = float(np.max(np.abs(tree[2] - tree[1])) / float(np.max(np.abs(tree[1]))))
    out["stages_render"] = devices_used()
    out["t_render"] = time.perf_counter() - t

out["t_total"] = time.perf_counter() - T0
print(json.dumps(out))
