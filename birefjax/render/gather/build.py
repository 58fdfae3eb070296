r"""The cluster tree of a sample set (host, NumPy; once per sample set).

**Our tree** (built once per sample set by :func:`build_sample_tree`; it
holds geometry only, no weights): the samples are sorted along a 3-D Morton
curve and cut into leaves of ``leaf_size`` consecutive samples; the number
of leaves is padded to a power of two, and level ℓ ≥ 1 merges pairs of
level-(ℓ − 1) nodes, so a node is a run of ``leaf_size · 2^ℓ`` consecutive
Morton-ordered samples. Each node stores its bounding sphere (centre c,
radius ρ) around its own samples.

Geometry only: a new light, material or weight keeps the tree. The tree's
moments are taken per call (:mod:`.moments`); the in-program walk
(:mod:`.walk`) and the interaction lists (:mod:`.lists`) read it.
"""

from __future__ import annotations

import hashlib
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._numerics import default_float
from ...errors import InputError

DEFAULT_ACCURACY = 0.2
DEFAULT_LEAF_SIZE = 16
DEFAULT_QUERY_BLOCK = 1  # traced query points (no spacing to measure): one query per walk; see default_query_block


def morton_codes(points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """3-D Morton codes with 21 bits per axis (uint64); with ``normals``,
    6-D codes of (position, normal) with 10 bits per axis, each axis scaled
    to its own range, so that a run of consecutive codes is close in both
    (the two faces of a thin wall, close in space, fall apart)."""
    if normals is not None:
        points = np.concatenate([points, np.asarray(normals, np.float64)], axis=1)
    dims = points.shape[1]
    bits = 63 // dims
    lo, hi = points.min(0), points.max(0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-300) * (2**bits - 1)).astype(np.uint64)
    code = np.zeros(points.shape[0], dtype=np.uint64)
    for bit in range(bits):
        for ax in range(dims):
            code |= ((q[:, ax] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(dims * bit + ax)
    return code


def points_fingerprint(points) -> str:
    """SHA-1 of the points as float64 (identifies the sample set a tree was built for)."""
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    return hashlib.sha1(p.tobytes()).hexdigest()[:16]


class SampleTree(eqx.Module):
    """Geometry of a Morton-ordered binary cluster tree over a sample set.

    Built by :func:`build_sample_tree`; independent of weights, light and
    material. **Attributes:**

    - ``order``: ``(L·B,)`` int32 sample index of each slot in Morton order
      (padding slots repeat index 0); ``slot_mask``: ``(L·B,)`` 1 for a real
      sample, 0 for padding.
    - ``leaf_points``: ``(L, B, 3)`` sample positions per leaf, mm.
    - ``centers``, ``radii``: per level ℓ = 0 … ``n_levels`` − 1, the
      bounding spheres ``(L/2^ℓ, 3)`` and ``(L/2^ℓ,)`` (radius −1: empty).
    - static: ``n_samples`` M, ``leaf_size`` B, ``n_leaves`` L, ``n_levels``,
      ``fingerprint`` of the points (:func:`points_fingerprint`).
    """

    order: jax.Array
    slot_mask: jax.Array
    leaf_points: jax.Array
    centers: tuple
    radii: tuple
    n_samples: int = eqx.field(static=True)
    leaf_size: int = eqx.field(static=True)
    n_leaves: int = eqx.field(static=True)
    n_levels: int = eqx.field(static=True)
    fingerprint: str = eqx.field(static=True)
    oriented: bool = eqx.field(static=True, default=False)


def build_sample_tree(sample_points, *, leaf_size: int = DEFAULT_LEAF_SIZE, dtype=None, normals=None) -> SampleTree:
    """Build the cluster tree of ``sample_points`` ``(M, 3)`` (NumPy, once per sample set).

    ``leaf_size`` samples per leaf (static); ``dtype`` of the stored geometry
    defaults to the points' float dtype (or the default float). Cost
    O(M log M) on the host. See the module docstring for the layout.
    ``normals`` ``(M, 3)``: order the samples by position and normal
    (:func:`morton_codes`; ``oriented`` True), so that nodes do not mix the
    two faces of a thin wall: the wall gather's tree (:mod:`.walltree`);
    the semi-infinite gather accepts it too.
    """
    pts = np.asarray(sample_points)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 1:
        raise InputError(f"build_sample_tree: sample_points must be (M, 3) with M >= 1, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("build_sample_tree: sample_points contain NaN or inf")
    leaf_size = int(leaf_size)
    if leaf_size < 1:
        raise InputError(f"build_sample_tree: leaf_size must be >= 1, got {leaf_size}")
    if dtype is None:
        dtype = pts.dtype if np.issubdtype(pts.dtype, np.floating) else default_float()
    dtype = jnp.dtype(dtype)
    m = pts.shape[0]
    p64 = pts.astype(np.float64)
    perm = np.argsort(morton_codes(p64, None if normals is None else np.asarray(normals, np.float64)), kind="stable")
    n_leaves = 1 << max(0, math.ceil(math.log2(math.ceil(m / leaf_size))))
    slots = n_leaves * leaf_size
    order = np.zeros(slots, dtype=np.int32)
    order[:m] = perm
    mask = np.zeros(slots, dtype=bool)
    mask[:m] = True
    sp = np.full((slots, 3), np.nan)
    sp[:m] = p64[perm]
    leaf_points = np.where(mask[:, None], sp, p64[perm[-1]][None, :]).reshape(n_leaves, leaf_size, 3)
    centers, radii = [], []
    n_levels = int(math.log2(n_leaves)) + 1
    for lev in range(n_levels):
        nodes = n_leaves >> lev
        blk = sp.reshape(nodes, -1, 3)
        has = mask.reshape(nodes, -1).any(1)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN (empty) nodes
            lo, hi = np.nanmin(blk, axis=1), np.nanmax(blk, axis=1)
            c = np.where(has[:, None], 0.5 * (lo + hi), 0.0)
            rad = np.nanmax(np.sqrt(((blk - c[:, None, :]) ** 2).sum(-1)), axis=1)
        # Round the radius up so the bounding sphere holds in the stored dtype too.
        rad = np.where(has, rad * (1 + 8 * np.finfo(dtype).eps) + 8 * np.finfo(dtype).tiny, -1.0)
        centers.append(jnp.asarray(c, dtype))
        radii.append(jnp.asarray(rad, dtype))
    return SampleTree(
        order=jnp.asarray(order),
        slot_mask=jnp.asarray(mask.astype(np.float64), dtype),
        leaf_points=jnp.asarray(leaf_points, dtype),
        centers=tuple(centers),
        radii=tuple(radii),
        n_samples=m,
        leaf_size=leaf_size,
        n_leaves=n_leaves,
        n_levels=n_levels,
        fingerprint=points_fingerprint(pts),
        oriented=normals is not None,
    )


def default_capacity(tree: SampleTree, accuracy: float) -> int:
    """Open nodes kept per level and query: enough for the nodes within
    ρ/√ε + ρ of a point on an evenly sampled surface: 16·(1 + 1/√ε)²
    (the most open nodes of any level, measured on a sphere with 2^15–2^18
    samples and ε = 0.1–0.5, was 8.5–11 × (1 + 1/√ε)²), at least 8, at most
    the number of leaves."""
    eps = float(accuracy)
    if eps <= 0:
        return tree.n_leaves
    k = int(math.ceil(16.0 * (1.0 + 1.0 / math.sqrt(eps)) ** 2))
    return int(min(tree.n_leaves, max(8, k)))


def default_query_block(query_points, tree: SampleTree) -> int:
    """Queries per walk (host, from concrete points): the largest Q in
    32, 16, …, 2 for which the median block of Q Morton-consecutive query
    points fits in a ball of 1.5 × the median leaf radius, else 1.
    A block then spans about a leaf, so the union of its queries' open nodes
    stays near one query's and the capacity holds (measured on the cup at
    256² with 31k samples: Q = 32 ran 1.6× faster than Q = 16, Q = 64
    slower and less accurate, papers/jensen-buhler-2002.md); sparse queries
    (spacing ≫ leaves) walk one at a time."""
    q = np.asarray(query_points, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(tree.radii[0], dtype=np.float64)
    rad = rad[rad > 0]
    if q.shape[0] < 2 or rad.size == 0:
        return 1
    q = q[np.argsort(morton_codes(q), kind="stable")]
    leaf = float(np.median(rad))
    for qb in (32, 16, 8, 4, 2):
        nb = q.shape[0] // qb
        if nb == 0:
            continue
        blk = q[: nb * qb].reshape(nb, qb, 3)
        r = np.sqrt(((blk - blk.mean(1, keepdims=True)) ** 2).sum(-1)).max(1)
        if np.median(r) <= 1.5 * leaf:
            return qb
    return 1

