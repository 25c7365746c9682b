"""Grasp candidates of a prepared design job and their features (what a policy sees of it).

For every part of a :class:`gafd.pipeline.Prepared` job: its top-K distinct ranked grasp sets
(:func:`distinct`), each with its own-fingertip figures (Ap, As, epsilon on the fingertips built
for that grasp alone: :func:`own_fingertip_figures`) and a named feature row
(:class:`CandidateFeatures`); per part a :class:`PartFeatures` row; per task the pairwise merge
shares of every two candidates of two parts (:func:`pair_shares`, from
:func:`gafd.multifunction.pair_retention`); and, for a decision in progress, the features of each
action (:func:`action_features`, :class:`ActionFeatures`).

Every figure comes from the pipeline's own functions: the merge parameters from
:func:`gafd.pipeline.merge_params` (those :func:`gafd.pipeline.build_design` uses), the fingertips
from :func:`gafd.fingertip.fingertip_pair`, the contacts and epsilon from
:mod:`gafd.multifunction`. Each feature table is a frozen dataclass whose fields, in order, are the
entries of the observation vector; a field's ``low`` / ``high`` metadata are its bounds (values are
clipped to them) and the ``*_FEATURES`` tuples and ``*_INDEX`` mappings are derived from it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from gafd.cache import file_fingerprint
from gafd.design_config import DesignConfig
from gafd.errors import GafdError
from gafd.fingertip import fingertip_pair, part_in_gripper_frame
from gafd.grasp import distinct_grasps
from gafd.grasp_set import JAWS, GraspSet
from gafd.multifunction import MergeParams, contact_epsilon, jaw_contacts_after, pair_retention, paper_order
from gafd.pipeline import Prepared, build_design, merge_params

__all__ = [
    "ACTION_FEATURES", "ACTION_INDEX", "CANDIDATE_FEATURES", "CANDIDATE_INDEX", "EPS_SCALE",
    "EPS_SCALE_FINGERTIP", "PART_FEATURES", "PART_INDEX", "SOLO_FEATURES", "ActionFeatures", "Candidate",
    "CandidateFeatures", "PartFeatures", "TaskFeatures", "action_features", "candidate_key",
    "SoloFeatures", "epsilon_score", "own_fingertip_figures", "pair_shares", "paper_next", "part_candidates", "solo_figures", "task_features",
]

#: grasp-stage (point-contact) epsilon values are divided by this before clipping to [0, 1]
EPS_SCALE = 0.1
#: own-fingertip epsilon values (on the fingertip's contact patches) are divided by this
EPS_SCALE_FINGERTIP = 0.5


def _feature(low: float, high: float) -> Any:
    return field(metadata={"low": float(low), "high": float(high)})


@dataclass(frozen=True)
class CandidateFeatures:
    """Features of one grasp slot of a part (``observation["candidates"][part, slot, :]``)."""

    valid: float = _feature(0, 1)                # 1 where the slot holds a grasp set
    epsilon_rel: float = _feature(0, 1)          # grasp-stage epsilon / the part's best among its slots
    epsilon: float = _feature(0, 1)              # grasp-stage epsilon / EPS_SCALE, clipped
    epsilon_initial_rel: float = _feature(0, 1)  # epsilon on its own fingertips / the part's best
    fingertip_ok: float = _feature(0, 1)         # its own fingertips could be built
    opening: float = _feature(0, 1)              # jaw opening / gripper's largest opening
    center_x: float = _feature(-1, 1)            # grasp centre minus the centre of mass, x / r_max
    center_y: float = _feature(-1, 1)            # ... y / r_max
    center_z: float = _feature(0, 1)             # grasp centre height / part height
    axis_cos: float = _feature(-1, 1)            # closing axis direction (world xy)
    axis_sin: float = _feature(-1, 1)
    ap_left: float = _feature(0, 1)              # own-fingertip projected contact area / jaw face area
    ap_right: float = _feature(0, 1)
    as_left: float = _feature(0, 2)              # own-fingertip true contact area / jaw face area, clipped
    as_right: float = _feature(0, 2)
    n_contacts: float = _feature(0, 1)           # contacts in the set / 7


@dataclass(frozen=True)
class PartFeatures:
    """Features of one part of the task (``observation["parts"][part, :]``; padding rows are 0)."""

    present: float = _feature(0, 1)              # 1 for the task's parts, 0 for padding
    mass: float = _feature(0, 1)                 # mass / gripper payload
    height: float = _feature(0, 2)               # height / gripper's max finger length, clipped
    extent_x: float = _feature(0, 3)             # posed bounding box / largest opening, clipped
    extent_y: float = _feature(0, 3)
    extent_z: float = _feature(0, 3)
    n_slots: float = _feature(0, 1)              # grasp sets offered / K
    model_frictionless: float = _feature(0, 1)   # contact model one-hot
    model_hard: float = _feature(0, 1)
    model_soft: float = _feature(0, 1)
    mu: float = _feature(0, 1)                   # friction coefficient / 2, clipped
    epsilon_best: float = _feature(0, 1)         # best own-fingertip epsilon / EPS_SCALE_FINGERTIP, clipped


@dataclass(frozen=True)
class ActionFeatures:
    """Features of each action of the decision at hand (``observation["action_features"][a, :]``).

    What taking action ``a`` now does, from the pairwise merge figures
    (:func:`gafd.multifunction.pair_retention`: the share of a part's own-fingertip Ap that a
    two-part merge leaves). "keep(x -> y)" is the mean of both parts' shares when y's cavity is
    merged after x's; "best" the larger of the two orders; shares and keeps are per jaw. Features
    of the other phase, and of masked actions, are 0.
    """

    grasp_epsilon_rel: float = _feature(0, 1)          # grasp phase: slot a's epsilon / the part's best
    grasp_epsilon_initial_rel: float = _feature(0, 1)  # ... its own-fingertip epsilon / the part's best
    grasp_with_chosen: float = _feature(0, 1)          # ... mean over jaws of min over parts already chosen of best keep
    grasp_with_rest: float = _feature(0, 1)            # ... the same over parts still to choose, each at its best slot
    order_placed_keep: float = _feature(0, 1)          # order phase: min share the placed parts keep if part a comes next
    order_self_keep: float = _feature(0, 1)            # ... min share part a keeps after the placed parts
    order_self_before_rest: float = _feature(0, 1)     # ... min share part a keeps with each unplaced part after it
    order_rest_after_self: float = _feature(0, 1)      # ... min share each unplaced part keeps after part a
    order_ap: float = _feature(0, 1)                   # ... part a's own-fingertip Ap on this jaw / jaw face area
    paper_choice: float = _feature(0, 1)               # 1 for the paper's decision now (baseline_action)


@dataclass(frozen=True)
class SoloFeatures:
    """What the design of one part alone with one grasp slot gives (v2's extra columns of
    ``observation["candidates"][part, slot, :]``; :func:`solo_figures`)."""

    #: the one-part design is feasible (fingers built, collision-free, closure kept)
    solo_feasible: float = _feature(0, 1)
    #: both fingers of the one-part design could be built
    solo_built: float = _feature(0, 1)
    #: clip(epsilon_final / the part's best own-fingertip epsilon, 0, 1) on the one-part design
    solo_epsilon: float = _feature(0, 1)
    #: the part passes the one-part design's clash check
    solo_collision_free: float = _feature(0, 1)


def _table(cls: type) -> tuple[tuple[str, float, float], ...]:
    return tuple((f.name, f.metadata["low"], f.metadata["high"]) for f in dataclasses.fields(cls))


def _index(cls: type) -> Mapping[str, int]:
    return MappingProxyType({f.name: j for j, f in enumerate(dataclasses.fields(cls))})


#: (name, low, high) of each per-candidate feature, in order (observation["candidates"][..., j])
CANDIDATE_FEATURES: tuple[tuple[str, float, float], ...] = _table(CandidateFeatures)
#: (name, low, high) of each per-part feature (observation["parts"][..., j])
PART_FEATURES: tuple[tuple[str, float, float], ...] = _table(PartFeatures)
#: (name, low, high) of each per-action feature (observation["action_features"][a, j])
ACTION_FEATURES: tuple[tuple[str, float, float], ...] = _table(ActionFeatures)
#: (name, low, high) of each one-part design figure (v2: appended to the candidate features)
SOLO_FEATURES: tuple[tuple[str, float, float], ...] = _table(SoloFeatures)
#: feature name -> its position in the observation's last axis
CANDIDATE_INDEX: Mapping[str, int] = _index(CandidateFeatures)
PART_INDEX: Mapping[str, int] = _index(PartFeatures)
ACTION_INDEX: Mapping[str, int] = _index(ActionFeatures)


def _clipped(row: Any, table: tuple[tuple[str, float, float], ...]) -> np.ndarray:
    """A feature dataclass as a float64 vector in field order, clipped to the table's bounds."""
    lo = np.array([f[1] for f in table], np.float32)
    hi = np.array([f[2] for f in table], np.float32)
    return np.clip(np.array(dataclasses.astuple(row), float), lo, hi)


@dataclass(frozen=True)
class Candidate:
    """One grasp slot of a part: a ranked grasp set, its own-fingertip figures and features.

    Attributes:
        rank: index into ``prepared.parts[name].ranking.grasps``.
        epsilon: grasp-stage (point-contact) epsilon.
        epsilon_initial: epsilon on its own fingertips (0 when they cannot be built).
        ap: own-fingertip projected contact area (left, right), mm^2.
        as_: own-fingertip true contact area (left, right), mm^2.
        fingertip_ok: its own fingertips could be built.
        features: the named feature row (unclipped; :meth:`vector` clips it).
    """

    rank: int
    epsilon: float
    epsilon_initial: float
    ap: tuple[float, float]
    as_: tuple[float, float]
    fingertip_ok: bool
    features: CandidateFeatures

    def vector(self) -> np.ndarray:
        """(len(CANDIDATE_FEATURES),) float64 features in table order, clipped to their bounds."""
        return _clipped(self.features, CANDIDATE_FEATURES)


@dataclass(frozen=True)
class TaskFeatures:
    """Everything a decision episode reads of a prepared job: slots, features, normalisers.

    ``N`` = the most parts (padding is 0), ``K`` = the grasp slots per part.
    """

    names: list[str]
    #: per part (task order) its slots, best grasp-stage epsilon first
    candidates: list[list[Candidate]]
    #: per part the best own-fingertip epsilon among its slots (the reward's normaliser)
    epsilon_best: list[float]
    #: (N, K, len(CANDIDATE_FEATURES)) float32
    candidate_obs: np.ndarray
    #: (N, len(PART_FEATURES)) float32
    part_obs: np.ndarray
    #: (2, N, K, N, K, 2) pair shares ``r[jaw, i, s, j, t, who]`` of :func:`pair_retention` for
    #: part i at slot s merged first and part j at slot t after it (who 0: i's share, 1: j's share)
    pairs: np.ndarray
    #: (2, N, K, N, K) the better of the two orders of each slot pair, of the mean of both shares
    pair_best: np.ndarray
    #: (N, K, len(SOLO_FEATURES)) float32 one-part design figures (:func:`solo_figures`); None
    #: when not computed (v0, v1)
    solo_obs: np.ndarray | None = None


def own_fingertip_figures(mesh, grasp: GraspSet, mp: MergeParams) -> tuple[tuple[float, float], tuple[float, float], float]:
    """((Ap left, right) mm^2, (As left, right) mm^2, epsilon_initial) of one grasp on its own fingertips.

    The same computation as :func:`gafd.multifunction.merge` does for ``ap_before``, ``as_before``
    and ``epsilon_initial`` (its fingertips do not depend on the other parts), without the merge.
    A non-finite epsilon is reported as 0.
    """
    tol, npts = mp.fingertip.contact_tol_mm, int(mp.n_contacts_per_jaw)
    left, right = fingertip_pair(mesh, grasp, mp.fingertip)
    bl = jaw_contacts_after(left, left.part, grasp, tol=tol, n_points=npts)  # type: ignore[arg-type]
    br = jaw_contacts_after(right, right.part, grasp, tol=tol, n_points=npts)  # type: ignore[arg-type]
    e0 = float(contact_epsilon(mesh, bl, br, mp))
    return (
        (float(left.projected_area_mm2()), float(right.projected_area_mm2())),
        (float(left.true_area_mm2()), float(right.true_area_mm2())),
        e0 if math.isfinite(e0) else 0.0,
    )


def candidate_key(cfg: DesignConfig, name: str, *, k: int, distinct_mm: float) -> str:
    """A content key of one part's candidates: its spec, the gripper, material, grasp and
    fingertip parameters, the mesh file's fingerprint, ``k`` and ``distinct_mm``."""
    spec = next(p for p in cfg.parts if p.name == name)
    h = hashlib.sha256()
    h.update(spec.model_dump_json().encode())
    for part in (cfg.gripper, cfg.finger_material, cfg.grasp.model_dump_json(), cfg.fingertip.model_dump_json()):
        h.update(b"|" + str(part).encode())
    if spec.file is not None:
        h.update(("|" + file_fingerprint(spec.file)).encode())
    h.update(f"|k={k}|d={distinct_mm}".encode())
    return h.hexdigest()


def part_candidates(prepared: Prepared, name: str, *, k: int, distinct_mm: float) -> list[Candidate]:
    """Up to ``k`` distinct ranked grasp sets of a part (best first) with their features.

    Own-fingertip figures use the part's merge parameters from :func:`gafd.pipeline.merge_params`;
    a grasp whose fingertips cannot be built gets zero figures and ``fingertip_ok = False``.
    """
    pp = prepared.parts[name]
    grasps = pp.ranking.grasps
    ranks = distinct_grasps(grasps, distinct_mm, k)
    _, per = merge_params(prepared, [name])
    mp = per[name]
    part = pp.part
    com = part.center_mass
    rmax = max(part.r_max, 1e-9)
    height = max(part.height_mm, 1e-9)
    face = float(prepared.config.fingertip.face_width_mm * prepared.config.fingertip.face_height_mm)
    max_open = float(prepared.gripper.max_opening_mm)
    eps_top = max((grasps[r].epsilon for r in ranks), default=0.0)
    rows = []
    for r in ranks:
        g = grasps[r]
        try:
            ap, as_, e0 = own_fingertip_figures(part.mesh, g, mp)
            ok = True
        except GafdError:
            ap, as_, e0, ok = (0.0, 0.0), (0.0, 0.0), 0.0, False
        rows.append((r, g, ap, as_, e0 if math.isfinite(e0) else 0.0, ok))
    best0 = max((row[4] for row in rows), default=0.0)
    out: list[Candidate] = []
    for r, g, ap, as_, e0, ok in rows:
        ax = np.asarray(g.axis, float)
        nh = math.hypot(ax[0], ax[1]) or 1.0
        c = np.asarray(g.center, float) - com
        f = CandidateFeatures(
            valid=1.0, epsilon_rel=g.epsilon / eps_top if eps_top > 0 else 0.0, epsilon=g.epsilon / EPS_SCALE,
            epsilon_initial_rel=e0 / best0 if best0 > 0 else 0.0, fingertip_ok=float(ok),
            opening=g.opening_mm / max_open, center_x=c[0] / rmax, center_y=c[1] / rmax,
            center_z=float(g.center[2]) / height, axis_cos=ax[0] / nh, axis_sin=ax[1] / nh,
            ap_left=ap[0] / face, ap_right=ap[1] / face, as_left=as_[0] / face, as_right=as_[1] / face,
            n_contacts=g.k / 7.0,
        )
        out.append(Candidate(r, float(g.epsilon), e0, ap, as_, ok, f))
    return out


def epsilon_score(part_result: Any, best_own: float) -> float:
    """clip(epsilon_final / best, 0, 1) of one part of a merged design, where ``best`` is the larger
    of ``best_own`` (the best own-fingertip epsilon among the part's slots) and the part's own
    ``epsilon_initial``; non-finite epsilons count as 0 (the reward's and the one-part figures'
    epsilon score)."""
    ef = float(part_result.epsilon_final) if math.isfinite(part_result.epsilon_final) else 0.0
    e0 = float(part_result.epsilon_initial) if math.isfinite(part_result.epsilon_initial) else 0.0
    best = max(float(best_own), e0)
    return min(max(ef / best, 0.0), 1.0) if best > 0 else 0.0


def solo_figures(prepared: Prepared, name: str, cands: Sequence[Candidate]) -> np.ndarray:
    """(len(cands), len(SOLO_FEATURES)) float32: per slot of part ``name``, the figures of the
    design of that part alone with that slot (:func:`gafd.pipeline.build_design` with the clash
    check, on ``prepared`` restricted to the part): feasible, built, epsilon score (epsilon_final
    over the part's best own-fingertip epsilon, clipped to [0, 1]) and collision-free.

    A slot whose own fingertips cannot be built gets zeros without a build. The figures depend on
    the part, the gripper, the material and the design parameters only, not on the other parts
    of a task, so they are computed once per part (about 0.25 s per slot)."""
    pp = prepared.parts[name]
    sub = dataclasses.replace(prepared, parts={name: pp})
    best = max((c.epsilon_initial for c in cands), default=0.0)
    out = np.zeros((len(cands), len(SOLO_FEATURES)), np.float32)
    for s, c in enumerate(cands):
        if not c.fingertip_ok:
            continue
        d = build_design(sub, {name: c.rank}, [name], [name], clash=True)
        built = d.merged is not None and all(j in d.fingers for j in JAWS)
        score = epsilon_score(d.merged.parts[name], best) if d.merged is not None else 0.0
        pd = d.parts.get(name)
        cf = bool(pd is not None and pd.clash is not None and pd.clash.collision_free)
        out[s] = (float(d.feasible), float(built), score, float(cf))
    return out


def pair_shares(prepared: Prepared, names: list[str], cands: list[list[Candidate]], *, max_parts: int, k: int) -> np.ndarray:
    """(2, N, K, N, K, 2) float32 pairwise merge shares of every two candidates of two parts
    (``N = max_parts``, ``K = k``; 0 padding), with the merge parameters of
    :func:`gafd.pipeline.merge_params`."""
    N, K = max_parts, k
    out = np.zeros((2, N, K, N, K, 2), np.float32)
    base, _ = merge_params(prepared, names)
    placed = []
    for i, n in enumerate(names):
        pp = prepared.parts[n]
        row = []
        for c in cands[i]:
            g = pp.ranking.grasps[c.rank]
            row.append((part_in_gripper_frame(pp.part.mesh, g), g) if c.fingertip_ok else None)
        placed.append(row)
    for i in range(len(names)):
        for j in range(len(names)):
            if i == j:
                continue
            later = [(t, x) for t, x in enumerate(placed[j]) if x is not None]
            if not later:
                continue
            for s, first in enumerate(placed[i]):
                if first is None:
                    continue
                r = pair_retention(first, [x for _, x in later], base, [cands[j][t].ap for t, _ in later], cands[i][s].ap)
                out[:, i, s, j, [t for t, _ in later]] = r
    return out


def task_features(prepared: Prepared, cands: list[list[Candidate]], *, max_parts: int, k: int,
                  pairs: np.ndarray | None = None, solo: Sequence[np.ndarray] | None = None) -> TaskFeatures:
    """The :class:`TaskFeatures` of a prepared job from its parts' candidates
    (:func:`part_candidates`, one list per part in ``prepared.names`` order).

    ``pairs``: the (2, N, K, N, K, 2) pair shares when the caller has them (e.g. the batched
    lattice figures of :func:`gafd.pair_shares.pair_shares_batched`); None computes the exact
    ones (:func:`pair_shares`). ``solo``: per part the (slots, len(SOLO_FEATURES)) figures of
    :func:`solo_figures`, padded into ``solo_obs``; None leaves ``solo_obs`` None."""
    names = list(prepared.names)
    N, K = max_parts, k
    cand_obs = np.zeros((N, K, len(CANDIDATE_FEATURES)), np.float32)
    part_obs = np.zeros((N, len(PART_FEATURES)), np.float32)
    g = prepared.gripper
    eps_best = []
    for i, n in enumerate(names):
        for s, c in enumerate(cands[i]):
            cand_obs[i, s] = c.vector()
        pp = prepared.parts[n]
        ext = np.ptp(np.asarray(pp.part.mesh.bounds), axis=0)
        model = pp.ranking.contact.model
        best0 = max((c.epsilon_initial for c in cands[i]), default=0.0)
        eps_best.append(best0)
        f = PartFeatures(
            present=1.0, mass=pp.part.mass_kg / g.payload_kg, height=pp.part.height_mm / g.max_finger_length_mm,
            extent_x=ext[0] / g.max_opening_mm, extent_y=ext[1] / g.max_opening_mm, extent_z=ext[2] / g.max_opening_mm,
            n_slots=len(cands[i]) / K, model_frictionless=float(model == "frictionless"),
            model_hard=float(model == "hard"), model_soft=float(model == "soft"),
            mu=pp.ranking.contact.mu / 2.0, epsilon_best=best0 / EPS_SCALE_FINGERTIP,
        )
        part_obs[i] = _clipped(f, PART_FEATURES)
    if pairs is None:
        pairs = pair_shares(prepared, names, cands, max_parts=N, k=K)
    elif pairs.shape != (2, N, K, N, K, 2):
        raise ValueError(f"pairs has shape {pairs.shape}, expected {(2, N, K, N, K, 2)}")
    keep = 0.5 * (pairs[..., 0] + pairs[..., 1])  # (2, N, K, N, K)
    pair_best = np.maximum(keep, keep.transpose(0, 3, 4, 1, 2))  # either order
    solo_obs = None
    if solo is not None:
        if len(solo) != len(names):
            raise ValueError(f"solo has {len(solo)} parts, the task {len(names)}")
        solo_obs = np.zeros((N, K, len(SOLO_FEATURES)), np.float32)
        for i, rows in enumerate(solo):
            rows = np.asarray(rows, np.float32).reshape(-1, len(SOLO_FEATURES))
            solo_obs[i, : min(len(rows), K)] = rows[:K]
    return TaskFeatures(names, cands, eps_best, cand_obs, part_obs, pairs, pair_best, solo_obs)


def action_features(
    tf: TaskFeatures,
    *,
    n_actions: int,
    jaw: str | None,
    position: int,
    choice: Sequence[int],
    placed: Sequence[int],
    mask: np.ndarray,
    paper_choice: int,
) -> np.ndarray:
    """(n_actions, len(ACTION_FEATURES)) float32 features of each action of the decision at hand.

    Args:
        tf: the task's features.
        n_actions: the size of the action space.
        jaw: None in the grasp phase, else the finger ("left" / "right") whose order is decided.
        position: the part being decided (grasp phase).
        choice: the slot chosen per part so far (-1: not yet).
        placed: the part indices placed so far in ``jaw``'s order (order phase).
        mask: (n_actions,) bool, the valid actions; the rows of the others are 0.
        paper_choice: the paper's decision now (its ``paper_choice`` feature is 1).
    """
    A, C = ACTION_INDEX, CANDIDATE_INDEX
    f = np.zeros((n_actions, len(ACTION_FEATURES)), np.float32)
    R = tf.pairs
    n = len(tf.names)
    if jaw is None:
        p = position
        ns = len(tf.candidates[p])
        if ns == 0:
            return f
        best = tf.pair_best
        f[:ns, A["grasp_epsilon_rel"]] = tf.candidate_obs[p, :ns, C["epsilon_rel"]]
        f[:ns, A["grasp_epsilon_initial_rel"]] = tf.candidate_obs[p, :ns, C["epsilon_initial_rel"]]
        chosen = [q for q in range(p) if tf.candidates[q]]
        rest = [q for q in range(p + 1, n) if tf.candidates[q]]
        if chosen:
            v = np.stack([best[:, p, :ns, q, choice[q]] for q in chosen], -1)  # (2, ns, q)
            f[:ns, A["grasp_with_chosen"]] = v.min(-1).mean(0)
        else:
            f[:ns, A["grasp_with_chosen"]] = 1.0
        if rest:
            v = np.stack([best[:, p, :ns, q, : len(tf.candidates[q])].max(-1) for q in rest], -1)
            f[:ns, A["grasp_with_rest"]] = v.min(-1).mean(0)
        else:
            f[:ns, A["grasp_with_rest"]] = 1.0
    else:
        k = list(JAWS).index(jaw)
        c = [max(x, 0) for x in choice]
        for a in range(n):
            if not mask[a]:
                continue
            rest = [r for r in range(n) if r != a and r not in placed]
            f[a, A["order_placed_keep"]] = min((R[k, q, c[q], a, c[a], 0] for q in placed), default=1.0)
            f[a, A["order_self_keep"]] = min((R[k, q, c[q], a, c[a], 1] for q in placed), default=1.0)
            f[a, A["order_self_before_rest"]] = min((R[k, a, c[a], r, c[r], 0] for r in rest), default=1.0)
            f[a, A["order_rest_after_self"]] = min((R[k, a, c[a], r, c[r], 1] for r in rest), default=1.0)
            if tf.candidates[a]:
                f[a, A["order_ap"]] = tf.candidate_obs[a, c[a], C[f"ap_{jaw}"]]
    f[paper_choice, A["paper_choice"]] = 1.0
    return f * mask[:, None]


def paper_next(tf: TaskFeatures, choice: Sequence[int], jaw: str, placed: Sequence[int]) -> int:
    """The paper's next part of ``jaw``'s subtraction order (task index): the first part not yet
    ``placed`` in :func:`gafd.multifunction.paper_order` of the chosen slots' own-fingertip
    (Ap, As) on that jaw (a part without a grasp set counts as (0, 0)).

    Args:
        tf: the task's features.
        choice: the slot chosen per part (task order).
        jaw: ``"left"`` or ``"right"``.
        placed: the part indices already placed in this jaw's order.
    """
    j = list(JAWS).index(jaw)
    ap_as = {}
    for i, n in enumerate(tf.names):
        c = tf.candidates[i][choice[i]] if tf.candidates[i] else None
        ap_as[n] = (c.ap[j], c.as_[j]) if c is not None else (0.0, 0.0)
    done = set(placed)
    return next((i for i in map(tf.names.index, paper_order(ap_as)) if i not in done), 0)
