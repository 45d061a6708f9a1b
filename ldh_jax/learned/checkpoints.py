"""Learned heads as pure functions: checkpoints -> ``SteerFn`` / ``DistanceFn``.

A head checkpoint is an Orbax ``CheckpointManager`` directory whose steps hold the items

* ``params``: the model's pure-dict parameters (``nnx.to_pure_dict``);
* ``meta``: JSON with ``model_config``, ``obs_config`` and free-form ``info``;
* ``train`` (training checkpoints only): optimizer state and epoch, for resuming.

A training workdir (``W/checkpoints``) and an exported head (``ldh_jax/pretrained/steer``)
both load here; the best step by validation loss is used when metrics were saved.

``SteerFn``: Observation with leading axes [...] -> accelerations [..., 2] (‖u‖ < a_max).
``DistanceFn``: Observation [...] -> cost-to-go [...] (>= 0).
Both are jitted functions of the observation only, so the planner can call them inside
its own ``jit``/``vmap`` with one network call per step. A loaded head is a
:class:`HeadFn`, which is also a :class:`ldh_jax.learned.types.SplitHead`: its ``encode`` and
``psi`` let the planner cache each tree node's set encodings (see :mod:`ldh_jax.learned.models`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import os
from importlib import resources
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import struct

from ldh_jax.core.errors import InputError
from ldh_jax.learned.models import ModelConfig, abstract_state, apply_params, encode_params, head_params
from ldh_jax.learned.observation import Observation, ObservationConfig
from ldh_jax.learned.types import DistanceFn, SteerFn

PARAMS, TRAIN, META = "params", "train", "meta"
CHECKPOINT_SUBDIR = "checkpoints"  # inside a training workdir


def pretrained_dir(kind: str) -> str:
    """Directory of the shipped head ``kind`` ("steer" or "distance") inside the package."""
    return str(resources.files("ldh_jax") / "pretrained" / kind)


@dataclasses.dataclass(frozen=True)
class Head:
    model_cfg: ModelConfig
    obs_cfg: ObservationConfig
    params: Any  # pure dict of arrays
    step: int
    path: str
    info: dict

    def __call__(self, obs: Observation) -> jnp.ndarray:
        return self.fn(obs)

    @property
    def fn(self) -> "HeadFn":
        """A pure function of the observation with the parameters bound as arguments."""
        return HeadFn(self.model_cfg, self.params)


@struct.dataclass
class HeadFn:
    """A learned head as a pytree: ``fn(obs)``, or ``fn.psi(fn.encode(obs), goal, velocity)``.

    The parameters are its leaves, so inside the planner's jitted kernel they are traced
    arguments, not constants baked into it; the model config is static, so heads with the
    same config share one compiled kernel. Shapes as in :class:`ldh_jax.learned.types.SplitHead`.
    """

    model_cfg: ModelConfig = struct.field(pytree_node=False)
    params: Any  # pure dict of arrays

    @property
    def encoding_width(self) -> int:
        return self.model_cfg.encoding_width

    def __call__(self, obs: Observation) -> jnp.ndarray:
        _check_shapes(self.model_cfg, obs)
        return _apply_jit(self.model_cfg, self.params, obs)

    def encode(self, obs: Observation) -> jnp.ndarray:
        _check_shapes(self.model_cfg, obs)
        return _encode_jit(self.model_cfg, self.params, obs)

    def psi(self, enc: jnp.ndarray, goal: jnp.ndarray, velocity: jnp.ndarray) -> jnp.ndarray:
        return _psi_jit(self.model_cfg, self.params, enc, goal, velocity)


@functools.partial(jax.jit, static_argnums=0)
def _apply_jit(cfg: ModelConfig, params, obs: Observation) -> jnp.ndarray:
    return apply_params(cfg, params, obs)


@functools.partial(jax.jit, static_argnums=0)
def _encode_jit(cfg: ModelConfig, params, obs: Observation) -> jnp.ndarray:
    return encode_params(cfg, params, obs)


@functools.partial(jax.jit, static_argnums=0)
def _psi_jit(cfg: ModelConfig, params, enc, goal, velocity) -> jnp.ndarray:
    return head_params(cfg, params, enc, goal, velocity)


def _check_shapes(cfg: ModelConfig, obs: Observation) -> None:
    kn, ko = obs.neighbors.shape[-2], obs.obstacles.shape[-2]
    if (kn, ko) != (cfg.max_neighbors, cfg.max_obstacles):
        raise ValueError(
            f"observation has {kn} neighbour and {ko} obstacle slots; the model expects "
            f"max_neighbors={cfg.max_neighbors}, max_obstacles={cfg.max_obstacles}"
        )


def resolve_checkpoint_dir(path: str | os.PathLike) -> str:
    """A workdir (with ``checkpoints/``) or a checkpoint directory -> the checkpoint directory."""
    path = os.path.abspath(os.fspath(path))
    sub = os.path.join(path, CHECKPOINT_SUBDIR)
    return sub if os.path.isdir(sub) else path


def make_manager(directory: str, *, train: bool, read_only: bool = False) -> ocp.CheckpointManager:
    """A manager keeping the latest and the best (lowest ``val_loss``) steps."""
    names = (PARAMS, TRAIN, META) if train else (PARAMS, META)
    policy = ocp.checkpoint_managers.AnyPreservationPolicy([
        ocp.checkpoint_managers.LatestN(n=1),
        ocp.checkpoint_managers.BestN(get_metric_fn=lambda m: m["val_loss"], reverse=True, n=1),
    ])
    # best_fn is what makes Orbax write each step's metrics to disk (the policy alone keeps them in
    # memory), so that best_step finds the lowest validation loss after a restart or an export.
    options = ocp.CheckpointManagerOptions(
        preservation_policy=policy, best_fn=lambda m: m["val_loss"], best_mode="min",
        enable_async_checkpointing=False, read_only=read_only, create=not read_only,
    )
    return ocp.CheckpointManager(directory, options=options, item_names=names)


def best_step(mngr: ocp.CheckpointManager) -> int | None:
    """Step with the lowest saved ``val_loss`` (the latest when none carries metrics)."""
    steps = mngr.all_steps()
    scored = []
    for s in steps:
        m = mngr.metrics(s)
        if m and "val_loss" in m:
            scored.append((float(m["val_loss"]), s))
    if scored:
        return min(scored)[1]
    return max(steps) if steps else None


def read_meta(mngr: ocp.CheckpointManager, step: int, source: str) -> dict:
    try:
        meta = mngr.restore(step, args=ocp.args.Composite(**{META: ocp.args.JsonRestore()}))[META]
    except Exception as err:  # Orbax raises many types for damaged files
        raise InputError(source, META, f"corrupt or unreadable checkpoint metadata at step {step} ({type(err).__name__})") from None
    if not isinstance(meta, dict) or "model_config" not in meta or "obs_config" not in meta:
        raise InputError(source, META, "checkpoint metadata lacks model_config/obs_config")
    return meta


@contextlib.contextmanager
def _quiet_absl():
    """Orbax logs a warning for every read-only manager; loading a head is not news."""
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def load_head(path: str | os.PathLike, kind: str | None = None, obs_cfg: ObservationConfig | None = None,
              step: int | None = None) -> Head:
    """Load a head checkpoint; clear :class:`InputError` for missing/corrupt/mismatched ones.

    Args:
      path: a training workdir, its ``checkpoints/`` directory, or an exported head.
      kind: "steer" or "distance"; checked against the checkpoint when given.
      obs_cfg: the ObservationConfig the caller will feed; must equal the training one.
      step: a particular step (default: best by validation loss).
    """
    with _quiet_absl():
        return _load_head(path, kind, obs_cfg, step)


def _load_head(path, kind, obs_cfg, step) -> Head:
    directory = resolve_checkpoint_dir(path)
    if not os.path.isdir(directory):
        raise InputError(str(path), None, "no such checkpoint directory")
    try:
        mngr = ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(read_only=True, create=False))
        steps = mngr.all_steps()
    except Exception as err:
        raise InputError(directory, None, f"not a readable checkpoint directory ({type(err).__name__})") from None
    if not steps:
        raise InputError(directory, None, "no checkpoint steps found (was training run?)")
    train = os.path.isdir(os.path.join(directory, str(steps[-1]), TRAIN))
    mngr = make_manager(directory, train=train, read_only=True)
    step = best_step(mngr) if step is None else step
    if step not in mngr.all_steps():
        raise InputError(directory, None, f"no checkpoint step {step} (have {list(mngr.all_steps())})")
    meta = read_meta(mngr, step, directory)
    try:
        model_cfg = ModelConfig.from_dict(meta["model_config"])
        saved_obs = ObservationConfig(**meta["obs_config"])
    except (TypeError, ValueError) as err:
        raise InputError(directory, META, f"bad model/observation config ({err})") from None
    if kind is not None and model_cfg.kind != kind:
        raise InputError(directory, "model_config.kind", f"is {model_cfg.kind!r}, expected {kind!r}")
    if obs_cfg is not None and obs_cfg != saved_obs:
        raise InputError(directory, "obs_config", f"the head was trained on {saved_obs}, but {obs_cfg} was given")
    try:
        model_cfg.check_observation_config(saved_obs)
    except ValueError as err:
        raise InputError(directory, "obs_config", str(err)) from None
    abstract = _pure_abstract(model_cfg)
    try:
        params = mngr.restore(step, args=ocp.args.Composite(**{PARAMS: ocp.args.StandardRestore(abstract)}))[PARAMS]
    except Exception as err:
        raise InputError(directory, PARAMS, f"corrupt checkpoint parameters at step {step} ({type(err).__name__}: "
                                            f"{str(err).splitlines()[0][:200] if str(err) else ''})") from None
    _check_params(params, abstract, directory)
    return Head(model_cfg, saved_obs, params, int(step), directory, dict(meta.get("info") or {}))


def _pure_abstract(cfg: ModelConfig):
    from flax import nnx

    return nnx.to_pure_dict(abstract_state(cfg))


def _check_params(params, abstract, source: str) -> None:
    got = jax.tree.map(lambda a: (tuple(a.shape), str(a.dtype)), params)
    want = jax.tree.map(lambda a: (tuple(a.shape), str(a.dtype)), abstract)
    if got != want:
        raise InputError(source, PARAMS, "parameter shapes do not match the model config")
    # On the host: a jnp check would compile two small kernels per parameter shape in every process.
    if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(params)):
        raise InputError(source, PARAMS, "parameters contain NaN or inf")


def save_head(directory: str | os.PathLike, params, model_cfg: ModelConfig, obs_cfg: ObservationConfig,
              info: dict | None = None, step: int = 0) -> str:
    """Export params as a minimal head checkpoint (no optimizer state) at ``directory``."""
    directory = os.path.abspath(os.fspath(directory))
    mngr = make_manager(directory, train=False)
    mngr.save(step, args=ocp.args.Composite(**{
        PARAMS: ocp.args.StandardSave(params),
        META: ocp.args.JsonSave(head_meta(model_cfg, obs_cfg, info)),
    }), force=True)
    mngr.wait_until_finished()
    mngr.close()
    return directory


def head_meta(model_cfg: ModelConfig, obs_cfg: ObservationConfig, info: dict | None = None) -> dict:
    return {
        "model_config": dataclasses.asdict(model_cfg),
        "obs_config": dataclasses.asdict(obs_cfg),
        "info": json.loads(json.dumps(info or {})),
    }


def export_head(workdir: str | os.PathLike, out_dir: str | os.PathLike, info: dict | None = None) -> str:
    """Copy the best step of a training workdir into a small shippable head directory."""
    head = load_head(workdir)
    merged = {**head.info, **(info or {})}
    return save_head(out_dir, head.params, head.model_cfg, head.obs_cfg, merged)


def outside_training(instances, heads, tol: float = 1e-9) -> list[str]:
    """One line per robot parameter that some robot of ``instances`` has outside the range a head was trained on,
    naming the first such robot and the heads; ``heads``: {name: head}, each a HeadFn (or a wrapper of one: its
    ``steer_fn``; analytic heads have no range). Empty where every robot lies inside.
    """
    from ldh_jax.learned.models import ROBOT_PARAMETERS

    cfgs = {name: getattr(getattr(fn, "steer_fn", fn), "model_cfg", None) for name, fn in heads.items()}
    cfgs = {name: cfg for name, cfg in cfgs.items() if cfg is not None}
    lines = []
    for k, param in enumerate(ROBOT_PARAMETERS):
        line = next((_outside_line(inst, i, param, value, out) for inst in instances
                     for i, value in enumerate(np.asarray(getattr(inst, param), float))
                     for out in [[(n, c.robot_ranges[k]) for n, c in cfgs.items()
                                  if not c.robot_ranges[k][0] - tol <= value <= c.robot_ranges[k][1] + tol]] if out),
                    None)
        if line:
            lines.append(line)
    return lines


def _outside_line(inst, i: int, param: str, value: float, out) -> str:
    ranges = ", ".join(f"{n} head [{lo:g}, {hi:g}]" for n, (lo, hi) in out)
    return (f"warning: {inst.name}: robot {i} ({inst.robot_types[i]}) has {param} {value:g}, outside the trained "
            f"range ({ranges}); planning on, every edge still checked exactly")


def load_steer(path: str | os.PathLike | None = None, obs_cfg: ObservationConfig | None = None) -> SteerFn:
    return load_head(path or pretrained_dir("steer"), "steer", obs_cfg).fn


def load_distance(path: str | os.PathLike | None = None, obs_cfg: ObservationConfig | None = None) -> DistanceFn:
    return load_head(path or pretrained_dir("distance"), "distance", obs_cfg).fn


def load_default_heads(obs_cfg: ObservationConfig | None = None) -> tuple[SteerFn, DistanceFn]:
    """The shipped (steer, distance) heads from ``ldh_jax/pretrained``."""
    return load_steer(None, obs_cfg), load_distance(None, obs_cfg)
