"""Hot pixels: a few pixels with a large extra dark drive, at the ``pixel`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import FixedPattern, PixelEffect


@dataclass(frozen=True)
class HotPixels(PixelEffect):
    """A fixed random ``fraction`` of pixels gets on average ``extra_rate`` spikes/frame of dark drive.

    Formula: offset_p <- offset_p + extra_rate * exp(spread * z_p - spread^2 / 2) * [u_p < fraction],
    u_p ~ U(0, 1) and z_p ~ N(0, 1) fixed per pixel: a log-normal population of hot-pixel dark
    currents with mean ``extra_rate`` (real hot pixels are not one rate: their leakage spreads
    over a decade); ``spread`` = 0 gives every hot pixel exactly ``extra_rate``.

    Args:
        fraction: fraction of hot pixels, in [0, 1].
        extra_rate: their mean extra drive, spikes per frame, in [0, 1].
        spread: log-normal sigma of the extra drive across hot pixels, in [0, 2] (default 0).
    """

    name = "hot_pixels"

    fraction: float = 0.001
    extra_rate: float = 0.2
    spread: float = 0.0

    def __post_init__(self) -> None:
        self._check("hot_pixels.fraction", self.fraction, 0.0, 1.0)
        self._check("hot_pixels.extra_rate", self.extra_rate, 0.0, 1.0)
        self._check("hot_pixels.spread", self.spread, 0.0, 2.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        hot = (pattern.uniform("hot_pixels") < self.fraction).to(offset.dtype).to(offset.device)
        extra = self.extra_rate * hot
        if self.spread > 0:
            z = pattern.normal("hot_pixels/spread").to(offset.dtype).to(offset.device)
            extra = extra * torch.exp(self.spread * z - 0.5 * self.spread ** 2)
        return scale, offset + extra
