"""Comparisons of rendered maps and images: relative errors, centroids,
block means, the Pareto front of (cost, error) and the greedy minimal model.

Pure numpy (float64 on the host), used by the studies that compare model
variants (model_requirements, speed_accuracy, delta_n_sweep).
"""

import math

import numpy as np

__all__ = [
    "block_mean",
    "centroid",
    "cheapest_within",
    "greedy_minimal_model",
    "high_frequency_energy",
    "pareto_front",
    "predicted_separation",
    "recommendations",
    "rel_l2",
    "rel_max",
    "term_report",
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
