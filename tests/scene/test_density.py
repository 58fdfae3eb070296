"""Sample density from the medium (birefjax.scene.density, Jensen & Buhler 2002 §3).

Reference: hand computation on a 10 mm cube (12 triangles of 50 mm², area
600 mm²) for the seed material of Gao & Xiao Table II (σa = 0.014,
σs = 0.7 mm⁻¹, g = 0): σt′ = 0.714 mm⁻¹, ℓ′ = 1/0.714 = 1.4006 mm, target
spacing h = ℓ′/2 = 0.70028 mm, i.e. 1/h² = 4·0.714² = 2.039184 samples/mm².
"""

import math
import warnings

import numpy as np
import pytest

from birefjax.geometry import box_mesh
from birefjax.scene import MediumConfig, RenderConfig, build_medium, build_samples
from birefjax.scene.density import CoarseSamplesWarning, reduced_mean_free_path

SEED = MediumConfig()  # σa = 0.014, σs = 0.7, g = 0


@pytest.fixture(scope="module")
def cube():
    return box_mesh((10.0, 10.0, 10.0))


def test_mean_free_path_smallest_over_channels():
    assert reduced_mean_free_path(SEED) == pytest.approx(1 / 0.714)
    # RGB: the densest channel (σt′ = 0.014 + 1.0) sets ℓ′; g reduces σs.
    assert reduced_mean_free_path(MediumConfig(sigma_a=(0.014,), sigma_s=(0.7, 1.0, 0.5))) == pytest.approx(1 / 1.014)
    assert reduced_mean_free_path(MediumConfig(g=0.5)) == pytest.approx(1 / (0.014 + 0.35))
    assert build_medium(SEED).sigma_t_prime.shape == (1,)
    assert reduced_mean_free_path(build_medium(SEED)) == pytest.approx(1 / 0.714, rel=1e-6)


def test_derived_counts_match_the_hand_computation(cube):
    with warnings.catch_warnings():
        warnings.simplefilter("error", CoarseSamplesWarning)
        strat = build_samples(cube, RenderConfig(n_mesh_samples=0, sample_set="stratified"), medium=SEED)
        cent = build_samples(cube, RenderConfig(n_mesh_samples=0, sample_set="centroids"), medium=SEED)
    # Stratified: N = ⌈600 mm² · 2.039184 mm⁻²⌉ = ⌈1223.51⌉.
    assert strat.n == 1224
    # Centroids: k = ⌈√50 / 0.70028⌉ = ⌈10.097⌉ = 11 parts per edge, N = 12 · 11².
    assert cent.n == 1452
    assert math.sqrt(float(np.max(np.asarray(cent.areas)))) == pytest.approx(math.sqrt(50 / 121), rel=1e-5)  # 0.643 ≤ 0.700
    # Half the spacing fraction: four times the density (stratified ⌈600 · 8.156736⌉).
    assert build_samples(cube, RenderConfig(n_mesh_samples=0, sample_set="stratified", sample_spacing=0.25), medium=SEED).n == 4895


def test_forced_counts_warn_only_when_coarser(cube):
    with pytest.warns(CoarseSamplesWarning, match="render.n_mesh_samples"):
        s = build_samples(cube, RenderConfig(n_mesh_samples=100, sample_set="stratified"), medium=SEED)
    assert s.n == 100  # used as given: √(600/100) = 2.45 mm > 0.70 mm
    with warnings.catch_warnings():
        warnings.simplefilter("error", CoarseSamplesWarning)
        assert build_samples(cube, RenderConfig(n_mesh_samples=2000, sample_set="stratified"), medium=SEED).n == 2000  # 0.548 mm
    with pytest.warns(CoarseSamplesWarning, match="max_mesh_samples"):
        s = build_samples(cube, RenderConfig(n_mesh_samples=0, sample_set="stratified", max_mesh_samples=500), medium=SEED)
    assert s.n == 500
    with pytest.raises(ValueError, match="needs the medium"):
        build_samples(cube, RenderConfig(n_mesh_samples=0))
