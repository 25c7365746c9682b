"""Data arrangement: load and validate a part, put it in a stable pose, sample its graspable surface.

A :class:`Part` is a closed mesh in the world frame (mm), resting on the table z = 0 in one of its
stable poses, with its centre of mass above the origin, its material and its mass.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from gafd.config import Gripper, MaterialTable
from gafd.errors import WorkpieceError

log = logging.getLogger(__name__)

UNITS_TO_MM: dict[str, float] = {"mm": 1.0, "m": 1000.0, "cm": 10.0, "inch": 25.4, "in": 25.4}
MESH_FORMATS = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".3mf")
STEP_FORMATS = (".step", ".stp")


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


def _check_units(units: str) -> float:
    try:
        return UNITS_TO_MM[units]
    except KeyError:
        raise WorkpieceError(f"unknown units {units!r}; use one of: {', '.join(UNITS_TO_MM)}") from None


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
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds for garbage input
        raise WorkpieceError(f"{path}: cannot be read as a {suffix} mesh ({type(e).__name__}: {e})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise WorkpieceError(f"{path}: the file holds no triangle mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise WorkpieceError(f"{path}: the file holds no triangles (empty, or not a mesh)")
    return loaded


def clean_mesh(mesh: trimesh.Trimesh, source: str = "mesh") -> trimesh.Trimesh:
    """Merge vertices, drop degenerate and duplicate faces, and require a closed volume.

    Args:
        mesh: any triangle mesh (mm).
        source: name used in error messages (the file).

    Returns:
        A new mesh that is a closed, consistently wound volume with outward normals.

    Raises:
        WorkpieceError: NaN/inf vertices, no faces, holes (open edges), inconsistent winding,
            non-manifold edges or zero volume, naming the problem and the count.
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
        warnings.warn(f"{source}: inconsistent face winding was made consistent", stacklevel=2)
    if m.volume < 0:
        m.invert()
        warnings.warn(f"{source}: faces pointed inward; they were flipped to point outward", stacklevel=2)
    scale = float(np.max(m.extents))
    if not m.volume > 1e-9 * max(scale, 1e-12) ** 3:
        raise WorkpieceError(f"{source}: zero volume (a flat or degenerate shape: volume {m.volume:.3g})")
    if not m.is_volume:
        raise WorkpieceError(f"{source}: not a valid closed volume (trimesh is_volume is False)")
    return m


def load_mesh(path: str | Path, units: str = "mm") -> trimesh.Trimesh:
    """Load a part's mesh file in millimetres and validate it.

    Args:
        path: STL, OBJ, PLY, OFF, GLB/GLTF, 3MF (STEP with the ``step`` extra).
        units: the unit the file is stored in: "mm" (default), "m", "cm" or "inch". STEP files
            carry their own unit: trimesh returns them in metres and they are converted to mm
            whatever ``units`` says.

    Returns:
        A closed volume in mm.

    Raises:
        WorkpieceError: missing/empty/unreadable file, unsupported type, or an invalid mesh.
    """
    p = Path(path)
    factor = _check_units(units)
    if not p.exists():
        raise WorkpieceError(f"{p}: no such file")
    if p.is_dir():
        raise WorkpieceError(f"{p}: is a folder, not a mesh file")
    if p.stat().st_size == 0:
        raise WorkpieceError(f"{p}: empty file")
    raw = _read(p)
    if p.suffix.lower() in STEP_FORMATS:
        factor = 1000.0
    raw.vertices = np.asarray(raw.vertices, dtype=float) * factor
    mesh = clean_mesh(raw, str(p))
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


@functools.lru_cache(maxsize=64)
def _stable_poses_cached(key: str, vertices: bytes, faces: bytes, nv: int) -> tuple[np.ndarray, np.ndarray]:
    v = np.frombuffer(vertices).reshape(nv, 3)
    f = np.frombuffer(faces, dtype=np.int64).reshape(-1, 3)
    m = trimesh.Trimesh(v, f, process=False)
    # n_samples=1: deterministic (no perturbed centres of mass), so sigma is unused
    transforms, probs = trimesh.poses.compute_stable_poses(m, n_samples=1, threshold=0.0)
    order = np.argsort(-np.asarray(probs), kind="stable")
    return np.asarray(transforms)[order], np.asarray(probs)[order]


def stable_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting poses, most likely first.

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
    """

    name: str
    mesh: trimesh.Trimesh
    material: str
    mass_kg: float
    pose_index: int | None
    pose: np.ndarray
    source: str | None = None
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
    gripper: Gripper | None = None,
    source: str | None = None,
) -> Part:
    """Put a validated mesh (mm) in a stable pose (index, most likely first) or an explicit 4x4.

    Raises:
        WorkpieceError: pose index out of range, a non-rigid pose matrix, or a part heavier than
            the gripper's payload.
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
    if gripper is not None and mass > gripper.payload_kg:
        raise WorkpieceError(
            f"{name}: {mass:.3f} kg ({material}) exceeds the {gripper.name} payload of {gripper.payload_kg} kg"
        )
    return Part(name=name, mesh=posed, material=material, mass_kg=mass, pose_index=idx, pose=T, source=source)


def load_part(
    path: str | Path,
    *,
    materials: MaterialTable,
    units: str = "mm",
    pose: int | np.ndarray = 0,
    material: str = "aluminium",
    gripper: Gripper | None = None,
    name: str | None = None,
) -> Part:
    """Load a mesh file and put it in a stable pose: :func:`load_mesh` then :func:`make_part`."""
    mesh = load_mesh(path, units=units)
    return make_part(mesh, name=name or Path(path).stem, material=material, materials=materials, pose=pose, gripper=gripper, source=str(path))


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
