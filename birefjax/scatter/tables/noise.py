r"""Relative standard error of the tabulated profile: the tables' own Monte Carlo noise.

A table value is a per-photon mean: in ρ̃ bin i the profile is
$\tilde R_i \propto S_1/N$ with $S_1 = \sum_{p \in i} a^{k_p}$ over the
baseline photons that exit there after $k_p$ interactions (scaled Monte
Carlo, Kienle & Patterson 1996). Its variance is that of a mean of N
independent per-photon scores $X_p = a^{k_p}\,[p \in i]$:

$$\left(\frac{\delta \tilde R_i}{\tilde R_i}\right)^2
= \frac{1}{N}\left(\frac{N S_2}{S_1^2} - 1\right),\qquad
S_2 = \sum_{p \in i} a^{2k_p},$$

(the binomial $(1-p)/(Np)$ when a = 1). $S_1$ and $S_2$ come from the stored
counts and k moments per (ρ̃, k) bin with the same cumulant expansion as the
evaluation, $\langle a^{jk}\rangle \approx a^{j k_{lo}}\exp(\min(j m \ln a +
\tfrac12 j^2 v \ln^2 a, 0))$, j = 1, 2. Between annulus nodes the log
variance is interpolated linearly in log ρ̃ (constant beyond the end nodes);
between grid tables R is log-bilinear, $\log R = \sum_c w_c \log R_c$, so
$\mathrm{rel}^2 = \sum_c w_c^2\,\mathrm{rel}_c^2$ (independent tables).
Capped at 1 (an empty annulus). Raw annuli: where the evaluator pools sparse
annuli (``papers/profile-tables.md``) this is an upper bound. Only the
multiple part (k ≥ 2) is noisy: the evaluators take single scattering from
its exact integral (:mod:`birefjax.scatter.tables.single_part`), so the noise of
``part="total"`` is the multiple part's absolute noise over the total and
``part="single"`` has none.

Used by the fit models ``"mc_table"``/``"mc_table_total"`` to add the
model's noise to the data's σ in quadrature (``birefjax.fit``).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..._numerics import promote_floats, safe_sqrt
from ...array_cache import cached_arrays, source_digest
from .bins import COLUMNS, annulus_log_nodes
from .cubic import windows
from .evaluate import tabulated_profile
from .grid import check_request, corner_tables, load_grid, tables_digest
from .interp import ln_a_of_v, v_cubic, v_nodes, v_of


@functools.lru_cache(maxsize=16)
def _noise_arrays(folder, dtype_name, part):
    """(grid, log c/N_k (T, n_ρ−1, n_k), k_lo, mean, var, log ρ̃ nodes,
    log N_k (T, n_k), supplement mask (T, n_k), N_b (T,), N_s (T,)) of the
    finite annuli of every grid table, for the k columns of ``part``: counts
    merged over the base run (N_b photons) and the few-interaction supplement
    (N_s photons, its columns N_k = N_b + N_s)."""
    grid = load_grid(folder)
    cols = COLUMNS[part]
    t0 = grid.tables[0]
    node = annulus_log_nodes(t0.rho_edges)
    dt = np.dtype(dtype_name)
    log_ncol = np.stack([np.log(t.column_photons[cols]) for t in grid.tables])
    with np.errstate(divide="ignore"):
        lc = np.stack([np.where(c > 0, np.log(np.maximum(c, 1)), -np.inf) for c in
                       (t.merged_counts[:-1, cols] for t in grid.tables)]) - log_ncol[:, None, :]
    mean = np.stack([np.asarray(t.k_offset_mean, np.float64)[:-1, cols] for t in grid.tables])
    var = np.stack([np.asarray(t.k_offset_var, np.float64)[:-1, cols] for t in grid.tables])
    few = np.stack([t.column_photons[cols] > t.n_photons for t in grid.tables])
    n_b = np.array([float(t.n_photons) for t in grid.tables])
    n_s = np.array([float(t.few_n_photons) for t in grid.tables])
    k_lo = np.asarray(t0.k_edges[:-1], np.float64)[cols]
    f = lambda x: np.asarray(x, dt)
    return grid, f(lc), f(k_lo), f(mean), f(var), f(node), f(log_ncol), few, f(n_b), f(n_s)


def _log_moment(lc, k_lo, mean, var, ln_a, j, extra=None, mask=None):
    """log Σ_k (c/N) ⟨a^{jk}⟩ per annulus (…, n_ρ−1), each column's term
    plus ``extra`` (…, n_k) and only the columns of ``mask``; −1e30 for an
    empty sum."""
    la = j * ln_a[..., None, None]
    terms = lc + k_lo * la + jnp.minimum(mean * la + 0.5 * var * la * la, 0)
    if extra is not None:
        terms = terms + extra[..., None, :]
    big_neg = jnp.asarray(-1e30, terms.dtype)
    keep = jnp.isfinite(terms) if mask is None else jnp.isfinite(terms) & mask[..., None, :]
    terms = jnp.where(keep, terms, big_neg)
    return jax.nn.logsumexp(terms, axis=-1)


def log_rel2_at(arrs, ln_a):
    """log of the squared relative error per annulus (…, n_ρ−1) of the tables
    ``arrs`` (leading axis) at ln a (…,). Per-photon scores of the two runs:
    a base photon that exits in the annulus after k interactions scores
    a^k/N_k, a supplement photon a^k/N_k in the supplement's columns, so

    var = Σ_k p_k ⟨a^{2k}⟩/N_k − N_b (S_f/N + S_r/N_b)² − N_s (S_f/N)²,

    with S_f, S_r the sums S₁ over the supplement's columns and the rest and
    N = N_b + N_s (the module docstring's equation when N_s = 0)."""
    lc, k_lo, mean, var, log_ncol, few, n_b, n_s = arrs
    l1 = _log_moment(lc, k_lo, mean, var, ln_a, 1)
    l2 = _log_moment(lc, k_lo, mean, var, ln_a, 2, extra=-log_ncol)
    l1f = _log_moment(lc, k_lo, mean, var, ln_a, 1, mask=few)
    empty = l1 < -1e29
    f_few = jnp.exp(jnp.where(empty | (l1f < -1e29), -1e30, l1f - l1))  # S_f / S₁
    nb, ns = n_b[..., None], n_s[..., None]
    n = nb + ns
    rel2 = (jnp.exp(jnp.where(empty, 0.0, l2 - 2 * l1)) - (f_few * nb / n + (1 - f_few)) ** 2 / nb
            - ns * (f_few / n) ** 2)
    rel2 = jnp.where(empty, 1.0, jnp.clip(rel2, 0.0, 1.0))
    return jnp.log(jnp.maximum(rel2, jnp.finfo(rel2.dtype).tiny))


_GRID_CACHE: dict = {}


def _noise_grid(folder, dtype_name, part):
    """log rel² of every table (T·n_v, n_ρ−1) at the v = ln(σa/σs) nodes of
    :func:`birefjax.scatter.tables.interp.v_nodes`, computed once per loaded
    table grid (the evaluation then interpolates it cubically in v)."""
    arrs = _noise_arrays(folder, dtype_name, part)
    key = (folder, dtype_name, part)
    hit = _GRID_CACHE.get(key)
    if hit is not None and hit[0] is arrs[0]:
        return hit[1]
    grid, lc, k_lo, mean, var, node, log_ncol, few, n_b, n_s = arrs

    def build():
        with jax.ensure_compile_time_eval():
            ln_a = jnp.asarray(ln_a_of_v(v_nodes()), np.dtype(dtype_name))
            one = lambda f: jax.vmap(lambda la: log_rel2_at((f[0], k_lo, f[1], f[2], *f[3:]), la))(ln_a)
            vals = np.asarray(jax.lax.map(one, tuple(jnp.asarray(x) for x in (lc, mean, var, log_ncol, few, n_b, n_s))))
        return {"vals": vals}

    cache_key = {"tables": tables_digest(grid.folder), "dtype": dtype_name, "part": part,
                 "src": source_digest(__name__, *(f"{__package__}.{m}" for m in ("interp", "bins", "grid", "format")))}
    vals = cached_arrays("table-noise", cache_key, build)["vals"]
    out = vals.reshape(-1, vals.shape[-1])
    _GRID_CACHE[key] = (grid, out)
    return out


def _rel_var_one(arrs, rows_all, r, sigma_a, sigma_s_prime, eta, g):
    grid, node = arrs[0], arrs[5]
    n_v = rows_all.shape[0] // len(grid.tables)
    total = jnp.zeros(jnp.shape(r), r.dtype)
    for t, gc, w in corner_tables(grid, g, eta):
        sigma_s = sigma_s_prime / (1 - gc)
        st = sigma_a + sigma_s
        jv, wv, dwv_ex = v_cubic(n_v, v_of(sigma_a, sigma_s))
        log_rel2 = jnp.einsum("k,kx->x", wv + dwv_ex, windows(jnp.asarray(rows_all), t * n_v + jv - 1, jv, (4, rows_all.shape[1])))
        xq = jnp.log(jnp.maximum(st * r, jnp.finfo(st.dtype).tiny))
        total = total + w**2 * jnp.exp(jnp.interp(xq, jnp.asarray(node), log_rel2))
    return total


def tabulated_profile_noise(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total", folder=None):
    r"""Relative standard error (unitless, ≥ 0, ≤ 1) of
    :func:`birefjax.scatter.tables.tabulated_profile` at the same arguments: the Monte
    Carlo noise of the tables it interpolates (module docstring for the
    equation). About 1 % near the peak of R(r) for the shipped 200 000-photon
    tables, more in the far tail and at the centre. Same arguments, grid
    checks and broadcasting as ``tabulated_profile``; finite for r ≥ 0.
    """
    check_request(part, g, eta, folder)
    r, sigma_a, sigma_s_prime, eta, g = promote_floats(r, sigma_a, sigma_s_prime, eta, g)
    pshape = jnp.broadcast_shapes(sigma_a.shape, sigma_s_prime.shape, eta.shape, g.shape)
    shape = jnp.broadcast_shapes(r.shape, pshape)
    if part == "single":  # exact (tables.single_part): no table noise
        return jnp.zeros(shape, r.dtype)
    arrs = _noise_arrays(folder, jnp.dtype(r.dtype).name, "multiple")
    rows_all = _noise_grid(folder, jnp.dtype(r.dtype).name, "multiple")
    if pshape == ():
        rel = safe_sqrt(_rel_var_one(arrs, rows_all, r, sigma_a, sigma_s_prime, eta, g))
    else:
        args = [jnp.broadcast_to(x, shape).ravel() for x in (r, sigma_a, sigma_s_prime, eta, g)]
        f = lambda rr, sa, sp, e, gg: _rel_var_one(arrs, rows_all, rr, sa, sp, e, gg)
        rel = safe_sqrt(jax.vmap(f)(*args)).reshape(shape)
    if part == "total":  # only the multiple part is noisy: its share of the total
        prof = lambda p: tabulated_profile(r, sigma_a, sigma_s_prime, eta, g=g, part=p, folder=folder)
        total = prof("total")
        rel = rel * prof("multiple") / jnp.where(total > 0, total, jnp.ones_like(total))
    return rel


__all__ = ["log_rel2_at", "tabulated_profile_noise"]
