"""Radial reflectance profiles: loading, validation, synthetic data.

File formats (units are part of the column names; a file without them is
refused rather than guessed):

- CSV with a header line ``r_mm, R_per_mm2[, sigma_per_mm2]`` (``sigma`` is
  accepted for the last one); ``#`` lines are comments.
- ``.npz`` with arrays ``r_mm``, ``R_per_mm2`` and optionally ``sigma_per_mm2``.
- a beam-spot image (EXR, PNG, TIFF) through its radial average
  (:mod:`birefjax.fit.spot_image`: ``load_beam_spot``, ``radial_average``).

Every defect raises :class:`~birefjax.errors.InputError` naming the file and
the problem (the CLI prints it as one line and exits with code 2).
"""

import dataclasses
from pathlib import Path

import numpy as np

from birefjax.errors import InputError

R_COL, R_UNIT_COL, SIGMA_COLS = "r_mm", "R_per_mm2", ("sigma_per_mm2", "sigma")


@dataclasses.dataclass(frozen=True)
class Profile:
    """A validated radial profile: r (mm, sorted, ≥ 0), R (mm⁻²), σ (mm⁻² or None)."""

    r_mm: np.ndarray
    R: np.ndarray
    sigma: np.ndarray | None = None
    source: str | None = None


def validate_profile(r_mm, R, sigma=None, *, path=None, min_points: int = 3) -> Profile:
    """Check a profile and return it as float64 numpy arrays.

    Refused: mismatched lengths, fewer than ``min_points`` points, NaN/Inf,
    negative or unsorted (or repeated) r, σ ≤ 0, an all-zero profile.
    Negative R values (noise) are allowed when σ is given.
    """

    def arr(v, what):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{what} is not numeric", path=path) from None
        if a.ndim != 1:
            raise InputError(f"{what} must be 1-D, got shape {a.shape}", path=path)
        return a

    r = arr(r_mm, "r_mm")
    y = arr(R, "R")
    if r.shape != y.shape:
        raise InputError(f"mismatched lengths: {r.size} radii but {y.size} values of R", path=path)
    s = None
    if sigma is not None:
        s = arr(sigma, "sigma")
        if s.shape != y.shape:
            raise InputError(f"mismatched lengths: {y.size} values of R but {s.size} of sigma", path=path)
    if r.size < min_points:
        raise InputError(f"only {r.size} points; at least {min_points} are needed", path=path)
    for name, a in (("r_mm", r), ("R", y), ("sigma", s)):
        if a is not None and not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.isfinite(a))[0])
            raise InputError(f"{name} has a non-finite value ({a[i]}) at point {i + 1} (counting from 1)", path=path)
    if np.any(r < 0):
        i = int(np.flatnonzero(r < 0)[0])
        raise InputError(f"negative radius r_mm = {r[i]} at point {i + 1} (counting from 1)", path=path)
    d = np.diff(r)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        raise InputError(f"r_mm must be strictly increasing (point {i + 1}, counting from 1: {r[i]} after {r[i - 1]})", path=path)
    if s is not None and np.any(s <= 0):
        i = int(np.flatnonzero(s <= 0)[0])
        raise InputError(f"sigma must be > 0 (point {i + 1}, counting from 1: {s[i]})", path=path)
    if s is None and np.any(y < 0):
        i = int(np.flatnonzero(y < 0)[0])
        raise InputError(f"negative R = {y[i]} at point {i + 1} (counting from 1) without sigma (give a sigma column)", path=path)
    if not np.any(y != 0):
        raise InputError("R is zero everywhere", path=path)
    return Profile(r, y, s, None if path is None else str(path))


def _read_csv(path: Path) -> Profile:
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", path=path) from None
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if not lines:
        raise InputError("empty file", path=path)
    header = [h.strip().strip('"') for h in lines[0].split(",")]
    if R_COL not in header or R_UNIT_COL not in header:
        first = lines[0][:60]
        raise InputError(
            f"missing header with units: expected columns '{R_COL}, {R_UNIT_COL}[, sigma_per_mm2]', got {first!r}",
            path=path,
        )
    ir, iy = header.index(R_COL), header.index(R_UNIT_COL)
    isg = next((header.index(c) for c in SIGMA_COLS if c in header), None)
    rows = []
    for k, ln in enumerate(lines[1:], start=2):
        parts = [p.strip() for p in ln.split(",")]
        if len(parts) != len(header):
            raise InputError(f"line {k}: {len(parts)} fields, header has {len(header)}", path=path)
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise InputError(f"line {k}: not a number in {ln[:60]!r}", path=path) from None
    if not rows:
        raise InputError("header but no data rows", path=path)
    a = np.asarray(rows)
    return validate_profile(a[:, ir], a[:, iy], None if isg is None else a[:, isg], path=path)


def _read_npz(path: Path) -> Profile:
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read .npz ({e})", path=path) from None
    with z:
        keys = set(z.files)
        if R_COL not in keys or R_UNIT_COL not in keys:
            raise InputError(f"missing arrays with units: need '{R_COL}' and '{R_UNIT_COL}', found {sorted(keys)}", path=path)
        sk = next((c for c in SIGMA_COLS if c in keys), None)
        return validate_profile(z[R_COL], z[R_UNIT_COL], None if sk is None else z[sk], path=path)


def load_profile(path) -> Profile:
    """Read and validate a radial profile from a CSV or ``.npz`` file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("profile file not found", path=path)
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        return _read_csv(path)
    if suffix == ".npz":
        return _read_npz(path)
    raise InputError(f"unsupported profile format {suffix!r} (use .csv or .npz)", path=path)


def save_profile_csv(path, profile: Profile):
    """Write a profile as CSV with the unit header :func:`load_profile` reads."""
    cols = [profile.r_mm, profile.R] + ([profile.sigma] if profile.sigma is not None else [])
    head = f"{R_COL},{R_UNIT_COL}" + (",sigma_per_mm2" if profile.sigma is not None else "")
    body = "\n".join(",".join(f"{v:.10g}" for v in row) for row in zip(*cols, strict=True))
    from ..atomic import atomic_write_text

    atomic_write_text(path, head + "\n" + body + "\n")


def synthetic_profile(key, model, params: dict, r_mm, *, noise: str = "gaussian",
                      rel_sigma: float = 0.05, photons: float = 1e6):
    """Synthetic noisy profile from any forward model (jnp, vmappable over keys).

    - ``noise="gaussian"``: y = f(1 + ε·rel_sigma), σ = rel_sigma·f (true σ).
    - ``noise="poisson"``: N photons (per-incident-photon profile f in mm⁻²):
      counts ~ Poisson(f·A·N) in the annulus of area A = 2πr·Δr around each r
      (Δr from the grid spacing), y = counts/(A·N), σ = √max(counts, 1)/(A·N).
    - ``noise="none"``: y = f, σ = rel_sigma·f.

    Parameters missing from ``params`` take the model's defaults (e.g. g = 0,
    η = 1.3). **Returns:** ``(y, sigma)``.
    """
    import jax
    import jax.numpy as jnp

    from .models import get_model

    model = get_model(model)
    r = jnp.asarray(r_mm)
    f = model.fn({**model.defaults, **params}, r)  # parameters not given take the model's defaults
    if noise == "none":
        return f, rel_sigma * f
    if noise == "gaussian":
        eps = jax.random.normal(key, f.shape, f.dtype)
        return f * (1 + rel_sigma * eps), rel_sigma * f
    if noise == "poisson":
        dr = jnp.gradient(r)
        area = 2 * jnp.pi * r * dr
        lam = f * area * photons
        counts = jax.random.poisson(key, lam, f.shape).astype(f.dtype)
        scale = area * photons
        return counts / scale, jnp.sqrt(jnp.maximum(counts, 1.0)) / scale
    raise InputError(f"unknown noise model {noise!r} (gaussian, poisson, none)", key="noise")
