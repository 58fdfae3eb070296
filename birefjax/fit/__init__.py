"""Fitting material parameters to measured or synthetic profiles (optimistix).

Units: r in mm, profiles R(r) in mm⁻², coefficients in mm⁻¹.

- :func:`fit_profile` one radial profile → :class:`FitResult` (values,
  standard errors, covariance, correlation, χ²_red, result code, steps,
  time, bound flags).
- :func:`fit_model` any :class:`ForwardModel` ``f(params, x)`` (e.g. a 2D
  beam-spot map) with the same result type.
- :func:`fit_profiles` many profiles, one compile per chunk shape (chunked
  vmap; lane compaction moves the lanes still iterating into smaller chunks,
  :mod:`birefjax.fit.lanes`) → :class:`BatchFitResult`.
- :func:`fit_bands` per-band or joint fits with σs′(λ) = a (λ/λ0)^−b.
- :func:`bootstrap`, :func:`profile_likelihood` for one parameter.
- data: :func:`load_profile`, :func:`validate_profile`, :func:`synthetic_profile`,
  :func:`load_beam_spot` (EXR/PNG/TIFF image, dark frame, saturation mask,
  noise model, entry point), :func:`radial_average`, :func:`load_spot_image`
  with a :class:`SpotImageConfig` ``[data]`` section.
- output: :func:`fitted_medium_toml`, :func:`medium_table` (the ``[medium]`` TOML).
- models: :class:`ForwardModel`, :func:`get_model`, :func:`register_model`.
- goodness of fit: ``FitResult.adequate`` (:func:`chi2_p_value`,
  :func:`adequacy`, :data:`ADEQUACY_P_VALUE`); χ² on a parameter grid
  (:func:`chi2_grid`); coverage of the 1σ intervals over noise draws
  (:func:`interval_coverage`, :func:`beam_spot_coverage`).
- linear scale of a model map (a power's start value): :func:`least_squares_scale`.
"""

from .adequacy import ADEQUACY_P_VALUE as ADEQUACY_P_VALUE
from .adequacy import adequacy as adequacy
from .adequacy import chi2_p_value as chi2_p_value
from .api import bootstrap as bootstrap
from .api import fit_bands as fit_bands
from .api import fit_model as fit_model
from .api import fit_profile as fit_profile
from .api import fit_profiles as fit_profiles
from .api import profile_likelihood as profile_likelihood
from .batch import BatchFitResult as BatchFitResult
from .beam_spot import fit_beam_spot as fit_beam_spot
from .coverage import beam_spot_coverage as beam_spot_coverage
from .coverage import interval_coverage as interval_coverage
from .data import Profile as Profile
from .data import load_profile as load_profile
from .data import save_profile_csv as save_profile_csv
from .data import synthetic_profile as synthetic_profile
from .data import validate_profile as validate_profile
from .material import fitted_medium_toml as fitted_medium_toml
from .material import medium_table as medium_table
from .models import ForwardModel as ForwardModel
from .models import get_model as get_model
from .models import register_model as register_model
from .params import ParamSpec as ParamSpec
from .params import Transform as Transform
from .params import make_spec as make_spec
from .params import power_law as power_law
from .scan import chi2_grid as chi2_grid
from .scan import least_squares_scale as least_squares_scale
from .solve import SOLVERS as SOLVERS
from .solve import FitResult as FitResult
from .solve import fit as fit
from .solve import result_name as result_name
from .spot_image import BeamSpot as BeamSpot
from .spot_image import SpotImageConfig as SpotImageConfig
from .spot_image import intensity_centroid as intensity_centroid
from .spot_image import load_beam_spot as load_beam_spot
from .spot_image import load_spot_image as load_spot_image
from .spot_image import radial_average as radial_average

__all__ = [
    "fit_profile", "fit_model", "fit_profiles", "fit_bands", "bootstrap", "profile_likelihood", "fit",
    "FitResult", "BatchFitResult", "Profile", "BeamSpot", "load_profile", "validate_profile",
    "save_profile_csv", "synthetic_profile", "load_beam_spot", "radial_average", "ForwardModel",
    "get_model", "register_model", "ParamSpec", "Transform", "make_spec", "power_law", "SOLVERS",
    "result_name", "SpotImageConfig", "load_spot_image", "intensity_centroid",
    "fitted_medium_toml", "medium_table", "ADEQUACY_P_VALUE", "adequacy", "chi2_p_value",
    "chi2_grid", "least_squares_scale", "interval_coverage", "beam_spot_coverage",
]
