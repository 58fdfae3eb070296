"""Measured images: OpenEXR channels, 8/16-bit PNG, integer or float TIFF.

One reader for the camera frames a beam-spot measurement brings
(:func:`read_image`): values come back as stored (counts for integer files,
never rescaled to [0, 1]) in float64 channels, with the largest value the
file's integer type can hold (its *full scale*, the default saturation level).

- ``.exr``: every channel (:func:`birefjax.io.read_exr`); float data, no
  full scale.
- ``.png`` (Pillow): greyscale at 1–16 bits per sample → channel ``Y``;
  8-bit RGB(A) → ``R, G, B[, A]``. PNG's bit depth and colour type are read
  from the IHDR chunk (PNG spec, ISO/IEC 15948 §11.2.2): Pillow decodes
  16-bit colour PNGs to 8 bits, so those are refused rather than truncated;
  palette images are refused (not a measurement).
- ``.tif``/``.tiff`` (tifffile): one frame, greyscale → ``Y`` or RGB(A)
  samples → ``R, G, B[, A]``, any integer or float sample type; full scale
  2^bits − 1 from the BitsPerSample tag for integer samples.

Attributes: EXR header attributes, PNG text chunks, the JSON metadata
tifffile writes into the TIFF ImageDescription (JSON strings decoded).
Resolution tags (dpi) are not read: writers put 72 dpi there by default, so
they are no pixel size.

Every defect (missing file, unknown suffix, corrupt or truncated data, an
unsupported layout) raises :class:`~birefjax.errors.InputError` naming the file.
"""

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from .exr import read_exr

IMAGE_SUFFIXES = {".exr": "exr", ".png": "png", ".tif": "tiff", ".tiff": "tiff"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

__all__ = ["IMAGE_SUFFIXES", "ImageFile", "is_image_path", "read_image"]


@dataclasses.dataclass(frozen=True)
class ImageFile:
    """A decoded image: ``channels`` {name: float64 (H, W)} as stored,
    ``attributes`` (metadata), ``format`` (exr/png/tiff), ``full_scale`` (the
    largest value of the file's integer samples; ``None`` for float data)."""

    channels: dict
    attributes: dict
    format: str
    full_scale: float | None


def is_image_path(path) -> bool:
    """Whether ``path`` has one of the image suffixes :func:`read_image` reads."""
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _decode(attrs: dict) -> dict:
    out = {}
    for k, v in attrs.items():
        if isinstance(v, str):
            try:
                v = json.loads(v)
            except ValueError:
                pass
        out[str(k)] = v
    return out


def _split(arr: np.ndarray, path) -> dict:
    """(H, W) → {Y}; (H, W, 3|4) → {R, G, B[, A]} as float64."""
    a = np.asarray(arr)
    if a.ndim == 2:
        return {"Y": a.astype(np.float64)}
    if a.ndim == 3 and a.shape[-1] in (3, 4):
        return {c: a[..., i].astype(np.float64) for i, c in enumerate("RGBA"[: a.shape[-1]])}
    raise InputError(f"unsupported image layout of shape {a.shape} (expected one greyscale or RGB(A) frame)", path=path)


def _png_header(path) -> tuple[int, int]:
    """(bit depth, colour type) from the IHDR chunk that must follow the signature."""
    with open(path, "rb") as fh:
        head = fh.read(33)
    if not head.startswith(PNG_SIGNATURE):
        raise InputError("not a PNG file (bad signature)", path=path)
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise InputError("corrupt PNG (no IHDR chunk after the signature)", path=path)
    _, _, depth, colour = struct.unpack(">IIBB", head[16:26])
    return depth, colour


def _read_png(path) -> ImageFile:
    from PIL import Image

    depth, colour = _png_header(path)
    if colour == 3:
        raise InputError("palette PNG is not a measurement (save greyscale or RGB)", path=path)
    if depth == 16 and colour != 0:
        raise InputError("16-bit colour PNG is not supported (Pillow reads it as 8 bits): "
                         "save each channel as a 16-bit greyscale PNG or as TIFF", path=path)
    with Image.open(path) as im:
        im.load()
        text = dict(getattr(im, "text", {}) or {})
        arr = np.asarray(im)
    if colour == 4:  # grey + alpha, 8 bit
        chans = {"Y": arr[..., 0].astype(np.float64), "A": arr[..., 1].astype(np.float64)}
    else:
        chans = _split(arr, path)
    return ImageFile(chans, _decode(text), "png", float(2**depth - 1))


def _read_tiff(path) -> ImageFile:
    import tifffile

    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic not in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        raise InputError("not a TIFF file (bad byte-order header)", path=path)
    with tifffile.TiffFile(path) as tf:
        if len(tf.pages) == 0:
            raise InputError("cannot read TIFF image (no image frame: corrupt file)", path=path)
        if len(tf.pages) != 1:
            raise InputError(f"holds {len(tf.pages)} frames; give one frame per file", path=path)
        page = tf.pages[0]
        arr = page.asarray()
        meta = (tf.shaped_metadata or ({},))[0] if tf.is_shaped else {}
        if not meta and page.description:
            meta = _decode({"d": page.description})["d"]
        bits = int(page.bitspersample)
        kind = np.dtype(page.dtype).kind
    attrs = {k: v for k, v in (meta if isinstance(meta, dict) else {}).items() if k != "shape"}
    full = float(2**bits - 1) if kind == "u" else (float(2 ** (bits - 1) - 1) if kind == "i" else None)
    return ImageFile(_split(arr, path), _decode(attrs), "tiff", full)


def _read_exr(path) -> ImageFile:
    chans, attrs = read_exr(path, decode_json=True)
    return ImageFile({k: np.asarray(v, np.float64) for k, v in chans.items()}, attrs, "exr", None)


def read_image(path) -> ImageFile:
    """Read an EXR, PNG or TIFF image by its suffix (see the module docstring)."""
    path = Path(path)
    fmt = IMAGE_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise InputError(f"unsupported image format {path.suffix!r} (use {', '.join(IMAGE_SUFFIXES)})", path=path)
    if not path.is_file():
        raise InputError("image file not found", path=path)
    reader = {"exr": _read_exr, "png": _read_png, "tiff": _read_tiff}[fmt]
    try:
        img = reader(path)
    except InputError:
        raise
    except Exception as e:  # Pillow/tifffile raise OSError, ValueError, SyntaxError, zlib.error, ... on bad data
        raise InputError(f"cannot read {fmt.upper()} image ({_first_line(e)})", path=path) from None
    for name, a in img.channels.items():
        if a.ndim != 2 or a.size == 0:
            raise InputError(f"channel {name!r} is not a 2-D image (shape {a.shape})", path=path)
    return img
