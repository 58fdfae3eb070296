"""File formats: float32 OpenEXR with named channels and JSON metadata, sRGB PNG previews, atomic writes.

Layer 4 (``io``): imports numpy, OpenEXR and Pillow lazily; never imported by
the physics layers.
"""

from .atomic import atomic_path as atomic_path
from .atomic import atomic_write_bytes as atomic_write_bytes
from .atomic import atomic_write_text as atomic_write_text
from .exr import read_exr as read_exr
from .exr import write_exr as write_exr
from .png import srgb_encode as srgb_encode
from .png import write_png as write_png

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "read_exr", "write_exr", "srgb_encode", "write_png"]
