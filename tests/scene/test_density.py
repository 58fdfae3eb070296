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


# Thin walls (render.thickness = "local", render.wall_spacing = c): hand computation on a 20 × 20 mm
# slab_mesh cut 4 × 4 (top and bottom triangles of 12.5 mm², sides of 20/4 × d / 2) for the seed
# material (ℓ′ = 1.4006 mm, medium target h = 0.70028 mm: k = ⌈√12.5 / 0.70028⌉ = ⌈5.049⌉ = 6 on every
# face). A plate 1 ℓ′ thick: the top and bottom faces' casts give d = ℓ′, so h_f = ½ · ½ · 1.4006 =
# 0.35014 mm and k_f = ⌈3.5355 / 0.35014⌉ = ⌈10.097⌉ = 11; the sides' casts cross the 20 mm plate (h_f
# stays 0.70028: k 6). A 3 mm plate (d > ℓ′/c = 2.80 mm, the cup's wall): untouched.
def _slab(d):
    from birefjax.geometry import slab_mesh

    return slab_mesh(20.0, 20.0, d, n_xy=4)


def test_thin_walls_refine_only_the_thin_faces():
    from birefjax.scene.density import wall_spacing, wall_subdivision

    ell = 1 / 0.714
    h = wall_spacing([ell, 20.0, math.inf, 3.0], 0.70028, 0.5)
    np.testing.assert_allclose(h, [0.25 * ell, 0.70028, 0.70028, 0.70028])  # 3 mm: ½ · ½ · 3 = 0.75 > 0.70028
    np.testing.assert_array_equal(wall_subdivision([12.5, 12.5, 3.5, 12.5], h, 6), [11, 6, 6, 6])
    np.testing.assert_array_equal(wall_spacing([ell], 0.70028, 0.0), [0.70028])  # c = 0: off

    thin, thick = _slab(ell), _slab(3.0)
    nz = thin.face_normals()[:, 2]
    flat = int(np.sum(np.abs(nz) > 0.5))
    assert flat == 64 and thin.n_faces == 96
    with warnings.catch_warnings():
        warnings.simplefilter("error", CoarseSamplesWarning)
        semi = build_samples(thin, RenderConfig(), medium=SEED)
        loc = build_samples(thin, RenderConfig(thickness="local"), medium=SEED)
        off = build_samples(thin, RenderConfig(thickness="local", wall_spacing=0.0), medium=SEED)
        thick_loc = build_samples(thick, RenderConfig(thickness="local"), medium=SEED)
        thick_semi = build_samples(thick, RenderConfig(), medium=SEED)
    assert semi.n == 96 * 36
    assert loc.n == 64 * 121 + 32 * 36
    a = np.asarray(loc.areas)
    tri = np.asarray(loc.triangle)
    assert np.all(np.diff(tri) >= 0)  # face order kept
    np.testing.assert_allclose(np.bincount(tri, weights=a), thin.face_areas(), rtol=1e-5)  # each face's area, split
    on_flat = np.abs(np.asarray(loc.normals)[:, 2]) > 0.5
    np.testing.assert_allclose(np.sqrt(a[on_flat]), math.sqrt(12.5) / 11, rtol=1e-5)  # 0.321 ≤ 0.350 mm
    for s in (off, semi):  # c = 0 or semi-infinite walls: the medium's set, bitwise
        assert s.n == semi.n and np.array_equal(np.asarray(s.points), np.asarray(semi.points))
    assert thick_loc.n == thick_semi.n and np.array_equal(np.asarray(thick_loc.points), np.asarray(thick_semi.points))
    # the stratified set: the smallest face spacing everywhere, N = ⌈A / 0.35014²⌉
    strat = build_samples(thin, RenderConfig(thickness="local", sample_set="stratified"), medium=SEED)
    assert strat.n == math.ceil(float(np.sum(thin.face_areas())) / (0.25 * ell) ** 2)
    # a forced count is used as given (and warns: coarser than the medium's target)
    with pytest.warns(CoarseSamplesWarning):
        assert build_samples(thin, RenderConfig(thickness="local", n_mesh_samples=96 * 4), medium=SEED).n == 96 * 4


def test_centroid_samples_per_face_constant_is_the_uniform_set():
    from birefjax.geometry import centroid_samples

    m = _slab(2.0)
    a, b = centroid_samples(m, 9 * m.n_faces), centroid_samples(m, per_face=np.full(m.n_faces, 3))
    for f in ("points", "normals", "areas", "triangle"):
        assert np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    with pytest.raises(ValueError, match="per_face"):
        centroid_samples(m, per_face=np.zeros(m.n_faces, int))
