"""Benchmark: 10,000 dipole profiles fitted in one call vs scipy least_squares in a loop.

Synthetic profiles of the classical dipole (σa log-uniform, σs′ log-uniform,
η = 1.3, Gaussian noise of `rel_sigma`) on one radial grid. Fitted by
``birefjax.fit.fit_profiles`` in three ways, each compiled once (compile time
reported apart, run time = the fastest of ``bench.repeats`` further calls,
the median beside it: the shared machine's load moves single calls by ×2):

- ``vmap_lm``: one vmapped optimistix LM over all lanes (QR), every lane runs
  to the slowest;
- ``chunked_lm``: ``lax.map`` over vmapped chunks, normal-equation Cholesky,
  with lane compaction (``bench.compaction`` = k: once ≤ 1/k of a chunk's
  lanes still iterate they continue in chunks k× smaller; 0: each chunk runs
  to its slowest lane, the behaviour before compaction);
- ``fast``: the same chunks, undamped Gauss–Newton capped at ``fast_steps``
  first, then LM on the lanes that did not succeed.

Other models (``bench.models``) are timed with ``chunked_lm`` on the same
dipole profiles, or with ``bench.own_data`` on profiles synthesised by each
model itself (same parameters and noise), and reported as a ratio to the
dipole's fits/s of the same run (its entry in ``models`` when listed first,
else ``chunked_lm``), with their step counts
(without compaction a chunk runs until its slowest lane has converged).

Baseline, same run: ``scipy.optimize.least_squares(method="lm")`` in a Python
loop over a subset of the profiles (extrapolated to fits/s, stated), on a
NumPy evaluation of the same dipole formula (its agreement with
``birefjax.scatter.dipole_profile`` is checked and reported), from the same
closed-form starts.
"""

import dataclasses
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Problem size and solver knobs."""

    n_profiles: int = param(10000, doc="profiles in the batch", ge=1)
    n_points: int = param(40, doc="radial samples per profile", ge=4)
    r_min: float = param(0.05, doc="smallest radius (log-spaced grid)", unit="mm", gt=0)
    r_max: float = param(20.0, doc="largest radius", unit="mm", gt=0)
    sigma_a_range: tuple[float, float] = param((0.003, 0.3), doc="σa drawn log-uniform in this range", unit="mm^-1", gt=0)
    sigma_s_prime_range: tuple[float, float] = param((0.5, 3.0), doc="σs′ drawn log-uniform in this range", unit="mm^-1", gt=0)
    eta: float = param(1.3, doc="relative index (fixed)", gt=0)
    rel_sigma: float = param(0.02, doc="relative Gaussian noise per point", gt=0)
    chunk_size: int = param(1024, doc="lanes per vmapped chunk (lax.map over chunks)", ge=1)
    fast_steps: int = param(8, doc="Gauss–Newton step cap of the fast pass", ge=1)
    compaction: int = param(8, doc="lane compaction of chunked_lm/fast (fit_profiles' compaction): a chunk hands its lanes still iterating on to chunks this many times smaller once they are ≤ 1/compaction of it; 0: none, every chunk runs to its slowest lane", ge=0)
    repeats: int = param(5, doc="timed calls after the compiling one; run time = the fastest (median also reported)", ge=1)
    scipy_subset: int = param(200, doc="profiles fitted by the scipy loop (then extrapolated)", ge=1)
    modes: tuple[str, ...] = param(("vmap_lm", "chunked_lm", "fast"), doc="which JAX variants to time (vmap_lm, chunked_lm, fast)", nonempty=True)
    own_data: bool = param(False, doc="fit each of `models` to profiles synthesised by that model itself (same σa, σs′, noise) instead of the dipole's profiles, which a transport model describes only at χ²_red of hundreds")
    models: tuple[str, ...] = param((), doc="other fit models timed against the dipole on the same data (chunked_lm, g = 0 fixed), e.g. [\"mc_table_total\"] (hundreds of fits/s: use n_profiles ≈ 1024)")

    def validate(self):
        bad = [m for m in self.modes if m not in ("vmap_lm", "chunked_lm", "fast")]
        if bad:
            return ("modes", f"unknown mode {bad[0]!r}")
        return ("compaction", "must be 0 (none) or ≥ 2") if self.compaction == 1 else None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.repeats": 1, "bench.n_profiles": 64, "bench.scipy_subset": 8, "bench.chunk_size": 32, "bench.modes": ["fast"], "bench.fast_steps": 20,
         "bench.models": []}


def _numpy_dipole(r, sigma_a, sigma_s_prime, eta):
    """Baseline twin of the dipole (Jensen 2001, Egan–Hilgeman F_dr), NumPy.

    Only for the scipy loop; checked against ``birefjax.scatter.dipole_profile``
    in the run."""
    import numpy as np

    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    A = (1 + fdr) / (1 - fdr)
    st = sigma_a + sigma_s_prime
    alpha = sigma_s_prime / st
    s_tr = np.sqrt(3 * sigma_a * st)
    zr = 1 / st
    zv = zr * (1 + 4 * A / 3)
    dr = np.sqrt(r * r + zr * zr)
    dv = np.sqrt(r * r + zv * zv)
    return alpha / (4 * np.pi) * (
        zr * (1 + s_tr * dr) * np.exp(-s_tr * dr) / dr**3 + zv * (1 + s_tr * dv) * np.exp(-s_tr * dv) / dv**3
    )


def run(cfg, ctx):
    b = cfg.bench
    data = synthetic_set(cfg)
    modes = {
        "vmap_lm": dict(chunk_size=b.n_profiles, linear_solver="qr", compaction=None),
        "chunked_lm": dict(chunk_size=b.chunk_size, linear_solver="cholesky", compaction=b.compaction or None),
        "fast": dict(chunk_size=b.chunk_size, linear_solver="cholesky", fast_steps=b.fast_steps, compaction=b.compaction or None),
    }
    modes = {k: v for k, v in modes.items() if k in b.modes}
    out = {"n_profiles": b.n_profiles, "n_points": b.n_points, "dtype": str(data["rj"].dtype), "modes": {}}
    results = time_modes(cfg, ctx, data, modes, out)
    out["models"] = time_models(cfg, ctx, data, modes, out)
    scipy_baseline(cfg, ctx, data, results, out)
    ctx.write_json("bench_fit.json", out)
    return out


def synthetic_set(cfg):
    """B dipole profiles with log-uniform σa, σs′ (noise ``rel_sigma``): the shared data of every mode."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.fit import synthetic_profile

    b = cfg.bench
    B = b.n_profiles
    rng = np.random.default_rng(cfg.seed)
    lo, hi = np.log(b.sigma_a_range)
    sa = np.exp(rng.uniform(lo, hi, B))
    lo, hi = np.log(b.sigma_s_prime_range)
    ssp = np.exp(rng.uniform(lo, hi, B))
    r = np.geomspace(b.r_min, b.r_max, b.n_points)
    rj = jnp.asarray(r)
    dtype = rj.dtype
    keys = jax.random.split(jax.random.key(cfg.seed), B)
    gen = jax.jit(jax.vmap(lambda k, a, s: synthetic_profile(k, "dipole", {"sigma_a": a, "sigma_s_prime": s, "eta": b.eta}, rj, rel_sigma=b.rel_sigma)))
    Y, S = gen(keys, jnp.asarray(sa, dtype), jnp.asarray(ssp, dtype))
    Y, S = jax.block_until_ready((Y, S))
    return {"sa": sa, "ssp": ssp, "r": r, "rj": rj, "keys": keys, "Y": Y, "S": S}


def _timed_fits(cfg, *args, **kw):
    """(result, compile s, fastest run s, median run s): one compiling call, then `repeats` timed ones."""
    import numpy as np

    from birefjax.fit import fit_profiles

    t0 = time.perf_counter()
    fit_profiles(*args, **kw)
    first = time.perf_counter() - t0
    runs = [fit_profiles(*args, **kw) for _ in range(cfg.bench.repeats)]
    ts = [r.time_s for r in runs]
    return runs[int(np.argmin(ts))], max(first - min(ts), 0.0), min(ts), float(np.median(ts))


def time_modes(cfg, ctx, data, modes, out):
    """The dipole fits of every batch mode (out["modes"]); returns the results per mode."""
    import numpy as np

    b = cfg.bench
    B = b.n_profiles
    results = {}
    for name, kw in modes.items():
        res, comp, run_s, run_med = _timed_fits(cfg, data["rj"], data["Y"], data["S"], fixed={"eta": b.eta}, **kw)
        results[name] = res
        pull = (res.params["sigma_a"] - data["sa"]) / res.stderr["sigma_a"]
        m = {
            "compile_s": comp,
            "run_s": run_s,
            "run_median_s": run_med,
            "fits_per_s": B / run_s,
            "success_fraction": float(res.success.mean()),
            "steps_median": float(np.median(res.steps)),
            "steps_max": int(res.steps.max()),
            "n_fallback": int(res.n_fallback),
            "pull_sd_sigma_a": float(np.std(pull[res.success])),
            **{k: v for k, v in kw.items()},
        }
        ctx.timings.add(f"{name}.compile_s", m["compile_s"])
        ctx.timings.add(f"{name}.run_s", m["run_s"])
        out["modes"][name] = m
        ctx.log(f"{name:11s} compile {m['compile_s']:.1f} s, run {m['run_s']:.3f} s (median {run_med:.3f}), {m['fits_per_s']:.0f} fits/s, "
                f"success {m['success_fraction']:.4f}, steps med/max {m['steps_median']:.0f}/{m['steps_max']}")
    return results


def time_models(cfg, ctx, data, modes, out):
    """Other models (e.g. the Monte Carlo table) on the same data, same mode,
    as a ratio to the dipole's fits/s in this run: the "dipole" of `models`
    when it is listed before them (timed the same way, just before), else
    the chunked_lm mode (timed first after its compile, which on this
    machine has run up to ×3 slower than the same fit timed again)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.fit import synthetic_profile

    b = cfg.bench
    B, rj, dtype = b.n_profiles, data["rj"], data["rj"].dtype
    base = out["modes"].get("chunked_lm") or next(iter(out["modes"].values()))
    models = {}
    for model in b.models:
        kw = dict(modes.get("chunked_lm", next(iter(modes.values()))))
        fixed = {"eta": b.eta, "g": 0.0} if model.startswith("mc_table") else {"eta": b.eta}
        Ym, Sm = data["Y"], data["S"]
        if b.own_data:
            own = jax.jit(jax.vmap(lambda k, a, s, model=model, fixed=fixed: synthetic_profile(
                k, model, {"sigma_a": a, "sigma_s_prime": s, **fixed}, rj, rel_sigma=b.rel_sigma)))
            Ym, Sm = jax.block_until_ready(own(data["keys"], jnp.asarray(data["sa"], dtype), jnp.asarray(data["ssp"], dtype)))
        res, comp, run_s, run_med = _timed_fits(cfg, rj, Ym, Sm, fixed=fixed, model=model, **kw)
        m = {"compile_s": comp, "run_s": run_s, "run_median_s": run_med, "fits_per_s": B / run_s,
             "ratio_to_dipole": (B / run_s) / base["fits_per_s"], "success_fraction": float(res.success.mean()),
             "steps_median": float(np.median(res.steps)), "steps_max": int(np.max(res.steps)),
             "median_reduced_chi2": float(np.nanmedian(res.reduced_chi2)), "own_data": bool(b.own_data)}
        models[model] = m
        if model == "dipole":
            base = m
        ctx.timings.add(f"{model}.compile_s", m["compile_s"])
        ctx.timings.add(f"{model}.run_s", m["run_s"])
        ctx.log(f"{model:15s} compile {m['compile_s']:.1f} s, run {m['run_s']:.3f} s (median {run_med:.3f}), {m['fits_per_s']:.0f} fits/s "
                f"= {m['ratio_to_dipole']:.2f}× the dipole's, success {m['success_fraction']:.4f}, "
                f"steps med/max {m['steps_median']:.0f}/{m['steps_max']}, χ²_red median {m['median_reduced_chi2']:.3g}")
    return models


def scipy_baseline(cfg, ctx, data, results, out):
    """scipy's MINPACK LM on a subset, same data and starts (out["scipy"]) and
    each mode's speed-up and agreement against it."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import scipy.optimize

    from birefjax.scatter import dipole_profile

    b = cfg.bench
    B, r, sa, ssp = b.n_profiles, data["r"], data["sa"], data["ssp"]
    n_sp = min(b.scipy_subset, B)
    idx = np.linspace(0, B - 1, n_sp).astype(int)
    start = next(iter(results.values())).start
    twin_err = float(np.max(np.abs(_numpy_dipole(r, sa[0], ssp[0], b.eta) / np.asarray(dipole_profile(jnp.asarray(r, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32), sa[0], ssp[0], b.eta), np.float64) - 1)))
    Yn, Sn = np.asarray(data["Y"], np.float64), np.asarray(data["S"], np.float64)
    sp_vals, sp_ok = np.zeros((n_sp, 2)), np.zeros(n_sp, bool)
    t0 = time.perf_counter()
    for j, i in enumerate(idx):
        y, s = Yn[i], Sn[i]
        res = scipy.optimize.least_squares(
            lambda u, y=y, s=s: (_numpy_dipole(r, np.exp(u[0]), np.exp(u[1]), b.eta) - y) / s,
            np.log([start["sigma_a"][i], start["sigma_s_prime"][i]]), method="lm",
        )
        sp_vals[j] = np.exp(res.x)
        sp_ok[j] = res.success
    sp_s = time.perf_counter() - t0
    ctx.timings.add("scipy_loop.run_s", sp_s)
    sp_rate = n_sp / sp_s
    out["scipy"] = {"n_fitted": n_sp, "loop_s": sp_s, "fits_per_s": sp_rate, "extrapolated_s_for_all": B / sp_rate,
                    "success_fraction": float(sp_ok.mean()), "method": "lm (MINPACK), 2-point Jacobian, NumPy dipole",
                    "twin_vs_dipole_profile_max_rel": twin_err}
    for name, m in out["modes"].items():
        m["speedup_vs_scipy"] = m["fits_per_s"] / sp_rate
        jv = np.stack([results[name].params["sigma_a"][idx], results[name].params["sigma_s_prime"][idx]], 1)
        m["median_rel_diff_vs_scipy"] = float(np.median(np.abs(jv / sp_vals - 1)))
    ctx.log(f"scipy loop  {n_sp} fits in {sp_s:.2f} s → {sp_rate:.0f} fits/s (extrapolated to {B}: {B / sp_rate:.1f} s)")
    for name, m in out["modes"].items():
        ctx.log(f"{name:11s} {m['speedup_vs_scipy']:.1f}× scipy; median |Δ| vs scipy {m['median_rel_diff_vs_scipy']:.2e}")
