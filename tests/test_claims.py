"""``experiments.claims``: hand-computed reductions, interval verdicts, and the README's generated sections."""

import math
import os

import pytest

from experiments import claims
from ldh_jax.instances.results import write_results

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
    # A generated file names its run folder relative to the repository, never by the machine's absolute path.
    assert "from docs/results/tiny." in claims.claims_markdown([str(run)], root=str(tmp_path))
    readme = tmp_path / "README.md"
    page = tmp_path / "docs" / "page.md"  # sources stay relative to the root; links, to the file
    stale = ("# x\n<!-- results:begin docs/results/tiny -->\nold\n<!-- results:end -->\n"
             "<!-- claims:begin docs/results/tiny -->\nold\n<!-- claims:end -->\n")
    readme.write_text(stale)
    page.write_text("<!-- paper:begin docs/results/tiny -->\nold\n<!-- paper:end -->\n")
    files = ["--readme", str(readme), str(page), "--root", str(tmp_path)]
    assert claims.main([*files, "--check"]) == 1
    assert claims.main(files) == 0
    new = readme.read_text()
    assert "old" not in new and "| n4_d10 | joint | BOTH | 4/6 |" in new and "67.7% lower" in new
    assert "Every comparison of this run" in new
    paper = page.read_text()
    assert "67.7% lower" in paper and "Every comparison" not in paper  # the claims alone
    assert claims.main([*files, "--check"]) == 0
    assert claims.main(["--check"]) == 2  # nothing to check: a one-line error


def test_figure_links_are_relative_to_the_file_they_live_in(tmp_path):
    run = tmp_path / "docs" / "results" / "tiny"
    write_results(run / "results.csv", [_row(m, "BOTH", True, 10, 1.0, 1.0) for m in range(2)])
    (run / "fig3.png").write_bytes(b"png")
    text = "<!-- results:begin docs/results/tiny -->\n<!-- results:end -->\n"
    assert "](docs/results/tiny/fig3.png)" in claims.render_readme(text, str(tmp_path))
    assert "](tiny/fig3.png)" in claims.render_readme(text, str(tmp_path), link_from=str(tmp_path / "docs" / "results"))


def test_claims_and_sweep_do_not_import_each_other():
    import ast

    def imported(module: str) -> set[str]:
        with open(os.path.join(ROOT, "experiments", f"{module}.py")) as fh:
            tree = ast.parse(fh.read())
        return {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module} | {
            a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}

    assert "experiments.claims" not in imported("sweep")
    assert "experiments.sweep" in imported("claims")  # one way only: claims renders the sweep's sections


def test_every_generated_section_of_the_docs_agrees_with_the_committed_files():
    files = claims.doc_files(ROOT)
    rel = {os.path.relpath(f, ROOT).replace(os.sep, "/") for f in files}
    assert {"README.md", "docs/planner.md", "docs/benchmarks.md", "docs/heads.md", "docs/results/README.md",
            "ldh_jax/pretrained/CARD.md"} <= rel
    marked = []
    for path in files:
        with open(path, encoding="utf-8") as fh:
            marked += claims.SECTION.findall(fh.read())
    assert {m[1] for m in marked} == set(claims.KINDS), "the docs lost a kind of generated section"
    for _, kind, source, _, _ in marked:  # a JSON kind names its file, ratios a folder of JSONs, heads nothing
        if kind == "heads":
            assert not source
        elif kind == "ratios":
            assert any(f.endswith(".json") for f in os.listdir(os.path.join(ROOT, source))), source
        elif kind in ("bench", "plain", "expert", "table", *claims.JSON_SECTIONS):  # a file
            assert os.path.isfile(os.path.join(ROOT, source)), source
        elif kind == "policy":  # run folders joined by +
            assert all(os.path.isfile(os.path.join(ROOT, f, "results.csv")) for f in source.split("+")), source
        else:
            assert os.path.isfile(os.path.join(ROOT, source, "sweep.csv" if kind == "sweep" else "results.csv")), source
    stale = claims.regenerate(files, claims.run_claims(ROOT), ROOT, check=True)
    assert not stale, f"{stale}: run python -m experiments.claims --docs"
