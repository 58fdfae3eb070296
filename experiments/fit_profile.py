"""Fit a radial reflectance profile (file or synthetic) → material TOML, report, plots.

Data: ``[data].path`` (CSV ``r_mm, R_per_mm2[, sigma_per_mm2]`` or ``.npz``;
relative to the config file), a beam-spot image (``.exr`` channel, 8/16-bit
``.png``, ``.tif``) averaged over annuli around the beam-entry point (the
other ``[data]`` keys: pixel size, entry point or centroid, dark frame,
saturation mask, noise model, ``scale`` to mm⁻²; ``birefjax.fit.spot_image``),
or, when it is empty, a synthetic profile from ``[synthetic]`` (any
registered model, Gaussian or Poisson noise). ``birefjax check`` reads and
validates the data file (``check_inputs``) before anything compiles.

Outputs in the run directory:

- ``fitted_medium.toml``: a ``[medium]`` table (birefjax.scene
  ``MediumConfig``) that a render config can include as it is;
- ``fit_report.json``: values, standard errors, covariance, correlations,
  χ²_red, result code and message, steps, time, bound flags (+ bootstrap /
  profile likelihood when asked for);
- ``fit.png``: data with error bars and the model (log–log), and the
  normalised residuals; ``profile.csv``: the data that were fitted.

A fit that failed or stopped at a bound is written as such (``success =
false`` in the report, a warning line in the log); the values are still
written, marked, so they can be inspected. A fit whose χ² is improbable for
its degrees of freedom (``adequate = false``: χ² p-value < 1e-3, with σ) is
marked in the log line, the report and the TOML header: the model does not
describe the data and its standard errors are not the parameters'
uncertainty (try the tabulated transport model, ``model = "mc_table_total"``).
"""

import dataclasses

from birefjax.config import ExperimentConfig, param, section
from birefjax.fit import SpotImageConfig


@dataclasses.dataclass(frozen=True)
class DataSection(SpotImageConfig):
    """Where the profile comes from: a profile file, a beam-spot image (with its calibration), or nothing (synthetic)."""

    path: str = param("", doc="profile (.csv/.npz) or beam-spot image (.exr/.png/.tif/.tiff), relative to the config; empty → synthetic")
    r_min_mm: float = param(0.0, doc="image: inner edge of the first annulus (0: one pixel)", unit="mm", ge=0)
    r_max_mm: float = param(0.0, doc="image: outer edge of the last annulus (0: the largest circle inside the map)", unit="mm", ge=0)
    annuli: int = param(24, doc="image: number of annuli, log-spaced edges (annuli with < 2 pixels are dropped)", ge=2)


@dataclasses.dataclass(frozen=True)
class SyntheticSection:
    """Synthetic profile used when data.path is empty."""

    model: str = param("dipole", doc="forward model that makes the data")
    sigma_a: float = param(0.032, doc="true absorption coefficient", unit="mm^-1", gt=0)
    sigma_s_prime: float = param(0.74, doc="true reduced scattering coefficient", unit="mm^-1", gt=0)
    eta: float = param(1.3, doc="true relative index", gt=0)
    r_min: float = param(0.1, doc="first radius (log-spaced grid)", unit="mm", gt=0)
    r_max: float = param(20.0, doc="last radius", unit="mm", gt=0)
    n_points: int = param(40, doc="number of radii", ge=4)
    noise: str = param("gaussian", doc="gaussian | poisson | none")
    rel_sigma: float = param(0.02, doc="relative σ per point (gaussian/none)", gt=0)
    photons: float = param(1e7, doc="incident photons (poisson)", gt=0)

    def validate(self):
        if self.noise not in ("gaussian", "poisson", "none"):
            return "noise", f"must be gaussian, poisson or none, got {self.noise!r}"
        if not self.r_max > self.r_min:
            return "r_max", "must be > r_min"
        return None


@dataclasses.dataclass(frozen=True)
class FitSection:
    """What is fitted and how."""

    model: str = param("dipole", doc="forward model fitted (dipole, a birefjax.scatter.profile name, pbd_total, or the transport-exact tables mc_table_total / mc_table with g, eta in fixed)")
    free: tuple[str, ...] = param(("sigma_a", "sigma_s_prime"), doc="free parameters", nonempty=True)
    fixed: dict[str, float] = param(factory=lambda: {"eta": 1.3}, doc="known parameter values, e.g. {eta = 1.3}")
    init: dict[str, float] = param(factory=dict, doc="start values (default: closed-form inversion)")
    bounds: dict[str, list] = param(factory=dict, doc="name = [lo, hi] bounds on free parameters")
    solver: str = param("lm", doc="lm | gauss_newton | dogleg | bfgs")
    max_steps: int = param(256, doc="solver step limit", ge=1)
    use_sigma: bool = param(True, doc="weight by the data's σ (false: relative weights)")
    bootstrap: int = param(0, doc="bootstrap replicas (0 = off)", ge=0)
    profile_param: str = param("", doc="parameter for a profile-likelihood scan (empty = off)")
    profile_points: int = param(21, doc="points of the profile-likelihood scan", ge=5)


@dataclasses.dataclass(frozen=True)
class MaterialOut:
    """Values not fitted here that the written [medium] table needs."""

    g: float = param(0.0, doc="HG mean cosine for σs = σs′/(1−g)", abs_lt=1)
    delta_n: float = param(0.0, doc="birefringence written to the material", gt=-1, lt=1)
    n_outside: float = param(1.0, doc="outside index (n_o = eta·n_outside)", gt=0)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    data: DataSection = section(DataSection)
    synthetic: SyntheticSection = section(SyntheticSection)
    fit: FitSection = section(FitSection)
    material: MaterialOut = section(MaterialOut)


SMOKE = {"synthetic.n_points": 24, "fit.profile_param": ""}


def load_data(cfg, config_path):
    """``(Profile, BeamSpot or None)`` of ``[data].path``: a profile file as it
    is, or an image's radial average (:func:`birefjax.fit.radial_average`)."""
    import numpy as np

    from birefjax import fit as F
    from birefjax.errors import InputError
    from birefjax.io import is_image_path

    d = cfg.data
    path = F.spot_image.resolve_path(d.path, config_path)
    if not is_image_path(path):
        return F.load_profile(path), None
    spot = F.load_spot_image(d, config_path)
    pitch = min(abs(spot.x_mm[1] - spot.x_mm[0]), abs(spot.y_mm[1] - spot.y_mm[0]))
    r_max = d.r_max_mm or min(abs(spot.x_mm[0]), abs(spot.x_mm[-1]), abs(spot.y_mm[0]), abs(spot.y_mm[-1]))
    r_min = d.r_min_mm or pitch
    if not r_max > r_min:
        raise InputError(f"annuli from {r_min:g} to {r_max:g} mm: r_max must exceed r_min (the map reaches "
                         f"{r_max:g} mm from the entry point)", path=config_path, key="data.r_max_mm")
    return F.radial_average(spot, np.geomspace(r_min, r_max, d.annuli + 1)), spot


def check_inputs(cfg, config_path):
    """Read and validate the data file (profile or image) before anything compiles."""
    if cfg.data.path:
        load_data(cfg, config_path)


def _medium_table(params: dict, cfg) -> dict:
    m = cfg.material
    eta = float(params.get("eta", 1.3))
    ssp = float(params["sigma_s_prime"])
    g = float(params.get("g", m.g))  # the model's g (fitted or fixed) when it has one
    return {
        "sigma_a": [float(params["sigma_a"])],
        "sigma_s": [ssp / (1 - g)],
        "g": g,
        "n_o": eta * m.n_outside,
        "delta_n": m.delta_n,
        "optic_axis": [0.0, 0.0, 1.0],
        "n_outside": m.n_outside,
    }


PARAM_UNITS = {"sigma_a": "mm⁻¹", "sigma_s_prime": "mm⁻¹", "sigma_s": "mm⁻¹", "sigma_t": "mm⁻¹"}
PARAM_SYMBOLS = {"sigma_a": "σa", "sigma_s_prime": "σs′", "sigma_s": "σs", "sigma_t": "σt", "eta": "η", "g": "g"}


def fit_title(res, model: str, truth: dict | None) -> str:
    """fit.png's title: each free parameter as value ± σ with its unit (and
    the truth of a synthetic run), χ²_red, and the verdict in words."""
    parts = []
    for n in res.free:
        unit = PARAM_UNITS.get(n, "")
        t = f" (truth {truth[n]:.4g})" if truth and n in truth else ""
        parts.append(f"{PARAM_SYMBOLS.get(n, n)} = {res.params[n]:.4g} ± {res.stderr[n]:.2g}{' ' + unit if unit else ''}{t}")
    verdict = "fit ok" if res.success else f"FIT NOT OK: {res.why_not}"
    if res.adequate is False:
        verdict += f"; MODEL INADEQUATE (χ² p = {res.p_value:.2g}: errors are not the uncertainty)"
    fixed = ", ".join(f"{PARAM_SYMBOLS.get(k, k)} = {v:.4g}" for k, v in res.params.items() if k not in res.free)
    return (f"model {model}: " + "; ".join(parts) + f"\nχ²_red = {res.reduced_chi2:.3g} ({res.dof} dof); {verdict}"
            + (f"\nfixed: {fixed}" if fixed else ""))


def _plot(path, r, y, s, f, title, meta, likelihood=None):
    """fit.png: data and model on log axes (non-positive data, which a log
    axis cannot show, are marked at the bottom and counted in the legend),
    residuals, and the profile-likelihood scan Δχ²(value) when one was run."""
    import textwrap

    import numpy as np

    from birefjax.viz import figure, plain_log_ticks, savefig

    rows = 3 if likelihood else 2
    fig, axes = figure(rows, 1, figsize=(6.4, 8.4 if likelihood else 6.4), layout="constrained",
                       gridspec_kw={"height_ratios": [3, 1, 1.6][:rows]})
    a0, a1 = axes[0], axes[1]
    a1.sharex(a0)
    pos = y > 0
    if s is not None:
        a0.errorbar(r[pos], y[pos], yerr=s[pos], fmt="o", ms=3, label="data")
    else:
        a0.plot(r[pos], y[pos], "o", ms=3, label="data")
    a0.plot(r, f, "-", label="model")
    a0.set_xscale("log")
    a0.set_yscale("log")
    if not pos.all():
        floor = a0.get_ylim()[0]
        a0.plot(r[~pos], np.full((~pos).sum(), floor), "v", color="C3", ms=5, clip_on=False,
                label=f"{int((~pos).sum())} data ≤ 0 (not on a log axis; in the residuals)")
    a0.set_ylabel("R(r)  [mm⁻²]")
    a0.set_title("\n".join(textwrap.fill(line, 95) for line in title.splitlines()), fontsize=7.5)
    a0.legend(fontsize=7)
    res = (y - f) / (s if s is not None else np.abs(f))
    a1.axhline(0, color="k", lw=0.5)
    a1.plot(r, res, "o", ms=3)
    a1.set_xscale("log")
    a1.set_xlabel("r  [mm]")
    a1.set_ylabel("(data − model)/σ" if s is not None else "(data − model)/model", fontsize=8)
    plain_log_ticks(a1, "x")
    if likelihood:
        a2 = axes[2]
        v = np.asarray(likelihood["values"], np.float64)
        c = np.asarray(likelihood["chi2"], np.float64)
        name = likelihood["param"]
        a2.plot(v, c - np.nanmin(c), "o-", ms=3, label="profile likelihood (others refitted)")
        a2.axhline(1.0, color="gray", ls=":", label="Δχ² = 1 (68 % for one parameter)")
        for k in ("lo", "hi"):
            if np.isfinite(likelihood.get(k, np.nan)):
                a2.axvline(likelihood[k], color="C3", lw=0.7)
        unit = PARAM_UNITS.get(name, "")
        a2.set_xlabel(f"{PARAM_SYMBOLS.get(name, name)}{'  [' + unit + ']' if unit else ''}")
        a2.set_ylabel("χ² − min χ²")
        a2.legend(fontsize=7)
    savefig(fig, path, metadata=meta)


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import fit as F

    fc = cfg.fit
    spot = None
    if cfg.data.path:
        prof, spot = load_data(cfg, ctx.config_path)
        source = prof.source
        truth = None
    else:
        prof, source, truth = synthetic_data(cfg)
    F.save_profile_csv(ctx.path("profile.csv"), prof)
    sigma = prof.sigma if fc.use_sigma else None
    if fc.use_sigma and prof.sigma is None:
        ctx.log("fit_profile: the data have no sigma column; using relative weights")
    bounds = {k: tuple(v) for k, v in fc.bounds.items()}
    dt = jnp.zeros(()).dtype
    res = F.fit_profile(jnp.asarray(prof.r_mm, dt), jnp.asarray(prof.R, dt), None if sigma is None else jnp.asarray(sigma, dt),
                        model=fc.model, free=fc.free, fixed=fc.fixed, init=fc.init or None, bounds=bounds or None,
                        solver=fc.solver, max_steps=fc.max_steps, path=source)
    ctx.timings.add("fit.wall_s", res.time_s)  # compile included (one fit)
    report = res.summary()
    report["source"] = source
    report["truth"] = truth
    if spot is not None:
        report["image"] = spot.meta
    if not res.success:
        ctx.log(f"fit_profile: WARNING fit not successful ({res.why_not}); values are written but marked success=false")
    if res.adequate is False:
        ctx.log(f"fit_profile: WARNING {res.adequacy_note}; values are written but marked adequate=false")
    if fc.bootstrap:
        report["bootstrap"] = F.bootstrap(prof.r_mm, prof.R, sigma, key=jax.random.key(cfg.seed + 1), n_boot=fc.bootstrap,
                                          model=fc.model, free=fc.free, fixed=fc.fixed, solver=fc.solver)
    if fc.profile_param:
        report["profile_likelihood"] = profile_scan(cfg, prof, sigma, res)
    ctx.write_json("fit_report.json", report)
    medium = _medium_table(res.params, cfg)
    ctx.write_text("fitted_medium.toml", F.fitted_medium_toml(medium, res, experiment="fit_profile", model=fc.model))
    if sigma is not None and res.model_noise is not None:  # σ as fitted: the model's own noise added
        sigma = np.sqrt(np.asarray(sigma, np.float64) ** 2 + (res.model_noise * np.abs(prof.R)) ** 2)
    _plot(ctx.path("fit.png"), np.asarray(prof.r_mm), np.asarray(prof.R), sigma, np.asarray(res.model_values),
          fit_title(res, fc.model, truth), {"source": source}, report.get("profile_likelihood"))
    ctx.log(f"fit_profile: {res!r}")
    return {"success": res.success, "adequate": res.adequate, "params": report["params"], "stderr": report["stderr"],
            "reduced_chi2": res.reduced_chi2, "message": res.message, "steps": res.steps}


def synthetic_data(cfg):
    """``[synthetic]``: a noisy profile of the model at known values →
    ``(Profile, source, truth)`` (Poisson: empty bins dropped)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import fit as F

    sc = cfg.synthetic
    r = jnp.geomspace(sc.r_min, sc.r_max, sc.n_points)
    truth = {"sigma_a": sc.sigma_a, "sigma_s_prime": sc.sigma_s_prime, "eta": sc.eta}
    y, s = F.synthetic_profile(jax.random.key(cfg.seed), sc.model, truth, r, noise=sc.noise,
                               rel_sigma=sc.rel_sigma, photons=sc.photons)
    if sc.noise == "poisson":
        keep = np.asarray(y) > 0
        r, y, s = r[keep], y[keep], s[keep]
    prof = F.validate_profile(np.asarray(r), np.asarray(y), np.asarray(s), path="<synthetic>")
    return prof, f"synthetic {sc.model} {truth} noise={sc.noise}", truth


def profile_scan(cfg, prof, sigma, res):
    """χ² profile of ``fit.profile_param`` over ±3σ of its fitted value (the
    other free parameters refitted at each point)."""
    import numpy as np

    from birefjax import fit as F
    from birefjax.errors import InputError

    fc = cfg.fit
    name = fc.profile_param
    if name not in fc.free:
        raise InputError(f"{name!r} is not a free parameter", key="fit.profile_param")
    v0, e0 = res.params[name], res.stderr[name]
    grid = np.linspace(v0 - 3 * e0, v0 + 3 * e0, fc.profile_points)
    grid = grid[grid > 0]
    pl = F.profile_likelihood(prof.r_mm, prof.R, sigma, name, grid, model=fc.model, free=fc.free, fixed=fc.fixed,
                              solver=fc.solver)
    return {"param": name, "values": pl["values"].tolist(), "chi2": np.asarray(pl["chi2"]).tolist(),
            "lo": pl["lo"], "best": pl["best"], "hi": pl["hi"]}
