"""sRGB PNG previews of linear images.

The display encoding is :func:`birefjax.color.srgb_encode` (IEC 61966-2-1),
re-exported here as ``srgb_encode``; values are clipped to [0, 1] before it.
"""

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path

__all__ = ["srgb_encode", "to_uint8", "write_png"]  # noqa: F822 (srgb_encode: the lazy re-export below)


def __getattr__(name):
    if name == "srgb_encode":  # the re-export, loaded lazily (birefjax.color imports JAX)
        from ..color import srgb_encode

        return srgb_encode
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def to_uint8(linear, *, exposure: float = 1.0, encode: bool = True) -> np.ndarray:
    """Scale by ``exposure``, sRGB-encode (unless ``encode=False``) and quantise."""
    x = np.asarray(linear, dtype=np.float64) * exposure
    x = np.clip(np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    from ..color import srgb_encode  # JAX loads on first use, not with birefjax.io

    v = srgb_encode(x) if encode else x
    return np.round(v * 255.0).astype(np.uint8)


def write_png(path, linear, *, exposure: float = 1.0, encode: bool = True, metadata: dict | None = None):
    """Write a linear image ``(H, W)`` or ``(H, W, 3)`` as an 8-bit sRGB PNG.

    ``exposure`` multiplies the linear values before encoding; ``metadata``
    goes into a PNG text chunk ``birefjax`` as JSON. Written atomically.
    """
    from PIL import Image, PngImagePlugin

    img = to_uint8(linear, exposure=exposure, encode=encode)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[-1] != 3):
        raise ValueError(f"PNG image must be (H, W) or (H, W, 3), got {img.shape}")
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "birefjax")
    if metadata:
        info.add_text("birefjax", json.dumps(metadata, default=str, sort_keys=True))
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(img).save(tmp, format="PNG", pnginfo=info)
    return path
