"""``gafd validate DIR``: the MuJoCo pick test of a design folder written by ``gafd design``.

The folder holds ``finger_left.stl`` / ``finger_right.stl`` (gripper frame of the main part's
grasp, at the design position, mm) and ``report.json``. Per part, the report gives its ``grasp``
(``center``, ``axis``: the gripper frame), ``contact.left/right.advance_mm`` (jaw displacement
along ``u = -jaw x`` from the design position: to grip that part the left finger moves by
``+advance_left`` along x and the right finger by ``-advance_right``), ``mass_kg``, ``mu`` and
``source`` (``{"shape": {"kind", "params"}}`` or ``{"file", "units"}``, plus ``material`` and
``pose``), and the report names the ``gripper``. Every part is rebuilt from its source, checked
against the report (mass, grasp contacts on its surface), and picked with the folder's fingers
(:mod:`gafd.sim`): each finger is decomposed once, finely only where the design's parts reach,
and shifted to each part's grasp.

:func:`validate_folder` writes a ``sim`` block into each part of ``report.json`` (atomically:
temporary file in the folder, then ``os.replace``; every other key is kept) and, with
``render``, PNG frames under ``sim_<part>/``.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gafd.io import json_safe, write_json_atomic
from gafd.errors import GafdError

__all__ = ["folder_setups", "validate_folder"]

_JAWS = (("left", -1), ("right", 1))


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._")
    return s or "part"


def _gripper_frame(grasp: dict) -> np.ndarray:
    """Gripper -> world transform of a report grasp (as :meth:`gafd.grasp_set.GraspSet.gripper_frame`)."""
    x = np.asarray(grasp["axis"], dtype=float).copy()
    x[2] = 0.0
    n = float(np.linalg.norm(x))
    if n < 1e-9:
        raise GafdError("report.json: a grasp axis is vertical; a top grasp needs a horizontal closing axis")
    x /= n
    z = np.array([0.0, 0.0, 1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, np.asarray(grasp["center"], dtype=float)
    return T


def _load_finger(path: Path) -> trimesh.Trimesh:
    if not path.is_file():
        raise GafdError(f"{path} not found: validate needs the finger STL files written by gafd design")
    mesh = trimesh.load(path, force="mesh")
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise GafdError(f"{path}: not a triangle mesh")
    if not mesh.is_volume:
        mesh.merge_vertices()
        trimesh.repair.fix_normals(mesh)
    if not mesh.is_volume:
        raise GafdError(f"{path}: the finger mesh is not a closed volume; it cannot be simulated")
    return mesh


def _resolve(file: str, folder: Path) -> Path:
    p = Path(file).expanduser()
    if p.is_absolute() and p.is_file():
        return p
    for base in (folder, Path.cwd()):
        q = (base / p).resolve()
        if q.is_file():
            return q
    raise GafdError(f"part file {file!r} (from report.json source) not found, as given or relative to {folder}")


def _rebuild_part(entry: dict, folder: Path, materials) -> tuple[trimesh.Trimesh, float]:
    """(posed mesh in the world frame, mass kg) of a report part, from its ``source``."""
    from gafd import shapes
    from gafd.workpiece import load_mesh, make_part

    name = entry.get("name", "?")
    src = entry.get("source")
    if not isinstance(src, dict) or not ({"shape", "file"} & set(src)):
        raise GafdError(
            f"report.json part {name!r} has no 'source' (shape or file, units, material, pose): "
            "the folder was written by an older gafd; design it again"
        )
    if "shape" in src:
        shape = src["shape"]
        mesh = shapes.make_shape(shape["kind"], **dict(shape.get("params", {})))
    else:
        mesh = load_mesh(_resolve(src["file"], folder), units=src.get("units", "mm"), allow_multiple_bodies=bool(src.get("allow_multiple_bodies", False)))
    pose = src.get("pose", 0)
    pose = int(pose) if isinstance(pose, (int, np.integer)) else np.asarray(pose, dtype=float)
    part = make_part(mesh, name=name, material=src.get("material", "aluminium"), materials=materials, pose=pose)
    return part.mesh, float(part.mass_kg)


def folder_setups(folder: Path | str, *, contact_margin_mm: float = 4.0) -> dict[str, Any]:
    """The :class:`gafd.sim.PickSetup` of every part of a design folder.

    Returns:
        part name -> PickSetup (parts in report order).

    Raises:
        GafdError: missing files or fields, a part that cannot be rebuilt, or a rebuilt part that
            does not match the report (mass off by more than 0.5 %, or a grasp contact farther
            than 0.5 mm from its surface).
    """
    from gafd.config import load_gripper, load_materials
    from gafd.sim import FingerCollision, PickSetup, contact_zone

    folder = Path(folder)
    rpath = folder / "report.json"
    if not rpath.is_file():
        raise GafdError(f"{rpath} not found: pass a folder written by gafd design")
    report = json.loads(rpath.read_text())
    if not report.get("feasible", True) and not report.get("fingers"):
        raise GafdError(f"{folder}: the design is infeasible and has no fingers to validate")
    gripper = load_gripper(report.get("gripper", "yumi_smart_gripper"))
    materials = load_materials()
    fingers = {jaw: _load_finger(folder / f"finger_{jaw}.stl") for jaw, _ in _JAWS}
    body = (report.get("fingers", {}).get("left", {}) or {}).get("body_params", {}) or {}
    open_clearance = float(body.get("open_clearance_mm", 3.0))

    parts: list[dict] = []
    for entry in report.get("parts", []):
        name = entry.get("name", "?")
        if "grasp" not in entry or "contact" not in entry:
            raise GafdError(f"report.json part {name!r} has no grasp/contact: nothing to simulate")
        mesh, mass = _rebuild_part(entry, folder, materials)
        rep_mass = float(entry.get("mass_kg", mass))
        if abs(mass - rep_mass) > 5e-3 * rep_mass:
            raise GafdError(
                f"{name}: the part rebuilt from its source weighs {mass:.5f} kg, the report says "
                f"{rep_mass:.5f} kg: the source does not match the design"
            )
        T = _gripper_frame(entry["grasp"])
        contacts = np.asarray(entry["grasp"].get("contacts", []), dtype=float).reshape(-1, 3)
        if len(contacts):
            _, dist, _ = trimesh.proximity.closest_point(mesh, contacts)
            if float(np.max(dist)) > 0.5:
                raise GafdError(
                    f"{name}: the report's grasp contacts lie up to {float(np.max(dist)):.2f} mm from "
                    "the rebuilt part's surface: the source (shape, units or pose) does not match"
                )
        part_g = mesh.copy()
        part_g.apply_transform(np.linalg.inv(T))
        adv = {jaw: float(entry["contact"][jaw]["advance_mm"]) for jaw, _ in _JAWS}
        if not all(math.isfinite(a) for a in adv.values()):
            raise GafdError(f"{name}: a fingertip does not reach the part (advance is not finite)")
        parts.append({"name": name, "mesh": mesh, "mass": mass, "T": T, "part_g": part_g,
                      "adv": adv, "mu": float(entry.get("mu", 0.5))})
    if not parts:
        raise GafdError(f"{rpath}: no parts")

    zones = {}
    for jaw, sgn in _JAWS:
        bounds = []
        for p in parts:
            b = p["part_g"].bounds.copy()
            b[:, 0] += sgn * p["adv"][jaw]  # into the finger's design frame
            bounds.append(b)
        zones[jaw] = contact_zone(sgn, bounds, contact_margin_mm)

    out = {}
    for p in parts:
        coll, placed = {}, {}
        for jaw, sgn in _JAWS:
            shift = -sgn * p["adv"][jaw]
            f = fingers[jaw].copy()
            f.apply_translation([shift, 0.0, 0.0])
            placed[jaw] = f
            coll[jaw] = FingerCollision(fingers[jaw], sgn, shift, *zones[jaw])
        out[p["name"]] = PickSetup(
            part_mesh=p["mesh"], part_mass_kg=p["mass"],
            finger_left=placed["left"], finger_right=placed["right"], grasp_frame=p["T"],
            open_clearance_mm=open_clearance, grip_force_N=float(gripper.grip_force.default_N),
            stroke_mm=float(gripper.stroke_mm), friction=p["mu"], part_name=p["name"],
            collision_left=coll["left"], collision_right=coll["right"],
        )
    return out


def validate_folder(
    folder: Path | str,
    *,
    robustness_trials: int = 8,
    render: bool = True,
    seed: int = 0,
    protocol=None,
) -> dict[str, dict]:
    """Pick every part of a design folder in MuJoCo and record the outcome in its report.json.

    Args:
        folder: a folder written by ``gafd design``.
        robustness_trials: displaced-start trials per part (+-2 mm, +-5 deg yaw); 0 skips them.
        render: write PNG frames of each pick under ``folder/sim_<part>/``.
        seed: seed of the robustness trials.
        protocol: a :class:`gafd.sim.PickProtocol` (default: its defaults).

    Returns:
        part name -> the ``sim`` block: the :class:`gafd.sim.PickResult` fields (``success``,
        ``slip_mm``, ``rotation_deg``, ``holding_force_N``, ``approach_contact``, ``phases``,
        times...), ``geometry`` (collision pieces, build time) and, with robustness trials,
        ``robustness`` (``success_rate``, ``n_success``, ``trials``, ``trials_detail``...).
        Deterministic apart from the wall and build times.

    Raises:
        GafdError: the folder cannot be read or its parts rebuilt (see :func:`folder_setups`).
    """
    from gafd.sim import PickProtocol, pick_report

    folder = Path(folder)
    protocol = protocol or PickProtocol()
    setups = folder_setups(folder)
    results: dict[str, dict] = {}
    for name, setup in setups.items():
        rd = folder / f"sim_{_slug(name)}" if render else None
        d = pick_report(setup, protocol, render_dir=rd, robustness_trials=robustness_trials, seed=seed)
        if d.get("render"):
            d["render"]["files"] = [os.path.relpath(f, folder) for f in d["render"]["files"]]
        results[name] = d

    rpath = folder / "report.json"
    report = json.loads(rpath.read_text())  # re-read: keep whatever else changed meanwhile
    for entry in report.get("parts", []):
        if entry.get("name") in results:
            entry["sim"] = json_safe(results[entry["name"]])
    write_json_atomic(rpath, report)
    _append_markdown(folder / "report.md", results, render)
    return results


def _append_markdown(path: Path, results: dict[str, dict], render: bool) -> None:
    """Add (or replace) the "Simulated pick" section of report.md, atomically."""
    from gafd.io import write_bytes_atomic

    marker = "## Simulated pick (MuJoCo)"
    old = path.read_text() if path.exists() else ""
    old = old.split(marker)[0].rstrip() + "\n\n"
    lines = [marker, "", "| part | success | slip mm | rotation deg | holding force N | approach contact | robustness |", "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        rob = r.get("robustness", {})
        rate = f"{rob['n_success']}/{rob['trials']}" if rob else "-"
        lines.append(
            f"| {name} | {r['success']} | {r['slip_mm']:.2f} | {r['rotation_deg']:.1f} | {r['holding_force_N']:.1f} "
            f"| {r['approach_contact']} | {rate} |"
        )
    lines += ["", "Success: the part stays within 5 mm and 10 deg of its designed grasp pose relative to the fingers "
              "through lift, hold and shake; holding force: the ramped pull at slip; robustness: picks that succeed "
              "from displaced starts (up to 2 mm and 5 deg yaw).", ""]
    if render:
        for name in results:
            lines.append(f"![{name} after the shake](sim_{name}/after_shake.png)")
        lines.append("")
    write_bytes_atomic(path, (old + "\n".join(lines) + "\n").encode())
