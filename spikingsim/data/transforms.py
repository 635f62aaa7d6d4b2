"""Dataset-side use of the engine: a per-sample transform, a dataset wrapper, a batched GPU path.

All three call :func:`spikingsim.simulate`, and a sample's random stream is derived from
``(seed, sample index)`` only (counter-based RNG, ``spikingsim.simulation.rng``). Hence, with the same seed and
model, ``SpikeDataset(ds, T, m, seed)[i]``, ``to_spikes(ds[i][0], T, m, seed=seed, index=i)`` and
row ``i`` of ``simulate_batch(images, T, m, seed=seed, indices=idx)`` are identical, whatever the
batch size, shuffling, worker count or device -- and identical to row ``i`` of a file written by
``spikingsim convert``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch.utils.data import Dataset

from spikingsim.simulation.camera import Camera, load_camera
from spikingsim.simulation.engine import simulate


def _epoch_seed(seed: int, epoch: int) -> int:
    from spikingsim.simulation import rng
    return int(rng.splitmix64_int(seed ^ (epoch * 0x9E3779B1 + 1))) & ((1 << 62) - 1)


def to_spikes(image: Any, frames: int, model: Any = "spikingsim", *, seed: int, index: int = 0,
              config: dict | None = None) -> torch.Tensor:
    """Functional transform: one image ``[C, H, W]`` / ``[H, W]`` -> spikes bool ``[T, 1, H, W]``.

    The stream is a function of ``(seed, index)``; pass the dataset index for reproducible data.
    """
    return simulate(image, frames, model, seed=seed, index=torch.tensor([index]), config=config)


@dataclass
class ToSpikes:
    """torchvision-style transform: image -> bool spikes ``[T, 1, H, W]``.

    A bare transform does not know the sample index, so each call uses ``index = 0`` unless given;
    for per-sample streams that survive shuffling and workers use :class:`SpikeDataset`.

    Example:
        >>> t = ToSpikes(frames=40, model="spikingsim", seed=0)
        >>> t(torch.rand(1, 28, 28)).shape
        torch.Size([40, 1, 28, 28])
    """

    frames: int
    model: Any = "spikingsim"
    seed: int = 0
    config: dict | None = None

    def __post_init__(self) -> None:
        if isinstance(self.frames, bool) or not isinstance(self.frames, int) or self.frames < 1:
            raise ValueError(f"frames: expected an int >= 1, got {self.frames!r}")
        self._camera = load_camera(self.model, self.config)

    def __call__(self, image: Any, index: int = 0) -> torch.Tensor:
        return to_spikes(image, self.frames, self._camera, seed=self.seed, index=index)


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
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
            raise ValueError(f"frames: expected an int >= 1, got {frames!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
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
                   indices: torch.Tensor, config: dict | None = None,
                   device: torch.device | str | None = None) -> torch.Tensor:
    """Batched device path: images ``[B, C, H, W]`` (e.g. from a DataLoader) -> ``[B, T, 1, H, W]``.

    ``indices`` are the dataset indices of the batch (a DataLoader over :class:`IndexedDataset`
    yields them), so row b equals ``SpikeDataset(...)[indices[b]]`` bit for bit, on any device.
    """
    indices = torch.as_tensor(indices, dtype=torch.int64).reshape(-1)
    if images.ndim != 4 or images.shape[0] != indices.numel():
        raise ValueError(f"images: expected [B, C, H, W] with B = len(indices) = {indices.numel()}, "
                         f"got {tuple(images.shape)}")
    return simulate(images, frames, model, seed=seed, index=indices, config=config, device=device)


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
