"""Problem model: instances (host side, numpy) and padded problem pytrees (device side, JAX).

An :class:`Instance` is what an instance file says: workspace, axis-aligned boxes, and N
robots with start, goal and physical bounds. :func:`to_problem` turns one instance into a
:class:`Problem` pytree; :func:`stack_problems` pads obstacles and stacks instances with the
same N into one batched pytree with a leading map axis ``B``, ready for ``jax.vmap``.

Units: metres, seconds. Robot state rows are ``[x, y, vx, vy]``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import reprlib
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import yaml
from flax import struct

from ldh_jax.core.errors import InputError, check_finite
from ldh_jax.core.fileio import atomic_write_text, safe_dump_yaml, safe_load_yaml
from ldh_jax.instances.robots import DEFAULT_GOAL_RADIUS, ROBOT_TYPES

PARAMETER_KEYS = ("robot_radius", "max_velocity", "max_acceleration", "goal_radius")
MAX_ROBOTS = 1024  # far above what joint-space planning handles; a guard against runaway files


@dataclasses.dataclass(frozen=True)
class Instance:
    """One planning instance, as read from a db-CBS style YAML file."""

    workspace_min: np.ndarray  # [2]
    workspace_max: np.ndarray  # [2]
    box_lo: np.ndarray  # [M, 2] lower-left corners of obstacle boxes
    box_hi: np.ndarray  # [M, 2] upper-right corners
    starts: np.ndarray  # [N, 4]
    goals: np.ndarray  # [N, 4]
    robot_types: tuple[str, ...]  # [N]
    radius: np.ndarray  # [N] disc radius
    max_velocity: np.ndarray  # [N]
    max_acceleration: np.ndarray  # [N]
    goal_radius: float = DEFAULT_GOAL_RADIUS  # per-robot squared-distance tolerance
    name: str = "instance"
    parameters: dict = dataclasses.field(default_factory=dict)  # the file's overrides
    meta: dict = dataclasses.field(default_factory=dict)  # the file's ``meta:`` block (e.g. how it was generated)

    @property
    def num_robots(self) -> int:
        return int(self.starts.shape[0])

    @property
    def num_obstacles(self) -> int:
        return int(self.box_lo.shape[0])

    @property
    def goal_threshold(self) -> float:
        """Joint goal set threshold: sum_i ||x^i - g^i||^2 <= goal_threshold."""
        return self.goal_radius * self.num_robots


def _field(d: Any, key: str, source: str, path: str) -> Any:
    if not isinstance(d, dict):
        raise InputError(source, path or "<root>", "expected a mapping")
    if key not in d:
        raise InputError(source, f"{path}.{key}" if path else key, "missing field")
    return d[key]


def _number(value: Any, source: str, field: str) -> float:
    # YAML numbers only: true/false and quoted strings are not numbers, though float() takes them.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(source, field, f"expected a number, got {reprlib.repr(value)}")
    try:
        return float(value)
    except OverflowError:  # an integer beyond float range
        raise InputError(source, field, "number out of range") from None


def _vector(value: Any, length: int, source: str, field: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise InputError(source, field, f"expected a list of {length} numbers, got {reprlib.repr(value)}")
    arr = np.asarray([_number(v, source, field) for v in value], dtype=np.float64)
    check_finite(arr, source, field)
    return arr


def _positive(value: Any, source: str, field: str) -> float:
    x = _number(value, source, field)
    if not math.isfinite(x) or x <= 0:
        raise InputError(source, field, f"must be a positive finite number, got {reprlib.repr(value)}")
    return x


def instance_from_dict(data: Any, source: str = "<dict>", name: str | None = None) -> Instance:
    """Parse the db-CBS instance layout; raise :class:`InputError` naming the bad field."""
    env = _field(data, "environment", source, "")
    wmin = _vector(_field(env, "min", source, "environment"), 2, source, "environment.min")
    wmax = _vector(_field(env, "max", source, "environment"), 2, source, "environment.max")
    if np.any(wmax <= wmin):
        raise InputError(source, "environment.max", "must exceed environment.min")
    obstacles = env.get("obstacles")
    obstacles = [] if obstacles is None else obstacles  # absent or empty: no boxes
    if not isinstance(obstacles, list):
        raise InputError(source, "environment.obstacles", f"expected a list, got {reprlib.repr(obstacles)}")
    lo, hi = [], []
    for k, ob in enumerate(obstacles):
        f = f"environment.obstacles[{k}]"
        kind = _field(ob, "type", source, f)
        if kind != "box":
            raise InputError(source, f + ".type", f"unknown obstacle type {reprlib.repr(kind)} (only 'box')")
        c = _vector(_field(ob, "center", source, f), 2, source, f + ".center")
        s = _vector(_field(ob, "size", source, f), 2, source, f + ".size")
        if np.any(s <= 0):
            raise InputError(source, f + ".size", "must be positive")
        if np.any(c - s / 2 < wmin - 1e-9) or np.any(c + s / 2 > wmax + 1e-9):
            raise InputError(source, f, f"box [{(c - s / 2).tolist()}, {(c + s / 2).tolist()}] is not inside the workspace")
        lo.append(c - s / 2)
        hi.append(c + s / 2)

    params = data.get("parameters")
    params = {} if params is None else params  # an empty list, 0 or "" is malformed, not "none given"
    if not isinstance(params, dict):
        raise InputError(source, "parameters", "expected a mapping")
    over, per_type = {}, {}
    for key, value in params.items():
        if isinstance(value, dict):  # a robot type's own parameters (a new type, or a known one changed)
            per_type[str(key)] = _type_parameters(str(key), value, source)
        elif key not in PARAMETER_KEYS:
            raise InputError(source, f"parameters.{key}", f"unknown parameter (known: {', '.join(PARAMETER_KEYS)}, "
                                                          "or a robot type's mapping of them)")
        else:
            over[key] = _positive(value, source, f"parameters.{key}")

    robots = _field(data, "robots", source, "")
    if not isinstance(robots, list) or len(robots) == 0:
        raise InputError(source, "robots", f"expected a non-empty list of robots, got {reprlib.repr(robots)}")
    if len(robots) > MAX_ROBOTS:
        raise InputError(source, "robots", f"{len(robots)} robots; at most {MAX_ROBOTS} are supported")
    starts, goals, types, radius, vmax, amax = [], [], [], [], [], []
    for i, r in enumerate(robots):
        f = f"robots[{i}]"
        rtype = _field(r, "type", source, f)
        if not isinstance(rtype, str) or (rtype not in ROBOT_TYPES and rtype not in per_type):
            known = ", ".join(list(ROBOT_TYPES) + [t for t in per_type if t not in ROBOT_TYPES])
            raise InputError(source, f + ".type", f"unknown robot type {reprlib.repr(rtype)} (known: {known}; a new "
                                                  "type is defined under parameters)")
        starts.append(_vector(_field(r, "start", source, f), 4, source, f + ".start"))
        goals.append(_vector(_field(r, "goal", source, f), 4, source, f + ".goal"))
        types.append(rtype)
        # The type's own parameters, then the file's for every robot, then the type's defaults.
        own, rt = per_type.get(rtype, {}), ROBOT_TYPES.get(rtype)
        for out, key, attr in ((radius, "robot_radius", "radius"), (vmax, "max_velocity", "max_velocity"),
                               (amax, "max_acceleration", "max_acceleration")):
            out.append(own.get(key, over.get(key, getattr(rt, attr, None))))

    inst = Instance(
        workspace_min=wmin,
        workspace_max=wmax,
        box_lo=np.asarray(lo, dtype=np.float64).reshape(-1, 2),
        box_hi=np.asarray(hi, dtype=np.float64).reshape(-1, 2),
        starts=np.stack(starts),
        goals=np.stack(goals),
        robot_types=tuple(types),
        radius=np.asarray(radius),
        max_velocity=np.asarray(vmax),
        max_acceleration=np.asarray(amax),
        goal_radius=over.get("goal_radius", DEFAULT_GOAL_RADIUS),
        name=name or "instance",
        parameters={**over, **per_type},
        meta=_meta(data.get("meta"), source),
    )
    check_endpoints(inst, source)
    return inst


ROBOT_KEYS = ("robot_radius", "max_velocity", "max_acceleration")  # what a robot type's block may set


def _type_parameters(name: str, block: dict, source: str) -> dict:
    """``parameters.<type>``: a robot type's radius and bounds (all three for a type ldh_jax does not know)."""
    f = f"parameters.{name}"
    for key in block:
        if key not in ROBOT_KEYS:
            raise InputError(source, f"{f}.{key}", f"unknown robot parameter (known: {', '.join(ROBOT_KEYS)})")
    vals = {k: _positive(v, source, f"{f}.{k}") for k, v in block.items()}
    if name not in ROBOT_TYPES and set(vals) != set(ROBOT_KEYS):
        missing = ", ".join(k for k in ROBOT_KEYS if k not in vals)
        raise InputError(source, f, f"a robot type ldh_jax does not know needs {', '.join(ROBOT_KEYS)} (missing: "
                                    f"{missing})")
    return vals


def _meta(value: Any, source: str) -> dict:
    """The optional ``meta:`` block: a mapping of names to scalars (kept as read, never interpreted)."""
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(isinstance(v, (str, int, float, bool)) for v in value.values()):
        raise InputError(source, "meta", "expected a mapping of names to numbers or strings")
    return {str(k): v for k, v in value.items()}


def point_box_distances(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Host-side distance from one point [2] to each box ([M, 2] corners) -> [M]."""
    d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return np.sqrt(np.sum(d * d, axis=-1))


def check_endpoints(inst: Instance, source: str | None = None) -> None:
    """Starts and goals must lie inside the workspace, off obstacles, apart, within v_max."""

    for kind, states in (("start", inst.starts), ("goal", inst.goals)):
        for i in range(inst.num_robots):
            f = f"robots[{i}].{kind}"
            p, v, r = states[i, :2], states[i, 2:], inst.radius[i]
            if np.any(p - r < inst.workspace_min - 1e-9) or np.any(p + r > inst.workspace_max + 1e-9):
                raise InputError(source, f, f"robot disc (r={r:g}) at {p.tolist()} is outside the workspace")
            if np.linalg.norm(v) > inst.max_velocity[i] + 1e-9:
                raise InputError(source, f, f"speed {np.linalg.norm(v):.3g} exceeds max_velocity {inst.max_velocity[i]:g}")
            if inst.num_obstacles:
                d = point_box_distances(p, inst.box_lo, inst.box_hi)
                k = int(np.argmin(d))
                if d[k] < r:
                    raise InputError(source, f, f"robot disc at {p.tolist()} collides with environment.obstacles[{k}]")
        gap = np.linalg.norm(states[:, None, :2] - states[None, :, :2], axis=-1)  # [N, N]
        overlap = np.triu(gap < inst.radius[:, None] + inst.radius[None, :], 1)
        if overlap.any():
            i, j = np.argwhere(overlap)[0]
            raise InputError(source, f"robots[{j}].{kind}", f"robot {j} overlaps robot {i} (distance {gap[i, j]:.3g})")


def load_instance(path: str | os.PathLike) -> Instance:
    """Read an instance file; raise :class:`InputError` (one line, naming file and field)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = safe_load_yaml(fh)
    except OSError as err:
        raise InputError(path, None, f"cannot read file ({err.strerror})") from None
    except UnicodeDecodeError:
        raise InputError(path, None, "not a UTF-8 text file") from None
    except RecursionError:
        raise InputError(path, None, "malformed YAML (nested too deeply)") from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else None
        raise InputError(path, where, "malformed YAML") from None
    stem = os.path.splitext(os.path.basename(path))[0]
    return instance_from_dict(data, source=path, name=stem)


def instance_to_dict(inst: Instance) -> dict:
    centers = (inst.box_lo + inst.box_hi) / 2
    sizes = inst.box_hi - inst.box_lo
    out = {
        "environment": {
            "min": [float(x) for x in inst.workspace_min],
            "max": [float(x) for x in inst.workspace_max],
            "obstacles": [
                {"type": "box", "center": [float(x) for x in c], "size": [float(x) for x in s]}
                for c, s in zip(centers, sizes)
            ],
        },
        "robots": [
            {"type": t, "start": [float(x) for x in s], "goal": [float(x) for x in g]}
            for t, s, g in zip(inst.robot_types, inst.starts, inst.goals)
        ],
    }
    if inst.parameters:
        out["parameters"] = {k: {kk: float(vv) for kk, vv in v.items()} if isinstance(v, dict) else float(v)
                             for k, v in inst.parameters.items()}
    if inst.meta:
        out["meta"] = dict(inst.meta)
    return out


def save_instance(inst: Instance, path: str | os.PathLike) -> None:
    atomic_write_text(path, safe_dump_yaml(instance_to_dict(inst)))


@struct.dataclass
class Problem:
    """Device-side problem. Unbatched shapes shown; a batch adds a leading ``B`` axis."""

    workspace_min: jnp.ndarray  # [2]
    workspace_max: jnp.ndarray  # [2]
    box_lo: jnp.ndarray  # [M, 2] (padded boxes are masked out)
    box_hi: jnp.ndarray  # [M, 2]
    box_mask: jnp.ndarray  # [M] bool, True for real boxes
    start: jnp.ndarray  # [N, 4]
    goal: jnp.ndarray  # [N, 4]
    radius: jnp.ndarray  # [N]
    max_velocity: jnp.ndarray  # [N]
    max_acceleration: jnp.ndarray  # [N]
    goal_threshold: jnp.ndarray  # [] joint goal set: sum_i ||x^i - g^i||^2 <= goal_threshold
    # Geodesic guidance (ldh_jax.learned.guidance.with_fields), None without it: each robot's cost-to-go
    # to its goal on a G x G grid from workspace_min [N, G, G] (metres), and the grid's cell size [].
    guide: Optional[jnp.ndarray] = None
    guide_cell: Optional[jnp.ndarray] = None

    @property
    def num_robots(self) -> int:
        return self.start.shape[-2]


# Padded boxes sit far outside any workspace; the mask also removes them from every check.
_PAD_BOX = 1e6


def problem_arrays(inst: Instance, max_obstacles: int | None = None) -> Problem:
    """One instance as a :class:`Problem` of host (numpy) arrays, its boxes padded to ``max_obstacles``."""
    m = inst.num_obstacles
    cap = max(1, m if max_obstacles is None else max_obstacles)
    if cap < m:
        raise ValueError(f"max_obstacles={cap} < {m} boxes in {inst.name}")
    lo = np.full((cap, 2), _PAD_BOX, np.float32)
    hi = np.full((cap, 2), _PAD_BOX + 1.0, np.float32)
    lo[:m], hi[:m] = inst.box_lo, inst.box_hi
    mask = np.zeros(cap, bool)
    mask[:m] = True
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return Problem(
        workspace_min=f32(inst.workspace_min),
        workspace_max=f32(inst.workspace_max),
        box_lo=lo,
        box_hi=hi,
        box_mask=mask,
        start=f32(inst.starts),
        goal=f32(inst.goals),
        radius=f32(inst.radius),
        max_velocity=f32(inst.max_velocity),
        max_acceleration=f32(inst.max_acceleration),
        goal_threshold=f32(inst.goal_threshold),
    )


def to_problem(inst: Instance, max_obstacles: int | None = None) -> Problem:
    """Convert one instance, padding its boxes to ``max_obstacles`` (>= 1 so shapes are static).

    The arrays are built on the host and transferred in one ``device_put``: no per-shape
    compilation, as converting each one with ``jnp.asarray`` would cost.
    """
    return jax.device_put(problem_arrays(inst, max_obstacles))


def stack_problems(instances: Sequence[Instance], max_obstacles: int | None = None, *, host: bool = False) -> Problem:
    """Stack instances with the same robot count into one padded batch ``[B, ...]``.

    Stacked on the host and transferred once (``host=True``: left as numpy arrays, for a
    caller that adjusts them before placing them itself).
    """
    if not instances:
        raise ValueError("stack_problems needs at least one instance")
    ns = {inst.num_robots for inst in instances}
    if len(ns) != 1:
        raise ValueError(f"a batch needs one robot count, got {sorted(ns)}; group maps by N first")
    cap = max_obstacles or max(1, max(inst.num_obstacles for inst in instances))
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *[problem_arrays(inst, cap) for inst in instances])
    return stacked if host else jax.device_put(stacked)


def jax_tree_stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
