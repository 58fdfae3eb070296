"""Better dipole, photon beam diffusion, the registry, the BSSRDF and the birefringent model.

References (independent of the library):
- Better dipole: d'Eon 2012 formula (as in bssrdf.md §1.3) evaluated by hand in
  numpy with Fresnel moments from scipy.integrate.quad; plane integrals by quad.
- PBD single scattering: the exact once-scattered reflectance of a normal beam,
  R₁ = ∫₀¹ 2π α p(−μ) T(μ) μ/(1+μ) dμ (semi-infinite, no re-reflection;
  bssrdf.md §1.2), by scipy quad.
- Effective e-index for axis ∥ normal: n̄ = 2∫₀¹ n(θ=acos μ) μ dμ by quad
  (index ellipsoid, Born & Wolf §15.3).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from birefjax.errors import InputError
from birefjax.scatter import (
    PROFILE_NAMES,
    better_dipole_profile,
    better_dipole_total,
    birefringent_profile,
    birefringent_total,
    bssrdf,
    bssrdf_birefringent,
    bssrdf_dipole,
    dipole_profile,
    effective_extraordinary_index,
    pbd_ms_profile,
    pbd_profile,
    pbd_single_profile,
    profile,
    profile_total,
)
from tests.helpers import all_finite, check_grad
from tests.scatter.test_dipole import _fr_internal_np, _moment_np


def _better_np(r, sa, ssp, eta):
    c1, c2 = _moment_np(eta, 1), _moment_np(eta, 2)
    A = (1 + 3 * c2) / (1 - 2 * c1)
    cphi, ce = 0.25 * (1 - 2 * c1), 0.5 * (1 - 3 * c2)
    st = sa + ssp
    alpha = ssp / st
    D = (2 * sa + ssp) / (3 * st * st)
    s_tr = np.sqrt(sa / D)
    zr = 1 / st
    zv = -zr - 4 * A * D
    dr, dv = np.sqrt(r * r + zr * zr), np.sqrt(r * r + zv * zv)
    term = lambda z, d: (ce * z * (1 + s_tr * d) / d**2 + cphi / D) * np.exp(-s_tr * d) / d
    return alpha**2 / (4 * np.pi) * (term(zr, dr) - term(zv, dv))


@pytest.mark.parametrize("params", [(0.032, 0.74, 1.3), (0.001, 1.0, 1.5), (0.5, 1.0, 1.3)])
def test_better_dipole_hand_and_total(params, x64):
    """Hand formula (numpy) and closed-form total == scipy plane integral."""
    sa, ssp, eta = params
    r = np.array([0.0, 0.2, 1.0, 5.0])
    np.testing.assert_allclose(np.asarray(better_dipole_profile(jnp.asarray(r), sa, ssp, eta)), _better_np(r, sa, ssp, eta), rtol=1e-10)
    f = jax.jit(better_dipole_profile)
    q = integrate.quad(lambda x: 2 * np.pi * x * float(f(x, sa, ssp, eta)), 0, np.inf, limit=400, epsabs=1e-12)[0]
    np.testing.assert_allclose(float(better_dipole_total(ssp / (sa + ssp), eta)), q, rtol=1e-8)
    assert abs(float(better_dipole_total(1.0, eta)) - 1.0) < 1e-12  # C_E + 2 A Cφ = 1


_SS = jax.jit(lambda r, sa, ss, g, eta: pbd_single_profile(r, sa, ss, g, eta, n_samples=400))


@pytest.mark.parametrize("alpha,g,eta", [(0.99, 0.0, 1.4), (0.99, 0.9, 1.4), (0.5, -0.3, 1.3)])
def test_pbd_single_vs_exact_once_scattered(alpha, g, eta, x64):
    """∫2πr R_ss dr equals the exact once-scattered reflectance R₁ (scipy) within 2e-3."""

    def integrand(mu):
        p = (1 - g * g) / (4 * np.pi * (1 + g * g + 2 * g * mu) ** 1.5)  # p(−μ)
        return 2 * np.pi * alpha * p * (1 - _fr_internal_np(mu, eta)) * mu / (1 + mu)

    R1 = integrate.quad(integrand, 0, 1, limit=200)[0]
    q = integrate.quad(lambda r: 2 * np.pi * r * float(_SS(r, 1 - alpha, alpha, g, eta)), 0, np.inf, limit=400)[0]
    assert abs(q - R1) < 2e-3 * R1, (q, R1)


def test_pbd_ms_total_and_convergence(x64):
    """profile_total('pbd') == scipy plane integral; the quadrature converges in n_samples."""
    sa, ssp, eta = 0.02, 1.0, 1.3
    f = jax.jit(pbd_ms_profile)
    q = integrate.quad(lambda x: 2 * np.pi * x * float(f(x, sa, ssp, eta)), 0, np.inf, limit=400, epsabs=1e-12)[0]
    np.testing.assert_allclose(float(profile_total("pbd", sa, ssp, eta)), q, rtol=1e-4)
    r = jnp.asarray([0.1, 1.0, 4.0])
    a = np.asarray(pbd_ms_profile(r, sa, ssp, eta, n_samples=100))
    b = np.asarray(pbd_ms_profile(r, sa, ssp, eta, n_samples=800))
    assert np.max(np.abs(a / b - 1)) < 1e-2
    full = pbd_profile(r, sa, ssp / 0.5, 0.5, eta)
    np.testing.assert_allclose(np.asarray(full), a + np.asarray(pbd_single_profile(r, sa, ssp / 0.5, 0.5, eta)), rtol=1e-12)


def test_registry_and_properties():
    """Registry names, unknown name error, positivity and monotone decay of each profile."""
    assert set(PROFILE_NAMES) == {"dipole", "better_dipole", "pbd", "mc_table"}
    rr = jnp.asarray([0.3, 2.0])
    # the registry adapter calls the classical dipole (Jensen 2001) and ignores g (diffusion sees g only via σs′)
    np.testing.assert_array_equal(np.asarray(profile("dipole")(rr, 0.032, 0.74, 1.3, g=0.7)), np.asarray(dipole_profile(rr, 0.032, 0.74, 1.3)))
    with pytest.raises(InputError):
        profile("quantized")
    r = jnp.asarray(np.geomspace(1e-3, 50, 60), jnp.float32)
    for name in PROFILE_NAMES:
        R = np.asarray(jax.jit(profile(name))(r, 0.032, 0.74, 1.3))
        # the Monte Carlo table is non-increasing within its bins' noise (≥ 400 exits a bin: 5 %)
        up = 0.05 if name == "mc_table" else 0.0
        assert np.all(R > 0) and np.all(np.diff(np.log(R)) <= up), name
        T = float(profile_total(name, 0.032, 0.74, 1.3))
        assert 0 < T <= 1


def test_bssrdf_reciprocity_and_value(x64):
    """S_d(i→o) == S_d(o→i); value = (1/π) F_t R F_t with numpy Fresnel (Born & Wolf)."""
    xi, xo = jnp.asarray([0.0, 0.0, 0.0]), jnp.asarray([1.2, -0.4, 0.0])
    n = jnp.asarray([0.0, 0.0, 1.0])
    wi = jnp.asarray([0.6, 0.0, 0.8])
    wo = jnp.asarray([0.0, 0.28, 0.96])
    p = (0.032, 0.74, 1.3)
    a = float(bssrdf_dipole(xi, wi, n, xo, wo, n, *p))
    b = float(bssrdf_dipole(xo, wo, n, xi, wi, n, *p))
    assert a == pytest.approx(b, rel=1e-14)

    def ft(c, eta=1.3):
        ct = np.sqrt(1 - (1 - c * c) / eta**2)
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
        return 1 - 0.5 * (rs * rs + rp * rp)

    R = float(dipole_profile(np.linalg.norm(np.asarray(xi - xo)), *p))
    np.testing.assert_allclose(a, ft(0.8) * R * ft(0.96) / np.pi, rtol=1e-12)
    for name in PROFILE_NAMES:
        assert float(bssrdf(xi, wi, n, xo, wo, n, *p, profile_name=name)) > 0


def test_effective_index_axis_normal(x64):
    """Axis ∥ normal: n̄_e = 2∫₀¹ n(acos μ) μ dμ (scipy); in [n_o, n_e]; n_o exactly at Δn = 0."""
    n_o, dn = 1.61, 0.03
    n_e = n_o + dn
    nth = lambda mu: n_o * n_e / np.sqrt(n_e**2 * mu**2 + n_o**2 * (1 - mu**2))
    ref = 2 * integrate.quad(lambda mu: nth(mu) * mu, 0, 1)[0]
    got = float(effective_extraordinary_index(n_o, dn, jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray([0.0, 0.0, -1.0]), n_mu=24))
    np.testing.assert_allclose(got, ref, rtol=1e-12)
    for c in ([1.0, 0, 0], [0.3, 0.5, 0.8]):
        v = float(effective_extraordinary_index(n_o, dn, jnp.asarray(c), jnp.asarray([0.0, 0.0, 1.0])))
        assert n_o < v < n_e
        assert float(effective_extraordinary_index(n_o, 0.0, jnp.asarray(c), jnp.asarray([0.0, 0.0, 1.0]))) == n_o


@pytest.mark.parametrize("mixing", ["depolarized", pytest.param("independent", marks=pytest.mark.slow)])
def test_birefringent_reduces_and_is_continuous(mixing, x64):
    """Δn = 0 equals the isotropic profile (every registered one); continuous as Δn → 0; grads vs FD."""
    r = jnp.asarray([0.0, 0.5, 3.0])
    c, n = jnp.asarray([0.3, 0.5, 0.8]), jnp.asarray([0.0, 0.0, 1.0])
    for name in PROFILE_NAMES:
        iso = np.asarray(profile(name)(r, 0.014, 0.7, 1.61))
        got = np.asarray(birefringent_profile(r, 0.014, 0.7, 1.61, 0.0, c, n, mixing=mixing, profile_name=name))
        np.testing.assert_allclose(got, iso, rtol=1e-12)
    f = jax.jit(lambda dn: birefringent_total(0.014, 0.7, 1.61, dn, c, n, mixing=mixing))
    t0, t1, t2 = float(f(0.0)), float(f(1e-6)), float(f(0.03))
    assert abs(t1 - t0) < 1e-6 and abs(t2 - t0) > 1e-4
    check_grad(jax.jit(lambda v: birefringent_profile(v[0], v[1], v[2], v[3], v[4], c, n, mixing=mixing)), np.array([0.7, 0.02, 0.9, 1.6, 0.04]), rtol=1e-6)


def test_birefringent_bssrdf_reciprocal_other_normals(x64):
    """Exactly reciprocal also when the two normals differ (the issue's case: axis (1,0,0), Δn = 0.3,
    normals +z and (0.5,0,1)), where a profile taken at one point's normal alone gives a ratio 1.0004."""
    xi, xo = jnp.asarray([0.0, 0.0, 0.0]), jnp.asarray([1.2, -0.4, 0.1])
    ni = jnp.asarray([0.0, 0.0, 1.0])
    no = jnp.asarray([0.5, 0.0, 1.0]) / np.sqrt(1.25)
    wi, wo = jnp.asarray([0.6, 0.0, 0.8]), jnp.asarray([0.28, 0.0, 0.96])
    c = jnp.asarray([1.0, 0.0, 0.0])
    p = (0.032, 0.74, 1.3, 0.3, c)
    a = float(bssrdf_birefringent(xi, wi, ni, xo, wo, no, *p))
    b = float(bssrdf_birefringent(xo, wo, no, xi, wi, ni, *p))
    assert a == pytest.approx(b, rel=1e-13)
    # the one-sided profiles differ by the quoted amount, so the symmetrisation is what makes it hold
    r = float(np.linalg.norm(np.asarray(xi - xo)))
    one = lambda n: float(birefringent_profile(r, 0.032, 0.74, 1.3, 0.3, c, n))
    assert abs(one(no) / one(ni) - 1) > 2e-4


def test_birefringent_bssrdf(x64):
    """Reciprocal; equals Jensen's dipole BSSRDF at Δn = 0."""
    xi, xo = jnp.asarray([0.0, 0.0, 0.0]), jnp.asarray([1.2, -0.4, 0.0])
    n = jnp.asarray([0.0, 0.0, 1.0])
    wi, wo = jnp.asarray([0.6, 0.0, 0.8]), jnp.asarray([0.0, 0.28, 0.96])
    c = jnp.asarray([0.3, 0.5, 0.8])
    a = float(bssrdf_birefringent(xi, wi, n, xo, wo, n, 0.032, 0.74, 1.3, 0.05, c))
    b = float(bssrdf_birefringent(xo, wo, n, xi, wi, n, 0.032, 0.74, 1.3, 0.05, c))
    assert a == pytest.approx(b, rel=1e-12)
    iso = float(bssrdf_dipole(xi, wi, n, xo, wo, n, 0.032, 0.74, 1.3))
    z = float(bssrdf_birefringent(xi, wi, n, xo, wo, n, 0.032, 0.74, 1.3, 0.0, c))
    assert z == pytest.approx(iso, rel=1e-10)


def test_profiles_extremes_finite(dtype):
    """Values and grads finite for albedo → 0 / 1 − 1e-7, σt 1e-4..1e4, r = 0 and 1e30."""
    cases = []
    for st in [1e-4, 1.0, 1e4]:
        for alpha in [0.0, 0.5, 1 - 1e-7, 1.0]:
            for r in [0.0, 1.0, 1e30]:
                cases.append([r, st * (1 - alpha), st * alpha])
    cases = jnp.asarray(cases, dtype)
    eta = jnp.asarray(1.3, dtype)
    for f in (better_dipole_profile, pbd_ms_profile):
        fn = jax.jit(jax.vmap(jax.value_and_grad(lambda v, f=f: jnp.log1p(f(v[0], v[1], v[2], eta)))))
        val, grad = fn(cases)
        assert all_finite(val) and all_finite(grad), f.__name__
    a = jnp.asarray([0.0, 1e-7, 0.5, 1 - 1e-7, 1.0], dtype)
    assert all_finite(jax.jit(jax.vmap(jax.value_and_grad(lambda x: better_dipole_total(x, eta))))(a))


def test_every_registered_profile_is_a_profile_object():
    """The one interface (scatter.Profile): every registered profile, the
    dipole included, answers value, total, pair kernel and radial kernel;
    each kernel (its weight scale, per-sample arguments and distance form
    applied as a gather does) gives the value at a scalar η and at per-sample
    η, within the tables' 1-D interpolation (3e-3) and to rounding for the
    others; the dipole's kernels hoist its constants (a weight scale, ẑ_v
    per sample)."""
    from birefjax.scatter import DipoleProfile, PairKernel, Profile

    r = jnp.asarray([0.0, 0.05, 0.3, 1.0, 4.0])
    eta = jnp.asarray([1.0, 1.3, 1.61])
    sa, sp = 0.02, 0.8
    assert isinstance(profile("dipole"), DipoleProfile)
    for name in PROFILE_NAMES:
        p = profile(name)
        assert isinstance(p, Profile) and p.name == name and isinstance(p.static_knobs, tuple)
        want = np.asarray(p.value(r[:, None], sa, sp, eta[None, :]))
        np.testing.assert_array_equal(np.asarray(p(r[:, None], sa, sp, eta[None, :])), want)
        assert float(p.total(sa, sp, 1.3)) == pytest.approx(float(profile_total(name, sa, sp, 1.3)), rel=1e-6)
        tol = 3e-3 if name == "mc_table" else 2e-5
        for kind in ("pair_kernel", "radial_kernel"):
            for e in (eta, eta[1]):
                k = getattr(p, kind)(sa, sp, e, g=0.0)
                assert isinstance(k, PairKernel)
                d = r[:, None] ** 2 if k.squared else r[:, None]
                args = tuple(a[None, :] for a in k.per_sample(e.size))
                got = np.asarray(k.weigh(jnp.ones(e.size)) * k.fn(d, *args))
                ref = want if e.ndim else want[:, 1:2]
                np.testing.assert_allclose(got, np.broadcast_to(ref, got.shape), rtol=tol, atol=1e-7 * ref.max(), err_msg=f"{name} {kind} {e}")
    k = profile("dipole").pair_kernel(sa, sp, eta)
    assert k.weight_scale is not None and k.squared and k.args[0].shape == eta.shape
