"""Task sets of the GAFD environment: where the parts of each episode come from.

A *task* is one design job, a :class:`gafd.design_config.DesignConfig` (gripper, finger material
and 1-8 parts, each a mesh or a generated shape with its material and stable pose). A *task set*
is an indexed family of tasks: ``task(i)`` is the same config for the same ``i``, every time, in
every process, so that an episode is reproducible from the environment's seed alone.

Task sets, by name (:func:`load_task_set`):

``case_studies``
    The paper's two case studies (``configs/case_studies/case_study_1.yaml`` and ``_2``).
``procedural:train`` / ``procedural:validation`` / ``procedural:test``
    Generated jobs of 2 to ``max_parts`` parts drawn from eight part families (ball, cylinder,
    box, rack gear, spur gear, hex nut, L-bracket, stepped shaft) with sizes that fit the
    gripper's stroke and mass within its payload, each in one of its three most likely stable
    poses (that fits the stroke). The primary size of every family is split between train,
    validation and test on a grid (:mod:`gafd.shapes`), so the splits share no part parameters.
    Read from ``configs/tasks/procedural_<split>.yaml``.
``folder:PATH`` or ``folder:PATH:UNITS``
    Every mesh file in the folder PATH (units ``mm`` by default, or ``m``, ``cm``, ``inch``);
    task i is a seeded subset of 2 to ``max_parts`` of them, each in its most likely pose.
``dev:GRIPPER`` or ``dev:GRIPPER:PATH``
    The development parts (real meshes made by others; evaluation only) that fit the shipped
    gripper GRIPPER, taken 2 to 4 at a time (:class:`DevPartsTaskSet`): the folder PATH, or the
    environment variable ``GAFD_DEV_PARTS``, holds the meshes and a ``MANIFEST.tsv`` that gives
    each file's unit (``unit_in_file``); e.g. ``dev:robotiq_2f_85:../shared/data/workpieces``.
    ``dev:all[:PATH]``: every shipped gripper's, interleaved (:class:`DevPartsSuite`).
a YAML file
    A task-set file (``kind: configs | procedural | folder``, see ``configs/tasks/*.yaml``), or
    a single design config (a file with ``parts:``), which is a set of one task.
a bare name
    ``configs/tasks/<name>.yaml``, or a shipped case study (``case_study_1``).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gafd import shapes
from gafd.config import CONFIG_DIR, DEFAULT_FINGER_MATERIAL, DEFAULT_GRIPPER, DEFAULT_PART_MATERIAL, load_gripper, load_materials, read_yaml, validate
from gafd.design_config import BodyStage, DesignConfig, FingertipStage, GraspStage, PartSpec, ShapeSpec, available_case_studies, case_study_path, load_design_config
from gafd.errors import ConfigError

__all__ = [
    "MESH_SUFFIXES",
    "ConfigTaskSet",
    "DEV_PARTS_ENV",
    "DevPartsSuite",
    "DevPartsTaskSet",
    "FolderTaskSet",
    "ProceduralTaskSet",
    "TaskSet",
    "available_task_sets",
    "load_task_set",
    "task_key",
]

#: Folder where the shipped task-set files live.
TASKS_DIR = CONFIG_DIR / "tasks"
#: File name endings a ``folder:`` task set picks up.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".3mf", ".step", ".stp")
#: Index space of an unbounded task set (indices are drawn in [0, UNBOUNDED)).
UNBOUNDED = 2**31 - 1
_SPLIT_ID = {"train": 0, "validation": 1, "test": 2}


def task_key(cfg: DesignConfig) -> str:
    """Content key of a task: the whole config, plus size and mtime of every mesh file it names."""
    h = hashlib.sha256(cfg.model_dump_json().encode())
    for p in cfg.parts:
        if p.file is not None:
            path = Path(p.file)
            st = path.stat() if path.exists() else None
            h.update(f"|{path.resolve()}:{st.st_mtime_ns if st else 0}:{st.st_size if st else 0}".encode())
    return h.hexdigest()[:32]


class TaskSet:
    """An indexed family of design jobs.

    Attributes:
        name: label of the set (in ``info["task_set"]``).
        size: number of distinct task indices (``UNBOUNDED`` for generated sets).
        resample_infeasible: the environment may draw another index when a task has a part without
            a feasible grasp set (generated sets, where such a task teaches nothing).
        max_parts: the largest number of parts in a task of the set (None: unknown in advance).
    """

    name: str = "tasks"
    size: int = 0
    resample_infeasible: bool = False
    max_parts: int | None = None

    def task(self, index: int) -> DesignConfig:
        """The task at ``index`` (0 <= index < size)."""
        raise NotImplementedError

    def __len__(self) -> int:
        return int(self.size)

    def sample_index(self, rng: np.random.Generator) -> int:
        """A uniformly drawn task index."""
        return int(rng.integers(self.size))

    def _check_index(self, index: int) -> int:
        """``index`` as an int; a ConfigError naming the allowed range unless it is an integer
        (Python or numpy; not a bool, not a float) in 0..size-1."""
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise ConfigError(
                f"task set {self.name!r}: task_index must be an integer in 0..{self.size - 1}, "
                f"got {type(index).__name__} {index!r:.60}"
            )
        i = int(index)
        if not 0 <= i < self.size:
            raise ConfigError(f"task set {self.name!r}: task_index {index} out of range (0..{self.size - 1})")
        return i

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, size={self.size})"


class ConfigTaskSet(TaskSet):
    """A fixed list of design configs (the case studies, or the user's own jobs)."""

    def __init__(self, configs: Sequence[DesignConfig], name: str = "configs") -> None:
        if not configs:
            raise ConfigError(f"task set {name!r} has no tasks")
        self.configs = list(configs)
        self.name = name
        self.size = len(self.configs)
        self.max_parts = max(len(c.parts) for c in self.configs)

    def task(self, index: int) -> DesignConfig:
        return self.configs[self._check_index(index)]


# ----------------------------------------------------------------------------- procedural


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StageOverrides(_Spec):
    """Stage parameters applied to every generated task (see :class:`DesignConfig`)."""

    grasp: dict[str, Any] = Field(default_factory=dict)
    fingertip: dict[str, Any] = Field(default_factory=dict)
    body: dict[str, Any] = Field(default_factory=dict)


def _stages(spec: StageOverrides, name: str) -> dict[str, Any]:
    """The validated grasp/fingertip/body stage models of a task-set file's overrides."""
    return {
        "grasp": validate(GraspStage, dict(spec.grasp), f"task set {name!r}: grasp"),
        "fingertip": validate(FingertipStage, dict(spec.fingertip), f"task set {name!r}: fingertip"),
        "body": validate(BodyStage, dict(spec.body), f"task set {name!r}: body"),
    }


class ProceduralSpec(StageOverrides):
    """A ``kind: procedural`` task-set file."""

    kind: Literal["procedural"] = "procedural"
    name: str = "procedural"
    description: str = ""
    split: Literal["train", "validation", "test"] = "train"
    seed: int = 0
    n_parts: tuple[int, int] = (2, 5)
    kinds: list[str] = Field(default_factory=lambda: list(shapes.FAMILIES))
    part_materials: list[str] = Field(default_factory=lambda: [DEFAULT_PART_MATERIAL])
    finger_material: str = DEFAULT_FINGER_MATERIAL
    gripper: str = DEFAULT_GRIPPER
    max_poses: int = Field(default=3, ge=1, description="a part rests in one of its max_poses most likely stable poses")
    width_margin_mm: float = Field(default=2.0, ge=0, description="parts are at least this much narrower than the stroke allows")
    n_tasks: int | None = Field(default=None, ge=1, description="number of distinct tasks (None: unbounded)")

    @model_validator(mode="after")
    def _check(self) -> "ProceduralSpec":
        lo, hi = self.n_parts
        if not 1 <= lo <= hi <= 8:
            raise ValueError(f"n_parts must be [lo, hi] with 1 <= lo <= hi <= 8, got {list(self.n_parts)}")
        bad = [k for k in self.kinds if k not in shapes.FAMILIES]
        if bad or not self.kinds:
            raise ValueError(f"kinds {bad or '[]'} unknown; allowed: {', '.join(shapes.FAMILIES)}")
        if not self.part_materials:
            raise ValueError("part_materials must name at least one material")
        return self


def _min_caliper_width(points_xy: np.ndarray, n_angles: int = 180) -> float:
    """Smallest width of a 2D point set over n_angles directions in [0, pi)."""
    a = np.linspace(0.0, math.pi, n_angles, endpoint=False)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    proj = points_xy @ d.T
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def fitting_poses(mesh, max_poses: int, limit_mm: float) -> tuple[list[int], np.ndarray]:
    """``(poses, probabilities)``: the indices among a part's ``max_poses`` most likely stable
    poses whose smallest horizontal caliper width (mm) is at most ``limit_mm`` (the gripper's
    stroke allows it), and the probabilities of all its stable poses."""
    from gafd.workpiece import stable_poses

    T, prob = stable_poses(mesh)
    hull = mesh.convex_hull.vertices
    fit = [j for j in range(min(max_poses, len(T))) if _min_caliper_width((hull @ T[j][:3, :3].T)[:, :2]) <= limit_mm]
    return fit, prob


class ProceduralTaskSet(TaskSet):
    """Generated jobs: task ``i`` is drawn by ``numpy.random.default_rng([seed, split, i])``.

    Each part: a family from ``kinds``, a material from ``part_materials``, parameters from
    :func:`gafd.shapes.sample_shape_params` for the split with width at most the gripper's largest
    opening minus the grasp clearance on both sides and ``width_margin_mm``; its mass must be
    within the payload and at least one of its ``max_poses`` most likely stable poses must fit the
    stroke (smallest horizontal caliper width), else it is drawn again. The pose is drawn among
    the fitting ones with the stable-pose probabilities.
    """

    resample_infeasible = True

    def __init__(self, spec: ProceduralSpec, max_parts: int | None = None) -> None:
        lo, hi = spec.n_parts
        if max_parts is not None and hi > max_parts:
            hi = max(lo, int(max_parts))
            spec = spec.model_copy(update={"n_parts": (min(lo, hi), hi)})
        self.spec = spec
        self.name = f"{spec.name}" if spec.name != "procedural" else f"procedural:{spec.split}"
        self.size = int(spec.n_tasks) if spec.n_tasks is not None else UNBOUNDED
        self.max_parts = spec.n_parts[1]
        self._gripper = load_gripper(spec.gripper)
        self._materials = load_materials()
        for m in spec.part_materials:
            self._materials.material(m)
        self._materials.material(spec.finger_material)
        clearance = float(spec.grasp.get("clearance_mm", 2.0))
        self.max_width_mm = self._gripper.max_opening_mm - 2.0 * clearance - spec.width_margin_mm
        if self.max_width_mm <= 0:
            raise ConfigError(f"task set {self.name!r}: the gripper {self._gripper.name} leaves no width for parts")
        self._stages = _stages(spec, self.name)
        self._cache: dict[int, DesignConfig] = {}

    def _fits(self, kind: str, params: dict, material: str, rng: np.random.Generator) -> int | None:
        """The pose drawn for a part, or None when it is too heavy or no likely pose fits."""
        mesh = shapes.make_shape(kind, **params)
        mass = float(mesh.volume) * self._materials.material(material).density_kg_mm3
        if mass > self._gripper.payload_kg:
            return None
        fit, prob = fitting_poses(mesh, self.spec.max_poses, self.max_width_mm + self.spec.width_margin_mm)
        if not fit:
            return None
        w = np.asarray([max(float(prob[j]), 1e-6) for j in fit])
        return int(fit[int(rng.choice(len(fit), p=w / w.sum()))])

    def draw_part(self, rng: np.random.Generator, name: Callable[[str], str], kind: str | None = None) -> tuple[str, PartSpec, str]:
        """(kind, spec, label) of one part drawn with ``rng``: the family (``kind``, or drawn from
        ``kinds`` on each try), a material and parameters, redrawn until it fits the payload and a
        likely pose fits the stroke (:meth:`_fits`; at most 100 tries, then ConfigError).
        ``name(kind)`` names it. External grasp sets only: the observations (v0, v1) predate
        internal grasps (a bore offers them since issue #13; an env that shows them is a new version)."""
        sp = self.spec
        for _ in range(100):
            k = kind if kind is not None else str(sp.kinds[int(rng.integers(len(sp.kinds)))])
            material = str(sp.part_materials[int(rng.integers(len(sp.part_materials)))])
            params = shapes.sample_shape_params(k, rng, sp.split, self.max_width_mm)
            pose = self._fits(k, params, material, rng)
            if pose is not None:
                spec = PartSpec(name=name(k), shape=ShapeSpec(kind=k, params=params), material=material, pose=pose, grasp_type="external")
                return k, spec, f"{shapes.describe_params(k, params)} ({material}, pose {pose})"
        what = "a part" if kind is None else f"a {kind}"
        raise ConfigError(f"task set {self.name!r}: could not draw {what} that fits {self._gripper.name} (stroke, payload) in 100 tries")

    def task(self, index: int) -> DesignConfig:
        i = self._check_index(index)
        hit = self._cache.get(i)
        if hit is not None:
            return hit
        sp = self.spec
        rng = np.random.default_rng([sp.seed, _SPLIT_ID[sp.split], i])
        n = int(rng.integers(sp.n_parts[0], sp.n_parts[1] + 1))
        parts: list[PartSpec] = []
        labels: list[str] = []
        for j in range(n):
            kind, spec, label = self.draw_part(rng, lambda kind: f"p{j}_{kind}")
            parts.append(spec)
            labels.append(label)
        cfg = DesignConfig(
            name=f"{self.name}/{i}", description="; ".join(labels), gripper=sp.gripper,
            finger_material=sp.finger_material, parts=parts, **self._stages,
        )
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[i] = cfg
        return cfg


# ----------------------------------------------------------------------------- user folder


class FolderSpec(StageOverrides):
    """A ``kind: folder`` task-set file."""

    kind: Literal["folder"] = "folder"
    name: str = ""
    path: str
    units: Literal["mm", "m", "cm", "inch"] = "mm"
    seed: int = 0
    mode: Literal["subsets", "all"] = "subsets"
    n_parts: tuple[int, int] | None = None
    material: str = DEFAULT_PART_MATERIAL
    finger_material: str = DEFAULT_FINGER_MATERIAL
    gripper: str = DEFAULT_GRIPPER
    pose: int = Field(default=0, ge=0)
    n_tasks: int | None = Field(default=None, ge=1)


class FolderTaskSet(TaskSet):
    """The user's own meshes: every mesh file of a folder, in name order.

    ``mode: all`` gives one task with every file; ``subsets`` (default) gives task i = a subset of
    ``n_parts`` (default 2 to ``max_parts``) files drawn by ``default_rng([seed, i])``.
    """

    def __init__(self, spec: FolderSpec, max_parts: int | None = None) -> None:
        root = Path(spec.path).expanduser()
        if not root.is_dir():
            raise ConfigError(f"folder task set: {root} is not a folder")
        files = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise ConfigError(f"folder task set: no mesh files ({', '.join(MESH_SUFFIXES)}) in {root}")
        self.spec = spec
        self.files = [p.resolve() for p in files]
        self.name = spec.name or f"folder:{root}"
        cap = 8 if max_parts is None else int(max_parts)
        if spec.mode == "all":
            if len(files) > cap:
                raise ConfigError(f"folder task set {self.name!r}: mode 'all' puts {len(files)} parts in one task, more than {cap}")
            self.n_parts = (len(files), len(files))
            self.size = 1
        else:
            lo, hi = spec.n_parts or (min(2, len(files)), min(cap, len(files)))
            if not 1 <= lo <= hi <= len(files):
                raise ConfigError(f"folder task set {self.name!r}: n_parts {[lo, hi]} impossible with {len(files)} mesh files")
            self.n_parts = (lo, min(hi, cap))
            self.size = int(spec.n_tasks) if spec.n_tasks is not None else UNBOUNDED
        self.max_parts = self.n_parts[1]
        names: list[str] = []
        for p in self.files:
            base, k = p.stem, 1
            while (p.stem if k == 1 else f"{base}_{k}") in names:
                k += 1
            names.append(p.stem if k == 1 else f"{base}_{k}")
        self._names = names
        self._stages = _stages(spec, self.name)

    def task(self, index: int) -> DesignConfig:
        i = self._check_index(index)
        if self.spec.mode == "all":
            chosen = list(range(len(self.files)))
        else:
            rng = np.random.default_rng([self.spec.seed, i])
            m = int(rng.integers(self.n_parts[0], self.n_parts[1] + 1))
            chosen = sorted(int(c) for c in rng.choice(len(self.files), size=m, replace=False))
        parts = [
            PartSpec(name=self._names[c], file=str(self.files[c]), units=self.spec.units, material=self.spec.material, pose=self.spec.pose,
                     grasp_type="external")  # as the procedural sets: v0 shows external grasp sets only
            for c in chosen
        ]
        return DesignConfig(
            name=f"{self.name}/{i}", description=", ".join(self._names[c] for c in chosen),
            gripper=self.spec.gripper, finger_material=self.spec.finger_material, parts=parts, **self._stages,
        )


# ----------------------------------------------------------------------------- development parts

#: the environment variable naming the development-parts folder of ``dev:GRIPPER`` task sets
DEV_PARTS_ENV = "GAFD_DEV_PARTS"


def read_manifest_units(root: Path) -> dict[str, str]:
    """File name -> unit (``mm``, ``m``, ``cm``, ``inch``) from the ``MANIFEST.tsv`` of a parts folder
    (columns ``file`` and ``unit_in_file``, tab-separated). ConfigError naming the folder and the
    line when the manifest is missing, lacks a column, names a file that is not there, or a unit
    GAFD does not know."""
    import csv

    man = root / "MANIFEST.tsv"
    if not man.is_file():
        raise ConfigError(f"development parts: no MANIFEST.tsv in {root} (it gives each mesh file's unit, column unit_in_file)")
    with man.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    if not rows or not {"file", "unit_in_file"} <= set(rows[0]):
        raise ConfigError(f"{man}: needs the tab-separated columns 'file' and 'unit_in_file'")
    out: dict[str, str] = {}
    for ln, r in enumerate(rows, start=2):
        f, u = (r.get("file") or "").strip(), (r.get("unit_in_file") or "").strip()
        if u not in ("mm", "m", "cm", "inch"):
            raise ConfigError(f"{man}, line {ln}: unit_in_file {u!r} of {f!r} is not mm, m, cm or inch")
        if not (root / f).is_file():
            raise ConfigError(f"{man}, line {ln}: {f!r} is not a file in {root}")
        out[f] = u
    return out


class DevPartsTaskSet(TaskSet):
    """The development parts that fit a gripper, taken ``n_parts`` (2 to 4) at a time.

    A part fits when its mass (volume x ``material``'s density) is within the gripper's payload
    and one of its ``max_poses`` most likely stable poses fits the stroke (smallest horizontal
    caliper width <= the largest opening minus the grasp clearance on both sides); it rests in the
    most likely such pose. Every combination of 2 to 4 fitting parts is one task, in an order
    shuffled by ``seed`` (task i is the same combination in every process). Units per file come
    from the folder's ``MANIFEST.tsv``. Evaluation only: no training set reads these parts.

    Attributes:
        parts: the fitting parts, ``(file name, units, pose)``, in file-name order.
        rejected: file name -> why it does not fit the gripper.
    """

    def __init__(self, gripper: str, path: str | Path | None = None, *, n_parts: tuple[int, int] = (2, 4), seed: int = 0,
                 material: str = DEFAULT_PART_MATERIAL, finger_material: str = DEFAULT_FINGER_MATERIAL, max_poses: int = 3,
                 max_parts: int | None = None) -> None:
        import itertools
        import os

        from gafd.workpiece import load_mesh

        where = path if path is not None else os.environ.get(DEV_PARTS_ENV)
        if not where:
            raise ConfigError(f"dev:{gripper}: no development-parts folder: give dev:{gripper}:PATH or set {DEV_PARTS_ENV} "
                              "(a folder of meshes with a MANIFEST.tsv, e.g. the shared data/workpieces)")
        root = Path(where).expanduser()
        if not root.is_dir():
            raise ConfigError(f"dev:{gripper}: development-parts folder {root} not found (a user's clone has none: give its path)")
        self.root = root.resolve()
        self._gripper = load_gripper(gripper)
        self._materials = load_materials()
        dens = self._materials.material(material).density_kg_mm3
        self._materials.material(finger_material)
        lo, hi = n_parts
        if max_parts is not None:
            hi = min(hi, int(max_parts))
        self.gripper, self.material, self.finger_material, self.seed = gripper, material, finger_material, int(seed)
        self.name = f"dev:{gripper}"
        self._stages = _stages(StageOverrides(), self.name)
        limit = self._gripper.max_opening_mm - 2.0 * float(self._stages["grasp"].clearance_mm)
        self.parts: list[tuple[str, str, int]] = []
        self.rejected: dict[str, str] = {}
        for f, units in sorted(read_manifest_units(self.root).items()):
            mesh = load_mesh(self.root / f, units)
            mass = float(mesh.volume) * dens
            if mass > self._gripper.payload_kg:
                self.rejected[f] = f"heavier than the payload: {mass:.3f} kg ({material}) > {self._gripper.payload_kg} kg"
                continue
            fit, _ = fitting_poses(mesh, max_poses, limit)
            if not fit:
                self.rejected[f] = f"wider than the stroke in its {max_poses} most likely poses (> {limit:.1f} mm)"
                continue
            self.parts.append((f, units, int(fit[0])))
        if len(self.parts) < max(lo, 1) or hi < lo:
            raise ConfigError(f"{self.name}: {len(self.parts)} development parts in {self.root} fit {gripper} "
                              f"({', '.join(p[0] for p in self.parts) or 'none'}), a task needs {lo}")
        hi = min(hi, len(self.parts))
        self.n_parts = (lo, hi)
        self.max_parts = hi
        combos = [c for m in range(lo, hi + 1) for c in itertools.combinations(range(len(self.parts)), m)]
        perm = np.random.default_rng([self.seed, 7]).permutation(len(combos))
        self._combos = [combos[int(j)] for j in perm]
        self.size = len(self._combos)

    #: the tasks are in a seeded random order: the first N are a fair sample (``gafd compare`` takes them)
    shuffled = True

    def task(self, index: int) -> DesignConfig:
        i = self._check_index(index)
        chosen = self._combos[i]
        parts = [PartSpec(name=Path(self.parts[c][0]).stem, file=str(self.root / self.parts[c][0]), units=self.parts[c][1],
                          material=self.material, pose=self.parts[c][2], grasp_type="external") for c in chosen]
        return DesignConfig(name=f"{self.name}/{i}", description=", ".join(p.name for p in parts), gripper=self.gripper,
                            finger_material=self.finger_material, parts=parts, **self._stages)


class DevPartsSuite(TaskSet):
    """``dev:all``: the development-part tasks of every shipped gripper (:class:`DevPartsTaskSet`
    each; a gripper that fewer than 2 parts fit is left out, in ``skipped``), interleaved: task
    ``i`` is the next task of gripper ``i mod G`` while it has tasks left, so that the first N tasks
    hold every gripper's in turn."""

    shuffled = True

    def __init__(self, path: str | Path | None = None, *, max_parts: int | None = None) -> None:
        from gafd.config import available_grippers

        self.sets: list[DevPartsTaskSet] = []
        self.skipped: dict[str, str] = {}
        for g in available_grippers():
            try:
                self.sets.append(DevPartsTaskSet(g, path, max_parts=max_parts))
            except ConfigError as e:
                if "fit" not in str(e):  # no folder, no manifest: the user's mistake, not the gripper's
                    raise
                self.skipped[g] = str(e)
        if not self.sets:
            raise ConfigError("dev:all: no shipped gripper fits 2 development parts: " + "; ".join(self.skipped.values()))
        self.name = "dev:all"
        self.max_parts = max(t.max_parts or 0 for t in self.sets)
        order: list[tuple[int, int]] = []
        left = [len(t) for t in self.sets]
        j = 0
        while any(left):
            for g, t in enumerate(self.sets):
                if j < len(t):
                    order.append((g, j))
                    left[g] -= 1
            j += 1
        self._order = order
        self.size = len(order)

    def task(self, index: int) -> DesignConfig:
        g, j = self._order[self._check_index(index)]
        cfg = self.sets[g].task(j)
        return cfg.model_copy(update={"name": f"{self.name}/{index} ({cfg.name})"})


# ----------------------------------------------------------------------------- loading


class ConfigsSpec(_Spec):
    """A ``kind: configs`` task-set file: a list of design configs (names or paths)."""

    kind: Literal["configs"] = "configs"
    name: str = "configs"
    description: str = ""
    configs: list[str] = Field(min_length=1)


def available_task_sets() -> list[str]:
    """Names accepted by :func:`load_task_set` (besides files and ``folder:PATH``)."""
    shipped = sorted(p.stem for p in TASKS_DIR.glob("*.yaml")) if TASKS_DIR.is_dir() else []
    return ["case_studies", "procedural:train", "procedural:validation", "procedural:test",
            "library:train", "library:validation", "library:test", "dev:GRIPPER[:PATH]", *[s for s in shipped if s != "case_studies"]]


def _from_file(path: Path, max_parts: int | None) -> TaskSet:
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    if "kind" not in data and "parts" in data:  # a single design job
        cfg = load_design_config(path)
        return ConfigTaskSet([cfg], name=cfg.name)
    kind = data.get("kind")
    if kind == "configs":
        spec: Any = validate(ConfigsSpec, data, str(path))
        cfgs = []
        for c in spec.configs:
            p = Path(c)
            if not p.is_absolute() and (path.parent / p).exists():
                p = path.parent / p
            cfgs.append(load_design_config(p if p.exists() else c))
        return ConfigTaskSet(cfgs, name=spec.name)
    if kind == "procedural":
        return ProceduralTaskSet(validate(ProceduralSpec, data, str(path)), max_parts=max_parts)
    if kind == "library":
        from envs.library import LibrarySpec, LibraryTaskSet

        lspec = validate(LibrarySpec, data, str(path))
        if lspec.store is not None and not Path(lspec.store).expanduser().is_absolute():
            lspec = lspec.model_copy(update={"store": str((path.parent / lspec.store).resolve())})
        return LibraryTaskSet(lspec, max_parts=max_parts)
    if kind == "folder":
        spec = validate(FolderSpec, data, str(path))
        p = Path(spec.path).expanduser()
        if not p.is_absolute():
            spec = spec.model_copy(update={"path": str((path.parent / p).resolve())})
        return FolderTaskSet(spec, max_parts=max_parts)
    raise ConfigError(f"{path}: kind must be 'configs', 'procedural', 'library' or 'folder' (or give a design config with 'parts'), got {kind!r}")


def load_task_set(spec: str | Path | TaskSet | DesignConfig | Sequence[DesignConfig], *, max_parts: int | None = None) -> TaskSet:
    """A task set by name, file, or from configs (see the module docstring for the names).

    Args:
        spec: ``"case_studies"``, ``"procedural:train"`` (``validation``, ``test``),
            ``"folder:PATH[:UNITS]"``, a YAML file, a name in ``configs/tasks``, a shipped case
            study name, a :class:`TaskSet`, a :class:`DesignConfig` or a list of them.
        max_parts: the environment's largest number of parts; generated sets draw at most this
            many.

    Raises:
        ConfigError: unknown name, missing file or folder, invalid file.
    """
    if isinstance(spec, TaskSet):
        return spec
    if isinstance(spec, DesignConfig):
        return ConfigTaskSet([spec], name=spec.name)
    if isinstance(spec, (list, tuple)):
        if not all(isinstance(c, DesignConfig) for c in spec):
            raise ConfigError("a task set given as a list must hold DesignConfig objects")
        return ConfigTaskSet(list(spec), name="configs")
    s = str(spec)
    if s.startswith("dev:"):
        gripper, _, path = s[len("dev:"):].partition(":")
        if gripper == "all":
            return DevPartsSuite(path or None, max_parts=max_parts)
        if not gripper:
            raise ConfigError(f"task set {s!r}: give dev:GRIPPER[:PATH] (a shipped gripper, e.g. robotiq_2f_85)")
        return DevPartsTaskSet(gripper, path or None, max_parts=max_parts)
    if s.startswith("folder:"):
        rest = s[len("folder:"):]
        units = "mm"
        head, _, tail = rest.rpartition(":")
        if head and tail in ("mm", "m", "cm", "inch"):
            rest, units = head, tail
        return FolderTaskSet(FolderSpec(path=rest, units=units), max_parts=max_parts)  # type: ignore[arg-type]
    for prefix in ("procedural", "library"):
        if s.startswith(prefix + ":"):
            split = s.split(":", 1)[1]
            if split not in _SPLIT_ID:
                raise ConfigError(f"unknown task set {s!r}: the {prefix} splits are train, validation and test")
            path = TASKS_DIR / f"{prefix}_{split}.yaml"
            if path.exists():
                return _from_file(path, max_parts)
            if prefix == "procedural":
                return ProceduralTaskSet(ProceduralSpec(split=split), max_parts=max_parts)  # type: ignore[arg-type]
            from envs.library import LibrarySpec, LibraryTaskSet

            return LibraryTaskSet(LibrarySpec(split=split), max_parts=max_parts)  # type: ignore[arg-type]
    if s == "case_studies" and not (TASKS_DIR / "case_studies.yaml").exists():
        return ConfigTaskSet([load_design_config(case_study_path(n)) for n in available_case_studies()], name="case_studies")
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return _from_file(p, max_parts)
    shipped = TASKS_DIR / f"{s}.yaml"
    if shipped.exists():
        return _from_file(shipped, max_parts)
    if s in available_case_studies():
        cfg = load_design_config(s)
        return ConfigTaskSet([cfg], name=cfg.name)
    raise ConfigError(
        f"unknown task set {s!r}: use one of {', '.join(available_task_sets())}, 'folder:PATH[:UNITS]', "
        "a task-set YAML file or a design config"
    )
