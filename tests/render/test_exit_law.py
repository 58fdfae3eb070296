"""The normalised exit law of the multiple-scattering term (birefjax.render.exit_law).

References: the diffuse Fresnel reflectance r̄ = 2∫R_F(μ)μ dμ by scipy quad of
the Fresnel formulas (Judd 1942: r̄ = 0.092 at n = 1.5); energy: the rendered
radiance T/(π c) integrated over the hemisphere with an independent midpoint
rule must give back the profile's exitance (factor 1), as pbrt-v3's
SeparableBSSRDF::Sw normalisation does (Pharr, Jakob & Humphreys, PBRT 3rd
ed., §11.4.2).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from birefjax.medium import Medium
from birefjax.render import exit_law_norm
from birefjax.render.exit_law import exit_law_at
from birefjax.render.single import view_split


def _fresnel(mu, n):
    """Unpolarised reflectance from outside (index 1) into n at cosine mu."""
    st = math.sqrt(max(1 - mu * mu, 0)) / n
    ct = math.sqrt(1 - st * st)
    rs = (mu - n * ct) / (mu + n * ct)
    rp = (n * mu - ct) / (n * mu + ct)
    return 0.5 * (rs * rs + rp * rp)


def test_isotropic_norm_is_one_minus_diffuse_reflectance():
    for n in (1.3, 1.61):
        med = Medium(0.01, 1.0, 0.0, n, 0.0)
        c = np.asarray(exit_law_at(med, jnp.asarray([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]), birefringent=False))
        ref = 1 - 2 * quad(lambda m, n=n: _fresnel(m, n) * m, 0, 1, epsabs=1e-13)[0]
        np.testing.assert_allclose(c, ref, rtol=2e-4)


@pytest.mark.parametrize("n_o, dn", [(1.61, 0.03), (1.658, -0.172)])
def test_birefringent_norm_interpolated_in_axis_angle(n_o, dn):
    """exit_law_at (9 nodes in (n·ĉ)², linear) against the direct hemispherical
    integral at random normals: within 2e-5; and c really varies with the
    angle for calcite (so the interpolation is not a constant)."""
    med = Medium(0.01, 1.0, 0.0, n_o, dn, (0.3, 0.2, 0.9))
    rng = np.random.default_rng(3)
    n = rng.normal(size=(12, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = np.asarray(exit_law_at(med, jnp.asarray(n), birefringent=True))
    b = np.asarray(exit_law_norm(med, jnp.asarray(n), birefringent=True))
    np.testing.assert_allclose(a, b, rtol=2e-5, atol=0)
    if abs(dn) > 0.1:
        assert np.ptp(b) > 1e-3


@pytest.mark.parametrize("birefringent", [False, True])
def test_rendered_exitance_is_the_profiles(birefringent):
    """∫ (1 − R(ω; n))/(π c(n)) cos θ dω = 1 by a 400 × 200 midpoint rule in
    (θ, φ) (independent of the law's own Gauss–Legendre quadrature): the
    renderer's exitance is the profile's, not c times it (0.892 at n = 1.61)."""
    med = Medium(0.01, 1.0, 0.0, 1.658, -0.172 if birefringent else 0.0, (0.3, 0.2, 0.9))
    normal = jnp.asarray([0.0, 0.6, 0.8])
    c = exit_law_at(med, normal[None], birefringent=birefringent)[0]
    nt, nphi = 400, 200
    th = (np.arange(nt) + 0.5) * (math.pi / 2 / nt)
    ph = (np.arange(nphi) + 0.5) * (2 * math.pi / nphi)
    T, P = np.meshgrid(th, ph, indexing="ij")
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(np.asarray(normal), u)
    out = (np.cos(T)[..., None] * np.asarray(normal) + (np.sin(T) * np.cos(P))[..., None] * u
           + (np.sin(T) * np.sin(P))[..., None] * v).reshape(-1, 3)
    R = jax.vmap(lambda d: view_split(med, d, normal, birefringent=birefringent).R)(-jnp.asarray(out))
    w = (np.sin(T) * np.cos(T)).reshape(-1) * (math.pi / 2 / nt) * (2 * math.pi / nphi)
    total = float(np.sum(w * (1 - np.asarray(R))) / (math.pi * float(c)))
    assert total == pytest.approx(1.0, abs=2e-5)
    assert float(c) < 0.9


def test_exit_law_from_the_shade_stages_batched_solves():
    """The renderer's form (the exit law's boundary solves batched with the
    pixels', render.shade_surface): ``exit_law_from_reflectance`` of
    ``exit_law_nodes``' solves equals :func:`exit_law_at` at every normal."""
    from birefjax.optics import fresnel_split
    from birefjax.render.exit_law import exit_law_from_reflectance, exit_law_nodes

    med = Medium(0.01, 1.0, 0.0, 1.61, 0.03, optic_axis=jnp.asarray([0.6, 0.0, 0.8]))
    rng = np.random.default_rng(3)
    n = rng.normal(size=(64, 3))
    n = jnp.asarray(n / np.linalg.norm(n, axis=1, keepdims=True), jnp.float32)

    @jax.jit
    def both(med, n):
        d, nn = exit_law_nodes(med, n.dtype)
        R = jax.vmap(lambda di, ni: fresnel_split(di, -ni, med.optic_axis, med.n_outside, med.n_o, delta_n=med.delta_n).R)(d, nn)
        return exit_law_from_reflectance(med, n, R), exit_law_at(med, n, birefringent=True)

    c, ref = both(med, n)
    assert float(jnp.ptp(ref)) > 1e-4  # the birefringent c(n) varies with the normal
    np.testing.assert_allclose(np.asarray(c), np.asarray(ref), rtol=1e-6)
