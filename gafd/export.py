"""Writing a finger design to disk, atomically (DESIGN.md, "3. Finger design", Export).

:func:`write_design` produces, in one folder::

    finger_left.stl, finger_right.stl   binary STL of each finger (gripper frame, mm)
    fingers.3mf                         both fingers, one object each
    scene.glb                           the fingers around every part in its grasp; the arrangement of
                                        part i is offset along y so that none overlap; nodes are named
                                        "<part>/part", "<part>/finger_left", "<part>/finger_right"
    report.json                         the report dict + "files", "pictures", "scene_offsets_mm"
    report.md                           the given markdown + a "Pictures" section linking the PNGs
    finger_left.png, finger_right.png   pictures of each finger            (pictures=True)
    grasp_<part>.png                    the fingers around each part       (pictures=True)
    contacts.png                        where each part touches each merged fingertip (design=)

Everything is written to a temporary sibling folder first, which is renamed into place only once
complete: a reader never sees a half-written design. An existing non-empty ``out_dir`` is an error
unless ``force``; with ``force`` the old folder is moved aside, the new one renamed in, and the
old one deleted (restored if the rename fails). Any failure removes the temporary folder.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import GafdError
from gafd.io import json_safe

__all__ = ["write_design"]

FINGER_NAMES = ("left", "right")
_COLORS = {"part": [160, 163, 170, 255], "left": [51, 115, 204, 255], "right": [230, 128, 38, 255]}
SCENE_GAP_MM = 20.0


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._")
    return s or "part"


def _colored(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    m = mesh.copy()
    m.visual = trimesh.visual.ColorVisuals(m, face_colors=np.tile(np.asarray(rgba, np.uint8), (len(m.faces), 1)))
    return m


def _scene_meshes(entry: Mapping) -> tuple[trimesh.Trimesh, dict[str, trimesh.Trimesh]]:
    """(part, {"left": ..., "right": ...}) of one scene entry (flat keys or a "fingers" dict)."""
    if "part" not in entry:
        raise GafdError("write_design: every scene needs a 'part' mesh")
    fingers = entry.get("fingers")
    if fingers is None:
        fingers = {k: entry[k] for k in FINGER_NAMES if k in entry}
        fingers |= {k: entry[f"finger_{k}"] for k in FINGER_NAMES if f"finger_{k}" in entry}
    missing = [k for k in FINGER_NAMES if k not in fingers]
    if missing:
        raise GafdError(f"write_design: a scene lacks the placed finger(s) {missing}")
    return entry["part"], {k: fingers[k] for k in FINGER_NAMES}


def _build(tmp: Path, fingers, scenes, report, report_md, pictures, design=None) -> None:
    files: list[str] = []
    if not fingers:  # a refused design: the reports only
        scenes = {}
    for k in FINGER_NAMES if fingers else ():
        name = f"finger_{k}.stl"
        (tmp / name).write_bytes(fingers[k].export(file_type="stl"))  # trimesh writes binary STL
        files.append(name)
    if fingers:
        three = trimesh.Scene()
        for k in FINGER_NAMES:
            three.add_geometry(_colored(fingers[k], _COLORS[k]), node_name=f"finger_{k}", geom_name=f"finger_{k}")
        (tmp / "fingers.3mf").write_bytes(three.export(file_type="3mf"))
        files.append("fingers.3mf")

    glb = trimesh.Scene()
    offsets: dict[str, float] = {}
    y_cursor = 0.0
    for pname, entry in scenes.items():
        part, placed = _scene_meshes(entry)
        group = [part, *placed.values()]
        lo = min(float(m.bounds[0, 1]) for m in group)
        hi = max(float(m.bounds[1, 1]) for m in group)
        dy = y_cursor - lo
        offsets[pname] = dy
        y_cursor += (hi - lo) + SCENE_GAP_MM
        T = np.eye(4)
        T[1, 3] = dy
        glb.add_geometry(_colored(part, _COLORS["part"]), node_name=f"{pname}/part", geom_name=f"{pname}/part", transform=T)
        for k, m in placed.items():
            glb.add_geometry(_colored(m, _COLORS[k]), node_name=f"{pname}/finger_{k}", geom_name=f"{pname}/finger_{k}", transform=T)
    if not scenes and fingers:
        for k in FINGER_NAMES:
            glb.add_geometry(_colored(fingers[k], _COLORS[k]), node_name=f"finger_{k}", geom_name=f"finger_{k}")
    if fingers:
        (tmp / "scene.glb").write_bytes(glb.export(file_type="glb"))
        files.append("scene.glb")

    pics: list[str] = []
    if pictures and fingers:
        from gafd.render import COLORS, render_finger_png, render_grasp_png

        for k in FINGER_NAMES:
            name = f"finger_{k}.png"
            render_finger_png(fingers[k], tmp / name, f"{k} finger", color=COLORS[k])
            pics.append(name)
        used: set[str] = set()
        for pname, entry in scenes.items():
            part, placed = _scene_meshes(entry)
            base = f"grasp_{_slug(pname)}"
            name, i = f"{base}.png", 1
            while name in used:
                i += 1
                name = f"{base}_{i}.png"
            used.add(name)
            render_grasp_png(placed, part, tmp / name, f"fingers on {pname}")
            pics.append(name)
        if getattr(design, "merged", None) is not None and getattr(design, "prepared", None) is not None:
            from gafd.render import render_contact_maps

            render_contact_maps({"design": design}, tmp / "contacts.png",
                                "where each part touches each merged fingertip (Ap after / before the merge, epsilon final / initial)")
            pics.append("contacts.png")

    files += ["report.json", "report.md", *pics]
    rep = dict(report)
    rep["files"] = files
    rep["pictures"] = pics
    rep["scene_offsets_mm"] = {k: [0.0, v, 0.0] for k, v in offsets.items()}
    text = json.dumps(json_safe(rep), indent=2, allow_nan=False)
    (tmp / "report.json").write_text(text + "\n")
    md = report_md.rstrip() + "\n"
    if pics:
        md += "\n## Pictures\n\n" + "".join(f"![{Path(p).stem}]({p})\n\n" for p in pics)
    md += "\n## Files\n\n" + "".join(f"- [{f}]({f})\n" for f in files if f not in pics)
    (tmp / "report.md").write_text(md)


def write_design(
    out_dir: Path | str,
    *,
    fingers: Mapping[str, trimesh.Trimesh] | None = None,
    scenes: Mapping[str, Mapping] | None = None,
    report: Mapping,
    report_md: str,
    pictures: bool = True,
    force: bool = False,
    design=None,
) -> Path:
    """Write a finger design to ``out_dir`` atomically (see the module docstring for the files).

    Args:
        out_dir: the design folder to create (its parent is created if needed).
        fingers: ``{"left": mesh, "right": mesh}``, the fingers at the design position, mm. Empty
            (or None without ``design``): a refused design, only ``report.json`` and ``report.md``
            are written.
        scenes: part name -> ``{"part": mesh, "left": mesh, "right": mesh}`` (the fingers may also
            be keyed ``finger_left``/``finger_right`` or given as ``"fingers": {...}``): the part and
            both fingers placed for that part's grasp, gripper frame of the grasp, mm.
        report: every figure of the design, JSON-ready (numpy arrays and objects with
            ``to_dict()`` are converted; non-finite floats become null).
        report_md: a short human-readable report (markdown); a "Pictures" and a "Files" section are
            appended.
        pictures: render the PNG pictures.
        force: replace an existing non-empty ``out_dir`` (only after the new one is complete).
        design: instead of ``fingers`` and ``scenes``: an object with ``fingers`` (jaw name ->
            object with a ``mesh``), ``parts`` (the part names) and ``placed(name)`` (the scene
            entry of a part), e.g. :class:`gafd.pipeline.Design`.

    Returns:
        The design folder.

    Raises:
        GafdError: ``out_dir`` exists and is not empty (and ``force`` is false), it is a file, or
            the inputs are incomplete. Any other error while writing is re-raised as it is, after
            the temporary folder is removed; an existing folder is left untouched.
    """
    out = Path(out_dir)
    if design is not None:
        if fingers is not None or scenes is not None:
            raise GafdError("write_design: give either design or fingers and scenes, not both")
        have = dict(getattr(design, "fingers", {}) or {})
        fingers = {k: getattr(have[k], "mesh", have[k]) for k in FINGER_NAMES if k in have}
        scenes = {n: design.placed(n) for n in design.parts} if fingers else {}
    fingers = dict(fingers or {})
    scenes = dict(scenes or {})
    missing = [k for k in FINGER_NAMES if k not in fingers]
    if fingers and missing:
        raise GafdError(f"write_design: fingers must have 'left' and 'right', missing {missing}")
    if out.exists() and not out.is_dir():
        raise GafdError(f"{out} exists and is not a folder: choose another output path")
    nonempty = out.is_dir() and any(out.iterdir())
    if nonempty and not force:
        raise GafdError(f"{out} exists and is not empty: pass --force (force=True) to replace it, or choose another folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:8]
    tmp = out.parent / f".{out.name}.tmp-{tag}"
    tmp.mkdir()
    try:
        _build(tmp, fingers, scenes, report, report_md, pictures, design)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    try:
        if out.is_dir():
            if any(out.iterdir()):
                old = out.parent / f".{out.name}.old-{tag}"
                os.replace(out, old)
            else:
                out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        if old is not None and not out.exists():
            os.replace(old, out)
            old = None
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return out
