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

Each effect also carries what the rest of the package needs to know about it, so that adding an
effect means one file here and one line in ``effects/__init__.py`` -- for simulation, diagnosis
and studies alike (the engine, ``Camera.expected_rate``, the diagnosis and the withheld-effect study
loop over the registry and never name an effect):

* its parameters' valid ranges, declared once with :func:`param` (validation, fit search limits);
* its contribution to the closed-form mean rate (``Camera.expected_rate``): ``mean_luminance``
  (scene), ``mean_drive`` (pixel), ``mean_rate`` (readout); cycle effects are mean-preserving to
  first order and the reset stage enters through ``keep``;
* how the diagnosis identifies and fits it: a :class:`DiagnosisSpec` (``diagnosis``) plus the
  class methods ``first_guess``, ``identifiable``, ``tie_params`` and ``draw``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import torch

from spikingsim.simulation import rng

STAGES = ("scene", "pixel", "cycle", "reset", "readout")


@dataclass(frozen=True)
class Bound:
    """Valid range of one effect parameter, and where a fit may search it.

    ``lo`` / ``hi``: limits (None = unbounded), ``lo_open``: ``lo`` itself excluded; ``units``
    for people; ``search``: the fit's search limits where they must be narrower than the valid
    range (an unbounded or open range), else the valid range itself.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    units: str = ""
    search: tuple[float, float] | None = None

    def check(self, name: str, value: Any) -> None:
        """Raise ``ValueError("{name}: expected a finite number in [lo, hi], got x")`` unless valid."""
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value == value \
            and abs(value) != float("inf")
        if ok and self.lo is not None:
            ok = value > self.lo if self.lo_open else value >= self.lo
        if ok and self.hi is not None:
            ok = value <= self.hi
        if not ok:
            raise ValueError(f"{name}: expected a finite number in {self.text()}, got {value!r}")

    def text(self) -> str:
        lo = "-inf" if self.lo is None else self.lo
        hi = "inf" if self.hi is None else self.hi
        return f"{'(' if self.lo_open else '['}{lo}, {hi}]"

    def search_range(self) -> tuple[float, float]:
        """(lo, hi) a fitted value is clipped to: ``search``, else the valid range."""
        if self.search is not None:
            return self.search
        lo = -math.inf if self.lo is None else self.lo
        if self.lo_open:
            lo = math.nextafter(lo, math.inf)
        return lo, (math.inf if self.hi is None else self.hi)


def param(default: float, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
          units: str = "", search: tuple[float, float] | None = None) -> Any:
    """A dataclass field for an effect parameter with its valid range (see :class:`Bound`).

    The range is declared here once: ``Effect.__post_init__`` checks it and the diagnosis clips
    its fits to it.
    """
    return field(default=default, metadata={"bound": Bound(lo, hi, lo_open, units, search)})


UNBOUNDED = Bound()


def path_param() -> Any:
    """A dataclass field for an effect parameter that names a file (a path string).

    ``build_effect`` resolves a relative path against the folder of the camera YAML it was
    written in (or the working directory for a camera built in code) and stores it absolute, so a
    camera loads from anywhere and ``to_dict`` round-trips. Checked on construction: a non-empty
    string. Not a fit parameter (no :class:`Bound`).
    """
    return field(default="", metadata={"path": True})


@dataclass(frozen=True)
class DiagnosisSpec:
    """What the diagnosis and the withheld-effect study need to know about one effect.

    Args:
        main: the parameter a study reports the recovery of (relative error).
        statistic: the statistic(s) of ``spikingsim.diagnosis.statistics`` that identify it.
        refine: the parameter refined on the grid around the first guess (default ``main``).
        grid: factors of the first guess tried on the fit split (parabolic vertex between them).
        log_scale: the vertex in log(parameter) (False: in the parameter).
        needs_image: why the effect is not identifiable without a reference image ("" = it is).
        twin: ``(other effect, statistic)``: an effect that acts on the same statistics to second
            order, and the statistic that tells the two apart (the diagnosis' tie-break).
        special_cases: effects that are special cases of this one (preferred within the noise).
        study_pairs: effects the withheld-effect study also withholds together with this one.
        not_drawn: why the study does not draw this effect ("" = it does, with ``draw``).
        also_report: further parameters whose relative error the study reports.
        joint: the parameters the joint fit (CMA-ES over every plausible effect at once) varies
            (default None: ``refine``); the others keep their first guess. Searched in
            log(parameter) when ``log_scale`` and the first guess is positive, else linearly.
            ``()``: the first guess is itself the fit (a direct estimate the gap cannot improve
            on): it is re-estimated on top of the jointly fitted camera instead.
    """

    main: str
    statistic: str | tuple[str, ...] = ""
    refine: str = ""
    grid: tuple[float, ...] = (0.8, 1.0, 1.25)
    log_scale: bool = True
    needs_image: str = ""
    twin: tuple[str, str] | None = None
    special_cases: tuple[str, ...] = ()
    study_pairs: tuple[str, ...] = ()
    not_drawn: str = ""
    also_report: tuple[str, ...] = ()
    joint: tuple[str, ...] | None = None

    @property
    def refined(self) -> str:
        return self.refine or self.main

    @property
    def statistics(self) -> tuple[str, ...]:
        """``statistic`` as a tuple (one name or several)."""
        if not self.statistic:
            return ()
        return (self.statistic,) if isinstance(self.statistic, str) else tuple(self.statistic)

    @property
    def jointly_fitted(self) -> tuple[str, ...]:
        return (self.refined,) if self.joint is None else self.joint


@dataclass(frozen=True)
class Effect:
    """Base of all effects. Subclasses are frozen dataclasses whose fields are physical parameters,
    each declared with :func:`param` (its valid range, checked on construction); a subclass with a
    rule across parameters adds it in its own ``__post_init__`` after ``super().__post_init__()``."""

    name: ClassVar[str] = ""
    stage: ClassVar[str] = ""
    order: ClassVar[int] = 0  # order within a stage (lower first)
    # None: outside the diagnosis library (simulated, never fitted nor drawn by studies)
    diagnosis: ClassVar[DiagnosisSpec | None] = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.metadata.get("path"):
                if not (isinstance(v, str) and v):
                    raise ValueError(f"{self.name}.{f.name}: expected a file path, got {v!r}")
                continue
            f.metadata.get("bound", UNBOUNDED).check(f"{self.name}.{f.name}", v)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **asdict(self)}

    @classmethod
    def param_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def path_names(cls) -> list[str]:
        """The parameters that name files (declared with :func:`path_param`)."""
        return [f.name for f in fields(cls) if f.metadata.get("path")]

    @classmethod
    def bounds(cls) -> dict[str, Bound]:
        """Numeric parameter name -> its :class:`Bound` (declared with :func:`param`)."""
        return {f.name: f.metadata.get("bound", UNBOUNDED) for f in fields(cls) if not f.metadata.get("path")}

    def in_camera(self, camera: Any) -> "Effect":
        """This effect as used inside ``camera`` (called by ``Camera`` on construction).

        Default: itself. An effect whose parameters are measured quantities of the whole camera
        (``measured_fpn``'s dark *rates*, converted to drives through the rest of the camera's
        rate curve) returns a copy that carries the converted values; they are derived data, not
        parameters, so ``to_dict``, equality and hashing ignore them.
        """
        return self

    # -- diagnosis hooks (used only when ``diagnosis`` is set) -----------------------------
    @classmethod
    def first_guess(cls, fit: Any) -> dict[str, float]:
        """Closed-form moment estimate of every parameter from the fit split.

        ``fit`` is a :class:`spikingsim.diagnosis.fit.FitContext`: the real recording and the
        current camera's simulation (``fit.real``, ``fit.sim``), the camera (``fit.camera``) and
        helpers for the statistics. A parameter the data leaves undefined may be NaN (the
        default is used).
        """
        raise NotImplementedError(f"{cls.name}: no first guess")

    @classmethod
    def identifiable(cls, camera: Any) -> str:
        """Why the effect cannot be seen on top of ``camera`` whatever the data ("" = it can)."""
        return ""

    @classmethod
    def tie_params(cls, params: dict[str, float]) -> dict[str, float]:
        """Parameters a fit does not vary on their own, set from the others (default: none)."""
        return params

    @classmethod
    def draw(cls, rng: Any) -> dict[str, float]:
        """One parameter draw at realistic strength (``numpy.random.Generator``), for studies."""
        raise NotImplementedError(f"{cls.name}: no study draw")

    def as_special_cases(self, camera: Any) -> Any:
        """``camera`` (holding this effect) with this effect rewritten as its special cases
        together (``DiagnosisSpec.special_cases``) giving the same drive curve, or None where the
        effect has no such rewrite (default). Used to report two ways of writing one curve."""
        return None

    @classmethod
    def from_special_cases(cls, camera: Any) -> Any:
        """The inverse of :meth:`as_special_cases`: ``camera`` (holding all of this effect's
        special cases) with them rewritten as this effect, or None (default)."""
        return None


class SceneEffect(Effect):
    stage: ClassVar[str] = "scene"

    def scene(self, lum: torch.Tensor) -> torch.Tensor:
        """Luminance [..., H, W] -> luminance [..., H, W] (time-invariant part)."""
        return lum

    def modulate(self, factor: torch.Tensor, times_s: torch.Tensor) -> torch.Tensor:
        """Per-frame illumination factor [T] (float64) at frame-centre times ``times_s`` [T]."""
        return factor

    def mean_luminance(self, lum: torch.Tensor) -> torch.Tensor:
        """Time- and space-averaged luminance of a pixel at constant luminance ``lum`` (float64,
        any shape), for ``Camera.expected_rate``. Default: unchanged (a normalised blur and a
        zero-mean modulation keep the mean); pointwise curves return ``scene(lum)``."""
        return lum

    @property
    def temporal(self) -> bool:
        return False


class PixelEffect(Effect):
    stage: ClassVar[str] = "pixel"

    def pixel(self, scale: torch.Tensor, offset: torch.Tensor, pattern: "FixedPattern"
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Drive maps [..., H, W] in spikes/frame -> modified maps."""
        return scale, offset

    def mean_drive(self, parts: list[tuple[float, torch.Tensor]]) -> list[tuple[float, torch.Tensor]]:
        """The drive of a pixel at a given light level, as a mixture of pixel populations.

        ``parts``: ``(fraction of pixels, drive u in spikes/frame)`` pairs, float64 drives of any
        shape; ``Camera.expected_rate`` averages the rate over them. Default: unchanged (a
        zero-mean gain pattern keeps the mean drive); an additive drive adds to every part, a
        sub-population (hot pixels) splits the parts.
        """
        return parts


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

    def mean_rate(self, rate: torch.Tensor) -> torch.Tensor:
        """Expected spikes/frame after this effect, given the rate ``rate`` before it (float64)."""
        return rate


class FixedPattern:
    """Per-pixel fixed-pattern maps of one sensor, drawn from its ``sensor_seed``.

    The same camera gives the same maps for every sample and every call (they are properties of
    the chip, not noise of a recording). Map ``tag`` at pixel (h, w) is a pure function of
    ``(sensor_seed, tag, h * width + w)``, for any device.
    """

    def __init__(self, sensor_seed: int, height: int, width: int, device: torch.device | str | None = None):
        self.height, self.width = height, width
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.sensor_seed = sensor_seed
        self._bases: torch.Tensor | None = None

    @property
    def _base(self) -> torch.Tensor:
        # drawn on first use: a camera without pixel effects never needs them (it took ~7 ms of
        # every camera-sized simulate call)
        if self._bases is None:
            key = rng.derive_key(self.sensor_seed, 0)
            self._bases = rng.pixel_bases(key.view(1), self.height * self.width, self.device).view(
                self.height, self.width)
        return self._bases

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
