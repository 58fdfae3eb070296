"""The closed-triangle-mesh boundary kind of the photon walk (internal).

:func:`birefjax.montecarlo.simulate_mesh` is the public entry. This module
plugs into the shared transport kernel (:mod:`birefjax.montecarlo._kernel`:
scattering, absorption, roulette, tallies, lane refilling) through the hooks
of a boundary kind, ``Static.boundary``:

- **flight** (every step, element-wise, no ray cast): right after a BVH
  query a lane knows the free path ``path`` drawn there and the distance
  ``ray_t`` to the surface along its ray if that is shorter (the query cast
  the segment ``[0, path]``); otherwise it has a *safe ball* (centre, radius)
  that no triangle enters (nearest-surface distance,
  :func:`birefjax.geometry.nearest_distance_lanes`). A free path shorter
  than the bound is flown and the photon interacts; with ``ray_t`` known the
  photon moves to the hit and parks (AT_FACE) or flies ``path``; otherwise
  it moves to the ball's rim and parks for a query (NEED_QUERY). Moving to
  the rim without interacting and drawing a fresh free path later is exact:
  the exponential free path is memoryless. (Fang, "Mesh-based Monte Carlo
  method using fast ray-tracing in Plücker coordinates", Biomed. Opt.
  Express 1, 165 (2010) steps element to element; here the BVH of
  :mod:`birefjax.geometry` replaces the tetrahedra.)
- **resolve** (flush, before the tallies): a parked AT_FACE photon meets
  the face with its *geometric* normal, :func:`birefjax.montecarlo._kernel.face_event`
  (the slab's rule: Fresnel reflection / refraction / TIR, exact o/e solve
  when birefringent). Reflected → NEED_QUERY; transmitted → OUTSIDE along the
  refracted direction, and the crossing is tallied on its face.
- **launch** (flush, after the tallies): new photons start OUTSIDE, on the
  source's ray; then all OUTSIDE photons (new ones, ones
  that just left, and external reflections) are cast against the mesh from
  outside: a miss escapes (LEFT_TOP if the photon had entered: diffuse;
  LEFT_BOTTOM if not: specular; MISSED if it never touched the mesh); a hit
  is an entry, split by Fresnel (isotropic) or by the exact uniaxial split
  ``(T_o, T_e, R)`` of :func:`birefjax.optics.fresnel_split`: the photon
  enters as o or e or is reflected outside and traced on. So light leaving
  one wall that hits another re-enters there. Then NEED_QUERY lanes get their
  nearest-surface distance, their next free path and, if that path leaves
  the ball, the cast of that segment.

The BVH queries run on the lanes that need them only, queued and served by
``query_lanes`` slots with lane refilling, with the structure-of-arrays
loops of :mod:`birefjax.geometry.lanes`.

A query whose segment meets a face from outside (the photon is outside the
solid: only by rounding) books the weight as LEAKED (reported, counted in
the energy balance). A photon outside the solid whose segments never meet
the surface is not detected (it would be absorbed in the walk); no test
case has shown one (``leaked`` = 0 throughout).
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..geometry import LaneBVH, closest_hit_lanes, nearest_distance_lanes
from ..geometry.bvh import BVH
from ..geometry.grid import TriangleGrid, cell_flight, cell_index, in_grid
from ..optics import (
    fresnel_dielectric,
    fresnel_split,
    refract_extraordinary,
    refract_ordinary,
)
from . import _kernel as K

PENCIL, DIRECTIONAL = "pencil", "directional"
SAFE_SHRINK = 1e-3  # the safe radius is shrunk by this fraction …
OFFSET_ULPS = 64.0  # … and by this many ulps of the scene scale (as the offsets)
BALL_SKIP = 3  # queries without a nearest-surface query after a ball < 1 mean free path


class MeshParams(NamedTuple):
    """Traced arrays of the mesh boundary (``Params.boundary``)."""

    bvh: BVH
    face_normals: jnp.ndarray  # (F, 3) outward unit normals
    delta: jnp.ndarray  # () offset off a face, mm
    # pencil: origin and direction; directional: disk centre (outside the
    # mesh's bounding sphere, towards the light), travel direction, the disk's
    # two unit tangents and its radius
    origin: jnp.ndarray  # (3,)
    direction: jnp.ndarray  # (3,)
    tangent_u: jnp.ndarray  # (3,)
    tangent_v: jnp.ndarray  # (3,)
    disk_radius: jnp.ndarray  # ()
    # convex meshes with few distinct face planes (MeshBoundary.n_planes > 0):
    # the planes n·x = d (outward n) and each plane's faces (-1 padded)
    plane_n: jnp.ndarray | None = None  # (P, 3)
    plane_d: jnp.ndarray | None = None  # (P,)
    plane_faces: jnp.ndarray | None = None  # (P, M) int32
    # the BVH's tables in structure-of-arrays form (the lanes' queries)
    lanes: LaneBVH | None = None
    # BVH path with MeshBoundary.grid: the cells' triangle lists
    grid: TriangleGrid | None = None


class MeshLanes(NamedTuple):
    """Per-lane state of the mesh walk (``Lanes.extra``)."""

    safe_c: tuple  # 3 × (B,) centre of the safe ball, mm
    safe_r: jnp.ndarray  # (B,) its radius, mm
    ray_t: jnp.ndarray  # (B,) distance to the surface along ŝ if < path, else inf (< 0: unknown)
    path: jnp.ndarray  # (B,) free path drawn at the last query (used when ray_t ≥ 0)
    skip: jnp.ndarray  # (B,) int32 queries left without a nearest-surface query
    ray_face: jnp.ndarray  # (B,) int32 face of that hit
    face: jnp.ndarray  # (B,) int32 face of the last surface event (-1: none yet)
    crossed: jnp.ndarray  # (B,) bool: left the medium through ``face`` in this flush
    entered: jnp.ndarray  # (B,) bool: has been inside the medium
    entry: jnp.ndarray  # (3, B) first entry point, mm
    cell: jnp.ndarray | None = None  # (B,) int32 grid cell of a lane flying cell to cell (-1: none)
    # recording on (MeshBoundary.record_capacity > 0): the path length flown
    # inside the medium by the current photon since its launch, over all its
    # re-entries, mm; None when off
    path_len: jnp.ndarray | None = None


class ExitRecords(NamedTuple):
    """Per-chunk buffer of outward crossings (recording on): the first
    ``min(count, capacity)`` rows are this chunk's crossings in flush order
    (lane order within a flush); ``count`` counts all of them, so
    ``count - capacity`` > 0 is the overflow (those crossings are tallied but
    not recorded)."""

    face: jnp.ndarray  # (C,) int32 face of the crossing
    k: jnp.ndarray  # (C,) int32 interactions of the photon so far
    path_len: jnp.ndarray  # (C,) path length inside the medium so far, mm
    w: jnp.ndarray  # (C,) weight booked on the face
    count: jnp.ndarray  # () int32 crossings this chunk


@dataclasses.dataclass(frozen=True)
class MeshBoundary:
    """Boundary kind: a closed, outward-wound triangle mesh (hashable, static).

    Bins: [profile | single profile | face | single face | dump]; extra lane
    sums: missed weight, its square, leaked weight, its square."""

    n_faces: int
    source: str  # PENCIL or DIRECTIONAL
    # > 0: the mesh is convex with this many distinct face planes, and the
    # flight is the exact exit distance through them (no BVH query at all)
    n_planes: int = 0
    # BVH path: query slots that serve the lanes needing a BVH query, with
    # lane refilling (0 = all lanes side by side, no refilling)
    query_lanes: int = 0
    n_extra_sums: int = 4
    # BVH path: fly cell to cell through MeshParams.grid where the cell's
    # triangle list is short (no BVH query), the safe ball elsewhere
    grid: bool = False
    # > 0: record every outward crossing (face, k, path length, weight) in a
    # per-chunk buffer of this many rows (``ExitRecords``); 0 = off, the walk
    # is then exactly the plain one (no extra lane state, no buffer)
    record_capacity: int = 0

    def n_bins(self, static) -> int:
        return 2 * static.n_radial + 2 * self.n_faces + 1

    def init_extra(self, static, dtype):
        b = static.batch
        z = jnp.zeros((b,), dtype)
        return MeshLanes(
            safe_c=(z, z, z), safe_r=z, ray_t=-jnp.ones((b,), dtype), path=z, skip=jnp.zeros((b,), jnp.int32),
            ray_face=jnp.zeros((b,), jnp.int32), face=-jnp.ones((b,), jnp.int32),
            crossed=jnp.zeros((b,), bool), entered=jnp.zeros((b,), bool),
            entry=jnp.zeros((3, b), dtype),
            cell=-jnp.ones((b,), jnp.int32) if self.grid else None,
            path_len=z if self.record_capacity else None,
        )

    def init_record(self, static, dtype):
        c = self.record_capacity
        if not c:
            return None
        zi = jnp.zeros((c,), jnp.int32)
        return ExitRecords(face=zi, k=zi, path_len=jnp.zeros((c,), dtype), w=jnp.zeros((c,), dtype),
                           count=jnp.zeros((), jnp.int32))

    def record(self, static, p, L, record):
        """Append this flush's outward crossings (the events ``bin_values``
        books on faces) at positions ``count + cumsum``; rows past the
        capacity are dropped and only counted."""
        if record is None:
            return None
        crossed = L.extra.crossed
        pos = record.count + jnp.cumsum(crossed, dtype=jnp.int32) - 1
        idx = jnp.where(crossed, pos, self.record_capacity)  # out of range: dropped
        put = lambda buf, v: buf.at[idx].set(v.astype(buf.dtype), mode="drop")
        return ExitRecords(
            face=put(record.face, L.extra.face), k=put(record.k, L.n_scatter),
            path_len=put(record.path_len, L.extra.path_len), w=put(record.w, L.w),
            count=record.count + jnp.sum(crossed, dtype=jnp.int32),
        )

    def _add_path(self, ex, move):
        """Recording on: add the flown distance to the photon's path length."""
        return ex if ex.path_len is None else ex._replace(path_len=ex.path_len + move)

    # ---------------------------------------------------------------- step
    def flight(self, static, p, L, step):
        if self.n_planes:
            return self._flight_planes(static, p, L, step)
        ex = L.extra
        alive = L.status == K.ALIVE
        x, y, z = L.pos
        sx, sy, sz = L.s
        dx, dy, dz = x - ex.safe_c[0], y - ex.safe_c[1], z - ex.safe_c[2]
        bound = ex.safe_r - jnp.sqrt(dx * dx + dy * dy + dz * dz)
        known = ex.ray_t >= 0
        step = jnp.where(known, ex.path, step)  # the path the query cast
        hit = alive & known & (step >= ex.ray_t)
        stop = alive & ~known & (step >= bound)
        move = jnp.where(hit, ex.ray_t, jnp.where(stop, jnp.maximum(bound, 0), step))
        move = jnp.where(alive, move, 0)
        status = jnp.where(hit, K.AT_FACE, jnp.where(stop, K.NEED_QUERY, L.status))
        face = jnp.where(hit, ex.ray_face, ex.face)
        interact = alive & ~hit & ~stop
        if self.grid:
            move, status, face, cell, interact = self._flight_grid(p, L, step, alive & ~known, move, status, face, interact)
            ex = ex._replace(cell=cell)
        ex = ex._replace(ray_t=jnp.where(alive, -jnp.ones_like(ex.ray_t), ex.ray_t), face=face)
        ex = self._add_path(ex, move)
        L = L._replace(pos=(x + move * sx, y + move * sy, z + move * sz), status=status, extra=ex)
        return L, interact

    def _flight_grid(self, p, L, step, free, move, status, face, interact):
        """Lanes ``free`` (alive, no cast pending) whose cell has a short
        triangle list fly inside it (:func:`birefjax.geometry.grid.cell_flight`):
        to the closest hit of the cell's triangles (AT_FACE; a face met from
        outside books the weight as LEAKED, as a query does), or their free
        path (interaction), or to the cell's wall, into the next cell, without
        interacting (the exponential path is memoryless; a fresh one is drawn
        in the next step). A lane entering a dense cell (or leaving the grid:
        rounding) parks for a BVH query. Other lanes keep the safe ball's
        result and leave the grid (cell -1)."""
        mp = p.boundary
        ex = L.extra
        g = mp.grid
        cell = jnp.where(ex.cell >= 0, ex.cell, cell_index(g, L.pos, L.s))
        t_hit, f, t_exit, nxt, dense = cell_flight(g, cell, L.pos, L.s, step)
        on = free & ~dense
        hit = on & (f >= 0)
        n = mp.face_normals[jnp.clip(f, 0, self.n_faces - 1)].T
        leak = hit & (sum(n[i] * L.s[i] for i in range(3)) <= 0)
        fly = on & ~hit & (step <= t_exit)
        cross = on & ~hit & ~fly
        # a flight out of the grid has left the mesh's bounding box: the photon
        # is outside the solid (rounding at a face), booked as LEAKED. (Parked
        # for a query, its clipped cell would put it back on the grid, at the
        # same wall: a lane that never ends, 2·10⁶ steps on the 100 mm cube.)
        out = cross & (nxt < 0)
        leak = leak | out
        park = cross & ~out & (mp.grid.slot[jnp.maximum(nxt, 0)] < 0)
        g_status = jnp.where(leak, K.LEAKED, jnp.where(hit, K.AT_FACE, jnp.where(park, K.NEED_QUERY, L.status)))
        move = jnp.where(on, jnp.where(hit, t_hit, jnp.where(fly, step, t_exit)), move)
        status = jnp.where(on, g_status, status)
        face = jnp.where(hit, f, face)
        moved = L.status == K.ALIVE
        cell = jnp.where(on, jnp.where(cross, nxt, cell), jnp.where(moved, -1, ex.cell))
        interact = jnp.where(on, fly, interact)
        return move, status, face, cell, interact

    def _flight_planes(self, static, p, L, step):
        """Convex mesh: the exit distance along ŝ is the nearest of the face
        planes the ray approaches, min over n·ŝ > 0 of (d − n·x)/(n·ŝ) (the
        slab's rule with P planes); the plane is kept in ``ray_face``."""
        mp = p.boundary
        ex = L.extra
        alive = L.status == K.ALIVE
        x, y, z = L.pos
        sx, sy, sz = L.s
        dist = jnp.full_like(x, jnp.inf)
        plane = jnp.zeros_like(ex.ray_face)
        for i in range(self.n_planes):
            nx, ny, nz = mp.plane_n[i, 0], mp.plane_n[i, 1], mp.plane_n[i, 2]
            ns = nx * sx + ny * sy + nz * sz
            ahead = ns > 0
            di = (mp.plane_d[i] - (nx * x + ny * y + nz * z)) / jnp.where(ahead, ns, 1)
            di = jnp.where(ahead, jnp.maximum(di, 0), jnp.inf)
            nearer = di < dist
            dist = jnp.where(nearer, di, dist)
            plane = jnp.where(nearer, i, plane)
        hit = alive & (step >= dist)
        move = jnp.where(alive, jnp.where(hit, dist, step), 0)
        status = jnp.where(hit, K.AT_FACE, L.status)
        L = L._replace(
            pos=(x + move * sx, y + move * sy, z + move * sz), status=status,
            extra=self._add_path(ex._replace(ray_face=jnp.where(hit, plane, ex.ray_face)), move),
        )
        return L, alive & ~hit

    def _face_on_plane(self, p, plane, pos):
        """The face of ``plane`` (B,) that contains the point ``pos`` (3, B):
        the candidate with the largest smallest edge function (robust on
        shared edges)."""
        mp = p.boundary
        cand = mp.plane_faces[plane]  # (B, M)
        v = mp.bvh.tri_verts[jnp.clip(cand, 0, self.n_faces - 1)]  # (B, M, 3, 3)
        n = mp.plane_n[plane][:, None, :]
        x = pos.T[:, None, :]
        score = None
        for a, b in ((0, 1), (1, 2), (2, 0)):
            e = jnp.sum(jnp.cross(v[..., b, :] - v[..., a, :], x - v[..., a, :]) * n, axis=-1)
            score = e if score is None else jnp.minimum(score, e)
        score = jnp.where(cand >= 0, score, -jnp.inf)
        j = jnp.argmax(score, axis=1)
        return jnp.take_along_axis(cand, j[:, None], axis=1)[:, 0]

    # ---------------------------------------------------------------- flush
    def resolve(self, static, p, L):
        """Face events of AT_FACE lanes with the face's geometric normal."""
        mp = p.boundary
        ex = L.extra
        at_face = L.status == K.AT_FACE
        if self.n_planes:
            face = self._face_on_plane(p, jnp.clip(ex.ray_face, 0, self.n_planes - 1), L.pos)
            ex = ex._replace(face=jnp.where(at_face, face, ex.face))
        rng, u = K.uniform(L.rng, L.w.dtype)
        u = u[: L.w.shape[0]]
        n_out = mp.face_normals[jnp.clip(ex.face, 0, self.n_faces - 1)].T
        transmit, k_new, s_new, is_e_new, d_out = K.face_event(static, p, L.s, L.is_e, n_out, u)
        reflect = at_face & ~transmit
        leave = at_face & transmit
        rw, lw = reflect[None], leave[None]
        return L._replace(
            pos=jnp.where(rw, L.pos - mp.delta * n_out, L.pos),
            k=jnp.where(rw, k_new, jnp.where(lw, d_out, L.k)),
            s=jnp.where(rw, s_new, jnp.where(lw, d_out, L.s)),
            is_e=jnp.where(reflect, is_e_new, L.is_e),
            status=jnp.where(reflect, K.ALIVE if self.n_planes else K.NEED_QUERY, jnp.where(leave, K.OUTSIDE, L.status)),
            rng=rng,
            extra=ex._replace(crossed=leave),
        )

    def extra_columns(self, static, p, L):
        missed = jnp.where(L.status == K.MISSED, L.w, 0)
        leaked = jnp.where(L.status == K.LEAKED, L.w, 0)
        return [missed, missed * missed, leaked, leaked * leaked]

    def bin_values(self, static, p, L, top, bot, once, r_w, t_w):
        """Outward crossings of this flush: annulus of the distance from the
        photon's entry point, and face."""
        ex = L.extra
        nr, F = static.n_radial, self.n_faces
        dump = self.n_bins(static) - 1
        cw = jnp.where(ex.crossed, L.w, 0)
        d = L.pos - ex.entry
        r = jnp.sqrt(jnp.sum(d * d, axis=0))
        ir = jnp.searchsorted(p.r_edges, r, side="right").astype(jnp.int32) - 1
        ir = jnp.where(ex.crossed & (ir >= 0) & (ir < nr), ir, dump)
        jf = jnp.where(ex.crossed, 2 * nr + ex.face, dump)
        ir1 = jnp.where(once & (ir != dump), ir + nr, dump)
        jf1 = jnp.where(once & (jf != dump), jf + F, dump)
        return jnp.concatenate([ir, ir1, jf, jf1]), jnp.concatenate([cw, cw, cw, cw])

    def launch(self, static, p, L, launch):
        """New photons start outside the mesh, travelling towards it."""
        mp = p.boundary
        ex = L.extra
        rng = L.rng
        b = launch.shape[0]
        d = jnp.broadcast_to(mp.direction[:, None], (3, b))
        if self.source == DIRECTIONAL:
            # uniform on the disk that covers the mesh's projection
            rng, u1 = K.uniform(rng, L.w.dtype)
            rng, u2 = K.uniform(rng, L.w.dtype)
            rad = mp.disk_radius * jnp.sqrt(u1[:b])
            cos_p, sin_p = K.cos_sin_2pi(u2[:b])
            o = mp.origin[:, None] + rad * (cos_p * mp.tangent_u[:, None] + sin_p * mp.tangent_v[:, None])
        else:
            o = jnp.broadcast_to(mp.origin[:, None], (3, b))
        lw = launch[None]
        L = L._replace(
            pos=jnp.where(lw, o, L.pos), k=jnp.where(lw, d, L.k), s=jnp.where(lw, d, L.s),
            is_e=jnp.where(launch, False, L.is_e),
            status=jnp.where(launch, K.OUTSIDE, L.status),
            rng=rng,
            extra=ex._replace(
                face=jnp.where(launch, -1, ex.face),
                entered=jnp.where(launch, False, ex.entered),
                skip=jnp.where(launch, 0, ex.skip),
                crossed=jnp.zeros_like(ex.crossed),
                path_len=None if ex.path_len is None else jnp.where(launch, 0, ex.path_len),
            ),
        )
        if self.n_planes:
            return self._outside_convex(static, p, L)
        return self._query(static, p, self._outside(static, p, L))

    # ---------------------------------------------------------------- helpers
    def _queue(self):
        """Keywords of the lanes' BVH queries: served by ``query_lanes``
        slots with lane refilling (:mod:`birefjax.geometry.lanes`)."""
        return dict(queue_width=self.query_lanes or None)

    def _outside(self, static, p, L):
        """One outside event per OUTSIDE lane: escape, or hit and enter /
        reflect (Fresnel entry split at the hit face)."""
        mp = p.boundary
        ex = L.extra
        dtype = L.w.dtype
        one = jnp.ones((), dtype)
        out = L.status == K.OUTSIDE
        d = L.s
        # leave the last face on the side the ray goes (no self-hit)
        n_last = jnp.where(ex.face >= 0, mp.face_normals[jnp.clip(ex.face, 0, self.n_faces - 1)].T, 0)
        side = jnp.where(jnp.sum(n_last * d, axis=0) >= 0, one, -one)
        origin = L.pos + side * mp.delta * n_last
        t, f = closest_hit_lanes(mp.lanes, origin, d, jnp.inf, out, **self._queue())
        hit = out & (f >= 0)
        escape = out & (f < 0)
        n = mp.face_normals[jnp.clip(f, 0, self.n_faces - 1)].T
        cos_n = jnp.sum(d * n, axis=0)
        leak = hit & (cos_n >= 0)  # a ray from outside meets a face from inside: rounding
        hit = hit & ~leak
        point = origin + jnp.where(hit, t, 0) * d
        rng, u = K.uniform(L.rng, dtype)
        enter, as_e, k_in, s_in = _entry_split(static, p, d, n, u[: L.w.shape[0]])
        enter = hit & enter
        n_in = -n
        bounce = hit & ~enter
        mirror = d - 2 * cos_n[None] * n
        first = enter & ~ex.entered
        ew, bw = enter[None], bounce[None]
        status = jnp.where(enter, K.NEED_QUERY, L.status)
        status = jnp.where(escape, jnp.where(ex.entered, K.LEFT_TOP, jnp.where(ex.face >= 0, K.LEFT_BOTTOM, K.MISSED)), status)
        status = jnp.where(leak, K.LEAKED, status)
        return L._replace(
            pos=jnp.where(ew, point + mp.delta * n_in, jnp.where(bw, point, L.pos)),
            k=jnp.where(ew, k_in, jnp.where(bw, mirror, L.k)),
            s=jnp.where(ew, s_in, jnp.where(bw, mirror, L.s)),
            is_e=jnp.where(enter, as_e, L.is_e),
            status=status,
            rng=rng,
            extra=ex._replace(
                face=jnp.where(hit, f, ex.face),
                entered=ex.entered | enter,
                entry=jnp.where(first[None], point, ex.entry),
            ),
        )

    def _outside_convex(self, static, p, L):
        """OUTSIDE lanes of a convex mesh: light that touched the mesh
        (left it, or was reflected at entry) never meets it again and
        escapes; a new photon enters where its ray meets the polytope,
        t = max over the planes it approaches from outside (n·d < 0) of
        (d − n·o)/(n·d), if that is ≤ the min over the others (a hit)."""
        mp = p.boundary
        ex = L.extra
        dtype = L.w.dtype
        out = L.status == K.OUTSIDE
        touched = ex.face >= 0
        o, d = L.pos, L.s
        nd = mp.plane_n @ d  # (P, B)
        t_p = (mp.plane_d[:, None] - mp.plane_n @ o) / jnp.where(nd != 0, nd, 1)
        t_in = jnp.max(jnp.where(nd < 0, t_p, -jnp.inf), axis=0)
        t_out = jnp.min(jnp.where(nd > 0, t_p, jnp.inf), axis=0)
        plane = jnp.argmax(jnp.where(nd < 0, t_p, -jnp.inf), axis=0).astype(jnp.int32)
        # a plane the ray runs parallel to: no hit if the ray is on its outer side
        apart = jnp.any((nd == 0) & (mp.plane_n @ o > mp.plane_d[:, None]), axis=0)
        hit = out & ~touched & ~apart & (t_in <= t_out) & (t_in >= 0)
        point = o + jnp.where(hit, t_in, 0) * d
        f = self._face_on_plane(p, plane, point)
        n = mp.face_normals[jnp.clip(f, 0, self.n_faces - 1)].T
        rng, u = K.uniform(L.rng, dtype)
        enter, as_e, k_in, s_in = _entry_split(static, p, d, n, u[: L.w.shape[0]])
        enter = hit & enter
        bounce = hit & ~enter
        escape = out & ~hit
        status = jnp.where(enter, K.ALIVE, L.status)
        status = jnp.where(escape, jnp.where(ex.entered, K.LEFT_TOP, jnp.where(touched, K.LEFT_BOTTOM, K.MISSED)), status)
        status = jnp.where(bounce, K.LEFT_BOTTOM, status)
        ew = enter[None]
        return L._replace(
            pos=jnp.where(ew, point - mp.delta * n, L.pos),
            k=jnp.where(ew, k_in, L.k), s=jnp.where(ew, s_in, L.s),
            is_e=jnp.where(enter, as_e, L.is_e),
            status=status, rng=rng,
            extra=ex._replace(
                face=jnp.where(hit, f, ex.face), entered=ex.entered | enter,
                entry=jnp.where(enter[None], point, ex.entry),
            ),
        )

    def _query(self, static, p, L):
        """Safe ball and the next free path for NEED_QUERY lanes: the
        nearest-surface distance gives the ball; the free path ``path`` of
        the next flight is drawn here (exponential, as the step's) and, if it
        reaches beyond the ball, the segment ``[0, path]`` is cast (a segment
        prunes every box beyond it: measured 3-4× cheaper than a ray on the
        cup). ``ray_t`` = the hit distance, or inf when the path ends inside.

        A ball smaller than one mean free path rarely holds a flight (the
        cup's 3 mm walls: median 0.8 mm against 1.4 mm), and its query costs
        about two segment casts there; a lane whose ball came out that small
        skips the nearest-surface query for its next ``BALL_SKIP`` queries
        (ball radius 0: each flight is then one segment cast). Any choice of
        when to query is exact; this one only saves time."""
        mp = p.boundary
        ex = L.extra
        dtype = L.w.dtype
        q_all = L.status == K.NEED_QUERY
        q, cell, off = q_all, ex.cell, jnp.zeros_like(q_all)
        if self.grid:
            # a lane in a cell with a short list flies cell to cell (no query);
            # one that reached a dense cell by stepping keeps it (no lookup)
            # (a point outside the grid's box is outside the solid, rounding:
            # LEAKED, never flown from a clipped cell)
            c_pos = cell_index(mp.grid, L.pos, L.s)
            off = q & ~in_grid(mp.grid, L.pos)
            kept_dense = (ex.cell >= 0) & (mp.grid.slot[jnp.maximum(ex.cell, 0)] < 0)
            on_grid = q & ~off & ~kept_dense & (mp.grid.slot[c_pos] >= 0)
            q = q & ~on_grid & ~off
            cell = jnp.where(q_all, jnp.where(on_grid, c_pos, -1), ex.cell)
        rng, u = K.uniform(L.rng, dtype)
        path = -jnp.log(1 - u[: L.w.shape[0]]) / (p.sigma_a + p.sigma_s)
        shrink = 1 - jnp.asarray(SAFE_SHRINK, dtype)
        ball = q & (ex.skip <= 0)
        dist = nearest_distance_lanes(mp.lanes, L.pos, ball, **self._queue())
        r = jnp.where(ball, jnp.maximum(dist * shrink - mp.delta, 0), 0)
        t, f = closest_hit_lanes(mp.lanes, L.pos, L.s, path, q & (path >= r), **self._queue())
        n = mp.face_normals[jnp.clip(f, 0, self.n_faces - 1)].T
        # a hit seen from outside the solid: the photon is outside (rounding)
        leak = (f >= 0) & (jnp.sum(n * L.s, axis=0) <= 0)
        ok = q & ~leak
        small = r * (p.sigma_a + p.sigma_s) < 1
        skip = jnp.where(ball, jnp.where(small, BALL_SKIP, 0), ex.skip - 1)
        return L._replace(
            status=jnp.where(q_all, jnp.where(leak | off, K.LEAKED, K.ALIVE), L.status),
            rng=rng,
            extra=ex._replace(
                safe_c=tuple(jnp.where(q, L.pos[i], ex.safe_c[i]) for i in range(3)),
                safe_r=jnp.where(q, r, ex.safe_r),
                ray_t=jnp.where(ok, jnp.where(f >= 0, t, jnp.inf), ex.ray_t),
                ray_face=jnp.where(ok & (f >= 0), f, ex.ray_face),
                path=jnp.where(ok, path, ex.path),
                skip=jnp.where(q, skip, ex.skip),
                cell=cell,
            ),
        )


def _entry_split(static, p, d, n, u):
    """Light outside along ``d`` (3, B) meets a face of outward normal ``n``:
    it enters (isotropic: with probability 1 − R, unpolarised Fresnel; uniaxial:
    as o with T_o, as e with T_e of the exact split
    :func:`birefjax.optics.fresnel_split`) or is reflected. Returns
    ``(enter, as_e, k_in, s_in)``: wave normal and ray of the entering wave."""
    one = jnp.ones((), d.dtype)
    n_in = -n
    if static.birefringent:
        c, n_o, dn = p.optic_axis, p.n_o, p.delta_n
        split = jax.vmap(lambda a, m: fresnel_split(a, m, c, p.n_out, n_o, delta_n=dn), in_axes=(1, 1))(d, n_in)
        k_o = jax.vmap(lambda a, m: refract_ordinary(a, m, p.n_out, n_o).direction, in_axes=(1, 1), out_axes=1)(d, n_in)
        ext = jax.vmap(lambda a, m: refract_extraordinary(a, m, c, p.n_out, n_o, delta_n=dn), in_axes=(1, 1))(d, n_in)
        as_o = u < split.T_o
        as_e = ~as_o & (u < split.T_o + split.T_e)
        return as_o | as_e, as_e, jnp.where(as_e[None], ext.wave_normal.T, k_o), jnp.where(as_e[None], ext.ray.T, k_o)
    fr = fresnel_dielectric(jnp.abs(jnp.sum(d * n, axis=0)), one, p.eta).R
    k_in = jax.vmap(lambda a, m: refract_ordinary(a, m, one, p.eta).direction, in_axes=(1, 1), out_axes=1)(d, n_in)
    return ~(u < fr), jnp.zeros_like(u, dtype=bool), k_in, k_in
