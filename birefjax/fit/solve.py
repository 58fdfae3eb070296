"""Weighted nonlinear least squares with optimistix, covariance with lineax.

For data y_i ± σ_i and a model f(θ, x) the solver minimises

    χ²(θ) = Σ_i ((f(θ, x_i) − y_i)/σ_i)² + Σ_k ((θ_k − μ_k)/s_k)²   (Gaussian priors)

over the unconstrained u (θ = T(u), see :mod:`birefjax.fit.params`), with
``throw=False`` and the result code returned, never raised or swallowed.

Uncertainty (linearised, at the solution θ̂): the Jacobian J_ij = ∂r_i/∂θ_j of
the weighted residuals in *physical* coordinates, by ``jax.jacfwd``, and

    Cov(θ̂) = (JᵀJ)⁻¹             (σ given: absolute weights)
    Cov(θ̂) = χ²_red (JᵀJ)⁻¹      (σ not given: relative weights 1/|y_i|,
                                   scale estimated from the scatter)

computed from the SVD of J with unit-norm columns (a pseudo-inverse with a
relative cutoff, :func:`covariance_from_jacobian`: independent of the
parameters' units and of float32 round-off in JᵀJ, so a rank-deficient or
ill-conditioned problem gives finite numbers and a ``singular`` flag rather
than NaN or a σ 10⁹× too small). Standard errors
are √diag Cov, correlations Cov_ij/(σ_i σ_j), χ²_red = χ²/(n − p).
(Press et al., Numerical Recipes, §15.5-15.6.)

Model noise: a model with ``relative_noise`` (a Monte Carlo table) has its own
relative standard error ε_i; with σ given the residuals use
σ_eff,i = √(σ_i² + (ε_i |y_i|)²), ε evaluated once at the start values.
Goodness of fit (``adequate``, χ² p-value): :mod:`birefjax.fit.adequacy`.

Everything here is written for one data set; :mod:`birefjax.fit.batch` vmaps it.
"""

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from birefjax.errors import InputError

from .adequacy import adequacy, adequacy_note
from .models import ForwardModel, specialized
from .params import ParamSpec

SOLVERS = ("lm", "gauss_newton", "dogleg", "bfgs")


def result_name(code: int) -> str:
    """optimistix result code → its name (``"successful"``, ``"nonlinear_max_steps_reached"``, ...)."""
    for name, item in optx.RESULTS._name_to_item.items():
        if int(item._value) == int(code):
            return name
    return f"unknown({code})"


SUCCESS_CODE = int(optx.RESULTS.successful._value)
MAX_STEPS_CODE = int(optx.RESULTS.nonlinear_max_steps_reached._value)
# A solve that ran out of steps counts as converged when the remaining
# Gauss–Newton step is below this many standard errors (float32 LM can keep
# rejecting steps at the rounding level of χ² without meeting its own test).
OPTIMALITY_SIGMA = 1e-2


def converged_from(code, gn_step_sigma):
    """Solver success, or out of steps but at the optimum (GN step < 0.01 σ)."""
    code = np.asarray(code)
    step = np.asarray(gn_step_sigma)
    return (code == SUCCESS_CODE) | ((code == MAX_STEPS_CODE) & np.isfinite(step) & (step < OPTIMALITY_SIGMA))


def default_tolerances(dtype) -> tuple[float, float]:
    """(rtol, atol) on u and on the loss for the Cauchy termination test:
    1e-8 in float64, 1e-4 in float32 (with 1e-5, ~0.2 % of float32 lanes
    never meet the test: LM keeps rejecting steps at the rounding level)."""
    return (1e-8, 1e-8) if jnp.dtype(dtype) == jnp.float64 else (1e-4, 1e-4)


def make_solver(name: str, rtol: float, atol: float, linear_solver: str = "qr"):
    """The optimistix solver for ``name`` in :data:`SOLVERS`.

    ``linear_solver``: ``"qr"`` (optimistix's defaults, robust) or
    ``"cholesky"`` (normal equations JᵀJ δ = Jᵀr via ``lx.Normal(lx.Cholesky())``:
    squares the condition number, but ≈2× faster for tiny p in big batches).
    """
    if linear_solver not in ("qr", "cholesky"):
        raise InputError(f"unknown linear_solver {linear_solver!r} (qr, cholesky)", key="linear_solver")
    chol = linear_solver == "cholesky"
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky()) if chol else lx.QR())
    if name == "gauss_newton":
        ls = lx.Normal(lx.Cholesky()) if chol else lx.AutoLinearSolver(well_posed=None)
        return optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=ls)
    if name == "dogleg":
        ls = lx.Normal(lx.Cholesky()) if chol else lx.AutoLinearSolver(well_posed=None)
        return optx.Dogleg(rtol=rtol, atol=atol, linear_solver=ls)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    raise InputError(f"unknown solver {name!r}; choose one of {', '.join(SOLVERS)}", key="solver")


@dataclasses.dataclass(frozen=True)
class SolveSettings:
    """Static solver settings (hashable; changing them recompiles)."""

    solver: str = "lm"
    max_steps: int = 256
    rtol: float = 1e-8
    atol: float = 1e-8
    linear_solver: str = "qr"
    # add the model's own relative noise (``ForwardModel.relative_noise``) to σ
    model_noise: bool = False


def _weighted_residual(spec: ParamSpec, model: ForwardModel, params: dict, x, y, w):
    r = (model.fn(params, x) - y) * w
    pr = spec.prior_residuals(params)
    return r if pr is None else jnp.concatenate([r, pr.astype(r.dtype)])


def lane_weights(u0, fixed: dict, x, y, w, *, spec: ParamSpec, model: ForwardModel, settings: SolveSettings):
    """Residual weights of one data set and the model noise added to σ: ``(w, eps)``.

    With ``settings.model_noise`` (a model with ``relative_noise``, σ given)
    w → w/√(1 + (w ε |y|)²), ε = ``model.relative_noise`` at the start ``u0``
    (σ_eff = √(σ² + (ε|y|)²)); else ``w`` and ε = 0.
    """
    if settings.model_noise and model.relative_noise is not None:
        eps = jax.lax.stop_gradient(jnp.ravel(model.relative_noise(spec.unpack(u0, fixed), x))).astype(w.dtype)
        return w / jnp.sqrt(1 + (w * eps * jnp.abs(y)) ** 2), eps
    return w, jnp.zeros_like(w)


def residual_fn(spec: ParamSpec, model: ForwardModel):
    """The weighted residuals r(u; args), args = (fixed, x, y, w), that the solver minimises (Σ r²)."""

    def resid(u, args):
        fx, xx, yy, ww = args
        return _weighted_residual(spec, model, spec.unpack(u, fx), xx, yy, ww)

    return resid


def solve_one(u0, fixed: dict, x, y, w, *, spec: ParamSpec, model: ForwardModel, settings: SolveSettings):
    """Fit one data set. Pure and vmappable.

    **Arguments:** ``u0`` (p,) unconstrained start; ``fixed`` dict of scalars;
    ``x`` model input; ``y`` (n,) data; ``w`` (n,) weights 1/σ (0 masks a point).

    **Returns:** the dict of :func:`lane_summary`. With ``settings.model_noise``
    the weights are those of :func:`lane_weights`.
    """
    solver = make_solver(settings.solver, settings.rtol, settings.atol, settings.linear_solver)
    w, eps = lane_weights(u0, fixed, x, y, w, spec=spec, model=model, settings=settings)
    sol = optx.least_squares(
        residual_fn(spec, model), solver, u0, (fixed, x, y, w), max_steps=settings.max_steps, throw=False
    )
    return lane_summary(sol.value, sol.result._value, sol.stats["num_steps"], fixed, x, y, w, eps, spec=spec, model=model)


def covariance_from_jacobian(J):
    """``(Cov, cond)`` from the weighted-residual Jacobian J (n, p), rank-revealing.

    With the columns scaled to unit norm, J = Jₙ D (D = diag ‖J_j‖), and the
    thin SVD Jₙ = U S Vᵀ,

        Cov = (JᵀJ)⁺ = D⁻¹ V S⁻² Vᵀ D⁻¹,

    keeping the singular values above ``max(n, p) · eps · s₀`` (the usual
    relative cutoff of a pseudo-inverse). Scaling first makes the result
    independent of the parameters' units, and the SVD of J (not of JᵀJ) does
    not square the condition number: forming JᵀJ in float32 for σa = 100,
    σs′ = 0.001 lost the small direction and gave σ 10⁹× too small (issue 29).
    Cov is symmetric positive semi-definite by construction. ``cond`` = s₀/s_min
    of Jₙ (∞ with a zero column: a parameter without influence), the
    ``singular`` test of :func:`finalize`. (Golub & Van Loan, *Matrix
    Computations*, §5.5; Press et al., *Numerical Recipes* §15.4.)
    """
    cn = jnp.sqrt(jnp.sum(J * J, axis=0))
    tiny = jnp.finfo(J.dtype).tiny
    dead = jnp.any(cn <= tiny)
    scale = jnp.where(cn > tiny, cn, 1.0)
    _, s, vt = jnp.linalg.svd(J / scale, full_matrices=False)
    cutoff = max(J.shape) * jnp.finfo(J.dtype).eps * s[0]
    inv_s2 = jnp.where(s > cutoff, 1.0 / jnp.where(s > cutoff, s, 1.0) ** 2, 0.0)
    vs = vt.T / scale[:, None]  # D⁻¹ V
    cov = jnp.matmul(vs * inv_s2, vs.T, precision=jax.lax.Precision.HIGHEST)
    cov = 0.5 * (cov + cov.T)
    cond = jnp.where(dead, jnp.inf, s[0] / jnp.maximum(s[-1], tiny))
    return cov, cond


def lane_summary(u, result, steps, fixed: dict, x, y, w, eps, *, spec: ParamSpec, model: ForwardModel):
    """Everything a fit reports about its solution ``u`` (pure, vmappable).

    **Returns:** dict with ``u``, ``theta`` (p,) physical values, ``cov`` (p, p)
    = (JᵀJ)⁻¹ (unscaled), ``chi2``, ``n_used``, ``result`` (int code),
    ``steps``, ``cond`` (condition number of J), ``gn_step_sigma`` (the
    remaining Gauss–Newton step, max_i |δ_i|/σ_i), ``model`` (n,) prediction,
    ``rel_noise`` (n,) the model's relative noise ``eps`` added to σ (0 when none).
    """
    theta = spec.free_values(u)

    def resid_theta(th):
        p = {n: fixed[n] for n in spec.fixed_names}
        p.update({n: th[i] for i, n in enumerate(spec.free)})
        return _weighted_residual(spec, model, p, x, y, w)

    # Jacobian in physical coordinates as a lineax operator, materialised (n, p).
    jac_op = lx.JacobianLinearOperator(lambda th, _: resid_theta(th), theta, jac="fwd")
    J = lx.materialise(jac_op).as_matrix()
    r_hat = resid_theta(theta)
    cov, cond = covariance_from_jacobian(J)
    # Remaining Gauss–Newton step at the solution, in units of the standard
    # errors: an optimality measure independent of the solver's own test.
    delta = cov @ jnp.matmul(J.T, r_hat, precision=jax.lax.Precision.HIGHEST)
    sd = jnp.sqrt(jnp.maximum(jnp.diagonal(cov), jnp.finfo(cov.dtype).tiny))
    return {
        "u": u,
        "theta": theta,
        "cov": cov,
        "chi2": jnp.sum(r_hat**2),
        "n_used": jnp.sum(w > 0) + len(spec.priors),
        "result": result,
        "steps": steps,
        "cond": cond,
        "gn_step_sigma": jnp.max(jnp.abs(delta) / sd),
        "model": model.fn(spec.unpack(u, fixed), x),
        "rel_noise": eps,
    }


@dataclasses.dataclass
class FitResult:
    """The outcome of one fit (numpy values; never raised, never silent).

    **Attributes:**

    - ``params``: dict of all parameter values (free fitted, fixed as given),
      mm⁻¹ for coefficients.
    - ``stderr``: dict of standard errors of the free parameters (√diag Cov).
    - ``covariance`` (p, p), ``correlation`` (p, p), in the order of ``free``.
    - ``chi2``, ``dof``, ``reduced_chi2``.
    - ``success``: converged *and* not at a bound *and* finite;
      ``converged``: result code "successful", or "max steps reached" with the
      remaining Gauss–Newton step below 0.01 standard errors (``optimality``).
    - ``result``: optimistix result code (int); ``message``: its name.
    - ``at_bound``: dict free name → bool; ``stopped_at_bound``: any of them.
    - ``singular``: J (columns normalised) rank-deficient, cond > 1/√eps, or a
      parameter with no influence (e.g. a model driven to 0 everywhere): the
      parameters are not determined and ``success`` is False.
    - ``steps``, ``time_s``, ``weights`` ("sigma" or "relative"),
      ``model_values`` (prediction at the data), ``start`` (start values).
    - ``adequate``: whether the model describes the data: False when the
      χ² survival probability ``p_value`` (ν = ``dof``) is below 1e-3, i.e.
      χ²_red is improbable for its degrees of freedom; then the standard
      errors are *not* the parameters' uncertainty (``adequacy_note`` says
      so in words). ``None`` without σ (relative weights: nothing to test).
      With a model that has its own noise (``"mc_table"``,
      ``"mc_table_total"``) that noise is part of σ (``model_noise``: the
      relative standard error per point, else None).
    """

    params: dict
    stderr: dict
    covariance: np.ndarray
    correlation: np.ndarray
    free: tuple
    chi2: float
    dof: int
    reduced_chi2: float
    success: bool
    converged: bool
    result: int
    message: str
    at_bound: dict
    stopped_at_bound: bool
    singular: bool
    steps: int
    time_s: float
    weights: str
    model_values: np.ndarray
    start: dict
    model: str = "custom"
    solver: str = "lm"
    optimality: float = float("nan")
    adequate: bool | None = None
    p_value: float | None = None
    model_noise: np.ndarray | None = None

    @property
    def why_not(self) -> str | None:
        """Why ``success`` is False, in words (None when it is True): not
        converged (the solver's message), stopped at a bound (which), a
        singular Jacobian, or non-finite values."""
        if self.success:
            return None
        reasons = []
        if not self.converged:
            reasons.append(f"not converged ({self.message})")
        bound = [k for k, v in self.at_bound.items() if v]
        if bound:
            reasons.append(f"stopped at a bound: {', '.join(bound)}")
        if self.singular:
            reasons.append("singular Jacobian: the free parameters are not determined by these data")
        vals = [self.params[n] for n in self.free] + [self.stderr[n] for n in self.free]
        if not np.all(np.isfinite(vals)):
            reasons.append("non-finite values or standard errors")
        return "; ".join(reasons) or self.message

    @property
    def adequacy_note(self) -> str | None:
        """One line for reports when the fit is inadequate (else None)."""
        if self.adequate is not False:
            return None
        return adequacy_note(self.model, self.reduced_chi2, self.dof, self.p_value)

    def summary(self) -> dict:
        """JSON-able report: values, errors, correlations, χ², code, steps, time."""
        return {
            "model": self.model,
            "solver": self.solver,
            "params": {k: float(v) for k, v in self.params.items()},
            "stderr": {k: float(v) for k, v in self.stderr.items()},
            "free": list(self.free),
            "correlation": np.asarray(self.correlation).tolist(),
            "covariance": np.asarray(self.covariance).tolist(),
            "chi2": self.chi2,
            "dof": self.dof,
            "reduced_chi2": self.reduced_chi2,
            "success": self.success,
            "converged": self.converged,
            "result": self.result,
            "message": self.message,
            "at_bound": dict(self.at_bound),
            "stopped_at_bound": self.stopped_at_bound,
            "singular": self.singular,
            "steps": self.steps,
            "optimality_gn_step_sigma": self.optimality,
            "time_s": self.time_s,
            "weights": self.weights,
            "start": {k: float(v) for k, v in self.start.items()},
            "adequate": self.adequate,
            "chi2_p_value": self.p_value,
            "adequacy_note": self.adequacy_note,
            "why_not_success": self.why_not,
            "model_noise_added": self.model_noise is not None,
        }

    def __repr__(self):
        vals = ", ".join(f"{n}={self.params[n]:.5g}±{self.stderr[n]:.2g}" for n in self.free)
        flag = "ok" if self.success else f"NOT OK ({self.why_not})"
        if self.adequate is False:
            flag += f", INADEQUATE MODEL (χ² p={self.p_value:.2g}: errors are not the uncertainty)"
        return f"FitResult({vals}; χ²_red={self.reduced_chi2:.3g}, steps={self.steps}, {flag})"


def finalize(out: dict, spec: ParamSpec, fixed: dict, start: dict, *, relative: bool, elapsed: float, model_name: str, solver: str) -> FitResult:
    """Host-side: numpy arrays from :func:`solve_one` → :class:`FitResult`."""
    theta = np.asarray(out["theta"], dtype=np.float64)
    p = spec.n_free
    n = int(out["n_used"])
    dof = max(n - p, 0)
    chi2 = float(out["chi2"])
    red = chi2 / dof if dof > 0 else float("nan")
    cov = np.asarray(out["cov"], dtype=np.float64)
    if relative:
        cov = cov * (red if np.isfinite(red) else np.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.clip(cov / np.outer(sd, sd), -1.0, 1.0)  # |ρ| ≤ 1 (Cauchy–Schwarz); round-off aside
    code = int(out["result"])
    converged = bool(converged_from(code, out["gn_step_sigma"]))
    at_bound = {
        name: bool(t.at_bound(theta[i], start[name]))
        for i, (name, t) in enumerate(zip(spec.free, spec.transforms, strict=True))
    }
    finite = bool(np.all(np.isfinite(theta)) and np.all(np.isfinite(sd)))
    dt = np.asarray(out["cond"]).dtype
    singular = bool(float(out["cond"]) > 1.0 / np.sqrt(np.finfo(dt).eps)) or not np.isfinite(float(out["cond"]))
    params = {k: float(v) for k, v in fixed.items()}
    params.update({name: float(theta[i]) for i, name in enumerate(spec.free)})
    p_value, adequate = adequacy(chi2, dof, relative)
    noise = np.asarray(out["rel_noise"], np.float64) if "rel_noise" in out else None
    return FitResult(
        adequate=adequate,
        p_value=p_value,
        model_noise=noise if noise is not None and np.any(noise > 0) else None,
        params=params,
        stderr={name: float(sd[i]) for i, name in enumerate(spec.free)},
        covariance=cov,
        correlation=corr,
        free=spec.free,
        chi2=chi2,
        dof=dof,
        reduced_chi2=red,
        success=converged and not any(at_bound.values()) and finite and not singular,
        converged=converged,
        result=code,
        message=result_name(code) + ("" if code == SUCCESS_CODE or not converged else " (at the optimum: GN step < 0.01 σ)"),
        optimality=float(out["gn_step_sigma"]),
        at_bound=at_bound,
        stopped_at_bound=any(at_bound.values()),
        singular=singular,
        steps=int(out["steps"]),
        time_s=elapsed,
        weights="relative" if relative else "sigma",
        model_values=np.asarray(out["model"]),
        start={k: float(v) for k, v in start.items()},
        model=model_name,
        solver=solver,
    )


def with_model_noise(settings: SolveSettings, model: ForwardModel, relative: bool) -> SolveSettings:
    """``settings`` with ``model_noise`` on when the model has its own noise
    and σ is given (relative weights have no absolute σ to add it to)."""
    return dataclasses.replace(settings, model_noise=bool(model.relative_noise is not None and not relative))


@functools.lru_cache(maxsize=64)
def _compiled_single(spec: ParamSpec, model: ForwardModel, settings: SolveSettings):
    def run(u0, fixed, x, y, w):
        return solve_one(u0, fixed, x, y, w, spec=spec, model=model, settings=settings)

    return jax.jit(run)


def data_weights(y, sigma, dtype):
    """Residual weights ``1/σ`` (``sigma`` given) or relative weights ``1/y``
    (0 where ``y <= 0``) when it is not; returns ``(w, relative)``."""
    if sigma is None:
        return jnp.where(y > 0, 1.0 / jnp.where(y > 0, y, 1.0), 0.0).astype(dtype), True
    return jnp.broadcast_to(1.0 / jnp.asarray(sigma, dtype=dtype), jnp.shape(y)), False


def start_values(model: ForwardModel, spec: ParamSpec, init: dict | None, guess) -> dict:
    """Start values for the free parameters, by precedence ``init`` > the
    model's closed form > ``model.defaults`` > :data:`GENERIC_START`.

    ``guess()`` evaluates the closed form (``model.initial``) and is called only
    when some free parameter has no ``init``; values are returned as given (the
    caller casts and broadcasts: one data set or a batch).
    """
    init = dict(init or {})
    for n in init:
        if n not in spec.free:
            raise InputError(f"init given for {n!r}, which is not free (free: {', '.join(spec.free)})", key="init")
    missing = [n for n in spec.free if n not in init]
    guessed = guess() if missing and model.initial is not None else {}
    start = {}
    for n in spec.free:
        if n in init:
            start[n] = init[n]
        elif n in guessed:
            start[n] = guessed[n]
        else:
            start[n] = model.defaults.get(n, GENERIC_START.get(n.split("[")[0], 1.0))
    return start


def resolve_start(model: ForwardModel, spec: ParamSpec, x, y, fixed: dict, init: dict | None, dtype) -> dict:
    """:func:`start_values` for one data set, as ``dtype`` arrays."""
    guess = lambda: model.initial(x, y, {k: jnp.asarray(v, dtype) for k, v in fixed.items()})
    return {n: jnp.asarray(v, dtype=dtype) for n, v in start_values(model, spec, init, guess).items()}


# Generic starts (mm⁻¹) when neither init nor a closed form is available.
GENERIC_START = {"sigma_a": 0.01, "sigma_s_prime": 1.0, "sigma_s": 1.0, "sigma_t": 1.0, "g": 0.0, "eta": 1.3, "a": 1.0, "b": 1.0, "delta_n": 0.0}


def fit(model, x, y, sigma=None, *, spec: ParamSpec, fixed: dict, init=None, settings: SolveSettings, path=None,
        mask=None) -> FitResult:
    """Fit one data set with a :class:`ForwardModel` (data already validated)."""
    model = specialized(model, fixed)
    y = jnp.asarray(y)
    data_dtype = y.dtype
    # optimistix keeps solver state (e.g. the LM damping) in the default float
    # dtype, so with x64 on a float32 problem would mix dtypes: solve in the
    # wider of the two and hand the model values back in the data's dtype.
    dtype = np.promote_types(np.dtype(data_dtype), np.dtype(jnp.zeros(()).dtype))
    y = y.astype(dtype)
    x = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), x)
    w, relative = data_weights(y, sigma, dtype)
    if mask is not None:
        w = jnp.where(mask, w, jnp.zeros_like(w))
    settings = with_model_noise(settings, model, relative)
    fixed_arr = {k: jnp.asarray(v, dtype=dtype) for k, v in fixed.items()}
    if int(jnp.sum(w > 0)) + len(spec.priors) < spec.n_free:
        raise InputError(f"{int(jnp.sum(w > 0))} usable points for {spec.n_free} free parameters", path=path)
    t0 = time.perf_counter()
    start = resolve_start(model, spec, x, y, fixed_arr, init, dtype)
    u0 = spec.pack(start, dtype)
    out = _compiled_single(spec, model, settings)(u0, fixed_arr, x, y, w)
    out = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))
    out["model"] = out["model"].astype(data_dtype)
    elapsed = time.perf_counter() - t0
    return finalize(
        out, spec, {k: float(v) for k, v in fixed.items()}, {k: float(v) for k, v in start.items()},
        relative=relative, elapsed=elapsed, model_name=model.name, solver=settings.solver,
    )
