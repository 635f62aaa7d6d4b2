"""The batched simulator: the data path of docs/design.md as one call chain.

    luminance -> scene effects -> Eq. 6 drive -> pixel effects -> integrate-and-fire per frame
              -> readout effects -> spikes bool [B, T, 1, H, W]

Integrate-and-fire, frame-level closed form of Algorithm 1
---------------------------------------------------------
Per pixel the state is ``R``: the charge still needed to reach the threshold, in units of theta.
A readout frame has K substeps (``sensor.substeps``) each adding ``a = u / K`` where ``u`` is the
frame's drive in spikes/frame (Eq. 6, saturated at 1). The substep loop of Algorithm 1 (lines 4-8)
is replaced by its exact closed form: the first crossing happens at substep ``m = ceil(R / a)``;
the frame holds a spike iff ``m <= K`` (at most one spike per readout frame: the readout latch is
1 bit). After a crossing at substep m the next cycle starts with ``keep * (m a - R)`` of carried
charge (keep = 0: reset to zero at the substep, line 7; keep = 1: subtract theta, ideal IF) and
needs a fresh budget ``L`` (1 for an ideal pixel; drawn once per cycle by the ``cycle`` effects:
threshold noise, shot noise). If that cycle also ends inside the frame (possible only with noisy
budgets) it is resolved the same way; otherwise ``R = L - carry - (K - m) a``. Python loops run
over frames only, never over pixels; random numbers are drawn per cycle and per dark spike
(counter-based, ``spikingsim.simulation.rng``), not per pixel-frame, except for the Bernoulli (PSS) base.

Backends. On CPU the whole integrate-and-fire stage -- cycle effects, reset rule, initial state,
the ``dark_spikes`` readout and the Bernoulli base -- runs in the compiled kernel
(:mod:`spikingsim.simulation.kernel`, random stream version 2); scene and pixel effects compute the drive
maps here in torch either way. On CUDA the same stage runs in its Triton port
(:mod:`spikingsim.simulation.triton_kernel`, the same stream and state). The torch code below
(``_integrate_events``, ``_integrate_frame``, ``_budgets`` and the readout effects' ``apply``) is
the fallback for other devices, for cameras with effects the kernels do not have and for
``backend="torch"``; it draws rng version 1 (:mod:`spikingsim.simulation.rng`).
:attr:`Simulator.rng_version` says which stream a simulator draws.

A literal substep transcription of Algorithm 1 lives in ``tests/reference.py`` and the tests show
that both backends match it in distribution.
"""
from __future__ import annotations

import contextlib
import math
import os
import secrets
import time
from typing import Any, Iterator

import torch

from spikingsim.checks import check_int, check_seed
from spikingsim.simulation import kernel, rng
from spikingsim.simulation.camera import Camera, load_camera
from spikingsim.effects import FixedPattern
from spikingsim.effects.base import CycleDraw, PixelStreams
from spikingsim.simulation.luminance import to_luminance

_PSS_STREAM = rng.stream_id("base/bernoulli")
_INIT_STREAM = rng.stream_id("init/potential")
_FIRST_FRAME_STREAM = rng.stream_id("init/first-frame")


def resolve_seed(seed: int | None, generator: torch.Generator | None) -> int:
    """The run's seed: ``seed`` if given, else one int drawn from ``generator``, else fresh entropy.

    Raises:
        ValueError: if ``seed`` is not an int in [0, 2**63).
    """
    if seed is not None:
        return check_seed(seed)
    if generator is not None:
        if not isinstance(generator, torch.Generator):
            raise ValueError(f"generator: expected a torch.Generator, got {type(generator).__name__}")
        return int(torch.randint(0, 2 ** 62, (1,), generator=generator, device=generator.device).item())
    return secrets.randbits(62)


_MEMINFO: list = [-1.0, None]  # [monotonic time of the reading, MemAvailable]


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux), else None; a reading is reused for one second (a
    DataLoader calls :func:`simulate` tens of times a second, and each reading costs ~0.1 ms)."""
    now = time.monotonic()
    if now - _MEMINFO[0] < 1.0:
        return _MEMINFO[1]
    value = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    value = int(line.split()[1]) * 1024
                    break
    except OSError:
        value = None
    _MEMINFO[0], _MEMINFO[1] = now, value
    return value


# Working memory of one engine call beyond its output, measured (peak RSS above the process's
# baseline, /proc VmHWM; tests/test_new_user.py::test_memory_estimate_covers_measured_peak re-measures
# it), per pixel of the batch, whatever the number of frames:
# - torch engine: stream bases, cycle counters, charge, the event loop's float64 crossing times and
#   int64 index temporaries, dark-spike state: 250-430 bytes per pixel across presets and shapes
#   (1000 x 1000 with 2 and 1000 frames, 64 x 28 x 28, 4 x 500 x 500);
# - compiled kernel: the drive maps of the torch scene/pixel stages, which grow with the number of
#   those effects, plus the stream's state arrays (S, q, cyc, dnext, dcnt: 40 bytes per pixel),
#   which a one-shot call (simulate()) does not allocate: one-shot 0-4 bytes per pixel without
#   drive effects (pss, spikingsim, released-code: the kernel computes the drive from the
#   luminance into one float32 buffer), 69 with the five of emulated_vidar_monitor (1000 x 1000;
#   blur and display work in float64); a Simulator's run 24-49 and 93 (its state included).
#   The drive maps' peak is not one number: 22 one-shot runs of emulated_vidar_monitor at
#   1000 x 1000 peaked at 69, 113, 121, 129, 141 and once 153 bytes per pixel, steps of one float64
#   map (whether a later map reuses a freed one's pages varies from run to run), so the bound
#   covers every map alive at once: 12 + 36 per scene/pixel effect, + 40 unless one-shot
#   (`python scripts/measure_memory.py`; it was 28 per effect until a 153 exceeded it).
# A video input adds its float32 drive and temporaries, 5-7 bytes per pixel-frame.
# Update these constants when the engine's working set changes.
STATE_BYTES_PER_PIXEL = {"torch": 512, "kernel": 12, "triton": 96}  # triton: the kernel's state, on the GPU
KERNEL_STREAM_STATE_BYTES_PER_PIXEL = 40  # the kernel stream's state arrays (none for a one-shot call)
KERNEL_BYTES_PER_PIXEL_PER_DRIVE_EFFECT = 36
VIDEO_BYTES_PER_PIXEL_FRAME = 8


def estimate_memory_bytes(batch: int, frames: int, pixels: int, *, video: bool = False,
                          packed: bool = False, backend: str = "torch", drive_effects: int = 0,
                          one_shot: bool = False) -> int:
    """Peak memory of one :meth:`Simulator.run` / :func:`simulate` call, in bytes (an upper bound).

    ``batch * frames * pixels`` bytes of bool output (``ceil(pixels / 8)`` per frame if ``packed``;
    ``+ VIDEO_BYTES_PER_PIXEL_FRAME`` per pixel-frame for a per-frame luminance) plus
    ``STATE_BYTES_PER_PIXEL[backend]`` per pixel of the batch for the state and working tensors,
    whatever the number of frames (``backend`` "torch", "kernel" or "triton"; the kernels' grows by
    ``KERNEL_BYTES_PER_PIXEL_PER_DRIVE_EFFECT`` for each of the camera's ``drive_effects``, its
    scene and pixel effects, and the compiled kernel's by ``KERNEL_STREAM_STATE_BYTES_PER_PIXEL``
    unless ``one_shot``: :func:`simulate`'s single call keeps no stream state).
    """
    out = -(-pixels // 8) if packed else pixels
    video_bytes = VIDEO_BYTES_PER_PIXEL_FRAME * pixels if video else 0
    state = STATE_BYTES_PER_PIXEL[backend]
    if backend in ("kernel", "triton"):
        state += KERNEL_BYTES_PER_PIXEL_PER_DRIVE_EFFECT * drive_effects
    if backend == "kernel" and not one_shot:
        state += KERNEL_STREAM_STATE_BYTES_PER_PIXEL
    return batch * (frames * (out + video_bytes) + pixels * state)


def check_memory(batch: int, frames: int, pixels: int, what: str = "frames", *, video: bool = False,
                 packed: bool = False, backend: str = "torch", drive_effects: int = 0,
                 one_shot: bool = False) -> None:
    """Refuse up front a call whose output and working tensors would not fit in memory.

    The limit is 80 % of MemAvailable; the estimate is :func:`estimate_memory_bytes`.

    Raises:
        ValueError: naming ``what`` with the estimate in GiB, how many frames per call (or
            samples per batch) would fit, and what to do instead.
    """
    need = estimate_memory_bytes(batch, frames, pixels, video=video, packed=packed, backend=backend,
                                drive_effects=drive_effects, one_shot=one_shot)
    avail = available_memory_bytes()
    limit = int(0.8 * avail) if avail else 1 << 40
    if need > limit and kernel.release_outputs():  # the kernel's idle output buffers, then look again
        avail = available_memory_bytes()
        limit = int(0.8 * avail) if avail else 1 << 40
    if need <= limit:
        return
    gib = 2 ** 30
    kw = dict(video=video, packed=packed, backend=backend, drive_effects=drive_effects, one_shot=one_shot)
    per_frame = estimate_memory_bytes(batch, 1, pixels, **kw) - estimate_memory_bytes(batch, 0, pixels, **kw)
    state = estimate_memory_bytes(batch, 0, pixels, **kw)
    head = (f"{what}: {batch} x {frames} frames x {pixels} pixels needs ~{need / gib:.1f} GiB "
            f"(spikes {frames * per_frame / gib:.1f} GiB + working state {state / gib:.1f} GiB; "
            f"available {limit / gib:.1f} GiB)")
    fit_frames = (limit - state) // per_frame if limit > state else 0
    fit_batch = limit // estimate_memory_bytes(1, frames, pixels, **kw)
    if what == "batch_size" and fit_batch >= 1:
        advice = f"use batch_size={fit_batch} or smaller (the output file is written batch by batch)"
    elif fit_frames >= 1:
        advice = (f"at most {fit_frames} frames fit per call: simulate in chunks with "
                  f"spikingsim.Simulator(model, seed=...).run(luminance, n) -- successive calls continue the "
                  f"stream and give the same spikes as one long call -- or use fewer frames")
    else:
        advice = ("even the per-pixel state does not fit: use a smaller image (e.g. resize) or fewer samples "
                  "per call")
    raise ValueError(f"{head}; {advice}")


def _check_luminance(lum: Any, *, rgb_ambiguous: bool) -> None:
    """The checks :func:`~spikingsim.simulation.luminance.to_luminance` makes, for the luminance of ``run``."""
    if not isinstance(lum, torch.Tensor) or not lum.is_floating_point():
        got = f"dtype {lum.dtype}" if isinstance(lum, torch.Tensor) else type(lum).__name__
        raise ValueError(f"luminance: expected a float tensor [B, H, W] or [B, T, H, W] in [0, 1], got {got} "
                         "(convert images with spikingsim.simulation.luminance.to_luminance, or use spikingsim.simulate)")
    if lum.ndim == 3 and lum.shape[0] == 3 and rgb_ambiguous:
        raise ValueError(f"luminance: shape {tuple(lum.shape)} looks like one RGB image [C, H, W], but "
                         "Simulator.run takes luminance [B, H, W] and would simulate 3 gray images; pass "
                         "spikingsim.simulation.luminance.to_luminance(image)[None] for an RGB image, or declare a batch "
                         "of 3 with Simulator(..., index=torch.arange(3))")
    if lum.numel():
        # one pass: min and max propagate NaN and reach +-inf, so they show non-finite values too
        lo, hi = (float(v) for v in torch.aminmax(lum))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError("luminance: contains NaN or inf")
        if lo < 0.0 or hi > 1.0:
            raise ValueError(f"luminance: must lie in [0, 1], got range [{lo:.4g}, {hi:.4g}] "
                             "(spikingsim.simulation.luminance.to_luminance converts uint8 / RGB images)")


BACKENDS = ("auto", "kernel", "triton", "torch")
# the Triton kernel draws the C kernel's stream (spikingsim/simulation/triton_kernel.py says how exactly)
_RNG_VERSION = {"kernel": kernel.RNG_VERSION, "triton": kernel.RNG_VERSION, "torch": 1}


@contextlib.contextmanager
def torch_on_one_thread(active: bool) -> Iterator[None]:
    """Run the torch ops around a kernel call (validation, drive maps; a conversion's batch
    loading) on one thread.

    The kernel's blocking threads do the parallel work; torch's OpenMP workers spin-wait for
    descheduled peers when the machine is busy (measured on 2 shared cores at load 5: three
    reductions over 200k floats took 207 ms on 2 threads, 1 ms on one).
    """
    n = torch.get_num_threads()
    if not active or n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)



def _triton_why_not(device: torch.device) -> str | None:
    """Why the Triton kernel cannot run on ``device`` (None if it can); imports it on first use."""
    if os.environ.get("SPIKINGSIM_TRITON", "1") == "0":
        return "SPIKINGSIM_TRITON=0 turns it off"
    try:
        from spikingsim.simulation import triton_kernel
    except ImportError as e:  # CPU-only torch wheels ship no triton
        return f"triton does not import ({e})"
    return triton_kernel.unavailable(device)


def backend_for(model: Any = "spikingsim", device: torch.device | str = "cpu", backend: str = "auto",
                config: dict | None = None) -> str:
    """Which engine simulates ``model`` on ``device``: ``"kernel"`` (the compiled CPU kernel) or
    ``"triton"`` (its Triton port, CUDA), both rng version 2, or ``"torch"`` (rng version 1).
    ``backend="auto"`` takes the kernel of the device wherever it can run (a camera with effects
    neither kernel has runs the torch engine). ``backend="triton"`` on a CPU device runs Triton's
    interpreter when ``TRITON_INTERPRET=1`` was set before import (tests only).

    Raises:
        ValueError: unknown ``backend``; ``backend="kernel"`` / ``"triton"`` where it cannot run (why).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    if backend == "torch":
        return "torch"
    cam = load_camera(model, config)
    dev = torch.device(device)
    if backend == "triton" or (backend == "auto" and dev.type == "cuda"):
        why = _triton_why_not(dev) or kernel.unsupported(cam)
        if why is None:
            return "triton"
        if backend == "triton":
            raise ValueError(f"backend: 'triton' cannot run this camera: {why}")
        return "torch"
    if dev.type != "cpu":
        why = f"the kernel runs on CPU, not {dev.type}"
    elif not kernel.available():
        why = ("the compiled kernel is not built (pip install -e .)" if kernel._LIB is None
               else "SPIKINGSIM_KERNEL=0 turns it off")
    else:
        why = kernel.unsupported(cam)
    if why is None:
        return "kernel"
    if backend == "kernel":
        raise ValueError(f"backend: 'kernel' cannot run this camera: {why}")
    return "torch"


def rng_version_for(model: Any = "spikingsim", device: torch.device | str = "cpu", backend: str = "auto",
                    config: dict | None = None) -> int:
    """The random-stream version (HDF5 attribute ``rng_version``) of ``model`` on ``device``."""
    return _RNG_VERSION[backend_for(model, device, backend, config)]


class Simulator:
    """Stream API: a camera plus per-pixel state carried between calls.

    ``run`` called in chunks gives exactly (bit for bit) the spikes of one long call with the
    same seed: every random number is a function of (seed, sample index, pixel, counter).

    Args:
        model: preset name, YAML path, mapping or :class:`~spikingsim.simulation.camera.Camera`.
        seed: int seed; or ``generator`` to draw it from; neither -> fresh entropy.
        index: int64 [B] sample indices (default ``arange(B)``): sample b's stream depends only on
            ``(seed, index[b])``, so batching never changes a sample's spikes.
        device: where to simulate (default: the device of the first luminance passed to ``run``).
        config: overrides merged into the preset (see :func:`~spikingsim.simulation.camera.load_camera`).
        backend: ``"auto"`` (the device's kernel where it can run -- compiled C on CPU, Triton on
            CUDA -- else torch), ``"kernel"``, ``"triton"`` or ``"torch"`` (see :func:`backend_for`);
            :attr:`rng_version` tells the stream drawn.
        threads: kernel threads (default ``min(torch.get_num_threads(), usable CPUs)``); the
            spikes do not depend on it.

    Example:
        >>> sim = Simulator("spikingsim", seed=0)
        >>> lum = torch.full((2, 8, 8), 0.5)
        >>> a = sim.run(lum, 10); b = sim.run(lum, 30)   # == one run of 40 frames
        >>> a.shape
        torch.Size([2, 10, 1, 8, 8])
    """

    def __init__(self, model: Any = "spikingsim", *, seed: int | None = None,
                 generator: torch.Generator | None = None, index: Any = None,
                 device: torch.device | str | None = None, config: dict | None = None,
                 backend: str = "auto", threads: int | None = None):
        self.camera: Camera = load_camera(model, config)
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads: expected an int >= 1, got {threads!r}")
        self.requested_backend = backend
        self.threads = threads
        self.backend: str | None = None  # decided at the first run (it depends on the device)
        self._kstream: kernel.KernelStream | None = None
        self.seed = resolve_seed(seed, generator)
        self.index = None if index is None else torch.as_tensor(index, dtype=torch.int64).reshape(-1)
        self.device = torch.device(device) if device is not None else None
        self.frame = 0  # absolute index of the next readout frame
        self._shape: tuple[int, int, int] | None = None
        self._tau = self._tau_a = self._tau_u = None  # event-state (see _integrate_events)
        self._backend_seen: tuple[torch.device, str] | None = None
        self._one_shot = False  # simulate(): one call, so the kernel keeps no state for a next one

    def _backend_on(self, device: torch.device | str) -> str:
        """:func:`backend_for` this camera on ``device``, remembered (a call asks it up to four times)."""
        dev = torch.device(device)
        if self._backend_seen is None or self._backend_seen[0] != dev:
            self._backend_seen = (dev, backend_for(self.camera, dev, self.requested_backend))
        return self._backend_seen[1]

    # -- set-up --------------------------------------------------------------------------------
    def _setup(self, B: int, H: int, W: int, device: torch.device) -> None:
        cam = self.camera
        self._shape = (B, H, W)
        self.device = device
        P = H * W
        index = self.index if self.index is not None else torch.arange(B, dtype=torch.int64)
        if index.numel() != B:
            raise ValueError(f"index: expected {B} sample indices (one per batch element), got {index.numel()}")
        keys = rng.derive_key(self.seed, index)
        self.pattern = FixedPattern(cam.sensor_seed, H, W, device)
        self.backend = self._backend_on(device)
        if self.backend == "kernel":
            self._kstream = kernel.KernelStream(cam, keys, P, threads=self.threads, one_shot=self._one_shot)
            return
        if self.backend == "triton":
            from spikingsim.simulation.triton_kernel import TritonStream
            self._kstream = TritonStream(cam, keys, P, device)
            return
        self.streams = PixelStreams(rng.pixel_bases(keys, P, device))
        self._bases_flat = self.streams.bases.reshape(-1)
        self._cycle_effects = [(e, rng.stream_id("cycle/" + e.name)) for e in cam.stage("cycle")]
        self._readout = cam.stage("readout")
        self._keep = cam.keep
        n = B * P
        if cam.base == "integrate-and-fire":
            self._cyc = torch.zeros(n, dtype=torch.int64, device=device)
            lam = self._budgets(None) if self._cycle_effects else torch.ones(n, device=device)
            if cam.init == "uniform-potential":
                # V0 ~ U[0, theta): remaining charge L * (1 - U), in (0, L]
                u0 = rng.uniform(self._bases_flat, _INIT_STREAM, 0)
                self.R = lam * (1.0 - u0) + (u0 == 0).float() * 1e-7
            else:
                self.R = lam.clone()
        self._readout_state = [e.init_state(self.streams, self.frame) for e in self._readout]

    @property
    def rng_version(self) -> int:
        """Random-stream version this simulator draws: 2 (either kernel) or 1 (torch engine)."""
        if self.backend is None:
            return rng_version_for(self.camera, self.device or "cpu", self.requested_backend)
        return _RNG_VERSION[self.backend]

    def _budgets(self, idx: torch.Tensor | None) -> torch.Tensor:
        """Charge budgets (float32, units of theta) of the next cycle of flat pixels ``idx``."""
        base = self._bases_flat if idx is None else self._bases_flat[idx]
        ctr = self._cyc if idx is None else self._cyc[idx]
        level = torch.ones(base.shape, dtype=torch.float64, device=base.device)
        for eff, salt in self._cycle_effects:
            level = eff.cycle(level, CycleDraw(base, ctr, salt))
        if idx is None:
            self._cyc += 1
        else:
            self._cyc[idx] = ctr + 1
        return level.to(torch.float32)

    # -- drive ---------------------------------------------------------------------------------
    def _drive(self, lum: torch.Tensor, n0: int, T: int):
        """Scene + Eq. 6 + pixel stages: (scale, offset, factor) with u_n = scale * factor_n + offset.

        scale: [B, H, W] (static) or [B, T, H, W] (per frame); offset: broadcastable to [B, H, W];
        factor: float32 [T] or None (no temporal effect).
        """
        cam = self.camera
        g = lum
        temporal = False
        for e in cam.stage("scene"):
            g = e.scene(g)
            temporal = temporal or e.temporal
        scale = cam.drive(g)
        offset = torch.zeros(scale.shape[-2:], dtype=scale.dtype, device=scale.device)
        for e in cam.stage("pixel"):
            scale, offset = e.pixel(scale, offset, self.pattern)
        factor = None
        if temporal:
            tr = cam.frame_period_s
            times = (torch.arange(n0, n0 + T, dtype=torch.float64, device=lum.device) + 0.5) * tr
            factor = torch.ones(T, dtype=torch.float64, device=lum.device)
            for e in cam.stage("scene"):
                factor = e.modulate(factor, times)
            factor = factor.to(torch.float32)
        return scale, offset, factor

    # -- run -----------------------------------------------------------------------------------
    def run(self, luminance: torch.Tensor, frames: int | None = None, *, packed: bool = False) -> torch.Tensor:
        """Simulate the next frames.

        Args:
            luminance: float32 luminance G in [0, 1]: ``[B, H, W]`` held for ``frames`` readout
                frames, or ``[B, T, H, W]`` one image per readout frame (video; ``frames`` = T).
            frames: number of readout frames (required for static input).
            packed: return bit-packed frames (the HDF5 layout: row-major pixels, 8 per byte,
                least-significant bit first), written directly by the kernel.
        Returns:
            torch.bool ``[B, T, 1, H, W]``, or (``packed``) torch.uint8 ``[B, T, ceil(H*W/8)]``,
            on the simulation device.
        Raises:
            ValueError: not a float tensor, NaN / inf / values outside [0, 1] (as :func:`simulate`),
                bad shape, a shape different from earlier calls, bad ``frames``, a request too
                large for memory, or an RGB-looking ``[3, H, W]`` first call (see below).

        A first call with ``[3, H, W]`` and no ``index`` given to the constructor is refused: it
        is far more often one RGB image ``[C, H, W]`` than three luminance images, and would
        silently become three gray batch items. Convert RGB with
        :func:`spikingsim.simulation.luminance.to_luminance` (``to_luminance(img)[None]``), or declare a batch
        of three with ``Simulator(..., index=torch.arange(3))``.
        """
        return self._run_on_threads(luminance, frames, packed, checked=False)

    def _run_on_threads(self, luminance, frames, packed: bool, *, checked: bool) -> torch.Tensor:
        """:meth:`run` (``checked``: the luminance comes from ``to_luminance``, which checked it)."""
        if self.backend is None or self.backend == "kernel":
            threads = self.threads or kernel.default_threads()  # before torch is set to one thread
            dev = torch.device(self.device or (luminance.device if isinstance(luminance, torch.Tensor) else "cpu"))
            one = dev.type == "cpu" and (self.backend == "kernel" or self._backend_on(dev) == "kernel")
            with torch_on_one_thread(one):
                return self._run(luminance, frames, packed, threads, checked)
        return self._run(luminance, frames, packed, None, checked)

    def _run(self, luminance, frames, packed: bool, threads: int | None, checked: bool = False) -> torch.Tensor:
        lum = luminance
        if not checked:
            _check_luminance(lum, rgb_ambiguous=self._shape is None and self.index is None)
        if lum.ndim == 3:
            if frames is None:
                raise ValueError("frames: required for a static luminance [B, H, W]")
            video = False
        elif lum.ndim == 4:
            if frames is not None and frames != lum.shape[1]:
                raise ValueError(f"frames: {frames} does not match luminance's T = {lum.shape[1]}")
            frames = lum.shape[1]
            video = True
        else:
            raise ValueError(f"luminance: expected [B, H, W] or [B, T, H, W], got {tuple(lum.shape)}")
        frames = check_int(frames, "frames", minimum=1)
        B, H, W = lum.shape[0], lum.shape[-2], lum.shape[-1]
        device = self.device or lum.device
        check_memory(B, frames, H * W, video=video, packed=packed,
                     backend=self.backend or self._backend_on(device),
                     drive_effects=len(self.camera.stage("scene")) + len(self.camera.stage("pixel")),
                     one_shot=self._one_shot)
        lum = lum.to(device=device, dtype=torch.float32)
        if self._shape is None:
            self._setup(B, H, W, device)
        elif self._shape != (B, H, W):
            raise ValueError(f"luminance: shape [B, H, W] = {(B, H, W)} differs from the stream's {self._shape}")
        T, P = frames, H * W
        n0 = self.frame
        cam = self.camera
        if self.backend in ("kernel", "triton"):
            if self.backend == "kernel" and not video and not cam.stage("scene") and not cam.stage("pixel"):
                # Eq. 6 alone: the kernel takes the luminance and the gain (KernelStream.run)
                self._kstream.threads = threads
                out = self._kstream.run(n0, T, lum=lum, drive_gain=cam.drive_gain, packed=packed)
            else:
                out = self._run_kernel(*self._drive(lum, n0, T), n0, T, video, packed, threads)
            self.frame = n0 + T
            return out if packed else out.view(B, T, 1, H, W)
        scale, offset, factor = self._drive(lum, n0, T)
        out = torch.zeros(B, T, P, dtype=torch.bool, device=device)
        K = float(cam.sensor.substeps)
        if cam.base == "bernoulli":
            for t in range(T):
                u = self._frame_drive(scale, offset, factor, t, video)
                out[:, t] = (rng.uniform(self._bases_flat, _PSS_STREAM, n0 + t) < u).view(B, P)
        elif not video and factor is None:
            # static drive: event-driven closed form (work per cycle, not per pixel-frame)
            u = (scale + offset).clamp_(0.0, 1.0).reshape(-1)
            t0 = 0
            if cam.init == "random-first-frame" and n0 == 0:
                self._to_charge_state()
                out[:, 0] = self._integrate_frame(self._first_frame_drive(), K).view(B, P)
                t0 = 1
            if t0 < T:
                self._integrate_events(u, n0 + t0, n0 + T, K, out, n0)
        else:
            self._to_charge_state()
            for t in range(T):
                u = self._frame_drive(scale, offset, factor, t, video)
                if cam.init == "random-first-frame" and n0 + t == 0:
                    u = self._first_frame_drive()
                out[:, t] = self._integrate_frame(u, K).view(B, P)
        for eff, st in zip(self._readout, self._readout_state):
            eff.apply(out, n0, st, self.streams)
        self.frame = n0 + T
        if packed:
            from spikingsim.formats.io import pack_frames
            return pack_frames(out.view(B, T, H, W))
        return out.view(B, T, 1, H, W)

    def _run_kernel(self, scale, offset, factor, n0: int, T: int, video: bool, packed: bool,
                    threads: int | None) -> torch.Tensor:
        """The compiled kernel on drive maps of :meth:`_drive`: bool [B, T, P] or packed bytes."""
        B, H, W = self._shape
        self._kstream.threads = threads
        if not video and factor is None:
            # (without pixel effects the offset is the zero map of _drive and scale a fresh tensor)
            u = (scale + offset if self.camera.stage("pixel") else scale).clamp_(0.0, 1.0)
            u = u.reshape(-1).to(torch.float32)
            return self._kstream.run(n0, T, u=u, packed=packed)
        scale = scale.to(torch.float32)
        if not video:
            scale = scale.unsqueeze(1)  # one map for every frame: stride 0 over T
        sc = scale.expand(B, T, H, W)
        if sc.stride(-1) != 1 or sc.stride(-2) != W:
            sc = sc.contiguous()
        off = offset.to(torch.float32).expand(B, H, W)
        if off.stride(-1) != 1 or off.stride(-2) != W:
            off = off.contiguous()
        return self._kstream.run(n0, T, scale=sc.flatten(2), offset=off.flatten(1), factor=factor, packed=packed)

    @staticmethod
    def _frame_drive(scale, offset, factor, t: int, video: bool) -> torch.Tensor:
        """Drive u (spikes/frame, saturated at 1, Eq. 6) of local frame t, flat [B*P]."""
        s = scale[:, t] if video else scale
        if factor is not None:
            s = s * factor[t]
        return (s + offset).clamp(0.0, 1.0).reshape(-1)

    def _first_frame_drive(self) -> torch.Tensor:
        # released script: g = rand() in the first frame instead of the pixel's value
        g1 = self.camera.drive(torch.tensor(1.0)).item()
        return (rng.uniform(self._bases_flat, _FIRST_FRAME_STREAM, 0) * g1).clamp_(0.0, 1.0)

    # -- state representations: charge R (frame loop) <-> next-crossing position tau (events) ----
    def _to_charge_state(self) -> None:
        if self._tau is not None:
            n = self.frame * float(self.camera.sensor.substeps)
            self.R = ((self._tau - n) * self._tau_a).to(torch.float32)
            self._tau = self._tau_a = self._tau_u = None

    def _to_event_state(self, u: torch.Tensor, n0: int, K: float) -> None:
        if self._tau is not None and self._tau_u is not None and (self._tau_u is u or torch.equal(self._tau_u, u)):
            return
        self._to_charge_state()
        a = u.to(torch.float64) / K
        self._tau = n0 * K + self.R.to(torch.float64) / a  # inf where a == 0
        self._tau_a, self._tau_u = a, u

    def _integrate_events(self, u: torch.Tensor, n_start: int, n_end: int, K: float,
                          out: torch.Tensor, n0: int) -> None:
        """Frames [n_start, n_end) at a constant drive, event by event.

        State ``tau``: the continuous substep position (absolute, float64) at which the next
        crossing completes; it happens in substep ceil(tau), i.e. frame (ceil(tau) - 1) // K.
        After a crossing in substep s the next cycle starts from s - keep * (s - tau) and needs
        budget L / a more substeps -- the same algebra as ``_integrate_frame``.
        """
        self.frame = n_start
        self._to_event_state(u, n_start, K)
        tau, a = self._tau, self._tau_a
        B, T, P = out.shape
        flat = out.view(-1)
        keep = self._keep
        end = n_end * K
        active = (tau <= end).nonzero().squeeze(1)
        while active.numel():
            t = tau[active]
            s = torch.ceil(t)
            frame = torch.div(s - 1.0, K, rounding_mode="floor").to(torch.int64) - n0
            b, p = torch.div(active, P, rounding_mode="floor"), active % P
            flat[(b * T + frame) * P + p] = True
            lam = self._budgets(active).to(torch.float64) if self._cycle_effects else 1.0
            start = s if keep == 0.0 else s - keep * (s - t)
            t_new = start + lam / a[active]
            tau[active] = t_new
            active = active[t_new <= end]

    def _integrate_frame(self, u: torch.Tensor, K: float) -> torch.Tensor:
        """One readout frame of integrate-and-fire for all pixels; returns bool [B*P] spikes."""
        R = self.R
        a = u / K
        m = torch.ceil(R / a)  # substep of the first crossing (inf where a == 0)
        fire = m <= K
        keep = self._keep
        if not self._cycle_effects:
            ma = m * a
            r_fire = (1.0 - u) + ma if keep == 0.0 else (1.0 - u) + ma - keep * (ma - R)
            self.R = torch.where(fire, r_fire, R - u)
            return fire
        idx = fire.nonzero().squeeze(1)
        r_new = R - u
        if idx.numel():
            m_i, a_i, r_i = m[idx], a[idx], R[idx]
            rem = self._budgets(idx) - keep * (m_i * a_i - r_i)
            sub = torch.arange(idx.numel(), device=idx.device)
            while True:  # further cycles that end inside this frame (noisy budgets only)
                step = torch.ceil(rem[sub] / a_i[sub]).clamp_min(1.0)
                again = (m_i[sub] + step) <= K
                if not bool(again.any()):
                    break
                sub, step = sub[again], step[again]
                m_i[sub] += step
                carry = keep * (step * a_i[sub] - rem[sub])
                rem[sub] = self._budgets(idx[sub]) - carry
            r_new[idx] = rem - (K - m_i) * a_i
        self.R = r_new
        return fire


def simulate(images: Any, frames: int, model: Any = "spikingsim", *, seed: int | None = None,
             generator: torch.Generator | None = None, device: torch.device | str | None = None,
             config: dict | None = None, index: Any = None, packed: bool = False,
             backend: str = "auto") -> torch.Tensor:
    """Simulate a spiking camera looking at static images for ``frames`` readout frames.

    Args:
        images: torch tensor, numpy array or PIL image, ``[H, W]``, ``[C, H, W]`` or
            ``[B, C, H, W]`` with C = 1 or 3 (RGB -> BT.601 luma); float in [0, 1] or uint8.
        frames: readout frames T (T_r = 25 us each; 1 ms = 40 frames), >= 1.
        model: ``"spikingsim"`` (alias ``"paper"``), ``"released-code"``, ``"ifm"``, ``"pss"``, a
            shipped preset (spikingsim.preset_names()), a YAML path, a mapping or a Camera.
        seed / generator: randomness (never the global RNG). Same seed -> identical spikes.
        device: simulation device (default: the input's device; numpy/PIL -> CPU).
        config: overrides merged into the preset, e.g. ``{"sensor": {"substeps": 250}}``.
        index: int64 [B] dataset indices of the batch elements (default ``arange(B)``); sample b's
            spikes depend only on ``(seed, index[b])``.
        packed: return bit-packed frames uint8 ``[..., T, ceil(H*W/8)]`` (the HDF5 layout).
        backend: ``"auto"``, ``"kernel"``, ``"triton"`` or ``"torch"`` (see :class:`Simulator`).
    Returns:
        torch.bool ``[T, 1, H, W]`` for unbatched input, ``[B, T, 1, H, W]`` for a batch
        (packed: ``[T, ceil(H*W/8)]`` / ``[B, T, ceil(H*W/8)]`` uint8).
    Raises:
        ValueError: bad images (NaN, inf, negative, above range, bad shape or dtype), ``frames < 1``,
            unknown ``model``, or a request too large for memory.

    Example:
        >>> s = simulate(torch.full((28, 28), 0.5), 40, "spikingsim", seed=0)
        >>> s.shape, s.dtype
        (torch.Size([40, 1, 28, 28]), torch.bool)
    """
    frames = check_int(frames, "frames", minimum=1)
    sim = Simulator(model, seed=seed, generator=generator, index=index, device=device, config=config,
                    backend=backend)
    sim._one_shot = True
    dev = torch.device(device) if device is not None else (
        images.device if isinstance(images, torch.Tensor) else torch.device("cpu"))
    on_kernel = dev.type == "cpu" and sim._backend_on(dev) == "kernel"
    if on_kernel:
        sim.threads = sim.threads or kernel.default_threads()  # before torch is set to one thread
    with torch_on_one_thread(on_kernel):
        lum = to_luminance(images)
        batched = lum.ndim == 3
        if not batched:
            lum = lum.unsqueeze(0)
        if sim.index is None:  # the batch is explicit here, so a batch of 3 is not an RGB image
            sim.index = torch.arange(lum.shape[0], dtype=torch.int64)
        # (to_luminance checked the values; the batch is explicit, so no RGB ambiguity)
        out = sim._run_on_threads(lum, frames, packed, checked=True)  # checks memory too
    return out if batched else out[0]


__all__ = ["Simulator", "simulate", "check_memory", "resolve_seed", "backend_for", "rng_version_for", "BACKENDS"]
