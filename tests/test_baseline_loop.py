"""The env's ``baseline`` policy plays the paper's loop; ``paper_greedy`` keeps the one-shot rules."""

from __future__ import annotations

import pytest

pytest.importorskip("gymnasium")

from agents.policies import POLICY_NAMES, BaselinePolicy, DesignScorer, PaperGreedyPolicy, make_policy  # noqa: E402
from envs.multifunction_finger import MultiFunctionFingerEnv  # noqa: E402
from gafd.design_config import DesignConfig  # noqa: E402
from gafd.errors import ConfigError  # noqa: E402
from gafd.loop import paper_loop  # noqa: E402

from test_loop import BODY_JOB  # noqa: E402


def _play(env, policy):
    obs, info = env.reset(options={"task_index": 0})
    policy.reset(env)
    actions, done = [], False
    while not done:
        mask = env.unwrapped.action_masks()
        a = policy.predict(obs, mask)
        assert mask[a]
        actions.append(a)
        obs, r, done, _, info = env.step(a)
    return actions, r, info


@pytest.fixture(scope="module")
def env():
    e = MultiFunctionFingerEnv([DesignConfig.model_validate(BODY_JOB)], k=8, max_parts=3)
    yield e
    e.close()


def test_baseline_plays_the_loops_feasible_design_where_the_one_shot_rule_fails(env) -> None:
    g_actions, g_r, g_info = _play(env, PaperGreedyPolicy())
    assert not g_info["feasible"]  # precondition: the one-shot design fails on this job
    b = BaselinePolicy()
    b_actions, b_r, b_info = _play(env, b)
    assert b_info["feasible"] and b_info["built"] and b_r > g_r
    assert b.designs_evaluated == b.loop.designs_evaluated >= 2
    u = env.unwrapped
    # the loop ran over the env's distinct slots, and the env built exactly the loop's final design
    ranks = {n: u.slot_ranks(i) for i, n in enumerate(u.features.names)}
    direct = paper_loop(u.prepared, candidates=ranks)
    assert [a.choices for a in direct.attempts] == [a.choices for a in b.loop.attempts]
    choice, left, right = u.decisions()
    assert choice == b.loop.final.choices and {"left": left, "right": right} == b.loop.design.order
    # a bound of one attempt is the one-shot rule
    one = BaselinePolicy(max_attempts=1)
    assert _play(env, one)[0] == g_actions and one.designs_evaluated == 1


def test_paper_greedy_is_the_old_baseline(env) -> None:
    actions, _, _ = _play(env, PaperGreedyPolicy())
    assert actions == DesignScorer().baseline_sequence(env.unwrapped)
    assert PaperGreedyPolicy().designs_evaluated == 1


def test_make_policy_knows_both() -> None:
    assert {"baseline", "paper_greedy"} <= set(POLICY_NAMES)
    assert type(make_policy("baseline")) is BaselinePolicy
    assert type(make_policy("paper_greedy")) is PaperGreedyPolicy
    with pytest.raises(ConfigError, match="max_attempts"):
        BaselinePolicy(max_attempts=0)
