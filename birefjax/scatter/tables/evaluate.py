r"""The evaluator: transport-exact reflectance profiles and totals from the tabulated Monte Carlo runs.

One baseline slab Monte Carlo run per (g, η) without absorption (σa = 0,
σs = σt = 1, a half-space under a normal pencil beam; built by
:func:`birefjax.montecarlo.build_profile_table`) records every lit-face exit
by its radius in mean free paths ρ̃ = σt r and its number of interactions k.
Because the transport problem has no length scale but 1/σt, and an
absorption-by-weight walk multiplies a packet by the albedo a = σs/σt at each
interaction, every (σa, σs) follows exactly from that one run (discrete
"single" / "scaled" Monte Carlo):

$$R(r;\sigma_a,\sigma_s) = \sigma_t^2\,\tilde R(\sigma_t r; a), \qquad
\tilde R(\tilde\rho; a) = \sum_k H(\tilde\rho, k)\,a^k,$$

with H the baseline's exit density per entering photon and per mfp² (Graaff
et al., "Condensed Monte Carlo simulations for the description of light
transport", Appl. Opt. 32, 426 (1993); Kienle & Patterson, "Determination of
the optical properties of turbid media from a single Monte Carlo simulation",
Phys. Med. Biol. 41, 2221 (1996); Martinelli et al., "Analysis of single Monte
Carlo methods for prediction of reflectance from turbid media", Opt. Express
19, 19627 (2011)). σt = σa + σs with σs = σs′/(1 − g).

The evaluator reads the precomputed grids of
:mod:`birefjax.scatter.tables.interp` (sampled from the exact bin sums of
:mod:`birefjax.scatter.tables.bins`, which
:mod:`birefjax.scatter.tables.exact` evaluates directly):

- Between grid tables: bilinear in (g, η) of log R (profiles) and of
  log R_d (totals), each corner evaluated at the same (σa, σs′) with its own g.
- Single scattering (k = 1) is not read from the tables: it is the exact
  integral of :mod:`birefjax.scatter.tables.single_part`, evaluated at the
  requested (g, η) (its k = 1 tallies are sparse — 0.1–15 % of the exits —
  and its log-bilinear interpolation at fixed σs′ was 5–50 % off near the
  source between grid points, because R₁ falls like e^{−σt r t_c} with
  σt = σa + σs′/(1 − g); measured in ``papers/profile-tables.md``). The
  tables' k = 1 column remains as its Monte Carlo check.

The package only *loads* table files (package data under
``birefjax/data/profile_tables/``); it never imports ``birefjax.montecarlo``.
"""

import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..._numerics import promote_floats
from .grid import check_request, load_grid, static_corners
from .interp import interp_grid, log_profile, total_from_grid
from .single_part import kernel_at


def tabulated_profile(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total", folder=None):
    r"""Diffuse reflectance profile R(r) of a half-space from the Monte Carlo
    tables, mm⁻², per unit power *entering* the medium (the convention of
    :func:`birefjax.scatter.dipole_profile`), normally incident pencil beam.

    $R(r) = \sigma_t^2\,\tilde R(\sigma_t r;\,a)$, $\sigma_t = \sigma_a + \sigma_s$,
    $\sigma_s = \sigma_s'/(1-g)$, $a = \sigma_s/\sigma_t$ (discrete scaled
    Monte Carlo; Kienle & Patterson 1996, Martinelli et al. 2011). Evaluated
    from log R̃ precomputed per table on a (ln ρ̃, ln(σa/σs)) grid by the exact
    bin sum (:func:`~birefjax.scatter.tables.exact.tabulated_profile_exact`) and interpolated bicubically
    (:mod:`birefjax.scatter.tables.interp`; its error against the exact sum
    is in ``papers/profile-tables.md``, far below the tables' noise).

    **Arguments:** ``r`` mm (≥ 0, any shape); ``sigma_a``, ``sigma_s_prime``
    mm⁻¹ (σs′ ≥ 0, σa + σs′ > 0); ``eta`` relative index n_medium/n_outside;
    ``g`` HG mean cosine (the tables' phase function); ``part`` (static):
    ``"total"``, ``"multiple"`` (k ≥ 2 interactions, from the tables) or
    ``"single"`` (k = 1, the exact integral of :mod:`birefjax.scatter.tables.single_part`
    at the requested g and η);
    ``folder`` (static) another table folder (default: the shipped tables).
    ``r`` broadcasts against the (broadcast) material parameters.

    g and η must lie on the table grid (bilinear interpolation between grid
    tables for the multiple part, never extrapolation): concrete values outside it, or next to a
    table that is not built, raise :class:`InputError`; traced values (under
    ``jit``/``vmap``) are clamped to the grid — check them with
    :func:`~birefjax.scatter.tables.grid.check_table_range` first. Finite, with finite gradients, for all
    r ≥ 0 (r = 0 gives the inner disc's value) and albedo′ in [0, 1).
    """
    check_request(part, g, eta, folder)
    corners = static_corners(load_grid(folder), g, eta)  # concrete g, η: only the corners that weigh
    g_eta = (float(np.asarray(g)), float(np.asarray(eta))) if corners is not None else None
    r, sigma_a, sigma_s_prime, eta, g = promote_floats(r, sigma_a, sigma_s_prime, eta, g)
    G = interp_grid(folder, jnp.dtype(r.dtype).name, part)  # "total": the multiple part's grid + exact single
    if g_eta is not None and G.single is not None:  # concrete g, η: the single kernel reduced to that node
        G = eqx.tree_at(lambda t: t.single, G, kernel_at(G.single, *g_eta))
    logs = log_profile(G, load_grid(folder), r, sigma_a, sigma_s_prime, eta, g, corners)
    return functools.reduce(jnp.add, [jnp.exp(x) for x in logs])  # unrolled: no reduction for XLA:CPU's YNNPACK


def tabulated_total(albedo_prime, eta, *, g=0.0, part="total", folder=None):
    r"""Total diffuse reflectance $R_d = \int_0^\infty 2\pi r R(r)\,dr$ from the
    tables: the **total (single + multiple)** part by default, per unit
    entering power, unitless. $R_d = \sum_{\tilde\rho,k} P(\tilde\rho,k)\,a^k$
    over every bin (the outer annulus to ∞ included), with
    $a = \alpha'/(\alpha' + (1-\alpha')(1-g))$ for σt′ = 1; precomputed per
    table on the ln(σa/σs) nodes by that sum (:func:`~birefjax.scatter.tables.exact.tabulated_total_exact`)
    and interpolated (cubic in log R_d, :mod:`birefjax.scatter.tables.interp`).

    Photons stopped at ``k_max`` are missing: at most
    ``truncated_fraction · a^k_max`` (≤ 2·10⁻⁴ for albedo′ ≤ 0.999 on the
    shipped tables, see ``papers/profile-tables.md``). ``part`` as in
    :func:`tabulated_profile`; g and η as there (bilinear in (g, η) of log R_d).
    Broadcasts.
    """
    check_request(part, g, eta, folder)
    albedo_prime, eta, g = promote_floats(albedo_prime, eta, g)
    G = interp_grid(folder, jnp.dtype(albedo_prime.dtype).name, part, kind="total")
    return total_from_grid(G, load_grid(folder), albedo_prime, eta, g)


# ---------------------------------------------------------------- the registry's "mc_table" entry
def mc_table_profile(r, sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """The multiple-scattering part of :func:`tabulated_profile` (k ≥ 2), with
    the profile registry's signature ``f(r, σa, σs′, η, *, g, **knobs)``: the
    entry ``"mc_table"`` (the renderer's gather adds its own single
    scattering). Static knob: ``folder``."""
    return tabulated_profile(r, sigma_a, sigma_s_prime, eta, g=g, part="multiple", folder=folder)


def mc_table_total(sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """Plane integral of :func:`mc_table_profile` (multiple part of
    :func:`tabulated_total`) for the registry's ``total`` slot."""
    sigma_a, sigma_s_prime = promote_floats(sigma_a, sigma_s_prime)
    return tabulated_total(sigma_s_prime / (sigma_a + sigma_s_prime), eta, g=g, part="multiple", folder=folder)


__all__ = ["mc_table_profile", "mc_table_total", "tabulated_profile", "tabulated_total"]
