"""The documentation's hand-written text holds no measured figure: every one comes from a generated section.

A measured figure is a time (``12 s``, ``0.17 ms``), a rate (``200 it/s``), a ratio (``3.4x``,
``1.4–1.9×``), a share (``78%``) or a count of solved maps (``16/25``, ``21 of 25 maps``), alone
or as a range. Typed by hand it goes stale the moment the code or the machine changes, so it
must live between ``<!-- KIND:begin SOURCE -->`` and ``<!-- KIND:end -->``, where
``python -m experiments.claims --docs`` writes it from a committed file. The rule:

* Scanned: README.md and every ``docs/**/*.md`` (notes and results READMEs included), except
  the run artefacts under ``docs/results/`` (every ``.md`` there not named ``README.md``:
  ``claims.md``, ``summary.md``, ``heads.md``, ``closed_loop.md``), which programs write whole.
* Removed before the scan: the generated sections, and nothing else. Code blocks and inline code
  are scanned like prose: a command's flags are bare numbers (``--time-limit 3``, ``--maps 25``),
  which are not figures, since a figure needs its unit, ``×``/``x``, ``%`` or the slash of a
  count; and a comment in a code block (``# about 2 h``) is prose.
* Allowed (:data:`ALLOWED`): the model's and the protocols' constants that carry a time or
  percent unit: the Euler step and closed-loop step (0.1 s), the longest edge (0.75 s), t_rand's
  range and ``ldh_jax.plan``'s default budget (60 s), the closed loop's horizon (80 s), the budgets
  of the paper (600 s), of the CPU protocol (8 s) and of the main job (3 s), the obstacle
  densities (10%, 20%) and the intervals' confidence level (95%). Lengths, speeds, accelerations,
  seeds and robot or map counts are no figures and need no entry.

Two more checks keep the README true: its commands table names every entry point, and its
first plan is the command whose committed timing (``docs/results/first_plan``) it reports.
"""

from __future__ import annotations

import glob
import os
import re

from experiments.claims import SECTION
from test_cli_help import entry_points

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_NUM = r"(?<![\w.,/])\d+(?:[.,]\d+)*"  # not the tail of a name (x86_64, n4_d10) or of another number
_RANGE = rf"{_NUM}(?:\s?[–-]\s?{_NUM})?"
FIGURES = {
    "time": rf"{_RANGE}\s?(?:s|ms|µs|us|ns|min|h|seconds?|minutes?|hours?)(?![\w²])",
    "rate": rf"{_RANGE}\s?(?:(?:it|iterations|expansions|nodes|propagations|steps|calls|maps)/s(?!\w)|per second)",
    "ratio": rf"{_RANGE}\s?[×x](?![\w·])(?!\s*\d)",  # not a product (8 × 8 m, 2x·s)
    "share": rf"{_RANGE}\s?%",
    "solved count": rf"(?<![\w./])\d+\s?/\s?\d+(?![\w./])|{_NUM} of \d+ maps",
}
FIGURE = re.compile("|".join(f"(?:{p})" for p in FIGURES.values()))
ALLOWED = {"0.1s", "0.75s", "60s", "80s", "600s", "8s", "3s", "10%", "20%", "95%"}


def strip_generated(text: str) -> str:
    """``text`` with every generated section's body replaced by as many empty lines (line numbers stay)."""
    return SECTION.sub(lambda m: m.group(1) + "\n" * m.group(4).count("\n") + m.group(5), text)


def figures(text: str) -> list[tuple[int, str]]:
    """(line number, figure) of every measured figure outside the generated sections and the allowed constants."""
    found = []
    for number, line in enumerate(strip_generated(text).splitlines(), 1):
        for m in FIGURE.finditer(line):
            if re.sub(r"\s", "", m.group(0)) not in ALLOWED:
                found.append((number, m.group(0)))
    return found


def documentation() -> list[str]:
    files = [os.path.join(ROOT, "README.md")]
    for path in sorted(glob.glob(os.path.join(ROOT, "docs", "**", "*.md"), recursive=True)):
        rel = os.path.relpath(path, ROOT).replace(os.sep, "/")
        if rel.startswith("docs/results/") and os.path.basename(path) != "README.md":
            continue  # a run's artefact, written whole by the program that made the run
        files.append(path)
    return files


def test_the_detector_finds_planted_figures_and_passes_constants():
    planted = ("A cold run took 12 s, the scan 0.17 ms a step at 200 it/s, 3.4x and 1.4–1.9× the old code; "
               "16/25 solved, 78% of them, 21 of 25 maps; 2,861 propagations/s; 5 minutes.")
    assert [f for _, f in figures(planted)] == ["12 s", "0.17 ms", "200 it/s", "3.4x", "1.4–1.9×", "16/25",
                                                "78%", "21 of 25 maps", "2,861 propagations/s", "5 minutes"]
    constants = ("Discs of radius 0.125 m, ‖v‖ ≤ 0.5 m/s, ‖a‖ ≤ 0.5 m/s², on 8 m × 8 m maps with 10% or 20% "
                 "obstacles; Δt ~ U[0.1 s, 0.75 s], 8 s per map against the paper's 600 s, 95% intervals; "
                 "4, 8 and 16 robots, seed 7919, n4_d10, x86_64, fig3.png, `--time-limit 3 --maps 25`, B/4, "
                 "i/n, 2·10⁻⁵, |x|² − 2x·s, 5 steps, 3 cm, 0.1 mm.")
    assert figures(constants) == []


def test_generated_sections_are_skipped_and_code_blocks_are_not():
    text = ("Intro.\n<!-- paper:begin docs/results/x -->\n| 16/25 | 12 s |\n<!-- paper:end -->\n"
            "```bash\npython -m experiments.evaluate --time-limit 3 --maps 25  # about 2 h\n```\n")
    assert figures(text) == [(6, "2 h")]  # the line of the comment, after the section's lines


def test_no_measured_figure_outside_generated_sections():
    stale = []
    for path in documentation():
        with open(path, encoding="utf-8") as fh:
            for number, figure in figures(fh.read()):
                stale.append(f"{os.path.relpath(path, ROOT)}:{number}: {figure}")
    assert not stale, ("measured figures typed by hand (generate them from a committed file, or say it without "
                       "the number; tests/test_docs_figures.py has the rule):\n" + "\n".join(stale))


def test_the_readme_names_every_entry_point():
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    missing = [m for m in entry_points() if not re.search(rf"`python -m {re.escape(m)}[ `]", readme)]
    assert not missing, f"README's commands table lacks {missing}"


def test_the_readmes_first_plan_is_the_command_its_measurement_timed():
    import json

    from experiments.bench import first_plan as bench_first_plan

    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    assert bench_first_plan.COMMAND.replace("DIR", "runs/first_plan") + "\n" in readme
    with open(os.path.join(ROOT, "docs", "results", "first_plan", "timing.json")) as fh:
        timing = json.load(fh)
    assert timing["command"] == bench_first_plan.COMMAND, "rerun python -m experiments.bench.first_plan"
    first = timing["runs"]["first"]
    assert first["solved"] and first["wall_s"] < 60, "the README promises a first plan within a minute"


def test_the_readmes_test_command_is_the_one_its_measurement_timed():
    import json

    from experiments.bench import suite as bench_suite

    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        readme = fh.read()
    assert "```bash\n" + bench_suite.COMMAND + "\n```" in readme
    with open(os.path.join(ROOT, "docs", "results", "bench", "suite.json")) as fh:
        timing = json.load(fh)
    assert timing["command"] == bench_suite.COMMAND, "rerun python -m experiments.bench.suite"
    assert timing["failed"] == 0 and timing["exit_status"] == 0
    assert timing["total_s"] <= 600, "the suite is to take at most ten minutes from a clean clone (issue 29)"
