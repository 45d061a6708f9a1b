"""Suite-wide rule: a test may be skipped only for a declared reason.

A skip whose reason does not start with one of :data:`DECLARED_SKIPS` (an empty reason, a
bare ``@pytest.mark.skip``, an ``importorskip`` of a module nobody declared) fails the run
with exit status 1, after the normal report. ``LDH_FORBID_SKIPS`` (comma-separated reason
prefixes) turns declared skips into failures too: CI installs the ``baselines`` extra and
forbids its skip, so a green CI run shows that the OMPL tests ran.

The run shares one persistent compilation cache (:mod:`ldh_jax.core.compile_cache`), empty at
its start: a command-line test's subprocess loads the kernels that earlier tests compiled
instead of compiling them again. ``LDH_JAX_COMPILE_CACHE`` set by the caller is kept.

``LDH_TEST_COMPILE_REPORT=PREFIX`` writes, per worker, ``PREFIX.<worker>.jsonl``: a line per test
with its wall seconds (setup, call and teardown) and the seconds in it that JAX traced, lowered or
compiled in this process (a subprocess's compiles count in its wall time only), of those the
seconds in XLA (a load from the persistent cache counts here too), and the persistent cache's
hits with the compile seconds they saved, and each XLA compile of half a second or more (its
function, seconds and first argument shapes, from ``jax_log_compiles``, which the variable turns
on): the map of where the suite's time goes, to find the tests worth moving onto shapes already
compiled.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import signal
import tempfile
import threading
import time

import jax
import pytest

from ldh_jax.core import compile_cache
from ldh_jax.core import timing

# Reason prefix -> what is missing and how to get it.
DECLARED_SKIPS = {
    "needs the baselines extra": "pip install -e .[baselines] (ompl==1.7.0)",
    "no shipped heads in this checkout": "the pretrained heads under ldh_jax/pretrained/",
    "needs POSIX signals": "a POSIX system (the SIGINT test)",
}

_skips: list[tuple[str, str]] = []  # (test id, reason)
_own_cache: list[str] = []  # the run's cache folder, when this run made it


# The slowest modules (pytest --durations), started first so that the suite's workers finish
# together rather than one of them running a long test alone at the end.
SLOW_FIRST = ("test_sharding_extend.py", "test_sharding.py", "test_paper_frozen.py", "test_sequential.py",
              "test_nearest.py", "test_evaluate_extend.py", "test_training.py", "test_crowds.py",
              "test_compile_cache.py", "test_extend.py", "test_experiments.py", "test_planner_engine.py",
              "test_examples.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each module keeps its order


def pytest_configure(config):
    if not os.environ.get(compile_cache.ENV):
        _own_cache.append(tempfile.mkdtemp(prefix="ldh_jax_xla_"))
        os.environ[compile_cache.ENV] = _own_cache[0]  # for the subprocesses too
    compile_cache.configure()


def pytest_unconfigure(config):
    for folder in _own_cache:
        shutil.rmtree(folder, ignore_errors=True)


_counts = {"xla_s": 0.0, "cache_hits": 0, "cache_saved_s": 0.0}


def _on_duration(event: str, seconds: float, **_) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _counts["xla_s"] += seconds
    elif event == "/jax/compilation_cache/compile_time_saved_sec":
        _counts["cache_hits"] += 1
        _counts["cache_saved_s"] += seconds


_kernels: list[list] = []  # [name, XLA seconds, its arguments' shapes], compiles of KERNEL_SECONDS or more
_signature = {"shapes": ""}
KERNEL_SECONDS = 0.5


class _CompileLog(logging.Handler):
    """Reads ``jax_log_compiles``'s lines: each XLA compile's function, seconds and argument shapes."""

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling ") and " with global shapes and types " in msg:
            shapes = msg.split(" with global shapes and types ", 1)[1].split(". Argument mapping", 1)[0]
            _signature["shapes"] = " ".join(re.findall(r"ShapedArray\(([^)]*)\)", shapes)[:6])
        found = re.match(r"Finished XLA compilation of (.*) in ([0-9.e-]+) sec", msg)
        if found and float(found.group(2)) >= KERNEL_SECONDS:
            _kernels.append([found.group(1), round(float(found.group(2)), 2), _signature["shapes"]])


if os.environ.get("LDH_TEST_COMPILE_REPORT"):
    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    jax.config.update("jax_log_compiles", True)
    logging.getLogger("jax").addHandler(_CompileLog(logging.DEBUG))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    prefix = os.environ.get("LDH_TEST_COMPILE_REPORT")
    start, before = time.time(), dict(_counts)
    _kernels.clear()
    yield
    if prefix:
        end = time.time()
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        line = {"test": item.nodeid, "wall_s": round(end - start, 3),
                "compile_s": round(timing.compile_seconds(start, end), 3),
                **{k: round(v - before[k], 3) for k, v in _counts.items()}, "kernels": list(_kernels)}
        with open(f"{prefix}.{worker}.jsonl", "a") as f:
            f.write(json.dumps(line) + "\n")


@pytest.fixture(autouse=True)
def _sigint_default():
    """Every test runs with Python's own Ctrl-C handler, whatever the suite was started with.

    A suite started with SIGINT ignored (``nohup``, a shell's background job, some CI runners)
    would otherwise hand the tests an ignored SIGINT: in-process tests that raise one would see
    nothing, and a child process started here would inherit it ignored. A handled signal is reset
    to its default in a child at exec, so the children of these tests get Python's handler too.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _reason(report) -> str:
    longrepr = report.longrepr
    text = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return text.removeprefix("Skipped: ").strip()


def pytest_runtest_logreport(report):
    if report.skipped and not hasattr(report, "wasxfail"):
        _skips.append((report.nodeid, _reason(report)))


def _violations() -> list[tuple[str, str, str]]:
    forbidden = [p.strip() for p in os.environ.get("LDH_FORBID_SKIPS", "").split(",") if p.strip()]
    out = []
    for nodeid, reason in _skips:
        if not any(reason.startswith(p) for p in DECLARED_SKIPS):
            out.append((nodeid, reason, "no declared reason"))
        elif any(reason.startswith(p) for p in forbidden):
            out.append((nodeid, reason, "forbidden by LDH_FORBID_SKIPS"))
    return out


def pytest_terminal_summary(terminalreporter):
    bad = _violations()
    if bad:
        terminalreporter.section("skips without a declared reason", red=True)
        for nodeid, reason, why in bad:
            terminalreporter.line(f"{nodeid}: {reason or '(empty reason)'} [{why}]")
    elif _skips:
        terminalreporter.line(f"skip check: {len(_skips)} skipped, each for a declared reason")


def pytest_sessionfinish(session, exitstatus):
    if _violations() and exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
