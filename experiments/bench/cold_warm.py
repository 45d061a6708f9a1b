"""A command timed twice in fresh processes: with an empty compilation cache, then with the one it filled.

What ``experiments.bench.first_plan`` and ``experiments.bench.main_job`` share: each run goes
into a new folder (a rerun into a folder would resume), with ``LDH_JAX_COMPILE_CACHE``
pointing at one new cache folder, so the first run compiles every kernel, as a newcomer's
does, and the second loads them. The temporary folders are removed afterwards.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from typing import Callable, Optional

RUNS = ("first", "second")


def cold_and_warm(argv_of: Callable[[str], list[str]], measure: Callable[[str, str, float], dict],
                  cwd: Optional[str] = None, prefix: str = "ldh_jax_bench_") -> dict[str, dict]:
    """``{run: measure(run, folder, wall seconds)}`` for the first and second run of ``argv_of(folder)``.

    Raises RuntimeError (with the end of stderr) when a run fails.
    """
    cache = tempfile.mkdtemp(prefix=prefix + "cache_")
    work = tempfile.mkdtemp(prefix=prefix)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["LDH_JAX_COMPILE_CACHE"] = cache
    runs = {}
    try:
        for name in RUNS:
            folder = os.path.join(work, name)
            t0 = time.perf_counter()
            done = subprocess.run(argv_of(folder), cwd=cwd, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if done.returncode != 0:
                raise RuntimeError(f"the {name} run failed ({done.returncode}): {done.stderr.strip()[-500:]}")
            runs[name] = measure(name, folder, wall)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)
    return runs
