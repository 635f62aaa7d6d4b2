"""The HDF5 spike dataset: crash-safe writer (kill -9 + resume), DataLoader reader, shards, info."""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import random
import shutil
import signal
import time
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from spikingsim.formats import h5store, io
from spikingsim.formats.hdf5 import deflate, py_value
from spikingsim.formats.h5store import (CorruptPartialError, IncompleteFileError, SpikeH5Dataset, SpikeH5Writer, StoreError,
                                default_chunk_rows, h5_info, merge_shards, shard_range)

N, T, H, W = 300, 12, 10, 11          # 10*11 = 110 pixels: the last byte of a frame has padding bits
B = (H * W + 7) // 8
ATTRS = {"model": "spikingsim", "config": {"sensor": {"substeps": 125}}, "seed": 7, "source": "synthetic",
         "split": "test"}


def make_rows(a: int, b: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Rows a..b-1 of a deterministic synthetic dataset: bool [n, T, H, W] (a pure function of the row)."""
    x = np.stack([np.random.default_rng([seed, i]).random((T, H, W)) < 0.05 + 0.3 * (i % 5) / 4
                  for i in range(a, b)])
    return x, np.arange(a, b) % 10


def write_file(path: Path, n: int = N, block: int = 37, row_offset: int = 0, attrs=None, **kw) -> Path:
    with SpikeH5Writer(path, n_rows=n, height=H, width=W, frames=T, attrs=attrs or ATTRS, **kw) as w:
        for a in range(w.rows_done, n, block):
            x, y = make_rows(row_offset + a, row_offset + min(n, a + block))
            w.write(torch.from_numpy(x).unsqueeze(2), y)
        return w.finish()


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def h5_content(p: Path) -> dict:
    with h5py.File(p, "r") as f:
        return {"spikes": f["spikes"][:], "labels": f["labels"][:],
                "attrs": {k: py_value(v) for k, v in f.attrs.items()}}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted conversion, the yardstick for every other way of making the file."""
    return write_file(tmp_path_factory.mktemp("ref") / "ref.h5", chunk_rows=8)


# ---------------------------------------------------------------------------------------------
# the writer


def test_writer_output_follows_the_schema(reference):
    x, y = make_rows(0, N)
    with h5py.File(reference, "r") as f:
        ds, lab = f["spikes"], f["labels"]
        assert ds.dtype == np.uint8 and ds.shape == (N, T, B)
        assert ds.chunks == (8, T, B) and ds.compression == "gzip"
        assert lab.dtype == np.int64 and lab.shape == (N,) and lab.compression == "gzip"
        np.testing.assert_array_equal(ds[:], np.packbits(x.reshape(N, T, H * W), axis=-1, bitorder="little"))
        np.testing.assert_array_equal(lab[:], y)
        a = {k: py_value(v) for k, v in f.attrs.items()}
    for k in h5store.SCHEMA_ATTRS:
        assert k in a
    assert (a["height"], a["width"], a["frames"], a["bitorder"]) == (H, W, T, "little")
    assert a["model"] == "spikingsim" and a["seed"] == 7 and a["frame_period_s"] == 25e-6
    assert json.loads(a["config"]) == ATTRS["config"]
    assert a["complete"] is True and a["rows_done"] == N
    assert not Path(str(reference) + ".partial").exists()


def test_writer_output_does_not_depend_on_block_sizes_or_input_form(tmp_path, reference):
    # packed uint8 input, odd block sizes, threads off: the same bytes
    p = tmp_path / "other.h5"
    with SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8,
                       compress_threads=0) as w:
        a = 0
        for size in [1, 5, 64, 3, 100] * 10:
            if a >= N:
                break
            x, y = make_rows(a, min(N, a + size))
            w.write(io.pack_frames(torch.from_numpy(x)), torch.from_numpy(y))
            a += len(y)
        w.finish()
    assert sha(p) == sha(reference)


@pytest.mark.parametrize("level", [0, 1, 3, 4, 9])
def test_every_compression_level_stores_the_same_spikes(tmp_path, reference, level):
    # levels 1-9 go through libdeflate (when installed), 0 through zlib: HDF5 reads one content
    raw = np.packbits(make_rows(0, 40)[0].reshape(40, -1), axis=-1).tobytes()
    assert zlib.decompress(deflate(raw, level)) == raw
    p = write_file(tmp_path / f"l{level}.h5", chunk_rows=8, compression_level=level)
    with h5py.File(p, "r") as f:
        assert f["spikes"].compression_opts == level
    got, want = h5_content(p), h5_content(reference)
    np.testing.assert_array_equal(got["spikes"], want["spikes"])
    np.testing.assert_array_equal(got["labels"], want["labels"])


def test_without_libdeflate_the_chunks_come_from_zlib(monkeypatch, tmp_path, reference):
    from spikingsim.formats import hdf5
    monkeypatch.setattr(hdf5, "_libdeflate", None)
    raw = np.packbits(make_rows(0, 40)[0].reshape(40, -1), axis=-1).tobytes()
    assert deflate(raw, 1) == zlib.compress(raw, 1)
    p = write_file(tmp_path / "zlib.h5", chunk_rows=8)
    np.testing.assert_array_equal(h5_content(p)["spikes"], h5_content(reference)["spikes"])


def test_a_chunk_compresses_to_the_same_bytes_whatever_memory_held_before():
    # the compressor's output must be a pure function of the chunk (a torchrun conversion equals
    # the single-process file byte for byte): compress after other chunks of other content, from
    # several threads at once, and the bytes stay those of a first, lone call
    from concurrent.futures import ThreadPoolExecutor
    rows = [np.packbits(make_rows(a, a + 40)[0].reshape(40, -1), axis=-1).tobytes() for a in range(0, 200, 40)]
    first = [deflate(r, 1) for r in rows]
    noise = np.random.default_rng(0).integers(0, 2, 1 << 20, dtype=np.uint8).tobytes()
    with ThreadPoolExecutor(4) as ex:
        for _ in range(3):
            list(ex.map(lambda r: deflate(r, 1), [noise] * 4))
            assert list(ex.map(lambda r: deflate(r, 1), rows * 4)) == first * 4


def test_partial_is_never_at_the_final_name(tmp_path):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8, commit_interval_s=0)
    x, y = make_rows(0, 100)
    w.write(torch.from_numpy(x), y)
    w.flush()
    assert not p.exists() and w.partial_path.is_dir() and w.rows_done == 96  # whole chunks of 8
    with pytest.raises(IncompleteFileError, match="--resume"):
        SpikeH5Dataset(p)
    with pytest.raises(ValueError, match="only 100 of n_rows = 300"):
        w.finish()
    w.close()
    assert not p.exists()


def test_writer_rejects_bad_arguments(tmp_path):
    kw = dict(n_rows=4, height=H, width=W, frames=T)
    with pytest.raises(ValueError, match="^attrs: missing required attribute"):
        SpikeH5Writer(tmp_path / "a.h5", attrs={"model": "x"}, **kw)
    with pytest.raises(ValueError, match="^attrs: \\['height'\\] are set by the writer"):
        SpikeH5Writer(tmp_path / "a.h5", attrs=dict(ATTRS, height=3), **kw)
    with pytest.raises(ValueError, match="^n_rows"):
        SpikeH5Writer(tmp_path / "a.h5", attrs=ATTRS, **dict(kw, n_rows=0))
    with pytest.raises(ValueError, match="^path"):
        SpikeH5Writer(tmp_path / "a.npz", attrs=ATTRS, **kw)
    with SpikeH5Writer(tmp_path / "a.h5", attrs=ATTRS, **kw) as w:
        with pytest.raises(ValueError, match="^spikes: expected bool"):
            w.write(torch.zeros(2, T, 1, H, W + 1, dtype=torch.bool), [0, 1])
        with pytest.raises(ValueError, match="^labels"):
            w.write(torch.zeros(2, T, 1, H, W, dtype=torch.bool), [0.5, 1.0])
        with pytest.raises(ValueError, match="beyond n_rows"):
            w.write(torch.zeros(5, T, 1, H, W, dtype=torch.bool), list(range(5)))
        with pytest.raises(ValueError, match="^start: the next row to write is 0"):
            w.write(torch.zeros(4, T, H, W, dtype=torch.bool), [0, 1, 2, 3], start=2)
        w.write(torch.zeros(4, T, H, W, dtype=torch.bool), [0, 1, 2, 3], start=0)


def test_second_writer_on_the_same_partial_is_refused(tmp_path):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS)
    try:
        with pytest.raises(StoreError, match="another live process"):
            SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True)
    finally:
        w.close()


# ---------------------------------------------------------------------------------------------
# kill -9 and resume


def _child(out: str, conn, resume: bool, delay_per_block: float) -> None:
    """Run the conversion loop in a separate process; report the row it starts from."""
    with SpikeH5Writer(out, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=resume, chunk_rows=8,
                       commit_interval_s=0) as w:
        conn.send(w.rows_done)
        for a in range(w.rows_done, N, 13):
            x, y = make_rows(a, min(N, a + 13))
            w.write(torch.from_numpy(x).unsqueeze(2), y)
            time.sleep(delay_per_block)
        w.finish()
    conn.send("done")


def _run_child(out: Path, resume: bool, kill_after: float | None, delay: float = 0.004, hook=None) -> bool:
    """Start the conversion as a process; SIGKILL it ``kill_after`` s after its start. True if it finished."""
    ctx = mp.get_context("fork")  # a real separate process, without re-importing torch in each
    parent, child = ctx.Pipe()
    target = hook or _child
    proc = ctx.Process(target=target, args=(str(out), child, resume, delay))
    proc.start()
    if kill_after is not None:  # from the start, so kills also land while the writer opens or resumes
        time.sleep(kill_after)
        os.kill(proc.pid, signal.SIGKILL)
    proc.join(30)
    assert proc.exitcode is not None, "the conversion process hung"
    return proc.exitcode == 0


def test_kill9_at_random_moments_then_resume_is_bit_identical(tmp_path, reference):
    t0 = time.perf_counter()
    assert _run_child(tmp_path / "uninterrupted.h5", resume=False, kill_after=None)
    full_s = time.perf_counter() - t0
    assert sha(tmp_path / "uninterrupted.h5") == sha(reference)
    rng = random.Random(20240613)  # fixed seed: the kill moments are random but reproducible
    kills, states, cycle = 0, [], 0
    while kills < 6:  # conversions, each killed until a resume finishes it, until >= 6 kills in all
        out = tmp_path / f"killed{cycle}.h5"
        part = Path(str(out) + ".partial")
        finished = _run_child(out, resume=False, kill_after=rng.uniform(0.0, full_s))
        while not finished:
            kills += 1
            # what a kill leaves: never a file at the final name unless it is complete
            if out.exists():
                assert h5_content(out)["attrs"]["complete"] is True
                states.append("final")
            elif part.exists():
                states.append(h5store.partial_info(out)["rows_done"])
                with pytest.raises(IncompleteFileError):
                    SpikeH5Dataset(out)
            else:
                states.append("not started")
            finished = _run_child(out, resume=True, kill_after=rng.uniform(0.0, full_s) if kills < 20 else None)
        assert sha(out) == sha(reference)
        got, want = h5_content(out), h5_content(reference)
        np.testing.assert_array_equal(got["spikes"], want["spikes"])
        np.testing.assert_array_equal(got["labels"], want["labels"])
        assert got["attrs"] == want["attrs"]
        assert not part.exists()
        cycle += 1
    assert len(set(states)) >= 2, states  # the kills landed at different points of the conversion
    assert not [q.name for q in tmp_path.iterdir() if q.suffix != ".h5"]


def _child_dies_at_final_rename(out: str, conn, resume: bool, delay: float) -> None:
    real = os.replace

    def replace(src, dst, *a, **k):
        if str(dst) == out:
            os.kill(os.getpid(), signal.SIGKILL)  # the moment before the finished file appears
        return real(src, dst, *a, **k)
    h5store.os.replace = replace
    _child(out, conn, resume, 0.0)


def _child_dies_before_cleanup(out: str, conn, resume: bool, delay: float) -> None:
    real = os.rename

    def rename(src, dst, *a, **k):
        if ".trash-" in str(dst):
            os.kill(os.getpid(), signal.SIGKILL)  # the finished file is in place, the partial still whole
        return real(src, dst, *a, **k)
    h5store.os.rename = rename
    _child(out, conn, resume, 0.0)


def _child_dies_during_cleanup(out: str, conn, resume: bool, delay: float) -> None:
    def rmtree(path, *a, **k):
        if ".trash-" in str(path):
            (Path(path) / "manifest.json").unlink()  # half removed ...
            os.kill(os.getpid(), signal.SIGKILL)     # ... when the kill comes
    h5store.shutil.rmtree = rmtree
    _child(out, conn, resume, 0.0)


def test_kill_around_the_final_rename_and_the_cleanup(tmp_path, reference):
    before = tmp_path / "before.h5"
    assert not _run_child(before, False, None, hook=_child_dies_at_final_rename)
    assert not before.exists() and (Path(str(before) + ".partial") / "assembling.h5").exists()
    assert h5store.partial_info(before)["rows_done"] == N
    assert _run_child(before, True, None)
    assert sha(before) == sha(reference) and not Path(str(before) + ".partial").exists()

    after = tmp_path / "after.h5"
    assert not _run_child(after, False, None, hook=_child_dies_before_cleanup)
    assert after.exists() and Path(str(after) + ".partial").exists()
    w = SpikeH5Writer(after, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True, chunk_rows=8)
    assert w.rows_done == N and not Path(str(after) + ".partial").exists()
    assert w.finish() == after and sha(after) == sha(reference)

    during = tmp_path / "during.h5"
    assert not _run_child(during, False, None, hook=_child_dies_during_cleanup)
    assert during.exists() and not Path(str(during) + ".partial").exists()
    assert any(".trash-" in q.name for q in tmp_path.iterdir())
    w = SpikeH5Writer(during, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True, chunk_rows=8)
    assert w.rows_done == N and w.finish() == during and sha(during) == sha(reference)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["after.h5", "before.h5", "during.h5"]


def test_resume_cuts_off_bytes_written_after_the_last_recorded_progress(tmp_path, reference):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8)
    x, y = make_rows(0, 120)
    w.write(torch.from_numpy(x), y)
    w.close()
    part = w.partial_path
    for name in ("chunks.bin", "index.bin", "labels.bin"):  # what a kill mid-append leaves
        with open(part / name, "ab") as f:
            f.write(os.urandom(777))
    (part / "progress.json.tmp").write_text('{"rows_do')   # and a half-written progress update
    assert write_file(p, chunk_rows=8, resume=True) == p
    assert sha(p) == sha(reference)


def test_resume_refuses_a_partial_made_with_other_settings(tmp_path):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8)
    w.close()
    with pytest.raises(StoreError, match=r"seed=7 \(this run: 8\).*without --resume to start over"):
        SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=dict(ATTRS, seed=8), resume=True, chunk_rows=8)
    with pytest.raises(StoreError, match=r"frames=12 \(this run: 13\)"):
        SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T + 1, attrs=ATTRS, resume=True, chunk_rows=8)
    with pytest.raises(StoreError, match=r"shard_index=None \(this run: 0\)"):
        SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, resume=True, chunk_rows=8,
                      attrs=dict(ATTRS, shard_index=0, shard_count=2, row_offset=0))


def test_resume_of_damaged_partial_says_restart_without_resume(tmp_path):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8)
    x, y = make_rows(0, 64)
    w.write(torch.from_numpy(x), y)
    w.close()
    chunks = w.partial_path / "chunks.bin"
    data = bytearray(chunks.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunks.write_bytes(bytes(data))
    with pytest.raises(CorruptPartialError, match="CRC.*without --resume"):
        SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True, chunk_rows=8)
    (w.partial_path / "progress.json").write_text("garbage")
    with pytest.raises(CorruptPartialError, match="progress.json"):
        SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True, chunk_rows=8)
    # without --resume the damaged partial is discarded and the conversion starts over
    assert sha(write_file(p, chunk_rows=8)) == sha(write_file(tmp_path / "clean.h5", chunk_rows=8))


def test_resume_of_a_finished_file_has_nothing_left_to_do(tmp_path, reference):
    p = tmp_path / "done.h5"
    shutil.copy(reference, p)
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, resume=True, chunk_rows=8)
    assert w.rows_done == N
    assert w.finish() == p and sha(p) == sha(reference)


# ---------------------------------------------------------------------------------------------
# the dataset


def test_dataset_items_are_bool_T1HW_and_labels(reference):
    ds = SpikeH5Dataset(reference)
    x, y = make_rows(0, N)
    assert len(ds) == N and (ds.height, ds.width, ds.frames) == (H, W, T)
    for i in (0, 1, 57, N - 1, -1):
        s, label = ds[i]
        assert s.dtype == torch.bool and tuple(s.shape) == (T, 1, H, W)
        assert np.array_equal(s[:, 0].numpy(), x[i]) and label == int(y[i]) and isinstance(label, int)
    with pytest.raises(IndexError):
        ds[N]
    items = ds.__getitems__([5, 200, 5, 3])
    for (s, label), i in zip(items, [5, 200, 5, 3]):
        assert np.array_equal(s[:, 0].numpy(), x[i]) and label == y[i]
    packed, _ = SpikeH5Dataset(reference, return_packed=True)[3]
    assert packed.dtype == torch.uint8 and tuple(packed.shape) == (T, B)
    assert torch.equal(io.unpack_frames(packed, H, W), torch.from_numpy(x[3]))
    mem = SpikeH5Dataset(reference, in_memory=True)
    assert torch.equal(mem[77][0], ds[77][0])


def test_dataloader_with_two_workers_returns_what_zero_workers_do(reference):
    ds = SpikeH5Dataset(reference)
    ds[0]  # an open handle in the parent must not leak into the workers
    ref = list(DataLoader(ds, batch_size=32, num_workers=0))
    got = list(DataLoader(ds, batch_size=32, num_workers=2))
    assert len(ref) == len(got) == -(-N // 32)
    for (xa, ya), (xb, yb) in zip(ref, got):
        assert xa.shape == (len(ya), T, 1, H, W) and torch.equal(xa, xb) and torch.equal(ya, yb)
    def shuffled(workers):
        loader = DataLoader(ds, batch_size=16, num_workers=workers, shuffle=True,
                            generator=torch.Generator().manual_seed(1))
        return torch.cat([x for x, _ in loader])
    a, b = shuffled(0), shuffled(2)
    assert torch.equal(a, b) and not torch.equal(a, torch.cat([x for x, _ in ref]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_dataset_unpacks_on_the_gpu(reference):
    s, _ = SpikeH5Dataset(reference, unpack_device="cuda")[4]
    assert s.device.type == "cuda" and torch.equal(s.cpu(), SpikeH5Dataset(reference)[4][0])


def test_dataset_refuses_unfinished_files_saying_how_to_resume(tmp_path, reference):
    p = tmp_path / "x.h5"
    SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS).close()
    for name in (p, Path(str(p) + ".partial")):
        with pytest.raises(IncompleteFileError, match=r"0 of 300 rows written.*--resume"):
            SpikeH5Dataset(name)
    with pytest.raises(IncompleteFileError):
        io.read_spikes(p, index=0)
    q = tmp_path / "incomplete.h5"
    shutil.copy(reference, q)
    with h5py.File(q, "a") as f:
        f.attrs["complete"] = False
    with pytest.raises(IncompleteFileError, match="not marked complete.*--resume"):
        SpikeH5Dataset(q)


def test_a_schema_file_from_another_tool_without_complete_attribute_is_read(tmp_path, reference):
    q = tmp_path / "foreign_writer.h5"
    shutil.copy(reference, q)
    with h5py.File(q, "a") as f:
        for k in ("complete", "rows_done", "kind"):
            del f.attrs[k]
    a, b = SpikeH5Dataset(q), SpikeH5Dataset(reference)
    assert len(a) == len(b) and all(torch.equal(a[i][0], b[i][0]) and a[i][1] == b[i][1] for i in (0, 7))


def test_dataset_refuses_foreign_and_corrupt_files(tmp_path, reference):
    with h5py.File(tmp_path / "foreign.h5", "w") as f:
        f["spikes"] = np.zeros((3, T, B), np.uint8)
    with pytest.raises(StoreError, match=r"not a spikingsim spike dataset: missing dataset\(s\) \['labels'\]"):
        SpikeH5Dataset(tmp_path / "foreign.h5")
    with h5py.File(tmp_path / "noattrs.h5", "w") as f:
        f["spikes"] = np.zeros((3, T, B), np.uint8)
        f["labels"] = np.zeros(3, np.int64)
    with pytest.raises(StoreError, match="missing attribute"):
        SpikeH5Dataset(tmp_path / "noattrs.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all" * 10)
    with pytest.raises(ValueError, match="not a readable spike .h5 file"):
        SpikeH5Dataset(tmp_path / "junk.h5")
    (tmp_path / "cut.h5").write_bytes(reference.read_bytes()[:3000])
    with pytest.raises(ValueError, match="not a readable spike .h5 file"):
        SpikeH5Dataset(tmp_path / "cut.h5")
    with pytest.raises(FileNotFoundError):
        SpikeH5Dataset(tmp_path / "missing.h5")


def test_read_spikes_reads_one_dataset_row(reference):
    x, y = make_rows(0, N)
    assert np.array_equal(io.read_spikes(reference, index=12).numpy(), x[12])
    rec = io.read_recording(f"{reference}#-1")
    assert np.array_equal(rec.spikes.numpy(), x[-1]) and rec.label == y[-1] and rec.metadata["seed"] == 7
    with pytest.raises(ValueError, match="^index: .* dataset of 300 rows"):
        io.read_spikes(reference)
    with pytest.raises(ValueError, match="^index"):
        io.read_spikes(reference, index=N)


# ---------------------------------------------------------------------------------------------
# shards


def test_shard_range_tiles_the_rows_on_chunk_boundaries():
    for n, count, align in [(10, 3, 1), (70000, 4, 16), (5, 8, 1), (300, 3, 8), (17, 2, 16)]:
        ranges = [shard_range(n, i, count, align) for i in range(count)]
        assert ranges[0][0] == 0 and ranges[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
        assert all(a % align == 0 for a, _ in ranges)
    with pytest.raises(ValueError, match="^shard_index"):
        shard_range(10, 3, 3)


def _write_shards(folder: Path, count: int, align: int) -> list[Path]:
    paths = []
    for i in range(count):
        a, b = shard_range(N, i, count, align=align)
        attrs = dict(ATTRS, shard_index=i, shard_count=count, row_offset=a, total_rows=N)
        paths.append(write_file(folder / f"part{i}.h5", n=b - a, row_offset=a, attrs=attrs, chunk_rows=8))
    return paths[::-1]  # any order


@pytest.mark.parametrize("align", [8, 1])  # chunk-aligned shards are copied verbatim, others recompressed
def test_merged_shards_equal_a_single_file(tmp_path, reference, align):
    shards = _write_shards(tmp_path, 3, align)
    out = merge_shards(shards, tmp_path / "merged.h5")
    got, want = h5_content(out), h5_content(reference)
    np.testing.assert_array_equal(got["spikes"], want["spikes"])
    np.testing.assert_array_equal(got["labels"], want["labels"])
    for k in h5store.SCHEMA_ATTRS:
        assert got["attrs"][k] == want["attrs"][k]
    assert got["attrs"]["complete"] is True and got["attrs"]["merged_shards"] == 3
    assert torch.equal(SpikeH5Dataset(out)[N - 1][0], SpikeH5Dataset(reference)[N - 1][0])


def test_virtual_merge_reads_the_same_rows_from_anywhere(tmp_path, reference, monkeypatch):
    (tmp_path / "shards").mkdir()
    shards = _write_shards(tmp_path / "shards", 3, 8)
    out = merge_shards(shards, tmp_path / "virtual.h5", virtual=True)
    monkeypatch.chdir("/")  # shard paths are stored relative to the virtual file
    with h5py.File(out, "r") as f:
        assert f["spikes"].is_virtual
    got, want = h5_content(out), h5_content(reference)
    np.testing.assert_array_equal(got["spikes"], want["spikes"])
    np.testing.assert_array_equal(got["labels"], want["labels"])
    ds = SpikeH5Dataset(out)
    assert torch.equal(ds[150][0], SpikeH5Dataset(reference)[150][0])
    shards[0].unlink()
    with pytest.raises(StoreError, match="source .* is missing"):
        SpikeH5Dataset(out)


def test_merge_rejects_gaps_overlaps_missing_and_mismatched_shards(tmp_path):
    shards = sorted(_write_shards(tmp_path, 3, 8))
    with pytest.raises(StoreError, match=r"got 2 of 3 shards; missing shard index\(es\) \[1\]"):
        merge_shards([shards[0], shards[2]], tmp_path / "m.h5")
    with pytest.raises(StoreError, match="appears twice"):
        merge_shards([shards[0], shards[0], shards[1]], tmp_path / "m.h5")
    bad = tmp_path / "bad.h5"
    shutil.copy(shards[1], bad)
    with h5py.File(bad, "a") as f:
        f.attrs["row_offset"] = int(f.attrs["row_offset"]) + 8
    with pytest.raises(StoreError, match="gap at row"):
        merge_shards([shards[0], bad, shards[2]], tmp_path / "m.h5")
    with h5py.File(bad, "a") as f:
        f.attrs["row_offset"] = int(f.attrs["row_offset"]) - 16
    with pytest.raises(StoreError, match="overlap at row"):
        merge_shards([shards[0], bad, shards[2]], tmp_path / "m.h5")
    shutil.copy(shards[1], bad)
    with h5py.File(bad, "a") as f:
        io.set_h5_attrs(f, {"seed": 99})
    with pytest.raises(StoreError, match="seed=99"):
        merge_shards([shards[0], bad, shards[2]], tmp_path / "m.h5")
    single = write_file(tmp_path / "single.h5", n=16, chunk_rows=8)
    with pytest.raises(StoreError, match="is not a shard"):
        merge_shards([single], tmp_path / "m.h5")
    assert not (tmp_path / "m.h5").exists()


# ---------------------------------------------------------------------------------------------
# info


def test_h5_info_reports_shape_attributes_and_exact_rates(reference):
    info = h5_info(reference)
    x, y = make_rows(0, N)
    per_frame = x.mean(axis=(0, 2, 3))
    assert info["shape"] == [N, T, H, W] and info["complete"] is True and info["kind"] == "dataset"
    assert info["mean_rate"] == pytest.approx(x.mean(), abs=1e-12)
    assert info["frame_rate_min"] == pytest.approx(per_frame.min(), abs=1e-12)
    assert info["frame_rate_max"] == pytest.approx(per_frame.max(), abs=1e-12)
    assert info["label_counts"] == {k: int((y == k).sum()) for k in range(10)}
    assert info["attrs"]["seed"] == 7 and info["raw_bytes"] == N * T * B
    json.dumps(info)
    text = io.format_info(io.file_info(reference))
    assert "[N, T, H, W] = [300, 12, 10, 11]" in text and "model: spikingsim" in text
    part = h5_info(reference, max_rows=10)
    assert part["rate_rows"] == 10 and part["mean_rate"] == pytest.approx(x[:10].mean(), abs=1e-12)


def test_info_on_a_partial_conversion_shows_progress(tmp_path):
    p = tmp_path / "x.h5"
    w = SpikeH5Writer(p, n_rows=N, height=H, width=W, frames=T, attrs=ATTRS, chunk_rows=8)
    x, y = make_rows(0, 50)
    w.write(torch.from_numpy(x), y)
    w.close()
    info = io.file_info(p)
    assert info["kind"] == "partial" and info["rows_done"] == 48 and info["n_rows"] == N
    assert "48 of 300 rows" in io.format_info(info) and "--resume" in io.format_info(info)


def test_default_chunks_are_about_64_kib():
    assert default_chunk_rows(40, 28, 28) == 16
    assert default_chunk_rows(1000, 250, 400) == 1


# ---------------------------------------------------------------------------------------------
# fuzzing: a damaged dataset file raises ValueError (or reads as valid rows), never crashes or hangs


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 3000), flips=st.lists(st.tuples(st.integers(0, 1 << 16), st.integers(0, 255)),
                                                 min_size=1, max_size=6))
def test_damaged_dataset_files_raise_value_error_or_read_valid(tmp_path, cut, flips):
    template = tmp_path / "template.h5"
    if not template.exists():
        write_file(template, n=20, chunk_rows=4)
    data = bytearray(template.read_bytes())
    data = data[: max(0, len(data) - cut)]
    for pos, val in flips:
        if data:
            data[pos % len(data)] = val
    p = tmp_path / "damaged.h5"
    p.write_bytes(bytes(data))
    try:
        s = io.read_spikes(p, index=3)
        assert s.dtype == torch.bool and tuple(s.shape) == (T, H, W)
        ds = SpikeH5Dataset(p)
        for x, y in ds.__getitems__(list(range(len(ds)))):
            assert x.dtype == torch.bool and tuple(x.shape) == (T, 1, H, W) and isinstance(y, int)
    except ValueError:
        pass
