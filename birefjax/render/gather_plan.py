"""Host-side preparation of the multiple-scattering gather (once per camera,
mesh and light; reused for every material).

Before the gather stage compiles, :func:`birefjax.render.render_image` knows
the visible shading points and the shadowed irradiance E_j of every sample
(both concrete, independent of the material). Two exact reductions follow:

- **Unlit samples are left out.** The gather weight of sample j is
  T_j E_j A_j (Jensen & Buhler 2002, M_o(x) = Σ_j R_d(|x − x_j|) E_j A_j),
  so a sample with E_j = 0 in every channel (facing away from the light or
  in shadow) adds exactly nothing: the dense gather runs over the lit
  subset, the tree gather drops every cluster without a lit sample from
  its interaction lists (:func:`birefjax.render.tree.plan_tree_gather`
  ``active=``). On the 256² paper cup 11 003 of 31 488 samples are lit.
- **The tree's interaction lists are built once** for these points
  (:func:`birefjax.render.tree.plan_tree_gather`, cached on the points,
  tree, lit mask, ε and block size), so a re-render with new material
  values only aggregates the cluster moments and sums.

``gather = "auto"`` picks the method by a measured rule (:func:`choose_gather`).
"""

import collections
import hashlib

import jax.numpy as jnp
import numpy as np

# Measured crossover (direct calls on the 256² paper cup, papers/jensen-buhler-2002.md "In the
# renderer"): 2753 lit samples a tie, 11 003 lit the tree ×3.2 (256²) and ×4.1 (64²) faster.
TREE_MIN_LIT_SAMPLES = 4096

_PLANS: collections.OrderedDict = collections.OrderedDict()
_PLAN_CACHE_SIZE = 8


def lit_samples(irradiance) -> np.ndarray:
    """``(M,)`` bool: samples with E_j > 0 in some channel (host)."""
    e = np.asarray(irradiance)
    return np.any(e.reshape(e.shape[0], -1) > 0, axis=1)


def choose_gather(settings, n_lit: int) -> str:
    """``settings.gather`` resolved: ``"auto"`` → ``"tree"`` when ``n_lit``
    ≥ :data:`TREE_MIN_LIT_SAMPLES`, else ``"dense"``."""
    if settings.gather != "auto":
        return settings.gather
    return "tree" if n_lit >= TREE_MIN_LIT_SAMPLES else "dense"


def _key(*arrays) -> str:
    h = hashlib.sha1()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.shape, a.dtype)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def cached_plan(x, tree, accuracy: float, query_block: int | None, active):
    """:func:`birefjax.render.tree.plan_tree_gather` of ``x`` over ``tree``,
    kept for the last few (points, tree, ε, block, ``active``) seen."""
    from .tree import plan_tree_gather

    key = (_key(x, active), tree.fingerprint, float(accuracy), query_block)
    plan = _PLANS.get(key)
    if plan is None:
        plan = plan_tree_gather(np.asarray(x), tree, accuracy=accuracy, query_block=query_block, active=active)
        _PLANS[key] = plan
        while len(_PLANS) > _PLAN_CACHE_SIZE:
            _PLANS.popitem(last=False)
    else:
        _PLANS.move_to_end(key)
    return plan


def lit_subset(scene, irradiance, lit):
    """``(scene, irradiance)`` restricted to the samples ``lit`` (the dense
    gather's exact reduction); unchanged when every sample is lit."""
    import dataclasses

    if lit.all():
        return scene, irradiance
    j = jnp.asarray(np.flatnonzero(lit).astype(np.int32))
    s = scene.samples
    sub = dataclasses.replace(s, points=s.points[j], normals=s.normals[j], areas=s.areas[j], triangle=s.triangle[j],
                              attributes={k: v[j] for k, v in s.attributes.items()})
    return dataclasses.replace(scene, samples=sub, sample_tree=None), irradiance[j]
