"""Fitting Δn and the optic axis to a beam-spot map (mm, mm⁻¹, mm⁻², radians).

The forward model is the renderer's pencil-beam slab map
(:func:`birefjax.render.beam_spot_maps`): a beam of unit power arrives at the
origin along d = (sin i, 0, −cos i) (incidence ``i`` in the x–z plane,
travelling towards +x) on a flat uniaxial slab filling z < 0; the map R(x, y)
(mm⁻²) is the once-scattered o and e exitance plus the multiple scattering
of the package's one birefringent boundary model
(:func:`birefjax.scatter.boundary_modes`, depolarised η_mix = ½(η_o + η̄_e),
the same as the cup's gather and ``scatter.birefringent_profile``). The
optic axis is

    c(θ, φ) = (sin θ cos φ, sin θ sin φ, cos θ),

θ = ``axis_theta`` the tilt from the surface normal, φ = ``axis_phi`` the
azimuth from the plane of incidence (radians). Δn (``delta_n``) and the axis
act on the map through the e-ray direction (refraction + walk-off), the
Fresnel o/e split T_o, T_e and the effective e-mode index η̄_e of the
diffusion boundary.

Symmetries (exact, tested): c and −c are the same axis, so (θ, φ) ≡ (π − θ,
φ + π) ≡ (−θ, φ + π); with φ fixed, θ is defined modulo π and is reported
in (−π/2, π/2]. φ → −φ mirrors the map in y (the plane of incidence is a
mirror plane). At normal incidence θ → −θ mirrors it in x. Δn = 0 makes the
map independent of the axis (no information on θ, φ: a singular fit).

- :func:`beam_spot_model` → :class:`~birefjax.fit.ForwardModel` with
  parameters :data:`PARAMS`, x = ``(xs, ys)`` pixel centres (mm), prediction
  the flattened map (ny·nx,) (one compile per settings/term/supersample).
- :func:`synthetic_beam_spot` noisy maps (Poisson at a photon count, or
  Gaussian).
- :func:`fit_beam_spot` multi-start fit (tilt branches, Δn sign) with
  identifiability warnings → :class:`BeamSpotFit`.
- :func:`medium_params`, :func:`optic_axis_from_angles`,
  :func:`wrap_axis_angles`, :func:`identifiability`.
"""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.errors import InputError
from birefjax.optics.frame import beam_direction, optic_axis_from_angles

from .models import ForwardModel
from .solve import FitResult

PARAMS = (
    "delta_n", "axis_theta", "axis_phi", "sigma_a", "sigma_s_prime", "g", "n_o", "n_outside", "incidence", "power",
)
"""Model parameters: Δn; axis tilt θ and azimuth φ (rad); σa, σs′ (mm⁻¹);
HG g; n_o; outside index; beam incidence (rad, polar angle in the x–z plane);
``power``: overall scale of the map (incident power × detector gain; 1 for a
map per unit incident power)."""

# A fit whose remaining Gauss–Newton step exceeds this many σ is not at a minimum.
STUCK_SIGMA = 1.0
DEFAULTS = {"axis_phi": 0.0, "g": 0.0, "n_outside": 1.0, "power": 1.0}
TERMS = ("total", "single_o", "single_e", "multiple")


def wrap_axis_angles(theta, phi=None):
    """Canonical angles of an axis line (numpy).

    With ``phi`` None (azimuth held fixed): θ modulo π into (−π/2, π/2].
    With ``phi``: (θ, φ) with θ ∈ [0, π/2], φ ∈ (−π, π], using c ≡ −c.
    """
    th = float(theta)
    if phi is None:
        w = (th + math.pi / 2) % math.pi - math.pi / 2
        return math.pi / 2 if w == -math.pi / 2 else w
    c = np.array([math.sin(th) * math.cos(phi), math.sin(th) * math.sin(phi), math.cos(th)])
    if c[2] < 0:
        c = -c
    t = math.acos(min(1.0, c[2]))
    p = math.atan2(c[1], c[0]) if t > 0 else 0.0
    return t, (math.pi if p <= -math.pi else p)


@functools.lru_cache(maxsize=16)
def beam_spot_model(settings=None, *, term: str = "total", supersample: int = 1) -> ForwardModel:
    """The beam-spot map as a :class:`ForwardModel` (cached: one object, hence
    one compile, per ``(settings, term, supersample)``).

    ``fn(params, (xs, ys))`` builds ``Medium.from_reduced(σa, σs′, g, n_o,
    Δn, c(θ, φ), n_outside)`` and returns ``power ·
    beam_spot_maps(d(i), medium, xs, ys, settings)[term]`` flattened to
    (ny·nx,), mm⁻² per unit power. Scalar (one-band) coefficients.
    ``settings``: :class:`~birefjax.render.RenderSettings` (default
    ``RenderSettings(samples_per_ray=16)``); it must keep ``single_e`` on for
    Δn and the axis to matter.
    """
    from birefjax.medium import Medium
    from birefjax.render import RenderSettings, beam_spot_maps

    if term not in TERMS:
        raise InputError(f"unknown map term {term!r}; choose one of {', '.join(TERMS)}", key="term")
    st = RenderSettings(samples_per_ray=16) if settings is None else settings
    ss = int(supersample)

    def fn(p, x):
        xs, ys = x
        med = Medium.from_reduced(
            p["sigma_a"], p["sigma_s_prime"], p["g"], n_o=p["n_o"], delta_n=p["delta_n"],
            optic_axis=optic_axis_from_angles(p["axis_theta"], p["axis_phi"]), n_outside=p["n_outside"],
        )
        maps = beam_spot_maps(beam_direction(jnp.asarray(p["incidence"])), med, xs, ys, st, supersample=ss)
        return p["power"] * jnp.ravel(maps[term])

    return ForwardModel(fn, PARAMS, dict(DEFAULTS), None, name=f"beam_spot_{term}")


def medium_params(medium, *, incidence=None) -> dict:
    """Scalar model parameters (floats) of a one-band :class:`~birefjax.medium.Medium`
    (the axis as canonical (θ, φ)); ``incidence`` in radians if given."""
    ax = np.asarray(medium.optic_axis, np.float64)
    th = math.acos(max(-1.0, min(1.0, ax[2])))
    ph = math.atan2(ax[1], ax[0]) if th > 0 else 0.0
    th, ph = wrap_axis_angles(th, ph)
    out = {
        "delta_n": float(np.ravel(medium.delta_n)[0]), "axis_theta": th, "axis_phi": ph,
        "sigma_a": float(np.ravel(medium.sigma_a)[0]), "sigma_s_prime": float(np.ravel(medium.sigma_s_prime)[0]),
        "g": float(np.ravel(medium.g)[0]), "n_o": float(np.ravel(medium.n_o)[0]),
        "n_outside": float(np.ravel(medium.n_outside)[0]), "power": 1.0,
    }
    if incidence is not None:
        out["incidence"] = float(incidence)
    return out


@functools.lru_cache(maxsize=16)
def _jitted_fn(model: ForwardModel):
    return jax.jit(model.fn)


def synthetic_beam_spot(key, params: dict, xs, ys, *, noise: str = "poisson", photons: float = 1e8,
                        rel_sigma: float = 0.01, floor: float = 0.0, model: ForwardModel | None = None):
    """A noisy beam-spot map from known ``params`` → ``(y, sigma)``, each (ny, nx).

    - ``"poisson"``: counts k ~ Poisson(f A N) per pixel (A the pixel area,
      mm²; N = ``photons`` incident); y = k/(A N), σ = √max(k, 1)/(A N).
    - ``"gaussian"``: σ = ``rel_sigma`` f + ``floor`` max f (a relative term
      plus a camera-like floor), y = f + σ ε.
    - ``"none"``: y = f, σ as for ``"gaussian"``.
    """
    if noise not in ("poisson", "gaussian", "none"):
        raise InputError(f"unknown noise model {noise!r} (poisson, gaussian, none)", key="noise")
    m = beam_spot_model() if model is None else model
    xs, ys = jnp.asarray(xs), jnp.asarray(ys)
    dtype = xs.dtype
    p = {k: jnp.asarray(v, dtype) for k, v in {**DEFAULTS, **params}.items()}
    f = _jitted_fn(m)(p, (xs, ys)).reshape(ys.shape[0], xs.shape[0])
    if noise == "poisson":
        area = jnp.abs((xs[1] - xs[0]) * (ys[1] - ys[0]))
        scale = area * photons
        k = jax.random.poisson(key, f * scale, f.shape).astype(dtype)
        return k / scale, jnp.sqrt(jnp.maximum(k, 1.0)) / scale
    s = rel_sigma * f + floor * jnp.max(f)
    if noise == "none":
        return f, s
    return f + s * jax.random.normal(key, f.shape, dtype), s


def identifiability(fit: FitResult, *, corr_threshold: float = 0.95) -> list[str]:
    """Warnings on what a beam-spot fit could not pin down (empty = none).

    Flags: a singular Jacobian; |ρ| ≥ ``corr_threshold`` between two free
    parameters; a nearly undetermined combination (condition number of the
    correlation matrix > 1e4); a covariance that the precision cannot resolve
    (JᵀJ has cond ≈ cond(ρ)², so cond(ρ)² · eps > 1e-2: seen in float32 with
    σa, σs′, Δn and θ all free); Δn within 2σ of 0 (the axis is then undetermined); a tilt
    within 2σ of 0 or of ±90° (the map's θ-derivative vanishes at normal
    incidence by the θ → −θ mirror, and θ ≡ θ ± π); any relative error above 50 %.
    """
    out = []
    free = list(fit.free)
    if fit.singular:
        out.append("singular Jacobian: some free parameters have no independent effect on the map")
    corr = np.asarray(fit.correlation)
    for i in range(len(free)):
        for j in range(i + 1, len(free)):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) >= corr_threshold:
                out.append(f"{free[i]} and {free[j]} are strongly correlated (rho = {corr[i, j]:+.3f})")
    if len(free) > 1 and np.all(np.isfinite(corr)):
        ev = np.linalg.eigvalsh(0.5 * (corr + corr.T))
        cond = float(ev[-1] / max(ev[0], 1e-300))
        eps = float(np.finfo(np.asarray(fit.model_values).dtype).eps) if np.asarray(fit.model_values).dtype.kind == "f" else 2.2e-16
        if cond > 1e4:
            out.append(f"a combination of the free parameters is nearly undetermined (cond(rho) = {cond:.3g})")
        if cond * cond * eps > 1e-2:
            out.append(f"the covariance is not resolved in this precision (cond(rho)^2 * eps = {cond * cond * eps:.2g}): "
                       "values and errors are unreliable; refit in float64 or fix parameters")
    sd = fit.stderr
    if "delta_n" in sd and abs(fit.params["delta_n"]) < 2 * sd["delta_n"]:
        out.append("delta_n is within 2 sigma of 0: the optic axis is not determined")
    if "axis_theta" in sd:
        th, s = fit.params["axis_theta"], sd["axis_theta"]
        if abs(th) < 2 * s:
            out.append("axis_theta is within 2 sigma of 0 (axis along the normal): tilt sign not determined")
        if abs(abs(th) - math.pi / 2) < 2 * s:
            out.append("axis_theta is within 2 sigma of 90 deg: theta = +90 and -90 deg are the same axis")
    for k, s in sd.items():
        v = fit.params[k]
        if k != "axis_theta" and np.isfinite(s) and v != 0 and s > 0.5 * abs(v):
            out.append(f"{k} has a relative error above 50 % ({v:.4g} +- {s:.2g})")
    return out


@dataclasses.dataclass
class BeamSpotFit:
    """A multi-start beam-spot fit.

    ``fit``: the :class:`~birefjax.fit.FitResult` of the best start (lowest χ²
    among successful fits; angles wrapped, see :func:`wrap_axis_angles`);
    ``branches``: one dict per start (start, params, χ², success) ;
    ``minima``: the distinct local minima found, best first, with Δχ²;
    ``ambiguous``: another distinct minimum within ``ambiguity_dchi2`` of the best;
    ``warnings``: :func:`identifiability` lines plus the ambiguity;
    ``reliable``: successful, not ambiguous, and no undetermined or
    unresolved combination of parameters.
    """

    fit: FitResult
    branches: list
    minima: list
    ambiguous: bool
    warnings: list

    params = property(lambda self: self.fit.params)
    stderr = property(lambda self: self.fit.stderr)
    success = property(lambda self: self.fit.success)
    result = property(lambda self: self.fit.result)
    correlation = property(lambda self: self.fit.correlation)
    reduced_chi2 = property(lambda self: self.fit.reduced_chi2)

    @property
    def reliable(self) -> bool:
        bad = ("nearly undetermined", "not resolved", "singular", "poor fit", "Gauss-Newton step")
        return bool(self.fit.success and not self.ambiguous and not any(b in w for w in self.warnings for b in bad))

    def summary(self) -> dict:
        s = self.fit.summary()
        s.update(branches=self.branches, minima=self.minima, ambiguous=self.ambiguous, warnings=list(self.warnings),
                 reliable=self.reliable)
        return s

    def __repr__(self):
        return f"BeamSpotFit({self.fit!r}, minima={len(self.minima)}, ambiguous={self.ambiguous})"


def _wrapped(fit: FitResult) -> FitResult:
    """Canonical axis angles (:func:`wrap_axis_angles`). When the wrap maps θ
    to −θ + kπ (possible with φ free), the sign of θ's covariances flips."""
    if "axis_theta" not in fit.free:
        return fit
    p = dict(fit.params)
    th0 = p["axis_theta"]
    if "axis_phi" in fit.free:
        p["axis_theta"], p["axis_phi"] = wrap_axis_angles(th0, p["axis_phi"])
    else:
        p["axis_theta"] = wrap_axis_angles(th0)
    cov, corr = np.array(fit.covariance), np.array(fit.correlation)
    if math.sin(2 * p["axis_theta"]) * math.sin(2 * th0) < 0:
        i = list(fit.free).index("axis_theta")
        for a in (cov, corr):
            a[i, :] *= -1
            a[:, i] *= -1
    return dataclasses.replace(fit, params=p, covariance=cov, correlation=corr)


def _starts(free, init: dict, n_tilt: int, flip_delta_n: bool) -> list[dict]:
    base = dict(init)
    out = [base]
    if "axis_theta" in free and n_tilt > 1:
        for k in range(1, n_tilt):
            s = dict(base)
            s["axis_theta"] = wrap_axis_angles(base["axis_theta"] + k * math.pi / n_tilt)
            out.append(s)
    if flip_delta_n and "delta_n" in free and base.get("delta_n", 0.0) != 0.0:
        s = dict(base)
        s["delta_n"] = -base["delta_n"]
        out.append(s)
    return out


def fit_beam_spot(data, xs, ys, sigma=None, *, incidence_deg: float, free=("delta_n", "axis_theta"), fixed=None,
                  init=None, settings=None, term: str = "total", supersample: int = 1, n_tilt_starts: int = 4,
                  flip_delta_n: bool = True, ambiguity_dchi2: float = 9.0, bounds=None, priors=None, solver: str = "lm",
                  max_steps: int = 256, mask=None) -> BeamSpotFit:
    """Fit a beam-spot map (ny, nx) (mm⁻² per unit power, pixel centres
    ``xs``, ``ys`` in mm) for Δn and the optic axis (and any other of :data:`PARAMS`).

    **Arguments:**

    - ``sigma``: per-pixel σ (ny, nx) (recommended; without it relative
      weights, covariance scaled by χ²_red).
    - ``incidence_deg``: beam polar angle in the x–z plane (fixed).
    - ``free``: fitted names; ``fixed``: known values (e.g.
      :func:`medium_params` of the known scattering; names that are free are
      ignored there); ``init``: start values of the free parameters (required
      for ``delta_n``, ``axis_theta``: give the expected sign of Δn; another
      free name without a start begins at its ``fixed`` value if given).
    - ``n_tilt_starts``: the tilt is started at ``init`` and at n − 1 further
      values spaced π/n (modulo π); with ``flip_delta_n`` Δn is also started
      with the opposite sign. A start that stops with a remaining Gauss–Newton
      step above :data:`STUCK_SIGMA` σ (a kink of the discretised map) is
      restarted from θ ± max(5σ, 0.02 rad). Every start reuses one compile.
    - ``ambiguity_dchi2``: another distinct minimum with χ² − χ²_best below
      this (×χ²_red without σ) marks the result ``ambiguous`` (9 ≈ 3σ for one
      parameter).
    - ``mask``: optional bool (ny, nx), False leaves a pixel out (weight 0,
      e.g. a saturated pixel of a measured image, :class:`~birefjax.fit.BeamSpot`
      ``.mask``); the values of masked pixels need only be finite.

    **Returns:** :class:`BeamSpotFit` (``.params``, ``.stderr``, ``.success``,
    ``.reliable``, ``.warnings``, ``.minima``). Nothing is raised for a failed fit.
    """
    from .api import fit_model

    free = tuple(free)
    init = dict(init or {})
    for n in free:
        if n not in init:
            if n in ("delta_n", "axis_theta"):
                raise InputError(f"init must give a start for {n!r}", key="init")
            if n in (fixed or {}):
                init[n] = float(fixed[n])
    fx = {k: float(v) for k, v in (fixed or {}).items() if k not in free}
    fx["incidence"] = math.radians(float(incidence_deg))
    y = jnp.asarray(data)
    xs, ys = jnp.asarray(xs, y.dtype), jnp.asarray(ys, y.dtype)
    if y.shape != (ys.shape[0], xs.shape[0]):
        raise InputError(f"map shape {y.shape} does not match (len(ys), len(xs)) = {(ys.shape[0], xs.shape[0])}", key="data")
    if mask is not None and np.shape(mask) != y.shape:
        raise InputError(f"mask shape {np.shape(mask)} does not match the map {y.shape}", key="mask")
    model = beam_spot_model(settings, term=term, supersample=supersample)
    run = lambda s: _wrapped(fit_model(model, (xs, ys), y, sigma, free=free, fixed=fx, init=s, bounds=bounds,
                                       priors=priors, solver=solver, max_steps=max_steps,
                                       mask=None if mask is None else np.asarray(mask, bool).reshape(-1)))
    branches, fits = [], []
    for s in _starts(free, init, int(n_tilt_starts), flip_delta_n):
        r = run(s)
        # The map is only piecewise smooth (TIR onset at fixed quadrature nodes): LM can
        # report success at a kink with a remaining Gauss–Newton step of many σ. Restart
        # from points nudged along the tilt (±max(5σ, 0.02 rad)) and keep the best.
        for sign in (1.0, -1.0):
            if not (r.optimality > STUCK_SIGMA and "axis_theta" in free):
                break
            nudge = max(5 * r.stderr["axis_theta"] if np.isfinite(r.stderr["axis_theta"]) else 0.0, 0.02)
            r2 = run({**{k: r.params[k] for k in free}, "axis_theta": r.params["axis_theta"] + sign * nudge})
            if r2.chi2 < r.chi2 or not np.isfinite(r.chi2):
                r = r2
        fits.append(r)
        branches.append({"start": {k: float(v) for k, v in s.items()}, "params": {k: r.params[k] for k in free},
                         "chi2": r.chi2, "success": r.success, "message": r.message,
                         "gn_step_sigma": r.optimality})
    ok = [f for f in fits if f.success and not f.optimality > STUCK_SIGMA] or [f for f in fits if f.success] or fits
    best = min(ok, key=lambda f: f.chi2 if np.isfinite(f.chi2) else np.inf)
    scale = 1.0 if best.weights == "sigma" else (best.reduced_chi2 if np.isfinite(best.reduced_chi2) else 1.0)
    minima = []
    for f in sorted(ok, key=lambda f: f.chi2):
        if not np.isfinite(f.chi2):
            continue
        same = False
        for m in minima:
            d = []
            for k in free:
                diff = f.params[k] - m["params"][k]
                if k == "axis_theta" and "axis_phi" not in free:
                    diff = wrap_axis_angles(diff)
                sd = best.stderr.get(k, 0.0)
                tol = max(3 * sd if np.isfinite(sd) else 0.0, 1e-6 * max(1.0, abs(m["params"][k])))
                d.append(abs(diff) <= tol)
            same = same or all(d)
        if not same:
            minima.append({"params": {k: f.params[k] for k in free}, "chi2": f.chi2,
                           "delta_chi2": (f.chi2 - best.chi2) / scale, "success": f.success})
    ambiguous = any(m["delta_chi2"] < ambiguity_dchi2 for m in minima[1:])
    warns = identifiability(best)
    if best.optimality > STUCK_SIGMA:
        warns.append(f"stopped where the remaining Gauss-Newton step is {best.optimality:.3g} sigma: "
                     "not a minimum (a kink of the discretised model); values are not reliable")
    if best.weights == "sigma" and best.dof > 0:
        z = (best.reduced_chi2 - 1.0) / math.sqrt(2.0 / best.dof)
        if z > 5:
            warns.append(f"poor fit: chi2_red = {best.reduced_chi2:.3g} is {z:.0f} sd above 1 "
                         "(wrong tilt branch, a stuck fit, or a model that does not match the data)")
    if ambiguous:
        alt = [m for m in minima[1:] if m["delta_chi2"] < ambiguity_dchi2]
        desc = "; ".join(", ".join(f"{k}={v:.4g}" for k, v in m["params"].items()) + f" (dchi2={m['delta_chi2']:.2g})" for m in alt)
        warns.append(f"another local minimum fits almost as well: {desc}")
    return BeamSpotFit(best, branches, minima, ambiguous, warns)


__all__ = [
    "PARAMS", "DEFAULTS", "BeamSpotFit", "beam_spot_model", "beam_direction", "fit_beam_spot", "identifiability",
    "medium_params", "optic_axis_from_angles", "synthetic_beam_spot", "wrap_axis_angles",
]
