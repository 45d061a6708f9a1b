"""``python -m ldh_jax.plan``: outputs on a tiny map, and one-line errors on bad input."""

import csv
import json
import os
import subprocess
import sys

import pytest

from ldh_jax.plan import main
from ldh_jax.problem import load_instance, save_instance
from ldh_jax.solution import load_solution
from ldh_jax.validate import validate
from planner_cases import SWAP2, easy_instance


@pytest.fixture(scope="module")
def easy_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "easy.yaml"
    save_instance(easy_instance(), path)
    return str(path)


@pytest.mark.parametrize("variant", ["NONE", "BOTH"])
def test_plan_writes_validated_solutions_results_and_summary(easy_file, tmp_path, variant, capsys):
    out = tmp_path / "out"
    rc = main([easy_file, "--variant", variant, "--heuristics", "analytic", "--capacity", "256",
               "--max-iterations", "200", "--seed", "3", "--out", str(out), "--no-progress"])
    assert rc == 0
    assert "solved 1/1" in capsys.readouterr().out
    with open(out / "results.csv") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["map"] == "easy" and row["variant"] == variant and row["seed"] == "3" and row["success"] == "1"
    assert row["planner"] == "joint" and int(row["iterations"]) >= 1 and row["solution"] == "solutions/easy.yaml"
    sol = load_solution(out / row["solution"])
    assert validate(load_instance(easy_file), sol).valid and sol.meta["variant"] == variant
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solved"] == 1 and summary["maps"] == 1 and summary["by_robots"] == {"2": {"maps": 1, "solved": 1}}


def test_unsolved_maps_still_exit_zero(tmp_path, capsys):
    out = tmp_path / "out"
    assert main([SWAP2, "--capacity", "256", "--max-iterations", "3", "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solved"] == 0 and summary["unsolved"] == 1
    assert not os.listdir(out / "solutions")


def _bad(tmp_path, capsys, *args):
    rc = main(["--out", str(tmp_path / "o"), "--no-progress", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_bad_input_is_one_line_and_exit_2(tmp_path, easy_file, capsys):
    assert "cannot read file" in _bad(tmp_path, capsys, str(tmp_path / "missing.yaml"))
    broken = tmp_path / "broken.yaml"
    broken.write_text("environment: {min: [0, 0\n")
    assert "malformed YAML" in _bad(tmp_path, capsys, str(broken))
    nofield = tmp_path / "nofield.yaml"
    nofield.write_text("environment: {min: [0, 0], max: [4, 4]}\n")
    assert "robots" in _bad(tmp_path, capsys, str(nofield))
    assert str(tmp_path / "nohead") in _bad(tmp_path, capsys, easy_file, "--variant", "STEER", "--steer",
                                            str(tmp_path / "nohead"))
    assert "repeats" in _bad(tmp_path, capsys, easy_file, easy_file)
    assert "--batch" in _bad(tmp_path, capsys, easy_file, "--batch", "0")
    (tmp_path / "empty").mkdir()
    assert "no .yaml" in _bad(tmp_path, capsys, str(tmp_path / "empty"))
    (tmp_path / "afile").write_text("")
    assert "--out" in _bad(tmp_path, capsys, easy_file, "--out", str(tmp_path / "afile"))
    assert "exceeds" in _bad(tmp_path, capsys, easy_file, "--memory-limit-gb", "1e-6")


def test_module_entry_point_reports_bad_input_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ldh_jax.plan", str(tmp_path / "nope.yaml"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr


def test_both_binds_the_shipped_heads_by_default(easy_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([easy_file, "--variant", "BOTH", "--capacity", "256", "--max-iterations", "400", "--seed", "3",
                 "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["heuristics"] == "learned" and summary["maps"] == 1
