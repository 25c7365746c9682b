"""Tests of gafd.multifunction: the paper's order and the sequential per-jaw merge (Fig. 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from gafd.errors import ConfigError
from gafd.fingertip import fingertip_pair
from gafd.grasp_set import GraspSet
from gafd.multifunction import MergeParams, merge, paper_order, representative_nodes

R = 20.0


def antipodal_grasp(center, half_width: float, axis=(1.0, 0.0, 0.0)) -> GraspSet:
    return GraspSet.antipodal(center, half_width, axis, epsilon=0.1)




@pytest.fixture(scope="module")
def parts():
    ball = trimesh.creation.icosphere(subdivisions=4, radius=R)
    ball.apply_translation([0.0, 0.0, R])
    box = trimesh.creation.box(extents=[30.0, 20.1, 20.1])
    box.apply_translation([0.0, 0.0, 10.05])
    return {"ball": ball, "box": box}


@pytest.fixture(scope="module")
def grasps():
    return {"ball": antipodal_grasp([0.0, 0.0, R], R), "box": antipodal_grasp([0.0, 0.0, 10.05], 15.0)}


@pytest.fixture(scope="module")
def ball_then_box(parts, grasps):
    return merge(parts, grasps, ["ball", "box"], ["ball", "box"])


@pytest.fixture(scope="module")
def box_then_ball(parts, grasps):
    return merge(parts, grasps, ["box", "ball"], ["box", "ball"])


# ----------------------------------------------------------------------------- paper order


def test_paper_table1_case_study_1():
    # both fingers: ball (Ap 230, As 241) vs gear (38, 38) -> ball is the main fingertip
    for finger in ("right", "left"):
        assert paper_order({"gear": (38, 38), "ball": (230, 241)})[0] == "ball", finger


def test_paper_table1_case_study_2():
    # right finger: equal Ap 169 -> the smaller As (gear, 169 < 174) is the main fingertip
    assert paper_order({"ball": (169, 174), "gear": (169, 169)}) == ["gear", "ball"]
    # left finger: gear Ap 172 > ball Ap 160 -> gear
    assert paper_order({"ball": (160, 165), "gear": (172, 172)}) == ["gear", "ball"]


def test_paper_order_tolerance_and_stability():
    # within 1 mm^2: a tie, decided by As
    assert paper_order({"a": (100.4, 120), "b": (100.0, 101)}) == ["b", "a"]
    # beyond the tolerance Ap decides whatever As says
    assert paper_order({"a": (110, 500), "b": (100, 1)}) == ["a", "b"]
    # 0.5 % relative tolerance on large areas
    assert paper_order({"a": (1004, 1100), "b": (1000, 1001)}) == ["b", "a"]
    assert paper_order({"a": (5, 5), "b": (5, 5)}) == ["a", "b"]
    assert paper_order({}) == []


# ----------------------------------------------------------------------------- merge


def test_single_part_merge_is_its_own_fingertip(parts, grasps):
    r = merge({"ball": parts["ball"]}, {"ball": grasps["ball"]})
    own_l, own_r = fingertip_pair(parts["ball"], grasps["ball"])
    assert np.allclose(r.left.surface, own_l.surface) and np.allclose(r.right.surface, own_r.surface)
    p = r.parts["ball"]
    assert p.ap_after == pytest.approx(p.ap_before)
    assert p.epsilon_final == pytest.approx(p.epsilon_initial)
    assert p.epsilon_initial > 0
    assert p.after["left"].advance_mm == pytest.approx(0.0, abs=1e-9)


def test_order_matters(ball_then_box, box_then_ball):
    a, b = ball_then_box, box_then_ball
    assert not np.allclose(a.left.surface - a.left.u_front, b.left.surface - b.left.u_front)
    assert a.parts["ball"].ap_after["left"] != pytest.approx(b.parts["ball"].ap_after["left"], rel=0.1)
    assert a.parts["box"].ap_after["left"] != pytest.approx(b.parts["box"].ap_after["left"], rel=0.05)
    # box first: the ball is imprinted delta = 0.5 mm into the box pocket, cap radius sqrt(2 R delta)
    assert b.parts["ball"].ap_after["left"] == pytest.approx(np.pi * (2 * R * 0.5 - 0.25), rel=0.1)
    assert a.order_left == ["ball", "box"] and b.order_right == ["box", "ball"]


def test_negative_control_later_part_destroys_main_contact(ball_then_box):
    """Ball first, then the flat box face 0.5 mm beyond the cavity bottom: the cavity is gone."""
    ball = ball_then_box.parts["ball"]
    for jaw in ("left", "right"):
        assert ball.ap_after[jaw] < 0.5 * ball.ap_before[jaw]
        assert ball.after[jaw].advance_mm == pytest.approx(0.5, abs=1e-6)
    assert ball.epsilon_final < ball.epsilon_initial
    # the box keeps its whole face, the jaw has to travel 5.5 mm further for it
    box = ball_then_box.parts["box"]
    assert box.ap_after["left"] == pytest.approx(box.ap_before["left"], rel=0.02)
    assert box.after["left"].advance_mm == pytest.approx(-box.shift_mm["left"], abs=1e-6)
    assert box.shift_mm["left"] == pytest.approx(-(20.0 - 15.0) - 0.5, abs=1e-3)


def test_alignment_to_current_surface(parts, grasps, ball_then_box):
    """shift = s(main contact) - u_contact_P - delta, with s as it stands before P."""
    delta = 0.8
    r = merge(parts, grasps, ["ball", "box"], ["ball", "box"], MergeParams(delta_mm=delta))
    tip = r.left
    # the box's flat face now lies delta beyond the ball's cavity bottom (u = -R)
    i, j = tip.center_index
    assert tip.surface[i, j] == pytest.approx(-R - delta, abs=1e-6)
    assert r.parts["box"].shift_mm["left"] == pytest.approx(-R - (-15.0) - delta, abs=1e-6)
    assert r.parts["ball"].shift_mm["left"] is None


def test_three_parts_sequential(parts, grasps):
    """A third part aligns to the surface left by the second: its shift depends on the order."""
    small = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    small.apply_translation([0.0, 0.0, 10.0])
    P = dict(parts, small=small)
    G = dict(grasps, small=antipodal_grasp([0.0, 0.0, 10.0], 10.0))
    r1 = merge(P, G, ["ball", "box", "small"], ["ball", "box", "small"])
    r2 = merge(P, G, ["ball", "small", "box"], ["ball", "small", "box"])
    # after ball then box the centre surface is -R - 0.5; small (contact u = -10) goes 0.5 deeper
    assert r1.parts["small"].shift_mm["left"] == pytest.approx(-R - 0.5 - (-10.0) - 0.5, abs=1e-6)
    assert r2.parts["small"].shift_mm["left"] == pytest.approx(-R - (-10.0) - 0.5, abs=1e-6)
    assert r1.left.surface[r1.left.center_index] == pytest.approx(-R - 1.0, abs=1e-6)
    assert r1.left.to_mesh().is_volume and r2.right.to_mesh().is_volume


def test_default_order_is_paper_order(parts, grasps):
    r = merge(parts, grasps)
    ap_as = {n: (r.parts[n].ap_before["left"], r.parts[n].as_before["left"]) for n in parts}
    assert r.order_left == paper_order(ap_as) == ["box", "ball"]  # box face 384 mm^2 > ball cap 237


def test_jaws_are_merged_separately(parts, grasps):
    r = merge(parts, grasps, ["ball", "box"], ["box", "ball"])
    assert r.order_left != r.order_right
    assert r.parts["ball"].ap_after["left"] < 0.5 * r.parts["ball"].ap_after["right"]


def test_right_jaw_mirrors_left_for_symmetric_parts(ball_then_box):
    L, Rt = ball_then_box.left, ball_then_box.right
    assert np.allclose(L.surface - L.u_front, Rt.surface - Rt.u_front, atol=1e-6)
    for p in ball_then_box.parts.values():
        assert p.ap_after["left"] == pytest.approx(p.ap_after["right"])
        pl, pr = p.after["left"].points, p.after["right"].points
        # the ball and the box are centred on world x = 0: the right contacts mirror the left
        assert np.allclose(pl * [-1.0, 1.0, 1.0], pr, atol=1e-6)
        assert p.after["left"].jaw_x_mm == pytest.approx(-p.after["right"].jaw_x_mm)


def test_contacts_are_on_the_part_in_world(ball_then_box, box_then_ball, parts):
    for r in (ball_then_box, box_then_ball):
        for n, p in r.parts.items():
            for jc in p.after.values():
                assert 1 <= len(jc.points) <= 6
                _, dist, _ = trimesh.proximity.closest_point(parts[n], jc.points)
                assert np.all(dist < 1e-6)
                assert np.allclose(np.linalg.norm(jc.normals, axis=1), 1.0)


def test_result_is_json_ready(ball_then_box):
    s = json.dumps(ball_then_box.to_dict())
    assert "epsilon_final" in s


def test_merged_fingertips_are_closed(ball_then_box, box_then_ball):
    for r in (ball_then_box, box_then_ball):
        for tip in (r.left, r.right):
            m = tip.to_mesh()
            assert m.is_volume and tip.n_floor == 0


def test_bad_orders_raise_config_error(parts, grasps):
    with pytest.raises(ConfigError):
        merge(parts, grasps, ["ball"], ["ball", "box"])
    with pytest.raises(ConfigError):
        merge(parts, grasps, ["ball", "ball"], ["ball", "box"])
    with pytest.raises(ConfigError):
        merge(parts, {"ball": grasps["ball"]})
    with pytest.raises(ConfigError):
        MergeParams(model="sticky")


def test_representative_nodes_spread_over_region():
    y = np.arange(11.0)
    z = np.arange(11.0)
    mask = np.zeros((11, 11), bool)
    mask[2:9, 2:9] = True
    first = np.ravel_multi_index((5, 5), mask.shape)
    sel = representative_nodes(mask, y, z, first, 5)
    assert sel[0] == first and len(sel) == 5 and mask.ravel()[sel].all()
    iy, iz = np.unravel_index(sel[1:], mask.shape)
    # the four corners of the square region
    assert set(zip(iy.tolist(), iz.tolist())) == {(2, 2), (2, 8), (8, 2), (8, 8)}
    assert len(representative_nodes(mask[:1, :1], y[:1], z[:1], 0, 6)) == 0


# ----------------------------------------------------------------------------- pairwise shares


@pytest.mark.parametrize("first,later", [("ball", "box"), ("box", "ball")])
def test_pair_retention_equals_the_two_part_merge(parts, grasps, first, later):
    """pair_retention's shares are exactly the Ap after / Ap before that merge() reports."""
    from gafd.fingertip import part_in_gripper_frame
    from gafd.multifunction import pair_retention

    m = merge(parts, grasps, [first, later], [first, later])
    r = pair_retention(
        (part_in_gripper_frame(parts[first], grasps[first]), grasps[first]),
        [(part_in_gripper_frame(parts[later], grasps[later]), grasps[later])],
    )
    assert r.shape == (2, 1, 2)
    for k, jaw in enumerate(("left", "right")):
        for who, n in enumerate((first, later)):
            pr = m.parts[n]
            want = min(pr.after[jaw].ap_mm2 / pr.ap_before[jaw], 1.0)
            assert r[k, 0, who] == pytest.approx(want, abs=1e-12)


def test_pair_retention_sees_a_spoiled_contact(parts, grasps, ball_then_box, box_then_ball):
    """The ball loses contact under the box's cavity (ball first), not the other way round."""
    from gafd.fingertip import part_in_gripper_frame
    from gafd.multifunction import pair_retention

    g = {n: (part_in_gripper_frame(parts[n], grasps[n]), grasps[n]) for n in parts}
    ball_first = pair_retention(g["ball"], [g["box"]])
    box_first = pair_retention(g["box"], [g["ball"]])
    assert (ball_first[:, 0, 0] < 0.5).all()  # the ball keeps under half of its contact
    assert (box_first[:, 0, 1] > ball_first[:, 0, 0]).all()  # better when the ball comes after the box
    assert ball_first[0, 0, 0] == pytest.approx(ball_then_box.parts["ball"].after["left"].ap_mm2 / ball_then_box.parts["ball"].ap_before["left"])
    # own Ap given or computed: the same shares
    ap = [(ball_then_box.parts["box"].ap_before["left"], ball_then_box.parts["box"].ap_before["right"])]
    np.testing.assert_allclose(pair_retention(g["ball"], [g["box"]], ap_own=ap), ball_first)


def test_pair_retention_no_contact_on_a_jaw_gives_zero(parts, grasps):
    from gafd.fingertip import part_in_gripper_frame
    from gafd.multifunction import pair_retention

    one_sided = GraspSet(
        contacts=np.array([[-R, 0.0, R]]), normals=np.array([[1.0, 0.0, 0.0]]), jaw=np.array([-1]),
        axis=np.array([1.0, 0.0, 0.0]), center=np.array([0.0, 0.0, R]), opening_mm=2 * R, epsilon=0.0,
    )
    r = pair_retention((part_in_gripper_frame(parts["ball"], one_sided), one_sided),
                       [(part_in_gripper_frame(parts["box"], grasps["box"]), grasps["box"])])
    assert (r[1] == 0).all()  # right jaw: no contact of the first part there
    assert r[0, 0, 1] > 0
