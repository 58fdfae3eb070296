"""The device split of issue 16 (birefjax.parallel), checked under four forced
host devices in one subprocess (``_split_checks.py``; XLA fixes the device
count when JAX starts, so the main pytest process cannot switch it).

Reference (the issue's requirement): the same call on one device.
- Monte Carlo: the same key and lane sets on 1 and 4 devices give the same
  tallies bitwise; with the default (one lane set per device) the samples
  differ and agree statistically (|z| < 4 on R, T, A).
- Fits: 16 profiles on 2 devices vs each device's 8 fitted on one device
  (the same chunks, lane compaction 2: each device compacts its own lanes):
  bitwise (each device runs the one-device program).
- Tree gather through interaction lists (``gather_tree(..., plan=,
  devices=)``): 300 queries on 1200 sphere samples, the query
  blocks of each bucket split over 2 and 4 devices: equal to one device
  within 8 ulp of the largest value (each device runs the one-device
  per-block arithmetic on whole blocks; XLA compiles the ``lax.map`` over a
  device's share, fewer and possibly narrower steps, as its own loop and
  now and then rounds a query 1 ulp apart: measured 0 to 6e-8 relative in
  float32); and the
  sums are the gather (relative L2 to the dense sum computed here in
  NumPy float64 ≤ 1e-3, the issue's accuracy target; monopole, ε = 0.2).
- Renderer (slow): shading and gather (dense and tree, the tree through its
  lists split over the devices) over 2 devices equal to 1 within 1e-5
  relative (float32 single-scattering quadrature; measured 0 to 2e-7);
  run.json's stage counts.
- Bad input: an empty list, another backend's device, too many, a repeat,
  lane sets not a multiple of the devices, and the same for gather_tree →
  InputError naming the field.

The quick part costs ~35 s of CPU (mostly compiles; the tree gather ~10 s of it); the full one ~45 s more.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).with_name("_split_checks.py")


def _run(*flags):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    p = subprocess.run([sys.executable, str(SCRIPT), *flags], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-4000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def quick():
    return _run()


def test_monte_carlo_split(quick):
    assert quick["devices"] == 4 and quick["x64"] == bool(jax.config.jax_enable_x64)
    assert quick["mc_streams4_equal"] is True and quick["mc_n_devices"] == [1, 4]
    assert quick["mc_default_streams"] == [1, 4] and quick["mc_default_differs"]
    assert all(abs(z) < 4 for z in quick["mc_default_z"])


def test_fit_split(quick):
    assert quick["fit_n_devices"] == [1, 2] and quick["fit_success"] == 16
    assert quick["fit_equal"] is True
    assert quick["stages"] == {"montecarlo.simulate_slab": 4, "fit.fit_profiles": 2}


def test_bad_devices(quick):
    e = quick["errors"]
    assert e["empty"].startswith("devices: empty device list")
    assert e["other_backend"].startswith("devices: cuda:0 is a gpu device but the default backend is cpu")
    assert e["too_many"].startswith("devices: asks for 9 devices; 4 cpu devices")
    assert "twice" in e["repeat"]
    assert e["streams"].startswith("streams: must be a positive multiple of the 2 devices")
    assert e["tree_empty"].startswith("devices: empty device list")
    assert e["tree_other_backend"].startswith("devices: cuda:0 is a gpu device but the default backend is cpu")


def test_tree_list_gather_split(quick):
    # 2 and 4 devices: the one-device sums to a few ulp (often bitwise: measured 0 to 6e-8 in float32)
    assert all(r <= 8 * quick["eps"] for r in quick["tree_lists_rel"])
    assert any(b % 4 for b in quick["tree_lists_blocks"])  # some bucket needed padding blocks
    assert quick["tree_lists_rel_l2_dense"] < 1e-3


@pytest.mark.slow
def test_render_and_table_split():
    full = _run("--full")
    assert full["table_equal"] is True and full["table_devices"] == [1, 2]
    assert full["render_n_devices"] == [1, 2] and full["render_visible"] > 50
    assert full["render_equal"]["multiple"] and full["render_equal"]["specular"]
    assert all(v <= 1e-5 for v in full["render_rel"].values())
    assert full["tree_rel"] <= 1e-5  # the tree gather's lists split over 2 devices: devices=1 to a few ulp
    assert full["stages_render"]["render.gather"] == 2 and full["stages_render"]["render.shade"] == 2
