"""Multi-node expansions: policy extensions (CONNECT with the learned steer) and edge truncation.

The paper's iteration adds at most one edge. Two additions beside it, both off in the
paper's variants (``PlannerConfig.extend_steps = 0``, ``truncate = False``):

* **Policy extension** (the CONNECT step of RRT-Connect, Kuffner & LaValle 2000, with the
  learned steer): where the iteration picks H_s, the decentralized policy is rolled forward
  from x_near toward x_rand for up to ``L = extend_steps`` steps of ``policy_dt`` seconds,
  exactly as the closed loop (:mod:`ldh_jax.learned.policy`) runs it: each robot observes the
  scene with its target part of x_rand, the control is clipped to a_max and projected so
  that the new speed stays within v_max; with ``park``, a robot already inside its own goal
  region (a goal target only) brakes to rest and stays parked (off by default: the closed
  loop does not park, and a parked robot leaves the safety layer's reciprocal avoidance
  to the others alone). Every step's joint edge is checked
  exactly; the extension stops at the first rejected step (keeping the valid prefix), on
  arrival (every robot inside its own target region), when the joint goal set is reached, or
  after ``stall_steps`` steps that came no nearer the target (a deadlock makes nodes that no
  later extension needs). With ``guidance`` a goal extension steers each robot toward a waypoint
  on its own shortest path (:mod:`ldh_jax.learned.guidance`), and "nearer" counts path lengths.
  Toward the goal it may run longer (``extend_goal_steps``). A map's first iteration is the goal
  rollout from the root, without the stall stop: the tree starts from the closed loop's own
  rollout over that horizon.
  Every step becomes a node, so a path is a chain of ordinary one-control edges.
* **Perturbation** (``perturb``): a goal target at a node whose goal rollout the tree holds sends
  the robots that are not home, and their nearest neighbours, to random spots nearby for
  ``perturb_steps`` steps, then every robot home (:func:`perturbation_target`; see
  docs/planner.md): the jams of crowded maps, which the deterministic policy would repeat from
  any node of the jammed rollout, get a new start.
* **Edge truncation**: a rejected single edge (ApproxSteer, or H_s in a step without
  extensions) keeps its longest valid prefix on a grid of ``TRUNCATE_GRID`` fractions of
  its duration, when that prefix lasts at least ``dt_min``. Positions move linearly with
  the edge's start velocity and the velocity bound is convex in the duration, so every
  prefix of a valid prefix is valid and the grid's longest valid point is a true prefix.

Both give an iteration a :class:`Segment` of at most L nodes, which :func:`insert_segment`
writes in one scatter per buffer (O(L) work, never a buffer copy). The rollout loop's carry
holds only the segment ([L, N, 4] and [L, N, 2]), not the tree, so its per-trip selects
under ``vmap`` cost O(L N), and it stops when no map of the batch is still extending.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from ldh_jax.exact.dynamics import clip_norm, goal_distance_sq, in_goal
from ldh_jax.learned.guidance import robot_cost_to_go, waypoints
from ldh_jax.learned.observation import observe
from ldh_jax.planner import nearest
from ldh_jax.planner.ahead import search_columns
from ldh_jax.planner.config import PlannerConfig
from ldh_jax.planner.heuristics import head_call
from ldh_jax.core.distributed import varying
from ldh_jax.core.lazy import only_if
from ldh_jax.planner.tree import Tree, table_column, table_fields
from ldh_jax.instances.problem import Problem
from ldh_jax.learned.policy import safe_control
from ldh_jax.learned.types import SteerFn

TRUNCATE_GRID = 8  # a rejected edge's prefixes tried: dt * j / TRUNCATE_GRID, j = 1 .. TRUNCATE_GRID - 1

# (x [N, 4], u [N, 2], dt [], t []) -> (x' [N, 4], ok []): one joint edge checked exactly, from time t.
EdgeCheck = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


class Segment(NamedTuple):
    """Up to L consecutive edges from one node; entries ``[0, length)`` are valid."""

    states: jax.Array  # [L, N, 4] the state at the end of each edge
    controls: jax.Array  # [L, N, 2]
    durations: jax.Array  # [L] seconds
    length: jax.Array  # [] int32 valid edges
    open_end: jax.Array  # [] bool: a rollout that only ran out of steps (from its last node it would go on)


def single_segment(x1, u, dt, ok, length: int) -> Segment:
    """One edge (x1 [N, 4], u [N, 2], dt [], ok []) as a segment of ``length`` entries."""
    pad = lambda a: jnp.zeros((length,) + a.shape, a.dtype).at[0].set(a)
    return Segment(pad(x1), pad(u), pad(jnp.asarray(dt, x1.dtype)), ok.astype(jnp.int32), jnp.asarray(False))


def choose(pred, a: Segment, b: Segment) -> Segment:
    """``a`` where pred [] holds, else ``b`` (small arrays: a select, not a copy of the tree)."""
    return jax.tree.map(lambda p, q: jnp.where(pred, p, q), a, b)


def truncate_edge(x0, u, dt, t0, check: EdgeCheck, config: PlannerConfig):
    """The longest valid prefix of a rejected edge on the grid: (x1 [N, 4], dt' [], ok []).

    ok is False when no grid prefix of at least ``dt_min`` is valid.
    """
    frac = jnp.arange(1, TRUNCATE_GRID, dtype=x0.dtype) / TRUNCATE_GRID  # [G - 1]
    taus = dt * frac
    x1s, oks = jax.vmap(lambda tau: check(x0, u, tau, t0))(taus)
    oks = oks & (taus >= config.dt_min)
    best = jnp.where(jnp.any(oks), jnp.argmax(jnp.where(oks, frac, -1.0)), 0)
    return x1s[best], taus[best], jnp.any(oks)


def _policy(steer_fn: SteerFn, x, x_rand, problem: Problem, config: PlannerConfig) -> jax.Array:
    """H_s of every robot at x [N, 4] toward x_rand: u [N, 2] (``steer_fn`` a pytree, e.g. a Partial);
    map by map when batched (:func:`ldh_jax.planner.heuristics.head_call`)."""
    obs_cfg = config.observation
    return head_call(config, lambda fn, x, g, p: fn(observe(x, g, p, obs_cfg)), steer_fn, x, x_rand, problem)


def policy_extension(steer_fn: SteerFn, x0, t0, x_rand, is_goal, run, problem: Problem, config: PlannerConfig,
                     check: EdgeCheck, stall=True, homing=None, max_steps=None) -> Segment:
    """Roll the policy from x0 [N, 4] (time t0) toward x_rand [N, 4] for up to L steps (see the module doc).

    ``run`` []: whether to extend at all (False: an empty segment, and no work unbatched).
    ``stall`` []: whether the stall stop applies (the root's goal rollout runs as the closed loop does).
    ``homing`` [N] bool: the robots whose target is their goal (guided toward it with guidance); None: every
    robot where ``is_goal``, none otherwise. A goal target with some robots not homing is a perturbation
    (:func:`perturbation_target`): with ``perturb_steps`` > 0 its robots head for their spots that many steps
    and then every robot home, for up to ``extend_goal_steps`` steps in all, the stall stop counting from the
    kick's end; with ``perturb_steps`` = 0 it runs ``extend_steps`` toward the spots alone.
    ``max_steps`` [] int32: at most this many steps whatever the length (the engine's step budget: the map's time
    left); the segment then ends open, as when its length runs out. None: no cap.
    """
    size, dt = config.nodes_per_step, jnp.asarray(config.policy_dt, x0.dtype)
    n = x0.shape[0]
    homing = jnp.broadcast_to(is_goal, (n,)) if homing is None else homing
    # With perturb_steps, a perturbation is the first part of a goal rollout: after it every robot heads home.
    kick = config.perturb_steps if config.perturb else 0
    kicking = (kick > 0) & is_goal & ~jnp.all(homing)  # a perturbation that goes on home
    whole = jnp.all(homing) | kicking  # every robot toward its goal (after the kick): a goal rollout
    limit = jnp.where(is_goal & whole, config.extend_goal_steps or config.extend_steps, config.extend_steps)
    if max_steps is not None:
        limit = jnp.minimum(limit, jnp.maximum(max_steps, 0))
    kick_end = jnp.where(kicking, kick, 0)  # steps of the kick ([] int; 0 when there is none)
    radius = problem.goal_threshold / n  # each robot's own goal region, as in the closed loop

    guided = config.guidance is not None

    def phase(i):
        """(each robot's target [N, 4], homing [N]) at step i: after a kick's steps, every robot home."""
        if not kick:
            return x_rand, homing
        after = kicking & (i >= kick_end)
        return jnp.where(after, problem.goal, x_rand), homing | after

    def arrived(x, target):
        return goal_distance_sq(x, target) <= radius  # [N]

    def distance(x, target, home):
        """How far from the target: summed squared distances; for homing robots with guidance, path lengths."""
        d = goal_distance_sq(x, target)
        if guided:
            d = jnp.where(home, robot_cost_to_go(x, problem) ** 2, d)
        return jnp.sum(d)

    def body(c: _Rollout) -> _Rollout:
        target, home = phase(c.i)
        aim = target
        if guided:
            aim = jnp.where(home[:, None], waypoints(c.x, target, problem, config.guidance), target)
        u = _policy(steer_fn, c.x, aim, problem, config)
        u = safe_control(c.x, u, config.policy_dt, problem)
        if config.park:
            brake = clip_norm(-c.x[:, 2:] / dt, problem.max_acceleration)
            u = jnp.where((home & arrived(c.x, target))[:, None], brake, u)  # parked robots hold still
        x1, ok = check(c.x, u, dt, t0 + c.i.astype(x0.dtype) * dt)
        # The stall stop counts toward the final targets (home, after a kick), from the kick's end.
        final, final_home = phase(jnp.asarray(size, jnp.int32))
        d = distance(x1, final, final_home)
        nearer = (d < c.best) | (c.i < kick_end)
        last = jnp.where(nearer, c.i, c.last)
        done = (jnp.all(arrived(x1, target)) & (c.i + 1 >= kick_end)) | in_goal(x1, problem) | (
            stall & (c.i - last >= config.stall_steps))
        going = ok & ~done
        seg = Segment(c.seg.states.at[c.i].set(x1), c.seg.controls.at[c.i].set(u), c.seg.durations.at[c.i].set(dt),
                      c.seg.length + ok.astype(jnp.int32), going & (c.i + 1 >= limit))
        return _Rollout(c.i + 1, x1, going, seg, jnp.where(c.i < kick_end, jnp.inf, jnp.minimum(d, c.best)), last)

    empty = Segment(jnp.zeros((size, n, 4), x0.dtype), jnp.zeros((size, n, 2), x0.dtype),
                    jnp.zeros((size,), x0.dtype), jnp.asarray(0, jnp.int32), jnp.asarray(False))
    zero = jnp.asarray(0, jnp.int32)
    final, final_home = phase(jnp.asarray(size, jnp.int32))
    best = jnp.where(kicking, jnp.inf, distance(x0, final, final_home)).astype(x0.dtype)
    init = _Rollout(zero, x0, jnp.asarray(run), varying(empty), best, varying(zero))
    return jax.lax.while_loop(lambda c: c.going & (c.i < limit), body, init).seg


def perturbation_target(x, problem: Problem, config: PlannerConfig, controls):
    """A goal target with some robots sent elsewhere: (target [N, 4], homing [N] bool).

    The robots not inside their own goal region at x [N, 4], and those within ``perturb_reach``
    of one (beyond both radii), are the candidates; each candidate is sent, with probability
    ``perturb_share`` (one half), to a point uniform in a disc of ``perturb_radius`` around it, at rest; every other
    robot keeps its goal. The numbers come from ``controls`` [M >= 2, N, 2], ApproxSteer's
    candidate controls of this iteration (uniform in each robot's acceleration disc), which an
    iteration that perturbs does not use: the draws of the paper's step stay as they are.
    """
    n = x.shape[0]
    away = goal_distance_sq(x, problem.goal) > problem.goal_threshold / n  # [N]
    gap = jnp.linalg.norm(x[:, None, :2] - x[None, :, :2], axis=-1) - problem.radius[:, None] - problem.radius[None]
    near = jnp.any(away[None, :] & (gap < config.perturb_reach), axis=1)
    a_max = problem.max_acceleration[:, None]
    coin = jnp.sum(controls[1] ** 2, -1) / a_max[:, 0] ** 2  # |u|^2 / a_max^2 of a uniform disc sample: U[0, 1]
    sent = (away | near) & (coin < config.perturb_share)
    spot = x[:, :2] + config.perturb_radius * controls[0] / a_max
    target = jnp.where(sent[:, None], jnp.concatenate([spot, jnp.zeros_like(spot)], -1), problem.goal)
    return target, ~sent


class _Rollout(NamedTuple):
    i: jax.Array  # [] int32 steps taken
    x: jax.Array  # [N, 4] the state reached
    going: jax.Array  # [] bool: the last step was valid and the rollout goes on
    seg: Segment
    best: jax.Array  # [] the least sum_i |x^i - x_rand^i|^2 so far
    last: jax.Array  # [] int32 the step that reached it


def insert_segment(tree: Tree, seg: Segment, parent, t0, cost0, encode: Optional[Callable] = None,
                   goal: Optional[jax.Array] = None, config: Optional[PlannerConfig] = None):
    """Write a segment's valid entries as a chain of nodes from ``parent`` (one map, node table kept).

    Node j goes to slot ``count + j``; entries past ``seg.length`` or the capacity write to
    slot C (dropped). ``encode``: states [L, N, 4] -> {cache field: [L, N, width]} or None.
    ``goal`` and ``config``: keep the tree's goal list and norms where it has them. Returns
    (tree with count advanced, states as written [L, N, 4], valid [L] bool, slots [L]).
    """
    cap, steps = tree.capacity, seg.durations.shape[0]
    j = jnp.arange(steps, dtype=jnp.int32)
    valid = j < jnp.minimum(seg.length, cap - tree.count)
    slots = jnp.where(valid, tree.count + j, cap)
    parents = jnp.concatenate([jnp.reshape(parent, (1,)).astype(jnp.int32), tree.count + j[:-1]])
    times = t0 + jnp.cumsum(seg.durations)
    costs = cost0 + jnp.cumsum(jnp.sum(seg.controls**2, axis=(-2, -1)) * seg.durations)
    cols = jax.vmap(table_column)(seg.states, times, seg.controls, seg.durations, costs)  # [L, F]
    table = tree.table.at[:, slots].set(cols.T, mode="drop")
    # Every other buffer takes its values from the table read back (see insert in rrt.py).
    fields = table_fields(table, jnp.minimum(slots, cap - 1), tree.num_robots)
    out = {"table": table, "parents": tree.parents.at[slots].set(parents, mode="drop")}
    out.update({name: getattr(tree, name).at[slots].set(value, mode="drop") for name, value in fields.items()})
    if encode is not None:
        rows = only_if(jnp.any(valid), encode, fields["states"])
        out.update({name: getattr(tree, name).at[slots].set(row, mode="drop") for name, row in rows.items()})
    tree = tree.replace(**out)
    if tree.goal_near is not None or tree.norms is not None:
        # The new nodes are consecutive columns: one slice of the table (clamped inside it).
        start = jnp.minimum(tree.count, cap - steps)
        fresh = start + j
        live = (fresh >= tree.count) & (fresh < tree.count + jnp.sum(valid))
        block = search_columns(tree, start, steps)  # [4N + 1, L]
        if tree.norms is not None:
            norms = nearest.state_norms(block, config.velocity_weight)
            tree = tree.replace(norms=tree.norms.at[jnp.where(live, fresh, cap)].set(norms, mode="drop"))
        if tree.goal_near is not None:
            d = nearest.block_distance(block, goal, 0.0, 0.0, config.velocity_weight)
            d = jnp.where(live, d, jnp.inf)
            # The new slots are above every listed one and in slot order: top_k's ties go to lower slots.
            dd, ss = jnp.concatenate([tree.goal_dist, d]), jnp.concatenate([tree.goal_near, fresh])
            neg, pos = jax.lax.top_k(-dd, tree.goal_near.shape[-1])
            tree = tree.replace(goal_dist=-neg, goal_near=ss[pos].astype(jnp.int32))
    return tree.replace(count=tree.count + jnp.sum(valid).astype(jnp.int32)), fields["states"], valid, slots
