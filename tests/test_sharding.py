"""Sharding the map axis over devices and hosts: results must not depend on either.

The device-count checks run ``sharding_worker.py`` once in a subprocess with 4 forced CPU
devices (the flag must be set before JAX starts); it plans and rolls out the same maps on
1, 2 and 4 of them. The multi-host check launches two ``ldh_jax.plan`` processes on this
machine through JAX's coordinator and merges their parts.
"""

from __future__ import annotations

import json
import os
import pickle
import socket
import subprocess
import sys

import numpy as np
import pytest

from ldh_jax import merge
from ldh_jax.core import distributed
from ldh_jax.planner.engine import bucket_sizes
from ldh_jax.instances.problem import save_instance
from ldh_jax.instances.results import read_results, write_results
from planner_cases import easy_instance

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _env(**extra) -> dict:
    env = dict(os.environ)
    for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "SLURM_NTASKS"):
        env.pop(k, None)
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding") / "out.pkl"
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    proc = subprocess.run([sys.executable, os.path.join(HERE, "sharding_worker.py"), str(out)], cwd=ROOT,
                          env=_env(XLA_FLAGS=flags), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out, "rb") as fh:
        return pickle.load(fh)


def _same_maps(a, b):
    assert [r["name"] for r in a] == [r["name"] for r in b]
    for x, y in zip(a, b):
        for k in ("success", "reason", "iterations", "nodes"):
            assert x[k] == y[k], (x["name"], k)
        assert x["cost"] == y["cost"] or (np.isnan(x["cost"]) and np.isnan(y["cost"]))
        assert x.keys() == y.keys()
        for k in x.keys() - {"name", "success", "reason", "iterations", "nodes", "cost", "robots"}:
            np.testing.assert_array_equal(x[k], y[k], err_msg=f"{x['name']}: {k}")
        for (s1, a1, d1), (s2, a2, d2) in zip(x.get("robots", []), y.get("robots", [])):
            np.testing.assert_array_equal(s1, s2)
            np.testing.assert_array_equal(a1, a2)
            np.testing.assert_array_equal(d1, d2)


def test_planner_results_do_not_depend_on_the_device_count(worker):
    assert worker["devices"] == 4
    one = worker["plan"][1]
    assert sum(r["success"] for r in one) == 3 and sum(not r["success"] for r in one) == 4  # both kinds compared
    for d in (2, 4):  # 7 maps: padded to 8 on both, re-packed 8 -> 4 on four devices
        _same_maps(one, worker["plan"][d])
    assert any("re-packing 4 unfinished maps from a batch of 8 into 4" in n for n in worker["notes"][4])


def test_sequential_planner_with_moving_obstacles_is_device_independent(worker):
    one = worker["seq"][1]
    assert one[0]["success"] and len(one[0]["robots"]) == 2  # robot 1 planned around robot 0
    _same_maps(one, worker["seq"][2])


def test_rollouts_do_not_depend_on_the_device_count(worker):
    one = worker["roll"][1]
    assert one.states.shape[0] == 5  # padding to 6 / 8 maps is cut off again
    assert {int(r) for r in one.reason} == {1, 2}  # successes and collisions
    for d in (2, 4):
        for field in ("states", "controls", "num_steps", "success", "reason"):
            np.testing.assert_array_equal(getattr(one, field), getattr(worker["roll"][d], field), err_msg=field)


def test_the_metric_of_a_large_team_is_device_independent(worker):
    np.testing.assert_array_equal(worker["metric"][1], worker["metric"][4])  # the blocked sum's loop, sharded


def test_buckets_are_multiples_of_the_device_count():
    assert bucket_sizes(64, 4) == [64, 16, 4, 1]  # one device: as before
    assert bucket_sizes(7, 4) == [7, 2, 1]
    assert bucket_sizes(8, 4, 4) == [8, 4]
    assert bucket_sizes(6, 4, 2) == [6, 2]
    assert bucket_sizes(64, 4, 8) == [64, 16, 8]
    assert bucket_sizes(12, 2, 4) == [12, 8, 4]


def test_launcher_detection():
    assert distributed._launcher({}) is None
    assert distributed._launcher({"SLURM_JOB_ID": "1", "SLURM_STEP_NODELIST": "n1", "SLURM_NTASKS": "1",
                                  "SLURM_PROCID": "0", "SLURM_LOCALID": "0"}) is None  # one task: nothing to join
    assert distributed._launcher({"SLURM_JOB_ID": "1", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_NTASKS": "2",
                                  "SLURM_PROCID": "1", "SLURM_LOCALID": "0"}) == {}  # JAX reads Slurm itself
    assert distributed._launcher({"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "2",
                                  "JAX_PROCESS_ID": "1"}) == {"coordinator_address": "h:1234", "num_processes": 2,
                                                              "process_id": 1}
    assert distributed._launcher({"OMPI_MCA_orte_hnp_uri": "1.2;tcp://h:1", "OMPI_COMM_WORLD_SIZE": "4"}) == {}


def _row(name, success=1):
    return dict(map=name, n_robots=2, variant="NONE", planner="joint", seed=0, success=success, reason="",
                iterations=3, nodes=4, wall_time=1.0, cost="", makespan="",
                solution=f"solutions/{name}.yaml" if success else "")


def test_merge_interleaves_parts_and_refuses_missing_ones(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    names = [f"m{k}" for k in range(5)]
    for p in (0, 1):  # process p planned maps p, p+2, ...
        write_results(run / f"results.{p}.csv", [_row(n, success=int(k % 3 != 0)) for k, n in enumerate(names)
                                                 if k % 2 == p])
        (run / f"summary.{p}.json").write_text(json.dumps({"variant": "NONE", "wall_time": 1.0 + p, "process": p,
                                                           "processes": 2}))
    rows = merge.merge([str(run)])
    assert [r["map"] for r in rows] == names
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["maps"], summary["solved"], summary["wall_time"], summary["processes"]) == (5, 3, 2.0, 2)
    assert [r["map"] for r in read_results(run / "results.csv")] == names
    # Joined into another folder, solution paths still point at the files.
    rows = merge.merge([str(run)], out=str(tmp_path / "joined"))
    assert rows[1]["solution"] == os.path.join("..", "run", "solutions", "m1.yaml")
    (run / "summary.1.json").unlink()
    assert merge.main([str(run)]) == 2
    (run / "results.1.csv").unlink()
    (run / "summary.0.json").write_text(json.dumps({"processes": 2}))
    with pytest.raises(merge.InputError, match="missing \\[1\\]"):
        merge.read_parts(str(run))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_processes(module: str, args: list, out, count: int = 2) -> tuple[list[int], list[str]]:
    """Launch ``count`` local processes of one JAX distributed job; return exit codes and logs."""
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, "-m", module, *args, "--out", str(out)],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=_env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES=str(count),
                                       JAX_PROCESS_ID=str(p)))
             for p in range(count)]
    logs = [p.communicate(timeout=300)[0] for p in procs]
    return [p.returncode for p in procs], logs


def test_two_processes_plan_their_own_maps_and_merge_to_the_single_process_result(tmp_path):
    from ldh_jax.generate import generate_maps
    from ldh_jax.plan import main as plan_main

    maps = tmp_path / "maps"
    for inst in [easy_instance(f"easy_{k}") for k in range(2)] + generate_maps(4, 0.1, 1, 0):
        save_instance(inst, maps / f"{inst.name}.yaml")
    # The default capacity, and a 4-robot map that plain RRT does not solve in 3,000 iterations:
    # its tree passes the search-ahead threshold, the path users reach at real sizes.
    args = [str(maps), "--variant", "NONE", "--max-iterations", "3000", "--no-progress"]
    codes, logs = run_processes("ldh_jax.plan", args, tmp_path / "multi")
    assert codes == [0, 0], logs
    assert "process 1 of 2" in logs[1]
    parts = [read_results(tmp_path / "multi" / f"results.{p}.csv") for p in (0, 1)]
    assert [len(t) for t in parts] == [2, 1]  # every second map
    assert merge.main([str(tmp_path / "multi")]) == 0
    assert plan_main([*args, "--out", str(tmp_path / "single")]) == 0
    multi, single = (read_results(tmp_path / d / "results.csv") for d in ("multi", "single"))
    keys = ("map", "success", "reason", "iterations", "nodes", "cost", "solution")
    assert [[r[k] for k in keys] for r in multi] == [[r[k] for k in keys] for r in single]
    assert int(multi[-1]["nodes"]) > 1024 and multi[-1]["reason"] == "max_iterations"  # past the first size class (1k): the search-ahead path
    summary = json.loads((tmp_path / "multi" / "summary.json").read_text())
    assert summary["processes"] == 2 and summary["maps"] == 3
    assert summary["map_seconds"] == pytest.approx(sum(float(r["map_seconds"]) for r in multi), rel=1e-3, abs=1e-5)
