"""The grasp set: the grasp stage's output and the finger design stage's input."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from gafd.errors import GafdError

#: The two jaws of a parallel gripper, name -> sign: -1 the left jaw (on -x, closing along +x),
#: +1 the right jaw. The one home of this constant (iterate it for "both jaws, left first").
JAWS: Mapping[str, int] = MappingProxyType({"left": -1, "right": 1})


def gripper_frame(axis, center) -> np.ndarray:
    """4x4 homogeneous transform from the gripper frame of a grasp to the world frame.

    Gripper x = the closing ``axis`` (3,) made horizontal, z = world up, y = z cross x; origin at
    ``center`` (3,), mm. The one home of this frame (:meth:`GraspSet.gripper_frame`, and
    ``gafd validate`` for the grasps of a report).

    Raises:
        GafdError: ``axis`` is vertical (a top grasp needs a horizontal closing axis).
    """
    x = np.array(axis, dtype=float)
    x[2] = 0.0
    n = float(np.linalg.norm(x))
    if n < 1e-9:
        raise GafdError(f"a grasp's closing axis {list(map(float, axis))} is vertical; a top grasp needs a horizontal closing axis")
    x /= n
    z = np.array([0.0, 0.0, 1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, np.asarray(center, dtype=float)
    return T


@dataclass(frozen=True)
class GraspSet:
    """k contacts of a parallel-jaw grasp on a part, in the world frame (part in its stable pose).

    Attributes:
        contacts: (k, 3) contact points on the part surface, mm, world frame.
        normals: (k, 3) outward unit surface normals of the part at the contacts.
        jaw: (k,) int, -1 for a contact made by the left jaw, +1 for the right jaw.
        axis: (3,) unit closing axis, horizontal; the left jaw moves along +axis to close.
        center: (3,) grasp centre (the gripper frame's origin, TCP), mm, world frame: the midpoint
            of the left and right contact centroids.
        opening_mm: jaw opening needed to pass the part, mm (part width along the axis plus the
            clearance on both sides).
        epsilon: Ferrari-Canny epsilon of the grasp (L1 wrench space, L2 ball), dimensionless
            (torques scaled by ``torque_scale``).
        indices: (k,) indices of the contacts in the part's point cloud (-1 where not from it).
        internal: an internal grasp (DESIGN.md "Internal grasps"): the contacts lie on inner
            surfaces (a bore), the jaws OPEN to grip (the left jaw pushes along -axis, the right
            along +axis), so the outward normals face the grasp centre and the forces on the part
            point away from it; ``opening_mm`` is then the jaw opening at the grip (the bore
            width along the axis minus the fingers) and the grip force the gripper's opening force.
    """

    contacts: np.ndarray
    normals: np.ndarray
    jaw: np.ndarray
    axis: np.ndarray
    center: np.ndarray
    opening_mm: float
    epsilon: float
    indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    internal: bool = False

    @classmethod
    def antipodal(
        cls, center, half_width_mm: float, axis=(1.0, 0.0, 0.0), *, clearance_mm: float = 5.0, epsilon: float = float("nan")
    ) -> "GraspSet":
        """Two contacts at ``center -+ half_width_mm * axis`` (left, right) with normals along the
        axis: a hand-made grasp (tests, or a user who knows where to grip).

        Args:
            center: (3,) grasp centre, mm, world frame.
            half_width_mm: distance of each contact from the centre, mm.
            axis: closing axis (normalised and made horizontal).
            clearance_mm: open clearance per side counted in ``opening_mm``.
            epsilon: the grasp's epsilon if known.
        """
        c = np.asarray(center, dtype=float)
        a = np.asarray(axis, dtype=float).copy()
        a[2] = 0.0
        a /= np.linalg.norm(a)
        return cls(
            contacts=np.array([c - half_width_mm * a, c + half_width_mm * a]), normals=np.array([-a, a]),
            jaw=np.array([-1, 1]), axis=a, center=c, opening_mm=2 * half_width_mm + 2 * clearance_mm, epsilon=float(epsilon),
        )

    @property
    def closing_sign(self) -> int:
        """+1 when the jaws close to grip (external), -1 when they open (internal)."""
        return -1 if self.internal else 1

    @property
    def k(self) -> int:
        """Number of contacts."""
        return int(len(self.contacts))

    def gripper_frame(self) -> np.ndarray:
        """4x4 homogeneous transform from the gripper frame to the world frame.

        Gripper x = closing axis, z = world up, y = z cross x; origin at ``center``.
        """
        return gripper_frame(self.axis, self.center)

    def to_dict(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        return {
            "epsilon": float(self.epsilon),
            "internal": bool(self.internal),
            "opening_mm": float(self.opening_mm),
            "axis": [float(v) for v in self.axis],
            "center": [float(v) for v in self.center],
            "contacts": np.asarray(self.contacts, float).round(4).tolist(),
            "normals": np.asarray(self.normals, float).round(6).tolist(),
            "jaw": ["left" if j < 0 else "right" for j in self.jaw],
        }
