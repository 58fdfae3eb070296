r"""Sample density of the gather from the medium (Jensen & Buhler 2002, §3).

The point samples of the multiple-scattering gather stand for surface
patches; Jensen & Buhler (*A Rapid Hierarchical Rendering Technique for
Translucent Materials*, SIGGRAPH 2002, §3) keep their spacing below the mean
free path ℓ′ = 1/σt′, so the sum over samples resolves the profile's near
field and no sample shows as a spot. Here:

- **spacing** of a sample set: the side of the square with a sample's area,
  h_j = √A_j (for the centroid set A_j = A_f/k² on face f; for the
  stratified set A_j = A/N);
- **target**: h ≤ f · ℓ′_min, with f = ``render.sample_spacing`` (default ½)
  and ℓ′_min = 1/max_c σt′_c the smallest reduced mean free path over the
  medium's channels (σt′ = σa + σs(1 − g));
- **derived count** (``render.n_mesh_samples = 0``): the stratified set takes
  N = ⌈A/h²⌉ points; the centroid set cuts every face into k² congruent
  parts with k = ⌈√(max_f A_f)/h⌉, so even the largest face's parts meet
  the target (N = F k²).
- **thin walls** (``render.thickness = "local"``, ``render.wall_spacing``
  = c > 0, derived count): a wall's far-face profile T(r; d) peaks at the
  foot point with a width of order d (its few-scattered part ∝ 1/r), so
  where the local thickness d_f (one cast along −n from face f's centroid,
  :func:`birefjax.geometry.local_thickness`) is below ℓ′/c the face's
  spacing is h_f = f · c · d_f instead of f · ℓ′: h_f = f · min(ℓ′, c d_f).
  Per face (:func:`wall_subdivision`): the centroid set cuts face f into
  k_f = max(k, ⌈√A_f / h_f⌉)² parts, so faces of thick regions keep k;
  the stratified set (uniform in area) takes the smallest h_f everywhere.
  At c = ½ a wall of d ≥ 2ℓ′ is untouched (the cup's 3 mm wall, 2.1 ℓ′);
  the 1 ℓ* plate gets spacing ≤ d/4 (papers/thin-walls.md, "A sample
  density from the local thickness").

A forced count (``n_mesh_samples > 0``) whose largest spacing exceeds the
target raises a :class:`CoarseSamplesWarning`. For the seed material
(σa = 0.014, σs = 0.7 mm⁻¹, g = 0: ℓ′ = 1.40 mm) the target is 0.70 mm, about
2 samples per mm².
"""

import math
import warnings

import numpy as np

from .sections import MediumConfig

__all__ = ["CoarseSamplesWarning", "centroid_subdivision", "check_spacing", "reduced_mean_free_path", "spacing_target",
           "wall_spacing", "wall_subdivision"]


class CoarseSamplesWarning(UserWarning):
    """A forced sample count spaces the gather samples wider than the target."""


def reduced_mean_free_path(medium) -> float:
    """ℓ′_min = 1 / max over channels of σt′ = σa + σs(1 − g), mm.

    ``medium``: a :class:`~birefjax.scene.MediumConfig` (σa, σs tuples, g)
    or a :class:`birefjax.medium.Medium` (``sigma_t_prime``)."""
    if isinstance(medium, MediumConfig):
        sa, ss = np.asarray(medium.sigma_a, np.float64), np.asarray(medium.sigma_s, np.float64)
        st = sa + ss * (1.0 - float(medium.g))
    else:
        from ..medium import Medium

        if not isinstance(medium, Medium):
            raise TypeError(f"need a MediumConfig or a Medium, got {type(medium).__name__}")
        st = np.asarray(medium.sigma_t_prime, np.float64)
    smax = float(np.max(st))
    if not smax > 0:
        return math.inf  # no extinction: nothing to resolve
    return 1.0 / smax


def spacing_target(medium, fraction: float = 0.5) -> float:
    """Target sample spacing h = ``fraction`` · ℓ′_min, mm (module docstring)."""
    return float(fraction) * reduced_mean_free_path(medium)


def centroid_subdivision(face_areas, spacing: float) -> int:
    """k with √(max_f A_f)/k ≤ ``spacing``: k = ⌈√(max A_f)/h⌉ (at least 1)."""
    amax = float(np.max(np.asarray(face_areas, np.float64)))
    if not math.isfinite(spacing):
        return 1
    return max(1, math.ceil(math.sqrt(amax) / spacing * (1 - 1e-12)))


def wall_spacing(face_thickness, spacing: float, fraction: float, sample_spacing: float = 0.5):
    """``(F,)`` per-face target spacing h_f = min(``spacing``,
    ``sample_spacing`` · ``fraction`` · d_f), mm (module docstring, thin
    walls; ``spacing`` = f · ℓ′ the medium's target). ``face_thickness``
    (F,) mm, inf where the cast missed (no wall: ``spacing``);
    ``fraction`` = c ≤ 0 turns the wall rule off."""
    d = np.asarray(face_thickness, np.float64).reshape(-1)
    h = np.full(d.shape, float(spacing))
    if fraction > 0:
        wall = float(sample_spacing) * float(fraction) * np.where(np.isfinite(d) & (d > 0), d, np.inf)
        h = np.minimum(h, wall)
    return h


def wall_subdivision(face_areas, face_spacing, k_min: int = 1):
    """``(F,)`` per-face centroid subdivision k_f = max(``k_min``,
    ⌈√A_f / h_f⌉) for per-face target spacings ``face_spacing`` (mm;
    :func:`wall_spacing`): every face's parts meet its own target, and no
    face is cut coarser than ``k_min`` (the medium's uniform k)."""
    a = np.asarray(face_areas, np.float64).reshape(-1)
    h = np.asarray(face_spacing, np.float64).reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(np.isfinite(h) & (h > 0), np.ceil(np.sqrt(a) / h * (1 - 1e-12)), 1.0)
    return np.maximum(k, int(k_min)).astype(np.int64)


def check_spacing(areas, target: float, *, what: str = "render.n_mesh_samples") -> float:
    """Largest spacing √max A_j of a sample set (mm); warns
    (:class:`CoarseSamplesWarning`) when it exceeds ``target``."""
    h = math.sqrt(float(np.max(np.asarray(areas, np.float64))))
    if h > target * (1 + 1e-9):
        warnings.warn(
            f"{what}: gather samples up to {h:.3g} mm apart, coarser than the target {target:.3g} mm "
            f"(render.sample_spacing × ℓ′); single samples may show as spots (set {what} = 0 to derive the count from the medium)",
            CoarseSamplesWarning,
            stacklevel=3,
        )
    return h
