"""The results table shared by every planner, expert and baseline: one CSV row per map run.

All writers use :data:`RESULT_FIELDS` (extra columns are appended after them), and write
through :func:`write_results`, which replaces the file atomically.
"""

from __future__ import annotations

import csv
import os
from typing import Iterable, Mapping

from ldh_jax.core.fileio import atomic_write_csv

RESULT_FIELDS = (
    "map",  # instance name (file stem)
    "n_robots",
    "variant",  # NONE / STEER / DISTANCE / BOTH / EXPERT / OMPL-RRT / ...
    "planner",  # joint / sequential / expert / ompl / rollout
    "seed",
    "success",  # 1 when a validated solution was found
    "reason",  # why not (timeout, max_iterations, collision, ...) or empty
    "iterations",  # expansions attempted for this map
    "map_seconds",  # this map's share of the machine [s]: per chunk, its time over the maps live in it (per device)
    "nodes",  # nodes in the tree (or the peer's vertex count)
    "wall_time",  # seconds from the batch start to the chunk where it finished (the batch's clock)
    "compile_seconds",  # compilation in its batch until it finished [s] (in wall_time, not in map_seconds)
    "cost",  # sum_i sum_k ||u_k^i||^2 dt_k
    "makespan",  # seconds
    "solution",  # path of the solution file, relative to the output directory
    "solution_iteration",  # the iteration (1, 2, ...) whose expansion reached the goal; empty when unsolved
    "first_rollout",  # how the first rollout from the start ended (solved, collision, timeout); empty without one
)


def write_results(path: str | os.PathLike, rows: Iterable[Mapping]) -> None:
    rows = list(rows)
    extra = sorted({k for r in rows for k in r} - set(RESULT_FIELDS))
    atomic_write_csv(path, ({k: _fmt(v) for k, v in r.items()} for r in rows), list(RESULT_FIELDS) + extra)


def read_results(path: str | os.PathLike) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _fmt(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return v
