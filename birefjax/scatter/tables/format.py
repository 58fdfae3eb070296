r"""The table file: one baseline slab Monte Carlo run, tallied by exit radius and interaction count.

A :class:`ProfileTable` is what :func:`birefjax.montecarlo.build_profile_table`
writes and what the evaluators of :mod:`birefjax.scatter.tables` read: the
exits of one half-space run without absorption (σa = 0, σt = 1, normal pencil
beam) for one (g, η), binned by radius in mean free paths ρ̃ = σt r and by the
number of interactions k before the exit, with the k moments per bin that the
a^k sums need (Kienle & Patterson, Phys. Med. Biol. 41, 2221 (1996)). This
module is the format only: fields, the ``.npz`` bytes, their checks (numpy;
no evaluation, no JAX arithmetic). Format description and the shipped runs:
``papers/profile-tables.md``.
"""

import dataclasses
import io
import json
from pathlib import Path

import equinox as eqx
import numpy as np

from ..._npz import read_npz
from ...errors import InputError

FORMAT = "birefjax-profile-table/1"
SLAB_FORMAT = "birefjax-slab-table/1"  # finite-thickness tables (:class:`SlabTable`)
OBLIQUE_FORMAT = "birefjax-oblique-table/1"  # oblique pencil beams (:class:`ObliqueTable`)


def table_filename(g, eta) -> str:
    """File name of the table for HG mean cosine ``g`` and relative index ``eta``."""
    return f"g{float(g):.2f}_eta{float(eta):.2f}.npz"


def width_one_columns(k_edges, k_f) -> bool:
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
        if not width_one_columns(self.k_edges, kf):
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
            if not width_one_columns(self.k_edges, kf):
                return f"few_k_max = {kf} does not match width-1 k columns"
            if np.shape(self.few_counts) != (nr, kf - 1):
                return f"few_counts has shape {np.shape(self.few_counts)}, expected {(nr, kf - 1)}"
            if self.few_n_photons < 1 or np.any(self.few_counts < 0) \
                    or self.few_counts.sum() + self.few_truncated > self.few_n_photons:
                return "few_counts do not fit few_n_photons"
        return None


# ---------------------------------------------------------------- the slab variant
_FACES = ("R", "T")
_PER_FACE = ("counts", "k_offset_mean", "k_offset_var")
_PER_NODE = ("n_photons", "truncated", "k_max")
_FEW_PER_NODE = ("few_n_photons", "few_truncated", "few_k_max")


class SlabTable(eqx.Module):
    r"""Finite-thickness tables of one (g, η): per optical thickness node
    d̃ (``thickness``, mean free paths, increasing), one baseline slab run
    (σa = 0, σt = 1, slab 0 < z < d̃, normal pencil beam) tallied by (ρ̃, k) on
    its lit face (``reflect[i]``, R̃) and on its far face (``transmit[i]``,
    T̃), each a :class:`ProfileTable` of the half-space tables' bins, k moments,
    truncation and few-interaction supplement (both faces of a node share its
    photons, its truncated count and its provenance; a face's ``counts`` are
    its own exits). Exits with k = 0 (ballistic, on the axis) are in neither.

    File: one compressed ``.npz`` per (g, η), ``format = "birefjax-slab-table/1"``,
    the per-node fields stacked on a leading thickness axis
    (:meth:`to_bytes`, :meth:`load`; ``papers/slab-tables.md``).
    """

    g: float = eqx.field(static=True)
    eta: float = eqx.field(static=True)
    thickness: np.ndarray
    reflect: tuple
    transmit: tuple

    def node(self, i) -> "SlabTable":
        """The one-node table of thickness node ``i``."""
        return SlabTable(g=self.g, eta=self.eta, thickness=np.asarray(self.thickness)[i:i + 1],
                         reflect=(self.reflect[i],), transmit=(self.transmit[i],))

    @staticmethod
    def merge(nodes) -> "SlabTable":
        """One table from tables of the same (g, η) (their nodes sorted by thickness)."""
        nodes = list(nodes)
        g, eta = nodes[0].g, nodes[0].eta
        if any(abs(n.g - g) > 1e-9 or abs(n.eta - eta) > 1e-9 for n in nodes):
            raise ValueError("slab tables of different (g, eta) cannot be merged")
        d = np.concatenate([np.asarray(n.thickness, np.float64) for n in nodes])
        R = sum((tuple(n.reflect) for n in nodes), ())
        T = sum((tuple(n.transmit) for n in nodes), ())
        o = np.argsort(d, kind="stable")
        return SlabTable(g=g, eta=eta, thickness=d[o], reflect=tuple(R[i] for i in o), transmit=tuple(T[i] for i in o))

    def face(self, name):
        """The node tables of face ``"R"`` (lit face) or ``"T"`` (far face)."""
        return self.reflect if name == "R" else self.transmit

    @property
    def provenance_list(self) -> list:
        """Per node: its run's provenance (a dict)."""
        return [json.loads(t.provenance) for t in self.reflect]

    def to_bytes(self) -> bytes:
        """The ``.npz`` (compressed) file content; :meth:`load` reads it back."""
        R0 = self.reflect[0]
        few = R0.few_counts is not None
        if any((t.few_counts is not None) != few for t in self.reflect + self.transmit):
            raise ValueError("every node needs a few-interaction supplement, or none")
        out = dict(
            format=np.array(SLAB_FORMAT), g=np.float64(self.g), eta=np.float64(self.eta),
            thickness=np.asarray(self.thickness, np.float64),
            rho_edges=np.asarray(R0.rho_edges, np.float64), k_edges=np.asarray(R0.k_edges, np.int64),
            provenance=np.array(json.dumps([json.loads(t.provenance) for t in self.reflect], sort_keys=True)),
        )
        for f in _PER_NODE:
            out[f] = np.asarray([getattr(t, f) for t in self.reflect], np.int64)
        for face in _FACES:
            ts = self.face(face)
            out[f"{face}_counts"] = np.stack([np.asarray(t.counts, np.int64) for t in ts])
            out[f"{face}_k_offset_mean"] = np.stack([np.asarray(t.k_offset_mean, np.float32) for t in ts])
            out[f"{face}_k_offset_var"] = np.stack([np.asarray(t.k_offset_var, np.float32) for t in ts])
            if few:
                out[f"{face}_few_counts"] = np.stack([np.asarray(t.few_counts, np.int64) for t in ts])
        if few:
            for f in _FEW_PER_NODE:
                out[f] = np.asarray([getattr(t, f) for t in self.reflect], np.int64)
            out["few_provenance"] = np.array(json.dumps([json.loads(t.few_provenance) for t in self.reflect],
                                                        sort_keys=True))
        buf = io.BytesIO()
        np.savez_compressed(buf, **out)
        return buf.getvalue()

    @classmethod
    def load(cls, path, *, g=None, eta=None) -> "SlabTable":
        """Read a slab table file; with ``g``/``eta`` given, check it was
        built for them. A missing, unreadable or inconsistent file (or a
        half-space table, or one for other settings) raises a one-line
        :class:`InputError` naming it."""
        path = Path(path)
        d = read_npz(path, "slab table file")
        if "format" in d and str(d["format"]) == FORMAT:
            raise InputError(f"a half-space profile table ({FORMAT!r}), expected {SLAB_FORMAT!r}", path=path)
        need = ("format", "g", "eta", "thickness", "rho_edges", "k_edges", "provenance", *_PER_NODE,
                *(f"{f}_{x}" for f in _FACES for x in _PER_FACE))
        missing = [k for k in need if k not in d]
        if missing:
            raise InputError(f"slab table lacks {', '.join(missing)}", path=path)
        if str(d["format"]) != SLAB_FORMAT:
            raise InputError(f"slab table format {str(d['format'])!r}, expected {SLAB_FORMAT!r}", path=path)
        few_need = ("few_provenance", *_FEW_PER_NODE, *(f"{f}_few_counts" for f in _FACES))
        have = [k for k in few_need if k in d]
        if have and len(have) != len(few_need):
            raise InputError(f"slab table lacks {', '.join(k for k in few_need if k not in d)}", path=path)
        thick = np.asarray(d["thickness"], np.float64)
        n = thick.size
        if thick.ndim != 1 or n < 1 or np.any(~np.isfinite(thick)) or np.any(thick <= 0) or np.any(np.diff(thick) <= 0):
            raise InputError("inconsistent slab table: thickness must be finite, > 0 and increasing", path=path)
        try:
            prov = json.loads(str(d["provenance"]))
            few_prov = json.loads(str(d["few_provenance"])) if have else None
        except ValueError as e:
            raise InputError(f"slab table provenance is not JSON ({e})", path=path) from None
        shapes = [np.shape(d[k])[:1] for k in need[7:]] + [(len(prov),)]
        if have:
            shapes += [np.shape(d[k])[:1] for k in few_need[1:]] + [(len(few_prov),)]
        if any(s != (n,) for s in shapes):
            raise InputError(f"inconsistent slab table: per-node fields do not all have {n} thickness nodes", path=path)
        faces = {}
        for face in _FACES:
            ts = []
            for i in range(n):
                extra = dict(few_counts=d[f"{face}_few_counts"][i], few_n_photons=int(d["few_n_photons"][i]),
                             few_truncated=int(d["few_truncated"][i]), few_k_max=int(d["few_k_max"][i]),
                             few_provenance=json.dumps(few_prov[i], sort_keys=True)) if have else {}
                t = ProfileTable(
                    g=float(d["g"]), eta=float(d["eta"]), rho_edges=d["rho_edges"], k_edges=d["k_edges"],
                    counts=d[f"{face}_counts"][i], k_offset_mean=d[f"{face}_k_offset_mean"][i],
                    k_offset_var=d[f"{face}_k_offset_var"][i], n_photons=int(d["n_photons"][i]),
                    truncated=int(d["truncated"][i]), k_max=int(d["k_max"][i]),
                    provenance=json.dumps(prov[i], sort_keys=True), **extra,
                )
                problem = t._consistency_problem()
                if problem:
                    raise InputError(f"inconsistent slab table, node {i} face {face}: {problem}", path=path)
                ts.append(t)
            faces[face] = tuple(ts)
        for i in range(n):
            R, T = faces["R"][i], faces["T"][i]
            if R.counts.sum() + T.counts.sum() > R.n_photons:
                raise InputError(f"inconsistent slab table, node {i}: R and T exits exceed n_photons", path=path)
        t = cls(g=float(d["g"]), eta=float(d["eta"]), thickness=thick, reflect=faces["R"], transmit=faces["T"])
        for name, want, got in (("g", g, t.g), ("eta", eta, t.eta)):
            if want is not None and abs(float(want) - got) > 1e-9:
                raise InputError(f"slab table built for {name} = {got}, expected {float(want)}", path=path)
        return t


# ---------------------------------------------------------------- the oblique variant
_OBLIQUE_PER_NODE = ("n_photons", "truncated", "k_max")


class ObliqueTable(eqx.Module):
    r"""Half-space tables of one (g, η) for oblique pencil beams: per internal
    polar angle node θ_t (``theta_t_deg``, degrees, increasing), one baseline
    run (σa = 0, σt = 1, the beam entering at the origin along θ_t in the x–z
    plane, towards +x; :func:`birefjax.montecarlo.build_oblique_table`)
    tallied by (ρ̃, φ, k), φ = atan2(|y|, x) in ``n_azimuth`` equal bins over
    [0, π] (the exitance is even in y). ``nodes[i * n_azimuth + j]`` is the
    :class:`ProfileTable` of θ node i and azimuth bin j: the exits of that
    bin, on the node's photons (``n_photons``, ``truncated``, ``k_max`` and
    the provenance shared by the node's bins). A bin covers 1/n_azimuth of
    each annulus of the plane, so its exit density is ``n_azimuth`` × its
    table's R̃ (the evaluator's factor).

    File: one compressed ``.npz`` per (g, η), ``format =
    "birefjax-oblique-table/1"``, the counts and k moments stacked
    ``(n_θ, n_φ, n_ρ, n_k)`` (``papers/oblique-tables.md``).
    """

    g: float = eqx.field(static=True)
    eta: float = eqx.field(static=True)
    theta_t_deg: np.ndarray
    n_azimuth: int = eqx.field(static=True)
    nodes: tuple

    def node_tables(self, i) -> tuple:
        """The ``n_azimuth`` bin tables of θ node ``i``."""
        return tuple(self.nodes[i * self.n_azimuth:(i + 1) * self.n_azimuth])

    def node(self, i) -> "ObliqueTable":
        """The one-node table of θ node ``i``."""
        return ObliqueTable(g=self.g, eta=self.eta, theta_t_deg=np.asarray(self.theta_t_deg)[i:i + 1],
                            n_azimuth=self.n_azimuth, nodes=self.node_tables(i))

    @staticmethod
    def merge(tables) -> "ObliqueTable":
        """One table from tables of the same (g, η, n_azimuth) (their nodes
        sorted by θ_t; a θ_t given twice keeps the later table's node)."""
        tables = list(tables)
        t0 = tables[0]
        if any(abs(t.g - t0.g) > 1e-9 or abs(t.eta - t0.eta) > 1e-9 or t.n_azimuth != t0.n_azimuth for t in tables):
            raise ValueError("oblique tables of different (g, eta, n_azimuth) cannot be merged")
        by = {}
        for t in tables:
            for i, th in enumerate(np.asarray(t.theta_t_deg, np.float64)):
                by[float(th)] = t.node_tables(i)
        ths = sorted(by)
        return ObliqueTable(g=t0.g, eta=t0.eta, theta_t_deg=np.asarray(ths), n_azimuth=t0.n_azimuth,
                            nodes=sum((tuple(by[th]) for th in ths), ()))

    def to_bytes(self) -> bytes:
        """The ``.npz`` (compressed) file content; :meth:`load` reads it back."""
        n, na = len(self.theta_t_deg), self.n_azimuth
        T0 = self.nodes[0]
        if any(t.few_counts is not None for t in self.nodes):
            raise ValueError("oblique tables carry no few-interaction supplement")
        heads = [self.nodes[i * na] for i in range(n)]
        stack = lambda f, dt: np.stack([np.asarray(getattr(t, f), dt) for t in self.nodes]).reshape(
            (n, na) + np.shape(T0.counts))
        out = dict(
            format=np.array(OBLIQUE_FORMAT), g=np.float64(self.g), eta=np.float64(self.eta),
            theta_t_deg=np.asarray(self.theta_t_deg, np.float64), n_azimuth=np.int64(na),
            rho_edges=np.asarray(T0.rho_edges, np.float64), k_edges=np.asarray(T0.k_edges, np.int64),
            counts=stack("counts", np.int64), k_offset_mean=stack("k_offset_mean", np.float32),
            k_offset_var=stack("k_offset_var", np.float32),
            provenance=np.array(json.dumps([json.loads(t.provenance) for t in heads], sort_keys=True)),
            **{f: np.asarray([getattr(t, f) for t in heads], np.int64) for f in _OBLIQUE_PER_NODE},
        )
        buf = io.BytesIO()
        np.savez_compressed(buf, **out)
        return buf.getvalue()

    @classmethod
    def load(cls, path, *, g=None, eta=None) -> "ObliqueTable":
        """Read an oblique table file; with ``g``/``eta`` given, check it was
        built for them. A missing, unreadable or inconsistent file raises a
        one-line :class:`InputError` naming it."""
        path = Path(path)
        d = read_npz(path, "oblique table file")
        need = ("format", "g", "eta", "theta_t_deg", "n_azimuth", "rho_edges", "k_edges", "counts", "k_offset_mean",
                "k_offset_var", "provenance", *_OBLIQUE_PER_NODE)
        missing = [k for k in need if k not in d]
        if missing:
            raise InputError(f"oblique table lacks {', '.join(missing)}", path=path)
        if str(d["format"]) != OBLIQUE_FORMAT:
            raise InputError(f"oblique table format {str(d['format'])!r}, expected {OBLIQUE_FORMAT!r}", path=path)
        th = np.asarray(d["theta_t_deg"], np.float64)
        n, na = th.size, int(d["n_azimuth"])
        if th.ndim != 1 or n < 1 or np.any(th < 0) or np.any(th >= 90) or np.any(np.diff(th) <= 0) or na < 1:
            raise InputError("inconsistent oblique table: theta_t_deg must rise within [0, 90), n_azimuth >= 1",
                             path=path)
        try:
            prov = json.loads(str(d["provenance"]))
        except ValueError as e:
            raise InputError(f"oblique table provenance is not JSON ({e})", path=path) from None
        shape = (n, na, len(d["rho_edges"]) - 1, len(d["k_edges"]) - 1)
        if any(np.shape(d[k]) != shape for k in ("counts", "k_offset_mean", "k_offset_var")) or len(prov) != n \
                or any(np.shape(d[k]) != (n,) for k in _OBLIQUE_PER_NODE):
            raise InputError(f"inconsistent oblique table: per-node fields do not all have the shape {shape}", path=path)
        nodes = []
        for i in range(n):
            if d["counts"][i].sum() + int(d["truncated"][i]) > int(d["n_photons"][i]):
                raise InputError(f"inconsistent oblique table, node {i}: exits exceed n_photons", path=path)
            for j in range(na):
                t = ProfileTable(
                    g=float(d["g"]), eta=float(d["eta"]), rho_edges=d["rho_edges"], k_edges=d["k_edges"],
                    counts=d["counts"][i, j], k_offset_mean=d["k_offset_mean"][i, j],
                    k_offset_var=d["k_offset_var"][i, j], n_photons=int(d["n_photons"][i]),
                    truncated=int(d["truncated"][i]), k_max=int(d["k_max"][i]),
                    provenance=json.dumps(prov[i], sort_keys=True),
                )
                problem = t._consistency_problem()
                if problem:
                    raise InputError(f"inconsistent oblique table, node {i} bin {j}: {problem}", path=path)
                nodes.append(t)
        t = cls(g=float(d["g"]), eta=float(d["eta"]), theta_t_deg=th, n_azimuth=na, nodes=tuple(nodes))
        for name, want, got in (("g", g, t.g), ("eta", eta, t.eta)):
            if want is not None and abs(float(want) - got) > 1e-9:
                raise InputError(f"oblique table built for {name} = {got}, expected {float(want)}", path=path)
        return t


__all__ = ["FORMAT", "OBLIQUE_FORMAT", "SLAB_FORMAT", "ObliqueTable", "ProfileTable", "SlabTable", "table_filename", "width_one_columns"]
