"""The HDF5 spike dataset: a crash-safe writer, a DataLoader-safe reader, shard merging, ``info``.

Schema of a finished file (docs/design.md "File formats"):

- ``spikes``: uint8 ``[N, T, ceil(H*W/8)]``, each frame bit-packed row-major, least-significant
  bit first, no vertical flip (:func:`spikingsim.formats.packing.pack_frames`); chunked ``(R, T, B)`` along N
  (R rows of about 64 KiB, so one random access decompresses little) and gzip-compressed.
- ``labels``: int64 ``[N]`` (-1 = unlabelled).
- attributes ``height``, ``width``, ``frames``, ``frame_period_s``, ``bitorder="little"``,
  ``model``, ``config`` (JSON), ``seed``, ``source``, ``split``, ``spikingsim_version``, plus
  ``complete=True``, ``rows_done=N``, ``kind="dataset"`` and, for a shard, ``shard_index``,
  ``shard_count``, ``row_offset``, ``total_rows``.

Crash safety. HDF5 keeps metadata in memory and rewrites it in place, so a process killed while
writing can leave a file no library can open. The writer therefore never has an unfinished HDF5
file: while converting, ``FILE.h5.partial/`` is a directory of append-only files

- ``manifest.json``  what is being made (shape, chunking, attributes), written once, atomically;
- ``chunks.bin``     the gzip (zlib) streams of the finished HDF5 chunks, back to back;
- ``index.bin``      per chunk: little-endian uint64 length and uint64 CRC-32;
- ``labels.bin``     int64 little-endian, one per row;
- ``progress.json``  ``rows_done`` and the byte counts of the three files that hold those rows,
  replaced atomically (``os.replace``) only after the data it describes is flushed (and fsynced).

A ``kill -9`` at any moment leaves at worst bytes past the recorded counts, which resume cuts
off; every recorded chunk is checked against its CRC. Chunk ``c`` always holds rows
``[c R, (c+1) R)``, compressed the same way, so the chunks - and the final file, whose bytes
depend only on them - are identical whatever was interrupted. :meth:`SpikeH5Writer.finish`
writes the HDF5 file inside the partial directory from those chunks (no recompression), sets
``complete=True``, closes it and moves it to ``FILE.h5`` with ``os.replace``; only then is the
partial directory removed. Nothing at the final name is ever unfinished. The partial directory
itself appears and disappears atomically: it is built as ``.FILE.h5.partial.new-PID`` and renamed
into place, and removed by renaming it to ``.FILE.h5.partial.trash-...`` first; the next writer
sweeps such leftovers.

String attributes are stored as fixed-length UTF-8 (h5py hands them out as ``bytes``; the readers
here decode them): variable-length strings live in HDF5's global heap, which has no checksum, and
a damaged heap makes HDF5 loop forever (found by fuzzing).
"""
from __future__ import annotations

import glob
import json
import math
import os
import shutil
import time
import zlib
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from contextlib import contextmanager
from typing import Any, Iterable, Iterator, Sequence

import numpy as np
import torch

from spikingsim.formats.atomic import atomic_write, fsync_dir, refuse_overwrite, write_json
from spikingsim.checks import check_int, check_period
from spikingsim.formats.hdf5 import (H5_COMPRESSION_LEVEL, H5_LIBVER, attr_int, decode_h5_attrs, deflate, h5_errors,
                                     py_value, set_h5_attrs)
from spikingsim.formats.packing import pack_frames, packed_frame_bytes, unpack_frames

try:
    import fcntl
except ImportError:  # not POSIX: no advisory lock, the rest works
    fcntl = None  # type: ignore[assignment]

__all__ = ["SpikeH5Writer", "SpikeH5Dataset", "merge_shards", "finished_file_matches", "h5_info", "shard_range", "default_chunk_rows",
           "StoreError", "IncompleteFileError", "CorruptPartialError", "PARTIAL_SUFFIX", "SCHEMA_ATTRS"]

PARTIAL_SUFFIX = ".partial"
SCHEMA_ATTRS = ("height", "width", "frames", "frame_period_s", "bitorder", "model", "config", "seed", "source",
                "split", "spikingsim_version")
USER_ATTRS = ("model", "config", "seed", "source", "split")          # the caller must give these
SHARD_ATTRS = ("shard_index", "shard_count", "row_offset", "total_rows")
_BOOKKEEPING = ("complete", "rows_done", "kind", "merged_shards", "virtual")
_RESERVED = set(SCHEMA_ATTRS) | set(_BOOKKEEPING)
_FORMAT = "spikingsim-partial/1"
#: Written into a partial directory when the conversion stopped by an error that resuming would
#: repeat (bad data or settings, not an interruption); readers then do not advise --resume.
FAILED_FILE = "failed.json"
_CHUNK_TARGET_BYTES = 64 << 10   # raw chunk size: random access costs one chunk's inflate (~0.2 ms)
_INFLIGHT_BYTES = 64 << 20       # raw bytes queued for compression at most (bounded memory)
_LABEL_CHUNK = 1 << 16
_INDEX_DTYPE = np.dtype([("length", "<u8"), ("crc32", "<u8")])


class StoreError(ValueError):
    """A spike dataset file or partial conversion that cannot be used as asked."""


class IncompleteFileError(StoreError):
    """The file is an unfinished conversion; the message says how to resume it."""


class CorruptPartialError(StoreError):
    """A ``.partial`` conversion whose recorded progress does not match its data."""


# ---------------------------------------------------------------------------------------------
# small helpers


def _write_json_atomic(p: Path, obj: Any, fsync: bool) -> None:
    write_json(p, obj, indent=None, sort_keys=True, fsync=fsync, make_parents=False)


def _read_json(p: Path, what: str) -> dict:
    try:
        with open(p) as f:
            obj = json.load(f)
    except FileNotFoundError:
        raise CorruptPartialError(f"{what}: missing {p.name}") from None
    except (OSError, ValueError) as e:
        raise CorruptPartialError(f"{what}: unreadable {p.name} ({e})") from None
    if not isinstance(obj, dict):
        raise CorruptPartialError(f"{what}: {p.name} is not a JSON object")
    return obj


def _try_lock(folder: Path) -> int | None:
    """An exclusive advisory lock on ``folder/lock`` (released when the process dies), or None if held."""
    fd = os.open(folder / "lock", os.O_RDWR | os.O_CREAT, 0o644)
    if fcntl is None:
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _discard(folder: Path) -> None:
    """Remove a partial directory: first renamed away (atomic), so a kill mid-removal leaves no half partial."""
    trash = folder.with_name(f".{folder.name}.trash-{os.getpid()}-{time.monotonic_ns()}")
    os.rename(folder, trash)
    shutil.rmtree(trash, ignore_errors=True)


def _sweep_litter(part: Path) -> None:
    """Delete what killed runs left beside ``part``: trash being removed, partials being created."""
    if not part.parent.is_dir():
        return
    for q in part.parent.glob(f".{glob.escape(part.name)}.*"):
        if q.name.startswith(f".{part.name}.trash-"):
            shutil.rmtree(q, ignore_errors=True)
        elif q.name.startswith(f".{part.name}.new-") and q.is_dir():
            fd = _try_lock(q) if (q / "lock").exists() else None
            if fd is not None or not (q / "lock").exists():  # nobody is still creating it
                shutil.rmtree(q, ignore_errors=True)
            if fd is not None:
                os.close(fd)


def _partial_of(p: Path) -> Path | None:
    """The partial directory meant by ``p`` (a final name or a ``.partial`` name), if one exists."""
    if p.name.endswith(PARTIAL_SUFFIX):
        return p
    q = Path(str(p) + PARTIAL_SUFFIX)
    return q if q.exists() and not p.exists() else None


def raise_if_partial(p: str | os.PathLike) -> None:
    """Raise :class:`IncompleteFileError` if ``p`` names an unfinished conversion.

    ``p`` may be the ``FILE.h5.partial`` directory or the final ``FILE.h5`` when only the
    partial exists. Returns quietly otherwise.

    Raises:
        IncompleteFileError: with rows done / total and the command to finish it.
        FileNotFoundError: ``p`` ends in ``.partial`` but does not exist.
    """
    p = Path(p)
    part = _partial_of(p)
    if part is None:
        return
    if not part.exists():
        raise FileNotFoundError(f"path: no such file or partial conversion {str(part)!r}")
    final = Path(str(part)[: -len(PARTIAL_SUFFIX)])
    try:
        info = partial_info(part)
        done = f"{info['rows_done']} of {info['n_rows']} rows written"
    except (StoreError, OSError):
        info, done = {}, "progress unreadable"
    if info.get("failed"):
        raise IncompleteFileError(
            f"path: {str(final)!r} is an unfinished conversion ({done}, kept in {str(part)!r}) that stopped with "
            f"an error resuming would repeat: {info['failed']}; fix the cause and run the conversion again")
    raise IncompleteFileError(
        f"path: {str(final)!r} is an unfinished conversion ({done}, kept in {str(part)!r}); finish it by "
        f"running the same `spikingsim convert` command again with --resume")


def shard_range(n_rows: int, shard_index: int, shard_count: int, align: int = 1) -> tuple[int, int]:
    """Rows ``[start, stop)`` of shard ``shard_index`` of ``shard_count`` over ``n_rows`` rows.

    Shards are contiguous, cover ``0 .. n_rows-1`` exactly, and differ in size by at most
    ``align`` rows. With ``align`` = the writer's ``chunk_rows`` every boundary falls on a chunk
    boundary, so :func:`merge_shards` copies compressed chunks without recompressing.

    Raises:
        ValueError: naming the argument, if ``n_rows < 1``, ``shard_count < 1``,
            ``shard_index`` not in ``[0, shard_count)``, or ``align < 1``.

    Example:
        >>> [shard_range(10, i, 3) for i in range(3)]
        [(0, 3), (3, 6), (6, 10)]
        >>> shard_range(70000, 1, 4, align=16)
        (17504, 35008)
    """
    n_rows = check_int(n_rows, "n_rows")
    shard_count = check_int(shard_count, "shard_count")
    shard_index = check_int(shard_index, "shard_index", minimum=0)
    align = check_int(align, "align")
    if shard_index >= shard_count:
        raise ValueError(f"shard_index: expected 0 <= shard_index < shard_count = {shard_count}, got {shard_index}")
    units = -(-n_rows // align)
    start = min(n_rows, (shard_index * units // shard_count) * align)
    stop = min(n_rows, ((shard_index + 1) * units // shard_count) * align)
    return start, stop


def default_chunk_rows(frames: int, height: int, width: int) -> int:
    """Rows per HDF5 chunk: about 64 KiB of packed spikes, at least 1 (62.7 KB for MNIST at T=40).

    Example:
        >>> default_chunk_rows(40, 28, 28)
        16
    """
    row = check_int(frames, "frames") * packed_frame_bytes(height, width)
    return int(max(1, min(4096, _CHUNK_TARGET_BYTES // row)))


def _normalise_attrs(attrs: Any, frames: int, height: int, width: int) -> dict[str, Any]:
    """The attributes a dataset file gets, checked and in JSON-able form."""
    import spikingsim

    if not isinstance(attrs, dict) or not all(isinstance(k, str) for k in attrs):
        raise ValueError(f"attrs: expected a dict with str keys, got {type(attrs).__name__}")
    missing = [k for k in USER_ATTRS if k not in attrs]
    if missing:
        raise ValueError(f"attrs: missing required attribute(s) {missing} (need {list(USER_ATTRS)})")
    fixed = {"height", "width", "frames", "bitorder", "spikingsim_version"} | set(_BOOKKEEPING)
    clash = sorted(fixed & set(attrs))
    if clash:
        raise ValueError(f"attrs: {clash} are set by the writer itself; leave them out")
    out: dict[str, Any] = {}
    for k, v in attrs.items():
        if k == "config":
            if isinstance(v, str):
                try:
                    v = json.loads(v)
                except ValueError as e:
                    raise ValueError(f"attrs['config']: not a JSON string ({e})") from None
            try:
                v = json.dumps(v, sort_keys=True)
            except (TypeError, ValueError) as e:
                raise ValueError(f"attrs['config']: not JSON-serialisable ({e})") from None
        elif k == "seed" or k in SHARD_ATTRS:
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"attrs[{k!r}]: expected an int >= 0, got {v!r}")
            v = int(v)
        elif k == "frame_period_s":
            v = check_period(v, "attrs['frame_period_s']")
        elif isinstance(v, (np.generic,)):
            v = v.item()
        if not isinstance(v, (str, int, float, bool)):
            raise ValueError(f"attrs[{k!r}]: expected str, int, float or bool, got {type(v).__name__}")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"attrs[{k!r}]: must be finite, got {v!r}")
        out[k] = v
    for k in ("model", "source", "split"):
        if not isinstance(out[k], str):
            raise ValueError(f"attrs[{k!r}]: expected a str, got {out[k]!r}")
    shard = [k for k in ("shard_index", "shard_count", "row_offset") if k in out]
    if shard and len(shard) != 3:
        raise ValueError(f"attrs: shard files need all of shard_index, shard_count, row_offset; got only {shard}")
    if shard and out["shard_index"] >= out["shard_count"]:
        raise ValueError(f"attrs['shard_index']: {out['shard_index']} not below shard_count {out['shard_count']}")
    out.setdefault("frame_period_s", 25e-6)
    out.update(height=height, width=width, frames=frames, bitorder="little",
               spikingsim_version=spikingsim.__version__)
    return dict(sorted(out.items()))


# ---------------------------------------------------------------------------------------------
# the writer


class SpikeH5Writer:
    """Write a spike dataset row block by row block; survives ``kill -9`` and resumes bit-identically.

    Usage (the ``spikingsim convert`` loop)::

        with SpikeH5Writer(out, n_rows=N, height=H, width=W, frames=T,
                           attrs={"model": m, "config": cfg, "seed": s, "source": src, "split": sp},
                           resume=args.resume) as w:
            for start in range(w.rows_done, N, batch):        # continue where the file stops
                idx = torch.arange(start, min(N, start + batch))
                spikes = simulate(images[idx], T, m, seed=s, index=idx + row_offset)  # [n, T, 1, H, W]
                w.write(spikes, labels[idx])
            w.finish()                                        # -> out, complete=True

    Rows must be written in order, starting at :attr:`rows_done`. See the module docstring for
    the on-disk protocol. Leaving the ``with`` block by an exception keeps the partial conversion
    for a later ``resume=True``; leaving it normally with every row written finishes the file.

    Args:
        path: final file name (``.h5``/``.hdf5``). Work happens in ``path + ".partial"``.
        n_rows: N, number of rows (samples) in the finished file (for a shard: rows of the shard).
        height, width: frame size in pixels.
        frames: T, readout frames per row.
        attrs: at least ``model``, ``config`` (dict or JSON string), ``seed``, ``source``,
            ``split``; optional ``frame_period_s`` (default 25e-6), shard attributes
            ``shard_index``, ``shard_count``, ``row_offset`` (+ ``total_rows``) and any extra
            str/int/float/bool attributes.
        resume: continue an existing ``.partial`` (its manifest must match every argument above,
            else :class:`StoreError` lists the differences). With no partial, a finished file
            with the same attributes counts as done (``rows_done == n_rows``); otherwise it
            starts afresh (refused over an existing file unless ``overwrite``). ``resume=False`` discards any old partial.
        chunk_rows: rows per HDF5 chunk (default :func:`default_chunk_rows`, ~64 KiB; at most n_rows).
        compression_level: gzip level 0-9 (default 1: 2.65x on engine-simulated MNIST at T=40;
            levels 1-9 are compressed by libdeflate, 0 by zlib, see :func:`deflate`).
        compress_threads: background threads compressing chunks (the compressors release the
            GIL, so this overlaps with the simulation); 0 compresses inline.
        commit_interval_s: durable progress is recorded at most this often (and at close); a
            kill loses at most this much work (plus rows not yet filling a chunk).
        fsync: fsync data before recording progress (survives power loss too, not only kills).
        overwrite: a new conversion may replace a finished file at ``path`` (default: refuse,
            :class:`FileExistsError`; continuing a partial with ``resume`` needs no permission).

    Attributes:
        rows_done: rows durably stored - where the caller continues after opening.
        rows_written: rows accepted so far (>= rows_done).
        resumed: True if an existing partial conversion was continued.
        chunk_rows: R.

    Raises:
        ValueError: bad arguments (named); :class:`StoreError` when resuming a partial made with
            different arguments, or another live process holds it; :class:`CorruptPartialError`
            when the partial's data does not match its recorded progress (rerun without --resume).
    """

    def __init__(self, path: str | os.PathLike, *, n_rows: int, height: int, width: int, frames: int,
                 attrs: dict[str, Any], resume: bool = False, chunk_rows: int | None = None,
                 compression_level: int = H5_COMPRESSION_LEVEL, compress_threads: int = 1,
                 commit_interval_s: float = 1.0, fsync: bool = True, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.overwrite = bool(overwrite)
        if self.path.suffix.lower() not in (".h5", ".hdf5"):
            raise ValueError(f"path: expected a .h5 file name, got {str(path)!r}")
        self.partial_path = Path(str(self.path) + PARTIAL_SUFFIX)
        self.n_rows = check_int(n_rows, "n_rows")
        self.height = check_int(height, "height")
        self.width = check_int(width, "width")
        self.frames = check_int(frames, "frames")
        self.frame_bytes = packed_frame_bytes(self.height, self.width)
        self.chunk_rows = min(self.n_rows, default_chunk_rows(self.frames, self.height, self.width)
                              if chunk_rows is None else check_int(chunk_rows, "chunk_rows"))
        self.compression_level = check_int(compression_level, "compression_level", minimum=0, maximum=9)
        self.compress_threads = check_int(compress_threads, "compress_threads", minimum=0)
        try:
            self.commit_interval_s = float(commit_interval_s)
        except (TypeError, ValueError):
            raise ValueError(f"commit_interval_s: expected seconds >= 0, got {commit_interval_s!r}") from None
        if not self.commit_interval_s >= 0:
            raise ValueError(f"commit_interval_s: expected seconds >= 0, got {commit_interval_s!r}")
        self.fsync = bool(fsync)
        self.attrs = _normalise_attrs(attrs, self.frames, self.height, self.width)
        self.manifest = {"format": _FORMAT, "n_rows": self.n_rows, "height": self.height, "width": self.width,
                         "frames": self.frames, "chunk_rows": self.chunk_rows,
                         "compression": "gzip", "compression_level": self.compression_level, "attrs": self.attrs}
        self._row_bytes = self.frames * self.frame_bytes
        self._n_chunks_total = -(-self.n_rows // self.chunk_rows)
        self._lock_fd: int | None = None
        self._files: dict[str, Any] = {}
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._pending_rows = 0
        self._inflight: deque[tuple[Future | bytes, np.ndarray]] = deque()
        self._max_inflight = max(4, _INFLIGHT_BYTES // (self.chunk_rows * self._row_bytes))
        self._executor: ThreadPoolExecutor | None = None
        self._closed = False
        self._finished = False
        self.resumed = False
        self._already_final = False
        self._open(bool(resume))

    # -- opening -------------------------------------------------------------------------------

    def _lock(self, folder: Path | None = None) -> None:
        fd = _try_lock(folder or self.partial_path)
        if fd is None:
            raise StoreError(f"path: {str(self.partial_path)!r} is being written by another live process; "
                             f"wait for it or stop it first")
        self._lock_fd = fd

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing releases the flock
            self._lock_fd = None

    def _open(self, resume: bool) -> None:
        part = self.partial_path
        _sweep_litter(part)
        if part.exists() and not part.is_dir():
            raise StoreError(f"path: {str(part)!r} exists but is not a partial conversion directory; remove it")
        if resume and part.exists():
            self._lock()
            try:
                self._resume()
            except BaseException:
                self._unlock()
                raise
            return
        if resume and self.path.exists() and self._final_matches():
            self._already_final = True
            self.rows_done = self.rows_written = self.n_rows
            return
        if not self.path.parent.exists():
            raise ValueError(f"path: folder {str(self.path.parent)!r} does not exist")
        refuse_overwrite(self.path, self.overwrite)
        if part.exists():
            self._lock()  # refuses to delete a conversion another process is running
            self._unlock()
            _discard(part)
        # Build the new partial under a private name and rename it into place, so a partial
        # directory always has its manifest and progress (a kill while creating leaves only litter).
        new = part.with_name(f".{part.name}.new-{os.getpid()}")
        shutil.rmtree(new, ignore_errors=True)
        new.mkdir()
        self._lock(new)
        _write_json_atomic(new / "manifest.json", self.manifest, self.fsync)
        for name in ("chunks.bin", "index.bin", "labels.bin"):
            (new / name).touch()
        self._progress = {"rows_done": 0, "n_chunks": 0, "chunks_bytes": 0, "labels_crc32": 0}
        _write_json_atomic(new / "progress.json", self._progress, self.fsync)
        try:
            os.rename(new, part)
        except OSError:
            self._unlock()
            shutil.rmtree(new, ignore_errors=True)
            raise StoreError(f"path: {str(part)!r} appeared while starting; another process is converting to "
                             f"{str(self.path)!r}") from None
        if self.fsync:
            fsync_dir(part.parent)
        self.rows_done = self.rows_written = 0
        self._open_files()

    def _open_files(self) -> None:
        for name in ("chunks.bin", "index.bin", "labels.bin"):
            self._files[name] = open(self.partial_path / name, "r+b")
            self._files[name].seek(0, os.SEEK_END)
        self._labels_crc = int(self._progress["labels_crc32"])
        self._n_chunks = int(self._progress["n_chunks"])
        self._chunks_bytes = int(self._progress["chunks_bytes"])
        self._appended_rows = self.rows_done
        self._last_commit = time.monotonic()

    def _resume(self) -> None:
        part = self.partial_path
        what = f"cannot resume {str(part)!r}"
        old = _read_json(part / "manifest.json", what)
        diffs = []
        for k in sorted(set(old) | set(self.manifest)):
            if k == "attrs":
                oa, na = old.get("attrs", {}) or {}, self.manifest["attrs"]
                diffs += [f"{a}={oa.get(a)!r} (this run: {na.get(a)!r})" for a in sorted(set(oa) | set(na))
                          if oa.get(a) != na.get(a)]
            elif k not in self.manifest or old.get(k) != self.manifest[k]:
                diffs.append(f"{k}={old.get(k)!r} (this run: {self.manifest.get(k)!r})")
        if diffs:
            raise StoreError(f"{what}: it was started with different settings: {'; '.join(diffs)}. Repeat the "
                             f"original command with --resume, or run without --resume to start over")
        prog = _read_json(part / "progress.json", what)
        try:
            rows_done, n_chunks = int(prog["rows_done"]), int(prog["n_chunks"])
            chunks_bytes, labels_crc = int(prog["chunks_bytes"]), int(prog["labels_crc32"])
        except (KeyError, TypeError, ValueError):
            raise CorruptPartialError(f"{what}: progress.json is malformed; run without --resume to start over") from None
        R = self.chunk_rows
        expect_chunks = -(-rows_done // R)
        if not 0 <= rows_done <= self.n_rows or n_chunks != expect_chunks or (rows_done % R and rows_done != self.n_rows):
            raise CorruptPartialError(f"{what}: progress.json is inconsistent (rows_done={rows_done}, "
                                      f"n_chunks={n_chunks}); run without --resume to start over")
        sizes = {"chunks.bin": chunks_bytes, "index.bin": n_chunks * _INDEX_DTYPE.itemsize, "labels.bin": rows_done * 8}
        for name, need in sizes.items():
            have = (part / name).stat().st_size if (part / name).exists() else -1
            if have < need:
                raise CorruptPartialError(f"{what}: {name} holds {have} bytes but progress records {need}; "
                                          f"run without --resume to start over")
        index = np.fromfile(part / "index.bin", dtype=_INDEX_DTYPE, count=n_chunks)
        if int(index["length"].sum()) != chunks_bytes:
            raise CorruptPartialError(f"{what}: chunk index does not add up to the recorded {chunks_bytes} bytes; "
                                      f"run without --resume to start over")
        with open(part / "chunks.bin", "rb") as f:
            for c, (length, crc) in enumerate(index.tolist()):
                if zlib.crc32(f.read(length)) != crc:
                    raise CorruptPartialError(f"{what}: chunk {c} fails its CRC check; run without --resume to "
                                              f"start over")
        with open(part / "labels.bin", "rb") as f:
            if zlib.crc32(f.read(rows_done * 8)) != labels_crc:
                raise CorruptPartialError(f"{what}: labels fail their CRC check; run without --resume to start over")
        for name, need in sizes.items():  # drop whatever a kill left past the recorded progress
            os.truncate(part / name, need)
        (part / "assembling.h5").unlink(missing_ok=True)
        (part / FAILED_FILE).unlink(missing_ok=True)  # the user says the cause is fixed
        self._progress = {"rows_done": rows_done, "n_chunks": n_chunks, "chunks_bytes": chunks_bytes,
                          "labels_crc32": labels_crc}
        self.rows_done = self.rows_written = rows_done
        self.resumed = True
        if rows_done == self.n_rows and self.path.exists() and self._final_matches():
            # killed after the final rename but before the clean-up: the file is already done
            self._unlock()
            _discard(part)
            self._already_final = True
            return
        self._open_files()

    def _final_matches(self) -> bool:
        return _file_matches(self.path, self.n_rows, self.attrs, (self.chunk_rows, self.frames, self.frame_bytes))

    # -- writing -------------------------------------------------------------------------------

    def _as_packed(self, spikes: Any) -> np.ndarray:
        T, H, W, B = self.frames, self.height, self.width, self.frame_bytes
        if isinstance(spikes, np.ndarray):
            spikes = torch.from_numpy(np.ascontiguousarray(spikes))
        if not isinstance(spikes, torch.Tensor):
            raise ValueError(f"spikes: expected a tensor, got {type(spikes).__name__}")
        if spikes.dtype == torch.uint8 and spikes.ndim == 3:
            if tuple(spikes.shape[1:]) != (T, B):
                raise ValueError(f"spikes: packed block must be uint8 [n, {T}, {B}], got shape {tuple(spikes.shape)}")
            packed = spikes.detach().cpu().numpy()
            pad = B * 8 - H * W
            if pad and (packed[..., -1] >> (8 - pad)).any():
                packed = packed.copy()  # padding bits must be zero so files are reproducible
                packed[..., -1] &= np.uint8((1 << (8 - pad)) - 1)
            return np.ascontiguousarray(packed)
        if spikes.dtype != torch.bool:
            raise ValueError(f"spikes: expected bool [n, T, 1, H, W] / [n, T, H, W] or packed uint8 [n, T, B], got "
                             f"dtype {spikes.dtype} shape {tuple(spikes.shape)}")
        s = spikes
        if s.ndim == 5 and s.shape[2] == 1:
            s = s[:, :, 0]
        if s.ndim != 4 or tuple(s.shape[1:]) != (T, H, W):
            raise ValueError(f"spikes: expected bool [n, {T}, 1, {H}, {W}] or [n, {T}, {H}, {W}], got shape "
                             f"{tuple(spikes.shape)}")
        return pack_frames(s).cpu().numpy()

    @staticmethod
    def _as_labels(labels: Any, n: int) -> np.ndarray:
        if isinstance(labels, torch.Tensor):
            labels = labels.detach().cpu().numpy()
        lab = np.asarray(labels)
        if lab.dtype.kind not in "iu" or lab.ndim != 1 or lab.shape[0] != n:
            raise ValueError(f"labels: expected {n} integer labels [n], got dtype {lab.dtype} shape {lab.shape}")
        if lab.dtype.kind == "u" and lab.size and int(lab.max()) > np.iinfo(np.int64).max:
            raise ValueError("labels: values do not fit in int64")
        return lab.astype("<i8")

    def write(self, spikes: Any, labels: Any, *, start: int | None = None) -> None:
        """Append the next ``n`` rows.

        Args:
            spikes: the rows ``[rows_written, rows_written + n)``: ``torch.bool``
                ``[n, T, 1, H, W]`` or ``[n, T, H, W]`` (packed here, on its device), or already
                packed ``uint8`` ``[n, T, ceil(H*W/8)]`` (tensor or array).
            labels: ``[n]`` integers (tensor, array or list).
            start: optional row index of ``spikes[0]``; checked against :attr:`rows_written` so a
                resumed loop that starts at the wrong row fails instead of shifting rows.

        Raises:
            ValueError: wrong shape/dtype, ``start`` not the next row, more rows than ``n_rows``
                in total, or the writer is closed.
        """
        if self._closed or self._already_final:
            raise ValueError(f"write: the writer for {str(self.path)!r} is "
                             f"{'already complete' if self._already_final else 'closed'}")
        if start is not None and start != self.rows_written:
            raise ValueError(f"start: the next row to write is {self.rows_written}, got start={start!r}")
        packed = self._as_packed(spikes)
        n = packed.shape[0]
        lab = self._as_labels(labels, n)
        if self.rows_written + n > self.n_rows:
            raise ValueError(f"spikes: {n} more rows would make {self.rows_written + n}, beyond n_rows = {self.n_rows}")
        if n == 0:
            return
        self._pending.append((packed, lab))
        self._pending_rows += n
        self.rows_written += n
        self._submit_chunks()
        self._drain(block=False)
        self._maybe_commit(force=False)

    def _take(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        parts, labs, got = [], [], 0
        while got < k:
            packed, lab = self._pending[0]
            use = min(k - got, packed.shape[0])
            parts.append(packed[:use])
            labs.append(lab[:use])
            got += use
            if use == packed.shape[0]:
                self._pending.pop(0)
            else:
                self._pending[0] = (packed[use:], lab[use:])
        self._pending_rows -= k
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)), np.concatenate(labs)

    def _submit_chunks(self) -> None:
        R = self.chunk_rows
        while self._pending_rows >= R or (self.rows_written == self.n_rows and self._pending_rows > 0):
            k = min(R, self._pending_rows)
            rows, labs = self._take(k)
            if k < R:  # the edge chunk: HDF5 stores it full size, zero-filled
                full = np.zeros((R, self.frames, self.frame_bytes), np.uint8)
                full[:k] = rows
                rows = full
            raw = np.ascontiguousarray(rows)
            if self.compress_threads:
                if self._executor is None:
                    self._executor = ThreadPoolExecutor(self.compress_threads, thread_name_prefix="h5compress")
                job: Future | bytes = self._executor.submit(deflate, memoryview(raw).cast("B"),
                                                            self.compression_level)
            else:
                job = deflate(memoryview(raw).cast("B"), self.compression_level)
            self._inflight.append((job, labs))
            if len(self._inflight) > self._max_inflight:
                self._drain(block=True, keep=self._max_inflight // 2)

    def _drain(self, block: bool, keep: int = 0) -> None:
        """Append compressed chunks, in order, to the spool files."""
        cf, xf, lf = self._files["chunks.bin"], self._files["index.bin"], self._files["labels.bin"]
        while len(self._inflight) > keep:
            job, labs = self._inflight[0]
            if isinstance(job, Future):
                if not block and not job.done():
                    break
                data = job.result()
            else:
                data = job
            self._inflight.popleft()
            cf.write(data)
            xf.write(np.array([(len(data), zlib.crc32(data))], dtype=_INDEX_DTYPE).tobytes())
            lb = labs.tobytes()
            lf.write(lb)
            self._labels_crc = zlib.crc32(lb, self._labels_crc)
            self._n_chunks += 1
            self._chunks_bytes += len(data)
            self._appended_rows += len(labs)

    def _maybe_commit(self, force: bool) -> None:
        if self._appended_rows == self.rows_done:
            return
        if not force and time.monotonic() - self._last_commit < self.commit_interval_s:
            return
        for f in self._files.values():  # the data first ...
            f.flush()
            if self.fsync:
                os.fsync(f.fileno())
        self._progress = {"rows_done": self._appended_rows, "n_chunks": self._n_chunks,
                          "chunks_bytes": self._chunks_bytes, "labels_crc32": self._labels_crc}
        _write_json_atomic(self.partial_path / "progress.json", self._progress, self.fsync)  # ... then the claim
        self.rows_done = self._appended_rows
        self._last_commit = time.monotonic()

    def flush(self) -> None:
        """Make every row that fills a whole chunk durable now (rows_done catches up)."""
        if self._closed or self._already_final:
            return
        self._submit_chunks()
        self._drain(block=True)
        self._maybe_commit(force=True)

    # -- finishing -----------------------------------------------------------------------------

    def finish(self) -> Path:
        """Write the finished HDF5 file and move it to :attr:`path`; returns the path.

        Raises:
            ValueError: if fewer than ``n_rows`` rows were written.
        """
        if self._finished or self._already_final:
            self._finished = True
            self._release()
            return self.path
        if self._closed:
            raise ValueError(f"finish: the writer for {str(self.path)!r} is closed")
        if self.rows_written != self.n_rows:
            raise ValueError(f"finish: only {self.rows_written} of n_rows = {self.n_rows} rows were written")
        self.flush()
        for f in self._files.values():
            f.close()
        self._files = {}
        tmp = self.partial_path / "assembling.h5"
        self._assemble(tmp)
        os.replace(tmp, self.path)
        if self.fsync:
            fsync_dir(self.path.parent)
        self._finished = True
        self._release()
        _discard(self.partial_path)
        return self.path

    def _assemble(self, tmp: Path) -> None:
        part, R, N = self.partial_path, self.chunk_rows, self.n_rows
        index = np.fromfile(part / "index.bin", dtype=_INDEX_DTYPE, count=self._n_chunks)
        labels = np.fromfile(part / "labels.bin", dtype="<i8", count=N)
        if len(index) != self._n_chunks_total or len(labels) != N:
            raise CorruptPartialError(f"finish: {str(part)!r} holds {len(index)} chunks / {len(labels)} labels, "
                                      f"expected {self._n_chunks_total} / {N}")

        def chunks() -> Iterable[bytes]:
            with open(part / "chunks.bin", "rb") as cf:
                for c, (length, crc) in enumerate(index.tolist()):
                    data = cf.read(length)
                    if zlib.crc32(data) != crc:
                        raise CorruptPartialError(f"finish: chunk {c} of {str(part)!r} fails its CRC check")
                    yield data

        _write_from_chunks(tmp, chunks(), labels, frames=self.frames, frame_bytes=self.frame_bytes,
                           chunk_rows=R, level=self.compression_level,
                           attrs=dict(self.attrs, complete=True, rows_done=N, kind="dataset"), fsync=self.fsync)

    # -- closing -------------------------------------------------------------------------------

    def _release(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        self._unlock()
        self._closed = True

    def mark_failed(self, error: str) -> None:
        """Record in the partial that an error stopped the conversion which resuming would repeat.

        Rows already durable stay; :func:`raise_if_partial` then reports the error instead of
        advising ``--resume``.
        """
        if self.partial_path.is_dir():
            _write_json_atomic(self.partial_path / FAILED_FILE, {"error": error, "rows_done": self.rows_done},
                               self.fsync)

    def close(self) -> None:
        """Stop without finishing: whole chunks written so far become durable; the partial stays."""
        if self._closed:
            return
        if not self._already_final and not self._finished and self._files:
            try:
                self._drain(block=True)
                self._maybe_commit(force=True)
            finally:
                self._release()
        else:
            self._release()

    def __enter__(self) -> "SpikeH5Writer":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            if not self._closed and not self._finished and self.rows_written == self.n_rows:
                self.finish()
            else:
                self.close()
            return
        try:  # keep what is durable; never hide the exception that ended the block
            self.close()
        except Exception:
            self._release()

    def __repr__(self) -> str:
        return (f"SpikeH5Writer({str(self.path)!r}, rows_done={self.rows_done}/{self.n_rows}, "
                f"T={self.frames}, H={self.height}, W={self.width}, chunk_rows={self.chunk_rows})")


def finished_file_matches(path: str | os.PathLike, *, n_rows: int, height: int, width: int, frames: int,
                          attrs: dict[str, Any], chunk_rows: int | None = None) -> bool:
    """True if ``path`` is the finished file a :class:`SpikeH5Writer` with these arguments makes.

    That is: a complete spike dataset of ``n_rows`` rows of ``frames`` frames of ``height`` x
    ``width``, chunked like the writer (``chunk_rows``, default :func:`default_chunk_rows`),
    whose attributes (bookkeeping aside) equal ``attrs`` as the writer normalises them. A resumed
    conversion counts such a file as done.

    Raises:
        ValueError: bad ``attrs`` (as :class:`SpikeH5Writer` would).
    """
    n_rows, frames = check_int(n_rows, "n_rows"), check_int(frames, "frames")
    height, width = check_int(height, "height"), check_int(width, "width")
    R = min(n_rows, default_chunk_rows(frames, height, width) if chunk_rows is None else chunk_rows)
    return _file_matches(Path(path), n_rows, _normalise_attrs(attrs, frames, height, width),
                         (R, frames, packed_frame_bytes(height, width)))


def _file_matches(path: Path, n_rows: int, attrs: dict[str, Any], chunks: tuple[int, int, int]) -> bool:
    import h5py

    if not path.is_file():
        return False
    try:
        with h5py.File(path, "r") as f:
            meta = validate_dataset(f, path, require_complete=True)
            have = {k: py_value(v) for k, v in f.attrs.items() if k not in _BOOKKEEPING}
            have_chunks = f["spikes"].chunks
    except (ValueError, OSError):
        return False
    return meta["n_rows"] == n_rows and have == attrs and have_chunks == chunks


def _write_from_chunks(dest: Path, chunks: Iterable[bytes], labels: np.ndarray, *, frames: int, frame_bytes: int,
                       chunk_rows: int, level: int, attrs: dict[str, Any], fsync: bool) -> None:
    """Write a finished spike dataset file from its compressed ``spikes`` chunks, in row order.

    The one place finished files are laid out: the writer's :meth:`SpikeH5Writer.finish` and
    :func:`merge_shards` of chunk-aligned shards both call it with the same chunks, labels and
    attributes, so their files are byte for byte the same.
    """
    import h5py

    N, R = int(labels.shape[0]), chunk_rows
    with h5py.File(dest, "w", libver=H5_LIBVER) as f:
        ds = f.create_dataset("spikes", shape=(N, frames, frame_bytes), dtype=np.uint8,
                              chunks=(R, frames, frame_bytes), compression="gzip", compression_opts=level)
        for c, data in enumerate(chunks):
            ds.id.write_direct_chunk((c * R, 0, 0), data)
        f.create_dataset("labels", data=labels.astype(np.int64), chunks=(min(N, _LABEL_CHUNK),),
                         compression="gzip", compression_opts=level)
        set_h5_attrs(f, attrs)
    if fsync:
        with open(dest, "rb+") as fh:
            os.fsync(fh.fileno())


def partial_info(path: str | os.PathLike) -> dict[str, Any]:
    """What an unfinished conversion directory ``FILE.h5.partial`` holds (for ``spikingsim info``).

    Raises:
        FileNotFoundError: no such partial directory.
        CorruptPartialError: if its manifest/progress cannot be read.
    """
    part = Path(path)
    if not part.name.endswith(PARTIAL_SUFFIX):
        part = Path(str(part) + PARTIAL_SUFFIX)
    what = f"path: {str(part)!r}"
    if not part.is_dir():
        raise FileNotFoundError(f"path: no partial conversion {str(part)!r}")
    man = _read_json(part / "manifest.json", what)
    prog = _read_json(part / "progress.json", what)
    try:
        n, t, h, w = (int(man[k]) for k in ("n_rows", "frames", "height", "width"))
        done = int(prog["rows_done"])
    except (KeyError, TypeError, ValueError):
        raise CorruptPartialError(f"{what}: malformed manifest/progress") from None
    attrs = man.get("attrs", {}) if isinstance(man.get("attrs"), dict) else {}
    failed = None
    if (part / FAILED_FILE).is_file():
        try:
            failed = str(_read_json(part / FAILED_FILE, what).get("error"))
        except StoreError:
            failed = "unreadable failure record"
    return {"failed": failed, "path": str(part), "kind": "partial", "final_path": str(part)[: -len(PARTIAL_SUFFIX)], "complete": False,
            "n_rows": n, "rows_done": done, "shape": [n, t, h, w], "frames": t, "height": h, "width": w,
            "frame_period_s": attrs.get("frame_period_s"), "chunk_rows": man.get("chunk_rows"), "attrs": attrs}


# ---------------------------------------------------------------------------------------------
# reading


def validate_dataset(f: Any, p: Path, require_complete: bool = True) -> dict[str, Any]:
    """Check an open h5py file against the spike dataset schema; return its shape and attributes.

    Raises:
        StoreError: missing datasets/attributes, wrong dtypes or shapes (a foreign file).
        IncompleteFileError: if ``require_complete`` and the ``complete`` attribute is missing/False.
    """
    import h5py

    name = str(p)
    missing = [k for k in ("spikes", "labels") if k not in f or not isinstance(f[k], h5py.Dataset)]
    if missing:
        raise StoreError(f"path: {name!r} is not a spikingsim spike dataset: missing dataset(s) {missing} "
                         f"(found {sorted(f.keys())})")
    absent = [k for k in SCHEMA_ATTRS if k not in f.attrs]
    if absent:
        raise StoreError(f"path: {name!r} is not a spikingsim spike dataset: missing attribute(s) {absent}")
    h, w, t = (attr_int(f.attrs, k, p) for k in ("height", "width", "frames"))
    if py_value(f.attrs["bitorder"]) != "little":
        raise StoreError(f"path: {name!r} has bitorder={py_value(f.attrs['bitorder'])!r}; only 'little' is supported")
    ds, lab = f["spikes"], f["labels"]
    b = packed_frame_bytes(h, w)
    if ds.dtype != np.uint8 or ds.ndim != 3 or tuple(ds.shape[1:]) != (t, b):
        raise StoreError(f"path: {name!r} 'spikes' must be uint8 [N, {t}, {b}] for {t} frames of {h} x {w}, got "
                         f"{ds.dtype} {ds.shape}")
    if lab.ndim != 1 or lab.dtype.kind not in "iu" or lab.shape[0] != ds.shape[0]:
        raise StoreError(f"path: {name!r} 'labels' must be int64 [{ds.shape[0]}], got {lab.dtype} {lab.shape}")
    # Our writer never leaves an unfinished file at a final name and marks every file it finishes
    # complete=True; a file written by other tools to the docs/design.md schema alone has no such
    # attribute and is accepted. Only an explicit complete=False (an unfinished file) is refused.
    if require_complete and "complete" in f.attrs and not bool(py_value(f.attrs.get("complete"))):
        raise IncompleteFileError(
            f"path: {name!r} is not marked complete (attribute complete={py_value(f.attrs.get('complete'))!r}): the "
            f"conversion that wrote it did not finish. Run the same `spikingsim convert` command again with --resume")
    if require_complete and ds.is_virtual:
        for vs in ds.virtual_sources():
            src = Path(vs.file_name)
            src = src if src.is_absolute() else p.parent / src
            if vs.file_name != "." and not src.exists():
                raise StoreError(f"path: {name!r} is a virtual dataset whose source {vs.file_name!r} is missing "
                                 f"(looked for {str(src)!r}); keep the shard files next to it")
    return {"n_rows": int(ds.shape[0]), "frames": t, "height": h, "width": w, "frame_bytes": b,
            "frame_period_s": float(py_value(f.attrs["frame_period_s"])),
            "attrs": decode_h5_attrs(f)}


@contextmanager
def open_finished(p: Path, what: str) -> Iterator[tuple[Any, dict[str, Any]]]:
    """Open a finished spike dataset for reading: ``(h5py.File, validate_dataset(...))``.

    Raises:
        IncompleteFileError: ``p`` is an unfinished conversion. FileNotFoundError: no such file
        (naming ``what``). ValueError: a damaged or foreign file.
    """
    import h5py

    raise_if_partial(p)
    if not p.exists():
        raise FileNotFoundError(f"{what}: no such file {str(p)!r}")
    with h5_errors(p):
        with h5py.File(p, "r") as f:
            yield f, validate_dataset(f, p, require_complete=True)


class SpikeH5Dataset(torch.utils.data.Dataset):
    """A finished spike dataset ``.h5`` as a map-style torch Dataset.

    Item ``i`` is ``(spikes, label)``: ``torch.bool`` ``[T, 1, H, W]`` (or, with
    ``return_packed``, the stored ``uint8`` ``[T, ceil(H*W/8)]``) and an ``int``. The HDF5 file
    is opened lazily in the process that reads (and reopened after a fork), so the dataset is
    safe in a DataLoader with ``num_workers > 0``. Batched reads (``__getitems__``, used by the
    DataLoader) fetch a batch's rows in one HDF5 read.

    Args:
        path: a complete spike dataset file (also a virtual one made by :func:`merge_shards`).
        unpack_device: device to unpack on and return spikes on (e.g. ``"cuda"`` in the main
            process). In DataLoader workers prefer ``return_packed=True`` and unpack the batch
            on the GPU with :func:`spikingsim.formats.packing.unpack_frames` (8x less to copy).
        return_packed: return the packed uint8 frames instead of unpacking.
        in_memory: read all packed rows into RAM once (N*T*B bytes; 274 MB for all of MNIST at
            T=40) for the fastest random access; workers forked later share it.

    Attributes:
        height, width, frames, frame_period_s, attrs (dict), labels (int64 ndarray [N]),
        targets (int64 tensor [N]).

    Raises:
        IncompleteFileError: the file is unfinished (``.partial``, or ``complete`` missing/False);
            the message says to rerun the conversion with ``--resume``.
        StoreError: not a spike dataset (missing datasets/attributes), unreadable HDF5, or a virtual
            file whose shards are missing.
        FileNotFoundError: no such file.

    Example:
        >>> ds = SpikeH5Dataset("mnist_test.h5")                                   # doctest: +SKIP
        >>> x, y = ds[0]; x.shape, x.dtype, y                                       # doctest: +SKIP
        (torch.Size([40, 1, 28, 28]), torch.bool, 7)
    """

    def __init__(self, path: str | os.PathLike, unpack_device: str | torch.device | None = None,
                 return_packed: bool = False, in_memory: bool = False) -> None:
        p = Path(path)
        with open_finished(p, "path") as (f, meta):
            self.labels = np.asarray(f["labels"][:], dtype=np.int64)
            packed = np.asarray(f["spikes"][:]) if in_memory else None
        self.path = p
        self.height, self.width, self.frames = meta["height"], meta["width"], meta["frames"]
        self.frame_bytes, self.frame_period_s, self.attrs = meta["frame_bytes"], meta["frame_period_s"], meta["attrs"]
        self.targets = torch.from_numpy(self.labels)
        self.unpack_device = torch.device(unpack_device) if unpack_device is not None else None
        self.return_packed = bool(return_packed)
        self._packed = packed
        self._file: Any = None
        self._ds: Any = None
        self._pid: int | None = None

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def _spikes(self) -> Any:
        import h5py

        if self._file is None or self._pid != os.getpid():
            # A handle inherited through fork is not safe to use: open our own. Keep the dataset
            # object: its chunk cache (32 MiB) lives only as long as it, and a cache miss costs a
            # whole chunk's inflate.
            self._file = h5py.File(self.path, "r", rdcc_nbytes=32 << 20, rdcc_nslots=10007)
            self._ds = self._file["spikes"]
            self._pid = os.getpid()
        return self._ds

    def _index(self, i: Any) -> int:
        if isinstance(i, torch.Tensor) and i.ndim == 0:
            i = i.item()
        if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"index {i} out of range for {n} rows")
        return int(i) % n

    def _rows(self, idx: np.ndarray) -> np.ndarray:
        """Packed rows ``[k, T, B]`` for indices ``idx`` (any order, duplicates allowed)."""
        if self._packed is not None:
            return self._packed[idx]
        ds = self._spikes()
        if len(idx) == 1:
            return ds[int(idx[0]):int(idx[0]) + 1]
        uniq, inverse = np.unique(idx, return_inverse=True)
        # Read runs of nearby rows as contiguous slices: h5py's point selections (ds[list]) cost
        # several times more per row, and rows closer than a chunk share the chunk's inflate anyway.
        gap = max(1, ds.chunks[0] if ds.chunks else 1)
        cuts = np.flatnonzero(np.diff(uniq) > gap) + 1
        parts = [ds[int(run[0]):int(run[-1]) + 1][run - run[0]] for run in np.split(uniq, cuts)]
        block = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return block[inverse.reshape(-1)]

    def _items(self, packed: np.ndarray, idx: np.ndarray) -> list[tuple[torch.Tensor, int]]:
        x = torch.from_numpy(np.ascontiguousarray(packed))
        if self.unpack_device is not None:
            x = x.to(self.unpack_device)
        if not self.return_packed:
            x = unpack_frames(x, self.height, self.width).unsqueeze(2)  # [k, T, 1, H, W]
        labels = self.labels[idx].tolist()
        return [(x[j], labels[j]) for j in range(len(labels))]

    def _read(self, idx: np.ndarray) -> np.ndarray:
        try:
            return self._rows(idx)
        except (OSError, RuntimeError, KeyError) as e:  # a damaged chunk: HDF5 reports a filter/read failure
            rows = idx[:3].tolist()
            raise StoreError(f"path: {str(self.path)!r} rows {rows}{'...' if len(idx) > 3 else ''} cannot be read, "
                             f"the file is damaged ({type(e).__name__}: {e})") from None

    def __getitem__(self, i: Any) -> tuple[torch.Tensor, int]:
        idx = np.array([self._index(i)])
        return self._items(self._read(idx), idx)[0]

    def __getitems__(self, indices: Sequence[int]) -> list[tuple[torch.Tensor, int]]:
        idx = np.array([self._index(i) for i in indices], dtype=np.int64)
        if idx.size == 0:
            return []
        return self._items(self._read(idx), idx)

    def close(self) -> None:
        """Close this process's HDF5 handle (reopened on the next access)."""
        if getattr(self, "_file", None) is not None:
            try:
                self._file.close()
            except Exception:
                pass
        self._file = self._ds = None
        self._pid = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_file"], state["_ds"], state["_pid"] = None, None, None  # HDF5 handles do not cross processes
        return state

    def __del__(self) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"SpikeH5Dataset({str(self.path)!r}, N={len(self)}, T={self.frames}, H={self.height}, "
                f"W={self.width}, model={self.attrs.get('model')!r})")


# ---------------------------------------------------------------------------------------------
# merging shards


def merge_shards(shard_paths: Iterable[str | os.PathLike], out_path: str | os.PathLike,
                 virtual: bool = False, overwrite: bool = False, as_single_conversion: bool = False) -> Path:
    """Join shard files (from ``convert --shard I/N``) into one spike dataset file.

    Every shard must be a complete spike dataset with ``shard_index``, ``shard_count`` and
    ``row_offset`` attributes, all other attributes (model, config, seed, source, split, size,
    frames, version) equal, indices ``0 .. shard_count-1`` each once, and rows that tile
    ``0 .. N-1`` without gap or overlap (checked against ``total_rows`` where recorded).

    Args:
        shard_paths: the shard files, any order.
        out_path: output ``.h5``; written under a temporary name, then moved into place.
        virtual: False copies the data (compressed chunks are copied verbatim when shard
            boundaries fall on chunk boundaries, see :func:`shard_range`; otherwise recompressed);
            True writes an HDF5 virtual dataset that refers to the shards by paths relative to
            ``out_path``'s folder (keep them together).
        overwrite: replace an existing ``out_path`` (default: refuse, :class:`FileExistsError`).
        as_single_conversion: give the output exactly the attributes the unsharded conversion
            writes (no ``merged_shards`` / ``virtual`` bookkeeping), so nothing in it depends on
            how many shards made it; with chunk-aligned shards the file is then byte for byte the
            single-process file (what ``torchrun ... spikingsim convert`` relies on). Not with
            ``virtual``.

    Returns:
        ``out_path``.

    Raises:
        ValueError/StoreError: naming ``shard_paths`` and the file at fault: not complete, not a
            shard, inconsistent attributes, duplicated or missing shard indices, gaps or overlaps.

    Example:
        >>> merge_shards(["mnist.0of2.h5", "mnist.1of2.h5"], "mnist.h5")   # doctest: +SKIP
    """
    import h5py

    paths = [Path(x) for x in shard_paths]
    out = Path(out_path)
    if not paths:
        raise ValueError("shard_paths: expected at least one shard file, got none")
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"out_path: expected a .h5 file name, got {str(out_path)!r}")
    if virtual and as_single_conversion:
        raise ValueError("as_single_conversion: a virtual dataset refers to its shards; it cannot be the single file")
    if any(out.resolve() == q.resolve() for q in paths):
        raise ValueError(f"out_path: {str(out)!r} is also one of the shards")
    refuse_overwrite(out, overwrite, "out_path")
    shards = []
    for q in paths:
        with open_finished(q, "shard_paths") as (f, meta):
            ds = f["spikes"]
            meta.update(path=q, chunks=ds.chunks, compression=ds.compression,
                        compression_opts=ds.compression_opts, virtual=ds.is_virtual)
        a = meta["attrs"]
        lacking = [k for k in ("shard_index", "shard_count", "row_offset") if k not in a]
        if lacking:
            raise StoreError(f"shard_paths: {str(q)!r} is not a shard (no {lacking} attributes); shards come from "
                             f"`spikingsim convert --shard I/N`")
        shards.append(meta)
    ref = shards[0]
    common = {k: v for k, v in ref["attrs"].items() if k not in SHARD_ATTRS and k not in _BOOKKEEPING}
    for s in shards[1:]:
        mine = {k: v for k, v in s["attrs"].items() if k not in SHARD_ATTRS and k not in _BOOKKEEPING}
        for k in sorted(set(common) | set(mine)):
            if common.get(k) != mine.get(k):
                raise StoreError(f"shard_paths: {str(s['path'])!r} has {k}={mine.get(k)!r} but {str(ref['path'])!r} has "
                                 f"{k}={common.get(k)!r}; shards of one conversion must agree")
    count = int(ref["attrs"]["shard_count"])
    seen: dict[int, Path] = {}
    for s in shards:
        a = s["attrs"]
        if int(a["shard_count"]) != count:
            raise StoreError(f"shard_paths: {str(s['path'])!r} says shard_count={a['shard_count']}, "
                             f"{str(ref['path'])!r} says {count}")
        i = int(a["shard_index"])
        if i in seen:
            raise StoreError(f"shard_paths: shard index {i} appears twice ({str(seen[i])!r} and {str(s['path'])!r})")
        seen[i] = s["path"]
    if len(seen) != count:
        missing = sorted(set(range(count)) - set(seen))
        raise StoreError(f"shard_paths: got {len(seen)} of {count} shards; missing shard index(es) {missing}")
    shards.sort(key=lambda s: int(s["attrs"]["row_offset"]))
    pos = 0
    for s in shards:
        off = int(s["attrs"]["row_offset"])
        if off != pos:
            kind = "gap" if off > pos else "overlap"
            raise StoreError(f"shard_paths: {kind} at row {min(off, pos)}: {str(s['path'])!r} starts at row_offset "
                             f"{off} but the shards before it end at row {pos}")
        pos += s["n_rows"]
    totals = {int(s["attrs"]["total_rows"]) for s in shards if "total_rows" in s["attrs"]}
    if totals and totals != {pos}:
        raise StoreError(f"shard_paths: the shards cover rows 0..{pos - 1} but record total_rows={sorted(totals)}")
    N, T, B = pos, ref["frames"], ref["frame_bytes"]
    # the key order of the writer's own files (sorted, then the bookkeeping), so files compare equal
    attrs = dict(sorted(common.items()), complete=True, rows_done=N, kind="dataset")
    if not as_single_conversion:
        attrs.update(merged_shards=count, virtual=bool(virtual))
    R, level = _merge_layout(ref, T, B)

    def write(tmp: Path) -> None:
        if not virtual and all(_copies_verbatim(s, R, T, B, level, k == len(shards) - 1) for k, s in enumerate(shards)):
            labels = np.concatenate([_read_labels(s["path"]) for s in shards])
            _write_from_chunks(tmp, _shard_chunks(shards, R), labels, frames=T, frame_bytes=B, chunk_rows=R,
                               level=level, attrs=attrs, fsync=False)
        else:
            with h5py.File(tmp, "w", libver=H5_LIBVER, rdcc_nbytes=64 << 20) as f:
                if virtual:
                    _merge_virtual(f, shards, out, N, T, B)
                else:
                    _merge_copy(f, shards, N, T, B)
                set_h5_attrs(f, attrs)
    atomic_write(out, write)
    return out


def _merge_virtual(f: Any, shards: list[dict], out: Path, N: int, T: int, B: int) -> None:
    import h5py

    sp = h5py.VirtualLayout(shape=(N, T, B), dtype=np.uint8)
    lb = h5py.VirtualLayout(shape=(N,), dtype=np.int64)
    for s in shards:
        off, n = int(s["attrs"]["row_offset"]), s["n_rows"]
        rel = os.path.relpath(Path(s["path"]).resolve(), out.resolve().parent)
        sp[off:off + n] = h5py.VirtualSource(rel, "spikes", shape=(n, T, B))
        lb[off:off + n] = h5py.VirtualSource(rel, "labels", shape=(n,))
    f.create_virtual_dataset("spikes", sp, fillvalue=0)
    f.create_virtual_dataset("labels", lb, fillvalue=-1)


def _merge_layout(ref: dict, T: int, B: int) -> tuple[int, int]:
    """Chunk rows and gzip level of a merged file: those of the first shard."""
    R = ref["chunks"][0] if ref["chunks"] else default_chunk_rows(T, 1, B * 8)
    level = ref["compression_opts"] if ref["compression"] == "gzip" else H5_COMPRESSION_LEVEL
    return R, level


def _copies_verbatim(s: dict, R: int, T: int, B: int, level: int, last: bool) -> bool:
    """Whether shard ``s``'s compressed chunks are chunks of the merged file as they are."""
    off, n = int(s["attrs"]["row_offset"]), s["n_rows"]
    return (not s["virtual"] and s["chunks"] == (R, T, B) and s["compression"] == "gzip"
            and s["compression_opts"] == level and off % R == 0 and (last or n % R == 0))


def _read_labels(path: Path) -> np.ndarray:
    import h5py

    with h5py.File(path, "r") as g:
        return np.asarray(g["labels"][:], dtype=np.int64)


def _shard_chunks(shards: list[dict], R: int) -> Iterable[bytes]:
    """The compressed ``spikes`` chunks of chunk-aligned shards, in row order."""
    import h5py

    for s in shards:
        with h5py.File(s["path"], "r") as g:
            src = g["spikes"]
            for c in range(-(-s["n_rows"] // R)):
                mask, data = src.id.read_direct_chunk((c * R, 0, 0))
                if mask:
                    raise StoreError(f"shard_paths: {str(s['path'])!r} chunk {c} skips a filter (mask {mask}); "
                                     f"cannot copy it verbatim")
                yield data


def _merge_copy(f: Any, shards: list[dict], N: int, T: int, B: int) -> None:
    import h5py

    R, level = _merge_layout(shards[0], T, B)
    ds = f.create_dataset("spikes", shape=(N, T, B), dtype=np.uint8, chunks=(R, T, B), compression="gzip",
                          compression_opts=level)
    labels = f.create_dataset("labels", shape=(N,), dtype=np.int64, chunks=(min(N, _LABEL_CHUNK),),
                              compression="gzip", compression_opts=level)
    for k, s in enumerate(shards):
        off, n = int(s["attrs"]["row_offset"]), s["n_rows"]
        direct = _copies_verbatim(s, R, T, B, level, k == len(shards) - 1)
        with h5py.File(s["path"], "r") as g:
            src = g["spikes"]
            if direct:  # chunk boundaries line up: copy the compressed bytes as they are
                for c in range(-(-n // R)):
                    mask, data = src.id.read_direct_chunk((c * R, 0, 0))
                    ds.id.write_direct_chunk((off + c * R, 0, 0), data, mask)
            else:
                step = max(R, (32 << 20) // max(1, T * B) // R * R)
                for a in range(0, n, step):
                    ds[off + a:off + min(n, a + step)] = src[a:min(n, a + step)]
            labels[off:off + n] = g["labels"][:]


# ---------------------------------------------------------------------------------------------
# info

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def h5_info(path: str | os.PathLike, max_rows: int | None = None) -> dict[str, Any]:
    """Describe a spike dataset ``.h5`` (or an unfinished ``.h5.partial``) as a JSON-able dict.

    Keys: ``path``, ``kind`` ("dataset" or "partial"), ``complete``, ``shape`` ``[N, T, H, W]``,
    ``frames``, ``height``, ``width``, ``frame_period_s``, ``attrs``, ``label_counts``,
    ``mean_rate`` (spikes per pixel per frame), ``frame_rate_min``/``frame_rate_max`` (the
    range over frames t of the rate at frame t, pooled over rows and pixels), ``rate_rows``
    (rows the rates cover: the first ``max_rows``, default all), ``file_bytes``, ``raw_bytes``,
    ``compression``, ``chunks``, ``virtual``, ``rng_version`` (the ``rng_version`` attribute; 1
    for files without it, written before streams were versioned). Rates are counted on the packed bytes (popcount),
    in blocks of ~32 MiB, so memory stays bounded.

    Raises:
        FileNotFoundError: no such file. StoreError: not a spike dataset / unreadable.
    """
    import h5py

    p = Path(path)
    part = _partial_of(p)
    if part is not None:
        if not part.exists():
            raise FileNotFoundError(f"path: no such partial conversion {str(part)!r}")
        return partial_info(part)
    if not p.exists():
        raise FileNotFoundError(f"path: no such file {str(p)!r}")
    if max_rows is not None:
        max_rows = check_int(max_rows, "max_rows")
    with h5_errors(p):
        with h5py.File(p, "r") as f:
            meta = validate_dataset(f, p, require_complete=False)
            ds = f["spikes"]
            n, t, h, w, b = meta["n_rows"], meta["frames"], meta["height"], meta["width"], meta["frame_bytes"]
            rows = n if max_rows is None else min(n, max_rows)
            counts = np.zeros(t, dtype=np.int64)
            pad = b * 8 - h * w
            step = max(1, (32 << 20) // (t * b))
            for a in range(0, rows, step):
                block = np.asarray(ds[a:min(rows, a + step)])
                if pad:
                    block[..., -1] &= np.uint8((1 << (8 - pad)) - 1)
                counts += _POPCOUNT[block].sum(axis=(0, 2), dtype=np.int64)
            labels = np.asarray(f["labels"][:])
            uniq, cnt = np.unique(labels, return_counts=True)
            per_frame = counts / max(1, rows * h * w)
            return {
                "path": str(p), "kind": "dataset", "format": "h5", "complete": bool(meta["attrs"].get("complete", False)),
                "shape": [n, t, h, w], "n_rows": n, "frames": t, "height": h, "width": w,
                "frame_period_s": meta["frame_period_s"], "attrs": meta["attrs"],
                "label_counts": {int(k): int(v) for k, v in zip(uniq, cnt)} if len(uniq) <= 1000 else None,
                "mean_rate": float(per_frame.mean()) if rows else None,
                "frame_rate_min": float(per_frame.min()) if rows else None,
                "frame_rate_max": float(per_frame.max()) if rows else None,
                "rate_rows": rows, "file_bytes": p.stat().st_size, "raw_bytes": n * t * b,
                "compression": f"{ds.compression}({ds.compression_opts})" if ds.compression else None,
                "chunks": list(ds.chunks) if ds.chunks else None, "virtual": bool(ds.is_virtual),
                # files written before streams were versioned drew rng version 1
                "rng_version": int(meta["attrs"].get("rng_version", 1)),
            }


# ---------------------------------------------------------------------------------------------
# `spikingsim merge`


