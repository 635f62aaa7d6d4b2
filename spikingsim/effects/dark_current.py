"""Dark current: light-independent photocurrent, at the ``pixel`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import FixedPattern, PixelEffect


@dataclass(frozen=True)
class DarkCurrent(PixelEffect):
    """An additive drive of ``rate`` spikes/frame at G = 0, with optional per-pixel spread (DSNU).

    Formula: offset_p <- offset_p + rate * max(1 + spread * z_p, 0), z_p ~ N(0, 1) fixed per pixel.
    Unlike the paper's N2 this charge integrates with the light, so it gives regular dark ISIs
    (~ 1 / rate frames) and shifts the whole rate curve up by ``rate``.

    Args:
        rate: dark drive, spikes per frame (in [0, 1]).
        spread: relative per-pixel standard deviation (DSNU), in [0, 2].
    """

    name = "dark_current"

    rate: float = 0.002
    spread: float = 0.0

    def __post_init__(self) -> None:
        self._check("dark_current.rate", self.rate, 0.0, 1.0)
        self._check("dark_current.spread", self.spread, 0.0, 2.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        d = torch.full(offset.shape[-2:], self.rate, dtype=offset.dtype, device=offset.device)
        if self.spread > 0:
            d = d * (1.0 + self.spread * pattern.normal("dark_current").to(offset.device)).clamp_min(0.0)
        return scale, offset + d
