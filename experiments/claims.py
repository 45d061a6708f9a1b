"""The paper's claims beside ours, from results files, with bootstrap intervals; and the docs' generated sections.

``python -m experiments.claims RUN_DIR...`` reads ``RUN_DIR/results.csv`` (or CSV files
named directly) and ``RUN_DIR/settings.json`` (the budget, when present) and writes
``claims.md`` in the first RUN_DIR (or ``--out DIR``): success per cell, the relative nodes,
cost, time and failure rate of BOTH vs STEER, BOTH vs DISTANCE and sequential BOTH vs NONE,
and the paper's claims beside ours.

``python -m experiments.claims --docs`` regenerates every generated part of the
documentation: the marked sections of ``README.md``, of every ``docs/**/*.md`` and of the
heads' card (``ldh_jax/pretrained/CARD.md``), and every committed run's ``claims.md``
(``docs/results/**/claims.md`` beside a ``results.csv``); ``--readme FILE...`` does it for
the files named. With ``--check`` nothing is written, and the exit status is 1 when any of
them is out of date. A section lies between ``<!-- KIND:begin SOURCE -->`` and
``<!-- KIND:end -->``; SOURCE is a path relative to the repository (``--root``) in every
file, and the links the text holds are relative to the file it lives in. The kinds:

* ``results``, ``claims``, ``paper`` (a committed run folder): its summary table; the claims
  and every comparison; the claims alone;
* ``policy`` (a run folder with POLICY cells, or several joined by ``+``): the planner beside the policy alone;
* ``attribution`` (the same): per configuration and cell, learned heads beside the PD controller in their
  slot: solved maps, those the first rollout solved, ``rescued / failed-first``, control effort and time;
* ``plus`` (the same): one row per configuration, BOTH+ and the policy alone with the learned heads beside
  the PD controller, with effort, and what gave BOTH+'s solutions;
* ``expert`` (``train.expert``'s results.csv): the keep rate per configuration and the drop reasons;
* ``table`` (a markdown file a command wrote, such as ``experiments.closed_loop``'s): the file as it is;
* ``sweep`` (a committed β sweep): :func:`experiments.sweep.markdown_grid`;
* ``bench``, ``plain``, ``ratios`` (a guided or plain benchmark JSON, a folder of guided
  ones): :mod:`experiments.bench.report`;
* ``extend``, ``compile``, ``crowds``, ``mainjob``, ``firstplan`` (a benchmark JSON): the function of the
  benchmark that wrote it (:data:`JSON_SECTIONS`);
* ``heads`` (no SOURCE; ``docs/results/heads`` and ``docs/results/closed_loop``):
  :func:`experiments.heads_report.report`.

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
import contextlib
import glob
import importlib
import json
import math
import os
import re
import sys
from collections import defaultdict
from typing import Optional, Sequence

import numpy as np

from experiments.report import _num, map_time, markdown_table
from experiments.tables import RESAMPLES, SEED, bootstrap, budget_of, rate_ci, whole
from experiments.tables import solved as _solved
from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.instances.results import read_results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repository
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

KINDS = ("results", "claims", "paper", "policy", "attribution", "plus", "sweep", "bench", "plain", "ratios", "extend", "compile",
         "crowds", "mainjob",
         "firstplan", "suite", "suitemodules", "heads", "table", "expert")
# Groups: 1 the begin line, 2 the kind, 3 its source (none for heads), 4 the old text, 5 the end line.
SECTION = re.compile(r"(<!-- (" + "|".join(KINDS) + r"):begin(?: (\S+))? -->\n)(.*?)(<!-- \2:end -->)", re.S)
# The heads' report reads these folders (relative to the repository) and names them in its text.
HEADS_SOURCES = ("docs/results/heads", "docs/results/closed_loop")


def load_rows(paths: Sequence[str]) -> list[dict]:
    """Rows of every results file: RUN_DIR/results.csv for a folder, else the file itself."""
    rows = []
    for p in paths:
        f = os.path.join(p, "results.csv") if os.path.isdir(p) else p
        if not os.path.exists(f):
            raise InputError(f, None, "no such results file")
        rows += read_results(f)
    return rows


def _by_cell(rows) -> dict:
    cells = defaultdict(dict)
    for r in rows:
        cells[(r.get("config", f"n{r['n_robots']}"), r.get("planner", ""), r["variant"])][r["map"]] = r
    return cells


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


def _mean(vals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[K] means of the finite ``vals`` [K, n] where ``mask`` [K, n] (nan where there are none)."""
    keep = mask & np.isfinite(vals)
    count = keep.sum(axis=-1)
    total = np.where(keep, vals, 0.0).sum(axis=-1)
    return np.where(count > 0, total / np.maximum(count, 1), math.nan)


def _reduction(a, b, idx: np.ndarray, metric: str, paired: bool) -> np.ndarray:
    """[K] values of 100 (1 - mean_A / mean_B) over the maps of each row of ``idx`` [K, n] (cost: solved ones only)."""
    (va, oka), (vb, okb) = a, b
    va, oka, vb, okb = va[idx], oka[idx], vb[idx], okb[idx]
    every = np.ones(idx.shape, bool)
    ma = _mean(va, oka if metric == "cost" and not paired else every)
    mb = _mean(vb, okb if metric == "cost" and not paired else every)
    ok = np.isfinite(ma) & np.isfinite(mb) & (mb != 0)
    return np.where(ok, 100.0 * (1.0 - ma / np.where(ok, mb, 1.0)), math.nan)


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


def _pct(c: dict) -> str:
    if not math.isfinite(c["est"]):
        return "–"
    ci = f" [{whole(c['lo'])}, {whole(c['hi'])}]" if math.isfinite(c["lo"]) else ""
    return f"{whole(c['est'])}%{ci} (n={c['maps']})"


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
    """The generated text of one run folder: ``results`` (summary table), ``claims`` and ``paper``.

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
    paper = claims_table(rows, budget)
    claims = f"{paper}\nEvery comparison of this run, per configuration:\n\n{comparison_table(rows)}"
    return {"results": results, "claims": claims, "paper": paper}


def shown(path: str, root: str = ROOT) -> str:
    """``path`` as a generated file names it: relative to the repository when it lies inside, else as given."""
    rel = os.path.relpath(os.path.abspath(path), root)
    return path if rel == ".." or rel.startswith(".." + os.sep) else rel.replace(os.sep, "/")


def claims_markdown(paths: Sequence[str], root: str = ROOT) -> str:
    rows = load_rows(paths)
    budget = budget_of(paths[0]) if os.path.isdir(paths[0]) else "not recorded"
    sources = ", ".join(shown(p, root) for p in paths)
    return (f"# Claims beside the paper\n\nGenerated by `python -m experiments.claims` from {sources}. "
            f"Budget: {budget}. Intervals: 95% percentile bootstrap over maps ({RESAMPLES} resamples, seed {SEED}).\n\n"
            f"## The paper's claims\n\n{claims_table(rows, budget)}\n## Success per cell\n\n{success_table(rows)}\n"
            f"## Every comparison\n\n{comparison_table(rows)}")


# Marker kinds that name one benchmark JSON -> (module, function rendering it as markdown).
JSON_SECTIONS = {
    "extend": ("experiments.bench.extend", "extend_markdown"),  # bench_throughput --sections extend
    "compile": ("experiments.bench.compile", "compile_markdown"),
    "crowds": ("experiments.bench.crowds", "crowds_markdown"),  # OUT/crowds.json
    "mainjob": ("experiments.bench.main_job", "main_job_markdown"),  # OUT/timing.json
    "firstplan": ("experiments.bench.first_plan", "first_plan_markdown"),  # OUT/timing.json
    "suite": ("experiments.bench.suite", "suite_markdown"),  # OUT/suite.json
    "suitemodules": ("experiments.bench.suite", "suite_modules_markdown"),  # OUT/suite.json
}


def _heads(root: str) -> str:
    """The heads' report (:func:`experiments.heads_report.report`), naming its files relative to ``root``."""
    from experiments.heads_report import report

    with contextlib.chdir(root):  # the report names the folders by the paths it is given
        return report(*HEADS_SOURCES)


def render_readme(text: str, root: str, link_from: Optional[str] = None) -> str:
    """``text`` with every marked section regenerated from the source it names.

    Sources are relative to ``root``; the links in the text are relative to ``link_from``
    (the folder of the file the text is from; default ``root``).
    """
    link_from = link_from or root
    cache: dict[str, dict] = {}

    def body(kind: str, source: Optional[str]) -> str:
        if kind == "heads":
            return _heads(root)
        if source is None:
            raise InputError(None, f"<!-- {kind}:begin -->", "names no source file or folder")
        path = os.path.join(root, source)
        if kind == "sweep":
            from experiments.sweep import markdown_grid

            return markdown_grid(path, link_from=link_from)
        if kind in ("bench", "plain", "ratios"):  # bench_throughput's guided or plain JSON, or a folder of guided
            from experiments.bench import report as bench_report

            render = {"bench": bench_report.markdown_guided, "plain": bench_report.markdown_plain,
                      "ratios": bench_report.markdown_ratios}[kind]
            return render(path)
        if kind in JSON_SECTIONS:  # a benchmark JSON, rendered by its benchmark's own function
            module, name = JSON_SECTIONS[kind]
            render = getattr(importlib.import_module(module), name)
            with open(path) as fh:
                return render(json.load(fh))
        if kind == "expert":  # train.expert's results.csv: kept maps per configuration and the drop reasons
            from experiments.report import expert_table

            return expert_table(read_results(path))
        if kind == "table":  # a markdown table a command wrote (e.g. experiments.closed_loop's), as it is
            with open(path) as fh:
                return fh.read()
        if kind in ("attribution", "plus"):  # run folders (joined by +): what gave each solution, learned beside PD
            from experiments.report import attribution_table, plus_table

            rows = [row for folder in source.split("+") for row in read_results(os.path.join(root, folder, "results.csv"))]
            return attribution_table(rows) if kind == "attribution" else plus_table(rows)
        if kind == "policy":  # run folders (joined by +) with POLICY cells: the planner beside the policy alone
            from experiments.report import policy_table

            return policy_table([row for folder in source.split("+")
                                 for row in read_results(os.path.join(root, folder, "results.csv"))])
        if source not in cache:
            cache[source] = sections(path, link_from=link_from)
        return cache[source][kind]

    return SECTION.sub(lambda m: m.group(1) + body(m.group(2), m.group(3)) + m.group(5), text)


def doc_files(root: str = ROOT) -> list[str]:
    """The files ``--docs`` regenerates: README.md, every docs/**/*.md and the heads' card (those that exist)."""
    docs = sorted(glob.glob(os.path.join(root, "docs", "**", "*.md"), recursive=True))
    files = [os.path.join(root, "README.md"), *docs, os.path.join(root, "ldh_jax", "pretrained", "CARD.md")]
    return [f for f in files if os.path.isfile(f)]


def run_claims(root: str = ROOT) -> list[str]:
    """The committed ``claims.md`` files that ``--docs`` regenerates: those beside a results.csv under docs/results."""
    found = glob.glob(os.path.join(root, "docs", "results", "**", "claims.md"), recursive=True)
    return sorted(f for f in found if os.path.isfile(os.path.join(os.path.dirname(f), "results.csv")))


def regenerate(files: Sequence[str], claims_files: Sequence[str], root: str, check: bool) -> list[str]:
    """Regenerate ``files``' sections and the ``claims.md`` of the run folders ``claims_files`` lie in.

    Returns the files that were out of date; with ``check`` none is written.
    """
    from ldh_jax.core.fileio import atomic_write_text

    stale = []
    for path in files:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        new = render_readme(text, root, link_from=os.path.dirname(os.path.abspath(path)))
        if new != text:
            stale.append(path)
            if not check:
                atomic_write_text(path, new)
    for path in claims_files:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        new = claims_markdown([os.path.dirname(os.path.abspath(path))], root)  # names its folder relative to root
        if new != text:
            stale.append(path)
            if not check:
                atomic_write_text(path, new)
    return stale


@cli_main(OSError)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.claims", description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="*", help="run folders (results.csv, settings.json) or results CSV files")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="folder for claims.md (default: the first run folder)")
    ap.add_argument("--docs", action="store_true",
                    help="regenerate README.md, docs/**/*.md, ldh_jax/pretrained/CARD.md and docs/results/**/claims.md")
    ap.add_argument("--readme", nargs="+", default=None, metavar="FILE",
                    help="regenerate these files' marked sections")
    ap.add_argument("--root", default=ROOT,
                    help="the folder that section sources are relative to (default: this repository)")
    ap.add_argument("--check", action="store_true",
                    help="with --docs or --readme: write nothing, exit 1 if any file is out of date")
    a = ap.parse_args(argv)
    from ldh_jax.core.fileio import atomic_write_text

    if a.check and not (a.docs or a.readme):
        raise InputError(None, "--check", "needs --docs or --readme")
    if a.docs or a.readme:
        root = os.path.abspath(a.root)
        files = list(a.readme or []) + (doc_files(root) if a.docs else [])
        stale = regenerate(files, run_claims(root) if a.docs else [], root, a.check)
        if a.check:
            for path in stale:
                print(f"{shown(path, root)}: generated text is out of date (python -m experiments.claims --docs)")
            print("up to date" if not stale else f"{len(stale)} files out of date")
            return 1 if stale else 0
        for path in stale:
            print(f"regenerated {shown(path, root)}")
        print(f"{len(stale)} files regenerated, the others were up to date")
    if a.runs:
        md = claims_markdown(a.runs)
        folder = a.out or (a.runs[0] if os.path.isdir(a.runs[0]) else os.path.dirname(a.runs[0]))
        if os.path.exists(folder) and not os.path.isdir(folder):
            raise InputError(None, "--out", f"{folder} is not a folder")
        out = os.path.join(folder, "claims.md")
        atomic_write_text(out, md)
        print(md)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
