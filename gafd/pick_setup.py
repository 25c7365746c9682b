"""Building the MuJoCo pick test's :class:`gafd.sim.PickSetup` of every part of a design: the one
home of that rule, used by :func:`gafd.pipeline.pick_setup` (a design in memory) and
:func:`gafd.validate.folder_setups` (a design folder read back).

Each finger is decomposed once at its design position (shared by every part), finely only where
a part can reach (the boxes of all the design's parts at their grasps, moved into the finger's
design frame, plus a margin), and shifted by each part's advance to that part's grasp.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from gafd.fingertip import u_sign
from gafd.grasp_set import JAWS

if TYPE_CHECKING:
    from gafd.sim import PickSetup
    from gafd.sim.decomposition import ConvexPieces

__all__ = ["PickPart", "finger_pieces", "pick_setups"]


def finger_pieces(finger) -> ConvexPieces | None:
    """A designed :class:`gafd.body.Finger`'s collision pieces from its construction (design
    position, gripper frame, mm): its body boxes and its fingertip's height-field prisms
    (:func:`gafd.sim.geometry.construction_pieces`; memoised by content); ``None`` for a finger
    without its fingertip or of another kind than :func:`gafd.body.build_finger` makes (its mesh
    is then decomposed)."""
    from gafd.body import Finger, body_boxes
    from gafd.sim.geometry import construction_pieces

    # only a finger built by gafd.body.build_finger is the union of body_boxes and its fingertip;
    # any other kind (a subclass with another body) is decomposed from its mesh
    if type(finger) is not Finger or finger.fingertip is None:
        return None
    return construction_pieces(body_boxes(finger.params, finger.fingertip), finger.fingertip)


@dataclass(frozen=True)
class PickPart:
    """One part of a design, as the pick test needs it.

    Attributes:
        name: the part's name.
        mesh: the part in its stable pose, world frame (resting on z = 0), mm.
        mass_kg: its mass, kg.
        grasp_frame: (4, 4) gripper -> world transform of its grasp.
        mesh_gripper: the part in the gripper frame of its own grasp, mm.
        advance_mm: jaw name -> the jaw's advance from the design position to this grasp along
            ``u = -jaw x``, mm (finite).
        friction: the finger-part friction coefficient.
        internal: the part is held by an internal grasp (the jaws open to grip; its advances are
            along :func:`gafd.fingertip.u_sign`, outward).
    """

    name: str
    mesh: trimesh.Trimesh
    mass_kg: float
    grasp_frame: np.ndarray
    mesh_gripper: trimesh.Trimesh
    advance_mm: Mapping[str, float]
    friction: float
    internal: bool = False


def pick_setups(
    fingers: Mapping[str, trimesh.Trimesh],
    parts: Sequence[PickPart],
    *,
    open_clearance_mm: float,
    grip_force_N: float,
    stroke_mm: float,
    contact_margin_mm: float = 4.0,
    names: Collection[str] | None = None,
    open_force_N: float | None = None,
    pieces: Mapping[str, ConvexPieces | None] | None = None,
) -> dict[str, PickSetup]:
    """The :class:`gafd.sim.PickSetup` of each part (or of ``names`` only).

    Args:
        fingers: jaw name -> the finger at its design position (gripper frame of the design's
            main grasp), mm; both jaws.
        parts: every part of the design (the fine collision region covers them all).
        open_clearance_mm: how far each jaw backs off when open, mm.
        grip_force_N: the gripper's grip force, N.
        stroke_mm: the gripper's stroke, mm.
        contact_margin_mm: how far beyond the parts the fine region reaches, mm.
        names: the parts to build setups for (default all), in ``parts`` order.
        open_force_N: the gripper's opening force, N, the grip force of the parts held by an
            internal grasp (default ``grip_force_N``).
        pieces: jaw name -> the finger's convex pieces from its construction (design position;
            :func:`gafd.sim.geometry.construction_pieces`); given, they are the fingers' collision
            geometry and nothing is decomposed (a design folder read back has only meshes: then
            the meshes are decomposed, see :func:`gafd.sim.geometry.finger_geometry`).

    Returns:
        part name -> PickSetup, in ``parts`` order.
    """
    from gafd.sim import FingerCollision, PickSetup, contact_zone
    from gafd.sim.setup import internal_contact_zone

    # per jaw and grasp type: (recipe jaw, contact_x, top_z); an internal grasp's contact face is
    # the finger's outer face (gafd.sim.setup.internal_contact_zone)
    zones: dict[tuple[str, bool], tuple[int, float, float]] = {}
    for jaw, sgn in JAWS.items():
        bounds = []
        for p in parts:
            if p.internal:
                continue
            b = p.mesh_gripper.bounds.copy()
            b[:, 0] += sgn * float(p.advance_mm[jaw])  # into the finger's design frame
            bounds.append(b)
        if bounds:
            zones[jaw, False] = (sgn, *contact_zone(sgn, bounds, contact_margin_mm))
        inner = [(p.mesh_gripper, float(p.advance_mm[jaw])) for p in parts if p.internal]
        if inner:
            zones[jaw, True] = internal_contact_zone(sgn, fingers[jaw], inner, contact_margin_mm)

    out: dict[str, PickSetup] = {}
    for p in parts:
        if names is not None and p.name not in names:
            continue
        coll, placed = {}, {}
        for jaw, sgn in JAWS.items():
            shift = u_sign(sgn, p.internal) * float(p.advance_mm[jaw])
            f = fingers[jaw].copy()
            f.apply_translation([shift, 0.0, 0.0])
            placed[jaw] = f
            coll[jaw] = FingerCollision(fingers[jaw], zones[jaw, p.internal][0], shift, *zones[jaw, p.internal][1:],
                                        pieces=None if pieces is None else pieces.get(jaw))
        out[p.name] = PickSetup(
            part_mesh=p.mesh, part_mass_kg=p.mass_kg,
            finger_left=placed["left"], finger_right=placed["right"], grasp_frame=p.grasp_frame,
            open_clearance_mm=open_clearance_mm,
            grip_force_N=float(open_force_N if (p.internal and open_force_N is not None) else grip_force_N),
            stroke_mm=float(stroke_mm), friction=p.friction, part_name=p.name,
            collision_left=coll["left"], collision_right=coll["right"], internal=p.internal,
        )
    return out
