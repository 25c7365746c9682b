"""The simulated pick's MuJoCo scene: table, free part, gripper base and two force-limited jaws.

Built as a ``mujoco.MjSpec`` (bodies, geoms, meshes from vertex arrays, actuators, equality) and
compiled; the MJCF text is ``spec.to_xml()`` (:attr:`PickScene.xml`). The library's lengths are
mm; MuJoCo's are metres: everything is converted here (``MM = 1e-3``).

Scene (all bodies named):

* ``table``: plane z = 0.
* ``part``: free joint ``part_free``; body frame at the part's centre of mass, axes = world axes in
  the designed pose; explicit inertial (mesh inertia scaled to ``part_mass_kg``); collision geoms
  ``part_0..`` = convex pieces (one hull for a convex part, CoACD pieces otherwise).
* ``base``: the gripper base at the grasp TCP, oriented as the gripper frame, gravity-compensated,
  with slide joints ``base_x``, ``base_y``, ``base_z`` along the gripper axes, each driven by a
  position servo + velocity servo + acceleration feed-forward motor (a stiff PD tracking the
  commanded trajectory).
* ``jaw_left`` / ``jaw_right``: children of ``base`` on slide joints of the same names whose
  positive direction is closing (left: +x, right: -x), q = 0 at the designed grasp, range
  ``+-stroke/4``; coupled by an equality constraint (q_left = q_right, like a rack-and-pinion
  parallel gripper, so the pair cannot drift sideways under a shake); each driven by a position
  servo ``grip_left`` / ``grip_right`` whose force is limited to ``+-grip_force_N``. The finger
  geoms ``finger_left_0..`` / ``finger_right_0..`` hang on the jaws.

Collision filter: part-table, part-finger and finger-table collide; finger-finger do not.
"""

from __future__ import annotations

import math
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np
import trimesh

from gafd.errors import ConfigError
from gafd.grasp_set import JAWS
from gafd.sim.geometry import (
    ConvexPieces,
    GeometryCache,
    collision_geometry,
    convex_pieces_of_hull,
    default_geometry_cache,
    finger_geometry,
    part_geometry,
)
from gafd.sim.setup import G, PickProtocol, PickSetup

__all__ = [
    "MM",
    "PickScene",
    "SceneGeometry",
    "build_geometry",
    "build_scene",
    "convex_vertices",
    "mesh_geoms_xml",
    "quat_from_matrix",
]

MM = 1e-3
"""Metres per millimetre."""

# collision bits: part contype 1, table contype 2, fingers contype 4
_PART_BITS = (1, 2 | 4)
_TABLE_BITS = (2, 0)
_FINGER_BITS = (4, 1 | 2)


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a (3, 3) rotation matrix."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).reshape(9))
    return q


#: convex pieces smaller than this are left out of a scene (slivers a decomposition can leave;
#: MuJoCo rejects a mesh whose volume is below its minimum, ~1e-6 mm^3), mm^3
MIN_PIECE_VOLUME_MM3 = 1e-3


def _convex_vertices(v: np.ndarray) -> np.ndarray | None:
    """The hull vertices of a (n, 3) piece, mm, in their input order; None when its hull volume
    is below :data:`MIN_PIECE_VOLUME_MM3` (or it has none). The one qhull run of a piece here
    (MuJoCo builds the collision hull itself)."""
    from scipy.spatial import ConvexHull, QhullError

    v = np.asarray(v, dtype=float)
    if len(v) < 4:
        return None
    try:
        hull = ConvexHull(v)
    except (QhullError, ValueError):
        return None
    return v[np.sort(hull.vertices)] if hull.volume >= MIN_PIECE_VOLUME_MM3 else None


def convex_vertices(pieces: list[np.ndarray], cache: GeometryCache | None = None) -> list[np.ndarray]:
    """The hull vertices of each piece of volume (:func:`_convex_vertices`; slivers left out), mm,
    remembered by content in ``cache.hulls`` (default :func:`~gafd.sim.geometry.default_geometry_cache`):
    a part's pieces recur in the scene of every design, a finger's in the scene of each part.

    Args:
        pieces: list of (V_i, 3) vertex arrays, mm.
        cache: the geometry cache whose ``hulls`` memo to use.

    Returns:
        The kept pieces' hull vertices, in input order (read-only arrays, mm).
    """
    import hashlib

    hulls = (cache or default_geometry_cache()).hulls
    out = []
    missing = object()
    for p in pieces:
        v = np.ascontiguousarray(p, dtype=np.float64)
        d = hashlib.blake2b(str(v.shape).encode(), digest_size=16)
        d.update(v.tobytes())
        key = d.digest()
        h = hulls.get(key, missing)
        if h is missing:
            h = _convex_vertices(v)
            if h is not None:
                h.flags.writeable = False
            hulls.put(key, h)
        if h is not None:
            out.append(h)
    return out


def mesh_geoms_xml(
    prefix: str,
    pieces: list[np.ndarray],
    *,
    offset_mm: np.ndarray | None = None,
    attrs: str = "",
    max_hull_vertices: int | None = None,
) -> tuple[str, str, dict[str, bytes]]:
    """MJCF snippets for a list of convex pieces, for hand-written test scenes (the pick scene
    itself is an ``MjSpec``: :func:`build_scene`).

    Args:
        prefix: name prefix; geoms and meshes are named ``{prefix}_{i}``.
        pieces: list of (V_i, 3) vertex arrays, mm (each piece is the hull of its vertices);
            pieces with a hull volume below :data:`MIN_PIECE_VOLUME_MM3` are left out (the
            others are numbered on without gaps).
        offset_mm: (3,) subtracted from every vertex before conversion (body-frame origin), mm.
        attrs: extra XML attributes for every geom (contype, friction, ...).
        max_hull_vertices: MuJoCo's ``maxhullvert`` per mesh (``None``: unlimited).

    Returns:
        ``(asset_xml, geom_xml, assets)``: the meshes' vertices (m) are inline in ``asset_xml``,
        so ``assets`` (file name -> bytes, for ``from_xml_string``) is empty.
    """
    off = np.zeros(3) if offset_mm is None else np.asarray(offset_mm, dtype=float)
    asset_lines, geom_lines = [], []
    mhv = "" if max_hull_vertices is None else f' maxhullvert="{int(max_hull_vertices)}"'
    for i, v in enumerate(h for h in map(_convex_vertices, pieces) if h is not None):
        name = f"{prefix}_{i}"
        vert = " ".join(f"{x:.9g}" for x in ((v - off) * MM).ravel())
        asset_lines.append(f'<mesh name="{name}" vertex="{vert}" inertia="convex"{mhv}/>')
        geom_lines.append(f'<geom name="{name}" type="mesh" mesh="{name}" {attrs}/>')
    return "\n".join(asset_lines), "\n".join(geom_lines), {}


@dataclass
class SceneGeometry:
    """Collision geometry of a pick scene (mm, frames of :class:`PickSetup`).

    Attributes:
        part: convex pieces of the part (world frame).
        left, right: convex pieces of the fingers (gripper frame); for ``collision == "sdf"``
            these are unused and the full meshes are collided as SDFs.
        collision: ``"coacd"``, ``"sdf"`` or ``"hull"``.
        build_time_s: wall time of building all of it (decomposition, or cache reads; with the
            fingers' construction pieces made with the setup), s.
        cache_hits: how many of the decomposed meshes came from the cache.
    """

    part: ConvexPieces
    left: ConvexPieces
    right: ConvexPieces
    collision: str
    build_time_s: float
    cache_hits: int

    def summary(self) -> dict:
        """Counts and times, for reports."""
        return {
            "collision": self.collision,
            "part_method": self.part.method,
            "part_pieces": self.part.n_pieces,
            "part_regions": dict(self.part.regions),
            "left_pieces": self.left.n_pieces,
            "right_pieces": self.right.n_pieces,
            "left_regions": dict(self.left.regions),
            "right_regions": dict(self.right.regions),
            "left_threshold": self.left.threshold,
            "right_threshold": self.right.threshold,
            "build_time_s": self.build_time_s,
            "cache_hits": self.cache_hits,
        }


def _finger_pieces(setup: PickSetup, side: str, protocol: PickProtocol, cache: GeometryCache | None) -> ConvexPieces:
    c = getattr(setup, f"collision_{side}")
    if c is None:
        return collision_geometry(getattr(setup, f"finger_{side}"), protocol.decomposition, cache=cache)
    if c.pieces is not None:  # built from the construction: no decomposition
        shift = np.array([float(c.shift_mm), 0.0, 0.0])
        return dataclasses.replace(c.pieces, pieces=[np.asarray(p) + shift for p in c.pieces.pieces],
                                   regions=dict(c.pieces.regions))
    g = finger_geometry(c.mesh, c.jaw, c.contact_x_mm, c.top_z_mm, protocol.decomposition,
                        protocol.body_decomposition, cache=cache)
    shift = np.array([float(c.shift_mm), 0.0, 0.0])
    g.pieces = [p + shift for p in g.pieces]
    return g


def build_geometry(setup: PickSetup, protocol: PickProtocol | None = None, *,
                   cache: GeometryCache | None = None) -> SceneGeometry:
    """Collision geometry of ``setup`` according to ``protocol.collision`` (cached, see geometry).

    The part: :func:`~gafd.sim.geometry.part_geometry` (hull, exact prism, or CoACD with
    ``protocol.part_decomposition`` where the fingers reach, i.e. beyond the fingers' innermost
    points plus ``protocol.part_contact_margin_mm`` along the closing axis, and with
    ``protocol.part_body_decomposition`` in between). The fingers: with
    ``collision == "coacd"``, from their :class:`~gafd.sim.setup.FingerCollision` recipes when the
    setup has them (contact region with ``protocol.decomposition``, the rest with
    ``protocol.body_decomposition``), else each whole finger with ``protocol.decomposition``.
    ``cache``: the memo, disk cache and CoACD runner to build with (default: the process-wide
    :func:`~gafd.sim.geometry.default_geometry_cache`).
    """
    protocol = protocol or PickProtocol()
    t0 = time.perf_counter()
    m = protocol.part_contact_margin_mm
    part = part_geometry(
        setup.part_mesh, np.asarray(setup.grasp_frame, dtype=float),
        float(setup.finger_left.bounds[1, 0]) + m, float(setup.finger_right.bounds[0, 0]) - m,
        protocol.part_decomposition, protocol.part_body_decomposition, cache=cache, internal=bool(setup.internal),
    )
    if protocol.collision == "coacd":
        left, right = (_finger_pieces(setup, side, protocol, cache) for side in JAWS)
    else:
        left = ConvexPieces(convex_pieces_of_hull(setup.finger_left), "hull", float("nan"), 0.0, False, "")
        right = ConvexPieces(convex_pieces_of_hull(setup.finger_right), "hull", float("nan"), 0.0, False, "")
    hits = sum(int(g.cache_hit) for g in (part, left, right))
    # fingers' construction pieces are built with the setup (gafd.pick_setup): their time counts here
    made = sum(c.pieces.build_time_s for c in (setup.collision_left, setup.collision_right)
               if protocol.collision == "coacd" and c is not None and c.pieces is not None)
    return SceneGeometry(part, left, right, protocol.collision, time.perf_counter() - t0 + made, hits)


@dataclass
class PickScene:
    """A compiled pick scene with the indices the protocol needs.

    Attributes:
        model: the compiled ``mujoco.MjModel``.
        spec: the ``mujoco.MjSpec`` it was compiled from (:attr:`xml`: its MJCF text).
        geometry: the collision geometry used.
        setup: the setup it was built from.
        protocol: the protocol it was built for (contact and actuator parameters).
        com_mm: (3,) part centre of mass in the world frame at the designed pose, mm.
        tcp_mm: (3,) grasp TCP in the world frame, mm.
        R_grasp: (3, 3) gripper -> world rotation.
        compile_time_s: MJCF compile time, s.
        ids: named indices (qpos addresses, actuator, body and geom ids).
        finger_geom: (ngeom,) bool, geom is a finger geom.
        part_geom: (ngeom,) bool, geom belongs to the part.
        table_geom: int, the table geom id.
    """

    model: object
    spec: object
    geometry: SceneGeometry
    setup: PickSetup
    protocol: PickProtocol
    com_mm: np.ndarray
    tcp_mm: np.ndarray
    R_grasp: np.ndarray
    compile_time_s: float
    ids: dict[str, int] = field(default_factory=dict)
    finger_geom: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    part_geom: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    table_geom: int = 0

    @property
    def xml(self) -> str:
        """The scene as MJCF text (``spec.to_xml()``; meshes inline as vertex lists, metres): what
        to save, and what ``mujoco.MjModel.from_xml_string`` reloads to the same model."""
        return self.spec.to_xml()

    @property
    def build_time_s(self) -> float:
        """Geometry build time plus compile time, s."""
        return self.geometry.build_time_s + self.compile_time_s


def _part_inertia(mesh: trimesh.Trimesh, mass_kg: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) mm and inertia tensor (3, 3) kg m^2 about it, world axes."""
    com = np.asarray(mesh.center_mass, dtype=float)
    scale = mass_kg / float(mesh.mass)  # trimesh: density 1, mass = volume (mm^3)
    inertia = np.asarray(mesh.moment_inertia, dtype=float) * scale * MM * MM
    return com, inertia


def build_scene(
    setup: PickSetup,
    protocol: PickProtocol | None = None,
    geometry: SceneGeometry | None = None,
) -> PickScene:
    """Build and compile the pick scene of ``setup`` (see the module doc for its layout).

    Phases: the collision geometry (:func:`build_geometry`, unless given), the ``MjSpec`` (options,
    bodies, mesh geoms, equality, actuators), the compile, the named indices.

    Args:
        setup: the part, fingers, grasp and gripper parameters (mm, kg, N).
        protocol: contact, actuator and collision parameters (defaults: :class:`PickProtocol`).
        geometry: collision geometry, if already built (else :func:`build_geometry`).

    Returns:
        :class:`PickScene`.

    Raises:
        WorkpieceError, ConfigError: invalid setup or protocol; ConfigError if MuJoCo rejects
            the generated model (the message includes MuJoCo's).
    """
    protocol = protocol or PickProtocol()
    setup.validate()
    protocol.validate()
    geometry = geometry or build_geometry(setup, protocol)
    T = np.asarray(setup.grasp_frame, dtype=float)
    R, tcp = T[:3, :3], T[:3, 3]
    com, inertia = _part_inertia(setup.part_mesh, setup.part_mass_kg)
    spec = _scene_spec(setup, protocol, geometry, com, inertia, R, tcp)
    model, compile_time = _compile(setup, spec)
    ids, finger, part, table = _scene_ids(model)
    return PickScene(model, spec, geometry, setup, protocol, com, tcp.copy(), R.copy(),
                     compile_time, ids, finger, part, table)


def _contacts(setup: PickSetup, p: PickProtocol) -> dict[str, dict]:
    """Geom attributes of the part, the fingers and the table (collision bits, friction, solver)."""
    tors, roll = p.torsional_friction_mm * MM, p.rolling_friction_mm * MM
    solimp = [*p.solimp, 0.5, 2.0][:5]  # MuJoCo's defaults for width midpoint and power
    sol = {"solref": list(p.solref), "solimp": solimp, "condim": int(p.condim)}
    fr = [float(setup.friction), tors, roll]
    return {
        "part": dict(contype=_PART_BITS[0], conaffinity=_PART_BITS[1], friction=fr, group=0, rgba=[0.85, 0.55, 0.2, 1], **sol),
        "finger": dict(contype=_FINGER_BITS[0], conaffinity=_FINGER_BITS[1], friction=fr, group=1, rgba=[0.3, 0.5, 0.85, 1], **sol),
        "table": dict(contype=_TABLE_BITS[0], conaffinity=_TABLE_BITS[1], friction=[p.table_friction, tors, roll],
                      group=2, rgba=[0.8, 0.8, 0.8, 1], **sol),
    }


def _add_pieces(spec, body, prefix: str, pieces: list[np.ndarray], attrs: dict, p: PickProtocol,
                offset_mm: np.ndarray | None = None) -> None:
    """One convex mesh geom ``{prefix}_{i}`` per piece of volume (numbered without gaps), in metres
    relative to ``offset_mm``; MuJoCo builds each hull (``maxhullvert`` from the protocol)."""
    import mujoco

    off = np.zeros(3) if offset_mm is None else np.asarray(offset_mm, dtype=float)
    hulls = convex_vertices(pieces)
    for i, v in enumerate(hulls):
        name = f"{prefix}_{i}"
        spec.add_mesh(name=name, uservert=((v - off) * MM).ravel().tolist(), inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX,
                      maxhullvert=-1 if p.max_hull_vertices is None else int(p.max_hull_vertices))
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **attrs)


def _add_jaw(spec, base, side: str, setup: PickSetup, p: PickProtocol, geometry: SceneGeometry, attrs: dict) -> None:
    """Body and slide joint ``jaw_{side}`` (positive = closing, range +-stroke/4) with its finger geoms."""
    import mujoco

    jaw_range = setup.stroke_mm / 4.0 * MM
    jI = p.jaw_mass_kg * 1e-4  # ~ (1 cm)^2 radius of gyration, kg m^2
    jaw = base.add_body(name=f"jaw_{side}", mass=p.jaw_mass_kg, ipos=[0, 0, 0], inertia=[jI] * 3, explicitinertial=True)
    jaw.add_joint(name=f"jaw_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1 if side == "left" else -1, 0, 0],
                  range=[-jaw_range, jaw_range])
    name = f"finger_{side}"
    if p.collision != "sdf":
        _add_pieces(spec, jaw, name, getattr(geometry, side).pieces, attrs, p)
        return
    mesh = getattr(setup, name)
    spec.add_mesh(name=f"{name}_0", uservert=(np.asarray(mesh.vertices, dtype=float) * MM).ravel().tolist(),
                  userface=np.asarray(mesh.faces).ravel().tolist(), inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL)
    jaw.add_geom(name=f"{name}_0", type=mujoco.mjtGeom.mjGEOM_SDF, meshname=f"{name}_0", **attrs)


def _scene_spec(setup: PickSetup, p: PickProtocol, geometry: SceneGeometry, com: np.ndarray,
                inertia: np.ndarray, R: np.ndarray, tcp: np.ndarray):
    """The scene's ``mujoco.MjSpec``: gains from the protocol, the part's inertia (kg m^2), poses in metres."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "gafd_pick"
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    o = spec.option
    o.timestep, o.integrator, o.impratio = p.timestep_s, mujoco.mjtIntegrator.mjINT_IMPLICITFAST, p.impratio
    o.cone = mujoco.mjtCone.mjCONE_ELLIPTIC if p.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    o.noslip_iterations, o.gravity = int(p.noslip_iterations), [0.0, 0.0, -G]
    if not p.multiccd:
        o.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    spec.memory = int(p.arena_mb) * 2**20
    spec.visual.global_.offwidth, spec.visual.global_.offheight = max(640, p.render_size[0]), max(480, p.render_size[1])
    attrs = _contacts(setup, p)
    world = spec.worldbody
    world.add_light(name="sun", pos=[0, 0, 2], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    reach = max(1.0, 4.0 * float(np.max(np.abs(setup.part_mesh.bounds))) * MM)
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[reach, reach, 0.01], **attrs["table"])

    part = world.add_body(name="part", pos=com * MM, mass=setup.part_mass_kg, ipos=[0, 0, 0], explicitinertial=True,
                          fullinertia=[inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]])
    part.add_freejoint(name="part_free")
    _add_pieces(spec, part, "part", geometry.part.pieces, attrs["part"], p, offset_mm=com)

    bI = p.base_mass_kg * 1e-2
    base = world.add_body(name="base", pos=tcp * MM, quat=quat_from_matrix(R), gravcomp=1, mass=p.base_mass_kg,
                          ipos=[0, 0, 0], inertia=[bI] * 3, explicitinertial=True)
    for ax, axis in zip("xyz", np.eye(3)):
        base.add_joint(name=f"base_{ax}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
    for side in JAWS:
        _add_jaw(spec, base, side, setup, p, geometry, attrs["finger"])
    spec.add_equality(name="jaw_coupling", type=mujoco.mjtEq.mjEQ_JOINT, objtype=mujoco.mjtObj.mjOBJ_JOINT,
                      name1="jaw_left", name2="jaw_right", data=[0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0], solref=list(p.solref))
    _add_actuators(spec, setup, p)
    return spec


def _add_actuators(spec, setup: PickSetup, p: PickProtocol) -> None:
    """Base: per axis a position servo, a velocity servo and a feed-forward motor (a stiff PD,
    critically damped at ``base_servo_hz``); jaws: force-limited position servos ``grip_*``."""
    import mujoco

    joint = mujoco.mjtTrn.mjTRN_JOINT
    F = float(setup.grip_force_N)
    kp_jaw = F / (p.jaw_servo_band_mm * MM)
    kv_jaw = 2.0 * math.sqrt(kp_jaw * p.jaw_mass_kg)  # critically damped
    m_moving = p.base_mass_kg + 2.0 * p.jaw_mass_kg
    w = 2.0 * math.pi * p.base_servo_hz
    kp_base, kv_base = m_moving * w * w, 2.0 * m_moving * w
    for kind in ("p", "v", "ff"):
        for ax in "xyz":
            act = spec.add_actuator(name=f"base_{ax}_{kind}", target=f"base_{ax}", trntype=joint)
            if kind == "p":
                act.set_to_position(kp=kp_base)
            elif kind == "v":
                act.set_to_velocity(kv=kv_base)
            else:
                act.set_to_motor()
    for side in JAWS:
        act = spec.add_actuator(name=f"grip_{side}", target=f"jaw_{side}", trntype=joint, forcerange=[-F, F])
        act.set_to_position(kp=kp_jaw, kv=kv_jaw)


def _compile(setup: PickSetup, spec) -> tuple[object, float]:
    """(the compiled ``mujoco.MjModel``, compile time s); MuJoCo's errors as ConfigError."""
    t0 = time.perf_counter()
    try:
        model = spec.compile()
    except ValueError as exc:  # MuJoCo compile errors
        raise ConfigError(
            f"MuJoCo rejected the pick scene of {setup.part_name!r}: {exc}. Check the meshes "
            "(closed, in mm) and the protocol's contact parameters."
        ) from exc
    return model, time.perf_counter() - t0


def _scene_ids(model) -> tuple[dict[str, int], np.ndarray, np.ndarray, int]:
    """(named indices, (ngeom,) finger-geom mask, (ngeom,) part-geom mask, table geom id)."""
    import mujoco

    def jid(name):
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))

    ids = {
        "part_body": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "part")),
        "base_body": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")),
        "part_qpos": int(model.jnt_qposadr[jid("part_free")]),
        "part_dof": int(model.jnt_dofadr[jid("part_free")]),
        "base_qpos": int(model.jnt_qposadr[jid("base_x")]),
        "jaw_left_qpos": int(model.jnt_qposadr[jid("jaw_left")]),
        "jaw_right_qpos": int(model.jnt_qposadr[jid("jaw_right")]),
        "act_base_p": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "base_x_p")),
        "act_base_v": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "base_x_v")),
        "act_base_ff": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "base_x_ff")),
        "act_grip_left": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "grip_left")),
        "act_grip_right": int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "grip_right")),
    }
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
    finger = np.array([n.startswith("finger_") for n in names], dtype=bool)
    part = np.array([n.startswith("part_") for n in names], dtype=bool)
    table = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"))
    return ids, finger, part, table
