"""Resolved config sections → library objects: :class:`~birefjax.medium.Medium`,
mesh, sample set, :class:`~birefjax.render.PinholeCamera`,
:class:`~birefjax.render.Scene` and :class:`~birefjax.render.RenderSettings`.

Spectral media: σ given as 3 RGB values is interpolated linearly in λ between
the R, G, B primaries (``render.spectral.rgb_values_to_bands``,
``RGB_PRIMARY_WAVELENGTHS_NM``)
and the indices follow the crystal dispersion of
:func:`birefjax.materials.dispersive_medium`.
"""

import contextlib
import dataclasses
import math

from .sections import MediumConfig, RenderConfig, SceneSections, add_check

__all__ = [
    "build_camera",
    "build_medium",
    "build_mesh",
    "build_samples",
    "build_scene",
    "check_dispersion",
    "load_scene_config",
    "render_settings",
    "render_with_cost",
    "spectral_medium",
]


def build_medium(medium: MediumConfig, dtype=None):
    """``[medium]`` → :class:`~birefjax.medium.Medium` (σa, σs per band;
    ``dtype`` default: JAX's default float)."""
    import jax.numpy as jnp

    from ..medium import Medium

    return Medium(
        sigma_a=jnp.asarray(medium.sigma_a, dtype=dtype),
        sigma_s=jnp.asarray(medium.sigma_s, dtype=dtype),
        g=medium.g,
        n_o=medium.n_o,
        delta_n=medium.delta_n,
        optic_axis=medium.optic_axis,
        n_outside=medium.n_outside,
    )


def check_dispersion(render: RenderConfig):
    """``[render]`` in spectral mode with a crystal: the band range (and, in
    ``"shape"`` mode, ``reference_nm``) must lie inside the crystal's fitted
    range (:func:`birefjax.materials.crystal`). Returns ``(key, message)``
    or None; run by ``RenderConfig.validate`` at config load
    (:func:`birefjax.scene.sections.add_check`)."""
    if render.color != "spectral" or render.dispersion == "none":
        return None
    from ..errors import InputError
    from ..materials import crystal

    lo, hi = render.range_nm
    try:
        c = crystal(render.dispersion)
    except InputError as e:
        return "dispersion", str(e)
    clo, chi = c.range_nm
    if lo < clo or hi > chi:
        return "range_nm", f"{lo:g}-{hi:g} nm is outside the {c.name} dispersion range {clo:g}-{chi:g} nm ({c.source})"
    if render.dispersion_mode == "shape" and not clo <= render.reference_nm <= chi:
        return "reference_nm", f"{render.reference_nm:g} nm is outside the {c.name} dispersion range {clo:g}-{chi:g} nm"
    return None


add_check(RenderConfig, check_dispersion)


def spectral_medium(medium: MediumConfig, render, dtype=None):
    """``(wavelengths_nm, Medium)`` at ``render.bands`` band centres over
    ``render.range_nm`` with per-band ``n_o``, ``delta_n`` (the crystal
    ``render.dispersion`` in ``render.dispersion_mode``, or the same indices
    in every band) and σa, σs (3 values: RGB at
    ``render.spectral.RGB_PRIMARY_WAVELENGTHS_NM``, linear in λ)."""
    from ..materials import dispersive_medium
    from ..render.spectral import band_wavelengths, rgb_values_to_bands

    wl = band_wavelengths(render.bands, render.range_nm)
    base = build_medium(dataclasses.replace(
        medium, sigma_a=tuple(rgb_values_to_bands(medium.sigma_a, wl)),
        sigma_s=tuple(rgb_values_to_bands(medium.sigma_s, wl))), dtype)
    crystal = None if render.dispersion == "none" else render.dispersion
    med = dispersive_medium(base, wl, crystal=crystal, reference_nm=render.reference_nm,
                            mode="none" if crystal is None else render.dispersion_mode)
    return wl, med


def build_camera(camera, dtype=None):
    """``[camera]`` → :class:`~birefjax.render.PinholeCamera` (fov in radians)."""
    from ..render import PinholeCamera

    c = camera
    return PinholeCamera(c.eye, c.look_at, c.up, fov=math.radians(c.fov_deg), width=c.width, height=c.height, dtype=dtype)


def build_mesh(scene, resolve=None):
    """``[scene]`` → validated mesh: the file ``scene.mesh`` (through
    ``resolve``, e.g. ``RunContext.resolve`` for paths relative to the
    config) or the procedural solid of ``scene.shape`` (the cup, or an
    icosphere of ``sphere_radius`` about ``sphere_center``)."""
    from ..geometry import cup_mesh, load_mesh, sphere_mesh, validate_mesh

    if scene.mesh:
        return load_mesh(resolve(scene.mesh) if resolve else scene.mesh)
    if scene.shape == "sphere":
        return validate_mesh(sphere_mesh(scene.sphere_radius, scene.sphere_subdivisions, scene.sphere_center))
    return validate_mesh(cup_mesh(scene.cup_height, scene.cup_radius, scene.cup_wall, scene.cup_base,
                                  scene.cup_segments, scene.cup_rings))


def build_samples(mesh, render, *, seed: int = 0, dtype=None, medium=None, bvh=None):
    """The mesh sample set of the multiple-scattering gather, from
    ``render.sample_set``: ``"centroids"`` (deterministic,
    :func:`birefjax.geometry.centroid_samples`) or ``"stratified"``
    (:func:`birefjax.geometry.sample_mesh` with the key
    ``fold_in(key(seed), 1)``). Returns ``birefjax.geometry.MeshSamples``.

    The size follows the medium (:mod:`birefjax.scene.density`, Jensen &
    Buhler 2002 §3): with ``render.n_mesh_samples = 0`` the spacing
    h = ``render.sample_spacing`` · ℓ′_min (ℓ′ = 1/σt′, smallest over the
    channels of ``medium``, a :class:`~birefjax.medium.Medium` or
    :class:`~birefjax.scene.MediumConfig`) gives N = ⌈A/h²⌉ stratified
    points, or k = ⌈√(max face area)/h⌉ parts per face edge for the
    centroids, capped at ``render.max_mesh_samples`` (warns). A forced count
    (``n_mesh_samples > 0``) is used as given and warns
    (:class:`~birefjax.scene.density.CoarseSamplesWarning`) when ``medium``
    is given and the set is coarser than the target. ``medium`` None: the
    count must be forced.

    Thin walls: with ``render.thickness = "local"``, ``render.wall_spacing``
    = c > 0 and a derived count, ``bvh`` (of ``mesh``; built here when None)
    casts one ray along −n from each face's centroid
    (:func:`birefjax.geometry.local_thickness`) and a face of local
    thickness d_f < ℓ′/c gets spacing f · c · d_f: per face for the centroids
    (:func:`~birefjax.scene.density.wall_subdivision`: thick faces keep the
    medium's k), the smallest face spacing everywhere for the stratified set.
    A forced count is used as given."""
    import warnings

    import jax
    import numpy as np

    from ..errors import InputError
    from ..geometry import centroid_samples
    from .density import (
        CoarseSamplesWarning,
        centroid_subdivision,
        check_spacing,
        spacing_target,
        wall_subdivision,
    )

    n = int(render.n_mesh_samples)
    target = None if medium is None else spacing_target(medium, render.sample_spacing)
    if n == 0:
        if target is None:
            raise InputError("render.n_mesh_samples = 0 (derive from the medium) needs the medium")
        face_h = _wall_face_spacing(mesh, render, target, bvh, dtype)
        if render.sample_set == "centroids":
            k = centroid_subdivision(mesh.face_areas(), target)
            n = mesh.n_faces * k * k
            if face_h is not None:
                per_face = wall_subdivision(mesh.face_areas(), face_h, k)
                n = int(np.sum(per_face**2))
                if n > mesh.n_faces * k * k and n <= render.max_mesh_samples:
                    samples = centroid_samples(mesh, per_face=per_face, dtype=dtype)
                    return jax.block_until_ready(samples)
                if n > render.max_mesh_samples:
                    warnings.warn(f"render.max_mesh_samples: the thin walls ask for {n} gather samples (render.wall_spacing); "
                                  f"the walls keep the medium's spacing {target:.3g} mm", CoarseSamplesWarning, stacklevel=2)
                    n = mesh.n_faces * k * k
        else:
            from ..geometry.samples import n_samples_for_spacing

            h = target if face_h is None else float(np.min(face_h))
            n = n_samples_for_spacing(mesh, h) if math.isfinite(h) else mesh.n_faces
        if n > render.max_mesh_samples:
            warnings.warn(f"render.max_mesh_samples: the medium asks for {n} gather samples (spacing {target:.3g} mm); "
                          f"capped at {render.max_mesh_samples}", CoarseSamplesWarning, stacklevel=2)
            n = render.max_mesh_samples
            target = None  # the cap was warned about; no second warning
    if render.sample_set == "centroids":
        samples = centroid_samples(mesh, n, dtype=dtype)
    else:
        from ..geometry import sample_mesh

        samples = sample_mesh(jax.random.fold_in(jax.random.key(seed), 1), mesh, n, dtype=dtype)
    if target is not None:
        check_spacing(samples.areas, target)
    return jax.block_until_ready(samples)


def _wall_face_spacing(mesh, render, target, bvh, dtype):
    """Per-face target spacing of thin walls (``birefjax.scene.density.wall_spacing``)
    or None when the wall rule is off (semi-infinite walls, c = 0, no extinction)."""
    if render.thickness != "local" or render.wall_spacing <= 0 or not render.multiple or not math.isfinite(target):
        return None
    import jax
    import numpy as np

    from ..geometry import build_bvh, local_thickness
    from .density import wall_spacing

    if bvh is None:
        bvh = build_bvh(mesh, dtype=dtype)
    tris = np.asarray(mesh.triangles(), np.float64)
    centroids = jax.numpy.asarray(tris.mean(axis=1), bvh.scale.dtype)
    d = np.asarray(jax.jit(local_thickness)(bvh, centroids, jax.numpy.asarray(mesh.face_normals(), centroids.dtype)))
    return wall_spacing(d, target, render.wall_spacing, render.sample_spacing)


def _timed(timings, name):
    return timings.timed(name) if timings is not None else contextlib.nullcontext()


def build_scene(cfg, *, dtype=None, timings=None, resolve=None):
    """A :class:`~birefjax.render.Scene` from a config with ``medium``,
    ``scene``, ``camera``, ``render`` and ``seed`` (e.g.
    :class:`~birefjax.scene.SceneSections`): mesh → BVH, sample set, light,
    camera, background and, with ``render.gather = "tree"``, the samples'
    cluster tree, with ``render.thickness = "local"`` the samples' local wall
    thickness instead (host work; timed as ``mesh.build_s``, ``bvh.build_s``,
    ``samples.build_s``, ``sample_tree.build_s``, ``sample_thickness.build_s`` in ``timings``). In spectral mode the medium, the
    light (``light_irradiance[0]`` × ``render.light_spectrum``) and the
    background (Mallett–Yuksel basis under D65) are per band. Returns
    ``(scene, info)`` with ``info = {n_faces, n_samples, surface_area_mm2}``."""
    import jax.numpy as jnp

    from ..geometry import DirectionalLight, build_bvh
    from ..render import Scene

    if dtype is None:
        dtype = jnp.zeros(()).dtype
    sc = cfg.scene
    with _timed(timings, "mesh.build_s"):
        mesh = build_mesh(sc, resolve)
    with _timed(timings, "bvh.build_s"):
        bvh = build_bvh(mesh, dtype=dtype)
    background = jnp.asarray(sc.background, dtype)
    if cfg.render.color == "spectral":
        from ..render.spectral import light_spectrum, rgb_to_bands_radiance

        wl, medium = spectral_medium(cfg.medium, cfg.render, dtype)
        irradiance = jnp.asarray(sc.light_irradiance[0] * light_spectrum(wl, cfg.render.light_spectrum), dtype)
        background = jnp.asarray(rgb_to_bands_radiance(sc.background, wl), dtype)
    else:
        medium = build_medium(cfg.medium, dtype)
        # One light value is a grey light: spread over the RGB background's
        # channels (a (1,) light with the 3-valued background cannot broadcast).
        irradiance = jnp.broadcast_to(jnp.asarray(sc.light_irradiance, dtype), (max(len(sc.light_irradiance), len(sc.background)),))
    with _timed(timings, "samples.build_s"):
        samples = build_samples(mesh, cfg.render, seed=cfg.seed, dtype=dtype, medium=medium, bvh=bvh)
    scene = Scene(
        medium=medium,
        camera=build_camera(cfg.camera, dtype),
        bvh=bvh,
        samples=samples,
        light=DirectionalLight(jnp.asarray(sc.to_light, dtype), irradiance),
        light_angular_radius=jnp.asarray(math.radians(sc.light_angular_radius_deg), dtype),
        background=background,
    )
    if cfg.render.multiple and cfg.render.thickness == "local":
        from ..render import with_sample_thickness

        with _timed(timings, "sample_thickness.build_s"):
            scene = with_sample_thickness(scene)
        if cfg.render.gather in ("tree", "auto"):  # the wall gather's tree: ordered by position and normal
            from ..render import with_sample_tree

            with _timed(timings, "sample_tree.build_s"):
                scene = with_sample_tree(scene, oriented=True)
    elif cfg.render.multiple and cfg.render.gather in ("tree", "auto"):
        from ..render import with_sample_tree

        with _timed(timings, "sample_tree.build_s"):
            scene = with_sample_tree(scene)
    from .density import spacing_target

    info = {"n_faces": mesh.n_faces, "n_samples": samples.n, "surface_area_mm2": float(samples.total_area),
            "sample_spacing_mm": math.sqrt(float(jnp.max(samples.areas))),
            "spacing_target_mm": spacing_target(medium, cfg.render.sample_spacing)}
    return scene, info


def render_settings(render, delta_n, *, birefringent: bool = True):
    """Static :class:`~birefjax.render.RenderSettings` of ``[render]`` for a
    medium with ``delta_n`` (scalar or per band): the e-ray is traced only
    when ``birefringent`` and some Δn ≠ 0 (``RenderSettings.for_medium``)."""
    from ..render import RenderSettings

    r = render
    s = RenderSettings(
        single_o=r.single,
        single_e=r.single or r.multiple,
        multiple=r.multiple,
        specular=r.specular,
        samples_per_ray=r.samples_per_ray,
        profile=r.profile,
        entry_distance=r.entry_distance,
        n_mesh_samples=r.n_mesh_samples,
        fresnel=r.fresnel,
        gather=r.gather,
        gather_accuracy=r.gather_accuracy,
        gather_query_block=r.gather_query_block,
        thickness=r.thickness,
        slab_profile=r.slab_profile,
        bounces=r.bounces,
        bounce_directions=r.bounce_directions,
        bounce_closure=r.bounce_closure,
        ballistic=r.ballistic,
    )
    return s.for_medium(delta_n if birefringent else 0.0)


def load_scene_config(path, overrides: dict | None = None, cls=None):
    """The scene sections of a TOML config file as ``cls`` (default
    :class:`~birefjax.scene.SceneSections`), with dotted-key overrides
    (``{"camera.width": 64}``). Top-level keys and tables that ``cls`` does
    not declare (e.g. another experiment's ``[output]``) are left out; the
    rest is checked strictly (ConfigError naming the file and key)."""
    from .. import config as C

    cls = SceneSections if cls is None else cls
    raw = C.read_toml(path)
    names = {f.name for f in dataclasses.fields(cls)}
    raw = {k: v for k, v in raw.items() if k in names}
    raw = C.apply_overrides(raw, [(k.split("."), v) for k, v in (overrides or {}).items()])
    return C.build(cls, raw, path=path)


def render_with_cost(scene, settings, *, block: int = 2048, cache: dict | None = None, repeat: int = 1,
                     fast_compile: bool = False):
    """Render ``scene`` with ``settings`` (:func:`birefjax.render.render_image`)
    and return ``(images, cost)`` with ``cost = {"compile_s", "run_s", "stages"}``.

    ``cache`` (a dict) keeps the visibility and irradiance passes (they
    depend on camera, mesh and light only) across calls; their run time,
    measured once, is charged to every render that needs them (visibility
    always, irradiance when ``settings.multiple``), so costs compare whole
    renders. With ``repeat`` > 1 the render is repeated and the best run
    time per stage is kept (the first call's compile time). ``fast_compile``
    as in :func:`birefjax.render.render_image`."""
    from ..render import render_image
    from ..timing import Timings

    cache = {} if cache is None else cache
    tv = None
    for _ in range(max(1, repeat)):
        t = Timings()
        out = render_image(scene, settings, timings=t, prefix="", visibility=cache.get("visibility"),
                           irradiance=cache.get("irradiance"), block=block, fast_compile=fast_compile)
        if tv is None:
            tv = dict(t.values)
        else:
            for k, v in t.values.items():
                if k.endswith(".run_s"):
                    tv[k] = min(tv.get(k, v), v)
    for stage in ("visibility", "irradiance"):
        if f"{stage}.run_s" in tv and f"{stage}.run_s" not in cache:
            cache[f"{stage}.run_s"] = tv[f"{stage}.run_s"]
            cache[f"{stage}.compile_s"] = tv.get(f"{stage}.compile_s", 0.0)
    cache["visibility"] = out.pop("visibility")
    irr = out.pop("irradiance", None)
    if irr is not None:
        cache["irradiance"] = irr
    stages = {k[:-6]: v for k, v in tv.items() if k.endswith(".run_s")}
    stages.setdefault("visibility", cache.get("visibility.run_s", 0.0))
    if settings.multiple:
        stages.setdefault("irradiance", cache.get("irradiance.run_s", 0.0))
    compile_s = sum(v for k, v in tv.items() if k.endswith(".compile_s"))
    return out, {"compile_s": compile_s, "run_s": float(sum(stages.values())), "stages": stages,
                 "gather": gather_record(settings, out.get("gather_method"))}


def gather_record(settings, method: str | None = None) -> dict:
    """Which multiple-scattering gather ``settings`` run, for timings.json:
    ``{"method": "dense" | "tree", "accuracy": ε or None}`` (None when
    multiple scattering is off: ``method`` None). ``method``: the one
    :func:`birefjax.render.render_image` resolved ``"auto"`` to (its
    ``gather_method``)."""
    if not settings.multiple:
        return {"method": None, "accuracy": None}
    m = method or settings.gather
    return {"method": m, "accuracy": settings.gather_accuracy if m == "tree" else None}
