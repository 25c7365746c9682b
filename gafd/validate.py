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
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gafd.errors import GafdError
from gafd.grasp_set import JAWS, gripper_frame
from gafd.io import file_slug, json_safe, write_json_atomic
from gafd.pick_setup import PickPart, pick_setups

__all__ = ["folder_setups", "read_report", "rewrite_report_html", "validate_folder"]


_MISSING = object()


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _is_vec3(v: Any) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v)


def _is_pose(v: Any) -> bool:
    if isinstance(v, int) and not isinstance(v, bool):
        return v >= 0
    return isinstance(v, list) and len(v) == 4 and all(
        isinstance(r, list) and len(r) == 4 and all(_is_number(x) for x in r) for r in v)


#: what each report.json value must be: (test, description for the message)
_KINDS: dict[str, tuple[Any, str]] = {
    "object": (lambda v: isinstance(v, dict), "a JSON object"),
    "list": (lambda v: isinstance(v, list), "a list"),
    "str": (lambda v: isinstance(v, str) and bool(v), "a non-empty string"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "number": (_is_number, "a finite number"),
    "number_or_null": (lambda v: v is None or _is_number(v), "a number or null"),
    "vec3": (_is_vec3, "a list of 3 numbers"),
    "points": (lambda v: isinstance(v, list) and all(_is_vec3(x) for x in v), "a list of [x, y, z] points"),
    "pose": (_is_pose, "a stable pose index (integer >= 0) or a 4x4 matrix"),
}


def _short(v: Any) -> str:
    text = json.dumps(v) if isinstance(v, (dict, list, str, int, float, bool, type(None))) else repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _field(obj: dict, key: str, where: str, rpath: Path, kind: str, default: Any = _MISSING) -> Any:
    """``obj[key]`` checked against ``kind`` (:data:`_KINDS`); ``default`` when absent (else an error).

    Raises:
        GafdError: the key is absent (without a default) or its value is of the wrong type; the
            message names the file and the key's place in it (``parts[0].grasp.axis``).
    """
    test, desc = _KINDS[kind]
    name = f"{where}.{key}" if where else key
    if key not in obj:
        if default is _MISSING:
            raise GafdError(f"{rpath}: '{name}' is missing ({desc} expected); pass a folder written by gafd design")
        return default
    value = obj[key]
    if not test(value):
        raise GafdError(f"{rpath}: '{name}' must be {desc}, got {_short(value)}")
    return value


def read_report(folder: Path | str) -> dict:
    """The ``report.json`` of a design folder, as a dict.

    Raises:
        GafdError: the file is missing, unreadable, empty, not JSON or not a JSON object.
    """
    rpath = Path(folder) / "report.json"
    try:
        text = rpath.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GafdError(f"{rpath} not found: pass a folder written by gafd design") from None
    except UnicodeDecodeError:
        raise GafdError(f"{rpath}: not a text file (expected the JSON report written by gafd design)") from None
    except OSError as e:
        raise GafdError(f"{rpath}: cannot be read ({e.strerror or e})") from None
    if not text.strip():
        raise GafdError(f"{rpath} is empty: the design folder is incomplete; design it again")
    try:
        report = json.loads(text)
    except json.JSONDecodeError as e:
        raise GafdError(f"{rpath}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})") from None
    except RecursionError:
        raise GafdError(f"{rpath}: nested too deeply to be a report of gafd design") from None
    if not isinstance(report, dict):
        raise GafdError(f"{rpath}: must hold a JSON object (the report of gafd design), found {type(report).__name__ if not isinstance(report, list) else 'a list'}")
    return report


def _gripper_frame(grasp: dict) -> np.ndarray:
    """Gripper -> world transform of a report grasp (:func:`gafd.grasp_set.gripper_frame`)."""
    try:
        return gripper_frame(grasp["axis"], grasp["center"])
    except GafdError as e:
        raise GafdError(f"report.json: {e}") from None


def _load_finger(path: Path) -> trimesh.Trimesh:
    if not path.is_file():
        raise GafdError(f"{path} not found: validate needs the finger STL files written by gafd design")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # a damaged file: trimesh's parsers raise many kinds
        raise GafdError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {e}); design the folder again") from None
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

    name = entry["name"]
    src = entry.get("source")
    if not isinstance(src, dict) or not ({"shape", "file"} & set(src)):
        raise GafdError(
            f"report.json part {name!r} has no 'source' (shape or file, units, material, pose): "
            "the folder was written by an older gafd; design it again"
        )
    rpath = folder / "report.json"
    where = f"parts[{name!r}].source"
    if "shape" in src:
        shape = _field(src, "shape", where, rpath, "object")
        kind = _field(shape, "kind", f"{where}.shape", rpath, "str")
        params = _field(shape, "params", f"{where}.shape", rpath, "object", {})
        mesh = shapes.make_shape(kind, **params)
    else:
        file = _field(src, "file", where, rpath, "str")
        mesh = load_mesh(
            _resolve(file, folder), units=_field(src, "units", where, rpath, "str", "mm"),
            allow_multiple_bodies=bool(_field(src, "allow_multiple_bodies", where, rpath, "bool", False)),
        )
    pose = _field(src, "pose", where, rpath, "pose", 0)
    pose = pose if isinstance(pose, int) else np.asarray(pose, dtype=float)
    material = _field(src, "material", where, rpath, "str", "aluminium")
    part = make_part(mesh, name=name, material=material, materials=materials, pose=pose)
    return part.mesh, float(part.mass_kg)


def _report_part(entry: Any, i: int, folder: Path, materials, seen: set[str]) -> PickPart:
    """Part ``i`` of a report rebuilt from its source and checked against the report (its name
    added to ``seen``, the names of the parts before it).

    Raises:
        GafdError: a name used twice, a missing or mistyped field, a part that cannot be rebuilt,
            a mass off by more than 0.5 %, a grasp contact farther than 0.5 mm from the surface,
            or an advance that is not finite.
    """
    rpath = folder / "report.json"
    if not isinstance(entry, dict):
        raise GafdError(f"{rpath}: 'parts[{i}]' must be a JSON object, got {_short(entry)}")
    name = _field(entry, "name", f"parts[{i}]", rpath, "str")
    if name in seen:
        raise GafdError(f"{rpath}: two parts are named {name!r}; part names must be unique")
    seen.add(name)
    where = f"parts[{name!r}]"
    if "grasp" not in entry or "contact" not in entry:
        raise GafdError(f"report.json part {name!r} has no grasp/contact: nothing to simulate")
    grasp = _field(entry, "grasp", where, rpath, "object")
    _field(grasp, "center", f"{where}.grasp", rpath, "vec3")
    _field(grasp, "axis", f"{where}.grasp", rpath, "vec3")
    contact = _field(entry, "contact", where, rpath, "object")
    adv = {}
    for jaw in JAWS:
        c = _field(contact, jaw, f"{where}.contact", rpath, "object")
        a = _field(c, "advance_mm", f"{where}.contact.{jaw}", rpath, "number_or_null")
        adv[jaw] = float("nan") if a is None else float(a)
    rep_mass = _field(entry, "mass_kg", where, rpath, "number", None)
    mu = float(_field(entry, "mu", where, rpath, "number", 0.5))
    contacts = np.asarray(_field(grasp, "contacts", f"{where}.grasp", rpath, "points", []), dtype=float).reshape(-1, 3)
    mesh, mass = _rebuild_part(entry, folder, materials)
    rep_mass = mass if rep_mass is None else float(rep_mass)
    if abs(mass - rep_mass) > 5e-3 * rep_mass:
        raise GafdError(
            f"{name}: the part rebuilt from its source weighs {mass:.5f} kg, the report says "
            f"{rep_mass:.5f} kg: the source does not match the design"
        )
    T = _gripper_frame(grasp)
    if len(contacts):
        _, dist, _ = trimesh.proximity.closest_point(mesh, contacts)
        if float(np.max(dist)) > 0.5:
            raise GafdError(
                f"{name}: the report's grasp contacts lie up to {float(np.max(dist)):.2f} mm from "
                "the rebuilt part's surface: the source (shape, units or pose) does not match"
            )
    part_g = mesh.copy()
    part_g.apply_transform(np.linalg.inv(T))
    if not all(math.isfinite(a) for a in adv.values()):
        raise GafdError(f"{name}: a fingertip does not reach the part (advance is not finite)")
    internal = bool(_field(grasp, "internal", f"{where}.grasp", rpath, "bool", False))
    return PickPart(name=name, mesh=mesh, mass_kg=mass, grasp_frame=T, mesh_gripper=part_g, advance_mm=adv, friction=mu,
                    internal=internal)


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

    folder = Path(folder)
    rpath = folder / "report.json"
    report = read_report(folder)
    feasible = _field(report, "feasible", "", rpath, "bool", True)
    finger_info = _field(report, "fingers", "", rpath, "object", {})
    missing = _field(report, "missing_fingers", "", rpath, "object", {})
    if missing:
        why = "; ".join(f"{jaw}: {reason}" for jaw, reason in missing.items())
        raise GafdError(f"{folder}: the design has no {' and no '.join(map(str, missing))} finger ({why}); nothing to validate")
    if not feasible and not finger_info:
        raise GafdError(f"{folder}: the design is infeasible and has no fingers to validate")
    entries = _field(report, "parts", "", rpath, "list")
    gripper = load_gripper(_field(report, "gripper", "", rpath, "str", "yumi_smart_gripper"))
    materials = load_materials()
    left_info = _field(finger_info, "left", "fingers", rpath, "object", {})
    body = _field(left_info, "body_params", "fingers.left", rpath, "object", {})
    open_clearance = float(_field(body, "open_clearance_mm", "fingers.left.body_params", rpath, "number", 3.0))
    fingers = {jaw: _load_finger(folder / f"finger_{jaw}.stl") for jaw in JAWS}

    seen: set[str] = set()
    parts = [_report_part(entry, i, folder, materials, seen) for i, entry in enumerate(entries)]
    if not parts:
        raise GafdError(f"{rpath}: no parts")

    return pick_setups(
        fingers, parts, open_clearance_mm=open_clearance, grip_force_N=float(gripper.grip_force.default_N),
        stroke_mm=float(gripper.stroke_mm), contact_margin_mm=contact_margin_mm,
        open_force_N=float(gripper.open_force.default_N),
    )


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
        rd = folder / f"sim_{file_slug(name)}" if render else None
        d = pick_report(setup, protocol, render_dir=rd, robustness_trials=robustness_trials, seed=seed)
        if d.get("render"):
            d["render"]["files"] = [os.path.relpath(f, folder) for f in d["render"]["files"]]
        results[name] = d

    rpath = folder / "report.json"
    report = read_report(folder)  # re-read: keep whatever else changed meanwhile
    for entry in _field(report, "parts", "", rpath, "list"):
        if isinstance(entry, dict) and entry.get("name") in results:
            entry["sim"] = json_safe(results[entry["name"]])
    write_json_atomic(rpath, report)
    _append_markdown(folder / "report.md", results, render)
    rewrite_report_html(folder, report)
    return results


def rewrite_report_html(folder: Path | str, report: dict) -> Path | None:
    """Write ``report.html`` of a design folder anew from ``report`` (with its pick results).

    The 3D scene is the one embedded in the folder's ``report.html`` (written by ``gafd design``);
    a folder without one gets the fingers alone (``finger_*.stl``). The pictures are the report's
    and each part's ``after_shake.png``. Returns the page, or None for a folder without fingers.
    """
    from gafd.html_report import FINGER_COLORS, embedded_scene, write_report_html

    folder = Path(folder)
    page = folder / "report.html"
    emb = embedded_scene(page) if page.is_file() else None
    if emb is None:
        stls = {jaw: folder / f"finger_{jaw}.stl" for jaw in JAWS if (folder / f"finger_{jaw}.stl").is_file()}
        if not stls:
            return None
        scene = trimesh.Scene()
        for jaw, f in stls.items():
            scene.add_geometry(_load_finger(f), node_name=f"finger_{jaw}", geom_name=f"finger_{jaw}")
        emb = (scene.export(file_type="glb"),
               {"parts": [], "fingers": {j: FINGER_COLORS[j] for j in stls}, "open_dx_mm": {j: 0.0 for j in stls}})
    pics = [folder / str(p) for p in report.get("pictures", []) or [] if isinstance(p, str)]
    for entry in report.get("parts", []) or []:
        files = ((entry.get("sim") or {}).get("render") or {}).get("files", []) if isinstance(entry, dict) else []
        pics += [folder / f for f in files if isinstance(f, str) and f.endswith("after_shake.png")]
    pics = [p for p in pics if p.resolve().parent.is_relative_to(folder.resolve())]
    return write_report_html(page, report, glb=emb[0], meta=emb[1], pictures=pics)


def _append_markdown(path: Path, results: dict[str, dict], render: bool) -> None:
    """Add (or replace) the "Simulated pick" section of report.md, atomically."""
    from gafd.io import write_bytes_atomic

    marker = "## Simulated pick (MuJoCo)"
    old = path.read_text(errors="replace") if path.is_file() else ""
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
            lines.append(f"![{name} after the shake](sim_{file_slug(name)}/after_shake.png)")
        lines.append("")
    write_bytes_atomic(path, (old + "\n".join(lines) + "\n").encode())
