"""Speed work on the pick's geometry (issue 14) that must not change what is built."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from gafd.sim import geometry as geometry_mod
from gafd.sim.geometry import DecompositionSettings, GeometryCache, collision_geometry, part_geometry


def _slot_block() -> trimesh.Trimesh:
    """A block with a slot through it: an extrusion (exact prisms)."""
    slot = trimesh.creation.box(extents=[10.0, 30.0, 12.0])
    slot.apply_translation([0.0, 0.0, 8.0])
    part = trimesh.creation.box(extents=[30.0, 20.0, 16.0])
    part.apply_translation([0.0, 0.0, 8.0])
    return part.difference(slot, engine="manifold")


def _dimpled_block() -> trimesh.Trimesh:
    """A block with spherical dimples in both side faces: neither convex nor an extrusion."""
    part = trimesh.creation.box(extents=[30.0, 20.0, 16.0])
    part.apply_translation([0.0, 0.0, 8.0])
    for x in (-15.0, 15.0):
        s = trimesh.creation.icosphere(subdivisions=2, radius=5.0)
        s.apply_translation([x, 0.0, 8.0])
        part = part.difference(s, engine="manifold")
    return part


def _counting(monkeypatch) -> dict[str, int]:
    calls = {"is_convex": 0, "prism_pieces": 0}
    for name in calls:
        real = getattr(geometry_mod, name)

        def counted(*a, _real=real, _name=name, **k):
            calls[_name] += 1
            return _real(*a, **k)

        monkeypatch.setattr(geometry_mod, name, counted)
    return calls


@pytest.mark.parametrize("make, method", [(trimesh.creation.icosphere, "hull"), (_slot_block, "prism")])
def test_hull_and_prism_parts_are_built_once_whatever_the_fingers(make, method, tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    part = make()
    T = np.eye(4)
    T[:3, 3] = part.bounds.mean(axis=0)
    cache = GeometryCache()
    calls = _counting(monkeypatch)
    first = part_geometry(part, T, -8.0, 8.0, cache=cache)
    n_first = dict(calls)
    again = part_geometry(part, T, -6.0, 5.0, cache=cache)  # another design's fingers
    assert first.method == again.method == method
    assert again.cache_hit
    assert calls == n_first  # neither convexity nor extrusion tested again
    fine = DecompositionSettings(rel_tolerance=0.01, max_pieces=24)
    whole = collision_geometry(part, dataclasses.replace(fine, max_pieces=48), cache=GeometryCache())
    assert len(again.pieces) == len(whole.pieces)
    for a, b in zip(again.pieces, whole.pieces):
        np.testing.assert_array_equal(a, b)


def test_split_part_verdict_is_kept_and_pieces_unchanged(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    part = _dimpled_block()
    T = np.eye(4)
    T[:3, 3] = part.bounds.mean(axis=0)
    cache = GeometryCache()
    calls = _counting(monkeypatch)
    first = part_geometry(part, T, -8.0, 8.0, cache=cache)
    assert first.method == "split" and set(first.regions) >= {"left", "right"}
    n_first = dict(calls)
    assert n_first["is_convex"] >= 1
    other = part_geometry(part, T, -9.0, 7.5, cache=cache)  # another design: new cuts, no new tests
    assert other.method == "split" and not other.cache_hit
    assert calls == n_first
    fresh = part_geometry(part, T, -9.0, 7.5, cache=GeometryCache(), use_cache=False)
    assert len(other.pieces) == len(fresh.pieces)
    for a, b in zip(other.pieces, fresh.pieces):
        np.testing.assert_array_equal(a, b)
