"""``rgb_array`` pictures of a decision episode (what ``MultiFunctionFingerEnv.render`` returns).

Drawn with :func:`gafd.render.draw_view` (its ``"side"`` view and colours) on matplotlib's Agg canvas.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gafd.fingertip import part_in_gripper_frame
from gafd.grasp_set import JAWS
from gafd.pipeline import Design
from gafd.render import COLORS, decimate, draw_view

from envs.cache import LoadedTask

__all__ = ["render_episode"]


def render_episode(task: LoadedTask | None, choice: Sequence[int], design: Design | None) -> np.ndarray:
    """An (H, W, 3) uint8 picture: one side view per part (gripper frame of its chosen grasp, or
    of its best one before the choice) with the contacts, and both fingers once the design is built.

    Args:
        task: the episode's task (None before the first reset: one empty panel).
        choice: the slot chosen per part so far (-1: not yet).
        design: the built design (None before the final step).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = 1 if task is None else len(task.features.names)
    fig = Figure(figsize=(2.6 * n, 2.8), dpi=80)
    canvas = FigureCanvasAgg(fig)
    for i in range(n):
        ax = fig.add_subplot(1, n, i + 1)
        if task is None:
            draw_view(ax, [], "side", "no task (call reset)", title_size=8, tick_size=6)
            continue
        tf = task.features
        name = tf.names[i]
        pp = task.prepared.parts[name]
        title = name
        if design is not None and design.merged is not None and all(j in design.fingers for j in JAWS) and name in design.parts:
            pl = design.placed(name)
            items = [(pl["part"], COLORS["part"]), (pl["finger_left"], COLORS["left"]), (pl["finger_right"], COLORS["right"])]
            title += f"\neps_final {design.merged.parts[name].epsilon_final:.3f}"
            grasp = design.parts[name].grasp
        else:
            s = choice[i] if i < len(choice) and choice[i] >= 0 else 0
            grasp = pp.ranking.grasps[tf.candidates[i][s].rank] if tf.candidates[i] else None
            mesh = part_in_gripper_frame(pp.part.mesh, grasp) if grasp is not None else pp.part.mesh
            items = [(mesh, COLORS["part"])]
            title += f"\nslot {s}" + ("" if choice[i] >= 0 else " (not chosen)") if grasp is not None else "\nno grasp set"
        draw_view(ax, [(decimate(mesh, 1500), col) for mesh, col in items], "side", title, title_size=7, tick_size=6, linewidths=0.1)
        if grasp is not None and (design is None or design.merged is None):
            T = np.linalg.inv(grasp.gripper_frame())
            cg = np.asarray(grasp.contacts) @ T[:3, :3].T + T[:3, 3]
            ax.scatter(cg[:, 0], cg[:, 2], s=12, c=["tab:blue" if j < 0 else "tab:orange" for j in grasp.jaw], zorder=5)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
