"""Hot pixels: a few pixels with a large extra dark drive, at the ``pixel`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import FixedPattern, PixelEffect


@dataclass(frozen=True)
class HotPixels(PixelEffect):
    """A fixed random ``fraction`` of pixels gets ``extra_rate`` spikes/frame of dark drive.

    Formula: offset_p <- offset_p + extra_rate * [u_p < fraction], u_p ~ U(0, 1) fixed per pixel.

    Args:
        fraction: fraction of hot pixels, in [0, 1].
        extra_rate: their extra drive, spikes per frame, in [0, 1].
    """

    name = "hot_pixels"

    fraction: float = 0.001
    extra_rate: float = 0.2

    def __post_init__(self) -> None:
        self._check("hot_pixels.fraction", self.fraction, 0.0, 1.0)
        self._check("hot_pixels.extra_rate", self.extra_rate, 0.0, 1.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        hot = (pattern.uniform("hot_pixels") < self.fraction).to(offset.dtype).to(offset.device)
        return scale, offset + self.extra_rate * hot
