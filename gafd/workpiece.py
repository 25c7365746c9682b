"""Data arrangement: load and validate a part, put it in a stable pose, sample its graspable surface.

A :class:`Part` is a closed mesh in the world frame (mm), resting on the table z = 0 in one of its
stable poses, with its centre of mass above the origin, its material and its mass.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import hashlib
import logging
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import manifold3d
import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from trimesh.triangles import points_to_barycentric

from gafd.config import MaterialTable
from gafd.errors import WorkpieceError

log = logging.getLogger(__name__)

UNITS_TO_MM: dict[str, float] = {"mm": 1.0, "m": 1000.0, "cm": 10.0, "inch": 25.4, "in": 25.4}
MESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".3mf")
STEP_FORMATS = (".step", ".stp")


#: Key of ``mesh.metadata`` under which the loader records what it changed (a list of dicts,
#: each with a ``kind``: "flipped_shells", "united_bodies", "multiple_bodies", "simplified").
LOAD_NOTES_KEY = "gafd_load_notes"


class UnitsWarning(UserWarning):
    """The part's size suggests it was stored in other units than the ones given.

    Attributes:
        what: what looks wrong (the file and its size), without advice.
        suggested: the units the size points to (``"m"``), or None; the message then ends in
            ``pass units='m'`` (the CLI names its own option instead).
    """

    def __init__(self, what: str, suggested: str | None = None) -> None:
        super().__init__(f"{what}: pass units={suggested!r}" if suggested else what)
        self.what = what
        self.suggested = suggested


class RepairWarning(UserWarning):
    """The loader changed the part's mesh to make it usable (and says how)."""


@dataclass(frozen=True)
class LoadLimits:
    """Bounds on the work of loading one part, so that no file makes loading hang.

    Attributes:
        max_file_bytes: larger files are refused before they are read.
        max_faces: meshes with more triangles (as read) are refused before any processing.
        simplify_above_faces: cleaned meshes with more triangles are simplified (manifold3d,
            every surface point moves less than the tolerance) until they have at most this many.
        simplify_tolerances_mm: the tolerances tried in turn, each on the previous result; a mesh
            still above ``simplify_above_faces`` after the last is refused. The surface moves at
            most their sum.
    """

    max_file_bytes: int = 256 << 20
    max_faces: int = 2_000_000
    simplify_above_faces: int = 200_000
    simplify_tolerances_mm: tuple[float, ...] = (0.001, 0.003, 0.01, 0.03)


def _note(mesh: trimesh.Trimesh, **note: Any) -> None:
    """Record what the loader changed in ``mesh.metadata[LOAD_NOTES_KEY]``."""
    mesh.metadata.setdefault(LOAD_NOTES_KEY, []).append(note)


def load_notes(mesh: trimesh.Trimesh) -> list[dict[str, Any]]:
    """What the loader changed in ``mesh`` (see :data:`LOAD_NOTES_KEY`); [] when nothing."""
    return [dict(n) for n in mesh.metadata.get(LOAD_NOTES_KEY, [])]


def _check_units(units: str) -> float:
    try:
        return UNITS_TO_MM[units]
    except KeyError:
        raise WorkpieceError(f"unknown units {units!r}; use one of: {', '.join(UNITS_TO_MM)}") from None


@contextlib.contextmanager
def _native_stderr_silenced():
    """Send what native code writes to file descriptors 1 and 2 to /dev/null meanwhile.

    OpenCASCADE (through cascadio) prints its own error lines for a broken STEP file; the loader
    reports the failure itself, in one line.
    """
    import sys

    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def _read(path: Path) -> trimesh.Trimesh:
    """Read any supported file into one Trimesh in the file's own units (STEP: metres)."""
    suffix = path.suffix.lower()
    if suffix in STEP_FORMATS:
        try:
            import cascadio  # noqa: F401
        except ImportError:
            raise WorkpieceError(
                f"{path}: STEP needs the optional 'step' extra (pip install 'gafd[step]', which brings cascadio)"
            ) from None
    elif suffix not in MESH_FORMATS:
        raise WorkpieceError(
            f"{path}: unsupported file type {suffix!r}; supported: {', '.join(MESH_FORMATS + STEP_FORMATS)}"
        )
    try:
        if suffix in STEP_FORMATS:
            with _native_stderr_silenced():  # OpenCASCADE prints its own errors on fd 2
                loaded = trimesh.load(str(path), force="mesh", process=False)
        else:
            loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds for garbage input
        if suffix in STEP_FORMATS:  # cascadio reports a failed conversion as a missing temp file
            raise WorkpieceError(f"{path}: not a readable STEP file (OpenCASCADE could not convert it to a mesh)") from None
        raise WorkpieceError(f"{path}: cannot be read as a {suffix} mesh ({type(e).__name__}: {e})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise WorkpieceError(f"{path}: the file holds no triangle mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise WorkpieceError(f"{path}: the file holds no triangles (empty, or not a mesh)")
    return loaded


# ----------------------------------------------------------------------------- bodies

#: Most closed surfaces (shells) a part's mesh may have: the nesting and union work grows with it.
MAX_SHELLS = 1000


def winding_numbers(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point with respect to a closed triangle surface.

    1 inside a closed outward surface, 0 outside, -1 inside an inward one, 2 where two outward
    surfaces overlap (Van Oosterom-Strackee solid angles, no ray casting).

    Args:
        points: (P, 3) query points, mm.
        triangles: (F, 3, 3) the surface's triangles, mm.

    Returns:
        (P,) winding numbers (floats; close to integers away from the surface).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    out = np.empty(len(pts))
    for i, q in enumerate(pts):
        a, b, c = (triangles[:, k] - q for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la
        out[i] = 2.0 * np.arctan2(det, den).sum() / (4.0 * np.pi)
    return out


def _shells(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """(F,) shell label of each face (connected through shared edges) and (S,) signed volumes, mm3."""
    labels = trimesh.graph.connected_component_labels(m.face_adjacency, node_count=len(m.faces))
    tri = m.triangles - m.bounds.mean(axis=0)
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    return labels, np.bincount(labels, weights=vol, minlength=int(labels.max()) + 1)


def _nest(tris: list[np.ndarray], vols: np.ndarray) -> tuple[list[list[int]], list[int]]:
    """Group closed shells into solids: each inward shell (negative volume) is a cavity of the
    smallest outward shell around it; one inside no outward shell is an inverted solid.

    Returns:
        solids (outward shell first, then its cavities; outward shells in index order), and the
        inverted shells (also made solids of their own, to be flipped by the caller).
    """
    outward = [i for i in range(len(vols)) if vols[i] > 0]
    inverted: list[int] = []
    cavities: dict[int, list[int]] = {i: [] for i in outward}
    boxes = {i: (tris[i].reshape(-1, 3).min(axis=0), tris[i].reshape(-1, 3).max(axis=0)) for i in outward}
    for j in (j for j in range(len(vols)) if vols[j] < 0):
        probe = tris[j][0, 0]
        near = [i for i in outward if (boxes[i][0] <= probe).all() and (probe <= boxes[i][1]).all()]
        around = [i for i in near if winding_numbers(probe[None], tris[i])[0] > 0.5]
        if around:
            cavities[min(around, key=lambda i: vols[i])].append(j)
        else:
            inverted.append(j)
    solids = [[i, *cavities[i]] for i in outward] + [[j] for j in inverted]
    return solids, inverted


def _to_manifold(vertices: np.ndarray, faces: np.ndarray, source: str) -> manifold3d.Manifold:
    mf = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=np.ascontiguousarray(vertices, dtype=np.float64), tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)))
    if mf.status() != manifold3d.Error.NoError:
        raise WorkpieceError(f"{source}: the mesh is not a valid solid for manifold3d ({mf.status().name}); repair it (e.g. in a mesh editor) and try again")
    return mf


def _from_manifold(mf: manifold3d.Manifold) -> trimesh.Trimesh:
    out = mf.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties[:, :3], dtype=np.float64), np.asarray(out.tri_verts, dtype=np.int64), process=False)


def _describe_bodies(tris: list[np.ndarray], solids: list[list[int]], vols: np.ndarray) -> list[str]:
    """'8000 mm3 at (0.0, 0.0, 10.0) mm' for each solid (volume net of cavities, centre of its
    bounding box), largest first."""
    out: list[tuple[float, str]] = []
    for s in solids:
        lo, hi = tris[s[0]].reshape(-1, 3).min(axis=0), tris[s[0]].reshape(-1, 3).max(axis=0)
        c = (lo + hi) / 2.0
        v = float(sum(vols[k] for k in s))
        out.append((-v, f"{v:.6g} mm3 at ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm"))
    return [text for _, text in sorted(out, key=lambda t: t[0])]


def resolve_bodies(mesh: trimesh.Trimesh, source: str = "mesh", *, allow_multiple_bodies: bool = False) -> trimesh.Trimesh:
    """Make a closed, consistently wound mesh of several shells mean one solid, or refuse it.

    A file's shells (surfaces connected through shared edges) are nested into solids: an inward
    shell inside an outward one is a cavity (a hollow part is one body, silently); an inward
    shell inside none is a solid stored inside out and is flipped (warning). Solids that overlap,
    lie inside one another or touch would count shared volume twice (the mass) and keep surfaces
    inside the part (the point cloud): they are united with manifold3d (warning; the mass is the
    union's). What is left as more than one separate body is refused, unless
    ``allow_multiple_bodies`` (then they are one rigid part, noted in the mesh's load notes).

    Args:
        mesh: a watertight mesh with consistent winding and positive total volume (mm).
        source: name used in messages (the file).
        allow_multiple_bodies: accept separate bodies as one rigid part.

    Returns:
        ``mesh`` itself when it is one shell or one solid with cavities, else a new mesh.

    Raises:
        WorkpieceError: separate bodies (how many, their volumes and where) without
            ``allow_multiple_bodies``; a shell that encloses no volume.
    """
    labels, vols = _shells(mesh)
    if len(vols) == 1:
        return mesh
    if len(vols) > MAX_SHELLS:
        raise WorkpieceError(
            f"{source}: {len(vols):,} separate closed surfaces (shells), over the {MAX_SHELLS:,} a part may have "
            "(a scan with debris, or an assembly): keep the part's own shells and try again"
        )
    scale = float(np.max(mesh.extents))
    tiny = 1e-9 * max(scale, 1e-12) ** 3
    flat = np.flatnonzero(np.abs(vols) <= tiny)
    if len(flat):
        raise WorkpieceError(
            f"{source}: {len(flat)} of its {len(vols)} closed shells enclose no volume (flat or doubled sheets, "
            f"e.g. {int((labels == flat[0]).sum())} faces of shell {int(flat[0]) + 1}); remove them and try again"
        )
    faces = np.asarray(mesh.faces)
    order = np.argsort(labels, kind="stable")
    split = np.split(order, np.cumsum(np.bincount(labels))[:-1])
    tris = [mesh.vertices[faces[f]] for f in split]
    solids, inverted = _nest(tris, vols)
    m = mesh
    if inverted:
        f = faces.copy()
        for j in inverted:
            f[split[j]] = f[split[j]][:, ::-1]
            tris[j] = tris[j][:, ::-1]
            vols[j] = -vols[j]
        m = trimesh.Trimesh(mesh.vertices.copy(), f, process=False, metadata=copy.deepcopy(mesh.metadata))
        warnings.warn(
            f"{source}: {len(inverted)} of its {len(vols)} shells faced inward without lying inside another; "
            "they were flipped to face outward (solids stored inside out)", RepairWarning, stacklevel=3,
        )
        _note(m, kind="flipped_shells", shells=len(inverted))
    if len(solids) == 1:
        return m
    f = np.asarray(m.faces)
    parts = [_to_manifold(m.vertices, f[np.concatenate([split[k] for k in s])], source) for s in solids]
    union = manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)
    v_sum = float(sum(p.volume() for p in parts))
    v_union = float(union.volume())
    pieces = union.decompose()
    united = abs(v_sum - v_union) > 1e-9 * v_sum or len(pieces) != sum(len(s) for s in solids)
    if united:
        # the union's own shells, nested again: what is left is the separate bodies
        out = _from_manifold(union)
        out.metadata.update(copy.deepcopy(m.metadata))
        p_tris = [_from_manifold(p).triangles for p in pieces]
        p_vols = np.array([p.volume() for p in pieces])
        solids, _ = _nest(p_tris, p_vols)
        bodies = _describe_bodies(p_tris, solids, p_vols)
    else:
        out = m
        bodies = _describe_bodies(tris, solids, vols)
    if len(solids) > 1 and not allow_multiple_bodies:
        raise WorkpieceError(
            f"{source}: {len(solids)} separate bodies ({'; '.join(bodies[:4])}{f'; and {len(bodies) - 4} more' if len(bodies) > 4 else ''}), "
            "but a part must be one rigid body: "
            "save each body as its own part, or pass --multi-body (allow_multiple_bodies: true) to hold them as one part"
        )
    if united:
        warnings.warn(
            f"{source}: {len(parts)} solids overlap, touch or lie inside one another "
            f"({v_sum:.6g} mm3 counted separately, {v_union:.6g} mm3 united); they were united into "
            f"{'one body' if len(solids) == 1 else f'{len(solids)} bodies'} and the mass is the union's",
            RepairWarning, stacklevel=3,
        )
        _note(out, kind="united_bodies", solids=len(parts), volume_before_mm3=v_sum, volume_after_mm3=v_union)
    if len(solids) > 1:
        _note(out, kind="multiple_bodies", bodies=len(solids), described=bodies)
    return out


def clean_mesh(mesh: trimesh.Trimesh, source: str = "mesh", *, allow_multiple_bodies: bool = False) -> trimesh.Trimesh:
    """Merge vertices, drop degenerate and duplicate faces, require a closed volume, and make its
    shells one solid (:func:`resolve_bodies`).

    Args:
        mesh: any triangle mesh (mm).
        source: name used in error messages (the file).
        allow_multiple_bodies: accept separate bodies as one rigid part.

    Returns:
        A new mesh that is a closed, consistently wound volume with outward normals.

    Raises:
        WorkpieceError: NaN/inf vertices, no faces, holes (open edges), inconsistent winding,
            non-manifold edges or zero volume, naming the problem and the count; separate bodies
            without ``allow_multiple_bodies``.
    """
    v = np.asarray(mesh.vertices, dtype=float)
    if len(v) == 0 or len(mesh.faces) == 0:
        raise WorkpieceError(f"{source}: empty mesh (no vertices or faces)")
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v).all(axis=1)).sum())
        raise WorkpieceError(f"{source}: {bad} vertices have NaN or infinite coordinates")
    m = trimesh.Trimesh(vertices=v.copy(), faces=np.asarray(mesh.faces).copy(), process=False)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    nondegenerate = m.nondegenerate_faces()
    if not nondegenerate.all():
        # Zero-area slivers (three distinct collinear vertices) can be what closes a CAD export's
        # surface (pb_diff_stand.stl): drop degenerate faces unless that opens a closed mesh.
        trimmed = m.copy()
        trimmed.update_faces(nondegenerate)
        if trimmed.is_watertight or not m.is_watertight:
            m = trimmed
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) == 0:
        raise WorkpieceError(f"{source}: every face is degenerate (zero area)")
    if not m.is_watertight:
        edges = m.edges_sorted
        _, counts = np.unique(edges, axis=0, return_counts=True)
        open_edges = int((counts == 1).sum())
        nonmanifold = int((counts > 2).sum())
        what = []
        if open_edges:
            what.append(f"{open_edges} open (boundary) edges: the surface has holes")
        if nonmanifold:
            what.append(f"{nonmanifold} non-manifold edges (shared by more than two faces)")
        raise WorkpieceError(f"{source}: not a closed volume: {'; '.join(what) or 'not watertight'}; repair it (e.g. in a mesh editor) and try again")
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        if not m.is_winding_consistent:
            raise WorkpieceError(f"{source}: faces are wound inconsistently and cannot be reoriented")
        warnings.warn(f"{source}: inconsistent face winding was made consistent", RepairWarning, stacklevel=2)
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero total volume (shells cancel): checked below
        inverted = m.volume < 0
    if inverted:
        m.invert()
        warnings.warn(f"{source}: faces pointed inward; they were flipped to point outward", RepairWarning, stacklevel=2)
    m = resolve_bodies(m, source, allow_multiple_bodies=allow_multiple_bodies)
    scale = float(np.max(m.extents))
    if not m.volume > 1e-9 * max(scale, 1e-12) ** 3:
        raise WorkpieceError(f"{source}: zero volume (a flat or degenerate shape: volume {m.volume:.3g})")
    if not m.is_volume:
        raise WorkpieceError(f"{source}: not a valid closed volume (trimesh is_volume is False)")
    return m


def simplify_mesh(mesh: trimesh.Trimesh, source: str = "mesh", *, limits: LoadLimits = LoadLimits(), allow_multiple_bodies: bool = False) -> trimesh.Trimesh:
    """Bound a clean mesh's triangle count: above ``limits.simplify_above_faces`` it is simplified
    with manifold3d (``Manifold.simplify``: a subset of the vertices, every surface point moves
    less than the tolerance), with a warning and a load note (``kind="simplified"``).

    Args:
        mesh: a clean closed volume (:func:`clean_mesh`), mm.
        source: name used in messages (the file).
        limits: the triangle budget and the tolerances to try (mm).
        allow_multiple_bodies: as for :func:`clean_mesh` (the result is cleaned again).

    Returns:
        ``mesh`` itself when within the budget, else a new, clean mesh.

    Raises:
        WorkpieceError: still over the budget after the largest tolerance.
    """
    n0 = len(mesh.faces)
    if n0 <= limits.simplify_above_faces:
        return mesh
    mf = _to_manifold(mesh.vertices, mesh.faces, source)
    moved = 0.0
    for tol in limits.simplify_tolerances_mm:
        mf = mf.simplify(tol)
        moved += tol
        if mf.num_tri() <= limits.simplify_above_faces:
            break
    else:
        raise WorkpieceError(
            f"{source}: {n0:,} triangles, and simplifying it by up to {moved:g} mm still leaves {mf.num_tri():,} "
            f"(the limit is {limits.simplify_above_faces:,}): decimate it (e.g. in MeshLab or Blender) and try again"
        )
    out = clean_mesh(_from_manifold(mf), source, allow_multiple_bodies=allow_multiple_bodies)
    out.metadata[LOAD_NOTES_KEY] = load_notes(mesh) + load_notes(out)
    change = (out.volume - mesh.volume) / mesh.volume
    warnings.warn(
        f"{source}: {n0:,} triangles simplified to {len(out.faces):,} (the surface moved less than {moved:g} mm, "
        f"volume {100.0 * change:+.3g} %) to bound the work of the design",
        RepairWarning, stacklevel=2,
    )
    _note(out, kind="simplified", faces_before=n0, faces_after=len(out.faces), max_deviation_mm=float(moved), volume_change=float(change))
    return out


def load_mesh(path: str | Path, units: str = "mm", *, allow_multiple_bodies: bool = False, limits: LoadLimits = LoadLimits()) -> trimesh.Trimesh:
    """Load a part's mesh file in millimetres and validate it.

    Args:
        path: STL, OBJ, PLY, OFF, GLB/GLTF, 3MF (STEP with the ``step`` extra).
        units: the unit the file is stored in: "mm" (default), "m", "cm" or "inch". STEP files
            carry their own unit: trimesh returns them in metres and they are converted to mm
            whatever ``units`` says.
        allow_multiple_bodies: accept a file of separate bodies as one rigid part
            (:func:`resolve_bodies`).
        limits: bounds on the work (file size, triangles; see :class:`LoadLimits`).

    Returns:
        A closed volume in mm; what the loader changed is in :func:`load_notes`.

    Raises:
        WorkpieceError: missing/empty/unreadable/too large file, unsupported type, an invalid
            mesh, separate bodies (unless allowed).
    """
    p = Path(path)
    factor = _check_units(units)
    if not p.exists():
        raise WorkpieceError(f"{p}: no such file")
    if p.is_dir():
        raise WorkpieceError(f"{p}: is a folder, not a mesh file")
    size = p.stat().st_size
    if size == 0:
        raise WorkpieceError(f"{p}: empty file")
    if size > limits.max_file_bytes:
        raise WorkpieceError(f"{p}: {size / 2**20:.0f} MiB, over the {limits.max_file_bytes / 2**20:.0f} MiB limit for a part; decimate it and try again")
    raw = _read(p)
    if len(raw.faces) > limits.max_faces:
        raise WorkpieceError(f"{p}: {len(raw.faces):,} triangles, over the {limits.max_faces:,} limit for a part; decimate it (e.g. in MeshLab or Blender) and try again")
    if p.suffix.lower() in STEP_FORMATS:
        factor = 1000.0
    raw.vertices = np.asarray(raw.vertices, dtype=float) * factor
    mesh = clean_mesh(raw, str(p), allow_multiple_bodies=allow_multiple_bodies)
    mesh = simplify_mesh(mesh, str(p), limits=limits, allow_multiple_bodies=allow_multiple_bodies)
    ext = mesh.extents
    if ext.max() < 1.0:
        warnings.warn(
            UnitsWarning(f"{p}: the part is only {ext.max():.3g} mm across; it looks like it was stored in metres", "m"),
            stacklevel=2,
        )
    elif ext.max() > 3000.0:
        warnings.warn(UnitsWarning(f"{p}: the part is {ext.max():.0f} mm across; check the units"), stacklevel=2)
    return mesh


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """Content hash of a mesh's geometry (vertices rounded to 1e-6 mm, faces)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.round(mesh.vertices, 6)).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


#: Probabilities closer than this to the most likely pose of their group count as a tie
#: (symmetric faces); ties are ordered by orientation, not by float noise (see :func:`stable_poses`).
POSE_TIE_PROB = 1e-6


def _orient3d(pa: np.ndarray, pb: np.ndarray, pc: np.ndarray, pd: np.ndarray) -> np.ndarray:
    """(N,) orientation of points ``pd`` to the planes (pa, pb, pc): > 0 above, < 0 below."""
    adx, ady, adz = (pa - pd).T
    bdx, bdy, bdz = (pb - pd).T
    cdx, cdy, cdz = (pc - pd).T
    return adx * (bdy * cdz - bdz * cdy) + bdx * (cdy * adz - cdz * ady) + cdx * (ady * bdz - adz * bdy)


def _landing_probabilities(tri: np.ndarray, com: np.ndarray) -> np.ndarray:
    """(F,) probability that each hull triangle is the first to touch the table when the part is
    dropped in a uniformly random orientation: its solid angle seen from the centre of mass over
    4 pi (L'Huilier's formula; a sliver gives 0, never NaN)."""
    sv = tri - com
    sv = sv / np.linalg.norm(sv, axis=2, keepdims=True)

    def side(i: int, j: int) -> np.ndarray:
        return np.arccos(np.clip(np.einsum("ij,ij->i", sv[:, i], sv[:, j]), -1.0, 1.0))

    a, b, c = side(0, 1), side(1, 2), side(2, 0)
    s = (a + b + c) / 2.0
    t = np.tan(s / 2) * np.tan((s - a) / 2) * np.tan((s - b) / 2) * np.tan((s - c) / 2)
    return np.arctan(np.sqrt(np.maximum(t, 0.0))) / np.pi


def _topple_successors(hull: trimesh.Trimesh, com: np.ndarray) -> np.ndarray:
    """(F,) the hull face each face topples onto (-1: the face is stable: the centre of mass
    projects inside it). The rule of Goldberg et al. as in ``trimesh.poses``: across the edge
    whose wedge from the face centroid holds the projected centre of mass (the first such
    neighbour in face-adjacency order, else the last neighbour)."""
    tri = hull.triangles
    nrm = hull.face_normals
    proj = com - np.einsum("ij,ij->i", nrm, com - tri[:, 0])[:, None] * nrm
    unstable = np.any(points_to_barycentric(tri, proj) < 0, axis=1)
    succ = np.full(len(tri), -1, dtype=np.int64)
    adj = hull.face_adjacency
    edges = hull.face_adjacency_edges
    rows = np.arange(len(adj))
    face = np.concatenate([adj[:, 0], adj[:, 1]])
    other = np.concatenate([adj[:, 1], adj[:, 0]])
    row = np.concatenate([rows, rows])
    o = np.lexsort((row, face))
    face, other, e = face[o], other[o], edges[row[o]]
    keep = unstable[face]
    face, other, e = face[keep], other[keep], e[keep]
    if len(face) == 0:
        return succ
    cen = hull.triangles_center[face]
    n = nrm[face]
    v1, v2 = hull.vertices[e[:, 0]], hull.vertices[e[:, 1]]
    swap = np.einsum("ij,ij->i", np.cross(v1 - cen, v2 - cen), n) < 0
    v1, v2 = np.where(swap[:, None], v2, v1), np.where(swap[:, None], v1, v2)
    p = proj[face]
    ok = (_orient3d(cen, v1, v1 + n, p) >= 0) & (_orient3d(cen, v2 + n, v2, p) >= 0)
    starts = np.flatnonzero(np.r_[True, face[1:] != face[:-1]])
    ends = np.r_[starts[1:], len(face)]
    first = np.minimum.reduceat(np.where(ok, np.arange(len(face)), len(face)), starts)
    succ[face[starts]] = other[np.where(first < len(face), first, ends - 1)]
    return succ


def _rest_faces(succ: np.ndarray) -> np.ndarray:
    """(F,) the face each face finally rests on, following topples (pointer doubling, log F
    vectorised steps). A topple cycle (near-coplanar faces, float noise) rests on its
    lowest-index face."""
    n = len(succ)
    idx = np.arange(n)
    jump = np.where(succ >= 0, succ, idx)
    low = idx.copy()
    for _ in range(max(1, int(np.ceil(np.log2(max(n, 2))))) + 1):
        low = np.minimum(low, low[jump])
        jump = jump[jump]
    cyclic = succ[jump] >= 0
    return np.where(cyclic, low[jump], jump)


def _pose_order(up: np.ndarray, probs: np.ndarray, tie: float = POSE_TIE_PROB) -> np.ndarray:
    """Order of poses: most likely first; poses whose probabilities tie (within ``tie`` of the
    most likely of their group, as symmetric faces do up to float noise) in the order of their
    up direction in the mesh frame (+z first, then +y, then +x, to 1e-4), so that the same part
    gives the same pose indices whatever the file format or vertex order."""
    by_p = np.argsort(-probs, kind="stable")
    group = np.empty(len(probs), dtype=np.int64)
    g, lead = -1, np.inf
    for i in by_p:
        if probs[i] < lead - tie:
            g, lead = g + 1, probs[i]
        group[i] = g
    u = np.round(up, 4) + 0.0
    return np.lexsort((-u[:, 0], -u[:, 1], -u[:, 2], group))


def hull_stable_poses(hull: trimesh.Trimesh, com: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting poses from a convex hull and a centre of mass (what they depend on).

    The quasi-static model of ``trimesh.poses.compute_stable_poses`` (landing probability by
    solid angle, topples to a stable face, coplanar stable faces merged by their normals to
    1e-3), vectorised: a hull of a million faces takes seconds, not minutes.

    Args:
        hull: a convex hull (closed, outward normals), mm.
        com: (3,) centre of mass, mm.

    Returns:
        transforms (P, 4, 4) that rest the part on z = 0 (not yet centred over the origin) and
        probabilities (P,), in the order of :func:`_pose_order`.
    """
    com = np.asarray(com, dtype=float)
    prob = _landing_probabilities(hull.triangles, com)
    rest = _rest_faces(_topple_successors(hull, com))
    total = np.bincount(rest, weights=prob, minlength=len(prob))
    sinks = np.flatnonzero((rest == np.arange(len(prob))) & (total > 0))
    keys = np.round(hull.face_normals[sinks], 3) + 0.0
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    probs = np.bincount(inverse.ravel(), weights=total[sinks])
    normals = hull.face_normals[sinks[first]].copy()
    # the table side of the pose: -normal points up. Where it is vertical up to float noise (the
    # one place where trimesh's frame below is discontinuous) snap it, so noise cannot turn the
    # part about z
    up = -normals
    vertical = np.hypot(up[:, 0], up[:, 1]) < 1e-6
    up[vertical] = np.array([0.0, 0.0, 1.0]) * np.sign(up[vertical, 2:3])
    x = np.stack([-up[:, 1], up[:, 0], np.zeros(len(up))], axis=1)
    nx = np.linalg.norm(x, axis=1, keepdims=True)
    x = np.where(nx > 0, x / np.where(nx > 0, nx, 1.0), np.array([1.0, 0.0, 0.0]))
    y = np.cross(up, x)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    T = np.zeros((len(up), 4, 4))
    T[:, 0, :3], T[:, 1, :3], T[:, 2, :3], T[:, 3, 3] = x, y, up, 1.0
    # lowest hull vertex: the resting face's own vertices (its plane supports the hull); for the
    # snapped poses every hull vertex
    face_v = hull.vertices[hull.faces[sinks[first]]]
    T[:, 2, 3] = -np.einsum("pj,pkj->pk", up, face_v).min(axis=1)
    if vertical.any():
        T[vertical, 2, 3] = -(up[vertical] @ hull.vertices.T).min(axis=1)
    order = _pose_order(up, probs)
    return T[order], probs[order]


@functools.lru_cache(maxsize=64)
def _stable_poses_cached(key: str, vertices: bytes, faces: bytes, nv: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.frombuffer(vertices).reshape(nv, 3)
    f = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    m = trimesh.Trimesh(v, f, process=False)
    return hull_stable_poses(m.convex_hull, m.center_mass)


def stable_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting poses, most likely first (:func:`hull_stable_poses` on the convex hull
    and the centre of mass; cached by content).

    Equally likely poses (symmetric faces) come in the order of their up direction in the mesh
    frame, so the pose indices do not depend on float noise, vertex order or file format.

    Returns:
        transforms (P, 4, 4) from the mesh frame to the world (part on z = 0, centre of mass above
        the origin), and their probabilities (P,).
    """
    key = mesh_hash(mesh)
    T, p = _stable_poses_cached(
        key,
        np.ascontiguousarray(mesh.vertices, dtype=float).tobytes(),
        np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes(),
        len(mesh.vertices),
    )
    out = []
    com = mesh.center_mass
    for t in T:
        t = t.copy()
        c = t[:3, :3] @ com + t[:3, 3]
        t[:2, 3] -= c[:2]
        out.append(t)
    return np.array(out), p.copy()


@dataclass
class Part:
    """A part in its pose on the table.

    Attributes:
        name: label used in reports.
        mesh: closed mesh in the world frame, mm; rests on z = 0, centre of mass above (0, 0).
        material: part material name (in the materials table).
        mass_kg: mass from the mesh volume and the material density.
        pose_index: index into :func:`stable_poses` (None for an explicit transform).
        pose: (4, 4) transform from the source mesh frame to the world.
        source: file the mesh came from, if any.
        notes: what the loader changed in the file's mesh (:func:`load_notes`: flipped shells,
            united bodies, several bodies held as one, simplification); [] when nothing.
    """

    name: str
    mesh: trimesh.Trimesh
    material: str
    mass_kg: float
    pose_index: int | None
    pose: np.ndarray
    source: str | None = None
    notes: list[dict[str, Any]] = field(default_factory=list)
    _hash: str | None = field(default=None, repr=False)

    @property
    def center_mass(self) -> np.ndarray:
        """(3,) centre of mass in the world frame, mm."""
        return np.asarray(self.mesh.center_mass, dtype=float)

    @property
    def r_max(self) -> float:
        """Largest distance from the centre of mass to the surface, mm (GraspIt's torque length)."""
        return float(np.linalg.norm(self.mesh.vertices - self.center_mass, axis=1).max())

    @property
    def height_mm(self) -> float:
        """Height of the part's top above the table, mm."""
        return float(self.mesh.bounds[1, 2])

    @property
    def content_hash(self) -> str:
        """Hash of the posed geometry and material (a cache key component)."""
        if self._hash is None:
            self._hash = hashlib.sha256((mesh_hash(self.mesh) + "|" + self.material).encode()).hexdigest()
        return self._hash


def make_part(
    mesh: trimesh.Trimesh,
    *,
    name: str,
    material: str,
    materials: MaterialTable,
    pose: int | np.ndarray = 0,
    source: str | None = None,
) -> Part:
    """Put a validated mesh (mm) in a stable pose (index, most likely first) or an explicit 4x4.

    The mass is not checked against a gripper's payload here: a part too heavy for the gripper
    is a design that cannot be made (:func:`gafd.grasp.rank_grasps` reports it), not an error.

    Raises:
        WorkpieceError: pose index out of range or a non-rigid pose matrix.
        ConfigError: unknown material.
    """
    mat = materials.material(material)
    if isinstance(pose, (int, np.integer)):
        transforms, _ = stable_poses(mesh)
        if not 0 <= int(pose) < len(transforms):
            raise WorkpieceError(f"{name}: pose {pose} out of range: the part has {len(transforms)} stable poses (0..{len(transforms) - 1})")
        T = transforms[int(pose)]
        idx: int | None = int(pose)
    else:
        T = np.asarray(pose, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) or np.linalg.det(T[:3, :3]) < 0:
            raise WorkpieceError(f"{name}: an explicit pose must be a 4x4 rigid transform (rotation and translation)")
        idx = None
    posed = mesh.copy()
    posed.apply_transform(T)
    if idx is None:  # explicit pose: put it on the table, centred
        shift = np.array([-posed.center_mass[0], -posed.center_mass[1], -posed.bounds[0, 2]])
        posed.apply_translation(shift)
        T = trimesh.transformations.translation_matrix(shift) @ T
    mass = float(posed.volume) * mat.density_kg_mm3
    return Part(name=name, mesh=posed, material=material, mass_kg=mass, pose_index=idx, pose=T, source=source, notes=load_notes(mesh))


def load_part(
    path: str | Path,
    *,
    materials: MaterialTable,
    units: str = "mm",
    pose: int | np.ndarray = 0,
    material: str = "aluminium",
    name: str | None = None,
    allow_multiple_bodies: bool = False,
) -> Part:
    """Load a mesh file and put it in a stable pose: :func:`load_mesh` then :func:`make_part`."""
    mesh = load_mesh(path, units=units, allow_multiple_bodies=allow_multiple_bodies)
    return make_part(mesh, name=name or Path(path).stem, material=material, materials=materials, pose=pose, source=str(path))


def horizontal_widths(points: np.ndarray, n_angles: int = 360) -> np.ndarray:
    """Width of a posed part across each horizontal direction (what the jaws close over), mm.

    Args:
        points: (N, 2) or (N, 3) points of the part in the world frame (posed on the table; its
            convex hull's vertices are enough), mm; only x and y are read.
        n_angles: directions, evenly spaced over [0, 180) deg.

    Returns:
        (n_angles,) widths, mm: the extent of the points along each direction.
    """
    a = np.linspace(0.0, np.pi, int(n_angles), endpoint=False)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    proj = np.asarray(points, dtype=float)[:, :2] @ d.T
    return proj.max(axis=0) - proj.min(axis=0)


def surface_patches(mesh: trimesh.Trimesh, angle_deg: float = 20.0) -> np.ndarray:
    """Group faces into surface patches: connected regions whose neighbouring faces bend less
    than ``angle_deg`` (coplanar facets and smooth regions).

    Returns:
        (F,) patch label per face, labels 0..P-1 ordered by decreasing patch area.
    """
    adj = mesh.face_adjacency
    ang = mesh.face_adjacency_angles
    keep = ang < np.radians(angle_deg)
    a = adj[keep]
    F = len(mesh.faces)
    g = coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(F, F))
    _, labels = connected_components(g, directed=False)
    area = np.bincount(labels, weights=mesh.area_faces)
    rank = np.empty_like(area, dtype=np.int64)
    rank[np.argsort(-area, kind="stable")] = np.arange(len(area))
    return rank[labels]


@dataclass(frozen=True)
class PointCloud:
    """Points spread evenly over a part's graspable surface.

    Attributes:
        points: (n, 3) mm, world frame.
        normals: (n, 3) OUTWARD unit normals (the inward normal is ``-normals``).
        faces: (n,) index of the face each point lies on.
        patches: (n,) surface patch label of each point.
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    patches: np.ndarray

    @property
    def inward_normals(self) -> np.ndarray:
        """(n, 3) inward unit normals."""
        return -self.normals


def point_cloud(part: Part, n_points: int, *, min_height_mm: float, seed: int | np.random.Generator = 0, oversample: int = 12) -> PointCloud:
    """An even point cloud with normals over the graspable surface.

    The graspable surface leaves out the faces on the table and everything below
    ``min_height_mm`` (the lowest height a fingertip can reach). Points are drawn uniformly by
    area (``oversample * n_points`` of them), then thinned by farthest-point sampling to
    ``n_points``, which spreads them evenly.

    Raises:
        WorkpieceError: when no surface is above ``min_height_mm``.
    """
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    rng = np.random.default_rng(seed)
    mesh = part.mesh
    tri = mesh.triangles
    zmax = tri[:, :, 2].max(axis=1)
    ok = (zmax > min_height_mm) & (mesh.area_faces > 0)
    if not ok.any():
        raise WorkpieceError(f"{part.name}: no surface above the lowest fingertip height {min_height_mm} mm")
    fidx = np.flatnonzero(ok)
    area = mesh.area_faces[fidx]
    m = n_points * oversample
    chosen = fidx[rng.choice(len(fidx), size=m, p=area / area.sum())]
    r = rng.random((m, 2))
    flip = r.sum(axis=1) > 1
    r[flip] = 1 - r[flip]
    t = tri[chosen]
    pts = t[:, 0] + r[:, :1] * (t[:, 1] - t[:, 0]) + r[:, 1:] * (t[:, 2] - t[:, 0])
    keep = pts[:, 2] >= min_height_mm
    pts, chosen = pts[keep], chosen[keep]
    if len(pts) < n_points:
        raise WorkpieceError(f"{part.name}: too little graspable surface above {min_height_mm} mm to place {n_points} points")
    sel = farthest_point_sampling(pts, n_points, start=int(rng.integers(len(pts))))
    patches = surface_patches(mesh)
    return PointCloud(points=pts[sel], normals=np.asarray(mesh.face_normals[chosen[sel]]), faces=chosen[sel], patches=patches[chosen[sel]])


def farthest_point_sampling(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of ``n`` points chosen greedily farthest from those already chosen.

    The loop is over the n chosen points (inherently sequential); each step is one vectorised
    distance update over all points.
    """
    d = np.full(len(points), np.inf)
    sel = np.empty(n, dtype=np.int64)
    cur = start
    for i in range(n):
        sel[i] = cur
        d = np.minimum(d, np.einsum("ij,ij->i", points - points[cur], points - points[cur]))
        cur = int(np.argmax(d))
    return sel
