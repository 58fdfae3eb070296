"""Bias of diffusion-profile fits against Monte Carlo ground truth, per model and albedo.

For each reduced albedo α′ a semi-infinite slab (σt′ = ``sigma_t_prime``,
HG ``g``, index ``eta``, normal pencil beam) is simulated with
``birefjax.montecarlo.simulate_slab``; its radial profile R(r) ± σ over
``r_fit_min ≤ r ≤ r_fit_max`` is fitted with each profile model (free σa, σs′;
η fixed at the truth) by ``birefjax.fit.fit_profile``. Reported per model and
α′: the relative bias (fit − truth)/truth in σa and σs′, the fit's own
standard errors (statistical, from the MC noise), χ²_red (model adequacy) and
the result flags; both for the full MC profile and for the multiple-scattering
part only (MC total minus its single-scattering tally;
the MC profiles, per incident photon, are divided by 1 − R_specular to be per
entering power like the models; ``pbd_total``, which
models single scattering too, only against the total), and for each window
of radii in ``fit_ranges`` (all radii, and r ≥ 1 transport mean free path as
spatially resolved measurements usually do).
Each model is averaged over the MC annuli (``annulus_average``, default on:
``fit_profile(..., r_edges=...)``), as the MC tallies are annulus means.

Outputs: ``fit_bias.json`` and ``fit_bias.md`` (markdown table).
"""

import dataclasses
import itertools

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BiasSection:
    """Monte Carlo and fit settings."""

    albedos: tuple[float, ...] = param((0.5, 0.8, 0.9, 0.95, 0.99), doc="reduced albedos α′ = σs′/σt′", gt=0, lt=1, nonempty=True)
    sigma_t_prime: float = param(1.0, doc="reduced extinction σt′ (sets the length unit)", unit="mm^-1", gt=0)
    g: float = param(0.0, doc="HG mean cosine of the MC medium (σs = σs′/(1−g))", abs_lt=1)
    eta: float = param(1.3, doc="relative index of the slab (matched to the fit's fixed η)", gt=0)
    n_photons: int = param(100_000, doc="photons per albedo", ge=100)
    n_bins: int = param(30, doc="log-spaced radial annuli", ge=4)
    r_min: float = param(0.05, doc="inner edge of the first annulus", unit="mm", gt=0)
    r_max: float = param(10.0, doc="outer edge of the last annulus", unit="mm", gt=0)
    fit_ranges: tuple[tuple[float, float], ...] = param(((0.0, 10.0), (1.0, 10.0)), doc="[r_lo, r_hi] windows of annulus centres fitted", unit="mm", ge=0, nonempty=True)
    models: tuple[str, ...] = param(("dipole", "better_dipole", "pbd", "pbd_total"), doc="profile models (dipole, better_dipole, pbd, pbd_total, mc_table, mc_table_total; g and eta fixed to the setup)", nonempty=True)
    annulus_average: bool = param(True, doc="fit each model averaged over the MC annuli (fit_profile r_edges=, 4 Gauss-Legendre nodes per annulus in ln r); false: the model at each annulus' geometric centre (biased by the bins' width: sigma_a +2.4 % at albedo' 0.99 for 30 bins over 0.05-10 mm)")


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bias: BiasSection = section(BiasSection)


SMOKE = {"bias.albedos": [0.9], "bias.n_photons": 3000, "bias.n_bins": 16, "bias.models": ["dipole"], "bias.fit_ranges": [[0.0, 10.0]]}


def _table(rows) -> str:
    head = ("| model | α′ | data | r range (mm) | σa bias | ±stat | σs′ bias | ±stat | χ²_red | result |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n")
    body = ""
    for r in rows:
        body += (f"| {r['model']} | {r['albedo']:.3g} | {r['data']} | {r['r_range'][0]:g}–{r['r_range'][1]:g} | {100 * r['bias_sigma_a']:+.1f} % | {100 * r['rel_stderr_sigma_a']:.1f} % "
                 f"| {100 * r['bias_sigma_s_prime']:+.1f} % | {100 * r['rel_stderr_sigma_s_prime']:.1f} % | {r['reduced_chi2']:.3g} "
                 f"| {'ok' if r['success'] else r['message'] + (' (at bound)' if r['stopped_at_bound'] else '')} |\n")
    return head + body


def run(cfg, ctx):
    import jax
    import numpy as np

    from birefjax.fit import fit_profile
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab

    b = cfg.bias
    edges = np.geomspace(b.r_min, b.r_max, b.n_bins + 1)
    centres = np.sqrt(edges[1:] * edges[:-1])
    rows, mc = [], []
    for i, alpha in enumerate(ctx.progress(b.albedos, desc="albedos")):
        ssp = alpha * b.sigma_t_prime
        sa = (1 - alpha) * b.sigma_t_prime
        with ctx.timings.timed("montecarlo.wall_s"):
            res = simulate_slab(jax.random.key(cfg.seed + i), Medium(sa, ssp / (1 - b.g), b.g, n_o=b.eta), n_photons=b.n_photons,
                                thickness=float("inf"), r_edges=edges)
        # MC tallies are per incident photon; the diffusion profiles are per unit
        # power that entered the slab: divide by the transmitted fraction 1 − R_spec.
        enter = 1.0 - float(res.specular)
        tot = (np.asarray(res.profile_values) / enter, np.asarray(res.profile_errors) / enter)
        single = (np.asarray(res.single_profile_values) / enter, np.asarray(res.single_profile_errors) / enter)
        multi = (tot[0] - single[0], np.sqrt(tot[1] ** 2 + single[1] ** 2))
        mc.append({"albedo": alpha, "specular": float(res.specular), "sigma_a": sa, "sigma_s_prime": ssp, "total_reflectance": float(res.total_reflectance),
                   "total_reflectance_stderr": float(res.total_reflectance_stderr), "r_mm": centres.tolist(),
                   "profile": tot[0].tolist(), "profile_errors": tot[1].tolist(), "single_profile": single[0].tolist()})
        for (r_lo, r_hi), (data_name, (y, s)), model in itertools.product(
            b.fit_ranges, (("MC total", tot), ("MC multiple", multi)), b.models
        ):
            if model in ("pbd_total", "mc_table_total") and data_name != "MC total":
                continue  # it models the single-scattering part too
            keep = (centres >= r_lo) & (centres <= r_hi) & (y > 0) & (s > 0)
            fixed = {"eta": b.eta, "g": b.g} if model in ("pbd_total", "mc_table", "mc_table_total") else {"eta": b.eta}
            # a mask (not a slice) keeps one array shape: one compile per model
            f = fit_profile(centres, np.where(keep, y, 0.0), np.where(keep, s, 1.0), model=model, fixed=fixed, mask=keep,
                            r_edges=edges if b.annulus_average else None)
            ctx.timings.add("fit.wall_s", f.time_s)
            rows.append({
                "model": model, "albedo": alpha, "data": data_name, "r_range": [r_lo, r_hi], "n_points": int(keep.sum()),
                "sigma_a_fit": f.params["sigma_a"], "sigma_s_prime_fit": f.params["sigma_s_prime"],
                "bias_sigma_a": f.params["sigma_a"] / sa - 1, "bias_sigma_s_prime": f.params["sigma_s_prime"] / ssp - 1,
                "rel_stderr_sigma_a": f.stderr["sigma_a"] / sa, "rel_stderr_sigma_s_prime": f.stderr["sigma_s_prime"] / ssp,
                "reduced_chi2": f.reduced_chi2, "success": f.success, "message": f.message,
                "stopped_at_bound": f.stopped_at_bound, "steps": f.steps,
                "adequate": f.adequate, "chi2_p_value": f.p_value,
            })
            ctx.log(f"α′={alpha:.3g} r∈[{r_lo:g},{r_hi:g}] {data_name:11s} {model}: σa {100 * rows[-1]['bias_sigma_a']:+.1f} %, "
                    f"σs′ {100 * rows[-1]['bias_sigma_s_prime']:+.1f} %, χ²_red {f.reduced_chi2:.3g}"
                    + ("" if f.adequate is not False else " (model does not describe the data: errors are not the uncertainty)"))
    setup = {k: getattr(b, k) for k in ("sigma_t_prime", "g", "eta", "n_photons")}
    md = (f"Fit bias vs Monte Carlo (semi-infinite slab, normal pencil beam; {setup}).\n"
          "bias = fit/truth − 1; ±stat = the fit's standard error from the MC noise.\n\n" + _table(rows))
    ctx.write_text("fit_bias.md", md)
    out = {"setup": setup, "rows": rows, "montecarlo": mc}
    ctx.write_json("fit_bias.json", out)
    return {"rows": [{k: r[k] for k in ("model", "albedo", "data", "bias_sigma_a", "bias_sigma_s_prime", "reduced_chi2", "success")} for r in rows]}
