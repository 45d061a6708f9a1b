"""The centralized expert: roadmap -> CBS -> corridor QPs -> exact validation, with retries.

Where CBS finds no plan within its limits (bounds, time, nodes), prioritized planning
(:func:`~ldh_jax.expert.cbs.prioritized`) gets ``prioritized_time_limit`` seconds more.

Each discrete step becomes ``step_time`` seconds of continuous motion. When a refinement
QP is infeasible or the validator rejects the result, the steps are stretched in time by
``stretch`` (slower motion is easier to fit into the same corridors) and the QP tolerance
is tightened tenfold (down to 1e-6), up to ``max_retries`` times. When no stretch
validates, the stretches are tried again with roomier corridors: they keep the clearance
``eps`` only where it leaves a robot ``shrunk_room`` to move in, and half the room
elsewhere (two robots side by side on parallel diagonals, 0.354 m apart, get 2.6 cm each
instead of 0.2 cm). A map whose plan never validates is *dropped* with the reason.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ldh_jax.exact.validator import validate
from ldh_jax.expert.cbs import SearchFailed, cbs, prioritized
from ldh_jax.expert.refine import RefineConfig, RefineFailed, refine
from ldh_jax.expert.roadmap import Unreachable, build_roadmap
from ldh_jax.instances.problem import Instance
from ldh_jax.instances.solution import Solution

KEPT = "kept"
DROPPED = "dropped"


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    spacing: float = 0.5  # roadmap grid step [m]
    finer_grids: int = 2  # where no path exists on the grid, halve its step up to this many times (0.25, 0.125 m)
    node_margin: float = 0.02  # roadmap clearance beyond the robot radius [m]
    conflict_gap: float = 0.06  # d_safe = 2 r_max + conflict_gap [m]
    suboptimality: tuple[float, ...] = (1.5, 2.0, 3.0)  # focal bounds w tried in turn (1 = optimal CBS)
    cbs_time_limit: float = 20.0  # seconds of discrete search per map, shared by the bounds
    cbs_max_nodes: int = 1000  # CBS high-level expansions per bound
    prioritized_time_limit: float = 10.0  # seconds of prioritized planning where CBS fails (0: none)
    step_time: float = 1.6  # seconds of motion per discrete step, before any stretch
    stretch: float = 1.3  # time-stretch factor per retry
    max_retries: int = 4
    shrunk_room: float | None = 0.05  # the second pass's RefineConfig.min_room [m] (None: no second pass)
    settle_steps: int = 1  # extra wait steps at the end, room to come to rest
    per_robot_end: bool = True  # each robot's QP ends at its own arrival (then it parks), not the last robot's
    refine: RefineConfig = RefineConfig()


@dataclasses.dataclass(frozen=True)
class ExpertResult:
    status: str  # "kept" or "dropped"
    reason: str  # why dropped (empty when kept)
    retries: int  # refinement attempts beyond the first
    solution: Solution | None  # the validated joint plan (None when dropped)
    seconds: float  # wall time for this map
    cbs_seconds: float = 0.0
    makespan_steps: int = 0  # discrete steps of the plan (without settle steps)
    arrivals: tuple[int, ...] = ()  # per robot: the Euler step at which it comes to rest on its goal

    @property
    def kept(self) -> bool:
        return self.status == KEPT


def _segments(rm, paths: list[list[int]], settle: int) -> tuple[np.ndarray, np.ndarray]:
    k = max(len(p) for p in paths) - 1 + settle
    nodes = np.array([list(p) + [p[-1]] * (k + 1 - len(p)) for p in paths])  # [N, K+1]
    pos = rm.positions[nodes]
    return pos[:, :-1], pos[:, 1:]


def conflict_distance(instance: Instance, config: ExpertConfig) -> float:
    """The roadmap's conflict distance d_safe: ``2 r_max + conflict_gap``, shrunk where starts or goals lie
    closer (robots placed that close would conflict from their first step), down to just over ``2 r_max``.

    The discs of a valid instance are apart, so the expert takes every one; the refinement keeps each pair
    ``r_i + r_j`` apart with the room that remains (less of it for robots placed close together).
    """
    two_r = 2 * float(np.max(instance.radius))
    d_safe = two_r + config.conflict_gap
    n = instance.num_robots
    if n > 1:
        for states in (instance.starts, instance.goals):
            gap = np.linalg.norm(states[:, None, :2] - states[None, :, :2], axis=-1) + np.eye(n) * 1e9
            d_safe = min(d_safe, float(np.min(gap)) - MIN_CONFLICT_ROOM)
    return max(d_safe, two_r + MIN_CONFLICT_ROOM)


MIN_CONFLICT_ROOM = 1e-3  # d_safe stays this far above 2 r_max, and this far below the closest start or goal pair [m]


def _discrete(rm, config: ExpertConfig, t0: float) -> tuple[list | None, str]:
    """CBS on the roadmap under each focal bound in turn (a looser one finds some plan much faster on crowded
    maps): the paths, or None and why the last bound failed (``unreachable``: no bound can help)."""
    reason = ""
    for k, w in enumerate(config.suboptimality):
        budget = (config.cbs_time_limit - (time.perf_counter() - t0)) / (len(config.suboptimality) - k)
        try:
            return cbs(rm, w, budget, config.cbs_max_nodes), ""
        except SearchFailed as e:
            reason = e.reason
            if reason == "unreachable":
                break
    return None, reason


def solve_expert(instance: Instance, config: ExpertConfig = ExpertConfig()) -> ExpertResult:
    """Plan, refine and validate one instance. Never raises on a hard map: it drops it."""
    t0 = time.perf_counter()
    d_safe = conflict_distance(instance, config)

    def dropped(reason, retries=0, cbs_s=0.0, steps=0):
        return ExpertResult(DROPPED, reason, retries, None, time.perf_counter() - t0, cbs_s, steps)

    # A passage narrower than the grid's step can hold no grid node with the robot's clearance (db-CBS's random
    # boxes leave many): where the grid joins no start to its goal, a finer grid is tried.
    for k in range(config.finer_grids + 1):
        spacing = config.spacing * 0.5**k
        try:
            rm = build_roadmap(instance, spacing, config.node_margin, d_safe)
        except Unreachable:
            reason = "unreachable"
            continue
        except ValueError:
            reason = "roadmap_disconnected"
            continue
        paths, reason = _discrete(rm, config, t0)
        if reason != "unreachable":
            break
    if reason in ("roadmap_disconnected", "unreachable"):
        return dropped(reason, cbs_s=time.perf_counter() - t0)
    discrete = "cbs"
    if paths is None and reason != "unreachable" and config.prioritized_time_limit > 0:
        try:
            paths, discrete = prioritized(rm, config.prioritized_time_limit), "prioritized"
        except SearchFailed as e:
            reason = f"{reason}+{e.reason}"
    if paths is None:
        return dropped(reason, cbs_s=time.perf_counter() - t0)
    cbs_s = time.perf_counter() - t0
    steps = max(len(p) for p in paths) - 1
    seg0, seg1 = _segments(rm, paths, config.settle_steps)
    ends = np.array([len(p) - 1 + config.settle_steps for p in paths]) if config.per_robot_end else None

    passes = [config.refine]
    if config.shrunk_room is not None and config.shrunk_room > config.refine.min_room:
        passes.append(dataclasses.replace(config.refine, min_room=config.shrunk_room))
    reason, retries = "", -1
    for base in passes:
        for attempt in range(config.max_retries + 1):
            retries += 1
            # A finer grid's shorter steps take proportionally less time: the same speed.
            step_time = config.step_time * (spacing / config.spacing) * config.stretch**attempt
            n_sub = max(1, int(round(step_time / base.dt)))
            rcfg = dataclasses.replace(base, osqp_eps=max(1e-6, base.osqp_eps * 0.1**attempt))
            try:
                states, actions, durations, arrivals = refine(seg0, seg1, instance, n_sub, rcfg, ends)
            except RefineFailed as e:
                reason = e.reason
                if e.reason.startswith("corridor"):
                    # Segments closer than r: neither time nor the kept clearance can help.
                    return dropped(reason, 0, cbs_s, steps)
                continue
            meta = {"planner": "expert", "variant": "EXPERT", "step_time": n_sub * base.dt, "dt": base.dt,
                    "retries": retries, "makespan_steps": steps}
            if base.min_room:
                meta["min_room"] = base.min_room
            if discrete != "cbs":
                meta["discrete"] = discrete
            if spacing != config.spacing:
                meta["spacing"] = spacing
            sol = Solution.from_joint(states, actions, durations, meta=meta)
            report = validate(instance, sol)
            if report.valid:
                return ExpertResult(KEPT, "", retries, sol, time.perf_counter() - t0, cbs_s, steps,
                                    tuple(int(a) for a in arrivals))
            reason = "invalid: " + report.errors[0]
    return dropped(reason, retries, cbs_s, steps)
