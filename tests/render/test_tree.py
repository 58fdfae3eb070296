"""Hierarchical gather (render.gather) against the dense sum.

Reference: the dense gather ``render.gather`` (the flat sum of Jensen & Buhler
2002 over every sample, itself checked against a NumPy double loop in
test_gather.py), on random points on a sphere with the classical dipole
(Jensen et al. 2001, ``scatter.dipole_profile``). The tree's far field is an
approximation, so the tests hold the stated error, its decrease with ε, the
exact limit ε → 0 and gradients against the dense gather's.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.render import build_sample_tree, default_query_block, gather, gather_tree
from birefjax.scatter import dipole_profile

RADIUS = 10.0  # mm
M_SAMPLES = 4096
N_QUERIES = 96
LEAF = 8  # 512 leaves: the walk visits 3 inner levels before the leaves


def _sphere_points(n, seed):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def setup():
    s = _sphere_points(M_SAMPLES, 0)
    q = _sphere_points(N_QUERIES, 1)
    area = 4 * np.pi * RADIUS**2 / M_SAMPLES
    w = np.random.default_rng(2).uniform(0.5, 1.5, M_SAMPLES) * area  # irradiance × area
    return s, q, w


def _prof(sigma_a=0.02, sigma_s=1.0, eta=1.3):
    return lambda r, *eta_j: dipole_profile(r, sigma_a, sigma_s, eta_j[0] if eta_j else eta)


PROF = _prof()  # one profile object: gather_tree's kernel is cached on its identity


def _rel_l2(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_default_accuracy_matches_dense(dtype, setup):
    """Relative L2 error ≤ 1e-3 at the default accuracy, no capacity overflow."""
    s, q, w = (jnp.asarray(x, dtype) for x in setup)
    prof = PROF
    tree = build_sample_tree(s, leaf_size=LEAF)
    assert tree.n_leaves == 512 and tree.n_levels == 10
    out, over = gather_tree(q, tree, w, prof, return_overflow=True, sample_points=s)
    ref = gather(q, s, w, prof)
    assert out.dtype == dtype and out.shape == (N_QUERIES,)
    assert int(over.max()) == 0
    assert _rel_l2(out, ref) <= 1e-3


def test_exact_when_accuracy_zero(dtype, setup):
    """ε = 0: every leaf is near, the sum is the dense one to rounding."""
    s, q, w = (jnp.asarray(x, dtype) for x in setup)
    prof = PROF
    tree = build_sample_tree(s, leaf_size=LEAF)
    out = gather_tree(q, tree, w, prof, accuracy=0.0)
    ref = gather(q, s, w, prof)
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=2e-5 if dtype == jnp.float32 else 1e-12)


@pytest.mark.single_pass
def test_query_blocks_match_dense(setup):
    """Shading points packed in a polar cap (0.3 mm apart, leaves ~1 mm): Morton blocks of
    Q points share one walk; each still within 1e-3 of the dense sum, no overflow."""
    s, _, w = (jnp.asarray(x) for x in setup)
    v = np.random.default_rng(3).normal(size=(256, 3)) * np.array([0.25, 0.25, 0.0]) + np.array([0.0, 0.0, 1.0])
    q = jnp.asarray(RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True), s.dtype)
    tree = build_sample_tree(s, leaf_size=LEAF)
    ref = gather(q, s, w, PROF)
    assert default_query_block(q, tree) > 1
    for qb in (4, 16):
        out, over = gather_tree(q, tree, w, PROF, query_block=qb, return_overflow=True)
        assert int(over.max()) == 0
        assert _rel_l2(out, ref) <= 1e-3, qb
    with pytest.raises(InputError, match="query_block"):
        gather_tree(q, tree, w, PROF, query_block=0)


def test_per_sample_eta_and_error_decreases(setup):
    """Per-sample η_j (weighted mean per cluster): ≤ 1e-3 at the default; the
    error falls as ε tightens, and the quadrupole beats the monopole."""
    s, q, w = (jnp.asarray(x) for x in setup)
    eta = jnp.asarray(1.3 + 0.15 * setup[0][:, 2] / RADIUS)  # smooth over the surface
    prof = PROF
    tree = build_sample_tree(s, leaf_size=LEAF)
    ref = gather(q, s, w, prof, sample_args=(eta,))
    # One capacity for all ε (no overflow at the smallest): ε is traced, one compile each expansion.
    f = {e: jax.jit(lambda eps, e=e: gather_tree(q, tree, w, prof, sample_args=(eta,), accuracy=eps, capacity=512, expansion=e)) for e in ("quadrupole", "monopole")}
    err = {e: [_rel_l2(f[e](eps), ref) for eps in (0.5, 0.2, 0.05)] for e in f}
    assert _rel_l2(gather_tree(q, tree, w, prof, sample_args=(eta,)), ref) <= 1e-3
    for e in f:
        assert err[e][0] > err[e][1] > err[e][2], (e, err[e])
    assert all(a < b for a, b in zip(err["quadrupole"], err["monopole"], strict=True)), err


@pytest.mark.single_pass
def test_channel_axis(setup):
    """(M, C) weights equal C separate calls."""
    s, q, w = (jnp.asarray(x) for x in setup)
    prof = PROF
    tree = build_sample_tree(s, leaf_size=LEAF)
    wc = jnp.stack([w, 2.0 * w[::-1]], axis=1)
    out = gather_tree(q, tree, wc, prof)
    assert out.shape == (N_QUERIES, 2)
    for c in range(2):
        np.testing.assert_allclose(np.asarray(out[:, c]), np.asarray(gather_tree(q, tree, wc[:, c], prof)), rtol=1e-5)


def test_no_recompile_for_new_weights_or_material(setup):
    """New light (weights) and new material (σa, σs′, η traced): one trace only."""
    s, q, w = (jnp.asarray(x) for x in setup)
    tree = build_sample_tree(s, leaf_size=LEAF)
    traces = []

    @jax.jit
    def render(w, sigma_a, sigma_s, eta):
        traces.append(1)
        return gather_tree(q, tree, w, lambda r: dipole_profile(r, sigma_a, sigma_s, eta))

    one = jnp.ones((), s.dtype)
    a = render(w, 0.02 * one, 1.0 * one, 1.3 * one)
    b = render(w[::-1], 0.05 * one, 0.8 * one, 1.4 * one)
    assert len(traces) == 1
    assert not np.allclose(np.asarray(a), np.asarray(b))
    ref = gather(q, s, w[::-1], lambda r: dipole_profile(r, 0.05, 0.8, 1.4))
    assert _rel_l2(b, ref) <= 1e-3


@pytest.mark.slow  # 17-38 s a dtype: CI time (run with -m slow)
def test_grad_matches_dense_and_finite_differences(x64, setup):
    """∂/∂(σa, σs′, weight scale) of Σ_i M_i: the tree's reverse-mode gradient
    equals central differences of the tree (float64) and the dense gather's
    gradient within the stated error."""
    from tests.helpers import check_grad

    s, q, w = (jnp.asarray(x, jnp.float64) for x in setup)
    q = q[:16]
    tree = build_sample_tree(s, leaf_size=LEAF)
    f_tree = jax.jit(lambda p: jnp.sum(gather_tree(q, tree, w * p[2], lambda r: dipole_profile(r, p[0], p[1], 1.3))))
    f_dense = jax.jit(jax.grad(lambda p: jnp.sum(gather(q, s, w * p[2], lambda r: dipole_profile(r, p[0], p[1], 1.3)))))
    p0 = np.array([0.02, 1.0, 1.0])
    g = check_grad(f_tree, p0, rtol=1e-6, atol=0.0)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, np.asarray(f_dense(jnp.asarray(p0))), rtol=1e-3)


def test_bad_input(setup):
    s, q, w = (jnp.asarray(x) for x in setup)
    prof = PROF
    tree = build_sample_tree(s, leaf_size=LEAF)
    with pytest.raises(InputError, match="other sample points"):
        gather_tree(q, tree, w, prof, sample_points=s.at[5, 0].add(1e-3))
    with pytest.raises(InputError, match="other sample points"):
        gather_tree(q, tree, w, prof, sample_points=s[:-1])
    with pytest.raises(InputError, match="weights must be"):
        gather_tree(q, tree, w[:-1], prof)
    with pytest.raises(InputError, match=r"sample_args\[0\]"):
        gather_tree(q, tree, w, prof, sample_args=(w[:10],))
    with pytest.raises(InputError, match="query_points"):
        gather_tree(q[:, :2], tree, w, prof)
    with pytest.raises(InputError, match="expansion"):
        gather_tree(q, tree, w, prof, expansion="octupole")
    with pytest.raises(InputError, match="sample_points must be"):
        build_sample_tree(np.zeros((5, 2)))
    with pytest.raises(InputError, match="NaN"):
        build_sample_tree(np.full((5, 3), np.nan))


def test_plan_partitions_the_lit_samples_and_meets_the_criterion(setup):
    """Interaction lists (plan_tree_gather), checked against an independent
    per-query computation in NumPy: for every query the far nodes and near
    leaves cover each active sample exactly once and no inactive-only node,
    and every far node meets ρ²/d_min² < ε for that query (Jensen & Buhler's
    ΔΩ criterion in the conservative form of render.gather)."""
    from birefjax.render import plan_tree_gather

    s, q, _ = setup
    tree = build_sample_tree(s, leaf_size=LEAF)
    active = s[:, 2] > -3.0  # a lit cap: nodes below it are left out
    eps = 0.2
    plan = plan_tree_gather(q, tree, accuracy=eps, active=active)
    order = np.asarray(tree.order)
    real = np.asarray(tree.slot_mask) > 0
    sizes = [tree.n_leaves >> lev for lev in range(tree.n_levels)]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    centers = np.concatenate([np.asarray(c, np.float64) for c in tree.centers])
    radii = np.concatenate([np.asarray(r, np.float64) for r in tree.radii])
    covered = 0
    for slots, far, near in zip(plan.slots, plan.far, plan.near, strict=True):
        for sl, fr, nr in zip(np.asarray(slots), np.asarray(far), np.asarray(near), strict=True):
            count = np.zeros(tree.n_samples, int)
            for row in fr[fr < offsets[-1]]:
                lev = int(np.searchsorted(offsets, row, side="right") - 1)
                span = tree.leaf_size << lev
                node = row - offsets[lev]
                slot = slice(node * span, (node + 1) * span)
                np.add.at(count, order[slot][real[slot]], 1)
                d_min = np.linalg.norm(q[sl] - centers[row], axis=1) - radii[row]
                assert np.all(d_min > 0) and np.all(radii[row] ** 2 / d_min**2 < eps)
            for leaf in nr[nr < tree.n_leaves]:
                slot = slice(leaf * tree.leaf_size, (leaf + 1) * tree.leaf_size)
                np.add.at(count, order[slot][real[slot]], 1)
            assert np.all(count[active] == 1) and np.all(count <= 1)
            covered += 1
    assert covered * plan.query_block >= N_QUERIES and plan.n_dropped > 0


def test_plan_with_active_samples_matches_dense(dtype, setup):
    """Samples outside ``active`` carry weight 0 and are left out of the lists:
    the result equals the dense sum over all samples (zeros included) within
    the stated 1e-3, in one compiled program for new weights; a plan of other
    points is refused."""
    from birefjax.render import plan_tree_gather

    s, q, w = setup
    active = s[:, 0] > 0.0
    wz = jnp.asarray(np.where(active, w, 0.0), dtype)
    sj, qj = jnp.asarray(s, dtype), jnp.asarray(q, dtype)
    tree = build_sample_tree(s, leaf_size=LEAF, dtype=dtype)
    plan = plan_tree_gather(q, tree, active=active)
    traces = []

    @jax.jit
    def f(qq, ww, pl):
        traces.append(1)
        return gather_tree(qq, tree, ww, PROF, plan=pl)

    for scale in (1.0, 2.5):
        out = f(qj, wz * scale, plan)
        assert _rel_l2(out, gather(qj, sj, wz * scale, PROF)) <= 1e-3
    assert len(traces) == 1
    with pytest.raises(InputError, match="plan was built for other points"):
        gather_tree(qj[:-1], tree, wz, PROF, plan=plan)


@pytest.mark.slow  # 198 s / 95 s at load ≈ 14 on 2 cores (the gradient through the walk compiles the profile): CI time
@pytest.mark.parametrize("name", ["better_dipole", "pbd"])
def test_walk_finite_with_unlit_clusters(name):
    """In-program walk with a profile that is NaN at η = 0 (better dipole, PBD)
    and whole clusters of weight 0 (unlit half of the sphere): finite values
    and gradients equal to the dense sum's (an empty cluster's argument mean
    was 0/0 → 0, so its W · R(η = 0) term was 0 · NaN)."""
    from birefjax.scatter import profile

    m = 512
    s = jnp.asarray(_sphere_points(m, 0), jnp.float32)
    q = jnp.asarray(_sphere_points(8, 1), jnp.float32)
    w = np.random.default_rng(2).uniform(0.5, 1.5, m) * 4 * np.pi * RADIUS**2 / m
    w = jnp.asarray(np.where(np.asarray(s)[:, 2] > 0, w, 0.0), jnp.float32)
    eta = jnp.asarray(1.3 + 0.1 * np.asarray(s)[:, 0] / RADIUS, jnp.float32)
    k = profile(name).radial_kernel(0.02, 1.0, eta)
    tree = build_sample_tree(s, leaf_size=LEAF)
    walk = lambda e: gather_tree(q, tree, k.weigh(w), k.fn, sample_args=(e,), capacity=tree.n_leaves)
    out = walk(eta)
    ref = gather(q, s, k.weigh(w), k.fn, sample_args=(eta,))
    assert np.all(np.isfinite(np.asarray(out)))
    assert _rel_l2(out, ref) <= 2e-3
    g = jax.grad(lambda e: jnp.sum(walk(e)))(eta)
    assert np.all(np.isfinite(np.asarray(g)))
