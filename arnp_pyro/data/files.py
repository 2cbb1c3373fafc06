"""Writes that are never half-done: a file or a folder built under a temporary name and renamed
into place, with the mode the user's umask gives a new one.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["ordinary_mode", "atomic_write_bytes", "atomic_dir", "atomic_torch_save"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def ordinary_mode(path: str | os.PathLike, folder: bool = False) -> None:
    """Give a file (0666) or folder (0777) the mode the user's umask gives a new one:
    ``tempfile`` makes its files 0600 and folders 0700, which a renamed result keeps."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (never half-written),
    with the mode of an ordinary new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        ordinary_mode(tmp)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as e:  # a full disk, a quota, a vanished folder: say which file
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise OSError(
            e.errno, f"could not write {path} ({e.strerror or e}); the previous file is kept"
        ) from e
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class atomic_dir:
    """Context manager: build a folder under a temporary name, rename it into place on success."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(dir=self.path.parent, prefix=f".{self.path.name}."))
        ordinary_mode(self.tmp, folder=True)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(self.path, old)
            os.replace(self.tmp, self.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self.tmp, self.path)
        return False


def atomic_torch_save(path: str | os.PathLike, obj) -> None:
    """``torch.save(obj)`` to ``path`` through :func:`atomic_write_bytes` (never half-written);
    read it back with ``torch.load(..., weights_only=True)``."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write_bytes(path, buf.getvalue())
