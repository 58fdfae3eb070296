"""The flat-surface frame: one home for the conventions of a lit slab.

**Renderer frame** (:func:`birefjax.render.beam_spot_maps`, the fits, a
:class:`birefjax.medium.Medium`'s ``optic_axis``): the surface is the plane
z = 0 with outward normal +ẑ, the medium fills z < 0 and a beam of
incidence i travels along d = (sin i, 0, −cos i) (towards +x, downwards)
to the origin.

**Walk frame** (the slab Monte Carlo, :mod:`birefjax.montecarlo._kernel`):
the medium fills 0 < z < thickness, z increases *into* the slab; the same
beam travels along (sin i, 0, cos i). The two frames differ by the mirror
M = diag(1, 1, −1) (:func:`to_walk_frame`, its own inverse): x and y, hence
the surface maps and the radial profiles, are the same in both; a vector's
z component changes sign. The mirror is a symmetry of a uniaxial medium
(ε → M ε M is the uniaxial tensor of the mirrored axis Mĉ), so a Monte Carlo
run in the walk frame with Mĉ and Md is the renderer-frame problem.

Surface-map grids: ``pixels`` equal cells over [−h, h] (mm) in x and in y,
index ``[iy, ix]``; :func:`map_edges` (the Monte Carlo's tally bins) and
:func:`pixel_centres` (the points a model is evaluated at).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["beam_direction", "map_edges", "optic_axis_from_angles", "pixel_centres", "to_walk_frame"]


def beam_direction(incidence, dtype=None):
    """Unit beam direction d = (sin i, 0, −cos i) in the renderer frame.

    ``incidence`` (radians, polar angle from the outward normal +ẑ, in the
    x–z plane): a Python or NumPy number is evaluated in float64 on the host
    and then cast to ``dtype`` (the correctly rounded direction); a JAX array
    (e.g. a fitted parameter) is evaluated with ``jnp`` (differentiable)."""
    if isinstance(incidence, (int, float, np.number)):
        i = float(incidence)
        return jnp.asarray([math.sin(i), 0.0, -math.cos(i)], dtype)
    i = jnp.asarray(incidence, dtype)
    return jnp.stack([jnp.sin(i), 0 * i, -jnp.cos(i)])


def optic_axis_from_angles(theta, phi):
    """Unit optic axis ĉ = (sin θ cos φ, sin θ sin φ, cos θ) in the renderer
    frame (radians; θ from the outward normal +ẑ, φ from +x)."""
    st = jnp.sin(theta)
    return jnp.stack([st * jnp.cos(phi), st * jnp.sin(phi), jnp.cos(theta) + 0 * phi])


def to_walk_frame(v):
    """The mirror M = diag(1, 1, −1) between the renderer frame and the slab
    walk's frame (z into the slab): (x, y, z) → (x, y, −z) on the last axis
    (its own inverse; exact, only a sign changes). A JAX array gives a JAX
    array of its dtype; anything else a NumPy float64 array."""
    if isinstance(v, jax.Array):
        return v.at[..., 2].multiply(-1)
    a = np.array(v, np.float64)
    a[..., 2] = -a[..., 2]
    return a


def map_edges(half_width, pixels):
    """``(pixels + 1,)`` float64 cell edges of the surface-map grid over
    [−h, h] (mm): the Monte Carlo's tally bins (``SlabResult.map_edges``)."""
    h = float(half_width)
    return np.linspace(-h, h, int(pixels) + 1)


def pixel_centres(half_width, pixels, dtype=None):
    """``(pixels,)`` centres −h + (2h/pixels)(j + ½) of the cells of
    :func:`map_edges` (mm), as a JAX array of ``dtype``."""
    step = 2 * half_width / pixels
    return jnp.asarray(-half_width + step * (np.arange(pixels) + 0.5), dtype)
