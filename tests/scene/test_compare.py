"""birefjax.scene comparisons (pure numpy): relative errors, centroids,
block means, Pareto front, greedy minimal model.

The references are hand-made inputs whose answers are known by
construction (a dominated point must not be on the Pareto front; the
centroid of one bright pixel is its centre).
"""

import math

import numpy as np
import pytest

from birefjax.scene import (
    block_mean,
    centroid,
    cheapest_within,
    greedy_minimal_model,
    pareto_front,
    predicted_separation,
    recommendations,
    rel_l2,
    rel_max,
    surface_offset,
    term_report,
)


def test_pareto_front_selection():
    """Hand-made (cost, error) cloud: (1, .5), (2, .2), (4, .05) are not
    dominated; (3, .3) is dominated by (2, .2); (2, .2) duplicated by a
    worse (2, .25); a NaN point is never on the front."""
    cost = [4.0, 1.0, 3.0, 2.0, 2.0, np.nan, 5.0]
    err = [0.05, 0.5, 0.3, 0.2, 0.25, 0.01, 0.05]
    front = pareto_front(cost, err)
    assert front == [1, 3, 0]


def test_cheapest_within():
    """The cheapest point meeting the target, or None."""
    cost = [4.0, 1.0, 2.0]
    err = [0.01, 0.3, 0.04]
    assert cheapest_within(cost, err, 0.05) == 2
    assert cheapest_within(cost, err, 0.5) == 1
    assert cheapest_within(cost, err, 0.001) is None


def test_rel_metrics():
    """rel L2 = ‖a−b‖/‖b‖, rel max = max|a−b|/max|b|, with a pixel mask
    broadcast over channels."""
    ref = np.array([[3.0, 4.0], [0.0, 100.0]])
    a = ref + np.array([[0.0, 1.0], [0.0, 0.0]])
    mask = np.array([[True, True], [False, False]])
    assert rel_l2(a, ref, mask) == pytest.approx(1 / 5)
    assert rel_max(a, ref, mask) == pytest.approx(1 / 4)
    img = np.stack([ref, ref], -1)
    assert rel_l2(img + 1e-3, img, mask) == pytest.approx(math.sqrt(4 * 1e-6) / math.sqrt(2 * 25))
    assert rel_l2(np.zeros(3), np.zeros(3)) == 0.0


def test_greedy_minimal_model():
    """Additive fake errors per dropped term: with tol 0.03 the two cheapest
    (a: .01, b: .015) are dropped, c (.2) is kept."""
    cost = {"a": 0.01, "b": 0.015, "c": 0.2}
    dropped = greedy_minimal_model(["c", "b", "a"], lambda d: sum(cost[t] for t in d), 0.03)
    assert dropped == ["a", "b"]


def test_surface_offset():
    """A 45° ray reaches depth 1 mm at x = 1 mm."""
    r = np.array([math.sqrt(0.5), 0.0, -math.sqrt(0.5)])
    assert surface_offset(r, 1.0) == pytest.approx((1.0, 0.0))


def test_term_report_with_fake_evaluate():
    """term_report: a fake scene whose terms add known
    maps; the negligible flags and the minimal model follow by hand."""
    parts = {"single_o": 0.5 * np.ones(4), "single_e": 1e-4 * np.ones(4), "multiple": 10.0 * np.ones(4)}
    total = sum(parts.values())

    def evaluate(dropped):
        m = sum(v for k, v in parts.items() if k not in dropped)
        return m, {"compile_s": 0.0, "run_s": 1.0 - 0.1 * len(dropped)}

    rep = term_report({"total": total, "cost": {"compile_s": 0.0, "run_s": 1.0}}, evaluate, tuple(parts), 0.01)
    assert [t for t, d in rep["drop_one"].items() if d["negligible"]] == ["single_e"]
    assert rep["minimal"]["dropped"] == ["single_e"]
    assert rep["minimal"]["speedup_run"] == pytest.approx(1 / 0.9)


def test_centroid_and_separation():
    """The centroid of a single bright pixel is its centre;
    the calibrated separation of identical rays is 0 and scales with the
    o-centroid path length."""
    xs = np.array([-1.0, 0.0, 1.0])
    img = np.zeros((3, 3))
    img[2, 0] = 5.0  # y = 1, x = -1
    assert centroid(img, xs, xs) == pytest.approx((-1.0, 1.0))
    assert all(math.isnan(v) for v in centroid(np.zeros((3, 3)), xs, xs))
    ro = np.array([0.6, 0.0, -0.8])
    re = np.array([0.7, 0.0, -math.sqrt(1 - 0.49)])
    p = predicted_separation(ro, ro, 2.0, (1.2, 0.0))
    assert p["calibrated"] == pytest.approx((0.0, 0.0))
    p = predicted_separation(ro, re, 2.0, (1.2, 0.0))
    assert p["calibrated"][0] == pytest.approx((1.2 / 0.6) * 0.1)
    assert p["mfp"][0] == pytest.approx(0.1 / 2.0)


def test_block_mean_and_recommendations():
    """2×2 block averages; the recommendation picks the
    cheapest variant under each target."""
    a = np.arange(16.0).reshape(4, 4)
    np.testing.assert_allclose(block_mean(a, 2), [[2.5, 4.5], [10.5, 12.5]])
    rows = [{"variant": "slow", "run_s": 2.0, "rel_l2_total": 0.005},
            {"variant": "mid", "run_s": 1.0, "rel_l2_total": 0.04},
            {"variant": "fast", "run_s": 0.1, "rel_l2_total": 0.3}]
    rec = recommendations(rows, (0.01, 0.05, 0.2, 0.5))
    assert [None if v is None else v["variant"] for v in rec.values()] == ["slow", "mid", "mid", "fast"]


# ------------------------------------------------------------------ Monte Carlo vs model per radial bin
def test_annulus_means_against_scipy():
    """Area means of e^{−r}/(1 + r) over an inner disc and two annuli
    against scipy quad of ∫ f 2πr dr / π(r₁² − r₀²)."""
    from scipy import integrate

    from birefjax.scene import annulus_means

    f = lambda r: np.exp(-r) / (1 + r)
    edges = np.array([0.0, 0.5, 1.3, 4.0])
    got = annulus_means(f, edges)
    ref = [integrate.quad(lambda r: f(r) * 2 * math.pi * r, a, b)[0] / (math.pi * (b * b - a * a)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    np.testing.assert_allclose(got, ref, rtol=1e-7)


def test_z_chi2_and_agreement_hand_worked():
    """model (1.0625, 2, 2.75) vs ref (1, 2, 3) ± (1/16, 1/8, 1/8): z = (1, 0, −2),
    χ²/bin = 5/3; with rel_tol 5 % and z_tol 1.5 the first two pass
    (1/16 ≤ max(0.05, 3/32), 0), the third fails (1/4 > max(0.15, 3/16));
    resolved = the first two."""
    from birefjax.scene import chi2_per_bin, profile_agreement, z_scores

    m, r, e = np.array([1.0625, 2.0, 2.75]), np.array([1.0, 2.0, 3.0]), np.array([0.0625, 0.125, 0.125])
    np.testing.assert_array_equal(z_scores(m, r, e), [1.0, 0.0, -2.0])
    assert chi2_per_bin(m, r, e) == pytest.approx(5 / 3)
    assert math.isnan(chi2_per_bin(m, r, np.zeros(3)))
    a = profile_agreement(m, r, e, resolved=[True, True, False], rel_tol=0.05, z_tol=1.5)
    assert a["passed"] == [True, True, False] and a["n_passed"] == 2 and a["n_bins"] == 3
    assert a["max_abs_z"] == 2.0 and a["max_abs_rel_err"] == pytest.approx(0.25 / 3)
    assert a["resolved_max_abs_rel_err"] == 0.0625
    assert a["resolved_rms_z"] == pytest.approx(math.sqrt(0.5))
    assert a["resolved_rms_rel_err"] == pytest.approx(0.0625 / math.sqrt(2))
    assert profile_agreement(m, r, e, resolved=[False] * 3, rel_tol=0.05, z_tol=1.5)["resolved_rms_z"] is None
