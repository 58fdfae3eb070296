r"""The exact evaluator: every (ρ̃, k) bin of the 4 corner tables summed per call (the reference).

$R(r) = \sigma_t^2\,\tilde R(\sigma_t r;\,a)$ with R̃ the bin sums of
:mod:`birefjax.scatter.tables.bins`, log-bilinear in (g, η) over the corner
tables (each at the same (σa, σs′) with its own g, σs = σs′/(1 − g_corner)),
plus the exact single scattering of :mod:`birefjax.scatter.tables.single_part`
at the requested (g, η). Slow (4 × 65 × 159 terms per part and point): it
defines what the fast evaluator (:mod:`birefjax.scatter.tables.evaluate`)
interpolates and is the reference its tests compare against.
"""

import jax
import jax.numpy as jnp

from ..._numerics import promote_floats
from .bins import (
    grid_arrays,
    ln_albedo,
    log_bin_probability,
    log_profile_at,
    log_profile_nodes,
    take_tables,
)
from .grid import check_request, corner_tables, load_grid
from .single_part import (
    SingleKernelGrid,
    log_single_profile,
    single_grid,
    single_part_total,
)


def _stacked_corners(grid, g, eta):
    """(flat indices, g values, weights) of the 4 corner tables, each stacked (…, 4)."""
    return tuple(jnp.stack(x, axis=-1) for x in zip(*corner_tables(grid, g, eta), strict=True))


def _profile_one(arrays, grid, r, sigma_a, sigma_s_prime, eta, g):
    """Scalar (σa, σs′, η, g), r of any shape → R(r), mm⁻², summed over the
    parts in ``arrays`` (the multiple part's pooled
    :class:`~birefjax.scatter.tables.bins.BinArrays`, or the kernel grid of
    :mod:`birefjax.scatter.tables.single_part` for the exact single scattering):
    the total is single + multiple, each interpolated on its own nodes (so
    the parts add up)."""
    return sum(_part_profile(A, grid, r, sigma_a, sigma_s_prime, eta, g) for A in arrays)


def _part_profile(A, grid, r, sigma_a, sigma_s_prime, eta, g):
    """One part: the single part exactly at (g, η) (``A`` the kernel grid of
    :mod:`birefjax.scatter.tables.single_part`); the multiple part log-bilinear
    over the 4 corner tables, each at the same (σa, σs′) with its own g
    (σs = σs′/(1 − g_corner))."""
    if isinstance(A, SingleKernelGrid):
        return jnp.exp(log_single_profile(A, r, sigma_a, sigma_s_prime, eta, g))
    idx, gc, w = _stacked_corners(grid, g, eta)
    sigma_s = sigma_s_prime / (1 - gc)  # (4,)
    st = sigma_a + sigma_s
    ln_a = ln_albedo(sigma_a, sigma_s)
    rho = st[:, None] * jnp.reshape(r, (1, -1))  # (4, m)
    sub = take_tables(A, idx)
    nodes, slopes = log_profile_nodes(sub, ln_a)  # (4, n)
    logR = log_profile_at(sub.log_node[:, None, :], nodes[:, None, :], slopes[:, None, :], rho) + 2 * jnp.log(st)[:, None]
    return jnp.exp(jnp.sum(w[:, None] * logR, axis=0)).reshape(jnp.shape(r))


def tabulated_profile_exact(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total", folder=None):
    r"""The exact table evaluation behind
    :func:`birefjax.scatter.tables.tabulated_profile`: every (ρ̃, k) bin
    summed per (σa, σs′) (4 corner tables × 65 × 159 terms per part), then
    the ρ̃ interpolation of :mod:`birefjax.scatter.tables.bins`. Same
    arguments and result (mm⁻², per entering power; r = 0 gives the inner
    disc's average). Slow: the reference that builds and checks the
    precomputed grid.
    """
    check_request(part, g, eta, folder)
    r, sigma_a, sigma_s_prime, eta, g = promote_floats(r, sigma_a, sigma_s_prime, eta, g)
    dname = jnp.dtype(r.dtype).name
    grid = load_grid(folder)
    arrays = tuple(single_grid(folder, dname) if p == "single" else grid_arrays(folder, dname, p, pooled=True)[1]
                   for p in (("single", "multiple") if part == "total" else (part,)))
    pshape = jnp.broadcast_shapes(sigma_a.shape, sigma_s_prime.shape, eta.shape, g.shape)
    if pshape == ():
        return _profile_one(arrays, grid, r, sigma_a, sigma_s_prime, eta, g)
    shape = jnp.broadcast_shapes(r.shape, pshape)
    args = [jnp.broadcast_to(x, shape).ravel() for x in (r, sigma_a, sigma_s_prime, eta, g)]
    f = lambda rr, sa, sp, e, gg: _profile_one(arrays, grid, rr, sa, sp, e, gg)
    return jax.vmap(f)(*args).reshape(shape)


def tabulated_total_exact(albedo_prime, eta, *, g=0.0, part="total", folder=None):
    r"""The exact sum behind :func:`birefjax.scatter.tables.tabulated_total`
    (same arguments and result): $R_d = \sum_{\tilde\rho,k} P(\tilde\rho,k)\,a^k$
    over every bin of the 4 corner tables per call. Slow: the reference that
    builds and checks the precomputed totals.
    """
    check_request(part, g, eta, folder)
    albedo_prime, eta, g = promote_floats(albedo_prime, eta, g)
    dname = jnp.dtype(albedo_prime.dtype).name
    grid, A = grid_arrays(folder, dname, "multiple")
    K = single_grid(folder, dname)

    def one(al, e, gg):
        idx, gc, w = _stacked_corners(grid, gg, e)
        tot = jnp.zeros((), gc.dtype)
        if part != "single":  # log-bilinear over the corner tables, as the profiles
            ln_a = ln_albedo(1 - al, al / (1 - gc))
            tot = tot + jnp.exp(jnp.sum(w * jax.nn.logsumexp(log_bin_probability(take_tables(A, idx), ln_a), axis=-1)))
        if part != "multiple":  # exact single scattering at (g, η): a ∫2πρ̃F₁
            tot = tot + single_part_total(K, al, e, gg)
        return tot

    shape = jnp.broadcast_shapes(albedo_prime.shape, eta.shape, g.shape)
    args = [jnp.broadcast_to(x, shape).ravel() for x in (albedo_prime, eta, g)]
    return jax.vmap(one)(*args).reshape(shape)


__all__ = ["tabulated_profile_exact", "tabulated_total_exact"]
