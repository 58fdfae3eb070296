r"""The tabulated profile of one material as a dense 1-D table in r, for pair loops.

Inside one render the material of a channel (σa, σs′, g) is fixed; only r and
the per-sample boundary index η_j vary from pair to pair. Between the η grid
nodes of the Monte Carlo tables the profile is log-linear in η
(:mod:`birefjax.scatter.tabulated`: log-bilinear in (g, η) over the corner
tables), so for η in cell c = [η_c, η_{c+1}], t = (η − η_c)/(η_{c+1} − η_c),

$$\log R(r;\eta) = A_c(r) + t\,\bigl(A_{c+1}(r) - A_c(r)\bigr),\qquad
A_e(r) = \log R(r;\,\sigma_a, \sigma_s', g, \eta_e),$$

exactly. :func:`radial_table` samples every $A_e$ once per material from
:func:`birefjax.scatter.tabulated_grid.log_profile` (traced, so it stays
differentiable in σa, σs′, g) on :data:`N_NODES` nodes uniform in
$u = \sqrt{r}$ over $[0, \sqrt{r_{end}}]$ (fine near r = 0, where the
profile varies on the scale of a mean free path, coarser in the smooth
tail), linear in u between nodes. A pair then costs one square root of r,
four table reads and one exp (:func:`radial_pair_kernel`), no bicubic
interpolation and no (g, η) corner sum.

Range: $r_{end} = \min(D/\sigma_{tr},\ \tilde\rho_{hi}/\sigma_{t,\max})$ with
D = :data:`DECAY_EFOLDS` diffusion decay lengths (σtr = √(3σa σt′), Jensen
et al. 2001) and ρ̃_hi the tables' last radius node; beyond r_end the table
gives 0 (the profile there is below e^{−D} of its peak scale). The
interpolation error against :func:`birefjax.scatter.tabulated_profile` is
measured in ``papers/profile-tables.md`` and tested
(``tests/scatter/test_tabulated_radial.py``).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

N_NODES = 4096  # u = √r nodes per η node
DECAY_EFOLDS = 40.0  # r_end in diffusion decay lengths 1/σtr


class RadialTable(eqx.Module):
    r"""log R of one material on u = √r nodes, per η cell, in pair-loop form
    (flat arrays, cell c occupying entries c·n … c·n + n − 1):
    ``a`` = A_c(u_k), ``da`` = A_c(u_{k+1}) − A_c(u_k), ``d`` = A_{c+1}(u_k) − A_c(u_k),
    ``dd`` = d(u_{k+1}) − d(u_k); ``inv_h`` = 1/Δu (mm^−½); ``eta_nodes`` the
    table grid's η nodes (static)."""

    a: jnp.ndarray
    da: jnp.ndarray
    d: jnp.ndarray
    dd: jnp.ndarray
    inv_h: jnp.ndarray
    eta_nodes: tuple = eqx.field(static=True)
    n: int = eqx.field(static=True)


def _r_end(G, sigma_a, sigma_s_prime, g):
    """r_end (mm): D diffusion lengths, and no farther than the tables' last
    radius node at the medium's own σt (beyond it every corner table is in its
    log-linear tail already)."""
    s_tr = jnp.sqrt(3 * jnp.maximum(sigma_a, 0) * (sigma_a + sigma_s_prime))
    st = sigma_a + sigma_s_prime / (1 - g)
    rho_hi = float(np.min(np.exp(np.asarray(G.x0, np.float64) + (G.n_x - 2) * np.asarray(G.hx, np.float64))))
    by_decay = DECAY_EFOLDS / jnp.maximum(s_tr, jnp.finfo(s_tr.dtype).tiny)
    return jnp.minimum(rho_hi / st, by_decay)


def radial_table(sigma_a, sigma_s_prime, *, g=0.0, part="multiple", folder=None, n=N_NODES) -> RadialTable:
    """The :class:`RadialTable` of scalar (σa, σs′, g) (traced values allowed:
    built inside the caller's trace, differentiable in them). ``part`` as in
    :func:`birefjax.scatter.tabulated_profile`; g must lie on the table grid
    (checked when concrete)."""
    from .tabulated import _check_static, _promote, load_grid
    from .tabulated_grid import interp_grid, log_profile

    grid = load_grid(folder)
    _check_static(part, g, grid.eta_values[0], folder)
    sigma_a, sigma_s_prime, g = _promote(sigma_a, sigma_s_prime, g)
    dtype = sigma_a.dtype
    G = interp_grid(folder, jnp.dtype(dtype).name, part)
    r_end = _r_end(G, sigma_a, sigma_s_prime, g)
    u = jnp.sqrt(r_end) * jnp.linspace(0.0, 1.0, n, dtype=dtype)
    etas = jnp.asarray(grid.eta_values, dtype)
    # A_e(u_k): (n_eta, n); the parts of part="total" add after the (g, η) interpolation
    one = lambda e: jax.scipy.special.logsumexp(log_profile(G, grid, u * u, sigma_a, sigma_s_prime, e, g), axis=0)
    A = jax.vmap(one)(etas)
    nxt = lambda x: jnp.concatenate([x[..., 1:], x[..., -1:]], axis=-1) - x
    D = A[1:] - A[:-1]
    a, d = A[:-1], D
    return RadialTable(a=a.ravel(), da=nxt(a).ravel(), d=d.ravel(), dd=nxt(d).ravel(),
                       inv_h=(n - 1) / jnp.sqrt(r_end), eta_nodes=tuple(float(v) for v in grid.eta_values), n=n)


def radial_sample_args(table: RadialTable, eta):
    """Per-sample arguments (flat offset of η's cell, t in the cell) for
    :func:`radial_pair_kernel`; η clamped to the grid (check it first)."""
    from .tabulated import _cell

    eta = jnp.asarray(eta)
    ie, te = _cell(np.asarray(table.eta_nodes), eta)
    return ie * table.n, te


def radial_pair_kernel(table: RadialTable, r2, offset, t):
    r"""R(r) (mm⁻²) at squared distances ``r2`` (mm²) for samples with
    :func:`radial_sample_args` ``offset``, ``t`` (broadcasting):
    exp(A + f ΔA + t (d + f Δd)) at the node below u = √r, f its fraction;
    0 beyond r_end. Finite, with finite gradients, for r2 ≥ 0."""
    q = jnp.sqrt(jnp.sqrt(r2)) * table.inv_h
    inside = q < table.n - 1
    q = jnp.minimum(q, table.n - 1.0)
    i = jnp.minimum(q.astype(jnp.int32), table.n - 2)
    f = q - i.astype(q.dtype)
    k = i + offset
    L = table.a[k] + f * table.da[k] + t * (table.d[k] + f * table.dd[k])
    return jnp.where(inside, jnp.exp(L), jnp.zeros_like(L))


def tabulated_radial(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="multiple", folder=None, n=N_NODES):
    """:func:`birefjax.scatter.tabulated_profile` through the 1-D table
    (same arguments; scalar material, ``r`` and ``eta`` broadcasting): for
    checks of the table and for callers that evaluate one material at many
    radii."""
    tab = radial_table(sigma_a, sigma_s_prime, g=g, part=part, folder=folder, n=n)
    off, t = radial_sample_args(tab, eta)
    r = jnp.asarray(r, tab.a.dtype)
    return radial_pair_kernel(tab, r * r, off, t)


def mc_table_pair_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """Registry hook of ``"mc_table"``: (kernel(r2, offset, t), per-sample
    args) for the renderer's pair loop (multiple part)."""
    tab = radial_table(sigma_a, sigma_s_prime, g=g, part="multiple", folder=folder)
    off, t = radial_sample_args(tab, eta)
    return (lambda r2, o, tt: radial_pair_kernel(tab, r2, o, tt)), (off, t)


__all__ = ["N_NODES", "RadialTable", "radial_pair_kernel", "radial_sample_args", "radial_table", "tabulated_radial"]
