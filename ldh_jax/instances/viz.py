"""Figures: maps, search trees, solution paths, and animated GIFs with robots at true radius."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from ldh_jax.core.fileio import atomic_save_figure, atomic_write_with  # noqa: E402
from ldh_jax.instances.problem import Instance  # noqa: E402
from ldh_jax.instances.solution import Solution, positions_at  # noqa: E402


def _colors(n):
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def draw_instance(ax, inst: Instance, show_goals: bool = True) -> None:
    """Workspace, boxes, starts (filled discs) and goals (rings), at true radius."""
    lo, hi = inst.workspace_min, inst.workspace_max
    ax.add_patch(Rectangle(lo, *(hi - lo), fill=False, lw=1.5, ec="k"))
    for blo, bhi in zip(inst.box_lo, inst.box_hi):
        ax.add_patch(Rectangle(blo, *(bhi - blo), fc="0.35", ec="none"))
    for i, c in enumerate(_colors(inst.num_robots)):
        ax.add_patch(Circle(inst.starts[i, :2], inst.radius[i], fc=c, ec="k", lw=0.5, alpha=0.9))
        if show_goals:
            ax.add_patch(Circle(inst.goals[i, :2], inst.radius[i], fill=False, ec=c, lw=1.5, ls="--"))
    ax.set_xlim(lo[0] - 0.1, hi[0] + 0.1)
    ax.set_ylim(lo[1] - 0.1, hi[1] + 0.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_tree(ax, states: np.ndarray, parents: np.ndarray, count: int, max_edges: int = 20000) -> None:
    """Search tree edges per robot: states [C, N, 4] (or [C, 4N+1]), parents [C], count live nodes."""
    states = np.asarray(states)[:count]
    parents = np.asarray(parents)[:count]
    if states.ndim == 2:
        n = (states.shape[1] - 1) // 4
        states = states[:, : 4 * n].reshape(count, n, 4)
    idx = np.nonzero(parents >= 0)[0][:max_edges]
    for i, c in enumerate(_colors(states.shape[1])):
        segs = np.stack([states[parents[idx], i, :2], states[idx, i, :2]], axis=1)
        ax.add_collection(LineCollection(segs, colors=[c], lw=0.3, alpha=0.35))


def draw_solution(ax, sol: Solution) -> None:
    for r, c in zip(sol.robots, _colors(len(sol.robots))):
        ax.plot(r.states[:, 0], r.states[:, 1], "-", color="k", lw=3.2, zorder=3)
        ax.plot(r.states[:, 0], r.states[:, 1], "-", color=c, lw=1.8, zorder=4)


def figure(inst: Instance, sol: Solution | None = None, tree=None, title: str | None = None, ax=None):
    """One panel: the map, optionally a tree (states, parents, count) and a solution."""
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(5, 5 * (inst.workspace_max[1] - inst.workspace_min[1])
                                        / (inst.workspace_max[0] - inst.workspace_min[0]) + 0.4))
    draw_instance(ax, inst)
    if tree is not None:
        draw_tree(ax, *tree)
    if sol is not None:
        draw_solution(ax, sol)
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure if own else None


def save_figure(fig, path: str) -> None:
    atomic_save_figure(fig, path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def animate(inst: Instance, sol: Solution, path: str, fps: int = 10, max_frames: int = 300) -> None:
    """Animated GIF of a solution; robots are discs at their true radius.

    The map and the paths are drawn once; each frame restores that background and draws only
    the moving discs and the clock, instead of the whole figure per frame. The frames are
    matplotlib's PillowWriter's, pixel for pixel (opaque frames quantized from RGB as it does).
    """
    from PIL import Image

    frames = int(min(max_frames, max(2, np.ceil(sol.makespan * fps) + 1)))
    times = np.linspace(0.0, sol.makespan, frames)
    pos = np.stack([positions_at(r, times)[0] for r in sol.robots], axis=1)  # [T, N, 2]
    fig = figure(inst, sol)
    ax = fig.axes[0]
    discs = [ax.add_patch(Circle(pos[0, i], inst.radius[i], fc=c, ec="k", lw=0.8, zorder=5, animated=True))
             for i, c in enumerate(_colors(inst.num_robots))]
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8, animated=True)
    canvas = fig.canvas
    canvas.draw()  # everything but the animated artists
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for f in range(frames):
        canvas.restore_region(background)
        for i, d in enumerate(discs):
            d.center = pos[f, i]
            ax.draw_artist(d)
        label.set_text(f"t = {times[f]:.1f} s")
        ax.draw_artist(label)
        im = Image.frombuffer("RGBA", canvas.get_width_height(), bytes(canvas.buffer_rgba()), "raw", "RGBA", 0, 1)
        images.append(im if im.getextrema()[3][0] < 255 else im.convert("RGB"))  # opaque: RGB quantizes better
    plt.close(fig)

    def write(tmp: str) -> None:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)

    atomic_write_with(path, write)
