"""File formats: float32 OpenEXR with named channels and JSON metadata, sRGB PNG previews,
measured images (EXR, 8/16-bit PNG, TIFF), atomic writes.

Layer 4 (``io``): imports numpy, OpenEXR, Pillow and tifffile lazily; never imported by
the physics layers.
"""

from ..atomic import atomic_path as atomic_path
from ..atomic import atomic_write_bytes as atomic_write_bytes
from ..atomic import atomic_write_text as atomic_write_text
from .exr import read_exr as read_exr
from .exr import write_exr as write_exr
from .image import IMAGE_SUFFIXES as IMAGE_SUFFIXES
from .image import ImageFile as ImageFile
from .image import is_image_path as is_image_path
from .image import read_image as read_image
from .png import write_png as write_png

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "read_exr", "write_exr", "read_image", "ImageFile", "IMAGE_SUFFIXES", "is_image_path", "srgb_encode", "write_png"]


def __getattr__(name):
    if name == "srgb_encode":  # birefjax.color.srgb_encode, loaded lazily (it imports JAX)
        from ..color import srgb_encode

        return srgb_encode
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
