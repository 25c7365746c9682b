"""The near-duplicate grasp filter (gafd.grasp.distinct_grasps): equal to a brute-force reference."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.grasp import distinct_grasps, distinct_positions
from gafd.grasp_set import GraspSet


def _is_copy(g: GraspSet, o: GraspSet, dist_mm: float) -> bool:
    """Every contact of g lies within dist_mm of some contact of o on the same jaw."""
    return all(
        any(jq == jp and float(np.linalg.norm(p - q)) <= dist_mm for q, jq in zip(o.contacts, o.jaw))
        for p, jp in zip(g.contacts, g.jaw)
    )


def _reference(grasps: list[GraspSet], dist_mm: float, k: int) -> list[int]:
    """The rule written out one pair of grasp sets at a time (k >= 1)."""
    kept: list[int] = []
    for i, g in enumerate(grasps):
        if len(kept) == k:
            break
        if not (dist_mm > 0 and any(_is_copy(g, grasps[j], dist_mm) for j in kept)):
            kept.append(i)
    return kept


def _grasp(contacts: np.ndarray, jaw: np.ndarray) -> GraspSet:
    return GraspSet(
        contacts=contacts, normals=np.zeros_like(contacts), jaw=jaw, axis=np.array([1.0, 0.0, 0.0]),
        center=contacts.mean(axis=0), opening_mm=10.0, epsilon=0.1,
    )


@st.composite
def _grasp_lists(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(0, 12))
    fixed_k = draw(st.booleans())
    k0 = draw(st.integers(2, 5))
    out = []
    for _ in range(n):
        m = k0 if fixed_k else int(rng.integers(2, 6))
        jaw = np.concatenate([[-1, 1], rng.choice([-1, 1], size=m - 2)]).astype(np.int64)
        # a coarse grid: many exact ties and near-copies
        out.append(_grasp(rng.integers(0, 4, size=(m, 3)).astype(float) * 2.0, jaw))
    return out


@settings(max_examples=300, deadline=None)
@given(_grasp_lists(), st.sampled_from([0.0, -1.0, 1.0, 2.0, 2.9, 4.0, 6.0]), st.integers(1, 6))
def test_distinct_grasps_equals_brute_force(grasps, dist_mm, k) -> None:
    assert distinct_grasps(grasps, dist_mm, k) == _reference(grasps, dist_mm, k)


def test_distinct_positions_follows_the_order() -> None:
    c = np.array([[[0.0, 0, 0], [10, 0, 0]], [[0.5, 0, 0], [10.5, 0, 0]], [[0.0, 5, 0], [10, 5, 0]]])
    jaw = np.tile(np.array([-1, 1]), (3, 1))
    assert distinct_positions(np.array([1, 0, 2]), c, jaw, 1.0, 3) == [1, 2]
    assert distinct_positions(np.array([2, 0, 1]), c, jaw, 1.0, 2) == [2, 0]
    assert distinct_positions(np.array([2, 0, 1]), c, jaw, 0.0, 2) == [2, 0]
    assert distinct_grasps([], 3.0, 4) == []
