"""``rgb_array`` pictures of a decision episode (what ``MultiFunctionFingerEnv.render`` returns).

Drawn with :mod:`gafd.render`'s flat-shaded orthographic polygons (its ``"side"`` view and colours)
on matplotlib's Agg canvas.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gafd.fingertip import part_in_gripper_frame
from gafd.grasp_set import JAWS
from gafd.pipeline import Design
from gafd.render import COLORS, decimate, shaded_polygons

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
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    n = 1 if task is None else len(task.features.names)
    fig = Figure(figsize=(2.6 * n, 2.8), dpi=80)
    canvas = FigureCanvasAgg(fig)
    for i in range(n):
        ax = fig.add_subplot(1, n, i + 1)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        if task is None:
            ax.set_title("no task (call reset)", fontsize=8)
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
        polys = [shaded_polygons(decimate(mesh, 1500), "side", col) for mesh, col in items]
        P = np.concatenate([p[0] for p in polys])
        D = np.concatenate([p[1] for p in polys])
        C = np.concatenate([p[2] for p in polys])
        o = np.argsort(D)
        ax.add_collection(PolyCollection(P[o], facecolors=C[o], edgecolors=C[o] * 0.7, linewidths=0.1))
        if grasp is not None and (design is None or design.merged is None):
            T = np.linalg.inv(grasp.gripper_frame())
            cg = np.asarray(grasp.contacts) @ T[:3, :3].T + T[:3, 3]
            ax.scatter(cg[:, 0], cg[:, 2], s=12, c=["tab:blue" if j < 0 else "tab:orange" for j in grasp.jaw], zorder=5)
        lo, hi = P.reshape(-1, 2).min(0), P.reshape(-1, 2).max(0)
        pad = 0.05 * float(np.max(hi - lo) or 1.0)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(title, fontsize=7)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
