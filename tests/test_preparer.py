"""The Preparer: the pipeline's stage 1-2 caches as an object (hits and misses through stats,
a file changed on disk is read again, two Preparers are independent)."""

from __future__ import annotations

import os

import trimesh

from gafd.design_config import DesignConfig, GraspStage, PartSpec, ShapeSpec
from gafd.pipeline import Preparer, default_preparer, prepare, prepare_part


def _cfg(*parts: PartSpec) -> DesignConfig:
    return DesignConfig(name="t", parts=list(parts), grasp=GraspStage(n_points=60, top=3))


BALL = PartSpec(name="ball", shape=ShapeSpec(kind="ball", params={"diameter": 30}))


def test_second_prepare_hits_both_caches() -> None:
    p = Preparer()
    a = prepare(_cfg(BALL), preparer=p)
    s = p.stats()
    assert (s["meshes"].misses, s["meshes"].hits, s["rankings"].misses, s["rankings"].hits) == (1, 0, 1, 0)
    b = prepare(_cfg(BALL), preparer=p)
    s = p.stats()
    assert (s["meshes"].hits, s["rankings"].hits, s["rankings"].size) == (1, 1, 1)
    assert b.parts["ball"].ranking is a.parts["ball"].ranking
    p.clear()
    assert p.stats()["rankings"].size == 0 and p.stats()["meshes"].hits == 0


def test_prepare_part_reports_the_hit() -> None:
    p = Preparer()
    prep = prepare(_cfg(BALL), preparer=p)
    from gafd.pipeline import grasp_params

    cfg = prep.config
    args = (BALL, prep.gripper, prep.materials, cfg.finger_material, grasp_params(cfg, prep.gripper))
    assert prepare_part(*args, preparer=p)[2] is True
    assert prepare_part(*args, preparer=Preparer())[2] is False


def test_two_preparers_are_independent() -> None:
    a, b = Preparer(), Preparer()
    prepare(_cfg(BALL), preparer=a)
    assert b.stats()["rankings"].size == 0 and b.stats()["meshes"].misses == 0
    prepare(_cfg(BALL), preparer=b)
    assert a.stats()["rankings"].hits == 0 and b.stats()["rankings"].misses == 1
    assert a is not default_preparer() and default_preparer() is default_preparer()


def test_a_file_changed_on_disk_is_read_again(tmp_path) -> None:
    f = tmp_path / "part.stl"
    trimesh.creation.box(extents=(30, 20, 20)).export(f)
    spec = PartSpec(name="box", file=str(f))
    p = Preparer()
    first = prepare(_cfg(spec), preparer=p).parts["box"].part
    again = prepare(_cfg(spec), preparer=p).parts["box"].part
    assert again is first and p.stats()["meshes"].hits == 1
    trimesh.creation.box(extents=(40, 20, 20)).export(f)
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10_000_000))  # a later mtime even on a coarse clock
    changed = prepare(_cfg(spec), preparer=p).parts["box"].part
    assert p.stats()["meshes"].misses == 2 and p.stats()["rankings"].misses == 2
    assert abs(float(changed.mesh.extents.max()) - 40.0) < 1e-6


def test_resize_bounds_the_caches() -> None:
    p = Preparer(mesh_cache_size=1, ranking_cache_size=1)
    prepare(_cfg(BALL), preparer=p)
    prepare(_cfg(PartSpec(name="cube", shape=ShapeSpec(kind="box", params={"size_x": 30, "size_y": 20, "size_z": 20}))), preparer=p)
    s = p.stats()
    assert s["meshes"].size == 1 and s["rankings"].size == 1 and s["rankings"].evictions == 1
    p.resize(rankings=0)
    assert p.stats()["rankings"].size == 0 and p.stats()["rankings"].maxsize == 0
