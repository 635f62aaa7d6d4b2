"""Intensity reconstruction from spike streams: TFW, TFI and TFP, plus image/video writers.

A Vidar pixel integrates light and fires when its charge crosses a threshold, so its firing rate
(spikes per readout frame) is proportional to brightness below saturation (paper Eq. 6), and
each of the three classic reconstructions (Zhu et al., the paper's ref. [17]) estimates that
rate:

- TFW, texture from window: spikes in a window / frames in it (the paper's choice, Sec. IV-A).
- TFI, texture from interval: 1 / the inter-spike interval around each time.
- TFP, texture from playback: spike count over a sliding window / window length.

All reconstructions are in spikes per frame, in [0, 1] (1 = saturation, one spike each frame);
a camera model's ``luminance_for_rate`` maps them back to a luminance G.

Conventions: spikes are ``torch.bool`` or 0/1 integers (numpy arrays accepted), laid out
``[..., T, H, W]`` or ``[..., T, 1, H, W]``; in an input with four or more dims a size-1 axis at
position -3 is read as the channel axis. Outputs drop that channel axis, are float32 and stay on
the input's device. Windows count readout frames (Tr = 25 µs; 1 ms = 40 frames).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch

from spikingsim.formats.atomic import atomic_write
from spikingsim.analysis.metrics import _as_tensor, _check_spikes, _spike_counts, _trains

__all__ = [
    "tfw",
    "tfi",
    "tfp",
    "reconstruct",
    "METHODS",
    "to_uint8",
    "save_png",
    "save_video",
    "write_reconstruction",
]

METHODS = ("tfw", "tfi", "tfp")
_VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG"}


def _check_window(window, T: int, name: str = "window") -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        raise ValueError(f"{name} must be an int number of frames, got {window!r}")
    if not 1 <= window <= T:
        raise ValueError(f"{name} must be between 1 and the stream's {T} frames, got {window}")
    return int(window)


def tfw(spikes, window: int | None = None, *, drop_last: bool = False) -> torch.Tensor:
    """Texture from window: spike count / frame count, per pixel (paper Sec. IV-A: n / N).

    Without ``window`` the whole stream is one window. With ``window = w`` frames the stream is
    cut into consecutive, non-overlapping windows of w frames and each gives one image (use
    :func:`tfp` for a window sliding one frame at a time).

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        window: frames per window, 1..T; default the whole stream.
        drop_last: with ``window``, drop a last incomplete window instead of raising.

    Returns:
        float32 rates in spikes/frame: ``[..., H, W]`` without ``window``, else
        ``[..., T // window, H, W]``; on the input's device.

    Raises:
        ValueError: bad spikes; ``window`` not an int in 1..T; T not a multiple of ``window``
            without ``drop_last``.

    Example:
        >>> s = torch.zeros(100, 2, 2, dtype=torch.bool); s[::4] = True   # period 4 frames
        >>> tfw(s)[0, 0].item(), tuple(tfw(s, 20).shape)
        (0.25, (5, 2, 2))
    """
    x = _check_spikes(spikes, "spikes")
    T = x.shape[-3]
    if window is None:
        return _spike_counts(x).to(torch.float32) / T
    w = _check_window(window, T)
    n = T // w
    if n * w != T and not drop_last:
        raise ValueError(f"window ({w} frames) must divide the stream's {T} frames, or pass drop_last=True")
    x = x.narrow(-3, 0, n * w)
    blocks = x.reshape(*x.shape[:-3], n, w, *x.shape[-2:])
    return _spike_counts(blocks).to(torch.float32) / w


def tfi(spikes, *, edges: str = "nearest") -> torch.Tensor:
    """Texture from interval: at each frame, 1 / the ISI of the interval containing it.

    With a pixel's spikes at frames s_0 < s_1 < ... < s_{n-1}, frame t in [s_i, s_{i+1}) gets
    ``1 / (s_{i+1} - s_i)`` spikes/frame (a spike frame starts the interval that follows it).
    Before the first and from the last spike on there is no complete interval:

    - ``edges="nearest"`` (default): use the nearest complete interval (the first, resp. last);
    - ``edges="zero"``: output 0 there.

    A pixel with fewer than two spikes has no interval at all and gives 0 everywhere.

    Vectorised without a loop: the output is piecewise constant between spikes, so it is one
    ``repeat_interleave`` of per-segment values over the flat spike list. The memory layout
    follows the input: a contiguous (T-major) input gives a contiguous result; any other input
    (e.g. an H x W x T recording viewed as [T, H, W]) gives a ``[..., T, H, W]`` view of
    pixel-major memory, which saves a 4-byte-per-pixel-frame transpose.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        edges: ``"nearest"`` or ``"zero"``.

    Returns:
        float32 ``[..., T, H, W]`` in spikes/frame, on the input's device.

    Raises:
        ValueError: bad spikes or unknown ``edges``.

    Example:
        >>> s = torch.zeros(12, 1, 1, dtype=torch.bool); s[[2, 5, 9]] = True   # ISIs 3 and 4
        >>> (tfi(s)[:, 0, 0] * 12).round().tolist()   # 12/3 = 4 until frame 4, then 12/4 = 3
        [4.0, 4.0, 4.0, 4.0, 4.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]
    """
    if edges not in ("nearest", "zero"):
        raise ValueError(f"edges must be 'nearest' or 'zero', got {edges!r}")
    x = _check_spikes(spikes, "spikes")
    T = x.shape[-3]
    tr = _trains(x)
    P, S, dev = math.prod(tr.shape), tr.times.numel(), x.device
    if S < 2:
        return torch.zeros(x.shape, dtype=torch.float32, device=dev)
    counts, first, times = tr.counts, tr.first, tr.times
    has = counts > 0
    is_last = torch.zeros(S, dtype=torch.bool, device=dev)
    is_last[(first + counts - 1)[has]] = True
    g = tr.gaps.to(torch.float32)
    # fwd[i]: rate of the interval that starts at spike i (0 for a pixel's last spike).
    fwd = torch.zeros(S, dtype=torch.float32, device=dev)
    fwd[:-1] = torch.where(tr.gaps > 0, 1.0 / g.clamp(min=1.0), torch.zeros_like(g))
    zero = torch.zeros((), dtype=torch.float32, device=dev)
    if edges == "nearest":
        # From the last spike on, repeat the pixel's last interval; it is the entry just before
        # the last spike when the pixel has at least two spikes.
        prev = torch.cat([fwd.new_zeros(1), fwd[:-1]])
        seg_val = torch.where(is_last, torch.where(counts[tr.pixel] >= 2, prev, zero), fwd)
        pre_val = torch.where(counts >= 2, fwd[first.clamp(max=S - 1)], zero)
    else:
        seg_val = fwd
        pre_val = torch.zeros(P, dtype=torch.float32, device=dev)
    nxt = torch.cat([times[1:], times.new_full((1,), T)])
    seg_len = torch.where(is_last, T - times, nxt - times).to(torch.int64)
    pre_len = torch.where(has, times[first.clamp(max=S - 1)].to(torch.int64), torch.full_like(first, T))
    # Interleave per pixel: [before first spike, from spike 0, from spike 1, ...]. Pixel p's
    # leading segment sits after the first[p] spike segments and p leading segments before it.
    vals = torch.empty(S + P, dtype=torch.float32, device=dev)
    lens = torch.empty(S + P, dtype=torch.int64, device=dev)
    pre_pos = first + torch.arange(P, device=dev)
    spk_pos = torch.arange(S, device=dev) + tr.pixel + 1
    vals[pre_pos], lens[pre_pos] = pre_val, pre_len
    vals[spk_pos], lens[spk_pos] = seg_val, seg_len
    flat = torch.repeat_interleave(vals, lens, output_size=P * T)
    out = flat.view(*tr.shape, T).movedim(-1, -3)
    return out.contiguous() if x.is_contiguous() else out


def tfp(spikes, window: int) -> torch.Tensor:
    """Texture from playback: spike count over a window sliding one frame at a time / window.

    Output frame t covers input frames t .. t + window - 1.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        window: window length in frames, 1..T.

    Returns:
        float32 ``[..., T - window + 1, H, W]`` in spikes/frame, contiguous, on the input's device.

    Raises:
        ValueError: bad spikes; ``window`` not an int in 1..T.

    Example:
        >>> s = torch.zeros(10, 1, 1, dtype=torch.bool); s[::2] = True
        >>> tfp(s, 4)[:, 0, 0].tolist()
        [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    """
    x = _check_spikes(spikes, "spikes")
    T = x.shape[-3]
    w = _check_window(window, T)
    u8 = x.view(torch.uint8) if x.dtype == torch.bool else x
    # A cumulative sum across frames runs ~3x faster on T-major memory (vectorised over pixels)
    # than along each pixel's train; float32 counts are exact below 2**24 frames.
    c = u8.contiguous().cumsum(-3, dtype=torch.float32)
    lead = c.narrow(-3, w - 1, T - w + 1)
    if w == T:
        return lead / w
    out = lead.clone()
    out.narrow(-3, 1, T - w).sub_(c.narrow(-3, 0, T - w))
    return out.div_(w)


def reconstruct(spikes, method: str = "tfw", window: int | None = None) -> torch.Tensor:
    """Dispatch to :func:`tfw`, :func:`tfi` or :func:`tfp`.

    Args:
        spikes: bool/uint8 ``[..., T, H, W]`` or ``[..., T, 1, H, W]``.
        method: ``"tfw"`` (window optional), ``"tfi"`` (no window) or ``"tfp"`` (window required).
        window: window length in frames.

    Returns:
        float32 rates in spikes/frame; shape as the chosen method's.

    Raises:
        ValueError: unknown method, ``window`` given to tfi or missing for tfp, or as the method.

    Example:
        >>> s = torch.zeros(8, 2, 2, dtype=torch.bool); s[::2] = True
        >>> reconstruct(s, "tfp", 4).shape
        torch.Size([5, 2, 2])
    """
    if method == "tfw":
        return tfw(spikes, window)
    if method == "tfi":
        if window is not None:
            raise ValueError(f"window is not used by method 'tfi', got window={window!r}")
        return tfi(spikes)
    if method == "tfp":
        if window is None:
            raise ValueError("window is required for method 'tfp' (frames), got None")
        return tfp(spikes, window)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


# --------------------------------------------------------------------------------------------
# writers
# --------------------------------------------------------------------------------------------

def to_uint8(image, *, percentiles: tuple[float, float] | None = None) -> np.ndarray:
    """Map rates/intensities to uint8 grey levels (a CPU numpy array, same shape).

    Without ``percentiles`` values are read as [0, 1] (spikes/frame: 1 = saturation), clipped
    and scaled to 0..255. With ``percentiles=(lo, hi)`` the lo-th and hi-th percentiles of all
    values map to 0 and 255 (a contrast stretch: real scenes rarely use the full rate range);
    if they coincide the plain [0, 1] mapping is used. uint8 input is returned unchanged.

    Args:
        image: float tensor/array of any shape (no NaN), or uint8.
        percentiles: optional ``(lo, hi)`` with ``0 <= lo < hi <= 100``.

    Returns:
        uint8 numpy array of the input's shape.

    Raises:
        ValueError: NaN values, non-numeric input, bad ``percentiles``.

    Example:
        >>> to_uint8(torch.tensor([0.0, 0.5, 1.0, 2.0])).tolist()
        [0, 128, 255, 255]
    """
    t = _as_tensor(image, "image")
    if t.dtype == torch.uint8:
        return t.cpu().numpy()
    if t.dtype == torch.bool or t.dtype.is_complex:
        raise ValueError(f"image must be a real-valued float or uint8 array, got {t.dtype}")
    a = t.detach().cpu().to(torch.float64).numpy()
    if np.isnan(a).any():
        raise ValueError("image must not contain NaN")
    if percentiles is not None:
        try:
            lo, hi = (float(v) for v in percentiles)
        except (TypeError, ValueError):
            raise ValueError(f"percentiles must be a pair (lo, hi), got {percentiles!r}") from None
        if not 0 <= lo < hi <= 100:
            raise ValueError(f"percentiles must satisfy 0 <= lo < hi <= 100, got {percentiles!r}")
        vmin, vmax = np.percentile(a, [lo, hi])
        if vmax > vmin:
            a = (a - vmin) / (vmax - vmin)
    return np.rint(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)


def _frames_2d(x, name: str, ndim: int) -> torch.Tensor:
    t = _as_tensor(x, name)
    if t.ndim == ndim + 1 and t.shape[-3] == 1:
        t = t.squeeze(-3)
    if t.ndim != ndim or 0 in t.shape:
        want = "[H, W] or [1, H, W]" if ndim == 2 else "[T, H, W] or [T, 1, H, W]"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    return t


def _atomic_write(path, suffixes: tuple[str, ...], write) -> Path:
    """Check ``path``'s suffix, then write it atomically (:func:`spikingsim.formats.atomic.atomic_write`)."""
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ValueError(f"path must end in one of {suffixes}, got {str(path)!r}")
    if not (p.parent if str(p.parent) else Path(".")).is_dir():
        raise ValueError(f"path's folder does not exist: {str(p.parent)!r}")
    return atomic_write(p, lambda tmp: write(str(tmp)))


def save_png(image, path, *, percentiles: tuple[float, float] | None = None) -> Path:
    """Write one reconstruction as an 8-bit greyscale PNG (atomically: temp name + rename).

    Args:
        image: float ``[H, W]`` or ``[1, H, W]`` (rates in [0, 1] spikes/frame), or uint8.
        path: destination ending in ``.png``; its folder must exist.
        percentiles: optional contrast stretch ``(lo, hi)``, see :func:`to_uint8`.

    Returns:
        the written path.

    Raises:
        ValueError: bad shape, NaN, bad ``percentiles``, wrong suffix, missing folder.
        OSError: the encoder failed.

    Example:
        >>> save_png(tfw(spikes), "out.png", percentiles=(1, 99))  # doctest: +SKIP
    """
    import cv2

    img = to_uint8(_frames_2d(image, "image", 2), percentiles=percentiles)

    def write(tmp):
        if not cv2.imwrite(tmp, img):
            raise OSError(f"OpenCV could not write a PNG to {tmp!r}")

    return _atomic_write(path, (".png",), write)


def save_video(frames, path, *, fps: float = 25.0,
               percentiles: tuple[float, float] | None = None) -> Path:
    """Write a reconstruction sequence as a greyscale GIF, MP4 or AVI (atomically).

    One grey-level mapping for the whole sequence (percentiles over all frames), so brightness
    is comparable across frames. ``fps`` is the playback rate, not the camera's: at 25 fps, 40,000
    readout frames per second of scene time play 1600x slowed down. GIF stores frame durations
    in 10 ms steps. ``.mp4`` uses OpenCV's ``mp4v`` codec, ``.avi`` Motion-JPEG.

    Args:
        frames: float ``[T, H, W]`` or ``[T, 1, H, W]`` (spikes/frame in [0, 1]) or uint8.
        path: destination ending in ``.gif``, ``.mp4`` or ``.avi``; its folder must exist.
        fps: playback frames per second (> 0).
        percentiles: optional contrast stretch ``(lo, hi)``, see :func:`to_uint8`.

    Returns:
        the written path.

    Raises:
        ValueError: bad shape, NaN, bad ``fps``/``percentiles``, wrong suffix, missing folder.
        OSError: the encoder could not be opened or failed.

    Example:
        >>> save_video(tfp(spikes, 40), "out.gif", fps=20)  # doctest: +SKIP
    """
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    seq = to_uint8(_frames_2d(frames, "frames", 3), percentiles=percentiles)
    T, H, W = seq.shape

    def write_gif(tmp):
        from PIL import Image

        imgs = [Image.fromarray(f) for f in seq]  # 2-D uint8 -> mode "L"
        duration_ms = max(10, int(round(100.0 / fps)) * 10)
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:],
                     duration=duration_ms, loop=0)

    def write_cv(tmp):
        import cv2

        fourcc = cv2.VideoWriter_fourcc(*_VIDEO_CODECS[Path(tmp).suffix.lower()])
        vw = cv2.VideoWriter(tmp, fourcc, float(fps), (W, H), True)
        if not vw.isOpened():
            raise OSError(f"OpenCV could not open a video writer for {tmp!r}")
        try:
            for f in seq:
                vw.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
        finally:
            vw.release()
        if os.path.getsize(tmp) == 0:
            raise OSError(f"OpenCV wrote an empty video to {tmp!r}")

    suffix = Path(path).suffix.lower()
    return _atomic_write(path, (".gif", ".mp4", ".avi"), write_gif if suffix == ".gif" else write_cv)


def write_reconstruction(spikes, path, *, method: str = "tfw", window: int | None = None,
                         percentiles: tuple[float, float] | None = None, fps: float = 25.0) -> Path:
    """Reconstruct one recording and write it: a PNG for one image, a GIF/MP4/AVI for a sequence.

    ``tfw`` without ``window`` gives one image; ``tfw`` with ``window`` (disjoint blocks),
    ``tfp`` and ``tfi`` give sequences. This is the whole of ``spikingsim reconstruct``.

    Args:
        spikes: bool/uint8 ``[T, H, W]`` or ``[T, 1, H, W]`` (one recording).
        path: ``.png`` for a single image; ``.gif``, ``.mp4`` or ``.avi`` for a sequence.
        method, window: as :func:`reconstruct` (window in frames).
        percentiles: optional contrast stretch ``(lo, hi)``, see :func:`to_uint8`.
        fps: playback rate of a sequence.

    Returns:
        the written path.

    Raises:
        ValueError: a batch instead of one recording, a suffix that does not fit the result
            (a sequence to ``.png`` or an image to a video), or as the functions called.

    Example:
        >>> write_reconstruction(spikes, "scene.png", method="tfw")  # doctest: +SKIP
    """
    x = _check_spikes(spikes, "spikes")
    if x.ndim != 3:
        raise ValueError(f"spikes must be one recording [T, H, W] or [T, 1, H, W], "
                         f"got shape {tuple(x.shape)}")
    out = reconstruct(x, method, window)
    suffix = Path(path).suffix.lower()
    if out.ndim == 2:
        if suffix != ".png":
            raise ValueError(f"path must end in .png for a single {method} image, got {str(path)!r}")
        return save_png(out, path, percentiles=percentiles)
    if suffix == ".png":
        raise ValueError(f"path must end in .gif, .mp4 or .avi for a {method} sequence of {out.shape[0]} "
                         f"frames, got {str(path)!r}")
    return save_video(out, path, fps=fps, percentiles=percentiles)
