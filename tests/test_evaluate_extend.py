"""The evaluation's project variants: names, the closed-loop POLICY cells beside the planner, the table."""

from __future__ import annotations

import pytest

from ldh_jax.learned.checkpoints import load_default_heads
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate

from experiments import cells, evaluate
from experiments.report import policy_table


def test_variant_names_parse_and_bad_ones_are_refused():
    assert cells.parse_variant("BOTH") == ("BOTH", (), {})
    assert cells.parse_variant("BOTH+-safe-L10-G100") == ("BOTH+", ("safe",),
                                                             {"extend_steps": 10, "extend_goal_steps": 100})
    assert cells.parse_variant("STEER-truncate") == ("STEER", ("truncate",), {})
    assert cells.parse_variant("POLICY-safe") == ("POLICY", ("safe",), {})
    assert cells.parse_variant("POLICY-safe-guided") == ("POLICY", ("safe", "guided"), {})
    guided = cells.variant_binding("BOTH+-safe-guided", 1024, load_default_heads)
    assert guided.config.guidance is not None and guided.config.extend_goal_steps == 800
    assert cells.variant_binding("BOTH+-safe", 1024, load_default_heads).config.guidance is None
    assert cells.parse_variant("POLICY-analytic-safe-guided") == ("POLICY", ("analytic", "safe", "guided"), {})
    pd = cells.variant_binding("BOTH+-analytic-safe-guided-perturb", 1024, load_default_heads)
    from ldh_jax.learned.safety import behind_layer

    assert behind_layer(pd.steer_fn) and pd.config.perturb  # -analytic keeps -safe: PD behind the same layer
    for bad in ("BOTH++", "BOTH-L10", "POLICY-perturb", "BOTH+-fast", "NONE-x", "BOTH-guided", "POLICY-truncate",
                "BOTH-perturb"):
        with pytest.raises(evaluate.InputError, match="unknown variant"):
            cells.parse_variant(bad)
    b = cells.variant_binding("BOTH+-L10", 1024, load_default_heads)
    assert (b.config.extend_steps, b.config.extend_goal_steps, b.config.beta_s) == (10, 800, 0.5)
    paper = cells.variant_binding("BOTH", 1024, load_default_heads)
    assert (paper.config.extend_steps, paper.config.extend_goal_steps, paper.config.truncate) == (0, 0, False)


def test_policy_cells_run_beside_the_planner_on_the_same_maps(tmp_path):
    # The planner's shapes of tests/test_extend.py's batch-of-one run (4 robots, 20%, capacity 8192, B = 1, H_s behind
    # the layer, the step-by-step scan): its compiled kernels serve this test too (the suite shares one cache).
    cfg = evaluate.EvalConfig(robots=(4,), densities=(0.2,), maps=2, variants=("POLICY-safe", "BOTH+-safe"),
                              time_limit=0, max_iterations=300, capacity=8192, batch=1, nn="brute")
    rows = evaluate.evaluate(cfg, str(tmp_path), progress=False, log=lambda *_: None)
    assert sorted({(r["planner"], r["variant"]) for r in rows}) == [("joint", "BOTH+-safe"), ("rollout", "POLICY-safe")]
    maps = {v: [r["map"] for r in rows if r["variant"] == v] for v in ("POLICY-safe", "BOTH+-safe")}
    assert maps["POLICY-safe"] == maps["BOTH+-safe"]
    assert any(int(r["success"]) for r in rows if r["planner"] == "rollout")
    for r in rows:
        if int(r["success"]):
            inst = load_instance(tmp_path / "maps" / r["config"] / f"{r['map']}.yaml")
            assert validate(inst, load_solution(tmp_path / r["solution"])).valid
    table = policy_table(rows)
    assert table.splitlines()[0] == "| config | POLICY-safe (rollout) | BOTH+-safe (joint) |"
    assert table.splitlines()[2].startswith("| n4_d20 | ")


def test_extension_benchmark_table_is_rendered_from_its_rows():
    from experiments.bench.extend import extend_markdown

    row = dict(N=16, variant="BOTH+-safe", maps=4, solved=3, iterations=100, nodes=2000, map_seconds=2.0,
               ms_per_iteration=20.0, nodes_per_iteration=20.0, solved_per_map_second=1.5, seconds_per_map=4.0)
    text = extend_markdown({"machine": "cpu:test", "extend": [row]})
    assert text.splitlines()[-1] == "| 16 | BOTH+-safe | 20.000 | 20.00 | 1.000 | 3/4 | 2.0 | 1.500 |"
    assert "4 s of each map's own share; cpu:test" in text
