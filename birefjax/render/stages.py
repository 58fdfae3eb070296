"""The render stages of the image pass (the seed's cup); :func:`birefjax.render.render_image` drives them.

Stages (each a jitted function; the experiment times them separately):

1. :func:`primary_visibility` — one camera ray per pixel through the BVH
   (chunked ``lax.map`` over pixel blocks): hit point, outward normal,
   depth, mask, and a shadow test from the hit point towards the light.
2. Host compaction — the visible pixels are gathered into a list padded to
   a multiple of the block size (shapes depend on the camera and mesh only,
   so new material values never recompile).
3. :func:`shade_surface` — per visible pixel: Fresnel split of the view ray,
   specular reflection of the environment, and single scattering along the
   ordinary and (if traced) extraordinary refracted view rays
   (``birefjax.scatter`` single-scattering term; entry distance by the
   planar approximation or by ray casting the mesh).
4. :func:`irradiance_stage` — shadowed light irradiance at the mesh
   samples (``birefjax.geometry.irradiance_at_samples``), shared by both
   variants; then :func:`multiple_scattering` — the dipole gather
   M(x) = Σ_j T_j E_j A_j Rd(|x − x_j|; η_j) over the sample set
   (:func:`birefjax.render.gather`; η_j from the scattering module's
   birefringent boundary model), leaving with L = (1/π) (1 − R_view) M
   (Jensen et al. 2001, S_d).

Radiance units: per unit light irradiance (the light's colour multiplies).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_normalize
from ..errors import InputError
from .camera import PinholeCamera, camera_rays
from .gather import SampleTree
from .scene import Scene
from .settings import RenderSettings

__all__ = ["Visibility", "SurfaceShading", "primary_visibility", "compact_indices", "shade_surface", "entry_faces_stage", "irradiance_stage",
           "sample_transmittance", "sample_boundary", "gather_boundary", "gather_settings", "gathered_profile", "footprint_profile",
           "multiple_scattering", "gathered_exitance",
           "scatter_to_image"]


class Visibility(NamedTuple):
    """Per-pixel primary-ray results, flattened row-major ``(H·W, ...)``."""

    mask: jnp.ndarray  # bool
    depth: jnp.ndarray  # distance along the camera ray, mm (0 on a miss)
    point: jnp.ndarray  # (P, 3)
    normal: jnp.ndarray  # (P, 3) outward shading normal
    direction: jnp.ndarray  # (P, 3) camera ray direction
    lit: jnp.ndarray  # bool: the light is not occluded from the hit point


def _blocks(x, block):
    n = x.shape[0]
    pad = (-n) % block
    if pad:
        x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)], axis=0)
    return x.reshape((-1, block) + x.shape[1:])


def primary_visibility(bvh, camera: PinholeCamera, to_light, *, block: int = 2048) -> Visibility:
    """Stage 1: cast every camera ray (chunked) and a shadow ray from each hit."""
    from ..geometry import intersect, occluded, offset_origin

    o, d = camera_rays(camera)
    P = o.shape[0]
    to_light = jnp.asarray(to_light, o.dtype)

    def one(oi, di):
        h = intersect(bvh, oi, di)
        n = h.normal_shading
        # Face the shading normal out of the solid along the geometric one.
        n = jnp.where(jnp.dot(n, h.normal_geometric) < 0, h.normal_geometric, n)
        origin = offset_origin(h.point, h.normal_geometric, to_light, scale=bvh.scale)
        sh = occluded(bvh, origin, to_light)
        lit = h.hit & ~sh
        return h.hit, jnp.where(h.hit, h.t, 0), h.point, n, lit

    f = lambda od: jax.vmap(one)(*od)
    hit, t, x, n, lit = jax.lax.map(f, (_blocks(o, block), _blocks(d, block)))
    flat = lambda a: a.reshape((-1,) + a.shape[2:])[:P]
    return Visibility(flat(hit), flat(t), flat(x), flat(n), d, flat(lit))


def compact_indices(mask, block: int = 2048):
    """Host: indices of the visible pixels padded (by repeating the last one)
    to a multiple of ``block``; returns ``(idx, n_valid)``."""
    m = np.asarray(mask)
    idx = np.flatnonzero(m)
    n = idx.size
    if n == 0:
        idx = np.zeros(1, dtype=np.int64)
    pad = (-max(n, 1)) % block
    idx = np.concatenate([idx, np.repeat(idx[-1:], pad)])
    return idx.astype(np.int32), n


class SurfaceShading(NamedTuple):
    """Stage 3 outputs per visible pixel, ``(K, ch)`` (``T_view`` too)."""

    specular: jnp.ndarray
    single_o: jnp.ndarray
    single_e: jnp.ndarray
    T_view: jnp.ndarray  # 1 − R of the view ray (both modes)
    exit_law: jnp.ndarray  # T_view / c(n): the normalised exit law of S_d (birefjax.render.exit_law)


def _environment(scene, omega):
    """Radiance arriving from direction ``omega`` (towards the source):
    uniform background plus the light's disk of angular radius ρ with
    radiance E / (π ρ²) (so that it delivers irradiance ≈ E)."""
    rho = scene.light_angular_radius
    cosang = jnp.dot(omega, scene.light.to_light)
    in_disk = cosang >= jnp.cos(rho)
    disk = scene.light.irradiance / (jnp.pi * rho * rho)
    return scene.background + jnp.where(in_disk, disk, jnp.zeros_like(disk))


def shade_surface(scene: Scene, settings: RenderSettings, x, n, d, lit, entry_faces=None) -> SurfaceShading:
    """Stage 3 for a list of visible surface points (vmapped here).

    ``x`` hit points ``(K, 3)``, ``n`` outward normals, ``d`` camera ray
    directions, ``lit`` shadow flags. Terms off in ``settings`` are not traced.
    ``entry_faces`` ``(K, ch_medium, 2, 2, N)`` (``entry_distance="mesh"``):
    the light rays' exit faces at the single-scattering quadrature points
    (:func:`entry_faces_stage`, recorded once per geometry, η and σt); the
    shading then recomputes the distances on them and casts nothing
    (:func:`birefjax.render.single.single_scatter_view`). None: cast here.
    """
    med = scene.medium
    ch = jnp.broadcast_shapes(med.channel_shape, jnp.shape(scene.light.irradiance))

    from .exit_law import exit_law_at, exit_law_from_reflectance, exit_law_nodes
    from .single import _dispersive, single_scatter_view, view_split

    shared = settings.single_e and not _dispersive(med)
    splits = None
    if shared:
        # Every o/e boundary solve of the stage in one vmapped batch (one copy of the solve in the program):
        # each pixel's light leg −ω_l and view leg d (R here, both in the single term) and the exit law's
        # hemispherical nodes (exit_law_at).
        from ..optics import fresnel_split

        K = x.shape[0]
        nd, nn = exit_law_nodes(med, x.dtype)
        d_all = jnp.concatenate([jnp.broadcast_to(-scene.light.to_light.astype(d.dtype), d.shape), d, nd], axis=0)
        n_all = jnp.concatenate([n, n, nn], axis=0)
        sp = jax.vmap(lambda di, ni: fresnel_split(di, -ni, med.optic_axis, med.n_outside, med.n_o, delta_n=med.delta_n,
                                                   method=settings.fresnel))(d_all, n_all)
        splits = jax.tree_util.tree_map(lambda a: jnp.stack([a[:K], a[K:2 * K]], axis=1), sp)  # fields (K, 2): light, view
        c = exit_law_from_reflectance(med, n, sp.R[2 * K:])
    else:
        c = exit_law_at(med, n, birefringent=settings.single_e, fresnel=settings.fresnel)  # (K,) + R.shape

    def one(xi, ni, di, li, ci, split, faces):
        if shared:
            R = split.R[1]
        else:
            R = view_split(med, di, ni, birefringent=settings.single_e, fresnel=settings.fresnel).R
        zeros = jnp.zeros(ch, xi.dtype)
        spec = zeros
        if settings.specular:
            refl = di - 2 * jnp.dot(di, ni) * ni
            spec = jnp.broadcast_to(R * _environment(scene, safe_normalize(refl)), ch)
        s_o = zeros
        s_e = zeros
        if settings.single_o or settings.single_e:
            s_o, s_e = single_scatter_view(scene, settings, xi, ni, di, lit=li, split=split, entry_faces=faces)
            s_o, s_e = jnp.broadcast_to(s_o, ch), jnp.broadcast_to(s_e, ch)
        T_view = jnp.broadcast_to(1 - R, ch)
        return SurfaceShading(spec, s_o, s_e, T_view, jnp.broadcast_to((1 - R) / ci, ch))

    return jax.vmap(one)(x, n, d, lit, c, splits, entry_faces)


def entry_faces_stage(scene: Scene, settings: RenderSettings, x, n, d, lit, *, lanes: int = 2048):
    """The ``entry_faces`` of :func:`shade_surface` for the visible points
    ``x`` (outward normals ``n``, camera directions ``d``, shadow flags
    ``lit``): per point, the faces the light's rays leave through at every
    single-scattering quadrature point, ``(K, ch_medium, 2, 2, N)`` int
    (``-1``: a miss). The rays are the shading's
    (:func:`birefjax.render.single.single_scatter_rays`), cast in one
    :func:`birefjax.geometry.traverse_many` (lane refilling); a point in
    shadow (its term is 0) casts none and gets ``-1``. Geometry, light
    direction, indices and σt only: :func:`birefjax.render.render_image`
    keeps them for the next render."""
    from ..geometry import traverse_many
    from .single import single_scatter_rays

    rays = jax.vmap(lambda xi, ni, di: single_scatter_rays(scene, settings, xi, ni, di))(x, n, d)  # (K, ch, 2, 2, N, 6)
    shape = rays.shape[:-1]
    lit_b = jnp.broadcast_to(lit.reshape((-1,) + (1,) * (len(shape) - 1)), shape).reshape(-1)
    t_max = jnp.where(lit_b, jnp.asarray(jnp.inf, x.dtype), jnp.zeros((), x.dtype))  # t_max = 0: no box is entered
    _, face = traverse_many(scene.bvh, rays[..., :3].reshape(-1, 3), rays[..., 3:].reshape(-1, 3), 0.0, t_max, lanes=lanes)
    return jnp.where(lit_b, face, -1).reshape(shape)


def irradiance_stage(scene: Scene):
    """``E_lit`` ``(M, ch_medium)``: max(n·ω, 0) V(x_j, ω) per unit light
    irradiance at each sample, shadowed through the BVH
    (:func:`birefjax.geometry.incidence_at_samples`: geometry only; the o/e
    entry split is applied per variant in :func:`multiple_scattering`, so
    the shadow rays are cast once for both). The light's colour is applied
    after the gather (linear), so a grey medium under a coloured light
    gathers one channel, not three."""
    from ..geometry.irradiance import DirectionalLight, incidence_at_samples

    unit = DirectionalLight(scene.light.to_light, jnp.ones((), scene.light.to_light.dtype))
    inc = incidence_at_samples(scene.bvh, scene.samples, [unit])
    return inc.cos[0][:, None] * jnp.ones(scene.medium.channel_shape, inc.cos.dtype)


def footprint_profile(profile_fn, footprint):
    r"""The profile spread over a sample's footprint, energy exactly kept.

    A point sample stands for an area A_j; evaluating Rd at the point makes
    the sharp near field (width ~ z_r) show each sample as a spot when the
    spacing is not well below the mean free path (Jensen & Buhler 2002 ask
    for spacing < ℓ). With b = ``footprint`` (the rms distance from a
    point to a disk of area A, $\sqrt{A/(2\pi)}$):

    $K(r) = R_d(\sqrt{r^2 + b^2}) + E_b\,\frac{e^{-r^2/(2b^2)}}{2\pi b^2}$,
    $E_b = \int_0^b R_d(u)\,2\pi u\,du$ (16-point Gauss–Legendre, per η),

    so that $\int K\,2\pi r\,dr = \int R_d\,2\pi r\,dr$ (the substitution
    u² = r² + b² shows the first term misses exactly E_b). K → R_d for r ≫ b.
    Returns a :class:`birefjax.scatter.FunctionProfile` (generic kernels).
    """
    from ..scatter import FunctionProfile

    xg, wg = np.polynomial.legendre.leggauss(16)

    def K(r, sigma_a, sigma_s_prime, eta, *, g=0.0):
        b = jnp.asarray(footprint, r.dtype)
        u = b * (jnp.asarray(xg, r.dtype) + 1) / 2
        u = u.reshape(u.shape + (1,) * jnp.ndim(eta))  # nodes on a leading axis: E_b per sample's η
        wu = jnp.asarray(wg, r.dtype).reshape(u.shape)
        E_b = jnp.sum(wu * profile_fn(u, sigma_a, sigma_s_prime, eta, g=g) * 2 * jnp.pi * u, axis=0) * b / 2
        return profile_fn(jnp.sqrt(r * r + b * b), sigma_a, sigma_s_prime, eta, g=g) + E_b * jnp.exp(-(r * r) / (2 * b * b)) / (2 * jnp.pi * b * b)

    return FunctionProfile("footprint", (), K)


def sample_transmittance(scene: Scene, settings: RenderSettings, n_o=None, delta_n=None):
    """Per-sample entry split ``(T_o, T_e)`` ``(M,)`` of the directional light
    at each sample's normal (:func:`birefjax.render.single.view_split` of the
    incoming light direction: ``fresnel_split``, or isotropic 1 − R at n_o
    with T_e = 0 when ``single_e`` is off). ``n_o``,
    ``delta_n``: scalar indices overriding the medium's (one band of a
    dispersive medium)."""
    from .single import view_split

    med = scene.medium
    if n_o is not None:
        med = med.with_indices(n_o, delta_n)
    omega = scene.light.to_light

    def one(n):
        front = jnp.dot(n, omega) > 0
        d_in = jnp.where(front, -omega, -n)  # back side: finite, unused (E = 0)
        sp = view_split(med, d_in, n, birefringent=settings.single_e, fresnel=settings.fresnel)
        return sp.T_o, sp.T_e

    return jax.vmap(one)(scene.samples.normals)


def sample_boundary(scene: Scene, settings: RenderSettings, n_o=None, delta_n=None):
    """``(T, modes)`` per sample: ``T`` ``(M,)`` the entry transmittance
    T_o + T_e (:func:`sample_transmittance`) and ``modes`` the diffusion
    boundary at each sample's normal, a
    :class:`birefjax.scatter.BoundaryModes` with fields ``(M, K)``
    (:func:`birefjax.scatter.boundary_modes`, the package's one birefringent
    boundary model, fed with the sample's entry split; η_o with weight 1
    when ``settings.single_e`` is off, so no e-mode quantity is traced).
    Scalar ``n_o``, ``delta_n`` override the medium's (one band)."""
    from ..scatter import BoundaryModes, boundary_modes

    med = scene.medium
    n_o = med.n_o if n_o is None else n_o
    delta_n = med.delta_n if delta_n is None else delta_n
    T_o, T_e = sample_transmittance(scene, settings, n_o, delta_n)
    if settings.single_e:
        one = lambda n, to, te: boundary_modes(n_o, delta_n, med.optic_axis, n, med.n_outside, T_o=to, T_e=te)
        modes = jax.vmap(one)(scene.samples.normals, T_o, T_e)
    else:
        eta = jnp.broadcast_to(n_o / med.n_outside, T_o.shape)
        modes = BoundaryModes(eta[:, None], jnp.ones_like(eta)[:, None])
    return T_o + T_e, modes


def multiple_scattering(scene: Scene, settings: RenderSettings, x, T_view, E_lit, normals=None, thickness=None, *, profile_fn=None,
                        plan=None, devices=None, E_bounce=None, boundary=None):
    """Stage 4: L_ms(x) = (1/π) T_view Σ_j (T_o,j + T_e,j) E_j A_j Σ_k w_jk Rd(|x − x_j|; η_jk).

    ``T_view``: the exit law's angular factor; :func:`render_image` passes
    :attr:`SurfaceShading.exit_law` = T/c(n), normalised so that the rendered
    exitance is the profile's (:mod:`birefjax.render.exit_law`); 1 gives
    π × M per unit light.

    ``E_lit`` ``(M, ch_medium)``: max(n·ω, 0) V per unit light irradiance at
    each sample before the surface (:func:`irradiance_stage`; the light's
    ``irradiance`` multiplies the result); T_o,j + T_e,j its entry
    transmittance (:func:`sample_transmittance`).

    Birefringent multiple scattering follows the package's one boundary
    model, :func:`birefjax.scatter.boundary_modes` (default depolarised: one
    mode η_mix = ½(η_o + η̄_e(n_j)), η̄_e the effective e-mode index at the
    entry sample's normal; papers/birefringent-multiple-scattering.md),
    evaluated once per sample (:func:`gather_boundary`;
    :func:`render_image` runs it as a stage of its own) and passed to the
    gather as a per-sample profile argument; with two modes (o and e,
    ``mixing="independent"``) one gather vmapped over the modes, which
    share its interaction lists, gathered points and pair distances
    (linear in the weights). With ``settings.single_e`` False, η =
    n_o/n_outside for every sample and no e-mode quantity is traced; the
    gather then gets η as one scalar (at Δn = 0 the two coincide), unless
    the boundary comes from outside: :func:`render_image` compiles the
    gather with :func:`gather_settings`, so that both variants of the cup
    share one gather program. A medium with per-band indices
    (``n_o``, ``delta_n`` of shape ``(ch,)``, dispersion) gets T_j and the
    modes per band. The medium's ``g`` is passed to the profile (diffusion
    profiles ignore it).

    Each (channel, mode) sum is :func:`birefjax.render.gather.gather_exitance`:
    the profile (:func:`gathered_profile`) gives its kernel — the dipole its
    constants hoisted out of the pair loop, ``"mc_table"`` a 1-D table in r
    built once per channel (one read per pair at a scalar η), the others
    their value pair by pair — and ``settings.gather`` the sum: ``"dense"``
    or ``"tree"`` (:func:`birefjax.render.gather_tree` over
    ``scene.sample_tree`` at ε = ``settings.gather_accuracy``, per-sample
    arguments averaged per cluster). ``profile_fn``: a plain function of
    the registry's signature ``f(r, sigma_a, sigma_s_prime, eta, *, g=0.0)``
    summed pair by pair instead. ``plan``: the tree's interaction lists for
    ``x`` (:func:`birefjax.render.plan_tree_gather`; :func:`render_image`
    builds them on the host), else the in-program walk. ``devices``: where
    the lists' query blocks run (:func:`birefjax.render.gather_tree`; None:
    one device, the caller splits the points).

    ``settings.thickness = "local"`` (walls of finite thickness): each pair
    through the slab between its points, front R or back T of
    ``settings.slab_profile`` (:func:`birefjax.render.gather.gather_walls`);
    needs the shading points' outward ``normals`` ``(K, 3)`` and local
    ``thickness`` ``(K,)`` (:func:`birefjax.geometry.local_thickness`), the
    scene's ``sample_thickness`` (:func:`birefjax.render.with_sample_thickness`)
    and either the dense gather or the tree with ``plan`` the wall lists
    (:func:`birefjax.render.gather.plan_wall_gather` over the oriented
    tree; :func:`render_image` builds both). ``"semi_infinite"`` traces none of it.

    ``E_bounce`` ``(M, ch_medium)`` or None: light between
    surfaces already through the entry boundary
    (:func:`birefjax.render.bounce.bounce_irradiance`), added to each
    sample's T_j E_j; left out, the program is today's. ``boundary``: the
    :func:`gather_boundary` of ``scene`` computed beforehand (None: here).
    """
    M = gathered_exitance(scene, settings, x, E_lit, normals, thickness, profile_fn=profile_fn, plan=plan, devices=devices,
                          E_bounce=E_bounce, boundary=boundary)
    return T_view * (M * scene.light.irradiance) / jnp.pi


def gathered_exitance(scene: Scene, settings: RenderSettings, x, E_lit, normals=None, thickness=None, *, profile_fn=None, plan=None,
                      devices=None, E_bounce=None, boundary=None):
    """The gather of :func:`multiple_scattering` before the exit law and the
    light's colour: M(x) ``(K, ch_medium)`` per unit light irradiance
    (Σ_j (T_j E_j + E_bounce,j) A_j Σ_k w_jk Rd(|x − x_j|; η_jk))."""
    from .gather import gather_exitance

    med = scene.medium.channels(E_lit.shape[1:])
    s = scene.samples
    T, wk, eta = gather_boundary(scene, settings, E_lit.shape[1:]) if boundary is None else boundary
    eta_axis = None if _shared_indices(scene) else 0
    local = settings.thickness == "local"
    if local:
        _check_local(scene, settings, normals, thickness, profile_fn, plan)
    profile = gathered_profile(settings, s.areas, profile_fn)
    tree = None
    if settings.gather == "tree":
        tree = scene.sample_tree
        if not isinstance(tree, SampleTree) or tree.n_samples != s.n:
            raise InputError("render: settings.gather = 'tree' needs scene.sample_tree built for scene.samples "
                             "(render.with_sample_tree, or render_image builds it)")
    uniform_eta = not settings.single_e  # η = n_o/n_outside at every sample (sample_boundary): one scalar

    def one_material(w, a, sp, g, eta):
        if local:
            return _gather_through_walls(scene, settings, x, normals, thickness, w, a, sp, g, eta[0] if uniform_eta else eta, plan)
        return gather_exitance(x, s.points, w, profile, a, sp, eta[0] if uniform_eta else eta, g=g, settings=settings,
                               tree=tree, plan=plan, devices=devices)

    if local and settings.ballistic:  # oblique entry: fewer photons cross unscattered, more scatter (render.ballistic)
        from .ballistic import oblique_entry_factor

        T = T * oblique_entry_factor(scene.medium, s.normals, scene.light.to_light, scene.sample_thickness, E_lit.shape[1:])
    ET = E_lit * T if E_bounce is None else E_lit * T + E_bounce  # bounce light: the light's mode weights
    per_channel = jax.vmap(one_material, in_axes=(0, 0, 0, 0, eta_axis))
    if eta.shape[-1] == 1:  # static: 1 mode (depolarised)
        return per_channel((ET * wk[0] * s.areas[:, None]).T, med.sigma_a, med.sigma_s_prime, med.g, eta[..., 0]).T
    # 2 modes (independent): one gather for both, vmapped over the modes; the tree's lists, the gathered
    # points and the pair distances do not depend on the mode, so they stay unbatched (one walk for o and e)
    w = jnp.moveaxis((ET[None] * wk * s.areas[None, :, None]), 2, 1)  # (K, ch, M)
    both = jax.vmap(per_channel, in_axes=(0, None, None, None, -1))(w, med.sigma_a, med.sigma_s_prime, med.g, eta)  # (K, ch, N)
    return jnp.sum(both, axis=0).T


def _shared_indices(scene) -> bool:
    """True when the medium has one (n_o, Δn) for all channels (static: from shapes)."""
    return jnp.ndim(scene.medium.n_o) == 0 and jnp.ndim(scene.medium.delta_n) == 0


def gather_boundary(scene: Scene, settings: RenderSettings, channel_shape=None):
    """The per-sample boundary the gather weighs: ``(T, wk, eta)`` with ``T``
    ``(M, 1)`` (or ``(M, ch)`` per band) the entry transmittance T_o + T_e,
    ``wk`` ``(K, M, 1)`` (``(K, M, ch)``) the mode weights and ``eta``
    ``(M, K)`` (``(ch, M, K)``) the modes' relative indices
    (:func:`sample_boundary`, per band for a dispersive medium).
    :func:`birefjax.render.render_image` runs it as a stage of its own
    (``boundary``), so that the gather program, which then takes these as
    arrays, is the same for both variants of the cup where the profile has
    no cheaper form at one shared η (:func:`gather_settings`)."""
    if _shared_indices(scene):
        T, modes = sample_boundary(scene, settings)  # (M,), (M, K): shared by all channels
        return T[:, None], modes.weight.T[:, :, None], modes.eta
    ch = scene.medium.channel_shape if channel_shape is None else channel_shape
    med = scene.medium.channels(ch)
    T, modes = jax.vmap(lambda a, b: sample_boundary(scene, settings, a, b))(med.n_o, med.delta_n)  # (ch, M), (ch, M, K)
    return T.T, jnp.moveaxis(modes.weight, -1, 0).transpose(0, 2, 1), modes.eta


def gather_settings(settings: RenderSettings, profile_fn=None) -> RenderSettings:
    """The static settings the gather stage compiles with when the boundary
    comes from :func:`gather_boundary`: ``single_e`` matters there only
    through the one-η form (η as one scalar when the e-mode is off), which
    only profiles with material-hoisting hooks (``"mc_table"``'s one-row
    table) make cheaper; for the others (the dipole's per-sample ẑ_v is
    one array either way) it is set, so the isotropic and birefringent
    renders share one compiled gather."""
    from ..scatter import FunctionProfile, profile

    if settings.single_e or profile_fn is not None:
        return settings
    prof = profile(settings.profile)
    if isinstance(prof, FunctionProfile) and (prof.radial_hook is not None or prof.pair_hook is not None):
        return settings
    return settings.replace(single_e=True)


def _check_local(scene, settings, normals, thickness, profile_fn, plan):
    from .gather import WallPlan

    if settings.gather == "tree" and not isinstance(plan, WallPlan):
        raise InputError("render: settings.thickness = 'local' with gather = 'tree' needs the wall gather's interaction lists "
                         "(plan = render.gather.plan_wall_gather of the shading points; render_image builds them), or gather = "
                         "'dense'", key="gather")
    if settings.gather not in ("tree", "dense"):
        raise InputError(f"render: settings.gather = {settings.gather!r} must be resolved to 'tree' or 'dense' first", key="gather")
    if settings.footprint or profile_fn is not None:
        raise InputError("render: settings.thickness = 'local' takes the slab pair settings.slab_profile: "
                         "no footprint, no profile_fn", key="thickness")
    if normals is None or thickness is None or getattr(scene, "sample_thickness", None) is None:
        raise InputError("render: settings.thickness = 'local' needs the shading points' normals and thickness and "
                         "scene.sample_thickness (render.with_sample_thickness; render_image builds both)", key="thickness")


def _gather_through_walls(scene, settings, x, normals, thickness, w, sigma_a, sigma_s_prime, g, eta, plan=None):
    """One material's wall gather with the slab pair's kernel: dense
    (:func:`birefjax.render.gather.gather_walls`) or, with ``settings.gather
    = "tree"``, through ``scene.sample_tree`` and the wall lists ``plan``
    (:func:`birefjax.render.gather.gather_walls_tree`)."""
    from ..scatter import slab_pair_kernel
    from .gather import gather_walls, gather_walls_tree

    s = scene.samples
    k = slab_pair_kernel(settings.slab_profile, sigma_a, sigma_s_prime, eta, g=g, eta_rows=settings.slab_eta_rows)
    d_s = jnp.asarray(scene.sample_thickness, x.dtype)
    if settings.gather == "tree":
        return gather_walls_tree(x, jnp.asarray(normals, x.dtype), jnp.asarray(thickness, x.dtype), scene.sample_tree, s.normals, d_s,
                                 k.weigh(w), k.fn, plan=plan, sample_args=k.per_sample(s.n))
    return gather_walls(x, jnp.asarray(normals, x.dtype), jnp.asarray(thickness, x.dtype), s.points, s.normals, d_s,
                        k.weigh(w), k.fn, sample_args=k.per_sample(s.n), chunk_queries=settings.chunk_queries,
                        chunk_samples=settings.chunk_samples)


def gathered_profile(settings: RenderSettings, areas, profile_fn=None):
    """The :class:`birefjax.scatter.Profile` the gather sums: the registry's
    ``settings.profile`` (its own pair and radial kernels), or ``profile_fn``
    (a plain registry-signature function: summed pair by pair); with
    ``settings.footprint`` spread over the mean sample footprint
    (:func:`footprint_profile`)."""
    from ..scatter import FunctionProfile, profile

    prof = profile(settings.profile) if profile_fn is None else FunctionProfile("profile_fn", (), profile_fn)
    if settings.footprint:
        prof = footprint_profile(prof, jnp.sqrt(jnp.mean(areas) / (2 * jnp.pi)))
    return prof


def scatter_to_image(values, idx, n_valid, n_pixels, fill=0.0):
    """Host: put per-visible-pixel values ``(K, ...)`` back into a flat
    ``(P, ...)`` numpy image (the padding rows are dropped; a multi-host
    array is gathered from every process first)."""
    from ..parallel import to_host

    v = to_host(values)[:n_valid]
    out = np.full((n_pixels,) + v.shape[1:], fill, dtype=np.float32)
    out[np.asarray(idx)[:n_valid]] = v
    return out

