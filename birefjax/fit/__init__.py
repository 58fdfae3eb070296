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
- :func:`fit_image` camera images of a known object (the renderer's
  differentiable stages, or any :class:`ImageModel`) → :class:`ImageFitResult`.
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

# Names load lazily (PEP 562): importing ``birefjax.fit`` (e.g. for the
# numpy-only data readers a config check uses, :mod:`.data`, :mod:`.spot_image`)
# does not import JAX; the first use of a solver-side name does.
import importlib
import importlib.util

# eager: the function ``adequacy`` shares its name with its module, which an
# import of the module would otherwise bind here (numpy-only at import time)
from .adequacy import ADEQUACY_P_VALUE as ADEQUACY_P_VALUE
from .adequacy import adequacy as adequacy
from .adequacy import chi2_p_value as chi2_p_value

_EXPORTS = {
    "bootstrap": "api",
    "fit_bands": "api",
    "fit_model": "api",
    "fit_profile": "api",
    "fit_profiles": "api",
    "profile_likelihood": "api",
    "BatchFitResult": "batch",
    "fit_beam_spot": "beam_spot",
    "beam_spot_coverage": "coverage",
    "interval_coverage": "coverage",
    "fit_image": "image",
    "DetectorNoise": "image",
    "ImageFitResult": "image",
    "ImageModel": "image",
    "RendererView": "image",
    "renderer_view": "image",
    "chi2_grid": "scan",
    "least_squares_scale": "scan",
    "Profile": "data",
    "load_profile": "data",
    "save_profile_csv": "data",
    "synthetic_profile": "data",
    "validate_profile": "data",
    "fitted_medium_toml": "material",
    "medium_table": "material",
    "ForwardModel": "models",
    "get_model": "models",
    "register_model": "models",
    "ParamSpec": "params",
    "Transform": "params",
    "make_spec": "params",
    "power_law": "params",
    "SOLVERS": "solve",
    "FitResult": "solve",
    "fit": "solve",
    "result_name": "solve",
    "BeamSpot": "spot_image",
    "SpotImageConfig": "spot_image",
    "intensity_centroid": "spot_image",
    "load_beam_spot": "spot_image",
    "load_spot_image": "spot_image",
    "radial_average": "spot_image",
}


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        if importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f"{__name__}.{name}")  # a submodule, e.g. birefjax.fit.spot_image
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = [
    "fit_profile", "fit_model", "fit_profiles", "fit_bands", "bootstrap", "profile_likelihood", "fit",
    "FitResult", "BatchFitResult", "Profile", "BeamSpot", "load_profile", "validate_profile",
    "save_profile_csv", "synthetic_profile", "load_beam_spot", "radial_average", "ForwardModel",
    "get_model", "register_model", "ParamSpec", "Transform", "make_spec", "power_law", "SOLVERS",
    "result_name", "SpotImageConfig", "load_spot_image", "intensity_centroid",
    "fitted_medium_toml", "medium_table", "ADEQUACY_P_VALUE", "adequacy", "chi2_p_value",
    "chi2_grid", "least_squares_scale", "interval_coverage", "beam_spot_coverage",
    "fit_image", "DetectorNoise", "ImageFitResult", "ImageModel", "RendererView", "renderer_view",
]
