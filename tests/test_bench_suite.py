"""The suite's timing script reads pytest's JUnit report: counts, module sums, the slowest tests."""

from __future__ import annotations

from experiments.bench.suite import junit_summary, suite_markdown, suite_modules_markdown

REPORT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest" errors="0" failures="1" skipped="1" tests="5">
<testcase classname="tests.test_a" name="test_one" time="2.5"/>
<testcase classname="tests.test_a" name="test_two[x]" time="1.0"><failure message="boom">trace</failure></testcase>
<testcase classname="tests.test_b" name="test_three" time="7.25"/>
<testcase classname="tests.test_b" name="test_skip" time="0.0"><skipped message="needs the baselines extra"/></testcase>
<testcase classname="tests.test_c.TestGroup" name="test_four" time="0.5"><error message="setup">e</error></testcase>
</testsuite></testsuites>
"""


def test_junit_summary_counts_outcomes_and_sums_modules(tmp_path):
    path = tmp_path / "junit.xml"
    path.write_text(REPORT)
    got = junit_summary(str(path), slowest=2)
    assert (got["passed"], got["failed"], got["skipped"]) == (2, 2, 1)
    assert got["modules"] == {"test_b.py": 7.2, "test_a.py": 3.5, "test_c.py": 0.5}  # slowest first
    assert list(got["modules"]) == ["test_b.py", "test_a.py", "test_c.py"]
    assert got["slowest"] == [{"test": "test_b.py::test_three", "seconds": 7.2},
                              {"test": "test_a.py::test_one", "seconds": 2.5}]
    assert got["test_seconds"] == 11.2


def test_suite_markdown_names_the_commit_machine_and_both_steps(tmp_path):
    path = tmp_path / "junit.xml"
    path.write_text(REPORT)
    timing = {"commit": "0123456789abcdef", "install_s": 31.4, "pytest_s": 400.6, "total_s": 432.0,
              "machine": {"machine": "x86_64", "cpu_count": 2, "cpu_model": "Some CPU", "load_average": 0.25},
              **junit_summary(str(path))}
    text = suite_markdown(timing)
    assert "commit 0123456" in text and "2 cores (Some CPU)" in text and "2 passed, 2 failed, 1 skipped" in text
    assert "| `python -m pytest` | 401 |" in text and "| both | 432 |" in text
    assert "| test_b.py | 7 |" in suite_modules_markdown(timing)
