"""The multi-function merge of the paper's Fig. 2, per jaw, on height-field fingertips.

Procedure (one jaw; the left and the right jaw are merged separately, each with its own order):

1. Every part gets its own fingertip from its own grasp (:func:`gafd.fingertip.fingertip_pair`);
   its Ap and As ("before") feed :func:`paper_order`, the paper's rule, which is only one of the
   orders :func:`merge` accepts (an agent may choose any permutation).
2. All parts share one face grid per jaw, centred on the MAIN part's (the first in the order)
   contact centroid; the face bottom is clipped above the table for every part. Each part is
   placed in the gripper frame by its own grasp, so all grasp centres (TCPs) coincide.
3. The main part makes the blank: ``s = min(u_hit_main, u_front)``.
4. Each next part P, in order: its surface is shifted along u so that its contact point (the
   largest u of its contacts on this jaw) lands on the CURRENT surface at the main contact point
   (the centre node), then ``delta_mm`` further toward the base:
   ``shift = s[centre] - u_contact_P - delta_mm``; then ``s <- min(s, u_hit_P + shift)``.
   A later part is aligned to the surface as it stands after the earlier subtractions, so the
   order matters.
5. Afterwards every part is checked against the finished surfaces: the jaw closes along u until
   it first touches the part, ``advance = min(u_hit_P - s)`` (the jaw displacement from the
   design position toward the part, mm; negative means the jaw stops earlier); the contact
   nodes are ``u_hit_P - s <= advance + tol``. Ap, As, the advance and a few representative
   contact points (the first-touch node, then farthest-point sampling over the contact nodes)
   are reported per jaw, and epsilon_final comes from :func:`gafd.quality.ferrari_canny` on the
   left + right representative contacts in the world frame, about the part's centre of mass.
   ``epsilon_initial`` is the same measure on the part's own (unmerged) fingertips, so a merge
   that spoils a part's contact shows as a drop from ``epsilon_initial`` to ``epsilon_final``
   and from ``ap_before`` to ``ap_after``.

Each jaw closes on its own until it touches (a real parallel gripper couples the jaws; the part
then slides by the difference of the two advances, which is reported, not simulated).

Internal grasps (:attr:`gafd.grasp_set.GraspSet.internal`, the jaws open in a bore) have their
fingertips on the finger's OUTER face (:func:`gafd.fingertip.u_sign`). A finger that serves both
kinds has two contact faces: the external parts are merged as above on the inner face, the
internal parts among themselves on the outer face (each group in the given order restricted to
it, its main part first); the two groups never subtract from each other. :attr:`MergeResult.left`
/ ``right`` are then the external group's fingertips and :attr:`MergeResult.internal_tips` the
internal group's; the finger body (:mod:`gafd.body_internal`) joins them and the clash check
tells whether one face gets in the way of the other group's parts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from gafd.errors import ConfigError, InfeasibleDesign
from gafd.fingertip import (
    MIN_COS,
    bore_columns,
    Fingertip,
    FingertipParams,
    PartSurface,
    build_fingertip,
    carve_surface,
    cast_part,
    face_grid,
    fingertip_pair,
    floor_surface,
    jaw_contact,
    node_weights,
    part_in_gripper_frame,
    table_z,
)
from gafd.grasp_set import JAWS, GraspSet
from gafd.workpiece import farthest_point_sampling

__all__ = [
    "JawContact",
    "MergeParams",
    "MergeResult",
    "PartResult",
    "contact_epsilon",
    "jaw_contacts_after",
    "merge",
    "merge_floor_z",
    "merged_jaw",
    "merged_surface",
    "pair_retention",
    "paper_order",
    "paper_orders",
    "representative_nodes",
    "touch_mask",
]


def paper_order(
    ap_as: Mapping[str, tuple[float, float]], *, tol_mm2: float = 1.0, rel_tol: float = 0.005
) -> list[str]:
    """The paper's order: Ap descending; equal Ap (within tolerance) to the smaller As first.

    Two Ap values are "equal" when they differ by at most ``max(tol_mm2, rel_tol * max(Ap))``.
    Ties are resolved by grouping: parts are scanned in descending Ap and a part joins the current
    group while it is within the tolerance of the group's largest Ap; each group is then sorted by
    As ascending (remaining ties keep the input order).

    Args:
        ap_as: part name -> (Ap, As), mm^2.
        tol_mm2: absolute Ap tolerance, mm^2.
        rel_tol: relative Ap tolerance.

    Returns:
        Part names, main fingertip first.
    """
    names = list(ap_as)
    if not names:
        return []
    ap = np.array([float(ap_as[n][0]) for n in names])
    as_ = np.array([float(ap_as[n][1]) for n in names])
    by_ap = sorted(range(len(names)), key=lambda i: -ap[i])  # stable
    out: list[str] = []
    group: list[int] = []
    for i in by_ap:
        if group:
            lead = ap[group[0]]
            if lead - ap[i] > max(tol_mm2, rel_tol * max(lead, ap[i])):
                out += [names[g] for g in sorted(group, key=lambda g: as_[g])]
                group = []
        group.append(i)
    out += [names[g] for g in sorted(group, key=lambda g: as_[g])]
    return out


@dataclass(frozen=True)
class MergeParams:
    """Parameters of the merge and of the post-merge quality check.

    Attributes:
        fingertip: the fingertip parameters (face, resolution, imprint, tolerance...).
        delta_mm: each subtracted part is moved this far beyond the current surface, toward the
            fingertip base, mm.
        n_contacts_per_jaw: representative contact points kept per jaw for epsilon.
        mu: friction coefficient finger/part.
        model: contact model, ``"soft"``, ``"hard"`` or ``"frictionless"``.
        cone_edges: friction pyramid edges.
        torque_scale: torque factor, 1/mm; None: 1 / r_max of each part (largest distance from the
            centre of mass to a vertex), GAFD's characteristic length.
        torsion_mm: soft-contact torsion coefficient, mm; None: the quality module's default.
    """

    fingertip: FingertipParams = field(default_factory=FingertipParams)
    delta_mm: float = 0.5
    n_contacts_per_jaw: int = 4
    mu: float = 0.5
    model: str = "soft"
    cone_edges: int = 8
    torque_scale: float | None = None
    torsion_mm: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delta_mm) and self.delta_mm >= 0):
            raise ConfigError(f"MergeParams.delta_mm must be a finite number >= 0, got {self.delta_mm!r}")
        if int(self.n_contacts_per_jaw) < 1:
            raise ConfigError(f"MergeParams.n_contacts_per_jaw must be >= 1, got {self.n_contacts_per_jaw!r}")
        if self.model not in ("soft", "hard", "frictionless"):
            raise ConfigError(f"MergeParams.model must be 'soft', 'hard' or 'frictionless', got {self.model!r}")
        if not (math.isfinite(self.mu) and self.mu >= 0):
            raise ConfigError(f"MergeParams.mu must be a finite number >= 0, got {self.mu!r}")


@dataclass
class JawContact:
    """What one jaw's fingertip still does for one part.

    Attributes:
        ap_mm2: projected contact area, mm^2.
        as_mm2: true contact area, mm^2.
        advance_mm: jaw displacement along u from the design position until first touch, mm
            (nan where the jaw face never meets the part).
        jaw_x_mm: gripper-frame x of the fingertip base plane at first touch, mm.
        n_nodes: number of contact nodes.
        points: (n, 3) representative contact points on the part, world frame, mm.
        normals: (n, 3) outward part normals there, world frame.
    """

    ap_mm2: float
    as_mm2: float
    advance_mm: float
    jaw_x_mm: float
    n_nodes: int
    points: np.ndarray
    normals: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "ap_mm2": float(self.ap_mm2), "as_mm2": float(self.as_mm2),
            "advance_mm": float(self.advance_mm), "jaw_x_mm": float(self.jaw_x_mm),
            "n_nodes": int(self.n_nodes),
            "points": np.round(self.points, 4).tolist(), "normals": np.round(self.normals, 6).tolist(),
        }


@dataclass
class PartResult:
    """One part's figures before and after the merge.

    Attributes:
        name: part name.
        ap_before, as_before: jaw name -> Ap / As on the part's own fingertip, mm^2.
        before: jaw name -> :class:`JawContact` on the part's own fingertip.
        after: jaw name -> :class:`JawContact` on the merged fingertip.
        shift_mm: jaw name -> u shift applied to the part when it was subtracted (None for the
            main part of that jaw), mm.
        epsilon_initial: epsilon on the own fingertips' representative contacts.
        epsilon_final: epsilon on the merged fingertips' representative contacts.
    """

    name: str
    ap_before: dict[str, float]
    as_before: dict[str, float]
    before: dict[str, JawContact]
    after: dict[str, JawContact]
    shift_mm: dict[str, float | None]
    epsilon_initial: float
    epsilon_final: float

    @property
    def ap_after(self) -> dict[str, float]:
        """jaw name -> Ap on the merged fingertip, mm^2."""
        return {k: v.ap_mm2 for k, v in self.after.items()}

    @property
    def as_after(self) -> dict[str, float]:
        """jaw name -> As on the merged fingertip, mm^2."""
        return {k: v.as_mm2 for k, v in self.after.items()}

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "name": self.name,
            "ap_before": self.ap_before, "as_before": self.as_before,
            "ap_after": self.ap_after, "as_after": self.as_after,
            "shift_mm": self.shift_mm,
            "epsilon_initial": float(self.epsilon_initial), "epsilon_final": float(self.epsilon_final),
            "after": {k: v.to_dict() for k, v in self.after.items()},
        }


@dataclass
class MergeResult:
    """Output of :func:`merge`.

    Attributes:
        left, right: the merged fingertips (grid centred on each jaw's main contact).
        parts: part name -> :class:`PartResult`.
        order_left, order_right: the subtraction orders used (main part first).
        initial: part name -> (left, right) own fingertips.
        internal_tips: jaw name -> the internal group's merged fingertip when the design mixes
            internal and external grasps (empty otherwise: ``left`` / ``right`` serve every part).
        internal_parts: names of the parts held by an internal grasp.
    """

    left: Fingertip
    right: Fingertip
    parts: dict[str, PartResult]
    order_left: list[str]
    order_right: list[str]
    initial: dict[str, tuple[Fingertip, Fingertip]]
    internal_tips: dict[str, Fingertip] = field(default_factory=dict)
    internal_parts: tuple[str, ...] = ()

    def fingertip(self, jaw: str) -> Fingertip:
        """The merged fingertip of ``"left"`` or ``"right"`` (the external group's in a mixed design)."""
        return self.left if jaw == "left" else self.right

    def fingertips(self, jaw: str) -> list[Fingertip]:
        """Every merged fingertip of a jaw: one, or (mixed design) the external then the internal one."""
        return [self.fingertip(jaw)] + ([self.internal_tips[jaw]] if jaw in self.internal_tips else [])

    def fingertip_of(self, name: str, jaw: str) -> Fingertip:
        """The merged fingertip of a jaw that holds part ``name``."""
        if name in self.internal_parts and jaw in self.internal_tips:
            return self.internal_tips[jaw]
        return self.fingertip(jaw)

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "order_left": list(self.order_left), "order_right": list(self.order_right),
            "n_floor": {"left": self.left.n_floor, "right": self.right.n_floor},
            "parts": {k: v.to_dict() for k, v in self.parts.items()},
        }


def representative_nodes(mask: np.ndarray, y: np.ndarray, z: np.ndarray, first: int, n: int) -> np.ndarray:
    """Up to ``n`` contact nodes spread over a region: ``first``, then farthest-point sampling.

    Args:
        mask: (ny, nz) bool contact nodes.
        y, z: node coordinates, mm.
        first: flat index of the first node (must be in the mask).
        n: how many.

    Returns:
        Flat node indices (m,), m = min(n, mask.sum()); deterministic.
    """
    cand = np.flatnonzero(mask.ravel())
    if cand.size == 0:
        return cand
    Y, Z = np.meshgrid(y, z, indexing="ij")
    pts = np.column_stack([Y.ravel()[cand], Z.ravel()[cand]])
    k = int(np.flatnonzero(cand == first)[0]) if np.any(cand == first) else 0
    # the nodes of a grid are distinct, so every one of the min(n, m) picks is a new node
    return cand[farthest_point_sampling(pts, min(n, cand.size), start=k)]


def touch_mask(surface: np.ndarray, u_hit: np.ndarray, tol: float) -> tuple[np.ndarray, int, float] | None:
    """Where a jaw with fingertip ``surface`` touches a part once it has closed until first touch.

    Args:
        surface: (ny, nz) fingertip surface depth u, mm.
        u_hit: (ny, nz) the part's depth on the same grid, ``inf`` where a ray misses, mm.
        tol: contact tolerance, mm.

    Returns:
        (contact mask (ny, nz) bool, flat index of the first-touch node, advance mm), or None
        when the part is nowhere under the face.
    """
    gap = u_hit - surface
    finite = np.isfinite(gap)
    if not finite.any():
        return None
    g = np.where(finite, gap, np.inf)
    first = int(np.argmin(g))
    advance = float(g.ravel()[first])
    return g <= advance + tol, first, advance


def merged_surface(
    u_hit: Mapping[str, np.ndarray], u_contact: Mapping[str, float], order: Sequence[str],
    center_index: tuple[int, int], u_front: float, res_mm: float, delta_mm: float,
) -> tuple[np.ndarray, dict[str, float | None]]:
    """Steps 3-4 of the merge on one jaw: the blank from the main part, then each next part.

    Args:
        u_hit: part name -> (ny, nz) depth of the part on the jaw's face grid, mm.
        u_contact: part name -> jaw-local depth of its contact point (:func:`jaw_contact`), mm.
        order: subtraction order, main part first.
        center_index: the centre node (the main part's contact centroid).
        u_front: the blank's front face, mm.
        res_mm: grid spacing, mm.
        delta_mm: each next part is placed this far beyond the current surface, mm.

    Returns:
        ((ny, nz) surface before the floor is applied, part name -> its shift along u (None for
        the main part)), mm.
    """
    s = carve_surface(u_hit[order[0]], u_front, res_mm)
    shifts: dict[str, float | None] = {order[0]: None}
    for n in order[1:]:
        shift = float(s[center_index] - u_contact[n] - delta_mm)
        s = np.minimum(s, carve_surface(u_hit[n] + shift, np.inf, res_mm))
        shifts[n] = shift
    return s, shifts


def jaw_contacts_after(
    tip: Fingertip, ps: PartSurface, grasp: GraspSet, *, tol: float, n_points: int
) -> JawContact:
    """Close one jaw with fingertip ``tip`` on a part until first touch, and measure the contact.

    Args:
        tip: the (merged or own) fingertip.
        ps: the part's :class:`PartSurface` on ``tip``'s grid.
        grasp: the part's grasp (its gripper frame maps the contacts back to the world).
        tol: contact tolerance, mm.
        n_points: representative contacts kept.
    """
    touch = touch_mask(tip.surface, ps.u_hit, tol)
    if touch is None:
        return JawContact(0.0, 0.0, float("nan"), float("nan"), 0, np.zeros((0, 3)), np.zeros((0, 3)))
    mask, first, advance = touch
    w = node_weights(len(tip.y), len(tip.z), tip.res_mm)
    ap = float(w[mask].sum())
    as_ = float((w[mask] / np.maximum(ps.cos[mask], MIN_COS)).sum())
    sel = representative_nodes(mask, tip.y, tip.z, first, n_points)
    iy, iz = np.unravel_index(sel, mask.shape)
    x = tip.x_of(ps.u_hit[iy, iz])
    p_g = np.column_stack([x, tip.y[iy], tip.z[iz]])
    n_g = ps.normals[iy, iz]
    T = grasp.gripper_frame()
    return JawContact(
        ap_mm2=ap, as_mm2=as_, advance_mm=advance,
        jaw_x_mm=float(tip.x_of(tip.u_base + advance)), n_nodes=int(mask.sum()),
        points=p_g @ T[:3, :3].T + T[:3, 3], normals=n_g @ T[:3, :3].T,
    )


def contact_epsilon(part: trimesh.Trimesh, left: JawContact, right: JawContact, params: MergeParams) -> float:
    """Ferrari-Canny epsilon on the left + right representative contacts (0 if a jaw has none)."""
    if left.points.shape[0] == 0 or right.points.shape[0] == 0:
        return 0.0
    from gafd.quality import ferrari_canny  # local: quality is a sibling stage

    com = np.asarray(part.center_mass, dtype=float)
    ts = params.torque_scale
    if ts is None:
        ts = 1.0 / max(float(np.linalg.norm(part.vertices - com, axis=1).max()), 1e-9)
    pts = np.concatenate([left.points, right.points])[None]
    nrm = np.concatenate([left.normals, right.normals])[None]
    eps = ferrari_canny(
        pts, nrm, params.mu, model=params.model, cone_edges=params.cone_edges, torque_scale=ts,
        center=com, torsion_mm=params.torsion_mm,
    )
    return float(np.asarray(eps).ravel()[0])


def _check_order(order: Sequence[str] | None, names: list[str], jaw: str, default: list[str]) -> list[str]:
    if order is None:
        return default
    order = list(order)
    if sorted(order) != sorted(names) or len(set(order)) != len(order):
        raise ConfigError(
            f"order_{jaw} must be a permutation of the part names {sorted(names)}, got {order}"
        )
    return order


def _jaw_paper_order(initial: Mapping[str, tuple[Fingertip, Fingertip]], k: int) -> list[str]:
    """The paper's order of one jaw (``k``: 0 left, 1 right) from the parts' own fingertips."""
    return paper_order({n: (tips[k].projected_area_mm2(), tips[k].true_area_mm2()) for n, tips in initial.items()})


def paper_orders(
    parts: Mapping[str, trimesh.Trimesh], grasps: Mapping[str, GraspSet], params: MergeParams | None = None
) -> dict[str, list[str]]:
    """The subtraction orders :func:`merge` chooses when none is given, without merging (e.g. for a
    merge that failed): ``{"left": [...], "right": [...]}``, main part first.

    Raises:
        InfeasibleDesign: a part's own fingertips cannot be made (no order can help then).
    """
    fp = (params or MergeParams()).fingertip
    initial = {n: fingertip_pair(parts[n], grasps[n], fp, name=n) for n in parts}
    return {jname: _jaw_paper_order(initial, 0 if j < 0 else 1) for jname, j in JAWS.items()}


def merge(
    parts: Mapping[str, trimesh.Trimesh],
    grasps: Mapping[str, GraspSet],
    order_left: Sequence[str] | None = None,
    order_right: Sequence[str] | None = None,
    params: MergeParams | None = None,
    part_params: Mapping[str, MergeParams] | None = None,
) -> MergeResult:
    """Merge the fingertips of several parts into one left and one right fingertip (Fig. 2).

    Args:
        parts: name -> part mesh in the world frame (resting on the table), mm.
        grasps: name -> the part's chosen grasp set.
        order_left, order_right: subtraction orders (permutations of the names, main part
            first); None: :func:`paper_order` on that jaw's own-fingertip (Ap, As).
        params: :class:`MergeParams`.
        part_params: per-part overrides used for that part's epsilon (its own friction and
            contact model when the parts are of different materials).

    Returns:
        The :class:`MergeResult`.

    Raises:
        ConfigError: names of parts, grasps and orders disagree.
        InfeasibleDesign: a grasp has no contact on a jaw, or a contact is too close to the table.
    """
    params = params or MergeParams()
    fp = params.fingertip
    names = list(parts)
    if not names:
        raise ConfigError("merge needs at least one part")
    if sorted(grasps) != sorted(names):
        raise ConfigError(f"parts {sorted(names)} and grasps {sorted(grasps)} must have the same names")
    meshes_g = {n: part_in_gripper_frame(parts[n], grasps[n]) for n in names}
    initial: dict[str, tuple[Fingertip, Fingertip]] = {}
    for n in names:
        initial[n] = fingertip_pair(parts[n], grasps[n], fp, mesh_g=meshes_g[n], name=n)

    internal = tuple(n for n in names if grasps[n].internal)
    groups = [g for g in ([n for n in names if not grasps[n].internal], list(internal)) if g]
    orders: dict[str, list[str]] = {}
    merged: list[dict[str, Fingertip]] = [{} for _ in groups]  # per group: jaw name -> fingertip
    surfaces: dict[str, dict[str, PartSurface]] = {jn: {} for jn in JAWS}
    shifts: dict[str, dict[str, float | None]] = {n: {} for n in names}
    z_min = merge_floor_z(grasps, fp)
    for jname, j in JAWS.items():
        k = 0 if j < 0 else 1
        default = _jaw_paper_order(initial, k)
        order = _check_order(order_left if j < 0 else order_right, names, jname, default)
        orders[jname] = order
        for gi, group in enumerate(groups):
            sub = [n for n in order if n in group]
            merged[gi][jname], ps, sh = _merged_fingertip(j, sub, {n: meshes_g[n] for n in group}, grasps, params, z_min)
            surfaces[jname].update(ps)
            for n, v in sh.items():
                shifts[n][jname] = v

    def tips_of(n: str) -> dict[str, Fingertip]:
        return merged[len(groups) - 1] if grasps[n].internal else merged[0]

    results = {
        n: _part_result(n, parts[n], grasps[n], initial[n], tips_of(n), {jn: surfaces[jn][n] for jn in JAWS}, shifts[n],
                        (part_params or {}).get(n, params), params)
        for n in names
    }
    return MergeResult(
        left=merged[0]["left"], right=merged[0]["right"], parts=results,
        order_left=orders["left"], order_right=orders["right"], initial=initial,
        internal_tips=dict(merged[1]) if len(groups) > 1 else {}, internal_parts=internal,
    )


def merge_floor_z(grasps: Mapping[str, GraspSet], fp: FingertipParams) -> float:
    """The lowest height of every merged fingertip's face grid: above the table for every part
    (``table_z + min_height_above_table_mm``, gripper frame, mm), the value :func:`merge` uses."""
    return max(table_z(g) + fp.min_height_above_table_mm for g in grasps.values())


def merged_jaw(
    jaw: int | str, order: Sequence[str], meshes_g: Mapping[str, trimesh.Trimesh], grasps: Mapping[str, GraspSet],
    params: MergeParams, z_min: float,
) -> tuple[Fingertip, dict[str, PartSurface]]:
    """One jaw's merged fingertip and every part's cast on its grid, exactly as :func:`merge`
    builds them (each jaw depends only on its own order: a search over orders can merge each
    jaw's orders once and combine them).

    Args:
        jaw: -1 / ``"left"`` or +1 / ``"right"``.
        order: subtraction order (part names, main part first).
        meshes_g: name -> the part in the gripper frame of its own grasp (:func:`part_in_gripper_frame`),
            in the job's part order.
        grasps: name -> the part's grasp set.
        params: the merge parameters (:func:`merge`'s ``params``).
        z_min: :func:`merge_floor_z` of the grasps.

    The part's contacts after the merge are ``jaw_contacts_after(tip, surfaces[name], grasp,
    tol=params.fingertip.contact_tol_mm, n_points=params.n_contacts_per_jaw)``.

    Raises:
        InfeasibleDesign: the main part's grasp has no contact on this jaw, or the face grid does
            not fit above the table.
    """
    j = jaw if isinstance(jaw, int) and not isinstance(jaw, bool) else JAWS[str(jaw)]
    tip, surfaces, _ = _merged_fingertip(int(j), order, meshes_g, grasps, params, z_min)
    return tip, surfaces


def _merged_fingertip(
    j: int, order: Sequence[str], meshes_g: Mapping[str, trimesh.Trimesh], grasps: Mapping[str, GraspSet],
    params: MergeParams, z_min: float,
) -> tuple[Fingertip, dict[str, PartSurface], dict[str, float | None]]:
    """The merged fingertip of jaw ``j`` (subtraction ``order``, main part first).

    Returns the fingertip, every part's cast on its grid (name -> surface) and each later
    part's shift (name -> mm, None where it was not shifted; see :func:`merged_surface`).
    """
    fp = params.fingertip
    names = list(meshes_g)
    main = order[0]
    c_yz, u_c = jaw_contact(grasps[main], j)
    y, z, ci = face_grid(c_yz, fp, z_min)
    internal = bool(grasps[main].internal)
    ps = {n: cast_part(meshes_g[n], j, y, z, internal) for n in names}
    u_front = u_c + fp.imprint_mm
    u_base = u_front - fp.tip_thickness_mm
    if internal:  # the face no wider than the main part's bore allows
        lo, hi = bore_columns(ps[main].u_hit, u_base, fp, ci[0])
        y, ci = y[lo:hi], (ci[0] - lo, ci[1])
        ps = {n: PartSurface(v.jaw, v.u_hit[lo:hi], v.normals[lo:hi], v.cos[lo:hi]) for n, v in ps.items()}
    s, sh = merged_surface(
        {n: ps[n].u_hit for n in names}, {n: jaw_contact(grasps[n], j)[1] for n in order}, order,
        ci, u_front, fp.res_mm, params.delta_mm,
    )
    s, n_floor = floor_surface(s, u_base, fp)
    tip = Fingertip(
        jaw=j, y=y, z=z, surface=s, u_front=u_front, u_base=u_base, res_mm=fp.res_mm,
        center_index=ci, u_contact=u_c, frame=grasps[main].gripper_frame(), part=ps[main],
        n_floor=n_floor, contact_tol_mm=fp.contact_tol_mm, name="+".join(order), internal=internal,
    )
    return tip, ps, sh


def _part_result(
    n: str, part: trimesh.Trimesh, grasp: GraspSet, initial: tuple[Fingertip, Fingertip], merged: Mapping[str, Fingertip],
    surfaces: Mapping[str, PartSurface], shifts: dict[str, float | None], own: MergeParams, params: MergeParams,
) -> PartResult:
    """One part's contacts and epsilon on its own fingertips (before) and on the merged ones (after).

    ``surfaces``: jaw name -> the part's cast on that merged fingertip's grid; ``own``: the part's
    own parameters for its epsilon (friction, contact model).
    """
    tol, npts = params.fingertip.contact_tol_mm, int(params.n_contacts_per_jaw)
    before = {
        jn: jaw_contacts_after(initial[k], initial[k].part, grasp, tol=tol, n_points=npts)  # type: ignore[arg-type]
        for k, jn in enumerate(JAWS)
    }
    after = {jn: jaw_contacts_after(merged[jn], surfaces[jn], grasp, tol=tol, n_points=npts) for jn in JAWS}
    return PartResult(
        name=n,
        ap_before={jn: initial[k].projected_area_mm2() for k, jn in enumerate(JAWS)},
        as_before={jn: initial[k].true_area_mm2() for k, jn in enumerate(JAWS)},
        before=before, after=after, shift_mm=shifts,
        epsilon_initial=contact_epsilon(part, before["left"], before["right"], own),
        epsilon_final=contact_epsilon(part, after["left"], after["right"], own),
    )


def _own_ap(mesh_g: trimesh.Trimesh, grasp: GraspSet, j: int, fp: FingertipParams) -> float:
    """Ap of a part on its own fingertip of jaw j (the ``ap_before`` of :func:`merge`), mm^2."""
    # build_fingertip reads its world-frame ``part`` only to make ``mesh_g``, which is given here
    return build_fingertip(mesh_g, grasp, j, fp, mesh_g=mesh_g).projected_area_mm2()


def pair_retention(
    first: tuple[trimesh.Trimesh, GraspSet],
    later: Sequence[tuple[trimesh.Trimesh, GraspSet]],
    params: MergeParams | None = None,
    ap_own: Sequence[tuple[float, float]] | None = None,
    ap_first: tuple[float, float] | None = None,
) -> np.ndarray:
    """How much contact two parts keep when a later part's cavity is merged after ``first``'s.

    For each part B of ``later``, the two-part merge with order [first, B] (steps 2-5 of
    :func:`merge` on each jaw, without the representative contacts and epsilon): the share of
    each part's projected contact area Ap that is left, against the part's own-fingertip Ap (the
    ``ap_before`` of :func:`merge`; the exact ratio the merge reports for the pair). Measured
    (``bench/bench_env.py``, case study 1): 2.3 ms per ordered pair with both jaws, against 77 ms
    for a :func:`merge` of the pair (34x; the merge's time goes mostly into epsilon).

    Args:
        first: (the part mesh in its grasp's gripper frame, :func:`part_in_gripper_frame`; the grasp).
        later: the same for each part merged after it.
        params: merge parameters (face, resolution, imprint, floor, delta, contact tolerance).
        ap_own: optional (left, right) own-fingertip Ap of each part of ``later``, mm^2
            (computed when not given).
        ap_first: the same for ``first``.

    Returns:
        (2, len(later), 2) array ``r[jaw, b, who]``: jaw 0 left, 1 right; who 0 = ``first``'s
        share, 1 = B's share; each clipped to [0, 1]. 0 where the pair cannot share the jaw (a
        grasp without a contact on that jaw, a contact below the face's lowest row).
    """
    params = params or MergeParams()
    fp = params.fingertip
    tol = fp.contact_tol_mm
    mesh_a, grasp_a = first
    out = np.zeros((2, len(later), 2))
    for k, j in enumerate(JAWS.values()):
        try:
            c_yz, u_c = jaw_contact(grasp_a, j)
        except InfeasibleDesign:
            continue
        u_front = u_c + fp.imprint_mm
        u_base = u_front - fp.tip_thickness_mm
        a0 = float(ap_first[k]) if ap_first is not None else _own_ap(mesh_a, grasp_a, j, fp)
        cast_a: dict[int, np.ndarray] = {}  # rows kept by the table clip -> first's cast
        for b, (mesh_b, grasp_b) in enumerate(later):
            if bool(grasp_b.internal) != bool(grasp_a.internal):  # opposite faces: nothing is subtracted
                out[k, b] = 1.0
                continue
            try:
                _, u_cb = jaw_contact(grasp_b, j)
                z_min = max(table_z(grasp_a), table_z(grasp_b)) + fp.min_height_above_table_mm
                y, z, ci = face_grid(c_yz, fp, z_min)
                b0 = float(ap_own[b][k]) if ap_own is not None else _own_ap(mesh_b, grasp_b, j, fp)
            except InfeasibleDesign:
                continue
            w = node_weights(len(y), len(z), fp.res_mm)
            if len(z) not in cast_a:
                cast_a[len(z)] = cast_part(mesh_a, j, y, z, bool(grasp_a.internal)).u_hit
            ha = cast_a[len(z)]
            hb = cast_part(mesh_b, j, y, z, bool(grasp_b.internal)).u_hit
            s, _ = merged_surface({"a": ha, "b": hb}, {"a": u_c, "b": u_cb}, ["a", "b"], ci, u_front, fp.res_mm, params.delta_mm)
            s, _ = floor_surface(s, u_base, fp)
            ta, tb = touch_mask(s, ha, tol), touch_mask(s, hb, tol)
            a1 = float(w[ta[0]].sum()) if ta is not None else 0.0
            b1 = float(w[tb[0]].sum()) if tb is not None else 0.0
            out[k, b, 0] = a1 / a0 if a0 > 0 else 0.0
            out[k, b, 1] = b1 / b0 if b0 > 0 else 0.0
    return np.clip(out, 0.0, 1.0)
