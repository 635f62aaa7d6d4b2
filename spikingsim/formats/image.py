"""Image files: the one reader of still images (OpenCV) and its luminance (BT.601, paper Sec. III-D).

8-bit files are returned as uint8; 16-bit files as float32 in [0, 1] (value / 65535), so their
extra precision survives; colour is converted from OpenCV's BGR(A) to RGB. Luminance is then
:func:`spikingsim.simulation.luminance.to_luminance`, the same BT.601 path the engine uses.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from spikingsim.simulation.luminance import to_luminance


def read_image(path: str | os.PathLike, size: tuple[int, int] | None = None, *, name: str = "IMAGE") -> torch.Tensor:
    """Read an image file as RGB or gray ``[C, H, W]``: uint8 (8-bit files) or float32 in [0, 1] (16-bit).

    Args:
        size: optional (H, W) to resize to (area interpolation).
        name: what error messages call the file (the CLI's argument name).
    Raises:
        FileNotFoundError: no such file. ValueError: not a readable image or an unsupported pixel type.
    """
    import cv2
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{name}: no such file: {str(path)}")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{name}: cannot read {str(path)!r} as an image")
    if img.dtype == np.uint16:
        img = img.astype(np.float32) / 65535.0
    elif img.dtype != np.uint8:
        raise ValueError(f"{name}: unsupported pixel type {img.dtype} in {str(path)!r} (expected 8 or 16 bit)")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        else:
            raise ValueError(f"{name}: {str(path)!r} has {img.shape[2]} channels (expected 1, 3 or 4)")
    if size is not None:
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    t = torch.from_numpy(np.ascontiguousarray(img))
    return t.permute(2, 0, 1) if t.ndim == 3 else t.unsqueeze(0)


def read_luminance(path: str | os.PathLike, size: tuple[int, int] | None = None, *, name: str = "IMAGE") -> torch.Tensor:
    """The BT.601 luminance G in [0, 1] of an image file, float32 ``[H, W]``."""
    return to_luminance(read_image(path, size, name=name), name=name)


__all__ = ["read_image", "read_luminance"]
