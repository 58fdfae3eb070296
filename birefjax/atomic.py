"""Atomic file writes: a temp file in the target's folder, then ``os.replace``.

A reader never sees a half-written file, and a failed write leaves the
previous file in place (POSIX ``rename`` is atomic within one file system).
Standard library only.
"""

import contextlib
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "umask_mode"]


def umask_mode(mode: int = 0o666) -> int:
    """``mode`` less the process's umask: what ``open()`` / ``mkdir()`` would
    give a new file (0o666) or folder (0o777). ``tempfile`` makes its files
    0600 and folders 0700; results are chmod-ed to this so that others can
    read an exported material where the umask allows it."""
    old = os.umask(0o022)
    os.umask(old)
    return mode & ~old


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temp file in the same folder + rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, umask_mode(0o666))  # mkstemp's 0600 → what open() would give
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temp path to hand to writers that need a file name (PNG, EXR);
    it is renamed onto ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
