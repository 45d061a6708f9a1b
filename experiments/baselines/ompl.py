"""OMPL peer baselines: ``ompl.control`` RRT and SST on our instances, robot model, goal set and checker.

``python -m experiments.baselines.ompl MAPS... --planner rrt|sst --time-limit S --out DIR`` plans
each instance file with OMPL, validates every path with :func:`ldh_jax.exact.validator.validate`, and writes
``DIR/solutions/<map>.yaml`` and ``DIR/results.csv`` (our columns plus ``propagations_per_s``).

The joint problem, in OMPL's roles (N robots, state rows ``[x, y, vx, vy]``):

* state space R^{4N}: each robot's position box keeps its disc inside the workspace; its
  velocity box is [-v_max, v_max]^2 (the norm bound is left to the validity checker);
* control space R^{2N}: the box [-a_max, a_max]^2 per robot. OMPL's bounds are boxes, so the
  propagator *clips* each robot's control to ||a|| <= a_max (a sample outside the disc lands
  on its rim). Solution files carry the clipped controls;
* propagator: our Euler model (p' = p + v dt, v' = v + a dt) at ``STEP`` = 0.1 s, with
  control durations of 1-7 steps;
* validity checker: numpy and exact. Under Euler, the step that leaves a state moves each
  robot along p -> p + v * STEP, a segment the state alone fixes. Checking that outgoing
  segment exactly (segment-to-box distance, closest approach of each pair) at every state
  OMPL visits covers every edge of every path. It is stricter than ours only at a path's last
  state, whose outgoing segment is never travelled, and by ``CLEARANCE_EPS``;
* goal: our joint goal set sum_i ||x^i - g^i||^2 <= goal_threshold, i.e. a GoalState with
  threshold sqrt(goal_threshold) on the R^{4N} Euclidean distance; goal bias 0.3 as ours.

Both planners stop at their first exact solution (SST's cost threshold is +inf), so
``wall_time`` is the time to a first solution, as for our RRT. Everything else is OMPL's
default (SST's selection and pruning radii, the Euclidean metric, one control sample per
RRT extension), as a user of the library would run it.

Bindings: ``ompl==1.7.0`` (Py++). The nanobind wheels 2.0.0/2.0.1 cannot construct
``control.SST`` from Python ("no constructor defined"), so they are refused with the hint.
The 1.7.0 bindings crash in their destructors at interpreter exit, so ompl is imported only
in worker processes, one per map, which end with ``os._exit`` once the result is sent.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import math
import multiprocessing as mp
import multiprocessing.connection
import os
import sys
import time
from typing import Callable, Sequence

import numpy as np

from ldh_jax.core.errors import InputError, cli_main
from ldh_jax.instances.problem import Instance, load_instance
from ldh_jax.exact.reference import clip_norm, closest_approach, euler_step, segment_box_distance
from ldh_jax.instances.results import write_results
from ldh_jax.instances.solution import Solution, save_solution
from ldh_jax.exact.validator import validate

STEP = 0.1  # s: OMPL's propagation step, the time grid of the written solutions
MIN_STEPS, MAX_STEPS = 1, 7  # control durations, in steps
GOAL_BIAS = 0.3  # as our planner's mu
# Extra clearance [m] the checker demands, so the validator's float32 clearances of a path
# that grazes a box or another robot still come out >= 0.
CLEARANCE_EPS = 1e-4
OMPL_VERSION = "1.7.0"  # the pin of the ``baselines`` extra
PLANNERS = {"rrt": "OMPL-RRT", "sst": "OMPL-SST"}  # --planner -> results variant
HINT = "OMPL baselines need the extra: pip install -e .[baselines]"
# Slack on a worker beyond its time limit (imports, setup, validation) before it is killed.
WORKER_GRACE_S = 120.0


class MissingExtra(ImportError):
    """The ``baselines`` extra (ompl==1.7.0) is not installed; ``str()`` is the one-line hint."""


# ---------------------------------------------------------------------------------------------
# The checker: pure numpy, no OMPL. The model and the exact geometry are the float64
# reference validator's (ldh_jax.exact.reference), so the baseline checks what the validator checks.


@dataclasses.dataclass(frozen=True)
class Checker:
    """Exact validity of a joint state together with its outgoing Euler step (see module doc)."""

    box_lo: np.ndarray  # [M, 2]
    box_hi: np.ndarray  # [M, 2]
    pos_lo: np.ndarray  # [N, 2] lowest centre that keeps the disc inside the workspace
    pos_hi: np.ndarray  # [N, 2]
    radius: np.ndarray  # [N]
    max_velocity: np.ndarray  # [N]
    step: float  # s
    eps: float  # m, extra clearance
    pair_i: np.ndarray  # [P] robot pairs i < j
    pair_j: np.ndarray  # [P]

    @classmethod
    def for_instance(cls, inst: Instance, step: float = STEP, eps: float = CLEARANCE_EPS) -> "Checker":
        r = inst.radius[:, None]
        pi, pj = np.triu_indices(inst.num_robots, 1)
        return cls(inst.box_lo, inst.box_hi, inst.workspace_min + r, inst.workspace_max - r, inst.radius,
                   inst.max_velocity, step, eps, pi, pj)

    def __call__(self, x: np.ndarray) -> bool:
        """x [N, 4]: speeds within bounds, discs inside the workspace, and the segment each disc
        sweeps in the next step (p -> p + v * step) clear of every box and every other disc."""
        p, v = x[:, :2], x[:, 2:]
        if np.any(np.sum(v * v, axis=1) > self.max_velocity**2):
            return False
        if np.any(p < self.pos_lo) or np.any(p > self.pos_hi):
            return False
        p1 = p + v * self.step
        need = self.radius + self.eps  # [N]
        if len(self.box_lo):
            # Prefilter by the distance from each segment's bounding box (a lower bound on the
            # exact distance); only the near (robot, box) pairs get the exact test.
            seg_lo, seg_hi = np.minimum(p, p1), np.maximum(p, p1)
            gap = np.maximum(np.maximum(self.box_lo[None] - seg_hi[:, None], seg_lo[:, None] - self.box_hi[None]), 0.0)
            near_i, near_m = np.nonzero(np.sum(gap * gap, axis=-1) < need[:, None] ** 2)  # [N, M] -> pairs
            if len(near_i):
                dist = segment_box_distance(p[near_i], p1[near_i], self.box_lo[near_m], self.box_hi[near_m])
                if np.any(dist < need[near_i]):
                    return False
        if len(self.pair_i):
            i, j = self.pair_i, self.pair_j
            dist = closest_approach(p[i], p1[i], p[j], p1[j])
            if np.any(dist < self.radius[i] + self.radius[j] + self.eps):
                return False
        return True


def expand_path(start: np.ndarray, controls: np.ndarray, steps: np.ndarray, max_acceleration: np.ndarray,
                step: float = STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OMPL's path (controls [C, N, 2] held for steps [C] propagation steps) on our time grid.

    Returns states [K+1, N, 4], clipped actions [K, N, 2] and durations [K] (all ``step``),
    with K = sum(steps), re-propagated from ``start`` [N, 4] with the propagator's own model.
    """
    actions = np.repeat(np.stack([clip_norm(u, max_acceleration) for u in controls]), steps, axis=0)
    states = [np.asarray(start, np.float64)]
    for u in actions:
        states.append(euler_step(states[-1], u, step))
    return np.stack(states), actions, np.full(len(actions), step)


# ---------------------------------------------------------------------------------------------
# The OMPL side: imported only inside worker processes.


def require_ompl() -> str:
    """Return the installed ompl version, or raise :class:`MissingExtra` with the hint.

    Reads package metadata only: importing the 1.7.0 bindings in a process makes it crash at
    exit, so the parent process never imports them.
    """
    try:
        version = importlib.metadata.version("ompl")
    except importlib.metadata.PackageNotFoundError:
        raise MissingExtra(HINT) from None
    if version != OMPL_VERSION:
        raise MissingExtra(f"ompl {version} is installed, but control.SST needs the Py++ bindings of "
                           f"ompl=={OMPL_VERSION}; {HINT}")
    return version


def _load_bindings():
    try:
        from ompl import base as ob, control as oc, util as ou
    except ImportError:
        raise MissingExtra(HINT) from None
    if not hasattr(ob, "StateValidityCheckerFn"):  # the nanobind 2.x bindings
        raise MissingExtra(f"these ompl bindings lack control.SST; {HINT}")
    return ob, oc, ou


def ompl_seed(seed: int) -> int:
    """OMPL's seed for our seed: OMPL ignores 0 (and replaces it by 1), so shift by one."""
    return seed + 1


def _state_bounds(ob, inst: Instance):
    n = inst.num_robots
    lo = np.concatenate([inst.workspace_min + inst.radius[:, None], -inst.max_velocity[:, None].repeat(2, 1)], axis=1)
    hi = np.concatenate([inst.workspace_max - inst.radius[:, None], inst.max_velocity[:, None].repeat(2, 1)], axis=1)
    bounds = ob.RealVectorBounds(4 * n)
    for k, (a, b) in enumerate(zip(lo.reshape(-1).tolist(), hi.reshape(-1).tolist())):
        bounds.setLow(k, a)
        bounds.setHigh(k, b)
    return bounds


def _control_bounds(ob, inst: Instance):
    amax = np.repeat(inst.max_acceleration, 2)  # [2N]
    bounds = ob.RealVectorBounds(len(amax))
    for k, a in enumerate(amax.tolist()):
        bounds.setLow(k, -a)
        bounds.setHigh(k, a)
    return bounds


def plan_ompl(inst: Instance, planner: str = "rrt", time_limit: float = 30.0, seed: int = 0,
              step: float = STEP) -> tuple[Solution | None, dict]:
    """Plan one instance with OMPL's control RRT or SST; return (validated solution or None, row).

    The solution is the exact path (``success: true``), or OMPL's approximate path marked
    ``success: false`` when the time limit ran out; None when there is none or it fails the
    validator (the row's ``reason`` says why). Imports ompl in this process, whose bindings
    crash at interpreter exit, and seeds OMPL's process-global RNG, which takes effect only
    before the first planner exists: call it once per worker process that ends with
    ``os._exit`` (as :func:`run_baseline` does).
    """
    if planner not in PLANNERS:
        raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {planner!r}")
    ob, oc, ou = _load_bindings()
    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(ompl_seed(seed))  # before any planner or sampler exists
    n, dim = inst.num_robots, 4 * inst.num_robots
    row = {"map": inst.name, "n_robots": n, "variant": PLANNERS[planner], "planner": "ompl", "seed": seed,
           "success": False, "reason": "", "iterations": "", "nodes": 0, "wall_time": 0.0, "cost": "",
           "makespan": "", "solution": "", "propagations_per_s": 0.0}

    space = ob.RealVectorStateSpace(dim)
    space.setBounds(_state_bounds(ob, inst))
    cspace = oc.RealVectorControlSpace(space, 2 * n)
    cspace.setBounds(_control_bounds(ob, inst))
    si = oc.SpaceInformation(space, cspace)

    check = Checker.for_instance(inst, step)
    amax = inst.max_acceleration
    sidx, cidx = range(dim), range(2 * n)
    propagations = [0]

    def read(s, idx) -> np.ndarray:
        return np.array([s[k] for k in idx])

    def is_valid(state) -> bool:
        return bool(check(read(state, sidx).reshape(n, 4)))

    def propagate(start, control, duration, result) -> None:
        # One Euler step: propagateWhileValid, which every control planner extends with, calls
        # this once per propagation step (duration == step) and checks each state it yields.
        propagations[0] += 1
        u = clip_norm(read(control, cidx).reshape(n, 2), amax)
        x = euler_step(read(start, sidx).reshape(n, 4), u, duration)
        for k, val in enumerate(x.reshape(-1).tolist()):
            result[k] = val

    si.setStateValidityChecker(ob.StateValidityCheckerFn(is_valid))
    si.setStatePropagator(oc.StatePropagatorFn(propagate))
    si.setPropagationStepSize(step)
    si.setMinMaxControlDuration(MIN_STEPS, MAX_STEPS)

    ss = oc.SimpleSetup(si)
    start, goal = ob.State(space), ob.State(space)
    for k, (a, b) in enumerate(zip(inst.starts.reshape(-1).tolist(), inst.goals.reshape(-1).tolist())):
        start[k], goal[k] = a, b
    ss.setStartAndGoalStates(start, goal, math.sqrt(inst.goal_threshold))
    # Stop at the first exact solution: any cost "satisfies" an infinite threshold.
    objective = ob.PathLengthOptimizationObjective(si)
    objective.setCostThreshold(ob.Cost(math.inf))
    ss.setOptimizationObjective(objective)
    algo = oc.RRT(si) if planner == "rrt" else oc.SST(si)
    algo.setGoalBias(GOAL_BIAS)
    ss.setPlanner(algo)
    ss.setup()

    t0 = time.perf_counter()
    status = ss.solve(float(time_limit))
    wall = time.perf_counter() - t0
    data = ob.PlannerData(si)
    algo.getPlannerData(data)
    exact = bool(ss.haveExactSolutionPath())
    row.update(nodes=int(data.numVertices()), wall_time=wall, propagations_per_s=propagations[0] / max(wall, 1e-9))
    if not ss.haveSolutionPath():
        row["reason"] = str(status) or "no solution"
        return None, row

    path = ss.getSolutionPath()
    controls = np.stack([read(path.getControl(c), cidx).reshape(n, 2) for c in range(path.getControlCount())])
    steps = np.array([round(path.getControlDuration(c) / step) for c in range(path.getControlCount())])
    states, actions, durations = expand_path(inst.starts, controls, steps, amax, step)
    meta = {"planner": "ompl", "variant": PLANNERS[planner], "seed": seed, "ompl_seed": ompl_seed(seed),
            "ompl_version": importlib.metadata.version("ompl"), "step": step, "time_limit": float(time_limit)}
    sol = Solution.from_joint(states, actions, durations, success=exact, meta=meta)
    report = validate(inst, sol)
    if not report.valid:
        row["reason"] = f"invalid: {report.errors[0]}"
        return None, row
    row.update(success=exact, reason="" if exact else "timeout")
    if exact:  # a partial path's cost stays in its file, out of the tables' cost column
        row.update(cost=sol.computed_cost, makespan=sol.makespan)
    return sol, row


# ---------------------------------------------------------------------------------------------
# Many maps, one fresh worker process each.


def _worker(conn, inst: Instance, planner: str, time_limit: float, seed: int) -> None:
    try:
        conn.send(("ok", plan_ompl(inst, planner, time_limit, seed)))
    except BaseException as err:  # noqa: BLE001 - reported as the map's failure reason
        conn.send(("error", f"{type(err).__name__}: {err}"))
    finally:
        conn.close()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)  # skip the bindings' destructors, which crash at interpreter exit


def _failed_row(inst: Instance, planner: str, seed: int, reason: str) -> dict:
    return {"map": inst.name, "n_robots": inst.num_robots, "variant": PLANNERS[planner], "planner": "ompl",
            "seed": seed, "success": False, "reason": reason, "iterations": "", "nodes": 0, "wall_time": "",
            "cost": "", "makespan": "", "solution": "", "propagations_per_s": ""}


def plan_many(instances: Sequence[Instance], planner: str, time_limit: float, seed: int, workers: int,
              on_result: Callable[[int, Solution | None, dict], None] | None = None) -> list[tuple[Solution | None, dict]]:
    """Plan each instance in its own spawned process, ``workers`` at a time; results in input order.

    A fresh process per map makes a map's result independent of the others (OMPL's seed is
    process-global) and lets each worker end with ``os._exit``.
    """
    ctx = mp.get_context("spawn")
    out: list = [None] * len(instances)
    pending = list(range(len(instances)))[::-1]
    running: dict = {}  # connection -> (index, process, deadline)

    def finish(k: int, result) -> None:
        out[k] = result
        if on_result:
            on_result(k, *result)

    while pending or running:
        while pending and len(running) < max(1, workers):
            k = pending.pop()
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_worker, args=(send, instances[k], planner, time_limit, seed), daemon=True)
            proc.start()
            send.close()
            running[recv] = (k, proc, time.monotonic() + time_limit + WORKER_GRACE_S)
        for conn in mp.connection.wait(list(running), timeout=1.0):
            k, proc, _ = running.pop(conn)
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                kind, payload = "error", "worker crashed before sending a result"
            conn.close()
            proc.join(timeout=10)
            inst = instances[k]
            finish(k, payload if kind == "ok" else (None, _failed_row(inst, planner, seed, payload)))
        now = time.monotonic()
        for conn, (k, proc, deadline) in list(running.items()):
            if now > deadline:
                proc.kill()
                proc.join()
                conn.close()
                del running[conn]
                finish(k, (None, _failed_row(instances[k], planner, seed, "worker hung past its time limit")))
    return out


def run_baseline(paths: Sequence[str], planner: str = "rrt", time_limit: float = 30.0, out_dir: str = "ompl_out",
                 workers: int | None = None, seed: int = 0) -> list[dict]:
    """Run an OMPL planner on instance files; write solutions and results.csv; return the rows.

    Raises :class:`MissingExtra` without ompl==1.7.0 and :class:`InputError` on a bad file
    (all files are read before any planning starts).
    """
    require_ompl()
    if planner not in PLANNERS:
        raise InputError(None, "--planner", f"must be one of {', '.join(sorted(PLANNERS))}, got {planner!r}")
    if not time_limit > 0:
        raise InputError(None, "--time-limit", f"must be positive, got {time_limit}")
    instances = [load_instance(p) for p in paths]
    names = [inst.name for inst in instances]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(None, "MAPS", f"two maps share the name {dup!r}; their solution files would collide")
    workers = workers or os.cpu_count() or 1

    def write(k: int, sol: Solution | None, row: dict) -> None:
        if sol is not None:
            rel = os.path.join("solutions", f"{instances[k].name}.yaml")
            save_solution(sol, os.path.join(out_dir, rel))
            row["solution"] = rel
        print(f"{row['variant']} {row['map']}: " + (f"solved in {row['wall_time']:.2f}s, cost {row['cost']:.3f}, "
              f"{row['nodes']} nodes" if row["success"] else f"unsolved ({row['reason']})"), flush=True)

    results = plan_many(instances, planner, time_limit, seed, workers, on_result=write)
    rows = [row for _, row in results]
    write_results(os.path.join(out_dir, "results.csv"), rows)
    return rows


@cli_main(MissingExtra)
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.baselines.ompl", description=__doc__.split("\n")[0])
    ap.add_argument("maps", nargs="+", help="instance files (db-CBS YAML)")
    ap.add_argument("--planner", choices=sorted(PLANNERS), default="rrt", help="OMPL planner")
    ap.add_argument("--time-limit", type=float, default=30.0, help="seconds per map (default 30)")
    ap.add_argument("--out", metavar="DIR", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=0, help="OMPL's RNG seed")
    ap.add_argument("--workers", type=int, default=None, help="parallel worker processes (default: one per core)")
    args = ap.parse_args(argv)
    rows = run_baseline(args.maps, args.planner, args.time_limit, args.out, args.workers, args.seed)
    solved = sum(bool(r["success"]) for r in rows)
    print(f"{PLANNERS[args.planner]}: solved {solved}/{len(rows)} maps; results in {os.path.join(args.out, 'results.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
