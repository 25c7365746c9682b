"""Tests of gafd.workpiece: loading and validating part meshes, stable poses, mass, point clouds,
surface patches, and the real parts of ../shared/data/workpieces (units: mm, kg)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import extents_mm, manifest_params, workpiece
from scipy.spatial import cKDTree

from gafd.config import load_gripper, load_materials
from gafd.errors import WorkpieceError
from gafd.workpiece import (
    MESH_FORMATS,
    UNITS_TO_MM,
    Part,
    RepairWarning,
    UnitsWarning,
    clean_mesh,
    load_mesh,
    load_notes,
    load_part,
    make_part,
    point_cloud,
    stable_poses,
    surface_patches,
)

BOX_SIZE = (10.0, 20.0, 40.0)  # mm; largest face 20 x 40


@pytest.fixture(scope="module")
def materials():
    return load_materials()


def _box(size=BOX_SIZE, offset=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(size)
    m.apply_translation(offset)
    return m


def _ball(radius=20.0, subdivisions=3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def _quiet_load(path, **kw) -> trimesh.Trimesh:
    """load_mesh, failing on any warning (a valid mm part must load silently)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return load_mesh(path, **kw)


# --------------------------------------------------------------------------------------------
# formats


@pytest.mark.parametrize("shape", ["box", "icosphere"])
@pytest.mark.parametrize("suffix", MESH_FORMATS)
def test_load_each_format_roundtrip(tmp_path, suffix, shape):
    src = _box(offset=(3.0, -2.0, 5.0)) if shape == "box" else _ball(radius=15.0, subdivisions=2)
    path = tmp_path / f"part{suffix}"
    src.export(path)
    m = _quiet_load(path)
    assert isinstance(m, trimesh.Trimesh)
    assert m.is_volume
    assert m.volume == pytest.approx(src.volume, rel=1e-6)
    np.testing.assert_allclose(m.extents, src.extents, rtol=1e-6)


def test_mesh_formats_list_is_complete():
    assert set(MESH_FORMATS) >= {".stl", ".obj", ".ply", ".off", ".glb", ".gltf", ".3mf"}


def _box_step(size, unit="mm") -> str:
    """A minimal AP214 STEP file (B-rep) of an axis-aligned box with a corner at the origin.

    ``size`` is in the file's length unit, ``unit`` "mm" (SI_UNIT(.MILLI.,.METRE.)) or "m".
    """
    si = {"mm": "SI_UNIT(.MILLI.,.METRE.)", "m": "SI_UNIT($,.METRE.)"}[unit]
    lines: list[str] = []

    def ent(text: str) -> int:
        lines.append(f"#{len(lines) + 1}={text}")
        return len(lines)

    def pt(p) -> int:
        return ent("CARTESIAN_POINT('',(%s));" % ",".join(f"{float(c):.9f}" for c in p))

    def dr(d) -> int:
        return ent("DIRECTION('',(%s));" % ",".join(f"{float(c):.9f}" for c in d))

    sx, sy, sz = size
    corners = np.array([[x, y, z] for z in (0, sz) for y in (0, sy) for x in (0, sx)], float)
    vtx = [ent(f"VERTEX_POINT('',#{pt(c)});") for c in corners]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]  # CCW from outside
    edges: dict[tuple[int, int], int] = {}

    def edge(a: int, b: int) -> tuple[int, bool]:
        key = (min(a, b), max(a, b))
        if key not in edges:
            p, q = corners[key[0]], corners[key[1]]
            length = float(np.linalg.norm(q - p))
            vec = ent(f"VECTOR('',#{dr((q - p) / length)},{length:.9f});")
            line = ent(f"LINE('',#{pt(p)},#{vec});")
            edges[key] = ent(f"EDGE_CURVE('',#{vtx[key[0]]},#{vtx[key[1]]},#{line},.T.);")
        return edges[key], (a, b) == key

    faces = []
    for q in quads:
        oriented = []
        for i in range(4):
            e, same = edge(q[i], q[(i + 1) % 4])
            oriented.append(ent(f"ORIENTED_EDGE('',*,*,#{e},{'.T.' if same else '.F.'});"))
        loop = ent("EDGE_LOOP('',(%s));" % ",".join(f"#{o}" for o in oriented))
        bound = ent(f"FACE_OUTER_BOUND('',#{loop},.T.);")
        p0, p1, p3 = corners[q[0]], corners[q[1]], corners[q[3]]
        n = np.cross(p1 - p0, p3 - p0)
        axis = ent(f"AXIS2_PLACEMENT_3D('',#{pt(p0)},#{dr(n / np.linalg.norm(n))},#{dr((p1 - p0) / np.linalg.norm(p1 - p0))});")
        faces.append(ent(f"ADVANCED_FACE('',(#{bound}),#{ent(f'PLANE({chr(39)}{chr(39)},#{axis});')},.T.);"))
    shell = ent("CLOSED_SHELL('',(%s));" % ",".join(f"#{f}" for f in faces))
    solid = ent(f"MANIFOLD_SOLID_BREP('box',#{shell});")
    origin = ent(f"AXIS2_PLACEMENT_3D('',#{pt((0, 0, 0))},#{dr((0, 0, 1))},#{dr((1, 0, 0))});")
    lu = ent(f"(LENGTH_UNIT()NAMED_UNIT(*){si});")
    au = ent("(NAMED_UNIT(*)PLANE_ANGLE_UNIT()SI_UNIT($,.RADIAN.));")
    su = ent("(NAMED_UNIT(*)SI_UNIT($,.STERADIAN.)SOLID_ANGLE_UNIT());")
    unc = ent(f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),#{lu},'distance_accuracy_value','confusion accuracy');")
    ctx = ent(
        f"(GEOMETRIC_REPRESENTATION_CONTEXT(3)GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT((#{unc}))"
        f"GLOBAL_UNIT_ASSIGNED_CONTEXT((#{lu},#{au},#{su}))REPRESENTATION_CONTEXT('',''));"
    )
    rep = ent(f"ADVANCED_BREP_SHAPE_REPRESENTATION('',(#{origin},#{solid}),#{ctx});")
    app = ent("APPLICATION_CONTEXT('automotive design');")
    ent(f"APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,#{app});")
    prod = ent(f"PRODUCT('box','box','',(#{ent(f'PRODUCT_CONTEXT({chr(39)}{chr(39)},#{app},{chr(39)}mechanical{chr(39)});')}));")
    pdf = ent(f"PRODUCT_DEFINITION_FORMATION('','',#{prod});")
    pdc = ent(f"PRODUCT_DEFINITION_CONTEXT('part definition',#{app},'design');")
    pd = ent(f"PRODUCT_DEFINITION('design','',#{pdf},#{pdc});")
    ent(f"SHAPE_DEFINITION_REPRESENTATION(#{ent(f'PRODUCT_DEFINITION_SHAPE({chr(39)}{chr(39)},{chr(39)}{chr(39)},#{pd});')},#{rep});")
    header = (
        "ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION(('box'),'2;1');\n"
        "FILE_NAME('box.step','2024-01-01T00:00:00',(''),(''),'','','');\n"
        "FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));\nENDSEC;\nDATA;\n"
    )
    return header + "\n".join(lines) + "\nENDSEC;\nEND-ISO-10303-21;\n"


@pytest.mark.parametrize(("unit", "size", "suffix"), [("mm", (20.0, 30.0, 40.0), ".step"), ("m", (0.02, 0.03, 0.04), ".stp")])
def test_load_step_comes_out_in_mm(tmp_path, unit, size, suffix):
    pytest.importorskip("cascadio", reason="STEP needs the optional 'step' extra (cascadio)")
    path = tmp_path / f"box{suffix}"
    path.write_text(_box_step(size, unit))
    m = _quiet_load(path)
    assert m.is_volume
    np.testing.assert_allclose(np.sort(m.extents), [20.0, 30.0, 40.0], rtol=1e-5)
    assert m.volume == pytest.approx(24000.0, rel=1e-5)
    # a STEP file carries its own unit: the units argument does not rescale it
    np.testing.assert_allclose(load_mesh(path, units="m").extents, m.extents, rtol=1e-9)


# --------------------------------------------------------------------------------------------
# units


def test_units_metres_equal_mm(tmp_path):
    mm = _box()
    metres = mm.copy()
    metres.apply_scale(1e-3)
    mm.export(tmp_path / "mm.stl")
    metres.export(tmp_path / "m.stl")
    a = _quiet_load(tmp_path / "mm.stl")
    b = _quiet_load(tmp_path / "m.stl", units="m")
    np.testing.assert_allclose(b.bounds, a.bounds, rtol=1e-6, atol=1e-6)
    assert b.volume == pytest.approx(a.volume, rel=1e-6)


@pytest.mark.parametrize(("units", "factor"), [("inch", 25.4), ("in", 25.4), ("cm", 10.0), ("mm", 1.0), ("m", 1000.0)])
def test_units_factor(tmp_path, units, factor):
    assert UNITS_TO_MM[units] == factor
    src = _box((1.0, 2.0, 3.0)) if units != "m" else _box((0.01, 0.02, 0.03))
    src.export(tmp_path / "p.ply")
    m = _quiet_load(tmp_path / "p.ply", units=units)
    np.testing.assert_allclose(m.extents, src.extents * factor, rtol=1e-6)
    assert m.volume == pytest.approx(src.volume * factor**3, rel=1e-6)


def test_unknown_units_names_allowed(tmp_path):
    _box().export(tmp_path / "p.stl")
    with pytest.raises(WorkpieceError, match="unknown units 'furlong'") as e:
        load_mesh(tmp_path / "p.stl", units="furlong")
    allowed = [u.strip() for u in str(e.value).split("use one of:")[1].split(",")]
    assert set(allowed) >= {"mm", "m", "cm", "inch"}


def test_unknown_units_checked_before_file(tmp_path):
    with pytest.raises(WorkpieceError, match="unknown units"):
        load_mesh(tmp_path / "missing.stl", units="ft")


def test_metres_loaded_as_mm_warns(tmp_path):
    metres = _box()
    metres.apply_scale(1e-3)
    metres.export(tmp_path / "m.stl")
    with pytest.warns(UnitsWarning, match="units='m'"):
        m = load_mesh(tmp_path / "m.stl")
    assert m.extents.max() < 1.0


def test_huge_part_warns(tmp_path):
    _box((5000.0, 100.0, 100.0)).export(tmp_path / "big.stl")
    with pytest.warns(UnitsWarning, match="units"):
        load_mesh(tmp_path / "big.stl")


# --------------------------------------------------------------------------------------------
# textured OBJ: seams duplicate vertices


def _textured_box_obj(path: Path) -> trimesh.Trimesh:
    """Write a box OBJ whose 8 positions are shared but every face corner has its own vt."""
    box = _box()
    lines = ["# textured box: shared positions, per-corner texture coordinates"]
    lines += ["v %.6f %.6f %.6f" % tuple(v) for v in box.vertices]
    face_lines = []
    for i, f in enumerate(box.faces):
        for j in range(3):
            lines.append("vt %.5f %.5f" % ((3 * i + j) / 36.0, 0.1 + 0.4 * (j % 2)))
        face_lines.append("f " + " ".join(f"{f[j] + 1}/{3 * i + j + 1}" for j in range(3)))
    path.write_text("\n".join(lines + face_lines) + "\n")
    return box


def test_textured_obj_merges_to_closed_volume(tmp_path):
    box = _textured_box_obj(tmp_path / "tex.obj")
    raw = trimesh.load(tmp_path / "tex.obj", process=False, force="mesh")
    assert not raw.is_watertight, "the fixture must be open before merging (texture seams)"
    assert len(raw.vertices) > len(box.vertices)
    m = _quiet_load(tmp_path / "tex.obj")
    assert m.is_volume
    assert len(m.vertices) == 8
    assert m.volume == pytest.approx(box.volume, rel=1e-6)


def test_textured_sphere_obj_with_image_merges(tmp_path):
    from PIL import Image

    s = _ball(radius=10.0, subdivisions=2)
    s.unmerge_vertices()
    uv = np.random.default_rng(0).random((len(s.vertices), 2))
    s.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (4, 4), (200, 0, 0)))
    s.export(tmp_path / "tex.obj")
    assert not trimesh.load(tmp_path / "tex.obj", process=False, force="mesh").is_watertight
    m = _quiet_load(tmp_path / "tex.obj")
    assert m.is_volume
    assert m.volume == pytest.approx(_ball(radius=10.0, subdivisions=2).volume, rel=1e-6)


# --------------------------------------------------------------------------------------------
# invalid meshes and files


def test_open_mesh_rejected(tmp_path):
    b = _box()
    trimesh.Trimesh(b.vertices, b.faces[1:], process=False).export(tmp_path / "open.stl")
    with pytest.raises(WorkpieceError, match=r"hole|open") as e:
        load_mesh(tmp_path / "open.stl")
    assert "open.stl" in str(e.value)
    assert "3 open" in str(e.value)


def test_open_mesh_rejected_by_clean_mesh():
    b = _box()
    with pytest.raises(WorkpieceError, match="holes"):
        clean_mesh(trimesh.Trimesh(b.vertices, b.faces[2:], process=False), "two faces off")


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # trimesh: centre of mass of 0 volume
def test_zero_volume_rejected(tmp_path):
    b = _box()
    flat = trimesh.Trimesh(b.vertices * [1.0, 1.0, 0.0], b.faces, process=False)
    with pytest.raises(WorkpieceError, match="zero volume"):
        clean_mesh(flat, "flat")
    flat.export(tmp_path / "flat.stl")
    with pytest.raises(WorkpieceError, match=r"flat\.stl.*(zero volume|degenerate|not a closed)"):
        load_mesh(tmp_path / "flat.stl")


def test_nearly_flat_rejected():
    b = _box((1000.0, 1000.0, 1.0))
    thin = trimesh.Trimesh(b.vertices * [1.0, 1.0, 1e-7], b.faces, process=False)
    with pytest.raises(WorkpieceError, match="zero volume"):
        clean_mesh(thin, "thin")


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_vertex_rejected(bad):
    b = _box()
    v = b.vertices.copy()
    v[3, 1] = bad
    with pytest.raises(WorkpieceError, match="1 vertices have NaN or infinite"):
        clean_mesh(trimesh.Trimesh(v, b.faces, process=False), "nan")


def test_nan_vertex_in_file_rejected(tmp_path):
    b = _box()
    verts = ["v %r %r %r" % tuple(v) for v in b.vertices]
    verts[0] = "v nan 0.0 0.0"
    (tmp_path / "nan.obj").write_text("\n".join(verts + ["f %d %d %d" % tuple(f + 1) for f in b.faces]) + "\n")
    with pytest.raises(WorkpieceError, match="nan.obj"):
        load_mesh(tmp_path / "nan.obj")


def test_empty_mesh_rejected():
    with pytest.raises(WorkpieceError, match="empty"):
        clean_mesh(trimesh.Trimesh(), "nothing")


def test_empty_file_rejected(tmp_path):
    (tmp_path / "empty.stl").touch()
    with pytest.raises(WorkpieceError, match=r"empty\.stl: empty file"):
        load_mesh(tmp_path / "empty.stl")


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".off"])
def test_text_file_rejected(tmp_path, suffix):
    path = tmp_path / f"notes{suffix}"
    path.write_text("this is a shopping list, not a mesh\neggs\nflour\n" * 20)
    with pytest.raises(WorkpieceError, match=f"notes{suffix}"):
        load_mesh(path)


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".glb", ".3mf"])
def test_png_renamed_rejected(tmp_path, suffix):
    from PIL import Image

    Image.new("RGB", (32, 32), (10, 20, 30)).save(tmp_path / "picture.png")
    path = tmp_path / f"picture{suffix}"
    path.write_bytes((tmp_path / "picture.png").read_bytes())
    with pytest.raises(WorkpieceError, match=f"picture{suffix}"):
        load_mesh(path)


def test_missing_file_rejected(tmp_path):
    with pytest.raises(WorkpieceError, match="no such file"):
        load_mesh(tmp_path / "nowhere.stl")


def test_folder_rejected(tmp_path):
    (tmp_path / "dir.stl").mkdir()
    with pytest.raises(WorkpieceError, match="folder"):
        load_mesh(tmp_path / "dir.stl")


@pytest.mark.parametrize("suffix", [".dxf", ".png", ".txt", ""])
def test_unsupported_suffix_rejected(tmp_path, suffix):
    path = tmp_path / f"part{suffix}"
    path.write_text("0\nSECTION\n")
    with pytest.raises(WorkpieceError, match="unsupported file type") as e:
        load_mesh(path)
    assert ".stl" in str(e.value) and ".step" in str(e.value)


def test_inward_normals_flipped_with_warning(tmp_path):
    b = _box()
    inside_out = trimesh.Trimesh(b.vertices, b.faces[:, ::-1], process=False)
    assert inside_out.volume < 0
    with pytest.warns(UserWarning, match="flipped"):
        m = clean_mesh(inside_out, "inside-out")
    assert m.volume == pytest.approx(b.volume)
    assert m.is_volume
    # outward: each face normal points away from the centre
    assert (np.einsum("ij,ij->i", m.face_normals, m.triangles_center - m.center_mass) > 0).all()
    inside_out.export(tmp_path / "inv.stl")
    with pytest.warns(UserWarning, match="flipped"):
        assert load_mesh(tmp_path / "inv.stl").volume > 0


def test_inconsistent_winding_fixed_with_warning():
    b = _box()
    f = b.faces.copy()
    f[0] = f[0][::-1]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = clean_mesh(trimesh.Trimesh(b.vertices, f, process=False), "one face flipped")
    assert any("winding was made consistent" in str(w.message) for w in caught)
    assert m.is_volume and m.volume == pytest.approx(b.volume)


def test_zero_area_sliver_that_closes_the_surface_is_kept():
    """A zero-area face with three distinct collinear vertices (as in CAD exports) can be what
    pairs the edges: dropping it would open a closed part (pb_diff_stand.stl)."""
    # a tetrahedron whose edge 0-1 has a midpoint vertex 4 used only on one side: the other side
    # closes through a sliver (0, 4, 1)
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [5, 0, 0]], float)
    f = np.array([[0, 2, 1], [0, 4, 3], [4, 1, 3], [1, 2, 3], [0, 3, 2], [0, 1, 4]])
    raw = trimesh.Trimesh(v, f, process=False)
    assert raw.is_watertight and (raw.area_faces == 0).sum() == 1
    m = clean_mesh(raw, "sliver")
    assert m.is_volume
    assert m.volume == pytest.approx(1000.0 / 6.0)


def test_clean_mesh_merges_duplicate_vertices_and_faces():
    b = _box()
    b.unmerge_vertices()
    dup = trimesh.Trimesh(b.vertices, np.vstack([b.faces, b.faces[:2]]), process=False)
    m = clean_mesh(dup, "dup")
    assert len(m.vertices) == 8 and len(m.faces) == 12
    assert m.is_volume


# --------------------------------------------------------------------------------------------
# stable poses, mass, payload


def test_box_stable_poses():
    box = _box(offset=(100.0, -50.0, 7.0))
    T, p = stable_poses(box)
    assert T.shape == (len(p), 4, 4) and len(p) >= 3
    assert (np.diff(p) <= 1e-12).all(), "most likely first"
    assert p.sum() == pytest.approx(1.0, abs=1e-6)
    heights = []
    for t in T:
        np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-9)
        m = box.copy()
        m.apply_transform(t)
        assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
        np.testing.assert_allclose(m.center_mass[:2], 0.0, atol=1e-6)
        assert m.center_mass[2] > 0
        heights.append(m.extents[2])
    # resting on the largest face (20 x 40) is the most likely pose: the part is 10 mm tall
    assert heights[0] == pytest.approx(min(BOX_SIZE), abs=1e-6)
    assert heights[-1] == pytest.approx(max(BOX_SIZE), abs=1e-6)


def test_stable_poses_are_deterministic():
    box = _box()
    a, pa = stable_poses(box)
    b, pb = stable_poses(box.copy())
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pa, pb)


def test_make_part_pose_index(materials):
    box = _box(offset=(100.0, -50.0, 7.0))
    T, _ = stable_poses(box)
    for i in range(len(T)):
        part = make_part(box, name="box", material="aluminium", materials=materials, pose=i)
        assert isinstance(part, Part) and part.pose_index == i
        np.testing.assert_allclose(part.pose, T[i])
        assert part.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
        np.testing.assert_allclose(part.center_mass[:2], 0.0, atol=1e-6)
        assert part.center_mass[2] > 0
        assert part.mesh.is_volume
    first = make_part(box, name="box", material="aluminium", materials=materials)
    assert first.pose_index == 0 and first.height_mm == pytest.approx(10.0)
    # the source mesh is not moved
    np.testing.assert_allclose(box.bounds[0], [95.0, -60.0, -13.0])


@pytest.mark.parametrize("pose", [-1, 6, 99])
def test_pose_index_out_of_range(materials, pose):
    with pytest.raises(WorkpieceError, match=r"pose .* out of range.*6 stable poses"):
        make_part(_box(), name="box", material="aluminium", materials=materials, pose=pose)


def test_explicit_pose(materials):
    box = _box(offset=(3.0, 4.0, 5.0))
    R = trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])
    R[:3, 3] = [10.0, 20.0, 30.0]
    part = make_part(box, name="box", material="aluminium", materials=materials, pose=R)
    assert part.pose_index is None
    # rotated 90 degrees about x: the 40 mm side lies along y, the 20 mm side is the height
    np.testing.assert_allclose(part.mesh.extents, [10.0, 40.0, 20.0], atol=1e-9)
    assert part.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(part.center_mass[:2], 0.0, atol=1e-9)
    # the recorded pose maps the source mesh onto the posed mesh
    moved = box.copy()
    moved.apply_transform(part.pose)
    np.testing.assert_allclose(moved.vertices, part.mesh.vertices, atol=1e-9)


@pytest.mark.parametrize(
    "pose",
    [np.eye(3), np.diag([2.0, 1.0, 1.0, 1.0]), np.diag([-1.0, 1.0, 1.0, 1.0]), np.ones((4, 4))],
    ids=["3x3", "scale", "mirror", "ones"],
)
def test_explicit_pose_must_be_rigid(materials, pose):
    with pytest.raises(WorkpieceError, match="4x4 rigid"):
        make_part(_box(), name="box", material="aluminium", materials=materials, pose=pose)


def test_mass_is_volume_times_density(materials):
    ball = _ball(radius=20.0, subdivisions=4)
    part = make_part(ball, name="ball", material="aluminium", materials=materials, pose=np.eye(4))
    assert part.mass_kg == pytest.approx(part.mesh.volume * 2700e-9, rel=1e-12)
    assert part.mass_kg == pytest.approx(4.0 / 3.0 * math.pi * 20.0**3 * 2700e-9, rel=0.01)
    assert part.mass_kg == pytest.approx(0.0905, rel=0.01)
    steel = make_part(ball, name="ball", material="steel", materials=materials, pose=np.eye(4))
    assert steel.mass_kg / part.mass_kg == pytest.approx(7850.0 / 2700.0)


def test_payload_is_a_reason_not_an_error(materials):
    """A part over the gripper's payload is a design that cannot be made (issue #11): the part is
    made, and the grasp stage reports no feasible grasp with a reason naming mass and payload."""
    from gafd.grasp import rank_grasps

    gripper = load_gripper("yumi_smart_gripper")
    heavy = _ball(radius=30.0, subdivisions=3)  # steel, ~0.88 kg > 0.5 kg
    part = make_part(heavy, name="heavy_ball", material="steel", materials=materials, pose=np.eye(4))
    assert part.mass_kg > gripper.payload_kg
    res = rank_grasps(part, gripper, materials)
    assert res.n_feasible == 0 and res.grasps == []
    msg = res.reasons["payload"]
    assert gripper.name in msg and f"{gripper.payload_kg:g} kg" in msg and "payload" in msg
    assert f"{part.mass_kg:.3f} kg" in msg and "steel" in msg
    light = make_part(heavy, name="light", material="pla", materials=materials, pose=np.eye(4))
    assert light.mass_kg < gripper.payload_kg
    assert "payload" not in rank_grasps(light, gripper, materials, n_points=60).reasons


def test_unknown_part_material(materials):
    from gafd.errors import ConfigError

    with pytest.raises(ConfigError, match="unobtainium"):
        make_part(_box(), name="box", material="unobtainium", materials=materials)


def test_load_part(tmp_path, materials):
    _box().export(tmp_path / "block.stl")
    part = load_part(tmp_path / "block.stl", materials=materials)
    assert part.name == "block" and part.source == str(tmp_path / "block.stl")
    assert part.material == "aluminium" and part.pose_index == 0
    assert part.height_mm == pytest.approx(10.0)
    assert part.r_max == pytest.approx(math.sqrt(5.0**2 + 10.0**2 + 20.0**2))
    other = load_part(tmp_path / "block.stl", materials=materials, material="pla", name="b2", pose=4)
    assert other.name == "b2" and other.height_mm == pytest.approx(40.0)
    assert other.content_hash != part.content_hash


def test_content_hash_depends_on_geometry_and_material(materials):
    a = make_part(_box(), name="a", material="aluminium", materials=materials)
    b = make_part(_box(), name="b", material="aluminium", materials=materials)
    c = make_part(_box(), name="c", material="steel", materials=materials)
    d = make_part(_box((10.0, 20.0, 41.0)), name="d", material="aluminium", materials=materials)
    assert a.content_hash == b.content_hash
    assert len({a.content_hash, c.content_hash, d.content_hash}) == 3


# --------------------------------------------------------------------------------------------
# point cloud


@pytest.fixture(scope="module")
def ball_part(materials):
    return make_part(_ball(radius=20.0, subdivisions=3), name="ball", material="aluminium", materials=materials, pose=np.eye(4))


def test_point_cloud_on_surface_above_min_height(ball_part):
    pc = point_cloud(ball_part, 200, min_height_mm=8.0, seed=1)
    assert pc.points.shape == (200, 3) and pc.normals.shape == (200, 3)
    assert pc.faces.shape == (200,) and pc.patches.shape == (200,)
    _, dist, _ = trimesh.proximity.closest_point(ball_part.mesh, pc.points)
    assert dist.max() < 1e-6
    assert pc.points[:, 2].min() >= 8.0
    assert len(np.unique(pc.points, axis=0)) == 200
    # the points lie on the faces they report
    np.testing.assert_allclose(pc.normals, ball_part.mesh.face_normals[pc.faces])


def test_point_cloud_normals_outward(ball_part):
    pc = point_cloud(ball_part, 150, min_height_mm=2.0, seed=0)
    np.testing.assert_allclose(np.linalg.norm(pc.normals, axis=1), 1.0, atol=1e-9)
    radial = pc.points - ball_part.center_mass
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", pc.normals, radial)
    assert cos.min() > 0.9
    np.testing.assert_allclose(pc.inward_normals, -pc.normals)


def test_point_cloud_is_even(ball_part):
    n = 200
    pc = point_cloud(ball_part, n, min_height_mm=2.0, seed=3)
    d_even = cKDTree(pc.points).query(pc.points, k=2)[0][:, 1].min()
    random_pts, _ = trimesh.sample.sample_surface(ball_part.mesh, n, seed=3)
    d_random = cKDTree(random_pts).query(random_pts, k=2)[0][:, 1].min()
    assert d_even > 5.0 * d_random
    # close to the spacing of a regular arrangement on the sampled area
    area = ball_part.mesh.area * (1.0 - 2.0 / 40.0)
    assert d_even > 0.5 * math.sqrt(area / n)


def test_point_cloud_deterministic_per_seed(ball_part):
    a = point_cloud(ball_part, 80, min_height_mm=2.0, seed=7)
    b = point_cloud(ball_part, 80, min_height_mm=2.0, seed=7)
    c = point_cloud(ball_part, 80, min_height_mm=2.0, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.normals, b.normals)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert not np.allclose(a.points, c.points)
    g = point_cloud(ball_part, 80, min_height_mm=2.0, seed=np.random.default_rng(7))
    np.testing.assert_array_equal(g.points, a.points)


def test_point_cloud_box_leaves_out_the_table_face(materials):
    part = make_part(_box(), name="box", material="aluminium", materials=materials)
    pc = point_cloud(part, 120, min_height_mm=2.0, seed=0)
    assert pc.points[:, 2].min() >= 2.0
    assert (pc.normals[:, 2] > -0.5).all(), "no point on the face resting on the table"
    _, dist, _ = trimesh.proximity.closest_point(part.mesh, pc.points)
    assert dist.max() < 1e-6
    assert set(np.unique(pc.patches)) <= set(range(6))
    assert len(np.unique(pc.patches)) == 5  # four sides and the top


def test_point_cloud_errors(ball_part):
    with pytest.raises(WorkpieceError, match="no surface above"):
        point_cloud(ball_part, 50, min_height_mm=100.0)
    with pytest.raises(ValueError, match="n_points"):
        point_cloud(ball_part, 1, min_height_mm=2.0)


# --------------------------------------------------------------------------------------------
# surface patches


def test_box_has_six_patches():
    box = _box()
    labels = surface_patches(box)
    assert labels.shape == (len(box.faces),)
    assert len(np.unique(labels)) == 6
    for lab in range(6):
        normals = box.face_normals[labels == lab]
        np.testing.assert_allclose(normals, normals[:1].repeat(len(normals), axis=0), atol=1e-12)


def test_cylinder_has_three_patches():
    cyl = trimesh.creation.cylinder(radius=10.0, height=30.0, sections=32)
    labels = surface_patches(cyl)
    assert len(np.unique(labels)) == 3
    # labels by decreasing area: the side (2 pi r h) first
    area = np.bincount(labels, weights=cyl.area_faces)
    assert (np.diff(area) <= 1e-9).all()
    assert area[0] == pytest.approx(cyl.area_faces[np.abs(cyl.face_normals[:, 2]) < 0.5].sum())


def test_patch_angle_threshold():
    cyl = trimesh.creation.cylinder(radius=10.0, height=30.0, sections=32)  # 11.25 degrees a facet
    assert len(np.unique(surface_patches(cyl, angle_deg=5.0))) == 34


# --------------------------------------------------------------------------------------------
# real parts (../shared/data/workpieces, made by others)


@pytest.mark.shared
def test_manifest_lists_existing_files(manifest_rows):
    assert manifest_rows, "MANIFEST.tsv has no rows"
    for row in manifest_rows:
        assert workpiece(row["file"]).stat().st_size > 0
        assert row["unit_in_file"] in UNITS_TO_MM
        assert UNITS_TO_MM[row["unit_in_file"]] == pytest.approx(float(row["scale_to_mm"]))


@pytest.mark.shared
@pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt:RuntimeWarning")  # trimesh.poses, sliver hull faces
@pytest.mark.parametrize("row", manifest_params())
def test_real_part(row, materials):
    if row is None:
        workpiece("MANIFEST.tsv")  # skips: no shared folder
    path = workpiece(row["file"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnitsWarning)
        warnings.simplefilter("error", RepairWarning)  # no real part needs a repair (one body each)
        mesh = load_mesh(path, units=row["unit_in_file"])
    assert load_notes(mesh) == []
    assert mesh.is_volume
    np.testing.assert_allclose(mesh.extents, extents_mm(row), rtol=0.01)
    _, p = stable_poses(mesh)
    assert p.sum() == pytest.approx(1.0, abs=1e-9) and (p > 0).all()
    assert mesh.volume / 1000.0 == pytest.approx(float(row["volume_cm3"]), rel=0.02)
    part = make_part(mesh, name=path.stem, material="pla", materials=materials, pose=0)
    assert part.pose_index == 0
    assert part.mesh.is_volume
    assert part.mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(part.center_mass[:2], 0.0, atol=1e-6)
    assert 0 < part.center_mass[2] < part.height_mm
    assert part.mass_kg == pytest.approx(mesh.volume * 1240e-9, rel=1e-9)
