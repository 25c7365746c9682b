"""``gafd doctor PART``: the few lines about one part and gripper, and its --json."""

from __future__ import annotations

import json

import pytest

from gafd import shapes
from gafd.cli import main
from gafd.config import DEFAULT_GRIPPER, load_gripper


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    d = tmp_path_factory.mktemp("doctor")
    shapes.make_shape("ball", diameter=30.0).export(d / "ball.stl")
    shapes.make_shape("box", size_x=70.0, size_y=70.0, size_z=20.0).export(d / "plate.stl")
    return d


def test_a_sphere_that_fits(parts, tmp_path, capsys) -> None:
    out = tmp_path / "d.json"
    assert main(["doctor", str(parts / "ball.stl"), "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    d = json.loads(out.read_text())
    g = load_gripper(DEFAULT_GRIPPER)
    need = d["size"]["narrowest_width_mm"] + 2 * d["stroke"]["clearance_per_side_mm"]
    assert d["size"]["narrowest_width_mm"] == pytest.approx(30.0, abs=0.3)
    assert d["stroke"]["fits"] and d["stroke"]["spare_mm"] == pytest.approx(g.max_opening_mm - need)
    assert any(ln.startswith("  stroke: fits") and f"({g.max_opening_mm - need:.1f} mm to spare)" in ln for ln in lines)
    assert d["mass"]["fits"] and d["mass"]["payload_kg"] == g.payload_kg
    assert d["contact"]["model"] == "soft" and d["grasp_sets"]["n_ranked"] >= 1 and d["grasp_sets"]["best_epsilon"] > 0
    assert d["body"]["feasible"] and d["body"]["grasp_set"] >= 1
    assert any("body: a finger pair can be built" in ln for ln in lines)
    assert any(ln.startswith("  internal grasps:") for ln in lines)
    assert 5 <= len(lines) <= 14, lines  # a few lines
    # the JSON file is not overwritten without --force
    assert main(["doctor", str(parts / "ball.stl"), "--json", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


def test_a_part_wider_than_the_stroke_says_by_how_much(parts, capsys) -> None:
    assert main(["doctor", str(parts / "plate.stl")]) == 0
    out = capsys.readouterr().out
    g = load_gripper(DEFAULT_GRIPPER)
    short = 70.0 + 2 * 2.0 - g.max_opening_mm  # width + the grasp clearance on both sides - max opening
    assert f"stroke: TOO WIDE by {short:.1f} mm" in out and f"needs {short:.1f} mm more stroke" in out
    assert "pose(s) [2, 3, 4, 5] fit the stroke" in out  # standing on an edge it is 20 mm wide
    assert "grasp sets: none feasible" in out and "wider than the stroke" in out
    assert "body: none" in out
    # on its edge the plate fits
    assert main(["doctor", str(parts / "plate.stl"), "--pose", "2"]) == 0
    assert "stroke: fits" in capsys.readouterr().out


@pytest.mark.parametrize("argv,what", [
    (["doctor", "/nonexistent/part.stl"], "no such file"),
    (["doctor", "PLATE", "--pose", "99"], "pose 99 out of range"),
    (["doctor", "PLATE", "--gripper", "nope"], "unknown gripper 'nope'"),
    (["doctor", "PLATE", "--part-material", "cheese"], "cheese"),
])
def test_bad_input_is_one_line_and_exit_2(parts, capsys, argv, what) -> None:
    argv = [str(parts / "plate.stl") if a == "PLATE" else a for a in argv]
    assert main(argv) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gafd doctor: error:") and what in err[0], cap.err
    assert "Traceback" not in cap.err
