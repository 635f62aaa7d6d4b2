"""Tests for spikingsim.analysis.reconstruct: TFW / TFI / TFP against hand-computed trains, and writers."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from spikingsim.analysis import reconstruct as R

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "vidar_outdoor_static.npz"
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def periodic(T: int, periods: list[int], phases: list[int] | None = None) -> torch.Tensor:
    """[T, 1, len(periods)] bool: pixel i fires every periods[i] frames from phases[i]."""
    phases = phases or [0] * len(periods)
    s = torch.zeros(T, 1, len(periods), dtype=torch.bool)
    for i, (p, ph) in enumerate(zip(periods, phases)):
        s[ph::p, 0, i] = True
    return s


def random_spikes(shape, p: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) < p


def tfi_reference(train: np.ndarray, edges: str) -> np.ndarray:
    """Literal per-frame TFI of one pixel's 0/1 train (slow; the definition in the docstring)."""
    T = train.size
    s = np.flatnonzero(train)
    out = np.zeros(T)
    if s.size < 2:
        return out
    for t in range(T):
        before = s[s <= t]
        if before.size == 0:  # before the first spike
            out[t] = 1.0 / (s[1] - s[0]) if edges == "nearest" else 0.0
        elif before[-1] == s[-1]:  # from the last spike on
            out[t] = 1.0 / (s[-1] - s[-2]) if edges == "nearest" else 0.0
        else:
            i = before.size - 1
            out[t] = 1.0 / (s[i + 1] - s[i])
    return out


# ---------------------------------------------------------------------------- TFW


def test_tfw_of_periodic_train_is_one_over_period():
    periods = [1, 2, 3, 4, 5, 6, 7]
    s = periodic(420, periods, phases=[0, 1, 2, 3, 4, 5, 6])  # 420 = lcm(1..7): whole periods
    got = R.tfw(s)
    assert got.shape == (1, 7) and got.dtype == torch.float32
    torch.testing.assert_close(got[0], torch.tensor([1 / p for p in periods]))


def test_tfw_window_gives_one_image_per_disjoint_block():
    s = torch.zeros(12, 1, 2, dtype=torch.bool)
    s[[0, 1, 2, 5], 0, 0] = True  # blocks of 4 frames: 3, 1, 0 spikes
    s[[4, 8, 9, 10, 11], 0, 1] = True  # 0, 1, 4
    got = R.tfw(s, 4)
    assert got.shape == (3, 1, 2)
    torch.testing.assert_close(got[:, 0], torch.tensor([[0.75, 0.0], [0.25, 0.25], [0.0, 1.0]]))


def test_tfw_window_that_does_not_divide_raises_unless_drop_last():
    s = torch.ones(10, 2, 2, dtype=torch.bool)
    with pytest.raises(ValueError, match="window"):
        R.tfw(s, 4)
    assert R.tfw(s, 4, drop_last=True).shape == (2, 2, 2)


# ---------------------------------------------------------------------------- TFI


def test_tfi_of_periodic_train_is_one_over_period_at_every_frame():
    periods = [1, 2, 3, 5, 8]
    s = periodic(97, periods, phases=[0, 1, 2, 4, 7])  # phases and an uneven end: edges matter
    got = R.tfi(s)
    expect = torch.tensor([1 / p for p in periods]).expand(97, 5)
    torch.testing.assert_close(got[:, 0], expect)


def test_tfi_hand_computed_train_and_edge_modes():
    s = torch.zeros(12, 1, 4, dtype=torch.bool)
    s[[2, 5, 9], 0, 0] = True  # ISIs 3 (frames 2-4) and 4 (frames 5-8)
    s[6, 0, 1] = True  # one spike: no interval
    s[[0, 11], 0, 3] = True  # one ISI of 11 spanning the whole stream
    nearest = R.tfi(s)[:, 0]
    zero = R.tfi(s, edges="zero")[:, 0]
    third, quarter = 1 / 3, 1 / 4
    torch.testing.assert_close(nearest[:, 0], torch.tensor([third] * 5 + [quarter] * 7))
    torch.testing.assert_close(
        zero[:, 0], torch.tensor([0, 0, third, third, third, quarter, quarter, quarter, quarter, 0, 0, 0]))
    for out in (nearest, zero):
        assert (out[:, 1] == 0).all() and (out[:, 2] == 0).all()
    torch.testing.assert_close(nearest[:, 3], torch.full((12,), 1 / 11))
    torch.testing.assert_close(zero[:, 3], torch.tensor([1 / 11] * 11 + [0.0]))


@pytest.mark.parametrize("edges", ["nearest", "zero"])
def test_tfi_matches_literal_reference_on_random_spikes(edges):
    s = random_spikes((2, 3, 40, 1, 4, 5), 0.12, seed=1)  # leading dims and a channel axis
    got = R.tfi(s, edges=edges)
    assert got.shape == (2, 3, 40, 4, 5)
    flat = s.squeeze(-3).movedim(-3, -1).reshape(-1, 40).numpy()
    ref = np.stack([tfi_reference(tr, edges) for tr in flat]).reshape(2, 3, 4, 5, 40)
    np.testing.assert_allclose(got.movedim(-3, -1).numpy(), ref, rtol=1e-6)


def test_tfi_result_does_not_depend_on_memory_layout():
    s = random_spikes((30, 6, 7), 0.2, seed=2)
    pixel_major = s.permute(1, 2, 0).contiguous().permute(2, 0, 1)  # H x W x T memory, as on disk
    a, b = R.tfi(s), R.tfi(pixel_major)
    assert a.is_contiguous()
    torch.testing.assert_close(a, b)


def test_tfi_of_stream_without_two_spikes_is_zero():
    s = torch.zeros(8, 3, 3, dtype=torch.bool)
    assert (R.tfi(s) == 0).all()
    s[4, 1, 1] = True
    assert (R.tfi(s) == 0).all()


# ---------------------------------------------------------------------------- TFP


def test_tfp_matches_explicit_sliding_sum():
    s = random_spikes((2, 25, 3, 4), 0.3, seed=3)
    w = 6
    got = R.tfp(s, w)
    assert got.shape == (2, 20, 3, 4)
    ref = torch.stack([s[:, t:t + w].float().sum(1) / w for t in range(20)], dim=1)
    torch.testing.assert_close(got, ref)


def test_tfp_of_periodic_train_with_whole_periods_is_one_over_period():
    s = periodic(60, [2, 3, 4], phases=[1, 0, 3])
    got = R.tfp(s, 12)  # 12 frames hold exactly 12/p spikes wherever the window starts
    torch.testing.assert_close(got[:, 0], torch.tensor([1 / 2, 1 / 3, 1 / 4]).expand(49, 3))
    assert R.tfp(s, 60).shape == (1, 1, 3)


# ---------------------------------------------------------------------------- shapes, devices


@pytest.mark.parametrize("method,window", [("tfw", None), ("tfw", 5), ("tfi", None), ("tfp", 7)])
@pytest.mark.parametrize("device", DEVICES)
def test_batched_equals_per_item_and_stays_on_device(method, window, device):
    s = random_spikes((3, 2, 20, 1, 5, 6), 0.25, seed=4).to(device)
    batched = R.reconstruct(s, method, window)
    assert batched.device.type == device
    for i in range(3):
        for j in range(2):
            torch.testing.assert_close(batched[i, j], R.reconstruct(s[i, j], method, window))
    cpu = R.reconstruct(s.cpu(), method, window)
    torch.testing.assert_close(batched.cpu(), cpu)


def test_uint8_numpy_and_channel_axis_inputs_agree_with_bool():
    s = random_spikes((16, 1, 4, 4), 0.3, seed=5)
    ref = R.tfw(s)
    torch.testing.assert_close(R.tfw(s.to(torch.uint8)), ref)
    torch.testing.assert_close(R.tfw(s.squeeze(1).numpy()), ref)
    torch.testing.assert_close(R.tfi(s.numpy().astype(np.int64)), R.tfi(s))


@pytest.mark.parametrize("call,match", [
    (lambda: R.tfw(torch.rand(5, 3, 3)), "spikes"),
    (lambda: R.tfw(torch.full((5, 3, 3), 2, dtype=torch.uint8)), r"spikes.*\[0, 2\]"),
    (lambda: R.tfw(torch.zeros(3, 3, dtype=torch.bool)), "spikes"),
    (lambda: R.tfw(torch.zeros(0, 3, 3, dtype=torch.bool)), "spikes"),
    (lambda: R.tfw([[0, 1]]), "spikes"),
    (lambda: R.tfp(torch.zeros(5, 3, 3, dtype=torch.bool), 0), "window"),
    (lambda: R.tfp(torch.zeros(5, 3, 3, dtype=torch.bool), 6), "window"),
    (lambda: R.tfp(torch.zeros(5, 3, 3, dtype=torch.bool), 2.0), "window"),
    (lambda: R.tfi(torch.zeros(5, 3, 3, dtype=torch.bool), edges="wrap"), "edges"),
    (lambda: R.reconstruct(torch.zeros(5, 3, 3, dtype=torch.bool), "tfx"), "method"),
    (lambda: R.reconstruct(torch.zeros(5, 3, 3, dtype=torch.bool), "tfi", 3), "window"),
    (lambda: R.reconstruct(torch.zeros(5, 3, 3, dtype=torch.bool), "tfp"), "window"),
])
def test_bad_input_raises_value_error_naming_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# ---------------------------------------------------------------------------- writers


def test_to_uint8_maps_unit_range_and_stretches_percentiles():
    assert R.to_uint8(torch.tensor([0.0, 0.5, 1.0, 2.0, -1.0])).tolist() == [0, 128, 255, 255, 0]
    x = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    # percentiles 0 and 100 are 1 and 3: 2 maps to 127.5, which rounds (half to even) to 128
    assert R.to_uint8(x, percentiles=(0, 100)).tolist() == [0, 128, 255]
    # percentiles (25, 75) of 1..5 are 2 and 4: 1 clips to 0, 3 is halfway, 5 clips to 255
    assert R.to_uint8(torch.arange(1.0, 6.0), percentiles=(25, 75)).tolist() == [0, 0, 128, 255, 255]
    const = torch.full((4,), 0.4)
    assert R.to_uint8(const, percentiles=(1, 99)).tolist() == [102] * 4  # falls back to [0, 1]
    with pytest.raises(ValueError, match="NaN"):
        R.to_uint8(torch.tensor([float("nan")]))
    with pytest.raises(ValueError, match="percentiles"):
        R.to_uint8(x, percentiles=(50, 10))


def test_save_png_roundtrip_is_exact_and_leaves_no_temp_file(tmp_path):
    img = torch.arange(12, dtype=torch.float32).view(3, 4) / 11  # [0, 1]
    out = R.save_png(img.unsqueeze(0), tmp_path / "tfw.png")
    back = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint8 and back.shape == (3, 4)
    np.testing.assert_array_equal(back, np.rint(img.numpy() * 255).astype(np.uint8))
    assert sorted(os.listdir(tmp_path)) == ["tfw.png"]


def test_save_png_rejects_bad_path_and_shape(tmp_path):
    img = torch.zeros(3, 4)
    with pytest.raises(ValueError, match="path"):
        R.save_png(img, tmp_path / "x.jpg")
    with pytest.raises(ValueError, match="path"):
        R.save_png(img, tmp_path / "missing" / "x.png")
    with pytest.raises(ValueError, match="image"):
        R.save_png(torch.zeros(2, 3, 4), tmp_path / "x.png")
    assert os.listdir(tmp_path) == []


def test_save_video_gif_keeps_every_frame_and_grey_level(tmp_path):
    from PIL import Image, ImageSequence

    seq = R.tfp(random_spikes((30, 8, 10), 0.3, seed=6), 5)  # [26, 8, 10]
    out = R.save_video(seq, tmp_path / "tfp.gif", fps=20)
    with Image.open(out) as im:
        frames = [np.array(f.convert("L")) for f in ImageSequence.Iterator(im)]
        assert im.info["duration"] == 50
    assert len(frames) == 26
    np.testing.assert_array_equal(np.stack(frames), R.to_uint8(seq))
    assert sorted(os.listdir(tmp_path)) == ["tfp.gif"]


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_save_video_mp4_and_avi_decode_to_the_same_frames(tmp_path, suffix):
    # Smooth frames: the lossy codecs keep their grey levels to a few units.
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 48), indexing="ij")
    seq = torch.stack([(xx + yy + k / 10) / 3 for k in range(10)])
    out = R.save_video(seq.unsqueeze(1), tmp_path / f"seq{suffix}", fps=10)
    cap = cv2.VideoCapture(str(out))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    cap.release()
    assert len(frames) == 10 and frames[0].shape == (32, 48)
    err = np.abs(np.stack(frames).astype(int) - R.to_uint8(seq).astype(int))
    assert err.mean() < 3
    assert sorted(os.listdir(tmp_path)) == [f"seq{suffix}"]


def test_save_video_rejects_bad_fps_and_suffix(tmp_path):
    seq = torch.zeros(3, 4, 4)
    with pytest.raises(ValueError, match="fps"):
        R.save_video(seq, tmp_path / "a.gif", fps=0)
    with pytest.raises(ValueError, match="path"):
        R.save_video(seq, tmp_path / "a.webm")
    with pytest.raises(ValueError, match="frames"):
        R.save_video(torch.zeros(4, 4), tmp_path / "a.gif")


def test_write_reconstruction_picks_image_or_sequence_by_method(tmp_path):
    s = random_spikes((40, 6, 8), 0.25, seed=7)
    png = R.write_reconstruction(s, tmp_path / "w.png")
    np.testing.assert_array_equal(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), R.to_uint8(R.tfw(s)))
    gif = R.write_reconstruction(s, tmp_path / "p.gif", method="tfp", window=10)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 31
    with pytest.raises(ValueError, match="path"):
        R.write_reconstruction(s, tmp_path / "i.png", method="tfi")
    with pytest.raises(ValueError, match="path"):
        R.write_reconstruction(s, tmp_path / "w.gif")
    with pytest.raises(ValueError, match="spikes"):
        R.write_reconstruction(s.unsqueeze(0).expand(2, -1, -1, -1), tmp_path / "b.png")
    assert sorted(os.listdir(tmp_path)) == ["p.gif", "w.png"]


# ---------------------------------------------------------------------------- real recording


@pytest.fixture(scope="module")
def real():
    if not REAL.exists():
        pytest.skip(f"real recording not found at {REAL}")
    arr = np.load(REAL)["arr_0"]  # uint8 H x W x T
    return torch.from_numpy(arr).permute(2, 0, 1)  # [T, H, W] view, pixel-major memory


def test_tfi_and_tfw_agree_on_the_regular_real_recording(real):
    # The recording's pixels fire regularly (ISI CV ~0.07), so 1/ISI averaged over time must
    # track n/N. Per pixel, n/N and the mean of 1/ISI differ by edge effects of order one period
    # over T and by Jensen's gap (mean of 1/x vs 1/mean x, ~CV^2 ~ 0.5 %).
    clip = real[:200]
    w = R.tfw(clip)
    i = R.tfi(clip).mean(0)
    lit = w > 0.05
    rel = ((i - w).abs() / w)[lit]
    print(f"real recording: median |mean TFI - TFW| / TFW = {rel.median():.4f}")
    assert rel.median() < 0.05
    assert torch.corrcoef(torch.stack([w[lit], i[lit]]))[0, 1] > 0.99


def test_docstring_examples_run():
    import doctest

    result = doctest.testmod(R, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
