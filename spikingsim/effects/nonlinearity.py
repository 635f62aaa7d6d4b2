"""Response nonlinearity of the light -> photocurrent path, at the ``scene`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import SceneEffect


@dataclass(frozen=True)
class Nonlinearity(SceneEffect):
    """A power-law response: G <- G ** gamma (gamma = 1 is Eq. 6's linear relation).

    Formula: f_s ~ G^gamma below saturation. Applied to the per-frame illumination factor too,
    since (m G)^gamma = m^gamma G^gamma. Use it when the input is gamma-encoded (sRGB, a monitor
    with gamma ~ 2.2) or the pixel response bends, as the rate-vs-luminance curve shows.

    Args:
        gamma: exponent, in [0.2, 5].
    """

    name = "nonlinearity"

    gamma: float = 1.0

    def __post_init__(self) -> None:
        self._check("nonlinearity.gamma", self.gamma, 0.2, 5.0)

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        return lum.clamp_min(0.0) ** self.gamma

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        return factor.clamp_min(0.0) ** self.gamma
