"""Tests of gafd.body: guideline choice, closed solid, clearance, limits, deflection, bolt holes."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import trimesh

from gafd.body import BodyParams, body_solid, build_finger, jaw_opening_mm, trimesh_to_manifold
from gafd.clash import clash_check
from gafd.config import load_gripper, load_materials
from gafd.errors import ConfigError, InfeasibleDesign
from gafd.fingertip import build_fingertip, part_in_gripper_frame, table_z
from gafd.grasp_set import GraspSet
from gafd.multifunction import merge

R = 20.0


def antipodal_grasp(center, half_width: float, axis=(1.0, 0.0, 0.0)) -> GraspSet:
    return GraspSet.antipodal(center, half_width, axis, epsilon=0.1)




@pytest.fixture(scope="module")
def pla():
    return load_materials().material("pla")


@pytest.fixture(scope="module")
def yumi():
    return load_gripper("yumi_smart_gripper")


@pytest.fixture(scope="module")
def yumi_fingers(ball, ball_grasp, ball_g, yumi, pla):
    out = {}
    for jaw in (-1, 1):
        tip = build_fingertip(ball, ball_grasp, jaw)
        out[jaw] = build_finger(tip, jaw, {"ball": ball_g}, {"ball": 0.0}, yumi, pla)
    return out


def test_finger_is_one_closed_volume(yumi_fingers):
    for f in yumi_fingers.values():
        assert f.mesh.is_watertight and f.mesh.is_volume
        assert len(f.mesh.split(only_watertight=False)) == 1
        assert f.volume_mm3 == pytest.approx(f.mesh.volume)
        assert f.body_mesh.is_volume
        assert_tip_mask_is_the_contact_surface(f)
        json.dumps(f.to_dict())


def assert_tip_mask_is_the_contact_surface(f):
    """The labelled faces are exactly the faces of the fingertip's front (height-field) surface."""
    tip = f.fingertip
    m = f.tip_face_mask
    assert m.shape == (len(f.mesh.faces),)
    c = f.mesh.triangles_center
    u = -f.jaw * c[:, 0]
    inside = (c[:, 1] > tip.y[0] + 1e-6) & (c[:, 1] < tip.y[-1] - 1e-6) & (c[:, 2] > tip.z[0] + 1e-6) & (c[:, 2] < tip.z[-1] - 1e-6)
    front = inside & (u > tip.u_base + 1e-6)  # nothing but the fingertip's top reaches beyond its base
    assert np.array_equal(m, front)
    assert np.all(-f.jaw * f.mesh.face_normals[m, 0] > 0)  # facing the part


@pytest.mark.parametrize("res", [0.3, 0.6])
def test_tip_mask_at_other_resolutions(ball, ball_grasp, ball_g, yumi, pla, res):
    from gafd.fingertip import FingertipParams

    for jaw in (-1, 1):
        tip = build_fingertip(ball, ball_grasp, jaw, FingertipParams(res_mm=res))
        f = build_finger(tip, jaw, {"ball": ball_g}, {"ball": 0.0}, yumi, pla)
        assert f.mesh.is_volume
        assert_tip_mask_is_the_contact_surface(f)


def test_yumi_needs_an_inward_step(yumi_fingers, yumi):
    """A 40 mm ball in a 50 mm gripper: the mount faces must sit within 22 mm of the TCP."""
    left, right = yumi_fingers[-1], yumi_fingers[1]
    g = left.params
    assert g.step_mm < 0 and not g.straight
    # the bar runs inward above the fingertip, over the ball's shoulder (exact gap: see below)
    assert g.z_step_mm > g.z_tip_top_mm and g.u_mount_mm > g.u_back_mm - g.thickness_mm
    opening = jaw_opening_mm(left, right, 0.0, 0.0)
    assert yumi.min_opening_mm <= opening
    assert opening + 2 * BodyParams().open_clearance_mm <= yumi.max_opening_mm + 1e-9
    assert left.finger_length_mm <= yumi.max_finger_length_mm
    assert left.mount_x_mm == pytest.approx(-right.mount_x_mm)
    assert left.volume_mm3 == pytest.approx(right.volume_mm3, rel=1e-6)


def test_wide_gripper_gets_a_straight_finger(ball, ball_grasp, ball_g, pla):
    grip = load_gripper("robotiq_2f_85")
    tip = build_fingertip(ball, ball_grasp, -1)
    f = build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, grip, pla)
    g = f.params
    assert g.straight and g.step_mm == 0.0
    assert g.u_back_mm == pytest.approx(tip.u_base)
    assert g.z_mount_mm == pytest.approx(tip.z[-1])  # the shortest: the plate right above the tip
    assert f.mount_x_mm == pytest.approx(tip.u_base - g.thickness_mm)
    assert f.mesh.is_volume


@pytest.mark.parametrize("state", ["closed", "open"])
def test_body_clears_the_part(yumi_fingers, ball_g, state):
    """Exact gap between the body (no fingertip) and the ball >= the clearance, open and closed."""
    p = BodyParams()
    part = trimesh_to_manifold(ball_g)
    for f in yumi_fingers.values():
        body = trimesh_to_manifold(f.body_mesh)
        if state == "open":
            body = body.translate((f.jaw * p.open_clearance_mm, 0.0, 0.0))  # backed off along -u
        assert body.min_gap(part, 10.0) >= p.clearance_mm - 1e-6


def test_designed_fingers_pass_the_clash_check(yumi_fingers, ball_g, ball_grasp):
    res = clash_check(yumi_fingers[-1], yumi_fingers[1], ball_g, 0.0, 0.0, table_z(ball_grasp),
                      open_clearance_mm=BodyParams().open_clearance_mm)
    assert res.collision_free, res.details


def test_multi_part_fingers_clear_every_part(ball, pla):
    box = trimesh.creation.box(extents=[30.0, 20.1, 20.1])
    box.apply_translation([0.0, 0.0, 10.05])
    parts = {"ball": ball, "box": box}
    grasps = {"ball": antipodal_grasp([0.0, 0.0, R], R), "box": antipodal_grasp([0.0, 0.0, 10.05], 15.0)}
    r = merge(parts, grasps, ["box", "ball"], ["box", "ball"])
    pg = {n: part_in_gripper_frame(parts[n], grasps[n]) for n in parts}
    grip = load_gripper("yumi_smart_gripper")
    fingers = {}
    for jn, j in (("left", -1), ("right", 1)):
        adv = {n: r.parts[n].after[jn].advance_mm for n in parts}
        fingers[jn] = build_finger(r.fingertip(jn), j, pg, adv, grip, pla)
        for n in parts:  # the opening holds for every part
            h = fingers[jn].half_opening_mm[n]
            assert h >= grip.min_opening_mm / 2 - 1e-9
            assert h + BodyParams().open_clearance_mm <= grip.max_opening_mm / 2 + 1e-9
    for n in parts:
        res = clash_check(fingers["left"], fingers["right"], pg[n], r.parts[n].after["left"].advance_mm,
                          r.parts[n].after["right"].advance_mm, table_z(grasps[n]), open_clearance_mm=3.0)
        assert res.collision_free, (n, res.details)


def test_finger_length_limit_is_infeasible(ball, ball_grasp, ball_g, pla, yumi):
    short = yumi.model_copy(update={"max_finger_length_mm": 35.0})
    tip = build_fingertip(ball, ball_grasp, -1)
    with pytest.raises(InfeasibleDesign, match=r"finger length.*> max_finger_length_mm = 35.0 mm \(by \d+\.\d+ mm\)"):
        build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, short, pla)
    tiny = yumi.model_copy(update={"max_finger_length_mm": 20.0})
    with pytest.raises(InfeasibleDesign, match=r"the fingertip alone is 30.40 mm tall.*by 10.40 mm"):
        build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, tiny, pla)


def test_stroke_limit_is_infeasible(ball, ball_grasp, ball_g, pla, yumi):
    tip = build_fingertip(ball, ball_grasp, -1)
    other = ball_g.copy()
    # two parts whose advances differ by 30 mm: one jaw travels at most 25 - 3 = 22 mm
    with pytest.raises(InfeasibleDesign, match=r"jaw opening.*spread over 30.00 mm.*22.00 mm.*short by 8.00 mm"):
        build_finger(tip, -1, {"a": ball_g, "b": other}, {"a": 0.0, "b": 30.0}, yumi, pla)


def test_blocked_body_names_the_part(ball, ball_grasp, ball_g, pla):
    tip = build_fingertip(ball, ball_grasp, -1)
    wall = trimesh.creation.box(bounds=[[-80.0, -40.0, -30.0], [tip.u_base - 1.0, 40.0, 80.0]])
    grip = load_gripper("robotiq_2f_85")
    with pytest.raises(InfeasibleDesign, match=r"body clearance.*\['wall'\]"):
        build_finger(tip, -1, {"ball": ball_g, "wall": wall}, {"ball": 0.0, "wall": 0.0}, grip, pla)


def test_untouched_part_and_bad_inputs(ball, ball_grasp, ball_g, pla, yumi):
    tip = build_fingertip(ball, ball_grasp, -1)
    with pytest.raises(InfeasibleDesign, match="never touches"):
        build_finger(tip, -1, {"ball": ball_g}, {"ball": float("nan")}, yumi, pla)
    with pytest.raises(ConfigError):
        build_finger(tip, 1, {"ball": ball_g}, {"ball": 0.0}, yumi, pla)
    with pytest.raises(ConfigError):
        build_finger(tip, -1, {"ball": ball_g}, {"other": 0.0}, yumi, pla)
    with pytest.raises(ConfigError):
        BodyParams(thickness_mm=0.0)
    with pytest.raises(ConfigError):
        BodyParams(clearance_mm=float("nan"))


def test_deflection_matches_cantilever_formula(yumi_fingers, yumi, pla):
    f = yumi_fingers[-1]
    g = f.params
    b = g.y_max_mm - g.y_min_mm
    h = g.thickness_mm
    L = g.z_mount_mm - f.fingertip.center_yz[1]
    E = pla.youngs_modulus_GPa * 1e3
    expected = yumi.grip_force.default_N * L**3 / (3 * E * b * h**3 / 12)
    assert f.tip_deflection_mm == pytest.approx(expected, rel=1e-12)
    assert f.mass_g == pytest.approx(f.volume_mm3 * pla.density_kg_m3 * 1e-9 * 1e3)
    assert f.finger_length_mm == pytest.approx(g.z_mount_mm - f.fingertip.z[0])
    # a softer material bends more, in proportion to 1/E
    tpu = load_materials().material("tpu_95a")
    assert expected * pla.youngs_modulus_GPa / tpu.youngs_modulus_GPa > 10 * expected


def test_bolt_holes_go_through_the_plate(yumi_fingers, yumi):
    for f in yumi_fingers.values():
        g = f.params
        zc = g.z_mount_mm + 0.5 * g.plate_height_mm
        holes = np.array([[h.y_mm, zc + h.z_mm] for h in yumi.jaw.holes])
        n = len(holes)
        x0 = f.mesh.bounds[0, 0] - 5.0
        origins = np.column_stack([np.full(n, x0), holes])
        d = np.tile([1.0, 0.0, 0.0], (n, 1))
        assert not f.mesh.ray.intersects_any(origins, d).any()  # through each hole: nothing
        beside = origins + [0.0, 0.0, yumi.jaw.holes[0].diameter_mm]  # one diameter above: the plate
        assert f.mesh.ray.intersects_any(beside, d).all()
        # the holes remove about their own volume: plate thickness x polygon area
        body, hole = body_solid(g, f.fingertip, yumi, f.body_params)
        solid = trimesh_to_manifold(f.fingertip.to_mesh()) + body
        seg = f.body_params.hole_segments
        if g.print_ready:  # a printable material: diamond holes, the diameter across the flats
            removed = sum(h.diameter_mm**2 * g.plate_thickness_mm for h in yumi.jaw.holes)
        else:
            removed = sum(
                0.5 * seg * (h.diameter_mm / 2) ** 2 * math.sin(2 * math.pi / seg) * g.plate_thickness_mm for h in yumi.jaw.holes
            )
        assert solid.volume() - f.volume_mm3 == pytest.approx(removed, rel=1e-6)


def test_large_min_opening_gets_an_outward_step(pla):
    """A 20 mm ball in a gripper that opens no less than 70 mm: the mount faces step outward."""
    small = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    small.apply_translation([0.0, 0.0, 10.0])
    g = antipodal_grasp([0.0, 0.0, 10.0], 10.0)
    sg = part_in_gripper_frame(small, g)
    grip = load_gripper("robotiq_2f_85").model_copy(update={"min_opening_mm": 70.0})
    from gafd.fingertip import FingertipParams

    params = BodyParams(max_back_offset_mm=0.0)  # no bridge: the step must do it
    f = {j: build_finger(build_fingertip(small, g, j, FingertipParams(face_height_mm=16.0)), j, {"s": sg}, {"s": 0.0},
                         grip, pla, params) for j in (-1, 1)}
    gl = f[-1].params
    assert gl.step_mm > 0 and not gl.straight
    assert jaw_opening_mm(f[-1], f[1], 0.0, 0.0) >= 70.0 - 1e-9
    assert f[-1].mesh.is_volume and f[1].mesh.is_volume
    res = clash_check(f[-1], f[1], sg, 0.0, 0.0, table_z(g), open_clearance_mm=params.open_clearance_mm)
    assert res.collision_free, res.details
    # with the bridge allowed, a straight run standing back from the tip is preferred (|step| = 0)
    f2 = build_finger(build_fingertip(small, g, -1, FingertipParams(face_height_mm=16.0)), -1, {"s": sg}, {"s": 0.0},
                      grip, pla)
    assert f2.params.straight and f2.params.u_back_mm < f2.params.u_base_mm
    assert f2.mesh.is_volume


def test_raster_is_conservative():
    """Every point of a triangle lies in a marked cell; cells far from all triangles are empty."""
    from gafd.body import _raster

    rng = np.random.default_rng(3)
    tris = rng.uniform(0.0, 10.0, size=(40, 3, 2))
    tris[:, :, :] = tris[:, :1, :] + 0.3 * (tris - tris[:, :1, :])  # small triangles, up to 3 mm
    r, ug0, zg0, n = 0.5, -1.0, -1.0, 26
    B = _raster(tris, ug0, zg0, r, n, n)
    w = rng.dirichlet([1, 1, 1], size=(40, 200))
    pts = np.einsum("tkj,tpk->tpj", tris, w).reshape(-1, 2)
    i = np.floor((pts[:, 0] - ug0) / r).astype(int)
    j = np.floor((pts[:, 1] - zg0) / r).astype(int)
    assert B[i, j].all()
    # a marked cell is within one cell of some triangle's points (no spurious marks)
    dense = np.einsum("tkj,tpk->tpj", tris, rng.dirichlet([1, 1, 1], size=(40, 4000))).reshape(-1, 2)
    hit = np.zeros_like(B)
    hi = np.clip(np.floor((dense - [ug0, zg0]) / r).astype(int), 0, n - 1)
    hit[hi[:, 0], hi[:, 1]] = True
    from scipy.ndimage import binary_dilation

    assert not (B & ~binary_dilation(hit, iterations=1)).any()


# ------------------------------------------------------------------------------ bodies for tall and wide parts
def _tall_cylinder(diameter: float, height: float):
    """A vertical cylinder on the table gripped across its middle along x (world mesh, grasp, gripper-frame mesh)."""
    from gafd import shapes

    m = shapes.cylinder(diameter=diameter, height=height)
    m.apply_translation([0.0, 0.0, -m.bounds[0][2]])
    g = antipodal_grasp([0.0, 0.0, 0.5 * height], 0.5 * diameter)
    return m, g, part_in_gripper_frame(m, g)


def test_tall_wide_part_gets_a_slim_neck_body_that_clears_it(pla, yumi):
    # 24 mm across, 300 mm tall, gripped at 150 mm: with the 8 mm section the mount face lies beyond the
    # YuMi's opening beside the part and no finger reaches over its top (main: "no guideline keeps
    # clearance_mm = 2.0 mm from part(s) ['tall']"); a 6 mm neck beside it fits the opening
    m, g, pg = _tall_cylinder(24.0, 300.0)
    fingers = {}
    for jaw in (-1, 1):
        f = build_finger(build_fingertip(m, g, jaw), jaw, {"tall": pg}, {"tall": 0.0}, yumi, pla)
        t = f.params.thickness_mm
        assert t < BodyParams().thickness_mm  # only the widened search found it
        assert t >= BodyParams().thickness_mm * f.finger_length_mm / yumi.max_finger_length_mm - 1e-9
        assert f.body_params.thickness_mm == t
        assert f.finger_length_mm <= yumi.max_finger_length_mm and f.mesh.is_volume
        h = f.half_opening_mm["tall"]
        assert 0.0 <= h and h + BodyParams().open_clearance_mm <= yumi.max_opening_mm / 2 + 1e-9
        fingers[jaw] = f
    res = clash_check(fingers[-1], fingers[1], pg, 0.0, 0.0, table_z(g), open_clearance_mm=BodyParams().open_clearance_mm)
    assert res.collision_free, res.details


def test_unservable_part_names_the_limit_and_the_stroke_it_needs(pla, yumi):
    # 30 mm across (the YuMi opens 50 mm), 300 mm tall, gripped at 150 mm: no body beside it fits the
    # opening, even with a slim neck, and none reaches over its top: only more stroke helps
    m, g, pg = _tall_cylinder(30.0, 300.0)
    tip = build_fingertip(m, g, -1)
    with pytest.raises(InfeasibleDesign) as ei:
        build_finger(tip, -1, {"wide": pg}, {"wide": 0.0}, yumi, pla)
    msg = str(ei.value)
    assert msg.startswith("left finger: body clearance: no guideline keeps clearance_mm = 2.0 mm from part(s) ['wide']")
    mt = re.search(r"nearest feasible change: needs (\d+\.\d) mm more stroke than the yumi_smart_gripper's 50 mm$", msg)
    assert mt, msg
    need = float(mt.group(1))
    # the figure is a change that works, and clearly less does not
    wider = yumi.model_copy(update={"stroke_mm": 50.0 + need})
    assert build_finger(tip, -1, {"wide": pg}, {"wide": 0.0}, wider, pla).half_opening_mm["wide"] <= wider.max_opening_mm / 2
    with pytest.raises(InfeasibleDesign):
        build_finger(tip, -1, {"wide": pg}, {"wide": 0.0}, yumi.model_copy(update={"stroke_mm": 50.0 + 0.8 * need}), pla)


def test_finger_length_reason_says_how_much_longer(ball, ball_grasp, ball_g, pla, yumi):
    short = yumi.model_copy(update={"max_finger_length_mm": 35.0})
    tip = build_fingertip(ball, ball_grasp, -1)
    with pytest.raises(InfeasibleDesign) as ei:
        build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, short, pla)
    mt = re.search(r"\['ball'\] set the length; nearest feasible change: a finger (\d+\.\d) mm longer than the "
                   r"yumi_smart_gripper allows \(max_finger_length_mm = 35\)", str(ei.value))
    assert mt, str(ei.value)
    longer = short.model_copy(update={"max_finger_length_mm": 35.0 + float(mt.group(1)) + 0.05})
    assert build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, longer, pla).finger_length_mm <= longer.max_finger_length_mm


def test_stroke_spread_reason_says_how_much_more_stroke(ball_g, ball, ball_grasp, pla, yumi):
    tip = build_fingertip(ball, ball_grasp, -1)
    with pytest.raises(InfeasibleDesign, match=r"short by 8.00 mm; nearest feasible change: needs 16.0 mm more stroke "
                                               r"than the yumi_smart_gripper's 50 mm"):
        build_finger(tip, -1, {"a": ball_g, "b": ball_g.copy()}, {"a": 0.0, "b": 30.0}, yumi, pla)


def test_slim_neck_finger_collision_pieces_are_its_construction(pla, yumi):
    """The widened search's bodies (slim necks) stay the union of gafd.body.body_boxes: the pick's
    construction pieces (gafd.pick_setup.finger_pieces) cover every vertex of the finger."""
    from scipy.spatial import ConvexHull

    from gafd.pick_setup import finger_pieces

    m, g, pg = _tall_cylinder(24.0, 300.0)
    f = build_finger(build_fingertip(m, g, -1), -1, {"tall": pg}, {"tall": 0.0}, yumi, pla)
    assert f.params.thickness_mm < BodyParams().thickness_mm
    pieces = finger_pieces(f)
    assert pieces is not None
    V = np.asarray(f.mesh.vertices)
    inside = np.zeros(len(V), dtype=bool)
    for p in pieces.pieces:
        eq = ConvexHull(p).equations
        inside |= np.all(V @ eq[:, :3].T + eq[:, 3] <= 1e-6, axis=1)
    assert inside.all(), int((~inside).sum())


def test_print_shape_off_builds_the_finger_as_before(ball, ball_grasp, ball_g, yumi, pla):
    """BodyParams(print_shape=False): round holes, the plate as wide as the jaw, the fingertip
    surface as merged; with it (the default, a printable material) the plate is flush."""
    from gafd.body import body_boxes

    assert pla.printable
    tip = build_fingertip(ball, ball_grasp, -1)
    on = build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, yumi, pla)
    off = build_finger(tip, -1, {"ball": ball_g}, {"ball": 0.0}, yumi, pla, BodyParams(print_shape=False))
    assert on.params.print_ready and not off.params.print_ready and off.kept_nodes is None
    assert on.kept_nodes is not None and on.kept_nodes.any()
    assert np.array_equal(off.fingertip.surface, tip.surface)
    plate_on, plate_off = body_boxes(on.params, on.fingertip)[-1], body_boxes(off.params, off.fingertip)[-1]
    assert plate_on[0, 1] == pytest.approx(on.params.y_min_mm) and plate_on[1, 1] == pytest.approx(on.params.y_max_mm)
    assert plate_off[1, 1] - plate_off[0, 1] == pytest.approx(yumi.jaw.face_width_mm)
    assert on.params.y_max_mm - on.params.y_min_mm > yumi.jaw.face_width_mm  # so the two differ


def test_body_failures_carry_the_parts_they_blame_quoted_in_their_text(ball, ball_grasp, ball_g, pla, yumi):
    # the loop reads InfeasibleDesign.parts (gafd.loop.offending_parts), never the text; the text
    # names the same parts, quoted
    tip = build_fingertip(ball, ball_grasp, -1)
    wall = trimesh.creation.box(bounds=[[-80.0, -40.0, -30.0], [tip.u_base - 1.0, 40.0, 80.0]])
    grip = load_gripper("robotiq_2f_85")
    cases = [  # (gripper, parts, advances, the parts blamed)
        (grip, {"ball": ball_g, "wall": wall}, {"ball": 0.0, "wall": 0.0}, ("wall",)),  # body clearance
        (yumi.model_copy(update={"max_finger_length_mm": 35.0}), {"ball": ball_g}, {"ball": 0.0}, ("ball",)),  # length
        (yumi, {"ball": ball_g}, {"ball": float("nan")}, ("ball",)),  # never touches
        (yumi.model_copy(update={"max_finger_length_mm": 20.0}), {"ball": ball_g}, {"ball": 0.0}, ()),  # the tip alone
        (yumi, {"a": ball_g, "b": ball_g.copy()}, {"a": 0.0, "b": 30.0}, ()),  # advances spread: the parts together
    ]
    for g, parts, adv, blamed in cases:
        with pytest.raises(InfeasibleDesign) as e:
            build_finger(tip, -1, parts, adv, g, pla)
        assert e.value.parts == blamed, (str(e.value), e.value.parts)
        assert all(repr(n) in str(e.value) for n in blamed), str(e.value)
