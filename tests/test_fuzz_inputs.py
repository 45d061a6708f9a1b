"""Malformed instance files fed to every CLI that reads them: exit 2, one line, no traceback, no output.

CLIs, run in-process through ``main(argv)``: ``ldh_jax.plan``, ``ldh_jax.validate``,
``train.expert``, ``train.rollout``, ``experiments.baselines.ompl`` (its ompl check is
patched to pass, so its loader runs with or without the extra) and ``experiments.figures``;
``ldh_jax.plan``, ``ldh_jax.validate`` and ``train.expert`` also as subprocesses. The other
CLIs read no instance files: ``experiments.evaluate``, ``experiments.sweep``, ``train.data``,
``train.dagger``, ``train.distance``, ``train.all`` and ``ldh_jax.generate`` generate their
maps, and ``experiments.swap`` plans one fixed file of the repository.

Inputs tried, each a mutation of one valid two-robot instance:

* truncated YAML: every strict prefix of the document in flow style (the cut is drawn),
  the empty file included;
* not YAML or not text: unbalanced brackets, a tab-indented block, random bytes that are
  not UTF-8, sequences nested 1000 deep;
* wrong types: a drawn field (the environment, a workspace corner, a box, its centre or a
  coordinate, the robot list, a robot, its type, start or goal or one coordinate, the
  parameters or one of them) replaced by a string, a quoted number, true, null, a list of
  the wrong length, a mapping or a bare number, whichever of these is wrong there;
* NaN and inf: ``.nan``, ``.inf`` or ``-.inf`` in a drawn number (workspace, box, start,
  goal, or a parameter);
* huge N: 1025 robots (one more than ``MAX_ROBOTS``);
* empty obstacle lists: ``obstacles: []`` is valid, so it comes with a second defect drawn
  from the others here; and obstacle lists that are ``{}``, ``""``, ``0``, ``[{}]``,
  ``[[]]`` or ``[null]``;
* boxes outside the workspace (wholly, or straddling a wall) and boxes of size <= 0;
* duplicate robots: a robot repeated, or two with the same start or the same goal, or
  discs that overlap;
* the rest: a missing environment, robot list, corner, type, start or goal; unknown robot
  and obstacle types; an unknown parameter; a top level that is a list; max <= min; a start
  outside the workspace or inside a box; a start faster than v_max.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import pathlib
import subprocess
import sys
import tempfile
from unittest import mock

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiments import figures
from experiments.baselines import ompl as baseline
from ldh_jax import plan, validate
from ldh_jax.core.errors import InputError
from ldh_jax.instances.problem import MAX_ROBOTS, load_instance
from train import expert, rollout

ROOT = pathlib.Path(__file__).resolve().parents[1]
SOLUTION = str(ROOT / "examples" / "swap2_solution.yaml")

BASE = {
    "environment": {"min": [0, 0], "max": [4, 4],
                    "obstacles": [{"type": "box", "center": [2.0, 2.0], "size": [0.5, 0.5]}]},
    "robots": [{"type": "double_integrator", "start": [1.0, 1.0, 0.0, 0.0], "goal": [3.0, 3.0, 0.0, 0.0]},
               {"type": "double_integrator", "start": [3.0, 1.0, 0.0, 0.0], "goal": [1.0, 3.0, 0.0, 0.0]}],
    "parameters": {"max_velocity": 0.5},
}

NUMBER = ["x", "1.0", True, None, [], {}, [1.0]]
VECTOR = ["x", True, None, [], {}, 3.0, [1.0, 2.0, 3.0, 4.0, 5.0], ["a", "b"]]
MAPPING = ["x", True, None, [], 3.0]
TYPE = ["unicycle", "BOX", 3.0, None, [], True]
# (path, values that are wrong there)
WRONG_TYPES = [
    (("environment",), MAPPING), (("environment", "min"), VECTOR), (("environment", "max"), VECTOR),
    (("environment", "min", 0), NUMBER), (("environment", "max", 1), NUMBER),
    (("environment", "obstacles"), ["x", True, {}, 3.0, [3.0], [None], [{}], [[]], ""]),
    (("environment", "obstacles", 0), MAPPING), (("environment", "obstacles", 0, "type"), TYPE),
    (("environment", "obstacles", 0, "center"), VECTOR), (("environment", "obstacles", 0, "size", 1), NUMBER),
    (("robots",), ["x", True, None, {}, 3.0, []]), (("robots", 0), MAPPING), (("robots", 1, "type"), TYPE),
    (("robots", 0, "start"), VECTOR), (("robots", 1, "goal"), VECTOR), (("robots", 1, "start", 2), NUMBER),
    (("robots", 0, "goal", 0), NUMBER),
    (("parameters",), ["x", [], 3.0, {"speed": 1.0}, {"max_velocity": -1.0}, {"goal_radius": 0.0},
                       {"robot_radius": True}, {"max_acceleration": "fast"}]),
    (("parameters", "max_velocity"), NUMBER),
]
NUMBERS = [("environment", "min", 1), ("environment", "max", 0), ("environment", "obstacles", 0, "center", 0),
           ("environment", "obstacles", 0, "size", 1), ("robots", 0, "start", 0), ("robots", 1, "start", 3),
           ("robots", 0, "goal", 1), ("parameters", "max_velocity")]


def _set(doc, path, value):
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


def _delete(doc, path):
    for key in path[:-1]:
        doc = doc[key]
    del doc[path[-1]]


def _dump(doc) -> str:
    return yaml.safe_dump(doc, sort_keys=False)


@st.composite
def defect(draw) -> dict:
    """A copy of BASE with one structural defect (everything that is still a YAML mapping)."""
    doc = copy.deepcopy(BASE)
    kind = draw(st.sampled_from(["wrong_type", "nan_inf", "box_outside", "duplicate", "missing", "other"]))
    if kind == "wrong_type":
        path, values = draw(st.sampled_from(WRONG_TYPES))
        _set(doc, path, draw(st.sampled_from(values)))
    elif kind == "nan_inf":
        _set(doc, draw(st.sampled_from(NUMBERS)), draw(st.sampled_from([math.nan, math.inf, -math.inf])))
    elif kind == "box_outside":
        box = doc["environment"]["obstacles"][0]
        box.update(draw(st.sampled_from([{"center": [10.0, 10.0]}, {"center": [4.0, 2.0]}, {"center": [2.0, -0.1]},
                                         {"size": [5.0, 0.5]}, {"size": [0.0, 0.5]}, {"size": [0.5, -1.0]}])))
    elif kind == "duplicate":
        robots = doc["robots"]
        how = draw(st.sampled_from(["repeat", "start", "goal", "overlap"]))
        if how == "repeat":
            robots.append(copy.deepcopy(robots[draw(st.integers(0, 1))]))
        elif how == "overlap":
            robots[1]["start"] = [1.2, 1.0, 0.0, 0.0]
        else:
            robots[1][how] = list(robots[0][how])
    elif kind == "missing":
        _delete(doc, draw(st.sampled_from([("environment",), ("robots",), ("environment", "min"),
                                           ("environment", "max"), ("environment", "obstacles", 0, "type"),
                                           ("environment", "obstacles", 0, "size"), ("robots", 0, "type"),
                                           ("robots", 1, "start"), ("robots", 0, "goal")])))
    else:
        change = draw(st.sampled_from(["max<=min", "outside", "in_box", "too_fast", "param", "obstacle_type"]))
        if change == "max<=min":
            doc["environment"]["max"] = [0.0, 4.0]
        elif change == "outside":
            doc["robots"][0]["start"] = [4.0, 1.0, 0.0, 0.0]
        elif change == "in_box":
            doc["robots"][1]["goal"] = [2.1, 2.0, 0.0, 0.0]
        elif change == "too_fast":
            doc["robots"][0]["start"] = [1.0, 1.0, 0.6, 0.0]
        elif change == "param":
            doc["parameters"]["speed"] = 1.0
        else:
            doc["environment"]["obstacles"][0]["type"] = "sphere"
    return doc


@st.composite
def malformed(draw) -> bytes:
    """The bytes of one malformed instance file."""
    kind = draw(st.sampled_from(["defect", "defect", "truncated", "not_yaml", "empty_obstacles", "top"]))
    if kind == "defect":
        return _dump(draw(defect())).encode()
    if kind == "truncated":
        text = yaml.safe_dump(BASE, default_flow_style=True, width=10**6).rstrip()  # one flow mapping
        return text[: draw(st.integers(0, len(text) - 1))].encode()  # a strict prefix: never closed
    if kind == "not_yaml":
        return draw(st.sampled_from([
            b"environment: {min: [0, 0\nrobots: }",
            b"environment:\n\tmin: [0, 0]\n",
            b"\xff\xfe\x00garbage\x80\x81",
        ])) + draw(st.binary(max_size=16)).replace(b"\n", b"")
    if kind == "empty_obstacles":
        doc = draw(defect().filter(lambda d: isinstance(d.get("environment"), dict)))
        doc["environment"]["obstacles"] = []
        if _loads(doc):  # the defect was in the box just removed: add another one
            doc["robots"][1]["start"] = list(doc["robots"][0]["start"])
        return _dump(doc).encode()
    return _dump(draw(st.sampled_from([[BASE], "just a string", 42]))).encode()


def _loads(doc) -> bool:
    from ldh_jax.instances.problem import instance_from_dict

    try:
        instance_from_dict(doc)
    except InputError:
        return False
    return True


def _cli_runs(path: str, out: str):
    return [
        ("ldh_jax.plan", plan.main, [path, "--variant", "NONE", "--out", f"{out}/plan", "--no-progress"]),
        ("ldh_jax.validate", validate.main, [path, SOLUTION]),
        ("train.expert", expert.main, [path, "--out", f"{out}/expert", "--no-progress"]),
        ("train.rollout", rollout.main, [path, "--out", f"{out}/rollout"]),
        ("experiments.baselines.ompl", baseline.main, [path, "--out", f"{out}/ompl", "--workers", "1"]),
        ("experiments.figures", figures.main, [path, "--out", f"{out}/figures", "--variants", "NONE"]),
    ]


def _files_under(directory: str) -> list[str]:
    return [os.path.join(r, f) for r, _, fs in os.walk(directory) for f in fs]


def huge_n() -> bytes:
    doc = copy.deepcopy(BASE)
    doc["robots"] = [{"type": "double_integrator", "start": [0.2 + 0.1 * (i % 30), 0.2 + 0.1 * (i // 30), 0.0, 0.0],
                      "goal": [1.0, 1.0, 0.0, 0.0]} for i in range(MAX_ROBOTS + 1)]
    return _dump(doc).encode()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(malformed())
def test_every_instance_reading_cli_rejects_malformed_files_in_one_line(data):
    _check_every_cli(data)


# Slow to parse (about 1 s each), so tried once rather than drawn.
@pytest.mark.parametrize("data", [huge_n(), b"[" * 1000 + b"]" * 1000], ids=["huge_n", "nested_1000_deep"])
def test_every_instance_reading_cli_rejects_huge_and_deep_files(data):
    _check_every_cli(data)


def _check_every_cli(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "map.yaml")
        with open(path, "wb") as fh:
            fh.write(data)
        with pytest.raises(InputError):
            load_instance(path)
        out = os.path.join(tmp, "out")
        with mock.patch.object(baseline, "require_ompl", lambda: baseline.OMPL_VERSION):
            for name, main, argv in _cli_runs(path, out):
                stdout, stderr = io.StringIO(), io.StringIO()
                with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                    rc = main(argv)
                err = stderr.getvalue()
                assert rc == 2, (name, rc, err)
                assert err.startswith("error: ") and err.count("\n") == 1 and err.endswith("\n"), (name, err)
                assert "Traceback" not in err and stdout.getvalue() == "", (name, stdout.getvalue())
                assert _files_under(out) == [], (name, _files_under(out))


CASES = {
    "truncated": b"environment: {min: [0, 0], max: [4, 4], obstacles: [{type: box, center: [2, 2",
    "nan": _dump({**BASE, "robots": [{**BASE["robots"][0], "start": [math.nan, 1.0, 0.0, 0.0]}, BASE["robots"][1]]}).encode(),
    "duplicate": _dump({**BASE, "robots": [BASE["robots"][0]] * 2}).encode(),
}


@pytest.mark.parametrize("module, case", [("ldh_jax.plan", "truncated"), ("ldh_jax.validate", "nan"),
                                          ("train.expert", "duplicate")])
def test_clis_as_subprocesses_exit_2_with_one_line(module, case, tmp_path):
    out = tmp_path / "out"
    path = tmp_path / f"{case}.yaml"
    path.write_bytes(CASES[case])
    extra = [SOLUTION] if module == "ldh_jax.validate" else ["--out", str(out)]
    r = subprocess.run([sys.executable, "-m", module, str(path), *extra], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=120)
    assert r.returncode == 2, (module, r.stderr)
    assert r.stderr.startswith(f"error: {path}") and r.stderr.count("\n") == 1, (module, r.stderr)
    assert "Traceback" not in r.stderr and r.stdout == "" and not out.exists()


def test_the_base_instance_and_its_empty_obstacle_lists_are_valid():
    """The mutations above start from a valid file; no boxes at all is valid too."""
    from ldh_jax.instances.problem import instance_from_dict

    assert instance_from_dict(BASE).num_obstacles == 1
    for obstacles in ([], None):
        doc = copy.deepcopy(BASE)
        doc["environment"]["obstacles"] = obstacles
        assert instance_from_dict(doc).num_obstacles == 0
    del doc["environment"]["obstacles"]
    assert instance_from_dict(doc).num_obstacles == 0
