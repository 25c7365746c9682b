"""The exact oracle, beam search and best-known policies (agents/search.py).

Small tasks (K = 2) keep brute force affordable: a 2-part case study has 2 x 2 slots x 2 x 2
orders = 16 designs.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from agents.policies import BaselinePolicy, RandomPolicy, make_policy  # noqa: E402
from agents.search import BeamSearchPolicy, BestKnownPolicy, ExactOraclePolicy, FactoredTask, design_sequence  # noqa: E402
from agents.train import make_env  # noqa: E402
from gafd.errors import ConfigError  # noqa: E402

SMALL = {"k": 2, "max_parts": 3}


def _play(env, policy, index):
    obs, info = env.reset(options={"task_index": index})
    policy.reset(env)
    done = False
    while not done:
        mask = env.unwrapped.action_masks()
        a = policy.predict(obs, mask)
        assert mask[a]
        obs, r, done, _, info = env.step(a)
    return r, info


def _designs(u):
    slots = [range(len(c)) for c in u.features.candidates]
    perms = list(itertools.permutations(range(u.n_parts)))
    for g in itertools.product(*slots):
        for lo in perms:
            for ro in perms:
                yield g, lo, ro


def _play_seq(env, index, seq):
    env.reset(options={"task_index": index})
    for a in seq:
        _, r, done, _, _ = env.step(a)
    assert done
    return r


@pytest.fixture(scope="module")
def small_env():
    e = make_env("case_studies", SMALL)
    yield e
    e.close()


@pytest.mark.slow
def test_factored_rewards_are_the_envs_on_every_design(small_env):
    """Each jaw's orders merged once and combined give exactly the env's reward on all 16 designs,
    and the oracle plays their maximum while building only a few of them whole."""
    env = small_env
    env.reset(options={"task_index": 0})
    u = env.unwrapped
    ft = FactoredTask(u)
    brute = {}
    for g, lo, ro in _designs(u):
        seq = design_sequence(g, lo, ro)
        r_env = _play_seq(env, 0, seq)
        env.reset(options={"task_index": 0})
        r, built = ft.reward_no_pick(g, lo, ro, ft.epsilon_score(g, lo, ro))
        assert r == r_env, (seq, r, r_env)
        brute[tuple(seq)] = r_env
    assert len(brute) == 16 and ft.jaw_merges == 4 * 2 * 2  # one merge per choice, jaw and order, not per design
    assert len(set(brute.values())) > 1  # the task discriminates between designs
    o = ExactOraclePolicy()
    r, _ = _play(env, o, 0)
    assert r == max(brute.values()) == o.best_reward == o.search_reward
    assert o.designs_evaluated == 16 and 1 <= o.designs_built < 16


@pytest.mark.slow
def test_oracle_with_the_pick_is_exact_and_simulates_only_where_the_bound_can_win(monkeypatch):
    import zlib

    import envs.multifunction_finger as mf

    calls = []

    def fake_pick(design, names=None):
        calls.append(1)
        return {n: {"success": bool(zlib.crc32(f"{n}:{pd.grasp_index}:{design.order}".encode()) % 3)}
                for n, pd in design.parts.items() if names is None or n in names}

    monkeypatch.setattr(mf, "simulate_design", fake_pick)
    mf.clear_caches()
    try:
        env = make_env("case_studies", {**SMALL, "simulate": True})
        env.reset(options={"task_index": 1})
        best = max(_play_seq(env, 1, design_sequence(*d)) for d in _designs(env.unwrapped))
        o = ExactOraclePolicy()
        r, info = _play(env, o, 1)
        assert info["simulated"] and r == best == o.best_reward
        assert 1 <= o.designs_simulated < 16
    finally:
        mf.clear_caches()


@pytest.mark.slow
def test_the_oracle_is_never_below_any_policy_on_two_and_three_part_tasks():
    """On the case studies (2 parts) and a 3-part procedural task (K = 2: 4 x 36 or more designs):
    the exact oracle >= baseline, random, beam search; and the old enumerating oracle, where it
    searches, agrees with it."""
    for spec, index in (("case_studies", 0), ("case_studies", 1), ("procedural:test", 0)):
        env = make_env(spec, SMALL)
        env.reset(options={"task_index": index})
        if spec.startswith("procedural"):
            assert env.unwrapped.n_parts == 3
        o = ExactOraclePolicy()
        r_o, _ = _play(env, o, index)
        assert r_o == o.best_reward == o.search_reward  # the factored reward is the env's
        for pol in (BaselinePolicy(), RandomPolicy(0), RandomPolicy(1), BeamSearchPolicy(2)):
            r, _ = _play(env, pol, index)
            assert r_o >= r - 1e-12, (spec, index, pol.name, r, r_o)
        if env.unwrapped.n_parts == 2:
            r_e, _ = _play(env, make_policy("oracle_enum", max_designs=64), index)
            assert r_e == r_o


def test_beam_search_is_at_least_the_baseline_and_counts_its_designs(small_env):
    env = small_env
    r_b, _ = _play(env, BaselinePolicy(), 0)
    for width in (1, 3):
        b = BeamSearchPolicy(width)
        r, _ = _play(env, b, 0)
        assert r >= r_b and r == b.best_reward
        assert 1 <= b.designs_evaluated <= 16
    capped = BeamSearchPolicy(4, budget=3)
    _play(env, capped, 0)
    assert capped.designs_evaluated <= 3
    with pytest.raises(ConfigError):
        BeamSearchPolicy(0)


def test_best_known_above_the_exact_limit_searches_within_its_budget(small_env):
    """With exact_parts = 1 a 2-part task goes to the beam + local search: never below the
    baseline, within its budget, and it says it was not exact."""
    env = small_env
    r_b, _ = _play(env, BaselinePolicy(), 1)
    bk = BestKnownPolicy(width=2, budget=8, exact_parts=1)
    r, _ = _play(env, bk, 1)
    assert not bk.exact and r >= r_b and bk.designs_evaluated <= 8
    exact = BestKnownPolicy(exact_parts=3)
    r_x, _ = _play(env, exact, 1)
    assert exact.exact and r_x >= r


def test_make_policy_knows_the_search_policies():
    assert isinstance(make_policy("oracle"), ExactOraclePolicy)
    assert isinstance(make_policy("beam_search", n_samples=3), BeamSearchPolicy) and make_policy("beam_search", n_samples=3).width == 3
    assert isinstance(make_policy("best_known"), BestKnownPolicy)
    o = ExactOraclePolicy(max_parts=1)
    env = make_env("case_studies", SMALL)
    env.reset(options={"task_index": 0})
    o.reset(env)
    assert o.too_large and o.designs_evaluated == 0
    with pytest.raises(ConfigError):
        ExactOraclePolicy(max_parts=0)
    assert np.isfinite(_play(env, o, 0)[0])
