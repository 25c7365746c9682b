"""Ray casts (gafd.raycast): exact first hits, and no Embree resource per scene (the segfault fix)."""

from __future__ import annotations

import copy
import ctypes
import gc
import multiprocessing as mp
import pickle
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.raycast import HAS_EMBREE, RayScene, free_tls_keys, mesh_scene

LINUX = sys.platform.startswith("linux")
needs_tls_count = pytest.mark.skipif(not (LINUX and HAS_EMBREE), reason="counts glibc thread-local keys of Embree devices (Linux, embreex)")


def random_mesh(seed: int) -> trimesh.Trimesh:
    """A small closed mesh (sphere, box or cylinder), randomly scaled, rotated and placed, mm."""
    rng = np.random.default_rng(seed)
    kind = seed % 3
    if kind == 0:
        m = trimesh.creation.icosphere(subdivisions=2, radius=float(rng.uniform(2, 40)))
    elif kind == 1:
        m = trimesh.creation.box(extents=rng.uniform(1, 60, size=3))
    else:
        m = trimesh.creation.cylinder(radius=float(rng.uniform(1, 20)), height=float(rng.uniform(1, 50)), sections=24)
    m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
    m.apply_translation(rng.uniform(-300, 300, size=3))
    return m


def brute_first(mesh: trimesh.Trimesh, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance along each (unit) ray to its first triangle, float64 Moller-Trumbore; inf on a miss."""
    tri = mesh.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("ntk,tk->nt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None, :] - tri[None, :, 0]
    u = np.einsum("ntk,ntk->nt", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("nk,ntk->nt", d, q) * inv
    t = np.einsum("tk,ntk->nt", e2, q) * inv
    hit = ok & (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9) & (t > 0)
    return np.where(hit, t, np.inf).min(axis=1)


# ----------------------------------------------------------------------------- exact hits


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_first_hits_are_the_exact_first_triangle(seed):
    """Rays aimed at interior points of random triangles hit, at the float64 first-hit distance."""
    mesh = random_mesh(seed)
    rng = np.random.default_rng(seed + 1)
    n = 64
    t_aim = rng.integers(len(mesh.faces), size=n)
    b = rng.dirichlet([1.0, 1.0, 1.0], size=n) * 0.8 + 0.2 / 3  # barycentric, away from the edges
    target = np.einsum("nj,njk->nk", b, mesh.triangles[t_aim])
    centre, r = mesh.bounding_sphere.primitive.center, mesh.bounding_sphere.primitive.radius
    w = rng.normal(size=(n, 3))
    o = centre + w / np.linalg.norm(w, axis=1, keepdims=True) * (r * rng.uniform(1.2, 3.0, size=(n, 1)))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    scene = RayScene.of(mesh)
    tri = scene.first(o, d)
    iray, itri, loc = scene.first_hits(o, d)
    assert (tri >= 0).all()  # every aimed ray hits something
    np.testing.assert_array_equal(iray, np.arange(n))
    np.testing.assert_array_equal(itri, tri)
    dist = np.einsum("nk,nk->n", loc - o, d)
    np.testing.assert_allclose(dist, brute_first(mesh, o, d), rtol=0, atol=1e-6 * max(mesh.scale, 1.0))
    # the hit point lies on the plane of the reported triangle
    off = np.einsum("nk,nk->n", loc - mesh.triangles[itri, 0], mesh.face_normals[itri])
    assert np.abs(off).max() < 1e-6 * max(mesh.scale, 1.0)

    # rays leaving the bounding sphere away from it hit nothing
    away = o - centre
    assert not scene.any(o, away).any()
    # a (3,) direction broadcasts over the origins
    np.testing.assert_array_equal(scene.first(o, [1.0, 0.0, 0.0]), scene.first(o, np.tile([1.0, 0.0, 0.0], (n, 1))))


@pytest.mark.skipif(not HAS_EMBREE, reason="compares with trimesh's embree ray tracer")
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_first_hits_equal_trimesh_intersects_location(seed):
    """first_hits gives trimesh's intersects_location(multiple_hits=False): the same rays and triangles
    (same float32 frame), the same points up to rounding (both from the triangle's plane in float64)."""
    mesh = random_mesh(seed)
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    o = rng.uniform(lo - 5, hi + 5, size=(200, 3))
    d = rng.normal(size=(200, 3))
    iray, itri, loc = RayScene.of(mesh).first_hits(o, d)
    loc_t, iray_t, itri_t = mesh.ray.intersects_location(o, d, multiple_hits=False)
    np.testing.assert_array_equal(iray, iray_t)
    np.testing.assert_array_equal(itri, itri_t)
    np.testing.assert_allclose(loc, loc_t, rtol=1e-12, atol=1e-12)


def test_without_embree_the_numpy_ray_tracer_gives_the_same_hits(monkeypatch):
    """Where embreex is missing, the same calls run trimesh's numpy ray tracer: same first hits."""
    import gafd.raycast as rc

    mesh = random_mesh(5)
    rng = np.random.default_rng(5)
    t_aim = rng.integers(len(mesh.faces), size=40)
    target = np.einsum("nj,njk->nk", rng.dirichlet([1.0, 1.0, 1.0], size=40) * 0.8 + 0.2 / 3, mesh.triangles[t_aim])
    o = target + rng.normal(size=(40, 3)) * mesh.scale
    d = target - o
    want = RayScene.of(mesh).first_hits(o, d)
    assert len(want[0]) == 40  # every aimed ray hits
    from trimesh.ray import ray_triangle

    calls = []
    numpy_first = ray_triangle.RayMeshIntersector.intersects_first
    monkeypatch.setattr(ray_triangle.RayMeshIntersector, "intersects_first", lambda self, *a, **kw: calls.append(1) or numpy_first(self, *a, **kw))
    monkeypatch.setattr(rc, "HAS_EMBREE", False)
    got = RayScene.of(mesh).first_hits(o, d)
    assert calls  # the numpy ray tracer cast them
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_allclose(got[2], want[2], atol=1e-9)


def test_bad_rays_and_meshes_are_refused():
    box = trimesh.creation.box(extents=(10, 10, 10))
    s = RayScene.of(box)
    with pytest.raises(ValueError, match="finite"):
        s.first([[np.nan, 0.0, 0.0]], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="non-zero"):
        s.first([[-20.0, 0.0, 0.0]], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="face indices"):
        RayScene(box.vertices, box.faces + 1)  # the last index points past the vertices
    with pytest.raises(ValueError, match="finite"):
        RayScene(np.full((3, 3), np.inf), [[0, 1, 2]])
    empty = RayScene(np.zeros((0, 3)), np.zeros((0, 3), int))
    np.testing.assert_array_equal(empty.first([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [0.0, 0.0, 1.0]), [-1, -1])
    assert s.first(np.zeros((0, 3)), [1.0, 0.0, 0.0]).shape == (0,)


# ----------------------------------------------------------------------------- caching


def test_mesh_scene_is_cached_until_the_mesh_changes():
    m = trimesh.creation.box(extents=(10, 10, 10))
    o = np.array([[-50.0, 0.0, 0.0]])
    s = mesh_scene(m)
    assert mesh_scene(m) is s
    assert mesh_scene(m).first_hits(o, [1.0, 0.0, 0.0])[2][0, 0] == pytest.approx(-5.0)
    m.apply_translation([3.0, 0.0, 0.0])  # the data change: a new scene that sees the moved box
    s2 = mesh_scene(m)
    assert s2 is not s
    assert s2.first_hits(o, [1.0, 0.0, 0.0])[2][0, 0] == pytest.approx(-2.0)
    assert s.first_hits(o, [1.0, 0.0, 0.0])[2][0, 0] == pytest.approx(-5.0)  # the old one is unchanged
    c = m.copy()
    assert mesh_scene(c) is not s2  # a copy builds its own


def test_scene_copies_share_and_pickles_rebuild():
    m = trimesh.creation.icosphere(subdivisions=2, radius=7.0)
    s = mesh_scene(m)
    o = np.column_stack([np.full(50, -30.0), np.linspace(-6, 6, 50), np.zeros(50)])
    want = s.first(o, [1.0, 0.0, 0.0])
    assert copy.deepcopy(s) is s and copy.copy(s) is s
    s2 = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(s2.first(o, [1.0, 0.0, 0.0]), want)
    assert (want >= 0).sum() > 30


def _child_casts(q, scene, o):  # top level: a fork child runs it
    fresh = RayScene.of(trimesh.creation.icosphere(subdivisions=2, radius=7.0))
    q.put((scene.first(o, [1.0, 0.0, 0.0]).tolist(), fresh.first(o, [1.0, 0.0, 0.0]).tolist()))


@pytest.mark.skipif(not LINUX, reason="fork start method")
def test_a_forked_child_casts_on_inherited_and_new_scenes():
    scene = RayScene.of(trimesh.creation.icosphere(subdivisions=2, radius=7.0))
    o = np.column_stack([np.full(20, -30.0), np.linspace(-6, 6, 20), np.zeros(20)])
    want = scene.first(o, [1.0, 0.0, 0.0]).tolist()
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_casts, args=(q, scene, o))
    p.start()
    got = q.get(timeout=60)
    p.join(timeout=60)
    assert p.exitcode == 0
    assert list(got) == [want, want]


# ----------------------------------------------------------------------------- the segfault


@needs_tls_count
def test_the_key_counter_counts():
    """The helper the next tests rely on sees keys taken (so a leak would show)."""
    libc = ctypes.CDLL(None)
    before = free_tls_keys()
    keys = []
    for _ in range(10):
        k = ctypes.c_uint()
        assert libc.pthread_key_create(ctypes.byref(k), None) == 0
        keys.append(k.value)
    assert free_tls_keys() == before - 10
    for k in keys:
        libc.pthread_key_delete(k)
    assert free_tls_keys() == before


@needs_tls_count
def test_live_scenes_take_no_thread_local_keys():
    """64 scenes alive at once cost no key each (one embreex device per scene took one each)."""
    meshes = [trimesh.creation.icosphere(subdivisions=1, radius=1.0 + i) for i in range(64)]
    o = np.array([[-100.0, 0.0, 0.0]])
    mesh_scene(meshes[0]).first(o, [1.0, 0.0, 0.0])  # the process's device exists
    before = free_tls_keys()
    scenes = [mesh_scene(m) for m in meshes]
    assert all(s.first(o, [1.0, 0.0, 0.0])[0] >= 0 for s in scenes)
    assert free_tls_keys() >= before - 2


def test_more_live_scenes_than_the_process_has_thread_keys():
    """1100 scenes alive in one process (glibc has 1024 thread keys): cast on each, no crash."""
    code = textwrap.dedent(
        """
        import numpy as np, trimesh
        from gafd.raycast import RayScene
        box = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        o = np.array([[-100.0, 0.0, 0.0]])
        scenes = [RayScene(box.vertices * (1.0 + 0.01 * i), box.faces) for i in range(1100)]
        hits = [int(s.first(o, [1.0, 0.0, 0.0])[0] >= 0) for s in scenes]
        print("hits", sum(hits))
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-2000:]}"
    assert "hits 1100" in r.stdout


@needs_tls_count
@pytest.mark.slow
def test_design_builds_take_no_thread_local_keys():
    """Building designs (fingertips, merge, bodies, clash) with the garbage collector off leaves every
    thread-local key free: before the fix each design's meshes held an Embree device (a key) until
    collected, and a long run died when the keys ran out."""
    from gafd.design_config import load_design_config
    from gafd.pipeline import build_design, prepare

    p = prepare(load_design_config("case_study_1"))
    build_design(p, {n: 0 for n in p.names}, clash=True)  # the process's device exists
    gc.collect()
    before = free_tls_keys()
    gc.disable()
    try:
        for i in range(4):
            d = build_design(p, {n: i % 2 for n in p.names}, p.names[:: 1 - 2 * (i % 2)], p.names, clash=True)
            assert all(d.parts[n].clash is not None for n in p.names)  # the clash rays were cast
        assert free_tls_keys() >= before - 2
    finally:
        gc.enable()
