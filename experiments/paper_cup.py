"""The seed paper's cup (Gao & Xiao, Figs. 5–7): a translucent birefringent cup
rendered with single scattering along the o and e refracted view rays plus
dipole multiple scattering, next to the same cup without double refraction.

Outputs (run directory): ``cup_birefringent.exr`` / ``cup_isotropic.exr``
(float32; channels ``R,G,B`` total, ``single_o.*``, ``single_e.*``,
``multiple.*``, ``specular.*``, ``depth``, ``mask``; the resolved config and
package versions as JSON string attributes), sRGB PNG previews, the
comparison figure ``cup_comparison.png`` (side by side, difference
magnified, detail crops, multiple-scattering image), ``timings.json`` (per
stage, compile and run apart) with the with/without-birefringence cost
ratio. Run: ``birefjax run configs/paper_cup.toml`` (``--smoke`` for CI).

Spectral mode (``[render] color = "spectral"``, configs/paper_cup_spectral.toml):
the medium is evaluated at ``bands`` wavelengths over ``range_nm`` with
per-band n_o, Δn (``dispersion`` = a crystal, ``dispersion_mode`` =
``"crystal"`` or ``"shape"``; birefjax.materials.dispersive_medium), the
light has the ``light_spectrum`` (D65 or equal energy), σ given as 3 RGB
values is interpolated linearly in λ between 612/549/465 nm, and the RGB
background goes through the Mallett–Yuksel basis under D65. The EXR keeps
the ``R,G,B``, ``single_o.*``, ``single_e.*``, ``multiple.*``, ``specular.*``
channels as linear sRGB converted from the bands, plus each band's total as
``spectral.<λ>nm`` (centre rounded to the nearest nm; exact centres in the
``birefjax_band_wavelengths_nm`` attribute); PNGs come from the sRGB.
``timings.json`` of every run has ``gather_pairs`` (visible pixels × mesh
samples × channels gathered) and ``gather_pairs_per_s`` per variant.
"""

import dataclasses

from birefjax.config import param, section
from birefjax.scene import SceneSections


@dataclasses.dataclass(frozen=True)
class OutputConfig:
    """Previews and the comparison figure."""

    exposure: float = param(0.0, doc="linear exposure of the previews; 0 = automatic (99.5th percentile → 0.9)", ge=0)
    difference_gain: float = param(10.0, doc="magnification of |with − without| in the figure", gt=0)
    crop: tuple[int, int, int] = param((0, 0, 0), doc="detail crop (row, col, size) in pixels; size 0 = automatic (around the brightest difference)", ge=0)


@dataclasses.dataclass(frozen=True)
class Config(SceneSections):
    output: OutputConfig = section(OutputConfig)


SMOKE = {
    "camera.width": 48,
    "camera.height": 48,
    "scene.cup_segments": 48,
    "scene.cup_rings": 8,
    "render.n_mesh_samples": 8000,
    "render.samples_per_ray": 4,
    "render.fresnel": "projected",
    "render.check_recompile": False,
    "render.fast_compile": True,
}


def _rgb(a):
    import numpy as np

    a = np.asarray(a, np.float32)
    return np.repeat(a, 3, axis=-1) if a.shape[-1] == 1 else a


def run(cfg, ctx):
    import jax.numpy as jnp
    import numpy as np

    from birefjax.scene import build_scene, pair_timings, render_birefringence_pair

    dtype = jnp.zeros(()).dtype
    scene, info = build_scene(cfg, dtype=dtype, timings=ctx.timings, resolve=ctx.resolve)
    ctx.log(f"paper_cup: {info['n_faces']} faces, {info['n_samples']} samples, {cfg.camera.width}x{cfg.camera.height} px")
    spectral = cfg.render.color == "spectral"
    if spectral:
        dn = np.asarray(scene.medium.delta_n)
        info["n_o_bands"] = [float(v) for v in np.asarray(scene.medium.n_o)]
        info["delta_n_bands"] = [float(v) for v in dn]
        ctx.log(f"paper_cup: spectral, {dn.size} bands, n_o {info['n_o_bands'][0]:.4f}..{info['n_o_bands'][-1]:.4f}, "
                f"Δn {dn[0]:.4f}..{dn[-1]:.4f} (dispersion: {cfg.render.dispersion}/{cfg.render.dispersion_mode})")
    pair = render_birefringence_pair(scene, cfg.render, timings=ctx.timings, log=lambda m: ctx.log(f"paper_cup: {m}"))
    variants, band_totals, wl = pair["variants"], pair["band_totals"], pair["wavelengths_nm"]
    if spectral:
        info["wavelengths_nm"] = [float(w) for w in wl]

    with ctx.timings.timed("outputs.write_s"):
        files, exposure, single_b, single_i = write_images(ctx, cfg, pair)
    tot_b = _rgb(variants["birefringent"]["total"])
    timings = {**pair_timings(ctx.timings.values, pair), "resolution": [cfg.camera.width, cfg.camera.height],
               "n_visible_pixels": variants["birefringent"]["n_visible"], "color": cfg.render.color,
               "channels": int(np.prod(np.shape(scene.medium.sigma_t))) if spectral else None}
    recompile = pair["rerender"]
    ctx.write_json("timings.json", timings)
    diff = np.abs(tot_b - _rgb(variants["isotropic"]["total"]))
    mask = variants["birefringent"]["mask"] > 0
    summary = {
        **info,
        "exposure": exposure,
        "files": files,
        "mean_total": {k: float(_rgb(v["total"])[mask].mean()) for k, v in variants.items()},
        "mean_single": {"birefringent": float(single_b[mask].mean()), "isotropic": float(single_i[mask].mean())},
        "mean_multiple": {k: float(_rgb(v["multiple"])[mask].mean()) for k, v in variants.items()},
        "max_abs_difference": float(diff.max()),
        "mean_abs_difference": float(diff[mask].mean()),
        "cost_ratio_run": timings["cost_ratio_run"],
        "rerender_compile_s": None if recompile is None else recompile["compile_s"],
        "gather_pairs_per_s": timings["gather_pairs_per_s"],
    }
    if spectral:
        summary["mean_band_total"] = {k: [float(v) for v in b[mask].mean(0)] for k, b in band_totals.items()}
    ctx.log(f"paper_cup: cost ratio with/without birefringence (run): {timings['cost_ratio_run']:.2f}")
    return summary


def write_images(ctx, cfg, pair):
    """EXR (all terms, depth, mask; spectral: band totals) and PNG previews
    per variant, the single/multiple previews and the comparison figure."""
    import json

    import jax
    import numpy as np

    from birefjax.config import to_dict
    from birefjax.io import write_exr, write_png
    from birefjax.provenance import package_versions
    from birefjax.render.spectral import band_label

    variants, band_totals, wl = pair["variants"], pair["band_totals"], pair["wavelengths_nm"]
    spectral = wl is not None
    attrs = {
        "birefjax_config": json.dumps(to_dict(cfg), sort_keys=True),
        "birefjax_versions": json.dumps(package_versions(), sort_keys=True),
        "birefjax_units": "radiance per unit light irradiance (relative); depth in mm",
        "jax_x64": str(bool(jax.config.jax_enable_x64)),
    }
    tot_b = _rgb(variants["birefringent"]["total"])
    exposure = cfg.output.exposure or float(0.9 / max(np.percentile(tot_b, 99.5), 1e-12))
    files = []
    for name, out in variants.items():
        ch = {"": _rgb(out["total"])}
        for term in ("single_o", "single_e", "multiple", "specular"):
            ch[term] = _rgb(out[term])
        ch["depth"] = out["depth"]
        ch["mask"] = out["mask"]
        extra = {}
        if spectral:  # per-band totals (radiance per band), e.g. spectral.443nm
            for k, w in enumerate(wl):
                ch[band_label(w)] = band_totals[name][..., k]
            extra = {"birefjax_band_wavelengths_nm": json.dumps([float(w) for w in wl]),
                     "birefjax_color": "R,G,B and term channels: linear sRGB (D65 white) from the bands; spectral.<λ>nm: band totals"}
        p = write_exr(ctx.path(f"cup_{name}.exr"), ch, dict(attrs, birefjax_variant=name, **extra))
        files.append(p.name)
        files.append(write_png(ctx.path(f"cup_{name}.png"), _rgb(out["total"]), exposure=exposure, metadata={"variant": name, "exposure": exposure}).name)
    single_b = _rgb(variants["birefringent"]["single_o"] + variants["birefringent"]["single_e"])
    single_i = _rgb(variants["isotropic"]["single_o"])
    s_exp = float(0.7 / max(np.percentile(single_i, 99.5), 1e-12))
    files.append(write_png(ctx.path("cup_single_birefringent.png"), single_b, exposure=s_exp).name)
    files.append(write_png(ctx.path("cup_single_isotropic.png"), single_i, exposure=s_exp).name)
    files.append(write_png(ctx.path("cup_multiple.png"), _rgb(variants["birefringent"]["multiple"]), exposure=exposure).name)
    fig_path = comparison_figure(ctx, cfg, variants, exposure, s_exp)
    files.append(fig_path.name)
    return files, exposure, single_b, single_i


def _auto_crop(diff, mask, size):
    import numpy as np

    H, W = diff.shape[:2]
    d = np.where(mask, diff.sum(-1), 0)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    r0 = int(np.clip(i - size // 2, 0, H - size))
    c0 = int(np.clip(j - size // 2, 0, W - size))
    return r0, c0


def _medium_title(cfg) -> str:
    """What the run renders, from its own config: the shape and the medium."""
    from pathlib import Path

    import numpy as np

    from birefjax.viz import values_label

    m, sc = cfg.medium, cfg.scene
    shape = (f"mesh {Path(sc.mesh).name}" if sc.mesh else
             f"procedural cup (height {sc.cup_height:g}, radius {sc.cup_radius:g}, wall {sc.cup_wall:g} mm)")
    sigma_t = np.add(m.sigma_a, m.sigma_s)  # one band broadcasts
    axis = ", ".join(f"{x:.3g}" for x in m.optic_axis)
    return (f"{shape}; n_o = {m.n_o:g}, n_e = {m.n_e:g} (Δn = {m.delta_n:+g}), optic axis ({axis}), "
            f"n_outside = {m.n_outside:g}\nσa = {values_label(m.sigma_a)}, σs = {values_label(m.sigma_s)}, "
            f"σt = {values_label(sigma_t)} mm⁻¹, g = {m.g:g}")


def comparison_figure(ctx, cfg, variants, exposure, s_exp):
    """Side by side (with / without double refraction), |difference| × gain
    (total and single scattering), detail crops of the single-scattering
    images (seed Figs. 5–6) and the multiple-scattering image (Fig. 7)."""
    import numpy as np

    from birefjax.io.png import srgb_encode
    from birefjax.viz import figure, savefig

    b, i = variants["birefringent"], variants["isotropic"]
    tb, ti = _rgb(b["total"]), _rgb(i["total"])
    sb = _rgb(b["single_o"] + b["single_e"])
    si = _rgb(i["single_o"])
    mask = b["mask"] > 0
    gain = cfg.output.difference_gain
    diff = np.abs(tb - ti)
    H, W = tb.shape[:2]
    r0, c0, size = cfg.output.crop
    if size == 0:
        size = max(8, min(H, W) // 4)
        r0, c0 = _auto_crop(np.abs(sb - si), mask, size)
    disp = lambda a, e: srgb_encode(a * e)
    crop = lambda a: a[r0 : r0 + size, c0 : c0 + size]
    sep = np.ones((size, max(1, size // 16), 3))
    detail = np.concatenate([disp(crop(sb), s_exp), sep, disp(crop(si), s_exp)], axis=1)
    fig, ax = figure(2, 4, figsize=(16, 8.4))
    panels = [
        (disp(tb, exposure), "(a) with double refraction"),
        (disp(ti, exposure), "(b) without double refraction"),
        (np.clip(diff * exposure * gain, 0, 1), f"|a − b| × {gain:g} (linear)"),
        (disp(_rgb(b["multiple"]), exposure), "multiple scattering (with)"),
        (disp(sb, s_exp), "single scattering, with (o + e)"),
        (disp(si, s_exp), "single scattering, without"),
        (np.clip(np.abs(sb - si) * s_exp * gain, 0, 1), f"|single a − single b| × {gain:g}"),
        (detail, f"detail {size}px: single with | without"),
    ]
    for a, (img, title) in zip(ax.reshape(-1), panels, strict=True):
        a.imshow(img, interpolation="nearest")
        a.set_title(title, fontsize=10)
        a.set_xticks([])
        a.set_yticks([])
    for a in (ax[1, 0], ax[1, 1], ax[1, 2]):
        a.add_patch(__import__("matplotlib").patches.Rectangle((c0 - 0.5, r0 - 0.5), size, size, fill=False, ec="y", lw=1))
    title = _medium_title(cfg) + ": with vs without double refraction"
    r = cfg.render
    if r.color == "spectral":
        disp = "no dispersion" if r.dispersion == "none" else f"{r.dispersion} dispersion ({r.dispersion_mode})"
        title += f"\nspectral: {r.bands} bands {r.range_nm[0]:g}–{r.range_nm[1]:g} nm, {disp}, {r.light_spectrum} light"
    fig.suptitle(title)
    return savefig(fig, ctx.path("cup_comparison.png"), metadata={"exposure": exposure, "single_exposure": s_exp})
