"""Agents: the shipped PPO checkpoint, the baseline, random and oracle policies, ``gafd compare``.

No training here (the shipped checkpoint is loaded). Everything runs on the case studies, whose
2-part tasks have 4 x 4 grasp slots x 2 x 2 orders = 64 designs with K = 4.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from agents import DEFAULT_CHECKPOINT  # noqa: E402
from agents.policies import BaselinePolicy, OraclePolicy, PPOPolicy, RandomPolicy, SearchPolicy, make_policy, n_designs  # noqa: E402
from agents.train import make_env  # noqa: E402

ENV = {"k": 4, "max_parts": 3}


def _play(env, policy, index):
    obs, info = env.reset(options={"task_index": index})
    policy.reset(env)
    actions, done = [], False
    while not done:
        mask = env.unwrapped.action_masks()
        a = policy.predict(obs, mask)
        assert isinstance(a, int) and mask[a], f"{policy.name} chose masked action {a} (mask {mask})"
        actions.append(a)
        obs, r, done, _, info = env.step(a)
    return actions, r, info


@pytest.fixture(scope="module")
def env():
    e = make_env("case_studies", ENV)
    yield e
    e.close()


def test_shipped_checkpoint_plays_unmasked_actions_to_a_finished_design(env):
    assert DEFAULT_CHECKPOINT.exists() and DEFAULT_CHECKPOINT.stat().st_size < 5 * 2**20
    pol = PPOPolicy.load(DEFAULT_CHECKPOINT)
    assert pol.env_kwargs.get("k") == ENV["k"] and pol.env_kwargs.get("max_parts") == ENV["max_parts"]
    pool = make_env(str(Path(__file__).resolve().parents[1] / "configs" / "train" / "pool_test.yaml"), ENV)
    for e, idx in ((env, 0), (env, 1), (pool, 0)):
        actions, r, info = _play(e, pol, idx)
        n = info["n_parts"]
        assert len(actions) == 3 * n - 2
        assert e.unwrapped.phase == "done" and info["built"] and np.isfinite(r)
        choice, left, right = e.unwrapped.decisions()
        assert sorted(left) == sorted(right) == sorted(choice)


def test_baseline_is_deterministic_and_is_the_papers_rule(env):
    a1, r1, _ = _play(env, BaselinePolicy(), 0)
    a2, r2, _ = _play(env, BaselinePolicy(), 0)
    assert a1 == a2 and r1 == r2
    assert a1[:2] == [0, 0]  # best-epsilon slot for both parts


def test_random_is_seeded(env):
    runs = [_play(env, RandomPolicy(seed=s), 1)[0] for s in (3, 3, 4, 5, 6)]
    assert runs[0] == runs[1]
    assert any(r != runs[0] for r in runs[2:])


def test_oracle_flags_tasks_that_are_too_large(env):
    env.reset(options={"task_index": 0})
    assert n_designs(env) == 64
    o = OraclePolicy(max_designs=10)
    actions, r, _ = _play(env, o, 0)
    assert o.too_large and o.designs_evaluated == 0
    assert actions == _play(env, BaselinePolicy(), 0)[0]


def test_ppo_search_is_never_below_the_greedy_ppo_and_is_reproducible(env):
    ppo = PPOPolicy.load(DEFAULT_CHECKPOINT)
    greedy_actions, greedy_r, _ = _play(env, ppo, 1)
    runs = []
    for _ in range(2):
        s = SearchPolicy("ppo", 4, seed=0, ppo=ppo)
        actions, r, info = _play(env, s, 1)
        assert info["built"] and 1 <= s.designs_evaluated <= 4 and len(s.rewards) == s.designs_evaluated
        assert s.rewards[0] == pytest.approx(greedy_r)  # the first proposal is the greedy one
        assert r == pytest.approx(max(s.rewards)) and r >= greedy_r - 1e-12
        runs.append((actions, r))
    assert runs[0] == runs[1]


def test_random_search_plays_its_best_proposal_and_validates_its_arguments(env):
    s = SearchPolicy("random", 3, seed=5)
    _, r, _ = _play(env, s, 0)
    assert r == pytest.approx(max(s.rewards)) and s.designs_evaluated == len(s.rewards) <= 3
    from gafd.errors import ConfigError

    with pytest.raises(ConfigError, match="n_samples"):
        SearchPolicy("random", 0)
    with pytest.raises(ConfigError, match="proposer"):
        SearchPolicy("greedy", 2)
    with pytest.raises(ConfigError, match="needs a PPO checkpoint"):
        SearchPolicy("ppo", 2)
    with pytest.raises(ConfigError, match="unknown policy"):
        make_policy("ppo_serach")


@pytest.mark.slow
def test_gafd_compare_writes_consistent_files(tmp_path):
    out = tmp_path / "cmp"
    cmd = [sys.executable, "-m", "gafd.cli", "compare", "--policies", "baseline,ppo,ppo_search,random,oracle", "--tasks",
           "case_study_1", "--episodes", "1", "--seed", "3", "--out", str(out), "--max-designs", "64", "--samples", "3", "--quiet"]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:  # pragma: no cover
        pytest.fail("gafd compare took more than 240 s")
    if p.returncode != 0 and "No module named gafd.cli" in p.stderr:  # pragma: no cover
        pytest.skip("gafd.cli not runnable as a module")
    assert p.returncode == 0, p.stderr[-2000:]
    for f in ("results.json", "results.md", "reward_distribution.png", "baseline_vs_ppo.png"):
        assert (out / f).is_file(), f
    res = json.loads((out / "results.json").read_text())
    names = ["baseline", "ppo", "ppo_search", "random", "oracle"]
    assert set(res["policies"]) == set(names)
    for n in names:
        s = res["policies"][n]
        for key in ("mean_reward", "ci95", "success_rate", "collision_free_rate", "mean_epsilon_final", "designs_evaluated", "seconds_per_task"):
            assert key in s, (n, key)
        per_task = [t["rewards"][n] for t in res["tasks"]]
        assert s["mean_reward"] == pytest.approx(np.mean(per_task))
        assert s["ci95"][0] <= s["mean_reward"] + 1e-12 <= s["ci95"][1] + 2e-12
    for t in res["tasks"]:
        assert t["oracle_exact"] and t["oracle_designs"] == 64
        for n in names:
            assert t["rewards"]["oracle"] >= t["rewards"][n] - 1e-9, (t["name"], n)
    assert res["policies"]["oracle"]["designs_evaluated"] == 64
    assert res["policies"]["baseline"]["designs_evaluated"] == 1
    assert 1 <= res["policies"]["ppo_search"]["designs_evaluated"] <= 3
    for t in res["tasks"]:
        assert t["rewards"]["ppo_search"] >= t["rewards"]["ppo"] - 1e-9
    g = res["gap"]["per_policy"]["ppo_search"]
    assert g["designs_fraction_of_oracle"] == pytest.approx(res["policies"]["ppo_search"]["designs_evaluated"] / 64)
    assert g["minus_baseline"] == pytest.approx(res["tasks"][0]["rewards"]["ppo_search"] - res["tasks"][0]["rewards"]["baseline"])
    md = (out / "results.md").read_text()
    assert "| oracle |" in md and f"{res['policies']['baseline']['mean_reward']:.3f}" in md


def test_cli_user_errors_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gafd.cli", "compare", "--policies", "baseline,nope", "--tasks", "case_studies",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    if "No module named gafd.cli" in p.stderr:  # pragma: no cover
        pytest.skip("gafd.cli not runnable as a module")
    assert p.returncode == 2 and "nope" in p.stderr
