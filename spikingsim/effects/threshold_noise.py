"""Temporal noise of the comparator threshold / reset level, at the ``cycle`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import CycleDraw, CycleEffect


@dataclass(frozen=True)
class ThresholdNoise(CycleEffect):
    """Each integration cycle needs ``theta * (1 + sigma * z)`` of charge, z ~ N(0, 1) per cycle.

    Formula: budget = level * max(1 + sigma * z, 0.05). With a constant drive the ISI in frames is
    ~ budget / u, so ISI CV ~ sigma (the knob that reproduces the real camera's ISI jitter,
    CV ~ 0.07, without the paper's short dark-spike ISIs). Truncation at 5 % of theta keeps the
    budget positive; it is never reached for sigma < 0.25 (z < -3.8).

    Args:
        sigma: relative standard deviation of the threshold, dimensionless, in [0, 0.5].
    """

    name = "threshold_noise"
    order = 0

    sigma: float = 0.05

    def __post_init__(self) -> None:
        self._check("threshold_noise.sigma", self.sigma, 0.0, 0.5)

    def cycle(self, level: torch.Tensor, draw: CycleDraw) -> torch.Tensor:
        return level * (1.0 + self.sigma * draw.normal()).clamp_min(0.05)
