"""Uniaxial optics: ordinary/extraordinary refraction, walk-off, Fresnel, exit.

Conventions: ``normal`` points INTO the medium being entered; ``optic_axis``
is any nonzero vector (normalised internally, sign irrelevant); angles in
radians; birefringence Δ = n_e² − n_o² is always evaluated in product form.
Equation → function map: ``papers/uniaxial.md``.
"""

from .exit import InternalReflection as InternalReflection
from .exit import exit_direction as exit_direction
from .exit import exit_extraordinary as exit_extraordinary
from .exit import exit_ordinary as exit_ordinary
from .exit import internal_index_vector as internal_index_vector
from .exit import internal_ray_towards as internal_ray_towards
from .exit import reflect_internal as reflect_internal
from .frame import beam_direction as beam_direction
from .frame import map_edges as map_edges
from .frame import optic_axis_from_angles as optic_axis_from_angles
from .frame import pixel_centres as pixel_centres
from .frame import to_walk_frame as to_walk_frame
from .fresnel import FresnelDielectric as FresnelDielectric
from .fresnel import FresnelExit as FresnelExit
from .fresnel import FresnelSplit as FresnelSplit
from .fresnel import fresnel_dielectric as fresnel_dielectric
from .fresnel import fresnel_exit as fresnel_exit
from .fresnel import fresnel_split as fresnel_split
from .uniaxial import ExtraordinaryRefraction as ExtraordinaryRefraction
from .uniaxial import Refracted as Refracted
from .uniaxial import birefringence_delta as birefringence_delta
from .uniaxial import e_wave_from_tangent as e_wave_from_tangent
from .uniaxial import extraordinary_index as extraordinary_index
from .uniaxial import extraordinary_index_cos2 as extraordinary_index_cos2
from .uniaxial import ray_direction as ray_direction
from .uniaxial import ray_index as ray_index
from .uniaxial import refract_extraordinary as refract_extraordinary
from .uniaxial import refract_ordinary as refract_ordinary
from .uniaxial import tangential_index as tangential_index
from .uniaxial import walkoff_angle as walkoff_angle
from .uniaxial import walkoff_between as walkoff_between
from .uniaxial import walkoff_tan_cos2 as walkoff_tan_cos2
from .uniaxial import wave_from_ray as wave_from_ray
