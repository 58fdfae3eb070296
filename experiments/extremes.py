"""Numerical stability at the extremes: every public kernel and its gradient.

Question: do the library's kernels (optics, scattering, slice rendering,
geometry, Monte Carlo) return finite values and finite gradients over the
extremes of their inputs — Δn ∈ {0, ±1e-7, ±1e-3, ±0.3}, incidence up to
89.99°, optic axis along the ray / normal / in the surface / ⟂, albedo 0
and 1 − 1e-7, σt from 1e-4 to 1e4 mm⁻¹, r = 0 and huge, g = ±0.99 — in
float32 and float64, and how far float32 is from float64?

Method: each kernel (``birefjax.extremes``) is vmapped over its grid and
``jax.grad`` of the sum of its float outputs w.r.t. its continuous inputs
is vmapped too (one jit per kernel and dtype). float32 runs with x64 off
(the user's default); float64 runs with x64 on, on the float32-rounded
inputs cast up, so the comparison isolates arithmetic error. Outputs that
are non-finite by contract (a ray-cast ``t`` on a miss is +inf) are
masked before counting. Monte Carlo: tiny runs of ``simulate_slab`` at
extreme media (values only).

Energy fractions (Fresnel R, T, T_o, T_e, R_o, R_e) are also checked to lie
in [0, 1] (``birefjax.extremes.range_violations``): finite but unphysical values are findings
too.

Outputs: ``extremes.json`` (``non_finite`` per kernel and ``total``; per
kernel the max float32-vs-float64 relative error of values and gradients,
overall and per axis level; offending points), ``f32_vs_f64.png``
(heatmap kernel × axis level).
"""

import dataclasses
import math
import time

import numpy as np

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The extreme levels of each axis."""

    delta_n: tuple[float, ...] = param((0.0, 1e-7, -1e-7, 1e-3, -1e-3, 0.3, -0.3), doc="birefringence Δn = n_e − n_o levels", gt=-1, lt=1, nonempty=True)
    incidence_deg: tuple[float, ...] = param((0.0, 30.0, 60.0, 89.0, 89.99), doc="incidence angles", unit="deg", ge=0, lt=90, nonempty=True)
    axis: tuple[str, ...] = param(("ray", "ray_perp", "normal", "in_plane", "perp", "oblique"), doc="optic-axis orientations (ray, ray_perp, normal, in_plane, perp, oblique)", nonempty=True)
    albedo: tuple[float, ...] = param((0.0, 1e-6, 0.5, 0.99, 1 - 1e-7), doc="single-scattering albedo levels", ge=0, le=1, nonempty=True)
    sigma_t: tuple[float, ...] = param((1e-4, 1e-2, 1.0, 1e2, 1e4), doc="extinction coefficient levels", unit="mm^-1", gt=0, nonempty=True)
    r: tuple[float, ...] = param((0.0, 1e-6, 0.1, 10.0, 1e3, 1e8), doc="radial distances", unit="mm", ge=0, nonempty=True)
    g: tuple[float, ...] = param((-0.99, -0.5, 0.0, 0.5, 0.99), doc="Henyey–Greenstein mean cosine levels", abs_lt=1, nonempty=True)
    n_o: float = param(1.5, doc="ordinary index of the test crystal", gt=1)

    def validate(self):
        allowed = {"ray", "ray_perp", "normal", "in_plane", "perp", "oblique"}
        bad = [a for a in self.axis if a not in allowed]
        if bad:
            return "axis", f"unknown orientation {bad[0]!r}; allowed: {sorted(allowed)}"
        return None


@dataclasses.dataclass(frozen=True)
class MonteCarloConfig:
    """Tiny Monte Carlo runs at extreme media."""

    enabled: bool = param(True, doc="run simulate_slab at the extremes")
    n_photons: int = param(64, doc="photons per run", ge=1)
    max_iterations: int = param(4000, doc="loop cap per chunk (bounds the time of albedo → 1 runs)", ge=1)
    birefringent: bool = param(True, doc="also run the birefringent boundary (Δn extremes)")


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    groups: tuple[str, ...] = param(("optics", "scatter", "render", "geometry"), doc="kernel groups to evaluate", nonempty=True)
    kernels: tuple[str, ...] = param((), doc="if non-empty, only kernels whose name contains one of these strings")
    dtypes: tuple[str, ...] = param(("float32", "float64"), doc="precisions to run", nonempty=True)
    rel_floor: float = param(1e-6, doc="relative errors use max(|f64|, rel_floor·max|f64| of that output) as denominator", gt=0)
    grid: GridConfig = section(GridConfig)
    montecarlo: MonteCarloConfig = section(MonteCarloConfig)

    def validate(self):
        bad = [g for g in self.groups if g not in ("optics", "scatter", "render", "geometry")]
        if bad:
            return "groups", f"unknown group {bad[0]!r}"
        bad = [d for d in self.dtypes if d not in ("float32", "float64")]
        if bad:
            return "dtypes", f"unknown dtype {bad[0]!r}"
        return None


SMOKE = {
    "grid.delta_n": [0.0, -1e-7, 0.3],
    "grid.incidence_deg": [0.0, 89.99],
    "grid.axis": ["ray", "perp"],
    "grid.albedo": [0.0, 0.9999999],
    "grid.sigma_t": [1e-4, 1e4],
    "grid.r": [0.0, 1e8],
    "grid.g": [-0.99, 0.99],
    "kernels": ["refract_ordinary", "refract_extraordinary", "hg_phase", "dipole_profile"],
    "montecarlo.enabled": False,
}


def _montecarlo(cfg, ctx, dtypes):
    """Tiny simulate_slab runs at extreme media; counts non-finite tallies."""
    import jax

    from birefjax.extremes import count_non_finite
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    mc = cfg.montecarlo
    cases = [
        dict(name="albedo0", sigma_a=1.0, sigma_s=0.0, g=0.0),
        dict(name="albedo1-1e-7", sigma_a=1e-7, sigma_s=1.0 - 1e-7, g=0.0),
        dict(name="sigma_t1e-4", sigma_a=1e-5, sigma_s=9e-5, g=0.0),
        dict(name="sigma_t1e4", sigma_a=1e3, sigma_s=9e3, g=0.0),
        dict(name="g+0.99", sigma_a=0.1, sigma_s=1.0, g=0.99),
        dict(name="g-0.99", sigma_a=0.1, sigma_s=1.0, g=-0.99),
        dict(name="grazing89.99", sigma_a=0.1, sigma_s=1.0, g=0.0, incidence_deg=89.99),
    ]
    if mc.birefringent:
        for dn in cfg.grid.delta_n:
            # axis (1, 0, 1) of the walk's frame (z into the slab) = (1, 0, −1) in the renderer's
            cases.append(dict(name=f"biref_dn{dn:g}", sigma_a=0.1, sigma_s=1.0, g=0.0, incidence_deg=45.0, delta_n=(1.5 + dn) - 1.5,
                              optic_axis=(1.0, 0.0, -1.0)))
    out = {}
    old = jax.config.jax_enable_x64
    try:
        for dt in dtypes:
            jax.config.update("jax_enable_x64", dt == "float64")
            for c in ctx.progress(cases, desc=f"montecarlo {dt}"):
                t0 = time.perf_counter()
                try:
                    med = Medium(c["sigma_a"], c["sigma_s"], c["g"], n_o=1.5, delta_n=c.get("delta_n", 0.0), optic_axis=c.get("optic_axis", (0.0, 0.0, 1.0)))
                    r = simulate_slab(jax.random.key(cfg.seed), med, n_photons=mc.n_photons, birefringent="optic_axis" in c, thickness=2.0,
                                      r_edges=np.linspace(0.0, 2.0, 5), incidence_deg=c.get("incidence_deg", 0.0), map_pixels=4,
                                      batch=mc.n_photons, max_iterations=mc.max_iterations, dtype=dt)
                except Exception as e:
                    out[f"{c['name']}.{dt}"] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}", "non_finite": 0}
                    continue
                tallies = {f.name: getattr(r, f.name) for f in dataclasses.fields(r) if f.name not in ("n_photons", "iterations", "r_edges", "map_edges")}
                out[f"{c['name']}.{dt}"] = {
                    "non_finite": count_non_finite(tallies),
                    "total_reflectance": float(np.asarray(r.total_reflectance).ravel()[0]),
                    "lost": float(np.asarray(r.lost).ravel()[0]),
                    "wall_s": time.perf_counter() - t0,
                }
    finally:
        jax.config.update("jax_enable_x64", old)
    return out


def _heatmap(results: dict, ctx, which: str):
    """PNG: kernels × axis levels, colour = log10 max f32-vs-f64 rel error."""
    from birefjax.viz import figure, savefig

    names = [k for k, v in results.items() if "f32_vs_f64" in v]
    if not names:
        return None
    cols = []
    for k in names:
        for ax, lv in results[k]["f32_vs_f64"][f"{which}_per_level"].items():
            for level in lv:
                if (ax, level) not in cols:
                    cols.append((ax, level))
    cols.sort(key=lambda c: (c[0], _level_key(c[1])))
    M = np.full((len(names), len(cols)), np.nan)
    for i, k in enumerate(names):
        pl = results[k]["f32_vs_f64"][f"{which}_per_level"]
        for j, (ax, lv) in enumerate(cols):
            if ax in pl and lv in pl[ax]:
                M[i, j] = math.log10(max(pl[ax][lv], 1e-17))
    fig, axp = figure(figsize=(max(8, 0.28 * len(cols) + 3), max(4, 0.25 * len(names) + 1.5)))
    im = axp.imshow(M, aspect="auto", cmap="magma", vmin=-8, vmax=0, interpolation="nearest")
    axp.set_yticks(range(len(names)), names, fontsize=7)
    axp.set_xticks(range(len(cols)), [f"{a}={lv}" for a, lv in cols], rotation=90, fontsize=6)
    axp.set_title(f"float32 vs float64: max relative error of {which} (log10; blank = axis not used)")
    cb = fig.colorbar(im, ax=axp)
    cb.set_label("log10 max relative error")
    path = ctx.path(f"f32_vs_f64_{which}.png")
    savefig(fig, path, metadata={"experiment": "extremes", "which": which})
    return str(path.name)


def _level_key(s):
    try:
        return (0, float(s), "")
    except ValueError:
        return (1, 0.0, s)


def run(cfg, ctx):
    from birefjax.extremes import Axes, all_cases, run_case

    g = cfg.grid
    axes = Axes(delta_n=g.delta_n, incidence_deg=g.incidence_deg, axis=g.axis, albedo=g.albedo,
                sigma_t=g.sigma_t, r=g.r, g=g.g, n_o=g.n_o)
    cases, notes = all_cases(axes, cfg.groups)
    if cfg.kernels:
        cases = [c for c in cases if any(s in c.name for s in cfg.kernels)]
    results = {}
    for case in ctx.progress(cases, desc="kernels"):
        results[case.name] = run_case(case, cfg.dtypes, cfg.rel_floor, ctx.timings)
        r = results[case.name]
        worst = r.get("f32_vs_f64", {}).get("values_max_rel", float("nan"))
        ctx.log(f"  {case.name:42s} points={r['n_points']:5d} non_finite={r['non_finite']:4d} out_of_range={r['range_violations']:3d} f32/f64 max rel={worst:.2e}" + (f" ERRORS {r['errors']}" if r["errors"] else ""))
    mc = _montecarlo(cfg, ctx, cfg.dtypes) if cfg.montecarlo.enabled else {"skipped": "disabled"}
    non_finite = {k: v["non_finite"] for k, v in results.items()}
    mc_nf = {f"montecarlo.{k}": v["non_finite"] for k, v in mc.items() if isinstance(v, dict)}
    non_finite.update(mc_nf)
    total = int(sum(non_finite.values()))
    errors = {k: v["errors"] for k, v in results.items() if v["errors"]}
    errors.update({f"montecarlo.{k}": v["error"] for k, v in mc.items() if isinstance(v, dict) and "error" in v})
    figs = [_heatmap(results, ctx, "values"), _heatmap(results, ctx, "grads")]
    ranges = {k: v["range_violations"] for k, v in results.items() if v["range_violations"]}
    summary = {
        "non_finite": {"total": total, **non_finite},
        "range_violations": {"total": int(sum(ranges.values())), **ranges,
                             "rule": "energy fractions R, T, T_o, T_e, R_o, R_e outside [-1e-3, 1+1e-3]"},
        "n_kernels": len(results),
        "n_points_total": int(sum(v["n_points"] for v in results.values())),
        "kernels_with_errors": errors,
        "f32_vs_f64_max_rel": {k: {"values": v["f32_vs_f64"]["values_max_rel"], "grads": v["f32_vs_f64"]["grads_max_rel"]}
                               for k, v in results.items() if "f32_vs_f64" in v},
        "notes": notes + ["float32 runs with x64 off; float64 with x64 on, on the same (float32-rounded) inputs",
                          "ray-cast t on a miss is +inf by contract and is replaced by 0 before counting",
                          "relative error denominator: max(|f64|, rel_floor * max|f64| of that output)"],
        "figures": [f for f in figs if f],
    }
    ctx.write_json("extremes.json", {"summary": summary, "kernels": results, "montecarlo": mc})
    ctx.log(f"extremes: {len(results)} kernels, non_finite total = {total}")
    return summary
