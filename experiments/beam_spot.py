"""Beam-spot slices: the surface map R(x, y) of an oblique pencil beam on a
flat, semi-infinite slab, from the models (single scattering along the o and
e rays, dipole multiple scattering per entry mode) next to the photon Monte
Carlo surface map, with radial and line profiles, for the seed's Table II
material and for calcite's indices.

Frames: the models put the medium in z < 0 (beam d = (sin θ, 0, −cos θ));
the Monte Carlo in 0 < z (beam (sin θ, 0, cos θ)); lateral coordinates
agree, and the optic axis is mirrored in z for the Monte Carlo.

Run: ``birefjax run configs/beam_spot.toml`` (``--smoke`` for CI).
"""

import dataclasses
import math

from birefjax.config import ExperimentConfig, param, section
from birefjax.scene import BeamConfig as SceneBeam
from birefjax.scene import (
    MediumConfig,
    beam_maps,
    build_medium,
    centroid,
    pixel_centres,
)


@dataclasses.dataclass(frozen=True)
class BeamConfig:
    """The pencil beam and the map grid."""

    incidence_deg: float = param(45.0, doc="polar angle of the beam, in the x–z plane towards +x", unit="deg", ge=0, lt=90)
    half_width: float = param(8.0, doc="the map covers [-h, h]² around the point of incidence", unit="mm", gt=0)
    pixels: int = param(64, doc="map pixels per side", ge=4)
    samples: int = param(64, doc="quadrature samples along each refracted beam (single scattering)", ge=1)
    supersample: int = param(4, doc="sub-pixel points per side averaged per map pixel", ge=1)
    profile: str = param("dipole", doc="diffusion profile name (birefjax.scatter registry)", nonempty=True)
    fresnel: str = param("exact", doc="o/e Fresnel split at the entry: 'exact' boundary solve or the cheap 'projected' model")

    def validate(self):
        if self.fresnel not in ("exact", "projected"):
            return "fresnel", "must be 'exact' or 'projected'"
        return None


@dataclasses.dataclass(frozen=True)
class MonteCarloConfig:
    """Ground truth (birefjax.montecarlo.simulate_slab)."""

    enabled: bool = param(True, doc="run the Monte Carlo comparison")
    n_photons: int = param(100000, doc="incident photons per material", ge=100)


def _calcite():
    # Ghosh 1999 Sellmeier at 589.3 nm: n_o = 1.6584, n_e = 1.4864 (Δn = −0.172);
    # scattering coefficients as the seed's material, for comparability.
    return MediumConfig(n_o=1.6584, delta_n=-0.1720, optic_axis=(0.7071067811865476, 0.0, 0.7071067811865476))


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    beam: BeamConfig = section(BeamConfig)
    montecarlo: MonteCarloConfig = section(MonteCarloConfig)
    seed_material: MediumConfig = section(MediumConfig)
    calcite: MediumConfig = dataclasses.field(default_factory=_calcite, metadata=dict(doc="calcite indices (Ghosh 1999, 589.3 nm)"))


SMOKE = {"beam.pixels": 24, "beam.samples": 16, "beam.supersample": 2, "montecarlo.enabled": False}


def model_maps(cfg, medium):
    """The model maps of ``medium`` on the ``[beam]`` grid (:func:`birefjax.scene.beam_maps`),
    each (pixels, pixels) float64 (first channel), the pixel centres and the
    compile + run time (s)."""
    import numpy as np

    from birefjax.render import RenderSettings

    b = cfg.beam
    grid = SceneBeam(incidence_deg=b.incidence_deg, half_width_mm=b.half_width, pixels=b.pixels)
    st = RenderSettings(samples_per_ray=b.samples, profile=b.profile, fresnel=b.fresnel).for_medium(float(medium.delta_n))
    maps, compile_s, run_s = beam_maps(medium, grid, st, supersample=b.supersample)
    maps = {k: np.asarray(v, np.float64) for k, v in maps.items()}
    for k in ("single_o", "single_e", "multiple", "total"):
        maps[k] = maps[k].reshape(maps[k].shape[:2] + (-1,))[..., 0]
    c = np.asarray(pixel_centres(b.half_width, b.pixels, medium.sigma_t.dtype))
    return maps, c, compile_s + run_s


def run(cfg, ctx):
    import numpy as np

    from birefjax.io import write_exr

    b = cfg.beam
    results = {}
    maps_all = {}
    for name, mc in (("seed", cfg.seed_material), ("calcite", cfg.calcite)):
        med = build_medium(mc)
        maps, c, model_s = model_maps(cfg, med)
        ctx.timings.add(f"{name}.model_s", model_s)
        px = (2 * b.half_width / b.pixels) ** 2
        res = {
            "n_o": mc.n_o, "delta_n": mc.delta_n,
            "T_o": float(np.ravel(maps["T_o"])[0]), "T_e": float(np.ravel(maps["T_e"])[0]), "R_specular": float(np.ravel(maps["R_specular"])[0]),
            "model_in_map": {k: float(maps[k].sum() * px) for k in ("single_o", "single_e", "multiple", "total")},
        }
        # Centroids of the single-scattering o and e maps: the e spot walks off.
        for k in ("single_o", "single_e"):
            res[f"{k}_centroid_mm"] = [float(v) for v in centroid(maps[k], c, c)]
        if cfg.montecarlo.enabled:
            res.update(montecarlo_comparison(cfg, ctx, name, med, maps, c, px))
        results[name] = res
        maps_all[name] = (maps, c, c)
        write_exr(ctx.path(f"beam_spot_{name}.exr"), {k: v for k, v in maps.items() if np.ndim(v) == 2},
                  {"birefjax_config": {"beam": dataclasses.asdict(b), "medium": dataclasses.asdict(mc)}, "units": "exitance per unit incident power, mm^-2"})
    figure_maps(ctx, cfg, maps_all)
    ctx.write_json("beam_spot.json", results)
    return results


def montecarlo_comparison(cfg, ctx, name, med, maps, c, px):
    """The photon Monte Carlo's surface map of the same slab (``maps["mc_total"]``,
    ``maps["mc_single"]`` added) and its ratios to the model."""
    import jax
    import numpy as np

    from birefjax.montecarlo import simulate_slab
    from birefjax.render import radial_profile

    b = cfg.beam
    r_edges = np.linspace(0, b.half_width, b.pixels // 2 + 1)
    with ctx.timings.timed(f"{name}.montecarlo_s"):
        mcr = simulate_slab(
            jax.random.fold_in(jax.random.key(cfg.seed), hash(name) % 1000), med.channel(0), n_photons=cfg.montecarlo.n_photons,
            thickness=math.inf, r_edges=r_edges, incidence_deg=b.incidence_deg, map_half_width=b.half_width,
            map_pixels=b.pixels, progress=False,
        )
    mc_map = np.asarray(mcr.surface_map)
    mc_single = np.asarray(mcr.single_surface_map)
    maps["mc_total"], maps["mc_single"] = mc_map, mc_single
    res = {"mc": {
        "n_photons": cfg.montecarlo.n_photons,
        "total_reflectance": float(mcr.total_reflectance), "stderr": float(mcr.total_reflectance_stderr),
        "single_reflectance": float(mcr.single_reflectance), "in_map": float(mc_map.sum() * px),
        "single_in_map": float(mc_single.sum() * px),
    }}
    model_in_map = {k: float(maps[k].sum() * px) for k in ("single_o", "single_e", "total")}
    # Measured model − MC difference (annuli 1–h mm around the spot, where both are well resolved).
    edges = np.linspace(1.0, b.half_width, 8)
    r_mid, m_model = radial_profile(maps["total"], c, c, edges)
    _, m_mc = radial_profile(mc_map, c, c, edges)
    res["radial_model_over_mc"] = {f"{r:.2f}": float(a / bb) if bb > 0 else None for r, a, bb in zip(r_mid, m_model, m_mc, strict=True)}
    res["total_in_map_model_over_mc"] = model_in_map["total"] / max(res["mc"]["in_map"], 1e-300)
    res["single_in_map_model_over_mc"] = (model_in_map["single_o"] + model_in_map["single_e"]) / max(res["mc"]["single_in_map"], 1e-300)
    return res


MAP_LABELS = {"single_o": "single scattering, o-ray", "single_e": "single scattering, e-ray",
              "multiple": "multiple scattering", "total": "total (model)", "mc_total": "Monte Carlo total"}
DECADES = 4  # the maps' colour range below the row's 99.5th percentile of the total


def figure_maps(ctx, cfg, maps_all):
    """One row per material: log10 maps (one colour scale per row, its bar
    says so; the Monte Carlo map only when it ran; a map that is 0 everywhere
    says so instead of a blank panel) and the line profile y = 0 (each term
    drawn where it is > 0: the single-scattering terms end where the
    refracted beam leaves the line; the plot's floor is DECADES below the
    peak, said in its legend)."""
    import numpy as np

    from birefjax.render import line_profile
    from birefjax.viz import figure, savefig

    h = cfg.beam.half_width
    names = list(maps_all)
    cols = [k for k in ("single_o", "single_e", "multiple", "total", "mc_total") if any(k in m[0] for m in maps_all.values())]
    materials = {"seed": cfg.seed_material, "calcite": cfg.calcite}
    fig, ax = figure(len(names), len(cols) + 1, figsize=(2.7 * len(cols) + 4.6, 2.9 * len(names) + 0.5), squeeze=False,
                     layout="constrained", gridspec_kw={"width_ratios": [1.0] * len(cols) + [1.6]})
    for i, name in enumerate(names):
        maps, cx, cy = maps_all[name]
        mc = materials[name]
        vmax = float(np.percentile(maps["total"], 99.5))
        top = np.log10(vmax) if vmax > 0 else 0.0
        im = None
        for j, k in enumerate(cols):
            a = ax[i, j]
            if k not in maps:
                a.set_axis_off()
                continue
            if np.any(maps[k] > 0):
                im = a.imshow(np.log10(np.maximum(maps[k], 1e-300)), extent=(-h, h, -h, h), origin="lower",
                              vmin=top - DECADES, vmax=top, cmap="magma")
            else:
                a.set_xlim(-h, h)
                a.set_ylim(-h, h)
                a.text(0, 0, "0 everywhere", ha="center", va="center", fontsize=8)
            a.set_title(MAP_LABELS.get(k, k), fontsize=8)
            a.set_xticks([-h, 0.0, h], [f"{-h:g}", "0", f"{h:g}"])
            for lab, ha in zip(a.get_xticklabels(), ("left", "center", "right"), strict=True):
                lab.set_ha(ha)  # edge labels inside their panel, clear of the neighbour's
            a.set_yticks([-h, 0.0, h])
            a.tick_params(labelsize=7)
            if i == len(names) - 1:
                a.set_xlabel("x (mm)", fontsize=8)
            if j == 0:
                a.set_ylabel(f"{name}\ny (mm)", fontsize=8)
            else:
                a.set_yticklabels([])
        n_maps = sum(k in maps and np.any(maps[k] > 0) for k in cols)
        if im is not None:
            cb = fig.colorbar(im, ax=list(ax[i, : len(cols)]), shrink=0.85, pad=0.01)
            cb.set_label(f"log10 R (mm⁻²), one scale for the {n_maps} maps of this row", fontsize=7)
            cb.ax.tick_params(labelsize=7)
        a = ax[i, -1]
        floor = vmax * 10.0**-DECADES if vmax > 0 else None
        for k, style in (("total", "-"), ("single_o", "--"), ("single_e", ":"), ("multiple", "-."), ("mc_total", "o")):
            if k in maps:
                x, v = line_profile(maps[k], cx, cy, axis="x", at=0.0)
                v = np.where(v > 0, v, np.nan)  # a log axis has no 0: the curve ends where the term does
                if np.any(np.isfinite(v)):
                    a.semilogy(x, v, style, ms=3, label=MAP_LABELS.get(k, k))
        if floor is not None:
            a.set_ylim(bottom=floor)
            a.plot([], [], " ", label=f"floor: {DECADES} decades below the peak; terms drawn where > 0")
        a.set_xlim(-h, h)
        a.set_title(f"{name}: n_o = {mc.n_o:g}, Δn = {mc.delta_n:+g}; line y = 0", fontsize=8)
        a.set_xlabel("x (mm)", fontsize=8)
        a.set_ylabel("R (mm⁻²)", fontsize=8)
        a.tick_params(labelsize=7)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=6, loc="upper left")
        else:
            a.text(0.5, 0.5, "every term is 0 on this line", transform=a.transAxes, ha="center", fontsize=8)
    b = cfg.beam
    fig.suptitle(f"Beam spot on a semi-infinite slab, {b.incidence_deg:g}° incidence, {b.profile} profile, {b.pixels}² pixels"
                 + ("" if "mc_total" in cols else " (Monte Carlo off)"), fontsize=9)
    savefig(fig, ctx.path("beam_spot.png"))
