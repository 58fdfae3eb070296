"""Reading NumPy ``.npz`` archives with one-line errors naming the file."""

from pathlib import Path

import numpy as np

from .errors import InputError


def read_npz(path, what: str) -> dict:
    """Every array of the ``.npz`` archive at ``path`` as a dict (no pickles).
    A missing or unreadable file raises :class:`InputError` naming it, with
    ``what`` (e.g. ``"sample file"``) in the message."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found", path=path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # zip/npy format errors of every kind
        raise InputError(f"{what} is not a readable .npz archive ({type(exc).__name__})", path=path) from None
