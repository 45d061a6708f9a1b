"""Solution files in db-CBS result style, read and written atomically.

Layout (YAML)::

    success: true            # false marks the partial trajectory of an unsolved run
    goal_mode: joint         # or per_robot (each robot within its own goal radius)
    cost: 3.21               # sum_i sum_k ||u_k^i||^2 dt_k
    durations: [dt_0, ...]   # one time grid shared by all robots (joint-space plans)
    result:
      - {states: [[x, y, vx, vy], ...K+1 rows], actions: [[ax, ay], ...K rows]}
    meta: {planner: ..., variant: ..., seed: ...}   # free-form, optional

A robot may carry its own ``durations`` instead of the shared grid (sequential plans);
after its last state it stays parked there.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import yaml

from ldh_jax.core.errors import InputError
from ldh_jax.core.fileio import atomic_write_text, safe_dump_yaml, safe_load_yaml

GOAL_MODES = ("joint", "per_robot")


@dataclasses.dataclass(frozen=True)
class RobotTrajectory:
    states: np.ndarray  # [K+1, 4]
    actions: np.ndarray  # [K, 2]
    durations: np.ndarray  # [K] seconds

    @property
    def duration(self) -> float:
        return float(np.sum(self.durations))

    @property
    def cost(self) -> float:
        return float(np.sum(np.sum(self.actions**2, axis=-1) * self.durations))


@dataclasses.dataclass(frozen=True)
class Solution:
    robots: tuple[RobotTrajectory, ...]
    shared_grid: bool = True  # written with one top-level ``durations``
    goal_mode: str = "joint"
    success: bool = True
    cost: float | None = None  # as reported in the file (None: not given)
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def computed_cost(self) -> float:
        return float(sum(r.cost for r in self.robots))

    @property
    def makespan(self) -> float:
        return max(r.duration for r in self.robots)

    @classmethod
    def from_joint(cls, states, actions, durations, *, success=True, goal_mode="joint", meta=None) -> "Solution":
        """From a joint plan: states [K+1, N, 4], actions [K, N, 2], durations [K]."""
        states = np.asarray(states, np.float64)
        actions = np.asarray(actions, np.float64).reshape(-1, states.shape[1], 2)
        durations = np.asarray(durations, np.float64).reshape(-1)
        robots = tuple(
            RobotTrajectory(states[:, i], actions[:, i], durations) for i in range(states.shape[1])
        )
        sol = cls(robots, True, goal_mode, bool(success), None, dict(meta or {}))
        return dataclasses.replace(sol, cost=sol.computed_cost)


def positions_at(traj: RobotTrajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [T, 2] at each time, and the robot's own edge index there (parked after end)."""
    t_nodes = np.concatenate([[0.0], np.cumsum(traj.durations)])
    k = np.clip(np.searchsorted(t_nodes, times, side="right") - 1, 0, max(len(traj.durations) - 1, 0))
    if len(traj.durations) == 0:
        return np.repeat(traj.states[:1, :2], len(times), axis=0), np.zeros(len(times), int)
    tau = np.clip(times - t_nodes[k], 0.0, traj.durations[k])
    pos = traj.states[k, :2] + traj.states[k, 2:] * tau[:, None]
    after = times >= t_nodes[-1]
    pos[after] = traj.states[-1, :2]
    return pos, k


def _floats(rows: np.ndarray) -> list:
    # repr-exact floats, so a float32 plan written here reads back bit-identical.
    return np.asarray(rows, np.float64).tolist()


def solution_to_dict(sol: Solution) -> dict:
    out: dict[str, Any] = {
        "success": bool(sol.success),
        "goal_mode": sol.goal_mode,
        "cost": float(sol.computed_cost if sol.cost is None else sol.cost),
    }
    if sol.shared_grid:
        out["durations"] = _floats(sol.robots[0].durations)
    out["result"] = []
    for r in sol.robots:
        entry = {"states": _floats(r.states), "actions": _floats(r.actions)}
        if not sol.shared_grid:
            entry["durations"] = _floats(r.durations)
        out["result"].append(entry)
    if sol.meta:
        out["meta"] = sol.meta
    return out


def save_solution(sol: Solution, path: str | os.PathLike) -> None:
    atomic_write_text(path, safe_dump_yaml(solution_to_dict(sol)))


def _matrix(value: Any, cols: int, source: str, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, field, "expected a list of numeric rows") from None
    if cols == 0:
        if arr.ndim != 1:
            raise InputError(source, field, "expected a flat list of numbers")
    elif arr.size == 0:
        arr = arr.reshape(0, cols)
    elif arr.ndim != 2 or arr.shape[1] != cols:
        raise InputError(source, field, f"expected rows of {cols} numbers, got shape {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(source, field, "contains NaN or inf")
    return arr


def solution_from_dict(data: Any, source: str = "<dict>") -> Solution:
    if not isinstance(data, dict):
        raise InputError(source, None, "expected a mapping at the top level")
    if "result" not in data or not isinstance(data["result"], list) or not data["result"]:
        raise InputError(source, "result", "missing or empty list of robot trajectories")
    shared = data.get("durations")
    shared_arr = None if shared is None else _matrix(shared, 0, source, "durations")
    robots = []
    for i, entry in enumerate(data["result"]):
        f = f"result[{i}]"
        if not isinstance(entry, dict) or "states" not in entry:
            raise InputError(source, f + ".states", "missing field")
        states = _matrix(entry["states"], 4, source, f + ".states")
        actions = _matrix(entry.get("actions", []), 2, source, f + ".actions")
        if "durations" in entry:
            durs = _matrix(entry["durations"], 0, source, f + ".durations")
        elif shared_arr is not None:
            durs = shared_arr
        else:
            raise InputError(source, f + ".durations", "missing (no shared 'durations' either)")
        if len(states) != len(actions) + 1:
            raise InputError(source, f + ".states", f"expected {len(actions) + 1} rows for {len(actions)} actions, got {len(states)}")
        if len(durs) != len(actions):
            raise InputError(source, f + ".durations", f"expected {len(actions)} durations, got {len(durs)}")
        if np.any(durs <= 0):
            raise InputError(source, f + ".durations", "durations must be positive")
        robots.append(RobotTrajectory(states, actions, durs))
    mode = data.get("goal_mode", "joint")
    if mode not in GOAL_MODES:
        raise InputError(source, "goal_mode", f"unknown goal mode {mode!r} (known: {', '.join(GOAL_MODES)})")
    cost = data.get("cost")
    if cost is not None:
        try:
            cost = float(cost)
        except (TypeError, ValueError):
            raise InputError(source, "cost", f"expected a number, got {cost!r}") from None
        if not math.isfinite(cost):
            raise InputError(source, "cost", "is NaN or inf")
    success = data.get("success", True)
    if not isinstance(success, bool):
        raise InputError(source, "success", f"expected true or false, got {success!r}")
    meta = data.get("meta") or {}
    return Solution(tuple(robots), shared_arr is not None, mode, success, cost, dict(meta))


def load_solution(path: str | os.PathLike) -> Solution:
    path = os.fspath(path)
    try:
        with open(path) as fh:
            text = fh.read()
    except OSError as err:
        raise InputError(path, None, f"cannot read file ({err.strerror})") from None
    try:
        data = safe_load_yaml(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        raise InputError(path, f"line {mark.line + 1}" if mark else None, "malformed YAML") from None
    return solution_from_dict(data, source=path)
