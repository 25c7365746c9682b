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
    from gafd.grasp_set import JAWS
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


# ------------------------------------------------------------------------------ a finger that cannot be built
def _overhang_column(path: Path) -> Path:
    """A 20 x 40 x 70 mm column whose top overhangs one side by 20 mm (sloping down ~44 deg), as STL (mm).

    Lying on its side (stable poses 2 and 3) it is gripped across its 20 mm; the finger on the
    overhang's side has no body that clears the overhang within the YuMi's jaw opening, the
    other finger has one.
    """
    import manifold3d

    from gafd.body import manifold_to_trimesh

    profile = [[-10.0, 0.0], [10.0, 0.0], [10.0, 50.952], [30.0, 70.0], [-10.0, 70.0]]  # (x, z), mm
    m = manifold_to_trimesh(manifold3d.Manifold.extrude(manifold3d.CrossSection([profile]), 40.0))
    v = np.asarray(m.vertices)
    mesh = trimesh.Trimesh(np.column_stack([v[:, 0], v[:, 2] - 20.0, v[:, 1]]), np.asarray(m.faces)[:, ::-1])
    assert mesh.is_volume
    mesh.export(path)
    return path


@pytest.mark.parametrize("pose,missing", [(3, "right"), (2, "left")])
def test_cli_exports_the_finger_that_exists_when_the_other_cannot_be_built(tmp_path, capsys, pose, missing) -> None:
    part = _overhang_column(tmp_path / "overhang.stl")
    out = tmp_path / "out"
    # the one-shot rule: the paper's loop finds a feasible design for this part (tests/test_loop.py)
    assert main(["design", "--part", str(part), "--pose", str(pose), "--out", str(out), "--quiet", "--one-shot"]) == 0  # was KeyError: 'right'
    stdout = capsys.readouterr().out
    built = "left" if missing == "right" else "right"
    rep = json.loads((out / "report.json").read_text())
    # this part in this pose leaves exactly the `missing` finger unbuilt (if not, the fixture needs a new part)
    assert set(rep.get("missing_fingers", {})) == {missing}, rep["reasons"]
    assert rep["missing_fingers"][missing].startswith(f"{missing} finger: body clearance")
    assert rep["feasible"] is False and set(rep["fingers"]) == {built}
    assert any(r.startswith(f"finger body: {missing} finger") for r in rep["reasons"])
    assert not (out / f"finger_{missing}.stl").exists()
    assert trimesh.load(out / f"finger_{built}.stl").is_volume
    assert f"finger_{built}.stl" in rep["files"] and f"finger_{missing}.stl" not in rep["files"]
    assert len(trimesh.load(out / "fingers.3mf").geometry) == 1
    assert set(trimesh.load(out / "scene.glb").graph.nodes_geometry) == {"overhang/part", f"overhang/finger_{built}"}
    md = (out / "report.md").read_text()
    assert "## Missing fingers" in md and f"**{missing}** finger (finger_{missing}.stl) not built" in md
    assert f"designed only the {built} finger" in stdout
    # gafd validate on it: one line saying which finger is missing
    assert main(["validate", str(out), "--no-render", "--robustness", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"no {missing} finger" in err[0], err


BALL_YAML = "name: b\nparts:\n  - {name: ball, shape: {kind: ball, params: {diameter: 30}}}\n"


@pytest.mark.parametrize("failing", [(), ("left",), ("right",), ("left", "right")], ids=["none", "left", "right", "both"])
def test_any_combination_of_unbuilt_fingers_is_exported_and_reported(tmp_path, monkeypatch, capsys, failing) -> None:
    import gafd.pipeline as pipeline
    from gafd.errors import InfeasibleDesign

    real = pipeline.build_finger

    def build(tip, jaw, *a, **k):
        if jaw in failing:
            raise InfeasibleDesign(f"{jaw} finger: injected failure")
        return real(tip, jaw, *a, **k)

    monkeypatch.setattr(pipeline, "build_finger", build)
    cfg = tmp_path / "b.yaml"
    cfg.write_text(BALL_YAML)
    out = tmp_path / "out"
    assert main(["design", str(cfg), "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep.get("missing_fingers", {}) == {j: f"{j} finger: injected failure" for j in failing}
    assert rep["feasible"] is (not failing)
    for jaw in ("left", "right"):
        assert (out / f"finger_{jaw}.stl").is_file() is (jaw not in failing)
        assert (jaw in rep["fingers"]) is (jaw not in failing)
        assert (f"finger body: {jaw} finger: injected failure" in rep["reasons"]) is (jaw in failing)
    if failing == ("left", "right"):
        assert sorted(x.name for x in out.iterdir()) == ["report.json", "report.md"]


def test_a_design_refused_before_the_bodies_reports_both_fingers_missing(tmp_path) -> None:
    big = tmp_path / "big.yaml"
    big.write_text("name: big\nparts:\n  - {name: slab, shape: {kind: box, params: {size_x: 80, size_y: 70, size_z: 20}}, material: abs}\n")
    assert main(["design", str(big), "--quiet", "--out", str(tmp_path / "c")]) == 0
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    assert set(rep["missing_fingers"]) == {"left", "right"}
    assert all(w.startswith("not designed: slab: no feasible grasp set") for w in rep["missing_fingers"].values())


# ------------------------------------------------------------------------------ design --validate
def test_design_validate_failure_leaves_no_folder(tmp_path, monkeypatch, capsys) -> None:
    import gafd.validate
    from gafd.errors import GafdError

    cfg = tmp_path / "b.yaml"
    cfg.write_text(BALL_YAML)
    out = tmp_path / "out"
    seen: list[Path] = []

    def failing(folder, **kw):
        seen.append(Path(folder))
        assert (Path(folder) / "finger_left.stl").is_file()  # the complete design, before it is committed
        (Path(folder) / "sim_ball").mkdir()
        raise GafdError("pick test: injected failure")

    monkeypatch.setattr(gafd.validate, "validate_folder", failing)
    assert main(["design", str(cfg), "--out", str(out), "--quiet", "--validate", "--robustness", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "injected failure" in err[0], err
    assert seen and seen[0] != out
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b.yaml"]  # no folder, no hidden temporary one

    out.mkdir()  # an existing design stays as it was
    (out / "report.json").write_text('{"old": true}')
    assert main(["design", str(cfg), "--out", str(out), "--quiet", "--validate", "--force"]) == 2
    assert sorted(x.name for x in out.iterdir()) == ["report.json"] and (out / "report.json").read_text() == '{"old": true}'

    def crashing(folder, **kw):
        raise RuntimeError("MuJoCo crashed (injected)")

    monkeypatch.setattr(gafd.validate, "validate_folder", crashing)
    with pytest.raises(RuntimeError, match="injected"):
        main(["design", str(cfg), "--out", str(tmp_path / "new"), "--quiet", "--validate"])
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b.yaml", "out"]

    def passing(folder, **kw):
        (Path(folder) / "sim_ball").mkdir()
        (Path(folder) / "sim_ball" / "after_shake.png").write_bytes(b"png")
        return {"ball": {"success": True}}

    monkeypatch.setattr(gafd.validate, "validate_folder", passing)
    assert main(["design", str(cfg), "--out", str(out), "--quiet", "--validate", "--force"]) == 0
    assert (out / "sim_ball" / "after_shake.png").is_file() and (out / "finger_right.stl").is_file()
    assert "pick ok" in capsys.readouterr().out
    assert sorted(x.name for x in tmp_path.iterdir()) == ["b.yaml", "out"]
