"""``experiments.claims``: hand-computed reductions, interval verdicts, and the README's generated sections."""

import math
import os

import pytest

from experiments import claims
from ldh_jax.results import write_results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _row(m, variant, success, nodes, cost, seconds, planner="joint", config="n4_d10"):
    return dict(map=f"m{m}", n_robots=4, config=config, planner=planner, variant=variant, seed=0,
                success=int(success), nodes=nodes, cost=cost if success else "", map_seconds=seconds, wall_time=99)


def _cells(rows):
    return claims._by_cell(rows)


def test_reductions_by_hand_over_all_maps_and_over_maps_both_solved():
    # BOTH: maps 0-5 solved (cost 1, 100 nodes, 1 s); STEER: maps 0-2 solved (cost 4, 400 nodes, 4 s);
    # maps 6-9 unsolved by both (BOTH 100 nodes 1 s, STEER 200 nodes 2 s).
    rows = [_row(m, "BOTH", m < 6, 100, 1.0, 1.0) for m in range(10)]
    rows += [_row(m, "STEER", m < 3, 400 if m < 3 else 200, 4.0, 4.0 if m < 3 else 2.0) for m in range(10)]
    cells, a, b = _cells(rows), ("joint", "BOTH"), ("joint", "STEER")
    nodes = claims.compare(cells, "n4_d10", a, b, "nodes", paired=False)
    assert nodes["maps"] == 10 and nodes["est"] == pytest.approx(100 * (1 - 100 / 260))  # STEER mean (3*400+7*200)/10
    cost = claims.compare(cells, "n4_d10", a, b, "cost", paired=False)
    assert cost["est"] == pytest.approx(75.0)  # each one's solved maps: 1 vs 4
    fail = claims.compare(cells, "n4_d10", a, b, "failure rate", paired=False)
    assert fail["est"] == pytest.approx(100 * (1 - 0.4 / 0.7))
    paired = claims.compare(cells, "n4_d10", a, b, "time", paired=True)
    assert paired["maps"] == 3 and paired["est"] == pytest.approx(75.0) and paired["lo"] == paired["hi"] == 75.0
    assert nodes["lo"] <= nodes["est"] <= nodes["hi"]
    # The verdicts are read off the intervals.
    assert claims.verdict({"maps": 10, "est": 60, "lo": 50, "hi": 70}, 67.7) == "matches"
    assert claims.verdict({"maps": 10, "est": 30, "lo": 20, "hi": 40}, 67.7) == "same direction"
    assert claims.verdict({"maps": 10, "est": 5, "lo": -10, "hi": 70}, 67.7) == "inconclusive"
    assert claims.verdict({"maps": 10, "est": -30, "lo": -40, "hi": -20}, 67.7) == "opposite"
    assert claims.verdict(paired, 75.0).startswith("too few maps")


def test_bootstrap_is_seeded_and_missing_cells_give_no_data():
    rows = [_row(m, v, m % 3 == 0, 10 + m * (v == "NONE"), 1.0, 1.0, planner="sequential")
            for m in range(12) for v in ("BOTH", "NONE")]
    one = claims.claims_table(rows, "1 s per map")
    assert one == claims.claims_table(rows, "1 s per map")
    assert "sequential BOTH vs NONE: nodes" in one and "| 1 s per map |" in one
    gone = claims.compare(_cells(rows), "n4_d10", ("joint", "BOTH"), ("joint", "STEER"), "nodes", paired=False)
    assert gone["maps"] == 0 and math.isnan(gone["est"])
    assert "| BOTH plans for 16 robots | n16_* | solves maps | 600 s per map | 0/0 solved | not run |" in one


def test_cli_writes_claims_beside_the_run_and_regenerates_marked_sections(tmp_path, capsys):
    run = tmp_path / "docs" / "results" / "tiny"
    rows = [_row(m, v, m < 4, 100 * (1 + (v == "STEER")), 1.0, 2.0) for m in range(6) for v in ("BOTH", "STEER")]
    write_results(run / "results.csv", rows)
    (run / "settings.json").write_text('{"time_limit": 5, "time_budget": "per-map share"}')
    assert claims.main([str(run)]) == 0
    text = (run / "claims.md").read_text()
    assert "5 s per map (its own share)" in text
    assert "| BOTH vs STEER: nodes | n4_d10 | 67.7% lower | 600 s per map | 50%" in text
    readme = tmp_path / "README.md"
    stale = ("# x\n<!-- results:begin docs/results/tiny -->\nold\n<!-- results:end -->\n"
             "<!-- claims:begin docs/results/tiny -->\nold\n<!-- claims:end -->\n")
    readme.write_text(stale)
    assert claims.main(["--readme", str(readme), "--check"]) == 1
    assert claims.main(["--readme", str(readme)]) == 0
    new = readme.read_text()
    assert "old" not in new and "| n4_d10 | joint | BOTH | 4/6 |" in new and "67.7% lower" in new
    assert claims.main(["--readme", str(readme), "--check"]) == 0


def test_the_readmes_generated_sections_agree_with_the_committed_results():
    with open(os.path.join(ROOT, "README.md")) as fh:
        text = fh.read()
    marked = claims.SECTION.findall(text)
    kinds = {"results", "claims", "sweep", "bench", "plain", "ratios", "extend", "compile", "mainjob", "policy"}
    assert {m[1] for m in marked} == kinds, "README lost its generated sections"
    for _, kind, directory, _, _ in marked:  # a bench or plain marker names its JSON file, ratios a folder of them
        if kind == "ratios":
            assert any(f.endswith(".json") for f in os.listdir(os.path.join(ROOT, directory))), directory
            continue
        path = os.path.join(ROOT, directory) if kind in ("bench", "plain", "extend", "compile", "mainjob") else os.path.join(
            ROOT, directory, "sweep.csv" if kind == "sweep" else "results.csv")
        assert os.path.isfile(path), directory
    assert claims.render_readme(text, ROOT) == text, "run python -m experiments.claims --readme README.md"
