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


def test_gif_frames_are_those_of_a_full_redraw_per_frame(tmp_path):
    # animate draws the map and paths once and only the discs and the clock per frame; every
    # frame must be the one matplotlib's own animation writer gives by redrawing the whole figure.
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle
    from PIL import Image

    from ldh_jax.instances.solution import positions_at

    inst = load_instance(EXAMPLES / "swap2_double_integrator.yaml")
    sol = load_solution(EXAMPLES / "swap2_solution.yaml")
    fps = 2
    viz.animate(inst, sol, str(tmp_path / "fast.gif"), fps=fps)
    frames = int(max(2, np.ceil(sol.makespan * fps) + 1))
    times = np.linspace(0.0, sol.makespan, frames)
    pos = np.stack([positions_at(r, times)[0] for r in sol.robots], axis=1)
    fig = viz.figure(inst, sol)
    ax = fig.axes[0]
    discs = [ax.add_patch(Circle(pos[0, i], inst.radius[i], fc=c, ec="k", lw=0.8, zorder=5))
             for i, c in enumerate(viz._colors(inst.num_robots))]
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8)

    def update(f):
        for i, d in enumerate(discs):
            d.center = pos[f, i]
        label.set_text(f"t = {times[f]:.1f} s")

    FuncAnimation(fig, update, frames=frames).save(str(tmp_path / "full.gif"), writer=PillowWriter(fps=fps))
    plt.close(fig)
    fast, full = Image.open(tmp_path / "fast.gif"), Image.open(tmp_path / "full.gif")
    assert fast.n_frames == full.n_frames == frames and fast.size == full.size
    for k in range(frames):
        fast.seek(k)
        full.seek(k)
        np.testing.assert_array_equal(np.asarray(fast.convert("RGB")), np.asarray(full.convert("RGB")), err_msg=f"frame {k}")
