"""Algorithm 1 (RRT with decentralized heuristics): one expansion of one map's tree.

:func:`expand` is written for a single map and a single step; :func:`run_chunk` vmaps it
over the map axis ``B`` and repeats it ``num_steps`` times in a ``fori_loop`` with a
static trip count shared by the batch (optionally per device over a mesh of the map axis). Maps that are solved or out of budget keep
stepping but write nothing, so no batched predicate ever selects over the buffers.

Writes go to slot ``count`` with ``.at[slot].set(..., mode='drop')``; a rejected edge
uses slot ``C`` (out of range), which drops the write instead of copying the buffer.

Randomness: the key of iteration k of a map is ``fold_in(map_key, k)``, so a map's
samples depend only on its own key and iteration count, never on the batch it is in
or the chunk lengths (:mod:`ldh_jax.planner.sampling`).

Algorithm 1, step by step; ``# Alg. 1 (k)`` comments below mark where each step is done.
The steps are numbered in the order the paper's Algorithm 1 lists them (its printed line
numbers were not at hand when these comments were written: check them against the paper).

  (1) sample x_rand (and t_rand): the goal with probability mu (goal bias), otherwise
      uniform in the state space ............................ :func:`sample_target`
  (2) x_near: the nearest node under the hand-tuned metric; with probability beta_d the
      best of its K nearest under the learned distance H_d ...... :func:`expand`
  (3) u: with probability beta_s the learned steer H_s(o(x_near, x_rand)), otherwise
      ApproxSteer, the best of M random controls ..... :func:`approx_steer`, :func:`expand`
  (4) propagate x_new = Euler(x_near, u, dt), dt uniform in [dt_min, dt_max]
      ..................................................... :func:`ldh_jax.exact.dynamics.edge_check`
  (5) collision check of the whole edge (bounds, boxes, walls, other robots; exact)
      ..................................................... :func:`ldh_jax.exact.dynamics.edge_check`
  (6) add x_new to the tree with its parent, control, duration and cost .. :func:`expand`
  (7) goal check: x_new in the joint goal set ends the search ......... :func:`expand`

Searching ahead (``run_chunk(..., ahead=T)``, :mod:`ldh_jax.planner.ahead`): one pass finds
the nearest nodes of a map's next T iterations, and each step scans only the nodes added
since; the steps get the same targets, random numbers and nearest nodes, so the same trees.

Cached encodings: a learned head that is a :class:`ldh_jax.learned.types.SplitHead` reads the
obstacle and neighbour sets only through its encoder, and those sets (like the velocity
part) depend only on the node, not on x_rand. :func:`with_caches` gives the tree a
``[C, N, width]`` cache per such head, filled for the root; :func:`expand` encodes each
new node once, as it is written, and then runs only Ψ on (goal part, velocity, cached
encodings): K·N rows for H_d and N rows for H_s per step instead of full Deep Sets with
fresh set selection. The numbers are the same ops on the same inputs, so the plans are the
same as without the cache (tested). Heads that need the full observation (e.g. one
wrapped in the safety layer, or the analytic heads) are called on full observations.
"""

from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
from jax.sharding import Mesh

from ldh_jax.core.distributed import over_maps
from ldh_jax.exact.dynamics import STEP_SCREEN, clip_norm, edge_check, in_goal, propagate
from ldh_jax.exact.moving import PARKED_UNTIL, MovingObstacles, moving_clearance
from ldh_jax.learned.observation import goal_parts, observe
from ldh_jax.planner.config import PlannerConfig
from ldh_jax.planner.ahead import (
    Ahead, add_norm, add_to_goal_list, ahead_steps, look_ahead, nearest_since, window_exact,
)
from ldh_jax.planner.extend import (
    choose, insert_segment, perturbation_target, policy_extension, single_segment, truncate_edge,
)
from ldh_jax.core.lazy import only_if
from ldh_jax.planner.heuristics import DistanceFn, SteerFn, head_call
from ldh_jax.planner.nearest import live_scan, state_distance
from ldh_jax.planner.sampling import iteration_draws, uniform_disc
from ldh_jax.planner.tree import Tree, table_column, table_fields
from ldh_jax.instances.problem import Problem
from ldh_jax.learned.types import SplitHead

# The planner works to slightly tighter bounds than the validator accepts, so float32
# rounding here can never produce a plan the float64 validator rejects.
BOUND_SHRINK = 2e-5  # relative, on max_velocity and max_acceleration
GOAL_SHRINK = 1e-4  # relative, on the goal threshold


# Every robot's least gap to the moving obstacles along its edge: (p0 [N, 2], v [N, 2], t0, dt, radius [N], moving) -> [N].
robot_clearances = jax.vmap(moving_clearance, in_axes=(0, 0, None, None, 0, None))


def planning_problem(problem: Problem) -> Problem:
    """The problem with bounds and goal threshold tightened (works batched or not)."""
    return problem.replace(
        max_velocity=problem.max_velocity * (1 - BOUND_SHRINK),
        max_acceleration=problem.max_acceleration * (1 - BOUND_SHRINK),
        goal_threshold=problem.goal_threshold * (1 - GOAL_SHRINK),
    )


def approx_steer(key, x_near, x_rand, dt, problem: Problem, config: PlannerConfig) -> jax.Array:
    """ApproxSteer: the best of M random admissible controls, u [N, 2].

    Controls are uniform in each robot's acceleration disc; each is propagated for dt and
    the one landing closest to x_rand (hand-tuned metric) wins. Candidates that break a
    speed bound lose to any that keep it.
    """
    return steer_among(uniform_disc(key, problem.max_acceleration, (config.num_controls,)), x_near, x_rand, dt, problem,
                       config)


def steer_among(u: jax.Array, x_near, x_rand, dt, problem: Problem, config: PlannerConfig) -> jax.Array:
    """ApproxSteer's choice among drawn controls u [M, N, 2]: the one landing closest to x_rand."""
    x1 = jax.vmap(propagate, in_axes=(None, 0, None))(x_near, u, dt)  # [M, N, 4]
    d = state_distance(x1, x_rand, config.velocity_weight)  # [M]
    fast = jnp.any(jnp.linalg.norm(x1[..., 2:], axis=-1) > problem.max_velocity, axis=-1)
    d = jnp.where(fast, d + 1e6, d)
    return u[jnp.argmin(d)]


def _encode(fn, obs):
    return fn.encode(obs)


def _psi(fn, cache, goal, v):
    return fn.psi(cache, goal, v)


def _head(fn, obs):
    return fn(obs)


def cacheable(fn) -> bool:
    """Whether the planner can cache ``fn``'s set encodings per node (a :class:`SplitHead`)."""
    return isinstance(fn, SplitHead)


def node_encodings(fn: SplitHead, x: jax.Array, problem: Problem, config: PlannerConfig) -> jax.Array:
    """Every robot's set encodings at joint state x [N, 4]: [N, width] (the goal is unused)."""
    return head_call(config, _encode, fn, observe(x, x, problem, config.observation))


def with_caches(tree: Tree, problem: Problem, config: PlannerConfig, steer_fn=None, distance_fn=None) -> Tree:
    """The tree (one map) with an encoding cache for each given head, filled at the root.

    Pass only heads that are :func:`cacheable`; a None head gets no cache.
    """
    root = tree.states[Tree.ROOT_INDEX]
    caches = {}
    for name, fn in (("steer_cache", steer_fn), ("distance_cache", distance_fn)):
        if fn is not None:
            enc = node_encodings(fn, root, problem, config)
            caches[name] = jnp.zeros((tree.capacity,) + enc.shape, enc.dtype).at[Tree.ROOT_INDEX].set(enc)
    return tree.replace(**caches)


def _psi_at(fn: SplitHead, cache: jax.Array, x: jax.Array, x_rand: jax.Array, config: PlannerConfig) -> jax.Array:
    """The head at node states x [..., N, 4] toward x_rand [N, 4] from their cached encodings."""
    goal = jnp.vectorize(lambda xi: goal_parts(xi, x_rand, config.observation), signature="(n,d)->(n,d)")(x)
    return head_call(config, _psi, fn, cache, goal, x[..., 2:])


def scan_nearest(tree: Tree, x_rand, t_rand, lambda_t, config: PlannerConfig, k: Optional[int], *,
                 ahead: Optional[tuple[Ahead, jax.Array]] = None):
    """Alg. 1 (2), the metric part: the nearest live node and (k given) the k nearest.

    Scans the live slots under ``state_distance + lambda_t |t - t_rand|``; ties go to
    the lowest slot. Returns (nearest [] int, cand [k] int or None). With ``ahead`` (this
    step's :class:`Ahead` and its index j in it), from the list found ahead and the nodes
    added since, or from the scan where the list is not certified.
    """
    if ahead is not None:
        look, j = ahead
        kk = 1 if k is None else k
        nearest, cand = nearest_since(tree, look, j, x_rand, t_rand, lambda_t, config, kk)
        exact = look.exact[j] if config.nodes_per_step == 1 else look.exact[j] & window_exact(tree, look, config)
        scan = functools.partial(scan_nearest, config=config, k=kk)
        full = only_if(~exact, scan, tree, x_rand, t_rand, lambda_t)
        nearest = jnp.where(exact, nearest, full[0])
        return nearest, (None if k is None else jnp.where(exact, cand, full[1]))
    # Coordinate-major tiles of the node table up to the last live one: bit-identical distances, then
    # the same argmin and top_k orderings from a cheaper selection (:func:`ldh_jax.planner.nearest.live_scan`).
    _, cand = live_scan(tree.table, tree.count, x_rand, t_rand, lambda_t, config.velocity_weight,
                        1 if k is None else k)
    return cand[0], (None if k is None else cand)


def node_fields(tree: Tree, idx, *names: str) -> tuple:
    """The named fields of nodes ``idx`` (an int or [K] ints), read from the node table."""
    fields = table_fields(tree.table, idx, tree.num_robots)
    return tuple(fields[name] for name in names)


def distance_pick(tree: Tree, problem: Problem, cand, x_rand, t_rand, lambda_t, config: PlannerConfig,
                  distance_fn: DistanceFn) -> jax.Array:
    """Alg. 1 (2), the learned part: the candidate (cand [K]) with the least summed H_d."""
    x, t = node_fields(tree, cand, "states", "times")  # [K, N, 4], [K]
    if tree.distance_cache is not None:
        h = _psi_at(distance_fn, tree.distance_cache[cand], x, x_rand, config)  # [K, N]
    else:
        obs = jax.vmap(observe, in_axes=(0, None, None, None))(x, x_rand, problem, config.observation)
        h = head_call(config, _head, distance_fn, obs)
    h = jnp.sum(h, axis=-1) + lambda_t * jnp.abs(t - t_rand)  # [K]
    h = jnp.where(cand < tree.count, h, jnp.inf)
    return cand[jnp.argmin(h)]


def learned_steer(tree: Tree, problem: Problem, nearest, x_rand, config: PlannerConfig, steer_fn: SteerFn) -> jax.Array:
    """Alg. 1 (3), the learned part: H_s at node ``nearest`` toward x_rand, clipped: u [N, 2]."""
    (x,) = node_fields(tree, nearest, "states")
    if tree.steer_cache is not None:
        u = _psi_at(steer_fn, tree.steer_cache[nearest], x, x_rand, config)
    else:
        u = head_call(config, _head, steer_fn, observe(x, x_rand, problem, config.observation))
    return clip_norm(u, problem.max_acceleration)


def encode_node(tree: Tree, problem: Problem, x_new, config: PlannerConfig, steer_fn, distance_fn) -> dict:
    """The cache rows of a new node x_new [N, 4]: {cache field: [N, width]} for each cached head."""
    heads = {"steer_cache": steer_fn, "distance_cache": distance_fn}
    heads = {name: fn for name, fn in heads.items() if fn is not None and getattr(tree, name) is not None}
    if not heads:
        return {}
    obs = observe(x_new, x_new, problem, config.observation)  # the sets only: the goal is unused
    return {name: head_call(config, _encode, fn, obs) for name, fn in heads.items()}


def insert(tree: Tree, slot, x_new, t_new, parent, u, dt, cost, encode=None) -> tuple[Tree, jax.Array]:
    """Alg. 1 (6): write a node into ``slot`` (C, out of range, drops every write).

    ``encode``: x [N, 4] -> {cache field: row} for the cached heads, or None. Returns the
    tree and the state as written. The node table's column is written first and
    every other buffer (and ``encode``) takes its value from that column read back, so no
    write reads an old row (see :mod:`ldh_jax.planner.tree`).
    """
    table = tree.table.at[:, slot].set(table_column(x_new, t_new, u, dt, cost), mode="drop")
    fields = table_fields(table, jnp.minimum(slot, tree.capacity - 1), tree.num_robots)
    out = {"table": table}
    rows = {} if encode is None else only_if(slot < tree.capacity, encode, fields["states"])  # accepted nodes only
    out.update({name: getattr(tree, name).at[slot].set(row, mode="drop") for name, row in rows.items()})
    out.update({name: getattr(tree, name).at[slot].set(value, mode="drop") for name, value in fields.items()})
    out["parents"] = tree.parents.at[slot].set(parent.astype(jnp.int32), mode="drop")
    return tree.replace(**out), fields["states"]


def expand(
    tree: Tree,
    problem: Problem,
    key: jax.Array,
    budget: jax.Array,
    config: PlannerConfig,
    steer_fn: Optional[SteerFn],
    distance_fn: Optional[DistanceFn],
    moving: Optional[MovingObstacles] = None,
    ahead: Optional[tuple[Ahead, jax.Array]] = None,
) -> Tree:
    """One RRT iteration on one map (unbatched); the nearest search reads the live slots only.

    ``budget`` [2] int32: this map's iteration limit and its limit on ``tree.steps``, the nodes policy
    extensions write (an extension stops at it: the engine's step budget, from the map's time left).
    ``ahead``: this step's :class:`Ahead` and its index in it (see :func:`run_chunk`).
    A head runs from the tree's encoding cache when the tree has one for it (see
    :func:`with_caches`), otherwise on full observations. ``moving``: other robots'
    planned trajectories, checked exactly in time along the edge (the sequential
    planner); None for joint planning.
    """
    capacity = tree.capacity
    active = (~tree.solved) & (tree.iterations < budget[0]) & (tree.count < capacity)
    # Alg. 1 (1): x_rand with goal bias mu; it and the step's other random numbers are drawn
    # ahead, from the same keys, when searching ahead.
    learned = (steer_fn is not None, distance_fn is not None)
    if ahead is None:
        x_rand, t_rand, is_goal, draws = iteration_draws(key, tree.iterations, problem, config, learned)
    else:
        look, j = ahead
        x_rand, t_rand, is_goal = look.x_rand[j], look.t_rand[j], look.is_goal[j]
        draws = jax.tree.map(lambda a: a[j], look.draws)
    lambda_t = jnp.where(is_goal, 0.0, config.lambda_t)  # the goal set has no time

    # Alg. 1 (2): nearest node over the live slots only, or, with probability beta_d, the
    # best of the K nearest under H_d.
    k = None if distance_fn is None else config.k_nearest
    nearest, cand = scan_nearest(tree, x_rand, t_rand, lambda_t, config, k, ahead=ahead)
    if distance_fn is not None:
        guided = distance_pick(tree, problem, cand, x_rand, t_rand, lambda_t, config, distance_fn)
        nearest = jnp.where(draws["pick"] < config.beta_d, guided, nearest)
    x_near, t_near, cost_near = node_fields(tree, nearest, "states", "times", "costs")

    # Alg. 1 (3): steer: ApproxSteer, or with probability beta_s the learned H_s.
    dt = draws["dt"]
    u = steer_among(draws["controls"], x_near, x_rand, dt, problem, config)
    if config.extend_steps > 0 or config.truncate:  # beside the paper: several nodes per iteration
        return _expand_segment(tree, problem, config, steer_fn, distance_fn, moving, active, nearest, x_near,
                               t_near, cost_near, x_rand, is_goal, u, dt, draws, budget[1] - tree.steps)
    if steer_fn is not None:
        u_h = learned_steer(tree, problem, nearest, x_rand, config, steer_fn)
        u = jnp.where(draws["mix"] < config.beta_s, u_h, u)

    # Alg. 1 (4) and (5): propagate x_new and check the whole edge exactly.
    x_new, ok = edge_check(x_near, u, dt, problem, margin=config.edge_margin)
    if moving is not None:
        clearance = robot_clearances
        gap = clearance(x_near[:, :2], x_near[:, 2:], t_near, dt, problem.radius, moving)
        ok = ok & (jnp.min(gap) >= config.edge_margin)
    ok = ok & active
    # Alg. 1 (6): add x_new (a rejected edge writes to slot C, out of range: dropped); a
    # cached head's encodings of x_new are computed once, here (for nothing when dropped).
    slot = jnp.where(ok, tree.count, capacity)
    cost = cost_near + jnp.sum(u**2) * dt
    cached = tree.steer_cache is not None or tree.distance_cache is not None
    encode = functools.partial(encode_node, tree, problem, config=config, steer_fn=steer_fn,
                               distance_fn=distance_fn) if cached else None
    tree, x_new = insert(tree, slot, x_new, t_near + dt, nearest, u, dt, cost, encode)
    if tree.goal_near is not None:
        tree = add_to_goal_list(tree, problem.goal, slot, config)
    if tree.norms is not None:
        tree = add_norm(tree, slot, config)
    # Alg. 1 (7): goal check, on the state as written (the same floats, read back).
    reached = ok & in_goal(x_new, problem)
    if moving is not None:
        # A robot that stops here stays parked for good, and earlier robots' plans never saw
        # it: it may only finish where none of them passes later.
        parked = clearance(x_new[:, :2], jnp.zeros_like(x_new[:, 2:]), t_near + dt, PARKED_UNTIL, problem.radius,
                           moving)
        reached = reached & (jnp.min(parked) >= config.edge_margin)
    iterations = tree.iterations + active.astype(jnp.int32)
    return tree.replace(
        count=tree.count + ok.astype(jnp.int32),
        iterations=iterations,
        solved=tree.solved | reached,
        goal_node=jnp.where(reached, slot, tree.goal_node).astype(jnp.int32),
        solved_at=jnp.where(reached, iterations, tree.solved_at),
    )


def _expand_segment(tree: Tree, problem: Problem, config: PlannerConfig, steer_fn, distance_fn, moving, active,
                    nearest, x_near, t_near, cost_near, x_rand, is_goal, u, dt, draws, room) -> Tree:
    """Alg. 1 (3) to (7) with policy extensions and/or edge truncation (:mod:`ldh_jax.planner.extend`).

    With ``extend_steps`` L > 0 an H_s pick rolls the policy out for up to L nodes (H_s's
    single edge is not drawn), and at most ``room`` [] (the map's step budget left); the other
    picks take ApproxSteer's edge ``u`` for ``dt``, truncated to its longest valid prefix with
    ``truncate``. Up to L nodes are inserted.
    """
    def check(x, uu, tau, t, screen=0):
        x1, ok = edge_check(x, uu, tau, problem, margin=config.edge_margin, screen=screen)
        if moving is not None:
            gap = robot_clearances(x[:, :2], x[:, 2:], t, tau, problem.radius, moving)
            ok = ok & (jnp.min(gap) >= config.edge_margin)
        return x1, ok

    length = config.nodes_per_step
    use_h = jnp.asarray(False)
    first = jnp.asarray(False)
    homing, perturbing = None, jnp.asarray(False)
    if steer_fn is not None:
        use_h = draws["mix"] < config.beta_s
        if config.extend_steps > 0:
            # Iteration 0 (the root is the only node) is the policy's goal rollout: the tree then
            # holds the closed loop's own rollout over L_g steps, whatever the draws.
            first = (tree.iterations == 0) & config.root_rollout
            x_rand, is_goal, use_h = jnp.where(first, problem.goal, x_rand), is_goal | first, use_h | first
            use_h = use_h & (room > 0)  # out of its step budget, an H_s pick takes ApproxSteer's edge
        if tree.goal_rolled is not None:
            # The policy is deterministic: from a node whose goal rollout the tree holds, it would
            # only repeat it. ApproxSteer's random edge toward the goal starts a new one instead, or,
            # with perturb, a short rollout that sends some robots near the stuck ones elsewhere.
            held = is_goal & tree.goal_rolled[nearest]
            if config.perturb:
                perturbing = use_h & held & ~first
                spots, sent = perturbation_target(x_near, problem, config, draws["controls"])
                x_rand = jnp.where(perturbing, spots, x_rand)
                homing = jnp.where(perturbing, sent, jnp.broadcast_to(is_goal, sent.shape))
            else:
                use_h = use_h & ~held
        if config.extend_steps == 0:  # truncation alone: H_s's single edge, as in the paper's step
            u_h = learned_steer(tree, problem, nearest, x_rand, config, steer_fn)
            u = jnp.where(use_h, u_h, u)
            use_h = jnp.asarray(False)
    x1, ok = check(x_near, u, dt, t_near)
    if config.truncate:
        xt, dtt, okt = only_if(active & ~ok & ~use_h, functools.partial(truncate_edge, check=check, config=config),
                               x_near, u, dt, t_near)
        x1, dt, ok = jnp.where(ok, x1, xt), jnp.where(ok, dt, dtt), ok | okt
    seg = single_segment(x1, u, dt, ok & active, length)
    if config.extend_steps > 0 and steer_fn is not None:
        # Its steps are closed-loop steps (policy_dt long): the nearest boxes decide them (edge_check's screen).
        ext = policy_extension(steer_fn, x_near, t_near, x_rand, is_goal, active & use_h, problem, config,
                               functools.partial(check, screen=STEP_SCREEN), stall=~first, homing=homing,
                               max_steps=room)
        seg = choose(use_h, ext, seg)
    seg = seg._replace(length=jnp.where(active, seg.length, 0))
    cached = tree.steer_cache is not None or tree.distance_cache is not None
    encode = (jax.vmap(functools.partial(encode_node, tree, problem, config=config, steer_fn=steer_fn,
                                         distance_fn=distance_fn)) if cached else None)
    tree, states, valid, slots = insert_segment(tree, seg, nearest, t_near, cost_near, encode, problem.goal, config)
    if tree.goal_rolled is not None:
        # The start and the nodes of a goal extension: their rollouts are these nodes; but not the
        # last one where the rollout only ran out of steps (the next goal extension goes on from it).
        rolled = use_h & is_goal & active & ~(perturbing & (config.perturb_steps == 0))
        steps = jnp.arange(length)
        last = steps == seg.length - 1
        # A kicked rollout's goal part (after perturb_steps) holds the goal rollouts of its nodes.
        kicked = perturbing & (steps < config.perturb_steps)
        keep = jnp.where(rolled & ~(seg.open_end & last) & ~kicked, slots, tree.capacity)
        marks = jnp.concatenate([jnp.where(rolled, nearest, tree.capacity)[None], keep])
        tree = tree.replace(goal_rolled=tree.goal_rolled.at[marks].set(True, mode="drop"))
    reached = valid & jax.vmap(in_goal, in_axes=(0, None))(states, problem)  # [L]
    if moving is not None:
        times = t_near + jnp.cumsum(seg.durations)
        parked = jax.vmap(lambda x, t: jnp.min(robot_clearances(
            x[:, :2], jnp.zeros_like(x[:, 2:]), t, PARKED_UNTIL, problem.radius, moving)))(states, times)
        reached = reached & (parked >= config.edge_margin)
    hit = jnp.any(reached)
    iterations = tree.iterations + active.astype(jnp.int32)
    steps = tree.steps + jnp.where(use_h, seg.length, 0) if config.extend_steps > 0 else tree.steps
    # How the root's goal rollout ended: the goal set, a rejected step, or its length run out.
    outcome = jnp.where(hit, Tree.FIRST_SOLVED, jnp.where(seg.open_end, Tree.FIRST_TIMEOUT, Tree.FIRST_COLLISION))
    return tree.replace(
        iterations=iterations,
        solved=tree.solved | hit,
        goal_node=jnp.where(hit, slots[jnp.argmax(reached)], tree.goal_node).astype(jnp.int32),
        solved_at=jnp.where(hit, iterations, tree.solved_at),
        first_rollout=jnp.where(first & active, outcome, tree.first_rollout).astype(jnp.int32),
        steps=steps.astype(jnp.int32),
    )


@functools.partial(jax.jit, static_argnames=("num_steps", "mesh", "ahead", "ahead_rows"),
                   donate_argnames=("trees",))
def run_chunk(
    trees: Tree,
    problems: Problem,
    keys: jax.Array,
    budgets: jax.Array,
    config: PlannerConfig,
    steer_fn: Optional[SteerFn] = None,
    distance_fn: Optional[DistanceFn] = None,
    moving: Optional[MovingObstacles] = None,
    *,
    num_steps: int,
    mesh: Optional[Mesh] = None,
    ahead: int = 0,
    ahead_rows: Optional[int] = None,
) -> Tree:
    """``num_steps`` expansions of B maps in lock-step.

    The trip count is static, so XLA sees a known-trip-count loop: no per-step predicate
    travels back to the host on accelerators. The driver repeats calls (dispatched
    asynchronously) instead of varying the length.

    Args:
      trees: batched :class:`Tree` ``[B, C, ...]`` (donated: updated in place).
      problems: batched planning problems ``[B, ...]`` (see :func:`planning_problem`).
      keys: ``[B]`` per-map base keys. budgets: ``[B, 2]`` int32, each map's iteration limit and its limit on
        the nodes policy extensions write (``Tree.steps``; see :func:`expand`).
      config: the planner config (its floats are traced: a beta sweep does not recompile).
      steer_fn, distance_fn: heuristics or None (pytrees: wrap in ``jax.tree_util.Partial``;
        a :class:`ldh_jax.learned.types.SplitHead` runs from the trees' encoding cache if they have one).
      moving: batched :class:`ldh_jax.exact.moving.MovingObstacles` ``[B, ...]`` or None.
      num_steps: static steps per call.
      mesh: static; None runs on one device. Otherwise the batched arguments are laid out
        over the mesh's map axis (B a multiple of its size) and each device steps its own
        maps (``shard_map``, no communication); config and heuristics are replicated.
      ahead: static; T > 1 searches the nearest nodes of T steps at a time (:func:`ldh_jax.planner.ahead.look_ahead`;
        the same trees, fewer passes over the nodes); 0 or 1 searches step by step.
      ahead_rows: static; the rows of each pass for the targets that are not the goal
        (:func:`ldh_jax.planner.ahead.pass_rows`; None: ``ahead``, one per step).
    """
    axes = (0, 0, 0, 0, None, None, None, 0)
    step = jax.vmap(expand, in_axes=axes)
    step_ahead = jax.vmap(expand, in_axes=axes + ((0, None),))
    ahead = ahead_steps(trees, ahead, config.nodes_per_step)
    k = None if distance_fn is None else config.k_nearest
    learned = (steer_fn is not None, distance_fn is not None)
    look = jax.vmap(functools.partial(look_ahead, k=k, steps=ahead, learned=learned, rows=ahead_rows),
                    in_axes=(0, 0, 0, None))

    def chunk(trees, problems, keys, budgets, config, steer_fn, distance_fn, moving):
        def one(t, found=None):
            args = (t, problems, keys, budgets, config, steer_fn, distance_fn, moving)
            return step(*args) if found is None else step_ahead(*args, found)

        blocks, rest = (num_steps // ahead, num_steps % ahead) if ahead else (0, num_steps)

        def block(_, t):
            found = look(t, problems, keys, config)
            return jax.lax.fori_loop(0, ahead, lambda j, t: one(t, (found, j)), t)

        if blocks:
            trees = jax.lax.fori_loop(0, blocks, block, trees)
        return jax.lax.fori_loop(0, rest, lambda _, t: one(t), trees) if rest else trees

    if mesh is not None:
        chunk = over_maps(chunk, mesh, replicated=(4, 5, 6))
    return chunk(trees, problems, keys, budgets, config, steer_fn, distance_fn, moving)
