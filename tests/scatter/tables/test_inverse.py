"""Tabulated albedo inversion (``scatter.albedo_from_total_tabulated``).

References: the forward ``tabulated_total`` (round trip); iadpython
adding-doubling (S. Prahl; test-only, an independent transport solution) for
the half-space total of a known albedo′, inverted back; central finite
differences of ``tabulated_total`` for the implicit-function gradients.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.scatter import albedo_from_total_tabulated, tabulated_total
from birefjax.scatter.tables import load_grid

from .test_tables import iad_halfspace_total

GRID = load_grid()
G_TOP = float(GRID.g_values[-1])
F64 = jnp.zeros(()).dtype == jnp.float64


@pytest.mark.parametrize("g,eta", [(0.0, 1.0), (0.5, 1.4), (0.85, 1.33), (G_TOP, 1.8)])
def test_round_trip(g, eta):
    """tabulated_total(albedo_from_total_tabulated(T)) = T and back, albedo′ 0 … 0.999
    (between grid points too), to the dtype's precision in 1 − α′."""
    alb = jnp.asarray([0.0, 0.1, 0.5, 0.9, 0.99, 0.999])
    tot = tabulated_total(alb, eta, g=g)
    back = albedo_from_total_tabulated(tot, eta, g=g)
    tol = 1e-9 if F64 else 2e-5
    np.testing.assert_allclose(np.asarray(1 - back[1:]), np.asarray(1 - alb[1:]), rtol=50 * tol)
    assert abs(float(back[0])) < 1e-3  # R_d → 0: α′ → 0 (the 1e-30 floor of the table sums)
    np.testing.assert_allclose(np.asarray(tabulated_total(back, eta, g=g)), np.asarray(tot), rtol=10 * tol, atol=1e-12)


@pytest.mark.parametrize("albedo_prime,eta", [(0.3, 1.0), (0.9, 1.4), (0.99, 1.4)])
def test_inverts_adding_doubling_total(albedo_prime, eta):
    """The albedo′ whose tabulated total equals the adding-doubling total of a
    known albedo′ is that albedo′, within the tables' R_d tolerance (3 table
    standard errors + 0.3 %, as test_total_against_adding_doubling) divided
    by the slope dR_d/dα′ (finite differences)."""
    for g in (0.0, G_TOP):
        ref = iad_halfspace_total(albedo_prime, g, eta)
        got = float(albedo_from_total_tabulated(ref, eta, g=g))
        h = 1e-3 * (1 - albedo_prime)
        slope = float(tabulated_total(albedo_prime + h, eta, g=g) - tabulated_total(albedo_prime - h, eta, g=g)) / (2 * h)
        se = 1.0 / math.sqrt(GRID.tables[0].n_photons)
        tol = (3 * 0.5 * se + 3e-3 * ref) / slope
        assert abs(got - albedo_prime) < tol, (g, got, albedo_prime, tol)


def test_implicit_gradients_and_extremes():
    """dα′/dT = 1/(∂R_d/∂α′) and dα′/dη = −(∂R_d/∂η)/(∂R_d/∂α′) against central
    differences of tabulated_total; finite gradients at T = 0 and above the
    largest total (clipped); jit and vmap."""
    g, eta = 0.6, 1.45
    for a in (0.5, 0.95):
        t = tabulated_total(a, eta, g=g)
        h = 1e-3 if F64 else 1e-2
        d_a = float(tabulated_total(a + h * (1 - a), eta, g=g) - tabulated_total(a - h * (1 - a), eta, g=g)) / (2 * h * (1 - a))
        d_e = float(tabulated_total(a, eta + 1e-2, g=g) - tabulated_total(a, eta - 1e-2, g=g)) / 2e-2
        gt, ge = jax.grad(lambda t, e: albedo_from_total_tabulated(t, e, g=g), argnums=(0, 1))(t, jnp.asarray(eta, t.dtype))
        assert float(gt) == pytest.approx(1 / d_a, rel=2e-2)
        assert float(ge) == pytest.approx(-d_e / d_a, rel=5e-2, abs=1e-4)
    f = jax.jit(jax.vmap(jax.grad(lambda t: albedo_from_total_tabulated(t, 1.3, g=0.0))))
    edges = jnp.asarray([0.0, 1e-6, 0.5, 0.99, 1.0])
    gr = np.asarray(f(edges))
    assert np.all(np.isfinite(gr))
    assert gr[-1] == 0.0  # above the largest tabulated total: clipped
    vals = np.asarray(albedo_from_total_tabulated(edges, 1.3, g=0.0))
    assert np.all(np.isfinite(vals)) and np.all(np.diff(vals) >= 0) and vals[-1] < 1
