"""The pick scene built as a ``mujoco.MjSpec`` (gafd/sim/scene.py): its layout, and that the saved
MJCF (``PickScene.xml`` = ``spec.to_xml()``) reloads to the same model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

mujoco = pytest.importorskip("mujoco")

from gafd.sim import PickProtocol, PickSetup, build_geometry, build_scene  # noqa: E402

R_BALL = 20.0


def _setup() -> PickSetup:
    ball = trimesh.creation.icosphere(subdivisions=2, radius=R_BALL)
    ball.apply_translation([0.0, 0.0, R_BALL])
    left = trimesh.creation.box(extents=[12.0, 20.0, 30.0])
    left.apply_translation([-R_BALL - 6.0, 0.0, 0.0])
    right = trimesh.creation.box(extents=[12.0, 20.0, 30.0])
    right.apply_translation([R_BALL + 6.0, 0.0, 0.0])
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, R_BALL]
    return PickSetup(part_mesh=ball, part_mass_kg=0.05, finger_left=left, finger_right=right, grasp_frame=T)


@pytest.fixture(scope="module")
def scene():
    setup, protocol = _setup(), PickProtocol(collision="hull")
    geo = build_geometry(setup, protocol)
    # a sliver (flat, zero volume) among the part's pieces: left out, the others numbered on
    sliver = np.array([[0, 0, 10.0], [1, 0, 10.0], [0, 1, 10.0], [1, 1, 10.0]])
    geo.part = dataclasses.replace(geo.part, pieces=[sliver, *geo.part.pieces])
    return build_scene(setup, protocol, geo)


def _name(model, obj, i: int) -> str:
    return mujoco.mj_id2name(model, obj, i)


def test_scene_layout(scene):
    m = scene.model
    n_part, n_left, n_right = (len(g.pieces) for g in (scene.geometry.part, scene.geometry.left, scene.geometry.right))
    assert n_part == 2 and n_left == 1 and n_right == 1  # the ball's hull plus the sliver; one hull per finger
    assert m.nbody == 5 and [_name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, 5)] == ["part", "base", "jaw_left", "jaw_right"]
    assert m.njnt == 6 and m.nu == 11 and m.neq == 1
    assert m.ngeom == 1 + (n_part - 1) + n_left + n_right and m.nmesh == m.ngeom - 1  # the sliver is not in it
    geoms = [_name(m, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(m.ngeom)]
    assert geoms == ["table", "part_0", "finger_left_0", "finger_right_0"]
    acts = [_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
    assert acts[:9] == [f"base_{a}_{k}" for k in ("p", "v", "ff") for a in "xyz"] and acts[9:] == ["grip_left", "grip_right"]
    F = scene.setup.grip_force_N
    assert np.allclose(m.actuator_forcerange[9:], [[-F, F], [-F, F]]) and m.actuator_forcelimited[9:].all()
    assert not m.actuator_forcelimited[:9].any()
    assert m.body_mass[1] == pytest.approx(0.05) and m.body_gravcomp[2] == 1.0
    assert m.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT and np.allclose(m.eq_data[0, :5], [0, 1, 0, 0, 0])
    assert np.allclose(m.jnt_range[4:], [[-scene.setup.stroke_mm / 4e3, scene.setup.stroke_mm / 4e3]] * 2)
    assert np.allclose(m.jnt_axis[4:], [[1, 0, 0], [-1, 0, 0]])  # both jaws close on positive q
    assert scene.finger_geom.tolist() == [False, False, True, True] and scene.part_geom.tolist() == [False, True, False, False]
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD == 0  # multiccd on (the protocol default)


def test_saved_xml_reloads_to_the_same_model(scene):
    m = scene.model
    m2 = mujoco.MjModel.from_xml_string(scene.xml)
    for f in ("nbody", "ngeom", "nmesh", "njnt", "nu", "neq", "nmeshvert"):
        assert getattr(m2, f) == getattr(m, f), f
    for f in ("body_pos", "body_quat", "body_mass", "body_inertia", "geom_pos", "geom_size", "geom_friction",
              "geom_contype", "geom_conaffinity", "actuator_gainprm", "actuator_biasprm", "jnt_range", "eq_data"):
        np.testing.assert_allclose(getattr(m2, f), getattr(m, f), rtol=1e-6, atol=1e-9, err_msg=f)
    # and it moves the same: close the jaws for 0.2 s in both
    d, d2 = mujoco.MjData(m), mujoco.MjData(m2)
    for dd in (d, d2):
        dd.ctrl[scene.ids["act_grip_left"]] = dd.ctrl[scene.ids["act_grip_right"]] = 0.005
        mujoco.mj_step(m if dd is d else m2, dd, 100)
    np.testing.assert_allclose(d2.qpos, d.qpos, atol=1e-6)


def test_multiccd_off_and_hull_cap_reach_the_model():
    setup = _setup()
    scene = build_scene(setup, PickProtocol(collision="hull", multiccd=False, max_hull_vertices=8))
    assert scene.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD
    assert all(scene.spec.meshes[i].maxhullvert == 8 for i in range(scene.model.nmesh))


def test_piece_hulls_are_remembered_by_content():
    """convex_vertices: each piece's hull vertices (interior points dropped, slivers left out),
    computed once per content: the same pieces again are memo hits with the same vertices, a
    piece with one vertex moved is computed afresh."""
    from scipy.spatial import ConvexHull

    from gafd.sim.geometry import GeometryCache
    from gafd.sim.scene import convex_vertices

    rng = np.random.default_rng(3)
    cube = np.array([[i, j, k] for i in (0, 5.0) for j in (0, 4.0) for k in (0, 3.0)])
    inner = np.concatenate([cube, rng.uniform(1.0, 2.0, (6, 3))])  # 6 interior points
    blob = rng.normal(size=(40, 3)) * 4.0
    sliver = np.array([[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0], [1, 1, 1.0]])
    cache = GeometryCache(4)
    got = convex_vertices([inner, sliver, blob], cache)
    assert len(got) == 2  # the sliver left out
    assert sorted(map(tuple, got[0])) == sorted(map(tuple, cube))
    assert sorted(map(tuple, got[1])) == sorted(map(tuple, blob[ConvexHull(blob).vertices]))
    before = cache.hulls.stats()
    again = convex_vertices([inner.copy(), sliver.copy(), blob.copy()], cache)  # equal content, new arrays
    after = cache.hulls.stats()
    assert after.hits - before.hits == 3 and after.misses == before.misses
    assert all(np.array_equal(a, b) for a, b in zip(got, again))
    moved = blob.copy()
    moved[int(np.argmax(blob[:, 0]))] += [3.0, 0.0, 0.0]
    third = convex_vertices([moved], cache)
    assert cache.hulls.stats().misses == after.misses + 1
    assert sorted(map(tuple, third[0])) == sorted(map(tuple, moved[ConvexHull(moved).vertices]))
