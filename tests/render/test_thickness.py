"""Local wall thickness in the renderer (issue 25 item 3): RenderSettings(thickness="local").

References: the plate's thickness and the cup's wall for the cast
(geometry.local_thickness); the multipole's closed-form plane integrals
(scatter.multipole_totals) for the rendered exitance of a wide plate under a
normal light (uniform light = superposition of pencil beams, so the front
and back exitance at the centre are T_in·R_tot and T_in·T_tot up to the
plate's edge); the semi-infinite path for a thick plate; reciprocity of the
pair sum. Small meshes, dense gather.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.geometry import (
    DirectionalLight,
    build_bvh,
    centroid_samples,
    cup_mesh,
    local_thickness,
    slab_mesh,
)
from birefjax.medium import Medium
from birefjax.render import (
    PinholeCamera,
    RenderSettings,
    Scene,
    renderer_exitance,
    with_sample_thickness,
)
from birefjax.render.gather import gather_walls
from birefjax.scatter import multipole_totals, slab_pair_kernel
from birefjax.scatter.slab import multipole_slab

ETA = 1.61
T_IN = 1 - ((ETA - 1) / (ETA + 1)) ** 2
MS = RenderSettings(single_o=False, single_e=False, specular=False, gather="dense")


def plate_scene(d, *, width=16.0, cells=16, sa=0.1, ss=1.0, per_face=8):
    mesh = slab_mesh(width, width, d, n_xy=cells)
    samples = centroid_samples(mesh, per_face * mesh.n_faces)
    med = Medium(jnp.asarray([sa]), jnp.asarray([ss]), 0.0, ETA, 0.0, (0.0, 0.0, 1.0))
    light = DirectionalLight(jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([1.0]))
    cam = PinholeCamera((0.0, 0.0, 50.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=0.3, width=2, height=2)
    return Scene(med, cam, build_bvh(mesh), samples, light, jnp.asarray(0.01), jnp.asarray([0.0]))


def test_local_thickness_plate_and_cup():
    d = 1.7
    mesh = slab_mesh(10.0, 10.0, d, n_xy=3)
    s = centroid_samples(mesh, mesh.n_faces)
    t = np.asarray(local_thickness(build_bvh(mesh), s.points, s.normals))
    top_bottom = np.abs(np.asarray(s.normals)[:, 2]) > 0.5
    np.testing.assert_allclose(t[top_bottom], d, rtol=1e-5)
    np.testing.assert_allclose(t[~top_bottom], 10.0, rtol=1e-5)  # the sides: across the plate
    cup = cup_mesh(60.0, 30.0, 3.0, 4.0, 48, 4)
    pts = jnp.asarray([[30.0, 0.0, 30.0], [27.0, 0.0, 30.0]])
    nrm = jnp.asarray([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    tc = np.asarray(local_thickness(build_bvh(cup), pts, nrm))
    np.testing.assert_allclose(tc, 3.0, rtol=1e-2)  # 48 facets: the chord shortens the wall by < 0.3 %


def test_plate_local_matches_multipole_totals():
    """Front and back exitance at the plate's centre vs T_in·(R_tot, T_tot).
    σt′ = 1.1 mm⁻¹, σtr = 0.57 mm⁻¹, 8 mm to the edge (e^{-4.6}); measured 0.4 % / 0.6 %."""
    d = 2.0 / 1.1  # 2 ℓ*
    scene = plate_scene(d)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -d]])
    nrm = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    ms, _ = renderer_exitance(scene, MS.replace(thickness="local"), pts, nrm)
    R, T = (T_IN * float(v) for v in multipole_totals(0.1, 1.0, ETA, d))
    assert abs(ms[0] / R - 1) < 0.02, (ms, R, T)
    assert abs(ms[1] / T - 1) < 0.03, (ms, R, T)
    ms_si, _ = renderer_exitance(scene, MS, pts, nrm)
    assert ms[1] > 1.5 * ms_si[1]  # the semi-infinite path passes less through the wall


@pytest.mark.slow  # 13 s in CI: the thick limit (the plates against the multipole and the cup stay)
def test_thick_plate_local_is_semi_infinite():
    d = 30.0  # 33 ℓ*: the far face adds e^{-17}
    scene = plate_scene(d, width=12.0, cells=12, per_face=4)
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0]] * 2)
    a, _ = renderer_exitance(scene, MS.replace(thickness="local"), pts, nrm)
    b, _ = renderer_exitance(scene, MS, pts, nrm)
    np.testing.assert_allclose(a, b, rtol=1e-4)


def test_wall_pairs_reciprocal_and_no_tunnelling():
    """K(i, j) = K(j, i) for one material; a point on the cup's far side (antiparallel
    normal, 57 mm behind) gets nothing, the far face of the same wall gets T."""
    k = slab_pair_kernel("multipole", 0.014, 0.7, ETA)
    pts = jnp.asarray([[30.0, 0.0, 0.0], [27.0, 0.4, 0.1], [-30.0, 0.0, 0.0], [29.9, 1.0, 0.5]])
    nrm = jnp.asarray([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.995, 0.0998, 0.0]])
    th = jnp.asarray([3.0, 2.9, 3.0, 3.1])
    K = np.stack([np.asarray(gather_walls(pts, nrm, th, pts[j:j + 1], nrm[j:j + 1], th[j:j + 1], jnp.ones(1) * k.weight_scale,
                                          k.fn, sample_args=k.per_sample(1))) for j in range(4)], axis=1)
    np.testing.assert_allclose(K, K.T, rtol=1e-5)
    T_across = float(multipole_slab(math.sqrt(0.17 + 0.05**2), 0.014, 0.7, ETA, 2.95)[1])  # r⊥² = 0.4² + 0.1² + (h − d)²
    assert abs(K[0, 1] / T_across - 1) < 1e-4
    assert K[0, 2] < 1e-6 * K[0, 1]


def test_settings_and_errors(small_scene):
    with pytest.raises(ValueError, match="thickness"):
        RenderSettings(thickness="bogus")
    with pytest.raises(InputError, match="unknown slab profile"):
        RenderSettings(slab_profile="bogus")
    from birefjax.render.stages import multiple_scattering

    scene = with_sample_thickness(small_scene[0])
    assert scene.sample_thickness.shape == (scene.samples.n,)
    x = scene.samples.points[:4]
    one = jnp.ones((4, 1), x.dtype)
    E = jnp.ones((scene.samples.n, 1), x.dtype)
    with pytest.raises(InputError, match="wall gather's interaction lists"):
        multiple_scattering(scene, RenderSettings(thickness="local", gather="tree"), x, one, E, scene.samples.normals[:4],
                            scene.sample_thickness[:4])
    with pytest.raises(InputError, match="needs the shading points"):
        multiple_scattering(scene, RenderSettings(thickness="local", gather="dense"), x, one, E)


def test_semi_infinite_program_untouched(small_scene):
    """With the default settings the traced gather is the same whether or not
    the scene carries sample thicknesses (nothing of the wall path is traced)."""
    from birefjax.render.stages import multiple_scattering

    scene = small_scene[0]
    s = RenderSettings(gather="dense", single_e=False)
    x = scene.samples.points[:8]
    one = jnp.ones((8, 1), x.dtype)
    E = jnp.ones((scene.samples.n, 1), x.dtype)
    f = eqx.filter_make_jaxpr(lambda sc: multiple_scattering(sc, s, x, one, E))
    a, b = f(scene)[0], f(with_sample_thickness(scene))[0]
    eqns = lambda j: [(e.primitive.name, tuple(str(v.aval) for v in e.outvars)) for e in j.jaxpr.eqns]
    assert eqns(a) == eqns(b)  # the same program; b has one more (unused) input, the thicknesses
    assert len(b.jaxpr.invars) == len(a.jaxpr.invars) + 1


def test_toml_setting(tmp_path):
    from birefjax.errors import ConfigError
    from birefjax.scene import load_scene_config, render_settings

    p = tmp_path / "c.toml"
    p.write_text('experiment = "x"\n[render]\nthickness = "local"\nslab_profile = "multipole"\n')
    cfg = load_scene_config(p)
    st = render_settings(cfg.render, 0.0)
    assert st.thickness == "local" and st.slab_profile == "multipole"
    p.write_text('experiment = "x"\n[render]\nthickness = "thin"\n')
    with pytest.raises(ConfigError, match="thickness"):
        load_scene_config(p)


def test_toml_slab_profile_mc_table(tmp_path):
    from birefjax.scatter import slab_profile
    from birefjax.scatter.tables import mc_slab_pair
    from birefjax.scene import load_scene_config, render_settings

    p = tmp_path / "c.toml"
    p.write_text('experiment = "x"\n[render]\nthickness = "local"\nslab_profile = "mc_table"\n')
    st = render_settings(load_scene_config(p).render, 0.0)
    assert st.slab_profile == "mc_table" and slab_profile("mc_table") is mc_slab_pair


@pytest.mark.slow  # ≈ 3 min at load 14 (the per-material table's first compile)
def test_mc_table_kernel_matches_the_slab_tables(x64):
    """The walls' "mc_table" kernel (per-material (√r, ln d̃) table) against its
    evaluator mc_slab_pair (front k ≥ 2, back k ≥ 1): measured ≤ 0.3 % at 1, 3, 8 ℓ*,
    r 0–8 mm (r = 0 of the thinnest: 0.31 %); per-sample η = scalar η on a grid node; the
    front part plus the k = 1 column is the total (each part's sparse radius bins pooled on its
    own counts, hence 3 %); σa-gradient = central difference."""
    from birefjax.scatter.tables import mc_slab_pair, slab_table_pair

    sa, sp, g = 0.014, 0.7, 0.5
    r = jnp.asarray([0.0, 0.1, 0.5, 1.0, 2.0, 4.0, 8.0])
    front, back = jnp.zeros(r.shape, bool), jnp.ones(r.shape, bool)
    k = slab_pair_kernel("mc_table", jnp.asarray(sa), jnp.asarray(sp), jnp.asarray(1.6), g=jnp.asarray(g))
    ke = slab_pair_kernel("mc_table", jnp.asarray(sa), jnp.asarray(sp), jnp.full((3,), 1.6), g=jnp.asarray(g))
    for d in (1.4, 4.2, 11.2):
        R, T = mc_slab_pair(r, sa, sp, 1.6, d, g=g)
        dd = jnp.full(r.shape, d)
        np.testing.assert_allclose(k.fn(r * r, front, dd, 1.6), R, rtol=5e-3)
        np.testing.assert_allclose(k.fn(r * r, back, dd, 1.6), T, rtol=5e-3)
        np.testing.assert_allclose(ke.fn(r * r, back, dd, jnp.full(r.shape, ke.args[0][0])), T, rtol=5e-3)  # η's row coordinate
    R_all, T_all = slab_table_pair(r, sa, sp, 1.6, 4.2, g=g)
    R, T = mc_slab_pair(r, sa, sp, 1.6, 4.2, g=g)
    np.testing.assert_allclose(T, T_all, rtol=1e-12)
    from birefjax.scatter.tables import slab_table_pair_part

    R1, _ = slab_table_pair_part(r, sa, sp, 1.6, 4.2, g=g, front_part="single")  # the k = 1 column alone
    np.testing.assert_allclose(np.asarray(R) + np.asarray(R1), R_all, rtol=0.03)  # front: total = k >= 2 + k = 1
    assert float(k.fn(jnp.asarray(1.0), jnp.asarray(True), jnp.asarray(jnp.inf), 1.6)) == 0.0  # no far face: no T
    f = lambda a: jnp.sum(slab_pair_kernel("mc_table", a, jnp.asarray(sp), jnp.asarray(1.6), g=jnp.asarray(g)).fn(
        r * r, r > 1, jnp.full(r.shape, 4.2), 1.6))
    h = 1e-5
    fd = (f(jnp.asarray(sa + h)) - f(jnp.asarray(sa - h))) / (2 * h)
    np.testing.assert_allclose(jax.grad(f)(jnp.asarray(sa)), fd, rtol=1e-5)


@pytest.mark.slow  # 19 s in CI; tests/render/test_bounce.py holds the bounce on its own
def test_local_walls_with_bounce_light(small_scene):
    """thickness = "local" and bounces together (the bounce gather at the
    sample points carries their own normals and wall thickness): before
    the two were joined the bounce gather raised for lack of them. The
    bounce light only adds (E_bounce ≥ 0) and the image stays finite
    (renderer_exitance takes the same bounce_light path)."""
    from birefjax.render import render_image

    scene, _ = small_scene
    st = RenderSettings(single_o=False, single_e=False, specular=False, gather="dense", thickness="local",
                        slab_profile="multipole", bounce_directions=8)
    m0 = np.asarray(render_image(scene, st)["multiple"])
    m1 = np.asarray(render_image(scene, st.replace(bounces=1))["multiple"])
    assert np.all(np.isfinite(m1))
    assert np.all(m1 >= m0 - 1e-6 * m0.max()) and m1.sum() > m0.sum()
