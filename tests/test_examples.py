"""``python -m ldh_jax.plan examples/ --variant BOTH+ --out DIR``: a folder of mixed files, as users keep them,
plans every instance in it (db-CBS's, and a mixed team) and skips the solution file with one line."""

from __future__ import annotations

import glob
import os

from ldh_jax import plan
from ldh_jax.instances.results import read_results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_a_folder_of_mixed_files_plans_its_instances(tmp_path, capsys):
    examples = os.path.join(ROOT, "examples")
    out = tmp_path / "out"
    assert plan.main([examples, "--variant", "BOTH+", "--max-iterations", "400", "--time-limit", "0",
                      "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "skipping" in err and "swap2_solution.yaml: a solution file, not an instance" in err
    rows = {r["map"]: r for r in read_results(str(out / "results.csv"))}
    instances = sorted(os.path.basename(p)[:-5] for p in glob.glob(os.path.join(examples, "*.yaml"))
                       if "solution" not in p)
    assert sorted(rows) == instances and len(instances) >= 3
    for name, row in rows.items():  # each robot type's own sizes: db-CBS's robots are outside the heads' range
        assert row["first_rollout"] in ("solved", "collision", "timeout"), row
    assert "outside the trained range" in err
    assert rows["swap2_double_integrator"]["success"] == "1"
