"""Leaving a uniaxial crystal: exit refraction, internal reflection, reciprocity.

Conventions as in :mod:`birefjax.optics.uniaxial`: ``ray`` is the unit ray
(energy) direction of the internal o- or e-wave travelling towards the face;
``normal_out`` is the unit face normal pointing OUT of the crystal, i.e. into
the medium being entered (``ray·normal_out > 0``). ``mode`` is the Python
string ``"o"`` or ``"e"`` (static). Exit and internal reflection by phase
matching (Beyerle & McDermid, Appl. Opt. 37, 7947 (1998)). Birefringence is
converted once on entry to (n_o, Δn) (:mod:`birefjax.optics.uniaxial`); the
internal calls pass ``delta_n=``.
"""

from typing import NamedTuple

import jax.numpy as jnp

from .._numerics import safe_sqrt
from .uniaxial import (
    Refracted,
    _anisotropy,
    _as_delta_n,
    _e_wave,
    _e_wave_from_ray,
    _refract_isotropic_from_t,
    _safe_unit,
    _unit_axis,
    refract_extraordinary,
    refract_ordinary,
)


def _check_mode(mode):
    if mode not in ("o", "e"):
        raise ValueError(f"mode must be 'o' or 'e', got {mode!r}")


def internal_index_vector(ray, optic_axis, n_o, n_e=None, *, mode, delta_n=None):
    r"""Index vector $\mathbf m$ of an internal wave from its ray direction.

    o: $\mathbf m = n_o\hat s$. e: the inverse ray → wave map (Born & Wolf §15.3, ray ellipsoid)
    $\mathbf m = (n_e^2\hat s - \Delta(\hat s\cdot\hat c)\hat c)/\sqrt{n_e^2 - \Delta(\hat s\cdot\hat c)^2}$
    (the role of Stavroudis' (1962) "fictive ordinary ray": same tangential
    component, hence the same exit direction)."""
    _check_mode(mode)
    s = jnp.asarray(ray)
    n_o = jnp.asarray(n_o)
    if mode == "o":
        return n_o * s
    Delta = _anisotropy(n_o, _as_delta_n(n_o, n_e, delta_n))
    return _e_wave_from_ray(s, _unit_axis(optic_axis), n_o, Delta)


def exit_direction(ray, normal_out, optic_axis, n_o, n_e, n_out, mode, *, delta_n=None) -> Refracted:
    r"""Direction of an internal o/e ray after refraction into isotropic ``n_out``.

    Phase matching: $\mathbf t = \mathbf m - (\mathbf m\cdot\hat N)\hat N$ with
    $\mathbf m$ from :func:`internal_index_vector`, then
    $\hat d_{out} = (\mathbf t + \sqrt{n_{out}^2 - |\mathbf t|^2}\,\hat N)/n_{out}$
    (Beyerle & McDermid 1998). ``valid`` is False under TIR ($|\mathbf t| \ge n_{out}$);
    for the e-ray the critical angle depends on the full 3-D ray direction.
    Where not valid, ``direction`` is the mirror image of ``ray`` (a finite
    placeholder; use :func:`reflect_internal` for the reflected waves).
    """
    s = jnp.asarray(ray)
    N = jnp.asarray(normal_out)
    m = internal_index_vector(s, optic_axis, n_o, mode=mode, delta_n=_as_delta_n(n_o, n_e, delta_n))
    t = m - jnp.dot(m, N) * N
    return _refract_isotropic_from_t(t, s, N, jnp.asarray(n_out))


def exit_ordinary(ray, normal_out, n_o, n_out) -> Refracted:
    """Exit of an internal ordinary (or isotropic) ray: Snell with ``n_o → n_out``."""
    return refract_ordinary(ray, normal_out, n_o, n_out)


def exit_extraordinary(ray, normal_out, optic_axis, n_o, n_e, n_out, *, delta_n=None) -> Refracted:
    """Exit of an internal extraordinary ray (:func:`exit_direction` with mode "e")."""
    return exit_direction(ray, normal_out, optic_axis, n_o, None, n_out, "e", delta_n=_as_delta_n(n_o, n_e, delta_n))


class InternalReflection(NamedTuple):
    """A wave reflected inside the crystal.

    - ``wave_normal``: unit wave normal of the reflected wave.
    - ``ray``: unit ray (energy) direction of the reflected wave.
    - ``n_phase``: its phase index |m|.
    - ``valid``: False where that reflected mode does not propagate
      ("inhibited" reflection, e.g. reflected o when |t| > n_o).
    """

    wave_normal: jnp.ndarray
    ray: jnp.ndarray
    n_phase: jnp.ndarray
    valid: jnp.ndarray


def reflect_internal(ray, normal_out, optic_axis, n_o, n_e=None, *, mode_in, mode_out, delta_n=None) -> InternalReflection:
    r"""Reflection of an internal o/e ray at a face (outward normal ``normal_out``)
    into the reflected ``mode_out`` wave.

    The reflected wave keeps the tangential index $\mathbf t$ of the incident
    one and leaves along $\hat N_{in} = -\hat N_{out}$: reflected o
    $\mathbf m = \mathbf t + \sqrt{n_o^2 - |\mathbf t|^2}\hat N_{in}$ (absent if
    $|\mathbf t| > n_o$); reflected e the energy-flow root of §1.3 with
    $(\mathbf t, \hat N_{in})$ (Beyerle & McDermid 1998; "inhibited" reflection:
    Simon & Echarri, "Inhibited reflection in uniaxial crystals"). An incident wave generally
    feeds both reflected modes; call once per ``mode_out``. ``ray`` and
    ``normal_out`` are normalised here. Where not valid, ``wave_normal`` and
    ``ray`` are the mirror image of ``ray`` and ``n_phase`` is the incident
    wave's phase index (finite placeholders, finite gradients).
    """
    _check_mode(mode_out)
    s = _safe_unit(jnp.asarray(ray))
    N_out = _safe_unit(jnp.asarray(normal_out))
    N_in = -N_out
    n_o = jnp.asarray(n_o)
    delta_n = _as_delta_n(n_o, n_e, delta_n)
    m_in = internal_index_vector(s, optic_axis, n_o, mode=mode_in, delta_n=delta_n)
    t = m_in - jnp.dot(m_in, N_out) * N_out
    mirror = s - 2 * jnp.dot(s, N_out) * N_out
    if mode_out == "o":
        q2 = n_o * n_o - jnp.dot(t, t)
        valid = q2 > 0
        k = ray_r = jnp.where(valid, (t + safe_sqrt(q2) * N_in) / n_o, mirror)
        n_phase = n_o * jnp.ones_like(q2)
    else:
        k, ray_r, n_phase, _, valid = _e_wave(t, N_in, _unit_axis(optic_axis), n_o, _anisotropy(n_o, delta_n), mirror)
    n_phase = jnp.where(valid, n_phase, jnp.sqrt(jnp.dot(m_in, m_in)))
    return InternalReflection(k, ray_r, n_phase, valid)


def internal_ray_towards(omega, normal_out, optic_axis, n_out, n_o, n_e=None, *, mode, delta_n=None):
    r"""The internal o/e ray that leaves the face along external direction ``omega``.

    Reciprocity (Stokes–Helmholtz): refract the reversed direction $-\omega$
    into the crystal (inward normal $-\hat N_{out}$) and reverse the ray:
    $\hat s = -\hat s_{mode}(-\omega)$. Returns ``(ray, valid)``; the camera leg
    of single scattering needs only this. ``omega·normal_out > 0``.
    """
    _check_mode(mode)
    w = jnp.asarray(omega)
    N_in = -jnp.asarray(normal_out)
    if mode == "o":
        r = refract_ordinary(-w, N_in, n_out, n_o)
        return -r.direction, r.valid
    r = refract_extraordinary(-w, N_in, optic_axis, n_out, n_o, delta_n=_as_delta_n(n_o, n_e, delta_n))
    return -r.ray, r.valid
