"""Deprecated location of the gather's host preparation: use
:mod:`birefjax.render.gather` (``lists``, ``exitance``). Kept for one release."""

import warnings

from .gather import TREE_MIN_LIT_SAMPLES as TREE_MIN_LIT_SAMPLES
from .gather import cached_plan as cached_plan
from .gather import choose_gather as choose_gather
from .gather import lit_samples as lit_samples
from .gather import lit_subset as lit_subset

warnings.warn("birefjax.render.gather_plan moved to birefjax.render.gather", DeprecationWarning, stacklevel=2)
