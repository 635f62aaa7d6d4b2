"""Sensor constants (paper Table I) and the brightness -> spike-rate relation (Eq. 6).

Eq. 6:  f_s = eta * G / (lambda * theta * C_pd)   for I <= I_s,   f_s = 1 / T_r   above,
with theta = V_dd - V_ref (Eq. 1). Algorithm 1 integrates it in substeps of
delta_t = 2 / CLK: each substep adds ``eta / (lambda * C_pd) * G * delta_t`` volts, and a pixel fires
when the potential reaches theta. In threshold units (the engine's unit: 1 = one spike's charge) a
substep adds ``a = eta * G * delta_t / (lambda * C_pd * theta)``, and a readout frame of
``substeps`` substeps adds ``u = substeps * a`` -- the expected spikes per frame ("drive").

Paper reading: T_r / delta_t = 25 us / 0.2 us = 125 substeps, so G = 1 gives u = 0.496.
The released script loops 250 substeps per frame at the same delta_t, i.e. twice the charge
(G = 1 -> u = 0.993). Both are presets (spikingsim/presets/).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

ELEMENTARY_CHARGE_C = 1.602176634e-19


@dataclass(frozen=True)
class Sensor:
    """Physical constants of the spiking sensor (defaults: paper Table I, eta/lambda from Sec. III-B).

    Attributes:
        eta: photocurrent per lux, A/lx (Sec. III-B: 1.09e-13).
        lambda_: image-formation constant G = lambda * I, 1/lx (released script: 1.83e-4).
        capacitance_f: photodiode capacitance C_pd, farads (15 fF).
        vdd_v, vref_v: supply and reference voltage, volts; theta = vdd - vref (Eq. 1).
        clock_hz: operating clock CLK, Hz (10 MHz); substep delta_t = 2 / CLK.
        frame_period_s: readout period T_r, seconds (25 us).
        substeps: integration substeps per readout frame (paper 125; released script 250).
        height, width: native resolution (400 x 250 Vidar); the engine accepts any size.
    """

    eta: float = 1.09e-13
    lambda_: float = 1.83e-4
    capacitance_f: float = 15e-15
    vdd_v: float = 3.0
    vref_v: float = 1.0
    clock_hz: float = 10e6
    frame_period_s: float = 25e-6
    substeps: int = 125
    height: int = 250
    width: int = 400

    def __post_init__(self) -> None:
        for k in ("eta", "lambda_", "capacitance_f", "clock_hz", "frame_period_s"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and v > 0 and v == v and v != float("inf")):
                raise ValueError(f"sensor.{k}: expected a positive finite number, got {v!r}")
        if not self.vdd_v > self.vref_v:
            raise ValueError(f"sensor: vdd_v ({self.vdd_v}) must exceed vref_v ({self.vref_v}) (theta > 0)")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"sensor.substeps: expected an int >= 1, got {self.substeps!r}")

    @property
    def threshold_v(self) -> float:
        """theta = V_dd - V_ref, volts (Eq. 1)."""
        return self.vdd_v - self.vref_v

    @property
    def substep_s(self) -> float:
        """delta_t = 2 / CLK, seconds (Sec. III-C)."""
        return 2.0 / self.clock_hz

    @property
    def rate_per_lum(self) -> float:
        """Drive u per unit G: spikes per readout frame at G = 1 before saturation (Eq. 6 x T_r,
        with the preset's substep count)."""
        return self.eta * self.substep_s * self.substeps / (self.lambda_ * self.capacitance_f * self.threshold_v)

    @property
    def electrons_per_spike(self) -> float:
        """theta * C_pd / q_e: photo-electrons that discharge the photodiode once (~1.87e5)."""
        return self.threshold_v * self.capacitance_f / ELEMENTARY_CHARGE_C

    def to_dict(self) -> dict:
        return asdict(self)
