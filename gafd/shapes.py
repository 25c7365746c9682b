"""Parametric part meshes and procedural part families (all lengths in millimetres).

Every generator is a plain function with keyword parameters in mm (angles in degrees where the
name ends in ``_deg``). It returns a watertight :class:`trimesh.Trimesh` (``is_volume`` true,
outward normals) in its *natural* orientation: centred on x = y = 0 (round parts - ball,
cylinder, spur gear, hex nut, stepped shaft - on their axis, the others by their axis-aligned
bounding box) with the lowest point on the table, z = 0. Stable poses are computed elsewhere.

* :func:`ball`, :func:`cylinder`, :func:`box`, :func:`hex_nut`, :func:`l_bracket`,
  :func:`stepped_shaft`: simple stock parts.
* :func:`rack_gear`: the paper's case-study rack, trapezoidal rack teeth along x on top.
* :func:`spur_gear`: involute spur gear lying flat (axis along z) with a bore.

:data:`SHAPES` maps a kind name to its generator; :func:`make_shape` validates the kind and the
parameter names before building. Invalid values raise :class:`gafd.errors.ConfigError` whose
message names the parameter, its value and what is allowed.

:data:`FAMILIES` holds, per kind, a :class:`ParamSpace` (grid-quantised ranges) from which
:func:`sample_shape_params` draws task-set parts. The *primary size* of each family is quantised
on an absolute grid (value = k * step) and grid cell k belongs to the split
``"test"`` if k % 5 == 0, ``"validation"`` if k % 5 == 1, else ``"train"``; so no test part ever
has a train part's primary size (and the assignment of a value such as ``diameter = 30 mm`` is
the same in every family with the same step).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any

import manifold3d
import numpy as np
import trimesh

from gafd.errors import ConfigError

__all__ = [
    "FAMILIES",
    "SHAPES",
    "SPLITS",
    "ParamRange",
    "ParamSpace",
    "ball",
    "box",
    "cylinder",
    "describe_params",
    "hex_nut",
    "l_bracket",
    "make_shape",
    "part_width",
    "primary_value",
    "rack_gear",
    "rack_max_teeth",
    "ring",
    "flanged_bushing",
    "sample_shape_params",
    "split_of",
    "spur_gear",
    "stepped_shaft",
]

#: Segments used for round features (cylinders, bores, shafts).
CIRCLE_SEGMENTS = 64
#: Thinnest wall (mm) left around a bore of a nut.
MIN_WALL_MM = 0.5
#: Allowed pressure angles (degrees) of the gear generators.
PRESSURE_ANGLE_RANGE_DEG = (5.0, 30.0)
#: Points per involute flank of a spur gear tooth.
INVOLUTE_POINTS = 8
#: Splits of the procedural task sets.
SPLITS = ("train", "validation", "test")


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------
def _positive(func: str, name: str, value: Any, unit: str = "mm", allow_zero: bool = False) -> float:
    """Return ``value`` as float after checking it is a finite real > 0 (>= 0 if allowed)."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        raise ConfigError(
            f"{func}: parameter {name}={value!r} is not a finite number; "
            f"give a number in {unit} {'>= 0' if allow_zero else '> 0'}"
        )
    v = float(value)
    if v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(
            f"{func}: parameter {name}={value!r} must be {'>= 0' if allow_zero else '> 0'} {unit}"
        )
    return v


def _integer(func: str, name: str, value: Any, minimum: int) -> int:
    """Return ``value`` as int after checking it is an integer (or integral float) >= minimum."""
    ok = isinstance(value, Integral) and not isinstance(value, bool)
    if not ok and isinstance(value, Real) and not isinstance(value, bool):
        ok = math.isfinite(float(value)) and float(value).is_integer()
    if not ok:
        raise ConfigError(f"{func}: parameter {name}={value!r} must be an integer >= {minimum}")
    v = int(value)
    if v < minimum:
        raise ConfigError(f"{func}: parameter {name}={value!r} must be an integer >= {minimum}")
    return v


def _pressure_angle(func: str, value: Any) -> float:
    a = _positive(func, "pressure_angle_deg", value, unit="degrees")
    lo, hi = PRESSURE_ANGLE_RANGE_DEG
    if not lo <= a <= hi:
        raise ConfigError(
            f"{func}: parameter pressure_angle_deg={value!r} must lie in [{lo:g}, {hi:g}] degrees"
        )
    return a


# --------------------------------------------------------------------------------------------
# mesh helpers
# --------------------------------------------------------------------------------------------
def _to_trimesh(m: manifold3d.Manifold) -> trimesh.Trimesh:
    """Convert a manifold3d solid to a trimesh (vertices in mm, float64)."""
    mesh = m.to_mesh64() if hasattr(m, "to_mesh64") else m.to_mesh()
    return trimesh.Trimesh(
        vertices=np.asarray(mesh.vert_properties[:, :3], dtype=np.float64),
        faces=np.asarray(mesh.tri_verts, dtype=np.int64),
        process=True,
    )


def _finish(mesh: trimesh.Trimesh, name: str, centre_bbox: bool = True) -> trimesh.Trimesh:
    """Put the bottom on z = 0 and check the mesh is a volume.

    With ``centre_bbox`` the bounding box is centred on x = y = 0; without, the mesh was built
    around its own axis of symmetry (gears, nuts, shafts) and keeps that axis on x = y = 0.
    """
    lo, hi = mesh.bounds
    dx, dy = (-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0) if centre_bbox else (0.0, 0.0)
    mesh.apply_translation([dx, dy, -lo[2]])
    if mesh.volume < 0:  # never expected, but keep normals outward whatever the builder did
        mesh.invert()
    if not mesh.is_volume:  # a bug here, not a user mistake
        raise RuntimeError(f"shapes.{name}: generated mesh is not a closed volume")
    mesh.metadata["shape"] = name
    return mesh


def _polygon_cs(points: np.ndarray) -> manifold3d.CrossSection:
    """A CrossSection from one (n, 2) contour, made counter-clockwise."""
    pts = np.asarray(points, dtype=np.float64)
    # drop consecutive duplicates (including last == first)
    keep = np.any(np.abs(pts - np.roll(pts, 1, axis=0)) > 1e-12, axis=1)
    pts = pts[keep]
    x, y = pts[:, 0], pts[:, 1]
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if area2 < 0:
        pts = pts[::-1]
    return manifold3d.CrossSection([pts])


def _circle_cs(radius: float, segments: int = CIRCLE_SEGMENTS) -> manifold3d.CrossSection:
    return manifold3d.CrossSection.circle(radius, segments)


# --------------------------------------------------------------------------------------------
# generators
# --------------------------------------------------------------------------------------------
def ball(diameter: float = 40.0) -> trimesh.Trimesh:
    """A sphere of ``diameter`` mm (icosphere, 3 subdivisions = 1280 faces).

    The vertices lie on the sphere; the volume is about 0.9 % below the true sphere's and the
    chord error is < 0.2 % of the diameter.
    """
    d = _positive("ball", "diameter", diameter)
    return _finish(trimesh.creation.icosphere(subdivisions=3, radius=d / 2.0), "ball")


def cylinder(diameter: float = 30.0, height: float = 40.0, sections: int = CIRCLE_SEGMENTS) -> trimesh.Trimesh:
    """A cylinder of ``diameter`` x ``height`` mm standing on its end face (axis along z).

    ``sections`` (>= 8) is the number of sides of the polygonal approximation.
    """
    d = _positive("cylinder", "diameter", diameter)
    h = _positive("cylinder", "height", height)
    n = _integer("cylinder", "sections", sections, 8)
    return _finish(trimesh.creation.cylinder(radius=d / 2.0, height=h, sections=n), "cylinder")


def box(size_x: float = 30.0, size_y: float = 20.0, size_z: float = 10.0) -> trimesh.Trimesh:
    """A rectangular block of ``size_x`` x ``size_y`` x ``size_z`` mm."""
    ext = [_positive("box", n, v) for n, v in (("size_x", size_x), ("size_y", size_y), ("size_z", size_z))]
    return _finish(trimesh.creation.box(extents=ext), "box")


def _rack_dims(module: float, pressure_angle_deg: float) -> tuple[float, float, float]:
    """(pitch, half tooth width at the root line, half tooth width at the tip) in mm."""
    p = math.pi * module
    t = math.tan(math.radians(pressure_angle_deg))
    return p, p / 4.0 + 1.25 * module * t, p / 4.0 - module * t


def rack_max_teeth(length: float, module: float, pressure_angle_deg: float = 20.0) -> int:
    """Number of whole rack teeth (pitch pi*module) whose roots fit in ``length`` mm."""
    p, root_half, _ = _rack_dims(module, pressure_angle_deg)
    if length < 2 * root_half:
        return 0
    return int(math.floor((length - 2 * root_half) / p + 1e-9)) + 1


def rack_gear(
    length: float = 48.0,
    face_width: float = 12.0,
    base_height: float = 14.0,
    module: float = 2.0,
    pressure_angle_deg: float = 20.0,
    n_teeth: int | None = None,
) -> trimesh.Trimesh:
    """A gear rack: a ``length`` x ``face_width`` bar with rack teeth along x on its top face.

    The tooth profile is the standard basic rack: pitch ``pi * module``, addendum ``module``,
    dedendum ``1.25 * module`` (whole depth ``2.25 * module``), straight flanks inclined at
    ``pressure_angle_deg`` and a tooth thickness of half the pitch on the pitch line (no root
    fillet). ``base_height`` is the solid height below the tooth roots, so the rack is
    ``base_height + 2.25 * module`` mm tall; the teeth are extruded along y by ``face_width``.
    ``n_teeth=None`` puts as many teeth as fit in ``length``; the teeth are centred along x and
    the root land between and beside them is flat at ``z = base_height``.

    The defaults (48 x 12 x 18.5 mm, 7 teeth of module 2) fit a 50 mm gripper stroke across
    either horizontal extent and print without support (tip land 1.7 mm).
    """
    f = "rack_gear"
    L = _positive(f, "length", length)
    w = _positive(f, "face_width", face_width)
    hb = _positive(f, "base_height", base_height)
    m = _positive(f, "module", module)
    a = _pressure_angle(f, pressure_angle_deg)
    p, root_half, tip_half = _rack_dims(m, a)
    fit = rack_max_teeth(L, m, a)
    if n_teeth is None:
        if fit < 1:
            raise ConfigError(
                f"{f}: no tooth of module={m:g} fits in length={L:g} mm; "
                f"length must be >= {2 * root_half:.3g} mm (one tooth root)"
            )
        n = fit
    else:
        n = _integer(f, "n_teeth", n_teeth, 1)
        if n > fit:
            raise ConfigError(
                f"{f}: n_teeth={n} does not fit in length={L:g} mm with module={m:g}; "
                f"at most {fit} teeth fit (need length >= {(n - 1) * p + 2 * root_half:.4g} mm)"
            )
    ht = hb + 2.25 * m
    centres = (np.arange(n)[::-1] - (n - 1) / 2.0) * p  # right to left
    teeth = np.stack(
        [
            np.stack([centres + root_half, np.full(n, hb)], axis=1),
            np.stack([centres + tip_half, np.full(n, ht)], axis=1),
            np.stack([centres - tip_half, np.full(n, ht)], axis=1),
            np.stack([centres - root_half, np.full(n, hb)], axis=1),
        ],
        axis=1,
    ).reshape(-1, 2)
    outline = np.vstack([[[-L / 2, 0.0], [L / 2, 0.0], [L / 2, hb]], teeth, [[-L / 2, hb]]])
    solid = manifold3d.Manifold.extrude(_polygon_cs(outline), w).rotate([90.0, 0.0, 0.0])
    mesh = _finish(_to_trimesh(solid), f)
    mesh.metadata.update(n_teeth=n, pitch=p, tip_z=ht, root_z=hb)
    return mesh


def _inv(alpha: np.ndarray | float) -> np.ndarray | float:
    """Involute function tan(a) - a (radians)."""
    return np.tan(alpha) - alpha


def _spur_dims(module: float, n: int, pressure_angle_deg: float) -> dict[str, float]:
    a = math.radians(pressure_angle_deg)
    r = module * n / 2.0
    rb = r * math.cos(a)
    ra = r + module
    rf = r - 1.25 * module
    r0 = max(rf, rb)

    def psi(R: np.ndarray | float) -> np.ndarray | float:  # half tooth angle at radius R >= rb
        return math.pi / (2 * n) + _inv(a) - _inv(np.arccos(np.clip(rb / R, -1.0, 1.0)))

    return dict(r=r, rb=rb, ra=ra, rf=rf, r0=r0, psi_tip=float(psi(ra)), psi_root=float(psi(r0)), psi=psi)


def spur_gear(
    module: float = 2.0,
    n_teeth: int = 16,
    thickness: float = 10.0,
    bore: float = 6.0,
    pressure_angle_deg: float = 20.0,
) -> trimesh.Trimesh:
    """An involute spur gear lying flat, its axis on the z axis, ``thickness`` mm thick, with a bore.

    Tooth 0 points along +x (with an odd number of teeth the bounding box is therefore not
    centred on x = 0; the gear's axis is).

    Pitch diameter ``module * n_teeth``, outside diameter ``module * (n_teeth + 2)``, root
    diameter ``module * (n_teeth - 2.5)``. Each flank is a polyline of 8 points on the involute
    of the base circle (below the base circle the flank runs radially); no undercut or fillet is
    modelled. ``bore`` (mm, 0 = solid gear) must leave a rim of at least one module under the
    tooth roots.
    """
    f = "spur_gear"
    m = _positive(f, "module", module)
    n = _integer(f, "n_teeth", n_teeth, 6)
    t = _positive(f, "thickness", thickness)
    b = _positive(f, "bore", bore, allow_zero=True)
    a = _pressure_angle(f, pressure_angle_deg)
    g = _spur_dims(m, n, a)
    if g["psi_tip"] <= 0:
        raise ConfigError(
            f"{f}: teeth are pointed with n_teeth={n} and pressure_angle_deg={a:g}; use more teeth"
        )
    if g["psi_root"] >= math.pi / n:
        raise ConfigError(f"{f}: teeth overlap at the root with n_teeth={n}, pressure_angle_deg={a:g}")
    max_bore = 2 * g["rf"] - 2 * m
    if b >= max_bore:
        raise ConfigError(
            f"{f}: bore={b:g} mm too large for module={m:g}, n_teeth={n}: it must be < root "
            f"diameter - 2*module = {max_bore:.4g} mm (0 for no bore)"
        )
    # one tooth centred on angle 0, counter-clockwise: rising flank, tip, falling flank, root
    R = np.linspace(g["r0"], g["ra"], INVOLUTE_POINTS)
    psi = g["psi"](R)
    flank_r, flank_th = R, -psi
    if g["rf"] < g["rb"] - 1e-9:  # radial segment from root circle up to base circle
        flank_r = np.concatenate([[g["rf"]], R])
        flank_th = np.concatenate([[-psi[0]], -psi])
    tip_th = np.linspace(-g["psi_tip"], g["psi_tip"], 5)[1:-1]
    pitch_ang = 2 * math.pi / n
    root_th = np.linspace(g["psi_root"], pitch_ang - g["psi_root"], 5)[1:-1]
    tooth_r = np.concatenate([flank_r, np.full(tip_th.size, g["ra"]), flank_r[::-1], np.full(root_th.size, g["rf"])])
    tooth_th = np.concatenate([flank_th, tip_th, -flank_th[::-1], root_th])
    ang = (tooth_th[None, :] + pitch_ang * np.arange(n)[:, None]).ravel()
    rad = np.broadcast_to(tooth_r, (n, tooth_r.size)).ravel()
    cs = _polygon_cs(np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1))
    if b > 0:
        cs = cs - _circle_cs(b / 2.0)
    mesh = _finish(_to_trimesh(manifold3d.Manifold.extrude(cs, t)), f, centre_bbox=False)
    mesh.metadata.update(outside_diameter=2 * g["ra"], root_diameter=2 * g["rf"], pitch_diameter=2 * g["r"])
    return mesh


def hex_nut(across_flats: float = 13.0, thickness: float = 6.5, bore: float = 8.0) -> trimesh.Trimesh:
    """A hexagonal nut lying flat: ``across_flats`` (mm, along y) x ``thickness`` (along z).

    Corners point along x (across corners = 2/sqrt(3) * across_flats). The bore (mm, 0 = blank)
    is plain, threads are not modelled; it must leave a wall of at least 0.5 mm.
    """
    f = "hex_nut"
    s = _positive(f, "across_flats", across_flats)
    t = _positive(f, "thickness", thickness)
    b = _positive(f, "bore", bore, allow_zero=True)
    if b >= s - 2 * MIN_WALL_MM:
        raise ConfigError(
            f"{f}: bore={b:g} mm must be smaller than across_flats - 2*{MIN_WALL_MM:g} mm wall "
            f"= {s - 2 * MIN_WALL_MM:g} mm (across_flats={s:g})"
        )
    ang = np.arange(6) * (math.pi / 3)
    rc = s / math.sqrt(3.0)
    cs = _polygon_cs(np.stack([rc * np.cos(ang), rc * np.sin(ang)], axis=1))
    if b > 0:
        cs = cs - _circle_cs(b / 2.0)
    return _finish(_to_trimesh(manifold3d.Manifold.extrude(cs, t)), f, centre_bbox=False)


def l_bracket(length: float = 40.0, width: float = 30.0, height: float = 25.0, thickness: float = 4.0) -> trimesh.Trimesh:
    """An L-shaped angle bracket resting on its horizontal leg.

    The horizontal leg is ``width`` mm along x, the vertical leg rises ``height`` mm along z at
    one end (-x), both legs ``thickness`` mm thick; the section is extruded ``length`` mm along y.
    ``thickness`` must be smaller than both ``width`` and ``height``.
    """
    f = "l_bracket"
    L = _positive(f, "length", length)
    w = _positive(f, "width", width)
    h = _positive(f, "height", height)
    t = _positive(f, "thickness", thickness)
    for name, v in (("width", w), ("height", h)):
        if t >= v:
            raise ConfigError(f"{f}: thickness={t:g} mm must be smaller than {name}={v:g} mm")
    outline = np.array([[0, 0], [w, 0], [w, t], [t, t], [t, h], [0, h]], dtype=np.float64)
    solid = manifold3d.Manifold.extrude(_polygon_cs(outline), L).rotate([90.0, 0.0, 0.0])
    return _finish(_to_trimesh(solid), f)


def stepped_shaft(
    diameters: Sequence[float] = (20.0, 14.0, 10.0),
    lengths: Sequence[float] = (15.0, 20.0, 10.0),
    sections: int = CIRCLE_SEGMENTS,
) -> trimesh.Trimesh:
    """A shaft of coaxial cylindrical steps standing along z; the first step is at the bottom.

    ``diameters[i]`` x ``lengths[i]`` mm is step i (1 to 32 steps, the two sequences of equal
    length). ``sections`` (>= 8) is the number of sides of each step.
    """
    f = "stepped_shaft"
    for name, seq in (("diameters", diameters), ("lengths", lengths)):
        if isinstance(seq, (str, bytes)) or not isinstance(seq, Sequence | np.ndarray) or not 1 <= len(seq) <= 32:
            raise ConfigError(f"{f}: parameter {name}={seq!r} must be a sequence of 1 to 32 numbers in mm")
    if len(diameters) != len(lengths):
        raise ConfigError(
            f"{f}: diameters ({len(diameters)} values) and lengths ({len(lengths)} values) "
            "must have the same number of steps"
        )
    d = np.array([_positive(f, f"diameters[{i}]", v) for i, v in enumerate(diameters)])
    ls = np.array([_positive(f, f"lengths[{i}]", v) for i, v in enumerate(lengths)])
    n = _integer(f, "sections", sections, 8)
    z = np.concatenate([[0.0], np.cumsum(ls)])
    r = d / 2.0
    steps = np.stack(
        [np.repeat(r, 2), np.stack([z[:-1], z[1:]], axis=1).ravel()], axis=1
    )  # (2k, 2): (r_i, z_i), (r_i, z_{i+1})
    outline = np.vstack([[[0.0, 0.0]], steps, [[0.0, z[-1]]]])
    solid = manifold3d.Manifold.revolve(_polygon_cs(outline), n)
    return _finish(_to_trimesh(solid), f, centre_bbox=False)


def _check_bore(f: str, bore: float, outer_diameter: float) -> None:
    """A tube's wall, ``(outer_diameter - bore) / 2``, is at least ``MIN_WALL_MM``; else a ConfigError."""
    if bore >= outer_diameter - 2 * MIN_WALL_MM:
        raise ConfigError(
            f"{f}: bore={bore:g} mm must be smaller than outer_diameter - 2*{MIN_WALL_MM:g} mm wall "
            f"= {outer_diameter - 2 * MIN_WALL_MM:g} mm (outer_diameter={outer_diameter:g})"
        )


def ring(outer_diameter: float = 60.0, bore: float = 40.0, height: float = 12.0, sections: int = CIRCLE_SEGMENTS) -> trimesh.Trimesh:
    """A plain ring (a washer, a bearing race) lying flat, axis along z, ``height`` mm tall.

    The default (60 mm outside, 40 mm bore) is wider than the default gripper's 50 mm stroke and
    its bore takes the closed fingertips: a part to be held from inside (an internal grasp).
    The wall, ``(outer_diameter - bore) / 2``, must be at least 0.5 mm.
    """
    f = "ring"
    d = _positive(f, "outer_diameter", outer_diameter)
    b = _positive(f, "bore", bore)
    h = _positive(f, "height", height)
    n = _integer(f, "sections", sections, 8)
    _check_bore(f, b, d)
    cs = _circle_cs(d / 2.0, n) - _circle_cs(b / 2.0, n)
    return _finish(_to_trimesh(manifold3d.Manifold.extrude(cs, h)), f, centre_bbox=False)


def flanged_bushing(
    outer_diameter: float = 34.0,
    bore: float = 26.0,
    length: float = 25.0,
    flange_diameter: float = 44.0,
    flange_thickness: float = 4.0,
    sections: int = CIRCLE_SEGMENTS,
) -> trimesh.Trimesh:
    """A flanged bushing standing on its flange: a tube ``outer_diameter`` x ``length`` mm (the
    flange included) with a through ``bore``, and a ``flange_diameter`` x ``flange_thickness``
    collar at the bottom; axis along z.

    The default fits the default gripper's 50 mm stroke (flange 44 mm) and its bore (26 mm)
    takes the closed fingertips: it offers both external grasps on the barrel and internal grasps
    in the bore. Walls of at least 0.5 mm; the flange thinner than
    the length.
    """
    f = "flanged_bushing"
    d = _positive(f, "outer_diameter", outer_diameter)
    b = _positive(f, "bore", bore)
    L = _positive(f, "length", length)
    fd = _positive(f, "flange_diameter", flange_diameter)
    ft = _positive(f, "flange_thickness", flange_thickness)
    n = _integer(f, "sections", sections, 8)
    _check_bore(f, b, d)
    if fd <= d:
        raise ConfigError(f"{f}: flange_diameter={fd:g} mm must be larger than outer_diameter={d:g} mm")
    if ft >= L:
        raise ConfigError(f"{f}: flange_thickness={ft:g} mm must be smaller than length={L:g} mm")
    hole = _circle_cs(b / 2.0, n)
    tube = manifold3d.Manifold.extrude(_circle_cs(d / 2.0, n) - hole, L)
    flange = manifold3d.Manifold.extrude(_circle_cs(fd / 2.0, n) - hole, ft)
    return _finish(_to_trimesh(tube + flange), f, centre_bbox=False)


#: kind name -> generator
SHAPES: dict[str, Callable[..., trimesh.Trimesh]] = {
    "ball": ball,
    "cylinder": cylinder,
    "box": box,
    "rack_gear": rack_gear,
    "spur_gear": spur_gear,
    "hex_nut": hex_nut,
    "l_bracket": l_bracket,
    "stepped_shaft": stepped_shaft,
    "ring": ring,
    "flanged_bushing": flanged_bushing,
}


def _check_kind(kind: Any) -> str:
    if not isinstance(kind, str) or kind not in SHAPES:
        raise ConfigError(f"unknown shape kind={kind!r}; known kinds: {', '.join(sorted(SHAPES))}")
    return kind


def make_shape(kind: str, **params: Any) -> trimesh.Trimesh:
    """Build a part of ``kind`` (a key of :data:`SHAPES`) from keyword parameters in mm.

    Raises :class:`ConfigError` for an unknown kind (listing the known ones), an unknown
    parameter name (listing the allowed ones), a non-positive or non-numeric value, or a
    geometric impossibility (bore too large, bracket thicker than its legs, teeth that do not fit).
    Parameters left out take the generator's defaults.
    """
    fn = SHAPES[_check_kind(kind)]
    allowed = list(inspect.signature(fn).parameters)
    unknown = [k for k in params if k not in allowed]
    if unknown:
        raise ConfigError(
            f"{kind}: unknown parameter(s) {', '.join(f'{k}={params[k]!r}' for k in unknown)}; "
            f"allowed: {', '.join(allowed)}"
        )
    return fn(**params)


# --------------------------------------------------------------------------------------------
# procedural families
# --------------------------------------------------------------------------------------------
Bound = float | Callable[[Mapping[str, Any], float], float]


@dataclass(frozen=True)
class ParamRange:
    """A quantised range: values ``k * step`` (mm, or a count when ``integer``) in [low, high].

    ``low`` / ``high`` may be callables ``(params drawn so far, max_width_mm) -> bound`` to
    express dependencies (a bore below the root diameter, a width that fits the stroke).
    """

    low: Bound
    high: Bound
    step: float = 1.0
    integer: bool = False

    def grid(self, drawn: Mapping[str, Any] | None = None, max_width_mm: float = math.inf) -> np.ndarray:
        """Grid cell indices k (int64) whose values k * step lie in [low, high]."""
        drawn = drawn or {}
        lo = self.low(drawn, max_width_mm) if callable(self.low) else self.low
        hi = self.high(drawn, max_width_mm) if callable(self.high) else self.high
        k0 = math.ceil(lo / self.step - 1e-9)
        k1 = math.floor(hi / self.step + 1e-9)
        return np.arange(k0, k1 + 1, dtype=np.int64) if k1 >= k0 else np.zeros(0, dtype=np.int64)

    def value(self, k: int) -> float | int:
        return int(k * self.step) if self.integer else round(float(k * self.step), 9)

    def cell(self, value: float) -> int:
        return int(round(float(value) / self.step))


@dataclass(frozen=True)
class ParamSpace:
    """The procedural family of one kind.

    ``ranges`` are drawn in order (later bounds may depend on earlier values); ``primary`` names
    the primary size parameter whose grid cells are split between train/validation/test.
    ``fixed`` parameters are passed unchanged. ``sequence`` (stepped shaft only) names
    parameters drawn as lists of ``n_segments`` values; the primary value of a sequence is its
    maximum. ``width`` gives the part's smaller horizontal extent (mm) in natural orientation.
    """

    kind: str
    primary: str
    ranges: Mapping[str, ParamRange]
    width: Callable[[Mapping[str, Any]], float]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    sequence: tuple[str, ...] = ()
    n_segments: tuple[int, int] = (1, 1)


def _cap(hi: float) -> Callable[[Mapping[str, Any], float], float]:
    """Upper bound ``min(hi, max_width_mm)``."""
    return lambda p, w: min(hi, w)


def _cap_unless(other: str, hi: float) -> Callable[[Mapping[str, Any], float], float]:
    """Upper bound ``hi``, or ``min(hi, max_width_mm)`` if the other extent already exceeds it."""
    return lambda p, w: hi if p[other] <= w else min(hi, w)


def _spur_max_teeth(p: Mapping[str, Any], w: float) -> float:
    return min(40.0, math.floor(w / p["module"] + 1e-9) - 2)


def _spur_max_bore(p: Mapping[str, Any], w: float) -> float:
    m, n = p["module"], p["n_teeth"]
    return min(20.0, m * (n - 2.5) - 2 * m - 0.5)  # 0.5 mm below the limit spur_gear enforces


def _rack_min_length(p: Mapping[str, Any], w: float) -> float:
    pitch, root_half, _ = _rack_dims(p["module"], 20.0)
    return max(30.0, 2 * pitch + 2 * root_half)  # at least 3 teeth


FAMILIES: dict[str, ParamSpace] = {
    "ball": ParamSpace(
        "ball", "diameter", {"diameter": ParamRange(10, _cap(80), 1)}, width=lambda p: p["diameter"]
    ),
    "cylinder": ParamSpace(
        "cylinder",
        "diameter",
        {"diameter": ParamRange(8, _cap(80), 1), "height": ParamRange(5, 100, 1)},
        width=lambda p: p["diameter"],
    ),
    "box": ParamSpace(
        "box",
        "size_x",
        {
            "size_x": ParamRange(5, 120, 1),
            "size_y": ParamRange(5, _cap_unless("size_x", 120), 1),
            "size_z": ParamRange(3, 80, 1),
        },
        width=lambda p: min(p["size_x"], p["size_y"]),
    ),
    "rack_gear": ParamSpace(
        "rack_gear",
        "module",
        {
            "module": ParamRange(1.0, 3.0, 0.25),
            "length": ParamRange(_rack_min_length, 90, 1),
            "face_width": ParamRange(6, _cap_unless("length", 40), 1),
            "base_height": ParamRange(6, 20, 1),
        },
        width=lambda p: min(p["length"], p["face_width"]),
        fixed={"pressure_angle_deg": 20.0},
    ),
    "spur_gear": ParamSpace(
        "spur_gear",
        "module",
        {
            "module": ParamRange(1.0, 3.0, 0.25),
            "n_teeth": ParamRange(10, _spur_max_teeth, 1, integer=True),
            "thickness": ParamRange(4, 20, 1),
            "bore": ParamRange(2, _spur_max_bore, 0.5),
        },
        width=lambda p: p["module"] * (p["n_teeth"] + 2),
        fixed={"pressure_angle_deg": 20.0},
    ),
    "hex_nut": ParamSpace(
        "hex_nut",
        "across_flats",
        {
            "across_flats": ParamRange(6, _cap(60), 1),
            "thickness": ParamRange(lambda p, w: max(2.0, 0.3 * p["across_flats"]), lambda p, w: p["across_flats"], 0.5),
            "bore": ParamRange(
                lambda p, w: 0.3 * p["across_flats"], lambda p, w: 0.7 * p["across_flats"], 0.5
            ),
        },
        width=lambda p: p["across_flats"],
    ),
    "l_bracket": ParamSpace(
        "l_bracket",
        "width",
        {
            "width": ParamRange(10, 80, 1),
            "length": ParamRange(10, _cap_unless("width", 100), 1),
            "height": ParamRange(10, 60, 1),
            "thickness": ParamRange(1.5, lambda p, w: min(8.0, 0.4 * p["width"]), 0.5),
        },
        width=lambda p: min(p["width"], p["length"]),
    ),
    "stepped_shaft": ParamSpace(
        "stepped_shaft",
        "diameters",
        {
            "diameters": ParamRange(6, _cap(60), 1),
            "lengths": ParamRange(4, 40, 1),
        },
        width=lambda p: max(p["diameters"]),
        sequence=("diameters", "lengths"),
        n_segments=(2, 4),
    ),
    "ring": ParamSpace(
        "ring",
        "outer_diameter",
        {
            "outer_diameter": ParamRange(20, _cap(120), 1),
            "bore": ParamRange(lambda p, w: 0.4 * p["outer_diameter"], lambda p, w: 0.8 * p["outer_diameter"], 0.5),
            "height": ParamRange(4, 30, 1),
        },
        width=lambda p: p["outer_diameter"],
    ),
    "flanged_bushing": ParamSpace(
        "flanged_bushing",
        "outer_diameter",
        {
            "outer_diameter": ParamRange(16, lambda p, w: min(80.0, w / 1.25), 1),
            "bore": ParamRange(lambda p, w: 0.4 * p["outer_diameter"], lambda p, w: 0.8 * p["outer_diameter"], 0.5),
            "flange_diameter": ParamRange(lambda p, w: 1.2 * p["outer_diameter"], _cap(100), 1),
            "length": ParamRange(10, 50, 1),
            "flange_thickness": ParamRange(2, lambda p, w: min(10.0, 0.4 * p["length"]), 0.5),
        },
        width=lambda p: p["flange_diameter"],
    ),
}


def _split_of_cell(k: int) -> str:
    r = int(k) % 5
    return "test" if r == 0 else "validation" if r == 1 else "train"


def _space(kind: Any) -> ParamSpace:
    return FAMILIES[_check_kind(kind)]


def primary_value(kind: str, params: Mapping[str, Any]) -> float:
    """The primary size of a part of ``kind`` (mm; the largest diameter of a stepped shaft)."""
    sp = _space(kind)
    v = params[sp.primary]
    return float(max(v)) if sp.primary in sp.sequence else float(v)


def split_of(kind: str, params: Mapping[str, Any]) -> str:
    """The split ("train", "validation" or "test") that the part's primary size belongs to."""
    sp = _space(kind)
    return _split_of_cell(sp.ranges[sp.primary].cell(primary_value(kind, params)))


def part_width(kind: str, params: Mapping[str, Any]) -> float:
    """The part's smaller horizontal extent (mm) in natural orientation, from its parameters."""
    return float(_space(kind).width(params))


def sample_shape_params(
    kind: str,
    rng: np.random.Generator | int,
    split: str,
    max_width_mm: float,
) -> dict[str, Any]:
    """Draw the parameters (mm) of one part of ``kind`` for the task-set ``split``.

    The primary size is drawn uniformly among the grid cells of ``split`` that can fit the
    stroke; the other parameters uniformly on their grids within their (dependent) bounds. The
    part's width (smaller horizontal extent) is <= ``max_width_mm``. The same generator state
    gives the same parameters. Returns a dict for ``make_shape(kind, **params)``.
    """
    sp = _space(kind)
    if split not in SPLITS:
        raise ConfigError(f"split={split!r} is unknown; allowed: {', '.join(SPLITS)}")
    w = _positive("sample_shape_params", "max_width_mm", max_width_mm)
    if not isinstance(rng, np.random.Generator):
        if isinstance(rng, Integral) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        else:
            raise ConfigError(f"sample_shape_params: rng={rng!r} must be a numpy.random.Generator or an int seed")
    prim = sp.ranges[sp.primary]
    cells = prim.grid({}, w)
    rem = cells % 5
    cells = cells[(rem == 0) if split == "test" else (rem == 1) if split == "validation" else (rem >= 2)]
    if cells.size == 0:
        raise ConfigError(
            f"sample_shape_params: no {kind} of split {split!r} fits max_width_mm={w:g}: no "
            f"{split} cell of the {sp.primary} grid (step {prim.step:g} mm) is small enough; "
            "give a wider stroke"
        )
    for _ in range(200):
        k = int(cells[rng.integers(cells.size)])
        drawn: dict[str, Any] = {}
        ok = True
        if sp.sequence:
            n = int(rng.integers(sp.n_segments[0], sp.n_segments[1] + 1))
            pv = prim.value(k)
            others = [s for s in sp.sequence if s != sp.primary]
            # the other diameters lie on the grid between 40 % of the primary and the primary
            sub = np.arange(max(int(prim.grid({}, w)[0]), math.ceil(0.4 * k - 1e-9)), k + 1)
            vals = [prim.value(int(c)) for c in sub[rng.integers(sub.size, size=n)]]
            vals[int(rng.integers(n))] = pv
            drawn[sp.primary] = vals
            for name in others:
                g = sp.ranges[name].grid(drawn, w)
                drawn[name] = [sp.ranges[name].value(int(c)) for c in g[rng.integers(g.size, size=n)]]
        else:
            drawn[sp.primary] = prim.value(k)
            for name, pr in sp.ranges.items():
                if name == sp.primary:
                    continue
                g = pr.grid(drawn, w)
                if g.size == 0:
                    ok = False
                    break
                drawn[name] = pr.value(int(g[rng.integers(g.size)]))
        if ok and sp.width(drawn) <= w + 1e-9:
            return {**drawn, **dict(sp.fixed)}
    raise ConfigError(
        f"sample_shape_params: could not draw a {kind} of split {split!r} that fits "
        f"max_width_mm={w:g}; give a wider stroke"
    )


def _g(v: Any) -> str:
    return f"{float(v):g}"


def describe_params(kind: str, params: Mapping[str, Any]) -> str:
    """A short human label such as ``"ball d=32"`` (lengths in mm)."""
    _check_kind(kind)
    p = {**{k: v.default for k, v in inspect.signature(SHAPES[kind]).parameters.items()}, **params}
    if kind == "ball":
        return f"ball d={_g(p['diameter'])}"
    if kind == "cylinder":
        return f"cylinder d={_g(p['diameter'])} h={_g(p['height'])}"
    if kind == "box":
        return f"box {_g(p['size_x'])}x{_g(p['size_y'])}x{_g(p['size_z'])}"
    if kind == "rack_gear":
        nt = p["n_teeth"]
        if nt is None:
            nt = rack_max_teeth(float(p["length"]), float(p["module"]), float(p["pressure_angle_deg"]))
        return f"rack m={_g(p['module'])} z={nt} {_g(p['length'])}x{_g(p['face_width'])}x{_g(p['base_height'])}"
    if kind == "spur_gear":
        return f"spur gear m={_g(p['module'])} z={int(p['n_teeth'])} t={_g(p['thickness'])} bore={_g(p['bore'])}"
    if kind == "hex_nut":
        return f"hex nut s={_g(p['across_flats'])} t={_g(p['thickness'])} bore={_g(p['bore'])}"
    if kind == "l_bracket":
        return (
            f"L bracket {_g(p['width'])}x{_g(p['length'])}x{_g(p['height'])} t={_g(p['thickness'])}"
        )
    if kind == "ring":
        return f"ring d={_g(p['outer_diameter'])} bore={_g(p['bore'])} h={_g(p['height'])}"
    if kind == "flanged_bushing":
        return (
            f"flanged bushing d={_g(p['outer_diameter'])} bore={_g(p['bore'])} l={_g(p['length'])} "
            f"flange={_g(p['flange_diameter'])}x{_g(p['flange_thickness'])}"
        )
    ds = "/".join(_g(d) for d in p["diameters"])
    ls = "/".join(_g(v) for v in p["lengths"])
    return f"stepped shaft d={ds} l={ls}"
