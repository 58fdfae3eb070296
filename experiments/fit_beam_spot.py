"""Recover Δn and the optic-axis tilt from synthetic beam-spot maps of calcite
(Δn < 0, Ghosh 1999 at 589.3 nm) and of the seed material (Table II, Δn = +0.03),
or from a measured beam-spot image (`[data]`, below).

For each material: a Poisson (or Gaussian) map from known parameters on a
small grid, a multi-start fit (``birefjax.fit.fit_beam_spot``: tilt branches
spaced 180°/n, the opposite sign of Δn), the distinct local minima with their
Δχ², the identifiability warnings, and optionally a coverage check over many
noise draws (one batched compile, ``birefjax.fit.batch.fit_batch``) and a
χ²(θ) scan with Δn minimised on a grid (forward maps only).

Measured data: ``[data] path = "spot.exr"`` (an EXR channel, 8/16-bit PNG
or TIFF; ``birefjax.fit.spot_image``) replaces the two synthetic materials by
the image: pixel size, beam-entry point (given or the intensity centroid),
dark frame, saturation mask, noise model (Poisson from a gain, or a given σ),
crop and binning come from ``[data]``; the known scattering, indices and the
Δn start from ``[known]``; ``[grid]`` then gives only the forward-model
resolution and the incidence. Masked (saturated) pixels are left out of the
fit. ``birefjax check`` reads and calibrates the image before anything compiles.

Outputs: ``fit_beam_spot.json`` (true vs fitted ± σ, correlation, χ²_red,
result code, steps, time, minima, warnings, coverage; for an image its
calibration) and ``fit_beam_spot.png`` (data map, model map, normalised
residuals, χ²(θ); axes in mm), and the fitted material as a ``[medium]``
table: ``fitted_medium.toml`` for an image, ``fitted_medium_<material>.toml``
for the synthetic maps.

A transport spot (``[transport] n_photons > 0``, synthetic cases only): the
birefringent slab Monte Carlo's surface map on the same grid, fitted with
the model of each ``transport.profiles`` entry (dipole, the Monte Carlo
tables) → ``fit_beam_spot_transport.json``, ``fit_beam_spot_transport.png``
and the walks' maps with their σ (mm⁻², per incident photon) in
``fit_beam_spot_transport.npz``.

Run: ``birefjax run configs/fit_beam_spot.toml`` (``--smoke`` for CI).
"""

import dataclasses
import math

from birefjax.config import ExperimentConfig, param, section
from birefjax.fit import SpotImageConfig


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
class TransportSection:
    """Fit a transport spot: the birefringent slab Monte Carlo's surface map
    (same grid, beam, truth and starts as the synthetic maps) with each profile."""

    n_photons: int = param(0, doc="photons of the birefringent slab walk per material (0: off)", ge=0)
    profiles: tuple[str, ...] = param(("dipole", "mc_table"), doc="multiple-scattering profiles of the fitted model (registry names)", nonempty=True)
    tilt_starts: int = param(2, doc="tilt starts spaced 180°/n (the Δn sign is flipped too)", ge=1)
    batch: int = param(1024, doc="photon lanes per stream of the walk", ge=1)
    sigma_floor: float = param(1e-6, doc="σ floor of a pixel as a fraction of the map maximum (pixels no photon reached)", gt=0)


@dataclasses.dataclass(frozen=True)
class KnownSection:
    """Known values for a measured map (data.path set): fixed unless named in fit.free, then the start."""

    sigma_a: float = param(0.014, doc="absorption coefficient", unit="mm^-1", gt=0)
    sigma_s_prime: float = param(0.7, doc="reduced scattering coefficient", unit="mm^-1", gt=0)
    g: float = param(0.0, doc="HG mean cosine (for sigma_s = sigma_s_prime/(1 - g) in the written material)", abs_lt=1)
    n_o: float = param(1.61, doc="ordinary index", ge=1)
    n_outside: float = param(1.0, doc="outside index", ge=1)
    axis_phi_deg: float = param(0.0, doc="optic-axis azimuth from the plane of incidence", unit="deg", gt=-180, le=180)
    start_delta_n: float = param(0.03, doc="start Δn (the expected sign; the opposite sign is tried too)", gt=-1, lt=1)
    power: float = param(0.0, doc="map scale P: data = P × model map (data units·mm² per unit power); the fit runs in units of P, so a fitted power is relative to it (0: P from linear least squares at the start; then power must be in fit.free)", ge=0)

    def validate(self):
        if self.start_delta_n == 0:
            return "start_delta_n", "must be nonzero (Δn = 0 carries no information on the axis)"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    data: SpotImageConfig = section(SpotImageConfig)
    known: KnownSection = section(KnownSection)
    grid: GridSection = section(GridSection)
    truth: TruthSection = section(TruthSection)
    noise: NoiseSection = section(NoiseSection)
    fit: FitSection = section(FitSection)
    coverage: CoverageSection = section(CoverageSection)
    scan: ScanSection = section(ScanSection)
    transport: TransportSection = section(TransportSection)


SMOKE = {"grid.pixels": 12, "grid.supersample": 1, "grid.samples": 8, "fit.tilt_starts": 2, "coverage.draws": 0,
         "scan.theta_points": 0, "transport.n_photons": 0}
HOST_DEVICES = True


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


def check_inputs(cfg, config_path):
    """Read and calibrate the measured image (if any) before anything compiles."""
    from birefjax.errors import InputError
    from birefjax.fit import load_spot_image
    from birefjax.io import IMAGE_SUFFIXES, is_image_path

    d = cfg.data
    if not d.path:
        return None
    if not is_image_path(d.path):
        raise InputError(f"a beam-spot map must be an image ({', '.join(IMAGE_SUFFIXES)}), got {d.path!r}",
                         path=config_path, key="data.path")
    if "power" not in cfg.fit.free and not cfg.known.power > 0:  # an uncalibrated image has an unknown scale
        raise InputError("a measured map needs power in fit.free or a calibrated known.power > 0",
                         path=config_path, key="known.power")
    return load_spot_image(d, config_path)


def measured_case(cfg, ctx, model, dtype):
    """The image of ``[data]`` as one fitting case (known values from ``[known]``)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.errors import InputError
    from birefjax.fit import least_squares_scale
    from birefjax.fit.beam_spot import synthetic_beam_spot

    spot = check_inputs(cfg, ctx.config_path)
    k = cfg.known
    fixed = {"sigma_a": k.sigma_a, "sigma_s_prime": k.sigma_s_prime, "g": k.g, "n_o": k.n_o, "n_outside": k.n_outside,
             "axis_phi": math.radians(k.axis_phi_deg), "delta_n": k.start_delta_n,
             "axis_theta": math.radians(cfg.fit.start_theta_deg), "incidence": math.radians(cfg.grid.incidence_deg),
             "power": k.power or 1.0}
    xs, ys = jnp.asarray(spot.x_mm, dtype), jnp.asarray(spot.y_mm, dtype)
    ok = spot.usable
    y = np.where(ok, spot.image, 0.0)
    s = np.where(ok, spot.sigma, 1.0) if spot.sigma is not None else None
    unit = k.power
    if not unit:
        # the map is linear in power: its least-squares value at the start parameters
        f = np.asarray(synthetic_beam_spot(jax.random.key(0), dict(fixed, power=1.0), xs, ys, noise="none", model=model)[0])
        unit = least_squares_scale(y, f, sigma=s, usable=ok)
        if not unit > 0:
            raise InputError(f"the image does not look like the model at the start values (least-squares power {unit:.3g})",
                             path=spot.source)
        ctx.log(f"measured: start power = {unit:.5g} data units·mm² (linear least squares at the start values)")
    # fit the map in units of that power (power ≈ 1: a well-scaled Jacobian in float32)
    y = y / unit
    s = None if s is None else s / unit
    fixed["power"] = 1.0
    init = {n: fixed[n] for n in cfg.fit.free}
    ctx.log(f"measured: {spot.source}: {spot.meta['shape'][1]}x{spot.meta['shape'][0]} px of {spot.meta['pixel_size_mm']:g} mm "
            f"(binning {spot.meta['binning']}), entry point ({spot.meta['entry_px'][0]:.2f}, {spot.meta['entry_px'][1]:.2f}) px "
            f"({spot.meta['entry_from']}), {spot.meta['masked_pixels']} masked, noise {spot.meta['noise']}")
    return {"name": "measured", "y": jnp.asarray(y, dtype), "s": None if s is None else jnp.asarray(s, dtype), "xs": xs,
            "ys": ys, "mask": None if spot.mask is None else ok, "fixed": fixed, "init": init, "truth": None,
            "image": dict(spot.meta, power_unit=unit)}


def synthetic_cases(cfg, model, dtype, key, noise):
    """One Poisson/Gaussian map per material from known parameters."""
    import jax
    import jax.numpy as jnp

    from birefjax.fit.beam_spot import synthetic_beam_spot

    cj = jnp.asarray(_grid(cfg), dtype)
    free = tuple(cfg.fit.free)
    out = []
    for i, (name, truth) in enumerate(materials(cfg).items()):
        y, s = synthetic_beam_spot(jax.random.fold_in(key, i), truth, cj, cj, model=model, **noise)
        # Starts: Δn = factor × truth, the configured tilt, others 1.25 × truth (φ: +0.2 rad).
        init = {n: 1.25 * float(truth[n]) for n in free}
        init.update({n: v for n, v in (("delta_n", cfg.fit.start_delta_n_factor * truth["delta_n"]),
                                       ("axis_theta", math.radians(cfg.fit.start_theta_deg)),
                                       ("axis_phi", truth["axis_phi"] + 0.2)) if n in free})
        out.append({"name": name, "y": y, "s": s, "xs": cj, "ys": cj, "mask": None, "fixed": truth, "init": init, "truth": truth})
    return out


def _material_toml(cfg, fit, r, name):
    from birefjax.fit import fitted_medium_toml, medium_table
    from birefjax.fit.beam_spot import optic_axis_from_angles

    p = fit.params
    axis = [float(v) for v in optic_axis_from_angles(p["axis_theta"], p["axis_phi"])]
    med = medium_table(sigma_a=p["sigma_a"], sigma_s_prime=p["sigma_s_prime"], g=p["g"], n_o=p["n_o"],
                       delta_n=p["delta_n"], optic_axis=axis, n_outside=p["n_outside"])
    notes = [f"{name}: reliable={r.reliable}, ambiguous={r.ambiguous}; axis_theta = {math.degrees(p['axis_theta']):.4g} deg, "
             f"axis_phi = {math.degrees(p['axis_phi']):.4g} deg from the plane of incidence (optic_axis in the slab frame: "
             "+z the outward normal, beam towards +x)"] + [f"WARNING {w}" for w in r.warnings]
    return fitted_medium_toml(med, fit, experiment="fit_beam_spot", model="beam_spot_total", notes=notes)


def _grid(cfg):
    import numpy as np

    g = cfg.grid
    e = np.linspace(-g.half_width, g.half_width, g.pixels + 1)
    return 0.5 * (e[1:] + e[:-1])


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp

    from birefjax.fit.beam_spot import beam_spot_model
    from birefjax.render import RenderSettings

    g = cfg.grid
    st = RenderSettings(samples_per_ray=g.samples)
    model = beam_spot_model(st, supersample=g.supersample)
    dtype = jnp.zeros(()).dtype
    key = jax.random.key(cfg.seed)
    noise = dict(noise=cfg.noise.model, photons=cfg.noise.photons, rel_sigma=cfg.noise.rel_sigma, floor=cfg.noise.floor)
    report = {"grid": dataclasses.asdict(g), "noise": dataclasses.asdict(cfg.noise), "free": list(cfg.fit.free), "materials": {}}
    cases = [measured_case(cfg, ctx, model, dtype)] if cfg.data.path else synthetic_cases(cfg, model, dtype, key, noise)
    panels = {}
    for i, case in enumerate(cases):
        report["materials"][case["name"]], panels[case["name"]] = fit_case(cfg, ctx, case, i, jax.random.fold_in(key, i),
                                                                           model, st, noise)
    figure(ctx, cfg, panels)
    if cfg.transport.n_photons > 0 and not cfg.data.path:
        report["transport"] = transport_fits(cfg, ctx, dtype, key)
    report["timings_s"] = dict(ctx.timings.values)
    ctx.write_json("fit_beam_spot.json", report)
    return {name: {"fitted": m["fitted"], "stderr": m["stderr"], "success": m["success"], "reliable": m["reliable"],
                   "ambiguous": m["ambiguous"],
                   **({"coverage": m["coverage"]["within_1sigma"]} if "coverage" in m else {})}
            for name, m in report["materials"].items()}


def fit_case(cfg, ctx, case, i, k, model, st, noise):
    """Fit one case (multi-start), log it, write its material, and add the
    tilt scan and the coverage check when asked. Returns ``(record, panel)``."""
    import jax
    import numpy as np

    from birefjax.fit import beam_spot_coverage
    from birefjax.fit.beam_spot import fit_beam_spot

    g, free = cfg.grid, tuple(cfg.fit.free)
    name, truth, y, s, xs, ys = case["name"], case["truth"], case["y"], case["s"], case["xs"], case["ys"]
    # the first material's fit includes the one compile; the second reuses it
    with ctx.timings.timed(f"{name}.fit_{'incl_compile' if i == 0 else 'run'}_s"):
        r = fit_beam_spot(y, xs, ys, s, incidence_deg=g.incidence_deg, free=free, fixed=case["fixed"], init=case["init"],
                          settings=st, supersample=g.supersample, n_tilt_starts=cfg.fit.tilt_starts,
                          ambiguity_dchi2=cfg.fit.ambiguity_dchi2, mask=case["mask"])
    fit = r.fit
    rec = fit_record(cfg, ctx, case, r)
    _log_fit(ctx, name, free, truth, r)
    ctx.write_text("fitted_medium.toml" if truth is None else f"fitted_medium_{name}.toml", _material_toml(cfg, fit, r, name))
    model_map = np.asarray(fit.model_values, np.float64).reshape(y.shape)
    usable = np.ones(y.shape, bool) if case["mask"] is None else np.asarray(case["mask"])
    sig = np.asarray(s, np.float64) if s is not None else np.abs(model_map)
    panel = {"data": np.asarray(y, np.float64), "model": model_map, "sigma": sig, "usable": usable,
             "extent": _extent(np.asarray(xs), np.asarray(ys)), "truth": truth}
    if cfg.scan.theta_points:
        with ctx.timings.timed(f"{name}.scan_s"):
            rec["theta_scan"] = theta_scan(cfg, model, truth or fit.params, (xs, ys), y, s, fit, usable)
        panel["scan"] = rec["theta_scan"]
    if cfg.coverage.draws and truth:
        with ctx.timings.timed(f"{name}.coverage_s"):
            # lanes started at the best fit of the first map: every lane on the same branch
            rec["coverage"] = cv = beam_spot_coverage(jax.random.fold_in(k, 1), model, truth, xs, ys, draws=cfg.coverage.draws,
                                                      free=free, init=fit.params, chunk_size=cfg.coverage.chunk, **noise)
        ctx.log(f"{name}: coverage over {cv['n_ok']}/{cv['draws']} draws: "
                + ", ".join(f"{n} {cv['within_1sigma'][n]:.0%} within 1σ (pull sd {cv['pull_sd'][n]:.2f})" for n in free))
    return rec, panel


def fit_record(cfg, ctx, case, r):
    """The JSON record of one case's fit (true values, pulls and the centroid
    offset for a synthetic map; the calibration for an image)."""
    import numpy as np

    free, fit, truth, name = tuple(cfg.fit.free), r.fit, case["truth"], case["name"]
    rec = {
        "fitted": {n: fit.params[n] for n in free},
        "stderr": {n: fit.stderr[n] for n in free},
        "correlation": np.asarray(fit.correlation).tolist(), "reduced_chi2": fit.reduced_chi2, "chi2": fit.chi2,
        "dof": fit.dof, "adequate": fit.adequate, "chi2_p_value": fit.p_value, "adequacy_note": fit.adequacy_note,
        "success": fit.success, "reliable": r.reliable, "result": fit.result, "message": fit.message, "steps": fit.steps,
        "time_s": fit.time_s, "minima": r.minima, "ambiguous": r.ambiguous, "warnings": r.warnings, "branches": r.branches,
        "n_o": fit.params["n_o"],
        "degrees": {n: {"fitted": math.degrees(fit.params[n]), "stderr": math.degrees(fit.stderr[n]),
                        **({"true": math.degrees(truth[n])} if truth else {})} for n in free if n.startswith("axis_")},
    }
    if truth:
        rec.update({"true": {n: truth[n] for n in free}, "delta_n_true": truth["delta_n"],
                    "pull": {n: (fit.params[n] - truth[n]) / fit.stderr[n] if fit.stderr[n] > 0 else None for n in free}})
        # how far an intensity centroid (what [data] uses without entry_px) lies from the true entry point
        rec["centroid_offset_mm"] = _centroid_offset(cfg, np.asarray(case["y"], np.float64), np.asarray(case["xs"], np.float64))
        ctx.log(f"{name}: intensity centroid of the map (pixels >= {cfg.data.centroid_threshold:g} max) at "
                f"x = {rec['centroid_offset_mm'][0]:+.3f} mm, y = {rec['centroid_offset_mm'][1]:+.3f} mm from the entry point")
    else:
        rec["image"] = case["image"]
        rec["power_data_units"] = {"value": fit.params["power"] * case["image"]["power_unit"],
                                   "stderr": fit.stderr.get("power", 0.0) * case["image"]["power_unit"]}
    return rec


def _log_fit(ctx, name, free, truth, r):
    fit = r.fit
    line = ", ".join(f"{n} = {fit.params[n]:.5g} ± {fit.stderr[n]:.2g}" + (f" (true {truth[n]:.5g})" if truth else "") for n in free)
    ctx.log(f"{name}: {line}; χ²_red = {fit.reduced_chi2:.3f}; {fit.message}; {len(r.minima)} minima")
    if not fit.success:
        ctx.log(f"WARNING {name}: fit not successful ({fit.why_not}); values are reported but marked")
    elif not r.reliable:
        ctx.log(f"WARNING {name}: fit converged but is not reliable (see warnings); values are reported but marked")
    for w in r.warnings:
        ctx.log(f"WARNING {name}: {w}")
    if fit.adequate is False:
        ctx.log(f"WARNING {name}: {fit.adequacy_note}")


def transport_fits(cfg, ctx, dtype, key):
    """Δn and the tilt from the birefringent slab Monte Carlo's surface map
    (``montecarlo.simulate_slab``, per incident photon, σ its standard errors)
    fitted with the model of each ``transport.profiles`` entry (single
    scattering o + e, multiple scattering through the boundary model). The
    walk's frame has z into the slab: its optic axis is (c_x, c_y, −c_z) of
    the model's c(θ, φ)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.fit.beam_spot import fit_beam_spot, optic_axis_from_angles
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.render import RenderSettings
    from birefjax.viz import figure as make_figure
    from birefjax.viz import savefig

    g, t = cfg.grid, cfg.transport
    free = tuple(cfg.fit.free)
    cj = jnp.asarray(_grid(cfg), dtype)
    out = {"n_photons": t.n_photons, "profiles": list(t.profiles), "materials": {}}
    mats = materials(cfg)
    maps = {"pixel_centres_mm": np.asarray(cj, np.float64)}  # the walks' maps and σ, for refits without a new walk
    fig, ax = make_figure(len(mats), 1 + len(t.profiles), figsize=(4.6 * (1 + len(t.profiles)), 3.9 * len(mats)),
                          squeeze=False, layout="constrained")
    for i, (name, truth) in enumerate(mats.items()):
        med = Medium(truth["sigma_a"], truth["sigma_s_prime"] / (1 - truth["g"]), truth["g"], n_o=truth["n_o"], delta_n=truth["delta_n"],
                     optic_axis=optic_axis_from_angles(truth["axis_theta"], truth["axis_phi"]), n_outside=truth["n_outside"])
        with ctx.timings.timed(f"transport.{name}.mc_s"):
            mc = simulate_slab(jax.random.fold_in(key, 100 + i), med, n_photons=t.n_photons, birefringent=True, thickness=math.inf,
                               r_edges=np.linspace(0.0, g.half_width, 9), incidence_deg=g.incidence_deg,
                               map_half_width=g.half_width, map_pixels=g.pixels, batch=t.batch, progress=False)
        y = np.asarray(mc.surface_map, np.float64)
        s = np.maximum(np.asarray(mc.surface_map_errors, np.float64), t.sigma_floor * y.max())
        maps[name], maps[f"{name}_sigma"] = y, s
        init = {n: 1.25 * float(truth[n]) for n in free}
        init.update({n: v for n, v in (("delta_n", cfg.fit.start_delta_n_factor * truth["delta_n"]),
                                       ("axis_theta", math.radians(cfg.fit.start_theta_deg)),
                                       ("axis_phi", truth["axis_phi"] + 0.2)) if n in free})
        rec = {"mc_total_reflectance": float(mc.total_reflectance), "mc_map_rel_noise_l2": float(np.linalg.norm(s) / np.linalg.norm(y)),
               "truth": {n: truth[n] for n in free}, "fits": {}}
        ext = _extent(np.asarray(cj), np.asarray(cj))
        im = ax[i, 0].imshow(np.log10(np.maximum(y, 1e-30)), extent=ext, origin="lower", cmap="magma", vmin=np.log10(y.max()) - 4)
        fig.colorbar(im, ax=ax[i, 0], fraction=0.046)
        ax[i, 0].set_title(f"{name}: MC log10 R(x, y) (mm⁻²), {t.n_photons:.0e} photons", fontsize=8)
        for j, prof in enumerate(t.profiles):
            st = RenderSettings(samples_per_ray=g.samples, profile=prof)
            with ctx.timings.timed(f"transport.{name}.fit_{prof}_s"):
                r = fit_beam_spot(jnp.asarray(y, dtype), cj, cj, jnp.asarray(s, dtype), incidence_deg=g.incidence_deg, free=free,
                                  fixed=truth, init=init, settings=st, supersample=g.supersample, n_tilt_starts=t.tilt_starts,
                                  ambiguity_dchi2=cfg.fit.ambiguity_dchi2)
            fit = r.fit
            f = {"fitted": {n: fit.params[n] for n in free}, "stderr": {n: fit.stderr[n] for n in free},
                 "error": {n: fit.params[n] - truth[n] for n in free},
                 "pull": {n: (fit.params[n] - truth[n]) / fit.stderr[n] if fit.stderr[n] > 0 else None for n in free},
                 "reduced_chi2": fit.reduced_chi2, "dof": fit.dof, "adequate": fit.adequate, "chi2_p_value": fit.p_value,
                 "adequacy_note": fit.adequacy_note, "success": fit.success, "reliable": r.reliable, "ambiguous": r.ambiguous,
                 "warnings": r.warnings, "minima": r.minima, "time_s": fit.time_s,
                 "degrees": {n: {"fitted": math.degrees(fit.params[n]), "stderr": math.degrees(fit.stderr[n]),
                                 "true": math.degrees(truth[n])} for n in free if n.startswith("axis_")}}
            if "delta_n" in free:
                f["delta_n_rel_err"] = fit.params["delta_n"] / truth["delta_n"] - 1
            rec["fits"][prof] = f
            ctx.log(f"transport {name} / {prof}: " + ", ".join(
                f"{n} = {fit.params[n]:.5g} ± {fit.stderr[n]:.2g} (true {truth[n]:.5g})" for n in free)
                + f"; χ²_red = {fit.reduced_chi2:.3g}, adequate = {fit.adequate}, reliable = {r.reliable}")
            mod = np.asarray(fit.model_values, np.float64).reshape(y.shape)
            im = ax[i, 1 + j].imshow((y - mod) / s, extent=ext, origin="lower", cmap="RdBu_r", vmin=-10, vmax=10)
            fig.colorbar(im, ax=ax[i, 1 + j], fraction=0.046)
            th = math.degrees(fit.params.get("axis_theta", truth["axis_theta"]))
            ax[i, 1 + j].set_title(f"{name}: (MC − {prof} fit)/σ; Δn {fit.params.get('delta_n', truth['delta_n']):+.4f}, "
                                   f"θ {th:.1f}°, χ²_red {fit.reduced_chi2:.3g}", fontsize=7)
        for j in range(1 + len(t.profiles)):
            ax[i, j].set_xlabel("x (mm), beam towards +x")
            ax[i, j].set_ylabel("y (mm)")
        out["materials"][name] = rec
    savefig(fig, ctx.path("fit_beam_spot_transport.png"), metadata={"experiment": "fit_beam_spot", "part": "transport"})
    ctx.write_json("fit_beam_spot_transport.json", out)
    np.savez_compressed(ctx.path("fit_beam_spot_transport.npz"), **maps)
    return out


def _centroid_offset(cfg, y, c):
    """(x, y) in mm of the map's intensity centroid (square grid ``c``) relative to the entry point."""
    from birefjax.fit import intensity_centroid

    col, row = intensity_centroid(y, threshold=cfg.data.centroid_threshold)
    step = c[1] - c[0]
    return [float(c[0] + col * step), float(c[0] + row * step)]


def _extent(xs, ys):
    """imshow extent (pixel edges, mm) of a map on pixel centres xs, ys."""
    hx, hy = 0.5 * abs(xs[1] - xs[0]), 0.5 * abs(ys[1] - ys[0])
    return (float(xs[0] - hx), float(xs[-1] + hx), float(ys[0] - hy), float(ys[-1] + hy))


def theta_scan(cfg, model, ref, x, y, s, fit, usable):
    """χ²(θ) minimised over a Δn grid of ±2|Δn| of ``ref`` (the truth, or the fit
    for measured data; other parameters at their fitted/fixed values; masked
    pixels left out; without σ, weights 1/|model|): :func:`birefjax.fit.chi2_grid`."""
    import jax.numpy as jnp
    import numpy as np

    from birefjax.fit import chi2_grid

    dt = x[0].dtype
    dn = abs(ref["delta_n"])
    dns = np.linspace(-2 * dn, 2 * dn, cfg.scan.delta_n_points)
    ths = np.linspace(-math.pi / 2, math.pi / 2, cfg.scan.theta_points + 1)[1:]
    sv = jnp.ravel(s) if s is not None else jnp.maximum(jnp.abs(jnp.asarray(fit.model_values, dt)), 1e-30)
    wv = jnp.asarray(np.ravel(usable), dt) / sv
    grid = chi2_grid(model, fit.params, x, y, wv, delta_n=dns, axis_theta=ths)
    prof = grid.min(0)
    return {"theta_deg": np.degrees(ths).tolist(), "chi2_min_over_delta_n": prof.tolist(),
            "delta_n_at_min": dns[grid.argmin(0)].tolist(), "chi2_best_fit": fit.chi2,
            "theta_fit": fit.params["axis_theta"]}


def figure(ctx, cfg, panels):
    import numpy as np

    from birefjax.viz import figure as make_figure
    from birefjax.viz import savefig

    names = list(panels)
    has_scan = any("scan" in p for p in panels.values())
    ncol = 4 if has_scan else 3
    fig, ax = make_figure(len(names), ncol, figsize=(5.0 * ncol, 4.2 * len(names)), squeeze=False, layout="constrained")
    for i, name in enumerate(names):
        p = panels[name]
        ext = p["extent"]
        shown = {"data": np.where(p["usable"], p["data"], np.nan), "model": p["model"]}  # masked pixels blank
        lo = np.log10(max(np.nanmax(shown["data"]), 1e-30)) - 4
        unit = "mm⁻²" if p["truth"] else "units of the start power"
        for j, (key, title) in enumerate((("data", "data"), ("model", "fitted model"))):
            im = ax[i, j].imshow(np.log10(np.maximum(shown[key], 1e-30)), extent=ext, origin="lower", cmap="magma", vmin=lo)
            ax[i, j].set_title(f"{name}: log10 {title} ({unit})", fontsize=9)
            fig.colorbar(im, ax=ax[i, j], fraction=0.046)
        z = np.where(p["usable"], (p["data"] - p["model"]) / p["sigma"], np.nan)  # masked pixels blank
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
            if p["truth"]:
                a.axvline(cfg.truth.axis_theta_deg, color="k", ls=":", label="true tilt")
            else:
                a.axvline(math.degrees(sc["theta_fit"]), color="k", ls=":", label="fitted tilt")
            a.set_xlabel("axis tilt θ (deg)")
            a.set_ylabel("1 + χ²(θ) − χ²_fit")
            a.set_title(f"{name}: tilt scan (Δn minimised on a grid)", fontsize=9)
            a.legend(fontsize=7)
    savefig(fig, ctx.path("fit_beam_spot.png"))
