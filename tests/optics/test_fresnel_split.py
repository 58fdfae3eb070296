"""Energy split at isotropic → uniaxial faces (entry) and back (exit)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.optics import (
    fresnel_dielectric,
    fresnel_exit,
    fresnel_split,
    internal_ray_towards,
)
from tests.helpers import all_finite, check_grad
from tests.optics._reference import fresnel_split_numpy, random_unit

CALCITE = (1.6584, 1.4864)
split = jax.jit(fresnel_split, static_argnames=("method",))
split_v = jax.jit(jax.vmap(fresnel_split, in_axes=(0, None, 0, None, None, None)), static_argnames=())
split_pv = jax.jit(jax.vmap(lambda d, N, c, n1, no, ne: fresnel_split(d, N, c, n1, no, ne, method="projected"), in_axes=(0, None, 0, None, None, None)))
exit_j = jax.jit(fresnel_exit, static_argnames=("mode", "method"))


def _dirs(th, phi=0.0):
    return jnp.asarray([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)])


def test_exact_vs_numpy_boundary_solve_and_energy(x64):
    """Exact split vs an independent numpy boundary solve (Booker-quartic
    modes, SVD null-vector fields); R + T_o + T_e = 1 (Poynting theorem)."""
    rng = np.random.default_rng(2)
    N = np.array([0.0, 0.0, 1.0])
    n_o, n_e = CALCITE
    for _ in range(25):
        th, phi = rng.uniform(0.05, 1.5), rng.uniform(0, 2 * np.pi)
        c = random_unit(rng, 1)[0]
        d = np.asarray(_dirs(th, phi))
        r = split(jnp.asarray(d), jnp.asarray(N), jnp.asarray(c), 1.0, n_o, n_e)
        ref = fresnel_split_numpy(d, N, c, 1.0, n_o, n_e)
        np.testing.assert_allclose(np.asarray(r), ref, atol=1e-9)
        np.testing.assert_allclose(float(sum(r)), 1.0, atol=1e-12)


def test_closed_form_special_cases(x64):
    """Axis ∥ N: o = s-Fresnel with n_o, e = p with
    r_p = (n_o n_e cosθ − n1√(n_e² − K²))/(…+…); axis in the surface ⟂ plane
    of incidence: e = s with n_e, o = p with n_o; normal incidence any axis:
    R_o, R_e from n_o and n(θ) (Lekner 1991, 1992; uniaxial.md §2.2)."""
    n_o, n_e = CALCITE
    N = jnp.asarray([0.0, 0.0, 1.0])
    for th in [0.0, 0.3, 0.9, 1.4, np.radians(89.99)]:
        d = _dirs(th)
        K2 = np.sin(th) ** 2
        T_o, T_e, R = split(d, N, N, 1.0, n_o, n_e)
        fo = fresnel_dielectric(np.cos(th), 1.0, n_o)
        rp = (n_o * n_e * np.cos(th) - np.sqrt(n_e**2 - K2)) / (n_o * n_e * np.cos(th) + np.sqrt(n_e**2 - K2))
        np.testing.assert_allclose([T_o, T_e], [0.5 * (1 - fo.R_s), 0.5 * (1 - rp**2)], atol=1e-12)
        T_o, T_e, R = split(d, N, jnp.asarray([0.0, 1.0, 0.0]), 1.0, n_o, n_e)
        fe = fresnel_dielectric(np.cos(th), 1.0, n_e)
        np.testing.assert_allclose([T_o, T_e], [0.5 * (1 - fo.R_p), 0.5 * (1 - fe.R_s)], atol=1e-12)
    rng = np.random.default_rng(4)
    for c in random_unit(rng, 5):
        n_th = 1 / np.sqrt(c[2] ** 2 / n_o**2 + (1 - c[2] ** 2) / n_e**2)
        T_o, T_e, R = split(N, N, jnp.asarray(c), 1.0, n_o, n_e)
        np.testing.assert_allclose([T_o, T_e], [0.5 * (1 - ((n_o - 1) / (n_o + 1)) ** 2), 0.5 * (1 - ((n_th - 1) / (n_th + 1)) ** 2)], atol=1e-12)


def test_delta_zero_is_isotropic_fresnel(dtype):
    """Δn = 0: R equals the unpolarised isotropic Fresnel reflectance."""
    N = jnp.asarray([0.0, 0.0, 1.0], dtype)
    c = jnp.asarray([0.2, 0.5, 0.8], dtype)
    for th in [0.0, 0.6, 1.3]:
        d = _dirs(th).astype(dtype)
        T_o, T_e, R = fresnel_split(d, N, c, 1.0, jnp.asarray(1.5, dtype), delta_n=jnp.asarray(0.0, dtype))
        np.testing.assert_allclose(float(R), float(fresnel_dielectric(np.cos(th), 1.0, 1.5).R), atol=2e-6)


def test_projected_error_vs_exact(x64):
    """Measured error of method="projected" vs exact (recorded in
    papers/uniaxial.md): calcite, random axes and azimuths, 400 samples each
    band: max |ΔT_o|, |ΔT_e| ≤ 5e-3 up to 60° and ≤ 2.5e-2 up to 85°."""
    rng = np.random.default_rng(6)
    N = jnp.asarray([0.0, 0.0, 1.0])
    n_o, n_e = CALCITE
    for th_max, bound in [(60.0, 5e-3), (85.0, 2.5e-2)]:
        th = np.radians(rng.uniform(0, th_max, 400))
        phi = rng.uniform(0, 2 * np.pi, 400)
        d = jnp.asarray(np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)], 1))
        c = jnp.asarray(random_unit(rng, 400))
        ex = split_v(d, N, c, 1.0, n_o, n_e)
        pr = split_pv(d, N, c, 1.0, n_o, n_e)
        err = max(float(jnp.max(jnp.abs(ex.T_o - pr.T_o))), float(jnp.max(jnp.abs(ex.T_e - pr.T_e))))
        assert err <= bound, (th_max, err)


exit_raw = jax.jit(functools.partial(fresnel_exit, guard=False), static_argnames=("mode",))


@pytest.mark.parametrize("mode", ["o", "e"])
def test_exit_energy_and_reciprocity(x64, mode):
    """Exit, on the raw fluxes (``guard=False``: before the clamp and
    renormalisation, so the sum is not 1 by construction): T + R_o + R_e = 1
    (Poynting theorem) and each ≥ 0; and by reciprocity (Stokes–Helmholtz) the
    transmittance of the internal wave that leaves along ω equals
    T_{s→mode} + T_{p→mode} = 2 T_mode of entry from −ω (Born & Wolf §1.6),
    an independent solve. The guarded result equals the raw one to rounding."""
    rng = np.random.default_rng(8)
    n_o, n_e = CALCITE
    for w, c, Nf in zip(random_unit(rng, 12), random_unit(rng, 12), random_unit(rng, 12), strict=True):
        w = w if w @ Nf > 0.05 else (-w if -w @ Nf > 0.05 else Nf)
        s, _ = internal_ray_towards(w, Nf, c, 1.0, n_o, n_e, mode=mode)
        raw = exit_raw(s, jnp.asarray(Nf), jnp.asarray(c), n_o, n_e, 1.0, mode=mode)
        np.testing.assert_allclose(float(sum(raw)), 1.0, atol=1e-12)
        assert min(float(x) for x in raw) >= -1e-14
        ent = split(jnp.asarray(-w), jnp.asarray(-Nf), jnp.asarray(c), 1.0, n_o, n_e)
        np.testing.assert_allclose(float(raw.T), 2 * float(ent.T_o if mode == "o" else ent.T_e), atol=1e-10)
        ex = exit_j(s, jnp.asarray(Nf), jnp.asarray(c), n_o, n_e, 1.0, mode)
        np.testing.assert_allclose(np.asarray(ex), np.asarray(raw), atol=1e-14)


@pytest.mark.parametrize("mode", ["o", "e"])
def test_exit_delta_zero_is_polarised_isotropic_fresnel(x64, mode):
    """Δn = 0: an internal o (e) wave is linearly polarised along m × ĉ
    (along m × (m × ĉ)); its raw exit transmittance is the isotropic
    Fresnel mix w_s (1 − R_s) + (1 − w_s)(1 − R_p) with w_s = (Ê·ŝ)² the
    s-share of its field (Born & Wolf §1.5.2, fresnel_dielectric), and the
    reflected total R_o + R_e is w_s R_s + (1 − w_s) R_p."""
    rng = np.random.default_rng(12)
    n_o, n_out = 1.55, 1.0
    N = np.array([0.0, 0.0, 1.0])
    for th in [0.0, 0.2, 0.5, 0.6]:  # 0.6 rad < critical angle asin(1/1.55) = 0.70
        phi = rng.uniform(0, 2 * np.pi)
        s = np.asarray(_dirs(th, phi))
        c = random_unit(rng, 1)[0]
        raw = exit_raw(jnp.asarray(s), jnp.asarray(N), jnp.asarray(c), n_o, None, n_out, mode=mode, delta_n=0.0)
        m = n_o * s
        E = np.cross(m, c) if mode == "o" else np.cross(m, np.cross(m, c))
        E /= np.linalg.norm(E)
        t = m - (m @ N) * N
        u = np.cross(N, t) if np.linalg.norm(t) > 1e-12 else np.cross(N, [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w_s = (E @ u) ** 2
        f = fresnel_dielectric(np.cos(th), n_o, n_out)
        R = w_s * float(f.R_s) + (1 - w_s) * float(f.R_p)
        np.testing.assert_allclose(float(raw.T), 1 - R, atol=1e-12)
        np.testing.assert_allclose(float(raw.R_o + raw.R_e), R, atol=1e-12)


def test_exit_tir_mode_conversion(x64):
    """Beyond the critical angle T = 0 and R_o + R_e = 1; with the axis ∥ N
    there is no o↔e conversion (o ≡ s, e ≡ p by symmetry)."""
    n_o, n_e = CALCITE
    N = jnp.asarray([0.0, 0.0, 1.0])
    s = _dirs(1.0)
    ex = exit_j(s, N, N, n_o, n_e, 1.0, "o")
    np.testing.assert_allclose(np.asarray(ex), [0.0, 1.0, 0.0], atol=1e-12)
    ex = exit_j(s, N, jnp.asarray([0.3, 0.4, 0.5]), n_o, n_e, 1.0, "e")
    np.testing.assert_allclose(float(ex.T), 0.0, atol=1e-15)
    np.testing.assert_allclose(float(ex.R_o + ex.R_e), 1.0, atol=1e-12)


def _probe(d, c, n_o, dn):
    N = jnp.asarray([0.0, 0.0, 1.0], d.dtype)
    a = fresnel_split(d, N, c, 1.0, n_o, delta_n=dn)
    b = fresnel_split(d, N, c, 1.0, n_o, delta_n=dn, method="projected")
    s = d * jnp.asarray([-1.0, -1.0, 1.0], d.dtype)
    e = fresnel_exit(s, N, c, n_o, None, 1.0, "e", delta_n=dn)
    return a.T_o + 2 * a.T_e + 3 * b.T_o + 4 * b.T_e + e.T + 2 * e.R_o


_probe_vg = jax.jit(jax.value_and_grad(_probe, argnums=(0, 1, 2, 3)))


@pytest.mark.parametrize("dn", [0.0, 1e-7, -1e-7, 0.3, -0.3])
def test_finite_values_and_grads(dn):
    """Finite values/grads of both splits and the exit split at normal and
    grazing (89.99°) incidence, axis ∥ and ⟂ the wave normal."""
    for th in [0.0, 0.5, np.radians(89.99)]:
        for c in [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [np.sin(0.5), 0.0, np.cos(0.5)], [0.3, 0.4, 0.5]]:
            v, g = _probe_vg(_dirs(th), jnp.asarray(c), jnp.asarray(1.6), jnp.asarray(dn))
            assert all_finite(v) and all_finite(g), (th, c)


@pytest.mark.slow
def test_grad_vs_fd(x64):
    """Gradient of the exact split w.r.t. (d, axis, n_o, Δn) vs central differences."""
    N = jnp.asarray([0.0, 0.0, 1.0])

    def f(x):
        r = fresnel_split(x[:3], N, x[3:6], 1.0, x[6], delta_n=x[7])
        return r.T_o + 2 * r.T_e

    check_grad(jax.jit(f), np.array([0.5, 0.3, 0.81, 0.3, 0.5, 0.8, 1.6, -0.17]), rtol=1e-6, atol=1e-9)
    # exit o-wave: grads w.r.t. the internal ray and axis
    g = lambda x: fresnel_exit(x[:3], N, x[3:6], 1.6, 1.45, 1.0, "o").T
    check_grad(jax.jit(g), np.array([0.3, 0.2, 0.9, 0.3, 0.5, 0.8]), rtol=1e-6, atol=1e-9)


def _grazing_tir_cases(dtype):
    """Internal rays at 89.99° to the outward normal +z (TIR into n_out = 1
    from n_o = 1.5), rounded to float32 and scaled by 1 ± 3e-7 (slightly
    non-unit, as a float32 caller passes them), × axes × both signs of Δn."""
    th = np.radians(89.99)
    rays, axes, dns = [], [], []
    for dn in [0.3, -0.3, 1e-3, -1e-3, 1e-7, -1e-7]:
        for c in [[0, 0, 1], [1, 0, 0], [0, 1, 0], [1, 1, 1], [np.cos(th), 0, -np.sin(th)]]:
            for scale in [1.0, 1 + 3e-7, 1 - 3e-7]:
                rays.append(np.float32(scale) * np.asarray([np.sin(th), 0.0, np.cos(th)], np.float32))
                axes.append(np.asarray(c, np.float32))
                dns.append(dn)
    f = lambda x: jnp.asarray(np.asarray(x, np.float32), dtype)
    return f(rays), f(axes), f(dns)


def _exit_grazing(s, c, dn, mode):
    N = jnp.asarray([0.0, 0.0, 1.0], s.dtype)
    return fresnel_exit(s, N, c, jnp.asarray(1.5, s.dtype), None, jnp.asarray(1.0, s.dtype), mode, delta_n=dn)


def _exit_grazing_aux(s, c, dn, mode):
    ex = _exit_grazing(s, c, dn, mode)
    return jnp.dot(jnp.stack(ex), jnp.asarray([1.0, 2.0, 3.0], s.dtype)), ex


# one compile per mode: values and gradients together
_exit_grazing_vg = jax.jit(jax.vmap(jax.value_and_grad(_exit_grazing_aux, argnums=(0, 1, 2), has_aux=True), in_axes=(0, 0, 0, None)), static_argnums=3)


@pytest.mark.parametrize("mode", ["o", "e"])
def test_exit_grazing_tir_non_unit_float32_rays(mode):
    """Regression (extremes run: R_e = −1 at 89.99°): float32-rounded,
    slightly non-unit rays under TIR. Energy conservation with no
    transmitted flux under TIR (Born & Wolf §1.5.4): T = 0, R_o + R_e = 1,
    all in [0, 1]; with the axis ∥ N the o/e waves are the s/p waves and
    there is no conversion (R_mode = 1; Lekner 1991). Values/grads finite."""
    dtype = jnp.zeros(()).dtype  # float32, or float64 under JAX_ENABLE_X64=1
    s, c, dn = _grazing_tir_cases(dtype)
    (_, ex), grads = _exit_grazing_vg(s, c, dn, mode)
    r = np.stack([np.asarray(x) for x in ex], 1)
    assert np.isfinite(r).all()
    assert (r >= 0).all() and (r <= 1).all()
    np.testing.assert_allclose(r.sum(1), 1.0, atol=4 * float(jnp.finfo(dtype).eps))
    np.testing.assert_allclose(r[:, 0], 0.0, atol=1e-6)
    axis_n = (np.asarray(c)[:, 0] == 0) & (np.asarray(c)[:, 1] == 0)
    np.testing.assert_allclose(r[axis_n, 1 if mode == "o" else 2], 1.0, atol=1e-6)
    assert all_finite(grads)
