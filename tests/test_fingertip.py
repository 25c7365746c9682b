"""Tests of gafd.fingertip: height-field fingertips against analytic values and exact booleans."""

from __future__ import annotations

import manifold3d
import numpy as np
import pytest
import trimesh

from gafd.errors import ConfigError, GafdError, InfeasibleDesign
from gafd.fingertip import (
    FingertipParams,
    build_fingertip,
    cast_part,
    face_grid,
    fingertip_pair,
    jaw_sign,
    node_weights,
    part_in_gripper_frame,
)
from gafd.grasp_set import GraspSet

R = 20.0  # ball radius, mm


def antipodal_grasp(center, half_width: float, axis=(1.0, 0.0, 0.0)) -> GraspSet:
    return GraspSet.antipodal(center, half_width, axis, epsilon=0.1)




@pytest.fixture(scope="module")
def box_part():
    # odd sizes so that no face edge falls on a grid node
    m = trimesh.creation.box(extents=[30.0, 20.1, 20.1])
    m.apply_translation([0.0, 0.0, 10.05])
    return m


@pytest.fixture(scope="module")
def box_grasp():
    return antipodal_grasp([0.0, 0.0, 10.05], 15.0)


def to_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    return manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64),
        )
    )


def exact_tip(tip, mesh_g) -> trimesh.Trimesh:
    """Blank box minus the part (gripper frame), with manifold3d; left jaw only (x = u)."""
    assert tip.jaw == -1
    lo = np.array([tip.u_base, tip.y[0], tip.z[0]])
    hi = np.array([tip.u_front, tip.y[-1], tip.z[-1]])
    blank = manifold3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))
    out = (blank - to_manifold(mesh_g)).to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)


def top_u(mesh: trimesh.Trimesh, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """u (= x, left jaw) of the first hit of rays cast along -x from far +x at points (y, z)."""
    n = len(y)
    origins = np.column_stack([np.full(n, mesh.bounds[1, 0] + 5.0), y, z])
    loc, idx, _ = mesh.ray.intersects_location(origins, np.tile([-1.0, 0.0, 0.0], (n, 1)), multiple_hits=False)
    u = np.full(n, np.nan)
    u[idx] = loc[:, 0]
    return u


# ----------------------------------------------------------------------------- areas


def test_ball_imprint_matches_spherical_cap(ball, ball_grasp):
    """A 2 mm imprint of a 40 mm ball: Ap ~ pi a^2, As ~ 2 pi R h (paper Table 1: ~230 / ~241)."""
    h = 2.0
    tip = build_fingertip(ball, ball_grasp, "left", FingertipParams(imprint_mm=h, res_mm=0.4))
    a2 = 2 * R * h - h * h
    ap, as_ = tip.projected_area_mm2(), tip.true_area_mm2()
    # the icosphere (5120 faces) is inscribed in the sphere: its cap is a little smaller
    assert ap == pytest.approx(np.pi * a2, rel=0.02)
    assert as_ == pytest.approx(2 * np.pi * R * h, rel=0.02)
    assert as_ > ap
    assert tip.n_floor == 0


def test_box_contact_area_is_its_face(box_part, box_grasp):
    p = FingertipParams()
    tip = build_fingertip(box_part, box_grasp, -1, p)
    # face clipped 1 mm above the table: z_world in [1, 20.1] where the box is, y in +-10.05
    expected = 20.1 * (20.1 - p.min_height_above_table_mm)
    assert tip.projected_area_mm2() == pytest.approx(expected, rel=0.03)
    assert tip.true_area_mm2() == pytest.approx(tip.projected_area_mm2(), rel=1e-6)


def test_area_grows_with_imprint(ball, ball_grasp):
    aps = [build_fingertip(ball, ball_grasp, -1, FingertipParams(imprint_mm=h)).projected_area_mm2() for h in (0.5, 1, 2, 3)]
    assert np.all(np.diff(aps) > 0)


def test_node_weights_add_up_to_face(ball, ball_grasp):
    tip = build_fingertip(ball, ball_grasp, -1)
    assert tip.weights.sum() == pytest.approx(tip.face_area_mm2)
    assert node_weights(3, 3, 1.0).sum() == pytest.approx(4.0)


# ----------------------------------------------------------------------------- exact boolean


@pytest.mark.parametrize("which", ["ball", "box"])
def test_height_field_matches_exact_boolean(which, request):
    part = request.getfixturevalue(which if which == "ball" else "box_part")
    grasp = request.getfixturevalue("ball_grasp" if which == "ball" else "box_grasp")
    tip = build_fingertip(part, grasp, -1, FingertipParams(res_mm=0.4))
    mesh_g = part_in_gripper_frame(part, grasp)
    exact = exact_tip(tip, mesh_g)
    ours = tip.to_mesh()
    assert exact.is_volume and ours.is_volume
    # volumes: tolerance 2 % (the box's vertical pocket walls become one-cell ramps)
    assert ours.volume == pytest.approx(exact.volume, rel=0.02)
    assert tip.volume_mm3 == pytest.approx(exact.volume, rel=0.02)
    # heights at the nodes: the same surface to float precision, except next to a steep step
    # (a part edge), where carve_surface lowers the node by design: never above the exact surface
    Y, Z = np.meshgrid(tip.y[1:-1], tip.z[1:-1], indexing="ij")
    u_exact = top_u(exact, Y.ravel(), Z.ravel())
    diff = u_exact - tip.surface[1:-1, 1:-1].ravel()
    assert np.nanmin(diff) > -1e-3  # the fingertip never stands proud of the exact boolean
    assert np.nanmean(np.abs(diff) < 1e-3) > 0.9
    # heights at random points between nodes, mesh vs exact: within the grid resolution
    rng = np.random.default_rng(0)
    ys = rng.uniform(tip.y[0] + 0.5, tip.y[-1] - 0.5, 400)
    zs = rng.uniform(tip.z[0] + 0.5, tip.z[-1] - 0.5, 400)
    d = np.abs(top_u(ours, ys, zs) - top_u(exact, ys, zs))
    d = d[np.isfinite(d)]
    assert d.size > 350
    if which == "ball":
        assert d.max() < tip.res_mm
    else:
        # a vertical wall is smeared over one cell: the point-wise error there is up to the
        # imprint depth, everywhere else it is float noise
        assert np.mean(d < tip.res_mm) > 0.9


# ----------------------------------------------------------------------------- mesh, mirror


@pytest.mark.parametrize("jaw", ["left", "right"])
def test_to_mesh_is_closed_volume(ball, ball_grasp, jaw):
    tip = build_fingertip(ball, ball_grasp, jaw)
    m = tip.to_mesh()
    assert m.is_watertight and m.is_winding_consistent and m.is_volume
    assert m.volume == pytest.approx(tip.volume_mm3, rel=1e-3)
    # gripper frame: the left tip lies on -x, the right on +x, both outside the part
    if jaw == "left":
        assert m.bounds[1, 0] == pytest.approx(-R + 2.0)
    else:
        assert m.bounds[0, 0] == pytest.approx(R - 2.0)
    w = tip.to_mesh(world=True)
    assert w.is_volume
    assert np.allclose(w.vertices, m.vertices + ball_grasp.center)


def test_right_jaw_mirrors_left_for_symmetric_part(ball, ball_grasp):
    left, right = fingertip_pair(ball, ball_grasp)
    assert np.allclose(left.y, right.y) and np.allclose(left.z, right.z)
    assert np.allclose(left.surface - left.u_front, right.surface - right.u_front, atol=1e-6)
    assert left.projected_area_mm2() == pytest.approx(right.projected_area_mm2())
    assert left.true_area_mm2() == pytest.approx(right.true_area_mm2(), rel=1e-6)
    ml, mr = left.to_mesh(), right.to_mesh()
    mirrored = ml.vertices * [-1.0, 1.0, 1.0]
    assert np.allclose(np.sort(mirrored, axis=0), np.sort(mr.vertices, axis=0), atol=1e-6)
    assert mr.volume == pytest.approx(ml.volume, rel=1e-6)


def test_rotated_grasp_axis(ball):
    """A closing axis along world y: same fingertip as along x for a ball."""
    g = antipodal_grasp([0.0, 0.0, R], R, axis=(0.0, 1.0, 0.0))
    tip = build_fingertip(ball, g, -1)
    assert tip.projected_area_mm2() == pytest.approx(np.pi * (4 * R - 4), rel=0.02)
    w = tip.to_mesh(world=True)
    assert w.is_volume and w.bounds[1, 1] == pytest.approx(-R + 2.0)


# ----------------------------------------------------------------------------- frame, clipping, errors


def test_face_clipped_above_table(box_part, box_grasp):
    p = FingertipParams(face_height_mm=30.0, min_height_above_table_mm=2.0)
    tip = build_fingertip(box_part, box_grasp, -1, p)
    z_table = -box_grasp.center[2]
    assert tip.z[0] >= z_table + 2.0 - 1e-9
    assert tip.z[0] < z_table + 2.0 + p.res_mm
    assert tip.center_yz == pytest.approx([0.0, 0.0])


def test_contact_too_low_is_infeasible(box_part):
    g = antipodal_grasp([0.0, 0.0, 0.5], 15.0)
    with pytest.raises(InfeasibleDesign):
        build_fingertip(box_part, g, -1)


def test_grid_is_centred_and_odd():
    y, z, (i, j) = face_grid(np.array([1.0, 2.0]), FingertipParams(face_width_mm=10, face_height_mm=6, res_mm=0.5))
    assert len(y) % 2 == 1 and len(z) % 2 == 1
    assert y[i] == pytest.approx(1.0) and z[j] == pytest.approx(2.0)
    assert np.allclose(np.diff(y), 0.5)


def test_rays_that_miss_are_inf(ball, ball_grasp):
    mesh_g = part_in_gripper_frame(ball, ball_grasp)
    ps = cast_part(mesh_g, "right", np.array([0.0, 30.0]), np.array([0.0]))
    assert ps.u_hit[0, 0] == pytest.approx(-R, abs=1e-6)
    assert np.isinf(ps.u_hit[1, 0]) and ps.cos[1, 0] == 0.0
    assert ps.normals[0, 0] @ [1.0, 0.0, 0.0] > 0.99  # outward normal of the right side


def test_contact_mask_tolerance(ball, ball_grasp):
    tip = build_fingertip(ball, ball_grasp, -1)
    assert tip.contact_mask(tol=0.1).sum() >= tip.contact_mask(tol=0.0).sum()
    assert tip.contact_mask(tip.part.u_hit + 100.0).sum() == 0


def test_floor_is_counted_not_hidden(ball, ball_grasp):
    """An imprint deeper than the tip is thick: nodes raised to the floor are reported."""
    p = FingertipParams(imprint_mm=6.0, tip_thickness_mm=3.0, min_floor_mm=0.5)
    tip = build_fingertip(ball, ball_grasp, -1, p)
    assert tip.n_floor > 0
    assert tip.surface.min() == pytest.approx(tip.u_base + 0.5)
    assert tip.to_mesh().is_volume


@pytest.mark.parametrize(
    "kw", [{"res_mm": 0.0}, {"res_mm": 20.0}, {"imprint_mm": -1.0}, {"face_width_mm": float("nan")}, {"min_floor_mm": 20.0}]
)
def test_bad_params_raise_config_error(kw):
    with pytest.raises(ConfigError):
        FingertipParams(**kw)


def test_jaw_names():
    assert jaw_sign("left") == -1 and jaw_sign("Right") == 1 and jaw_sign(1) == 1
    with pytest.raises(ConfigError):
        jaw_sign(0)
    with pytest.raises(GafdError):
        jaw_sign("middle")


def test_no_contact_on_jaw_is_infeasible(ball):
    g = antipodal_grasp([0.0, 0.0, R], R)
    one_sided = GraspSet(
        contacts=g.contacts, normals=g.normals, jaw=np.array([-1, -1]), axis=g.axis,
        center=g.center, opening_mm=g.opening_mm, epsilon=0.0,
    )
    with pytest.raises(InfeasibleDesign):
        build_fingertip(ball, one_sided, "right")
