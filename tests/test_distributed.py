"""Scale-out on torch.distributed with 2 local processes, gloo on 127.0.0.1 only.

torchrun conversion equals the single-process file byte for byte, also after one rank is killed
mid-way and torchrun restarts the workers; clear errors for a world larger than the rows,
mismatched arguments and an output folder the ranks do not share; DDP training trains on the
seeded order's global batches and reaches single-process accuracy within sampling noise.
Every wait is bounded (subprocess timeouts, --dist-timeout), so a broken test cannot hang CI.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
WAIT_S = 150  # upper bound on any one launch (2 ranks start in ~10 s on 2 busy cores)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")}
    env.update(PYTHONPATH=str(ROOT), SPIKINGSIM_OFFLINE="1", OMP_NUM_THREADS="1", **extra)
    return env


def _convert_args(out, root, n, frames=20, seed=4):
    return ["convert", "--dataset", "mnist", "--split", "test", "--root", str(root), "--limit", str(n),
            "--model", "spikingsim", "--frames", str(frames), "--seed", str(seed), "--batch-size", "32",
            "--out", str(out), "--no-progress"]


def _torchrun(args, *, nproc=2, max_restarts=0, module="spikingsim"):
    """torchrun with its rendezvous on 127.0.0.1 and a fast restart monitor."""
    extra = ["--dist-timeout", "90"] if module == "spikingsim" else []
    return [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(nproc),
            "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "--local-addr", "127.0.0.1",
            "--monitor-interval", "0.2", "--max-restarts", str(max_restarts), "-m", module, *args, *extra]


def _by_hand(argvs, cwds):
    """Start one `python -m spikingsim` per rank with torchrun's environment, each with its own
    arguments and folder (what torchrun cannot do, and what different machines do)."""
    port, n = _free_port(), len(argvs)
    procs = [subprocess.Popen([sys.executable, "-m", "spikingsim", *a, "--dist-timeout", "60"], cwd=c,
                              env=_env(RANK=str(r), WORLD_SIZE=str(n), LOCAL_RANK=str(r), MASTER_ADDR="127.0.0.1",
                                       MASTER_PORT=str(port)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for r, (a, c) in enumerate(zip(argvs, cwds))]
    results = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=WAIT_S)
            results.append((p.returncode, out, err))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return results


@pytest.fixture(scope="module")
def mnist_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    from spikingsim.data.datasets import get_dataset
    get_dataset("mnist", "test", root=root)  # build the IDX files once
    return root


def _single(out, root, n, frames=20, **env):
    subprocess.run([sys.executable, "-m", "spikingsim", *_convert_args(out, root, n, frames)], check=True,
                   capture_output=True, env=_env(**env), timeout=WAIT_S)
    return out


def _same_file(a: Path, b: Path) -> None:
    with h5py.File(a) as f, h5py.File(b) as g:
        assert np.array_equal(f["spikes"][:], g["spikes"][:])
        assert np.array_equal(f["labels"][:], g["labels"][:])
        fa = {k: f.attrs[k] for k in f.attrs}
        ga = {k: g.attrs[k] for k in g.attrs}
        assert fa.keys() == ga.keys() and all(np.array_equal(fa[k], ga[k]) for k in fa)
    assert a.read_bytes() == b.read_bytes()  # the whole file, not only its contents


# ---------------------------------------------------------------------------------------------
# conversion


# Long enough (1000 digits x 200 frames, ~2-3 s per rank part with the torch engine on an idle core)
# for a rank to commit progress (every 1 s) well before it finishes, so the kill lands mid-way. The
# kill test runs the torch engine (SPIKINGSIM_KERNEL=0): the compiled kernel converts this in a
# fraction of a second, before the first commit.
N_KILL, T_KILL = 1000, 200
TORCH_ENGINE = {"SPIKINGSIM_KERNEL": "0"}


@pytest.fixture(scope="module")
def reference(mnist_root, tmp_path_factory):
    return _single(tmp_path_factory.mktemp("single") / "single.h5", mnist_root, N_KILL, T_KILL)


def test_torchrun_conversion_equals_the_single_process_file_byte_for_byte(tmp_path, mnist_root, reference):
    out = tmp_path / "dist.h5"
    r = subprocess.run(_torchrun(_convert_args(out, mnist_root, N_KILL, T_KILL)), capture_output=True, text=True,
                       env=_env(), timeout=WAIT_S, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "rank 1 of 2" in r.stdout and "rank 0 of 2" in r.stdout  # both ranks converted a part
    _same_file(reference, out)
    assert not Path(str(out) + ".parts").exists()  # the parts are removed once joined


@pytest.mark.slow
def test_killed_rank_is_restarted_by_torchrun_and_resumes_to_the_identical_file(tmp_path, mnist_root):
    reference = _single(tmp_path / "single.h5", mnist_root, N_KILL, T_KILL, **TORCH_ENGINE)
    out = tmp_path / "dist.h5"
    parts = Path(str(out) + ".parts")
    partial = parts / "part-1-of-2.h5.partial"
    proc = subprocess.Popen(_torchrun(_convert_args(out, mnist_root, N_KILL, T_KILL), max_restarts=1), cwd=tmp_path,
                            env=_env(**TORCH_ENGINE), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed_at = None
    try:
        deadline = time.monotonic() + WAIT_S
        while killed_at is None and proc.poll() is None and time.monotonic() < deadline:
            try:  # the kill follows rank 1's durable progress, not the clock
                done = json.loads((partial / "progress.json").read_text())["rows_done"]
                rows = json.loads((partial / "manifest.json").read_text())["n_rows"]
                pid = json.loads((parts / "rank-1.json").read_text())["pid"]
            except (OSError, ValueError, KeyError):
                done, rows = 0, 0
            if 0 < done < rows:
                os.kill(pid, signal.SIGKILL)
                killed_at = done
            time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert killed_at is not None, "rank 1 finished before any progress was seen; make the conversion longer"
    assert proc.returncode == 0, stderr[-3000:]
    # after torchrun's restart rank 1 continued from what it had committed before the kill
    # the report of rank 1 itself (rank 0 prints its own, at about the same time, into the same pipe)
    resumed = int(re.search(r"\(rank 1 of 2\): \d+ rows \((\d+) already done\)", stdout).group(1))
    assert resumed >= killed_at > 0
    _same_file(reference, out)


def _errors(results):
    return [err.strip().splitlines()[-1] if err.strip() else "" for _, _, err in results]


def test_world_larger_than_the_rows_is_refused_on_every_rank(tmp_path, mnist_root):
    args = _convert_args(tmp_path / "x.h5", mnist_root, 1)
    results = _by_hand([args, args], [tmp_path, tmp_path])
    assert [rc for rc, _, _ in results] == [1, 1]
    for e in _errors(results):
        assert "error: WORLD_SIZE: 2 ranks but only 1 rows to convert" in e
    assert not (tmp_path / "x.h5").exists()


def test_mismatched_arguments_between_ranks_name_the_setting(tmp_path, mnist_root):
    out = tmp_path / "x.h5"
    results = _by_hand([_convert_args(out, mnist_root, 40), _convert_args(out, mnist_root, 40, seed=5)],
                       [tmp_path, tmp_path])
    assert [rc for rc, _, _ in results] == [1, 1]
    for e in _errors(results):
        assert "error: --seed: mismatched arguments between ranks: 5 on rank 1 but 4 on rank 0" in e
    assert not out.exists() and not Path(str(out) + ".parts").exists()


def test_an_output_folder_the_ranks_do_not_share_is_refused(tmp_path, mnist_root):
    # the same relative --out in two folders: what two machines with local disks see
    cwds = [tmp_path / "node0", tmp_path / "node1"]
    for c in cwds:
        (c / "out").mkdir(parents=True)
    args = _convert_args("out/x.h5", mnist_root, 40)
    results = _by_hand([args, args], cwds)
    assert [rc for rc, _, _ in results] == [1, 1]
    for e in _errors(results):
        assert "--out: rank 0 cannot see what rank(s) [1] wrote into 'out/x.h5.parts'" in e
    assert not (cwds[0] / "out" / "x.h5").exists()


def test_torchrun_environment_is_parsed_and_shards_are_refused_under_it():
    from spikingsim.data.distributed import Launch, convert_main, torchrun_env

    assert torchrun_env({"PATH": "/bin"}) is None
    env = {"RANK": "1", "WORLD_SIZE": "2", "LOCAL_RANK": "1", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "1",
           "TORCHELASTIC_RESTART_COUNT": "2"}
    assert torchrun_env(env) == Launch(rank=1, world_size=2, local_rank=1, restart_count=2)
    with pytest.raises(ValueError, match="^RANK: expected 0 <= RANK < WORLD_SIZE = 2, got 2"):
        torchrun_env(dict(env, RANK="2"))
    with pytest.raises(ValueError, match="^MASTER_PORT: not set"):
        torchrun_env({k: v for k, v in env.items() if k != "MASTER_PORT"})
    args = argparse.Namespace(shard="0/2", out="x.h5")
    with pytest.raises(ValueError, match="^--shard: not with torchrun"):
        convert_main(args, Launch(0, 2, 0))


# ---------------------------------------------------------------------------------------------
# DDP training


def test_rank_batches_split_each_global_batch_of_the_seeded_order():
    import torch
    from training.ddp import loss_weight, rank_batches

    order = torch.randperm(23, generator=torch.Generator().manual_seed(0))
    steps = [list(rank_batches(order, 4, 3, r)) for r in range(3)]
    assert [len(s) for s in steps] == [2, 2, 2]  # ceil(23 / (4 * 3)) steps on every rank
    for k in range(2):
        pieces = [steps[r][k][0] for r in range(3)]
        assert torch.equal(torch.cat(pieces), order[12 * k:12 * (k + 1)])  # disjoint, in order, complete
        # DDP averages the ranks' weighted mean losses' gradients: that is the global batch's mean
        g = steps[0][k][1]
        loss = torch.rand(23, generator=torch.Generator().manual_seed(k), dtype=torch.float64)
        ddp = sum(loss_weight(len(p), g, 3) * loss[p].mean() for p in pieces) / 3
        assert ddp.item() == pytest.approx(loss[torch.cat(pieces)].mean().item(), rel=1e-12)
    assert [len(steps[r][1][0]) for r in range(3)] == [3, 4, 4]  # the last global batch of 11


TRAIN_CFG = {"model": {"variant": "ann", "input_scale": 2.0},
             "data": {"train": {"camera": "spikingsim", "split": "train", "limit": 255, "subset_seed": 0,
                                "frames": 8, "seed": 0}},
             "train": {"epochs": 4, "batch_size": 16, "lr": 0.003, "seed": 0, "device": "cpu", "log_every": 4}}


def test_ddp_training_takes_the_single_process_steps_and_reaches_its_accuracy(tmp_path):
    import torch
    import yaml
    from training.data import make_dataset
    from training.evaluate import evaluate_model
    from training.train import load_checkpoint, model_from_checkpoint, train_model

    (tmp_path / "ddp.yaml").write_text(yaml.safe_dump(TRAIN_CFG))
    proc = subprocess.Popen(_torchrun(["--config", "ddp.yaml", "--out", "ddp", "--no-progress"],
                                      module="training.train"),
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # meanwhile the single process, here: 32 = 16 per rank x 2 ranks, the global batch
    single = json.loads(json.dumps(TRAIN_CFG))
    single["train"]["batch_size"] = 32
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _, b = train_model(make_dataset(single["data"]["train"]), single, tmp_path / "single.pt", progress=False)
    finally:
        torch.set_num_threads(threads)
    try:
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    a = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")
    assert a["world_size"] == 2 and a["step"] == b["step"] == 4 * 8  # ceil(255 / 32) steps per epoch
    # Same batches, same data: the logged losses agree up to float32 summation order (DDP sums
    # two half-batch gradients; relative error ~1e-7 per step, Adam carries it over 32 steps).
    la = [row["loss"] for row in a["log"]]
    lb = [row["loss"] for row in b["log"]]
    assert np.allclose(la, lb, rtol=1e-4, atol=1e-5), (la, lb)
    # Accuracy on 300 test digits. Two independent models of accuracy p differ by
    # sqrt(2 p (1 - p) / n) (binomial standard error of the difference); allow 3 of those.
    test = make_dataset({"camera": "spikingsim", "split": "test", "limit": 300, "subset_seed": 1, "frames": 8,
                         "seed": 9})
    acc = [evaluate_model(model_from_checkpoint(s), test, 300, torch.device("cpu"))["accuracy"] for s in (a, b)]
    p, n = sum(acc) / 2, 300
    assert abs(acc[0] - acc[1]) <= 3 * (2 * p * (1 - p) / n) ** 0.5, acc
    assert min(acc) > 0.5, acc  # it did learn (chance is 0.1)


def test_ddp_run_resumed_after_a_crash_matches_the_uninterrupted_one_and_refuses_another_world(
        tmp_path, monkeypatch):
    """The DDP code path (process group, rank-0 checkpoint read and broadcast) in this process, as a
    world of one: a run crashed in epoch 2 and resumed takes the uninterrupted run's steps."""
    import torch
    from test_training import _CrashAfter, random_spike_dataset, tiny_config
    from spikingsim.data.distributed import Launch, Ranks
    from training.train import load_checkpoint, save_checkpoint, train_model

    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    ds, cfg = random_spike_dataset(40, 4, seed=0), tiny_config(epochs=3)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)

    def ddp(data, ckpt, resume=False):
        monkeypatch.setenv("MASTER_PORT", str(_free_port()))
        with Ranks(Launch(0, 1, 0), torch.device("cpu"), timeout_s=60) as ranks:
            return train_model(data, cfg, ckpt, resume=resume, progress=False, ranks=ranks)

    try:
        ref_model, ref = ddp(ds, tmp_path / "a.pt")
        with pytest.raises(KeyboardInterrupt):  # 5 batches per epoch: dies in epoch 2
            ddp(_CrashAfter(ds, 7), tmp_path / "b.pt")
        assert load_checkpoint(tmp_path / "b.pt")["epoch"] == 1
        model, state = ddp(ds, tmp_path / "b.pt", resume=True)
    finally:
        torch.set_num_threads(threads)
    assert [r["loss"] for r in state["log"]] == [r["loss"] for r in ref["log"]]
    for k, v in ref_model.state_dict().items():
        assert torch.equal(v, model.state_dict()[k]), k
    # a checkpoint of 2 ranks cannot be resumed by 1 process: the global batch would change
    two = load_checkpoint(tmp_path / "b.pt")
    save_checkpoint(tmp_path / "c.pt", dict(two, world_size=2, finished=False, epoch=1))
    with pytest.raises(ValueError, match="trained by 2 process"):
        train_model(ds, cfg, tmp_path / "c.pt", resume=True, progress=False)
