r"""Levenberg–Marquardt driven from the host over separately compiled programs.

:func:`birefjax.fit.solve.solve_one` compiles the whole solve — start, every
LM step, the final Jacobian and covariance — as one program around
optimistix. optimistix evaluates the model in several places of that program
(the start, the step's linearisation, the trial point; then the summary's
Jacobian and its residual), so a heavy forward model is traced, differentiated
and optimised by XLA several times over: the renderer at its accurate setting
(walls of local thickness with the slab tables' pair kernel, mesh entry
distances, light between surfaces) did not finish compiling in 9–15 min on
the cup (``papers/fit-image.md``). Here the model is compiled as two programs
of its own — the weighted model ``f(θ)`` and ``(f, ∂f/∂θ)`` by ``jax.jacfwd``
(one batched tangent pass for the p free parameters) — and the LM steps are
numpy on the host: p is a handful, the n × p Jacobian is all the host holds.

The iteration is Marquardt's, with Nielsen's damping update (Madsen, Nielsen
& Tingleff, *Methods for non-linear least squares problems*, 2nd ed. 2004,
§3.2, eqs. 3.13–3.16): the step δ solves
$(J^\top J + \lambda D^\top D)\,\delta = -J^\top r$ with D = diag of J's
column norms (scale-invariant; as a least-squares problem on the stacked
$[J;\ \sqrt\lambda D]$, never forming JᵀJ), the gain ratio
$\rho = (\chi^2 - \chi^2_{new}) / (\delta^\top(\lambda D^\top D\delta - J^\top r))$
accepts it when ρ > 0 (then λ ← λ·max(1/3, 1 − (2ρ − 1)³), ν ← 2, else
λ ← λν, ν ← 2ν). It stops as optimistix's Cauchy test does: an accepted step
with |Δu| ≤ atol + rtol |u| and |Δχ²/2| ≤ atol + rtol χ²/2 (componentwise),
or a zero gradient; else after ``max_steps`` steps (or when the damping
overflows: no step lowers χ², the rounding level), reported as "max steps
reached", which :func:`~birefjax.fit.solve.converged_from` counts as converged
when the remaining Gauss–Newton step is below 0.01 σ. The result codes are
optimistix's (:data:`birefjax.fit.solve.SUCCESS_CODE`, ``MAX_STEPS_CODE``),
so :func:`birefjax.fit.solve.finalize` builds the same
:class:`~birefjax.fit.FitResult` (the covariance from J at the solution by
:func:`~birefjax.fit.solve.covariance_from_jacobian`).
"""

import numpy as np

from .solve import MAX_STEPS_CODE, SUCCESS_CODE

__all__ = ["host_levenberg_marquardt"]


def _lm_step(J, r, lam, D):
    """δ minimising ‖J δ + r‖² + λ‖D δ‖² (stacked least squares)."""
    p = J.shape[1]
    A = np.concatenate([J, np.sqrt(lam) * np.diag(D)], axis=0)
    b = np.concatenate([-r, np.zeros(p)])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def host_levenberg_marquardt(residual, residual_jacobian, u0, *, rtol: float, atol: float, max_steps: int,
                             lam0: float = 1e-3) -> dict:
    """Minimise Σ r(u)² from ``u0`` (numpy, (p,)).

    **Arguments:** ``residual(u) -> r`` (n,) and ``residual_jacobian(u) ->
    (r, J)`` (J (n, p) = ∂r/∂u), both numpy float64 (the callers run the
    compiled programs); ``rtol``, ``atol``, ``max_steps`` as for optimistix's
    solvers; ``lam0``: the start damping relative to J's column norms.

    **Returns:** ``{"u", "result", "steps", "evaluations", "jacobians"}``:
    the solution, an optimistix result code (successful, or max steps
    reached), the LM steps taken (accepted and rejected), and how many times
    each program ran.
    """
    u = np.asarray(u0, np.float64).copy()
    r, J = residual_jacobian(u)
    n_eval, n_jac = 0, 1
    f = 0.5 * float(r @ r)
    lam, nu = float(lam0), 2.0
    result = MAX_STEPS_CODE
    steps = 0
    while steps < max_steps:
        if not (np.all(np.isfinite(J)) and np.isfinite(f)):
            break
        g = J.T @ r
        D = np.sqrt(np.sum(J * J, axis=0))
        D = np.where(D > 0, D, 1.0)
        if not np.any(g):
            result = SUCCESS_CODE  # a zero gradient: at the optimum already
            break
        delta = _lm_step(J, r, lam, D)
        steps += 1
        u_new = u + delta
        r_new = residual(u_new)
        n_eval += 1
        f_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
        pred = 0.5 * float(delta @ (lam * D * D * delta - g))
        rho = (f - f_new) / pred if pred > 0 else -1.0
        if rho > 0 and np.isfinite(f_new):
            small_u = np.all(np.abs(delta) <= atol + rtol * np.abs(u_new))
            small_f = abs(f - f_new) <= atol + rtol * f_new
            u, f = u_new, f_new
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if small_u and small_f:
                result = SUCCESS_CODE
                break
            r, J = residual_jacobian(u)
            n_jac += 1
        else:
            lam *= nu
            nu *= 2.0
            if not np.isfinite(lam) or lam > 1e30:  # no step reduces χ² (rounding): finalize's GN-step test decides
                break
    return {"u": u, "result": int(result), "steps": steps, "evaluations": n_eval, "jacobians": n_jac}
