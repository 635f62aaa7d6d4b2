"""Atomic file writes: every writer of spikingsim goes through :func:`atomic_write`.

A crash, a full disk or a ``kill -9`` mid-write never leaves a half-written file at the final
name: data goes to a temporary name in the same folder, is fsynced, and is renamed over the
target (``os.replace`` is atomic on POSIX); the folder is fsynced so the rename survives a power
cut. :func:`write_text`, :func:`write_json`, :func:`save_figure` and :func:`torch_save` are the
same operation for the usual kinds of output.
"""
from __future__ import annotations

import json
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


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a directory (makes a rename in it durable); silently skipped where unsupported."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], Any], *, fsync: bool = True,
                 make_parents: bool = False) -> Path:
    """Run ``write(tmp)`` on a temporary file beside ``path``, then move it over ``path``.

    The temporary name keeps ``path``'s suffix last (OpenCV, numpy, h5py and matplotlib choose
    formats by name), the data is fsynced before the rename, the file gets the usual umask
    permissions (``mkstemp`` would leave 0600), and nothing is left behind if ``write`` fails or
    is interrupted.

    Args:
        make_parents: create missing parent folders (otherwise a missing folder is an error).
    Raises:
        ValueError: if the folder of ``path`` does not exist and ``make_parents`` is false.
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if make_parents:
        folder.mkdir(parents=True, exist_ok=True)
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
    if fsync:
        fsync_dir(folder)
    return p


def write_text(path: str | os.PathLike, text: str, *, fsync: bool = True, make_parents: bool = True) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), fsync=fsync,
                        make_parents=make_parents)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2, sort_keys: bool = False,
               default: Callable[[Any], Any] | None = None, fsync: bool = True, make_parents: bool = True) -> Path:
    """Write ``obj`` as JSON (with a final newline) to ``path`` atomically."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=default) + "\n"
    return write_text(path, text, fsync=fsync, make_parents=make_parents)


def save_figure(fig: Any, path: str | os.PathLike, *, dpi: int = 110, close: bool = True,
                make_parents: bool = True) -> Path:
    """Save a matplotlib figure atomically (format from ``path``'s suffix), then close it."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi), make_parents=make_parents)
    finally:
        if close:
            import matplotlib.pyplot as plt
            plt.close(fig)


def torch_save(obj: Any, path: str | os.PathLike, *, make_parents: bool = True) -> Path:
    """``torch.save(obj, path)`` atomically (checkpoints survive a kill mid-write)."""
    import torch
    return atomic_write(path, lambda tmp: torch.save(obj, tmp), make_parents=make_parents)


__all__ = ["atomic_write", "refuse_overwrite", "write_text", "write_json", "save_figure", "torch_save", "fsync_dir"]
