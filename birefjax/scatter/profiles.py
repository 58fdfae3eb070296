r"""More accurate diffusion profiles, the profile registry and the diffusion BSSRDF.

- Better dipole: E. d'Eon, "A better dipole", Tech. report (2012): Grosjean's
  diffusion coefficient $D = (2\sigma_a+\sigma_s')/(3\sigma_t'^2)$, boundary
  $A = (1+3C_2)/(1-2C_1)$ from the Fresnel moments, and the flux + fluence
  exitance $C_\phi\,\phi + C_E\,E$ (Kienle & Patterson 1997).
- Photon beam diffusion (PBD): R. Habel, P. H. Christensen, W. Jarosz,
  "Photon beam diffusion: a hybrid Monte Carlo method for subsurface
  scattering", EGSR 2013, in the deterministic form of pbrt-v3
  (``BeamDiffusionMS`` / ``BeamDiffusionSS``, Pharr, Jakob & Humphreys,
  *Physically Based Rendering* 3rd ed. §15.5): the beam is a line of
  better-dipole sources at depths quantile-sampled from $e^{-\sigma_t' z}$,
  with the κ = 1 − e^{−2σt′(d_r+z_r)} method-of-images correction; the
  single-scattering part integrates the refracted beam exactly.

Every profile here is *multiple scattering only* (α′² weighting: light
scattered at least twice) unless said otherwise; add the exact single
scattering (:mod:`birefjax.scatter.single` or :func:`pbd_single_profile`).

The registry (:func:`profile`, :func:`register_profile`) holds profile
objects (:class:`birefjax.scatter.Profile`: value, total, pair and radial
kernels, static knobs), each callable with the common signature
``f(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs) -> R(r)`` in mm⁻², with
r in mm and coefficients in mm⁻¹; ``g`` is the medium's HG mean cosine, which
the diffusion profiles here ignore (they see it only through σs′) and a
transport-exact (tabulated) profile uses. Static knobs are declared at
registration (:func:`profile_static_knobs`; :func:`profile_jit` makes every
one static). Knobs: ``"dipole"``: ``exact_fdr`` (bool);
``"better_dipole"``: ``n_nodes`` (Fresnel-moment quadrature nodes);
``"pbd"``: ``n_samples`` (beam depth samples, default 100 as pbrt-v3),
``n_nodes``. All evaluated in optical units (see ``dipole.py``).
Equation → function map: ``papers/jensen2001.md``.
"""

import functools
import inspect
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import norm, safe_sqrt
from ..errors import InputError
from ..optics import fresnel_dielectric
from .dipole import DIPOLE, RHO_MAX, _promote, fresnel_moment
from .phase import hg_phase
from .profile_base import FunctionProfile, Profile

__all__ = [
    "better_dipole_profile",
    "better_dipole_total",
    "pbd_ms_profile",
    "pbd_single_profile",
    "pbd_profile",
    "profile",
    "profile_total",
    "RegisteredProfile",
    "register_profile",
    "profile_names",
    "profile_static_knobs",
    "profile_jit",
    "bssrdf",
    "bssrdf_dipole",
    "fresnel_transmittance_in",
]

_INV_4PI = 0.25 / np.pi


def _boundary_constants(eta, n_nodes):
    """A = (1+3C₂)/(1−2C₁), Cφ = (1−2C₁)/4, C_E = (1−3C₂)/2 (internal moments)."""
    c1 = fresnel_moment(eta, 1, n_nodes=n_nodes)
    c2 = fresnel_moment(eta, 2, n_nodes=n_nodes)
    A = (1 + 3 * c2) / (1 - 2 * c1)
    return A, 0.25 * (1 - 2 * c1), 0.5 * (1 - 3 * c2)


def _optical(sigma_a, sigma_s_prime):
    st = sigma_a + sigma_s_prime
    alpha = sigma_s_prime / st
    om = sigma_a / st  # 1 − α′, no cancellation
    D = (1 + om) / 3  # Grosjean D·σt′ = (2σa + σs′)/(3σt′)
    mu = safe_sqrt(om / D)  # σtr / σt′
    return st, alpha, om, D, mu


def _exitance(dr, dv, zr, zv, mu, D, c_phi, c_e):
    """Cφ φ + C_E E of a real source at depth zr and its image at zv (< 0), optical units."""
    er = jnp.exp(-mu * dr)
    ev = jnp.exp(-mu * dv)
    phi = _INV_4PI / D * (er / dr - ev / dv)
    E = _INV_4PI * (zr * (1 + mu * dr) * er / (dr * dr * dr) - zv * (1 + mu * dv) * ev / (dv * dv * dv))
    return c_phi * phi + c_e * E


@functools.partial(jax.jit, static_argnames=("n_nodes",))
def better_dipole_profile(r, sigma_a, sigma_s_prime, eta, *, n_nodes=64):
    r"""d'Eon's better dipole $R(r)$ (multiple scattering), mm⁻².

    $R = \frac{\alpha'^2}{4\pi}\Big[\big(C_E\frac{z_r(1+\sigma_{tr}d_r)}{d_r^2} + \frac{C_\phi}{D}\big)\frac{e^{-\sigma_{tr}d_r}}{d_r}
    - \big(C_E\frac{z_v(1+\sigma_{tr}d_v)}{d_v^2} + \frac{C_\phi}{D}\big)\frac{e^{-\sigma_{tr}d_v}}{d_v}\Big]$,
    $z_r = 1/\sigma_t'$, $z_v = -z_r - 4AD$, $D = (2\sigma_a+\sigma_s')/(3\sigma_t'^2)$,
    $\sigma_{tr} = \sqrt{\sigma_a/D}$; moments exact (:func:`fresnel_moment`).
    """
    r, sigma_a, sigma_s_prime, eta = _promote(r, sigma_a, sigma_s_prime, eta)
    st, alpha, _, D, mu = _optical(sigma_a, sigma_s_prime)
    A, c_phi, c_e = _boundary_constants(eta, n_nodes)
    zv = -1 - 4 * A * D
    rho = r * st
    far = rho > RHO_MAX
    rho = jnp.where(far, jnp.zeros_like(rho), rho)
    dr = jnp.sqrt(rho * rho + 1)
    dv = jnp.sqrt(rho * rho + zv * zv)
    R = alpha * alpha * _exitance(dr, dv, 1.0, zv, mu, D, c_phi, c_e)
    return jnp.where(far, jnp.zeros_like(R), st * st * R)


@functools.partial(jax.jit, static_argnames=("n_nodes",))
def better_dipole_total(albedo_prime, eta, *, n_nodes=64):
    r"""Plane integral of :func:`better_dipole_profile` (closed form, our derivation).

    With $\mu = \sqrt{(1-\alpha')(2-\alpha')/3}$ (= Dσtr) and
    $s = \sqrt{3(1-\alpha')/(2-\alpha')}$ (= σtr/σt′):
    $R_d = \tfrac12\alpha'^2 e^{-s}\big[C_E(1+e^{-4A\mu}) + C_\phi\,(1-e^{-4A\mu})/\mu\big]$,
    using $\int 2\pi r\,e^{-sd}/d\,dr = 2\pi e^{-s|z|}/s$ and
    $\int 2\pi r\,z(1+sd)e^{-sd}/d^3\,dr = 2\pi\,\mathrm{sgn}(z)e^{-s|z|}$.
    At α′ = 1 the limit is $C_E + 2AC_\phi = 1$ (evaluated with ``expm1``).
    """
    alpha, eta = _promote(albedo_prime, eta)
    A, c_phi, c_e = _boundary_constants(eta, n_nodes)
    om = 1 - alpha
    mu = safe_sqrt(om * (1 + om) / 3)
    s = safe_sqrt(3 * om / (1 + om))
    e4 = jnp.exp(-4 * A * mu)
    # (1 − e^{−4Aμ})/μ → 4A as μ → 0
    small = mu < 1e-30
    mu_safe = jnp.where(small, jnp.ones_like(mu), mu)
    ratio = jnp.where(small, 4 * A, -jnp.expm1(-4 * A * mu_safe) / mu_safe)
    return 0.5 * alpha * alpha * jnp.exp(-s) * (c_e * (1 + e4) + c_phi * ratio)


@functools.partial(jax.jit, static_argnames=("n_samples", "n_nodes"))
def pbd_ms_profile(r, sigma_a, sigma_s_prime, eta, *, n_samples=100, n_nodes=64):
    r"""Photon beam diffusion, multiple scattering $R_{ms}(r)$, mm⁻² (pbrt-v3 ``BeamDiffusionMS``).

    $R_{ms}(r) = \frac1N\sum_{k} \kappa_k\,\alpha'^2\,[C_\phi\,\phi(z_k) + C_E\,E(z_k)]$
    with real-source depths $z_k = -\ln(1-(k+\tfrac12)/N)/\sigma_t'$ (quantiles of
    the reduced beam), images at $z_v = -z_k - 4AD$, φ and E the better-dipole
    fluence and flux (:func:`better_dipole_profile`), and
    $\kappa = 1 - e^{-2\sigma_t'(d_r + z_k)}$ (Habel et al. 2013).
    ``n_samples`` (static) sets the accuracy/cost; 100 as in pbrt-v3.
    """
    r, sigma_a, sigma_s_prime, eta = _promote(r, sigma_a, sigma_s_prime, eta)
    st, alpha, _, D, mu = _optical(sigma_a, sigma_s_prime)
    A, c_phi, c_e = _boundary_constants(eta, n_nodes)
    dtype = jnp.result_type(st)
    u = (jnp.arange(n_samples, dtype=dtype) + 0.5) / n_samples
    zr = -jnp.log1p(-u)  # optical depths
    rho = jnp.asarray(r * st)
    far = rho > RHO_MAX
    rho = jnp.where(far, jnp.zeros_like(rho), rho)
    rho_ = rho[..., None]

    def bc(x):
        return jnp.asarray(x)[..., None]

    zv = -zr - 4 * bc(A) * bc(D)
    dr = jnp.sqrt(rho_ * rho_ + zr * zr)
    dv = jnp.sqrt(rho_ * rho_ + zv * zv)
    E = _exitance(dr, dv, zr, zv, bc(mu), bc(D), bc(c_phi), bc(c_e))
    kappa = -jnp.expm1(-2 * (dr + zr))
    R = alpha * alpha * jnp.mean(kappa * E, axis=-1)
    return jnp.where(far, jnp.zeros_like(R), st * st * R)


@functools.partial(jax.jit, static_argnames=("n_samples",))
def pbd_single_profile(r, sigma_a, sigma_s, g, eta, *, n_samples=100):
    r"""Photon beam diffusion, single scattering $R_{ss}(r)$, mm⁻² (pbrt-v3 ``BeamDiffusionSS``).

    Exact once-scattered exitance of a normally incident beam (no internal
    re-reflection), $R_{ss}(r) = \int_{t_c}^\infty \sigma_s e^{-\sigma_t t}
    e^{-\sigma_t d}\,p(-\cos\theta_o)\,[1 - F_r(\cos\theta_o)]\cos\theta_o/d^2\,dt$,
    $d = \sqrt{r^2+t^2}$, $\cos\theta_o = t/d$; below $t_c = r\sqrt{\eta^2-1}$
    the exit is totally internally reflected. Quantile samples
    $t_k = t_c - \ln(1-(k+\tfrac12)/N)/\sigma_t$. The HG argument is
    $-\cos\theta_o$ in our propagation convention (pbrt writes $+2g\cos$).
    """
    r, sigma_a, sigma_s, g, eta = _promote(r, sigma_a, sigma_s, g, eta)
    st = sigma_a + sigma_s
    albedo = sigma_s / st
    dtype = jnp.result_type(st)
    u = (jnp.arange(n_samples, dtype=dtype) + 0.5) / n_samples
    rho = jnp.asarray(r * st)
    far = rho > RHO_MAX
    rho = jnp.where(far, jnp.zeros_like(rho), rho)
    rho_ = rho[..., None]
    t_c = rho_ * safe_sqrt(jnp.asarray(eta)[..., None] ** 2 - 1)
    t = t_c - jnp.log1p(-u)
    d = jnp.sqrt(rho_ * rho_ + t * t)
    cos_o = t / d
    T = 1 - fresnel_dielectric(cos_o, jnp.asarray(eta)[..., None], jnp.ones_like(cos_o)).R
    p = hg_phase(-cos_o, jnp.asarray(g)[..., None])
    val = jnp.exp(-(d + t_c)) / (d * d) * p * T * cos_o
    R = jnp.asarray(albedo) * jnp.mean(val, axis=-1)
    return jnp.where(far, jnp.zeros_like(R), st * st * R)


@functools.partial(jax.jit, static_argnames=("n_samples", "single", "n_nodes"))
def pbd_profile(r, sigma_a, sigma_s, g, eta, *, n_samples=100, single=True, n_nodes=64):
    r"""Photon beam diffusion $R(r) = R_{ms}(r) + R_{ss}(r)$, mm⁻² (pbrt-v3 form).

    :func:`pbd_ms_profile` with σs′ = σs(1 − g) plus, if ``single`` (static),
    :func:`pbd_single_profile`.
    """
    ms = pbd_ms_profile(r, sigma_a, sigma_s * (1 - g), eta, n_samples=n_samples, n_nodes=n_nodes)
    if not single:
        return ms
    return ms + pbd_single_profile(r, sigma_a, sigma_s, g, eta, n_samples=n_samples)


# The registry's entries are profile objects (:class:`birefjax.scatter.Profile`); the old name stays.
RegisteredProfile = Profile

_REGISTRY: dict[str, Profile] = {}


def register_profile(name: str, fn: Callable | Profile, *, total: Callable | None = None, static_knobs: tuple[str, ...] = (),
                     pair_kernel: Callable | None = None, radial_kernel: Callable | None = None) -> Callable:
    r"""Register a radial profile under ``name`` (returns ``fn``).

    ``fn`` is a :class:`~birefjax.scatter.Profile` (registered as it is; the
    keywords must then be left out) or a function
    ``fn(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs) -> R(r)`` in mm⁻²
    per unit power entering (r in mm, coefficients in mm⁻¹, η = n/n_outside,
    g the medium's HG mean cosine; a diffusion profile ignores g), wrapped
    in a :class:`~birefjax.scatter.FunctionProfile` with:
    ``total(sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs)``: its plane
    integral $\int_0^\infty 2\pi r R\,dr$ in closed form (default: the
    log-radius quadrature of :func:`profile_total`). ``static_knobs``: the
    keyword knobs that change shapes or Python control flow (loop counts,
    flags, part names); every jit wrapper of the package makes them static
    (:func:`profile_static_knobs`, :func:`profile_jit`). Registering a
    tabulated profile is one line, e.g.
    ``register_profile("mc_table", tabulated_profile, static_knobs=("part",))``.
    ``pair_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0)`` (optional; scalar
    material, ``eta`` one value per sample): ``(kernel, args)`` with
    ``kernel(r2, *args)`` the same profile at squared distances r2 (mm²) for
    samples with per-sample ``args`` (arrays of eta's shape), whatever depends
    on the material alone computed once by the hook; the renderer's dense
    gather uses it (:meth:`Profile.pair_kernel`).
    A scalar ``eta`` (every sample shares it) may return ``args = ()``.
    ``radial_kernel(sigma_a, sigma_s_prime, *, g=0.0, eta=None)`` (optional;
    scalar material): ``kernel(r, eta)``, the same profile with the
    material-only work done once and η a (broadcasting) pair argument; the
    tree gather uses it, since it aggregates η per cluster
    (:meth:`Profile.radial_kernel`); with a scalar ``eta`` (every sample
    shares it), ``kernel(r)`` at that η.
    The name is then accepted everywhere a profile name is (``scatter``,
    ``RenderSettings.profile``, ``render.beam_spot_maps``, ``fit`` models).
    """
    if not isinstance(name, str) or not name:
        raise InputError(f"profile name must be a non-empty string, got {name!r}", key="profile")
    if isinstance(fn, Profile):
        if total is not None or static_knobs or pair_kernel is not None or radial_kernel is not None:
            raise InputError(f"register_profile({name!r}): a Profile object carries its own total, knobs and kernels", key="profile")
        _REGISTRY[name] = fn
    else:
        _REGISTRY[name] = FunctionProfile(name, tuple(static_knobs), fn, total, pair_kernel, radial_kernel)
    return fn


def profile_names() -> tuple[str, ...]:
    """Names of every registered profile (the registry as it is now)."""
    return tuple(_REGISTRY)


def profile_static_knobs() -> tuple[str, ...]:
    """The union of the static knobs of every registered profile, sorted: the
    ``static_argnames`` a jit wrapper of a profile-taking function needs."""
    return tuple(sorted({k for e in _REGISTRY.values() for k in e.static_knobs}))


def profile_jit(fn=None, *, static_argnames: tuple[str, ...] = (), static_argnums: tuple[int, ...] = ()):
    """``jax.jit`` whose static arguments are ``static_argnames`` plus every
    registered profile's static knobs (:func:`profile_static_knobs`); re-jitted
    when the registry gains a knob. Use as ``@profile_jit(static_argnames=(...))``."""
    if fn is None:
        return functools.partial(profile_jit, static_argnames=static_argnames, static_argnums=static_argnums)
    cache: dict = {}
    params = inspect.signature(fn).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())

    @functools.wraps(fn)
    def wrapper(*args, **kw):
        knobs = tuple(k for k in profile_static_knobs() if takes_any or k in params)
        j = cache.get(knobs)
        if j is None:
            j = cache[knobs] = jax.jit(fn, static_argnames=tuple(static_argnames) + knobs, static_argnums=static_argnums)
        return j(*args, **kw)

    return wrapper


def _diffusion(fn):
    """Registry adapter of a diffusion profile: accepts and ignores ``g``."""

    @functools.wraps(fn)
    def f(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        del g  # diffusion depends on g only through σs′
        return fn(r, sigma_a, sigma_s_prime, eta, **knobs)

    return f


def _albedo_total(fn):
    def t(sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        del g
        return fn(sigma_s_prime / (sigma_a + sigma_s_prime), eta, **knobs)

    return t


register_profile("dipole", DIPOLE)
register_profile("better_dipole", _diffusion(better_dipole_profile), total=_albedo_total(better_dipole_total), static_knobs=("n_nodes",))
register_profile("pbd", _diffusion(pbd_ms_profile), static_knobs=("n_samples", "n_nodes"))


def profile(name) -> Profile:
    """The profile registered under ``name``: a :class:`~birefjax.scatter.Profile`
    (built in: ``"dipole"``, ``"better_dipole"``, ``"pbd"``, ``"mc_table"``
    (:mod:`.tabulated`); more via :func:`register_profile`).

    Callable with the registry's signature ``f(r, sigma_a, sigma_s_prime, eta,
    *, g=0.0, **knobs)`` → mm⁻² (module docstring lists the knobs); also
    ``.total``, ``.pair_kernel``, ``.radial_kernel``, ``.static_knobs``.
    Unknown names raise :class:`birefjax.errors.InputError`.
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown diffusion profile {name!r}; choose one of {', '.join(_REGISTRY)}", key="profile") from None


def profile_pair_kernel(name):
    """The registered pair-loop hook ``(σa, σs′, η, *, g) -> (kernel(r2, *args), args)``
    of profile ``name`` (:func:`register_profile`), or None. Kept for old
    callers: the gathers ask :meth:`Profile.pair_kernel`."""
    return getattr(profile(name), "pair_hook", None)


def profile_radial_kernel(name):
    """The registered material-hoisted hook ``(σa, σs′, *, g, eta=None) ->
    kernel(r, eta)`` (or ``kernel(r)`` for a scalar η) of profile ``name``
    (:func:`register_profile`), or None. Kept for old callers: the gathers
    ask :meth:`Profile.radial_kernel`."""
    return getattr(profile(name), "radial_hook", None)


@profile_jit(static_argnums=(0,))
def profile_total(name, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
    r"""Total diffuse reflectance $\int_0^\infty 2\pi r R(r)\,dr$ of a registered profile.

    The profile's closed form when it has one (``"dipole"``:
    :func:`dipole_total`; ``"better_dipole"``: :func:`better_dipole_total`);
    otherwise (``"pbd"``) composite Gauss–Legendre in log(r σt′) over
    [1e-6, 1e4] (:func:`birefjax.scatter.profile_base.quadrature_total`:
    relative error < 1e-4 for σa/σt′ ≥ 1e-4, tested against scipy quad; for
    weaker absorption the tail beyond 1e4 mean free paths is missed). ``g``
    is passed to the profile (diffusion ignores it).
    """
    return profile(name).total(sigma_a, sigma_s_prime, eta, g=g, **knobs)


def fresnel_transmittance_in(cos_theta, eta):
    """Unpolarised transmittance ``1 − F_r`` for light from outside (index 1) into index ``eta``."""
    return 1 - fresnel_dielectric(jnp.abs(cos_theta), jnp.ones_like(jnp.asarray(eta)), eta).R


@profile_jit(static_argnames=("profile_name",))
def bssrdf(x_i, w_i, normal_i, x_o, w_o, normal_o, sigma_a, sigma_s_prime, eta, *, profile_name="dipole", g=0.0, **knobs):
    r"""Diffusion BSSRDF $S_d = \frac1\pi F_t(\eta,\omega_i)\,R(|x_i - x_o|)\,F_t(\eta,\omega_o)$, mm⁻² sr⁻¹.

    Jensen et al. 2001 (multiple-scattering term). ``w_i``, ``w_o`` point away
    from the surface (towards light and viewer); ``normal_*`` are outward unit
    normals; $F_t = 1 - F_r$ is the unpolarised Fresnel transmittance from
    outside at $|\mathbf n\cdot\omega|$. ``profile_name`` selects the radial
    profile from the registry (``g``: the medium's HG mean cosine, passed to
    it). Symmetric in (i ↔ o): reciprocal.
    Convention: $L_o(x_o,\omega_o) = \int\!\int S_d\,L_i\,|\mathbf n_i\cdot\omega_i|\,d\omega_i\,dA_i$.
    Note that this S_d re-emits only the fraction $(1/\pi)\int F_t\cos\,d\omega$
    (0.939 at η = 1.3) of R_d (bssrdf.md §1.1), exactly as in the paper.
    """
    r = norm(jnp.asarray(x_i) - jnp.asarray(x_o))
    R = profile(profile_name)(r, sigma_a, sigma_s_prime, eta, g=g, **knobs)
    ti = fresnel_transmittance_in(jnp.dot(normal_i, w_i), eta)
    to = fresnel_transmittance_in(jnp.dot(normal_o, w_o), eta)
    return ti * R * to / np.pi


def bssrdf_dipole(x_i, w_i, normal_i, x_o, w_o, normal_o, sigma_a, sigma_s_prime, eta, *, exact_fdr=False):
    """:func:`bssrdf` with the classical dipole of Jensen et al. 2001."""
    return bssrdf(x_i, w_i, normal_i, x_o, w_o, normal_o, sigma_a, sigma_s_prime, eta, profile_name="dipole", exact_fdr=exact_fdr)
