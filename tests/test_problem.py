import pathlib
import re
import subprocess
import sys

import jax
import numpy as np
import pytest
import yaml

from ldh_jax.core.errors import InputError
from ldh_jax.instances.problem import instance_to_dict, load_instance, save_instance, stack_problems, to_problem

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "benchmarks" / "db-cbs"
EXAMPLES = ROOT / "examples"


def benchmark_files():
    files = sorted(SHARED.glob("*.yaml")) if SHARED.is_dir() else []
    return files or sorted(EXAMPLES.glob("*_double_integrator.yaml"))


@pytest.mark.parametrize("path", benchmark_files(), ids=lambda p: p.name)
def test_db_cbs_files_load(path):
    inst = load_instance(path)
    assert inst.num_robots >= 2
    assert set(inst.robot_types) == {"double_integrator_0"}
    np.testing.assert_allclose(inst.radius, 0.15)
    np.testing.assert_allclose(inst.max_acceleration, 2.0)
    assert inst.goal_threshold == pytest.approx(0.2 * inst.num_robots)


def test_window4_boxes():
    inst = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    np.testing.assert_allclose(inst.box_lo, [[2.4, 2.8], [2.4, 0.1]])
    np.testing.assert_allclose(inst.box_hi, [[2.6, 5.0], [2.6, 2.1]])


def test_round_trip(tmp_path):
    inst = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    save_instance(inst, tmp_path / "w.yaml")
    again = load_instance(tmp_path / "w.yaml")
    assert instance_to_dict(again) == instance_to_dict(inst)


def test_parameters_override(tmp_path):
    data = yaml.safe_load((EXAMPLES / "swap2_double_integrator.yaml").read_text())
    data["parameters"] = {"robot_radius": 0.2, "max_velocity": 1.0, "max_acceleration": 0.7, "goal_radius": 0.05}
    p = tmp_path / "p.yaml"
    p.write_text(yaml.safe_dump(data))
    inst = load_instance(p)
    np.testing.assert_allclose(inst.radius, 0.2)
    np.testing.assert_allclose(inst.max_velocity, 1.0)
    np.testing.assert_allclose(inst.max_acceleration, 0.7)
    assert inst.goal_threshold == pytest.approx(0.1)


def _swap():
    return yaml.safe_load((EXAMPLES / "swap2_double_integrator.yaml").read_text())


def _mut(fn):
    d = _swap()
    fn(d)
    return d


BAD = {
    "missing_robots": (lambda d: d.pop("robots"), "robots"),
    "no_robots": (lambda d: d.update(robots=[]), "robots"),
    "short_start": (lambda d: d["robots"][0].update(start=[1, 2.5, 0]), "robots[0].start"),
    "nan_goal": (lambda d: d["robots"][1].update(goal=[float("nan"), 2.5, 0, 0]), "robots[1].goal"),
    "inf_goal": (lambda d: d["robots"][1].update(goal=[float("inf"), 2.5, 0, 0]), "robots[1].goal"),
    "unknown_type": (lambda d: d["robots"][0].update(type="unicycle"), "robots[0].type"),
    "outside": (lambda d: d["robots"][0].update(start=[0.05, 2.5, 0, 0]), "robots[0].start"),
    "overlap": (lambda d: d["robots"][1].update(start=[1.2, 2.5, 0, 0]), "robots[1].start"),
    "too_fast": (lambda d: d["robots"][0].update(start=[1, 2.5, 0.6, 0]), "robots[0].start"),
    "in_box": (lambda d: d["environment"].update(obstacles=[{"type": "box", "center": [1, 2.5], "size": [0.5, 0.5]}]),
               "robots[0].start"),
    "goal_in_box": (lambda d: (d["robots"][0].update(goal=[3, 4, 0, 0]),
                               d["environment"].update(obstacles=[{"type": "box", "center": [3, 4.2], "size": [0.2, 0.2]}])),
                    "robots[0].goal"),
    "bad_obstacle": (lambda d: d["environment"].update(obstacles=[{"type": "sphere", "center": [3, 3]}]),
                     "environment.obstacles[0].type"),
    "bad_param": (lambda d: d.update(parameters={"robot_size": 1}), "parameters.robot_size"),
    "neg_param": (lambda d: d.update(parameters={"max_velocity": -1}), "parameters.max_velocity"),
    "missing_min": (lambda d: d["environment"].pop("min"), "environment.min"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_field(tmp_path, case):
    fn, field = BAD[case]
    p = tmp_path / f"{case}.yaml"
    p.write_text(yaml.safe_dump(_mut(fn)))
    with pytest.raises(InputError) as e:
        load_instance(p)
    assert e.value.field == field
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_malformed_yaml_and_missing_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("environment: [1, 2\nrobots: }")
    with pytest.raises(InputError, match="malformed YAML"):
        load_instance(p)
    with pytest.raises(InputError, match="cannot read"):
        load_instance(tmp_path / "missing.yaml")


def test_cli_bad_input_one_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(_mut(lambda d: d["robots"][0].update(type="unicycle"))))
    r = subprocess.run([sys.executable, "-m", "ldh_jax.validate", str(p), str(EXAMPLES / "swap2_solution.yaml")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "robots[0].type" in r.stderr and "Traceback" not in r.stderr


def test_stack_pads_obstacles():
    a = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    b = load_instance(EXAMPLES / "window4_double_integrator.yaml")
    b = type(b)(**{**b.__dict__, "box_lo": b.box_lo[:1], "box_hi": b.box_hi[:1]})
    batch = stack_problems([a, b])
    assert batch.box_lo.shape == (2, 2, 2)
    np.testing.assert_array_equal(np.asarray(batch.box_mask), [[True, True], [True, False]])
    assert batch.start.shape == (2, 4, 4)
    assert jax.tree.leaves(to_problem(a))[0].dtype == np.float32
    with pytest.raises(ValueError, match="one robot count"):
        stack_problems([a, load_instance(EXAMPLES / "swap2_double_integrator.yaml")])


def test_a_mixed_team_takes_each_types_own_parameters_and_new_types(tmp_path):
    import yaml

    from ldh_jax.instances.problem import load_instance, save_instance

    doc = {
        "environment": {"min": [0, 0], "max": [5, 5], "obstacles": []},
        "parameters": {"max_velocity": 0.8,  # every robot's, unless its type says otherwise
                       "double_integrator_0": {"robot_radius": 0.2},
                       "small": {"robot_radius": 0.1, "max_velocity": 1.0, "max_acceleration": 1.5}},
        "robots": [{"type": "double_integrator", "start": [1, 1, 0, 0], "goal": [4, 4, 0, 0]},
                   {"type": "double_integrator_0", "start": [1, 4, 0, 0], "goal": [4, 1, 0, 0]},
                   {"type": "small", "start": [2.5, 2.5, 0, 0], "goal": [2.5, 4.0, 0, 0]}],
    }
    path = tmp_path / "mixed.yaml"
    path.write_text(yaml.safe_dump(doc))
    inst = load_instance(path)
    np.testing.assert_allclose(inst.radius, [0.125, 0.2, 0.1])
    np.testing.assert_allclose(inst.max_velocity, [0.8, 0.8, 1.0])
    np.testing.assert_allclose(inst.max_acceleration, [0.5, 2.0, 1.5])
    save_instance(inst, tmp_path / "again.yaml")
    back = load_instance(tmp_path / "again.yaml")
    np.testing.assert_allclose(back.radius, inst.radius)
    np.testing.assert_allclose(back.max_acceleration, inst.max_acceleration)


@pytest.mark.parametrize("params,field", [
    ({"small": {"robot_radius": 0.1}}, "parameters.small"),  # a new type needs all three
    ({"double_integrator": {"size": 0.1}}, "parameters.double_integrator.size"),
    ({"double_integrator": {"robot_radius": -0.1}}, "parameters.double_integrator.robot_radius"),
])
def test_bad_type_parameters_name_their_field(tmp_path, params, field):
    import yaml

    from ldh_jax.instances.problem import load_instance

    doc = {"environment": {"min": [0, 0], "max": [5, 5]}, "parameters": params,
           "robots": [{"type": "double_integrator", "start": [1, 1, 0, 0], "goal": [4, 4, 0, 0]}]}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(InputError, match=re.escape(field)):
        load_instance(path)
