"""The multiple-scattering gather Σ_j w_j Rd(|x_i − x_j|).

Reference: a float64 NumPy double loop written directly from the formula
(Jensen & Buhler 2002, flat sum over sample points), independent of the
chunking and padding logic under test.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.render import gather, gather_numpy
from tests.helpers import check_grad


def _profile_np(r):
    # A smooth positive test profile, finite at r = 0 (dipole-like decay).
    return np.exp(-0.7 * np.sqrt(r * r + 0.25)) / (r * r + 0.25)


def _profile(r):
    return jnp.exp(-0.7 * jnp.sqrt(r * r + 0.25)) / (r * r + 0.25)


def _data(n, m, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, 3)) * 10, rng.random((m, 3)) * 10, rng.random(m)


def _loop(q, s, w):
    out = np.zeros(len(q))
    for i in range(len(q)):
        r = np.sqrt(((q[i] - s) ** 2).sum(-1))
        out[i] = (w * _profile_np(r)).sum()
    return out


@pytest.mark.parametrize("cq,cs", [(7, 5), (1000, 13)])
def test_matches_loop_any_chunking(dtype, cq, cs):
    """Every chunking (padded or not) equals the direct double loop."""
    q, s, w = _data(37, 53)
    ref = _loop(q, s, w)
    out = gather(jnp.asarray(q, dtype), jnp.asarray(s, dtype), jnp.asarray(w, dtype), _profile, chunk_queries=cq, chunk_samples=cs)
    assert out.dtype == dtype and out.shape == (37,)
    rtol = 1e-5 if dtype == jnp.float32 else 1e-12
    np.testing.assert_allclose(np.asarray(out), ref, rtol=rtol)


def test_numpy_version_and_jit():
    """gather_numpy (the benchmark baseline) and jit(gather) agree with the loop."""
    q, s, w = _data(20, 30, seed=1)
    ref = _loop(q, s, w)
    np.testing.assert_allclose(gather_numpy(q, s, w, _profile_np, chunk_queries=7), ref, rtol=1e-12)
    f = jax.jit(lambda q, s, w: gather(q, s, w, _profile, chunk_queries=8, chunk_samples=8))
    np.testing.assert_allclose(np.asarray(f(q.astype(np.float32), s.astype(np.float32), w.astype(np.float32))), ref, rtol=1e-5)


def test_vmap_over_channels_equals_loop():
    """vmap over a channel axis of weights and profile scales == per-channel calls."""
    q, s, w = _data(11, 17, seed=2)
    q, s = jnp.asarray(q, jnp.float32), jnp.asarray(s, jnp.float32)
    W = jnp.asarray(np.stack([w, 2 * w, w**2]), jnp.float32)
    k = jnp.asarray([0.5, 1.0, 2.0], jnp.float32)
    f = lambda wc, kc: gather(q, s, wc, lambda r: kc * _profile(r), chunk_queries=4, chunk_samples=5)
    out = jax.vmap(f)(W, k)
    for c in range(3):
        np.testing.assert_allclose(np.asarray(out[c]), np.asarray(f(W[c], k[c])), rtol=1e-6)


def test_grad_matches_finite_differences(x64):
    """d/dθ of Σ_i M_i for a profile scale θ and for the query positions (float64)."""
    q, s, w = _data(6, 9, seed=3)

    def total(theta):
        prof = lambda r: jnp.exp(-theta[0] * r) / (r * r + theta[1])
        return jnp.sum(gather(jnp.asarray(q), jnp.asarray(s), jnp.asarray(w), prof, chunk_queries=4, chunk_samples=4))

    check_grad(total, np.array([0.7, 0.3]), rtol=1e-6)


def test_per_sample_profile_arguments():
    """sample_args: a per-sample parameter reaches the profile of its own sample (double loop reference)."""
    q, s, w = _data(13, 21, seed=4)
    k = np.linspace(0.5, 1.5, 21)
    ref = np.array([(w * k * _profile_np(np.sqrt(((qi - s) ** 2).sum(-1)))).sum() for qi in q])
    out = gather(jnp.asarray(q, jnp.float32), jnp.asarray(s, jnp.float32), jnp.asarray(w, jnp.float32),
                 lambda r, kk: kk * _profile(r), chunk_queries=5, chunk_samples=8, sample_args=(jnp.asarray(k, jnp.float32),))
    np.testing.assert_allclose(np.asarray(out), ref, rtol=1e-5)


# ---------------------------------------------------------------- gather_dipole


def _dipole_np(r, sigma_a, sigma_sp, eta):
    """Jensen et al. 2001 classical dipole in mm, transcribed directly from
    the paper (F_dr: Egan & Hilgeman polynomial as printed there), float64."""
    st = sigma_a + sigma_sp
    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    A = (1 + fdr) / (1 - fdr)
    zr = 1 / st
    zv = zr * (1 + 4 * A / 3)
    s_tr = np.sqrt(3 * sigma_a * st)
    dr = np.sqrt(r * r + zr * zr)
    dv = np.sqrt(r * r + zv * zv)
    return (sigma_sp / st) / (4 * np.pi) * (
        zr * (1 + s_tr * dr) * np.exp(-s_tr * dr) / dr**3 + zv * (1 + s_tr * dv) * np.exp(-s_tr * dv) / dv**3
    )


def _dipole_loop(q, s, w, sigma_a, sigma_sp, eta):
    eta = np.broadcast_to(eta, (len(s),))
    return np.array([(w * _dipole_np(np.sqrt(((qi - s) ** 2).sum(-1)), sigma_a, sigma_sp, eta)).sum() for qi in q])


@pytest.mark.parametrize("cq,cs", [(16, 65536), (5, 8)])
def test_gather_dipole_matches_paper_formula(dtype, cq, cs):
    """gather_dipole (hoisted constants, squared optical distance) == a float64
    double loop of Jensen 2001's printed dipole, with a per-sample η (the
    birefringent boundary) and with one scalar η; whole rows and scanned blocks."""
    from birefjax.render import gather_dipole

    q, s, w = _data(23, 41, seed=5)
    eta = np.linspace(1.3, 1.65, 41)
    for et in (eta, 1.61):
        ref = _dipole_loop(q, s, w, 0.014, 0.7, et)
        out = gather_dipole(*(jnp.asarray(a, dtype) for a in (q, s, w, 0.014, 0.7, et)), chunk_queries=cq, chunk_samples=cs)
        assert out.dtype == dtype
        np.testing.assert_allclose(np.asarray(out), ref, rtol=2e-5 if dtype == jnp.float32 else 1e-12)


def test_gather_dipole_fast_compile_options_same_result():
    """Compiled with gather_compiler_options() (YNNPACK fusion off on CPU) and
    under jit/vmap over RGB channels, the result equals per-channel eager calls
    and the float64 paper-formula loop."""
    from birefjax.render import gather_compiler_options, gather_dipole

    q, s, w = _data(19, 33, seed=6)
    sa = np.array([0.01, 0.02, 0.05])
    sp = np.array([0.7, 1.0, 2.0])
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    f = lambda wc, a, b: gather_dipole(f32(q), f32(s), wc, a, b, jnp.float32(1.5))
    W = f32(np.stack([w, 2 * w, w**2]))
    batched = jax.jit(jax.vmap(f), compiler_options=gather_compiler_options())(W, f32(sa), f32(sp))
    for c in range(3):
        ref = _dipole_loop(q, s, np.asarray(W[c], np.float64), sa[c], sp[c], 1.5)
        np.testing.assert_allclose(np.asarray(batched[c]), ref, rtol=2e-5)
        np.testing.assert_allclose(np.asarray(f(W[c], f32(sa[c]), f32(sp[c]))), np.asarray(batched[c]), rtol=1e-5)


def test_gather_dipole_grads_and_extremes(x64):
    """Gradients in σa, σs′, η match finite differences (float64); values and
    gradients stay finite for coincident points (r = 0), σa = 0, tiny and
    huge σt′ (1e-4 … 1e4 mm⁻¹) and in float32."""
    from birefjax.render import gather_dipole

    q, s, w = _data(6, 9, seed=7)
    s[0] = q[0]  # a coincident pair: r = 0
    total = lambda th: jnp.sum(gather_dipole(jnp.asarray(q), jnp.asarray(s), jnp.asarray(w), th[0], th[1], th[2], chunk_queries=4, chunk_samples=4))
    check_grad(total, np.array([0.02, 0.9, 1.4]), rtol=1e-6)
    media = np.array([(0.0, 1.0, 1.5), (1e-4, 1e-4, 1.5), (1e3, 1e4, 1.5), (1e-6, 1e4, 1.5)])
    for dt in (jnp.float32, jnp.float64):
        def fq(th, dt=dt):
            return jnp.sum(gather_dipole(jnp.asarray(q, dt), jnp.asarray(s, dt), jnp.asarray(w, dt), th[0], th[1], th[2]))

        v, g = jax.jit(jax.vmap(jax.value_and_grad(fq)))(jnp.asarray(media, dt))
        assert np.all(np.isfinite(np.asarray(v))) and np.all(np.isfinite(np.asarray(g))), (dt, v, g)


def test_footprint_profile_keeps_the_plane_integral_per_sample_eta(x64):
    """The footprint-spread profile (render.stages.footprint_profile, a
    scatter.Profile) takes η per sample (E_b per η, one column each) and keeps
    ∫ K 2πr dr = ∫ R_d 2πr dr for each (trapezoid on a log grid, float64);
    each column equals the spread profile at that sample's scalar η."""
    from birefjax.render.stages import footprint_profile
    from birefjax.scatter import Profile, profile

    dip = profile("dipole")
    k = footprint_profile(dip, 0.3)
    assert isinstance(k, Profile)
    eta = jnp.asarray([1.0, 1.3, 1.6])
    r = jnp.asarray(np.concatenate([[0.0], np.geomspace(1e-5, 400.0, 40000)]))
    K = np.asarray(k(r[:, None], 0.02, 0.9, eta[None, :]))
    R = np.asarray(dip(r[:, None], 0.02, 0.9, eta[None, :]))
    ring = 2 * np.pi * np.asarray(r)[:, None]
    np.testing.assert_allclose(np.trapezoid(K * ring, r, axis=0), np.trapezoid(R * ring, r, axis=0), rtol=1e-4)
    np.testing.assert_allclose(K[:, 1], np.asarray(k(r, 0.02, 0.9, eta[1])), rtol=1e-12)
