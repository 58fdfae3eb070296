"""Δn effects: beam spots through Δn = 0, o/e spot separation vs walk-off, the cup, dispersion colour.

Question: how does birefringence change what a user sees — the beam spot on
a slab (maps and profiles) as Δn goes through zero to both signs and as the
optic axis tilts, the o/e spot separation against the walk-off prediction,
the cup image against Δn = 0, and the interference-free colour shift that
dispersion n_o(λ), n_e(λ) alone produces?

Method (every kernel from the library):
- Beam spots: ``birefjax.render.slices.beam_spot_maps`` for crystal presets
  (``birefjax.materials``: seed Table II, quartz, sapphire, calcite at
  ``wavelength_nm``) with the seed's scattering coefficients, for a Δn sweep
  through 0 (seed n_o) and an optic-axis tilt sweep (calcite-like Δn).
- Spot separation: centroids of the single-scattering o and e maps. The
  prediction uses the refracted ray directions ŝ_o, ŝ_e of
  ``birefjax.optics`` (the e ray walks off its wave normal): a once-scattered
  spot's centroid is L̄ ŝ_xy for an escape-weighted mean path length L̄,
  calibrated on the o spot alone (``calibrated``) or taken as one mean free
  path 1/σt (``mfp``); see :func:`predicted_separation`.
- Cup: the paper_cup config's scene (``birefjax.scene.build_scene``), small resolution, Δn values from
  the presets; relative L2 of the image difference against Δn = 0 (the
  isotropic render of the same cup).
- Colour: the beam spot in spectral bands with the Sellmeier indices per band
  (a white scatterer, so all colour comes from dispersion) vs the same with
  the indices at ``wavelength_nm`` in every band; bands → sRGB via
  ``birefjax.color``; chromaticity shift Δ(x, y) and ΔE (CIELAB, 1976).
  Intensities of o and e add (no interference).
- Weighting: the seed's equal 1/(2N) o/e average against the Fresnel-weighted
  sum (``single_scattering_birefringent(weighting=...)``), flat surface,
  light at 45°, several view angles.
"""

import dataclasses
import math

import numpy as np

from birefjax.config import ExperimentConfig, param, section
from birefjax.scene import (
    BeamConfig,
    MediumConfig,
    beam_maps,
    build_medium,
    build_scene,
    centroid,
    load_scene_config,
    pixel_centres,
    predicted_separation,
    refracted_rays,
    rel_l2,
    rel_max,
    render_settings,
    render_with_cost,
)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """Beam-spot sweeps."""

    delta_n: tuple[float, ...] = param((-0.3, -0.1, -0.03, -0.01, -1e-3, -1e-5, 0.0, 1e-5, 1e-3, 0.01, 0.03, 0.1, 0.3), doc="Δn values through zero (seed n_o)", gt=-1, lt=1, nonempty=True)
    tilt_deg: tuple[float, ...] = param((0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0), doc="optic-axis tilt from the surface normal, in the plane of incidence", unit="deg", ge=0, le=180, nonempty=True)
    tilt_delta_n: float = param(-0.172, doc="Δn of the tilt sweep (calcite at 589 nm)", gt=-1, lt=1)
    materials: tuple[str, ...] = param(("seed_table2", "quartz", "sapphire", "calcite"), doc="crystal presets (birefjax.materials)", nonempty=True)
    wavelength_nm: float = param(589.0, doc="wavelength of the indices of the presets", unit="nm", gt=0)
    axis_tilt_deg: float = param(45.0, doc="optic-axis tilt of the material maps", unit="deg", ge=0, le=180)


@dataclasses.dataclass(frozen=True)
class CupConfig:
    """Cup image difference against Δn = 0."""

    enabled: bool = param(True, doc="render the cup")
    config: str = param("paper_cup.toml", doc="paper_cup config relative to this one", nonempty=True)
    width: int = param(64, doc="image width", unit="px", ge=8)
    height: int = param(64, doc="image height", unit="px", ge=8)
    n_mesh_samples: int = param(2048, doc="gather samples", ge=16)
    cup_segments: int = param(48, doc="facets around the axis", ge=8)
    cup_rings: int = param(8, doc="subdivisions along z", ge=1)
    delta_n: tuple[float, ...] = param((-0.172, -0.03, -0.0081, 0.0091, 0.03, 0.172), doc="Δn values rendered (0 is the reference)", gt=-1, lt=1, nonempty=True)


@dataclasses.dataclass(frozen=True)
class ColourConfig:
    """Dispersion colour shift of the beam spot."""

    enabled: bool = param(True, doc="run the spectral comparison")
    material: str = param("calcite", doc="crystal preset with Sellmeier dispersion", nonempty=True)
    wavelengths_nm: tuple[float, ...] = param((420.0, 450.0, 480.0, 510.0, 540.0, 570.0, 600.0, 630.0, 660.0, 690.0), doc="band centres (evenly spaced)", unit="nm", gt=0, nonempty=True)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    medium: MediumConfig = section(MediumConfig)
    beam: BeamConfig = section(BeamConfig)
    samples_per_ray: int = param(8, doc="quadrature samples along each refracted ray", ge=1)
    profile: str = param("dipole", doc="diffusion profile", nonempty=True)
    sweep: SweepConfig = section(SweepConfig)
    cup: CupConfig = section(CupConfig)
    colour: ColourConfig = section(ColourConfig)


SMOKE = {
    "beam.pixels": 12,
    "samples_per_ray": 4,
    "sweep.delta_n": [0.0, 0.1],
    "sweep.tilt_deg": [45.0],
    "sweep.materials": ["calcite"],
    "cup.enabled": False,
    "colour.wavelengths_nm": [430.0, 480.0, 530.0, 580.0, 630.0, 680.0],
}


def tilt_axis(tilt_deg: float):
    """Optic axis at ``tilt_deg`` from the surface normal (+z) towards +x
    (the plane of incidence)."""
    t = math.radians(tilt_deg)
    return (math.sin(t), 0.0, math.cos(t))


# ------------------------------------------------------------------ pieces


def _settings(cfg, **kw):
    from birefjax.render import RenderSettings

    return RenderSettings(samples_per_ray=cfg.samples_per_ray, profile=cfg.profile, **kw)


def _medium(cfg, dtype, *, n_o=None, delta_n=None, axis=None):
    mc = cfg.medium
    mc = dataclasses.replace(mc, **{k: v for k, v in dict(n_o=n_o, delta_n=delta_n, optic_axis=axis).items() if v is not None})
    return build_medium(mc, dtype)


def _rays(medium, beam):
    """Refracted o and e ray directions and the walk-off angle (optics)."""
    r = refracted_rays(medium, beam.incidence_deg)
    return np.asarray(r["ray_o"]), np.asarray(r["ray_e"]), r["walkoff_rad"]


def spot_row(cfg, medium, xs, label, st, **extra):
    maps, c_s, r_s = beam_maps(medium, cfg.beam, st)
    ro, re, rho = _rays(medium, cfg.beam)
    co = centroid(maps["single_o"], xs, xs)
    ce = centroid(maps["single_e"], xs, xs)
    sigma_t = float(np.max(np.asarray(medium.sigma_t)))
    pred = predicted_separation(ro, re, sigma_t, co)
    meas = (ce[0] - co[0], ce[1] - co[1])
    row = {"label": label, **extra, "delta_n": float(medium.delta_n), "walkoff_deg": math.degrees(rho),
           "T_o": float(np.ravel(maps["T_o"])[0]), "T_e": float(np.ravel(maps["T_e"])[0]),
           "centroid_o_mm": co, "centroid_e_mm": ce, "separation_mm": meas,
           "separation_abs_mm": float(math.hypot(*meas)) if all(map(math.isfinite, meas)) else math.nan,
           "predicted_mfp_mm": pred["mfp"], "predicted_calibrated_mm": pred["calibrated"],
           "predicted_mfp_abs_mm": float(math.hypot(*pred["mfp"])),
           "predicted_calibrated_abs_mm": float(math.hypot(*pred["calibrated"])) if pred["calibrated"] else None,
           "compile_s": c_s, "run_s": r_s}
    return row, maps


def _band_sum(img):
    """A map summed over its bands (maps are (ny, nx) or (ny, nx, bands))."""
    img = np.asarray(img)
    return img.sum(-1) if img.ndim == 3 else img


def _maps_figure(ctx, results, xs, title, fname, reference=None):
    """Rows of maps, one column per entry of ``results``: log10 single (o+e)
    and log10 multiple exitance, and, when ``reference = (label, total map)``
    is given, total − reference on a linear diverging scale. Each row shares
    one colour scale and one colour bar; titles on the top row only."""
    from birefjax.viz import figure, savefig

    n = len(results)
    rows = [("single o+e", lambda m: m["single_o"] + m["single_e"]), ("multiple", lambda m: m["multiple"])]
    if reference is not None:
        ref_label, ref_total = reference
        ref_total = _band_sum(ref_total)
        rows.append((f"total − ({ref_label})", lambda m: _band_sum(m["total"]) - ref_total))
    fig, axes = figure(len(rows), n, figsize=(2.3 * n + 1.4, 2.3 * len(rows) + 0.5), squeeze=False,
                       sharex=True, sharey=True, layout="constrained")
    ext = [float(xs[0]), float(xs[-1]), float(xs[0]), float(xs[-1])]
    for i, (name, get) in enumerate(rows):
        imgs = [_band_sum(get(maps)) for _, maps in results]
        if i < 2:
            imgs = [np.log10(np.maximum(im, 1e-8)) for im in imgs]
            lo, hi = min(float(im.min()) for im in imgs), max(float(im.max()) for im in imgs)
            kw, cb_label = dict(cmap="inferno", vmin=lo, vmax=hi), "log10 exitance (mm⁻²)"
        else:
            d = max(float(np.max(np.abs(im))) for im in imgs) or 1.0
            kw, cb_label = dict(cmap="RdBu_r", vmin=-d, vmax=d), "exitance difference (mm⁻²)"
        for j, im in enumerate(imgs):
            ax = axes[i][j]
            h = ax.imshow(im, origin="lower", extent=ext, **kw)
            if i == 0:
                ax.set_title(results[j][0], fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{name}\ny (mm)", fontsize=7)
            if i == len(rows) - 1:
                ax.set_xlabel("x (mm)", fontsize=7)
            ax.tick_params(labelsize=6)
        cb = fig.colorbar(h, ax=list(axes[i]), shrink=0.9)
        cb.set_label(cb_label, fontsize=7)
        cb.ax.tick_params(labelsize=6)
    fig.suptitle(title, fontsize=9)
    return savefig(fig, ctx.path(fname), metadata={"experiment": "delta_n_sweep"}).name


def _profiles_figure(ctx, results, xs, fname, title):
    from birefjax.render.slices import line_profile
    from birefjax.viz import figure, savefig

    fig, (a1, a2) = figure(1, 2, figsize=(11, 4))
    for lab, maps in results:
        x, so = line_profile(np.asarray(maps["single_o"]), xs, xs, axis="x", at=0.0)
        _, se = line_profile(np.asarray(maps["single_e"]), xs, xs, axis="x", at=0.0)
        _, tot = line_profile(np.asarray(maps["total"]), xs, xs, axis="x", at=0.0)
        s = np.asarray(so + se).reshape(len(x), -1).sum(-1)
        a1.semilogy(x, np.maximum(s, 1e-12), label=lab)
        a2.semilogy(x, np.maximum(np.asarray(tot).reshape(len(x), -1).sum(-1), 1e-12), label=lab)
    a1.set_title("single scattering (o + e), line y = 0")
    a2.set_title("total (single + multiple), line y = 0")
    for a in (a1, a2):
        a.set_xlabel("x (mm)")
        a.set_ylabel("exitance per unit power (mm⁻²)")
        a.legend(fontsize=7)
    fig.suptitle(title)
    return savefig(fig, ctx.path(fname), metadata={"experiment": "delta_n_sweep"}).name


def _separation_figure(ctx, rows, key, xlabel, fname, title):
    from birefjax.viz import figure, savefig

    fig, ax = figure(figsize=(6, 4))
    x = [r[key] for r in rows]
    ax.plot(x, [r["separation_abs_mm"] for r in rows], "o-", label="measured (centroid of single e − o)")
    ax.plot(x, [r["predicted_calibrated_abs_mm"] if r["predicted_calibrated_abs_mm"] is not None else np.nan for r in rows], "s--", label="walk-off prediction (path length from o spot)")
    ax.plot(x, [r["predicted_mfp_abs_mm"] for r in rows], "^:", label="walk-off prediction (1 mean free path)")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("o/e spot separation (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    return savefig(fig, ctx.path(fname), metadata={"experiment": "delta_n_sweep"}).name


def beam_sweeps(cfg, ctx, dtype):
    from birefjax.materials import birefringence
    from birefjax.viz import values_label

    xs = np.asarray(pixel_centres(cfg.beam.half_width_mm, cfg.beam.pixels, dtype))
    st = _settings(cfg)
    st_iso = _settings(cfg, single_e=False)
    files = []
    # Materials at λ.
    mat_rows, mat_maps = [], []
    axis = tilt_axis(cfg.sweep.axis_tilt_deg)
    for name in cfg.sweep.materials:
        n_o, dn = (float(v) for v in birefringence(name, cfg.sweep.wavelength_nm))
        med = _medium(cfg, dtype, n_o=n_o, delta_n=dn, axis=axis)
        row, maps = spot_row(cfg, med, xs, f"{name} (Δn={dn:+.4f})", st if dn != 0 else st_iso, material=name, n_o=n_o)
        mat_rows.append(row)
        mat_maps.append((row["label"], maps))
    files.append(_maps_figure(ctx, mat_maps, xs, f"Beam spots, {cfg.beam.incidence_deg:g}° incidence, axis tilt {cfg.sweep.axis_tilt_deg:g}°, λ = {cfg.sweep.wavelength_nm:g} nm", "maps_materials.png"))
    files.append(_profiles_figure(ctx, mat_maps, xs, "profiles_materials.png",
                                  f"Crystal presets with σa = {values_label(cfg.medium.sigma_a)}, σs = {values_label(cfg.medium.sigma_s)} mm⁻¹"))
    # Δn through 0.
    dn_rows, dn_maps = [], []
    ref0 = None
    for dn in cfg.sweep.delta_n:
        med = _medium(cfg, dtype, delta_n=dn)
        row, maps = spot_row(cfg, med, xs, f"Δn={dn:+g}", st if dn != 0 else st_iso)
        dn_rows.append(row)
        dn_maps.append((row["label"], maps))
        if dn == 0:
            ref0 = maps["total"]
    if ref0 is None:
        ref0 = beam_maps(_medium(cfg, dtype, delta_n=0.0), cfg.beam, st_iso)[0]["total"]
    for row, (_, maps) in zip(dn_rows, dn_maps, strict=True):
        row["rel_l2_vs_dn0"] = rel_l2(maps["total"], ref0)
        row["rel_max_vs_dn0"] = rel_max(maps["total"], ref0)
    sel = [dn_maps[i] for i in sorted({0, len(dn_maps) // 2, len(dn_maps) - 1, max(0, len(dn_maps) // 4), min(len(dn_maps) - 1, 3 * len(dn_maps) // 4)})]
    mc = cfg.medium
    files.append(_maps_figure(ctx, sel, xs, f"Beam spot through Δn = 0 (n_o = {mc.n_o:g}, σa = {values_label(mc.sigma_a)}, "
                              f"σs = {values_label(mc.sigma_s)} mm⁻¹, g = {mc.g:g}, {cfg.beam.incidence_deg:g}° incidence)",
                              "maps_delta_n.png", reference=("Δn = 0", ref0)))
    files.append(_profiles_figure(ctx, sel, xs, "profiles_delta_n.png", "Δn through zero"))
    files.append(_separation_figure(ctx, dn_rows, "delta_n", "Δn = n_e − n_o", "separation_vs_delta_n.png", "o/e spot separation vs Δn"))
    # Axis tilt.
    tilt_rows, tilt_maps = [], []
    for t in cfg.sweep.tilt_deg:
        med = _medium(cfg, dtype, delta_n=cfg.sweep.tilt_delta_n, axis=tilt_axis(t))
        row, maps = spot_row(cfg, med, xs, f"tilt {t:g}°", st, tilt_deg=t)
        tilt_rows.append(row)
        tilt_maps.append((row["label"], maps))
    files.append(_separation_figure(ctx, tilt_rows, "tilt_deg", "optic-axis tilt from the normal (deg, plane of incidence)", "separation_vs_tilt.png", f"o/e spot separation vs axis tilt (Δn = {cfg.sweep.tilt_delta_n:g})"))
    files.append(_maps_figure(ctx, tilt_maps[:: max(1, len(tilt_maps) // 4)], xs, "Axis tilt sweep", "maps_tilt.png"))
    return {"materials": mat_rows, "delta_n": dn_rows, "tilt": tilt_rows}, files


def cup_difference(cfg, ctx, dtype):
    from birefjax.viz import figure, savefig, values_label

    c = cfg.cup
    ccfg = load_scene_config(ctx.resolve(c.config), {
        "camera.width": c.width, "camera.height": c.height, "render.n_mesh_samples": c.n_mesh_samples,
        "scene.cup_segments": c.cup_segments, "scene.cup_rings": c.cup_rings})
    cache = {}
    iso_st = render_settings(ccfg.render, ccfg.medium.delta_n, birefringent=False)
    bir_st = render_settings(ccfg.render, 0.03)
    scene, _ = build_scene(ccfg, dtype=dtype, timings=ctx.timings, resolve=ctx.resolve)
    base_med = scene.medium
    import jax.numpy as jnp

    def render(st, med, repeat=1):
        return render_with_cost(dataclasses.replace(scene, medium=med), st, block=ccfg.render.block, cache=cache, repeat=repeat)

    ref, cost0 = render(iso_st, dataclasses.replace(base_med, delta_n=jnp.zeros_like(base_med.delta_n)))
    mask = ref["mask"] > 0
    rows, imgs = [], []
    for dn in c.delta_n:
        med = dataclasses.replace(base_med, delta_n=jnp.asarray(dn, base_med.delta_n.dtype))
        out, cost = render(bir_st, med, repeat=2)
        rows.append({"delta_n": dn, "rel_l2_vs_dn0": rel_l2(out["total"], ref["total"], mask),
                     "rel_max_vs_dn0": rel_max(out["total"], ref["total"], mask),
                     "mean_single_e_fraction": float(np.sum(out["single_e"][mask]) / max(np.sum((out["total"] - out["background"])[mask]), 1e-300)),
                     "compile_s": cost["compile_s"], "run_s": cost["run_s"]})
        imgs.append((dn, out["total"]))
    n = len(imgs)
    fig, axes = figure(2, n, figsize=(2.1 * n + 1.2, 4.9), squeeze=False, layout="constrained")
    r0 = np.asarray(ref["total"]).mean(-1)
    vmax = float(np.percentile(r0[mask], 99.5)) if mask.any() else 1.0
    dmax = max(float(np.max(np.abs(np.asarray(im).mean(-1) - r0))) for _, im in imgs) or 1.0
    for j, (dn, im) in enumerate(imgs):
        a = np.asarray(im).mean(-1)
        g = axes[0][j].imshow(a, cmap="gray", vmin=0, vmax=vmax)
        axes[0][j].set_title(f"Δn = {dn:+g}", fontsize=8)
        h = axes[1][j].imshow(a - r0, cmap="RdBu_r", vmin=-dmax, vmax=dmax)
        for a_ in (axes[0][j], axes[1][j]):
            a_.set_xticks([])
            a_.set_yticks([])
    axes[0][0].set_ylabel("radiance", fontsize=8)
    axes[1][0].set_ylabel("difference to Δn = 0", fontsize=8)
    for row, im_, label in ((0, g, "radiance (per unit irradiance)"), (1, h, "radiance difference (per unit irradiance)")):
        cb = fig.colorbar(im_, ax=list(axes[row]), shrink=0.9)
        cb.set_label(label, fontsize=7)
        cb.ax.tick_params(labelsize=7)
    m = ccfg.medium
    fig.suptitle(f"Cup {c.width}×{c.height} px, n_o = {m.n_o:g}, σa = {values_label(m.sigma_a)}, "
                 f"σs = {values_label(m.sigma_s)} mm⁻¹, g = {m.g:g}: Δn against Δn = 0", fontsize=9)
    f = savefig(fig, ctx.path("cup_difference.png"), metadata={"experiment": "delta_n_sweep"}).name
    return {"rows": rows, "resolution": [c.width, c.height], "reference_cost": cost0}, [f]


def colour_shift(cfg, ctx, dtype):
    """Beam spot in spectral bands: dispersive indices vs constant ones."""
    from birefjax.color import (
        bands_to_linear_srgb_matrix,
        bands_to_xyz_matrix,
        delta_e_ab,
        spectral_to_srgb,
    )
    from birefjax.materials import birefringence
    from birefjax.viz import figure, savefig

    cc = cfg.colour
    wl = np.asarray(cc.wavelengths_nm, np.float64)
    xs = np.asarray(pixel_centres(cfg.beam.half_width_mm, cfg.beam.pixels, dtype))
    st = _settings(cfg)
    axis = tilt_axis(cfg.sweep.axis_tilt_deg)
    n0, dn0 = (float(v) for v in birefringence(cc.material, cfg.sweep.wavelength_nm))
    spec = {"dispersive": [], "constant": []}
    band_rows = []
    for w in wl:
        n_o, dn = (float(v) for v in birefringence(cc.material, float(w)))
        for kind, (a, b) in (("dispersive", (n_o, dn)), ("constant", (n0, dn0))):
            med = _medium(cfg, dtype, n_o=a, delta_n=b, axis=axis)
            maps, _, _ = beam_maps(med, cfg.beam, st)
            spec[kind].append(np.asarray(maps["total"]).reshape(maps["total"].shape[:2] + (-1,)).sum(-1))
            if kind == "dispersive":
                ro, re, rho = _rays(med, cfg.beam)
                band_rows.append({"wavelength_nm": float(w), "n_o": n_o, "delta_n": dn, "walkoff_deg": math.degrees(rho),
                                  "centroid_e_mm": centroid(maps["single_e"], xs, xs), "centroid_o_mm": centroid(maps["single_o"], xs, xs)})
    S = {k: np.stack(v, axis=-1) for k, v in spec.items()}  # (H, W, bands)
    W_xyz = bands_to_xyz_matrix(wl)
    M_rgb = bands_to_linear_srgb_matrix(wl)
    norm = float(np.percentile(S["constant"].sum(-1), 99.0)) or 1.0
    out = {}
    XYZ = {k: (v / norm) @ W_xyz for k, v in S.items()}
    with np.errstate(invalid="ignore", divide="ignore"):
        xy = {k: v[..., :2] / np.maximum(v.sum(-1, keepdims=True), 1e-30) for k, v in XYZ.items()}
    bright = S["constant"].sum(-1) > 1e-3 * S["constant"].sum(-1).max()
    dxy = np.linalg.norm(xy["dispersive"] - xy["constant"], axis=-1)
    dE = delta_e_ab(XYZ["dispersive"], XYZ["constant"], white_y=max(float(XYZ["constant"][..., 1].max()), 1e-30))
    out["delta_xy_max"] = float(dxy[bright].max())
    out["delta_xy_mean"] = float(dxy[bright].mean())
    out["delta_E76_max"] = float(dE[bright].max())
    out["delta_E76_mean"] = float(dE[bright].mean())
    out["bands"] = band_rows
    rgb = {k: np.asarray(spectral_to_srgb(np.asarray(v / norm, np.float32), np.asarray(M_rgb, np.float32))) for k, v in S.items()}
    fig, axs = figure(1, 4, figsize=(16, 4.0), layout="constrained")
    ext = [float(xs[0]), float(xs[-1]), float(xs[0]), float(xs[-1])]
    for a, k in zip(axs[:2], ("constant", "dispersive"), strict=True):
        a.imshow(np.clip(rgb[k], 0, 1), origin="lower", extent=ext)
        a.set_title(f"{cc.material}: {'n(λ) Sellmeier' if k == 'dispersive' else f'n at {cfg.sweep.wavelength_nm:g} nm'}", fontsize=8)
        a.set_xlabel("x (mm)")
        a.set_ylabel("y (mm)")
    h = axs[2].imshow(np.where(bright, dE, np.nan), origin="lower", extent=ext, cmap="viridis")
    axs[2].set_title("colour shift ΔE*ab (1976)", fontsize=8)
    axs[2].set_xlabel("x (mm)")
    cb = fig.colorbar(h, ax=axs[2], fraction=0.046)
    cb.set_label("ΔE*ab")
    axs[3].plot(wl, [r["centroid_e_mm"][0] - r["centroid_o_mm"][0] for r in band_rows], "o-", label="e − o centroid, x")
    axs[3].set_xlabel("wavelength (nm)")
    axs[3].set_ylabel("spot separation (mm)")
    ax2 = axs[3].twinx()
    ax2.plot(wl, [r["delta_n"] for r in band_rows], "r--", label="Δn(λ) (right axis)")
    ax2.set_ylabel("Δn(λ)", color="r")
    handles = axs[3].get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    axs[3].legend(handles=handles, fontsize=7, loc="center right")
    axs[3].set_title("dispersion of the walk-off", fontsize=8)
    fig.suptitle(f"{cc.material}: beam spot in {len(wl)} bands, {cfg.beam.incidence_deg:g}° incidence, "
                 f"axis tilt {cfg.sweep.axis_tilt_deg:g}°", fontsize=9)
    f = savefig(fig, ctx.path("colour_shift.png"), metadata={"experiment": "delta_n_sweep"}).name
    return out, [f]


def weighting_comparison(cfg, dtype):
    """Seed's equal 1/(2N) o/e weighting vs the Fresnel-weighted sum of
    ``birefjax.scatter.single_scattering_birefringent`` on a flat surface,
    light at 45°, view angles 0…80°, for the presets at ``wavelength_nm``."""
    import jax
    import jax.numpy as jnp

    from birefjax.materials import birefringence
    from birefjax.scatter import single_scattering_birefringent

    m = cfg.medium
    axis = jnp.asarray(tilt_axis(cfg.sweep.axis_tilt_deg), dtype)
    normal = jnp.asarray([0.0, 0.0, 1.0], dtype)
    w_i = jnp.asarray([-math.sin(math.radians(45.0)), 0.0, math.cos(math.radians(45.0))], dtype)
    views = [0.0, 30.0, 60.0, 80.0]
    w_o = jnp.asarray([[math.sin(math.radians(v)), 0.0, math.cos(math.radians(v))] for v in views], dtype)
    x_o = jnp.zeros(3, dtype)
    rows = []
    for name in cfg.sweep.materials:
        n_o, dn = (float(v) for v in birefringence(name, cfg.sweep.wavelength_nm))

        def L(w, weighting, n_o=n_o, dn=dn):
            return single_scattering_birefringent(x_o, w, normal, w_i, jnp.asarray(m.sigma_a[0], dtype), jnp.asarray(m.sigma_s[0], dtype),
                                                  jnp.asarray(m.g, dtype), jnp.asarray(n_o, dtype), jnp.asarray(dn, dtype), axis,
                                                  n_samples=cfg.samples_per_ray, weighting=weighting)

        Lf = np.asarray(jax.jit(jax.vmap(lambda w: L(w, "fresnel")))(w_o)).reshape(len(views), -1)[:, 0]
        Ls = np.asarray(jax.jit(jax.vmap(lambda w: L(w, "seed")))(w_o)).reshape(len(views), -1)[:, 0]
        rows.append({"material": name, "delta_n": dn, "view_deg": views, "fresnel": Lf.tolist(), "seed": Ls.tolist(),
                     "seed_over_fresnel": (Ls / np.where(Lf != 0, Lf, np.nan)).tolist()})
    return rows


def run(cfg, ctx):
    import jax.numpy as jnp

    dtype = jnp.zeros(()).dtype
    beam, files = beam_sweeps(cfg, ctx, dtype)
    ctx.log("delta_n_sweep: beam-spot sweeps done")
    res = {"beam": beam}
    res["weighting"] = weighting_comparison(cfg, dtype)
    if cfg.colour.enabled:
        res["colour"], f = colour_shift(cfg, ctx, dtype)
        files += f
        ctx.log(f"delta_n_sweep: colour shift ΔE max {res['colour']['delta_E76_max']:.2f}")
    if cfg.cup.enabled:
        res["cup"], f = cup_difference(cfg, ctx, dtype)
        files += f
        ctx.log("delta_n_sweep: cup done")
    ctx.write_json("delta_n_sweep.json", res)
    summary = {
        "materials": {r["material"]: {"delta_n": r["delta_n"], "walkoff_deg": r["walkoff_deg"], "separation_mm": r["separation_abs_mm"],
                                      "predicted_calibrated_mm": r["predicted_calibrated_abs_mm"], "predicted_mfp_mm": r["predicted_mfp_abs_mm"]}
                      for r in beam["materials"]},
        "rel_l2_vs_dn0": {f"{r['delta_n']:+g}": r["rel_l2_vs_dn0"] for r in beam["delta_n"]},
        "files": files,
    }
    summary["seed_over_fresnel_weighting"] = {r["material"]: [round(v, 4) for v in r["seed_over_fresnel"]] for r in res["weighting"]}
    if "colour" in res:
        summary["colour_delta_E76_max"] = res["colour"]["delta_E76_max"]
        summary["colour_delta_xy_max"] = res["colour"]["delta_xy_max"]
    if "cup" in res:
        summary["cup_rel_l2_vs_dn0"] = {f"{r['delta_n']:+g}": r["rel_l2_vs_dn0"] for r in res["cup"]["rows"]}
    return summary
