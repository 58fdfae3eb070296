"""The record of a mesh walk's outward crossings (:class:`WalkRecord`): what
:func:`birefjax.montecarlo.simulate_mesh` keeps with ``record=True`` for the
perturbation Monte Carlo replay (:mod:`birefjax.montecarlo.replay`), and its
``.npz`` file (atomic write, checked read), merging of independent runs.
"""

import hashlib
import io
import json
import warnings

import equinox as eqx
import jax
import numpy as np

from .._npz import read_npz
from ..atomic import atomic_write_bytes
from ..errors import InputError

__all__ = ["WalkRecord", "load_walk_record", "merge_walk_records", "save_walk_record"]

_FORMAT = "birefjax.walk_record/1"
_FLOATS = ("sigma_a0", "sigma_s0", "g", "n_o", "delta_n", "n_outside", "scale")


class WalkRecord(eqx.Module):
    """The outward crossings of one recorded mesh walk (numpy arrays; a
    pytree: the arrays are leaves, the rest static).

    - ``face`` (N,) int32, ``k`` (N,) int32 interactions, ``path_length``
      (N,) mm inside the medium since launch, ``weight`` (N,) the weight
      booked on the face (walk dtype); ``single`` (property): k = 1.
    - ``face_areas`` (F,) mm².
    - ``sigma_a0``, ``sigma_s0`` (mm⁻¹), ``g``, ``n_o``, ``delta_n``,
      ``n_outside``, ``optic_axis``: the recorded medium (grey).
    - ``n_photons``: photons launched; ``scale``: the weight unit per photon
      (1 for a pencil beam; the launch disk's area, mm², for a directional
      light); ``normalisation``: as :class:`MeshResult`'s. Exitance of face f
      = scale · Σ_{rows on f} w / (n_photons · area_f).
    - ``overflow``: crossings tallied but not recorded (buffer full; 0 for an
      exact record); ``provenance``: JSON text (settings, key, mesh hash).
    """

    face: np.ndarray
    k: np.ndarray
    path_length: np.ndarray
    weight: np.ndarray
    face_areas: np.ndarray
    sigma_a0: float = eqx.field(static=True)
    sigma_s0: float = eqx.field(static=True)
    g: float = eqx.field(static=True)
    n_o: float = eqx.field(static=True)
    delta_n: float = eqx.field(static=True)
    n_outside: float = eqx.field(static=True)
    optic_axis: tuple = eqx.field(static=True)
    n_photons: int = eqx.field(static=True)
    scale: float = eqx.field(static=True)
    normalisation: str = eqx.field(static=True)
    overflow: int = eqx.field(static=True)
    provenance: str = eqx.field(static=True)

    @property
    def single(self):
        """(N,) bool: once-scattered crossings (k = 1)."""
        return self.k == 1

    @property
    def n_faces(self) -> int:
        return int(np.shape(self.face_areas)[0])

    @property
    def n_records(self) -> int:
        return int(np.shape(self.weight)[0])

    def save(self, path):
        return save_walk_record(path, self)


def walk_record_from_chunks(chunks, *, n_photons, scale, normalisation, face_areas, sigma_a, sigma_s, g, n_o, delta_n,
                            n_outside, optic_axis, settings, key, n_faces) -> WalkRecord:
    """Host chunks of :func:`birefjax.montecarlo.slab._run_streams` (lane
    sets in order, chunks in order) → :class:`WalkRecord`; warns when a
    buffer overflowed."""
    cat = lambda f, dt: np.concatenate([np.asarray(c[f], dt) for c in chunks]) if chunks else np.zeros(0, dt)
    wdt = np.asarray(chunks[0]["w"]).dtype if chunks else np.float32
    face, k = cat("face", np.int32), cat("k", np.int32)
    path_length, weight = cat("path_len", wdt), cat("w", wdt)
    total = int(sum(int(c["count"]) for c in chunks))
    overflow = total - weight.size
    if overflow:
        warnings.warn(
            f"record_mesh_walk: {overflow} of {total} crossings were not recorded (per-chunk buffer full); "
            "raise record= (the buffer rows) or lower chunk_photons", RuntimeWarning, stacklevel=3,
        )
    try:
        key_data = np.asarray(jax.random.key_data(key)).tolist()
    except Exception:
        key_data = np.asarray(key).tolist()
    prov = dict(format=_FORMAT, settings=settings, key=key_data, crossings=total)
    return WalkRecord(
        face=face, k=k, path_length=path_length, weight=weight, face_areas=np.asarray(face_areas, np.float64),
        sigma_a0=float(sigma_a), sigma_s0=float(sigma_s), g=float(g), n_o=float(n_o), delta_n=float(delta_n),
        n_outside=float(n_outside), optic_axis=tuple(float(a) for a in np.asarray(optic_axis, np.float64)),
        n_photons=int(n_photons), scale=float(scale), normalisation=str(normalisation), overflow=int(overflow),
        provenance=json.dumps(prov, default=str),
    )


def mesh_hash(mesh) -> str:
    """SHA-256 of a mesh's vertex (float64) and face (int64) arrays."""
    h = hashlib.sha256(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------- files
def save_walk_record(path, record: WalkRecord):
    """Write ``record`` as an ``.npz`` archive (atomic: temp file + rename)."""
    meta = {f: getattr(record, f) for f in (*_FLOATS, "n_photons", "normalisation", "overflow")}
    meta["optic_axis"] = list(record.optic_axis)
    arrays = dict(
        format=np.asarray(_FORMAT), meta=np.asarray(json.dumps(meta)), provenance=np.asarray(record.provenance),
        face=np.asarray(record.face, np.int32), k=np.asarray(record.k, np.int32),
        path_length=np.asarray(record.path_length), weight=np.asarray(record.weight),
        face_areas=np.asarray(record.face_areas, np.float64),
    )
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_walk_record(path) -> WalkRecord:
    """Read a record written by :func:`save_walk_record` (InputError naming
    the file when it is missing, unreadable or not a walk record)."""
    z = read_npz(path, "walk record")
    need = ("format", "meta", "provenance", "face", "k", "path_length", "weight", "face_areas")
    if any(n not in z for n in need) or str(z["format"]) != _FORMAT:
        raise InputError(f"not a walk record ({_FORMAT})", path=path)
    meta = json.loads(str(z["meta"]))
    n = z["weight"].shape
    if z["face"].shape != n or z["k"].shape != n or z["path_length"].shape != n:
        raise InputError("walk record: face, k, path_length and weight differ in length", path=path)
    return WalkRecord(
        face=z["face"], k=z["k"], path_length=z["path_length"], weight=z["weight"], face_areas=z["face_areas"],
        **{f: float(meta[f]) for f in _FLOATS}, optic_axis=tuple(meta["optic_axis"]),
        n_photons=int(meta["n_photons"]), normalisation=str(meta["normalisation"]), overflow=int(meta["overflow"]),
        provenance=str(z["provenance"]),
    )


def merge_walk_records(records) -> WalkRecord:
    """Records of independent runs (other keys) of one walk setting, e.g.
    chunks of a long recorded truth run one by one → one record of all their
    photons (the rows concatenated, ``n_photons`` summed)."""
    records = list(records)
    if not records:
        raise ValueError("merge_walk_records: no records")
    r0 = records[0]
    _check_compatible(records, what="merge_walk_records")
    if any(r.sigma_a0 != r0.sigma_a0 or r.sigma_s0 != r0.sigma_s0 for r in records):
        raise InputError("merge_walk_records: the records were walked at different (σa₀, σs₀); pass them as nodes instead")
    cat = lambda f: np.concatenate([np.asarray(getattr(r, f)) for r in records])
    prov = json.dumps(dict(format=_FORMAT, merged=[json.loads(r.provenance) for r in records]), default=str)
    return WalkRecord(
        face=cat("face"), k=cat("k"), path_length=cat("path_length"), weight=cat("weight"), face_areas=r0.face_areas,
        sigma_a0=r0.sigma_a0, sigma_s0=r0.sigma_s0, g=r0.g, n_o=r0.n_o, delta_n=r0.delta_n, n_outside=r0.n_outside,
        optic_axis=r0.optic_axis, n_photons=sum(r.n_photons for r in records), scale=r0.scale,
        normalisation=r0.normalisation, overflow=sum(r.overflow for r in records), provenance=prov,
    )


def _check_compatible(records, what):
    r0 = records[0]
    for r in records[1:]:
        same = (
            r.n_faces == r0.n_faces and r.g == r0.g and r.n_o == r0.n_o and r.delta_n == r0.delta_n
            and r.n_outside == r0.n_outside and r.optic_axis == r0.optic_axis and r.scale == r0.scale
            and r.normalisation == r0.normalisation
            and np.array_equal(np.asarray(r.face_areas), np.asarray(r0.face_areas))
        )
        if not same:
            raise InputError(f"{what}: the records differ in mesh, source, g or indices")
