r"""The tabulated profile of one material as a dense 1-D table in r, for pair loops.

Inside one render the material of a channel (σa, σs′, g) is fixed; only r and
the per-sample boundary index η_j vary from pair to pair. Between the η grid
nodes of the Monte Carlo tables the profile is log-linear in η
(:mod:`birefjax.scatter.tables.evaluate`: log-bilinear in (g, η) over the corner
tables), so for η in cell c = [η_c, η_{c+1}], t = (η − η_c)/(η_{c+1} − η_c),

$$\log R(r;\eta) = A_c(r) + t\,\bigl(A_{c+1}(r) - A_c(r)\bigr),\qquad
A_e(r) = \log R(r;\,\sigma_a, \sigma_s', g, \eta_e),$$

exactly. :func:`radial_table` samples every $A_e$ once per material from
:func:`birefjax.scatter.tables.interp.log_profile` (traced, so it stays
differentiable in σa, σs′, g) on :data:`N_NODES` nodes uniform in
$u = \sqrt{r}$ over $[0, \sqrt{r_{end}}]$ (fine near r = 0, where the
profile varies on the scale of a mean free path, coarser in the smooth
tail), linear in u between nodes. A pair then costs one square root of r,
two table reads and one exp (:func:`radial_pair_kernel`), no bicubic
interpolation and no (g, η) corner sum: each node's value and its step to
the next node are read together, packed as the real and imaginary parts of
one complex number (one 8-byte read in float32 where two reads of 4 bytes
cost twice as much: XLA's CPU gathers are one scalar load per element), and
η's cell is found with one multiply on the (even) η grid, no search. Where
every sample shares one η (an isotropic medium, or Δn = 0),
:func:`radial_at_eta` samples the profile at that η directly (one row, the
same log-linear weights), and a pair costs one read
(:func:`radial_eta_kernel`).

The tables end with a division by a traced 1 (:func:`_materialised`): XLA
does not fuse an expensive producer into a gather that reuses its elements,
so the table is computed once, not per pair (without it, where a pair loop
ran as one step, XLA fused the bicubic table construction into the pair
gathers and recomputed it for every pair).

Range: $r_{end} = \min(D/\sigma_{tr},\ \tilde\rho_{hi}/\sigma_{t,\max})$ with
D = :data:`DECAY_EFOLDS` diffusion decay lengths (σtr = √(3σa σt′), Jensen
et al. 2001) and ρ̃_hi the tables' last radius node; beyond r_end the table
gives 0 (the profile there is below e^{−D} of its peak scale). The
interpolation error against :func:`birefjax.scatter.tables.tabulated_profile` is
measured in ``papers/profile-tables.md`` and tested
(``tests/scatter/tables/test_radial.py``).
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._numerics import promote_floats
from .grid import cell, check_request, load_grid
from .interp import interp_grid, log_profile

N_NODES = 4096  # u = √r nodes per η node
DECAY_EFOLDS = 40.0  # r_end in diffusion decay lengths 1/σtr


class RadialTable(eqx.Module):
    r"""log R of one material on u = √r nodes, per η cell, in pair-loop form
    (flat complex arrays, cell c occupying entries c·n … c·n + n − 1, real
    and imaginary part read together): ``a_da`` = A_c(u_k) + i ΔA with
    ΔA = A_c(u_{k+1}) − A_c(u_k); ``d_dd`` = d + i Δd with
    d = A_{c+1}(u_k) − A_c(u_k), Δd = d(u_{k+1}) − d(u_k); ``inv_h`` = 1/Δu
    (mm^−½); ``eta_nodes`` the table grid's η nodes (static)."""

    a_da: jnp.ndarray
    d_dd: jnp.ndarray
    inv_h: jnp.ndarray
    eta_nodes: tuple = eqx.field(static=True)
    n: int = eqx.field(static=True)


class RadialAtEta(eqx.Module):
    r"""log R of one material at one η on the u = √r nodes:
    ``a_da`` = A(u_k; η) + i (A(u_{k+1}; η) − A(u_k; η)); ``inv_h`` = 1/Δu (mm^−½)."""

    a_da: jnp.ndarray
    inv_h: jnp.ndarray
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


def _log_rows(sigma_a, sigma_s_prime, g, etas, part, folder, n):
    """A(u_k; η) for each η of ``etas`` (a function of the grid's η nodes):
    ``(rows (len, n), inv_h, grid)``."""
    grid = load_grid(folder)
    check_request(part, g, grid.eta_values[0], folder)
    sigma_a, sigma_s_prime, g = promote_floats(sigma_a, sigma_s_prime, g)
    dtype = sigma_a.dtype
    G = interp_grid(folder, jnp.dtype(dtype).name, part)
    r_end = _r_end(G, sigma_a, sigma_s_prime, g)
    u = jnp.sqrt(r_end) * jnp.linspace(0.0, 1.0, n, dtype=dtype)
    # A_e(u_k); the parts of part="total" add after the (g, η) interpolation
    one = lambda e: jax.scipy.special.logsumexp(log_profile(G, grid, u * u, sigma_a, sigma_s_prime, e, g), axis=0)
    inv_h = (n - 1) / jnp.sqrt(r_end)
    return _materialised(jax.vmap(one)(etas(grid, dtype)), inv_h), inv_h, grid


def _materialised(x, like):
    """x / 1 with a 1 that XLA cannot fold (from the traced ``like`` > 0):
    an expensive last op, so XLA keeps x a buffer instead of fusing its
    construction into every gather that reads it (module docstring)."""
    one = jnp.maximum(jnp.minimum(like, 0), 1).astype(x.dtype)
    return x / one


def _pack(x, like):
    """Each node's value + i (its step to the next node), along the last axis."""
    step = jnp.concatenate([x[..., 1:], x[..., -1:]], axis=-1) - x
    return _materialised(jax.lax.complex(x, step), like)


def radial_table(sigma_a, sigma_s_prime, *, g=0.0, part="multiple", folder=None, n=N_NODES) -> RadialTable:
    """The :class:`RadialTable` of scalar (σa, σs′, g) (traced values allowed:
    built inside the caller's trace, differentiable in them). ``part`` as in
    :func:`birefjax.scatter.tables.tabulated_profile`; g must lie on the table grid
    (checked when concrete)."""
    grid_eta = tuple(float(v) for v in load_grid(folder).eta_values)
    nodes = lattice_eta(grid_eta)
    A, inv_h, grid = _log_rows(sigma_a, sigma_s_prime, g, lambda gr, dt: jnp.asarray(grid_eta, dt), part, folder, n)
    if nodes != grid_eta:  # lattice rows between grid nodes: the grid's own log-linear weights (exact for a part)
        A = _materialised(jnp.asarray(_lattice_weights(grid_eta, nodes), A.dtype) @ A, inv_h)
    return RadialTable(a_da=_pack(A[:-1], inv_h).ravel(), d_dd=_pack(A[1:] - A[:-1], inv_h).ravel(), inv_h=inv_h,
                       eta_nodes=nodes, n=n)


@functools.cache
def _lattice_weights(grid_eta: tuple, lattice: tuple) -> np.ndarray:
    """(len(lattice), len(grid_eta)) linear-interpolation weights of each
    lattice η between its two grid nodes (one 1 on a node)."""
    v = np.asarray(grid_eta, np.float64)
    W = np.zeros((len(lattice), v.size))
    for k, e in enumerate(lattice):
        i = int(np.clip(np.searchsorted(v, e + 1e-12, side="right") - 1, 0, v.size - 2))
        t = float(np.clip((e - v[i]) / (v[i + 1] - v[i]), 0.0, 1.0))
        W[k, i] += 1 - t
        W[k, i + 1] += t
    return W


@functools.cache
def lattice_eta(eta_nodes: tuple) -> tuple:
    """The η rows of a :class:`RadialTable`: the grid's η nodes, or, when they
    all lie on an even lattice of their smallest spacing (the shipped grid:
    1.0, 1.025, 1.05, 1.1, 1.2, …, 1.8 on steps of 0.025), every lattice
    point. The rows are evaluated at the grid nodes only and blended
    log-linearly to the lattice points between them (the grid's own weights
    in η), so the table is the same function as one on the grid nodes and
    η's cell is one multiply per pair instead of a search."""
    v = np.asarray(eta_nodes, np.float64)
    if v.size < 3:
        return tuple(eta_nodes)
    h = float(np.min(np.diff(v)))
    if h <= 0:
        return tuple(eta_nodes)
    steps = (v - v[0]) / h
    if not np.allclose(steps, np.round(steps), rtol=0, atol=1e-6) or steps[-1] > 64:
        return tuple(eta_nodes)
    return tuple(float(x) for x in v[0] + h * np.arange(int(round(steps[-1])) + 1))


def radial_at_eta(sigma_a, sigma_s_prime, eta, *, g=0.0, part="multiple", folder=None, n=N_NODES) -> RadialAtEta:
    """The :class:`RadialAtEta` of scalar (σa, σs′, g) at one scalar η
    (clamped to the table grid; traced values allowed), sampled directly
    from the grid at η (the tables' log-linear η weights, as
    :class:`RadialTable` blends them, one row instead of all of them): what a pair
    loop reads when every sample shares η."""
    def at(grid, dt):
        e = jnp.clip(jnp.asarray(eta, dt), grid.eta_values[0], grid.eta_values[-1])
        return e.reshape(1)

    A, inv_h, _ = _log_rows(sigma_a, sigma_s_prime, g, at, part, folder, n)
    return RadialAtEta(a_da=_pack(A[0], inv_h), inv_h=inv_h, n=n)


@functools.cache
def uniform_eta(eta_nodes: tuple):
    """(η_0, 1/Δη) when the η nodes are evenly spaced (the shipped grid), else None."""
    v = np.asarray(eta_nodes, np.float64)
    step = np.diff(v)
    if v.size < 2 or not np.allclose(step, step[0], rtol=1e-9, atol=0):
        return None
    return float(v[0]), float((v.size - 1) / (v[-1] - v[0]))


def _eta_cell(table: RadialTable, eta):
    """(cell index, t in the cell) of η on the table's η nodes, clamped to
    the grid: one multiply on an even grid (no search), else
    :func:`birefjax.scatter.tables.grid.cell`."""
    eta = jnp.asarray(eta)
    uni = uniform_eta(table.eta_nodes)
    if uni is None:
        return cell(np.asarray(table.eta_nodes), eta)
    e0, inv = uni
    n_cells = len(table.eta_nodes) - 1
    x = jnp.clip((eta - e0) * inv, 0, n_cells)
    c = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, n_cells - 1)  # clipped again as an integer: NaN gives cell 0
    return c, x - c.astype(x.dtype)


def radial_sample_args(table: RadialTable, eta):
    """Per-sample arguments (flat offset of η's cell, t in the cell) for
    :func:`radial_pair_kernel`; η clamped to the grid (check it first)."""
    ie, te = _eta_cell(table, eta)
    return ie * table.n, te


def _node(n, q):
    """Node below the scaled coordinate q = u/Δu ≥ 0, its fraction f, and
    whether q lies inside the table (q < n − 1)."""
    inside = q < n - 1
    q = jnp.minimum(q, n - 1.0)
    i = jnp.clip(q.astype(jnp.int32), 0, n - 2)  # clipped as an integer: a NaN q reads node 0
    return i, q - i.astype(q.dtype), inside


def _read(x, k, f):
    """value + f·step of the packed ``x`` at node k, kept in range by the
    callers (clipped once, as integers, by :func:`_node` and
    :func:`_eta_cell`): no clamp per read."""
    v = x.at[k].get(mode="promise_in_bounds")
    return jnp.real(v) + f * jnp.imag(v)


def _pair_value(table: RadialTable, q, offset, t):
    i, f, inside = _node(table.n, q)
    k = i + offset
    L = _read(table.a_da, k, f) + t * _read(table.d_dd, k, f)
    return jnp.where(inside, jnp.exp(L), jnp.zeros_like(L))


def radial_pair_kernel(table: RadialTable, r2, offset, t):
    r"""R(r) (mm⁻²) at squared distances ``r2`` (mm²) for samples with
    :func:`radial_sample_args` ``offset``, ``t`` (broadcasting):
    exp(A + f ΔA + t (d + f Δd)) at the node below u = √r, f its fraction;
    0 beyond r_end. Finite, with finite gradients, for r2 ≥ 0."""
    return _pair_value(table, jnp.sqrt(jnp.sqrt(r2)) * table.inv_h, offset, t)


def radial_eta_kernel(prof: RadialAtEta, r):
    r"""R(r) (mm⁻²) at distances ``r`` ≥ 0 (mm) from :func:`radial_at_eta`:
    exp(A + f ΔA) at the node below u = √r; 0 beyond r_end (one read, one
    exp). Finite for r ≥ 0."""
    i, f, inside = _node(prof.n, jnp.sqrt(r) * prof.inv_h)
    L = _read(prof.a_da, i, f)
    return jnp.where(inside, jnp.exp(L), jnp.zeros_like(L))


def tabulated_radial(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="multiple", folder=None, n=N_NODES):
    """:func:`birefjax.scatter.tables.tabulated_profile` through the 1-D table
    (same arguments; scalar material, ``r`` and ``eta`` broadcasting): for
    checks of the table and for callers that evaluate one material at many
    radii."""
    tab = radial_table(sigma_a, sigma_s_prime, g=g, part=part, folder=folder, n=n)
    off, t = radial_sample_args(tab, eta)
    r = jnp.asarray(r, tab.inv_h.dtype)
    return radial_pair_kernel(tab, r * r, off, t)


def mc_table_pair_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """Registry hook of ``"mc_table"``: (kernel(r2, *args), per-sample args)
    for the renderer's pair loop (multiple part). A scalar ``eta`` (every
    sample shares it) gives the one-read form at that η and no per-sample args."""
    if jnp.ndim(eta) == 0:
        prof = radial_at_eta(sigma_a, sigma_s_prime, eta, g=g, part="multiple", folder=folder)
        return (lambda r2: radial_eta_kernel(prof, jnp.sqrt(r2))), ()
    tab = radial_table(sigma_a, sigma_s_prime, g=g, part="multiple", folder=folder)
    off, t = radial_sample_args(tab, eta)
    return (lambda r2, o, tt: radial_pair_kernel(tab, r2, o, tt)), (off, t)


def mc_table_radial_kernel(sigma_a, sigma_s_prime, *, g=0.0, eta=None, folder=None):
    """Registry hook of ``"mc_table"`` for the tree gather (multiple part),
    the 1-D table built once for the material: ``kernel(r, eta)`` with η's
    cell found per pair (η aggregated per cluster stays a smooth argument);
    with a scalar ``eta`` (every sample shares it) ``kernel(r)`` at that η
    (:func:`radial_at_eta`)."""
    if eta is not None:
        prof = radial_at_eta(sigma_a, sigma_s_prime, eta, g=g, part="multiple", folder=folder)
        return lambda r: radial_eta_kernel(prof, jnp.asarray(r, prof.inv_h.dtype))
    tab = radial_table(sigma_a, sigma_s_prime, g=g, part="multiple", folder=folder)

    def kernel(r, eta):
        off, t = radial_sample_args(tab, eta)
        return _pair_value(tab, jnp.sqrt(jnp.asarray(r, tab.inv_h.dtype)) * tab.inv_h, off, t)

    return kernel


__all__ = ["DECAY_EFOLDS", "N_NODES", "RadialAtEta", "RadialTable", "lattice_eta", "mc_table_pair_kernel",
           "mc_table_radial_kernel", "radial_at_eta", "radial_eta_kernel", "radial_pair_kernel", "radial_sample_args",
           "radial_table", "tabulated_radial", "uniform_eta"]
