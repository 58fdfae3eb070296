"""The 1-D radial table of one material (birefjax.scatter.tables.radial),
the renderer's pair-loop form of the "mc_table" profile.

Reference: the exact per-call sum over every (ρ̃, k) bin of the four corner
tables (``tabulated_profile_exact``), an independent computation (no
precomputed grid, no radial table); the gather through the table against the
plain gather of ``tabulated_profile`` (NumPy reference sum).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.render import gather_numpy
from birefjax.scatter import (
    profile_pair_kernel,
    profile_radial_kernel,
    tabulated_profile,
    tabulated_profile_exact,
)
from birefjax.scatter.tables import (
    load_grid,
    radial_at_eta,
    radial_eta_kernel,
    tabulated_radial,
)

GRID = load_grid()
G0, G1 = float(GRID.g_values[0]), float(GRID.g_values[1])


def test_radial_table_matches_exact_table_sum():
    """Within 3·10⁻³ relative of the exact sum wherever R > 10⁻⁶ of its peak,
    r σt′ 0 … 20 (r = 0 included), on and between grid nodes of g and η (the
    precomputed grid's own error is < 2·10⁻³, the tables' noise ≥ 1 %)."""
    r = jnp.concatenate([jnp.zeros(1), jnp.geomspace(0.02, 20.0, 31)])
    exact = jax.jit(lambda sa, sp, e, g: tabulated_profile_exact(r, sa, sp, e, g=g, part="multiple"))
    fast = jax.jit(lambda sa, sp, e, g: tabulated_radial(r, sa, sp, e, g=g))
    for ap, g, eta in ((0.98, G0, 1.61), (0.5, G0, 1.3), (0.995, 0.5 * (G0 + G1), 1.45)):
        want = np.asarray(exact(1 - ap, ap, eta, g), np.float64)
        got = np.asarray(fast(1 - ap, ap, eta, g), np.float64)
        m = want > 1e-6 * want.max()
        err = np.max(np.abs(got[m] / want[m] - 1))
        print(ap, g, eta, "max rel", err)
        assert err < 3e-3, (ap, g, eta, err)


def test_one_eta_form_matches_exact_table_sum():
    """The one-read form for a medium whose samples share η
    (``radial_at_eta``: the grid sampled at η itself, what the hooks build
    for a scalar η) within 3·10⁻³ of the exact sum, on a grid node of η, between
    nodes and at both ends of the grid; a scalar η through both registry hooks
    gives the same values (one table, no per-sample arguments)."""
    r = jnp.concatenate([jnp.zeros(1), jnp.geomspace(0.02, 20.0, 31)])
    exact = jax.jit(lambda sa, sp, e: tabulated_profile_exact(r, sa, sp, e, g=G0, part="multiple"))
    fast = jax.jit(lambda sa, sp, e: radial_eta_kernel(radial_at_eta(sa, sp, e, g=G0), r))
    for ap, eta in ((0.98, 1.61), (0.5, 1.3), (0.995, 1.0), (0.9, 1.8)):
        want = np.asarray(exact(1 - ap, ap, eta), np.float64)
        got = np.asarray(fast(1 - ap, ap, eta), np.float64)
        m = want > 1e-6 * want.max()
        err = np.max(np.abs(got[m] / want[m] - 1))
        print(ap, eta, "max rel", err)
        assert err < 3e-3, (ap, eta, err)
    kern, args = profile_pair_kernel("mc_table")(0.02, 0.98, jnp.asarray(1.61), g=G0)
    radial = profile_radial_kernel("mc_table")(0.02, 0.98, g=G0, eta=jnp.asarray(1.61))
    assert args == ()
    np.testing.assert_allclose(np.asarray(kern(r * r)), np.asarray(fast(0.02, 0.98, 1.61)), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(radial(r)), np.asarray(fast(0.02, 0.98, 1.61)), rtol=1e-5)


def test_per_sample_eta_and_gradients():
    """Per-sample η in different cells, on grid nodes (both ends) and between
    them, through both registry hooks (per-sample cell; per-pair cell found
    with one multiply on the even η grid) equals the profile at each sample's
    η (log-linear in η, exactly as the tables); finite gradients in σa, σs′
    and g through the table, r = 0 … ∞."""
    hook = profile_pair_kernel("mc_table")
    eta = jnp.asarray([1.0, 1.1, 1.234, 1.61, 1.8])
    r = jnp.asarray([0.0, 0.05, 0.7, 3.0, 1e5])

    def total(sa, sp, g):
        kern, args = hook(sa, sp, eta, g=g)
        return jnp.sum(kern((r * r)[:, None], *(a[None, :] for a in args)))

    kern, args = hook(0.02, 0.8, eta, g=G0)
    got = np.asarray(kern((r * r)[:, None], *(a[None, :] for a in args)))
    want = np.asarray(tabulated_profile(r[:, None], 0.02, 0.8, eta[None, :], g=G0, part="multiple"))
    near = np.broadcast_to(np.asarray(r)[:, None] < 100.0, got.shape)
    assert np.all(np.abs(got[near] / want[near] - 1) < 3e-3)
    assert np.all(got[~near] == 0)
    per_pair = np.asarray(profile_radial_kernel("mc_table")(0.02, 0.8, g=G0)(r[:, None], eta[None, :]))
    assert np.all(np.abs(per_pair[near] / want[near] - 1) < 3e-3)
    assert np.all(per_pair[~near] == 0)
    grad = jax.jit(jax.grad(total, argnums=(0, 1, 2)))  # one compile for the three points
    for sa, sp, g in ((0.02, 0.8, 0.5 * (G0 + G1)), (1e-7, 1.0, G0), (5.0, 1e-3, G0)):
        assert all(np.isfinite(float(x)) for x in grad(sa, sp, g)), (sa, sp, g)


def test_render_gather_through_the_table_matches_plain_sum():
    """Σ_j w_j R(|x_i − x_j|; η_j) through the hook (what the renderer runs)
    against a NumPy sum of ``tabulated_profile`` over the same pairs."""
    from birefjax.render import gather

    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, (24, 3))
    s = rng.uniform(-3, 3, (300, 3))
    w = rng.uniform(0, 1, 300)
    eta = rng.uniform(1.58, 1.66, 300)
    kern, args = profile_pair_kernel("mc_table")(0.014, 0.7, jnp.asarray(eta), g=G0)
    got = np.asarray(gather(jnp.asarray(q), jnp.asarray(s), jnp.asarray(w), kern, sample_args=args,
                            squared_distance=True, chunk_queries=8, chunk_samples=128))
    prof = lambda rr: np.asarray(tabulated_profile(jnp.asarray(rr), 0.014, 0.7, jnp.asarray(eta)[None, :], g=G0,
                                                   part="multiple"), np.float64)
    want = gather_numpy(q, s, w, prof, chunk_queries=24)
    assert np.max(np.abs(got / want - 1)) < 2e-3


@pytest.mark.precision_pinned
def test_tree_gather_through_the_radial_kernel_matches_the_dense_exact_gather():
    """The tree gather's mc_table hook (`profile_radial_kernel`: the 1-D
    table built once, η per cluster) against the dense gather of the exact
    grid profile (`scatter.profile("mc_table")`, every pair): relative L2
    within 1e-3 (the tree's default accuracy target; measured 9e-5).
    Float32 inputs whatever JAX_ENABLE_X64 says (an approximation check, run once)."""
    from birefjax import render, scatter

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1500, 3))
    pts = 20.0 * pts / np.linalg.norm(pts, axis=1, keepdims=True)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    pts = f32(pts)
    q = pts[:100] + 0.01
    w = f32(rng.uniform(0.5, 1.5, 1500))
    eta = f32(rng.uniform(1.55, 1.62, 1500))
    a, sp = jnp.float32(0.014), jnp.float32(0.7)
    tree = render.build_sample_tree(pts)
    fast = render.gather_tree(q, tree, w, scatter.profile_radial_kernel("mc_table")(a, sp, g=0.0), sample_args=(eta,))
    prof = scatter.profile("mc_table")
    dense = render.gather(q, pts, w, lambda r, e: prof(r, a, sp, e, g=0.0), sample_args=(eta,))
    assert float(jnp.linalg.norm(fast - dense) / jnp.linalg.norm(dense)) < 1e-3


def test_lattice_eta_rows():
    """The pair-loop table's η rows: the shipped uneven grid (1.0, 1.025, 1.05,
    1.1, …) becomes its 0.025 lattice (33 rows, one multiply per η cell); a
    grid off any lattice of its smallest step keeps its own nodes."""
    from birefjax.scatter.tables import lattice_eta, load_grid
    from birefjax.scatter.tables.radial import uniform_eta

    rows = lattice_eta((1.0, 1.025, 1.05, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8))
    assert len(rows) == 33 and uniform_eta(rows) is not None
    np.testing.assert_allclose(rows, np.linspace(1.0, 1.8, 33), atol=1e-12)
    assert lattice_eta(tuple(float(v) for v in load_grid().eta_values)) == rows
    assert lattice_eta((1.0, 1.1, 1.25)) == (1.0, 1.1, 1.25)
