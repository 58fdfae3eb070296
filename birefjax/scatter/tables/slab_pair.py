r"""Finite-thickness profiles from the slab tables: front R(r) and back T(r) of a slab of thickness d.

The scaling law of the half-space tables holds for a slab too, with the
thickness scaled alike: a slab of thickness d at (σa, σs) is the unit slab
(σt = 1) of optical thickness d̃ = σt·d, so

$$R(r) = \sigma_t^2\,\tilde R(\sigma_t r;\,a,\,\tilde d), \qquad
T(r) = \sigma_t^2\,\tilde T(\sigma_t r;\,a,\,\tilde d), \qquad
\tilde X(\tilde\rho; a, \tilde d) = \sum_k H_X(\tilde\rho, k; \tilde d)\,a^k,$$

with H_R, H_T the lit-face and far-face exit densities of one baseline run
(σa = 0) per thickness node (:class:`~birefjax.scatter.tables.format.SlabTable`;
Kienle & Patterson, Phys. Med. Biol. 41, 2221 (1996), for the rescaling; the
far face adds nothing to it but the second tally). Evaluation:

- per node: the a^k bin sums and the ρ̃ interpolation of
  :mod:`birefjax.scatter.tables.bins` (sparse radius bins pooled), **all k
  columns from the tables** (k = 1 included; the half-space evaluator's exact
  single part has no slab twin yet);
- between thickness nodes: cubic Hermite in (ln d̃, log X̃) with the node
  slopes by (non-uniform) central differences; below the first node log X̃
  continues linearly in ln d̃ (both vanish like d̃ as d̃ → 0);
- beyond the last node d̃_N the semi-infinite table (the half-space
  :class:`~birefjax.scatter.tables.format.ProfileTable` of the same (g, η),
  evaluated the same way) is the node at 1/d̃ = 0, joined linearly in 1/d̃:
  $R = R_\infty + (R_N - R_\infty)\,\tilde d_N/\tilde d$, $T = T_N\,\tilde d_N/\tilde d$
  (T ∝ 1/d̃ is the conservative diffusion limit; with absorption T_N is
  already negligible there);
- between (g, η) grid tables: log-bilinear per face over the 4 corners, each
  at the same (σa, σs′) with its own g (σs = σs′/(1 − g_corner)), as
  the half-space tables.

Ballistic light (k = 0: no interaction; on the axis, a delta in r) is in
neither R nor T: :func:`slab_ballistic` gives its totals. Measured errors and
the shipped grid: ``papers/slab-tables.md``.
"""

import functools
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._numerics import promote_floats
from ...errors import InputError
from .bins import (
    MIN_BIN_COUNT,
    bin_arrays,
    ln_albedo,
    log_bin_probability,
    log_profile_at,
    log_profile_nodes,
    log_profile_rows,
    take_tables,
)
from .format import SlabTable, table_filename
from .grid import bilinear_corners, cell, cell_np, is_concrete, load_grid

BUILD_COMMAND = ("birefjax run configs/slab_tables.toml --set 'tables.g_values=[{g}]' --set 'tables.eta_values=[{eta}]' "
                 "(then copy runs/slab_tables/{name} into birefjax/data/slab_tables/)")


def slab_table_dir() -> Path:
    """Folder of the shipped slab tables (package data)."""
    return Path(str(resources.files("birefjax") / "data" / "slab_tables"))


class SlabGrid(eqx.Module):
    """The slab tables of a folder on their (g, η) grid (``present[i, j]``);
    every table has the same ``thickness`` nodes and bins."""

    g_values: np.ndarray
    eta_values: np.ndarray
    thickness: np.ndarray
    present: np.ndarray
    tables: tuple  # flat (g-major); a missing slot holds the nearest present table of its g row
    folder: str = eqx.field(static=True)
    half_folder: str | None = eqx.field(static=True)


@functools.lru_cache(maxsize=4)
def load_slab_grid(folder=None, half_folder=None) -> SlabGrid:
    """Load every ``g*_eta*.npz`` slab table of ``folder`` (default: the
    shipped package data); ``half_folder`` (default: the shipped half-space
    tables) supplies the semi-infinite limit of each (g, η)."""
    folder = Path(folder) if folder is not None else slab_table_dir()
    files = sorted(folder.glob("g*_eta*.npz")) if folder.is_dir() else []
    if not files:
        raise InputError("no slab tables (g*_eta*.npz) found", path=folder)
    tabs = [SlabTable.load(f) for f in files]
    for f, t in zip(files, tabs, strict=True):
        if f.name != table_filename(t.g, t.eta):
            raise InputError(f"holds the slab table for g = {t.g}, eta = {t.eta} (name mismatch)", path=f)
        if t.thickness.shape != tabs[0].thickness.shape:
            raise InputError(f"has {t.thickness.size} thickness nodes, {files[0].name} {tabs[0].thickness.size}", path=f)
        r0, r = tabs[0].reflect[0], t.reflect[0]
        if r.rho_edges.shape != r0.rho_edges.shape or np.any(r.rho_edges != r0.rho_edges) \
                or r.k_edges.shape != r0.k_edges.shape or np.any(r.k_edges != r0.k_edges):
            raise InputError(f"bins differ from {files[0].name}", path=f)
    gs = np.array(sorted({t.g for t in tabs}))
    es = np.array(sorted({t.eta for t in tabs}))
    present = np.zeros((gs.size, es.size), bool)
    slots = {}
    for t in tabs:
        i, j = int(np.searchsorted(gs, t.g)), int(np.searchsorted(es, t.eta))
        present[i, j] = True
        slots[i, j] = t
    ordered = []
    for i in range(gs.size):
        for j in range(es.size):
            if (i, j) not in slots:  # nearest present table (of the g row if any): only traced requests read it
                cand = sorted(slots, key=lambda ij: (ij[0] != i, abs(ij[0] - i), abs(es[ij[1]] - es[j])))
                ordered.append(slots[cand[0]])
            else:
                ordered.append(slots[i, j])
    nodes = np.stack([np.asarray(t.thickness, np.float64) for t in ordered])
    return SlabGrid(g_values=gs, eta_values=es, thickness=nodes, present=present,
                    tables=tuple(ordered), folder=str(folder), half_folder=None if half_folder is None else str(half_folder))


def _half_table(grid: SlabGrid, t: SlabTable):
    half = load_grid(grid.half_folder)
    i = np.flatnonzero(np.abs(half.g_values - t.g) < 1e-9)
    j = np.flatnonzero(np.abs(half.eta_values - t.eta) < 1e-9)
    if not (i.size and j.size and half.present[i[0], j[0]]):
        raise InputError(f"no half-space profile table for g = {t.g}, eta = {t.eta} (the slab tables' thick limit)",
                         path=Path(half.folder) / table_filename(t.g, t.eta))
    return half.tables[int(i[0]) * half.eta_values.size + int(j[0])]


@functools.lru_cache(maxsize=64)
def slab_arrays(folder, half_folder, dtype_name, slots=None, part="total"):
    """The grid and the stacked evaluation arrays (pooled radius bins, the k
    columns of ``part``: ``"total"`` k ≥ 1, ``"multiple"`` k ≥ 2) of its
    (g, η) ``slots`` (flat g-major indices; None: all), in that order: per
    slot 2N + 1 tables — R̃ at the N nodes, T̃ at the N nodes, the
    half-space R̃."""
    grid = load_slab_grid(folder, half_folder)
    tables = []
    for k in range(len(grid.tables)) if slots is None else slots:
        t = grid.tables[k]
        tables += [*t.reflect, *t.transmit, _half_table(grid, t)]
    return grid, bin_arrays(tables, jnp.dtype(dtype_name), part, MIN_BIN_COUNT)


# ---------------------------------------------------------------- range checks
def check_slab_range(g, eta, *, folder=None):
    """Raise a one-line :class:`InputError` unless every concrete (g, η) lies
    inside the slab grid with its corner tables built (the message names the
    missing (g, η) and the command that builds it)."""
    grid = load_slab_grid(folder)
    g_np, e_np = np.asarray(g, np.float64), np.asarray(eta, np.float64)
    for name, vals, gv in (("g", g_np.ravel(), grid.g_values), ("eta", e_np.ravel(), grid.eta_values)):
        bad = vals[(vals < gv[0] - 1e-6) | (vals > gv[-1] + 1e-6) | ~np.isfinite(vals)]
        if bad.size:
            raise InputError(f"{float(bad[0])} is outside the slab table grid [{gv[0]}, {gv[-1]}] (no extrapolation)",
                             key=name)
    for gq, eq in sorted({(float(a), float(b)) for a, b in np.broadcast(g_np, e_np)}):
        for i, wi in cell_np(grid.g_values, gq):
            for j, wj in cell_np(grid.eta_values, eq):
                if wi > 1e-6 and wj > 1e-6 and not grid.present[i, j]:
                    gm, em = grid.g_values[i], grid.eta_values[j]
                    raise InputError(
                        f"slab table for g = {gm}, eta = {em} is not built (needed for g = {gq}, eta = {eq}); build it: "
                        + BUILD_COMMAND.format(g=gm, eta=em, name=table_filename(gm, em)))


def _check(g, eta, thickness, folder):
    if is_concrete(g) or is_concrete(eta):
        grid = load_slab_grid(folder)
        check_slab_range(g if is_concrete(g) else grid.g_values[0], eta if is_concrete(eta) else grid.eta_values[0],
                         folder=folder)
    if is_concrete(thickness) and np.any(~(np.asarray(thickness, np.float64) > 0)):
        raise InputError("thickness must be > 0 (mm)", key="thickness")


# ---------------------------------------------------------------- the thickness axis
def _hermite_in_log_d(u_nodes, L, u):
    """log X̃ at u = ln d̃ from its values ``L`` (…, N) at ``u_nodes`` (N,):
    cubic Hermite with non-uniform central-difference slopes, linear in u
    below the first node; u is clamped to the last node (the caller joins
    the thick limit beyond). Returns (value, slope at the last node)."""
    n = u_nodes.shape[0]
    if n == 1:
        return L[..., 0], jnp.zeros_like(L[..., 0])
    x = jnp.asarray(u_nodes, L.dtype)
    dx = x[1:] - x[:-1]
    d = (L[..., 1:] - L[..., :-1]) / dx
    if n > 2:
        w = x[2:] - x[:-2]
        mid = (d[..., 1:] * dx[:-1] + d[..., :-1] * dx[1:]) / w
        # ends: the slope of the parabola through the end's three nodes
        first = ((2 * dx[0] + dx[1]) * d[..., 0] - dx[0] * d[..., 1]) / (dx[0] + dx[1])
        last = ((2 * dx[-1] + dx[-2]) * d[..., -1] - dx[-1] * d[..., -2]) / (dx[-1] + dx[-2])
        m = jnp.concatenate([first[..., None], mid, last[..., None]], axis=-1)
    else:
        m = jnp.concatenate([d, d], axis=-1)
    uc = jnp.clip(u, x[0], x[-1])
    i = jnp.clip(jnp.searchsorted(x, uc, side="right") - 1, 0, n - 2)
    h = dx[i]
    t = (uc - x[i]) / h
    L0, L1 = L[..., i], L[..., i + 1]
    m0, m1 = m[..., i] * h, m[..., i + 1] * h
    t2, t3 = t * t, t * t * t
    val = (2 * t3 - 3 * t2 + 1) * L0 + (t3 - 2 * t2 + t) * m0 + (3 * t2 - 2 * t3) * L1 + (t3 - t2) * m1
    return val + m[..., 0] * jnp.minimum(u - x[0], 0), m[..., -1]


def thickness_coordinate(xp, d):
    """The coordinate the node values are interpolated in: ln d̃ (chosen by
    measurement, ``papers/slab-tables.md``)."""
    return xp.log(d)


def _join_thick(nodes, L_R, L_T, L_inf, d):
    """(log R̃, log T̃) at optical thickness d̃ from the node logs (…, N) and
    the half-space log R̃ (…): Hermite in ln d̃ up to the last node d̃_N;
    beyond, T̃ = T̃_N (d̃_N/d̃) e^{−κ(d̃ − d̃_N)} with κ ≥ 0 from T̃'s log-log
    slope s at d̃_N (κ = −(s + 1)/d̃_N: T ∝ 1/d̃ without absorption, the
    diffusion limit, exponential with it; continuous slope where s ≤ −1), and
    R̃ = R̃_∞ + (R̃_N − R̃_∞)·T̃/T̃_N (the half-space table's R̃_∞ the limit)."""
    u_nodes = thickness_coordinate(jnp, jnp.asarray(nodes, d.dtype))
    u = thickness_coordinate(jnp, d)
    lr, _ = _hermite_in_log_d(u_nodes, L_R, u)
    lt, s_t = _hermite_in_log_d(u_nodes, L_T, u)
    d_last = jnp.asarray(nodes, d.dtype)[-1]
    beyond = d > d_last
    db = jnp.where(beyond, d, d_last)
    kappa = jnp.maximum(-(s_t + 1) / d_last, 0)
    log_f = -jnp.log(db / d_last) - kappa * (db - d_last)  # 0 up to the last node
    r_inf = jnp.exp(L_inf)
    R_far = r_inf + (jnp.exp(lr) - r_inf) * jnp.exp(log_f)
    lr = jnp.where(beyond, jnp.log(jnp.maximum(R_far, jnp.finfo(d.dtype).tiny)), lr)
    return lr, lt + log_f


def _corner_slots(grid, g, eta):
    """[(slot, its g, weight)] of the 4 corners, bilinear in (g, η) (traced)."""
    ig, tg = cell(grid.g_values, g)
    ie, te = cell(grid.eta_values, eta)
    ng, ne = grid.g_values.size, grid.eta_values.size
    gv = jnp.asarray(grid.g_values, g.dtype)
    th = jnp.asarray(grid.thickness, g.dtype)
    return [(gi * ne + ei, gv[gi], w, th[gi * ne + ei]) for (gi, ei), w in bilinear_corners(ig, tg, ng, ie, te, ne)]


def _static_slots(grid, g, eta):
    """The corners of concrete scalar g, η without those of zero weight:
    [(slot, g, weight)] as Python values; None when traced or not scalar."""
    if not (is_concrete(g) and is_concrete(eta)) or np.size(g) != 1 or np.size(eta) != 1:
        return None
    ne = grid.eta_values.size
    return [(gi * ne + ei, float(grid.g_values[gi]), wg * we)
            for gi, wg in cell_np(grid.g_values, float(np.asarray(g)))
            for ei, we in cell_np(grid.eta_values, float(np.asarray(eta))) if wg * we > 0]


def _pair_one(grid, A, corners, r, sigma_a, sigma_s_prime, eta, thickness, g, totals=False, A_front=None):
    """Scalar material, r any shape → (R, T) mm⁻² (``totals``: the plane
    integrals, unitless, r unused); ``corners``: the static corner list with
    slots local to ``A`` (None: all 4 corners, traced, ``A`` the whole grid);
    ``A_front``: the arrays of R̃ and the half-space R̃ when they differ
    from ``A`` (another part: the front face's multiple part)."""
    n = grid.thickness.shape[-1]
    per = 2 * n + 1
    outs_R, outs_T = [], []
    ws = []
    for slot, gc, w, d_nodes in _corner_slots(grid, g, eta) if corners is None else corners:
        sigma_s = sigma_s_prime / (1 - gc)
        st = sigma_a + sigma_s
        ln_a = ln_albedo(sigma_a, sigma_s)

        def logs(arrays, slot=slot, st=st, ln_a=ln_a):
            sub = take_tables(arrays, slot * per + jnp.arange(per, dtype=jnp.int32))
            if totals:
                L = jax.nn.logsumexp(log_bin_probability(sub, ln_a), axis=-1)  # (2N + 1,)
                return L[:n], L[n:2 * n], L[2 * n]
            node_logs, slopes = log_profile_nodes(sub, ln_a)  # (2N + 1, m)
            rho = st * jnp.reshape(r, (-1, 1))  # (p, 1)
            L = log_profile_at(sub.log_node, node_logs, slopes, rho)  # (p, 2N + 1)
            return L[:, :n], L[:, n:2 * n], L[:, 2 * n]

        Lr, Lt, Li = logs(A)
        if A_front is not None:
            Lr, _, Li = logs(A_front)
        extra = 0.0 if totals else 2 * jnp.log(st)
        lr, lt = _join_thick(d_nodes, Lr, Lt, Li, st * thickness)
        outs_R.append(lr + extra)
        outs_T.append(lt + extra)
        ws.append(w)
    R = jnp.exp(sum(w * x for w, x in zip(ws, outs_R, strict=True)))
    T = jnp.exp(sum(w * x for w, x in zip(ws, outs_T, strict=True)))
    return (R, T) if totals else (R.reshape(jnp.shape(r)), T.reshape(jnp.shape(r)))


@functools.lru_cache(maxsize=64)
def _compiled(folder, half_folder, dtype_name, slots, corners, totals, batched):
    """The jitted evaluation of one grid, corner set (``corners``: hashable,
    slots local to the arrays; None = all 4 traced corners) and result kind;
    the table arrays (and the front face's, or None) are its first arguments
    (not constants of the program)."""
    grid, _ = slab_arrays(folder, half_folder, dtype_name, slots)
    cs = None if corners is None else [(k, gc, w, np.asarray(nodes)) for k, gc, w, nodes in corners]
    one = lambda A, Af, rr, sa, sp, e, d, gg: _pair_one(grid, A, cs, rr, sa, sp, e, d, gg, totals, Af)
    return jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, 0, 0, 0, 0)) if batched else one)


def _evaluate(r, sigma_a, sigma_s_prime, eta, thickness, g, folder, half_folder, totals, front_part="total"):
    _check(g, eta, thickness, folder)
    r, sigma_a, sigma_s_prime, eta, thickness, g = promote_floats(r, sigma_a, sigma_s_prime, eta, thickness, g)
    dname = jnp.dtype(r.dtype).name
    grid = load_slab_grid(folder, half_folder)
    static = _static_slots(grid, g, eta)
    if static is None:
        slots = corners = None
    else:  # only the corner tables that weigh, in local slots
        slots = tuple(s for s, _, _ in static)
        corners = tuple((k, gc, w, tuple(float(x) for x in grid.thickness[slot]))
                        for k, (slot, gc, w) in enumerate(static))
    _, A = slab_arrays(folder, half_folder, dname, slots)
    Af = None if front_part == "total" else slab_arrays(folder, half_folder, dname, slots, front_part)[1]
    pshape = jnp.broadcast_shapes(sigma_a.shape, sigma_s_prime.shape, eta.shape, thickness.shape, g.shape)
    if pshape == ():
        return _compiled(folder, half_folder, dname, slots, corners, totals, False)(
            A, Af, r, sigma_a, sigma_s_prime, eta, thickness, g)
    shape = pshape if totals else jnp.broadcast_shapes(r.shape, pshape)
    args = [jnp.broadcast_to(x, shape).ravel() for x in (r if not totals else jnp.zeros(shape, r.dtype),
                                                           sigma_a, sigma_s_prime, eta, thickness, g)]
    R, T = _compiled(folder, half_folder, dname, slots, corners, totals, True)(A, Af, *args)
    return R.reshape(shape), T.reshape(shape)


def slab_table_pair(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0):
    r"""Front reflectance R(r) and back transmittance T(r) of a slab of
    ``thickness`` mm under a normal pencil beam, from the slab Monte Carlo
    tables: mm⁻², exitance density per unit power **entering** the slab,
    after the exit Fresnel (the convention of
    :func:`birefjax.scatter.tabulated_profile`), T at the lateral offset r
    on the far face from the beam's axis.

    $X(r) = \sigma_t^2\,\tilde X(\sigma_t r;\,a,\,\sigma_t d)$ (module text),
    σt = σa + σs′/(1 − g). All interaction counts k ≥ 1 (single scattering
    from the tables' k = 1 column); the ballistic k = 0 light is not in T
    (:func:`slab_ballistic`).

    **Arguments:** ``r`` mm (≥ 0, any shape, broadcast against the
    parameters); ``sigma_a``, ``sigma_s_prime`` mm⁻¹; ``eta`` relative index
    n_medium/n_outside (both faces); ``thickness`` mm (> 0; σt·d beyond the
    last node joins the semi-infinite table, T → 0); ``g`` HG mean cosine.
    g and η inside the shipped slab grid with their corner tables built
    (concrete values are checked: :func:`check_slab_range`; traced values
    are clamped to the grid). Differentiable in σa, σs′ and thickness;
    jit/vmap-safe, dtype-generic.

    **Returns:** ``(R, T)``, each of the broadcast shape.
    """
    return _evaluate(r, sigma_a, sigma_s_prime, eta, thickness, g, None, None, totals=False)


def mc_slab_pair(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0):
    r"""The slab pair ``"mc_table"`` of the walls' registry
    (:func:`birefjax.scatter.slab_profile`): :func:`slab_table_pair` with
    the front face's **multiple** part only (k ≥ 2; the renderer's own
    single-scattering term gives k = 1 there, as the half-space
    ``"mc_table"`` profile) and the back face's every k ≥ 1 (the renderer
    has no single term through a wall). Same arguments and checks."""
    return _evaluate(r, sigma_a, sigma_s_prime, eta, thickness, g, None, None, totals=False, front_part="multiple")


def slab_table_pair_part(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0, front_part="single"):
    """:func:`slab_table_pair` with the front face's ``front_part``:
    ``"single"`` (the tables' k = 1 column alone), ``"multiple"`` (k ≥ 2,
    as :func:`mc_slab_pair`) or ``"total"``; the back face's T as there."""
    if front_part not in ("single", "multiple", "total"):
        raise ValueError(f"front_part must be 'single', 'multiple' or 'total', got {front_part!r}")
    return _evaluate(r, sigma_a, sigma_s_prime, eta, thickness, g, None, None, totals=False, front_part=front_part)


def slab_table_pair_at(r, sigma_a, sigma_s_prime, eta, thickness, *, g=0.0, folder=None, half_folder=None):
    """:func:`slab_table_pair` on the tables of ``folder`` (slab tables) and
    ``half_folder`` (their half-space limits); default: the shipped ones."""
    return _evaluate(r, sigma_a, sigma_s_prime, eta, thickness, g, folder, half_folder, totals=False)


def slab_table_totals(sigma_a, sigma_s_prime, eta, thickness, *, g=0.0, folder=None, half_folder=None):
    r"""Plane integrals (R_d, T_d) of :func:`slab_table_pair` (unitless, per
    entering power; k ≥ 1, every bin, the outer annulus to ∞ included),
    interpolated in thickness and (g, η) in the same way (log domain)."""
    return _evaluate(jnp.zeros(()), sigma_a, sigma_s_prime, eta, thickness, g, folder, half_folder, totals=True)


def slab_ballistic(sigma_a, sigma_s_prime, eta, thickness, *, g=0.0):
    r"""The unscattered (k = 0) light per entering power: (R₀, T₀) of a
    normal beam in a slab of optical thickness τ = σt·d between two faces of
    normal-incidence Fresnel reflectance F = ((η − 1)/(η + 1))²:
    $T_0 = (1 - F)e^{-\tau}/(1 - F^2 e^{-2\tau})$,
    $R_0 = F(1 - F)e^{-2\tau}/(1 - F^2 e^{-2\tau})$ (a geometric series of
    internal reflections). A delta on the axis, in neither table."""
    sigma_a, sigma_s_prime, eta, thickness, g = promote_floats(sigma_a, sigma_s_prime, eta, thickness, g)
    tau = (sigma_a + sigma_s_prime / (1 - g)) * thickness
    F = ((eta - 1) / (eta + 1)) ** 2
    e = jnp.exp(-tau)
    den = 1 - F * F * e * e
    return F * (1 - F) * e * e / den, (1 - F) * e / den


# ---------------------------------------------------------------- the wall gather's kernel
PAIR_R_NODES = 1024  # u = √r nodes of the per-material pair table
PAIR_D_NODES = 128  # ln d̃ nodes of the per-material pair table
PAIR_D_RANGE = (1.0 / 16.0, 1024.0)  # optical thickness σt·d of the first and last ln d̃ node
PAIR_DECAY_EFOLDS = 40.0  # r_end in diffusion decay lengths 1/σtr (as the half-space radial table)


def pair_rows(grid, A, A_front, r, dt, sigma_a, sigma_s_prime, eta, g, eta_node=None):
    """log (R, T) (2, n_d, n_r) of one scalar material at one scalar η on the
    radii ``r`` (mm) and the optical thicknesses ``dt`` (σt·d at the
    medium's own σt): the evaluator of :func:`slab_table_pair` (R̃ from
    ``A_front``, T̃ from ``A``), all 4 (g, η) corners traced, each corner at
    its own σt (its own g). ``eta_node``: η is the grid's node of this
    (traced) index, so its two g corners at that node are the only ones of
    nonzero weight (η weight exactly 1): only they are evaluated, the same
    values. Of each corner only the tables it uses are read: the front
    arrays' R̃ nodes and half-space R̃, the back arrays' T̃ nodes."""
    n = grid.thickness.shape[-1]
    per = 2 * n + 1
    st_own = sigma_a + sigma_s_prime / (1 - g)
    if eta_node is None:
        slots = _corner_slots(grid, g, eta)
    else:
        ig, tg = cell(grid.g_values, g)
        ne = grid.eta_values.size
        gv = jnp.asarray(grid.g_values, g.dtype)
        th = jnp.asarray(grid.thickness, g.dtype)
        ig1 = jnp.minimum(ig + 1, grid.g_values.size - 1)
        slots = [(gi * ne + eta_node, gv[gi], w, th[gi * ne + eta_node]) for gi, w in ((ig, 1 - tg), (ig1, tg))]
    front = np.concatenate([np.arange(n), [2 * n]])  # R̃ at the nodes, the half-space R̃
    back = np.arange(n, 2 * n)  # T̃ at the nodes
    out = 0
    for slot, gc, w, d_nodes in slots:
        st = sigma_a + sigma_s_prime / (1 - gc)
        ln_a = ln_albedo(sigma_a, sigma_s_prime / (1 - gc))

        def logs(arrays, cols, slot=slot, st=st, ln_a=ln_a):
            sub = take_tables(arrays, slot * per + jnp.asarray(cols, jnp.int32))
            node_logs, slopes = log_profile_nodes(sub, ln_a)
            return log_profile_rows(sub.log_node, node_logs, slopes, st * r)  # (n_r, len(cols))

        Lf, Lt = logs(A_front, front), logs(A, back)
        Lr, Li = Lf[:, :n], Lf[:, n]
        lr, lt = jax.vmap(_join_thick, in_axes=(None, None, None, None, 0))(d_nodes, Lr, Lt, Li, dt * (st / st_own))  # (n_d, n_r)
        out = out + w * (jnp.stack([lr, lt]) + 2 * jnp.log(st))
    return out


def slab_table_eta_rows(eta) -> int:
    """Host: the η rows :func:`slab_table_pair_kernel` needs for the concrete
    per-sample ``eta`` (the grid nodes its range spans, at least 2); pass it
    as ``eta_rows`` (a static count: the window's start is traced)."""
    grid = load_slab_grid(None, None)
    e = np.asarray(eta, np.float64)
    if e.size == 0:
        return 2
    lo = cell_np(grid.eta_values, float(e.min()))[0][0]
    hi = cell_np(grid.eta_values, float(e.max()))[0][0]
    return int(min(grid.eta_values.size, hi - lo + 2))


def slab_table_pair_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0, n_r=PAIR_R_NODES, n_d=PAIR_D_NODES, eta_rows=0):
    r"""The wall gather's :class:`~birefjax.scatter.PairKernel` of :func:`mc_slab_pair`
    for one material (``register_slab_profile("mc_table", ..., pair_kernel=...)``).

    Once per material (traced: differentiable in σa, σs′, g): log R and
    log T of :func:`mc_slab_pair` (front multiple part, back k ≥ 1) on ``n_r`` nodes uniform in u = √r over
    [0, √r_end] (r_end as :mod:`.radial`: 40 diffusion lengths, at most the
    outermost radius node of the slab grid at the medium's σt) times ``n_d`` nodes uniform in
    ln d̃ over :data:`PAIR_D_RANGE` (d̃ = σt d), at η itself when ``eta`` is
    a scalar, else at every η node of the slab grid (per-sample η: linear
    in η between its two nodes in the log, the evaluator's own η weights;
    ``eta_rows`` k > 0, static: only the k consecutive nodes from the one
    below min η, k rows of per-material work instead of every node;
    :func:`slab_table_eta_rows` gives the k the concrete η spans, and an η
    outside the window takes the window's edge row). Per-sample η enters the
    kernel's ``args`` as its row coordinate (cell index in the window plus
    the evaluator's weight, computed once per sample), so ``fn``'s last
    argument is that coordinate, not η.
    Per pair: bilinear in (u, ln d̃) of the pair's face (T across a wall, R
    on one side) in the log, one exp. Beyond r_end the kernel is 0; a
    thickness below the first ln d̃ node continues the first cell linearly
    (as the evaluator, both logs ~ ln d̃ there), beyond the last node R is
    the last node's (the semi-infinite limit, within the tables' noise at
    1024 mean free paths) and T is 0 (an infinite d, a ray that left the
    mesh, included). g and η as :func:`slab_table_pair` (concrete values
    checked against the grid; traced ones clamped: the config preflight
    refuses them, :func:`birefjax.scene.preflight.check_slab_media`).
    Interpolation error against :func:`mc_slab_pair`: ``papers/thin-walls.md``,
    tested in ``tests/render/test_thickness.py``.
    """
    from ..profile_base import PairKernel

    _check(g, eta, 1.0, None)
    sigma_a, sigma_s_prime, g = promote_floats(sigma_a, sigma_s_prime, g)
    dtype = sigma_a.dtype
    eta = jnp.asarray(eta, dtype)
    grid, A = slab_arrays(None, None, jnp.dtype(dtype).name, None)
    _, A_front = slab_arrays(None, None, jnp.dtype(dtype).name, None, "multiple")
    st = sigma_a + sigma_s_prime / (1 - g)
    s_tr = jnp.sqrt(3 * jnp.maximum(sigma_a, 0) * (sigma_a + sigma_s_prime))
    # the farthest radius node of any table (a thin slab's pooled bins end early; the evaluator continues
    # each table log-linearly beyond its own last node, so only the grid's outermost node bounds r_end)
    rho_hi = float(np.max(np.exp(np.asarray(A.log_node, np.float64)[..., -1])))
    r_end = jnp.minimum(rho_hi / st, PAIR_DECAY_EFOLDS / jnp.maximum(s_tr, jnp.finfo(dtype).tiny))
    u = jnp.sqrt(r_end) * jnp.linspace(0.0, 1.0, n_r, dtype=dtype)
    v0, v1 = (float(np.log(x)) for x in PAIR_D_RANGE)
    dt = jnp.exp(jnp.linspace(v0, v1, n_d, dtype=dtype))
    scalar = jnp.ndim(eta) == 0
    n_eta = grid.eta_values.size
    rows_k = n_eta if scalar or not eta_rows else int(min(max(2, int(eta_rows)), n_eta))
    i0 = jnp.zeros((), jnp.int32)
    if scalar:
        etas = eta.reshape(1)
    elif rows_k < n_eta:  # the window of rows_k nodes from the one below min η (start traced)
        i0 = jnp.clip(cell(grid.eta_values, jnp.min(eta))[0], 0, n_eta - rows_k)
        etas = jax.lax.dynamic_slice(jnp.asarray(grid.eta_values, dtype), (i0,), (rows_k,))
    else:
        etas = jnp.asarray(grid.eta_values, dtype)
    ge = jnp.clip(g, grid.g_values[0], grid.g_values[-1])
    if scalar:
        L = pair_rows(grid, A, A_front, u * u, dt, sigma_a, sigma_s_prime, etas[0], ge)[None]  # (1, 2, n_d, n_r)
    else:  # the rows at the grid's η nodes i0 … i0 + k − 1: two (g) corners each
        nodes = i0 + jnp.arange(rows_k, dtype=jnp.int32)
        L = jax.vmap(lambda e, j: pair_rows(grid, A, A_front, u * u, dt, sigma_a, sigma_s_prime, e, ge, eta_node=j))(etas, nodes)
    inv_hu = (n_r - 1) / jnp.sqrt(r_end)
    inv_hv = (n_d - 1) / (v1 - v0)
    one = jnp.maximum(jnp.minimum(inv_hu, 0), 1).astype(dtype)  # a traced 1: the table stays a buffer (.radial)
    flat = (L / one).ravel()

    def fn(r2, back, d, e):
        uq = jnp.sqrt(jnp.sqrt(jnp.maximum(r2, 0))) * inv_hu  # u = √r, r2 = r²
        iu = jnp.clip(jnp.floor(uq).astype(jnp.int32), 0, n_r - 2)
        tu = jnp.clip(uq - iu.astype(uq.dtype), 0, 1)
        dq = jnp.where(jnp.isfinite(d), d, 1.0) * st
        vq = (jnp.log(jnp.maximum(dq, jnp.finfo(dtype).tiny)) - v0) * inv_hv
        iv = jnp.clip(jnp.floor(vq).astype(jnp.int32), 0, n_d - 2)
        tv = jnp.minimum(vq - iv.astype(vq.dtype), 1)  # below the first node: the first cell continued
        face = back.astype(jnp.int32)
        if scalar:
            rows = [(jnp.zeros_like(iu), 1.0)]
        else:  # e: the sample's row coordinate (below), row ⌊e⌋ and the next, linear between
            e = jnp.asarray(e, dtype)
            ie = jnp.clip(jnp.floor(e).astype(jnp.int32), 0, rows_k - 2)
            te = e - ie.astype(dtype)
            rows = [(ie, 1 - te), (ie + 1, te)]
        val = 0
        for ke, we in rows:
            base = ((ke * 2 + face) * n_d + iv) * n_r + iu
            a = flat[base] * (1 - tu) + flat[base + 1] * tu
            b = flat[base + n_r] * (1 - tu) + flat[base + n_r + 1] * tu
            val = val + we * (a * (1 - tv) + b * tv)
        out = jnp.exp(val)
        gone = (uq > n_r - 1) | (back & ((vq > n_d - 1) | ~jnp.isfinite(d)))
        return jnp.where(gone, jnp.zeros_like(out), out)

    if scalar:
        return PairKernel(fn, (eta,), None, squared=True)
    # per-sample η as its row coordinate (once per sample, not per pair): the window's cell index plus
    # the evaluator's weight in it (an η outside the window: the edge cell, its own weight)
    ie, te = cell(grid.eta_values, eta)
    return PairKernel(fn, (jnp.clip(ie - i0, 0, rows_k - 2).astype(dtype) + te,), None, squared=True)


__all__ = ["BUILD_COMMAND", "PAIR_D_NODES", "PAIR_D_RANGE", "PAIR_R_NODES", "SlabGrid", "check_slab_range", "load_slab_grid",
           "mc_slab_pair", "slab_arrays", "slab_ballistic", "slab_table_dir", "slab_table_pair", "slab_table_pair_at", "slab_table_pair_kernel",
           "slab_table_eta_rows", "slab_table_totals"]
