"""The grasp stage: feasibility filters, bound-and-prune ranking against brute force, real parts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gafd import shapes
from gafd.config import load_gripper, load_materials
from gafd.contact import contact_model
from gafd.grasp import GraspParams, _generate, _local_frames, rank_candidates, rank_grasps
from gafd.quality import contact_wrenches, epsilon_from_wrenches
from gafd.workpiece import make_part, point_cloud

MATS = load_materials()
YUMI = load_gripper("yumi_smart_gripper")


def _part(mesh: trimesh.Trimesh, name: str = "p", material: str = "aluminium", pose: int = 0):
    return make_part(mesh, name=name, material=material, materials=MATS, pose=pose)


def _brute_force(part, params: GraspParams, finger: str = "tpu_95a"):
    """Exact epsilon of every feasible candidate, built the way rank_grasps builds them."""
    spec = contact_model(MATS.mu(finger, part.material), params.patch_radius_mm)
    rng = np.random.default_rng(params.seed)
    cloud = point_cloud(part, params.n_points, min_height_mm=YUMI.finger_clearance_mm + params.min_tip_below_mm, seed=rng)
    cand, *_ = _generate(part, cloud, spec, YUMI, params, rng)
    R = _local_frames(cand.axis)
    pts = cloud.points[cand.idx]
    lp = np.einsum("bji,bkj->bki", R, pts - part.center_mass)
    ln = np.einsum("bji,bkj->bki", R, cloud.normals[cand.idx])
    w = contact_wrenches(lp, ln, spec.mu, model=spec.model, cone_edges=params.cone_edges, torque_scale=1 / part.r_max, torsion_mm=spec.torsion_mm)
    return w, pts, cand.jaw, epsilon_from_wrenches(w)


def _random_part(seed: int) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(40, 3)) * np.array([14.0, 11.0, 9.0])
    return trimesh.convex.convex_hull(pts)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("finger", ["tpu_95a", "pla"])
def test_pruned_ranking_is_exact_top_k_without_tolerance(seed: int, finger: str) -> None:
    part = _part(_random_part(seed))
    params = GraspParams(n_points=70, top=8, tolerance=0.0, dedup_mm=0.0, seed=seed, max_candidates=4000)
    w, pts, jaw, eps = _brute_force(part, params, finger)
    assert (eps > 0).sum() >= 8
    chosen, got, stats = rank_candidates(w, top=8, tolerance=0.0, contact_points=pts, jaw=jaw, dedup_mm=0.0, max_hulls=10**6)
    np.testing.assert_allclose(got, np.sort(eps)[::-1][:8], rtol=1e-12)
    np.testing.assert_allclose(eps[chosen], got, rtol=1e-12)  # the values belong to the candidates returned
    assert stats["hulls"] < len(w)  # and it pruned something
    res = rank_grasps(part, YUMI, MATS, finger_material=finger, params=params)
    np.testing.assert_allclose([g.epsilon for g in res.grasps], np.sort(eps)[::-1][:8], rtol=1e-12)


def test_tolerant_ranking_best_within_tolerance_and_distinct() -> None:
    part = _part(shapes.ball(40.0), "ball")
    params = GraspParams(n_points=150, top=10, tolerance=0.005, dedup_mm=3.0)
    w, pts, jaw, eps = _brute_force(part, params)
    res = rank_grasps(part, YUMI, MATS, params=params)
    assert len(res.grasps) == 10
    best = eps.max()
    assert res.grasps[0].epsilon >= best / (1 + params.tolerance)
    assert res.stats["hulls"] < 0.5 * len(w)
    e = [g.epsilon for g in res.grasps]
    assert e == sorted(e, reverse=True)
    for a in range(10):  # no two returned grasps are near-duplicates
        for b in range(a):
            d = np.linalg.norm(res.grasps[a].contacts[:, None] - res.grasps[b].contacts[None], axis=-1)
            assert not (d.min(axis=1) <= 3.0).all()
    # every epsilon returned is exact
    for g in res.grasps:
        assert g.epsilon in set(np.round(eps, 15)) or np.isclose(eps, g.epsilon, rtol=1e-12).any()


def test_grasp_sets_have_the_contact_model_and_face_their_jaws() -> None:
    ball = _part(shapes.ball(40.0), "ball")
    for finger, k in (("tpu_95a", 2), ("pla", 3)):
        res = rank_grasps(ball, YUMI, MATS, finger_material=finger, params=GraspParams(n_points=120, top=5))
        assert res.contact.k == k and res.grasps
        for g in res.grasps:
            assert g.contacts.shape == (k, 3) and set(g.jaw.tolist()) == {-1, 1}
            assert abs(g.axis[2]) < 1e-12 and np.isclose(np.linalg.norm(g.axis), 1)
            facing = -g.jaw[:, None] * g.normals  # left contact faces -axis
            assert np.all(-(facing @ g.axis) >= np.cos(np.radians(40.0)) - 1e-9)
            assert g.opening_mm <= YUMI.max_opening_mm
            assert np.all(g.contacts[:, 2] >= YUMI.finger_clearance_mm)


def test_frictionless_contacts_give_seven_contact_form_closure() -> None:
    ball = _part(shapes.ball(40.0), "ball")
    res = rank_grasps(ball, YUMI, MATS, finger_material="ptfe", params=GraspParams(n_points=100, top=3, max_candidates=20000, max_facing_angle_deg=60))
    assert res.contact.model == "frictionless" and res.contact.k == 7
    assert res.grasps and all(g.k == 7 and g.epsilon > 0 for g in res.grasps)


def test_part_wider_than_the_stroke_is_not_an_error() -> None:
    big = _part(trimesh.creation.box((80.0, 70.0, 30.0)), "big")
    res = rank_grasps(big, YUMI, MATS, params=GraspParams(n_points=80))
    assert res.n_feasible == 0 and res.grasps == []
    assert "wider than the stroke" in res.reasons["stroke"]
    assert "> 50.0 mm" in res.reasons["stroke"]
    d = res.to_dict()
    assert d["n_feasible"] == 0 and d["grasps"] == [] and "stroke" in d["reasons"]


def test_visibility_filter_rejects_contacts_hidden_behind_material() -> None:
    # a U-shaped part: the inner faces of the slot cannot be reached by a jaw from outside
    import manifold3d as m3d

    u = m3d.Manifold.cube([30, 20, 20], True) - m3d.Manifold.cube([10, 30, 30], True).translate([0, 0, 8])
    mm = u.to_mesh()
    mesh = trimesh.Trimesh(mm.vert_properties[:, :3], mm.tri_verts)
    part = make_part(mesh, name="u", material="aluminium", materials=MATS, pose=np.eye(4))
    res = rank_grasps(part, YUMI, MATS, params=GraspParams(n_points=200))
    assert res.removed["visibility"] > 0
    for g in res.grasps:  # no chosen contact lies on the slot's inner walls (|x| = 5)
        inner = (np.abs(np.abs(g.contacts[:, 0]) - 5.0) < 0.2) & (g.contacts[:, 2] > 12.0)
        assert not inner.any()


def test_ranking_is_deterministic_for_a_seed() -> None:
    part = _part(shapes.rack_gear(), "rack")
    a = rank_grasps(part, YUMI, MATS, params=GraspParams(n_points=100, seed=3))
    b = rank_grasps(part, YUMI, MATS, params=GraspParams(n_points=100, seed=3))
    c = rank_grasps(part, YUMI, MATS, params=GraspParams(n_points=100, seed=4))
    assert [g.epsilon for g in a.grasps] == [g.epsilon for g in b.grasps]
    np.testing.assert_array_equal(a.grasps[0].contacts, b.grasps[0].contacts)
    assert not np.array_equal(a.cloud.points, c.cloud.points)


REAL = [("rs_lemon.stl", "m"), ("tm_angle_block.stl", "inch"), ("pb_diff_motor_cover.stl", "mm"), ("gripperz_rotorcap.stl", "m"), ("pb_fr12_h101.stl", "m")]


@pytest.mark.shared
@pytest.mark.parametrize("name,units", REAL)
def test_real_parts_rank(workpiece_file, name: str, units: str) -> None:
    from gafd.workpiece import load_part

    part = load_part(workpiece_file(name), materials=MATS, units=units, material="abs")
    res = rank_grasps(part, YUMI, MATS, params=GraspParams(n_points=200, top=5))
    if res.n_feasible == 0:
        assert res.reasons, "no feasible grasp must come with reasons"
    else:
        assert res.grasps and res.grasps[0].epsilon > 0
        assert all(g.opening_mm <= YUMI.max_opening_mm for g in res.grasps)
