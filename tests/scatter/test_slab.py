"""Slab profile pairs (birefjax.scatter.slab): the Donner–Jensen multipole.

References: the semi-infinite dipole (scatter/dipole.py: pair 0 of the
multipole is the dipole, so R → it for thick slabs); the closed-form plane
integrals against a quadrature of the profile; adding-doubling totals
(iadpython, S. Prahl, 32 quadrature points; test-only) for plates of 1–8
transport lengths ℓ* = 1/σt′; the slab Monte Carlo
(``birefjax.montecarlo.simulate_slab``: R(r) by annulus, T(x, y) on the far
face, binned here by radius) at one case.

The multipole's error is diffusion's, measured here (papers/thin-walls.md):
from 2 ℓ* up at α′ ≥ 0.98, R is 1–11 % high and T within ±29 % (worst at
2 ℓ*, g = 0), from 4 ℓ* R within 5.5 %, T within 5 %; at 1 ℓ* T is 82–93 %
low (the real source at depth ℓ* sits on the far face). The tolerances below
are those measured values with a small margin, not targets.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax import scatter
from birefjax.errors import InputError
from birefjax.scatter.slab import multipole_slab, multipole_totals

ETA = 1.61
T_IN = 1 - ((ETA - 1) / (ETA + 1)) ** 2


def iad_diffuse(albedo, tau, g, n):
    """Adding-doubling diffuse (R, T) per incident photon: UR1/UT1 less the
    unscattered beam's share (specular, and its multiple reflections between
    the faces)."""
    import iadpython

    s = iadpython.Sample(a=albedo, b=tau, g=g, n=n, n_above=1.0, n_below=1.0, quad_pts=32)
    ur1, ut1, _, _ = s.rt()
    rf = ((n - 1) / (n + 1)) ** 2
    e = math.exp(-tau)
    tb = (1 - rf) ** 2 * e / (1 - rf**2 * e * e)
    rb = rf + (1 - rf) ** 2 * rf * e * e / (1 - rf**2 * e * e)
    return float(ur1) - rb, float(ut1) - tb


def test_thick_limit_is_the_dipole(x64):
    r = jnp.geomspace(1e-3, 60.0, 40)
    d = scatter.dipole_profile(r, 0.014, 0.7, ETA)
    for thick in (1e4, jnp.inf):
        R, T = multipole_slab(r, 0.014, 0.7, ETA, thick)
        np.testing.assert_allclose(np.asarray(R), np.asarray(d), rtol=1e-12)
        assert float(jnp.max(jnp.abs(T))) == 0.0
    # 20 ℓ*: R within 1e-6 of the dipole's total (the far face takes e^{-σtr d})
    Rt, _ = multipole_totals(0.014, 0.7, ETA, 20 / 0.714)
    assert abs(float(Rt) / float(scatter.dipole_total(0.7 / 0.714, ETA)) - 1) < 1e-3


@pytest.mark.parametrize("thickness", [0.7, 1.4, 3.0, 8.0])
def test_totals_closed_form_match_quadrature(x64, thickness):
    rho = np.concatenate([[0.0], np.geomspace(1e-6, 400.0, 20000)])
    R, T = multipole_slab(jnp.asarray(rho), 0.014, 0.7, ETA, thickness)
    q = lambda v: float(np.trapezoid(np.asarray(v) * 2 * np.pi * rho, rho))
    Rt, Tt = multipole_totals(0.014, 0.7, ETA, thickness)
    assert abs(q(R) / float(Rt) - 1) < 2e-4
    assert abs(q(T) / float(Tt) - 1) < 2e-4


def test_images_converge(x64):
    # N_IMAGES = 4: truncation ≤ 1e-6 of R + T on the plates below (measured 1.3e-5 at α' = 0.99, 1 ℓ*)
    for ap in (0.98, 0.99):
        for tl in (1.0, 2.0, 8.0):
            a = np.array(multipole_totals(1 - ap, ap, ETA, tl))
            b = np.array(multipole_totals(1 - ap, ap, ETA, tl, n_images=64))
            assert np.max(np.abs(a - b)) / b.sum() < 2e-5


# (α′, g, thickness in ℓ*): the measured worst cases of papers/thin-walls.md's table
@pytest.mark.parametrize("ap", [0.98, 0.99])
@pytest.mark.parametrize("g", [0.0, 0.5, 0.9])
@pytest.mark.parametrize("tl", [1.0, 2.0, 4.0, 8.0])
def test_against_adding_doubling(x64, ap, g, tl):
    sp, sa = ap, 1 - ap  # σt′ = 1 mm⁻¹: thickness tl mm is tl ℓ*
    ss = sp / (1 - g)
    Ri, Ti = iad_diffuse(ss / (sa + ss), (sa + ss) * tl, g, ETA)
    R, T = (T_IN * float(v) for v in multipole_totals(sa, sp, ETA, tl))
    rR, rT = R / Ri - 1, T / Ti - 1
    if tl == 1.0:  # known failure: the source at depth ℓ* lies on the far face
        assert rT < -0.8 and 0.0 < rR < 0.35
    elif tl == 2.0:
        assert 0.0 < rR < 0.12 and abs(rT) < 0.30
    else:
        assert 0.0 < rR < 0.06 and abs(rT) < 0.05


def test_against_slab_monte_carlo(key):
    """R(r) and T(r) as annulus means (the far face's map binned by radius)
    against simulate_slab (it tallies transmission: the total and a T(x, y)
    map), σa = 0.02, σs = 1 mm⁻¹, η = 1.61, d = 4 ℓ*, 10 000 photons.
    Measured at 20 000 photons over 1 mm annuli to 6 mm: R +16, +49, −3,
    −21, −31, −32 %, T −44, +11, +18, +9, +2, −0.4 % (diffusion's shape error:
    too much light at 1–2 ℓ*, too little beyond 3 ℓ* on the lit face; MC noise
    2–4 %); totals R +5 %, T −4 % (multipole 0.421, 0.237; MC 0.402, 0.246). The tolerances are those with a margin."""
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab

    sa, ss = 0.02, 1.0
    d = 4 / (sa + ss)
    med = Medium(jnp.asarray(sa), jnp.asarray(ss), 0.0, ETA, 0.0, (0.0, 0.0, 1.0))
    edges = np.linspace(0.0, 6.0, 7)
    res = simulate_slab(key, med, n_photons=10_000, r_edges=edges, thickness=d, map_half_width=6.0, map_pixels=60)
    r = np.concatenate([np.linspace(a, b, 201)[1:] - 0.5 * (b - a) / 200 for a, b in zip(edges[:-1], edges[1:], strict=True)])
    R, T = (np.asarray(v).reshape(6, 200) for v in multipole_slab(jnp.asarray(r), sa, ss, ETA, d))
    rw = r.reshape(6, 200)
    ann = lambda v: np.sum(v * rw, axis=1) / np.sum(rw, axis=1)
    R_mc = np.asarray(res.profile_values) / T_IN  # per entering photon
    m = np.asarray(res.map_edges)
    c = 0.5 * (m[1:] + m[:-1])
    rr = np.hypot(*np.meshgrid(c, c))
    tmap = np.asarray(res.transmission_map) / T_IN
    T_mc = np.array([tmap[(rr >= a) & (rr < b)].mean() for a, b in zip(edges[:-1], edges[1:], strict=True)])
    relR, relT = ann(R) / R_mc - 1, ann(T) / T_mc - 1
    assert 0.3 < relR[1] < 0.7 and np.all(np.abs(relR[[0, 2]]) < 0.3) and np.all((-0.45 < relR[3:]) & (relR[3:] < -0.1)), relR
    assert -0.6 < relT[0] < -0.25 and np.all(np.abs(relT[1:]) < 0.3), relT
    Rt, Tt = (T_IN * float(v) for v in multipole_totals(sa, ss, ETA, d))
    assert abs(Rt / float(res.total_reflectance) - 1) < 0.1 and abs(Tt / float(res.total_transmittance) - 1) < 0.1


def test_gradients_finite_and_dtype():
    f = lambda r, a, s, d: jnp.sum(sum(multipole_slab(r, a, s, ETA, d)))
    r = jnp.asarray([0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5])
    d = jnp.asarray([1e-9, 0.3, 3.0, jnp.inf] * 2)
    g = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))(r, 0.014, 0.7, d)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g), g
    R, T = multipole_slab(jnp.float32(0.3), jnp.float32(0.014), jnp.float32(0.7), jnp.float32(ETA), jnp.float32(3.0))
    assert R.dtype == jnp.float32 and T.dtype == jnp.float32
    assert float(R) > 0 and float(T) > 0


def test_registry_and_kernels(x64):
    assert "multipole" in scatter.slab_profile_names()
    assert scatter.slab_profile("multipole") is multipole_slab
    with pytest.raises(InputError, match="unknown slab profile"):
        scatter.slab_profile("nope")
    # registering a new pair is one line; its generic kernel agrees with the multipole's hoisted one
    scatter.register_slab_profile("test_copy", lambda r, a, s, e, d, *, g=0.0: multipole_slab(r, a, s, e, d, g=g))
    try:
        r2 = jnp.asarray([0.0, 0.25, 4.0, 30.0])
        back = jnp.asarray([False, True, False, True])
        d = jnp.asarray([3.0, 3.0, 1.0, jnp.inf])
        out = []
        for name in ("multipole", "test_copy"):
            k = scatter.slab_pair_kernel(name, 0.014, 0.7, ETA)
            s = 1.0 if k.weight_scale is None else k.weight_scale
            out.append(np.asarray(s * k.fn(r2, back, d, *k.args)))
        np.testing.assert_allclose(out[0], out[1], rtol=1e-12)
    finally:
        from birefjax.scatter import slab

        slab._SLAB_REGISTRY.pop("test_copy")
