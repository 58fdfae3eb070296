r"""Hierarchical point gather (Jensen & Buhler 2002, §4): the entry point.

The same sum as :func:`birefjax.render.gather`,

    M(x_i) = Σ_j w_j Rd(|x_i − x_j|; a_j),

but samples far from a shading point are taken a cluster at a time. Jensen &
Buhler (*A Rapid Hierarchical Rendering Technique for Translucent
Materials*, SIGGRAPH 2002, §4) store the sample points in an octree and
treat a node as one point at its irradiance-weighted centroid P with the
summed weight when its solid angle seen from x is small,
ΔΩ = A/|x − P|² < ε; otherwise they descend.

**Criterion** (conservative form of J&B's): a node is far from x when

    ΔΩ = ρ² / d_min² < ε,   d_min = |x − c| − ρ > 0,

where d_min is the nearest any of its samples can be (J&B use the area A
and the centroid distance; for a flat disc A = πρ², and d_min ≤ |x − P|).
A far node contributes W · Rd(|x − P|; ā). Every node that is not far is
opened; the leaves that are still not far are summed exactly, sample by
sample (the near field). ``accuracy`` is ε.

:func:`gather_tree` runs the same criterion two ways: the interaction lists
(:mod:`.lists`, built on the host for concrete query points; the fast path)
or the in-program walk (:mod:`.walk`, traced points or an explicit
capacity). The tree itself: :mod:`.build`; its per-call moments and the
far-node expansion: :mod:`.moments`.

Differentiable in ``weights`` and in anything ``profile_fn`` closes over
(material): the tree walk only selects indices (from geometry), the sums are
ordinary JAX arithmetic.

**Speed on CPU:** compile the enclosing program with
:func:`birefjax.render.gather_compiler_options` (YNNPACK fusion off), as the
renderer does for its gather stage: the walk ran 3.4× faster that way
(0.19 vs 0.65 s for 1024 queries on 2^16 sphere samples,
experiments/bench_tree.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ...errors import InputError
from ...parallel import resolve_devices
from .build import (
    DEFAULT_ACCURACY,
    DEFAULT_QUERY_BLOCK,
    SampleTree,
    default_capacity,
    default_query_block,
    points_fingerprint,
)
from .lists import GatherPlan, lists_gather, plan_tree_gather
from .walk import walk_gather


def gather_tree(
    query_points,
    tree: SampleTree,
    weights,
    profile_fn,
    *,
    sample_args: tuple = (),
    accuracy: float = DEFAULT_ACCURACY,
    capacity: int | None = None,
    chunk_queries: int = 256,
    expansion: str = "quadrupole",
    query_block: int | None = None,
    sample_points=None,
    return_overflow: bool = False,
    plan: GatherPlan | None = None,
    active=None,
    devices=None,
):
    r"""$M_i \approx \sum_j w_j R_d(\lVert x_i - x_j\rVert; a_j)$ through the cluster tree.

    **Arguments:**

    - ``query_points``: ``(N, 3)`` shading points, mm.
    - ``tree``: :func:`build_sample_tree` of the M sample points.
    - ``weights``: ``(M,)`` sample weights w_j, or ``(M, C)`` (channels
      share ``profile_fn``; for a per-channel profile ``jax.vmap`` over
      channels yourself).
    - ``profile_fn``: ``profile_fn(r, *per_sample)`` elementwise, mm⁻², as in
      :func:`birefjax.render.gather`; finite for every r ≥ 0. Static (hashed
      by identity: pass the same function object to avoid recompiles) —
      material values are best passed through ``sample_args`` or closed
      over inside a jitted caller.
    - ``sample_args``: tuple of ``(M,)`` per-sample profile arguments
      (e.g. η_j); far nodes use their |w|-weighted mean.
    - ``accuracy``: ε of the criterion ρ²/d_min² < ε (module docstring);
      traced (a new value does not recompile when ``capacity`` is given).
      ε ≤ 0 makes every leaf near: the dense sum.
    - ``capacity`` (static): open nodes per level and query; default
      :func:`default_capacity` (from ε).
    - ``chunk_queries`` (static): queries per ``lax.map`` step (memory).
    - ``query_block`` (static): queries per walk (module docstring); None:
      :func:`default_query_block` for concrete points, 1 for traced ones.
    - ``sample_points``: optional ``(M, 3)`` points to check that ``tree``
      was built for them (fingerprint; skipped when traced).
    - ``return_overflow``: also return the ``(N,)`` int32 count of nodes
      taken as far only because the capacity was full (0: the criterion
      held everywhere; always 0 with interaction lists).
    - ``plan``: :func:`plan_tree_gather` of these query points (the lists,
      reused for every material and light; traced query points need it to
      avoid the in-program walk). None: for concrete query points and
      accuracy and no ``capacity``, the lists are built here on the host;
      otherwise the in-program walk with its fixed ``capacity`` runs.
    - ``active``: optional ``(M,)`` bool for the lists built here
      (:func:`plan_tree_gather`): samples outside it must have weight 0.
    - ``devices`` (:func:`birefjax.parallel.resolve_devices`: None →
      all local devices of the default backend, an int n → the first n, or a
      list of ``jax.Device``): the interaction lists' query blocks are split
      evenly over a one-axis device mesh (``jax.shard_map``; each bucket
      padded with zero blocks to a multiple of the device count; the tree,
      weights and query points replicated, the node table built on every
      device). A query's value is the one-device value to a few ulp: each
      block's arithmetic is the same, but XLA compiles a device's share (a
      shorter, possibly narrower ``lax.map``) as its own loop and now and
      then rounds a query 1 ulp apart (measured ≤ 1.2e-7 relative, float32).
      With several processes (``jax.distributed``) the default mesh spans
      the devices of every process: each process passes the same points,
      plan and weights and computes its own devices' blocks; the result is
      a global array (:func:`birefjax.parallel.to_host` gathers it). The
      in-program walk (traced points without a plan, or ``capacity``) is
      not split: it runs where it is called.

    The interaction lists and the walk give the same partition criterion;
    the lists are faster (no capacity slots: each block evaluates exactly
    its far nodes and near leaves).

    **Returns:** ``(N,)`` (or ``(N, C)``) gathered exitance, dtype of the
    inputs; with ``return_overflow`` a pair ``(M, overflow)``.
    """
    if not isinstance(tree, SampleTree):
        raise InputError(f"gather_tree: tree must be a SampleTree (build_sample_tree), got {type(tree).__name__}")
    q = jnp.asarray(query_points)
    if q.ndim != 2 or q.shape[1] != 3:
        raise InputError(f"gather_tree: query_points must be (N, 3), got shape {q.shape}")
    w = jnp.asarray(weights)
    if w.ndim not in (1, 2) or w.shape[0] != tree.n_samples:
        raise InputError(
            f"gather_tree: weights must be (M,) or (M, C) with M = {tree.n_samples} (the tree's sample count), got shape {w.shape}"
        )
    args = tuple(jnp.asarray(a) for a in sample_args)
    for k, a in enumerate(args):
        if a.shape != (tree.n_samples,):
            raise InputError(f"gather_tree: sample_args[{k}] must be ({tree.n_samples},), got shape {a.shape}")
    if sample_points is not None and not isinstance(sample_points, jax.core.Tracer):
        sp = np.asarray(sample_points)
        if sp.shape != (tree.n_samples, 3) or points_fingerprint(sp) != tree.fingerprint:
            raise InputError(
                f"gather_tree: tree was built for other sample points ({tree.n_samples} points, fingerprint "
                f"{tree.fingerprint}; got {sp.shape[0] if sp.ndim else 0} points, fingerprint {points_fingerprint(sp) if sp.ndim == 2 else '-'})"
            )
    if expansion not in ("monopole", "quadrupole"):
        raise InputError(f"gather_tree: expansion must be 'monopole' or 'quadrupole', got {expansion!r}")
    devs = resolve_devices(devices)
    traced = any(isinstance(a, jax.core.Tracer) for a in (query_points, tree.radii[0], accuracy))
    use_walk = plan is None and (traced or capacity is not None)
    if query_block is not None and int(query_block) < 1:
        raise InputError(f"gather_tree: query_block must be >= 1 (or None: automatic), got {query_block!r}")
    if capacity is None and not use_walk:
        capacity = 1  # unused: interaction lists
    if capacity is None:
        if isinstance(accuracy, jax.core.Tracer):
            raise InputError("gather_tree: a traced accuracy needs an explicit capacity")
        capacity = default_capacity(tree, accuracy)
    capacity = int(min(max(1, int(capacity)), tree.n_leaves))
    dt = jnp.result_type(q, w, tree.leaf_points)
    q = q.astype(dt)
    t = jax.tree_util.tree_map(lambda a: a.astype(dt) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    eps = jnp.asarray(accuracy, dt)
    eps = jnp.where(eps > 0, eps, jnp.zeros_like(eps))
    if query_block is None:
        concrete = not any(isinstance(a, jax.core.Tracer) for a in (query_points, tree.radii[0]))
        query_block = default_query_block(query_points, tree) if concrete else DEFAULT_QUERY_BLOCK
    quad = expansion == "quadrupole"
    if plan is not None:
        if not isinstance(plan, GatherPlan) or plan.n_queries != q.shape[0] or plan.tree_fingerprint != tree.fingerprint:
            raise InputError(
                f"gather_tree: plan was built for other points or another tree (plan: {getattr(plan, 'n_queries', '-')} queries, "
                f"tree {getattr(plan, 'tree_fingerprint', '-')}; here {q.shape[0]} queries, tree {tree.fingerprint})"
            )
    elif not use_walk:
        plan = plan_tree_gather(query_points, tree, accuracy=float(accuracy), query_block=query_block, active=active)
    if plan is not None:
        split = devs if len(devs) > 1 else None
        run = lambda wc: lists_gather(q, t, wc.astype(dt), args, plan, profile_fn, int(chunk_queries), quad, split)
        over0 = jnp.zeros((q.shape[0],), jnp.int32)
        out = jax.vmap(run, in_axes=1, out_axes=1)(w) if w.ndim == 2 else run(w)
        return (out, over0) if return_overflow else out
    run = lambda wc: walk_gather(q, t, wc.astype(dt), args, eps, profile_fn, capacity, int(chunk_queries), quad, int(query_block))
    if w.ndim == 2:
        out, over = jax.vmap(run, in_axes=1, out_axes=(1, 0))(w)
        over = over[0]
    else:
        out, over = run(w)
    return (out, over) if return_overflow else out

