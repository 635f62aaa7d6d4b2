"""Input images to luminance G in [0, 1] (paper Sec. III-D: RGB -> YUV, the Y channel is used).

Y is ITU-R BT.601 luma, ``Y = 0.299 R + 0.587 G + 0.114 B``, applied to the stored (gamma-encoded)
values as the paper and its released script do; G = Y / 255 for uint8 input.

Layout rule: torch tensors are channel-first (``[..., C, H, W]``, the torch convention). numpy
arrays follow the numpy / PIL / OpenCV convention instead: a 3-D or 4-D array whose last
dimension is 1, 3 or 4 is channel-last (``[H, W, C]`` / ``[B, H, W, C]``; a 4th channel is alpha
and dropped; colour is taken as RGB, so reverse OpenCV's BGR first); any other numpy array is
read channel-first like a tensor. So ``np.zeros((3, 64, 64))`` is one RGB image and
``np.zeros((64, 64, 3))`` is the same image channel-last; a channel-first numpy image whose width
happens to be 1, 3 or 4 must be passed as a tensor.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

BT601 = (0.299, 0.587, 0.114)


def as_tensor(images: Any, name: str = "images") -> torch.Tensor:
    """Turn a torch tensor, numpy array or PIL image into a tensor (no copy where possible).

    PIL images become ``[C, H, W]`` (RGB) or ``[H, W]`` (grayscale) uint8 tensors; numpy arrays
    in channel-last layout (module docstring) become channel-first, alpha dropped.

    Raises:
        ValueError: if ``images`` is none of those types.
    """
    if isinstance(images, torch.Tensor):
        return images
    if isinstance(images, np.ndarray):
        if images.dtype == np.bool_ or images.dtype.kind not in "uif":
            raise ValueError(f"{name}: expected a numeric array, got dtype {images.dtype}")
        a = images
        if a.ndim in (3, 4) and a.shape[-1] in (1, 3, 4):  # channel-last numpy (module docstring)
            a = np.moveaxis(a[..., :3], -1, -3)
        return torch.from_numpy(np.ascontiguousarray(a))
    try:  # PIL is optional at import time; torchvision depends on it
        from PIL import Image
    except ImportError:  # pragma: no cover
        Image = None
    if Image is not None and isinstance(images, Image.Image):
        img = images.convert("L") if images.mode not in ("L", "RGB") else images
        arr = torch.from_numpy(np.array(img, dtype=np.uint8, copy=True))
        return arr.permute(2, 0, 1) if arr.ndim == 3 else arr
    raise ValueError(f"{name}: expected a torch.Tensor, numpy.ndarray or PIL.Image, got {type(images).__name__}")


def to_luminance(images: Any, name: str = "images") -> torch.Tensor:
    """Validate images and convert them to luminance.

    Args:
        images: tensor / ndarray / PIL image of shape ``[H, W]``, ``[C, H, W]`` or ``[B, C, H, W]``
            with C = 1 or 3 (RGB); numpy also ``[H, W, C]`` / ``[B, H, W, C]`` with C = 1, 3 or 4
            (the layout rule in the module docstring); float values in [0, 1] or uint8 values in
            [0, 255].
        name: argument name used in error messages.
    Returns:
        float32 tensor ``[H, W]`` (for ``[H, W]`` and ``[C, H, W]`` input) or ``[B, H, W]``,
        on the input's device.
    Raises:
        ValueError: bad type, shape, dtype, NaN/inf, negative or out-of-range values (naming ``name``).

    Example:
        >>> to_luminance(torch.ones(3, 4, 5)).shape
        torch.Size([4, 5])
    """
    x = as_tensor(images, name)
    if x.dtype == torch.bool or x.is_complex():
        raise ValueError(f"{name}: expected uint8 or floating point values, got dtype {x.dtype}")
    if x.ndim == 2:
        x = x.unsqueeze(0)
        batched = False
    elif x.ndim == 3:
        batched = False
    elif x.ndim == 4:
        batched = True
    else:
        raise ValueError(f"{name}: expected shape [H, W], [C, H, W] or [B, C, H, W], got {tuple(x.shape)}")
    c = x.shape[-3]
    if c not in (1, 3):
        raise ValueError(f"{name}: expected 1 or 3 channels in dim -3 (layout [..., C, H, W]), "
                         f"got shape {tuple(x.shape)}")
    if x.shape[-1] < 1 or x.shape[-2] < 1:
        raise ValueError(f"{name}: empty image, shape {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        g = x.to(torch.float32) / 255.0
    elif x.is_floating_point():
        g = x.to(torch.float32)
        # one pass: min and max propagate NaN and reach +-inf, so they show non-finite values too
        lo, hi = (float(v) for v in torch.aminmax(g)) if g.numel() else (0.0, 0.0)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{name}: contains NaN or inf")
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"{name}: float images must lie in [0, 1], got range [{lo:.4g}, {hi:.4g}] "
                             "(pass uint8 for 0..255 data)")
    else:  # integer types other than uint8 are ambiguous (12-bit? 16-bit?)
        raise ValueError(f"{name}: integer images must be uint8 (0..255), got dtype {x.dtype}; "
                         "convert to float in [0, 1] first")
    if c == 3:
        w = torch.tensor(BT601, dtype=torch.float32, device=g.device).view(3, 1, 1)
        g = (g * w).sum(dim=-3).clamp_(0.0, 1.0)
    else:
        g = g.squeeze(-3)
    return g if batched else g.reshape(g.shape[-2:])
