"""A pencil beam on a flat slab: its direction, the surface-map grid, the
refracted o and e rays, and the beam-spot maps through the compile cache.

Frame (:mod:`birefjax.optics.frame`, as :func:`birefjax.render.beam_spot_maps`):
the medium fills z < 0, the beam comes in along d = (sin θ, 0, −cos θ) and
hits the origin.
"""

import math

import numpy as np

__all__ = ["beam_direction", "beam_maps", "pixel_centres", "refracted_rays", "surface_offset"]

BEAM_MAP_KEYS = ("single_o", "single_e", "multiple", "total", "T_o", "T_e", "R_specular")


def beam_direction(incidence_deg: float, dtype=None):
    """Unit beam direction d = (sin θ, 0, −cos θ) for incidence θ (degrees)
    from the normal +z (:func:`birefjax.optics.frame.beam_direction`)."""
    from ..optics.frame import beam_direction as direction

    return direction(math.radians(incidence_deg), dtype)


def pixel_centres(half_width: float, pixels: int, dtype=None):
    """``(pixels,)`` centres of ``pixels`` equal cells covering [−h, h] (mm)
    (:func:`birefjax.optics.frame.pixel_centres`)."""
    from ..optics.frame import pixel_centres as centres

    return centres(half_width, pixels, dtype)


def _beam_program(d, medium, xs, settings, supersample=1):
    from ..render import beam_spot_maps

    out = beam_spot_maps(d, medium, xs, xs, settings, supersample=supersample)
    return {k: out[k] for k in BEAM_MAP_KEYS}


def beam_maps(medium, beam, settings, *, supersample: int = 1, timings=None, name=None, repeat=1):
    """Surface maps of :func:`birefjax.render.beam_spot_maps` for ``beam``
    (a :class:`~birefjax.scene.BeamConfig`) as a numpy dict
    (``single_o, single_e, multiple, total, T_o, T_e, R_specular``), with
    ``(maps, compile_s, run_s)``; ``supersample`` sub-pixel points per side
    averaged per pixel. The program comes from
    :func:`birefjax.cache.compile_cached` (keyed by settings, shapes, dtypes:
    new material values never recompile; ``compile_s`` = 0 when cached);
    ``run_s`` is the best of ``repeat`` blocked calls."""
    import jax

    from ..cache import compile_cached
    from ..timing import run_compiled

    dtype = medium.sigma_a.dtype
    d = beam_direction(beam.incidence_deg, dtype)
    xs = pixel_centres(beam.half_width_mm, beam.pixels, dtype)
    call, compile_s = compile_cached(_beam_program, d, medium, xs, settings, supersample=int(supersample))
    out, compile_s, best = run_compiled(call, compile_s=compile_s, name=name, timings=timings, repeat=repeat)
    return jax.tree_util.tree_map(np.asarray, out), compile_s, best


def refracted_rays(medium, incidence_deg: float) -> dict:
    """The beam's refracted rays in ``medium`` (:mod:`birefjax.optics`):
    ``ray_o`` (ordinary direction), ``ray_e`` (extraordinary ray, i.e. energy,
    direction), ``walkoff_rad`` (angle between the e wave normal and its ray)
    and ``oe_ray_angle_rad`` (angle between the o and e rays); rays as lists."""
    import jax.numpy as jnp

    from ..optics import refract_extraordinary, refract_ordinary, walkoff_between

    dt = medium.n_o.dtype
    d = beam_direction(incidence_deg, dt)
    n_in = jnp.asarray([0.0, 0.0, -1.0], dt)
    ro = refract_ordinary(d, n_in, medium.n_outside, medium.n_o)
    re = refract_extraordinary(d, n_in, medium.optic_axis, medium.n_outside, medium.n_o, delta_n=medium.delta_n)
    sep = float(jnp.arccos(jnp.clip(jnp.dot(re.ray, ro.direction), -1.0, 1.0)))
    return {"walkoff_rad": float(walkoff_between(re.wave_normal, re.ray)), "oe_ray_angle_rad": sep,
            "ray_o": np.asarray(ro.direction).tolist(), "ray_e": np.asarray(re.ray).tolist()}


def surface_offset(ray, depth_mm: float):
    """Horizontal offset (x, y) in mm where a straight ray from the origin
    reaches ``depth_mm`` below the surface: (ŝ_x, ŝ_y) · depth / (−ŝ_z)."""
    ray = np.asarray(ray, np.float64)
    s = depth_mm / max(-ray[2], 1e-300)
    return (float(ray[0] * s), float(ray[1] * s))
