"""Every subcommand turns user errors into one line on stderr and a non-zero exit, never a traceback."""
from __future__ import annotations

import subprocess
import sys


import numpy as np
import pytest
import torch

import spikingsim
from spikingsim.formats import io
from spikingsim.cli import COMMANDS, main


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "spikingsim", *args], capture_output=True, text=True, cwd=cwd)


def one_line_error(r, code):
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert lines and "Traceback" not in r.stderr, r.stderr
    return lines[-1]


@pytest.fixture()
def image_file(tmp_path):
    import cv2
    p = tmp_path / "img.png"
    cv2.imwrite(str(p), (np.arange(30 * 40).reshape(30, 40) % 256).astype(np.uint8))
    return p


def test_every_subcommand_has_help():
    for name in COMMANDS:
        r = run(name, "--help")
        assert r.returncode == 0 and "usage" in r.stdout, name


def test_simulate_writes_every_format_and_reports_the_rate(tmp_path, image_file):
    for ext in ("npz", "dat", "h5"):
        out = tmp_path / f"s.{ext}"
        r = run("simulate", str(image_file), "--frames", "20", "--model", "ifm", "--seed", "1", "--out", str(out))
        assert r.returncode == 0, r.stderr
        assert "mean rate" in r.stdout
        kw = {"height": 30, "width": 40} if ext == "dat" else {}
        s = io.read_spikes(out, **kw)
        assert tuple(s.shape) == (20, 30, 40)
    expected = spikingsim.simulate(io.read_recording(tmp_path / "s.npz").image, 20, "ifm", seed=1,
                                   index=__import__("torch").tensor([0]))[:, 0]
    assert (io.read_spikes(tmp_path / "s.npz").bool() == expected).all()


@pytest.mark.parametrize("args, code, needle", [
    (("simulate", "MISSING.png", "--frames", "5", "--out", "o.npz"), 1, "no such file"),
    (("simulate", "{txt}", "--frames", "5", "--out", "o.npz"), 1, "cannot read"),
    (("simulate", "{img}", "--frames", "5", "--model", "nonsense", "--out", "o.npz"), 1, "unknown model"),
    (("simulate", "{img}", "--frames", "0", "--out", "o.npz"), 2, "--frames"),
    (("simulate", "{img}", "--frames", "-4", "--out", "o.npz"), 2, "--frames"),
    (("simulate", "{img}", "--frames", "5", "--out", "o.txt"), 1, "--out"),
    (("info", "{truncated_dat}"), 1, "not a whole number of"),
    (("info", "{foreign_h5}"), 1, ""),
    (("info", "{bad_npz}"), 1, ""),
    (("info", "{garbage_h5}"), 1, ""),
    (("convert", "--dataset", "nonsense", "--frames", "5", "--seed", "0", "--out", "x.h5"), 1, "dataset"),
    (("convert", "--dataset", "mnist", "--frames", "5", "--seed", "0", "--model", "nope", "--out", "x.h5"), 1,
     "model"),
])
def test_user_errors_are_one_line_and_exit_nonzero(tmp_path, image_file, args, code, needle):
    import h5py
    txt = tmp_path / "notes.txt"
    txt.write_text("not an image")
    trunc = tmp_path / "t.dat"
    trunc.write_bytes(b"\x00" * (12500 * 3 + 7))
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["something"] = np.zeros(3)
    bad_npz = tmp_path / "bad.npz"
    np.savez(bad_npz, hello=np.zeros(3))
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    subst = {"{img}": str(image_file), "{txt}": str(txt), "{truncated_dat}": str(trunc),
             "{foreign_h5}": str(foreign), "{bad_npz}": str(bad_npz), "{garbage_h5}": str(garbage)}
    r = run(*[subst.get(a, a) for a in args], cwd=tmp_path)
    line = one_line_error(r, code)
    assert needle in line, line


def test_debug_flag_shows_the_traceback(tmp_path):
    r = run("--debug", "simulate", "MISSING.png", "--frames", "5", "--out", str(tmp_path / "o.npz"))
    assert r.returncode == 1 and "Traceback" in r.stderr


def test_main_returns_exit_codes_in_process(tmp_path, image_file, capsys):
    assert main(["simulate", str(image_file), "--frames", "3", "--out", str(tmp_path / "a.npz")]) == 0
    assert main(["simulate", str(tmp_path / "nope.png"), "--frames", "3", "--out", str(tmp_path / "a.npz")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_simulate_a_video_file_streams_it_through_the_engine(tmp_path):
    import cv2
    clip = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 1000, (40, 30))
    for k in range(6):
        f = np.zeros((30, 40, 3), np.uint8)
        f[:, 5 * k:5 * k + 5] = 255
        w.write(f)
    w.release()
    out = tmp_path / "clip.npz"
    r = run("simulate", str(clip), "--model", "ifm", "--seed", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    s = io.read_spikes(out)
    assert tuple(s.shape) == (200, 30, 40)  # 5 ms between the first and last video frame = 200 frames
    # the bright bar moves right: the spike centroid moves right over time
    cols = torch.arange(40, dtype=torch.float32)
    first, last = s[:40].float().sum((0, 1)), s[-40:].float().sum((0, 1))
    assert (first * cols).sum() / first.sum() < (last * cols).sum() / last.sum()


def test_top_level_help_lists_every_command_without_importing_torch():
    code = ("import sys\nfrom spikingsim.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'torch' not in sys.modules, 'spikingsim --help imported torch'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    for name in COMMANDS:
        assert name in r.stdout, name
