"""Tests of gafd.shapes: parametric part meshes and procedural part families (units: mm)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gafd.errors import ConfigError
from gafd.shapes import (
    CIRCLE_SEGMENTS,
    FAMILIES,
    MIN_WALL_MM,
    SHAPES,
    SPLITS,
    describe_params,
    make_shape,
    part_width,
    primary_value,
    rack_max_teeth,
    sample_shape_params,
    split_of,
)

AXIAL = {"ball", "cylinder", "spur_gear", "hex_nut", "stepped_shaft", "ring", "flanged_bushing"}  # centred on their axis
FAST = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _poly_area(r: float, n: int = CIRCLE_SEGMENTS) -> float:
    """Area of the regular n-gon inscribed in a circle of radius r (mm^2)."""
    return 0.5 * n * r * r * math.sin(2 * math.pi / n)


def _check_solid(mesh: trimesh.Trimesh, axis_centred: bool = False) -> None:
    """A closed volume, outward normals, bottom on z = 0, centred in x and y.

    Centred: the bounding box, or for a part with rotational symmetry (``axis_centred``) its
    centroid (which lies on the axis).
    """
    assert isinstance(mesh, trimesh.Trimesh)
    assert mesh.is_volume
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    lo, hi = mesh.bounds
    size = float(np.max(hi - lo))
    assert abs(lo[2]) <= 1e-9 * max(size, 1.0)
    if axis_centred:
        assert np.all(np.abs(mesh.centroid[:2]) <= 1e-6 * max(size, 1.0))
    else:
        assert abs(lo[0] + hi[0]) <= 1e-9 * max(size, 1.0)
        assert abs(lo[1] + hi[1]) <= 1e-9 * max(size, 1.0)
    # outward normals: the face normals point away from the centroid on average
    c = mesh.centroid
    assert np.sum(np.einsum("ij,ij->i", mesh.triangles_center - c, mesh.face_normals) * mesh.area_faces) > 0


def _rack_top_profile(mesh: trimesh.Trimesh, xs: np.ndarray) -> np.ndarray:
    """Highest z of the mesh's section by the plane y = 0 above each x (mm)."""
    seg = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 1, 0], plane_origin=[0, 0, 0])
    x0, x1 = seg[:, 0, 0], seg[:, 1, 0]
    z0, z1 = seg[:, 0, 2], seg[:, 1, 2]
    a, b = np.minimum(x0, x1), np.maximum(x0, x1)
    inside = (xs[:, None] >= a[None] - 1e-9) & (xs[:, None] <= b[None] + 1e-9) & ((b - a) > 1e-9)[None]
    t = np.where((b - a) > 1e-9, (xs[:, None] - x0[None]) / np.where(x1 == x0, 1.0, x1 - x0)[None], 0.0)
    z = np.where(inside, z0[None] + t * (z1 - z0)[None], -np.inf)
    return z.max(axis=1)


def _count_rack_teeth(mesh: trimesh.Trimesh, tip_z: float) -> int:
    lo, hi = mesh.bounds
    xs = np.linspace(lo[0] + 1e-6, hi[0] - 1e-6, 4001)
    top = _rack_top_profile(mesh, xs) >= tip_z - 1e-6
    return int(np.count_nonzero(top[1:] & ~top[:-1]) + top[0])


def _count_gear_teeth(mesh: trimesh.Trimesh, ra: float) -> int:
    v = mesh.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    ang = np.sort(np.arctan2(v[r > ra - 1e-6, 1], v[r > ra - 1e-6, 0]))
    gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * math.pi]]))
    # within one tip land the gaps are < half a pitch angle, between two teeth they are larger
    # within a tip land the angular gaps are below half a pitch angle, between two teeth above;
    # the pitch angle is unknown to the counter, so split at the mean of the smallest and largest
    return int(np.count_nonzero(gaps > 0.5 * (gaps.min() + gaps.max())))


# --------------------------------------------------------------------------------------------
# defaults
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_default_is_centred_volume(kind: str) -> None:
    mesh = make_shape(kind)
    _check_solid(mesh, axis_centred=kind in AXIAL)


def test_default_volumes_match_analytic() -> None:
    assert make_shape("ball").volume == pytest.approx(4 / 3 * math.pi * 20**3, rel=0.02)
    assert make_shape("ball").faces.shape[0] in range(1000, 2001)
    assert make_shape("cylinder").volume == pytest.approx(math.pi * 15**2 * 40, rel=0.02)
    assert make_shape("box").volume == pytest.approx(30 * 20 * 10, rel=1e-6)
    hexa = math.sqrt(3) / 2 * 13**2
    assert make_shape("hex_nut").volume == pytest.approx((hexa - math.pi * 4**2) * 6.5, rel=0.02)
    shaft = math.pi * (10**2 * 15 + 7**2 * 20 + 5**2 * 10)
    assert make_shape("stepped_shaft").volume == pytest.approx(shaft, rel=0.02)
    assert make_shape("l_bracket").volume == pytest.approx((30 * 4 + 21 * 4) * 40, rel=1e-6)


def test_default_rack_fits_stroke_and_has_seven_teeth() -> None:
    mesh = make_shape("rack_gear")
    ext = mesh.extents
    assert ext[0] == pytest.approx(48) and ext[1] == pytest.approx(12)
    assert ext[2] == pytest.approx(14 + 2.25 * 2)
    assert min(ext[:2]) <= 50 and max(ext[:2]) <= 50
    assert mesh.metadata["n_teeth"] == 7
    assert _count_rack_teeth(mesh, 14 + 4.5) == 7
    # tip land wide enough to print
    assert math.pi * 2 / 2 - 2 * 2 * math.tan(math.radians(20)) > 1.0


def test_default_spur_gear_diameter_and_teeth() -> None:
    mesh = make_shape("spur_gear")
    r = np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1])
    assert 2 * r.max() == pytest.approx(2.0 * 18, rel=0.02)
    assert 2 * r.min() == pytest.approx(6.0, rel=0.02)  # the bore
    assert _count_gear_teeth(mesh, 18.0) == 16
    assert mesh.extents[2] == pytest.approx(10.0)


# --------------------------------------------------------------------------------------------
# hypothesis-drawn parameters
# --------------------------------------------------------------------------------------------
pos = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)  # noqa: E731


@FAST
@given(d=pos(1, 200))
def test_ball(d: float) -> None:
    m = make_shape("ball", diameter=d)
    _check_solid(m)
    assert m.volume == pytest.approx(math.pi / 6 * d**3, rel=0.02)
    assert m.extents == pytest.approx([d, d, d], rel=1e-6)


@FAST
@given(d=pos(0.5, 200), h=pos(0.5, 200), n=st.integers(32, 128))
def test_cylinder(d: float, h: float, n: int) -> None:
    m = make_shape("cylinder", diameter=d, height=h, sections=n)
    _check_solid(m)
    assert m.volume == pytest.approx(math.pi / 4 * d * d * h, rel=0.02)
    assert m.volume == pytest.approx(_poly_area(d / 2, n) * h, rel=1e-6)
    assert m.extents[2] == pytest.approx(h)


@FAST
@given(x=pos(0.5, 200), y=pos(0.5, 200), z=pos(0.5, 200))
def test_box(x: float, y: float, z: float) -> None:
    m = make_shape("box", size_x=x, size_y=y, size_z=z)
    _check_solid(m)
    assert m.volume == pytest.approx(x * y * z, rel=1e-6)


@st.composite
def rack_params(draw: st.DrawFn) -> dict:
    module = draw(pos(0.5, 4))
    pa = draw(pos(14.5, 25))
    p = math.pi * module
    root_half = p / 4 + 1.25 * module * math.tan(math.radians(pa))
    length = draw(pos(2 * root_half + 0.01, 150))
    fit = rack_max_teeth(length, module, pa)
    n = draw(st.one_of(st.none(), st.integers(1, fit)))
    return dict(
        length=length,
        face_width=draw(pos(1, 60)),
        base_height=draw(pos(1, 30)),
        module=module,
        pressure_angle_deg=pa,
        n_teeth=n,
    )


@FAST
@given(prm=rack_params())
def test_rack(prm: dict) -> None:
    m = make_shape("rack_gear", **prm)
    _check_solid(m)
    L, w, hb, mod = prm["length"], prm["face_width"], prm["base_height"], prm["module"]
    n = prm["n_teeth"] or rack_max_teeth(L, mod, prm["pressure_angle_deg"])
    assert m.metadata["n_teeth"] == n
    base = L * w * hb
    assert base < m.volume < L * w * (hb + 2.25 * mod)
    # exact: base + n trapezoids of mean width p/2 + 0.25 m tan(alpha) and depth 2.25 m
    t = math.tan(math.radians(prm["pressure_angle_deg"]))
    exact = base + n * (math.pi * mod / 2 + 0.25 * mod * t) * 2.25 * mod * w
    assert m.volume == pytest.approx(exact, rel=1e-6)
    assert m.extents == pytest.approx([L, w, hb + 2.25 * mod], rel=1e-6)
    assert _count_rack_teeth(m, hb + 2.25 * mod) == n


@st.composite
def spur_params(draw: st.DrawFn) -> dict:
    module = draw(pos(0.5, 4))
    n = draw(st.integers(8, 60))
    max_bore = module * (n - 2.5) - 2 * module
    bore = draw(st.one_of(st.just(0.0), pos(0.5, 0.98 * max_bore)))
    return dict(module=module, n_teeth=n, thickness=draw(pos(1, 30)), bore=bore,
                pressure_angle_deg=draw(pos(14.5, 25)))


@FAST
@given(prm=spur_params())
def test_spur_gear(prm: dict) -> None:
    m = make_shape("spur_gear", **prm)
    _check_solid(m, axis_centred=True)
    mod, n, t, b = prm["module"], prm["n_teeth"], prm["thickness"], prm["bore"]
    ra, rf = mod * (n + 2) / 2, mod * (n - 2.5) / 2
    r = np.hypot(m.vertices[:, 0], m.vertices[:, 1])
    assert 2 * r.max() == pytest.approx(mod * (n + 2), rel=0.02)
    hole = _poly_area(b / 2) if b > 0 else 0.0
    assert (math.pi * rf**2 - hole) * t < m.volume < (math.pi * ra**2 - hole) * t
    assert _count_gear_teeth(m, ra) == n
    assert m.extents[2] == pytest.approx(t)


@st.composite
def nut_params(draw: st.DrawFn) -> dict:
    s = draw(pos(3, 80))
    return dict(across_flats=s, thickness=draw(pos(0.5, 50)),
                bore=draw(st.one_of(st.just(0.0), pos(0.1, s - 2 * MIN_WALL_MM - 0.01))))


@FAST
@given(prm=nut_params())
def test_hex_nut(prm: dict) -> None:
    m = make_shape("hex_nut", **prm)
    _check_solid(m)
    s, t, b = prm["across_flats"], prm["thickness"], prm["bore"]
    hole = _poly_area(b / 2) if b > 0 else 0.0
    assert m.volume == pytest.approx((math.sqrt(3) / 2 * s * s - hole) * t, rel=1e-6)
    if b < 0.8 * s:
        assert m.volume == pytest.approx((math.sqrt(3) / 2 * s * s - math.pi * b * b / 4) * t, rel=0.02)
    assert m.extents[1] == pytest.approx(s)


@st.composite
def bracket_params(draw: st.DrawFn) -> dict:
    t = draw(pos(0.5, 10))
    return dict(length=draw(pos(1, 100)), width=draw(pos(t * 1.01 + 0.01, 100)),
                height=draw(pos(t * 1.01 + 0.01, 100)), thickness=t)


@FAST
@given(prm=bracket_params())
def test_l_bracket(prm: dict) -> None:
    m = make_shape("l_bracket", **prm)
    _check_solid(m)
    L, w, h, t = prm["length"], prm["width"], prm["height"], prm["thickness"]
    assert m.volume == pytest.approx((w * t + (h - t) * t) * L, rel=1e-6)
    assert m.extents == pytest.approx([w, L, h], rel=1e-6)


@st.composite
def shaft_params(draw: st.DrawFn) -> dict:
    k = draw(st.integers(1, 6))
    return dict(diameters=draw(st.lists(pos(1, 80), min_size=k, max_size=k)),
                lengths=draw(st.lists(pos(0.5, 60), min_size=k, max_size=k)))


@FAST
@given(prm=shaft_params())
def test_stepped_shaft(prm: dict) -> None:
    m = make_shape("stepped_shaft", **prm)
    _check_solid(m)
    d, ls = np.array(prm["diameters"]), np.array(prm["lengths"])
    assert m.volume == pytest.approx(float(np.sum(math.pi / 4 * d * d * ls)), rel=0.02)
    assert m.extents[2] == pytest.approx(float(ls.sum()))
    assert m.extents[0] == pytest.approx(float(d.max()))


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------
BAD = [
    ("ball", {"diameter": 0}, "diameter=0"),
    ("ball", {"diameter": -3.0}, "diameter=-3.0"),
    ("ball", {"diameter": "big"}, "diameter='big'"),
    ("ball", {"diameter": True}, "diameter=True"),
    ("ball", {"radius": 3}, "radius=3"),
    ("cylinder", {"height": 0.0}, "height=0.0"),
    ("cylinder", {"sections": 3}, "sections=3"),
    ("box", {"size_z": -1}, "size_z=-1"),
    ("hex_nut", {"across_flats": 10, "bore": 10}, "bore=10"),
    ("hex_nut", {"across_flats": 10, "bore": 12}, "bore=12"),
    ("hex_nut", {"bore": -1}, "bore=-1"),
    ("l_bracket", {"width": 5, "thickness": 5}, "thickness=5"),
    ("l_bracket", {"height": 3, "thickness": 4}, "thickness=4"),
    ("rack_gear", {"length": 4}, "length=4"),
    ("rack_gear", {"n_teeth": 50}, "n_teeth=50"),
    ("rack_gear", {"n_teeth": 0}, "n_teeth=0"),
    ("rack_gear", {"module": 0}, "module=0"),
    ("rack_gear", {"pressure_angle_deg": 45}, "pressure_angle_deg=45"),
    ("spur_gear", {"bore": 40}, "bore=40"),
    ("spur_gear", {"n_teeth": 3}, "n_teeth=3"),
    ("spur_gear", {"n_teeth": 16.5}, "n_teeth=16.5"),
    ("spur_gear", {"module": float("nan")}, "module=nan"),
    ("stepped_shaft", {"diameters": [10, 5], "lengths": [3]}, "lengths"),
    ("stepped_shaft", {"diameters": [10, -5], "lengths": [3, 4]}, "diameters[1]=-5"),
    ("stepped_shaft", {"diameters": [], "lengths": []}, "diameters=[]"),
]


@pytest.mark.parametrize(("kind", "params", "needle"), BAD)
def test_bad_parameters_raise_config_error(kind: str, params: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        make_shape(kind, **params)
    assert needle in str(err.value)


def test_unknown_kind_lists_known_kinds() -> None:
    with pytest.raises(ConfigError) as err:
        make_shape("gearbox")
    msg = str(err.value)
    assert "gearbox" in msg
    assert all(k in msg for k in SHAPES)


def test_rack_length_for_exact_teeth_count() -> None:
    p = math.pi * 2.0
    root_w = p / 2 + 2.5 * 2.0 * math.tan(math.radians(20))
    assert rack_max_teeth(4 * p + root_w, 2.0) == 5
    assert rack_max_teeth(4 * p + root_w - 0.01, 2.0) == 4
    _check_solid(make_shape("rack_gear", length=4 * p + root_w, n_teeth=5))


# --------------------------------------------------------------------------------------------
# procedural families
# --------------------------------------------------------------------------------------------
def test_registry_and_families_cover_the_same_kinds() -> None:
    assert set(FAMILIES) == set(SHAPES)
    for kind, space in FAMILIES.items():
        assert space.kind == kind
        assert space.primary in space.ranges


@pytest.mark.parametrize("kind", sorted(FAMILIES))
def test_splits_are_disjoint_and_fit_the_stroke(kind: str) -> None:
    max_w = 50.0
    primaries: dict[str, set[float]] = {}
    for i, split in enumerate(SPLITS):
        rng = np.random.default_rng(100 + i)
        draws = [sample_shape_params(kind, rng, split, max_w) for _ in range(300)]
        primaries[split] = {primary_value(kind, p) for p in draws}
        assert all(part_width(kind, p) <= max_w for p in draws)
        assert all(split_of(kind, p) == split for p in draws)
        for p in draws[:4]:  # the built parts agree with the width formula
            mesh = make_shape(kind, **p)
            _check_solid(mesh, axis_centred=kind in AXIAL)
            width = min(mesh.extents[:2])
            assert width <= max_w + 1e-9
            # part_width is exact, or (a gear's tips) an upper bound within the tooth depth
            assert 0.9 * part_width(kind, p) <= width <= part_width(kind, p) * (1 + 1e-9)
    assert not primaries["train"] & primaries["test"]
    assert not primaries["train"] & primaries["validation"]
    assert not primaries["validation"] & primaries["test"]
    assert len(primaries["train"]) > 1


@pytest.mark.parametrize("kind", sorted(FAMILIES))
def test_sampling_is_deterministic(kind: str) -> None:
    a = [sample_shape_params(kind, np.random.default_rng(7), "train", 40.0) for _ in range(3)]
    rng1, rng2 = np.random.default_rng(11), np.random.default_rng(11)
    s1 = [sample_shape_params(kind, rng1, "test", 40.0) for _ in range(20)]
    s2 = [sample_shape_params(kind, rng2, "test", 40.0) for _ in range(20)]
    assert a[0] == a[1] == a[2]
    assert s1 == s2
    assert sample_shape_params(kind, 5, "validation", 40.0) == sample_shape_params(kind, 5, "validation", 40.0)


def test_sampling_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="split"):
        sample_shape_params("ball", rng, "dev", 50.0)
    with pytest.raises(ConfigError, match="max_width_mm"):
        sample_shape_params("ball", rng, "train", 2.0)
    with pytest.raises(ConfigError, match="max_width_mm"):
        sample_shape_params("ball", rng, "train", -1.0)
    with pytest.raises(ConfigError, match="known kinds"):
        sample_shape_params("teapot", rng, "train", 50.0)


def test_describe_params() -> None:
    assert describe_params("ball", {"diameter": 32.0}) == "ball d=32"
    assert describe_params("rack_gear", {}) == "rack m=2 z=7 48x12x14"
    assert describe_params("stepped_shaft", {"diameters": [20, 10], "lengths": [5, 6]}) == (
        "stepped shaft d=20/10 l=5/6"
    )
    for kind in SHAPES:
        p = sample_shape_params(kind, np.random.default_rng(3), "train", 50.0)
        label = describe_params(kind, p)
        assert isinstance(label, str) and 0 < len(label) < 80


def test_ring_and_bushing_volumes_and_errors() -> None:
    ring = make_shape("ring")
    assert ring.volume == pytest.approx((_poly_area(30) - _poly_area(20)) * 12, rel=1e-6)
    assert ring.extents[0] == pytest.approx(60.0)
    bush = make_shape("flanged_bushing")
    expect = (_poly_area(17) - _poly_area(13)) * 25 + (_poly_area(22) - _poly_area(17)) * 4
    assert bush.volume == pytest.approx(expect, rel=1e-6)
    assert bush.extents[2] == pytest.approx(25.0)
    with pytest.raises(ConfigError, match="bore=60"):
        make_shape("ring", outer_diameter=60, bore=60)
    with pytest.raises(ConfigError, match="flange_diameter=30"):
        make_shape("flanged_bushing", flange_diameter=30)
    with pytest.raises(ConfigError, match="flange_thickness=30"):
        make_shape("flanged_bushing", flange_thickness=30)
