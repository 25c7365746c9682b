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

Everything is written to a temporary sibling folder first (``.<out>.tmp-<host>-<pid>-<tag>``),
which is renamed into place only once complete: a reader never sees a half-written design. An
existing non-empty ``out_dir`` is an error unless ``force``; with ``force`` the old folder is moved
aside (``.<out>.old-...``), the new one renamed in, and the old one deleted (restored if the rename
fails). Any failure removes the temporary folder; the temporary folders of a killed export are
removed by the next export into the same parent (:func:`remove_stale_temps`).

A design with one finger (the other's body could not be built) writes that finger's files and
says in ``report.json`` (``missing_fingers``: jaw -> why) and ``report.md`` which one is missing
and why.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import socket
import time
import uuid
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import GafdError
from gafd.grasp_set import JAWS
from gafd.io import file_slug, json_text

__all__ = ["remove_stale_temps", "write_design"]

FINGER_NAMES: tuple[str, ...] = tuple(JAWS)
_COLORS = {"part": [160, 163, 170, 255], "left": [51, 115, 204, 255], "right": [230, 128, 38, 255]}
SCENE_GAP_MM = 20.0


def _colored(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    m = mesh.copy()
    m.visual = trimesh.visual.ColorVisuals(m, face_colors=np.tile(np.asarray(rgba, np.uint8), (len(m.faces), 1)))
    return m


def _scene_meshes(entry: Mapping, jaws: tuple[str, ...] = FINGER_NAMES) -> tuple[trimesh.Trimesh, dict[str, trimesh.Trimesh]]:
    """(part, {jaw: placed finger}) of one scene entry (flat keys or a "fingers" dict), for ``jaws``."""
    if "part" not in entry:
        raise GafdError("write_design: every scene needs a 'part' mesh")
    fingers = entry.get("fingers")
    if fingers is None:
        fingers = {k: entry[k] for k in FINGER_NAMES if k in entry}
        fingers |= {k: entry[f"finger_{k}"] for k in FINGER_NAMES if f"finger_{k}" in entry}
    missing = [k for k in jaws if k not in fingers]
    if missing:
        raise GafdError(f"write_design: a scene lacks the placed finger(s) {missing}")
    return entry["part"], {k: fingers[k] for k in jaws}


def _build(tmp: Path, fingers, scenes, report, report_md, pictures, design=None, missing=None) -> None:
    files: list[str] = []
    missing = dict(missing or {})
    jaws = tuple(k for k in FINGER_NAMES if k in fingers)
    if not fingers:  # a refused design: the reports only
        scenes = {}
    for k in jaws:
        name = f"finger_{k}.stl"
        (tmp / name).write_bytes(fingers[k].export(file_type="stl"))  # trimesh writes binary STL
        files.append(name)
    if fingers:
        three = trimesh.Scene()
        for k in jaws:
            three.add_geometry(_colored(fingers[k], _COLORS[k]), node_name=f"finger_{k}", geom_name=f"finger_{k}")
        (tmp / "fingers.3mf").write_bytes(three.export(file_type="3mf"))
        files.append("fingers.3mf")

    glb = trimesh.Scene()
    offsets: dict[str, float] = {}
    y_cursor = 0.0
    for pname, entry in scenes.items():
        part, placed = _scene_meshes(entry, jaws)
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
        for k in jaws:
            glb.add_geometry(_colored(fingers[k], _COLORS[k]), node_name=f"finger_{k}", geom_name=f"finger_{k}")
    if fingers:
        (tmp / "scene.glb").write_bytes(glb.export(file_type="glb"))
        files.append("scene.glb")

    pics: list[str] = []
    if pictures and fingers:
        from gafd.render import COLORS, render_finger_png, render_grasp_png

        for k in jaws:
            name = f"finger_{k}.png"
            render_finger_png(fingers[k], tmp / name, f"{k} finger", color=COLORS[k])
            pics.append(name)
        used: set[str] = set()
        for pname, entry in scenes.items():
            part, placed = _scene_meshes(entry, jaws)
            base = f"grasp_{file_slug(pname)}"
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
    if missing:
        rep["missing_fingers"] = missing
    (tmp / "report.json").write_text(json_text(rep))
    md = report_md.rstrip() + "\n"
    if missing:
        md += "\n## Missing fingers\n\n" + "".join(
            f"- **{k}** finger (finger_{k}.stl) not built: {why}\n" for k, why in missing.items())
    if pics:
        md += "\n## Pictures\n\n" + "".join(f"![{Path(p).stem}]({p})\n\n" for p in pics)
    md += "\n## Files\n\n" + "".join(f"- [{f}]({f})\n" for f in files if f not in pics)
    (tmp / "report.md").write_text(md)


#: how long a temporary folder of ours whose owner cannot be asked (written on another host, or
#: by an older gafd whose names carry no pid) must sit unchanged before it counts as stale, s
STALE_TEMP_AGE_S = 3600.0


def _host_tag() -> str:
    """Six hex digits naming this host in temporary folder names."""
    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]


def _temp_name(out_name: str, kind: str, tag: str) -> str:
    """``.<out>.<kind>-<host>-<pid>-<tag>``: a temporary (``tmp``) or moved-aside (``old``) folder of ours."""
    return f".{out_name}.{kind}-{_host_tag()}-{os.getpid()}-{tag}"


#: our temporary folders: the name above, or the older ``.<out>.tmp-<8 hex>`` (no host, no pid)
_TEMP_RE = re.compile(r"\.(?P<out>.+)\.(?P<kind>tmp|old)-(?:(?P<host>[0-9a-f]{6})-(?P<pid>[0-9]{1,10})-)?[0-9a-f]{8}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # someone else's process (or not a pid we can ask about): assume alive
    return True


def _is_stale(path: Path, host: str | None, pid: str | None, now: float) -> bool:
    """Whether a temporary folder of ours is left over: made on this host by a process that is
    gone; or, owner unknown (another host, no pid in the name), unchanged for :data:`STALE_TEMP_AGE_S`."""
    if host == _host_tag() and pid is not None:
        return int(pid) != os.getpid() and not _pid_alive(int(pid))
    try:
        return now - path.lstat().st_mtime > STALE_TEMP_AGE_S
    except OSError:
        return False


def remove_stale_temps(parent: Path | str) -> list[Path]:
    """Remove the temporary folders a killed export left in ``parent``; returns those removed.

    Only folders named as :func:`write_design` names them (``.<out>.tmp-<host>-<pid>-<tag>``, the
    moved-aside ``.<out>.old-...`` and the older ``.<out>.tmp-<tag>``) and only stale ones: made
    on this host by a process that is gone, or, when the owner cannot be asked (another host, no
    pid in the name), unchanged for :data:`STALE_TEMP_AGE_S` s; so two exports into the same
    parent never remove each other's. A moved-aside old design is
    removed only when ``<out>`` exists (its replacement was committed); otherwise it is the
    user's previous design, kept, with a warning saying where it is.
    """
    parent = Path(parent)
    removed: list[Path] = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return removed
    now = time.time()
    for path in entries:
        m = _TEMP_RE.fullmatch(path.name)
        if m is None or path.is_symlink() or not path.is_dir():
            continue
        if not _is_stale(path, m["host"], m["pid"], now):
            continue
        if m["kind"] == "old" and not (parent / m["out"]).is_dir():
            warnings.warn(f"{path} holds the previous content of {parent / m['out']}, left by an interrupted "
                          f"export; rename it back to {m['out']} to restore it", stacklevel=3)
            continue
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            removed.append(path)
    return removed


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
    missing: Mapping[str, str] | None = None,
    finalize: Callable[[Path], object] | None = None,
) -> Path:
    """Write a finger design to ``out_dir`` atomically (see the module docstring for the files).

    Args:
        out_dir: the design folder to create (its parent is created if needed).
        fingers: ``{"left": mesh, "right": mesh}``, the fingers at the design position, mm; one
            of them only when ``missing`` says why the other is absent. Empty (or None without
            ``design``): a refused design, only ``report.json`` and ``report.md`` are written.
        scenes: part name -> ``{"part": mesh, "left": mesh, "right": mesh}`` (the fingers may also
            be keyed ``finger_left``/``finger_right`` or given as ``"fingers": {...}``): the part and
            the given fingers placed for that part's grasp, gripper frame of the grasp, mm.
        report: every figure of the design, JSON-ready (numpy arrays and objects with
            ``to_dict()`` are converted; non-finite floats become null).
        report_md: a short human-readable report (markdown); a "Missing fingers" (when some are),
            a "Pictures" and a "Files" section are appended.
        pictures: render the PNG pictures.
        force: replace an existing non-empty ``out_dir`` (only after the new one is complete).
        design: instead of ``fingers`` and ``scenes``: an object with ``fingers`` (jaw name ->
            object with a ``mesh``), ``parts`` (the part names) and ``placed(name)`` (the scene
            entry of a part), e.g. :class:`gafd.pipeline.Design`; its ``missing_fingers()``, when
            it has one, gives ``missing``.
        missing: jaw -> why its finger was not built; written to ``report.json``
            (``missing_fingers``) and ``report.md``.
        finalize: called with the complete temporary folder before it is renamed into place (e.g.
            the pick test of ``gafd design --validate``, which adds to the folder); if it raises,
            nothing is committed: the temporary folder is removed and ``out_dir`` left as it was.

    Before writing, stale temporary folders of earlier, killed exports in the same parent are
    removed (:func:`remove_stale_temps`).

    Returns:
        The design folder.

    Raises:
        GafdError: ``out_dir`` exists and is not empty (and ``force`` is false), it is a file, or
            the inputs are incomplete (a finger neither given nor said ``missing``). Any other
            error while writing (or from ``finalize``) is re-raised as it is, after the temporary
            folder is removed; an existing folder is left untouched.
    """
    out = Path(out_dir)
    if design is not None:
        if fingers is not None or scenes is not None:
            raise GafdError("write_design: give either design or fingers and scenes, not both")
        have = dict(getattr(design, "fingers", {}) or {})
        fingers = {k: getattr(have[k], "mesh", have[k]) for k in FINGER_NAMES if k in have}
        scenes = {n: design.placed(n) for n in design.parts} if fingers else {}
        if missing is None and callable(getattr(design, "missing_fingers", None)):
            missing = design.missing_fingers()
    fingers = dict(fingers or {})
    scenes = dict(scenes or {})
    missing = {str(k): str(v) for k, v in (missing or {}).items()}
    unknown = [k for k in list(fingers) + list(missing) if k not in FINGER_NAMES]
    if unknown:
        raise GafdError(f"write_design: unknown finger name(s) {unknown}; use {list(FINGER_NAMES)}")
    both = [k for k in FINGER_NAMES if k in fingers and k in missing]
    if both:
        raise GafdError(f"write_design: finger(s) {both} given and also said missing")
    unexplained = [k for k in FINGER_NAMES if k not in fingers and k not in missing]
    if fingers and unexplained:
        raise GafdError(f"write_design: fingers must have 'left' and 'right', missing {unexplained} "
                        "(say why in missing= to write a design with one finger)")
    if out.exists() and not out.is_dir():
        raise GafdError(f"{out} exists and is not a folder: choose another output path")
    nonempty = out.is_dir() and any(out.iterdir())
    if nonempty and not force:
        raise GafdError(f"{out} exists and is not empty: pass --force (force=True) to replace it, or choose another folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(out.parent)
    tag = uuid.uuid4().hex[:8]
    tmp = out.parent / _temp_name(out.name, "tmp", tag)
    tmp.mkdir()
    try:
        _build(tmp, fingers, scenes, report, report_md, pictures, design, missing)
        if finalize is not None:
            finalize(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    try:
        if out.is_dir():
            if any(out.iterdir()):
                old = out.parent / _temp_name(out.name, "old", tag)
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
