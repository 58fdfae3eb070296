"""Measured beam-spot images: readers, dark frame, saturation mask, noise model,
entry point, crop/binning (birefjax.io.read_image, birefjax.fit.load_beam_spot).

References, independent of the code under test:
- PNG and TIFF files written here byte by byte from the format specifications
  (PNG: ISO/IEC 15948 §5.2 signature, §11.2.2 IHDR, §10 zlib data with a filter
  byte per row, 16-bit samples big-endian; TIFF 6.0 §2 header and IFD,
  baseline greyscale tags), so the readers are checked against the formats,
  not against the libraries that wrote the files;
- Poisson counting statistics (var N = N) drawn with NumPy's generator;
- the analytic centroid of a sampled symmetric blob.
"""

import math
import struct
import zlib

import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.fit import intensity_centroid, load_beam_spot, radial_average
from birefjax.io import read_image, write_exr


def png16(path, a, text=None):
    """A 16-bit greyscale PNG from the spec (colour type 0, filter 0 per row)."""
    a = np.asarray(a, dtype=">u2")
    h, w = a.shape

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    raw = b"".join(b"\x00" + a[i].tobytes() for i in range(h))
    body = chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0))
    for k, v in (text or {}).items():
        body += chunk(b"tEXt", k.encode("latin-1") + b"\x00" + str(v).encode("latin-1"))
    body += chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + body)
    return path


def tiff16(path, a):
    """A baseline uncompressed 16-bit greyscale little-endian TIFF (TIFF 6.0)."""
    a = np.asarray(a, dtype="<u2")
    h, w = a.shape
    data = a.tobytes()
    tags = [(256, 3, 1, w), (257, 3, 1, h), (258, 3, 1, 16), (259, 3, 1, 1), (262, 3, 1, 1),
            (273, 4, 1, 8), (277, 3, 1, 1), (278, 3, 1, h), (279, 4, 1, len(data))]
    ifd = struct.pack("<H", len(tags))
    for tag, typ, n, v in tags:
        ifd += struct.pack("<HHI", tag, typ, n) + (struct.pack("<HH", v, 0) if typ == 3 else struct.pack("<I", v))
    ifd += struct.pack("<I", 0)
    path.write_bytes(b"II*\x00" + struct.pack("<I", 8 + len(data)) + data + ifd)
    return path


def test_readers_against_spec_written_files(tmp_path):
    """16-bit PNG and TIFF written from the specs decode to the exact stored
    counts (no rescaling), full scale 65535; PNG text chunks are attributes."""
    rng = np.random.default_rng(1)
    a = rng.integers(0, 65536, size=(7, 5))
    a[0, 0], a[1, 1] = 65535, 258  # 258 = 0x0102: byte order shows
    p = read_image(png16(tmp_path / "a.png", a, {"pixel_size_mm": "0.05"}))
    t = read_image(tiff16(tmp_path / "a.tif", a))
    for img in (p, t):
        assert set(img.channels) == {"Y"} and img.full_scale == 65535.0
        np.testing.assert_array_equal(img.channels["Y"], a)
    assert p.attributes["pixel_size_mm"] == 0.05
    e = read_image(write_exr(tmp_path / "a.exr", {"Y": a / 7.0, "sigma": np.ones(a.shape)}))
    assert e.full_scale is None and set(e.channels) == {"Y", "sigma"}
    np.testing.assert_allclose(e.channels["Y"], (a / 7.0).astype(np.float32), rtol=0)


@pytest.mark.parametrize("name, content, words", [
    ("cut.png", "truncate", "cannot read PNG image"),
    ("junk.png", b"\x89PNG\r\n\x1a\n" + bytes(range(200)), "corrupt PNG"),
    ("junk.tif", b"II*\x00" + bytes(range(100)), "cannot read TIFF image"),
    ("junk.exr", b"\x76\x2f\x31\x01" + bytes(60), "cannot read EXR"),
    ("text.png", b"hello", "not a PNG file"),
])
def test_corrupt_images_name_the_file(tmp_path, name, content, words):
    if content == "truncate":
        full = png16(tmp_path / "full.png", np.arange(400).reshape(20, 20) * 100).read_bytes()
        content = full[: len(full) // 2]
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError, match=words) as e:
        load_beam_spot(p, pixel_size_mm=0.1)
    assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)


def test_dark_frame_is_subtracted(tmp_path):
    """image = signal + dark (+ black level) → the loaded map is the signal,
    exactly; a dark frame of another size is refused naming the dark file."""
    rng = np.random.default_rng(2)
    signal = rng.integers(0, 30000, size=(9, 11))
    dark = rng.integers(90, 130, size=(9, 11))
    img = png16(tmp_path / "spot.png", signal + dark + 50)
    d = png16(tmp_path / "dark.png", dark)
    spot = load_beam_spot(img, pixel_size_mm=0.1, dark=d, dark_level=50)
    np.testing.assert_array_equal(spot.image, signal)
    assert spot.meta["dark"] == str(d) and spot.mask is None
    small = png16(tmp_path / "dark_small.png", dark[:8])
    with pytest.raises(InputError, match="dark_small.png: dark frame is 11x8 px"):
        load_beam_spot(img, pixel_size_mm=0.1, dark=small)


def test_saturated_pixels_are_masked_and_left_out(tmp_path):
    """Pixels at the 16-bit full scale (the default level) or at a given level
    are masked; radial_average leaves them out (compared with a NumPy mean
    over the unmasked pixels of each annulus)."""
    n = 21
    c = (np.arange(n) - 10) * 0.1
    rr = np.hypot(*np.meshgrid(c, c))
    true = 90000 * np.exp(-rr / 0.4)  # the centre exceeds 16 bits
    stored = np.minimum(np.round(true), 65535)
    spot = load_beam_spot(png16(tmp_path / "sat.png", stored), pixel_size_mm=0.1)
    assert np.array_equal(~spot.mask, true >= 65535) and spot.meta["saturated_pixels"] == int((true >= 65535).sum()) > 0
    edges = np.array([0.0, 0.15, 0.25, 0.45])
    prof = radial_average(spot, edges)
    ok = spot.mask
    for r0, r1 in zip(edges[:-1], edges[1:], strict=True):
        sel = ok & (rr >= r0) & (rr < r1)
        if sel.sum() >= 2:
            k = int(np.argmin(np.abs(prof.r_mm - rr[sel].mean())))
            assert prof.R[k] == pytest.approx(stored[sel].mean(), rel=1e-12)
    assert prof.r_mm.min() > 0.1  # the saturated core annulus held < 2 usable pixels
    lower = load_beam_spot(tmp_path / "sat.png", pixel_size_mm=0.1, saturation=40000)
    assert np.array_equal(~lower.mask, stored >= 40000)
    assert load_beam_spot(tmp_path / "sat.png", pixel_size_mm=0.1, saturation=math.inf).mask is None
    with pytest.raises(InputError, match="sat.png: only 0 usable pixels"):
        load_beam_spot(tmp_path / "sat.png", pixel_size_mm=0.1, saturation=1)


def test_poisson_sigma_matches_counting_statistics(tmp_path):
    """A frame of Poisson counts N stored as value = N/G (gain G = 2.5 counts
    per stored unit), 400 pixels at each of 12 known means: per mean, the
    loader's σ averaged over the pixels equals the scatter of the values (NumPy
    draws, var N = N) to 15 % (4 standard errors of a 400-sample sd), and the
    read noise adds in quadrature."""
    rng = np.random.default_rng(3)
    g = 2.5
    mean_counts = np.linspace(20, 5000, 12)
    frame = rng.poisson(mean_counts, size=(400, 12)) / g
    p = write_exr(tmp_path / "f.exr", {"Y": frame}, {"pixel_size_mm": 0.1})
    sig = load_beam_spot(p, gain=g).sigma
    np.testing.assert_allclose(sig.mean(0), frame.std(0, ddof=1), rtol=0.15)
    s2 = load_beam_spot(p, gain=g, read_noise=3.0).sigma
    np.testing.assert_allclose(s2**2, sig**2 + 9.0, rtol=1e-12)
    assert load_beam_spot(p, sigma=0.7).sigma.max() == 0.7
    with pytest.raises(InputError, match="f.exr: the Poisson noise model needs gain > 0"):
        load_beam_spot(p, noise="poisson")


def test_entry_point_centroid_crop_and_binning(tmp_path):
    """The centroid of a sampled symmetric blob inside the frame is its centre
    (to 1e-6 px; above a threshold of 5 % of the peak the pixel set is not
    symmetric about a sub-pixel centre: within 0.02 px);
    coordinates are relative to it; a crop keeps |x|, |y| <= h; 2x2 binning
    averages values (σ/2 for equal σ) and keeps the bin-centre coordinates."""
    h, w, c0, r0 = 40, 48, 22.3, 17.6
    rows, cols = np.indices((h, w))
    blob = 20000 * np.exp(-((cols - c0) ** 2 + (rows - r0) ** 2) / (2 * 3.0**2)) + 100
    assert intensity_centroid(blob - 100, threshold=0.0) == pytest.approx((c0, r0), abs=1e-6)
    assert intensity_centroid(blob - 100, threshold=0.05) == pytest.approx((c0, r0), abs=0.02)
    p = write_exr(tmp_path / "blob.exr", {"Y": blob}, {"pixel_size_mm": 0.02})
    spot = load_beam_spot(p, center_px="centroid", dark_level=100, centroid_threshold=0.0, sigma=1.0,
                          crop_half_width_mm=0.3)
    assert spot.meta["entry_px"] == pytest.approx([c0, r0], abs=1e-4)  # float32 EXR values
    assert np.all(np.abs(spot.x_mm) <= 0.3 + 1e-12) and spot.x_mm.size == 30 and spot.y_mm.size == 30
    b = load_beam_spot(p, center_px=(c0, r0), dark_level=100, sigma=1.0, crop_half_width_mm=0.3, binning=2)
    assert b.image.shape == (15, 15)
    np.testing.assert_allclose(b.image, spot.image.reshape(15, 2, 15, 2).mean((1, 3)), rtol=1e-6)
    np.testing.assert_allclose(b.sigma, 0.5)
    np.testing.assert_allclose(b.x_mm, spot.x_mm.reshape(15, 2).mean(1), atol=1e-6)
    with pytest.raises(InputError, match="outside the 48x40 image"):
        load_beam_spot(p, center_px=(60, 3), sigma=1.0)
    with pytest.raises(InputError, match="blob.exr: no pixel above the dark level"):
        load_beam_spot(p, center_px="centroid", dark_level=1e6, sigma=1.0)


def test_other_layouts_and_refusals(tmp_path):
    """8-bit RGB PNG → R, G, B (full scale 255); a float TIFF with tifffile's
    JSON metadata → its pixel size, no full scale (no saturation masking); a
    16-bit colour PNG (IHDR colour type 2) is refused, not truncated to 8 bits."""
    import tifffile
    from PIL import Image

    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    img = read_image(tmp_path / "rgb.png")
    assert set(img.channels) == {"R", "G", "B"} and img.full_scale == 255.0
    np.testing.assert_array_equal(img.channels["G"], rgb[..., 1])
    f = np.linspace(0, 1, 20, dtype=np.float32).reshape(4, 5)
    tifffile.imwrite(tmp_path / "f.tif", f, metadata={"pixel_size_mm": 0.025})
    spot = load_beam_spot(tmp_path / "f.tif", sigma=0.1)
    assert spot.meta["pixel_size_mm"] == 0.025 and spot.meta["saturation"] is None and spot.mask is None
    np.testing.assert_array_equal(spot.image, f)
    p16 = png16(tmp_path / "c16.png", np.zeros((3, 3)))
    raw = bytearray(p16.read_bytes())
    raw[25] = 2  # colour type RGB in IHDR (crc no longer matters: refused from the header)
    p16.write_bytes(bytes(raw))
    with pytest.raises(InputError, match="c16.png: 16-bit colour PNG is not supported"):
        read_image(p16)
