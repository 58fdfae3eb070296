r"""χ² over a grid of parameter values, and the linear scale of a model map.

- :func:`chi2_grid`: $\chi^2(a_i, b_j, \dots) = \sum_k w_k^2\,(f_k(p) - y_k)^2$
  with the named parameters set to every combination of the given values and
  the others held at ``params``: one jitted program (nested ``vmap``), forward
  maps only, for profile scans (e.g. χ²(θ) minimised over a Δn grid) and
  pictures of a likelihood surface.
- :func:`least_squares_scale`: the closed-form weighted least-squares factor
  $a = \sum w^2 y f / \sum w^2 f^2$ minimising $\sum w^2 (y - a f)^2$, for a
  map that is linear in one parameter (a beam's power) — the start value
  that puts the fit in units of order 1 (a well-scaled Jacobian in float32).
"""

import jax
import jax.numpy as jnp
import numpy as np

from .models import ForwardModel

__all__ = ["chi2_grid", "least_squares_scale"]


def chi2_grid(model: ForwardModel, params: dict, x, y, weights, **axes) -> np.ndarray:
    """χ² of ``model`` against ``y`` on the outer grid of ``axes``.

    **Arguments:**

    - ``params``: every parameter of ``model.names`` (values for those not
      scanned); cast to the dtype of ``x``'s first leaf.
    - ``x``: the model's abscissa (e.g. ``(xs, ys)`` of a map).
    - ``y``: data, flattened like ``model.fn``'s output.
    - ``weights``: $w = 1/\\sigma$ per point (0 leaves a point out), same shape.
    - ``axes``: ``name=values`` for each scanned parameter, in the order of
      the result's axes.

    **Returns:** ``(len(values_1), len(values_2), ...)`` numpy float64 array.
    """
    names = list(axes)
    if not names:
        raise ValueError("chi2_grid needs at least one parameter axis")
    dt = jax.tree_util.tree_leaves(x)[0].dtype
    base = {k: jnp.asarray(v, dt) for k, v in params.items()}
    yv = jnp.ravel(jnp.asarray(y, dt))
    wv = jnp.ravel(jnp.asarray(weights, dt))

    def chi2(*vals):
        p = dict(base, **dict(zip(names, vals, strict=True)))
        return jnp.sum(((model.fn(p, x) - yv) * wv) ** 2)

    f = chi2
    for i in reversed(range(len(names))):  # innermost vmap over the last axis
        f = jax.vmap(f, tuple(0 if j == i else None for j in range(len(names))))
    grid = jax.jit(f)(*(jnp.asarray(axes[n], dt) for n in names))
    return np.asarray(grid, np.float64)


def least_squares_scale(y, f, *, sigma=None, usable=None) -> float:
    """$a = \\sum w^2 y f / \\max(\\sum w^2 f^2, 10^{-300})$ with $w = 1/\\sigma$
    (1 without ``sigma``) over the ``usable`` points (all without a mask;
    the others, NaN or not, take no part): the factor that best matches
    ``a · f`` to ``y`` in weighted least squares (numpy, in the inputs'
    precision)."""
    f = np.asarray(f)
    ok = np.ones(np.shape(y), bool) if usable is None else np.asarray(usable, bool)
    y = np.where(ok, y, 0.0)
    w2 = np.where(ok, 1.0 if sigma is None else 1.0 / np.where(ok, sigma, 1.0) ** 2, 0.0)
    return float((w2 * y * f).sum() / max((w2 * f * f).sum(), 1e-300))
