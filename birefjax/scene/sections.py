"""Config sections of a rendered scene: medium, mesh scene and light, camera,
render settings and a pencil beam.

Each section is a frozen dataclass whose fields are made with
:func:`birefjax.config.param` (doc, unit, range), so an experiment composes
its schema from them and the strict loader (:func:`birefjax.config.build`)
rejects bad values with one line naming the key. Besides the per-field
ranges, each section checks what is physical as a whole in ``validate``
(indices ≥ 1: a refractive index below 1 has no meaning for these
dielectrics; a camera whose eye sits on its look-at point or whose up vector
is parallel to the view direction has no image plane).

A pure schema: this module imports only the standard library and
:mod:`birefjax.config` (schemas load before JAX or numpy start); what needs
the library's physics (a :class:`~birefjax.medium.Medium` from
:class:`MediumConfig`, a crystal's dispersion range) is in
:mod:`birefjax.scene.build` (:func:`~birefjax.scene.build.build_medium`,
:func:`~birefjax.scene.build.check_render_config`).
"""

import dataclasses
import math
from typing import Literal

from ..config import ExperimentConfig, param, section

__all__ = [
    "BeamConfig",
    "CameraConfig",
    "MediumConfig",
    "RenderConfig",
    "SceneConfig",
    "SceneSections",
]

@dataclasses.dataclass(frozen=True)
class MediumConfig:
    """A homogeneous (possibly birefringent) scattering medium. Values given
    per band are tuples (one entry per RGB channel or spectral band); a single
    entry broadcasts."""

    sigma_a: tuple[float, ...] = param((0.014,), doc="absorption coefficient σa per band", unit="mm^-1", ge=0, nonempty=True)
    sigma_s: tuple[float, ...] = param((0.7,), doc="scattering coefficient σs per band", unit="mm^-1", ge=0, nonempty=True)
    g: float = param(0.0, doc="Henyey–Greenstein mean cosine", abs_lt=1)
    n_o: float = param(1.61, doc="ordinary refractive index (isotropic index when delta_n = 0)", ge=1)
    delta_n: float = param(0.03, doc="birefringence Δn = n_e − n_o (n_e = n_o + Δn must be ≥ 1)", gt=-1, lt=1)
    optic_axis: tuple[float, float, float] = param((0.0, 0.0, 1.0), doc="unit optic axis in world coordinates", unit_vector=True)
    n_outside: float = param(1.0, doc="index of the surrounding medium", ge=1)

    @property
    def n_e(self) -> float:
        """Extraordinary principal index n_e = n_o + Δn."""
        return self.n_o + self.delta_n

    def validate(self):
        if len(self.sigma_a) != len(self.sigma_s) and 1 not in (len(self.sigma_a), len(self.sigma_s)):
            return "sigma_s", f"has {len(self.sigma_s)} bands but sigma_a has {len(self.sigma_a)}"
        if not self.n_e >= 1:
            return "delta_n", f"n_e = n_o + delta_n = {self.n_e:g} must be >= 1"
        n = max(len(self.sigma_a), len(self.sigma_s))
        for i in range(n):
            a, s = self.sigma_a[min(i, len(self.sigma_a) - 1)], self.sigma_s[min(i, len(self.sigma_s) - 1)]
            if not a + s > 0:
                return "sigma_s", (f"sigma_a + sigma_s = 0 in band {i}: a medium that neither absorbs nor scatters "
                                   "has no subsurface transport (diffusion profiles are 0/0)")
        return None


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """The solid (a mesh file, or the procedural cup or sphere), one directional light, background."""

    mesh: str = param("", doc="OBJ/PLY/STL mesh file relative to the config; empty = the procedural solid named by shape")
    shape: str = param("cup", doc="procedural solid when mesh is empty: 'cup' (cup_* keys) or 'sphere' (an icosphere, sphere_* keys)")
    cup_height: float = param(60.0, doc="cup height", unit="mm", gt=0)
    cup_radius: float = param(30.0, doc="cup outer radius", unit="mm", gt=0)
    cup_wall: float = param(3.0, doc="wall thickness", unit="mm", gt=0)
    cup_base: float = param(4.0, doc="base thickness", unit="mm", gt=0)
    cup_segments: int = param(96, doc="facets around the axis", ge=8)
    cup_rings: int = param(16, doc="subdivisions of each wall along z", ge=1)
    sphere_radius: float = param(5.0, doc="sphere radius (shape = 'sphere')", unit="mm", gt=0)
    sphere_center: tuple[float, float, float] = param((0.0, 0.0, 0.0), doc="sphere centre (shape = 'sphere')", unit="mm")
    sphere_subdivisions: int = param(3, doc="icosphere subdivisions: 20·4^k triangles (shape = 'sphere')", ge=0, le=7)
    to_light: tuple[float, float, float] = param((0.45, -0.55, 0.70), doc="direction towards the directional light (normalised)")
    light_irradiance: tuple[float, ...] = param((1.0, 0.97, 0.92), doc="light irradiance normal to the beam, per RGB channel", unit="relative", ge=0, nonempty=True)
    light_angular_radius_deg: float = param(3.0, doc="angular radius of the light's disk in the specular reflection", unit="deg", gt=0, lt=45)
    background: tuple[float, float, float] = param((0.03, 0.03, 0.035), doc="environment radiance (RGB)", unit="relative", ge=0)

    def validate(self):
        if self.shape not in ("cup", "sphere"):
            return "shape", f"must be 'cup' or 'sphere', got {self.shape!r}"
        if self.cup_wall >= self.cup_radius:
            return "cup_wall", "must be smaller than cup_radius"
        if self.cup_base >= self.cup_height:
            return "cup_base", "must be smaller than cup_height"
        if sum(v * v for v in self.to_light) == 0:
            return "to_light", "must be nonzero"
        if len(self.light_irradiance) not in (1, 3):
            return "light_irradiance", "give 1 or 3 (RGB) values"
        return None


# Checks of a section that need the library's physics (a crystal's fitted
# wavelength range) are added by the module that has it
# (birefjax.scene.build, which birefjax.scene imports, so they are in place
# whenever a section is used); ``validate`` runs them after its own, so this
# schema stays standard-library only and imports nothing of the physics.
_ADDED_CHECKS: dict[type, list] = {}


def add_check(cls, check):
    """Run ``check(section) -> (key, message) | None`` in ``cls.validate``
    after the section's own checks (once per function)."""
    checks = _ADDED_CHECKS.setdefault(cls, [])
    if check not in checks:
        checks.append(check)
    return check


def run_added_checks(section):
    """The first problem the checks added to ``type(section)`` (or a class it
    derives from) report, or None."""
    for cls in type(section).__mro__:
        for check in _ADDED_CHECKS.get(cls, ()):
            problem = check(section)
            if problem:
                return problem
    return None


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _norm(a) -> float:
    return math.sqrt(sum(x * x for x in a))


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera."""

    eye: tuple[float, float, float] = param((0.0, -150.0, 95.0), doc="centre of projection", unit="mm")
    look_at: tuple[float, float, float] = param((0.0, 0.0, 24.0), doc="point on the optical axis", unit="mm")
    up: tuple[float, float, float] = param((0.0, 0.0, 1.0), doc="approximate up vector (not parallel to look_at − eye)")
    fov_deg: float = param(30.0, doc="vertical field of view", unit="deg", gt=0, lt=180)
    width: int = param(256, doc="image width", unit="px", ge=8)
    height: int = param(256, doc="image height", unit="px", ge=8)

    def validate(self):
        view = _sub(self.look_at, self.eye)
        dist = _norm(view)
        scale = max(_norm(self.eye), _norm(self.look_at), 1.0)
        if not dist > 1e-9 * scale:
            return "look_at", f"must differ from eye {list(self.eye)} (no view direction)"
        nu = _norm(self.up)
        if nu == 0:
            return "up", "must be nonzero"
        # |up × view| / (|up| |view|) = sin of the angle between them.
        cx = (self.up[1] * view[2] - self.up[2] * view[1], self.up[2] * view[0] - self.up[0] * view[2],
              self.up[0] * view[1] - self.up[1] * view[0])
        if _norm(cx) / (nu * dist) < 1e-6:
            return "up", f"must not be parallel to the view direction look_at − eye = {[round(v, 6) for v in view]}"
        return None


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Static render settings (birefjax.render.RenderSettings)."""

    samples_per_ray: int = param(8, doc="quadrature samples along each refracted view ray (no effect with planar entry: the σtc quadrature is exact there; converges at O(1/N) with mesh entry)", ge=1)
    profile: str = param("dipole", doc="diffusion profile name (birefjax.scatter registry)", nonempty=True)
    entry_distance: str = param("planar", doc="light entry distance: 'planar' (tangent plane) or 'mesh' (ray cast)")
    n_mesh_samples: int = param(0, doc="mesh sample points for the multiple-scattering gather; 0 = derived from the medium (spacing ≤ sample_spacing × ℓ′, ℓ′ = 1/σt′ smallest over channels, and with thickness = 'local' ≤ sample_spacing × wall_spacing × d on thin walls; birefjax.scene.density); a forced count coarser than that warns", ge=0)
    sample_spacing: float = param(0.5, doc="derived sample set: spacing √(area per sample) as a fraction of the reduced mean free path ℓ′ = 1/σt′ (Jensen & Buhler 2002 keep it below ℓ′)", gt=0)
    wall_spacing: float = param(0.5, doc="thin walls (thickness = 'local', derived count): on a face whose local thickness d along −n (one cast from its centroid) is below ℓ′/wall_spacing the spacing is sample_spacing × wall_spacing × d instead of × ℓ′ (a wall's T(r) peaks within ~d of the foot point); per face for the centroid set (thick faces keep theirs), the smallest face's for the stratified set; 0 = off (birefjax.scene.density)", ge=0)
    max_mesh_samples: int = param(1048576, doc="cap on the derived sample count (warns when the medium asks for more)", ge=16)
    sample_set: str = param("centroids", doc="'centroids' (each face cut into k² sub-triangles, their centroids: deterministic, F·k² points; forced count: k = max(1, round(√(n_mesh_samples/F))), so at least one per face: smaller requests give F points; derived: k = ⌈√(largest face area)/spacing⌉, finer per face on thin walls: wall_spacing) or 'stratified' (random, birefjax.geometry.sample_mesh)")
    gather: str = param("auto", doc="multiple-scattering gather: 'dense' (every pixel sums every lit sample), 'tree' (hierarchical, Jensen & Buhler 2002 §4: far sample clusters as one point; birefjax.render.gather_tree) or 'auto' (the tree from birefjax.render.gather.TREE_MIN_LIT_SAMPLES lit samples up, where it was measured faster)")
    gather_accuracy: float = param(0.2, doc="tree gather: ε of the far-cluster criterion ρ²/d_min² < ε (smaller: more accurate, slower; at most 1: a cluster as wide as its distance is no approximation)", gt=0, le=1)
    gather_query_block: int = param(0, doc="tree gather: shading points per walk (Morton-ordered blocks); 0 = chosen from the visible points' spacing and the tree's leaf size (birefjax.render.default_query_block)", ge=0)
    fresnel: str = param("exact", doc="o/e Fresnel split: 'exact' or 'projected'")
    thickness: str = param("semi_infinite", doc="multiple scattering through walls: 'semi_infinite' (the profile at the Euclidean distance, the seed's model) or 'local' (each sample's and pixel's wall thickness along −n; same-side pairs the slab pair's front R(r; d), pairs across a wall its back T; dense or tree gather: birefjax.render.gather.gather_walls, gather_walls_tree)")
    slab_profile: str = param("multipole", doc="slab pair of thickness = 'local' (birefjax.scatter.slab_profile_names(); 'multipole' = Donner & Jensen 2005)", nonempty=True)
    bounces: int = param(0, doc="light between surfaces: transport steps of the sample set's exitance to the samples it reaches (visibility through the BVH, birefjax.render.bounce); 0 = the light's irradiance only", ge=0)
    bounce_directions: int = param(32, doc="rays per sample for the light between surfaces (cosine-weighted, stratified; cast once per sample set)", ge=1)
    bounce_closure: bool = param(False, doc="with bounces >= 2: extend the bounce series by its geometric tail (ratio of the last two steps)")
    ballistic: bool = param(False, doc="the light's unscattered paths: the beam through a wall without scattering and its specular reflection at entry, entering the surfaces they reach (birefjax.render.ballistic)")
    single: bool = param(True, doc="render single scattering")
    multiple: bool = param(True, doc="render multiple scattering")
    specular: bool = param(True, doc="render the specular reflection")
    block: int = param(2048, doc="pixels per block in the per-pixel passes (memory bound)", ge=64)
    fast_compile: bool = param(False, doc="compile the shading stage without LLVM optimisation (small images: compile dominates; same results to rounding)")
    check_recompile: bool = param(True, doc="re-render with new material values and record that nothing recompiled")
    color: Literal["rgb", "spectral"] = param("rgb", doc="'rgb' (channels = the medium's 1 or 3 values, grey or RGB) or 'spectral' (bands with per-band indices; EXR/PNG in linear sRGB from the bands)")
    bands: int = param(8, doc="spectral: number of wavelength bands, evenly spaced over range_nm, ends included (≥ 6: the CIE conversion resamples the CMFs with a 6-point interpolant)", ge=6)
    range_nm: tuple[float, float] = param((400.0, 700.0), doc="spectral: first and last band centre", unit="nm", gt=0)
    dispersion: str = param("none", doc="spectral: 'none' (same n_o, Δn in every band) or a crystal of birefjax.materials ('calcite', 'quartz', 'sapphire') whose dispersion is used", nonempty=True)
    dispersion_mode: Literal["crystal", "shape"] = param("shape", doc="spectral with a crystal: 'crystal' = the crystal's own Sellmeier indices (medium.n_o, delta_n unused); 'shape' = medium.n_o, delta_n hold at reference_nm and follow the crystal's dispersion (n_o shifted, Δn scaled)")
    reference_nm: float = param(589.3, doc="spectral, dispersion_mode = 'shape': wavelength at which medium.n_o and delta_n are given", unit="nm", gt=0)
    light_spectrum: Literal["d65", "equal_energy"] = param("d65", doc="spectral: the light's spectrum ('d65' = CIE D65, 'equal_energy' = CIE E), normalised so a white has Y = 1; scene.light_irradiance (1 value) scales it")

    def validate(self):
        if self.entry_distance not in ("planar", "mesh"):
            return "entry_distance", "must be 'planar' or 'mesh'"
        if self.sample_set not in ("centroids", "stratified"):
            return "sample_set", "must be 'centroids' or 'stratified'"
        if self.fresnel not in ("exact", "projected"):
            return "fresnel", "must be 'exact' or 'projected'"
        if 0 < self.n_mesh_samples < 16:
            return "n_mesh_samples", f"must be 0 (derived from the medium) or >= 16, got {self.n_mesh_samples}"
        if self.gather not in ("dense", "tree", "auto"):
            return "gather", "must be 'dense', 'tree' or 'auto'"
        if self.thickness not in ("semi_infinite", "local"):
            return "thickness", f"must be 'semi_infinite' or 'local', got {self.thickness!r}"
        if self.color == "rgb":
            if self.dispersion != "none":
                return "dispersion", "needs render.color = 'spectral' (RGB channels have no wavelengths)"
            return None
        lo, hi = self.range_nm
        if not hi > lo:
            return "range_nm", f"must be increasing, got {list(self.range_nm)}"
        return run_added_checks(self)


@dataclasses.dataclass(frozen=True)
class BeamConfig:
    """A pencil beam on a flat slab and the surface map around it."""

    incidence_deg: float = param(45.0, doc="beam incidence angle from the normal (in the x–z plane)", unit="deg", ge=0, lt=90)
    half_width_mm: float = param(4.0, doc="half width of the square surface map", unit="mm", gt=0)
    pixels: int = param(48, doc="map pixels per side", ge=4)


@dataclasses.dataclass(frozen=True)
class SceneSections(ExperimentConfig):
    """Top-level config of a rendered mesh scene: ``[medium]``, ``[scene]``,
    ``[camera]``, ``[render]``; experiments subclass it to add sections.
    Checks the medium's band counts against the colour mode."""

    medium: MediumConfig = section(MediumConfig)
    scene: SceneConfig = section(SceneConfig)
    camera: CameraConfig = section(CameraConfig)
    render: RenderConfig = section(RenderConfig)

    def validate(self):
        m, r = self.medium, self.render
        if r.color == "spectral":
            for key in ("sigma_a", "sigma_s"):
                k = len(getattr(m, key))
                if k not in (1, 3, r.bands):
                    return f"medium.{key}", (f"give 1, 3 (RGB, interpolated linearly in λ between the R, G, B primary wavelengths of birefjax.render.spectral) or {r.bands} "
                                             f"(one per band) values in spectral mode, got {k}")
            if len(self.scene.light_irradiance) != 1:
                return "scene.light_irradiance", "give 1 value (a scale) in spectral mode: the light's spectrum is render.light_spectrum"
        else:
            for key in ("sigma_a", "sigma_s"):
                k = len(getattr(m, key))
                if k not in (1, 3):
                    return f"medium.{key}", f"give 1 (grey) or 3 (RGB) values in rgb mode, got {k} (per-band values need render.color = 'spectral')"
        return None
