"""Videos as luminance over time: frames with timestamps, interpolated to the camera's readout clock.

A spiking camera reads out every Tr = 25 µs, a video gives a frame every 1/fps (33 ms at 30 fps),
so each readout frame needs the luminance *between* two video frames. :class:`VideoFrames` reads a
folder of images or a video file (OpenCV) as ``(timestamp_s, luminance [H, W])`` pairs;
:func:`interpolate_luminance` turns any such sequence into bounded-memory chunks
``[n, H, W]`` of per-readout-frame luminance, linearly interpolated in time, ready for the
engine's stream API (``spikingsim.simulation.engine.Simulator.run(chunk[None], ...)``), whose state then
carries across video frames and chunks.

Luminance is BT.601 luma ``Y = 0.299 R + 0.587 G + 0.114 B`` in ``[0, 1]``, as everywhere in
spikingsim (:func:`spikingsim.data.datasets.image_to_luminance`).
"""
from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spikingsim.data.datasets import _check_size, _resize, image_to_luminance

__all__ = ["IMAGE_EXTENSIONS", "TIMESTAMP_FILES", "VideoFrames", "interpolate_luminance", "read_timestamps",
           "simulate_video"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm", ".exr")
#: Names looked for in an image folder when neither ``timestamps`` nor ``fps`` is given.
TIMESTAMP_FILES = ("timestamps.txt", "timestamps.csv", "times.txt", "times.csv")
# Chunks of interpolated luminance stay under this many bytes unless chunk_frames says otherwise.
_CHUNK_BYTES = 64 * 2**20


def _natural_key(name: str) -> list:
    # frame_2.png before frame_10.png: exporters do not always zero-pad.
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def _check_positive(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    return v


def _check_times(times: Sequence[float], name: str) -> list[float]:
    out = []
    for i, t in enumerate(times):
        try:
            v = float(t)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: entry {i} is not a number, got {t!r}") from None
        if not math.isfinite(v):
            raise ValueError(f"{name}: entry {i} is not finite, got {t!r}")
        if out and v <= out[-1]:
            raise ValueError(f"{name}: times must strictly increase, got {out[-1]!r} then {v!r} at entry {i}")
        out.append(v)
    return out


def read_timestamps(path: str | os.PathLike, names: Sequence[str] | None = None,
                    time_unit_s: float = 1.0) -> list[float]:
    """Read frame times from a text/CSV file, in seconds.

    Format: one frame per line, either ``time`` alone or ``name<sep>time`` / ``time<sep>name``
    (``sep`` a comma, semicolon, tab or spaces) where ``name`` is an image file name; blank lines,
    ``#`` comments and one non-numeric header line are skipped. With names, the times are matched
    to ``names`` by name; without, line ``i`` is frame ``i``.

    Args:
        path: the file.
        names: image file names in frame order (to match named lines and to check the count).
        time_unit_s: seconds per unit in the file (``1e-9`` for nanosecond stamps, as ESIM writes).

    Returns:
        strictly increasing times in seconds, one per frame.

    Raises:
        ValueError: unparsable line, several numbers on a line, unknown or missing names, count
            different from ``len(names)``, times not strictly increasing.

    Example:
        >>> read_timestamps("frames/timestamps.txt", ["a.png", "b.png"])   # doctest: +SKIP
        [0.0, 0.04]
    """
    unit = _check_positive(time_unit_s, "time_unit_s")
    p = Path(path)
    known = set(names) if names is not None else set()
    plain: list[float] = []
    named: dict[str, float] = {}
    seen_data = False
    for lineno, line in enumerate(p.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f.strip() for f in re.split(r"[,;\t ]+", line) if f.strip()]
        nums, words = [], []
        for f in fields:
            try:
                nums.append(float(f))
            except ValueError:
                words.append(f)
        if not nums and not seen_data:
            continue  # a header line such as "filename,timestamp"
        seen_data = True
        if len(nums) != 1:
            raise ValueError(f"path: {p} line {lineno}: expected one time (optionally with a file name), got {line!r}")
        if words:
            # "frames/f1.png" in the file may name the image "f1.png" of the folder.
            keys = [w if w in known else Path(w).name for w in words]
            key = next((k for k in keys if k in known), None)
            if key is None:
                raise ValueError(f"path: {p} line {lineno}: {words[0]!r} is not one of the images")
            if key in named:
                raise ValueError(f"path: {p} line {lineno}: a second time for {key!r}")
            named[key] = nums[0] * unit
        else:
            plain.append(nums[0] * unit)
    if named and plain:
        raise ValueError(f"path: {p} mixes lines with and without file names")
    if named:
        missing = [n for n in names if n not in named]
        if missing:
            raise ValueError(f"path: {p} has no time for {len(missing)} image(s), first {missing[0]!r}")
        times = [named[n] for n in names]
    else:
        times = plain
        if names is not None and len(times) != len(names):
            raise ValueError(f"path: {p} has {len(times)} times for {len(names)} images")
    return _check_times(times, f"times in {p}")


def _bgr_to_luminance(frame: np.ndarray) -> torch.Tensor:
    """OpenCV image (gray, BGR or BGRA; uint8, uint16 or float) -> float32 [H, W]."""
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        frame = frame[..., [2, 1, 0]]  # BGR(A) -> RGB, alpha dropped
    return image_to_luminance(np.ascontiguousarray(frame))[0]


class VideoFrames:
    """A video as an iterable of ``(timestamp_s: float, luminance: float32 [H, W] in [0, 1])``.

    Sources:
        * a **folder of images** (extensions :data:`IMAGE_EXTENSIONS`), in natural sort order of
          their names (``f2.png`` before ``f10.png``). Times: ``timestamps`` if given, else
          ``fps`` (frame ``i`` at ``i / fps``), else a :data:`TIMESTAMP_FILES` file in the folder
          (see :func:`read_timestamps`). 8- and 16-bit, gray, BGR and BGRA files are read as is.
        * a **video file** read with OpenCV. Times: ``timestamps`` if given, else ``fps``, else
          each frame's ``CAP_PROP_POS_MSEC`` (its presentation time; variable frame rate works);
          where the backend reports a time that does not increase, the frame is put
          ``1 / CAP_PROP_FPS`` after the previous one.

    Iterating opens the source afresh, so the object can be iterated many times; only one frame
    is in memory at a time.

    Args:
        path: folder or video file.
        fps: frames per second (frame ``i`` at ``i / fps`` seconds).
        timestamps: per-frame times (sequence, in ``time_unit_s``), or a path to a timestamps file.
        size: optional output ``(H, W)`` (or one int): antialiased bilinear resize.
        time_unit_s: unit of ``timestamps`` and of a timestamps file, in seconds.

    Attributes:
        frame_count: number of frames (exact for folders, OpenCV's estimate for video files).
        source: provenance string.

    Raises:
        ValueError: missing path, no images, an unreadable image or video, no way to time a
            folder's frames, bad ``fps``/``timestamps``/``size``, frames of different sizes,
            a ``timestamps`` count that differs from the frame count (for video files: raised when
            iteration reaches the mismatch).

    Example:
        >>> for t, lum in VideoFrames("clip.avi"):                  # doctest: +SKIP
        ...     print(t, lum.shape)
        0.0 torch.Size([240, 320])
    """

    def __init__(self, path: str | os.PathLike, *, fps: float | None = None,
                 timestamps: Sequence[float] | str | os.PathLike | None = None, size: Any = None,
                 time_unit_s: float = 1.0) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise ValueError(f"path: {self.path} does not exist")
        self.size = _check_size(size)
        self.fps = None if fps is None else _check_positive(fps, "fps")
        unit = _check_positive(time_unit_s, "time_unit_s")
        self._times: list[float] | None = None
        self.is_folder = self.path.is_dir()
        if self.is_folder:
            self.files = sorted((p for p in self.path.iterdir()
                                 if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
                                key=lambda p: _natural_key(p.name))
            if not self.files:
                raise ValueError(f"path: no images ({', '.join(IMAGE_EXTENSIONS)}) in {self.path}")
            names = [p.name for p in self.files]
            if timestamps is not None:
                self._times = self._given_times(timestamps, names, unit)
                how = "timestamps"
            elif self.fps is not None:
                how = f"{self.fps:g} fps"
            else:
                tsfile = next((self.path / n for n in TIMESTAMP_FILES if (self.path / n).is_file()), None)
                if tsfile is None:
                    raise ValueError(f"fps: a folder of images needs fps=..., timestamps=..., or one of "
                                     f"{', '.join(TIMESTAMP_FILES)} in {self.path}; got none")
                self._times = read_timestamps(tsfile, names, unit)
                how = tsfile.name
            self.frame_count: int | None = len(self.files)
            self.source = f"image folder {self.path} ({len(self.files)} frames, times from {how})"
        else:
            import cv2
            cap = cv2.VideoCapture(str(self.path))
            try:
                if not cap.isOpened():
                    raise ValueError(f"path: OpenCV cannot open {self.path} as a video")
                n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
                self._native_fps = float(cap.get(cv2.CAP_PROP_FPS))
            finally:
                cap.release()
            self.frame_count = n if n > 0 else None
            if timestamps is not None:
                self._times = self._given_times(timestamps, None, unit)
                how = "timestamps"
            elif self.fps is not None:
                how = f"{self.fps:g} fps"
            else:
                how = "CAP_PROP_POS_MSEC"
            self.source = f"video {self.path} ({how})"

    @staticmethod
    def _given_times(timestamps: Any, names: list[str] | None, unit: float) -> list[float]:
        if isinstance(timestamps, (str, os.PathLike)):
            return read_timestamps(timestamps, names, unit)
        try:
            values = [float(t) * unit for t in timestamps]
        except (TypeError, ValueError):
            raise ValueError(f"timestamps: expected numbers (or a file path), got {timestamps!r:.80}") from None
        times = _check_times(values, "timestamps")
        if names is not None and len(times) != len(names):
            raise ValueError(f"timestamps: {len(times)} times for {len(names)} images")
        return times

    def _time(self, i: int) -> float | None:
        if self._times is not None:
            if i >= len(self._times):
                raise ValueError(f"timestamps: {len(self._times)} times given but {self.path} has more frames")
            return self._times[i]
        if self.fps is not None:
            return i / self.fps
        return None

    def _finish(self, frame: np.ndarray, where: Any, shape: list) -> torch.Tensor:
        try:
            lum = _resize(_bgr_to_luminance(frame), self.size)
        except ValueError as e:
            raise ValueError(f"path: frame {where}: {e}") from None
        if shape and tuple(lum.shape) != shape[0]:
            raise ValueError(f"path: frame {where} is {tuple(lum.shape)}, earlier frames were {shape[0]} "
                             "(pass size=(H, W) to resize them all)")
        shape[:] = [tuple(lum.shape)]
        return lum

    def __iter__(self) -> Iterator[tuple[float, torch.Tensor]]:
        import cv2
        shape: list = []
        if self.is_folder:
            for i, p in enumerate(self.files):
                frame = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if frame is None:
                    raise ValueError(f"path: OpenCV cannot read image {p}")
                yield self._time(i), self._finish(frame, p.name, shape)
            return
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise ValueError(f"path: OpenCV cannot open {self.path} as a video")
        try:
            i, prev = 0, None
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                t = self._time(i)
                if t is None:
                    pos = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                    if prev is None:
                        t = pos if math.isfinite(pos) and pos >= 0 else 0.0
                    elif math.isfinite(pos) and pos > prev:
                        t = pos
                    elif self._native_fps > 0:
                        t = prev + 1.0 / self._native_fps
                    else:
                        raise ValueError(f"fps: {self.path} reports neither frame times nor a frame rate; "
                                         "pass fps=... or timestamps=...")
                prev = t
                yield t, self._finish(frame, i, shape)
                i += 1
        finally:
            cap.release()
        if i == 0:
            raise ValueError(f"path: {self.path} has no decodable frames")
        if self._times is not None and i != len(self._times):
            raise ValueError(f"timestamps: {len(self._times)} times given but {self.path} has {i} frames")

    def __repr__(self) -> str:
        return f"VideoFrames({str(self.path)!r}, frames={self.frame_count}, size={self.size})"


def _as_frame(item: Any, index: int) -> tuple[float, torch.Tensor]:
    if not isinstance(item, (tuple, list)) or len(item) != 2:
        raise ValueError(f"video: item {index} must be (timestamp_s, luminance), got {type(item).__name__}")
    t, img = item
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise ValueError(f"video: item {index} timestamp is not a number, got {t!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"video: item {index} timestamp is not finite, got {t!r}")
    if isinstance(img, torch.Tensor) and img.ndim == 2 and img.is_floating_point():
        lum = img.to(torch.float32)
        if not bool(torch.isfinite(lum).all()) or float(lum.min()) < 0 or float(lum.max()) > 1:
            raise ValueError(f"video: item {index} luminance must be finite and in [0, 1]")
    else:
        try:
            lum = image_to_luminance(img)[0]
        except ValueError as e:
            raise ValueError(f"video: item {index}: {e}") from None
    return t, lum


def interpolate_luminance(video: Iterable[tuple[float, Any]], frame_period_s: float = 25e-6,
                          t0: float | None = None, *, frames: int | None = None,
                          chunk_frames: int | None = None, align: str = "center",
                          device: torch.device | str | None = None) -> Iterator[torch.Tensor]:
    """Luminance seen by each readout frame, linearly interpolated between video frames.

    Readout frame ``k`` integrates over ``[t0 + k·Tr, t0 + (k+1)·Tr)`` (``Tr = frame_period_s``)
    and is given the luminance at its sample time ``s_k``: the window centre
    ``t0 + (k + 1/2)·Tr`` (``align="center"``, the default: for luminance linear in time it is the
    window's mean, which is what the pixel integrates) or its start ``t0 + k·Tr``
    (``align="start"``). Between video frames ``(t_a, A)`` and ``(t_b, B)`` with
    ``t_a <= s_k < t_b``: ``G_k = A + w (B - A)``, ``w = (s_k - t_a) / (t_b - t_a)`` (``torch.lerp``).
    Sample times before the first video frame or after the last hold that frame's luminance.

    Frames run from ``k = 0`` while the window starts before the last video timestamp, i.e.
    ``ceil((t_last - t0) / Tr)`` of them, unless ``frames`` fixes the count (the last video frame
    is then held as long as needed, and a longer video is not read past what is needed). Times
    are computed as ``t0 + (k + offset)·Tr`` in float64, so they do not drift over long videos.

    Memory is bounded: two video frames and one chunk at a time; the input is consumed lazily.

    Args:
        video: iterable of ``(timestamp_s, image)`` with strictly increasing timestamps, e.g. a
            :class:`VideoFrames`; images float ``[H, W]`` in ``[0, 1]`` or anything
            :func:`spikingsim.data.datasets.image_to_luminance` takes.
        frame_period_s: readout period Tr in seconds (25 µs for the Vidar camera).
        t0: time of readout frame 0's window start, in seconds; default the first timestamp.
        frames: total readout frames to produce; default: up to the last video frame.
        chunk_frames: readout frames per yielded chunk (the last may be shorter); default keeps a
            chunk under 64 MiB (``2**24 // (H·W)`` frames).
        align: ``"center"`` or ``"start"``, see above.
        device: where the chunks live; default the first frame's device.

    Yields:
        float32 ``[n, H, W]`` in ``[0, 1]``, consecutive readout frames; concatenated, they do not
        depend on ``chunk_frames``. Feed each to the engine as ``sim.run(chunk[None], ...)``.

    Raises:
        ValueError: empty ``video``, non-increasing or non-finite timestamps, frames of different
            shapes or bad luminance (the message names the item), bad ``frame_period_s``, ``t0``,
            ``frames``, ``chunk_frames`` or ``align``.

    Example:
        >>> video = [(0.0, torch.zeros(2, 2)), (1e-4, torch.ones(2, 2))]
        >>> chunk = next(interpolate_luminance(video, 25e-6, align="start"))
        >>> chunk.shape, chunk[:, 0, 0].tolist()
        (torch.Size([4, 2, 2]), [0.0, 0.25, 0.5, 0.75])
    """
    tr = _check_positive(frame_period_s, "frame_period_s")
    if align not in ("center", "start"):
        raise ValueError(f"align: expected 'center' or 'start', got {align!r}")
    offset = 0.5 if align == "center" else 0.0
    if frames is not None and (not isinstance(frames, (int, np.integer)) or isinstance(frames, bool)
                               or frames < 0):
        raise ValueError(f"frames: expected None or a non-negative int, got {frames!r}")
    if chunk_frames is not None and (not isinstance(chunk_frames, (int, np.integer))
                                     or isinstance(chunk_frames, bool) or chunk_frames < 1):
        raise ValueError(f"chunk_frames: expected None or a positive int, got {chunk_frames!r}")
    if t0 is not None:
        try:
            t0 = float(t0)
        except (TypeError, ValueError):
            raise ValueError(f"t0: expected a time in seconds, got {t0!r}") from None
        if not math.isfinite(t0):
            raise ValueError(f"t0: expected a finite time in seconds, got {t0!r}")
    return _interpolate(iter(video), tr, t0, frames, chunk_frames, offset, device)


def _interpolate(it: Iterator, tr: float, t0: float | None, frames: int | None,
                 chunk_frames: int | None, offset: float, device: Any) -> Iterator[torch.Tensor]:
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("video: empty; need at least one (timestamp_s, image)") from None
    ta, a = _as_frame(first, 0)
    dev = torch.device(device) if device is not None else a.device
    a = a.to(dev)
    hw = tuple(a.shape)
    start = ta if t0 is None else t0
    per_chunk = int(chunk_frames) if chunk_frames is not None else max(1, (_CHUNK_BYTES // 4) // (hw[0] * hw[1]))
    limit = int(frames) if frames is not None else None

    def first_at_or_after(t: float, k_from: int, off: float = offset) -> int:
        """Smallest k >= k_from with start + (k + off)·tr >= t, decided by that very float
        expression (not by a division that may round the other way at a boundary)."""
        def time(j: int) -> float:
            return start + (j + off) * tr
        k = max(k_from, math.ceil((t - start) / tr - off))
        while k > k_from and time(k - 1) >= t:
            k -= 1
        while time(k) < t:
            k += 1
        return k

    buf = torch.empty((per_chunk, *hw), dtype=torch.float32, device=dev)
    filled = 0
    k = 0  # next readout frame to produce

    def emit(k_end: int, seg: tuple | None) -> Iterator[torch.Tensor]:
        """Fill readout frames [k, k_end) from a segment ((ta, A), (tb, B)) or by holding seg=None's frame."""
        nonlocal k, filled, buf
        while k < k_end:
            n = min(k_end - k, per_chunk - filled)
            out = buf[filled:filled + n]
            if seg is None:
                out.copy_(hold.expand(n, *hw))
            else:
                (sa, fa), (sb, fb) = seg
                s = start + (torch.arange(k, k + n, dtype=torch.float64) + offset) * tr
                w = ((s - sa) / (sb - sa)).clamp_(0.0, 1.0).to(device=dev, dtype=torch.float32)
                torch.lerp(fa.expand(n, *hw), fb.expand(n, *hw), w.view(n, 1, 1), out=out)
            k += n
            filled += n
            if filled == per_chunk:
                yield buf
                buf = torch.empty((per_chunk, *hw), dtype=torch.float32, device=dev)
                filled = 0

    def cap(k_end: int) -> int:
        return k_end if limit is None else min(k_end, limit)

    # Readout frames sampled before the first video frame see it unchanged.
    hold = a
    yield from emit(cap(first_at_or_after(ta, 0)), None)
    index = 1
    while limit is None or k < limit:  # stop reading the video once `frames` are made
        try:
            item = next(it)
        except StopIteration:
            break
        tb, b = _as_frame(item, index)
        if tb <= ta:
            raise ValueError(f"video: timestamps must strictly increase, got {ta!r} then {tb!r} at item {index}")
        if tuple(b.shape) != hw:
            raise ValueError(f"video: item {index} has shape {tuple(b.shape)}, item 0 had {hw}")
        b = b.to(dev)
        yield from emit(cap(first_at_or_after(tb, k)), ((ta, a), (tb, b)))
        ta, a = tb, b
        index += 1
    # After the last video frame: hold it, up to `frames` or while windows start before t_last.
    hold = a
    k_end = limit if limit is not None else max(k, first_at_or_after(ta, 0, 0.0))
    yield from emit(k_end, None)
    if filled:
        yield buf[:filled]


def simulate_video(video: Iterable[tuple[float, Any]], model: Any = "spikingsim", *, seed: int | None = None,
                   t0: float | None = None, frames: int | None = None, chunk_frames: int | None = None,
                   align: str = "center", device: torch.device | str | None = None,
                   config: dict | None = None, index: int = 0) -> Iterator[torch.Tensor]:
    """Spikes of a video, streamed: :func:`interpolate_luminance` fed to one engine ``Simulator``.

    The simulator's state (membrane potential, dark-spike clocks, ...) carries across video frames
    and chunks, so the concatenated output is the same whatever ``chunk_frames`` is. The readout
    period is the camera's ``frame_period_s``.

    Args:
        video: ``(timestamp_s, image)`` pairs, e.g. a :class:`VideoFrames`.
        model: camera preset name, YAML path or Camera (see ``spikingsim.simulate``).
        seed: int seed of the sample's random stream.
        t0, frames, chunk_frames, align, device: as in :func:`interpolate_luminance` (``frames``:
            the number of readout frames, as everywhere in the API).
        config: overrides merged into the camera preset.
        index: the sample index of this video (its random stream is a function of ``(seed, index)``).

    Yields:
        torch.bool ``[n, 1, H, W]`` spikes of consecutive readout frames.

    Raises:
        ValueError: as :func:`interpolate_luminance` and the engine.

    Example:
        >>> spikes = torch.cat(list(simulate_video(VideoFrames("clip.avi"), seed=0)))  # doctest: +SKIP
        >>> spikes.shape                                                               # doctest: +SKIP
        torch.Size([13334, 1, 240, 320])
    """
    from spikingsim.simulation.engine import Simulator
    sim = Simulator(model, seed=seed, index=torch.tensor([int(index)]), device=device, config=config)
    for chunk in interpolate_luminance(video, sim.camera.frame_period_s, t0, frames=frames,
                                       chunk_frames=chunk_frames, align=align, device=device):
        yield sim.run(chunk.unsqueeze(0))[0]
