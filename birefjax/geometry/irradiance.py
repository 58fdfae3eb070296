"""Light arriving at mesh samples: direction, visibility, cosine and irradiance.

Geometry only. For sample ``i`` at ``x_i`` with outward normal ``n_i`` and a
light seen in unit direction ``ω`` (towards the light),
:func:`incidence_at_samples` returns

``cos_i = max(n_i · ω, 0) · V(x_i, ω)``  and  ``E_⊥``,

``E_⊥`` the light's irradiance normal to its beam at ``x_i`` (a directional
light's ``irradiance``; ``I / r²`` for a point light of intensity ``I`` at
distance ``r``), ``V`` the visibility from a shadow ray cast against the mesh
(:func:`birefjax.geometry.occluded`). With the sample areas (``MeshSamples``)
this is the ``E_i A_i`` that Jensen & Buhler (2002, §3) store at each point
before the diffusion gather. What crosses the surface — the Fresnel o/e
split ``(T_o, T_e)`` — is optics, applied by the caller (the renderer:
``birefjax.render.image``).

:func:`irradiance_at_samples` and :func:`irradiance_at_point` (kept for their
callers) multiply the incidence by a transmittance callback,
``E_m,i = T_m(−ω, −n_i) · E_⊥ · cos_i`` (default
:func:`birefjax.optics.fresnel_split`; the optics convention: the normal
points into the medium being entered), with the medium's (n_o, Δn).
"""

from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .._numerics import as_float, norm, safe_div, safe_normalize
from .bvh import BVH
from .raycast import occluded, occluded_many, offset_origin
from .samples import MeshSamples

__all__ = [
    "DirectionalLight",
    "PointLight",
    "Incidence",
    "incidence_at_samples",
    "irradiance_at_samples",
    "irradiance_at_point",
]


class DirectionalLight(eqx.Module):
    """A distant light. ``to_light``: unit direction towards the light ``(3,)``;
    ``irradiance``: irradiance on a surface normal to the beam, per channel
    ``(ch,)`` (W mm⁻² or relative)."""

    to_light: jax.Array
    irradiance: jax.Array

    def __init__(self, to_light, irradiance):
        self.irradiance = as_float(irradiance)
        self.to_light = safe_normalize(jnp.asarray(to_light, self.irradiance.dtype))

    def incident(self, x):
        """``(ω, distance, E_⊥)`` at point ``x``."""
        return self.to_light, jnp.asarray(jnp.inf, x.dtype), self.irradiance


class PointLight(eqx.Module):
    """An isotropic point light at ``position`` (mm) of radiant ``intensity``
    per channel ``(ch,)`` (W sr⁻¹ or relative): ``E_⊥ = I / r²``."""

    position: jax.Array
    intensity: jax.Array

    def __init__(self, position, intensity):
        self.intensity = as_float(intensity)
        self.position = jnp.asarray(position, self.intensity.dtype)

    def incident(self, x):
        to = self.position - x
        r = norm(to)
        return safe_normalize(to), r, safe_div(self.intensity, r * r)


class Incidence(NamedTuple):
    """Light at a set of surface points, one row per light (geometry only).

    - ``omega``: ``(L, N, 3)`` unit direction towards each light.
    - ``cos``: ``(L, N)`` max(n·ω, 0) × visibility (0 on the dark side or in shadow).
    - ``e_perp``: ``(L, N, ch)`` irradiance normal to the beam (per channel).
    """

    omega: jnp.ndarray
    cos: jnp.ndarray
    e_perp: jnp.ndarray


def _light_channels(lights):
    return jnp.broadcast_shapes(*(jnp.shape(light.irradiance if isinstance(light, DirectionalLight) else light.intensity) for light in lights))


def _incidence(point, normal, lights, visibility):
    """``(omega, cos, e_perp)`` per light at one point (``visibility`` per light or None)."""
    ch = _light_channels(lights)
    out = []
    for light, vis in zip(lights, visibility, strict=True):
        omega, _, e_perp = light.incident(point)
        c = jnp.dot(normal, omega)
        lit = c > 0 if vis is None else (c > 0) & vis
        out.append((omega, jnp.where(lit, c, jnp.zeros_like(c)), jnp.broadcast_to(jnp.asarray(e_perp, point.dtype), ch)))
    return tuple(jnp.stack(v) for v in zip(*out, strict=True))


def _visibility(bvh, pts, nrm, lights, shadows, lanes):
    visible = []
    for light in lights:
        if not shadows:
            visible.append(None)
            continue
        omega, dist, _ = jax.vmap(light.incident)(pts)
        origin = jax.vmap(lambda p, n, w: offset_origin(p, n, w, scale=bvh.scale))(pts, nrm, omega)
        visible.append(~occluded_many(bvh, origin, omega, t_max=dist, lanes=lanes))
    return tuple(visible)  # None entries are empty pytrees for vmap


@eqx.filter_jit
def incidence_at_samples(bvh: BVH, samples: MeshSamples, lights: Sequence, *, shadows: bool = True, lanes: int = 2048) -> Incidence:
    """:class:`Incidence` of ``lights`` at every sample (module equation).

    Shadow rays of all samples are traced together per light
    (:func:`birefjax.geometry.occluded_many`, ``lanes`` in flight). Changing
    light values does not recompile.
    """
    pts, nrm = samples.points, samples.normals
    vis = _visibility(bvh, pts, nrm, lights, shadows, lanes)
    omega, cos, e = jax.vmap(lambda p, n, v: _incidence(p, n, lights, list(v)))(pts, nrm, vis)
    return Incidence(jnp.swapaxes(omega, 0, 1), jnp.swapaxes(cos, 0, 1), jnp.swapaxes(e, 0, 1))


def _fresnel_split(d, normal_in, optic_axis, n1, n_o, delta_n):
    from ..optics import fresnel_split

    return fresnel_split(d, normal_in, optic_axis, n1, n_o, delta_n=delta_n)


def irradiance_at_point(
    bvh: BVH,
    point,
    normal,
    lights: Sequence,
    medium,
    *,
    transmittance: Callable | None = None,
    shadows: bool = True,
):
    """``(E_o, E_e)`` of shape ``(ch,)`` at one surface point (module equation).

    ``normal`` is the outward unit normal at ``point``; ``medium`` supplies
    ``n_outside``, ``n_o``, ``delta_n`` (scalars or per channel) and
    ``optic_axis``. ``transmittance(d, normal_in, optic_axis, n1, n_o, delta_n) →
    (T_o, T_e, R)`` for scalar indices (vmapped over channels here; default
    :func:`birefjax.optics.fresnel_split`).
    """
    point = jnp.asarray(point)
    visibility = []
    for light in lights:
        if not shadows:
            visibility.append(None)
            continue
        omega, dist, _ = light.incident(point)
        origin = offset_origin(point, jnp.asarray(normal, point.dtype), omega, scale=bvh.scale)
        visibility.append(~occluded(bvh, origin, omega, t_max=dist))
    return _transmitted(point, normal, lights, medium, transmittance, visibility)


def _transmitted(point, normal, lights, medium, transmittance, visibility):
    split = transmittance if transmittance is not None else _fresnel_split
    point = jnp.asarray(point)
    dtype = point.dtype
    normal = jnp.asarray(normal, dtype)
    omega, cos, e_perp = _incidence(point, normal, lights, visibility)
    ch = jnp.broadcast_shapes(jnp.shape(medium.n_o), jnp.shape(medium.delta_n), jnp.shape(medium.n_outside), e_perp.shape[1:])
    flat = lambda a: jnp.broadcast_to(jnp.asarray(a, dtype), ch).reshape(-1)
    n1, n_o, dn = flat(medium.n_outside), flat(medium.n_o), flat(medium.delta_n)
    axis = jnp.asarray(medium.optic_axis, dtype)
    E_o = jnp.zeros(n_o.shape, dtype)
    E_e = jnp.zeros(n_o.shape, dtype)
    for k in range(len(lights)):
        # Incident propagation direction −ω; on the back side use normal
        # incidence so that the (unused) Fresnel values stay finite.
        d_in = jnp.where(cos[k] > 0, -omega[k], -normal)
        T_o, T_e, _ = jax.vmap(split, in_axes=(None, None, None, 0, 0, 0))(d_in, -normal, axis, n1, n_o, dn)
        e = jnp.broadcast_to(e_perp[k], ch).reshape(-1) * cos[k]
        E_o = E_o + T_o * e
        E_e = E_e + T_e * e
    return E_o.reshape(ch), E_e.reshape(ch)


@eqx.filter_jit
def irradiance_at_samples(
    bvh: BVH,
    samples: MeshSamples,
    lights: Sequence,
    medium,
    *,
    transmittance: Callable | None = None,
    shadows: bool = True,
    lanes: int = 2048,
):
    """``(E_o, E_e)``, each ``(N, ch)``: the transmitted irradiance at every
    sample (module equation): :func:`incidence_at_samples` times the
    ``transmittance`` callback of :func:`irradiance_at_point`, per sample.
    """
    pts, nrm = samples.points, samples.normals
    vis = _visibility(bvh, pts, nrm, lights, shadows, lanes)

    def one(p, n, v):
        return _transmitted(p, n, lights, medium, transmittance, list(v))

    return jax.vmap(one)(pts, nrm, vis)
