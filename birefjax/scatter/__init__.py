"""Scattering models: phase functions, the dipole family, single scattering, the profile tables.

Units: mm, mm⁻¹; radiance outputs follow the conventions stated per function.
All functions are pure, single-sample and dtype-generic; callers ``vmap``.

Radial profiles are objects with one interface (:class:`Profile`: value,
total, pair kernel, radial kernel, static knobs; :mod:`.profile_base`):
:func:`profile` returns the registered one (``"dipole"`` a
:class:`DipoleProfile`, the others :class:`FunctionProfile` of their
functions), and the renderer's gathers sum the :class:`PairKernel` it gives.
"""

from .birefringent import birefringent_profile as birefringent_profile
from .birefringent import birefringent_total as birefringent_total
from .birefringent import bssrdf_birefringent as bssrdf_birefringent
from .boundary import MIXINGS as MIXINGS
from .boundary import BoundaryModes as BoundaryModes
from .boundary import boundary_modes as boundary_modes
from .boundary import effective_extraordinary_index as effective_extraordinary_index
from .boundary import internal_diffuse_reflectance as internal_diffuse_reflectance
from .boundary import mode_etas as mode_etas
from .boundary import modes_profile as modes_profile
from .boundary import modes_total as modes_total
from .dipole import A_coefficient as A_coefficient
from .dipole import DipoleProfile as DipoleProfile
from .dipole import albedo_from_total as albedo_from_total
from .dipole import coefficients_from_total as coefficients_from_total
from .dipole import dipole_optical as dipole_optical
from .dipole import dipole_optical_constants as dipole_optical_constants
from .dipole import dipole_profile as dipole_profile
from .dipole import dipole_total as dipole_total
from .dipole import fdr as fdr
from .dipole import fdr_exact as fdr_exact
from .dipole import fresnel_moment as fresnel_moment
from .dipole import sigma_tr as sigma_tr
from .dipole import z_r as z_r
from .dipole import z_v as z_v
from .phase import hg_pdf_direction as hg_pdf_direction
from .phase import hg_phase as hg_phase
from .phase import sample_hg_cos as sample_hg_cos
from .phase import sample_hg_direction as sample_hg_direction
from .profile_base import FunctionProfile as FunctionProfile
from .profile_base import PairKernel as PairKernel
from .profile_base import Profile as Profile
from .profiles import RegisteredProfile as RegisteredProfile
from .profiles import better_dipole_profile as better_dipole_profile
from .profiles import better_dipole_total as better_dipole_total
from .profiles import bssrdf as bssrdf
from .profiles import bssrdf_dipole as bssrdf_dipole
from .profiles import fresnel_transmittance_in as fresnel_transmittance_in
from .profiles import pbd_ms_profile as pbd_ms_profile
from .profiles import pbd_profile as pbd_profile
from .profiles import pbd_single_profile as pbd_single_profile
from .profiles import profile as profile
from .profiles import profile_jit as profile_jit
from .profiles import profile_names as profile_names
from .profiles import profile_pair_kernel as profile_pair_kernel
from .profiles import profile_radial_kernel as profile_radial_kernel
from .profiles import profile_static_knobs as profile_static_knobs
from .profiles import profile_total as profile_total
from .profiles import register_profile as register_profile
from .single import planar_entry_distance as planar_entry_distance
from .single import single_scattering as single_scattering
from .single import single_scattering_birefringent as single_scattering_birefringent
from .slab import multipole_slab as multipole_slab
from .slab import multipole_totals as multipole_totals
from .slab import register_slab_profile as register_slab_profile
from .slab import slab_eta_rows as slab_eta_rows
from .slab import slab_pair_kernel as slab_pair_kernel
from .slab import slab_profile as slab_profile
from .slab import slab_profile_names as slab_profile_names
from .tables import ProfileTable as ProfileTable
from .tables import TableGrid as TableGrid
from .tables import albedo_from_total_tabulated as albedo_from_total_tabulated
from .tables import check_table_range as check_table_range
from .tables import (
    coefficients_from_total_tabulated as coefficients_from_total_tabulated,
)
from .tables import load_grid as load_grid
from .tables import tabulated_profile as tabulated_profile
from .tables import tabulated_profile_exact as tabulated_profile_exact
from .tables import tabulated_profile_noise as tabulated_profile_noise
from .tables import tabulated_total as tabulated_total
from .tables import tabulated_total_exact as tabulated_total_exact

# The built-in profile names, "mc_table" (the tabulated Monte Carlo, multiple
# part) included; the registry may grow later: :func:`profile_names`.
PROFILE_NAMES = profile_names()
