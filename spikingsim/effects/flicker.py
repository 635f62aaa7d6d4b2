"""Illumination flicker (mains lighting, monitor backlight PWM), at the ``scene`` stage."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from spikingsim.effects.base import SceneEffect


@dataclass(frozen=True)
class Flicker(SceneEffect):
    """Scene illumination is modulated as ``1 + depth * sin(2 pi f t + phase)``.

    Formula: G(t) = G * (1 + depth * sin(2 pi * frequency_hz * t + phase)), t the frame centre,
    seconds. Mains lighting flickers at twice the mains frequency (100 or 120 Hz); a monitor
    backlight at its PWM frequency. Seen as a line in the spectrum of the frame-wise spike count.

    Args:
        frequency_hz: modulation frequency, Hz (> 0).
        depth: modulation depth, in [0, 1].
        phase: phase at t = 0, radians.
    """

    name = "flicker"

    frequency_hz: float = 100.0
    depth: float = 0.1
    phase: float = 0.0

    def __post_init__(self) -> None:
        self._check("flicker.frequency_hz", self.frequency_hz, 0.0, lo_open=True)
        self._check("flicker.depth", self.depth, 0.0, 1.0)
        self._check("flicker.phase", self.phase)

    @property
    def temporal(self) -> bool:
        return True

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        return factor * (1.0 + self.depth * torch.sin(2.0 * math.pi * self.frequency_hz * times_s + self.phase))
