import numpy as np

from ldh_jax.instances import viz
from ldh_jax.instances.problem import load_instance
from ldh_jax.instances.solution import load_solution
from test_problem import EXAMPLES


def test_figure_and_gif(tmp_path):
    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = load_solution(EXAMPLES / "swap2_solution.yaml")
    states = np.stack([r.states for r in sol.robots], axis=1)  # use the path as a "tree"
    parents = np.arange(-1, len(states) - 1)
    fig = viz.figure(inst, sol, tree=(states, parents, len(states)), title="swap2")
    viz.save_figure(fig, str(tmp_path / "f.png"))
    viz.animate(inst, sol, str(tmp_path / "a.gif"), fps=5)
    assert (tmp_path / "f.png").stat().st_size > 1000
    assert (tmp_path / "a.gif").read_bytes()[:3] == b"GIF"
