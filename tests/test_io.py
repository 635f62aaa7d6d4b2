"""Spike file formats (.npz, Vidar .dat, .h5 recordings) and bit packing."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spikingsim.formats import io, packing
from spikingsim.formats.io import (Recording, file_info, format_info, pack_frames, packed_frame_bytes, read_recording,
                           read_spikes, unpack_frames, write_recording, write_spikes)

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "vidar_outdoor_static.npz"
needs_real = pytest.mark.skipif(not REAL.exists(), reason="real Vidar recording not present")


def rand_spikes(shape, p=0.2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(shape, generator=g) < p


@pytest.fixture(scope="module")
def real_recording():
    if not REAL.exists():
        pytest.skip("real Vidar recording not present")
    return read_recording(REAL)


# ---------------------------------------------------------------------------------------------
# bit packing


@pytest.mark.parametrize("shape", [(40, 28, 28), (3, 5, 3, 3), (7, 1, 1), (2, 4, 250, 400), (0, 5, 5), (9, 13)])
def test_pack_matches_numpy_packbits_little(shape):
    s = rand_spikes(shape, seed=len(shape))
    *lead, h, w = shape
    ref = np.packbits(s.numpy().reshape(*lead, h * w), axis=-1, bitorder="little")
    for packed in (pack_frames(s), packing._pack_torch(s)):  # CPU (numpy) path and the torch/CUDA path
        assert packed.dtype == torch.uint8
        assert tuple(packed.shape) == (*lead, packed_frame_bytes(h, w))
        np.testing.assert_array_equal(packed.numpy(), ref)


@pytest.mark.parametrize("shape", [(40, 28, 28), (3, 5, 3, 3), (7, 1, 1), (4, 17, 5)])
def test_unpack_inverts_pack_and_ignores_padding_bits(shape):
    s = rand_spikes(shape, seed=3)
    *lead, h, w = shape
    packed = pack_frames(s)
    if (h * w) % 8:  # set the padding bits: they must not leak into the frame
        packed[..., -1] |= np.uint8(0xFF << ((h * w) % 8) & 0xFF)
    for out in (unpack_frames(packed, h, w), packing._unpack_torch(packed, h, w)):
        assert out.dtype == torch.bool and tuple(out.shape) == shape
        assert torch.equal(out, s)


def test_pack_bit_order_is_lsb_first_row_major():
    s = torch.zeros(1, 2, 8, dtype=torch.bool)
    s[0, 0, 0] = True   # pixel 0 -> byte 0 bit 0
    s[0, 0, 7] = True   # pixel 7 -> byte 0 bit 7
    s[0, 1, 1] = True   # pixel 9 -> byte 1 bit 1
    assert pack_frames(s).tolist() == [[0b10000001, 0b00000010]]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_pack_and_unpack_on_cuda_match_cpu():
    s = rand_spikes((8, 40, 250, 400), seed=5)
    packed = pack_frames(s.cuda())
    assert packed.device.type == "cuda"
    assert torch.equal(packed.cpu(), pack_frames(s))
    out = unpack_frames(packed, 250, 400)
    assert out.device.type == "cuda" and torch.equal(out.cpu(), s)


def test_pack_accepts_0_1_integers_and_floats():
    s = rand_spikes((4, 6, 6), seed=2)
    assert torch.equal(pack_frames(s.to(torch.uint8)), pack_frames(s))
    assert torch.equal(pack_frames(s.float()), pack_frames(s))
    assert torch.equal(pack_frames(s.numpy()), pack_frames(s))


@pytest.mark.parametrize("bad, msg", [
    (torch.full((2, 3, 3), 2, dtype=torch.uint8), "0 or 1"),
    (torch.tensor([[[0.0, float("nan")]]]), "NaN"),
    (torch.zeros(5, dtype=torch.bool), "at least 2 dims"),
    ([[0, 1]], "torch.Tensor or numpy"),
])
def test_pack_rejects_bad_spikes_naming_the_argument(bad, msg):
    with pytest.raises(ValueError, match=msg) as e:
        pack_frames(bad)
    assert str(e.value).startswith("spikes")


def test_unpack_rejects_wrong_dtype_and_byte_count():
    with pytest.raises(ValueError, match="packed: expected a uint8"):
        unpack_frames(torch.zeros(3, 98, dtype=torch.int32), 28, 28)
    with pytest.raises(ValueError, match="98 bytes"):
        unpack_frames(torch.zeros(3, 97, dtype=torch.uint8), 28, 28)
    with pytest.raises(ValueError, match="height"):
        unpack_frames(torch.zeros(3, 0, dtype=torch.uint8), 0, 28)


# ---------------------------------------------------------------------------------------------
# the real recording


@needs_real
def test_real_npz_arr0_is_read_as_T_H_W(real_recording):
    raw = np.load(REAL)["arr_0"]  # [H, W, T]
    assert raw.shape == (250, 400, 500)
    s = real_recording.spikes
    assert s.dtype == torch.bool and tuple(s.shape) == (500, 250, 400)
    np.testing.assert_array_equal(s.numpy(), raw.transpose(2, 0, 1).astype(bool))
    assert real_recording.frame_period_s == 25e-6


@needs_real
def test_real_recording_npz_roundtrip(tmp_path, real_recording):
    out = write_spikes(tmp_path / "real.npz", real_recording.spikes)
    with np.load(out) as z:
        assert z["spikes"].dtype == np.uint8 and z["spikes"].shape == (500, 250, 400)
        assert float(z["frame_period_s"]) == 25e-6
    assert torch.equal(read_spikes(out), real_recording.spikes)


@needs_real
def test_real_recording_dat_roundtrip_is_byte_identical(tmp_path, real_recording):
    a = write_spikes(tmp_path / "real.dat", real_recording.spikes)
    assert a.stat().st_size == 500 * 250 * 400 // 8
    back = read_recording(a)
    assert torch.equal(back.spikes, real_recording.spikes)
    b = write_recording(tmp_path / "again.dat", back)
    assert a.read_bytes() == b.read_bytes()


@needs_real
def test_real_recording_h5_roundtrip(tmp_path, real_recording):
    out = write_spikes(tmp_path / "real.h5", real_recording.spikes, label=4, metadata={"camera": "vidar"})
    back = read_recording(out)
    assert torch.equal(back.spikes, real_recording.spikes)
    assert back.label == 4 and back.metadata == {"camera": "vidar"} and back.frame_period_s == 25e-6
    with h5py.File(out, "r") as f:
        assert f["spikes"].shape == (500, 12500) and f["spikes"].compression == "gzip"
        # strings are fixed-length UTF-8 (see io.set_h5_attrs): bytes to h5py, "little" decoded
        assert f.attrs["bitorder"] == b"little" and io.decode_h5_attrs(f)["bitorder"] == "little"


# ---------------------------------------------------------------------------------------------
# Vidar .dat


def test_dat_400x250_roundtrip_is_byte_identical(tmp_path):
    rng = np.random.default_rng(11)
    raw = rng.integers(0, 256, size=7 * 12500, dtype=np.uint8).tobytes()  # 7 camera frames, any bit pattern
    src = tmp_path / "camera.dat"
    src.write_bytes(raw)
    rec = read_recording(src)
    assert tuple(rec.spikes.shape) == (7, 250, 400) and rec.header is None
    out = write_recording(tmp_path / "copy.dat", rec)
    assert out.read_bytes() == raw


def test_dat_rows_are_bottom_to_top_and_bits_lsb_first(tmp_path):
    s = torch.zeros(1, 250, 400, dtype=torch.bool)
    s[0, 0, 0] = True      # top-left pixel of the upright image
    s[0, 249, 9] = True    # bottom row, column 9
    raw = write_spikes(tmp_path / "x.dat", s).read_bytes()
    expect = bytearray(12500)
    expect[249 * 50 + 0] = 0b00000001   # the top row is stored last, pixel 0 in bit 0
    expect[0 * 50 + 1] = 0b00000010     # the bottom row is stored first, column 9 = byte 1 bit 1
    assert raw == bytes(expect)


def test_dat_with_16_column_header_roundtrip_is_byte_identical(tmp_path):
    rng = np.random.default_rng(12)
    frame = 250 * 416 // 8
    raw = rng.integers(0, 256, size=5 * frame, dtype=np.uint8).tobytes()
    src = tmp_path / "camera16.dat"
    src.write_bytes(raw)
    rec = read_recording(src, header_cols=16)
    assert tuple(rec.spikes.shape) == (5, 250, 400)
    assert tuple(rec.header.shape) == (5, 250, 16) and rec.header.dtype == torch.bool
    # the header is the last 16 of the 416 stored columns of each (bottom-to-top) stored row
    stored = np.unpackbits(np.frombuffer(raw, np.uint8).reshape(5, frame), axis=-1, bitorder="little")
    stored = stored.reshape(5, 250, 416)[:, ::-1]
    np.testing.assert_array_equal(rec.header.numpy(), stored[..., 400:].astype(bool))
    np.testing.assert_array_equal(rec.spikes.numpy(), stored[..., :400].astype(bool))
    assert write_recording(tmp_path / "copy16.dat", rec).read_bytes() == raw
    # without the header the same bytes do not form whole 250 x 400 frames
    with pytest.raises(ValueError, match="not a whole number"):
        read_spikes(src)


def test_truncated_dat_error_says_size_frame_bytes_and_remainder(tmp_path):
    p = tmp_path / "cut.dat"
    p.write_bytes(bytes(3 * 12500 + 1234))
    with pytest.raises(ValueError) as e:
        read_spikes(p)
    msg = str(e.value)
    assert msg.startswith("path:")
    assert "37500" not in msg and str(3 * 12500 + 1234) in msg and "12500 bytes" in msg and "1234 bytes left over" in msg


def test_dat_empty_file_is_an_error(tmp_path):
    p = tmp_path / "empty.dat"
    p.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_spikes(p)


def test_dat_custom_size_and_frame_window(tmp_path):
    s = rand_spikes((30, 12, 20), seed=4)
    p = write_spikes(tmp_path / "small.dat", s)
    assert torch.equal(read_spikes(p, 12, 20), s)
    assert torch.equal(read_spikes(p, 12, 20, start_frame=5, num_frames=10), s[5:15])
    with pytest.raises(ValueError, match="num_frames"):
        read_spikes(p, 12, 20, start_frame=25, num_frames=10)
    with pytest.raises(ValueError, match="start_frame"):
        read_spikes(p, 12, 20, start_frame=30)


def test_dat_refuses_what_it_cannot_store(tmp_path):
    s = rand_spikes((3, 4, 8))
    with pytest.raises(ValueError, match="^image: a .dat file stores only spikes"):
        write_spikes(tmp_path / "a.dat", s, image=torch.zeros(4, 8))
    with pytest.raises(ValueError, match="^header: expected"):
        write_spikes(tmp_path / "a.dat", s, header=torch.zeros(3, 5, 16, dtype=torch.bool))
    with pytest.raises(ValueError, match="^header_cols"):
        np.savez(tmp_path / "r.npz", spikes=np.zeros((2, 4, 8), np.uint8))
        read_spikes(tmp_path / "r.npz", header_cols=16)


# ---------------------------------------------------------------------------------------------
# .npz


def test_npz_roundtrip_keeps_image_period_label_and_metadata(tmp_path):
    s = rand_spikes((20, 6, 9), seed=6)
    img = torch.rand(6, 9, generator=torch.Generator().manual_seed(1))
    p = write_spikes(tmp_path / "r.npz", s.unsqueeze(1), image=img, frame_period_s=50e-6, label=7,
                     metadata={"model": "ifm", "seed": 3})
    rec = read_recording(p)
    assert torch.equal(rec.spikes, s)
    assert rec.image.dtype == torch.float32 and torch.equal(rec.image, img)
    assert rec.frame_period_s == 50e-6 and rec.label == 7 and rec.metadata == {"model": "ifm", "seed": 3}
    assert rec.source == str(p) and rec.frames == 20 and rec.duration_s == pytest.approx(1e-3)
    with np.load(p) as z:  # the documented keys and dtypes, readable without spikingsim
        assert z["spikes"].dtype == np.uint8 and z["image"].dtype == np.float32


def test_npz_spikezoo_spk_key_is_T_H_W(tmp_path):
    s = rand_spikes((11, 5, 7), seed=8)
    np.savez(tmp_path / "zoo.npz", spk=s.numpy().astype(np.float32))
    assert torch.equal(read_spikes(tmp_path / "zoo.npz"), s)


def test_npz_layout_override_and_inference_from_height_width(tmp_path):
    s = rand_spikes((11, 5, 7), seed=9)
    np.savez(tmp_path / "thw_in_arr0.npz", arr_0=s.numpy().astype(np.uint8))  # THW stored under arr_0
    assert tuple(read_spikes(tmp_path / "thw_in_arr0.npz").shape) == (7, 11, 5)  # key says HWT
    assert torch.equal(read_spikes(tmp_path / "thw_in_arr0.npz", layout="THW"), s)
    assert torch.equal(read_spikes(tmp_path / "thw_in_arr0.npz", height=5, width=7), s)  # only THW fits
    with pytest.raises(ValueError, match="^height/width"):
        read_spikes(tmp_path / "thw_in_arr0.npz", height=3, width=3)
    with pytest.raises(ValueError, match="^layout"):
        read_spikes(tmp_path / "thw_in_arr0.npz", layout="TWH")


def test_npz_without_spike_key_lists_the_keys_found(tmp_path):
    np.savez(tmp_path / "other.npz", frames=np.zeros((2, 3, 3)), labels=np.arange(3))
    with pytest.raises(ValueError, match=r"no spike array.*'spikes'.*'spk'.*'arr_0'.*found keys \['frames', 'labels'\]"):
        read_spikes(tmp_path / "other.npz")


@pytest.mark.parametrize("arrays, msg", [
    ({"spikes": np.full((2, 3, 3), 2, np.uint8)}, "0 or 1"),
    ({"spikes": np.array([[[0.0, np.nan]]])}, "NaN"),
    ({"spikes": np.zeros((4, 4), np.uint8)}, "must be 3-D"),
    ({"spikes": np.zeros((2, 3, 3), np.uint8), "image": np.full((3, 3), 2.0)}, r"\[0, 1\]"),
    ({"spikes": np.zeros((2, 3, 3), np.uint8), "image": np.zeros((4, 3))}, "expected shape"),
    ({"spikes": np.zeros((2, 3, 3), np.uint8), "frame_period_s": np.float64(-1.0)}, "positive"),
])
def test_npz_bad_contents_are_value_errors(tmp_path, arrays, msg):
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match=msg):
        read_recording(tmp_path / "bad.npz")


def test_npz_with_pickled_objects_is_refused(tmp_path):
    np.savez(tmp_path / "obj.npz", spikes=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="not a readable .npz"):
        read_spikes(tmp_path / "obj.npz")


# ---------------------------------------------------------------------------------------------
# .h5 recordings


def test_h5_recording_roundtrip_with_image(tmp_path):
    s = rand_spikes((25, 9, 13), seed=10)
    img = torch.rand(1, 9, 13, generator=torch.Generator().manual_seed(2))
    p = write_spikes(tmp_path / "r.h5", s, image=img, frame_period_s=30e-6)
    rec = read_recording(p)
    assert torch.equal(rec.spikes, s) and torch.equal(rec.image, img[0]) and rec.frame_period_s == 30e-6
    assert torch.equal(read_spikes(p, start_frame=3, num_frames=4), s[3:7])
    with pytest.raises(ValueError, match="^index"):
        read_spikes(p, index=0)


def test_h5_unpacked_foreign_recording_is_read(tmp_path):
    s = rand_spikes((6, 4, 5), seed=12)
    with h5py.File(tmp_path / "plain.h5", "w") as f:
        f["spikes"] = s.numpy().astype(np.uint8)
    assert torch.equal(read_spikes(tmp_path / "plain.h5"), s)
    with h5py.File(tmp_path / "plain3.h5", "w") as f:
        f["spikes"] = np.full((2, 2, 2), 3, np.uint8)
    with pytest.raises(ValueError, match="0 or 1"):
        read_spikes(tmp_path / "plain3.h5")


def test_h5_without_spikes_dataset_is_refused(tmp_path):
    with h5py.File(tmp_path / "foreign.h5", "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(ValueError, match="no 'spikes' dataset"):
        read_spikes(tmp_path / "foreign.h5")


# ---------------------------------------------------------------------------------------------
# writing: validation and atomicity


@pytest.mark.parametrize("kwargs, name", [
    ({"spikes": torch.full((2, 3, 3), 2)}, "spikes"),
    ({"spikes": torch.tensor([[[float("nan")]]])}, "spikes"),
    ({"spikes": torch.zeros(2, 2, 3, 3, dtype=torch.bool)}, "spikes"),
    ({"spikes": torch.zeros(0, 3, 3, dtype=torch.bool)}, "spikes"),
    ({"image": torch.zeros(4, 4)}, "image"),
    ({"image": torch.full((3, 3), float("nan"))}, "image"),
    ({"image": torch.full((3, 3), -0.5)}, "image"),
    ({"frame_period_s": 0.0}, "frame_period_s"),
    ({"frame_period_s": float("nan")}, "frame_period_s"),
    ({"label": 1.5}, "label"),
    ({"metadata": {"x": object()}}, "metadata"),
])
def test_write_rejects_bad_input_naming_the_argument(tmp_path, kwargs, name):
    args = {"spikes": torch.zeros(2, 3, 3, dtype=torch.bool)} | kwargs
    spikes = args.pop("spikes")
    with pytest.raises(ValueError) as e:
        write_spikes(tmp_path / "x.npz", spikes, **args)
    assert str(e.value).startswith(name)
    assert list(tmp_path.iterdir()) == []


def test_unknown_extension_and_missing_file():
    with pytest.raises(ValueError, match="unknown spike file extension"):
        read_spikes("x.mp4")
    with pytest.raises(FileNotFoundError):
        read_spikes("/nonexistent/x.npz")


def test_failed_write_leaves_neither_file_nor_temporary(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(io, "_write_npz", boom)
    with pytest.raises(OSError):
        write_spikes(tmp_path / "x.npz", torch.zeros(2, 3, 3, dtype=torch.bool))
    assert list(tmp_path.iterdir()) == []


def test_write_replaces_existing_file_atomically(tmp_path):
    p = tmp_path / "x.dat"
    write_spikes(p, torch.ones(2, 4, 8, dtype=torch.bool))
    with pytest.raises(FileExistsError, match="already exists; it is kept"):
        write_spikes(p, torch.zeros(3, 4, 8, dtype=torch.bool))
    write_spikes(p, torch.zeros(3, 4, 8, dtype=torch.bool), overwrite=True)
    assert p.read_bytes() == bytes(12) and sorted(x.name for x in tmp_path.iterdir()) == ["x.dat"]


# ---------------------------------------------------------------------------------------------
# info


def test_file_info_reports_shape_and_rates(tmp_path):
    s = torch.zeros(4, 2, 8, dtype=torch.bool)
    s[0, 0, :4] = True   # frame 0: 4 of 16 pixels
    s[3] = True          # frame 3: all
    info = file_info(write_spikes(tmp_path / "x.npz", s))
    assert info["shape"] == [4, 2, 8] and info["kind"] == "recording"
    assert info["frame_rate_min"] == 0.0 and info["frame_rate_max"] == 1.0
    assert info["mean_rate"] == pytest.approx((4 + 16) / 64)
    json.dumps(info)
    text = format_info(info)
    assert "[T, H, W] = [4, 2, 8]" in text and "mean 0.3125" in text


def test_cli_info_prints_json(tmp_path, capsys):
    import argparse
    p = write_spikes(tmp_path / "x.dat", torch.ones(2, 4, 8, dtype=torch.bool))
    from spikingsim.cli import info
    args = info.add_arguments(argparse.ArgumentParser()).parse_args([str(p), "--height", "4", "--width", "8", "--json"])
    assert info.main(args) == 0
    assert json.loads(capsys.readouterr().out)["mean_rate"] == 1.0


# ---------------------------------------------------------------------------------------------
# fuzzing: damaged files raise ValueError (or read as valid data), never crash or hang

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _check_result(rec: Recording) -> None:
    s = rec.spikes
    assert s.dtype == torch.bool and s.ndim == 3 and min(s.shape) >= 1


def _template(tmp_path: Path, suffix: str) -> bytes:
    s = rand_spikes((6, 8, 10), seed=13)
    p = tmp_path / f"template{suffix}"
    if not p.exists():
        write_spikes(p, s, **({} if suffix == ".dat" else {"image": torch.full((8, 10), 0.5), "label": 2}))
    return p.read_bytes()


def _mutate(data: bytes, cut: int, flips: list[tuple[int, int]]) -> bytes:
    b = bytearray(data[: max(0, len(data) - cut)])
    for pos, val in flips:
        if b:
            b[pos % len(b)] = val
    return bytes(b)


@pytest.mark.parametrize("suffix", [".dat", ".npz", ".h5"])
@FUZZ
@given(cut=st.integers(0, 4000), flips=st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 255)), max_size=6))
def test_damaged_files_raise_value_error_or_read_valid(tmp_path, suffix, cut, flips):
    data = _mutate(_template(tmp_path, suffix), cut, flips)
    p = tmp_path / f"fuzz{suffix}"
    p.write_bytes(data)
    try:
        rec = read_recording(p, 8, 10) if suffix == ".dat" else read_recording(p)
    except ValueError:
        return
    _check_result(rec)


@pytest.mark.parametrize("suffix", [".dat", ".npz", ".h5"])
@FUZZ
@given(data=st.binary(max_size=3000))
def test_random_bytes_raise_value_error_or_read_valid(tmp_path, suffix, data):
    p = tmp_path / f"random{suffix}"
    p.write_bytes(data)
    try:
        rec = read_recording(p, 4, 4) if suffix == ".dat" else read_recording(p)
    except ValueError:
        return
    _check_result(rec)


def test_npz_truncated_zip_is_value_error(tmp_path):
    p = write_spikes(tmp_path / "x.npz", rand_spikes((5, 6, 6)))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable .npz"):
        read_spikes(p)
    assert zipfile.is_zipfile(tmp_path / "x.npz") is False
