"""Internal grasps (issue #13 item 2): a part held from inside its bore by opening jaws."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from gafd import shapes
from gafd.config import load_gripper, load_materials
from gafd.design_config import PartSpec
from gafd.errors import ConfigError
from gafd.grasp import GraspParams, rank_grasps
from gafd.workpiece import make_part

MATS = load_materials()
YUMI = load_gripper("yumi_smart_gripper")


def _part(kind: str, **params):
    return make_part(shapes.make_shape(kind, **params), name=kind, material="aluminium", materials=MATS)


@pytest.fixture(scope="module")
def ring_rank():
    return rank_grasps(_part("ring"), YUMI, MATS)


def test_ring_wider_than_the_stroke_yields_internal_grasp_sets_only(ring_rank) -> None:
    part = _part("ring")
    assert min(part.mesh.extents[:2]) > YUMI.max_opening_mm  # no external grasp can pass it
    res = ring_rank
    assert res.grasps and all(g.internal for g in res.grasps)
    assert res.n_feasible == 0 < res.n_internal_feasible <= res.n_internal_candidates
    assert "stroke" in res.reasons  # the external sets were refused for the stroke, and said so
    for g in res.grasps:
        assert g.epsilon > 0
        # the part's outward normals at the inner surface face the grasp centre; the jaws' forces
        # on the part (against the normals) point away from it
        to_c = g.center[None, :2] - g.contacts[:, :2]
        assert np.all(np.einsum("ij,ij->i", g.normals[:, :2], to_c) > 0)
        # the left jaw (-1) sits on the -axis side and pushes along -axis: it opens
        left = g.contacts[g.jaw < 0].mean(axis=0)
        right = g.contacts[g.jaw > 0].mean(axis=0)
        assert np.dot(right - left, g.axis) > 0
        # the jaw opening at the grip: the bore width minus the 10 mm fingers, within the stroke
        bore_w = float(np.dot(right - left, g.axis))
        assert g.opening_mm == pytest.approx(bore_w - 2 * 10.0, abs=1e-6)
        assert YUMI.min_opening_mm <= g.opening_mm <= YUMI.max_opening_mm
        assert g.to_dict()["internal"] is True
        assert np.all(np.linalg.norm(g.contacts[:, :2], axis=1) < 20.5)  # on the bore (r = 20), not outside


def test_part_with_both_offers_both_flagged_and_forcing_a_type() -> None:
    part = _part("flanged_bushing")
    res = rank_grasps(part, YUMI, MATS, top=60)
    kinds = {g.internal for g in res.grasps}
    assert kinds == {True, False}
    eps = [g.epsilon for g in res.grasps]
    assert eps == sorted(eps, reverse=True)  # one list, ranked by epsilon
    assert res.n_internal_feasible > 0 and res.n_feasible > 0
    ext = rank_grasps(part, YUMI, MATS, top=60, params=GraspParams(grasp_type="external"))
    inn = rank_grasps(part, YUMI, MATS, top=60, params=GraspParams(grasp_type="internal"))
    assert ext.grasps and not any(g.internal for g in ext.grasps) and ext.n_internal_feasible == 0
    assert inn.grasps and all(g.internal for g in inn.grasps)
    assert inn.n_internal_feasible == res.n_internal_feasible and inn.n_feasible == inn.n_candidates == 0
    assert ext.n_feasible == res.n_feasible and ext.n_candidates == res.n_candidates and ext.n_internal_candidates == 0
    # the external sets of auto are exactly those of external-only (same candidates, same search)
    assert [round(g.epsilon, 12) for g in res.grasps if not g.internal] == [round(g.epsilon, 12) for g in ext.grasps][
        : sum(not g.internal for g in res.grasps)
    ]
    with pytest.raises(ConfigError, match="grasp_type"):
        GraspParams(grasp_type="inside")


def test_forcing_external_on_the_ring_refuses_it_with_the_stroke_reason() -> None:
    res = rank_grasps(_part("ring"), YUMI, MATS, params=GraspParams(grasp_type="external"))
    assert not res.grasps and "wider than the stroke" in res.reasons["stroke"]


def test_bore_narrower_than_the_closed_fingertips_has_no_internal_grasp() -> None:
    res = rank_grasps(_part("ring", bore=22.0), YUMI, MATS)
    assert not res.grasps and res.n_feasible == 0 and res.n_internal_feasible == 0
    assert "closed fingertips do not fit the bore" in res.reasons["internal_bore"]
    assert "2 x (10 mm finger + 2 mm clearance)" in res.reasons["internal_bore"]
    assert "wider than the stroke" in res.reasons["stroke"]
    # thinner fingers fit the same bore
    thin = rank_grasps(_part("ring", bore=22.0), YUMI, MATS, params=GraspParams(internal_finger_mm=7.0))
    assert thin.grasps and all(g.internal for g in thin.grasps)


def test_a_convex_part_has_no_internal_grasp() -> None:
    res = rank_grasps(_part("ball"), YUMI, MATS)
    assert res.grasps and res.n_internal_feasible == 0 and not any(g.internal for g in res.grasps)


def test_part_spec_grasp_type_is_validated() -> None:
    assert PartSpec(name="r", shape={"kind": "ring"}).grasp_type == "auto"
    assert PartSpec(name="r", shape={"kind": "ring"}, grasp_type="internal").grasp_type == "internal"
    with pytest.raises(ValidationError, match="grasp_type"):
        PartSpec(name="r", shape={"kind": "ring"}, grasp_type="inside")


def test_gripper_opening_force_defaults_to_the_closing_force() -> None:
    assert YUMI.opening_force is not None and YUMI.open_force == YUMI.grip_force
    bare = YUMI.model_copy(update={"opening_force": None})
    assert bare.open_force == YUMI.grip_force


def test_cli_rank_shows_the_internal_flag(tmp_path) -> None:
    stl = tmp_path / "ring.stl"
    shapes.make_shape("ring").export(stl)
    out = subprocess.run([sys.executable, "-m", "gafd.cli", "rank", str(stl), "--top", "3", "--json", str(tmp_path / "r.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = [ln for ln in out.stdout.splitlines() if ln.strip().startswith("#")]
    assert len(rows) == 3 and all(" internal " in r for r in rows)
    data = json.loads((tmp_path / "r.json").read_text())
    assert all(g["internal"] for g in data["grasps"]) and data["n_internal_feasible"] > 0
    ext = subprocess.run([sys.executable, "-m", "gafd.cli", "rank", str(stl), "--grasp-type", "external"],
                         capture_output=True, text=True, timeout=120)
    assert ext.returncode == 0 and "wider than the stroke" in ext.stdout


# ----------------------------------------------------------------------------- fingertips, body, clash


RING_CFG = {"name": "ring_internal", "parts": [{"name": "ring", "shape": {"kind": "ring"}, "material": "aluminium"}]}


@pytest.fixture(scope="module")
def ring_design():
    from gafd.design_config import DesignConfig
    from gafd.pipeline import run_design

    return run_design(DesignConfig(**RING_CFG))


def test_internal_fingertip_is_on_the_outer_face_and_fits_the_bore(ring_rank) -> None:
    from gafd.fingertip import build_fingertip, part_in_gripper_frame

    part = _part("ring")
    g = ring_rank.grasps[0]
    mesh_g = part_in_gripper_frame(part.mesh, g)
    for jaw in (-1, 1):
        tip = build_fingertip(part.mesh, g, jaw)
        assert tip.internal
        m = tip.to_mesh()
        assert m.is_volume
        # the left fingertip lies on -x of the centre, its contact face outward (toward -x), and it
        # never reaches the other side of the bore
        x = m.vertices[:, 0]
        assert np.all(jaw * x > 0) and np.all(jaw * x <= tip.u_front + 1e-6)
        # the surface copies the inner surface where the face sees it: the centre node on the wall
        i, k = tip.center_index
        assert tip.part.u_hit[i, k] == pytest.approx(tip.surface[i, k], abs=1e-6)
        assert abs(float(tip.x_of(tip.surface[i, k]))) == pytest.approx(20.0, abs=0.5)  # the bore radius
        assert tip.projected_area_mm2() > 100.0
        # no fingertip material inside the ring wall: ring points are not inside the tip
        inside = m.contains(mesh_g.vertices[np.abs(mesh_g.vertices[:, 2]) < 50])
        assert not inside.any()


def test_ring_design_is_feasible_with_fingers_inside_the_bore(ring_design) -> None:
    d = ring_design
    assert d.feasible, d.reasons
    pd = d.parts["ring"]
    assert pd.grasp.internal and pd.clash.collision_free
    assert d.merged.parts["ring"].epsilon_final > 0
    for jaw, f in d.fingers.items():
        assert f.mesh.is_volume
        assert f.finger_length_mm <= d.prepared.gripper.max_finger_length_mm
        h = f.half_opening_mm["ring"]
        assert 0 <= h <= d.prepared.gripper.max_opening_mm / 2
        # below the ring's top the finger stays inside the bore (radius 20 about the ring's axis)
        ring_g = d.placed("ring")["part"]
        axis_xy = ring_g.bounds.mean(axis=0)[:2]
        v = f.mesh.vertices
        low = v[v[:, 2] < ring_g.bounds[1, 2]]
        assert np.all(np.linalg.norm(low[:, :2] - axis_xy, axis=1) <= 20.0 + 1e-3)
    rep = d.report()
    assert rep["parts"][0]["grasp"]["internal"] is True
    assert rep["fingers"]["left"]["contact_faces"] == ["internal"]


def test_clash_check_with_closing_jaws_refuses_the_internal_fingers(ring_design) -> None:
    from gafd.clash import clash_check
    from gafd.fingertip import table_z

    d = ring_design
    pd = d.parts["ring"]
    pr = d.merged.parts["ring"]
    args = (d.fingers["left"], d.fingers["right"], d.placed("ring")["part"],
            float(pr.after["left"].advance_mm), float(pr.after["right"].advance_mm), table_z(pd.grasp))
    ok = clash_check(*args, open_clearance_mm=3.0, internal=True)
    assert ok.collision_free
    # the same fingers approached open (an external grasp's motion) come down into the ring wall
    bad = clash_check(*args, open_clearance_mm=3.0, internal=False)
    assert not bad.collision_free and bad.descent_collision


def test_internal_body_refuses_a_finger_longer_than_the_gripper_allows(ring_design) -> None:
    from gafd.body import BodyParams
    from gafd.body_internal import build_internal_finger
    from gafd.errors import InfeasibleDesign

    d = ring_design
    short = d.prepared.gripper.model_copy(update={"max_finger_length_mm": 8.0})
    mat = d.prepared.materials.material(d.prepared.config.finger_material)
    tip = d.merged.fingertip("left")
    with pytest.raises(InfeasibleDesign, match="finger length: .* > max_finger_length_mm = 8.0 mm"):
        build_internal_finger([tip], "left", {"ring": d.placed("ring")["part"]}, {"ring": 0.0}, ("ring",), short, mat, BodyParams())


def test_internal_body_failures_blame_their_part_by_name(ring_design) -> None:
    # the jaw opening and the finger length of an internal finger name the part that breaks them,
    # quoted, and carry it in InfeasibleDesign.parts (what gafd.loop blames; before, the jaw opening
    # named it without quotes and the loop blamed the parts together)
    from gafd.body import BodyParams
    from gafd.body_internal import build_internal_finger
    from gafd.errors import InfeasibleDesign

    d = ring_design
    g0, f = d.prepared.gripper, d.fingers["left"]
    mat = d.prepared.materials.material(d.prepared.config.finger_material)
    tip, ring = d.merged.fingertip("left"), {"ring": d.placed("ring")["part"]}
    h = f.half_opening_mm["ring"]
    narrow = g0.model_copy(update={"stroke_mm": 2 * h - 1.0 - g0.min_opening_mm})
    with pytest.raises(InfeasibleDesign, match=r"jaw opening: for part 'ring' the mount face .* at the grip") as e:
        build_internal_finger([tip], "left", ring, {"ring": 0.0}, ("ring",), narrow, mat, BodyParams())
    assert e.value.parts == ("ring",)
    # this finger's plate sits on its fingertip's top, above the ring's top plus the clearance: a
    # limit just under its length is the fingertip's doing, a limit under what the ring's top
    # needs is the ring's
    z0, need_ring = f.params.z_bottom_mm, float(ring["ring"].bounds[1, 2]) + BodyParams().clearance_mm
    assert f.params.z_mount_mm > need_ring and f.finger_length_mm == pytest.approx(f.params.z_mount_mm - z0)
    for limit, text, blamed in ((f.finger_length_mm - 0.5, "the fingertips alone are longer", ()),
                                (need_ring - z0 - 0.5, r"part\(s\) \['ring'\] set the length", ("ring",))):
        short = g0.model_copy(update={"max_finger_length_mm": limit})
        with pytest.raises(InfeasibleDesign, match=f"finger length: .*{text}") as e:
            build_internal_finger([tip], "left", ring, {"ring": 0.0}, ("ring",), short, mat, BodyParams())
        assert e.value.parts == blamed


# ----------------------------------------------------------------------------- MuJoCo


@pytest.mark.slow
def test_ring_designed_and_validated_in_mujoco_with_opening_jaws(tmp_path) -> None:
    """`gafd design` then `gafd validate` of the ring: picked from inside, a holding force > 0."""
    import yaml

    from gafd.cli import main

    cfg = tmp_path / "ring.yaml"
    cfg.write_text(yaml.safe_dump(RING_CFG))
    out = tmp_path / "ring"
    assert main(["design", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert main(["validate", str(out), "--robustness", "0", "--no-render"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["feasible"] is True
    sim = rep["parts"][0]["sim"]
    assert sim["success"] is True, sim["failure"]
    assert sim["holding_force_N"] > 0
    assert sim["approach_contact"] is False


@pytest.mark.slow
def test_negative_control_jaws_closing_drop_the_ring(ring_design) -> None:
    import dataclasses

    from gafd.pipeline import pick_setup
    from gafd.sim import PickProtocol, pick_report

    setup = pick_setup(ring_design, "ring")
    assert setup.internal and setup.grip_force_N == YUMI.open_force.default_N
    flip = {side: dataclasses.replace(getattr(setup, f"collision_{side}"), jaw=-getattr(setup, f"collision_{side}").jaw)
            for side in ("left", "right")}
    closing = dataclasses.replace(setup, internal=False, collision_left=flip["left"], collision_right=flip["right"])
    res = pick_report(closing, PickProtocol())
    assert res["success"] is False and res["holding_force_N"] == 0.0


@pytest.mark.slow
def test_ring_and_a_small_external_part_on_one_finger_pair() -> None:
    from gafd.design_config import DesignConfig
    from gafd.pipeline import run_design, simulate_design

    cfg = DesignConfig(name="ring_and_ball", parts=[
        {"name": "ring", "shape": {"kind": "ring"}, "material": "aluminium"},
        {"name": "ball", "shape": {"kind": "ball", "params": {"diameter": 16}}, "material": "aluminium"},
    ])
    d = run_design(cfg)
    assert d.feasible, d.reasons
    assert d.parts["ring"].grasp.internal and not d.parts["ball"].grasp.internal
    assert set(d.merged.internal_tips) == {"left", "right"}  # two contact faces per finger
    for jaw in ("left", "right"):
        tips = d.fingers[jaw].tips
        assert sorted(t.internal for t in tips) == [False, True]
    sim = simulate_design(d)
    for n in ("ring", "ball"):
        assert sim[n]["success"] is True, (n, sim[n]["failure"])
        assert sim[n]["holding_force_N"] > 0


def test_mixed_merge_keeps_each_group_on_its_own_face() -> None:
    from gafd.fingertip import FingertipParams, build_fingertip
    from gafd.multifunction import MergeParams, merge

    ring, ball = _part("ring"), _part("ball", diameter=16.0)
    g_ring = rank_grasps(ring, YUMI, MATS).grasps[0]
    g_ball = rank_grasps(ball, YUMI, MATS).grasps[0]
    assert g_ring.internal and not g_ball.internal
    # the design config's 22 mm face (a 30 mm face would reach past the 40 mm bore's walls at its edges)
    mp = MergeParams(fingertip=FingertipParams(face_width_mm=22.0, face_height_mm=22.0))
    res = merge({"ring": ring.mesh, "ball": ball.mesh}, {"ring": g_ring, "ball": g_ball}, params=mp)
    assert res.internal_parts == ("ring",)
    for jaw in ("left", "right"):
        ext, inn = res.fingertips(jaw)
        assert not ext.internal and inn.internal
        assert res.fingertip_of("ring", jaw) is inn and res.fingertip_of("ball", jaw) is ext
        # nothing is subtracted between the two faces: the ring (the lower grasp, so its own table
        # clip) keeps its contact whole; the ball's face is its own fingertip on the shared grid
        pr = res.parts["ring"]
        assert pr.after[jaw].ap_mm2 == pytest.approx(pr.ap_before[jaw], rel=1e-9)
        assert pr.after[jaw].advance_mm == pytest.approx(0.0, abs=1e-6)
        own = build_fingertip(ball.mesh, g_ball, jaw, mp.fingertip, grid=(ext.y, ext.z, ext.center_index))
        np.testing.assert_array_equal(own.surface, ext.surface)
        assert res.parts["ball"].after[jaw].ap_mm2 > 0
        # the faces point opposite ways: the external one toward the centre, the internal one out
        sign = -1 if jaw == "left" else 1
        assert float(ext.x_of(ext.u_front) - ext.x_of(ext.u_base)) * sign < 0
        assert float(inn.x_of(inn.u_front) - inn.x_of(inn.u_base)) * sign > 0


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bore=st.sampled_from([14.0, 18.0, 21.0, 28.0, 34.0, 40.0, 46.0]), wall=st.sampled_from([4.0, 8.0]))
def test_internal_sets_exist_exactly_when_the_closed_fingers_fit_the_bore(bore: float, wall: float) -> None:
    res = rank_grasps(_part("ring", outer_diameter=bore + 2 * wall, bore=bore), YUMI, MATS, n_points=200)
    inner = [g for g in res.grasps if g.internal]
    assert bool(inner) == (bore > 2 * (10.0 + 2.0))  # 10 mm fingers, 2 mm clearance, 0 mm closed opening
    for g in inner:
        assert YUMI.min_opening_mm <= g.opening_mm <= YUMI.max_opening_mm
        assert np.all(np.linalg.norm(g.contacts[:, :2] - g.center[:2], axis=1) <= bore / 2 + 1.0)
    if not inner:
        assert "internal_bore" in res.reasons


def test_internal_fingertip_wider_than_the_bore_is_trimmed_to_it(ring_rank) -> None:
    from gafd.fingertip import FingertipParams, build_fingertip

    part = _part("ring")
    g = ring_rank.grasps[0]
    wide = FingertipParams(face_width_mm=36.0, face_height_mm=22.0)  # wider than the 40 mm bore's chord at the base
    tip = build_fingertip(part.mesh, g, -1, wide)
    assert tip.y[-1] - tip.y[0] < 36.0 - 1.0  # trimmed to where the wall stays in front of the floor
    hit = np.isfinite(tip.part.u_hit)
    assert np.all(tip.part.u_hit[hit] >= tip.u_base + wide.min_floor_mm - 1e-9)
    assert tip.n_floor == 0 and tip.to_mesh().is_volume
