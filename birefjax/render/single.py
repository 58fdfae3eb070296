r"""Single scattering along the refracted view rays of one pixel (seed §III).

The term itself is the scattering module's
``birefjax.scatter.single_scattering_birefringent`` (seed eqs. 3–5 with
the physical o/e Fresnel weighting; marching and attenuation along the ray
directions); this module only adapts it to the image pass: per visible pixel
and channel, the camera-mode split (o, e) for the EXR channels
``single_o.*`` and ``single_e.*``, and the light entry distance (planar, or
ray cast through the BVH for ``entry_distance="mesh"``).

:func:`view_split` gives the view ray's o/e energy split at the surface
(specular reflection R and the exit factor of the multiple-scattering term).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class ViewSplit(NamedTuple):
    """Energy split of the (reversed) camera ray at the surface: the
    fractions of light leaving towards the camera from the o and e modes,
    and the specular reflectance (reciprocity)."""

    T_o: jnp.ndarray
    T_e: jnp.ndarray
    R: jnp.ndarray


def medium_channels(med) -> tuple:
    """Channel shape of a medium (:attr:`birefjax.medium.Medium.channel_shape`:
    ``()`` grey, ``(3,)`` RGB, ``(bands,)`` spectral or dispersive)."""
    return med.channel_shape


def _dispersive(med) -> bool:
    """Per-channel indices (a dispersive medium): the optics differ per channel."""
    return jnp.ndim(med.n_o) > 0 or jnp.ndim(med.delta_n) > 0


def view_split(medium, d, n, *, birefringent: bool, fresnel: str = "exact") -> ViewSplit:
    """``fresnel_split`` of the camera ray ``d`` at outward normal ``n``
    (``birefringent=False``: isotropic Fresnel at n_o, no e-ray traced).

    Scalar ``n_o``/``delta_n`` give scalar fields; per-channel indices
    (shape ``(ch,)``, a dispersive medium, :mod:`birefjax.render.spectral`)
    give ``(ch,)`` fields, one split per channel (vmapped)."""
    from ..optics import fresnel_dielectric, fresnel_split

    def one(n_o, delta_n):
        if not birefringent:
            R = fresnel_dielectric(jnp.abs(jnp.dot(d, n)), medium.n_outside, n_o).R
            return ViewSplit(1 - R, jnp.zeros_like(R), R)
        T_o, T_e, R = fresnel_split(d, -n, medium.optic_axis, medium.n_outside, n_o, delta_n=delta_n, method=fresnel)
        return ViewSplit(T_o, T_e, R)

    if not _dispersive(medium):
        return one(medium.n_o, medium.delta_n)
    ch = jnp.broadcast_shapes(jnp.shape(medium.n_o), jnp.shape(medium.delta_n))
    m = medium.channels(ch)
    return jax.vmap(one)(m.n_o, m.delta_n)


def mesh_entry_distance(bvh):
    """``entry_distance`` callback for ``"mesh"``: the light's path length
    from the surface to a sample point ``x`` along ``w`` (towards the
    light), by a ray cast through ``bvh``.

    A sample point counts as inside the solid only when the ray towards the
    light leaves it through a face whose outward normal faces along ``w``
    (``n_geometric · w > 0``). Points past the far side of a thin wall lie
    outside the medium (no scatterers there, and the ray cast then hits the
    back of a face or nothing); they get a far distance, so that
    e^{−σt s′} = 0 and they add nothing. (The earlier callback mapped a miss
    to s′ = 0, i.e. *unattenuated* light: with the σtc quantiles the deep
    samples of N ≳ 32 then carried weights growing like (1 − u)^(−G/(1+G)),
    and the image jumped by ≈ 10 % between N = 8 and 64 instead of
    converging.) A straight camera ray that crosses an air gap and enters
    the far wall again is still counted; its attenuation e^{−σt s} over the
    gap makes that negligible for the cup."""
    from ..geometry import closest_face

    on_face = mesh_entry_on_face(bvh)

    def entry(xx, w):
        return on_face(xx, w, closest_face(bvh, xx, w))

    return entry


def mesh_entry_on_face(bvh):
    """``entry_distance(x, w, face)`` callback: :func:`mesh_entry_distance`
    with the face given (cast from :func:`single_scatter_rays`): no traversal,
    only the hit recomputed on that face (:func:`birefjax.geometry.hit_on_face`).
    At the recorded points the same value and gradient as the cast (whose
    gradient holds the face too); at moved points (a new σt moves the
    σtc quantiles, a new η the refracted rays) the face is held: exact while
    the ray still leaves through it, else that face's plane."""
    from ..geometry import hit_on_face

    def entry(xx, w, face):
        h = hit_on_face(bvh, xx, w, face)
        # t > 0: a point moved out through the held face is outside the solid (as the cast finds), not at s' = 0
        inside = h.hit & (jnp.dot(w, h.normal_geometric) > 0) & (h.t > 0)
        far = jnp.asarray(jnp.finfo(h.t.dtype).max * 1e-3, h.t.dtype)
        return jnp.where(inside, h.t, far)

    return entry


def wall_behind(bvh, x, n, to_light):
    """``(t, lit)``: the thickness of the wall under surface point ``x``
    (outward unit normal ``n``), by a ray cast along −n to the first face it
    leaves the solid through, and whether light along ``to_light`` reaches
    that back face (it faces the light, and a shadow ray from it is free).
    No such face (a miss, or one tilted more than 60° from −n: not a wall
    with parallel faces) gives lit = False."""
    from ..geometry import intersect, occluded, offset_origin

    inward = -n
    o = offset_origin(x, n, inward, scale=bvh.scale)
    h = intersect(bvh, o, inward)
    nb = h.normal_geometric
    wall = h.hit & (jnp.dot(nb, inward) > 0.5)
    ob = offset_origin(h.point, nb, to_light, scale=bvh.scale)
    lit = wall & (jnp.dot(nb, to_light) > 0) & ~occluded(bvh, ob, to_light)
    t = jnp.where(wall, jnp.dot(h.point - x, inward), jnp.ones_like(h.t))
    return jnp.maximum(t, 0), lit


def single_scatter_view(scene, settings, x, n, d, lit=None, split=None, entry_faces=None):
    """``(L_o, L_e)``: single-scattered radiance towards the camera at one
    pixel, split by the camera-side mode (o, e), per channel, for the light's
    ``irradiance``.

    Evaluated by ``birefjax.scatter.single_scattering_birefringent``
    (Fresnel-weighted o/e legs, marching along the ray directions; see its
    docstring and ``papers/gao-xiao/rendering.md``) with ``return_modes`` and
    summed over the light modes; vmapped over the medium's channels (with
    per-channel ``n_o``/``delta_n`` of shape ``(ch,)`` — spectral bands with
    dispersion — the indices are vmapped too, so the o/e view and light
    refraction, walk-off and Fresnel split differ per channel). With
    ``settings.single_e`` off its static ``extraordinary=False`` path is used:
    no e-ray work is traced. ``"mesh"`` entry distances come from a ray cast
    through the scene's BVH (``birefjax.geometry.distance_to_surface``).

    ``lit`` (optional): the shadow flag of x; the term for light entering at
    x's own face is zeroed when it is False. With ``entry_distance="mesh"``
    the light entering through the *back face* of the wall under x is added
    (single-scattering transmission through a thin wall, e.g. the cup's far
    side lit through its opening): :func:`wall_behind` finds the face and its
    lit flag, and ``single_scattering_birefringent(..., thickness=t)`` gives
    the term for a wall with parallel faces (closed form); not with
    ``settings.thickness = "local"``, whose slab pair's back-face T already
    holds the k = 1 transmission (no double count). The mesh walk's
    once-scattered tally counts this light; the half-space term alone does
    not (``papers/gao-xiao-single-scattering.md``, the cup).

    ``split``: the light and view legs' o/e split, fields ``(2,)`` [light
    −ω_l, view d] (``fresnel_split`` at −n; :func:`birefjax.render.shade_surface`
    solves them with its others), for a medium with one index for all
    channels; None: computed here.

    ``entry_faces`` (with ``entry_distance="mesh"``): the faces the light's
    rays leave through at this pixel's quadrature points, ``(ch_medium, 2,
    2, N)`` (:func:`birefjax.render.stages.entry_faces_stage`, cast once per geometry, η
    and σt): the BVH is then not traversed, the entry distance is
    recomputed on each given face (:func:`mesh_entry_on_face`); None: cast here.
    """
    from ..scatter import single_scattering_birefringent

    med = scene.medium
    light = scene.light
    entry = None
    if settings.entry_distance == "mesh":
        entry = mesh_entry_distance(scene.bvh) if entry_faces is None else mesh_entry_on_face(scene.bvh)

    ch = jnp.broadcast_shapes(med.channel_shape, jnp.shape(light.irradiance))
    # the term is linear in the irradiance: evaluated per channel of the medium at unit irradiance, then
    # times the light's colour (a grey medium under an RGB light marches once, not three times)
    cm = med.channel_shape
    mc = med.channels(cm)
    sig_a, sig_s = mc.sigma_a.reshape(-1), mc.sigma_s.reshape(-1)
    E = jnp.broadcast_to(jnp.asarray(light.irradiance), ch)

    # the wall's once-scattered transmission: here with mesh entry distances, unless the walls' slab
    # pair already carries it (thickness = "local": its back face T holds every k >= 1)
    walls_carry_it = getattr(settings, "thickness", "semi_infinite") == "local"
    back = wall_behind(scene.bvh, x, n, light.to_light) if settings.entry_distance == "mesh" and not walls_carry_it else None

    def one(a, s_, n_o, delta_n, faces):
        kw = dict(irradiance=1.0, extraordinary=settings.single_e, fresnel_method=settings.fresnel, return_modes=True)
        args = (x, -d, n, light.to_light, a, s_, med.g, n_o, delta_n, med.optic_axis, med.n_outside)
        M = jnp.sum(single_scattering_birefringent(*args, n_samples=settings.samples_per_ray, entry_distance=entry,
                                                   split=None if _dispersive(med) else split, entry_data=faces, **kw), axis=0)
        if lit is not None:
            M = jnp.where(lit, M, jnp.zeros_like(M))
        if back is not None:
            t, lit_back = back
            Mb = jnp.sum(single_scattering_birefringent(*args, thickness=t, **kw), axis=0)
            M = M + jnp.where(lit_back, Mb, jnp.zeros_like(Mb))
        return M  # (camera mode o, e)

    faces = None if entry is None else entry_faces
    if not _dispersive(med):  # one index for all channels: closed over
        L = jax.vmap(lambda a, s_, f: one(a, s_, med.n_o, med.delta_n, f))(sig_a, sig_s, faces)  # (ch_medium, 2)
    else:  # dispersive: the refraction, split and marching differ per channel
        L = jax.vmap(one)(sig_a, sig_s, mc.n_o.reshape(-1), mc.delta_n.reshape(-1), faces)  # (ch_medium, 2)
    L_o = jnp.broadcast_to(L[:, 0].reshape(cm), ch) * E if settings.single_o else jnp.zeros(ch, x.dtype)
    L_e = jnp.broadcast_to(L[:, 1].reshape(cm), ch) * E if settings.single_e else jnp.zeros(ch, x.dtype)
    return L_o, L_e


def single_scatter_rays(scene, settings, x, n, d):
    """The light rays of :func:`single_scatter_view`'s ``entry_distance =
    "mesh"`` casts at one pixel: ``(ch_medium, 2, 2, N, 6)`` [channel, light
    mode a, camera mode b, quadrature point k, (origin, direction towards
    the light)], from the same term with ``record_entry``
    (:func:`birefjax.scatter.single_scattering`), so the points are the
    shading's. They depend on the geometry, the pixel, the light direction,
    the indices (n_o, Δn, optic axis, n_outside: the refracted rays and G)
    and σt per channel (the σtc quantiles s_k = −ln(1 − u_k)/(σt(1 + G))),
    not on σa, σs apart from their sum, nor on g or the light's colour.
    :func:`birefjax.render.stages.entry_faces_stage` casts them;
    ``single_scatter_view(..., entry_faces=...)`` then recomputes the
    distances on the faces hit (:func:`mesh_entry_on_face`)."""
    from ..scatter import single_scattering_birefringent

    med = scene.medium
    mc = med.channels(med.channel_shape)
    sig_a, sig_s = mc.sigma_a.reshape(-1), mc.sigma_s.reshape(-1)
    ray = lambda xx, w: jnp.concatenate([xx, w])

    def one(a, s_, n_o, delta_n):
        return single_scattering_birefringent(x, -d, n, scene.light.to_light, a, s_, med.g, n_o, delta_n, med.optic_axis, med.n_outside,
                                              irradiance=1.0, extraordinary=settings.single_e, fresnel_method=settings.fresnel,
                                              n_samples=settings.samples_per_ray, entry_distance=ray, record_entry=True)

    if not _dispersive(med):
        return jax.vmap(lambda a, s_: one(a, s_, med.n_o, med.delta_n))(sig_a, sig_s)
    return jax.vmap(one)(sig_a, sig_s, mc.n_o.reshape(-1), mc.delta_n.reshape(-1))
