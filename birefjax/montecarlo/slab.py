"""Monte Carlo ground truth for a homogeneous slab: :func:`simulate_slab`.

Photon packets (weights) random-walk through a slab ``0 < z < thickness``
(``inf`` = semi-infinite) lit by a pencil beam at the origin. The jitted
walk is in :mod:`birefjax.montecarlo._kernel`; this module streams it in
chunks (bounded memory, one compile per static setting), accumulates the
tallies in float64 on the host and turns them into per-incident-photon
estimates with standard errors. Model choices are documented in
``papers/montecarlo.md``.
"""

import dataclasses
import math
import sys
import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import as_float
from ..errors import InputError
from ..medium import Medium
from ..optics import fresnel_dielectric, refract_ordinary
from ..optics.frame import beam_direction, to_walk_frame
from ..optics.fresnel import fresnel_split
from ..optics.uniaxial import refract_extraordinary
from ..parallel import (
    AXIS,
    batch_mesh,
    note_devices,
    resolve_devices,
    split_batch,
    to_host,
)
from . import _kernel as K


class SlabResult(eqx.Module):
    """Tallies of :func:`simulate_slab`, per incident photon (numpy float64).

    Totals (dimensionless, per incident photon) and their standard errors
    (one standard deviation of the mean over photons):

    - ``total_reflectance`` / ``total_reflectance_stderr``: diffuse
      reflectance (light that entered and left through the lit face;
      the specular reflection is excluded).
    - ``total_transmittance`` / ``total_transmittance_stderr``: light leaving
      through the far face (0 for a semi-infinite slab).
    - ``specular`` / ``specular_stderr``: reflection of the beam at the lit
      face (deterministic: stderr 0).
    - ``absorbed`` / ``absorbed_stderr``: energy absorbed in the slab.
    - ``lost``: weight of photons still alive when ``max_iterations`` ran out
      (0 in normal use), ``roulette_net``: weight created (+) or destroyed (−)
      by Russian roulette (0 in expectation). ``energy_balance`` =
      specular + R + T + A + lost − roulette_net equals 1 to float rounding.
    - ``single_reflectance`` / ``single_reflectance_stderr`` and
      ``single_transmittance`` / ``..._stderr``: the part carried by photons
      that scattered exactly once (internal Fresnel reflections allowed).

    Resolved tallies (mm⁻², per incident photon):

    - ``r_edges`` (mm), ``profile_values``, ``profile_errors``: R(r) averaged
      over each annulus ``r_edges[i] ≤ r < r_edges[i+1]`` around the point
      of incidence; ``single_profile_values`` / ``single_profile_errors``.
    - ``map_edges`` (mm, the same for x and y), ``surface_map``,
      ``surface_map_errors`` (shape ``(ny, nx)``, index ``[iy, ix]``): R(x, y)
      on the lit face; ``single_surface_map`` / ``single_surface_map_errors``;
      ``transmission_map`` / ``transmission_map_errors``: T(x, y) on the far
      face (same grid).

    Interaction tally (only with ``tally_r_edges``/``tally_k_edges``):
    ``interaction_tally`` (shape ``(n_r, n_k, 4)``, float64 sums over all
    photons, not normalised) holds, per lit-face exit bin
    ``tally_r_edges[i] ≤ r < tally_r_edges[i+1]`` (mm) and
    ``tally_k_edges[j] ≤ k < tally_k_edges[j+1]`` (k = interactions before
    the exit), Σw, Σw², Σw·(k − k_lo) and Σw·(k − k_lo)² with
    k_lo = ``tally_k_edges[j]``. ``truncated`` / ``truncated_stderr``: weight
    per incident photon of photons stopped at K_max = ``tally_k_edges[-1]``
    interactions (kept in ``energy_balance``; 0 without the tally).
    With ``tally_azimuth_bins`` = n_φ the tally is ``(n_r, n_φ, n_k, 4)``,
    azimuth bin j holding exits with jπ/n_φ ≤ atan2(|y|, x) < (j + 1)π/n_φ.
    ``far_interaction_tally`` (with ``tally_far_face``): the same sums for
    far-face exits (radius on the face z = thickness).

    ``n_photons``: incident photons; ``iterations``: loop iterations run
    (summed over the lane sets); ``n_streams`` lane sets on ``n_devices`` devices.
    """

    n_photons: int = eqx.field(static=True)
    total_reflectance: np.ndarray
    total_reflectance_stderr: np.ndarray
    total_transmittance: np.ndarray
    total_transmittance_stderr: np.ndarray
    specular: np.ndarray
    specular_stderr: np.ndarray
    absorbed: np.ndarray
    absorbed_stderr: np.ndarray
    lost: np.ndarray
    roulette_net: np.ndarray
    single_reflectance: np.ndarray
    single_reflectance_stderr: np.ndarray
    single_transmittance: np.ndarray
    single_transmittance_stderr: np.ndarray
    r_edges: np.ndarray
    profile_values: np.ndarray
    profile_errors: np.ndarray
    single_profile_values: np.ndarray
    single_profile_errors: np.ndarray
    map_edges: np.ndarray
    surface_map: np.ndarray
    surface_map_errors: np.ndarray
    single_surface_map: np.ndarray
    single_surface_map_errors: np.ndarray
    transmission_map: np.ndarray
    transmission_map_errors: np.ndarray
    iterations: int = eqx.field(static=True)
    tally_r_edges: np.ndarray | None = None
    tally_k_edges: np.ndarray | None = None
    interaction_tally: np.ndarray | None = None
    far_interaction_tally: np.ndarray | None = None
    k_max: int | None = eqx.field(static=True, default=None)
    truncated: np.ndarray = eqx.field(default_factory=lambda: np.float64(0.0))
    truncated_stderr: np.ndarray = eqx.field(default_factory=lambda: np.float64(0.0))
    n_streams: int = eqx.field(static=True, default=1)
    n_devices: int = eqx.field(static=True, default=1)

    @property
    def energy_balance(self):
        """specular + R + T + A + lost + truncated − roulette_net (= 1 up to
        rounding)."""
        return (
            self.specular + self.total_reflectance + self.total_transmittance
            + self.absorbed + self.lost + self.truncated - self.roulette_net
        )


def _mean_and_stderr(s1, s2, n):
    """Mean of per-photon values and its standard error from Σx and Σx²."""
    mean = s1 / n
    var = np.maximum(s2 / n - mean * mean, 0.0) * n / max(n - 1, 1)
    return mean, np.sqrt(var / n)


_LEGACY = ("sigma_a", "sigma_s", "g", "eta", "eta_out", "n_o", "n_e", "optic_axis")


def _grey(medium: Medium, name, fn="simulate_slab"):
    """The one value of a grey medium's field ``name`` (exact, as a float)."""
    v = np.asarray(getattr(medium, name), np.float64)
    if v.size != 1:
        raise InputError(f"medium.{name}: {fn} runs one channel; pass a grey medium (medium.channel(i) / one band)")
    return float(v.reshape(()))


class _WalkMedium(NamedTuple):
    """The slab's medium as the walk takes it (frame: z into the slab).

    ``eta`` the relative index of an isotropic boundary; ``n_o``, ``delta_n``,
    ``n_out`` absolute indices and ``axis`` (float64 unit vector, walk frame)
    of a uniaxial one (``axis`` None: isotropic walk)."""

    sigma_a: float
    sigma_s: float
    g: float
    eta: float
    n_o: float
    delta_n: float
    n_out: float
    axis: np.ndarray | None
    dtype: object  # the walk's default float dtype


def _unit_axis(axis):
    a = np.asarray(axis, np.float64)
    if a.shape != (3,) or not np.linalg.norm(a) > 0:
        raise ValueError("optic_axis must be a nonzero 3-vector")
    return a / np.linalg.norm(a)


def _walk_medium(medium: Medium, birefringent) -> _WalkMedium:
    """A grey :class:`~birefjax.medium.Medium` (renderer frame: outward
    normal +z) → the walk's medium: the optic axis mirrored into the walk
    frame (:func:`birefjax.optics.frame.to_walk_frame`) and re-normalised in
    float64; the uniaxial walk when ``birefringent`` (None: when Δn ≠ 0)."""
    if not isinstance(medium, Medium):
        raise InputError(f"medium: expected a birefjax.medium.Medium, got {type(medium).__name__}")
    v = {f: _grey(medium, f) for f in ("sigma_a", "sigma_s", "g", "n_o", "delta_n", "n_outside")}
    bire = v["delta_n"] != 0.0 if birefringent is None else bool(birefringent)
    axis = _unit_axis(to_walk_frame(np.asarray(medium.optic_axis, np.float64))) if bire else None
    return _WalkMedium(v["sigma_a"], v["sigma_s"], v["g"], v["n_o"] / v["n_outside"], v["n_o"], v["delta_n"], v["n_outside"], axis,
                       medium.sigma_s.dtype)


def _legacy_walk_medium(kw) -> _WalkMedium:
    """The pre-Medium keywords (``sigma_a, sigma_s, g, eta, eta_out, n_o, n_e,
    optic_axis``; axis already in the walk frame) → the walk's medium, as the
    old signature read them."""
    unknown = set(kw) - set(_LEGACY)
    if unknown:
        raise TypeError(f"simulate_slab() got unexpected keyword arguments {sorted(unknown)}")
    bire = [kw.get(k) is not None for k in ("n_o", "n_e", "optic_axis")]
    if any(bire) and not all(bire):
        raise ValueError("give all of n_o, n_e and optic_axis for a birefringent slab, or none")
    missing = [k for k in ("sigma_a", "sigma_s", "g") + (() if all(bire) else ("eta",)) if k not in kw]
    if missing:
        raise TypeError(f"simulate_slab() without a medium needs the keywords {missing}")
    dtype = as_float(kw["sigma_s"]).dtype
    if not all(bire):
        return _WalkMedium(kw["sigma_a"], kw["sigma_s"], kw["g"], kw["eta"], 0.0, 0.0, 1.0, None, dtype)
    n_o, n_e = float(kw["n_o"]), float(kw["n_e"])
    return _WalkMedium(kw["sigma_a"], kw["sigma_s"], kw["g"], 1.0, n_o, n_e - n_o, kw.get("eta_out", 1.0),
                       _unit_axis(kw["optic_axis"]), dtype)


def simulate_slab(
    key,
    medium: Medium | None = None,
    *,
    n_photons,
    r_edges,
    thickness=math.inf,
    incidence_deg=0.0,
    birefringent=None,
    map_half_width=None,
    map_pixels=64,
    batch=2048,
    chunk_photons=None,
    weight_threshold=1e-4,
    roulette_chance=0.1,
    max_iterations=2_000_000,
    flush_every=32,
    fresnel_method="exact",
    streams=None,
    devices=None,
    progress=None,
    dtype=None,
    tally_r_edges=None,
    tally_k_edges=None,
    k_max=None,
    tally_far_face=False,
    tally_azimuth_bins=0,
    entry_theta_t_deg=None,
    **legacy,
) -> SlabResult:
    r"""Photon-packet Monte Carlo for a slab under a pencil beam.

    Transport (Wang, Jacques & Zheng, *Comput. Methods Programs Biomed.* 47,
    131 (1995), "MCML"): free paths $s = -\ln\xi/\sigma_t$, absorption by
    weight $w \leftarrow w\,\sigma_s/\sigma_t$ at each interaction,
    Henyey–Greenstein scattering (``birefjax.scatter.phase``), Russian
    roulette below ``weight_threshold`` (survive with ``roulette_chance``,
    weight divided by it). At a face the packet is reflected with the
    unpolarised Fresnel probability (TIR included) and otherwise leaves with
    its whole weight; after a reflection a fresh free path is drawn
    (exact by memorylessness of the exponential).

    Frame (:mod:`birefjax.optics.frame`): the medium and the beam are given
    in the renderer's frame — lit face z = 0 with outward normal +z, the
    slab below it, beam d = (sin i, 0, −cos i) — so a ``Medium`` and a beam
    that :func:`birefjax.render.beam_spot_maps` renders are passed as they
    are. (The walk itself runs in the mirrored frame with z into the slab;
    the mirror changes no x, y: ``r_edges`` and the maps are the renderer's.)

    **Arguments** (mm, mm⁻¹):

    - ``key``: a JAX PRNG key; the same key and settings give the same result.
    - ``medium``: a grey :class:`birefjax.medium.Medium` (one channel:
      ``medium.channel(i)``): σa, σs, g, n_o, Δn, optic axis (renderer frame)
      and ``n_outside``, the isotropic ambient index on both faces.
    - ``n_photons``: incident photons (keyword-only, like everything below).
    - ``r_edges``: increasing radii (mm) of the annuli of the profile R(r).
    - ``thickness``: slab thickness in mm, ``math.inf`` (default) for a half-space.
    - ``incidence_deg``: polar angle of the beam from the normal (degrees, in
      the x–z plane, towards +x).
    - ``birefringent``: the uniaxial walk (o and e modes, the exact uniaxial
      boundary) or the isotropic one (relative index n_o / n_outside); None
      (default): uniaxial when Δn ≠ 0. ``True`` at Δn = 0 runs the uniaxial
      walk of an isotropic medium (a control).
    - ``map_half_width`` (default ``r_edges[-1]``), ``map_pixels``: the surface
      map covers ``[-h, h]²`` on a ``map_pixels²`` grid
      (:func:`birefjax.optics.frame.map_edges`).
    - ``batch``: photon lanes run in lock-step; ``chunk_photons``: photons
      launched per jitted call (default ``16 * batch``); ``streams``: lane
      sets (each its own key ``fold_in(key, i)``; one set: ``key`` itself),
      default one per device, else a multiple of the device count (with
      ``devices=None``: as many devices as divide ``streams``);
      ``devices`` (default: all local devices of the default backend, or the
      run's ``[run] devices``; an int n: the first n): the sets are split
      over a device mesh (``jax.shard_map``, :mod:`birefjax.parallel`), each
      device running its sets in lock-step (``vmap``). The result is fixed by
      the key and the number of sets; the same sets on another device count
      give the same tallies (papers/devices.md). ``flush_every``: transport steps between
      tally flushes; ``max_iterations``: step cap per jitted call (photons
      still in flight then are reported as ``lost``); ``progress``: tqdm bar
      on stderr (default: only for runs of ≥ 500 000 photons).
    - ``weight_threshold``, ``roulette_chance``: Russian roulette settings.
    - ``fresnel_method``: birefringent faces, ``"exact"`` (boundary solve,
      :func:`birefjax.optics.fresnel.fresnel_exit`) or ``"isotropic"`` (its
      documented approximation).
    - ``dtype``: float dtype of the walk (default the medium's); the tallies
      are summed in float64 on the host.
    - ``tally_r_edges`` (mm), ``tally_k_edges`` (increasing integers ≥ 1):
      give both to tally lit-face exits by radius and interaction count k
      (see :class:`SlabResult`); a photon whose interaction count reaches
      ``k_max`` (default and at most ``tally_k_edges[-1]``) is then stopped
      and booked as truncated.
      Without them the walk is the plain one (same compiled code and result).
    - ``tally_far_face``: with the tally, far-face exits (radius from the
      beam's axis on the face z = thickness) are tallied too, into
      ``far_interaction_tally`` (a static switch: without it the walk's
      compiled program is the lit-face one).
    - ``tally_azimuth_bins``: with the tally (lit face only), also bin the
      exits by azimuth φ = atan2(|y|, x) ∈ [0, π] (from the plane of
      incidence, towards +x; folded in y) into that many equal bins:
      ``interaction_tally`` is then ``(n_r, n_φ, n_k, 4)`` (0: off).
    - ``entry_theta_t_deg``: the isotropic walk's photons start inside at the
      origin along the internal polar angle θ_t (degrees, in the x–z plane,
      towards +x) with the whole weight 1 (no specular reflection, so every
      tally is per entering photon): the oblique tables' source, any θ_t in
      [0, 90), also beyond the refraction limit of the medium's own index
      (the e-ray of a uniaxial medium). None (default): the beam of
      ``incidence_deg`` refracted at the face.

    Deprecated (one release): the old form without a medium, with keywords
    ``sigma_a, sigma_s, g, eta`` (isotropic, relative index) and, for a
    uniaxial slab, ``n_o, n_e, optic_axis, eta_out`` with the axis in the
    walk's frame (z into the slab); it warns and gives the same tallies.

    **Returns:** :class:`SlabResult`.
    """
    if medium is None or not isinstance(medium, Medium) and legacy:
        if medium is not None:
            raise TypeError("simulate_slab(key, medium, ...): medium must be a birefjax.medium.Medium")
        warnings.warn("simulate_slab(key, sigma_a=, sigma_s=, g=, eta=, n_o=, n_e=, optic_axis=, ...) is deprecated: pass "
                      "a Medium in the renderer's frame, simulate_slab(key, medium, n_photons=..., r_edges=...)",
                      DeprecationWarning, stacklevel=2)
        wm = _legacy_walk_medium(legacy)
    else:
        if legacy:
            raise TypeError(f"simulate_slab() got a medium and the old keywords {sorted(legacy)}: give one or the other")
        wm = _walk_medium(medium, birefringent)
    return _simulate(key, wm, n_photons=n_photons, r_edges=r_edges, thickness=thickness, incidence_deg=incidence_deg,
                     map_half_width=map_half_width, map_pixels=map_pixels, batch=batch, chunk_photons=chunk_photons,
                     weight_threshold=weight_threshold, roulette_chance=roulette_chance, max_iterations=max_iterations,
                     flush_every=flush_every, fresnel_method=fresnel_method, streams=streams, devices=devices,
                     progress=progress, dtype=dtype, tally_r_edges=tally_r_edges, tally_k_edges=tally_k_edges, k_max=k_max,
                     tally_far_face=tally_far_face, tally_azimuth_bins=tally_azimuth_bins,
                     entry_theta_t_deg=entry_theta_t_deg)


def _simulate(key, wm: _WalkMedium, *, n_photons, r_edges, thickness, incidence_deg, map_half_width, map_pixels, batch,
              chunk_photons, weight_threshold, roulette_chance, max_iterations, flush_every, fresnel_method, streams,
              devices, progress, dtype, tally_r_edges, tally_k_edges, k_max, tally_far_face=False, tally_azimuth_bins=0,
              entry_theta_t_deg=None) -> SlabResult:
    """:func:`simulate_slab` on the walk's medium ``wm`` (walk frame)."""
    n_photons = int(n_photons)
    if n_photons < 1:
        raise ValueError(f"n_photons must be >= 1, got {n_photons}")
    r_edges_np = np.asarray(r_edges, dtype=np.float64)
    if r_edges_np.ndim != 1 or r_edges_np.size < 2 or np.any(np.diff(r_edges_np) <= 0) or r_edges_np[0] < 0:
        raise ValueError("r_edges must be a 1-D increasing array of >= 2 radii >= 0 (mm)")
    if not (0.0 <= float(incidence_deg) < 90.0):
        raise ValueError(f"incidence_deg must be in [0, 90), got {incidence_deg}")
    if not (float(thickness) > 0):
        raise ValueError(f"thickness must be > 0 (mm), got {thickness}")
    birefringent = wm.axis is not None
    if fresnel_method not in ("exact", "isotropic"):
        raise ValueError(f"fresnel_method must be 'exact' or 'isotropic', got {fresnel_method!r}")
    if (tally_r_edges is None) != (tally_k_edges is None):
        raise ValueError("give both tally_r_edges and tally_k_edges, or neither")
    tally = tally_r_edges is not None
    if tally_far_face and not tally:
        raise ValueError("tally_far_face needs tally_r_edges and tally_k_edges")
    n_az = int(tally_azimuth_bins)
    if n_az and (not tally or tally_far_face or n_az < 0):
        raise ValueError("tally_azimuth_bins needs the lit-face tally (tally_r_edges, tally_k_edges, no far face)")
    if entry_theta_t_deg is not None and (birefringent or not 0.0 <= float(entry_theta_t_deg) < 90.0):
        raise ValueError("entry_theta_t_deg needs the isotropic walk and 0 <= theta_t < 90 degrees")
    if tally:
        tr = np.asarray(tally_r_edges, np.float64)
        tk = np.asarray(tally_k_edges)
        if tr.ndim != 1 or tr.size < 2 or np.any(np.diff(tr) <= 0) or tr[0] < 0:
            raise ValueError("tally_r_edges must be a 1-D increasing array of >= 2 radii >= 0 (mm)")
        if (tk.ndim != 1 or tk.size < 2 or not np.all(tk == np.round(tk)) or np.any(np.diff(tk) <= 0)
                or tk[0] < 1 or tk[-1] >= 2**31 - 1):
            raise ValueError("tally_k_edges must be a 1-D increasing array of >= 2 integers >= 1")
        k_max = int(tk[-1] if k_max is None else k_max)
        if not 1 <= k_max <= tk[-1]:
            raise ValueError(f"k_max must be in [1, tally_k_edges[-1]], got {k_max}")
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.dtype(wm.dtype)
    batch = int(min(batch, n_photons))
    chunk_photons = int(chunk_photons or 16 * batch)
    h = float(map_half_width) if map_half_width is not None else float(r_edges_np[-1])

    static = K.Static(
        batch=batch,
        n_radial=r_edges_np.size - 1,
        map_pixels=int(map_pixels),
        birefringent=birefringent,
        weight_threshold=float(weight_threshold),
        roulette_chance=float(roulette_chance),
        max_iterations=int(max_iterations),
        flush_every=int(flush_every),
        fresnel_method=fresnel_method,
        tally_radial=tr.size - 1 if tally else 0,
        tally_k=tk.size - 1 if tally else 0,
        tally_far=bool(tally_far_face),
        tally_azimuth=n_az,
    )
    f = lambda x: jnp.asarray(x, dtype)
    d_in = to_walk_frame(beam_direction(math.radians(float(incidence_deg)), dtype))
    normal = f([0.0, 0.0, 1.0])  # walk frame: into the slab
    if birefringent:
        axis = f(wm.axis)
        # the walk works in (n_o, Δn): Δn formed in float64 before the cast
        n_o_, dn_, n_out = f(wm.n_o), f(wm.delta_n), f(wm.n_out)
        split = fresnel_split(d_in, normal, axis, n_out, n_o_, delta_n=dn_)
        k_o = refract_ordinary(d_in, normal, n_out, n_o_).direction
        ext = refract_extraordinary(d_in, normal, axis, n_out, n_o_, delta_n=dn_)
        t_sum = float(split.T_o) + float(split.T_e)
        specular = 1.0 - t_sum
        launch_k = jnp.stack([k_o, ext.wave_normal])
        launch_s = jnp.stack([k_o, ext.ray])
        p_e = float(split.T_e) / t_sum if t_sum > 0 else 0.0
        eta_iso = f(1.0)
    else:
        eta = wm.eta
        axis, n_o_, dn_, n_out = normal, f(eta), f(0.0), f(1.0)
        specular = float(fresnel_dielectric(d_in[2], f(1.0), f(eta)).R)
        k_o = refract_ordinary(d_in, normal, f(1.0), f(eta)).direction
        if entry_theta_t_deg is not None:  # the source inside, weight 1 (the tables' entering photon)
            th = math.radians(float(entry_theta_t_deg))
            k_o, specular = f([math.sin(th), 0.0, math.cos(th)]), 0.0
        launch_k = launch_s = jnp.stack([k_o, k_o])
        p_e = 0.0
        eta_iso = f(eta)
    params = K.Params(
        sigma_a=f(wm.sigma_a), sigma_s=f(wm.sigma_s), g=f(wm.g), eta=eta_iso,
        thickness=f(float(thickness)), r_edges=f(r_edges_np), map_half_width=f(h),
        launch_k=launch_k, launch_s=launch_s, launch_weight=f(1 - specular),
        launch_p_e=f(p_e), n_o=n_o_, delta_n=dn_, n_out=n_out, optic_axis=axis,
        tally_r_edges=f(tr) if tally else None,
        tally_k_edges=jnp.asarray(tk, jnp.int32) if tally else None,
        k_max=jnp.asarray(k_max, jnp.int32) if tally else None,
    )

    outs, n_streams, n_dev = run_streams(
        static, params, key, n_photons, chunk_photons, dtype, streams, progress, devices, "montecarlo.simulate_slab"
    )
    lane_sums, bins, lost, iterations = merge_streams(outs, n_photons)
    res = _assemble(static, n_photons, lane_sums, bins, r_edges_np, h, specular, lost, iterations)
    res = dataclasses.replace(res, n_streams=n_streams, n_devices=n_dev)
    if not tally:
        return res
    cells = (static.tally_radial, n_az) if n_az else (static.tally_radial,)
    faces = sum(o[4] for o in outs)[:-1].reshape((-1,) + cells + (static.tally_k, K.N_HIST_COLUMNS))
    trunc, trunc_e = _mean_and_stderr(lane_sums[K.N_LANE_SUMS], lane_sums[K.N_LANE_SUMS + 1], n_photons)
    return dataclasses.replace(
        res, tally_r_edges=tr, tally_k_edges=tk.astype(np.int64), interaction_tally=faces[0],
        far_interaction_tally=faces[1] if static.tally_far else None,
        k_max=k_max, truncated=np.float64(trunc), truncated_stderr=np.float64(trunc_e),
    )


def run_streams(static, params, key, n_photons, chunk_photons, dtype, streams, progress, devices, stage):
    """Run ``n_photons`` through ``streams`` lane sets (each with its own key
    ``fold_in(key, i)``; one set: ``key`` itself) split over ``devices``
    (:func:`birefjax.parallel.resolve_devices`; with ``devices=None`` as many
    of the default devices as divide ``streams``; ``streams=None``: one set
    per device), with an optional tqdm bar on stderr (default: only for runs
    of ≥ 500 000 photons). Records the device count under ``stage``. Returns
    ``(per-set outputs of _run_streams in set order, n_streams, n_devices)``.
    Shared by every boundary kind (:func:`simulate_slab`,
    :func:`birefjax.montecarlo.simulate_mesh`)."""
    devs = resolve_devices(devices)
    if devices is None and streams is not None and int(streams) >= 1:
        # the default devices, as many as divide the lane sets (the tallies
        # do not depend on the device count at a fixed number of sets)
        devs = devs[:math.gcd(int(streams), len(devs))]
    n_dev = len(devs)
    n_streams = n_dev if streams is None else int(streams)
    if n_streams < 1 or n_streams % n_dev:
        raise InputError(f"must be a positive multiple of the {n_dev} devices, got {streams}", key="streams")
    show = progress if progress is not None else n_photons >= 500_000
    bar = None
    if show:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_photons, desc="photons", unit="ph", file=sys.stderr, leave=False)
    shares = [n_photons // n_streams + (i < n_photons % n_streams) for i in range(n_streams)]
    keys = [key] if n_streams == 1 else [jax.random.fold_in(key, i) for i in range(n_streams)]
    try:
        outs = _run_streams(static, params, keys, shares, chunk_photons, dtype, bar, devs)
    finally:
        if bar is not None:
            bar.close()
    note_devices(stage, n_dev)
    return outs, n_streams, n_dev


def merge_streams(outs, n_photons):
    """The lane sets' outputs of :func:`run_streams` merged in set order:
    ``(lane sums, bins, lost weight per photon, transport steps)``."""
    return (
        sum(o[0] for o in outs), sum(o[1] for o in outs),
        sum(o[2] for o in outs) / n_photons, sum(o[3] for o in outs),
    )


def _streams_chunk(static, devices):
    """One jitted chunk of every stream: ``vmap`` of :func:`_kernel.run_chunk`
    over the streams of a device, ``shard_map`` over the devices (each runs
    its streams alone; no communication)."""
    key = (static, devices)
    fn = _STREAMS_CHUNK.get(key)
    if fn is None:
        walk = jax.vmap(lambda p, lanes, quota: K.run_chunk(static, p, lanes, quota), in_axes=(None, 0, 0))
        if len(devices) > 1:
            walk = split_batch(walk, devices, (False, True, True))
        fn = _STREAMS_CHUNK[key] = jax.jit(walk)
    return fn


_STREAMS_CHUNK: dict = {}


def _run_streams(static, params, keys, shares, chunk_photons, dtype, bar, devices):
    """Stream ``shares[i]`` photons through lane set i (key ``keys[i]``), all
    sets in lock-step, in chunks of ``chunk_photons`` launches per set
    (lanes carry over between chunks; a set's first call with quota 0
    drains it, later ones are empty). The sets are laid out over
    ``devices`` (``len(keys)`` a multiple of their count). Returns per set:
    float64 sums, lost weight, steps, the interaction tally (None when
    off) and the boundary's exit records (None when off: else a list of
    per-chunk dicts of host arrays, the recorded rows only, and each chunk's
    crossing count); a set's numbers do not depend on the others."""
    s = len(keys)
    lanes = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[K.init_lanes(static, k, dtype) for k in keys])
    if len(devices) > 1:
        from jax.sharding import NamedSharding
        from jax.sharding import PartitionSpec as P

        mesh = batch_mesh(devices)
        lanes = jax.device_put(lanes, NamedSharding(mesh, P(AXIS)))
        params = jax.device_put(params, NamedSharding(mesh, P()))
    chunk = _streams_chunk(static, devices)
    lane_sums = np.zeros((s, K.n_lane_sums(static)))
    bins = np.zeros((s, K.n_bins(static), 2))
    hist = np.zeros((s, K.n_hist(static), K.N_HIST_COLUMNS)) if static.tally else None
    iterations = np.zeros(s, np.int64)
    records = None
    remaining = np.asarray(shares, np.int64)
    drained = np.zeros(s, bool)
    while not drained.all():
        quota = np.where(drained, 0, np.minimum(chunk_photons, remaining)).astype(np.int32)
        lanes, t = chunk(params, lanes, jnp.asarray(quota))
        lane_sums += to_host(t.lane_sums).astype(np.float64).sum(axis=1)
        bins += to_host(t.bins).astype(np.float64)
        if hist is not None:
            hist += to_host(t.hist).astype(np.float64)
        iterations += to_host(t.iterations)
        if t.record is not None:
            records = records if records is not None else [[] for _ in range(s)]
            rec = {f: to_host(getattr(t.record, f)) for f in t.record._fields}
            for i in range(s):
                m = min(int(rec["count"][i]), rec["w"].shape[1])
                records[i].append({f: (v[i] if f == "count" else v[i, :m]) for f, v in rec.items()})
        launched = to_host(t.launched).astype(np.int64)
        remaining -= launched
        drained |= quota == 0
        if bar is not None:
            bar.update(int(launched.sum()))
    busy = to_host(lanes.status) != K.IDLE
    w = to_host(lanes.w).astype(np.float64)
    lost = [float(np.sum(w[i][busy[i]])) for i in range(s)]
    return [
        (lane_sums[i], bins[i], lost[i], int(iterations[i]), None if hist is None else hist[i], None if records is None else records[i])
        for i in range(s)
    ]


def _assemble(static, n, lane_sums, bins, r_edges, h, specular, lost, iterations) -> SlabResult:
    ms = lambda i: _mean_and_stderr(lane_sums[i], lane_sums[i + 1], n)
    R, R_e = ms(0)
    T, T_e = ms(2)
    A, A_e = ms(4)
    R1, R1_e = ms(6)
    T1, T1_e = ms(8)
    nr, npx = static.n_radial, static.map_pixels
    area_r = np.pi * (r_edges[1:] ** 2 - r_edges[:-1] ** 2)
    pix_area = (2 * h / npx) ** 2

    def resolved(lo, size, area):
        s1, s2 = bins[lo:lo + size, 0], bins[lo:lo + size, 1]
        m, e = _mean_and_stderr(s1, s2, n)
        return m / area, e / area

    prof, prof_e = resolved(0, nr, area_r)
    prof1, prof1_e = resolved(nr, nr, area_r)
    mp, mp_e = resolved(2 * nr, npx * npx, pix_area)
    mp1, mp1_e = resolved(2 * nr + npx * npx, npx * npx, pix_area)
    tm, tm_e = resolved(2 * nr + 2 * npx * npx, npx * npx, pix_area)
    shape = (npx, npx)
    return SlabResult(
        n_photons=n,
        total_reflectance=np.float64(R), total_reflectance_stderr=np.float64(R_e),
        total_transmittance=np.float64(T), total_transmittance_stderr=np.float64(T_e),
        specular=np.float64(specular), specular_stderr=np.float64(0.0),
        absorbed=np.float64(A), absorbed_stderr=np.float64(A_e),
        lost=np.float64(lost), roulette_net=np.float64(lane_sums[10] / n),
        single_reflectance=np.float64(R1), single_reflectance_stderr=np.float64(R1_e),
        single_transmittance=np.float64(T1), single_transmittance_stderr=np.float64(T1_e),
        r_edges=r_edges, profile_values=prof, profile_errors=prof_e,
        single_profile_values=prof1, single_profile_errors=prof1_e,
        map_edges=np.linspace(-h, h, npx + 1),
        surface_map=mp.reshape(shape), surface_map_errors=mp_e.reshape(shape),
        single_surface_map=mp1.reshape(shape), single_surface_map_errors=mp1_e.reshape(shape),
        transmission_map=tm.reshape(shape), transmission_map_errors=tm_e.reshape(shape),
        iterations=int(iterations),
    )
