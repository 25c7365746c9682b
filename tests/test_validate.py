"""Tests of the MuJoCo pick on real designs: the case studies, negative controls on a designed
finger pair, determinism, the collision geometry of designed fingers, ``gafd validate`` on a
design folder, and designs of real parts from ../shared (shared + slow).

The decomposition cache of this module lives in a temporary folder (cold builds, ~3 s per
case-study design on 2 cores).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import numpy as np
import pytest
import trimesh

from gafd.design_config import DesignConfig, PartSpec, load_design_config
from gafd.errors import GafdError
from gafd.pipeline import pick_setup, run_design, simulate_design
from gafd.sim import PickProtocol, build_geometry, build_scene, clear_memory_cache, run_pick

G = 9.81




@pytest.fixture(scope="module")
def cs1():
    d = run_design(load_design_config("case_study_1"))
    assert d.feasible, d.reasons
    return d


@pytest.fixture(scope="module")
def cs2():
    d = run_design(load_design_config("case_study_2"))
    assert d.feasible, d.reasons
    return d


@pytest.fixture(scope="module")
def cs1_sim(cs1):
    return simulate_design(cs1)


def _strip_times(res: dict) -> str:
    res = json.loads(json.dumps(res))
    for r in res.values():
        r.pop("wall_time_s", None)
        r.pop("build_time_s", None)
        for k in ("build_time_s", "compile_time_s", "cache_hits"):
            r["geometry"].pop(k, None)
        for k in ("wall_time_s", "build_time_s"):
            r.get("robustness", {}).pop(k, None)
    return json.dumps(res, sort_keys=True)


# ------------------------------------------------------------------------------ case studies
def test_case_study_1_every_part_picked(cs1, cs1_sim):
    assert set(cs1_sim) == {"ball", "rack_gear"}
    for name, r in cs1_sim.items():
        assert r["success"], (name, r["failure"], r["phases"])
        assert r["slip_mm"] < 5.0 and r["rotation_deg"] < 10.0
        assert r["grasp_error_mm"] < 1.0, name  # gripped where designed
        assert not r["approach_contact"], name
        assert r["holding_force_N"] > cs1.parts[name].mass_kg * G
        assert r["geometry"]["part_method"] in ("hull", "prism")
        # few pieces per finger: fine only where parts reach
        for side in ("left", "right"):
            regions = r["geometry"][f"{side}_regions"]
            assert set(regions) <= {"front", "back", "top"} and regions["front"] <= 48
            assert r["geometry"][f"{side}_pieces"] <= 64


def test_case_study_2_every_part_picked(cs2):
    res = simulate_design(cs2)
    assert set(res) == {"ball", "rack_gear"}
    for name, r in res.items():
        assert r["success"], (name, r["failure"], r["phases"])
        assert r["grasp_error_mm"] < 1.0, name


def test_rack_is_decomposed_exactly(cs1):
    s = pick_setup(cs1, "rack_gear")
    g = build_geometry(s)
    assert g.part.method == "prism" and g.part.n_pieces <= 16
    vol = sum(trimesh.Trimesh(vertices=p).convex_hull.volume for p in g.part.pieces)
    assert abs(vol - s.part_mesh.volume) < 1e-6 * s.part_mesh.volume


def _penetration(pieces: list[np.ndarray], pts: np.ndarray) -> float:
    """Deepest point of ``pts`` inside any of the convex ``pieces``, mm (0: none inside)."""
    from scipy.spatial import ConvexHull

    worst = 0.0
    for p in pieces:
        eq = ConvexHull(p).equations
        depth = -(pts @ eq[:, :3].T + eq[:, 3]).max(axis=1)
        worst = max(worst, float(depth.max()))
    return worst


@pytest.mark.parametrize("name", ["ball", "rack_gear"])
def test_designed_finger_collision_keeps_the_cavity(cs1, name):
    """The exact part at its grasp sinks at most ~the tolerance (0.4 mm) into the fingers'
    collision pieces; into the fingers' convex hulls it sinks by the imprint depth (2-4 mm)."""
    s = pick_setup(cs1, name)
    g = build_geometry(s)
    part_g = cs1.placed(name)["part"]
    pts = np.asarray(trimesh.sample.sample_surface_even(part_g, 8000, seed=0)[0])
    for side in ("left", "right"):
        pieces = getattr(g, side).pieces
        assert _penetration(pieces, pts) < 0.5, side
    hull_pen = max(_penetration([np.asarray(getattr(s, f"finger_{side}").convex_hull.vertices)], pts)
                   for side in ("left", "right"))
    assert hull_pen > 1.5


def test_determinism(cs1, cs1_sim):
    again = simulate_design(cs1)  # warm cache this time
    assert _strip_times(again) == _strip_times(cs1_sim)


# ------------------------------------------------------------------------------ negative controls
@pytest.fixture(scope="module")
def ball_scene(cs1):
    return build_scene(pick_setup(cs1, "ball"))


def test_off_grasp_fails(ball_scene):
    r = run_pick(ball_scene, displacement_mm=(0.0, 10.0))
    assert not r.success
    assert abs(r.grasp_offset_mm[1] - 10.0) < 1.0
    assert r.failure.startswith("gripped off the designed grasp")


def test_tenth_grip_force_fails(cs1):
    s = pick_setup(cs1, "ball")
    weak = dataclasses.replace(s, grip_force_N=s.grip_force_N / 10.0)
    r = run_pick(build_scene(weak))
    assert not r.success
    assert r.slip_mm > 5.0 and r.failure.startswith("slipped")


def test_overweight_part_slips(cs1):
    s = pick_setup(cs1, "ball")
    heavy = dataclasses.replace(s, part_mass_kg=1.0)
    r = run_pick(build_scene(heavy))
    assert not r.success
    shake_factor = 1.0 + float(np.max(PickProtocol().shake_peak_accel_g))
    assert r.holding_force_N < heavy.part_mass_kg * G * shake_factor


# ------------------------------------------------------------------------------ gafd validate
@pytest.fixture(scope="module")
def cs1_folder(tmp_path_factory):
    from gafd.cli import main

    out = tmp_path_factory.mktemp("designs") / "cs1"
    assert main(["design", "case_study_1", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.mark.slow
def test_validate_folder_writes_sim_blocks(cs1_folder, tmp_path, monkeypatch, capsys):
    from gafd import validate as validate_mod
    from gafd.cli import main

    folder = tmp_path / "cs1"
    shutil.copytree(cs1_folder, folder)
    before = json.loads((folder / "report.json").read_text())
    replaced = []
    real_replace = os.replace

    def spy(src, dst):
        replaced.append((str(src), str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(validate_mod.os, "replace", spy)
    res = validate_mod.validate_folder(folder, robustness_trials=2, render=True)
    assert set(res) == {"ball", "rack_gear"}
    after = json.loads((folder / "report.json").read_text())
    assert [d for d in replaced if d[1] == str(folder / "report.json")]
    assert set(after) == set(before)  # every other key kept
    for p_before, p_after in zip(before["parts"], after["parts"]):
        assert {k: v for k, v in p_after.items() if k != "sim"} == p_before
        sim = p_after["sim"]
        assert sim["success"] is True, (p_after["name"], sim["failure"])
        assert sim["robustness"]["trials"] == 2
        for key in ("slip_mm", "rotation_deg", "holding_force_N", "approach_contact"):
            assert key in sim
        pngs = sorted(f.name for f in (folder / f"sim_{p_after['name']}").glob("*.png"))
        assert pngs == ["after_shake.png", "approach.png", "closed.png", "lifted.png"]
        assert all(not os.path.isabs(f) for f in sim["render"]["files"])
    assert not list(folder.glob("*.tmp"))
    # the CLI prints one line per part
    assert main(["validate", str(folder), "--robustness", "1", "--no-render"]) == 0
    out = capsys.readouterr().out
    assert "ball" in out and "rack_gear" in out and "success True" in out


def test_validate_needs_source(cs1_folder, tmp_path):
    from gafd.validate import validate_folder

    folder = tmp_path / "nosrc"
    shutil.copytree(cs1_folder, folder)
    rep = json.loads((folder / "report.json").read_text())
    for p in rep["parts"]:
        p.pop("source", None)
    (folder / "report.json").write_text(json.dumps(rep))
    with pytest.raises(GafdError, match="source"):
        validate_folder(folder, robustness_trials=0, render=False)


def test_validate_detects_a_wrong_source(cs1_folder, tmp_path):
    from gafd.validate import validate_folder

    folder = tmp_path / "wrongsrc"
    shutil.copytree(cs1_folder, folder)
    rep = json.loads((folder / "report.json").read_text())
    rep["parts"][0]["source"]["shape"]["params"]["diameter"] = 30.0
    (folder / "report.json").write_text(json.dumps(rep))
    with pytest.raises(GafdError, match="does not match"):
        validate_folder(folder, robustness_trials=0, render=False)


def _set(path: str, value):
    """A report mutator: set (or, with value _DEL, delete) the key at a dotted path, ints index lists."""
    def mutate(rep):
        rep = json.loads(json.dumps(rep))
        *head, last = [int(k) if k.isdigit() else k for k in path.split(".")]
        obj = rep
        for k in head:
            obj = obj[k]
        if value is _DEL:
            del obj[last]
        else:
            obj[last] = value
        return json.dumps(rep)
    return mutate


_DEL = object()

#: damaged report.json (text, or a mutator of the good report) -> words the one-line error must hold
BROKEN_REPORTS = {
    "missing": (None, "report.json not found"),
    "empty": (lambda rep: "", "is empty"),
    "blank": (lambda rep: "  \n", "is empty"),
    "not_json": (lambda rep: '{"parts": [', "not valid JSON"),
    "not_text": (lambda rep: b"\xff\xfe\x00\x81".decode("latin-1"), "not"),
    "a_list": (lambda rep: "[1, 2]", "JSON object"),
    "a_number": (lambda rep: "3", "JSON object"),
    "parts_missing": (_set("parts", _DEL), "'parts' is missing"),
    "parts_not_list": (_set("parts", "ball"), "'parts' must be a list"),
    "part_not_object": (_set("parts.0", 7), "'parts[0]' must be a JSON object"),
    "part_name_missing": (_set("parts.0.name", _DEL), "'parts[0].name' is missing"),
    "part_name_number": (_set("parts.0.name", 5), "'parts[0].name' must be a non-empty string"),
    "grasp_not_object": (_set("parts.0.grasp", [1, 2]), "grasp' must be a JSON object"),
    "center_missing": (_set("parts.0.grasp.center", _DEL), "grasp.center' is missing"),
    "axis_text": (_set("parts.0.grasp.axis", "x"), "grasp.axis' must be a list of 3 numbers"),
    "axis_short": (_set("parts.0.grasp.axis", [1, 0]), "grasp.axis' must be a list of 3 numbers"),
    "contacts_bad": (_set("parts.0.grasp.contacts", [[1, 2]]), "grasp.contacts' must be a list of [x, y, z] points"),
    "contact_no_right": (_set("parts.0.contact.right", _DEL), "contact.right' is missing"),
    "advance_text": (_set("parts.0.contact.left.advance_mm", "0.0"), "advance_mm' must be a number or null"),
    "advance_null": (_set("parts.0.contact.left.advance_mm", None), "does not reach the part"),
    "mass_text": (_set("parts.0.mass_kg", "heavy"), "mass_kg' must be a finite number"),
    "mu_bool": (_set("parts.0.mu", True), "mu' must be a finite number"),
    "source_kind_number": (_set("parts.0.source.shape.kind", 3), "source.shape.kind' must be a non-empty string"),
    "source_params_list": (_set("parts.0.source.shape.params", [40]), "source.shape.params' must be a JSON object"),
    "pose_text": (_set("parts.0.source.pose", "zero"), "source.pose' must be a stable pose index"),
    "pose_negative": (_set("parts.0.source.pose", -1), "source.pose' must be a stable pose index"),
    "material_number": (_set("parts.0.source.material", 1), "source.material' must be a non-empty string"),
    "gripper_number": (_set("gripper", 5), "'gripper' must be a non-empty string"),
    "feasible_text": (_set("feasible", "yes"), "'feasible' must be true or false"),
    "fingers_list": (_set("fingers", []), "'fingers' must be a JSON object"),
    "open_clearance_text": (_set("fingers.left.body_params.open_clearance_mm", "3"), "open_clearance_mm' must be a finite number"),
    "duplicate_names": (lambda rep: json.dumps(rep | {"parts": [rep["parts"][0], rep["parts"][0]]}), "two parts are named"),
}


@pytest.mark.parametrize("case", list(BROKEN_REPORTS))
def test_validate_rejects_a_damaged_report_in_one_line(cs1_folder, tmp_path, capsys, case):
    from gafd.cli import main

    make, words = BROKEN_REPORTS[case]
    folder = tmp_path / "d"
    folder.mkdir()
    for name in ("finger_left.stl", "finger_right.stl"):
        shutil.copy(cs1_folder / name, folder / name)
    good = json.loads((cs1_folder / "report.json").read_text())
    if make is not None:
        (folder / "report.json").write_text(make(good), encoding="latin-1")
    capsys.readouterr()
    assert main(["validate", str(folder), "--robustness", "0", "--no-render"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gafd validate: error: "), err
    assert words in lines[0], lines[0]
    assert "Traceback" not in err
    if make is not None:  # the report was not touched
        assert (folder / "report.json").read_text(encoding="latin-1") == make(good)


def test_validate_rejects_a_damaged_finger_file(cs1_folder, tmp_path, capsys):
    from gafd.cli import main

    folder = tmp_path / "d"
    shutil.copytree(cs1_folder, folder)
    (folder / "finger_right.stl").write_bytes(b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 1 2\n")
    assert main(["validate", str(folder), "--robustness", "0", "--no-render"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "finger_right.stl" in err[0], err


# ------------------------------------------------------------------------------ real parts
REAL = [("rs_lemon.stl", "m"), ("tm_angle_block.stl", "inch"), ("pb_diff_motor_cover.stl", "mm")]


@pytest.mark.slow
@pytest.mark.parametrize("file,units", REAL, ids=[f for f, _ in REAL])
def test_real_part_design_is_picked(workpiece_file, file, units):
    path = workpiece_file(file)
    name = file.split(".")[0]
    d = run_design(DesignConfig(name=name, parts=[PartSpec(name=name, file=str(path), units=units, material="abs")]))
    assert d.feasible, d.reasons
    r = simulate_design(d, robustness_trials=2)[name]
    assert r["success"], (name, r["failure"], r["phases"])
    assert r["holding_force_N"] > d.parts[name].mass_kg * G
