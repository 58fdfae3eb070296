"""Material presets.

- :mod:`birefjax.materials.crystals`: birefringent crystals (Sellmeier
  dispersion n_o(λ), n_e(λ)) and the seed paper's constant-index material.
- :mod:`birefjax.materials.dispersion`: ``dispersive_medium`` — a medium's
  indices at spectral band centres (a crystal's Sellmeier curves or their shape).
- :mod:`birefjax.materials.measured`: measured scattering coefficients
  (Jensen et al. 2001), ``measured(name)``.
"""

from .crystals import *  # noqa: F401,F403
from .crystals import __all__ as _crystals_all
from .dispersion import DISPERSION_MODES as DISPERSION_MODES
from .dispersion import dispersive_medium as dispersive_medium
from .measured import *  # noqa: F401,F403
from .measured import __all__ as _measured_all

__all__ = list(_crystals_all) + ["DISPERSION_MODES", "dispersive_medium"] + list(_measured_all)
