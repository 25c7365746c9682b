"""Conformal fingertips as height fields over the jaw face (DESIGN.md, "3. Finger design").

The paper extrudes a preliminarily-designed fingertip along the closing axis until it meets the
part. Seen from the jaw, that gives for each point (y, z) of the jaw face one depth, so a
fingertip is a *height field*: the contact surface copies the part exactly where the jaw sees it,
nothing undercuts (the jaw can always open and release), and subtracting another part's contact
surface is a pointwise minimum.

Frames and coordinates (all lengths in mm)
------------------------------------------
* The part is placed in the **gripper frame** of its grasp (``inv(grasp.gripper_frame())``):
  origin at the TCP, x the closing axis (left jaw on -x, moving +x), z up (= world z), y = z x x.
* Each jaw works in a **jaw-local depth** ``u = -jaw * x`` (``jaw`` = -1 left, +1 right), so
  ``u = x`` for the left jaw and ``u = -x`` for the right jaw and "toward the part" is always +u.
  An **internal** grasp (:attr:`gafd.grasp_set.GraspSet.internal`: the jaws open in a bore) turns
  the direction round: ``u = +jaw * x`` (:func:`u_sign`), the fingertip is on the finger's outer
  face and its rays are cast from the grasp centre (in the bore) outward onto the inner surface:
  the blank extruded outward until it meets the inner surface.
  The face coordinates (y, z) are the gripper frame's for both jaws (no mirror in y).
* The face is sampled at the **nodes** ``y[i], z[j]`` of a regular grid of spacing ``res_mm``,
  with an odd number of nodes along each axis so that one node sits exactly on the grid centre
  (the jaw's contact centroid). The face spans ``[y[0], y[-1]] x [z[0], z[-1]]``; its width is
  ``face_width_mm`` rounded to an even number of steps. Node ``(i, j)`` carries a trapezoid
  area weight (``res^2``, half on an edge, a quarter at a corner) so that the weights add up to
  the face area exactly and the mesh of :meth:`Fingertip.to_mesh` (a piecewise-linear surface
  through the nodes) covers the same rectangle.
* The face is clipped at the bottom so that ``z[0] >= z_table + min_height_above_table_mm``,
  where ``z_table = -grasp.center[2]`` is the table (world z = 0) in the gripper frame.

The fingertip
-------------
``u_front = u_contact + imprint_mm`` is the front face of the blank (``u_contact`` is the
largest u of the jaw's contacts, so every contact of the jaw is imprinted), ``u_base =
u_front - tip_thickness_mm`` its back. Casting one ray per node along +u gives the first hit
``u_hit(y, z)`` on the part (``inf`` where the ray misses). The fingertip surface is
``s = min(u_hit, u_front)`` (never below ``u_base + min_floor_mm``; nodes raised to that floor
are counted in :attr:`Fingertip.n_floor`), and the solid is ``u in [u_base, s(y, z)]``.

The part touches the fingertip where ``u_hit <= s + tol``; the projected contact area Ap is the
sum of the node weights there, the true area As the sum of weight / |cos theta|, theta the angle
between the hit triangle's normal and the closing axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import trimesh

from gafd.errors import ConfigError, InfeasibleDesign
from gafd.grasp_set import JAWS, GraspSet
from gafd.raycast import mesh_scene

__all__ = [
    "Fingertip",
    "FingertipParams",
    "PartSurface",
    "bore_columns",
    "build_fingertip",
    "cast_part",
    "face_grid",
    "fingertip_pair",
    "floor_surface",
    "jaw_contact",
    "jaw_name",
    "jaw_sign",
    "node_weights",
    "part_in_gripper_frame",
    "printable_surface",
    "table_z",
    "u_sign",
]

#: smallest |cos| used for the true area (a grazing hit counts at most 1000x its projection)
MIN_COS = 1e-3


@dataclass(frozen=True)
class FingertipParams:
    """Parameters of a fingertip (mm).

    Attributes:
        face_width_mm: jaw face size along the gripper y axis.
        face_height_mm: jaw face size along z (before clipping at the table).
        res_mm: grid spacing (0.2-0.5 mm is the intended range; any value > 0 and no larger than a
            quarter of the face is accepted).
        imprint_mm: depth of the blank's front face beyond the jaw's contact point, toward the part.
        tip_thickness_mm: thickness of the blank along u, front face to base.
        min_height_above_table_mm: the lowest face node stays at least this high above the table.
        contact_tol_mm: the part touches a node where its distance to the surface along u is at
            most this.
        min_floor_mm: the surface is never carved closer than this to the base; nodes raised to
            this floor are counted (:attr:`Fingertip.n_floor`), never hidden.
    """

    face_width_mm: float = 30.0
    face_height_mm: float = 30.0
    res_mm: float = 0.4
    imprint_mm: float = 2.0
    tip_thickness_mm: float = 10.0
    min_height_above_table_mm: float = 1.0
    contact_tol_mm: float = 0.01
    min_floor_mm: float = 0.5

    def __post_init__(self) -> None:
        for key in ("face_width_mm", "face_height_mm", "res_mm", "tip_thickness_mm"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"FingertipParams.{key} must be a finite number > 0, got {v!r}")
        for key in ("imprint_mm", "min_height_above_table_mm", "contact_tol_mm", "min_floor_mm"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"FingertipParams.{key} must be a finite number >= 0, got {v!r}")
        if self.res_mm > 0.25 * min(self.face_width_mm, self.face_height_mm):
            raise ConfigError(
                f"FingertipParams.res_mm = {self.res_mm} is too coarse for a "
                f"{self.face_width_mm} x {self.face_height_mm} mm face: use at most a quarter of the "
                "smaller face side (0.2-0.5 mm is typical)"
            )
        if self.min_floor_mm >= self.tip_thickness_mm:
            raise ConfigError(
                f"FingertipParams.min_floor_mm ({self.min_floor_mm}) must be smaller than "
                f"tip_thickness_mm ({self.tip_thickness_mm})"
            )


@dataclass(frozen=True)
class PartSurface:
    """What one jaw sees of a part: the first ray hits over the face grid.

    Attributes:
        jaw: -1 left, +1 right.
        u_hit: (ny, nz) jaw-local depth u of the first hit, mm; ``inf`` where the ray misses.
        normals: (ny, nz, 3) outward unit normal of the hit triangle, gripper frame (0 on a miss).
        cos: (ny, nz) |cos| of the angle between that normal and the closing axis (0 on a miss).
    """

    jaw: int
    u_hit: np.ndarray
    normals: np.ndarray
    cos: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(ny, nz) bool, where the ray hit the part."""
        return np.isfinite(self.u_hit)


def u_sign(jaw: int, internal: bool = False) -> int:
    """Gripper-frame x per unit of jaw-local depth u (``x = u_sign * u``, +u toward the part): ``-jaw``
    for an external grasp (the jaw closes onto the part), ``+jaw`` for an internal one (it opens)."""
    return int(jaw) if internal else -int(jaw)


def jaw_sign(jaw: int | str) -> int:
    """-1 for the left jaw, +1 for the right; accepts -1/+1 or ``"left"``/``"right"``."""
    if isinstance(jaw, str):
        key = jaw.strip().lower()
        for name, sign in JAWS.items():
            if key in (name, name[0]):
                return sign
    elif jaw in JAWS.values():
        return int(jaw)
    raise ConfigError(f"jaw must be -1/'left' or +1/'right', got {jaw!r}")


def jaw_name(jaw: int) -> str:
    """The name (a key of :data:`gafd.grasp_set.JAWS`) of a jaw sign: ``"left"`` if negative, else ``"right"``."""
    return "left" if jaw < 0 else "right"


def table_z(grasp: GraspSet) -> float:
    """Height of the table (world z = 0) in the grasp's gripper frame, mm."""
    return float(-np.asarray(grasp.center, dtype=float)[2])


def part_in_gripper_frame(part: trimesh.Trimesh, grasp: GraspSet) -> trimesh.Trimesh:
    """A copy of ``part`` (world frame) moved into the grasp's gripper frame.

    The copy remembers its world-frame source (``metadata["gafd_world"]``: the mesh and the
    gripper-to-world transform) so that :func:`cast_part` casts on the source's ray-tracing
    scene (:func:`gafd.raycast.mesh_scene`), built once per part, instead of building one per
    placement.
    """
    T = grasp.gripper_frame()
    mesh = part.copy()
    mesh.apply_transform(np.linalg.inv(T))
    mesh.metadata["gafd_world"] = (part, T)
    return mesh


def jaw_contact(grasp: GraspSet, jaw: int | str) -> tuple[np.ndarray, float]:
    """The jaw's contact reference in the gripper frame.

    Returns:
        (centroid (2,) as (y, z) of the jaw's contacts, u_contact = the largest jaw-local depth u
        of those contacts), mm.

    Raises:
        InfeasibleDesign: the grasp has no contact on that jaw.
    """
    j = jaw_sign(jaw)
    sel = np.asarray(grasp.jaw) == j
    if not np.any(sel):
        raise InfeasibleDesign(
            f"the grasp has no contact on the {jaw_name(j)} jaw: a fingertip needs at least one; "
            "choose a grasp set with contacts on both jaws"
        )
    T = np.linalg.inv(grasp.gripper_frame())
    c = np.asarray(grasp.contacts, dtype=float)[sel] @ T[:3, :3].T + T[:3, 3]
    u = u_sign(j, bool(grasp.internal)) * c[:, 0]
    return c[:, 1:].mean(axis=0), float(u.max())


def face_grid(
    center_yz: np.ndarray, params: FingertipParams, z_min: float = -np.inf
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Node coordinates of a jaw face centred on ``center_yz``, clipped below at ``z_min``.

    Args:
        center_yz: (2,) face centre (y, z), gripper frame, mm.
        params: face size and resolution.
        z_min: lowest allowed node height, gripper frame, mm.

    Returns:
        y (ny,), z (nz,) node coordinates, mm, and the index (i, j) of the centre node.

    Raises:
        InfeasibleDesign: the clip removes the centre node (the contact is too close to the
            table for the jaw) or leaves fewer than two node rows.
    """
    r = params.res_mm
    hy = int(math.floor(params.face_width_mm / (2 * r) + 0.5))
    hz = int(math.floor(params.face_height_mm / (2 * r) + 0.5))
    y = center_yz[0] + r * np.arange(-hy, hy + 1, dtype=float)
    z = center_yz[1] + r * np.arange(-hz, hz + 1, dtype=float)
    keep = z >= z_min - 1e-9
    jc = hz - int(np.argmax(keep))
    if not keep[hz] or keep.sum() < 2:
        raise InfeasibleDesign(
            f"the jaw contact at z = {center_yz[1]:.3f} mm (gripper frame) is below the lowest "
            f"allowed fingertip height {z_min:.3f} mm: lower min_height_above_table_mm or choose a "
            "higher grasp"
        )
    return y, z[keep], (hy, jc)


def node_weights(ny: int, nz: int, res_mm: float) -> np.ndarray:
    """(ny, nz) trapezoid area weights of the face nodes, mm^2 (they add up to the face area)."""
    wy = np.ones(ny)
    wz = np.ones(nz)
    wy[[0, -1]] = 0.5
    wz[[0, -1]] = 0.5
    return np.outer(wy, wz) * res_mm**2


def cast_part(mesh_g: trimesh.Trimesh, jaw: int | str, y: np.ndarray, z: np.ndarray, internal: bool = False) -> PartSurface:
    """Cast one ray per face node along +u (the jaw's closing direction) onto a part.

    Args:
        mesh_g: the part in the gripper frame.
        jaw: -1/'left' (rays along +x) or +1/'right' (rays along -x).
        y: (ny,), z: (nz,) node coordinates, mm.
        internal: an internal grasp's fingertip: the rays start on the grasp centre's plane x = 0
            (in the bore) and run outward (left jaw along -x, right along +x); a ray that starts
            inside the part's material stops where it starts (u = 0).

    Returns:
        The :class:`PartSurface`. The hit depth is recomputed in float64 from the hit triangle's
        plane (the rays are cast by :mod:`gafd.raycast`, in float32).
    """
    j = jaw_sign(jaw)
    sx = u_sign(j, internal)
    Y, Z = np.meshgrid(np.asarray(y, float), np.asarray(z, float), indexing="ij")
    n = Y.size
    if internal:
        x0 = 0.0
    else:
        x0 = mesh_g.bounds[0, 0] - 1.0 if j < 0 else mesh_g.bounds[1, 0] + 1.0
    origins = np.column_stack([np.full(n, x0), Y.ravel(), Z.ravel()])
    d = np.array([float(sx), 0.0, 0.0])
    src = mesh_g.metadata.get("gafd_world")
    if src is not None and len(src[0].faces) == len(mesh_g.faces):
        # same faces in the same order: cast the rigidly moved rays on the world mesh's scene
        world, T = src
        tri = mesh_scene(world).first(origins @ T[:3, :3].T + T[:3, 3], T[:3, :3] @ d)
    else:
        tri = mesh_scene(mesh_g).first(origins, d)
    hit = tri >= 0
    u = np.full(n, np.inf)
    normals = np.zeros((n, 3))
    cos = np.zeros(n)
    if hit.any():
        t = tri[hit]
        fn = np.asarray(mesh_g.face_normals, dtype=float)[t]
        v0 = np.asarray(mesh_g.vertices, dtype=float)[np.asarray(mesh_g.faces)[t, 0]]
        o = origins[hit]
        nd = fn @ d
        # the ray o + s d meets the plane n.(p - v0) = 0 at s = n.(v0 - o) / n.d
        s = np.einsum("ij,ij->i", fn, v0 - o) / np.where(np.abs(nd) > 1e-12, nd, 1e-12)
        x_hit = o[:, 0] + s * d[0]
        if internal:  # a back face first: the ray started inside the material
            x_hit = np.where(nd > 0, x0, x_hit)
        u[hit] = sx * x_hit
        normals[hit] = fn
        cos[hit] = np.abs(nd)
    shape = Y.shape
    return PartSurface(jaw=j, u_hit=u.reshape(shape), normals=normals.reshape(shape + (3,)), cos=cos.reshape(shape))


@dataclass
class Fingertip:
    """The fingertip of one jaw: a height field ``u in [u_base, surface(y, z)]`` over the face.

    Attributes:
        jaw: -1 left, +1 right.
        y: (ny,) node y coordinates, gripper frame, mm.
        z: (nz,) node z coordinates, gripper frame, mm.
        surface: (ny, nz) jaw-local depth u of the fingertip's front surface, mm
            (gripper x = -jaw * u).
        u_front: the blank's front face, mm (jaw-local).
        u_base: the blank's base (back face toward the jaw), mm (jaw-local).
        res_mm: grid spacing, mm.
        center_index: (i, j) index of the centre node (the jaw's contact centroid).
        u_contact: jaw-local depth of the contact the blank was placed on, mm.
        frame: (4, 4) gripper -> world transform of the grasp the fingertip was built for.
        part: what the jaw sees of that part on this grid (None for a bare blank).
        n_floor: number of nodes raised to ``u_base + min_floor_mm`` (the part reached deeper).
        contact_tol_mm: default tolerance of the contact tests, mm.
        name: label (the part name for a single-part fingertip).
        internal: the fingertip of an internal grasp (on the finger's outer face, ``u = +jaw x``,
            see :func:`u_sign`).
    """

    jaw: int
    y: np.ndarray
    z: np.ndarray
    surface: np.ndarray
    u_front: float
    u_base: float
    res_mm: float
    center_index: tuple[int, int]
    u_contact: float
    frame: np.ndarray = field(default_factory=lambda: np.eye(4))
    part: PartSurface | None = None
    n_floor: int = 0
    contact_tol_mm: float = 0.01
    name: str = ""
    internal: bool = False

    # ----------------------------------------------------------------- geometry helpers
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nz)."""
        return self.surface.shape  # type: ignore[return-value]

    @property
    def weights(self) -> np.ndarray:
        """(ny, nz) node area weights, mm^2."""
        return node_weights(len(self.y), len(self.z), self.res_mm)

    @property
    def center_yz(self) -> np.ndarray:
        """(2,) the centre node (y, z), gripper frame, mm."""
        i, j = self.center_index
        return np.array([self.y[i], self.z[j]])

    @property
    def face_area_mm2(self) -> float:
        """Area of the jaw face, mm^2."""
        return float((self.y[-1] - self.y[0]) * (self.z[-1] - self.z[0]))

    @property
    def volume_mm3(self) -> float:
        """Volume of the height-field solid by the trapezoid rule over the nodes, mm^3."""
        return float(np.sum(self.weights * (self.surface - self.u_base)))

    def x_of(self, u: np.ndarray | float) -> np.ndarray:
        """Gripper-frame x of jaw-local depth(s) u, mm."""
        return u_sign(self.jaw, self.internal) * np.asarray(u, dtype=float)

    def _part(self, part: PartSurface | np.ndarray | None) -> PartSurface:
        p = self.part if part is None else part
        if p is None:
            raise ValueError("this fingertip has no part surface: pass one")
        if isinstance(p, np.ndarray):
            p = PartSurface(self.jaw, np.asarray(p, float), np.zeros(p.shape + (3,)), np.ones(p.shape))
        if p.u_hit.shape != self.surface.shape:
            raise ValueError(f"part surface has shape {p.u_hit.shape}, the fingertip {self.surface.shape}")
        return p

    # ----------------------------------------------------------------- contact measures
    def contact_mask(self, part_surface: PartSurface | np.ndarray | None = None, tol: float | None = None) -> np.ndarray:
        """(ny, nz) bool: nodes where the part touches the fingertip surface, ``u_hit <= s + tol``.

        Args:
            part_surface: a :class:`PartSurface` (or its (ny, nz) ``u_hit`` array) on this grid;
                default the part the fingertip was built for.
            tol: contact tolerance, mm; default :attr:`contact_tol_mm`.
        """
        p = self._part(part_surface)
        t = self.contact_tol_mm if tol is None else float(tol)
        return np.isfinite(p.u_hit) & (p.u_hit <= self.surface + t)

    def projected_area_mm2(self, part_surface: PartSurface | np.ndarray | None = None, tol: float | None = None) -> float:
        """Ap: contact area projected on the jaw face plane, mm^2."""
        return float(np.sum(self.weights[self.contact_mask(part_surface, tol)]))

    def true_area_mm2(self, part_surface: PartSurface | None = None, tol: float | None = None) -> float:
        """As: true contact area, mm^2 (node weight / |cos| of the part's normal to the axis)."""
        p = self._part(part_surface)
        m = self.contact_mask(p, tol)
        return float(np.sum(self.weights[m] / np.maximum(p.cos[m], MIN_COS)))

    # ----------------------------------------------------------------- mesh
    def to_mesh(self, world: bool = False) -> trimesh.Trimesh:
        """The closed height-field solid as a watertight triangle mesh.

        Top: the nodes at ``u = surface`` (two triangles per grid cell); base: the boundary nodes
        at ``u = u_base`` fanned around a centre vertex; side walls along the boundary.

        Args:
            world: vertices in the world frame (via :attr:`frame`) instead of the gripper frame.

        Returns:
            A :class:`trimesh.Trimesh` with outward normals (``is_volume`` true); vertices in mm.
        """
        ny, nz = self.shape
        Y, Z = np.meshgrid(self.y, self.z, indexing="ij")
        top = np.column_stack([self.surface.ravel(), Y.ravel(), Z.ravel()])  # (u, y, z)
        idx = np.arange(ny * nz).reshape(ny, nz)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        f_top = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        # boundary loop, counter-clockwise seen from +u (y right, z up)
        loop = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
        nb = len(loop)
        base = top[loop].copy()
        base[:, 0] = self.u_base
        centre = np.array([[self.u_base, 0.5 * (self.y[0] + self.y[-1]), 0.5 * (self.z[0] + self.z[-1])]])
        vertices = np.concatenate([top, base, centre])
        bidx = ny * nz + np.arange(nb)
        cidx = ny * nz + nb
        p_t, q_t = loop, np.roll(loop, -1)
        p_b, q_b = bidx, np.roll(bidx, -1)
        f_wall = np.concatenate([np.column_stack([p_t, p_b, q_b]), np.column_stack([p_t, q_b, q_t])])
        f_base = np.column_stack([np.full(nb, cidx), q_b, p_b])
        faces = np.concatenate([f_top, f_wall, f_base])
        # (u, y, z) -> gripper (x, y, z); where u = -x it mirrors, so flip the winding
        sx = u_sign(self.jaw, self.internal)
        vertices[:, 0] *= sx
        if sx < 0:
            faces = faces[:, ::-1]
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        if world:
            mesh.apply_transform(self.frame)
        return mesh

    def with_surface(self, surface: np.ndarray, *, n_floor: int | None = None, name: str | None = None) -> "Fingertip":
        """A copy with another surface (same grid and blank)."""
        return replace(
            self,
            surface=np.asarray(surface, dtype=float),
            n_floor=self.n_floor if n_floor is None else int(n_floor),
            name=self.name if name is None else name,
        )


def bore_columns(u_hit: np.ndarray, u_base: float, params: FingertipParams, center_i: int) -> tuple[int, int]:
    """The run of face columns (y) an internal fingertip may span: where no part surface comes
    closer than the floor (``u_base + min_floor_mm``), i.e. where the face still fits the bore.

    An internal fingertip sits on a concave inner surface; a face wider than the bore's chord at
    the blank's base would reach through the wall at its edges. Returns ``(lo, hi)`` (a slice of
    the y nodes) around ``center_i``; the whole face when the centre column itself is too close
    (the floor rule then counts the nodes, as for an external fingertip).
    """
    lo_u = u_base + params.min_floor_mm
    with np.errstate(invalid="ignore"):
        ok = np.all(~np.isfinite(u_hit) | (u_hit >= lo_u - 1e-9), axis=1)
    if not ok[center_i]:
        return 0, len(ok)
    lo = center_i - int(np.argmin(ok[center_i::-1])) + 1 if not ok[: center_i + 1].all() else 0
    hi = center_i + int(np.argmin(ok[center_i:])) if not ok[center_i:].all() else len(ok)
    if hi - lo < 2:
        return 0, len(ok)
    return lo, hi


def _trim(ps: PartSurface, lo: int, hi: int) -> PartSurface:
    return PartSurface(ps.jaw, ps.u_hit[lo:hi], ps.normals[lo:hi], ps.cos[lo:hi])


def floor_surface(surface: np.ndarray, u_base: float, params: FingertipParams) -> tuple[np.ndarray, int]:
    """The floor rule: no node of a fingertip surface below ``u_base + params.min_floor_mm``.

    The one home of the rule (single and merged fingertips). Nodes raised to the floor are
    counted, never hidden (:attr:`Fingertip.n_floor`).

    Args:
        surface: (ny, nz) surface heights ``u``, mm, jaw frame.
        u_base: the fingertip's base plane ``u``, mm.
        params: fingertip parameters (``min_floor_mm``).

    Returns:
        the floored surface (ny, nz), mm, and the number of nodes raised.
    """
    lo = u_base + params.min_floor_mm
    low = surface < lo
    return np.where(low, lo, surface), int(low.sum())


def carve_surface(u_hit: np.ndarray, cap: float, res_mm: float, max_slope: float = 2.0) -> np.ndarray:
    """The fingertip surface a part carves: ``min(u_hit, cap)``, made safe at steep steps.

    The mesh interpolates linearly between grid nodes, so across a step (a part edge: a hit next
    to a miss, a tooth next to a gap) the interpolated surface would cut into the part. Wherever a
    node stands more than ``max_slope * res_mm`` above a neighbour (8-neighbourhood), it is lowered
    to that neighbour: the step moves one cell outward, off the part. Smooth surfaces (slope below
    ``max_slope``) are untouched, so their contact areas stay exact to the grid.

    Args:
        u_hit: (ny, nz) depth of the part along u, ``inf`` where the ray misses, mm.
        cap: the blank's front, mm.
        res_mm: grid spacing, mm.
        max_slope: largest slope (rise per run) kept as it is.

    Returns:
        (ny, nz) surface depth, mm.
    """
    from scipy.ndimage import minimum_filter

    s = np.minimum(u_hit, cap)
    low = minimum_filter(s, size=3, mode="nearest")
    with np.errstate(invalid="ignore"):  # inf - inf where a whole neighbourhood misses
        step = (s - low) > max_slope * res_mm
    return np.where(step, low, s)


def _open_slivers(s: np.ndarray, keep: np.ndarray, k: int) -> np.ndarray:
    """Grey-scale opening of a height field with a flat ``k x k`` window, outside the face counted
    as no material: every node drops to the highest ``k x k`` block (inside the face) it belongs
    to, so a ridge, spike or edge lip narrower than the window goes; ``keep`` nodes stay."""
    from scipy.ndimage import grey_opening

    opened = grey_opening(s, size=(k, k), mode="constant", cval=-np.inf)
    return np.where(keep, s, np.minimum(s, opened))


def _limit_y_slope(s: np.ndarray, keep: np.ndarray, rise_mm: float, down: int) -> np.ndarray:
    """Lower every node that stands more than ``rise_mm`` above its neighbour one step along
    ``down`` (+1: +y, -1: -y), so no face of the surface descends along ``down`` steeper than the
    rise per step allows; ``keep`` nodes stay. One pass, row by row against the direction."""
    out = s.copy()
    rows = range(out.shape[0] - 2, -1, -1) if down > 0 else range(1, out.shape[0])
    for i in rows:
        nxt = out[i + down]
        out[i] = np.where(keep[i], out[i], np.minimum(out[i], nxt + rise_mm))
    return out


def printable_surface(
    surface: np.ndarray, keep: np.ndarray, *, res_mm: float, min_wall_mm: float | None,
    max_overhang_deg: float | None, floor_u: float, max_rounds: int = 8,
) -> tuple[np.ndarray, int | None]:
    """A fingertip surface that prints: slivers trimmed and, for the better of the two side-lying
    build orientations (``-y`` or ``+y`` up), the faces that would need support lowered to the
    overhang limit. Only material is removed and only off ``keep`` (the nodes any part touches),
    so every contact, advance, Ap, As and epsilon stays as it was.

    Two rules, applied in turn until neither changes anything (at most ``max_rounds``):

    * wall (``min_wall_mm``): a grey-scale opening with a flat window of
      ``ceil(min_wall / res) + 1`` nodes (it spans at least ``min_wall_mm``), outside the face
      counted as empty: a spike, a ridge between two cavities or a lip at the face's edge
      narrower than the nozzle rule goes down to the material around it.
    * overhang (``max_overhang_deg``, from the vertical): lying on its side with ``-down * y`` up,
      a node may stand at most ``res * tan(max_overhang_deg)`` above its neighbour on the ``down``
      side. Faces that still overhang are contact faces (left as they are; the print check counts
      them).

    Args:
        surface: (ny, nz) surface depth u, mm (jaw-local, +u toward the part).
        keep: (ny, nz) bool, nodes that must not change (the contact nodes of every part).
        res_mm: grid spacing, mm.
        min_wall_mm: the material's nozzle rule, mm; None: no sliver trim.
        max_overhang_deg: the material's overhang limit, deg; None: no overhang limit.
        floor_u: the lowest allowed depth (``u_base + min_floor_mm``), mm; never cut below.
        max_rounds: bound on the alternations of the two rules.

    Returns:
        (the surface (ny, nz), mm; ``down``: +1 when the surface was shaped for ``-y`` up, -1 for
        ``+y`` up, None without an overhang limit).
    """
    s0 = np.asarray(surface, dtype=np.float64)
    keep = np.asarray(keep, dtype=bool)
    if s0.shape != keep.shape:
        raise ConfigError(f"printable_surface: keep has shape {keep.shape}, the surface {s0.shape}")
    k = None if min_wall_mm is None else int(math.ceil(float(min_wall_mm) / res_mm - 1e-9)) + 1
    rise = None if max_overhang_deg is None else res_mm * math.tan(math.radians(float(max_overhang_deg))) * (1.0 - 1e-6)

    def shape(down: int | None) -> np.ndarray:
        s = s0
        for _ in range(max(int(max_rounds), 1)):
            prev = s
            if rise is not None and down is not None:
                s = _limit_y_slope(s, keep, rise, down)
            if k is not None and k > 1 and min(s.shape) >= k:
                s = _open_slivers(s, keep, k)
            s = np.maximum(s, np.minimum(floor_u, s0))
            if np.array_equal(s, prev):
                break
        return s

    if rise is None:
        return shape(None), None

    def left_over(s: np.ndarray, down: int) -> tuple[int, float]:
        d = s - (np.roll(s, -down, axis=0))
        d = d[:-1] if down > 0 else d[1:]
        return int((d > rise * (1 + 1e-6)).sum()), float((s0 - s).sum())

    cands = {dn: shape(dn) for dn in (1, -1)}
    down = min(cands, key=lambda dn: left_over(cands[dn], dn))
    return cands[down], down


def build_fingertip(
    part: trimesh.Trimesh,
    grasp: GraspSet,
    jaw: int | str,
    params: FingertipParams | None = None,
    *,
    grid: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None,
    mesh_g: trimesh.Trimesh | None = None,
    name: str = "",
) -> Fingertip:
    """The conformal fingertip of one jaw for one part and grasp.

    Args:
        part: the part mesh in the world frame (resting on the table z = 0), mm.
        grasp: the grasp set; its contacts on ``jaw`` place the blank.
        jaw: -1/'left' or +1/'right'.
        params: fingertip parameters (default :class:`FingertipParams`).
        grid: optional ``(y, z, center_index)`` as returned by :func:`face_grid`, to build on a
            given grid instead of one centred on this jaw's contact centroid.
        mesh_g: optional part already in the gripper frame (saves a transform).
        name: label stored in the fingertip.

    Returns:
        The :class:`Fingertip`, with the part's :class:`PartSurface` attached.

    Raises:
        InfeasibleDesign: no contact on the jaw, or the contact is too close to the table.
    """
    params = params or FingertipParams()
    j = jaw_sign(jaw)
    center_yz, u_c = jaw_contact(grasp, j)
    own_grid = grid is None
    if grid is None:
        grid = face_grid(center_yz, params, table_z(grasp) + params.min_height_above_table_mm)
    y, z, ci = grid
    mesh_g = part_in_gripper_frame(part, grasp) if mesh_g is None else mesh_g
    internal = bool(grasp.internal)
    ps = cast_part(mesh_g, j, y, z, internal)
    u_front = u_c + params.imprint_mm
    u_base = u_front - params.tip_thickness_mm
    if internal and own_grid:  # a face no wider than the bore allows (bore_columns)
        lo, hi = bore_columns(ps.u_hit, u_base, params, ci[0])
        y, ci, ps = y[lo:hi], (ci[0] - lo, ci[1]), _trim(ps, lo, hi)
    surface, n_floor = floor_surface(carve_surface(ps.u_hit, u_front, params.res_mm), u_base, params)
    return Fingertip(
        jaw=j, y=y, z=z, surface=surface, u_front=u_front, u_base=u_base, res_mm=params.res_mm,
        center_index=ci, u_contact=u_c, frame=grasp.gripper_frame(), part=ps, n_floor=n_floor,
        contact_tol_mm=params.contact_tol_mm, name=name, internal=internal,
    )


def fingertip_pair(
    part: trimesh.Trimesh,
    grasp: GraspSet,
    params: FingertipParams | None = None,
    *,
    mesh_g: trimesh.Trimesh | None = None,
    name: str = "",
) -> tuple[Fingertip, Fingertip]:
    """(left, right) fingertips of one part and grasp (the part is moved to the gripper frame once).

    ``mesh_g`` optionally gives the part already in the gripper frame.
    """
    mesh_g = part_in_gripper_frame(part, grasp) if mesh_g is None else mesh_g
    return (
        build_fingertip(part, grasp, -1, params, mesh_g=mesh_g, name=name),
        build_fingertip(part, grasp, 1, params, mesh_g=mesh_g, name=name),
    )
