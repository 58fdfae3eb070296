"""The single-scattering term's *exitance* against the flux balance of a
layer (outside references, derived here independently of the library).

Radiance-side tests (``test_single.py``) check the term against its own
defining integral; these check the radiometry that turns it into power: the
hemispherical integral ∫ L_o cos θ dω of ``single_scattering`` (radiance per
unit irradiance E⊥ of a directional light) must equal the once-scattered
power leaving a face per unit face area, which follows from counting
scattering events in a layer (Hanrahan & Krueger, SIGGRAPH 1993, §4; the
single-scattering reflection and transmission of a plane-parallel layer,
Chandrasekhar, *Radiative Transfer*, 1950, §I.14; Wang, Jacques & Zheng's
MCML checks the same quantities, Comput. Methods Programs Biomed. 47 (1995)).
With F = E⊥ cos θ_i T_in the power per unit face area that enters, μ₀ the
refracted beam's internal cosine, scattering rate σs (F/μ₀) e^{−σt z/μ₀} per
unit volume at depth z along the beam's normal axis, and the scattered light
leaving at internal cosine μ through T_out(μ):

- half-space, light and viewer on the same face:
  E₁ = F α ∫_{2π} p(Θ) T_out(μ) μ/(μ + μ₀) dω,
- a wall of thickness t lit through its back face:
  E₁ = F α ∫_{2π} p(Θ) T_out(μ) μ (e^{−τ/μ} − e^{−τ/μ₀})/(μ − μ₀) dω, τ = σt t,

α = σs/σt, Θ the deflection angle. Here the dω integrals are scipy ``dblquad``
(HG written in numpy, Fresnel from Born & Wolf §1.5) and the library's
radiance is integrated on a numpy Gauss–Legendre × midpoint grid. The slab
walk's once-scattered reflectance and transmittance are the third, physical
check (slow).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from birefjax.scatter import single_scattering, single_scattering_birefringent

SA, SS = 0.014, 0.7  # the seed's Table II material, mm⁻¹
NRM = np.array([0.0, 0.0, 1.0])


def _hg(c, g):
    return (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * c) ** 1.5)


def _fresnel_unpolarised(cos_i, n1, n2):
    s2 = (n1 / n2) ** 2 * (1 - cos_i**2)
    if s2 >= 1:
        return 1.0
    ct = math.sqrt(1 - s2)
    rs = (n1 * cos_i - n2 * ct) / (n1 * cos_i + n2 * ct)
    rp = (n2 * cos_i - n1 * ct) / (n2 * cos_i + n1 * ct)
    return 0.5 * (rs * rs + rp * rp)


def _flux_reference(inc_deg, g, eta, thickness=None):
    """E₁ per unit E⊥ (module docstring), by scipy dblquad over the internal exit hemisphere."""
    ci = math.cos(math.radians(inc_deg))
    si = math.sin(math.radians(inc_deg))
    mu0 = math.sqrt(1 - (si / eta) ** 2)
    F = ci * (1 - _fresnel_unpolarised(ci, 1.0, eta))
    st = SA + SS
    mu_c = math.sqrt(1 - 1 / eta**2)  # below it the light is totally reflected

    def f(phi, mu):
        # beam travels along (sinθ₀, 0, −μ₀) for reflection, (sinθ₀, 0, +μ₀) through the back face; exit (.., +μ)
        s0 = math.sqrt(1 - mu0 * mu0)
        s = math.sqrt(1 - mu * mu)
        up = thickness is not None
        cos_dev = s0 * s * math.cos(phi) + (mu0 * mu if up else -mu0 * mu)
        if thickness is None:
            depth = mu / (mu + mu0)
        else:
            tau = st * thickness
            depth = mu * (math.exp(-tau / mu) - math.exp(-tau / mu0)) / (mu - mu0) if abs(mu0 - mu) > 1e-9 else tau / mu * math.exp(-tau / mu)
        return _hg(cos_dev, g) * (1 - _fresnel_unpolarised(mu, eta, 1.0)) * depth

    val = integrate.dblquad(f, mu_c, 1.0, 0.0, 2 * np.pi, epsabs=1e-13, epsrel=1e-10)[0]
    return F * SS / st * val


def _hemisphere(n_mu, n_phi):
    x, wx = np.polynomial.legendre.leggauss(n_mu)
    mu, wmu = 0.5 * (x + 1), 0.5 * wx
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    M, P = np.meshgrid(mu, phi, indexing="ij")
    W = (wmu * mu)[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]
    st = np.sqrt(1 - M * M)
    d = np.stack([st * np.cos(P), st * np.sin(P), M], axis=-1).reshape(-1, 3)
    return d, W.reshape(-1)


def _exitance(L_fn, n_mu=48, n_phi=64):
    d, w = _hemisphere(n_mu, n_phi)
    L = jax.vmap(L_fn)(jnp.asarray(d))
    return float(np.sum(w * np.asarray(L)))


def _light(inc_deg, through_back):
    c, s = math.cos(math.radians(inc_deg)), math.sin(math.radians(inc_deg))
    return jnp.asarray([s, 0.0, -c if through_back else c])


@pytest.mark.parametrize("inc, g", [(0.0, 0.0), (45.0, 0.0), (70.0, 0.7), (30.0, -0.4)])
def test_half_space_exitance_is_the_layer_flux(inc, g, x64):
    """The renderer's hemispherically integrated single scattering of a half-space = the flux balance (HK 1993)."""
    eta = 1.61
    wi = _light(inc, False)
    E = _exitance(lambda wo: single_scattering(jnp.zeros(3), wo, jnp.asarray(NRM), wi, SA, SS, g, eta, n_samples=4))
    np.testing.assert_allclose(E, _flux_reference(inc, g, eta), rtol=2e-4)


@pytest.mark.parametrize("inc, g, t", [(0.0, 0.0, 3.0), (45.0, 0.0, 3.0), (60.0, 0.7, 1.0), (20.0, -0.4, 6.0)])
def test_wall_transmission_exitance_is_the_layer_flux(inc, g, t, x64):
    """``thickness``: light through the back face of a wall; the closed form = the layer's flux balance."""
    eta = 1.61
    wi = _light(inc, True)
    E = _exitance(lambda wo: single_scattering(jnp.zeros(3), wo, jnp.asarray(NRM), wi, SA, SS, g, eta, thickness=t))
    np.testing.assert_allclose(E, _flux_reference(inc, g, eta, thickness=t), rtol=2e-4)
    # the light on the exit face's side gives nothing through the back (and vice versa)
    L = single_scattering(jnp.zeros(3), jnp.asarray(NRM), jnp.asarray(NRM), _light(inc, False), SA, SS, g, eta, thickness=t)
    assert float(L) == 0.0


def test_wall_transmission_birefringent_at_zero_delta_n(x64):
    """The o/e term with ``thickness`` at Δn = 0 is the isotropic one (both legs refracted at their own face)."""
    wi = _light(35.0, True)
    wo = jnp.asarray([0.3, -0.2, 0.93]) / jnp.linalg.norm(jnp.asarray([0.3, -0.2, 0.93]))
    iso = single_scattering(jnp.zeros(3), wo, jnp.asarray(NRM), wi, SA, SS, 0.3, 1.5, thickness=2.0)
    bir = single_scattering_birefringent(jnp.zeros(3), wo, jnp.asarray(NRM), wi, SA, SS, 0.3, 1.5, 0.0, jnp.asarray([0.6, 0.0, 0.8]), 1.0,
                                         thickness=2.0)
    np.testing.assert_allclose(float(bir), float(iso), rtol=1e-9)
    g = jax.grad(lambda t: single_scattering_birefringent(jnp.zeros(3), wo, jnp.asarray(NRM), wi, SA, SS, 0.3, 1.5, 0.03,
                                                          jnp.asarray([0.6, 0.0, 0.8]), 1.0, thickness=t))(2.0)
    assert np.isfinite(float(g)) and float(g) < 0  # a thicker wall passes less


@pytest.mark.slow
@pytest.mark.parametrize("inc", [0.0, 45.0])
def test_slab_walk_once_scattered_matches(inc, x64):
    """The slab walk's once-scattered reflectance of a half-space and transmittance of a 3 mm slab (the cup's
    wall) against the renderer's exitance. Reflectance: within 4σ of the walk plus 1 %. Transmittance: the walk
    also counts once-scattered light that met one face reflection on the way (the unscattered beam reflected at
    the exit face, the scattered light reflected at the entry face), which the closed form leaves out: the walk
    is 3.2 % (0°) and 2.9 % (45°) above it at 10⁶ photons (papers/gao-xiao-single-scattering.md); asserted:
    the term below the walk by 0–5 % (4σ each side)."""
    from birefjax.materials.crystals import seed_table2_medium
    from birefjax.montecarlo import simulate_slab

    med = seed_table2_medium()
    import equinox as eqx

    med = eqx.tree_at(lambda m: m.delta_n, med, jnp.float32(0.0))
    kw = dict(n_photons=1_000_000, birefringent=False, r_edges=np.array([0.0, 1.0]), incidence_deg=inc, map_pixels=2,
              tally_r_edges=np.array([0.0, 1e4]), tally_k_edges=np.array([1, 2]), k_max=2, batch=4096)
    eta = 1.61
    ci = math.cos(math.radians(inc))
    half = simulate_slab(jax.random.key(3), med, thickness=math.inf, **kw)
    E = _exitance(lambda wo: single_scattering(jnp.zeros(3), wo, jnp.asarray(NRM), _light(inc, False), SA, SS, 0.0, eta), 16, 32) / ci
    assert abs(E - float(half.single_reflectance)) <= 4 * float(half.single_reflectance_stderr) + 0.01 * E
    wall = simulate_slab(jax.random.key(4), med, thickness=3.0, **kw)
    Et = _exitance(lambda wo: single_scattering(jnp.zeros(3), wo, jnp.asarray(NRM), _light(inc, True), SA, SS, 0.0, eta,
                                                thickness=3.0), 16, 32) / ci
    T1, dT1 = float(wall.single_transmittance), float(wall.single_transmittance_stderr)
    assert 0.95 * T1 - 4 * dT1 <= Et <= T1 + 4 * dT1


@pytest.mark.parametrize("t", [0.0, 1e-6, 1e6])
def test_wall_transmission_extremes_float32(t):
    """Finite values and gradients at zero, tiny and huge walls, grazing light (float32); 0 for t = 0."""
    wo = jnp.asarray([0.0, 0.0, 1.0], jnp.float32)
    wi = jnp.asarray([math.sqrt(1 - 1e-6), 0.0, -1e-3], jnp.float32)
    f = lambda t, s: single_scattering_birefringent(jnp.zeros(3, jnp.float32), wo, jnp.asarray(NRM, jnp.float32), wi, SA, s, 0.5, 1.61,
                                                     0.03, jnp.asarray([0.7, 0.0, 0.7], jnp.float32), 1.0, thickness=t)
    v = f(jnp.float32(t), jnp.float32(SS))
    grads = jax.grad(f, argnums=(0, 1))(jnp.float32(t), jnp.float32(SS))
    assert np.isfinite(float(v)) and float(v) >= 0 and all(np.isfinite(float(x)) for x in grads)
    if t == 0.0:
        assert float(v) == 0.0
