"""The facts of the machine that a time budget's results depend on.

A result under a wall-clock budget (``--time-limit``) is a fact about the machine as much as the planner:
two 2-core machines of one description can differ by a factor of two. Every timed record names its
machine with these helpers: benchmark JSONs take :func:`machine` (a dict), result rows :func:`label`
(one short string per row, so a table joined from runs on several machines says which row ran where).
"""

from __future__ import annotations

import functools
import os
import platform
from importlib import metadata


def _cpuinfo(key: str) -> str:
    """The first ``key`` line of Linux's ``/proc/cpuinfo`` ("" elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(key):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def cpu_model() -> str:
    """The CPU's model name: machines of one description compile at rates apart."""
    return _cpuinfo("model name") or platform.processor() or "unknown"


def vector_isa() -> str:
    """The widest vector extension XLA's CPU kernels can use here (AVX-512, AVX2, ...; "" when unknown):
    the kernels, and so a long rollout's last bits, can differ between machines that differ in it."""
    flags = set(_cpuinfo("flags").split())
    for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse4_2", "SSE4.2")):
        if flag in flags:
            return name
    return "NEON" if platform.machine() in ("aarch64", "arm64") else ""


@functools.lru_cache(maxsize=1)
def label() -> str:
    """One line for a result row: ``x86_64, 2 cores, AMD EPYC, AVX2``."""
    parts = [platform.machine(), f"{os.cpu_count()} cores", cpu_model(), vector_isa()]
    return ", ".join(p for p in parts if p)


def machine() -> dict:
    """The facts of this machine that the timing depends on, as the benchmark JSONs record them."""
    return {"cpu_count": os.cpu_count(), "cpu_model": cpu_model(), "vector_isa": vector_isa(),
            "platform": platform.platform(), "machine": platform.machine(), "python": platform.python_version(),
            "jax": metadata.version("jax"), "jaxlib": metadata.version("jaxlib"), "load_average": os.getloadavg()[0]}
