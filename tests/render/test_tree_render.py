"""The renderer with the hierarchical gather (``RenderSettings(gather="tree")``).

Reference: the same scene rendered with the dense gather (every pixel sums
every sample, ``render.gather_dipole``; itself checked against a NumPy loop in
test_gather.py). The tree is an approximation (Jensen & Buhler 2002 §4), so
the multiple-scattering images must agree within the stated error,
relative L2 ≤ 1e-3 over the visible pixels at the default ε = 0.2
(papers/jensen-buhler-2002.md). The tree is geometry only: a re-render with
new material values compiles nothing.
"""

import dataclasses as dc

import numpy as np
import pytest

from birefjax.config import build
from birefjax.errors import ConfigError
from birefjax.render import RenderSettings, render_image, with_sample_tree
from birefjax.scene import (
    RenderConfig,
    SceneSections,
    build_scene,
    rel_l2,
    render_settings,
    render_with_cost,
)
from birefjax.timing import Timings
from tests.render.conftest import make_scene

# Multiple scattering only: the dense and tree renders differ in nothing else.
SETTINGS = RenderSettings(single_o=False, single_e=True, specular=False, samples_per_ray=2, fresnel="projected")


@pytest.fixture(scope="module")
def cup():
    """24² cup (336 visible pixels) with 3888 centroid samples; leaves of 8 → 512 leaves, 10 levels."""
    scene, _ = make_scene(size=24, n_samples=3000)
    return with_sample_tree(scene, leaf_size=8)


@pytest.mark.single_pass
def test_tree_render_matches_dense_and_does_not_recompile(cup):
    scene = cup
    assert scene.sample_tree.n_leaves == 512
    cache = {}
    dense, dcost = render_with_cost(scene, SETTINGS, cache=cache, fast_compile=True)
    tree, tcost = render_with_cost(scene, SETTINGS.replace(gather="tree"), cache=cache, fast_compile=True)
    mask = dense["mask"] > 0
    assert mask.sum() > 100 and float(dense["multiple"][mask].min()) > 0
    assert rel_l2(tree["multiple"][mask], dense["multiple"][mask]) <= 1e-3
    assert (dcost["gather"], tcost["gather"]) == ({"method": "dense", "accuracy": None}, {"method": "tree", "accuracy": 0.2})
    # New material values: the tree and the compiled gather are reused.
    med2 = dc.replace(scene.medium, sigma_s=scene.medium.sigma_s * 0.8, sigma_a=scene.medium.sigma_a * 1.5)
    t = Timings()
    out2 = render_image(dc.replace(scene, medium=med2), SETTINGS.replace(gather="tree"), timings=t,
                        visibility=cache["visibility"], irradiance=cache["irradiance"], fast_compile=True)
    assert t.values["gather.compile_s"] == 0.0 and "sample_tree.build_s" not in t.values
    assert not np.allclose(out2["multiple"][mask], tree["multiple"][mask])


@pytest.mark.slow  # 17-38 s a dtype: CI time (run with -m slow)
def test_tree_gather_with_a_registry_profile(cup):
    """The generic path (registry profile called with the per-sample η_j of
    the birefringent boundary): the better dipole (d'Eon 2012) through the
    tree against the dense ``gather``, on 200 surface points of the cup."""
    import jax
    import jax.numpy as jnp

    from birefjax.render.stages import irradiance_stage, multiple_scattering

    scene = cup
    x = scene.samples.points[::17][:200] + 0.01 * scene.samples.normals[::17][:200]
    t_view = jnp.ones((x.shape[0], 1), x.dtype)
    st = SETTINGS.replace(profile="better_dipole")
    e_lit = irradiance_stage(scene)
    ms = jax.jit(lambda sc, st: multiple_scattering(sc, st, x, t_view, e_lit), static_argnums=1)
    dense, tree = ms(scene, st), ms(scene, st.replace(gather="tree"))
    assert float(jnp.min(dense)) >= 0 and float(jnp.max(dense)) > 0
    assert rel_l2(np.asarray(tree), np.asarray(dense)) <= 1e-3


def test_config_selects_the_tree_gather():
    """``render.gather = "tree"`` reaches RenderSettings and build_scene
    attaches the tree of the sample set; a bad name names the key."""
    raw = {"experiment": "x", "scene": {"cup_segments": 8, "cup_rings": 1}, "camera": {"width": 8, "height": 8},
           "render": {"n_mesh_samples": 64, "gather": "tree", "gather_accuracy": 0.1}}
    cfg = build(SceneSections, raw)
    st = render_settings(cfg.render, 0.03)
    assert (st.gather, st.gather_accuracy) == ("tree", 0.1)
    scene, info = build_scene(cfg)
    assert scene.sample_tree.n_samples == info["n_samples"]
    assert with_sample_tree(scene) is scene  # the tree of these points: kept
    moved = dc.replace(scene, samples=dc.replace(scene.samples, points=scene.samples.points + 1.0))
    assert with_sample_tree(moved).sample_tree.fingerprint != scene.sample_tree.fingerprint  # stale: rebuilt
    assert build_scene(build(SceneSections, {**raw, "render": {"n_mesh_samples": 64, "gather": "dense"}}))[0].sample_tree is None
    with pytest.raises(ConfigError, match="render.gather"):
        build(SceneSections, {**raw, "render": {"gather": "octree"}})
    with pytest.raises(ValueError, match="gather"):
        RenderSettings(gather="octree")
    assert RenderConfig().gather == RenderSettings().gather == "auto"


@pytest.mark.slow  # two gathers of the table profile compiled: CI time (run with -m slow)
def test_tree_gather_mc_table_one_eta_hook(cup):
    """An isotropic render (``single_e`` off: every sample shares η = n_o)
    gives the tree the table's one-η form (``profile_radial_kernel`` with a
    scalar η, one read per pair); against the dense generic gather of the
    grid profile ``scatter.profile("mc_table")`` at that η on 200 surface
    points of the cup: relative L2 within 1e-3 (the tree's target)."""
    import jax
    import jax.numpy as jnp

    from birefjax import scatter
    from birefjax.render.stages import irradiance_stage, multiple_scattering

    scene = cup
    x = scene.samples.points[::17][:200] + 0.01 * scene.samples.normals[::17][:200]
    t_view = jnp.ones((x.shape[0], 1), x.dtype)
    st = SETTINGS.replace(profile="mc_table", single_e=False)
    e_lit = irradiance_stage(scene)
    ms = jax.jit(lambda sc, st, pf: multiple_scattering(sc, st, x, t_view, e_lit, profile_fn=pf), static_argnums=(1, 2))
    dense = ms(scene, st, scatter.profile("mc_table"))
    tree = ms(scene, st.replace(gather="tree"), None)
    assert float(jnp.min(dense)) >= 0 and float(jnp.max(dense)) > 0
    assert rel_l2(np.asarray(tree), np.asarray(dense)) <= 1e-3


@pytest.mark.slow  # 16 s in CI: the birefringent image through one tree walk (the isotropic tree render against the dense one stays)
def test_two_boundary_modes_share_one_gather(cup):
    """Two boundary modes (``scatter.boundary_modes(mixing="independent")``:
    η_o and η̄_e with the entry split's weights) gathered in one call, vmapped
    over the modes with one set of interaction lists, equal the sum of one
    gather per mode (the linearity of M in the weights, stages.gathered_exitance)."""
    import jax
    import jax.numpy as jnp

    from birefjax.render.gather import plan_tree_gather
    from birefjax.render.stages import (
        gathered_exitance,
        irradiance_stage,
        sample_transmittance,
    )
    from birefjax.scatter import boundary_modes

    scene = cup
    x = scene.samples.points[::17][:200] + 0.01 * scene.samples.normals[::17][:200]
    st = SETTINGS.replace(gather="tree", gather_query_block=8)
    plan = plan_tree_gather(np.asarray(x), scene.sample_tree, accuracy=st.gather_accuracy, query_block=8)

    @jax.jit
    def boundary(sc):
        med = sc.medium
        T_o, T_e = sample_transmittance(sc, st)
        one = lambda n, a, b: boundary_modes(med.n_o, med.delta_n, med.optic_axis, n, med.n_outside, T_o=a, T_e=b, mixing="independent")
        modes = jax.vmap(one)(sc.samples.normals, T_o, T_e)
        return irradiance_stage(sc), (T_o + T_e)[:, None], modes.weight.T[:, :, None], modes.eta  # (M, 1), (2, M, 1), (M, 2)

    e_lit, T, wk, eta = boundary(scene)
    assert float(jnp.max(jnp.abs(eta[:, 1] - eta[:, 0]))) > 1e-3 and float(jnp.min(wk[1])) > 0.1
    gather = jax.jit(lambda sc, b: gathered_exitance(sc, st, x, e_lit, plan=plan, boundary=b))
    both = gather(scene, (T, wk, eta))
    each = sum(gather(scene, (T, wk[k : k + 1], eta[:, k : k + 1])) for k in range(2))
    assert float(jnp.max(both)) > 0
    np.testing.assert_allclose(np.asarray(both), np.asarray(each), rtol=2e-6, atol=1e-7 * float(jnp.max(each)))
