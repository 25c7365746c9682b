"""The contract of ``gafd/MultiFunctionFinger-v0`` at its edges (issue #11, items 2 and 7).

* ``check_env`` with the default arguments passes for every action-space seed: any action inside
  the action space is accepted, a masked one ends the episode with the documented penalty.
* Bad reset options and actions outside the space raise a clear GafdError naming the argument and
  its allowed range (never a raw ValueError / OverflowError / TypeError), before any state changes.

Cheap: the two case studies (stage 1-2 cached per process); no step here builds a design except
the one full check_env of the default task set, marked slow.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env, data_equivalence  # noqa: E402

import envs  # noqa: E402
from envs.multifunction_finger import MultiFunctionFingerEnv  # noqa: E402
from envs.errors import InvalidAction  # noqa: E402
from gafd.errors import ConfigError, GafdError  # noqa: E402

ID = envs.ENV_ID
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def env() -> MultiFunctionFingerEnv:
    """The case studies with every other argument at its default (K = 8: Discrete(8))."""
    return MultiFunctionFingerEnv("case_studies")


def _advance(env, seed: int, n_steps: int) -> None:
    """Reset with ``seed`` and take ``n_steps`` valid actions (the paper's decisions)."""
    env.reset(seed=seed)
    for _ in range(n_steps):
        env.step(env.baseline_action())


def _state(env):
    """What a refused call must leave unchanged."""
    return (env.phase, env.task_index, env.action_masks().tolist(), env.decisions(), env.np_random.bit_generator.state)


# ----------------------------------------------------------------------------- check_env


def test_check_env_default_arguments_every_action_seed():
    """48 action-space seeds: the checker's unseeded ``action_space.sample()`` step draws a masked
    action for some of them (the ball of case study 1 offers 7 slots of Discrete(8)); none fails."""
    u = gym.make(ID, task_set="case_studies").unwrapped
    assert u.invalid_action == "penalize"  # the default
    penalized = []
    step = u.step

    def spy(action):
        out = step(action)
        if "invalid_action" in out[4]:
            penalized.append(int(action))
        return out

    u.step = spy  # check_env calls env.step: the instance attribute is what it finds
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for seed in range(48):
            u.action_space.seed(seed)
            check_env(u, skip_render_check=seed > 0)  # the render check once (it makes a new env)
    assert penalized, "no seed drew a masked action: the test would not see the old failure"


@pytest.mark.slow
def test_check_env_default_env():
    """``check_env(gym.make(ID).unwrapped)`` exactly as a user runs it (the procedural task set:
    stage 1-2 of about eight tasks, 60-70 s on one core; its step checks land on tasks whose parts
    offer all 8 slots, so the seeds of the test above are run on the case studies)."""
    with pytest.warns(DeprecationWarning, match="out of date"):  # v1 and v2 exist: gymnasium says so, once
        u = gym.make(ID).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u.action_space.seed(0)
        check_env(u)


# ----------------------------------------------------------------------------- masked actions


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), n_steps=st.integers(0, 2), pick=st.integers(0, 7))
def test_masked_action_ends_episode_with_penalty(seed, n_steps, pick):
    env = MultiFunctionFingerEnv("case_studies", reward={"invalid_action_penalty": 2.5})
    _advance(env, seed, n_steps)
    masked = np.flatnonzero(~env.action_masks())
    if masked.size == 0:
        return
    a = int(masked[pick % masked.size])
    phase = env.phase
    obs, r, term, trunc, info = env.step(a)
    assert term and not trunc
    assert r == -2.5 and info["reward_penalty"] == -2.5
    assert info["reward_epsilon"] == info["reward_success"] == info["reward_collision_free"] == 0.0
    msg = info["invalid_action"]
    assert isinstance(msg, str) and f"action {a} is masked" in msg and phase in msg and "valid actions are" in msg
    assert info["reasons"] == [msg] and info["built"] is False and info["feasible"] is False
    assert info["phase"] == "done" == env.phase and "design" not in info and env.design is None
    assert env.observation_space.contains(obs) and not obs["phase"].any()
    with pytest.raises(InvalidAction, match="ended"):
        env.step(0)
    # the next episode is a fresh one
    obs2, info2 = env.reset(seed=seed)
    assert env.phase == "grasp" and "invalid_action" not in info2 and not obs2["grasp_choice"].any()


def test_masked_action_raise_mode_still_raises():
    env = MultiFunctionFingerEnv("case_studies", invalid_action="raise")
    env.reset(seed=0)
    masked = np.flatnonzero(~env.action_masks())
    assert masked.size
    before = _state(env)
    with pytest.raises(InvalidAction, match="masked"):
        env.step(int(masked[0]))
    assert data_equivalence(_state(env), before)


# ----------------------------------------------------------------------------- bad reset options


BAD_OPTIONS = [
    ({"task_index": "a"}, r"task_index must be an integer in 0\.\.1, got str 'a'"),
    ({"task_index": -1}, r"task_index -1 out of range \(0\.\.1\)"),
    ({"task_index": 2}, r"task_index 2 out of range \(0\.\.1\)"),
    ({"task_index": 10**30}, r"task_index 10+ out of range \(0\.\.1\)"),
    ({"task_index": 1.0}, r"task_index must be an integer in 0\.\.1, got float 1\.0"),
    ({"task_index": 1.5}, r"task_index must be an integer in 0\.\.1, got float 1\.5"),
    ({"task_index": float("nan")}, r"task_index must be an integer in 0\.\.1, got float nan"),
    ({"task_index": True}, r"task_index must be an integer in 0\.\.1, got bool True"),
    ({"task_index": np.array([1])}, r"task_index must be an integer in 0\.\.1, got ndarray"),
    ({"tsak": 1}, r"reset options 'tsak' unknown; allowed: task, task_index, save_design"),
    ({1: 0, "task_index": 0}, r"reset options 1 unknown"),
    ({"task": 5}, r"reset option task must be a DesignConfig or the name / path"),
    ({"task": "no_such_case_study"}, r"unknown design config 'no_such_case_study'"),
    ({"task": "case_study_1", "task_index": 0}, r"task and task_index both given"),
    ({"save_design": 5}, r"reset option save_design must be a folder path"),
    (["task_index", 0], r"reset options must be a dict"),
]


@pytest.mark.parametrize("options, match", BAD_OPTIONS, ids=[repr(o) for o, _ in BAD_OPTIONS])
def test_bad_reset_options_raise_clear_error_and_change_nothing(env, options, match):
    _advance(env, 3, 1)
    before = _state(env)
    with pytest.raises(ConfigError, match=match):
        env.reset(seed=99, options=options)
    assert data_equivalence(_state(env), before)  # neither the episode nor the seed moved
    env.step(env.baseline_action())  # the episode goes on


@pytest.mark.parametrize("index", [1, np.int64(1), np.int32(1), np.uint8(1), np.array(1)[()]])
def test_numpy_task_index(env, index):
    obs, info = env.reset(seed=0, options={"task_index": index})
    assert info["task_index"] == 1 and info["task"] == "case_study_2"
    ref = MultiFunctionFingerEnv("case_studies").reset(seed=0, options={"task_index": 1})[0]
    assert data_equivalence(obs, ref, exact=True)


def test_none_option_values_count_as_not_given(env):
    a = env.reset(seed=4, options={"task": None, "task_index": None, "save_design": None})
    b = env.reset(seed=4)
    assert data_equivalence(a, b, exact=True)


# ----------------------------------------------------------------------------- bad actions


OUTSIDE = [float("inf"), float("-inf"), float("nan"), -1, 8, 10**9, 10**30, -(10**30), "x", "1", np.array([2]),
           np.array([[2]]), np.array(2.0), 2.0, np.float32(2), True, np.True_, None, [1], (1,), {"a": 1}, 1 + 0j]


@pytest.mark.parametrize("action", OUTSIDE, ids=[repr(a) for a in OUTSIDE])
def test_action_outside_the_space_raises_clear_error(env, action):
    _advance(env, 1, 1)
    before = _state(env)
    with pytest.raises(InvalidAction, match=r"Discrete\(8\) \(an integer in 0\.\.7\)"):
        env.step(action)
    assert data_equivalence(_state(env), before)


@pytest.mark.parametrize("kind", [int, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint64, np.intp, lambda v: np.array(v)])
def test_numpy_integer_actions_work(env, kind):
    ref = MultiFunctionFingerEnv("case_studies")
    for e in (env, ref):
        e.reset(seed=2)
    for a in (3, 0):  # grasp slots of both parts
        want = ref.step(a)
        got = env.step(kind(a))
        assert data_equivalence(got, want, exact=True)


def _numpy_scalar(dtype):
    info = np.iinfo(dtype)
    return st.integers(max(info.min, -20), min(info.max, 20)).map(dtype)


ANY_ACTION = st.one_of(
    st.integers(-20, 20),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=4),
    st.lists(st.integers(0, 7), max_size=2),
    st.sampled_from([np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint64]).flatmap(_numpy_scalar),
    hnp.arrays(dtype=st.sampled_from([np.int64, np.int32, np.uint8, np.float64, np.bool_]),
               shape=hnp.array_shapes(min_dims=0, max_dims=2, min_side=1, max_side=2),
               elements={"min_value": 0, "max_value": 9}),
)


def _in_space(x, n: int) -> bool:
    """An integer-typed scalar (Python, numpy, or a 0-d integer array), not a bool, in 0..n-1."""
    if isinstance(x, np.ndarray):
        if x.shape != () or not np.issubdtype(x.dtype, np.integer):
            return False
        x = x[()]
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)) and 0 <= int(x) < n


@FUZZ
@given(action=ANY_ACTION, seed=st.integers(0, 50), n_steps=st.integers(0, 2))
def test_fuzz_step_accepts_the_space_and_refuses_the_rest_clearly(env, action, seed, n_steps):
    _advance(env, seed, n_steps)  # at most 2 of the 4 steps: the fuzzed step never builds a design
    n = env.action_space.n
    inside = _in_space(action, n)
    if env.action_space.contains(action) and not isinstance(action, bool):
        assert inside  # every member of the space is accepted
    mask = env.action_masks()
    before = _state(env)
    if not inside:
        with pytest.raises(InvalidAction, match=rf"Discrete\({n}\) \(an integer in 0\.\.{n - 1}\)"):
            env.step(action)
        assert data_equivalence(_state(env), before)
        return
    try:
        obs, r, term, trunc, info = env.step(action)
    except GafdError as e:  # pragma: no cover - the failure this test exists for
        pytest.fail(f"an action inside the space raised: {e!r}")
    assert env.observation_space.contains(obs) and not trunc
    if mask[int(action)]:
        assert not term and r == 0.0 and "invalid_action" not in info
    else:
        assert term and r == -env.weights.invalid_action_penalty and "invalid_action" in info
