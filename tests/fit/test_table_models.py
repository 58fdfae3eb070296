"""Fit models "mc_table" / "mc_table_total" (transport-exact Monte Carlo
tables): g and η fixed or free, free ones bounded to the table grid by their
transform, fixed ones checked against it (issue 14: no silent extrapolation;
under jit the tables would clamp a traced value). The start comes from the
tabulated albedo inversion.

References: the shipped table grid (``scatter.load_grid``) for the
domain; noise-free profiles of the tables at a known g for the recovery and
the bound (the truth is known, so the fitted g is checked against it).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.fit import fit_profile, fit_profiles, get_model
from birefjax.scatter import load_grid, tabulated_profile

GRID = load_grid()
G_LO, G_HI = float(GRID.g_values[0]), float(GRID.g_values[-1])
E_LO, E_HI = float(GRID.eta_values[0]), float(GRID.eta_values[-1])
R = np.geomspace(0.2, 10.0, 24)


def test_domain_is_the_table_grid():
    """Both models declare the grid as the domain of g and η; a fixed value or
    user bounds outside it raise one-line InputErrors naming the parameter
    (scalar and per-lane fixed values) before anything is compiled."""
    y = np.exp(-R) / R
    s = 0.01 * y
    for name in ("mc_table", "mc_table_total"):
        assert get_model(name).bounds == {"g": (G_LO, G_HI), "eta": (E_LO, E_HI)}
    with pytest.raises(InputError, match="fixed.g.*outside.*table grid"):
        fit_profile(R, y, s, model="mc_table_total", fixed={"g": G_HI + 0.04, "eta": 1.4})
    with pytest.raises(InputError, match="fixed.eta"):
        fit_profile(R, y, s, model="mc_table", fixed={"g": 0.5, "eta": E_HI + 0.1})
    with pytest.raises(InputError, match="bounds.g"):
        fit_profile(R, y, s, model="mc_table_total", free=("sigma_a", "sigma_s_prime", "g"), fixed={"eta": 1.4},
                    bounds={"g": (0.0, 0.99)})
    with pytest.raises(InputError, match="fixed.g"):
        fit_profiles(R, np.stack([y, y]), None, model="mc_table_total",
                     fixed={"g": np.array([0.5, -0.1]), "eta": 1.4})


@pytest.mark.slow  # 17-38 s a dtype: CI time (run with -m slow)
def test_free_g_recovered_inside_and_bounded_at_the_grid_edge():
    """g free (η fixed): from noise-free table data between grid points
    (g = 0.85) the fit recovers g within 3 standard errors; from data at the
    top of the grid (g = 0.9) started below it, g runs to the edge and stops
    there (the tanh transform cannot leave the grid): g ≤ the grid's top,
    flagged at_bound, success False."""
    sa, sp, eta = 0.02, 1.0, 1.4
    free = ("sigma_a", "sigma_s_prime", "g")
    g_mid = 0.5 * (float(GRID.g_values[-3]) + float(GRID.g_values[-2]))  # 0.85 on the shipped grid
    y = np.asarray(tabulated_profile(jnp.asarray(R), sa, sp, eta, g=g_mid), np.float64)
    res = fit_profile(R, y, 0.005 * y, model="mc_table_total", free=free, fixed={"eta": eta}, init={"g": g_mid - 0.03})
    assert res.success, res
    assert abs(res.params["g"] - g_mid) < 3 * res.stderr["g"] + 1e-4, res
    for k, v in (("sigma_a", sa), ("sigma_s_prime", sp)):
        assert abs(res.params[k] - v) < 3 * res.stderr[k] + 1e-3 * v, res
    y = np.asarray(tabulated_profile(jnp.asarray(R), sa, sp, eta, g=G_HI), np.float64)
    edge = fit_profile(R, y, 0.005 * y, model="mc_table_total", free=free, fixed={"eta": eta}, init={"g": G_HI - 0.03})
    assert edge.params["g"] <= G_HI and edge.params["g"] > G_HI - 0.03
    assert edge.at_bound["g"] and not edge.success, edge
