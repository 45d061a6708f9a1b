"""The attribution tables (experiments.report): what gave each cell's solutions, learned beside PD, by hand."""

from __future__ import annotations

from experiments.report import attribution, attribution_table, plus_table

PLUS, PD = "BOTH+-safe-guided-perturb", "BOTH+-analytic-safe-guided-perturb"


def _row(variant, planner, ok, it, first, cost, seconds, config="n64_d10"):
    return {"map": f"m{it}{first}", "n_robots": 64, "variant": variant, "planner": planner, "config": config,
            "success": int(ok), "solution_iteration": it if ok else "", "first_rollout": first, "cost": cost if ok else "",
            "map_seconds": seconds}


ROWS = [
    _row(PLUS, "joint", True, 1, "solved", 10.0, 1.0),  # the first rollout
    _row(PLUS, "joint", True, 7, "timeout", 20.0, 3.0),  # rescued by the search
    _row(PLUS, "joint", False, 0, "collision", 0.0, 8.0),  # failed first, not rescued
    _row(PD, "joint", False, 0, "collision", 0.0, 8.0),
    _row("POLICY-safe-guided", "rollout", True, 1, "solved", 4.0, 0.5),
    _row("POLICY-safe-guided", "rollout", False, 0, "timeout", 0.0, 0.5),
    _row("BOTH", "joint", True, 90, "", 3.0, 2.0),  # a paper variant: no first rollout
]


def test_attribution_counts_first_rollouts_and_rescues_by_hand():
    s = attribution(ROWS)
    plus = s[("n64_d10", "joint", PLUS)]
    assert (plus["solved"], plus["first"], plus["failed_first"], plus["rescued"]) == (2, 1, 2, 1)
    assert plus["effort"] == 15.0 and plus["time"] == 4.0 and plus["longest"] == 8.0
    assert s[("n64_d10", "joint", "BOTH")]["first"] is None  # no rollout from the start
    table = attribution_table(ROWS)
    assert "| n64_d10 | BOTH+-safe-guided-perturb (joint) | learned | 2/3 | 1 | 1/2 | 15 | 4 |" in table
    assert "| n64_d10 | BOTH+-safe-guided-perturb (joint) | analytic | 0/1 | 0 | 0/1 | – | 8 |" in table
    assert "BOTH (joint)" not in table  # only cells with a first rollout, by default


def test_plus_table_sets_the_learned_heads_beside_pd_in_one_row():
    table = plus_table(ROWS)
    assert "| n64_d10 | 2/3 (15) | 0/1 | 1/2 (4) | – | 1 | 1/2 | 4 / 8 |" in table


def test_tables_name_each_rows_machine_when_cells_ran_on_several():
    a, b = "x86_64, 2 cores, CPU one, AVX2", "x86_64, 2 cores, CPU two, AVX-512"
    rows = [{**r, "machine": a} for r in ROWS] + [{**_row(PLUS, "joint", True, 1, "solved", 5.0, 1.0, "n128_d10_w16"),
                                                   "machine": b}]
    table = plus_table(rows)
    assert table.splitlines()[0].endswith("| machine |")
    assert "| n64_d10 | 2/3 (15) | 0/1 | 1/2 (4) | – | 1 | 1/2 | 4 / 8 | A |" in table
    assert "| n128_d10_w16 | 1/1 (5) | – | – | – | 1 | 0/0 | 1 / 1 | B |" in table
    assert f"machine A: {a}; machine B: {b}." in table
    cells = attribution_table(rows)
    assert "| n128_d10_w16 | BOTH+-safe-guided-perturb (joint) | learned | 1/1 | 1 | 0/0 | 5 | 1 | B |" in cells
    # One machine (or none recorded): no column, no legend.
    assert "machine" not in plus_table(ROWS) and "machine" not in plus_table([{**r, "machine": a} for r in ROWS])


def test_machine_label_names_the_cpu_and_its_vector_extension():
    from ldh_jax.core import machine

    label = machine.label()
    assert f"{__import__('os').cpu_count()} cores" in label and machine.cpu_model() in label
    assert machine.vector_isa() in label
    assert set(machine.machine()) >= {"cpu_count", "cpu_model", "vector_isa", "jax", "load_average"}
