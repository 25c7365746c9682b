"""Finger bodies: from the fingertip's back to the jaw mount along a guideline (DESIGN.md, "3. Finger design").

The paper defines "a group of parametric lines ... as a guideline for designing the finger body"
whose parameters are adjusted automatically to keep the design feasible (maximum finger length,
jaw stroke), then sweeps a solid along it. Here the guideline is an axis-aligned polyline in the
jaw's (u, z) plane (u = -jaw * x, the jaw-local depth of :mod:`gafd.fingertip`, +u toward the
part), swept with a rectangular section ``thickness_mm`` (along the guideline's normal in the u-z
plane) x ``width`` (along y):

::

    z ^
      |  JJJJ|P|            z_mount + face_height   P = plate (bolt holes through along x)
      |  JJJJ|P|            z_mount                 JJJJ = jaw block behind the mount face
      |      |U|            upper run  u in [u_mount, u_mount + t], z in [z_step, z_mount]
      |      |BBBBBBBBB|    bar        z in [z_step, z_step + t]        (step != 0 only)
      |              |L|TT  lower run  u in [u_back - t, u_back], from the fingertip bottom;
      |              |L|TT  TT = fingertip, u in [u_base, s(y, z)] (a bridge fills any gap
      |              |L|TT  [u_back, u_base] over the fingertip's height)
      +------^-------------> u (toward the part; gripper x = -jaw * u)
          u_mount = the mount face (bolted to the jaw)

(drawn for an outward step; an inward step puts the upper run and the plate at larger u, above
the parts, which is what a gripper with a small stroke needs for a large part). The sweep of the
rectangular section along this axis-aligned polyline is the union of its boxes (corners filled).

Guideline parameters (all mm, jaw-local u, gripper-frame z):

* ``u_back``: front face of the lower run; ``u_back <= u_base`` (the fingertip's back), the gap is
  bridged over the fingertip's height.
* ``u_mount``: the mount face (the plate's back, bolted to the jaw); ``step = u_back - t -
  u_mount`` is the outward (> 0) or inward (< 0, reaching over the parts) step of the guideline.
* ``z_step``: height of the bar's bottom face (absent when ``step == 0``: one straight run).
* ``z_mount``: the clamp line, the bottom edge of the plate. Finger length = ``z_mount`` minus
  the fingertip bottom.

How they are chosen (:func:`choose_guideline`): every part, each at its own placement with this
finger at that part's advance, is cut to the body's y slab (exact manifold3d intersection),
projected onto the (u, z) plane and rasterised conservatively on a ``grid_mm`` grid. A body box
must keep ``clearance_mm`` from that projection (u, z and y) (a) along the whole closing stroke,
open (backed off ``open_clearance_mm``) to closed, and (b) during the descent of the open finger
from ``approach_height_mm`` above the grasp; the jaw block behind the mount face
(``jaw_depth_mm`` deep, the plate's height) too. The opening constraint is split per jaw (a
synchronous gripper moves both jaws symmetrically): for every part the mount face's distance
from the TCP plane at closing, ``h = -(u_mount + advance)``, must satisfy
``h >= min_opening_mm / 2`` and ``h + open_clearance_mm <= max_opening_mm / 2``. All feasible
combinations of a grid of ``u_back`` (``u_base`` back to ``u_base - max_back_offset_mm``), of
``u_mount`` (the interval the opening allows) and of ``z_step`` are searched (vectorised, prefix
sums over the raster); for each the lowest feasible ``z_mount`` is taken. The winner is the
shortest finger, then the smallest ``|step|``, then the smallest back offset, then the highest bar
(right under the plate, away from the table).

When that search finds nothing, :func:`choose_guideline` widens it within the gripper's limits
(a lower run up to :data:`ROUTE_BACK_OFFSET_MM` behind the fingertip, steps up to
:data:`ROUTE_MAX_STEP_MM`, then slimmer necks whose cantilever is no more compliant than a
full-length finger of the configured section); a body the configured search finds is never
changed. When no body exists, the reason names the blocking constraint and part(s) and the
nearest feasible change of the gripper: how much more stroke (probed) or how much longer a finger
than ``max_finger_length_mm`` would give one.

Shaped to print (:func:`build_finger` with a printable finger material, its ``min_wall_mm`` and
``max_overhang_deg``): the finger is made for lying on its side (``-y`` or ``+y`` up), where every
body wall is vertical. The plate spans the body's whole y extent (a narrower plate's side would
hang 1.2 mm over the build plate: 64 mm^2 of ceiling on the case studies), the bolt holes are
diamonds with the hole's diameter across the flats (45-degree faces), and the fingertip surface
goes through :func:`gafd.fingertip.printable_surface` (slivers the merge leaves trimmed, steep
steps lowered to 45 degrees toward the side that is down, for the better side) with every node a
part touches and its neighbours kept (:func:`kept_nodes`): only material is removed and no
contact moves, so advances, Ap, As, epsilon and the clash check stay as they were.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace

import manifold3d
import numpy as np
import trimesh

from gafd.config import Gripper, Material
from gafd.errors import ConfigError, InfeasibleDesign
from gafd.fingertip import Fingertip, cast_part, jaw_name, jaw_sign, printable_surface
from gafd.multifunction import touch_mask

__all__ = [
    "BodyParams",
    "Finger",
    "Guideline",
    "body_boxes",
    "body_solid",
    "build_finger",
    "choose_guideline",
    "jaw_opening_mm",
    "contact_nodes",
    "kept_nodes",
    "manifold_to_trimesh",
    "print_fingertip",
    "trimesh_to_manifold",
]


# ----------------------------------------------------------------------------- manifold helpers


def trimesh_to_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    """A manifold3d solid from a closed triangle mesh (float64 vertices, mm).

    The triangles carry their index as ``face_id``, so a boolean's output triangles can be traced
    back to the input triangle they lie on (``run_original_id`` names the input; do not call
    ``as_original()``, which renumbers the face ids).

    Raises:
        InfeasibleDesign: the mesh is not a valid closed manifold for manifold3d.
    """
    m = manifold3d.Manifold(
        manifold3d.Mesh64(
            # writeable C-ordered copies: nanobind rejects read-only views (trimesh caches them)
            vert_properties=np.array(mesh.vertices, dtype=np.float64, order="C"),
            tri_verts=np.array(mesh.faces, dtype=np.uint64, order="C"),
            # explicit face ids: the output's face_id is then the input triangle index (without
            # them manifold3d numbers coplanar groups its own way)
            face_id=np.arange(len(mesh.faces), dtype=np.uint64),
        )
    )
    if m.status() != manifold3d.Error.NoError:
        raise InfeasibleDesign(f"mesh is not a closed manifold ({m.status()}); cannot run booleans on it")
    return m


def manifold_to_trimesh(m: manifold3d.Manifold) -> trimesh.Trimesh:
    """A trimesh.Trimesh (no processing) from a manifold3d solid."""
    out = m.to_mesh64()
    v = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(out.tri_verts, dtype=np.int64).reshape(-1, 3)
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


def _box(lo, hi) -> manifold3d.Manifold:
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    return manifold3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


# ----------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class BodyParams:
    """Parameters of the finger body and of its guideline search (mm unless said otherwise).

    Attributes:
        thickness_mm: section thickness along the guideline's normal (along u for the runs).
        width_mm: section width along y; None: the fingertip's face width. The body spans the
            union of this width (centred on the fingertip) and the plate's width (centred on the
            jaw, y = 0).
        clearance_mm: smallest distance kept between the body (and the jaw block) and every part.
        open_clearance_mm: how far each jaw backs off from the grasp position when open.
        approach_height_mm: the open fingers descend from this height above the grasp.
        jaw_depth_mm: depth of the jaw block behind the mount face that must clear the parts too.
        max_back_offset_mm: largest distance of the lower run behind the fingertip's back.
        back_offset_step_mm: grid step of that offset.
        max_step_mm: largest |step| of the guideline.
        grid_mm: raster resolution of the clearance search (the result is conservative by it).
        search_extra_mm: the search also looks this far beyond the maximum finger length, to say
            by how much a too-long design misses.
        hole_segments: polygon segments of a bolt hole (a round hole; a finger shaped to print
            has diamond holes).
        print_shape: shape a finger of a printable material to print (:func:`print_fingertip`,
            the plate flush with the body, diamond holes); False builds it as before.
    """

    thickness_mm: float = 8.0
    width_mm: float | None = None
    clearance_mm: float = 2.0
    open_clearance_mm: float = 3.0
    approach_height_mm: float = 60.0
    jaw_depth_mm: float = 10.0
    max_back_offset_mm: float = 10.0
    back_offset_step_mm: float = 1.0
    max_step_mm: float = 60.0
    grid_mm: float = 0.5
    search_extra_mm: float = 100.0
    hole_segments: int = 32
    print_shape: bool = True

    def __post_init__(self) -> None:
        pos = ("thickness_mm", "grid_mm", "back_offset_step_mm")
        nonneg = ("clearance_mm", "open_clearance_mm", "approach_height_mm", "jaw_depth_mm",
                  "max_back_offset_mm", "max_step_mm", "search_extra_mm")
        for key in pos + nonneg:
            v = getattr(self, key)
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if key in pos else v >= 0)
            if not ok:
                raise ConfigError(f"BodyParams.{key} must be a finite number {'> 0' if key in pos else '>= 0'}, got {v!r}")
        if self.width_mm is not None and not (math.isfinite(self.width_mm) and self.width_mm > 0):
            raise ConfigError(f"BodyParams.width_mm must be None or a number > 0, got {self.width_mm!r}")
        if int(self.hole_segments) < 6:
            raise ConfigError(f"BodyParams.hole_segments must be >= 6, got {self.hole_segments!r}")


@dataclass(frozen=True)
class Guideline:
    """The chosen guideline of one finger body (jaw-local u, gripper-frame y and z; mm).

    Attributes:
        jaw: -1 left, +1 right.
        u_back_mm: front face of the lower run (<= u_base_mm).
        u_base_mm: the fingertip's back.
        u_mount_mm: the mount face (back of the upper run and of the plate).
        step_mm: ``u_back - thickness - u_mount``: > 0 outward, < 0 inward, 0 straight.
        z_bottom_mm: the fingertip's (and the body's) bottom.
        z_tip_top_mm: the fingertip's top.
        z_step_mm: bottom of the bar (None for a straight body).
        z_mount_mm: the clamp line (bottom edge of the plate).
        thickness_mm: section thickness.
        y_min_mm, y_max_mm: the body's extent along y.
        plate_thickness_mm, plate_width_mm, plate_height_mm: the mounting plate.
        print_ready: shaped for a printer (:func:`build_finger` with a printable material): the
            plate spans the body's whole y extent (no step whose side hangs over the build plate
            when the finger lies on its side) and the bolt holes are diamonds of the hole's
            diameter across the flats (45-degree faces, no support lying on a side or standing).
        build_up: the build orientation the fingertip was shaped for (``"-y"`` or ``"+y"`` up,
            the finger on its side), None when it was not.
    """

    jaw: int
    u_back_mm: float
    u_base_mm: float
    u_mount_mm: float
    step_mm: float
    z_bottom_mm: float
    z_tip_top_mm: float
    z_step_mm: float | None
    z_mount_mm: float
    thickness_mm: float
    y_min_mm: float
    y_max_mm: float
    plate_thickness_mm: float
    plate_width_mm: float
    plate_height_mm: float
    print_ready: bool = False
    build_up: str | None = None

    @property
    def straight(self) -> bool:
        """True when the body is one straight run (no bar)."""
        return self.z_step_mm is None

    @property
    def finger_length_mm(self) -> float:
        """z_mount minus the fingertip bottom, mm."""
        return self.z_mount_mm - self.z_bottom_mm

    @property
    def mount_x_mm(self) -> float:
        """Gripper-frame x of the mount face at the design position, mm."""
        return float(-self.jaw * self.u_mount_mm)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = asdict(self)
        d["jaw"] = jaw_name(self.jaw)
        d["finger_length_mm"] = self.finger_length_mm
        d["mount_x_mm"] = self.mount_x_mm
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}


@dataclass
class Finger:
    """A complete finger: fingertip + body + mounting plate with bolt holes.

    Attributes:
        mesh: the finger, gripper frame of the main part's grasp, at the design position; a
            closed volume (watertight, outward normals), mm.
        jaw: -1 left, +1 right.
        params: the chosen :class:`Guideline`.
        volume_mm3: the mesh's volume, mm^3.
        mass_g: volume times the finger material's density, g.
        tip_deflection_mm: cantilever estimate of the fingertip's deflection along the closing
            axis under the default grip force, ``F L^3 / (3 E I)`` with ``I = b h^3 / 12`` of the
            body section (b = body width along y, h = section thickness along u) and
            ``L = z_mount - z`` of the fingertip centre (the main contact node), mm. It treats the
            body as one straight beam clamped at the plate (a step adds compliance it ignores) and
            the fingertip as rigid.
        finger_length_mm: z_mount minus the fingertip bottom, mm.
        mount_x_mm: gripper-frame x of the mount face at the design position, mm.
        fingertip: the fingertip the finger was built on.
        body_mesh: the body and plate alone (no fingertip), same frame.
        tip_face_mask: (n_faces,) bool, faces of :attr:`mesh` that come from the fingertip's
            contact surface (the only faces allowed to touch a part).
        half_opening_mm: part name -> distance of the mount face from the TCP plane x = 0 when the
            finger is closed on that part, mm.
        body_params: the :class:`BodyParams` used.
        kept_nodes: (ny, nz) bool, the fingertip nodes the print shaping left alone (the contact
            patches, :func:`kept_nodes`); None when the finger was not shaped to print.
    """

    mesh: trimesh.Trimesh
    jaw: int
    params: Guideline
    volume_mm3: float
    mass_g: float
    tip_deflection_mm: float
    finger_length_mm: float
    mount_x_mm: float
    fingertip: Fingertip | None = None
    body_mesh: trimesh.Trimesh | None = None
    tip_face_mask: np.ndarray | None = None
    half_opening_mm: dict[str, float] = field(default_factory=dict)
    body_params: BodyParams = field(default_factory=BodyParams)
    kept_nodes: np.ndarray | None = None
    _manifold: manifold3d.Manifold | None = field(default=None, repr=False)

    def manifold(self) -> manifold3d.Manifold:
        """The finger as a manifold3d solid (cached)."""
        if self._manifold is None:
            self._manifold = trimesh_to_manifold(self.mesh)
        return self._manifold

    def kept_face_mask(self) -> np.ndarray:
        """(n_faces,) bool: faces of :attr:`mesh` on the fingertip's contact surface over a grid
        cell with a node the print shaping kept (:attr:`kept_nodes`; all False when None)."""
        out = np.zeros(len(self.mesh.faces), dtype=bool)
        tip = self.fingertip
        if self.kept_nodes is None or tip is None or self.tip_face_mask is None:
            return out
        c = np.asarray(self.mesh.triangles_center)[self.tip_face_mask]
        ny, nz = self.kept_nodes.shape
        iy = np.clip(np.floor((c[:, 1] - tip.y[0]) / tip.res_mm).astype(np.int64), 0, ny - 2)
        iz = np.clip(np.floor((c[:, 2] - tip.z[0]) / tip.res_mm).astype(np.int64), 0, nz - 2)
        k = self.kept_nodes
        out[self.tip_face_mask] = k[iy, iz] | k[iy + 1, iz] | k[iy, iz + 1] | k[iy + 1, iz + 1]
        return out

    def to_dict(self) -> dict:
        """JSON-ready summary (no mesh)."""
        return {
            "jaw": jaw_name(self.jaw),
            "guideline": self.params.to_dict(),
            "volume_mm3": float(self.volume_mm3),
            "mass_g": float(self.mass_g),
            "tip_deflection_mm": float(self.tip_deflection_mm),
            "finger_length_mm": float(self.finger_length_mm),
            "mount_x_mm": float(self.mount_x_mm),
            "half_opening_mm": {k: float(v) for k, v in self.half_opening_mm.items()},
            "n_faces": int(len(self.mesh.faces)),
            "body_params": asdict(self.body_params),
        }


def jaw_opening_mm(left: Finger, right: Finger, advance_left: float, advance_right: float) -> float:
    """Distance between the two mount faces when both fingers are closed on a part, mm.

    Args:
        left, right: the fingers (design position, same gripper frame).
        advance_left, advance_right: each jaw's advance for the part, mm.
    """
    return float((right.mount_x_mm - advance_right) - (left.mount_x_mm + advance_left))


# ----------------------------------------------------------------------------- raster


def _raster(tris: np.ndarray, ug0: float, zg0: float, r: float, ncol: int, nrow: int) -> np.ndarray:
    """Conservative raster of 2D triangles on a (ncol, nrow) grid of r x r cells.

    Args:
        tris: (n, 3, 2) triangles in (u, z), mm.
        ug0, zg0: lower-left corner of the grid, mm; cell (i, j) = [ug0 + i r, +r] x [zg0 + j r, +r].
        r: cell size, mm.

    Returns:
        (ncol, nrow) bool, True where a triangle touches the cell (exact per column: the z range
        of the triangle clipped to the column strip).
    """
    out = np.zeros((ncol, nrow), dtype=bool)
    if len(tris) == 0:
        return out
    u, z = tris[:, :, 0], tris[:, :, 1]
    i0 = np.floor((u.min(1) - ug0) / r).astype(np.int64)
    i1 = np.floor((u.max(1) - ug0) / r).astype(np.int64)
    keep = (i1 >= 0) & (i0 <= ncol - 1) & (z.max(1) >= zg0) & (z.min(1) <= zg0 + nrow * r)
    if not keep.any():
        return out
    u, z, i0, i1 = u[keep], z[keep], np.clip(i0[keep], 0, ncol - 1), np.clip(i1[keep], 0, ncol - 1)
    cnt = i1 - i0 + 1
    t = np.repeat(np.arange(len(cnt)), cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    col = i0[t] + (np.arange(len(t)) - start)
    a = ug0 + col * r
    b = a + r
    U, Z = u[t], z[t]
    inside = (U >= a[:, None]) & (U <= b[:, None])
    zlo = np.where(inside, Z, np.inf).min(1)
    zhi = np.where(inside, Z, -np.inf).max(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            u0, u1 = U[:, k], U[:, (k + 1) % 3]
            z0, z1 = Z[:, k], Z[:, (k + 1) % 3]
            du = u1 - u0
            for line in (a, b):
                s = (line - u0) / du
                ok = (du != 0) & (s >= 0) & (s <= 1)
                zc = z0 + s * (z1 - z0)
                zlo = np.where(ok, np.minimum(zlo, zc), zlo)
                zhi = np.where(ok, np.maximum(zhi, zc), zhi)
    valid = np.isfinite(zlo) & np.isfinite(zhi)
    j0 = np.floor((zlo[valid] - zg0) / r).astype(np.int64)
    j1 = np.floor((zhi[valid] - zg0) / r).astype(np.int64)
    col = col[valid]
    ok = (j1 >= 0) & (j0 <= nrow - 1)
    j0, j1, col = np.clip(j0[ok], 0, nrow - 1), np.clip(j1[ok], 0, nrow - 1), col[ok]
    w = nrow + 1
    diff = np.bincount(col * w + j0, minlength=ncol * w) - np.bincount(col * w + j1 + 1, minlength=ncol * w)
    return np.cumsum(diff.reshape(ncol, w), axis=1)[:, :nrow] > 0


def _part_triangles_uz(part_g: trimesh.Trimesh, jaw: int, y_lo: float, y_hi: float, shift_u: float) -> np.ndarray:
    """(n, 3, 2) triangles (u - shift_u, z) of the part cut to the slab y in [y_lo, y_hi].

    The cut is an exact manifold3d intersection (the caps make the projection that of the
    solid); a mesh manifold3d rejects falls back to the triangles that meet the slab (still
    conservative for a body attached outside the part) with a warning.
    """
    lo, hi = part_g.bounds
    if hi[1] < y_lo or lo[1] > y_hi:
        return np.zeros((0, 3, 2))
    try:
        pm = trimesh_to_manifold(part_g)
        slab = _box([lo[0] - 1, y_lo, lo[2] - 1], [hi[0] + 1, y_hi, hi[2] + 1])
        cut = manifold_to_trimesh(pm ^ slab)
        tri = cut.vertices[cut.faces]
    except InfeasibleDesign:
        warnings.warn("part mesh is not a closed manifold: clearance uses its raw triangles", stacklevel=3)
        tri = np.asarray(part_g.triangles)
        ty = tri[:, :, 1]
        tri = tri[(ty.max(1) >= y_lo) & (ty.min(1) <= y_hi)]
    if len(tri) == 0:
        return np.zeros((0, 3, 2))
    out = np.empty((len(tri), 3, 2))
    out[:, :, 0] = -jaw * tri[:, :, 0] - shift_u
    out[:, :, 1] = tri[:, :, 2]
    return out


class _Profiles:
    """Row profiles of the raster for vertical strips, with the closing sweep and descent folded in.

    For a body box u in [ua, ub] (design position, jaw-local) the box collides with a part during
    the closing stroke iff the box extended by ``oc`` toward -u meets the part at its closed
    placement, and during the descent iff the box, shifted -oc along u and extended up by the
    approach height D, meets it. ``E[j]`` is True where a box covering row j (after its clearance
    dilation in z) collides; a box is clear iff no row of its dilated z range is in E.
    """

    def __init__(self, B: np.ndarray, ug0: float, zg0: float, r: float, c: float, oc: float, D: float):
        self.ncol, self.nrow = B.shape
        self.S = np.zeros((self.ncol + 1, self.nrow), dtype=np.int32)
        np.cumsum(B, axis=0, out=self.S[1:])
        self.ug0, self.zg0, self.r, self.c, self.oc = ug0, zg0, r, c, oc
        self.nD = int(math.ceil(D / r))

    def _rows(self, ua: np.ndarray, ub: np.ndarray) -> np.ndarray:
        i0 = np.clip(np.floor((ua - self.ug0) / self.r).astype(np.int64), 0, self.ncol)
        i1 = np.clip(np.floor((ub - self.ug0) / self.r).astype(np.int64) + 1, 0, self.ncol)
        i1 = np.maximum(i1, i0)
        return (self.S[i1] - self.S[i0]) > 0

    def strip(self, ua, ub, front: bool = True) -> np.ndarray:
        """(K, nrow + 1) prefix sums of E for K strips [ua, ub] (front: dilate by c toward +u)."""
        ua = np.atleast_1d(np.asarray(ua, float))
        ub = np.atleast_1d(np.asarray(ub, float))
        lo = ua - self.c - self.oc
        hi = ub + (self.c if front else 0.0)
        rowc = self._rows(lo, hi)
        rowd = self._rows(lo, hi - self.oc)
        cw = np.zeros((len(ua), self.nrow + 1), dtype=np.int32)
        np.cumsum(rowd, axis=1, out=cw[:, 1:])
        j = np.arange(self.nrow)
        win = (cw[:, np.minimum(j + self.nD + 1, self.nrow)] - cw[:, j]) > 0
        E = rowc | win
        ce = np.zeros((len(ua), self.nrow + 1), dtype=np.int32)
        np.cumsum(E, axis=1, out=ce[:, 1:])
        return ce

    def blocked(self, ce: np.ndarray, k, zlo, zhi) -> np.ndarray:
        """Whether rows covering [zlo, zhi] (already dilated) are blocked in strip(s) k (broadcast)."""
        j0 = np.clip(np.floor((np.asarray(zlo) - self.zg0) / self.r).astype(np.int64), 0, self.nrow)
        j1 = np.clip(np.floor((np.asarray(zhi) - self.zg0) / self.r).astype(np.int64) + 1, 0, self.nrow)
        j1 = np.maximum(j1, j0)
        return (ce[k, j1] - ce[k, j0]) > 0


# ----------------------------------------------------------------------------- search


@dataclass
class _Search:
    feasible: bool
    best: dict | None
    best_any_length: dict | None


def _search(prof: _Profiles, *, ub_arr, um_arr, u_base, z0, z1, t, p, H, jd, c, Lmax, Lsearch, max_step) -> _Search:
    """Vectorised search over (u_back, u_mount, z_step); lowest z_mount for each."""
    r = prof.r
    Zm = z1 + r * np.arange(int(math.floor((z0 + Lsearch - z1) / r)) + 1)
    Zs = z0 + r * np.arange(int(math.floor(Lsearch / r)) + 1)
    cols: list[tuple[np.ndarray, ...]] = []  # (zm, step, off, zs, ub, um) arrays

    ceA = prof.strip(ub_arr - t, np.full_like(ub_arr, u_base), front=False)
    okA = ~prof.blocked(ceA, np.arange(len(ub_arr)), z0 - c, z1)
    ceL = prof.strip(ub_arr - t, ub_arr, front=True)
    ceU = prof.strip(um_arr, um_arr + t, front=True)
    ceM = prof.strip(um_arr - jd, um_arr + p, front=True)
    kb = np.arange(len(ub_arr))
    km = np.arange(len(um_arr))
    mount_ok = ~prof.blocked(ceM, km[:, None], Zm[None, :] - c, Zm[None, :] + H + c)  # (Km, Nm)

    # --- straight: u_mount = u_back - t
    for ib, ub in enumerate(ub_arr):
        hit = np.flatnonzero(np.isclose(um_arr, ub - t, atol=1e-9))
        if hit.size == 0 or not okA[ib]:
            continue
        im = int(hit[0])
        okL = ~prof.blocked(ceL, ib, np.full_like(Zm, z1), Zm + c)
        ok = okL & mount_ok[im]
        if ok.any():
            q = int(np.argmax(ok))
            zm = Zm[q]
            cols.append(tuple(np.array([v]) for v in (zm, 0.0, u_base - ub, np.nan, ub, ub - t)))

    # --- stepped: all pairs
    IB, IM = np.meshgrid(kb, km, indexing="ij")
    IB, IM = IB.ravel(), IM.ravel()
    UB, UM = ub_arr[IB], um_arr[IM]
    step = UB - t - UM
    sel = (np.abs(step) > 1e-9) & (np.abs(step) <= max_step + 1e-9) & okA[IB]
    IB, IM, UB, UM, step = IB[sel], IM[sel], UB[sel], UM[sel], step[sel]
    if len(IB):
        inward = step < 0
        bar_lo = np.where(inward, UB - t, UM)
        bar_hi = np.where(inward, UM + t, UB - t)
        # bars are two families: outward (front face inside the lower run) and inward
        ceB_in = prof.strip(bar_lo, bar_hi, front=True)
        ceB_out = prof.strip(bar_lo, bar_hi, front=False)
        kp = np.arange(len(IB))[:, None]
        ZS = Zs[None, :]
        okBar = np.where(
            inward[:, None],
            ~prof.blocked(ceB_in, kp, ZS - c, ZS + t + c),
            ~prof.blocked(ceB_out, kp, ZS - c, ZS + t + c),
        )
        need_L = ZS + t > z1
        okL = ~need_L | ~prof.blocked(ceL, IB[:, None], np.full_like(ZS, z1), ZS + t + c)
        ok = okBar & okL & ~(inward[:, None] & (ZS < z1 - 1e-9))
        zm_low = np.maximum(z1, ZS + t)
        q_low = np.ceil((zm_low - z1) / r - 1e-9).astype(np.int64)
        nm = len(Zm)
        idx = np.where(mount_ok, np.arange(nm)[None, :], nm)
        nxt = np.minimum.accumulate(idx[:, ::-1], axis=1)[:, ::-1]
        nxt = np.concatenate([nxt, np.full((len(um_arr), 1), nm)], axis=1)
        q = nxt[IM[:, None], np.minimum(q_low, nm)]
        have = q < nm
        zm = Zm[np.minimum(q, nm - 1)]
        okU = ~prof.blocked(ceU, IM[:, None], ZS - c, zm + c)
        ok &= have & okU
        ip, iq = np.nonzero(ok)
        if ip.size:
            zmv = zm[ip, iq]
            cols.append((zmv, step[ip], u_base - UB[ip], Zs[iq], UB[ip], UM[ip]))

    if not cols:
        return _Search(False, None, None)
    zm, step, off, zs, ub, um = (np.concatenate(a) for a in zip(*cols))
    names = ("zm", "step", "off", "zs", "ub", "um")

    def pick(sel: np.ndarray) -> dict | None:
        if not sel.any():
            return None
        k = np.flatnonzero(sel)
        order = np.lexsort((-np.nan_to_num(zs[k]), off[k], np.abs(step[k]), zm[k]))
        i = int(k[order[0]])
        return {n: float(v[i]) for n, v in zip(names, (zm, step, off, zs, ub, um))}

    within = zm - z0 <= Lmax + 1e-9
    best = pick(within)
    return _Search(best is not None, best, pick(np.ones_like(within)))


#: Widened search tried when the configured one finds no body (see :func:`choose_guideline`):
#: the lower run up to this far behind the fingertip's back, mm ...
ROUTE_BACK_OFFSET_MM = 30.0
#: ... guideline steps up to this, mm (routing out around, or in over, a wide part) ...
ROUTE_MAX_STEP_MM = 150.0
#: ... and a section no thinner than this, mm (a slimmer neck, see :func:`choose_guideline`).
MIN_NECK_MM = 4.0
#: Extra stroke (both jaws together, mm) tried when saying how much more a blocked body needs.
_STROKE_PROBES_MM = (5.0, 10.0, 20.0, 40.0, 80.0)


class _NoBody(InfeasibleDesign):
    """No guideline, tagged with the constraint that blocks it (``kind``) and how much it misses."""

    def __init__(self, kind: str, message: str, *, over_mm: float = 0.0, short_mm: float = 0.0,
                 parts: Sequence[str] = ()) -> None:
        super().__init__(message, parts=parts)
        self.kind = kind  # "tip", "spread", "step", "length" or "clearance"
        self.over_mm = over_mm  # finger length beyond the gripper's limit
        self.short_mm = short_mm  # one jaw's travel missing


def _route_params(params: BodyParams) -> list[BodyParams]:
    """The widened searches, in the order tried: a wider guideline range at the configured
    section, then the same with slimmer sections (3/4 and 1/2 of it, never under MIN_NECK_MM)."""
    wide = replace(params, max_back_offset_mm=max(params.max_back_offset_mm, ROUTE_BACK_OFFSET_MM),
                   max_step_mm=max(params.max_step_mm, ROUTE_MAX_STEP_MM),
                   back_offset_step_mm=max(params.back_offset_step_mm, 2.0))
    out = [wide] if wide != params else []
    for f in (0.75, 0.5):
        t = max(MIN_NECK_MM, f * params.thickness_mm)
        if t < params.thickness_mm - 1e-9 and all(abs(t - q.thickness_mm) > 1e-9 for q in out):
            out.append(replace(wide, thickness_mm=t))
    return out


def choose_guideline(
    fingertip: Fingertip,
    jaw: int | str,
    parts_g: Mapping[str, trimesh.Trimesh],
    advances: Mapping[str, float],
    gripper: Gripper,
    params: BodyParams | None = None,
) -> Guideline:
    """Choose the guideline parameters of one finger body (see the module docstring).

    The configured search runs first (so every body it finds is unchanged). When it finds none,
    the search is widened within the gripper's limits, in this order: the lower run up to
    :data:`ROUTE_BACK_OFFSET_MM` behind the fingertip with steps up to :data:`ROUTE_MAX_STEP_MM`
    (routing out around, or in over, a tall or wide part); then slimmer sections (3/4 and 1/2 of
    ``thickness_mm``, at least :data:`MIN_NECK_MM`), each kept only where its cantilever is no
    more compliant than a full-length finger of the configured section, i.e. ``t >= thickness_mm
    * L / max_finger_length_mm`` for its finger length ``L`` (the deflection ``F L^3 / (3 E b t^3
    / 12)`` of :class:`Finger` is then at most that of the configured section at the gripper's
    maximum finger length). Only the gripper's limits (opening range, finger length) and the
    configured clearances are never relaxed.

    Args:
        fingertip: the (merged) fingertip of this jaw, gripper frame of the main part's grasp.
        jaw: -1/'left' or +1/'right' (must match the fingertip).
        parts_g: part name -> part mesh in the gripper frame, each at its own grasp's placement.
        advances: part name -> this jaw's advance for the part (jaw displacement along u from the
            design position to first touch, :attr:`gafd.multifunction.JawContact.advance_mm`), mm.
        gripper: the gripper (stroke, openings, maximum finger length, jaw interface).
        params: :class:`BodyParams`.

    Returns:
        The :class:`Guideline` (its ``thickness_mm`` is the section used).

    Raises:
        ConfigError: the jaw does not match the fingertip, or the part and advance names differ.
        InfeasibleDesign: no guideline meets the constraints, even widened; the message (that of
            the configured search) names the constraint (jaw opening, finger length or body
            clearance), the part(s) and by how much it is missed, and ends with the nearest
            feasible change of the gripper ("needs 12.0 mm more stroke", "a finger 18.0 mm
            longer than the ... allows") where one exists.
    """
    params = params or BodyParams()
    try:
        return _choose_once(fingertip, jaw, parts_g, advances, gripper, params)
    except _NoBody as e:
        first = e
    if first.kind == "tip":
        raise InfeasibleDesign(str(first), parts=first.parts)
    Lmax, t0 = gripper.max_finger_length_mm, params.thickness_mm
    # the shortest finger length limit that would accept a body of the configured section (configured search)
    need_L = first.over_mm + Lmax if first.kind == "length" else math.inf
    # the widened searches look for bodies within the length limit only (search_extra_mm = 0: cheaper);
    # the slimmest section first: where it finds no body, no thicker one does (a thinner box inside
    # a thicker one's place is clear wherever that is); then the thicker ones, stiffest first
    routes = [replace(q, search_extra_mm=0.0) for q in _route_params(params)]
    tried: list[Guideline] = []
    for q in ([routes[-1]] + routes[:-1]) if routes else []:
        try:
            tried.append(_choose_once(fingertip, jaw, parts_g, advances, gripper, q, explain=False))
        except _NoBody:
            if q is routes[-1]:
                break
    ok = [g for g in tried if g.thickness_mm >= t0 - 1e-9 or g.thickness_mm >= t0 * g.finger_length_mm / Lmax - 1e-9]
    if ok:
        return max(ok, key=lambda g: g.thickness_mm)
    change = _nearest_change(first, need_L - Lmax, fingertip, jaw, parts_g, advances, gripper, params)
    raise InfeasibleDesign(f"{first}; {change}", parts=first.parts)


def _nearest_change(
    first: _NoBody, longer_mm: float, fingertip: Fingertip, jaw: int | str, parts_g: Mapping[str, trimesh.Trimesh],
    advances: Mapping[str, float], gripper: Gripper, params: BodyParams,
) -> str:
    """The nearest change of the gripper that gives a body (text): a longer finger where one exists
    (``longer_mm``: how much the finger length limit must grow for a body of the configured
    section; inf: none), else more stroke (both jaws together, found by probing
    :data:`_STROKE_PROBES_MM` and bisecting; only then, the probes cost a search each)."""
    name, Lmax, stroke = gripper.name, gripper.max_finger_length_mm, gripper.stroke_mm
    if first.kind == "spread":
        return f"nearest feasible change: needs {2.0 * first.short_mm:.1f} mm more stroke than the {name}'s {stroke:g} mm"
    if math.isfinite(longer_mm):  # a longer finger is printed, more stroke needs another gripper: no probes
        return (f"nearest feasible change: a finger {math.ceil(longer_mm * 10) / 10:.1f} mm longer than the {name} "
                f"allows (max_finger_length_mm = {Lmax:g})")
    # probes on a 1 mm grid (4x fewer cells than the default 0.5 mm), within the length limit: an estimate
    routes = [replace(q, grid_mm=max(q.grid_mm, 1.0), search_extra_mm=0.0) for q in (_route_params(params) or [params])]

    def probe(extra: float) -> bool:
        """Whether the widened search finds a body with ``extra`` mm more stroke: the slimmest section
        first (the most room; when it fails, so do the thicker ones), then, where its neck is too
        compliant for its length, the thicker ones."""
        g2 = gripper.model_copy(update={"stroke_mm": stroke + extra})
        for q in reversed(routes):
            try:
                g = _choose_once(fingertip, jaw, parts_g, advances, g2, q, explain=False)
            except _NoBody:
                return False
            if g.thickness_mm >= params.thickness_mm * min(1.0, g.finger_length_mm / Lmax) - 1e-9:
                return True
        return False

    lo, more = 0.0, ""
    for extra in _STROKE_PROBES_MM:
        if probe(extra):
            hi = extra
            for _ in range(2):  # bisect the bracket to a quarter
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if probe(mid) else (mid, hi)
            more = f"needs {hi:.1f} mm more stroke than the {name}'s {stroke:g} mm"
            break
        lo = extra
    if more:
        return "nearest feasible change: " + more
    return (f"no stroke up to {_STROKE_PROBES_MM[-1]:g} mm more than the {name}'s {stroke:g} mm and no finger up to "
            f"{params.search_extra_mm:g} mm longer gives a body: move the grasp, reduce the clearance or the fingertip size")


def _choose_once(
    fingertip: Fingertip,
    jaw: int | str,
    parts_g: Mapping[str, trimesh.Trimesh],
    advances: Mapping[str, float],
    gripper: Gripper,
    params: BodyParams,
    explain: bool = True,
) -> Guideline:
    """One guideline search with fixed parameters (see :func:`choose_guideline`); ``explain``
    False skips the per-part searches that name the part in the message (kind and figures stay).

    Raises:
        _NoBody: as :func:`choose_guideline`'s InfeasibleDesign, tagged with the constraint.
    """
    j, jname, adv = _guideline_inputs(fingertip, jaw, parts_g, advances)
    t, c, oc = params.thickness_mm, params.clearance_mm, params.open_clearance_mm
    r, D, jd = params.grid_mm, params.approach_height_mm, params.jaw_depth_mm
    jawi = gripper.jaw
    p, H, W = jawi.plate_thickness_mm, jawi.face_height_mm, jawi.face_width_mm
    Lmax = gripper.max_finger_length_mm
    u_base = float(fingertip.u_base)
    y0, y1 = float(fingertip.y[0]), float(fingertip.y[-1])
    z0, z1 = float(fingertip.z[0]), float(fingertip.z[-1])
    if params.width_mm is not None:
        yc = 0.5 * (y0 + y1)
        y0, y1 = yc - 0.5 * params.width_mm, yc + 0.5 * params.width_mm
    yb0, yb1 = min(y0, -0.5 * W), max(y1, 0.5 * W)

    m_lo, m_hi, offs, ub_arr, um_arr = _mount_faces(adv, gripper, params, u_base, jname)
    if z1 - z0 > Lmax + 1e-9:
        raise _NoBody(
            "tip",
            f"{jname} finger: finger length: the fingertip alone is {z1 - z0:.2f} mm tall, longer than the "
            f"gripper's max_finger_length_mm = {Lmax} mm by {z1 - z0 - Lmax:.2f} mm: use a smaller face height"
        )
    Lsearch = max(Lmax, z1 - z0 + t) + params.search_extra_mm

    # --- raster of every part at its closed placement, in the design frame
    ug0 = min(float(um_arr.min()) - jd, float(ub_arr.min()) - t) - c - oc - 2 * r
    ug1 = max(u_base, float(um_arr.max()) + max(t, p)) + c + 2 * r
    zg0 = z0 - c - 2 * r
    zg1 = z0 + Lsearch + H + c + D + 2 * r
    ncol = int(math.ceil((ug1 - ug0) / r))
    nrow = int(math.ceil((zg1 - zg0) / r))
    rasters = {
        n: _raster(_part_triangles_uz(parts_g[n], j, yb0 - c, yb1 + c, adv[n]), ug0, zg0, r, ncol, nrow)
        for n in parts_g
    }
    B = np.logical_or.reduce(list(rasters.values()))
    kw = dict(ub_arr=ub_arr, um_arr=um_arr, u_base=u_base, z0=z0, z1=z1, t=t, p=p, H=H, jd=jd, c=c,
              Lmax=Lmax, Lsearch=Lsearch, max_step=params.max_step_mm)
    res = _search(_Profiles(B, ug0, zg0, r, c, oc, D), **kw)
    if not res.feasible:
        if not explain:
            raise _NoBody("clearance" if res.best_any_length is None else "length", "no guideline",
                          over_mm=math.inf if res.best_any_length is None else res.best_any_length["zm"] - z0 - Lmax)
        # each part alone: within the length limit only where a longer body exists (cheaper), else any length
        kw_alone = kw | {"Lsearch": max(Lmax, z1 - z0 + t)} if res.best_any_length is not None else kw
        raise _no_guideline(
            res, {n: res if len(parts_g) == 1 else _search(_Profiles(rasters[n], ug0, zg0, r, c, oc, D), **kw_alone)
                  for n in parts_g},
            jname=jname, z0=z0, Lmax=Lmax, c=c, D=D, u_base=u_base, offs=offs, m_lo=m_lo, m_hi=m_hi, Lsearch=Lsearch,
        )
    b = res.best
    straight_body = abs(b["step"]) < 1e-9
    return Guideline(
        jaw=j, u_back_mm=float(b["ub"]), u_base_mm=u_base, u_mount_mm=float(b["um"]), step_mm=float(b["step"]),
        z_bottom_mm=z0, z_tip_top_mm=z1, z_step_mm=None if straight_body else float(b["zs"]),
        z_mount_mm=float(b["zm"]), thickness_mm=t, y_min_mm=yb0, y_max_mm=yb1,
        plate_thickness_mm=p, plate_width_mm=W, plate_height_mm=H,
    )


def _no_guideline(
    res: _Search, alone: Mapping[str, _Search], *, jname: str, z0: float, Lmax: float, c: float, D: float,
    u_base: float, offs: np.ndarray, m_lo: float, m_hi: float, Lsearch: float,
) -> _NoBody:
    """Why the guideline search found nothing: the finger length, else the body clearance.

    ``res`` is the search with every part, ``alone`` the search with each part alone; lengths in mm.
    The length reason names the part(s) that alone need a finger longer than ``Lmax`` (else the
    parts together); the clearance reason the part(s) no body of any length clears alone.
    """
    if res.best_any_length is not None:
        b = res.best_any_length
        L = b["zm"] - z0
        long_alone = [n for n, r in alone.items() if r.best is None]
        who = f"part(s) {long_alone}" if long_alone else f"the parts {sorted(alone)} together"
        return _NoBody(
            "length",
            f"{jname} finger: finger length: the shortest body that clears every part (clearance {c} mm, "
            f"open and closed, descent from {D} mm) needs z_mount = {b['zm']:.2f} mm, a finger length of "
            f"{L:.2f} mm > max_finger_length_mm = {Lmax} mm (by {L - Lmax:.2f} mm); {who} set the length",
            over_mm=float(L - Lmax), parts=long_alone,
        )
    blocked = [n for n, r in alone.items() if not r.best_any_length]
    who = f"part(s) {blocked}" if blocked else f"the parts {sorted(alone)} together"
    return _NoBody(
        "clearance",
        f"{jname} finger: body clearance: no guideline keeps clearance_mm = {c} mm from {who} (open and closed, "
        f"descent from {D} mm): tried u_back from {u_base:.2f} to {u_base - offs[-1]:.2f} mm, the mount face at "
        f"u in [{m_lo:.2f}, {m_hi:.2f}] mm (the jaw opening allows no more), finger lengths up to {Lsearch:.0f} mm",
        parts=blocked,
    )


def _guideline_inputs(
    fingertip: Fingertip, jaw: int | str, parts_g: Mapping[str, trimesh.Trimesh], advances: Mapping[str, float]
) -> tuple[int, str, dict[str, float]]:
    """Checked inputs of :func:`choose_guideline`: the jaw sign, its name, the advances (mm) per part."""
    j = jaw_sign(jaw)
    if j != fingertip.jaw:
        raise ConfigError(f"jaw {jaw!r} does not match the fingertip's jaw ({fingertip.jaw})")
    if sorted(parts_g) != sorted(advances):
        raise ConfigError(f"parts {sorted(parts_g)} and advances {sorted(advances)} must have the same names")
    if not parts_g:
        raise ConfigError("choose_guideline needs at least one part")
    jname = jaw_name(j)
    adv = {n: float(advances[n]) for n in parts_g}
    bad = [n for n, a in adv.items() if not math.isfinite(a)]
    if bad:
        raise InfeasibleDesign(
            f"{jname} finger: the fingertip never touches part(s) {bad} (advance is not finite): "
            "the finger cannot grip them", parts=bad,
        )
    return j, jname, adv


def _mount_faces(
    adv: Mapping[str, float], gripper: Gripper, params: BodyParams, u_base: float, jname: str
) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
    """The jaw-opening phase: where the mount face may lie, and the guideline values to search.

    The mount face ``u_mount`` must lie in ``[m_lo, m_hi]`` (mm) for every part's advance to fit
    the gripper's opening range, with a guideline step of at most ``params.max_step_mm``.

    Returns:
        m_lo, m_hi (mm), the back offsets tried (mm), the back faces ``u_back`` and the mount faces
        ``u_mount`` to search (mm, 1-D arrays).

    Raises:
        InfeasibleDesign: the advances spread over more than a jaw's travel, or the mount range
            needs a larger step.
    """
    t, oc, r = params.thickness_mm, params.open_clearance_mm, params.grid_mm
    a_min, a_max = min(adv.values()), max(adv.values())
    m_lo = -(0.5 * gripper.max_opening_mm - oc) - a_min
    m_hi = -0.5 * gripper.min_opening_mm - a_max + 0.0  # + 0.0: no "-0.00" in messages
    if m_lo > m_hi + 1e-9:
        raise _NoBody(
            "spread",
            f"{jname} finger: jaw opening: the advances of the parts spread over {a_max - a_min:.2f} mm "
            f"but one jaw's travel is only (max_opening - min_opening) / 2 - open_clearance = "
            f"{0.5 * gripper.stroke_mm - oc:.2f} mm (stroke {gripper.stroke_mm} mm, open clearance {oc} mm): "
            f"short by {m_lo - m_hi:.2f} mm",
            short_mm=float(m_lo - m_hi),
        )
    offs = np.arange(0.0, params.max_back_offset_mm + 1e-9, params.back_offset_step_mm)
    ub_arr = u_base - offs
    um_grid = np.arange(m_lo, m_hi + 1e-9, r) if m_hi > m_lo else np.array([m_lo])
    straight = ub_arr - t
    um_arr = np.unique(np.concatenate([um_grid, straight[(straight >= m_lo - 1e-9) & (straight <= m_hi + 1e-9)]]))
    steps = (ub_arr[:, None] - t) - um_arr[None, :]
    if np.abs(steps).min() > params.max_step_mm + 1e-9:
        need = float(np.abs(steps).min())
        raise _NoBody(
            "step",
            f"{jname} finger: jaw opening: the mount face must lie at u in [{m_lo:.2f}, {m_hi:.2f}] mm "
            f"(gripper opening {gripper.min_opening_mm}-{gripper.max_opening_mm} mm), which needs a guideline "
            f"step of {need:.2f} mm, more than max_step_mm = {params.max_step_mm} mm by {need - params.max_step_mm:.2f} mm",
        )
    return m_lo, m_hi, offs, ub_arr, um_arr


# ----------------------------------------------------------------------------- solid


def _ubounds(jaw: int, ua: float, ub: float, y: tuple[float, float], z: tuple[float, float]) -> np.ndarray:
    """(2, 3) [lo, hi] corners of a box given in jaw-local u (converted to gripper x), mm."""
    xa, xb = (ua, ub) if jaw < 0 else (-ub, -ua)
    return np.array([[xa, y[0], z[0]], [xb, y[1], z[1]]], dtype=np.float64)


def body_boxes(g: Guideline, tip: Fingertip) -> list[np.ndarray]:
    """The boxes whose union is the finger's body and plate (no holes, no fingertip).

    Each is a (2, 3) array ``[lo, hi]`` of gripper-frame corners, mm. They are the convex pieces
    the body is built from (:func:`body_solid` unites them), so the pick's collision geometry
    can use them directly (:func:`gafd.sim.geometry.construction_pieces`).
    """
    j, t = g.jaw, g.thickness_mm
    yr = (g.y_min_mm, g.y_max_mm)
    z0, z1 = g.z_bottom_mm, g.z_tip_top_mm
    boxes = []
    top_lower = g.z_mount_mm if g.straight else g.z_step_mm + t
    boxes.append(_ubounds(j, g.u_back_mm - t, g.u_back_mm, yr, (z0, max(top_lower, z1))))
    if g.u_back_mm < g.u_base_mm - 1e-9:
        boxes.append(_ubounds(j, g.u_back_mm - 1e-3, g.u_base_mm, (float(tip.y[0]), float(tip.y[-1])), (z0, z1)))
    if not g.straight:
        lo = min(g.u_back_mm - t, g.u_mount_mm)
        hi = max(g.u_back_mm, g.u_mount_mm + t)
        boxes.append(_ubounds(j, lo, hi, yr, (g.z_step_mm, g.z_step_mm + t)))
        boxes.append(_ubounds(j, g.u_mount_mm, g.u_mount_mm + t, yr, (g.z_step_mm, g.z_mount_mm)))
    W, H, p = g.plate_width_mm, g.plate_height_mm, g.plate_thickness_mm
    zm = g.z_mount_mm
    plate_y = yr if g.print_ready else (-0.5 * W, 0.5 * W)
    boxes.append(_ubounds(j, g.u_mount_mm, g.u_mount_mm + p, plate_y, (zm, zm + H)))
    return boxes


def body_solid(g: Guideline, tip: Fingertip, gripper: Gripper, params: BodyParams) -> tuple[manifold3d.Manifold, manifold3d.Manifold]:
    """(body without holes, hole cylinders) as manifolds, gripper frame (the union of :func:`body_boxes`)."""
    j, t = g.jaw, g.thickness_mm
    pieces = [_box(b[0], b[1]) for b in body_boxes(g, tip)]
    W, H, p = g.plate_width_mm, g.plate_height_mm, g.plate_thickness_mm
    zm = g.z_mount_mm
    body = manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add)
    holes = []
    length = max(p, t) + 2.0
    for h in gripper.jaw.holes:
        if g.print_ready:  # a diamond, corners along y and z, the hole's diameter across the flats
            cyl = manifold3d.Manifold.cylinder(length, math.sqrt(0.5) * h.diameter_mm, -1.0, 4, True)
        else:
            cyl = manifold3d.Manifold.cylinder(length, 0.5 * h.diameter_mm, -1.0, int(params.hole_segments), True)
        cyl = cyl.rotate((0.0, 90.0, 0.0))  # axis z -> x
        u_c = g.u_mount_mm + 0.5 * max(p, t)
        holes.append(cyl.translate((-j * u_c, h.y_mm, zm + 0.5 * H + h.z_mm)))
    hole = manifold3d.Manifold.batch_boolean(holes, manifold3d.OpType.Add) if holes else manifold3d.Manifold()
    return body, hole


def contact_nodes(fingertip: Fingertip, parts_g: Mapping[str, trimesh.Trimesh], advances: Mapping[str, float]) -> np.ndarray:
    """(ny, nz) bool: the fingertip nodes any part touches once the jaw has closed on it.

    Args:
        fingertip: the fingertip (gripper frame of the main part's grasp).
        parts_g: part name -> part mesh in the gripper frame at its own grasp's placement.
        advances: part name -> this jaw's advance for the part, mm (where it first touches).
    """
    keep = np.zeros(fingertip.shape, dtype=bool)
    for n, mesh in parts_g.items():
        ps = cast_part(mesh, fingertip.jaw, fingertip.y, fingertip.z, fingertip.internal)
        touch = touch_mask(fingertip.surface, ps.u_hit, fingertip.contact_tol_mm)
        if touch is None:
            continue
        adv = float(advances.get(n, touch[2]))
        # the first touch here and the merge's advance agree (same surface, same grid); the larger
        # of the two bounds the nodes kept, so no node the merge counted is left out
        gap = np.where(np.isfinite(ps.u_hit), ps.u_hit - fingertip.surface, np.inf)
        keep |= gap <= max(touch[2], adv if math.isfinite(adv) else touch[2]) + fingertip.contact_tol_mm
    return keep


def kept_nodes(fingertip: Fingertip, parts_g: Mapping[str, trimesh.Trimesh], advances: Mapping[str, float]) -> np.ndarray:
    """(ny, nz) bool: the nodes the print shaping leaves alone: every node a part touches
    (:func:`contact_nodes`) and its eight neighbours, so every mesh triangle of a contact patch
    stays as it is."""
    from scipy.ndimage import binary_dilation

    return binary_dilation(contact_nodes(fingertip, parts_g, advances), structure=np.ones((3, 3), dtype=bool))


def print_fingertip(
    fingertip: Fingertip, parts_g: Mapping[str, trimesh.Trimesh], advances: Mapping[str, float], material: Material,
) -> tuple[Fingertip, int | None]:
    """The fingertip shaped to print (:func:`gafd.fingertip.printable_surface`) with the material's
    nozzle and overhang rules, every node a part touches, and its neighbours, unchanged (so the
    contact patches, their mesh triangles included, stay as they were).

    Returns:
        (the fingertip, ``down`` of :func:`~gafd.fingertip.printable_surface`, the (ny, nz) nodes
        kept, :func:`kept_nodes`).
    """
    keep = kept_nodes(fingertip, parts_g, advances)
    surface, down = printable_surface(
        fingertip.surface, keep, res_mm=fingertip.res_mm, min_wall_mm=material.min_wall_mm,
        max_overhang_deg=material.max_overhang_deg, floor_u=float(fingertip.surface.min()),
    )
    return fingertip.with_surface(surface), down, keep


def build_finger(
    fingertip: Fingertip,
    jaw: int | str,
    parts_g: Mapping[str, trimesh.Trimesh],
    advances: Mapping[str, float],
    gripper: Gripper,
    finger_material: Material,
    params: BodyParams | None = None,
) -> Finger:
    """Build one finger: choose its guideline, sweep the section, add the fingertip and the plate.

    Args:
        fingertip: the (merged) fingertip of this jaw, gripper frame of the main part's grasp.
        jaw: -1/'left' or +1/'right'.
        parts_g: part name -> part mesh in the gripper frame, each at its own grasp's placement.
        advances: part name -> this jaw's advance for the part, mm.
        gripper: the gripper.
        finger_material: density (mass) and Young's modulus (deflection) of the finger.
        params: :class:`BodyParams`.

    Returns:
        The :class:`Finger` (mesh at the design position, gripper frame).

    Raises:
        InfeasibleDesign: see :func:`choose_guideline`; also when the booleans fail to give a
            closed solid.
    """
    params = params or BodyParams()
    g = choose_guideline(fingertip, jaw, parts_g, advances, gripper, params)
    kept = None
    if finger_material.printable and params.print_shape:
        fingertip, down, kept = print_fingertip(fingertip, parts_g, advances, finger_material)
        g = replace(g, print_ready=True, build_up=None if down is None else ("-y" if down > 0 else "+y"))
    tip_mesh = fingertip.to_mesh()
    n_top = 2 * (len(fingertip.y) - 1) * (len(fingertip.z) - 1)
    tip_m = trimesh_to_manifold(tip_mesh)
    # the id manifold3d gave the fingertip's triangles (as_original() would renumber face_id)
    tip_id = int(np.asarray(tip_m.to_mesh64().run_original_id)[0])
    body, hole = body_solid(g, fingertip, gripper, params)
    body_h = body - hole
    finger = (tip_m + body) - hole
    if finger.status() != manifold3d.Error.NoError or finger.is_empty():
        raise InfeasibleDesign(f"the finger boolean failed ({finger.status()})")
    out = finger.to_mesh64()
    mesh = trimesh.Trimesh(
        np.asarray(out.vert_properties, dtype=np.float64)[:, :3],
        np.asarray(out.tri_verts, dtype=np.int64).reshape(-1, 3),
        process=False,
    )
    run_id = np.repeat(np.asarray(out.run_original_id), np.diff(np.asarray(out.run_index)) // 3)
    face_id = np.asarray(out.face_id)
    tip_mask = (run_id == tip_id) & (face_id < n_top)
    if not mesh.is_volume:
        raise InfeasibleDesign("the finger mesh is not a closed volume after the booleans")
    volume = float(mesh.volume)
    mass_g = volume * finger_material.density_kg_mm3 * 1e3
    b = g.y_max_mm - g.y_min_mm
    I = b * g.thickness_mm**3 / 12.0
    E = finger_material.youngs_modulus_GPa * 1e3  # N/mm^2
    L = max(g.z_mount_mm - float(fingertip.center_yz[1]), 0.0)
    defl = gripper.grip_force.default_N * L**3 / (3.0 * E * I)
    half = {n: float(-(g.u_mount_mm + float(advances[n]))) for n in parts_g}
    return Finger(
        mesh=mesh, jaw=g.jaw, params=g, volume_mm3=volume, mass_g=float(mass_g), tip_deflection_mm=float(defl),
        finger_length_mm=float(g.finger_length_mm), mount_x_mm=g.mount_x_mm, fingertip=fingertip,
        body_mesh=manifold_to_trimesh(body_h), tip_face_mask=tip_mask, half_opening_mm=half,
        body_params=params if g.thickness_mm == params.thickness_mm else replace(params, thickness_mm=g.thickness_mm),
        kept_nodes=kept, _manifold=finger,
    )
