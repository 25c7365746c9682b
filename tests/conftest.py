"""Shared test fixtures: the ``../shared`` data folder beside the repository, and its real parts.

The real-part meshes in ``../shared/data/workpieces`` were made by others; tests read them in place
(never copy them into the repository) and skip, with a reason, when the folder is absent.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest
import trimesh

from gafd.grasp_set import GraspSet

#: The repository's sibling folder ``../shared`` (CI checks it out beside the repository).
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
WORKPIECES = SHARED / "data" / "workpieces"
MANIFEST = WORKPIECES / "MANIFEST.tsv"

SKIP_REASON = (
    "../shared/data/workpieces not found: real-part tests need the shared data folder beside the "
    "repository (CI has it)"
)

#: Fixtures that read ../shared: tests using them get the ``shared`` marker automatically.
SHARED_FIXTURES = {"workpiece_file", "manifest_rows"}


def workpiece(name: str) -> Path:
    """Path of ``../shared/data/workpieces/<name>``; skips the calling test when it is absent."""
    path = WORKPIECES / name
    if not path.is_file():
        pytest.skip(SKIP_REASON)
    return path


def read_manifest(missing_ok: bool = False) -> list[dict[str, str]]:
    """The rows of ``MANIFEST.tsv`` as dicts (column name -> text), in file order.

    Args:
        missing_ok: return [] when the manifest is absent instead of skipping the calling test
            (for use at collection time, e.g. in ``parametrize``).
    """
    if not MANIFEST.is_file():
        if missing_ok:
            return []
        pytest.skip(SKIP_REASON)
    with MANIFEST.open(newline="") as f:
        return [dict(row) for row in csv.DictReader(f, delimiter="\t")]


def manifest_params() -> list:
    """``pytest.param`` per manifest row (id: the file name), or one ``None`` that skips when absent."""
    rows = read_manifest(missing_ok=True)
    if not rows:
        return [pytest.param(None, id="no-shared-data")]
    return [pytest.param(row, id=row["file"]) for row in rows]


def extents_mm(row: dict[str, str]) -> list[float]:
    """The manifest's ``extents_mm`` ("60.0x50.0x60.0") as three floats."""
    return [float(x) for x in row["extents_mm"].split("x")]


@pytest.fixture
def workpiece_file():
    """The :func:`workpiece` helper: ``workpiece_file("rs_can.obj")`` -> path, or skip."""
    return workpiece


@pytest.fixture
def manifest_rows() -> list[dict[str, str]]:
    """All rows of ``MANIFEST.tsv`` (skips when the shared folder is absent)."""
    return read_manifest()


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SHARED_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.shared)


# ----------------------------------------------------------------------------- shared fixtures

#: radius of the test ball, mm (the paper's 40 mm ball)
BALL_R = 20.0


@pytest.fixture(scope="session", autouse=True)
def _isolated_decomposition_cache(tmp_path_factory):
    """Keep the collision-geometry cache of the test session in a temporary folder."""
    from gafd.sim import clear_memory_cache

    old = os.environ.get("GAFD_CACHE")
    os.environ["GAFD_CACHE"] = str(tmp_path_factory.mktemp("gafd_cache"))
    clear_memory_cache()
    yield
    if old is None:
        os.environ.pop("GAFD_CACHE", None)
    else:
        os.environ["GAFD_CACHE"] = old
    clear_memory_cache()


@pytest.fixture(scope="module")
def ball() -> trimesh.Trimesh:
    """A 40 mm ball (icosphere) resting on the table, world frame."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=BALL_R)
    m.apply_translation([0.0, 0.0, BALL_R])
    return m


@pytest.fixture(scope="module")
def ball_grasp() -> GraspSet:
    """The antipodal grasp of :func:`ball` across its equator along x."""
    return GraspSet.antipodal([0.0, 0.0, BALL_R], BALL_R, epsilon=0.1)


@pytest.fixture(scope="module")
def ball_g(ball, ball_grasp) -> trimesh.Trimesh:
    """:func:`ball` in the gripper frame of :func:`ball_grasp`."""
    from gafd.fingertip import part_in_gripper_frame

    return part_in_gripper_frame(ball, ball_grasp)


def ball_fingers(ball, ball_grasp, ball_g, gripper: str = "yumi_smart_gripper", material: str = "pla") -> dict:
    """Left (-1) and right (+1) fingers designed for the ball alone."""
    from gafd.body import build_finger
    from gafd.config import load_gripper, load_materials
    from gafd.fingertip import build_fingertip

    grip = load_gripper(gripper)
    mat = load_materials().material(material)
    return {j: build_finger(build_fingertip(ball, ball_grasp, j), j, {"ball": ball_g}, {"ball": 0.0}, grip, mat) for j in (-1, 1)}


def fake_pick(calls: list):
    """A deterministic stand-in for ``simulate_design``: each part's success is a hash of its name,
    grasp slot and the design's order (so designs differ), and ``calls`` gets one entry per call."""
    import zlib

    def pick(design, names=None):
        calls.append(1)
        return {n: {"success": bool(zlib.crc32(f"{n}:{pd.grasp_index}:{design.order}".encode()) % 3)}
                for n, pd in design.parts.items() if names is None or n in names}

    return pick


def tiny_library(tmp_path: Path) -> Path:
    """A small part library (validation split, 2-3 parts of 6 shapes, ABS) with its own prepared-part
    store under ``tmp_path``: the YAML file's path."""
    f = tmp_path / "lib.yaml"
    f.write_text(
        "kind: library\nname: tiny\nsplit: validation\nn_parts: [2, 3]\nshapes_per_family: 2\n"
        "kinds: [ball, box, cylinder]\npart_materials: [abs]\n"
        f"store: {tmp_path / 'store'}\ngrasp: {{n_points: 150, top: 8}}\n"
    )
    return f
