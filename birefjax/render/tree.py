"""Deprecated location of the hierarchical gather: use :mod:`birefjax.render.gather`
(``build``, ``moments``, ``walk``, ``lists``, ``tree``). Kept for one release."""

import warnings

from .gather import DEFAULT_ACCURACY as DEFAULT_ACCURACY
from .gather import DEFAULT_LEAF_SIZE as DEFAULT_LEAF_SIZE
from .gather import PLAN_BUCKETS as PLAN_BUCKETS
from .gather import GatherPlan as GatherPlan
from .gather import SampleTree as SampleTree
from .gather import build_sample_tree as build_sample_tree
from .gather import default_capacity as default_capacity
from .gather import default_query_block as default_query_block
from .gather import gather_tree as gather_tree
from .gather import plan_tree_gather as plan_tree_gather
from .gather import points_fingerprint as points_fingerprint

warnings.warn("birefjax.render.tree moved to birefjax.render.gather", DeprecationWarning, stacklevel=2)
