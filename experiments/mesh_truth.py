"""The cup against its ground truth: the mesh Monte Carlo (issue 15).

The seed's cup (Table II material) under the paper_cup light, simulated by
:func:`birefjax.montecarlo.simulate_mesh` with and without double refraction
(Δn = 0), and rendered by the renderer with the same scene settings:

- **Truth images** (``truth_<variant>.exr`` / ``.png``): the MC face exitance
  seen by the renderer's camera (:func:`birefjax.render.truth_view`: E_f ·
  T(ω_view)/(π c), the renderer's own angular law normalised to the exitance;
  the exit Fresnel is not applied twice), channels ``truth``,
  ``truth_stderr``, ``truth_groups`` (the face-group means: less noise),
  ``truth_multiple`` (MC exitance less its single-scattering part, per group),
  ``renderer_multiple``, ``ratio``.
- **The renderer's error per face group** (coarse groups: orientation × height
  × angle about the cup's axis, ``[mc] n_height``, ``n_angle``): the
  renderer's exitance c·M at the face centroids (multiple scattering) and its
  hemispherically integrated single scattering
  (:func:`birefjax.render.renderer_exitance`) against the MC's multiple and
  single-scattering exitance over the same faces; ``compare_<variant>.png``
  (renderer image | truth image | their ratio | per-group error maps).
- **Inter-reflection**: the Δn = 0 cup once more with
  ``simulate_mesh(reentry=False)`` (light that leaves the mesh never comes
  back: the renderer's world), same key; what the renderer misses.
- **Thin plates** of ``[plates] thickness_l`` transport lengths under a normal
  pencil beam: reflected and transmitted power from the mesh MC against
  ``simulate_slab`` of the same thickness, and the renderer's semi-infinite
  dipole seen through the wall (T_entry · c · ∫ R_d(√(ρ² + d²)) 2πρ dρ).
- **Probe** (``[probe] photons`` > 0): a pencil beam on the cup's outer wall,
  R_d and R(r) against the semi-infinite slab MC (curvature and the 3 mm wall).

Outputs: the images, ``truth_<variant>.npz`` (per-face MC exitance, single
part, errors, face centroids, normals, areas: what ``speed_accuracy`` loads as
its cup truth), ``groups_<variant>.json``, ``summary`` in run.json. Photon
counts are config keys; the cup runs take the BVH path of ``simulate_mesh``
with its grid flight (2026-12-25: 580–980 photons/s warm at load 11–15 on the
shared 2-core machine, was ≈ 130 without the grid; cold compile ≈ 2–3 min per
variant), in resumable chunks of ``mc.chunk_photons`` saved to ``mc.chunk_dir``.
Run: ``birefjax run configs/mesh_truth.toml`` (``--smoke`` for CI).
"""

import dataclasses
import math

from birefjax.config import param, section
from birefjax.scene import SceneSections


@dataclasses.dataclass(frozen=True)
class MCSection:
    """Mesh Monte Carlo of the cup."""

    photons: int = param(8000, doc="photons of each cup run (with and without double refraction)", ge=1)
    reentry_photons: int = param(8000, doc="photons of the cup run without re-entry (Δn = 0); 0 = skip", ge=0)
    batch: int = param(512, doc="photon lanes per stream", ge=1)
    streams: int = param(2, doc="concurrent lane sets", ge=1)
    n_height: int = param(3, doc="face groups: height bins", ge=1)
    n_angle: int = param(6, doc="face groups: angle bins about the cup's axis", ge=1)
    max_noise: float = param(0.2, doc="groups whose MC relative stderr exceeds this are left out of the summary", gt=0)
    single_directions: tuple[int, int] = param((4, 8), doc="quadrature (cos θ, azimuth) of the renderer's single-scattering exitance", ge=1)
    chunk_photons: int = param(0, doc="> 0: each cup run in chunks of this many photons, each saved to chunk_dir when done; a rerun loads the chunks there and runs only the missing ones (resume, or raise photons to add chunks); 0 = one run, nothing saved", ge=0)
    chunk_dir: str = param("runs/mesh_truth_chunks", doc="folder of the chunk files (relative to the working directory; shared by runs of the same MC setting: a file name holds a digest of it)")


@dataclasses.dataclass(frozen=True)
class PlatesSection:
    """Thin plates under a normal pencil beam."""

    enabled: bool = param(True, doc="run the plates")
    thickness_l: tuple[float, ...] = param((1.0, 3.0, 10.0), doc="plate thicknesses in transport lengths 1/(σa + σs(1 − g))", gt=0, nonempty=True)
    width_mm: float = param(100.0, doc="plate width and depth", unit="mm", gt=0)
    photons: int = param(10000, doc="photons per plate (mesh and slab each)", ge=1)


@dataclasses.dataclass(frozen=True)
class ProbeSection:
    """A pencil beam on the cup (mesh MC vs the semi-infinite slab MC)."""

    photons: int = param(0, doc="photons (0 = skip)", ge=0)
    origin: tuple[float, float, float] = param((0.0, -100.0, 30.0), doc="beam origin, outside the cup", unit="mm")
    direction: tuple[float, float, float] = param((0.0, 1.0, 0.0), doc="beam direction (towards the cup)")
    r_max_l: float = param(5.0, doc="profile annuli out to this many transport lengths", gt=0)


@dataclasses.dataclass(frozen=True)
class Config(SceneSections):
    mc: MCSection = section(MCSection)
    plates: PlatesSection = section(PlatesSection)
    probe: ProbeSection = section(ProbeSection)


SMOKE = {
    "camera.width": 32,
    "camera.height": 32,
    "scene.cup_segments": 24,
    "scene.cup_rings": 4,
    "render.n_mesh_samples": 2000,
    "render.samples_per_ray": 2,
    "mc.photons": 256,
    "mc.reentry_photons": 0,
    "mc.chunk_photons": 0,
    "mc.batch": 128,
    "mc.n_height": 2,
    "mc.n_angle": 3,
    "mc.single_directions": [2, 4],
    "plates.thickness_l": [1.0],
    "plates.photons": 256,
}


def _mesh_or_input_error(cfg, resolve=None):
    from birefjax.errors import InputError
    from birefjax.scene import build_mesh

    try:
        return build_mesh(cfg.scene, resolve)
    except ValueError as e:  # the procedural cup's own range check
        raise InputError(f"scene: {e}") from None


def check_inputs(cfg, config_path):
    """Preflight (no JAX): the mesh is closed and outward-wound
    (:func:`birefjax.geometry.validate_mesh`), the probe beam hits it from
    outside (:func:`birefjax.montecarlo.check_mesh_source`), the light has a
    direction. One-line :class:`birefjax.errors.InputError`, exit 2."""
    from pathlib import Path

    from birefjax.errors import InputError
    from birefjax.geometry import validate_mesh
    from birefjax.montecarlo import PencilBeam, check_mesh_source

    base = Path(config_path).resolve().parent
    mesh = validate_mesh(_mesh_or_input_error(cfg, lambda p: base / p))
    import numpy as np

    if not np.linalg.norm(cfg.scene.to_light) > 0:
        raise InputError("scene.to_light: the light needs a nonzero direction")
    if cfg.probe.photons > 0:
        try:
            check_mesh_source(mesh, PencilBeam(cfg.probe.origin, cfg.probe.direction))
        except InputError as e:
            raise InputError(f"probe: {e}") from None


def _grey(cfg, delta_n):
    from birefjax.medium import Medium

    m = cfg.medium
    return Medium(sigma_a=m.sigma_a[0], sigma_s=m.sigma_s[0], g=m.g, n_o=m.n_o, delta_n=delta_n,
                  optic_axis=m.optic_axis, n_outside=m.n_outside)


def _mc_run(cfg, ctx, key, mesh, medium, n, label, **kw):
    import time

    from birefjax.geometry import DirectionalLight
    from birefjax.montecarlo import simulate_mesh

    run = lambda k, m: simulate_mesh(k, mesh, medium, n_photons=m, source=DirectionalLight(cfg.scene.to_light, 1.0),
                                     batch=cfg.mc.batch, streams=cfg.mc.streams, **kw)
    t0 = time.perf_counter()
    if cfg.mc.chunk_photons > 0:
        r = _chunked(cfg, ctx, run, key, mesh, medium, n, label, kw)
    else:
        r = run(key, n)
    wall = time.perf_counter() - t0
    ctx.timings.add(f"mc.{label}.wall_s", wall)
    ctx.log(f"mesh_truth: MC {label}: {r.n_photons} photons in {wall:.1f} s (incl. compile; chunks loaded from disk count), R = {float(r.total_reflectance):.2f} "
            f"± {float(r.total_reflectance_stderr):.2f} mm², incident {float(r.incident):.1f} mm², energy {float(r.energy_balance):.6f}")
    return r, wall


def _chunked(cfg, ctx, run, key, mesh, medium, n, label, kw):
    """``n`` photons (rounded up to whole chunks) as chunks of
    ``mc.chunk_photons`` in ``mc.chunk_dir`` (:func:`birefjax.montecarlo.mesh_chunks.run_in_chunks`):
    files named by the variant and a digest of everything that sets the walk."""
    import jax
    import numpy as np

    from birefjax.montecarlo.mesh import GRID_MAX_PER_CELL
    from birefjax.montecarlo.mesh_chunks import chunk_digest, run_in_chunks

    setting = {
        "vertices": chunk_digest({"v": np.asarray(mesh.vertices).tobytes().hex(), "f": np.asarray(mesh.faces).tobytes().hex()}),
        "medium": {k: np.asarray(getattr(medium, k)).tolist() for k in ("sigma_a", "sigma_s", "g", "n_o", "delta_n", "optic_axis", "n_outside")},
        "to_light": list(cfg.scene.to_light), "seed": cfg.seed, "batch": cfg.mc.batch, "streams": cfg.mc.streams,
        "chunk_photons": cfg.mc.chunk_photons, "dtype": str(jax.numpy.zeros(()).dtype), "kw": kw,
        # the walk's flight (grid cells of at most this many triangles; 0 = safe ball only): chunks
        # of different walks are not mixed even where both are exact
        "grid_max_per_cell": GRID_MAX_PER_CELL,
    }
    stem = f"{label}-{chunk_digest(setting)}"
    folder = cfg.mc.chunk_dir
    r, ran, loaded = run_in_chunks(run, key, n, cfg.mc.chunk_photons, folder, stem, log=lambda m: ctx.log(f"mesh_truth: {m}"))
    ctx.log(f"mesh_truth: MC {label}: {r.n_photons} photons from {ran} new and {loaded} saved chunks in {folder}")
    return r


def _multiple_part(r):
    from birefjax.render import multiple_part

    return multiple_part(r.face_exitance, r.face_exitance_errors, r.single_face_exitance, r.single_face_exitance_errors)


def _group_table(groups, ng, areas, mc, mc_err, ren, max_noise):
    """Renderer vs MC per face group on one mesh (:func:`birefjax.render.compare_groups`)."""
    from birefjax.render import compare_groups

    return compare_groups(mc, mc_err, areas, groups, ren, areas, groups, ng, max_noise=max_noise)


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.geometry import validate_mesh
    from birefjax.render import face_groups, render_image, renderer_exitance, truth_view

    dtype = jnp.zeros(()).dtype
    mesh = validate_mesh(_mesh_or_input_error(cfg, ctx.resolve))
    centroids, normals, areas = mesh.triangles().mean(axis=1), mesh.face_normals(), mesh.face_areas()
    groups, ng = face_groups(centroids, normals, n_height=cfg.mc.n_height, n_angle=cfg.mc.n_angle,
                             z_range=(float(mesh.bounds[0][2]), float(mesh.bounds[1][2])))
    scene0, info = _unit_light_scene(cfg, ctx, dtype)
    key = jax.random.key(cfg.seed)
    summary = {**info, "n_groups": int(ng), "photons": cfg.mc.photons, "variants": {}}
    results = {}
    for name, dn in (("birefringent", cfg.medium.delta_n), ("isotropic", 0.0)):
        medium = _grey(cfg, dn)
        r, wall = _mc_run(cfg, ctx, key, mesh, medium, cfg.mc.photons, name)
        results[name] = r
        scene = dataclasses.replace(scene0, medium=dataclasses.replace(scene0.medium, delta_n=jnp.zeros_like(scene0.medium.delta_n) + dn))
        st = _settings(cfg, dn)
        with ctx.timings.timed(f"render.{name}.wall_s"):
            img = render_image(scene, st, block=cfg.render.block)
        sd = cfg.mc.single_directions
        with ctx.timings.timed(f"renderer_exitance.{name}.wall_s"):
            ms, ss = renderer_exitance(scene, st, centroids, normals, n_mu=sd[0], n_phi=sd[1])
        results[f"{name}.renderer_multiple"] = ms
        fm, fm_err = _multiple_part(r)
        gm, sm = _group_table(groups, ng, areas, fm, fm_err, ms, cfg.mc.max_noise)
        gs, s1 = _group_table(groups, ng, areas, r.single_face_exitance, r.single_face_exitance_errors, ss, cfg.mc.max_noise)
        view = truth_view(scene.bvh, scene.camera, medium, r.face_exitance, r.face_exitance_errors, face_normals=normals,
                          birefringent=st.single_e, fresnel=st.fresnel)
        files = _write_variant(ctx, cfg, name, r, view, img, gm, gs, groups, centroids, normals, areas, ms, ss)
        summary["variants"][name] = {
            "delta_n": dn, "mc_wall_s": wall, "mc_photons": r.n_photons, "mc_photons_per_s_incl_compile": r.n_photons / wall,
            "incident_mm2": float(r.incident), "total_reflectance_mm2": float(r.total_reflectance),
            "total_reflectance_stderr_mm2": float(r.total_reflectance_stderr), "specular_mm2": float(r.specular),
            "absorbed_mm2": float(r.absorbed), "energy_balance": float(r.energy_balance),
            "crossings_mm2": float(np.sum(r.face_exitance * areas)),
            "renderer_exitance_total_mm2": {"multiple": float(np.sum(ms * areas)), "single": float(np.sum(ss * areas))},
            "mc_exitance_total_mm2": {"multiple": float(np.sum(fm * areas)), "single": float(np.sum(r.single_face_exitance * areas))},
            "multiple": sm, "single": s1, "files": files,
        }
        ctx.log(f"mesh_truth: {name}: renderer/MC multiple {sm['ratio']}, single {s1['ratio']} "
                f"({sm['groups_measured']} groups, median noise {sm['median_noise']})")
    if cfg.mc.reentry_photons > 0:
        summary["interreflection"] = _interreflection(cfg, ctx, key, mesh, areas, groups, ng, results)
    if cfg.plates.enabled:
        summary["plates"] = _plates(cfg, ctx, key)
    if cfg.probe.photons > 0:
        summary["probe"] = _probe(cfg, ctx, key, mesh)
    ctx.write_json("summary.json", summary)
    return summary


def _unit_light_scene(cfg, ctx, dtype):
    """The paper_cup scene with a grey light of unit irradiance and no
    background (both tallies and images per unit irradiance)."""
    import jax.numpy as jnp

    from birefjax.geometry import DirectionalLight
    from birefjax.scene import build_scene

    scene, info = build_scene(cfg, dtype=dtype, timings=ctx.timings, resolve=ctx.resolve)
    light = DirectionalLight(scene.light.to_light, jnp.ones((1,), dtype))
    return dataclasses.replace(scene, light=light, background=jnp.zeros((1,), dtype)), info


def _settings(cfg, dn):
    from birefjax.scene import render_settings

    return render_settings(cfg.render, dn).replace(specular=False)


def _write_variant(ctx, cfg, name, r, view, img, gm, gs, groups, centroids, normals, areas, ms, ss):
    import json

    import numpy as np

    from birefjax.config import to_dict
    from birefjax.render import write_truth_view

    face = view.face.reshape(-1)
    m = view.mask.reshape(-1)
    fi = np.clip(face, 0, groups.size - 1)
    law = view.law.reshape(-1)
    g_img = lambda v: np.where(m, np.nan_to_num(v[groups[fi]]) * law, 0.0).reshape(view.mask.shape)
    truth_groups = g_img(gm["truth"] + gs["truth"])
    truth_mult = g_img(gm["truth"])
    ren_mult = np.asarray(img["multiple"], np.float64)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(view.mask & (truth_mult > 0), ren_mult / truth_mult, np.nan)
    attrs = {"birefjax_config": json.dumps(to_dict(cfg), sort_keys=True), "birefjax_variant": name,
             "birefjax_photons": str(r.n_photons),
             "birefjax_compared": "truth = MC face exitance (all outward crossings, exit Fresnel included) × T(view)/(π c); "
                                  "truth_groups: face-group means; ratio = renderer multiple / truth_multiple (groups)"}
    extra = {"truth_groups": truth_groups, "truth_multiple": truth_mult, "renderer_multiple": ren_mult,
             "renderer_single": np.asarray(img["single_o"] + img["single_e"], np.float64)[..., 0], "ratio": np.nan_to_num(ratio)}
    p_exr, p_png = write_truth_view(ctx.path(f"truth_{name}.exr"), view, attributes=attrs, extra_channels=extra)
    np.savez(ctx.path(f"truth_{name}.npz"), face_exitance=r.face_exitance, face_exitance_errors=r.face_exitance_errors,
             single_face_exitance=r.single_face_exitance, single_face_exitance_errors=r.single_face_exitance_errors,
             centroids=centroids, normals=normals, areas=areas, n_photons=r.n_photons, delta_n=float(_dn(cfg, name)),
             incident=float(r.incident), normalisation=r.normalisation)
    rows = [{"group": int(g), "area_mm2": float(gm["area"][g]), "mc_multiple": float(gm["truth"][g]), "mc_multiple_err": float(gm["truth_err"][g]),
             "renderer_multiple": float(gm["model"][g]), "mc_single": float(gs["truth"][g]), "mc_single_err": float(gs["truth_err"][g]),
             "renderer_single": float(gs["model"][g])} for g in np.flatnonzero(gm["area"] > 0)]
    ctx.write_json(f"groups_{name}.json", rows)
    fig = _figure(ctx, cfg, name, ren_mult, truth_mult, view, ratio, gm, gs)
    return [p_exr.name, p_png.name, f"truth_{name}.npz", f"groups_{name}.json", fig]


def _dn(cfg, name):
    return cfg.medium.delta_n if name == "birefringent" else 0.0


def _figure(ctx, cfg, name, ren, truth, view, ratio, gm, gs):
    import numpy as np

    from birefjax.io.png import srgb_encode
    from birefjax.viz import figure, savefig

    mask = view.mask
    exp = 0.9 / max(float(np.percentile(truth[mask], 99.5)) if mask.any() else 1.0, 1e-12)
    fig, ax = figure(2, 3, figsize=(18, 11), layout="constrained")
    ax[0, 0].imshow(srgb_encode(np.clip(ren * exp, 0, 1)), cmap="gray", vmin=0, vmax=1)
    ax[0, 0].set_title("renderer: multiple scattering")
    ax[0, 1].imshow(srgb_encode(np.clip(truth * exp, 0, 1)), cmap="gray", vmin=0, vmax=1)
    ax[0, 1].set_title("mesh MC: multiple-scattering exitance\n(face-group means) × renderer angular law")
    im = ax[0, 2].imshow(np.log2(ratio), cmap="RdBu_r", vmin=-1.5, vmax=1.5)
    ax[0, 2].set_title("log₂(renderer / truth)")
    fig.colorbar(im, ax=ax[0, 2], fraction=0.046, label="log₂ ratio (0 = exact)")
    nh, na = cfg.mc.n_height, cfg.mc.n_angle
    for j, (kind, label) in enumerate(((0, "outer wall"), (1, "inner wall"))):
        sl = slice(kind * nh * na, (kind + 1) * nh * na)
        rel = np.where(gm["ok"][sl], gm["rel"][sl], np.nan).reshape(nh, na)
        a = ax[1, j]
        im = a.imshow(rel[::-1], cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto",
                      extent=(0, 360, 0, float(cfg.scene.cup_height)))
        a.set_xlabel("angle about the axis (deg)")
        a.set_ylabel("height (mm)")
        a.set_title(f"{label}: renderer/MC − 1 (multiple)\nblank: MC noise > {cfg.mc.max_noise:g}")
        fig.colorbar(im, ax=a, fraction=0.046, label="relative error")
    a = ax[1, 2]
    ok = gm["ok"]
    a.errorbar(gm["truth"][ok], gm["model"][ok], xerr=gm["truth_err"][ok], fmt="o", ms=3, label="multiple")
    ok1 = gs["ok"]
    a.errorbar(gs["truth"][ok1], gs["model"][ok1], xerr=gs["truth_err"][ok1], fmt="s", ms=3, label="single")
    hi = np.nanmax(np.concatenate([gm["truth"][ok], gm["model"][ok], [1e-6]]))
    a.plot([0, hi], [0, hi], "k--", lw=0.8, label="equal")
    a.set_xlabel("mesh MC exitance per unit irradiance")
    a.set_ylabel("renderer exitance per unit irradiance")
    a.set_title("face groups (error bars: 1 MC σ)")
    a.legend()
    for a in ax[0]:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(f"cup {name} (Δn = {_dn(cfg, name):g}): renderer vs mesh Monte Carlo, per unit light irradiance")
    return savefig(fig, ctx.path(f"compare_{name}.png"), metadata={"variant": name, "exposure": exp}).name


def _interreflection(cfg, ctx, key, mesh, areas, groups, ng, results):
    """Δn = 0 cup with re-entry off (same key) vs on: what a renderer without
    inter-reflection misses; and the renderer against the MC without re-entry."""
    import numpy as np

    from birefjax.render import group_exitance

    n = cfg.mc.reentry_photons
    on = results["isotropic"]
    if n != cfg.mc.photons:
        on, _ = _mc_run(cfg, ctx, key, mesh, _grey(cfg, 0.0), n, "isotropic_reentry")
    off, _ = _mc_run(cfg, ctx, key, mesh, _grey(cfg, 0.0), n, "isotropic_no_reentry", reentry=False)
    cross = lambda r: float(np.sum(r.face_exitance * areas))
    cross_err = lambda r: float(np.sqrt(np.sum((r.face_exitance_errors * areas) ** 2)))
    c_on, c_off = cross(on), cross(off)
    e_on, e_off = cross_err(on), cross_err(off)
    kinds = {}
    nh_na = cfg.mc.n_height * cfg.mc.n_angle
    for k, label in ((0, "outer_wall"), (1, "inner_wall"), (2, "up"), (3, "down")):
        sel = (groups // nh_na) == k
        a_on = float(np.sum(on.face_exitance[sel] * areas[sel]))
        a_off = float(np.sum(off.face_exitance[sel] * areas[sel]))
        kinds[label] = {"on_mm2": a_on, "off_mm2": a_off, "missed_fraction": (a_on - a_off) / a_on if a_on > 0 else None}
    g_on, ge_on, A = group_exitance(on.face_exitance, on.face_exitance_errors, areas, groups, ng)
    g_off, ge_off, _ = group_exitance(off.face_exitance, off.face_exitance_errors, areas, groups, ng)
    with np.errstate(invalid="ignore", divide="ignore"):
        miss = 1 - g_off / g_on
        ok = (A > 0) & (ge_on / g_on <= cfg.mc.max_noise)
    res = {
        "photons": n,
        "crossings_on_mm2": c_on, "crossings_off_mm2": c_off, "crossings_on_err": e_on, "crossings_off_err": e_off,
        "missed_fraction_of_exitance": (c_on - c_off) / c_on,
        "missed_fraction_err_independent": math.hypot(e_on, e_off) / c_on,
        "reentered_power_mm2": c_on - float(on.total_reflectance),
        "entered_on_mm2": float(on.incident - on.specular), "entered_off_mm2": float(off.incident - off.specular),
        "total_reflectance_on_mm2": float(on.total_reflectance), "total_reflectance_off_mm2": float(off.total_reflectance),
        "by_orientation": kinds,
        # the renderer against the MC without re-entry (the world it models): its error apart from inter-reflection
        "renderer_vs_no_reentry_multiple": _group_table(groups, ng, areas, *_multiple_part(off), results["isotropic.renderer_multiple"],
                                                        cfg.mc.max_noise)[1],
        "max_group_missed_fraction": float(np.nanmax(np.where(ok, miss, np.nan))) if ok.any() else None,
    }
    ctx.log(f"mesh_truth: inter-reflection: exitance missed without re-entry {res['missed_fraction_of_exitance']:.3f} "
            f"± {res['missed_fraction_err_independent']:.3f} (independent-run bound); re-entered {res['reentered_power_mm2']:.1f} mm²")
    return res


def _plates(cfg, ctx, key):
    """Plates of thickness τ ℓ* under a normal pencil beam: mesh MC vs slab MC
    (R and T), and what the renderer's semi-infinite dipole predicts."""
    import jax
    import numpy as np

    from birefjax.geometry import slab_mesh
    from birefjax.montecarlo import PencilBeam, simulate_mesh, simulate_slab
    from birefjax.scene import plate_prediction

    m = cfg.medium
    sa, ss = m.sigma_a[0], m.sigma_s[0]
    ell = 1.0 / (sa + ss * (1 - m.g))
    medium = _grey(cfg, m.delta_n)
    r_edges = np.linspace(0.0, 5 * ell, 11)
    rows = []
    for i, tau in enumerate(cfg.plates.thickness_l):
        d = tau * ell
        plate = slab_mesh(cfg.plates.width_mm, cfg.plates.width_mm, d)
        k = jax.random.fold_in(key, 100 + i)
        pm = simulate_mesh(k, plate, medium, n_photons=cfg.plates.photons, source=PencilBeam((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),
                           r_edges=r_edges)
        # the plate's top face is z = 0 with the beam along −z: the renderer's frame, so the same Medium
        sl = simulate_slab(jax.random.fold_in(k, 1), medium, n_photons=cfg.plates.photons, thickness=d, r_edges=r_edges)
        nz = plate.face_normals()[:, 2]
        pf, pe = pm.face_exitance * pm.face_areas, pm.face_exitance_errors * pm.face_areas
        part = lambda sel, pf=pf, pe=pe: (float(np.sum(pf[sel])), float(np.sqrt(np.sum(pe[sel] ** 2))))
        R, Re = part(nz > 0.5)
        T, Te = part(nz < -0.5)
        side, _ = part(np.abs(nz) <= 0.5)
        ren_R, ren_T = plate_prediction(_grey(cfg, 0.0), d, cfg.render.profile)
        row = {"thickness_l": tau, "thickness_mm": d, "mesh_R": R, "mesh_R_err": Re, "mesh_T": T, "mesh_T_err": Te, "mesh_side": side,
               "slab_R": float(sl.total_reflectance), "slab_R_err": float(sl.total_reflectance_stderr),
               "slab_T": float(sl.total_transmittance), "slab_T_err": float(sl.total_transmittance_stderr),
               "z_R": (R - float(sl.total_reflectance)) / math.hypot(Re, float(sl.total_reflectance_stderr)),
               "z_T": (T - float(sl.total_transmittance)) / max(math.hypot(Te, float(sl.total_transmittance_stderr)), 1e-300),
               "renderer_dipole_R": ren_R, "renderer_dipole_T": ren_T}
        rows.append(row)
        ctx.log(f"mesh_truth: plate {tau:g} l* ({d:.2f} mm): R mesh {R:.4f}±{Re:.4f} slab {row['slab_R']:.4f}±{row['slab_R_err']:.4f}; "
                f"T mesh {T:.4f}±{Te:.4f} slab {row['slab_T']:.4f}±{row['slab_T_err']:.4f}; renderer dipole R {ren_R:.4f} T {ren_T:.4f}")
    return rows


def _probe(cfg, ctx, key, mesh):
    """Pencil beam on the cup wall vs the semi-infinite slab MC (normal incidence)."""
    import jax
    import numpy as np

    from birefjax.montecarlo import PencilBeam, simulate_mesh, simulate_slab

    m = cfg.medium
    ell = 1.0 / (m.sigma_a[0] + m.sigma_s[0] * (1 - m.g))
    r_edges = np.linspace(0.0, cfg.probe.r_max_l * ell, 11)
    k = jax.random.fold_in(key, 200)
    pm = simulate_mesh(k, mesh, _grey(cfg, m.delta_n), n_photons=cfg.probe.photons,
                       source=PencilBeam(cfg.probe.origin, cfg.probe.direction), r_edges=r_edges,
                       batch=cfg.mc.batch, streams=cfg.mc.streams)
    sl = simulate_slab(jax.random.fold_in(k, 1), _grey(cfg, m.delta_n), n_photons=cfg.probe.photons, thickness=math.inf, r_edges=r_edges)
    return {"photons": cfg.probe.photons, "mesh_R": float(pm.total_reflectance), "mesh_R_err": float(pm.total_reflectance_stderr),
            "slab_R": float(sl.total_reflectance), "slab_R_err": float(sl.total_reflectance_stderr),
            "r_edges_mm": r_edges.tolist(), "mesh_profile": pm.profile_values.tolist(), "mesh_profile_err": pm.profile_errors.tolist(),
            "slab_profile": sl.profile_values.tolist(), "slab_profile_err": sl.profile_errors.tolist(),
            "note": "the slab's incidence is normal; the beam's incidence on the cup is the geometry's (normal for the default probe)"}
