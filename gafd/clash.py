"""Clash analysis of a finger pair on one part (DESIGN.md, "3. Finger design").

The paper verifies its fingers with CATIA's Clash Analysis; here, per part, in the gripper frame
of that part's grasp (the fingers at the design position of the main part's grasp, the left one
moved by ``dx = +advance_left``, the right one by ``dx = -advance_right`` when closed; each backs
off ``open_clearance_mm`` along -u when open):

(a) **Descent.** Both fingers open come down along -z from ``approach_height_mm`` above the grasp
    to the grasp height. In a finger's frame the part rises, so a part point p is swept by the
    finger iff there is finger material directly below it within the approach height: rays are
    cast from dense part surface samples (area-uniform, ``sample_spacing_mm`` apart on average,
    plus the vertices, only where the finger can reach) straight down onto the open finger; a hit
    at most ``approach_height_mm`` away is a collision (rays from points already inside the finger
    hit its inside at once). The exact manifold3d intersection volume at the open position must
    also be below ``OPEN_VOLUME_TOL_MM3``. A finger lower than the table (min z < ``table_z``) is a
    table collision.
(b) **Closing stroke.** From open to closed the finger moves ``open_clearance_mm`` along +u; a
    part point meets it iff a ray from the point (finger frame, open position) along -u hits the
    finger within that distance. Faces of the fingertip's contact surface may touch (they are the
    designed contact); any other face hit at most ``open_clearance_mm + contact_tol_mm`` away is
    a collision (the body, the plate or the fingertip's sides touching the part). At the closed
    position the exact intersection volume of finger and part (manifold3d) must stay below
    ``contact_tol_mm * Ap + OPEN_VOLUME_TOL_MM3``, Ap the designed contact's projected area (the
    fingertip nodes within ``contact_tol_mm`` of the part at that advance): the height-field
    surface coincides with the part at its nodes, and between them the piecewise-linear surface
    and the part's facets cross by a few micrometres, a numerical overlap "thinner than
    contact_tol_mm on average"; a misplaced finger overlaps by its misplacement over the whole
    contact (a 2 mm shift of a 40 mm ball's finger overlaps ~50 mm^3 per 0.1 mm).

Everything is vectorised: one ray batch per finger and motion (:mod:`gafd.raycast`), one boolean
per finger and position. The fingers' BVHs and manifolds are built once and cached on the meshes /
fingers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import manifold3d
import numpy as np
import trimesh

from gafd.body import Finger, trimesh_to_manifold
from gafd.body_internal import fingertip_for
from gafd.errors import ConfigError
from gafd.fingertip import cast_part, jaw_name, u_sign
from gafd.grasp_set import JAWS
from gafd.raycast import mesh_scene

__all__ = ["ClashResult", "OPEN_VOLUME_TOL_MM3", "clash_check", "surface_samples"]

#: largest intersection volume counted as numerical noise where no contact is designed, mm^3
OPEN_VOLUME_TOL_MM3 = 1e-3


@dataclass
class ClashResult:
    """The clash analysis of one part.

    Attributes:
        collision_free: no descent, closing or table collision.
        descent_collision: the open fingers hit the part while coming down (or overlap it at the
            grasp height).
        closing_collision: during the closing stroke or at the closed position something other
            than the designed contact touches or penetrates the part.
        table_collision: a finger reaches below the table.
        penetration_mm3: exact finger/part intersection volume at the closed position, both
            fingers, mm^3.
        details: one line per finding: what hit what, where (gripper frame of the part's grasp,
            mm) and how deep.
        info: figures of the check (tolerances, ray counts, per-finger volumes, table clearance,
            time).
    """

    collision_free: bool
    descent_collision: bool
    closing_collision: bool
    table_collision: bool
    penetration_mm3: float
    details: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "collision_free": bool(self.collision_free),
            "descent_collision": bool(self.descent_collision),
            "closing_collision": bool(self.closing_collision),
            "table_collision": bool(self.table_collision),
            "penetration_mm3": float(self.penetration_mm3),
            "details": list(self.details),
            "info": _jsonable(self.info),
        }


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    return x


def surface_samples(
    mesh: trimesh.Trimesh, boxes: list[tuple[np.ndarray, np.ndarray]], spacing_mm: float,
    rng: np.random.Generator, max_points: int = 400_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform random points on the triangles of ``mesh`` that meet any of ``boxes``.

    Args:
        mesh: the part, mm.
        boxes: (lo (3,), hi (3,)) axis-aligned boxes, mm; only triangles meeting one are sampled.
        spacing_mm: mean spacing: one point per ``spacing_mm^2`` of area (randomised rounding).
        rng: random generator.
        max_points: cap; the spacing is widened to stay below it.

    Returns:
        points (n, 3) (the samples, then the vertices of the selected triangles) and the index
        (n,) of the triangle each point lies on.
    """
    tri = np.asarray(mesh.triangles)
    lo, hi = tri.min(1), tri.max(1)
    sel = np.zeros(len(tri), dtype=bool)
    for b_lo, b_hi in boxes:
        sel |= np.all(hi >= b_lo, axis=1) & np.all(lo <= b_hi, axis=1)
    idx = np.flatnonzero(sel)
    if idx.size == 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    area = np.asarray(mesh.area_faces)[idx]
    dens = 1.0 / spacing_mm**2
    if area.sum() * dens > max_points:
        dens = max_points / area.sum()
    n = np.floor(area * dens + rng.random(idx.size)).astype(np.int64)
    t = np.repeat(idx, n)
    r1 = np.sqrt(rng.random(t.size))
    r2 = rng.random(t.size)
    a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
    pts = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    faces = np.asarray(mesh.faces)[idx]
    vid, first = np.unique(faces.ravel(), return_index=True)
    vtri = idx[first // 3]
    return np.concatenate([pts, np.asarray(mesh.vertices)[vid]]), np.concatenate([t, vtri])


@dataclass
class _View:
    name: str
    mesh: trimesh.Trimesh
    jaw: int
    tip_mask: np.ndarray | None
    finger: Finger | None
    internal: bool = False

    @property
    def sx(self) -> int:
        """Gripper-frame x per unit of the jaw's advance toward the part (:func:`gafd.fingertip.u_sign`)."""
        return u_sign(self.jaw, self.internal)

    def manifold(self) -> manifold3d.Manifold:
        if self.finger is not None:
            return self.finger.manifold()  # cached on the Finger
        return trimesh_to_manifold(self.mesh)


def _view(f, name: str, jaw: int, internal: bool = False) -> _View:
    if isinstance(f, Finger):
        if f.jaw != jaw:
            raise ConfigError(f"finger_{name} is a {jaw_name(f.jaw)} finger")
        return _View(name, f.mesh, jaw, f.tip_face_mask, f, internal)
    if isinstance(f, trimesh.Trimesh):
        return _View(name, f, jaw, None, None, internal)
    raise ConfigError(f"finger_{name} must be a gafd.body.Finger or a trimesh.Trimesh, got {type(f).__name__}")


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in p) + ")"


def _designed_area(v: _View, part_g: trimesh.Trimesh, advance: float, tol: float) -> float | None:
    """Projected area of the designed contact (fingertip nodes within tol at the advance), mm^2."""
    tip = fingertip_for(v.finger, v.internal) if v.finger is not None else None
    if tip is None:
        return None
    ps = cast_part(part_g, v.jaw, tip.y, tip.z, v.internal)
    gap = ps.u_hit - tip.surface
    mask = np.isfinite(gap) & (gap <= advance + tol)
    return float(tip.weights[mask].sum())


def clash_check(
    finger_left: Finger | trimesh.Trimesh,
    finger_right: Finger | trimesh.Trimesh,
    part_g: trimesh.Trimesh,
    advance_left: float,
    advance_right: float,
    table_z: float,
    *,
    open_clearance_mm: float,
    approach_height_mm: float = 60.0,
    contact_tol_mm: float = 0.05,
    sample_spacing_mm: float = 0.5,
    seed: int = 0,
    internal: bool = False,
) -> ClashResult:
    """Clash analysis of a finger pair gripping one part: descent, closing stroke, table.

    Args:
        finger_left, finger_right: the fingers (:class:`gafd.body.Finger`, or a bare closed mesh
            at the design position, gripper frame; a bare mesh has no face labels, so every face
            of it may touch and the designed area is estimated from the rays).
        part_g: the part in the gripper frame of its own grasp, mm.
        advance_left, advance_right: each jaw's advance for this part, mm.
        table_z: height of the table in that frame, mm (``-grasp.center[2]``).
        open_clearance_mm: how far each jaw backs off when open, mm (>= 0).
        approach_height_mm: the descent starts this far above the grasp, mm.
        contact_tol_mm: contact tolerance, mm (see the module docstring for how it is used).
        sample_spacing_mm: mean spacing of the part surface samples, mm.
        seed: seed of the samples.
        internal: the part is held by an internal grasp: each jaw's advance is along
            :func:`gafd.fingertip.u_sign` (outward), the fingers come down with the jaws
            ``open_clearance_mm`` further CLOSED and open onto the part.

    Returns:
        The :class:`ClashResult`.
    """
    t_start = time.perf_counter()
    _check_args(open_clearance_mm, approach_height_mm, contact_tol_mm, sample_spacing_mm)
    oc, D, tol = float(open_clearance_mm), float(approach_height_mm), float(contact_tol_mm)
    views = [
        (_view(f, name, sign, internal), float(adv))
        for (name, sign), f, adv in zip(JAWS.items(), (finger_left, finger_right), (advance_left, advance_right))
    ]
    rng = np.random.default_rng(seed)
    details: list[str] = []
    info: dict = {"open_clearance_mm": oc, "approach_height_mm": D, "contact_tol_mm": tol,
                  "sample_spacing_mm": sample_spacing_mm, "open_volume_tol_mm3": OPEN_VOLUME_TOL_MM3}
    descent = closing = table = False
    penetration = 0.0

    regions = [_Region.of(v, adv, oc, D) for v, adv in views]
    pts, ptri = surface_samples(part_g, [b for r in regions for b in (r.descent, r.closing)], sample_spacing_mm, rng)
    part_m: list[manifold3d.Manifold] = []  # the part's manifold, built on first need

    def part_manifold() -> manifold3d.Manifold:
        if not part_m:
            part_m.append(trimesh_to_manifold(part_g))
        return part_m[0]

    for (v, adv), r in zip(views, regions):
        fi: dict = {}
        table |= _table_phase(v, table_z, fi, details)
        descent |= _descent_phase(v, r, pts, D, fi, details)
        hit, est_area = _closing_phase(v, r, part_g, pts, ptri, oc, tol, sample_spacing_mm, fi, details)
        closing |= hit
        hit_c, hit_d = _volume_phase(v, r, part_g, part_manifold, adv, oc, tol, est_area, fi, details)
        closing |= hit_c
        descent |= hit_d
        penetration += fi["closed_volume_mm3"]
        info[v.name] = fi
    info["n_samples"] = int(len(pts))
    info["time_s"] = time.perf_counter() - t_start
    return ClashResult(
        collision_free=not (descent or closing or table), descent_collision=descent, closing_collision=closing,
        table_collision=table, penetration_mm3=penetration, details=details, info=info,
    )


def _check_args(open_clearance_mm: float, approach_height_mm: float, contact_tol_mm: float, sample_spacing_mm: float) -> None:
    for key, v in (("open_clearance_mm", open_clearance_mm), ("approach_height_mm", approach_height_mm),
                   ("contact_tol_mm", contact_tol_mm)):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"clash_check: {key} must be a finite number >= 0, got {v!r}")
    if not (math.isfinite(sample_spacing_mm) and sample_spacing_mm > 0):
        raise ConfigError(f"clash_check: sample_spacing_mm must be > 0, got {sample_spacing_mm!r}")


@dataclass(frozen=True)
class _Region:
    """Where one finger can reach: its offsets (closed, open) and boxes (descent, closing), mm."""

    off_c: np.ndarray  # (3,) closed position offset
    off_o: np.ndarray  # (3,) open position offset
    descent: tuple[np.ndarray, np.ndarray]  # the open box raised by the approach height
    closing: tuple[np.ndarray, np.ndarray]  # open .. closed

    @staticmethod
    def of(v: _View, adv: float, oc: float, D: float) -> "_Region":
        lo, hi = v.mesh.bounds
        off_c = np.array([v.sx * adv, 0.0, 0.0])
        off_o = np.array([v.sx * (adv - oc), 0.0, 0.0])
        desc = (lo + off_o, hi + off_o + [0.0, 0.0, D])
        clo = (np.minimum(lo + off_o, lo + off_c), np.maximum(hi + off_o, hi + off_c))
        return _Region(off_c, off_o, desc, clo)


def _table_phase(v: _View, table_z: float, fi: dict, details: list[str]) -> bool:
    """Table: does the finger reach below the table? Records the clearance in ``fi``."""
    zmin = float(v.mesh.bounds[0, 2])
    fi["table_clearance_mm"] = zmin - table_z
    if zmin < table_z - 1e-9:
        details.append(f"table: the {v.name} finger reaches {table_z - zmin:.3f} mm below the table (min z {zmin:.3f}, table z {table_z:.3f})")
        return True
    return False


def _descent_phase(v: _View, r: _Region, pts: np.ndarray, D: float, fi: dict, details: list[str]) -> bool:
    """Descent rays (finger frame, open position): part points with finger material below them."""
    inb = np.all((pts >= r.descent[0]) & (pts <= r.descent[1]), axis=1)
    o = pts[inb] - r.off_o
    fi["descent_rays"] = int(len(o))
    if not len(o):
        return False
    iray, _, loc = mesh_scene(v.mesh).first_hits(o, [0.0, 0.0, -1.0])
    if not len(iray):
        return False
    dist = o[iray, 2] - loc[:, 2]
    bad = dist <= D + 1e-9
    if not bad.any():
        return False
    k = int(np.argmax(np.where(bad, dist, -np.inf)))
    p = o[iray[k]] + r.off_o
    details.append(
        f"descent: the open {v.name} finger sweeps through the part: {int(bad.sum())} of {len(o)} sampled "
        f"surface points lie above finger material within the {D:g} mm descent; the first touch is "
        f"{dist[k]:.3f} mm above the grasp height, at part point {_fmt(p)}"
    )
    return True


def _closing_phase(
    v: _View, r: _Region, part_g: trimesh.Trimesh, pts: np.ndarray, ptri: np.ndarray,
    oc: float, tol: float, spacing_mm: float, fi: dict, details: list[str],
) -> tuple[bool, float]:
    """Closing rays (finger frame, open position, the part moving along -u).

    Returns whether a face outside the fingertip face touches the part during the stroke, and the
    contact area estimated from the rays (for a bare mesh, mm^2; else 0).
    """
    inb = np.all((pts >= r.closing[0]) & (pts <= r.closing[1]), axis=1)
    o = pts[inb] - r.off_o
    fi["closing_rays"] = int(len(o))
    tip_hits = 0
    est_area = 0.0
    hit = False
    if len(o) and oc > 0:
        d = np.array([-float(v.sx), 0.0, 0.0])
        iray, itri, loc = mesh_scene(v.mesh).first_hits(o, d)
        if len(iray):
            dist = np.einsum("ij,j->i", loc - o[iray], d)
            on_tip = np.ones(len(iray), bool) if v.tip_mask is None else np.asarray(v.tip_mask)[itri]
            reach = dist <= oc + tol
            bad = reach & ~on_tip
            touch_tip = reach & on_tip & (dist >= oc - tol)
            tip_hits = int(touch_tip.sum())
            fi["tip_face_deepest_mm"] = float(max(0.0, (oc - dist[reach & on_tip]).max())) if (reach & on_tip).any() else 0.0
            if v.tip_mask is None:
                nx = np.abs(np.asarray(part_g.face_normals)[ptri[inb][iray[touch_tip]], 0])
                est_area = float(nx.sum() * spacing_mm**2)
            if bad.any():
                hit = True
                depth = oc - dist[bad]
                k = int(np.argmax(depth))
                p = o[iray[bad][k]] + r.off_o
                what = "touches" if depth[k] <= tol else f"penetrates {depth[k]:.3f} mm into"
                details.append(
                    f"closing: the {v.name} finger outside its fingertip face {what} the part during the stroke: "
                    f"{int(bad.sum())} sampled surface points, deepest at part point {_fmt(p)}"
                )
    fi["tip_face_contacts"] = tip_hits
    return hit, est_area


def _volume_phase(
    v: _View, r: _Region, part_g: trimesh.Trimesh, part_manifold: Callable[[], manifold3d.Manifold],
    adv: float, oc: float, tol: float, est_area: float, fi: dict, details: list[str],
) -> tuple[bool, bool]:
    """Exact finger/part intersection volumes at the closed and the open position.

    Returns (closing collision: the closed overlap exceeds the designed contact's tolerance,
    descent collision: the open finger already overlaps the part).
    """
    fm = v.manifold()
    lo, hi = v.mesh.bounds
    part_lo, part_hi = part_g.bounds
    for label, off in (("closed", r.off_c), ("open", r.off_o)):
        if np.all(hi + off >= part_lo) and np.all(lo + off <= part_hi):
            vol = float((fm.translate(tuple(off)) ^ part_manifold()).volume())
        else:
            vol = 0.0
        fi[f"{label}_volume_mm3"] = vol
    area = _designed_area(v, part_g, adv, tol)
    if area is None:
        area = est_area
    vtol = tol * area + OPEN_VOLUME_TOL_MM3
    fi["designed_area_mm2"] = area
    fi["closed_volume_tol_mm3"] = vtol
    closing = descent = False
    if fi["closed_volume_mm3"] > vtol:
        closing = True
        mean = fi["closed_volume_mm3"] / max(area, 1e-9)
        details.append(
            f"closing: at the closed position the {v.name} finger overlaps the part by {fi['closed_volume_mm3']:.3f} mm^3 "
            f"(allowed {vtol:.3f} mm^3 = {tol:g} mm x designed contact {area:.1f} mm^2; mean depth {mean:.3f} mm)"
        )
    if oc > 0 and fi["open_volume_mm3"] > OPEN_VOLUME_TOL_MM3:
        descent = True
        details.append(
            f"descent: at the grasp height the open {v.name} finger already overlaps the part by {fi['open_volume_mm3']:.3f} mm^3"
        )
    return closing, descent
