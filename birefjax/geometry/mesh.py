"""Triangle meshes: the container, procedural solids, loading and validation.

A :class:`Mesh` is a closed, outward-wound triangle surface in millimetres.
Everything here runs in NumPy (float64) once, before any jitted code: the
BVH (:mod:`birefjax.geometry.bvh`) and the sample sets
(:mod:`birefjax.geometry.samples`) convert to the working dtype.

Procedural solids (all closed and watertight by construction: one vertex per
position, every undirected edge shared by exactly two faces, counter-clockwise
winding seen from outside, so ``cross(v1 - v0, v2 - v0)`` points outwards):

- :func:`cup_mesh`: a solid of revolution (outer wall, rim, inner wall, inner
  and outer base), the seed paper's cup.
- :func:`sphere_mesh`: an icosphere.
- :func:`box_mesh` / :func:`slab_mesh`: a (subdivided) rectangular box.

:func:`load_mesh` reads OBJ/PLY/STL/OFF through trimesh (imported lazily) and
:func:`validate_mesh` checks that a mesh is a closed solid, raising
:class:`birefjax.errors.InputError` naming the file and the defect.
"""

import dataclasses
import math
from pathlib import Path

import equinox as eqx
import numpy as np

from ..errors import InputError

__all__ = [
    "Mesh",
    "cup_mesh",
    "cup_mesh_for_faces",
    "sphere_mesh",
    "box_mesh",
    "slab_mesh",
    "load_mesh",
    "validate_mesh",
    "weld_vertices",
]


class Mesh(eqx.Module):
    """A triangle mesh (NumPy arrays; mm).

    **Attributes:**

    - ``vertices``: ``(V, 3)`` float64 positions, mm.
    - ``faces``: ``(F, 3)`` int32 vertex indices, counter-clockwise seen from
      outside (outward geometric normal ``cross(v1 - v0, v2 - v0)``).
    - ``vertex_normals``: ``(V, 3)`` unit shading normals (area-weighted
      average of the adjacent face normals unless given).

    Crease-preserving per-corner shading normals (used by the BVH) come from
    :meth:`corner_normals`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray

    def __init__(self, vertices, faces, vertex_normals=None):
        self.vertices = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
        self.faces = np.ascontiguousarray(np.asarray(faces, dtype=np.int32))
        if vertex_normals is None:
            vertex_normals = _area_weighted_vertex_normals(self.vertices, self.faces)
        self.vertex_normals = np.ascontiguousarray(
            np.asarray(vertex_normals, dtype=np.float64)
        )

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def triangles(self) -> np.ndarray:
        """``(F, 3, 3)`` corner positions, mm."""
        return self.vertices[self.faces]

    def face_cross(self) -> np.ndarray:
        """``(F, 3)`` ``cross(v1 - v0, v2 - v0)`` (twice the area times the normal)."""
        t = self.triangles()
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    def face_areas(self) -> np.ndarray:
        """``(F,)`` triangle areas, mm²."""
        return 0.5 * np.linalg.norm(self.face_cross(), axis=-1)

    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit outward geometric normals (zero for degenerate faces)."""
        c = self.face_cross()
        n = np.linalg.norm(c, axis=-1, keepdims=True)
        return np.divide(c, n, out=np.zeros_like(c), where=n > 0)

    @property
    def area(self) -> float:
        """Total surface area, mm²."""
        return float(self.face_areas().sum())

    @property
    def volume(self) -> float:
        """Signed enclosed volume, mm³ (divergence theorem; > 0 when outward-wound)."""
        t = self.triangles()
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 3)`` axis-aligned bounding box (min, max), mm."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    def corner_normals(self, crease_angle: float = math.radians(40.0)) -> np.ndarray:
        """``(F, 3, 3)`` shading normal at each face corner.

        The normal at corner (f, v) is the area-weighted mean of the normals of
        the faces around vertex v whose normal is within ``crease_angle``
        (radians) of face f's normal: smooth across gentle curvature, sharp at
        creases (the cup's rim and base edges) without splitting vertices.
        """
        F = self.n_faces
        fn = self.face_normals()
        fa = self.face_areas()
        corner_v = self.faces.reshape(-1)  # corner c = 3 f + k
        corner_f = np.repeat(np.arange(F), 3)
        order = np.argsort(corner_v, kind="stable")
        sv = corner_v[order]
        starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
        sizes = np.diff(np.r_[starts, sv.size])
        # For each sorted corner i (group g of size k), pair with all k corners of g.
        group_of = np.repeat(np.arange(starts.size), sizes)
        k_of = sizes[group_of]
        a = np.repeat(np.arange(sv.size), k_of)
        offs = np.arange(a.size) - np.repeat(np.cumsum(k_of) - k_of, k_of)
        b = starts[group_of[a]] + offs
        fa_ = corner_f[order[a]]
        fb_ = corner_f[order[b]]
        keep = np.einsum("ij,ij->i", fn[fa_], fn[fb_]) >= math.cos(crease_angle)
        acc = np.zeros((sv.size, 3))
        np.add.at(acc, a[keep], fn[fb_[keep]] * fa[fb_[keep], None])
        out = np.zeros((F * 3, 3))
        out[order] = acc
        n = np.linalg.norm(out, axis=-1, keepdims=True)
        fallback = np.repeat(fn, 3, axis=0)
        out = np.where(n > 0, out / np.where(n > 0, n, 1.0), fallback)
        return out.reshape(F, 3, 3)

    def replace(self, **kw) -> "Mesh":
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields.update(kw)
        return Mesh(**fields)


def _area_weighted_vertex_normals(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    acc = np.zeros_like(v)
    if f.size == 0 or not np.all(np.isfinite(v)):
        return acc
    f = np.clip(f, 0, max(len(v) - 1, 0))
    t = v[f]
    c = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])  # |c| = 2 area: area weighting
    for k in range(3):
        np.add.at(acc, f[:, k], c)
    n = np.linalg.norm(acc, axis=-1, keepdims=True)
    return np.divide(acc, n, out=np.zeros_like(acc), where=n > 0)


# --------------------------------------------------------------------------
# Solids of revolution
# --------------------------------------------------------------------------


def _revolve(profile, n_segments):
    """Revolve a closed (r, z) profile about the z axis into a watertight mesh.

    ``profile`` is ``(M, 2)`` from the bottom pole (r = 0) to the top pole
    (r = 0), walked so that the solid lies to the right of the direction of
    travel in the (r, z) half plane (i.e. the outline runs counter-clockwise
    around the material when viewed with r to the right and z up: out along
    the bottom, up the outside, back in over the top). Interior points
    (r > 0) become rings of ``n_segments`` vertices; the two end points are
    single pole vertices joined by triangle fans.
    """
    profile = np.asarray(profile, dtype=np.float64)
    assert profile[0, 0] == 0 and profile[-1, 0] == 0 and np.all(profile[1:-1, 0] > 0)
    n = int(n_segments)
    phi = 2 * np.pi * np.arange(n) / n
    c, s = np.cos(phi), np.sin(phi)
    rings = profile[1:-1]
    R = rings.shape[0]
    ring_v = np.stack(
        [rings[:, :1] * c[None], rings[:, :1] * s[None], np.broadcast_to(rings[:, 1:], (R, n))],
        axis=-1,
    ).reshape(-1, 3)
    bottom = np.array([[0.0, 0.0, profile[0, 1]]])
    top = np.array([[0.0, 0.0, profile[-1, 1]]])
    vertices = np.concatenate([bottom, ring_v, top])
    ib, it = 0, 1 + R * n

    def vid(ring, k):
        return 1 + ring * n + (k % n)

    k = np.arange(n)
    faces = []
    # Bottom fan: the profile leaves the bottom pole outwards; with phi
    # increasing counter-clockwise about +z the outward (downward) normal of
    # (pole, ring[k+1], ring[k]) points along -z.
    faces.append(np.stack([np.full(n, ib), vid(0, k + 1), vid(0, k)], -1))
    for r in range(R - 1):
        a, b = vid(r, k), vid(r, k + 1)
        c2, d = vid(r + 1, k), vid(r + 1, k + 1)
        faces.append(np.stack([a, b, d], -1))
        faces.append(np.stack([a, d, c2], -1))
    faces.append(np.stack([np.full(n, it), vid(R - 1, k), vid(R - 1, k + 1)], -1))
    faces = np.concatenate(faces).astype(np.int32)
    return vertices, faces


def _subdivide_polyline(points, n_per_segment):
    """Insert ``n_per_segment[i] - 1`` evenly spaced points into segment i."""
    out = [np.asarray(points[0], dtype=np.float64)]
    for i in range(len(points) - 1):
        p, q = np.asarray(points[i], float), np.asarray(points[i + 1], float)
        m = max(int(n_per_segment[i]), 1)
        for j in range(1, m + 1):
            out.append(p + (q - p) * (j / m))
    return np.stack(out)


def _cup_profile(height, radius, wall, base, n_rings):
    if not (radius > wall > 0 and height > base > 0):
        raise ValueError("cup_mesh needs radius > wall > 0 and height > base > 0")
    r_in = radius - wall
    nr = max(int(n_rings), 1)
    dz = (height - base) / nr  # ring spacing on the walls
    n_base = max(1, round(radius / dz / 2))
    n_floor = max(1, round(r_in / dz / 2))
    n_rim = max(1, round(wall / dz))
    n_foot = max(1, round(base / dz))
    outline = [
        (0.0, 0.0),
        (radius, 0.0),
        (radius, base),
        (radius, height),
        (r_in, height),
        (r_in, base),
        (0.0, base),
    ]
    return _subdivide_polyline(outline, [n_base, n_foot, nr, n_rim, nr, n_floor])


def cup_mesh(
    height: float = 60.0,
    radius: float = 30.0,
    wall: float = 3.0,
    base: float = 4.0,
    n_segments: int = 96,
    n_rings: int = 16,
    center=(0.0, 0.0, 0.0),
) -> Mesh:
    """A closed cup: a solid of revolution about +z, standing on z = 0.

    **Arguments** (mm): ``height`` overall height; ``radius`` outer radius;
    ``wall`` wall thickness (inner radius ``radius - wall``); ``base`` base
    thickness (inner floor at z = ``base``); ``n_segments`` facets around the
    axis; ``n_rings`` subdivisions of each wall along z (the base, rim and
    floor get rings of about the same spacing, at least one). ``center``
    shifts the foot's centre.

    The outline (bottom centre → outer foot → outer rim → inner rim → inner
    floor edge → floor centre) gives an outer wall, a flat rim, an inner wall,
    a flat inner floor and a flat outer base; the flat parts are exact planes
    and the wall vertices lie on the cylinders r = radius and r = radius − wall.
    Triangles: ``2 n_segments R`` for R rings in the profile.
    """
    profile = _cup_profile(height, radius, wall, base, n_rings)
    v, f = _revolve(profile, n_segments)
    v = v + np.asarray(center, dtype=np.float64)
    return Mesh(v, f)


def cup_mesh_for_faces(target_faces: int, *, segments_per_ring: float = 4.0, **kw) -> Mesh:
    """A :func:`cup_mesh` with close to ``target_faces`` triangles (benchmarks):
    ``n_segments ≈ segments_per_ring × n_rings``, ``n_rings`` searched."""
    dims = {k: kw.pop(k) for k in ("height", "radius", "wall", "base") if k in kw}
    best = None
    for nr in range(1, 1000):
        n_seg = max(8, round(segments_per_ring * nr))
        args = dict(height=60.0, radius=30.0, wall=3.0, base=4.0) | dims
        rings = _cup_profile(n_rings=nr, **args).shape[0] - 2
        faces = 2 * n_seg * rings
        if best is None or abs(faces - target_faces) < abs(best[0] - target_faces):
            best = (faces, nr, n_seg)
        if faces > 2 * target_faces:
            break
    return cup_mesh(n_segments=best[2], n_rings=best[1], **dims, **kw)


# --------------------------------------------------------------------------
# Sphere, box, slab
# --------------------------------------------------------------------------


def sphere_mesh(radius: float = 1.0, subdivisions: int = 3, center=(0.0, 0.0, 0.0)) -> Mesh:
    """An icosphere of ``20 * 4**subdivisions`` triangles with vertices on the
    sphere of ``radius`` (mm) and analytic vertex normals."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = np.array(
        [
            [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
            [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
            [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ],
        dtype=np.int64,
    )  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(int(subdivisions)):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        mid = v[uniq[:, 0]] + v[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        base = v.shape[0]
        F = f.shape[0]
        m01, m12, m20 = (base + inv[:F], base + inv[F : 2 * F], base + inv[2 * F :])
        v = np.concatenate([v, mid])
        f = np.concatenate(
            [
                np.stack([f[:, 0], m01, m20], 1),
                np.stack([f[:, 1], m12, m01], 1),
                np.stack([f[:, 2], m20, m12], 1),
                np.stack([m01, m12, m20], 1),
            ]
        )
    normals = v.copy()
    return Mesh(v * radius + np.asarray(center, dtype=np.float64), f, normals)


def box_mesh(size=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0), subdivisions=(1, 1, 1)) -> Mesh:
    """A closed axis-aligned box of edge lengths ``size`` (mm) about ``center``,
    each face split into a grid (``subdivisions`` cells along x, y, z) that
    matches along the shared edges, so the mesh stays watertight."""
    size = np.asarray(size, dtype=np.float64)
    center = np.asarray(center, dtype=np.float64)
    axes = [np.linspace(-size[i] / 2, size[i] / 2, int(subdivisions[i]) + 1) for i in range(3)]
    verts, faces = [], []
    offset = 0
    for ax in range(3):
        u, w = (ax + 1) % 3, (ax + 2) % 3
        for side in (0, 1):
            cu, cw = np.meshgrid(axes[u], axes[w], indexing="ij")
            p = np.zeros(cu.shape + (3,))
            p[..., u], p[..., w] = cu, cw
            p[..., ax] = axes[ax][-1] if side else axes[ax][0]
            nu, nw = cu.shape
            idx = np.arange(nu * nw).reshape(nu, nw) + offset
            a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
            c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
            # (u, w, ax) is right-handed: a→b→c is counter-clockwise about +ax.
            q = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
            if not side:
                q = q[:, ::-1]
            verts.append(p.reshape(-1, 3))
            faces.append(q)
            offset += nu * nw
    v, f = weld_vertices(np.concatenate(verts), np.concatenate(faces))
    return Mesh(v + center, f)


def slab_mesh(width: float = 20.0, depth: float = 20.0, thickness: float = 5.0, n_xy: int = 1) -> Mesh:
    """A closed slab: ``x, y ∈ [-width/2, width/2] × [-depth/2, depth/2]``,
    ``z ∈ [-thickness, 0]`` (top face at z = 0, outward normal +z); top and
    bottom faces split into ``n_xy × n_xy`` cells."""
    n = max(int(n_xy), 1)
    return box_mesh(
        (width, depth, thickness), center=(0.0, 0.0, -thickness / 2), subdivisions=(n, n, 1)
    )


def weld_vertices(vertices, faces):
    """Merge vertices with bit-identical positions (no tolerance); returns
    ``(vertices, faces)`` with faces re-indexed. File formats that store one
    vertex per (position, normal, uv) triple become index-watertight."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.size == 0:
        return v, f
    uniq, first, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
    # Keep the first-appearance order so a clean file keeps its indices.
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return uniq[order], rank[inv.reshape(-1)][f].astype(np.int32)


# --------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------


def load_mesh(path, *, validate: bool = True, weld: bool = True) -> Mesh:
    """Read a triangle mesh (OBJ, PLY, STL, OFF, ...) through trimesh.

    ``trimesh.load(path, force="mesh", process=False)`` keeps the file's
    vertex order (no tolerance merging, no face removal), so defects stay
    visible to :func:`validate_mesh`. With ``weld`` bit-identical positions
    are merged first (OBJ files with per-corner normals or uv split vertices).
    Raises :class:`InputError` naming the file for a missing or unreadable
    file, and (with ``validate``) for any defect that :func:`validate_mesh`
    finds.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("mesh file not found", path=p)
    try:
        import trimesh

        tm = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(f"cannot read mesh ({type(exc).__name__}: {exc})".splitlines()[0], path=p) from exc
    vertices = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise InputError("mesh has no triangle faces", path=p)
    if weld and np.all(np.isfinite(vertices)):
        vertices, faces = weld_vertices(vertices, faces)
    mesh = Mesh(vertices, faces)
    if validate:
        validate_mesh(mesh, path=p)
    return mesh


def _edge_example(edges, mask, limit=1):
    idx = np.flatnonzero(mask)[:limit]
    return ", ".join(f"({int(a) + 1}, {int(b) + 1})" for a, b in edges[idx]) + ", counting from 1"


def validate_mesh(mesh: Mesh, path=None, *, rel_area_tol: float = 1e-12) -> Mesh:
    """Check that ``mesh`` is a closed, consistently outward-wound solid.

    Checks in order, raising :class:`InputError` (``path`` named) at the
    first failure: no vertices/faces; non-finite vertices; face indices out
    of range; degenerate faces (a repeated index, or area below
    ``rel_area_tol`` × bbox diagonal²); duplicate faces (same vertex set);
    open boundary (an undirected edge used by one face); non-manifold edges
    (more than two faces); inconsistent winding (a directed edge used twice,
    i.e. neighbours disagree on orientation); inward normals (negative
    signed volume). Returns the mesh unchanged when it passes.
    """
    v, f = mesh.vertices, mesh.faces
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise InputError("mesh has no vertices", path=path)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise InputError("mesh has no triangle faces", path=path)
    bad_v = ~np.all(np.isfinite(v), axis=1)
    if bad_v.any():
        i = int(np.flatnonzero(bad_v)[0])
        raise InputError(f"{int(bad_v.sum())} vertices are NaN or infinite (e.g. vertex {i + 1}, counting from 1)", path=path)
    if f.min() < 0 or f.max() >= v.shape[0]:
        j = int(np.flatnonzero(np.any((f < 0) | (f >= v.shape[0]), axis=1))[0])
        k = int(f[j][(f[j] < 0) | (f[j] >= v.shape[0])][0])
        raise InputError(f"face index out of range: face {j + 1} refers to vertex {k + 1} but the mesh has "
                         f"{v.shape[0]} vertices (faces and vertices counted from 1, in the file's order)", path=path)
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    diag2 = float(np.sum((v.max(0) - v.min(0)) ** 2))
    area = mesh.face_areas()
    degenerate = rep | (area <= rel_area_tol * diag2)
    if degenerate.any():
        i = int(np.flatnonzero(degenerate)[0])
        raise InputError(
            f"{int(degenerate.sum())} degenerate faces (zero area or repeated vertex; e.g. face {i + 1}, counting from 1)",
            path=path,
        )
    sorted_f = np.sort(f, axis=1)
    _, first, counts = np.unique(sorted_f, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        n_dup = int((counts[counts > 1] - 1).sum())
        raise InputError(f"{n_dup} duplicate faces (same three vertices)", path=path)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    ue, ucount = np.unique(undirected, axis=0, return_counts=True)
    if (ucount == 1).any():
        raise InputError(
            f"open boundary: {int((ucount == 1).sum())} edges belong to one face only "
            f"(e.g. vertices {_edge_example(ue, ucount == 1)}); the mesh must be a closed solid",
            path=path,
        )
    if (ucount > 2).any():
        raise InputError(
            f"non-manifold: {int((ucount > 2).sum())} edges shared by more than two faces "
            f"(e.g. vertices {_edge_example(ue, ucount > 2)})",
            path=path,
        )
    de, dcount = np.unique(directed, axis=0, return_counts=True)
    if (dcount > 1).any():
        raise InputError(
            f"inconsistent winding: {int((dcount > 1).sum())} edges are traversed in the same "
            f"direction by both neighbouring faces (e.g. vertices {_edge_example(de, dcount > 1)})",
            path=path,
        )
    vol = mesh.volume
    if not vol > 0:
        raise InputError(
            f"normals point inward (signed volume {vol:.6g} mm^3 <= 0); reverse the face winding",
            path=path,
        )
    return mesh
