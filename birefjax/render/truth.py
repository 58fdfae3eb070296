r"""The mesh Monte Carlo's exitance in the renderer's units: camera view, face
groups, and the renderer's own exitance at surface points (issue 15).

What is compared, and how. The mesh Monte Carlo
(:func:`birefjax.montecarlo.simulate_mesh`) tallies the *exitance* E_f of
each face: power leaving the face per unit area (per unit light irradiance
for a directional light), after the exit Fresnel transmission — every
crossing of the surface, whatever direction. The renderer draws *radiance*:
its multiple-scattering term is

$$L_{ms}(x, \omega) = \frac{T(\omega; n)}{\pi\,c(n)}\, M(x),\qquad
M(x) = \sum_j T_j E_j A_j R_d(|x - x_j|)$$

(Jensen, Marschner, Levoy & Hanrahan, SIGGRAPH 2001, the S_d term), with
$T(\omega; n) = 1 - R(\omega; n)$ the view ray's Fresnel transmission at
the shading normal (:func:`birefjax.render.single.view_split`) and

$$c(n) = \tfrac{1}{\pi}\int_{2\pi} T(\omega; n)\cos\theta\, d\omega
       = 1 - \bar r(n)$$

($\bar r$: the hemispherical Fresnel reflectance from outside) the exit
law's normalisation (:mod:`birefjax.render.exit_law`), so the exitance the
renderer's image implies is M itself. The truth image spreads the MC
exitance over directions with the same angular law, normalised so that it
integrates back to E_f (the exit Fresnel is *not* applied a second time):

$$L_{truth}(\text{pixel}) = E_f\, \frac{T(\omega_{view}; n_s)}{\pi\, c(n_f)}$$

with f the face the camera ray hits, $n_s$ the renderer's shading normal
there and $n_f$ the face's geometric normal (the MC's). Hence, pixel by
pixel, $L_{ms}/L_{truth} = (c(n_f)/c(n_s))\, M / E_f$: the ratio of the
exitances (c(n_s) = c(n_f) for an isotropic medium).

Compared: the exitance (angle-integrated) per face or face group. Not
compared: the angular distribution of the leaving light (the truth image
borrows the renderer's), specular reflection (the MC books it apart), the
background. The MC includes inter-reflection (light leaving one wall and
re-entering another); the renderer only with ``settings.bounces`` > 0
(:mod:`birefjax.render.bounce`, diffuse light between surfaces; not the
specular reflection between them).

Single scattering: the renderer's single-scattering radiance is not
Lambertian, so its exitance is the hemispherical integral
$E_1(x) = \int L_1(x,\omega)\cos\theta\, d\omega$ (Gauss–Legendre in
cos θ × midpoints in azimuth, :func:`renderer_exitance`), compared with the
MC's single-scattering tally.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .exit_law import exit_law_norm, hemisphere_quadrature, outgoing_directions

__all__ = [
    "TruthView",
    "exit_law_norm",
    "compare_groups",
    "face_groups",
    "group_exitance",
    "multiple_part",
    "renderer_exitance",
    "truth_view",
    "write_truth_view",
]


class TruthView(NamedTuple):
    """The MC exitance seen by the camera, ``(H, W)`` numpy arrays:
    ``radiance`` = E_f T(ω_view; n_s) / (π c(n_f)) (0 off the mesh),
    ``stderr`` its one-σ error (the face tally's), ``face`` the face hit (−1:
    none), ``mask``, ``exitance`` (E_f at the pixel, unweighted) and
    ``law`` = T/(π c)."""

    radiance: np.ndarray
    stderr: np.ndarray
    face: np.ndarray
    mask: np.ndarray
    exitance: np.ndarray
    law: np.ndarray


def truth_view(bvh, camera, medium, face_exitance, face_exitance_errors, *, face_normals, birefringent: bool,
               fresnel: str = "exact", law_norm=None) -> TruthView:
    """Camera view of per-face exitance (e.g. ``MeshResult.face_exitance``)
    in the renderer's radiance units (module docstring).

    ``bvh`` of the mesh the exitance belongs to; ``camera`` a
    :class:`birefjax.render.PinholeCamera`; ``medium`` a grey
    :class:`birefjax.medium.Medium` (its indices set the angular law);
    ``face_normals`` ``(F, 3)`` outward geometric normals; ``law_norm``
    ``(F,)`` c(n_f) (default :func:`exit_law_norm` of ``face_normals``)."""
    from ..geometry import intersect_many
    from .camera import camera_rays
    from .single import view_split

    o, d = camera_rays(camera)
    hit = intersect_many(bvh, o, d)
    n = hit.normal_shading
    n = jnp.where((jnp.sum(n * hit.normal_geometric, axis=-1) < 0)[:, None], hit.normal_geometric, n)
    T = jax.vmap(lambda di, ni: 1 - view_split(medium, di, ni, birefringent=birefringent, fresnel=fresnel).R)(d, n)
    T = np.asarray(jnp.reshape(T, (T.shape[0], -1))[:, 0], np.float64)
    if law_norm is None:
        law_norm = exit_law_norm(medium, jnp.asarray(face_normals, o.dtype), birefringent=birefringent, fresnel=fresnel)
    c = np.asarray(law_norm, np.float64)
    f = np.asarray(hit.triangle)
    m = np.asarray(hit.hit) & (f >= 0)
    fi = np.clip(f, 0, c.size - 1)
    law = np.where(m, T / (np.pi * c[fi]), 0.0)
    E = np.where(m, np.asarray(face_exitance, np.float64)[fi], 0.0)
    Ee = np.where(m, np.asarray(face_exitance_errors, np.float64)[fi], 0.0)
    shape = (camera.height, camera.width)
    r = lambda a: np.asarray(a).reshape(shape)
    return TruthView(r(E * law), r(Ee * law), r(np.where(m, f, -1)), r(m), r(E), r(law))


def write_truth_view(path, view: TruthView, *, attributes: dict | None = None, exposure: float | None = None,
                     extra_channels: dict | None = None):
    """``path`` (.exr) with channels ``truth``, ``truth_stderr``, ``face``,
    ``mask``, ``exitance`` (and ``extra_channels``, ``{name: (H, W)}``); and ``path`` with suffix .png (the truth radiance,
    sRGB; ``exposure`` default: the 99.5th percentile → 0.9). Both atomic.
    Returns ``(exr_path, png_path)``."""
    from pathlib import Path

    from ..io import write_exr, write_png

    path = Path(path)
    attrs = {"birefjax_units": "radiance per unit light irradiance (MC exitance × renderer angular law T/(π c)); "
                               "truth_stderr: one standard error", **(attributes or {})}
    p = write_exr(path, {"truth": view.radiance, "truth_stderr": view.stderr, "face": view.face.astype(np.float32),
                         "mask": view.mask.astype(np.float32), "exitance": view.exitance, **(extra_channels or {})}, attrs)
    if exposure is None:
        v = view.radiance[view.mask]
        exposure = 0.9 / max(float(np.percentile(v, 99.5)) if v.size else 1.0, 1e-12)
    q = write_png(path.with_suffix(".png"), view.radiance, exposure=exposure, metadata={"exposure": exposure})
    return p, q


def face_groups(centroids, normals, *, n_height: int, n_angle: int, axis=(0.0, 0.0), z_range=None):
    """Coarse face groups about a vertical axis (the cup's): each face goes
    by its centroid ``(F, 3)`` and outward geometric normal ``(F, 3)`` into
    (orientation, height bin, angle bin); orientation: 0 outward side
    (n·r̂ > 0.5), 1 inward side (n·r̂ < −0.5), 2 up (n_z > 0.5), 3 down, 4
    other. Height bins split ``z_range`` (default: the centroids' z range)
    evenly, angle bins φ = atan2(y, x) about ``axis`` (x, y), so two
    tessellations of one shape get the same groups. Returns ``(groups (F,)
    int, n_groups)``, group id ``(orientation · n_height + height) · n_angle
    + angle``."""
    c = np.asarray(centroids, np.float64)
    nrm = np.asarray(normals, np.float64)
    dx, dy = c[:, 0] - axis[0], c[:, 1] - axis[1]
    rr = np.hypot(dx, dy)
    nr = np.where(rr > 0, (nrm[:, 0] * dx + nrm[:, 1] * dy) / np.maximum(rr, 1e-300), 0.0)
    kind = np.select([nr > 0.5, nr < -0.5, nrm[:, 2] > 0.5, nrm[:, 2] < -0.5], [0, 1, 2, 3], 4)
    lo, hi = (float(c[:, 2].min()), float(c[:, 2].max())) if z_range is None else map(float, z_range)
    ih = np.clip(np.floor((c[:, 2] - lo) / max(hi - lo, 1e-300) * n_height).astype(int), 0, n_height - 1)
    phi = np.mod(np.arctan2(dy, dx), 2 * np.pi)
    ia = np.clip((phi / (2 * np.pi) * n_angle).astype(int), 0, n_angle - 1)
    return (kind * n_height + ih) * n_angle + ia, 5 * n_height * n_angle


def group_exitance(values, errors, areas, groups, n_groups):
    """Area-weighted mean of per-face exitance over each group →
    ``(mean, stderr, area)`` of shape ``(n_groups,)`` (NaN where a group has
    no face). The stderr takes the faces as independent: exact for a convex
    mesh's one-crossing photons up to the multinomial anti-correlation
    (which makes it a slight overestimate)."""
    a = np.asarray(areas, np.float64)
    A = np.bincount(groups, a, n_groups)
    s = np.bincount(groups, a * np.asarray(values, np.float64), n_groups)
    v = np.bincount(groups, (a * np.asarray(errors, np.float64)) ** 2, n_groups) if errors is not None else np.zeros(n_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(A > 0, s / A, np.nan), np.where(A > 0, np.sqrt(v) / A, np.nan), A


def multiple_part(face_exitance, face_exitance_errors, single_face_exitance, single_face_exitance_errors):
    """The MC exitance less its single-scattering part, ``(values, errors)``:
    once-scattered and multiply scattered photons are disjoint sets, so
    var(multiple) ≈ var(total) − var(single) (their small negative
    covariance neglected), clipped at 0."""
    fe = np.asarray(face_exitance, np.float64) - np.asarray(single_face_exitance, np.float64)
    var = np.asarray(face_exitance_errors, np.float64) ** 2 - np.asarray(single_face_exitance_errors, np.float64) ** 2
    return fe, np.sqrt(np.maximum(var, 0.0))


def compare_groups(truth, truth_errors, truth_areas, truth_groups, model, model_areas, model_groups, n_groups, *, max_noise):
    """Per-face ``model`` exitance against per-face ``truth`` (with errors) over
    face groups; the two may live on different tessellations (their own
    areas and group ids, e.g. from :func:`face_groups`). Returns ``(table,
    summary)``: ``table`` numpy arrays per group ``truth``, ``truth_err``,
    ``model``, ``rel`` = model/truth − 1, ``area`` (the truth's), ``ok``
    (both non-empty, truth > 0, relative noise ≤ ``max_noise``);
    ``summary`` over the ok groups: ``groups_measured``, ``median_noise``,
    ``mean_abs_rel_error`` (area-weighted), ``rms_rel_error``,
    ``ratio`` = Σ A·model / Σ A·truth, ``median_abs_z`` (None where no group
    is measured)."""
    t, te, A = group_exitance(truth, truth_errors, truth_areas, truth_groups, n_groups)
    m, _, Am = group_exitance(model, None, model_areas, model_groups, n_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = m / t - 1
        noise = te / t
        ok = (A > 0) & (Am > 0) & (t > 0) & (noise <= max_noise)
    w = A[ok]
    have = bool(ok.any())
    f = (lambda x: float(x)) if have else (lambda x: None)
    summary = {
        "groups_measured": int(ok.sum()), "groups_nonempty": int((A > 0).sum()),
        "median_noise": f(np.median(noise[ok])) if have else None,
        "mean_abs_rel_error": f(np.sum(w * np.abs(rel[ok])) / w.sum()) if have else None,
        "rms_rel_error": f(np.sqrt(np.mean(rel[ok] ** 2))) if have else None,
        "ratio": f(np.sum(w * m[ok]) / np.sum(w * t[ok])) if have else None,
        "median_abs_z": f(np.median(np.abs((m[ok] - t[ok]) / te[ok]))) if have else None,
    }
    return {"truth": t, "truth_err": te, "model": m, "rel": rel, "area": A, "ok": ok}, summary


def _diffuse_ballistic(scene, E_lit, E_in):
    """X_d of :func:`birefjax.render.ballistic.diffuse_ballistic_exitance` (the geometry cached)."""
    from .ballistic import collimated_geometry, diffuse_ballistic_exitance

    med = scene.medium
    eta = float(np.reshape(np.asarray(med.n_o), -1)[0] / np.reshape(np.asarray(med.n_outside), -1)[0])
    geom = collimated_geometry(scene.bvh, scene.samples, scene.light.to_light, eta)
    return jax.jit(diffuse_ballistic_exitance)(med, geom, E_in, scene.samples.areas)


def _at_points(samples, values, points, normals):
    """Per-sample ``values`` (an exitance density per unit area) at ``points``
    ``(K, 3)``: the area-weighted mean over the samples of the face each
    point's nearest sample (normal agreeing, n·n > 0.5) lies on, so that a
    beam deposited on one sample of a face counts for the face."""
    from scipy.spatial import cKDTree

    pts = np.asarray(samples.points, np.float64)
    nrm = np.asarray(samples.normals, np.float64)
    A = np.asarray(samples.areas, np.float64)
    tri = np.asarray(samples.triangle)
    k = min(8, pts.shape[0])
    _, nb = cKDTree(pts).query(points, k=k)
    nb = nb.reshape(-1, k)
    agree = np.einsum("qkc,qc->qk", nrm[nb], normals) > 0.5
    owner = nb[np.arange(nb.shape[0]), np.where(agree.any(axis=1), np.argmax(agree, axis=1), 0)]
    nf = int(tri.max()) + 1
    Af = np.bincount(tri, A, nf)
    per_face = np.bincount(tri, A * values, nf) / np.maximum(Af, 1e-300)
    return per_face[tri[owner]]


def renderer_exitance(scene, settings, points, normals, *, n_mu: int = 8, n_phi: int = 8, law_norm=None):
    r"""The renderer's exitance at surface ``points`` ``(K, 3)`` with outward
    ``normals`` ``(K, 3)``, per unit light irradiance (grey: the first
    channel): ``(multiple, single)`` numpy ``(K,)``.

    ``multiple`` = M(x) (module docstring: the hemispherical integral of
    $L_{ms}$, exit law normalised), M from :func:`birefjax.render.stages.multiple_scattering` with
    the scene's sample set and shadowed irradiance; ``single`` = ∫ (L_o +
    L_e) cos θ dω of the single-scattering term
    (:func:`birefjax.render.stages.shade_surface`, shadow test from each
    point) by an ``n_mu`` × ``n_phi`` quadrature (0 when single scattering is
    off). With ``settings.ballistic`` ``multiple`` also holds the light that
    crossed a wall unscattered and leaves the point's face
    (:mod:`birefjax.render.ballistic`'s X, and the light from between surfaces
    crossing the wall behind its entry unscattered, ``diffuse_ballistic_exitance``;
    per face): the mesh walk's face
    tally counts it (k = 0) in what :func:`multiple_part` leaves besides the
    k = 1 part. ``law_norm`` is accepted for compatibility and not used: the
    renderer's exit law is normalised (:mod:`birefjax.render.exit_law`), so
    its exitance no longer carries c(n)."""
    from ..geometry import occluded_many, offset_origin
    from .image import irradiance_stage, multiple_scattering, shade_surface

    x = jnp.asarray(points, scene.bvh.node_lo.dtype)
    n = jnp.asarray(normals, x.dtype)
    E0 = np.asarray(jnp.reshape(jnp.asarray(scene.light.irradiance), (-1,))[0], np.float64)
    ch = jnp.broadcast_shapes(scene.medium.channel_shape, jnp.shape(scene.light.irradiance))
    ms = np.zeros(x.shape[0])
    if settings.multiple:
        one = jnp.ones((x.shape[0],) + tuple(ch), x.dtype)
        extra = ()
        if settings.thickness == "local":  # walls: the points' and the samples' local thickness (render.gather.walls)
            from ..geometry import local_thickness
            from .image import with_sample_thickness

            scene = with_sample_thickness(scene)
            settings = settings.replace(gather="dense") if settings.gather == "auto" else settings
            extra = (n, jax.jit(local_thickness)(scene.bvh, x, n))
        E_lit = irradiance_stage(scene)
        bounce = {}
        X = None
        E_c = None
        if settings.ballistic:  # the light's unscattered paths (render.ballistic)
            from .image import ballistic_light

            E_c, X = ballistic_light(scene, E_lit)
        if settings.bounces or settings.ballistic:  # light between surfaces (render.bounce)
            from .image import bounce_light

            bounce["E_bounce"] = bounce_light(scene, settings, E_lit, E_extra=E_c)
        M = multiple_scattering(scene, settings, x, one, E_lit, *extra, **bounce) * jnp.pi  # (K, ch): M × E
        ms = np.asarray(jnp.reshape(M, (M.shape[0], -1))[:, 0], np.float64) / E0
        if X is not None:  # the ballistic light leaving the points' faces (the walk's k = 0 exitance)
            X = X + _diffuse_ballistic(scene, E_lit, bounce["E_bounce"])
            ms = ms + _at_points(scene.samples, np.asarray(jnp.reshape(X, (X.shape[0], -1))[:, 0], np.float64),
                                 np.asarray(points), np.asarray(normals))
    ss = np.zeros(x.shape[0])
    if settings.single_o or settings.single_e:
        to_light = scene.light.to_light
        org = jax.vmap(lambda p, q: offset_origin(p, q, to_light, scale=scene.bvh.scale))(x, n)
        lit = ~occluded_many(scene.bvh, org, jnp.broadcast_to(to_light, x.shape))
        mu, phi, w = hemisphere_quadrature(n_mu, n_phi, x.dtype)
        st = settings.replace(specular=False)

        def point(args):
            xi, ni, li = args
            d = -outgoing_directions(ni, mu, phi)
            k = d.shape[0]
            sh = shade_surface(scene, st, jnp.broadcast_to(xi, (k, 3)), jnp.broadcast_to(ni, (k, 3)), d, jnp.broadcast_to(li, (k,)))
            L = jnp.reshape(sh.single_o + sh.single_e, (k, -1))[:, 0]
            return jnp.sum(w * L)

        ss = np.asarray(jax.lax.map(point, (x, n, lit)), np.float64) / E0
    return ms, ss
