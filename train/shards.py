"""Sharded observation -> target datasets (npz), shared by the expert data and the rollouts.

A shard is one ``.npz`` holding padded observations (the fields of
:class:`ldh_jax.learned.observation.Observation`, with a leading point axis ``P``), a ``target``
array ([P, 2] accelerations for steer, [P] cost-to-go for distance), and ``obs_config``,
the JSON of the :class:`ObservationConfig` that made them. Shards are written atomically
(:mod:`ldh_jax.core.fileio`), so a file that exists is complete.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import zipfile

import numpy as np

from ldh_jax.core.errors import InputError
from ldh_jax.core.fileio import atomic_save_npz
from ldh_jax.learned.observation import Observation, ObservationConfig

OBS_FIELDS = ("goal", "neighbors", "neighbor_mask", "obstacles", "obstacle_mask", "velocity")
# The robots' parameters (Observation.robot, .neighbor_robot) under these shard keys ("robot" is the robot's
# index in train.data's shards): in shards written since they were observed; a set of shards has them only if
# every shard does.
ROBOT_FIELDS = {"robot": "robot_params", "neighbor_robot": "neighbor_params"}


def write_shard(path: str, obs: Observation, target: np.ndarray, obs_cfg: ObservationConfig, **extra) -> None:
    """Write one shard atomically. ``extra`` arrays (e.g. map ids) are stored alongside."""
    arrays = {f: np.asarray(getattr(obs, f)) for f in OBS_FIELDS}
    arrays.update({key: np.asarray(getattr(obs, f)) for f, key in ROBOT_FIELDS.items() if getattr(obs, f) is not None})
    arrays["target"] = np.asarray(target, np.float32)
    arrays["obs_config"] = np.asarray(json.dumps(dataclasses.asdict(obs_cfg)))
    arrays.update({k: np.asarray(v) for k, v in extra.items()})
    atomic_save_npz(path, **arrays)


def read_shard(path: str) -> tuple[Observation, np.ndarray, ObservationConfig]:
    """Read one shard; corrupt or incomplete files raise :class:`InputError` naming the field."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [f for f in OBS_FIELDS + ("target", "obs_config") if f not in z.files]
            if missing:
                raise InputError(path, missing[0], "missing array in shard")
            arrays = {f: z[f] for f in OBS_FIELDS + ("target",)}
            arrays.update({f: z[key] for f, key in ROBOT_FIELDS.items() if key in z.files})
            cfg = ObservationConfig(**json.loads(str(z["obs_config"])))
    except InputError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, TypeError) as err:
        raise InputError(path, None, f"corrupt or unreadable shard ({type(err).__name__})") from None
    p = len(arrays["target"])
    for f in OBS_FIELDS + tuple(f for f in ROBOT_FIELDS if f in arrays):
        if len(arrays[f]) != p:
            raise InputError(path, f, f"has {len(arrays[f])} rows, target has {p}")
    if not all(np.all(np.isfinite(arrays[f])) for f in ("goal", "neighbors", "obstacles", "velocity", "target")):
        raise InputError(path, "target", "shard contains NaN or inf")
    robots = {f: arrays[f] for f in ROBOT_FIELDS} if all(f in arrays for f in ROBOT_FIELDS) else {}
    return Observation(**{f: arrays[f] for f in OBS_FIELDS}, **robots), arrays["target"], cfg


def list_shards(directory: str) -> list[str]:
    return sorted(glob.glob(os.path.join(directory, "**", "*.npz"), recursive=True))


def load_shards(directory) -> tuple[Observation, np.ndarray, ObservationConfig]:
    """Concatenate every shard under ``directory`` (or each of several); all must share one ObservationConfig."""
    dirs = [directory] if isinstance(directory, (str, os.PathLike)) else list(directory)
    paths = []
    for d in dirs:
        found = list_shards(d)
        if not found:
            raise InputError(d, None, "no data shards (*.npz) found")
        paths += found
    obs_list, targets, cfg = [], [], None
    for path in paths:
        obs, target, c = read_shard(path)
        if cfg is None:
            cfg = c
        elif c != cfg:
            raise InputError(path, "obs_config", f"{c} differs from the first shard's {cfg}")
        obs_list.append(obs)
        targets.append(target)
    fields = OBS_FIELDS + (tuple(ROBOT_FIELDS) if all(o.robot is not None for o in obs_list) else ())
    cat = {f: np.concatenate([getattr(o, f) for o in obs_list]) for f in fields}
    return Observation(**cat), np.concatenate(targets), cfg


def load_extras(directory, names: tuple[str, ...]) -> dict[str, np.ndarray | None]:
    """Per-point extra arrays (``map_index``, ``weight``, ...) of every shard, in the order of
    :func:`load_shards`. A name missing from any shard gives None. ``group`` is added: a map
    id unique across shards (shard number * 2^20 + map_index), or None without map indices.
    An npz member is read only when asked for, so this touches only these small arrays."""
    dirs = [directory] if isinstance(directory, (str, os.PathLike)) else list(directory)
    paths = [p for d in dirs for p in list_shards(d)]
    wanted = tuple(dict.fromkeys((*names, "map_index")))
    parts: dict[str, list] = {n: [] for n in wanted}
    for k, path in enumerate(paths):
        with np.load(path, allow_pickle=False) as z:
            for n in wanted:
                if n in z.files:
                    parts[n].append(z[n].astype(np.int64) + (k << 20) if n == "map_index" else z[n])
    full = {n: np.concatenate(v) if paths and len(v) == len(paths) else None for n, v in parts.items()}
    return {**{n: full[n] for n in names}, "group": full["map_index"]}
