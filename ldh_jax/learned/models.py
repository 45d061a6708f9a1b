"""Deep Sets heads on padded local observations (Flax NNX).

    H(o) = Ψ([ρ_Ω(Σ_k φ_Ω(o_k)); ρ_V(Σ_j φ_V(o_j)); o_goal; v])

The head splits into an *encoder*, ``enc = [ρ_Ω(Σφ_Ω); ρ_V(Σφ_V)]`` ([..., 2·latent]),
which reads only the obstacle and neighbour sets, and Ψ on (enc, goal, velocity). In the
planner the sets and the velocity depend only on the tree node and the goal part on the
sampled target, so the planner encodes each node once, when it is inserted, and runs only
Ψ per use (:mod:`ldh_jax.planner.rrt`). ``H(o)`` is computed as ``Ψ(encode(o), ...)``
with the same operations in the same order, so both ways give the same numbers.

The sums run over the *unmasked* obstacle (Ω) and neighbour (V) elements only, so padded
rows never change the output and the result is invariant to the order of each set.

* steer: out = 2, an acceleration bounded by construction, ``‖u‖ < max_acceleration``
  (a radial tanh squash keeps the direction and is smooth at 0);

* distance: out = 1, a cost-to-go made non-negative by a softplus.

Inputs are rescaled by fixed physical constants (positions by ``position_scale``,
velocities and box half-sizes by ``velocity_scale``) rather than by data statistics: every input is a bounded
physical quantity (positions clipped to r_sense, speeds ≤ v_max), so fixed scales bring
them to O(1) and keep a checkpoint self-describing through its :class:`ModelConfig`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from ldh_jax.learned.observation import ELEMENT_DIM, ROBOT_DIM, Observation, ObservationConfig

KINDS = ("steer", "distance")
ROBOT_PARAMETERS = ("radius", "max_velocity", "max_acceleration")  # ModelConfig.robot_ranges' order
ROBOT_SCALE = (0.25, 1.0, 2.0)  # fixed physical scales of (radius [m], v_max [m/s], a_max [m/s^2]) at the input


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    kind: str = "steer"  # "steer" (out 2, bounded) or "distance" (out 1, >= 0)
    phi_hidden: tuple[int, ...] = (64,)  # φ: 4 -> 64 -> latent
    rho_hidden: tuple[int, ...] = (64,)  # ρ: latent -> 64 -> latent
    psi_hidden: tuple[int, ...] = (64,)  # Ψ: 2*latent + 4 (goal) + 2 (own velocity) -> 64 -> out
    latent: int = 16  # width of φ and ρ outputs
    max_neighbors: int = 6  # must match the ObservationConfig of the data
    max_obstacles: int = 6
    max_acceleration: float = 0.5  # steer bound [m/s^2]
    position_scale: float = 3.0  # [m], r_sense
    velocity_scale: float = 0.5  # [m/s], v_max
    distance_scale: float = 1.0  # distance output unit (cost-to-go in m^2/s^3)
    # The robots the head was trained on: (low, high) of radius [m], v_max [m/s], a_max [m/s^2]. Heads saved before
    # this field were trained on the paper's robot alone, which is the default.
    robot_ranges: tuple = ((0.125, 0.125), (0.5, 0.5), (0.5, 0.5))
    # Robot parameters as inputs: each neighbour's (radius, v_max, a_max) beside its relative state, the robot's own
    # in its encoding, and the steer bound its own a_max. Off in heads saved before it (they read none).
    robot_features: bool = False

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"ModelConfig.kind must be one of {KINDS}, got {self.kind!r}")

    @property
    def encoding_width(self) -> int:
        """Width of :meth:`DeepSets.encode`'s output: both sets' ρ outputs (and the robot's own parameters)."""
        return 2 * self.latent + (ROBOT_DIM if self.robot_features else 0)

    @property
    def neighbor_dim(self) -> int:
        """Width of one neighbour element at φ_V's input."""
        return ELEMENT_DIM + (ROBOT_DIM if self.robot_features else 0)

    @property
    def out_dim(self) -> int:
        if self.kind == "distance":
            return 1
        return 2

    def check_observation_config(self, obs_cfg: ObservationConfig) -> None:
        """Raise ValueError when observations of ``obs_cfg`` do not fit this model."""
        if (obs_cfg.max_neighbors, obs_cfg.max_obstacles) != (self.max_neighbors, self.max_obstacles):
            raise ValueError(
                f"observation sizes (max_neighbors={obs_cfg.max_neighbors}, max_obstacles={obs_cfg.max_obstacles})"
                f" do not match the model (max_neighbors={self.max_neighbors}, max_obstacles={self.max_obstacles})"
            )

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        d = dict(d)
        # Heads exported before the multi-mode option was removed say "modes": 1 (docs/notes).
        if d.pop("modes", 1) != 1:
            raise ValueError("multi-mode steer heads (modes > 1) are no longer supported")
        for k in ("phi_hidden", "rho_hidden", "psi_hidden"):
            if k in d:
                d[k] = tuple(d[k])
        if "robot_ranges" in d:
            d["robot_ranges"] = tuple(tuple(float(x) for x in r) for r in d["robot_ranges"])
        return cls(**d)


def config_for(kind: str, obs_cfg: ObservationConfig, **overrides) -> ModelConfig:
    """A ModelConfig whose set sizes match ``obs_cfg``."""
    return ModelConfig(kind=kind, max_neighbors=obs_cfg.max_neighbors, max_obstacles=obs_cfg.max_obstacles,
                       position_scale=obs_cfg.r_sense, **overrides)


class MLP(nnx.Module):
    """ReLU between layers, none after the last (the caller adds its own head)."""

    def __init__(self, sizes: tuple[int, ...], *, rngs: nnx.Rngs):
        # Named attributes rather than a list: the checkpoint's keys stay strings.
        self.depth = len(sizes) - 1
        for k in range(self.depth):
            setattr(self, f"linear{k}", nnx.Linear(sizes[k], sizes[k + 1], rngs=rngs))

    def __call__(self, x):
        for k in range(self.depth):
            x = getattr(self, f"linear{k}")(x)
            if k < self.depth - 1:
                x = nnx.relu(x)
        return x


def _masked_sum(h: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
    """Sum h [..., K, D] over K where mask [..., K] is True."""
    return jnp.sum(jnp.where(mask[..., None], h, 0.0), axis=-2)


class DeepSets(nnx.Module):
    """Observation with any leading axes [...] -> [..., 2] (steer) or [...] (distance)."""

    def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
        self.cfg = cfg
        z = cfg.latent
        self.phi_obstacle = MLP((ELEMENT_DIM, *cfg.phi_hidden, z), rngs=rngs)
        self.rho_obstacle = MLP((z, *cfg.rho_hidden, z), rngs=rngs)
        self.phi_neighbor = MLP((cfg.neighbor_dim, *cfg.phi_hidden, z), rngs=rngs)
        self.rho_neighbor = MLP((z, *cfg.rho_hidden, z), rngs=rngs)
        self.psi = MLP((cfg.encoding_width + ELEMENT_DIM + 2, *cfg.psi_hidden, cfg.out_dim), rngs=rngs)

    def _scale(self, e: jnp.ndarray) -> jnp.ndarray:
        s = jnp.asarray([self.cfg.position_scale] * 2 + [self.cfg.velocity_scale] * 2, e.dtype)
        return e / s

    def _robots(self, params: jnp.ndarray) -> jnp.ndarray:
        return params / jnp.asarray(ROBOT_SCALE, params.dtype)

    def encode(self, obs: Observation) -> jnp.ndarray:
        """The set encodings [ρ_Ω(Σφ_Ω); ρ_V(Σφ_V)] (and, with robot features, the robot's own scaled parameters):
        [..., encoding_width]. Reads only the sets and the robots' parameters, never the goal part or velocity."""
        # φ's last layer is linear, so it is followed by the ReLU that GLAS puts before the sum.
        h_o = nnx.relu(self.phi_obstacle(self._scale(obs.obstacles)))
        neighbors = self._scale(obs.neighbors)
        if self.cfg.robot_features:
            if obs.robot is None or obs.neighbor_robot is None:
                raise ValueError("a head with robot features needs the robots' parameters in the observation")
            neighbors = jnp.concatenate([neighbors, self._robots(obs.neighbor_robot)], axis=-1)
        h_v = nnx.relu(self.phi_neighbor(neighbors))
        s_o = nnx.relu(self.rho_obstacle(_masked_sum(h_o, obs.obstacle_mask)))
        s_v = nnx.relu(self.rho_neighbor(_masked_sum(h_v, obs.neighbor_mask)))
        parts = [s_o, s_v] + ([self._robots(obs.robot)] if self.cfg.robot_features else [])
        return jnp.concatenate(parts, axis=-1)

    def psi_features(self, enc: jnp.ndarray, goal: jnp.ndarray, velocity: jnp.ndarray) -> jnp.ndarray:
        """Raw Ψ output [..., out_dim] from enc [..., 2 * latent], goal [..., 4], velocity [..., 2]."""
        v = velocity / self.cfg.velocity_scale
        return self.psi(jnp.concatenate([enc, self._scale(goal), v], axis=-1))

    def features(self, obs: Observation) -> jnp.ndarray:
        """The raw Ψ output [..., out_dim] before the bounding head."""
        return self.psi_features(self.encode(obs), obs.goal, obs.velocity)

    def head(self, enc: jnp.ndarray, goal: jnp.ndarray, velocity: jnp.ndarray) -> jnp.ndarray:
        """Ψ and the bounding head on cached encodings: [..., 2] (steer) or [...] (distance)."""
        z = self.psi_features(enc, goal, velocity)
        if self.cfg.kind == "steer":
            # With robot features the bound is the robot's own a_max, the last entry of its encoding.
            bound = enc[..., -1:] * ROBOT_SCALE[2] if self.cfg.robot_features else self.cfg.max_acceleration
            return bound_norm(z, bound)
        return self.cfg.distance_scale * jax.nn.softplus(z[..., 0])

    def __call__(self, obs: Observation) -> jnp.ndarray:
        return self.head(self.encode(obs), obs.goal, obs.velocity)


def bound_norm(z: jnp.ndarray, bound: float) -> jnp.ndarray:
    """Radial squash z [..., 2] -> bound * tanh(‖z‖) z/‖z‖, so ‖out‖ < bound."""
    n = jnp.sqrt(jnp.sum(z**2, axis=-1, keepdims=True) + 1e-12)
    return bound * jnp.tanh(n) / n * z


def init_model(cfg: ModelConfig, seed: int) -> DeepSets:
    return DeepSets(cfg, rngs=nnx.Rngs(seed))


def abstract_state(cfg: ModelConfig) -> nnx.State:
    """The model's state as ShapeDtypeStructs (no parameter values computed)."""
    return nnx.state(nnx.eval_shape(lambda: DeepSets(cfg, rngs=nnx.Rngs(0))))


def _merged(cfg: ModelConfig, params: dict) -> DeepSets:
    graphdef, state = nnx.split(nnx.eval_shape(lambda: DeepSets(cfg, rngs=nnx.Rngs(0))))
    nnx.replace_by_pure_dict(state, params)
    return nnx.merge(graphdef, state)


def apply_params(cfg: ModelConfig, params: dict, obs: Observation) -> jnp.ndarray:
    """Pure function of the pure-dict params (``nnx.to_pure_dict``): jit- and grad-friendly."""
    return _merged(cfg, params)(obs)


def encode_params(cfg: ModelConfig, params: dict, obs: Observation) -> jnp.ndarray:
    """The encoder alone, a pure function: obs [...] -> enc [..., cfg.encoding_width]."""
    return _merged(cfg, params).encode(obs)


def head_params(cfg: ModelConfig, params: dict, enc: jnp.ndarray, goal: jnp.ndarray,
                velocity: jnp.ndarray) -> jnp.ndarray:
    """Ψ and the bounding head alone, a pure function of (enc, goal [..., 4], velocity [..., 2])."""
    return _merged(cfg, params).head(enc, goal, velocity)


def init_params(cfg: ModelConfig, seed: int) -> dict:
    return nnx.to_pure_dict(nnx.state(init_model(cfg, seed)))
