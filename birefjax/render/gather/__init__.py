"""The multiple-scattering gather, M(x_i) = Σ_j w_j R(|x_i − x_j|; a_j).

One idea per module:

- :mod:`.dense` — every pair (:func:`gather`, :func:`gather_dipole`,
  :func:`gather_numpy`, :func:`gather_compiler_options`).
- :mod:`.build` — the cluster tree of a sample set, host work
  (:class:`SampleTree`, :func:`build_sample_tree`, :func:`default_capacity`,
  :func:`default_query_block`).
- :mod:`.moments` — per-call cluster moments and the far-node expansion.
- :mod:`.walk` — the in-program walk (traced query points).
- :mod:`.lists` — the interaction lists for concrete points: the planner
  (:func:`plan_tree_gather` → :class:`GatherPlan`, :func:`cached_plan`,
  :func:`lit_samples`) and their ``shard_map`` kernel.
- :mod:`.tree` — :func:`gather_tree`, the hierarchical gather (lists or walk).
- :mod:`.walls` — :func:`gather_walls`, the dense sum through finite walls
  (front R / back T of a slab pair, ``RenderSettings(thickness="local")``).
- :mod:`.walltree` — :func:`gather_walls_tree`, the same wall sum through
  the cluster tree (an oriented tree, normal and thickness moments,
  :func:`plan_wall_gather` → :class:`WallPlan`, :func:`cached_wall_plan`).
- :mod:`.exitance` — :func:`gather_exitance`, the renderer's one dispatcher
  (the profile gives the kernel, the settings dense or tree), with
  :func:`choose_gather` and :func:`lit_subset`.
"""

from .build import DEFAULT_ACCURACY as DEFAULT_ACCURACY
from .build import DEFAULT_LEAF_SIZE as DEFAULT_LEAF_SIZE
from .build import SampleTree as SampleTree
from .build import build_sample_tree as build_sample_tree
from .build import default_capacity as default_capacity
from .build import default_query_block as default_query_block
from .build import points_fingerprint as points_fingerprint
from .dense import gather as gather
from .dense import gather_compiler_options as gather_compiler_options
from .dense import gather_dipole as gather_dipole
from .dense import gather_numpy as gather_numpy
from .exitance import TREE_MIN_LIT_SAMPLES as TREE_MIN_LIT_SAMPLES
from .exitance import choose_gather as choose_gather
from .exitance import gather_exitance as gather_exitance
from .exitance import lit_subset as lit_subset
from .lists import PLAN_BUCKETS as PLAN_BUCKETS
from .lists import GatherPlan as GatherPlan
from .lists import cached_plan as cached_plan
from .lists import lit_samples as lit_samples
from .lists import plan_tree_gather as plan_tree_gather
from .tree import gather_tree as gather_tree
from .walls import gather_walls as gather_walls
from .walltree import WallPlan as WallPlan
from .walltree import cached_wall_plan as cached_wall_plan
from .walltree import gather_walls_tree as gather_walls_tree
from .walltree import plan_wall_gather as plan_wall_gather
