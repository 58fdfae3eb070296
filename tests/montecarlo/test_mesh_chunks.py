"""Chunked mesh Monte Carlo (montecarlo.mesh_chunks): save/load round trip,
the merge rule, and resuming in a folder."""

import jax
import numpy as np

from birefjax.geometry import box_mesh
from birefjax.medium import Medium
from birefjax.montecarlo import PencilBeam, simulate_mesh
from birefjax.montecarlo.mesh_chunks import (
    load_mesh_result,
    merge_mesh_results,
    run_in_chunks,
    save_mesh_result,
)

CUBE = box_mesh((10.0, 10.0, 10.0), center=(0.0, 0.0, 5.0))
MEDIUM = Medium(sigma_a=0.1, sigma_s=1.0, g=0.0, n_o=1.4)
BEAM = PencilBeam((0.0, 0.0, -1.0), (0.0, 0.0, 1.0))


def _run(key, n):
    return simulate_mesh(key, CUBE, MEDIUM, n_photons=n, source=BEAM, batch=128, streams=1)


def test_round_trip_and_merge(tmp_path):
    a, b = _run(jax.random.key(1), 256), _run(jax.random.key(2), 384)
    save_mesh_result(tmp_path / "a.npz", a)
    a2 = load_mesh_result(tmp_path / "a.npz")
    assert a2.n_photons == a.n_photons and a2.source == a.source and a2.iterations == a.iterations
    for f in ("total_reflectance", "face_exitance", "face_exitance_errors", "profile_values", "leaked", "entry_point"):
        np.testing.assert_array_equal(getattr(a2, f), getattr(a, f))
    m = merge_mesh_results([a, b])
    assert m.n_photons == 640
    np.testing.assert_allclose(m.total_reflectance, (256 * a.total_reflectance + 384 * b.total_reflectance) / 640, rtol=1e-12)
    np.testing.assert_allclose(m.face_exitance_errors,
                               np.hypot(256 * a.face_exitance_errors, 384 * b.face_exitance_errors) / 640, rtol=1e-12)
    np.testing.assert_allclose(m.energy_balance, 1.0, atol=1e-4)


def test_resume_adds_only_missing_chunks(tmp_path):
    key = jax.random.key(0)
    r2, ran, loaded = run_in_chunks(_run, key, 256, 128, tmp_path, "cube", log=lambda m: None)
    assert (ran, loaded, r2.n_photons) == (2, 0, 256)
    r3, ran, loaded = run_in_chunks(_run, key, 300, 128, tmp_path, "cube", log=lambda m: None)
    assert (ran, loaded, r3.n_photons) == (1, 2, 384)
    # the resumed merge equals a merge of the same three chunks run afresh
    fresh = merge_mesh_results([_run(jax.random.fold_in(key, i), 128) for i in range(3)])
    np.testing.assert_array_equal(r3.face_exitance, fresh.face_exitance)
    np.testing.assert_array_equal(r3.total_reflectance_stderr, fresh.total_reflectance_stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"cube-{i:05d}.npz" for i in range(3)]


def test_interrupted_run_resumes_to_the_uninterrupted_result(tmp_path):
    """A run stopped after its second chunk (the process killed: the third
    chunk raises) and started again gives bitwise the result of a run that
    was never stopped."""
    key = jax.random.key(5)
    full, _, _ = run_in_chunks(_run, key, 384, 128, tmp_path / "full", "cube", log=lambda m: None)
    calls = []

    def dies_at_third(k, n):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(n)
        return _run(k, n)

    try:
        run_in_chunks(dies_at_third, key, 384, 128, tmp_path / "cut", "cube", log=lambda m: None)
    except KeyboardInterrupt:
        pass
    else:
        raise AssertionError("the interrupted run did not stop")
    assert sorted(p.name for p in (tmp_path / "cut").iterdir()) == ["cube-00000.npz", "cube-00001.npz"]
    resumed, ran, loaded = run_in_chunks(_run, key, 384, 128, tmp_path / "cut", "cube", log=lambda m: None)
    assert (ran, loaded) == (1, 2)
    for f in ("total_reflectance", "total_reflectance_stderr", "face_exitance", "face_exitance_errors",
              "profile_values", "absorbed", "leaked", "specular"):
        np.testing.assert_array_equal(getattr(resumed, f), getattr(full, f))
