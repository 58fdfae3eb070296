r"""Single scattering below a smooth dielectric boundary (Jensen et al. 2001; Hery 2003)
and its birefringent extension (Gao & Xiao, seed eqs. 3–5).

Geometry and conventions (one shaded point, callers ``vmap``):

- ``x_o`` surface point, ``normal`` its *outward* unit normal.
- ``w_o`` unit direction from ``x_o`` towards the viewer, ``w_i`` unit
  direction towards a *directional* light (both point away from the surface).
- The light delivers irradiance ``irradiance`` (E⊥, W mm⁻²) on a plane
  perpendicular to ``w_i``; the result is the once-scattered outgoing radiance
  L_o(x_o, w_o) (W mm⁻² sr⁻¹). For an environment/area light integrate over
  w_i with E⊥ = L_i dω.
- Inside the medium, the camera ray is refracted at x_o and marched,
  ``x(s) = x_o + s ŝ_c`` (s geometric length); light reaches x(s) after a
  refracted path s′_i from its entry point x_i, given by the planar
  approximation $s'_i = z/|\hat s_l\cdot\mathbf n|$ (z = depth of x(s)) or by a
  user callback ``entry_distance(x, w_light_internal) -> distance``
  (``w_light_internal`` = unit direction from x towards the light inside the
  medium, i.e. the reversed refracted light ray; the renderer intersects the
  mesh). The Fresnel factor and the refracted light direction use the normal
  at x_o for both (Jensen's and Hery's approximation).

Defining integral (``radiometry="physical"``, the default): with T_in, T_out
the unpolarised Fresnel transmittances (outside → inside at |n·w_i|, and
inside → outside towards w_o), μ′_i = |n·ŝ_l| and η = n_medium/n_outside,

$L_o = E_\perp\,\frac{\cos\theta_i}{\mu'_i}\,\frac{T_{in}T_{out}}{\eta^2}\,\sigma_s
\int_0^\infty p(\hat k_l\cdot(-\hat k_c))\,e^{-\sigma_t s}\,e^{-\sigma_t s'_i(s)}\,ds$.

The factor cosθ_i/μ′_i converts the irradiance to the flux density of the
refracted beam and 1/η² is the radiance change on leaving the denser medium
(radiance/n² is invariant). For a flat surface $s'_i = sG$ with
$G = |\mathbf n\cdot\hat s_c|/|\mathbf n\cdot\hat s_l|$ and the integral is
$p/\sigma_{tc}$, $\sigma_{tc} = \sigma_t(1+G)$ (Jensen's combined extinction):
the Hanrahan–Krueger single-scatter BRDF $f = \alpha T_{in}T_{out}p/(\eta^2(\mu'_i+\mu'_o))$,
which is reciprocal. ``radiometry="jensen"`` evaluates the paper's printed
form $L_o = \sigma_s F p \int e^{-\sigma_t(s+s'_i)} ds\,L_i$ (no cosθ_i/μ′_i,
no 1/η²; ``irradiance`` plays L_i dω), i.e. the seed's eq. (3) once its
$e^{-s'_i\sigma_t}e^{-s'_o\sigma_t}/\sigma_{tc}$ is read as the σtc-sampled
estimator of the integral.

HG phase convention: the deflection cosine between propagation directions
(see :mod:`birefjax.scatter.phase`): light arrives travelling along ŝ_l
(k̂_l), leaves towards the camera travelling along −ŝ_c (−k̂_c).

Quadrature along the camera ray (``n_samples`` static, N):
``sampling="sigma_tc"`` (default) uses the quantiles
$s_k = -\ln(1-u_k)/\sigma_{tc}$, $u_k = (k + \text{jitter})/N$, weight
$e^{-\sigma_t(s_k+s'_i)}/(\sigma_{tc}e^{-\sigma_{tc}s_k})$ — exact for any N on a
flat surface; ``"sigma_t"`` uses rate σt and weight $e^{-\sigma_t s'_i}/\sigma_t$.
``jitter`` = 0.5 gives the deterministic midpoint rule; pass a uniform random
number for an unbiased stratified Monte Carlo estimate.

Equation → function map: ``papers/gao-xiao-single-scattering.md``.
"""

import functools

import jax
import jax.numpy as jnp

from ..optics import (
    fresnel_dielectric,
    fresnel_split,
    refract_extraordinary,
    refract_ordinary,
)
from .phase import hg_phase

__all__ = ["single_scattering", "single_scattering_birefringent", "planar_entry_distance"]


def planar_entry_distance(depth, cos_light_internal):
    r"""Jensen's planar refracted light path $s'_i = z/|\hat s_l\cdot\mathbf n|$, mm.

    For a flat boundary this is exact (it equals Jensen/Hery's
    $s_i|\omega_i\cdot n|/\sqrt{1-(1/\eta)^2(1-|\omega_i\cdot n|^2)}$ for an
    isotropic medium, written with the refracted cosine).
    """
    return depth / jnp.abs(cos_light_internal)


def _check(sampling, radiometry):
    if sampling not in ("sigma_tc", "sigma_t"):
        raise ValueError(f"sampling must be 'sigma_tc' or 'sigma_t', got {sampling!r}")
    if radiometry not in ("physical", "jensen"):
        raise ValueError(f"radiometry must be 'physical' or 'jensen', got {radiometry!r}")


def _ray_integral(x_o, normal, ray_c, ray_l, k_c, k_l, sigma_t, g, n_samples, sampling, jitter, entry_distance, thickness=None,
                  entry_data=None, record_entry=False):
    r"""$\int_0^\infty p\,e^{-\sigma_t s}e^{-\sigma_t s'_i(s)}\,ds$ along camera ray ``ray_c``
    for a light leg along ``ray_l`` (both unit, into the medium).

    ``entry_data`` ``(N, ...)``: per quadrature point, the third argument of
    ``entry_distance(x, w, data_k)``; ``record_entry``: return the
    callback's ``(N, ...)`` outputs at the quadrature points instead.

    ``thickness`` t (light entering through the parallel back face of a wall,
    :func:`single_scattering_transmitted`): $s'_i = (t - s\mu_c)/\mu_l$ for
    $s \le t/\mu_c$, in closed form
    $p\,\frac{t}{\mu_c}\,\frac{e^{-a}-e^{-b}}{b-a}$, a = σt t/μ_l, b = σt t/μ_c."""
    dtype = jnp.result_type(sigma_t, ray_c)
    mu_c = jnp.abs(jnp.dot(ray_c, normal))
    mu_l = jnp.abs(jnp.dot(ray_l, normal))
    p = hg_phase(jnp.clip(-jnp.dot(k_l, k_c), -1.0, 1.0), g)
    if thickness is not None:
        tiny = jnp.finfo(dtype).tiny
        a = sigma_t * thickness / jnp.maximum(mu_l, tiny)
        b = sigma_t * thickness / jnp.maximum(mu_c, tiny)
        # (e^{−a} − e^{−b})/(b − a) = e^{−min(a,b)} (1 − e^{−|b−a|})/|b−a|: symmetric, no overflow, → e^{−a} at b → a
        d = jnp.abs(b - a)
        small = d < 1e-4
        d_safe = jnp.where(small, 1.0, d)
        phi = jnp.where(small, 1 - 0.5 * d, -jnp.expm1(-d_safe) / d_safe)
        return p * thickness / jnp.maximum(mu_c, tiny) * jnp.exp(-jnp.minimum(a, b)) * phi
    G = mu_c / mu_l
    rate = sigma_t * (1 + G) if sampling == "sigma_tc" else sigma_t
    u = (jnp.arange(n_samples, dtype=dtype) + jitter) / n_samples
    s = -jnp.log1p(-u) / rate
    if entry_distance is None:
        s_i = planar_entry_distance(s * mu_c, mu_l)
    else:
        x = x_o[None, :] - 0 * s[:, None] + s[:, None] * ray_c[None, :]
        if entry_data is None:
            s_i = jax.vmap(lambda xx: entry_distance(xx, -ray_l))(x)
        else:
            s_i = jax.vmap(lambda xx, dk: entry_distance(xx, -ray_l, dk))(x, entry_data)
        if record_entry:
            return s_i
        s_i = jnp.maximum(jnp.asarray(s_i, dtype), 0)
    if sampling == "sigma_tc":
        # e^{−σt(s + s′i)} / (σtc e^{−σtc s}); exponent 0 on a flat surface.
        w = jnp.exp(rate * s - sigma_t * (s + s_i)) / rate
    else:
        w = jnp.exp(-sigma_t * s_i) / sigma_t
    return p * jnp.mean(w)


def _beam_factor(radiometry, cos_i, ray_l, normal, eta_exit):
    """cosθ_i/μ′_i (irradiance → refracted-beam flux density) times 1/η_exit²
    (radiance leaving the denser medium; η_exit = n_exit/n_outside); 1 for the
    paper's printed ``radiometry="jensen"`` form."""
    if radiometry == "jensen":
        return 1.0
    return cos_i / jnp.abs(jnp.dot(ray_l, normal)) / (eta_exit * eta_exit)


def _geometry_ok(w_o, w_i, normal, transmitted=False):
    """The viewer above the exit face; the light above it (half-space) or, for
    light through the back face of a wall (``transmitted``), below it."""
    lit = jnp.dot(w_i, normal) < 0 if transmitted else jnp.dot(w_i, normal) > 0
    return (jnp.dot(w_o, normal) > 0) & lit


@functools.partial(jax.jit, static_argnames=("n_samples", "sampling", "radiometry", "entry_distance", "record_entry"))
def single_scattering(x_o, w_o, normal, w_i, sigma_a, sigma_s, g, eta, *, irradiance=1.0, n_samples=16,
                      sampling="sigma_tc", radiometry="physical", jitter=0.5, entry_distance=None, thickness=None,
                      entry_data=None, record_entry=False):
    r"""Once-scattered radiance L_o(x_o, w_o) of an isotropic medium (Jensen 2001 / Hery 2003).

    See the module docstring for the geometry, the defining integral and the
    radiometric conventions. **Arguments:** ``x_o`` (3,) mm; ``w_o``,
    ``normal``, ``w_i`` unit (3,); ``sigma_a``, ``sigma_s`` mm⁻¹ (scalars);
    ``g`` HG mean cosine; ``eta`` = n_medium/n_outside (> 0); keyword
    ``irradiance`` E⊥; ``n_samples``, ``sampling``, ``radiometry``,
    ``entry_distance`` static; ``jitter`` in [0, 1); ``thickness`` (mm,
    optional): the light enters through the back face of a wall with parallel
    faces this far below x_o (outward normal −``normal``; w_i then points
    below the exit face's plane): the single-scattering *transmission* of a
    slab (Hanrahan & Krueger 1993), the integral in closed form
    (``_ray_integral``); ``n_samples``, ``sampling``, ``jitter`` and
    ``entry_distance`` are then unused.
    ``record_entry`` (static, needs ``entry_distance``, no ``thickness``):
    return the callback's outputs at the N quadrature points, ``(N, ...)``,
    instead of the radiance (e.g. the light rays themselves, to be cast
    once: :func:`birefjax.render.single.single_scatter_rays`); a later call
    with data per point as ``entry_data`` calls ``entry_distance(x, w,
    data_k)`` at the same points (e.g. the faces those rays hit,
    :func:`birefjax.render.single.mesh_entry_on_face`).
    **Returns:** scalar radiance (0 when the light or viewer is on the wrong side).
    """
    _check(sampling, radiometry)
    x_o, w_o, normal, w_i = (jnp.asarray(v) for v in (x_o, w_o, normal, w_i))
    n_in = -normal
    one = jnp.ones_like(jnp.asarray(eta))
    cam = refract_ordinary(-w_o, n_in, one, eta)
    transmitted = thickness is not None
    lig = refract_ordinary(-w_i, normal if transmitted else n_in, one, eta)
    cos_i = jnp.abs(jnp.dot(w_i, normal))
    cos_o = jnp.abs(jnp.dot(w_o, normal))
    T_in = 1 - fresnel_dielectric(cos_i, one, eta).R
    T_out = 1 - fresnel_dielectric(cos_o, one, eta).R
    sigma_t = sigma_a + sigma_s
    I = _ray_integral(x_o, normal, cam.direction, lig.direction, cam.direction, lig.direction, sigma_t, g, n_samples, sampling, jitter,
                      entry_distance, thickness, entry_data, record_entry)
    if record_entry:
        return I
    factor = _beam_factor(radiometry, cos_i, lig.direction, normal, eta)
    L = irradiance * factor * T_in * T_out * sigma_s * I
    return jnp.where(_geometry_ok(w_o, w_i, normal, transmitted), L, jnp.zeros_like(L))


@functools.partial(
    jax.jit,
    static_argnames=("n_samples", "sampling", "radiometry", "entry_distance", "weighting", "extraordinary", "phase_direction", "fresnel_method", "return_modes",
                     "record_entry"),
)
def single_scattering_birefringent(x_o, w_o, normal, w_i, sigma_a, sigma_s, g, n_o, delta_n, optic_axis, n_outside=1.0,
                                   *, irradiance=1.0, n_samples=16, sampling="sigma_tc", radiometry="physical",
                                   jitter=0.5, entry_distance=None, weighting="fresnel", extraordinary=True,
                                   phase_direction="wave_normal", fresnel_method="exact", return_modes=False, thickness=None,
                                   split=None, entry_data=None, record_entry=False):
    r"""Once-scattered radiance of a uniaxial medium along the o and e rays (seed eqs. 4–5).

    Each refracted leg (camera ray refracted at x_o from −w_o; light ray
    refracted from −w_i) splits into an ordinary mode (Snell with n_o,
    :func:`birefjax.optics.refract_ordinary`) and an extraordinary mode
    (:func:`birefjax.optics.refract_extraordinary`). For a light mode a and a
    camera mode b the term is the isotropic integral of :func:`single_scattering`
    with

    - **marching, attenuation, s′_i and G along the ray (Poynting) direction ŝ**:
      energy travels along ŝ, so the points that feed the pixel lie on
      x_o + s ŝ_c and Beer–Lambert lengths are geometric lengths along ŝ
      (Born & Wolf §15.3; ``papers/gao-xiao-single-scattering.md``);
    - **the phase function between wave normals k̂** (``phase_direction=
      "wave_normal"``, default): the scattering amplitude of a particle depends
      on the incident and scattered wave vectors; ``"ray"`` uses ŝ instead
      (they differ by the walk-off angle, ≤ 1.06° for the seed's Table II).

    ``weighting="fresnel"`` (default, physical): unpolarised light enters mode
    a with the energy fraction T_a (exact o/e boundary solve,
    :func:`birefjax.optics.fresnel_split`; T_o + T_e = 1 − R); a depolarising
    scattering event sends half of the scattered radiance into each outgoing
    mode b (o↔e coupling), which leaves with the exit transmittance
    T^exit_b (= 2 T_b^entry(−w_o) by reciprocity, equal to
    :func:`birefjax.optics.fresnel_exit`) and the radiance factor
    (n_outside/n_o)²:

    $L = E_\perp\sum_{a,b}\frac{\cos\theta_i}{\mu'_a}\,T_a\,\tfrac12T^{exit}_b\,
    \frac{n_{out}^2}{n_o^2}\,\sigma_s\int p_{ab}\,e^{-\sigma_t(s+s'_{i,a})}ds$.

    The radiance factor is a modelling choice: an exact treatment weights the
    outgoing modes by their étendue J_b (J_o = n_o², J_e between n_o² and
    n_e⁴/n_o²; generalised n² law, ``papers/gao-xiao-single-scattering.md``) with a detailed-balance split; keeping n_o²
    for both modes makes the model reciprocal (tested) and exact at Δn = 0,
    at a relative error ≤ (n_e/n_o)⁴ − 1 on e-exit terms (7.6 % for the seed's
    Table II when k̂_e ∥ c, 0 when k̂_e ⟂ c). See the paper note.

    ``weighting="seed"``: the seed's pseudocode, N samples along T_o and N
    along T_e averaged over 2N, i.e. $\tfrac12(L_{oo} + L_{ee})$ where each
    $L_{xx}$ is the isotropic term evaluated along mode x with the full
    isotropic Fresnel factor $F_x = T(n_x)T(n_x)$ (n_e-side: the phase index of
    each e-wave); no o↔e coupling. The two weightings agree exactly at Δn = 0
    and differ at first order in Δn (tested; see the paper note for the size).

    With ``delta_n = 0`` the result equals :func:`single_scattering` with
    η = n_o/n_outside (to rounding). ``extraordinary=False`` (static) skips every
    e-ray computation and returns exactly that isotropic term.

    **Arguments:** as :func:`single_scattering`, with ``n_o``, ``delta_n``
    (Δn = n_e − n_o), ``optic_axis`` (3,) (any length, sign irrelevant),
    ``n_outside``; ``fresnel_method`` ``"exact"`` or ``"projected"`` (cheap o/e
    split, for both legs). ``return_modes``
    (static) returns the (2, 2) array of terms [light mode a, camera mode b]
    (index 0 = o, 1 = e) instead of their sum ("seed": diagonal only, each ½L_xx).
    ``thickness``: light through the back face of a parallel-faced wall, as
    in :func:`single_scattering` (both legs then refract at their own face:
    the light at the back face, inward normal +``normal``).
    ``split``: optionally the :class:`birefjax.optics.FresnelSplit` of
    ``fresnel_split(d, −normal, …, method=fresnel_method)`` for
    d = (−w_i, −w_o), fields of shape (2,), computed by the caller (the
    renderer shares the view ray's with its specular term); None: here.
    Ignored with ``thickness`` (the light leg then enters at the back face).
    ``record_entry`` / ``entry_data``: as in :func:`single_scattering`, per
    mode pair: the recorded callback outputs come back as ``(2, 2, N, ...)``
    [light mode a, camera mode b] (with ``extraordinary=False`` the o–o
    pair's in every slot), and ``entry_data`` of that shape feeds them back.
    """
    _check(sampling, radiometry)
    if weighting not in ("fresnel", "seed"):
        raise ValueError(f"weighting must be 'fresnel' or 'seed', got {weighting!r}")
    if phase_direction not in ("wave_normal", "ray"):
        raise ValueError(f"phase_direction must be 'wave_normal' or 'ray', got {phase_direction!r}")
    eta_o = n_o / n_outside
    kw = dict(irradiance=irradiance, n_samples=n_samples, sampling=sampling, radiometry=radiometry, jitter=jitter, entry_distance=entry_distance,
              thickness=thickness)
    transmitted = thickness is not None
    if record_entry and (entry_distance is None or transmitted):
        raise ValueError("record_entry needs an entry_distance callback and no thickness")
    if not extraordinary:
        L = single_scattering(x_o, w_o, normal, w_i, sigma_a, sigma_s, g, eta_o, entry_data=None if entry_data is None else entry_data[0, 0],
                              record_entry=record_entry, **kw)
        if record_entry:
            return jnp.broadcast_to(L, (2, 2) + L.shape)
        if return_modes:
            z = jnp.zeros_like(L)
            return jnp.stack([jnp.stack([L, z]), jnp.stack([z, z])])
        return L
    x_o, w_o, normal, w_i = (jnp.asarray(v) for v in (x_o, w_o, normal, w_i))
    n_in = -normal
    n_out = jnp.asarray(n_outside)
    sigma_t = sigma_a + sigma_s
    cos_i = jnp.abs(jnp.dot(w_i, normal))
    cos_o = jnp.abs(jnp.dot(w_o, normal))

    # Refraction of both legs into o and e (rays ŝ, wave normals k̂, phase indices).
    n_in_l = normal if transmitted else n_in  # inward normal of the face the light enters through

    def legs(d, n_in):
        o = refract_ordinary(d, n_in, n_out, n_o)
        e = refract_extraordinary(d, n_in, optic_axis, n_out, n_o, delta_n=delta_n)
        ray = (o.direction, e.ray)
        k = (o.direction, e.wave_normal) if phase_direction == "wave_normal" else ray
        return ray, k, (jnp.asarray(n_o), e.n_phase)

    ray_c, k_c, n_c = legs(-w_o, n_in)
    ray_l, k_l, n_l = legs(-w_i, n_in_l)

    def integral(a, b):
        data = None if entry_data is None else entry_data[a, b]
        return _ray_integral(x_o, normal, ray_c[b], ray_l[a], k_c[b], k_l[a], sigma_t, g, n_samples, sampling, jitter, entry_distance, thickness,
                             data, record_entry)

    if record_entry:  # the callback's outputs at every mode pair's quadrature points
        return jnp.stack([jnp.stack([integral(a, b) for b in (0, 1)]) for a in (0, 1)])

    def beam_factor(a, n_exit):
        return _beam_factor(radiometry, cos_i, ray_l[a], normal, n_exit / n_out)

    n_ord = jnp.asarray(n_o)

    terms = [[None, None], [None, None]]
    if weighting == "fresnel":
        method = "exact" if fresnel_method == "exact" else "projected"
        # Entry split of the light leg, and the exit transmittance of internal mode
        # b towards w_o by reciprocity of the boundary (lossless, non-gyrotropic):
        # T_b^exit(w_o) = 2 T_b^entry(−w_o) (equal to birefjax.optics.fresnel_exit,
        # see papers/gao-xiao-single-scattering.md). Both legs in one vmapped
        # boundary solve keeps the compiled program small.
        if split is None or transmitted:
            split = jax.vmap(lambda d, m: fresnel_split(d, m, optic_axis, n_out, n_o, delta_n=delta_n, method=method))(
                jnp.stack([-w_i, -w_o]), jnp.stack([n_in_l, n_in]))
        T_a = (split.T_o[0], split.T_e[0])
        T_b = (2 * split.T_o[1], 2 * split.T_e[1])
        for a in (0, 1):
            for b in (0, 1):
                terms[a][b] = beam_factor(a, n_ord) * T_a[a] * 0.5 * T_b[b] * sigma_s * integral(a, b)
    else:
        for x in (0, 1):
            F = (1 - fresnel_dielectric(cos_i, n_out, n_l[x]).R) * (1 - fresnel_dielectric(cos_o, n_out, n_c[x]).R)
            terms[x][x] = 0.5 * beam_factor(x, n_c[x]) * F * sigma_s * integral(x, x)
        z = jnp.zeros_like(terms[0][0])
        terms[0][1] = terms[1][0] = z
    M = irradiance * jnp.stack([jnp.stack(terms[0]), jnp.stack(terms[1])])
    M = jnp.where(_geometry_ok(w_o, w_i, normal, transmitted), M, jnp.zeros_like(M))
    return M if return_modes else jnp.sum(M)
