"""Planner configuration: the paper's hyperparameters (Algorithm 1) and the driver's knobs.

:class:`PlannerConfig` is a ``flax.struct`` pytree. Its float hyperparameters are leaves,
so the jitted expansion kernel takes them as traced values and a beta sweep reuses one
compiled kernel; fields that fix array shapes are static (``pytree_node=False``) and are
part of the compile key. :class:`EngineConfig` only steers the host-side driver (chunk
lengths per backend, buckets, memory limit, devices) and never reaches compiled code.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Optional

from flax import struct

from ldh_jax.learned.guidance import GuidanceConfig
from ldh_jax.learned.observation import ObservationConfig


@struct.dataclass
class PlannerConfig:
    # Traced hyperparameters (paper defaults).
    beta_s: float = 0.5  # probability of the learned steer H_s instead of ApproxSteer
    beta_d: float = 1.0  # probability of the learned distance H_d instead of the 1-NN metric
    goal_bias: float = 0.3  # mu: probability that x_rand is the goal
    lambda_t: float = 0.05  # weight of |t - t_rand| in both nearest-node rules [1/s]
    velocity_weight: float = 0.3  # weight of velocity differences in the hand-tuned metric [s]
    dt_min: float = 0.1  # edge duration ~ U[dt_min, dt_max] [s]
    dt_max: float = 0.75
    goal_time: float = 60.0  # T: t_rand ~ U[0, T] [s]
    policy_dt: float = 0.1  # step of a policy extension [s] (the closed loop's and the expert's Euler step)
    # Static: shapes and compile-time constants.
    capacity: int = struct.field(pytree_node=False, default=50_000)  # C, nodes per tree
    k_nearest: int = struct.field(pytree_node=False, default=10)  # K, metric pre-filter for H_d
    num_controls: int = struct.field(pytree_node=False, default=10)  # M, ApproxSteer candidates
    edge_margin: float = struct.field(pytree_node=False, default=1e-4)  # clearance [m] so the validator agrees
    # Beside the paper (0 and False there): see ldh_jax.planner.extend.
    extend_steps: int = struct.field(pytree_node=False, default=0)  # L: an H_s pick rolls the policy out up to L steps
    extend_goal_steps: int = struct.field(pytree_node=False, default=0)  # L_g: the same toward the goal (0: L)
    stall_steps: int = 100  # an extension stops after this many steps without getting nearer its target
    truncate: bool = struct.field(pytree_node=False, default=False)  # a rejected edge keeps its longest valid prefix
    park: bool = struct.field(pytree_node=False, default=False)  # in a goal extension, robots home brake to rest
    # A goal target at a node whose goal rollout the tree holds: where H_s is picked, a perturbation (some robots
    # near those not home sent to random spots nearby, the rest home; extend.perturbation_target) instead of
    # ApproxSteer's random edge. Off (False) in the paper's variants.
    perturb: bool = struct.field(pytree_node=False, default=False)
    # With extensions and H_s, a map's first iteration is the goal rollout from the start (whatever its draws), run
    # like the closed loop (no stall stop); False: the first iteration is drawn as any other.
    root_rollout: bool = struct.field(pytree_node=False, default=True)
    perturb_radius: float = 1.0  # a perturbed robot's spot: uniform in a disc of this radius around it [m]
    perturb_reach: float = 0.4  # robots within this gap of one not home are candidates too [m]
    perturb_share: float = 0.5  # each candidate is sent with this probability
    # A perturbation's robots head for their spots this many steps, then every robot home for the rest of a goal
    # rollout (L_g, the stall stop from there); 0: a perturbation is an extension of its own (L steps), and the
    # goal rollout from its end is a later iteration's.
    perturb_steps: int = struct.field(pytree_node=False, default=40)
    # In a goal extension, each robot's goal input is a waypoint on its own shortest path (ldh_jax.learned.guidance).
    guidance: Optional[GuidanceConfig] = struct.field(pytree_node=False, default=None)
    # Heads evaluated map by map (rrt.head_call): plans independent of batch size and device count, at some
    # cost in speed; False: one batched product per call (last-bit differences between batch sizes).
    invariant_heads: bool = struct.field(pytree_node=False, default=True)
    observation: ObservationConfig = struct.field(pytree_node=False, default_factory=ObservationConfig)

    def check(self) -> "PlannerConfig":
        """Raise ValueError on values the kernel cannot use; return self."""
        if not (0.0 <= self.beta_s <= 1.0 and 0.0 <= self.beta_d <= 1.0 and 0.0 <= self.goal_bias <= 1.0):
            raise ValueError("beta_s, beta_d and goal_bias must lie in [0, 1]")
        if not 0.0 < self.dt_min <= self.dt_max:
            raise ValueError(f"need 0 < dt_min <= dt_max, got [{self.dt_min}, {self.dt_max}]")
        if self.capacity < max(2, self.k_nearest):
            raise ValueError(f"capacity {self.capacity} must be >= max(2, k_nearest={self.k_nearest})")
        if self.num_controls < 1 or self.k_nearest < 1:
            raise ValueError("num_controls and k_nearest must be >= 1")
        if self.extend_steps < 0 or self.extend_goal_steps < 0 or not self.policy_dt > 0.0:
            raise ValueError(f"need extend_steps, extend_goal_steps >= 0 and policy_dt > 0, got {self.extend_steps}, "
                             f"{self.extend_goal_steps}, {self.policy_dt}")
        if self.extend_goal_steps and not self.extend_steps:
            raise ValueError("extend_goal_steps needs extend_steps > 0")
        if self.perturb and not self.extend_steps:
            raise ValueError("perturb replaces goal rollouts the tree holds: it needs extend_steps > 0")
        if self.perturb and self.num_controls < 2:
            raise ValueError("perturb draws from ApproxSteer's candidate controls: it needs num_controls >= 2")
        if self.guidance is not None and not self.extend_steps:
            raise ValueError("guidance steers policy extensions: it needs extend_steps > 0")
        if self.capacity < self.nodes_per_step:  # an extension writes its segment as one block of slots
            raise ValueError(f"capacity {self.capacity} must be >= the longest policy extension "
                             f"(max(extend_steps, extend_goal_steps) = {self.nodes_per_step})")
        return self

    @property
    def nodes_per_step(self) -> int:
        """The most nodes one iteration can add (static): max(L, L_g) with policy extensions, else 1."""
        return max(1, self.extend_steps, self.extend_goal_steps)


# Driver defaults per backend (jax.default_backend()), for the fields left at None.
# CPU: measured on 2 cores (bench_throughput). Accelerators: a step costs a few kernel
# launches, so longer calls and chunks amortize dispatch and the per-chunk host sync;
# these are first guesses until experiments/bench/gpu.sh has run on a card.
# Nearest search (ldh_jax.planner.search): see the guided table in docs/results/bench/guided.json
# (docs/benchmarks.md): on this 2-core CPU searching ahead (--nn ahead, 64 steps per pass, so 64
# steps per call) is the fastest at every tree size it measures; accelerators are unmeasured.
BACKEND_DEFAULTS: dict[str, dict] = {
    "cpu": {"chunk_seconds": 0.5, "steps_per_call": 64, "nn": "ahead"},
    "gpu": {"chunk_seconds": 1.0, "steps_per_call": 128, "nn": "brute"},
    "tpu": {"chunk_seconds": 1.0, "steps_per_call": 128, "nn": "brute"},
}
NN_SEARCHES = ("brute", "ahead")
# With EngineConfig.memory_limit_gb None: this share of the machine's memory (CPU) or of the device's. The
# estimate counts the trees, caches and the search's work but not every XLA temporary: under the old fixed
# 24 GB limit, STEER on 25 maps of 32 robots kept its encoding cache (estimated 16.9 GB) on a 24 GB machine,
# and the process was killed for memory. Half the memory leaves the estimate room to be short by 2x.
MEMORY_SHARE = 0.5


def default_memory_gb(backend: Optional[str] = None) -> float:
    """:data:`MEMORY_SHARE` of the device's memory (an accelerator that reports it) or of the machine's."""
    import jax

    if (backend or jax.default_backend()) != "cpu":
        limit = (jax.local_devices()[0].memory_stats() or {}).get("bytes_limit")
        if limit:
            return MEMORY_SHARE * limit / 1e9
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # not POSIX: the 24 GB of the machine the defaults came from
        return MEMORY_SHARE * 24.0
    return MEMORY_SHARE * total / 1e9


@dataclasses.dataclass(frozen=True)
class EngineConfig:
    chunk_seconds: Optional[float] = None  # target wall time between budget checks (one host sync per chunk); None: per backend
    steps_per_call: Optional[int] = None  # static trip count of one jitted call; a chunk is several calls; None: per backend
    max_chunk_steps: int = 4096
    bucket_ratio: int = 4  # batch sizes B, B/r, B/r^2, ..., 1 for re-packing unsolved maps
    memory_limit_gb: Optional[float] = None  # refuse a batch whose estimated footprint exceeds this; None: default_memory_gb
    obstacle_bucket: int = 8  # obstacle slots are padded to a multiple of this (fewer compiled shapes)
    devices: Optional[int] = None  # local devices the map axis is sharded over; None: all of them
    node_cache: bool = True  # cache learned heads' set encodings per tree node (same plans, faster); off where memory is short
    nn: Optional[str] = None  # nearest search, "brute" or "ahead" (same plans, ldh_jax.planner.search); None: per backend
    ahead_steps: int = 64  # with nn="ahead", the steps whose nearest nodes one pass finds (see ahead.look_ahead)
    ahead_min_prefix: int = 2048  # with nn="ahead", trees whose size class is below this search step by step (engine.size_class)
    ahead_rows: Optional[int] = None  # with nn="ahead", a pass's rows for non-goal targets; None: ahead.pass_rows

    def __post_init__(self):
        if self.nn is not None and self.nn not in NN_SEARCHES:
            raise ValueError(f"EngineConfig.nn must be one of {NN_SEARCHES}, got {self.nn!r}")
        if self.ahead_rows is not None and self.ahead_rows < 1:
            raise ValueError(f"EngineConfig.ahead_rows must be >= 1 or None, got {self.ahead_rows!r}")

    def memory_gb(self) -> float:
        """The memory limit [GB]: ``memory_limit_gb``, or :func:`default_memory_gb` where it is None."""
        return default_memory_gb() if self.memory_limit_gb is None else float(self.memory_limit_gb)

    def resolved(self, backend: Optional[str] = None) -> "EngineConfig":
        """This config with the None fields set for ``backend`` (default: JAX's default backend).

        Resolved lazily, not at construction, so that building a config never starts a
        JAX backend (multi-host setup must come first).
        """
        if backend is None:
            import jax

            backend = jax.default_backend()
        defaults = BACKEND_DEFAULTS.get(backend, BACKEND_DEFAULTS["gpu"])
        return dataclasses.replace(self, **{k: v for k, v in defaults.items() if getattr(self, k) is None})


@dataclasses.dataclass(frozen=True)
class PlanOptions:
    """How one planning call runs: seed, budgets, batching and reporting (host side only).

    ``plan_batch``, ``plan_instances`` and ``plan_sequential`` take one of these, and any of
    its fields as keyword overrides (``plan_instances(maps, config, seed=3)``).

    Budgets: ``max_iterations`` gives results that are identical for a seed whatever the
    batch size or device count. The two time budgets give results that depend on the
    machine (its speed and load), like any wall-clock budget.
    """

    seed: int = 0  # a map's RNG stream is fold_in(key(seed), crc32(map name))
    time_limit: Optional[float] = None  # [s] of the map's own share of the machine (MapResult.map_seconds); None: none
    batch_time_limit: Optional[float] = None  # [s] of wall clock per batched call, compilation included; None: none
    max_iterations: Optional[int] = None  # expansions per map; None: none
    batch: int = 100  # maps per batched call (plan_instances, plan_sequential)
    engine: EngineConfig = EngineConfig()
    progress: bool = True  # a tqdm bar on stderr, and one-line notes when no log is given
    keep_trees: bool = True  # return each map's host tree in MapResult.tree

    def with_overrides(self, **overrides) -> "PlanOptions":
        """This object with the named fields replaced (a TypeError names an unknown one)."""
        return dataclasses.replace(self, **overrides) if overrides else self


def plan_options(options: Optional[PlanOptions] = None, **overrides) -> PlanOptions:
    """``options`` (default: ``PlanOptions()``) with keyword overrides applied."""
    return (options or PlanOptions()).with_overrides(**overrides)
