"""Mesh sample sets for point-based multiple scattering (Jensen & Buhler 2002).

Jensen & Buhler's two-pass method first scatters points over the translucent
surface, each standing for a patch of area ``A_i``, stores the irradiance
``E_i`` there, and then evaluates ``M_o(x) = Σ_i R_d(|x − x_i|) E_i A_i``
(SIGGRAPH 2002, §2–3). This module makes the point set.

**Sampler.** Area-weighted and stratified: triangles are put in Morton
(Z-curve) order of their centroids, so that neighbouring stretches of the
cumulative-area table are neighbouring patches of surface; sample ``i``
takes ``u_i = (i + ξ_i) / N`` (one jittered stratum each) and inverts the
table, then places itself inside its triangle with the square-to-triangle
warp ``(1 − √r₁, √r₁(1 − r₂), √r₁ r₂)`` (``r₁`` the position of ``u_i``
within the triangle's interval, ``r₂`` uniform). Every sample is
marginally uniform in area, so ``Σ_i f(x_i) A_i`` with ``A_i = A / N`` is an
unbiased estimator of ``∫ f dA``; stratification along the Z-curve makes
the set far more even than independent sampling. Each sample carries the
face's outward geometric normal and its face id. The set is reproducible
from the key.

Mitsuba 0.6 instead draws Poisson-disk (blue-noise) points with radius
``∝ ℓ'`` and pbrt-v2 dart-throws with ``A_i = π (d/2)²`` (biased unless
renormalised: N such disks do not cover A exactly); here ``A_i = A / N`` exactly.

**Centroids.** :func:`centroid_samples`: the deterministic alternative, a
midpoint quadrature of the surface (each face cut into k² congruent
sub-triangles, one sample at each centroid).

**Files.** :func:`save_samples` / :func:`load_samples` write ``.npz`` with
the arrays, any per-sample material maps (``attr_<name>``) and a JSON
``meta`` string (``n``, total area, spacing, user keys).
"""

import io
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._npz import read_npz
from .._numerics import default_float
from ..errors import InputError
from .mesh import Mesh

__all__ = [
    "MeshSamples",
    "sample_mesh",
    "sample_mesh_spacing",
    "n_samples_for_spacing",
    "save_samples",
    "load_samples",
    "SAMPLES_FORMAT",
]

SAMPLES_FORMAT = "birefjax.mesh_samples/1"


class MeshSamples(eqx.Module):
    """A surface point set.

    **Attributes:**

    - ``points``: ``(N, 3)`` positions on the surface, mm.
    - ``normals``: ``(N, 3)`` outward unit geometric normals.
    - ``areas``: ``(N,)`` area each point stands for, mm² (sum = mesh area).
    - ``triangle``: ``(N,)`` int32 face ids.
    - ``attributes``: dict of per-sample arrays (material maps, e.g.
      ``{"sigma_a": (N, ch)}``); may be empty.
    """

    points: jax.Array
    normals: jax.Array
    areas: jax.Array
    triangle: jax.Array
    attributes: dict = eqx.field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.points.shape[0])

    @property
    def total_area(self):
        return jnp.sum(self.areas)

    def with_attributes(self, **maps) -> "MeshSamples":
        """A copy with extra per-sample arrays (leading axis ``N``)."""
        for k, v in maps.items():
            if jnp.shape(v)[:1] != (self.n,):
                raise ValueError(f"attribute {k!r} must have leading dimension {self.n}")
        return eqx.tree_at(lambda s: s.attributes, self, dict(self.attributes) | dict(maps))

    def integrate(self, values):
        """``Σ_i values_i A_i`` ≈ ``∫ f dA`` over the surface."""
        values = jnp.asarray(values)
        a = self.areas.reshape((-1,) + (1,) * (values.ndim - 1))
        return jnp.sum(values * a, axis=0)


def _morton_order(points):
    """Indices sorting ``points`` ``(F, 3)`` along a 3-D Z-curve (10 bits/axis)."""
    lo, hi = points.min(0), points.max(0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-30) * 1023).astype(np.uint64)
    code = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(10):
        for ax in range(3):
            code |= ((q[:, ax] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + ax)
    return np.argsort(code, kind="stable")


def _prepare(mesh: Mesh, dtype):
    areas = mesh.face_areas()
    order = _morton_order(mesh.triangles().mean(axis=1))
    a = areas[order]
    total = float(a.sum())
    cdf = np.cumsum(a) / total
    cdf[-1] = 1.0
    lo = np.concatenate([[0.0], cdf[:-1]])
    as_j = lambda x: jnp.asarray(x, dtype=dtype)
    return dict(
        tris=as_j(mesh.triangles()[order]),
        normals=as_j(mesh.face_normals()[order]),
        face=jnp.asarray(order.astype(np.int32)),
        cdf_hi=as_j(cdf),
        cdf_lo=as_j(lo),
        total=as_j(total),
    )


@eqx.filter_jit
def _sample_kernel(key, tris, normals, face, cdf_lo, cdf_hi, total, n: int):
    dtype = tris.dtype
    k1, k2 = jax.random.split(key)
    xi = jax.random.uniform(k1, (n,), dtype=dtype)
    r2 = jax.random.uniform(k2, (n,), dtype=dtype)
    u = (jnp.arange(n, dtype=dtype) + xi) / n
    k = jnp.clip(jnp.searchsorted(cdf_hi, u, side="right"), 0, cdf_hi.shape[0] - 1)
    width = cdf_hi[k] - cdf_lo[k]
    r1 = jnp.clip((u - cdf_lo[k]) / jnp.where(width > 0, width, 1), 0, 1)
    s = jnp.sqrt(r1)
    b = jnp.stack([1 - s, s * (1 - r2), s * r2], axis=-1)  # (n, 3)
    pts = jnp.einsum("nk,nkd->nd", b, tris[k], precision=jax.lax.Precision.HIGHEST)
    areas = jnp.full((n,), total / n, dtype=dtype)
    return MeshSamples(pts, normals[k], areas, face[k], {})


def sample_mesh(key, mesh: Mesh, n_samples: int, *, dtype=None) -> MeshSamples:
    """``n_samples`` stratified, area-weighted points on ``mesh`` (module notes).

    Reproducible from ``key``; each point's area is ``mesh.area / n``. The
    heavy part is jitted (recompiles only for a new ``n_samples`` or mesh
    size). ``dtype`` defaults to the default float.
    """
    dtype = jnp.dtype(dtype) if dtype is not None else default_float()
    n = int(n_samples)
    if n < 1:
        raise ValueError("sample_mesh: n_samples must be >= 1")
    p = _prepare(mesh, dtype)
    return _sample_kernel(key, p["tris"], p["normals"], p["face"], p["cdf_lo"], p["cdf_hi"], p["total"], n)


def n_samples_for_spacing(mesh: Mesh, spacing_mm: float) -> int:
    """``⌈A / spacing²⌉``: one point per ``spacing × spacing`` patch (mm)."""
    if not spacing_mm > 0:
        raise ValueError("spacing_mm must be > 0")
    return max(1, math.ceil(mesh.area / spacing_mm**2))


def sample_mesh_spacing(key, mesh: Mesh, spacing_mm: float, *, dtype=None) -> MeshSamples:
    """:func:`sample_mesh` with ``N = ⌈A / spacing²⌉`` points, so each stands
    for about ``spacing²`` mm². The caller picks the spacing relative to the
    mean free path (Jensen & Buhler use spacing ≲ ℓ'; Mitsuba uses
    ``ℓ' / √20`` at its default quality)."""
    return sample_mesh(key, mesh, n_samples_for_spacing(mesh, spacing_mm), dtype=dtype)


# --------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------


def save_samples(path, samples: MeshSamples, **meta) -> Path:
    """Write ``samples`` to ``path`` (``.npz``, atomic). ``meta`` keys (JSON-able)
    are stored with ``n``, the total area and the format tag."""
    from ..atomic import atomic_write_bytes

    path = Path(path)
    info = {
        "format": SAMPLES_FORMAT,
        "n": samples.n,
        "total_area_mm2": float(np.sum(np.asarray(samples.areas, dtype=np.float64))),
        "dtype": str(np.asarray(samples.points).dtype),
    } | meta
    arrays = {
        "points": np.asarray(samples.points),
        "normals": np.asarray(samples.normals),
        "areas": np.asarray(samples.areas),
        "triangle": np.asarray(samples.triangle),
        "meta": np.asarray(json.dumps(info, default=str)),
    }
    for k, v in samples.attributes.items():
        arrays[f"attr_{k}"] = np.asarray(v)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_samples(path, *, dtype=None, with_meta: bool = False):
    """Read a sample set written by :func:`save_samples`.

    Returns :class:`MeshSamples` (arrays cast to ``dtype``, default: the
    default float), or ``(samples, meta)`` with ``with_meta``. Raises
    :class:`InputError` naming the file for a missing/unreadable file,
    missing arrays, inconsistent shapes or non-finite values.
    """
    path = Path(path)
    data = read_npz(path, "sample file")
    for k in ("points", "normals", "areas", "triangle"):
        if k not in data:
            raise InputError(f"missing array {k!r}", path=path)
    n = data["points"].shape[0]
    shapes = {"points": (n, 3), "normals": (n, 3), "areas": (n,), "triangle": (n,)}
    for k, shp in shapes.items():
        if data[k].shape != shp:
            raise InputError(f"array {k!r} has shape {data[k].shape}, expected {shp}", path=path)
    for k in ("points", "normals", "areas"):
        if not np.all(np.isfinite(data[k])):
            raise InputError(f"array {k!r} has non-finite values", path=path)
    meta = {}
    if "meta" in data:
        try:
            meta = json.loads(str(data["meta"]))
        except ValueError as exc:
            raise InputError("meta is not valid JSON", path=path) from exc
    dtype = jnp.dtype(dtype) if dtype is not None else default_float()
    attrs = {}
    for k, v in data.items():
        if k.startswith("attr_"):
            if v.shape[:1] != (n,):
                raise InputError(f"material map {k[5:]!r} has {v.shape[:1]} rows, expected {n}", path=path)
            attrs[k[5:]] = jnp.asarray(v, dtype=dtype) if np.issubdtype(v.dtype, np.floating) else jnp.asarray(v)
    s = MeshSamples(
        jnp.asarray(data["points"], dtype=dtype),
        jnp.asarray(data["normals"], dtype=dtype),
        jnp.asarray(data["areas"], dtype=dtype),
        jnp.asarray(data["triangle"].astype(np.int32)),
        attrs,
    )
    return (s, meta) if with_meta else s


def _centroid_barycentrics(k: int):
    """``(k², 2)`` barycentric weights (of v1, v2) of the centroids of the k²
    congruent sub-triangles of a triangle."""
    bary = []
    for i in range(k):
        for j in range(k - i):
            bary.append(((i + 1 / 3) / k, (j + 1 / 3) / k))
            if i + j <= k - 2:
                bary.append(((i + 2 / 3) / k, (j + 2 / 3) / k))
    return np.asarray(bary)


def centroid_samples(mesh, n_target: int | None = None, *, per_face=None, dtype=None):
    """A deterministic sample set on ``mesh`` itself: every face is cut into
    k² congruent sub-triangles (k = round(√(n_target / F)), at least 1) and
    each contributes its centroid, area A/k² and the face's outward normal —
    a midpoint quadrature of the surface. Points lie exactly on the render
    mesh (shadow rays start on its surface) and, unlike random points, show
    no clumping noise in the gather. Returns ``birefjax.geometry.MeshSamples``
    with about ``F k²`` points.

    ``per_face``: instead of ``n_target``, an ``(F,)`` int array of each
    face's k (≥ 1): face f gives k_f² points of area A_f/k_f² (a finer
    midpoint rule where the surface needs it, e.g. thin walls,
    :func:`birefjax.scene.density.wall_subdivision`). The samples stay in
    face order, a face's points together; a constant ``per_face`` is the
    ``n_target`` set of that k, bitwise."""
    F = mesh.n_faces
    if per_face is None:
        if n_target is None:
            raise ValueError("centroid_samples: give n_target or per_face")
        ks = np.full(F, max(1, int(round(float(np.sqrt(n_target / F))))), np.int64)
    else:
        ks = np.asarray(per_face, np.int64).reshape(-1)
        if ks.shape != (F,) or np.any(ks < 1):
            raise ValueError(f"centroid_samples: per_face must be {F} ints >= 1")
    tris = mesh.triangles()  # (F, 3, 3)
    fa, fn = mesh.face_areas(), mesh.face_normals()
    parts = []
    for k in np.unique(ks):
        k = int(k)
        faces = np.flatnonzero(ks == k)
        uv = _centroid_barycentrics(k)  # (k², 2): weights of v1, v2
        w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)  # (k², 3)
        parts.append((np.repeat(faces, k * k),
                      np.einsum("sk,fkd->fsd", w, tris[faces]).reshape(-1, 3),
                      np.repeat(fa[faces] / (k * k), k * k),
                      np.repeat(fn[faces], k * k, axis=0)))
    face = np.concatenate([p[0] for p in parts])
    order = np.argsort(face, kind="stable")  # face order, each face's points in their own order
    pts, areas, normals = (np.concatenate([p[i] for p in parts])[order] for i in (1, 2, 3))
    tri = face[order].astype(np.int32)
    as_j = lambda a: jnp.asarray(a, dtype=dtype)
    return MeshSamples(as_j(pts), as_j(normals), as_j(areas), jnp.asarray(tri), {})
