"""scene.plate_prediction against independent integrals (scipy quad, the profile's closed-form total)."""

import math

import numpy as np
from scipy import integrate

from birefjax.medium import Medium
from birefjax.render import exit_law_norm
from birefjax.scatter import profile, profile_total


def test_plate_prediction_matches_quadrature():
    """R = T_in c ∫R_d 2πρ dρ = T_in c R_total (closed form) and, with
    s² = ρ² + d², T = T_in c ∫_d^∞ R_d(s) 2πs ds (scipy quad); T_in by hand."""
    import jax.numpy as jnp

    from birefjax.scene import plate_prediction

    sa, ss, g, n = 0.05, 1.2, 0.3, 1.4
    med = Medium(sa, ss, g, n_o=n)
    d = 2.0
    R, T = plate_prediction(med, d, "dipole")
    sp = ss * (1 - g)
    t_in = 1 - ((n - 1) / (n + 1)) ** 2
    c = float(exit_law_norm(med, jnp.asarray([[0.0, 0.0, 1.0]]), birefringent=False)[0])
    R_ref = t_in * c * float(profile_total("dipole", sa, sp, n))
    f = profile("dipole")
    Rd = lambda s: float(f(jnp.asarray(s), sa, sp, n))
    T_ref = t_in * c * integrate.quad(lambda s: Rd(s) * 2 * math.pi * s, d, np.inf, limit=200)[0]
    assert abs(R / R_ref - 1) < 2e-3, (R, R_ref)
    assert abs(T / T_ref - 1) < 2e-3, (T, T_ref)
    assert 0 < T < R
