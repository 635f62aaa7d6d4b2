"""Tests of spikingsim.simulation.video: frame sources with timestamps and interpolation to the readout clock."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from spikingsim.simulation.luminance import to_luminance as engine_luminance
from spikingsim.simulation.video import VideoFrames, interpolate_luminance, read_timestamps, simulate_video


def stack(chunks) -> torch.Tensor:
    return torch.cat(list(chunks))


def const(v: float, hw=(1, 1)) -> torch.Tensor:
    return torch.full(hw, float(v))


# ---------------------------------------------------------------------------------------------
# interpolate_luminance
# ---------------------------------------------------------------------------------------------

# Frames 0 -> 1 -> 0.5 at t = 0, 1, 2 s with Tr = 0.25 s: every time and weight is exact in binary.
KEYS = [(0.0, const(0.0)), (1.0, const(1.0)), (2.0, const(0.5))]


def test_start_aligned_frames_match_hand_computed_values():
    out = stack(interpolate_luminance(KEYS, 0.25, align="start"))
    assert out.flatten().tolist() == [0.0, 0.25, 0.5, 0.75, 1.0, 0.875, 0.75, 0.625]


def test_centre_aligned_frames_match_hand_computed_values():
    out = stack(interpolate_luminance(KEYS, 0.25))
    assert out.flatten().tolist() == [0.125, 0.375, 0.625, 0.875, 0.9375, 0.8125, 0.6875, 0.5625]


def test_default_period_is_25_us_and_a_1_ms_ramp_gives_40_frames():
    frames = [(0.0, const(0.0, (2, 3))), (1e-3, const(1.0, (2, 3)))]
    out = stack(interpolate_luminance(frames))
    assert out.shape == (40, 2, 3) and out.dtype == torch.float32
    k = torch.arange(40, dtype=torch.float32)
    assert torch.allclose(out[:, 0, 0], (k + 0.5) / 40, atol=1e-6, rtol=0)
    start = stack(interpolate_luminance(frames, align="start"))
    assert torch.allclose(start[:, 1, 2], k / 40, atol=1e-6, rtol=0)


def test_each_pixel_is_interpolated_independently():
    a = torch.tensor([[0.0, 1.0], [0.2, 0.6]])
    b = torch.tensor([[1.0, 0.0], [0.2, 0.2]])
    out = stack(interpolate_luminance([(0.0, a), (1.0, b)], 0.25, align="start"))
    for k in range(4):
        assert torch.allclose(out[k], a + (k / 4) * (b - a), atol=1e-7)


@pytest.mark.parametrize("chunk", [1, 3, 5, 7, 1000])
def test_chunks_concatenate_to_the_same_frames_for_any_chunk_size(chunk):
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(1e-4, 1e-3, 6))
    frames = [(float(t), torch.from_numpy(rng.random((3, 4), dtype=np.float32))) for t in times]
    ref = stack(interpolate_luminance(frames, chunk_frames=None))
    chunks = list(interpolate_luminance(frames, chunk_frames=chunk))
    assert all(c.shape[0] == chunk for c in chunks[:-1]) and 1 <= chunks[-1].shape[0] <= chunk
    assert torch.equal(torch.cat(chunks), ref)
    assert ref.shape[0] == math.ceil((times[-1] - times[0]) / 25e-6 - 1e-9)


def test_default_chunks_stay_under_64_mib_for_camera_sized_frames():
    frames = [(0.0, torch.zeros(250, 400)), (0.02, torch.ones(250, 400))]
    chunks = interpolate_luminance(frames)
    first = next(chunks)
    assert first.shape == (2**24 // (250 * 400), 250, 400)
    assert first.numel() * 4 <= 64 * 2**20


def test_frames_are_read_lazily():
    consumed = []

    def gen():
        for i in range(1000):
            consumed.append(i)
            yield i * 1e-3, const(i % 2)
    it = interpolate_luminance(gen(), chunk_frames=40)
    next(it)  # the first 40 readout frames lie between video frames 0 and 1
    assert len(consumed) <= 2


def test_frames_holds_the_last_frame_and_stops_reading_early():
    out = stack(interpolate_luminance(KEYS, 0.25, frames=11, align="start"))
    assert out.flatten().tolist()[8:] == [0.5, 0.5, 0.5]

    def gen():
        yield 0.0, const(0.0)
        yield 1.0, const(1.0)
        raise AssertionError("read past what frames needs")
    out = stack(interpolate_luminance(gen(), 0.25, frames=3, align="start"))
    assert out.flatten().tolist() == [0.0, 0.25, 0.5]


def test_t0_before_the_first_frame_holds_it_and_t0_inside_starts_mid_video():
    out = stack(interpolate_luminance(KEYS, 0.25, t0=-0.5, align="start"))
    assert out.flatten().tolist() == [0.0, 0.0] + [0.0, 0.25, 0.5, 0.75, 1.0, 0.875, 0.75, 0.625]
    out = stack(interpolate_luminance(KEYS, 0.25, t0=1.5, align="start"))
    assert out.flatten().tolist() == [0.75, 0.625]


def test_frame_times_do_not_drift_over_long_videos():
    # 1000 s at 25 us is 4e7 frames; the frame at exactly a video timestamp sees that frame.
    frames = [(0.0, const(0.0)), (1000.0, const(1.0)), (1000.0 + 25e-6 * 4, const(0.0))]
    out = stack(interpolate_luminance(frames, t0=1000.0 - 25e-6 * 2, align="start"))
    assert out.shape[0] == 6
    assert torch.allclose(out.flatten(), torch.tensor([1 - 2 / 4e7, 1 - 1 / 4e7, 1, 0.75, 0.5, 0.25]),
                          atol=1e-6)


def test_rgb_frames_are_converted_with_bt601():
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)
    rgb[1, 1] = (0, 0, 255)
    out = stack(interpolate_luminance([(0.0, rgb), (1.0, rgb)], 0.5))
    assert out.shape == (2, 2, 2)
    assert torch.allclose(out[0], torch.tensor([[0.299, 0.0], [0.0, 0.114]]), atol=1e-6)


@pytest.mark.parametrize("frames, kw, match", [
    ([], {}, "video: empty"),
    ([(0.0, const(0)), (0.0, const(1))], {}, "video: timestamps must strictly increase"),
    ([(0.0, const(0)), (float("nan"), const(1))], {}, "video: item 1 timestamp is not finite"),
    ([(0.0, const(0)), (1.0, torch.zeros(2, 2))], {}, "video: item 1 has shape"),
    ([(0.0, const(1.5))], {}, "video: item 0 luminance must be finite and in"),
    ([(0.0,)], {}, "video: item 0 must be"),
    (KEYS, {"frame_period_s": 0}, "frame_period_s:"),
    (KEYS, {"frame_period_s": float("inf")}, "frame_period_s:"),
    (KEYS, {"align": "end"}, "align:"),
    (KEYS, {"frames": -1}, "frames:"),
    (KEYS, {"chunk_frames": 0}, "chunk_frames:"),
    (KEYS, {"t0": float("nan")}, "t0:"),
])
def test_bad_input_raises_valueerror_naming_the_argument(frames, kw, match):
    with pytest.raises(ValueError, match=match):
        stack(interpolate_luminance(frames, **kw))


# ---------------------------------------------------------------------------------------------
# VideoFrames: folders of images
# ---------------------------------------------------------------------------------------------

def write_folder(d: Path, n: int = 11) -> list[np.ndarray]:
    """Unpadded names f0.png .. f10.png (natural order != lexical), alternating gray/colour/16-bit."""
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(2)
    imgs = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            img = rng.integers(0, 256, (4, 6), dtype=np.uint8)
        elif kind == 1:
            img = rng.integers(0, 256, (4, 6, 3), dtype=np.uint8)  # BGR on disk
        else:
            img = rng.integers(0, 65536, (4, 6), dtype=np.uint16)
        cv2.imwrite(str(d / f"f{i}.png"), img)
        imgs.append(img)
    return imgs


def expected_lum(img: np.ndarray) -> torch.Tensor:
    if img.dtype == np.uint16:
        return torch.from_numpy(img.astype(np.float32) / 65535)
    if img.ndim == 3:
        return engine_luminance(torch.from_numpy(img[..., ::-1].copy()).permute(2, 0, 1))
    return torch.from_numpy(img).float() / 255


def test_image_folder_is_read_in_natural_order_with_fps_times(tmp_path):
    imgs = write_folder(tmp_path)
    frames = list(VideoFrames(tmp_path, fps=50))
    assert [t for t, _ in frames] == [i / 50 for i in range(11)]
    for (_, lum), img in zip(frames, imgs):
        assert lum.shape == (4, 6) and lum.dtype == torch.float32
        assert torch.equal(lum, expected_lum(img))


def test_timestamps_file_with_names_in_any_order_sets_the_times(tmp_path):
    write_folder(tmp_path, 4)
    (tmp_path / "timestamps.csv").write_text(
        "filename,timestamp_ns\n# comment\nf2.png,2000\nf0.png,0\nframes/f3.png,3500\nf1.png,1000\n")
    v = VideoFrames(tmp_path, time_unit_s=1e-9)
    assert [t for t, _ in v] == pytest.approx([0, 1e-6, 2e-6, 3.5e-6], abs=1e-15)
    assert "timestamps.csv" in v.source and v.frame_count == 4


def test_plain_timestamps_file_and_explicit_timestamps(tmp_path):
    write_folder(tmp_path, 3)
    (tmp_path / "timestamps.txt").write_text("0.5\n0.75\n1.25\n")
    assert [t for t, _ in VideoFrames(tmp_path)] == [0.5, 0.75, 1.25]
    assert [t for t, _ in VideoFrames(tmp_path, timestamps=[1, 2, 4])] == [1.0, 2.0, 4.0]
    assert [t for t, _ in VideoFrames(tmp_path, fps=10)] == [0.0, 0.1, 0.2]  # fps beats the file


@pytest.mark.parametrize("content, match", [
    ("0\n1\n", "has 2 times for 3 images"),
    ("0\n2\n1\n", "strictly increase"),
    ("0 1\n1 2\n2 3\n", "expected one time"),
    ("f0.png,0\nf1.png,1\nzz.png,2\n", "'zz.png' is not one of the images"),
    ("f0.png,0\nf1.png,1\n", "no time for 1 image"),
])
def test_bad_timestamps_files_are_rejected(tmp_path, content, match):
    write_folder(tmp_path, 3)
    (tmp_path / "timestamps.txt").write_text(content)
    with pytest.raises(ValueError, match=match):
        VideoFrames(tmp_path)


def test_folder_without_timing_or_images_is_a_valueerror(tmp_path):
    write_folder(tmp_path / "a", 2)
    with pytest.raises(ValueError, match="^fps: a folder of images needs"):
        VideoFrames(tmp_path / "a")
    (tmp_path / "b").mkdir()
    with pytest.raises(ValueError, match="^path: no images"):
        VideoFrames(tmp_path / "b", fps=1)
    with pytest.raises(ValueError, match="^path: .* does not exist"):
        VideoFrames(tmp_path / "c", fps=1)
    with pytest.raises(ValueError, match="^fps:"):
        VideoFrames(tmp_path / "a", fps=0)
    with pytest.raises(ValueError, match="^timestamps: 1 times for 2 images"):
        VideoFrames(tmp_path / "a", timestamps=[0.0])


def test_frames_of_different_sizes_need_size(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((4, 6), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.full((8, 12), 255, np.uint8))
    with pytest.raises(ValueError, match="pass size="):
        list(VideoFrames(tmp_path, fps=1))
    frames = list(VideoFrames(tmp_path, fps=1, size=(4, 6)))
    assert [tuple(f.shape) for _, f in frames] == [(4, 6), (4, 6)]
    assert torch.allclose(frames[1][1], torch.ones(4, 6))


def test_unreadable_image_names_the_file(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((4, 6), np.uint8))
    (tmp_path / "b.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="b.png"):
        list(VideoFrames(tmp_path, fps=1))


def test_read_timestamps_parses_one_time_per_line(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("time_s\n0\n\n0.04 # first\n0.08\n")
    assert read_timestamps(p) == [0.0, 0.04, 0.08]


# ---------------------------------------------------------------------------------------------
# VideoFrames: video files via OpenCV
# ---------------------------------------------------------------------------------------------

def write_video(path: Path, fourcc: str, fps: float, levels: list[int], hw=(24, 32)) -> bool:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (hw[1], hw[0]), isColor=True)
    if not w.isOpened():
        return False
    for v in levels:
        img = np.empty((*hw, 3), np.uint8)
        img[..., 0], img[..., 1], img[..., 2] = v // 2, v, 255 - v  # B, G, R
        w.write(img)
    w.release()
    return True


def decode_reference(path: Path) -> list[torch.Tensor]:
    """Decode with OpenCV directly and convert with the engine's BT.601 (independent of VideoFrames)."""
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(engine_luminance(torch.from_numpy(f[..., ::-1].copy()).permute(2, 0, 1)))
    cap.release()
    return out


@pytest.mark.parametrize("fourcc, ext", [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_video_file_frames_and_timestamps(tmp_path, fourcc, ext):
    path = tmp_path / f"clip{ext}"
    levels = [0, 60, 120, 180, 240]
    if not write_video(path, fourcc, 100.0, levels):
        pytest.skip(f"this OpenCV build cannot write {fourcc}")
    ref = decode_reference(path)
    frames = list(VideoFrames(path))
    assert len(frames) == len(levels) == len(ref)
    # CAP_PROP_POS_MSEC of each frame: its presentation time, i / fps.
    assert [t for t, _ in frames] == pytest.approx([i / 100 for i in range(5)], abs=1e-9)
    for (_, lum), r, v in zip(frames, ref, levels):
        assert lum.shape == (24, 32) and torch.equal(lum, r)
        # Lossy codecs shift flat colours by a few codes at most.
        want = (0.299 * (255 - v) + 0.587 * v + 0.114 * (v // 2)) / 255
        assert abs(float(lum.mean()) - want) < 4 / 255
    assert "CAP_PROP_POS_MSEC" in VideoFrames(path).source


def test_video_interpolation_between_decoded_frames(tmp_path):
    path = tmp_path / "clip.avi"
    if not write_video(path, "MJPG", 100.0, [0, 100, 200, 50]):
        pytest.skip("this OpenCV build cannot write MJPG")
    ref = decode_reference(path)
    out = stack(interpolate_luminance(VideoFrames(path), chunk_frames=97))
    assert out.shape == (1200, 24, 32)  # 30 ms at 25 us
    for k in (0, 1, 399, 400, 401, 799, 1000, 1199):
        s = (k + 0.5) * 25e-6
        i = int(s // 0.01)
        w = (s - i * 0.01) / 0.01
        want = ref[i] + w * (ref[i + 1] - ref[i])
        assert torch.allclose(out[k], want, atol=1e-6), k


def test_video_fps_and_timestamps_overrides(tmp_path):
    path = tmp_path / "clip.avi"
    if not write_video(path, "MJPG", 100.0, [0, 100, 200]):
        pytest.skip("this OpenCV build cannot write MJPG")
    assert [t for t, _ in VideoFrames(path, fps=25)] == [0.0, 0.04, 0.08]
    assert [t for t, _ in VideoFrames(path, timestamps=[0.0, 0.5, 2.0])] == [0.0, 0.5, 2.0]
    with pytest.raises(ValueError, match="timestamps: 2 times given"):
        list(VideoFrames(path, timestamps=[0.0, 0.5]))
    with pytest.raises(ValueError, match="timestamps: 4 times given but .* has 3 frames"):
        list(VideoFrames(path, timestamps=[0.0, 0.5, 1.0, 2.0]))


def test_non_video_file_is_a_valueerror(tmp_path):
    p = tmp_path / "x.avi"
    p.write_bytes(b"garbage" * 10)
    with pytest.raises(ValueError, match="^path: "):
        list(VideoFrames(p))


# ---------------------------------------------------------------------------------------------
# Spikes of a video through the engine's stream API
# ---------------------------------------------------------------------------------------------

def test_simulate_video_is_chunk_invariant_and_equals_one_engine_run():
    from spikingsim.simulation.engine import Simulator
    rng = np.random.default_rng(3)
    frames = [(i * 4e-4, torch.from_numpy(rng.random((5, 6), dtype=np.float32))) for i in range(4)]
    a = torch.cat(list(simulate_video(frames, "spikingsim", seed=7, chunk_frames=13)))
    b = torch.cat(list(simulate_video(frames, "spikingsim", seed=7)))
    assert a.shape == (48, 1, 5, 6) and a.dtype == torch.bool
    assert torch.equal(a, b)
    lum = stack(interpolate_luminance(frames))
    sim = Simulator("spikingsim", seed=7, index=torch.tensor([0]))
    assert torch.equal(a, sim.run(lum.unsqueeze(0))[0])
