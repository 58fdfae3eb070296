"""Mesh Monte Carlo in independent chunks: save, load and merge
:class:`birefjax.montecarlo.MeshResult` s (a long ground-truth run that can
stop and resume).

Chunk ``i`` is :func:`simulate_mesh` with the key ``fold_in(key, i)`` on its
own photons, so chunks are independent samples. Merging N chunks of
``n_i`` photons: every tally is a mean over photons, so the merged value is
``Σ n_i v_i / Σ n_i`` and its standard error ``√(Σ (n_i e_i)²) / Σ n_i``
(independent chunks: the variance of a weighted sum of independent means).
"""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from .mesh import MeshResult

__all__ = ["merge_mesh_results", "save_mesh_result", "load_mesh_result", "chunk_digest", "run_in_chunks"]

_STATIC = ("n_photons", "source", "normalisation", "iterations")
# fields with a standard error: value field → its error field
_ERRORS = {
    "incident": "incident_stderr", "total_reflectance": "total_reflectance_stderr", "specular": "specular_stderr",
    "absorbed": "absorbed_stderr", "single_reflectance": "single_reflectance_stderr",
    "profile_values": "profile_errors", "single_profile_values": "single_profile_errors",
    "face_exitance": "face_exitance_errors", "single_face_exitance": "single_face_exitance_errors",
}
_MEANS = ("lost", "leaked", "roulette_net")  # per-photon means without an error
_SAME = ("r_edges", "face_areas", "entry_point")  # equal in every chunk


def merge_mesh_results(results) -> MeshResult:
    """One :class:`MeshResult` from independent chunks of the same setting
    (weighted by their photon counts; see the module docstring)."""
    results = list(results)
    if not results:
        raise ValueError("merge_mesh_results: no chunks")
    r0 = results[0]
    n = np.array([r.n_photons for r in results], np.float64)
    total = float(n.sum())
    out = {}
    for v, e in _ERRORS.items():
        out[v] = sum(ni * np.asarray(getattr(r, v), np.float64) for ni, r in zip(n, results, strict=True)) / total
        out[e] = np.sqrt(sum((ni * np.asarray(getattr(r, e), np.float64)) ** 2 for ni, r in zip(n, results, strict=True))) / total
    for v in _MEANS:
        out[v] = np.float64(sum(ni * float(getattr(r, v)) for ni, r in zip(n, results, strict=True)) / total)
    for v in _SAME:
        out[v] = getattr(r0, v)
    return MeshResult(n_photons=int(total), source=r0.source, normalisation=r0.normalisation,
                      iterations=int(sum(r.iterations for r in results)), **out)


def save_mesh_result(path, r: MeshResult):
    """Write ``r`` to ``path`` (.npz, written to a temporary name and renamed:
    a chunk file is complete or absent)."""
    path = Path(path)
    arrays = {f.name: np.asarray(getattr(r, f.name)) for f in dataclasses.fields(r)
              if f.name not in _STATIC and getattr(r, f.name) is not None}
    meta = {k: getattr(r, k) for k in _STATIC}
    tmp = path.with_name(path.name + ".partial.npz")
    np.savez(tmp, _meta=json.dumps(meta), **arrays)
    tmp.replace(path)


def load_mesh_result(path) -> MeshResult:
    """A :class:`MeshResult` written by :func:`save_mesh_result`."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["_meta"]))
        fields = {f.name: (z[f.name] if f.name in z.files else None) for f in dataclasses.fields(MeshResult) if f.name not in _STATIC}
    for k in ("incident", "incident_stderr", "total_reflectance", "total_reflectance_stderr", "specular", "specular_stderr",
              "absorbed", "absorbed_stderr", "single_reflectance", "single_reflectance_stderr", *_MEANS):
        fields[k] = np.float64(fields[k])
    return MeshResult(**meta, **fields)


def chunk_digest(settings: dict) -> str:
    """12 hex digits naming a chunk setting (JSON of ``settings``)."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:12]


def run_in_chunks(run_chunk, key, n_photons: int, chunk_photons: int, folder, stem: str, log=print):
    """``n_photons`` (rounded up to whole chunks) as chunks of ``chunk_photons``:
    chunk ``i`` is ``run_chunk(fold_in(key, i), chunk_photons)``, saved as
    ``folder/stem-iiiii.npz`` when it completes; chunks already in the folder
    are loaded, not rerun (so a stopped run resumes, and a larger target adds
    chunks). Returns ``(merged result, chunks run now, chunks loaded)``."""
    import jax

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    n_chunks = -(-int(n_photons) // int(chunk_photons))
    parts, ran, loaded = [], 0, 0
    for i in range(n_chunks):
        path = folder / f"{stem}-{i:05d}.npz"
        if path.exists():
            parts.append(load_mesh_result(path))
            loaded += 1
            continue
        r = run_chunk(jax.random.fold_in(key, i), int(chunk_photons))
        save_mesh_result(path, r)
        parts.append(r)
        ran += 1
        log(f"chunk {i + 1}/{n_chunks} of {stem} written ({(i + 1) * chunk_photons} photons)")
    return merge_mesh_results(parts), ran, loaded
