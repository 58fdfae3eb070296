"""Measured beam-spot images → calibrated maps with per-pixel σ and a mask (NumPy only).

A camera frame of the spot (EXR, 8/16-bit PNG or TIFF, :func:`birefjax.io.read_image`)
becomes a :class:`BeamSpot`: the map R(x, y) on pixel centres in mm around the
beam-entry point, its per-pixel σ and the pixels to leave out. The steps, in order:

1. **dark frame**: s = v − D − d₀, with v the stored value, D a dark/background
   frame of the same size (optional) and d₀ a constant black level (file units);
2. **saturation**: a pixel whose stored value v ≥ v_sat (or whose dark frame
   value D ≥ v_sat: a hot pixel) is masked; v_sat defaults to the file's full
   scale (2^bits − 1 for integer files, none for float data);
3. **noise model** (σ of s, file units):
   - ``"poisson"``: G counts per file unit (e.g. photo-electrons per ADU, the
     camera's conversion gain), the stored value counts N = G s Poisson events,
     so σ² = max(G s, 1)/G² + σ_read² (Janesick, *Photon Transfer*, SPIE 2007,
     ch. 4: shot noise var(N) = N; the floor of one count as in
     :func:`birefjax.fit.beam_spot.synthetic_beam_spot`);
   - ``"sigma"``: a given constant σ per pixel;
   - ``"channel"``: per-pixel σ from the file's ``sigma`` channel (EXR);
4. **beam-entry point**: given (column, row, 0-based pixel centres) or the
   intensity centroid x̄ = Σ x s / Σ s over the unmasked pixels with
   s ≥ t · max s (the threshold t keeps the noise floor of the image edges
   out). The centroid is the entry point only for a spot symmetric about it
   (normal incidence, axis along the normal); at oblique incidence the
   diffuse halo and the e-spot shift it downstream: give the point then;
5. **coordinates**: x = (col − col₀) p, y = (row − row₀) p with p the pixel
   size (mm per pixel; given, or the file attribute ``pixel_size_mm``); the
   row index grows with y (row 0 at the top of the file: y points down in a
   viewer); optional crop to |x|, |y| ≤ h around the entry point and k × k
   binning (the mean of k² pixels, σ_bin = √(Σσ²)/k², a bin with a masked
   pixel is masked);
6. **units**: R = s / scale, σ_R = σ / scale, with ``scale`` the file units per
   mm⁻² of the model (1 for a map already in mm⁻² per unit incident power; a
   beam-spot fit can leave it at 1 and fit ``power`` instead).

:class:`SpotImageConfig` is the ``[data]`` section the fitting experiments
share; :func:`load_spot_image` applies it.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np

from birefjax.config import param
from birefjax.errors import InputError
from birefjax.io import is_image_path

from .data import validate_profile

NOISE_MODELS = ("poisson", "sigma", "channel")


@dataclasses.dataclass(frozen=True)
class BeamSpot:
    """A 2D reflectance map (H, W) with pixel centres x_mm (W,), y_mm (H,).

    ``image`` in mm⁻² (per unit incident power ÷ ``scale``), ``sigma`` its
    per-pixel σ (or ``None``), ``mask`` True where a pixel is used (``None``:
    every pixel), ``meta`` how the map was made (entry point, pixel size,
    saturation, noise model, files)."""

    image: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    sigma: np.ndarray | None = None
    source: str | None = None
    mask: np.ndarray | None = None
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def usable(self) -> np.ndarray:
        """Bool (H, W): the pixels a fit uses."""
        return np.ones(self.image.shape, bool) if self.mask is None else self.mask


def _channel(img, channel, path):
    chans = img.channels
    names = [n for n in chans if n != "sigma"]
    if channel is None:
        channel = names[0] if len(names) == 1 else next((c for c in ("Y", "R") if c in chans), None)
        colour = [c for c in ("R", "G", "B") if c in chans]
        if channel == "R" and len(colour) > 1 and any(not np.array_equal(chans[c], chans["R"]) for c in colour):
            # a colour image: taking R silently would fit one colour of it as if it were the intensity
            raise InputError(f"a colour image ({', '.join(colour)} differ) and no Y channel: give the channel "
                             "to fit (e.g. channel = \"G\"), or store one intensity channel", path=path)
        if channel is None:
            raise InputError(f"several channels and none is Y or R: give the channel ({', '.join(sorted(chans))})", path=path)
    if channel not in chans:
        raise InputError(f"channel {channel!r} not found; channels: {', '.join(sorted(chans))}", path=path)
    a = chans[channel]
    if not np.all(np.isfinite(a)):
        raise InputError(f"channel {channel!r} has non-finite pixels", path=path)
    return channel, a


def intensity_centroid(signal, usable=None, *, threshold: float = 0.5) -> tuple[float, float]:
    """(column, row) centroid Σ i s / Σ s over the pixels with s ≥ ``threshold`` · max s
    (and ``usable``); raises InputError when no pixel carries signal."""
    s = np.asarray(signal, np.float64)
    ok = np.ones(s.shape, bool) if usable is None else np.asarray(usable, bool)
    peak = s[ok].max() if ok.any() else 0.0
    if not peak > 0:
        raise InputError("no pixel above the dark level: cannot find the beam-entry point (give it)")
    w = np.where(ok & (s >= threshold * peak), s, 0.0)
    rows, cols = np.indices(s.shape)
    tot = w.sum()
    return float((w * cols).sum() / tot), float((w * rows).sum() / tot)


def _pixel_size(value, attrs, path) -> float:
    if value is None:
        value = attrs.get("pixel_size_mm")
    try:
        px = float(value)
    except (TypeError, ValueError):
        raise InputError("missing pixel size: give pixel_size_mm or store the attribute 'pixel_size_mm' in the file",
                         path=path) from None
    if not (px > 0 and math.isfinite(px)):
        raise InputError(f"pixel_size_mm must be finite and > 0, got {px}", path=path)
    return px


def _bin(a, k, how):
    h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    b = a[:h, :w].reshape(h // k, k, w // k, k)
    if how == "mean":
        return b.mean(axis=(1, 3))
    if how == "quadrature":
        return np.sqrt((b**2).sum(axis=(1, 3))) / k**2
    return b.all(axis=(1, 3))


def calibrate_frame(raw, dark=None, *, dark_level: float = 0.0, saturation: float | None = None, noise: str | None = None,
                    gain: float | None = None, read_noise: float = 0.0, sigma: float | None = None, sigma_channel=None,
                    path=None):
    """Steps 1–3 of the module docstring for one frame of any shape (a
    channel ``(H, W)`` or all channels ``(H, W, ch)``): dark subtraction,
    saturation mask, noise model. The beam-spot loader and the image fit
    (:func:`birefjax.fit.fit_image` with a :class:`birefjax.fit.image.DetectorNoise`)
    share it.

    ``raw``: stored values (file units); ``dark``: a dark frame (broadcast to
    ``raw``) or None; ``saturation``: stored level at or above which a pixel
    (or its dark value) is masked, None for none; ``noise``: ``"poisson"``,
    ``"sigma"``, ``"channel"`` (σ = ``sigma_channel``) or None, picked from
    what is given as in :func:`load_beam_spot`. Returns ``(signal, usable, σ
    or None, saturation, noise)``; every defect raises
    :class:`~birefjax.errors.InputError` naming ``path``."""
    raw = np.asarray(raw)
    dark_arr = np.zeros_like(raw) if dark is None else np.broadcast_to(np.asarray(dark), raw.shape)
    signal = raw - dark_arr - float(dark_level)
    if not np.any(signal > 0):
        what = "the image is 0 everywhere" if not np.any(raw) else (
            f"the image minus the dark frame and dark_level = {float(dark_level):g} is <= 0 everywhere "
            f"(values {float(raw.min()):g} to {float(raw.max()):g})")
        raise InputError(f"no pixel above the dark level: {what}; check the file, the channel, dark and dark_level",
                         path=path)

    sat = saturation
    usable = np.ones(raw.shape, bool) if sat is None else (raw < sat) & (dark_arr < sat)

    noise = noise or ("poisson" if gain is not None else "sigma" if sigma is not None
                      else "channel" if sigma_channel is not None else None)
    if noise is not None and noise not in NOISE_MODELS:
        raise InputError(f"unknown noise model {noise!r} ({', '.join(NOISE_MODELS)})", path=path)
    if noise == "poisson":
        if gain is None or not (float(gain) > 0 and math.isfinite(float(gain))):
            raise InputError(f"the Poisson noise model needs gain > 0 (counts per file unit), got {gain}", path=path)
        g = float(gain)
        err = np.sqrt(np.maximum(g * signal, 1.0) / g**2 + float(read_noise) ** 2)
    elif noise == "sigma":
        if sigma is None or not (float(sigma) > 0 and math.isfinite(float(sigma))):
            raise InputError(f"the constant-sigma noise model needs sigma > 0, got {sigma}", path=path)
        err = np.full(raw.shape, float(sigma))
    elif noise == "channel":
        if sigma_channel is None:
            raise InputError("noise model 'channel' needs a 'sigma' channel in the file", path=path)
        err = np.asarray(sigma_channel, np.float64)
        if not np.all(np.isfinite(err) & (err > 0)):
            raise InputError("channel 'sigma' must be finite and > 0", path=path)
    else:
        err = None

    return signal, usable, err, sat, noise


def load_beam_spot(path, *, channel: str | None = None, pixel_size_mm: float | None = None, center_px=None,
                   dark=None, dark_level: float = 0.0, saturation: float | None = None, noise: str | None = None,
                   gain: float | None = None, read_noise: float = 0.0, sigma: float | None = None, scale: float = 1.0,
                   crop_half_width_mm: float | None = None, binning: int = 1, centroid_threshold: float = 0.5) -> BeamSpot:
    """Read a beam-spot image (EXR, PNG, TIFF) into a calibrated :class:`BeamSpot`
    (steps in the module docstring).

    **Arguments:**

    - ``channel``: the channel used (default the only one, else ``Y`` or ``R``).
    - ``pixel_size_mm``: mm per pixel (default the file attribute ``pixel_size_mm``).
    - ``center_px``: the beam-entry point: ``None`` the image centre,
      ``"centroid"`` the intensity centroid (``centroid_threshold`` t), or
      ``(column, row)`` in pixels of the file.
    - ``dark``: a dark/background frame file (same size, same channel name if
      it has it) or an array; ``dark_level``: a constant subtracted as well.
    - ``saturation``: stored level at or above which a pixel is masked
      (``None``: the file's full scale; ``math.inf``: no masking).
    - ``noise``: ``"poisson"`` (``gain`` counts per file unit, ``read_noise``
      σ in file units in quadrature), ``"sigma"`` (constant ``sigma``),
      ``"channel"`` (the ``sigma`` channel); ``None`` picks from what is given
      (gain → poisson, sigma → sigma, a sigma channel → channel, else no σ).
    - ``scale``: file units per mm⁻²; ``crop_half_width_mm``, ``binning``.

    Every defect raises :class:`~birefjax.errors.InputError` naming the file.
    """
    from birefjax.io import read_image

    path = Path(path)
    img = read_image(path)
    name, raw = _channel(img, channel, path)
    px = _pixel_size(pixel_size_mm, img.attributes, path)
    if not (math.isfinite(float(scale)) and float(scale) > 0):
        raise InputError(f"scale must be finite and > 0, got {scale}", path=path)
    dark_src = None
    if dark is None:
        dark_arr = np.zeros_like(raw)
    elif isinstance(dark, str | Path):
        dark_src = str(dark)
        dimg = read_image(dark)
        _, dark_arr = _channel(dimg, name if name in dimg.channels else None, dark)
        if dark_arr.shape != raw.shape:
            raise InputError(f"dark frame is {dark_arr.shape[1]}x{dark_arr.shape[0]} px, the image "
                             f"{path.name} is {raw.shape[1]}x{raw.shape[0]}", path=dark)
    else:
        dark_arr = np.broadcast_to(np.asarray(dark, np.float64), raw.shape)
    signal, usable, err, sat, noise = calibrate_frame(
        raw, dark_arr, dark_level=dark_level, saturation=img.full_scale if saturation is None else float(saturation),
        noise=noise, gain=gain, read_noise=read_noise, sigma=sigma, sigma_channel=img.channels.get("sigma"), path=path)
    n_sat = int((~usable).sum())

    h, w = raw.shape
    if center_px is None:
        c0, r0, how = (w - 1) / 2, (h - 1) / 2, "image centre"
    elif isinstance(center_px, str):
        if center_px != "centroid":
            raise InputError(f"center_px must be (column, row), None or 'centroid', got {center_px!r}", path=path)
        try:
            c0, r0 = intensity_centroid(signal, usable, threshold=centroid_threshold)
        except InputError as e:
            raise InputError(str(e), path=path) from None
        how = f"intensity centroid (pixels >= {centroid_threshold:g} max)"
    else:
        c0, r0 = (float(v) for v in center_px)
        if not (-0.5 <= c0 <= w - 0.5 and -0.5 <= r0 <= h - 0.5):
            raise InputError(f"beam-entry point ({c0:g}, {r0:g}) px lies outside the {w}x{h} image", path=path)
        how = "given"
    x, y = (np.arange(w) - c0) * px, (np.arange(h) - r0) * px

    if crop_half_width_mm:
        hw = float(crop_half_width_mm)
        cols, rows = np.flatnonzero(np.abs(x) <= hw + 1e-9 * px), np.flatnonzero(np.abs(y) <= hw + 1e-9 * px)
        if cols.size < 4 or rows.size < 4:
            raise InputError(f"crop to +-{hw:g} mm around the entry point leaves {cols.size}x{rows.size} px", path=path)
        sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        signal, usable, x, y = signal[sl], usable[sl], x[sl[1]], y[sl[0]]
        err = None if err is None else err[sl]
    k = int(binning)
    if k < 1:
        raise InputError(f"binning must be >= 1, got {k}", path=path)
    if k > 1:
        if min(signal.shape) < 4 * k:
            raise InputError(f"binning {k} leaves fewer than 4 px per side of {signal.shape[1]}x{signal.shape[0]}", path=path)
        signal, usable = _bin(signal, k, "mean"), _bin(usable, k, "all")
        err = None if err is None else _bin(err, k, "quadrature")
        x, y = x[: (x.size // k) * k].reshape(-1, k).mean(1), y[: (y.size // k) * k].reshape(-1, k).mean(1)
    if usable.sum() < 3:
        raise InputError(f"only {int(usable.sum())} usable pixels (saturation level {sat})", path=path)
    sc = float(scale)
    meta = {
        "file": str(path), "format": img.format, "channel": name, "pixel_size_mm": px, "entry_px": [c0, r0],
        "entry_from": how, "dark": dark_src if dark_src else ("array" if dark is not None else None),
        "dark_level": float(dark_level), "saturation": sat, "saturated_pixels": n_sat, "noise": noise,
        "gain": None if gain is None else float(gain), "read_noise": float(read_noise),
        "sigma": None if sigma is None else float(sigma), "scale": sc, "binning": k,
        "crop_half_width_mm": float(crop_half_width_mm) if crop_half_width_mm else None,
        "shape": [int(signal.shape[0]), int(signal.shape[1])], "masked_pixels": int((~usable).sum()),
    }
    return BeamSpot(signal / sc, x, y, None if err is None else err / sc, str(path),
                    None if usable.all() else usable, meta)


def radial_average(spot: BeamSpot, r_edges, *, sigma: str = "auto"):
    """Azimuthal average of a beam-spot map into annuli ``r_edges`` (mm): R(r)
    at the mean radius of the usable pixels of each annulus (masked pixels
    left out; annuli with < 2 pixels dropped) → :class:`~birefjax.fit.Profile`.

    σ of an annulus mean: ``"pixels"`` √(Σσᵢ²)/n from the map's per-pixel σ;
    ``"scatter"`` the standard error of the mean s/√n of the values (which also
    holds any azimuthal structure of the spot); ``"auto"``: ``"pixels"`` when
    the map has σ, else ``"scatter"``."""
    if sigma not in ("auto", "pixels", "scatter"):
        raise InputError(f"sigma must be auto, pixels or scatter, got {sigma!r}", key="sigma")
    use_pix = spot.sigma is not None if sigma == "auto" else sigma == "pixels"
    if use_pix and spot.sigma is None:
        raise InputError("the map has no per-pixel sigma", path=spot.source)
    xx, yy = np.meshgrid(spot.x_mm, spot.y_mm)
    ok = spot.usable.ravel()
    rr = np.hypot(xx, yy).ravel()[ok]
    v = spot.image.ravel()[ok]
    e = spot.sigma.ravel()[ok] if use_pix else None
    idx = np.digitize(rr, r_edges) - 1
    rs, ys, ss = [], [], []
    for k in range(len(r_edges) - 1):
        m = idx == k
        n = int(m.sum())
        if n >= 2:
            rs.append(rr[m].mean())
            ys.append(v[m].mean())
            s = np.sqrt((e[m] ** 2).sum()) / n if use_pix else v[m].std(ddof=1) / np.sqrt(n)
            ss.append(max(s, 1e-12 * abs(v[m].mean()) + 1e-30))
    return validate_profile(rs, ys, ss, path=spot.source)


@dataclasses.dataclass(frozen=True)
class SpotImageConfig:
    """A measured beam-spot image (EXR channel, 8/16-bit PNG, TIFF) and its detector calibration."""

    path: str = param("", doc="image file (.exr/.png/.tif/.tiff), relative to the config; empty → synthetic data")
    channel: str = param("", doc="channel used (empty: the only one, else Y or R)")
    pixel_size_mm: float = param(0.0, doc="pixel size (0: the file's pixel_size_mm attribute)", unit="mm/px", ge=0)
    entry_px: tuple[float, ...] = param((), doc="beam-entry point (column, row), 0-based pixel centres of the file; [] → intensity centroid")
    centroid_threshold: float = param(0.5, doc="centroid over pixels ≥ this fraction of the peak", ge=0, lt=1)
    dark_path: str = param("", doc="dark/background frame (same size), subtracted; empty: none")
    dark_level: float = param(0.0, doc="constant black level subtracted as well", unit="file units")
    saturation: float = param(0.0, doc="stored level at or above which a pixel is masked (0: the file's integer full scale; none for float data)", unit="file units", ge=0)
    noise: str = param("poisson", doc="poisson (from gain) | sigma (constant) | channel (the file's sigma channel)")
    gain: float = param(0.0, doc="Poisson counts per file unit, e.g. photo-electrons per ADU (noise = poisson)", ge=0)
    read_noise: float = param(0.0, doc="read-noise σ added in quadrature (noise = poisson)", unit="file units", ge=0)
    sigma: float = param(0.0, doc="σ per pixel (noise = sigma)", unit="file units", ge=0)
    scale: float = param(1.0, doc="file units per mm⁻² per unit incident power (R = (value − dark)/scale)", gt=0)
    crop_half_width_mm: float = param(0.0, doc="keep |x|, |y| ≤ this around the entry point (0: whole image)", unit="mm", ge=0)
    binning: int = param(1, doc="k×k pixel binning (mean) after the crop", ge=1)

    def validate(self):
        if self.noise not in NOISE_MODELS:
            return "noise", f"must be one of {', '.join(NOISE_MODELS)}, got {self.noise!r}"
        if len(self.entry_px) not in (0, 2):
            return "entry_px", f"must be [] or [column, row], got {len(self.entry_px)} values"
        image = bool(self.path) and is_image_path(self.path)
        if image and self.noise == "poisson" and not self.gain > 0:
            return "gain", "the Poisson noise model needs gain > 0 (counts per file unit, e.g. photo-electrons per ADU)"
        if image and self.noise == "sigma" and not self.sigma > 0:
            return "sigma", "noise = sigma needs sigma > 0"
        return None


def resolve_path(name: str, config_path) -> Path:
    """``name`` relative to ``config_path``'s folder (as it is when absolute or without a config)."""
    p = Path(name).expanduser()
    if p.is_absolute() or config_path is None:
        return p
    return Path(config_path).resolve().parent / p


def load_spot_image(section: SpotImageConfig, config_path=None) -> BeamSpot:
    """:func:`load_beam_spot` with the settings of a ``[data]`` section
    (file names relative to ``config_path``'s folder)."""
    s = section
    return load_beam_spot(
        resolve_path(s.path, config_path), channel=s.channel or None, pixel_size_mm=s.pixel_size_mm or None,
        center_px=tuple(s.entry_px) if s.entry_px else "centroid",
        dark=resolve_path(s.dark_path, config_path) if s.dark_path else None, dark_level=s.dark_level,
        saturation=s.saturation or None, noise=s.noise, gain=s.gain if s.noise == "poisson" else None,
        read_noise=s.read_noise, sigma=s.sigma if s.noise == "sigma" else None, scale=s.scale,
        crop_half_width_mm=s.crop_half_width_mm or None, binning=s.binning, centroid_threshold=s.centroid_threshold,
    )
