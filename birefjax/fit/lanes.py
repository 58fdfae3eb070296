"""Lane compaction: batched fits that stop paying for their slowest lane.

A vmapped solve is one batched ``while_loop``: a chunk of lanes steps until its
slowest lane has stopped, and the lanes that have converged ride along (their
step is computed and discarded). When a few lanes need many more steps than
the median (a model that does not describe the data: median 23, slowest 141
LM steps), the chunk costs chunk × slowest lane-steps. Here the solver's own
iteration is run with its state in the open, so that the lanes still
iterating can be moved into a smaller batch and continued where they stopped:

1. every lane is started (``solver.init``), and each chunk of ``chunk``
   lanes iterates while more than ``chunk // k`` of its lanes are still
   iterating (k = ``compaction``);
2. the lanes still iterating are gathered, with their exact solver state,
   into chunks of ``chunk // k`` lanes (as many as they fill; the deepest
   level that holds them all when they fit in one) and continue the same
   way, then ``chunk // k²``, …;
3. at the last level (its chunk // k would be < k lanes) they iterate
   until every lane has stopped (converged, failed, or ``max_steps``).

Each lane's iterates are those of ``optx.least_squares``: the same
``solver.init``/``step``/``terminate`` calls in the order of optimistix's
``_iterate`` (the termination test on the step's input, a non-finite iterate
→ ``nonfinite``, ``nonlinear_max_steps_reached`` when ``max_steps`` ran out),
only the batch a lane runs in changes. The solver state stays on its
device (gathered and scattered there by lane index); the host reads the
lanes' stop flags between rounds. Compiled shapes: the first round over the
whole block, one chunk of each level, and the gathers/scatters between them
(a few per batch size, cached by jit). A chunk below k² lanes has no level
to move lanes into (the caller then runs the plain path). Least-squares
solvers only (``lm``, ``gauss_newton``, ``dogleg``); a minimiser (``bfgs``)
runs the plain chunked path.

Measured (``papers/fitting.md``, ``papers/profile-tables.md``): the same
steps and values bitwise for the dipole and a test model; for the
tabulated model on profiles it does not describe, rounding-level
differences (the compiled programs differ) that a few chaotic lanes
amplify.
"""

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .models import ForwardModel
from .params import ParamSpec
from .solve import (
    SUCCESS_CODE,
    SolveSettings,
    lane_summary,
    lane_weights,
    make_solver,
    residual_fn,
)

_OPTIONS: dict = {}
_TAGS = frozenset()


def compaction_supported(settings: SolveSettings) -> bool:
    """Whether :func:`solve_blocks` can run ``settings.solver`` (a least-squares solver)."""
    solver = make_solver(settings.solver, settings.rtol, settings.atol, settings.linear_solver)
    return not isinstance(solver, optx.AbstractMinimiser)


def levels(chunk: int, compaction: int) -> tuple[int, ...]:
    """Lanes per chunk at each level: chunk, chunk // k, chunk // k², … while
    a level keeps ≥ k lanes (k = 8: 1024 → 128 → 16; 32 alone, nothing to
    compact into: the plain chunked path). Each level is one more compile."""
    out = [int(chunk)]
    while out[-1] // compaction >= compaction:
        out.append(out[-1] // compaction)
    return tuple(out)


def next_level(m: int, lv: tuple[int, ...], level: int) -> int:
    """The level for ``m`` lanes still iterating after ``level``: the deepest
    whose chunk holds all of them (it has work: ``m`` > its keep count), else
    the next one (several chunks)."""
    fits = [j for j in range(level + 1, len(lv)) if lv[j] >= m]
    return fits[-1] if fits else min(level + 1, len(lv) - 1)


def keep_count(lv: tuple[int, ...], level: int, compaction: int) -> int:
    """A chunk at ``level`` iterates while more than this many lanes are active
    (0 at the last level: until every lane has stopped)."""
    return lv[level] // compaction if level + 1 < len(lv) else 0


class _Lane:
    """One lane's solver iteration, split where ``optx.least_squares`` runs it whole."""

    def __init__(self, spec: ParamSpec, model: ForwardModel, settings: SolveSettings):
        self.spec, self.model, self.settings = spec, model, settings
        self.solver = make_solver(settings.solver, settings.rtol, settings.atol, settings.linear_solver)
        resid = residual_fn(spec, model)
        self.fn = lambda u, args: (resid(u, args), None)

    def _init(self, y, args):
        f_struct, aux_struct = eqx.filter_eval_shape(self.fn, y, args)
        return self.solver.init(self.fn, y, args, _OPTIONS, f_struct, aux_struct, _TAGS)

    def _terminate(self, y, args, state):
        stop, result = self.solver.terminate(self.fn, y, args, _OPTIONS, state, _TAGS)
        return stop, optx.RESULTS.where(jnp.all(jnp.isfinite(y)), result, optx.RESULTS.nonfinite)

    def start(self, u0, args):
        """The loop carry before the first step: iterate, step count, solver state (arrays), stop flag, result."""
        state = self._init(u0, args)
        stop, result = self._terminate(u0, args, state)
        return {"y": u0, "steps": jnp.array(0), "state": eqx.filter(state, eqx.is_array), "stop": stop, "result": result}

    def active(self, c):
        return ~c["stop"] & (c["result"] == optx.RESULTS.successful) & (c["steps"] < self.settings.max_steps)

    def step(self, c, args):
        y = c["y"]
        # the solver state's static part (jaxprs, structures) is rebuilt here;
        # its arrays come from the carry, so the state is exactly the last one
        static = eqx.filter(self._init(y, args), eqx.is_array, inverse=True)
        y_new, state, _ = self.solver.step(self.fn, y, args, _OPTIONS, eqx.combine(c["state"], static), _TAGS)
        stop, result = self._terminate(y, args, state)
        return {"y": y_new, "steps": c["steps"] + 1, "state": eqx.filter(state, eqx.is_array), "stop": stop, "result": result}

    def finish(self, c, fixed, x, y, w, eps):
        result = optx.RESULTS.where((c["result"] == optx.RESULTS.successful) & ~c["stop"],
                                    optx.RESULTS.nonlinear_max_steps_reached, c["result"])
        return lane_summary(c["y"], result._value, c["steps"], fixed, x, y, w, eps, spec=self.spec, model=self.model)


def _iterate_chunk(lane: _Lane, carry, args, x_axis, keep: int):
    """Step the chunk's active lanes while more than ``keep`` of them are active."""
    act = jax.vmap(lane.active)
    step = jax.vmap(lane.step, in_axes=(0, (0, x_axis, 0, 0)))

    def body(c):
        a = act(c)
        new = step(c, args)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(a.reshape(a.shape + (1,) * (n.ndim - 1)), n, o), new, c)

    return jax.lax.while_loop(lambda c: jnp.sum(act(c)) > keep, body, carry)


def _chunked(f, chunk: int, x_shared: bool):
    """``f(*chunk arrays, x)`` mapped (``lax.map``) over chunks of a flat (b, …) batch."""

    def run(*arrays, x):
        b = jax.tree_util.tree_leaves(arrays)[0].shape[0]
        c = lambda a: a.reshape((b // chunk, chunk) + a.shape[1:])
        split = jax.tree_util.tree_map(c, arrays)
        if x_shared:
            out = jax.lax.map(lambda a: f(*a, x), split)
        else:
            out = jax.lax.map(lambda a: f(*a[:-1], a[-1]), split + (jax.tree_util.tree_map(c, x),))
        return jax.tree_util.tree_map(lambda a: a.reshape((b,) + a.shape[2:]), out)

    return run


class _Programs(NamedTuple):
    first: object  # weights, solver start, first round (chunks of `chunk`)
    more: object  # a further round on gathered lanes
    finish: object  # result code, covariance, χ² (lane_summary)
    max_steps: int
    compaction: int


@functools.lru_cache(maxsize=32)
def _programs(spec: ParamSpec, model: ForwardModel, settings: SolveSettings, compaction: int, x_shared: bool):
    lane = _Lane(spec, model, settings)
    xa = None if x_shared else 0

    @functools.partial(jax.jit, static_argnames=("chunk", "keep"))
    def first(u0, fixed, x, y, w, *, chunk, keep):
        def f(u0, fixed, y, w, x):
            w, eps = jax.vmap(lambda *a: lane_weights(*a, spec=spec, model=model, settings=settings),
                              in_axes=(0, 0, xa, 0, 0))(u0, fixed, x, y, w)
            carry = jax.vmap(lane.start, in_axes=(0, (0, xa, 0, 0)))(u0, (fixed, x, y, w))
            return _iterate_chunk(lane, carry, (fixed, x, y, w), xa, keep), w, eps

        return _chunked(f, chunk, x_shared)(u0, fixed, y, w, x=x)

    @functools.partial(jax.jit, static_argnames="keep")
    def more(carry, fixed, x, y, w, *, keep):  # one chunk
        return _iterate_chunk(lane, carry, (fixed, x, y, w), xa, keep)

    @functools.partial(jax.jit, static_argnames="chunk")
    def finish(carry, fixed, x, y, w, eps, *, chunk):
        f = lambda carry, fixed, y, w, eps, x: jax.vmap(lane.finish, in_axes=(0, 0, xa, 0, 0, 0))(carry, fixed, x, y, w, eps)
        return _chunked(f, chunk, x_shared)(carry, fixed, y, w, eps, x=x)

    return _Programs(first, more, finish, settings.max_steps, compaction)


@jax.jit
def _gather(tree, idx):
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


@jax.jit
def _scatter(tree, idx, part):
    # a repeated index carries the same values (a stopped lane, unchanged, or
    # copies of one lane stepped alike), so the order of writes does not matter
    return jax.tree_util.tree_map(lambda a, p: a.at[idx].set(p), tree, part)


def _active_np(carry, max_steps: int) -> np.ndarray:
    """Lanes still iterating (host copy of three small leaves; the state stays on its device)."""
    stop, code, steps = (np.asarray(a) for a in (carry["stop"], carry["result"]._value, carry["steps"]))
    return ~stop & (code == SUCCESS_CODE) & (steps < max_steps)


def _drive(progs, args, chunk: int, n_real: int, x_shared: bool):
    """One block's fit (a generator: yields after each dispatch, returns the outputs).

    The carry and the data stay on the block's device; the host reads the
    lanes' stop flags, and gathers/scatters by index (jitted, one shape per
    level)."""
    u0, fixed, x, y, w = args
    lv = levels(chunk, progs.compaction)
    carry, w_eff, eps = progs.first(u0, fixed, x, y, w, chunk=chunk, keep=keep_count(lv, 0, progs.compaction))
    yield
    lane_args = (fixed, y, w_eff) if x_shared else (fixed, y, w_eff, x)
    level = 0
    while True:
        active = _active_np(carry, progs.max_steps)[:n_real]
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        level = next_level(int(act.size), lv, level)
        c, keep = lv[level], keep_count(lv, level, progs.compaction)
        idle = np.flatnonzero(~active)
        # fill the last chunk with a lane that has stopped (it takes no step)
        fill = idle[0] if idle.size else act[-1]
        idx = np.concatenate([act, np.full(-act.size % c, fill, act.dtype)]).reshape(-1, c)
        parts = []
        for i in idx:
            fx, yy, ww, *xx = _gather(lane_args, i)
            parts.append(progs.more(_gather(carry, i), fx, xx[0] if xx else x, yy, ww, keep=keep))
        yield
        for i, part in zip(idx, parts, strict=True):
            carry = _scatter(carry, i, part)
    out = progs.finish(carry, fixed, x, y, w_eff, eps, chunk=chunk)
    out.pop("model")
    out.pop("rel_noise")
    return out


def solve_blocks(spec: ParamSpec, model: ForwardModel, settings: SolveSettings, compaction: int, x_shared: bool,
                 blocks: list, chunk: int, n_real: list) -> list:
    """Fit every block (``(u0, fixed, x, y, w)`` committed to its device, a multiple of
    ``chunk`` lanes of which the first ``n_real`` are real) with lane
    compaction; the blocks advance in lockstep (one round dispatched on every
    device, then every one collected), so the devices work concurrently.
    Returns each block's output dict (device arrays)."""
    progs = _programs(spec, model, settings, int(compaction), x_shared)
    gens = [_drive(progs, b, chunk, n, x_shared) for b, n in zip(blocks, n_real, strict=True)]
    outs = [None] * len(gens)
    live = list(range(len(gens)))
    while live:
        for i in list(live):
            try:
                next(gens[i])
            except StopIteration as done:
                outs[i] = done.value
                live.remove(i)
    return outs
