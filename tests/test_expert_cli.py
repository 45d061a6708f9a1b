"""``python -m train.expert``: solutions, results.csv, bad input."""

import os

import numpy as np

from ldh_jax.generate import generate_maps
from ldh_jax.instances.problem import load_instance, save_instance
from ldh_jax.instances.results import read_results
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate
from train import expert


def test_cli_writes_validated_solutions_and_results(tmp_path, capsys):
    inst = generate_maps(2, 0.1, 1, seed=5)[0]
    path = tmp_path / "maps" / f"{inst.name}.yaml"
    os.makedirs(path.parent)
    save_instance(inst, path)
    out = tmp_path / "out"
    assert expert.main([str(path.parent), "--out", str(out), "--no-progress"]) == 0
    rows = read_results(out / "results.csv")
    assert len(rows) == 1 and rows[0]["status"] == "kept" and rows[0]["success"] == "1"
    assert rows[0]["variant"] == "EXPERT" and rows[0]["planner"] == "expert"
    sol = load_solution(out / rows[0]["solution"])
    report = validate(load_instance(path), sol)
    assert report.valid and np.isclose(float(rows[0]["cost"]), report.cost, rtol=1e-4)
    assert "kept 1/1" in capsys.readouterr().out


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("environment: {min: [0, 0], max: [8, 8]}\nrobots: [{type: double_integrator, start: [1, 1, 0]}]\n")
    assert expert.main([str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.yaml" in err and "start" in err
    assert expert.main([str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")]) == 2


def test_cli_rerun_resumes_and_keeps_map_order(tmp_path, capsys):
    insts = generate_maps(2, 0.1, 2, seed=5)
    maps = tmp_path / "maps"
    os.makedirs(maps)
    for inst in insts:
        save_instance(inst, maps / f"{inst.name}.yaml")
    out = tmp_path / "out"
    assert expert.main([str(maps / f"{insts[1].name}.yaml"), "--out", str(out), "--no-progress"]) == 0
    first = read_results(out / "results.csv")
    assert expert.main([str(maps), "--out", str(out), "--no-progress"]) == 0
    rows = read_results(out / "results.csv")
    assert [r["map"] for r in rows] == [inst.name for inst in insts]
    assert rows[1] == first[0]  # not solved again
    assert rows[0]["status"] == "kept" and "kept 2/2" in capsys.readouterr().out
    assert expert.main([str(maps), "--out", str(out), "--no-progress", "--step-time", "2.0"]) == 2  # other settings
    assert "step_time" in capsys.readouterr().err
