r"""Transport-exact reflectance profiles from tabulated Monte Carlo biographies.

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

This module only *loads* table files (package data under
``birefjax/data/profile_tables/``) and evaluates them; it never imports
``birefjax.montecarlo``. Table format, bins, interpolation and their measured
errors: ``papers/profile-tables.md``.

Evaluation of one table (all in the log domain, so nothing underflows to a
NaN gradient):

- k bins: exact for k = 1…64 (k = 1 is the single-scattering part), then
  integer bins 8 per octave up to the table's ``k_edges[-1]``. A bin's a^k
  average uses the count c, the mean m and variance v of k − k_lo in the bin:
  $\langle a^k\rangle \approx a^{k_{lo}}\exp(\min(m\ln a + \tfrac12 v\ln^2 a, 0))$
  (second-order cumulant expansion; the min keeps the bound a^{k−k_lo} ≤ 1).
- ρ̃ bins: an inner disc [0, ρ̃₁), log-spaced annuli (10 per decade) to
  ``rho_edges[-2]`` and an outer annulus to ∞ (counted in totals only). R̃ at
  ρ̃ is interpolated linearly in (log ρ̃, log R̃) between the annuli's
  geometric centres, after a second-order correction of each annulus average
  to its centre value (local power law R̃ ∝ ρ̃^p with p from the neighbours:
  mean over the annulus = R̃(ρ̃_c)·2 sinh(qt/2)/(q sinh t), q = p + 2,
  t = ln(ρ̃_hi/ρ̃_lo)); below the disc's node the disc average is used, beyond
  the last annulus the log decays linearly in ρ̃ with the last slope.
- Between grid tables: bilinear in (g, η) of log R (profiles) and of
  log R_d (totals), each corner evaluated at the same (σa, σs′) with its own g.
- Single scattering (k = 1) is not read from the tables: it is the exact
  integral of :mod:`birefjax.scatter.single_profile`, evaluated at the
  requested (g, η) (its k = 1 tallies are sparse — 0.1–15 % of the exits —
  and its log-bilinear interpolation at fixed σs′ was 5–50 % off near the
  source between grid points, because R₁ falls like e^{−σt r t_c} with
  σt = σa + σs′/(1 − g); measured in ``papers/profile-tables.md``). The
  tables' k = 1 column remains as its Monte Carlo check.
"""

import dataclasses
import functools
import io
import json
import math
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._npz import read_npz
from .._numerics import as_float
from ..errors import InputError
from .profiles import register_profile
from .tabulated_radial import mc_table_pair_kernel, mc_table_radial_kernel

FORMAT = "birefjax-profile-table/1"
PARTS = ("total", "multiple", "single")
_LOG_FLOOR = math.log(1e-30)  # floor of a per-annulus probability (log domain)
_SLOPE_CLIP = (-30.0, 5.0)  # local log-log slope range used by the centre correction
_CURV_CLIP = 100.0  # |second log-log derivative| used by the centre correction


def table_filename(g, eta) -> str:
    """File name of the table for HG mean cosine ``g`` and relative index ``eta``."""
    return f"g{float(g):.2f}_eta{float(eta):.2f}.npz"


def _width_one_columns(k_edges, k_f) -> bool:
    """Whether every k = 1 … k_f − 1 is a k column of its own (k_f ≥ 2)."""
    ks = np.asarray(k_edges)
    return 2 <= k_f < len(ks) and np.array_equal(ks[:k_f], np.arange(1, k_f + 1))


class ProfileTable(eqx.Module):
    r"""Tallies of one baseline slab Monte Carlo run (σa = 0, σt = 1, half-space).

    Fields (numpy; lengths in mean free paths 1/σt):

    - ``g``, ``eta``: HG mean cosine and relative index n_slab / n_outside.
    - ``rho_edges`` (n_ρ + 1,): 0, then log-spaced radii, last ``inf``
      (bin 0 the inner disc, bin n_ρ − 1 the outer annulus).
    - ``k_edges`` (n_k + 1,) integers: interactions before the exit,
      ``k_edges[j] ≤ k < k_edges[j+1]``; ``k_edges[:2] == [1, 2]`` so column 0
      is the single-scattering part.
    - ``counts`` (n_ρ, n_k): exits per bin (each carries the entering weight:
      σa = 0 and no roulette).
    - ``k_offset_mean``, ``k_offset_var`` (n_ρ, n_k): mean and variance of
      k − k_edges[j] over the bin's exits (0 for empty and width-1 bins).
    - ``n_photons``: entering photons; ``truncated``: photons stopped at
      ``k_max`` interactions (counted in no bin).
    - ``provenance``: JSON text (seed, git revision, package versions,
      walk settings, build time).
    - Few-interaction supplement (optional, ``few_n_photons`` = 0 without):
      ``few_counts`` (n_ρ, ``few_k_max`` − 1) exits with k = 1 … K_f − 1 of a
      second, independent baseline run of ``few_n_photons`` photons stopped
      at K_f = ``few_k_max`` interactions (those exits are complete: a photon
      leaving after k < K_f interactions never reached its K_f-th), with its
      ``few_truncated`` and ``few_provenance``. Its columns must be width-1
      k bins; they are merged with the base run's by photon count
      (:attr:`merged_counts` over :attr:`column_photons`), the columns beyond
      come from the base run alone. ``counts`` stays the base run's.
    """

    g: float = eqx.field(static=True)
    eta: float = eqx.field(static=True)
    n_photons: int = eqx.field(static=True)
    truncated: int = eqx.field(static=True)
    k_max: int = eqx.field(static=True)
    rho_edges: np.ndarray
    k_edges: np.ndarray
    counts: np.ndarray
    k_offset_mean: np.ndarray
    k_offset_var: np.ndarray
    provenance: str = eqx.field(static=True, default="{}")
    few_n_photons: int = eqx.field(static=True, default=0)
    few_truncated: int = eqx.field(static=True, default=0)
    few_k_max: int = eqx.field(static=True, default=0)
    few_counts: np.ndarray | None = None
    few_provenance: str = eqx.field(static=True, default="{}")

    # ------------------------------------------------------------ summaries
    @property
    def n_few_columns(self) -> int:
        """k columns the supplement covers (0 without one)."""
        return 0 if self.few_counts is None else int(np.shape(self.few_counts)[1])

    @property
    def column_photons(self) -> np.ndarray:
        """(n_k,) entering photons behind each k column: the base run's,
        plus the supplement's in its columns."""
        n = np.full(len(self.k_edges) - 1, float(self.n_photons))
        n[: self.n_few_columns] += self.few_n_photons
        return n

    @property
    def merged_counts(self) -> np.ndarray:
        """(n_ρ, n_k) exits of the base run with the supplement's added in its columns."""
        c = np.array(self.counts, np.int64)
        if self.n_few_columns:
            c[:, : self.n_few_columns] += np.asarray(self.few_counts, np.int64)
        return c

    @property
    def single_counts(self) -> np.ndarray:
        """Exits after exactly one interaction, per ρ̃ bin (base run)."""
        return self.counts[:, 0]

    @property
    def fractions(self) -> np.ndarray:
        """Exit probability per entering photon and (ρ̃, k) bin (both runs)."""
        return self.merged_counts / self.column_photons

    @property
    def fraction_stderr(self) -> np.ndarray:
        """Binomial standard error of :attr:`fractions`."""
        p = self.fractions
        return np.sqrt(p * (1 - p) / self.column_photons)

    def with_few_interaction(self, supplement: "ProfileTable") -> "ProfileTable":
        """This table with ``supplement`` (another baseline run of the same
        (g, η) and ρ̃ bins, stopped at K_f = ``supplement.k_max`` ≤ 64 — every
        k < K_f a column of its own) as its few-interaction supplement; a
        supplement already there is replaced."""
        kf = int(supplement.k_max)
        if abs(supplement.g - self.g) > 1e-9 or abs(supplement.eta - self.eta) > 1e-9:
            raise ValueError(f"supplement built for g = {supplement.g}, eta = {supplement.eta}")
        if supplement.rho_edges.shape != self.rho_edges.shape or np.any(supplement.rho_edges != self.rho_edges):
            raise ValueError("supplement has other rho bins")
        if not _width_one_columns(self.k_edges, kf):
            raise ValueError(f"supplement k_max = {kf}: every k below it must be a column of its own")
        if np.any(np.asarray(supplement.counts)[:, kf - 1:] != 0):
            raise ValueError("supplement has exits at k >= its k_max")
        return dataclasses.replace(
            self, few_counts=np.asarray(supplement.counts, np.int64)[:, : kf - 1],
            few_n_photons=int(supplement.n_photons), few_truncated=int(supplement.truncated), few_k_max=kf,
            few_provenance=supplement.provenance,
        )

    @property
    def truncated_fraction(self) -> float:
        """Share of entering photons stopped at ``k_max`` interactions. Their
        contribution to R_d at albedo a is at most ``truncated_fraction · a^k_max``."""
        return self.truncated / self.n_photons

    @property
    def provenance_dict(self) -> dict:
        return json.loads(self.provenance)

    # ------------------------------------------------------------ file format
    def to_bytes(self) -> bytes:
        """The ``.npz`` (compressed) file content; :meth:`load` reads it back."""
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            format=np.array(FORMAT),
            g=np.float64(self.g),
            eta=np.float64(self.eta),
            rho_edges=np.asarray(self.rho_edges, np.float64),
            k_edges=np.asarray(self.k_edges, np.int64),
            counts=np.asarray(self.counts, np.int64),
            k_offset_mean=np.asarray(self.k_offset_mean, np.float32),
            k_offset_var=np.asarray(self.k_offset_var, np.float32),
            n_photons=np.int64(self.n_photons),
            truncated=np.int64(self.truncated),
            k_max=np.int64(self.k_max),
            provenance=np.array(self.provenance),
            **({} if self.few_counts is None else dict(
                few_counts=np.asarray(self.few_counts, np.int64), few_n_photons=np.int64(self.few_n_photons),
                few_truncated=np.int64(self.few_truncated), few_k_max=np.int64(self.few_k_max),
                few_provenance=np.array(self.few_provenance))),
        )
        return buf.getvalue()

    @classmethod
    def load(cls, path, *, g=None, eta=None) -> "ProfileTable":
        """Read a table file; with ``g``/``eta`` given, check it was built
        for them. A missing, unreadable or inconsistent file, or one built
        for other settings, raises a one-line :class:`InputError` naming it."""
        path = Path(path)
        d = read_npz(path, "profile table file")
        need = ("format", "g", "eta", "rho_edges", "k_edges", "counts", "k_offset_mean", "k_offset_var",
                "n_photons", "truncated", "k_max", "provenance")
        missing = [k for k in need if k not in d]
        if missing:
            raise InputError(f"profile table lacks {', '.join(missing)}", path=path)
        if str(d["format"]) != FORMAT:
            raise InputError(f"profile table format {str(d['format'])!r}, expected {FORMAT!r}", path=path)
        few = ("few_counts", "few_n_photons", "few_truncated", "few_k_max", "few_provenance")
        have = [k for k in few if k in d]
        if have and len(have) != len(few):
            raise InputError(f"profile table lacks {', '.join(k for k in few if k not in d)}", path=path)
        extra = dict(few_counts=d["few_counts"], few_n_photons=int(d["few_n_photons"]),
                     few_truncated=int(d["few_truncated"]), few_k_max=int(d["few_k_max"]),
                     few_provenance=str(d["few_provenance"])) if have else {}
        t = cls(
            g=float(d["g"]), eta=float(d["eta"]), rho_edges=d["rho_edges"], k_edges=d["k_edges"],
            counts=d["counts"], k_offset_mean=d["k_offset_mean"], k_offset_var=d["k_offset_var"],
            n_photons=int(d["n_photons"]), truncated=int(d["truncated"]), k_max=int(d["k_max"]),
            provenance=str(d["provenance"]), **extra,
        )
        problem = t._consistency_problem()
        if problem:
            raise InputError(f"inconsistent profile table: {problem}", path=path)
        for name, want, got in (("g", g, t.g), ("eta", eta, t.eta)):
            if want is not None and abs(float(want) - got) > 1e-9:
                raise InputError(f"profile table built for {name} = {got}, expected {float(want)}", path=path)
        return t

    def _consistency_problem(self):
        nr, nk = len(self.rho_edges) - 1, len(self.k_edges) - 1
        if nr < 3 or nk < 2:
            return "too few bins"
        for name in ("counts", "k_offset_mean", "k_offset_var"):
            if np.shape(getattr(self, name)) != (nr, nk):
                return f"{name} has shape {np.shape(getattr(self, name))}, expected {(nr, nk)}"
        if self.rho_edges[0] != 0 or not np.isinf(self.rho_edges[-1]) or np.any(np.diff(self.rho_edges) <= 0):
            return "rho_edges must rise from 0 to inf"
        if list(self.k_edges[:2]) != [1, 2] or np.any(np.diff(self.k_edges) <= 0):
            return "k_edges must start 1, 2 and increase"
        if not 1 <= self.k_max <= self.k_edges[-1]:
            return "k_max outside the k bins"
        if self.n_photons < 1 or np.any(self.counts < 0) or self.counts.sum() + self.truncated > self.n_photons:
            return "counts do not fit n_photons"
        if self.few_counts is not None:
            kf = self.few_k_max
            if not _width_one_columns(self.k_edges, kf):
                return f"few_k_max = {kf} does not match width-1 k columns"
            if np.shape(self.few_counts) != (nr, kf - 1):
                return f"few_counts has shape {np.shape(self.few_counts)}, expected {(nr, kf - 1)}"
            if self.few_n_photons < 1 or np.any(self.few_counts < 0) \
                    or self.few_counts.sum() + self.few_truncated > self.few_n_photons:
                return "few_counts do not fit few_n_photons"
        return None


# ---------------------------------------------------------------- evaluation of one table
class _Arrays(eqx.Module):
    """One table (or a stack of them, leading axis) in evaluation form
    (numpy arrays of the evaluation dtype), for the k columns of one part.
    Each table has its own (pooled) radius bins, padded at the centre to a
    common count: ``n_pad`` leading entries are placeholders that repeat the
    first real node (the profile is constant below it anyway)."""

    log_counts: jnp.ndarray  # (..., n_ρ, n_k) log c − log N (−inf if empty)
    k_lo: jnp.ndarray  # (n_k,)
    mean: jnp.ndarray  # (..., n_ρ, n_k)
    var: jnp.ndarray  # (..., n_ρ, n_k)
    log_area: jnp.ndarray  # (..., n_ρ − 1) log annulus area (mfp²) of the finite bins
    log_node: jnp.ndarray  # (..., n_ρ − 1) log ρ̃ of the nodes (disc: ρ̃₁/2, annuli: geometric centres)
    log_width: jnp.ndarray  # (..., n_ρ − 1) t = ln(ρ̃_hi/ρ̃_lo) (disc and placeholders: 0)
    n_pad: jnp.ndarray  # (...,) placeholders in front of the first real node


_COLUMNS = {"total": slice(None), "single": slice(0, 1), "multiple": slice(1, None)}
# Fewest exits a radius bin of a profile part may rest on (relative noise
# ≤ 1/√400 = 5 %): sparser neighbouring bins of that table are pooled. A part
# with few exits in all (single scattering at large g) pools to at least 16 bins.
MIN_BIN_COUNT = 400


def _pooled_starts(counts, min_count):
    """First bins of groups of consecutive finite ρ̃ bins (``counts``: (n_ρ,)
    exits per bin, the last bin the outer one to ∞, never pooled) such that
    every group holds ≥ ``min_count`` exits: a well-filled bin stays alone,
    sparse ones (the centre, the far tail) pool with their neighbours
    outwards; a short last group joins the one before."""
    n_fin = counts.size - 1
    starts, acc = [0], 0.0
    for i in range(n_fin):
        acc += counts[i]
        if acc >= min_count and i + 1 < n_fin:
            starts.append(i + 1)
            acc = 0.0
    if len(starts) > 1 and acc < min_count:
        starts.pop()
    return np.asarray(starts)


def _effective_exits(C, inv_n, axis=None):
    """Exits a bin (or the whole part) is worth in relative noise when its k
    columns rest on different photon counts: (Σ c/N)² / Σ c/N² (= Σ c for
    one N; the criterion of :data:`MIN_BIN_COUNT`)."""
    s1, s2 = np.sum(C * inv_n, axis=axis), np.sum(C * inv_n * inv_n, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s2 > 0, s1 * s1 / np.where(s2 > 0, s2, 1.0), 0.0)


def _one_table(t, cols, min_count):
    """(counts, mean, var, ρ̃ edges) of one table's part, sparse bins pooled
    (counts add; k moments combine exactly: mean of means, var = E[v + m²] − mean²)."""
    rho = np.asarray(t.rho_edges, np.float64)
    C = np.asarray(t.merged_counts, np.float64)[:, cols]
    M = np.asarray(t.k_offset_mean, np.float64)[:, cols]
    V = np.asarray(t.k_offset_var, np.float64)[:, cols]
    if min_count <= 0:
        return C, M, V, rho
    n_fin = rho.size - 2
    inv_n = 1.0 / t.column_photons[cols]
    need = min(min_count, max(25.0, _effective_exits(C, inv_n) / 16))
    st = _pooled_starts(_effective_exits(C, inv_n, axis=-1), need)
    pool = lambda x: np.concatenate([np.add.reduceat(x[:n_fin], st, axis=0), x[n_fin:]], axis=0)
    s1, s2, C = pool(C * M), pool(C * (V + M * M)), pool(C)
    safe = np.maximum(C, 1)
    M = np.where(C > 0, s1 / safe, 0)
    V = np.where(C > 0, np.maximum(s2 / safe - M * M, 0), 0)
    return C, M, V, np.concatenate([rho[st], rho[-2:]])


def _arrays(tables, dtype, part="total", min_count=0) -> _Arrays:
    """Evaluation arrays of ``tables`` (stacked in order) for the k columns of
    ``part``; ``min_count`` > 0 pools each table's sparse ρ̃ bins
    (:func:`_one_table`), then pads them to a common count at the centre."""
    cols = _COLUMNS[part]
    per = [_one_table(t, cols, min_count) for t in tables]
    n = max(c.shape[0] for c, *_ in per)
    out = {k: [] for k in ("lc", "m", "v", "area", "node", "width", "pad")}
    for (C, M, V, rho), t in zip(per, tables, strict=True):
        pad = n - C.shape[0]
        hi, lo = rho[1:-1], rho[:-2]
        node = np.log(np.concatenate([[hi[0] / 2], np.sqrt(lo[1:] * hi[1:])]))
        width = np.concatenate([[0.0], np.log(hi[1:] / lo[1:])])
        area = np.log(np.pi * (hi**2 - lo**2))
        with np.errstate(divide="ignore"):
            lc = np.where(C > 0, np.log(np.maximum(C, 1)) - np.log(t.column_photons[cols]), -np.inf)
        front = lambda x, v, pad=pad: np.concatenate([np.full((pad,) + x.shape[1:], v), x])
        out["lc"].append(front(lc, -np.inf))
        out["m"].append(front(M, 0.0))
        out["v"].append(front(V, 0.0))
        out["area"].append(front(area, 0.0))
        out["node"].append(np.concatenate([node[0] - np.arange(pad, 0, -1.0), node]))  # placeholders e⁻¹ apart
        out["width"].append(front(width, 0.0))
        out["pad"].append(pad)
    f = lambda k: np.asarray(np.stack(out[k]), dtype)
    return _Arrays(
        log_counts=f("lc"), k_lo=np.asarray(np.asarray(tables[0].k_edges[:-1])[cols], dtype), mean=f("m"), var=f("v"),
        log_area=f("area"), log_node=f("node"), log_width=f("width"), n_pad=np.asarray(out["pad"], np.int32),
    )


def _take_tables(A: _Arrays, idx) -> _Arrays:
    """The stacked tables ``idx`` (any int array shape) of ``A``."""
    pick = lambda x: jnp.asarray(x)[idx]
    return _Arrays(log_counts=pick(A.log_counts), k_lo=A.k_lo, mean=pick(A.mean), var=pick(A.var),
                   log_area=pick(A.log_area), log_node=pick(A.log_node), log_width=pick(A.log_width),
                   n_pad=pick(A.n_pad))


def _log_bin_probability(A: _Arrays, ln_a):
    """log of Σ_k (exit probability in the bin) a^k per ρ̃ bin, (…, n_ρ)."""
    lc, klo, m, v = A.log_counts, A.k_lo, A.mean, A.var
    ln_a = ln_a[..., None, None]
    spread = jnp.minimum(m * ln_a + 0.5 * v * ln_a * ln_a, 0)
    terms = lc + klo * ln_a + spread
    floor = jnp.full(terms.shape[:-1] + (1,), _LOG_FLOOR, terms.dtype)
    return jax.nn.logsumexp(jnp.concatenate([terms, floor], axis=-1), axis=-1)


def _sinhc(x):
    small = jnp.abs(x) < 1e-3
    xs = jnp.where(small, jnp.ones_like(x), x)
    return jnp.where(small, 1 + x * x / 6, jnp.sinh(xs) / xs)


def _derivatives(x, L):
    """First and second derivative of L(x) at the nodes (x, L: (…, n)) by
    (non-uniform) central differences; one-sided first / zero second
    derivative at the ends."""
    dx = x[..., 1:] - x[..., :-1]
    d = (L[..., 1:] - L[..., :-1]) / dx  # interval slopes
    w = x[..., 2:] - x[..., :-2]
    d1 = (d[..., 1:] * dx[..., :-1] + d[..., :-1] * dx[..., 1:]) / w
    d2 = 2 * (d[..., 1:] - d[..., :-1]) / w
    z = jnp.zeros_like(d[..., :1])
    return (jnp.concatenate([d[..., :1], d1, d[..., -1:]], axis=-1),
            jnp.concatenate([z, d2, z], axis=-1))


def _log_profile_nodes(A: _Arrays, ln_a):
    """Node values log R̃ (per mfp², per entering photon) and their log-log
    slopes, each (…, n_ρ − 1): annulus averages corrected to their geometric
    centres; placeholders repeat the first real node."""
    L = _log_bin_probability(A, ln_a)[..., :-1] - A.log_area
    n = L.shape[-1]
    n_pad = jnp.asarray(A.n_pad)[..., None]
    first = jnp.take_along_axis(L, n_pad, axis=-1)
    L = jnp.where(jnp.arange(n, dtype=n_pad.dtype) < n_pad, first, L)
    x = A.log_node
    p, c = _derivatives(x, L)
    p = jnp.clip(p, *_SLOPE_CLIP)
    c = jnp.clip(c, -_CURV_CLIP, _CURV_CLIP)
    t = A.log_width
    q = p + 2
    # log of annulus mean / centre value for L = L_c + p u + c u²/2 on
    # u ∈ [−t/2, t/2] with area weight e^{2u}: 2 sinh(qt/2)/(q sinh t)
    # (power law) + c t²/24 (curvature, to second order)
    log_ratio = jnp.log(_sinhc(q * t / 2)) - jnp.log(_sinhc(t)) + c * t * t / 24
    corr = jnp.where(t > 0, log_ratio, jnp.zeros_like(log_ratio))
    Lc = L - corr
    slope, _ = _derivatives(x, Lc)
    return Lc, jnp.clip(slope, *_SLOPE_CLIP)


def _log_profile_at(x, nodes, slopes, rho):
    """log R̃ at ρ̃ by cubic Hermite interpolation in (log ρ̃, log R̃) with the
    node slopes (x, nodes, slopes: (…, n) broadcasting with ``rho``'s shape
    plus the node axis); constant below the first node, log-linear decay in
    ρ̃ beyond the last."""
    x, nodes, slopes = jnp.broadcast_arrays(x, nodes, slopes)
    shape = jnp.broadcast_shapes(jnp.shape(rho), x.shape[:-1])
    x, nodes, slopes = (jnp.broadcast_to(a, shape + a.shape[-1:]) for a in (x, nodes, slopes))
    n = x.shape[-1]
    xq = jnp.clip(jnp.log(jnp.maximum(rho, jnp.finfo(x.dtype).tiny)), x[..., 0], x[..., -1])
    i = jnp.clip(jnp.sum(x <= xq[..., None], axis=-1) - 1, 0, n - 2)
    take = lambda f, k: jnp.take_along_axis(f, k[..., None], axis=-1)[..., 0]
    x0, x1 = take(x, i), take(x, i + 1)
    h = x1 - x0
    t = (xq - x0) / h
    L0, L1 = take(nodes, i), take(nodes, i + 1)
    m0, m1 = take(slopes, i) * h, take(slopes, i + 1) * h
    t2, t3 = t * t, t * t * t
    val = (2 * t3 - 3 * t2 + 1) * L0 + (t3 - 2 * t2 + t) * m0 + (3 * t2 - 2 * t3) * L1 + (t3 - t2) * m1
    rho_hi, rho_prev = jnp.exp(x[..., -1]), jnp.exp(x[..., -2])
    slope = jnp.minimum((nodes[..., -1] - nodes[..., -2]) / (rho_hi - rho_prev), 0)
    beyond = jnp.where(rho > rho_hi, rho - rho_hi, jnp.zeros_like(rho))
    return val + slope * beyond


# ---------------------------------------------------------------- the shipped grid
def table_dir() -> Path:
    """Folder of the shipped tables (package data)."""
    return Path(str(resources.files("birefjax") / "data" / "profile_tables"))


class TableGrid(eqx.Module):
    """The shipped tables on their (g, η) grid (``present[i, j]``: a table for
    ``g_values[i]``, ``eta_values[j]`` was found)."""

    g_values: np.ndarray
    eta_values: np.ndarray
    present: np.ndarray
    tables: tuple
    folder: str = eqx.field(static=True)


@functools.lru_cache(maxsize=4)
def load_grid(folder=None) -> TableGrid:
    """Load every ``g*_eta*.npz`` table of ``folder`` (default: the shipped
    package data) onto its (g, η) grid. Tables must share their bins."""
    folder = Path(folder) if folder is not None else table_dir()
    files = sorted(folder.glob("g*_eta*.npz")) if folder.is_dir() else []
    if not files:
        raise InputError("no profile tables (g*_eta*.npz) found", path=folder)
    tabs = [ProfileTable.load(f) for f in files]
    for f, t in zip(files, tabs, strict=True):
        if f.name != table_filename(t.g, t.eta):
            raise InputError(f"holds the table for g = {t.g}, eta = {t.eta} (name mismatch)", path=f)
        if t.rho_edges.shape != tabs[0].rho_edges.shape or np.any(t.rho_edges != tabs[0].rho_edges) \
                or t.k_edges.shape != tabs[0].k_edges.shape or np.any(t.k_edges != tabs[0].k_edges):
            raise InputError(f"bins differ from {files[0].name}", path=f)
    gs = np.array(sorted({t.g for t in tabs}))
    es = np.array(sorted({t.eta for t in tabs}))
    present = np.zeros((gs.size, es.size), bool)
    grid = [[None] * es.size for _ in gs]
    for t in tabs:
        i, j = int(np.searchsorted(gs, t.g)), int(np.searchsorted(es, t.eta))
        present[i, j] = True
        grid[i][j] = t
    # missing grid points are filled by a present table (never used: every
    # concrete request that needs one raises, see check_table_range)
    fill = tabs[0]
    ordered = tuple(grid[i][j] or fill for i in range(gs.size) for j in range(es.size))
    return TableGrid(g_values=gs, eta_values=es, present=present, tables=ordered, folder=str(folder))


@functools.lru_cache(maxsize=16)
def _grid_arrays(folder, dtype_name, part="total", pooled=False):
    """The grid and its evaluation arrays for ``part``: pooled radius bins for
    profiles (``pooled``), the raw bins for totals (pooling moves no count)."""
    grid = load_grid(folder)
    A = _arrays(grid.tables, jnp.dtype(dtype_name), part, MIN_BIN_COUNT if pooled else 0)
    return grid, A


def _is_concrete(x):
    return not isinstance(x, jax.core.Tracer)


def _cell(values, x):
    """Lower grid index and weight of x on the sorted ``values`` (clamped)."""
    v = jnp.asarray(values, x.dtype)
    if values.size == 1:
        return jnp.zeros(x.shape, jnp.int32), jnp.zeros_like(x)
    i = jnp.clip(jnp.searchsorted(v, x, side="right") - 1, 0, values.size - 2)
    t = jnp.clip((x - v[i]) / (v[i + 1] - v[i]), 0, 1)
    return i.astype(jnp.int32), t


def check_table_range(g, eta, *, folder=None):
    """Raise :class:`InputError` unless every (g, η) lies inside the table grid
    and the grid tables around it are present. Values must be concrete
    (under ``jit`` the evaluators clamp traced g and η to the grid instead;
    call this check outside ``jit``)."""
    grid = load_grid(folder)
    g_np = np.asarray(g, np.float64)
    e_np = np.asarray(eta, np.float64)
    tol = 1e-6
    for name, vals, grid_vals in (("g", g_np.ravel(), grid.g_values), ("eta", e_np.ravel(), grid.eta_values)):
        bad = vals[(vals < grid_vals[0] - tol) | (vals > grid_vals[-1] + tol) | ~np.isfinite(vals)]
        if bad.size:
            raise InputError(
                f"{float(bad[0])} is outside the profile table grid [{grid_vals[0]}, {grid_vals[-1]}] "
                "(no extrapolation)", key=name)
    for gv, ev in sorted({(float(a), float(b)) for a, b in np.broadcast(g_np, e_np)}):
        for i in _needed(grid.g_values, gv):
            for j in _needed(grid.eta_values, ev):
                if not grid.present[i, j]:
                    raise InputError(
                        f"profile table for g = {grid.g_values[i]}, eta = {grid.eta_values[j]} is not built "
                        f"(needed for g = {gv}, eta = {ev})",
                        path=Path(grid.folder) / table_filename(grid.g_values[i], grid.eta_values[j]))


def _needed(values, x, tol=1e-6):
    i = int(np.clip(np.searchsorted(values, x, side="right") - 1, 0, max(values.size - 2, 0)))
    if values.size == 1:
        return [0]
    t = (x - values[i]) / (values[i + 1] - values[i])
    return [k for k, w in ((i, 1 - t), (i + 1, t)) if w > tol]


def _check_static(part, g, eta, folder):
    if part not in PARTS:
        raise InputError(f"part must be one of {', '.join(PARTS)}, got {part!r}", key="part")
    # a concrete value is checked even when the other one is traced
    grid = load_grid(folder)
    check_table_range(g if _is_concrete(g) else grid.g_values[0],
                      eta if _is_concrete(eta) else grid.eta_values[0], folder=folder)


def _corners(grid, A, g, eta):
    """Flat indices, g values and bilinear weights of the 4 corner tables."""
    ig, tg = _cell(grid.g_values, g)
    ie, te = _cell(grid.eta_values, eta)
    ne = grid.eta_values.size
    ig1 = jnp.minimum(ig + 1, grid.g_values.size - 1)
    ie1 = jnp.minimum(ie + 1, ne - 1)
    gv = jnp.asarray(grid.g_values, g.dtype)
    idx = jnp.stack([ig * ne + ie, ig * ne + ie1, ig1 * ne + ie, ig1 * ne + ie1], axis=-1)
    gc = jnp.stack([gv[ig], gv[ig], gv[ig1], gv[ig1]], axis=-1)
    w = jnp.stack([(1 - tg) * (1 - te), (1 - tg) * te, tg * (1 - te), tg * te], axis=-1)
    return idx, gc, w


def _ln_albedo(sigma_a, sigma_s):
    """ln a = ln(σs/σt) = log1p(−σa/σt), accurate for a → 1; a ≥ eps."""
    st = sigma_a + sigma_s
    ratio = sigma_a / jnp.where(st > 0, st, jnp.ones_like(st))
    eps = jnp.finfo(ratio.dtype).eps
    return jnp.log1p(-jnp.minimum(ratio, 1 - eps))


def _profile_one(arrays, grid, r, sigma_a, sigma_s_prime, eta, g):
    """Scalar (σa, σs′, η, g), r of any shape → R(r), mm⁻², summed over the
    parts in ``arrays`` (the multiple part's pooled :class:`_Arrays`, or
    the kernel grid of :mod:`birefjax.scatter.single_profile` for the exact single scattering): the total is single +
    multiple, each interpolated on its own nodes (so the parts add up)."""
    return sum(_part_profile(A, grid, r, sigma_a, sigma_s_prime, eta, g) for A in arrays)


def _single_grid(folder, dtype_name):
    """The exact single-scattering kernel (:mod:`birefjax.scatter.single_profile`)
    over the (g, η) range of the table grid of ``folder``."""
    from .single_profile import kernel_grid

    grid = load_grid(folder)
    return kernel_grid(float(grid.g_values[0]), float(grid.g_values[-1]), float(grid.eta_values[0]),
                       float(grid.eta_values[-1]), dtype_name)


def _single_total(K, albedo_prime, eta, g):
    """a ∫2πρ̃F₁ dρ̃ at (g, η), σt′ = 1: the single-scattering R_d."""
    from .single_profile import log_single_total

    return jnp.exp(_ln_albedo(1 - albedo_prime, albedo_prime / (1 - g)) + log_single_total(K, g, eta))


def log_single_profile(K, r, sigma_a, sigma_s_prime, eta, g):
    r"""ln R₁(r) = ln a + 2 ln σt + ln F₁(σt r; g, η), mm⁻², per entering power:
    the exact single scattering at the requested (g, η), σs = σs′/(1 − g)
    (:func:`birefjax.scatter.single_profile.log_single_kernel`; ``K`` its
    kernel grid). Broadcasts."""
    from .single_profile import log_single_kernel

    sigma_s = sigma_s_prime / (1 - g)
    st = sigma_a + sigma_s
    st_safe = jnp.where(st > 0, st, jnp.ones_like(st))
    return _ln_albedo(sigma_a, sigma_s) + 2 * jnp.log(st_safe) + log_single_kernel(K, st_safe * r, g, eta)


def _part_profile(A, grid, r, sigma_a, sigma_s_prime, eta, g):
    """One part: the single part exactly at (g, η) (``A`` the kernel grid of
    :mod:`birefjax.scatter.single_profile`); the multiple part log-bilinear
    over the 4 corner tables, each at the same (σa, σs′) with its own g
    (σs = σs′/(1 − g_corner))."""
    from .single_profile import SingleKernelGrid

    if isinstance(A, SingleKernelGrid):
        return jnp.exp(log_single_profile(A, r, sigma_a, sigma_s_prime, eta, g))
    idx, gc, w = _corners(grid, A, g, eta)
    sigma_s = sigma_s_prime / (1 - gc)  # (4,)
    st = sigma_a + sigma_s
    ln_a = _ln_albedo(sigma_a, sigma_s)
    rho = st[:, None] * jnp.reshape(r, (1, -1))  # (4, m)
    sub = _take_tables(A, idx)
    nodes, slopes = _log_profile_nodes(sub, ln_a)  # (4, n)
    logR = _log_profile_at(sub.log_node[:, None, :], nodes[:, None, :], slopes[:, None, :], rho) + 2 * jnp.log(st)[:, None]
    return jnp.exp(jnp.sum(w[:, None] * logR, axis=0)).reshape(jnp.shape(r))


def tabulated_profile(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total", folder=None):
    r"""Diffuse reflectance profile R(r) of a half-space from the Monte Carlo
    tables, mm⁻², per unit power *entering* the medium (the convention of
    :func:`birefjax.scatter.dipole_profile`), normally incident pencil beam.

    $R(r) = \sigma_t^2\,\tilde R(\sigma_t r;\,a)$, $\sigma_t = \sigma_a + \sigma_s$,
    $\sigma_s = \sigma_s'/(1-g)$, $a = \sigma_s/\sigma_t$ (discrete scaled
    Monte Carlo; Kienle & Patterson 1996, Martinelli et al. 2011). Evaluated
    from log R̃ precomputed per table on a (ln ρ̃, ln(σa/σs)) grid by the exact
    bin sum (:func:`tabulated_profile_exact`) and interpolated bicubically
    (:mod:`birefjax.scatter.tabulated_grid`; its error against the exact sum
    is in ``papers/profile-tables.md``, far below the tables' noise).

    **Arguments:** ``r`` mm (≥ 0, any shape); ``sigma_a``, ``sigma_s_prime``
    mm⁻¹ (σs′ ≥ 0, σa + σs′ > 0); ``eta`` relative index n_medium/n_outside;
    ``g`` HG mean cosine (the tables' phase function); ``part`` (static):
    ``"total"``, ``"multiple"`` (k ≥ 2 interactions, from the tables) or
    ``"single"`` (k = 1, the exact integral of :mod:`birefjax.scatter.single_profile`
    at the requested g and η);
    ``folder`` (static) another table folder (default: the shipped tables).
    ``r`` broadcasts against the (broadcast) material parameters.

    g and η must lie on the table grid (bilinear interpolation between grid
    tables for the multiple part, never extrapolation): concrete values outside it, or next to a
    table that is not built, raise :class:`InputError`; traced values (under
    ``jit``/``vmap``) are clamped to the grid — check them with
    :func:`check_table_range` first. Finite, with finite gradients, for all
    r ≥ 0 (r = 0 gives the inner disc's value) and albedo′ in [0, 1).
    """
    from .tabulated_grid import interp_grid, log_profile, static_corners

    _check_static(part, g, eta, folder)
    corners = static_corners(load_grid(folder), g, eta)  # concrete g, η: only the corners that weigh
    g_eta = (float(np.asarray(g)), float(np.asarray(eta))) if corners is not None else None
    r, sigma_a, sigma_s_prime, eta, g = _promote(r, sigma_a, sigma_s_prime, eta, g)
    G = interp_grid(folder, jnp.dtype(r.dtype).name, part)  # "total": the multiple part's grid + exact single
    if g_eta is not None and G.single is not None:  # concrete g, η: the single kernel reduced to that node
        from .single_profile import kernel_at

        G = eqx.tree_at(lambda t: t.single, G, kernel_at(G.single, *g_eta))
    logs = log_profile(G, load_grid(folder), r, sigma_a, sigma_s_prime, eta, g, corners)
    return functools.reduce(jnp.add, [jnp.exp(x) for x in logs])  # unrolled: no reduction for XLA:CPU's YNNPACK


def tabulated_total(albedo_prime, eta, *, g=0.0, part="total", folder=None):
    r"""Total diffuse reflectance $R_d = \int_0^\infty 2\pi r R(r)\,dr$ from the
    tables: the **total (single + multiple)** part by default, per unit
    entering power, unitless. $R_d = \sum_{\tilde\rho,k} P(\tilde\rho,k)\,a^k$
    over every bin (the outer annulus to ∞ included), with
    $a = \alpha'/(\alpha' + (1-\alpha')(1-g))$ for σt′ = 1; precomputed per
    table on the ln(σa/σs) nodes by that sum (:func:`tabulated_total_exact`)
    and interpolated (cubic in log R_d, :mod:`birefjax.scatter.tabulated_grid`).

    Photons stopped at ``k_max`` are missing: at most
    ``truncated_fraction · a^k_max`` (≤ 2·10⁻⁴ for albedo′ ≤ 0.999 on the
    shipped tables, see ``papers/profile-tables.md``). ``part`` as in
    :func:`tabulated_profile`; g and η as there (bilinear in (g, η) of log R_d).
    Broadcasts.
    """
    from .tabulated_grid import interp_grid, total_from_grid

    _check_static(part, g, eta, folder)
    albedo_prime, eta, g = _promote(albedo_prime, eta, g)
    G = interp_grid(folder, jnp.dtype(albedo_prime.dtype).name, part, kind="total")
    return total_from_grid(G, load_grid(folder), albedo_prime, eta, g)


def tabulated_profile_exact(r, sigma_a, sigma_s_prime, eta, *, g=0.0, part="total", folder=None):
    r"""The exact table evaluation behind :func:`tabulated_profile`: every
    (ρ̃, k) bin summed per (σa, σs′) (4 corner tables × 65 × 159 terms per
    part), then the ρ̃ interpolation of the module docstring. Same arguments
    and result (mm⁻², per entering power; r = 0 gives the inner disc's
    average); see the module docstring for bins, the a^k evaluation and the
    interpolation. Slow: the reference that builds and checks the
    precomputed grid.
    """
    _check_static(part, g, eta, folder)
    r, sigma_a, sigma_s_prime, eta, g = _promote(r, sigma_a, sigma_s_prime, eta, g)
    dname = jnp.dtype(r.dtype).name
    grid = load_grid(folder)
    arrays = tuple(_single_grid(folder, dname) if p == "single" else _grid_arrays(folder, dname, p, pooled=True)[1]
                   for p in (("single", "multiple") if part == "total" else (part,)))
    pshape = jnp.broadcast_shapes(sigma_a.shape, sigma_s_prime.shape, eta.shape, g.shape)
    if pshape == ():
        return _profile_one(arrays, grid, r, sigma_a, sigma_s_prime, eta, g)
    shape = jnp.broadcast_shapes(r.shape, pshape)
    args = [jnp.broadcast_to(x, shape).ravel() for x in (r, sigma_a, sigma_s_prime, eta, g)]
    f = lambda rr, sa, sp, e, gg: _profile_one(arrays, grid, rr, sa, sp, e, gg)
    return jax.vmap(f)(*args).reshape(shape)


def tabulated_total_exact(albedo_prime, eta, *, g=0.0, part="total", folder=None):
    r"""The exact sum behind :func:`tabulated_total` (same arguments and
    result): $R_d = \sum_{\tilde\rho,k} P(\tilde\rho,k)\,a^k$ over every bin
    of the 4 corner tables per call. Slow: the reference that builds and
    checks the precomputed totals.
    """
    _check_static(part, g, eta, folder)
    albedo_prime, eta, g = _promote(albedo_prime, eta, g)
    dname = jnp.dtype(albedo_prime.dtype).name
    grid, A = _grid_arrays(folder, dname, "multiple")
    K = _single_grid(folder, dname)

    def one(al, e, gg):
        idx, gc, w = _corners(grid, A, gg, e)
        tot = jnp.zeros((), gc.dtype)
        if part != "single":  # log-bilinear over the corner tables, as the profiles
            ln_a = _ln_albedo(1 - al, al / (1 - gc))
            tot = tot + jnp.exp(jnp.sum(w * jax.nn.logsumexp(_log_bin_probability(_take_tables(A, idx), ln_a), axis=-1)))
        if part != "multiple":  # exact single scattering at (g, η): a ∫2πρ̃F₁
            tot = tot + _single_total(K, al, e, gg)
        return tot

    shape = jnp.broadcast_shapes(albedo_prime.shape, eta.shape, g.shape)
    args = [jnp.broadcast_to(x, shape).ravel() for x in (albedo_prime, eta, g)]
    return jax.vmap(one)(*args).reshape(shape)


def _promote(*xs):
    dtype = jnp.result_type(*[as_float(x) for x in xs])
    return tuple(jnp.asarray(x, dtype) for x in xs)


# ---------------------------------------------------------------- registry adapters
def mc_table_profile(r, sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """The multiple-scattering part of :func:`tabulated_profile` (k ≥ 2), with
    the profile registry's signature ``f(r, σa, σs′, η, *, g, **knobs)``: the
    entry ``"mc_table"`` (the renderer's gather adds its own single
    scattering). Static knob: ``folder``."""
    return tabulated_profile(r, sigma_a, sigma_s_prime, eta, g=g, part="multiple", folder=folder)


def mc_table_total(sigma_a, sigma_s_prime, eta, *, g=0.0, folder=None):
    """Plane integral of :func:`mc_table_profile` (multiple part of
    :func:`tabulated_total`) for the registry's ``total`` slot."""
    sigma_a, sigma_s_prime = _promote(sigma_a, sigma_s_prime)
    return tabulated_total(sigma_s_prime / (sigma_a + sigma_s_prime), eta, g=g, part="multiple", folder=folder)


register_profile("mc_table", mc_table_profile, total=mc_table_total, static_knobs=("folder",),
                 pair_kernel=mc_table_pair_kernel, radial_kernel=mc_table_radial_kernel)
