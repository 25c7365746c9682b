"""Tests of the simulated pick (gafd.sim): collision geometry that keeps cavities, the pick
protocol, its negative controls, determinism, approach contact, the geometry cache, rendering.

Fixtures are built here from trimesh/manifold3d primitives (the finger design stage is separate):
a 40 mm ball (0.05 kg) resting on the table, the grasp centre at its centre; "cavity" fingers =
20 (y) x 30 (z) blocks 14 mm thick at x in [-32, -18] and [18, 32] with the ball subtracted (a
conformal cavity 2 mm deep); "flat" fingers = 12 mm blocks at x in [-32, -20] and [20, 32] whose
faces touch the ball.

Negative-control regime ("weak"): friction 0.2, grip force 2.5 N. Physically, flat fingers then
carry at most 2 mu F = 1.0 N of friction, about 2 g for the 0.49 N ball: enough to lift and hold,
not enough for the 2 g shakes (up to 3 g with gravity). The 2 mm cavity adds a wedge (rim angle
asin(8.7/20) = 25.8 deg): about 2 F tan(25.8 deg + atan mu) = 3.8 N, so the cavity fingers keep
the ball. A tenth of the grip (0.25 N) gives 0.38 N < the ball's weight; 10 mm off along y the
ball meets the cavity's rim and the flat face only, i.e. friction alone.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
import time
import warnings

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gafd.errors import ConfigError, GafdError, WorkpieceError
from gafd.sim import (
    DecompositionSettings,
    FingerCollision,
    PickProtocol,
    PickResult,
    PickSetup,
    build_scene,
    clear_memory_cache,
    collision_geometry,
    contact_zone,
    finger_geometry,
    is_convex,
    pick_robustness,
    run_pick,
    simulate_pick,
)
from gafd.sim import geometry as geometry_mod
from gafd.sim.coacd_runner import CoacdRunner, coacd_timeout_s
from gafd.sim.geometry import GeometryCache, merge_pieces
from gafd.sim.scene import mesh_geoms_xml

R_BALL = 20.0
MASS = 0.05
G = 9.81
WEAK = {"friction": 0.2, "grip_force_N": 2.5}


# ------------------------------------------------------------------------------ fixtures
def _ball() -> trimesh.Trimesh:
    """40 mm ball resting on the table (centre at z = 20 mm)."""
    b = trimesh.creation.icosphere(subdivisions=3, radius=R_BALL)
    b.apply_translation([0.0, 0.0, R_BALL])
    return b


def _block(x0: float, x1: float) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=[x1 - x0, 20.0, 30.0])
    b.apply_translation([(x0 + x1) / 2.0, 0.0, 0.0])
    return b


def _cavity_fingers(depth: float = 2.0, t: float = 14.0):
    """Blocks at x in [-(R-depth)-t, -(R-depth)] and mirror, minus the ball at the origin."""
    inner = R_BALL - depth
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=R_BALL)
    left = _block(-inner - t, -inner).difference(sphere, engine="manifold")
    right = _block(inner, inner + t).difference(sphere, engine="manifold")
    return left, right


def _flat_fingers(t: float = 12.0):
    return _block(-R_BALL - t, -R_BALL), _block(R_BALL, R_BALL + t)


def _grasp_frame() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, R_BALL]
    return T




@pytest.fixture(scope="session")
def cavity_setup() -> PickSetup:
    left, right = _cavity_fingers()
    return PickSetup(part_mesh=_ball(), part_mass_kg=MASS, finger_left=left, finger_right=right,
                     grasp_frame=_grasp_frame())


@pytest.fixture(scope="session")
def flat_setup() -> PickSetup:
    left, right = _flat_fingers()
    return PickSetup(part_mesh=_ball(), part_mass_kg=MASS, finger_left=left, finger_right=right,
                     grasp_frame=_grasp_frame())


@pytest.fixture(scope="session")
def cavity_result(cavity_setup) -> PickResult:
    return simulate_pick(cavity_setup)


# ------------------------------------------------------------------------------ geometry
def _rest_height(pieces_finger: list[np.ndarray], settle_s: float = 0.5) -> float:
    """Drop-free rest test: the finger lies with its cavity facing up; a 40 mm ball (0.05 kg)
    starts 0.5 mm above the exact rest position and settles under gravity. Returns the ball
    centre's height, mm. The finger is rotated so gripper +x -> world +z and lifted by 32 mm:
    its top (cavity) face is at z = 14 mm and the cavity's sphere centre at z = 32 mm."""
    import mujoco

    Ry = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # x -> z
    pieces = [p @ Ry.T + np.array([0.0, 0.0, 32.0]) for p in pieces_finger]
    ball = trimesh.creation.icosphere(subdivisions=3, radius=R_BALL)
    attrs = 'friction="0.8 0.001 0" condim="4" solref="0.005 1"'
    a_f, g_f, assets = mesh_geoms_xml("finger", pieces, attrs=attrs)
    a_b, g_b, b = mesh_geoms_xml("ball", [np.asarray(ball.vertices)], attrs=attrs)
    assets.update(b)
    xml = f"""<mujoco><option timestep="0.002" integrator="implicitfast" cone="elliptic"/>
      <asset>{a_f}{a_b}</asset>
      <worldbody>{g_f}
        <body name="ball" pos="0 0 0.0325"><freejoint/>
          <inertial pos="0 0 0" mass="{MASS}" diaginertia="8e-6 8e-6 8e-6"/>{g_b}</body>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml, assets=assets)
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, int(round(settle_s / model.opt.timestep)))
    return float(data.qpos[2] * 1000.0)


def test_cavity_kept_by_decomposition(cavity_setup):
    """The ball rests ~2 mm deep in the cavity where the exact mesh says (centre at z = 32 mm),
    not on the convex hull (centre at z = 34 mm, on the flat face)."""
    pieces = collision_geometry(cavity_setup.finger_left)
    assert pieces.method == "coacd" and pieces.n_pieces > 1
    z_decomp = _rest_height(pieces.pieces)
    z_hull = _rest_height([np.asarray(cavity_setup.finger_left.convex_hull.vertices)])
    assert abs(z_decomp - 32.0) < 0.5, z_decomp
    assert abs(z_hull - 34.0) < 0.5, z_hull  # the control: one hull loses the cavity
    assert z_hull - z_decomp > 1.5


def test_cavity_kept_by_split_heightfield_geometry(cavity_setup):
    """A finger given as a FingerCollision recipe: the front slab (x > -24 mm: what the ball can
    reach, plus 4 mm) is a height field over the cut plane, decomposed exactly up to the
    tolerance; the rest coarsely. The ball rests in the cavity as on the exact mesh."""
    left = cavity_setup.finger_left
    cx, tz = contact_zone(-1, [cavity_setup.part_mesh.bounds - np.array([0.0, 0.0, R_BALL])])
    assert cx == pytest.approx(-24.0, abs=0.05) and tz == pytest.approx(24.0, abs=0.05)
    g = finger_geometry(left, -1, cx, tz)
    assert g.method == "split" and set(g.regions) == {"front", "back"}
    assert g.regions["back"] == 1  # a box behind the plane: its hull
    assert 1 < g.regions["front"] <= 48
    assert abs(_rest_height(g.pieces) - 32.0) < 0.5
    # same pick outcome as the whole-finger decomposition
    right = cavity_setup.finger_right
    setup = dataclasses.replace(
        cavity_setup,
        collision_left=FingerCollision(left, -1, 0.0, cx, tz),
        collision_right=FingerCollision(right, 1, 0.0, -cx, tz),
    )
    r = simulate_pick(dataclasses.replace(setup, **WEAK))
    assert r.success, r.phases
    with pytest.raises(ConfigError, match="collision_left"):
        simulate_pick(dataclasses.replace(setup, collision_left=FingerCollision(left, -1, 5.0, cx, tz)))


def _cavity_fingertip(jaw: int, res: float = 0.5):
    """The left (jaw -1) or right (+1) cavity finger of :func:`_cavity_fingers` as a
    :class:`~gafd.fingertip.Fingertip` height field: ``u = -jaw x`` from the block's back
    (u = -32 mm) to the block's face (u = -18 mm) or the ball, whichever is nearer."""
    from gafd.fingertip import Fingertip

    y = np.linspace(-10.0, 10.0, int(round(20.0 / res)) + 1)
    z = np.linspace(-15.0, 15.0, int(round(30.0 / res)) + 1)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    ball = -np.sqrt(np.maximum(R_BALL**2 - Y**2 - Z**2, 0.0))  # the ball's surface seen from the jaw
    surface = np.minimum(-18.0, np.where(Y**2 + Z**2 < R_BALL**2, ball, np.inf))
    c = (len(y) // 2, len(z) // 2)
    return Fingertip(jaw=jaw, y=y, z=z, surface=surface, u_front=-18.0, u_base=-32.0, res_mm=res,
                     center_index=c, u_contact=-20.0)


def _inside_any(pieces: list[np.ndarray], pts: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """(n,) bool: points inside (or on) at least one convex piece."""
    from scipy.spatial import ConvexHull

    inside = np.zeros(len(pts), dtype=bool)
    for p in pieces:
        eq = ConvexHull(p).equations
        inside |= np.all(pts @ eq[:, :3].T + eq[:, 3] <= eps, axis=1)
    return inside


def test_grid_heightfield_flat_is_one_box():
    from gafd.sim.pieces import grid_heightfield_pieces

    y, z = np.linspace(0.0, 10.0, 21), np.linspace(-3.0, 3.0, 13)
    pieces = grid_heightfield_pieces(np.full((21, 13), 4.0), y, z, 1.0, 0.2)
    assert len(pieces) == 1
    hull = trimesh.Trimesh(vertices=pieces[0]).convex_hull
    assert hull.volume == pytest.approx(10.0 * 6.0 * 3.0)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(0.5, 3.0), st.floats(-0.3, 0.3), st.floats(-3.0, 3.0), st.floats(-2.0, 2.0),
       st.floats(0.05, 0.3))
def test_grid_heightfield_pieces_cover_the_solid_within_the_tolerance(depth, tilt, cy, cz, tol):
    """The pieces contain every surface node (nothing of the solid is lost) and no point of
    them lies more than ``tol`` above the surface (a point ``tol + 0.02`` mm above a node is in
    no piece): a bowl (a cavity: not convex) on a tilted plane, grid 0.5 mm."""
    from gafd.sim.pieces import grid_heightfield_pieces

    y, z = np.linspace(-6.0, 6.0, 25), np.linspace(-4.0, 4.0, 17)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    S = 10.0 + tilt * Y - depth * np.exp(-((Y - cy) ** 2 + (Z - cz) ** 2) / 8.0)
    pieces = grid_heightfield_pieces(S, y, z, 0.0, tol)
    assert 1 < len(pieces) < S.size
    top = np.column_stack([S.ravel(), Y.ravel(), Z.ravel()])
    assert _inside_any(pieces, top - np.array([1e-6, 0.0, 0.0])).all()
    assert not _inside_any(pieces, top + np.array([tol + 0.02, 0.0, 0.0])).any()
    assert _inside_any(pieces, np.column_stack([np.full(S.size, 0.01), Y.ravel(), Z.ravel()])).all()


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(0.5, 4.0), st.floats(-0.3, 0.3), st.floats(-3.0, 3.0), st.floats(0.05, 0.6),
       st.integers(0, 2**31 - 1))
def test_grid_heightfield_line_prefilter_changes_no_piece(depth, tilt, cy, tol, seed):
    """The cheap rejection before qhull (a lower bound of the hull's envelope along the grid
    lines) only rejects rectangles the exact hull test rejects: with it switched off the pieces
    are the same arrays; and it does reject some (else it would save nothing). A bowl with a
    cliff and noise, grid 0.5 mm (the reach test beside cliffs is active when tol >= 0.5)."""
    import gafd.sim.pieces as P

    rng = np.random.default_rng(seed)
    y, z = np.linspace(-6.0, 6.0, 25), np.linspace(-4.0, 4.0, 17)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    S = 10.0 + tilt * Y - depth * np.exp(-((Y - cy) ** 2 + Z ** 2) / 8.0) + 1.5 * (Z > 2.0)
    S = S + 0.05 * rng.random(S.shape)
    hits = []
    real = P._line_low

    def counting(r, cy, cz, *low_y):  # cz None: the bound along y alone (checked first)
        low = real(r, cy, cz, *low_y)
        hits.append(bool((low - r > tol + 1e-9).any()))
        return low

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(P, "_line_low", counting)
        fast = P.grid_heightfield_pieces(S, y, z, 0.0, tol, cell_hull=True, min_patch_mm=1.0)
        mp.setattr(P, "_line_low", lambda r, cy, cz, *low_y: np.full(r.shape, -np.inf))
        exact = P.grid_heightfield_pieces(S, y, z, 0.0, tol, cell_hull=True, min_patch_mm=1.0)
    assert any(hits)
    assert len(fast) == len(exact)
    for a, b in zip(fast, exact):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(1.0, 4.0), st.floats(-3.0, 3.0), st.integers(0, 2**31 - 1))
def test_grid_heightfield_memo_gives_the_pieces_of_fresh_calls(depth, cy, seed):
    """A tolerance search sharing one memo (as construction_pieces does) gives at every try the
    pieces of a call without it, below and above the grid step (where the reach beside cliffs
    applies), and the later tries reuse the memo (fewer qhull calls than fresh calls)."""
    import scipy.spatial

    import gafd.sim.pieces as P

    rng = np.random.default_rng(seed)
    y, z = np.linspace(-6.0, 6.0, 25), np.linspace(-4.0, 4.0, 17)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    S = 10.0 - depth * np.exp(-((Y - cy) ** 2 + Z ** 2) / 8.0) + 1.5 * (Z > 2.0) + 0.05 * rng.random(Y.shape)
    calls = []
    real = scipy.spatial.ConvexHull

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    memo: dict = {}
    n_memo = n_fresh = 0
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(scipy.spatial, "ConvexHull", counted)
        for tol in (0.2, 0.3, 0.45, 0.7, 1.1):
            calls.clear()
            shared = P.grid_heightfield_pieces(S, y, z, 0.0, tol, cell_hull=True, min_patch_mm=1.0, memo=memo)
            n_memo += len(calls)
            calls.clear()
            fresh = P.grid_heightfield_pieces(S, y, z, 0.0, tol, cell_hull=True, min_patch_mm=1.0)
            n_fresh += len(calls)
            assert len(shared) == len(fresh)
            for a, b in zip(shared, fresh):
                np.testing.assert_array_equal(a, b)
        # a memo of another field is not used
        other = P.grid_heightfield_pieces(S + 1.0 * (Y > 0), y, z, 0.0, 0.3, cell_hull=True, min_patch_mm=1.0, memo=memo)
        fresh = P.grid_heightfield_pieces(S + 1.0 * (Y > 0), y, z, 0.0, 0.3, cell_hull=True, min_patch_mm=1.0)
    assert len(other) == len(fresh) and all(np.array_equal(a, b) for a, b in zip(other, fresh))
    assert n_memo < n_fresh


def test_construction_pieces_keep_the_cavity():
    """A fingertip's construction pieces (no decomposition): the ball rests in the cavity as on
    the exact mesh (centre at z = 32 mm), not on the hull (34 mm); built in milliseconds."""
    from gafd.sim.geometry import construction_pieces

    tip = _cavity_fingertip(-1)
    t0 = time.process_time()
    g = construction_pieces([], tip, cache=GeometryCache())
    cpu = time.process_time() - t0
    assert g.method == "construction" and 1 < g.regions["front"] <= 48 and g.regions["back"] == 0
    assert abs(_rest_height(g.pieces) - 32.0) < 0.5
    assert abs(_rest_height([np.concatenate(g.pieces)]) - 34.0) < 0.5  # their hull: the control
    assert cpu < 0.5, cpu  # ~10 ms; generous for a loaded CI
    again = construction_pieces([], tip, cache=GeometryCache())
    assert all(np.array_equal(a, b) for a, b in zip(g.pieces, again.pieces))  # deterministic


def test_construction_fingers_hold_the_ball_where_flat_fingers_lose_it(cavity_setup, flat_setup):
    """The negative control with the fingers' collision pieces from their construction: in the
    weak regime the cavity holds what the flat fingers drop in the shakes."""
    from gafd.sim.geometry import construction_pieces

    cache = GeometryCache()
    coll = {}
    for side, jaw in (("left", -1), ("right", 1)):
        mesh = getattr(cavity_setup, f"finger_{side}")
        cx, tz = contact_zone(jaw, [cavity_setup.part_mesh.bounds - np.array([0.0, 0.0, R_BALL])])
        coll[f"collision_{side}"] = FingerCollision(mesh, jaw, 0.0, cx, tz,
                                                    pieces=construction_pieces([], _cavity_fingertip(jaw), cache=cache))
    setup = dataclasses.replace(cavity_setup, **coll, **WEAK)
    scene = build_scene(setup)
    assert scene.geometry.left.method == "construction" and scene.geometry.right.method == "construction"
    cav = run_pick(scene)
    flat = simulate_pick(dataclasses.replace(flat_setup, **WEAK))
    assert cav.success, cav.phases
    assert not flat.success


def _ray_entry(pieces: list[np.ndarray], jaw: int, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Jaw-local depth ``u = -jaw x`` where rays along +u at (Y, Z) first enter the union of
    convex pieces (``inf`` where they miss)."""
    from scipy.spatial import ConvexHull

    d = np.array([-float(jaw), 0.0, 0.0])
    O = np.column_stack([np.full(Y.size, -jaw * 1e4), Y.ravel(), Z.ravel()])
    best = np.full(Y.size, np.inf)
    for p in pieces:
        eq = ConvexHull(p).equations
        nd = eq[:, :3] @ d
        no = O @ eq[:, :3].T + eq[:, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -no / nd
        enter = np.where(nd < 0, t, -np.inf).max(axis=1)
        leave = np.where(nd > 0, t, np.inf).min(axis=1)
        ok = (enter <= leave) & ~np.any((np.abs(nd) < 1e-12) & (no > 0), axis=1)
        best = np.where(ok, np.minimum(best, -jaw * (O[:, 0] + enter * d[0])), best)
    return best.reshape(Y.shape)


def _contact_deviation(mesh_g: trimesh.Trimesh, jaw: int, max_pieces: int = 24):
    """(pieces, tolerance reached, deviation (mm) of the pieces from the mesh at probe rays (a
    95 x 95 grid offset from the pieces' own) where the jaw sees the slab 8 mm deep at that jaw,
    1 mm or more inside the outline, CPU seconds of the build). Deviation > 0: the pieces stand
    proud of the mesh, by this distance to it; < 0: sunk into it, along the closing axis."""
    from scipy.ndimage import binary_erosion

    from gafd.fingertip import cast_part
    from gafd.sim.geometry import jaw_view_pieces

    xc = (mesh_g.bounds[0, 0] + 8.0) if jaw < 0 else (mesh_g.bounds[1, 0] - 8.0)
    b = np.asarray(mesh_g.bounds)[:, 1:]
    t0 = time.process_time()
    pieces, tol = jaw_view_pieces(mesh_g, jaw, xc, b, max_pieces=max_pieces)
    cpu = time.process_time() - t0
    y = np.linspace(b[0, 0], b[1, 0], 97)[1:-1]
    z = np.linspace(b[0, 1], b[1, 1], 97)[1:-1]
    Y, Z = np.meshgrid(y, z, indexing="ij")
    u_mesh = cast_part(mesh_g, jaw, y, z).u_hit
    seen = np.isfinite(u_mesh) & (u_mesh < -jaw * xc - 0.5)
    k = int(np.ceil(1.0 / min(y[1] - y[0], z[1] - z[0])))
    core = binary_erosion(seen, structure=np.ones((2 * k + 1, 2 * k + 1)))
    assert core.sum() > 50
    u_p = _ray_entry(pieces, jaw, Y, Z)[core]
    dev = u_mesh[core] - u_p  # along the closing axis
    # where the pieces stand proud, their distance to the mesh (the tolerance is a distance)
    proud = np.nonzero(dev > 1e-6)[0]
    proud = proud[::max(1, len(proud) // 2000)]  # at most ~2000 distance queries
    sunk = dev[dev <= 1e-6]
    pts = np.column_stack([-jaw * u_p[proud], Y[core][proud], Z[core][proud]])
    dist = trimesh.proximity.closest_point(mesh_g, pts)[1] if len(proud) else np.zeros(0)
    return pieces, tol, np.concatenate([sunk, dist]), cpu


def test_part_jaw_view_pieces_follow_the_surface_the_fingers_touch():
    """A non-convex part (a block with a spherical dimple facing each jaw and a notch): the
    pieces where the fingers reach follow the mesh within the stated tolerance (0.2 mm, not
    raised here), and hollowing the dimple out of the pieces' reach is seen (the control: the
    part's hull stands 2 mm proud of it)."""
    box = trimesh.creation.box((40.0, 30.0, 30.0))
    dimples = [trimesh.creation.icosphere(4, 10.0).apply_translation((s * 28.0, 0.0, 0.0)) for s in (-1, 1)]
    notch = trimesh.creation.box((10.0, 40.0, 6.0)).apply_translation((0.0, 0.0, 15.0))
    part = box.difference(trimesh.boolean.union(dimples + [notch], engine="manifold"), engine="manifold")
    assert part.is_volume
    for jaw in (-1, 1):
        pieces, tol, dev, cpu = _contact_deviation(part, jaw, max_pieces=None)
        assert tol == pytest.approx(0.2)
        assert dev.max() <= tol + 1e-6 and dev.min() >= -0.1, (dev.max(), dev.min())
        hull_dev = _ray_entry([np.asarray(part.convex_hull.vertices)], jaw, *np.meshgrid([0.0], [0.0], indexing="ij"))
        u_mesh = cast_part_u = -jaw * (jaw * 18.0)  # the dimple's bottom: 10 - (28 - 20) = 2 mm deep
        assert u_mesh - hull_dev[0, 0] == pytest.approx(2.0, abs=0.05)  # the hull loses the dimple
        assert cpu < 5.0


@pytest.mark.parametrize("name", ["ycb_tomato_soup_can.obj", "pb_fr12_h103.stl", "gripperz_rotorcap.stl"])
def test_real_part_jaw_view_within_its_tolerance(name):
    """Real parts (../shared): the part's collision surface where each jaw reaches lies within
    the tolerance the piece cap allowed (<= 1.2 mm from 0.2 mm) of the mesh, never sunk into it
    by more than 0.15 mm (grid interpolation), and is built in bounded time (cold, CPU)."""
    import csv

    from conftest import workpiece

    from gafd.workpiece import load_mesh

    path = workpiece(name)
    rows = {r["file"]: r for r in csv.DictReader(open(path.parent / "MANIFEST.tsv"), delimiter="\t")}
    mesh = load_mesh(path, rows[name]["unit_in_file"], allow_multiple_bodies=True)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    for jaw in (-1, 1):
        pieces, tol, dev, cpu = _contact_deviation(mesh, jaw)
        assert len(pieces) <= 64 and tol <= 1.2
        assert dev.max() <= tol + 1e-6, (jaw, dev.max(), tol)
        assert dev.min() >= -0.15, (jaw, dev.min())
        assert cpu < 5.0, cpu


def test_merge_pieces_caps_the_count():
    cubes = []
    for i in range(6):
        c = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
        c.apply_translation([float(i), 0.0, 0.0])
        cubes.append(np.asarray(c.vertices))
    merged = merge_pieces(cubes, 3)
    assert len(merged) == 3
    vol = sum(trimesh.Trimesh(vertices=p).convex_hull.volume for p in merged)
    assert vol == pytest.approx(6.0)  # neighbours in a row merge without adding volume


def test_convex_part_uses_hull_nonconvex_is_decomposed(cavity_setup):
    ball = _ball()
    assert is_convex(ball)
    g = collision_geometry(ball)
    assert g.method == "hull" and g.n_pieces == 1
    assert not is_convex(cavity_setup.finger_left)
    # a non-convex part (a block with a slot, like a gear's tooth gap) is decomposed: exactly,
    # as an extrusion, or by CoACD when the prism path is off
    slot = trimesh.creation.box(extents=[10.0, 30.0, 12.0])
    slot.apply_translation([0.0, 0.0, 8.0])
    part = trimesh.creation.box(extents=[30.0, 20.0, 16.0])
    part.apply_translation([0.0, 0.0, 8.0])
    part = part.difference(slot, engine="manifold")
    gp = collision_geometry(part)
    assert gp.method == "prism" and gp.n_pieces == 4  # the section is a rectangular ring
    vol = sum(trimesh.Trimesh(vertices=p).convex_hull.volume for p in gp.pieces)
    assert abs(vol - part.volume) < 1e-6 * part.volume  # the pieces tile the part exactly
    gc = collision_geometry(part, DecompositionSettings(prism=False))
    assert gc.method == "coacd" and gc.n_pieces >= 2


def test_geometry_cache_hit_and_atomic_write(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    clear_memory_cache()
    left, _ = _cavity_fingers(depth=2.5)  # a mesh no other test decomposes
    replaced: list[tuple[str, str]] = []
    real_replace = os.replace

    def spy(src, dst):
        replaced.append((str(src), str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    t0 = time.perf_counter()
    cold = collision_geometry(left)
    t_cold = time.perf_counter() - t0
    assert not cold.cache_hit and cold.cache_file is not None and cold.cache_file.exists()
    # written through a temp file in the same folder, then os.replace'd onto the final name
    assert len(replaced) == 1
    src, dst = replaced[0]
    assert dst == str(cold.cache_file)
    assert os.path.dirname(src) == os.path.dirname(dst) and src != dst
    assert not os.path.exists(src)
    assert [p.name for p in cold.cache_file.parent.iterdir()] == [cold.cache_file.name]
    clear_memory_cache()  # force a disk read
    t0 = time.perf_counter()
    warm = collision_geometry(left)
    t_warm = time.perf_counter() - t0
    assert warm.cache_hit and warm.key == cold.key
    assert t_warm < 0.2 * t_cold, (t_warm, t_cold)
    assert len(warm.pieces) == len(cold.pieces)
    for a, b in zip(warm.pieces, cold.pieces):
        np.testing.assert_array_equal(a, b)
    # other settings -> other key
    assert geometry_mod.cache_key(left, DecompositionSettings(tolerance_mm=0.5)) != cold.key


def test_corrupt_cache_file_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    clear_memory_cache()
    left, _ = _cavity_fingers(depth=1.5)
    key = geometry_mod.cache_key(left, DecompositionSettings())
    path = geometry_mod.cache_dir() / f"{key}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not an npz")
    g = collision_geometry(left)
    assert not g.cache_hit and g.n_pieces > 1
    clear_memory_cache()
    assert collision_geometry(left).cache_hit


@pytest.fixture(scope="module")
def cavity_entry(tmp_path_factory):
    """(mesh, key, bytes of its valid cache file, the pieces) of a CoACD-decomposed cavity finger."""
    old = os.environ.get("GAFD_CACHE")
    os.environ["GAFD_CACHE"] = str(tmp_path_factory.mktemp("entry_cache"))
    try:
        clear_memory_cache()
        left, _ = _cavity_fingers(depth=1.5)
        g = collision_geometry(left)
        assert g.method == "coacd" and g.cache_file is not None
        return left, g.key, g.cache_file.read_bytes(), g.pieces
    finally:
        os.environ["GAFD_CACHE"] = old or ""
        if old is None:
            del os.environ["GAFD_CACHE"]
        clear_memory_cache()


def _damaged(data: bytes, how: str) -> bytes:
    if how == "truncated":
        return data[: len(data) // 2]
    if how == "bad_crc":  # one byte of the first array's data flipped: the zip's CRC-32 no longer matches
        i = data.index(b"\x93NUMPY") + 200
        return data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]
    if how == "empty":
        return b""
    if how == "wrong_arrays":  # a valid npz whose counts do not add up to the vertices
        import io

        buf = io.BytesIO()
        np.savez(buf, counts=np.array([5, 5]), vertices=np.zeros((7, 3)), meta=np.asarray("{}"))
        return buf.getvalue()
    import io

    buf = io.BytesIO()
    if how == "object_array":  # would need pickle to load: never
        np.savez(buf, counts=np.array([4]), vertices=np.array([object()] * 12, dtype=object), meta=np.asarray("{}"))
    elif how == "npy_array":  # a bare .npy, not an npz
        np.save(buf, np.zeros((4, 3)))
    else:
        raise AssertionError(how)
    return buf.getvalue()


@pytest.mark.parametrize("how", ["truncated", "bad_crc", "empty", "wrong_arrays", "object_array", "npy_array"])
def test_damaged_cache_entry_is_recomputed_and_rewritten(cavity_entry, how, tmp_path, monkeypatch):
    left, key, data, pieces = cavity_entry
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    clear_memory_cache()
    path = geometry_mod.cache_dir() / f"{key}.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(_damaged(data, how))
    assert geometry_mod.read_entry(path) is None
    g = collision_geometry(left)  # no BadZipFile: recomputed
    assert not g.cache_hit and g.cache_file == path
    assert len(g.pieces) == len(pieces)
    entry = geometry_mod.read_entry(path)  # rewritten, valid
    assert entry is not None and len(entry[0]) == len(pieces)
    clear_memory_cache()
    again = collision_geometry(left)
    assert again.cache_hit
    for a, b in zip(again.pieces, pieces):
        np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(min_value=0, max_value=10**6), pos=st.integers(min_value=0, max_value=10**6),
       flip=st.integers(min_value=1, max_value=255))
def test_read_entry_never_raises_on_damaged_bytes(cavity_entry, tmp_path, cut, pos, flip):
    _, _, data, pieces = cavity_entry
    bad = bytearray(data[: cut % (len(data) + 1)])
    if bad:
        bad[pos % len(bad)] ^= flip
    path = tmp_path / "entry.npz"
    path.write_bytes(bytes(bad))
    entry = geometry_mod.read_entry(path)  # None, or an entry that passed every check
    if entry is not None:
        assert all(p.ndim == 2 and p.shape[1] == 3 and len(p) >= 4 and np.all(np.isfinite(p)) for p in entry[0])


def test_cache_folder_in_the_way_warns_once(cavity_entry, tmp_path, monkeypatch):
    left, _, _, pieces = cavity_entry
    (tmp_path / "coacd").write_text("a file where the cache folder should be")
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    clear_memory_cache()
    other, _ = _cavity_fingers(depth=2.5)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        g = collision_geometry(left)
        h = collision_geometry(other)
    msgs = [str(w.message) for w in rec if "decomposition cache" in str(w.message)]
    assert len(msgs) == 1 and str(tmp_path / "coacd") in msgs[0] and "not a folder" in msgs[0], msgs
    assert g.cache_file is None and h.cache_file is None and h.n_pieces > 1
    assert len(g.pieces) == len(pieces)
    for a, b in zip(g.pieces, pieces):
        np.testing.assert_array_equal(a, b)
    assert (tmp_path / "coacd").read_text().startswith("a file")  # left alone


def test_read_only_cache_folder_warns_once(cavity_entry, tmp_path, monkeypatch):
    """A read-only folder: we run as root, for whom chmod 0o555 does not stop writes, so the
    write is refused by a patched ``tempfile.mkstemp`` raising EACCES, as it would for a user."""
    import errno

    left, key, data, pieces = cavity_entry
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    clear_memory_cache()
    folder = geometry_mod.cache_dir()
    folder.mkdir(parents=True)
    (folder / f"{key}.npz").write_bytes(data)  # an entry already there is still read

    def refused(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(folder))

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    other, _ = _cavity_fingers(depth=2.5)
    third, _ = _cavity_fingers(depth=1.0)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        hit = collision_geometry(left)
        g2 = collision_geometry(other)
        g3 = collision_geometry(third)
    msgs = [str(w.message) for w in rec if "decomposition cache" in str(w.message)]
    assert len(msgs) == 1 and "Permission denied" in msgs[0], msgs
    assert hit.cache_hit and len(hit.pieces) == len(pieces)
    assert g2.cache_file is None and g3.cache_file is None and g2.n_pieces > 1 and g3.n_pieces > 1
    assert sorted(p.name for p in folder.iterdir()) == [f"{key}.npz"]


# ------------------------------------------------------------------------------ the pick
def test_designed_cavity_fingers_pick_ball(cavity_result):
    r = cavity_result
    assert r.success, r.phases
    assert r.slip_mm < 5.0 and r.rotation_deg < 10.0
    assert r.holding_force_N > MASS * G
    assert not r.approach_contact
    assert r.sim_time_s > 1.0
    for name in ("lift", "hold", "shake_x", "shake_y", "shake_z", "pull"):
        assert name in r.phases and not r.phases[name].get("skipped")
    for ax in "xyz":  # the base really shook at about 2 g
        assert 1.7 < r.phases[f"shake_{ax}"]["peak_accel_g"] < 2.6
    assert np.linalg.norm(r.grasp_offset_mm) < 0.5
    json.dumps(r.to_dict())


def test_trial_is_deterministic(cavity_setup):
    """The same scene gives the same pick twice (the trial's time is measured in bench/bench_sim.py)."""
    scene = build_scene(cavity_setup)
    a, b = run_pick(scene), run_pick(scene)
    assert a.wall_time_s > 0 and (a.success, a.slip_mm, a.holding_force_N) == (b.success, b.slip_mm, b.holding_force_N)


def test_flat_fingers_lose_ball_under_shake_cavity_keeps_it(cavity_setup, flat_setup):
    cav = simulate_pick(dataclasses.replace(cavity_setup, **WEAK))
    flat = simulate_pick(dataclasses.replace(flat_setup, **WEAK))
    assert cav.success, cav.phases
    assert not flat.success
    # the flat fingers lifted and held the ball: it is the shake that loses it
    assert flat.phases["hold"]["slip_mm"] < 5.0
    assert max(flat.phases[f"shake_{a}"].get("slip_mm", 0.0) for a in "xyz") > 5.0
    assert flat.holding_force_N == 0.0


def test_cavity_fingers_off_grasp_fail(cavity_setup):
    r = simulate_pick(dataclasses.replace(cavity_setup, **WEAK), displacement_mm=(0.0, 10.0))
    assert not r.success
    assert abs(r.grasp_offset_mm[1] - 10.0) < 1.0


def test_cavity_fingers_tenth_grip_force_fail(cavity_setup):
    r = simulate_pick(dataclasses.replace(cavity_setup, friction=WEAK["friction"],
                                          grip_force_N=WEAK["grip_force_N"] / 10.0))
    assert not r.success
    assert r.slip_mm > 5.0


def test_heavy_part_slips(cavity_setup):
    heavy = 5.0
    r = simulate_pick(dataclasses.replace(cavity_setup, part_mass_kg=heavy))
    assert not r.success
    shake_factor = 1.0 + float(np.max(PickProtocol().shake_peak_accel_g))
    assert r.holding_force_N < heavy * G * shake_factor


@pytest.mark.parametrize("case", ["flat_shake", "weak_grip", "heavy"])
def test_failing_phase_ends_early_outcome_unchanged(case, cavity_setup, flat_setup):
    """stop_on_failure ends a judged phase at the first slip check past the tolerance: the
    verdict, the failing phase and the holding force are those of the full run (every phase to its
    end, stop_on_failure off), in fewer steps."""
    setup = {"flat_shake": dataclasses.replace(flat_setup, **WEAK),
             "weak_grip": dataclasses.replace(cavity_setup, friction=WEAK["friction"], grip_force_N=WEAK["grip_force_N"] / 10.0),
             "heavy": dataclasses.replace(cavity_setup, part_mass_kg=5.0)}[case]
    scene = build_scene(setup)
    full = run_pick(scene, dataclasses.replace(scene.protocol, stop_on_failure=False))
    fast = run_pick(scene)
    assert not full.success and not fast.success
    assert fast.failure is not None and full.failure is not None
    assert fast.failure.split(":")[0] == full.failure.split(":")[0]  # "slipped in <phase>"
    phase = fast.failure.split(":")[0].split()[-1]
    assert fast.phases[phase].get("stopped_early"), fast.phases[phase]
    assert fast.phases[phase]["slip_mm"] > 5.0 or fast.phases[phase]["rotation_deg"] > 10.0
    assert fast.holding_force_N == full.holding_force_N
    assert fast.grasp_error_mm == full.grasp_error_mm
    assert fast.sim_time_s < full.sim_time_s - 0.01


def test_determinism(cavity_setup):
    a = simulate_pick(cavity_setup).to_dict()
    b = simulate_pick(cavity_setup).to_dict()
    for d in (a, b):
        d.pop("wall_time_s")
        d.pop("build_time_s")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_approach_contact(cavity_setup, cavity_result):
    assert cavity_result.approach_contact is False
    # no clearance: the cavity fingers overlap the ball's silhouette by 2 mm on the way down
    r = simulate_pick(dataclasses.replace(cavity_setup, open_clearance_mm=0.0))
    assert r.approach_contact is True


def test_robustness_deterministic(cavity_setup):
    a = pick_robustness(cavity_setup, trials=3, seed=1)
    b = pick_robustness(cavity_setup, trials=3, seed=1)
    c = pick_robustness(cavity_setup, trials=3, seed=2)
    assert a["trials"] == 3 and 0.0 <= a["success_rate"] <= 1.0
    assert json.dumps(a["results"]) == json.dumps(b["results"])
    assert json.dumps(a["results"]) != json.dumps(c["results"])
    for row in a["results"]:
        assert math.hypot(*row["displacement_mm"]) <= 2.0 and abs(row["yaw_deg"]) <= 5.0
    assert a["success_rate"] == 1.0  # 2 mm / 5 deg is well inside this cavity's capture range


def test_render_frames(cavity_setup, tmp_path):
    r = simulate_pick(cavity_setup, dataclasses.replace(PickProtocol(), pull=False),
                      render_dir=tmp_path)
    assert r.render is not None
    assert r.render["backend"] in ("mujoco", "matplotlib")
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == ["after_shake.png", "approach.png", "closed.png", "lifted.png"]


def test_render_falls_back_to_matplotlib(cavity_setup, tmp_path, monkeypatch):
    from gafd.sim import render

    def broken(self):
        raise RuntimeError("no OpenGL here")

    monkeypatch.setattr(render.FrameRecorder, "_mujoco_renderer", broken)
    r = simulate_pick(cavity_setup, dataclasses.replace(PickProtocol(), pull=False),
                      render_dir=tmp_path)
    assert r.success
    assert r.render["backend"] == "matplotlib"
    assert "no OpenGL" in r.render["error"]
    assert len(list(tmp_path.glob("*.png"))) == 4


# ------------------------------------------------------------------------------ errors
def test_bad_inputs_raise_gafd_errors(cavity_setup):
    tilted = _grasp_frame()
    c, s = math.cos(0.3), math.sin(0.3)
    tilted[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    with pytest.raises(ConfigError, match="grasp_frame"):
        simulate_pick(dataclasses.replace(cavity_setup, grasp_frame=tilted))
    with pytest.raises(ConfigError, match="open_clearance_mm"):
        simulate_pick(dataclasses.replace(cavity_setup, open_clearance_mm=40.0))
    with pytest.raises(ConfigError, match="part_mass_kg"):
        simulate_pick(dataclasses.replace(cavity_setup, part_mass_kg=0.0))
    sunk = _ball()
    sunk.apply_translation([0.0, 0.0, -5.0])
    with pytest.raises(WorkpieceError, match="below the"):
        simulate_pick(dataclasses.replace(cavity_setup, part_mesh=sunk))
    open_mesh = _ball()
    open_mesh.update_faces(np.arange(len(open_mesh.faces)) > 3)
    with pytest.raises(WorkpieceError, match="closed volume"):
        simulate_pick(dataclasses.replace(cavity_setup, part_mesh=open_mesh))
    with pytest.raises(ConfigError, match="solref"):
        simulate_pick(cavity_setup, PickProtocol(timestep_s=0.004))
    with pytest.raises(GafdError):
        pick_robustness(cavity_setup, trials=0)


def _cavity_block() -> trimesh.Trimesh:
    box = trimesh.creation.box((14.0, 20.0, 30.0))
    ball = trimesh.creation.icosphere(3, 20.0).apply_translation((0.0, 0.0, 33.0))
    return trimesh.boolean.difference([box, ball], engine="manifold")


def test_coacd_in_the_helper_process_gives_the_in_process_pieces(monkeypatch):
    m = _cavity_block()
    s = geometry_mod.DecompositionSettings()
    thr = s.threshold_for(m)
    runner = CoacdRunner()
    try:
        monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "0")
        inproc = runner.decompose(m, s, thr)
        monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "60")
        helper = runner.decompose(m, s, thr)
    finally:
        runner.close()
    assert len(runner.fallbacks()) == 0 and len(helper) == len(inproc) > 1
    for a, b in zip(inproc, helper):
        np.testing.assert_allclose(a, b)


def test_coacd_past_its_time_limit_falls_back_with_a_warning(monkeypatch):
    m = _cavity_block()
    s = geometry_mod.DecompositionSettings()
    runner = CoacdRunner()
    try:
        monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "0.000001")
        with pytest.warns(UserWarning, match="GAFD_COACD_TIMEOUT_S"):
            pieces = runner.decompose(m, s, s.threshold_for(m))
        assert len(runner.fallbacks()) == 1 and runner.n_fallbacks == 1
        assert runner.fallbacks()[-1]["used"] == "the component's convex hull"
        assert len(pieces) == 1 and len(pieces[0]) >= 4  # the hull, not a hang
        # the helper is killed on a timeout and a fresh one serves the next call
        monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "60")
        assert len(runner.decompose(m, s, s.threshold_for(m))) > 1
    finally:
        runner.close()
    monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "soon")
    with pytest.raises(ConfigError, match="GAFD_COACD_TIMEOUT_S"):
        coacd_timeout_s()


def test_coacd_fallback_records_are_bounded(monkeypatch):
    m = _cavity_block()
    s = geometry_mod.DecompositionSettings()
    runner = CoacdRunner(max_fallbacks=1)
    monkeypatch.setenv("GAFD_COACD_TIMEOUT_S", "0.000001")
    try:
        with pytest.warns(UserWarning, match="GAFD_COACD_TIMEOUT_S"):
            for _ in range(2):
                runner.decompose(m, s, s.threshold_for(m))
    finally:
        runner.close()
    assert runner.n_fallbacks == 2 and len(runner.fallbacks()) == 1


def test_geometry_memo_is_bounded_and_owned(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    cache = GeometryCache(memo_size=1)
    a = trimesh.creation.box(extents=[10.0, 10.0, 10.0])
    b = trimesh.creation.box(extents=[12.0, 10.0, 10.0])
    ga = collision_geometry(a, cache=cache)
    assert not ga.cache_hit and collision_geometry(a, cache=cache).cache_hit
    collision_geometry(b, cache=cache)  # evicts a
    st = cache.stats()
    assert st.size == 1 and st.maxsize == 1 and st.evictions == 1
    assert not collision_geometry(a, cache=cache).cache_hit  # a hull: rebuilt, not on disk
    assert not collision_geometry(a, cache=GeometryCache()).cache_hit  # another cache, its own memo
