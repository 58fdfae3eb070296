"""User-facing fitting functions for radial profiles (mm, mm⁻¹, mm⁻²)."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from birefjax.errors import InputError

from .batch import (
    COMPACTION,
    BatchFitResult,
    bootstrap_weights,
    chi2_interval,
    fit_batch,
)
from .data import validate_profile
from .models import ForwardModel, get_model
from .params import ParamSpec, make_spec, power_law
from .solve import FitResult, SolveSettings, default_tolerances, fit


def _settings(dtype, solver, max_steps, rtol, atol, linear_solver="qr") -> SolveSettings:
    r0, a0 = default_tolerances(dtype)
    return SolveSettings(
        solver=solver, max_steps=int(max_steps), rtol=float(rtol if rtol is not None else r0),
        atol=float(atol if atol is not None else a0), linear_solver=linear_solver,
    )


def _spec_and_fixed(model: ForwardModel, free, fixed, bounds, priors) -> tuple[ParamSpec, dict]:
    fixed = dict(fixed or {})
    for n in model.names:
        if n not in fixed and n not in free and n in model.defaults:
            fixed[n] = model.defaults[n]
    bounds = _model_bounds(model, free, fixed, bounds)
    spec = make_spec(model.names, free, fixed, bounds=bounds, priors=priors)
    return spec, fixed


def _model_bounds(model: ForwardModel, free, fixed: dict, bounds) -> dict | None:
    """The user's bounds, with the model's domain (``model.bounds``) for free
    parameters that have none; user bounds and fixed values must lie inside
    the model's domain (``InputError`` naming the parameter otherwise)."""
    out = dict(bounds or {})
    tol = 1e-9
    for n, (lo, hi) in model.bounds.items():
        where = f"the domain of model {model.name!r} ([{lo:g}, {hi:g}], e.g. its table grid; no extrapolation)"
        if n in fixed:
            v = np.asarray(fixed[n], np.float64)
            bad = v[~((v >= lo - tol) & (v <= hi + tol))]
            if bad.size:
                raise InputError(f"fixed value {float(bad.ravel()[0]):g} is outside {where}", key=f"fixed.{n}")
        elif n in free:
            if n not in out or out[n] is None:
                out[n] = (lo, hi)
                continue
            try:
                ulo, uhi = out[n]
            except (TypeError, ValueError):
                continue  # make_spec names the malformed bounds
            ulo = lo if ulo is None or math.isinf(float(ulo)) else float(ulo)
            uhi = hi if uhi is None or math.isinf(float(uhi)) else float(uhi)
            if ulo < lo - tol or uhi > hi + tol:
                raise InputError(f"bounds [{ulo:g}, {uhi:g}] reach outside {where}", key=f"bounds.{n}")
            out[n] = (ulo, uhi)
    return out or None


def _dtype_of(R):
    a = jnp.asarray(R)
    return a.dtype if jnp.issubdtype(a.dtype, jnp.floating) else jnp.zeros(()).dtype


def fit_profile(r_mm, R, sigma=None, *, model="dipole", free=("sigma_a", "sigma_s_prime"), fixed=None,
                init=None, bounds=None, priors=None, solver: str = "lm", max_steps: int = 256,
                rtol: float | None = None, atol: float | None = None, mask=None, path=None,
                r_edges=None, nodes_per_annulus: int = 4) -> FitResult:
    """Fit a radial reflectance profile R(r) (mm⁻², r in mm).

    **Arguments:**

    - ``r_mm``, ``R``, ``sigma``: the profile (validated: sorted r ≥ 0, finite,
      equal lengths); without ``sigma`` every point gets the same *relative*
      weight and the covariance is scaled by χ²_red.
    - ``model``: a registered name (``"dipole"``, or a ``birefjax.scatter.profile``
      name) or a :class:`ForwardModel`.
    - ``free``: names fitted; ``fixed``: known values, e.g. ``{"eta": 1.3}``
      (η defaults to 1.3 when neither free nor fixed).
    - ``init``: start values (default: the closed-form diffusion inversion
      when the model has one); ``bounds``: ``{name: (lo, hi)}``; ``priors``:
      ``{name: (mean, sd)}``; ``solver``: ``"lm"`` (default), ``"gauss_newton"``,
      ``"dogleg"``, ``"bfgs"``; ``mask``: optional bool (n,), False drops a
      point (weight 0) without changing the array shape, so windows of the
      same grid share one compile.
    - ``r_edges``: optional (n + 1,) annulus edges (mm) when each R is the
      average over an annulus (a Monte Carlo tally, an image's radial
      average): the model is averaged over each annulus
      (:func:`birefjax.fit.annuli.annulus_averaged`, ``nodes_per_annulus``
      Gauss–Legendre nodes in ln r) instead of taken at ``r_mm``.

    **Returns:** :class:`FitResult` with ``.params`` (mm⁻¹), ``.stderr``,
    ``.covariance``, ``.correlation``, ``.reduced_chi2``, ``.success``,
    ``.result`` (optimistix code), ``.steps``, ``.time_s``, ``.stopped_at_bound``.
    Failures and bound hits are reported in the result, never raised.
    """
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != np.shape(R):
            raise InputError(f"mask has shape {mask.shape}, R has {np.shape(R)}", path=path)
        R = np.where(mask, np.asarray(R, np.float64), 0.0)
        if sigma is not None:
            sigma = np.where(mask, np.asarray(sigma, np.float64), 1.0)
    dtype = _dtype_of(R)
    prof = validate_profile(r_mm, R, sigma, path=path)
    m = get_model(model)
    if r_edges is not None:
        from .annuli import annulus_averaged

        m = annulus_averaged(m, r_edges, nodes_per_annulus, n_points=prof.r_mm.size, path=path)
    spec, fixed = _spec_and_fixed(m, tuple(free), fixed, bounds, priors)
    y = jnp.asarray(prof.R, dtype=dtype)
    s = None if prof.sigma is None else jnp.asarray(prof.sigma, dtype=dtype)
    return fit(m, jnp.asarray(prof.r_mm, dtype=dtype), y, s, spec=spec, fixed=fixed, init=init,
               settings=_settings(dtype, solver, max_steps, rtol, atol), path=path,
               mask=None if mask is None else jnp.asarray(mask))


_FLAT: dict = {}


def _flat(m: ForwardModel) -> ForwardModel:
    """The same model with its prediction flattened to 1-D (cached: one compile)."""
    key = id(m)
    hit = _FLAT.get(key)
    if hit is None or hit[0] is not m:
        flat = dataclasses.replace(m, fn=lambda p, x: jnp.ravel(m.fn(p, x)))
        _FLAT[key] = hit = (m, flat)
    return hit[1]


def fit_model(model, x, y, sigma=None, *, free, fixed=None, init=None, bounds=None, priors=None,
              solver: str = "lm", max_steps: int = 256, rtol: float | None = None, atol: float | None = None,
              mask=None) -> FitResult:
    """Fit any :class:`ForwardModel` to data ``y`` (flattened to 1-D) at inputs
    ``x`` (any pytree the model reads, e.g. pixel coordinates of a beam-spot
    map). Same options and result as :func:`fit_profile`; ``y``/``sigma`` must
    be finite (σ > 0) and ``y`` is not required to be positive."""
    m = get_model(model)
    y = jnp.asarray(y)
    dtype = _dtype_of(y)
    y = y.astype(dtype).reshape(-1)
    if not bool(jnp.all(jnp.isfinite(y))):
        raise InputError("data have non-finite values", key="y")
    s = None
    if sigma is not None:
        s = jnp.asarray(sigma, dtype).reshape(-1)
        if s.shape != y.shape or not bool(jnp.all(jnp.isfinite(s) & (s > 0))):
            raise InputError("sigma must match the data and be finite and > 0", key="sigma")
    spec, fixed = _spec_and_fixed(m, tuple(free), fixed, bounds, priors)
    m = _flat(m)
    return fit(m, x, y, s, spec=spec, fixed=fixed, init=init, settings=_settings(dtype, solver, max_steps, rtol, atol),
               mask=None if mask is None else jnp.asarray(mask).reshape(-1))


def fit_profiles(r_mm, R, sigma=None, *, model="dipole", free=("sigma_a", "sigma_s_prime"), fixed=None,
                 init=None, bounds=None, priors=None, solver: str = "lm", max_steps: int = 256,
                 rtol: float | None = None, atol: float | None = None, chunk_size: int = 32,
                 linear_solver: str = "qr", fast_steps: int | None = None, devices=None,
                 compaction: int | None = COMPACTION, r_edges=None, nodes_per_annulus: int = 4) -> BatchFitResult:
    """Fit B profiles ``R`` (B, n) on a shared grid ``r_mm`` (n,) (or (B, n)) in one compile.

    Chunks of ``chunk_size`` lanes run as one vmapped solve each (``lax.map``
    over chunks), every lane started from the closed-form inversion. Data are
    checked for shape and finiteness (not per-profile sortedness beyond the
    shared grid). ``fixed``/``init`` values may be (B,) arrays.
    ``fast_steps=k``: try undamped Gauss–Newton for at most k steps first and
    refit only the lanes it failed with ``solver`` (fewer model evaluations;
    same final acceptance test). ``devices`` (default: all local devices of
    the default backend; an int n: the first n; see
    :func:`birefjax.parallel.resolve_devices`): the chunks are laid out
    over a device mesh (``NamedSharding``) and every device runs the
    one-device program on its own chunks, so the fits equal the one-device
    fits (papers/devices.md); ``BatchFitResult.n_devices`` says how many
    were used. ``compaction`` k (default 8): once at most 1/k of a chunk's
    lanes are still iterating, those continue from their exact solver state
    in chunks k× smaller, so a batch costs about its median lane's steps
    rather than its slowest lane's (same iterates per lane;
    :mod:`birefjax.fit.lanes`); ``None``: each chunk runs to its slowest lane.
    ``r_edges`` (n + 1,): the profiles are annulus averages over these
    shared edges (mm), as in :func:`fit_profile`.
    """
    Rb = jnp.asarray(R)
    dtype = _dtype_of(R)
    Rb = Rb.astype(dtype)
    if Rb.ndim != 2:
        raise InputError(f"R must be (B, n), got shape {Rb.shape}", key="R")
    r = np.asarray(r_mm, np.float64)
    if r.ndim == 1:
        validate_profile(r, np.ones_like(r))
        if r.shape[0] != Rb.shape[1]:
            raise InputError(f"mismatched lengths: {r.shape[0]} radii but profiles of {Rb.shape[1]}", key="R")
    elif r.shape != Rb.shape:
        raise InputError(f"r_mm shape {r.shape} does not match R {Rb.shape}", key="r_mm")
    if not bool(jnp.all(jnp.isfinite(Rb))):
        raise InputError("R has non-finite values", key="R")
    if sigma is not None:
        sg = jnp.asarray(sigma, dtype=dtype)
        if not bool(jnp.all(jnp.isfinite(sg) & (sg > 0))):
            raise InputError("sigma must be finite and > 0", key="sigma")
        sigma = sg
    m = get_model(model)
    if r_edges is not None:
        from .annuli import annulus_averaged

        m = annulus_averaged(m, r_edges, nodes_per_annulus, n_points=Rb.shape[1])
    spec, fixed = _spec_and_fixed(m, tuple(free), fixed, bounds, priors)
    return fit_batch(m, jnp.asarray(r, dtype=dtype), Rb, sigma, spec=spec, fixed=fixed, init=init,
                     settings=_settings(dtype, solver, max_steps, rtol, atol, linear_solver),
                     chunk_size=chunk_size, x_shared=r.ndim == 1, fast_steps=fast_steps, devices=devices,
                     compaction=compaction)


def bootstrap(r_mm, R, sigma=None, *, key, n_boot: int = 200, model="dipole", free=("sigma_a", "sigma_s_prime"),
              fixed=None, init=None, solver: str = "lm", chunk_size: int = 50) -> dict:
    """Case-resampling bootstrap of :func:`fit_profile` (one batched compile).

    **Returns:** ``{name: {"mean", "std", "q16", "q84"}}`` over the replicas
    that converged, and ``"n_ok"``.
    """
    prof = validate_profile(r_mm, R, sigma)
    dtype = _dtype_of(R)
    n = prof.r_mm.size
    base = fit_profile(prof.r_mm, jnp.asarray(prof.R, dtype), None if prof.sigma is None else jnp.asarray(prof.sigma, dtype),
                       model=model, free=free, fixed=fixed, init=init, solver=solver)
    wts = bootstrap_weights(key, n, n_boot, dtype)
    s = jnp.asarray(prof.sigma if prof.sigma is not None else np.abs(prof.R), dtype)
    # weight √k on the residual (y−f)/σ ≡ σ/√k (k = 0 → point dropped: huge σ).
    big = jnp.asarray(1e30, dtype)
    sig_b = jnp.where(wts > 0, s / jnp.where(wts > 0, wts, 1.0), big)
    Y = jnp.broadcast_to(jnp.asarray(prof.R, dtype), (n_boot, n))
    res = fit_profiles(prof.r_mm, Y, sig_b, model=model, free=free, fixed=fixed,
                       init={k: base.params[k] for k in free}, solver=solver, chunk_size=chunk_size)
    out = {"n_ok": int(res.success.sum())}
    for k in free:
        v = res.params[k][res.success]
        out[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)), "q16": float(np.quantile(v, 0.16)),
                  "q84": float(np.quantile(v, 0.84))}
    return out


def profile_likelihood(r_mm, R, sigma, name: str, values, *, model="dipole", free=("sigma_a", "sigma_s_prime"),
                       fixed=None, solver: str = "lm") -> dict:
    """Profile likelihood of one parameter: for each v in ``values`` fix
    ``name = v``, refit the other free parameters (one batched compile), and
    return χ²(v) with the Δχ² = 1 interval (68 % for one parameter).

    **Returns:** ``{"values", "chi2", "lo", "best", "hi", "success"}``.
    """
    if name not in free:
        raise InputError(f"{name!r} is not free", key="name")
    prof = validate_profile(r_mm, R, sigma)
    dtype = _dtype_of(R)
    vals = np.asarray(values, np.float64)
    others = tuple(f for f in free if f != name)
    fx = dict(fixed or {})
    fx[name] = jnp.asarray(vals, dtype)
    B = vals.size
    Y = jnp.broadcast_to(jnp.asarray(prof.R, dtype), (B, prof.R.size))
    S = None if prof.sigma is None else jnp.broadcast_to(jnp.asarray(prof.sigma, dtype), Y.shape)
    res = fit_profiles(prof.r_mm, Y, S, model=model, free=others, fixed=fx, solver=solver, chunk_size=B)
    lo, best, hi = chi2_interval(vals[res.converged], res.chi2[res.converged])
    return {"values": vals, "chi2": res.chi2, "lo": lo, "best": best, "hi": hi, "success": res.success}


def fit_bands(r_mm, R, sigma=None, *, wavelengths_nm=None, joint: bool = False, lambda0_nm: float | None = None,
              model="dipole", fixed=None, init=None, solver: str = "lm", max_steps: int = 512):
    """Fit one profile per band, ``R`` (nb, n) on a shared ``r_mm``.

    - ``joint=False``: independent (σa, σs′) per band (a batch) →
      :class:`BatchFitResult`.
    - ``joint=True``: one fit of ``sigma_a[i]`` per band plus the spectral law
      σs′(λ) = a (λ/λ0)^−b shared by all bands (``a`` at λ0 = ``lambda0_nm``,
      default the mean wavelength) → :class:`FitResult` with names
      ``sigma_a[0..nb-1]``, ``a``, ``b``, started from the per-band fits.
    - ``init``: start of the per-band fits ({σa, σs′} scalars or (nb,) arrays).
    """
    m = get_model(model)
    Rb = jnp.asarray(R)
    dtype = _dtype_of(R)
    Rb = Rb.astype(dtype)
    nb, n = Rb.shape
    if not joint:
        return fit_profiles(r_mm, Rb, sigma, model=m, fixed=fixed, init=init, solver=solver, max_steps=max_steps, chunk_size=nb)
    if wavelengths_nm is None or len(wavelengths_nm) != nb:
        raise InputError(f"joint fit needs {nb} wavelengths_nm", key="wavelengths_nm")
    wl = np.asarray(wavelengths_nm, np.float64)
    lam0 = float(lambda0_nm) if lambda0_nm is not None else float(wl.mean())
    r = np.asarray(r_mm, np.float64)
    for i in range(nb):
        validate_profile(r, np.asarray(Rb[i], np.float64), None if sigma is None else np.asarray(sigma[i], np.float64))
    names = tuple(f"sigma_a[{i}]" for i in range(nb)) + ("a", "b") + tuple(k for k in m.names if k not in ("sigma_a", "sigma_s_prime"))

    def fn(p, x):
        rr, lam = x
        ssp = power_law(lam, p["a"], p["b"], lam0)
        outs = []
        for i in range(nb):
            q = {k: p[k] for k in m.names if k not in ("sigma_a", "sigma_s_prime")}
            q["sigma_a"] = p[f"sigma_a[{i}]"]
            q["sigma_s_prime"] = ssp[i]
            outs.append(m.fn(q, rr))
        return jnp.concatenate(outs)

    joint_model = ForwardModel(fn, names, dict(m.defaults), None, name=f"{m.name}+powerlaw")
    free = tuple(f"sigma_a[{i}]" for i in range(nb)) + ("a", "b")
    spec, fx = _spec_and_fixed(joint_model, free, fixed, None, None)
    # start: per-band closed-form fits give σa and a log-log line for σs′(λ).
    per = fit_profiles(r, Rb, sigma, model=m, fixed=fixed, init=init, solver=solver, max_steps=max_steps, chunk_size=nb)
    ssp = np.clip(per.params["sigma_s_prime"], 1e-6, None)
    slope, icpt = np.polyfit(np.log(wl / lam0), np.log(ssp), 1) if nb > 1 else (0.0, np.log(ssp[0]))
    init = {f"sigma_a[{i}]": float(max(per.params["sigma_a"][i], 1e-6)) for i in range(nb)}
    init.update(a=float(np.exp(icpt)), b=float(-slope))
    y = Rb.reshape(-1)
    s = None if sigma is None else jnp.asarray(sigma, dtype).reshape(-1)
    x = (jnp.asarray(r, dtype), jnp.asarray(wl, dtype))
    return fit(joint_model, x, y, s, spec=spec, fixed=fx, init=init, settings=_settings(dtype, solver, max_steps, None, None))


__all__ = ["fit_profile", "fit_model", "fit_profiles", "fit_bands", "bootstrap", "profile_likelihood"]
