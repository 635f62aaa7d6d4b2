"""The compiled CPU kernel: integrate-and-fire with its cycle and readout effects in one pass.

What runs fused (C, ``spikingsim/simulation/csrc/``): the integrate-and-fire base with a static drive (event
walk: first crossing at substep ``ceil(R / a)``, then one budget per cycle, spike frame
``(s - 1) // K``) or a per-frame drive (video, flicker: frame loop); the cycle effects
``threshold_noise`` (budget ``max(1 + sigma z, 0.05)``) and ``shot_noise`` (``Gamma(N level) / N``,
exact); the reset rule (``reset`` and ``reset_loss``: a number ``keep``); the initial states
``uniform-potential``, ``zero`` and ``random-first-frame``; the readout effect ``dark_spikes``
(tabulated inverse-CDF gaps, stationary first spike); the Bernoulli (PSS) base (static drive:
geometric gaps, one draw per spike; per-frame drive: one uniform per pixel-frame); bool or
bit-packed output. Scene and pixel effects are not in the kernel: they compute the drive maps
(scale, offset, per-frame factor; ``Simulator._drive``) in torch, once per call, not per frame.
A camera with any other cycle or readout effect, or a non-CPU device, runs the torch engine.

Random stream, rng version 2
----------------------------
``mix(x)`` is splitmix64's output function of state ``x`` (``spikingsim.simulation.rng.splitmix64``:
add 0x9E3779B97F4A7C15, then the two xor-shift-multiply rounds). All arithmetic is mod 2**64.

* pixel base ``base = mix(key ^ mix(p))``, with ``key = rng.derive_key(seed, index)`` of the sample
  and ``p = h * W + w`` -- the same as rng version 1 (``rng.pixel_bases``);
* stream seed ``s = mix(base ^ ID)`` with ``ID = rng.stream_id("rng2/" + name)`` for the names of
  :data:`STREAMS`;
* event ``k`` of a stream has word ``W_k = mix(s + k * 0x9E3779B97F4A7C15)`` (word k of the
  splitmix64 sequence seeded with s); rejection steps that need more words take
  ``mix(W_k + j * 0x9E3779B97F4A7C15)``, j = 1, 2, ...; a uniform from a word is
  ``((w >> 11) + 0.5) / 2**53``.

Events: ``cycle`` -- event c is integration cycle c of the pixel (c = 0 is the initial cycle);
``init`` and ``first`` -- event 0, the initial potential ``q = L_0 (1 - U)`` and the released
script's first-frame drive ``U * drive(G = 1)``; ``dark_first`` -- event 0, the first dark spike's
offset; ``dark`` -- event k, the k-th dark gap; ``bernoulli`` -- event k, the k-th geometric gap
``ceil(ln U / ln(1 - p))`` (static drive); ``bernoulli_frame`` -- event n, absolute frame n
(per-frame drive: spike iff U < p).

A cycle's budget, from its word source (W_c, then the extra words in order):

1. threshold noise: ``z`` = ziggurat normal (Marsaglia & Tsang 2000, 128 layers, edge
   r = 3.442619855896652): word bits 0-6 the layer i, bit 7 the sign, bits 8-39 the abscissa
   ``x = ((bits + 0.5) / 2**32) * X[i]``; accepted if ``x < X[i + 1]``; otherwise the base layer
   draws the tail (Marsaglia 1964, two more words) and the others the wedge test (one more word
   for the height) or start again with the next word. ``level = max(1 + sigma z, 0.05)``.
2. shot noise: ``Gamma(alpha) / N``, ``alpha = max(N level, 1)``, by Marsaglia & Tsang (2000):
   ``d = alpha - 1/3``, ``c = 1 / sqrt(9 d)``, normal ``z`` from the next word(s) as above,
   ``v = (1 + c z)^3``; its acceptance uniform ``u`` has the 24 top bits (40-63) of the word
   that gave ``z`` and, only when they do not decide, 53 more from the next word. Accept if
   ``u <= 1 - d y^4 (0.75 + 1.2 |y|)`` (y = c z, |y| <= 1/2: a lower bound of the log test) or
   ``ln u < z^2 / 2 + d - d v + d ln v``; budget ``d v / N``.

So a ``spikingsim`` cycle (shot noise only) costs one word: the ziggurat takes it 98.8 % of the
time and the Gamma's squeeze decides with its top bits for all but ~1e-7 of the cycles.
``tests/rng2_reference.py`` is a slow pure-Python transcription of this section; the tests check
the kernel against it bit for bit. Outputs depend only on (seed, sample index, pixel, frame):
not on batch size, chunking, thread count or instruction set.
"""
from __future__ import annotations

import contextlib
import contextvars
import ctypes
import glob
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

from spikingsim.simulation import rng

RNG_VERSION = 2

#: stream name -> id (``rng.stream_id("rng2/" + name)``)
STREAMS = {name: rng.stream_id("rng2/" + name) for name in (
    "cycle", "init", "first", "dark", "dark_first", "bernoulli", "bernoulli_frame")}

#: cycle / readout effects the kernel runs itself; scene and pixel effects only shape the drive
FUSED_EFFECTS = {"cycle": ("threshold_noise", "shot_noise"), "readout": ("dark_spikes",)}

_MODE_STATIC, _MODE_FRAMES, _MODE_BERN_STATIC, _MODE_BERN_FRAMES = 0, 1, 2, 3
_ISA = {"auto": 0, "scalar": 1, "avx2": 2}
_GUIDE = 1024  # guide-table entries of the dark-spike inverse CDFs


class _Params(ctypes.Structure):
    """Mirror of ``ssk_params`` (spikingsim/simulation/csrc/simkernel.h), field for field."""

    _fields_ = [(n, ctypes.c_int64) for n in ("B", "P", "T", "n0", "K", "mode", "packed", "init",
                                               "init_uniform", "first_frame", "redraw", "tile")] + \
        [(n, ctypes.c_double) for n in ("keep", "sigma", "photons", "first_frame_gain", "gamma_d", "gamma_c")] + \
        [("u", ctypes.c_void_p), ("prev_u", ctypes.c_void_p), ("scale", ctypes.c_void_p),
         ("scale_bs", ctypes.c_int64), ("scale_ts", ctypes.c_int64), ("offset", ctypes.c_void_p),
         ("offset_bs", ctypes.c_int64), ("factor", ctypes.c_void_p), ("keys", ctypes.c_void_p)] + \
        [("id_" + n, ctypes.c_uint64) for n in STREAMS] + \
        [("n_dark", ctypes.c_int64), ("n_guide", ctypes.c_int64)] + \
        [(n, ctypes.c_void_p) for n in ("dark_k", "dark_cdf", "dark_first_cdf", "dark_guide",
                                        "dark_first_guide", "S", "q", "cyc", "dnext", "dcnt", "out", "timing")] + \
        [("lum", ctypes.c_void_p), ("drive_gain", ctypes.c_double)]


def _load() -> ctypes.CDLL | None:
    here = Path(__file__).resolve().parent
    for path in sorted(glob.glob(str(here / "_simkernel*.so"))):
        lib = ctypes.CDLL(path)
        lib.ssk_run.argtypes = [ctypes.POINTER(_Params), ctypes.c_int, ctypes.c_int]
        lib.ssk_run.restype = ctypes.c_int
        lib.ssk_budgets.argtypes = [ctypes.POINTER(_Params), ctypes.c_uint64, ctypes.c_int64, ctypes.c_int64,
                                    ctypes.c_void_p, ctypes.c_int]
        lib.ssk_budgets.restype = ctypes.c_int
        lib.ssk_normals.argtypes = [ctypes.c_uint64, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int]
        lib.ssk_normals.restype = ctypes.c_int
        lib.ssk_zig_tables.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        lib.ssk_splitmix64.argtypes = [ctypes.c_uint64]
        lib.ssk_splitmix64.restype = ctypes.c_uint64
        lib.ssk_cpu_has_avx2.restype = ctypes.c_int
        return lib
    return None


_LIB = _load()


_PROFILE: list[dict] | None = None


@contextlib.contextmanager
def profile() -> Iterator[list[dict]]:
    """Record where the time of every kernel call in the block goes (benchmarks).

    Yields a list that gets one dict per :meth:`KernelStream.run` call, in seconds: ``before``
    (Python and torch work in ``run`` before the C call: parameters, output allocation),
    ``ctypes`` (the C call's overhead outside ``ssk_run``), ``wall`` (``ssk_run``),
    ``threads_start`` (``ssk_run`` until every helper thread was created), ``zero`` and ``walk``
    (output zeroing and pixel walks, summed over work items, i.e. over threads), ``wait`` (the
    calling thread waiting for the others), ``after``; plus ``threads`` and ``pixel_frames``.
    Not thread-safe; the spikes do not change.
    """
    global _PROFILE
    outer, _PROFILE = _PROFILE, []
    try:
        yield _PROFILE
    finally:
        _PROFILE = outer


def available() -> bool:
    """True when the compiled library is installed (built by pip; see setup.py)."""
    return _LIB is not None and os.environ.get("SPIKINGSIM_KERNEL", "1") != "0"


def _lib() -> ctypes.CDLL:
    if _LIB is None:
        raise RuntimeError("kernel: the compiled library spikingsim/simulation/_simkernel*.so is not built; run "
                           "`pip install -e .` (or `python setup.py build_ext --inplace`)")
    return _LIB


def has_avx2() -> bool:
    """Whether this CPU runs the AVX2 build of the kernel."""
    return bool(_lib().ssk_cpu_has_avx2())


def _isa_code(isa: str | None) -> int:
    isa = isa or os.environ.get("SPIKINGSIM_KERNEL_ISA", "auto")
    if isa not in _ISA:
        raise ValueError(f"isa: expected one of {tuple(_ISA)}, got {isa!r}")
    return _ISA[isa]


_THREADS: contextvars.ContextVar[int | None] = contextvars.ContextVar("spikingsim_kernel_threads", default=None)


def default_threads() -> int:
    """min(torch.get_num_threads(), CPUs this process may run on), or the count set by
    :func:`compiled_threads` (also capped by the CPUs)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    n = _THREADS.get()
    return max(1, min(torch.get_num_threads() if n is None else n, cpus))


@contextlib.contextmanager
def compiled_threads(n: int) -> Iterator[None]:
    """Within the block (of this thread / context), compiled code -- the kernel and the
    diagnosis's feature library -- defaults to ``n`` threads whatever torch's own count, so that
    torch's small ops around it can run on one thread (:func:`engine.torch_on_one_thread`) while
    the compiled work still uses the cores."""
    if int(n) < 1:
        raise ValueError(f"n: expected a thread count >= 1, got {n!r}")
    token = _THREADS.set(int(n))
    try:
        yield
    finally:
        _THREADS.reset(token)


def unsupported(camera: Any) -> str | None:
    """Why ``camera`` cannot run in the kernel (None if it can)."""
    for stage, names in FUSED_EFFECTS.items():
        bad = [e.name for e in camera.stage(stage) if e.name not in names]
        if bad:
            return f"{stage} effect(s) {bad} are not in the kernel"
    return None


def cycle_numbers(camera: Any) -> tuple[float, float, float]:
    """The fused cycle and reset stage as the kernels take it: ``(keep, sigma, photons)`` --
    the kept fraction of the excess charge at a reset, ``threshold_noise.sigma`` and
    ``shot_noise.photons_per_spike`` (0 where the camera lacks the effect)."""
    sigma = photons = 0.0
    for e in camera.stage("cycle"):
        if e.name == "threshold_noise":
            sigma = float(e.sigma)
        elif e.name == "shot_noise":
            photons = float(e.photons_per_spike)
    return float(camera.keep), sigma, photons


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def _empty(shape: Any, dtype: Any) -> torch.Tensor:
    """An uninitialised CPU tensor in memory numpy allocated: numpy asks the kernel for huge pages
    on large arrays (madvise), so the first touch of a fresh 40 MB output costs 6 ms instead of
    torch.empty's 22 ms (measured here); the kernel writes every byte before it is read."""
    return torch.from_numpy(np.empty(shape, dtype=dtype))


# Output buffers kept for reuse (see _output): at most _POOL_ENTRIES, each of _POOL_MIN_BYTES to
# _POOL_MAX_BYTES. release_outputs() empties the pool.
_POOL: list[np.ndarray] = []
_POOL_LOCK = threading.Lock()
_POOL_ENTRIES = 2
_POOL_MIN_BYTES = 4 << 20
_POOL_MAX_BYTES = 128 << 20
# reuse relies on exact reference counts, which a free-threaded CPython does not keep
_POOL_OK = getattr(sys, "_is_gil_enabled", lambda: True)()


def _pool_after_fork() -> None:
    """A forked child (a DataLoader worker) starts with an empty pool and a lock nobody holds: its
    copies of the parent's buffers would fault page by page on the first write anyway."""
    global _POOL_LOCK
    _POOL_LOCK = threading.Lock()
    _POOL.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_pool_after_fork)


def _idle(buf: np.ndarray) -> bool:
    """Whether the pool's list holds the only reference to ``buf`` (besides this call's parameter
    and getrefcount's argument); pass ``_POOL[i]``, not a loop variable, which adds one."""
    return sys.getrefcount(buf) == 3


def _output(shape: Any, dtype: Any) -> torch.Tensor:
    """An uninitialised output tensor of ``shape``, in a buffer of an earlier call when one of the
    same size is no longer referenced anywhere, else fresh (:func:`_empty`).

    A fresh 40 MB output spends most of the kernel's zeroing pass in page faults (the camera
    shape's bool frames: 9.3 ms on one thread and 14-20 ms summed over two, against 5.4 and 6.3
    ms reused; ``scripts/bench_engine.py --split-only``), and glibc returns blocks above 32 MB to
    the system at every free, so a loop of calls (``convert``, a DataLoader, a benchmark) pays
    them every time. A buffer is reused only when the pool's own reference is the last one: the
    tensor handed out, and every view or numpy array of it, holds a reference to the buffer, so
    a buffer still in use is never handed out twice. The kernel writes every byte of its output,
    so nothing of an earlier call shows through. Idle buffers hold memory (at most
    ``_POOL_ENTRIES`` of at most 128 MiB each); :func:`release_outputs` frees them."""
    n = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if not _POOL_OK or not _POOL_MIN_BYTES <= n <= _POOL_MAX_BYTES:
        return _empty(shape, dtype)
    with _POOL_LOCK:
        for i in range(len(_POOL)):
            if _POOL[i].nbytes == n and _idle(_POOL[i]):
                a = _POOL.pop(i)
                break
        else:
            a = np.empty(n, dtype=np.uint8)
        _POOL.append(a)  # most recently used last
        del _POOL[:-_POOL_ENTRIES]
        return torch.from_numpy(a.view(dtype).reshape(shape))


def release_outputs() -> int:
    """Drop the output buffers the kernel keeps for reuse; returns the bytes of those that were
    idle, which this frees (outputs still in use stay valid: they hold their own reference)."""
    with _POOL_LOCK:
        idle = sum(_POOL[i].nbytes for i in range(len(_POOL)) if _idle(_POOL[i]))
        _POOL.clear()
    return idle


def _guide(cdf: np.ndarray) -> np.ndarray:
    return np.searchsorted(cdf, np.arange(_GUIDE) / _GUIDE, side="left").clip(0, cdf.size - 1).astype(np.int32)


_DARK_TABLES: dict[tuple[float, float], tuple[torch.Tensor, ...]] = {}


def _dark_tables(effect: Any) -> tuple[torch.Tensor, ...]:
    """The dark-spike gap and first-offset tables of ``effect`` (they depend on mu and sigma only)
    with their guide tables, cached: rebuilding them took ~1 ms of every MNIST-batch call. The
    kernel only reads them."""
    key = (float(effect.mu), float(effect.sigma))
    if key not in _DARK_TABLES:
        if len(_DARK_TABLES) >= 16:
            _DARK_TABLES.clear()
        k, cdf, first = (t.cpu().contiguous() for t in effect._tables(torch.device("cpu")))
        _DARK_TABLES[key] = (k, cdf, first, torch.from_numpy(_guide(cdf.numpy())),
                             torch.from_numpy(_guide(first.numpy())))
    return _DARK_TABLES[key]


class KernelStream:
    """Per-pixel state of one batch of streams, advanced by :meth:`run` (used by ``Simulator``).

    State (int64 / float64 [B * P]): the substep boundary S the current cycle's charge counts
    from and the charge q still needed from there (IF), or the next spike frame (Bernoulli
    static); cycles drawn; next dark spike and dark gaps drawn. A static drive that stays the
    same between calls continues the event walk untouched, so chunked calls equal one call bit
    for bit; a new drive first counts the charge up to the call's first frame.
    """

    def __init__(self, camera: Any, keys: torch.Tensor, P: int, threads: int | None = None,
                 isa: str | None = None, one_shot: bool = False):
        self.camera = camera
        self.B, self.P = int(keys.numel()), int(P)
        self.keys = keys.to(torch.int64).contiguous()
        n = self.B * self.P
        # the first call initialises every entry (init = 1); a one-shot stream (a single call,
        # e.g. simulate()) keeps no state, which spares 24-40 bytes per pixel of stores
        self.one_shot = bool(one_shot)
        self.S = self.q = self.cyc = None
        if not self.one_shot:
            self.S = _empty(n, np.int64)
            self.q = _empty(n, np.float64)
            self.cyc = _empty(n, np.int64)
        self.threads = threads
        self.isa = _isa_code(isa)
        self.isa_used: int | None = None
        self._started = False
        self._static_u: torch.Tensor | None = None  # the drive of the last static call
        self.keep, self.sigma, self.photons = cycle_numbers(camera)
        ds = camera.effect("dark_spikes")
        self._dark = None
        self.dnext = self.dcnt = None
        if ds is not None:
            self._dark = _dark_tables(ds)
            if not self.one_shot:
                self.dnext = _empty(n, np.int64)
                self.dcnt = _empty(n, np.int64)

    def run(self, n0: int, T: int, *, u: torch.Tensor | None = None, scale: torch.Tensor | None = None,
            offset: torch.Tensor | None = None, factor: torch.Tensor | None = None,
            lum: torch.Tensor | None = None, drive_gain: float | None = None,
            packed: bool = False) -> torch.Tensor:
        """Frames [n0, n0 + T): bool [B, T, P] or (``packed``) uint8 [B, T, ceil(P / 8)].

        Either ``u`` (static drive, float32 [B * P] in [0, 1]), or ``lum`` (float32 [B * P] in
        [0, 1]) and ``drive_gain`` (Eq. 6's drive at G = 1, spikes/frame) for the static drive
        ``u = clamp(lum * drive_gain, 0, 1)`` of a camera without scene or pixel effects -- the
        first call computes it in the kernel's threads, which spares two passes over the batch
        (``Camera.drive`` then ``clamp_``: the same float32 bits) -- or the per-frame drive
        ``u_t = clamp(scale[:, t] * factor[t] + offset, 0, 1)`` with ``scale`` float32 [B, T, P]
        (any strides over B and T, pixels contiguous), ``offset`` float32 [B, P] (same) and
        ``factor`` float32 [T] or None.
        """
        t_enter = time.perf_counter()
        if self.one_shot and self._started:
            raise RuntimeError("kernel: a one-shot stream kept no state; a continued stream needs "
                               "KernelStream(..., one_shot=False)")
        cam = self.camera
        B, P = self.B, self.P
        bern = cam.base == "bernoulli"
        prm = _Params(B=B, P=P, T=T, n0=n0, K=int(cam.sensor.substeps), packed=int(packed),
                      init=int(not self._started), init_uniform=int(cam.init == "uniform-potential"),
                      keep=self.keep, sigma=self.sigma, photons=self.photons,
                      keys=self.keys.data_ptr(), S=_ptr(self.S), q=_ptr(self.q), cyc=_ptr(self.cyc))
        for name, sid in STREAMS.items():
            setattr(prm, "id_" + name, sid)
        prm.first_frame = int(not bern and cam.init == "random-first-frame" and n0 == 0 and not self._started)
        if prm.first_frame:
            prm.first_frame_gain = float(cam.drive(torch.tensor(1.0)).item())
        keep_alive = []
        if lum is not None:
            if u is not None or drive_gain is None:
                raise ValueError("kernel: give either u, or lum with drive_gain")
            lum = lum.reshape(-1).to(torch.float32).contiguous()
            if lum.numel() != B * P:
                raise ValueError(f"kernel: lum has {lum.numel()} values, expected B * P = {B * P}")
            if self._started:  # a later call compares its drive with the last one's: compute it here
                u = (lum * drive_gain).clamp_(0.0, 1.0)
            else:
                u = _empty(B * P, np.float32)  # the kernel writes the drive here
                prm.lum, prm.drive_gain = lum.data_ptr(), float(drive_gain)
                keep_alive.append(lum)
        if u is not None:
            u = u.reshape(-1).to(torch.float32).contiguous()
            same = self._static_u is not None and (self._static_u is u or torch.equal(self._static_u, u))
            prm.mode = _MODE_BERN_STATIC if bern else _MODE_STATIC
            prm.u = u.data_ptr()
            if bern:
                prm.redraw = int(not same)
            elif not same and self._static_u is not None:
                prm.prev_u = self._static_u.data_ptr()
            keep_alive.append(self._static_u)
            self._static_u = u
        else:
            prm.mode = _MODE_BERN_FRAMES if bern else _MODE_FRAMES
            for name, t in (("scale", scale), ("offset", offset)):
                if t.dtype != torch.float32 or t.stride(-1) != 1:
                    raise ValueError(f"kernel: {name} must be float32 with contiguous pixels")
            prm.scale, prm.scale_bs, prm.scale_ts = scale.data_ptr(), scale.stride(0), scale.stride(1)
            prm.offset, prm.offset_bs = offset.data_ptr(), offset.stride(0)
            if factor is not None:
                factor = factor.to(torch.float32).contiguous()
                prm.factor = factor.data_ptr()
            if self._static_u is not None and not bern:
                prm.prev_u = self._static_u.data_ptr()
            keep_alive.append(self._static_u)
            self._static_u = None
        if self._dark is not None:
            k, cdf, first, g, gf = self._dark
            prm.n_dark, prm.n_guide = k.numel(), _GUIDE
            prm.dark_k, prm.dark_cdf, prm.dark_first_cdf = k.data_ptr(), cdf.data_ptr(), first.data_ptr()
            prm.dark_guide, prm.dark_first_guide = g.data_ptr(), gf.data_ptr()
            prm.dnext, prm.dcnt = _ptr(self.dnext), _ptr(self.dcnt)
        width = (P + 7) // 8 if packed else P
        out = _output((B, T, width), np.uint8 if packed else np.bool_)
        prm.out = out.data_ptr()
        # a tile's output (T rows of its pixels, ~256 KiB) stays in L2 while its pixels are walked
        per_pixel = T / 8 if packed else T
        prm.tile = int(min(16384, max(64, (262144 / per_pixel) // 64 * 64)))
        threads = self.threads or default_threads()
        # below ~1e5 pixel-frames a second thread costs more to start than it saves
        if B * P * T < 100_000:
            threads = 1
        timing = np.zeros(5, dtype=np.int64) if _PROFILE is not None else None
        if timing is not None:
            prm.timing = timing.ctypes.data
        t_call = time.perf_counter()
        rc = _lib().ssk_run(ctypes.byref(prm), int(threads), self.isa)
        t_back = time.perf_counter()
        if rc < 0:
            raise RuntimeError({-1: "kernel: the requested instruction set (SPIKINGSIM_KERNEL_ISA) is not "
                                    "available on this CPU",
                                -2: "kernel: invalid parameters", -3: "kernel: threads did not start"}.get(rc, str(rc)))
        self.isa_used = rc
        self._started = True
        if timing is not None:
            ns = [float(v) * 1e-9 for v in timing]
            _PROFILE.append(dict(before=t_call - t_enter, ctypes=(t_back - t_call) - ns[0], wall=ns[0],
                                 threads_start=ns[1], zero=ns[2], walk=ns[3], wait=ns[4], threads=int(threads),
                                 after=time.perf_counter() - t_back, pixel_frames=B * P * T))
        return out


# ---- the samplers alone (tests, benchmarks) -------------------------------------------------

def budgets(stream_seed: int, first: int, n: int, *, sigma: float = 0.0, photons: float = 0.0,
            isa: str | None = None) -> np.ndarray:
    """Budgets of cycles ``first .. first + n - 1`` of a cycle stream with seed ``stream_seed``
    (a uint64 as Python int), float64 [n]: exactly what the kernel draws."""
    prm = _Params(sigma=float(sigma), photons=float(photons))
    out = np.empty(int(n), dtype=np.float64)
    rc = _lib().ssk_budgets(ctypes.byref(prm), stream_seed & ((1 << 64) - 1), int(first), int(n),
                            out.ctypes.data, _isa_code(isa))
    if rc < 0:
        raise RuntimeError("kernel: the requested instruction set is not available")
    return out


def normals(stream_seed: int, n: int, isa: str | None = None) -> np.ndarray:
    """Ziggurat normals of events 0 .. n - 1 of a stream, float64 [n]."""
    out = np.empty(int(n), dtype=np.float64)
    if _lib().ssk_normals(stream_seed & ((1 << 64) - 1), int(n), out.ctypes.data, _isa_code(isa)) < 0:
        raise RuntimeError("kernel: the requested instruction set is not available")
    return out


def zig_tables() -> tuple[np.ndarray, np.ndarray]:
    """The kernel's ziggurat tables (X [129], f(X) [129])."""
    zx, zf = np.empty(129), np.empty(129)
    _lib().ssk_zig_tables(zx.ctypes.data, zf.ctypes.data)
    return zx, zf


def splitmix64(x: int) -> int:
    """The kernel's ``mix`` of a uint64 (as Python int)."""
    return int(_lib().ssk_splitmix64(x & ((1 << 64) - 1)))


__all__ = ["RNG_VERSION", "STREAMS", "FUSED_EFFECTS", "KernelStream", "available", "unsupported", "profile",
           "default_threads", "compiled_threads", "has_avx2", "budgets", "normals", "zig_tables", "splitmix64"]
