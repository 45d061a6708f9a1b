"""Atomic writes (ldh_jax.core.fileio): the target is whole or untouched, and no temporary file stays."""

import json
import os

import pytest

from ldh_jax.core import fileio


def test_interrupted_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "summary.json"
    fileio.atomic_write_json(path, {"epochs": 1})

    def interrupted(tmp):
        with open(tmp, "w") as fh:
            fh.write('{"epochs": ')  # half written when Ctrl-C arrives
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fileio.atomic_write_with(path, interrupted)
    assert json.loads(path.read_text()) == {"epochs": 1}
    assert os.listdir(tmp_path) == ["summary.json"]


def test_unserializable_json_writes_nothing(tmp_path):
    with pytest.raises(TypeError):
        fileio.atomic_write_json(tmp_path / "a" / "x.json", {"bad": object()})
    assert not (tmp_path / "a" / "x.json").exists()


def test_each_format_round_trips(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fileio.atomic_write_csv(tmp_path / "r.csv", [{"map": "m", "cost": 1.5, "extra": 0}], ["map", "cost"])
    assert (tmp_path / "r.csv").read_text().splitlines() == ["map,cost", "m,1.5"]
    fileio.atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    fileio.atomic_save_npz(tmp_path / "s.npz", a=np.arange(3))
    with np.load(tmp_path / "s.npz") as z:
        assert z["a"].tolist() == [0, 1, 2]
    fig, ax = plt.subplots()
    ax.plot([0, 1])
    fileio.atomic_save_figure(fig, tmp_path / "f.png", dpi=20)
    plt.close(fig)
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path)) == ["b.bin", "f.png", "r.csv", "s.npz"]


def test_deferred_interrupt_finishes_the_block_then_raises():
    import signal

    done = []
    with pytest.raises(KeyboardInterrupt):
        with fileio.deferred_interrupt():
            signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of a two-part write
            done.append("checkpoint")
            done.append("metrics line")
    assert done == ["checkpoint", "metrics line"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_the_fast_yaml_dump_writes_pyyaml_s_own_text():
    import yaml
    doc = {
        "success": True,
        "cost": 3.0000000000000004,
        "durations": [0.1, 1e-300, -0.0, 12345678.901234567],
        "result": [{"states": [[0.5, -1.25, 1 / 3, 2.0]] * 3, "actions": [[0.1, 0.2]] * 2}] * 2,
        "meta": {"planner": "joint", "note": "yes: a 'quoted' #string", "empty": [], "nested": {"k": None}},
        "names": ["on", "no", "1.5", "", "a" * 120],
    }
    assert fileio.safe_dump_yaml(doc) == yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    assert fileio.safe_load_yaml(fileio.safe_dump_yaml(doc)) == doc
