"""End to end: `gafd design` on the paper's case studies and on real parts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gafd.cli import main
from gafd.design_config import DesignConfig, PartSpec, ShapeSpec, load_design_config
from gafd.errors import ConfigError
from gafd.multifunction import paper_order
from gafd.pipeline import build_design, prepare, run_design


@pytest.fixture(scope="module", params=["case_study_1", "case_study_2"])
def case_design(request):
    return request.param, run_design(load_design_config(request.param))


def test_case_studies_are_feasible_watertight_and_collision_free(case_design) -> None:
    name, d = case_design
    assert d.feasible, d.reasons
    rep = d.report()
    assert rep["feasible"] and rep["reasons"] == []
    for jaw in ("left", "right"):
        f = d.fingers[jaw]
        assert f.mesh.is_watertight and f.mesh.is_volume
        assert rep["fingers"][jaw]["watertight"] and rep["fingers"][jaw]["volume_mm3"] > 1000
        assert f.finger_length_mm <= d.prepared.gripper.max_finger_length_mm
    for p in rep["parts"]:
        assert p["collision_free"] is True
        assert p["epsilon_final"] > 0
        assert p["contact"]["left"]["Ap_mm2"] > 0 and p["contact"]["right"]["Ap_mm2"] > 0


def test_case_study_orders_follow_the_paper_rule(case_design) -> None:
    name, d = case_design
    for jaw in ("left", "right"):
        own = {n: (d.merged.parts[n].ap_before[jaw], d.merged.parts[n].as_before[jaw]) for n in d.parts}
        assert d.order[jaw] == paper_order(own)


def test_table_1_of_the_paper_reproduced_by_the_ordering_rule() -> None:
    # Table 1: (Ap, As) in mm^2 of the ball and the gear fingertips
    assert paper_order({"ball": (230, 241), "gear": (38, 38)})[0] == "ball"  # case study 1, both fingers
    assert paper_order({"ball": (169, 174), "gear": (169, 169)})[0] == "gear"  # case study 2 right: tie -> smaller As
    assert paper_order({"ball": (160, 165), "gear": (172, 172)})[0] == "gear"  # case study 2 left


def test_the_order_is_a_decision_and_changes_the_result() -> None:
    prepared = prepare(load_design_config("case_study_1"))
    a = build_design(prepared, None, ["ball", "rack_gear"], ["ball", "rack_gear"], clash=False)
    b = build_design(prepared, None, ["rack_gear", "ball"], ["rack_gear", "ball"], clash=False)
    assert a.order["left"] == ["ball", "rack_gear"] and b.order["left"] == ["rack_gear", "ball"]
    assert a.merged.left.surface.shape != b.merged.left.surface.shape or not np.allclose(a.merged.left.surface, b.merged.left.surface)
    assert a.merged.parts["ball"].ap_after != b.merged.parts["ball"].ap_after
    with pytest.raises(ConfigError, match="permutation"):
        build_design(prepared, None, ["ball"], None)
    with pytest.raises(ConfigError, match="grasp choice"):
        build_design(prepared, {"ball": 999})


def test_cli_default_designs_case_study_1_into_gafd_out(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["design", "--quiet"]) == 0
    out = tmp_path / "gafd-out" / "case_study_1"
    for f in ("finger_left.stl", "finger_right.stl", "fingers.3mf", "scene.glb", "report.json", "report.md",
              "finger_left.png", "grasp_ball.png", "contacts.png"):
        assert (out / f).is_file(), f
    rep = json.loads((out / "report.json").read_text())
    assert rep["feasible"] is True
    assert set(rep["order"]) == {"left", "right"} and rep["order"]["left"][0] == "ball"
    for p in rep["parts"]:
        assert {"name", "grasp", "contact", "epsilon_final", "collision_free"} <= set(p)
        assert {"Ap_mm2", "As_mm2"} <= set(p["contact"]["left"]) and "epsilon" in p["grasp"]
    for jaw in ("left", "right"):
        assert {"file", "volume_mm3", "mass_g", "watertight"} <= set(rep["fingers"][jaw])
    assert {"total", "grasp_stage", "fingertips", "bodies", "clash"} <= set(rep["timing_s"])
    stl = trimesh.load(out / "finger_left.stl")
    assert stl.is_watertight
    assert (out / "finger_left.stl").read_bytes()[:5] != b"solid"  # binary STL
    # an existing folder is not overwritten without --force
    assert main(["design", "--quiet"]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main(["design", "--quiet", "--force"]) == 0


def test_cli_user_errors_exit_2_and_infeasible_exits_0(tmp_path, capsys) -> None:
    assert main(["design", "no_such_case", "--quiet", "--out", str(tmp_path / "a")]) == 2
    assert "unknown design config" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nparts:\n  - {name: p, shape: {kind: ball, params: {diameter: 30}}, colour: red}\n")
    assert main(["design", str(bad), "--quiet", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "colour" in err
    # a part wider than the YuMi's 50 mm stroke: designed nothing, here is why -> exit 0
    big = tmp_path / "big.yaml"
    big.write_text("name: big\nparts:\n  - {name: slab, shape: {kind: box, params: {size_x: 80, size_y: 70, size_z: 20}}, material: abs}\n")
    assert main(["design", str(big), "--quiet", "--out", str(tmp_path / "c")]) == 0
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    assert rep["feasible"] is False and any("wider than the stroke" in r for r in rep["reasons"])


REAL_SETS = {
    "lemon+angle_block": [("rs_lemon.stl", "m"), ("tm_angle_block.stl", "inch")],
    "motor_cover+shaft": [("pb_diff_motor_cover.stl", "mm"), ("pb_diff_leftshaft.stl", "mm")],
    "xyz_cube+h101": [("tm_xyz_cube.stl", "mm"), ("pb_fr12_h101.stl", "m")],
    "lemon+cube+motor_cover": [("rs_lemon.stl", "m"), ("tm_xyz_cube.stl", "mm"), ("pb_diff_motor_cover.stl", "mm")],
}


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("label", list(REAL_SETS))
def test_real_part_sets_are_designed_or_refused_with_reasons(label, workpiece_file) -> None:
    parts = [PartSpec(name=Path(f).stem, file=str(workpiece_file(f)), units=u, material="abs") for f, u in REAL_SETS[label]]
    d = run_design(DesignConfig(name=label, parts=parts))
    if d.feasible:
        for f in d.fingers.values():
            assert f.mesh.is_volume
        for p in d.report()["parts"]:
            assert p["collision_free"] and p["epsilon_final"] > 0
    else:
        assert d.reasons and all(isinstance(r, str) and r for r in d.reasons)


def test_contact_maps_show_each_parts_merged_contact(case_design, tmp_path):
    from gafd.multifunction import JAWS
    from gafd.render import contact_nodes, render_contact_maps
    from gafd.fingertip import node_weights

    name, design = case_design
    for jaw in JAWS:
        tip = design.merged.fingertip(jaw)
        w = node_weights(len(tip.y), len(tip.z), tip.res_mm)
        for n in design.prepared.names:
            m = contact_nodes(design, n, jaw)
            assert m.shape == tip.surface.shape
            # the nodes drawn are exactly the contact the merge reports (its projected area)
            assert float(w[m].sum()) == pytest.approx(design.merged.parts[n].after[jaw].ap_mm2, rel=1e-9, abs=1e-9)
    f = render_contact_maps({"paper": design}, tmp_path / "c.png", name)
    assert f.is_file() and f.stat().st_size > 10_000
