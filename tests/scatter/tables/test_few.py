"""The tables' few-interaction supplement (``ProfileTable.with_few_interaction``).

References: repeated synthetic draws of the two runs (numpy multinomials; the
estimator's variance measured, not derived) for the merged noise formula, and
the shipped tables' own two independent baseline runs (the base run and its
supplement, other keys) for the supplement's data.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.montecarlo import default_k_edges, default_rho_edges
from birefjax.scatter.tables import (
    ProfileTable,
    load_grid,
    table_filename,
    tabulated_total_exact,
)
from birefjax.scatter.tables.noise import log_rel2_at

GRID = load_grid()


def _table(counts, *, n, k_max, truncated=0, g=0.0, eta=1.0):
    rho, ks = default_rho_edges(), default_k_edges()
    z = np.zeros((rho.size - 1, ks.size - 1), np.float32)
    return ProfileTable(g=g, eta=eta, rho_edges=rho, k_edges=ks, counts=counts.astype(np.int64),
                        k_offset_mean=z, k_offset_var=z, n_photons=n, truncated=truncated, k_max=k_max)


def _counts(rng, n):
    shape = (default_rho_edges().size - 1, default_k_edges().size - 1)
    p = rng.random(shape) * (np.arange(shape[1]) < 70)
    return np.floor(p / p.sum() * 0.8 * n).astype(np.int64)


def test_supplement_merges_by_column_and_round_trips(tmp_path):
    """Merged counts and per-column photons; the file keeps the supplement;
    bad supplements and inconsistent files are refused (one line, file named)."""
    rng = np.random.default_rng(3)
    base = _table(_counts(rng, 10_000), n=10_000, k_max=8192)
    few_c = _counts(rng, 50_000)
    few_c[:, 15:] = 0
    few = _table(few_c, n=50_000, k_max=16, truncated=1000)
    m = base.with_few_interaction(few)
    assert m.n_few_columns == 15
    assert np.all(m.column_photons[:15] == 60_000) and np.all(m.column_photons[15:] == 10_000)
    np.testing.assert_array_equal(m.merged_counts[:, :15], base.counts[:, :15] + few_c[:, :15])
    np.testing.assert_array_equal(m.merged_counts[:, 15:], base.counts[:, 15:])
    np.testing.assert_array_equal(m.counts, base.counts)  # the base run stays as it was
    p = tmp_path / table_filename(0.0, 1.0)
    p.write_bytes(m.to_bytes())
    back = ProfileTable.load(p)
    assert (back.few_n_photons, back.few_truncated, back.few_k_max) == (50_000, 1000, 16)
    np.testing.assert_array_equal(back.merged_counts, m.merged_counts)
    # a table without a supplement still loads (format of the tables before it)
    p2 = tmp_path / "g0.30_eta1.00.npz"
    p2.write_bytes(_table(base.counts, n=10_000, k_max=8192, g=0.3).to_bytes())
    assert ProfileTable.load(p2).few_counts is None
    # refusals of with_few_interaction
    with pytest.raises(ValueError, match="supplement built for g = 0.3"):
        base.with_few_interaction(_table(few_c, n=50_000, k_max=16, g=0.3))
    with pytest.raises(ValueError, match="exits at k >= its k_max"):
        base.with_few_interaction(_table(_counts(rng, 50_000), n=50_000, k_max=16))
    with pytest.raises(ValueError, match="column of its own"):
        base.with_few_interaction(_table(few_c * 0, n=50_000, k_max=100))
    # inconsistent files
    d = dict(np.load(p))
    d["few_counts"] = d["few_counts"] * 100
    bad = tmp_path / "bad.npz"
    np.savez(bad, **d)
    with pytest.raises(InputError, match="bad.npz.*few_counts do not fit few_n_photons") as e:
        ProfileTable.load(bad)
    assert "\n" not in str(e.value)
    del d["few_k_max"]
    np.savez(bad, **d)
    with pytest.raises(InputError, match="bad.npz.*lacks few_k_max"):
        ProfileTable.load(bad)


def test_supplement_of_a_copy_leaves_totals_unchanged(tmp_path):
    """A supplement that repeats the base run's own k < K_f exits changes no
    exit fraction, so the exact totals (raw bins) stay the same."""
    t = GRID.tables[GRID.eta_values.size * 2 + 4]  # g = 0.5, η = 1.4
    base = ProfileTable(g=t.g, eta=t.eta, rho_edges=t.rho_edges, k_edges=t.k_edges, counts=t.counts,
                        k_offset_mean=t.k_offset_mean, k_offset_var=t.k_offset_var, n_photons=t.n_photons,
                        truncated=t.truncated, k_max=t.k_max)
    c = np.array(t.counts)
    c[:, 63:] = 0
    copy = base.with_few_interaction(ProfileTable(
        g=t.g, eta=t.eta, rho_edges=t.rho_edges, k_edges=t.k_edges, counts=c, k_offset_mean=t.k_offset_mean,
        k_offset_var=t.k_offset_var, n_photons=t.n_photons, truncated=0, k_max=64))
    totals = []
    for sub, tab in (("a", base), ("b", copy)):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / table_filename(t.g, t.eta)).write_bytes(tab.to_bytes())
        alb = jnp.asarray([0.3, 0.9, 0.999])
        totals.append(np.asarray(tabulated_total_exact(alb, t.eta, g=t.g, folder=str(tmp_path / sub), part="multiple")))
    np.testing.assert_allclose(totals[1], totals[0], rtol=1e-5)


@pytest.mark.parametrize("n_s", [0, 6000])
def test_merged_noise_formula_matches_repeated_draws(n_s):
    """The variance of the merged per-annulus estimator (tables.noise's
    _log_rel2_at) against its spread over 2 000 repeated synthetic builds: a
    base run of 1 500 photons and a supplement of ``n_s`` photons stopped at
    K_f = 8, exits drawn from a known (annulus, k) law; a = 0.9. The measured
    relative variance has a ±3 % (1σ) sampling error; allowed 10 % (without
    the supplement's columns the formula is 4.5× off, without its subtracted
    mean terms up to 24 %)."""
    rng = np.random.default_rng(11)
    n_r, n_k, kf, n_b, a = 4, 30, 8, 1500, 0.9
    k = np.arange(1, n_k + 1)
    p = np.outer(rng.random(n_r) + 0.2, k ** -1.5)
    p = 0.6 * p / p.sum()  # 40 % of the photons leave no exit (transmitted / absorbed)
    probs = np.append(p.ravel(), 1 - p.sum())
    few_cols = k < kf
    reps = 2000
    base = rng.multinomial(n_b, probs, size=reps)[:, :-1].reshape(reps, n_r, n_k)
    if n_s:
        ps = np.append((p * few_cols).ravel(), 1 - (p * few_cols).sum())
        sup = rng.multinomial(n_s, ps, size=reps)[:, :-1].reshape(reps, n_r, n_k)
    else:
        sup = np.zeros_like(base)
    n_col = np.where(few_cols, n_b + n_s, n_b).astype(float)
    est = ((base + sup) / n_col * a ** k).sum(-1)  # (reps, n_r)
    measured = est.var(0, ddof=1) / est.mean(0) ** 2
    # the formula at the law itself (log p_k per column; width-1 columns: k_lo = k, no spread)
    z = jnp.zeros((n_r, n_k))
    arrs = (jnp.asarray(np.log(p)), jnp.asarray(k * 1.0), z, z, jnp.asarray(np.log(n_col)),
            jnp.asarray(few_cols & (n_s > 0)), jnp.asarray(float(n_b)), jnp.asarray(float(n_s)))
    pred = np.exp(np.asarray(log_rel2_at(arrs, jnp.asarray(math.log(a)))))
    np.testing.assert_allclose(pred, measured, rtol=0.10)


def test_shipped_supplements_agree_with_their_base_runs():
    """Every shipped table carries a supplement, and its exits agree with the
    table's own base run (two independent baseline walks, other keys) on
    aggregated (ρ̃ decade × k range) bins of k < K_f: |z| < 4.5 each, rms z < 1.5
    over every 9th table."""
    zs = []
    for t in GRID.tables:
        assert t.few_n_photons >= 10 * t.n_photons and t.few_k_max == 64
    rho = GRID.tables[0].rho_edges
    groups_r = [(0.0, 0.1), (0.1, 1.0), (1.0, 10.0), (10.0, np.inf)]
    groups_k = [(0, 1), (1, 3), (3, 10), (10, 63)]
    for t in GRID.tables[::9]:
        for rl, rh in groups_r:
            ir = (rho[:-1] >= rl) & (rho[:-1] < rh)
            for k0, k1 in groups_k:
                c1 = t.counts[ir, k0:k1].sum()
                c2 = t.few_counts[ir, k0:k1].sum()
                p1, p2 = c1 / t.n_photons, c2 / t.few_n_photons
                se = math.sqrt(p1 * (1 - p1) / t.n_photons + p2 * (1 - p2) / t.few_n_photons)
                if c1 >= 20:
                    zs.append((p1 - p2) / se)
                    assert abs(zs[-1]) < 4.5, (t.g, t.eta, rl, k0, c1, c2)
    assert len(zs) >= 40
    assert math.sqrt(np.mean(np.square(zs))) < 1.5
