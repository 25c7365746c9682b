"""Shared test fixtures: the ``../shared`` data folder beside the repository, and its real parts.

The real-part meshes in ``../shared/data/workpieces`` were made by others; tests read them in place
(never copy them into the repository) and skip, with a reason, when the folder is absent.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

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
