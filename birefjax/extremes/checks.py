"""Checks of the extremes study: non-finite counts, energy-fraction ranges,
float32-vs-float64 relative errors, and the per-case harness.

Reference: a planted NaN is counted once; a reflectance of −1 is one range
violation (tests/scene/test_extremes.py).
"""

import numpy as np

from ..timing import time_jit

__all__ = [
    "FRACTION_FIELDS",
    "bad_points",
    "count_non_finite",
    "evaluate_case",
    "per_level_max",
    "range_violations",
    "relative_error_per_point",
    "run_case",
]


def count_non_finite(tree, mask_tree=None) -> int:
    """Number of non-finite float entries in a pytree of arrays (numpy or
    jax); ``mask_tree`` (same structure, bool) marks the entries that must
    be finite (default all)."""
    import jax

    leaves = jax.tree_util.tree_leaves(tree)
    masks = jax.tree_util.tree_leaves(mask_tree) if mask_tree is not None else [None] * len(leaves)
    n = 0
    for x, m in zip(leaves, masks, strict=True):
        x = np.asarray(x)
        if not np.issubdtype(x.dtype, np.inexact):
            continue
        bad = ~np.isfinite(x)
        if m is not None:
            bad &= np.broadcast_to(np.asarray(m, bool), bad.shape)
        n += int(bad.sum())
    return n


def bad_points(tree, n_points: int) -> np.ndarray:
    """Bool (n_points,): grid points with any non-finite float entry
    (leaves have the grid as leading axis)."""
    import jax

    out = np.zeros(n_points, bool)
    for x in jax.tree_util.tree_leaves(tree):
        x = np.asarray(x)
        if np.issubdtype(x.dtype, np.inexact):
            out |= ~np.isfinite(x.reshape(n_points, -1)).all(axis=1)
    return out


def relative_error_per_point(a_tree, b_tree, n_points: int, rel_floor: float = 1e-6) -> np.ndarray:
    """Max over outputs of |a − b| / max(|b|, rel_floor · max|b|) per grid
    point (leading axis), ignoring entries where either is non-finite.
    ``b`` is the reference (float64)."""
    import jax

    err = np.zeros(n_points)
    for a, b in zip(jax.tree_util.tree_leaves(a_tree), jax.tree_util.tree_leaves(b_tree), strict=True):
        a = np.asarray(a, np.float64).reshape(n_points, -1)
        b = np.asarray(b, np.float64).reshape(n_points, -1)
        if not np.issubdtype(np.asarray(b).dtype, np.inexact) or a.size == 0:
            continue
        ok = np.isfinite(a) & np.isfinite(b)
        scale = np.max(np.abs(np.where(ok, b, 0.0)), initial=0.0)
        den = np.maximum(np.abs(b), rel_floor * scale)
        with np.errstate(invalid="ignore", divide="ignore"):
            e = np.where(ok & (den > 0), np.abs(a - b) / np.where(den > 0, den, 1.0), 0.0)
        err = np.maximum(err, e.max(axis=1))
    return err


# NamedTuple fields that are energy fractions (reflectances/transmittances).
FRACTION_FIELDS = frozenset({"R", "R_s", "R_p", "T", "T_o", "T_e", "R_o", "R_e"})


def range_violations(tree, n_points: int, tol: float = 1e-3):
    """Entries of energy-fraction fields (NamedTuple fields in
    ``FRACTION_FIELDS``) outside ``[−tol, 1 + tol]``: (count, bool per grid
    point). Non-finite entries are left to :func:`count_non_finite`."""
    bad = np.zeros(n_points, bool)
    count = 0

    def visit(x):
        nonlocal count
        if hasattr(x, "_fields"):
            for name in x._fields:
                v = getattr(x, name)
                if name in FRACTION_FIELDS and v is not None:
                    a = np.asarray(v, np.float64).reshape(n_points, -1)
                    out = np.isfinite(a) & ((a < -tol) | (a > 1 + tol))
                    count += int(out.sum())
                    bad[:] |= out.any(axis=1)
                else:
                    visit(v)
        elif isinstance(x, dict):
            for v in x.values():
                visit(v)
        elif isinstance(x, list | tuple):
            for v in x:
                visit(v)

    visit(tree)
    return count, bad


def per_level_max(values: np.ndarray, labels: list[dict]) -> dict:
    """{axis: {level: max of values over points on that level}}."""
    out: dict = {}
    for v, lab in zip(values, labels, strict=True):
        for ax, lv in lab.items():
            d = out.setdefault(ax, {})
            d[lv] = max(d.get(lv, 0.0), float(v))
    return out


def _float_leaves_only(tree):
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: x if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact) else None, tree)


def evaluate_case(case, dtype_name: str, inputs64: dict):
    """``(values, grads, compile_s, run_s)`` for one case in one dtype: the
    kernel vmapped over its grid and ``jax.grad`` of the sum of its
    finite-by-contract float outputs w.r.t. ``case.diff``, vmapped too,
    compiled ahead of time (:func:`birefjax.cache.compile_cached`)."""
    import jax
    import jax.numpy as jnp

    dtype = jnp.dtype(dtype_name)
    inputs = {k: jnp.asarray(v, dtype) for k, v in inputs64.items()}

    def values(p):
        return _float_leaves_only(case.fn(p))

    def scalar(pd, rest):
        out = values({**rest, **pd})
        if case.finite_mask is not None:
            out = case.finite_mask(out)
        return sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(out))

    def both(p):
        pd = {k: p[k] for k in case.diff}
        rest = {k: v for k, v in p.items() if k not in case.diff}
        return values(p), jax.grad(scalar)(pd, rest)

    (vals, grads), compile_s, run_s = time_jit(jax.vmap(both), inputs)
    to_np = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    return to_np(vals), to_np(grads), compile_s, run_s


def run_case(case, dtypes, rel_floor: float = 1e-6, timings=None):
    """One case in each of ``dtypes`` (float32 with x64 off, float64 with
    x64 on, on the same float32-rounded inputs): non-finite values and
    gradients, energy-fraction range violations, and the float32-vs-float64
    relative error per grid point and per axis level. A kernel that raises
    is recorded as an error of that dtype. Compile and run seconds go to
    ``timings`` as ``<case>.<dtype>.compile_s`` / ``.run_s``."""
    import jax

    n = len(case.labels)
    # float32-rounded inputs, used by both precisions.
    inputs = {k: np.asarray(np.asarray(v, np.float32), np.float64) for k, v in case.inputs.items()}
    res = {"group": case.group, "n_points": n, "diff": list(case.diff)}
    outs = {}
    old = jax.config.jax_enable_x64
    try:
        for dt in dtypes:
            jax.config.update("jax_enable_x64", dt == "float64")
            try:
                vals, grads, c_s, r_s = evaluate_case(case, dt, inputs)
            except Exception as e:  # a kernel that raises is a finding, not a crash
                res[dt] = {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"}
                continue
            if timings is not None:
                timings.add(f"{case.name}.{dt}.compile_s", c_s)
                timings.add(f"{case.name}.{dt}.run_s", r_s)
            nv = count_non_finite(vals)
            ng = count_non_finite(grads)
            bad = bad_points(vals, n) | bad_points(grads, n)
            nr, rbad = range_violations(vals, n)
            res[dt] = {
                "non_finite_values": nv,
                "non_finite_grads": ng,
                "non_finite": nv + ng,
                "bad_points": [case.labels[i] for i in np.flatnonzero(bad)[:8]],
                "n_bad_points": int(bad.sum()),
                "range_violations": nr,
                "range_violation_points": [case.labels[i] for i in np.flatnonzero(rbad)[:8]],
                "compile_s": c_s,
                "run_s": r_s,
            }
            outs[dt] = (vals, grads)
    finally:
        jax.config.update("jax_enable_x64", old)
    res["non_finite"] = sum(res[d].get("non_finite", 0) for d in dtypes if d in res)
    res["range_violations"] = sum(res[d].get("range_violations", 0) for d in dtypes if d in res)
    res["errors"] = [res[d]["error"] for d in dtypes if "error" in res.get(d, {})]
    if "float32" in outs and "float64" in outs:
        ev = relative_error_per_point(outs["float32"][0], outs["float64"][0], n, rel_floor)
        eg = relative_error_per_point(outs["float32"][1], outs["float64"][1], n, rel_floor)
        res["f32_vs_f64"] = {
            "values_max_rel": float(ev.max(initial=0.0)),
            "values_median_rel": float(np.median(ev)) if n else 0.0,
            "grads_max_rel": float(eg.max(initial=0.0)),
            "grads_median_rel": float(np.median(eg)) if n else 0.0,
            "values_per_level": per_level_max(ev, case.labels),
            "grads_per_level": per_level_max(eg, case.labels),
            "worst_values_point": case.labels[int(np.argmax(ev))] if n else None,
            "worst_grads_point": case.labels[int(np.argmax(eg))] if n else None,
        }
    return res
