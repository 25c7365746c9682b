"""Print checks (gafd.printcheck): wall thickness, overhangs, neck stress, payload; the case studies."""

from __future__ import annotations

import dataclasses
import math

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


def _wedge(angle_deg: float, length: float = 10.0, back: float = 4.0, width: float = 6.0) -> trimesh.Trimesh:
    """A prism whose cross-section is a wedge with apex angle ``angle_deg`` (flanks ``length``
    long) on a rectangular back ``back`` deep: every other edge is 90 deg or wider. Fine faces
    (subdivided) so that some face centroids lie close to the apex edge."""
    from shapely.geometry import Polygon

    h = math.radians(angle_deg) / 2
    cx, cy = length * math.cos(h), length * math.sin(h)
    poly = Polygon([(0.0, 0.0), (cx, -cy), (cx + back, -cy), (cx + back, cy), (cx, cy)])
    m = trimesh.creation.extrude_polygon(poly, width)
    for _ in range(4):
        m = m.subdivide()
    assert m.is_volume
    return m


@settings(max_examples=8, deadline=None)
@given(angle=st.floats(64.0, 120.0))
def test_an_edge_of_sixty_degrees_or_more_is_not_a_thin_wall(angle):
    # the inward rays from faces near the apex edge are short (the direct measurement along the
    # normal), but they cross an edge: the check counts no thin wall and says how much it skipped
    m = _wedge(angle)
    res = wall_thickness(m, 0.8)
    assert res["ok"] is True and res["thin_area_mm2"] == 0.0
    if angle < 72:  # (the finest faces' centroids are close enough to the apex for a short ray)
        assert res["edge_area_mm2"] > 0  # short rays there, counted as an edge
        # without the edge rule the same rays would have failed it (the measurement is right)
        assert wall_thickness(m, 0.8, edge_angle_deg=180.0)["ok"] is False


@settings(max_examples=8, deadline=None)
@given(angle=st.floats(5.0, 50.0))
def test_a_knife_edge_is_a_thin_wall(angle):
    m = _wedge(angle)
    res = wall_thickness(m, 0.8)
    assert res["ok"] is False and res["thin_area_mm2"] > 1.0
    # the apex region thinner than 0.8 mm is 0.8 / (2 tan(a/2)) deep on each flank
    assert res["min_mm"] < 0.8


def _height_tip(surface: np.ndarray, res: float = 0.4):
    from gafd.fingertip import Fingertip

    ny, nz = surface.shape
    y = res * (np.arange(ny) - ny // 2)
    z = res * (np.arange(nz) - nz // 2)
    return Fingertip(jaw=-1, y=y, z=z, surface=surface, u_front=0.0, u_base=-10.0, res_mm=res,
                     center_index=(ny // 2, nz // 2), u_contact=-2.0)


def test_printable_surface_trims_slivers_and_steep_steps_off_the_contacts():
    from gafd.fingertip import printable_surface

    s = np.full((31, 25), -3.0)
    s[:, -2:] = 0.0      # a lip along the top edge, two rows (0.4 mm) tall: a sliver
    s[10, 8] = 0.0       # a one-node spike 3 mm tall
    s[14:24, 12:20] = -1.0  # a block whose sides are 2 mm steps (steep, no contact)
    keep = np.zeros(s.shape, dtype=bool)
    keep[3:8, 3:8] = True
    s[5, 5] = 0.0        # a spike on a contact patch: kept
    tip = _height_tip(s)
    before = tip.to_mesh()
    w0 = wall_thickness(before, 0.8)
    assert w0["ok"] is False
    out, down = printable_surface(s, keep, res_mm=0.4, min_wall_mm=0.8, max_overhang_deg=45.0, floor_u=-9.5)
    assert down in (1, -1)
    assert np.array_equal(out[keep], s[keep])  # the contact patch is exactly as it was
    assert (out <= s).all()                    # only material removed
    assert out[10, 8] == -3.0 and (out[:, -2:] == -3.0).all()  # spike and lip gone
    after = _height_tip(np.where(keep, -3.0, out)).to_mesh()  # without the kept spike
    assert wall_thickness(after, 0.8)["ok"] is True
    # the 2 mm steps of the block now descend at 45 deg toward the side that is down
    steps = out - np.roll(out, -down, axis=0)
    steps = steps[:-1] if down > 0 else steps[1:]
    assert steps[~(keep[:-1] if down > 0 else keep[1:])].max() <= 0.4 + 1e-9
    side = "-y" if down > 0 else "+y"  # lying on the side it was shaped for
    assert overhang(after, 45.0)["by_orientation"][side] <= 1.0
    assert overhang(_height_tip(np.where(keep, -3.0, s)).to_mesh(), 45.0)["by_orientation"][side] > 1.0


@pytest.mark.parametrize("name", ["case_study_1", "case_study_2"])
def test_case_study_fingers_are_shaped_to_print(case_designs, name):
    """The generator leaves no thin wall and no overhang off the contact patches; what fails
    is on the patches the parts need (case study 2: the ball's patch sits on a ridge the rack's
    cavity leaves, 0.3-0.5 mm wide at places; the steep flanks of both imprints)."""
    d = case_designs[name]
    block = check_design(d)
    rules = PrintRules()
    for jaw, c in block["fingers"].items():
        f = d.fingers[jaw]
        assert f.params.print_ready and f.params.build_up in ("-y", "+y")
        w, o = c["wall"], c["overhang"]
        assert w["thin_area_mm2"] - w["kept_mm2"] <= 1e-9  # no thin wall off the contact patches
        assert o["build_up"] in ("-y", "+y")  # on its side: the body's walls are all vertical
        assert o["area_mm2"] - o["kept_mm2"] <= rules.overhang_area_mm2
        if name == "case_study_1":
            assert w["ok"] is True
        else:  # the honest figure: a little over the 1 mm^2 allowance, all of it on the ridge
            assert w["thin_area_mm2"] < 2.0 and w["min_mm"] > 0.2
        assert o["area_mm2"] < 25.0  # 80-123 mm^2 before the shaping (plate step, holes, slivers)


@pytest.mark.parametrize("name", ["case_study_1", "case_study_2"])
def test_print_shaping_keeps_every_contact(case_designs, name):
    from gafd.fingertip import cast_part, part_in_gripper_frame
    from gafd.multifunction import touch_mask

    d = case_designs[name]
    shaped = []
    for jaw, f in d.fingers.items():
        merged = d.merged.fingertip(jaw)
        shaped.append(not np.array_equal(f.fingertip.surface, merged.surface))
        assert (f.fingertip.surface <= merged.surface + 1e-12).all()  # only material removed
        for n, pd in d.parts.items():
            mesh_g = part_in_gripper_frame(d.prepared.parts[n].part.mesh, pd.grasp)
            ps = cast_part(mesh_g, f.jaw, f.fingertip.y, f.fingertip.z)
            a = touch_mask(merged.surface, ps.u_hit, merged.contact_tol_mm)
            b = touch_mask(f.fingertip.surface, ps.u_hit, merged.contact_tol_mm)
            assert np.array_equal(a[0], b[0]) and a[2] == pytest.approx(b[2], abs=1e-12)  # same patch, same advance
            assert a[2] == pytest.approx(d.merged.parts[n].after[jaw].advance_mm, abs=1e-9)
            assert pd.clash.collision_free
    assert any(shaped)  # (case study 1's right fingertip needed nothing)
