"""Nearest-surface distance on the BVH against independent computations:
the closed-form distance to an axis-aligned box (inside and outside), and,
for the non-convex cup, the minimum over dense random samples of the surface
(an upper bound that converges from above)."""

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.geometry import (
    box_mesh,
    build_bvh,
    cup_mesh,
    nearest_surface_distance,
    sample_mesh,
)


def _batch(bvh):
    return jax.jit(jax.vmap(lambda x: nearest_surface_distance(bvh, x)))


def test_box_distance_closed_form():
    """Box of half-sizes h about c: inside d = min_i (h_i − |x_i − c_i|),
    outside d = |max(|x − c| − h, 0)|; a subdivided mesh (30 × 4 × … cells)
    so the BVH has several levels."""
    h = np.array([1.0, 2.0, 3.0])
    c = np.array([0.5, -0.2, 0.1])
    bvh = build_bvh(box_mesh(2 * h, center=c, subdivisions=(3, 4, 5)))
    p = np.random.default_rng(0).uniform(-5, 5, (3000, 3))
    q = np.abs(p - c) - h
    ref = np.where(np.all(q < 0, axis=1), -q.max(axis=1), np.linalg.norm(np.maximum(q, 0), axis=1))
    d = np.asarray(_batch(bvh)(jnp.asarray(p, bvh.node_lo.dtype)))
    tol = 2e-6 if bvh.node_lo.dtype == jnp.float32 else 1e-12
    np.testing.assert_allclose(d, ref, atol=tol * 10)


def test_cup_distance_bounded_by_surface_samples():
    """Non-convex cup (≈ 8 000 faces): the BVH distance is ≤ the distance to
    every surface sample and within the sample spacing of the nearest one."""
    cup = cup_mesh()
    bvh = build_bvh(cup)
    s = sample_mesh(jax.random.key(0), cup, 200_000)
    pts = np.asarray(s.points, np.float64)
    p = np.random.default_rng(1).uniform(cup.bounds[0] - 2, cup.bounds[1] + 2, (200, 3))
    d = np.asarray(_batch(bvh)(jnp.asarray(p, bvh.node_lo.dtype)), np.float64)
    d_s = np.array([np.min(np.linalg.norm(pts - x, axis=1)) for x in p])
    spacing = np.sqrt(cup.area / pts.shape[0])
    assert np.all(d <= d_s + 1e-4)
    assert np.all(d_s - d < 2 * spacing)
