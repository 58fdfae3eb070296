r"""Transport-exact reflectance profiles from tabulated Monte Carlo runs (scaled Monte Carlo).

One baseline half-space run per (g, η) without absorption gives every
(σa, σs) exactly, $R(r) = \sigma_t^2\,\tilde R(\sigma_t r; a)$,
$\tilde R = \sum_k H(\tilde\rho, k)\,a^k$ (Kienle & Patterson, Phys. Med. Biol.
41, 2221 (1996); :mod:`.evaluate` for the whole statement). One idea in
layers that import one way, format ← builder ← evaluator (as pbrt-v4 keeps
``BSSRDFTable``, ``ComputeBeamDiffusionBSSRDF`` and ``TabulatedBSSRDF``
apart; the Monte Carlo that *writes* the files is
:func:`birefjax.montecarlo.build_profile_table`, never imported here):

======================  ========================================================
module                  holds (imports only the modules above it)
======================  ========================================================
:mod:`.format`          :class:`ProfileTable`, the ``.npz`` file (numpy)
:mod:`.grid`            :class:`TableGrid`, :func:`load_grid`, range checks, the
                        cell weights between grid tables (JAX and numpy twin)
:mod:`.bins`            exact bin sums of one table (aᵏ moments, radius nodes)
:mod:`.single_part`     the exact single-scattering part (k = 1)
:mod:`.exact`           the exact evaluator (reference)
:mod:`.cubic`           Catmull–Rom kernels on uniform nodes (generic)
:mod:`.interp`          the precomputed (ln ρ̃, ln σa/σs) grids and their lookup
:mod:`.evaluate`        :func:`tabulated_profile`, :func:`tabulated_total`
:mod:`.radial`          the 1-D per-material table of the renderer's pair loops
:mod:`.noise`           the tables' own Monte Carlo noise
:mod:`.inverse`         albedo′ from R_d
:mod:`.slab_pair`       finite thickness: :func:`slab_table_pair` (front R, back T),
                        the walls' pair kernel :func:`slab_table_pair_kernel`
======================  ========================================================

This ``__init__`` re-exports the public names and registers the profile
``"mc_table"`` (multiple part; :func:`mc_table_profile`,
:func:`mc_table_total`, :func:`mc_table_pair_kernel`,
:func:`mc_table_radial_kernel`) with :func:`birefjax.scatter.register_profile`,
and the slab pair ``"mc_table"`` (:func:`mc_slab_pair`,
:func:`slab_table_pair_kernel`) with :func:`birefjax.scatter.register_slab_profile`.
Measurements: ``papers/profile-tables.md``.
"""

from ..profiles import register_profile
from ..slab import register_slab_profile
from .evaluate import mc_table_profile as mc_table_profile
from .evaluate import mc_table_total as mc_table_total
from .evaluate import tabulated_profile as tabulated_profile
from .evaluate import tabulated_total as tabulated_total
from .exact import tabulated_profile_exact as tabulated_profile_exact
from .exact import tabulated_total_exact as tabulated_total_exact
from .format import FORMAT as FORMAT
from .format import SLAB_FORMAT as SLAB_FORMAT
from .format import ObliqueTable as ObliqueTable
from .format import ProfileTable as ProfileTable
from .format import SlabTable as SlabTable
from .format import table_filename as table_filename
from .grid import PARTS as PARTS
from .grid import TableGrid as TableGrid
from .grid import check_table_range as check_table_range
from .grid import load_grid as load_grid
from .grid import table_dir as table_dir
from .inverse import ALBEDO_PRIME_MAX as ALBEDO_PRIME_MAX
from .inverse import albedo_from_total_tabulated as albedo_from_total_tabulated
from .inverse import (
                 coefficients_from_total_tabulated as coefficients_from_total_tabulated,
)
from .noise import tabulated_profile_noise as tabulated_profile_noise
from .radial import N_NODES as N_NODES
from .radial import RadialAtEta as RadialAtEta
from .radial import RadialTable as RadialTable
from .radial import lattice_eta as lattice_eta
from .radial import mc_table_pair_kernel as mc_table_pair_kernel
from .radial import mc_table_radial_kernel as mc_table_radial_kernel
from .radial import radial_at_eta as radial_at_eta
from .radial import radial_eta_kernel as radial_eta_kernel
from .radial import radial_pair_kernel as radial_pair_kernel
from .radial import radial_sample_args as radial_sample_args
from .radial import radial_table as radial_table
from .radial import tabulated_radial as tabulated_radial
from .single_part import SingleKernelGrid as SingleKernelGrid
from .single_part import critical_cosine as critical_cosine
from .single_part import critical_path as critical_path
from .single_part import kernel_at as kernel_at
from .single_part import kernel_grid as kernel_grid
from .single_part import log_single_kernel as log_single_kernel
from .single_part import log_single_total as log_single_total
from .single_part import single_kernel_values as single_kernel_values
from .single_part import single_total as single_total
from .slab_pair import SlabGrid as SlabGrid
from .slab_pair import check_slab_range as check_slab_range
from .slab_pair import load_slab_grid as load_slab_grid
from .slab_pair import mc_slab_pair as mc_slab_pair
from .slab_pair import slab_ballistic as slab_ballistic
from .slab_pair import slab_table_dir as slab_table_dir
from .slab_pair import slab_table_eta_rows as slab_table_eta_rows
from .slab_pair import slab_table_pair as slab_table_pair
from .slab_pair import slab_table_pair_at as slab_table_pair_at
from .slab_pair import slab_table_pair_kernel as slab_table_pair_kernel
from .slab_pair import slab_table_pair_part as slab_table_pair_part
from .slab_pair import slab_table_totals as slab_table_totals

register_profile("mc_table", mc_table_profile, total=mc_table_total, static_knobs=("folder",),
                 pair_kernel=mc_table_pair_kernel, radial_kernel=mc_table_radial_kernel)
# the slab tables as the walls' slab pair (render thickness = "local", slab_profile = "mc_table")
register_slab_profile("mc_table", mc_slab_pair, pair_kernel=slab_table_pair_kernel, eta_rows=slab_table_eta_rows)
