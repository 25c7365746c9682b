"""Tests of gafd.clash: a designed finger pair is collision free; negative controls are caught."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from gafd.body import build_finger
from gafd.clash import OPEN_VOLUME_TOL_MM3, clash_check, surface_samples
from gafd.config import load_gripper, load_materials
from gafd.errors import ConfigError
from gafd.fingertip import build_fingertip, part_in_gripper_frame, table_z
from gafd.grasp_set import GraspSet

from conftest import ball_fingers

R = 20.0


def antipodal_grasp(center, half_width: float, axis=(1.0, 0.0, 0.0)) -> GraspSet:
    return GraspSet.antipodal(center, half_width, axis, epsilon=0.1)
OC = 3.0




@pytest.fixture(scope="module")
def setup(ball, ball_grasp, ball_g):
    fingers = ball_fingers(ball, ball_grasp, ball_g)
    return {"ball_g": ball_g, "table": table_z(ball_grasp), "L": fingers[-1], "R": fingers[1]}


def check(s, left=None, right=None, adv_l=0.0, adv_r=0.0, **kw):
    kw.setdefault("open_clearance_mm", OC)
    return clash_check(left if left is not None else s["L"], right if right is not None else s["R"],
                       s["ball_g"], adv_l, adv_r, s["table"], **kw)


def test_designed_fingers_are_collision_free(setup):
    res = check(setup)
    assert res.collision_free, res.details
    assert not (res.descent_collision or res.closing_collision or res.table_collision)
    assert res.details == []
    # the height-field contact coincides with the ball: a numerical overlap far below the tolerance
    for jn in ("left", "right"):
        fi = res.info[jn]
        assert fi["designed_area_mm2"] > 200.0  # the 2 mm cap, pi (2 R h - h^2) ~ 239 mm^2
        assert fi["closed_volume_mm3"] < 0.05 * fi["closed_volume_tol_mm3"]
        assert fi["open_volume_mm3"] == 0.0
        assert fi["tip_face_contacts"] > 100 and fi["descent_rays"] > 100
    assert 0.0 <= res.penetration_mm3 < 1.0
    json.dumps(res.to_dict())
    # bare meshes (no face labels; the designed area is estimated from the stroke rays)
    bare = check(setup, left=setup["L"].mesh, right=setup["R"].mesh)
    assert bare.collision_free, bare.details
    assert bare.info["left"]["designed_area_mm2"] == pytest.approx(res.info["left"]["designed_area_mm2"], rel=0.25)


def test_clash_is_repeatable(setup):
    """The check's answer does not depend on warm caches (its speed is measured in bench/, not here)."""
    first = check(setup)
    again = check(setup)
    assert len(setup["L"].mesh.faces) > 5000
    assert (first.collision_free, first.penetration_mm3) == (again.collision_free, again.penetration_mm3)


def test_negative_control_penetrating_finger(setup):
    """The left finger 2 mm further toward the part than its first touch."""
    res = check(setup, adv_l=2.0)
    assert res.closing_collision and not res.collision_free
    assert res.penetration_mm3 > 100.0  # ~ 2 mm over the cap
    assert any("closing" in d and "left" in d and "overlaps" in d for d in res.details)
    assert not any("right" in d for d in res.details)
    # the same as a bare mesh moved 2 mm toward the ball (no face labels, ray-estimated area)
    moved = setup["L"].mesh.copy()
    moved.apply_translation([2.0, 0.0, 0.0])
    res2 = check(setup, left=moved)
    assert res2.closing_collision and res2.penetration_mm3 > 100.0


def test_negative_control_undercut_in_descent(setup):
    """No open clearance: the cavity reaches 2 mm past the ball's equator, its lower lip is an undercut."""
    res = check(setup, open_clearance_mm=0.0)
    assert res.descent_collision and not res.collision_free
    assert any(d.startswith("descent: the open left finger sweeps") for d in res.details)
    assert any(d.startswith("descent: the open right finger sweeps") for d in res.details)


def test_negative_control_ledge_under_the_ball(setup):
    """A ledge on the finger below the ball's bulge: clear when open and closed, hit on the way down."""
    ledge = trimesh.creation.box(bounds=[[-27.0, -5.0, -18.0], [-16.0, 5.0, -16.0]])
    left = trimesh.util.concatenate([setup["L"].mesh, ledge])
    res = check(setup, left=left)
    assert res.descent_collision and not res.collision_free
    assert not res.table_collision
    assert res.info["left"]["open_volume_mm3"] == 0.0  # not inside at the grasp height: swept only
    d = [x for x in res.details if x.startswith("descent")]
    assert d and "left" in d[0]


def test_negative_control_body_touching_beside_the_tip(setup):
    """A small block on the body (not the fingertip face) pokes 0.3 mm into the ball when closed.

    Its overlap (~0.5 mm^3) is below the volume tolerance; the stroke rays see that a non-fingertip
    face reaches the ball.
    """
    f = setup["L"]
    x_ball = -np.sqrt(R**2 - 17.0**2)  # the ball's surface at y = 0, z = 17
    block = trimesh.creation.box(bounds=[[x_ball - 1.6, -0.5, 16.5], [x_ball + 0.3, 0.5, 17.5]])
    mesh = trimesh.util.concatenate([f.mesh, block])
    mask = np.concatenate([f.tip_face_mask, np.zeros(len(block.faces), bool)])
    bad = dataclasses.replace(f, mesh=mesh, tip_face_mask=mask, _manifold=None)
    res = check(setup, left=bad)
    assert res.closing_collision and not res.descent_collision
    assert res.info["left"]["closed_volume_mm3"] < res.info["left"]["closed_volume_tol_mm3"]
    assert any("outside its fingertip face penetrates" in d for d in res.details)


def test_negative_control_below_the_table(setup):
    low = setup["R"].mesh.copy()
    low.apply_translation([0.0, 0.0, -10.0])  # the fingertip bottom was 4.8 mm above the table
    res = check(setup, right=low)
    assert res.table_collision and not res.collision_free
    assert any(d.startswith("table: the right finger reaches 5.200 mm below") for d in res.details)
    assert res.info["left"]["table_clearance_mm"] == pytest.approx(4.8)


def test_far_part_is_not_sampled(setup):
    far = setup["ball_g"].copy()
    far.apply_translation([0.0, 500.0, 0.0])
    res = clash_check(setup["L"], setup["R"], far, 0.0, 0.0, setup["table"], open_clearance_mm=OC)
    assert res.collision_free and res.info["n_samples"] == 0


def test_surface_samples_are_on_the_part(setup):
    m = setup["ball_g"]
    pts, tri = surface_samples(m, [(m.bounds[0], m.bounds[1])], 0.5, np.random.default_rng(1))
    assert len(pts) > m.area / 0.25 * 0.9
    _, dist, _ = trimesh.proximity.closest_point(m, pts[::50])
    assert np.all(dist < 1e-6)
    assert OPEN_VOLUME_TOL_MM3 > 0


def test_bad_arguments(setup):
    with pytest.raises(ConfigError):
        check(setup, open_clearance_mm=-1.0)
    with pytest.raises(ConfigError):
        clash_check(setup["R"], setup["L"], setup["ball_g"], 0.0, 0.0, setup["table"], open_clearance_mm=OC)
    with pytest.raises(ConfigError):
        clash_check("finger", setup["R"], setup["ball_g"], 0.0, 0.0, setup["table"], open_clearance_mm=OC)
