"""Effect protocol: small physical pieces with named parameters, each hooked at one stage.

The data path (docs/design.md) and the hook each stage offers:

* ``scene``   -- luminance G [..., H, W] in, luminance out (``scene``); and a per-frame factor on
  the illumination (``modulate``, e.g. flicker). Blur is linear and flicker is a global factor, so
  they commute; a pointwise response curve g(mG) = g(m) g(G) for power laws is applied to both.
* ``pixel``   -- per-pixel drive: ``scale`` (spikes/frame per unit of light) and ``offset``
  (light-independent spikes/frame, e.g. dark current); fixed-pattern maps come from
  :class:`FixedPattern` (the sensor's own seed, the same for every sample).
* ``cycle``   -- the charge one integration cycle needs, in units of the nominal threshold
  (1 = theta): threshold noise scales it, shot noise turns it into a Poisson photon budget.
* ``reset``   -- how much of the charge beyond threshold survives a reset (0 = reset to zero,
  Algorithm 1 line 7; 1 = subtract theta, the ideal IF).
* ``readout`` -- spikes added after integrate-and-fire, ORed in (the paper's inherent noise N2).

Adding an effect means one file here and one line in ``effects/__init__.py``; the engine loops
over these hooks and never names an effect.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import torch

from spikingsim.simulation import rng

STAGES = ("scene", "pixel", "cycle", "reset", "readout")


@dataclass(frozen=True)
class Effect:
    """Base of all effects. Subclasses are frozen dataclasses whose fields are physical parameters."""

    name: ClassVar[str] = ""
    stage: ClassVar[str] = ""
    order: ClassVar[int] = 0  # order within a stage (lower first)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **asdict(self)}

    @classmethod
    def param_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @staticmethod
    def _check(name: str, value: float, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False) -> None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value == value \
            and abs(value) != float("inf")
        if ok and lo is not None:
            ok = value > lo if lo_open else value >= lo
        if ok and hi is not None:
            ok = value <= hi
        if not ok:
            rng_txt = f"{'(' if lo_open else '['}{lo}, {hi if hi is not None else 'inf'}]"
            raise ValueError(f"{name}: expected a finite number in {rng_txt}, got {value!r}")


class SceneEffect(Effect):
    stage: ClassVar[str] = "scene"

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        """Luminance [..., H, W] -> luminance [..., H, W] (time-invariant part)."""
        return lum

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        """Per-frame illumination factor [T] (float64) at frame-centre times ``times_s`` [T]."""
        return factor

    @property
    def temporal(self) -> bool:
        return False


class PixelEffect(Effect):
    stage: ClassVar[str] = "pixel"

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: "FixedPattern"
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Drive maps [..., H, W] in spikes/frame -> modified maps."""
        return scale, offset


class CycleEffect(Effect):
    stage: ClassVar[str] = "cycle"

    def cycle(self, level: torch.Tensor, draw: "CycleDraw") -> torch.Tensor:
        """Charge budget of the cycles being drawn, float64 [n], in units of theta."""
        return level


class ResetEffect(Effect):
    stage: ClassVar[str] = "reset"

    def keep(self, keep: float) -> float:
        """Fraction of the over-threshold charge kept after a reset."""
        return keep


class ReadoutEffect(Effect):
    stage: ClassVar[str] = "readout"

    def init_state(self, draw: "PixelStreams", n0: int) -> dict[str, torch.Tensor]:
        return {}

    def apply(self, out: torch.Tensor, n0: int, state: dict[str, torch.Tensor],
              draw: "PixelStreams") -> None:
        """OR spikes into ``out`` (bool [B, T, P], frames n0 .. n0+T-1) in place; update state."""


class FixedPattern:
    """Per-pixel fixed-pattern maps of one sensor, drawn from its ``sensor_seed``.

    The same camera gives the same maps for every sample and every call (they are properties of
    the chip, not noise of a recording). Map ``tag`` at pixel (h, w) is a pure function of
    ``(sensor_seed, tag, h * width + w)``, for any device.
    """

    def __init__(self, sensor_seed: int, height: int, width: int, device: torch.device | str | None = None):
        self.height, self.width = height, width
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        key = rng.derive_key(sensor_seed, 0)
        self._base = rng.pixel_bases(key.view(1), height * width, self.device).view(height, width)

    def uniform(self, tag: str) -> torch.Tensor:
        """float32 [H, W] uniforms in (0, 1)."""
        return rng.uniform(self._base, rng.stream_id("pattern/" + tag), 0)

    def normal(self, tag: str) -> torch.Tensor:
        """float32 [H, W] standard normals."""
        return rng.normal(self._base, rng.stream_id("pattern/" + tag), 0)

    def column_normal(self, tag: str) -> torch.Tensor:
        """float32 [W] standard normals, one per column (drawn at row 0's pixels)."""
        return rng.normal(self._base[0], rng.stream_id("pattern/col/" + tag), 0)


class PixelStreams:
    """Counter-based random streams of one batch of samples: int64 bases [B, P] (P = H * W)."""

    def __init__(self, bases: torch.Tensor):
        self.bases = bases

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.bases.shape)  # type: ignore[return-value]


@dataclass
class CycleDraw:
    """Random draws for a set of integration cycles (flat pixel positions ``idx`` of a batch).

    ``counter`` is the per-pixel cycle number, so cycle k of pixel p draws the same numbers whatever
    else happens in the batch. ``sub`` distinguishes several draws of one effect within a cycle.
    """

    base: torch.Tensor      # int64 [n]
    counter: torch.Tensor   # int64 [n]
    salt: int               # stream id of the effect being served

    def uniform(self, sub: int = 0) -> torch.Tensor:
        return rng.uniform(self.base, self.salt ^ 1, self.counter * 16 + sub, torch.float64)

    def normal(self, sub: int = 0) -> torch.Tensor:
        return rng.normal(self.base, self.salt ^ 2, self.counter * 16 + sub, torch.float64)

    def gamma(self, shape: torch.Tensor, sub: int = 0) -> torch.Tensor:
        return rng.gamma(self.base, self.salt ^ 3, self.counter * 16 + sub, shape)
