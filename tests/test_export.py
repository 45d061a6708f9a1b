"""Solutions on db-CBS's fixed step (ldh_jax.exact.export, ``plan --export dbcbs``): read back, validated,
and held to what db-CBS's checker asks of a result file."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from ldh_jax import plan
from ldh_jax.exact.export import DBCBS_DT, ExportError, fixed_step
from ldh_jax.exact.validator import validate
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.results import read_results
from ldh_jax.instances.solution import Solution, load_solution

SWAP = "examples/swap2_double_integrator.yaml"


def dbcbs_check(inst, path: str) -> list[str]:
    """db-CBS's checker (scripts/checker.py) on a result file: its tolerances, its Euler step at 0.1 s,
    its per-component bounds; the list of what fails (empty: accepted)."""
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


def test_plan_exports_db_cbs_files_that_both_validators_and_db_cbs_checks_accept(tmp_path):
    out = tmp_path / "out"
    assert plan.main([SWAP, "--export", "dbcbs", "--max-iterations", "200", "--time-limit", "0", "--out", str(out),
                      "--no-progress"]) == 0
    (row,) = read_results(str(out / "results.csv"))
    assert row["success"] == "1" and row["export"] == "dbcbs/swap2_double_integrator.yaml"
    inst = load_instance(SWAP)
    sol = load_solution(out / row["export"])  # read back as an ordinary solution file
    report = validate(inst, sol)  # both validators, every edge exactly
    assert report.valid, report.errors
    assert sol.goal_mode == "per_robot" and all(np.allclose(r.durations, DBCBS_DT) for r in sol.robots)
    assert dbcbs_check(inst, str(out / row["export"])) == []
    planned = load_solution(out / row["solution"])
    k = len(planned.robots[0].durations)
    np.testing.assert_allclose(sol.robots[0].states[:k + 1], planned.robots[0].states)  # the plan, then the settle


def test_a_plan_off_the_fixed_step_is_refused_with_its_reason():
    inst = load_instance(SWAP)
    x = np.repeat(inst.starts[None], 2, axis=0)
    sol = Solution.from_joint(x, np.zeros((1, 2, 2)), [0.37])
    with pytest.raises(ExportError, match="not all 0.1 s"):
        fixed_step(inst, sol)
