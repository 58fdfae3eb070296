"""Spectral bands → CIE XYZ → linear sRGB → display sRGB, and colour differences.

Matrices are built once with colour-science in numpy (CIE 1931 2° observer,
D65 illuminant, sRGB primaries), outside any jitted code, and applied as plain
arrays (``spectra @ M``), so rendering code stays pure JAX. colour is imported
lazily (only when a matrix is built).

Colour difference: :func:`delta_e_ab` is CIE 1976 ΔE*ab, the Euclidean
distance in CIELAB (CIE 15:2004 §8.2.1; :func:`xyz_to_lab`, colour-science's
``XYZ_to_Lab`` with the CIE 1931 2° D65 white point).

Convention: band values are reflectance-like factors sampled at evenly spaced
band centres; XYZ is normalised so a perfect white (all bands 1) has Y = 1.
The band grid is used as is (CMFs and illuminant aligned to it, no
extrapolation outside the bands), i.e. ``colour.msds_to_XYZ(..., method=
"Integration", shape=...)`` (colour-science; CIE 15:2004 tristimulus integration).
"""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "band_shape",
    "bands_to_xyz_matrix",
    "bands_to_linear_srgb_matrix",
    "xyz_to_linear_srgb_matrix",
    "rgb_to_bands_matrix",
    "srgb_encode",
    "srgb_decode",
    "spectral_to_srgb",
    "xyz_to_lab",
    "delta_e_ab",
]

_CMFS = "CIE 1931 2 Degree Standard Observer"


def band_shape(wavelengths_nm):
    """``colour.SpectralShape`` of evenly spaced band centres (nm)."""
    import colour

    w = np.asarray(wavelengths_nm, dtype=float)
    if w.ndim != 1 or w.size < 2:
        raise ValueError("need at least two band centres")
    step = np.diff(w)
    if not np.allclose(step, step[0]):
        raise ValueError("band centres must be evenly spaced")
    return colour.SpectralShape(float(w[0]), float(w[-1]), float(step[0]))


@functools.lru_cache(maxsize=32)
def _xyz_matrix(start, end, interval):
    import colour

    shape = colour.SpectralShape(start, end, interval)
    n = len(shape.wavelengths)
    cmfs = colour.MSDS_CMFS[_CMFS]
    d65 = colour.SDS_ILLUMINANTS["D65"]
    # XYZ of each unit band (linear in the spectrum): rows of W
    eye = np.eye(n).reshape(n, 1, n)
    with warnings.catch_warnings():  # colour warns that it aligns D65 to the grid
        warnings.simplefilter("ignore")
        W = colour.msds_to_XYZ(eye, cmfs, d65, method="Integration", shape=shape).reshape(n, 3) / 100.0
    return W


def bands_to_xyz_matrix(wavelengths_nm) -> np.ndarray:
    """``(bands, 3)`` numpy matrix W with ``XYZ = spectrum @ W`` (D65, CIE 1931 2°,
    white → Y = 1)."""
    s = band_shape(wavelengths_nm)
    return _xyz_matrix(s.start, s.end, s.interval).copy()


def xyz_to_linear_srgb_matrix() -> np.ndarray:
    """``(3, 3)`` numpy matrix with ``rgb = xyz @ M`` (IEC 61966-2-1 sRGB, D65;
    transpose of colour's ``matrix_XYZ_to_RGB``)."""
    import colour

    return np.asarray(colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB, dtype=float).T.copy()


def bands_to_linear_srgb_matrix(wavelengths_nm) -> np.ndarray:
    """``(bands, 3)`` numpy matrix: ``linear_srgb = spectrum @ M``."""
    return bands_to_xyz_matrix(wavelengths_nm) @ xyz_to_linear_srgb_matrix()


def rgb_to_bands_matrix(wavelengths_nm) -> np.ndarray:
    """``(3, bands)`` numpy matrix: a linear sRGB albedo → band reflectances via
    the Mallett & Yuksel (2019) basis (linear, bounded in [0, 1] for in-gamut
    RGB; colour's ``MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019``)."""
    import colour

    basis = colour.recovery.MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019.copy().align(band_shape(wavelengths_nm))
    return np.asarray(basis.values, dtype=float).T.copy()


def _namespace(x):
    """numpy for host arrays and Python numbers, ``jax.numpy`` for JAX arrays
    (tracers included), so the one transfer function serves previews in exact
    float64 and jitted/differentiated pipelines alike."""
    return jnp if isinstance(x, jax.Array) else np


def srgb_encode(linear):
    r"""sRGB transfer function (IEC 61966-2-1:1999, the display encoding; the
    same curve as ``colour.cctf_encoding(x, function="sRGB")``):

    $V = 12.92\,L$ for $L \le 0.0031308$, else $V = 1.055\,L^{1/2.4} - 0.055$.

    Negative inputs are clipped to 0; values above 1 are encoded, not clipped
    (8-bit writers clip, :func:`birefjax.io.write_png`). A JAX array in gives a
    JAX array of its dtype (finite gradient at 0, double-where); a numpy array or
    Python number gives numpy. This is the project's only sRGB encoder
    (``birefjax.io.srgb_encode`` is this function).
    """
    xp = _namespace(linear)
    x = xp.maximum(xp.asarray(linear), 0)
    hi = x > 0.0031308
    x_hi = xp.where(hi, x, xp.ones_like(x))
    return xp.where(hi, 1.055 * x_hi ** (1 / 2.4) - 0.055, 12.92 * x)


def srgb_decode(encoded):
    r"""Inverse of :func:`srgb_encode` (display sRGB → linear, IEC 61966-2-1):
    $L = V / 12.92$ for $V \le 0.04045$, else $((V + 0.055)/1.055)^{2.4}$.
    Same namespace rule as :func:`srgb_encode`."""
    xp = _namespace(encoded)
    v = xp.maximum(xp.asarray(encoded), 0)
    hi = v > 0.04045
    v_hi = xp.where(hi, v, xp.ones_like(v))
    return xp.where(hi, ((v_hi + 0.055) / 1.055) ** 2.4, v / 12.92)


def spectral_to_srgb(spectra, matrix, *, display=True):
    """Apply a precomputed ``(bands, 3)`` matrix (from
    :func:`bands_to_linear_srgb_matrix`, passed as an array) to ``(..., bands)``
    spectra; ``display=True`` also applies the sRGB transfer function."""
    spectra = jnp.asarray(spectra)
    M = jnp.asarray(matrix, dtype=spectra.dtype)
    rgb = jnp.matmul(spectra, M, precision="highest")
    return srgb_encode(rgb) if display else rgb


def xyz_to_lab(xyz, *, white_y: float = 1.0) -> np.ndarray:
    r"""CIE XYZ → CIELAB (``(..., 3)`` numpy), the XYZ first divided by
    ``white_y`` (the luminance taken as L* = 100) and clipped at 0:
    $L^* = 116 f(Y/Y_n) - 16$, $a^* = 500 (f(X/X_n) - f(Y/Y_n))$,
    $b^* = 200 (f(Y/Y_n) - f(Z/Z_n))$ with the D65 white $(X_n, Y_n, Z_n)$
    of the CIE 1931 2° observer (colour-science ``XYZ_to_Lab``)."""
    import colour

    return colour.XYZ_to_Lab(np.clip(np.asarray(xyz) / white_y, 0, None))


def delta_e_ab(xyz_1, xyz_2, *, white_y: float = 1.0) -> np.ndarray:
    r"""CIE 1976 colour difference $\Delta E^*_{ab} = \lVert \mathrm{Lab}_1 -
    \mathrm{Lab}_2 \rVert$ of two ``(..., 3)`` XYZ arrays (numpy, ``(...)``
    out) through :func:`xyz_to_lab` with the same ``white_y``. ΔE*ab ≈ 2.3
    is a just-noticeable difference (Sharma 2003, *Digital Color Imaging
    Handbook*, ch. 1)."""
    return np.linalg.norm(xyz_to_lab(xyz_1, white_y=white_y) - xyz_to_lab(xyz_2, white_y=white_y), axis=-1)
