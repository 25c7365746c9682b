"""The whole GAFD pipeline: parts -> ranked grasps -> fingertips -> merge -> bodies -> clash -> files.

Two steps, so that a caller (the CLI, the Gymnasium environment) can make the design decisions:

* :func:`prepare` runs data arrangement and the grasp stage for every part (cached by a content
  hash of mesh, pose, gripper, materials and every grasp-stage parameter, in a :class:`Preparer`:
  the one handed over, else the process-wide :func:`default_preparer`);
* :func:`build_design` takes the decisions (which ranked grasp set per part, the subtraction order
  per finger) and runs the finger design stage, the body and the clash check.

:func:`run_design` does both with the paper's decisions (best epsilon, order by Ap then As) and
exports the result.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from gafd import shapes
from gafd.body import BodyParams, Finger, build_finger
from gafd.body_internal import build_internal_finger
from gafd.cache import CacheStats, LRUCache, file_fingerprint
from gafd.clash import ClashResult, clash_check
from gafd.config import Gripper, MaterialTable, load_gripper, load_materials
from gafd.contact import ContactSpec
from gafd.design_config import DesignConfig, PartSpec
from gafd.errors import ConfigError, InfeasibleDesign
from gafd.fingertip import FingertipParams, part_in_gripper_frame, table_z
from gafd.grasp import GraspParams, RankResult, rank_grasps
from gafd.grasp_set import JAWS, GraspSet
from gafd.multifunction import MergeParams, MergeResult, merge, paper_order
from gafd.pick_setup import PickPart, finger_pieces, pick_setups
from gafd.workpiece import Part, load_mesh, make_part, mesh_hash

__all__ = [
    "LOOP_REPORT_KEYS", "Design", "PartDesign", "Prepared", "PreparedPart", "Preparer", "Progress", "baseline_choices", "build_design",
    "default_preparer", "grasp_params", "merge_params", "paper_order", "pick_setup", "prepare", "prepare_part",
    "run_design", "simulate_design",
]

if TYPE_CHECKING:
    from gafd.sim import PickSetup
    from gafd.prepared_store import PreparedStore

Progress = Callable[[str], None]

#: The keys :meth:`Design.report` adds for a design chosen by a decision loop (:func:`run_design`):
#: how it was chosen, not what it is (a design built by :func:`build_design` has none of them).
LOOP_REPORT_KEYS = ("designs_evaluated", "loop", "attempts")


def _quiet(_: str) -> None:
    pass


# ----------------------------------------------------------------------------- stage 1-2, cached


@dataclass
class PreparedPart:
    """A part in its pose with its ranked grasp sets."""

    spec: PartSpec
    part: Part
    ranking: RankResult

    @property
    def name(self) -> str:
        return self.part.name


@dataclass
class Prepared:
    """Everything stages 1-2 produce for a job."""

    config: DesignConfig
    gripper: Gripper
    materials: MaterialTable
    parts: dict[str, PreparedPart]
    timing_s: dict[str, float]

    @property
    def names(self) -> list[str]:
        return list(self.parts)


class Preparer:
    """Owner of the stage 1-2 caches: loaded part meshes and (posed part, ranking) pairs.

    Two :class:`gafd.cache.LRUCache` s: ``meshes`` (keyed by a shape's kind and parameters, or
    by a file's :func:`gafd.cache.file_fingerprint` with its units and body option, so a file
    changed on disk is read again) and ``rankings`` (keyed by a content hash of the mesh, the
    pose, the materials and friction, the gripper record and every grasp-stage parameter).
    Hand one to :func:`prepare`, :func:`prepare_part` or :func:`run_design`; without one they use
    the process-wide :func:`default_preparer`.

    Args:
        mesh_cache_size: most meshes kept (>= 0).
        ranking_cache_size: most (part, ranking) pairs kept (>= 0).
        store: a :class:`gafd.prepared_store.PreparedStore` behind the ranking cache (read on a
            miss, written after a computation), so prepared parts outlive the process; None: none.
    """

    def __init__(self, *, mesh_cache_size: int = 256, ranking_cache_size: int = 256, store: "PreparedStore | None" = None) -> None:
        self.meshes: LRUCache[str, trimesh.Trimesh] = LRUCache(mesh_cache_size, name="meshes")
        self.rankings: LRUCache[str, tuple[Part, RankResult]] = LRUCache(ranking_cache_size, name="rankings")
        self.store = store
        #: a generated shape's mesh hash by its shape key (read from the store once per process)
        self.mesh_hashes: LRUCache[str, str] = LRUCache(4 * mesh_cache_size, name="mesh hashes")

    def resize(self, *, meshes: int | None = None, rankings: int | None = None) -> None:
        """Change the bound of either cache (entries beyond it are evicted at once)."""
        if meshes is not None:
            self.meshes.resize(meshes)
        if rankings is not None:
            self.rankings.resize(rankings)

    def stats(self) -> dict[str, CacheStats]:
        """``{"meshes": ..., "rankings": ...}``: each cache's counters now (the disk store's are in
        ``store.stats()``)."""
        return {"meshes": self.meshes.stats(), "rankings": self.rankings.stats()}

    def clear(self) -> None:
        """Forget every cached mesh and ranking (and reset the counters)."""
        self.meshes.clear()
        self.rankings.clear()
        self.mesh_hashes.clear()

    def mesh(self, spec: PartSpec) -> trimesh.Trimesh:
        """The mesh of a part spec (a shape made, or a file loaded), cached; mm, unposed."""
        if spec.shape is not None:
            key = self._shape_key(spec)
        else:
            key = f"file:{file_fingerprint(spec.file or '')}:{spec.units}:{spec.allow_multiple_bodies}"
        mesh, _ = self.meshes.get_or_create(key, lambda: (
            shapes.make_shape(spec.shape.kind, **spec.shape.params) if spec.shape is not None
            else load_mesh(spec.file, units=spec.units, allow_multiple_bodies=spec.allow_multiple_bodies)  # type: ignore[arg-type]
        ))
        return mesh

    def mesh_hash(self, spec: PartSpec) -> str:
        """:func:`gafd.workpiece.mesh_hash` of a spec's mesh. With a :attr:`store`, a generated
        shape's hash is kept there (keyed by its kind, parameters and the shapes module's source),
        so a prepared shape's key needs no mesh: a store hit builds nothing."""
        if spec.shape is None or self.store is None:
            return mesh_hash(self.mesh(spec))
        from gafd.prepared_store import module_digest

        store = self.store

        def make() -> str:
            key = hashlib.sha256(f"mesh-hash|{self._shape_key(spec)}|{module_digest(shapes)}".encode()).hexdigest()
            h = store.get_value(key)
            if not isinstance(h, str):
                h = mesh_hash(self.mesh(spec))
                store.put_value(key, h)
            return h

        return self.mesh_hashes.get_or_create(self._shape_key(spec), make)[0]

    @staticmethod
    def _shape_key(spec: PartSpec) -> str:
        return "shape:" + spec.shape.kind + repr(sorted(spec.shape.params.items()))  # type: ignore[union-attr]

    def part_key(self, spec: PartSpec, gripper: Gripper, materials: MaterialTable, finger_material: str,
                 params: GraspParams, mesh: trimesh.Trimesh | None = None) -> str:
        """Content key of a prepared part: the mesh, the pose, the name, the part material and its
        friction with the finger material, the whole gripper record and every grasp parameter
        (``mesh``: the spec's mesh when the caller has it already)."""
        mh = mesh_hash(mesh) if mesh is not None else self.mesh_hash(spec)
        mu = materials.mu(finger_material, spec.material)
        params = _own_grasp_type(spec, params)
        return hashlib.sha256(
            "|".join([
                mh, str(spec.pose), spec.name, spec.material, finger_material, repr(mu),
                repr(materials.material(spec.material)), gripper.model_dump_json(), params.key(),
            ]).encode()
        ).hexdigest()

    def prepare_part(self, spec: PartSpec, gripper: Gripper, materials: MaterialTable, finger_material: str,
                     params: GraspParams) -> tuple[Part, RankResult, bool]:
        """Stage 1-2 for one part, cached (in memory, then in :attr:`store`). Returns (part,
        ranking, cache_hit); see :func:`prepare_part`."""
        mesh = self.mesh(spec) if self.store is None else None  # with a store the key needs no mesh
        key = self.part_key(spec, gripper, materials, finger_material, params, mesh)

        def make() -> tuple[Part, RankResult]:
            if self.store is not None:
                stored = self.store.get(key)
                if stored is not None:
                    return stored
            m = mesh if mesh is not None else self.mesh(spec)
            part = make_part(m, name=spec.name, material=spec.material, materials=materials, pose=spec.pose, source=spec.file)
            ranking = rank_grasps(part, gripper, materials, finger_material=finger_material, params=_own_grasp_type(spec, params))
            if self.store is not None:
                self.store.put(key, part, ranking)
            return part, ranking

        (part, ranking), hit = self.rankings.get_or_create(key, make)
        return part, ranking, hit


def _own_grasp_type(spec: PartSpec, params: GraspParams) -> GraspParams:
    """``params`` with the part's own grasp type (:attr:`gafd.design_config.PartSpec.grasp_type`)."""
    return params if spec.grasp_type == params.grasp_type else dataclasses.replace(params, grasp_type=spec.grasp_type)


@functools.cache
def default_preparer() -> Preparer:
    """The process-wide :class:`Preparer` (used wherever none is handed over)."""
    return Preparer()


def grasp_params(cfg: DesignConfig, gripper: Gripper) -> GraspParams:
    """The grasp-stage parameters of a job."""
    g = cfg.grasp
    return GraspParams(
        n_points=g.n_points, top=g.top, max_facing_angle_deg=g.max_facing_angle_deg,
        clearance_mm=g.clearance_mm, tolerance=g.tolerance, dedup_mm=g.dedup_mm, seed=g.seed,
        internal_finger_mm=cfg.fingertip.tip_thickness_mm,
    )


def prepare_part(spec: PartSpec, gripper: Gripper, materials: MaterialTable, finger_material: str, params: GraspParams,
                 *, preparer: Preparer | None = None) -> tuple[Part, RankResult, bool]:
    """Stage 1-2 for one part, cached in ``preparer`` (default :func:`default_preparer`).

    Returns (part, ranking, cache_hit). The cache key covers the mesh content, the pose, the part
    material and its friction with the finger material, the whole gripper record and every
    grasp-stage parameter.
    """
    return (preparer or default_preparer()).prepare_part(spec, gripper, materials, finger_material, params)


def prepare(cfg: DesignConfig, *, progress: Progress = _quiet, preparer: Preparer | None = None) -> Prepared:
    """Data arrangement and the grasp stage for every part of a job (cached in ``preparer``,
    default :func:`default_preparer`)."""
    t0 = time.perf_counter()
    preparer = preparer or default_preparer()
    gripper = load_gripper(cfg.gripper)
    materials = load_materials()
    materials.material(cfg.finger_material)
    params = grasp_params(cfg, gripper)
    parts: dict[str, PreparedPart] = {}
    for spec in cfg.parts:
        progress(f"grasp stage: {spec.name}")
        part, ranking, _ = preparer.prepare_part(spec, gripper, materials, cfg.finger_material, params)
        parts[spec.name] = PreparedPart(spec, part, ranking)
    return Prepared(cfg, gripper, materials, parts, {"grasp_stage": time.perf_counter() - t0})


# ----------------------------------------------------------------------------- stage 3


@dataclass
class PartDesign:
    """One part's outcome in a design."""

    name: str
    grasp: GraspSet
    grasp_index: int
    contact: ContactSpec
    clash: ClashResult | None
    mass_kg: float
    source: dict = field(default_factory=dict)
    load_notes: list[dict] = field(default_factory=list)

    def summary(self, merged: MergeResult | None) -> dict:
        pr = merged.parts[self.name] if merged is not None else None
        out: dict = {
            "name": self.name,
            "source": self.source,
            "mass_kg": self.mass_kg,
            **({"load_notes": self.load_notes} if self.load_notes else {}),
            "contact_model": self.contact.model,
            "mu": self.contact.mu,
            "grasp": {"index": self.grasp_index, **self.grasp.to_dict()},
        }
        if pr is not None:
            out["contact"] = {
                jaw: {
                    "Ap_mm2": float(pr.after[jaw].ap_mm2), "As_mm2": float(pr.after[jaw].as_mm2),
                    "Ap_own_mm2": float(pr.ap_before[jaw]), "As_own_mm2": float(pr.as_before[jaw]),
                    "advance_mm": float(pr.after[jaw].advance_mm), "n_nodes": int(pr.after[jaw].n_nodes),
                }
                for jaw in JAWS
            }
            out["epsilon_initial"] = float(pr.epsilon_initial)
            out["epsilon_final"] = float(pr.epsilon_final)
        if self.clash is not None:
            out["collision_free"] = bool(self.clash.collision_free)
            out["clash"] = self.clash.to_dict()
        return out


@dataclass
class Design:
    """A finished (or refused) multi-function finger design."""

    prepared: Prepared
    feasible: bool
    reasons: list[str]
    parts: dict[str, PartDesign]
    merged: MergeResult | None = None
    fingers: dict[str, Finger] = field(default_factory=dict)
    order: dict[str, list[str]] = field(default_factory=dict)
    timing_s: dict[str, float] = field(default_factory=dict)
    sim: dict[str, dict] = field(default_factory=dict)
    finger_errors: dict[str, str] = field(default_factory=dict)
    #: jaw -> the parts its body failure is blamed on, each by itself (the ``parts`` of the
    #: InfeasibleDesign the body stage raised; empty: no part, or the parts together), for every
    #: jaw in ``finger_errors``; read by :func:`gafd.loop.offending_parts`
    finger_blame: dict[str, tuple[str, ...]] = field(default_factory=dict)
    #: the decision loop that chose this design (:meth:`gafd.loop.LoopResult.to_dict`; set by
    #: :func:`run_design`, None for a design built directly by :func:`build_design`)
    loop: dict | None = None

    def missing_fingers(self) -> dict[str, str]:
        """Jaw -> why its finger was not built, for every jaw without a finger (empty when both are).

        A body that could not be made gives its own reason (``finger_errors``); a design refused
        before the bodies (no grasp, the merge) gives the design's reasons.
        """
        before = "; ".join(self.reasons) or "the design was not built"
        return {jaw: self.finger_errors.get(jaw, f"not designed: {before}")
                for jaw in JAWS if jaw not in self.fingers}

    def placed(self, name: str) -> dict[str, trimesh.Trimesh]:
        """Part ``name`` and the built fingers placed for its grasp, gripper frame of its own grasp, mm.

        Keys ``part`` and ``finger_left`` / ``finger_right`` (only those fingers that were built).
        """
        pd = self.parts[name]
        part_g = part_in_gripper_frame(self.prepared.parts[name].part.mesh, pd.grasp)
        out = {"part": part_g}
        if self.merged is not None:
            for jaw, sgn in JAWS.items():
                if jaw not in self.fingers:
                    continue
                f = self.fingers[jaw].mesh.copy()
                adv = float(self.merged.parts[name].after[jaw].advance_mm)
                f.apply_translation([-sgn * adv, 0.0, 0.0])
                out[f"finger_{jaw}"] = f
        return out

    def report(self) -> dict:
        """Every figure of the design (the ``report.json`` content)."""
        cfg = self.prepared.config
        rep: dict = {
            "name": cfg.name,
            "description": cfg.description,
            "gripper": self.prepared.gripper.name,
            "finger_material": cfg.finger_material,
            "feasible": self.feasible,
            "reasons": self.reasons,
            "order": self.order,
            "parts": [pd.summary(self.merged) | ({"sim": self.sim[n]} if n in self.sim else {}) for n, pd in self.parts.items()],
            "fingers": {
                jaw: {
                    "file": f"finger_{jaw}.stl",
                    "watertight": bool(f.mesh.is_watertight and f.mesh.is_volume),
                    "tip_deflection_note": "cantilever estimate F L^3 / (3 E I) at the default grip force",
                    **f.to_dict(),
                }
                for jaw, f in self.fingers.items()
            },
            "ranking": {
                n: {k: v for k, v in pp.ranking.to_dict().items() if k != "grasps"} | {"n_ranked": len(pp.ranking.grasps)}
                for n, pp in self.prepared.parts.items()
            },
            "timing_s": {k: round(float(v), 4) for k, v in self.timing_s.items()},
        }
        missing = self.missing_fingers()
        if missing:
            rep["missing_fingers"] = missing
        if self.loop is not None:  # the LOOP_REPORT_KEYS
            rep["designs_evaluated"] = int(self.loop["designs_evaluated"])
            rep["loop"] = {k: v for k, v in self.loop.items() if k not in LOOP_REPORT_KEYS}
            rep["attempts"] = self.loop["attempts"]
        return rep


def _source(spec: PartSpec) -> dict:
    """How to rebuild a part (for ``gafd validate``): its shape or file, units, material, pose."""
    src: dict = {"material": spec.material, "pose": spec.pose}
    if spec.shape is not None:
        src["shape"] = {"kind": spec.shape.kind, "params": dict(spec.shape.params)}
    else:
        src["file"], src["units"] = spec.file, spec.units
        if spec.allow_multiple_bodies:
            src["allow_multiple_bodies"] = True
    return src


def merge_params(prepared: Prepared, names: Sequence[str]) -> tuple[MergeParams, dict[str, MergeParams]]:
    """The merge parameters :func:`build_design` uses: a base set and one per part (its own
    friction, contact model and torque scale)."""
    cfg = prepared.config
    ft = cfg.fingertip
    fp = FingertipParams(
        face_width_mm=ft.face_width_mm, face_height_mm=ft.face_height_mm, res_mm=ft.res_mm,
        imprint_mm=ft.imprint_mm, tip_thickness_mm=ft.tip_thickness_mm,
        min_height_above_table_mm=prepared.gripper.finger_clearance_mm,
    )
    per: dict[str, MergeParams] = {}
    for n in names:
        pp = prepared.parts[n]
        c = pp.ranking.contact
        per[n] = MergeParams(fingertip=fp, delta_mm=ft.delta_mm, mu=c.mu, model=c.model, torque_scale=1.0 / pp.part.r_max, torsion_mm=c.torsion_mm)
    first = per[names[0]]
    return first, per


def _choose_grasps(prepared: Prepared, grasp_choice: Mapping[str, int] | None, reasons: list[str]) -> dict[str, PartDesign]:
    """Grasp phase of :func:`build_design`: each part's chosen ranked grasp set (a reason appended
    for a part without any). Raises ConfigError for an index out of range."""
    choice = dict(grasp_choice or {})
    parts: dict[str, PartDesign] = {}
    for n in prepared.names:
        pp = prepared.parts[n]
        idx = int(choice.get(n, 0))
        if not pp.ranking.grasps:
            why = "; ".join(pp.ranking.reasons.values()) or "no feasible grasp set"
            reasons.append(f"{n}: no feasible grasp set ({why})")
            continue
        if not 0 <= idx < len(pp.ranking.grasps):
            raise ConfigError(f"grasp choice for {n!r} is {idx}, but it has {len(pp.ranking.grasps)} ranked grasp sets (0..{len(pp.ranking.grasps) - 1})")
        parts[n] = PartDesign(n, pp.ranking.grasps[idx], idx, pp.ranking.contact, None, pp.part.mass_kg, _source(pp.spec), pp.part.notes)
    return parts


def _merge_phase(design: Design, order_left: Sequence[str] | None, order_right: Sequence[str] | None, progress: Progress) -> bool:
    """Fingertips and merge phase: sets ``design.merged`` and ``design.order``; False (with a reason)
    when the merge cannot be made."""
    prepared, names = design.prepared, design.prepared.names
    t = time.perf_counter()
    progress("fingertips and merge")
    base, per = merge_params(prepared, names)
    meshes = {n: prepared.parts[n].part.mesh for n in names}
    grasps = {n: design.parts[n].grasp for n in names}
    try:
        merged = merge(meshes, grasps, order_left, order_right, base, part_params=per)
    except InfeasibleDesign as e:
        design.reasons.append(f"merge: {e}")
        design.timing_s["fingertips"] = time.perf_counter() - t
        return False
    design.merged = merged
    design.order = {"left": list(merged.order_left), "right": list(merged.order_right)}
    design.timing_s["fingertips"] = time.perf_counter() - t
    return True


def _bodies_phase(design: Design, progress: Progress) -> tuple[dict[str, trimesh.Trimesh], BodyParams]:
    """Finger body phase: each jaw's finger, on its own (one that cannot be built does not stop the
    other; its reason goes to ``design.finger_errors`` and ``design.reasons``).

    Returns:
        ``(parts_g, body_params)``: each part in the gripper frame of its own grasp (mm) and the
        body parameters, for the clash phase.
    """
    assert design.merged is not None
    merged, prepared = design.merged, design.prepared
    t = time.perf_counter()
    progress("finger bodies")
    cfg = prepared.config
    bp = BodyParams(thickness_mm=cfg.body.thickness_mm, clearance_mm=cfg.body.clearance_mm, open_clearance_mm=cfg.body.open_clearance_mm)
    parts_g = {n: part_in_gripper_frame(prepared.parts[n].part.mesh, design.parts[n].grasp) for n in prepared.names}
    mat = prepared.materials.material(cfg.finger_material)
    for jaw in JAWS:
        advances = {n: float(merged.parts[n].after[jaw].advance_mm) for n in prepared.names}
        try:
            if merged.internal_parts:  # a finger that enters a bore (gafd.body_internal)
                design.fingers[jaw] = build_internal_finger(
                    merged.fingertips(jaw), jaw, parts_g, advances, merged.internal_parts, prepared.gripper, mat, bp)
            else:
                design.fingers[jaw] = build_finger(merged.fingertip(jaw), jaw, parts_g, advances, prepared.gripper, mat, bp)
        except InfeasibleDesign as e:
            design.finger_errors[jaw] = str(e)
            design.finger_blame[jaw] = tuple(n for n in e.parts if n in prepared.parts)
            design.reasons.append(f"finger body: {e}")
    design.timing_s["bodies"] = time.perf_counter() - t
    return parts_g, bp


def _clash_phase(design: Design, parts_g: Mapping[str, trimesh.Trimesh], bp: BodyParams, progress: Progress) -> None:
    """Clash phase: each part's clash check with the built fingers (a reason for each collision)."""
    assert design.merged is not None
    t = time.perf_counter()
    progress("clash check")
    for n in design.prepared.names:
        pr = design.merged.parts[n]
        pd = design.parts[n]
        pd.clash = clash_check(
            design.fingers["left"], design.fingers["right"], parts_g[n],
            float(pr.after["left"].advance_mm), float(pr.after["right"].advance_mm), table_z(pd.grasp),
            open_clearance_mm=bp.open_clearance_mm, internal=pd.grasp.internal,
        )
        if not pd.clash.collision_free:
            design.reasons.append(f"{n}: collision ({'; '.join(pd.clash.details) or 'see clash'})")
    design.timing_s["clash"] = time.perf_counter() - t


def _contact_reasons(design: Design) -> list[str]:
    """Parts the merged fingertips no longer hold: a fingertip that misses the part, or no force closure left."""
    assert design.merged is not None
    out: list[str] = []
    for n in design.prepared.names:
        after = design.merged.parts[n].after
        if not np.isfinite(after["left"].advance_mm) or not np.isfinite(after["right"].advance_mm):
            out.append(f"{n}: a fingertip does not touch the part after the merge")
        elif design.merged.parts[n].epsilon_final <= 0:
            out.append(f"{n}: no force closure left on the merged fingertips (epsilon_final 0)")
    return out


def build_design(
    prepared: Prepared,
    grasp_choice: Mapping[str, int] | None = None,
    order_left: Sequence[str] | None = None,
    order_right: Sequence[str] | None = None,
    *,
    clash: bool = True,
    progress: Progress = _quiet,
) -> Design:
    """Finger design stage for chosen grasp sets and subtraction orders.

    Phases: the chosen grasps, fingertips and merge, finger bodies, clash check, contact checks.

    Args:
        prepared: output of :func:`prepare`.
        grasp_choice: part -> index into its ranked grasp sets (default 0, the best epsilon).
        order_left, order_right: subtraction orders, main part first (default: the paper's rule).
        clash: run the clash check.

    Returns:
        A :class:`Design`; ``feasible`` False with ``reasons`` when nothing can be built (a part
        without a feasible grasp, a merge or body that cannot be made, a clash).

    Raises:
        ConfigError: a grasp index out of range or an order that is not a permutation.
    """
    reasons: list[str] = []
    parts = _choose_grasps(prepared, grasp_choice, reasons)
    design = Design(prepared, False, reasons, parts, timing_s=dict(prepared.timing_s))
    if reasons or not _merge_phase(design, order_left, order_right, progress):
        return design
    parts_g, bp = _bodies_phase(design, progress)
    if design.finger_errors:
        return design
    if clash:
        _clash_phase(design, parts_g, bp, progress)
    reasons.extend(_contact_reasons(design))
    design.feasible = not reasons
    return design


def baseline_choices(prepared: Prepared) -> tuple[dict[str, int], None, None]:
    """The paper's decisions: the best-epsilon grasp set per part; orders by the paper's rule."""
    return {n: 0 for n in prepared.names}, None, None


def run_design(cfg: DesignConfig, *, progress: Progress = _quiet, clash: bool = True,
               preparer: Preparer | None = None, policy: str | None = None, max_attempts: int | None = None) -> Design:
    """Prepare (cached in ``preparer``, default :func:`default_preparer`) and design a job with its
    decision rule (:mod:`gafd.loop`).

    Args:
        cfg: the job; its ``grasp_choice`` is where each part's list starts, ``order`` fixes the
            subtraction orders, ``loop`` names the rule and the bound on attempts.
        policy: ``"paper_loop"`` (Fig. 2 with its retry) or ``"paper_greedy"`` (the one-shot first
            pass); default ``cfg.loop.policy``.
        max_attempts: most designs the loop builds (default ``cfg.loop.max_attempts``).

    Returns:
        The design (the first feasible one, else the first attempt's), with ``loop`` set: every
        attempt, why the loop stopped, ``designs_evaluated``.
    """
    from gafd.loop import run_loop  # gafd.loop builds on this module

    t0 = time.perf_counter()
    prepared = prepare(cfg, progress=progress, preparer=preparer)
    res = run_loop(
        prepared, policy or cfg.loop.policy, max_attempts=cfg.loop.max_attempts if max_attempts is None else max_attempts,
        start={n: cfg.grasp_choice.get(n, 0) for n in prepared.names}, order_left=cfg.order.left, order_right=cfg.order.right,
        clash=clash, progress=progress, **({"second_pass": cfg.loop.second_pass} if (policy or cfg.loop.policy) == "paper_loop" else {}),
    )
    design = res.design
    design.loop = res.to_dict()
    design.timing_s["total"] = time.perf_counter() - t0
    return design


# ----------------------------------------------------------------------------- simulated pick


def pick_setup(design: Design, name: str, *, contact_margin_mm: float = 4.0) -> PickSetup:
    """The :class:`gafd.sim.PickSetup` of part ``name`` in a built design.

    Built by :func:`gafd.pick_setup.pick_setups`: each finger is decomposed once at its design
    position (shared by every part), finely only where a part can reach (the boxes of all the
    design's parts at their grasps, plus ``contact_margin_mm``), and shifted by the part's advance.
    """
    if design.merged is None or not design.fingers:
        raise InfeasibleDesign(f"{name}: the design has no fingers to simulate ({'; '.join(design.reasons)})")
    parts = [
        PickPart(
            name=n, mesh=design.prepared.parts[n].part.mesh, mass_kg=design.prepared.parts[n].part.mass_kg,
            grasp_frame=pd.grasp.gripper_frame(), mesh_gripper=part_in_gripper_frame(design.prepared.parts[n].part.mesh, pd.grasp),
            advance_mm={jaw: float(design.merged.parts[n].after[jaw].advance_mm) for jaw in JAWS},
            friction=design.prepared.parts[n].ranking.contact.mu, internal=pd.grasp.internal,
        )
        for n, pd in design.parts.items()
    ]
    g = design.prepared.gripper
    return pick_setups(
        {jaw: f.mesh for jaw, f in design.fingers.items()}, parts,
        open_clearance_mm=design.prepared.config.body.open_clearance_mm, grip_force_N=g.grip_force.default_N,
        stroke_mm=g.stroke_mm, contact_margin_mm=contact_margin_mm, names=(name,), open_force_N=g.open_force.default_N,
        pieces={jaw: finger_pieces(f) for jaw, f in design.fingers.items()},
    )[name]


def simulate_design(
    design: Design,
    names: Sequence[str] | None = None,
    *,
    robustness_trials: int = 0,
    render_dir: Path | str | None = None,
    seed: int = 0,
    protocol=None,
) -> dict[str, dict]:
    """MuJoCo pick test of every part (or ``names``) of a built design.

    Each part's scene is built once (collision geometry from the disk cache when warm) and used
    for the pick and the robustness trials.

    Args:
        design: a design with fingers (feasible or not).
        names: parts to simulate (default all).
        robustness_trials: displaced-start trials per part (+-2 mm, +-5 deg yaw); 0 skips them.
        render_dir: if given, PNG frames of each pick go to ``render_dir/sim_<part>/``.
        seed: seed of the robustness trials.
        protocol: a :class:`gafd.sim.PickProtocol` (default: its defaults).

    Returns:
        part name -> the :class:`gafd.sim.PickResult` as a dict (``success``, ``slip_mm``,
        ``rotation_deg``, ``holding_force_N``, ``approach_contact``...), plus ``geometry`` (piece
        counts, build time) and ``robustness`` (success rate from displaced starts) when
        ``robustness_trials``. Deterministic: the same design gives the same numbers (except
        the wall and build times).
    """
    from gafd.sim import PickProtocol, pick_report

    protocol = protocol or PickProtocol()
    out: dict[str, dict] = {}
    for n in names or list(design.parts):
        rd = Path(render_dir) / f"sim_{n}" if render_dir is not None else None
        res = pick_report(pick_setup(design, n), protocol, render_dir=rd, robustness_trials=robustness_trials, seed=seed)
        out[n] = res
    return out
