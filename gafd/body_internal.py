"""Finger bodies for internal grasps: a finger that enters a bore and grips by opening (DESIGN.md,
"Internal grasps").

An internal grasp's fingertip is on the finger's OUTER face (:func:`gafd.fingertip.u_sign`); the
finger comes down from above into the bore, with the jaws closed by ``open_clearance_mm``, and
opens onto the inner surface. Its body is one straight column from the fingertips up to the jaw
mount above every part, so it clears the part's rim by construction; a finger that also serves
external parts (a multi-function finger that mixes both, :mod:`gafd.multifunction`) carries
their fingertip on its inner face, joined to the column by a bridge. Built in the gripper frame
of the main part's grasp at the design position, like :func:`gafd.body.build_finger` (which
builds the fingers of external-only designs; this module calls into :mod:`gafd.body` only for
its solids and dataclasses):

::

    z ^      JJ|P|         z_mount + plate height      P = plate, bolted on its outer face (the
      |      JJ|P|         z_mount                         mount face) to the jaw JJ
      |        |C|         column: u in [u_base, u_base + t] of the internal fingertip, from
      |     II |C|EE           just below its top up to z_mount (t = thickness_mm, thinner where
      |     II |C|EE           a part's bore wall comes closer than clearance_mm)
      |  rim   II  EE      II = internal fingertip (outer face, on the bore wall),
      +----------------> x     EE = external fingertip (inner face), both on the column

Constraints (every part at its own placement, the finger at that part's advance): the column
keeps ``clearance_mm`` from the internal parts' inner walls above the fingertip, the plate and the
jaw block sit ``clearance_mm`` above every part, the finger length (``z_mount`` minus the lowest
fingertip bottom) is at most the gripper's, and the mount face's distance ``h`` from the TCP plane
fits the opening range at the grip and at the approach (an internal part is approached with the
jaw ``open_clearance_mm`` further closed, an external one further open). The clash check
(:mod:`gafd.clash`) then verifies every part against the whole finger (both faces).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh
from scipy.ndimage import minimum_filter

from gafd.body import BodyParams, Finger, Guideline, manifold_to_trimesh, trimesh_to_manifold
from gafd.config import Gripper, Material
from gafd.errors import ConfigError, InfeasibleDesign
from gafd.fingertip import Fingertip, cast_part, jaw_name, jaw_sign, u_sign

__all__ = ["InternalFinger", "build_internal_finger", "fingertip_for"]

#: ray grid spacing of the column's wall clearance, mm
_COLUMN_GRID_MM = 0.5
#: the column reaches this far down into the fingertip's top rows, mm
_TIP_OVERLAP_MM = 1.0
#: thinnest column accepted, mm
MIN_COLUMN_MM = 2.0


@dataclass
class InternalFinger(Finger):
    """A :class:`gafd.body.Finger` with one or two contact faces.

    Attributes:
        tips: every fingertip of the finger (the internal one; in a mixed design also the external
            one); :attr:`fingertip` is the first.
    """

    tips: tuple[Fingertip, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready summary (:meth:`gafd.body.Finger.to_dict` plus the grasp type of each contact face)."""
        return super().to_dict() | {"contact_faces": ["internal" if t.internal else "external" for t in self.tips]}

    def tip_for(self, internal: bool) -> Fingertip | None:
        """The fingertip that holds the parts of a grasp type (None if the finger has none)."""
        return next((t for t in self.tips if t.internal == bool(internal)), None)


def fingertip_for(finger: Finger, internal: bool) -> Fingertip | None:
    """The fingertip of ``finger`` that holds parts of the given grasp type (the external one of a
    :class:`gafd.body.Finger`, either of an :class:`InternalFinger`)."""
    if isinstance(finger, InternalFinger):
        return finger.tip_for(internal)
    tip = finger.fingertip
    return tip if tip is not None and tip.internal == bool(internal) else None


def _box(lo, hi) -> manifold3d.Manifold:
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    return manifold3d.Manifold.cube(tuple(np.maximum(hi - lo, 1e-6))).translate(tuple(lo))


def _x_range(tip: Fingertip, ua: float, ub: float) -> tuple[float, float]:
    xa, xb = float(tip.x_of(ua)), float(tip.x_of(ub))
    return min(xa, xb), max(xa, xb)


def _shift_x(tip: Fingertip, advance: float) -> float:
    """Gripper-frame x displacement of the finger when its jaw advances ``advance`` mm toward a part held by ``tip``."""
    return float(u_sign(tip.jaw, tip.internal) * advance)


def _column(
    tip: Fingertip, parts_g: Mapping[str, trimesh.Trimesh], advances: Mapping[str, float], internal_parts: Sequence[str],
    z0: float, z1: float, t: float, c: float, jname: str,
) -> tuple[Fingertip, float]:
    """The column from the internal fingertip's top rows (``z0``) up to ``z1``, as a height field
    on the fingertip's outer face: ``u in [u_base, min(u_base + t, wall - c)]`` where ``wall`` is
    the nearest bore wall of any internal part at its grip placement (and, in the rows it shares
    with the fingertip, no deeper than the fingertip's surface). Only the run of y columns around
    the fingertip's centre that stays at least :data:`MIN_COLUMN_MM` deep is kept.

    Returns the column (a :class:`gafd.fingertip.Fingertip` used as a solid) and its smallest
    depth, mm. Raises InfeasibleDesign when the centre column is too thin.
    """
    ub = float(tip.u_base)
    step = max(1, int(round(_COLUMN_GRID_MM / tip.res_mm)))
    ys = tip.y[::step] if (len(tip.y) - 1) % step == 0 else np.append(tip.y[::step], tip.y[-1])
    nz = max(2, int(math.ceil((z1 - z0) / _COLUMN_GRID_MM)) + 1)
    zs = np.linspace(z0, z1, nz)
    front = np.full((len(ys), nz), ub + t)
    dy = float(np.max(np.diff(ys))) if len(ys) > 1 else _COLUMN_GRID_MM
    size = (2 * int(math.ceil(c / dy - 1e-9)) + 1, 2 * int(math.ceil(c / float(zs[1] - zs[0]) - 1e-9)) + 1)
    for n in internal_parts:
        u = cast_part(parts_g[n], tip.jaw, ys, zs, True).u_hit - float(advances[n])
        # the clearance along y and z too: the nearest wall within c of each node (conservative)
        u = minimum_filter(u, size=size, mode="nearest") if c > 0 else u
        front = np.minimum(front, u - c)
    top_rows = tip.z >= z0 - 1e-9
    in_tip = np.interp(ys, tip.y, tip.surface[:, top_rows].min(axis=1))  # the fingertip rows it overlaps
    front[:, zs <= float(tip.z[-1]) + 1e-9] = np.minimum(front[:, zs <= float(tip.z[-1]) + 1e-9], in_tip[:, None])
    depth = (front - ub).min(axis=1)
    ic = int(np.argmin(np.abs(ys - tip.center_yz[0])))
    if depth[ic] < MIN_COLUMN_MM:
        raise InfeasibleDesign(
            f"{jname} finger: body clearance: the column from the internal fingertip up to the jaw mount is only "
            f"{max(float(depth[ic]), 0.0):.2f} mm thick (< {MIN_COLUMN_MM} mm) keeping clearance_mm = {c} mm from the bore "
            "wall above the fingertip: grip higher in the bore, or use a thinner fingertip or a smaller clearance"
        )
    ok = depth >= MIN_COLUMN_MM
    lo = ic - int(np.argmin(ok[ic::-1])) + 1 if not ok[: ic + 1].all() else 0
    hi = ic + int(np.argmin(ok[ic:])) if not ok[ic:].all() else len(ys)
    col = Fingertip(
        jaw=tip.jaw, y=ys[lo:hi], z=zs, surface=front[lo:hi], u_front=ub + t, u_base=ub, res_mm=_COLUMN_GRID_MM,
        center_index=(ic - lo, 0), u_contact=tip.u_contact, frame=tip.frame, internal=True, name="column",
    )
    return col, float(depth[lo:hi].min())


def _tip_solid(tip: Fingertip) -> tuple[manifold3d.Manifold, int, int]:
    """The fingertip as a manifold, its manifold3d original id and its number of contact-surface faces."""
    m = trimesh_to_manifold(tip.to_mesh())
    return m, int(np.asarray(m.to_mesh64().run_original_id)[0]), 2 * (len(tip.y) - 1) * (len(tip.z) - 1)


def build_internal_finger(
    tips: Sequence[Fingertip],
    jaw: int | str,
    parts_g: Mapping[str, trimesh.Trimesh],
    advances: Mapping[str, float],
    internal_parts: Sequence[str],
    gripper: Gripper,
    finger_material: Material,
    params: BodyParams | None = None,
) -> InternalFinger:
    """One finger of a design with internal grasps (see the module docstring).

    Args:
        tips: the jaw's merged fingertips: one internal fingertip, optionally one external one
            (:meth:`gafd.multifunction.MergeResult.fingertips`), gripper frame of the main part's
            grasp at the design position.
        jaw: -1/'left' or +1/'right'.
        parts_g: part name -> part mesh in the gripper frame, each at its own grasp's placement.
        advances: part name -> this jaw's advance for the part (along the part's own u), mm.
        internal_parts: the names of the parts held by an internal grasp.
        gripper: the gripper (opening range, maximum finger length, jaw interface, forces).
        finger_material: density and Young's modulus.
        params: :class:`gafd.body.BodyParams` (thickness, clearances, jaw depth, holes).

    Returns:
        The :class:`InternalFinger`.

    Raises:
        ConfigError: no internal fingertip, a fingertip of another jaw, names that disagree.
        InfeasibleDesign: the column cannot clear a bore wall, the finger is too long, the jaw
            opening range cannot hold every part, or the booleans fail; the message says which
            and by how much.
    """
    params = params or BodyParams()
    j = jaw_sign(jaw)
    jname = jaw_name(j)
    tips = list(tips)
    inner = [t for t in tips if t.internal]
    if len(inner) != 1 or len(tips) > 2 or any(t.jaw != j for t in tips):
        raise ConfigError(f"{jname} finger: build_internal_finger needs one internal fingertip of this jaw (and at most one external one)")
    if sorted(parts_g) != sorted(advances):
        raise ConfigError(f"parts {sorted(parts_g)} and advances {sorted(advances)} must have the same names")
    adv = {n: float(advances[n]) for n in parts_g}
    bad = [n for n, a in adv.items() if not math.isfinite(a)]
    if bad:
        raise InfeasibleDesign(f"{jname} finger: the fingertip never touches part(s) {bad} (advance is not finite): the finger cannot grip them",
                               parts=bad)
    ti = inner[0]
    ext = next((t for t in tips if not t.internal), None)
    t, c, oc = params.thickness_mm, params.clearance_mm, params.open_clearance_mm
    jawi = gripper.jaw
    p, H, W = jawi.plate_thickness_mm, jawi.face_height_mm, jawi.face_width_mm
    y0 = min(float(tp.y[0]) for tp in tips)
    y1 = max(float(tp.y[-1]) for tp in tips)
    z_bottom = min(float(tp.z[0]) for tp in tips)
    z_tip_top = float(ti.z[-1])
    tops = {n: float(m.bounds[1, 2]) for n, m in parts_g.items()}
    z_tips = max(float(tp.z[-1]) for tp in tips)
    z_mount = max(max(tops.values()) + c, z_tips)
    L = z_mount - z_bottom
    Lmax = gripper.max_finger_length_mm
    if L > Lmax + 1e-9:
        # the parts whose own top puts the plate too high (each alone, over these fingertips)
        tall = [n for n, top in tops.items() if top + c - z_bottom > Lmax + 1e-9]
        who = f"part(s) {tall} set the length" if tall else "the fingertips alone are longer"
        raise InfeasibleDesign(
            f"{jname} finger: finger length: the plate must sit {c} mm above the parts' top (z_mount = {z_mount:.2f} mm), "
            f"a finger length of {L:.2f} mm > max_finger_length_mm = {Lmax} mm (by {L - Lmax:.2f} mm); {who}",
            parts=tall,
        )

    # --- the column: in front of the internal fingertip's base (toward the bore wall), u in
    # [u_base, u_base + tc], from the tip's top rows upward
    zc0 = z_tip_top - _TIP_OVERLAP_MM
    col, tc = _column(ti, parts_g, adv, internal_parts, zc0, z_mount + _TIP_OVERLAP_MM, t, c, jname)
    cx0, cx1 = _x_range(ti, ti.u_base, ti.u_base + t)  # the plate's (and the column's widest) extent
    x_out = cx0 if j < 0 else cx1  # the outer face: the mount face
    pieces = [trimesh_to_manifold(col.to_mesh())]
    # the plate, the full thickness t above the parts, plate width x plate height above z_mount
    pieces.append(_box([cx0, min(-0.5 * W, float(col.y[0])), z_mount], [cx1, max(0.5 * W, float(col.y[-1])), z_mount + H]))
    if ext is not None:  # join the external fingertip (inner face) to the column
        xb = float(ext.x_of(ext.u_base))  # its back, toward the jaw
        inner_face = cx1 if j < 0 else cx0
        ey, ez = (float(ext.y[0]), float(ext.y[-1])), (float(ext.z[0]), float(ext.z[-1]))
        if -j * (xb - inner_face) > 1e-6:  # a gap between the column and the tip's back: a bridge
            pieces.append(_box([min(xb, inner_face) - 1e-3, ey[0], ez[0]], [max(xb, inner_face) + 1e-3, ey[1], ez[1]]))
        if ez[1] < zc0 + _TIP_OVERLAP_MM:  # the tip ends below the column: a riser above it
            xa, xz = min(xb, cx0), max(xb, cx1)
            pieces.append(_box([xa, ey[0], ez[1] - _TIP_OVERLAP_MM], [xz, ey[1], zc0 + _TIP_OVERLAP_MM]))

    # --- the jaw opening at every part's grip and approach
    half: dict[str, float] = {}
    lo_h, hi_h = 0.5 * gripper.min_opening_mm, 0.5 * gripper.max_opening_mm
    for n, a in adv.items():
        tip_n = ti if n in internal_parts else ext
        if tip_n is None:
            raise ConfigError(f"{jname} finger: part {n!r} is held by an external grasp but the finger has no external fingertip")
        h = j * (x_out + _shift_x(tip_n, a))
        half[n] = h
        h_app = h - oc if n in internal_parts else h + oc
        for what, v in (("at the grip", h), ("at the approach", h_app)):
            if v < lo_h - 1e-9 or v > hi_h + 1e-9:
                need = (v - hi_h) if v > hi_h else (lo_h - v)
                more = "more stroke (a wider opening)" if v > hi_h else "a smaller closed opening"
                raise InfeasibleDesign(
                    f"{jname} finger: jaw opening: for part {n!r} the mount face lies {v:.2f} mm from the TCP plane {what}, "
                    f"outside the gripper's half opening [{lo_h:.2f}, {hi_h:.2f}] mm: needs {2 * need:.2f} mm {more}",
                    parts=(n,),
                )

    solids = [_tip_solid(tp) for tp in tips]
    body = manifold3d.Manifold.batch_boolean(pieces, manifold3d.OpType.Add)
    holes = []
    for hole in jawi.holes:
        cyl = manifold3d.Manifold.cylinder(t + 2.0, 0.5 * hole.diameter_mm, -1.0, int(params.hole_segments), True)
        cyl = cyl.rotate((0.0, 90.0, 0.0))
        xc = x_out - j * 0.5 * t
        holes.append(cyl.translate((xc, hole.y_mm, z_mount + 0.5 * H + hole.z_mm)))
    hole_m = manifold3d.Manifold.batch_boolean(holes, manifold3d.OpType.Add) if holes else manifold3d.Manifold()
    finger = manifold3d.Manifold.batch_boolean([m for m, _, _ in solids] + [body], manifold3d.OpType.Add) - hole_m
    if finger.status() != manifold3d.Error.NoError or finger.is_empty():
        raise InfeasibleDesign(f"{jname} finger: the finger boolean failed ({finger.status()})")
    out = finger.to_mesh64()
    mesh = trimesh.Trimesh(
        np.asarray(out.vert_properties, dtype=np.float64)[:, :3], np.asarray(out.tri_verts, dtype=np.int64).reshape(-1, 3), process=False,
    )
    if not mesh.is_volume:
        raise InfeasibleDesign(f"{jname} finger: the finger mesh is not a closed volume after the booleans")
    if len(mesh.split(only_watertight=False)) != 1:
        raise InfeasibleDesign(f"{jname} finger: the fingertips and the column do not make one piece")
    run_id = np.repeat(np.asarray(out.run_original_id), np.diff(np.asarray(out.run_index)) // 3)
    face_id = np.asarray(out.face_id)
    tip_mask = np.zeros(len(face_id), dtype=bool)
    for _, tid, n_top in solids:
        tip_mask |= (run_id == tid) & (face_id < n_top)
    u_ext = float(-j * x_out)  # gafd.body's convention u = -jaw x, for the Guideline record
    g = Guideline(
        jaw=j, u_back_mm=u_ext + tc, u_base_mm=u_ext + tc, u_mount_mm=u_ext, step_mm=0.0, z_bottom_mm=z_bottom,
        z_tip_top_mm=max(float(tp.z[-1]) for tp in tips), z_step_mm=None, z_mount_mm=z_mount, thickness_mm=tc,
        y_min_mm=min(y0, -0.5 * W), y_max_mm=max(y1, 0.5 * W), plate_thickness_mm=p, plate_width_mm=W, plate_height_mm=H,
    )
    volume = float(mesh.volume)
    b = float(col.y[-1] - col.y[0])
    E = finger_material.youngs_modulus_GPa * 1e3
    Lb = max(z_mount - float(ti.center_yz[1]), 0.0)
    F = max(gripper.open_force.default_N, gripper.grip_force.default_N if ext is not None else 0.0)
    defl = F * Lb**3 / (3.0 * E * b * tc**3 / 12.0)
    body_h = body - hole_m
    return InternalFinger(
        mesh=mesh, jaw=j, params=g, volume_mm3=volume, mass_g=float(volume * finger_material.density_kg_mm3 * 1e3),
        tip_deflection_mm=float(defl), finger_length_mm=float(L), mount_x_mm=float(x_out), fingertip=tips[0],
        body_mesh=manifold_to_trimesh(body_h), tip_face_mask=tip_mask, half_opening_mm=half, body_params=params,
        _manifold=finger, tips=tuple(tips),
    )
