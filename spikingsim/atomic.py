"""Atomic file writes: every writer of spikingsim goes through :func:`atomic_write`."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Callable


def refuse_overwrite(path: str | os.PathLike, overwrite: bool, name: str = "path") -> None:
    """Raise if ``path`` is an existing file and ``overwrite`` is false: finished results are kept.

    Raises:
        FileExistsError: naming ``name`` and the file, and how to replace it (``overwrite=True``).
    """
    p = Path(path)
    if not overwrite and p.exists():
        raise FileExistsError(f"{name}: {str(p)!r} already exists; it is kept (pass overwrite=True to replace it, "
                              "or choose another name)")


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any], *, fsync: bool = True) -> Path:
    """Run ``write(tmp)`` on a temporary file beside ``path``, then move it over ``path``.

    The temporary name keeps ``path``'s suffix last (OpenCV, numpy and h5py choose formats by
    name), the data is fsynced before the rename, the file gets the usual umask permissions
    (``mkstemp`` would leave 0600), and nothing is left behind if ``write`` fails or is interrupted.

    Raises:
        ValueError: if the folder of ``path`` does not exist.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise ValueError(f"path: folder {str(folder)!r} does not exist")
    fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp" + p.suffix, dir=folder)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p
