"""Fresnel coefficients: isotropic dielectric interface (Born & Wolf §1.5) and
the exact isotropic ↔ uniaxial boundary solve (Berreman 1972; Yeh 1979;
Lekner 1991).

Single-sample, dtype-generic functions; callers vmap. Birefringence is
converted once on entry to (n_o, Δn); derivations in ``papers/uniaxial.md`` §2.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import any_perpendicular, safe_div, safe_normalize, safe_sqrt
from .uniaxial import (
    _anisotropy,
    _as_delta_n,
    _entry,
    _safe_unit,
    _unit_axis,
    e_wave_from_tangent,
)


class FresnelDielectric(NamedTuple):
    """Power reflectances at an isotropic dielectric interface.

    - ``R_s``, ``R_p``: reflectance for s (TE) and p (TM) polarisation.
    - ``R``: unpolarised reflectance ½(R_s + R_p); transmittance is ``1 − R``.
    - ``cos_t``: cosine of the refraction angle (0 under TIR).
    - ``tir``: True under total internal reflection (then R_s = R_p = R = 1).
    """

    R_s: jnp.ndarray
    R_p: jnp.ndarray
    R: jnp.ndarray
    cos_t: jnp.ndarray
    tir: jnp.ndarray


def fresnel_dielectric(cos_i, n1, n2) -> FresnelDielectric:
    r"""Unpolarised Fresnel reflectance from index ``n1`` into index ``n2``.

    Snell: $n_1 \sin\theta_i = n_2 \sin\theta_t$, and (Born & Wolf §1.5.2)

    $r_s = \frac{n_1\cos\theta_i - n_2\cos\theta_t}{n_1\cos\theta_i + n_2\cos\theta_t}$,
    $r_p = \frac{n_2\cos\theta_i - n_1\cos\theta_t}{n_2\cos\theta_i + n_1\cos\theta_t}$,
    $R_{s,p} = r_{s,p}^2$, $R = (R_s + R_p)/2$.

    **Arguments:**

    - ``cos_i``: cosine of the incidence angle, in ``[0, 1]`` (its absolute
      value is used).
    - ``n1``, ``n2``: refractive indices of the incident and transmission media.

    **Returns:** :class:`FresnelDielectric`. Under TIR
    ($(n_1/n_2)^2 \sin^2\theta_i \ge 1$) all reflectances are exactly 1 and
    ``cos_t = 0``; values and gradients stay finite everywhere (double-where).
    """
    cos_i = jnp.abs(jnp.asarray(cos_i))
    n1 = jnp.asarray(n1)
    n2 = jnp.asarray(n2)
    sin2_i = jnp.maximum(1 - cos_i * cos_i, 0)
    eta = n1 / n2
    cos2_t = 1 - eta * eta * sin2_i
    tir = cos2_t <= 0
    cos_t = safe_sqrt(cos2_t)
    a_s, b_s = n1 * cos_i, n2 * cos_t
    a_p, b_p = n2 * cos_i, n1 * cos_t
    # Denominators vanish only at grazing incidence onto the critical angle:
    # there |r| = 1, which the fallback returns.
    r_s = safe_div(a_s - b_s, a_s + b_s, 1.0)
    r_p = safe_div(a_p - b_p, a_p + b_p, 1.0)
    one = jnp.ones_like(cos2_t)
    R_s = jnp.where(tir, one, r_s * r_s)
    R_p = jnp.where(tir, one, r_p * r_p)
    return FresnelDielectric(R_s, R_p, 0.5 * (R_s + R_p), cos_t, tir)


# ---------------------------------------------------------------------------
# Isotropic ↔ uniaxial interface: exact boundary solve and a cheap model
# ---------------------------------------------------------------------------


class FresnelSplit(NamedTuple):
    """Energy split of light entering a uniaxial crystal (fractions of the
    incident normal power flux): ``T_o`` into the ordinary wave, ``T_e`` into
    the extraordinary wave, ``R`` reflected. Unpacks as ``(T_o, T_e, R)``."""

    T_o: jnp.ndarray
    T_e: jnp.ndarray
    R: jnp.ndarray


class FresnelExit(NamedTuple):
    """Energy split of an internal o/e wave at a crystal → isotropic face:
    ``T`` transmitted (s + p), ``R_o`` and ``R_e`` reflected into the internal
    o and e waves. Unpacks as ``(T, R_o, R_e)``."""

    T: jnp.ndarray
    R_o: jnp.ndarray
    R_e: jnp.ndarray


def _cplx(x):
    x = jnp.asarray(x)
    return jax.lax.complex(x, jnp.zeros_like(x))


def _csqrt(x):
    """Principal-branch sqrt of a real argument as a complex number
    (i√|x| for x < 0: the evanescent wave decaying along the side normal)."""
    r = safe_sqrt(jnp.abs(x))
    z = jnp.zeros_like(r)
    return jnp.where(x >= 0, jax.lax.complex(r, z), jax.lax.complex(z, r))


def _cunit(v):
    """Complex vector scaled to unit Hermitian norm (zero-safe)."""
    n2 = jnp.sum(jnp.real(v * jnp.conj(v)))
    ok = n2 > 0
    return v / _cplx(jnp.where(ok, jnp.sqrt(jnp.where(ok, n2, 1)), 1))


def _perp_unit(x, normal):
    """``x/|x|`` or, where ``x = 0``, some unit vector ⟂ ``normal``."""
    return safe_normalize(x, fallback=any_perpendicular(normal))


def _degenerate_safe_axis(m_real, c, normal):
    """The optic axis, or (where the wave normal is ∥ c and the o/e
    polarisations are undefined) a vector ⟂ ``m`` that makes any orthonormal
    pair a valid o/e basis (the modes are degenerate there)."""
    x = jnp.cross(m_real, c)
    ok = jnp.dot(x, x) > 1e-12 * jnp.dot(m_real, m_real)
    return jnp.where(ok, c, any_perpendicular(_safe_unit(m_real)))


def _uniaxial_modes(t, side_normal, c, n_o, Delta, q_o=None, q_e=None):
    """Complex (m, E) of the o and e waves with tangential index ``t`` leaving
    along ``side_normal`` (propagating: energy along it; evanescent: decaying).

    ``q_o`` / ``q_e``: a known real normal component of a propagating o / e
    wave (e.g. the incident wave, or its mirror), used instead of the root
    from ``t``; near grazing incidence that root is dominated by rounding
    (q² ≪ ε |t|²) and may even come out evanescent."""
    n_o2 = n_o * n_o
    n_e2 = n_o2 + Delta
    tau2 = jnp.dot(t, t)
    tc, Nc = _cplx(t), _cplx(side_normal)
    # ordinary: q = √(n_o² − τ²)
    q_oc = _csqrt(n_o2 - tau2) if q_o is None else _cplx(q_o)
    m_o = tc + q_oc * Nc
    # extraordinary: §1.3 root; complex conjugate pair when R < 0
    a, b = jnp.dot(t, c), jnp.dot(side_normal, c)
    A = n_o2 + Delta * b * b
    if q_e is None:
        m_e_real, valid_e, R = e_wave_from_tangent(t, side_normal, c, n_o, Delta)
        q_ev = jax.lax.complex(-Delta * a * b / A, n_o * safe_sqrt(-R) / A)
        m_e = jnp.where(valid_e, _cplx(m_e_real), tc + q_ev * Nc)
    else:
        m_e = tc + _cplx(q_e) * Nc
    ce_o = _cplx(_degenerate_safe_axis(jnp.real(m_o), c, side_normal))
    ce_e = _cplx(_degenerate_safe_axis(jnp.real(m_e), c, side_normal))
    E_o = _cunit(jnp.cross(m_o, ce_o))
    # e: D ∝ m × (m × c) = m (m·c) − c (m·m);  E = η D,  η = I/n_o² − Δ/(n_o² n_e²) c cᵀ
    D_e = m_e * jnp.dot(m_e, ce_e) - ce_e * jnp.dot(m_e, m_e)
    cc = _cplx(c)
    E_e = _cunit(D_e / _cplx(n_o2) - _cplx(Delta / (n_o2 * n_e2)) * jnp.dot(D_e, cc) * cc)
    return (m_o, E_o), (m_e, E_e)


def _isotropic_modes(t, side_normal, s_hat, n, q=None):
    """Complex (m, E_s), (m, E_p) of isotropic waves leaving along side_normal
    (``q``: known real normal component, e.g. the mirror of the incident wave,
    avoids the cancellation in √(n² − τ²) near grazing incidence)."""
    q = _csqrt(n * n - jnp.dot(t, t)) if q is None else _cplx(q)
    m = _cplx(t) + q * _cplx(side_normal)
    E_s = _cplx(s_hat)
    E_p = _cunit(jnp.cross(m, E_s))
    return (m, E_s), (m, E_p)


def _flux(m, E, normal):
    """Normal component of Re(E × H*), H = m × E (common factors dropped)."""
    H = jnp.cross(m, E)
    return jnp.real(jnp.dot(jnp.cross(E, jnp.conj(H)), _cplx(normal)))


def _tangential(m, E, u, v):
    """Tangential (E_u, E_v, H_u, H_v) of a mode, H = m × E."""
    H = jnp.cross(m, E)
    return jnp.dot(E, u), jnp.dot(E, v), jnp.dot(H, u), jnp.dot(H, v)


def _solve2(M00, M01, M10, M11, b0, b1):
    """Cramer's rule for a complex 2×2 system (no linalg primitive: cheap to
    compile and differentiate)."""
    det = M00 * M11 - M01 * M10
    det = jnp.where(det == 0, jnp.ones_like(det), det)
    return (b0 * M11 - M01 * b1) / det, (M00 * b1 - b0 * M10) / det


def fresnel_split(d, normal, optic_axis, n1, n_o, n_e=None, *, delta_n=None, method="exact") -> FresnelSplit:
    r"""Unpolarised energy split ``(T_o, T_e, R)`` at an isotropic → uniaxial face.

    ``method="exact"`` (default): boundary-value solve (Berreman 1972 / Yeh
    1979 4×4 formalism; Lekner, J. Phys.: Condens. Matter 3, 6121 (1991)) for
    s- and p-polarised incident light with reflected s, p and transmitted o,
    e modes (o: $E \propto \mathbf m_o\times\hat c$; e:
    $E = \eta\,\mathbf m_e\times(\mathbf m_e\times\hat c)$), continuity of
    tangential $\mathbf E$ and $\mathbf H = \mathbf m\times\mathbf E$; energy
    fractions are normal Poynting fluxes; unpolarised
    $T_o = \frac12(T_{s\to o} + T_{p\to o})$ etc. (Lekner 1991; derivation in ``papers/uniaxial.md``).
    $R + T_o + T_e = 1$ to rounding. Evanescent modes (entry from a denser
    medium) carry no flux; under TIR of both, R = 1.

    ``method="projected"``: our cheap model (``papers/uniaxial.md``): isotropic
    Fresnel with n_o (o) and n(θ) (e), each weighting T_s and T_p by the
    squared projection of its polarisation on the s direction; R = 1 − T_o − T_e.
    Measured error vs exact in papers/uniaxial.md.

    Where k̂ ∥ c the o/e split is ambiguous (degenerate modes); any valid
    basis is used. Grazing incidence (zero incident flux) returns R = 1.
    """
    n1 = jnp.asarray(n1)
    d, N, n_o, c, Delta, t = _entry(d, normal, optic_axis, n1, n_o, _as_delta_n(n_o, n_e, delta_n))
    s_hat = _perp_unit(jnp.cross(d, N), N)
    if method == "exact":
        # Tangential E, H continuity with the isotropic incident side
        # eliminated: for a wave with normal index component q in index n,
        # s: H_v = q E_u;  p: H_u = −(n²/q) E_v  (u = ŝ⊥, v = N × u). Then
        # q1 E_u + H_v = 2 q1 i_s and n1² E_v − q1 H_u = 2 q1 n1 i_p for the
        # transmitted total; transmitted amplitudes a_k = q1 ã_k.
        q1 = n1 * jnp.dot(d, N)
        u = s_hat
        v = jnp.cross(N, u)
        uc, vc = _cplx(u), _cplx(v)
        (m_o, E_o), (m_e, E_e) = _uniaxial_modes(t, N, c, n_o, Delta)
        q1c, n1c = _cplx(q1), _cplx(n1)
        to = _tangential(m_o, E_o, uc, vc)
        te = _tangential(m_e, E_e, uc, vc)
        M00, M01 = q1c * to[0] + to[3], q1c * te[0] + te[3]
        M10, M11 = n1c * n1c * to[1] - q1c * to[2], n1c * n1c * te[1] - q1c * te[2]
        f_o, f_e = _flux(m_o, E_o, N), _flux(m_e, E_e, N)
        two = _cplx(2 * jnp.ones_like(q1))
        zero = jnp.zeros_like(two)
        T_o = T_e = R = 0
        for i_s, i_p in [(1, 0), (0, 1)]:
            ao, ae = _solve2(M00, M01, M10, M11, two * i_s, two * n1c * i_p)
            T_o = T_o + q1 * jnp.real(ao * jnp.conj(ao)) * f_o
            T_e = T_e + q1 * jnp.real(ae * jnp.conj(ae)) * f_e
            # reflected amplitudes from the totals: r_s = E_u − i_s, r_p = −H_u/n1 − i_p
            r_s = q1c * (ao * to[0] + ae * te[0]) - (two * 0.5 if i_s else zero)
            r_p = -q1c * (ao * to[2] + ae * te[2]) / n1c - (two * 0.5 if i_p else zero)
            R = R + jnp.real(r_s * jnp.conj(r_s) + r_p * jnp.conj(r_p))
        return FresnelSplit(0.5 * T_o, 0.5 * T_e, 0.5 * R)
    if method == "projected":
        cos_i = jnp.dot(d, N)
        m_e, valid_e, _ = e_wave_from_tangent(t, N, c, n_o, Delta)
        n_th = jnp.sqrt(jnp.dot(m_e, m_e))
        m_o = t + safe_sqrt(n_o * n_o - jnp.dot(t, t)) * N
        c_o = _degenerate_safe_axis(m_o, c, N)
        c_e = _degenerate_safe_axis(m_e, c, N)
        E_o = _safe_unit(jnp.cross(m_o, c_o))
        D_e = _safe_unit(jnp.cross(m_e, jnp.cross(m_e, c_e)))
        w_o = jnp.dot(E_o, s_hat) ** 2
        w_e = jnp.dot(D_e, s_hat) ** 2
        fo = fresnel_dielectric(cos_i, n1, n_o)
        fe = fresnel_dielectric(cos_i, n1, n_th)
        T_o = 0.5 * (w_o * (1 - fo.R_s) + (1 - w_o) * (1 - fo.R_p))
        T_e = 0.5 * (w_e * (1 - fe.R_s) + (1 - w_e) * (1 - fe.R_p))
        T_e = jnp.where(valid_e, T_e, 0.0)
        return FresnelSplit(T_o, T_e, 1 - T_o - T_e)
    raise ValueError(f"method must be 'exact' or 'projected', got {method!r}")


def fresnel_exit(ray, normal_out, optic_axis, n_o, n_e, n_out, mode, *, delta_n=None, method="exact", guard=True) -> FresnelExit:
    r"""Energy split ``(T, R_o, R_e)`` of an internal o/e wave at a crystal →
    isotropic (``n_out``) face; ``normal_out`` points out of the crystal.

    ``method="exact"``: the same boundary solve as :func:`fresnel_split` with
    the roles swapped (incident o or e with field from
    :func:`~birefjax.optics.exit.internal_index_vector`, reflected o and e
    along the inward normal, transmitted s and p); fluxes normal to the face.
    ``T + R_o + R_e = 1`` by the Poynting theorem (the solve does not impose
    it: ``guard=False`` returns the raw fluxes, which the tests check); an
    evanescent (TIR or "inhibited") mode carries 0.
    ``ray`` and ``normal_out`` are normalised here. With ``guard=True``
    (default) each fraction is clamped to ≥ 0 and the three rescaled to sum
    to 1 as a last guard against rounding (all in ``[0, 1]``); values and
    gradients stay finite, also under TIR at grazing incidence. Grazing exit
    (zero incident flux) returns all the energy reflected into the incident
    mode (both settings).
    The internal wave is a single linear eigen-polarisation, so no
    polarisation average is taken.

    ``method="isotropic"``: documented approximation — unpolarised isotropic
    Fresnel from the mode's phase index $|\mathbf m|$ at the wave-normal
    incidence angle, all reflection returned into the same mode.
    """
    from .exit import _check_mode, internal_index_vector

    _check_mode(mode)
    # Normalised on entry: a ray rounded to float32 is non-unit by ~1e-7,
    # which near grazing incidence exceeds cos²θ (89.99°: 3e-8).
    s = _safe_unit(jnp.asarray(ray))
    N = _safe_unit(jnp.asarray(normal_out))
    n_o = jnp.asarray(n_o)
    n_out = jnp.asarray(n_out)
    c = _unit_axis(optic_axis)
    delta_n = _as_delta_n(n_o, n_e, delta_n)
    Delta = _anisotropy(n_o, delta_n)
    m = internal_index_vector(s, c, n_o, mode=mode, delta_n=delta_n)
    q_i = jnp.dot(m, N)
    t = m - q_i * N
    if method == "isotropic":
        n_m = jnp.sqrt(jnp.dot(m, m))
        f = fresnel_dielectric(jnp.dot(m, N) / n_m, n_m, n_out)
        zero = jnp.zeros_like(f.R)
        return FresnelExit(1 - f.R, f.R if mode == "o" else zero, f.R if mode == "e" else zero)
    if method != "exact":
        raise ValueError(f"method must be 'exact' or 'isotropic', got {method!r}")
    # incident wave travels along N with the known normal component q_i (not
    # re-solved from t: near grazing that root is pure rounding); the
    # reflected wave of the same mode leaves along −N with q_o' = q_i (o) or,
    # by Vieta on A q² + 2 B q + C = 0, q_e' = q_i + 2B/A (e; B = Δ (t·c)(N·c),
    # A = n_o² + Δ (N·c)²). The converted mode is solved from t.
    if mode == "o":
        (m_i, E_i), _ = _uniaxial_modes(t, N, c, n_o, Delta, q_o=q_i)
        (m_ro, E_ro), (m_re, E_re) = _uniaxial_modes(t, -N, c, n_o, Delta, q_o=q_i)
    else:
        b = jnp.dot(N, c)
        q_r = q_i + 2 * Delta * jnp.dot(t, c) * b / (n_o * n_o + Delta * b * b)
        _, (m_i, E_i) = _uniaxial_modes(t, N, c, n_o, Delta, q_e=q_i)
        (m_ro, E_ro), (m_re, E_re) = _uniaxial_modes(t, -N, c, n_o, Delta, q_e=q_r)
    u = _perp_unit(jnp.cross(N, t), N)
    v = jnp.cross(N, u)
    uc, vc = _cplx(u), _cplx(v)
    # transmitted s, p in n_out eliminated: H_v − q E_u = 0, n² E_v + q H_u = 0
    q = _csqrt(n_out * n_out - jnp.dot(t, t))
    n2c = _cplx(n_out * n_out)

    def rows(m, E):
        Eu, Ev, Hu, Hv = _tangential(m, E, uc, vc)
        return Hv - q * Eu, n2c * Ev + q * Hu

    ri, ro, re = rows(m_i, E_i), rows(m_ro, E_ro), rows(m_re, E_re)
    r_o, r_e = _solve2(ro[0], re[0], ro[1], re[1], -ri[0], -ri[1])
    ti, to, te = (_tangential(*x, uc, vc) for x in [(m_i, E_i), (m_ro, E_ro), (m_re, E_re)])
    a_s = ti[0] + r_o * to[0] + r_e * te[0]
    a_p = -(ti[2] + r_o * to[2] + r_e * te[2]) / _cplx(n_out)
    f_inc = _flux(m_i, E_i, N)
    ok = f_inc > 0
    f_inc = jnp.where(ok, f_inc, 1)
    T = jnp.real(q) * jnp.real(a_s * jnp.conj(a_s) + a_p * jnp.conj(a_p)) / f_inc
    R_o = jnp.real(r_o * jnp.conj(r_o)) * _flux(m_ro, E_ro, -N) / f_inc
    R_e = jnp.real(r_e * jnp.conj(r_e)) * _flux(m_re, E_re, -N) / f_inc
    if not guard:
        return FresnelExit(
            jnp.where(ok, T, 0.0),
            jnp.where(ok, R_o, 1.0 if mode == "o" else 0.0),
            jnp.where(ok, R_e, 1.0 if mode == "e" else 0.0),
        )
    # Last guard (changes only rounding-level values): negative parts are
    # clamped to 0 and the three renormalised to sum to exactly 1.
    T, R_o, R_e = (jnp.maximum(x, 0) for x in (T, R_o, R_e))
    total = T + R_o + R_e
    ok = ok & (total > 0)
    total = jnp.where(ok, total, 1)
    return FresnelExit(
        jnp.where(ok, T / total, 0.0),
        jnp.where(ok, R_o / total, 1.0 if mode == "o" else 0.0),
        jnp.where(ok, R_e / total, 1.0 if mode == "e" else 0.0),
    )
