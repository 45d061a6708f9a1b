"""Reference validator: float64 NumPy, closed form, sharing no code with the JAX kernels.

:func:`ldh_jax.exact.validator.validate` runs this beside the jitted float32 checks of
:mod:`ldh_jax.exact.geometry` and :mod:`ldh_jax.exact.dynamics`, so a bug in a kernel that the planner
and the JAX validator share cannot pass a plan alone. It reads only the host-side data
(:class:`ldh_jax.instances.problem.Instance`, :class:`ldh_jax.instances.solution.Solution`) and re-derives
everything else: time grid, positions, clearances, cost.

Motion model, as the solution format defines it: robot i is at its stored state at its own
node times ``t_k = sum(durations[:k])``; within its edge k it moves linearly with the old
velocity, ``p(t) = p_k + v_k (t - t_k)``; after its last node it stays parked there. On the
union of all robots' node times every robot moves linearly (or not at all) within each
interval, so each check below is exact along the whole interval:

* ``obstacles``: the distance from a segment to an axis-aligned box is 0 when they meet
  (slab clipping); otherwise it is attained at a vertex of one of the two convex sets, so it
  is the least of the end points' distances to the box and the box corners' distances to
  the segment;
* ``pairs``: two robots' relative motion is linear, so their distance is the square root
  of a convex quadratic in time, minimised in closed form;
* ``workspace``: the disc stays inside a box, a convex set, iff both end points do.

The other checks are per node or per edge: ``start``, ``euler`` (each stored state is the
Euler step of the previous one), ``acceleration`` and ``speed`` (norm bounds), ``goal``
(joint or per-robot goal mode; not checked for a ``success: false`` partial plan) and
``cost`` (the reported cost against sum_i sum_k ||u_k^i||^2 dt_k). Tolerances are the JAX
validator's, declared again here.

Shapes: ``T`` intervals of the union grid, ``N`` robots, ``M`` boxes.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ldh_jax.instances.problem import Instance
from ldh_jax.instances.solution import RobotTrajectory, Solution

START_TOL = 1e-4  # m and m/s: start states must match the instance
DYNAMICS_TOL = 1e-4  # absolute, per state component: stored states vs. the Euler step
BOUND_RTOL = 1e-5  # relative slack on the speed and acceleration bounds
COST_RTOL = 1e-3  # reported cost vs. recomputed, relative to max(1, cost)
GOAL_ATOL = 1e-6  # on the squared goal distance

CHECKS = ("robot_count", "start", "euler", "acceleration", "speed", "workspace", "obstacles", "pairs", "goal",
          "cost")

# Segment-box distances are computed in slices of about this many (interval, robot, box)
# triples, so that long plans on cluttered maps stay within a few MB.
_CHUNK = 1 << 16


@dataclasses.dataclass(frozen=True)
class Check:
    ok: bool
    detail: str = ""  # the first violation ("" when ok)


@dataclasses.dataclass(frozen=True)
class ReferenceReport:
    checks: dict  # name (one of CHECKS) -> Check; only the checks that ran
    success_flag: bool  # the file's success field
    cost: float  # recomputed
    min_pair_distance: float  # least distance of two robot centres [m] (inf for N = 1)
    min_obstacle_clearance: float  # least disc-to-box gap [m] (inf without boxes)
    min_wall_clearance: float  # least disc-to-wall gap [m]
    max_speed: float
    max_acceleration: float
    duration: float  # makespan [s]

    @property
    def valid(self) -> bool:
        return all(c.ok for c in self.checks.values())

    @property
    def failed(self) -> tuple[str, ...]:
        return tuple(name for name, c in self.checks.items() if not c.ok)

    def summary(self) -> str:
        figs = (f"cost={self.cost:.4f} min_pair_distance={self.min_pair_distance:.4f}m "
                f"min_obstacle_clearance={self.min_obstacle_clearance:.4f}m min_wall_clearance={self.min_wall_clearance:.4f}m")
        if not self.valid:
            first = self.failed[0]
            return f"INVALID: {self.checks[first].detail} (failed: {', '.join(self.failed)}); {figs}"
        return f"{'VALID' if self.success_flag else 'PARTIAL'}: {figs}"


# ---------------------------------------------------------------------------------------------
# The robot model in float64 (also the OMPL baseline's propagator), batched over robots.


def euler_step(x: np.ndarray, u: np.ndarray, dt) -> np.ndarray:
    """Euler step: x [..., 4], u [..., 2], dt seconds ([] or [...]) -> [..., 4]."""
    dt = np.asarray(dt, np.float64)[..., None] if np.ndim(dt) else dt
    return np.concatenate([x[..., :2] + x[..., 2:] * dt, x[..., 2:] + u * dt], axis=-1)


def clip_norm(u: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Scale rows of u [N, 2] so that ||u_i|| <= bound_i ([N])."""
    n = _norm(u)
    return u * np.minimum(1.0, bound / np.maximum(n, 1e-12))[..., None]


# ---------------------------------------------------------------------------------------------
# Closed-form geometry, batched over leading axes [...].


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(v * v, axis=-1))


def point_box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance from points p [..., 2] to boxes [lo, hi] ([..., 2] each); 0 inside."""
    return _norm(np.maximum(np.maximum(lo - p, p - hi), 0.0))


def point_segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points q [..., 2] to segments a -> b ([..., 2] each)."""
    ab = b - a
    length2 = np.sum(ab * ab, axis=-1)
    proj = np.sum((q - a) * ab, axis=-1)
    s = np.clip(np.divide(proj, length2, out=np.zeros_like(proj), where=length2 > 0), 0.0, 1.0)
    return _norm(q - (a + s[..., None] * ab))


def segment_meets_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether segments a -> b meet boxes [lo, hi] (closed sets); all [..., 2] -> [...] bool.

    Slab clipping: the segment's parameter interval inside each axis' slab, intersected
    with [0, 1], must be non-empty.
    """
    d = b - a
    moving = d != 0.0
    safe = np.where(moving, d, 1.0)
    t_lo, t_hi = (lo - a) / safe, (hi - a) / safe
    inside = (a >= lo) & (a <= hi)  # an axis the segment does not move along: all or nothing
    enter = np.where(moving, np.minimum(t_lo, t_hi), np.where(inside, -np.inf, np.inf))
    leave = np.where(moving, np.maximum(t_lo, t_hi), np.where(inside, np.inf, -np.inf))
    return np.maximum(np.max(enter, axis=-1), 0.0) <= np.minimum(np.min(leave, axis=-1), 1.0)


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact distance from segments a -> b to boxes [lo, hi]; all [..., 2] (broadcast) -> [...]."""
    a, b, lo, hi = np.broadcast_arrays(a, b, lo, hi)
    corners = np.stack([lo, np.stack([lo[..., 0], hi[..., 1]], -1), np.stack([hi[..., 0], lo[..., 1]], -1), hi],
                       axis=-2)  # [..., 4, 2]
    to_corners = np.min(point_segment_distance(corners, a[..., None, :], b[..., None, :]), axis=-1)
    apart = np.minimum(np.minimum(point_box_distance(a, lo, hi), point_box_distance(b, lo, hi)), to_corners)
    return np.where(segment_meets_box(a, b, lo, hi), 0.0, apart)


def closest_approach(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Least distance of two points moving linearly over one interval (a0 -> a1, b0 -> b1).

    Their offset is q(s) = q0 + s w, s in [0, 1]; |q(s)|^2 is a convex quadratic whose
    minimiser over [0, 1] is one of s = 0, s = 1 and its vertex -q0.w / w.w.
    """
    q0 = a0 - b0
    w = (a1 - a0) - (b1 - b0)
    ww = np.sum(w * w, axis=-1)
    qw = np.sum(q0 * w, axis=-1)
    vertex = np.clip(np.divide(-qw, ww, out=np.zeros_like(qw), where=ww > 0), 0.0, 1.0)
    cands = np.stack([np.zeros_like(vertex), np.ones_like(vertex), vertex], axis=-1)  # [..., 3]
    return np.min(_norm(q0[..., None, :] + cands[..., None] * w[..., None, :]), axis=-1)


# ---------------------------------------------------------------------------------------------
# The time grid and each robot's segment per interval.


def _node_times(traj: RobotTrajectory) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.asarray(traj.durations, np.float64))])


def union_grid(sol: Solution) -> np.ndarray:
    """Sorted union of every robot's node times [G] (G >= 1)."""
    return np.unique(np.concatenate([_node_times(r) for r in sol.robots]))


def interval_segments(traj: RobotTrajectory, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One robot's straight segment over each interval [grid[j], grid[j+1]].

    Returns start [T, 2], end [T, 2] and the robot's own edge index [T] (its last edge once
    it is parked). An end point that is one of the robot's node times is its stored state;
    any other point is p_k + v_k (t - t_k) on its edge k.
    """
    t_nodes = _node_times(traj)
    states = np.asarray(traj.states, np.float64)
    num_edges = len(t_nodes) - 1
    t0, t1 = grid[:-1], grid[1:]
    if num_edges == 0:
        p = np.broadcast_to(states[0, :2], (len(t0), 2))
        return p.copy(), p.copy(), np.zeros(len(t0), int)
    k = np.clip(np.searchsorted(t_nodes, 0.5 * (t0 + t1), side="right") - 1, 0, num_edges - 1)
    parked = t0 >= t_nodes[-1]

    def at(t: np.ndarray, node: np.ndarray) -> np.ndarray:
        on_node = t == t_nodes[node]
        moved = states[k, :2] + states[k, 2:] * (t - t_nodes[k])[:, None]
        return np.where(on_node[:, None], states[node, :2], moved)

    start, end = at(t0, k), at(t1, k + 1)
    start[parked] = end[parked] = states[-1, :2]
    return start, end, k


# ---------------------------------------------------------------------------------------------
# The validator.


def validate(inst: Instance, sol: Solution) -> ReferenceReport:
    """Every check of the module doc on one solution; never raises on a bad plan."""
    n = inst.num_robots
    checks: dict[str, Check] = {}
    cost = float(sum(np.sum(np.sum(np.asarray(r.actions, np.float64) ** 2, axis=-1) * r.durations)
                     for r in sol.robots))
    duration = max(float(np.sum(r.durations)) for r in sol.robots)
    if len(sol.robots) != n:
        checks["robot_count"] = Check(False, f"solution has {len(sol.robots)} robots, instance has {n}")
        nan = float("nan")
        return ReferenceReport(checks, sol.success, cost, nan, nan, nan, nan, nan, duration)
    checks["robot_count"] = Check(True)

    per_robot = [_robot_checks(i, r, inst) for i, r in enumerate(sol.robots)]
    for name in ("start", "euler", "acceleration", "speed"):
        bad = [found[name] for found in per_robot if found[name]]
        checks[name] = Check(not bad, bad[0] if bad else "")
    max_speed = max(found["max_speed"] for found in per_robot)
    max_acc = max(found["max_acceleration"] for found in per_robot)

    grid = union_grid(sol)
    if len(grid) < 2:
        grid = np.array([grid[0], grid[0]])  # one zero-length interval: the starts alone
    segs = [interval_segments(r, grid) for r in sol.robots]
    a = np.stack([s[0] for s in segs], axis=1)  # [T, N, 2]
    b = np.stack([s[1] for s in segs], axis=1)
    edge = np.stack([s[2] for s in segs], axis=1)  # [T, N]
    radius = np.asarray(inst.radius, np.float64)

    def where_(t: int, i: int) -> str:
        return f"robot {i}, edge {edge[t, i]}"

    def between(t: int) -> str:
        return f" between t={grid[t]:.3f}s and t={grid[t + 1]:.3f}s"

    wall = np.minimum(np.minimum(a - inst.workspace_min, inst.workspace_max - a),
                      np.minimum(b - inst.workspace_min, inst.workspace_max - b)).min(axis=-1) - radius  # [T, N]
    hit = np.argwhere(wall < 0)
    checks["workspace"] = Check(not hit.size, "" if not hit.size else
                                f"{where_(*hit[0])}: disc leaves the workspace (clearance {wall[tuple(hit[0])]:.4f} m)"
                                + between(hit[0][0]))

    obstacle = _obstacle_clearance(a, b, inst) - radius  # [T, N]
    hit = np.argwhere(obstacle < 0)
    checks["obstacles"] = Check(not hit.size, "" if not hit.size else
                                f"{where_(*hit[0])}: disc hits an obstacle box (clearance "
                                f"{obstacle[tuple(hit[0])]:.4f} m)" + between(hit[0][0]))

    min_pair = np.inf
    if n > 1:
        i, j = np.triu_indices(n, 1)
        dist = closest_approach(a[:, i], b[:, i], a[:, j], b[:, j])  # [T, P]
        gap = dist - (radius[i] + radius[j])
        min_pair = float(dist.min())
        hit = np.argwhere(gap < 0)
        if hit.size:
            t, p = hit[0]
            checks["pairs"] = Check(False, f"{where_(t, i[p])}: collides with robot {j[p]} (gap {gap[t, p]:.4f} m)"
                                    + between(t))
    checks.setdefault("pairs", Check(True))

    finals = np.stack([np.asarray(r.states[-1], np.float64) for r in sol.robots])
    d2 = np.sum((finals - inst.goals) ** 2, axis=-1)
    detail = ""
    if sol.success and sol.goal_mode == "per_robot":
        miss = np.nonzero(d2 > inst.goal_radius + GOAL_ATOL)[0]
        if miss.size:
            detail = (f"robot {miss[0]}: final state misses its goal (||x-g||^2 = {d2[miss[0]]:.4f} > "
                      f"{inst.goal_radius:g})")
    elif sol.success and d2.sum() > inst.goal_radius * n + GOAL_ATOL:
        detail = f"final joint state misses the goal set (sum ||x-g||^2 = {d2.sum():.4f} > {inst.goal_radius * n:g})"
    checks["goal"] = Check(not detail, detail)

    off = sol.cost is not None and abs(sol.cost - cost) > COST_RTOL * max(1.0, abs(cost))
    checks["cost"] = Check(not off, f"reported cost {sol.cost:.6g} differs from the recomputed {cost:.6g}" if off else "")

    min_obs = float(obstacle.min()) if inst.num_obstacles else np.inf
    return ReferenceReport(checks, sol.success, cost, min_pair, min_obs, float(wall.min()), max_speed, max_acc,
                           duration)


def _robot_checks(i: int, traj: RobotTrajectory, inst: Instance) -> dict:
    """Start, Euler, acceleration and speed of one robot: the first violation of each ("" if none)."""
    x = np.asarray(traj.states, np.float64)
    u = np.asarray(traj.actions, np.float64)
    dt = np.asarray(traj.durations, np.float64)
    out = {"start": "", "euler": "", "acceleration": "", "speed": ""}
    if np.max(np.abs(x[0] - inst.starts[i])) > START_TOL:
        out["start"] = f"robot {i}: start {x[0].tolist()} does not match the instance start {inst.starts[i].tolist()}"
    acc = _norm(u) if len(u) else np.zeros(0)
    if len(u):
        off = np.max(np.abs(euler_step(x[:-1], u, dt) - x[1:]), axis=1)
        k = np.flatnonzero(off > DYNAMICS_TOL)
        if k.size:
            out["euler"] = f"robot {i}, edge {k[0]}: state does not follow the Euler model (off by {off[k[0]]:.3g})"
        k = np.flatnonzero(acc > inst.max_acceleration[i] * (1 + BOUND_RTOL))
        if k.size:
            out["acceleration"] = f"robot {i}, edge {k[0]}: acceleration {acc[k[0]]:.4f} exceeds {inst.max_acceleration[i]:g}"
    speed = _norm(x[:, 2:])
    k = np.flatnonzero(speed > inst.max_velocity[i] * (1 + BOUND_RTOL))
    if k.size:
        out["speed"] = f"robot {i}, state {k[0]}: speed {speed[k[0]]:.4f} exceeds {inst.max_velocity[i]:g}"
    out["max_speed"] = float(speed.max())
    out["max_acceleration"] = float(acc.max()) if acc.size else 0.0
    return out


def _obstacle_clearance(a: np.ndarray, b: np.ndarray, inst: Instance) -> np.ndarray:
    """Least distance [T, N] from each segment a -> b ([T, N, 2]) to any box; inf without boxes."""
    t, n = a.shape[:2]
    m = inst.num_obstacles
    out = np.full((t, n), np.inf)
    if m == 0:
        return out
    lo, hi = np.asarray(inst.box_lo, np.float64), np.asarray(inst.box_hi, np.float64)
    rows = max(1, _CHUNK // max(1, n * m))
    for s in range(0, t, rows):
        sa, sb = a[s:s + rows, :, None], b[s:s + rows, :, None]  # [t', N, 1, 2]
        out[s:s + rows] = segment_box_distance(sa, sb, lo, hi).min(axis=-1)
    return out
