"""experiments.bench_ahead: the certified share of the search ahead's lists."""

import json

from experiments import bench_ahead


def test_the_pass_certifies_nearly_every_non_goal_target_and_the_file_says_so(tmp_path):
    # Uniform valid states (no tree to grow): for the 1-NN and the K-NN pre-filter, almost
    # every list must certify, or the pass saves nothing and each step scans the tree.
    out = tmp_path / "rate.json"
    bench_ahead.main(["--robots", "4", "--live", "5000", "--passes", "2", "--steps", "32", "--trees", "synthetic",
                      "--out", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert [(r["variant"], r["k"]) for r in rows] == [("NONE", 1), ("DISTANCE", rows[1]["k"])] and rows[1]["k"] > 1
    for r in rows:
        assert r["targets"] == 64 and r["trees"] == "synthetic"
        assert r["certified_non_goal"] >= 0.9, r
