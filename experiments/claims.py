"""The paper's claims beside ours, computed from results files, with bootstrap intervals.

``python -m experiments.claims RUN_DIR...`` reads ``RUN_DIR/results.csv`` (or CSV files
named directly) and ``RUN_DIR/settings.json`` (the budget, when present) and writes
``RUN_DIR/claims.md`` (the first RUN_DIR): success per cell, the relative nodes, cost,
time and failure rate of BOTH vs STEER, BOTH vs DISTANCE and sequential BOTH vs NONE,
and the paper's claims beside ours.

``python -m experiments.claims --readme README.md`` regenerates the README's sections
between ``<!-- results:begin DIR -->`` / ``<!-- results:end -->`` and
``<!-- claims:begin DIR -->`` / ``<!-- claims:end -->`` from the committed run folder DIR
(relative to the README), those between ``<!-- sweep:begin DIR -->`` / ``<!-- sweep:end -->``
from a committed beta sweep (:func:`experiments.sweep.markdown_grid`), and those between
``<!-- bench:begin FILE -->`` / ``<!-- bench:end -->`` from a committed benchmark JSON
(:func:`experiments.bench_report.markdown_guided`; ``plain:begin`` for the plain-RRT table,
:func:`~experiments.bench_report.markdown_plain`); ``--check`` exits 1 instead of writing when they differ.

Every comparison is computed two ways: over all maps of the two cells (nodes and time of
an unsolved map count with what it spent; cost over each variant's solved maps), and
paired, over the maps that both variants solved. A reduction is ``1 - ours/theirs`` in
percent. Intervals are 95% percentile bootstraps over maps (the same resampled maps for
both variants, as in rliable), seeded, so the text is the same on every run. A verdict is
read off the interval: **matches** (the interval lies above 0 and holds the paper's value),
**same direction** (above 0, without the paper's value), **opposite** (below 0), or
**inconclusive** (it holds 0); fewer than :data:`MIN_MAPS` maps give no verdict.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import sys
from collections import defaultdict
from typing import Callable, Optional, Sequence

import numpy as np

from experiments.report import _num, map_time, markdown_table
from ldh_jax.errors import InputError, cli_main
from ldh_jax.results import read_results

RESAMPLES = 2000
SEED = 0
MIN_MAPS = 5  # fewer maps in a comparison give no verdict
PAPER_CONFIG = "n4_d10"  # where the paper states its 4-robot, 10% numbers
PAPER_BUDGET = "600 s per map"

# (label, variant A, variant B): "A beats B by x%" in the paper.
COMPARISONS = (
    ("BOTH vs STEER", ("joint", "BOTH"), ("joint", "STEER")),
    ("BOTH vs DISTANCE", ("joint", "BOTH"), ("joint", "DISTANCE")),
    ("sequential BOTH vs NONE", ("sequential", "BOTH"), ("sequential", "NONE")),
)
METRICS = ("nodes", "cost", "time", "failure rate")

# The paper's reductions [%], for the comparisons above, in PAPER_CONFIG.
PAPER = {
    ("BOTH vs STEER", "nodes"): 67.7, ("BOTH vs STEER", "cost"): 67.4,
    ("BOTH vs DISTANCE", "nodes"): 81.8, ("BOTH vs DISTANCE", "cost"): 83.2,
    ("sequential BOTH vs NONE", "cost"): 75.0, ("sequential BOTH vs NONE", "time"): 69.0,
    ("sequential BOTH vs NONE", "nodes"): 88.0, ("sequential BOTH vs NONE", "failure rate"): 93.0,
}

SECTION = re.compile(r"(<!-- (results|claims|sweep|bench|plain|ratios|extend|compile|mainjob|policy):begin (\S+) -->\n)"
                     r"(.*?)(<!-- \2:end -->)",
                     re.S)


def load_rows(paths: Sequence[str]) -> list[dict]:
    """Rows of every results file: RUN_DIR/results.csv for a folder, else the file itself."""
    rows = []
    for p in paths:
        f = os.path.join(p, "results.csv") if os.path.isdir(p) else p
        if not os.path.exists(f):
            raise InputError(f, None, "no such results file")
        rows += read_results(f)
    return rows


def budget_of(run_dir: str) -> str:
    """The per-map budget recorded in RUN_DIR/settings.json, in words."""
    path = os.path.join(run_dir, "settings.json")
    if not os.path.exists(path):
        return "not recorded"
    with open(path) as fh:
        s = json.load(fh)
    parts = []
    if s.get("time_limit"):
        share = "share" in str(s.get("time_budget", ""))
        parts.append(f"{s['time_limit']:g} s per map" + (" (its own share)" if share else " (one batch's clock)"))
    if s.get("max_iterations"):
        parts.append(f"{s['max_iterations']} expansions per map")
    return ", ".join(parts) or "none"


def _by_cell(rows) -> dict:
    cells = defaultdict(dict)
    for r in rows:
        cells[(r.get("config", f"n{r['n_robots']}"), r.get("planner", ""), r["variant"])][r["map"]] = r
    return cells


def _solved(r) -> bool:
    return _num(r["success"]) > 0


def _values(rs, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """[M] metric values and [M] solved flags of rows."""
    ok = np.array([_solved(r) for r in rs], bool)
    if metric == "time":
        vals = [map_time(r) for r in rs]
    elif metric == "failure rate":
        vals = [0.0 if o else 1.0 for o in ok]
    else:
        vals = [_num(r[metric]) for r in rs]
    return np.array(vals, float), ok


def _mean(vals: np.ndarray, mask: np.ndarray) -> float:
    v = vals[mask & np.isfinite(vals)]
    return float(v.mean()) if len(v) else math.nan


def _reduction(a, b, idx: np.ndarray, metric: str, paired: bool) -> float:
    """100 (1 - mean_A / mean_B) over the maps ``idx`` (cost: solved ones only)."""
    (va, oka), (vb, okb) = a, b
    va, oka, vb, okb = va[idx], oka[idx], vb[idx], okb[idx]
    every = np.ones(len(idx), bool)
    ma = _mean(va, oka if metric == "cost" and not paired else every)
    mb = _mean(vb, okb if metric == "cost" and not paired else every)
    if not (math.isfinite(ma) and math.isfinite(mb)) or mb == 0:
        return math.nan
    return 100.0 * (1.0 - ma / mb)


def bootstrap(stat: Callable[[np.ndarray], float], n: int, resamples: int = RESAMPLES,
              seed: int = SEED) -> tuple[float, float, float]:
    """(estimate, 2.5th, 97.5th percentile) of ``stat(index)`` over map indices 0..n-1."""
    if n == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    est = stat(np.arange(n))
    draws = np.array([stat(rng.integers(0, n, n)) for _ in range(resamples)])
    draws = draws[np.isfinite(draws)]
    if not len(draws) or not math.isfinite(est):
        return est, math.nan, math.nan
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return est, float(lo), float(hi)


def compare(cells: dict, config: str, a: tuple, b: tuple, metric: str, paired: bool) -> dict:
    """A's reduction against B in ``metric`` on ``config``, over all shared maps or paired."""
    ra, rb = cells.get((config, *a)), cells.get((config, *b))
    if not ra or not rb:
        return {"maps": 0, "est": math.nan, "lo": math.nan, "hi": math.nan, "absent": True}
    names = sorted(set(ra) & set(rb))
    if paired:
        names = [m for m in names if _solved(ra[m]) and _solved(rb[m])]
    va, vb = _values([ra[m] for m in names], metric), _values([rb[m] for m in names], metric)
    if paired and metric == "failure rate":
        return {"maps": len(names), "est": math.nan, "lo": math.nan, "hi": math.nan}
    est, lo, hi = bootstrap(lambda idx: _reduction(va, vb, idx, metric, paired), len(names))
    return {"maps": len(names), "est": est, "lo": lo, "hi": hi}


def verdict(c: dict, paper: Optional[float]) -> str:
    if c.get("absent"):
        return "not run"
    if not math.isfinite(c["lo"]):
        return "no data"
    if c["maps"] < MIN_MAPS:
        return f"too few maps (< {MIN_MAPS})"
    if c["hi"] < 0:
        return "opposite"
    if c["lo"] <= 0:
        return "inconclusive"
    return "matches" if paper is not None and c["lo"] <= paper <= c["hi"] else "same direction"


def _int(x: float) -> str:
    text = f"{x:.0f}"
    return "0" if text == "-0" else text


def _pct(c: dict) -> str:
    if not math.isfinite(c["est"]):
        return "–"
    ci = f" [{_int(c['lo'])}, {_int(c['hi'])}]" if math.isfinite(c["lo"]) else ""
    return f"{_int(c['est'])}%{ci} (n={c['maps']})"


def rate_ci(rs: list[dict]) -> str:
    ok = np.array([_solved(r) for r in rs], float)
    est, lo, hi = bootstrap(lambda idx: float(ok[idx].mean()), len(ok))
    return f"{_int(100 * est)}% [{_int(100 * lo)}, {_int(100 * hi)}]"


def success_table(rows) -> str:
    cells = _by_cell(rows)
    lines = ["| config | planner | variant | solved | success [95% CI] |", "|---|---|---|---|---|"]
    for key in sorted(cells):
        rs = list(cells[key].values())
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {sum(map(_solved, rs))}/{len(rs)} | {rate_ci(rs)} |")
    return "\n".join(lines) + "\n"


def comparison_table(rows) -> str:
    """Every comparison on every config where both cells exist: all maps and paired."""
    cells = _by_cell(rows)
    lines = ["| config | comparison | metric | all maps [95% CI] | both solved [95% CI] |", "|---|---|---|---|---|"]
    for config in sorted({k[0] for k in cells}):
        for label, a, b in COMPARISONS:
            if (config, *a) not in cells or (config, *b) not in cells:
                continue
            for metric in METRICS:
                every = compare(cells, config, a, b, metric, paired=False)
                both = compare(cells, config, a, b, metric, paired=True)
                lines.append(f"| {config} | {label} | {metric} | {_pct(every)} | {_pct(both)} |")
    return "\n".join(lines) + "\n"


def _tally(cells, planner: str, variant: str, robots: str) -> tuple[int, int]:
    rs = [r for k, v in cells.items() if k[1:] == (planner, variant) and k[0].startswith(f"n{robots}_")
          for r in v.values()]
    return sum(map(_solved, rs)), len(rs)


def claims_table(rows, budget: str) -> str:
    """The paper's claims, its numbers and budget, ours (all maps and paired, with intervals) and our budget."""
    cells = _by_cell(rows)
    lines = ["| claim | config | paper | paper's budget | ours: all maps [95% CI] | verdict | ours: both solved "
             "[95% CI] | verdict | our budget |", "|---|---|---|---|---|---|---|---|---|"]

    def row(claim, config, paper, every, every_verdict, both="–", both_verdict="–"):
        lines.append(f"| {claim} | {config} | {paper} | {PAPER_BUDGET} | {every} | {every_verdict} | {both} "
                     f"| {both_verdict} | {budget} |")

    for label, a, b in COMPARISONS:
        for metric in METRICS:
            paper = PAPER.get((label, metric))
            if paper is None:
                continue
            every = compare(cells, PAPER_CONFIG, a, b, metric, paired=False)
            both = compare(cells, PAPER_CONFIG, a, b, metric, paired=True)
            paired = metric != "failure rate"  # both solved: no failures to compare
            row(f"{label}: {metric}", PAPER_CONFIG, f"{paper:g}% lower", _pct(every), verdict(every, paper),
                _pct(both), verdict(both, paper) if paired else "–")
    solved, maps = _tally(cells, "joint", "NONE", "4")
    row("plain RRT (NONE) solves no 4-robot map", "n4_*", "0 solved", f"{solved}/{maps} solved",
        "not run" if not maps else "does not match" if solved else
        "matches" if maps >= MIN_MAPS else f"too few maps (< {MIN_MAPS})")
    solved, maps = _tally(cells, "joint", "BOTH", "16")
    row("BOTH plans for 16 robots", "n16_*", "solves maps", f"{solved}/{maps} solved",
        "not run" if not maps else "matches" if solved else "does not match")
    return "\n".join(lines) + "\n"


def sections(run_dir: str, link_from: Optional[str] = None) -> dict[str, str]:
    """The generated text of one run folder: ``results`` (summary table) and ``claims``.

    ``link_from`` is the folder that the text will live in (for the Fig. 3 link).
    """
    rows = load_rows([run_dir])
    budget = budget_of(run_dir)
    fig = os.path.join(run_dir, "fig3.png")
    link = ""
    if os.path.exists(fig):
        rel = os.path.relpath(fig, link_from or run_dir).replace(os.sep, "/")
        link = f"\nFig. 3 of this run (means, one standard deviation): [`{rel}`]({rel})\n"
    results = f"Budget: {budget}. Time is each map's own share (`map_seconds`).\n\n{markdown_table(rows)}{link}"
    claims = (f"{claims_table(rows, budget)}\nEvery comparison of this run, per configuration:\n\n"
              f"{comparison_table(rows)}")
    return {"results": results, "claims": claims}


def claims_markdown(paths: Sequence[str]) -> str:
    rows = load_rows(paths)
    budget = budget_of(paths[0]) if os.path.isdir(paths[0]) else "not recorded"
    return (f"# Claims beside the paper\n\nGenerated by `python -m experiments.claims` from {', '.join(paths)}. "
            f"Budget: {budget}. Intervals: 95% percentile bootstrap over maps ({RESAMPLES} resamples, seed {SEED}).\n\n"
            f"## The paper's claims\n\n{claims_table(rows, budget)}\n## Success per cell\n\n{success_table(rows)}\n"
            f"## Every comparison\n\n{comparison_table(rows)}")


# Marker kinds that name one benchmark JSON -> (module, function rendering it as markdown).
JSON_SECTIONS = {
    "extend": ("experiments.bench_extend", "extend_markdown"),  # bench_throughput --sections extend
    "compile": ("experiments.bench_compile", "compile_markdown"),
    "mainjob": ("experiments.bench_main_job", "main_job_markdown"),  # OUT/timing.json
}


def render_readme(text: str, root: str) -> str:
    """``text`` with every marked section regenerated from the folder it names (relative to ``root``)."""
    cache: dict[str, dict] = {}

    def fill(m: re.Match) -> str:
        directory = m.group(3)
        if m.group(2) == "sweep":
            from experiments.sweep import markdown_grid

            return m.group(1) + markdown_grid(os.path.join(root, directory), link_from=root) + m.group(5)
        if m.group(2) == "bench":  # a benchmark JSON (experiments.bench_throughput --sections guided)
            from experiments.bench_report import markdown_guided

            return m.group(1) + markdown_guided(os.path.join(root, directory)) + m.group(5)
        if m.group(2) == "ratios":  # a folder of guided benchmark JSONs: repeated runs' ratios
            from experiments.bench_report import markdown_ratios

            return m.group(1) + markdown_ratios(os.path.join(root, directory)) + m.group(5)
        if m.group(2) in JSON_SECTIONS:  # a benchmark JSON, rendered by its benchmark's own function
            module, name = JSON_SECTIONS[m.group(2)]
            render = getattr(importlib.import_module(module), name)
            with open(os.path.join(root, directory)) as fh:
                return m.group(1) + render(json.load(fh)) + m.group(5)
        if m.group(2) == "policy":  # a run folder with POLICY cells: the planner beside the policy alone
            from experiments.report import policy_table

            return m.group(1) + policy_table(read_results(os.path.join(root, directory, "results.csv"))) + m.group(5)
        if m.group(2) == "plain":  # a benchmark JSON (experiments.bench_throughput --sections plain)
            from experiments.bench_report import markdown_plain

            return m.group(1) + markdown_plain(os.path.join(root, directory)) + m.group(5)
        if directory not in cache:
            cache[directory] = sections(os.path.join(root, directory), link_from=root)
        return m.group(1) + cache[directory][m.group(2)] + m.group(5)

    return SECTION.sub(fill, text)


@cli_main(OSError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.claims", description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="*", help="run folders (results.csv, settings.json) or results CSV files")
    ap.add_argument("--out", default=None, help="markdown file (default: claims.md in the first run folder)")
    ap.add_argument("--readme", default=None, help="regenerate this file's marked sections")
    ap.add_argument("--check", action="store_true", help="with --readme: exit 1 if they are out of date")
    a = ap.parse_args(argv)
    from ldh_jax.fileio import atomic_write_text

    if a.readme:
        with open(a.readme) as fh:
            text = fh.read()
        new = render_readme(text, os.path.dirname(os.path.abspath(a.readme)))
        if a.check:
            print("up to date" if new == text else f"{a.readme}: generated sections are out of date")
            return 0 if new == text else 1
        atomic_write_text(a.readme, new)
        print(f"regenerated {len(SECTION.findall(text))} sections of {a.readme}")
    if a.runs:
        md = claims_markdown(a.runs)
        out = a.out or os.path.join(a.runs[0] if os.path.isdir(a.runs[0]) else os.path.dirname(a.runs[0]),
                                    "claims.md")
        atomic_write_text(out, md)
        print(md)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
