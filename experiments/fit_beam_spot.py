"""Recover Δn and the optic-axis tilt from synthetic beam-spot maps of calcite
(Δn < 0, Ghosh 1999 at 589.3 nm) and of the seed material (Table II, Δn = +0.03).

For each material: a Poisson (or Gaussian) map from known parameters on a
small grid, a multi-start fit (``birefjax.fit.fit_beam_spot``: tilt branches
spaced 180°/n, the opposite sign of Δn), the distinct local minima with their
Δχ², the identifiability warnings, and optionally a coverage check over many
noise draws (one batched compile, ``birefjax.fit.batch.fit_batch``) and a
χ²(θ) scan with Δn minimised on a grid (forward maps only).

Outputs: ``fit_beam_spot.json`` (true vs fitted ± σ, correlation, χ²_red,
result code, steps, time, minima, warnings, coverage) and
``fit_beam_spot.png`` (data map, model map, normalised residuals, χ²(θ); axes
in mm).

Run: ``birefjax run configs/fit_beam_spot.toml`` (``--smoke`` for CI).
"""

import dataclasses
import math

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class GridSection:
    """Map grid and forward-model resolution."""

    half_width: float = param(4.0, doc="the map covers [-h, h]² around the point of incidence", unit="mm", gt=0)
    pixels: int = param(24, doc="map pixels per side", ge=4)
    supersample: int = param(2, doc="sub-pixel points per side averaged per pixel", ge=1)
    samples: int = param(16, doc="quadrature samples along each refracted beam (single scattering)", ge=1)
    incidence_deg: float = param(45.0, doc="beam polar angle in the x–z plane, towards +x", unit="deg", ge=0, lt=90)


@dataclasses.dataclass(frozen=True)
class TruthSection:
    """Known parameters shared by both materials (Δn, n_o come from the presets)."""

    axis_theta_deg: float = param(60.0, doc="optic-axis tilt from the surface normal", unit="deg", gt=-90, le=90)
    axis_phi_deg: float = param(0.0, doc="optic-axis azimuth from the plane of incidence", unit="deg", gt=-180, le=180)
    wavelength_nm: float = param(589.3, doc="wavelength for the calcite Sellmeier indices", unit="nm", gt=0)


@dataclasses.dataclass(frozen=True)
class NoiseSection:
    """Noise of the synthetic maps."""

    model: str = param("poisson", doc="poisson | gaussian")
    photons: float = param(1e8, doc="incident photons (poisson)", gt=0)
    rel_sigma: float = param(0.01, doc="relative σ per pixel (gaussian)", ge=0)
    floor: float = param(1e-3, doc="σ floor as a fraction of the map maximum (gaussian)", ge=0)

    def validate(self):
        if self.model not in ("poisson", "gaussian"):
            return "model", f"must be poisson or gaussian, got {self.model!r}"
        return None


@dataclasses.dataclass(frozen=True)
class FitSection:
    """What is fitted and from where."""

    free: tuple[str, ...] = param(("delta_n", "axis_theta"), doc="free parameters (birefjax.fit.beam_spot.PARAMS)", nonempty=True)
    start_delta_n_factor: float = param(0.5, doc="start Δn = factor × true Δn (the sign is assumed known; the opposite sign is tried too)")
    start_theta_deg: float = param(30.0, doc="first tilt start", unit="deg")
    tilt_starts: int = param(4, doc="tilt starts spaced 180°/n", ge=1)
    ambiguity_dchi2: float = param(9.0, doc="another minimum within this Δχ² marks the fit ambiguous", gt=0)


@dataclasses.dataclass(frozen=True)
class CoverageSection:
    """Coverage of the 1σ intervals over noise draws (one batched compile)."""

    draws: int = param(32, doc="noise draws per material (0 = off)", ge=0)
    chunk: int = param(32, doc="lanes per vmapped chunk", ge=1)


@dataclasses.dataclass(frozen=True)
class ScanSection:
    """χ²(θ) with Δn minimised on a grid (forward maps only)."""

    theta_points: int = param(37, doc="tilt values in (-90°, 90°] (0 = off)", ge=0)
    delta_n_points: int = param(41, doc="Δn grid points over [-2|Δn|, 2|Δn|] (true Δn)", ge=3)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    grid: GridSection = section(GridSection)
    truth: TruthSection = section(TruthSection)
    noise: NoiseSection = section(NoiseSection)
    fit: FitSection = section(FitSection)
    coverage: CoverageSection = section(CoverageSection)
    scan: ScanSection = section(ScanSection)


SMOKE = {"grid.pixels": 12, "grid.supersample": 1, "grid.samples": 8, "fit.tilt_starts": 2, "coverage.draws": 0,
         "scan.theta_points": 0}


def materials(cfg):
    """{name: true parameter dict} for calcite and the seed material."""
    from birefjax.fit.beam_spot import medium_params, optic_axis_from_angles
    from birefjax.materials import birefringence, seed_table2_medium

    t = cfg.truth
    ax = tuple(float(v) for v in optic_axis_from_angles(math.radians(t.axis_theta_deg), math.radians(t.axis_phi_deg)))
    seed = medium_params(seed_table2_medium(ax), incidence=math.radians(cfg.grid.incidence_deg))
    # medium_params returns canonical angles; keep the configured signed tilt when φ = 0.
    seed["axis_theta"], seed["axis_phi"] = math.radians(t.axis_theta_deg), math.radians(t.axis_phi_deg)
    n_o, dn = birefringence("calcite", t.wavelength_nm)
    calcite = dict(seed, n_o=float(n_o), delta_n=float(dn))
    return {"calcite": calcite, "seed": seed}


def _grid(cfg):
    import numpy as np

    g = cfg.grid
    e = np.linspace(-g.half_width, g.half_width, g.pixels + 1)
    return 0.5 * (e[1:] + e[:-1])


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.fit.beam_spot import (
        beam_spot_model,
        fit_beam_spot,
        synthetic_beam_spot,
    )
    from birefjax.render import RenderSettings

    g = cfg.grid
    st = RenderSettings(samples_per_ray=g.samples)
    model = beam_spot_model(st, supersample=g.supersample)
    c = _grid(cfg)
    dtype = jnp.zeros(()).dtype
    cj = jnp.asarray(c, dtype)
    key = jax.random.key(cfg.seed)
    free = tuple(cfg.fit.free)
    noise = dict(noise=cfg.noise.model, photons=cfg.noise.photons, rel_sigma=cfg.noise.rel_sigma, floor=cfg.noise.floor)
    report = {"grid": dataclasses.asdict(g), "noise": dataclasses.asdict(cfg.noise), "free": list(free), "materials": {}}
    panels = {}
    for i, (name, truth) in enumerate(materials(cfg).items()):
        k = jax.random.fold_in(key, i)
        y, s = synthetic_beam_spot(k, truth, cj, cj, model=model, **noise)
        # Starts: Δn = factor × truth, the configured tilt, others 1.25 × truth (φ: +0.2 rad).
        init = {n: 1.25 * float(truth[n]) for n in free}
        init.update({n: v for n, v in (("delta_n", cfg.fit.start_delta_n_factor * truth["delta_n"]),
                                       ("axis_theta", math.radians(cfg.fit.start_theta_deg)),
                                       ("axis_phi", truth["axis_phi"] + 0.2)) if n in free})
        # the first material's fit includes the one compile; the second reuses it
        with ctx.timings.timed(f"{name}.fit_{'incl_compile' if i == 0 else 'run'}_s"):
            r = fit_beam_spot(y, cj, cj, s, incidence_deg=g.incidence_deg, free=free, fixed=truth, init=init, settings=st,
                              supersample=g.supersample, n_tilt_starts=cfg.fit.tilt_starts,
                              ambiguity_dchi2=cfg.fit.ambiguity_dchi2)
        fit = r.fit
        rec = {
            "true": {n: truth[n] for n in free},
            "fitted": {n: fit.params[n] for n in free},
            "stderr": {n: fit.stderr[n] for n in free},
            "pull": {n: (fit.params[n] - truth[n]) / fit.stderr[n] if fit.stderr[n] > 0 else None for n in free},
            "degrees": {n: {"true": math.degrees(truth[n]), "fitted": math.degrees(fit.params[n]), "stderr": math.degrees(fit.stderr[n])}
                        for n in free if n.startswith("axis_")},
            "correlation": np.asarray(fit.correlation).tolist(), "reduced_chi2": fit.reduced_chi2, "chi2": fit.chi2,
            "dof": fit.dof, "adequate": fit.adequate, "chi2_p_value": fit.p_value, "adequacy_note": fit.adequacy_note,
            "success": fit.success, "reliable": r.reliable, "result": fit.result, "message": fit.message, "steps": fit.steps,
            "time_s": fit.time_s, "minima": r.minima, "ambiguous": r.ambiguous, "warnings": r.warnings, "branches": r.branches,
            "n_o": truth["n_o"], "delta_n_true": truth["delta_n"],
        }
        line = ", ".join(f"{n} = {fit.params[n]:.5g} ± {fit.stderr[n]:.2g} (true {truth[n]:.5g})" for n in free)
        ctx.log(f"{name}: {line}; χ²_red = {fit.reduced_chi2:.3f}; {fit.message}; {len(r.minima)} minima")
        if not fit.success:
            ctx.log(f"WARNING {name}: fit not successful ({fit.message}); values are reported but marked")
        elif not r.reliable:
            ctx.log(f"WARNING {name}: fit converged but is not reliable (see warnings); values are reported but marked")
        for w in r.warnings:
            ctx.log(f"WARNING {name}: {w}")
        if fit.adequate is False:
            ctx.log(f"WARNING {name}: {fit.adequacy_note}")
        model_map = np.asarray(fit.model_values, np.float64).reshape(y.shape)
        panels[name] = {"data": np.asarray(y, np.float64), "model": model_map, "sigma": np.asarray(s, np.float64)}
        if cfg.scan.theta_points:
            with ctx.timings.timed(f"{name}.scan_s"):
                rec["theta_scan"] = theta_scan(cfg, model, truth, cj, y, s, fit)
            panels[name]["scan"] = rec["theta_scan"]
        if cfg.coverage.draws:
            with ctx.timings.timed(f"{name}.coverage_s"):
                rec["coverage"] = coverage(cfg, model, truth, cj, jax.random.fold_in(k, 1), free, noise, init_from=fit.params)
            cv = rec["coverage"]
            ctx.log(f"{name}: coverage over {cv['n_ok']}/{cv['draws']} draws: "
                    + ", ".join(f"{n} {cv['within_1sigma'][n]:.0%} within 1σ (pull sd {cv['pull_sd'][n]:.2f})" for n in free))
        report["materials"][name] = rec
    figure(ctx, cfg, c, panels)
    report["timings_s"] = dict(ctx.timings.values)
    ctx.write_json("fit_beam_spot.json", report)
    return {name: {"fitted": m["fitted"], "stderr": m["stderr"], "success": m["success"], "reliable": m["reliable"],
                   "ambiguous": m["ambiguous"],
                   **({"coverage": m["coverage"]["within_1sigma"]} if "coverage" in m else {})}
            for name, m in report["materials"].items()}


def theta_scan(cfg, model, truth, cj, y, s, fit):
    """χ²(θ) minimised over a Δn grid (other parameters at their fitted/fixed values)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    dn = abs(truth["delta_n"])
    dns = np.linspace(-2 * dn, 2 * dn, cfg.scan.delta_n_points)
    ths = np.linspace(-math.pi / 2, math.pi / 2, cfg.scan.theta_points + 1)[1:]
    base = {k: jnp.asarray(v, cj.dtype) for k, v in fit.params.items()}
    yv, sv = jnp.ravel(y), jnp.ravel(s)

    def chi2(d, t):
        p = dict(base, delta_n=d, axis_theta=t)
        return jnp.sum(((model.fn(p, (cj, cj)) - yv) / sv) ** 2)

    f = jax.jit(jax.vmap(jax.vmap(chi2, (None, 0)), (0, None)))
    grid = np.asarray(f(jnp.asarray(dns, cj.dtype), jnp.asarray(ths, cj.dtype)), np.float64)
    prof = grid.min(0)
    return {"theta_deg": np.degrees(ths).tolist(), "chi2_min_over_delta_n": prof.tolist(),
            "delta_n_at_min": dns[grid.argmin(0)].tolist(), "chi2_best_fit": fit.chi2}


def coverage(cfg, model, truth, cj, key, free, noise, *, init_from):
    """Fraction of 1σ intervals holding the truth over ``draws`` Poisson maps,
    all fitted in one batched compile (lanes started at the best fit of the
    first map; every lane on the same branch)."""
    import jax
    import numpy as np

    from birefjax.fit.batch import fit_batch
    from birefjax.fit.beam_spot import STUCK_SIGMA, synthetic_beam_spot
    from birefjax.fit.params import make_spec
    from birefjax.fit.solve import SolveSettings, default_tolerances

    n = cfg.coverage.draws
    keys = jax.random.split(key, n)
    Y, S = jax.vmap(lambda k: synthetic_beam_spot(k, truth, cj, cj, model=model, **noise))(keys)
    Y, S = Y.reshape(n, -1), S.reshape(n, -1)
    fixed = {k: v for k, v in truth.items() if k not in free}
    spec = make_spec(model.names, free, fixed)
    rtol, atol = default_tolerances(Y.dtype)
    res = fit_batch(model, (cj, cj), Y, S, spec=spec, fixed=fixed, init={k: init_from[k] for k in free},
                    settings=SolveSettings(rtol=rtol, atol=atol), chunk_size=min(cfg.coverage.chunk, n))
    # a lane that "converged" with a remaining GN step > 1σ stopped at a kink, not a minimum
    stuck = res.success & ~(np.asarray(res.optimality) <= STUCK_SIGMA)
    ok = res.success & ~stuck
    out = {"draws": n, "n_ok": int(ok.sum()), "n_stuck": int(stuck.sum()), "time_s": res.time_s, "within_1sigma": {}, "pull_sd": {}, "pull_mean": {},
           "mean_stderr": {}, "sd_of_estimates": {}}
    for k in free:
        v, e = res.params[k][ok], res.stderr[k][ok]
        z = (v - truth[k]) / e
        out["within_1sigma"][k] = float(np.mean(np.abs(z) <= 1))
        out["pull_sd"][k] = float(np.std(z, ddof=1)) if z.size > 1 else float("nan")
        out["pull_mean"][k] = float(np.mean(z))
        out["mean_stderr"][k] = float(np.mean(e))
        out["sd_of_estimates"][k] = float(np.std(v, ddof=1)) if v.size > 1 else float("nan")
    return out


def figure(ctx, cfg, c, panels):
    import numpy as np

    from birefjax.viz import figure as make_figure
    from birefjax.viz import savefig

    h = cfg.grid.half_width
    names = list(panels)
    has_scan = any("scan" in p for p in panels.values())
    ncol = 4 if has_scan else 3
    fig, ax = make_figure(len(names), ncol, figsize=(5.0 * ncol, 4.2 * len(names)), squeeze=False, layout="constrained")
    ext = (-h, h, -h, h)
    for i, name in enumerate(names):
        p = panels[name]
        lo = np.log10(max(p["data"].max(), 1e-30)) - 4
        for j, (key, title) in enumerate((("data", "data"), ("model", "fitted model"))):
            im = ax[i, j].imshow(np.log10(np.maximum(p[key], 1e-30)), extent=ext, origin="lower", cmap="magma", vmin=lo)
            ax[i, j].set_title(f"{name}: log10 {title} (mm⁻²)", fontsize=9)
            fig.colorbar(im, ax=ax[i, j], fraction=0.046)
        z = (p["data"] - p["model"]) / p["sigma"]
        im = ax[i, 2].imshow(z, extent=ext, origin="lower", cmap="RdBu_r", vmin=-4, vmax=4)
        ax[i, 2].set_title(f"{name}: (data − model)/σ", fontsize=9)
        fig.colorbar(im, ax=ax[i, 2], fraction=0.046)
        for j in range(3):
            ax[i, j].set_xlabel("x (mm)")
            ax[i, j].set_ylabel("y (mm)")
        if has_scan and "scan" in p:
            sc = p["scan"]
            a = ax[i, 3]
            a.semilogy(sc["theta_deg"], np.maximum(np.asarray(sc["chi2_min_over_delta_n"]) - sc["chi2_best_fit"], 1e-2) + 1, "o-", ms=3)
            a.axvline(cfg.truth.axis_theta_deg, color="k", ls=":", label="true tilt")
            a.set_xlabel("axis tilt θ (deg)")
            a.set_ylabel("1 + χ²(θ) − χ²_fit")
            a.set_title(f"{name}: tilt scan (Δn minimised on a grid)", fontsize=9)
            a.legend(fontsize=7)
    savefig(fig, ctx.path("fit_beam_spot.png"))
