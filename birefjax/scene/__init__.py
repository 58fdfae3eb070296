"""The scene pipeline: config sections → medium, mesh scene, camera, light,
render settings, sample set and beam, and the comparisons the studies make.

- Sections (:mod:`birefjax.scene.sections`, stdlib only):
  :class:`MediumConfig`, :class:`SceneConfig` (mesh, light, background),
  :class:`CameraConfig`, :class:`RenderConfig`, :class:`BeamConfig`, and
  :class:`SceneSections` (an experiment config with all four scene sections).
- Builders (:mod:`birefjax.scene.build`): :func:`build_medium` (a
  :class:`MediumConfig` → :class:`~birefjax.medium.Medium`),
  :func:`spectral_medium`, :func:`build_camera`, :func:`build_mesh`,
  :func:`build_samples`, :func:`build_scene`, :func:`render_settings`,
  :func:`render_with_cost`, :func:`load_scene_config`.
- Sample density (:mod:`birefjax.scene.density`, numpy): spacing ≤ f·ℓ′
  from the medium, :class:`CoarseSamplesWarning`.
- With/without double refraction (:mod:`birefjax.scene.variants`):
  :func:`render_birefringence_pair`, :func:`pair_timings`.
- Beam (:mod:`birefjax.scene.beam`): :func:`beam_direction`,
  :func:`pixel_centres`, :func:`beam_maps`, :func:`refracted_rays`,
  :func:`surface_offset`.
- Comparisons (:mod:`birefjax.scene.compare`, numpy): :func:`rel_l2`,
  :func:`rel_max`, :func:`centroid`, :func:`block_mean`,
  :func:`pareto_front`, :func:`cheapest_within`, :func:`recommendations`,
  :func:`greedy_minimal_model`, :func:`term_report`,
  :func:`predicted_separation`; Monte Carlo vs model per radial bin:
  :func:`annulus_means`, :func:`z_scores`, :func:`chi2_per_bin`,
  :func:`profile_agreement`.
- Plates (:mod:`birefjax.scene.plate`): :func:`plate_prediction`.

Importing this package loads no JAX (the sections are standard library,
the comparisons numpy); the builders import JAX when called. The R, G, B
wavelengths that spread 3 values over bands are
``birefjax.render.spectral.RGB_PRIMARY_WAVELENGTHS_NM`` (``scene.RGB_NM``, the
old name, still reads it, with a DeprecationWarning).
"""

from .beam import beam_direction as beam_direction
from .beam import beam_maps as beam_maps
from .beam import pixel_centres as pixel_centres
from .beam import refracted_rays as refracted_rays
from .beam import surface_offset as surface_offset
from .build import build_camera as build_camera
from .build import build_medium as build_medium
from .build import build_mesh as build_mesh
from .build import build_samples as build_samples
from .build import build_scene as build_scene
from .build import check_dispersion as check_dispersion
from .build import load_scene_config as load_scene_config
from .build import render_settings as render_settings
from .build import render_with_cost as render_with_cost
from .build import spectral_medium as spectral_medium
from .compare import annulus_means as annulus_means
from .compare import block_mean as block_mean
from .compare import centroid as centroid
from .compare import cheapest_within as cheapest_within
from .compare import chi2_per_bin as chi2_per_bin
from .compare import greedy_minimal_model as greedy_minimal_model
from .compare import high_frequency_energy as high_frequency_energy
from .compare import pareto_front as pareto_front
from .compare import predicted_separation as predicted_separation
from .compare import profile_agreement as profile_agreement
from .compare import recommendations as recommendations
from .compare import rel_l2 as rel_l2
from .compare import rel_max as rel_max
from .compare import term_report as term_report
from .compare import z_scores as z_scores
from .density import CoarseSamplesWarning as CoarseSamplesWarning
from .plate import plate_prediction as plate_prediction
from .sections import BeamConfig as BeamConfig
from .sections import CameraConfig as CameraConfig
from .sections import MediumConfig as MediumConfig
from .sections import RenderConfig as RenderConfig
from .sections import SceneConfig as SceneConfig
from .sections import SceneSections as SceneSections
from .variants import pair_timings as pair_timings
from .variants import render_birefringence_pair as render_birefringence_pair


def __getattr__(name):
    if name == "RGB_NM":  # one definition: render.spectral (issue 24)
        import warnings

        from ..render.spectral import RGB_PRIMARY_WAVELENGTHS_NM

        warnings.warn("birefjax.scene.RGB_NM is birefjax.render.spectral.RGB_PRIMARY_WAVELENGTHS_NM",
                      DeprecationWarning, stacklevel=2)
        return RGB_PRIMARY_WAVELENGTHS_NM
    raise AttributeError(f"module 'birefjax.scene' has no attribute {name!r}")
