"""The throughput benchmark's synthesized trees hold valid nodes (no timings here)."""

import numpy as np
import pytest

from ldh_jax.generate import generate_maps

from experiments.bench.guided import synthetic_states


def test_synthetic_states_are_valid_joint_states():
    inst = generate_maps(4, 0.1, 1, 0)[0]
    x = synthetic_states(inst, 500, np.random.default_rng(0))
    assert x.shape == (500, 4, 4) and x.dtype == np.float32
    np.testing.assert_array_equal(x[0], inst.starts)
    p, r = x[1:, :, :2].astype(float), float(np.max(inst.radius))
    assert np.all((p >= inst.workspace_min + r) & (p <= inst.workspace_max - r))
    closest = np.clip(p[:, :, None, :], inst.box_lo, inst.box_hi)
    assert np.min(np.linalg.norm(p[:, :, None, :] - closest, axis=-1)) > r
    gaps = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1) + np.eye(4) * 1e9
    assert np.min(gaps) > 2 * r
    assert np.all(np.linalg.norm(x[1:, :, 2:], axis=-1) <= inst.max_velocity)


def test_guided_markdown_and_ratios_from_a_json(tmp_path):
    import json

    from experiments.bench.report import guided_ratios, markdown_guided

    def row(variant, n, live, path, rate, near):
        # The median call's rate is the row's; the mean over all calls is kept beside it.
        return {"variant": variant, "N": n, "live": live, "B": 1, "path": path, "trees": "grown",
                "iterations_per_s": rate, "mean_iterations_per_s": rate / 3, "nearest_ms": near,
                "scan_bound_iterations_per_s": 5000.0}

    # "new" is how files written before the rename name the scan; "old" and "index" rows measured
    # removed code and are left out of both the table and the ratios.
    rows = [row("BOTH", 8, 30000, "old", 400.0, 4.0), row("BOTH", 8, 30000, "new", 380.0, 4.1),
            dict(row("BOTH", 8, 30000, "ahead", 950.0, 1.2), heads_ms=0.05, edge_ms=0.02, insert_ms=0.125),
            row("BOTH", 8, 30000, "index", 2000.0, 0.3), row("NONE", 4, 1000, "scan", 9000.0, 0.1),
            row("NONE", 4, 30000, "scan", 6000.0, 0.2), row("NONE", 4, 30000, "index", 1.0, 0.2)]
    ratios = guided_ratios(rows)
    assert ratios == {"BOTH_N8_30k_B1_ahead_over_scan": 2.5, "NONE_N4_B1_scan_1k_over_30k": 1.5}
    path = tmp_path / "bench.json"
    path.write_text(json.dumps({"machine": "m", "jax": "j", "load_average": 0.4, "guided": rows, "guided_ratios": ratios,
                                "ompl": [{"N": 4, "planner": "OMPL-RRT", "propagations_per_s": 4000.0}]}))
    text = markdown_guided(str(path))
    assert "| 8 | 30,000 | 1 | BOTH | 380 | 950 | 2.50× | 4.100 → 1.200 | 0.050 / 0.020 / 0.125 | 5,000 |" in text
    assert "| 4 | 1,000 | 1 | NONE | 9,000 |  |  | 0.100 |  | 5,000 |" in text  # no ahead row: no ratio
    assert "2,000" not in text and "| 400 |" not in text
    assert "trees: grown for N = 4, 8." in text
    assert "OMPL-RRT N = 4: 4,000 propagations/s" in text and "`BOTH_N8_30k_B1_ahead_over_scan` 2.50" in text
    # No 4-robot ahead row: no sentence for N = 4 (nor for N = 8, which has no OMPL figure).
    assert "against the OMPL peer" not in text


def test_ompl_comparison_names_the_rows_below_the_peer():
    from experiments.bench.report import ompl_comparison

    rows = [{"variant": v, "N": 4, "live": live, "B": b, "path": p, "iterations_per_s": r, "mean_iterations_per_s": r}
            for v, live, b, p, r in [("NONE", 1000, 1, "ahead", 9000.0), ("BOTH", 30000, 1, "ahead", 3000.0),
                                     ("BOTH", 1000, 1, "ahead", 3999.0), ("NONE", 30000, 1, "old", 100.0),
                                     ("NONE", 30000, 4, "ahead", 10.0)]]
    text = ompl_comparison(rows, [{"N": 4, "planner": "OMPL-RRT", "propagations_per_s": 4000.0},
                                  {"N": 8, "planner": "OMPL-RRT", "propagations_per_s": 1.0}])
    assert text == ("The search ahead (`ahead`, B = 1) against the OMPL peer: N = 4: faster than OMPL-RRT in 1 of 3"
                    " rows (not BOTH at 1,000 nodes, 3,999 it/s, BOTH at 30,000 nodes, 3,000 it/s, against 4,000"
                    " propagations/s).")


def test_repeated_runs_ratios_side_by_side(tmp_path):
    import json

    from experiments.bench.report import markdown_ratios

    (tmp_path / "b_run2.json").write_text(json.dumps({"guided_ratios": {"A_over_old": 5.014, "B_1k_over_30k": 1.8}}))
    (tmp_path / "a_run1.json").write_text(json.dumps({"guided_ratios": {"B_1k_over_30k": 2.391}}))
    (tmp_path / "notes.txt").write_text("not a run")
    # A file with its rows: the ratios come from them (median calls), not from what it stored.
    rows = [{"variant": "NONE", "N": 4, "live": live, "B": 1, "path": "ahead", "iterations_per_s": rate,
             "mean_iterations_per_s": rate / 4} for live, rate in ((1000, 9000.0), (30000, 6000.0))]
    (tmp_path / "c_run3.json").write_text(json.dumps({"guided": rows, "guided_ratios": {"NONE_N4_B1_ahead_1k_over_30k": 9.9}}))
    assert markdown_ratios(str(tmp_path)).splitlines() == [
        "| file | `B_1k_over_30k` | `A_over_old` | `NONE_N4_B1_ahead_1k_over_30k` |", "|---|---|---|---|",
        "| a_run1.json | 2.39 |  |  |", "| b_run2.json | 1.80 | 5.01 |  |", "| c_run3.json |  |  | 1.50 |"]


def test_plain_markdown_from_a_json(tmp_path):
    import json

    from experiments.bench.report import markdown_plain

    rows = [{"B": 1, "N": 4, "step_ms": 0.02, "expansions_per_s": 50000.0, "nodes_per_s": 30000.0, "speedup_vs_B1": 1.0},
            {"B": 16, "N": 4, "step_ms": 0.3, "expansions_per_s": 53333.0, "nodes_per_s": 25000.0, "speedup_vs_B1": 1.07}]
    path = tmp_path / "plain.json"
    path.write_text(json.dumps({"machine": "m", "jax": "j", "load_average": 0.5, "quick": False, "capacity": 4096,
                                "throughput": rows, "capacity_step_ms": {"4096": {"step_ms": 0.44}, "65536": {"step_ms": 0.43}},
                                "capacity_ratio": 0.43 / 0.44, "prefix_tiers": [{"prefix": 1024, "step_ms": 0.34}],
                                "memory": {"rss_peak_mb": 3788.8}, "paper_scale_estimate_bytes": 3.8e9}))
    text = markdown_plain(str(path))
    assert "| 16 | 4 | 0.300 | 53,333 | 25,000 | 1.1× |" in text
    assert "0.440 ms at capacity 4k, 0.430 ms at 64k (ratio 0.98" in text and "By prefix tier" in text
    assert "1k 0.34 ms" in text
    assert "estimated at 3.8 GB" in text and "after allocating and running it was 3.7 GB" in text
    # A file of today's code: step times by live nodes.
    data = json.loads(path.read_text())
    del data["prefix_tiers"]
    path.write_text(json.dumps(dict(data, growing=[{"live_nodes": 1012, "step_ms": 0.31},
                                                   {"live_nodes": 16040, "step_ms": 0.52}])))
    assert "By live nodes (capacity 64k): 1,012 0.31 ms, 16,040 0.52 ms." in markdown_plain(str(path))


def test_compile_markdown_sets_the_earlier_code_beside_and_refuses_other_trees():
    from experiments.bench.compile import compile_markdown

    row = dict(N=4, variant="NONE", maps=3, iterations=48000, solved=0, max_nodes=10814, kernels=2, compile_s=13.6,
               wall_s=15.0, ms_per_iteration=0.021)
    old = dict(row, growth=4, kernels=3, compile_s=24.3, ms_per_iteration=0.034)
    result = {"machine": "m", "rows": [row], "before": {"machine": "m", "code": "commit X", "rows": [
        dict(old, growth=2, kernels=5), old]}}
    text = compile_markdown(result)
    assert "Before: commit X" in text and "| 4 | NONE | 3 | 2 | 24.3 | 13.6 | 0.034 | 0.021 | 10814 |" in text
    assert "| 4 | NONE | 2 | 13.6 | 0.021 | 10814 |" in compile_markdown({"machine": "m", "rows": [row]})
    # Rows of another density are other maps: matched by density too (rows that name none are 10%).
    dense = dict(row, density=0.2)
    text = compile_markdown({"machine": "m", "rows": [dense], "before": {"machine": "m", "code": "commit X", "rows": [
        old, dict(old, density=0.2, compile_s=30.0)]}})
    assert "(20% obstacles;" in text and "| 4 | NONE | 3 | 2 | 30.0 | 13.6 |" in text
    result["before"]["rows"][1]["max_nodes"] = 999  # other trees: not a comparison
    with pytest.raises(ValueError, match="same trees"):
        compile_markdown(result)


def test_compile_repeats_keep_the_median_run_and_refuse_other_trees():
    from experiments.bench.compile import compile_markdown, median_row

    base = dict(N=64, variant="BOTH+", maps=1, iterations=86, solved=1, max_nodes=4578, kernels=2, wall_s=40.0)
    runs = [dict(base, ms_per_iteration=ms, compile_s=c) for ms, c in ((57.3, 30.1), (47.9, 28.0), (49.8, 29.5))]
    row = median_row(runs)
    assert row["ms_per_iteration"] == 49.8 and row["compile_s"] == 29.5  # the median run, whole
    assert row["ms_per_iteration_runs"] == [57.3, 47.9, 49.8] and row["compile_s_runs"] == [30.1, 28.0, 29.5]
    assert median_row(runs[:2])["ms_per_iteration"] == 47.9  # an even count: the lower median
    assert "ms_per_iteration_runs" not in median_row(runs[:1])  # one run: the row as it was
    text = compile_markdown({"machine": "m", "rows": [row]})
    assert "| 64 | BOTH+ | 2 | 29.5 | 49.800 (47.900–57.300, 3 runs) | 4578 |" in text
    with pytest.raises(ValueError, match="different trees"):
        median_row([runs[0], dict(runs[1], max_nodes=4000)])
