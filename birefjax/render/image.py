"""The image pass's driver: :class:`Scene` and :func:`render_image`.

:func:`render_image` runs the stages of :mod:`birefjax.render.stages`
(visibility → host compaction → surface shading → sample irradiance →
multiple-scattering gather) with compile and run times kept apart, the
gather's host preparation (lit samples, the tree and its interaction lists,
:mod:`birefjax.render.gather`) between them.

Radiance units: per unit light irradiance (the light's colour multiplies).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .gather import gather_compiler_options
from .scene import Scene
from .settings import RenderSettings
from .stages import (
    compact_indices,
    gather_boundary,
    gather_settings,
    irradiance_stage,
    multiple_scattering,
    primary_visibility,
    scatter_to_image,
    shade_surface,
)


def resolve_profile(name: str):
    """The registered :class:`birefjax.scatter.Profile` called ``name``
    (:func:`birefjax.scatter.profile`; callable as ``f(r, sigma_a,
    sigma_s_prime, eta, *, g=0.0, **knobs) -> Rd``; unknown names raise
    :class:`birefjax.errors.InputError`)."""
    from ..scatter import profile

    return profile(name)


def with_sample_tree(scene: Scene, *, leaf_size: int | None = None, oriented: bool | None = None) -> Scene:
    """``scene`` with the cluster tree of its sample points attached
    (:func:`birefjax.render.build_sample_tree`, host work, once per sample
    set); kept when it already holds the tree of these points.
    ``oriented`` True: the tree ordered by position and normal (the wall
    gather's, :mod:`birefjax.render.gather.walltree`); None: either kind
    is kept (the semi-infinite gather reads both)."""
    from .gather import DEFAULT_LEAF_SIZE, build_sample_tree, points_fingerprint

    pts = np.asarray(scene.samples.points)
    t = scene.sample_tree
    if (t is not None and t.n_samples == pts.shape[0] and t.fingerprint == points_fingerprint(pts) and leaf_size in (None, t.leaf_size)
            and oriented in (None, t.oriented)):
        return scene
    tree = build_sample_tree(pts, leaf_size=DEFAULT_LEAF_SIZE if leaf_size is None else leaf_size, dtype=scene.samples.points.dtype,
                             normals=np.asarray(scene.samples.normals) if oriented else None)
    return eqx.tree_at(lambda s: s.sample_tree, scene, tree, is_leaf=lambda x: x is None)


def with_sample_thickness(scene: Scene) -> Scene:
    """``scene`` with ``sample_thickness`` set: the local wall thickness at
    each sample along −n (:func:`birefjax.geometry.local_thickness`, one BVH
    cast per sample, geometry only); kept when it is already there for this
    many samples."""
    d = scene.sample_thickness
    if d is not None and jnp.shape(d) == (scene.samples.n,):
        return scene
    from ..geometry import local_thickness

    s = scene.samples
    d = jax.jit(local_thickness)(scene.bvh, s.points, s.normals)
    return eqx.tree_at(lambda sc: sc.sample_thickness, scene, d, is_leaf=lambda x: x is None)


# ---------------------------------------------------------------------------
# Driver: all stages, with compile and run times kept apart.
# ---------------------------------------------------------------------------

# XLA options for the shading stage when its run time is small next to its
# compile time (``render_image(fast_compile=True)``, the CI smoke size): no
# LLVM backend optimisation. Same program, same results up to rounding.
# Only the shading stage uses it: with the BVH passes (visibility,
# irradiance) at this level the traversal missed rays aimed exactly at a mesh
# vertex (69 of 3202 vertex/edge-aimed rays on a sphere, float32; none at the
# default level, and the same rays' triangle tests hit at both levels), and
# compiling those two passes at the default level costs the smoke cup only
# +0.4 s (14.0 → 14.4 s wall, papers/gao-xiao/rendering.md).
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}


def compile_stage(fn, *args, compiler_options=None, **kw):
    """Ahead-of-time compile ``fn(*args, **kw)`` (arrays traced, everything
    else static, as ``eqx.filter_jit`` would). Returns ``(call, compile_s)``
    where ``call()`` runs the compiled program on these arguments; the
    program comes from the library's one keyed cache
    (:func:`birefjax.cache.compile_cached`), so new array values (material,
    light) never recompile."""
    from ..cache import compile_cached

    return compile_cached(fn, *args, compiler_options=compiler_options, **kw)


def _timed(timings, name, fn, *args, compiler_options=None, **kw):
    """Compile (timed as ``name.compile_s``, 0 when cached) and run once
    (``name.run_s``)."""
    import time

    call, compile_s = compile_stage(fn, *args, compiler_options=compiler_options, **kw)
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    if timings is not None:
        timings.add(f"{name}.compile_s", compile_s)
        timings.add(f"{name}.run_s", time.perf_counter() - t0)
    return out



@functools.lru_cache(maxsize=64)
def _split_points(fn, devices: tuple, batched: tuple):
    """``fn(scene, settings, *args, **kw)`` with the per-point ``args``
    (``batched``) split over ``devices`` (:func:`birefjax.parallel.split_batch`);
    ``scene``, ``settings`` and the other args replicated. Cached, so the
    compiled stage is reused."""
    from ..parallel import split_batch

    def stage(scene, settings, *args, **kw):
        return split_batch(lambda *a: fn(scene, settings, *a, **kw), devices, batched)(*args)

    stage.__name__ = f"{fn.__name__}_split"
    return stage


def _on_devices(fn, devices: tuple, batched: tuple):
    return fn if len(devices) < 2 else _split_points(fn, devices, batched)


def gather_inputs(scene: Scene, settings: RenderSettings, x, n_valid: int, irradiance, *, E_bounce=None, timings=None, prefix: str = "",
                  walls=None):
    """Host preparation of the multiple-scattering gather for the shading
    points ``x`` (the first ``n_valid`` real; :func:`render_image` and the
    image fit, :func:`birefjax.fit.fit_image`, share it): the lit samples
    (unlit ones add exactly nothing), ``settings.gather = "auto"`` resolved
    (:func:`birefjax.render.gather.choose_gather`), and either the tree of
    the sample points and its interaction lists for ``x`` (cached:
    :mod:`birefjax.render.gather.lists`) or the dense gather's lit subset.
    ``E_bounce``: the bounce light at the samples (:func:`bounce_light`), or
    None; samples it reaches count as lit. Geometry only: a new material
    reuses all of it. Returns ``(settings, gather_scene, gather_irradiance,
    plan, E_bounce)`` (``plan`` None for the dense gather; ``E_bounce`` cut
    to the dense gather's lit subset, None when not given).

    ``settings.thickness = "local"``: ``walls`` = the shading points'
    ``(normals, thickness)``; the tree is then the oriented one and the plan
    the wall gather's (:func:`birefjax.render.gather.cached_wall_plan`).
    Without ``walls`` the local path stays dense."""
    from .gather import (
        cached_plan,
        cached_wall_plan,
        choose_gather,
        lit_samples,
        lit_subset,
    )

    lit = lit_samples(irradiance)  # host: unlit samples add exactly nothing (render.gather.lists)
    if E_bounce is not None:
        lit = lit | lit_samples(E_bounce)
    local = settings.thickness == "local"
    if local and walls is None and settings.gather == "auto":
        settings = settings.replace(gather="dense")
    settings = settings.replace(gather=choose_gather(settings, int(lit.sum())))
    gscene, girr, plan = scene, irradiance, None
    if settings.gather == "tree":  # host: the tree of these points (kept when it matches, else built)
        import time

        t0 = time.perf_counter()
        tree0 = scene.sample_tree
        gscene = with_sample_tree(scene, oriented=True if local else None)
        if timings is not None and gscene.sample_tree is not tree0:
            timings.add(f"{prefix}sample_tree.build_s", time.perf_counter() - t0)
        if settings.gather_query_block == 0:  # host: static block size from these points
            from .gather import default_query_block

            settings = settings.replace(gather_query_block=default_query_block(np.asarray(x)[: max(1, int(n_valid))], gscene.sample_tree))
        t0 = time.perf_counter()  # host: interaction lists of these points (cached: a new material reuses them)
        if local:
            n, d = (np.asarray(a) for a in walls)
            plan = cached_wall_plan(np.asarray(x), n, d, gscene.sample_tree, np.asarray(scene.samples.normals),
                                    np.asarray(scene.sample_thickness), settings.gather_accuracy, settings.gather_query_block, lit)
        else:
            plan = cached_plan(x, gscene.sample_tree, settings.gather_accuracy, settings.gather_query_block, lit)
        if timings is not None:
            timings.add(f"{prefix}gather_plan.build_s", time.perf_counter() - t0)
    else:
        gscene, girr = lit_subset(scene, irradiance, lit)
        if E_bounce is not None and not lit.all():
            E_bounce = E_bounce[jnp.asarray(np.flatnonzero(lit).astype(np.int32))]
    return settings, gscene, girr, plan, E_bounce


def render_image(scene: Scene, settings: RenderSettings, *, timings=None, prefix: str = "", visibility=None, irradiance=None, block: int = 2048, fast_compile: bool = False, devices=None) -> dict:
    """Render all terms of ``scene``. Returns numpy images ``(H, W, ch)``:
    ``total``, ``single_o``, ``single_e``, ``multiple``, ``specular``,
    ``background`` and ``(H, W)`` ``depth``, ``mask``; plus ``visibility``
    and ``irradiance`` (reusable by a second variant with the same camera,
    mesh and light).

    Stage timings go to ``timings`` (a :class:`birefjax.timing.Timings`) as
    ``{prefix}{stage}.compile_s`` / ``.run_s``. ``fast_compile``: compile
    the shading stage with :data:`FAST_COMPILE_OPTIONS` (for small images,
    where compile dominates; the BVH passes and the gather keep full
    optimisation).

    Multiple scattering: the gather runs over the lit samples only (exact:
    the others have weight 0) and ``settings.gather = "auto"`` is resolved
    by :func:`birefjax.render.gather.choose_gather` (``gather_method``
    in the result); the tree's interaction lists are built on the host and
    cached (:mod:`birefjax.render.gather.lists`).

    ``devices`` (:func:`birefjax.parallel.resolve_devices`; default all local
    devices of the default backend): the shading and the gather split the
    visible pixels (query points) over a device mesh (``jax.shard_map``,
    scene and samples replicated); each pixel's value is the one-device
    value (papers/devices.md). The tree gather's interaction lists
    (:mod:`birefjax.render.gather.lists`) split their query blocks over the
    same devices inside :func:`birefjax.render.gather_tree` (with several
    processes, the devices of all of them). The visibility and irradiance
    passes (BVH traversal) run on one device.
    ``n_devices`` in the result.
    """
    import math

    from ..parallel import note_devices, resolve_devices

    devs = resolve_devices(devices)
    fc = FAST_COMPILE_OPTIONS if fast_compile else None
    cam = scene.camera
    H, W = cam.height, cam.width
    P = H * W
    if visibility is None:
        visibility = _timed(timings, f"{prefix}visibility", primary_visibility, scene.bvh, cam, scene.light.to_light, block=block)
    vis = visibility
    idx, n_valid = compact_indices(vis.mask, math.lcm(block, len(devs)))
    j = jnp.asarray(idx)
    x, n, d, lit = vis.point[j], vis.normal[j], vis.direction[j], vis.lit[j]
    surface = settings.replace(bounces=0, bounce_directions=RenderSettings.bounce_directions, ballistic=False,
                               bounce_closure=False)  # one shading program for every bounce count
    faces = ()
    if surface.entry_distance == "mesh" and (surface.single_o or surface.single_e):  # the casts once per geometry, η and σt
        faces = (entry_faces(scene, surface, x, n, d, lit, timings=timings, prefix=prefix),)
    shade = _on_devices(shade_surface, devs, (True,) * (4 + len(faces)))
    sh = _timed(timings, f"{prefix}shade", shade, scene, surface, x, n, d, lit, *faces, compiler_options=fc)
    note_devices("render.shade", len(devs))
    ch = sh.specular.shape[1:]
    multiple = jnp.zeros_like(sh.specular)
    if settings.multiple:
        if irradiance is None:
            irradiance = _timed(timings, f"{prefix}irradiance", irradiance_stage, scene)
        local = settings.thickness == "local"
        bounce = {}
        if settings.bounces or settings.ballistic:  # light between surfaces (render.bounce, render.ballistic)
            bounce["E_bounce"] = bounce_light(scene, settings, irradiance, timings=timings, prefix=prefix)
        extra, batched = (), (True, True, False)
        if local:  # one cast per sample (once per sample set) and one per visible pixel
            scene, extra = local_walls(scene, x, n, timings=timings, prefix=prefix)
            batched = (True, True, False, True, True)
        settings, gscene, girr, plan, e_b = gather_inputs(scene, settings, x, n_valid, irradiance, E_bounce=bounce.get("E_bounce"),
                                                          timings=timings, prefix=prefix, walls=extra or None)
        if bounce:
            bounce["E_bounce"] = e_b
        # dense gather: the points split over the devices here; the tree's interaction lists: their query
        # blocks split inside gather_tree (each device sums whole blocks; several processes: all their devices)
        # the per-sample boundary (entry split, modes) as a stage of its own: the gather program then takes it
        # as arrays, and the variants with and without double refraction share it (stages.gather_settings)
        boundary = _timed(timings, f"{prefix}boundary", gather_boundary, gscene, settings, girr.shape[1:])
        if local:  # host: the η rows of the slab pair's per-material table these samples' η span
            from ..scatter import slab_eta_rows

            settings = settings.replace(slab_eta_rows=slab_eta_rows(settings.slab_profile, np.asarray(boundary[2])))
        ms = _on_devices(multiple_scattering, devs, batched) if plan is None else multiple_scattering
        multiple = _timed(timings, f"{prefix}gather", ms, gscene, gather_settings(settings.replace(bounce_closure=False)), x, sh.exit_law, girr, *extra, plan=plan,
                          devices=None if plan is None else devs, compiler_options=gather_compiler_options(), boundary=boundary,
                          **bounce)
        note_devices("render.gather", len(devs))
    img = lambda v: scatter_to_image(v, idx, n_valid, P).reshape((H, W) + ch)
    out = {
        "specular": img(sh.specular),
        "single_o": img(sh.single_o),
        "single_e": img(sh.single_e),
        "multiple": img(multiple),
    }
    mask = np.asarray(vis.mask).reshape(H, W)
    bg = np.broadcast_to(np.asarray(scene.background, np.float32), ch)
    out["background"] = np.where(mask[..., None], 0.0, bg).astype(np.float32)
    out["total"] = (out["specular"] + out["single_o"] + out["single_e"] + out["multiple"] + out["background"]).astype(np.float32)
    out["depth"] = np.asarray(vis.depth, np.float32).reshape(H, W)
    out["mask"] = mask.astype(np.float32)
    out["visibility"] = vis
    out["irradiance"] = irradiance
    out["n_visible"] = n_valid
    out["n_devices"] = len(devs)
    out["gather_method"] = settings.gather if settings.multiple else None  # "auto" resolved
    return out


# How far σt (any channel) may move from the one the kept entry faces were recorded at before they are
# recorded again (entry_faces; papers/thin-walls.md, "The mesh entry distances kept"): the σtc
# quantiles move with 1/σt, and a point whose ray then leaves through a neighbouring face gets the held
# face's plane instead (measured on the cup: see the paper).
ENTRY_FACES_RTOL = 0.01

_ENTRY_FACES: dict = {}


def entry_faces(scene, settings, x, n, d, lit, *, timings=None, prefix: str = ""):
    """The single-scattering quadrature points' exit faces for ``entry_distance
    = "mesh"`` (:func:`birefjax.render.stages.entry_faces_stage`, stage
    ``{prefix}entry_faces``; one BVH traversal per pixel, mode pair, channel
    and point), kept for the last geometry, pixels, light direction, indices
    and static settings seen, and reused for a new material while every
    channel's σt stays within :data:`ENTRY_FACES_RTOL` of the one they were
    recorded at (σa, σs, g and the light's colour otherwise move nothing:
    the shading recomputes each distance on its face, so value and gradient
    are the cast's at the recorded σt, and the held face's plane where a
    moved point's ray would leave through another)."""
    from .gather.lists import _key
    from .stages import entry_faces_stage

    med = scene.medium
    key = (_key(x, n, d, lit, scene.bvh.tri_verts, scene.light.to_light, med.n_o, med.delta_n, med.optic_axis, med.n_outside),
           settings.samples_per_ray, settings.single_e, settings.fresnel)
    sig_t = np.reshape(np.asarray(med.sigma_a) + np.asarray(med.sigma_s), -1).astype(np.float64)
    kept = _ENTRY_FACES.get(key)
    if kept is not None and kept[0].shape == sig_t.shape and np.all(np.abs(sig_t / kept[0] - 1) <= ENTRY_FACES_RTOL):
        return kept[1]
    faces = _timed(timings, f"{prefix}entry_faces", entry_faces_stage, scene, settings, x, n, d, lit)
    _ENTRY_FACES.clear()
    _ENTRY_FACES[key] = (sig_t, faces)
    return faces


def ballistic_light(scene, E_lit, *, timings=None, prefix: str = ""):
    """The directional light's unscattered paths (:mod:`birefjax.render.ballistic`),
    host driver: the geometry (cached; ``{prefix}ballistic_geometry.build_s``) at
    the medium's concrete n_o/n_outside (its first channel), then the traced
    :func:`~birefjax.render.ballistic.collimated_light` (``{prefix}ballistic``).
    Returns ``(E_coll, X)`` ``(M, ch_medium)``."""
    import time

    from .ballistic import collimated_geometry, collimated_light

    t0 = time.perf_counter()
    med = scene.medium
    eta = float(np.reshape(np.asarray(med.n_o), -1)[0] / np.reshape(np.asarray(med.n_outside), -1)[0])
    geom = collimated_geometry(scene.bvh, scene.samples, scene.light.to_light, eta)
    if timings is not None:
        timings.add(f"{prefix}ballistic_geometry.build_s", time.perf_counter() - t0)
    return _timed(timings, f"{prefix}ballistic", collimated_light, med, geom, E_lit, scene.samples.areas)


_THICKNESS: dict = {}


def _pixel_thickness(timings, prefix, bvh, x, n):
    """The shading points' wall thickness (:func:`birefjax.geometry.local_thickness`,
    stage ``{prefix}thickness``), kept for the last points and mesh seen
    (geometry only: a re-render with new material values casts nothing)."""
    from ..geometry import local_thickness
    from .gather.lists import _key

    key = _key(x, n, bvh.tri_verts)
    if key not in _THICKNESS:
        _THICKNESS.clear()
        _THICKNESS[key] = _timed(timings, f"{prefix}thickness", local_thickness, bvh, x, n)
    return _THICKNESS[key]


def local_walls(scene, x, n, *, timings=None, prefix: str = ""):
    """``thickness = "local"``'s geometry for the shading points ``x``
    (outward normals ``n``): ``(scene with sample_thickness, (n, d_x))``, d_x
    the points' local wall thickness (:func:`birefjax.geometry.local_thickness`,
    one cast per point, timed as ``{prefix}thickness``, kept for the last points
    and mesh); the arguments :func:`birefjax.render.stages.multiple_scattering`
    takes after ``E_lit``."""
    scene = with_sample_thickness(scene)
    return scene, (n, _pixel_thickness(timings, prefix, scene.bvh, x, n))


def bounce_inputs(scene, settings, E_lit, *, timings=None, prefix: str = "", E_extra=None):
    """:func:`_bounce_inputs` without the samples' boundary: ``(scene, settings, geom, plan)``."""
    return _bounce_inputs(scene, settings, E_lit, timings=timings, prefix=prefix, E_extra=E_extra)[:4]


def _bounce_inputs(scene, settings, E_lit, *, timings=None, prefix: str = "", E_extra=None):
    """Host preparation of the light between surfaces (geometry only; a new
    material reuses it): the rays' geometry (:func:`birefjax.render.bounce.bounce_geometry`,
    cached; timed as ``{prefix}bounce_geometry.build_s``), the scene with
    what the senders' gather needs (the samples' wall thickness for
    ``thickness = "local"``, the sample tree for the tree gather, oriented
    under local walls) and the settings with ``"auto"`` resolved, the tree's
    interaction lists for the senders (the wall plan under local walls; None
    for the dense gather); ``E_extra`` (light entering other than by the
    sources, e.g. the ballistic light) widens the active senders. Returns
    ``(scene, settings, geom, plan, boundary)``: :func:`birefjax.render.bounce.bounce_irradiance`
    of those (and ``E_lit``) is the bounce light, traced in the material;
    ``boundary`` the samples' :func:`birefjax.render.stages.gather_boundary`
    (stage ``{prefix}bounce_boundary``), for every step's gather."""
    import time

    from .bounce import bounce_geometry
    from .gather import (
        cached_plan,
        cached_wall_plan,
        choose_gather,
        default_query_block,
        lit_samples,
    )

    t0 = time.perf_counter()
    geom = bounce_geometry(scene.bvh, scene.samples, settings.bounce_directions)
    if timings is not None:
        timings.add(f"{prefix}bounce_geometry.build_s", time.perf_counter() - t0)
    active = lit_samples(E_lit) | geom.receives
    if E_extra is not None:
        active = active | lit_samples(E_extra)
    local = settings.thickness == "local"
    from .stages import gather_boundary

    if local:  # the wall gather, with the samples' wall thickness (the senders' own)
        scene = with_sample_thickness(scene)
    boundary = _timed(timings, f"{prefix}bounce_boundary", gather_boundary, scene, settings, E_lit.shape[1:])
    if local:
        from ..scatter import slab_eta_rows

        settings = settings.replace(slab_eta_rows=slab_eta_rows(settings.slab_profile, np.asarray(boundary[2])))
    st = settings.replace(gather=choose_gather(settings, int(active.sum())))
    plan = None
    if st.gather == "tree":
        scene = with_sample_tree(scene, oriented=True if local else None)
        snd = np.asarray(geom.senders)
        x = np.asarray(scene.samples.points)[snd]
        if st.gather_query_block == 0:
            st = st.replace(gather_query_block=default_query_block(x, scene.sample_tree))
        if local:
            sn, sd = np.asarray(scene.samples.normals), np.asarray(scene.sample_thickness)
            plan = cached_wall_plan(x, sn[snd], sd[snd], scene.sample_tree, sn, sd, st.gather_accuracy, st.gather_query_block, active)
        else:
            plan = cached_plan(x, scene.sample_tree, st.gather_accuracy, st.gather_query_block, active)
    return scene, st, geom, plan, boundary


_COEFFICIENTS: dict = {}


def _bounce_coefficients(scene, settings, geom, channel_shape, *, timings=None, prefix: str = ""):
    """:func:`birefjax.render.bounce.bounce_coefficients` (stage
    ``{prefix}bounce_coefficients``), kept for the last geometry, indices
    and settings seen: they depend on neither σa, σs nor g."""
    from .bounce import bounce_coefficients
    from .gather.lists import _key

    med = scene.medium
    key = (_key(scene.samples.normals, geom.directions, geom.hit_normal, geom.hit, med.n_o, med.delta_n, med.optic_axis, med.n_outside),
           tuple(channel_shape), settings.single_e, settings.fresnel)
    if key not in _COEFFICIENTS:
        _COEFFICIENTS.clear()
        _COEFFICIENTS[key] = _timed(timings, f"{prefix}bounce_coefficients", bounce_coefficients, scene, settings, geom, tuple(channel_shape))
    return _COEFFICIENTS[key]


def bounce_light(scene, settings, E_lit, *, timings=None, prefix: str = "", E_extra=None):
    """Light between surfaces (:mod:`birefjax.render.bounce`), host driver for
    :func:`render_image` and :func:`birefjax.render.renderer_exitance`: the
    host preparation :func:`bounce_inputs`, then the compiled stage
    (``{prefix}bounce.compile_s`` / ``.run_s``).
    With ``settings.ballistic`` the unscattered light entering elsewhere
    (``E_extra``, else :func:`ballistic_light` here) is a source of every
    bounce and part of the result; with ``settings.bounces = 0`` it is the
    result. Returns E^b ``(M, ch_medium)``."""
    from .bounce import bounce_irradiance
    from .gather import gather_compiler_options

    if settings.ballistic and E_extra is None:
        E_extra = ballistic_light(scene, E_lit, timings=timings, prefix=prefix)[0]
    if not settings.bounces:
        return E_extra
    scene, st, geom, plan, boundary = _bounce_inputs(scene, settings, E_lit, timings=timings, prefix=prefix, E_extra=E_extra)
    # the Fresnel factors of the rays and the samples' boundary: indices only, given as arrays (a new σ reuses the first)
    coef = _bounce_coefficients(scene, st, geom, E_lit.shape[1:], timings=timings, prefix=prefix)
    return _timed(timings, f"{prefix}bounce", bounce_irradiance, scene, st, E_lit, geom, plan=plan, E_extra=E_extra,
                  coefficients=coef, boundary=boundary, compiler_options=gather_compiler_options())
