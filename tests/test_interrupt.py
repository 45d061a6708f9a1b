"""A real Ctrl-C (SIGINT) in the middle of ``python -m train.steer``: no partial file, and a rerun resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from test_training import write_synthetic_shards

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EPOCHS = 30


def _lines(path: str) -> list[str]:
    try:
        with open(path) as fh:
            return fh.read().splitlines()
    except FileNotFoundError:
        return []


def _check_nothing_partial(workdir: str) -> list[int]:
    """Assert every file under ``workdir`` is whole; return the checkpointed steps."""
    for root, dirs, files in os.walk(workdir):
        for name in dirs + files:
            assert "tmp" not in name, f"temporary file left behind: {os.path.join(root, name)}"
    ckpt = os.path.join(workdir, "checkpoints")
    steps = sorted(int(d) for d in os.listdir(ckpt) if d.isdigit()) if os.path.isdir(ckpt) else []
    for s in steps:  # Orbax writes this last, after the step's arrays and metadata
        assert os.path.exists(os.path.join(ckpt, str(s), "_CHECKPOINT_METADATA")), f"incomplete checkpoint {s}"
    rows = [json.loads(line) for line in _lines(os.path.join(workdir, "metrics.jsonl"))]  # every line whole
    assert [r["epoch"] for r in rows] == list(range(1, len(rows) + 1))
    assert not rows or rows[-1]["epoch"] <= max(steps), "a metrics line names an epoch that was not saved"
    summary = os.path.join(workdir, "summary.json")
    if os.path.exists(summary):
        with open(summary) as fh:
            json.load(fh)
    png = os.path.join(workdir, "loss.png")
    if os.path.exists(png):
        with open(png, "rb") as fh:
            data = fh.read()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data.endswith(b"IEND\xaeB`\x82")
    return steps


@pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX signals")
def test_sigint_mid_training_leaves_whole_files_and_a_rerun_resumes(tmp_path):
    data, work = tmp_path / "data", tmp_path / "w"
    write_synthetic_shards(str(data), maps=2, per_map=40)
    cmd = [sys.executable, "-m", "train.steer", "--data", str(data), "--out", str(work),
           "--epochs", str(EPOCHS), "--eval-maps", "0"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    metrics = os.path.join(work, "metrics.jsonl")
    deadline = time.monotonic() + 240
    while len(_lines(metrics)) < 2:  # mid-training: a few epochs saved, most still to run
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "training never started"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "interrupted", err[-2000:]
    steps = _check_nothing_partial(str(work))
    done = len(_lines(metrics))
    assert 2 <= done < EPOCHS and steps, "the interrupt did not land mid-training"
    assert not os.path.exists(work / "summary.json")

    again = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    _check_nothing_partial(str(work))
    rows = [json.loads(line) for line in _lines(metrics)]
    assert [r["epoch"] for r in rows] == list(range(1, EPOCHS + 1))
    with open(work / "summary.json") as fh:
        summary = json.load(fh)
    assert summary["epochs_done"] == EPOCHS and summary["best_epoch"] >= 1
