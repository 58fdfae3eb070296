"""Model only what a scene requires: which terms are negligible, and what they cost.

Question: for a given scene and tolerance, which terms of the full model
(single scattering along the o-ray, everything on the e-ray, multiple
scattering, the specular reflection) can be switched off without changing
the result by more than the tolerance, and how much time does that save?

Method: the terms are the static switches of the rendering engineer's
``birefjax.render.RenderSettings`` (``single_o``, ``single_e`` — off means
no e-ray work at all, the isotropic model of index n_o —, ``multiple``,
``specular``); a switched-off term is not traced. For each scene the full
model is evaluated, then every reduction (one term off, and a greedy
minimal model: drop the term whose removal changes the result least while
the relative L2 change of the total stays ≤ ``tolerance``). Errors are
relative L2 and max over the map (beam spot: the surface exitance map;
cup: the visible pixels). Costs: compile and run seconds, separately.

Scenes: beam spots on slabs (the seed material, a calcite-like crystal, the
seed material with Δn → 0, a thick high-albedo medium, a low-albedo one),
a Δn sweep of the seed beam spot (the Δn below which the isotropic model is
enough), and the paper cup at a small resolution.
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
    load_scene_config,
    refracted_rays,
    rel_l2,
    rel_max,
    render_settings,
    render_with_cost,
    term_report,
)


@dataclasses.dataclass(frozen=True)
class BeamScene:
    """A named beam-spot scene."""

    name: str = param(doc="scene name", nonempty=True)
    medium: MediumConfig = section(MediumConfig)
    beam: BeamConfig = section(BeamConfig)


def _seed(**kw):
    base = dict(sigma_a=(0.014,), sigma_s=(0.7,), g=0.0, n_o=1.61, delta_n=0.03,
                optic_axis=(math.sqrt(0.5), 0.0, math.sqrt(0.5)), n_outside=1.0)
    base.update(kw)
    return MediumConfig(**base)


def _default_scenes():
    b = BeamConfig(incidence_deg=45.0, half_width_mm=6.0, pixels=48)
    return (
        BeamScene("seed_table2", _seed(), b),
        BeamScene("calcite_like", _seed(sigma_a=(0.01,), sigma_s=(1.0,), n_o=1.658, delta_n=-0.172), b),
        BeamScene("seed_dn_1e-6", _seed(delta_n=1e-6), b),
        BeamScene("thick_high_albedo", _seed(sigma_a=(0.002,), sigma_s=(20.0,), g=0.0), BeamConfig(incidence_deg=45.0, half_width_mm=1.5, pixels=48)),
        BeamScene("low_albedo", _seed(sigma_a=(2.0,), sigma_s=(0.2,)), BeamConfig(incidence_deg=45.0, half_width_mm=1.5, pixels=48)),
    )


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """Δn sweep of the seed beam spot: when is the isotropic model enough?"""

    enabled: bool = param(True, doc="run the sweep")
    delta_n: tuple[float, ...] = param((0.3, 0.1, 0.03, 0.01, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7), doc="|Δn| values (both signs are run)", gt=0, lt=1, nonempty=True)


@dataclasses.dataclass(frozen=True)
class CupConfig:
    """The paper cup (configs/paper_cup.toml) at a small resolution."""

    enabled: bool = param(True, doc="run the cup")
    config: str = param("paper_cup.toml", doc="paper_cup config, relative to this config", nonempty=True)
    width: int = param(64, doc="image width", unit="px", ge=8)
    height: int = param(64, doc="image height", unit="px", ge=8)
    n_mesh_samples: int = param(2048, doc="mesh samples for the gather", ge=16)
    cup_segments: int = param(48, doc="facets around the cup axis", ge=8)
    cup_rings: int = param(8, doc="subdivisions along z", ge=1)
    fresnel: str = param("exact", doc="o/e split of the renders ('exact' or 'projected')")


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    tolerance: float = param(0.01, doc="relative L2 change of the total allowed when a term is dropped", gt=0)
    samples_per_ray: int = param(8, doc="quadrature samples along each refracted ray", ge=1)
    profile: str = param("dipole", doc="diffusion profile name", nonempty=True)
    repeat: int = param(3, doc="timed runs per model (best is kept)", ge=1)
    scenes: tuple[BeamScene, ...] = param(factory=_default_scenes, doc="beam-spot scenes")
    sweep: SweepConfig = section(SweepConfig)
    cup: CupConfig = section(CupConfig)


SMOKE = {
    "scenes": [{"name": "seed_table2", "medium": {"sigma_a": [0.014], "sigma_s": [0.7], "n_o": 1.61, "delta_n": 0.03,
                                                  "optic_axis": [0.7071067811865476, 0.0, 0.7071067811865476]},
                "beam": {"incidence_deg": 45.0, "half_width_mm": 6.0, "pixels": 12}}],
    "samples_per_ray": 4,
    "sweep.delta_n": [0.03, 1e-6],
    "cup.enabled": False,
    "repeat": 1,
}

BEAM_TERMS = ("single_o", "single_e", "multiple")
CUP_TERMS = ("single_o", "single_e", "multiple", "specular")


def _settings(cfg, **flags):
    from birefjax.render import RenderSettings

    return RenderSettings(samples_per_ray=cfg.samples_per_ray, profile=cfg.profile, **flags)


def _reduced(settings, dropped):
    return settings.replace(**{t: False for t in dropped})


def _energy_fractions(maps, terms):
    tot = float(np.sum(maps["total"]))
    return {t: (float(np.sum(maps[t])) / tot if tot > 0 else 0.0) for t in terms if t in maps}


def beam_scene_report(cfg, scene, ctx, dtype):
    med = build_medium(scene.medium, dtype)
    full_st = _settings(cfg)

    def evaluate(dropped):
        st = _reduced(full_st, dropped)
        out, c_s, r_s = beam_maps(med, scene.beam, st, repeat=cfg.repeat)
        return out["total"], {"compile_s": c_s, "run_s": r_s}

    maps, c_s, r_s = beam_maps(med, scene.beam, full_st, repeat=cfg.repeat)
    full = {"total": maps["total"], "cost": {"compile_s": c_s, "run_s": r_s}}
    rep = term_report(full, evaluate, BEAM_TERMS, cfg.tolerance)
    rep["energy_fraction"] = _energy_fractions(maps, BEAM_TERMS)
    rep["T_o"] = float(np.ravel(maps["T_o"])[0])
    rep["T_e"] = float(np.ravel(maps["T_e"])[0])
    rep["prediction"] = refracted_rays(med, scene.beam.incidence_deg)
    # o/e spot separation at one transport mean free path depth, mm.
    st = float(np.max(np.asarray(scene.medium.sigma_a) + np.asarray(scene.medium.sigma_s)))
    rep["prediction"]["oe_separation_at_1mfp_mm"] = float(np.tan(rep["prediction"]["oe_ray_angle_rad"]) / st)
    rep["prediction"]["pixel_mm"] = 2 * scene.beam.half_width_mm / scene.beam.pixels
    return rep


def delta_n_sweep(cfg, ctx, dtype):
    """Error of the isotropic model (single_e off) against the full one vs Δn."""
    base = cfg.scenes[0]
    rows = []
    iso_st = _settings(cfg, single_e=False)
    full_st = _settings(cfg)
    for mag in cfg.sweep.delta_n:
        for sign in (1.0, -1.0):
            mc = dataclasses.replace(base.medium, delta_n=sign * mag)
            med = build_medium(mc, dtype)
            full, c_f, r_f = beam_maps(med, base.beam, full_st, repeat=cfg.repeat)
            iso, c_i, r_i = beam_maps(med, base.beam, iso_st, repeat=cfg.repeat)
            rows.append({"delta_n": sign * mag, "rel_l2": rel_l2(iso["total"], full["total"]),
                         "rel_max": rel_max(iso["total"], full["total"]), "run_full_s": r_f, "run_iso_s": r_i})
    tol = cfg.tolerance
    ok = [abs(r["delta_n"]) for r in rows if r["rel_l2"] <= tol]
    bad = [abs(r["delta_n"]) for r in rows if r["rel_l2"] > tol]
    threshold = max([x for x in ok if not bad or x < min(bad)], default=None)
    return {"rows": rows, "isotropic_enough_below_abs_delta_n": threshold, "tolerance": tol}


def cup_report(cfg, ctx, dtype):
    c = cfg.cup
    ccfg = load_scene_config(ctx.resolve(c.config), {
        "camera.width": c.width, "camera.height": c.height, "render.n_mesh_samples": c.n_mesh_samples,
        "scene.cup_segments": c.cup_segments, "scene.cup_rings": c.cup_rings, "render.fresnel": c.fresnel,
        "render.samples_per_ray": cfg.samples_per_ray, "render.profile": cfg.profile})
    scene, _ = build_scene(ccfg, dtype=dtype, timings=ctx.timings, resolve=ctx.resolve)
    cache = {}
    full_st = render_settings(ccfg.render, ccfg.medium.delta_n)

    def timed(st):
        """Render once (compile), then re-time without the compile, best of ``repeat``."""
        _, c1 = render_with_cost(scene, st, block=ccfg.render.block, cache=cache)
        o, c2 = render_with_cost(scene, st, block=ccfg.render.block, cache=cache, repeat=cfg.repeat)
        return o, {"compile_s": c1["compile_s"], "run_s": c2["run_s"], "stages": c2["stages"]}

    out, cost = timed(full_st)
    mask = out["mask"] > 0

    def evaluate(dropped):
        o, cst = timed(_reduced(full_st, dropped))
        return o["total"] - o["background"], cst

    total = out["total"] - out["background"]
    rep = term_report({"total": total, "cost": cost}, evaluate, CUP_TERMS, cfg.tolerance, mask)
    rep["energy_fraction"] = {t: float(np.sum(out[t][mask])) / max(float(np.sum(total[mask])), 1e-300) for t in CUP_TERMS}
    rep["resolution"] = [c.width, c.height]
    return rep


def _table(reports: dict, tol: float) -> str:
    lines = [f"# Model requirements (tolerance: relative L2 ≤ {tol:g})", "",
             "| scene | term | energy fraction | rel L2 if dropped | rel max | negligible | run s (full → dropped) |",
             "|---|---|---|---|---|---|---|"]
    for name, rep in reports.items():
        fr = rep.get("energy_fraction", {})
        for t, d in rep["drop_one"].items():
            lines.append(f"| {name} | {t} | {fr.get(t, float('nan')):.3g} | {d['rel_l2']:.2e} | {d['rel_max']:.2e} | "
                         f"{'yes' if d['negligible'] else 'no'} | {rep['full_cost']['run_s']:.4f} → {d['cost']['run_s']:.4f} |")
    lines += ["", "| scene | minimal model (kept) | dropped | rel L2 | run s full | run s minimal | speed-up |", "|---|---|---|---|---|---|---|"]
    for name, rep in reports.items():
        m = rep["minimal"]
        sp = f"{m['speedup_run']:.2f}×" if m["speedup_run"] else "–"
        lines.append(f"| {name} | {', '.join(m['kept']) or '–'} | {', '.join(m['dropped']) or '–'} | {m['rel_l2']:.2e} | "
                     f"{rep['full_cost']['run_s']:.4f} | {m['cost']['run_s']:.4f} | {sp} |")
    return "\n".join(lines) + "\n"


def _sweep_figure(ctx, sweep):
    from birefjax.viz import figure, savefig

    rows = sweep["rows"]
    fig, ax = figure(figsize=(6, 4))
    for sign, mk, lab in ((1, "o-", "Δn > 0"), (-1, "s--", "Δn < 0")):
        r = sorted([x for x in rows if np.sign(x["delta_n"]) == sign], key=lambda x: abs(x["delta_n"]))
        ax.loglog([abs(x["delta_n"]) for x in r], [max(x["rel_l2"], 1e-16) for x in r], mk, label=lab)
    ax.axhline(sweep["tolerance"], color="k", lw=0.8, ls=":", label=f"tolerance {sweep['tolerance']:g}")
    ax.set_xlabel("|Δn| = |n_e − n_o|")
    ax.set_ylabel("relative L2 error of the isotropic model")
    ax.set_title("Seed material beam spot (45°): is the e-ray needed?")
    ax.legend()
    return savefig(fig, ctx.path("isotropic_error_vs_delta_n.png"), metadata={"experiment": "model_requirements"}).name


def run(cfg, ctx):
    import jax.numpy as jnp

    dtype = jnp.zeros(()).dtype
    reports = {}
    for sc in ctx.progress(cfg.scenes, desc="beam scenes"):
        reports[sc.name] = beam_scene_report(cfg, sc, ctx, dtype)
        m = reports[sc.name]["minimal"]
        ctx.log(f"  {sc.name:20s} keep {m['kept']} drop {m['dropped']} (rel L2 {m['rel_l2']:.1e})")
    sweep = delta_n_sweep(cfg, ctx, dtype) if cfg.sweep.enabled else None
    if cfg.cup.enabled:
        reports["paper_cup"] = cup_report(cfg, ctx, dtype)
        m = reports["paper_cup"]["minimal"]
        ctx.log(f"  paper_cup            keep {m['kept']} drop {m['dropped']} (rel L2 {m['rel_l2']:.1e})")
    files = [ctx.write_text("model_requirements.md", _table(reports, cfg.tolerance)).name]
    if sweep:
        files.append(_sweep_figure(ctx, sweep))
    ctx.write_json("model_requirements.json", {"tolerance": cfg.tolerance, "scenes": reports, "delta_n_sweep": sweep})
    return {
        "tolerance": cfg.tolerance,
        "negligible": {n: [t for t, d in r["drop_one"].items() if d["negligible"]] for n, r in reports.items()},
        "minimal_model": {n: r["minimal"]["kept"] for n, r in reports.items()},
        "speedup_run": {n: r["minimal"]["speedup_run"] for n, r in reports.items()},
        "isotropic_enough_below_abs_delta_n": sweep["isotropic_enough_below_abs_delta_n"] if sweep else None,
        "files": files,
    }
