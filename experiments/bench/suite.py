"""The README's test command, timed as a newcomer runs it: a clean clone, a fresh venv, a cold cache.

``python -m experiments.bench.suite --out docs/results/bench``

Clones the repository's committed ``HEAD`` into a new folder (uncommitted changes are not
in it), makes a virtual environment there with the Python running this script, and runs the
README's test command (:data:`COMMAND`) in it: the install, then ``python -m pytest`` with
pytest's own options (one worker per core, a compilation cache of the run's own, empty at
its start). Nothing of this checkout's caches is used. As in the README, the ``baselines``
extra is not installed, so the OMPL tests skip (CI, ``.ci/run``, installs it). Writes
``OUT/suite.json``: the commit, the machine before the run (CPU model and count, load
average: the suite's time is mostly compiling, which depends on them), the install's and
the tests' seconds, the counts of passed, failed and skipped tests, each module's summed
seconds and the slowest tests (from a JUnit report that ``PYTEST_ADDOPTS`` asks for; it
changes nothing else). Exits 1 when a test fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import defaultdict

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.core.fileio import atomic_write_json

from ldh_jax.core.machine import machine

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# The README's test command (timed from the venv's creation; the venv is this Python's).
COMMAND = 'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && python -m pytest'
SLOWEST = 12


def junit_summary(path: str, slowest: int = SLOWEST) -> dict:
    """Counts, per-module seconds and the slowest tests of a pytest JUnit XML report."""
    root = ET.parse(path).getroot()
    counts = {"passed": 0, "failed": 0, "skipped": 0}
    modules: dict[str, float] = defaultdict(float)
    tests = []
    for case in root.iter("testcase"):
        seconds = float(case.get("time") or 0.0)
        outcome = "passed"
        if case.find("failure") is not None or case.find("error") is not None:
            outcome = "failed"
        elif case.find("skipped") is not None:
            outcome = "skipped"
        counts[outcome] += 1
        parts = case.get("classname", "").split(".")
        module = next((p for p in parts if p.startswith("test_")), ".".join(parts))
        modules[module + ".py"] += seconds
        tests.append((seconds, f"{module}.py::{case.get('name')}"))
    tests.sort(reverse=True)
    return {**counts, "test_seconds": round(sum(modules.values()), 1),
            "modules": {m: round(s, 1) for m, s in sorted(modules.items(), key=lambda kv: -kv[1])},
            "slowest": [{"test": name, "seconds": round(s, 1)} for s, name in tests[:slowest]]}


def run(out: str, root: str = ROOT) -> dict:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                            check=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, check=True).stdout.strip())
    before = machine()  # its load average is the one the run starts under
    work = tempfile.mkdtemp(prefix="ldh_jax_suite_")
    try:
        clone = os.path.join(work, "clone")
        subprocess.run(["git", "clone", "-q", root, clone], check=True)
        venv = os.path.join(clone, ".venv")
        env = {k: v for k, v in os.environ.items()
               if k not in ("LDH_JAX_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR", "PYTEST_ADDOPTS", "PYTHONPATH")}
        env.update(VIRTUAL_ENV=venv, PATH=os.path.join(venv, "bin") + os.pathsep + env.get("PATH", ""))
        python = os.path.join(venv, "bin", "python")
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "venv", venv], check=True)
        subprocess.run([python, "-m", "pip", "install", "-q", "-e", ".[test]"], cwd=clone, env=env, check=True)
        install_s = time.perf_counter() - t0
        report = os.path.join(work, "junit.xml")
        env["PYTEST_ADDOPTS"] = f"--junitxml={report}"
        t0 = time.perf_counter()
        rc = subprocess.run([python, "-m", "pytest"], cwd=clone, env=env).returncode
        pytest_s = time.perf_counter() - t0
        if rc not in (0, 1):  # 1: some test failed, which the report counts; anything else: no report
            raise RuntimeError(f"pytest exited with status {rc}")
        timing = {"command": COMMAND, "commit": commit, "uncommitted_changes_left_out": dirty,
                  "machine": before, "install_s": round(install_s, 1),
                  "pytest_s": round(pytest_s, 1), "total_s": round(install_s + pytest_s, 1), "exit_status": rc,
                  **junit_summary(report)}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    atomic_write_json(os.path.join(out, "suite.json"), timing)
    return timing


def suite_markdown(timing: dict) -> str:
    """The README lines of a ``suite.json``: the install's and the tests' seconds and the counts."""
    m = timing["machine"]
    skipped = f", {timing['skipped']} skipped" if timing["skipped"] else ""
    lines = [f"Measured from a clean clone of commit {timing['commit'][:7]} with a cold cache on {m['machine']},"
             f" {m['cpu_count']} cores ({m['cpu_model']}), load average {m['load_average']:.1f} at the start"
             f" (`python -m experiments.bench.suite --out docs/results/bench`): {timing['passed']} passed,"
             f" {timing['failed']} failed{skipped}.", "",
             "| step | wall clock [s] |", "|---|---|",
             f"| the venv and `pip install -e \".[test]\"` | {timing['install_s']:.0f} |",
             f"| `python -m pytest` | {timing['pytest_s']:.0f} |",
             f"| both | {timing['total_s']:.0f} |"]
    return "\n".join(lines) + "\n"


def suite_modules_markdown(timing: dict) -> str:
    """docs/development.md's table of a ``suite.json``: the slowest modules, with the commit measured."""
    lines = [f"The slowest modules of the run at commit {timing['commit'][:7]} (seconds summed over their"
             " tests, on both workers):", "", "| module | seconds |", "|---|---|"]
    lines += [f"| {name} | {s:.0f} |" for name, s in list(timing["modules"].items())[:SLOWEST]]
    return "\n".join(lines) + "\n"


@cli_main()
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.suite", description=__doc__.split("\n")[0])
    ap.add_argument("--out", metavar="DIR", required=True, help="folder for suite.json")
    a = ap.parse_args(argv)
    if os.path.exists(a.out) and not os.path.isdir(a.out):
        raise InputError(None, "--out", f"{a.out} is not a folder")
    timing = run(a.out)
    print(f"{timing['passed']} passed, {timing['failed']} failed, {timing['skipped']} skipped;"
          f" install {timing['install_s']:.0f} s, tests {timing['pytest_s']:.0f} s;"
          f" wrote {os.path.join(a.out, 'suite.json')}")
    return 0 if timing["exit_status"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
