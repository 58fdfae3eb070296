"""Fit the material from camera images of a known object (issue 28).

The object is the mesh of ``[scene]`` (a file, the procedural cup, or a
sphere: ``scene.shape = "sphere"``), lit by one directional light and seen by
a pinhole camera. The material (σa, σs′ per channel; g, η, Δn, an exposure
when freed) is fitted by :func:`birefjax.fit.fit_image`: least squares with
optimistix through the renderer's differentiable stages (visibility, the
lit samples and the gather's lists computed once on the host; one compile,
nothing recompiled between solver steps, images or noise draws).

Two modes:

- **synthetic** (``[data] paths = []``): the renderer renders its own data
  from ``[medium]`` for ``synthetic.views`` views (the light turned about the
  vertical axis by 360°/views between views), Gaussian noise of σ =
  ``synthetic.rel_sigma`` × the pixel value; the fit starts
  ``fit.start_offset`` off the truth (σ parameters × (1 + offset)); then
  ``synthetic.coverage_draws`` new noise draws are refitted (same program)
  and the fraction of 1σ intervals that cover the truth is reported (≈ 68 %
  for honest σ). This is a consistency test: the truth is the parameters
  that rendered the image.
- **measured** (``[data] paths``): EXR, 16-bit PNG or TIFF files
  (:func:`birefjax.io.read_image`), one per view with its camera
  (``data.eyes``, ``data.look_ats``; default ``[camera]``) and light
  (``data.to_lights``; default ``[scene].to_light``), the image size the
  camera's; the channels ``data.channels`` (default R, G, B, else Y, else the
  only one) must match the rendered channels. σ from the detector model
  (``data.noise``: Poisson from ``gain`` with ``read_noise``, a constant
  ``sigma``, or the file's ``sigma`` channel), dark frames and the saturation
  mask as the beam-spot loader does (:func:`birefjax.fit.spot_image.calibrate_frame`),
  then divided by ``data.scale`` (file units per unit of the renderer's
  radiance per unit light irradiance; free ``exposure`` if unknown). The
  ``[medium]`` values are the start. ``birefjax check`` reads every file
  and refuses a missing one, a wrong size or a non-finite pixel (exit 2).

``fit.terms``: the rendered components that model the data (default all of
``render_image``'s total; ``["single_o", "single_e", "multiple"]`` for a
mesh Monte Carlo truth view, which has no specular and no background).

Outputs: ``fitted_medium.toml`` (the library's one writer, with the
``[fit]`` verdict ``birefjax export`` reads), ``fit_image.json`` (fit
summary, truth and errors in synthetic mode, coverage, time per fit,
images' metadata) and ``fit_image.png`` (per view: data, fitted model and
(data − fit)/σ).

Run: ``birefjax run configs/fit_image.toml`` (``--smoke`` for CI).
"""

import dataclasses
import math

from birefjax.config import param, section
from birefjax.scene import SceneSections


@dataclasses.dataclass(frozen=True)
class ImageDataSection:
    """Measured images (empty ``paths``: synthetic data), one camera and light per file."""

    paths: tuple[str, ...] = param((), doc="image files (.exr/.png/.tif/.tiff), relative to the config; empty → synthetic data", file=True)
    channels: tuple[str, ...] = param((), doc="channels used, in the rendered order (empty: R, G, B if present, else Y, else the only one)")
    eyes: tuple[tuple[float, float, float], ...] = param((), doc="camera eye per image (empty: camera.eye for all)", unit="mm")
    look_ats: tuple[tuple[float, float, float], ...] = param((), doc="camera look-at per image (empty: camera.look_at for all)", unit="mm")
    to_lights: tuple[tuple[float, float, float], ...] = param((), doc="direction towards the light per image (empty: scene.to_light for all)")
    noise: str = param("poisson", doc="poisson (from gain) | sigma (constant) | channel (each file's sigma channel)")
    gain: float = param(0.0, doc="Poisson counts per file unit, e.g. photo-electrons per ADU (noise = poisson)", ge=0)
    read_noise: float = param(0.0, doc="read-noise σ added in quadrature (noise = poisson)", unit="file units", ge=0)
    sigma: float = param(0.0, doc="σ per pixel (noise = sigma)", unit="file units", ge=0)
    dark_paths: tuple[str, ...] = param((), doc="dark frame per image (same size), subtracted; empty: none", file=True)
    dark_level: float = param(0.0, doc="constant black level subtracted as well", unit="file units")
    saturation: float = param(0.0, doc="stored level at or above which a pixel is masked (0: the file's integer full scale; none for float data)", unit="file units", ge=0)
    scale: float = param(1.0, doc="file units per unit of the renderer's radiance per unit light irradiance", gt=0)

    def validate(self):
        if self.noise not in ("poisson", "sigma", "channel"):
            return "noise", f"must be poisson, sigma or channel, got {self.noise!r}"
        n = len(self.paths)
        for key in ("eyes", "look_ats", "to_lights", "dark_paths"):
            k = len(getattr(self, key))
            if k not in (0, n) or (k and not n):
                return key, f"give one entry per image ({n}) or none, got {k}"
        if n and self.noise == "poisson" and not self.gain > 0:
            return "gain", "the Poisson noise model needs gain > 0 (counts per file unit)"
        if n and self.noise == "sigma" and not self.sigma > 0:
            return "sigma", "noise = sigma needs sigma > 0"
        return None


@dataclasses.dataclass(frozen=True)
class SyntheticSection:
    """Synthetic data: the renderer's own images plus Gaussian noise."""

    views: int = param(1, doc="views (the light turned by 360°/views about the vertical axis between views)", ge=1, le=8)
    rel_sigma: float = param(0.01, doc="Gaussian σ per pixel as a fraction of its value", gt=0)
    coverage_draws: int = param(20, doc="noise draws refitted for the coverage of the 1σ intervals (0: off)", ge=0)


@dataclasses.dataclass(frozen=True)
class FitSection:
    """What is fitted, from where, against which rendered components."""

    free: tuple[str, ...] = param(("sigma_a", "sigma_s_prime"), doc="free parameters (birefjax.fit.image.parameter_names: sigma_a, sigma_s_prime per channel; g, eta, delta_n, exposure)", nonempty=True)
    start_offset: float = param(0.4, doc="synthetic: start = truth × (1 + offset) for the σ parameters", gt=-1)
    terms: tuple[str, ...] = param(("specular", "single_o", "single_e", "multiple", "background"), doc="rendered components that model the data (birefjax.fit.image.ALL_TERMS)", nonempty=True)
    solver: str = param("lm", doc="optimistix solver: lm | gauss_newton | dogleg | bfgs")
    max_steps: int = param(128, doc="solver steps at most", ge=1)

    def validate(self):
        from birefjax.fit.image import ALL_TERMS, CHANNEL_PARAMS, SCALAR_PARAMS

        bad = [t for t in self.terms if t not in ALL_TERMS]
        if bad:
            return "terms", f"unknown term {bad[0]!r} ({', '.join(ALL_TERMS)})"
        for f in self.free:
            if f.split("[")[0] not in CHANNEL_PARAMS + SCALAR_PARAMS:
                return "free", f"unknown parameter {f!r} ({', '.join(CHANNEL_PARAMS + SCALAR_PARAMS)})"
        if self.solver not in ("lm", "gauss_newton", "dogleg", "bfgs"):
            return "solver", f"unknown solver {self.solver!r}"
        return None


@dataclasses.dataclass(frozen=True)
class Config(SceneSections):
    data: ImageDataSection = section(ImageDataSection)
    synthetic: SyntheticSection = section(SyntheticSection)
    fit: FitSection = section(FitSection)


# CI size: 16² px, a coarser sphere, the multiple-scattering term only (the smallest program), no coverage
SMOKE = {"camera.width": 16, "camera.height": 16, "scene.sphere_subdivisions": 2, "synthetic.coverage_draws": 0,
         "render.specular": False, "render.single": False}


def _channel_names(img, wanted, path):
    from birefjax.errors import InputError

    chans = img.channels
    if wanted:
        missing = [c for c in wanted if c not in chans]
        if missing:
            raise InputError(f"channel {missing[0]!r} not found; channels: {', '.join(sorted(chans))}", path=path)
        return list(wanted)
    if all(c in chans for c in ("R", "G", "B")):
        return ["R", "G", "B"]
    if "Y" in chans:
        return ["Y"]
    names = [c for c in chans if c != "sigma"]
    if len(names) == 1:
        return names
    raise InputError(f"several channels and no R, G, B or Y: give data.channels ({', '.join(sorted(chans))})", path=path)


def load_images(cfg, config_path):
    """The ``[data]`` files as ``[{name, image (H, W, ch), sigma, usable, meta}]``
    (calibrated: dark frame, saturation, noise model, scale); every defect is
    one :class:`InputError` naming the file."""
    import numpy as np

    from birefjax.errors import InputError
    from birefjax.fit.spot_image import calibrate_frame, resolve_path
    from birefjax.io import IMAGE_SUFFIXES, is_image_path, read_image

    d = cfg.data
    out = []
    H, W = cfg.camera.height, cfg.camera.width
    for i, name in enumerate(d.paths):
        if not is_image_path(name):
            raise InputError(f"an image must be one of {', '.join(IMAGE_SUFFIXES)}, got {name!r}", path=config_path,
                             key=f"data.paths[{i}]")
        path = resolve_path(name, config_path)
        if not path.is_file():
            raise InputError("image file not found", path=path)
        img = read_image(path)
        chans = _channel_names(img, d.channels, path)
        raw = np.stack([img.channels[c] for c in chans], axis=-1)
        if raw.shape[:2] != (H, W):
            raise InputError(f"the image is {raw.shape[1]}x{raw.shape[0]} px, the camera renders {W}x{H} "
                             "(set camera.width, camera.height)", path=path)
        if not np.all(np.isfinite(raw)):
            raise InputError(f"{int((~np.isfinite(raw)).sum())} non-finite pixel values (NaN or inf)", path=path)
        dark = None
        if d.dark_paths:
            dp = resolve_path(d.dark_paths[i], config_path)
            dimg = read_image(dp)
            dark = np.stack([dimg.channels[c] if c in dimg.channels else dimg.channels[_channel_names(dimg, (), dp)[0]]
                             for c in chans], axis=-1)
            if dark.shape != raw.shape:
                raise InputError(f"dark frame is {dark.shape[1]}x{dark.shape[0]} px, the image {W}x{H}", path=dp)
        sig_ch = None
        if d.noise == "channel":
            if "sigma" not in img.channels:
                raise InputError("noise = channel needs a 'sigma' channel in the file", path=path)
            sig_ch = np.broadcast_to(img.channels["sigma"][..., None], raw.shape)
        sat = d.saturation or img.full_scale
        signal, usable, err, _, _ = calibrate_frame(
            raw, dark, dark_level=d.dark_level, saturation=sat, noise=d.noise,
            gain=d.gain if d.noise == "poisson" else None, read_noise=d.read_noise,
            sigma=d.sigma if d.noise == "sigma" else None, sigma_channel=sig_ch, path=path)
        if usable.sum() < 3:
            raise InputError(f"only {int(usable.sum())} usable pixel values (saturation level {sat})", path=path)
        out.append({"name": path.stem, "image": signal / d.scale, "sigma": err / d.scale, "usable": usable,
                    "meta": {"file": str(path), "format": img.format, "channels": chans, "shape": list(raw.shape),
                             "saturated": int((~usable).sum()), "noise": d.noise, "scale": d.scale}})
    return out


def check_inputs(cfg, config_path):
    """Read and calibrate every image before anything compiles."""
    if cfg.data.paths:
        load_images(cfg, config_path)


def _view_geometry(cfg):
    """[(name, eye, look_at, to_light)] of the views."""
    d = cfg.data
    if d.paths:
        n = len(d.paths)
        return [(f"image{i}", d.eyes[i] if d.eyes else cfg.camera.eye, d.look_ats[i] if d.look_ats else cfg.camera.look_at,
                 d.to_lights[i] if d.to_lights else cfg.scene.to_light) for i in range(n)]
    out = []
    lx, ly, lz = cfg.scene.to_light
    for k in range(cfg.synthetic.views):
        a = 2 * math.pi * k / cfg.synthetic.views
        tl = (lx * math.cos(a) - ly * math.sin(a), lx * math.sin(a) + ly * math.cos(a), lz)
        out.append((f"view{k}", cfg.camera.eye, cfg.camera.look_at, tl))
    return out


def _scenes(cfg, ctx, base):
    """One scene per view: the base scene with the view's camera and light."""
    import equinox as eqx
    import jax.numpy as jnp

    from birefjax.geometry import DirectionalLight
    from birefjax.scene import build_camera

    dt = base.background.dtype
    out = []
    for name, eye, look_at, tl in _view_geometry(cfg):
        cam = build_camera(dataclasses.replace(cfg.camera, eye=tuple(eye), look_at=tuple(look_at)), dt)
        light = DirectionalLight(jnp.asarray(tl, dt), base.light.irradiance)
        out.append((name, eqx.tree_at(lambda s: (s.camera, s.light), base, (cam, light))))
    return out


def run(cfg, ctx):
    import numpy as np

    from birefjax.fit import fit_image, fitted_medium_toml, medium_table
    from birefjax.fit.image import medium_parameters
    from birefjax.render import render_image
    from birefjax.scene import build_scene, render_settings

    with ctx.timings.timed("scene.build_s"):
        base, info = build_scene(cfg, timings=ctx.timings, resolve=ctx.resolve)
    settings = render_settings(cfg.render, cfg.medium.delta_n)
    scenes = _scenes(cfg, ctx, base)
    synthetic = not cfg.data.paths
    rng = np.random.default_rng(cfg.seed)
    views, clean = [], []
    if synthetic:
        for name, sc in scenes:
            with ctx.timings.timed(f"{name}.render_s"):
                img = np.asarray(render_image(sc, settings)["total"], np.float64)
            sig = cfg.synthetic.rel_sigma * np.abs(img)
            clean.append((img, sig))
            views.append({"scene": sc, "image": img + sig * rng.standard_normal(img.shape), "sigma": sig,
                          "mask": sig > 0, "name": name})
        meta = [{"name": v["name"], "synthetic": True, "shape": list(v["image"].shape)} for v in views]
    else:
        imgs = load_images(cfg, ctx.config_path)
        for (_name, sc), im in zip(scenes, imgs, strict=True):
            views.append({"scene": sc, "image": im["image"], "sigma": im["sigma"], "mask": im["usable"], "name": im["name"]})
        meta = [dict(im["meta"], name=im["name"]) for im in imgs]
    free = tuple(cfg.fit.free)
    truth = medium_parameters(base.medium) if synthetic else None
    init = None
    if synthetic:  # the σ parameters start (1 + offset) × the truth (every channel of a per-channel name)
        init = {f: [truth[n] * (1 + cfg.fit.start_offset) for n in truth if n == f or n.startswith(f + "[")]
                for f in free if f.split("[")[0] in ("sigma_a", "sigma_s_prime")}
    kw = dict(settings=settings, free=free, init=init, terms=tuple(cfg.fit.terms), solver=cfg.fit.solver,
              max_steps=cfg.fit.max_steps)
    with ctx.timings.timed("fit.first_incl_compile_s"):
        res = fit_image(views, None, **kw)
    _log(ctx, res, truth)
    report = {"mode": "synthetic" if synthetic else "measured", "views": meta, "scene": info, "free": list(free),
              "terms": list(cfg.fit.terms), "settings": dataclasses.asdict(settings), "fit": res.summary(),
              "compile_s": res.compile_s, "setup_s": res.setup_s, "fit_s": res.time_s}
    if truth is not None:
        report["truth"] = {n: truth[n] for n in res.free}
        report["rel_error"] = {n: res.params[n] / truth[n] - 1 for n in res.free}
        report["pull"] = {n: (res.params[n] - truth[n]) / res.stderr[n] if res.stderr[n] > 0 else None for n in res.free}
    if synthetic and cfg.synthetic.coverage_draws:
        report["coverage"] = _coverage(cfg, ctx, views, clean, kw, res, truth, rng)
    med = medium_table(sigma_a=res.channel_values("sigma_a"), sigma_s_prime=res.channel_values("sigma_s_prime"),
                       g=res.params["g"], n_o=res.params["eta"] * cfg.medium.n_outside, delta_n=res.params["delta_n"],
                       optic_axis=cfg.medium.optic_axis, n_outside=cfg.medium.n_outside)
    notes = [f"fitted from {len(views)} image(s) ({report['mode']}); terms {', '.join(cfg.fit.terms)}"] + \
        [f"WARNING {w}" for w in res.warnings]
    if "exposure" in free:
        notes.append(f"exposure = {res.params['exposure']:.6g} +- {res.stderr['exposure']:.3g} (data / renderer units)")
    ctx.write_text("fitted_medium.toml", fitted_medium_toml(med, res, experiment="fit_image", model="render_image", notes=notes))
    figure(ctx, res)
    report["timings_s"] = dict(ctx.timings.values)
    ctx.write_json("fit_image.json", report)
    out = {"fitted": {n: res.params[n] for n in res.free}, "stderr": dict(res.stderr), "success": res.success,
           "adequate": res.adequate, "reduced_chi2": res.reduced_chi2, "fit_s": res.time_s}
    if truth is not None:
        out["rel_error"] = report["rel_error"]
    if "coverage" in report:
        out["coverage"] = report["coverage"]["within_1sigma"]
    return out


def _coverage(cfg, ctx, views, clean, kw, res, truth, rng):
    """Refit new noise draws (same compiled program) and count the 1σ intervals that cover the truth."""
    import numpy as np

    from birefjax.fit import fit_image

    pulls = {n: [] for n in res.free}
    times, ok = [], 0
    for _ in range(cfg.synthetic.coverage_draws):
        vv = [dict(v, image=img + sig * rng.standard_normal(img.shape)) for v, (img, sig) in zip(views, clean, strict=True)]
        r = fit_image(vv, None, **dict(kw, init={n: res.params[n] for n in res.free}))
        times.append(r.time_s)
        if not r.success:
            continue
        ok += 1
        for n in res.free:
            pulls[n].append((r.params[n] - truth[n]) / r.stderr[n])
    cov = {"draws": cfg.synthetic.coverage_draws, "n_ok": ok,
           "within_1sigma": {n: float(np.mean(np.abs(p) < 1)) if p else None for n, p in pulls.items()},
           "pull_mean": {n: float(np.mean(p)) if p else None for n, p in pulls.items()},
           "pull_sd": {n: float(np.std(p, ddof=1)) if len(p) > 1 else None for n, p in pulls.items()},
           "refit_s_median": float(np.median(times)), "refit_s": times}
    ctx.log(f"coverage over {ok}/{cov['draws']} draws: " + ", ".join(
        f"{n} {cov['within_1sigma'][n]:.0%} within 1σ (pull sd {cov['pull_sd'][n]:.2f})" for n in res.free if pulls[n])
        + f"; median refit {cov['refit_s_median']:.2f} s (no recompile)")
    return cov


def _log(ctx, res, truth):
    line = ", ".join(f"{n} = {res.params[n]:.5g} ± {res.stderr[n]:.2g}"
                     + (f" (true {truth[n]:.5g}, {100 * (res.params[n] / truth[n] - 1):+.2f} %)" if truth else "")
                     for n in res.free)
    ctx.log(f"fit: {line}; χ²_red = {res.reduced_chi2:.4g}, adequate = {res.adequate}, {res.message}, {res.steps} steps, "
            f"{res.time_s:.2f} s (compile {res.compile_s:.2f} s)")
    for w in res.warnings:
        ctx.log(f"WARNING {w}")


def figure(ctx, res):
    """Per view: data, fitted model (channel mean; radiance per unit light
    irradiance) and Σ_c z_c/√ch, z = (data − fit)/σ (N(0, 1) per pixel for
    honest σ)."""
    import numpy as np

    from birefjax.viz import figure as make_figure
    from birefjax.viz import savefig

    n = len(res.names)
    fig, ax = make_figure(n, 3, figsize=(13.5, 4.0 * n), squeeze=False, layout="constrained")
    for k, name in enumerate(res.names):
        d, m, u = res.data[k], res.model_images[k], res.masks[k]
        ch = d.shape[-1]
        z = np.where(u, (d - m) / res.sigma_images[k], 0.0).sum(-1) / np.sqrt(np.maximum(u.sum(-1), 1))
        z = np.where(u.any(-1), z, np.nan)
        hi = float(np.nanmax(d.mean(-1)))
        for j, (img, title) in enumerate(((d.mean(-1), "data"), (m.mean(-1), "fitted model"))):
            im = ax[k, j].imshow(img, origin="upper", cmap="magma", vmin=0, vmax=hi)
            ax[k, j].set_title(f"{name}: {title} (mean of {ch} channel{'s' if ch > 1 else ''})", fontsize=9)
            fig.colorbar(im, ax=ax[k, j], fraction=0.046, label="radiance per unit irradiance (sr⁻¹)")
        im = ax[k, 2].imshow(z, origin="upper", cmap="RdBu_r", vmin=-4, vmax=4)
        ax[k, 2].set_title(f"{name}: (data − fit)/σ, channels combined (Σz/√n); χ²_red = {res.reduced_chi2:.3g}", fontsize=9)
        fig.colorbar(im, ax=ax[k, 2], fraction=0.046, label="normalised residual")
        for j in range(3):
            ax[k, j].set_xlabel("column (px)")
            ax[k, j].set_ylabel("row (px)")
    savefig(fig, ctx.path("fit_image.png"), metadata={"experiment": "fit_image"})
