"""Monte Carlo ground truth inside a closed triangle mesh: :func:`simulate_mesh`.

The slab walk (:func:`birefjax.montecarlo.simulate_slab`) with another
boundary kind: the medium fills a closed, outward-wound triangle mesh whose
BVH (:mod:`birefjax.geometry`) the photons are cast against. Transport,
roulette, tallies, lane refilling and streaming are the slab's
(:mod:`birefjax.montecarlo._kernel`, :func:`birefjax.montecarlo.slab.run_streams`);
the boundary is :mod:`birefjax.montecarlo._mesh_boundary`. Notes and
validation: ``papers/mesh-monte-carlo.md``.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import default_float
from ..errors import InputError
from ..geometry import (
    DirectionalLight,
    Mesh,
    build_bvh,
    intersect,
    lane_bvh,
    load_mesh,
    validate_mesh,
)
from ..geometry.grid import triangle_grid
from ..medium import Medium
from . import _kernel as K
from ._direct_only import DirectOnlyBoundary
from ._mesh_boundary import DIRECTIONAL, OFFSET_ULPS, PENCIL, MeshBoundary, MeshParams
from .slab import _grey, _mean_and_stderr, merge_streams, run_streams


class PencilBeam(eqx.Module):
    """A thin beam: the ray ``origin + t·direction`` (mm), which must start
    outside the mesh and hit it. Tallies are per incident photon."""

    origin: np.ndarray
    direction: np.ndarray

    def __init__(self, origin, direction):
        self.origin = np.asarray(origin, np.float64)
        d = np.asarray(direction, np.float64)
        if self.origin.shape != (3,) or d.shape != (3,) or not np.all(np.isfinite(self.origin)):
            raise InputError("source: PencilBeam origin and direction must be finite 3-vectors")
        nd = float(np.linalg.norm(d))
        if not (nd > 0 and np.isfinite(nd)):
            raise InputError("source: PencilBeam direction must be a nonzero 3-vector")
        self.direction = d / nd


class MeshResult(eqx.Module):
    """Tallies of :func:`simulate_mesh` (numpy float64).

    Normalisation (``normalisation``): a :class:`PencilBeam` gives values per
    incident photon (totals dimensionless; densities in mm⁻²); a
    :class:`birefjax.geometry.DirectionalLight` gives values per unit
    irradiance of the light (totals in mm², i.e. power / E⊥; densities
    dimensionless, exitance / E⊥). ``incident``: incident power in those units
    (1 for a pencil beam; the mesh's projected area, estimated, for a
    directional light) with ``incident_stderr``.

    Totals with ``*_stderr`` (one standard deviation of the mean over photons):

    - ``total_reflectance``: diffuse power that leaves the mesh for good
      (entered, then escaped: after any re-entries); specular excluded.
    - ``specular``: power reflected at the surface without ever entering
      (stochastic here: entry is decided per photon, so it has a stderr).
    - ``absorbed``: power absorbed in the medium.
    - ``single_reflectance``: the part of ``total_reflectance`` carried by
      photons that scattered exactly once.
    - ``lost`` (photons still flying at ``max_iterations``), ``leaked``
      (weight found outside the solid by a query: rounding), ``roulette_net``;
      :attr:`energy_balance` = (specular + R + A + lost + leaked −
      roulette_net) / incident = 1 to rounding.

    Surface tallies, of *every outward crossing* of the surface (so light that
    later re-enters elsewhere is counted where it left; for a convex mesh this
    is exactly the escaping light):

    - ``r_edges`` (mm), ``profile_values`` / ``profile_errors``: exitance
      averaged over annuli ``r_edges[i] ≤ |x − x_entry| < r_edges[i+1]`` of the
      Euclidean distance from the photon's first entry point (the beam's entry
      point for a pencil beam), divided by the annulus area π(r₁² − r₀²); on a
      flat face this is the slab's R(r). ``single_profile_*``: single part.
    - ``face_areas`` (F,) mm²; ``face_exitance`` / ``face_exitance_errors``
      (F,): power leaving each face per unit area; ``single_face_exitance*``.

    Standard errors of surface tallies take each crossing as a separate
    sample (exact when a photon crosses once, as in a convex mesh).
    ``entry_point``: the pencil beam's entry point (mm) or None.
    """

    n_photons: int = eqx.field(static=True)
    source: str = eqx.field(static=True)
    normalisation: str = eqx.field(static=True)
    incident: np.ndarray
    incident_stderr: np.ndarray
    total_reflectance: np.ndarray
    total_reflectance_stderr: np.ndarray
    specular: np.ndarray
    specular_stderr: np.ndarray
    absorbed: np.ndarray
    absorbed_stderr: np.ndarray
    single_reflectance: np.ndarray
    single_reflectance_stderr: np.ndarray
    lost: np.ndarray
    leaked: np.ndarray
    roulette_net: np.ndarray
    r_edges: np.ndarray
    profile_values: np.ndarray
    profile_errors: np.ndarray
    single_profile_values: np.ndarray
    single_profile_errors: np.ndarray
    face_areas: np.ndarray
    face_exitance: np.ndarray
    face_exitance_errors: np.ndarray
    single_face_exitance: np.ndarray
    single_face_exitance_errors: np.ndarray
    entry_point: np.ndarray | None
    iterations: int = eqx.field(static=True)

    @property
    def energy_balance(self):
        """(specular + R + A + lost + leaked − roulette_net) / incident (= 1)."""
        total = self.specular + self.total_reflectance + self.absorbed + self.lost + self.leaked - self.roulette_net
        return total / self.incident


def _check_source(source, mesh: Mesh, bvh):
    """Source ray checks → ``(kind, origin, direction, entry_point)``."""
    if isinstance(source, PencilBeam):
        o = jnp.asarray(source.origin, bvh.node_lo.dtype)
        d = jnp.asarray(source.direction, bvh.node_lo.dtype)
        hit = jax.jit(intersect)(bvh, o, d)
        if not bool(hit.hit):
            raise InputError("source: the pencil beam misses the mesh")
        if float(jnp.dot(hit.normal_geometric, d)) >= 0:
            raise InputError("source: the pencil beam starts inside the mesh (it must hit the surface from outside)")
        return PENCIL, source.origin, source.direction, np.asarray(hit.point, np.float64)
    if isinstance(source, DirectionalLight):
        to_light = np.asarray(source.to_light, np.float64)
        if to_light.shape != (3,) or not np.all(np.isfinite(to_light)) or not np.linalg.norm(to_light) > 0:
            raise InputError("source: DirectionalLight.to_light must be a finite nonzero 3-vector")
        return DIRECTIONAL, None, -to_light / np.linalg.norm(to_light), None
    raise InputError(f"source: expected montecarlo.PencilBeam or geometry.DirectionalLight, got {type(source).__name__}")


def convex_planes(mesh: Mesh, max_planes: int):
    """The distinct face planes ``(n, d, faces)`` of a convex mesh (n·x = d,
    outward n; faces: (P, M) face ids per plane, -1 padded), or None when the
    mesh is not convex or has more than ``max_planes`` planes."""
    if max_planes <= 0:
        return None
    fn = mesh.face_normals()
    fd = np.einsum("ij,ij->i", fn, mesh.vertices[mesh.faces[:, 0]])
    tol = 1e-9 * max(float(np.max(np.abs(mesh.vertices))), 1.0)
    planes, members = [], []
    for i in range(mesh.n_faces):
        for j, (n, d) in enumerate(planes):
            if np.max(np.abs(fn[i] - n)) < 1e-9 and abs(fd[i] - d) < tol:
                members[j].append(i)
                break
        else:
            if len(planes) == max_planes:
                return None
            planes.append((fn[i], fd[i]))
            members.append([i])
    pn = np.array([n for n, _ in planes])
    pd = np.array([d for _, d in planes])
    if np.any(mesh.vertices @ pn.T - pd > tol):
        return None
    faces = np.full((len(planes), max(len(m) for m in members)), -1, np.int32)
    for j, m in enumerate(members):
        faces[j, : len(m)] = m
    return pn, pd, faces


# BVH path: cells of the triangle grid hold at most this many triangles (0: no
# grid, every flight on the safe ball and BVH queries); speed only
GRID_MAX_PER_CELL = 8


def _query_lanes(query_lanes, batch):
    q = max(batch // 8, 1) if query_lanes is None else int(query_lanes)
    if q < 1:
        raise ValueError(f"query_lanes must be >= 1, got {query_lanes}")
    return min(q, batch)


def _tangents(d):
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def simulate_mesh(
    key,
    mesh,
    medium: Medium,
    *,
    n_photons,
    source,
    r_edges=None,
    batch=2048,
    chunk_photons=None,
    weight_threshold=1e-4,
    roulette_chance=0.1,
    max_iterations=2_000_000,
    flush_every=None,
    fresnel_method="exact",
    streams=2,
    devices=None,
    progress=None,
    dtype=None,
    leaf_size=4,
    max_planes=32,
    reentry=True,
    query_lanes=None,
    record=False,
    grid_max_per_cell=None,
):
    r"""Photon-packet Monte Carlo inside a closed triangle mesh.

    Transport as in :func:`birefjax.montecarlo.simulate_slab` (Wang, Jacques
    & Zheng, *Comput. Methods Programs Biomed.* 47, 131 (1995), "MCML"): free
    paths $s = -\ln\xi/\sigma_t$ along the current mode's ray, absorption by
    weight $w \leftarrow w\sigma_s/\sigma_t$, Henyey–Greenstein scattering of
    the wave normal, o/e with probability ½ each at a scattering event when
    birefringent, Russian roulette. The boundary is the mesh (closed surface
    between the medium and an isotropic outside of index
    ``medium.n_outside``): at each surface hit the geometric normal of the
    triangle sets the Fresnel split — on entry the unpolarised Fresnel
    reflectance (isotropic) or the exact uniaxial split $(T_o, T_e, R)$
    (:func:`birefjax.optics.fresnel_split`); on exit reflection, refraction
    and TIR (:func:`birefjax.optics.fresnel_exit`, exact o/e solve), all or
    nothing per packet. Light that leaves (and light reflected at entry) is
    traced on outside and re-enters where it hits the mesh again. A
    nearest-surface distance from the BVH gives each photon a safe ball in
    which free flights need no ray cast (the cast is done only when a path
    would leave the ball). Mesh Monte Carlo: Fang, *Biomed. Opt. Express* 1,
    165 (2010) (tetrahedral MMC); Shen & Wang, *Phys. Med. Biol.* 55, 947
    (2010) (TIM-OS).

    **Arguments:**

    - ``key``: JAX PRNG key; same key and settings → same result.
    - ``mesh``: a :class:`birefjax.geometry.Mesh` or a mesh file path; it must
      be closed and outward-wound (:func:`birefjax.geometry.validate_mesh`,
      :class:`birefjax.errors.InputError` otherwise). mm.
    - ``medium``: a grey :class:`birefjax.medium.Medium` (σa, σs in mm⁻¹, g,
      n_o, Δn, optic axis, n_outside); Δn ≠ 0 makes the boundary birefringent.
    - ``n_photons``: photons launched.
    - ``source``: :class:`PencilBeam` (must hit the mesh from outside; tallies
      per incident photon) or :class:`birefjax.geometry.DirectionalLight`
      (uniform over a disk covering the mesh's projection, so uniform over the
      projected area, self-shadowing included; tallies per unit irradiance,
      the light's ``irradiance`` value is not used).
    - ``r_edges``: annuli (mm) of the exitance profile about the entry point;
      default 40 annuli out to 10 transport lengths 1/(σa + σs(1 − g)).
    - ``batch``, ``chunk_photons``, ``streams``, ``devices``, ``progress``,
      ``weight_threshold``, ``roulette_chance``, ``max_iterations``,
      ``fresnel_method``, ``dtype``: as :func:`simulate_slab`.
    - ``flush_every``: transport steps between flushes (a flush resolves
      surface events and BVH queries; lanes waiting for one idle until then);
      default 32 on the plane-set path (as the slab), 8 on the BVH path.
    - ``leaf_size``: BVH leaf size.
    - ``max_planes``: a convex mesh with at most this many distinct face
      planes (a box, a plate) takes the exact plane-set flight (the slab's
      rule with P planes: no BVH query, no safe ball); 0 forces the BVH path.
      Both are exact; they differ in speed only.
    - ``reentry``: False lets light that has touched the mesh once escape
      where it would hit the mesh again (no inter-reflection: the renderer's
      world); the difference to the default is what a renderer without
      inter-reflection misses. A convex mesh is unaffected.
    - ``query_lanes``: BVH path: the lanes that need a BVH query (nearest
      surface, ray casts) at a flush are queued and served by this many
      query slots with lane refilling (default ``batch // 8``). Speed only.
    - ``record``: False (default): no records, the compiled walk is the plain
      one. True or a positive int: also record every outward crossing (the
      events of ``face_exitance``: face, interaction count k, path length L
      inside the medium since launch, booked weight) in a per-chunk buffer of
      that many rows per lane set (True: ``2·chunk_photons + batch``), for
      :mod:`birefjax.montecarlo.replay`. Crossings beyond a buffer are tallied
      but not recorded and counted in ``WalkRecord.overflow`` (a warning
      says so). The tallies do not depend on it (bitwise).
    - ``grid_max_per_cell``: BVH path: free flights fly cell to cell
      through a uniform triangle grid (:func:`birefjax.geometry.grid.triangle_grid`)
      in cells that meet at most this many triangles (an element-wise test
      against the cell's list, no BVH query), the safe ball and BVH queries
      in the other cells; 0 = no grid. Default ``GRID_MAX_PER_CELL`` (8).
      Both are exact; they differ in speed only.

    **Returns:** :class:`MeshResult`; with ``record``: ``(MeshResult,
    WalkRecord)`` (:class:`birefjax.montecarlo.record.WalkRecord`).
    """
    n_photons = int(n_photons)
    if n_photons < 1:
        raise ValueError(f"n_photons must be >= 1, got {n_photons}")
    if not isinstance(mesh, Mesh):
        mesh = load_mesh(mesh)
    validate_mesh(mesh)
    if not isinstance(medium, Medium):
        raise InputError(f"medium: expected a birefjax.medium.Medium, got {type(medium).__name__}")
    sa, ss, g = _grey(medium, "sigma_a", "simulate_mesh"), _grey(medium, "sigma_s", "simulate_mesh"), _grey(medium, "g", "simulate_mesh")
    n_o, dn, n_out = _grey(medium, "n_o", "simulate_mesh"), _grey(medium, "delta_n", "simulate_mesh"), _grey(medium, "n_outside", "simulate_mesh")
    if not (sa >= 0 and ss >= 0 and sa + ss > 0 and abs(g) < 1 and n_o > 0 and n_out > 0 and n_o + dn > 0):
        raise InputError("medium: need sigma_a, sigma_s >= 0 (not both 0), |g| < 1 and positive indices")
    if fresnel_method not in ("exact", "isotropic"):
        raise ValueError(f"fresnel_method must be 'exact' or 'isotropic', got {fresnel_method!r}")
    birefringent = dn != 0.0
    dtype = jnp.dtype(dtype) if dtype is not None else default_float()
    if r_edges is None:
        r_edges = np.linspace(0.0, 10.0 / (sa + ss * (1 - g)), 41)
    r_edges_np = np.asarray(r_edges, np.float64)
    if r_edges_np.ndim != 1 or r_edges_np.size < 2 or np.any(np.diff(r_edges_np) <= 0) or r_edges_np[0] < 0:
        raise ValueError("r_edges must be a 1-D increasing array of >= 2 radii >= 0 (mm)")
    bvh = build_bvh(mesh, leaf_size=leaf_size, dtype=dtype)
    kind, origin, direction, entry = _check_source(source, mesh, bvh)
    lo, hi = mesh.bounds
    scale = float(np.max(np.abs(mesh.vertices)))
    if kind == DIRECTIONAL:
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) * (1 + 1e-3) + 1e-6 * max(scale, 1.0)
        origin = centre - (radius + 1.0) * direction
        disk_area = math.pi * radius**2
    else:
        radius, disk_area = 0.0, 1.0
    tu, tv = _tangents(direction)
    batch = int(min(batch, n_photons))
    chunk_photons = int(chunk_photons or 16 * batch)
    if record is True:
        capacity = 2 * chunk_photons + batch
    elif record is False or record is None:
        capacity = 0
    elif isinstance(record, (int, np.integer)) and int(record) > 0:
        capacity = int(record)
    else:
        raise ValueError(f"record must be a bool or a positive buffer size, got {record!r}")
    F = mesh.n_faces
    planes = convex_planes(mesh, int(max_planes))
    k_grid = GRID_MAX_PER_CELL if grid_max_per_cell is None else int(grid_max_per_cell)
    if k_grid < 0:
        raise ValueError(f"grid_max_per_cell must be >= 0, got {grid_max_per_cell}")
    grid = triangle_grid(mesh, max_per_cell=k_grid, dtype=dtype) if planes is None and k_grid > 0 else None
    static = K.Static(
        batch=batch, n_radial=r_edges_np.size - 1, map_pixels=0, birefringent=birefringent,
        weight_threshold=float(weight_threshold), roulette_chance=float(roulette_chance),
        max_iterations=int(max_iterations), fresnel_method=fresnel_method,
        flush_every=int(flush_every or (32 if planes is not None else 8)),
        boundary=(MeshBoundary if reentry else DirectOnlyBoundary)(
            n_faces=F, source=kind, n_planes=0 if planes is None else len(planes[1]),
            query_lanes=0 if planes is not None else _query_lanes(query_lanes, batch),
            grid=grid is not None,
            record_capacity=capacity,
        ),
    )
    f = lambda x: jnp.asarray(x, dtype)
    mp = MeshParams(
        bvh=bvh, face_normals=f(mesh.face_normals()),
        delta=f(OFFSET_ULPS * float(jnp.finfo(dtype).eps) * max(scale, 1.0)),
        origin=f(origin), direction=f(direction), tangent_u=f(tu), tangent_v=f(tv), disk_radius=f(radius),
        plane_n=None if planes is None else f(planes[0]), plane_d=None if planes is None else f(planes[1]),
        plane_faces=None if planes is None else jnp.asarray(planes[2]),
        lanes=lane_bvh(bvh) if planes is None else None, grid=grid,
    )
    axis = np.asarray(medium.optic_axis, np.float64)
    params = K.Params(
        sigma_a=f(sa), sigma_s=f(ss), g=f(g), eta=f(n_o / n_out), thickness=f(math.inf),
        r_edges=f(r_edges_np), map_half_width=f(0.0),
        launch_k=jnp.zeros((2, 3), dtype), launch_s=jnp.zeros((2, 3), dtype),
        launch_weight=f(1.0), launch_p_e=f(0.0),
        n_o=f(n_o), delta_n=f(dn), n_out=f(n_out), optic_axis=f(axis / np.linalg.norm(axis)),
        boundary=mp,
    )
    outs, _, _ = run_streams(
        static, params, key, n_photons, chunk_photons, dtype, streams, progress, devices, "montecarlo.simulate_mesh"
    )
    lane_sums, bins, lost, iterations = merge_streams(outs, n_photons)
    result = _assemble(static, kind, n_photons, lane_sums, bins, r_edges_np, mesh.face_areas(), disk_area, lost, iterations, entry)
    if not capacity:
        return result
    from .record import mesh_hash, walk_record_from_chunks

    settings = dict(
        batch=batch, chunk_photons=chunk_photons, weight_threshold=float(weight_threshold),
        roulette_chance=float(roulette_chance), fresnel_method=fresnel_method, streams=streams, reentry=bool(reentry),
        dtype=str(jnp.dtype(dtype)), max_planes=int(max_planes), record_capacity=capacity,
        source=kind, direction=np.asarray(direction).tolist(),
        origin=None if kind == DIRECTIONAL else np.asarray(origin).tolist(), mesh_sha256=mesh_hash(mesh),
    )
    chunks = [c for o in outs for c in o[5]]
    rec = walk_record_from_chunks(
        chunks, n_photons=n_photons, scale=disk_area, normalisation=result.normalisation, face_areas=result.face_areas,
        sigma_a=sa, sigma_s=ss, g=g, n_o=n_o, delta_n=dn, n_outside=n_out, optic_axis=axis, settings=settings,
        key=key, n_faces=F,
    )
    return result, rec


def _assemble(static, kind, n, lane_sums, bins, r_edges, face_areas, scale, lost, iterations, entry) -> MeshResult:
    """Per-photon sums → per incident photon (pencil) or per unit irradiance
    (directional: each photon carries ``scale`` = the launch disk's area)."""
    ms = lambda i: tuple(scale * v for v in _mean_and_stderr(lane_sums[i], lane_sums[i + 1], n))
    R, R_e = ms(0)
    S, S_e = ms(2)
    A, A_e = ms(4)
    R1, R1_e = ms(6)
    miss, miss_e = ms(K.N_LANE_SUMS)
    leak, _ = ms(K.N_LANE_SUMS + 2)
    nr, F = static.n_radial, static.boundary.n_faces
    area_r = np.pi * (r_edges[1:] ** 2 - r_edges[:-1] ** 2)

    def resolved(lo, size, area):
        m, e = _mean_and_stderr(bins[lo:lo + size, 0], bins[lo:lo + size, 1], n)
        return scale * m / area, scale * e / area

    prof, prof_e = resolved(0, nr, area_r)
    prof1, prof1_e = resolved(nr, nr, area_r)
    fe, fe_e = resolved(2 * nr, F, face_areas)
    fe1, fe1_e = resolved(2 * nr + F, F, face_areas)
    f64 = np.float64
    return MeshResult(
        n_photons=n, source=kind,
        normalisation="per incident photon" if kind == PENCIL else "per unit irradiance",
        incident=f64(scale - miss), incident_stderr=f64(miss_e),
        total_reflectance=f64(R), total_reflectance_stderr=f64(R_e),
        specular=f64(S), specular_stderr=f64(S_e), absorbed=f64(A), absorbed_stderr=f64(A_e),
        single_reflectance=f64(R1), single_reflectance_stderr=f64(R1_e),
        lost=f64(scale * lost), leaked=f64(leak), roulette_net=f64(scale * lane_sums[10] / n),
        r_edges=r_edges, profile_values=prof, profile_errors=prof_e,
        single_profile_values=prof1, single_profile_errors=prof1_e,
        face_areas=np.asarray(face_areas, np.float64),
        face_exitance=fe, face_exitance_errors=fe_e,
        single_face_exitance=fe1, single_face_exitance_errors=fe1_e,
        entry_point=entry, iterations=int(iterations),
    )
