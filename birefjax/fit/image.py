r"""Fit the material from camera images of a known object (issue 28).

For images I_k (views k: camera, light; a known mesh) with per-pixel σ and
a forward model f_k(θ) of the whole image, the fit minimises

$$\chi^2(\theta) = \sum_k \sum_{p \in \text{mask}_k} \Big(\frac{s\,f_k(\theta)_p - I_{k,p}}{\sigma_{k,p}}\Big)^2$$

with optimistix (Levenberg–Marquardt by default) through the project's one
least-squares core (:func:`birefjax.fit.solve.solve_one`: unconstrained
parameters, log space for positive ones, forward-mode Jacobians of the few
free parameters, the SVD covariance of :func:`~birefjax.fit.solve.covariance_from_jacobian`,
the χ² adequacy test), so the :class:`ImageFitResult` is a
:class:`~birefjax.fit.FitResult` with the same contract as ``fit_profile``'s
(values, stderr, covariance, correlation, ``adequate``, ``success``) plus the
per-image model and normalised residual maps and ``warnings``. ``s`` is the
``exposure`` (1 unless freed: data in other units than the renderer's
radiance per unit light irradiance).

**The forward model.** :func:`birefjax.render.render_image` returns numpy;
the fit needs the image as a traced function of the medium. A
:class:`RendererView` holds what depends on geometry only, computed once on
the host as ``render_image`` does it (the shared helpers
:func:`birefjax.render.stages.primary_visibility`,
:func:`~birefjax.render.stages.compact_indices`,
:func:`~birefjax.render.stages.irradiance_stage`,
:func:`birefjax.render.image.gather_inputs`: visibility, the lit-sample
subset, the tree's interaction lists), and its :meth:`RendererView.render`
runs the material-dependent stages (:func:`~birefjax.render.stages.shade_surface`,
:func:`~birefjax.render.stages.multiple_scattering`) for a traced medium.
``terms`` choose which rendered components model the data: the default
:data:`ALL_TERMS` is ``render_image``'s ``total`` (a photograph: specular
and background included); a view of the mesh Monte Carlo
(:mod:`birefjax.render.truth`) has no specular and no background, fit it
with :data:`SUBSURFACE_TERMS` = ``("single_o", "single_e", "multiple")``.

**Another forward model** (``forward=``): anything with a method
``render(medium) -> (H, W, ch)`` traceable in the medium's values (the
:class:`ImageModel` protocol), e.g. the perturbation Monte Carlo replay of
the mesh walk, :class:`birefjax.montecarlo.replay.ReplayImageModel`
(transport-exact for its mesh and light). A model with a
``variance(medium)`` has it added to σ² (``model_variance``: a second solve
from the first fit's parameters with σ² = σ_data² + s²V(θ̂₁), same program).
The renderer model takes the render settings as they are, walls of finite
thickness (``thickness = "local"``: the slab pair's η rows set from the
samples' concrete η, as :func:`birefjax.render.render_image` does), light
between surfaces (``bounces > 0``, :mod:`birefjax.render.bounce`) and the
light's unscattered paths (``ballistic``, :mod:`birefjax.render.ballistic`)
included: each traced in the material, its rays, landing samples and
interaction lists fixed on the host.

**One compile.** The whole solve (start → LM steps → Jacobian, covariance)
is one program from the library's keyed cache
(:func:`birefjax.cache.compile_cached`, through
:func:`birefjax.render.image.compile_stage`), keyed on the static parts and the
arrays' shapes: a new image, σ, mask, start or fixed value of the same
views never recompiles (tests/fit/test_fit_image.py counts the cache misses).
``loop="host"`` (the default for the renderer with walls, light between
surfaces or the ballistic light) compiles the model and its Jacobian as two
programs of the same cache instead and takes the Levenberg–Marquardt steps
on the host (:mod:`birefjax.fit.hostloop`): optimistix's one program holds
the model in several places, which for the accurate setting did not finish
compiling (``papers/fit-image.md``).

**Parameters.** ``sigma_a``, ``sigma_s_prime`` per channel of the medium
(names ``sigma_a[i]`` when the medium has several channels: RGB or spectral
bands; ``"sigma_a"`` in ``free`` frees every channel), and the shared
scalars ``g``, ``eta`` (= n_o/n_outside), ``delta_n`` and ``exposure``.
Values neither free nor in ``fixed`` are the scene medium's, as they are
(σs = σs′/(1 − g) is recomputed only when σs′ or g is a parameter).

**σ** (``sigma``): per-pixel σ (an array of the image's shape, or a scalar),
a :class:`DetectorNoise` (Poisson with a gain, read noise, dark frame,
saturation mask: :func:`birefjax.fit.spot_image.calibrate_frame`, the beam-spot
loader's calibration), or None (relative weights 1/|I|, covariance scaled
by χ²_red, no adequacy test).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Protocol, runtime_checkable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from birefjax.errors import InputError

from .params import ParamSpec, Transform, make_spec
from .solve import (
    FitResult,
    SolveSettings,
    data_weights,
    default_tolerances,
    finalize,
    solve_one,
)

__all__ = ["ALL_TERMS", "SUBSURFACE_TERMS", "CHANNEL_PARAMS", "SCALAR_PARAMS", "ImageModel", "RendererView",
           "DetectorNoise", "ImageFitResult", "renderer_view", "medium_from_params", "medium_parameters", "parameter_names", "fit_image",
           "fit_image_compiles"]

# sigma_scaling = "model": the ratio model/data that scales σ² is clipped to this range (a pixel whose data are
# near 0 would otherwise get a σ of 0 or ∞)
SIGMA_RATIO_CLIP = (0.05, 20.0)
ALL_TERMS = ("specular", "single_o", "single_e", "multiple", "background")
SUBSURFACE_TERMS = ("single_o", "single_e", "multiple")
CHANNEL_PARAMS = ("sigma_a", "sigma_s_prime")
SCALAR_PARAMS = ("g", "eta", "delta_n", "exposure")


@runtime_checkable
class ImageModel(Protocol):
    """A forward model of one image: ``render(medium) -> jnp.ndarray (H, W, ch)``.

    ``medium`` is a :class:`birefjax.medium.Medium` whose values are traced
    (σa, σs, g, n_o, Δn, of the channel shape of the scene's medium); the
    result must be traceable in them (``jax.jvp`` through it gives the
    Jacobian). An ``equinox.Module`` is passed into the compiled solve as an
    argument (its arrays traced: a new instance with arrays of the same
    shapes reuses the compile); any other object is a static, hashable part
    of the program (one compile per instance). :class:`RendererView` is the
    renderer's; a replay of the mesh walk is another.
    """

    def render(self, medium) -> jnp.ndarray: ...


class RendererView(eqx.Module):
    """The renderer's image of one view as a traced function of the medium.

    Geometry-only parts fixed on the host (:func:`renderer_view`): the
    visible pixels' points ``x``, normals ``n``, view directions ``d``, shadow
    flags ``lit`` (padded to the block), their flat pixel indices ``idx``,
    the gather's scene, irradiance and interaction lists. ``render(medium)``
    runs the shading and the gather for ``medium`` and sums ``terms``.
    """

    scene: object
    gather_scene: object
    gather_irradiance: object
    plan: object
    x: jax.Array
    n: jax.Array
    d: jax.Array
    lit: jax.Array
    idx: jax.Array
    visible: jax.Array  # (H, W) bool: the object's pixels
    settings: object = eqx.field(static=True)
    terms: tuple = eqx.field(static=True)
    shape: tuple = eqx.field(static=True)  # (H, W, ch)
    n_valid: int = eqx.field(static=True)
    walls: tuple = ()  # thickness = "local": the shading points' (normals, local wall thickness), else ()
    bounce: tuple | None = None  # bounces > 0: (scene, geometry, interaction lists, E_lit)
    bounce_settings: object = eqx.field(static=True, default=None)
    ballistic: tuple | None = None  # settings.ballistic: (collimated geometry, sample areas, E_lit)
    extra_subset: jax.Array | None = None  # the dense gather's lit subset of the samples (bounce / ballistic light), or None

    def render(self, medium) -> jnp.ndarray:
        from birefjax.render.stages import multiple_scattering, shade_surface

        sc = eqx.tree_at(lambda s: s.medium, self.scene, medium)
        sh = shade_surface(sc, self.settings, self.x, self.n, self.d, self.lit)
        vals = jnp.zeros_like(sh.specular)
        for t in ("specular", "single_o", "single_e"):
            if t in self.terms:
                vals = vals + getattr(sh, t)
        if "multiple" in self.terms:
            gsc = eqx.tree_at(lambda s: s.medium, self.gather_scene, medium)
            E_b = None
            if self.ballistic is not None:  # the light's unscattered paths, traced in the material (render.ballistic)
                from birefjax.render.ballistic import collimated_light

                cgeom, areas, E_lit = self.ballistic
                E_b = collimated_light(medium, cgeom, E_lit, areas)[0]
            if self.bounce is not None:  # light between surfaces, traced in the material (render.bounce)
                from birefjax.render.bounce import bounce_irradiance

                bsc, geom, bplan, E_lit = self.bounce
                bsc = eqx.tree_at(lambda s: s.medium, bsc, medium)
                E_b = bounce_irradiance(bsc, self.bounce_settings, E_lit, geom, plan=bplan, E_extra=E_b)
            if E_b is not None and self.extra_subset is not None:
                E_b = E_b[self.extra_subset]
            vals = vals + multiple_scattering(gsc, self.settings, self.x, sh.exit_law, self.gather_irradiance, *self.walls,
                                              plan=self.plan, E_bounce=E_b)
        H, W, ch = self.shape
        img = jnp.zeros((H * W, ch), vals.dtype).at[self.idx].set(vals[: self.n_valid].reshape(self.n_valid, ch))
        if "background" in self.terms:
            bg = jnp.broadcast_to(jnp.asarray(self.scene.background, vals.dtype), (ch,))
            img = img + jnp.where(self.visible.reshape(-1, 1), 0.0, bg)
        return img.reshape(H, W, ch)


def renderer_view(scene, settings, *, terms=ALL_TERMS, block: int = 2048, visibility=None, irradiance=None) -> RendererView:
    """The :class:`RendererView` of ``scene`` (a :class:`birefjax.render.Scene`)
    under ``settings`` (a :class:`birefjax.render.RenderSettings`), host
    preparation as in :func:`birefjax.render.render_image` (``visibility``,
    ``irradiance``: reuse that function's outputs). ``terms``: a subset of
    :data:`ALL_TERMS`; a term whose stage ``settings`` switches off is 0
    and left out (as in ``render_image``'s ``total``); the multiple-scattering stage is traced only when
    ``"multiple"`` is in ``terms``."""
    from birefjax.render.image import compile_stage, gather_inputs
    from birefjax.render.stages import (
        compact_indices,
        irradiance_stage,
        primary_visibility,
    )

    terms = tuple(terms)
    bad = [t for t in terms if t not in ALL_TERMS]
    if bad or not terms:
        raise InputError(f"terms must be a non-empty subset of {', '.join(ALL_TERMS)}, got {list(terms)}", key="terms")
    # a term whose stage the settings switch off is 0 (as in render_image's total): left out
    terms = tuple(t for t in terms if t == "background" or getattr(settings, t))
    if not terms:
        raise InputError("every term asked for is off in the render settings", key="terms")
    # static: the stages the data need (the e-ray switch stays: it is the birefringent boundary of every term)
    settings = settings.replace(specular="specular" in terms, multiple="multiple" in terms)
    cam = scene.camera
    if visibility is None:
        call, _ = compile_stage(primary_visibility, scene.bvh, cam, scene.light.to_light, block=block)
        visibility = jax.block_until_ready(call())
    vis = visibility
    idx, n_valid = compact_indices(vis.mask, block)
    if n_valid == 0:
        raise InputError("the object covers no pixel of this camera (check the camera and the mesh)", key="camera")
    j = jnp.asarray(idx)
    x, n, d, lit = vis.point[j], vis.normal[j], vis.direction[j], vis.lit[j]
    gscene, girr, plan, walls, bounce, bst, ball, sub = None, None, None, (), None, None, None, None
    if settings.multiple:  # as render_image: walls, light between surfaces, the gather's inputs (geometry only)
        from birefjax.render.gather import lit_samples

        if irradiance is None:
            call, _ = compile_stage(irradiance_stage, scene)
            irradiance = jax.block_until_ready(call())
        if settings.thickness == "local":  # the wall gather is dense only; one cast per sample and per pixel
            from birefjax.render.image import local_walls

            settings = settings.replace(gather="dense") if settings.gather == "auto" else settings
            scene, walls = local_walls(scene, x, n)
        reach = None  # the samples the light between surfaces can reach (geometry only): they count as lit
        E_c = None
        if settings.ballistic:  # the light's unscattered paths: geometry at the medium's concrete n_o (render_image's)
            from birefjax.render.ballistic import collimated_geometry
            from birefjax.render.image import ballistic_light

            E_c = ballistic_light(scene, irradiance)[0]  # at the scene's medium: which samples it reaches
            m = scene.medium
            eta = float(np.reshape(np.asarray(m.n_o), -1)[0] / np.reshape(np.asarray(m.n_outside), -1)[0])
            cgeom = collimated_geometry(scene.bvh, scene.samples, scene.light.to_light, eta)  # cached: ballistic_light's
            ball = (cgeom, scene.samples.areas, irradiance)
            reach = lit_samples(E_c)
        if settings.bounces:
            from birefjax.render.image import bounce_inputs

            bsc, bst, geom, bplan = bounce_inputs(scene, settings, irradiance, E_extra=E_c)
            receives = np.asarray(geom.receives)
            reach = receives if reach is None else reach | receives
            bounce = (bsc, geom._replace(receives=None), bplan, irradiance)
        E_b = None if reach is None else jnp.asarray(reach[:, None], irradiance.dtype)
        settings, gscene, girr, plan, _ = gather_inputs(scene, settings, x, n_valid, irradiance, E_bounce=E_b)
        if reach is not None:
            active = lit_samples(irradiance) | reach
            if settings.gather != "tree" and not active.all():  # the dense gather's lit subset (gather_inputs)
                sub = jnp.asarray(np.flatnonzero(active).astype(np.int32))
        if settings.thickness == "local":  # as render_image: the η rows of the slab pair's table these samples' η span
            from birefjax.render.stages import gather_boundary
            from birefjax.scatter import slab_eta_rows

            call, _ = compile_stage(gather_boundary, gscene, settings, girr.shape[1:])
            settings = settings.replace(slab_eta_rows=slab_eta_rows(settings.slab_profile, np.asarray(call()[2])))
    ch = jnp.broadcast_shapes(scene.medium.channel_shape, jnp.shape(scene.light.irradiance))
    ch = int(np.prod(ch)) if ch else 1
    return RendererView(scene=scene, gather_scene=gscene, gather_irradiance=girr, plan=plan, x=x, n=n, d=d, lit=lit,
                        idx=jnp.asarray(idx[:n_valid]), visible=jnp.asarray(np.asarray(vis.mask).reshape(cam.height, cam.width)),
                        walls=walls, bounce=bounce, bounce_settings=bst, ballistic=ball, extra_subset=sub, settings=settings, terms=terms,
                        shape=(cam.height, cam.width, ch), n_valid=int(n_valid))


@dataclasses.dataclass(frozen=True)
class DetectorNoise:
    """σ of a camera frame from the detector's noise model (the beam-spot
    loader's: :func:`birefjax.fit.spot_image.calibrate_frame`): the data are
    (I − dark − dark_level)/scale, σ² = (max(G s, 1)/G² + σ_read²)/scale²
    (Poisson with ``gain`` G counts per file unit, read noise in file units),
    pixels at or above ``saturation`` (stored value or dark) masked.
    ``dark``: an array broadcast to the image, or None."""

    gain: float
    read_noise: float = 0.0
    dark: object = None
    dark_level: float = 0.0
    saturation: float | None = None
    scale: float = 1.0

    def calibrate(self, image, path=None):
        """``(data, σ, usable)`` of ``image`` (numpy)."""
        from .spot_image import calibrate_frame

        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"DetectorNoise.scale must be finite and > 0, got {self.scale}", path=path)
        sig, usable, err, _, _ = calibrate_frame(image, self.dark, dark_level=self.dark_level, saturation=self.saturation,
                                                 noise="poisson", gain=self.gain, read_noise=self.read_noise, path=path)
        return sig / self.scale, err / self.scale, usable


@dataclasses.dataclass(repr=False)
class ImageFitResult(FitResult):
    """:class:`~birefjax.fit.FitResult` of an image fit, plus per image
    (lists, one entry per view): ``data``, ``model_images`` (the fitted
    model, ``(H, W, ch)``, exposure applied), ``sigma_images``, ``masks``
    (the fitted pixels), and ``warnings`` (identifiability, adequacy,
    success, in words), ``names`` (the views), ``channels`` (the medium's)."""

    data: list = dataclasses.field(default_factory=list)
    model_images: list = dataclasses.field(default_factory=list)
    sigma_images: list = dataclasses.field(default_factory=list)
    masks: list = dataclasses.field(default_factory=list)
    warnings: list = dataclasses.field(default_factory=list)
    names: list = dataclasses.field(default_factory=list)
    channels: int = 1
    compile_s: float = 0.0
    setup_s: float = 0.0
    model_variance: bool = False
    sigma_scaling: str = "data"  # "model": σ² scaled to the model (fit_image's sigma_scaling)
    loop: str = "device"  # "host": LM steps on the host over the compiled model and Jacobian (fit_image's loop)
    model_runs: int = 0  # host loop: runs of the model program (trial points)
    jacobian_runs: int = 0  # host loop: runs of the Jacobian program (accepted points and the final covariance)

    def normalised_residuals(self, k: int = 0):
        """(data − model)/σ of view ``k`` (NaN off the fitted pixels)."""
        z = (self.data[k] - self.model_images[k]) / self.sigma_images[k]
        return np.where(self.masks[k], z, np.nan)

    def channel_values(self, name: str) -> np.ndarray:
        """``(channels,)`` fitted (or fixed) values of a per-channel parameter."""
        if self.channels == 1:
            return np.array([self.params[name]])
        return np.array([self.params[f"{name}[{i}]"] for i in range(self.channels)])

    def summary(self) -> dict:
        out = super().summary()
        out["warnings"] = list(self.warnings)
        out["views"] = list(self.names)
        out["fitted_pixels"] = [int(np.sum(m)) for m in self.masks]
        out["compile_s"] = self.compile_s
        out["setup_s"] = self.setup_s
        out["model_variance"] = self.model_variance
        out["loop"] = self.loop
        out["sigma_scaling"] = self.sigma_scaling
        out["model_runs"] = self.model_runs
        out["jacobian_runs"] = self.jacobian_runs
        return out


# ---------------------------------------------------------------------------
# Parameters ↔ medium
# ---------------------------------------------------------------------------


def _n_channels(medium) -> int:
    shp = jnp.broadcast_shapes(jnp.shape(medium.sigma_a), jnp.shape(medium.sigma_s))
    return int(np.prod(shp)) if shp else 1


def parameter_names(n_channels: int) -> tuple:
    """Every parameter name of an image fit of a medium with ``n_channels``:
    ``sigma_a``, ``sigma_s_prime`` (``[i]`` per channel when more than one),
    then :data:`SCALAR_PARAMS`."""
    per = [q if n_channels == 1 else f"{q}[{i}]" for q in CHANNEL_PARAMS for i in range(n_channels)]
    return tuple(per) + SCALAR_PARAMS


def _expand(name: str, n_channels: int) -> list:
    """A user name → parameter names (``"sigma_a"`` → every channel's)."""
    if name in CHANNEL_PARAMS and n_channels > 1:
        return [f"{name}[{i}]" for i in range(n_channels)]
    return [name]


def _expand_values(values: dict | None, n_channels: int, key: str) -> dict:
    """``{user name: scalar or per-channel sequence}`` → ``{parameter name: float}``."""
    out = {}
    names = parameter_names(n_channels)
    for k, v in dict(values or {}).items():
        targets = _expand(k, n_channels)
        if any(t not in names for t in targets):
            raise InputError(f"unknown image-fit parameter {k!r}; parameters: {', '.join(names)}", key=key)
        arr = np.atleast_1d(np.asarray(v, np.float64))
        if arr.size not in (1, len(targets)):
            raise InputError(f"{k}: give 1 or {len(targets)} values, got {arr.size}", key=f"{key}.{k}")
        for i, t in enumerate(targets):
            out[t] = float(arr[min(i, arr.size - 1)])
    return out


def _channel_vector(params: dict, q: str, base, n_channels: int):
    """(ch,) values of ``q`` with the channels given in ``params`` replaced."""
    base = jnp.broadcast_to(base, (n_channels,)) if n_channels > 1 else jnp.reshape(base, (-1,))[:1]
    names = _expand(q, n_channels)
    vals = [params[nm].astype(base.dtype) if nm in params else base[i] for i, nm in enumerate(names)]
    return jnp.stack(vals)


def medium_from_params(params: dict, base):
    """The medium of the parameters ``params`` (traced; names of
    :func:`parameter_names`), the others from ``base`` as they are.

    σs′ → σs = σs′/(1 − g) (Jensen et al. 2001 §2) when σs′ or g is given;
    ``eta`` → n_o = η · n_outside; ``delta_n`` as is; ``exposure`` is the
    fit's, not the medium's."""
    nch = _n_channels(base)
    med = base
    shp = jnp.broadcast_shapes(jnp.shape(base.sigma_a), jnp.shape(base.sigma_s))
    dt = base.sigma_a.dtype

    def shaped(v):
        return jnp.reshape(v, shp).astype(dt)

    if any(nm in params for nm in _expand("sigma_a", nch)):
        med = eqx.tree_at(lambda m: m.sigma_a, med, shaped(_channel_vector(params, "sigma_a", base.sigma_a, nch)))
    has_ssp = any(nm in params for nm in _expand("sigma_s_prime", nch))
    if has_ssp or "g" in params:
        g_new = params["g"].astype(dt) if "g" in params else base.g
        ssp = _channel_vector(params, "sigma_s_prime", base.sigma_s * (1 - base.g), nch)
        sigma_s = shaped(ssp) / (1 - g_new)
        med = eqx.tree_at(lambda m: m.sigma_s, med, jnp.broadcast_to(sigma_s, jnp.shape(sigma_s)).astype(dt))
        if "g" in params:
            med = eqx.tree_at(lambda m: m.g, med, jnp.broadcast_to(g_new, jnp.shape(base.g)).astype(dt))
    if "eta" in params:
        n_o = params["eta"].astype(dt) * base.n_outside
        med = eqx.tree_at(lambda m: m.n_o, med, jnp.broadcast_to(n_o, jnp.shape(base.n_o)).astype(dt))
    if "delta_n" in params:
        med = eqx.tree_at(lambda m: m.delta_n, med, jnp.broadcast_to(params["delta_n"].astype(dt), jnp.shape(base.delta_n)))
    return med


def medium_parameters(medium) -> dict:
    """Every image-fit parameter's value in ``medium`` (floats, names of
    :func:`parameter_names`; ``exposure`` 1): the truth of a synthetic image."""
    return _base_values(medium, _n_channels(medium))


def _base_values(base, n_channels: int) -> dict:
    """Every parameter's value in the medium ``base`` (floats)."""
    sa = np.broadcast_to(np.asarray(base.sigma_a, np.float64), (n_channels,)) if n_channels > 1 else np.ravel(np.asarray(base.sigma_a, np.float64))[:1]
    ssp_full = np.asarray(base.sigma_s * (1 - base.g), np.float64)
    ssp = np.broadcast_to(ssp_full, (n_channels,)) if n_channels > 1 else np.ravel(ssp_full)[:1]
    out = {}
    for q, v in (("sigma_a", sa), ("sigma_s_prime", ssp)):
        for i, nm in enumerate(_expand(q, n_channels)):
            out[nm] = float(v[i])
    out["g"] = float(np.ravel(np.asarray(base.g, np.float64))[0])
    out["eta"] = float(np.ravel(np.asarray(base.n_o / base.n_outside, np.float64))[0])
    out["delta_n"] = float(np.ravel(np.asarray(base.delta_n, np.float64))[0])
    out["exposure"] = 1.0
    return out


def _check_scalar_free(base, free) -> None:
    """A shared scalar freed where the medium has per-band values (dispersion) is refused."""
    for nm, field in (("g", "g"), ("eta", "n_o"), ("delta_n", "delta_n")):
        if nm in free:
            v = np.ravel(np.asarray(getattr(base, field)))
            if v.size > 1 and not np.all(v == v[0]):
                raise InputError(f"{nm} is a shared scalar in the image fit, but the medium's {field} differs between bands "
                                 "(dispersion): fix it", key="free")


# ---------------------------------------------------------------------------
# The compiled solve
# ---------------------------------------------------------------------------


def _render_all(params: dict, x):
    """All views' images for ``params``, flattened and concatenated."""
    base, forwards = x
    med = medium_from_params(params, base)
    s = params.get("exposure", 1.0)
    return jnp.concatenate([jnp.ravel(f.render(med)) * s for f in forwards])


def _predict(params: dict, x, *, free: tuple):
    """:func:`_render_all` with a derivative rule that forms the Jacobian
    columns of the ``free`` parameters on the primal side (``jax.jacfwd``:
    one batched tangent pass) and applies them as a matrix.

    optimistix builds its Gauss–Newton operator with ``jax.linearize``, which
    keeps every intermediate of the forward pass that the tangent map needs:
    for the renderer that is each (pixel, sample) pair of the gather, 39 GB
    at 256² px. With this rule the only residual kept is J (n × p)."""
    keep = {k: v for k, v in params.items() if k not in free}
    dyn, stat = eqx.partition(x, eqx.is_array)  # arrays in as arguments: a custom_jvp closing over tracers breaks AOT calls

    def f(fp, kp, xd):
        return _render_all({**kp, **fp}, eqx.combine(xd, stat))

    g = jax.custom_jvp(f)

    @g.defjvp
    def _jvp(primals, tangents):  # derivatives in the free parameters only (the fit never differentiates the rest)
        fp, kp, xd = primals
        dfp = tangents[0]
        J, y = jax.jacfwd(lambda q: (f(q, kp, xd), f(q, kp, xd)), has_aux=True)(fp)
        dy = sum(J[k] * dfp[k] for k in fp)
        return y, dy.astype(y.dtype)  # a float32 model (e.g. a float32 walk record) of float64 parameters

    return g({k: params[k] for k in free}, keep, dyn)


@functools.lru_cache(maxsize=64)
def _image_model(free: tuple):
    from .models import ForwardModel

    return ForwardModel(functools.partial(_predict, free=free), parameter_names(1), name="render_image")


def _solve_image(u0, fixed, x, y, w, *, spec: ParamSpec, settings: SolveSettings):
    return solve_one(u0, fixed, x, y, w, spec=spec, model=_image_model(spec.free), settings=settings)


def _host_model(params: dict, x):
    """The host loop's forward program: :func:`_render_all`."""
    return _render_all(params, x)


def _host_jacobian(fp: dict, kp: dict, x, *, free: tuple):
    """The host loop's Jacobian program: ``(f, ∂f/∂θ)`` (n,), (n, p) for the
    ``free`` parameters ``fp`` (``jax.jacfwd``: one batched tangent pass)."""

    def f(q):
        m = _render_all({**kp, **q}, x)
        return m, m

    J, m = jax.jacfwd(f, has_aux=True)(fp)
    return m, jnp.stack([jnp.asarray(J[k], m.dtype) for k in free], axis=1)


def _host_solve(u0, fixed: dict, x, y, w, *, spec: ParamSpec, settings: SolveSettings):
    """:func:`birefjax.fit.solve.solve_one`'s result (numpy) with the LM steps
    on the host (:func:`birefjax.fit.hostloop.host_levenberg_marquardt`) over
    two programs compiled once each from the library's keyed cache: the model
    (:func:`_host_model`) and its Jacobian (:func:`_host_jacobian`). Returns
    ``(out, compile_s, counts)``."""
    from birefjax.render.gather import gather_compiler_options
    from birefjax.render.image import compile_stage

    from .hostloop import host_levenberg_marquardt
    from .solve import covariance_from_jacobian

    if spec.priors:
        raise InputError("the image fit's host loop takes no priors", key="priors")
    dt = jnp.asarray(u0).dtype
    opts = gather_compiler_options()
    yn = np.asarray(y, np.float64)
    wn = np.asarray(w, np.float64)
    free = spec.free
    compile_s = [0.0]

    def theta(u):
        return np.asarray(spec.free_values(jnp.asarray(u, dt)), np.float64)

    def params(th):
        return {k: jnp.asarray(th[i], dt) for i, k in enumerate(free)}

    dtheta_du = jax.jit(jax.jacfwd(spec.free_values))  # diagonal: each θ_i of its own u_i

    def model(u):
        call, c = compile_stage(_host_model, {**fixed, **params(theta(u))}, x, compiler_options=opts)
        compile_s[0] += c
        return np.asarray(call(), np.float64)

    def model_jac(th):
        call, c = compile_stage(_host_jacobian, params(th), fixed, x, free=free, compiler_options=opts)
        compile_s[0] += c
        m, J = call()
        return np.asarray(m, np.float64), np.asarray(J, np.float64)

    def residual(u):
        return (model(u) - yn) * wn

    def residual_jacobian(u):
        m, J = model_jac(theta(u))
        return (m - yn) * wn, (J * wn[:, None]) @ np.asarray(dtheta_du(jnp.asarray(u, dt)), np.float64)

    sol = host_levenberg_marquardt(residual, residual_jacobian, np.asarray(u0, np.float64), rtol=settings.rtol,
                                   atol=settings.atol, max_steps=settings.max_steps)
    u = sol["u"]
    th = theta(u)
    m, J = model_jac(th)
    r = (m - yn) * wn
    Jw = J * wn[:, None]
    cov, cond = (np.asarray(a, np.float64) for a in covariance_from_jacobian(jnp.asarray(Jw)))
    delta = cov @ (Jw.T @ r)
    sd = np.sqrt(np.maximum(np.diag(cov), np.finfo(np.float64).tiny))
    out = {"u": u, "theta": th, "cov": cov, "chi2": float(r @ r), "n_used": int(np.sum(wn > 0)), "result": sol["result"],
           "steps": sol["steps"], "cond": cond, "gn_step_sigma": float(np.max(np.abs(delta) / sd)), "model": m,
           "rel_noise": np.zeros_like(m)}
    return out, compile_s[0], {"model_runs": sol["evaluations"], "jacobian_runs": sol["jacobians"] + 1}


def _heavy(forward) -> bool:
    """The renderer at a setting whose one-program solve is slow to compile (walls, light between surfaces)."""
    st = getattr(forward, "settings", None) if isinstance(forward, RendererView) else None
    return st is not None and (st.thickness == "local" or bool(st.bounces) or bool(st.ballistic))


def fit_image_compiles() -> int:
    """How many solve programs the image fit has compiled in this process
    (cache misses of :func:`birefjax.cache.compile_cached` for it)."""
    return _COMPILES[0]


_COMPILES = [0]


# ---------------------------------------------------------------------------
# Views and data
# ---------------------------------------------------------------------------


def _as_views(scene, image, sigma, mask, forward):
    """Normalise the arguments to a list of dicts {scene, image, sigma, mask, forward, name}."""
    if image is None and isinstance(scene, list | tuple) and scene and not hasattr(scene, "medium"):
        items = list(scene)
        fw = list(forward) if isinstance(forward, list | tuple) else [forward] * len(items)
        if len(fw) != len(items):
            raise InputError(f"{len(fw)} forward models for {len(items)} views", key="forward")
        views = []
        for k, it in enumerate(items):
            if isinstance(it, dict):
                v = dict(it)
            else:
                it = tuple(it)
                if not 2 <= len(it) <= 4:
                    raise InputError(f"view {k}: give (scene, image[, sigma[, mask]]), got {len(it)} items", key="views")
                v = dict(zip(("scene", "image", "sigma", "mask"), it, strict=False))
            v.setdefault("sigma", None)
            v.setdefault("mask", None)
            v.setdefault("forward", fw[k])
            v.setdefault("name", f"view{k}")
            views.append(v)
        return views
    if image is None:
        raise InputError("fit_image needs an image (or a list of (scene, image, sigma, mask) views and image=None)", key="image")
    return [{"scene": scene, "image": image, "sigma": sigma, "mask": mask, "forward": forward, "name": "view0"}]


def _view_data(v, model_shape, default_mask, dtype):
    """``(data, σ or None, usable)`` of one view, checked (numpy)."""
    name = v["name"]
    img = np.asarray(v["image"], np.float64)
    if img.ndim == 2:
        img = img[..., None]
    if img.shape != tuple(model_shape):
        if img.shape[:2] == tuple(model_shape[:2]) and img.shape[2] == 1:
            img = np.broadcast_to(img, model_shape)
        else:
            raise InputError(f"{name}: the image has shape {img.shape}, the model renders {tuple(model_shape)} "
                             "(H, W, channels: check the camera's width and height)", key="image")
    if not np.all(np.isfinite(img)):
        raise InputError(f"{name}: the image has {int((~np.isfinite(img)).sum())} non-finite values (NaN or inf)", key="image")
    usable = np.broadcast_to(np.asarray(default_mask, bool).reshape(model_shape[:2] + (-1,)), model_shape).copy()
    sig = v["sigma"]
    if isinstance(sig, DetectorNoise):
        img, err, ok = sig.calibrate(img)
        usable &= ok
    elif sig is None:
        err = None
    else:
        err = np.asarray(sig, np.float64)
        if err.ndim == 2 and len(model_shape) == 3:
            err = err[..., None]
        try:
            err = np.broadcast_to(err, model_shape).copy()
        except ValueError:
            raise InputError(f"{name}: sigma has shape {np.shape(sig)}, the image {tuple(model_shape)}", key="sigma") from None
    m = v["mask"]
    if m is not None:
        m = np.asarray(m, bool)
        if m.ndim == 2:
            m = m[..., None]
        try:
            usable &= np.broadcast_to(m, model_shape)
        except ValueError:
            raise InputError(f"{name}: mask has shape {np.shape(v['mask'])}, the image {tuple(model_shape)}", key="mask") from None
    if err is not None:
        bad = usable & ~(np.isfinite(err) & (err > 0))
        if bad.any():
            raise InputError(f"{name}: sigma must be finite and > 0 on the fitted pixels ({int(bad.sum())} are not; mask them)",
                             key="sigma")
        err = np.where(usable, err, 1.0)
    return img, err, usable


def _spec(free_names, fixed_names, bounds, n_channels):
    names = tuple(free_names) + tuple(fixed_names)
    b = {}
    for k, v in dict(bounds or {}).items():
        for t in _expand(k, n_channels):
            b[t] = v
    fixed_stub = dict.fromkeys(fixed_names, 0.0)
    spec = make_spec(names, free_names, fixed_stub, bounds=b or None)
    # exposure: positive, log space (the scale of the data)
    tr = tuple(Transform("log") if (nm == "exposure" and nm not in b) else t for nm, t in zip(spec.free, spec.transforms, strict=True))
    return dataclasses.replace(spec, transforms=tr)


def fit_image(scene, image, sigma=None, *, settings, free=("sigma_a", "sigma_s_prime"), fixed=None, init=None, mask=None,
              bounds=None, forward=None, terms=ALL_TERMS, solver: str = "lm", max_steps: int = 128, rtol: float | None = None,
              atol: float | None = None, block: int = 2048, model_variance: bool | None = None,
              loop: str = "auto", sigma_scaling: str = "data", sigma_iterations: int = 1) -> ImageFitResult:
    """Fit the medium of ``scene`` to camera ``image`` (s) of it.

    **Arguments:**

    - ``scene``: a :class:`birefjax.render.Scene` (its medium is the start and
      holds every value not fitted; its camera and light are the view's), or,
      with ``image=None``, a list of views: ``(scene, image)``,
      ``(scene, image, sigma)``, ``(scene, image, sigma, mask)`` tuples or
      dicts with those keys (and optionally ``forward``, ``name``); all share
      the first view's medium (several cameras or lights of one object).
      With ``forward`` given, ``scene`` may be a :class:`birefjax.medium.Medium`.
    - ``image``: ``(H, W, ch)`` (or ``(H, W)``) in the renderer's units
      (radiance per unit light irradiance) unless ``exposure`` is free.
    - ``sigma``: per-pixel σ (array or scalar), a :class:`DetectorNoise`, or
      None (relative weights: no adequacy test).
    - ``settings``: the :class:`birefjax.render.RenderSettings` of the forward
      renderer (static: one compile per scene and settings).
    - ``free``: names fitted (:func:`parameter_names`; ``"sigma_a"`` and
      ``"sigma_s_prime"`` free every channel; ``g``, ``eta``, ``delta_n``,
      ``exposure`` shared scalars). ``fixed``: values replacing the scene
      medium's (a scalar or one per channel). ``init``: start values (default
      the scene medium's; ``exposure`` 1). ``bounds``: ``{name: (lo, hi)}``.
    - ``mask``: bool ``(H, W)`` or ``(H, W, ch)``, False leaves a pixel out;
      the renderer's model fits only the object's pixels (and those with σ
      > 0 from a :class:`DetectorNoise`: saturated pixels are left out).
    - ``forward``: an :class:`ImageModel` instead of the renderer (one, or
      one per view). ``terms``: the rendered components that model the
      data (:data:`ALL_TERMS`: ``render_image``'s ``total``;
      :data:`SUBSURFACE_TERMS` for a mesh Monte Carlo view).
    - ``model_variance``: add the forward model's own variance to σ² (a
      Monte Carlo model, e.g. :class:`birefjax.montecarlo.replay.ReplayImageModel`,
      has one: ``variance(medium) -> (H, W, ch)``). Default: on when σ is
      given and a view's model has ``variance``. The fit then runs twice
      through the same compiled solve: once with the data's σ, then from
      that result with σ² = σ_data² + s²·V(θ̂₁) (V at the first fit's
      parameters, s the exposure; V is held fixed within a solve, so the
      χ² stays a least-squares sum). V is per pixel: pixels of one face
      share its tally, a correlation this σ does not carry.
    - ``solver``, ``max_steps``, ``rtol``, ``atol``: as for ``fit_profile``;
      ``block``: pixels per block of the visibility pass (as ``render_image``).
    - ``sigma_scaling``: ``"data"`` (σ as given) or ``"model"``: σ² of a
      count-like estimate (Poisson counts, a Monte Carlo tally: variance ∝
      mean) follows the model, not the data's own fluctuation; after the
      first solve σ_p² ← σ_p² m_p/d_p (m at that fit, the ratio clipped to
      :data:`SIGMA_RATIO_CLIP`), held fixed in a re-solve from that result
      (``sigma_iterations`` times; iteratively reweighted least squares,
      whose fixed point is the Poisson likelihood's). With σ taken from the
      data (σ_p² ∝ d_p: Neyman's χ²) pixels that fluctuated low weigh more
      and the fit is pulled low: on the cup's per-pixel truth view (σ from
      its face tallies) σa +6.5 % with ``"data"``, −1.3 % with ``"model"``
      (``papers/fit-image.md``). The model's own variance, when on, is added.
    - ``loop``: ``"device"``: the whole solve one compiled program around
      optimistix; ``"host"``: the model and its Jacobian compiled as two
      programs and the Levenberg–Marquardt steps on the host
      (:mod:`birefjax.fit.hostloop`; ``solver`` must be ``"lm"``), which
      compiles a heavy model once instead of once per place optimistix
      evaluates it; ``"auto"``: host for the renderer with walls of local
      thickness, light between surfaces or the ballistic light, else device.

    **Returns:** :class:`ImageFitResult` (never raised for a failed fit;
    bad input raises :class:`~birefjax.errors.InputError`).
    """
    t_setup = time.perf_counter()
    vlist = _as_views(scene, image, sigma, mask, forward)
    base = None
    forwards, datas, sigmas, masks = [], [], [], []
    for v in vlist:
        sc = v["scene"]
        med = sc.medium if hasattr(sc, "medium") else sc
        if med is None or not hasattr(med, "sigma_a"):
            raise InputError(f"{v['name']}: give a Scene (or, with forward, a Medium)", key="scene")
        if base is None:
            base = med
        elif jnp.shape(med.sigma_a) != jnp.shape(base.sigma_a) or jnp.shape(med.sigma_s) != jnp.shape(base.sigma_s):
            raise InputError(f"{v['name']}: its medium has another channel shape than the first view's", key="scene")
        fw = v["forward"]
        if fw is None:
            if not hasattr(sc, "camera"):
                raise InputError(f"{v['name']}: the renderer's model needs a Scene", key="scene")
            if settings is None:
                raise InputError("fit_image with the renderer needs settings (a RenderSettings)", key="settings")
            fw = renderer_view(sc, settings, terms=terms, block=block)
            shape, default_mask = fw.shape, np.asarray(fw.visible)
        else:
            if not callable(getattr(fw, "render", None)):
                raise InputError(f"{v['name']}: forward must have a method render(medium) -> (H, W, ch) (the ImageModel protocol)",
                                 key="forward")
            shape = tuple(jax.eval_shape(fw.render, base).shape)
            if len(shape) == 2:
                shape = shape + (1,)
                fw = _Reshaped(fw, shape)
            if len(shape) != 3:
                raise InputError(f"{v['name']}: forward.render returned shape {shape}, expected (H, W, ch)", key="forward")
            default_mask = np.ones(shape[:2], bool)
        d, s, u = _view_data(v, shape, default_mask, None)
        forwards.append(fw)
        datas.append(d)
        sigmas.append(s)
        masks.append(u)
    if any(s is None for s in sigmas) and not all(s is None for s in sigmas):
        raise InputError("give sigma for every view or for none", key="sigma")
    relative = sigmas[0] is None

    nch = _n_channels(base)
    free_names = []
    for f in free:
        for t in _expand(f, nch):
            if t not in parameter_names(nch):
                raise InputError(f"unknown image-fit parameter {f!r}; parameters: {', '.join(parameter_names(nch))}", key="free")
            if t in free_names:
                raise InputError(f"{t!r} is listed twice in free", key="free")
            free_names.append(t)
    _check_scalar_free(base, free_names)
    user_fixed = _expand_values(fixed, nch, "fixed")
    both = [k for k in user_fixed if k in free_names]
    if both:
        raise InputError(f"{both[0]!r} is both free and fixed", key="fixed")
    start_all = dict(_base_values(base, nch), **user_fixed)
    start_all.update(_expand_values(init, nch, "init"))
    for k in _expand_values(init, nch, "init"):
        if k not in free_names:
            raise InputError(f"init given for {k!r}, which is not free (free: {', '.join(free_names)})", key="init")
    spec = _spec(tuple(free_names), tuple(user_fixed), bounds, nch)

    dtype = np.promote_types(np.dtype(base.sigma_a.dtype), np.dtype(jnp.zeros(()).dtype))
    y = jnp.asarray(np.concatenate([d.ravel() for d in datas]), dtype)
    used = np.concatenate([m.ravel() for m in masks])
    if relative:
        w, _ = data_weights(y, None, dtype)
    else:
        w, _ = data_weights(y, jnp.asarray(np.concatenate([s.ravel() for s in sigmas]), dtype), dtype)
    w = jnp.where(jnp.asarray(used), w, 0.0).astype(dtype)
    n_used = int(jnp.sum(w > 0))
    if n_used < spec.n_free + 1:
        raise InputError(f"{n_used} usable pixels for {spec.n_free} free parameters", key="mask")
    fixed_arr = {k: jnp.asarray(user_fixed[k], dtype) for k in spec.fixed_names}
    start = {k: start_all[k] for k in spec.free}
    u0 = spec.pack(start, dtype)
    r0, a0 = default_tolerances(dtype)
    st = SolveSettings(solver=solver, max_steps=int(max_steps), rtol=float(rtol if rtol is not None else r0),
                       atol=float(atol if atol is not None else a0))
    x = (base, tuple(forwards))
    has_var = [callable(getattr(getattr(f, "inner", f), "variance", None)) for f in forwards]
    if model_variance is None:
        model_variance = (not relative) and any(has_var)
    if model_variance:
        if relative:
            raise InputError("model_variance needs the data's sigma (it is added to σ²)", key="model_variance")
        if not any(has_var):
            raise InputError("model_variance: no view's forward model has a variance(medium) method", key="model_variance")
    setup_s = time.perf_counter() - t_setup

    from birefjax.render.gather import gather_compiler_options
    from birefjax.render.image import compile_stage

    if sigma_scaling not in ("data", "model"):
        raise InputError(f"sigma_scaling must be 'data' or 'model', got {sigma_scaling!r}", key="sigma_scaling")
    if sigma_scaling == "model" and relative:
        raise InputError("sigma_scaling = 'model' scales the data's sigma: give sigma", key="sigma_scaling")
    if sigma_scaling == "model" and int(sigma_iterations) < 1:
        raise InputError(f"sigma_iterations must be >= 1, got {sigma_iterations}", key="sigma_iterations")
    if loop not in ("auto", "device", "host"):
        raise InputError(f"loop must be 'auto', 'device' or 'host', got {loop!r}", key="loop")
    host = loop == "host" or (loop == "auto" and any(_heavy(f) for f in forwards))
    if host and solver != "lm":
        raise InputError(f"the host loop is Levenberg–Marquardt: solver must be 'lm', got {solver!r}", key="solver")
    runs = {"model_runs": 0, "jacobian_runs": 0}

    def solve(u_start, weights):
        if host:
            o, c, n = _host_solve(u_start, fixed_arr, x, y, weights, spec=spec, settings=st)
            for k in runs:
                runs[k] += n[k]
            if c > 0:
                _COMPILES[0] += 1
            return o, c
        call, c = compile_stage(_solve_image, u_start, fixed_arr, x, y, weights, spec=spec, settings=st,
                                compiler_options=gather_compiler_options())
        if c > 0:
            _COMPILES[0] += 1
        return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(call())), c

    t0 = time.perf_counter()
    out, compile_s = solve(u0, w)
    sig_data = None if relative else np.concatenate([s_.ravel() for s_ in sigmas])
    y_np = np.asarray(y, np.float64)
    for _it in range(int(sigma_iterations) if sigma_scaling == "model" else (1 if model_variance else 0)):
        var = np.zeros_like(sig_data) if sigma_scaling == "data" else None
        if sigma_scaling == "model":  # σ² ∝ mean (a count, a Monte Carlo tally): σ_data² m/d at the last fit, held fixed
            m1 = np.asarray(out["model"], np.float64)
            ratio = np.where(used & (y_np > 0), m1 / np.where(y_np > 0, y_np, 1.0), 1.0)
            var = sig_data**2 * np.clip(ratio, SIGMA_RATIO_CLIP[0], SIGMA_RATIO_CLIP[1])
        if model_variance:
            p1 = dict(fixed_arr)  # the fixed values and the last fit's (the rest: the medium's, as in the solve)
            p1.update({k: jnp.asarray(out["theta"][i], dtype) for i, k in enumerate(spec.free)})
            var = var + np.asarray(_model_variances(p1, x, tuple(has_var)), np.float64)
            if sigma_scaling == "data":
                var = var + sig_data**2
        sig_all = np.sqrt(var)
        sigmas = [sig_all[o:o + d.size].reshape(d.shape) for o, d in zip(np.cumsum([0] + [d.size for d in datas[:-1]]), datas, strict=True)]
        w = jnp.where(jnp.asarray(used), 1.0 / jnp.asarray(np.where(used, sig_all, 1.0), dtype), 0.0).astype(dtype)
        out, c2 = solve(jnp.asarray(out["u"], dtype), w)
        compile_s += c2
    elapsed = time.perf_counter() - t0
    res = finalize(out, spec, user_fixed, start, relative=relative, elapsed=elapsed, model_name="render_image", solver=solver)
    params = dict(start_all)
    params.update(res.params)
    res.params = params
    model = np.asarray(out["model"], np.float64)
    models, off = [], 0
    for d in datas:
        models.append(model[off:off + d.size].reshape(d.shape))
        off += d.size
    sig_imgs = [s if s is not None else np.maximum(np.abs(m), 1e-300) * np.sqrt(max(res.reduced_chi2, 0.0))
                for s, m in zip(sigmas, models, strict=True)]
    fields = {f.name: getattr(res, f.name) for f in dataclasses.fields(FitResult)}
    result = ImageFitResult(**fields, data=datas, model_images=models, sigma_images=sig_imgs, masks=masks,
                            names=[v["name"] for v in vlist], channels=nch, compile_s=compile_s, setup_s=setup_s,
                            model_variance=bool(model_variance), loop="host" if host else "device", sigma_scaling=sigma_scaling,
                            **runs)
    result.warnings = _warnings(result, compile_s, setup_s)
    return result


@functools.partial(jax.jit, static_argnums=2)
def _model_variances(params: dict, x, has_var: tuple):
    """All views' model variances s²·V(θ) (0 for a view without one), flattened."""
    base, forwards = x
    med = medium_from_params(params, base)
    s = params.get("exposure", 1.0)
    out = []
    for f, h in zip(forwards, has_var, strict=True):
        v = f.variance(med) if h else None
        out.append(jnp.ravel(v) * s * s if v is not None else jnp.zeros(int(np.prod(jax.eval_shape(f.render, med).shape))))
    return jnp.concatenate(out)


class _Reshaped(eqx.Module):
    """An :class:`ImageModel` returning (H, W) seen as (H, W, 1)."""

    inner: object
    shape: tuple = eqx.field(static=True)

    def render(self, medium):
        return jnp.reshape(self.inner.render(medium), self.shape)

    def variance(self, medium):
        return jnp.reshape(self.inner.variance(medium), self.shape)


def _warnings(res: ImageFitResult, compile_s: float, setup_s: float) -> list:
    out = []
    if not res.success:
        out.append(f"fit not successful: {res.why_not}")
    if res.adequate is False:
        out.append(res.adequacy_note)
    corr = np.asarray(res.correlation)
    for i in range(len(res.free)):
        for j in range(i + 1, len(res.free)):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.99:
                out.append(f"{res.free[i]} and {res.free[j]} are correlated at {corr[i, j]:+.3f}: "
                           "these images barely tell them apart (fix one or add a view)")
    return out
