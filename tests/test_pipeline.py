"""The three usage paths agree: transform, batched device path, offline conversion; crash safety."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from killing import run_until

from spikingsim.data.datasets import TensorImageDataset
from spikingsim.data.transforms import IndexedDataset, SpikeDataset, ToSpikes, simulate_batch, to_spikes

ROOT = Path(__file__).resolve().parent.parent


def tiny_dataset(n=40, h=12, w=10, seed=0):
    g = torch.Generator().manual_seed(seed)
    imgs = torch.randint(0, 256, (n, h, w), dtype=torch.uint8, generator=g)
    return TensorImageDataset(imgs, torch.arange(n) % 10, source="test:random")


def test_spike_dataset_items_do_not_depend_on_batch_size_shuffle_or_workers():
    sds = SpikeDataset(tiny_dataset(), 30, "spikingsim", seed=5)
    ref = torch.stack([sds[i][0] for i in range(len(sds))])
    for bs, workers, shuffle in [(1, 0, False), (7, 0, True), (16, 2, True)]:
        dl = DataLoader(IndexedDataset(sds), batch_size=bs, num_workers=workers, shuffle=shuffle,
                        generator=torch.Generator().manual_seed(1))
        got = torch.zeros_like(ref)
        for spikes, _, idx in dl:
            got[idx] = spikes
        assert torch.equal(got, ref), (bs, workers, shuffle)


def test_thread_count_does_not_change_spikes():
    sds = SpikeDataset(tiny_dataset(8), 40, "spikingsim", seed=2)
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = torch.stack([sds[i][0] for i in range(8)])
    finally:
        torch.set_num_threads(n)
    assert torch.equal(one, torch.stack([sds[i][0] for i in range(8)]))


def test_batched_device_path_equals_per_sample_transform():
    ds = tiny_dataset()
    sds = SpikeDataset(ds, 25, "released-code", seed=3)
    idx = torch.tensor([3, 17, 0, 39])
    x, _ = ds.batch(idx)
    batch = simulate_batch(x, 25, "released-code", seed=3, index=idx)
    for j, i in enumerate(idx.tolist()):
        assert torch.equal(batch[j], sds[i][0])
        assert torch.equal(batch[j], to_spikes(ds[i][0], 25, "released-code", seed=3, index=i))


def test_fresh_noise_per_epoch_changes_noise_only_when_asked():
    ds = tiny_dataset(4)
    fixed = SpikeDataset(ds, 30, seed=1)
    fresh = SpikeDataset(ds, 30, seed=1, fresh_noise_per_epoch=True)
    a = fixed[0][0]
    fixed.set_epoch(3)
    assert torch.equal(fixed[0][0], a)
    fresh.set_epoch(0)
    e0 = fresh[0][0]
    fresh.set_epoch(1)
    assert not torch.equal(fresh[0][0], e0)
    fresh.set_epoch(0)
    assert torch.equal(fresh[0][0], e0)


def test_to_spikes_transform_shape_and_bad_frames():
    t = ToSpikes(frames=12, model="pss", seed=0)
    assert t(torch.rand(1, 5, 6)).shape == (12, 1, 5, 6)
    with pytest.raises(ValueError, match="frames"):
        ToSpikes(frames=0)


def _convert_cmd(out, n=300, extra=()):
    return [sys.executable, "-m", "spikingsim", "convert", "--dataset", "mnist", "--split", "test",
            "--limit", str(n), "--model", "spikingsim", "--frames", "20", "--seed", "4",
            "--batch-size", "32", "--out", str(out), "--no-progress", *extra]


@pytest.fixture(scope="module")
def mnist_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    from spikingsim.data.datasets import get_dataset
    get_dataset("mnist", "test", root=root)  # build the IDX files once
    return root


def test_convert_rows_equal_spike_dataset_items(tmp_path, mnist_root):
    from spikingsim.data.datasets import get_dataset
    from spikingsim.formats.h5store import SpikeH5Dataset
    out = tmp_path / "m.h5"
    subprocess.run(_convert_cmd(out, 70, ("--root", str(mnist_root))), check=True, capture_output=True)
    ds = SpikeH5Dataset(out)
    sds = SpikeDataset(get_dataset("mnist", "test", root=mnist_root), 20, "spikingsim", seed=4)
    for i in (0, 1, 33, 69):
        s, y = ds[i]
        s2, y2 = sds[i]
        assert torch.equal(s, s2) and y == y2
    with h5py.File(out) as f:
        assert f["spikes"].shape == (70, 20, 98) and f["spikes"].dtype == np.uint8
        for k in ("height", "width", "frames", "frame_period_s", "bitorder", "model", "config", "seed",
                  "source", "split", "spikingsim_version", "rng_version"):
            assert k in f.attrs, k
        assert int(f.attrs["rng_version"]) == 2  # converted by the compiled kernel
        from spikingsim.formats.io import decode_h5_attrs  # fixed-length UTF-8 attributes (see h5store)
        assert decode_h5_attrs(f)["bitorder"] == "little"
        assert f["spikes"].chunks[0] < 70 and f["spikes"].compression


def test_convert_shards_merge_to_the_single_file(tmp_path, mnist_root):
    from spikingsim.formats.h5store import SpikeH5Dataset
    single = tmp_path / "all.h5"
    subprocess.run(_convert_cmd(single, 90, ("--root", str(mnist_root))), check=True, capture_output=True)
    parts = []
    for i in range(3):
        p = tmp_path / f"part{i}.h5"
        subprocess.run(_convert_cmd(p, 90, ("--root", str(mnist_root), "--shard", f"{i}/3")), check=True,
                       capture_output=True)
        parts.append(str(p))
    merged = tmp_path / "merged.h5"
    subprocess.run([sys.executable, "-m", "spikingsim", "merge", *parts, "--out", str(merged)], check=True,
                   capture_output=True)
    a, b = SpikeH5Dataset(single), SpikeH5Dataset(merged)
    assert len(a) == len(b) == 90
    with h5py.File(single) as f, h5py.File(merged) as g:
        assert np.array_equal(f["spikes"][:], g["spikes"][:])
        assert np.array_equal(f["labels"][:], g["labels"][:])


def test_convert_survives_kill_9_and_resume_gives_the_identical_file(tmp_path, mnist_root):
    ref = tmp_path / "ref.h5"
    subprocess.run(_convert_cmd(ref, 600, ("--root", str(mnist_root))), check=True, capture_output=True)
    out = tmp_path / "killed.h5"
    from spikingsim.formats.h5store import SpikeH5Dataset, partial_info

    def rows_done() -> int:  # the writer's committed rows: the progress signal the kills follow
        try:
            return 1 + partial_info(out)["rows_done"]  # 1 as soon as the partial folder is readable
        except Exception:  # not there yet, or being written
            return 0
    rng = np.random.default_rng(0)
    kills = 0
    # first kill as soon as the partial folder exists (before any row), then at random row counts
    targets = [1] + sorted(int(t) for t in rng.integers(2, 600, size=3))
    for attempt, target in enumerate(targets):
        extra = ("--root", str(mnist_root)) + (("--resume",) if attempt else ())
        killed, _ = run_until(_convert_cmd(out, 600, extra), rows_done, target)
        kills += killed
        if out.exists():  # whatever the kill hit, a file at the final name is a finished one
            assert len(SpikeH5Dataset(out)) == 600
    subprocess.run(_convert_cmd(out, 600, ("--root", str(mnist_root), "--resume")), check=True, capture_output=True)
    assert kills >= 1
    with h5py.File(ref) as f, h5py.File(out) as g:
        assert np.array_equal(f["spikes"][:], g["spikes"][:])
        assert np.array_equal(f["labels"][:], g["labels"][:])
        assert dict(f.attrs).keys() == dict(g.attrs).keys()


def test_batched_getitems_equals_item_by_item():
    sds = SpikeDataset(tiny_dataset(20), 16, "spikingsim", seed=8)
    batch = sds.__getitems__([4, 0, 19, 7])
    for (s, y), i in zip(batch, [4, 0, 19, 7]):
        s2, y2 = sds[i]
        assert torch.equal(s, s2) and y == y2
