"""Many-lane BVH queries (structure-of-arrays form) against independent
computations: the closed-form distance to an axis-aligned box and its exit
distance along a ray (slab method), and, on the non-convex cup, a brute-force
float64 Möller–Trumbore intersection over every face (Möller & Trumbore,
"Fast, minimum storage ray-triangle intersection", J. Graph. Tools 2, 1997)
and the minimum over dense surface samples (an upper bound on the distance)."""

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.geometry import (
    box_mesh,
    build_bvh,
    closest_hit_lanes,
    cup_mesh,
    lane_bvh,
    nearest_distance_lanes,
    sample_mesh,
)


def _tol():
    return 2e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-11


def _box_case(n, seed):
    h = np.array([1.0, 2.0, 3.0])
    c = np.array([0.5, -0.2, 0.1])
    mesh = box_mesh(2 * h, center=c, subdivisions=(3, 4, 5))
    rng = np.random.default_rng(seed)
    return mesh, h, c, rng


def test_nearest_lanes_box_closed_form():
    """Inside d = min_i (h_i − |x_i − c_i|), outside d = |max(|x − c| − h, 0)|;
    inactive lanes return inf. Leaf sizes 1 (deep tree) and 64 (one leaf);
    all lanes side by side, and queued on 64 slots with lane refilling."""
    mesh, h, c, rng = _box_case(600, 0)
    p = rng.uniform(-5, 5, (600, 3))
    q = np.abs(p - c) - h
    ref = np.where(np.all(q < 0, axis=1), -q.max(axis=1), np.linalg.norm(np.maximum(q, 0), axis=1))
    active = rng.uniform(size=600) < 0.8
    for leaf, queue in ((1, None), (64, None), (1, 64)):
        lb = lane_bvh(build_bvh(mesh, leaf_size=leaf))
        pts = jnp.asarray(p.T, lb.root_lo.dtype)
        f = jax.jit(lambda x, a, lb=lb, q=queue: nearest_distance_lanes(lb, x, a, queue_width=q))
        d = np.asarray(f(pts, jnp.asarray(active)))
        np.testing.assert_allclose(d[active], ref[active], atol=_tol() * 10)
        assert np.all(np.isinf(d[~active]))


def test_closest_hit_lanes_box_exit_distance():
    """Rays from inside the box: exit distance (slab method) and the face on
    that side; a segment shorter than the exit distance misses (t_max, -1)."""
    mesh, h, c, rng = _box_case(500, 1)
    p = c + rng.uniform(-0.9, 0.9, (500, 3)) * h
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        t_ref = np.min(np.where(d > 0, (c + h - p) / d, np.where(d < 0, (c - h - p) / d, np.inf)), axis=1)
    lb = lane_bvh(build_bvh(mesh, leaf_size=2))
    dt = lb.root_lo.dtype
    cast = jax.jit(lambda o, v, tm: closest_hit_lanes(lb, o, v, tm, jnp.ones(o.shape[1], bool)))
    t, f = cast(jnp.asarray(p.T, dt), jnp.asarray(d.T, dt), jnp.inf)
    np.testing.assert_allclose(np.asarray(t), t_ref, rtol=_tol() * 10, atol=_tol() * 10)
    n = mesh.face_normals()[np.asarray(f)]
    assert np.all(np.asarray(f) >= 0) and np.all(np.sum(n * d, axis=1) > 0)  # leaves through the face
    t_max = np.where(np.arange(500) % 2 == 0, 0.5 * t_ref, 2.0 * t_ref)
    t2, f2 = cast(jnp.asarray(p.T, dt), jnp.asarray(d.T, dt), jnp.asarray(t_max, dt))
    short = np.arange(500) % 2 == 0
    assert np.all(np.asarray(f2)[short] == -1)
    np.testing.assert_allclose(np.asarray(t2)[short], t_max[short], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(t2)[~short], t_ref[~short], rtol=_tol() * 10, atol=_tol() * 10)


def _moller_trumbore(o, d, tris):
    """Closest hit (t, face) of one ray over all triangles, float64 numpy."""
    v0, v1, v2 = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    pv = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
    tv = o - v0
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ d) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(hit, t, np.inf)
    j = int(np.argmin(t))
    return t[j], (j if np.isfinite(t[j]) else -1)


def test_cup_lanes_against_brute_force():
    """Non-convex cup (≈ 8 000 faces): closest hits equal a brute-force
    float64 intersection over every face (same face, t to rounding) for rays
    from points inside the wall; distances are ≤ the distance to every
    surface sample and within the sample spacing of the nearest one. Queued
    on 16 slots with lane refilling: the same hits."""
    cup = cup_mesh()
    lb = lane_bvh(build_bvh(cup))
    dt = lb.root_lo.dtype
    s = sample_mesh(jax.random.key(3), cup, 120)
    rng = np.random.default_rng(2)
    p = np.asarray(s.points, np.float64) - rng.uniform(0.05, 1.0, (120, 1)) * np.asarray(s.normals, np.float64)
    d = rng.normal(size=(120, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    on = jnp.ones(120, bool)
    t, f = jax.jit(lambda o, v: closest_hit_lanes(lb, o, v, jnp.inf, on))(jnp.asarray(p.T, dt), jnp.asarray(d.T, dt))
    tris = cup.triangles()
    ref = [_moller_trumbore(p[i], d[i], tris) for i in range(120)]
    t_ref = np.array([r[0] for r in ref])
    f_ref = np.array([r[1] for r in ref])
    same = np.asarray(f) == f_ref
    assert same.mean() > 0.97, same.mean()  # shared edges may pick either neighbour
    np.testing.assert_allclose(np.asarray(t), t_ref, rtol=1e-3, atol=1e-3)
    queued = jax.jit(lambda o, v: closest_hit_lanes(lb, o, v, jnp.inf, on, queue_width=16))
    tq, fq = queued(jnp.asarray(p.T, dt), jnp.asarray(d.T, dt))
    np.testing.assert_array_equal(np.asarray(fq), np.asarray(f))
    np.testing.assert_array_equal(np.asarray(tq), np.asarray(t))

    dense = np.asarray(sample_mesh(jax.random.key(0), cup, 200_000).points, np.float64)
    q = rng.uniform(cup.bounds[0] - 2, cup.bounds[1] + 2, (150, 3))
    dist = np.asarray(jax.jit(lambda x: nearest_distance_lanes(lb, x, jnp.ones(150, bool)))(jnp.asarray(q.T, dt)))
    d_s = np.array([np.min(np.linalg.norm(dense - x, axis=1)) for x in q])
    spacing = np.sqrt(cup.area / dense.shape[0])
    assert np.all(dist <= d_s + 1e-4)
    assert np.all(d_s - dist < 2 * spacing)
