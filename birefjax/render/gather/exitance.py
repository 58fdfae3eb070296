r"""The one dispatcher: a profile's exitance gathered over a sample set.

    M(x_i) = Σ_j w_j R(|x_i − x_j|; η_j)

The profile says how it is summed (:meth:`birefjax.scatter.Profile.pair_kernel`
for the dense sum, :meth:`~birefjax.scatter.Profile.radial_kernel` for the
tree, whose per-sample arguments are averaged per cluster); the settings say
which sum: ``"dense"`` (:func:`.dense.gather`, every pair) or ``"tree"``
(:func:`.tree.gather_tree`: the interaction lists when a plan is given or the
points are concrete, else the in-program walk). ``"auto"`` is resolved on the
host before the stage compiles (:func:`choose_gather`).
"""

import jax.numpy as jnp
import numpy as np

from .dense import gather
from .tree import gather_tree

# Measured crossover (direct calls on the 256² paper cup, papers/jensen-buhler-2002.md "In the
# renderer"): 2753 lit samples a tie, 11 003 lit the tree ×3.2 (256²) and ×4.1 (64²) faster.
TREE_MIN_LIT_SAMPLES = 4096


def choose_gather(settings, n_lit: int) -> str:
    """``settings.gather`` resolved: ``"auto"`` → ``"tree"`` when ``n_lit``
    ≥ :data:`TREE_MIN_LIT_SAMPLES`, else ``"dense"``."""
    if settings.gather != "auto":
        return settings.gather
    return "tree" if n_lit >= TREE_MIN_LIT_SAMPLES else "dense"


def gather_exitance(x, sample_points, weights, profile, sigma_a, sigma_s_prime, eta, *, g, settings, tree=None, plan=None,
                    devices=None):
    r"""$M_i = \sum_j w_j R(\lVert x_i - x_j\rVert; \eta_j)$ for one material (scalars σa, σs′, g).

    ``profile``: a :class:`birefjax.scatter.Profile`; ``eta``: a scalar (every
    sample shares it) or ``(M,)``. ``settings`` (a
    :class:`~birefjax.render.RenderSettings`): ``gather`` (``"tree"``; else,
    ``"auto"`` unresolved included, the dense sum), the dense chunk sizes, the tree's ε and query block.
    ``tree``: the :class:`SampleTree` of ``sample_points`` (tree only);
    ``plan``: its interaction lists for ``x`` (None: the in-program walk when
    ``x`` is traced); ``devices``: where the lists' blocks run (None: one).
    """
    m = sample_points.shape[0]
    if settings.gather == "tree":
        k = profile.radial_kernel(sigma_a, sigma_s_prime, eta, g=g)
        return gather_tree(x, tree, k.weigh(weights), k.fn, sample_args=k.per_sample(m), accuracy=settings.gather_accuracy,
                           query_block=settings.gather_query_block or None, plan=plan, devices=devices or 1)
    k = profile.pair_kernel(sigma_a, sigma_s_prime, eta, g=g)
    return gather(x, sample_points, k.weigh(weights), k.fn, sample_args=k.per_sample(m), squared_distance=k.squared,
                  chunk_queries=settings.chunk_queries, chunk_samples=settings.chunk_samples)


def lit_subset(scene, irradiance, lit):
    """``(scene, irradiance)`` restricted to the samples ``lit`` (the dense
    gather's exact reduction: unlit samples have weight 0); unchanged when
    every sample is lit."""
    import dataclasses

    if lit.all():
        return scene, irradiance
    j = jnp.asarray(np.flatnonzero(lit).astype(np.int32))
    s = scene.samples
    sub = dataclasses.replace(s, points=s.points[j], normals=s.normals[j], areas=s.areas[j], triangle=s.triangle[j],
                              attributes={k: v[j] for k, v in s.attributes.items()})
    d = scene.sample_thickness
    return dataclasses.replace(scene, samples=sub, sample_tree=None, sample_thickness=None if d is None else d[j]), irradiance[j]
