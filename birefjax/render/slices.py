"""Beam-spot slices: surface maps R(x, y) of a pencil beam on a flat slab.

Geometry: the medium fills z < 0 below the surface z = 0 (outward normal
+z); a pencil beam of unit power arrives at the origin along ``d``
(``d_z < 0``). It splits into a reflected part R and transmitted ordinary and
extraordinary parts T_o, T_e (``birefjax.optics.fresnel_split``), each
travelling along its ray (energy) direction: the o-ray along the Snell
direction, the e-ray along the Poynting direction ŝ_e, which walks off the
wave normal. The maps are exitances per unit incident power (mm⁻²), as the
Monte Carlo ``surface_map`` tallies them.

- Single scattering, mode k ∈ {o, e}: the exact once-scattered exitance of a
  semi-infinite medium (no internal re-reflection),

      M_k(x) = T_k ∫_0^∞ σs e^{−σt s} p(ŝ_k·ω) e^{−σt ℓ} T_out(μ) μ / ℓ² ds,

  with scattering point p = s ŝ_k, ℓ = |x − p|, ω = (x − p)/ℓ, μ = ω_z, and
  T_out = 1 − F_r(μ; n_o → n_outside) (the scattered light is unpolarised
  again and leaves through the isotropic Fresnel factor of index n_o). The
  phase function is evaluated between energy directions, because the
  scattering event redirects energy, not wave fronts. The s integral is
  done with the substitution u = 1 − e^{−σt s}:
  ∫ σs e^{−σt s} f ds = (σs/σt) ∫_0^1 f(s(u)) du, midpoint rule in u.
- Multiple scattering: a registered diffusion profile (default the classical
  dipole, Jensen et al. 2001) centred at the entry point, with the package's
  one birefringent boundary model (:func:`birefjax.scatter.boundary_modes`,
  the same as the cup's gather and ``scatter.birefringent_profile``):
  M(x) = (T_o + T_e) Σ_k w_k Rd(|x|; η_k); default depolarised, one mode
  η_mix = ½(η_o + η̄_e) at the surface normal +z (Δn = 0 gives the
  isotropic profile at η_o; papers/birefringent-multiple-scattering.md).
  With ``profile = "mc_table"`` (and oblique tables for the medium's g, η):
  the transport-exact exitance of an **oblique** pencil beam instead
  (:func:`oblique_multiple`, :mod:`birefjax.scatter.tables.oblique`): per
  entry mode k ∈ {o, e}, T_k Σ_b w_b R(x, y; η_b, θ_k) with θ_k the polar
  angle of the mode's ray and the map turned to its azimuth (the e-ray's
  walk-off), the same boundary modes as above; at 45° on the seed material
  0.022 rel. L2 off the slab walk (its noise 0.021) where the radial source
  was 0.23 (papers/oblique-tables.md).

Which terms are traced follows :class:`~birefjax.render.RenderSettings`
(``single_e`` off ⇒ no e-ray work at all).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .settings import RenderSettings


class BeamEntry(NamedTuple):
    """The pencil beam after the surface: ray directions and energy splits."""

    ray_o: jnp.ndarray
    ray_e: jnp.ndarray | None
    T_o: jnp.ndarray
    T_e: jnp.ndarray | None
    R: jnp.ndarray
    wave_e: jnp.ndarray | None = None  # unit wave normal of the e-wave (None: isotropic entry)


def beam_entry(d, medium, *, birefringent: bool = True, fresnel: str = "exact") -> BeamEntry:
    """Refract a unit-power pencil beam along ``d`` into the slab z < 0.

    With ``birefringent=False`` no e-ray work is traced and the whole
    transmitted power goes to the o-ray (T_o = 1 − R of the isotropic
    interface of index n_o). ``fresnel`` (static) picks the o/e split of
    ``birefjax.optics.fresnel_split``: ``"exact"`` or ``"projected"``.
    """
    from ..optics import fresnel_dielectric, refract_ordinary

    d = jnp.asarray(d)
    normal_in = jnp.zeros_like(d).at[2].set(-1.0)
    ro = refract_ordinary(d, normal_in, medium.n_outside, medium.n_o)
    if not birefringent:
        fr = fresnel_dielectric(-d[2], medium.n_outside, medium.n_o)
        return BeamEntry(ro.direction, None, 1 - fr.R, None, fr.R)
    from ..optics import fresnel_split, refract_extraordinary

    re = refract_extraordinary(d, normal_in, medium.optic_axis, medium.n_outside, medium.n_o, delta_n=medium.delta_n)
    T_o, T_e, R = fresnel_split(d, normal_in, medium.optic_axis, medium.n_outside, medium.n_o, delta_n=medium.delta_n, method=fresnel)
    k_e = re.wave_normal / jnp.sqrt(jnp.sum(re.wave_normal * re.wave_normal))
    return BeamEntry(ro.direction, re.ray, T_o, T_e, R, k_e)


def _gauss_legendre(n: int, dtype):
    """Gauss–Legendre nodes and weights on [0, 1] (numpy at trace time, ``n`` static)."""
    import numpy as np

    x, w = np.polynomial.legendre.leggauss(int(n))
    return jnp.asarray(0.5 * (x + 1), dtype), jnp.asarray(0.5 * w, dtype)


def escape_depth(x, y, ray, mu_c):
    r"""The smallest ray parameter s ≥ 0 from which the once-scattered light can
    leave at surface point (x, y, 0): the point P = s ŝ below it is seen at the
    face cosine μ(s) = s|ŝ_z|/ℓ(s) ≥ μ_c (the critical cosine; escape cone).

    μ(s) rises from 0 and tends to |ŝ_z| > μ_c (a refracted ray lies inside
    the escape cone), crossing μ_c once: the positive root of
    $s^2(\hat s_z^2-\mu_c^2) + 2\mu_c^2 c\,s - \mu_c^2 r^2 = 0$
    (c = x ŝ_x + y ŝ_y, r² = x² + y²), in the form without cancellation."""
    c = x * ray[0] + y * ray[1]
    r2 = x * x + y * y
    m2 = mu_c * mu_c
    a = jnp.maximum(ray[2] * ray[2] - m2, jnp.finfo(jnp.result_type(r2)).tiny)
    b = m2 * c
    disc = jnp.sqrt(b * b + a * m2 * r2)
    up = b + disc  # ≥ 0; the stable form for b ≥ 0
    s_pos = m2 * r2 / jnp.where(up > 0, up, 1.0)
    s_neg = (disc - b) / a
    return jnp.where(b >= 0, jnp.where(up > 0, s_pos, 0.0), s_neg)


def e_solid_angle_ratio(wave_normal, optic_axis, n_o, delta_n):
    r"""dΩ_k/dΩ_s of the e-wave at unit wave normal k̂: the ray is
    ŝ = Mk̂/|Mk̂| with M = n_o² I + Δ ĉĉᵀ (Δ = n_e² − n_o²,
    :func:`birefjax.optics.ray_direction`), a linear map of the sphere, whose
    solid angles scale as dΩ_s = det M /|Mk̂|³ dΩ_k; so
    $|M\hat k|^3/(n_o^4 n_e^2)$ with $|M\hat k|^2 = n_o^4 + (2n_o^2\Delta + \Delta^2)(\hat k\cdot\hat c)^2$.
    A density over wave normals (the phase function) times this ratio is the
    density over ray directions."""
    c = optic_axis / jnp.sqrt(jnp.sum(optic_axis * optic_axis))
    no2 = n_o * n_o
    Delta = delta_n * (2 * n_o + delta_n)
    kc = jnp.sum(wave_normal * c, axis=-1)
    mk2 = no2 * no2 + (2 * no2 * Delta + Delta * Delta) * kc * kc
    return mk2 * jnp.sqrt(mk2) / (no2 * no2 * (no2 + Delta))


def _mode_exit_factor(mu, w_c, w_in, medium, k_in, mode: str, T=None):
    r"""½ p(k̂_in·k̂_b) J_b T_b of exit mode ``mode`` = b ∈ {"o", "e"} for the
    internal ray ω given by its dot products μ = ω·ẑ, ``w_c`` = ω·ĉ (ĉ the
    unit optic axis) and ``w_in`` = ω·k̂_in (any matching shapes; the
    element-wise form of :func:`_mode_exit`). The e-wave of ray ω has the index
    vector m = Bω/√(ωᵀBω), B = n_e² I − Δĉĉᵀ (:func:`birefjax.optics.wave_from_ray`),
    so with |Bω|² = n_e⁴ − Δ(2n_e² − Δ)(ω·ĉ)² its wave normal has
    k̂·ẑ = (n_e²μ − Δ(ω·ĉ)ĉ_z)/|Bω|, k̂·k̂_in = (n_e²(ω·k̂_in) − Δ(ω·ĉ)(ĉ·k̂_in))/|Bω|,
    k̂·ĉ = n_o²(ω·ĉ)/|Bω| (for J_e, :func:`e_solid_angle_ratio`) and the
    phase index |m|² = |Bω|²/(n_e² − Δ(ω·ĉ)²). ``T`` (optional): the
    transmittance, else the unpolarised Fresnel factor of the mode's phase
    index at its wave-normal angle (``fresnel_method="isotropic"``)."""
    from ..optics import fresnel_dielectric
    from ..scatter import hg_phase

    n_o, n_out = medium.n_o, medium.n_outside
    if mode == "o":
        if T is None:
            T = 1 - fresnel_dielectric(mu, n_o, n_out).R
        return 0.5 * hg_phase(jnp.clip(w_in, -1.0, 1.0), medium.g) * T
    axis = jnp.asarray(medium.optic_axis)
    c = axis / jnp.sqrt(jnp.sum(axis * axis))
    dn = medium.delta_n
    no2 = n_o * n_o
    Delta = dn * (2 * n_o + dn)
    ne2 = no2 + Delta
    bw2 = ne2 * ne2 - Delta * (2 * ne2 - Delta) * w_c * w_c  # |Bω|²
    inv_bw = jax.lax.rsqrt(bw2)
    kz = (ne2 * mu - Delta * w_c * c[2]) * inv_bw
    kin = (ne2 * w_in - Delta * w_c * jnp.dot(c, k_in)) * inv_bw
    kc = no2 * w_c * inv_bw
    mk2 = no2 * no2 + (2 * no2 * Delta + Delta * Delta) * kc * kc
    J = mk2 * jnp.sqrt(mk2) / (no2 * no2 * ne2)
    if T is None:
        n_phase = jnp.sqrt(bw2 / (ne2 - Delta * w_c * w_c))
        T = 1 - fresnel_dielectric(kz, n_phase, n_out).R
    return 0.5 * hg_phase(jnp.clip(kin, -1.0, 1.0), medium.g) * J * T


def _mode_exit(omega, k_in, medium, fresnel_method, mode: str):
    r"""½ p(k̂_in·k̂_b(ω)) J_b(ω) T_b(ω) for exit mode ``mode`` = b ∈ {"o", "e"}
    of once-scattered light leaving along the internal ray ω (..., 3) through
    the face z = 0 (the walk's re-emission: o or e with probability ½, the
    Henyey–Greenstein law between wave normals, each mode leaving with its
    own transmittance; J_o = 1, J_e = :func:`e_solid_angle_ratio`).
    ``fresnel_method`` "isotropic": T_b = 1 − F(k̂_b·ẑ; |m_b| → n_outside),
    the unpolarised Fresnel factor of the mode's phase index at its
    wave-normal angle (``birefjax.optics.fresnel_exit(method="isotropic")``,
    written element-wise, :func:`_mode_exit_factor`); "exact": the full o/e
    boundary solve of :func:`birefjax.optics.fresnel_exit` (10× the cost; the
    same maps within the walk's noise for the seed material and calcite,
    papers/gao-xiao-single-scattering.md)."""
    from ..optics import fresnel_exit

    if fresnel_method not in ("exact", "isotropic"):
        raise ValueError(f"fresnel_method must be 'exact' or 'isotropic', got {fresnel_method!r}")
    axis = jnp.asarray(medium.optic_axis)
    c = axis / jnp.sqrt(jnp.sum(axis * axis))
    T = None
    if fresnel_method == "exact":
        shape = omega.shape[:-1]
        w = jnp.reshape(omega, (-1, 3))
        up = jnp.zeros((3,), w.dtype).at[2].set(1.0)
        T = jax.vmap(lambda r: fresnel_exit(r, up, axis, medium.n_o, None, medium.n_outside, mode,
                                            delta_n=medium.delta_n, method="exact").T)(w).reshape(shape)
    return _mode_exit_factor(omega[..., 2], omega @ c, omega @ k_in, medium, k_in, mode, T)


def e_escape_depth(x, y, ray, medium, s0=None):
    r"""Where on the ray P = s ŝ the e-wave towards (x, y, 0) starts to leave:
    the root of |m_t(ω(s))|² = n_outside² (m the e-wave's index vector for the
    ray direction ω ∝ D(s) = X − s ŝ, X = (x, y, 0),
    :func:`birefjax.optics.wave_from_ray`; m_t its part along the face).
    With m = BD/√(DᵀBD), B = n_e² I − Δĉĉᵀ, the condition is the quadratic
    cone Dᵀ(BPB − n_out²B)D = 0 (P the projection on the face), and D is
    linear in s: the root of a quadratic, $q(s) = As^2 + B_1 s + C$, taken in
    the form without cancellation. q(0) ≥ 0 (a grazing wave is totally
    reflected) and A = ŝᵀQŝ < 0 for a refracted ray (the reversed ray's
    wave has the incident tangential index < n_out): one positive root, the
    smallest s ≥ 0 from which the e-wave escapes (the o-wave's is
    :func:`escape_depth`, the root at Δn = 0). Where no root exists (A ≥ 0:
    light along the reversed ray cannot leave as an e-wave) ``s0`` (default
    the o-wave's escape depth) is returned. Lets the e-exit integral start at
    its own critical angle, so that the map is smooth in Δn and the optic
    axis (a critical angle inside a quadrature interval is a square-root kink
    that moves with them). (Until 2026-12-25: 4 Newton steps from the o-wave's
    root, within 1e-6 of this root.)"""
    from .._numerics import safe_sqrt

    x = jnp.asarray(x)
    y = jnp.asarray(y)
    axis = jnp.asarray(medium.optic_axis)
    cv = axis / jnp.sqrt(jnp.sum(axis * axis))
    n_o, dn, n_out = medium.n_o, medium.delta_n, medium.n_outside
    Delta = dn * (2 * n_o + dn)
    ne2 = n_o * n_o + Delta
    n2 = n_out * n_out
    Xc = x * cv[0] + y * cv[1]
    Xr = x * ray[0] + y * ray[1]
    rc = jnp.dot(ray, cv)
    ax, ay = ne2 * x - Delta * Xc * cv[0], ne2 * y - Delta * Xc * cv[1]  # face part of B X
    bx, by = ne2 * ray[0] - Delta * rc * cv[0], ne2 * ray[1] - Delta * rc * cv[1]  # face part of B ŝ
    a = n2 * (ne2 - Delta * rc * rc) - bx * bx - by * by  # −A
    b = 2 * n2 * (ne2 * Xr - Delta * Xc * rc) - 2 * (ax * bx + ay * by)  # B_1
    cc = jnp.maximum(ax * ax + ay * ay - n2 * (ne2 * (x * x + y * y) - Delta * Xc * Xc), 0.0)  # C
    ok = a > 0
    a_s = jnp.where(ok, a, 1.0)
    sq = safe_sqrt(b * b + 4 * a_s * cc)
    den = sq - b
    s = jnp.where(b >= 0, (b + sq) / (2 * a_s), 2 * cc / jnp.where(den > 0, den, 1.0))
    if s0 is None:
        eta = n_o / n_out
        s0 = escape_depth(x, y, ray, jnp.sqrt(jnp.maximum(1.0 - 1.0 / (eta * eta), 0.0)))
    return jnp.where(ok, jnp.maximum(s, 0.0), s0)


def single_scatter_exitance(x, y, ray, medium, *, n_samples: int, wave_normal=None, exit_modes: bool = False,
                            fresnel_method: str = "isotropic"):
    r"""Once-scattered exitance at surface point (x, y, 0) per unit power
    travelling along ``ray`` from the origin (mm⁻², shape ``x.shape +
    medium.sigma_t.shape``).

    $M(x) = \int_{s_c}^\infty \sigma_s e^{-\sigma_t s}\,p(\hat s\cdot\omega)\,
    e^{-\sigma_t\ell}\,T_{out}(\mu)\,\frac{\mu}{\ell^2}\,ds$ with P = s ŝ,
    ℓ = |x − P| and s_c = :func:`escape_depth` (below it the light is totally
    reflected). Quadrature: the equiangular-type substitution
    s = c + h sinh t about the ray's closest approach c to x (h the distance
    of x from the ray's line), which takes out the 1/ℓ² peak (ds/ℓ² =
    dt/(h cosh t); cf. Kulla & Fajardo, "Importance sampling techniques for
    path tracing in participating media", EGSR 2012, for the angular form),
    then t = t_c + (t_max − t_c) v² (removes the square-root onset of T_out at
    the critical angle) and ``n_samples`` Gauss–Legendre nodes in v ∈ [0, 1]
    (static), over s ≤ s_c + 30/σt (e^{−30} of the integrand dropped).
    Relative error against an adaptive quadrature (scipy ``quad``): ≲ 1e-3 at
    8 nodes, ≲ 1e-5 at 16, for points 0.01–5 mm from the entry at 0° and 45°
    (tests/render/test_slices.py). The integrand is finite everywhere; at the
    entry point itself the exitance diverges like 1/|x| (integrable: pixel
    averages in :func:`beam_spot_maps`). Along the nodes s + ℓ = c + h eᵗ and
    every direction cosine of ω = (X − sŝ)/ℓ is (X·a − s ŝ·a)/ℓ: the
    integrand is element-wise in s and 1/ℓ.

    ``exit_modes`` (static): the uniaxial exit of the walk instead — the
    scattered light leaves as o or e (½ each) with the phase function between
    the incoming ``wave_normal`` (default ``ray``) and each mode's wave
    normal, the e-ray's solid-angle ratio and each mode's transmittance
    (:func:`_mode_exit_factor`; ``fresnel_method`` "isotropic" or "exact" as in
    :func:`birefjax.optics.fresnel_exit`); each mode's integral starts at its
    own critical angle (:func:`escape_depth`, :func:`e_escape_depth`). At
    Δn = 0 it equals the isotropic form.
    """
    from ..optics import fresnel_dielectric
    from ..scatter import hg_phase

    if fresnel_method not in ("exact", "isotropic"):
        raise ValueError(f"fresnel_method must be 'exact' or 'isotropic', got {fresnel_method!r}")
    x = jnp.asarray(x)
    y = jnp.asarray(y)
    dtype = jnp.result_type(x, y, ray)
    sigma_t = jnp.asarray(medium.sigma_t, dtype)
    eta = jnp.asarray(medium.n_o / medium.n_outside, dtype)
    mu_c = jnp.sqrt(jnp.maximum(1.0 - 1.0 / (eta * eta), 0.0))
    chan = (None,) * sigma_t.ndim  # channel axes of σt, appended after the points
    v, wv = _gauss_legendre(n_samples, dtype)
    vv, wvv = v[(...,) + chan], wv[(...,) + chan]
    c = (x * ray[0] + y * ray[1])[..., None]  # closest approach along the ray
    r2 = (x * x + y * y)[..., None]
    h = jnp.sqrt(jnp.maximum(r2 - c * c, 0.0))
    s_o = escape_depth(x, y, ray, mu_c)
    c, h = (q[(...,) + chan] for q in (c, h))
    # on the ray's line (the entry point itself) the exitance diverges: take it
    # 1e-6 mean free paths away, a finite, well-conditioned value
    h = jnp.maximum(h, 1e-6 / sigma_t)
    n_ax = -1 - sigma_t.ndim
    rz = jnp.abs(ray[2])
    pt = lambda q: jnp.asarray(q)[(...,) + (None,) * (1 + sigma_t.ndim)]  # a per-point value on the node axes

    def integral(s_c, angular):
        """∫_{s_c} σs e^{−σt(s+ℓ)} A μ/ℓ² ds on the sinh/v² Gauss nodes; ``angular(t, s, μ, 1/ℓ)``."""
        s_c = s_c[..., None][(...,) + chan]
        t_c = jnp.arcsinh((s_c - c) / h)
        span = jnp.arcsinh((s_c + 30.0 / sigma_t - c) / h) - t_c
        t = t_c + span * vv * vv
        dt = span * 2 * vv * wvv
        et = jnp.exp(t)
        emt = 1 / et
        s = c + 0.5 * h * (et - emt)  # c + h sinh t
        inv_ell = 2 / (h * (et + emt))  # 1/(h cosh t)
        mu = jnp.clip(s * rz * inv_ell, 0.0, 1.0)
        f = angular(t, s, mu, inv_ell) * jnp.exp(-sigma_t * (c + h * et)) * mu * inv_ell
        return jnp.sum(f * dt, axis=n_ax)

    if exit_modes:
        k_in = ray if wave_normal is None else jnp.asarray(wave_normal, dtype)
        axis = jnp.asarray(medium.optic_axis)
        cv = axis / jnp.sqrt(jnp.sum(axis * axis))

        def cosines(s, inv_ell, a):
            """ω·a at the nodes for a fixed vector a."""
            return (pt(x * a[0] + y * a[1]) - s * jnp.dot(ray, a)) * inv_ell

        def mode(b):
            def angular(t, s, mu, inv_ell):
                if fresnel_method == "exact":
                    X3 = jnp.stack(jnp.broadcast_arrays(pt(x), pt(y), jnp.zeros_like(s)), axis=-1)
                    omega = (X3 - s[..., None] * ray) * inv_ell[..., None]
                    return _mode_exit(omega, k_in, medium, fresnel_method, b)
                w_c = cosines(s, inv_ell, cv) if b == "e" else None
                return _mode_exit_factor(mu, w_c, cosines(s, inv_ell, k_in), medium, k_in, b)
            return angular

        total = integral(s_o, mode("o")) + integral(e_escape_depth(x, y, ray, medium, s_o), mode("e"))
    else:
        def iso(t, s, mu, inv_ell):
            p = hg_phase(-jnp.tanh(t), medium.g)  # cos(ŝ, ω) = (c − s)/ℓ = −tanh t
            return p * (1 - fresnel_dielectric(mu, medium.n_o, medium.n_outside).R)

        total = integral(s_o, iso)
    return jnp.asarray(medium.sigma_s, dtype) * total


def _duffy_nodes(x0, x1, y0, y1, q: int):
    r"""Points and weights (÷ pixel area) of the pixel [x0, x1]×[y0, y1] for
    integrands that peak like 1/|x| at the origin (the beam's entry point):
    the pixel as the fan of four triangles (A, corner k, corner k+1) from its
    point A nearest the origin, each by the Duffy map
    x = A + u(C_k − A + w(C_{k+1} − C_k)), Jacobian 2|T_k| u, which cancels a
    1/|x − A| singularity (Duffy, SIAM J. Numer. Anal. 19, 1260 (1982)) and
    clusters the nodes towards the origin when it lies outside; u = v²
    grades them further (the exitance also holds a log|x| term, which leaves
    u log u after the Duffy map: algebraic convergence, 7e-4 at q = 8 without
    the grading, 2e-6 with it); q×q Gauss–Legendre nodes in (v, w) per triangle. Returns ``(X, Y, W)`` of
    shape ``x0.shape + (4 q²,)``; the weights are ≥ 0 and sum to 1."""
    dtype = jnp.result_type(x0)
    g, wg = _gauss_legendre(q, dtype)
    V, Wd = jnp.meshgrid(g, g, indexing="ij")
    WU = jnp.outer(wg, wg)
    V, Wd, WU = V.reshape(-1), Wd.reshape(-1), WU.reshape(-1)
    U, WU = V * V, WU * 2 * V  # u = v²: grades the nodes towards A (the u log u term of the exitance)
    zero = jnp.zeros_like(x0)
    px, py = jnp.clip(zero, x0, x1)[..., None], jnp.clip(zero, y0, y1)[..., None]
    ax = jnp.stack([x0, x1, x1, x0], axis=-1) - px
    ay = jnp.stack([y0, y0, y1, y1], axis=-1) - py
    bx, by = jnp.roll(ax, -1, axis=-1), jnp.roll(ay, -1, axis=-1)
    area2 = ax * by - ay * bx  # 2 |T_k| (counter-clockwise corners; 0 for a degenerate triangle)
    X = px[..., None] + U * (ax[..., None] + Wd * (bx - ax)[..., None])
    Y = py[..., None] + U * (ay[..., None] + Wd * (by - ay)[..., None])
    W = area2[..., None] * U * WU
    pix = ((x1 - x0) * (y1 - y0))[..., None, None]
    shp = X.shape[:-2] + (-1,)
    return X.reshape(shp), Y.reshape(shp), (W / pix).reshape(shp)


NEAR_BLOCK = 2  # pixels per side around the entry point averaged with the Duffy fan (the four that touch it)
NEAR_ORDER = 8  # Gauss–Legendre order per triangle side there (at least)
FULL_BLOCK = 6  # pixels per side around the entry point with the full s × s rule; beyond, (s − 1)² points (≥ 2²)


def _block_start(coords, step, b: int):
    """Index of the first of ``b`` pixels (static) centred on the entry point x = 0."""
    return jnp.clip(jnp.round((0 - coords[0]) / step - 0.5 * (b - 1)).astype(jnp.int32), 0, coords.shape[0] - b)


def _pixel_averages(terms, xs, ys, ss: int, ch_shape) -> dict:
    r"""Pixel averages of the maps ``terms(X, Y)`` on the uniform grid of
    centres ``xs``, ``ys``: tensor Gauss–Legendre rules, of order ``ss`` on the
    ``FULL_BLOCK``² pixels around the entry point and of order max(2, ss − 1)
    beyond (the map is smooth there, on the scale of its distance r from the
    entry: the order-q rule's error falls like (Δx/r)^{2q}; for the seed
    material at 24 px over ±6 mm, 2 × 2 instead of 3 × 3 points moves pixels
    ≥ 2.5 pixels from the entry by ≤ 2e-4 relative), and the Duffy fan
    (:func:`_duffy_nodes`, max(ss, ``NEAR_ORDER``)² points per triangle) on
    the ``NEAR_BLOCK``² pixels touching it, where the once-scattered exitance
    diverges like 1/|x|. All points go through ``terms`` in one call."""
    X, Y = jnp.meshgrid(xs, ys, indexing="xy")
    dx = (xs[-1] - xs[0]) / (xs.shape[0] - 1)
    dy = (ys[-1] - ys[0]) / (ys.shape[0] - 1)

    def block(b: int):
        """(start, centres CX, CY) of the b × b pixels around the entry point (static b, clipped to the grid)."""
        bx, by = min(b, xs.shape[0]), min(b, ys.shape[0])
        ix, iy = _block_start(xs, dx, bx), _block_start(ys, dy, by)
        CX, CY = jnp.meshgrid(jax.lax.dynamic_slice(xs, (ix,), (bx,)), jax.lax.dynamic_slice(ys, (iy,), (by,)), indexing="xy")
        return (iy, ix), CX, CY

    def tensor(CX, CY, q: int):
        """q × q Gauss–Legendre points and weights (÷ pixel area) of the pixels centred at CX, CY."""
        g, wg = _gauss_legendre(q, X.dtype)
        ox, oy = jnp.meshgrid(g - 0.5, g - 0.5, indexing="xy")
        W = jnp.broadcast_to(jnp.outer(wg, wg).reshape(-1), CX.shape + (q * q,))
        return CX[..., None] + dx * ox.reshape(-1), CY[..., None] + dy * oy.reshape(-1), W

    q_far = max(2, ss - 1)
    parts = [(None, tensor(X, Y, q_far))]  # (where in the map, (X, Y, W) with the nodes last)
    if q_far < ss:
        at, CX, CY = block(FULL_BLOCK)
        parts.append((at, tensor(CX, CY, ss)))
    at, CX, CY = block(NEAR_BLOCK)
    parts.append((at, _duffy_nodes(CX - 0.5 * dx, CX + 0.5 * dx, CY - 0.5 * dy, CY + 0.5 * dy, max(ss, NEAR_ORDER))))
    # one evaluation of all points (one trace of the integrands), then the weighted sums per part
    vals = terms(jnp.concatenate([P[0].reshape(-1) for _, P in parts]), jnp.concatenate([P[1].reshape(-1) for _, P in parts]))
    out, start = None, 0
    for at, (PX, _, W) in parts:
        n = PX.size
        Wc = W.reshape(W.shape + (1,) * len(ch_shape))
        avg = {k: jnp.sum(v[start:start + n].reshape(W.shape + ch_shape) * Wc, axis=W.ndim - 1) for k, v in vals.items()}
        start += n
        if out is None:
            out = avg
        else:
            at = at + (0,) * len(ch_shape)
            out = {k: jax.lax.dynamic_update_slice(v, avg[k].astype(v.dtype), at) for k, v in out.items()}
    return out


def oblique_source(settings: RenderSettings, profile_fn, medium) -> bool:
    """Whether the slices' multiple scattering comes from the oblique tables
    (:func:`birefjax.scatter.tables.oblique.oblique_profile`): the registry
    profile ``"mc_table"`` (no ``profile_fn`` given) and oblique tables that
    cover the medium's g and η_o = n_o/n_outside (concrete values; traced
    ones are clamped to the tables)."""
    if profile_fn is not None or settings.profile != "mc_table":
        return False
    from ..scatter.tables.oblique import covers

    return covers(medium.g, medium.n_o / medium.n_outside)


def oblique_multiple(X, Y, ray, medium, modes, *, ch: bool = False):
    r"""Multiple-scattering exitance at surface points (X, Y) (mm) per unit
    power entering along the internal ray ``ray`` (3,) at the origin, through
    the exit modes ``modes`` (:class:`birefjax.scatter.BoundaryModes`):
    $\sum_k w_k R(x', y'; \eta_k, 	heta_t)$ with the oblique tables
    (:func:`birefjax.scatter.tables.oblique.oblique_profile`), θ_t the ray's
    polar angle from the inward normal and (x', y') the points in the frame
    of the ray's azimuth ψ (x' along the ray's projection on the face).
    ``ch``: the medium has a channel axis (appended to the points). Finite
    gradients at normal incidence (the azimuth's atan2 guarded where the ray
    has no tangential part)."""
    from .._numerics import safe_sqrt
    from ..scatter.tables.oblique import oblique_profile_polar

    rx, ry = ray[0], ray[1]
    s2 = rx * rx + ry * ry
    tang = s2 > 0
    st = safe_sqrt(s2)
    theta = jnp.arctan2(st, jnp.abs(ray[2]))
    cx = jnp.where(tang, rx, 1.0) / jnp.where(tang, st, 1.0)
    sy = jnp.where(tang, ry, 0.0) / jnp.where(tang, st, 1.0)
    xr, yr = X * cx + Y * sy, Y * cx - X * sy
    # the radius does not turn with the ray: only the azimuth carries the ray's tangent
    r, phi = jnp.sqrt(X * X + Y * Y), jnp.arctan2(jnp.abs(yr), xr)
    if ch:
        r, phi = r[..., None], phi[..., None]
    K = modes.eta.shape[-1]
    return sum(modes.weight[..., k] * oblique_profile_polar(r, phi, medium.sigma_a, medium.sigma_s_prime,
                                                            modes.eta[..., k], theta, g=medium.g) for k in range(K))


def beam_spot_maps(d, medium, xs, ys, settings: RenderSettings, *, profile_fn=None, supersample: int = 1) -> dict:
    """Surface maps of a pencil beam along ``d`` hitting the slab at the origin.

    **Arguments:** ``d`` unit beam direction ``(3,)`` (d_z < 0); ``medium`` a
    :class:`~birefjax.medium.Medium` (per-channel σ's allowed); ``xs``, ``ys``
    1-D pixel-centre coordinates, mm; ``settings`` (``single_o``,
    ``single_e``, ``multiple``, ``samples_per_ray``, ``fresnel``, ``profile`` are used); ``profile_fn``
    ``(r, sigma_a, sigma_s_prime, eta, *, g=0.0) -> Rd`` (registry signature; default: the registry profile
    named by ``settings.profile``); ``supersample`` (static): 1 gives the
    values at the pixel centres; s > 1 gives pixel averages (what the Monte
    Carlo's ``surface_map`` bins hold; uniform grids): s × s Gauss–Legendre
    points per pixel on the ``FULL_BLOCK``² pixels around the entry point and
    max(2, s − 1)² beyond, where the map is smooth, and for the
    ``NEAR_BLOCK``² pixels touching the entry point, where the once-scattered
    exitance diverges like 1/|x|, the Duffy fan of :func:`_duffy_nodes` with
    max(s, ``NEAR_ORDER``)² points per triangle (:func:`_pixel_averages`).

    **Returns:** ``{"single_o", "single_e", "multiple", "total"}`` each of
    shape ``(len(ys), len(xs), ch)`` (absent terms are zeros), plus
    ``"R_specular"``, ``"T_o"``, ``"T_e"``.
    """
    ent = beam_entry(d, medium, birefringent=settings.single_e, fresnel=settings.fresnel)
    ch_shape = jnp.shape(medium.sigma_t)
    multiple = None
    if settings.multiple:
        from ..scatter import BoundaryModes, boundary_modes, modes_profile

        oblique = oblique_source(settings, profile_fn, medium)
        if profile_fn is None:
            from .image import resolve_profile

            profile_fn = resolve_profile(settings.profile)
        if settings.single_e:
            normal = jnp.zeros_like(jnp.asarray(d)).at[2].set(1.0)
            modes = boundary_modes(medium.n_o, medium.delta_n, medium.optic_axis, normal, medium.n_outside, T_o=ent.T_o, T_e=ent.T_e)
            T = ent.T_o + ent.T_e
        else:
            eta_o = jnp.asarray(medium.n_o / medium.n_outside)
            modes = BoundaryModes(eta_o[..., None], jnp.ones_like(eta_o)[..., None])
            T = ent.T_o

        def multiple(X, Y):
            r = jnp.sqrt(X * X + Y * Y)[..., None] if ch_shape else jnp.sqrt(X * X + Y * Y)
            return T * modes_profile(profile_fn, r, medium.sigma_a, medium.sigma_s_prime, modes, g=medium.g)

        if oblique:
            entries = [(ent.T_o, ent.ray_o)] + ([(ent.T_e, ent.ray_e)] if settings.single_e else [])

            def multiple(X, Y):  # noqa: F811 (the oblique tables replace the radial source)
                return sum(T_k * oblique_multiple(X, Y, ray, medium, modes, ch=bool(ch_shape)) for T_k, ray in entries)

    def terms(X, Y):
        """The three maps at points (X, Y) of any shape: X.shape + ch."""
        zeros = jnp.zeros(X.shape + ch_shape, dtype=X.dtype)
        out = {"single_o": zeros, "single_e": zeros, "multiple": zeros}
        n = settings.samples_per_ray
        # with the e-ray traced the light also leaves through the uniaxial face (the walk's exit)
        kw = dict(n_samples=n, exit_modes=settings.single_e)
        if settings.single_o:
            out["single_o"] = ent.T_o * single_scatter_exitance(X, Y, ent.ray_o, medium, **kw)
        if settings.single_e:
            out["single_e"] = ent.T_e * single_scatter_exitance(X, Y, ent.ray_e, medium, wave_normal=ent.wave_e, **kw)
        if multiple is not None:
            out["multiple"] = multiple(X, Y)
        return out

    X, Y = jnp.meshgrid(xs, ys, indexing="xy")
    ss = int(supersample)
    if ss == 1:
        out = terms(X, Y)
    else:
        out = _pixel_averages(terms, xs, ys, ss, ch_shape)
    out["total"] = out["single_o"] + out["single_e"] + out["multiple"]
    out["R_specular"] = ent.R
    out["T_o"] = ent.T_o
    out["T_e"] = ent.T_e if ent.T_e is not None else jnp.zeros_like(ent.T_o)
    return out


def radial_profile(image, xs, ys, r_edges, *, center=(0.0, 0.0)):
    """Mean of ``image`` (H, W, ...) in annuli ``r_edges`` around ``center``
    (numpy; for plots). Returns ``(r_mid, mean)``."""
    import numpy as np

    img = np.asarray(image)
    X, Y = np.meshgrid(np.asarray(xs) - center[0], np.asarray(ys) - center[1], indexing="xy")
    r = np.hypot(X, Y).reshape(-1)
    flat = img.reshape((r.size,) + img.shape[2:])
    idx = np.digitize(r, r_edges) - 1
    nb = len(r_edges) - 1
    out = np.full((nb,) + img.shape[2:], np.nan)
    for b in range(nb):
        sel = idx == b
        if sel.any():
            out[b] = flat[sel].mean(axis=0)
    return 0.5 * (np.asarray(r_edges[1:]) + np.asarray(r_edges[:-1])), out


def line_profile(image, xs, ys, *, axis: str = "x", at: float = 0.0):
    """The row (axis="x") or column (axis="y") of ``image`` nearest ``at``."""
    import numpy as np

    img = np.asarray(image)
    if axis == "x":
        i = int(np.argmin(np.abs(np.asarray(ys) - at)))
        return np.asarray(xs), img[i]
    j = int(np.argmin(np.abs(np.asarray(xs) - at)))
    return np.asarray(ys), img[:, j]
