"""The grasp stage: candidate grasp sets for a parallel-jaw gripper, feasibility, exact ranking.

Candidates. Every unordered pair of cloud points (i, j) defines a closing axis, the horizontal
direction from i (left jaw) to j (right jaw). A soft-finger grasp (k = 2) is such a pair; hard
(k = 3) and frictionless (k = 7) grasps add k - 2 contacts, drawn (seeded) from the points that
face one of the jaws, are visible from it and fit on its fingertip with the pair's contact.

Feasibility, in this order (each filter's removals are counted and explained):

0. payload: a part heavier than the gripper's payload has no feasible grasp set at all (a design
   that cannot be made, reported like the filters below, not an error);
1. facing: each contact's outward normal is within ``max_facing_angle_deg`` of the direction
   against its jaw's motion (left: -axis, right: +axis);
   level: the line between the pair's contacts tilts at most ``max_tilt_deg`` from horizontal
   (the jaws push along the horizontal axis; contacts at different heights make a couple);
2. stroke: the part's width along the axis plus the open clearance on both sides fits the
   gripper's largest opening;
3. reach: the lowest contact is within the finger length below the part's top;
4. visibility: nothing of the part lies between a contact and its jaw along the axis (so the
   conformal fingertip can be released);
5. fit: the contacts of one jaw fit on the fingertip face (jaw face size).

Ranking. The hull is the cost (about 0.2-0.6 ms a grasp with qhull's "Qt Q0"). Upper bounds on
epsilon for every candidate come first, vectorised: the smallest support value over a set of
directions, in each candidate's own grasp frame (x = axis, z = up, origin = centre of mass), so
that a direction that is tight for one grasp stays tight for its rotated neighbours. Exact hulls
are then built in the order of decreasing bound; the nearest facet of every exact hull becomes a
new direction for everybody's bound; the search stops when no remaining bound can beat the K-th
exact value by more than ``tolerance`` (relative). Near-duplicates (every contact within
``dedup_mm`` of a better grasp's contact on the same jaw) are suppressed. With ``tolerance=0`` and
``dedup_mm=0`` the result is the exact top K of the candidate set.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import trimesh
from threadpoolctl import threadpool_limits

from gafd.config import DEFAULT_FINGER_MATERIAL, Gripper, MaterialTable
from gafd.contact import ContactSpec, contact_model
from gafd.errors import ConfigError
from gafd.grasp_set import JAWS, GraspSet
from gafd.quality import contact_wrenches, gaussian_directions, full_rank, hull_epsilon, support_bound
from gafd.raycast import mesh_scene
from gafd.workpiece import Part, PointCloud, point_cloud


#: the grasp types a part may be held by (``GraspParams.grasp_type``, a part's ``grasp_type``)
GRASP_TYPES = ("auto", "external", "internal")


@dataclass(frozen=True)
class GraspParams:
    """Parameters of the grasp stage (all part of the cache key).

    Attributes:
        n_points: points in the cloud.
        top: K, grasp sets returned.
        max_facing_angle_deg: largest angle between a contact's outward normal and the direction
            against its jaw's motion, degrees.
        max_tilt_deg: largest tilt from horizontal of the line between the left and the right
            contact of the base pair, degrees.
        clearance_mm: open clearance per side between the part and a fingertip, mm.
        cone_edges: edges of the friction pyramid.
        tolerance: relative tie tolerance of the pruned search (0: exact top K).
        dedup_mm: near-duplicate distance, mm (0: keep duplicates).
        max_candidates: cap on the number of candidates with k > 2 (sampled, seeded).
        max_hulls: cap on exact hulls built (the search says when it hit it).
        fit_margin_mm: margin of a jaw's contacts from the fingertip face's edges, mm.
        visibility_bins: number of horizontal directions on which contact visibility is cast.
        patch_radius_mm: soft-contact patch radius (torsional friction), mm.
        min_tip_below_mm: contacts are at least this high above the lowest fingertip height
            (gripper ``finger_clearance_mm``), so that the fingertip reaches below them, mm.
        seed: seed of the point cloud and the sampling.
        internal_finger_mm: how far an internal grasp's finger reaches from its contact toward the
            grasp centre (the fingertip blank's thickness), mm: the jaw opening at the grip is the
            bore width along the axis minus twice this, and the closed fingers must pass the bore
            with ``clearance_mm`` on each side.
        grasp_type: ``"auto"`` (external and internal grasp sets in one ranked list),
            ``"external"`` or ``"internal"`` only.
    """

    n_points: int = 300
    top: int = 10
    max_facing_angle_deg: float = 40.0
    max_tilt_deg: float = 15.0
    clearance_mm: float = 2.0
    cone_edges: int = 8
    tolerance: float = 0.005
    dedup_mm: float = 3.0
    max_candidates: int = 20000
    max_hulls: int = 20000
    fit_margin_mm: float = 1.0
    visibility_bins: int = 120
    patch_radius_mm: float = 3.0
    min_tip_below_mm: float = 2.0
    seed: int = 0
    internal_finger_mm: float = 10.0
    grasp_type: str = "auto"

    def __post_init__(self) -> None:
        if self.grasp_type not in GRASP_TYPES:
            raise ConfigError(f"GraspParams.grasp_type must be one of {', '.join(GRASP_TYPES)}, got {self.grasp_type!r}")
        if not (np.isfinite(self.internal_finger_mm) and self.internal_finger_mm >= 0):
            raise ConfigError(f"GraspParams.internal_finger_mm must be a finite number >= 0, got {self.internal_finger_mm!r}")

    def key(self) -> str:
        """Stable text of every parameter (for cache keys)."""
        return repr(sorted(asdict(self).items()))


@dataclass
class RankResult:
    """Ranked grasp sets of one part.

    Attributes:
        part: part name.
        contact: the contact model used.
        n_candidates: external candidate grasp sets generated (the jaws close on the part).
        n_feasible: of those, the candidates passing every geometric filter.
        grasps: up to ``top`` grasp sets, best epsilon first (all exact, all > 0).
        reasons: per filter that removed candidates, why (e.g. "wider than the stroke: ...").
        removed: per filter, how many candidates it removed.
        stats: search statistics (hulls built, bound tightness...).
        timing_s: seconds per step.
        cloud: the point cloud used.
        n_internal_candidates: internal candidate grasp sets generated (the jaws open in a bore),
            counted apart so that an external-only part's figures stay what they were.
        n_internal_feasible: of those, the candidates passing every internal filter.
    """

    part: str
    contact: ContactSpec
    n_candidates: int
    n_feasible: int
    grasps: list[GraspSet]
    reasons: dict[str, str]
    removed: dict[str, int]
    stats: dict[str, float]
    timing_s: dict[str, float]
    cloud: PointCloud | None = field(default=None, repr=False)
    n_internal_candidates: int = 0
    n_internal_feasible: int = 0

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``gafd rank --json`` format)."""
        return {
            "part": self.part,
            "contact_model": self.contact.model,
            "mu": self.contact.mu,
            "min_contacts": self.contact.k,
            "n_candidates": int(self.n_candidates),
            "n_feasible": int(self.n_feasible),
            "n_internal_candidates": int(self.n_internal_candidates),
            "n_internal_feasible": int(self.n_internal_feasible),
            "reasons": self.reasons,
            "removed": {k: int(v) for k, v in self.removed.items()},
            "grasps": [g.to_dict() for g in self.grasps],
            "stats": {k: float(v) for k, v in self.stats.items()},
            "timing_s": {k: round(float(v), 5) for k, v in self.timing_s.items()},
        }


# ----------------------------------------------------------------------------- geometry helpers


def _angle_bins(axis: np.ndarray, nbins: int) -> np.ndarray:
    """Index of the nearest of ``nbins`` horizontal directions (angles 2 pi b / nbins)."""
    ang = np.arctan2(axis[..., 1], axis[..., 0])
    return np.round(ang / (2 * np.pi) * nbins).astype(np.int64) % nbins


def _bin_dirs(nbins: int) -> np.ndarray:
    a = 2 * np.pi * np.arange(nbins) / nbins
    return np.stack([np.cos(a), np.sin(a), np.zeros(nbins)], axis=1)


def _widths(mesh: trimesh.Trimesh, nbins: int) -> np.ndarray:
    """Width of the part along each bin direction, mm, (nbins,)."""
    hv = mesh.convex_hull.vertices
    proj = hv @ _bin_dirs(nbins).T
    return proj.max(axis=0) - proj.min(axis=0)


def _visibility(mesh: trimesh.Trimesh, cloud: PointCloud, nbins: int) -> np.ndarray:
    """vis[i, b]: point i sees out of the part along bin direction b (nothing in the way), (n, nbins)."""
    d = _bin_dirs(nbins)
    n = len(cloud.points)
    eps = 1e-3 * max(float(mesh.scale), 1.0)
    cosang = cloud.normals @ d.T  # (n, nbins)
    origins = cloud.points[:, None, :] + eps * d[None, :, :]
    dirs = np.broadcast_to(d[None], (n, nbins, 3))
    # only rays leaving the surface (normal within 90 deg of the ray) can be visible
    test = cosang > 0.05
    vis = np.zeros((n, nbins), dtype=bool)
    if test.any():
        vis[test] = ~mesh_scene(mesh).any(origins[test], dirs[test])
    return vis


def _local_frames(axis: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotation whose columns are x = axis, y = z cross x, z = up."""
    x = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), x.shape)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


# ----------------------------------------------------------------------------- candidates


@dataclass
class _Candidates:
    idx: np.ndarray  # (B, k) point indices
    jaw: np.ndarray  # (B, k) -1 / +1
    axis: np.ndarray  # (B, 3)
    opening: np.ndarray  # (B,)


@dataclass
class _Pairs:
    """The base pairs (left contact i, right contact j) that pass the pair filters."""

    i: np.ndarray  # (B0,) left contact indices
    j: np.ndarray  # (B0,) right contact indices
    axis: np.ndarray  # (B0, 3) unit horizontal closing axes
    opening: np.ndarray  # (B0,) jaw openings, mm
    b_left: np.ndarray  # (B0,) visibility bin of the left jaw's direction
    b_right: np.ndarray  # (B0,) visibility bin of the right jaw's direction
    vis: np.ndarray  # (n, nbins) visibility of every cloud point (see _visibility)
    n_pairs: int  # pairs with a horizontal closing axis


def _pair_jaws(n: int) -> np.ndarray:
    """(n, 2) jaw signs of n base pairs: the left contact, then the right."""
    return np.tile(np.array([JAWS["left"], JAWS["right"]]), (n, 1))


def _count(removed: dict[str, int], reasons: dict[str, str], name: str, ok: np.ndarray, why: Callable[[int], str]) -> None:
    """Record how many candidates filter ``name`` removes (``~ok``) and, if any, why."""
    removed[name] = int((~ok).sum())
    if removed[name]:
        reasons[name] = why(removed[name])


def _generate(
    part: Part, cloud: PointCloud, spec: ContactSpec, gripper: Gripper, params: GraspParams, rng: np.random.Generator
) -> tuple[_Candidates, int, dict[str, int], dict[str, str]]:
    """Every feasible candidate (module docstring: filters 1-5), the candidate count, the removals."""
    removed: dict[str, int] = {}
    reasons: dict[str, str] = {}
    pairs = _filter_pairs(part, cloud, gripper, params, removed, reasons)
    k = spec.k
    if k == 2:
        idx = np.stack([pairs.i, pairs.j], axis=1)
        return _Candidates(idx, _pair_jaws(len(pairs.i)), pairs.axis, pairs.opening), pairs.n_pairs, removed, reasons
    if len(pairs.i) == 0:
        return _Candidates(np.zeros((0, k), np.int64), np.zeros((0, k), np.int64), np.zeros((0, 3)), np.zeros(0)), 0, removed, reasons
    cand, n_cand = _add_contacts(pairs, cloud, k, gripper, params, rng, removed, reasons)
    return cand, max(n_cand, pairs.n_pairs), removed, reasons


def _filter_pairs(
    part: Part, cloud: PointCloud, gripper: Gripper, params: GraspParams, removed: dict[str, int], reasons: dict[str, str]
) -> _Pairs:
    """Base pairs of cloud points through the filters vertical, facing, level, stroke, reach, visibility."""
    P, N = cloud.points, cloud.normals
    cos_max = np.cos(np.radians(params.max_facing_angle_deg))
    nb = params.visibility_bins

    i, j = np.triu_indices(len(P), 1)
    d = P[j] - P[i]
    d[:, 2] = 0.0
    L = np.linalg.norm(d, axis=1)
    ok = L > 1e-6
    _count(removed, reasons, "vertical", ok, lambda r: f"contacts straight above each other (no horizontal closing axis): {r}")
    i, j, d, L = i[ok], j[ok], d[ok], L[ok]
    axis = d / L[:, None]
    n_pairs = len(i)

    # 1. facing
    fl = -np.einsum("bi,bi->b", N[i], axis)
    fr = np.einsum("bi,bi->b", N[j], axis)
    ok = (fl >= cos_max) & (fr >= cos_max)
    _count(removed, reasons, "facing", ok, lambda r: (
        f"a contact's normal is more than {params.max_facing_angle_deg:g} deg from its jaw's closing direction: "
        f"{r} candidates"
    ))
    i, j, axis = i[ok], j[ok], axis[ok]

    # 1b. level: the jaws squeeze along the horizontal axis; contacts at different heights make a
    # couple F * dz that turns the part out of the grip
    dz = np.abs(P[j, 2] - P[i, 2])
    dh = np.einsum("bi,bi->b", P[j] - P[i], axis)
    ok = dz <= np.tan(np.radians(params.max_tilt_deg)) * np.maximum(dh, 1e-9)
    _count(removed, reasons, "level", ok, lambda r: (
        f"the line between the jaws' contacts tilts more than {params.max_tilt_deg:g} deg from horizontal: {r} candidates"
    ))
    i, j, axis = i[ok], j[ok], axis[ok]

    # 2. stroke
    widths = _widths(part.mesh, 720)
    opening = widths[_angle_bins(axis, 720)] + 2 * params.clearance_mm
    ok = opening <= gripper.max_opening_mm + 1e-9
    _count(removed, reasons, "stroke", ok, lambda r: (
        f"wider than the stroke: {opening[~ok].min():.1f} mm > {gripper.max_opening_mm:.1f} mm "
        f"(narrowest rejected opening, part width plus {params.clearance_mm:g} mm clearance per side) "
        f"for {r} candidates"
    ))
    i, j, axis, opening = i[ok], j[ok], axis[ok], opening[ok]

    # 3. reach: the finger must reach from above the part's top down to the lowest contact
    low = np.minimum(P[i, 2], P[j, 2])
    ok = (part.height_mm - low) + params.clearance_mm <= gripper.max_finger_length_mm
    _count(removed, reasons, "reach", ok, lambda r: (
        f"contact too far below the part's top for the {gripper.max_finger_length_mm:g} mm finger length: "
        f"{r} candidates"
    ))
    i, j, axis, opening = i[ok], j[ok], axis[ok], opening[ok]

    # 4. visibility of each contact from its jaw
    vis = _visibility(part.mesh, cloud, nb)
    b_right = _angle_bins(axis, nb)
    b_left = (b_right + nb // 2) % nb
    ok = vis[i, b_left] & vis[j, b_right]
    _count(removed, reasons, "visibility", ok, lambda r: (
        f"part material between a contact and its jaw (the finger could not release): {r} candidates"
    ))
    return _Pairs(i[ok], j[ok], axis[ok], opening[ok], b_left[ok], b_right[ok], vis, n_pairs)


def _filter_internal_pairs(
    part: Part, cloud: PointCloud, gripper: Gripper, params: GraspParams, removed: dict[str, int], reasons: dict[str, str]
) -> tuple[_Candidates, int]:
    """Internal grasp candidates (k = 2): pairs of inner-surface points held by OPENING jaws.

    For a pair (i left, j right), axis the horizontal direction from i to j, the filters are
    (removals counted under ``internal_<name>``):

    * facing: each outward normal is within ``max_facing_angle_deg`` of the direction against its
      jaw's opening motion (left: +axis, right: -axis), i.e. it faces the grasp centre;
    * level: as for external grasps;
    * bore: the closed fingers pass the bore, ``w - 2 (f + c) >= min_opening`` with ``w`` the
      distance of the contacts along the axis, ``f = internal_finger_mm``, ``c = clearance_mm``;
    * stroke: the jaw opening at the grip ``w - 2 f`` is at most the largest opening;
    * reach: as for external grasps;
    * visibility: nothing of the part lies between the two contacts along the axis (the segment is
      the bore), and the finger's column above each contact (``c + f / 2`` from it toward the
      centre) is free up to the sky, so the fingers come down into the bore from above.

    Returns the candidates (``opening`` is the jaw opening at the grip, mm) and the pair count.
    """
    P, N = cloud.points, cloud.normals
    cos_max = np.cos(np.radians(params.max_facing_angle_deg))
    f, c = float(params.internal_finger_mm), float(params.clearance_mm)
    empty = _Candidates(np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0))

    def count(name: str, ok: np.ndarray, why: Callable[[int], str]) -> None:
        _count(removed, reasons, "internal_" + name, ok, lambda r: "internal: " + why(r))

    i, j = np.triu_indices(len(P), 1)
    d = P[j] - P[i]
    d[:, 2] = 0.0
    L = np.linalg.norm(d, axis=1)
    ok = L > 1e-6
    i, j, d, L = i[ok], j[ok], d[ok], L[ok]
    axis = d / L[:, None]
    n_pairs = len(i)
    ok = (np.einsum("bi,bi->b", N[i], axis) >= cos_max) & (-np.einsum("bi,bi->b", N[j], axis) >= cos_max)
    count("facing", ok, lambda r: (
        f"a contact's normal is more than {params.max_facing_angle_deg:g} deg from facing the grasp centre "
        f"(no inner surface to open against): {r} candidates"
    ))
    i, j, axis = i[ok], j[ok], axis[ok]
    dz = np.abs(P[j, 2] - P[i, 2])
    w = np.einsum("bi,bi->b", P[j] - P[i], axis)
    ok = dz <= np.tan(np.radians(params.max_tilt_deg)) * np.maximum(w, 1e-9)
    count("level", ok, lambda r: f"the line between the contacts tilts more than {params.max_tilt_deg:g} deg: {r} candidates")
    i, j, axis, w = i[ok], j[ok], axis[ok], w[ok]
    need = 2 * (f + c) + gripper.min_opening_mm
    ok = w >= need - 1e-9
    count("bore", ok, lambda r: (
        f"the closed fingertips do not fit the bore: {w[~ok].max():.2f} mm (widest rejected bore width) < "
        f"{need:.2f} mm = 2 x ({f:g} mm finger + {c:g} mm clearance) + {gripper.min_opening_mm:g} mm closed opening, "
        f"for {r} candidates"
    ))
    i, j, axis, w = i[ok], j[ok], axis[ok], w[ok]
    opening = w - 2 * f
    ok = opening <= gripper.max_opening_mm + 1e-9
    count("stroke", ok, lambda r: (
        f"the jaws cannot open that wide: {opening[~ok].min():.1f} mm > {gripper.max_opening_mm:.1f} mm "
        f"(narrowest rejected opening: bore width minus 2 x {f:g} mm fingers) for {r} candidates"
    ))
    i, j, axis, w, opening = i[ok], j[ok], axis[ok], w[ok], opening[ok]
    low = np.minimum(P[i, 2], P[j, 2])
    ok = (part.height_mm - low) + c <= gripper.max_finger_length_mm
    count("reach", ok, lambda r: (
        f"contact too far below the part's top for the {gripper.max_finger_length_mm:g} mm finger length: {r} candidates"
    ))
    i, j, axis, w, opening = i[ok], j[ok], axis[ok], w[ok], opening[ok]
    if len(i):
        scene = mesh_scene(part.mesh)
        eps = 1e-3 * max(float(part.mesh.scale), 1.0)
        free = np.ones(len(i), dtype=bool)
        iray, _, loc = scene.first_hits(P[i] + eps * axis, axis)
        if len(iray):
            dist = np.einsum("bi,bi->b", loc - P[i][iray], axis[iray])
            free[iray] = dist >= w[iray] - 2 * eps - 1e-3 * np.maximum(w[iray], 1.0)
        inset = (c + 0.5 * f) * axis
        up = np.array([0.0, 0.0, 1.0])
        free &= ~scene.any(P[i] + inset, np.broadcast_to(up, inset.shape)) & ~scene.any(P[j] - inset, np.broadcast_to(up, inset.shape))
        ok = free
    else:
        ok = np.zeros(0, dtype=bool)
    count("visibility", ok, lambda r: (
        f"part material between the contacts or above the fingers' way into the bore: {r} candidates"
    ))
    i, j, axis, opening = i[ok], j[ok], axis[ok], opening[ok]
    if not len(i):
        return empty, n_pairs
    return _Candidates(np.stack([i, j], axis=1), _pair_jaws(len(i)), axis, opening), n_pairs


def _add_contacts(
    pairs: _Pairs, cloud: PointCloud, k: int, gripper: Gripper, params: GraspParams, rng: np.random.Generator,
    removed: dict[str, int], reasons: dict[str, str],
) -> tuple[_Candidates, int]:
    """k > 2: add k - 2 contacts to each pair, facing either jaw, visible from it, fitting its face.

    Draws (seeded) up to ``per_pair`` sets of extra contacts per pair, then applies filter 5
    (fit). Returns the candidates and the number of candidate sets drawn (before the fit).
    """
    P, N = cloud.points, cloud.normals
    i, j, axis = pairs.i, pairs.j, pairs.axis
    cos_max = np.cos(np.radians(params.max_facing_angle_deg))
    B0 = len(i)
    R = _local_frames(axis)  # (B0, 3, 3)
    c0 = 0.5 * (P[i] + P[j])
    loc = np.einsum("bji,bnj->bni", R, P[None, :, :] - c0[:, None, :])  # (B0, n, 3) gripper-frame coords
    nx = np.einsum("bi,ni->bn", axis, N)
    face_w = gripper.jaw.face_width_mm - 2 * params.fit_margin_mm
    face_h = gripper.jaw.face_height_mm - 2 * params.fit_margin_mm
    valid_l = (-nx >= cos_max) & pairs.vis[:, pairs.b_left].T
    valid_r = (nx >= cos_max) & pairs.vis[:, pairs.b_right].T
    li = loc[np.arange(B0), i]
    rj = loc[np.arange(B0), j]
    valid_l &= (np.abs(loc[:, :, 1] - li[:, 1:2]) <= face_w) & (np.abs(loc[:, :, 2] - li[:, 2:3]) <= face_h)
    valid_r &= (np.abs(loc[:, :, 1] - rj[:, 1:2]) <= face_w) & (np.abs(loc[:, :, 2] - rj[:, 2:3]) <= face_h)
    valid = valid_l | valid_r
    valid[np.arange(B0), i] = False
    valid[np.arange(B0), j] = False
    per_pair = int(np.clip(np.ceil(params.max_candidates / B0), 1, 64))
    extra_k = k - 2
    rows, extras = [], []
    for _ in range(per_pair):
        keys = np.where(valid, rng.random(valid.shape), -1.0)
        top_e = np.argpartition(-keys, extra_k - 1, axis=1)[:, :extra_k]
        good = (np.take_along_axis(keys, top_e, axis=1) >= 0).all(axis=1)
        rows.append(np.flatnonzero(good))
        extras.append(np.sort(top_e[good], axis=1))
    rows_a = np.concatenate(rows)
    extras_a = np.concatenate(extras)
    idx = np.concatenate([i[rows_a, None], j[rows_a, None], extras_a], axis=1)
    idx, first = np.unique(idx, axis=0, return_index=True)
    rows_a = rows_a[first]
    n_cand = len(idx) + int((~np.isin(np.arange(B0), rows_a)).sum())
    ex_jaw = np.where(np.take_along_axis(valid_l[rows_a], idx[:, 2:], axis=1), JAWS["left"], JAWS["right"])
    jaw = np.concatenate([_pair_jaws(len(idx)), ex_jaw], axis=1)
    # 5. fit: every jaw's contacts within the face
    fit = _fits_face(loc[rows_a[:, None], idx], jaw, face_w, face_h)  # loc: (B, k, 3)
    removed["fit"] = int((~fit).sum()) + (B0 - len(np.unique(rows_a)))
    if removed["fit"]:
        reasons["fit"] = f"a jaw's contacts do not fit on its {gripper.jaw.face_width_mm:g} x {gripper.jaw.face_height_mm:g} mm fingertip face: {removed['fit']} candidates"
    idx, jaw, rows_a = idx[fit], jaw[fit], rows_a[fit]
    return _Candidates(idx, jaw, axis[rows_a], pairs.opening[rows_a]), n_cand


def _fits_face(loc: np.ndarray, jaw: np.ndarray, face_w: float, face_h: float) -> np.ndarray:
    """(B,) each jaw's contacts span at most face_w (y) x face_h (z); loc (B, k, 3) gripper frame, mm."""
    fit = np.ones(len(loc), dtype=bool)
    for s in JAWS.values():
        m = jaw == s
        for coord, lim in ((1, face_w), (2, face_h)):
            v = loc[:, :, coord]
            hi = np.where(m, v, -np.inf).max(axis=1)
            lo = np.where(m, v, np.inf).min(axis=1)
            fit &= (hi - lo) <= lim
    return fit


# ----------------------------------------------------------------------------- ranking


def distinct_positions(order: np.ndarray, contacts: np.ndarray, jaw: np.ndarray, dist_mm: float, k: int) -> list[int]:
    """Greedy near-duplicate suppression over candidates listed best first; the one home of the rule.

    Walking ``order``, a candidate is dropped when every one of its contacts lies within
    ``dist_mm`` of a contact on the same jaw of one already kept (better) candidate; the walk stops
    once ``k`` are kept (the first is always kept). ``dist_mm <= 0`` keeps every candidate.

    Args:
        order: (N,) positions into ``contacts`` / ``jaw``, best first.
        contacts: (B, m, 3) contact points of every candidate, mm.
        jaw: (B, m) jaw sign of each contact (-1 left, +1 right, see :data:`gafd.grasp_set.JAWS`);
            0 marks a padding slot (no contact: it is neither compared nor matched).
        dist_mm: near-duplicate distance, mm.
        k: how many to keep at most.

    Returns:
        the kept positions (values of ``order``), best first.
    """
    kept: list[int] = []
    for b in order:
        if dist_mm > 0 and kept:
            c = np.asarray(kept)
            d = np.linalg.norm(contacts[b][None, :, None, :] - contacts[c][:, None, :, :], axis=-1)  # (C, m, m)
            same = jaw[b][None, :, None] == jaw[c][:, None, :]
            covered = (np.where(same, d, np.inf).min(axis=2) <= dist_mm) | (jaw[b] == 0)[None, :]
            if covered.all(axis=1).any():
                continue
        kept.append(int(b))
        if len(kept) >= k:
            break
    return kept


def distinct_grasps(grasps: Sequence[GraspSet], dist_mm: float, k: int) -> list[int]:
    """Indices of up to ``k`` grasp sets, best first, none a near-copy of a better kept one.

    ``grasps`` is ranked best first. A grasp set is dropped when every one of its contacts lies
    within ``dist_mm`` (mm) of a contact of an already kept set on the same jaw
    (:func:`distinct_positions`, the grasp stage's own rule); sets may differ in their number of
    contacts. ``dist_mm <= 0`` keeps the first ``k``.

    Returns:
        indices into ``grasps``, increasing.
    """
    if not grasps:
        return []
    m = max(len(g.contacts) for g in grasps)
    contacts = np.zeros((len(grasps), m, 3))
    jaw = np.zeros((len(grasps), m), dtype=np.int64)
    for i, g in enumerate(grasps):
        contacts[i, : len(g.contacts)] = g.contacts
        jaw[i, : len(g.jaw)] = g.jaw
    return distinct_positions(np.arange(len(grasps)), contacts, jaw, dist_mm, k)


def _descend(w: np.ndarray, u: np.ndarray, bound: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """Batched projected subgradient descent of the support function on the unit sphere.

    Every iterate's support value is a valid upper bound on epsilon; returns the smallest seen and
    its direction. w: (T, M, 6); u: (T, 6) unit start directions; bound: (T,) current bounds.
    """
    best_u = u.copy()
    best = bound.copy()
    T = len(w)
    ar = np.arange(T)
    for it in range(iters):
        h = np.matmul(w, u[:, :, None])[:, :, 0]
        a = h.argmax(axis=1)
        hv = h[ar, a]
        better = hv < best
        best[better] = hv[better]
        best_u[better] = u[better]
        g = w[ar, a] - hv[:, None] * u
        gn = np.linalg.norm(g, axis=1, keepdims=True)
        step = 0.5 / (1.0 + it) * np.maximum(best, 1e-12)[:, None] / np.maximum(gn, 1e-12)
        u = u - step * g
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    return best, best_u


def rank_candidates(
    wrenches: np.ndarray,
    *,
    top: int,
    tolerance: float,
    contact_points: np.ndarray,
    jaw: np.ndarray,
    dedup_mm: float,
    max_hulls: int,
    batch: int = 8,
    lookahead: int = 64,
    n_random_dirs: int = 128,
    facets_per_hull: int = 2,
    descent_iters: int = 12,
    max_learned: int = 2048,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Bound-and-prune search for the top K epsilons of a batch of wrench sets.

    Every candidate starts with the support bound over fixed directions. Then, lazily: the
    ``lookahead`` candidates with the highest bounds are tightened (the nearest-facet normals
    of every exact hull so far, then a few steps of subgradient descent), and the best ``batch``
    of them get an exact hull; a candidate's bound is tightened only when it comes to the top.
    Every bound stays a valid upper bound, so the search stops exactly when the highest pending
    bound cannot beat the K-th distinct exact epsilon by more than ``tolerance``.

    Args:
        wrenches: (B, M, 6) wrench sets, each in its own grasp frame.
        top: K.
        tolerance: relative tie tolerance (0: exact).
        contact_points: (B, k, 3) contacts (for near-duplicate suppression), mm.
        jaw: (B, k) jaw of each contact.
        dedup_mm: near-duplicate distance (0: none).
        max_hulls: cap on exact hull evaluations.

    Returns:
        positions of the chosen candidates (best first), their exact epsilons, statistics.
    """
    B = len(wrenches)
    stats: dict[str, float] = {"candidates": B}
    if B == 0:
        return np.zeros(0, np.int64), np.zeros(0), stats
    st = _BoundSearch.start(wrenches, n_random_dirs, stats)
    first_bound = st.bound.copy()
    kth = 0.0
    chosen: list[int] = []
    pending = np.flatnonzero(np.isnan(st.exact))
    while len(pending):
        thr = kth * (1.0 + tolerance) if len(chosen) >= top else 0.0
        if st.hulls >= max_hulls:
            stats["hull_budget_hit"] = 1.0
            break
        look = pending[np.argpartition(-st.bound[pending], min(lookahead, len(pending)) - 1)[:lookahead]]
        look = look[st.bound[look] > thr]
        if len(look) == 0:
            break
        st.tighten(look, max_learned, descent_iters)
        look = look[st.bound[look] > thr]
        if len(look) == 0:
            pending = np.flatnonzero(np.isnan(st.exact) & (st.bound > thr))
            continue
        best_new = st.evaluate(look[np.argsort(-st.bound[look], kind="stable")[:batch]], facets_per_hull)
        if len(chosen) < top or best_new > kth:  # else the greedy distinct set cannot change
            chosen = _best_distinct(st.exact, contact_points, jaw, dedup_mm, top)
            kth = st.exact[chosen[-1]] if len(chosen) >= top else 0.0
        thr = kth * (1.0 + tolerance) if len(chosen) >= top else 0.0
        pending = np.flatnonzero(np.isnan(st.exact) & (st.bound > thr))
    chosen = _best_distinct(st.exact, contact_points, jaw, dedup_mm, top)
    stats["hulls"] = float(st.hulls)
    stats["hull_fraction"] = st.hulls / B
    stats["learned_directions"] = float(len(st.learned))
    if chosen:
        c = np.array(chosen)
        stats["initial_bound_ratio_top"] = float(np.mean(first_bound[c] / st.exact[c]))
    return np.array(chosen, dtype=np.int64), st.exact[chosen], stats


def _best_distinct(exact: np.ndarray, contact_points: np.ndarray, jaw: np.ndarray, dedup_mm: float, top: int) -> list[int]:
    """The greedy distinct top of the candidates evaluated so far (exact epsilon > 0), best first."""
    evaluated = np.flatnonzero(np.nan_to_num(exact, nan=0.0) > 0)
    order = evaluated[np.argsort(-exact[evaluated], kind="stable")]
    return distinct_positions(order, contact_points, jaw, dedup_mm, top)


@dataclass
class _BoundSearch:
    """State of the bound-and-prune search of :func:`rank_candidates` over B candidates.

    Attributes:
        wrenches: (B, M, 6) wrench sets.
        exact: (B,) exact epsilon, NaN where no hull was built yet (0 where closure is impossible).
        bound: (B,) upper bound on epsilon (support value), -inf for rank-deficient sets.
        best_u: (B, 6) direction of each bound.
        seen: (B,) learned directions already applied to each candidate.
        descended: (B,) the subgradient descent has run on the candidate.
        learned: (L, 6) nearest-facet normals of the exact hulls so far.
        hulls: exact hulls built.
    """

    wrenches: np.ndarray
    exact: np.ndarray
    bound: np.ndarray
    best_u: np.ndarray
    seen: np.ndarray
    descended: np.ndarray
    learned: np.ndarray
    hulls: int = 0

    @classmethod
    def start(cls, wrenches: np.ndarray, n_random_dirs: int, stats: dict[str, float]) -> "_BoundSearch":
        """Initial bounds: the support bound over the axes and ``n_random_dirs`` random directions."""
        B = len(wrenches)
        exact = np.full(B, np.nan)
        rank_ok = full_rank(wrenches)
        stats["rank_deficient"] = float((~rank_ok).sum())
        U = np.concatenate([np.eye(6), -np.eye(6), gaussian_directions(n_random_dirs)])
        bound = np.full(B, -np.inf)
        best_u = np.zeros((B, 6))
        act = np.flatnonzero(rank_ok)
        bound[act], arg = support_bound(wrenches[act], U)
        best_u[act] = U[arg]
        stats["closure_possible"] = float((bound > 0).sum())
        exact[bound <= 0] = 0.0
        return cls(wrenches, exact, bound, best_u, np.zeros(B, dtype=np.int64), np.zeros(B, dtype=bool), np.zeros((0, 6)))

    def tighten(self, look: np.ndarray, max_learned: int, descent_iters: int) -> None:
        """Tighten the bounds of ``look``: learned directions not seen yet, then the descent once."""
        learned = self.learned
        stale = look[self.seen[look] < len(learned)]
        if len(stale):
            # only the most recent `max_learned` directions: any subset gives a valid bound
            lo = max(int(self.seen[stale].min()), len(learned) - max_learned)
            nb, na = support_bound(self.wrenches[stale], learned[lo:])
            better = nb < self.bound[stale]
            self.bound[stale[better]] = nb[better]
            self.best_u[stale[better]] = learned[lo:][na[better]]
            self.seen[stale] = len(learned)
        fresh = look[~self.descended[look]]
        if len(fresh) and descent_iters:
            self.bound[fresh], self.best_u[fresh] = _descend(self.wrenches[fresh], self.best_u[fresh], self.bound[fresh], descent_iters)
            self.descended[fresh] = True

    def evaluate(self, take: np.ndarray, facets_per_hull: int) -> float:
        """Exact hulls of ``take``; their nearest facets become learned directions. Returns the best new epsilon."""
        new_dirs = []
        best_new = 0.0
        for b in take:
            e, nrm = hull_epsilon(self.wrenches[b], n_facets=facets_per_hull)
            self.exact[b] = e
            best_new = max(best_new, e)
            self.hulls += 1
            if nrm is not None:
                new_dirs.append(nrm)
        if new_dirs:
            self.learned = np.concatenate([self.learned, *new_dirs])
        return best_new


def _candidate_wrenches(
    part: Part, cand: _Candidates, pts: np.ndarray, nrm: np.ndarray, spec: ContactSpec, p: GraspParams
) -> np.ndarray:
    """(B, M, 6) contact wrenches of every candidate in its own grasp frame (x = axis, z = up,
    origin = centre of mass); pts, nrm: (B, k, 3) contacts (mm) and normals, world frame."""
    R = _local_frames(cand.axis)
    lp = np.einsum("bji,bkj->bki", R, pts - part.center_mass)
    ln = np.einsum("bji,bkj->bki", R, nrm)
    return contact_wrenches(lp, ln, spec.mu, model=spec.model, cone_edges=p.cone_edges, torque_scale=1.0 / part.r_max, torsion_mm=spec.torsion_mm)


def _grasp_set(cand: _Candidates, pts: np.ndarray, nrm: np.ndarray, b: int, epsilon: float, internal: bool = False) -> GraspSet:
    """Candidate b as a :class:`GraspSet` (centre: midpoint of the two jaws' contact centroids)."""
    jw = cand.jaw[b]
    c = 0.5 * (pts[b][jw < 0].mean(axis=0) + pts[b][jw > 0].mean(axis=0))
    return GraspSet(
        contacts=pts[b].copy(), normals=nrm[b].copy(), jaw=jw.copy(), axis=cand.axis[b].copy(),
        center=c, opening_mm=float(cand.opening[b]), epsilon=epsilon, indices=cand.idx[b].copy(), internal=internal,
    )


def payload_reason(part: Part, gripper: Gripper) -> str:
    """Why a part is too heavy for a gripper (its mass, material and the payload), one line."""
    return f"heavier than the payload: {part.mass_kg:.3f} kg ({part.material}) > {gripper.payload_kg:g} kg of the {gripper.name}"


def rank_grasps(
    part: Part,
    gripper: Gripper,
    materials: MaterialTable,
    *,
    finger_material: str = DEFAULT_FINGER_MATERIAL,
    n_points: int | None = None,
    top: int | None = None,
    seed: int | None = None,
    params: GraspParams | None = None,
) -> RankResult:
    """Ranked grasp sets of a part for a parallel-jaw gripper (the grasp stage of Fig. 1).

    Args:
        part: the part in its pose (:func:`gafd.workpiece.make_part`).
        gripper: the gripper (stroke, finger length, jaw face).
        materials: materials table (friction of ``finger_material`` on ``part.material``).
        finger_material: the finger's material.
        n_points, top, seed: override the same fields of ``params``.
        params: every other grasp-stage parameter.

    Returns:
        :class:`RankResult`; ``n_feasible == 0`` with ``reasons`` when nothing is feasible
        (not an error), e.g. ``reasons["payload"]`` for a part heavier than the payload (then
        nothing else is computed: no candidates, no cloud).
    """
    p = params or GraspParams()
    over = {k: v for k, v in (("n_points", n_points), ("top", top), ("seed", seed)) if v is not None}
    if over:
        p = GraspParams(**{**asdict(p), **over})
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    mu = materials.mu(finger_material, part.material)
    spec = contact_model(mu, p.patch_radius_mm)
    if part.mass_kg > gripper.payload_kg:
        timing["total"] = time.perf_counter() - t0
        return RankResult(
            part=part.name, contact=spec, n_candidates=0, n_feasible=0, grasps=[],
            reasons={"payload": payload_reason(part, gripper)}, removed={}, stats={}, timing_s=timing,
        )
    rng = np.random.default_rng(p.seed)
    cloud = point_cloud(part, p.n_points, min_height_mm=gripper.finger_clearance_mm + p.min_tip_below_mm, seed=rng)
    timing["point_cloud"] = time.perf_counter() - t0

    t = time.perf_counter()
    if p.grasp_type == "internal":
        cand, n_cand, removed, reasons = _Candidates(np.zeros((0, 2), np.int64), np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0)), 0, {}, {}
    else:
        cand, n_cand, removed, reasons = _generate(part, cloud, spec, gripper, p, rng)
    icand, n_icand = None, 0
    if p.grasp_type != "external":
        if spec.k == 2:
            icand, n_icand = _filter_internal_pairs(part, cloud, gripper, p, removed, reasons)
        else:
            reasons["internal_contact"] = (
                f"internal: internal grasp sets are made of two soft contacts; the {spec.model} contact model "
                f"(mu = {spec.mu:g}) needs {spec.k}"
            )
    timing["candidates"] = time.perf_counter() - t
    B = len(cand.idx)
    Bi = 0 if icand is None else len(icand.idx)

    t = time.perf_counter()
    grasps: list[GraspSet] = []
    stats: dict[str, float] = {}
    for c, internal in ((cand, False), (icand, True)):
        if c is None or not len(c.idx):
            continue
        pts = cloud.points[c.idx]  # (B, k, 3) world
        nrm = cloud.normals[c.idx]
        w = _candidate_wrenches(part, c, pts, nrm, spec, p)
        timing["internal_wrenches" if internal else "wrenches"] = time.perf_counter() - t
        t = time.perf_counter()
        # many small matrix products: one BLAS thread is ~5x faster than a pool fighting for 2 cores
        with threadpool_limits(limits=1, user_api="blas"):
            chosen, eps, st = rank_candidates(
                w, top=p.top, tolerance=p.tolerance, contact_points=pts, jaw=c.jaw, dedup_mm=p.dedup_mm, max_hulls=p.max_hulls
            )
        stats.update({("internal_" + k if internal else k): v for k, v in st.items()})
        grasps += [_grasp_set(c, pts, nrm, int(b), float(e), internal) for b, e in zip(chosen, eps)]
    if Bi:  # one ranked list: external and internal sets by epsilon (stable: external first on a tie)
        grasps = sorted(grasps, key=lambda g: -g.epsilon)[: p.top]
    if (B or Bi) and not grasps:
        reasons["closure"] = f"none of the {B + Bi} feasible candidates is {spec.closure} closure with {spec.model} contacts"
    timing["ranking"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    return RankResult(
        part=part.name, contact=spec, n_candidates=n_cand, n_feasible=B, grasps=grasps,
        reasons=reasons, removed=removed, stats=stats, timing_s=timing, cloud=cloud,
        n_internal_candidates=n_icand, n_internal_feasible=Bi,
    )
