"""birefjax.scene.render_birefringence_pair on a tiny cup.

Properties checked (each can fail): the isotropic variant traces no e-ray
(single_e image exactly 0); with Δn = 0 in the config both variants are the
same image; the re-render with new σ values reuses every compiled program
(compile_s = 0); pair_timings adds the shared passes to the isotropic cost.
"""

import numpy as np
import pytest

from birefjax.config import build
from birefjax.scene import (
    SceneSections,
    build_scene,
    pair_timings,
    render_birefringence_pair,
)
from birefjax.timing import Timings


def _cfg(delta_n):
    return build(SceneSections, {
        "experiment": "x", "medium": {"delta_n": delta_n},
        "scene": {"cup_segments": 8, "cup_rings": 1},
        "camera": {"width": 12, "height": 12},
        "render": {"n_mesh_samples": 16, "samples_per_ray": 2, "fresnel": "projected", "block": 64, "fast_compile": True},
    })


@pytest.mark.slow
@pytest.mark.parametrize("delta_n", [0.03, 0.0])
def test_pair(delta_n):
    cfg = _cfg(delta_n)
    scene, _ = build_scene(cfg)
    t = Timings()
    pair = render_birefringence_pair(scene, cfg.render, timings=t)
    b, i = pair["variants"]["birefringent"], pair["variants"]["isotropic"]
    assert np.all(np.asarray(i["single_e"]) == 0)
    assert b["mask"].sum() > 0
    if delta_n == 0:
        np.testing.assert_array_equal(np.asarray(b["total"]), np.asarray(i["total"]))
    else:
        assert np.asarray(b["single_e"]).max() > 0
        assert pair["rerender"]["compile_s"] == 0.0
    tim = pair_timings(t.values, pair)
    shared = t.values.get("birefringent.visibility.run_s", 0.0) + t.values.get("birefringent.irradiance.run_s", 0.0)
    assert tim["isotropic_run_s"] == pytest.approx(sum(v for k, v in t.values.items() if k.startswith("isotropic.") and k.endswith(".run_s")) + shared)
    pairs, per_channel = tim["gather_pairs"]["birefringent"], int(b["n_visible"]) * scene.samples.n
    assert pairs > 0 and pairs % per_channel == 0 and pairs // per_channel in (1, 3)
