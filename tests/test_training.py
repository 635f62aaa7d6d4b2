"""Tests of the training package: LeNet-5 variants, data, training loop, checkpoints, evaluation."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import spikingsim
from training.data import (PackedSpikes, RecordingFolder, iterate_batches, load_h5, pack_spikes,
                           subset_indices, unpack_spikes)
from training.evaluate import evaluate_model, main as evaluate_main, wilson_interval
from training.models import LeNet5SNN, build_model, count_parameters, lif_sequence, resolve_input_scale
from training.train import (load_checkpoint, model_from_checkpoint, save_checkpoint, train_model,
                            train_step, training_camera)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """The tensors here are tiny; with other jobs on the 2 cores, 2 OpenMP threads spin-wait on
    each other (measured 10x slower per training step than 1 thread under load)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def write_tiny_h5(path: Path, spikes: np.ndarray, labels: list[int]) -> Path:
    """Write an HDF5 spike dataset by hand, straight from the docs/design.md schema.

    ``spikes`` is bool ``[N, T, H, W]``; each frame is flattened row-major and packed LSB first
    (``np.packbits(bitorder="little")``), giving uint8 ``[N, T, ceil(H*W/8)]``.
    """
    n, t, h, w = spikes.shape
    packed = np.packbits(spikes.reshape(n, t, h * w), axis=-1, bitorder="little")
    with h5py.File(path, "w") as f:
        f.create_dataset("spikes", data=packed, chunks=(1, t, packed.shape[-1]), compression="gzip")
        f.create_dataset("labels", data=np.asarray(labels, np.int64))
        f.attrs.update({"height": h, "width": w, "frames": t, "frame_period_s": 25e-6,
                        "bitorder": "little", "model": "hand-written", "config": "{}", "seed": 0,
                        "source": "test", "split": "test", "spikingsim_version": "test",
                        # the writer's bookkeeping: spikingsim.formats.h5store reads finished files only
                        "complete": True, "rows_done": n, "kind": "dataset"})
    return path


def random_spike_dataset(n: int, t: int, seed: int) -> PackedSpikes:
    """Class-dependent Bernoulli spikes: label k lights the k-th horizontal band brighter."""
    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(0, 10, (n,), generator=g)
    rate = torch.full((n, 1, 1, 28, 28), 0.05)
    for i, k in enumerate(labels.tolist()):
        rate[i, 0, 0, 2 + 2 * k: 4 + 2 * k, :] = 0.6
    spikes = torch.rand(n, t, 1, 28, 28, generator=g) < rate
    return PackedSpikes(pack_spikes(spikes), labels, 28, 28)


def tiny_config(**train) -> dict:
    tr = {"epochs": 2, "batch_size": 8, "lr": 1e-3, "seed": 3, "device": "cpu", "log_every": 1}
    tr.update(train)
    return {"model": {"variant": "ann", "input_scale": 2.0}, "train": tr}


class _CrashAfter(torch.utils.data.Dataset):
    """Wraps a dataset and raises after ``limit`` batches, to simulate a killed run."""

    def __init__(self, base: PackedSpikes, limit: int) -> None:
        self.base, self.limit, self.calls = base, limit, 0

    def __len__(self) -> int:
        return len(self.base)

    def get_batch(self, idx):
        self.calls += 1
        if self.calls > self.limit:
            raise KeyboardInterrupt("simulated crash")
        return self.base.get_batch(idx)


# ---------------------------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["ann", "snn"])
@pytest.mark.parametrize("dtype", [torch.bool, torch.float32])
def test_both_variants_map_spike_batches_to_ten_logits(variant, dtype):
    model = build_model(variant, seed=0)
    spikes = (torch.rand(3, 5, 1, 28, 28, generator=torch.Generator().manual_seed(0)) < 0.3).to(dtype)
    out = model(spikes)
    assert out.shape == (3, 10)
    assert out.dtype == torch.float32
    assert torch.isfinite(out).all()


@pytest.mark.parametrize("variant", ["ann", "snn"])
def test_parameter_count_matches_32c5_ap2_64c5_ap2_fc256_fc10(variant):
    # by hand: weights + biases of each layer; pooling has no parameters
    conv1 = 32 * 1 * 5 * 5 + 32            # 832
    conv2 = 64 * 32 * 5 * 5 + 64           # 51,264
    # 28 -5+1 = 24, pool -> 12, -5+1 = 8, pool -> 4: the flattened features are 64 * 4 * 4
    fc1 = (64 * 4 * 4) * 256 + 256         # 262,400
    fc2 = 256 * 10 + 10                    # 2,570
    assert count_parameters(build_model(variant)) == conv1 + conv2 + fc1 + fc2 == 317_066


def test_ann_sees_only_the_tfw_rate_of_the_spikes():
    # two spike trains with the same per-pixel counts in a different order give the same logits
    g = torch.Generator().manual_seed(1)
    a = torch.rand(2, 6, 1, 28, 28, generator=g) < 0.4
    b = a.flip(1)
    model = build_model("ann", seed=0)
    torch.testing.assert_close(model(a), model(b))


def test_snn_depends_on_spike_order():
    g = torch.Generator().manual_seed(1)
    a = torch.rand(2, 6, 1, 28, 28, generator=g) < 0.4
    model = build_model("snn", seed=0, input_scale=3.0)
    assert not torch.allclose(model(a), model(a.flip(1)))


def test_lif_fires_at_the_rate_of_a_constant_current():
    # no leak, I = 0.25 per frame and threshold 1: a spike every 4th frame, exactly
    s = lif_sequence(torch.full((1, 40, 1), 0.25), beta=1.0, threshold=1.0)
    assert s[0, :, 0].tolist() == [0.0, 0.0, 0.0, 1.0] * 10


def test_same_seed_gives_same_initial_weights_and_leaves_global_rng_alone():
    before = torch.random.get_rng_state()
    m1, m2 = build_model("ann", seed=7), build_model("ann", seed=7)
    assert torch.equal(torch.random.get_rng_state(), before)
    for p1, p2 in zip(m1.parameters(), m2.parameters()):
        assert torch.equal(p1, p2)
    assert not torch.equal(build_model("ann", seed=8).conv1.weight, m1.conv1.weight)


def test_bad_model_inputs_raise_value_error_naming_the_argument():
    model = build_model("ann")
    with pytest.raises(ValueError, match="spikes"):
        model(torch.zeros(2, 5, 28, 28))
    with pytest.raises(ValueError, match="spikes"):
        model(torch.full((1, 2, 1, 28, 28), float("nan")))
    with pytest.raises(ValueError, match="variant"):
        build_model("cnn")
    with pytest.raises(ValueError, match="beta"):
        LeNet5SNN(beta=1.5)
    with pytest.raises(ValueError, match="not accepted"):
        build_model("ann", beta=0.5)


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("variant", ["ann", "snn"])
def test_one_training_step_decreases_loss_on_a_fixed_batch(variant):
    ds = random_spike_dataset(16, 4, seed=0)
    spikes, labels = ds.get_batch(torch.arange(16))
    kw = {"input_scale": 2.0} if variant == "ann" else {"input_scale": 3.0}
    model = build_model(variant, seed=0, **kw)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss0, _ = train_step(model, opt, spikes, labels)
    loss1 = torch.nn.functional.cross_entropy(model(spikes), labels).item()
    assert loss1 < loss0


def test_training_learns_a_separable_spike_task(tmp_path):
    train, test = random_spike_dataset(400, 8, seed=1), random_spike_dataset(200, 8, seed=2)
    model, state = train_model(train, tiny_config(epochs=3, batch_size=32, log_every=5),
                               tmp_path / "c.pt", progress=False)
    res = evaluate_model(model, test)
    # ten bands of 0.6 vs 0.05 spikes/frame are trivially separable; chance is 0.1
    assert res["accuracy"] > 0.9
    assert state["finished"] and state["epoch"] == 3


def test_checkpoint_round_trip_reproduces_outputs(tmp_path):
    ds = random_spike_dataset(24, 4, seed=0)
    model, state = train_model(ds, tiny_config(epochs=1), tmp_path / "c.pt", progress=False)
    loaded = load_checkpoint(tmp_path / "c.pt")
    assert loaded["variant"] == "ann" and loaded["model_kwargs"] == {"input_scale": 2.0}
    assert loaded["config"] == tiny_config(epochs=1)
    rebuilt = model_from_checkpoint(loaded)
    x, _ = ds.get_batch(torch.arange(24))
    assert torch.equal(model(x), rebuilt(x))


@pytest.mark.parametrize("camera", ["spikingsim", "pss-lee2020", "configs/test_cameras/defocused_dim_monitor.yaml"])
def test_auto_input_scale_is_one_over_the_training_cameras_white_rate(camera):
    import spikingsim

    white = float(spikingsim.load_camera(camera).expected_rate(1.0))
    cfg = resolve_input_scale({"variant": "ann", "input_scale": "auto"}, camera)
    assert cfg == {"variant": "ann", "input_scale": pytest.approx(1.0 / white, rel=1e-12)}
    # a number is kept as given, whatever the camera
    assert resolve_input_scale({"input_scale": 2.0}, camera) == {"input_scale": 2.0}


def test_auto_input_scale_resolves_from_the_datasets_camera_and_stays_with_the_checkpoint(tmp_path):
    ds = random_spike_dataset(24, 4, seed=0)
    cfg = dict(tiny_config(epochs=1), model={"variant": "ann", "input_scale": "auto"})
    with pytest.raises(ValueError, match="input_scale 'auto' needs the training data's camera"):
        train_model(ds, cfg, tmp_path / "a.pt", progress=False)
    ds.meta["simulator"] = "pss-lee2020"  # what make_dataset records
    train_model(ds, cfg, tmp_path / "b.pt", progress=False)
    state = load_checkpoint(tmp_path / "b.pt")
    assert state["model_kwargs"] == {"input_scale": 1.0} and state["config"]["model"]["input_scale"] == "auto"
    # a spikingsim-convert file stores its camera config as JSON in the ``config`` attribute
    ds.meta = {"config": json.dumps(spikingsim.load_camera("spikingsim").to_dict()), "model": "ignored"}
    assert training_camera(ds)["base"] == "integrate-and-fire"


def test_resume_after_a_crash_continues_with_identical_losses_and_weights(tmp_path):
    ds = random_spike_dataset(40, 4, seed=0)
    cfg = tiny_config(epochs=3)
    ref_model, ref = train_model(ds, cfg, tmp_path / "a" / "c.pt", log_csv=tmp_path / "a" / "log.csv",
                                 progress=False)
    # 5 batches per epoch; crash in the middle of epoch 2 (after the epoch-1 checkpoint)
    with pytest.raises(KeyboardInterrupt):
        train_model(_CrashAfter(ds, 7), cfg, tmp_path / "b" / "c.pt", log_csv=tmp_path / "b" / "log.csv",
                    progress=False)
    assert load_checkpoint(tmp_path / "b" / "c.pt")["epoch"] == 1
    with pytest.raises(ValueError, match="already exists"):
        train_model(ds, cfg, tmp_path / "b" / "c.pt", progress=False)
    model, state = train_model(ds, cfg, tmp_path / "b" / "c.pt", log_csv=tmp_path / "b" / "log.csv",
                               resume=True, progress=False)
    assert [r["loss"] for r in state["log"]] == [r["loss"] for r in ref["log"]]
    assert [r["step"] for r in state["log"]] == list(range(1, 16))
    for k, v in ref_model.state_dict().items():
        assert torch.equal(v, model.state_dict()[k]), k
    with open(tmp_path / "b" / "log.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["epoch", "step", "loss", "train_acc", "lr", "seconds"]
    assert [float(r["loss"]) for r in rows] == [r["loss"] for r in ref["log"]]


def test_resume_refuses_a_checkpoint_of_another_config(tmp_path):
    ds = random_spike_dataset(16, 2, seed=0)
    train_model(ds, tiny_config(epochs=1), tmp_path / "c.pt", progress=False)
    with pytest.raises(ValueError, match="different"):
        train_model(ds, tiny_config(epochs=1, lr=5e-3), tmp_path / "c.pt", resume=True, progress=False)


def test_checkpoint_write_is_atomic(tmp_path):
    p = save_checkpoint(tmp_path / "c.pt", {"x": 1})
    assert p.is_file() and not (tmp_path / "c.pt.tmp").exists()
    with pytest.raises(ValueError, match="checkpoint"):
        load_checkpoint(p)  # not a training checkpoint
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------

def test_packing_is_row_major_lsb_first():
    s = np.zeros((1, 1, 3, 4), bool)
    s[0, 0, 0, 1] = True       # flat index 1 -> byte 0, bit 1
    s[0, 0, 2, 3] = True       # flat index 11 -> byte 1, bit 3
    assert pack_spikes(s).tolist() == [[[2, 8]]]
    assert torch.equal(unpack_spikes(pack_spikes(s), 3, 4)[:, :, 0], torch.from_numpy(s))


def test_h5_reader_returns_the_spikes_and_labels_written_by_hand(tmp_path):
    g = np.random.default_rng(0)
    spikes = g.random((5, 3, 28, 28)) < 0.3
    p = write_tiny_h5(tmp_path / "t.h5", spikes, [1, 2, 3, 4, 5])
    ds = load_h5(p)
    assert len(ds) == 5 and ds.frames == 3
    x, y = ds[2]
    assert x.dtype == torch.bool and x.shape == (3, 1, 28, 28) and y == 3
    assert np.array_equal(x[:, 0].numpy(), spikes[2])
    xb, yb = ds.get_batch([4, 0])
    assert np.array_equal(xb[:, :, 0].numpy(), spikes[[4, 0]]) and yb.tolist() == [5, 1]


def test_h5_reader_rejects_files_outside_the_schema(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.h5"):
        load_h5(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="junk.h5"):
        load_h5(tmp_path / "junk.h5")
    with h5py.File(tmp_path / "nolabels.h5", "w") as f:
        f.create_dataset("spikes", data=np.zeros((1, 1, 98), np.uint8))
        f.attrs.update({"height": 28, "width": 28, "frames": 1})
    with pytest.raises(ValueError, match="labels"):
        load_h5(tmp_path / "nolabels.h5")
    with h5py.File(tmp_path / "wrongbytes.h5", "w") as f:
        f.create_dataset("spikes", data=np.zeros((1, 1, 90), np.uint8))
        f.create_dataset("labels", data=np.zeros(1, np.int64))
        f.attrs.update({"height": 28, "width": 28, "frames": 1})
    with pytest.raises(ValueError, match="bytes"):
        load_h5(tmp_path / "wrongbytes.h5")


def test_recording_folder_reads_npz_and_flipped_dat_files(tmp_path):
    g = np.random.default_rng(1)
    a, b = (g.random((4, 28, 28)) < 0.3).astype(np.uint8), (g.random((4, 28, 28)) < 0.3).astype(np.uint8)
    np.savez(tmp_path / "d0.npz", spikes=a, label=7)
    folder = RecordingFolder(tmp_path)
    x, y = folder[0]
    assert y == 7 and x.dtype == torch.bool and np.array_equal(x[:, 0].numpy(), a)

    dat = tmp_path / "dat"
    dat.mkdir()
    # Vidar .dat: rows bottom-to-top, then row-major LSB-first packing per frame
    raw = np.packbits(b[:, ::-1].reshape(4, -1), axis=-1, bitorder="little")
    raw.tofile(dat / "rec1.dat")
    (dat / "labels.csv").write_text("name,label\nrec1.dat,4\n")
    folder = RecordingFolder(dat, height=28, width=28)
    x, y = folder[0]
    assert y == 4 and np.array_equal(x[:, 0].numpy().astype(np.uint8), b)
    # without height/width a .dat is read as a 250 x 400 Vidar stream: 392 bytes is not a frame
    with pytest.raises(ValueError):
        RecordingFolder(dat)[0]
    (dat / "labels.csv").write_text("name,label\nother.dat,4\n")
    with pytest.raises(ValueError, match="rec1.dat"):
        RecordingFolder(dat, height=28, width=28)


def test_recording_folder_area_resizes_larger_frames(tmp_path):
    s = np.zeros((2, 56, 56), np.uint8)
    s[:, :2, :2] = 1                         # one 2x2 block -> one 28x28 pixel fully on
    s[:, 2, 2] = 1                           # a quarter of the next block
    np.savez(tmp_path / "big.npz", spikes=s, label=0)
    x, _ = RecordingFolder(tmp_path)[0]
    assert x.shape == (2, 1, 28, 28) and x.dtype == torch.float32
    assert x[0, 0, 0, 0] == 1.0 and x[0, 0, 1, 1] == 0.25 and float(x.sum()) == 2 * 1.25


def test_subset_is_seeded_sorted_and_without_repeats():
    a, b = subset_indices(10_000, 100, 5), subset_indices(10_000, 100, 5)
    assert torch.equal(a, b) and len(set(a.tolist())) == 100
    assert torch.equal(a, a.sort().values)
    assert not torch.equal(a, subset_indices(10_000, 100, 6))


def test_iterate_batches_stacks_items_of_datasets_without_get_batch():
    ds = random_spike_dataset(5, 2, seed=0)
    plain = [ds[i] for i in range(5)]
    got = list(iterate_batches(plain, 2, torch.tensor([4, 0, 2])))
    assert [y.tolist() for _, y in got] == [[ds[4][1], ds[0][1]], [ds[2][1]]]
    assert torch.equal(got[0][0][1], ds[0][0])


# ---------------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------------

def _threshold_model():
    """ANN whose decision is known by hand: class 1 if the digit has spikes, else class 0.

    conv1 ch0 = sum over the 5x5 window, conv2 ch0 = sum of ch0, fc1 unit 0 = sum of ch0; every
    other weight is zero. Spikes are >= 0, so all ReLUs pass and fc1[0] > 0 iff any spike exists.
    Logits: class 1 = fc1[0], class 0 = 0.5 (bias), classes 2..9 = -10.
    """
    model = build_model("ann", seed=0, input_scale=1.0)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.conv1.weight[0] = 1.0
        model.conv2.weight[0, 0] = 1.0
        model.fc1.weight[0, :16] = 1.0       # channel 0 of the flattened 64x4x4 features
        model.fc2.weight[1, 0] = 1.0
        model.fc2.bias[:] = -10.0
        model.fc2.bias[0] = 0.5
    return model


def test_evaluation_on_a_tiny_h5_gives_the_hand_computed_accuracy(tmp_path):
    spikes = np.zeros((5, 3, 28, 28), bool)
    spikes[1, 0, 14, 14] = True              # one spike is enough for class 1
    spikes[4] = True
    labels = [0, 1, 1, 0, 1]                 # predictions by hand: 0, 1, 0, 0, 1 -> 4 of 5 right
    p = write_tiny_h5(tmp_path / "t.h5", spikes, labels)
    model = _threshold_model()
    res = evaluate_model(model, load_h5(p), batch_size=2)
    assert res["n"] == 5 and res["correct"] == 4 and res["accuracy"] == 0.8
    assert res["ci95"] == list(wilson_interval(4, 5))

    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, {"format": "spikingsim-training-lenet5/1", "variant": "ann",
                           "model_kwargs": model.hparams(), "model": model.state_dict(), "config": {}})
    assert evaluate_main(["--checkpoint", str(ckpt), "--data", str(p), "--json", str(tmp_path / "r.json"),
                          "--device", "cpu"]) == 0
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["accuracy"] == 0.8 and out["n"] == 5 and out["ci95"] == pytest.approx(list(wilson_interval(4, 5)))


def test_evaluate_cli_reports_bad_data_in_one_line(tmp_path, capsys):
    model = _threshold_model()
    ckpt = save_checkpoint(tmp_path / "m.pt", {"format": "spikingsim-training-lenet5/1", "variant": "ann",
                                               "model_kwargs": model.hparams(), "model": model.state_dict(),
                                               "config": {}})
    assert evaluate_main(["--checkpoint", str(ckpt), "--data", str(tmp_path / "none.h5")]) == 1
    err = capsys.readouterr().err.strip()
    assert "error:" in err and "none.h5" in err and "\n" not in err


def test_wilson_interval_matches_the_hand_computed_value():
    # 96 of 100, z = 1.959964: z^2 = 3.841459, p = 0.96,
    # centre = (0.96 + 3.841459/200) / (1 + 3.841459/100) = 0.979207 / 1.038415 = 0.942982,
    # half = 1.959964 / 1.038415 * sqrt(0.96*0.04/100 + 3.841459/40000)
    #      = 1.887466 * sqrt(0.000384 + 0.0000960365) = 1.887466 * 0.0219097 = 0.041354
    lo, hi = wilson_interval(96, 100)
    assert lo == pytest.approx(0.942982 - 0.041354, abs=2e-6)
    assert hi == pytest.approx(0.942982 + 0.041354, abs=2e-6)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    with pytest.raises(ValueError, match="correct"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n"):
        wilson_interval(0, 0)


@pytest.mark.parametrize("k,n", [(87, 100), (91, 100), (9500, 10000), (1, 3)])
def test_wilson_interval_agrees_with_scipy(k, n):
    from scipy.stats import binomtest
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


# ---------------------------------------------------------------------------------------------
# simulation and the reproduce pipeline (real engine, synthetic digits)
# ---------------------------------------------------------------------------------------------

def _synthetic_digits(n: int, seed: int):
    """Ten band-shaped classes as float images in [0, 1], in a spikingsim TensorImageDataset."""
    from spikingsim.data.datasets import TensorImageDataset

    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(0, 10, (n,), generator=g)
    images = torch.zeros(n, 28, 28)
    for i, k in enumerate(labels.tolist()):
        images[i, 2 + 2 * k: 5 + 2 * k, 4:24] = 1.0
    return TensorImageDataset(images, labels, source="synthetic bands")


def test_batched_conversion_equals_the_on_the_fly_spike_dataset():
    from spikingsim.data.transforms import SpikeDataset
    from training.data import simulate_mnist

    ds = _synthetic_digits(50, seed=0)
    idx = torch.tensor([3, 10, 11, 40, 41, 42, 49])
    x, y = ds.batch(idx)
    packed = simulate_mnist(x, y, 6, "spikingsim", seed=5, indices=idx, batch_size=3)
    on_the_fly = SpikeDataset(ds, 6, "spikingsim", seed=5)
    for j in range(len(idx)):
        spikes, label = on_the_fly[int(idx[j])]
        assert torch.equal(packed[j][0], spikes)
        assert packed[j][1] == label


def test_reproduce_trains_evaluates_writes_tables_and_resumes(tmp_path, monkeypatch):
    import training.data as tdata
    from training.reproduce import reproduce

    monkeypatch.setattr(tdata, "_open_mnist", lambda split, root: _synthetic_digits(
        120 if split == "train" else 40, seed=0 if split == "train" else 1))
    test_h5 = tmp_path / "bands.h5"
    spikes = np.zeros((4, 8, 28, 28), bool)
    labels = [0, 3, 5, 9]
    for i, k in enumerate(labels):
        spikes[i, ::2, 2 + 2 * k: 5 + 2 * k, 4:24] = True
    write_tiny_h5(test_h5, spikes, labels)
    cfg = {"name": "tiny", "model": {"variant": "ann", "input_scale": 2.0},
           "train": {"epochs": 2, "batch_size": 16, "lr": 3e-3, "device": "cpu"},
           "seeds": [0, 1], "simulators": ["pss", "spikingsim"],
           "training_data": {"limit": 100, "subset_seed": 0, "frames": 8, "seed": 11},
           "test_sets": [{"name": "bands (emulated by released-code)", "camera": "released-code",
                          "limit": 30, "frames": 8, "seed": 3},
                         {"name": "hand-made h5", "path": str(test_h5)}],
           "cache_data": True}
    rows = reproduce(cfg, tmp_path / "out", progress=False)
    out = tmp_path / "out"
    for sim in ("pss", "spikingsim"):
        for seed in (0, 1):
            assert load_checkpoint(out / "checkpoints" / f"{sim}-seed{seed}.pt")["finished"]
    with open(out / "generalization.csv") as fh:
        table = list(csv.DictReader(fh))
    assert {"simulator", "test_set", "variant", "seeds", "accuracy_mean", "accuracy_std", "n"} <= set(table[0])
    assert len(table) == 4 and {r["n"] for r in table} == {"30", "4"}
    with open(out / "runs.csv") as fh:
        runs = list(csv.DictReader(fh))
    assert len(runs) == 8
    for r in rows:  # the aggregate is the mean of the per-seed accuracies
        accs = [float(x["accuracy"]) for x in runs if x["simulator"] == r["simulator"]
                and x["test_set"] == r["test_set"]]
        assert r["accuracy_mean"] == pytest.approx(sum(accs) / 2)
    assert "emulated" in (out / "generalization.md").read_text()
    assert (out / "generalization.png").stat().st_size > 1000
    assert len(list((out / "data").glob("*.h5"))) == 3   # two training sets, one converted test set
    info = json.loads((out / "run_info.json").read_text())
    assert info["wall_s"] > 0

    with pytest.raises(ValueError, match="resume"):
        reproduce(cfg, out, progress=False)
    before = (out / "checkpoints" / "pss-seed0.pt").stat().st_mtime_ns
    rows2 = reproduce(cfg, out, resume=True, progress=False)
    assert (out / "checkpoints" / "pss-seed0.pt").stat().st_mtime_ns == before
    assert [r["accuracy_mean"] for r in rows2] == [r["accuracy_mean"] for r in rows]
    assert json.loads((out / "run_info.json").read_text())["invocations"] == 2
