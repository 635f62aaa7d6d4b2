"""Charge discarded at reset, at the ``reset`` stage."""
from __future__ import annotations

from dataclasses import dataclass

from spikingsim.effects.base import DiagnosisSpec, ResetEffect, param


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
    diagnosis = DiagnosisSpec(main="fraction", statistic="rate_curve", grid=(0.4, 1.0, 1.6), log_scale=False,
                              needs_image="it only bends the rate curve, which the luminance estimate absorbs",
                              not_drawn="changes the rate by < 0.4 % at 125 substeps/frame (half a substep of "
                                        "charge per cycle); the diagnosis reports it as not identifiable")

    fraction: float = param(1.0, 0.0, 1.0)

    def keep(self, keep: float) -> float:
        return keep * (1.0 - self.fraction)

    @classmethod
    def identifiable(cls, camera) -> str:
        if camera.keep == 0.0:
            return "the model already resets to zero: no charge left to lose"
        # at most one spike per frame means a <= 1/K of charge per substep; losing the excess
        # (< a) at each reset changes the rate by at most a/2 relative
        worst = 0.5 / camera.sensor.substeps
        if worst < 0.005:
            return (f"invisible at {camera.sensor.substeps} substeps/frame: a reset loss changes the "
                    f"rate by at most {100 * worst:.2f} % (half a substep's charge per cycle)")
        return ""

    @classmethod
    def first_guess(cls, fit) -> dict:
        return {"fraction": 0.5}  # no closed form: the grid (linear) does the work
