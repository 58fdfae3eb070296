r"""Fitting annulus averages: the model averaged over each radial bin.

A measured or simulated radial profile is rarely R(r) at a point: a Monte
Carlo tally, a camera image's azimuthal average or a fibre probe gives the
mean of R over an annulus [r_lo, r_hi],

$$\bar R = \frac{\int_{r_{lo}}^{r_{hi}} R(r)\,2\pi r\,dr}{\pi (r_{hi}^2 - r_{lo}^2)},$$

which differs from R at the geometric centre by the profile's log-log slope
and curvature over the bin (≈ 0.4–0.7 % for bins 1.19× wide, enough to move a
fitted σa by +2.4 % at albedo′ 0.99 — `experiments/fit_bias_results.md`).
:func:`annulus_averaged` wraps a :class:`~birefjax.fit.models.ForwardModel`
so that it predicts those means: Gauss–Legendre in u = ln r on each annulus
(area element 2π r² du; an inner disc [0, r_hi] in r with weight 2π r dr).
"""

import dataclasses

import numpy as np

from ..errors import InputError
from .models import ForwardModel, specialized

_CACHE: dict = {}


def annulus_nodes(r_edges, n_nodes: int = 4):
    """(nodes (n, q), weights (n, q)) in mm: Gauss–Legendre nodes on each
    annulus of ``r_edges`` (n + 1, increasing, ≥ 0) with weights that sum to
    1 per annulus (the area average above)."""
    e = np.asarray(r_edges, np.float64)
    if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or e[0] < 0 or np.any(np.diff(e) <= 0):
        raise InputError("r_edges must be finite, >= 0 and strictly increasing", key="r_edges")
    x, w = np.polynomial.legendre.leggauss(int(n_nodes))
    t, w = 0.5 * (x + 1), 0.5 * w
    lo, hi = e[:-1, None], e[1:, None]
    safe_lo = np.where(lo > 0, lo, 1.0)
    # annuli: r = lo (hi/lo)^t, 2πr dr = 2π r² ln(hi/lo) dt; an inner disc (lo = 0): r = hi t
    r_log = safe_lo * (hi / safe_lo) ** t
    w_log = 2 * np.pi * r_log**2 * np.log(hi / safe_lo) * w
    r_lin, w_lin = hi * t, 2 * np.pi * (hi * t) * hi * w
    nodes = np.where(lo > 0, r_log, r_lin)
    weights = np.where(lo > 0, w_log, w_lin)
    # the rule integrates the area itself to ≈ 1e-6 (r² is exponential in u); dividing by its own
    # sum instead of π(r_hi² − r_lo²) keeps a constant profile exact
    return nodes, weights / weights.sum(axis=-1, keepdims=True)


def annulus_averaged(model: ForwardModel, r_edges, n_nodes: int = 4, *, n_points: int | None = None,
                     path=None) -> ForwardModel:
    """``model`` predicting the area average of R over each annulus of
    ``r_edges`` (n + 1 edges for n data points, mm); its ``x`` (the data's
    radii) only sets the closed-form start and the model's own noise, which
    are taken at the given radii. ``n_points``: the data's length, checked
    against the edges (an ``InputError`` naming ``r_edges`` and ``path``).
    The nodes are constants of the model: cached per (model, edges, nodes),
    so repeated fits on one grid compile once, and other edges compile anew."""
    if n_points is not None and np.shape(r_edges) != (n_points + 1,):
        raise InputError(f"r_edges has shape {np.shape(r_edges)}, expected ({n_points + 1},) for {n_points} points",
                         key="r_edges", path=path)
    nodes, weights = annulus_nodes(r_edges, n_nodes)
    grid_key = (nodes.tobytes(), int(n_nodes))
    import jax.numpy as jnp

    def wrap(m):
        key = (id(m), grid_key)
        hit = _CACHE.get(key)
        if hit is not None and hit[0] is m:
            return hit[1]

        def fn(params, x):
            dt = jnp.asarray(x).dtype
            vals = m.fn(params, jnp.asarray(nodes.ravel(), dt)).reshape(nodes.shape)
            return jnp.sum(jnp.asarray(weights, dt) * vals, axis=-1)

        spec = None if m.specialize is None else (lambda fixed: wrap(specialized(m, fixed)))
        out = dataclasses.replace(m, fn=fn, name=f"{m.name} (annulus averages)", specialize=spec)
        _CACHE[key] = (m, out)
        return out

    return wrap(model)


__all__ = ["annulus_averaged", "annulus_nodes"]
