"""Dataset-side use of the engine: a per-sample transform, a dataset wrapper, a batched GPU path.

All three call :func:`spikingsim.simulate`, and a sample's random stream is derived from
``(seed, sample index)`` only (counter-based RNG, ``spikingsim.simulation.rng``). Hence, with the same seed and
model, ``SpikeDataset(ds, T, m, seed)[i]``, ``to_spikes(ds[i][0], T, m, seed=seed, index=i)`` and
row ``i`` of ``simulate_batch(images, T, m, seed=seed, index=idx)`` are identical, whatever the
batch size, shuffling, worker count or device -- and identical to row ``i`` of a file written by
``spikingsim convert``.

A transform in a torchvision ``Compose`` is called without the sample index. Then the stream is
keyed by the image itself: ``index = content_index(image)``, a 62-bit BLAKE2b hash of the luminance
the camera sees (its shape and float32 bytes), with bit 62 set so it never equals a dataset index.
The same image under the same seed always gives the same spikes (reproducible epochs, whatever
the worker count, shuffling or call order), distinct images get independent noise, and an image
changed by a random augmentation gets fresh noise. Identical images share one stream: where
samples can repeat (e.g. all-black frames) and must differ, use :class:`SpikeDataset`, which keys
by the index. A per-call counter was rejected: it would make a sample's noise depend on which
worker drew it and in which order, and a transform never mutates itself.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import torch
from torch.utils.data import Dataset

from spikingsim.checks import check_int
from spikingsim.simulation.camera import Camera, load_camera
from spikingsim.simulation.engine import simulate
from spikingsim.simulation.luminance import to_luminance

#: Bit 62 of a content index: dataset indices (< 2**62) and image hashes never collide.
CONTENT_INDEX_BIT = 1 << 62


def _epoch_seed(seed: int, epoch: int) -> int:
    from spikingsim.simulation import rng
    return int(rng.splitmix64_int(seed ^ (epoch * 0x9E3779B1 + 1))) & ((1 << 62) - 1)


def content_index(image: Any) -> int:
    """The stream index of an image simulated without a sample index: a hash of its luminance.

    ``CONTENT_INDEX_BIT | (BLAKE2b-64(shape, float32 luminance bytes) mod 2**62)``. Equal
    luminance gives an equal index (so uint8 ``x`` and float ``x / 255`` agree), any other image
    a different one (up to a 2**-62 collision chance per pair).

    Example:
        >>> content_index(torch.zeros(8, 8)) == content_index(torch.zeros(8, 8, dtype=torch.uint8))
        True
    """
    lum = to_luminance(image).detach().to("cpu", torch.float32).contiguous()
    h = hashlib.blake2b(digest_size=8)
    h.update(repr(tuple(lum.shape)).encode())
    h.update(lum.numpy().tobytes())
    return CONTENT_INDEX_BIT | (int.from_bytes(h.digest(), "little") & (CONTENT_INDEX_BIT - 1))


def to_spikes(image: Any, frames: int, model: Any = "spikingsim", *, seed: int, index: int | None = None,
              config: dict | None = None) -> torch.Tensor:
    """Functional transform: one image ``[C, H, W]`` / ``[H, W]`` -> spikes bool ``[T, 1, H, W]``.

    Args:
        index: the dataset index: the stream is ``(seed, index)``, as in :class:`SpikeDataset`.
            Default None: the stream is keyed by the image (:func:`content_index`), so each
            distinct image gets its own noise, reproducibly.
    """
    if index is None:
        index = content_index(image)
    elif isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(f"index: expected an int >= 0 (the dataset index) or None, got {index!r}")
    return simulate(image, frames, model, seed=seed, index=torch.tensor([index]), config=config)


@dataclass(frozen=True)
class ToSpikes:
    """torchvision-style transform: image -> bool spikes ``[T, 1, H, W]``.

    Frozen: the camera is resolved once, in ``__post_init__``, and a call never changes the
    transform. Called without a sample index (as in ``Compose``) the stream is keyed by the
    image (see the module docstring: same image, same spikes; distinct images, independent
    noise); ``t(image, index=i)`` gives exactly ``SpikeDataset(...)[i]``.

    Example:
        >>> t = ToSpikes(frames=40, model="spikingsim", seed=0)
        >>> t(torch.rand(1, 28, 28)).shape
        torch.Size([40, 1, 28, 28])
    """

    frames: int
    model: Any = "spikingsim"
    seed: int = 0
    config: dict | None = None
    camera: Camera = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 1:
            raise ValueError(f"frames: expected an int >= 1, got {self.frames!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {self.seed!r}")
        object.__setattr__(self, "camera", load_camera(self.model, self.config))

    def __call__(self, image: Any, index: int | None = None) -> torch.Tensor:
        return to_spikes(image, self.frames, self.camera, seed=self.seed, index=index)


class SpikeDataset(Dataset):
    """Wrap any ``(image, label)`` dataset; item ``i`` is ``(spikes bool [T, 1, H, W], label)``.

    Args:
        dataset: items ``(image, label)`` with images as accepted by :func:`spikingsim.simulate`
            (e.g. ``spikingsim.data.datasets.get_dataset("mnist", "train")``).
        frames: readout frames per sample (1 ms = 40).
        model: preset name, YAML path, mapping or Camera.
        seed: int; sample ``i`` uses the stream ``(seed, i)`` (or ``(seed_e, i)`` in epoch e with
            ``fresh_noise_per_epoch=True``; call :meth:`set_epoch` from the training loop).
        config: overrides merged into the preset.
    """

    def __init__(self, dataset: Any, frames: int, model: Any = "spikingsim", seed: int = 0, *,
                 config: dict | None = None, fresh_noise_per_epoch: bool = False):
        frames = check_int(frames, "frames", minimum=1)
        seed = check_int(seed, "seed", minimum=0)
        self.dataset = dataset
        self.frames = frames
        self.camera: Camera = load_camera(model, config)
        self.seed = seed
        self.fresh_noise_per_epoch = fresh_noise_per_epoch
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the noise of ``epoch`` (only with ``fresh_noise_per_epoch=True``)."""
        self.epoch = int(epoch)

    @property
    def stream_seed(self) -> int:
        return _epoch_seed(self.seed, self.epoch) if self.fresh_noise_per_epoch else self.seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int):
        if i < 0:
            i += len(self)
        image, label = self.dataset[i]
        return to_spikes(image, self.frames, self.camera, seed=self.stream_seed, index=i), label

    def __getitems__(self, indices: list[int]):
        """A whole DataLoader batch in one engine call (same spikes as item by item).

        ``DataLoader`` uses this automatically (torch >= 2.1), so with ``num_workers >= 1`` the next
        batch is simulated in a worker while the main process trains on the current one.
        """
        idx = [i + len(self) if i < 0 else i for i in indices]
        if hasattr(self.dataset, "__getitems__"):
            items = self.dataset.__getitems__(idx)
        else:
            items = [self.dataset[i] for i in idx]
        images = [img if isinstance(img, torch.Tensor) else None for img, _ in items]
        if any(im is None for im in images) or len({tuple(im.shape) for im in images}) != 1:
            return [self[i] for i in idx]  # PIL / mixed sizes: per item
        spikes = simulate(torch.stack(images), self.frames, self.camera, seed=self.stream_seed,
                          index=torch.tensor(idx, dtype=torch.int64))
        return [(spikes[j], label) for j, (_, label) in enumerate(items)]


def simulate_batch(images: torch.Tensor, frames: int, model: Any = "spikingsim", *, seed: int,
                   index: torch.Tensor, config: dict | None = None,
                   device: torch.device | str | None = None) -> torch.Tensor:
    """Batched device path: images ``[B, C, H, W]`` (e.g. from a DataLoader) -> ``[B, T, 1, H, W]``.

    ``index`` holds the dataset indices of the batch (int64 ``[B]``; a DataLoader over
    :class:`IndexedDataset` yields them), so row b equals ``SpikeDataset(...)[index[b]]`` bit for
    bit, on any device. (``index`` is the name every entry point uses for sample indices.)
    """
    index = torch.as_tensor(index, dtype=torch.int64).reshape(-1)
    if images.ndim != 4 or images.shape[0] != index.numel():
        raise ValueError(f"images: expected [B, C, H, W] with B = len(index) = {index.numel()}, "
                         f"got {tuple(images.shape)}")
    return simulate(images, frames, model, seed=seed, index=index, config=config, device=device)


class IndexedDataset(Dataset):
    """``(image, label)`` -> ``(image, label, index)``, for :func:`simulate_batch` after a DataLoader."""

    def __init__(self, dataset: Any):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int):
        image, label = self.dataset[i]
        return image, label, i


__all__ = ["to_spikes", "ToSpikes", "SpikeDataset", "simulate_batch", "IndexedDataset"]
