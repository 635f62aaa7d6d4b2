"""Bit packing of spike frames: the layout of every HDF5 spike dataset and Vidar-style stream.

Each frame's ``H * W`` pixels, row-major, 8 per byte, least-significant bit first (identical to
``numpy.packbits(..., bitorder="little")``), zero padding in the last byte. Used by
:mod:`spikingsim.formats.io` and :mod:`spikingsim.formats.h5store` (which import this module,
never each other's internals).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from spikingsim.checks import check_int

def as_binary_bool(x: Any, name: str) -> torch.Tensor:
    """``x`` (tensor or array of 0/1 in any real dtype) as a ``torch.bool`` tensor on its device."""
    if isinstance(x, np.ndarray):
        if x.dtype == np.bool_:
            return torch.from_numpy(np.ascontiguousarray(x))
        if x.dtype.kind not in "biuf":
            raise ValueError(f"{name}: expected 0/1 spikes (bool, integer or float), got dtype {x.dtype}")
        if x.dtype.kind == "f" and np.isnan(x).any():
            raise ValueError(f"{name}: contains NaN; spikes must be 0 or 1")
        if x.size and ((x != 0) & (x != 1)).any():
            bad = np.unique(x[(x != 0) & (x != 1)])[:5]
            raise ValueError(f"{name}: spikes must be 0 or 1, got values {bad.tolist()}")
        return torch.from_numpy(x != 0)
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor or numpy.ndarray, got {type(x).__name__}")
    if x.dtype == torch.bool:
        return x
    if x.is_complex() or x.dtype in (torch.quint8, torch.qint8, torch.qint32):
        raise ValueError(f"{name}: expected 0/1 spikes (bool, integer or float), got dtype {x.dtype}")
    if x.is_floating_point() and bool(torch.isnan(x).any()):
        raise ValueError(f"{name}: contains NaN; spikes must be 0 or 1")
    bad = (x != 0) & (x != 1)
    if bool(bad.any()):
        raise ValueError(f"{name}: spikes must be 0 or 1, got values {torch.unique(x[bad])[:5].tolist()}")
    return x != 0


def packed_frame_bytes(height: int, width: int) -> int:
    """Bytes per bit-packed frame: ``ceil(height * width / 8)``.

    Raises:
        ValueError: if ``height`` or ``width`` is not a positive int.

    Example:
        >>> packed_frame_bytes(250, 400), packed_frame_bytes(28, 28), packed_frame_bytes(3, 3)
        (12500, 98, 2)
    """
    return (check_int(height, "height") * check_int(width, "width") + 7) // 8


def pack_frames(spikes: torch.Tensor) -> torch.Tensor:
    """Bit-pack every frame of ``spikes``: row-major pixels, 8 per byte, least-significant bit first.

    Byte ``k`` of a frame holds pixels ``8k .. 8k+7`` of the flattened ``H * W`` frame, pixel
    ``8k + j`` in bit ``j``; the last byte is zero-padded. The result equals
    ``numpy.packbits(spikes.reshape(..., H*W), axis=-1, bitorder="little")``, which is what runs for
    CPU tensors; on other devices (CUDA) it is 8 vectorised torch shift/or ops, one per bit position.

    Args:
        spikes: ``[..., H, W]`` (typically ``[..., T, H, W]``) ``torch.bool``, or any real dtype
            holding only 0 and 1 (checked). Any device.

    Returns:
        ``torch.uint8`` ``[..., ceil(H*W/8)]`` on the same device.

    Raises:
        ValueError: if ``spikes`` is not a tensor/array, has fewer than 2 dims, contains NaN or
            values other than 0/1.

    Example:
        >>> pack_frames(torch.zeros(40, 28, 28, dtype=torch.bool)).shape
        torch.Size([40, 98])
    """
    s = as_binary_bool(spikes, "spikes")
    if s.ndim < 2:
        raise ValueError(f"spikes: expected [..., H, W] with at least 2 dims, got shape {tuple(s.shape)}")
    if s.device.type == "cpu":
        # numpy's packbits is SIMD C, ~5-10x faster than the torch ops below on a CPU
        *lead, h, w = s.shape
        flat = s.reshape(*lead, h * w).numpy()
        return torch.from_numpy(np.packbits(flat, axis=-1, bitorder="little"))
    return _pack_torch(s)


def _pack_torch(s: torch.Tensor) -> torch.Tensor:
    """:func:`pack_frames` in torch ops (any device); ``s`` is bool ``[..., H, W]``."""
    *lead, h, w = s.shape
    n_pix = h * w
    n_bytes = (n_pix + 7) // 8
    bits = s.reshape(*lead, n_pix).view(torch.uint8)
    if n_bytes * 8 != n_pix:
        bits = torch.nn.functional.pad(bits, (0, n_bytes * 8 - n_pix))
    bits = bits.reshape(*lead, n_bytes, 8)
    out = bits[..., 0].contiguous()
    for j in range(1, 8):
        out |= bits[..., j] << j
    return out


def unpack_frames(packed: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Inverse of :func:`pack_frames`: ``uint8 [..., ceil(H*W/8)]`` -> ``bool [..., H, W]``.

    Padding bits of the last byte are ignored. Runs on ``packed``'s device (unpacking on the GPU
    moves 8x fewer bytes across PCIe than moving unpacked frames).

    Args:
        packed: ``torch.uint8`` (or numpy uint8) ``[..., ceil(height*width/8)]``.
        height, width: frame size in pixels.

    Returns:
        ``torch.bool`` ``[..., height, width]`` on ``packed``'s device.

    Raises:
        ValueError: if ``packed`` is not uint8, its last dim is not ``ceil(height*width/8)``, or
            ``height``/``width`` are not positive ints.

    Example:
        >>> s = torch.rand(2, 40, 28, 28) < 0.2
        >>> bool((unpack_frames(pack_frames(s), 28, 28) == s).all())
        True
    """
    if isinstance(packed, np.ndarray):
        packed = torch.from_numpy(np.ascontiguousarray(packed)) if packed.dtype == np.uint8 else packed
    if not isinstance(packed, torch.Tensor) or packed.dtype != torch.uint8:
        got = packed.dtype if isinstance(packed, (torch.Tensor, np.ndarray)) else type(packed).__name__
        raise ValueError(f"packed: expected a uint8 tensor [..., ceil(H*W/8)], got {got}")
    n_bytes = packed_frame_bytes(height, width)
    if packed.ndim < 1 or packed.shape[-1] != n_bytes:
        raise ValueError(f"packed: expected last dim ceil({height}*{width}/8) = {n_bytes} bytes, got shape "
                         f"{tuple(packed.shape)}")
    if packed.device.type == "cpu":
        flat = np.unpackbits(packed.numpy(), axis=-1, count=height * width, bitorder="little")
        return torch.from_numpy(flat.view(np.bool_)).reshape(*packed.shape[:-1], height, width)
    return _unpack_torch(packed, height, width)


def _unpack_torch(packed: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """:func:`unpack_frames` in torch ops (any device)."""
    n_bytes = packed.shape[-1]
    shifts = torch.arange(8, dtype=torch.uint8, device=packed.device)
    bits = ((packed.unsqueeze(-1) >> shifts) & 1).view(torch.bool)
    flat = bits.reshape(*packed.shape[:-1], n_bytes * 8)
    if n_bytes * 8 != height * width:
        flat = flat[..., : height * width]
    return flat.reshape(*packed.shape[:-1], height, width)


# ---------------------------------------------------------------------------------------------
# the Recording record


__all__ = ["as_binary_bool", "packed_frame_bytes", "pack_frames", "unpack_frames"]
