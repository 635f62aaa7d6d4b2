"""Column fixed-pattern noise from the column readout circuits, at the ``pixel`` stage."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from spikingsim.effects.base import FixedPattern, PixelEffect


@dataclass(frozen=True)
class ColumnFPN(PixelEffect):
    """Every pixel of column x shares a gain ``1 + sigma * z_x`` and an offset ``offset_rate * |z'_x|``.

    Formula: scale_{y,x} <- scale_{y,x} * max(1 + sigma * z_x, 0);
    offset_{y,x} <- offset_{y,x} + offset_rate * |z'_x|, with z_x, z'_x ~ N(0, 1) fixed per column.

    Args:
        sigma: relative standard deviation of the column gain, in [0, 1].
        offset_rate: scale of the column offset, spikes per frame (>= 0; default 0).
    """

    name = "column_fpn"

    sigma: float = 0.02
    offset_rate: float = 0.0

    def __post_init__(self) -> None:
        self._check("column_fpn.sigma", self.sigma, 0.0, 1.0)
        self._check("column_fpn.offset_rate", self.offset_rate, 0.0, 1.0)

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: FixedPattern):
        g = (1.0 + self.sigma * pattern.column_normal("column_fpn/gain")).clamp_min(0.0).to(scale.device)
        scale = scale * g
        if self.offset_rate > 0:
            offset = offset + self.offset_rate * pattern.column_normal("column_fpn/offset").abs().to(scale.device)
        return scale, offset
