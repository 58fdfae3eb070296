"""No sample-set ripple in the multiple-scattering image (issue 16).

Reference: the same scene rendered with 4× the samples (half the spacing), a
converged quadrature of the same gather (Jensen & Buhler 2002 §3 keep the
sample spacing below the mean free path ℓ′ = 1/σt′). The high-frequency energy
(``scene.high_frequency_energy``: what a 3×3 blur removes, over the visible
interior) of the set derived from the medium (spacing ℓ′/2) must fall to the
reference's level, while a set at 2ℓ′ spacing shows a clear excess (so the
metric can fail).
"""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.config import build
from birefjax.scene import (
    SceneSections,
    build_scene,
    high_frequency_energy,
    render_settings,
    render_with_cost,
)

SMALL_CUP = {"cup_height": 30.0, "cup_radius": 15.0, "cup_segments": 48, "cup_rings": 8}


def _hf(width, gather, scene=None, **render):
    raw = {"experiment": "test", "camera": {"width": width, "height": width}, "scene": scene or {},
           "render": {"gather": gather, "single": False, "specular": False, "check_recompile": False, **render}}
    cfg = build(SceneSections, raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the coarse set warns (CoarseSamplesWarning), on purpose
        # float32 whatever JAX_ENABLE_X64 says: a property of the sample set,
        # not of the precision (so the test runs once in CI, precision_pinned)
        sc, info = build_scene(cfg, dtype=jnp.float32)
    img, _ = render_with_cost(sc, render_settings(cfg.render, cfg.medium.delta_n))
    return high_frequency_energy(img["multiple"], img["mask"] > 0), info["n_samples"]


def test_high_frequency_energy_sees_a_lattice():
    """The metric itself: a smooth ramp has ~0 excess, a ±5 % checkerboard on it a large one."""
    y, x = np.mgrid[0:32, 0:32]
    ramp = 1.0 + 0.01 * x + 0.02 * y
    mask = np.ones((32, 32), bool)
    assert high_frequency_energy(ramp, mask) < 1e-12
    hf = high_frequency_energy(ramp * (1 + 0.05 * (-1.0) ** (x + y)), mask)
    assert hf == pytest.approx(0.05, rel=0.15)  # a checkerboard loses all of its ±5 % to the blur


@pytest.mark.slow  # three dense renders of the small cup, 32 s in CI; test_high_frequency_energy_sees_a_lattice stays
@pytest.mark.precision_pinned
def test_derived_sample_set_shows_no_ripple_small_cup():
    """Small cup (seed material, 40², dense gather): derived set at the 4× reference's level."""
    hf_coarse, n_coarse = _hf(40, "dense", SMALL_CUP, n_mesh_samples=0, sample_spacing=2.0)
    hf_derived, n_derived = _hf(40, "dense", SMALL_CUP, n_mesh_samples=0)
    hf_ref, n_ref = _hf(40, "dense", SMALL_CUP, n_mesh_samples=0, sample_spacing=0.25)
    assert n_ref >= 3.5 * n_derived and n_derived >= 3.5 * n_coarse
    assert hf_derived <= 1.01 * hf_ref, (hf_derived, hf_ref)
    assert hf_coarse >= 1.05 * hf_ref, (hf_coarse, hf_ref)


@pytest.mark.slow  # three cup renders with up to 504k samples through the tree gather
def test_derived_sample_set_shows_no_ripple_cup_64():
    """The default cup at 64² through the tree gather: derived (126k) vs 4× (504k) and the
    forced coarse set (one sample per face, 7872)."""
    hf_coarse, _ = _hf(64, "tree", n_mesh_samples=2048)
    hf_derived, _ = _hf(64, "tree", n_mesh_samples=0)
    hf_ref, _ = _hf(64, "tree", n_mesh_samples=0, sample_spacing=0.25)
    assert hf_derived <= 1.01 * hf_ref, (hf_derived, hf_ref)
    assert hf_coarse >= 1.05 * hf_ref, (hf_coarse, hf_ref)
