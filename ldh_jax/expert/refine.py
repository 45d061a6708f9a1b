"""Continuous refinement of a discrete plan into Euler double-integrator trajectories (OSQP).

Every discrete step lasts ``n_sub`` Euler steps of a fixed ``dt`` for all robots, so the
robots stay synchronised: during step k (Euler nodes k·n_sub ... (k+1)·n_sub) robot i must
lie in its *safe corridor* C_ik, a convex polygon that contains its discrete segment:

* for every other robot j, the half-plane on i's side of the hyperplane that separates
  the two robots' step-k segments (normal along their closest points; the two half-planes
  are r_i + r_j apart, which the conflict distance d_safe > 2r leaves room for);
* for every box near the segment, the half-plane beyond it by r (the normal is the best of
  the sampled closest-point direction and the four face normals, or the exact closest-point
  direction where those leave less than ``eps``, offset by the box's support function, so
  it is exact whatever the approximation of the direction);
* the segment's bounding box grown by ``slack`` and shrunk to the walls by r; boxes and
  robots that cannot reach that bounding box are left out.

Every half-plane and wall keeps a clearance ``eps`` beyond r where the segment leaves that
much room, and half the room where it does not (:func:`keep_clear`): a start placed 2 cm
from a box, or two segments that CBS kept d_safe < 2r + 2 eps apart, still get a corridor
whenever the segments themselves clear by r (the cell-centre maps always leave eps).

Positions are linear in time between Euler nodes, so nodes inside convex corridors keep
the whole motion inside them: discs clear the boxes, the walls and each other exactly.
Robots decouple given the corridors, so each one is a QP:

    min  sum_t ||a_t||^2 dt
    s.t. p_{t+1} = p_t + v_t dt,  v_{t+1} = v_t + a_t dt   (the Euler model)
         start and goal states fixed (at rest for the paper's maps)
         ||v_t|| <= v_max (t >= 1), ||a_t|| <= a_max as inscribed regular polygons (inner approx.)
         p_t in the corridors of every step that contains node t.

The accelerations are then clipped to the bound and rolled out exactly from the start, so
the returned states follow the Euler model to machine precision.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import osqp
import scipy.sparse as sp

from ldh_jax.exact import reference
from ldh_jax.expert.roadmap import segment_box_closest, segment_segment_closest
from ldh_jax.instances.problem import Instance


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    dt: float = 0.1  # Euler step [s], fixed for the whole trajectory
    slack: float = 0.5  # corridor bounding box grows this much around each segment [m]
    eps: float = 0.05  # clearance kept inside every corridor half-plane, to boxes, walls and robots, where it fits [m]
    min_room: float = 0.0  # eps is kept where it leaves the robot this much room to move in, else half the room [m]
    polygon_sides: int = 16  # sides of the inscribed polygons for the norm bounds
    bound_shrink: float = 1e-3  # relative tightening of the v/a polygons
    osqp_eps: float = 1e-3  # OSQP absolute and relative tolerance (polished; validation decides)
    osqp_max_iter: int = 40000


class RefineFailed(Exception):
    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _boxes(a0: np.ndarray, a1: np.ndarray, slack: float) -> tuple[np.ndarray, np.ndarray]:
    return np.minimum(a0, a1) - slack, np.maximum(a0, a1) + slack


def keep_clear(room: np.ndarray, eps: float, min_room: float = 0.0) -> np.ndarray:
    """Clearance a corridor keeps where a segment has ``room`` [m] to a box, a wall or a robot.

    The full ``eps`` where that leaves the robot at least ``min_room`` to move in; elsewhere
    (a start 2 cm from a box, two robots' segments closer than 2 r + 2 eps) half the room,
    so that the robot has the other half. With ``min_room`` = 0 a corridor keeps eps
    wherever it fits, however little room is left (the cell-centre maps always fit it).
    """
    room = np.asarray(room, float)
    return np.where(room >= eps + min_room, eps, 0.5 * np.maximum(room, 0.0))


def corridors(seg0: np.ndarray, seg1: np.ndarray, inst: Instance, cfg: RefineConfig):
    """Safe corridors of N robots over K steps.

    Args:
      seg0, seg1: [N, K, 2] each robot's segment end points in each step.
    Returns:
      halfspaces: [N][K] list of (normals [H, 2], bounds [H]) with n . p <= b;
      box_lo, box_hi: [N, K, 2] corridor bounding boxes (already inside the walls).
    Raises:
      RefineFailed: when a segment pair or a segment and a box are too close for a corridor.
    """
    n, k, _ = seg0.shape
    r = inst.radius
    lo, hi = _boxes(seg0, seg1, cfg.slack)
    near_lo = np.minimum(seg0, seg1) - (inst.workspace_min + r[:, None, None])  # room to the walls [N, K, 2]
    near_hi = (inst.workspace_max - r[:, None, None]) - np.maximum(seg0, seg1)
    lo = np.maximum(lo, inst.workspace_min + r[:, None, None] + keep_clear(near_lo, cfg.eps, cfg.min_room))
    hi = np.minimum(hi, inst.workspace_max - r[:, None, None] - keep_clear(near_hi, cfg.eps, cfg.min_room))
    normals = [[[] for _ in range(k)] for _ in range(n)]
    bounds = [[[] for _ in range(k)] for _ in range(n)]

    for i in range(n):
        for j in range(i + 1, n):
            gap = np.maximum(np.maximum(lo[j] - hi[i], lo[i] - hi[j]), 0.0)
            near = np.nonzero(np.linalg.norm(gap, axis=-1) < r[i] + r[j] + 2 * cfg.eps)[0]
            if not len(near):
                continue
            pa, pb, d = segment_segment_closest(seg0[i, near], seg1[i, near], seg0[j, near], seg1[j, near])
            if np.any(d <= 0):
                raise RefineFailed("corridor_overlap")
            nrm = (pb - pa) / d[:, None]  # from i towards j
            hi_i = np.maximum(np.sum(nrm * seg0[i, near], -1), np.sum(nrm * seg1[i, near], -1))
            lo_j = np.minimum(np.sum(nrm * seg0[j, near], -1), np.sum(nrm * seg1[j, near], -1))
            room = 0.5 * (lo_j - hi_i - r[i] - r[j])
            if np.any(room < 0):
                raise RefineFailed("corridor_overlap")
            room = room - keep_clear(room, cfg.eps, cfg.min_room)
            for q, kk in enumerate(near):
                normals[i][kk].append(nrm[q])
                bounds[i][kk].append(hi_i[q] + room[q])
                normals[j][kk].append(-nrm[q])
                bounds[j][kk].append(-(lo_j[q] - room[q]))

    if inst.num_obstacles:
        blo, bhi = inst.box_lo, inst.box_hi  # [M, 2]
        axes = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        s = np.linspace(0.0, 1.0, 17)
        for i in range(n):
            gap = np.maximum(np.maximum(blo[None] - hi[i][:, None], lo[i][:, None] - bhi[None]), 0.0)  # [K, M, 2]
            kk, mm = np.nonzero(np.linalg.norm(gap, axis=-1) < r[i] + cfg.eps)
            if not len(kk):
                continue
            a0, a1 = seg0[i, kk], seg1[i, kk]  # [C, 2]
            pts = a0[:, None] + s[None, :, None] * (a1 - a0)[:, None]  # [C, S, 2]
            cp = np.clip(pts, blo[mm][:, None], bhi[mm][:, None])
            dist = np.linalg.norm(cp - pts, axis=-1)
            best = np.argmin(dist, axis=1)
            c = np.arange(len(kk))
            direction = cp[c, best] - pts[c, best]
            direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
            # The sixth normal is the exact closest-point direction, the best separator there is;
            # it is used only where the first five leave less than eps.
            q_seg, q_box, gap_exact = segment_box_closest(a0, a1, blo[mm], bhi[mm])
            exact = np.where(gap_exact[:, None] > 0, (q_box - q_seg) / np.maximum(gap_exact, 1e-12)[:, None], direction)
            cand = np.concatenate([direction[:, None], np.broadcast_to(axes, (len(kk), 4, 2)), exact[:, None]],
                                  axis=1)  # [C, 6, 2]
            # Support of the box in direction -n: min over the box of n . y.
            corner = np.where(cand > 0, blo[mm][:, None], bhi[mm][:, None])
            support = np.sum(cand * corner, axis=-1) - r[i]  # [C, 6]
            reach = np.maximum(np.sum(cand * a0[:, None], -1), np.sum(cand * a1[:, None], -1))
            margin = support - reach
            pick = np.argmax(margin[:, :5], axis=1)
            pick = np.where(margin[c, pick] >= cfg.eps + cfg.min_room, pick, np.argmax(margin, axis=1))
            margin = margin[c, pick]
            if np.any(margin < 0):
                raise RefineFailed("corridor_obstacle")
            bound = support[c, pick] - keep_clear(margin, cfg.eps, cfg.min_room)
            for q in range(len(kk)):
                normals[i][kk[q]].append(cand[q, pick[q]])
                bounds[i][kk[q]].append(bound[q])

    halfspaces = [[(np.asarray(normals[i][kk], float).reshape(-1, 2), np.asarray(bounds[i][kk], float))
                   for kk in range(k)] for i in range(n)]
    return halfspaces, lo, hi


def _polygon(sides: int) -> np.ndarray:
    theta = 2 * np.pi * np.arange(sides) / sides
    return np.stack([np.cos(theta), np.sin(theta)], axis=1)


def solve_robot_qp(
    start: np.ndarray, goal: np.ndarray, halfspaces: list, lo: np.ndarray, hi: np.ndarray,
    n_sub: int, v_max: float, a_max: float, cfg: RefineConfig,
) -> np.ndarray:
    """Accelerations [T, 2] (T = K·n_sub) of one robot inside its corridors.

    Args:
      start, goal: [4] states. halfspaces: [K] of (normals [H, 2], bounds [H]).
      lo, hi: [K, 2] corridor bounding boxes.
    Raises:
      RefineFailed: ``qp_infeasible`` or ``qp_<status>`` when OSQP does not solve it.
    """
    k = len(halfspaces)
    t_end = k * n_sub
    dt = cfg.dt
    nv = 4 * (t_end + 1) + 2 * t_end
    P = lambda t, c: 2 * t + c  # noqa: E731
    V = lambda t, c: 2 * (t_end + 1) + 2 * t + c  # noqa: E731
    A = lambda t, c: 4 * (t_end + 1) + 2 * t + c  # noqa: E731
    rows, cols, vals, lower, upper = [], [], [], [], []
    nrow = 0

    def add(r, c, v, lo_, hi_):
        nonlocal nrow
        rows.append(np.asarray(r) + nrow)
        cols.append(np.asarray(c))
        vals.append(np.asarray(v, float))
        lower.append(np.asarray(lo_, float))
        upper.append(np.asarray(hi_, float))
        nrow += len(lower[-1])

    t = np.arange(t_end)
    for c in range(2):
        m = len(t)
        r = np.arange(m)
        # p_{t+1} - p_t - dt v_t = 0
        add(np.concatenate([r, r, r]), np.concatenate([P(t + 1, c), P(t, c), V(t, c)]),
            np.concatenate([np.ones(m), -np.ones(m), np.full(m, -dt)]), np.zeros(m), np.zeros(m))
        # v_{t+1} - v_t - dt a_t = 0
        add(np.concatenate([r, r, r]), np.concatenate([V(t + 1, c), V(t, c), A(t, c)]),
            np.concatenate([np.ones(m), -np.ones(m), np.full(m, -dt)]), np.zeros(m), np.zeros(m))
    fixed = [P(0, 0), P(0, 1), V(0, 0), V(0, 1), P(t_end, 0), P(t_end, 1), V(t_end, 0), V(t_end, 1)]
    values = np.concatenate([start[:2], start[2:], goal[:2], goal[2:]])
    add(np.arange(8), fixed, np.ones(8), values, values)

    # Corridors: node t lies in step t // n_sub, and a step boundary in both steps.
    node_lo = np.full((t_end + 1, 2), -np.inf)
    node_hi = np.full((t_end + 1, 2), np.inf)
    for step, (nrm, b) in enumerate(halfspaces):
        nodes = np.arange(step * n_sub, (step + 1) * n_sub + 1)
        node_lo[nodes] = np.maximum(node_lo[nodes], lo[step])
        node_hi[nodes] = np.minimum(node_hi[nodes], hi[step])
        if len(b):
            h = len(b)
            rr = np.arange(len(nodes) * h)
            tn = np.repeat(nodes, h)
            add(np.concatenate([rr, rr]), np.concatenate([P(tn, 0), P(tn, 1)]),
                np.concatenate([np.tile(nrm[:, 0], len(nodes)), np.tile(nrm[:, 1], len(nodes))]),
                np.full(len(rr), -np.inf), np.tile(b, len(nodes)))
    tn = np.arange(t_end + 1)
    for c in range(2):
        add(np.arange(t_end + 1), P(tn, c), np.ones(t_end + 1), node_lo[:, c], node_hi[:, c])

    poly = _polygon(cfg.polygon_sides)
    scale = np.cos(np.pi / cfg.polygon_sides) * (1 - cfg.bound_shrink)
    # The start velocity is fixed (a DAgger start may move at full speed), so node 0 is not bounded.
    for var, first, count, bound in ((V, 1, t_end + 1, v_max), (A, 0, t_end, a_max)):
        tt = np.repeat(np.arange(first, count), len(poly))
        rr = np.arange(len(tt))
        add(np.concatenate([rr, rr]), np.concatenate([var(tt, 0), var(tt, 1)]),
            np.concatenate([np.tile(poly[:, 0], count - first), np.tile(poly[:, 1], count - first)]),
            np.full(len(tt), -np.inf), np.full(len(tt), bound * scale))

    mat = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nrow, nv))
    diag = np.zeros(nv)
    diag[4 * (t_end + 1):] = 2 * dt
    solver = osqp.OSQP()
    solver.setup(sp.diags(diag, format="csc"), np.zeros(nv), mat, np.concatenate(lower), np.concatenate(upper),
                 verbose=False, polishing=True, eps_abs=cfg.osqp_eps, eps_rel=cfg.osqp_eps,
                 max_iter=cfg.osqp_max_iter)
    res = solver.solve(raise_error=False)
    status = res.info.status_val
    if status in (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE, osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
        raise RefineFailed("qp_infeasible")
    if status not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE):
        raise RefineFailed(f"qp_{res.info.status.replace(' ', '_')}")
    return res.x[4 * (t_end + 1):].reshape(t_end, 2)


def rollout(start: np.ndarray, actions: np.ndarray, dt: float, a_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact Euler rollout of one robot: start [4], actions [T, 2] -> states [T+1, 4], clipped actions."""
    actions = reference.clip_norm(actions, np.full(len(actions), a_max * (1 - 1e-7)))
    states = np.empty((len(actions) + 1, 4))
    states[0] = start
    for t, a in enumerate(actions):
        states[t + 1] = reference.euler_step(states[t], a, dt)
    return states, actions


def refine(seg0: np.ndarray, seg1: np.ndarray, inst: Instance, n_sub: int, cfg: RefineConfig,
           ends: np.ndarray | None = None):
    """Joint trajectory for N robots following their segments [N, K, 2] (see module docstring).

    ``ends`` [N] (default: all K) gives each robot its own number of steps: robot i's QP
    ends at rest on its goal after ``ends[i]`` steps, and it stays parked there (zero
    actions). Its later segments are the degenerate ones at its goal, so the corridors the
    others were given already keep them clear of it, and the parked point lies in its own
    corridors: the joint plan stays valid.

    Returns:
      states [T+1, N, 4], actions [T, N, 2], durations [T] with T = K·n_sub, and
      arrivals [N], the Euler step at which each robot comes to rest on its goal.
    """
    k = seg0.shape[1]
    ends = np.full(inst.num_robots, k) if ends is None else np.minimum(np.asarray(ends, int), k)
    halfspaces, lo, hi = corridors(seg0, seg1, inst, cfg)
    t_end = k * n_sub
    states, actions = [], []
    for i in range(inst.num_robots):
        ki = max(1, int(ends[i]))
        acc = solve_robot_qp(inst.starts[i], inst.goals[i], halfspaces[i][:ki], lo[i][:ki], hi[i][:ki], n_sub,
                             float(inst.max_velocity[i]), float(inst.max_acceleration[i]), cfg)
        acc = np.concatenate([acc, np.zeros((t_end - len(acc), 2))])
        x, a = rollout(inst.starts[i], acc, cfg.dt, float(inst.max_acceleration[i]))
        states.append(x)
        actions.append(a)
    arrivals = np.maximum(1, ends) * n_sub
    return np.stack(states, axis=1), np.stack(actions, axis=1), np.full(t_end, cfg.dt), arrivals
