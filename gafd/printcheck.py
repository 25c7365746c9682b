"""Print checks of a finger design: wall thickness, overhangs, mass against the payload, neck stress.

Four checks, each with a verdict, a figure, the rule it is held against, where it fails and by how
much (``report.json`` ``print_check``; a table in ``report.md`` and ``report.html``). The body
generator shapes a finger of a printable material to pass them where it can
(:func:`gafd.body.print_fingertip`, :func:`gafd.fingertip.printable_surface`): what still fails
on the contact patches the parts need, which it keeps as they are, is reported as ``kept_mm2``
and named in the flag.

``wall``
    Local wall thickness: from the centroid of every face a ray is cast inward (along the
    inverted face normal, :mod:`gafd.raycast`); the distance to the first face it meets is the
    thickness there, when that face faces back (a wall has two sides): where the face it meets
    makes a corner of at least ``PrintRules.edge_angle_deg`` (60 deg) with the first, the ray has
    crossed an edge, not a wall (near any edge sharper than 90 deg the inward ray is short, 0.47
    mm 0.13 mm from a 74 deg edge whatever the material behind it; a printer traces such an edge
    with its perimeters), and the face is counted as an edge. A finger fails when faces of more than ``PrintRules.thin_area_mm2`` in total
    are thinner than the finger material's ``min_wall_mm`` (its nozzle rule, two perimeters of a
    0.4 mm nozzle for PLA, ``configs/materials.yaml``). The figure is the thinnest wall (over
    faces of at least 0.01 mm^2) and where it is.
``overhang``
    The build orientation with the least unsupported area among the six axis directions (the
    finger's gripper-frame axes pointing up): a face whose downward slope from the vertical is
    more than the material's ``max_overhang_deg`` (45 deg for PLA) needs support, unless it lies
    on the build plate. Fails when that area exceeds ``PrintRules.overhang_area_mm2``. (A
    printable finger is made for lying on its side, ``-y`` or ``+y`` up: every body wall is then
    vertical, the plate flush with the body and the bolt holes diamonds.)
``payload``
    The two fingers plus the heaviest part against the gripper's payload (a design-level check).
``neck``
    Bending stress in the body's horizontal sections between the fingertip and the clamp line
    (the neck under the mounting plate), beyond the cantilever deflection estimate: the gripper's
    maximum grip force acts along the closing axis at the fingertip centre, and half the heaviest
    part's weight (g = 9.81 m/s^2) acts downward there (each finger carries half by friction). At
    each section height z (sliced from the mesh, its real shape, holes and steps included) the
    moment about the section's centroidal y axis is ``M = F (z - z_c) + W |x_c - x_bar|``; the
    stress is ``Kt (M c / I + W / A)`` with ``c`` the farthest fibre along x and ``Kt = 2.0`` the
    stress concentration of a sharp re-entrant shoulder (Peterson, shoulder fillet r/d ~ 0.05),
    taken at every section (conservative). It is held against the material's across-layer
    tensile strength divided by ``PrintRules.safety_factor`` (2.0).

Units: mm, kg, N, MPa (N/mm^2). Frames: the finger mesh in the gripper frame (z up, closing
axis x), as :func:`gafd.export.write_design` writes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import shapely.affinity
import trimesh

from gafd.config import Material
from gafd.errors import ConfigError
from gafd.raycast import mesh_scene

__all__ = ["PrintRules", "check_design", "check_finger", "overhang", "print_check_markdown", "section_stress", "wall_thickness"]

G_MM_S2 = 9810.0  # standard gravity, mm/s^2 (kg mm/s^2 = 1e-3 N)
_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


@dataclass(frozen=True)
class PrintRules:
    """The tolerances of the print checks (the material gives the rules themselves).

    Attributes:
        thin_area_mm2: total face area thinner than the wall rule that still passes, mm^2.
        edge_angle_deg: an inward ray that meets a face making a corner at least this wide with
            its own (the angle between the two faces inside the material) has crossed an edge,
            not a wall, deg.
        overhang_area_mm2: unsupported overhang area that still passes, mm^2.
        plate_tol_mm: faces within this of the lowest point, facing down, lie on the build plate, mm.
        stress_concentration: Kt applied to the section stress.
        safety_factor: the allowed stress is the tensile strength divided by this.
        n_sections: section heights between the fingertip centre and the clamp line.
        default_min_wall_mm, default_max_overhang_deg, default_strength_MPa: used for a finger
            material that gives none (PLA's figures).
    """

    thin_area_mm2: float = 1.0
    edge_angle_deg: float = 60.0
    overhang_area_mm2: float = 1.0
    plate_tol_mm: float = 0.05
    stress_concentration: float = 2.0
    safety_factor: float = 2.0
    n_sections: int = 24
    default_min_wall_mm: float = 0.8
    default_max_overhang_deg: float = 45.0
    default_strength_MPa: float = 35.0


def _xyz(p: np.ndarray) -> list[float]:
    return [round(float(v), 3) for v in p]


def wall_thickness(mesh: trimesh.Trimesh, min_wall_mm: float, *, thin_area_mm2: float = 1.0,
                   edge_angle_deg: float = 60.0, kept_faces: np.ndarray | None = None) -> dict:
    """Local wall thickness of a closed mesh by inward rays from every face centroid.

    Args:
        mesh: a closed, outward-oriented mesh, mm.
        min_wall_mm: the thinnest wall that prints solid, mm.
        thin_area_mm2: total area thinner than ``min_wall_mm`` that still passes, mm^2.
        edge_angle_deg: a ray whose first face makes a corner at least this wide with the face it
            starts on (inside the material; 180 minus the angle between the normals) crossed an
            edge: no wall measured there, deg.
        kept_faces: optional (n_faces,) bool, faces on the contact patches the parts need (the
            generator leaves them as they are): their thin area is reported as ``kept_mm2``.

    Returns:
        ``ok``, ``min_mm`` (thinnest wall over faces of at least 0.01 mm^2; None when no ray hit),
        ``at_mm`` (that face's centroid), ``rule_mm``, ``thin_area_mm2`` (area of the faces
        thinner than the rule), ``short_by_mm`` (rule minus the thinnest wall, when it fails),
        ``thin_bounds_mm`` (box of the thin faces' centroids, when any), ``edge_area_mm2`` (area
        of the faces whose short ray crossed an edge, not counted as thin).
    """
    if not (math.isfinite(min_wall_mm) and min_wall_mm > 0):
        raise ConfigError(f"wall_thickness: min_wall_mm must be a finite number > 0, got {min_wall_mm!r}")
    if not (math.isfinite(edge_angle_deg) and 0 < edge_angle_deg <= 180):
        raise ConfigError(f"wall_thickness: edge_angle_deg must be in (0, 180], got {edge_angle_deg!r}")
    n = np.asarray(mesh.face_normals, dtype=np.float64)
    c = np.asarray(mesh.triangles_center, dtype=np.float64)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    eps = 1e-4 * max(float(mesh.scale), 1.0)
    origins = c - n * eps
    ray, tri, loc = mesh_scene(mesh).first_hits(origins, -n)
    t = np.full(len(c), np.inf)
    t[ray] = np.linalg.norm(loc - origins[ray], axis=1) + eps
    # the corner between the two faces inside the material is 180 deg minus the angle between
    # their normals: at least edge_angle_deg means the ray crossed an edge, not a wall
    corner_ok = np.einsum("ij,ij->i", n[ray], n[np.asarray(tri, dtype=np.int64)]) < -math.cos(math.radians(edge_angle_deg)) + 1e-12
    edge = np.zeros(len(c), dtype=bool)
    edge[ray[~corner_ok]] = True
    short_edge = edge & (t < min_wall_mm)
    t[edge] = np.inf
    thin = t < min_wall_mm
    out: dict = {"rule_mm": float(min_wall_mm), "thin_area_mm2": round(float(area[thin].sum()), 3),
                 "edge_area_mm2": round(float(area[short_edge].sum()), 3)}
    big = np.isfinite(t) & (area >= 0.01)
    if not big.any():
        big = np.isfinite(t)
    if big.any():
        i = int(np.flatnonzero(big)[np.argmin(t[big])])
        out["min_mm"], out["at_mm"] = round(float(t[i]), 3), _xyz(c[i])
    else:
        out["min_mm"], out["at_mm"] = None, None
    out["ok"] = bool(out["thin_area_mm2"] <= thin_area_mm2)
    if thin.any():
        out["thin_bounds_mm"] = [_xyz(c[thin].min(axis=0)), _xyz(c[thin].max(axis=0))]
    if not out["ok"] and out["min_mm"] is not None:
        out["short_by_mm"] = round(min_wall_mm - out["min_mm"], 3)
    if kept_faces is not None:
        out["kept_mm2"] = round(float(area[thin & np.asarray(kept_faces, dtype=bool)].sum()), 3)
    return out


def overhang(mesh: trimesh.Trimesh, max_overhang_deg: float, *, overhang_area_mm2: float = 1.0,
             plate_tol_mm: float = 0.05, kept_faces: np.ndarray | None = None) -> dict:
    """Unsupported overhangs of the best of the six axis build orientations.

    Args:
        mesh: the part, mm.
        max_overhang_deg: steepest slope from the vertical that prints without support, deg.
        overhang_area_mm2: unsupported area that still passes, mm^2.
        plate_tol_mm: downward faces within this of the lowest point lie on the build plate, mm.
        kept_faces: optional (n_faces,) bool, faces on the contact patches the parts need: their
            unsupported area in the suggested orientation is reported as ``kept_mm2``.

    Returns:
        ``ok``, ``build_up`` (the gripper-frame axis that points up in the suggested orientation,
        e.g. ``"+x"``), ``area_mm2`` (unsupported area there), ``rule_deg``, ``by_orientation``
        (axis -> unsupported area, mm^2), ``at_mm`` (area-weighted centroid of the unsupported
        faces), ``bounds_mm`` (their box) and ``worst_deg`` (the steepest of them, deg from the
        vertical; 90 is a ceiling) when there are any, ``excess_mm2`` when it fails.
    """
    if not (math.isfinite(max_overhang_deg) and 0 < max_overhang_deg < 90):
        raise ConfigError(f"overhang: max_overhang_deg must be in (0, 90), got {max_overhang_deg!r}")
    up = np.array(list(_AXES.values()), dtype=np.float64)  # (6, 3)
    n = np.asarray(mesh.face_normals, dtype=np.float64)
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    tri = np.asarray(mesh.triangles, dtype=np.float64)  # (f, 3, 3)
    h = np.einsum("fvk,ak->afv", tri, up)  # (6, f, 3) heights of each vertex
    low = h.min(axis=(1, 2))  # (6,)
    down = -(n @ up.T).T  # (6, f): sine of the downward slope from the vertical
    needs = down > math.sin(math.radians(max_overhang_deg)) + 1e-9
    on_plate = (h.max(axis=2) <= low[:, None] + plate_tol_mm) & (down > 0.999)
    unsupported = needs & ~on_plate
    areas = unsupported.astype(np.float64) @ area  # (6,)
    height = h.max(axis=(1, 2)) - low
    k = int(np.lexsort((height, np.round(areas, 6)))[0])
    names = list(_AXES)
    out: dict = {
        "build_up": names[k], "area_mm2": round(float(areas[k]), 3), "rule_deg": float(max_overhang_deg),
        "by_orientation": {nm: round(float(a), 3) for nm, a in zip(names, areas)},
    }
    m = unsupported[k]
    if m.any():
        out["worst_deg"] = round(math.degrees(math.asin(min(float(down[k][m].max()), 1.0))), 2)
        c = np.asarray(mesh.triangles_center)[m]
        out["at_mm"] = _xyz((c * area[m, None]).sum(axis=0) / max(area[m].sum(), 1e-12))
        out["bounds_mm"] = [_xyz(c.min(axis=0)), _xyz(c.max(axis=0))]
    out["ok"] = bool(areas[k] <= overhang_area_mm2)
    if not out["ok"]:
        out["excess_mm2"] = round(float(areas[k] - overhang_area_mm2), 3)
    if kept_faces is not None:
        out["kept_mm2"] = round(float(area[m & np.asarray(kept_faces, dtype=bool)].sum()), 3)
    return out


def _section_props(polys: Sequence) -> tuple[float, float, float, float, float] | None:
    """(area, x centroid, I about the centroidal y axis, x min, x max) of shapely polygons, mm units."""
    rings: list[tuple[np.ndarray, float]] = []
    for p in polys:
        rings.append((np.asarray(p.exterior.coords, dtype=np.float64), 1.0))
        rings += [(np.asarray(r.coords, dtype=np.float64), -1.0) for r in p.interiors]
    a = sx = sxx = 0.0
    xs = []
    for xy, sign in rings:
        x0, y0, x1, y1 = xy[:-1, 0], xy[:-1, 1], xy[1:, 0], xy[1:, 1]
        cr = x0 * y1 - x1 * y0
        ar = 0.5 * cr.sum()
        if ar == 0:
            continue
        f = sign * math.copysign(1.0, ar)  # outer rings add, holes subtract, whatever their winding
        a += f * ar
        sx += f * (cr * (x0 + x1)).sum() / 6.0
        sxx += f * (cr * (x0 * x0 + x0 * x1 + x1 * x1)).sum() / 12.0
        xs.append(xy[:, 0])
    if a <= 1e-9:
        return None
    xb = sx / a
    allx = np.concatenate(xs)
    return a, xb, sxx - a * xb * xb, float(allx.min()), float(allx.max())


def section_stress(mesh: trimesh.Trimesh, *, z_load_mm: float, x_load_mm: float, z_top_mm: float,
                   grip_force_N: float, weight_N: float, strength_MPa: float, rules: PrintRules = PrintRules()) -> dict:
    """Bending stress in the horizontal sections of a finger between its load point and clamp line.

    Args:
        mesh: the finger, gripper frame (z up, closing axis x), mm.
        z_load_mm, x_load_mm: where the grip force and the weight act (the fingertip centre), mm.
        z_top_mm: the clamp line (bottom of the mounting plate), mm; sections end just below it.
        grip_force_N: closing force along x, N.
        weight_N: the weight this finger carries, downward, N.
        strength_MPa: tensile strength of the printed material, MPa.
        rules: ``stress_concentration``, ``safety_factor``, ``n_sections``.

    Returns:
        ``ok``, ``max_MPa`` (the highest ``Kt`` stress), ``allowed_MPa``, ``at_z_mm`` (its section
        height), ``section`` there (``area_mm2``, ``I_mm4``, ``c_mm``, ``moment_Nmm``), ``Kt``,
        ``model`` (one line), ``over_by_MPa`` when it fails; ``ok`` None when no section is found.
    """
    allowed = strength_MPa / rules.safety_factor
    out: dict = {"allowed_MPa": round(allowed, 3), "Kt": rules.stress_concentration,
                 "model": "Kt (M c / I + W / A), M = F (z - z_c) + W |x_c - x_bar|, sections sliced from the mesh"}
    lo = z_load_mm + 0.05 * (z_top_mm - z_load_mm)
    hi = z_top_mm - 0.05
    if not hi > lo:
        out |= {"ok": None, "max_MPa": None, "why": "the clamp line is not above the fingertip centre"}
        return out
    heights = np.linspace(lo, hi, max(int(rules.n_sections), 2))
    paths = mesh.section_multiplane(plane_origin=[0.0, 0.0, 0.0], plane_normal=[0.0, 0.0, 1.0], heights=heights)
    best = None
    for z, path in zip(heights, paths):
        if path is None or len(path.polygons_full) == 0:
            continue
        to3 = np.asarray(path.metadata.get("to_3D", np.eye(4)))
        mat = [to3[0, 0], to3[0, 1], to3[1, 0], to3[1, 1], to3[0, 3], to3[1, 3]]
        polys = [shapely.affinity.affine_transform(p, mat) for p in path.polygons_full]
        props = _section_props(polys)
        if props is None:
            continue
        a, xb, inertia, xmin, xmax = props
        c = max(xmax - xb, xb - xmin)
        moment = grip_force_N * (z - z_load_mm) + weight_N * abs(x_load_mm - xb)
        sigma = rules.stress_concentration * (moment * c / max(inertia, 1e-12) + weight_N / a)
        if best is None or sigma > best[0]:
            best = (sigma, float(z), a, inertia, c, moment)
    if best is None:
        out |= {"ok": None, "max_MPa": None, "why": "no section of the body between the fingertip and the clamp line"}
        return out
    sigma, z, a, inertia, c, moment = best
    out |= {"ok": bool(sigma <= allowed), "max_MPa": round(sigma, 3), "at_z_mm": round(z, 3),
            "section": {"area_mm2": round(a, 3), "I_mm4": round(inertia, 3), "c_mm": round(c, 3), "moment_Nmm": round(moment, 3)},
            "safety_factor": rules.safety_factor}
    if sigma > allowed:
        out["over_by_MPa"] = round(sigma - allowed, 3)
    return out


def check_finger(mesh: trimesh.Trimesh, material: Material, *, jaw: int, z_load_mm: float, z_top_mm: float,
                 grip_force_N: float, weight_N: float, rules: PrintRules = PrintRules(),
                 kept_faces: np.ndarray | None = None) -> dict:
    """The wall, overhang and neck checks of one finger (see the module docstring).

    Args:
        mesh: the finger, gripper frame, mm.
        material: the finger material (its ``min_wall_mm``, ``max_overhang_deg``,
            ``tensile_strength_MPa``; ``rules``' defaults where it has none).
        jaw: -1 left (closes along +x), +1 right.
        z_load_mm: height of the fingertip centre, mm.
        z_top_mm: the clamp line, mm.
        grip_force_N: the gripper's maximum grip force, N.
        weight_N: the weight this finger carries, N.
        kept_faces: optional (n_faces,) bool, the faces on the contact patches the generator
            keeps (:meth:`gafd.body.Finger.kept_face_mask`): the wall and overhang results say how
            much of what fails lies there (``kept_mm2``).

    Returns:
        ``{"ok", "failed": [check names], "wall", "overhang", "neck"}``.
    """
    wall = wall_thickness(mesh, material.min_wall_mm or rules.default_min_wall_mm, thin_area_mm2=rules.thin_area_mm2,
                          edge_angle_deg=rules.edge_angle_deg, kept_faces=kept_faces)
    over = overhang(mesh, material.max_overhang_deg or rules.default_max_overhang_deg,
                    overhang_area_mm2=rules.overhang_area_mm2, plate_tol_mm=rules.plate_tol_mm, kept_faces=kept_faces)
    b = mesh.bounds
    x_load = float(b[1, 0] if jaw < 0 else b[0, 0])  # the face toward the part
    neck = section_stress(mesh, z_load_mm=z_load_mm, x_load_mm=x_load, z_top_mm=z_top_mm, grip_force_N=grip_force_N,
                          weight_N=weight_N, strength_MPa=material.tensile_strength_MPa or rules.default_strength_MPa, rules=rules)
    checks = {"wall": wall, "overhang": over, "neck": neck}
    failed = [k for k, v in checks.items() if v.get("ok") is False]
    return {"ok": not failed, "failed": failed, **checks}


def check_design(design, rules: PrintRules = PrintRules()) -> dict:
    """The print checks of a built :class:`gafd.pipeline.Design` (the ``print_check`` report block).

    Returns:
        ``{"ok", "rules", "payload": {...}, "fingers": {jaw: check_finger(...)}, "flags": [one line
        per failed check, saying where and by how much]}``; ``{}`` for a design without fingers.
    """
    from gafd.grasp_set import JAWS

    if not design.fingers:
        return {}
    prepared = design.prepared
    material = prepared.materials.material(prepared.config.finger_material)
    gripper = prepared.gripper
    heavy = max(design.parts.values(), key=lambda p: p.mass_kg, default=None)
    part_kg = float(heavy.mass_kg) if heavy is not None else 0.0
    fingers_kg = sum(float(f.mass_g) for f in design.fingers.values()) * 1e-3
    total = part_kg + fingers_kg
    payload = {"ok": bool(total <= gripper.payload_kg), "fingers_kg": round(fingers_kg, 4),
               "heaviest_part": heavy.name if heavy is not None else None, "part_kg": round(part_kg, 4),
               "total_kg": round(total, 4), "payload_kg": float(gripper.payload_kg),
               "margin_kg": round(float(gripper.payload_kg) - total, 4)}
    weight = 0.5 * part_kg * G_MM_S2 * 1e-3
    fingers: dict = {}
    for jaw, f in design.fingers.items():
        z_load = float(f.fingertip.center_yz[1]) if f.fingertip is not None else float(f.params.z_tip_top_mm)
        fingers[jaw] = check_finger(f.mesh, material, jaw=JAWS[jaw], z_load_mm=z_load, z_top_mm=float(f.params.z_mount_mm),
                                    grip_force_N=float(gripper.grip_force.max_N), weight_N=weight, rules=rules,
                                    kept_faces=f.kept_face_mask())
    flags = _flags(payload, fingers)
    return {"ok": not flags, "flags": flags, "payload": payload, "fingers": fingers,
            "rules": asdict(rules) | {"material": prepared.config.finger_material,
                                      "min_wall_mm": material.min_wall_mm or rules.default_min_wall_mm,
                                      "max_overhang_deg": material.max_overhang_deg or rules.default_max_overhang_deg,
                                      "tensile_strength_MPa": material.tensile_strength_MPa or rules.default_strength_MPa,
                                      "grip_force_N": float(gripper.grip_force.max_N)}}


def _flags(payload: Mapping, fingers: Mapping[str, Mapping]) -> list[str]:
    out = []
    if not payload["ok"]:
        out.append(f"payload: fingers {payload['fingers_kg']:.3f} kg + {payload['heaviest_part']} {payload['part_kg']:.3f} kg "
                   f"= {payload['total_kg']:.3f} kg > {payload['payload_kg']} kg, over by {-payload['margin_kg']:.3f} kg")
    for jaw, c in fingers.items():
        w, o, n = c["wall"], c["overhang"], c["neck"]
        if w["ok"] is False:
            out.append(f"{jaw} finger wall: {w['min_mm']:.2f} mm at {w['at_mm']} < {w['rule_mm']} mm, short by "
                       f"{w.get('short_by_mm', 0):.2f} mm ({w['thin_area_mm2']:.1f} mm^2 thinner than the rule"
                       f"{_kept(w)})")
        if o["ok"] is False:
            out.append(f"{jaw} finger overhang: {o['area_mm2']:.1f} mm^2 steeper than {o['rule_deg']:.0f} deg "
                       f"around {o.get('at_mm')} with {o['build_up']} up, {o['excess_mm2']:.1f} mm^2 over the "
                       f"allowance (print with support{_kept(o)})")
        if n.get("ok") is False:
            out.append(f"{jaw} finger neck: {n['max_MPa']:.1f} MPa at z {n['at_z_mm']:.1f} mm > {n['allowed_MPa']:.1f} MPa "
                       f"allowed, over by {n['over_by_MPa']:.1f} MPa")
    return out


def _kept(c: Mapping) -> str:
    """The flag's note on what the generator could not change: the part on the contact patches."""
    k = c.get("kept_mm2")
    if not k:
        return ""
    return f"; {k:.1f} mm^2 of it on the contact patches the parts need, which the generator keeps as they are"


def _cell(ok: object, text: str) -> str:
    return ("pass" if ok else "**FAIL**" if ok is False else "-") + f" {text}"


def print_check_markdown(block: Mapping) -> str:
    """The print-check table of ``report.md`` from a :func:`check_design` block ('' when empty)."""
    if not block:
        return ""
    r = block.get("rules", {})
    p = block["payload"]
    lines = ["## Print checks", "",
             f"Material {r.get('material')}: walls >= {r.get('min_wall_mm')} mm, overhangs <= {r.get('max_overhang_deg')} deg "
             f"from the vertical, strength {r.get('tensile_strength_MPa')} MPa / {r.get('safety_factor')}; grip force "
             f"{r.get('grip_force_N')} N.", "",
             "| finger | min wall mm | overhang mm^2 (build up, steepest) | neck stress MPa (allowed) |", "|---|---|---|---|"]
    for jaw, c in block["fingers"].items():
        w, o, n = c["wall"], c["overhang"], c["neck"]
        worst = f", {o['worst_deg']:.0f} deg" if o.get("worst_deg") is not None else ""
        over = f"{o['area_mm2']:.1f} ({o['build_up']} up{worst})"
        neck = f"{n.get('max_MPa')} ({n.get('allowed_MPa')})"
        lines.append(f"| {jaw} | {_cell(w['ok'], str(w.get('min_mm')))} | {_cell(o['ok'], over)} | {_cell(n.get('ok'), neck)} |")
    lines += ["", f"Payload: {_cell(p['ok'], '')}fingers {p['fingers_kg']:.3f} kg + heaviest part {p['part_kg']:.3f} kg = "
              f"{p['total_kg']:.3f} kg of {p['payload_kg']} kg.", ""]
    if block.get("flags"):
        lines += ["Flagged:", ""] + [f"- {f}" for f in block["flags"]] + [""]
    return "\n".join(lines) + "\n"
