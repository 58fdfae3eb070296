r"""Spectral bands for the image pass: band grids, dispersive media, light
spectra and the bands → linear sRGB conversion.

A spectral render is an ordinary render whose channels are wavelength bands:
the :class:`~birefjax.medium.Medium` carries per-band ``n_o``, ``delta_n``
(and σa, σs) of shape ``(bands,)``, the light's ``irradiance`` is its
spectrum sampled at the band centres, and every per-pixel term (o/e
refraction, walk-off, Fresnel split, single scattering) is evaluated per band
(:mod:`birefjax.render.single` vmaps over the channel axis). The band images
are then mapped to linear sRGB.

Colour convention (built on :func:`birefjax.color.bands_to_linear_srgb_matrix`,
CIE 1931 2°, D65, white → Y = 1): with band radiances $L_k$ rendered under a
light of band irradiances $s_k E$,

$\mathrm{rgb} = \sum_k L_k\,M_k / d_k$, $\quad d_k = D65(\lambda_k)/\overline{D65}$,

where $M$ is the reflectance matrix of ``color.py`` (which already weights
by D65) and $d$ is the D65 light spectrum of :func:`light_spectrum`
(mean 1 over the bands). So a white Lambertian-like response under the D65
light ($L_k = d_k$) gives the sRGB white, and an equal-energy light
($s_k$ = const, scaled to Y = 1) looks slightly warm, as it should.

Host-side helpers (numpy, colour-science) build grids and matrices once;
:func:`dispersive_medium` (jnp, differentiable in the medium's values) lives in
:mod:`birefjax.materials.dispersion` and is re-exported here.
"""

import warnings

import numpy as np

from ..materials.dispersion import DISPERSION_MODES, dispersive_medium

__all__ = [
    "DISPERSION_MODES",
    "LIGHT_SPECTRA",
    "RGB_PRIMARY_WAVELENGTHS_NM",
    "band_wavelengths",
    "band_label",
    "bands_to_srgb",
    "bands_to_srgb_matrix",
    "dispersive_medium",
    "light_spectrum",
    "rgb_to_bands_radiance",
    "rgb_values_to_bands",
]

LIGHT_SPECTRA = ("d65", "equal_energy")
# Nominal wavelengths of the R, G, B channels (nm) used to spread 3-valued
# (RGB) coefficients over bands: the same values as the speed/accuracy
# study's RGB model (experiments/speed_accuracy.py, rgb_wavelengths_nm).
RGB_PRIMARY_WAVELENGTHS_NM = (612.0, 549.0, 465.0)


def band_wavelengths(n_bands: int, range_nm=(400.0, 700.0)) -> np.ndarray:
    """``(n_bands,)`` evenly spaced band centres in nm, both ends included
    (the sampling :mod:`birefjax.color` integrates over). ``n_bands ≥ 6``:
    colour-science aligns the CMFs with a Sprague interpolant that needs at
    least six samples."""
    lo, hi = (float(v) for v in range_nm)
    if n_bands < 6:
        raise ValueError(f"need at least 6 bands for the colour conversion, got {n_bands}")
    if not hi > lo:
        raise ValueError(f"range_nm must be increasing, got {range_nm}")
    return np.linspace(lo, hi, int(n_bands))


def band_label(wavelength_nm) -> str:
    """EXR channel name of one band's total: ``"spectral.443nm"`` (band
    centre rounded to the nearest nm, so that the name has a single layer
    dot; the exact centres go in the file's attributes)."""
    return f"spectral.{int(round(float(wavelength_nm)))}nm"


def _d65_relative(wl):
    import colour

    d65 = colour.SDS_ILLUMINANTS["D65"]
    v = np.asarray(d65[np.asarray(wl, dtype=float)], dtype=float)
    return v / v.mean()


def bands_to_srgb_matrix(wavelengths_nm) -> np.ndarray:
    """``(bands, 3)``: linear sRGB = band radiance @ this, for band radiances
    rendered under the light spectra of :func:`light_spectrum` (the rows of
    ``color.bands_to_linear_srgb_matrix`` divided by the relative D65 value
    of each band; see the module docstring)."""
    from ..color import bands_to_linear_srgb_matrix

    wl = np.asarray(wavelengths_nm, dtype=float)
    return bands_to_linear_srgb_matrix(wl) / _d65_relative(wl)[:, None]


def light_spectrum(wavelengths_nm, kind: str = "d65") -> np.ndarray:
    """``(bands,)`` light irradiance per band, normalised so that a perfect
    white under it has luminance Y = 1 through :func:`bands_to_srgb_matrix`.

    ``"d65"``: CIE D65 (colour-science) at the band centres (mean 1; white →
    sRGB (1, 1, 1) up to the band quadrature). ``"equal_energy"``: a constant
    spectrum (CIE illuminant E), scaled to Y = 1."""
    from ..color import bands_to_xyz_matrix

    wl = np.asarray(wavelengths_nm, dtype=float)
    d = _d65_relative(wl)
    if kind == "d65":
        return d
    if kind == "equal_energy":
        y = bands_to_xyz_matrix(wl)[:, 1] / d  # luminance of unit radiance per band
        return np.full(wl.shape, 1.0 / y.sum())
    raise ValueError(f"light spectrum must be one of {LIGHT_SPECTRA}, got {kind!r}")


def bands_to_srgb(images, wavelengths_nm) -> np.ndarray:
    """``(..., bands)`` band radiances → ``(..., 3)`` linear sRGB (numpy,
    float32 out; host side, for EXR channels and PNG previews)."""
    M = bands_to_srgb_matrix(wavelengths_nm)
    a = np.asarray(images, dtype=np.float64)
    return (a @ M).astype(np.float32)


def rgb_values_to_bands(values, wavelengths_nm, primaries_nm=RGB_PRIMARY_WAVELENGTHS_NM) -> np.ndarray:
    """Spread per-channel coefficients given as 1 value (grey) or 3 (R, G, B)
    over bands: 3 values are taken as samples at ``primaries_nm`` (R, G, B)
    and interpolated linearly in λ, held constant beyond the outer primaries
    (``np.interp``). For σa, σs given in RGB; a modelling choice, not a
    spectral recovery."""
    v = np.asarray(values, dtype=float).reshape(-1)
    wl = np.asarray(wavelengths_nm, dtype=float)
    if v.size == 1:
        return np.full(wl.shape, v[0])
    if v.size == wl.size:
        return v
    if v.size == 3:
        p = np.asarray(primaries_nm, dtype=float)
        order = np.argsort(p)
        return np.interp(wl, p[order], v[order])
    raise ValueError(f"give 1, 3 (RGB) or {wl.size} (one per band) values, got {v.size}")


def rgb_to_bands_radiance(rgb, wavelengths_nm) -> np.ndarray:
    """An environment radiance given in linear sRGB → band radiances that map
    back to about the same sRGB through :func:`bands_to_srgb_matrix`: the
    Mallett & Yuksel (2019) reflectance basis (``color.rgb_to_bands_matrix``)
    lit by the D65 spectrum of :func:`light_spectrum`."""
    from ..color import rgb_to_bands_matrix

    wl = np.asarray(wavelengths_nm, dtype=float)
    refl = np.asarray(rgb, dtype=float).reshape(-1)
    if refl.size == 1:
        refl = np.repeat(refl, 3)
    with warnings.catch_warnings():  # colour: the basis is resampled to the band grid
        warnings.simplefilter("ignore")
        basis = rgb_to_bands_matrix(wl)
    return (refl @ basis) * _d65_relative(wl)
