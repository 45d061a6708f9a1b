"""``python -m ldh_jax.plan examples/ --variant BOTH+ --export dbcbs --out DIR``: a folder of mixed files, as
users keep them, planned in one run: every instance in it (db-CBS's, and a three-type mixed team), the solution
file skipped with one line, and each plan also written on db-CBS's fixed step (``ldh_jax.exact.export``), read
back, validated, and held to what db-CBS's checker asks of a result file."""

from __future__ import annotations

import glob
import os

import numpy as np
import pytest
import yaml

from ldh_jax import plan
from ldh_jax.exact import reference
from ldh_jax.exact.export import DBCBS_DT
from ldh_jax.exact.validator import validate
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.results import read_results
from ldh_jax.instances.solution import load_solution

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(ROOT, "examples")
MIXED = "mixed3_double_integrators"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("examples") / "out"
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = plan.main([EXAMPLES, "--variant", "BOTH+", "--export", "dbcbs", "--max-iterations", "400",
                          "--time-limit", "0", "--out", str(out), "--no-progress"])
    assert code == 0, err.getvalue()[-2000:]
    return out, {r["map"]: r for r in read_results(str(out / "results.csv"))}, err.getvalue()


def test_a_folder_of_mixed_files_plans_its_instances(run):
    _, rows, err = run
    assert "skipping" in err and "swap2_solution.yaml: a solution file, not an instance" in err
    instances = sorted(os.path.basename(p)[:-5] for p in glob.glob(os.path.join(EXAMPLES, "*.yaml"))
                       if "solution" not in p)
    assert sorted(rows) == instances and len(instances) >= 3
    for row in rows.values():
        assert row["first_rollout"] in ("solved", "collision", "timeout"), row
    assert "outside the trained range" in err  # db-CBS's robots are unlike the paper's the heads learned on
    assert rows["swap2_double_integrator"]["success"] == "1"


def test_a_three_type_team_is_planned_validated_and_drawn(run, tmp_path):
    out, rows, _ = run
    inst = load_instance(os.path.join(EXAMPLES, MIXED + ".yaml"))
    assert len(set(inst.robot_types)) == 3
    assert len(set(inst.radius.tolist())) == 3 and len(set(inst.max_acceleration.tolist())) == 3
    assert rows[MIXED]["success"] == "1", rows[MIXED]
    sol = load_solution(out / rows[MIXED]["solution"])
    report = validate(inst, sol)  # the JAX kernels and the float64 reference, each robot its own size
    assert report.valid, report.errors
    ref = reference.validate(inst, sol)
    assert ref.valid and ref.min_pair_distance > 0.125 + 0.15 - 1e-9  # the two smallest robots' discs apart
    for i, r in enumerate(sol.robots):  # each robot within its own bounds
        assert np.all(np.linalg.norm(r.actions, axis=-1) <= inst.max_acceleration[i] * (1 + 1e-6))
        assert np.all(np.linalg.norm(r.states[:, 2:], axis=-1) <= inst.max_velocity[i] * (1 + 1e-6))
    from ldh_jax.instances.viz import figure, save_figure

    path = tmp_path / "mixed.png"
    save_figure(figure(inst, sol), str(path))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def dbcbs_check(inst, path: str) -> list[str]:
    """db-CBS's checker (scripts/checker.py) on a result file: its tolerances, its Euler step at 0.1 s, its
    per-component bounds; the list of what fails (empty: accepted)."""
    with open(path) as fh:
        result = yaml.safe_load(fh)["result"]
    bad = []
    for i, entry in enumerate(result):
        x, u = np.asarray(entry["states"], float), np.asarray(entry["actions"], float)
        if x.shape[0] != u.shape[0] + 1 or x.shape[1] != 4 or u.shape[1] != 2:
            bad.append(f"robot {i}: shapes {x.shape} {u.shape}")
            continue
        close = lambda a, b: np.allclose(a, b, rtol=0.01, atol=1e-2)  # noqa: E731
        if not close(x[0], inst.starts[i]) or not close(x[-1], inst.goals[i]):
            bad.append(f"robot {i}: start or end state")
        step = np.concatenate([x[:-1, :2] + x[:-1, 2:] * DBCBS_DT, x[:-1, 2:] + u * DBCBS_DT], axis=1)
        if not close(x[1:], step):
            bad.append(f"robot {i}: dynamics")
        if np.any(np.abs(x[:, 2:]) > inst.max_velocity[i] + 1e-2) or np.any(np.abs(u) > inst.max_acceleration[i] + 1e-2):
            bad.append(f"robot {i}: bounds")
    return bad


def test_every_solved_map_is_exported_on_db_cbs_step_and_both_validators_and_db_cbs_accept_it(run):
    out, rows, _ = run
    solved = [name for name, r in rows.items() if r["success"] == "1"]
    assert "swap2_double_integrator" in solved
    for name in solved:
        assert rows[name]["export"] == f"dbcbs/{name}.yaml", rows[name]
        inst = load_instance(os.path.join(EXAMPLES, name + ".yaml"))
        sol = load_solution(out / rows[name]["export"])  # read back as an ordinary solution file
        report = validate(inst, sol)  # both validators, every edge exactly
        assert report.valid, report.errors
        assert sol.goal_mode == "per_robot" and all(np.allclose(r.durations, DBCBS_DT) for r in sol.robots)
        assert dbcbs_check(inst, str(out / rows[name]["export"])) == []
        planned = load_solution(out / rows[name]["solution"])
        k = len(planned.robots[0].durations)
        np.testing.assert_allclose(sol.robots[0].states[:k + 1], planned.robots[0].states)  # the plan, then the settle
