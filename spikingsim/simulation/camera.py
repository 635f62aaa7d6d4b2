"""A camera = a base model + sensor constants + a list of effects. Presets are YAML data.

Presets ship inside the package (``spikingsim/presets/*.yaml``, :mod:`spikingsim.presets`): the
models of the paper, the released-code reading and the calibrated / emulated cameras. A user's own
camera is a YAML file of the same schema, passed by path. A preset names its ``base``:

* ``integrate-and-fire`` -- Eq. 1 / Algorithm 1: charge integrates per substep, a spike when it
  reaches theta, then the reset rule; at most one spike per readout frame.
* ``bernoulli`` -- PSS (Lee et al.): an independent Bernoulli draw per pixel-frame with
  probability equal to the Eq. 6 drive. A rate code, not a sensor model; named as such.

YAML schema (all keys optional except ``base``)::

    name: spikingsim
    base: integrate-and-fire
    reading: "..."                 # which reading of the paper this preset takes (free text)
    sensor: {substeps: 125, ...}   # spikingsim.simulation.sensor.Sensor fields
    reset: zero | subtract         # Algorithm 1 line 7 (zero) or ideal IF (subtract)
    init: uniform-potential | random-first-frame | zero
    exposure_gain: 1.0             # global response calibration (not an effect)
    sensor_seed: 0                 # seed of the fixed-pattern maps (the chip, not the recording)
    effects:
      - {name: shot_noise, photons_per_spike: 187245}
      - {name: dark_spikes, mu: 140, sigma: 50}
      - {name: measured_fpn, file: maps.npz}   # a file parameter: relative to this YAML's folder
"""
from __future__ import annotations

import copy
import functools
import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
import yaml

from spikingsim import presets
from spikingsim.effects import STAGES, Effect, build_effect
from spikingsim.simulation.sensor import Sensor

BASES = ("integrate-and-fire", "bernoulli")
RESETS = {"zero": 0.0, "subtract": 1.0}
INITS = ("uniform-potential", "random-first-frame", "zero")
ALIASES = {"paper": "spikingsim", "released": "released-code", "ideal": "ifm"}


def preset_names() -> list[str]:
    """Names of the presets shipped with the package (see :mod:`spikingsim.presets`)."""
    return presets.names()


@dataclass(frozen=True)
class Camera:
    """A simulator definition. Build with :func:`load_camera`; pass to ``spikingsim.simulate``."""

    name: str
    base: str = "integrate-and-fire"
    sensor: Sensor = field(default_factory=Sensor)
    reset: str = "zero"
    init: str = "uniform-potential"
    exposure_gain: float = 1.0
    sensor_seed: int = 0
    effects: tuple[Effect, ...] = ()
    reading: str = ""

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ValueError(f"base: unknown base model {self.base!r}; expected one of {BASES}")
        if self.reset not in RESETS:
            raise ValueError(f"reset: expected one of {tuple(RESETS)}, got {self.reset!r}")
        if self.init not in INITS:
            raise ValueError(f"init: expected one of {INITS}, got {self.init!r}")
        g = self.exposure_gain
        if not (isinstance(g, (int, float)) and g >= 0 and g == g and g != float("inf")):
            raise ValueError(f"exposure_gain: expected a finite number >= 0, got {g!r}")
        if not (isinstance(self.sensor_seed, int) and self.sensor_seed >= 0):
            raise ValueError(f"sensor_seed: expected an int >= 0, got {self.sensor_seed!r}")
        names = [e.name for e in self.effects]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"effects: each effect may appear once, got duplicates {sorted(dup)}")
        if self.base == "bernoulli":
            bad = [e.name for e in self.effects if e.stage in ("cycle", "reset")]
            if bad:
                raise ValueError(f"effects: {bad} need an integrate-and-fire base, not bernoulli")
        # effects that convert measured quantities through the rest of the camera (Effect.in_camera)
        bound = tuple(e.in_camera(self) for e in self.effects)
        if any(b is not e for b, e in zip(bound, self.effects)):
            object.__setattr__(self, "effects", bound)

    # -- structure -------------------------------------------------------------------------
    @property
    def frame_period_s(self) -> float:
        return self.sensor.frame_period_s

    def stage(self, stage: str) -> list[Effect]:
        """Effects hooked at ``stage``, in application order."""
        assert stage in STAGES
        return sorted((e for e in self.effects if e.stage == stage), key=lambda e: e.order)

    @property
    def keep(self) -> float:
        """Fraction of over-threshold charge kept at a reset (0 for reset-to-zero)."""
        k = RESETS[self.reset]
        for e in self.stage("reset"):
            k = e.keep(k)
        return k

    def effect(self, name: str) -> Effect | None:
        return next((e for e in self.effects if e.name == name), None)

    def with_effects(self, effects: list[Effect] | tuple[Effect, ...], name: str | None = None) -> "Camera":
        return replace(self, effects=tuple(effects), name=name or self.name)

    def replace(self, **kw: Any) -> "Camera":
        return replace(self, **kw)

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "base": self.base, "reading": self.reading,
            "sensor": self.sensor.to_dict(), "reset": self.reset, "init": self.init,
            "exposure_gain": self.exposure_gain, "sensor_seed": self.sensor_seed,
            "effects": [e.to_dict() for e in self.effects],
        }

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    # -- the rate curve --------------------------------------------------------------------
    @property
    def drive_gain(self) -> float:
        """Eq. 6's drive at G = 1 before pixel effects (no saturation), spikes/frame: ``drive(lum)``
        is ``lum * drive_gain``."""
        return self.exposure_gain * self.sensor.rate_per_lum

    def drive(self, lum: torch.Tensor, exposure_gain: float | None = None) -> torch.Tensor:
        """Eq. 6 drive, spikes per frame, of luminance ``lum`` before pixel effects (no saturation);
        ``exposure_gain``: another gain than the camera's (a calibration's trial values)."""
        gain = self.exposure_gain if exposure_gain is None else exposure_gain
        return lum * (gain * self.sensor.rate_per_lum)

    def expected_rate(self, lum: torch.Tensor | float) -> torch.Tensor:
        """Closed-form expected spikes per readout frame at a constant luminance ``lum`` (float64,
        same shape), averaged over the sensor's pixels and over time.

        The effects' mean hooks, along the stage chain: each scene effect's ``mean_luminance``
        (pointwise curves apply; blur and flicker keep the mean), the Eq. 6 drive, each pixel
        effect's ``mean_drive`` (a mixture of pixel populations: additive drives add, hot pixels
        split off a sub-population; gain patterns keep the mean), the base model's rate at each
        drive u (clipped to [0, 1]), averaged over the mixture, then each readout effect's
        ``mean_rate`` (dark spikes ORed in: ``1 - (1 - r)(1 - 1/mu)``). Cycle effects are
        mean-preserving to first order. Base rates:

        * integrate-and-fire: a cycle takes ``ceil(K / u)`` substeps when reset to zero (K =
          substeps per frame), so the rate is ``K / ceil(K / u)``; ``u`` when the reset subtracts
          theta; in between, for a kept fraction ``keep`` of the excess charge (reset effects),
          ``keep u + (1 - keep) K / ceil(K / u)``. At most one spike per frame (Eq. 6).
        * bernoulli: ``u``.

        Use :func:`spikingsim.simulation.rate_curve.measure_rate_curve` for any camera by simulation.
        """
        return self.rate_of_drive(self.drive(self.mean_luminance(lum)))

    def mean_luminance(self, lum: torch.Tensor | float) -> torch.Tensor:
        """The scene stage of :meth:`expected_rate`: each scene effect's ``mean_luminance`` of
        ``lum`` (float64); it does not depend on the exposure gain."""
        g = torch.as_tensor(lum, dtype=torch.float64)
        for e in self.stage("scene"):
            g = e.mean_luminance(g)
        return g

    def rate_of_drive(self, drive: torch.Tensor | float) -> torch.Tensor:
        """Closed-form expected spikes per readout frame of pixels whose drive entering the pixel
        stage is ``drive`` (spikes/frame, float64, any shape): the part of :meth:`expected_rate`
        after Eq. 6 (pixel effects' mixture, the base model's rate, readout effects). At zero light
        it is the rate of an extra dark drive (``measured_fpn`` inverts it)."""
        parts = [(1.0, torch.as_tensor(drive, dtype=torch.float64))]
        for e in self.stage("pixel"):
            parts = e.mean_drive(parts)
        K = self.sensor.substeps
        keep = self.keep if self.base == "integrate-and-fire" else 1.0

        def rate(u: torch.Tensor) -> torch.Tensor:
            u = u.clamp(0.0, 1.0)
            if keep == 1.0:  # u + 0 * rz (rz finite): the same bits without rz
                return u.add_(0.0)
            # rz = K / ceil(K / u) for u > 0, else 0, with torch's K / x = x.reciprocal() * K, in place
            rz = u.clamp_min(1e-30).reciprocal_().mul_(K).ceil_().reciprocal_().mul_(K)
            rz = torch.where(u > 0, rz, 0.0)
            if keep == 0.0:  # 0 * u + rz = rz
                return rz
            return keep * u + (1.0 - keep) * rz

        r = None
        for w, u in parts:
            r = w * rate(u) if r is None else r + w * rate(u)
        for e in self.stage("readout"):
            r = e.mean_rate(r)
        return r


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def camera_from_dict(d: dict[str, Any], default_name: str = "camera",
                     base_dir: str | os.PathLike | None = None) -> Camera:
    """Build a :class:`Camera` from a parsed preset mapping (see module docstring).

    ``base_dir``: the folder relative file parameters of effects are resolved against (the camera
    YAML's folder; default the working directory).
    """
    if not isinstance(d, dict):
        raise ValueError(f"model: a camera preset must be a mapping, got {type(d).__name__}")
    known = {"name", "base", "reading", "sensor", "reset", "init", "exposure_gain", "sensor_seed",
             "effects", "description"}
    bad = set(d) - known
    if bad:
        raise ValueError(f"model: unknown preset key(s) {sorted(bad)}; known: {sorted(known)}")
    sensor_kw = dict(d.get("sensor") or {})
    sensor_fields = set(Sensor.__dataclass_fields__)
    bad = set(sensor_kw) - sensor_fields
    if bad:
        raise ValueError(f"sensor: unknown field(s) {sorted(bad)}; known: {sorted(sensor_fields)}")
    for k in ("substeps", "height", "width"):
        if k in sensor_kw and isinstance(sensor_kw[k], float) and sensor_kw[k].is_integer():
            sensor_kw[k] = int(sensor_kw[k])
    effects = d.get("effects") or []
    if not isinstance(effects, list):
        raise ValueError(f"effects: expected a list, got {effects!r}")
    return Camera(
        name=str(d.get("name", default_name)),
        base=d.get("base", "integrate-and-fire"),
        sensor=Sensor(**sensor_kw),
        reset=d.get("reset", "zero"),
        init=d.get("init", "uniform-potential"),
        exposure_gain=float(d.get("exposure_gain", 1.0)),
        sensor_seed=int(d.get("sensor_seed", 0)),
        effects=tuple(build_effect(e, base_dir) for e in effects),
        reading=str(d.get("reading", d.get("description", ""))).strip(),
    )


@functools.lru_cache(maxsize=64)
def _parse_yaml(text: str) -> Any:
    """Parsed camera YAML, cached by its text: parsing took ~5 ms of every ``simulate(..., "spikingsim")``
    call. Callers get a deep copy, so the cached mapping is never mutated."""
    return yaml.safe_load(text)


@functools.lru_cache(maxsize=64)
def _preset_camera(text: str, name: str) -> Camera:
    """The Camera of a shipped preset, built once per preset text (a Camera and its effects are
    frozen, so sharing it is safe): building it took ~45 us of every ``simulate`` call."""
    return camera_from_dict(copy.deepcopy(_parse_yaml(text)), default_name=name)


def load_camera(model: Any = "spikingsim", config: dict[str, Any] | None = None) -> Camera:
    """Resolve a model name, YAML path, mapping or Camera into a :class:`Camera`.

    Args:
        model: ``"spikingsim"`` (alias ``"paper"``), ``"released-code"``, ``"ifm"``, ``"pss"``, any
            preset name (:func:`preset_names`), a path to a ``.yaml`` camera, a mapping, or a Camera.
        config: optional overrides merged into the preset mapping, e.g.
            ``{"sensor": {"substeps": 250}, "exposure_gain": 1.5}``.
    Raises:
        ValueError: unknown model name (listing the presets), unreadable or invalid YAML.
    """
    if isinstance(model, Camera):
        if not config:
            return model
        return camera_from_dict(_merge(model.to_dict(), config))
    if isinstance(model, dict):
        d, name = model, "camera"
    elif isinstance(model, (str, os.PathLike)):
        s = str(model)
        s = ALIASES.get(s, s)
        if s.endswith((".yaml", ".yml")) or os.sep in s:
            path = Path(s)
            if not path.is_file():
                raise ValueError(f"model: camera file {s!r} does not exist")
            from spikingsim.formats.yamlfile import read_yaml, with_location
            d = read_yaml(path, "model")
            name = path.stem
            if not config:  # errors in the file say file, line and key
                return with_location(path, "model", lambda: _from_mapping(d, None, name, path.parent))
            return _from_mapping(d, config, name, path.parent)
        else:
            text = presets.read(s)
            if text is None:
                raise ValueError(f"model: unknown model {str(model)!r}; presets: {', '.join(preset_names())} "
                                 "(or a path to a .yaml camera)")
            if not config:
                return _preset_camera(text, s)
            d, name = copy.deepcopy(_parse_yaml(text)), s
    else:
        raise ValueError(f"model: expected a name, path, mapping or Camera, got {type(model).__name__}")
    return _from_mapping(d, config, name)


def _from_mapping(d: Any, config: dict[str, Any] | None, name: str, base_dir: Path | None = None) -> Camera:
    if config:
        if not isinstance(config, dict):
            raise ValueError(f"config: expected a mapping of overrides, got {type(config).__name__}")
        d = _merge(d or {}, config)
    return camera_from_dict(d or {}, default_name=name, base_dir=base_dir)
