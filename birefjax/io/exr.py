"""OpenEXR images: float32 channels with names, metadata as JSON strings.

Facts of the OpenEXR 3.x Python bindings this module works around
(shared/reference/ecosystem.md §2.1, checked again in tests/io):

- a channel value must be a numpy array of float32/float16/uint32, never a jax
  array or float64 → we cast every channel to float32 here;
- arrays of shape (H, W, k) with k ∉ {3, 4} are silently mangled → we only
  ever pass 2-D arrays (one per named channel);
- float header attributes are stored as 32-bit floats and dicts are refused →
  every attribute we write is a string (dicts/lists are JSON-encoded);
- the default read merges ``R,G,B`` into ``RGB`` → we read with
  ``separate_channels=True`` so names come back exactly as written.

Images are (height, width), row 0 at the top.
"""

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError

# Header keys owned by OpenEXR itself (not user attributes).
_STANDARD_KEYS = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "type",
        "name",
        "version",
        "chunkCount",
        "tiles",
    }
)


def _attribute_string(value) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def write_exr(path, channels: dict, attributes: dict | None = None, *, compression: str = "zip"):
    """Write a float32 EXR with one 2-D channel per name.

    **Arguments:**

    - ``path``: output file; written to a temporary name and renamed on success.
    - ``channels``: ``{name: array (H, W)}``; numpy or jax arrays of any float
      dtype (cast to float32). An array ``(H, W, 3)`` under name ``X`` is split
      into ``X.R, X.G, X.B`` (``R, G, B`` when ``X == ""``).
    - ``attributes``: ``{name: value}``; strings are stored as they are, other
      values as JSON strings (read back with ``read_exr(..., decode_json=True)``).
    - ``compression``: ``"zip"`` (lossless, default) or ``"none"``.

    **Returns:** the path.
    """
    import OpenEXR

    flat: dict[str, np.ndarray] = {}
    for name, arr in channels.items():
        a = np.asarray(arr, dtype=np.float32)
        if a.ndim == 3 and a.shape[-1] == 3:
            names = ("R", "G", "B") if name == "" else tuple(f"{name}.{c}" for c in "RGB")
            for i, n in enumerate(names):
                flat[n] = np.ascontiguousarray(a[..., i])
        elif a.ndim == 2:
            flat[name] = np.ascontiguousarray(a)
        else:
            raise ValueError(f"EXR channel {name!r} must be (H, W) or (H, W, 3), got shape {a.shape}")
    if not flat:
        raise ValueError("write_exr needs at least one channel")
    shapes = {a.shape for a in flat.values()}
    if len(shapes) != 1:
        raise ValueError(f"EXR channels have different shapes: {sorted(shapes)}")
    comp = {"zip": OpenEXR.ZIP_COMPRESSION, "none": OpenEXR.NO_COMPRESSION}[compression]
    header = {"compression": comp, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        if k in _STANDARD_KEYS:
            raise ValueError(f"attribute name {k!r} is reserved by OpenEXR")
        header[k] = _attribute_string(v)
    path = Path(path)
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, flat) as f:
            f.write(str(tmp))
    return path


def read_exr(path, *, decode_json: bool = False) -> tuple[dict, dict]:
    """Read an EXR written by :func:`write_exr` (or any scanline EXR).

    **Returns:** ``(channels, attributes)``: ``{name: float32 array (H, W)}``
    with the names exactly as stored, and the non-standard header attributes
    (JSON strings decoded when ``decode_json``; strings that are not JSON stay
    strings).

    **Raises:** :class:`~birefjax.errors.InputError` naming the file when it is
    missing, not an EXR, or corrupt.
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise InputError("EXR file not found", path=path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
        if magic != b"\x76\x2f\x31\x01":
            raise InputError("not an OpenEXR file (bad magic number)", path=path)
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            chans = {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except InputError:
        raise
    except Exception as e:  # the bindings raise RuntimeError/ValueError/... on bad data
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"cannot read EXR ({msg})", path=path) from None
    attrs = {}
    for k, v in header.items():
        if k in _STANDARD_KEYS:
            continue
        if decode_json and isinstance(v, str):
            try:
                v = json.loads(v)
            except ValueError:
                pass
        attrs[k] = v
    return chans, attrs
