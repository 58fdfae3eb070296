"""Refraction into isotropic and uniaxial media (ordinary and extraordinary waves).

Conventions (``papers/uniaxial.md``): ``d`` is the unit direction
of the incident ray, ``normal`` the unit surface normal pointing INTO the
medium being entered, ``optic_axis`` a vector (normalised here; its sign is
irrelevant). The tangential index vector ``t = n1 (d − (d·N) N)`` is
conserved across the interface; every wave has index vector ``m = t + q N``.
All functions are pure, single-sample and follow the input dtype.

Birefringence travels inside as (n_o, Δn), Δn = n_e − n_o (exact for tiny Δn in
float32); public functions also accept ``n_e`` and convert it once on entry
(:func:`_as_delta_n`). Internal helpers take the dielectric anisotropy
Δ = n_e² − n_o² = Δn (2 n_o + Δn).
"""

from typing import NamedTuple

import jax.numpy as jnp

from .._numerics import safe_normalize, safe_sqrt


class Refracted(NamedTuple):
    """An isotropic (or ordinary) refracted ray.

    - ``direction``: unit direction of the refracted ray (ray ∥ wave normal).
      Where ``valid`` is False (total internal reflection) this is the mirror
      reflection ``d − 2 (d·N) N``.
    - ``cos_t``: cosine between ``direction`` and ``normal`` (0 under TIR).
    - ``valid``: False under total internal reflection.
    """

    direction: jnp.ndarray
    cos_t: jnp.ndarray
    valid: jnp.ndarray


def tangential_index(d, normal, n1):
    """Tangential index vector ``t = n1 (d − (d·N) N)`` (conserved, Snell)."""
    d = jnp.asarray(d)
    normal = jnp.asarray(normal)
    return n1 * (d - jnp.dot(d, normal) * normal)


def _refract_isotropic_from_t(t, d, normal, n2):
    """Isotropic transmitted wave for tangential index ``t``: ``m = t + q N``,
    ``q = sqrt(n2² − |t|²)``."""
    q2 = n2 * n2 - jnp.dot(t, t)
    valid = q2 > 0
    q = safe_sqrt(q2)
    direction = (t + q * normal) / n2
    mirror = d - 2 * jnp.dot(d, normal) * normal
    direction = jnp.where(valid, direction, mirror)
    return Refracted(direction, q / n2, valid)


def refract_ordinary(d, normal, n1, n_o) -> Refracted:
    r"""Snell refraction from an isotropic medium ``n1`` into index ``n_o``.

    Vector Snell law (Born & Wolf §1.5.1):
    $\mathbf t = n_1(\hat d - (\hat d\cdot\hat N)\hat N)$,
    $q = \sqrt{n_o^2 - |\mathbf t|^2}$, $\hat k = (\mathbf t + q\hat N)/n_o$.
    Serves both the ordinary wave of a uniaxial crystal and any isotropic
    interface (``n_o`` = the index entered).

    **Arguments:** ``d`` unit incident direction ``(3,)``; ``normal`` unit
    normal ``(3,)`` pointing into the medium entered (``d·N > 0``); ``n1``
    incident index; ``n_o`` transmitted index.

    **Returns:** :class:`Refracted`; ``valid`` is False iff $|\mathbf t| \ge n_o$
    (TIR, only possible for ``n1 > n_o``).
    """
    d = jnp.asarray(d)
    normal = jnp.asarray(normal)
    t = tangential_index(d, normal, n1)
    return _refract_isotropic_from_t(t, d, normal, jnp.asarray(n_o))


# ---------------------------------------------------------------------------
# Extraordinary wave
# ---------------------------------------------------------------------------


class ExtraordinaryRefraction(NamedTuple):
    """The extraordinary wave transmitted into a uniaxial crystal.

    - ``wave_normal``: unit wave normal k̂_e (in the plane of incidence).
    - ``ray``: unit ray (Poynting, energy) direction ŝ_e; marching and
      attenuation lengths are measured along it.
    - ``n_phase``: phase index n(θ) = |m_e| (θ = angle(k̂_e, optic axis)).
    - ``n_ray``: ray index n(θ) cos ρ = m_e·ŝ_e (optical path per unit
      geometric length along ``ray``).
    - ``valid``: False under total internal reflection of the e-wave (only
      possible when ``n1`` exceeds an index of the crystal); then
      ``wave_normal`` and ``ray`` are the mirror reflection of ``d``.
    """

    wave_normal: jnp.ndarray
    ray: jnp.ndarray
    n_phase: jnp.ndarray
    n_ray: jnp.ndarray
    valid: jnp.ndarray


def _as_delta_n(n_o, n_e, delta_n):
    """Δn = n_e − n_o at the public edge: ``delta_n`` when given (``n_e`` is then
    not used), else from ``n_e`` (the difference is exact for n_e/n_o in [½, 2],
    Sterbenz); None when neither is given (an ordinary-only call)."""
    if delta_n is not None:
        return jnp.asarray(delta_n)
    if n_e is None:
        return None
    return jnp.asarray(n_e) - jnp.asarray(n_o)


def _anisotropy(n_o, delta_n):
    """Δ = n_e² − n_o² = Δn (2 n_o + Δn) from the internal (n_o, Δn)."""
    if delta_n is None:
        raise TypeError("an extraordinary wave needs the birefringence: give n_e or delta_n")
    return delta_n * (2 * n_o + delta_n)


def birefringence_delta(n_o, n_e=None, *, delta_n=None):
    """Δ = n_e² − n_o² as ``Δn (2 n_o + Δn)`` (Δn = n_e − n_o: exact for tiny Δn
    in float32; equal to ``(n_e − n_o)(n_e + n_o)`` when ``n_e`` is given,
    since that difference is exact). ``delta_n`` takes precedence over ``n_e``.
    ``papers/uniaxial.md``, numerical forms."""
    n_o = jnp.asarray(n_o)
    return _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))


def _unit_axis(optic_axis):
    """The unit optic axis (+z where it is the zero vector; sign irrelevant)."""
    return safe_normalize(jnp.asarray(optic_axis))


_safe_unit = safe_normalize


def _e_ray(m, c, n_o, Delta):
    r"""Unit ray (Poynting) direction of the e-wave with index vector ``m``:
    $\hat s \propto \varepsilon\mathbf m = n_o^2\mathbf m + \Delta(\mathbf m\cdot\hat c)\hat c$."""
    return _safe_unit(n_o * n_o * m + Delta * jnp.dot(m, c) * c)


def _e_wave_from_ray(s, c, n_o, Delta):
    r"""Index vector of the e-wave with unit ray ``s`` (inverse of :func:`_e_ray`):
    $\mathbf m = (n_e^2\hat s - \Delta(\hat s\cdot\hat c)\hat c)/\sqrt{n_e^2 - \Delta(\hat s\cdot\hat c)^2}$."""
    n_e2 = n_o * n_o + Delta
    sc = jnp.dot(s, c)
    return (n_e2 * s - Delta * sc * c) / jnp.sqrt(n_e2 - Delta * sc * sc)


def _e_wave(t, side_normal, c, n_o, Delta, mirror):
    """The e-wave with tangential index ``t`` leaving along ``side_normal``
    (refracted or internally reflected): ``(k, s, n_phase, n_ray, valid)``;
    where it does not propagate, ``k`` and ``s`` are ``mirror``."""
    m, valid, _ = e_wave_from_tangent(t, side_normal, c, n_o, Delta)
    n_phase = jnp.sqrt(jnp.dot(m, m))
    s = _e_ray(m, c, n_o, Delta)
    n_ray = jnp.dot(m, s)
    return jnp.where(valid, m / n_phase, mirror), jnp.where(valid, s, mirror), n_phase, n_ray, valid


def _entry(d, normal, optic_axis, n1, n_o, delta_n):
    """Common start of an isotropic → uniaxial face: ``(d, N, n_o, ĉ, Δ, t)``."""
    d = jnp.asarray(d)
    normal = jnp.asarray(normal)
    n_o = jnp.asarray(n_o)
    return d, normal, n_o, _unit_axis(optic_axis), _anisotropy(n_o, delta_n), tangential_index(d, normal, n1)


def e_wave_from_tangent(t, normal, c, n_o, Delta):
    r"""Extraordinary index vector $\mathbf m_e = \mathbf t + q_e \hat N$ leaving
    the interface along ``normal`` (closed form; Lekner 1991; derivation in
    ``papers/uniaxial.md``).

    Solves $\mathbf m^T\varepsilon\mathbf m = n_o^2 n_e^2$ with
    $\varepsilon = n_o^2 I + \Delta\,\hat c\hat c^T$:
    $A q^2 + 2Bq + C = 0$, $a = \mathbf t\cdot\hat c$, $b = \hat N\cdot\hat c$,
    $A = n_o^2 + \Delta b^2$, $B = \Delta a b$,
    $C = n_o^2(|\mathbf t|^2 - n_o^2) + \Delta(a^2 - n_o^2)$,
    $B^2 - AC = n_o^2 R$, $R = A(n_o^2 + \Delta - |\mathbf t|^2) - \Delta a^2$.
    The root with energy flowing along ``normal`` is
    $q_e = (-B + n_o\sqrt R)/A$ (ŝ·N ∝ Aq + B = n_o√R ≥ 0), evaluated without
    cancellation. Same root as Lekner, J. Phys.: Condens. Matter 3, 6121 (1991).

    ``c`` must be a unit vector, ``Delta`` = n_e² − n_o². Returns
    ``(m_e, valid, R)``; ``valid = R > 0`` (False: no propagating e-wave, then
    ``q_e = −B/A``, finite with finite gradients; the ``−C/(B + s)`` form is
    not used there, since it blows up as B → 0 with R < 0).
    Δ = 0 gives the ordinary root $\sqrt{n_o^2 - |t|^2}$.
    """
    n_o2 = n_o * n_o
    a = jnp.dot(t, c)
    b = jnp.dot(normal, c)
    tau2 = jnp.dot(t, t)
    A = n_o2 + Delta * b * b
    B = Delta * a * b
    C = n_o2 * (tau2 - n_o2) + Delta * (a * a - n_o2)
    R = A * ((n_o2 - tau2) + Delta) - Delta * a * a
    valid = R > 0
    s = n_o * safe_sqrt(R)
    # q = (s − B)/A when B ≤ 0, else −C/(B + s) (both exact; no cancellation).
    use_first = (B <= 0) | ~valid
    den2 = jnp.where(use_first, jnp.ones_like(B), B + s)
    den2 = jnp.where(den2 == 0, jnp.ones_like(den2), den2)
    q = jnp.where(use_first, (s - B) / A, -C / den2)
    return t + q * normal, valid, R


def ray_direction(m, optic_axis, n_o, n_e=None, *, delta_n=None):
    r"""Unit ray (Poynting) direction of an e-wave with index vector ``m``:
    $\hat s \propto \varepsilon\mathbf m = n_o^2\mathbf m + \Delta(\mathbf m\cdot\hat c)\hat c$
    (normal to the index ellipsoid; Born & Wolf §15.3)."""
    n_o = jnp.asarray(n_o)
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    return _e_ray(jnp.asarray(m), _unit_axis(optic_axis), n_o, Delta)


def refract_extraordinary(d, normal, optic_axis, n1, n_o, n_e=None, *, delta_n=None) -> ExtraordinaryRefraction:
    r"""Extraordinary wave refracted from isotropic ``n1`` into a uniaxial crystal.

    Closed form for any optic-axis orientation and either sign of Δn
    (:func:`e_wave_from_tangent`, Lekner 1991), transmitted root chosen by
    energy flow; ray $\hat s_e \propto n_o^2\mathbf m_e + \Delta(\mathbf m_e\cdot\hat c)\hat c$
    (Born & Wolf §15.3); $n_{ray} = \mathbf m_e\cdot\hat s_e$ (Veiras et al. 2010).

    **Arguments:** ``d`` unit incident direction; ``normal`` unit normal into
    the crystal; ``optic_axis`` (normalised here, sign irrelevant); ``n1``
    incident index; ``n_o``, ``n_e`` principal indices. Keyword ``delta_n``:
    Δn = n_e − n_o; when given it defines n_e = n_o + Δn and Δ (exact for tiny
    Δn in float32) and ``n_e`` may be None.

    **Returns:** :class:`ExtraordinaryRefraction`. Δn = 0 reproduces
    :func:`refract_ordinary`; values and gradients stay finite for k̂ ∥ c,
    normal and grazing incidence.
    """
    d, normal, n_o, c, Delta, t = _entry(d, normal, optic_axis, n1, n_o, _as_delta_n(n_o, n_e, delta_n))
    mirror = d - 2 * jnp.dot(d, normal) * normal
    return ExtraordinaryRefraction(*_e_wave(t, normal, c, n_o, Delta, mirror))


def extraordinary_index(theta, n_o, n_e=None, *, delta_n=None):
    r"""Phase index of the e-wave whose wave normal makes angle ``theta`` (rad)
    with the optic axis: $1/n^2 = \cos^2\theta/n_o^2 + \sin^2\theta/n_e^2$, i.e.
    $n(\theta) = n_o n_e/\sqrt{n_o^2 + \Delta\cos^2\theta}$ (Born & Wolf §15.3;
    Yariv & Yeh, *Optical Waves in Crystals* (1984) ch. 4). ``theta`` is the WAVE-NORMAL angle, not the ray angle."""
    c = jnp.cos(jnp.asarray(theta))
    return extraordinary_index_cos2(c * c, n_o, delta_n=_as_delta_n(n_o, n_e, delta_n))


def extraordinary_index_cos2(cos2_theta, n_o, n_e=None, *, delta_n=None):
    r"""$n(\theta) = n_o n_e/\sqrt{n_o^2 + \Delta\cos^2\theta}$ from
    $\cos^2\theta = (\hat k\cdot\hat c)^2$ (no explicit angle)."""
    n_o = jnp.asarray(n_o)
    delta_n = _as_delta_n(n_o, n_e, delta_n)
    Delta = _anisotropy(n_o, delta_n)
    return n_o * (n_o + delta_n) / jnp.sqrt(n_o * n_o + Delta * cos2_theta)


def walkoff_angle(theta, n_o, n_e=None, *, delta_n=None):
    r"""Signed walk-off ρ = θ − ψ between wave normal and ray for a wave normal
    at ``theta`` (rad) to the axis:
    $\tan\rho = \Delta\sin\theta\cos\theta/(n_e^2\cos^2\theta + n_o^2\sin^2\theta)$
    (Born & Wolf §15.3 via $\tan\psi = (n_o^2/n_e^2)\tan\theta$; Boyd,
    *Nonlinear Optics* §2.3). ρ > 0 (ray nearer the axis) for positive crystals,
    ρ < 0 for negative ones (calcite); |ρ| is largest at tan θ = n_e/n_o with
    tan ρ_max = |Δ|/(2 n_o n_e)."""
    theta = jnp.asarray(theta)
    n_o = jnp.asarray(n_o)
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.arctan2(Delta * s * c, n_o * n_o + Delta * c * c)


def walkoff_tan_cos2(cos2_theta, n_o, n_e=None, *, delta_n=None):
    r"""$\tan\rho$ for $0 \le \theta \le \pi/2$ from $\cos^2\theta$ only:
    $\Delta\sqrt{\cos^2\theta(1-\cos^2\theta)}/(n_o^2 + \Delta\cos^2\theta)$
    (sign of Δ; finite gradient at θ = 0 and π/2)."""
    n_o = jnp.asarray(n_o)
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    return Delta * safe_sqrt(cos2_theta * (1 - cos2_theta)) / (n_o * n_o + Delta * cos2_theta)


def walkoff_between(wave_normal, ray):
    """Unsigned angle between a wave normal and a ray, ``atan2(|k×s|, k·s)``
    (exact for tiny angles, unlike ``acos``)."""
    k = jnp.asarray(wave_normal)
    s = jnp.asarray(ray)
    x = jnp.cross(k, s)
    return jnp.arctan2(safe_sqrt(jnp.dot(x, x)), jnp.dot(k, s))


def wave_from_ray(ray, optic_axis, n_o, n_e=None, *, delta_n=None):
    r"""Index vector $\mathbf m$ of the e-wave whose ray direction is ``ray``
    (inverse of :func:`ray_direction`; Born & Wolf §15.3, ray ellipsoid):
    $\mathbf m = (n_e^2\hat s - \Delta(\hat s\cdot\hat c)\hat c)/\sqrt{n_e^2 - \Delta(\hat s\cdot\hat c)^2}$,
    i.e. $n_o n_e\,\eta\hat s/\sqrt{\hat s^T\eta\hat s}$ with $\eta = \varepsilon^{-1}$.
    ``|m|`` is the phase index and ``m·ŝ`` the ray index."""
    n_o = jnp.asarray(n_o)
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    return _e_wave_from_ray(jnp.asarray(ray), _unit_axis(optic_axis), n_o, Delta)


def ray_index(ray, optic_axis, n_o, n_e=None, *, delta_n=None):
    r"""Ray index along a unit e-ray at angle ψ to the axis:
    $n_{ray} = \sqrt{n_o^2\cos^2\psi + n_e^2\sin^2\psi} = \sqrt{n_e^2 - \Delta\cos^2\psi}$
    (Veiras et al., Appl. Opt. 49, 2769 (2010), eq. 9)."""
    s = jnp.asarray(ray)
    c = _unit_axis(optic_axis)
    n_o = jnp.asarray(n_o)
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    sc = jnp.dot(s, c)
    return jnp.sqrt(n_o * n_o + Delta * (1 - sc * sc))
