"""Static render settings: which terms are traced, loop counts, model names.

:class:`RenderSettings` is a frozen, hashable dataclass handed to jitted
entry points as a *static* argument: changing it recompiles by design (it
changes what is computed and the shapes), while material values live in the
traced :class:`~birefjax.medium.Medium` and never recompile.

A term that is switched off is not traced at all: its Python branch is
skipped while tracing, so the compiled program has no e-ray work when
``single_e`` is False and no gather when ``multiple`` is False
(tests/render/test_settings.py counts the traced e-ray calls and compares
jaxpr sizes).
"""

import dataclasses
from typing import Literal


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """What to compute, and how finely.

    - ``single_o``: single scattering along the ordinary refracted view ray.
    - ``single_e``: single scattering along the extraordinary refracted view
      ray (off ⇒ no e-ray refraction, Fresnel split or marching is traced;
      :meth:`for_medium` switches it off when Δn = 0).
    - ``multiple``: multiple scattering gathered over the mesh sample set.
    - ``specular``: Fresnel-weighted mirror reflection of the environment.
    - ``samples_per_ray``: N quadrature samples along each refracted ray.
      With ``entry_distance="planar"`` the σtc-quantile rule is exact for
      every N (the weight is constant on a flat boundary), so N changes
      nothing there by design; it matters for ``"mesh"`` entry, which
      converges at O(1/N) (tests/render/test_single_samples.py).
    - ``profile``: name of the diffusion profile in the one profile registry,
      ``birefjax.scatter.profile_names()`` (``"dipole"`` = Jensen et al.
      2001); an unknown name raises :class:`birefjax.errors.InputError`.
    - ``entry_distance``: ``"planar"`` (Jensen's refracted planar estimate)
      or ``"mesh"`` (ray cast from each sample towards the light; also adds
      the light that enters through the back face of the wall under a point,
      single-scattering transmission, :func:`birefjax.render.single.wall_behind`).
    - ``n_mesh_samples``: the sample count the config asked for (0 = derived
      from the medium), a record only: the renderer never reads it. The
      gather runs over ``Scene.samples``, whose size is decided where the set
      is built (:func:`birefjax.scene.build_samples`, spacing from ℓ′ = 1/σt′:
      :mod:`birefjax.scene.density`). Being static, a different value splits
      the compile cache.
    - ``fresnel``: o/e energy split, ``"exact"`` boundary solve or the cheap
      ``"projected"`` model (``birefjax.optics.fresnel_split`` methods).
    - ``footprint``: spread each sample's profile over its area, energy
      kept (:func:`birefjax.render.stages.footprint_profile`); off = the
      plain point sum.
    - ``gather``: ``"dense"`` (every shading point sums every lit sample,
      :func:`birefjax.render.gather_dipole` / :func:`birefjax.render.gather`),
      ``"tree"`` (:func:`birefjax.render.gather_tree`, Jensen & Buhler
      2002 §4: far clusters as one point, over the scene's
      ``sample_tree``, built once per sample set, with interaction lists
      built once per camera and light) or ``"auto"`` (default): the tree
      from :data:`birefjax.render.gather.TREE_MIN_LIT_SAMPLES` lit
      samples up, the dense gather below (the measured crossover,
      papers/jensen-buhler-2002.md, "Measured: tree vs dense"); resolved
      by :func:`birefjax.render.render_image` on the host.
    - ``gather_accuracy``: ε of the tree's far-field criterion ρ²/d_min² < ε
      (:mod:`birefjax.render.gather.tree`); unused by the dense gather.
    - ``gather_query_block``: shading points per tree walk (Morton-ordered
      blocks; ``gather_tree(query_block=)``); 0: chosen by
      :func:`birefjax.render.default_query_block` from the visible points
      and the tree (host, before the gather compiles). Unused by the dense gather.
    - ``thickness``: ``"semi_infinite"`` (default: every pair joined by the
      semi-infinite ``profile`` at the Euclidean distance, the seed's model)
      or ``"local"`` (walls of finite thickness, issue 25: each sample and
      shading point knows its wall thickness along −n,
      :func:`birefjax.geometry.local_thickness`; a pair on one side,
      n_i·n_j ≥ 0, takes the slab pair's front R(r; d), a pair across a
      wall, n_i·n_j < 0, its back T at the lateral offset;
      :func:`birefjax.render.gather.gather_walls`; with the tree,
      :func:`birefjax.render.gather.gather_walls_tree` over a tree ordered
      by position and normal, far clusters at their mean normal and
      thickness). ``"local"`` takes no footprint.
    - ``slab_profile``: the slab pair of ``thickness = "local"``
      (``birefjax.scatter.slab_profile_names()``; ``"multipole"`` = Donner
      & Jensen 2005); unused by ``"semi_infinite"``.
    - ``slab_eta_rows``: η rows of the slab pair's per-material table
      (:func:`birefjax.scatter.slab_eta_rows`; 0: every node of its η grid).
      :func:`birefjax.render.render_image` sets it from the samples'
      concrete η (the rows their range spans), so a re-render builds 2–3
      rows instead of 11; static (a new η range that spans more recompiles).
    - ``chunk_queries``, ``chunk_samples``: gather block sizes (memory bound).
      The renderer compiles its gather with YNNPACK fusion off
      (:func:`birefjax.render.gather_compiler_options`); on that path few
      query rows × whole sample rows (no scan) are fastest:
      ``birefjax.render.gather_dipole`` at 16 × whole rows ran 410 Mpair/s
      in float32 vs 85–90 for scanned blocks (papers/gao-xiao/rendering.md).
      Memory per block: chunk_queries × min(M, chunk_samples) values.
    - ``bounces``: light between surfaces (:mod:`birefjax.render.bounce`):
      the sample set's exitance, seen by the other samples through the BVH,
      enters again and is gathered; 0 (default) = only the light's own
      irradiance (the program of old, nothing of the bounce traced), n =
      n transport steps (the fixed-point iteration of E = E_light + 𝒯 M(E)).
    - ``bounce_directions``: rays per sample for the bounce (cosine-weighted,
      stratified; cast once per sample set, geometry only, cached on the host).
    - ``bounce_closure``: with ``bounces`` ≥ 2, the bounce series after its
      n steps extended by its geometric tail (the ratio of the last two
      steps' increments, :func:`birefjax.render.bounce.closed_series`);
      False (default): the n steps alone.
    - ``ballistic``: the directional light's unscattered paths
      (:mod:`birefjax.render.ballistic`): the beam through a wall without
      scattering and its specular reflection at entry, each entering the
      surface it reaches (added to the gather's light like the bounce
      light; with ``bounces`` > 0 it bounces too). False (default): nothing
      of it traced.
    """

    single_o: bool = True
    single_e: bool = True
    multiple: bool = True
    specular: bool = True
    samples_per_ray: int = 8
    profile: str = "dipole"
    entry_distance: Literal["planar", "mesh"] = "planar"
    n_mesh_samples: int = 8192
    fresnel: Literal["exact", "projected"] = "exact"
    footprint: bool = False
    gather: Literal["dense", "tree", "auto"] = "auto"
    gather_accuracy: float = 0.2
    gather_query_block: int = 0
    chunk_queries: int = 16
    chunk_samples: int = 65536
    thickness: Literal["semi_infinite", "local"] = "semi_infinite"
    slab_profile: str = "multipole"
    slab_eta_rows: int = 0
    bounces: int = 0
    bounce_directions: int = 32
    ballistic: bool = False
    bounce_closure: bool = False

    def __post_init__(self):
        if self.entry_distance not in ("planar", "mesh"):
            raise ValueError(f"entry_distance must be 'planar' or 'mesh', got {self.entry_distance!r}")
        if self.fresnel not in ("exact", "projected"):
            raise ValueError(f"fresnel must be 'exact' or 'projected', got {self.fresnel!r}")
        if self.gather not in ("dense", "tree", "auto"):
            raise ValueError(f"gather must be 'dense', 'tree' or 'auto', got {self.gather!r}")
        if not self.gather_accuracy > 0:
            raise ValueError(f"gather_accuracy must be > 0, got {self.gather_accuracy!r}")
        if self.gather_query_block < 0:
            raise ValueError(f"gather_query_block must be >= 0 (0: automatic), got {self.gather_query_block!r}")
        if self.bounces < 0 or self.bounce_directions < 1:
            raise ValueError(f"bounces must be >= 0 and bounce_directions >= 1, got {self.bounces!r}, {self.bounce_directions!r}")
        if self.samples_per_ray < 1 or self.n_mesh_samples < 0:
            raise ValueError("samples_per_ray must be >= 1 and n_mesh_samples >= 0")
        if self.thickness not in ("semi_infinite", "local"):
            raise ValueError(f"thickness must be 'semi_infinite' or 'local', got {self.thickness!r}")
        from ..scatter import profile, slab_profile

        profile(self.profile)  # the scatter registry is the one list of names
        slab_profile(self.slab_profile)

    @property
    def birefringent(self) -> bool:
        """True when any e-ray work is traced."""
        return self.single_e

    def for_medium(self, delta_n) -> "RenderSettings":
        """Same settings, with the e-ray term dropped when Δn == 0 (a Python
        float from the config: the decision is static). A tuple or concrete
        array of per-band Δn (spectral, dispersive) drops it only when every
        band has Δn == 0."""
        import numpy as np

        bire = bool(np.any(np.asarray(delta_n) != 0))
        return dataclasses.replace(self, single_e=self.single_e and bire)

    def replace(self, **kw) -> "RenderSettings":
        return dataclasses.replace(self, **kw)
