"""Inputs of the simulated pick: what is picked (:class:`PickSetup`) and how (:class:`PickProtocol`).

Units: mm, kg, N, s at this boundary (degrees only where a name ends in ``_deg``); the scene
builder converts lengths to metres for MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import trimesh

from gafd.errors import ConfigError, WorkpieceError
from gafd.fingertip import cast_part
from gafd.grasp_set import JAWS
from gafd.sim.decomposition import ConvexPieces, DecompositionSettings

__all__ = ["FingerCollision", "PickProtocol", "PickSetup", "G", "contact_zone"]

G = 9.81
"""Standard gravity used by the simulated pick, m/s^2."""


def _shake_amplitude_for(accel_g: float, freq_hz: float) -> float:
    """Amplitude (mm) of ``A (1 - cos 2 pi f t)`` whose peak acceleration is ``accel_g`` g."""
    return accel_g * G / (2.0 * math.pi * freq_hz) ** 2 * 1000.0


@dataclass
class FingerCollision:
    """Recipe of one finger's collision geometry, shared by every part a design's finger picks.

    The finger is decomposed at its design position (so that every part of a multi-function
    design reuses one cached decomposition) and the pieces are then shifted to the pick's grasp
    configuration. Only the contact region is decomposed finely (see
    :func:`gafd.sim.geometry.split_finger`).

    Attributes:
        mesh: the finger at its design position (gripper frame of the design's main grasp), mm;
            a closed volume.
        jaw: ``JAWS["left"]`` (-1) or ``JAWS["right"]`` (+1): the side whose part-facing face is
            the contact region (the finger's own jaw; for an internal grasp, whose contact face is
            the finger's outer face, the opposite sign: see :func:`internal_contact_zone`).
        shift_mm: translation along gripper x from the design position to this pick's grasp
            configuration, mm (left finger: ``+advance_mm``, right finger: ``-advance_mm``).
        contact_x_mm: the plane ``x = contact_x_mm`` (design frame) behind which no part can
            reach (see :func:`contact_zone`); the finger on the part's side of it is decomposed
            finely.
        top_z_mm: above ``z = top_z_mm`` no part reaches; the finger above it is decomposed
            coarsely (``None``: no such cut).
        pieces: the finger's convex pieces from its construction (design position, gripper
            frame, mm; :func:`gafd.sim.geometry.construction_pieces`); when given they are the
            collision geometry and nothing is decomposed (``None``: decompose ``mesh``).
    """

    mesh: trimesh.Trimesh
    jaw: int
    shift_mm: float
    contact_x_mm: float
    top_z_mm: float | None = None
    pieces: ConvexPieces | None = None


def contact_zone(jaw: int, part_bounds: list[np.ndarray], margin_mm: float = 4.0) -> tuple[float, float]:
    """``(contact_x_mm, top_z_mm)`` of a finger from the boxes of the parts it picks.

    Args:
        jaw: ``JAWS["left"]`` (-1) or ``JAWS["right"]`` (+1).
        part_bounds: per part, its (2, 3) axis-aligned bounds in the finger's design frame (the
            part at its grasp, moved by minus the finger's shift to that grasp), mm.
        margin_mm: how far beyond the parts the fine region reaches (covers the start
            displacement of the robustness trials and the slip that the judging tolerates), mm.

    Returns:
        ``contact_x_mm`` = the deepest part point toward the finger minus (left) / plus (right)
        the margin; ``top_z_mm`` = the highest part point plus the margin.
    """
    b = np.asarray(part_bounds, dtype=float).reshape(-1, 2, 3)
    if jaw == JAWS["left"]:
        cx = float(b[:, 0, 0].min()) - margin_mm
    else:
        cx = float(b[:, 1, 0].max()) + margin_mm
    return cx, float(b[:, 1, 2].max()) + margin_mm


def internal_contact_zone(jaw: int, finger: trimesh.Trimesh, parts: list[tuple[trimesh.Trimesh, float]],
                          margin_mm: float = 4.0) -> tuple[int, float, float]:
    """``(recipe jaw, contact_x_mm, top_z_mm)`` of a finger that holds parts from inside (internal grasps).

    Its contact face is its OUTER face (left finger: toward -x), so the recipe takes the opposite
    jaw sign (the fine "front" is then the outer side) and cuts the finger at the bore walls'
    innermost reach minus the margin: rays from the grasp centre outward over the finger's
    (y, z) footprint find the nearest wall of each part (design frame, mm).

    Args:
        jaw: the finger's jaw, -1 left or +1 right.
        finger: the finger at its design position, gripper frame, mm.
        parts: the internal parts, each ``(mesh in the gripper frame of its own grasp, the jaw's
            advance to it along the outward u)``, mm.
        margin_mm: how far inside the walls' reach the fine region starts, mm.
    """
    lo, hi = finger.bounds
    ys = np.arange(lo[1], hi[1] + 1e-9, 1.0)
    zs = np.arange(lo[2], hi[2] + 1e-9, 1.0)
    u_min = np.inf
    for m, adv in parts:
        u = cast_part(m, jaw, ys, zs, True).u_hit - float(adv)
        if np.isfinite(u).any():
            u_min = min(u_min, float(u[np.isfinite(u)].min()))
    if not np.isfinite(u_min):
        u_min = float(max(-jaw * lo[0], jaw * hi[0]))
    top = max(float(m.bounds[1, 2]) for m, _ in parts) + margin_mm
    return -int(jaw), float(jaw * (u_min - margin_mm)), top


@dataclass
class PickSetup:
    """One part and the pair of fingers that should pick it.

    Attributes:
        part_mesh: the part in the world frame, resting on the table (plane z = 0) in its stable
            pose, mm. Must be a closed volume.
        part_mass_kg: mass of the part, kg (the inertia is the mesh's, scaled to this mass).
        finger_left: the left finger (the jaw on -x) in the GRIPPER frame at the grasp
            configuration (jaws closed on the part as designed), mm.
        finger_right: the right finger, likewise.
        grasp_frame: (4, 4) homogeneous transform gripper frame -> world at the grasp; its x axis
            (closing axis) is horizontal and its z axis is world z.
        open_clearance_mm: how far each jaw backs off from the grasp configuration when open (left
            along -x, right along +x), mm.
        grip_force_N: the gripper's grip force, N: each jaw's actuator is force-limited to this,
            so a part held between the jaws is squeezed with this force (one jaw pushes, the other
            reacts; the two jaw forces are not added).
        stroke_mm: total jaw travel (change of the jaw opening), mm: each jaw may move
            ``stroke_mm / 4`` either way from the grasp configuration (the grasp is taken to sit
            mid-stroke), which sets the jaw joint ranges.
        friction: sliding friction coefficient finger/part (set on both geoms, since MuJoCo takes
            the larger of a pair's coefficients).
        part_name: a name for reports.
        internal: the part is held by an internal grasp (from inside a bore): the jaws start
            ``open_clearance_mm`` further CLOSED than the grasp configuration and OPEN to grip,
            ``grip_force_N`` being then the gripper's opening force.
        collision_left, collision_right: optional :class:`FingerCollision` recipes; when given,
            the fingers' collision geometry is built from them (contact region finely, the rest
            coarsely, shared across the parts of a design) instead of decomposing
            ``finger_left`` / ``finger_right`` whole. ``finger_*`` must then be the recipe's mesh
            shifted by its ``shift_mm`` (they are still used for rendering and the ``sdf`` /
            ``hull`` modes).
    """

    part_mesh: trimesh.Trimesh
    part_mass_kg: float
    finger_left: trimesh.Trimesh
    finger_right: trimesh.Trimesh
    grasp_frame: np.ndarray
    open_clearance_mm: float = 5.0
    grip_force_N: float = 20.0
    stroke_mm: float = 50.0
    friction: float = 0.8
    part_name: str = "part"
    collision_left: FingerCollision | None = None
    collision_right: FingerCollision | None = None
    internal: bool = False

    @property
    def grip_sign(self) -> int:
        """+1 when the jaws close to grip (external), -1 when they open (internal): the sign of the
        jaw joints' motion from the approach to the grip (the joints' positive direction closes)."""
        return -1 if self.internal else 1

    def validate(self) -> None:
        """Check the setup; raise :class:`WorkpieceError` / :class:`ConfigError` naming the field."""
        for name in ("part_mesh", "finger_left", "finger_right"):
            mesh = getattr(self, name)
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise WorkpieceError(f"PickSetup.{name} must be a non-empty trimesh.Trimesh (mm).")
        if not self.part_mesh.is_volume:
            raise WorkpieceError(
                f"PickSetup.part_mesh ({self.part_name!r}) is not a closed volume "
                "(trimesh is_volume is False): repair it (merge vertices, fill holes) first."
            )
        zmin = float(self.part_mesh.bounds[0, 2])
        if zmin < -0.5:
            raise WorkpieceError(
                f"PickSetup.part_mesh ({self.part_name!r}) reaches z = {zmin:.2f} mm, below the "
                "table (z = 0): place it resting on the table in its stable pose."
            )
        if not (self.part_mass_kg > 0.0 and math.isfinite(self.part_mass_kg)):
            raise ConfigError(f"PickSetup.part_mass_kg={self.part_mass_kg!r} must be > 0 kg.")
        T = np.asarray(self.grasp_frame, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError("PickSetup.grasp_frame must be a finite (4, 4) homogeneous transform.")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError("PickSetup.grasp_frame's rotation is not a proper rotation matrix.")
        if abs(R[2, 2] - 1.0) > 1e-6:
            raise ConfigError(
                "PickSetup.grasp_frame: the gripper z axis must be world z (top grasp, closing "
                f"axis horizontal); got z axis {np.round(R[:, 2], 4).tolist()}."
            )
        for name in ("grip_force_N", "stroke_mm"):
            v = getattr(self, name)
            if not (v > 0.0 and math.isfinite(v)):
                raise ConfigError(f"PickSetup.{name}={v!r} must be > 0.")
        if self.friction < 0.0:
            raise ConfigError(f"PickSetup.friction={self.friction!r} must be >= 0.")
        for side, jaw in JAWS.items():
            c = getattr(self, f"collision_{side}")
            if c is None:
                continue
            want = -jaw if self.internal else jaw  # an internal grasp's contact face is the outer one
            if not isinstance(c, FingerCollision) or c.jaw != want:
                raise ConfigError(f"PickSetup.collision_{side} must be a FingerCollision with jaw={want}.")
            f = getattr(self, f"finger_{side}")
            expect = np.asarray(c.mesh.bounds) + np.array([c.shift_mm, 0.0, 0.0])
            if not np.allclose(np.asarray(f.bounds), expect, atol=1e-3):
                raise ConfigError(
                    f"PickSetup.collision_{side}: its mesh shifted by shift_mm={c.shift_mm:g} mm "
                    f"does not match finger_{side} (bounds differ); pass the same finger."
                )
        if self.open_clearance_mm < 0.0 or self.open_clearance_mm > self.stroke_mm / 4.0:
            raise ConfigError(
                f"PickSetup.open_clearance_mm={self.open_clearance_mm!r} must lie in "
                f"[0, stroke_mm/4 = {self.stroke_mm / 4.0:g}] mm (each jaw moves at most a quarter "
                "of the total stroke either way from the grasp)."
            )


@dataclass
class PickProtocol:
    """How the simulated pick runs and is judged. Defaults are tuned for a short trial
    (``bench/bench_sim.py`` times it).

    Phases, in order: ``settle`` (part settles on the table, gripper open above it), ``descend``
    (open gripper moves down ``approach_height_mm`` to the grasp pose), ``close`` (jaw position
    targets ramp closed; the force-limited servos saturate at the grip force once in contact),
    ``grip`` (dwell; the grasp pose relative to the fingers is taken at its end), ``lift``,
    ``hold``, ``shake_x``, ``shake_y``, ``shake_z`` (base displacement ``A (1 - cos 2 pi f t)``
    along the gripper axis, ``shake_cycles`` periods), ``pull`` (a downward world force on the
    part, ramping at ``pull_rate_N_per_s``, until it slips ``pull_slip_mm`` / ``success_rot_deg``).

    Known artefact: MuJoCo's soft contacts let a held part lead/lag the fingers by about
    ``v * tau`` while they move at speed ``v`` (tau ~ 2.3 ms with the default solref and timestep:
    ~1.4 mm at the lift's 0.63 m/s peak, ~0.9 mm in the shakes); it vanishes at rest and is part of
    the measured ``slip_mm`` (well inside the 5 mm tolerance). The noslip solver does not remove it.

    Attributes:
        approach_height_mm: start height of the TCP above the grasp pose, mm.
        lift_mm: lift height, mm.
        settle_s: settle time, s.
        descend_s: descent time (cosine profile), s.
        close_s: time over which the jaw targets ramp from open to fully closed, s.
        grip_s: dwell after closing, s.
        lift_s: lift time (cosine profile: peak acceleration ``pi^2 lift / (2 lift_s^2)``), s.
        hold_s: hold time, s.
        shake_freq_hz: shake frequency along gripper (x, y, z), Hz.
        shake_amplitude_mm: shake amplitude along (x, y, z), mm; peak acceleration
            ``A (2 pi f)^2``. Default: 2 g peak at 8 Hz (7.76 mm). 0 skips that axis.
        shake_cycles: periods per shake axis.
        pull: whether to run the pull test (holding force); otherwise ``holding_force_N`` is nan.
        pull_rate_N_per_s: ramp rate of the pull, N/s.
        pull_max_N: largest pull; a part still held then reports this (``phases['pull']['capped']``).
        pull_slip_mm: slip (relative to the fingers, from the pull's start) that ends the pull, mm.
        success_slip_mm: largest allowed displacement of the part's centre of mass relative to the
            fingers (from the pose at the end of ``grip``) through lift, hold and shake, mm.
        success_rot_deg: largest allowed rotation relative to the fingers, deg.
        judge_grasp_offset: also require the part, once gripped (end of ``grip``), to lie within
            ``success_slip_mm`` / ``success_rot_deg`` of its designed pose relative to the
            fingers (a part gripped 10 mm off the designed grasp is not a success of the designed
            fingers, however firmly it is held).
        stop_on_failure: end a judged phase at the first slip check (every 25 steps) past the
            tolerances and skip the remaining phases once the pick has failed (faster; the
            verdict, the failing phase and the holding force are unchanged; a phase ended early is
            marked ``stopped_early`` and its slip maxima stop there, skipped phases are marked
            ``skipped``).
        timestep_s: MuJoCo timestep, s.
        solref: MuJoCo contact solref (time constant s, damping ratio); the default (0.005, 1) lets
            fingers sink ~0.5 mm where MuJoCo's default (0.02, 1) lets them sink ~5 mm.
        solimp: MuJoCo contact solimp.
        condim: contact dimensionality finger/part/table (4 adds torsional friction, 6 rolling).
        torsional_friction_mm: torsional friction length (MuJoCo's second friction value), mm.
        rolling_friction_mm: rolling friction length, mm.
        table_friction: table's sliding friction.
        cone: MuJoCo friction cone, ``"elliptic"`` or ``"pyramidal"``.
        impratio: MuJoCo impratio (friction/normal impedance ratio; > 1 reduces creep slip).
        noslip_iterations: MuJoCo noslip solver iterations (0: off; no measurable effect on the
            ball pick, so off for speed).
        jaw_mass_kg: mass of each jaw with its finger, kg.
        base_mass_kg: mass of the moving gripper base (gravity-compensated), kg.
        jaw_servo_band_mm: position error at which a jaw servo reaches the grip force, mm
            (kp = grip_force / band).
        base_servo_hz: natural frequency of the base's PD servo, Hz (critically damped, with
            velocity and acceleration feed-forward).
        collision: collision geometry of the fingers: ``"coacd"`` (convex pieces, default: see
            :mod:`gafd.sim.geometry`; CoACD, height fields and exact prisms),
            ``"sdf"`` (MuJoCo 4 mesh SDF of the exact finger meshes; experimental: slower to compile
            and to step, ``bench/bench_sim.py --sdf``, and the cavity-finger ball pick fails by
            rotation, 14 deg) or
            ``"hull"`` (one convex hull per finger: cavities vanish; only to show why it is wrong).
        decomposition: settings of the convex decomposition of the fingers' contact regions
            (and of whole fingers when a setup has no :class:`FingerCollision`).
        body_decomposition: settings for the rest of a finger (body, plate; coarse).
        part_decomposition: settings for the parts of a non-convex part that the fingers can
            reach (tolerance 1 % of the region's largest extent, at least 0.4 mm; at most 24
            pieces per side). Convex parts are their hull; extrusions (gears, racks, brackets)
            are decomposed exactly.
        part_body_decomposition: settings for the rest of such a part (between the fingers;
            5 %, at most 8 pieces).
        part_contact_margin_mm: how far beyond the fingers' innermost points (along the closing
            axis) the part is decomposed finely, mm.
        max_hull_vertices: cap on the vertices of each collision hull MuJoCo builds (``None``: none).
        multiccd: MuJoCo's multi-point convex collision (several contacts per pair of touching
            pieces; on by default in MuJoCo 4). Off is ~1.5-2x faster on flat contacts but a flat
            face then touches a piece at one point (the case-study-1 rack's holding force halves).
        arena_mb: MuJoCo's arena (``<size memory>``) for contacts and constraints, MiB. 64 MiB
            holds ~25k constraint rows; MuJoCo allocates it lazily.
        render_size: (width, height) of rendered frames, px.
    """

    approach_height_mm: float = 60.0
    lift_mm: float = 100.0
    settle_s: float = 0.05
    descend_s: float = 0.2
    close_s: float = 0.1
    grip_s: float = 0.05
    lift_s: float = 0.25
    hold_s: float = 0.1
    shake_freq_hz: tuple[float, float, float] = (8.0, 8.0, 8.0)
    shake_amplitude_mm: tuple[float, float, float] = field(
        default_factory=lambda: (_shake_amplitude_for(2.0, 8.0),) * 3
    )
    shake_cycles: int = 2
    pull: bool = True
    pull_rate_N_per_s: float = 400.0
    pull_max_N: float = 200.0
    pull_slip_mm: float = 2.0
    success_slip_mm: float = 5.0
    success_rot_deg: float = 10.0
    judge_grasp_offset: bool = True
    stop_on_failure: bool = True
    timestep_s: float = 0.002
    solref: tuple[float, float] = (0.005, 1.0)
    solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    condim: int = 4
    torsional_friction_mm: float = 1.0
    rolling_friction_mm: float = 0.0
    table_friction: float = 0.5
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 0
    jaw_mass_kg: float = 0.1
    base_mass_kg: float = 10.0
    jaw_servo_band_mm: float = 0.5
    base_servo_hz: float = 40.0
    collision: Literal["coacd", "sdf", "hull"] = "coacd"
    decomposition: DecompositionSettings = field(default_factory=DecompositionSettings)
    body_decomposition: DecompositionSettings = field(
        default_factory=lambda: DecompositionSettings(tolerance_mm=1.5, max_pieces=8)
    )
    part_decomposition: DecompositionSettings = field(
        default_factory=lambda: DecompositionSettings(rel_tolerance=0.01, max_pieces=24)
    )
    part_body_decomposition: DecompositionSettings = field(
        default_factory=lambda: DecompositionSettings(rel_tolerance=0.05, max_pieces=8)
    )
    part_contact_margin_mm: float = 4.0
    max_hull_vertices: int | None = None
    multiccd: bool = True
    arena_mb: int = 64
    render_size: tuple[int, int] = (480, 360)

    @staticmethod
    def amplitude_for(accel_g: float, freq_hz: float) -> float:
        """Shake amplitude (mm) giving a peak acceleration of ``accel_g`` g at ``freq_hz`` Hz."""
        return _shake_amplitude_for(accel_g, freq_hz)

    @property
    def shake_peak_accel_g(self) -> np.ndarray:
        """(3,) commanded peak shake acceleration along gripper x, y, z, in g."""
        f = np.asarray(self.shake_freq_hz, dtype=float)
        a = np.asarray(self.shake_amplitude_mm, dtype=float) / 1000.0
        return a * (2.0 * np.pi * f) ** 2 / G

    def validate(self) -> None:
        """Check the protocol; raise :class:`ConfigError` naming the field."""
        positive = ("settle_s", "descend_s", "close_s", "lift_s", "timestep_s", "jaw_mass_kg",
                    "base_mass_kg", "jaw_servo_band_mm", "base_servo_hz", "pull_rate_N_per_s",
                    "pull_max_N", "pull_slip_mm", "success_slip_mm", "success_rot_deg")
        for name in positive:
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"PickProtocol.{name}={v!r} must be > 0.")
        for name in ("grip_s", "hold_s", "approach_height_mm", "lift_mm"):
            if getattr(self, name) < 0:
                raise ConfigError(f"PickProtocol.{name}={getattr(self, name)!r} must be >= 0.")
        if len(self.shake_freq_hz) != 3 or len(self.shake_amplitude_mm) != 3:
            raise ConfigError("PickProtocol.shake_freq_hz and shake_amplitude_mm take 3 values (x, y, z).")
        if any(f <= 0 for f in self.shake_freq_hz) or any(a < 0 for a in self.shake_amplitude_mm):
            raise ConfigError("PickProtocol.shake_freq_hz must be > 0 and shake_amplitude_mm >= 0.")
        if self.shake_cycles < 0:
            raise ConfigError("PickProtocol.shake_cycles must be >= 0.")
        if self.solref[0] < 2.0 * self.timestep_s:
            raise ConfigError(
                f"PickProtocol.solref[0]={self.solref[0]} s is below 2 x timestep_s "
                f"({2 * self.timestep_s} s); MuJoCo would clamp it. Lower timestep_s or raise solref."
            )
        if self.condim not in (1, 3, 4, 6):
            raise ConfigError(f"PickProtocol.condim={self.condim!r}: use 1, 3, 4 or 6.")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ConfigError(f"PickProtocol.cone={self.cone!r}: use 'elliptic' or 'pyramidal'.")
        if not (isinstance(self.arena_mb, int) and self.arena_mb >= 1):
            raise ConfigError(f"PickProtocol.arena_mb={self.arena_mb!r} must be an integer >= 1 (MiB).")
        if self.collision not in ("coacd", "sdf", "hull"):
            raise ConfigError(f"PickProtocol.collision={self.collision!r}: use 'coacd', 'sdf' or 'hull'.")
