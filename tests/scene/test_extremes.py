"""birefjax.extremes checks: planted non-finite values and unphysical
fractions are counted where they are; the optic-axis orientations are
what they say (Snell's law for the refracted ray)."""

from typing import NamedTuple

import numpy as np

from birefjax.extremes import (
    axis_vector,
    bad_points,
    count_non_finite,
    incident_direction,
    per_level_max,
    range_violations,
    relative_error_per_point,
)


def test_count_non_finite_counts_planted_values():
    """One NaN, one +inf and one −inf planted in a pytree are 3 non-finite
    entries; integer and bool leaves are ignored."""
    a = np.ones((4, 3))
    a[1, 2] = np.nan
    b = np.array([np.inf, -np.inf, 0.0], np.float32)
    tree = {"a": a, "b": b, "i": np.array([1, 2]), "m": np.array([True])}
    assert count_non_finite(tree) == 3
    assert count_non_finite({"a": np.ones(3)}) == 0


def test_count_non_finite_respects_mask():
    """Entries that may be non-finite by contract (mask False) are skipped."""
    t = np.array([np.inf, 1.0, np.nan])
    assert count_non_finite({"t": t}, {"t": np.array([False, True, True])}) == 1


def test_bad_points_marks_rows():
    """A NaN in row 2 of any leaf marks grid point 2 only."""
    x = np.zeros((4, 2))
    x[2, 1] = np.nan
    y = np.zeros(4)
    out = bad_points({"x": x, "y": y}, 4)
    assert out.tolist() == [False, False, True, False]


def test_relative_error_per_point():
    """|a−b|/|b| per row, max over outputs; the floor stops near-zero
    references from dominating; non-finite entries are ignored."""
    b = np.array([[1.0, 2.0], [4.0, 0.0], [1.0, np.nan]])
    a = np.array([[1.1, 2.0], [4.0, 1e-9], [1.0, 5.0]])
    e = relative_error_per_point({"v": a}, {"v": b}, 3, rel_floor=1e-6)
    np.testing.assert_allclose(e, [0.1, 1e-9 / 4e-6, 0.0], rtol=1e-12)


def test_per_level_max():
    """Max per (axis, level) over the points on that level."""
    labels = [{"g": "0", "r": "1"}, {"g": "0", "r": "2"}, {"g": "1", "r": "1"}]
    out = per_level_max(np.array([0.1, 0.5, 0.2]), labels)
    assert out == {"g": {"0": 0.5, "1": 0.2}, "r": {"1": 0.2, "2": 0.5}}


def test_axis_vectors_are_what_they_say():
    """Optic-axis orientations: 'ray' is the Snell refracted direction,
    'ray_perp' is ⟂ to it, the surface ones are ⟂ the normal."""
    n_o = 1.5
    for th in (0.0, 40.0, 89.99):
        d = incident_direction(th)
        ray = axis_vector("ray", th, n_o)
        # Snell: sin θt = sin θi / n_o, direction in the x–z plane going down.
        np.testing.assert_allclose(ray[0], d[0] / n_o, atol=1e-15)
        assert ray[2] < 0
        assert abs(np.dot(ray, axis_vector("ray_perp", th, n_o))) < 1e-12
        for k in ("in_plane", "perp"):
            assert abs(axis_vector(k, th, n_o)[2]) == 0.0


def test_range_violations_counts_unphysical_fractions():
    """A reflectance of −1 and a transmittance of 1.5 are 2 violations at
    grid points 1 and 2; other fields are not checked."""
    class Split(NamedTuple):
        T: np.ndarray
        R: np.ndarray
        direction: np.ndarray

    s = Split(T=np.array([0.5, 0.2, 1.5]), R=np.array([0.5, -1.0, 0.0]), direction=np.full((3, 3), 7.0))
    n, bad = range_violations({"a": s}, 3)
    assert n == 2
    assert bad.tolist() == [False, True, True]


def test_run_case_counts_ieee_non_finite_values_and_gradients():
    """log x at x = 1, 0, −1 is 0, −inf, nan (IEEE 754): 2 non-finite values;
    d/dx log x = 1/x is 1, +inf, −1: 1 non-finite gradient; float32 and
    float64 agree at the finite point."""
    import jax.numpy as jnp

    from birefjax.extremes import Case, run_case
    from birefjax.timing import Timings

    case = Case("log", "test", lambda p: {"v": jnp.log(p["x"])}, {"x": np.array([1.0, 0.0, -1.0])},
                [{"x": "1"}, {"x": "0"}, {"x": "-1"}], ("x",))
    t = Timings()
    res = run_case(case, ("float32", "float64"), 1e-6, t)
    for dt in ("float32", "float64"):
        assert res[dt]["non_finite_values"] == 2 and res[dt]["non_finite_grads"] == 1, res[dt]
        assert res[dt]["n_bad_points"] == 2
    assert res["non_finite"] == 6
    assert res["f32_vs_f64"]["values_max_rel"] == 0.0
    assert t.values["log.float32.compile_s"] >= 0 and "log.float64.run_s" in t.values
