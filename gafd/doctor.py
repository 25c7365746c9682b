"""``gafd doctor PART``: why one part is easy or hard to grip with a gripper, in lines a user can act on.

:func:`diagnose` runs the data arrangement and the grasp stage of the part (cached like every
job), then the paper's loop on the one-part design, and gathers: the size against the stroke
(fits or not, by how many mm), the mass against the payload, the stable poses and the one used,
the contact model, the feasible grasp sets and the best epsilon, whether a finger body can be
built (and what blocks it), and the internal-grasp options the grasp stage reports.
:func:`doctor_lines` turns that into the few lines the command prints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gafd.design_config import DesignConfig, PartSpec
from gafd.grasp_set import GraspSet
from gafd.pipeline import Preparer, default_preparer, prepare
from gafd.workpiece import horizontal_widths, stable_poses

__all__ = ["MAX_POSES_SHOWN", "diagnose", "doctor_lines"]

#: the most likely stable poses whose probability and width the doctor reports
MAX_POSES_SHOWN = 8


def diagnose(
    path: str | Path,
    *,
    units: str = "mm",
    pose: int = 0,
    gripper: str | None = None,
    part_material: str | None = None,
    finger_material: str | None = None,
    allow_multiple_bodies: bool = False,
    preparer: Preparer | None = None,
) -> dict[str, Any]:
    """Everything :func:`doctor_lines` prints about one part, as a JSON-ready dict.

    Args:
        path: the part's mesh file.
        units: the unit the file is stored in.
        pose: stable pose index (most likely first).
        gripper, part_material, finger_material: names (default: the project's defaults).
        allow_multiple_bodies: hold a file of separate bodies as one rigid part.
        preparer: the stage 1-2 cache (default :func:`gafd.pipeline.default_preparer`).

    Returns:
        ``part``, ``size``, ``stroke``, ``mass``, ``poses``, ``contact``, ``grasp_sets``,
        ``body``, ``internal`` blocks (lengths in mm, masses in kg).

    Raises:
        GafdError: a file that cannot be read, an unknown gripper or material, a pose out of range.
    """
    from gafd.loop import paper_loop

    name = Path(path).stem or "part"
    spec_kw: dict[str, Any] = {"name": name, "file": str(Path(path).resolve()), "units": units, "pose": pose,
                               "allow_multiple_bodies": allow_multiple_bodies}
    if part_material:
        spec_kw["material"] = part_material
    cfg_kw: dict[str, Any] = {"name": f"doctor_{name}", "parts": [PartSpec(**spec_kw)]}
    if gripper:
        cfg_kw["gripper"] = gripper
    if finger_material:
        cfg_kw["finger_material"] = finger_material
    cfg = DesignConfig(**cfg_kw)
    preparer = preparer or default_preparer()
    prepared = prepare(cfg, preparer=preparer)
    pp = prepared.parts[name]
    part, ranking, g = pp.part, pp.ranking, prepared.gripper
    clearance = cfg.grasp.clearance_mm

    ext = np.ptp(part.mesh.vertices, axis=0)
    widths = horizontal_widths(part.mesh.convex_hull.vertices)
    narrow = float(widths.min())
    need = narrow + 2 * clearance
    spare = g.max_opening_mm - need
    raw = preparer.mesh(cfg.parts[0])
    transforms, probs = stable_poses(raw)
    # the narrowest width in each of the most likely poses (which poses would fit the stroke)
    hv = np.asarray(raw.convex_hull.vertices)
    shown = transforms[:MAX_POSES_SHOWN]
    pose_widths = [float(horizontal_widths(hv @ T[:3, :3].T).min()) for T in shown]
    fitting = [i for i, w in enumerate(pose_widths) if w + 2 * clearance <= g.max_opening_mm + 1e-9]

    res = paper_loop(prepared, max_attempts=cfg.loop.max_attempts)
    body: dict[str, Any] = {
        "feasible": res.feasible, "designs_evaluated": res.designs_evaluated, "stopped": res.stopped,
        "grasp_set": res.final.choices[name] + 1 if res.feasible else None,
        "reasons": [] if res.feasible else list(res.attempts[0].reasons),
        "attempts": [a.to_dict() for a in res.attempts],
    }
    if res.feasible:
        fingers = res.design.fingers
        body["finger_length_mm"] = {jaw: float(f.to_dict().get("finger_length_mm", float("nan"))) for jaw, f in fingers.items()}

    internal = [i for i, gs in enumerate(ranking.grasps) if getattr(gs, "internal", False)]
    return {
        "part": {"name": name, "file": str(path), "units": units, "material": part.material, "notes": part.notes},
        "gripper": g.name,
        "finger_material": cfg.finger_material,
        "size": {"extents_mm": [float(x) for x in ext], "narrowest_width_mm": narrow, "widest_width_mm": float(widths.max())},
        "stroke": {
            "fits": bool(spare >= -1e-9), "opening_needed_mm": need, "clearance_per_side_mm": clearance,
            "max_opening_mm": float(g.max_opening_mm), "stroke_mm": float(g.stroke_mm),
            "spare_mm": float(spare) if spare >= 0 else 0.0, "short_by_mm": float(-spare) if spare < 0 else 0.0,
        },
        "mass": {"mass_kg": float(part.mass_kg), "payload_kg": float(g.payload_kg), "fits": bool(part.mass_kg <= g.payload_kg),
                 "fraction_of_payload": float(part.mass_kg / g.payload_kg)},
        "poses": {"used": int(pose), "n": int(len(probs)), "probabilities": [float(p) for p in probs[:MAX_POSES_SHOWN]],
                  "probability_used": float(probs[pose]), "narrowest_width_mm": pose_widths, "fit_the_stroke": fitting},
        "contact": {"model": ranking.contact.model, "mu": float(ranking.contact.mu), "k": int(ranking.contact.k),
                    "closure": ranking.contact.closure},
        "grasp_sets": {"n_candidates": int(ranking.n_candidates), "n_feasible": int(ranking.n_feasible),
                       "n_ranked": len(ranking.grasps), "best_epsilon": float(ranking.grasps[0].epsilon) if ranking.grasps else None,
                       "reasons": dict(ranking.reasons), "removed": {k: int(v) for k, v in ranking.removed.items()}},
        "body": body,
        # internal grasps (issue 13, item 2): offered where the grasp stage flags a grasp set ``internal``
        "internal": {"offered": bool(internal), "ranks": internal, "supported": "internal" in getattr(GraspSet, "__dataclass_fields__", {})},
    }


def doctor_lines(d: dict[str, Any]) -> list[str]:
    """The few lines ``gafd doctor`` prints for a :func:`diagnose` result."""
    p, s, st, m, po, c, gs, b = (d[k] for k in ("part", "size", "stroke", "mass", "poses", "contact", "grasp_sets", "body"))
    ex = s["extents_mm"]
    out = [f"{p['name']}: {ex[0]:.1f} x {ex[1]:.1f} x {ex[2]:.1f} mm in pose {po['used']}, {p['material']}, "
           f"with the {d['gripper']} and {d['finger_material']} fingers"]
    if st["fits"]:
        out.append(f"  stroke: fits: narrowest width {s['narrowest_width_mm']:.1f} mm + 2 x {st['clearance_per_side_mm']:g} mm clearance "
                   f"= {st['opening_needed_mm']:.1f} mm <= max opening {st['max_opening_mm']:.1f} mm ({st['spare_mm']:.1f} mm to spare)")
    else:
        out.append(f"  stroke: TOO WIDE by {st['short_by_mm']:.1f} mm: narrowest width {s['narrowest_width_mm']:.1f} mm + 2 x "
                   f"{st['clearance_per_side_mm']:g} mm clearance = {st['opening_needed_mm']:.1f} mm > max opening {st['max_opening_mm']:.1f} mm; "
                   f"needs {st['short_by_mm']:.1f} mm more stroke or a grasp from inside"
                   + (f"; pose(s) {po['fit_the_stroke']} fit the stroke (--pose)" if po["fit_the_stroke"] else
                      f"; none of the {len(po['narrowest_width_mm'])} most likely poses fits"))
    verdict = "ok" if m["fits"] else f"TOO HEAVY by {m['mass_kg'] - m['payload_kg']:.3f} kg"
    out.append(f"  mass: {m['mass_kg']:.3f} kg vs payload {m['payload_kg']:g} kg: {verdict} ({100 * m['fraction_of_payload']:.0f} % of the payload)")
    probs = ", ".join(f"{i}: {q:.3g}" for i, q in enumerate(po["probabilities"])) + (", ..." if po["n"] > len(po["probabilities"]) else "")
    out.append(f"  poses: using pose {po['used']} of {po['n']} stable poses (probability {po['probability_used']:.3g}; most likely {probs})")
    out.append(f"  contact: {c['model']} fingers (mu {c['mu']:g}, {c['k']} contacts per grasp set, {c['closure']} closure)")
    if gs["n_ranked"]:
        out.append(f"  grasp sets: {gs['n_feasible']} feasible of {gs['n_candidates']} candidates, {gs['n_ranked']} ranked, "
                   f"best epsilon {gs['best_epsilon']:.4f}")
    else:
        out.append(f"  grasp sets: none feasible of {gs['n_candidates']} candidates")
        out += [f"    - {why}" for why in gs["reasons"].values()]
    if b["feasible"]:
        lengths = "/".join(f"{v:.1f}" for v in b.get("finger_length_mm", {}).values())
        where = "the best grasp set" if b["grasp_set"] == 1 else f"grasp set #{b['grasp_set']} (the paper's loop tried {b['designs_evaluated']})"
        out.append(f"  body: a finger pair can be built on {where}" + (f", finger length L/R {lengths} mm" if lengths else ""))
    elif gs["n_ranked"]:
        out.append(f"  body: NO finger pair on any of the {b['designs_evaluated']} grasp sets tried ({b['stopped']}); on the best one:")
        out += [f"    - {r}" for r in b["reasons"]]
    else:
        out.append("  body: none (no grasp set to build on)")
    i = d["internal"]
    if i["offered"]:
        out.append(f"  internal grasps: {len(i['ranks'])} of the ranked grasp sets hold the part from inside (ranks {[r + 1 for r in i['ranks']]})")
    elif i["supported"]:
        out.append("  internal grasps: none found (no inner surface the opening jaws can hold)")
    else:
        out.append("  internal grasps: not offered by this grasp stage (external grasps only)")
    return out
