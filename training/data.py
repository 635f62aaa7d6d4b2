"""Spike datasets for training and testing LeNet-5.

Every dataset here yields ``(spikes, label)`` with ``spikes`` of shape ``[T, 1, H, W]`` (``torch.bool``
for binary spikes; float32 in [0, 1] for recordings resized by area averaging) and ``label`` an
``int``. Datasets that hold their data in memory also offer ``get_batch(indices)`` so the training
loop can slice whole batches without per-item Python overhead; :func:`iterate_batches` uses it
when present and falls back to stacking items otherwise, so any map-style dataset works.

Sources:

- simulated on the fly from MNIST with any simulator (:func:`simulate_mnist`, which converts in
  batches through ``spikingsim.simulate`` with ``index`` = the MNIST sample index, so sample ``i``
  is bit-identical to item ``i`` of ``spikingsim.data.transforms.SpikeDataset`` built with the same seed);
- an HDF5 spike dataset in the docs/design.md schema (:func:`load_h5`), e.g. written by
  ``spikingsim convert``;
- a folder of real recordings (:class:`RecordingFolder`): ``.npz`` files with ``spikes`` ``[T, H, W]``
  uint8 and ``label``, or ``.dat`` files plus ``labels.csv`` (``name,label``).
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from torch import Tensor
import torch.nn.functional as F

__all__ = [
    "PackedSpikes",
    "RecordingFolder",
    "fetch_batch",
    "iterate_batches",
    "load_h5",
    "make_dataset",
    "mnist_images",
    "open_test_data",
    "pack_spikes",
    "simulate_mnist",
    "spec_key",
    "subset_indices",
    "unpack_spikes",
    "write_h5",
]


# --------------------------------------------------------------------------------------------
# bit packing: spikingsim.formats.io's (docs/design.md: each frame row-major, LSB first, no vertical flip)
# --------------------------------------------------------------------------------------------

def pack_spikes(spikes: Tensor | np.ndarray) -> np.ndarray:
    """Bit-pack a spike batch for :class:`PackedSpikes` (``spikingsim.formats.packing.pack_frames`` layout).

    Args:
        spikes: bool (or 0/1) ``[N, T, 1, H, W]`` or ``[N, T, H, W]``, any device.

    Returns:
        uint8 ndarray ``[N, T, ceil(H*W/8)]`` on the CPU.

    Raises:
        ValueError: wrong number of dims, channel != 1, or values other than 0/1.

    Example:
        >>> pack_spikes(torch.ones(1, 1, 1, 3, 3, dtype=torch.bool)).tolist()
        [[[255, 1]]]
    """
    from spikingsim.formats.packing import pack_frames

    s = torch.as_tensor(spikes)
    if s.ndim == 5:
        if s.shape[2] != 1:
            raise ValueError(f"spikes must be [N, T, 1, H, W], got shape {list(s.shape)}")
        s = s[:, :, 0]
    if s.ndim != 4:
        raise ValueError(f"spikes must be [N, T, 1, H, W] or [N, T, H, W], got shape {list(s.shape)}")
    return pack_frames(s).cpu().numpy()


def unpack_spikes(packed: np.ndarray | Tensor, height: int, width: int) -> Tensor:
    """Inverse of :func:`pack_spikes`: uint8 ``[N, T, ceil(H*W/8)]`` -> bool ``[N, T, 1, H, W]``.

    Raises:
        ValueError: wrong dtype, or a byte count that does not fit ``height * width``.

    Example:
        >>> unpack_spikes(np.array([[[255, 1]]], np.uint8), 3, 3).sum().item()
        9
    """
    from spikingsim.formats.packing import unpack_frames

    arr = torch.as_tensor(packed)
    if arr.ndim != 3:
        raise ValueError(f"packed must be uint8 [N, T, bytes], got shape {list(arr.shape)}")
    return unpack_frames(arr, height, width).unsqueeze(2)


# --------------------------------------------------------------------------------------------
# in-memory datasets
# --------------------------------------------------------------------------------------------

class PackedSpikes(torch.utils.data.Dataset):
    """Bit-packed spikes and labels held in memory (one bit per pixel-frame).

    Args:
        packed: uint8 ``[N, T, ceil(H*W/8)]``.
        labels: int64 ``[N]``.
        height, width: frame size in pixels.
        meta: free-form description (simulator, seed, source ...), kept for logs.

    Items: ``(bool [T, 1, H, W], int)``.

    Raises:
        ValueError: mismatching N, wrong byte count, or labels that are not integers.

    Example:
        >>> ds = PackedSpikes(np.zeros((2, 4, 98), np.uint8), np.array([3, 7]), 28, 28)
        >>> ds[1][0].shape, ds[1][1]
        (torch.Size([4, 1, 28, 28]), 7)
    """

    def __init__(self, packed: np.ndarray, labels: np.ndarray | Tensor, height: int, width: int,
                 meta: dict[str, Any] | None = None) -> None:
        packed = np.ascontiguousarray(packed)
        labels = np.asarray(labels.cpu() if isinstance(labels, Tensor) else labels)
        if packed.dtype != np.uint8 or packed.ndim != 3:
            raise ValueError(f"packed must be uint8 [N, T, bytes], got {packed.dtype} "
                             f"shape {list(packed.shape)}")
        if packed.shape[2] != math.ceil(height * width / 8):
            raise ValueError(f"packed has {packed.shape[2]} bytes per frame, height x width = "
                             f"{height} x {width} needs {math.ceil(height * width / 8)}")
        if labels.ndim != 1 or labels.shape[0] != packed.shape[0]:
            raise ValueError(f"labels must be [N] with N = {packed.shape[0]}, got shape {list(labels.shape)}")
        if labels.size and not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"labels must be integers, got dtype {labels.dtype}")
        self.packed = packed
        self.labels = torch.from_numpy(labels.astype(np.int64))
        self.height, self.width = int(height), int(width)
        self.meta = dict(meta or {})

    @property
    def frames(self) -> int:
        """T, readout frames per sample."""
        return int(self.packed.shape[1])

    def __len__(self) -> int:
        return int(self.packed.shape[0])

    def __getitem__(self, i: int) -> tuple[Tensor, int]:
        return unpack_spikes(self.packed[[i]], self.height, self.width)[0], int(self.labels[i])

    def get_batch(self, indices: Tensor | Sequence[int]) -> tuple[Tensor, Tensor]:
        """Spikes ``bool [B, T, 1, H, W]`` and labels ``int64 [B]`` for ``indices``."""
        idx = torch.as_tensor(indices, dtype=torch.int64).numpy()
        return unpack_spikes(self.packed[idx], self.height, self.width), self.labels[idx]


class _TensorSpikes(torch.utils.data.Dataset):
    """Float or bool spike tensors ``[N, T, 1, H, W]`` in memory (e.g. resized recordings)."""

    def __init__(self, spikes: Tensor, labels: Tensor, meta: dict[str, Any] | None = None) -> None:
        self.spikes, self.labels, self.meta = spikes, labels.to(torch.int64), dict(meta or {})

    def __len__(self) -> int:
        return int(self.spikes.shape[0])

    def __getitem__(self, i: int) -> tuple[Tensor, int]:
        return self.spikes[i], int(self.labels[i])

    def get_batch(self, indices: Tensor | Sequence[int]) -> tuple[Tensor, Tensor]:
        idx = torch.as_tensor(indices, dtype=torch.int64)
        return self.spikes[idx], self.labels[idx]


def iterate_batches(dataset: torch.utils.data.Dataset, batch_size: int,
                    order: Tensor | None = None) -> Iterator[tuple[Tensor, Tensor]]:
    """Yield ``(spikes [B, T, 1, H, W], labels int64 [B])`` batches of ``dataset`` in ``order``.

    Args:
        dataset: map-style dataset of ``(spikes [T, 1, H, W], label)``; ``get_batch`` is used if
            the dataset has it.
        batch_size: samples per batch, >= 1 (the last batch may be smaller).
        order: int64 ``[N]`` permutation (``None``: 0..N-1).

    Raises:
        ValueError: ``batch_size`` < 1.

    Example:
        >>> ds = PackedSpikes(np.zeros((5, 2, 98), np.uint8), np.arange(5), 28, 28)
        >>> [y.tolist() for _, y in iterate_batches(ds, 2)]
        [[0, 1], [2, 3], [4]]
    """
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    order = torch.arange(len(dataset)) if order is None else order
    for start in range(0, len(order), batch_size):
        yield fetch_batch(dataset, order[start:start + batch_size])


def fetch_batch(dataset: torch.utils.data.Dataset, idx: Tensor) -> tuple[Tensor, Tensor]:
    """``(spikes [B, T, 1, H, W], labels int64 [B])`` of items ``idx`` (``get_batch`` if the
    dataset has it, else stacked items). An empty ``idx`` gives an empty batch of the right shape."""
    if hasattr(dataset, "get_batch"):
        return dataset.get_batch(idx)
    if len(idx) == 0:
        x = torch.as_tensor(dataset[0][0])
        return x.new_empty((0,) + tuple(x.shape)), torch.zeros(0, dtype=torch.int64)
    items = [dataset[int(i)] for i in idx]
    return (torch.stack([torch.as_tensor(x) for x, _ in items]),
            torch.tensor([int(y) for _, y in items], dtype=torch.int64))


# --------------------------------------------------------------------------------------------
# MNIST and simulation
# --------------------------------------------------------------------------------------------

def subset_indices(total: int, limit: int | None, subset_seed: int | None = 0) -> Tensor:
    """Choose ``limit`` of ``total`` sample indices at random (seeded), in increasing order.

    Args:
        total: dataset size, >= 1.
        limit: number to keep; ``None`` or >= ``total`` keeps all.
        subset_seed: seed of the ``torch.Generator`` drawing the subset.

    Returns:
        int64 ``[min(limit, total)]``, sorted.

    Raises:
        ValueError: ``limit`` < 1 or not an int.

    Example:
        >>> subset_indices(10, None).tolist()
        [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    """
    if limit is not None and (not isinstance(limit, int) or isinstance(limit, bool) or limit < 1):
        raise ValueError(f"limit must be an int >= 1 or None, got {limit!r}")
    if limit is None or limit >= total:
        return torch.arange(total, dtype=torch.int64)
    gen = torch.Generator().manual_seed(int(subset_seed or 0))
    return torch.randperm(total, generator=gen)[:limit].sort().values


def _open_mnist(split: str, root: str | os.PathLike | None) -> torch.utils.data.Dataset:
    from spikingsim.data.datasets import get_dataset

    return get_dataset("mnist", split, root) if root is not None else get_dataset("mnist", split)


def mnist_images(split: str, root: str | os.PathLike | None = None,
                 indices: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """MNIST digits as float images via ``spikingsim.data.datasets.get_dataset("mnist", ...)``.

    Args:
        split: ``"train"`` (60,000) or ``"test"`` (10,000).
        root: dataset folder passed to ``get_dataset`` (``None``: its default).
        indices: int64 sample indices to load (``None``: all).

    Returns:
        ``(images float32 [N, 1, 28, 28] in [0, 1], labels int64 [N])``.

    Example:
        >>> x, y = mnist_images("test", indices=torch.tensor([0]))  # doctest: +SKIP
        >>> x.shape, int(y[0])                                      # doctest: +SKIP
        (torch.Size([1, 1, 28, 28]), 7)
    """
    ds = _open_mnist(split, root)
    idx = torch.arange(len(ds)) if indices is None else torch.as_tensor(indices, dtype=torch.int64)
    if hasattr(ds, "batch"):  # spikingsim's in-memory MNIST: one indexing op instead of N items
        x, y = ds.batch(idx)
        return x.to(torch.float32).reshape(-1, 1, 28, 28), y.to(torch.int64)
    imgs, labels = [], []
    for i in idx.tolist():
        x, y = ds[i]
        imgs.append(torch.as_tensor(x, dtype=torch.float32).reshape(1, 28, 28))
        labels.append(int(y))
    return torch.stack(imgs), torch.tensor(labels, dtype=torch.int64)


def simulate_mnist(images: Tensor, labels: Tensor, frames: int, model: Any, seed: int,
                   indices: Tensor | None = None, batch_size: int = 500,
                   device: str | torch.device | None = None, progress: bool = False,
                   meta: dict[str, Any] | None = None) -> PackedSpikes:
    """Convert images to spikes with ``spikingsim.simulate`` in batches, kept bit-packed.

    Sample ``j`` uses ``index = indices[j]`` (the sample's index in the source dataset) through
    ``spikingsim.data.transforms.simulate_batch``, so it equals item ``indices[j]`` of
    ``spikingsim.data.transforms.SpikeDataset(dataset, frames, model, seed)`` bit for bit, whatever the
    batch size or device -- the on-the-fly dataset, converted once in batches.

    Args:
        images: float ``[N, 1, H, W]`` in [0, 1] (or uint8).
        labels: int64 ``[N]``.
        frames: readout frames T per sample (40 frames = 1 ms), >= 1.
        model: simulator name (``"pss"``, ``"ifm"``, ``"spikingsim"``, ...), camera YAML path or
            ``Camera`` object, as accepted by ``spikingsim.simulate``.
        seed: simulation seed.
        indices: int64 ``[N]`` source-dataset indices (``None``: 0..N-1).
        batch_size: images per ``simulate`` call.
        device: where to simulate (``None``: CPU); the result is stored on the CPU.
        progress: show a tqdm bar.
        meta: extra description stored on the dataset.

    Returns:
        :class:`PackedSpikes` with ``N`` samples of ``frames`` frames.

    Raises:
        ValueError: ``frames`` < 1 or mismatching lengths.
    """
    from spikingsim.simulation.engine import simulate

    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames must be an int >= 1, got {frames!r}")
    n = images.shape[0]
    if labels.shape[0] != n:
        raise ValueError(f"labels must have N = {n} entries, got {labels.shape[0]}")
    idx = torch.arange(n, dtype=torch.int64) if indices is None else torch.as_tensor(indices, dtype=torch.int64)
    if idx.shape[0] != n:
        raise ValueError(f"indices must have N = {n} entries, got {idx.shape[0]}")
    h, w = images.shape[-2:]
    packed = np.empty((n, frames, math.ceil(h * w / 8)), np.uint8)
    starts = range(0, n, batch_size)
    if progress:
        from tqdm import tqdm
        starts = tqdm(starts, desc=f"simulate {meta.get('simulator', model) if meta else model}",
                      unit="batch", leave=False)
    dev = torch.device(device) if device is not None else None
    for s in starts:
        batch = images[s:s + batch_size]
        if dev is not None:
            batch = batch.to(dev)
        # packed by the engine itself (the kernel writes the bits directly): no bool round trip
        out = simulate(batch, frames, model, seed=seed, index=idx[s:s + batch_size], device=dev, packed=True)
        packed[s:s + batch_size] = out.cpu().numpy()
    info = {"model": str(model), "frames": frames, "seed": seed}
    info.update(meta or {})
    return PackedSpikes(packed, labels, h, w, meta=info)


# --------------------------------------------------------------------------------------------
# HDF5 files (docs/design.md schema)
# --------------------------------------------------------------------------------------------

def load_h5(path: str | os.PathLike) -> PackedSpikes:
    """Read a finished HDF5 spike dataset (docs/design.md schema) into memory, still bit-packed.

    Reads with ``spikingsim.formats.h5store.SpikeH5Dataset`` (which validates the schema and refuses
    unfinished conversions), keeping one bit per pixel-frame: a 10,000-digit 40-frame MNIST file
    is 39 MB in memory, all 60,000 training digits 235 MB.

    Args:
        path: ``.h5`` file with ``spikes`` uint8 ``[N, T, ceil(H*W/8)]``, ``labels`` int64 ``[N]``
            and the schema's attributes.

    Returns:
        :class:`PackedSpikes`; its ``meta`` holds the file's attributes and ``path``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a spike dataset, unreadable or unfinished (``spikingsim.formats.h5store.StoreError``
            and its subclasses; the message names ``path``).

    Example:
        >>> ds = load_h5("spike_mnist_emulated_test.h5")  # doctest: +SKIP
        >>> x, y = ds[0]; x.shape                         # doctest: +SKIP
        torch.Size([40, 1, 28, 28])
    """
    from spikingsim.formats.h5store import SpikeH5Dataset

    h5 = SpikeH5Dataset(path, return_packed=True, in_memory=True)
    try:
        n = len(h5)
        rows = h5.__getitems__(list(range(n))) if n else []  # the batched-read protocol, one copy
        packed = (torch.stack([r for r, _ in rows]).numpy() if rows
                  else np.zeros((0, h5.frames, h5.frame_bytes), np.uint8))
        meta = dict(h5.attrs, path=str(path))
        return PackedSpikes(packed, h5.labels, h5.height, h5.width, meta=meta)
    finally:
        h5.close()


def write_h5(path: str | os.PathLike, dataset: PackedSpikes, attrs: dict[str, Any]) -> Path:
    """Write a :class:`PackedSpikes` as an HDF5 spike dataset with ``spikingsim.formats.h5store.SpikeH5Writer``.

    The writer is crash-safe (work goes to ``<path>.partial``, the final name only ever holds a
    finished file).

    Args:
        path: destination ``.h5``.
        dataset: the samples.
        attrs: at least ``model``, ``config`` (dict), ``seed``, ``source``, ``split``.

    Returns:
        The destination path.
    """
    from spikingsim.formats.h5store import SpikeH5Writer, default_chunk_rows

    n = len(dataset)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    # a chunk may not be taller than the dataset (h5py refuses), so small sets get N-row chunks
    rows = max(1, min(n, default_chunk_rows(dataset.frames, dataset.height, dataset.width)))
    with SpikeH5Writer(path, n_rows=n, height=dataset.height, width=dataset.width, frames=dataset.frames,
                       attrs=attrs, chunk_rows=rows, overwrite=True) as w:  # a cache entry, rebuilt
        step = 4096
        for s in range(0, n, step):
            w.write(dataset.packed[s:s + step], dataset.labels[s:s + step])
        return w.finish()


# --------------------------------------------------------------------------------------------
# folders of real recordings
# --------------------------------------------------------------------------------------------

class RecordingFolder(torch.utils.data.Dataset):
    """A folder of real spiking-camera recordings of single labelled digits.

    Accepted files (sorted by name), read by ``spikingsim.formats.io.read_recording``:

    - ``*.npz``, each with ``spikes`` uint8 ``[T, H, W]`` (0/1) and ``label`` (int);
    - ``*.dat`` (Vidar raw stream: no header, rows stored bottom-to-top) plus ``labels.csv`` with
      the header ``name,label`` (``name`` = file name with or without the extension; it also
      overrides or supplies the label of an ``.npz``). ``height`` and ``width`` give the ``.dat``
      frame size (``.dat`` files carry none; default: the Vidar's 250 x 400), ``header_cols`` the
      extra columns some cameras append to every row.

    A recording whose frame is not ``size`` is resized per frame by area averaging
    (``F.interpolate(mode="area")``), so its items are float32 spike fractions in [0, 1] and the
    ANN's TFW rate of it is the area-averaged rate. Crop the digit first if the recording shows
    more than the digit. With ``frames`` set, only the first ``frames`` frames are used (e.g. 40 =
    1 ms, the paper's protocol); recordings must have equal length to be batched.

    Args:
        folder: the directory.
        height, width: frame size of ``.dat`` files in pixels (checked against ``.npz`` files).
        size: ``(H, W)`` the model needs, default (28, 28).
        frames: use the first this many frames (``None``: all).
        header_cols: extra columns per stored ``.dat`` row (0 or 16 on Vidar cameras).

    Items: ``(bool or float32 [T, 1, H, W], int)``.

    Raises:
        ValueError: not a directory, no recordings, a recording without a label, a bad
            ``labels.csv``, or (at item access) a malformed or too short file.

    Example:
        >>> ds = RecordingFolder("my_spike_mnist/", frames=40)  # doctest: +SKIP
        >>> ds[0][0].shape                                      # doctest: +SKIP
        torch.Size([40, 1, 28, 28])
    """

    def __init__(self, folder: str | os.PathLike, height: int | None = None, width: int | None = None,
                 size: tuple[int, int] = (28, 28), frames: int | None = None, header_cols: int = 0) -> None:
        root = Path(folder)
        if not root.is_dir():
            raise ValueError(f"folder {str(root)!r} is not a directory")
        self.files = sorted(root.glob("*.npz")) + sorted(root.glob("*.dat"))
        if not self.files:
            raise ValueError(f"folder {str(root)!r} holds no .npz or .dat recordings")
        if frames is not None and (not isinstance(frames, int) or frames < 1):
            raise ValueError(f"frames must be an int >= 1 or None, got {frames!r}")
        csv_labels: dict[str, int] = {}
        lab = root / "labels.csv"
        if lab.is_file():
            with open(lab, newline="") as fh:
                reader = csv.DictReader(fh)
                if reader.fieldnames is None or not {"name", "label"} <= set(reader.fieldnames):
                    raise ValueError(f"labels.csv {str(lab)!r} must have the header name,label, "
                                     f"got {reader.fieldnames}")
                for row in reader:
                    try:
                        csv_labels[Path(row["name"].strip()).stem] = int(row["label"])
                    except (TypeError, ValueError) as exc:
                        raise ValueError(f"labels.csv {str(lab)!r}: bad row {row}") from exc
        self.folder, self.size, self.frames = root, tuple(size), frames
        self.height, self.width, self.header_cols = height, width, header_cols
        self.labels: list[int] = []
        for f in self.files:
            if f.stem in csv_labels:
                self.labels.append(csv_labels[f.stem])
                continue
            if f.suffix == ".npz":
                with np.load(f) as z:
                    if "label" in z:
                        self.labels.append(int(z["label"]))
                        continue
            raise ValueError(f"recording {f.name!r} has no label (no 'label' in the .npz and no row "
                             f"in {str(lab)!r})")
        self.meta = {"source": "recordings", "path": str(root)}

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> tuple[Tensor, int]:
        from spikingsim.formats.io import read_recording

        f = self.files[i]
        if f.suffix == ".dat":
            rec = read_recording(f, self.height, self.width, header_cols=self.header_cols,
                                 num_frames=self.frames)
        else:
            rec = read_recording(f, self.height, self.width)
        x = rec.spikes
        if self.frames is not None:
            if x.shape[0] < self.frames:
                raise ValueError(f"recording {f.name!r} has {x.shape[0]} frames, fewer than "
                                 f"frames = {self.frames}")
            x = x[: self.frames]
        x = x.unsqueeze(1)  # [T, 1, H, W]
        if tuple(x.shape[-2:]) != self.size:
            x = F.interpolate(x.float(), size=self.size, mode="area")
        return x, self.labels[i]


def open_test_data(path: str | os.PathLike, **kwargs: Any) -> torch.utils.data.Dataset:
    """Open test data: an HDF5 spike file or a folder of real recordings.

    Args:
        path: ``.h5`` / ``.hdf5`` file (:func:`load_h5`) or directory (:class:`RecordingFolder`).
        **kwargs: passed to :class:`RecordingFolder` (``height``, ``width``, ``frames``, ``size``).

    Raises:
        ValueError: ``path`` is neither.
    """
    p = Path(path)
    if p.is_dir():
        return RecordingFolder(p, **kwargs)
    if p.is_file():
        return load_h5(p)
    raise ValueError(f"data {str(p)!r} is neither an HDF5 file nor a folder of recordings")


def spec_key(spec: dict[str, Any]) -> str:
    """Short stable hash of a data spec (and of a camera YAML file's bytes when it names one).

    Used to name cached conversions, so a changed spec or camera file never reuses a stale cache.

    Example:
        >>> len(spec_key({"camera": "pss", "frames": 40}))
        12
    """
    spec = dict(spec)
    cam = spec.get("camera")
    data = b""
    if isinstance(cam, str) and Path(cam).is_file():
        # the file's name and bytes, not where it was found: the same camera from another cwd hits
        spec["camera"], data = Path(cam).name, Path(cam).read_bytes()
    h = hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode() + data)
    return h.hexdigest()[:12]


_SPEC_KEYS = {"name", "path", "camera", "simulator", "split", "limit", "subset_seed", "frames", "seed",
              "root", "height", "width", "header_cols"}


def make_dataset(spec: dict[str, Any], cache_dir: str | os.PathLike | None = None,
                 device: str | torch.device | None = None, progress: bool = False,
                 batch_size: int = 500, ranks: Any = None) -> torch.utils.data.Dataset:
    """Build the dataset a config describes: a file / folder, or MNIST converted by a camera.

    Spec forms (YAML mappings):

    - ``{path: FILE.h5 | FOLDER, [frames, height, width]}``: :func:`open_test_data`;
    - ``{camera: MODEL, split: train|test, limit: N|null, subset_seed: S, frames: T, seed: K,
      [root: MNIST_ROOT], [name: ...]}``: the ``limit`` digits drawn by ``subset_seed`` from the
      MNIST ``split``, converted with ``spikingsim.simulate(..., model=MODEL, seed=K)``; ``MODEL``
      is a simulator name (``pss``, ``ifm``, ``spikingsim``, ...) or a camera YAML path.
      ``simulator`` is accepted as a synonym of ``camera``.

    With ``cache_dir`` a converted spec is written once to ``cache_dir/<name>-<hash>.h5`` (the
    hash covers the spec and the camera file's bytes) and read back on later calls.

    Args:
        spec: the mapping above.
        cache_dir: folder for cached conversions (``None``: keep in memory only).
        device: where to simulate.
        progress: tqdm bars.
        batch_size: images per ``simulate`` call.
        ranks: a :class:`spikingsim.data.distributed.Ranks` under torchrun: every rank gets the same
            dataset, the simulation split over the ranks (:func:`training.ddp.simulate_shared`);
            rank 0 alone reads and writes the cache. ``path`` specs are read by every rank.

    Returns:
        A dataset of ``(spikes [T, 1, 28, 28], label)``; in-memory ones have ``get_batch``.

    Raises:
        ValueError: unknown keys, neither ``path`` nor ``camera``, or bad values.

    Example:
        >>> ds = make_dataset({"camera": "spikingsim", "split": "test", "limit": 100,
        ...                    "subset_seed": 0, "frames": 40, "seed": 1})  # doctest: +SKIP
    """
    if not isinstance(spec, dict):
        raise ValueError(f"spec must be a mapping, got {type(spec).__name__}")
    unknown = sorted(set(spec) - _SPEC_KEYS)
    if unknown:
        raise ValueError(f"spec has unknown keys {unknown} (allowed: {sorted(_SPEC_KEYS)})")
    if "path" in spec:
        p = Path(spec["path"])
        if p.is_dir():
            kw = {k: spec[k] for k in ("frames", "height", "width", "header_cols") if k in spec}
            return RecordingFolder(p, **kw)
        ds = open_test_data(p)
        frames = spec.get("frames")
        if frames is not None and frames != ds.frames:
            if not isinstance(frames, int) or not 1 <= frames <= ds.frames:
                raise ValueError(f"spec frames must be an int in [1, {ds.frames}] for {str(p)!r}, "
                                 f"got {frames!r}")
            ds = PackedSpikes(ds.packed[:, :frames], ds.labels, ds.height, ds.width,
                              meta=dict(ds.meta, frames=frames))
        return ds
    camera = spec.get("camera", spec.get("simulator"))
    if camera is None:
        raise ValueError(f"spec needs 'path' or 'camera', got keys {sorted(spec)}")
    split = spec.get("split", "train")
    if split not in ("train", "test"):
        raise ValueError(f"spec split must be 'train' or 'test', got {split!r}")
    frames = spec.get("frames", 40)
    seed = spec.get("seed", 0)
    limit = spec.get("limit")
    subset_seed = spec.get("subset_seed", 0)
    from spikingsim.simulation.engine import rng_version_for
    full = {"camera": str(camera), "split": split, "limit": limit, "subset_seed": subset_seed,
            "frames": frames, "seed": seed, "root": spec.get("root"),
            # the random stream the engine draws on this device: a cache of another stream is not reused
            "rng_version": rng_version_for(camera, device or "cpu")}
    cache = None
    if cache_dir is not None:
        stem = spec.get("name") or Path(str(camera)).stem
        stem = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(stem))
        cache = Path(cache_dir) / f"{stem}-{split}-{spec_key(full)}.h5"
        found = None
        if cache.is_file() and (ranks is None or ranks.is_main):
            try:
                found = load_h5(cache)
            except ValueError:  # an unreadable / foreign cache file is rebuilt, not trusted
                pass
        if ranks is not None:
            from training.ddp import broadcast_dataset
            found = broadcast_dataset(ranks, found)
        if found is not None:
            return found
    from spikingsim.data.datasets import describe
    source_ds = _open_mnist(split, spec.get("root"))
    idx = subset_indices(len(source_ds), limit, subset_seed)
    images, labels = mnist_images(split, spec.get("root"), idx)
    # the provenance string `spikingsim convert` writes for the same source
    meta = {"simulator": str(camera), "split": split, "limit": limit, "subset_seed": subset_seed,
            "source": describe(source_ds)}
    if ranks is None:
        ds = simulate_mnist(images, labels, frames, camera, seed, indices=idx, batch_size=batch_size,
                            device=device, progress=progress, meta=meta)
    else:
        from training.ddp import simulate_shared
        ds = simulate_shared(images, labels, frames, camera, seed, indices=idx, ranks=ranks, batch_size=batch_size,
                             device=device, progress=progress, meta=meta)
    if cache is not None and (ranks is None or ranks.is_main):
        write_h5(cache, ds, attrs={"model": str(camera), "seed": int(seed), "source": meta["source"],
                                   "split": split, "config": dict(full, camera=str(camera)),
                                   "rng_version": full["rng_version"]})
    return ds
