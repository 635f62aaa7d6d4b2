"""HDF5 helpers shared by recordings (:mod:`spikingsim.formats.io`) and spike datasets
(:mod:`spikingsim.formats.h5store`): file-format constants, attribute encoding and decoding, and
one error for damaged or foreign files."""
from __future__ import annotations

import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

try:  # libdeflate (package ``deflate``): zlib streams as zlib writes them, faster (see deflate)
    import deflate as _libdeflate
except ImportError:  # pragma: no cover - a platform without a deflate wheel falls back to zlib
    _libdeflate = None

H5_COMPRESSION_LEVEL = 1        # gzip level; engine-simulated MNIST, T=40: 2.7x with libdeflate, 2.4x with zlib
H5_LIBVER = ("v110", "latest")  # HDF5 >= 1.10 format: every metadata block carries a checksum


@contextmanager
def h5_errors(p: Path) -> Iterator[None]:
    """Turn h5py/HDF5 failures on a damaged or foreign file into one ValueError naming the file."""
    try:
        yield
    except ValueError as e:
        if str(e).startswith(("path:", "index:", "height", "width", "start_frame", "num_frames")):
            raise
        raise ValueError(f"path: {str(p)!r} is not a readable spike .h5 file ({e})") from None
    except Exception as e:  # h5py raises OSError, KeyError, RuntimeError, TypeError ... on damaged files
        raise ValueError(f"path: {str(p)!r} is not a readable spike .h5 file ({type(e).__name__}: {e})") from None


def deflate(data: Any, level: int) -> bytes:
    """One HDF5 ``gzip`` (deflate filter) chunk: the zlib stream (RFC 1950) of ``data`` at ``level``.

    Levels 1-9 use libdeflate when the ``deflate`` package is installed (a dependency; zlib
    otherwise, and for level 0, stored): on engine-simulated packed MNIST spikes it compresses
    2.7x at ~130 MB/s per thread against zlib's 2.4x at ~50 MB/s (level 1; ``scripts/bench_pipeline.py``
    prints both). Every HDF5 reader inflates the chunk to the same bytes; both release the GIL, so
    chunks compress in threads beside the simulation. The output is a pure function of ``data``
    and ``level`` (for one libdeflate version), so equal inputs give byte-identical files (a
    torchrun conversion equals the single-process file byte for byte). ISA-L, used before, was
    faster (~220-360 MB/s) but not deterministic: one chunk of one torchrun conversion came out as
    a different (equally valid) stream of the same length, from whatever its hash table's
    uninitialised memory held.
    """
    if _libdeflate is not None and 1 <= level <= 9:
        return _libdeflate.zlib_compress(data, level)
    return zlib.compress(data, level)


def py_value(v: Any) -> Any:
    """HDF5 attribute value -> plain Python (str/int/float/bool/list)."""
    if isinstance(v, bytes):  # also numpy.bytes_: our string attributes are fixed-length UTF-8
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray):
        return py_value(v.reshape(()).item()) if v.size == 1 and v.ndim == 0 else [py_value(x) for x in v.tolist()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def decode_h5_attrs(obj: Any) -> dict[str, Any]:
    """The attributes of an h5py File/Group/Dataset as plain Python values (strings decoded).

    Example:
        >>> with h5py.File("mnist_test.h5") as f:                 # doctest: +SKIP
        ...     decode_h5_attrs(f)["bitorder"]
        'little'
    """
    return {k: py_value(v) for k, v in sorted(obj.attrs.items())}


def set_h5_attrs(obj: Any, attrs: dict[str, Any]) -> None:
    """Write attributes with strings as *fixed-length* UTF-8.

    Variable-length strings live in HDF5's global heap, which has no checksum: a damaged heap
    makes HDF5 loop forever reading the attribute (found by the fuzz tests). Fixed-length strings
    sit inside the checksummed object header, so damage is reported instead.
    """
    import h5py

    for k, v in attrs.items():
        if isinstance(v, str):
            b = v.encode("utf-8")
            obj.attrs.create(k, np.array(b, dtype=h5py.string_dtype("utf-8", max(1, len(b)))))
        else:
            obj.attrs[k] = v


def attr_int(attrs: Any, key: str, p: Path) -> int:
    v = attrs[key]
    if isinstance(v, np.ndarray) and v.size == 1:
        v = v.reshape(()).item()
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ValueError(f"path: {str(p)!r} attribute {key!r} must be a positive int, got {v!r}")
    return int(v)


__all__ = ["H5_COMPRESSION_LEVEL", "H5_LIBVER", "deflate", "h5_errors", "py_value", "decode_h5_attrs", "set_h5_attrs",
           "attr_int"]
