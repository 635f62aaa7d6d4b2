"""DistributedDataParallel training under torchrun: the seeded order split over ranks, and
training data simulated once over all ranks.

``torchrun --nproc-per-node W -m training.train --config C --out D`` (and ``-m training.reproduce``)
trains one model with W processes (:class:`torch.nn.parallel.DistributedDataParallel`; gloo on
the CPU, NCCL for CUDA tensors, via :class:`spikingsim.data.distributed.Ranks`).

The order (:func:`rank_slice`). Every rank draws the epoch's permutation from the same seeded
generator as the single-process loop. Step ``s`` takes the *global batch* ``order[s G : (s+1) G]``
with ``G = batch_size x W`` (``train.batch_size`` is per rank); rank ``r`` takes the ``r``-th of
``W`` contiguous, near-equal pieces of it. The ranks' pieces are disjoint and together are the
global batch, and each rank's loss is weighted by ``W x (its rows) / (rows of the global batch)``
so that DDP's gradient average is the gradient of the global batch's mean loss. So W ranks with
``batch_size`` B take exactly the steps of one process with ``batch_size`` ``B x W``, up to
floating-point summation order; steps per epoch are ``ceil(N / (B W))``. Logged loss and
accuracy are summed over the ranks. Rank 0 alone writes checkpoints and logs; resuming, rank 0
reads the checkpoint and sends it to the others.

The data (:func:`simulate_shared`). Training digits simulated from MNIST are simulated once: rank
``r`` simulates the ``r``-th contiguous piece with each sample's own stream (seed, MNIST index),
and the bit-packed pieces are all-gathered, so every rank holds the dataset a single process
builds, bit for bit (on the same device type).
"""
from __future__ import annotations

from typing import Any, Iterator

import numpy as np
import torch
from torch import Tensor

from spikingsim.data.distributed import Ranks

__all__ = ["rank_slice", "rank_batches", "loss_weight", "sum_over_ranks", "simulate_shared", "broadcast_dataset"]


def rank_slice(n: int, world: int, rank: int) -> tuple[int, int]:
    """Rank ``rank``'s contiguous piece ``[a, b)`` of ``n`` items split over ``world`` ranks.

    Pieces differ in size by at most one item; a piece is empty when ``n < world``.

    Example:
        >>> [rank_slice(5, 2, r) for r in range(2)], rank_slice(1, 2, 0)
        ([(0, 2), (2, 5)], (0, 0))
    """
    return rank * n // world, (rank + 1) * n // world


def rank_batches(order: Tensor, batch_size: int, world: int, rank: int) -> Iterator[tuple[Tensor, int]]:
    """This rank's indices for each step of an epoch over ``order`` and the global batch's size.

    Yields:
        ``(indices int64 [b_r], global batch size G_s)``, one per step; ``ceil(len(order) / (B W))``
        steps, the same count on every rank (a rank's piece may be empty on the last step).

    Example:
        >>> [(i.tolist(), g) for i, g in rank_batches(torch.arange(7), 2, 2, 1)]
        [([2, 3], 4), ([5, 6], 3)]
    """
    G = batch_size * world
    for s in range(0, len(order), G):
        glob = order[s:s + G]
        a, b = rank_slice(len(glob), world, rank)
        yield glob[a:b], len(glob)


def loss_weight(rows: int, global_rows: int, world: int) -> float:
    """Factor on a rank's mean loss so that DDP's average gradient is the global batch's mean.

    DDP averages the ranks' gradients (divides their sum by W); rank r's mean loss over its
    ``b_r`` rows times ``W b_r / G`` makes that average ``(1/G) sum over all G rows``. Exactly 1.0
    when the pieces are equal.

    Example:
        >>> loss_weight(16, 32, 2), loss_weight(1, 3, 2)
        (1.0, 0.6666666666666666)
    """
    return world * rows / global_rows


def sum_over_ranks(ranks: Ranks, values: list[float]) -> list[float]:
    """Element-wise sum of ``values`` over all ranks (float64, through gloo)."""
    import torch.distributed as dist

    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def _all_gather_rows(ranks: Ranks, block: np.ndarray) -> np.ndarray:
    """Concatenate every rank's ``block`` (same trailing shape, any row count) in rank order."""
    import torch.distributed as dist

    counts = ranks.gather(int(block.shape[0]))
    most = max(counts)
    pad = np.zeros((most,) + block.shape[1:], dtype=block.dtype)
    pad[:block.shape[0]] = block
    out = [torch.empty_like(torch.from_numpy(pad)) for _ in range(ranks.world_size)]
    dist.all_gather(out, torch.from_numpy(pad))
    return np.concatenate([o.numpy()[:c] for o, c in zip(out, counts)])


def simulate_shared(images: Tensor, labels: Tensor, frames: int, model: Any, seed: int, *, indices: Tensor,
                    ranks: Ranks, batch_size: int = 500, device: Any = None, progress: bool = False,
                    meta: dict[str, Any] | None = None):
    """:func:`training.data.simulate_mnist` with the work split over the ranks.

    Every rank passes the same ``images``/``labels``/``indices`` ``[N]``; rank ``r`` simulates
    :func:`rank_slice` ``r`` of them (sample ``j`` with index ``indices[j]``, as always), and
    the packed pieces are all-gathered. Returns the same :class:`~training.data.PackedSpikes` on
    every rank, equal to the single-process one.
    """
    from training.data import PackedSpikes, simulate_mnist

    a, b = rank_slice(int(images.shape[0]), ranks.world_size, ranks.rank)
    part = simulate_mnist(images[a:b], labels[a:b], frames, model, seed, indices=indices[a:b],
                          batch_size=batch_size, device=device, progress=progress and ranks.is_main, meta=meta)
    packed = _all_gather_rows(ranks, part.packed)
    return PackedSpikes(packed, labels, part.height, part.width, meta=part.meta)


def broadcast_dataset(ranks: Ranks, ds: Any):
    """Rank 0's in-memory :class:`~training.data.PackedSpikes` (or None) on every rank."""
    import torch.distributed as dist
    from training.data import PackedSpikes

    head = ranks.broadcast(None if ds is None else (ds.packed.shape, ds.labels.numpy(), ds.height, ds.width, ds.meta))
    if head is None:
        return None
    shape, labels, h, w, meta = head
    buf = torch.from_numpy(ds.packed) if ranks.is_main else torch.empty(tuple(shape), dtype=torch.uint8)
    dist.broadcast(buf, src=0)
    return ds if ranks.is_main else PackedSpikes(buf.numpy(), labels, h, w, meta=meta)
