"""The persistent compilation cache: where it lives, how to move or disable it, and that a
second process loads the planner's kernels from it instead of compiling them again."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys

from ldh_jax.core import compile_cache
from ldh_jax.instances.problem import save_instance
from planner_cases import easy_instance

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_the_setting_the_environment_and_the_default_in_that_order(monkeypatch, tmp_path):
    monkeypatch.delenv(compile_cache.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    default = compile_cache.resolve()
    assert default == os.path.join(str(tmp_path / "xdg"), "ldh_jax", "xla", compile_cache.machine_tag())
    assert "jax" in compile_cache.machine_tag() and compile_cache.machine_tag() == compile_cache.machine_tag()
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "env"))
    assert compile_cache.resolve() == str(tmp_path / "env")
    assert compile_cache.resolve(str(tmp_path / "flag")) == str(tmp_path / "flag")  # the flag wins
    assert compile_cache.resolve("off") is None and compile_cache.resolve("OFF") is None
    monkeypatch.setenv(compile_cache.ENV, "off")
    assert compile_cache.resolve() is None
    assert compile_cache.resolve(str(tmp_path / "flag")) == str(tmp_path / "flag")


def _plan(maps: str, out: str, *extra: str, env: dict) -> list[dict]:
    # One map per batch at a small capacity: the same shapes every run (two maps in a batch
    # re-pack to one when either finishes first, which depends on the chunk timing).
    cmd = [sys.executable, "-m", "ldh_jax.plan", maps, "--variant", "NONE", "--capacity", "256", "--max-iterations", "300",
           "--seed", "1",
           "--time-limit", "0", "--batch", "1", "--out", out, "--no-progress", *extra]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    with open(os.path.join(out, "results.csv")) as fh:
        return list(csv.DictReader(fh))


def test_a_second_run_loads_every_kernel_from_the_cache_and_plans_the_same(tmp_path):
    maps = tmp_path / "maps"
    for k in range(2):
        save_instance(easy_instance(f"easy_{k}"), maps / f"easy_{k}.yaml")
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != compile_cache.ENV}
    env["JAX_PLATFORMS"] = "cpu"
    first = _plan(str(maps), str(tmp_path / "a"), "--compile-cache", str(cache), env=env)  # the flag
    entries = compile_cache.entries(str(cache))
    assert any(name.startswith("jit_run_chunk") for name in entries), entries  # the planner's kernel is kept
    second = _plan(str(maps), str(tmp_path / "b"), env={**env, compile_cache.ENV: str(cache)})  # the variable
    # Nothing of the planner's compiled anew: every kernel the first run kept came from the cache. Only
    # helper jits whose compile time is near MIN_COMPILE_SECONDS (timing-dependent, on a loaded
    # machine) may be kept by the second run and not by the first.
    after = compile_cache.entries(str(cache))
    assert set(entries) <= set(after)
    added = sorted(set(after) - set(entries))
    assert not [n for n in added if n.startswith(("jit_run_chunk", "jit_attach", "jit__attach"))], added
    same = ("map", "success", "iterations", "nodes", "cost")
    assert [[r[k] for k in same] for r in second] == [[r[k] for k in same] for r in first]
    # "off" beats the variable: the same run again writes nothing.
    shutil.rmtree(cache)
    _plan(str(maps), str(tmp_path / "c"), "--compile-cache", "off", env={**env, compile_cache.ENV: str(cache)})
    assert not compile_cache.entries(str(cache))
