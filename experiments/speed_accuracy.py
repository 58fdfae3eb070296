"""Speed vs accuracy: every knob, error against a ground truth vs time.

Question: what does each knob of the renderer buy — samples per refracted
ray, sample-set size, diffusion profile, planar vs mesh light-entry
distance, exact vs approximate o/e Fresnel split, RGB vs spectral bands,
float32 vs float64, the tree gather's accuracy ε — in error and in time, and which settings should a
user pick for 1 %, 5 % and 20 % error?

Ground truths:
- Beam spot (flat slab, pencil beam, seed Table II material by default):
  the Monte Carlo surface maps of ``birefjax.montecarlo.simulate_slab``
  with the same birefringent boundary — total, once-scattered (``single``)
  and the rest (``multiple`` = total − single). The model maps
  (``birefjax.render.slices.beam_spot_maps``) are averaged over
  ``supersample``² points per pixel, as the Monte Carlo bins average. The
  Monte Carlo noise (relative L2 of its standard errors) is reported as the
  floor below which errors are not resolved.
- Bands: no Monte Carlo per band here; RGB (3 bands) and coarse spectral
  sets are compared in linear sRGB with a ``reference_bands`` spectral
  render of the same model (dispersive calcite indices per band).
- Cup: two references. (1) A high-setting render of the same renderer
  (``[cup.reference]``): the image errors (``rel_l2_*``) measure convergence
  and the differences between approximations. (2) The mesh Monte Carlo
  (``birefjax.montecarlo.simulate_mesh``, the cup under the scene's light,
  computed once per run at ``cup.truth_photons`` or loaded from
  ``cup.truth_file``, a ``truth_birefringent.npz`` of ``mesh_truth``): per
  coarse face group (orientation × ``cup.truth_groups`` height × angle bins),
  the renderer's multiple-scattering exitance c·M at the face centroids
  against the MC exitance less its single-scattering part, and the
  renderer's hemispherically integrated single scattering against the MC's
  single-scattering tally (``birefjax.render.renderer_exitance``,
  ``birefjax.render.truth``; columns ``mc_err_*`` = area-weighted mean
  |renderer/MC − 1| over the groups whose MC noise is ≤ ``cup.truth_max_noise``,
  ``mc_ratio_*`` = Σ A·renderer / Σ A·MC over them). Specular light and the
  angular distribution are not compared.

Errors: relative L2 and relative max (max |a − ref| / max |ref|) per term.
Time: compile and run seconds separately (run = best of ``repeat``).
Outputs: ``speed_accuracy.json``, ``speed_accuracy.md`` (tables), Pareto
plots ``pareto_beam.png``, ``pareto_cup.png``.
"""

import dataclasses
import math
import time

import numpy as np

from birefjax.config import ExperimentConfig, param, section
from birefjax.scene import (
    BeamConfig,
    MediumConfig,
    beam_maps,
    build_medium,
    build_scene,
    load_scene_config,
    pareto_front,
    recommendations,
    rel_l2,
    rel_max,
    render_settings,
    render_with_cost,
)


@dataclasses.dataclass(frozen=True)
class BeamSection:
    """Beam-spot knobs and their Monte Carlo ground truth."""

    enabled: bool = param(True, doc="run the beam-spot section")
    beam: BeamConfig = section(BeamConfig)
    n_photons: int = param(200_000, doc="Monte Carlo photons of the ground truth", ge=1)
    mc_batch: int = param(4096, doc="Monte Carlo photon lanes", ge=1)
    supersample: int = param(3, doc="model evaluation points per pixel side (pixel averages, like the MC bins)", ge=1)
    samples_per_ray: tuple[int, ...] = param((1, 2, 4, 8, 16, 32, 64), doc="quadrature samples per refracted ray", ge=1, nonempty=True)
    profiles: tuple[str, ...] = param(("dipole", "better_dipole", "pbd"), doc="diffusion profiles", nonempty=True)
    fresnel: tuple[str, ...] = param(("exact", "projected"), doc="o/e split methods", nonempty=True)
    dtypes: tuple[str, ...] = param(("float32", "float64"), doc="precisions", nonempty=True)


@dataclasses.dataclass(frozen=True)
class BandsSection:
    """RGB vs spectral bands (model vs a fine spectral reference)."""

    enabled: bool = param(True, doc="run the bands section")
    material: str = param("calcite", doc="dispersive crystal preset", nonempty=True)
    bands: tuple[int, ...] = param((3, 6, 10, 16), doc="band counts to compare (3 = RGB primaries' wavelengths)", ge=3, nonempty=True)
    reference_bands: int = param(32, doc="bands of the spectral reference", ge=6)
    range_nm: tuple[float, float] = param((400.0, 700.0), doc="wavelength range", unit="nm", gt=0)
    rgb_wavelengths_nm: tuple[float, float, float] = param((612.0, 549.0, 465.0), doc="wavelengths of the RGB model's three bands", unit="nm", gt=0)


@dataclasses.dataclass(frozen=True)
class CupReference:
    """Settings of the cup reference render."""

    samples_per_ray: int = param(64, doc="samples per refracted ray", ge=1)
    n_mesh_samples: int = param(16384, doc="gather samples", ge=16)
    entry_distance: str = param("mesh", doc="'planar' or 'mesh'")
    fresnel: str = param("exact", doc="'exact' or 'projected'")
    profile: str = param("dipole", doc="diffusion profile", nonempty=True)
    dtype: str = param("float32", doc="precision of the reference ('float32' or 'float64')")


@dataclasses.dataclass(frozen=True)
class CupSection:
    """Cup knobs (reference: a high-setting render of the renderer)."""

    enabled: bool = param(True, doc="run the cup section")
    config: str = param("paper_cup.toml", doc="paper_cup config relative to this one", nonempty=True)
    width: int = param(48, doc="image width", unit="px", ge=8)
    height: int = param(48, doc="image height", unit="px", ge=8)
    cup_segments: int = param(48, doc="facets around the axis", ge=8)
    cup_rings: int = param(8, doc="subdivisions along z", ge=1)
    baseline_samples_per_ray: int = param(8, doc="baseline samples per ray", ge=1)
    baseline_n_mesh_samples: int = param(2048, doc="baseline gather samples", ge=16)
    samples_per_ray: tuple[int, ...] = param((2, 4, 8, 16, 32), doc="samples per refracted ray", ge=1, nonempty=True)
    n_mesh_samples: tuple[int, ...] = param((512, 1024, 2048, 4096, 8192), doc="gather sample-set sizes", ge=16, nonempty=True)
    profiles: tuple[str, ...] = param(("dipole", "better_dipole", "pbd"), doc="diffusion profiles", nonempty=True)
    entry_distance: tuple[str, ...] = param(("planar", "mesh"), doc="light entry distance methods", nonempty=True)
    fresnel: tuple[str, ...] = param(("exact", "projected"), doc="o/e split methods", nonempty=True)
    dtypes: tuple[str, ...] = param(("float32", "float64"), doc="precisions", nonempty=True)
    truth_file: str = param("", doc="mesh MC truth (truth_birefringent.npz of mesh_truth, relative to this config); empty = run the MC here")
    truth_photons: int = param(4000, doc="photons of the mesh MC truth run here when truth_file is empty (0 = no MC columns)", ge=0)
    truth_groups: tuple[int, int] = param((3, 6), doc="face groups of the MC comparison: height bins, angle bins", ge=1)
    truth_max_noise: float = param(0.2, doc="groups whose MC relative stderr exceeds this are left out", gt=0)
    tree_accuracies: tuple[float, ...] = param((0.5, 0.2, 0.05), doc="ε of the tree gather (render.gather = 'tree', render.gather_accuracy), at the largest n_mesh_samples; every other row uses the dense gather", gt=0)
    reference: CupReference = section(CupReference)


def _seed_medium():
    return MediumConfig(sigma_a=(0.014,), sigma_s=(0.7,), g=0.0, n_o=1.61, delta_n=0.03,
                        optic_axis=(math.sqrt(0.5), 0.0, math.sqrt(0.5)), n_outside=1.0)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    medium: MediumConfig = param(factory=_seed_medium, doc="medium of the beam-spot and bands sections")
    repeat: int = param(3, doc="timed runs per variant (best kept)", ge=1)
    targets: tuple[float, ...] = param((0.01, 0.05, 0.20), doc="error targets (relative L2 of the total) for the recommendations", gt=0, nonempty=True)
    beam: BeamSection = section(BeamSection)
    bands: BandsSection = section(BandsSection)
    cup: CupSection = section(CupSection)


SMOKE = {
    "repeat": 1,
    "beam.beam.pixels": 12,
    "beam.n_photons": 2000,
    "beam.mc_batch": 1000,
    "beam.supersample": 1,
    "beam.samples_per_ray": [2, 8],
    "beam.profiles": ["dipole"],
    "beam.fresnel": ["exact"],
    "beam.dtypes": ["float32"],
    "bands.enabled": False,
    "cup.enabled": False,
}


# ------------------------------------------------------------------ beam spot


def _mc_truth(cfg, ctx):
    import jax

    from birefjax.montecarlo import simulate_slab

    b = cfg.beam.beam
    t0 = time.perf_counter()
    r = simulate_slab(jax.random.key(cfg.seed), build_medium(cfg.medium).channel(0), n_photons=cfg.beam.n_photons, birefringent=True,
                      thickness=math.inf, r_edges=np.linspace(0.0, b.half_width_mm, 13), incidence_deg=b.incidence_deg,
                      map_half_width=b.half_width_mm, map_pixels=b.pixels, batch=cfg.beam.mc_batch)
    wall = time.perf_counter() - t0
    total = np.asarray(r.surface_map, np.float64)
    single = np.asarray(r.single_surface_map, np.float64)
    noise = {
        "total": float(np.sqrt(np.sum(np.asarray(r.surface_map_errors) ** 2)) / max(np.linalg.norm(total), 1e-300)),
        "single": float(np.sqrt(np.sum(np.asarray(r.single_surface_map_errors) ** 2)) / max(np.linalg.norm(single), 1e-300)),
    }
    noise["multiple"] = float(math.sqrt((noise["total"] * np.linalg.norm(total)) ** 2 + (noise["single"] * np.linalg.norm(single)) ** 2)
                              / max(np.linalg.norm(total - single), 1e-300))
    edges = np.asarray(r.map_edges)
    return {"total": total, "single": single, "multiple": total - single}, noise, {"wall_s": wall, "n_photons": cfg.beam.n_photons,
                                                                                   "total_reflectance": float(r.total_reflectance),
                                                                                   "map_edges_mm": [float(edges[0]), float(edges[-1])]}


def _beam_variant(cfg, medium, settings, dtype_name, truth):
    import jax
    import jax.numpy as jnp

    b = cfg.beam.beam
    s = cfg.beam.supersample
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", dtype_name == "float64")
    try:
        med = medium(jnp.dtype(dtype_name))
        # pixel averages, as the MC bins hold them (Gauss points, and the Duffy fan at the entry pixels)
        maps, c_s, r_s = beam_maps(med, b, settings, supersample=s, repeat=cfg.repeat)
    finally:
        jax.config.update("jax_enable_x64", old)
    chan = lambda a: np.sum(a, axis=-1) if a.ndim == 3 else a
    model = {"single": chan(maps["single_o"] + maps["single_e"]), "multiple": chan(maps["multiple"])}
    model["total"] = model["single"] + model["multiple"]
    row = {"compile_s": c_s, "run_s": r_s}
    for t in ("total", "single", "multiple"):
        row[f"rel_l2_{t}"] = rel_l2(model[t], truth[t])
        row[f"rel_max_{t}"] = rel_max(model[t], truth[t])
    return row, model


def beam_section(cfg, ctx):
    from birefjax.render import RenderSettings

    bs = cfg.beam
    ctx.log(f"speed_accuracy: Monte Carlo ground truth ({bs.n_photons} photons)")
    truth, noise, mc_info = _mc_truth(cfg, ctx)
    ctx.timings.add("beam.montecarlo.run_s", mc_info["wall_s"])

    def medium(dtype):
        return build_medium(cfg.medium, dtype)

    base = dict(samples_per_ray=8, profile="dipole", fresnel="exact")
    variants = []
    for n in bs.samples_per_ray:
        variants.append((f"samples={n}", dict(base, samples_per_ray=n), "float32"))
    for p in bs.profiles:
        variants.append((f"profile={p}", dict(base, profile=p), "float32"))
    for f in bs.fresnel:
        variants.append((f"fresnel={f}", dict(base, fresnel=f), "float32"))
    for d in bs.dtypes:
        variants.append((f"dtype={d}", dict(base), d))
    for p in bs.profiles:
        for n in (2, 32):
            if n in bs.samples_per_ray:
                variants.append((f"profile={p},samples={n}", dict(base, profile=p, samples_per_ray=n), "float32"))
    seen, rows, errors = set(), [], {}
    models = {}
    for name, kw, dt in ctx.progress(variants, desc="beam variants"):
        key = (tuple(sorted(kw.items())), dt)
        if key in seen:
            continue
        seen.add(key)
        st = RenderSettings(specular=False, **kw)
        try:
            row, model = _beam_variant(cfg, medium, st, dt, truth)
        except Exception as e:  # a failing knob is a finding, not a crash
            ctx.log(f"  beam variant {name} failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}")
            errors[name] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
            continue
        row.update({"variant": name, "dtype": dt, **kw})
        rows.append(row)
        models[name] = model
    front = pareto_front([r["run_s"] for r in rows], [r["rel_l2_total"] for r in rows])
    for i, r in enumerate(rows):
        r["pareto"] = i in front
    fig = _pareto_plot(ctx, rows, "pareto_beam.png", f"Beam spot vs Monte Carlo ({bs.n_photons} photons), seed material, {bs.beam.incidence_deg:g}°", noise["total"])
    prof = _beam_profile_plot(ctx, cfg, truth, models)
    return {"rows": rows, "pareto": [rows[i]["variant"] for i in front], "mc_noise_rel_l2": noise, "montecarlo": mc_info, "errors": errors,
            "recommendations": recommendations(rows, cfg.targets), "figures": [fig, prof]}


def _beam_profile_plot(ctx, cfg, truth, models):
    from birefjax.viz import figure, savefig

    b = cfg.beam.beam
    xs = -b.half_width_mm + (2 * b.half_width_mm / b.pixels) * (np.arange(b.pixels) + 0.5)
    iy = len(xs) // 2
    fig, axes = figure(1, 3, figsize=(14, 4))
    for ax, t in zip(axes, ("total", "single", "multiple"), strict=True):
        ax.semilogy(xs, np.maximum(0.5 * (truth[t][iy - 1] + truth[t][iy]), 1e-9), "k.", label="Monte Carlo")
        for name in [n for n in models if n.startswith("profile=") and "," not in n]:
            m = models[name][t]
            ax.semilogy(xs, np.maximum(0.5 * (m[iy - 1] + m[iy]), 1e-9), label=name.split("=")[1])
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("exitance per unit power (mm⁻²)")
        ax.set_title(f"{t}, line y ≈ 0")
        ax.legend(fontsize=7)
    return savefig(fig, ctx.path("profiles_beam_vs_mc.png"), metadata={"experiment": "speed_accuracy"}).name


# ------------------------------------------------------------------ bands


def bands_section(cfg, ctx):
    import jax.numpy as jnp

    from birefjax.color import bands_to_linear_srgb_matrix
    from birefjax.materials import birefringence
    from birefjax.render import RenderSettings

    bc = cfg.bands
    dtype = jnp.zeros(()).dtype
    st = RenderSettings(specular=False, samples_per_ray=8)
    lo, hi = bc.range_nm

    def render(wls):
        maps = []
        run = comp = 0.0
        for w in wls:
            n_o, dn = (float(v) for v in birefringence(bc.material, float(w)))
            med = build_medium(dataclasses.replace(cfg.medium, n_o=n_o, delta_n=dn), dtype)
            m, c_s, r_s = beam_maps(med, cfg.beam.beam, st, repeat=cfg.repeat)
            maps.append(np.asarray(m["total"]).reshape(m["total"].shape[:2] + (-1,)).sum(-1))
            run += r_s
            comp += c_s
        return np.stack(maps, -1), comp, run

    def to_rgb(S, wls):
        if len(wls) >= 6:
            return S @ bands_to_linear_srgb_matrix(np.asarray(wls))
        # RGB: each band is its own primary (what an RGB renderer does).
        return S[..., :3]

    ref_wl = np.linspace(lo, hi, bc.reference_bands)
    S_ref, _, r_ref = render(ref_wl)
    rgb_ref = to_rgb(S_ref, ref_wl)
    rows = []
    for n in bc.bands:
        wl = np.asarray(bc.rgb_wavelengths_nm) if n == 3 else np.linspace(lo, hi, n)
        S, c_s, r_s = render(wl)
        rgb = to_rgb(S, wl)
        # RGB has no colour matching: compare luminance-normalised channels.
        if n == 3:
            rgb = rgb * (rgb_ref.sum() / max(rgb.sum(), 1e-300))
        rows.append({"variant": f"bands={n}" + (" (RGB)" if n == 3 else ""), "bands": n, "compile_s": c_s, "run_s": r_s,
                     "rel_l2_total": rel_l2(rgb, rgb_ref), "rel_max_total": rel_max(rgb, rgb_ref)})
    return {"rows": rows, "reference_bands": bc.reference_bands, "reference_run_s": r_ref,
            "note": "model vs its own fine spectral reference (no MC per band); RGB = 3 bands at rgb_wavelengths_nm, scaled to the reference's energy"}


# ------------------------------------------------------------------ cup


def cup_section(cfg, ctx):
    import jax
    import jax.numpy as jnp

    from birefjax.scatter import PROFILE_NAMES

    c = cfg.cup
    path = ctx.resolve(c.config)

    def cup_cfg(n_mesh):
        return load_scene_config(path, {"camera.width": c.width, "camera.height": c.height, "scene.cup_segments": c.cup_segments,
                                      "scene.cup_rings": c.cup_rings, "render.n_mesh_samples": n_mesh})

    scenes = {}

    def render(name, dtype_name, n_mesh, **kw):
        old = jax.config.jax_enable_x64
        jax.config.update("jax_enable_x64", dtype_name == "float64")
        try:
            dtype = jnp.dtype(dtype_name)
            key = (n_mesh, dtype_name)
            if key not in scenes:
                ccfg = cup_cfg(n_mesh)
                scene, _ = build_scene(ccfg, dtype=dtype, timings=ctx.timings, resolve=ctx.resolve)
                scenes[key] = (ccfg, scene, {})
            ccfg, scene, cache = scenes[key]
            st = render_settings(ccfg.render, ccfg.medium.delta_n).replace(n_mesh_samples=n_mesh, **kw)
            out, cost = render_with_cost(scene, st, block=ccfg.render.block, cache=cache)
            if cost["compile_s"] > 0 or cfg.repeat > 1:
                out, cost2 = render_with_cost(scene, st, block=ccfg.render.block, cache=cache, repeat=cfg.repeat)
                cost = {"compile_s": cost["compile_s"], "run_s": cost2["run_s"], "stages": cost2["stages"]}
            mc = None if truth is None else _cup_mc_errors(scene, st, truth, c)
        finally:
            jax.config.update("jax_enable_x64", old)
        terms = {"single": np.asarray(out["single_o"] + out["single_e"], np.float64),
                 "multiple": np.asarray(out["multiple"], np.float64),
                 "total": np.asarray(out["total"] - out["background"], np.float64)}
        return terms, out["mask"] > 0, cost, mc

    truth = _cup_truth(cfg, ctx, cup_cfg(c.baseline_n_mesh_samples))
    R = c.reference
    ctx.log("speed_accuracy: cup reference render")
    ref, mask, ref_cost, ref_mc = render("reference", R.dtype, R.n_mesh_samples, samples_per_ray=R.samples_per_ray,
                                         entry_distance=R.entry_distance, fresnel=R.fresnel, profile=R.profile, gather="dense")
    base = dict(samples_per_ray=c.baseline_samples_per_ray, entry_distance="planar", fresnel="exact", profile="dipole", gather="dense")
    nb = c.baseline_n_mesh_samples
    variants = [(f"samples={n}", dict(base, samples_per_ray=n), nb, "float32") for n in c.samples_per_ray]
    variants += [(f"n_mesh={m}", dict(base), m, "float32") for m in c.n_mesh_samples]
    variants += [(f"profile={p}", dict(base, profile=p), nb, "float32") for p in c.profiles]
    variants += [(f"entry={e}", dict(base, entry_distance=e), nb, "float32") for e in c.entry_distance]
    variants += [(f"fresnel={f}", dict(base, fresnel=f), nb, "float32") for f in c.fresnel]
    variants += [(f"dtype={d}", dict(base), nb, d) for d in c.dtypes]
    # The tree gather's accuracy knob ε (Jensen & Buhler 2002 §4), against the dense row of the same sample set.
    variants += [(f"tree_eps={e:g}", dict(base, gather="tree", gather_accuracy=e), max(c.n_mesh_samples), "float32") for e in c.tree_accuracies]
    # A few combinations towards the reference and towards the cheapest.
    variants += [("mesh,samples=32,n_mesh=8192", dict(base, entry_distance="mesh", samples_per_ray=32), 8192, "float32"),
                 ("mesh,samples=8,n_mesh=4096", dict(base, entry_distance="mesh"), 4096, "float32"),
                 ("dipole,planar,projected,samples=2,n_mesh=512", dict(base, samples_per_ray=2, fresnel="projected"), 512, "float32")]
    seen, rows, errors = set(), [], {}
    for name, kw, nm, dt in ctx.progress(variants, desc="cup variants"):
        key = (tuple(sorted(kw.items())), nm, dt)
        if key in seen:
            continue
        seen.add(key)
        if kw["profile"] not in PROFILE_NAMES:
            continue
        try:
            terms, _, cost, mc = render(name, dt, nm, **kw)
        except Exception as e:  # a failing knob is a finding, not a crash
            ctx.log(f"  cup variant {name} failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}")
            errors[name] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
            continue
        row = {"variant": name, "dtype": dt, "n_mesh_samples": nm, **kw, "compile_s": cost["compile_s"], "run_s": cost["run_s"]}
        for t in ("total", "single", "multiple"):
            row[f"rel_l2_{t}"] = rel_l2(terms[t], ref[t], mask)
            row[f"rel_max_{t}"] = rel_max(terms[t], ref[t], mask)
        row.update(mc or {})
        rows.append(row)
    front = pareto_front([r["run_s"] for r in rows], [r["rel_l2_total"] for r in rows])
    for i, r in enumerate(rows):
        r["pareto"] = i in front
    fig = _pareto_plot(ctx, rows, "pareto_cup.png", f"Cup {c.width}×{c.height} vs high-setting reference render (not Monte Carlo)", None)
    out = {"rows": rows, "pareto": [rows[i]["variant"] for i in front], "reference": dataclasses.asdict(R), "reference_cost": ref_cost,
           "recommendations": recommendations(rows, cfg.targets), "figures": [fig], "errors": errors,
           "note": "rel_l2_*/rel_max_*: against the renderer at its highest settings (convergence/approximation differences); "
                   "mc_*: exitance per face group against the mesh Monte Carlo (physical truth within its noise)"}
    if truth is not None:
        out["truth"] = {k: v for k, v in truth.items() if not isinstance(v, np.ndarray)}
        out["reference_vs_mc"] = ref_mc
        if any("mc_err_multiple" in r for r in rows):
            out["recommendations_vs_mc"] = recommendations([dict(r, rel_l2_total=r["mc_err_multiple"]) for r in rows if "mc_err_multiple" in r], cfg.targets)
    return out


TRUTH_FIELDS = ("face_exitance", "face_exitance_errors", "single_face_exitance", "single_face_exitance_errors",
                "centroids", "normals", "areas", "n_photons", "delta_n")


def read_cup_truth(p, delta_n: float) -> dict:
    """The arrays of a ``truth_*.npz`` of ``mesh_truth`` (numpy only): a file
    that does not open, lacks a field of :data:`TRUTH_FIELDS`, has per-face
    arrays of different lengths or another (or no finite) ``delta_n`` than
    the cup raises a one-line :class:`InputError` naming ``cup.truth_file``."""
    import zipfile

    from birefjax.errors import InputError

    key = "cup.truth_file"
    try:
        with np.load(p, allow_pickle=False) as f:
            if not hasattr(f, "files"):
                raise ValueError("an .npy array, not an .npz archive")
            z = {k: np.asarray(f[k]) for k in f.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as e:
        raise InputError(f"cannot read the mesh MC truth ({type(e).__name__}: {' '.join(str(e).split())})",
                         path=p, key=key) from None
    missing = [k for k in TRUTH_FIELDS if k not in z]
    if missing:
        raise InputError(f"not a mesh_truth file: no {', '.join(missing)}", path=p, key=key)
    n = {k: z[k].shape[0] if z[k].ndim else None for k in TRUTH_FIELDS[:7]}
    if len(set(n.values())) != 1 or z["centroids"].shape[1:] != (3,) or z["normals"].shape[1:] != (3,):
        raise InputError(f"per-face arrays disagree in shape ({', '.join(f'{k} {z[k].shape}' for k in n)})", path=p, key=key)
    dn = float(z["delta_n"])
    if not (math.isfinite(dn) and abs(dn - delta_n) <= 1e-12):
        raise InputError(f"the truth was computed with delta_n = {dn}, the cup has {delta_n}", path=p, key=key)
    return z


def check_inputs(cfg, config_path):
    """Preflight (numpy only): the cup's scene config and ``cup.truth_file``
    (opened, every field there, Δn that of the cup)."""
    from pathlib import Path

    c = cfg.cup
    if not (c.enabled and c.truth_file):
        return
    base = Path(config_path).resolve().parent
    ccfg = load_scene_config(base / c.config)
    p = Path(c.truth_file).expanduser()
    read_cup_truth(p if p.is_absolute() else base / p, ccfg.medium.delta_n)


def _cup_truth(cfg, ctx, ccfg):
    """The mesh MC truth of the cup section: loaded from ``cup.truth_file``
    or run once here (``cup.truth_photons``, the section's cup, the scene's
    light, per unit irradiance); None when neither."""
    import jax

    from birefjax.geometry import DirectionalLight
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_mesh
    from birefjax.render import multiple_part
    from birefjax.scene import build_mesh

    c = cfg.cup
    if c.truth_file:
        p = ctx.resolve(c.truth_file)
        z = read_cup_truth(p, ccfg.medium.delta_n)
        src = {"source": str(p), "photons": int(z["n_photons"])}
    elif c.truth_photons > 0:
        mesh = build_mesh(ccfg.scene, ctx.resolve)
        m = ccfg.medium
        med = Medium(sigma_a=m.sigma_a[0], sigma_s=m.sigma_s[0], g=m.g, n_o=m.n_o, delta_n=m.delta_n, optic_axis=m.optic_axis, n_outside=m.n_outside)
        ctx.log(f"speed_accuracy: cup mesh Monte Carlo truth ({c.truth_photons} photons, {mesh.n_faces} faces)")
        t0 = time.perf_counter()
        r = simulate_mesh(jax.random.key(cfg.seed), mesh, med, n_photons=c.truth_photons, source=DirectionalLight(ccfg.scene.to_light, 1.0), batch=512)
        wall = time.perf_counter() - t0
        ctx.timings.add("cup.truth_mc.wall_s", wall)
        z = {"face_exitance": r.face_exitance, "face_exitance_errors": r.face_exitance_errors,
             "single_face_exitance": r.single_face_exitance, "single_face_exitance_errors": r.single_face_exitance_errors,
             "centroids": mesh.triangles().mean(axis=1), "normals": mesh.face_normals(), "areas": mesh.face_areas()}
        src = {"source": "run here", "photons": c.truth_photons, "wall_s_incl_compile": wall, "energy_balance": float(r.energy_balance)}
    else:
        return None
    fm, fm_err = multiple_part(z["face_exitance"], z["face_exitance_errors"], z["single_face_exitance"], z["single_face_exitance_errors"])
    return {**src, "multiple": fm, "multiple_err": fm_err,
            "single": np.asarray(z["single_face_exitance"]), "single_err": np.asarray(z["single_face_exitance_errors"]),
            "centroids": np.asarray(z["centroids"]), "normals": np.asarray(z["normals"]), "areas": np.asarray(z["areas"]),
            "z_range": (0.0, float(ccfg.scene.cup_height))}


def _cup_mc_errors(scene, st, truth, c):
    """Renderer exitance per face group vs the MC truth: ``mc_err_*`` (area-
    weighted mean |renderer/MC − 1| over groups with MC noise ≤
    ``truth_max_noise``), ``mc_ratio_*``, ``mc_groups``."""
    from birefjax.geometry import triangle_geometry
    from birefjax.render import compare_groups, face_groups, renderer_exitance

    cen, nrm, area = triangle_geometry(scene.bvh.tri_verts)
    nh, na = c.truth_groups
    g_r, ng = face_groups(cen, nrm, n_height=nh, n_angle=na, z_range=truth["z_range"])
    g_t, _ = face_groups(truth["centroids"], truth["normals"], n_height=nh, n_angle=na, z_range=truth["z_range"])
    ms, ss = renderer_exitance(scene, st, cen, nrm, n_mu=4, n_phi=8)
    out = {}
    for term, ren in (("multiple", ms), ("single", ss)):
        _, sm = compare_groups(truth[term], truth[f"{term}_err"], truth["areas"], g_t, ren, area, g_r, ng, max_noise=c.truth_max_noise)
        if sm["groups_measured"]:
            out[f"mc_err_{term}"] = sm["mean_abs_rel_error"]
            out[f"mc_ratio_{term}"] = sm["ratio"]
        out[f"mc_groups_{term}"] = sm["groups_measured"]
    return out


# ------------------------------------------------------------------ outputs


def _pareto_plot(ctx, rows, fname, title, floor):
    from birefjax.viz import figure, savefig

    fig, ax = figure(figsize=(8, 5.5))
    groups = {}
    for r in rows:
        groups.setdefault(r["variant"].split("=")[0] if "," not in r["variant"] else "combination", []).append(r)
    markers = "osD^v<>Ph*X"
    for k, (g, rs) in enumerate(groups.items()):
        ax.loglog([r["run_s"] for r in rs], [max(r["rel_l2_total"], 1e-9) for r in rs], markers[k % len(markers)], label=g, alpha=0.8)
        for r in rs:
            ax.annotate(r["variant"].split("=", 1)[-1] if "," not in r["variant"] else r["variant"], (r["run_s"], max(r["rel_l2_total"], 1e-9)), fontsize=5, alpha=0.7)
    fr = sorted([r for r in rows if r["pareto"]], key=lambda r: r["run_s"])
    ax.loglog([r["run_s"] for r in fr], [max(r["rel_l2_total"], 1e-9) for r in fr], "k-", lw=0.8, label="Pareto front")
    if floor:
        ax.axhline(floor, color="gray", ls=":", label=f"Monte Carlo noise ({floor:.1e})")
    for t in (0.01, 0.05, 0.2):
        ax.axhline(t, color="r", lw=0.4, ls="--")
    ax.set_xlabel("run time (s, compile excluded)")
    ax.set_ylabel("relative L2 error of the total")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return savefig(fig, ctx.path(fname), metadata={"experiment": "speed_accuracy"}).name


def _md_table(title, rows, extra=()):
    cols = ["variant", "compile_s", "run_s", "rel_l2_total", "rel_max_total", "rel_l2_single", "rel_l2_multiple", "pareto", *extra]
    cols = [c for c in cols if any(c in r for r in rows)]
    out = [f"## {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else ("★" if v is True else ("" if v is False else str(v))))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def _md_recs(title, recs):
    out = [f"**{title}: cheapest setting per error target**", ""]
    for t, r in recs.items():
        out.append(f"- ≤ {float(t) * 100:g} %: " + ("none reached" if r is None else f"`{r['variant']}` (error {r['error']:.3g}, run {r['run_s']:.3g} s)"))
    return "\n".join(out) + "\n"


def run(cfg, ctx):
    res = {}
    md = ["# Speed vs accuracy", ""]
    if cfg.beam.enabled:
        res["beam"] = beam_section(cfg, ctx)
        md += [_md_table(f"Beam spot vs Monte Carlo ({cfg.beam.n_photons} photons; MC noise rel L2 total {res['beam']['mc_noise_rel_l2']['total']:.2e})", res["beam"]["rows"]),
               _md_recs("Beam spot", res["beam"]["recommendations"])]
    ctx.write_json("speed_accuracy.partial.json", res)  # sections land one by one
    if cfg.bands.enabled:
        res["bands"] = bands_section(cfg, ctx)
        ctx.write_json("speed_accuracy.partial.json", res)
        md += [_md_table(f"Bands vs a {cfg.bands.reference_bands}-band spectral reference (model only)", res["bands"]["rows"])]
    if cfg.cup.enabled:
        try:
            res["cup"] = cup_section(cfg, ctx)
        except Exception as e:  # a section that fails fails the run (one line, no run folder)
            from birefjax.errors import InputError, RunFailed

            if isinstance(e, InputError):
                raise
            raise RunFailed(f"speed_accuracy: the cup section failed ({type(e).__name__}: {' '.join(str(e).split())[:300]})") from e
    if "cup" in res:
        mc_cols = ("mc_err_multiple", "mc_ratio_multiple", "mc_err_single", "mc_ratio_single")
        md += [_md_table("Cup vs high-setting reference render (rel_*) and vs the mesh Monte Carlo per face group (mc_*)", res["cup"]["rows"], mc_cols),
               _md_recs("Cup", res["cup"]["recommendations"])]
        if res["cup"].get("recommendations_vs_mc"):
            md += [_md_recs("Cup vs mesh MC (multiple-scattering exitance)", res["cup"]["recommendations_vs_mc"])]
    ctx.write_text("speed_accuracy.md", "\n".join(md))
    ctx.write_json("speed_accuracy.json", res)
    summary = {k: {"pareto": v.get("pareto"), "recommendations": v.get("recommendations"), "errors": v.get("errors")}
               for k, v in res.items() if isinstance(v, dict)}
    if "beam" in res:
        summary["beam"]["mc_noise_rel_l2"] = res["beam"]["mc_noise_rel_l2"]
    return summary
