"""The single-scattering + multiple-scattering image pass (the seed's cup).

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

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_normalize
from .camera import PinholeCamera, camera_rays
from .gather import gather, gather_compiler_options
from .settings import RenderSettings


def centroid_samples(mesh, n_target: int, *, dtype=None):
    """A deterministic sample set on ``mesh`` itself: every face is cut into
    k² congruent sub-triangles (k = round(√(n_target / F)), at least 1) and
    each contributes its centroid, area A/k² and the face's outward normal —
    a midpoint quadrature of the surface. Points lie exactly on the render
    mesh (shadow rays start on its surface) and, unlike random points, show
    no clumping noise in the gather. Returns ``birefjax.geometry.MeshSamples``
    with about ``F k²`` points."""
    from ..geometry import MeshSamples

    F = mesh.n_faces
    k = max(1, int(round(float(np.sqrt(n_target / F)))))
    bary = []
    for i in range(k):
        for j in range(k - i):
            bary.append(((i + 1 / 3) / k, (j + 1 / 3) / k))
            if i + j <= k - 2:
                bary.append(((i + 2 / 3) / k, (j + 2 / 3) / k))
    uv = np.asarray(bary)  # (k², 2): weights of v1, v2
    tris = mesh.triangles()  # (F, 3, 3)
    w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)  # (k², 3)
    pts = np.einsum("sk,fkd->fsd", w, tris).reshape(-1, 3)
    areas = np.repeat(mesh.face_areas() / (k * k), k * k)
    normals = np.repeat(mesh.face_normals(), k * k, axis=0)
    tri = np.repeat(np.arange(F, dtype=np.int32), k * k)
    as_j = lambda a: jnp.asarray(a, dtype=dtype)
    return MeshSamples(as_j(pts), as_j(normals), as_j(areas), jnp.asarray(tri), {})


def resolve_profile(name: str):
    """The registered profile ``f(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs) -> Rd``
    called ``name`` (:func:`birefjax.scatter.profile`; unknown names raise
    :class:`birefjax.errors.InputError`)."""
    from ..scatter import profile

    return profile(name)


class Scene(eqx.Module):
    """Everything a render needs besides the static settings.

    - ``medium``: :class:`~birefjax.medium.Medium` (traced values).
    - ``camera``: :class:`~birefjax.render.camera.PinholeCamera`.
    - ``bvh``: ``birefjax.geometry.BVH`` of the translucent solid.
    - ``samples``: ``birefjax.geometry.MeshSamples`` for the gather.
    - ``light``: ``birefjax.geometry.DirectionalLight`` (``to_light``,
      ``irradiance`` per channel).
    - ``light_angular_radius``: radians; the light's disk as seen in the
      specular reflection.
    - ``background``: ``(ch,)`` radiance of the environment (seen directly and
      in the specular reflection).
    - ``sample_tree``: :class:`birefjax.render.SampleTree` of
      ``samples.points`` for ``RenderSettings(gather="tree")`` (geometry
      only: a new medium or light keeps it; :func:`with_sample_tree`), or
      None. :func:`render_image` checks it against the points (fingerprint)
      and builds it for that call when it is missing or stale.
    """

    medium: object
    camera: PinholeCamera
    bvh: object
    samples: object
    light: object
    light_angular_radius: jnp.ndarray
    background: jnp.ndarray
    sample_tree: object = None


def with_sample_tree(scene: Scene, *, leaf_size: int | None = None) -> Scene:
    """``scene`` with the cluster tree of its sample points attached
    (:func:`birefjax.render.build_sample_tree`, host work, once per sample
    set); kept when it already holds the tree of these points."""
    from .tree import DEFAULT_LEAF_SIZE, build_sample_tree, points_fingerprint

    pts = np.asarray(scene.samples.points)
    t = scene.sample_tree
    if t is not None and t.n_samples == pts.shape[0] and t.fingerprint == points_fingerprint(pts) and leaf_size in (None, t.leaf_size):
        return scene
    tree = build_sample_tree(pts, leaf_size=DEFAULT_LEAF_SIZE if leaf_size is None else leaf_size, dtype=scene.samples.points.dtype)
    return eqx.tree_at(lambda s: s.sample_tree, scene, tree, is_leaf=lambda x: x is None)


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
    T_view: jnp.ndarray  # 1 − R of the view ray (both modes), for the exit of S_d


def _environment(scene, omega):
    """Radiance arriving from direction ``omega`` (towards the source):
    uniform background plus the light's disk of angular radius ρ with
    radiance E / (π ρ²) (so that it delivers irradiance ≈ E)."""
    rho = scene.light_angular_radius
    cosang = jnp.dot(omega, scene.light.to_light)
    in_disk = cosang >= jnp.cos(rho)
    disk = scene.light.irradiance / (jnp.pi * rho * rho)
    return scene.background + jnp.where(in_disk, disk, jnp.zeros_like(disk))


def shade_surface(scene: Scene, settings: RenderSettings, x, n, d, lit) -> SurfaceShading:
    """Stage 3 for a list of visible surface points (vmapped here).

    ``x`` hit points ``(K, 3)``, ``n`` outward normals, ``d`` camera ray
    directions, ``lit`` shadow flags. Terms off in ``settings`` are not traced.
    """
    med = scene.medium
    ch = jnp.broadcast_shapes(med.channel_shape, jnp.shape(scene.light.irradiance))

    from .single import single_scatter_view, view_split

    def one(xi, ni, di, li):
        R = view_split(med, di, ni, birefringent=settings.single_e, fresnel=settings.fresnel).R
        zeros = jnp.zeros(ch, xi.dtype)
        spec = zeros
        if settings.specular:
            refl = di - 2 * jnp.dot(di, ni) * ni
            spec = jnp.broadcast_to(R * _environment(scene, safe_normalize(refl)), ch)
        s_o = zeros
        s_e = zeros
        if settings.single_o or settings.single_e:
            s_o, s_e = single_scatter_view(scene, settings, xi, ni, di)
            s_o = jnp.broadcast_to(jnp.where(li, s_o, 0), ch)
            s_e = jnp.broadcast_to(jnp.where(li, s_e, 0), ch)
        T_view = jnp.broadcast_to(1 - R, ch)
        return SurfaceShading(spec, s_o, s_e, T_view)

    return jax.vmap(one)(x, n, d, lit)


def footprint_profile(profile_fn, footprint):
    r"""The profile spread over a sample's footprint, energy exactly kept.

    A point sample stands for an area A_j; evaluating Rd at the point makes
    the sharp near field (width ~ z_r) show each sample as a spot when the
    spacing is not well below the mean free path (Jensen & Buhler 2002 ask
    for spacing < ℓ). With b = ``footprint`` (the rms distance from a
    point to a disk of area A, $\sqrt{A/(2\pi)}$):

    $K(r) = R_d(\sqrt{r^2 + b^2}) + E_b\,\frac{e^{-r^2/(2b^2)}}{2\pi b^2}$,
    $E_b = \int_0^b R_d(u)\,2\pi u\,du$ (16-point Gauss–Legendre),

    so that $\int K\,2\pi r\,dr = \int R_d\,2\pi r\,dr$ (the substitution
    u² = r² + b² shows the first term misses exactly E_b). K → R_d for r ≫ b.
    """
    import numpy as np

    xg, wg = np.polynomial.legendre.leggauss(16)

    def K(r, sigma_a, sigma_s_prime, eta, *, g=0.0):
        b = jnp.asarray(footprint, r.dtype)
        u = b * (jnp.asarray(xg, r.dtype) + 1) / 2
        E_b = jnp.sum(jnp.asarray(wg, r.dtype) * profile_fn(u, sigma_a, sigma_s_prime, eta, g=g) * 2 * jnp.pi * u) * b / 2
        return profile_fn(jnp.sqrt(r * r + b * b), sigma_a, sigma_s_prime, eta, g=g) + E_b * jnp.exp(-(r * r) / (2 * b * b)) / (2 * jnp.pi * b * b)

    return K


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


def multiple_scattering(scene: Scene, settings: RenderSettings, x, T_view, E_lit, *, profile_fn=None, plan=None, devices=None):
    """Stage 4: L_ms(x) = (1/π) T_view Σ_j (T_o,j + T_e,j) E_j A_j Σ_k w_jk Rd(|x − x_j|; η_jk).

    ``E_lit`` ``(M, ch_medium)``: max(n·ω, 0) V per unit light irradiance at
    each sample before the surface (:func:`irradiance_stage`; the light's
    ``irradiance`` multiplies the result); T_o,j + T_e,j its entry
    transmittance (:func:`sample_transmittance`).

    Birefringent multiple scattering follows the package's one boundary
    model, :func:`birefjax.scatter.boundary_modes` (default depolarised: one
    mode η_mix = ½(η_o + η̄_e(n_j)), η̄_e the effective e-mode index at the
    entry sample's normal; papers/birefringent-multiple-scattering.md),
    evaluated once per sample and passed to the gather as a per-sample
    profile argument, one gather per boundary mode k (linear in the
    weights). With ``settings.single_e`` False, η = n_o/n_outside for every
    sample and no e-mode quantity is traced; at Δn = 0 the two coincide. A
    medium with per-band indices (``n_o``, ``delta_n`` of shape ``(ch,)``,
    dispersion) gets T_j and the modes per band. The medium's ``g`` is passed
    to the profile (diffusion profiles ignore it).

    The classical dipole (``settings.profile == "dipole"``, no footprint,
    no ``profile_fn``) goes through :func:`birefjax.render.gather_dipole`
    (constants per material and per sample hoisted out of the pair loop);
    other profiles through the generic :func:`birefjax.render.gather`, with
    the profile's registered pair-loop form where it has one
    (:func:`birefjax.scatter.profile_pair_kernel`; ``"mc_table"``: a 1-D
    table in r built once per channel, :mod:`birefjax.scatter.tabulated_radial`;
    with ``single_e`` off every sample shares η, and the hooks get it as a
    scalar: the table sampled at that η, one read per pair).
    With ``settings.gather == "tree"`` the same sums go through
    :func:`birefjax.render.gather_tree` over ``scene.sample_tree`` at
    ε = ``settings.gather_accuracy`` (the dipole with the same hoisted
    constants, z_v(η_j) as the per-sample argument; other profiles with
    η_j), the per-call cluster moments taken from these weights.
    ``profile_fn``: registry signature ``f(r, sigma_a, sigma_s_prime, eta, *, g=0.0)``.
    ``plan``: the tree's interaction lists for ``x``
    (:func:`birefjax.render.tree.plan_tree_gather`; :func:`render_image`
    builds them on the host), else the in-program walk. ``devices``: where
    the lists' query blocks run (:func:`birefjax.render.gather_tree`; None:
    one device, the caller splits the points).
    """
    from .gather import gather_dipole

    med = scene.medium.channels(E_lit.shape[1:])
    s = scene.samples
    if jnp.ndim(scene.medium.n_o) == 0 and jnp.ndim(scene.medium.delta_n) == 0:
        T, modes = sample_boundary(scene, settings)  # (M,), (M, K): shared by all channels
        T = T[:, None]
        wk = modes.weight.T[:, :, None]  # (K, M, 1)
        eta_axis = None
    else:  # per-band indices (dispersion): entry split and modes per band
        T, modes = jax.vmap(lambda a, b: sample_boundary(scene, settings, a, b))(med.n_o, med.delta_n)  # (ch, M), (ch, M, K)
        T = T.T  # (M, ch)
        wk = jnp.moveaxis(modes.weight, -1, 0).transpose(0, 2, 1)  # (K, M, ch)
        eta_axis = 0
    kw = dict(chunk_queries=settings.chunk_queries, chunk_samples=settings.chunk_samples)
    uniform_eta = not settings.single_e  # η = n_o/n_outside at every sample (sample_boundary): hooks take it as a scalar
    dipole = profile_fn is None and settings.profile == "dipole" and not settings.footprint
    pair = None  # a registered pair-loop form (material hoisted out of the pairs), dense gather only
    if not dipole and profile_fn is None and not settings.footprint and settings.gather != "tree":
        from ..scatter import profile_pair_kernel

        pair = profile_pair_kernel(settings.profile)
    if not dipole:
        if profile_fn is None:
            profile_fn = resolve_profile(settings.profile)
        if settings.footprint:
            profile_fn = footprint_profile(profile_fn, jnp.sqrt(jnp.mean(s.areas) / (2 * jnp.pi)))
    if settings.gather == "tree":
        radial = None  # a registered material-hoisted form k(r, η) (η aggregated per cluster)
        if not dipole and not settings.footprint and profile_fn is resolve_profile(settings.profile):
            from ..scatter import profile_radial_kernel

            radial = profile_radial_kernel(settings.profile)
        f = _tree_gather_fn(scene, settings, x, profile_fn if not dipole else None, plan, radial=radial, devices=devices,
                            uniform_eta=uniform_eta)
    elif dipole:
        f = lambda wc, a, sp, g, et: gather_dipole(x, s.points, wc, a, sp, et, **kw)
    elif pair is not None:
        def f(wc, a, sp, g, et):
            kern, args = pair(a, sp, et[0] if uniform_eta else et, g=g)
            return gather(x, s.points, wc, kern, sample_args=args, squared_distance=True, **kw)
    else:
        f = lambda wc, a, sp, g, et: gather(
            x, s.points, wc, lambda r, e: profile_fn(r, a, sp, e, g=g), sample_args=(et,), **kw,
        )
    M = 0
    for k in range(modes.eta.shape[-1]):  # static: 1 (depolarised) or 2 (independent) modes
        w = (E_lit * T * wk[k] * s.areas[:, None]).T  # (ch, M)
        M = M + jax.vmap(f, in_axes=(0, 0, 0, 0, eta_axis))(w, med.sigma_a, med.sigma_s_prime, med.g, modes.eta[..., k]).T  # (K, ch)
    return T_view * (M * scene.light.irradiance) / jnp.pi


def _tree_gather_fn(scene: Scene, settings: RenderSettings, x, profile_fn, plan=None, radial=None, devices=None,
                    uniform_eta=False):
    """``f(w, σa, σs′, g, η) -> (K,)`` of :func:`multiple_scattering` through
    :func:`birefjax.render.gather_tree`; ``profile_fn`` None: the classical
    dipole with its constants hoisted (as :func:`birefjax.render.gather_dipole`);
    ``radial`` (:func:`birefjax.scatter.profile_radial_kernel`): the profile's
    material-hoisted ``kernel(r, η)``, built once per material, or with
    ``uniform_eta`` (every sample has the same η) ``kernel(r)`` at that η.
    ``devices``: those the lists split over (None: one device)."""
    from ..errors import InputError
    from .tree import SampleTree, gather_tree

    tree = scene.sample_tree
    if not isinstance(tree, SampleTree) or tree.n_samples != scene.samples.n:
        raise InputError("render: settings.gather = 'tree' needs scene.sample_tree built for scene.samples "
                         "(render.image.with_sample_tree, or render_image builds it)")
    m = tree.n_samples
    kw = dict(accuracy=settings.gather_accuracy, query_block=settings.gather_query_block or None, plan=plan, devices=devices or 1)
    if profile_fn is None:
        from .._numerics import promote_floats
        from ..scatter import dipole_optical, dipole_optical_constants

        def f(wc, a, sp, g, et):
            a, sp, et = promote_floats(a, sp, et)
            scale, st, mu, zv = dipole_optical_constants(a, sp, et)
            prof = lambda r, zj: dipole_optical((r * st) ** 2, mu, zj)
            return gather_tree(x, tree, wc * scale, prof, sample_args=(jnp.broadcast_to(zv, (m,)),), **kw)

        return f
    if radial is not None and uniform_eta:
        return lambda wc, a, sp, g, et: gather_tree(x, tree, wc, radial(a, sp, g=g, eta=et[0]), **kw)
    if radial is not None:
        return lambda wc, a, sp, g, et: gather_tree(x, tree, wc, radial(a, sp, g=g), sample_args=(jnp.broadcast_to(et, (m,)),), **kw)
    return lambda wc, a, sp, g, et: gather_tree(
        x, tree, wc, lambda r, e: profile_fn(r, a, sp, e, g=g), sample_args=(jnp.broadcast_to(et, (m,)),), **kw
    )


def scatter_to_image(values, idx, n_valid, n_pixels, fill=0.0):
    """Host: put per-visible-pixel values ``(K, ...)`` back into a flat
    ``(P, ...)`` numpy image (the padding rows are dropped; a multi-host
    array is gathered from every process first)."""
    from ..parallel import to_host

    v = to_host(values)[:n_valid]
    out = np.full((n_pixels,) + v.shape[1:], fill, dtype=np.float32)
    out[np.asarray(idx)[:n_valid]] = v
    return out


# ---------------------------------------------------------------------------
# Driver: all stages, with compile and run times kept apart.
# ---------------------------------------------------------------------------

# XLA options for the shading stage when its run time is small next to its
# compile time (``render_image(fast_compile=True)``, the CI smoke size): no
# LLVM backend optimisation. Same program, same results up to rounding.
# Only the shading stage uses it: with the BVH passes (visibility,
# irradiance) at this level the traversal missed rays aimed exactly at a mesh
# vertex (69 of 3202 vertex/edge-aimed rays on a sphere, float32; none at the
# default level, and the same rays' triangle tests hit at both levels), and
# compiling those two passes at the default level costs the smoke cup only
# +0.4 s (14.0 → 14.4 s wall, papers/gao-xiao/rendering.md).
FAST_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}


def compile_stage(fn, *args, compiler_options=None, **kw):
    """Ahead-of-time compile ``fn(*args, **kw)`` (arrays traced, everything
    else static, as ``eqx.filter_jit`` would). Returns ``(call, compile_s)``
    where ``call()`` runs the compiled program on these arguments; the
    program comes from the library's one keyed cache
    (:func:`birefjax.cache.compile_cached`), so new array values (material,
    light) never recompile."""
    from ..cache import compile_cached

    return compile_cached(fn, *args, compiler_options=compiler_options, **kw)


def _timed(timings, name, fn, *args, compiler_options=None, **kw):
    """Compile (timed as ``name.compile_s``, 0 when cached) and run once
    (``name.run_s``)."""
    import time

    call, compile_s = compile_stage(fn, *args, compiler_options=compiler_options, **kw)
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    if timings is not None:
        timings.add(f"{name}.compile_s", compile_s)
        timings.add(f"{name}.run_s", time.perf_counter() - t0)
    return out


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


@functools.lru_cache(maxsize=64)
def _split_points(fn, devices: tuple, batched: tuple):
    """``fn(scene, settings, *args, **kw)`` with the per-point ``args``
    (``batched``) split over ``devices`` (:func:`birefjax.parallel.split_batch`);
    ``scene``, ``settings`` and the other args replicated. Cached, so the
    compiled stage is reused."""
    from ..parallel import split_batch

    def stage(scene, settings, *args, **kw):
        return split_batch(lambda *a: fn(scene, settings, *a, **kw), devices, batched)(*args)

    stage.__name__ = f"{fn.__name__}_split"
    return stage


def _on_devices(fn, devices: tuple, batched: tuple):
    return fn if len(devices) < 2 else _split_points(fn, devices, batched)


def render_image(scene: Scene, settings: RenderSettings, *, timings=None, prefix: str = "", visibility=None, irradiance=None, block: int = 2048, fast_compile: bool = False, devices=None) -> dict:
    """Render all terms of ``scene``. Returns numpy images ``(H, W, ch)``:
    ``total``, ``single_o``, ``single_e``, ``multiple``, ``specular``,
    ``background`` and ``(H, W)`` ``depth``, ``mask``; plus ``visibility``
    and ``irradiance`` (reusable by a second variant with the same camera,
    mesh and light).

    Stage timings go to ``timings`` (a :class:`birefjax.timing.Timings`) as
    ``{prefix}{stage}.compile_s`` / ``.run_s``. ``fast_compile``: compile
    the shading stage with :data:`FAST_COMPILE_OPTIONS` (for small images,
    where compile dominates; the BVH passes and the gather keep full
    optimisation).

    Multiple scattering: the gather runs over the lit samples only (exact:
    the others have weight 0) and ``settings.gather = "auto"`` is resolved
    by :func:`birefjax.render.gather_plan.choose_gather` (``gather_method``
    in the result); the tree's interaction lists are built on the host and
    cached (:mod:`birefjax.render.gather_plan`).

    ``devices`` (:func:`birefjax.parallel.resolve_devices`; default all local
    devices of the default backend): the shading and the gather split the
    visible pixels (query points) over a device mesh (``jax.shard_map``,
    scene and samples replicated); each pixel's value is the one-device
    value (papers/devices.md). The tree gather's interaction lists
    (:mod:`birefjax.render.gather_plan`) split their query blocks over the
    same devices inside :func:`birefjax.render.gather_tree` (with several
    processes, the devices of all of them). The visibility and irradiance
    passes (BVH traversal) run on one device.
    ``n_devices`` in the result.
    """
    import math

    from ..parallel import note_devices, resolve_devices

    devs = resolve_devices(devices)
    fc = FAST_COMPILE_OPTIONS if fast_compile else None
    cam = scene.camera
    H, W = cam.height, cam.width
    P = H * W
    if visibility is None:
        visibility = _timed(timings, f"{prefix}visibility", primary_visibility, scene.bvh, cam, scene.light.to_light, block=block)
    vis = visibility
    idx, n_valid = compact_indices(vis.mask, math.lcm(block, len(devs)))
    j = jnp.asarray(idx)
    x, n, d, lit = vis.point[j], vis.normal[j], vis.direction[j], vis.lit[j]
    shade = _on_devices(shade_surface, devs, (True, True, True, True))
    sh = _timed(timings, f"{prefix}shade", shade, scene, settings, x, n, d, lit, compiler_options=fc)
    note_devices("render.shade", len(devs))
    ch = sh.specular.shape[1:]
    multiple = jnp.zeros_like(sh.specular)
    if settings.multiple:
        from .gather_plan import cached_plan, choose_gather, lit_samples, lit_subset

        if irradiance is None:
            irradiance = _timed(timings, f"{prefix}irradiance", irradiance_stage, scene)
        lit = lit_samples(irradiance)  # host: unlit samples add exactly nothing (render.gather_plan)
        settings = settings.replace(gather=choose_gather(settings, int(lit.sum())))
        gscene, girr, plan = scene, irradiance, None
        if settings.gather == "tree":  # host: the tree of these points (kept when it matches, else built)
            import time

            t0 = time.perf_counter()
            tree0 = scene.sample_tree
            gscene = with_sample_tree(scene)
            if timings is not None and gscene.sample_tree is not tree0:
                timings.add(f"{prefix}sample_tree.build_s", time.perf_counter() - t0)
            if settings.gather_query_block == 0:  # host: static block size from these points
                from .tree import default_query_block

                settings = settings.replace(gather_query_block=default_query_block(np.asarray(x)[: max(1, int(n_valid))], gscene.sample_tree))
            t0 = time.perf_counter()  # host: interaction lists of these points (cached: a new material reuses them)
            plan = cached_plan(x, gscene.sample_tree, settings.gather_accuracy, settings.gather_query_block, lit)
            if timings is not None:
                timings.add(f"{prefix}gather_plan.build_s", time.perf_counter() - t0)
        else:
            gscene, girr = lit_subset(scene, irradiance, lit)
        # dense gather: the points split over the devices here; the tree's interaction lists: their query
        # blocks split inside gather_tree (each device sums whole blocks; several processes: all their devices)
        ms = _on_devices(multiple_scattering, devs, (True, True, False)) if plan is None else multiple_scattering
        multiple = _timed(timings, f"{prefix}gather", ms, gscene, settings, x, sh.T_view, girr, plan=plan,
                          devices=None if plan is None else devs, compiler_options=gather_compiler_options())
        note_devices("render.gather", len(devs))
    img = lambda v: scatter_to_image(v, idx, n_valid, P).reshape((H, W) + ch)
    out = {
        "specular": img(sh.specular),
        "single_o": img(sh.single_o),
        "single_e": img(sh.single_e),
        "multiple": img(multiple),
    }
    mask = np.asarray(vis.mask).reshape(H, W)
    bg = np.broadcast_to(np.asarray(scene.background, np.float32), ch)
    out["background"] = np.where(mask[..., None], 0.0, bg).astype(np.float32)
    out["total"] = (out["specular"] + out["single_o"] + out["single_e"] + out["multiple"] + out["background"]).astype(np.float32)
    out["depth"] = np.asarray(vis.depth, np.float32).reshape(H, W)
    out["mask"] = mask.astype(np.float32)
    out["visibility"] = vis
    out["irradiance"] = irradiance
    out["n_visible"] = n_valid
    out["n_devices"] = len(devs)
    out["gather_method"] = settings.gather if settings.multiple else None  # "auto" resolved
    return out
