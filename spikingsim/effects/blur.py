"""Optical point spread (defocus, lens blur), at the ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from spikingsim.effects.base import SceneEffect


def gaussian_blur(lum: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """Separable Gaussian blur of ``lum`` [..., H, W] with std ``sigma_px`` pixels, reflect borders.

    Kernel radius ceil(3 sigma), normalised to sum 1 (so mean luminance is kept).
    """
    if sigma_px <= 0:
        return lum
    r = max(1, math.ceil(3.0 * sigma_px))
    x = torch.arange(-r, r + 1, dtype=torch.float32, device=lum.device)
    k = torch.exp(-0.5 * (x / sigma_px) ** 2)
    k = (k / k.sum()).to(lum.dtype)
    shape = lum.shape
    h, w = shape[-2:]
    y = lum.reshape(-1, 1, h, w)
    mode = "reflect" if (h > r and w > r) else "replicate"
    y = F.conv2d(F.pad(y, (r, r, 0, 0), mode=mode), k.view(1, 1, 1, -1))
    y = F.conv2d(F.pad(y, (0, 0, r, r), mode=mode), k.view(1, 1, -1, 1))
    return y.reshape(shape)


@dataclass(frozen=True)
class Blur(SceneEffect):
    """Gaussian point spread function of standard deviation ``sigma_px`` pixels.

    Formula: G <- G * PSF, PSF(x, y) = exp(-(x^2 + y^2) / (2 sigma^2)) / (2 pi sigma^2).
    Seen as a loss of high spatial frequencies in the rate image relative to the reference.

    Args:
        sigma_px: PSF standard deviation, pixels, in [0, 20].
    """

    name = "blur"

    sigma_px: float = 0.7

    def __post_init__(self) -> None:
        self._check("blur.sigma_px", self.sigma_px, 0.0, 20.0)

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return gaussian_blur(lum, self.sigma_px)
