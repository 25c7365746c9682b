"""Validated configuration: grippers, materials, and the loaders of the YAML files in ``configs/``.

Every loader validates with pydantic; a wrong key or value raises :class:`gafd.errors.ConfigError`
naming the file, the key and what is allowed.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gafd.errors import ConfigError

#: The repository's ``configs/`` folder (an editable install reads it in place).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class GripForce(_Strict):
    """Grip force range of the gripper, N (total force each jaw applies on the part)."""

    min_N: float = Field(gt=0)
    max_N: float = Field(gt=0)
    default_N: float = Field(gt=0)

    @model_validator(mode="after")
    def _order(self) -> "GripForce":
        if not self.min_N <= self.default_N <= self.max_N:
            raise ValueError(f"need min_N <= default_N <= max_N, got {self.min_N}, {self.default_N}, {self.max_N}")
        return self


class BoltHole(_Strict):
    """One hole of the jaw's mounting pattern, on the jaw face (y along the jaw width, z up), mm."""

    y_mm: float
    z_mm: float
    diameter_mm: float = Field(gt=0)


class JawInterface(_Strict):
    """The jaw's finger mounting face and bolt pattern, in jaw-face coordinates (mm, centred)."""

    face_width_mm: float = Field(gt=0, description="along y")
    face_height_mm: float = Field(gt=0, description="along z")
    plate_thickness_mm: float = Field(gt=0, default=4.0)
    holes: list[BoltHole] = Field(min_length=1)


class Gripper(_Strict):
    """A parallel-jaw gripper, from its datasheet."""

    name: str
    manufacturer: str
    model: str
    source: str = Field(description="where the figures come from")
    stroke_mm: float = Field(gt=0, description="largest jaw opening minus the smallest (both jaws together)")
    min_opening_mm: float = Field(ge=0, default=0.0)
    synchronous: bool = True
    grip_force: GripForce
    opening_force: GripForce | None = Field(
        default=None,
        description="force range of the jaws opening (internal grasps), N; default: the closing force range",
    )
    payload_kg: float = Field(gt=0)
    max_finger_length_mm: float = Field(gt=0, description="from the jaw face to the fingertip's end")
    jaw: JawInterface
    finger_clearance_mm: float = Field(ge=0, default=2.0, description="lowest fingertip height above the table")

    @property
    def open_force(self) -> GripForce:
        """The force range of the jaws opening (an internal grasp's grip force), N: ``opening_force``
        where the record gives it, else the closing force range ``grip_force``."""
        return self.opening_force if self.opening_force is not None else self.grip_force

    @property
    def max_opening_mm(self) -> float:
        """The widest the jaws open, mm."""
        return self.min_opening_mm + self.stroke_mm


class Material(_Strict):
    """A finger or part material."""

    density_kg_m3: float = Field(gt=0)
    youngs_modulus_GPa: float = Field(gt=0)
    kind: Literal["finger", "part", "both"] = "both"
    printable: bool = False
    source: str = ""
    #: print rules of a printable finger material (:mod:`gafd.printcheck`): the nozzle diameter,
    #: the thinnest wall that prints solid (two perimeters of that nozzle, or more), the steepest
    #: overhang from the vertical that prints without support, and the tensile strength of a
    #: printed part (the weaker, across-layer figure), MPa; None where the material is not printed
    nozzle_mm: float | None = Field(default=None, gt=0)
    min_wall_mm: float | None = Field(default=None, gt=0)
    max_overhang_deg: float | None = Field(default=None, gt=0, lt=90)
    tensile_strength_MPa: float | None = Field(default=None, gt=0)

    @property
    def density_kg_mm3(self) -> float:
        """Density, kg/mm^3."""
        return self.density_kg_m3 * 1e-9


class FrictionPair(_Strict):
    """Static friction coefficient of a finger material on a part material."""

    finger: str
    part: str
    mu: float = Field(gt=0, lt=3)
    source: str = ""


class MaterialTable(_Strict):
    """Materials and friction pairs (``configs/materials.yaml``)."""

    materials: dict[str, Material]
    friction: list[FrictionPair]

    @model_validator(mode="after")
    def _known(self) -> "MaterialTable":
        for i, pair in enumerate(self.friction):
            for role, name in (("finger", pair.finger), ("part", pair.part)):
                if name not in self.materials:
                    raise ValueError(f"friction[{i}].{role}: unknown material {name!r}; known: {sorted(self.materials)}")
        return self

    def material(self, name: str) -> Material:
        """The material called ``name``; ConfigError listing the known ones otherwise."""
        try:
            return self.materials[name]
        except KeyError:
            raise ConfigError(f"unknown material {name!r}; known materials: {', '.join(sorted(self.materials))}") from None

    def mu(self, finger: str, part: str) -> float:
        """Friction coefficient of ``finger`` on ``part``; ConfigError when the pair is not in the table."""
        self.material(finger)
        self.material(part)
        for pair in self.friction:
            if pair.finger == finger and pair.part == part:
                return pair.mu
        known = sorted({p.part for p in self.friction if p.finger == finger})
        raise ConfigError(
            f"no friction coefficient for finger material {finger!r} on part material {part!r} in the "
            f"materials table; parts with a value for {finger!r}: {', '.join(known) or 'none'}"
        )


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line for a pydantic ``ValidationError``: ``source: key.path: what is wrong; ...``."""
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        parts.append(f"{loc}: {msg}")
    return f"{source}: " + "; ".join(parts)


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A YAML mapping repeats a key (PyYAML would silently keep the last value)."""


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a mapping with a repeated key.

    Safe: only plain YAML types are built (no Python objects, nothing runs). Keys that a merge key
    (``<<: *base``) brings in may be overridden, as YAML intends; a key written twice may not.
    """

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:  # type: ignore[override]
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, yaml.Node] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    seen = first.setdefault(key, key_node)
                except TypeError:  # unhashable key: the base class reports it
                    continue
                if seen is not key_node:
                    raise DuplicateKeyError(
                        None, None,
                        f"duplicate key {key!r} at line {key_node.start_mark.line + 1} "
                        f"(first at line {seen.start_mark.line + 1})",
                        key_node.start_mark,
                    )
        return super().construct_mapping(node, deep=deep)


def _yaml_error_line(e: yaml.YAMLError) -> str:
    """A YAML error as one line: ``at line L, column C: what is wrong`` (1-based)."""
    if isinstance(e, DuplicateKeyError):
        return f": {e.problem}"
    if not isinstance(e, yaml.MarkedYAMLError):
        return ": " + " ".join(str(e).split())
    mark = e.problem_mark or e.context_mark
    what = e.problem or e.context or "syntax error"
    if e.context and e.problem:
        started = ""
        if e.context_mark is not None and mark is not None and e.context_mark.line != mark.line:
            started = f" from line {e.context_mark.line + 1}"
        what = f"{what} ({e.context}{started})"
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{where}: {' '.join(what.split())}"


def parse_yaml(text: str, source: str) -> Any:
    """Parse YAML text with :class:`UniqueKeyLoader`; ConfigError naming ``source``, line and column.

    The one YAML parser of GAFD: every config file (grippers, materials, design jobs, task sets,
    reward weights, training) is read through it.
    """
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: not valid YAML{_yaml_error_line(e)}") from None
    except RecursionError:
        raise ConfigError(f"{source}: not valid YAML: nested too deeply") from None


def read_yaml(path: Path | str) -> Any:
    """Read a YAML file (UTF-8); ConfigError naming the file when it is missing, unreadable or
    malformed, and the line and column of a syntax error or a repeated key."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such config file")
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text (UTF-8) file: byte {e.start} is {raw[e.start:e.start + 1]!r}") from None
    return parse_yaml(text, str(p))


def validate(model: type[BaseModel], data: Any, source: str) -> Any:
    """Validate ``data`` against ``model``; ConfigError with file and key on failure."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, source)) from None


def available_grippers() -> list[str]:
    """Names of the grippers shipped in ``configs/grippers``."""
    return sorted(p.stem for p in (CONFIG_DIR / "grippers").glob("*.yaml"))


@functools.lru_cache(maxsize=32)
def _load_gripper_file(path: str) -> Gripper:
    return validate(Gripper, read_yaml(path), path)


def load_gripper(name_or_path: str | Path) -> Gripper:
    """A gripper by shipped name (``yumi_smart_gripper``) or YAML file path."""
    s = str(name_or_path)
    p = Path(s)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return _load_gripper_file(str(p.resolve()))
    shipped = CONFIG_DIR / "grippers" / f"{s}.yaml"
    if not shipped.exists():
        raise ConfigError(f"unknown gripper {s!r}; shipped grippers: {', '.join(available_grippers())} (or give a YAML file)")
    return _load_gripper_file(str(shipped))


@functools.lru_cache(maxsize=8)
def _load_materials_file(path: str) -> MaterialTable:
    return validate(MaterialTable, read_yaml(path), path)


def load_materials(path: str | Path | None = None) -> MaterialTable:
    """The materials table (default ``configs/materials.yaml``)."""
    p = Path(path) if path is not None else CONFIG_DIR / "materials.yaml"
    return _load_materials_file(str(p.resolve()))


DEFAULT_GRIPPER = "yumi_smart_gripper"
DEFAULT_FINGER_MATERIAL = "pla_tpu_pad"
DEFAULT_PART_MATERIAL = "aluminium"
