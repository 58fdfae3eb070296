"""The wall gather through the cluster tree (render.gather.walltree) against the dense wall gather.

Reference: :func:`birefjax.render.gather.gather_walls`, every pair summed
(its own tests check the pair against the multipole's closed form and
reciprocity, tests/render/test_thickness.py). The tree must agree with it
within the tolerance the semi-infinite tree keeps against its dense gather
(relative L2 ≤ 1e-3, tests/render/test_tree_render.py), in both precisions,
with finite gradients; the planner's far nodes must be on one face for every
pair of their block (checked pair by pair), and the oriented tree must not
mix the two faces of a thin wall. Small cup (≈ 1 600 samples), the multipole
kernel (no table build): each test a few seconds.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.geometry import build_bvh, centroid_samples, cup_mesh, local_thickness
from birefjax.render.gather import (
    build_sample_tree,
    gather_walls,
    gather_walls_tree,
    plan_wall_gather,
)
from birefjax.scatter import slab_pair_kernel

SA, SP = 0.05, 1.0  # mm⁻¹: σtr ≈ 0.39 mm⁻¹, so a 60 mm cup has far clusters worth taking


@pytest.fixture(scope="module")
def cup():
    mesh = cup_mesh(40.0, 20.0, 2.0, 3.0, 24, 4)
    s = centroid_samples(mesh, 1600)
    d = np.asarray(jax.jit(local_thickness)(build_bvh(mesh), s.points, s.normals))
    rng = np.random.default_rng(3)
    q = rng.choice(s.n, 192, replace=False)
    w = rng.uniform(0.5, 1.5, s.n) * np.asarray(s.areas)
    P, N = np.asarray(s.points, np.float64), np.asarray(s.normals, np.float64)
    tree = build_sample_tree(P, normals=N)
    plan = plan_wall_gather(P[q], N[q], d[q], tree, N, d)
    return P, N, d, w, q, tree, plan


def _sums(cup, dtype, eta_spread=0.02, expansion="quadrupole"):
    P, N, d, w, q, tree, plan = cup
    c = lambda a: jnp.asarray(a, dtype)
    eta = c(1.4 + eta_spread * np.linspace(0, 1, P.shape[0]))
    t = jax.tree_util.tree_map(lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)

    def dense(sa):
        k = slab_pair_kernel("multipole", sa, c(SP), eta)
        return gather_walls(c(P[q]), c(N[q]), c(d[q]), c(P), c(N), c(d), k.weigh(c(w)), k.fn, sample_args=k.per_sample(P.shape[0]))

    def tree_sum(sa):
        k = slab_pair_kernel("multipole", sa, c(SP), eta)
        return gather_walls_tree(c(P[q]), c(N[q]), c(d[q]), t, c(N), c(d), k.weigh(c(w)), k.fn, plan=plan,
                                 sample_args=k.per_sample(P.shape[0]), expansion=expansion)

    return dense, tree_sum


@pytest.mark.slow  # ≈ 22 s each (the quadrupole's compile); twins: test_tree_monopole_matches_dense (slow), the host tests
def test_tree_matches_dense_wall_gather(cup, dtype):
    """Relative L2 ≤ 1e-3 (the semi-infinite tree's bar) in float32 and
    float64 with far nodes taken; the output keeps the dtype."""
    dense, tree_sum = _sums(cup, dtype)
    out = jax.jit(tree_sum)(jnp.asarray(SA, dtype))
    assert out.dtype == dtype
    a = np.asarray(out, np.float64)
    b = np.asarray(jax.jit(dense)(jnp.asarray(SA, dtype)), np.float64)
    assert np.all(np.isfinite(a))
    assert np.linalg.norm(a - b) / np.linalg.norm(b) < 1e-3
    P, _, _, _, q, tree, plan = cup
    assert plan.n_far > 0 and plan.n_near * tree.leaf_size < 0.9 * q.size * P.shape[0]  # the tree did take clusters


@pytest.mark.slow  # ≈ 23 s (compile of both gathers); the default twins: the host tests below
def test_tree_monopole_matches_dense(cup):
    """The cheap twin of the test above (float32, far nodes at their centroid
    only): relative L2 ≤ 1e-3 against the dense wall gather."""
    dense, tree_sum = _sums(cup, jnp.float32, expansion="monopole")
    a = np.asarray(jax.jit(tree_sum)(jnp.asarray(SA, jnp.float32)), np.float64)
    b = np.asarray(jax.jit(dense)(jnp.asarray(SA, jnp.float32)), np.float64)
    assert np.all(np.isfinite(a)) and np.linalg.norm(a - b) / np.linalg.norm(b) < 1e-3


@pytest.mark.slow  # reverse mode through the quadrupole's nested forward-mode derivatives: minutes of compile
def test_tree_gradient_finite_and_matches_dense(cup):
    """d/dσa of Σ M through the tree equals the dense gather's (1e-3) and is finite."""
    dense, tree_sum = _sums(cup, jnp.float32)
    f = lambda g: jax.jit(jax.grad(lambda sa: jnp.sum(g(sa))))(jnp.asarray(SA, jnp.float32))
    gt, gd = float(f(tree_sum)), float(f(dense))
    assert np.isfinite(gt) and abs(gt / gd - 1) < 1e-3


def test_far_nodes_are_on_one_face(cup):
    """Every far (block, node) of the plan has n_i·n_j of one sign over all its
    pairs (the dense pair's face switch, checked sample by sample), and the
    across ones are tagged as such."""
    P, N, d, w, q, tree, plan = cup
    order = np.asarray(tree.order)
    mask = np.asarray(tree.slot_mask) > 0
    sizes = [tree.n_leaves >> lev for lev in range(tree.n_levels)]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    for slots, far, back in zip(plan.slots, plan.far, plan.far_back, strict=True):
        slots, far, back = np.asarray(slots), np.asarray(far), np.asarray(back)
        for b in range(slots.shape[0]):
            nq = N[q[slots[b]]]
            for row, bk in zip(far[b], back[b], strict=True):
                if row >= offsets[-1]:
                    continue  # padding
                lev = int(np.searchsorted(offsets, row, side="right") - 1)
                node = row - offsets[lev]
                span = tree.leaf_size << lev
                idx = order[node * span:(node + 1) * span][mask[node * span:(node + 1) * span]]
                cos = nq @ N[idx].T
                assert np.all(cos < 0) if bk else np.all(cos >= 0)


def test_oriented_tree_keeps_faces_apart(cup):
    """On the cup (2 mm wall, 40 mm tall) the plain Morton tree's leaves mix
    the wall's two faces (opposite normals in one leaf); the oriented tree
    (position and normal, build_sample_tree(normals=)) nearly never does."""
    P, N = cup[0], cup[1]

    def mixed(tree):
        o = np.asarray(tree.order).reshape(tree.n_leaves, -1)
        m = (np.asarray(tree.slot_mask) > 0).reshape(tree.n_leaves, -1)
        return sum(bool(np.any(N[o[i][m[i]]] @ N[o[i][m[i]]].T < -0.5)) for i in range(tree.n_leaves))

    plain, oriented = mixed(build_sample_tree(P)), mixed(build_sample_tree(P, normals=N))
    assert plain > 10 and oriented <= 0.1 * plain, (plain, oriented)
