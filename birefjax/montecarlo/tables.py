r"""Profile tables from the slab walk: :func:`build_profile_table`.

One baseline run of :func:`birefjax.montecarlo.simulate_slab` (σa = 0,
σs = σt = 1 mm⁻¹, half-space, normal pencil beam) with its (radius,
interaction-count) tally gives a :class:`birefjax.scatter.tables.ProfileTable`
from which :func:`birefjax.scatter.tabulated_profile` rescales R(r) to every
(σa, σs′) exactly (discrete scaled Monte Carlo: Graaff et al., Appl. Opt. 32,
426 (1993); Kienle & Patterson, Phys. Med. Biol. 41, 2221 (1996)). With
σa = 0 a packet keeps its entering weight (no absorption, so no roulette) and
every exit is one count. Format and errors: ``papers/profile-tables.md``.
"""

import json
import math
import time

import jax
import numpy as np

from ..medium import Medium
from ..scatter.tables import ObliqueTable, ProfileTable, SlabTable
from .slab import simulate_slab

RHO_PER_DECADE = 10  # log-spaced ρ̃ annuli per decade
RHO_MIN = 1e-3  # mfp: radius of the inner disc
RHO_MAX = 2e3  # mfp: start of the outer annulus (to ∞)
K_EXACT = 64  # k = 1 … 64 binned exactly
K_PER_OCTAVE = 8  # integer k bins above K_EXACT
K_TOP = 2**18  # last k edge (the largest K_max a table can have)
ALBEDO_PRIME_MAX = 0.999  # the largest albedo′ the default K_max supports
TRUNCATION_EXPONENT = 6.0  # default K_max: a^K_max ≤ e^−6 at ALBEDO_PRIME_MAX


def default_rho_edges() -> np.ndarray:
    """ρ̃ edges (mfp): 0, 10⁻³ … 2·10³ at 10 per decade, ∞."""
    n = int(round(math.log10(RHO_MAX / RHO_MIN) * RHO_PER_DECADE))
    return np.concatenate([[0.0], np.geomspace(RHO_MIN, RHO_MAX, n + 1), [np.inf]])


def default_k_edges() -> np.ndarray:
    """Integer k edges: 1, 2, …, 64, then 8 per octave (rounded) up to 2¹⁸."""
    octaves = int(round(math.log2(K_TOP / K_EXACT)))
    logs = np.round(K_EXACT * 2.0 ** (np.arange(1, octaves * K_PER_OCTAVE + 1) / K_PER_OCTAVE))
    return np.unique(np.concatenate([np.arange(1, K_EXACT + 1), logs])).astype(np.int64)


def default_k_max(g) -> int:
    r"""Smallest power of two K with $a^K \le e^{-6}$ at albedo′ = 0.999:
    $1 - a = \sigma_a/\sigma_t \approx (1-\alpha')(1-g)$, so
    $K \ge 6/((1-\alpha')(1-g))$ (8192 at g = 0, 131072 at g = 0.95)."""
    need = TRUNCATION_EXPONENT / ((1 - ALBEDO_PRIME_MAX) * (1 - float(g)))
    return int(min(2 ** math.ceil(math.log2(need)), K_TOP))


def build_profile_table(
    key,
    *,
    g,
    eta,
    n_photons,
    k_max=None,
    rho_edges=None,
    k_edges=None,
    batch=1024,
    streams=None,
    devices=None,
    progress=None,
    dtype=None,
    seed=None,
) -> ProfileTable:
    r"""Baseline slab Monte Carlo run tabulated by (ρ̃ = σt r, k).

    **Arguments:** ``key`` JAX PRNG key; ``g`` HG mean cosine; ``eta``
    relative index n_slab/n_outside; ``n_photons`` photons (all enter, with
    weight 1 − R_sp); ``k_max`` truncation (default :func:`default_k_max`);
    ``rho_edges`` (mfp, 0 … ∞) and ``k_edges`` (integers from 1, 2) override
    the default bins; ``batch``, ``streams``, ``devices``, ``progress``,
    ``dtype`` are passed to :func:`simulate_slab` (``devices``: the walk's
    lane sets split over a device mesh; the table is fixed by the key and the
    number of sets, by default one per device); ``seed`` (an int) is recorded in the
    provenance.

    **Returns:** :class:`birefjax.scatter.tables.ProfileTable`.
    """
    rho = default_rho_edges() if rho_edges is None else np.asarray(rho_edges, np.float64)
    ks = default_k_edges() if k_edges is None else np.asarray(k_edges, np.int64)
    k_max = default_k_max(g) if k_max is None else int(k_max)
    if not (rho[0] == 0 and np.isinf(rho[-1])):
        raise ValueError("rho_edges must start at 0 and end at inf")
    # the kernel needs finite edges: the outer annulus ends beyond any exit
    walk_rho = rho.copy()
    walk_rho[-1] = 1e30
    t0 = time.time()
    res = simulate_slab(
        key, Medium(0.0, 1.0, g, n_o=eta), n_photons=n_photons, thickness=math.inf,
        r_edges=[0.0, 1.0], map_pixels=1, batch=batch, streams=streams, devices=devices, progress=progress,
        dtype=dtype, tally_r_edges=walk_rho, tally_k_edges=ks, k_max=k_max,
    )
    return _tally_table(res.interaction_tally, res, key=key, g=g, eta=eta, rho=rho, ks=ks, k_max=k_max,
                        n_photons=n_photons, batch=batch, dtype=dtype, seed=seed, t0=t0)


def _tally_table(h, res, *, key, g, eta, rho, ks, k_max, n_photons, batch, dtype, seed, t0, extra=None):
    """A :class:`ProfileTable` from one face's interaction tally ``h``
    ((n_ρ, n_k, 4) weight sums of the run ``res``): exit counts per bin (each
    exit carries the entering weight 1 − R_sp), the k moments, the truncated
    photons and the provenance (``extra`` entries added to it)."""
    w0 = 1.0 - float(res.specular)
    counts = np.rint(h[..., 0] / w0).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(counts > 0, h[..., 2] / (counts * w0), 0.0)
        var = np.where(counts > 0, np.maximum(h[..., 3] / (counts * w0) - mean * mean, 0.0), 0.0)
    # the truncated weight is a float tally: its rounding may exceed the photons left over by one
    truncated = min(int(round(float(res.truncated) * n_photons / w0)), int(n_photons) - int(counts.sum()))
    from ..provenance import git_revision, package_versions

    provenance = {
        "n_photons": int(n_photons), "seed": seed, "key_data": np.asarray(jax.random.key_data(key)).tolist(),
        "g": float(g), "eta": float(eta), "k_max": k_max, "batch": batch, "streams": res.n_streams, "devices": res.n_devices,
        "walk_dtype": str(jax.numpy.dtype(dtype) if dtype is not None else jax.numpy.zeros(()).dtype),
        "git": git_revision(), "versions": package_versions(),
        "built_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "build_s": round(time.time() - t0, 1),
        "lost": float(res.lost), "energy_balance": float(res.energy_balance),
        "specular": float(res.specular), "total_reflectance": float(res.total_reflectance),
        **(extra or {}),
    }
    return ProfileTable(
        g=float(g), eta=float(eta), rho_edges=rho, k_edges=ks, counts=counts,
        k_offset_mean=mean.astype(np.float32), k_offset_var=var.astype(np.float32),
        n_photons=int(n_photons), truncated=truncated, k_max=k_max,
        provenance=json.dumps(provenance, sort_keys=True, default=str),
    )


OBLIQUE_K_EXACT = 16  # oblique tables: k = 1 … 16 binned exactly
OBLIQUE_K_PER_OCTAVE = 4  # then 4 integer bins per octave (the k moments carry the rest)
N_AZIMUTH = 16  # oblique tables: azimuth bins over [0, π]


def oblique_k_edges() -> np.ndarray:
    """Integer k edges of the oblique tables: 1, …, 16, then 4 per octave
    (rounded) up to 2¹⁸ (72 bins instead of the radial tables' 159: the
    (ρ̃, φ, k) tally is 16× larger, and the cumulant form of the bins' aᵏ
    average needs only their k moments)."""
    octaves = int(round(math.log2(K_TOP / OBLIQUE_K_EXACT)))
    logs = np.round(OBLIQUE_K_EXACT * 2.0 ** (np.arange(1, octaves * OBLIQUE_K_PER_OCTAVE + 1) / OBLIQUE_K_PER_OCTAVE))
    return np.unique(np.concatenate([np.arange(1, OBLIQUE_K_EXACT + 1), logs])).astype(np.int64)


def _baseline_walk(key, g, eta, n_photons, rho_edges, ks, k_max, *, batch=1024, streams=None, devices=None,
                   progress=None, dtype=None, **tally):
    """The σa = 0, σs = σt = 1 half-space walk of the tables with its
    interaction tally on ``rho_edges`` × ``ks`` (``tally``: more
    :func:`simulate_slab` keywords). Returns ``(result, ρ̃ edges, K_max, start time)``."""
    rho = default_rho_edges() if rho_edges is None else np.asarray(rho_edges, np.float64)
    k_max = default_k_max(g) if k_max is None else int(k_max)
    if not (rho[0] == 0 and np.isinf(rho[-1])):
        raise ValueError("rho_edges must start at 0 and end at inf")
    walk_rho = rho.copy()
    walk_rho[-1] = 1e30  # the kernel needs finite edges: the outer annulus ends beyond any exit
    t0 = time.time()
    res = simulate_slab(
        key, Medium(0.0, 1.0, g, n_o=eta), n_photons=n_photons, thickness=math.inf, r_edges=[0.0, 1.0],
        map_pixels=1, batch=batch, streams=streams, devices=devices, progress=progress, dtype=dtype,
        tally_r_edges=walk_rho, tally_k_edges=ks, k_max=k_max, **tally,
    )
    return res, rho, k_max, t0


def build_oblique_table(key, *, g, eta, theta_t_deg, n_photons, n_azimuth=N_AZIMUTH, k_max=None, rho_edges=None,
                        k_edges=None, seed=None, **walk) -> ObliqueTable:
    r"""Baseline half-space run (σa = 0, σs = σt = 1) for a pencil beam that
    enters at the origin along the internal polar angle ``theta_t_deg``
    (degrees; :func:`simulate_slab` with ``entry_theta_t_deg``, weight 1 per
    entering photon), tallied by (ρ̃ = σt r, φ, k) with φ = atan2(|y|, x) in
    ``n_azimuth`` bins over [0, π]: an :class:`birefjax.scatter.tables.ObliqueTable`
    with the one θ node (merge nodes with :meth:`ObliqueTable.merge`). By
    scale invariance (σt is the only length) it gives R(x, y) of every
    (σa, σs′) for that θ_t exactly, as :func:`build_profile_table` gives R(r)
    at normal incidence. Other arguments as :func:`build_profile_table`
    (``k_edges`` default :func:`oblique_k_edges`; ``walk``: ``batch``,
    ``streams``, ``devices``, ``progress``, ``dtype``).
    """
    ks = oblique_k_edges() if k_edges is None else np.asarray(k_edges, np.int64)
    na = int(n_azimuth)
    res, rho, k_max, t0 = _baseline_walk(key, g, eta, n_photons, rho_edges, ks, k_max, tally_azimuth_bins=na,
                                         entry_theta_t_deg=float(theta_t_deg), **walk)
    extra = {"theta_t_deg": float(theta_t_deg), "n_azimuth": na}
    kw = dict(key=key, g=g, eta=eta, rho=rho, ks=ks, k_max=k_max, n_photons=n_photons, batch=walk.get("batch", 1024),
              dtype=walk.get("dtype"), seed=seed, t0=t0, extra=extra)
    nodes = tuple(_tally_table(res.interaction_tally[:, j], res, **kw) for j in range(na))
    return ObliqueTable(g=float(g), eta=float(eta), theta_t_deg=np.array([float(theta_t_deg)]), n_azimuth=na,
                        nodes=nodes)


def build_slab_node(
    key,
    *,
    g,
    eta,
    thickness,
    n_photons,
    k_max=None,
    rho_edges=None,
    k_edges=None,
    batch=1024,
    streams=None,
    devices=None,
    progress=None,
    dtype=None,
    seed=None,
) -> SlabTable:
    r"""Baseline slab Monte Carlo run (σa = 0, σs = σt = 1, so the slab's
    thickness in mm is its optical thickness d̃ = σt·d) tallied by (ρ̃, k)
    on **both faces**: a :class:`birefjax.scatter.tables.SlabTable` with the one
    node ``thickness``, its lit-face table R̃ and far-face table T̃ (same bins
    and settings as :func:`build_profile_table`; exits with k = 0 — the
    ballistic light, a delta on the axis — are in neither). Arguments as
    :func:`build_profile_table`, plus ``thickness`` (mfp, finite).
    """
    rho = default_rho_edges() if rho_edges is None else np.asarray(rho_edges, np.float64)
    ks = default_k_edges() if k_edges is None else np.asarray(k_edges, np.int64)
    k_max = default_k_max(g) if k_max is None else int(k_max)
    d = float(thickness)
    if not (rho[0] == 0 and np.isinf(rho[-1])):
        raise ValueError("rho_edges must start at 0 and end at inf")
    if not (0 < d < math.inf):
        raise ValueError(f"thickness must be finite and > 0 (mfp), got {thickness}")
    walk_rho = rho.copy()
    walk_rho[-1] = 1e30
    t0 = time.time()
    res = simulate_slab(
        key, Medium(0.0, 1.0, g, n_o=eta), n_photons=n_photons, thickness=d,
        r_edges=[0.0, 1.0], map_pixels=1, batch=batch, streams=streams, devices=devices, progress=progress,
        dtype=dtype, tally_r_edges=walk_rho, tally_k_edges=ks, k_max=k_max, tally_far_face=True,
    )
    extra = {"thickness_mfp": d, "total_transmittance": float(res.total_transmittance)}
    kw = dict(key=key, g=g, eta=eta, rho=rho, ks=ks, k_max=k_max, n_photons=n_photons, batch=batch, dtype=dtype,
              seed=seed, t0=t0, extra=extra)
    reflect = _tally_table(res.interaction_tally, res, **kw)
    transmit = _tally_table(res.far_interaction_tally, res, **kw)
    # one run: both faces share its truncated photons (each face's table books them)
    return SlabTable(g=float(g), eta=float(eta), thickness=np.array([d]), reflect=(reflect,), transmit=(transmit,))


def save_profile_table(table: ProfileTable, path):
    """Write ``table`` as a compressed ``.npz`` atomically (temp file + rename);
    :meth:`ProfileTable.load` reads it. Returns the path."""
    from ..atomic import atomic_write_bytes

    return atomic_write_bytes(path, table.to_bytes())


save_slab_table = save_profile_table  # a SlabTable has the same ``to_bytes``
save_oblique_table = save_profile_table  # and an ObliqueTable
