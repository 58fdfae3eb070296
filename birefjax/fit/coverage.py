r"""Coverage of the fitted 1σ intervals over noise draws.

A fit's standard errors are honest when, over many independent data sets
drawn from known parameters $p^\star$, the pulls $z = (\hat p - p^\star)/\hat\sigma$
have mean ≈ 0 and standard deviation ≈ 1, so that about 68.3 % of the
intervals $\hat p \pm \hat\sigma$ hold $p^\star$.

- :func:`interval_coverage`: those statistics from estimates and their
  standard errors (numpy).
- :func:`beam_spot_coverage`: draws noisy beam-spot maps from known
  parameters (:func:`~birefjax.fit.beam_spot.synthetic_beam_spot`), fits them
  all in one batched compile (:func:`~birefjax.fit.batch.fit_batch`, every
  lane started from the same point) and summarises them; a lane that
  "converged" with a remaining Gauss–Newton step above
  :data:`~birefjax.fit.beam_spot.STUCK_SIGMA` standard errors stopped at a
  kink, not a minimum, and is left out (counted as stuck).
"""

import jax
import numpy as np

from .batch import fit_batch
from .beam_spot import STUCK_SIGMA, synthetic_beam_spot
from .params import make_spec
from .solve import SolveSettings, default_tolerances

__all__ = ["beam_spot_coverage", "interval_coverage"]


def interval_coverage(values, stderr, truth: float) -> dict:
    """Coverage statistics of ``values ± stderr`` (1-D, one per draw) around ``truth``:
    ``{"within_1sigma", "pull_sd", "pull_mean", "mean_stderr", "sd_of_estimates"}``
    (fraction with |z| ≤ 1; sample standard deviations with ddof = 1, NaN for
    fewer than 2 draws)."""
    v, e = np.asarray(values), np.asarray(stderr)
    z = (v - truth) / e
    return {
        "within_1sigma": float(np.mean(np.abs(z) <= 1)),
        "pull_sd": float(np.std(z, ddof=1)) if z.size > 1 else float("nan"),
        "pull_mean": float(np.mean(z)),
        "mean_stderr": float(np.mean(e)),
        "sd_of_estimates": float(np.std(v, ddof=1)) if v.size > 1 else float("nan"),
    }


def beam_spot_coverage(key, model, truth: dict, xs, ys, *, draws: int, free, init: dict, chunk_size: int = 32,
                       **noise) -> dict:
    """Fit ``draws`` noisy maps of ``model`` at ``truth`` (``noise``: the
    keywords of :func:`~birefjax.fit.beam_spot.synthetic_beam_spot`) in one
    batched compile, every lane started at ``init`` (the ``free`` values;
    e.g. the best fit of one map, so that every lane is on the same branch).

    Returns ``{"draws", "n_ok", "n_stuck", "time_s", "within_1sigma",
    "pull_sd", "pull_mean", "mean_stderr", "sd_of_estimates"}`` — the last
    five as ``{name: value}`` over the free parameters
    (:func:`interval_coverage` of the lanes that succeeded and are not stuck).
    """
    keys = jax.random.split(key, draws)
    Y, S = jax.vmap(lambda k: synthetic_beam_spot(k, truth, xs, ys, model=model, **noise))(keys)
    Y, S = Y.reshape(draws, -1), S.reshape(draws, -1)
    fixed = {k: v for k, v in truth.items() if k not in free}
    spec = make_spec(model.names, free, fixed)
    rtol, atol = default_tolerances(Y.dtype)
    res = fit_batch(model, (xs, ys), Y, S, spec=spec, fixed=fixed, init={k: init[k] for k in free},
                    settings=SolveSettings(rtol=rtol, atol=atol), chunk_size=min(chunk_size, draws))
    stuck = res.success & ~(np.asarray(res.optimality) <= STUCK_SIGMA)
    ok = res.success & ~stuck
    out = {"draws": draws, "n_ok": int(ok.sum()), "n_stuck": int(stuck.sum()), "time_s": res.time_s, "within_1sigma": {},
           "pull_sd": {}, "pull_mean": {}, "mean_stderr": {}, "sd_of_estimates": {}}
    for k in free:
        for stat, value in interval_coverage(res.params[k][ok], res.stderr[k][ok], truth[k]).items():
            out[stat][k] = value
    return out
