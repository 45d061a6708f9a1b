"""Tiny end-to-end runs of the evaluation and the beta sweep (analytic heuristics)."""

import dataclasses
import os

import numpy as np
import pytest

from ldh_jax.generate import EVAL_SEED
from ldh_jax.planner import analytic_heuristics
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.results import read_results
from ldh_jax.instances.solution import load_solution
from ldh_jax.exact.validator import validate

from experiments import evaluate, sweep


@pytest.fixture(scope="module")
def heads():
    return analytic_heuristics()


def test_evaluate_is_resumable_and_validates(tmp_path, heads):
    cfg = evaluate.EvalConfig(robots=(2,), densities=(0.1,), maps=2, variants=("NONE", "BOTH"), sequential=("NONE",),
                              side_robots=(2,), time_limit=30, max_iterations=300, capacity=2048, seed=0)
    logs = []
    rows = evaluate.evaluate(cfg, str(tmp_path), progress=False, log=logs.append, heads=heads)
    assert len(rows) == 6 and {r["variant"] for r in rows} == {"NONE", "BOTH"}
    assert sorted({(r["planner"], r["variant"]) for r in rows}) == [("joint", "BOTH"), ("joint", "NONE"),
                                                                    ("sequential", "NONE")]
    assert {r["map"] for r in rows if r["planner"] == "sequential"} == {r["map"] for r in rows if r["variant"] == "BOTH"}
    assert all(0 < float(r["map_seconds"]) <= float(r["wall_time"]) for r in rows)
    for name in ("results.csv", "summary.md", "fig3.png"):
        assert (tmp_path / name).exists()
    for r in rows:
        assert int(r["iterations"]) <= 300
        if int(r["success"]):
            inst = load_instance(tmp_path / "maps" / r["config"] / f"{r['map']}.yaml")
            assert validate(inst, load_solution(tmp_path / r["solution"])).valid
    # A rerun skips every finished cell and gives the same table.
    logs.clear()
    again = evaluate.evaluate(cfg, str(tmp_path), progress=False, log=logs.append, heads=heads)
    assert logs[0] == f"resuming: 6 rows of finished cells and 0 of unfinished ones kept from an earlier run in {tmp_path}"
    assert all(line.startswith("[skip]") for line in logs[1:])
    assert [r["nodes"] for r in again] == [r["nodes"] for r in rows]
    # ... but refuses to mix cells made under another time limit.
    with pytest.raises(evaluate.InputError, match="time_limit"):
        evaluate.evaluate(evaluate.EvalConfig(**{**cfg.__dict__, "time_limit": 10}), str(tmp_path),
                          progress=False, log=logs.append, heads=heads)


def test_free_placement_configs_run_beside_the_cell_maps(tmp_path, heads):
    cfg = evaluate.EvalConfig(robots=(2,), densities=(0.1,), placements=("cells", "free"), maps=2, variants=("NONE",),
                              time_limit=0, max_iterations=300, capacity=2048, seed=0)
    rows = evaluate.evaluate(cfg, str(tmp_path), progress=False, log=lambda _: None, heads=heads)
    assert sorted({r["config"] for r in rows}) == ["n2_d10", "n2_d10_free"]
    for r in rows:
        inst = load_instance(tmp_path / "maps" / r["config"] / f"{r['map']}.yaml")
        assert inst.meta["placement"] == ("free" if r["config"].endswith("_free") else "cells")
        if int(r["success"]):
            assert validate(inst, load_solution(tmp_path / r["solution"])).valid
    free = [r["map"] for r in rows if r["config"] == "n2_d10_free"]
    assert free == ["n2_d10_s0_free_0000", "n2_d10_s0_free_0001"]


def test_an_interrupted_cell_keeps_its_finished_maps_and_a_rerun_plans_only_the_others(tmp_path, heads, monkeypatch,
                                                                                       capsys):
    import ldh_jax.plan

    cfg = evaluate.EvalConfig(robots=(2,), densities=(0.1,), maps=2, variants=("BOTH",), time_limit=0,
                              max_iterations=300, capacity=2048, seed=0)
    whole = evaluate.evaluate(cfg, str(tmp_path / "whole"), progress=False, log=lambda _: None, heads=heads)
    real, calls = ldh_jax.plan.result_rows, []

    def interrupted_after_one(*args, **kwargs):  # Ctrl-C as the second map finishes
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ldh_jax.plan, "result_rows", interrupted_after_one)
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        evaluate.evaluate(cfg, str(out), progress=False, log=lambda _: None, heads=heads)
    partial = evaluate.partial_path(evaluate.cell_path(str(out), "joint", "n2_d10", "BOTH"))
    kept = [r["map"] for r in evaluate.read_results(partial)]
    assert len(kept) == 1 and not os.path.exists(partial[:-len(".partial.csv")] + ".csv")
    assert not (out / "results.csv").exists()  # an unfinished cell is not a result yet
    monkeypatch.setattr(ldh_jax.plan, "result_rows", real)
    capsys.readouterr()
    logs = []
    rows = evaluate.evaluate(cfg, str(out), progress=False, log=logs.append, heads=heads)
    assert logs[0] == f"resuming: 0 rows of finished cells and 1 of unfinished ones kept from an earlier run in {out}"
    assert "[resume] joint n2_d10 BOTH: 1 of 2 maps kept from an earlier run" in capsys.readouterr().err
    assert not os.path.exists(partial)
    same = ("map", "success", "iterations", "nodes", "cost")
    assert [[r[k] for k in same] for r in rows] == [[r[k] for k in same] for r in whole]


def test_an_iteration_budget_runs_no_ompl_peers_by_default_and_refuses_them_up_front(tmp_path, monkeypatch):
    monkeypatch.setattr(evaluate, "ompl_installed", lambda: True)
    timed, _ = evaluate.parse_args(["--robots", "2"])
    assert timed.baselines == tuple(evaluate.BASELINES)
    counted, _ = evaluate.parse_args(["--robots", "2", "--time-limit", "0", "--max-iterations", "100"])
    assert counted.baselines == ()
    cfg = dataclasses.replace(counted, baselines=("ompl-rrt",))
    with pytest.raises(evaluate.InputError, match="--time-limit"):
        evaluate.evaluate(cfg, str(tmp_path), progress=False)
    assert not (tmp_path / "cells").exists()  # refused before any cell ran


def test_evaluate_rejects_unknown_names(tmp_path):
    with pytest.raises(evaluate.InputError, match="--variants"):
        evaluate.evaluate(evaluate.EvalConfig(variants=("FAST",)), str(tmp_path), progress=False)
    assert evaluate.main(["--planner", "joint", "--baselines", "ompl-foo", "--out", str(tmp_path)]) == 2


def test_sweep_grid(tmp_path, heads):
    cfg = evaluate.EvalConfig(robots=(2,), densities=(0.1,), maps=2, time_limit=30, max_iterations=200,
                              capacity=1024)
    rows = sweep.sweep([0.0, 1.0], [0.0, 1.0], cfg, str(tmp_path), progress=False, log=lambda s: None, heads=heads)
    assert len(rows) == 8
    g = sweep.grid(rows, [0.0, 1.0], [0.0, 1.0])
    assert g["success_rate"].shape == (2, 2) and np.all(np.isfinite(g["nodes"]))
    assert (tmp_path / "heatmaps.png").stat().st_size > 1000
    # The README section of a committed sweep: every grid point's tally, the budget, and the heatmap link.
    text = sweep.markdown_grid(str(tmp_path), link_from=str(tmp_path.parent))
    solved = {(float(r["beta_s"]), float(r["beta_d"])): sum(int(q["success"]) for q in rows
                                                            if (q["beta_s"], q["beta_d"]) == (r["beta_s"], r["beta_d"]))
              for r in rows}
    for (bs, bd), k in solved.items():
        assert f"{k}/2: " in text
    assert "200 expansions per map" in text and f"({tmp_path.name}/heatmaps.png)" in text
    from experiments import claims

    readme = f"<!-- sweep:begin {tmp_path.name} -->\nstale\n<!-- sweep:end -->\n"
    assert claims.render_readme(readme, str(tmp_path.parent)) == (
        f"<!-- sweep:begin {tmp_path.name} -->\n{text}<!-- sweep:end -->\n")


def test_fig2_panels_and_gifs(tmp_path, heads):
    from experiments.figures import make_figures
    from ldh_jax.instances.problem import load_instance
    from test_problem import EXAMPLES

    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    table = make_figures(inst, str(tmp_path), variants=("NONE", "BOTH"), seed=3, time_limit=60,
                         max_iterations=4000, heads=heads, capacity=4096)
    assert [r["variant"] for r in table] == ["NONE", "BOTH"]
    assert (tmp_path / "fig2.png").stat().st_size > 1000
    for r in table:
        assert (tmp_path / f"{r['variant']}.gif").exists() == bool(r["success"])


def test_two_host_evaluation_merges_to_the_single_process_result(tmp_path):
    from test_sharding import run_processes

    args = ["--robots", "2", "--maps", "3", "--variants", "NONE", "--max-iterations", "150", "--capacity", "256",
            "--time-limit", "120", "--baselines", "--no-progress"]
    codes, logs = run_processes("experiments.evaluate", args, tmp_path / "multi")
    assert codes == [0, 0], logs
    cells = sorted(p.name for p in (tmp_path / "multi" / "cells").iterdir())
    assert cells == ["joint_n2_d10_NONE.0of2.csv", "joint_n2_d10_NONE.1of2.csv"]
    # One process, same command: merges the parts instead of planning again.
    logs = []
    merged = evaluate.evaluate(evaluate.parse_args([*args])[0], str(tmp_path / "multi"), progress=False,
                               log=logs.append)
    assert any(line.startswith("[merge]") for line in logs)
    single = evaluate.evaluate(evaluate.parse_args([*args])[0], str(tmp_path / "single"), progress=False,
                               log=lambda s: None)
    keys = ("map", "success", "iterations", "nodes", "cost")
    assert [[r[k] for k in keys] for r in merged] == [[r[k] for k in keys] for r in single]


def test_protocols_set_the_papers_design_and_explicit_flags_override_them():
    cfg, _ = evaluate.parse_args(["--protocol", "paper"])
    assert (cfg.robots, cfg.densities, cfg.maps, cfg.time_limit) == ((4, 8, 16), (0.1, 0.2), 100, 600.0)
    cpu, _ = evaluate.parse_args(["--protocol", "cpu", "--maps", "30", "--baselines"])
    assert (cpu.robots, cpu.maps, cpu.time_limit, cpu.baselines) == ((4, 8, 16, 32), 30, 8.0, ())
    assert cpu.seed == cfg.seed == EVAL_SEED  # evaluations default to maps no training set drew
    assert evaluate.PROTOCOLS["cpu"]["maps"] >= 25
    cfg = evaluate.EvalConfig(**{**cfg.__dict__, "baselines": ("ompl-rrt", "ompl-sst")})
    four = evaluate.cells_of(cfg, evaluate.MapSet(4, 0.1))
    # The trivial control rides along, and so do the project's BOTH+ and the policy alone (closed-loop cells),
    # each beside the PD controller in the heads' slot (-analytic).
    joint = ([("joint", v) for v in evaluate.VARIANTS + ("BOTH-analytic",)] + [("rollout", "POLICY-safe")]
             + [("joint", "BOTH+-safe-guided-perturb"), ("joint", "BOTH+-analytic-safe-guided-perturb")]
             + [("rollout", "POLICY-safe-guided"), ("rollout", "POLICY-analytic-safe-guided")])
    assert sorted(four) == sorted(joint + [("sequential", "NONE"), ("sequential", "BOTH"), ("ompl", "ompl-rrt"),
                                           ("ompl", "ompl-sst")])
    assert sorted(evaluate.cells_of(cfg, evaluate.MapSet(16, 0.1))) == sorted(joint)
    plain, _ = evaluate.parse_args(["--robots", "2", "--baselines"])  # no protocol: the main job's defaults
    assert (plain.robots, plain.densities, plain.maps, plain.time_limit, plain.sequential) == ((2,), (0.1,), 3, 3.0, ())
    assert evaluate.cells_of(plain, evaluate.MapSet(2, 0.1)) == [
        ("joint", "NONE"), ("joint", "BOTH"), ("joint", "BOTH-analytic"), ("joint", "BOTH+-safe-guided-perturb"),
        ("joint", "BOTH+-analytic-safe-guided-perturb"), ("rollout", "POLICY-safe-guided"),
        ("rollout", "POLICY-analytic-safe-guided")]
    # The CPU protocol's crowds (64 robots on 8 m maps, 128 on 16 m maps) and random-box maps with db-CBS's robot
    # run the project's cells beside their controls.
    names = {spec.name: spec for spec in cpu.map_sets()}
    for name in ("n64_d10", "n64_d20", "n64_d10_free", "n64_d20_free", "n128_d10_w16", "n128_d20_w16"):
        cells = evaluate.cells_of(cpu, names[name])
        assert ("joint", "BOTH+-safe-guided-perturb") in cells and ("joint", "BOTH+-analytic-safe-guided-perturb") in cells
    assert names["n64_d10"].maps in (None, 25) and names["n128_d10_w16"].maps >= 10
    assert names["n8_b10_free"].robot_type == "double_integrator_0" and names["n16_b10_w10_free"].size == 10.0


def test_evaluate_refuses_a_folder_made_under_the_batch_clock(tmp_path):
    import json

    cfg = evaluate.EvalConfig(robots=(2,), maps=2)
    old = {k: getattr(cfg, k) for k in ("maps", "time_limit", "max_iterations", "seed", "capacity", "steer", "distance")}
    (tmp_path / "settings.json").write_text(json.dumps(old))
    with pytest.raises(evaluate.InputError, match="time_budget"):
        evaluate.check_settings(cfg, str(tmp_path))


def test_variant_modifiers_bind_other_heads(tmp_path):
    """BOTH-analytic plans with the analytic heads, STEER-safe with H_s behind the safety layer;
    both give the same budgets and validated rows, under their own variant names."""
    cfg = evaluate.EvalConfig(robots=(2,), densities=(0.1,), maps=1, variants=("BOTH-analytic", "STEER-safe"),
                              time_limit=30, max_iterations=200, capacity=2048, seed=0)
    rows = evaluate.evaluate(cfg, str(tmp_path), progress=False, log=lambda *_: None)
    assert sorted(r["variant"] for r in rows) == ["BOTH-analytic", "STEER-safe"]
    assert all(int(r["iterations"]) <= 200 for r in rows)
    with pytest.raises(evaluate.InputError, match="BOTH-fast"):
        evaluate.evaluate(evaluate.EvalConfig(variants=("BOTH-fast",)), str(tmp_path / "x"), progress=False)


def test_closed_loop_table_is_resumable_and_keeps_the_controls(tmp_path, capsys):
    from experiments import closed_loop

    argv = ["--out", str(tmp_path), "--maps", "2", "--robots", "2", "--density", "0.1", "--policies", "pd", "zero",
            "--no-progress"]
    assert closed_loop.main(argv) == 0
    rows = read_results(tmp_path / "closed_loop.csv")
    assert sorted((r["policy"], r["safety"]) for r in rows) == [("pd", "off"), ("pd", "on"), ("zero", "off"),
                                                                ("zero", "on")]
    assert all(r["success"] == "0" for r in rows if r["policy"] == "zero")  # coasting never arrives
    assert all(float(r["ci_low"]) <= float(r["success_rate"]) <= float(r["ci_high"]) for r in rows)
    before = (tmp_path / "closed_loop.csv").read_text()
    assert closed_loop.main(argv) == 0 and (tmp_path / "closed_loop.csv").read_text() == before  # all cells skipped
    assert closed_loop.main(argv[:3] + ["3"] + argv[4:]) == 2  # other settings on the same folder
    assert "settings.json" in capsys.readouterr().err
    # Free placement adds its own cells to the same folder, and the table a placement column.
    assert closed_loop.main(argv + ["--placement", "cells", "free", "--safety", "on"]) == 0
    rows = read_results(tmp_path / "closed_loop.csv")
    assert sorted((r["placement"], r["policy"], r["safety"]) for r in rows if r["placement"] == "free") == [
        ("free", "pd", "on"), ("free", "zero", "on")]
    assert len(rows) == 6 and "| placement |" in (tmp_path / "closed_loop.md").read_text()


def test_compare_heads_rolls_each_head_out_on_the_same_maps(tmp_path, capsys):
    from experiments import compare_heads
    from ldh_jax.learned.checkpoints import pretrained_dir

    argv = ["--out", str(tmp_path), "--maps", "2", "--robots", "2", "--density", "0.1", "--no-progress",
            "--steer", "shipped=shipped", f"copy={pretrained_dir('steer')}"]
    assert compare_heads.main(argv) == 0
    rows = read_results(tmp_path / "compare.csv")
    assert sorted((r["head"], r["placement"]) for r in rows) == [("copy", "cells"), ("copy", "free"),
                                                                  ("shipped", "cells"), ("shipped", "free")]
    by = {(r["head"], r["placement"]): r["success"] for r in rows}
    assert by[("copy", "cells")] == by[("shipped", "cells")] and by[("copy", "free")] == by[("shipped", "free")]
    md = (tmp_path / "compare.md").read_text().splitlines()
    assert md[0].endswith("| shipped | copy |") and len(md) == 4
    for bad in (["--steer", "noequals"], ["--steer", "a=x", "a=y"], ["--steer", "a/b=x"]):
        assert compare_heads.main(argv[:9] + bad) == 2
        assert capsys.readouterr().err.startswith("error: --steer")
