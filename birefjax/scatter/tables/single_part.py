r"""Single scattering of a half-space under a normal pencil beam: the k = 1 part of R(r), exactly.

A photon entering at the origin along the inward normal (normal incidence: the
refracted beam stays normal) reaches depth z with density σt e^{−σt z}, is
scattered once (albedo a = σs/σt, Henyey–Greenstein phase function p) towards
the surface point at distance r, survives the path ℓ = √(r² + z²) with
e^{−σt ℓ} and leaves with the unpolarised inner Fresnel transmittance
1 − F(μ), μ = z/ℓ the cosine at the face (TIR: F = 1). Per entering photon and
unit area (the standard single-scattering integral of a semi-infinite medium,
e.g. van de Hulst, *Multiple Light Scattering* (1980), ch. 12; Wang, Jacques &
Zheng, MCML (1995), for the geometry of the walk it equals):

$$R_1(r) = a\,\sigma_t^2\,F_1(\sigma_t r),\qquad
F_1(\rho) = \int_0^\infty e^{-z}\,p(-\mu)\,\frac{\mu}{\ell^2}\,(1-F(\mu))\,e^{-\ell}\,dz
\quad(\sigma_t = 1),$$

p at the deflection cosine −μ (in along +z, out towards the surface). With the
path length in units of ρ, t = (z + ℓ)/ρ ≥ 1 (z = ρ(t² − 1)/(2t),
μ = (t² − 1)/(t² + 1)):

$$F_1(\rho) = \frac{1}{\rho}\int_1^\infty e^{-\rho t}\,K(t)\,dt,\qquad
K(t) = \frac{2(t^2-1)}{(t^2+1)^2}\,p(-\mu)\,(1-F(\mu)),$$

$$\frac{d\ln F_1}{d\ln\rho} = -1 - \rho\,\langle t\rangle_\rho,\qquad
\int_0^\infty 2\pi\rho\,F_1\,d\rho = 2\pi\int_1^\infty \frac{K(t)}{t}\,dt.$$

K vanishes below the critical path t_c = √((1 + μ_c)/(1 − μ_c)),
μ_c = √(1 − 1/η²). Quadrature: t = t_c + s, trapezoid in ln s over
[10⁻¹², 10⁸] (the log domain keeps e^{−ρ t} finite for ρ up to 10⁴). F₁ ~ 1/ρ
at the centre (its plane integral is finite). Host numpy, float64; the
profile tables' evaluators (:mod:`birefjax.scatter.tables`) use these
values instead of the tables' sparse, pooled k = 1 tallies (their
measurement: ``papers/profile-tables.md``).

This module also holds the single part as the table evaluators use it:
:func:`single_grid` (the kernel over a table grid's (g, η) range),
:func:`log_single_profile` (R₁(r) of a material) and
:func:`single_part_total` (its R_d).
"""

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._numerics import safe_sqrt
from ...array_cache import cached_arrays, digest, source_digest
from ...optics import fresnel_dielectric
from .bins import ln_albedo
from .grid import bilinear_corners, load_grid

RHO_LO, RHO_HI = 5e-4, 2e3  # mfp: range of the nodes (constant below, log-linear in ln ρ above)
NODES_PER_DECADE = 40  # ln ρ nodes (cubic Hermite with the exact slopes)
# kernel grid nodes, uniform in u = −ln(1 − g) and in μ_c(η) (dense where the
# kernel changes fastest: g → 1, and η → 1 where t_c has an infinite slope)
U_STEP, MU_STEP = 0.05, 0.0125
_S = np.geomspace(1e-12, 1e8, 2401)  # t − t_c nodes
_W = _S * np.log(_S[1] / _S[0])  # trapezoid weights in ln s (end corrections negligible)


def critical_cosine(eta):
    """μ_c = √(1 − 1/η²) (0 for η ≤ 1); JAX, finite gradient at η = 1 (clamped square root)."""
    eta = jnp.maximum(jnp.asarray(eta), 1.0)
    return safe_sqrt(1.0 - 1.0 / (eta * eta))


def critical_path(eta):
    """t_c = √((1 + μ_c)/(1 − μ_c)) (1 for η ≤ 1); JAX."""
    mu_c = critical_cosine(eta)
    return jnp.sqrt((1 + mu_c) / (1 - mu_c))


_fresnel_r = jax.jit(lambda mu, eta: fresnel_dielectric(mu, eta, 1.0).R)


def _kernels(g, eta):
    """K(t_c(η) + s) on the s nodes for every (g, η) pair of the 1-D arrays
    (numpy float64, shape (n_g, n_η, n_s)) and t itself (n_η, n_s)."""
    mu_c = np.sqrt(np.maximum(1.0 - 1.0 / np.asarray(eta, np.float64) ** 2, 0.0))
    tc = np.sqrt((1 + mu_c) / (1 - mu_c))
    t = tc[:, None] + _S[None, :]
    one_m_mu = 2.0 / (t * t + 1.0)
    mu = 1.0 - one_m_mu
    with jax.ensure_compile_time_eval():  # one compiled program, not op-by-op dispatches (23 compiles)
        fr = np.asarray(_fresnel_r(jnp.asarray(mu), jnp.asarray(eta)[:, None]), np.float64)
    g = np.asarray(g, np.float64)[:, None, None]
    p = (1 - g * g) / (4 * math.pi * (1 + g * g + 2 * g * mu[None]) ** 1.5)
    # 2(t² − 1)/(t² + 1)² = (t² − 1)(1 − μ)²/2
    return ((t * t - 1.0) * one_m_mu * one_m_mu / 2.0 * np.clip(1.0 - fr, 0.0, 1.0))[None] * p, t, tc


def _x_nodes():
    n = int(round(math.log10(RHO_HI / RHO_LO) * NODES_PER_DECADE)) + 1
    return np.linspace(math.log(RHO_LO), math.log(RHO_HI), n)


def single_kernel_values(g, eta):
    r"""ln F₁, d ln F₁/d ln ρ on the ln ρ nodes (n,) and ∫2πρF₁ for every (g, η)
    of the 1-D arrays ``g``, ``eta`` (numpy float64: (n_g, n_η, n), (n_g, n_η, n),
    (n_g, n_η)); σt = 1. One matrix product per moment: the s nodes are shared."""
    x = _x_nodes()
    rho = np.exp(x)
    k, t, tc = _kernels(np.atleast_1d(g), np.atleast_1d(eta))
    e = np.exp(-rho[:, None] * _S[None, :])  # (n, n_s)
    wk = _W * k  # (n_g, n_η, n_s)
    mom = lambda w: (w.reshape(-1, w.shape[-1]) @ e.T).reshape(w.shape[:2] + (e.shape[0],))  # BLAS, not einsum's loop
    s0 = mom(wk)
    s1 = mom(wk * t[None])
    log_f = -rho * tc[None, :, None] - x + np.log(s0)
    slope = -1.0 - rho * s1 / s0
    total = 2 * math.pi * np.sum(wk / t[None], axis=-1)
    return x, log_f, slope, total


def single_total(g, eta) -> float:
    r"""∫ 2πρ F₁ dρ = 2π ∫ K(t)/t dt: the single-scattering R_d per entering
    photon divided by the albedo a (numpy, one (g, η))."""
    return float(single_kernel_values(float(g), float(eta))[3][0, 0])


class SingleKernelGrid(eqx.Module):
    """L = ln F₁ + ρ t_c(η) and dL/d ln ρ on uniform (g, η, ln ρ) nodes, and
    ln ∫2πρF₁ on the (g, η) nodes (:func:`kernel_grid`). Factoring out
    e^{−ρ t_c(η)} leaves a function that is smooth in η (t_c has an infinite
    slope at η = 1) and nearly linear in g."""

    L: jnp.ndarray  # (n_u, n_μ, n_x)
    dL: jnp.ndarray  # (n_u, n_μ, n_x)
    log_total: jnp.ndarray  # (n_u, n_μ)
    u0: float = eqx.field(static=True)  # u = −ln(1 − g) nodes u0 + hu·i
    hu: float = eqx.field(static=True)
    mu0: float = eqx.field(static=True)  # μ_c(η) nodes mu0 + hmu·j
    hmu: float = eqx.field(static=True)
    x0: float = eqx.field(static=True)
    hx: float = eqx.field(static=True)


def _axis(lo, hi, step):
    n = max(int(math.ceil((hi - lo) / step - 1e-9)), 0) + 1
    return np.linspace(lo, hi, n) if n > 1 else np.asarray([lo])


def cached_kernel_values(gs, es):
    """:func:`single_kernel_values` of the node arrays, through the on-disk
    array cache (:mod:`birefjax.array_cache`; keyed on the nodes and the
    source of this module, of ``birefjax.optics`` (Fresnel) and ``_numerics``)."""
    key = {"g": digest(np.asarray(gs, np.float64)), "eta": digest(np.asarray(es, np.float64)),
           "src": source_digest(__name__, "birefjax.optics", "birefjax._numerics")}

    def build():
        x, log_f, slope, total = single_kernel_values(gs, es)
        return {"x": x, "log_f": log_f, "slope": slope, "total": total}

    d = cached_arrays("single-kernel", key, build)
    return d["x"], d["log_f"], d["slope"], d["total"]


@functools.lru_cache(maxsize=8)
def kernel_grid(g_lo, g_hi, eta_lo, eta_hi, dtype_name) -> SingleKernelGrid:
    """The single-scattering kernel on nodes uniform in u = −ln(1 − g) and
    μ_c(η), ≤ :data:`U_STEP`, :data:`MU_STEP` apart, over [g_lo, g_hi] ×
    [eta_lo, eta_hi] (a single node where lo = hi)."""
    mu = lambda e: math.sqrt(max(1.0 - 1.0 / (e * e), 0.0))
    us, ms = _axis(-math.log1p(-g_lo), -math.log1p(-g_hi), U_STEP), _axis(mu(eta_lo), mu(eta_hi), MU_STEP)
    gs, es = -np.expm1(-us), 1.0 / np.sqrt(1.0 - ms * ms)
    x, log_f, slope, total = cached_kernel_values(gs, es)
    rho = np.exp(x)
    mu_c = np.sqrt(np.maximum(1.0 - 1.0 / es**2, 0.0))
    tc = np.sqrt((1 + mu_c) / (1 - mu_c))[None, :, None]
    f = lambda a: np.asarray(a, dtype_name)
    return SingleKernelGrid(
        L=f(log_f + rho * tc), dL=f(slope + rho * tc), log_total=f(np.log(total)),
        u0=float(us[0]), hu=float(us[1] - us[0]) if us.size > 1 else 1.0,
        mu0=float(ms[0]), hmu=float(ms[1] - ms[0]) if ms.size > 1 else 1.0,
        x0=float(x[0]), hx=float(x[1] - x[0]))


def _uniform_cell(q, start, h, n):
    """Cell and fraction of q on the ``n`` uniform nodes start + h·i (clamped)."""
    if n == 1:
        return jnp.zeros(jnp.shape(q), jnp.int32), jnp.zeros_like(q)
    s = jnp.clip((q - start) / h, 0, n - 1)
    i = jnp.clip(jnp.floor(s), 0, n - 2)
    return i.astype(jnp.int32), s - i


def _corners(K: SingleKernelGrid, g, eta):
    """(i, j, weight) of the 4 kernel-grid nodes around (g, η), bilinear in (−ln(1 − g), μ_c(η))."""
    ng, ne = K.L.shape[:2]
    ig, tg = _uniform_cell(-jnp.log1p(-g), K.u0, K.hu, ng)
    ie, te = _uniform_cell(critical_cosine(eta), K.mu0, K.hmu, ne)
    return tuple((i, j, w) for (i, j), w in bilinear_corners(ig, tg, ng, ie, te, ne))


def kernel_at(K: SingleKernelGrid, g: float, eta: float) -> SingleKernelGrid:
    """``K`` reduced to one node at concrete scalar (g, η): the bilinear blend
    of the four corner node rows (the same weights as :func:`log_single_kernel`),
    done once on the host. The Hermite sum is linear in the node values, so
    the reduced grid gives the same ln F₁ with one row read per radius instead
    of four (a fit with g and η fixed)."""
    L, dL, T = (np.asarray(a, np.float64) for a in (K.L, K.dL, K.log_total))
    with jax.ensure_compile_time_eval():  # the corner weights of log_single_kernel, concrete
        wts = [(int(i), int(j), float(w)) for i, j, w in _corners(K, jnp.asarray(float(g)), jnp.asarray(float(eta)))]
    blend = lambda a: sum(w * a[i, j] for i, j, w in wts)
    dt = K.L.dtype
    return SingleKernelGrid(
        L=jnp.asarray(blend(L)[None, None], dt), dL=jnp.asarray(blend(dL)[None, None], dt),
        log_total=jnp.asarray(np.asarray(blend(T)).reshape(1, 1), dt),
        u0=0.0, hu=1.0, mu0=0.0, hmu=1.0, x0=K.x0, hx=K.hx)


def log_single_kernel(K: SingleKernelGrid, rho, g, eta):
    r"""ln F₁(ρ; g, η) (σt = 1; R₁(r) = a σt² F₁(σt r)) at the requested g, η
    (no table interpolation): cubic Hermite in ln ρ with the exact slopes on
    each node, bilinear in (−ln(1 − g), μ_c(η)) between nodes, then − ρ t_c(η). Constant below
    ρ = :data:`RHO_LO` (the 1/ρ core cut), log-linear in ln ρ beyond
    :data:`RHO_HI`. ``rho``, ``g``, ``eta`` broadcast; dtype-generic."""
    rho, g, eta = jnp.broadcast_arrays(rho, g, eta)
    n_x = K.L.shape[-1]
    rho_c = jnp.maximum(rho, RHO_LO)
    xq = jnp.log(rho_c)
    x_hi = K.x0 + (n_x - 1) * K.hx
    i, t = _uniform_cell(jnp.minimum(xq, x_hi), K.x0, K.hx, n_x)
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + t) * K.hx, 3 * t2 - 2 * t3, (t3 - t2) * K.hx
    KL, KdL = jnp.asarray(K.L, rho.dtype), jnp.asarray(K.dL, rho.dtype)
    L = jnp.zeros_like(rho)
    one = K.L.shape[:2] == (1, 1)  # a grid reduced to one (g, η) node (kernel_at): one row
    corners = ((0, 0, 1.0),) if one else _corners(K, g, eta)
    for ig, ie, w in corners:  # 2 nodes × (value, slope) per corner: scalar gathers
        val = h00 * KL[ig, ie, i] + h10 * KdL[ig, ie, i] + h01 * KL[ig, ie, i + 1] + h11 * KdL[ig, ie, i + 1]
        L = L + w * (val + jnp.maximum(xq - x_hi, 0) * KdL[ig, ie, n_x - 1])
    return L - rho_c * critical_path(eta)


def log_single_total(K: SingleKernelGrid, g, eta):
    """ln ∫2πρF₁ dρ at (g, η), bilinear between the kernel grid's nodes
    (in −ln(1 − g), μ_c(η))."""
    g, eta = jnp.broadcast_arrays(g, eta)
    T = jnp.asarray(K.log_total, g.dtype)
    return sum(w * T[ig, ie] for ig, ie, w in _corners(K, g, eta))


# ---------------------------------------------------------------- the single part of the table evaluators
def single_grid(folder, dtype_name) -> SingleKernelGrid:
    """The exact single-scattering kernel over the (g, η) range of the table
    grid of ``folder``."""
    grid = load_grid(folder)
    return kernel_grid(float(grid.g_values[0]), float(grid.g_values[-1]), float(grid.eta_values[0]),
                       float(grid.eta_values[-1]), dtype_name)


def single_part_total(K: SingleKernelGrid, albedo_prime, eta, g):
    """a ∫2πρ̃F₁ dρ̃ at (g, η), σt′ = 1: the single-scattering R_d."""
    return jnp.exp(ln_albedo(1 - albedo_prime, albedo_prime / (1 - g)) + log_single_total(K, g, eta))


def log_single_profile(K: SingleKernelGrid, r, sigma_a, sigma_s_prime, eta, g):
    r"""ln R₁(r) = ln a + 2 ln σt + ln F₁(σt r; g, η), mm⁻², per entering power:
    the exact single scattering at the requested (g, η), σs = σs′/(1 − g)
    (:func:`log_single_kernel`; ``K`` its kernel grid). Broadcasts."""
    sigma_s = sigma_s_prime / (1 - g)
    st = sigma_a + sigma_s
    st_safe = jnp.where(st > 0, st, jnp.ones_like(st))
    return ln_albedo(sigma_a, sigma_s) + 2 * jnp.log(st_safe) + log_single_kernel(K, st_safe * r, g, eta)


__all__ = ["SingleKernelGrid", "cached_kernel_values", "critical_cosine", "critical_path", "kernel_at", "kernel_grid",
           "log_single_kernel", "log_single_profile", "log_single_total", "single_grid", "single_kernel_values",
           "single_part_total", "single_total"]
