"""MJCF scene of the simulated pick: table, free part, gripper base and two force-limited jaws.

The library's lengths are mm; MuJoCo's are metres: everything is converted here (``MM = 1e-3``).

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


def _f(x) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(x))


def _stl_bytes(vertices: np.ndarray, faces: np.ndarray | None = None) -> bytes:
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False) if faces is not None \
        else trimesh.Trimesh(vertices=vertices).convex_hull
    return mesh.export(file_type="stl")


#: convex pieces smaller than this are left out of a scene (slivers a decomposition can leave;
#: MuJoCo rejects a mesh whose volume is below its minimum, ~1e-6 mm^3), mm^3
MIN_PIECE_VOLUME_MM3 = 1e-3


def _hull_volume_mm3(v: np.ndarray) -> float:
    """Volume of the convex hull of (n, 3) points, mm^3 (0 for degenerate sets)."""
    from scipy.spatial import ConvexHull, QhullError

    v = np.asarray(v, dtype=float)
    if len(v) < 4:
        return 0.0
    try:
        return float(ConvexHull(v).volume)
    except (QhullError, ValueError):
        return 0.0


def mesh_geoms_xml(
    prefix: str,
    pieces: list[np.ndarray],
    *,
    offset_mm: np.ndarray | None = None,
    attrs: str = "",
    max_hull_vertices: int | None = None,
) -> tuple[str, str, dict[str, bytes]]:
    """MJCF for a list of convex pieces: asset lines, geom lines and the mesh asset bytes.

    Args:
        prefix: name prefix; geoms and meshes are named ``{prefix}_{i}``.
        pieces: list of (V_i, 3) vertex arrays, mm (each piece is the hull of its vertices);
            pieces with a hull volume below :data:`MIN_PIECE_VOLUME_MM3` are left out (the
            others are numbered on without gaps).
        offset_mm: (3,) subtracted from every vertex before conversion (body-frame origin), mm.
        attrs: extra XML attributes for every geom (contype, friction, ...).
        max_hull_vertices: MuJoCo's ``maxhullvert`` per mesh (``None``: unlimited).

    Returns:
        ``(asset_xml, geom_xml, assets)`` where ``assets`` maps file names to binary STL bytes (m).
    """
    off = np.zeros(3) if offset_mm is None else np.asarray(offset_mm, dtype=float)
    asset_lines, geom_lines, assets = [], [], {}
    mhv = "" if max_hull_vertices is None else f' maxhullvert="{int(max_hull_vertices)}"'
    for i, v in enumerate(p for p in pieces if _hull_volume_mm3(p) >= MIN_PIECE_VOLUME_MM3):
        name = f"{prefix}_{i}"
        assets[f"{name}.stl"] = _stl_bytes((np.asarray(v, dtype=float) - off) * MM)
        asset_lines.append(f'<mesh name="{name}" file="{name}.stl" inertia="convex"{mhv}/>')
        geom_lines.append(f'<geom name="{name}" type="mesh" mesh="{name}" {attrs}/>')
    return "\n".join(asset_lines), "\n".join(geom_lines), assets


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
        protocol.part_decomposition, protocol.part_body_decomposition, cache=cache,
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
        xml: the MJCF text (meshes referenced by file name; see ``assets``).
        assets: mesh file name -> STL bytes (metres).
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
    xml: str
    assets: dict[str, bytes]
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
    """Build and compile the MJCF pick scene of ``setup`` (see the module doc for its layout).

    Phases: the collision geometry (:func:`build_geometry`, unless given), the mesh assets and
    geoms, the MJCF text, the compile, the named indices.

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
    attrs = _contact_attrs(setup, protocol)
    assets, geoms = _scene_geoms(setup, protocol, geometry, com, attrs)
    xml = _scene_xml(setup, protocol, attrs, geoms, com, inertia, R, tcp)
    model, compile_time = _compile(setup, xml, assets)
    ids, finger, part, table = _scene_ids(model)
    return PickScene(model, xml, assets, geometry, setup, protocol, com, tcp.copy(), R.copy(),
                     compile_time, ids, finger, part, table)


def _contact_attrs(setup: PickSetup, p: PickProtocol) -> dict[str, str]:
    """MJCF attribute strings of the contacts: ``sol``, ``table_friction``, ``part``, ``finger``."""
    mu = float(setup.friction)
    fr = f"{mu:.6g} {p.torsional_friction_mm * MM:.6g} {p.rolling_friction_mm * MM:.6g}"
    frt = f"{p.table_friction:.6g} {p.torsional_friction_mm * MM:.6g} {p.rolling_friction_mm * MM:.6g}"
    sol = f'solref="{_f(p.solref)}" solimp="{_f(p.solimp)}" condim="{p.condim}"'
    part_attrs = (f'contype="{_PART_BITS[0]}" conaffinity="{_PART_BITS[1]}" friction="{fr}" {sol} '
                  'group="0" rgba="0.85 0.55 0.2 1"')
    finger_attrs = (f'contype="{_FINGER_BITS[0]}" conaffinity="{_FINGER_BITS[1]}" friction="{fr}" '
                    f'{sol} group="1" rgba="0.3 0.5 0.85 1"')
    return {"sol": sol, "table_friction": frt, "part": part_attrs, "finger": finger_attrs}


def _scene_geoms(setup: PickSetup, p: PickProtocol, geometry: SceneGeometry, com: np.ndarray,
                 attrs: dict[str, str]) -> tuple[dict[str, bytes], dict[str, str]]:
    """(mesh file name -> STL bytes, MJCF snippets ``a_part, g_part, a_left, g_left, a_right, g_right``)."""
    assets: dict[str, bytes] = {}
    a_part, g_part, b = mesh_geoms_xml("part", geometry.part.pieces, offset_mm=com, attrs=attrs["part"],
                                       max_hull_vertices=p.max_hull_vertices)
    assets.update(b)
    geoms = {"a_part": a_part, "g_part": g_part}
    for side in JAWS:
        name = f"finger_{side}"
        if p.collision == "sdf":
            mesh = getattr(setup, name)
            assets[f"{name}_0.stl"] = _stl_bytes(np.asarray(mesh.vertices) * MM, np.asarray(mesh.faces))
            a = f'<mesh name="{name}_0" file="{name}_0.stl" inertia="shell"/>'
            g = f'<geom name="{name}_0" type="sdf" mesh="{name}_0" {attrs["finger"]}/>'
        else:
            a, g, b = mesh_geoms_xml(name, getattr(geometry, side).pieces, attrs=attrs["finger"],
                                     max_hull_vertices=p.max_hull_vertices)
            assets.update(b)
        geoms[f"a_{side}"], geoms[f"g_{side}"] = a, g
    return assets, geoms


def _scene_xml(setup: PickSetup, p: PickProtocol, attrs: dict[str, str], geoms: dict[str, str],
               com: np.ndarray, inertia: np.ndarray, R: np.ndarray, tcp: np.ndarray) -> str:
    """The MJCF text: gains from the protocol, the part's inertia (kg m^2), poses in metres."""
    sol, frt = attrs["sol"], attrs["table_friction"]
    a_part, g_part = geoms["a_part"], geoms["g_part"]
    a_left, g_left, a_right, g_right = geoms["a_left"], geoms["g_left"], geoms["a_right"], geoms["g_right"]
    F = float(setup.grip_force_N)
    jaw_range = setup.stroke_mm / 4.0 * MM
    kp_jaw = F / (p.jaw_servo_band_mm * MM)
    kv_jaw = 2.0 * math.sqrt(kp_jaw * p.jaw_mass_kg)  # critically damped
    m_moving = p.base_mass_kg + 2.0 * p.jaw_mass_kg
    w = 2.0 * math.pi * p.base_servo_hz
    kp_base = m_moving * w * w
    kv_base = 2.0 * m_moving * w
    jI = p.jaw_mass_kg * 1e-4  # ~ (1 cm)^2 radius of gyration, kg m^2
    bI = p.base_mass_kg * 1e-2

    ixx, iyy, izz = inertia[0, 0], inertia[1, 1], inertia[2, 2]
    ixy, ixz, iyz = inertia[0, 1], inertia[0, 2], inertia[1, 2]
    q_grasp = quat_from_matrix(R)
    reach = max(1.0, 4.0 * float(np.max(np.abs(setup.part_mesh.bounds))) * MM)

    xml = f"""<mujoco model="gafd_pick">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep_s:.9g}" integrator="implicitfast" cone="{p.cone}"
          impratio="{p.impratio:.6g}" noslip_iterations="{int(p.noslip_iterations)}"
          gravity="0 0 {-G}">
    <flag multiccd="{'enable' if p.multiccd else 'disable'}"/>
  </option>
  <size memory="{int(p.arena_mb)}M"/>
  <visual><global offwidth="{max(640, p.render_size[0])}" offheight="{max(480, p.render_size[1])}"/></visual>
  <asset>
{a_part}
{a_left}
{a_right}
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 2" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="{reach:.6g} {reach:.6g} 0.01" contype="{_TABLE_BITS[0]}"
          conaffinity="{_TABLE_BITS[1]}" friction="{frt}" {sol} rgba="0.8 0.8 0.8 1" group="2"/>
    <body name="part" pos="{_f(com * MM)}">
      <freejoint name="part_free"/>
      <inertial pos="0 0 0" mass="{setup.part_mass_kg:.9g}"
                fullinertia="{ixx:.9g} {iyy:.9g} {izz:.9g} {ixy:.9g} {ixz:.9g} {iyz:.9g}"/>
{g_part}
    </body>
    <body name="base" pos="{_f(tcp * MM)}" quat="{_f(q_grasp)}" gravcomp="1">
      <inertial pos="0 0 0" mass="{p.base_mass_kg:.9g}" diaginertia="{bI:.6g} {bI:.6g} {bI:.6g}"/>
      <joint name="base_x" type="slide" axis="1 0 0"/>
      <joint name="base_y" type="slide" axis="0 1 0"/>
      <joint name="base_z" type="slide" axis="0 0 1"/>
      <body name="jaw_left">
        <inertial pos="0 0 0" mass="{p.jaw_mass_kg:.9g}" diaginertia="{jI:.6g} {jI:.6g} {jI:.6g}"/>
        <joint name="jaw_left" type="slide" axis="1 0 0" range="{-jaw_range:.9g} {jaw_range:.9g}"/>
{g_left}
      </body>
      <body name="jaw_right">
        <inertial pos="0 0 0" mass="{p.jaw_mass_kg:.9g}" diaginertia="{jI:.6g} {jI:.6g} {jI:.6g}"/>
        <joint name="jaw_right" type="slide" axis="-1 0 0" range="{-jaw_range:.9g} {jaw_range:.9g}"/>
{g_right}
      </body>
    </body>
  </worldbody>
  <equality>
    <joint name="jaw_coupling" joint1="jaw_left" joint2="jaw_right" polycoef="0 1 0 0 0"
           solref="{_f(p.solref)}"/>
  </equality>
  <actuator>
    <position name="base_x_p" joint="base_x" kp="{kp_base:.9g}"/>
    <position name="base_y_p" joint="base_y" kp="{kp_base:.9g}"/>
    <position name="base_z_p" joint="base_z" kp="{kp_base:.9g}"/>
    <velocity name="base_x_v" joint="base_x" kv="{kv_base:.9g}"/>
    <velocity name="base_y_v" joint="base_y" kv="{kv_base:.9g}"/>
    <velocity name="base_z_v" joint="base_z" kv="{kv_base:.9g}"/>
    <motor name="base_x_ff" joint="base_x"/>
    <motor name="base_y_ff" joint="base_y"/>
    <motor name="base_z_ff" joint="base_z"/>
    <position name="grip_left" joint="jaw_left" kp="{kp_jaw:.9g}" kv="{kv_jaw:.9g}"
              forcerange="{-F:.9g} {F:.9g}"/>
    <position name="grip_right" joint="jaw_right" kp="{kp_jaw:.9g}" kv="{kv_jaw:.9g}"
              forcerange="{-F:.9g} {F:.9g}"/>
  </actuator>
</mujoco>
"""
    return xml


def _compile(setup: PickSetup, xml: str, assets: dict[str, bytes]) -> tuple[object, float]:
    """(the compiled ``mujoco.MjModel``, compile time s); MuJoCo's errors as ConfigError."""
    import mujoco

    t0 = time.perf_counter()
    try:
        model = mujoco.MjModel.from_xml_string(xml, assets=assets)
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
