"""The pieces the environment is made of, alone: the paper's next part (gafd.candidates.paper_next),
the episode state's transitions and the observation space (envs.observation). Fast: no pipeline."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.candidates import ACTION_FEATURES, CANDIDATE_FEATURES, PART_FEATURES, paper_next
from gafd.multifunction import paper_order
from envs.observation import EpisodeState, observation_shapes, observation_space


def _features(ap_as: dict[str, list[tuple[tuple[float, float], tuple[float, float]]]]):
    """A stand-in for TaskFeatures: per part its slots' (Ap left, right) and (As left, right)."""
    return SimpleNamespace(
        names=list(ap_as),
        candidates=[[SimpleNamespace(ap=ap, as_=as_) for ap, as_ in slots] for slots in ap_as.values()],
    )


def test_paper_next_follows_the_chosen_slots_and_skips_placed_parts():
    tf = _features({
        "gear": [((38.0, 300.0), (38.0, 300.0))],
        "ball": [((230.0, 10.0), (241.0, 10.0)), ((1.0, 1.0), (1.0, 1.0))],
    })
    assert paper_next(tf, [0, 0], "left", []) == 1  # ball: larger Ap on the left jaw
    assert paper_next(tf, [0, 0], "right", []) == 0  # gear: larger Ap on the right jaw
    assert paper_next(tf, [0, 0], "left", [1]) == 0  # ball placed: gear next
    assert paper_next(tf, [0, 1], "left", []) == 0  # ball's slot 1 has a tiny Ap
    tie = _features({"ball": [((169.0, 0.0), (174.0, 0.0))], "gear": [((169.0, 0.0), (169.0, 0.0))]})
    assert paper_next(tie, [0, 0], "left", []) == 1  # equal Ap: the smaller As first
    empty = _features({"a": [], "b": [((5.0, 5.0), (5.0, 5.0))]})
    assert paper_next(empty, [0, 0], "left", []) == 1  # a part without grasp sets counts as (0, 0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 500), st.floats(0, 500)), min_size=1, max_size=6), st.data())
def test_paper_next_is_the_first_unplaced_part_of_paper_order(aps, data):
    names = [f"p{i}" for i in range(len(aps))]
    tf = _features({n: [((ap, ap), (as_, as_))] for n, (ap, as_) in zip(names, aps)})
    placed = data.draw(st.lists(st.sampled_from(range(len(names))), unique=True, max_size=len(names) - 1))
    order = [names.index(n) for n in paper_order({n: v for n, v in zip(names, aps)})]
    assert paper_next(tf, [0] * len(names), "left", placed) == next(i for i in order if i not in placed)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_episode_state_takes_3n_minus_2_decisions_and_forces_each_last_part(n):
    s = EpisodeState(max_parts=5, k=4)
    s.choice, s.done = [-1] * n, False
    steps = 0
    while s.phase < 3:
        if s.phase == 0:
            a = steps % 4
        else:  # place the highest unplaced part next
            a = max(i for i in range(n) if i not in s.orders[s.jaw])
        s.apply(a, n)
        steps += 1
    assert steps == 3 * n - 2
    assert s.choice == [i % 4 for i in range(n)] and s.g_choice.sum() == n
    assert s.orders["left"] == s.orders["right"] == list(range(n - 1, -1, -1))
    for jaw in range(2):  # order[jaw, position, part] one-hot
        assert np.array_equal(s.g_order[jaw, :n, :n], np.eye(n)[::-1])
    assert s.phase_name == "done" and s.jaw is None


def test_observation_space_bounds_follow_the_feature_tables():
    shapes = observation_shapes(3, 4, 4)
    space = observation_space(shapes)
    assert set(space.spaces) == set(shapes)
    for key, shape in shapes.items():
        assert space[key].shape == (int(np.prod(shape)),) and space[key].dtype == np.float32
    lo = space["candidates"].low.reshape(shapes["candidates"])
    hi = space["parts"].high.reshape(shapes["parts"])
    assert np.array_equal(lo[2, 3], [f[1] for f in CANDIDATE_FEATURES])
    assert np.array_equal(hi[1], [f[2] for f in PART_FEATURES])
    assert shapes["action_features"] == (4, len(ACTION_FEATURES))
    assert np.array_equal(space["order"].high, np.ones(18, np.float32))
