"""A monitor showing the input image (black level, luminance range, display gamma), ``scene`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import SceneEffect


@dataclass(frozen=True)
class Display(SceneEffect):
    """The scene is a display: pixel value v in [0, 1] emits ``black + (white - black) * v ** gamma``.

    Formula: G <- black + (white - black) * G ** gamma (relative to the display's peak white).
    Use it to emulate recording a dataset shown on a monitor (the paper's spike-MNIST): an LCD's
    black is not dark (contrast ~1000:1 nominal, far less at an angle), and its transfer curve is
    ~ v^2.2. Backlight PWM is a separate ``flicker`` effect (it scales the emitted light linearly,
    so unlike ``nonlinearity`` this effect does not bend the flicker factor).

    Args:
        black: black level, fraction of peak white, in [0, 1).
        white: peak white relative to full scale, in (0, 1].
        gamma: display transfer exponent, in [0.2, 5].
    """

    name = "display"
    order = -1  # the image is shown before optics see it

    black: float = 0.02
    white: float = 1.0
    gamma: float = 2.2

    def __post_init__(self) -> None:
        self._check("display.black", self.black, 0.0, 1.0)
        self._check("display.white", self.white, 0.0, 1.0, lo_open=True)
        self._check("display.gamma", self.gamma, 0.2, 5.0)
        if not self.black < self.white:
            raise ValueError(f"display.black: must be below display.white ({self.white}), got {self.black}")

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return self.black + (self.white - self.black) * lum.clamp(0.0, 1.0) ** self.gamma
