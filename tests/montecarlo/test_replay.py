"""Perturbation Monte Carlo replay of the mesh walk (``montecarlo.replay``).

References: an independent direct walk (``simulate_mesh`` at the new σa, σs
with another key: agreement within the two runs' combined noise, |z| < 3
per face group); the walk's own ``face_exitance`` at σ₀ (a self-consistency
check: the re-weighting factor is exactly 1 there, only the summation order
differs); central finite differences for the gradients. The default tests
share one recorded 4 mm cube (plane-set path, pencil beam, one compile of
the recording walk and one of the plain walk); the re-entry / BVH case is
marked slow (≈ 3 min of compiles).
"""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.geometry import DirectionalLight, Mesh, box_mesh
from birefjax.medium import Medium
from birefjax.montecarlo import PencilBeam, simulate_mesh
from birefjax.montecarlo.replay import (
    ReplayGroupModel,
    ReplayImageModel,
    effective_sample_size,
    load_walk_record,
    merge_walk_records,
    record_mesh_walk,
    replay_face_exitance,
)

CUBE = box_mesh((4.0, 4.0, 4.0), center=(0.0, 0.0, 2.0))  # lit face z = 0
BEAM = PencilBeam((0.3, 0.2, -1.0), (0.0, 0.0, 1.0))
SA0, SS0, G, ETA = 0.1, 1.0, 0.3, 1.4
SA1, SS1 = 0.13, 0.78  # +30 %, −22 %
RUN = dict(source=BEAM, batch=256, chunk_photons=4096, max_planes=32)
CAPACITY = 2 * 4096 + 256  # record=True's buffer at these settings
N0 = 4000
Z_MAX = 3.0


def medium(sa=SA0, ss=SS0, g=G):
    return Medium(sigma_a=sa, sigma_s=ss, g=g, n_o=ETA)


def plane_groups(mesh):
    """Face → index of its plane (the cube's 6 sides)."""
    n = np.round(mesh.face_normals(), 6)
    _, inv = np.unique(n, axis=0, return_inverse=True)
    return inv.reshape(-1)


def group_sums(values, variances, areas, groups):
    """Power per group Σ E_f A_f and its variance Σ V_f A_f²."""
    n = int(groups.max()) + 1
    p = np.bincount(groups, np.asarray(values) * areas, minlength=n)
    v = np.bincount(groups, np.asarray(variances) * areas**2, minlength=n)
    return p, v


@pytest.fixture(scope="module")
def recorded():
    key = jax.random.key(20261225)
    result, rec = record_mesh_walk(key, CUBE, medium(), n_photons=N0, record=CAPACITY, **RUN)
    return key, result, rec


def test_recording_leaves_the_tallies_bitwise_unchanged(recorded):
    key, result, rec = recorded
    plain = simulate_mesh(key, CUBE, medium(), n_photons=N0, **RUN)
    for f in ("face_exitance", "face_exitance_errors", "single_face_exitance", "profile_values", "total_reflectance",
              "absorbed", "specular", "roulette_net", "incident"):
        assert np.array_equal(getattr(plain, f), getattr(result, f)), f
    assert plain.iterations == result.iterations
    assert rec.overflow == 0 and rec.n_records > 0.9 * N0
    assert np.all(rec.path_length > 0) and np.all(rec.k >= 0)


def test_replay_at_sigma0_is_the_walks_face_exitance(recorded):
    """Self-consistency: the factor is exactly 1 at σ₀."""
    _, result, rec = recorded
    E, V = replay_face_exitance(rec, SA0, SS0)
    np.testing.assert_allclose(np.asarray(E), result.face_exitance, rtol=2e-5, atol=0)
    np.testing.assert_allclose(np.sqrt(np.asarray(V)), result.face_exitance_errors, rtol=2e-5, atol=0)
    E1, _ = replay_face_exitance(rec, SA0, SS0, part="single")
    np.testing.assert_allclose(np.asarray(E1), result.single_face_exitance, rtol=2e-5, atol=0)


@pytest.fixture(scope="module")
def fresh():
    """An independent walk at (σa₁, σs₁) (another key, 2·N0 photons)."""
    return simulate_mesh(jax.random.key(7), CUBE, medium(SA1, SS1), n_photons=2 * N0, **RUN)


def test_replay_matches_an_independent_walk(recorded, fresh):
    """Record at (σa₀, σs₀), replay at (σa₁, σs₁) 22–30 % away; a fresh walk
    there with another key agrees per cube side within the combined noise."""
    _, _, rec = recorded
    E, V = replay_face_exitance(rec, SA1, SS1)
    groups, areas = plane_groups(CUBE), CUBE.face_areas()
    p, vp = group_sums(E, V, areas, groups)
    q, vq = group_sums(fresh.face_exitance, fresh.face_exitance_errors**2, areas, groups)
    lit = q > 0
    z = (p[lit] - q[lit]) / np.sqrt(vp[lit] + vq[lit])
    assert np.all(np.abs(z) < Z_MAX), z
    # the replay moved: the σ₁ values differ from σ₀'s by many standard errors
    E0, _ = replay_face_exitance(rec, SA0, SS0)
    p0, _ = group_sums(E0, V, areas, groups)
    assert np.max(np.abs(p0 - q) / np.sqrt(vq + vp)) > 5


def test_gradients_match_finite_differences(recorded):
    _, _, rec = recorded
    dt = np.asarray(rec.weight).dtype
    total = jax.jit(lambda a, s: jnp.sum(replay_face_exitance(rec, a, s)[0] * jnp.asarray(CUBE.face_areas(), dt)))
    ga, gs = jax.grad(total, argnums=(0, 1))(jnp.asarray(SA1, dt), jnp.asarray(SS1, dt))
    assert np.isfinite(float(ga)) and np.isfinite(float(gs))
    for g, args in ((ga, lambda h: (SA1 + h, SS1)), (gs, lambda h: (SA1, SS1 + h))):
        h = 2e-3
        at = lambda h, args=args: total(*(jnp.asarray(v, dt) for v in args(h)))
        fd = (float(at(h)) - float(at(-h))) / (2 * h)
        assert abs(float(g) - fd) < 2e-2 * abs(fd) + 1e-4, (float(g), fd)


def test_effective_sample_size_falls_away_from_sigma0(recorded):
    _, _, rec = recorded
    _, n0 = effective_sample_size(rec, SA0, SS0)
    _, n1 = effective_sample_size(rec, SA1, SS1)
    _, n2 = effective_sample_size(rec, 0.3, 0.4)
    assert float(n0) > float(n1) > float(n2) > 1


def test_nodes_use_the_largest_effective_sample_size(recorded):
    """Two nodes (σs₀ = 1.0 and the same walk's record relabelled as a node
    far away is not valid physics, so record a second small walk at σs = 0.6)."""
    _, _, rec = recorded
    _, rec2 = record_mesh_walk(jax.random.key(11), CUBE, medium(SA0, 0.6), n_photons=N0, record=CAPACITY, **RUN)
    for sa, ss, own in ((SA0, 0.62, rec2), (SA0, 0.98, rec)):
        E, V = replay_face_exitance([rec, rec2], sa, ss)
        Eo, Vo = replay_face_exitance(own, sa, ss)
        assert np.array_equal(np.asarray(E), np.asarray(Eo)) and np.array_equal(np.asarray(V), np.asarray(Vo))
    with pytest.raises(InputError):
        replay_face_exitance([rec, "not a record"], SA0, SS0)


def test_save_load_and_merge(recorded, tmp_path):
    _, _, rec = recorded
    path = rec.save(tmp_path / "walk.npz")
    back = load_walk_record(path)
    for f in ("face", "k", "path_length", "weight", "face_areas"):
        assert np.array_equal(np.asarray(getattr(rec, f)), np.asarray(getattr(back, f))), f
    assert (back.sigma_a0, back.sigma_s0, back.g, back.n_photons, back.scale) == (rec.sigma_a0, rec.sigma_s0, rec.g, rec.n_photons, rec.scale)
    assert "mesh_sha256" in back.provenance
    both = merge_walk_records([rec, back])
    E2, _ = replay_face_exitance(both, SA1, SS1)
    E1, _ = replay_face_exitance(rec, SA1, SS1)
    np.testing.assert_allclose(np.asarray(E2), np.asarray(E1), rtol=1e-5)
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(InputError):
        load_walk_record(tmp_path / "bad.npz")


def test_overflow_is_counted_and_warned(recorded):
    """A chunk launching more photons than the buffer holds (chunk_photons is
    traced: same compiled program) drops rows, counts and warns; tallies are
    still complete."""
    key, _, _ = recorded
    run = dict(RUN, chunk_photons=3 * CAPACITY)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res, rec = record_mesh_walk(key, CUBE, medium(), n_photons=3 * CAPACITY, record=CAPACITY, **run)
    # two lane sets of 1.5 buffers each, in one chunk (+ the drain chunk)
    assert rec.overflow > 0 and rec.n_records >= 2 * CAPACITY
    assert any("not recorded" in str(w.message) for w in caught)
    crossings = float(np.sum(res.face_exitance * res.face_areas))
    assert crossings * res.n_photons > np.sum(rec.weight)  # the tally has the dropped rows


def test_image_model(recorded):
    _, _, rec = recorded
    rng = np.random.default_rng(0)
    face = rng.integers(-1, CUBE.n_faces, size=(6, 5))
    law = rng.uniform(0.1, 0.3, size=(6, 5))
    model = ReplayImageModel.from_truth_view(rec, type("View", (), {"face": face, "law": law})())
    rgb = Medium.from_reduced(jnp.asarray([SA0, SA1, 0.2]), jnp.asarray([SS0, SS1, 0.9]) * (1 - G), G, n_o=ETA)
    img = model.render(rgb)
    assert img.shape == (6, 5, 3)
    for c, (sa, ss) in enumerate(((SA0, SS0), (SA1, SS1), (0.2, 0.9))):
        E, _ = replay_face_exitance(rec, sa, ss)
        want = np.where(face >= 0, law * np.asarray(E)[np.clip(face, 0, None)], 0)
        np.testing.assert_allclose(np.asarray(img[..., c]), want, rtol=1e-5, atol=1e-12)
    assert model.variance(rgb).shape == (6, 5, 3)
    # traceable (jit and forward-mode Jacobian in σa, σs′)
    f = jax.jit(lambda a, s: model.render(Medium.from_reduced(a, s, G, n_o=ETA)))
    J = jax.jacfwd(f, argnums=(0, 1))(jnp.asarray([SA1]), jnp.asarray([SS1 * (1 - G)]))
    assert all(np.all(np.isfinite(np.asarray(j))) for j in J)
    with pytest.raises(InputError, match="g"):
        model.render(medium(g=0.5))
    with pytest.raises(Exception, match="recorded"):
        jax.jit(lambda g: model.render(Medium(SA0, SS0, g, n_o=ETA)))(jnp.asarray(0.5)).block_until_ready()


def test_group_model(recorded):
    """``ReplayGroupModel``: per channel, each group's power Σ_f E_f A_f and
    its variance Σ_f V_f A_f² (numpy sums of ``replay_face_exitance``), as a
    (G, 1, ch) image; groups of another mesh are refused."""
    _, _, rec = recorded
    groups = plane_groups(CUBE)
    model = ReplayGroupModel(rec, groups, 6)
    rgb = Medium.from_reduced(jnp.asarray([SA0, SA1]), jnp.asarray([SS0, SS1]) * (1 - G), G, n_o=ETA)
    P, V = np.asarray(model.render(rgb)), np.asarray(model.variance(rgb))
    assert P.shape == V.shape == (6, 1, 2)
    for c, (sa, ss) in enumerate(((SA0, SS0), (SA1, SS1))):
        E, var = replay_face_exitance(rec, sa, ss)
        p, v = group_sums(E, var, CUBE.face_areas(), groups)
        np.testing.assert_allclose(P[:, 0, c], p, rtol=1e-5)
        np.testing.assert_allclose(V[:, 0, c], v, rtol=1e-5)
    with pytest.raises(InputError, match="groups"):
        ReplayGroupModel(rec, groups[:-1], 6)


def test_fit_image_with_the_replayed_walk(recorded, fresh):
    """``fit_image(forward=ReplayImageModel)``: (1) its own image at (σa₁, σs₁),
    fitted from 40 % off, gives (σa₁, σs₁′) back (the replay is exact for
    its record: a consistency check of the fit through it); (2) the image of
    the independent walk at (σa₁, σs₁) (another key: data noise its own
    standard errors, model noise the replay's variance, added to σ²) covers
    the truth within 4 reported σ, χ²_red of order 1. A "pixel" per face,
    law 1/π."""
    from birefjax.fit import fit_image

    _, _, rec = recorded
    F = CUBE.n_faces
    face = np.arange(F).reshape(F, 1)
    law = np.full((F, 1), 1 / np.pi)
    model = ReplayImageModel(rec, face, law)
    truth = {"sigma_a": SA1, "sigma_s_prime": SS1 * (1 - G)}
    start = {k: 1.4 * v for k, v in truth.items()}
    med = medium()
    own = np.asarray(model.render(medium(SA1, SS1)), np.float64)
    lit = own[..., 0] > 0
    assert lit.sum() >= 6
    r1 = fit_image(med, own, 0.01 * np.where(own > 0, own, 1.0), settings=None, forward=model, init=start, mask=lit,
                   model_variance=False)
    assert r1.success and not r1.model_variance
    for k, v in truth.items():
        assert abs(r1.params[k] / v - 1) < 1e-4, (k, r1.params[k], v)
    data = (law * np.asarray(fresh.face_exitance)[face])[..., None]
    err = (law * np.asarray(fresh.face_exitance_errors)[face])[..., None]
    ok = (data[..., 0] > 0) & (err[..., 0] > 0)
    r2 = fit_image(med, data, np.where(ok[..., None], err, 1.0), settings=None, forward=model, init=start, mask=ok)
    assert r2.success and r2.model_variance
    assert np.all(r2.sigma_images[0][ok] >= err[ok])  # the replay's variance was added
    for k, v in truth.items():
        assert abs(r2.params[k] - v) < 4 * r2.stderr[k], (k, r2.params[k], v, r2.stderr[k])
        assert r2.stderr[k] < 0.2 * v
    assert 0.2 < r2.reduced_chi2 < 3.0, r2.reduced_chi2


@pytest.mark.slow
def test_replay_through_reentry_on_the_bvh_path():
    """Two stacked unit cubes lit from +z: the lower cube receives light only
    by re-entry (BVH path, ball-rim flights). Replayed at σ₁ the power on each
    cube agrees with a fresh walk (k and L accumulate over re-entries)."""
    a = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 2.0))
    b = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0))
    two = Mesh(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + a.n_vertices]))
    run = dict(source=DirectionalLight((0.0, 0.0, 1.0), 1.0), batch=512)
    key = jax.random.key(3)
    res, rec = record_mesh_walk(key, two, Medium(0.5, 2.0, 0.0, n_o=ETA), n_photons=8000, **run)
    plain = simulate_mesh(key, two, Medium(0.5, 2.0, 0.0, n_o=ETA), n_photons=8000, **run)
    assert np.array_equal(plain.face_exitance, res.face_exitance)
    fresh = simulate_mesh(jax.random.key(4), two, Medium(0.65, 1.6, 0.0, n_o=ETA), n_photons=16000, **run)
    E, V = replay_face_exitance(rec, 0.65, 1.6)
    groups = np.repeat([0, 1], a.n_faces)
    areas = two.face_areas()
    p, vp = group_sums(E, V, areas, groups)
    q, vq = group_sums(fresh.face_exitance, fresh.face_exitance_errors**2, areas, groups)
    z = (p - q) / np.sqrt(vp + vq)
    assert np.all(np.abs(z) < Z_MAX), z
    assert q[1] > 0 and math.isfinite(float(p[1]))
