"""Reliability of part loading (issue #11): bounded work on huge meshes, stable poses that do not
depend on float noise or the file format, files of several bodies, and the payload as a design
that cannot be made. Units: mm, mm3, kg."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import trimesh
from conftest import workpiece
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gafd import shapes
from gafd.cli import main
from gafd.config import load_gripper, load_materials
from gafd.errors import WorkpieceError
from gafd.workpiece import (
    LoadLimits,
    RepairWarning,
    clean_mesh,
    hull_stable_poses,
    load_mesh,
    load_notes,
    make_part,
    resolve_bodies,
    simplify_mesh,
    stable_poses,
    winding_numbers,
)

MATS = load_materials()
YUMI = load_gripper("yumi_smart_gripper")
BOX = (20.0, 30.0, 40.0)


# ----------------------------------------------------------------------------- meshes


def _grid_box(size=BOX, n: int = 10) -> trimesh.Trimesh:
    """A closed box centred on the origin, each face an n x n grid of quads (12 n^2 triangles)."""
    h = np.asarray(size, float) / 2.0
    u = np.linspace(-1.0, 1.0, n + 1)
    U, V = (g.ravel() for g in np.meshgrid(u, u, indexing="ij"))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    verts, faces = [], []
    for axis in range(3):
        a, b = (k for k in range(3) if k != axis)
        for sign in (-1.0, 1.0):
            P = np.zeros((len(U), 3))
            P[:, axis], P[:, a], P[:, b] = sign * h[axis], U * h[a], V * h[b]
            outward = np.cross(np.eye(3)[a], np.eye(3)[b])[axis] * sign > 0
            faces.append((tris if outward else tris[:, ::-1]) + sum(len(v) for v in verts))
            verts.append(P)
    m = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
    m.merge_vertices()
    return m


def _pillow_box(size=BOX, n: int = 64, radius: float = 1e5) -> trimesh.Trimesh:
    """A box whose six faces bulge into spheres of ``radius`` (the intersection of six balls that
    touch the box's face centres): within r^2 / 2R (about 0.003 mm) of the box, but strictly
    convex, so every one of its 12 n^2 triangles is a face of its convex hull."""
    m = _grid_box(size, n)
    h = np.asarray(size, float) / 2.0
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    t = np.full(len(d), np.inf)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            c = np.zeros(3)
            c[axis] = sign * (h[axis] - radius)
            dc = d @ c
            t = np.minimum(t, dc + np.sqrt(dc**2 - c @ c + radius**2))
    return trimesh.Trimesh(d * t[:, None], m.faces, process=False)


def _box(size, at=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    b = trimesh.creation.box(size)
    b.apply_translation(at)
    return b


def _join(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.util.concatenate(list(meshes))


def _pose_set(T: np.ndarray, p: np.ndarray) -> dict[tuple, float]:
    """{rounded up direction in the mesh frame: probability} of a pose list."""
    return {tuple(np.round(t[2, :3], 3) + 0.0): float(q) for t, q in zip(T, p)}


def _assert_same_poses(T, p, T0, p0, *, up_atol: float, p_atol: float) -> None:
    assert len(p) == len(p0)
    for t, q in zip(T, p):
        j = int(np.argmin(np.linalg.norm(T0[:, 2, :3] - t[2, :3], axis=1)))
        assert np.linalg.norm(T0[j, 2, :3] - t[2, :3]) < up_atol
        assert q == pytest.approx(p0[j], abs=p_atol)


# ----------------------------------------------------------------------------- stable poses


def _trimesh_poses(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # trimesh's NaN on slivers
        return trimesh.poses.compute_stable_poses(mesh, n_samples=1, threshold=0.0)


@pytest.mark.parametrize("kind", ["box", "cylinder", "rack_gear", "hex_nut", "l_bracket", "stepped_shaft", "spur_gear"])
def test_vectorised_poses_equal_trimesh_on_shapes(kind: str) -> None:
    mesh = shapes.make_shape(kind)
    T, p = hull_stable_poses(mesh.convex_hull, mesh.center_mass)
    Tt, pt = _trimesh_poses(mesh)
    assert p.sum() == pytest.approx(1.0, abs=1e-9)
    assert len(p) == len(pt)
    mine, theirs = _pose_set(T, p), _pose_set(Tt, pt)
    assert mine.keys() == theirs.keys()
    for k in mine:
        assert mine[k] == pytest.approx(theirs[k], abs=1e-12)
    # the same table height as trimesh's frames for every pose (rotations may differ only about z)
    for t in T:
        tt = Tt[int(np.argmin(np.linalg.norm(Tt[:, 2, :3] - t[2, :3], axis=1)))]
        np.testing.assert_allclose(t[2], tt[2], atol=1e-9)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(8, 120), squash=st.floats(0.2, 1.0))
def test_vectorised_poses_equal_trimesh_on_random_hulls(seed: int, n: int, squash: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * [30.0, 20.0, 20.0 * squash]
    hull = trimesh.convex.convex_hull(pts)
    com = hull.center_mass + rng.uniform(-0.2, 0.2, 3) * hull.extents * 0.2
    if not (np.einsum("ij,ij->i", com - hull.triangles_center, hull.face_normals) < 0).all():
        com = hull.center_mass
    T, p = hull_stable_poses(hull, com)
    assert p.sum() == pytest.approx(1.0, abs=1e-9)
    assert (p > 0).all() and (np.diff(p) <= 1e-6).all()
    for t in T:
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)
        rested = trimesh.transform_points(hull.vertices, t)
        assert rested[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    Tt, pt = trimesh.poses.compute_stable_poses(hull, center_mass=com, n_samples=1, threshold=0.0)
    if np.isfinite(pt).all() and pt.sum() == pytest.approx(1.0, abs=1e-9):  # else trimesh lost a basin to a NaN
        mine, theirs = _pose_set(T, p), _pose_set(Tt, pt)
        assert mine.keys() == theirs.keys()
        for k in mine:
            assert mine[k] == pytest.approx(theirs[k], abs=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["box", "rack_gear", "hex_nut", "cylinder", "ball"]))
def test_pose_indices_do_not_depend_on_noise_or_vertex_order(seed: int, kind: str) -> None:
    """What a file format changes (float32 coordinates, vertex and face order) must not change
    which pose is which: equally likely poses used to be ordered by float noise, and a face on the
    table turned about z by noise."""
    mesh = shapes.make_shape(kind)
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(mesh.vertices))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    v = mesh.vertices[perm].astype(np.float32).astype(float)
    f = inv[mesh.faces][rng.permutation(len(mesh.faces))]
    f = np.roll(f, int(rng.integers(3)), axis=1)  # same winding, another first vertex
    other = trimesh.Trimesh(v, f, process=False)
    T0, p0 = stable_poses(mesh)
    T1, p1 = stable_poses(other)
    assert len(p0) == len(p1)
    np.testing.assert_allclose(p1, p0, atol=1e-6)
    np.testing.assert_allclose(T1, T0, atol=1e-4)


def test_tied_poses_come_in_orientation_order() -> None:
    # a box lying in the file on its largest (40 x 30) face: the +z and -z faces tie; the file's
    # own orientation (+z up) comes first, and with no turn about z
    box = trimesh.creation.box((40.0, 30.0, 20.0))
    box.vertices[:] += 1e-12 * np.random.default_rng(0).normal(size=box.vertices.shape)
    T, p = stable_poses(box)
    assert p[0] == pytest.approx(p[1], abs=1e-6)
    np.testing.assert_allclose(T[0][:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[1][:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_big_hull_poses_take_seconds() -> None:
    """A strictly convex 49,152-triangle box: every triangle is a hull face. trimesh's
    networkx-based compute_stable_poses takes minutes on such hulls."""
    mesh = _pillow_box(n=64)
    hull = mesh.convex_hull
    assert len(hull.faces) > 40_000
    t0 = time.perf_counter()
    T, p = hull_stable_poses(hull, mesh.center_mass)
    assert time.perf_counter() - t0 < 10.0
    T0, p0 = stable_poses(trimesh.creation.box(BOX))
    _assert_same_poses(T, p, T0, p0, up_atol=1e-3, p_atol=2e-3)


@pytest.mark.slow
def test_million_face_part_loads_in_bounded_time_with_the_coarse_poses(tmp_path) -> None:
    mesh = _pillow_box(n=290)  # 1,009,200 triangles, all on the convex hull
    assert len(mesh.faces) > 1_000_000
    path = tmp_path / "pillow.stl"
    mesh.export(path)
    t0 = time.perf_counter()
    with pytest.warns(RepairWarning, match=r"1,009,200 triangles simplified to"):
        loaded = load_mesh(path)
    T, p = stable_poses(loaded)
    elapsed = time.perf_counter() - t0
    assert elapsed < 120.0, f"{elapsed:.1f} s"
    assert len(loaded.faces) <= LoadLimits().simplify_above_faces
    (note,) = load_notes(loaded)
    assert note["kind"] == "simplified" and note["faces_before"] == 1_009_200 and note["faces_after"] == len(loaded.faces)
    # the surface moved less than max_deviation_mm: the volume by less than area times that
    assert abs(loaded.volume - mesh.volume) <= mesh.area * note["max_deviation_mm"]
    assert note["volume_change"] == pytest.approx(loaded.volume / mesh.volume - 1.0, rel=0.01)  # mesh: before the float32 STL
    assert loaded.volume == pytest.approx(math.prod(BOX), rel=1e-3)
    T0, p0 = stable_poses(trimesh.creation.box(BOX))
    _assert_same_poses(T, p, T0, p0, up_atol=1e-3, p_atol=2e-3)
    part = make_part(loaded, name="pillow", material="pla", materials=MATS)
    assert part.notes == [note]


# ----------------------------------------------------------------------------- limits, simplification


def test_simplification_keeps_the_shape_and_says_so() -> None:
    fine = _grid_box(n=20)  # 4,800 triangles of a 20 x 30 x 40 box
    with pytest.warns(RepairWarning, match=r"4,800 triangles simplified to 12 .*less than 0\.001 mm"):
        m = simplify_mesh(fine, "fine.stl", limits=LoadLimits(simplify_above_faces=1000))
    assert len(m.faces) == 12 and m.is_volume
    assert m.volume == pytest.approx(24000.0, rel=1e-9)
    np.testing.assert_allclose(m.bounds, fine.bounds, atol=1e-9)
    assert load_notes(m) == [{"kind": "simplified", "faces_before": 4800, "faces_after": 12, "max_deviation_mm": 0.001, "volume_change": pytest.approx(0.0, abs=1e-9)}]
    assert simplify_mesh(fine, "fine.stl") is fine  # within the default budget: untouched


def test_simplification_that_cannot_reach_the_budget_is_refused() -> None:
    ball = trimesh.creation.icosphere(subdivisions=4, radius=20.0)  # 5,120 triangles, all curved
    with pytest.raises(WorkpieceError, match=r"ball.stl: 5,120 triangles, and simplifying it by up to 1e-05 mm still leaves 5,120 \(the limit is 100\)"):
        simplify_mesh(ball, "ball.stl", limits=LoadLimits(simplify_above_faces=100, simplify_tolerances_mm=(1e-5,)))


def test_file_and_face_limits_refuse_before_the_work(tmp_path) -> None:
    path = tmp_path / "box.stl"
    _grid_box(n=4).export(path)
    with pytest.raises(WorkpieceError, match=r"box.stl: 192 triangles, over the 100 limit"):
        load_mesh(path, limits=LoadLimits(max_faces=100))
    with pytest.raises(WorkpieceError, match=r"box.stl: 0 MiB, over the 0 MiB limit"):
        load_mesh(path, limits=LoadLimits(max_file_bytes=1000))
    assert load_mesh(path).volume == pytest.approx(24000.0)


# ----------------------------------------------------------------------------- bodies


def test_winding_numbers() -> None:
    box = _box((10.0, 10.0, 10.0))
    w = winding_numbers(np.array([[0.0, 0, 0], [20.0, 0, 0], [4.9, 4.9, -4.9]]), box.triangles)
    np.testing.assert_allclose(w, [1.0, 0.0, 1.0], atol=1e-9)
    two = _join(box, _box((10.0, 10.0, 10.0), (5.0, 0.0, 0.0)))
    np.testing.assert_allclose(winding_numbers(np.array([[2.5, 0, 0], [-2.5, 0, 0]]), two.triangles), [2.0, 1.0], atol=1e-9)
    box.invert()
    assert winding_numbers(np.zeros((1, 3)), box.triangles)[0] == pytest.approx(-1.0)


def test_overlapping_bodies_are_united_and_weighed_once() -> None:
    """Two 20 mm cubes overlapping by 10 x 15 x 15 mm: 16,000 mm3 counted as they are (+16 %),
    13,750 mm3 united."""
    raw = _join(_box((20.0, 20.0, 20.0)), _box((20.0, 20.0, 20.0), (10.0, 5.0, 5.0)))
    assert raw.volume == pytest.approx(16000.0)
    with pytest.warns(RepairWarning, match=r"two.stl: 2 solids overlap.*16000 mm3 counted separately, 13750 mm3 united"):
        m = clean_mesh(raw, "two.stl")
    assert m.is_volume and m.volume == pytest.approx(13750.0, rel=1e-9)
    # no surface is left inside the part: every face centre is on the union's boundary
    centres = m.triangles_center
    inside_a = (np.abs(centres) < 10.0 - 1e-6).all(axis=1)
    inside_b = (np.abs(centres - [10.0, 5.0, 5.0]) < 10.0 - 1e-6).all(axis=1)
    assert not (inside_a | inside_b).any()
    (note,) = load_notes(m)
    assert note["kind"] == "united_bodies" and note["volume_after_mm3"] == pytest.approx(13750.0)
    part = make_part(m, name="two", material="aluminium", materials=MATS)
    assert part.mass_kg == pytest.approx(13750.0 * 2700e-9)


def test_touching_bodies_become_one_without_the_shared_face() -> None:
    # face to face over 15 x 20 mm (no shared vertices; shared corners make non-manifold edges,
    # which clean_mesh refuses as before)
    raw = _join(_box((20.0, 20.0, 20.0)), _box((20.0, 20.0, 20.0), (20.0, 5.0, 0.0)))
    with pytest.warns(RepairWarning, match="united into one body"):
        m = clean_mesh(raw, "touch")
    assert m.volume == pytest.approx(16000.0)
    assert m.area == pytest.approx(2 * 2400.0 - 2 * 15.0 * 20.0)  # the touching patches are gone
    assert len(trimesh.graph.connected_components(m.face_adjacency)) == 1


def test_a_solid_inside_another_is_united_into_the_outer() -> None:
    with pytest.warns(RepairWarning, match="lie inside one another"):
        m = clean_mesh(_join(_box((30.0, 30.0, 30.0)), _box((10.0, 10.0, 10.0))), "nested")
    assert m.volume == pytest.approx(27000.0)
    assert len(m.faces) == 12


def test_separate_bodies_are_refused_unless_allowed() -> None:
    raw = _join(_box((20.0, 20.0, 20.0)), _box((10.0, 20.0, 20.0), (50.0, 0.0, 0.0)))
    with pytest.raises(WorkpieceError) as e:
        clean_mesh(raw, "pair.stl")
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("pair.stl: 2 separate bodies")
    assert "8000 mm3 at (0.0, 0.0, 0.0) mm" in msg and "4000 mm3 at (50.0, 0.0, 0.0) mm" in msg
    assert "--multi-body" in msg and "allow_multiple_bodies" in msg
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = clean_mesh(raw, "pair.stl", allow_multiple_bodies=True)
    assert m.volume == pytest.approx(12000.0)
    (note,) = load_notes(m)
    assert note["kind"] == "multiple_bodies" and note["bodies"] == 2


def test_hollow_part_is_one_body_and_loads_silently() -> None:
    outer = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=12.0)
    inner.invert()
    hollow = _join(outer, inner)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = clean_mesh(hollow, "hollow")
    assert m.volume == pytest.approx(outer.volume + inner.volume)  # inner.volume < 0
    assert load_notes(m) == []
    # with a ball rattling in the cavity it is two bodies
    rattle = _join(outer, inner, trimesh.creation.icosphere(subdivisions=2, radius=5.0))
    with pytest.raises(WorkpieceError, match="2 separate bodies"):
        clean_mesh(rattle, "rattle")


def test_inside_out_solid_is_flipped() -> None:
    a, b = _box((20.0, 20.0, 20.0)), _box((20.0, 20.0, 20.0), (40.0, 0.0, 0.0))
    b.invert()
    raw = _join(a, b)  # total volume 0 as stored
    with pytest.warns(RepairWarning, match="1 of its 2 shells faced inward"):
        m = clean_mesh(raw, "flip", allow_multiple_bodies=True)
    assert m.volume == pytest.approx(16000.0)
    assert [n["kind"] for n in load_notes(m)] == ["flipped_shells", "multiple_bodies"]


@settings(max_examples=30, deadline=None)
@given(
    size_a=st.tuples(*[st.integers(2, 20)] * 3),
    size_b=st.tuples(*[st.integers(2, 20)] * 3),
    offset=st.tuples(*[st.integers(-25, 25)] * 3),
)
def test_two_boxes_weigh_their_union_or_are_refused(size_a, size_b, offset) -> None:
    a = _box(np.array(size_a, float))
    b = _box(np.array(size_b, float) + 0.5, np.array(offset, float) + 0.3)  # faces never in one plane
    lo = np.maximum(a.bounds[0], b.bounds[0])
    hi = np.minimum(a.bounds[1], b.bounds[1])
    overlap = float(np.prod(np.clip(hi - lo, 0.0, None)))
    union = a.volume + b.volume - overlap
    raw = _join(a, b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RepairWarning)
        if (hi > lo).all():
            m = clean_mesh(raw, "boxes")
            assert m.volume == pytest.approx(union, rel=1e-9)
            assert m.is_volume
        else:
            with pytest.raises(WorkpieceError, match="2 separate bodies"):
                clean_mesh(raw, "boxes")
            assert clean_mesh(raw, "boxes", allow_multiple_bodies=True).volume == pytest.approx(union, rel=1e-9)


def test_too_many_shells_are_refused_before_the_work() -> None:
    from gafd.workpiece import MAX_SHELLS

    grains = _join(*[_box((0.5, 0.5, 0.5), (float(i), 0.0, 0.0)) for i in range(MAX_SHELLS + 1)])
    t0 = time.perf_counter()
    with pytest.raises(WorkpieceError, match=f"{MAX_SHELLS + 1:,} separate closed surfaces"):
        resolve_bodies(grains, "grains", allow_multiple_bodies=True)
    assert time.perf_counter() - t0 < 5.0


def test_single_shell_is_returned_untouched() -> None:
    m = trimesh.creation.box((1.0, 2.0, 3.0))
    assert resolve_bodies(m, "box") is m


# ----------------------------------------------------------------------------- the CLI


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gafd.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_cli_separate_bodies_one_line_or_one_part_with_multi_body(tmp_path) -> None:
    path = tmp_path / "pair.stl"
    _join(_box((20.0, 20.0, 20.0)), _box((10.0, 20.0, 20.0), (30.0, 0.0, 0.0))).export(path)
    r = _run("rank", str(path), "--points", "40", "--top", "2")
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "2 separate bodies" in r.stderr and "Traceback" not in r.stderr
    out = tmp_path / "r.json"
    r = _run("rank", str(path), "--points", "40", "--top", "2", "--multi-body", "--json", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["mass_kg"] == pytest.approx(12000.0 * 2700e-9)


def test_cli_overlap_warning_is_one_line(tmp_path) -> None:
    path = tmp_path / "two.stl"
    _join(_box((20.0, 20.0, 20.0)), _box((20.0, 20.0, 20.0), (10.0, 5.0, 5.0))).export(path)
    out = tmp_path / "r.json"
    r = _run("rank", str(path), "--points", "40", "--top", "2", "--json", str(out))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gafd: warning: ") and "13750 mm3 united" in lines[0]
    assert json.loads(out.read_text())["mass_kg"] == pytest.approx(13750.0 * 2700e-9)


def test_design_multi_body_flag_reaches_the_part(tmp_path) -> None:
    """`gafd design --part FILE --multi-body`: the flag is in the part's spec and its source."""
    from gafd.cli import _design_config_from_args, build_parser

    path = tmp_path / "pair.stl"
    path.write_bytes(b"")
    args = build_parser().parse_args(["design", "--part", str(path), "--multi-body"])
    cfg = _design_config_from_args(args)
    assert cfg.parts[0].allow_multiple_bodies is True
    args = build_parser().parse_args(["design", "case_study_1", "--multi-body"])
    assert all(p.allow_multiple_bodies for p in _design_config_from_args(args).parts)
    args = build_parser().parse_args(["design", "case_study_1"])
    assert not any(p.allow_multiple_bodies for p in _design_config_from_args(args).parts)


@pytest.mark.slow
def test_design_and_validate_keep_a_multi_body_part_together(tmp_path, capsys) -> None:
    from gafd.validate import folder_setups

    path = tmp_path / "pair.stl"
    _join(_box((12.0, 12.0, 12.0)), _box((12.0, 12.0, 12.0), (0.0, 18.0, 0.0))).export(path)
    out = tmp_path / "out"
    assert main(["design", "--part", str(path), "--part-material", "abs", "--quiet", "--out", str(out / "a")]) == 2
    assert "2 separate bodies" in capsys.readouterr().err
    assert main(["design", "--part", str(path), "--multi-body", "--part-material", "abs", "--quiet", "--out", str(out / "b")]) == 0
    rep = json.loads((out / "b" / "report.json").read_text())
    (part,) = rep["parts"]
    assert part["source"]["allow_multiple_bodies"] is True
    assert [n["kind"] for n in part["load_notes"]] == ["multiple_bodies"]
    mass = 2 * 1728.0 * MATS.material("abs").density_kg_mm3
    assert part["mass_kg"] == pytest.approx(mass)
    # gafd validate rebuilds the part from its source: still one part of two bodies
    (setup,) = folder_setups(out / "b").values()
    assert setup.part_mass_kg == pytest.approx(mass)


def test_same_part_in_stl_obj_3mf_glb_ranks_the_same(tmp_path, capsys) -> None:
    """One part exported to four formats gives the same `gafd rank` result (it did not: equally
    likely stable poses were ordered by float noise, which differs between formats)."""
    mesh = shapes.make_shape("rack_gear")
    results = {}
    for ext in ("stl", "obj", "3mf", "glb"):
        path = tmp_path / ext / f"rack.{ext}"
        path.parent.mkdir()
        mesh.export(path)
        out = tmp_path / f"{ext}.json"
        assert main(["rank", str(path), "--points", "150", "--top", "5", "--json", str(out)]) == 0
        printed = capsys.readouterr().out.splitlines()
        results[ext] = (json.loads(out.read_text()), [ln for ln in printed if " in " not in ln and not ln.startswith("wrote")])
    ref, ref_lines = results["3mf"]
    for ext, (data, lines) in results.items():
        assert lines == ref_lines, ext
        assert data["n_candidates"] == ref["n_candidates"] and data["n_feasible"] == ref["n_feasible"], ext
        assert data["removed"] == ref["removed"], ext
        assert [g["jaw"] for g in data["grasps"]] == [g["jaw"] for g in ref["grasps"]], ext
        np.testing.assert_allclose([g["contacts"] for g in data["grasps"]], [g["contacts"] for g in ref["grasps"]], atol=1e-3)
        np.testing.assert_allclose([g["epsilon"] for g in data["grasps"]], [g["epsilon"] for g in ref["grasps"]], rtol=1e-6)
        assert data["mass_kg"] == pytest.approx(ref["mass_kg"], rel=1e-6)


# ----------------------------------------------------------------------------- payload


def test_rank_over_the_payload_exits_0_with_the_reason(tmp_path, capsys) -> None:
    path = tmp_path / "heavy.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=30.0).export(path)  # steel: 0.88 kg > 0.5 kg
    out = tmp_path / "r.json"
    assert main(["rank", str(path), "--part-material", "steel", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "0 feasible" in printed and "heavier than the payload: 0.88" in printed and "> 0.5 kg" in printed
    data = json.loads(out.read_text())
    assert data["n_feasible"] == 0 and data["grasps"] == []
    assert "steel" in data["reasons"]["payload"] and YUMI.name in data["reasons"]["payload"]
    assert data["mass_kg"] > YUMI.payload_kg


def test_design_over_the_payload_is_infeasible_not_an_error(tmp_path, capsys) -> None:
    path = tmp_path / "heavy.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=30.0).export(path)
    out = tmp_path / "out"
    assert main(["design", "--part", str(path), "--part-material", "steel", "--quiet", "--out", str(out)]) == 0
    assert "designed nothing" in capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert rep["feasible"] is False
    (reason,) = rep["reasons"]
    assert reason.startswith("heavy: no feasible grasp set (heavier than the payload: 0.88")
    assert "> 0.5 kg" in reason and "steel" in reason


# ----------------------------------------------------------------------------- real parts


@pytest.mark.shared
def test_real_part_keeps_the_pose_trimesh_loses_to_a_sliver(workpiece_file) -> None:
    """pb_diff_stand.stl: trimesh's scalar solid angle is NaN on a 7e-6 mm2 sliver hull face and
    the NaN wipes out its whole basin, an 11 % likely pose. The vectorised model keeps it."""
    mesh = load_mesh(workpiece_file("pb_diff_stand.stl"))
    T, p = stable_poses(mesh)
    Tt, pt = _trimesh_poses(mesh)
    assert pt.sum() < 0.9 and len(pt) == len(p) - 1
    assert p.sum() == pytest.approx(1.0)
    lost = set(_pose_set(T, p)) - set(_pose_set(Tt, pt))
    (key,) = lost
    assert _pose_set(T, p)[key] == pytest.approx(1.0 - pt.sum(), abs=1e-9)
