"""Many fits in one compile: chunked vmap, bootstrap, profile likelihood, bands.

A vmapped optimistix solve is one batched ``while_loop``: every lane runs
until the slowest lane has converged. :func:`fit_batch` therefore runs
``lax.map`` over vmapped chunks, starts every lane from the model's
closed-form inversion when it has one, and (``compaction``, default) moves
the lanes still iterating into smaller chunks with their exact solver state
once most of a chunk has stopped (:mod:`birefjax.fit.lanes`), so that a
batch costs about its median lane's steps, not its slowest lane's;
``compaction=None``: each chunk runs to its slowest lane.
"""

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.errors import InputError
from birefjax.parallel import (
    assemble_blocks,
    device_blocks,
    note_devices,
    padded_length,
    resolve_devices,
    run_per_device,
    to_host,
)

from .adequacy import adequacy
from .lanes import compaction_supported, levels, solve_blocks
from .models import ForwardModel, specialized
from .params import ParamSpec
from .solve import (
    SolveSettings,
    converged_from,
    data_weights,
    solve_one,
    start_values,
    with_model_noise,
)


@dataclasses.dataclass
class BatchFitResult:
    """Outcome of a batch of fits (numpy arrays, leading axis = problem).

    ``params``/``stderr``: dict name → (B,); ``covariance`` (B, p, p);
    ``reduced_chi2``, ``chi2``, ``steps``, ``result`` (codes), ``converged``,
    ``success`` (converged, finite, not at a bound, not singular), ``at_bound`` dict name →
    (B,) bool; ``time_s`` wall time of the call (compile included on the first
    call with these shapes); ``start`` dict name → (B,); ``n_fallback``
    lanes refitted by the robust solver after the fast pass.
    ``adequate`` (B,) bool: the χ² survival probability ``p_value`` (B,) is
    ≥ 1e-3 (see :class:`~birefjax.fit.FitResult`; False: the model does not
    describe that lane's data and its standard errors are not the
    uncertainty); both ``None`` without σ. ``n_devices``: devices the
    batch was split over (:mod:`birefjax.parallel`). A lane with ν ≤ 0 has ``None``
    (then ``adequate`` is an object array). A model with its own noise
    (``"mc_table"``, ``"mc_table_total"``) has it added to σ.
    """

    params: dict
    stderr: dict
    covariance: np.ndarray
    chi2: np.ndarray
    reduced_chi2: np.ndarray
    dof: np.ndarray
    steps: np.ndarray
    result: np.ndarray
    converged: np.ndarray
    success: np.ndarray
    at_bound: dict
    free: tuple
    time_s: float
    start: dict
    n_fallback: int = 0
    singular: np.ndarray | None = None
    optimality: np.ndarray | None = None
    adequate: np.ndarray | None = None
    p_value: np.ndarray | None = None
    model: str = "custom"
    n_devices: int = 1

    def __len__(self):
        return int(self.steps.shape[0])

    def correlation(self):
        sd = np.sqrt(np.clip(np.einsum("bii->bi", self.covariance), 0, None))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.clip(self.covariance / (sd[:, :, None] * sd[:, None, :]), -1.0, 1.0)


COMPACTION = 8  # default: a chunk hands its lanes on when ≤ 1/8 of them still iterate


@functools.lru_cache(maxsize=32)
def _batched(spec: ParamSpec, model: ForwardModel, settings: SolveSettings, chunk: int, x_shared: bool):
    def one(u0, fixed, x, y, w):
        return solve_one(u0, fixed, x, y, w, spec=spec, model=model, settings=settings)

    vm = jax.vmap(one, in_axes=(0, 0, None if x_shared else 0, 0, 0))

    def run(u0, fixed, x, y, w):
        b = u0.shape[0]
        nc = b // chunk
        c = lambda a: a.reshape((nc, chunk) + a.shape[1:])
        if x_shared:
            out = jax.lax.map(lambda a: vm(a[0], a[1], x, a[2], a[3]), (c(u0), jax.tree_util.tree_map(c, fixed), c(y), c(w)))
        else:
            xs = jax.tree_util.tree_map(c, x)
            out = jax.lax.map(lambda a: vm(a[0], a[1], a[2], a[3], a[4]), (c(u0), jax.tree_util.tree_map(c, fixed), xs, c(y), c(w)))
        out.pop("model")
        out.pop("rel_noise")
        return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)

    return jax.jit(run)


@functools.lru_cache(maxsize=32)
def _batched_start(spec: ParamSpec, model: ForwardModel, x_shared: bool):
    def one(x, y, fixed):
        g = model.initial(x, y, fixed)
        return {n: g[n] for n in spec.free if n in g}

    return jax.jit(jax.vmap(one, in_axes=(None if x_shared else 0, 0, 0)))


def _pad(a, b_pad):
    b = a.shape[0]
    if b_pad == b:
        return a
    reps = jnp.repeat(a[-1:], b_pad - b, axis=0)
    return jnp.concatenate([a, reps], axis=0)


def fit_batch(model: ForwardModel, x, Y, sigma=None, *, spec: ParamSpec, fixed: dict, init=None,
              settings: SolveSettings, chunk_size: int = 32, x_shared: bool = True,
              fast_steps: int | None = None, devices=None, compaction: int | None = COMPACTION) -> BatchFitResult:
    """Fit B data sets ``Y`` (B, n) with one compile.

    ``x`` is shared (``x_shared``) or has a leading B axis; ``sigma`` is
    (B, n), (n,) or None (relative weights, covariance scaled by χ²_red);
    ``fixed`` and ``init`` values are scalars or (B,) arrays. With
    ``fast_steps`` a first Gauss–Newton pass (at most that many steps) is
    tried and only the lanes it did not fit are refitted with ``settings``.
    ``devices`` (:func:`birefjax.parallel.resolve_devices`; default all
    local devices): the problems are split over them in whole chunks, each
    device running the one-device program on its chunks
    (:func:`birefjax.parallel.run_per_device`), so every lane's fit is the
    one-device fit. ``compaction`` k ≥ 2: a chunk stops when at most 1/k of
    its lanes are still iterating and those continue, from their exact
    solver state, in chunks k× smaller (:mod:`birefjax.fit.lanes`; the same
    iterates per lane); ``None`` (or 0): every chunk runs until its slowest
    lane has stopped (optimistix's vmapped ``least_squares``). The
    minimiser ``bfgs`` always runs the latter.
    """
    if compaction is not None and (isinstance(compaction, bool) or int(compaction) != compaction
                                   or not (compaction == 0 or compaction >= 2)):
        raise InputError(f"compaction must be an integer ≥ 2, or 0/None for none, got {compaction!r}", key="compaction")
    compaction = int(compaction) if compaction and compaction_supported(settings) else None
    devs = resolve_devices(devices)
    model = specialized(model, fixed)
    Y = jnp.asarray(Y)
    dtype = Y.dtype
    if Y.ndim != 2:
        raise InputError(f"batch data must be (B, n), got shape {Y.shape}", key="R")
    B, n = Y.shape
    x = jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=dtype), x)
    W, relative = data_weights(Y, sigma, dtype)
    settings = with_model_noise(settings, model, relative)
    fixed_b = {k: jnp.broadcast_to(jnp.asarray(v, dtype=dtype), (B,)) for k, v in fixed.items()}
    start = start_values(model, spec, init, lambda: _batched_start(spec, model, x_shared)(x, Y, fixed_b))
    start = {k: jnp.broadcast_to(jnp.asarray(v, dtype=dtype), (B,)) for k, v in start.items()}
    U0 = jax.vmap(lambda s: spec.pack(s, dtype))(start)

    t0 = time.perf_counter()
    if fast_steps:
        # Pass 1: undamped Gauss–Newton, capped at `fast_steps` (few model
        # evaluations from a good start); pass 2: the robust solver on the lanes
        # that did not succeed, from their original start.
        gn = dataclasses.replace(settings, solver="gauss_newton", max_steps=int(fast_steps))
        out = _run_chunks(spec, model, gn, chunk_size, x_shared, U0, fixed_b, x, Y, W, devs, compaction)
        redo = np.flatnonzero(~_lane_ok(out, spec, {k: np.asarray(v) for k, v in start.items()}))
        if redo.size:
            sel = jnp.asarray(redo)
            take = lambda a: a[sel]
            out2 = _run_chunks(
                spec, model, settings, chunk_size, x_shared, U0[sel], {k: v[sel] for k, v in fixed_b.items()},
                x if x_shared else jax.tree_util.tree_map(take, x), Y[sel], W[sel], devs, compaction,
            )
            for k in out:
                out[k][redo] = out2[k]
        n_fallback = int(redo.size)
    else:
        out = _run_chunks(spec, model, settings, chunk_size, x_shared, U0, fixed_b, x, Y, W, devs, compaction)
        n_fallback = 0
    elapsed = time.perf_counter() - t0
    res = _finalize_batch(out, spec, {k: np.asarray(v) for k, v in start.items()}, relative, elapsed)
    res.n_fallback = n_fallback
    res.model = model.name
    res.n_devices = _devices_for(B, chunk_size, devs)[1]
    note_devices("fit.fit_profiles", res.n_devices)
    return res


def _bucket(n: int, chunk: int) -> int:
    """Padded size: a multiple of the chunk, rounded up to a power of two
    number of chunks (bounded number of distinct compiled shapes)."""
    nc = -(-n // chunk)
    return chunk * (1 << (nc - 1).bit_length())


def _devices_for(B: int, chunk_size: int, devices: tuple):
    """(chunk, devices used): no more devices than chunks."""
    chunk = max(1, min(int(chunk_size), B))
    nc = -(-B // chunk)
    return chunk, len(devices[:nc])


def _run_chunks(spec, model, settings, chunk_size, x_shared, U0, fixed_b, x, Y, W, devices=(), compaction=None) -> dict:
    B = Y.shape[0]
    chunk, n_dev = _devices_for(B, chunk_size, devices or (None,))
    devices = tuple(devices[:n_dev]) if n_dev > 1 else ()
    b_pad = _bucket(B, chunk) if settings.solver == "lm" and B < 4 * chunk else -(-B // chunk) * chunk
    b_pad = padded_length(b_pad, chunk * max(n_dev, 1))  # whole chunks on every device
    args = [_pad(U0, b_pad), {k: _pad(v, b_pad) for k, v in fixed_b.items()}]
    args.append(x if x_shared else jax.tree_util.tree_map(lambda a: _pad(a, b_pad), x))
    args += [_pad(Y, b_pad), _pad(W, b_pad)]
    batched = (True, True, not x_shared, True, True)
    if compaction and len(levels(chunk, compaction)) > 1:  # else no smaller chunk to move lanes into
        if devices:
            local, blocks = device_blocks(devices, args, batched)
        else:
            local, blocks = [None], [args]
        per = b_pad // len(devices or (None,))
        starts = [(devices.index(d) if devices else 0) * per for d in local]
        n_real = [min(max(B - s, 0), per) for s in starts]
        outs = solve_blocks(spec, model, settings, compaction, x_shared, blocks, chunk, n_real)
        out = assemble_blocks(devices, outs) if devices else outs[0]
        return jax.tree_util.tree_map(lambda a: np.array(to_host(a))[:B], jax.block_until_ready(out))
    solve = _batched(spec, model, settings, chunk, x_shared)
    if devices:  # each device runs the same program on its own whole chunks
        out = run_per_device(solve, devices, args, batched)
    else:
        out = solve(*args)
    return jax.tree_util.tree_map(lambda a: np.array(to_host(a))[:B], jax.block_until_ready(out))


def _lane_ok(out, spec, start) -> np.ndarray:
    ok = converged_from(out["result"], out["gn_step_sigma"]) & np.all(np.isfinite(out["theta"]), axis=1)
    ok &= np.all(np.isfinite(out["cov"].reshape(out["cov"].shape[0], -1)), axis=1)
    ok &= out["cond"] <= 1.0 / np.sqrt(np.finfo(out["cond"].dtype).eps)
    for i, (name, t) in enumerate(zip(spec.free, spec.transforms, strict=True)):
        ok &= ~np.asarray(t.at_bound(out["theta"][:, i], start[name]))
    return ok


def _finalize_batch(out, spec: ParamSpec, start: dict, relative: bool, elapsed: float) -> BatchFitResult:
    theta = out["theta"].astype(np.float64)
    p = spec.n_free
    dof = np.maximum(out["n_used"] - p, 0)
    chi2 = out["chi2"].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        red = np.where(dof > 0, chi2 / np.maximum(dof, 1), np.nan)
    cov = out["cov"].astype(np.float64)
    if relative:
        cov = cov * red[:, None, None]
    sd = np.sqrt(np.clip(np.einsum("bii->bi", cov), 0, None))
    conv = converged_from(out["result"], out["gn_step_sigma"])
    at_bound = {
        name: np.asarray(t.at_bound(theta[:, i], start[name]))
        for i, (name, t) in enumerate(zip(spec.free, spec.transforms, strict=True))
    }
    any_b = np.any(np.stack(list(at_bound.values())), axis=0)
    finite = np.all(np.isfinite(theta), axis=1) & np.all(np.isfinite(sd), axis=1)
    singular = ~(out["cond"] <= 1.0 / np.sqrt(np.finfo(out["cond"].dtype).eps))
    p_value, adequate = adequacy(chi2, dof, relative)
    return BatchFitResult(
        adequate=adequate,
        p_value=p_value,
        params={n: theta[:, i] for i, n in enumerate(spec.free)},
        stderr={n: sd[:, i] for i, n in enumerate(spec.free)},
        covariance=cov,
        chi2=chi2,
        reduced_chi2=red,
        dof=dof,
        steps=out["steps"],
        result=out["result"],
        converged=conv,
        success=conv & ~any_b & finite & ~singular,
        singular=singular,
        at_bound=at_bound,
        free=spec.free,
        time_s=elapsed,
        start=start,
        optimality=out["gn_step_sigma"],
    )


def bootstrap_weights(key, n: int, n_boot: int, dtype):
    """Case-resampling bootstrap as weights: point i drawn k_i times → its
    residual weighted by √k_i (same χ² as the resampled data set)."""
    idx = jax.random.randint(key, (n_boot, n), 0, n)
    counts = jax.vmap(lambda i: jnp.bincount(i, length=n))(idx)
    return jnp.sqrt(counts.astype(dtype))


def chi2_interval(values, chi2, delta: float = 1.0):
    """Profile-likelihood interval: where χ²(v) − min χ² crosses ``delta``
    (1 → 68.3 % for one parameter), by linear interpolation on the grid.
    Returns (lo, best, hi); lo/hi are NaN when the grid does not bracket."""
    v = np.asarray(values, np.float64)
    c = np.asarray(chi2, np.float64)
    ok = np.isfinite(c)
    v, c = v[ok], c[ok]
    i = int(np.argmin(c))
    d = c - c[i] - delta

    def cross(rng):
        for j in rng:
            a, b = j, j + 1
            if d[a] * d[b] <= 0 and d[a] != d[b]:
                return v[a] + (v[b] - v[a]) * (-d[a]) / (d[b] - d[a])
        return float("nan")

    lo = cross(range(i - 1, -1, -1))
    hi = cross(range(i, len(v) - 1))
    return lo, float(v[i]), hi
