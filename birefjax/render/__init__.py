"""Rendering: camera, static settings, gather kernel, slices and images.

- :class:`PinholeCamera`, :func:`camera_rays` — primary rays.
- :class:`RenderSettings` — static, hashable: which terms are traced.
- :func:`gather` — Σ_j w_j Rd(|x_i − x_j|), chunked, memory bounded;
  :func:`gather_dipole` — the classical-dipole case at full speed
  (:mod:`birefjax.render.gather`: dense, tree build, moments, walk,
  interaction lists and the one dispatcher :func:`gather_exitance`; the
  name ``render.gather`` is the function, so import the subpackage's
  names with ``from birefjax.render.gather import …``).
- :func:`beam_spot_maps` — pencil-beam surface maps R(x, y) on a slab.
- :class:`Scene`, :func:`render_image` — the cup image pass, the one
  driver of the stages in :mod:`birefjax.render.stages`;
  :func:`with_sample_tree` attaches the cluster tree for ``gather="tree"``.
- :func:`build_sample_tree`, :func:`gather_tree` — the hierarchical gather
  (Jensen & Buhler 2002 §4, ``render.gather``); :func:`plan_tree_gather` →
  :class:`GatherPlan`, its interaction lists for concrete shading points.
- :func:`truth_view`, :func:`write_truth_view`, :func:`exit_law_norm`,
  :func:`face_groups`, :func:`group_exitance`, :func:`compare_groups`,
  :func:`multiple_part`, :func:`renderer_exitance` —
  the mesh Monte Carlo's exitance in the renderer's units (``render.truth``).
- :func:`band_wavelengths`, :func:`dispersive_medium`, :func:`light_spectrum`,
  :func:`bands_to_srgb` — spectral bands with dispersion (``render.spectral``).
"""

from .camera import PinholeCamera as PinholeCamera
from .camera import camera_rays as camera_rays
from .camera import pinhole_ray as pinhole_ray
from .gather import DEFAULT_ACCURACY as DEFAULT_ACCURACY
from .gather import GatherPlan as GatherPlan
from .gather import SampleTree as SampleTree
from .gather import build_sample_tree as build_sample_tree
from .gather import default_capacity as default_capacity
from .gather import default_query_block as default_query_block
from .gather import gather as gather
from .gather import gather_compiler_options as gather_compiler_options
from .gather import gather_dipole as gather_dipole
from .gather import gather_exitance as gather_exitance
from .gather import gather_numpy as gather_numpy
from .gather import gather_tree as gather_tree
from .gather import plan_tree_gather as plan_tree_gather
from .image import Scene as Scene
from .image import render_image as render_image
from .image import resolve_profile as resolve_profile
from .image import with_sample_thickness as with_sample_thickness
from .image import with_sample_tree as with_sample_tree
from .settings import RenderSettings as RenderSettings
from .slices import beam_entry as beam_entry
from .slices import beam_spot_maps as beam_spot_maps
from .slices import line_profile as line_profile
from .slices import radial_profile as radial_profile
from .spectral import band_wavelengths as band_wavelengths
from .spectral import bands_to_srgb as bands_to_srgb
from .spectral import bands_to_srgb_matrix as bands_to_srgb_matrix
from .spectral import dispersive_medium as dispersive_medium
from .spectral import light_spectrum as light_spectrum
from .truth import TruthView as TruthView
from .truth import compare_groups as compare_groups
from .truth import exit_law_norm as exit_law_norm
from .truth import face_groups as face_groups
from .truth import group_exitance as group_exitance
from .truth import multiple_part as multiple_part
from .truth import renderer_exitance as renderer_exitance
from .truth import truth_view as truth_view
from .truth import write_truth_view as write_truth_view
