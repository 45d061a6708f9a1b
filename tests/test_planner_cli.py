"""``python -m ldh_jax.plan``: outputs on a tiny map, and one-line errors on bad input."""

import csv
import json
import os
import subprocess
import sys

import pytest

from ldh_jax.plan import main
from ldh_jax.instances.problem import load_instance, save_instance
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate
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
    assert main([SWAP2, "--variant", "NONE", "--capacity", "256", "--max-iterations", "3", "--out", str(out),
                 "--no-progress"]) == 0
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
    assert "no instance files" in _bad(tmp_path, capsys, str(tmp_path / "empty"))
    # A capacity below the longest policy extension of the default BOTH+: one line naming the flag.
    assert "--capacity" in _bad(tmp_path, capsys, easy_file, "--capacity", "256")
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


def test_ctrl_c_keeps_every_finished_map_and_a_rerun_resumes(tmp_path, capsys):
    """A real SIGINT to ``python -m ldh_jax.plan`` while a hard map is still planning."""
    import signal
    import time

    from ldh_jax.generate import generate_maps

    maps = tmp_path / "maps"
    easy = [easy_instance(f"easy_{k}") for k in range(3)]  # one batch, solved in the first chunk
    hard = generate_maps(4, 0.1, 1, 0)[0]  # the next batch: plain RRT fills its tree (capacity) instead
    for inst in easy + [hard]:
        save_instance(inst, maps / f"{inst.name}.yaml")
    out = tmp_path / "out"
    args = [str(maps), "--variant", "NONE", "--capacity", "2048", "--max-iterations", "100000", "--time-limit", "0",
            "--seed", "3", "--out", str(out), "--no-progress"]
    # SIGINT reaches the child's Python with its default handler, also where the suite was started
    # with it ignored (tests/conftest.py's _sigint_default hands each test Python's handler).
    proc = subprocess.Popen([sys.executable, "-m", "ldh_jax.plan", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "results.csv").exists() and len(list(csv.DictReader(open(out / "results.csv")))) == 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()  # the hard map is still planning
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err, err
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [r["map"] for r in rows] == [f"easy_{k}" for k in range(3)] and all(r["success"] == "1" for r in rows)
    assert json.loads((out / "summary.json").read_text())["maps"] == 3
    assert sorted(os.listdir(out / "solutions")) == [f"easy_{k}.yaml" for k in range(3)]  # no partial or temp file
    assert not [f for f in os.listdir(out) if ".tmp" in f]
    for inst in easy:
        assert validate(inst, load_solution(out / "solutions" / f"{inst.name}.yaml")).valid
    before = (out / "solutions" / "easy_0.yaml").read_text()
    # Changed settings are refused; the same command plans only the map that is left.
    assert "seed" in _bad(tmp_path, capsys, *args[:-5], "--seed", "4", "--out", str(out))
    assert main(args) == 0
    printed = capsys.readouterr()
    assert "solved 3/4 maps (3 from an earlier run)" in printed.out
    assert printed.err.splitlines()[0].startswith("resuming: 3 of 4 maps kept from an earlier run"), printed.err
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [r["map"] for r in rows] == [f"easy_{k}" for k in range(3)] + [hard.name]
    assert rows[-1]["reason"] == "capacity" and float(rows[-1]["map_seconds"]) > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["maps"] == 4 and summary["resumed"] == 3
    assert (out / "solutions" / "easy_0.yaml").read_text() == before


def test_ctrl_c_during_a_compilation_exits_130_and_keeps_the_finished_maps(tmp_path):
    """SIGINT while XLA compiles the second batch's kernel (a new robot count, a cold cache)."""
    import signal
    import threading
    import time

    from ldh_jax.generate import generate_maps

    maps = tmp_path / "maps"
    for k in range(2):  # the first batch: 2 robots, solved in its first chunk
        save_instance(easy_instance(f"easy_{k}"), maps / f"easy_{k}.yaml")
    hard = generate_maps(4, 0.1, 1, 0)[0]  # the second batch: 4 robots, a kernel of its own
    save_instance(hard, maps / f"{hard.name}.yaml")
    out = tmp_path / "out"
    env = {**os.environ, "JAX_LOG_COMPILES": "1", "LDH_JAX_COMPILE_CACHE": str(tmp_path / "cold")}
    cmd = [sys.executable, "-m", "ldh_jax.plan", str(maps), "--variant", "NONE", "--capacity", "2048",
           "--max-iterations", "100000", "--time-limit", "0", "--seed", "3", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # see above
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()

    def rows() -> int:
        path = out / "results.csv"
        return len(list(csv.DictReader(open(path)))) if path.exists() else 0

    deadline = time.monotonic() + 300
    seen = None
    while time.monotonic() < deadline and proc.poll() is None:
        if seen is None and rows() == 2:
            seen = len(lines)  # the first batch is written; the next compilation is the second batch's
        if seen is not None and any("Compiling jit(run_chunk)" in line for line in lines[seen:]):
            break
        time.sleep(0.02)
    assert proc.poll() is None and seen is not None, "".join(lines[-50:])
    time.sleep(0.5)  # past the lowering (0.3 s here), inside XLA's compile (1.5 s here)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    err = "".join(lines)
    assert proc.returncode == 130, (proc.returncode, err[-3000:])
    assert "Traceback" not in err and "interrupted" in lines[-1], err[-3000:]
    kept = list(csv.DictReader(open(out / "results.csv")))
    assert [r["map"] for r in kept] == ["easy_0", "easy_1"] and all(r["success"] == "1" for r in kept)
    assert sorted(os.listdir(out / "solutions")) == ["easy_0.yaml", "easy_1.yaml"]
    assert not [f for f in os.listdir(out) if ".tmp" in f]
