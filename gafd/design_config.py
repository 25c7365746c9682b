"""The design job's configuration (``configs/case_studies/*.yaml`` and users' own files).

A design config names the gripper, the finger material and 1-5 parts (a mesh file with its units,
or a generated shape from :mod:`gafd.shapes`), each with its material and stable pose, plus the
parameters of every stage. Validated with pydantic; errors name the file and the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gafd.config import CONFIG_DIR, DEFAULT_FINGER_MATERIAL, DEFAULT_GRIPPER, DEFAULT_PART_MATERIAL, read_yaml, validate
from gafd.errors import ConfigError
from gafd.grasp_set import JAWS


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ShapeSpec(_Strict):
    """A generated part: ``kind`` from :data:`gafd.shapes.SHAPES` and its parameters (mm)."""

    kind: str
    params: dict[str, Any] = Field(default_factory=dict)


class PartSpec(_Strict):
    """One part of the job: a file or a shape, its material and its pose."""

    name: str = Field(min_length=1)
    file: str | None = None
    units: Literal["mm", "m", "cm", "inch"] = "mm"
    shape: ShapeSpec | None = None
    material: str = DEFAULT_PART_MATERIAL
    pose: int = Field(default=0, ge=0)
    allow_multiple_bodies: bool = Field(
        default=False, description="a file of separate bodies is one rigid part (otherwise refused); CLI --multi-body",
    )
    grasp_type: Literal["auto", "external", "internal"] = Field(
        default="auto",
        description="grasp sets the part may be held by: external and internal in one ranked list (auto), or one type only",
    )

    @model_validator(mode="after")
    def _one_source(self) -> "PartSpec":
        if (self.file is None) == (self.shape is None):
            raise ValueError(f"part {self.name!r}: give exactly one of 'file' and 'shape'")
        return self


#: Allowed range of the grasp stage's point-cloud size (config ``grasp.n_points``, ``gafd rank --points``).
N_POINTS_RANGE = (10, 5000)
#: Allowed range of the number of ranked grasp sets kept (``grasp.top``, ``gafd rank --top``).
TOP_RANGE = (1, 100)
#: Allowed range of seeds (``grasp.seed`` and every ``--seed``): what numpy's legacy seeding takes.
SEED_RANGE = (0, 2**32 - 1)


class GraspStage(_Strict):
    """Grasp-stage parameters (see :class:`gafd.grasp.GraspParams`)."""

    n_points: int = Field(default=300, ge=N_POINTS_RANGE[0], le=N_POINTS_RANGE[1])
    top: int = Field(default=10, ge=TOP_RANGE[0], le=TOP_RANGE[1])
    max_facing_angle_deg: float = Field(default=40.0, gt=0, lt=90)
    clearance_mm: float = Field(default=2.0, ge=0)
    tolerance: float = Field(default=0.005, ge=0, lt=1)
    dedup_mm: float = Field(default=3.0, ge=0)
    seed: int = Field(default=0, ge=SEED_RANGE[0], le=SEED_RANGE[1])


class FingertipStage(_Strict):
    """Fingertip and merge parameters (see :class:`gafd.fingertip.FingertipParams`)."""

    face_width_mm: float = Field(default=22.0, gt=0)
    face_height_mm: float = Field(default=22.0, gt=0)
    res_mm: float = Field(default=0.4, ge=0.1, le=1.0)
    imprint_mm: float = Field(default=2.0, ge=0)
    tip_thickness_mm: float = Field(default=10.0, gt=0)
    delta_mm: float = Field(default=0.5, ge=0)


class BodyStage(_Strict):
    """Finger body parameters (see :class:`gafd.body.BodyParams`)."""

    thickness_mm: float = Field(default=8.0, gt=0)
    clearance_mm: float = Field(default=2.0, ge=0)
    open_clearance_mm: float = Field(default=3.0, ge=0)


class OrderSpec(_Strict):
    """Subtraction orders (main part first); omitted: the paper's rule (Ap, ties to smaller As)."""

    left: list[str] | None = None
    right: list[str] | None = None


#: Allowed range of ``loop.max_attempts`` (the most designs the paper's loop builds) and its default.
MAX_ATTEMPTS_RANGE = (1, 1000)
DEFAULT_MAX_ATTEMPTS = 20
#: The decision rules of a design job (``loop.policy``): the paper's loop, or its first pass alone.
LoopPolicy = Literal["paper_loop", "paper_greedy"]
LOOP_POLICIES: tuple[str, ...] = get_args(LoopPolicy)


class LoopStage(_Strict):
    """The decision rule of the job (see :mod:`gafd.loop`): ``paper_loop`` (Fig. 2 with its
    retry: on a collision, a part left without closure or a body that cannot be built, the
    offending part's grasp set is removed and the next best selected, at most ``max_attempts``
    designs) or ``paper_greedy`` (the one-shot first pass). ``second_pass``: when the loop's first
    pass ends with nothing feasible, retry other subtraction orders and the sets removed by a blame
    that may have been wrong, within the same ``max_attempts`` (False: the first pass alone)."""

    policy: LoopPolicy = "paper_loop"
    max_attempts: int = Field(default=DEFAULT_MAX_ATTEMPTS, ge=MAX_ATTEMPTS_RANGE[0], le=MAX_ATTEMPTS_RANGE[1])
    second_pass: bool = True


class DesignConfig(_Strict):
    """A whole design job."""

    name: str = Field(min_length=1)
    description: str = ""
    gripper: str = DEFAULT_GRIPPER
    finger_material: str = DEFAULT_FINGER_MATERIAL
    parts: list[PartSpec] = Field(min_length=1, max_length=8)
    grasp_choice: dict[str, int] = Field(default_factory=dict, description="part -> rank index (default 0, the best)")
    order: OrderSpec = Field(default_factory=OrderSpec)
    grasp: GraspStage = Field(default_factory=GraspStage)
    fingertip: FingertipStage = Field(default_factory=FingertipStage)
    body: BodyStage = Field(default_factory=BodyStage)
    loop: LoopStage = Field(default_factory=LoopStage)

    @model_validator(mode="after")
    def _names(self) -> "DesignConfig":
        names = [p.name for p in self.parts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"part names must be unique; repeated: {dup}")
        for key in self.grasp_choice:
            if key not in names:
                raise ValueError(f"grasp_choice names unknown part {key!r}; parts: {names}")
        for side in JAWS:
            order = getattr(self.order, side)
            if order is not None and sorted(order) != sorted(names):
                raise ValueError(f"order.{side} must list every part exactly once: {names}, got {order}")
        return self


def case_study_path(name: str) -> Path:
    """Path of a shipped case study (``case_study_1``, ``case_study_2``)."""
    return CONFIG_DIR / "case_studies" / f"{name}.yaml"


def available_case_studies() -> list[str]:
    """Names of the shipped case studies."""
    return sorted(p.stem for p in (CONFIG_DIR / "case_studies").glob("*.yaml"))


def load_design_config(path_or_name: str | Path) -> DesignConfig:
    """A design config from a YAML file or a shipped case-study name.

    File paths inside (``parts[].file``) are taken relative to the config file's folder.
    """
    s = str(path_or_name)
    p = Path(s)
    if not p.exists() and not s.endswith((".yaml", ".yml")):
        shipped = case_study_path(s)
        if not shipped.exists():
            raise ConfigError(f"unknown design config {s!r}: not a file, and not a shipped case study ({', '.join(available_case_studies())})")
        p = shipped
    return design_config_from_data(read_yaml(p), str(p), p.parent)


def design_config_from_data(data: object, source: str, base: str | Path) -> DesignConfig:
    """A design config from parsed YAML ``data`` (``source`` names it in errors); relative
    ``parts[].file`` paths are taken relative to the folder ``base``."""
    cfg: DesignConfig = validate(DesignConfig, data, source)
    parts = []
    for part in cfg.parts:
        if part.file is not None and not Path(part.file).is_absolute():
            part = part.model_copy(update={"file": str((Path(base) / part.file).resolve())})
        parts.append(part)
    return cfg.model_copy(update={"parts": parts})
