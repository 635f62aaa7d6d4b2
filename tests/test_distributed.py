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
    return [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(nproc),
            "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "--local-addr", "127.0.0.1",
            "--monitor-interval", "0.2", "--max-restarts", str(max_restarts), "-m", module, *args,
            "--dist-timeout", "90"] if module == "spikingsim" else [
            sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", str(nproc),
            "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "--local-addr", "127.0.0.1",
            "--monitor-interval", "0.2", "--max-restarts", str(max_restarts), "-m", module, *args]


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
    from spikingsim.datasets import get_dataset
    get_dataset("mnist", "test", root=root)  # build the IDX files once
    return root


def _single(out, root, n, frames=20):
    subprocess.run([sys.executable, "-m", "spikingsim", *_convert_args(out, root, n, frames)], check=True,
                   capture_output=True, env=_env(), timeout=WAIT_S)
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


def test_torchrun_conversion_equals_the_single_process_file_byte_for_byte(tmp_path, mnist_root):
    ref = _single(tmp_path / "single.h5", mnist_root, 300)
    out = tmp_path / "dist.h5"
    r = subprocess.run(_torchrun(_convert_args(out, mnist_root, 300)), capture_output=True, text=True,
                       env=_env(), timeout=WAIT_S, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "rank 1 of 2" in r.stdout and "rank 0 of 2" in r.stdout  # both ranks converted a part
    _same_file(ref, out)
    assert not Path(str(out) + ".parts").exists()  # the parts are removed once joined


def test_killed_rank_is_restarted_by_torchrun_and_resumes_to_the_identical_file(tmp_path, mnist_root):
    n, frames = 1500, 60
    ref = _single(tmp_path / "single.h5", mnist_root, n, frames)
    out = tmp_path / "dist.h5"
    parts = Path(str(out) + ".parts")
    progress = parts / "part-1-of-2.h5.partial" / "progress.json"
    proc = subprocess.Popen(_torchrun(_convert_args(out, mnist_root, n, frames), max_restarts=1), cwd=tmp_path,
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed_at = None
    try:
        deadline = time.monotonic() + WAIT_S
        while killed_at is None and proc.poll() is None and time.monotonic() < deadline:
            try:  # the kill follows the rank's durable progress, not the clock
                done = json.loads(progress.read_text())["rows_done"]
                pid = json.loads((parts / "rank-1.json").read_text())["pid"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.02)
                continue
            if done > 0:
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
    # after the restart rank 1 continued from what it had committed before the kill
    line = next(s for s in stdout.splitlines() if "rank 1 of 2" in s)
    resumed = int(line.split("(")[2].split(" already")[0])
    assert resumed >= killed_at > 0
    _same_file(ref, out)
