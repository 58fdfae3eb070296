"""Geometry: meshes, BVH ray casting, mesh sample sets and their irradiance.

All lengths in mm. Meshes and the BVH build run in NumPy once; ray casting,
sampling and irradiance are jitted JAX functions of one ray / one sample
(callers vmap) or of a whole sample set.
"""

from .bvh import BVH as BVH
from .bvh import build_bvh as build_bvh
from .bvh import traverse_many as traverse_many
from .faces import triangle_geometry as triangle_geometry
from .irradiance import DirectionalLight as DirectionalLight
from .irradiance import Incidence as Incidence
from .irradiance import PointLight as PointLight
from .irradiance import incidence_at_samples as incidence_at_samples
from .irradiance import irradiance_at_point as irradiance_at_point
from .irradiance import irradiance_at_samples as irradiance_at_samples
from .lanes import LaneBVH as LaneBVH
from .lanes import closest_hit_lanes as closest_hit_lanes
from .lanes import lane_bvh as lane_bvh
from .lanes import nearest_distance_lanes as nearest_distance_lanes
from .mesh import Mesh as Mesh
from .mesh import box_mesh as box_mesh
from .mesh import cup_mesh as cup_mesh
from .mesh import cup_mesh_for_faces as cup_mesh_for_faces
from .mesh import load_mesh as load_mesh
from .mesh import slab_mesh as slab_mesh
from .mesh import sphere_mesh as sphere_mesh
from .mesh import validate_mesh as validate_mesh
from .mesh import weld_vertices as weld_vertices
from .nearest import nearest_surface_distance as nearest_surface_distance
from .raycast import Hit as Hit
from .raycast import closest_face as closest_face
from .raycast import distance_to_surface as distance_to_surface
from .raycast import hit_on_face as hit_on_face
from .raycast import intersect as intersect
from .raycast import intersect_many as intersect_many
from .raycast import occluded as occluded
from .raycast import occluded_many as occluded_many
from .raycast import offset_origin as offset_origin
from .samples import MeshSamples as MeshSamples
from .samples import centroid_samples as centroid_samples
from .samples import load_samples as load_samples
from .samples import n_samples_for_spacing as n_samples_for_spacing
from .samples import sample_mesh as sample_mesh
from .samples import sample_mesh_spacing as sample_mesh_spacing
from .samples import save_samples as save_samples
from .thickness import local_thickness as local_thickness
