"""STEP export (the step extra): fingers.step re-read with OpenCascade matches the meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import gafd.export as export
from gafd.cli import main
from gafd.errors import GafdError
from gafd.export import STEP_EXTRA_HINT, read_step_solids, step_available, write_design, write_step

needs_step = pytest.mark.skipif(not step_available(), reason="the step extra (cadquery-ocp-novtk) is not installed")


def _close(solid: dict, mesh: trimesh.Trimesh) -> None:
    """Volume and bounding box within 0.1 % of the mesh's (the box relative to its extent)."""
    assert solid["volume_mm3"] == pytest.approx(mesh.volume, rel=1e-3)
    ext = mesh.extents
    assert np.all(np.abs(np.asarray(solid["bounds_mm"]) - mesh.bounds) <= 1e-3 * ext), (solid["bounds_mm"], mesh.bounds)


@pytest.fixture(scope="module")
def design():
    from gafd.design_config import load_design_config
    from gafd.pipeline import run_design

    return run_design(load_design_config("case_study_2"))


@needs_step
def test_fingers_step_re_read_matches_the_meshes(design, tmp_path):
    meshes = {f"finger_{k}": f.mesh for k, f in design.fingers.items()}
    path = write_step(tmp_path / "fingers.step", meshes)
    text = path.read_text(errors="replace")
    assert "ISO-10303-21" in text and "MILLI" in text  # a STEP file in millimetres
    solids = read_step_solids(path)
    assert len(solids) == 2
    for s, m in zip(solids, meshes.values()):
        _close(s, m)


@needs_step
def test_a_face_with_a_hole_and_a_bad_mesh(tmp_path):
    plate = trimesh.creation.box(extents=(30.0, 20.0, 5.0))
    hole = trimesh.creation.cylinder(radius=4.0, height=10.0, sections=24)
    holed = trimesh.boolean.difference([plate, hole], engine="manifold")  # top and bottom faces have an inner loop
    (s,) = read_step_solids(write_step(tmp_path / "h.step", {"plate": holed}))
    _close(s, holed)
    assert s["volume_mm3"] < plate.volume - 200  # the hole is there
    open_box = plate.copy()
    open_box.update_faces(np.arange(len(open_box.faces)) > 0)
    with pytest.raises(GafdError, match="not a closed"):
        write_step(tmp_path / "bad.step", {"open": open_box})


@needs_step
def test_write_design_writes_fingers_step(design, tmp_path):
    out = write_design(tmp_path / "d", report=design.report(), report_md="# x\n", design=design, pictures=False,
                       html=False, step=True)
    rep = json.loads((out / "report.json").read_text())
    assert "fingers.step" in rep["files"] and rep["exports"]["step"]["solids"] == ["finger_left", "finger_right"]
    for s, k in zip(read_step_solids(out / "fingers.step"), ("left", "right")):
        _close(s, design.fingers[k].mesh)
    assert "report.html" not in rep["files"] and not (out / "report.html").exists()


@needs_step
def test_write_fingers_step_for_saved_designs(design, tmp_path):
    # the call agents/compare.py makes for each design `gafd compare --save-designs` exports
    path = export.write_fingers_step(tmp_path / "task0" / "baseline", design)
    assert path == tmp_path / "task0" / "baseline" / "fingers.step"
    for s, k in zip(read_step_solids(path), ("left", "right")):
        _close(s, design.fingers[k].mesh)
    assert export.write_fingers_step(tmp_path / "none", object()) is None and not (tmp_path / "none").exists()


@needs_step
def test_a_failed_step_export_is_reported_not_fatal(design, tmp_path, monkeypatch):
    def broken(path, solids):
        raise GafdError("STEP export: the writer failed (test)")

    monkeypatch.setattr(export, "write_step", broken)  # the forked child runs the same code
    out = write_design(tmp_path / "d", report=design.report(), report_md="# x\n", design=design, pictures=False,
                       html=False, step=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["exports"]["step"] == {"file": None, "failed": "STEP export: the writer failed (test)"}
    assert sorted(p.name for p in out.iterdir()) == sorted(rep["files"])  # no stray file left


def test_without_the_extra_the_report_says_it_skipped(design, tmp_path, monkeypatch):
    monkeypatch.setattr(export, "step_available", lambda: False)
    out = write_design(tmp_path / "d", report=design.report(), report_md="# x\n", design=design, pictures=False,
                       html=False, step=True)
    rep = json.loads((out / "report.json").read_text())
    assert rep["exports"]["step"] == {"file": None, "skipped": STEP_EXTRA_HINT}
    assert not (out / "fingers.step").exists() and "fingers.step" not in rep["files"]
    with pytest.raises(GafdError, match="step extra"):
        write_step(tmp_path / "x.step", {"f": design.fingers["left"].mesh})
    assert export.write_fingers_step(tmp_path / "y", design) is None


@pytest.mark.slow
def test_gafd_design_writes_step_page_and_print_checks(tmp_path, capfd):
    out = tmp_path / "cs1"
    assert main(["design", "case_study_1", "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert (out / "report.html").is_file() and "report.html" in rep["files"]
    assert rep["print_check"]["fingers"]["left"]["wall"]["rule_mm"] == 0.8
    assert "## Print checks" in (out / "report.md").read_text()
    if step_available():
        assert (out / "fingers.step").is_file() and rep["exports"]["step"]["file"] == "fingers.step"
    else:
        assert rep["exports"]["step"]["skipped"] == STEP_EXTRA_HINT
    assert main(["design", "case_study_1", "--out", str(out), "--quiet", "--force", "--no-step"]) == 0
    assert not (out / "fingers.step").exists()
    got = capfd.readouterr()
    assert "Statistics" not in got.out + got.err  # OpenCascade's transfer statistics do not reach the terminal
    assert "designed case_study_1" in got.out
