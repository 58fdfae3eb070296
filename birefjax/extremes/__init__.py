"""Numerical stability at the extremes: every public kernel and its gradient
over the extremes of its inputs, in float32 and float64.

- :mod:`birefjax.extremes.cases`: :class:`Axes` (the extreme levels),
  :class:`Case` (a kernel as a single-sample function on a grid),
  :func:`all_cases` (optics, scatter, render, geometry groups) and the grid
  helpers :func:`product_grid`, :func:`incident_direction`, :func:`axis_vector`.
- :mod:`birefjax.extremes.checks`: :func:`count_non_finite`,
  :func:`bad_points`, :func:`relative_error_per_point`,
  :func:`range_violations`, :func:`per_level_max`, and the harness
  :func:`evaluate_case` / :func:`run_case`.

Used by ``experiments/extremes.py``.
"""

from .cases import Axes as Axes
from .cases import Case as Case
from .cases import all_cases as all_cases
from .cases import axis_vector as axis_vector
from .cases import incident_direction as incident_direction
from .cases import product_grid as product_grid
from .checks import FRACTION_FIELDS as FRACTION_FIELDS
from .checks import bad_points as bad_points
from .checks import count_non_finite as count_non_finite
from .checks import evaluate_case as evaluate_case
from .checks import per_level_max as per_level_max
from .checks import range_violations as range_violations
from .checks import relative_error_per_point as relative_error_per_point
from .checks import run_case as run_case
