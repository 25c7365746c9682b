"""Writing a finger design to disk, atomically (DESIGN.md, "3. Finger design", Export).

:func:`write_design` produces, in one folder::

    finger_left.stl, finger_right.stl   binary STL of each finger (gripper frame, mm)
    fingers.3mf                         both fingers, one object each
    scene.glb                           the fingers around every part in its grasp; the arrangement of
                                        part i is offset along y so that none overlap; nodes are named
                                        "<part>/part", "<part>/finger_left", "<part>/finger_right"
    report.json                         the report dict + "files", "pictures", "scene_offsets_mm",
                                        "exports" (``step``: the STEP file or why not; ``timing_s``:
                                        wall s of each export phase, ``workers``: helper processes);
                                        written last
    report.md                           the given markdown + a "Pictures" section linking the PNGs
    finger_left.png, finger_right.png   pictures of each finger            (pictures=True)
    grasp_<part>.png                    the fingers around each part       (pictures=True)
    contacts.png                        where each part touches each merged fingertip (design=)
    report.html                         one self-contained page: 3D view, tables, pictures
                                        (:mod:`gafd.html_report`; html=True, when there are fingers)
    fingers.step                        both fingers as B-rep solids, mm (step=True and the ``step``
                                        extra installed; otherwise ``report.json`` ``exports.step``
                                        says why it was skipped)

The STEP file and the pictures are jobs of an :class:`gafd.export_pool.ExportPool`: on the
workers ``gafd design`` forks before its design, or (no pool given) fingers.step in a forked child
and the pictures in this process; the files are the same either way.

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

import contextlib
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
from gafd.export_pool import ExportPool, HelperDied, HelperError, HelperTimeout, Job, mesh_from_portable, portable_mesh
from gafd.grasp_set import JAWS
from gafd.io import file_slug, json_text

__all__ = ["STEP_EXTRA_HINT", "mesh_to_brep_solid", "read_step_solids", "remove_stale_temps", "step_available", "write_design", "write_fingers_step", "write_step"]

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


def _build(tmp, fingers, scenes, report, report_md, pictures, design=None, missing=None,
           html: bool = True, step: bool = False, pool: ExportPool | None = None) -> None:
    """Write every file into ``tmp``; the slow jobs (STEP, pictures) on ``pool``'s workers (without
    one: fingers.step in a forked child, as OpenCascade holds the GIL; the pictures here). The
    pool is closed when this returns or raises."""
    write_step_file = bool(fingers and step and step_available())
    if pool is None:
        pool = ExportPool(step=write_step_file, pictures=False, workers=1 if write_step_file else 0)
    try:
        _build_files(tmp, fingers, scenes, report, report_md, pictures, design, missing, html, step, write_step_file, pool)
    finally:
        pool.close()


def _build_files(tmp, fingers, scenes, report, report_md, pictures, design, missing, html: bool, step: bool,
                 write_step_file: bool, pool: ExportPool) -> None:
    files: list[str] = []
    exports: dict = {}
    clock = _PhaseClock()
    n_workers = len(pool.pids)
    missing = dict(missing or {})
    jaws = tuple(k for k in FINGER_NAMES if k in fingers)
    if not fingers:  # a refused design: the reports only
        scenes = {}
    step_job = None
    if write_step_file:  # first: the longest job, on the worker that has imported OpenCascade
        step_job = pool.submit(_step_job, tmp / "fingers.step", {f"finger_{k}": portable_mesh(fingers[k]) for k in jaws},
                               kind="step", timeout_s=STEP_TIMEOUT_S)
    pic_jobs: list[tuple[str, Job]] = []  # in the order of the report; the contact maps, the longest, go first
    if pictures and fingers:  # beside the meshes below, on the pool's workers where it has them
        from gafd.render import COLORS

        contacts = None
        if getattr(design, "merged", None) is not None and getattr(design, "prepared", None) is not None:
            from gafd.render import contact_panels

            contacts = pool.submit(_contacts_picture, contact_panels({"design": design}), tmp / "contacts.png",
                                   "where each part touches each merged fingertip (Ap after / before the merge, epsilon final / initial)")
        for k in jaws:
            name = f"finger_{k}.png"
            pic_jobs.append((name, pool.submit(_finger_picture, portable_mesh(fingers[k]), tmp / name, f"{k} finger", COLORS[k])))
        used: set[str] = set()
        for pname, entry in scenes.items():
            part, placed = _scene_meshes(entry, jaws)
            base = f"grasp_{file_slug(pname)}"
            name, i = f"{base}.png", 1
            while name in used:
                i += 1
                name = f"{base}_{i}.png"
            used.add(name)
            pic_jobs.append((name, pool.submit(_grasp_picture, {k: portable_mesh(m) for k, m in placed.items()},
                                               portable_mesh(part), tmp / name, f"fingers on {pname}")))
        if contacts is not None:
            pic_jobs.append(("contacts.png", contacts))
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
    viewer = None
    if fingers and html:
        if getattr(design, "merged", None) is not None and getattr(design, "prepared", None) is not None:
            from gafd.html_report import viewer_scene

            viewer = viewer_scene(design)
        else:
            viewer = _fingers_glb(fingers)
    clock.lap("meshes")
    for _, job in pic_jobs:
        pool.result(job)
    pics = [name for name, _ in pic_jobs]
    clock.lap("pictures")
    if write_step_file:
        exports["step"] = _step_result(pool, step_job, tmp / "fingers.step")
        if exports["step"].get("file"):
            files.append("fingers.step")
    elif fingers and step:
        exports["step"] = {"file": None, "skipped": STEP_EXTRA_HINT}
    clock.lap("step_wait")
    files += ["report.json", "report.md", *pics]
    if fingers and html:
        files.append("report.html")
    rep = dict(report)
    if fingers:
        exports["timing_s"] = clock.laps  # filled in as the phases below end; written last
    if exports:
        rep["exports"] = exports
    rep["files"] = files
    rep["pictures"] = pics
    rep["scene_offsets_mm"] = {k: [0.0, v, 0.0] for k, v in offsets.items()}
    if missing:
        rep["missing_fingers"] = missing
    md = report_md.rstrip() + "\n"
    if missing:
        md += "\n## Missing fingers\n\n" + "".join(
            f"- **{k}** finger (finger_{k}.stl) not built: {why}\n" for k, why in missing.items())
    if pics:
        md += "\n## Pictures\n\n" + "".join(f"![{Path(p).stem}]({p})\n\n" for p in pics)
    md += "\n## Files\n\n" + "".join(f"- [{f}]({f})\n" for f in files if f not in pics)
    (tmp / "report.md").write_text(md)
    clock.lap("reports")
    if viewer is not None:
        from gafd.html_report import write_report_html

        write_report_html(tmp / "report.html", rep, glb=viewer[0], meta=viewer[1], pictures=[tmp / p for p in pics])
        clock.lap("html")
    clock.total()
    clock.laps["workers"] = n_workers  # how many processes helped (it depends on the idle cores)
    (tmp / "report.json").write_text(json_text(rep))  # last: with the time of every export phase


class _PhaseClock:
    """Wall seconds of the export's phases (``laps``: phase -> s, rounded to 1 ms; ``total``)."""

    def __init__(self) -> None:
        self.t0 = self.t = time.perf_counter()
        self.laps: dict[str, float] = {}

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.laps[phase] = round(now - self.t, 3)
        self.t = now

    def total(self) -> None:
        self.laps["total"] = round(time.perf_counter() - self.t0, 3)


# ----------------------------------------------------------------------------- the pool's jobs
# (module-level functions of plain arguments: they run in a forked worker or, without one, here)

def _finger_picture(mesh, path: Path, title: str, color) -> str:
    from gafd import render

    render.render_finger_png(mesh_from_portable(mesh), path, title, color=color)
    return path.name


def _grasp_picture(placed: Mapping, part, path: Path, title: str) -> str:
    from gafd import render

    render.render_grasp_png({k: mesh_from_portable(m) for k, m in placed.items()}, mesh_from_portable(part), path, title)
    return path.name


def _contacts_picture(panels, path: Path, title: str) -> str:
    from gafd import render

    render.draw_contact_maps(panels, path, title)
    return path.name


def _step_job(path: Path, solids: Mapping) -> dict:
    """Write ``fingers.step``; the ``exports.step`` block (its ``time_s``: the writer's own wall)."""
    t0 = time.perf_counter()
    try:
        write_step(path, {k: mesh_from_portable(m) for k, m in solids.items()})
    except GafdError as e:
        return {"file": None, "failed": str(e)}
    return {"file": path.name, "units": "mm", "solids": list(solids), "time_s": round(time.perf_counter() - t0, 3)}


def _step_result(pool: ExportPool, job: Job, path: Path) -> dict:
    """The ``exports.step`` block of a STEP job: the file, or ``failed`` (why): a failed STEP
    export does not fail the design, and leaves no file behind."""
    try:
        return pool.result(job)
    except HelperTimeout:
        why = f"the STEP export took more than {STEP_TIMEOUT_S:.0f} s and was stopped"
    except HelperDied as e:
        why = f"the STEP writer ended with status {e.status}"
    except HelperError as e:
        why = f"{e.kind}: {e.message}"
    except Exception as e:  # noqa: BLE001 - run here (no worker): reported, not fatal, as in a worker
        why = f"{type(e).__name__}: {e}"
    for stray in [path, *path.parent.glob(f".{path.name}.*.tmp")]:
        with contextlib.suppress(OSError):
            stray.unlink()
    return {"file": None, "failed": why}


def _fingers_glb(fingers: Mapping[str, trimesh.Trimesh]) -> tuple[bytes, dict]:
    """The 3D scene of fingers without a design (no parts): GLB bytes and the page's meta."""
    from gafd.html_report import FINGER_COLORS

    s = trimesh.Scene()
    for k, m in fingers.items():
        s.add_geometry(m, node_name=f"finger_{k}", geom_name=f"finger_{k}")
    return s.export(file_type="glb"), {"parts": [], "fingers": {k: FINGER_COLORS[k] for k in fingers},
                                       "open_dx_mm": {k: 0.0 for k in fingers}}


# ----------------------------------------------------------------------------- STEP (the step extra)

#: the longest a STEP export may take before it is stopped, s
STEP_TIMEOUT_S = 300.0

#: what report.json says when fingers.step was not written for want of the extra
STEP_EXTRA_HINT = ("fingers.step not written: the step extra (cadquery-ocp-novtk) is not installed; "
                   "pip install -c constraints.txt -e '.[step]'")


def step_available() -> bool:
    """Whether the STEP writer (OCP, from the ``step`` extra's cadquery-ocp-novtk) can be imported."""
    import importlib.util

    try:
        return importlib.util.find_spec("OCP") is not None
    except (ImportError, ValueError):
        return False


#: neighbouring triangles are one planar B-rep face when their normals differ by less than this
#: angle and each one's far vertex lies this close to the other's plane (rad, mm)
FLAT_ANGLE_RAD = 1e-6
FLAT_TOL_MM = 1e-5


def _planar_groups(mesh: trimesh.Trimesh) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, np.ndarray]:
    """Connected groups of coplanar triangles (two or more): ``(label (n_faces,), -1 for a lone
    triangle; groups, face indices each; normals (g, 3); origins (g, 3))``.

    Unlike trimesh's ``facets`` (which joins faces by the angle between neighbours and so lets a
    gently curved surface chain into one bowed "facet"), a group's every face lies within
    :data:`FLAT_TOL_MM` of the group's plane; a group that drifts further is left as triangles.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.faces)
    adj = np.asarray(mesh.face_adjacency)
    fn = np.asarray(mesh.face_normals)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    label = np.full(n, -1, dtype=np.int64)
    if len(adj) == 0:
        return label, [], np.zeros((0, 3)), np.zeros((0, 3))
    far = np.asarray(mesh.face_adjacency_unshared)  # (p, 2): the vertex of each face not on the shared edge
    a, b = adj[:, 0], adj[:, 1]
    flat = (np.asarray(mesh.face_adjacency_angles) < FLAT_ANGLE_RAD) & (
        np.abs(np.einsum("pk,pk->p", verts[far[:, 1]] - verts[faces[a, 0]], fn[a])) < FLAT_TOL_MM)
    g = coo_matrix((np.ones(int(flat.sum())), (a[flat], b[flat])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    multi = sizes[comp] > 1
    ids, inverse = np.unique(comp[multi], return_inverse=True)
    label[multi] = inverse
    groups = np.split(np.flatnonzero(multi)[np.argsort(inverse, kind="stable")], np.cumsum(np.bincount(inverse))[:-1])
    area = np.asarray(mesh.area_faces)
    # the plane of a group: its largest face's; a group whose faces leave that plane stays triangles
    f_of = np.flatnonzero(multi)
    order = np.lexsort((area[f_of], inverse))  # by group, then by area
    big = f_of[order[np.cumsum(np.bincount(inverse)) - 1]]  # the largest face of each group
    normals, origins = fn[big], verts[faces[big, 0]]
    off = np.abs(np.einsum("fvk,fk->fv", verts[faces[f_of]] - origins[label[f_of]][:, None, :], normals[label[f_of]])).max(axis=1)
    bowed = np.zeros(len(ids), dtype=bool)
    np.logical_or.at(bowed, label[f_of], off > FLAT_TOL_MM)
    label[f_of[bowed[label[f_of]]]] = -1
    return label, groups, normals, origins


def mesh_to_brep_solid(mesh: trimesh.Trimesh):
    """A closed triangle mesh as an OpenCascade solid (``OCP.TopoDS.TopoDS_Solid``), same units.

    Coplanar neighbouring triangles become one planar face (:func:`_planar_groups`, flat to
    :data:`FLAT_TOL_MM`; a group whose boundary is not a set of simple loops stays triangles);
    every face is bounded by edges shared with its neighbours, so the shell is closed without
    sewing. The faces lie on the planes of their triangles, so the volume and the bounding box
    are the mesh's (to 1e-12 relative on the case studies' fingers).

    Raises:
        GafdError: the mesh is not a closed, consistently oriented volume.
    """
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid, BRepBuilderAPI_MakeVertex
    from OCP.gp import gp_Dir, gp_Pln, gp_Pnt
    from OCP.TopoDS import TopoDS_Shell, TopoDS_Wire

    if not mesh.is_volume:
        raise GafdError("STEP export: the finger mesh is not a closed, consistently oriented volume")
    faces = np.asarray(mesh.faces)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    label, facets, normals, origins = _planar_groups(mesh)
    de = np.asarray(mesh.edges)  # (3 n_faces, 2) directed edges, face f owns rows 3f..3f+2
    ef = np.asarray(mesh.edges_face)
    inv = np.asarray(mesh.edges_unique_inverse)
    pair = np.argsort(inv, kind="stable").reshape(-1, 2)  # the two directed copies of each edge
    other = np.empty(len(de), dtype=np.int64)
    other[pair[:, 0]], other[pair[:, 1]] = ef[pair[:, 1]], ef[pair[:, 0]]
    lab = label[ef]
    boundary = np.flatnonzero((lab >= 0) & (lab != label[other]))
    eu = np.asarray(mesh.edges_unique)
    forward = eu[inv][:, 0] == de[:, 0]

    vtx = [BRepBuilderAPI_MakeVertex(gp_Pnt(*p)).Vertex() for p in verts.tolist()]
    edges = [BRepBuilderAPI_MakeEdge(vtx[a], vtx[b]).Edge() for a, b in eu.tolist()]
    builder = BRep_Builder()
    shell = TopoDS_Shell()
    builder.MakeShell(shell)

    def wire(rows: list[int]) -> TopoDS_Wire:
        w = TopoDS_Wire()
        builder.MakeWire(w)
        for k in rows:
            e = edges[inv[k]]
            builder.Add(w, e if forward[k] else e.Reversed())
        w.Closed(True)
        return w

    def add_face(loops: list[list[int]], normal: np.ndarray, origin: np.ndarray) -> None:
        plane = gp_Pln(gp_Pnt(*origin.tolist()), gp_Dir(*normal.tolist()))
        outer = 0
        if len(loops) > 1:  # the outer loop winds counter-clockwise about the normal, holes clockwise
            area = [float(np.cross(verts[de[r, 0]], verts[de[np.roll(r, -1), 0]]).sum(axis=0) @ normal) for r in map(np.asarray, loops)]
            outer = int(np.argmax(area))
        mf = BRepBuilderAPI_MakeFace(plane, wire(loops[outer]), True)
        for i, rows in enumerate(loops):
            if i != outer:
                mf.Add(wire(rows))
        builder.Add(shell, mf.Face())

    by_facet: dict[int, list[int]] = {}
    for k, fl in zip(boundary.tolist(), lab[boundary].tolist()):
        by_facet.setdefault(fl, []).append(k)
    done = np.zeros(len(faces), dtype=bool)
    for fl, rows in by_facet.items():
        nxt: dict[int, int] = {}
        for k in rows:
            nxt.setdefault(int(de[k, 0]), k)
        if len(nxt) != len(rows):  # a vertex the boundary passes twice: keep the triangles
            continue
        loops = []
        while nxt:
            start, k = nxt.popitem()
            loop = [k]
            b = int(de[k, 1])
            while b != start:
                k = nxt.pop(b)
                loop.append(k)
                b = int(de[k, 1])
            loops.append(loop)
        done[facets[fl]] = True
        add_face(loops, normals[fl], origins[fl])
    fn = np.asarray(mesh.face_normals)
    for f in np.flatnonzero(~done).tolist():
        add_face([[3 * f, 3 * f + 1, 3 * f + 2]], fn[f], verts[faces[f, 0]])
    shell.Closed(True)
    return BRepBuilderAPI_MakeSolid(shell).Solid()


def write_step(path: Path | str, solids: Mapping[str, trimesh.Trimesh]) -> Path:
    """Write closed meshes (mm) as B-rep solids into one STEP file (AP214, unit mm), atomically.

    Args:
        path: the ``.step`` file.
        solids: name -> closed mesh, mm; written in this order as the solids of one compound.

    Returns:
        ``path``.

    Raises:
        GafdError: the ``step`` extra is not installed, a mesh is not a closed volume, or the
            writer fails.
    """
    if not step_available():
        raise GafdError(STEP_EXTRA_HINT)
    import tempfile

    from OCP.BRep import BRep_Builder
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
    from OCP.TopoDS import TopoDS_Compound

    path = Path(path)
    builder = BRep_Builder()
    comp = TopoDS_Compound()
    builder.MakeCompound(comp)
    for m in solids.values():
        builder.Add(comp, mesh_to_brep_solid(m))
    writer = STEPControl_Writer()
    Interface_Static.SetCVal_s("write.step.unit", "MM")
    Interface_Static.SetCVal_s("write.step.schema", "AP214IS")
    Interface_Static.SetCVal_s("write.step.product.name", "gafd fingers: " + ", ".join(solids))
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with _quiet_stdout():
            writer.Transfer(comp, STEPControl_AsIs)
            status = writer.Write(tmp_name)
        if status != IFSelect_RetDone:
            raise GafdError(f"STEP export: the writer failed on {path} (status {status})")
        os.chmod(tmp_name, 0o666 & ~_umask())
        os.replace(tmp_name, path)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return path


@contextlib.contextmanager
def _quiet_stdout():
    """Silence file descriptor 1 (OpenCascade prints its transfer statistics there, from C++)."""
    import sys

    try:
        sys.stdout.flush()
        fd = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_fingers_step(folder: Path | str, design) -> Path | None:
    """``folder/fingers.step`` with the built fingers of ``design`` (an object with ``fingers``:
    jaw -> object with a ``mesh``), when the step extra is installed; None (nothing written) when
    it is not or the design has no fingers."""
    have = dict(getattr(design, "fingers", None) or {})
    fingers = {f"finger_{k}": getattr(have[k], "mesh", have[k]) for k in FINGER_NAMES if k in have}
    if not fingers or not step_available():
        return None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return write_step(folder / "fingers.step", fingers)


def read_step_solids(path: Path | str) -> list[dict]:
    """Volume and bounding box of every solid in a STEP file, in the file's units read as mm.

    Returns:
        One ``{"volume_mm3", "bounds_mm": [[xmin, ymin, zmin], [xmax, ymax, zmax]]}`` per solid, in
        file order (bounds exact from the vertices of planar faces: ``BRepBndLib.AddOptimal``).

    Raises:
        GafdError: the extra is not installed or the file cannot be read.
    """
    if not step_available():
        raise GafdError(STEP_EXTRA_HINT)
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer

    reader = STEPControl_Reader()
    with _quiet_stdout():
        if reader.ReadFile(str(path)) != IFSelect_RetDone:
            raise GafdError(f"{path}: not a readable STEP file")
        reader.TransferRoots()
    shape = reader.OneShape()
    out = []
    ex = TopExp_Explorer(shape, TopAbs_SOLID)
    while ex.More():
        s = ex.Current()
        props = GProp_GProps()
        BRepGProp.VolumeProperties_s(s, props)
        box = Bnd_Box()
        BRepBndLib.AddOptimal_s(s, box, False, False)
        lo, hi = box.CornerMin(), box.CornerMax()
        out.append({"volume_mm3": float(props.Mass()),
                    "bounds_mm": [[lo.X(), lo.Y(), lo.Z()], [hi.X(), hi.Y(), hi.Z()]]})
        ex.Next()
    return out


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
    html: bool = True,
    step: bool = False,
    pool: ExportPool | None = None,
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
        html: write ``report.html`` (when there are fingers).
        step: write ``fingers.step`` when the ``step`` extra is installed (``report.json``
            ``exports.step`` says it was skipped otherwise).
        pool: an :class:`gafd.export_pool.ExportPool` made before the design (its workers have
            imported OpenCascade and matplotlib meanwhile) to write fingers.step and the pictures
            on; it is closed when the files are written. Without one, fingers.step is written in
            a forked child and the pictures in this process. The files are the same either way.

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
        _build(tmp, fingers, scenes, report, report_md, pictures, design, missing, html=html, step=step, pool=pool)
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
