"""Monte Carlo ground truth: photon-packet random walk in a slab or a mesh.

Public entries: :func:`simulate_slab` → :class:`SlabResult`;
:func:`simulate_mesh` (a closed triangle mesh; source :class:`PencilBeam` or
:class:`birefjax.geometry.DirectionalLight`) → :class:`MeshResult`;
:func:`check_mesh_source` (the same source checks in NumPy, for a preflight);
:func:`record_mesh_walk` → (:class:`MeshResult`, :class:`WalkRecord`) and
:func:`replay_face_exitance` / :class:`ReplayImageModel` (the walk
re-weighted to new σa, σs: perturbation Monte Carlo, ``papers/replay.md``);
:func:`build_profile_table` → :class:`ProfileTable` (the tabulated baseline
run behind :func:`birefjax.scatter.tabulated_profile`) and
:func:`save_profile_table`. Notes, model choices and validation:
``papers/montecarlo.md``, ``papers/mesh-monte-carlo.md``,
``papers/profile-tables.md``.
"""

from ..scatter.tables import ProfileTable as ProfileTable
from .checks import check_mesh_source as check_mesh_source
from .mesh import MeshResult as MeshResult
from .mesh import PencilBeam as PencilBeam
from .mesh import simulate_mesh as simulate_mesh
from .record import WalkRecord as WalkRecord
from .replay import ReplayGroupModel as ReplayGroupModel
from .replay import ReplayImageModel as ReplayImageModel
from .replay import record_mesh_walk as record_mesh_walk
from .replay import replay_face_exitance as replay_face_exitance
from .slab import SlabResult as SlabResult
from .slab import simulate_slab as simulate_slab
from .tables import build_oblique_table as build_oblique_table
from .tables import build_profile_table as build_profile_table
from .tables import build_slab_node as build_slab_node
from .tables import default_k_edges as default_k_edges
from .tables import default_k_max as default_k_max
from .tables import default_rho_edges as default_rho_edges
from .tables import oblique_k_edges as oblique_k_edges
from .tables import save_oblique_table as save_oblique_table
from .tables import save_profile_table as save_profile_table
from .tables import save_slab_table as save_slab_table

__all__ = [
    "MeshResult", "PencilBeam", "ProfileTable", "ReplayGroupModel", "ReplayImageModel", "SlabResult", "WalkRecord", "build_oblique_table",
    "build_profile_table", "build_slab_node", "oblique_k_edges", "save_oblique_table",
    "check_mesh_source", "default_k_edges", "default_k_max", "default_rho_edges", "record_mesh_walk", "replay_face_exitance",
    "save_profile_table", "save_slab_table", "simulate_mesh", "simulate_slab",
]
