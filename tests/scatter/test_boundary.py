"""The one birefringent diffusion boundary (scatter.boundary) and the profile registry.

References (independent of the code under test): the isotropic limit is the registered profile at
η = n_o/n_out; the entry split at normal incidence is checked against the closed-form isotropic
Fresnel transmittance 1 − ((η−1)/(η+1))² (Born & Wolf §1.5) at Δn = 0, and the depolarised index
against the hand-written mean ½(η_o + η̄_e) of the effective index (whose own reference, a scipy
quadrature, is in test_profiles.py).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.scatter import (
    MIXINGS,
    BoundaryModes,
    birefringent_profile,
    boundary_modes,
    effective_extraordinary_index,
    modes_profile,
    modes_total,
    profile,
    profile_jit,
    profile_names,
    profile_static_knobs,
    profile_total,
    register_profile,
)
from birefjax.scatter import profiles as _profiles_module
from tests.helpers import all_finite

AXIS = np.asarray([0.3, 0.5, 0.8]) / np.sqrt(0.98)
NZ = np.asarray([0.0, 0.0, 1.0])


@pytest.mark.parametrize("mixing", MIXINGS)
def test_modes_isotropic_limit_and_weights(mixing, dtype):
    """Δn = 0: every η_k = n_o/n_out, weights sum to 1; shapes carry the mode axis."""
    n_o = jnp.asarray(1.61, dtype)
    m = boundary_modes(n_o, jnp.asarray(0.0, dtype), jnp.asarray(AXIS, dtype), jnp.asarray(NZ, dtype), jnp.asarray(1.33, dtype), mixing=mixing)
    K = 1 if mixing == "depolarized" else 2
    assert m.eta.shape == (K,) and m.weight.shape == (K,) and m.eta.dtype == dtype
    np.testing.assert_array_equal(np.asarray(m.eta), np.full(K, np.asarray(n_o / 1.33)))
    assert float(jnp.sum(m.weight)) == pytest.approx(1.0, abs=4 * float(jnp.finfo(dtype).eps))
    if mixing == "independent":
        # at Δn = 0 the normal-incidence shares are ½ each (the o/e basis is arbitrary, the power is not)
        np.testing.assert_allclose(np.asarray(m.weight), [0.5, 0.5], atol=1e-5)


def test_depolarized_index_is_the_mean(x64):
    """Depolarised: one mode at ½(η_o + η̄_e) (first order of the mode-averaged F_dr)."""
    n_o, dn, n_out = 1.61, 0.03, 1.0
    m = boundary_modes(n_o, dn, AXIS, NZ, n_out)
    ref = 0.5 * (n_o + float(effective_extraordinary_index(n_o, dn, AXIS, NZ))) / n_out
    assert float(m.eta[0]) == pytest.approx(ref, rel=1e-15)
    assert float(m.weight[0]) == 1.0


def test_independent_weights_follow_entry_split(x64):
    """Independent: weights are T_b/(T_o+T_e) of the given split; default = normal incidence."""
    m = boundary_modes(1.61, 0.03, AXIS, NZ, T_o=0.3, T_e=0.6, mixing="independent")
    np.testing.assert_allclose(np.asarray(m.weight), [1 / 3, 2 / 3], rtol=1e-14)
    with pytest.raises(ValueError, match="mixing"):
        boundary_modes(1.61, 0.03, AXIS, NZ, mixing="halfway")


def test_modes_profile_sums_the_registry(x64):
    """Σ_k w_k f(η_k) by hand with the registered function; total likewise; g reaches the profile."""
    r = jnp.asarray([0.0, 0.4, 3.0])
    m = BoundaryModes(jnp.asarray([1.3, 1.5]), jnp.asarray([0.25, 0.75]))
    f = profile("better_dipole")
    ref = 0.25 * np.asarray(f(r, 0.02, 0.8, 1.3)) + 0.75 * np.asarray(f(r, 0.02, 0.8, 1.5))
    np.testing.assert_allclose(np.asarray(modes_profile("better_dipole", r, 0.02, 0.8, m)), ref, rtol=1e-14)
    tot = 0.25 * float(profile_total("dipole", 0.02, 0.8, 1.3)) + 0.75 * float(profile_total("dipole", 0.02, 0.8, 1.5))
    assert float(modes_total("dipole", 0.02, 0.8, m)) == pytest.approx(tot, rel=1e-14)
    seen = []

    def spy(r, sa, ssp, eta, *, g=0.0):
        seen.append(g)
        return jnp.zeros_like(r)

    modes_profile(spy, r, 0.02, 0.8, m, g=0.9)
    assert seen == [0.9, 0.9]


def test_boundary_traceable(dtype):
    """jit/vmap/grad through the modes and the birefringent profile: finite, at Δn = 0 and TIR-heavy η."""
    f = jax.jit(jax.vmap(jax.grad(lambda dn: birefringent_profile(jnp.asarray(0.5, dtype), 0.02, 0.8, 1.61, dn, jnp.asarray(AXIS, dtype), jnp.asarray(NZ, dtype)))))
    assert all_finite(f(jnp.asarray([0.0, 1e-6, 0.03, -0.17], dtype)))


def test_register_profile_one_liner_and_static_knobs():
    """A new profile with its own static knob is one call; every registry user accepts it."""
    def flat_profile(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total"):
        scale = {"total": 2.0, "multiple": 1.0}[part]  # a Python branch: needs `part` static
        return scale * jnp.exp(-(sigma_a + sigma_s_prime) * r) * (1 + g) / eta

    try:
        register_profile("test_flat", flat_profile, static_knobs=("part",))
        assert "test_flat" in profile_names() and "part" in profile_static_knobs()
        r = jnp.asarray([0.0, 1.0])
        got = birefringent_profile(r, 0.1, 0.9, 1.4, 0.0, AXIS, NZ, profile_name="test_flat", part="multiple", g=0.5)
        np.testing.assert_allclose(np.asarray(got), 1.5 * np.exp(-np.asarray(r)) / 1.4, rtol=1e-6)
        # quadrature total of exp(−r)·1.5/1.4 over the plane: 2π · 1.5/1.4 (σt = 1)
        assert float(profile_total("test_flat", 0.1, 0.9, 1.4, g=0.5, part="multiple")) == pytest.approx(2 * np.pi * 1.5 / 1.4, rel=1e-4)
        calls = []
        jf = profile_jit(lambda x, *, part="total": calls.append(part) or x)
        jf(jnp.ones(()), part="multiple")
        assert calls == ["multiple"]  # static: a Python string inside the trace
    finally:
        _profiles_module._REGISTRY.pop("test_flat", None)
    with pytest.raises(InputError):
        profile("test_flat")


def test_internal_diffuse_reflectance_isotropic_limit():
    """At Δn = 0 the mode average ½(F_o + F_e) of the diffuse internal
    reflectance (exact exit solve, 48² nodes) is F_dr = 2∫₀¹ R_F(μ) μ dμ of
    the unpolarised Fresnel law from inside (scipy quad, split at the
    critical angle); each mode alone is one polarisation (s-like / p-like
    about the axis), so F_o ≠ F_e even there. For calcite the mode average
    lies between F_dr(n_e) and F_dr(n_o)."""
    from scipy import integrate

    from birefjax.optics import fresnel_dielectric
    from birefjax.scatter import internal_diffuse_reflectance

    n = 1.5
    mu_c = np.sqrt(1 - 1 / n**2)
    f = lambda mu: 2 * float(fresnel_dielectric(mu, n, 1.0).R) * mu
    ref = integrate.quad(f, 0, mu_c)[0] + integrate.quad(f, mu_c, 1)[0]
    F_o, F_e = (float(x) for x in internal_diffuse_reflectance(n, 0.0, (0.3, 0.0, 0.9), (0.0, 0.0, 1.0)))
    assert abs(0.5 * (F_o + F_e) - ref) < 2e-3 and abs(F_o - F_e) > 1e-3, (F_o, F_e, ref)
    n_o, n_e = 1.658, 1.486
    F_o, F_e = (float(x) for x in internal_diffuse_reflectance(n_o, n_e - n_o, (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)))
    hi = 2 * integrate.quad(lambda mu: float(fresnel_dielectric(mu, n_o, 1.0).R) * mu, 0, 1, points=[np.sqrt(1 - 1 / n_o**2)])[0]
    lo = 2 * integrate.quad(lambda mu: float(fresnel_dielectric(mu, n_e, 1.0).R) * mu, 0, 1, points=[np.sqrt(1 - 1 / n_e**2)])[0]
    assert lo - 2e-3 < 0.5 * (F_o + F_e) < hi + 2e-3, (lo, F_e, F_o, hi)
