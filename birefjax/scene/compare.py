"""Comparisons of rendered maps and images: relative errors, centroids,
block means, the Pareto front of (cost, error) and the greedy minimal model.

Pure numpy (float64 on the host), used by the studies that compare model
variants (model_requirements, speed_accuracy, delta_n_sweep), and the
Monte Carlo against a model per radial bin (:func:`annulus_means`,
:func:`z_scores`, :func:`chi2_per_bin`, :func:`profile_agreement`;
boundary_models, profile_tables).
"""

import math

import numpy as np

__all__ = [
    "annulus_means",
    "block_mean",
    "centroid",
    "chi2_per_bin",
    "cheapest_within",
    "greedy_minimal_model",
    "high_frequency_energy",
    "pareto_front",
    "predicted_separation",
    "profile_agreement",
    "recommendations",
    "rel_l2",
    "rel_max",
    "term_report",
    "z_scores",
]


def _masked(a, ref, mask):
    """(a, ref) as float64, restricted to ``mask`` (broadcast over trailing channel axes)."""
    a = np.asarray(a, np.float64)
    ref = np.asarray(ref, np.float64)
    if mask is not None:
        m = np.broadcast_to(np.asarray(mask, bool).reshape(np.shape(mask) + (1,) * (a.ndim - np.ndim(mask))), a.shape)
        a, ref = a[m], ref[m]
    return a, ref


def rel_l2(a, ref, mask=None) -> float:
    """‖a − ref‖₂ / ‖ref‖₂ over the (masked) map; 0 when both are 0."""
    a, ref = _masked(a, ref, mask)
    den = math.sqrt(float(np.sum(ref * ref)))
    num = math.sqrt(float(np.sum((a - ref) ** 2)))
    if den == 0:
        return 0.0 if num == 0 else math.inf
    return num / den


def rel_max(a, ref, mask=None) -> float:
    """max |a − ref| / max |ref| over the (masked) map."""
    a, ref = _masked(a, ref, mask)
    den = float(np.max(np.abs(ref), initial=0.0))
    num = float(np.max(np.abs(a - ref), initial=0.0))
    if den == 0:
        return 0.0 if num == 0 else math.inf
    return num / den


def pareto_front(cost, error) -> list[int]:
    """Indices of the points not dominated in (cost, error), both minimised,
    sorted by cost. A point is dominated if another is ≤ in both and < in
    one. Non-finite points are never on the front."""
    cost = np.asarray(cost, np.float64)
    error = np.asarray(error, np.float64)
    ok = np.isfinite(cost) & np.isfinite(error)
    idx = [i for i in range(len(cost)) if ok[i]]
    front = []
    for i in idx:
        dominated = any(
            (cost[j] <= cost[i] and error[j] <= error[i]) and (cost[j] < cost[i] or error[j] < error[i])
            for j in idx if j != i
        )
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: (cost[i], error[i]))


def cheapest_within(cost, error, tol) -> int | None:
    """Index of the cheapest point with error ≤ tol (None if none)."""
    best = None
    for i, (c, e) in enumerate(zip(cost, error, strict=True)):
        if np.isfinite(c) and np.isfinite(e) and e <= tol and (best is None or c < cost[best]):
            best = i
    return best


def greedy_minimal_model(terms, error_without, tol) -> list[str]:
    """Terms to drop, greedily by smallest error, while the error of the
    reduced model stays ≤ tol. ``error_without(dropped: tuple) -> float``
    evaluates a reduced model. Returns the dropped terms in order."""
    dropped: list[str] = []
    remaining = list(terms)
    while remaining:
        trial = [(error_without(tuple(dropped + [t])), t) for t in remaining]
        trial.sort()
        e, t = trial[0]
        if not e <= tol:
            break
        dropped.append(t)
        remaining.remove(t)
    return dropped


def term_report(full, evaluate, terms, tol, mask=None) -> dict:
    """Evaluate every single-term reduction and the greedy minimal model.

    ``full``: dict with ``total`` (the reference map) plus ``cost``;
    ``evaluate(dropped) -> (total_map, cost)``. Pure bookkeeping (each
    reduction evaluated once)."""
    cache = {(): (full["total"], full["cost"])}

    def ev(dropped):
        key = tuple(sorted(dropped))
        if key not in cache:
            cache[key] = evaluate(key)
        return cache[key]

    def err(dropped):
        return rel_l2(ev(dropped)[0], full["total"], mask)

    single = {}
    for t in terms:
        m, cost = ev((t,))
        single[t] = {"rel_l2": rel_l2(m, full["total"], mask), "rel_max": rel_max(m, full["total"], mask), "cost": cost}
        single[t]["negligible"] = bool(single[t]["rel_l2"] <= tol)
    dropped = greedy_minimal_model(terms, err, tol)
    m, cost = ev(tuple(dropped))
    minimal = {
        "dropped": dropped,
        "kept": [t for t in terms if t not in dropped],
        "rel_l2": rel_l2(m, full["total"], mask),
        "rel_max": rel_max(m, full["total"], mask),
        "cost": cost,
        "speedup_run": (full["cost"]["run_s"] / cost["run_s"]) if cost["run_s"] > 0 else None,
    }
    return {"full_cost": full["cost"], "drop_one": single, "minimal": minimal}


def centroid(img, xs, ys):
    """Intensity-weighted centroid (x, y) in mm of a non-negative map
    ``img[iy, ix]`` (extra channel axes summed); (nan, nan) if it is all 0."""
    a = np.asarray(img, np.float64)
    while a.ndim > 2:
        a = a.sum(axis=-1)
    w = float(a.sum())
    if not w > 0:
        return (math.nan, math.nan)
    X, Y = np.meshgrid(np.asarray(xs, np.float64), np.asarray(ys, np.float64), indexing="xy")
    return (float((a * X).sum() / w), float((a * Y).sum() / w))


def predicted_separation(ray_o, ray_e, sigma_t, centroid_o=None):
    """Predicted e-spot minus o-spot centroid offset (mm, (x, y)).

    Light scattered once at s ŝ leaves around the point above it (isotropic
    phase function, symmetric exit), so a spot's centroid is L̄ ŝ_xy with L̄
    the escape-weighted mean path length along the ray, nearly the same for
    both modes (same σt, nearly the same depth per unit path). Hence
    separation = L̄ (ŝ_e − ŝ_o)_xy with
    ``mfp``: L̄ = 1/σt (one mean free path; over-estimates, since escape
    favours short paths) and ``calibrated``: L̄ = c_o,x / ŝ_o,x from the o
    spot alone (None when the o ray is vertical)."""
    ro = np.asarray(ray_o, np.float64)
    re = np.asarray(ray_e, np.float64)
    mfp = tuple(float(v) for v in (re[:2] - ro[:2]) / sigma_t)
    cal = None
    if centroid_o is not None and abs(ro[0]) > 1e-9 and math.isfinite(centroid_o[0]):
        L = centroid_o[0] / ro[0]
        cal = tuple(float(v) for v in L * (re[:2] - ro[:2]))
    return {"mfp": mfp, "calibrated": cal}


def block_mean(img, s: int):
    """Average ``s × s`` blocks of ``img[(H·s), (W·s), ...]`` → ``(H, W, ...)``."""
    a = np.asarray(img)
    if s == 1:
        return a
    H, W = a.shape[0] // s, a.shape[1] // s
    return a.reshape((H, s, W, s) + a.shape[2:]).mean(axis=(1, 3))


def recommendations(rows, targets, *, error_key="rel_l2_total", cost_key="run_s"):
    """For each target, the cheapest variant whose error ≤ target (None if
    none): ``{target: {"variant": name, "error": e, "run_s": t}}``."""
    cost = [r[cost_key] for r in rows]
    err = [r[error_key] for r in rows]
    out = {}
    for t in targets:
        i = cheapest_within(cost, err, t)
        out[f"{t:g}"] = None if i is None else {"variant": rows[i]["variant"], "error": err[i], cost_key: cost[i]}
    return out


def high_frequency_energy(image, mask) -> float:
    """Relative RMS of what a small blur removes: ‖I − B(I)‖ / ‖I‖ over the
    visible pixels whose whole 3×3 neighbourhood is visible (no silhouette),
    B the 3×3 binomial blur [1 2 1]ᵀ[1 2 1]/16 normalised over ``mask``.

    Measures sample-set ripple in a multiple-scattering image ``(H, W)``
    (or ``(H, W, C)``, channels pooled): a sample set coarser than the
    profile's width adds a lattice of spots on top of the image's own
    (geometric) detail; a converged set leaves only the latter (issue 16,
    Jensen & Buhler 2002 §3 keep the spacing below ℓ′)."""
    img = np.asarray(image, np.float64)
    if img.ndim == 2:
        img = img[..., None]
    m = np.asarray(mask, bool).astype(np.float64)
    k = np.array([0.25, 0.5, 0.25])

    def blur(a):
        p = np.pad(a, ((1, 1), (0, 0)) + ((0, 0),) * (a.ndim - 2))
        a = k[0] * p[:-2] + k[1] * p[1:-1] + k[2] * p[2:]
        p = np.pad(a, ((0, 0), (1, 1)) + ((0, 0),) * (a.ndim - 2))
        return k[0] * p[:, :-2] + k[1] * p[:, 1:-1] + k[2] * p[:, 2:]

    wm = blur(m)
    inner = wm > 1 - 1e-9
    if not inner.any():
        raise ValueError("high_frequency_energy: no pixel has a fully visible 3×3 neighbourhood")
    smooth = blur(img * m[..., None]) / np.maximum(wm, 1e-300)[..., None]
    res, ref = (img - smooth)[inner], img[inner]
    den = float(np.sqrt(np.sum(ref**2)))
    return float(np.sqrt(np.sum(res**2))) / den if den > 0 else 0.0


def annulus_means(f, r_edges, n_nodes: int = 8) -> np.ndarray:
    r"""Area means $\bar f_i = \int_{r_i}^{r_{i+1}} f(r)\,2\pi r\,dr / \pi(r_{i+1}^2 - r_i^2)$
    of a radial profile ``f`` (a callable on an array of radii, mm) over the
    annuli of ``r_edges`` (mm; what a Monte Carlo tally or an azimuthal
    average measures), float64 ``(n,)``. The quadrature is the fits' own
    (:func:`birefjax.fit.annuli.annulus_nodes`: Gauss–Legendre in ln r,
    ``n_nodes`` per annulus; in r on an inner disc)."""
    from ..fit.annuli import annulus_nodes

    nodes, weights = annulus_nodes(r_edges, n_nodes)
    vals = np.asarray(f(nodes.ravel()), np.float64).reshape(nodes.shape)
    return np.sum(weights * vals, axis=-1)


def z_scores(model, ref, err) -> np.ndarray:
    """(model − ref) / err per bin (float64; err the reference's standard error)."""
    model, ref, err = (np.asarray(v, np.float64) for v in (model, ref, err))
    return (model - ref) / err


def chi2_per_bin(model, ref, err) -> float:
    """mean over the bins with err > 0 of ((model − ref) / err)²; nan when none."""
    model, ref, err = (np.asarray(v, np.float64) for v in (model, ref, err))
    ok = err > 0
    return float(np.mean(((model[ok] - ref[ok]) / err[ok]) ** 2)) if ok.any() else float("nan")


def profile_agreement(model, ref, err, *, resolved, rel_tol: float, z_tol: float) -> dict:
    """A model's annulus means against a Monte Carlo reference ``ref ± err``
    per bin, with ``resolved`` the bins the reference resolves (bool mask):

    - ``rel_err`` (model/ref − 1, list), ``z`` (:func:`z_scores`, list);
    - ``max_abs_rel_err``, ``max_abs_z`` over all bins;
    - ``resolved_max_abs_rel_err`` (0 when none), ``resolved_rms_rel_err``,
      ``resolved_rms_z`` (None when none) over the resolved bins;
    - ``passed`` (list): |model − ref| ≤ max(rel_tol·|ref|, z_tol·err);
      ``n_passed``, ``n_bins``."""
    model, ref, err = (np.asarray(v, np.float64) for v in (model, ref, err))
    res = np.asarray(resolved, bool)
    rel = model / ref - 1
    z = (model - ref) / err
    ok = np.abs(model - ref) <= np.maximum(rel_tol * np.abs(ref), z_tol * err)
    return {"rel_err": rel.tolist(), "z": z.tolist(),
            "max_abs_rel_err": float(np.max(np.abs(rel))), "max_abs_z": float(np.max(np.abs(z))),
            "resolved_max_abs_rel_err": float(np.max(np.abs(rel[res]), initial=0.0)),
            "resolved_rms_rel_err": float(np.sqrt(np.mean(rel[res] ** 2))) if res.any() else None,
            "resolved_rms_z": float(np.sqrt(np.mean(z[res] ** 2))) if res.any() else None,
            "passed": ok.tolist(), "n_passed": int(ok.sum()), "n_bins": int(ok.size)}
