"""Charge discarded at reset, at the ``reset`` stage."""
from __future__ import annotations

from dataclasses import dataclass

from spikingsim.effects.base import ResetEffect


@dataclass(frozen=True)
class ResetLoss(ResetEffect):
    """A fraction of the over-threshold charge is lost when the pixel resets.

    Formula: after a crossing at substep m with potential V_m >= theta, the next cycle starts from
    ``keep * (V_m - theta)`` with ``keep <- keep * (1 - fraction)``. fraction = 1 is Algorithm 1's
    reset to zero (line 7); fraction = 0 is the ideal IF's subtractive reset. The loss lowers the
    rate by up to one substep per cycle: visible only at high drive (few substeps per cycle).

    Args:
        fraction: lost fraction of the excess charge, in [0, 1].
    """

    name = "reset_loss"

    fraction: float = 1.0

    def __post_init__(self) -> None:
        self._check("reset_loss.fraction", self.fraction, 0.0, 1.0)

    def keep(self, keep: float) -> float:
        return keep * (1.0 - self.fraction)
