"""The tables' own noise (``scatter.tabulated_profile_noise``) against the
scatter between two independent tables.

Reference: a table rebuilt here with another key (``build_profile_table``,
20 000 photons, g = 0, η = 1) against the shipped 200 000-photon table. If the
predicted relative standard errors ε are right, z = ΔR/√((ε₁R₁)² + (ε₂R₂)²)
over well-filled annuli has rms ≈ 1 (the spread of the two independent Monte
Carlo estimates); with a^k weights (albedo′ 0.9 and 0.999) the effective
photon count differs from the raw count, which the test resolves.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.montecarlo import build_profile_table
from birefjax.scatter import tabulated_profile, tabulated_profile_noise
from birefjax.scatter.tables import load_grid, table_filename


@pytest.mark.slow  # 17-38 s a dtype: CI time (run with -m slow)
def test_noise_matches_scatter_between_independent_tables(tmp_path, key):
    shipped = load_grid().tables[0]
    assert (shipped.g, shipped.eta) == (0.0, 1.0)
    new = build_profile_table(jax.random.fold_in(key, 14), g=0.0, eta=1.0, n_photons=20_000, k_max=shipped.k_max)
    (tmp_path / table_filename(0.0, 1.0)).write_bytes(new.to_bytes())
    rho = shipped.rho_edges
    counts = new.counts.sum(axis=1)
    # well-filled annuli of the small table (≥ 500 exits, not the first such one)
    idx = [i for i in range(2, rho.size - 2) if counts[i] >= 500 and counts[i - 1] >= 500]
    assert len(idx) >= 12
    centres = jnp.asarray([math.sqrt(rho[i] * rho[i + 1]) for i in idx])
    zs, rel = [], []
    for albedo in (0.9, 0.999):
        sa, sp = 1.0 - albedo, albedo  # σt = 1: r in mm = ρ̃ in mfp
        vals, errs = [], []
        for folder in (None, str(tmp_path)):
            vals.append(np.asarray(tabulated_profile(centres, sa, sp, 1.0, g=0.0, folder=folder), np.float64))
            errs.append(np.asarray(tabulated_profile_noise(centres, sa, sp, 1.0, g=0.0, folder=folder), np.float64))
        assert np.all((errs[0] > 0) & (errs[0] < errs[1]))  # 10× the photons: smaller noise
        zs.append((vals[1] - vals[0]) / np.hypot(errs[0] * vals[0], errs[1] * vals[1]))
        rel.append(errs[1])
    z = np.concatenate(zs)
    rms = math.sqrt(np.mean(z**2))
    print(f"rms z = {rms:.3f} over {z.size} annuli")
    assert 0.6 < rms < 1.5, z
    # the a^k weights matter: in the far annuli at albedo′ 0.9 (long paths
    # weighted by 0.9^k) far fewer effective photons than at 0.999
    assert np.max(rel[0] / rel[1]) > 2
