"""What a new user's first session hits (issue 16): each test is one step of such a session and
asserts the behaviour, not only the absence of a crash."""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch

import spikingsim
import spikingsim.formats.h5store
import spikingsim.formats.io
from spikingsim.cli import main as cli
from spikingsim.data.transforms import SpikeDataset, ToSpikes, content_index, to_spikes

REPO = Path(__file__).resolve().parents[1]


def run_cli(capsys, *argv):
    rc = cli([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


# -- 1. transforms that cannot silently share noise -------------------------------------------

def test_compose_transform_gives_distinct_images_distinct_noise():
    # Compose([ToTensor(), ToSpikes(...)]) calls the transform without an index
    t = ToSpikes(frames=400, model="spikingsim", seed=0)
    black = torch.zeros(1, 16, 16)
    almost_black = black.clone()
    almost_black[0, 0, 0] = 1 / 255
    a, b = t(black), t(almost_black)
    # every pixel but one sees the same (zero) light, so the dark spikes differ only by noise
    assert not torch.equal(a[:, :, 1:], b[:, :, 1:])
    assert torch.equal(t(black), a)  # same image, same seed -> same spikes (reproducible epochs)


def test_compose_transform_is_independent_of_call_order_and_copies():
    import copy
    imgs = [torch.rand(1, 12, 12, generator=torch.Generator().manual_seed(k)) for k in range(4)]
    t = ToSpikes(frames=50, model="spikingsim", seed=3)
    forward = [t(x) for x in imgs]
    worker_copy = copy.deepcopy(t)  # what a DataLoader worker gets
    backward = [worker_copy(x) for x in reversed(imgs)][::-1]
    assert all(torch.equal(f, b) for f, b in zip(forward, backward))


def test_transform_with_index_equals_spike_dataset_item():
    ds = [(torch.rand(1, 10, 10, generator=torch.Generator().manual_seed(k)), k) for k in range(3)]
    sd = SpikeDataset(ds, 30, "spikingsim", seed=5)
    t = ToSpikes(frames=30, model="spikingsim", seed=5)
    for i in range(3):
        assert torch.equal(t(ds[i][0], index=i), sd[i][0])
        assert torch.equal(to_spikes(ds[i][0], 30, "spikingsim", seed=5, index=i), sd[i][0])
    # the content key never equals a dataset index
    assert content_index(ds[0][0]) >= 1 << 62


def test_to_spikes_keys_uint8_and_float_of_the_same_picture_alike():
    u8 = torch.randint(0, 256, (1, 9, 9), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    a = to_spikes(u8, 40, "pss", seed=1)
    b = to_spikes(u8.float() / 255.0, 40, "pss", seed=1)
    assert torch.equal(a, b)


def test_to_spikes_transform_is_frozen():
    t = ToSpikes(frames=10, model="ifm", seed=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.seed = 1
    before = dict(t.__dict__)
    t(torch.rand(1, 4, 4))
    assert t.__dict__.keys() == before.keys() and all(t.__dict__[k] is before[k] for k in before)


# -- Simulator.run validates like simulate -----------------------------------------------------

@pytest.mark.parametrize("bad, needle", [
    (float("nan"), "NaN"), (float("inf"), "NaN or inf"), (-1.0, "[0, 1]"), (7.0, "[0, 1]")])
def test_simulator_run_refuses_what_simulate_refuses(bad, needle):
    lum = torch.full((1, 4, 4), 0.5)
    lum[0, 1, 1] = bad
    with pytest.raises(ValueError, match="images") as e_sim:
        spikingsim.simulate(lum[:, None], 10, seed=0)
    with pytest.raises(ValueError) as e_run:
        spikingsim.Simulator("spikingsim", seed=0).run(lum, 10)
    assert str(e_run.value).startswith("luminance:") and needle in str(e_run.value)
    assert needle in str(e_sim.value)


def test_simulator_run_refuses_uint8_and_rgb_looking_input():
    with pytest.raises(ValueError, match="luminance: expected a float tensor.*to_luminance"):
        spikingsim.Simulator(seed=0).run(torch.zeros(1, 4, 4, dtype=torch.uint8), 5)
    rgb = torch.rand(3, 64, 64)
    with pytest.raises(ValueError, match=r"looks like one RGB image.*to_luminance\(image\)\[None\].*index=torch.arange\(3\)"):
        spikingsim.Simulator(seed=0).run(rgb, 5)
    # what the message says to pass works, and an explicit batch of three is accepted
    from spikingsim.simulation.luminance import to_luminance
    assert spikingsim.Simulator(seed=0).run(to_luminance(rgb)[None], 5).shape == (1, 5, 1, 64, 64)
    assert spikingsim.Simulator(seed=0, index=torch.arange(3)).run(rgb, 5).shape == (3, 5, 1, 64, 64)
    # simulate's batches of three stay batches of three
    assert spikingsim.simulate(torch.rand(3, 1, 8, 8), 5, seed=0).shape == (3, 5, 1, 8, 8)


# -- 4. a memory guard that counts the working tensors ----------------------------------------

_PEAK_SCRIPT = textwrap.dedent("""
    import json, sys, torch
    torch.set_num_threads(1)
    from spikingsim import simulate
    from spikingsim.simulation.engine import backend_for, estimate_memory_bytes
    from spikingsim import load_camera
    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    B, T, H, W, model = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    img = torch.rand(B, 1, H, W, generator=torch.Generator().manual_seed(0))
    cam = load_camera(model)
    simulate(torch.rand(1, 1, 4, 4), 2, model, seed=0)          # imports and lazy set-up
    base = max(status("VmHWM"), status("VmRSS"))
    out = simulate(img, T, model, seed=0)
    print(json.dumps({"peak": status("VmHWM") - base, "estimate": estimate_memory_bytes(B, T, H * W, backend=backend_for(model, "cpu"), drive_effects=len(cam.stage("scene")) + len(cam.stage("pixel")), one_shot=True)}))
""")


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("shape", [(1, 4, 600, 600, "released-code"), (2, 300, 300, 300, "spikingsim"),
                                   (1, 2, 1000, 1000, "emulated_vidar_monitor")])
def test_memory_estimate_covers_measured_peak(shape):
    # VmHWM (peak resident set) sees torch's allocations; tracemalloc / getrusage in-process do not
    r = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT, *map(str, shape)], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=300)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["peak"] <= m["estimate"], m          # the guard never lets through what it cannot hold
    assert m["estimate"] <= 3 * m["peak"], m      # ... and does not refuse what fits easily


def test_memory_guard_refuses_big_request_and_advises_what_works(monkeypatch):
    from spikingsim.simulation import engine
    monkeypatch.setattr(engine, "available_memory_bytes", lambda: int(18.2 / 0.8 * 2 ** 30))
    # the example: a 4000 x 4000 image for 1000 frames (15 GiB of spikes alone)
    with pytest.raises(ValueError) as e:
        engine.check_memory(1, 1000, 4000 * 4000)
    msg = str(e.value)
    assert msg.startswith("frames:") and "working state" in msg and "spikingsim simulate --out" not in msg
    n = int(msg.split("at most ")[1].split()[0])
    assert engine.estimate_memory_bytes(1, n, 4000 * 4000) <= int(18.2 * 2 ** 30)  # the advice fits
    assert engine.estimate_memory_bytes(1, n + 1, 4000 * 4000) > int(18.2 * 2 ** 30)
    assert "Simulator(model, seed=...).run(luminance, n)" in msg
    with pytest.raises(ValueError, match=r"batch_size: .*use batch_size=\d+ or smaller"):
        engine.check_memory(100000, 1000, 784, what="batch_size")
    # Simulator.run is guarded too, before allocating anything
    monkeypatch.setattr(engine, "available_memory_bytes", lambda: 1 << 20)
    with pytest.raises(ValueError, match="frames: 1 x 400 frames x 4096 pixels"):
        spikingsim.Simulator(seed=0).run(torch.zeros(1, 64, 64), 400)


# -- helpers: an image folder as a user has one ------------------------------------------------

def _png(path: Path, h: int, w: int, value: int = 128, seed: int = 0) -> None:
    from PIL import Image
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.clip(rng.normal(value, 30, (h, w)), 0, 255).astype(np.uint8)).save(path)


def _class_folder(root: Path, n: int = 4, size=(8, 8)) -> Path:
    for k in range(n):
        _png(root / ("cat" if k % 2 else "dog") / f"{k}.png", *size, seed=k)
    return root


# -- 2. never destroy a finished output --------------------------------------------------------

def test_convert_refuses_to_overwrite_a_finished_file(tmp_path, capsys):
    root = _class_folder(tmp_path / "imgs")
    out = tmp_path / "data.h5"
    def args(seed, *more):
        return ["convert", "--dataset", "image-folder", "--root", root, "--frames", 5, "--seed", seed,
                "--out", out, "--no-progress", *more]
    assert run_cli(capsys, *args(0))[0] == 0
    before = out.read_bytes()
    rc, _, err = run_cli(capsys, *args(1))  # another seed, same --out
    assert rc == 1 and "--out:" in err and "already exists" in err and "--overwrite" in err
    assert "overwrite=True" not in err and out.read_bytes() == before
    assert not Path(str(out) + ".partial").exists()
    rc, _, err = run_cli(capsys, *args(0, "--resume"))  # the same finished conversion: nothing to do
    assert rc == 0 and out.read_bytes() == before
    rc, _, err = run_cli(capsys, *args(1, "--resume"))  # --resume does not license replacing it either
    assert rc == 1 and "already exists" in err and out.read_bytes() == before
    assert run_cli(capsys, *args(1, "--overwrite"))[0] == 0
    assert out.read_bytes() != before
    from spikingsim.data.convert import convert
    with pytest.raises(FileExistsError, match="out: .*pass overwrite=True"):
        convert("image-folder", "train", out, root=root, frames=5, seed=0, progress=False)


def test_simulate_and_merge_refuse_to_overwrite(tmp_path, capsys):
    img = tmp_path / "a.png"
    _png(img, 6, 6)
    out = tmp_path / "a.npz"
    assert run_cli(capsys, "simulate", img, "--frames", 10, "--out", out)[0] == 0
    before = out.read_bytes()
    rc, stdout, err = run_cli(capsys, "simulate", img, "--frames", 20, "--out", out)
    assert rc == 1 and "already exists" in err and "--overwrite" in err and stdout == ""
    assert out.read_bytes() == before
    assert run_cli(capsys, "simulate", img, "--frames", 20, "--out", out, "--overwrite")[0] == 0
    assert spikingsim.formats.io.read_spikes(out).shape[0] == 20

    root = _class_folder(tmp_path / "imgs", n=4, size=(32, 32))  # 2 rows per 64 KiB chunk at 256 frames
    shards = []
    for i in range(2):
        shards.append(tmp_path / f"s{i}.h5")
        assert run_cli(capsys, "convert", "--dataset", "image-folder", "--root", root, "--frames", 256, "--seed", 0,
                       "--shard", f"{i}/2", "--out", shards[-1], "--no-progress")[0] == 0
    merged = tmp_path / "all.h5"
    merged.write_bytes(b"my thesis results")
    rc, _, err = run_cli(capsys, "merge", *shards, "--out", merged)
    assert rc == 1 and "--out:" in err and "already exists" in err and merged.read_bytes() == b"my thesis results"
    assert run_cli(capsys, "merge", *shards, "--out", merged, "--overwrite")[0] == 0
    assert len(spikingsim.formats.h5store.SpikeH5Dataset(merged)) == 4


def test_failed_conversion_says_resume_would_repeat_it(tmp_path):
    from spikingsim.data.convert import convert
    from spikingsim.formats.h5store import IncompleteFileError, SpikeH5Dataset

    class Bad(torch.utils.data.Dataset):  # item 300 is broken (e.g. after a bad normalisation)
        def __len__(self):
            return 320

        def __getitem__(self, i):
            return torch.full((1, 4, 4), 2.0 if i == 300 else 0.5), 0

    out = tmp_path / "bad.h5"
    with pytest.raises(ValueError, match="item 300"):
        convert(Bad(), "train", out, frames=3, seed=0, batch_size=64, progress=False)
    with pytest.raises(IncompleteFileError) as e:
        SpikeH5Dataset(out)
    msg = str(e.value)
    assert "stopped with an error resuming would repeat" in msg and "item 300" in msg and "--resume" not in msg
    # an interruption (not an error in the data) keeps the usual advice
    class Interrupted(Bad):
        def __getitem__(self, i):
            if i == 300:
                raise KeyboardInterrupt
            return torch.full((1, 4, 4), 0.5), 0
    out2 = tmp_path / "int.h5"
    with pytest.raises(KeyboardInterrupt):
        convert(Interrupted(), "train", out2, frames=3, seed=0, batch_size=64, progress=False)
    with pytest.raises(IncompleteFileError, match="with --resume"):
        SpikeH5Dataset(out2)


# -- 3. image folders as users have them -------------------------------------------------------

def test_mixed_size_folder_is_refused_up_front_naming_size(tmp_path, capsys):
    root = tmp_path / "imgs"
    _png(root / "a" / "0.png", 8, 8)
    _png(root / "a" / "1.png", 10, 12)
    _png(root / "b" / "2.png", 8, 8)
    out = tmp_path / "x.h5"
    rc, _, err = run_cli(capsys, "convert", "--dataset", "image-folder", "--root", root, "--frames", 4,
                         "--seed", 0, "--out", out, "--no-progress")
    assert rc == 1 and "--size" in err and "different sizes" in err and "stack expects" not in err
    assert not out.exists() and not Path(str(out) + ".partial").exists()  # refused before any work
    rc, _, err = run_cli(capsys, "convert", "--dataset", "image-folder", "--root", root, "--frames", 4,
                         "--seed", 0, "--out", out, "--no-progress", "--size", "8,8")
    assert rc == 0, err
    ds = spikingsim.formats.h5store.SpikeH5Dataset(out)
    assert len(ds) == 3 and ds[1][0].shape == (4, 1, 8, 8)
    from spikingsim.data.datasets import get_dataset
    with pytest.raises(ValueError, match="^size: .*--size HxW"):
        get_dataset("image-folder", root=root)
    assert get_dataset("image-folder", root=root, size=(5, 6))[1][0].shape == (1, 5, 6)


def test_flat_folder_gets_label_minus_one_or_labels_from_csv(tmp_path, capsys):
    from spikingsim.data.datasets import get_dataset
    root = tmp_path / "flat"
    for k in range(3):
        _png(root / f"img{k}.png", 6, 7, value=40 * k + 20, seed=k)
    ds = get_dataset("image-folder", root=root)
    assert len(ds) == 3 and [ds[i][1] for i in range(3)] == [-1, -1, -1]
    assert ds[0][0].shape == (1, 6, 7)
    csv = tmp_path / "labels.csv"
    csv.write_text("filename,label\nimg2.png,7\nimg0.png,3\n")
    ds = get_dataset("image-folder", root=root, labels_csv=csv)
    assert [ds[i][1] for i in range(len(ds))] == [7, 3]
    assert torch.equal(ds[1][0], get_dataset("image-folder", root=root)[0][0])  # img0 in both
    out = tmp_path / "flat.h5"
    assert run_cli(capsys, "convert", "--dataset", "image-folder", "--root", root, "--labels", csv,
                   "--frames", 4, "--seed", 0, "--out", out, "--no-progress")[0] == 0
    assert [spikingsim.formats.h5store.SpikeH5Dataset(out)[i][1] for i in range(2)] == [7, 3]
    csv.write_text("img0.png,3\nmissing.png,1\n")
    rc, _, err = run_cli(capsys, "convert", "--dataset", "image-folder", "--root", root, "--labels", csv,
                         "--frames", 4, "--seed", 0, "--out", tmp_path / "y.h5", "--no-progress")
    assert rc == 1 and err.count("--labels:") == 1 and "labels.csv:2" in err and "missing.png" in err


def test_numpy_images_in_hwc_layout_are_accepted():
    rng = np.random.default_rng(0)
    hwc = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    chw = torch.from_numpy(hwc).permute(2, 0, 1).contiguous()
    a = spikingsim.simulate(hwc, 30, "spikingsim", seed=0)
    assert a.shape == (30, 1, 20, 30) and torch.equal(a, spikingsim.simulate(chw, 30, "spikingsim", seed=0))
    rgba = np.concatenate([hwc, np.full((20, 30, 1), 255, np.uint8)], axis=2)  # alpha is dropped
    assert torch.equal(spikingsim.simulate(rgba, 30, "spikingsim", seed=0), a)
    batch = np.stack([hwc, hwc[::-1]])  # [B, H, W, C]
    assert spikingsim.simulate(batch, 5, "pss", seed=0).shape == (2, 5, 1, 20, 30)
    # numpy channel-first (last dim not 1/3/4) keeps working; torch stays channel-first always
    assert spikingsim.simulate(np.ascontiguousarray(chw.numpy()), 30, "spikingsim", seed=0).equal(a)
    gray_hw1 = hwc[..., :1]
    assert spikingsim.simulate(gray_hw1, 5, "pss", seed=0).shape == (5, 1, 20, 30)


# -- 5. every CLI error names the flag the user typed ------------------------------------------

def test_cli_errors_name_flags_not_parameters(tmp_path, capsys):
    root = _class_folder(tmp_path / "imgs", n=3)
    base = ["convert", "--frames", 3, "--seed", 0, "--out", tmp_path / "o.h5", "--no-progress"]
    rc, _, err = run_cli(capsys, *base, "--dataset", "image-folder", "--root", root, "--shard", "0/4", "--limit", 3)
    assert rc == 1 and err.startswith("spikingsim convert: error: --shard: shard 0/4 is empty: 3 rows")
    assert "n_rows" not in err
    rc, _, err = run_cli(capsys, *base, "--dataset", "nope")
    assert rc == 1 and "--dataset: expected one of" in err and "name_or_dataset" not in err
    afile = tmp_path / "afile"
    afile.write_text("x")
    rc, _, err = run_cli(capsys, *base, "--dataset", "mnist", "--root", afile)
    assert rc == 1 and f"--root: '{afile}' is a file" in err and "Errno" not in err
    rc, _, err = run_cli(capsys, *base, "--dataset", "image-folder")
    assert rc == 1 and err.startswith("spikingsim convert: error: --root: image-folder needs")
    # simulate: a frame folder without timing
    frames = tmp_path / "frames"
    _png(frames / "0001.png", 4, 4)
    _png(frames / "0002.png", 4, 4)
    rc, _, err = run_cli(capsys, "simulate", frames, "--out", tmp_path / "v.npz")
    assert rc == 1 and err.startswith("spikingsim simulate: error: --fps:") and "--fps ..." in err
    assert "fps=" not in err and "timestamps=" not in err
    # reconstruct a multi-row dataset without choosing a row: there is no --index, say REC#i
    rc, _, err = run_cli(capsys, "reconstruct", _h5(tmp_path), "--out", tmp_path / "r.png")
    assert rc == 1 and "REC:" in err and "#i'" in err and "index=" not in err


def _h5(tmp_path: Path) -> Path:
    root = _class_folder(tmp_path / "imgs2", n=2)
    out = tmp_path / "two.h5"
    assert cli(["convert", "--dataset", "image-folder", "--root", str(root), "--frames", "3", "--seed", "0",
                "--out", str(out), "--no-progress"]) == 0
    return out


def test_camera_yaml_errors_give_file_line_and_key(tmp_path, capsys):
    img = tmp_path / "a.png"
    _png(img, 4, 4)
    bad = tmp_path / "cam.yaml"
    bad.write_text("name: mine\nbase: integrate-and-fire\nsensor:\n  substeps: [125\n")
    rc, _, err = run_cli(capsys, "simulate", img, "--frames", 3, "--model", bad, "--out", tmp_path / "a.npz")
    assert rc == 1 and f"--model: {bad}:5:1 (opened at line 4): key 'substeps': invalid YAML" in err, err
    bad.write_text("name: mine\nbase: integrate-and-fire\nsensor:\n  substeps: 125\n  substep: 3\n")
    rc, _, err = run_cli(capsys, "simulate", img, "--frames", 3, "--model", bad, "--out", tmp_path / "a.npz")
    assert rc == 1 and f"{bad}:5: key 'sensor.substep'" in err and "unknown field" in err
    bad.write_text("name: mine\neffects:\n  - name: flicker\n    frequency_hz: 100\n  - name: threshold_noise\n"
                   "    sigmaa: 0.1\n")
    with pytest.raises(ValueError, match=rf"^model: {bad}:6: key 'effects.sigmaa': effects.threshold_noise"):
        spikingsim.load_camera(bad)


def test_training_config_errors_give_file_line_and_key(tmp_path):
    from training.train import load_config
    cfg = tmp_path / "c.yaml"
    cfg.write_text("model: ann\ntrain:\n  epochs: 2\n  lr: [0.1\n")
    with pytest.raises(ValueError, match=rf"^config: {cfg}:5:1 \(opened at line 4\): key 'lr': invalid YAML"):
        load_config(cfg)
    from training.train import run
    cfg.write_text("model: ann\ndata:\n  train: {path: x.h5}\ntrain:\n  epochs: 0\n")
    args = argparse.Namespace(config=str(cfg), out=str(tmp_path / "o"), threads=None, no_progress=True, resume=False)
    with pytest.raises(ValueError, match=rf"^config: {cfg}:5: key 'train.epochs': .*epochs must be an int >= 1"):
        run(args)


# -- 6. validate / diagnose / reconstruct: outputs and help -------------------------------------

def _static_recording(tmp_path: Path) -> Path:
    g = torch.linspace(0.1, 0.9, 24 * 32).reshape(24, 32)
    rec = tmp_path / "rec.npz"
    spikingsim.formats.io.write_spikes(rec, spikingsim.simulate(g, 400, "ifm", seed=1)[:, 0])
    return rec


def test_validate_one_window_plot_only_into_a_new_folder(tmp_path, capsys):
    rec = _static_recording(tmp_path)
    plot, md = tmp_path / "new" / "deeper" / "t.png", tmp_path / "other" / "t.md"
    rc, out, err = run_cli(capsys, "validate", rec, "--windows", 10, "--models", "ifm,pss", "--no-progress",
                           "--curve-frames", 60, "--curve-pixels", 64, "--plot", plot, "--markdown", md)
    assert rc == 0, err
    assert plot.stat().st_size > 10_000 and md.exists() and not list(tmp_path.rglob("*.json"))
    text = md.read_text()
    assert "grows with the window" not in text and "at every window" not in text and "over the windows" not in text
    assert "at 10 ms" in text
    rc, _, err = run_cli(capsys, "validate", rec, "--windows", 10)
    assert rc == 1 and "--json" in err and "--plot" in err and "--markdown" in err


def test_diagnose_without_any_output_is_refused_before_reading(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "diagnose", tmp_path / "missing.npz", "--model", "ifm")
    assert rc == 1 and "no output asked for" in err and "--report" in err and "--camera-out" in err


def test_diagnose_region_cuts_the_recording_and_bad_regions_name_the_flag(tmp_path, capsys):
    from spikingsim.cli import diagnose as dcli
    rec = _static_recording(tmp_path)                                   # 24 x 32 pixels, 400 frames
    seen = {}

    def fake(spikes, model, **kw):                                      # what diagnose() is given
        seen["shape"] = spikes.shape
        raise RuntimeError("stop here")
    with mock.patch("spikingsim.diagnosis.fit.diagnose", fake):
        rc, _, err = run_cli(capsys, "diagnose", rec, "--model", "ifm", "--json", tmp_path / "d.json",
                             "--region", "4:20,:", "--no-progress")
    assert rc == 1 and "stop here" in err and seen["shape"] == (400, 16, 32)
    spikes = np.zeros((5, 24, 32), bool)
    spikes[:, 3, 7] = True
    cut, img, _ = dcli.crop_to_region(spikes, np.ones((24, 32), np.float32), dcli.region("3:10,7:"))
    assert cut.shape == (5, 7, 25) and cut[:, 0, 0].all() and cut.sum() == 5 and img.shape == (7, 25)
    for bad, words in (("10:4,:", "start < end"), ("4:20", "ROWS,COLS"), ("a:b,:", "integer"),
                       ("-1:4,:", "0 <= start")):
        with pytest.raises(SystemExit) as e:                              # argparse: usage error, exit 2
            run_cli(capsys, "diagnose", rec, "--model", "ifm", "--json", tmp_path / "d.json", f"--region={bad}")
        err = capsys.readouterr().err
        assert e.value.code == 2 and "--region" in err and words in err, (bad, err)
    rc, _, err = run_cli(capsys, "diagnose", rec, "--model", "ifm", "--json", tmp_path / "d.json",
                         "--region", "0:30,:", "--no-progress")
    assert rc == 1 and "--region" in err and "24 rows" in err


def test_reconstruct_creates_the_output_folder(tmp_path, capsys):
    rec = _static_recording(tmp_path)
    out = tmp_path / "a" / "b" / "tfw.png"
    assert run_cli(capsys, "reconstruct", rec, "--out", out)[0] == 0 and out.stat().st_size > 0


def test_every_flag_has_help_with_its_default_and_choices(capsys):
    from spikingsim.cli import build_parser
    parser = build_parser()
    for name, sub in parser.subcommands.items():
        text = sub.format_help()
        for a in sub._actions:
            if a.dest == "help":
                continue
            assert a.help, f"{name} {a.option_strings or a.dest} has no help"
            if a.default is not None and a.default is not False and a.default != argparse.SUPPRESS \
                    and a.option_strings:
                assert "default" in sub._get_formatter()._format_action(a).lower(), (name, a.dest)
    convert = " ".join(parser.subcommands["convert"].format_help().split())  # unwrapped
    model = next(a for a in parser.subcommands["convert"]._actions if a.dest == "model")
    assert "(default: spikingsim)" in convert and all(p in model.help for p in spikingsim.preset_names())
    assert "overlaps train" in convert and "{train,test,valid,all}" in convert
    assert "(default: 256)" in convert  # --batch-size


class _BadItem300(torch.utils.data.Dataset):
    """Item 300 is out of range (as after a bad normalisation); picklable for DataLoader workers."""

    def __len__(self):
        return 320

    def __getitem__(self, i):
        return torch.full((1, 4, 4), 2.0 if i == 300 else 0.5), 0


def test_failed_conversion_in_a_worker_reports_the_original_error(tmp_path):
    from spikingsim.data.convert import convert
    from spikingsim.formats.h5store import IncompleteFileError, SpikeH5Dataset
    out = tmp_path / "bad.h5"
    with pytest.raises(ValueError):
        convert(_BadItem300(), "train", out, frames=3, seed=0, batch_size=64, workers=1, progress=False)
    with pytest.raises(IncompleteFileError) as e:
        SpikeH5Dataset(out)
    msg = str(e.value)
    assert "item 300: image: float images must lie in [0, 1]" in msg and "Caught" not in msg
    assert "--resume" not in msg
