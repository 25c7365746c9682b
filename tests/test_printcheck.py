"""Print checks (gafd.printcheck): wall thickness, overhangs, neck stress, payload; the case studies."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.config import load_materials
from gafd.errors import ConfigError
from gafd.printcheck import PrintRules, check_design, overhang, print_check_markdown, section_stress, wall_thickness


def _box(extents, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


@settings(max_examples=15, deadline=None)
@given(t=st.floats(0.2, 0.7))
def test_thin_slab_is_flagged_with_its_thickness(t):
    res = wall_thickness(_box((20.0, 20.0, t)), 0.8)
    assert res["ok"] is False
    assert res["min_mm"] == pytest.approx(t, abs=2e-3)
    assert res["short_by_mm"] == pytest.approx(0.8 - t, abs=2e-3)
    assert res["thin_area_mm2"] >= 2 * 20.0 * 20.0 * 0.99  # both big faces are thin


def test_thick_slab_passes_and_a_bad_rule_is_refused():
    res = wall_thickness(_box((20.0, 20.0, 2.0)), 0.8)
    assert res["ok"] is True and res["min_mm"] == pytest.approx(2.0, abs=2e-3)
    assert "short_by_mm" not in res
    with pytest.raises(ConfigError, match="min_wall_mm"):
        wall_thickness(_box((1.0, 1.0, 1.0)), 0.0)


def _cross(arm: float = 10.0, w: float = 2.0) -> trimesh.Trimesh:
    bars = [_box(e) for e in ((arm, w, w), (w, arm, w), (w, w, arm))]
    return trimesh.boolean.union(bars, engine="manifold")


def test_overhang_of_a_cross_is_the_underside_of_its_arms():
    # in every axis orientation two arms stick out horizontally: their undersides (two 10 x 2 mm
    # strips less the 2 x 2 mm where the vertical arm passes) need support; the vertical arm's end
    # lies on the plate
    res = overhang(_cross(), 45.0)
    assert res["ok"] is False
    assert res["area_mm2"] == pytest.approx(2 * (10 * 2 - 2 * 2), rel=1e-6)
    assert list(res["by_orientation"].values()) == [pytest.approx(32.0, rel=1e-6)] * 6
    assert res["excess_mm2"] == pytest.approx(31.0, rel=1e-6)


def test_overhang_picks_the_orientation_without_overhangs():
    # an L bracket: standing on its long foot it has a 90-deg ceiling under the upper arm's
    # overhang only in some orientations; the best one has none
    ell = trimesh.boolean.union([_box((20.0, 4.0, 4.0), (10.0, 0.0, 2.0)), _box((4.0, 4.0, 20.0), (2.0, 0.0, 10.0))],
                                engine="manifold")
    res = overhang(ell, 45.0)
    assert res["ok"] is True and res["area_mm2"] == pytest.approx(0.0, abs=1e-9)
    assert max(res["by_orientation"].values()) > 10.0  # upside down it would need support
    # a 45 deg chamfer passes at 45 deg and fails at 30 deg
    wedge = trimesh.Trimesh(vertices=[[0, 0, 0], [10, 0, 0], [0, 0, 10], [0, 5, 0], [10, 5, 0], [0, 5, 10]],
                            faces=[[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [0, 3, 5], [0, 5, 2], [1, 2, 5], [1, 5, 4]])
    wedge.fix_normals()
    assert wedge.is_volume
    assert overhang(wedge, 45.0)["ok"] is True


def test_neck_stress_of_a_straight_beam_matches_the_formula():
    b, t, top, zc, F = 20.0, 8.0, 40.0, 0.0, 20.0
    beam = _box((t, b, 50.0), (0.0, 0.0, 15.0))  # z from -10 to 40
    rules = PrintRules()
    res = section_stress(beam, z_load_mm=zc, x_load_mm=t / 2, z_top_mm=top, grip_force_N=F, weight_N=0.0,
                         strength_MPa=35.0, rules=rules)
    z = top - 0.05  # the highest section: the largest moment
    expected = rules.stress_concentration * F * (z - zc) * (t / 2) / (b * t**3 / 12.0)
    assert res["at_z_mm"] == pytest.approx(z, abs=1e-6)
    assert res["max_MPa"] == pytest.approx(expected, rel=1e-4)
    assert res["section"]["area_mm2"] == pytest.approx(b * t, rel=1e-6)
    assert res["ok"] is True and res["allowed_MPa"] == pytest.approx(17.5)
    weak = section_stress(beam, z_load_mm=zc, x_load_mm=t / 2, z_top_mm=top, grip_force_N=10 * F, weight_N=0.0,
                          strength_MPa=35.0, rules=rules)
    assert weak["ok"] is False and weak["over_by_MPa"] == pytest.approx(10 * expected - 17.5, rel=1e-4)


def test_a_hollow_section_is_weaker():
    solid = _box((8.0, 20.0, 50.0), (0.0, 0.0, 15.0))
    hollow = trimesh.boolean.difference([solid, _box((4.0, 16.0, 60.0), (0.0, 0.0, 15.0))], engine="manifold")
    kw = dict(z_load_mm=0.0, x_load_mm=4.0, z_top_mm=40.0, grip_force_N=20.0, weight_N=0.0, strength_MPa=35.0)
    a, h = section_stress(solid, **kw), section_stress(hollow, **kw)
    i_hollow = (20.0 * 8.0**3 - 16.0 * 4.0**3) / 12.0
    assert h["section"]["I_mm4"] == pytest.approx(i_hollow, rel=1e-6)
    assert h["max_MPa"] > a["max_MPa"]


def test_materials_carry_print_rules():
    table = load_materials()
    for name, m in table.materials.items():
        if m.printable and m.kind in ("finger", "both"):
            assert m.min_wall_mm is not None and m.min_wall_mm >= 2 * m.nozzle_mm - 1e-9, name
            assert m.tensile_strength_MPa is not None and m.max_overhang_deg is not None, name


@pytest.fixture(scope="module")
def case_designs():
    from gafd.design_config import load_design_config
    from gafd.pipeline import run_design

    return {n: run_design(load_design_config(n)) for n in ("case_study_1", "case_study_2")}


@pytest.mark.parametrize("name", ["case_study_1", "case_study_2"])
def test_case_study_print_checks(case_designs, name):
    d = case_designs[name]
    block = check_design(d)
    assert set(block["fingers"]) == {"left", "right"}
    p = block["payload"]
    fingers_kg = sum(f.mass_g for f in d.fingers.values()) * 1e-3
    assert p["fingers_kg"] == pytest.approx(fingers_kg, abs=1e-4)
    assert p["total_kg"] == pytest.approx(fingers_kg + max(x.mass_kg for x in d.parts.values()), abs=1e-4)
    assert p["ok"] is (p["total_kg"] <= p["payload_kg"])
    for jaw, c in block["fingers"].items():
        f = d.fingers[jaw]
        assert c["neck"]["at_z_mm"] < f.params.z_mount_mm
        assert c["neck"]["max_MPa"] > 0 and c["wall"]["min_mm"] > 0
        assert c["failed"] == [k for k in ("wall", "overhang", "neck") if c[k]["ok"] is False]
    # every failed check has a flag saying where and by how much
    n_failed = sum(len(c["failed"]) for c in block["fingers"].values()) + (not p["ok"])
    assert len(block["flags"]) == n_failed and block["ok"] is (n_failed == 0)
    md = print_check_markdown(block)
    assert "## Print checks" in md and md.count("\n| left |") == 1
    for flag in block["flags"]:
        assert flag in md


def test_payload_over_the_budget_is_flagged(case_designs):
    d = case_designs["case_study_1"]
    small = d.prepared.gripper.model_copy(update={"payload_kg": 0.05})
    block = check_design(dataclasses.replace(d, prepared=dataclasses.replace(d.prepared, gripper=small)))
    p = block["payload"]
    assert p["ok"] is False and p["margin_kg"] == pytest.approx(0.05 - p["total_kg"], abs=1e-4)
    assert any(f.startswith("payload:") and f"over by {p['total_kg'] - 0.05:.3f} kg" in f for f in block["flags"])
    assert np.isfinite(p["total_kg"])
