"""Photo-response non-uniformity (PRNU), at the ``pixel`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import FixedPattern, PixelEffect


@dataclass(frozen=True)
class GainFPN(PixelEffect):
    """Each pixel's photo-response gain is ``1 + sigma * z_p``, z_p ~ N(0, 1) fixed per pixel.

    Formula: scale_p <- scale_p * max(1 + sigma * z_p, 0). The map is a property of the sensor
    (``sensor_seed``), identical for every sample.

    Args:
        sigma: relative standard deviation of the pixel gain, dimensionless, in [0, 1].
    """

    name = "gain_fpn"

    sigma: float = 0.02

    def __post_init__(self) -> None:
        self._check("gain_fpn.sigma", self.sigma, 0.0, 1.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        g = (1.0 + self.sigma * pattern.normal("gain_fpn")).clamp_min(0.0)
        return scale * g.to(scale.device), offset
