"""``python -m train.data``: shards readable by load_shards, resume, --shard, bad input."""

import json
import os

import numpy as np

from train import data
from train.shards import list_shards, load_shards

TINY = ["--robots", "2", "--density", "0.1", "--maps", "2", "--maps-per-shard", "1", "--no-progress"]


def test_data_cli_writes_shards_and_resumes(tmp_path, capsys):
    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "0", "--out", out]) == 0
    obs, target, cfg = load_shards(os.path.join(out, "shards"))
    assert len(list_shards(out)) == 2 and len(target) > 0
    assert obs.neighbors.shape == (len(target), cfg.max_neighbors, 4)
    assert np.all(np.linalg.norm(target, axis=1) <= 0.5 + 1e-5)
    assert np.all(obs.neighbor_mask.sum(axis=1) <= 1)  # two robots: at most one neighbour
    with open(os.path.join(out, "manifest.json")) as fh:
        manifest = json.load(fh)
    st = manifest["stats"]["n2_d10"]
    assert st["maps"] == 2 and st["points"] == len(target) and st["kept"] == 2
    assert "points/s" in capsys.readouterr().out

    mtimes = {p: os.path.getmtime(p) for p in list_shards(out)}
    assert data.main(TINY + ["--workers", "1", "--out", out]) == 0  # nothing pending: no pool
    with open(os.path.join(out, "manifest.json")) as fh:
        again = json.load(fh)
    assert again["shards_skipped_this_run"] == 2 and again["shards_written_this_run"] == 0
    assert {p: os.path.getmtime(p) for p in list_shards(out)} == mtimes
    assert again["stats"]["n2_d10"]["points"] == len(target)


def test_data_worker_process_and_shard_split(tmp_path):
    out = str(tmp_path / "ds")
    assert data.main(TINY + ["--workers", "1", "--shard", "1/2", "--out", out]) == 0
    names = [os.path.basename(p) for p in list_shards(out)]
    assert names == ["n2_d10_000001-000002.npz"]  # the second shard only
    assert os.path.exists(os.path.join(out, "manifest.shard1of2.json"))
    load_shards(os.path.join(out, "shards"))


def test_data_bad_input_exit_2(tmp_path, capsys):
    out = str(tmp_path / "ds")
    for bad in (["--shard", "2/2"], ["--shard", "x"], ["--density", "1.5"], ["--robots", "0"], ["--maps", "0"]):
        assert data.main(TINY + bad + ["--out", out]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("error:")
    assert data.main(TINY + ["--workers", "0", "--maps", "1", "--out", out]) == 0
    assert data.main(TINY + ["--workers", "0", "--seed", "1", "--out", out]) == 2  # other settings, same folder
    assert "other settings" in capsys.readouterr().err


def test_more_maps_extend_the_dataset_and_replace_a_partial_shard(tmp_path):
    out = str(tmp_path / "ds")
    args = ["--robots", "2", "--density", "0.1", "--maps-per-shard", "2", "--workers", "0", "--no-progress", "--out", out]
    assert data.main(args + ["--maps", "1"]) == 0
    assert [os.path.basename(p) for p in list_shards(out)] == ["n2_d10_000000-000001.npz"]
    assert data.main(args + ["--maps", "3"]) == 0
    assert [os.path.basename(p) for p in list_shards(out)] == ["n2_d10_000000-000002.npz", "n2_d10_000002-000003.npz"]
    with open(os.path.join(out, "manifest.json")) as fh:
        assert json.load(fh)["stats"]["n2_d10"]["maps"] == 3
