"""Pictures of fingers and grasps with matplotlib's Agg canvas (no display, no pyplot state).

Meshes are decimated by vertex clustering (:func:`decimate`) to at most a few thousand faces, then
drawn as flat-shaded polygons in orthographic views sorted back to front (painter's algorithm) in a
2D ``PolyCollection``: much faster than ``mplot3d`` and exact enough for a report picture.

Views (gripper frame: x closing axis, y jaw width, z up):

* ``"side"``: looking along +y (screen x = x, screen up = z);
* ``"top"``: looking down -z (screen x = x, screen up = y);
* ``"iso"``: from (-1, -1, 1) toward the origin.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gafd.grasp_set import JAWS

__all__ = ["COLORS", "VIEWS", "ContactPanel", "contact_nodes", "contact_panels", "decimate", "draw_contact_maps", "draw_view",
           "render_contact_maps", "render_finger_png", "render_grasp_png", "shaded_polygons"]

#: view name -> (right, up, toward the viewer) unit vectors
VIEWS: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _view_axes() -> None:
    VIEWS["side"] = (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0]))
    VIEWS["top"] = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))
    back = np.array([-1.0, -1.0, 1.0]) / np.sqrt(3.0)
    right = np.cross(np.array([0, 0, 1.0]), back)
    right /= np.linalg.norm(right)
    VIEWS["iso"] = (right, np.cross(back, right), back)


_view_axes()

COLORS = {"part": (0.62, 0.64, 0.68), "left": (0.20, 0.45, 0.80), "right": (0.90, 0.50, 0.15)}


def decimate(mesh: trimesh.Trimesh, max_faces: int = 4000) -> trimesh.Trimesh:
    """A coarser copy for drawing: vertices clustered on a grid until at most ``max_faces`` remain.

    Not a mesh for analysis (it may be non-manifold); the original is returned when already small.
    """
    if len(mesh.faces) <= max_faces:
        return mesh
    v = np.asarray(mesh.vertices, dtype=float)
    f = np.asarray(mesh.faces)
    ext = float(np.max(np.ptp(v, axis=0))) or 1.0
    cell = ext / 60.0
    for _ in range(12):
        key = np.floor((v - v.min(0)) / cell).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.ravel()
        faces = inv[f]
        keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
        faces = faces[keep]
        # drop duplicates (same vertex set), keep the first orientation
        _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
        faces = faces[np.sort(first)]
        if len(faces) <= max_faces:
            break
        cell *= 1.4
    nv = inv.max() + 1
    sums = np.zeros((nv, 3))
    np.add.at(sums, inv, v)
    cnt = np.bincount(inv, minlength=nv)[:, None]
    return trimesh.Trimesh(vertices=sums / np.maximum(cnt, 1), faces=faces, process=False)


def shaded_polygons(mesh: trimesh.Trimesh, view: str, color) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(polygons (n, 3, 2), depth (n,), rgb (n, 3)) of a mesh in a view, flat shaded."""
    right, up, toward = VIEWS[view]
    tri = np.asarray(mesh.triangles)
    P = np.stack([tri @ right, tri @ up], axis=-1)
    depth = (tri @ toward).mean(1)
    n = np.asarray(mesh.face_normals)
    light = np.abs(n @ (0.8 * toward + 0.35 * up + 0.2 * right) / np.linalg.norm(0.8 * toward + 0.35 * up + 0.2 * right))
    shade = 0.35 + 0.65 * light
    rgb = np.clip(np.asarray(color)[None, :] * shade[:, None], 0, 1)
    return P, depth, rgb


def draw_view(ax, items: Sequence[tuple[trimesh.Trimesh, tuple]], view: str, title: str, *,
              title_size: float = 9, tick_size: float = 7, linewidths: float = 0.15) -> None:
    """Draw meshes on a matplotlib axis in one of :data:`VIEWS`, flat shaded, back to front,
    with equal axes fitted to them (5 % margin).

    Args:
        ax: the axis.
        items: (mesh, rgb colour) pairs, mm; None or empty meshes are skipped.
        view: a key of :data:`VIEWS`.
        title: the axis title (font size ``title_size``); ``tick_size``: tick label size;
            ``linewidths``: polygon edge width (edges are the face colour x 0.7).
    """
    from matplotlib.collections import PolyCollection

    P, depth, rgb = [], [], []
    for mesh, color in items:
        if mesh is None or len(mesh.faces) == 0:
            continue
        p, d, c = shaded_polygons(mesh, view, color)
        P.append(p)
        depth.append(d)
        rgb.append(c)
    ax.set_title(title, fontsize=title_size)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=tick_size)
    if not P:
        return
    P, depth, rgb = np.concatenate(P), np.concatenate(depth), np.concatenate(rgb)
    order = np.argsort(depth)  # far (small depth toward the viewer) first
    ax.add_collection(
        PolyCollection(P[order], facecolors=rgb[order], edgecolors=rgb[order] * 0.7, linewidths=linewidths)
    )
    lo, hi = P.reshape(-1, 2).min(0), P.reshape(-1, 2).max(0)
    pad = 0.05 * float(np.max(hi - lo) or 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)


def _figure(ncols: int, title: str):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.0 * ncols, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    fig.suptitle(title, fontsize=10)
    return fig


def _save(fig, path: Path | str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(str(path), format="png")
    return path


def render_finger_png(mesh: trimesh.Trimesh, path: Path | str, title: str = "", *, max_faces: int = 4000,
                      color=COLORS["left"]) -> Path:
    """A picture of one finger: iso, side (along y) and top views.

    Args:
        mesh: the finger, mm (any frame; gripper frame recommended).
        path: the PNG to write (folders are created).
        title: figure title.
        max_faces: the mesh is decimated to about this many faces for drawing.

    Returns:
        The path written.
    """
    m = decimate(mesh, max_faces)
    fig = _figure(3, title)
    for k, (view, label) in enumerate((("iso", "iso"), ("side", "side (x-z)"), ("top", "top (x-y)"))):
        ax = fig.add_subplot(1, 3, k + 1)
        draw_view(ax, [(m, color)], view, label)
    return _save(fig, path)


def render_grasp_png(
    fingers: Mapping[str, trimesh.Trimesh] | Sequence[trimesh.Trimesh],
    part: trimesh.Trimesh,
    path: Path | str,
    title: str = "",
    *,
    max_faces: int = 3000,
) -> Path:
    """Fingers around a part: a side view (looking along y) and a top view (from above).

    Args:
        fingers: the fingers placed for this part's grasp (``{"left": ..., "right": ...}`` or a
            sequence, left first), gripper frame of that grasp, mm.
        part: the part in the same frame.
        path: the PNG to write.
        title: figure title.
        max_faces: each mesh is decimated to about this many faces.

    Returns:
        The path written.
    """
    if isinstance(fingers, Mapping):
        items = [(decimate(m, max_faces), COLORS.get(k, COLORS["left"])) for k, m in fingers.items()]
    else:
        cols = [COLORS["left"], COLORS["right"]]
        items = [(decimate(m, max_faces), cols[i % 2]) for i, m in enumerate(fingers)]
    items.append((decimate(part, max_faces), COLORS["part"]))
    fig = _figure(2, title)
    draw_view(fig.add_subplot(1, 2, 1), items, "side", "side (looking along y)")
    draw_view(fig.add_subplot(1, 2, 2), items, "top", "top (from above)")
    return _save(fig, path)


#: colours of the parts in contact maps, in task order
PART_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def contact_nodes(design, name: str, jaw: str) -> np.ndarray:
    """(ny, nz) bool: the merged fingertip nodes of ``jaw`` that touch part ``name`` when that jaw
    closes on it (the contact :func:`gafd.multifunction.jaw_contacts_after` measures)."""
    from gafd.fingertip import cast_part, part_in_gripper_frame
    from gafd.multifunction import touch_mask

    tip = design.merged.fingertip_of(name, jaw)  # an internal part's, in a mixed design, is on the outer face
    pd = design.parts[name]
    ps = cast_part(part_in_gripper_frame(design.prepared.parts[name].part.mesh, pd.grasp), tip.jaw, tip.y, tip.z, tip.internal)
    touch = touch_mask(tip.surface, ps.u_hit, tip.contact_tol_mm)
    return np.zeros(tip.surface.shape, bool) if touch is None else touch[0]


@dataclass(frozen=True)
class ContactPanel:
    """What one panel of :func:`draw_contact_maps` shows (one design, one jaw), as plain arrays.

    Attributes:
        title: the panel's title (design label, jaw, subtraction order, one line per part).
        height: (ny, nz) the merged fingertip's surface above its base, mm.
        extent: (y0, y1, z0, z1) of the fingertip grid, mm.
        points: (part name, colour, y (k,), z (k,)) of the contact nodes of each part on it, mm.
    """

    title: str
    height: np.ndarray
    extent: tuple[float, float, float, float]
    points: tuple[tuple[str, str, np.ndarray, np.ndarray], ...]


def contact_panels(designs: Mapping[str, object]) -> list[list[ContactPanel]]:
    """The panels of :func:`render_contact_maps`: one row per design with a merge, one panel per jaw."""
    rows = []
    for label, d in designs.items():
        if getattr(d, "merged", None) is None:
            continue
        names = list(d.prepared.names)
        row = []
        for jaw in JAWS:
            tip = d.merged.fingertip(jaw)
            ext = (float(tip.y[0]), float(tip.y[-1]), float(tip.z[0]), float(tip.z[-1]))
            Y, Z = np.meshgrid(tip.y, tip.z, indexing="ij")
            points, lines = [], []
            for i, n in enumerate(names):
                if d.merged.fingertip_of(n, jaw) is not tip:  # a part on the finger's other face
                    continue
                m = contact_nodes(d, n, jaw)
                points.append((n, PART_COLORS[i % len(PART_COLORS)], Y[m], Z[m]))
                pr = d.merged.parts[n]
                lines.append(f"{n}: Ap {pr.after[jaw].ap_mm2:.0f}/{pr.ap_before[jaw]:.0f} mm², eps {pr.epsilon_final:.3f}/{pr.epsilon_initial:.3f}")
            order = d.merged.order_left if jaw == "left" else d.merged.order_right
            row.append(ContactPanel(f"{label}, {jaw} jaw, order {' > '.join(order)}\n" + "\n".join(lines),
                                    np.asarray(tip.surface - tip.u_base), ext, tuple(points)))
        rows.append(row)
    return rows


def render_contact_maps(designs: Mapping[str, object], path: Path | str, title: str = "") -> Path:
    """One row per design, one column per jaw: the merged fingertip's depth map with the contact
    nodes of every part on it, and each part's Ap after the merge against its own fingertip's.

    A merge that spoils a part's contact shows as a part whose nodes (nearly) vanish from a jaw,
    or whose Ap shrinks from "before" to "after".

    Args:
        designs: label -> a built :class:`gafd.pipeline.Design` (with ``merged``).
        path: PNG to write.
        title: figure title.
    """
    return draw_contact_maps(contact_panels(designs), path, title)


def draw_contact_maps(rows: Sequence[Sequence[ContactPanel]], path: Path | str, title: str = "") -> Path:
    """The picture of :func:`render_contact_maps` from its panels (:func:`contact_panels`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.6 * max(len(rows), 1) + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    fig.suptitle(title, fontsize=8)
    for r, row in enumerate(rows):
        for c, panel in enumerate(row):
            ax = fig.add_subplot(len(rows), 2, 2 * r + c + 1)
            im = ax.imshow(panel.height.T, origin="lower", extent=panel.extent, cmap="Greys", aspect="equal")
            for n, col, y, z in panel.points:
                ax.scatter(y, z, s=3, c=col, marker="s", linewidths=0, label=n)
            ax.set_title(panel.title, fontsize=6)
            ax.set_xlabel("y (mm)", fontsize=6)
            ax.set_ylabel("z (mm)", fontsize=6)
            ax.tick_params(labelsize=6)
            ax.legend(fontsize=5, loc="upper right", markerscale=3)
            cb = fig.colorbar(im, ax=ax, fraction=0.04)
            cb.ax.tick_params(labelsize=5)
            cb.set_label("surface above the base (mm)", fontsize=5)
    return _save(fig, path)
