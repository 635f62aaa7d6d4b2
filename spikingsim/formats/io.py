"""Spike file formats: ``.npz``, Vidar ``.dat`` and ``.h5``, and bit packing of spike frames.

One recording is ``[T, H, W]`` ``torch.bool`` (T readout frames of ``frame_period_s`` seconds,
25 µs for a Vidar camera). The formats, as written and read here:

``.npz``
    ``spikes`` uint8 ``[T, H, W]`` (0/1); optional ``image`` float32 ``[H, W]`` in [0, 1],
    ``frame_period_s`` (float64 scalar), ``label`` (int64 scalar) and ``metadata`` (a JSON
    string). Readers also accept SpikingSIM's ``arr_0`` ``[H, W, T]`` and Spike-Zoo's ``spk``
    ``[T, H, W]``; the key decides the layout unless ``layout=`` overrides it (see
    :func:`read_recording`).
Vidar ``.dat``
    Raw camera stream, no file header: frames back to back, ``ceil(H * W' / 8)`` bytes each with
    ``W' = W + header_cols``; pixels in row-major order, least-significant bit first; rows stored
    bottom-to-top (the sensor's image is upside down, so rows are flipped after decoding and
    before encoding). Default 250 x 400. Some cameras append ``header_cols = 16`` extra columns to
    every stored row (SpikeCV strips stored columns 400..415 of its 416-wide rows). Those bits are
    not interpreted: they are returned as :attr:`Recording.header` ``[T, H, header_cols]`` (rows
    flipped like the image's, so header row i belongs to image row i) and written back verbatim,
    so a file read and written again is byte-identical.
``.h5``
    A recording: dataset ``spikes`` uint8 ``[T, ceil(H*W/8)]`` bit-packed (as :func:`pack_frames`)
    with attributes ``height``, ``width``, ``frames``, ``frame_period_s``, ``bitorder="little"``;
    optional dataset ``image`` and attribute ``label``. Plain unpacked ``spikes`` ``[T, H, W]``
    0/1 files are read too. A spike *dataset* file (``spikes`` ``[N, T, B]`` + ``labels``, see
    :mod:`spikingsim.formats.h5store`) is read one row at a time: ``index=i`` or the path ``"FILE.h5#i"``.
    String attributes are fixed-length UTF-8 (see :func:`set_h5_attrs`).

Bit packing (:func:`pack_frames` / :func:`unpack_frames`) is the layout of the HDF5 datasets:
each frame's ``H * W`` pixels, row-major, 8 per byte, least-significant bit first (identical to
``numpy.packbits(..., bitorder="little")``), zero padding in the last byte.

Bit packing lives in :mod:`spikingsim.formats.packing`, HDF5 attribute helpers in
:mod:`spikingsim.formats.hdf5`; the HDF5 dataset layer (:class:`SpikeH5Writer`,
:class:`SpikeH5Dataset`, :func:`merge_shards`, :func:`h5_info`) in :mod:`spikingsim.formats.h5store`.
"""
from __future__ import annotations

import json
import os
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spikingsim.checks import check_frame_range, check_int, check_period
from spikingsim.formats import h5store
from spikingsim.formats.atomic import atomic_write, refuse_overwrite
from spikingsim.formats.hdf5 import (H5_COMPRESSION_LEVEL, H5_LIBVER, attr_int, decode_h5_attrs, h5_errors,
                                     py_value, set_h5_attrs)
from spikingsim.formats.packing import as_binary_bool, pack_frames, packed_frame_bytes, unpack_frames

__all__ = [
    "FRAME_PERIOD_S", "DAT_HEIGHT", "DAT_WIDTH", "Recording", "packed_frame_bytes", "pack_frames",
    "unpack_frames", "read_recording", "read_spikes", "write_spikes", "write_recording", "file_info",
    "format_info", "decode_h5_attrs", "set_h5_attrs",
]

FRAME_PERIOD_S = 25e-6          # Vidar readout period Tr (paper Table I)
DAT_HEIGHT, DAT_WIDTH = 250, 400  # Vidar sensor size (rows, columns)
NPZ_COMPRESSION_LEVEL = 1       # zip deflate level of written .npz files
_NPZ_KEYS = {"spikes": "THW", "spk": "THW", "arr_0": "HWT"}  # key -> default layout, in priority order
_DAT_BLOCK_FRAMES = 2048        # frames encoded per write: bounds the packing buffer for long streams

# ---------------------------------------------------------------------------------------------
# validation helpers


def _recording_spikes(spikes: Any, name: str = "spikes") -> torch.Tensor:
    """A single recording as bool ``[T, H, W]``; also accepts the engine's ``[T, 1, H, W]``."""
    s = as_binary_bool(spikes, name)
    if s.ndim == 4 and s.shape[1] == 1:
        s = s[:, 0]
    if s.ndim != 3:
        raise ValueError(f"{name}: expected one recording [T, H, W] (or [T, 1, H, W]), got shape "
                         f"{tuple(s.shape)}")
    if s.shape[0] < 1 or s.shape[1] < 1 or s.shape[2] < 1:
        raise ValueError(f"{name}: every dimension of [T, H, W] must be >= 1, got shape {tuple(s.shape)}")
    return s


def _image(image: Any, height: int, width: int, name: str = "image") -> torch.Tensor | None:
    """A float32 CPU ``[H, W]`` image in [0, 1] (uint8 is scaled by 1/255; ``[1, H, W]`` squeezed)."""
    if image is None:
        return None
    if isinstance(image, np.ndarray):
        if image.dtype.kind not in "biuf":
            raise ValueError(f"{name}: expected a real-valued [H, W] array, got dtype {image.dtype}")
        image = torch.from_numpy(np.ascontiguousarray(image))
    if not isinstance(image, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor or numpy.ndarray, got {type(image).__name__}")
    img = image.detach().cpu()
    if img.ndim == 3 and img.shape[0] == 1:
        img = img[0]
    if tuple(img.shape) != (height, width):
        raise ValueError(f"{name}: expected shape [H, W] = [{height}, {width}] to match the spikes, "
                         f"got {tuple(image.shape)}")
    if img.dtype == torch.uint8:
        return img.to(torch.float32) / 255.0
    if img.is_complex():
        raise ValueError(f"{name}: expected real values in [0, 1], got dtype {img.dtype}")
    img = img.to(torch.float32)
    if not bool(torch.isfinite(img).all()):
        raise ValueError(f"{name}: contains NaN or infinite values")
    if img.numel() and (float(img.min()) < 0.0 or float(img.max()) > 1.0):
        raise ValueError(f"{name}: expected values in [0, 1], got range [{float(img.min()):g}, "
                         f"{float(img.max()):g}]")
    return img.contiguous()


def _label(label: Any, name: str = "label") -> int | None:
    if label is None:
        return None
    if isinstance(label, (np.ndarray, torch.Tensor)) and label.ndim == 0:
        label = label.item()
    if isinstance(label, (bool, np.bool_)) or not isinstance(label, (int, np.integer)):
        raise ValueError(f"{name}: expected an int (or None), got {label!r}")
    return int(label)


def _metadata(metadata: Any, name: str = "metadata") -> dict[str, Any]:
    if metadata is None:
        return {}
    if not isinstance(metadata, dict) or not all(isinstance(k, str) for k in metadata):
        raise ValueError(f"{name}: expected a dict with str keys, got {type(metadata).__name__}")
    try:
        json.dumps(metadata)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: values must be JSON-serialisable ({e})") from None
    return dict(metadata)


# ---------------------------------------------------------------------------------------------
# bit packing


@dataclass(eq=False)
class Recording:
    """One spike recording and what came with it.

    Attributes:
        spikes: ``torch.bool`` ``[T, H, W]``, upright (row 0 is the top of the image).
        image: optional ``float32`` ``[H, W]`` in [0, 1]: the scene the spikes were made from.
        frame_period_s: readout period Tr in seconds (25e-6 for Vidar).
        label: optional class label.
        source: the file it was read from (None if built in memory).
        header: ``.dat`` only: ``torch.bool`` ``[T, H, header_cols]``, the extra columns each
            stored row carried (camera row header), upright like ``spikes``; None if there were none.
            Kept so that a file read and written back is byte-identical.
        metadata: free-form provenance (model, seed, ... ; JSON-serialisable).
    """

    spikes: torch.Tensor
    image: torch.Tensor | None = None
    frame_period_s: float = FRAME_PERIOD_S
    label: int | None = None
    source: str | None = None
    header: torch.Tensor | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        """T, the number of readout frames."""
        return int(self.spikes.shape[0])

    @property
    def height(self) -> int:
        return int(self.spikes.shape[1])

    @property
    def width(self) -> int:
        return int(self.spikes.shape[2])

    @property
    def duration_s(self) -> float:
        """Recording length in seconds: ``frames * frame_period_s``."""
        return self.frames * self.frame_period_s


# ---------------------------------------------------------------------------------------------
# reading


def _split_index(path: str | os.PathLike, index: int | None) -> tuple[Path, int | None]:
    """``"FILE.h5#3"`` -> ``(FILE.h5, 3)`` unless a file of that literal name exists."""
    p = Path(path)
    m = re.fullmatch(r"(.*\.(?:h5|hdf5))#(-?\d+)", str(path), flags=re.IGNORECASE)
    if m and not p.exists():
        if index is not None:
            raise ValueError(f"index: given both as {index!r} and in the path {str(path)!r}")
        return Path(m.group(1)), int(m.group(2))
    return p, index


def _format_of(p: Path) -> str:
    name = p.name.lower()
    if name.endswith(".partial"):
        return "partial"
    suffix = p.suffix.lower()
    if suffix in (".npz", ".dat", ".h5", ".hdf5"):
        return {"hdf5": "h5"}.get(suffix[1:], suffix[1:])
    raise ValueError(f"path: unknown spike file extension {p.suffix!r} in {str(p)!r}; expected .npz, .dat or .h5")


def read_recording(path: str | os.PathLike, height: int | None = None, width: int | None = None,
                   layout: str | None = None, *, header_cols: int = 0, index: int | None = None,
                   start_frame: int = 0, num_frames: int | None = None) -> Recording:
    """Read one spike recording (and its image, period, label, header) from ``.npz``, ``.dat`` or ``.h5``.

    Args:
        path: the file; its extension picks the format. For a spike *dataset* ``.h5`` (N rows) pass
            ``index`` or append ``#i`` to the path (``"mnist.h5#12"``).
        height, width: frame size. Required meaning for ``.dat`` (default 250 x 400, the Vidar
            sensor); for ``.npz``/``.h5`` they are checked against the file (and, for ``.npz``
            without ``layout``, pick the layout when only one of ``[T, H, W]``/``[H, W, T]`` fits).
        layout: ``.npz`` only: ``"THW"`` or ``"HWT"`` overrides the layout implied by the key
            (``spikes``/``spk`` -> THW, ``arr_0`` -> HWT).
        header_cols: ``.dat`` only: extra columns appended to each stored row by the camera (16 on
            some Vidar models); returned as :attr:`Recording.header`.
        index: row of a spike dataset ``.h5`` (negative counts from the end).
        start_frame, num_frames: read only frames ``[start_frame, start_frame + num_frames)``
            (``.dat`` and ``.h5`` seek; ``.npz`` decodes the whole array first).

    Returns:
        :class:`Recording` with ``spikes`` ``torch.bool`` ``[T, H, W]`` on the CPU, upright.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: unknown extension; truncated or corrupt file (a ``.dat`` whose size is not a
            whole number of frames says so, with the size, the frame size and the remainder);
            ``.npz`` without a spike key; values other than 0/1; shapes that disagree with
            ``height``/``width``; an unfinished conversion (``.h5.partial``).

    Example:
        >>> rec = read_recording("vidar_outdoor_static.npz")   # doctest: +SKIP
        >>> rec.spikes.shape, rec.frame_period_s                # doctest: +SKIP
        (torch.Size([500, 250, 400]), 2.5e-05)
    """
    p, index = _split_index(path, index)
    fmt = _format_of(p)
    if fmt == "partial" or (fmt == "h5" and not p.exists() and Path(str(p) + ".partial").exists()):
        h5store.raise_if_partial(p)
    if not p.exists():
        raise FileNotFoundError(f"path: no such file {str(p)!r}")
    if height is not None:
        height = check_int(height, "height")
    if width is not None:
        width = check_int(width, "width")
    if layout is not None and layout not in ("THW", "HWT"):
        raise ValueError(f"layout: expected 'THW', 'HWT' or None, got {layout!r}")
    header_cols = check_int(header_cols, "header_cols", minimum=0)
    if fmt != "dat" and header_cols:
        raise ValueError(f"header_cols: only .dat files have row headers, got header_cols={header_cols} for {str(p)!r}")
    if fmt != "npz" and layout is not None:
        raise ValueError(f"layout: only .npz files need a layout, got layout={layout!r} for {str(p)!r}")
    if fmt != "h5" and index is not None:
        raise ValueError(f"index: only spike dataset .h5 files have rows, got index={index!r} for {str(p)!r}")
    if fmt == "npz":
        return _read_npz(p, height, width, layout, start_frame, num_frames)
    if fmt == "dat":
        return _read_dat(p, height or DAT_HEIGHT, width or DAT_WIDTH, header_cols, start_frame, num_frames)
    return _read_h5(p, height, width, index, start_frame, num_frames)


def read_spikes(path: str | os.PathLike, height: int | None = None, width: int | None = None,
                layout: str | None = None, **kwargs: Any) -> torch.Tensor:
    """Read the spikes of one recording: ``torch.bool`` ``[T, H, W]`` (CPU, upright).

    Same arguments, formats and errors as :func:`read_recording` (keyword-only ``header_cols``,
    ``index``, ``start_frame``, ``num_frames``), which also returns the image, period and label.

    Example:
        >>> read_spikes("clip.dat").shape                        # doctest: +SKIP
        torch.Size([2000, 250, 400])
        >>> read_spikes("mnist_test.h5#0").shape                 # doctest: +SKIP
        torch.Size([40, 28, 28])
    """
    return read_recording(path, height, width, layout, **kwargs).spikes


def _read_npz(p: Path, height: int | None, width: int | None, layout: str | None,
              start_frame: int, num_frames: int | None) -> Recording:
    try:
        with np.load(p, allow_pickle=False) as z:
            keys = list(z.files)
            key = next((k for k in _NPZ_KEYS if k in keys), None)
            if key is None:
                raise ValueError(f"path: {str(p)!r} has no spike array: expected key 'spikes' [T, H, W], "
                                 f"'spk' [T, H, W] or 'arr_0' [H, W, T], found keys {keys}")
            arr = z[key]
            extras = {k: z[k] for k in ("image", "frame_period_s", "label", "metadata") if k in keys}
    except ValueError as e:
        if str(e).startswith("path:"):
            raise
        raise ValueError(f"path: {str(p)!r} is not a readable .npz file ({type(e).__name__}: {e})") from None
    except Exception as e:  # zipfile/zlib/numpy raise a dozen types on damaged archives
        raise ValueError(f"path: {str(p)!r} is not a readable .npz file ({type(e).__name__}: {e})") from None
    name = f"{str(p)!r}[{key!r}]"
    if arr.ndim != 3:
        raise ValueError(f"path: {name} must be 3-D ([T, H, W] or [H, W, T]), got shape {arr.shape}")
    lay = layout or _NPZ_KEYS[key]
    if layout is None and (height is not None or width is not None):
        def fits(lt: str) -> bool:
            hh, ww = (arr.shape[1], arr.shape[2]) if lt == "THW" else (arr.shape[0], arr.shape[1])
            return (height is None or hh == height) and (width is None or ww == width)
        other = "HWT" if lay == "THW" else "THW"
        if not fits(lay) and fits(other):
            lay = other  # only the other layout matches the size the caller expects
    spikes = as_binary_bool(arr, name)
    if lay == "HWT":
        spikes = spikes.permute(2, 0, 1)
    _, h, w = spikes.shape
    if (height is not None and h != height) or (width is not None and w != width):
        raise ValueError(f"height/width: expected {height} x {width}, but {name} of shape {arr.shape} read as "
                         f"{lay} is {h} x {w}; pass layout='THW' or 'HWT' if the layout is the issue")
    start, stop = check_frame_range(start_frame, num_frames, spikes.shape[0], p)
    spikes = spikes[start:stop].contiguous()
    rec = Recording(spikes=spikes, source=str(p))
    if "image" in extras:
        rec.image = _image(extras["image"], h, w, name=f"{str(p)!r}['image']")
    if "frame_period_s" in extras:
        fp = extras["frame_period_s"]
        if fp.size != 1 or fp.dtype.kind not in "iuf":
            raise ValueError(f"path: {str(p)!r}['frame_period_s'] must be a number, got {fp!r}")
        rec.frame_period_s = check_period(fp.reshape(()).item(), f"{str(p)!r}['frame_period_s']")
    if "label" in extras:
        lab = extras["label"]
        if lab.size != 1 or lab.dtype.kind not in "iu":
            raise ValueError(f"path: {str(p)!r}['label'] must be an integer, got {lab!r}")
        rec.label = int(lab.reshape(()).item())
    if "metadata" in extras:
        try:
            rec.metadata = json.loads(str(extras["metadata"].reshape(()).item()))
        except (ValueError, TypeError) as e:
            raise ValueError(f"path: {str(p)!r}['metadata'] is not a JSON string ({e})") from None
        if not isinstance(rec.metadata, dict):
            raise ValueError(f"path: {str(p)!r}['metadata'] must be a JSON object")
    return rec


def _dat_frame_bytes(height: int, width: int, header_cols: int) -> int:
    return (height * (width + header_cols) + 7) // 8


def _read_dat(p: Path, height: int, width: int, header_cols: int, start_frame: int,
              num_frames: int | None) -> Recording:
    frame_bytes = _dat_frame_bytes(height, width, header_cols)
    size = p.stat().st_size
    total, rem = divmod(size, frame_bytes)
    if rem:
        raise ValueError(
            f"path: {str(p)!r} is {size} bytes, not a whole number of {height} x {width + header_cols} frames "
            f"of {frame_bytes} bytes ({total} frames + {rem} bytes left over); the file is truncated or "
            f"height/width/header_cols are wrong")
    if total == 0:
        raise ValueError(f"path: {str(p)!r} is empty (0 frames)")
    start, stop = check_frame_range(start_frame, num_frames, total, p)
    raw = np.fromfile(p, dtype=np.uint8, count=(stop - start) * frame_bytes, offset=start * frame_bytes)
    if raw.size != (stop - start) * frame_bytes:  # file shrank while reading
        raise ValueError(f"path: {str(p)!r} was truncated while reading")
    stored = unpack_frames(torch.from_numpy(raw.reshape(stop - start, frame_bytes)), height, width + header_cols)
    stored = stored.flip(1)  # rows are stored bottom-to-top
    spikes = stored[..., :width].contiguous()
    header = stored[..., width:].contiguous() if header_cols else None
    return Recording(spikes=spikes, source=str(p), header=header)


def _read_dataset_row(f: Any, p: Path, index: int | None, height: int | None, width: int | None, start_frame: int,
             num_frames: int | None) -> Recording:
    """One row of an open spike dataset as a :class:`Recording` (used by ``read_spikes``)."""
    meta = h5store.validate_dataset(f, p, require_complete=True)
    n, h, w = meta["n_rows"], meta["height"], meta["width"]
    if index is None:
        if n != 1:
            raise ValueError(f"index: {str(p)!r} is a dataset of {n} rows; pass index=i or the path '{p}#i'")
        index = 0
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)) or not -n <= index < n:
        raise ValueError(f"index: expected an int in [{-n}, {n}) for the {n} rows of {str(p)!r}, got {index!r}")
    index = int(index) % n
    if (height is not None and h != height) or (width is not None and w != width):
        raise ValueError(f"height/width: expected {height} x {width}, {str(p)!r} is {h} x {w}")
    start, stop = check_frame_range(start_frame, num_frames, meta["frames"], p)
    row = np.asarray(f["spikes"][index, start:stop])
    spikes = unpack_frames(torch.from_numpy(np.ascontiguousarray(row)), h, w)
    attrs = meta["attrs"]
    return Recording(spikes=spikes, frame_period_s=meta["frame_period_s"], label=int(f["labels"][index]),
                     source=f"{p}#{index}", metadata={k: attrs[k] for k in attrs if k in h5store.USER_ATTRS or k in h5store.SHARD_ATTRS})


def _read_h5(p: Path, height: int | None, width: int | None, index: int | None,
             start_frame: int, num_frames: int | None) -> Recording:
    import h5py

    with h5_errors(p):
        with h5py.File(p, "r") as f:
            if "labels" in f:
                        return _read_dataset_row(f, p, index, height, width, start_frame, num_frames)
            if index is not None:
                raise ValueError(f"index: {str(p)!r} holds one recording, not a dataset of rows; drop index={index}")
            if "spikes" not in f or not isinstance(f["spikes"], h5py.Dataset):
                raise ValueError(f"path: {str(p)!r} has no 'spikes' dataset (found {sorted(f.keys())})")
            ds = f["spikes"]
            attrs = f.attrs
            if ds.ndim == 2:  # bit-packed [T, ceil(H*W/8)]
                if ds.dtype != np.uint8:
                    raise ValueError(f"path: {str(p)!r} packed 'spikes' must be uint8, got {ds.dtype}")
                if "bitorder" in attrs and py_value(attrs["bitorder"]) != "little":
                    raise ValueError(f"path: {str(p)!r} has bitorder={attrs['bitorder']!r}; only 'little' is supported")
                h = attr_int(attrs, "height", p) if "height" in attrs else height
                w = attr_int(attrs, "width", p) if "width" in attrs else width
                if h is None or w is None:
                    raise ValueError(f"height/width: {str(p)!r} holds packed frames without height/width "
                                     f"attributes; pass height= and width=")
                if (height is not None and h != height) or (width is not None and w != width):
                    raise ValueError(f"height/width: expected {height} x {width}, {str(p)!r} is {h} x {w}")
                if ds.shape[1] != packed_frame_bytes(h, w):
                    raise ValueError(f"path: {str(p)!r} packed frames are {ds.shape[1]} bytes, expected "
                                     f"ceil({h}*{w}/8) = {packed_frame_bytes(h, w)}")
                if ds.shape[0] < 1:
                    raise ValueError(f"path: {str(p)!r} holds 0 frames")
                start, stop = check_frame_range(start_frame, num_frames, ds.shape[0], p)
                spikes = unpack_frames(torch.from_numpy(np.ascontiguousarray(ds[start:stop])), h, w)
            elif ds.ndim == 3:  # unpacked [T, H, W] 0/1
                if ds.shape[0] < 1:
                    raise ValueError(f"path: {str(p)!r} holds 0 frames")
                start, stop = check_frame_range(start_frame, num_frames, ds.shape[0], p)
                spikes = as_binary_bool(np.asarray(ds[start:stop]), f"{str(p)!r}['spikes']")
                h, w = int(ds.shape[1]), int(ds.shape[2])
                if (height is not None and h != height) or (width is not None and w != width):
                    raise ValueError(f"height/width: expected {height} x {width}, {str(p)!r} is {h} x {w}")
            else:
                raise ValueError(f"path: {str(p)!r} 'spikes' must be [T, ceil(H*W/8)] packed or [T, H, W], "
                                 f"got shape {ds.shape}")
            rec = Recording(spikes=spikes.contiguous(), source=str(p))
            if "frame_period_s" in attrs:
                rec.frame_period_s = check_period(np.asarray(attrs["frame_period_s"]).reshape(()).item(),
                                                   f"{str(p)!r} attribute 'frame_period_s'")
            if "label" in attrs:
                rec.label = _label(np.asarray(attrs["label"]).reshape(()).item(), f"{str(p)!r} attribute 'label'")
            if "image" in f:
                rec.image = _image(np.asarray(f["image"]), h, w, name=f"{str(p)!r}['image']")
            if "metadata" in attrs:
                try:
                    rec.metadata = json.loads(py_value(attrs["metadata"]))
                except ValueError as e:
                    raise ValueError(f"path: {str(p)!r} attribute 'metadata' is not JSON ({e})") from None
            return rec


# ---------------------------------------------------------------------------------------------
# writing


def write_spikes(path: str | os.PathLike, spikes: Any, *, image: Any = None,
                 frame_period_s: float = FRAME_PERIOD_S, label: int | None = None,
                 header: Any = None, metadata: dict[str, Any] | None = None, overwrite: bool = False) -> Path:
    """Write one recording to ``.npz``, ``.dat`` or ``.h5`` (by extension), atomically.

    The file is written under a temporary name in the same folder and moved into place
    (``os.replace``) only once complete.

    Args:
        path: output file; ``.npz`` (compressed), ``.dat`` (Vidar raw stream) or ``.h5``.
        spikes: ``[T, H, W]`` or ``[T, 1, H, W]``, ``torch.bool`` or any 0/1 dtype, any device.
        image: optional ``[H, W]`` (or ``[1, H, W]``) float in [0, 1] (uint8 is scaled by 1/255):
            the scene. Not storable in ``.dat`` (raises).
        frame_period_s: readout period in seconds (stored in ``.npz``/``.h5``; a ``.dat`` has no
            header, so it only records 25 µs streams implicitly and this is not stored).
        label: optional int class label (``.npz``/``.h5``).
        header: ``.dat`` only: ``bool`` ``[T, H, C]`` row-header columns to append to each stored
            row (as returned in :attr:`Recording.header`); ``C`` becomes ``header_cols`` when reading.
        metadata: optional JSON-serialisable dict (model, seed, ...) for ``.npz``/``.h5``.
        overwrite: replace an existing file at ``path`` (default: refuse, keeping it).

    Returns:
        The path written.

    Raises:
        ValueError: bad ``spikes`` (shape, NaN, values other than 0/1), ``image`` (shape, range),
            ``frame_period_s``, ``label``, ``header``, or an argument the format cannot store.
        FileExistsError: ``path`` exists and ``overwrite`` is False.

    Example:
        >>> s = torch.rand(100, 250, 400) < 0.1
        >>> write_spikes("clip.dat", s)                          # doctest: +SKIP
        >>> bool((read_spikes("clip.dat") == s).all())           # doctest: +SKIP
        True
    """
    p = Path(path)
    fmt = _format_of(p)
    if fmt == "partial":
        raise ValueError(f"path: {str(p)!r} ends in .partial, the name reserved for unfinished conversions")
    refuse_overwrite(p, overwrite)
    s = _recording_spikes(spikes).cpu()
    t, h, w = s.shape
    img = _image(image, h, w)
    fp = check_period(frame_period_s)
    lab = _label(label)
    meta = _metadata(metadata)
    if fmt != "dat" and header is not None:
        raise ValueError(f"header: only .dat files have row headers, got one for {str(p)!r}")
    if fmt == "dat":
        given = [n for n, present in (("image", img is not None), ("label", lab is not None), ("metadata", bool(meta)))
                 if present]
        if given:
            raise ValueError(f"{given[0]}: a .dat file stores only spikes; use .npz or .h5 to keep {', '.join(given)}")
        hdr = None
        if header is not None:
            hdr = as_binary_bool(header, "header").cpu()
            if hdr.ndim != 3 or tuple(hdr.shape[:2]) != (t, h):
                raise ValueError(f"header: expected bool [T, H, header_cols] = [{t}, {h}, C], got shape {tuple(hdr.shape)}")
        return atomic_write(p, lambda tmp: _write_dat(tmp, s, hdr))
    if fmt == "npz":
        return atomic_write(p, lambda tmp: _write_npz(tmp, s, img, fp, lab, meta))
    return atomic_write(p, lambda tmp: _write_h5_recording(tmp, s, img, fp, lab, meta))


def write_recording(path: str | os.PathLike, recording: Recording, *, overwrite: bool = False) -> Path:
    """Write a :class:`Recording` (spikes, image, period, label, ``.dat`` header, metadata) to ``path``.

    Fields the target format cannot store raise ``ValueError`` (see :func:`write_spikes`), except
    that ``frame_period_s`` is silently implicit in ``.dat``.

    Example:
        >>> write_recording("copy.dat", read_recording("camera.dat", header_cols=16))  # doctest: +SKIP
    """
    if not isinstance(recording, Recording):
        raise ValueError(f"recording: expected a Recording, got {type(recording).__name__}")
    return write_spikes(path, recording.spikes, image=recording.image, frame_period_s=recording.frame_period_s,
                        label=recording.label, header=recording.header, metadata=recording.metadata or None,
                        overwrite=overwrite)


def _write_dat(tmp: Path, spikes: torch.Tensor, header: torch.Tensor | None) -> None:
    with open(tmp, "wb") as f:
        for a in range(0, spikes.shape[0], _DAT_BLOCK_FRAMES):
            block = spikes[a:a + _DAT_BLOCK_FRAMES]
            if header is not None:
                block = torch.cat([block, header[a:a + _DAT_BLOCK_FRAMES]], dim=2)
            f.write(pack_frames(block.flip(1)).numpy().tobytes())  # the camera stores rows bottom-to-top


def _write_npz(tmp: Path, spikes: torch.Tensor, image: torch.Tensor | None, fp: float, label: int | None,
               meta: dict[str, Any]) -> None:
    arrays: dict[str, np.ndarray] = {"spikes": spikes.numpy().view(np.uint8),
                                     "frame_period_s": np.float64(fp)}
    if image is not None:
        arrays["image"] = image.numpy().astype(np.float32)
    if label is not None:
        arrays["label"] = np.int64(label)
    if meta:
        arrays["metadata"] = np.array(json.dumps(meta, sort_keys=True))
    # np.savez_compressed always deflates at level 6 (6 s for the 250x400x500 real recording);
    # level 1 writes the same .npz container 14x faster for a 40 % larger file.
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=NPZ_COMPRESSION_LEVEL) as z:
        for key, arr in arrays.items():
            with z.open(key + ".npy", "w", force_zip64=True) as m:
                np.lib.format.write_array(m, np.asanyarray(arr), allow_pickle=False)


def _write_h5_recording(tmp: Path, spikes: torch.Tensor, image: torch.Tensor | None, fp: float,
                        label: int | None, meta: dict[str, Any]) -> None:
    import h5py

    import spikingsim

    t, h, w = spikes.shape
    packed = pack_frames(spikes).numpy()
    with h5py.File(tmp, "w", libver=H5_LIBVER) as f:
        rows = max(1, min(t, (1 << 20) // packed.shape[1]))  # ~1 MiB chunks along time
        f.create_dataset("spikes", data=packed, chunks=(rows, packed.shape[1]), compression="gzip",
                         compression_opts=H5_COMPRESSION_LEVEL)
        if image is not None:
            f.create_dataset("image", data=image.numpy().astype(np.float32))
        attrs: dict[str, Any] = {"height": h, "width": w, "frames": t, "frame_period_s": fp, "bitorder": "little",
                                 "kind": "recording", "spikingsim_version": spikingsim.__version__}
        if label is not None:
            attrs["label"] = np.int64(label)
        if meta:
            attrs["metadata"] = json.dumps(meta, sort_keys=True)
        set_h5_attrs(f, attrs)


# ---------------------------------------------------------------------------------------------
# `spikingsim info`


def recording_info(rec: Recording) -> dict[str, Any]:
    """Summary of a :class:`Recording`: shape, duration, mean rate and per-frame rate range.

    Rates are spikes per pixel per readout frame.
    """
    s = rec.spikes
    per_frame = s.reshape(s.shape[0], -1).float().mean(1)
    return {
        "path": rec.source, "kind": "recording", "format": Path(rec.source).suffix.lstrip(".") if rec.source else None,
        "shape": [rec.frames, rec.height, rec.width], "frames": rec.frames, "height": rec.height,
        "width": rec.width, "frame_period_s": rec.frame_period_s, "duration_s": rec.duration_s,
        "mean_rate": float(per_frame.mean()), "frame_rate_min": float(per_frame.min()),
        "frame_rate_max": float(per_frame.max()), "label": rec.label, "has_image": rec.image is not None,
        "header_cols": int(rec.header.shape[-1]) if rec.header is not None else 0,
        "metadata": rec.metadata, "complete": True,
    }


def file_info(path: str | os.PathLike, height: int | None = None, width: int | None = None,
              layout: str | None = None, *, header_cols: int = 0, index: int | None = None,
              max_rows: int | None = None) -> dict[str, Any]:
    """What ``spikingsim info FILE`` reports, as a dict (JSON-serialisable).

    A spike dataset ``.h5`` (or an unfinished ``.h5.partial``) is described by
    :func:`spikingsim.formats.h5store.h5_info` (shape ``[N, T, H, W]``, attributes, label counts, rates
    over ``max_rows`` rows); any other file (or one dataset row via ``index``/``#i``) is read with
    :func:`read_recording` and summarised by :func:`recording_info`.

    Raises:
        FileNotFoundError, ValueError: as :func:`read_recording`.
    """
    p, index = _split_index(path, index)
    fmt = _format_of(p)
    if index is None and (fmt == "partial" or (fmt == "h5" and not p.exists() and Path(str(p) + ".partial").exists())):
        return h5store.h5_info(p)
    if fmt == "h5" and index is None and p.exists():
        import h5py
        with h5_errors(p):
            with h5py.File(p, "r") as f:
                is_dataset = "labels" in f
        if is_dataset:
                return h5store.h5_info(p, max_rows=max_rows)
    return recording_info(read_recording(p, height, width, layout, header_cols=header_cols, index=index))


def format_info(info: dict[str, Any]) -> str:
    """Human-readable lines for a :func:`file_info` dict (what ``spikingsim info`` prints)."""
    lines = [f"{info.get('path')}: {info.get('kind')}" + ("" if info.get("complete", True) else "  (NOT complete)")]
    if info.get("kind") == "partial":
        lines.append(f"  unfinished conversion: {info['rows_done']} of {info['n_rows']} rows durably written "
                     f"({100.0 * info['rows_done'] / max(1, info['n_rows']):.1f} %)")
        lines.append(f"  resume it with the same command plus --resume (the final file will be {info['final_path']})")
    if "shape" in info:
        dims = "N, T, H, W" if len(info["shape"]) == 4 else "T, H, W"
        lines.append(f"  shape [{dims}] = {info['shape']}")
    fp = info.get("frame_period_s")
    if fp and info.get("frames"):
        lines.append(f"  frames: {info['frames']} x {fp * 1e6:g} us = {info['frames'] * fp * 1e3:g} ms per sample")
    if "mean_rate" in info and info["mean_rate"] is not None:
        over = f" over {info['rate_rows']} rows" if info.get("rate_rows") is not None else ""
        lines.append(f"  rate: mean {info['mean_rate']:.4f} spikes/pixel/frame; per frame "
                     f"min {info['frame_rate_min']:.4f}, max {info['frame_rate_max']:.4f}{over}")
    for key in ("rng_version", "label", "has_image", "header_cols", "file_bytes", "raw_bytes", "compression", "chunks", "virtual"):
        if info.get(key) not in (None, False, 0, ""):
            lines.append(f"  {key}: {info[key]}")
    if info.get("label_counts"):
        lines.append("  labels: " + ", ".join(f"{k}: {v}" for k, v in info["label_counts"].items()))
    for name in ("attrs", "metadata"):
        if info.get(name):
            lines.append(f"  {name}:")
            for k, v in info[name].items():
                lines.append(f"    {k}: {v}")
    return "\n".join(lines)


