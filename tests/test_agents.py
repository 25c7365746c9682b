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
from conftest import fake_pick  # noqa: E402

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
        assert s.designs_evaluated <= s.proposals_drawn <= 4 * SearchPolicy.MAX_DRAWS_PER_SAMPLE
        assert s.rewards[0] == pytest.approx(greedy_r)  # the first proposal is the greedy one
        assert r == pytest.approx(max(s.rewards)) and r >= greedy_r - 1e-12
        runs.append((actions, r))
    assert runs[0] == runs[1]


def test_random_search_plays_its_best_proposal_and_validates_its_arguments(env):
    s = SearchPolicy("random", 3, seed=5)
    _, r, _ = _play(env, s, 0)
    assert r == pytest.approx(max(s.rewards)) and s.designs_evaluated == len(s.rewards) == 3  # 3 distinct of 64
    assert 3 <= s.proposals_drawn <= 3 * SearchPolicy.MAX_DRAWS_PER_SAMPLE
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
    cmd = [sys.executable, "-m", "gafd.cli", "compare", "--policies", "paper_greedy,baseline,ppo,ppo_search,random,oracle", "--tasks",
           "case_study_1", "--episodes", "1", "--seed", "3", "--out", str(out), "--max-designs", "64", "--samples", "3", "--quiet"]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:  # pragma: no cover
        pytest.fail("gafd compare took more than 240 s")
    assert p.returncode == 0, p.stderr[-2000:]
    for f in ("results.json", "results.md", "reward_distribution.png", "baseline_vs_ppo.png"):
        assert (out / f).is_file(), f
    res = json.loads((out / "results.json").read_text())
    names = ["paper_greedy", "baseline", "ppo", "ppo_search", "random", "oracle"]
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
    # the one-shot rule is set against the loop (the baseline) like every other policy
    pg = res["tasks"][0]["rewards"]["paper_greedy"] - res["tasks"][0]["rewards"]["baseline"]
    assert res["gap"]["per_policy"]["paper_greedy"]["minus_baseline"] == pytest.approx(pg)
    assert res["gap"]["all_tasks"]["paper_greedy"]["minus_baseline"] == pytest.approx(pg)
    assert res["policies"]["paper_greedy"]["designs_evaluated"] == 1
    md = (out / "results.md").read_text()
    assert "| oracle |" in md and "| paper_greedy |" in md and f"{res['policies']['baseline']['mean_reward']:.3f}" in md
    assert "- paper_greedy " in md and "all 1 tasks: paper_greedy - baseline" in md


def test_cli_user_errors_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gafd.cli", "compare", "--policies", "baseline,nope", "--tasks", "case_studies",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "nope" in p.stderr


def test_oracle_with_the_pick_is_exact_while_simulating_few_designs(monkeypatch):
    """The oracle's bound (score without the pick + the pick weight) must find the same best
    design as simulating all 64; a fake, deterministic pick keeps this fast."""
    import envs.multifunction_finger as mf

    calls: list = []
    monkeypatch.setattr(mf, "simulate_design", fake_pick(calls))
    mf.clear_caches()
    e = make_env("case_studies", {**ENV, "simulate": True})
    o = OraclePolicy(max_designs=64)
    actions, r, info = _play(e, o, 0)
    assert not o.too_large and o.designs_evaluated == 64 and 1 <= o.designs_simulated < 64
    assert info["simulated"] and r == pytest.approx(o.best_reward)
    # brute force: every design with the (fake) pick
    best = -np.inf
    for seq in _all_sequences(e, 0):
        best = max(best, _play_seq(e, 0, seq))
    assert r == pytest.approx(best)
    mf.clear_caches()


def _all_sequences(env, index):
    import itertools

    env.reset(options={"task_index": index})
    u = env.unwrapped
    n = u.n_parts
    perms = list(itertools.permutations(range(n)))
    for g in itertools.product(*[range(max(len(u.slot_ranks(i)), 1)) for i in range(n)]):
        for lo in perms:
            for ro in perms:
                yield list(g) + list(lo[:-1]) + list(ro[:-1])


def _play_seq(env, index, seq):
    env.reset(options={"task_index": index})
    r = 0.0
    for a in seq:
        _, r, done, _, _ = env.step(a)
    assert done
    return r


def test_compare_in_two_processes_gives_the_same_files_as_in_one(tmp_path):
    from agents.compare import compare

    kw = dict(episodes=2, seed=1, max_designs=64, k=4, max_parts=3, progress=False, simulate=False)
    one = compare(["baseline", "random", "random_search"], "case_studies", out=tmp_path / "one", jobs=1, n_samples=2, **kw)
    two = compare(["baseline", "random", "random_search"], "case_studies", out=tmp_path / "two", jobs=2, n_samples=2, **kw)
    assert one["tasks"] == two["tasks"]
    for n in ("baseline", "random", "random_search"):
        assert one["policies"][n]["mean_reward"] == two["policies"][n]["mean_reward"]
        assert one["policies"][n]["ci95"] == two["policies"][n]["ci95"]


def test_training_workers_get_disjoint_slices_of_the_pool():
    from agents.train import load_train_config, shard_task_set

    cfg, _ = load_train_config()
    assert cfg.env.simulate, "the shipped training config trains with the MuJoCo pick in the reward"
    shards = [shard_task_set(cfg.train_tasks, cfg.env.max_parts, i, 3) for i in range(3)]
    names = [[s.task(j).name for j in range(len(s))] for s in shards]
    flat = [n for ns in names for n in ns]
    assert len(flat) == len(set(flat)) == 100  # every pool task in exactly one worker
    assert all(s.resample_infeasible for s in shards)
    assert shard_task_set("procedural:train", 3, 0, 3) == "procedural:train"  # an endless set is not sliced


def test_model_card_matches_the_shipped_checkpoint_and_evaluations():
    """The card's figures are the files' figures: it is what agents.model_card writes from them."""
    from agents import CHECKPOINT_DIR
    from agents.model_card import card

    shipped = (CHECKPOINT_DIR / "README.md").read_text()
    generated = card(CHECKPOINT_DIR)
    assert shipped.startswith(generated.rstrip()), "agents/checkpoints/README.md is stale: run python -m agents.model_card --notes ..."
    meta = json.loads((CHECKPOINT_DIR / "ppo_gafd.json").read_text())
    assert f"| steps | {meta['timesteps']} " in shipped
    for d in ("eval_test", "eval_case_studies"):
        res = json.loads((CHECKPOINT_DIR / d / "results.json").read_text())
        assert res["checkpoint"] == "agents/checkpoints/ppo_gafd.pt"
        for t in res["tasks"]:  # the oracle is an upper bound wherever it searched exhaustively
            if t.get("oracle_exact"):
                assert all(t["rewards"]["oracle"] >= r - 1e-9 for r in t["rewards"].values()), t["name"]


def test_v1_model_card_matches_its_checkpoint_validation_and_evaluations():
    """The v1 card is what agents.model_card writes from the v1 files; its validation table is the run's."""
    from agents import CHECKPOINT_DIR
    from agents.model_card import card
    from agents.policies import PPOPolicy

    d = CHECKPOINT_DIR / "v1"
    shipped = (d / "README.md").read_text()
    assert shipped.startswith(card(d).rstrip()), "agents/checkpoints/v1/README.md is stale: run python -m agents.model_card --checkpoint agents/checkpoints/v1 --notes ..."
    meta = json.loads((d / "ppo_gafd.json").read_text())
    assert meta["env_version"] == "v1" and meta["policy"] == "set" and f"| steps | {meta['timesteps']} " in shipped
    val = json.loads((d / "validation.json").read_text())
    for e in val["evaluations"]:
        assert f"| {e['timesteps']} | {e['phase']} | {e['policy_mean']:.4f} | {e['diff_mean']:+.4f} |" in shipped
    pol = PPOPolicy.load(d / "ppo_gafd.pt")  # the safe format, the set policy
    assert type(pol.policy).__name__ == "SetActorCriticPolicy"
    evals = sorted(p for p in d.glob("eval_*") if (p / "results.json").exists())
    assert evals, "no evaluation shipped with the v1 checkpoint"
    with_reference = 0
    for p in evals:
        res = json.loads((p / "results.json").read_text())
        assert res["checkpoint"] == "agents/checkpoints/v1/ppo_gafd.pt"
        assert f"### {res['task_set']} ({res['episodes']} tasks" in shipped
        bk = [n for n in res["policies"] if n.split(":")[0] == "best_known"]
        assert len(bk) <= 1
        with_reference += len(bk)
        for t in res["tasks"] if bk else []:  # best known is never below a policy on its task
            assert all(t["rewards"][bk[0]] >= r - 1e-9 for r in t["rewards"].values()), t["name"]
    assert with_reference >= 2  # the test split and the development parts have a best-known reference


def test_failure_kinds_name_how_the_baseline_loses():
    from agents.compare import failure_kinds

    built = {"built": True, "reasons": []}
    assert failure_kinds({"built": False, "reasons": ["merge: a contact below the table"]}, built)[0].startswith(
        "no finger built (merge: a contact below the table")
    base = {**built, "parts": {"a": {"epsilon_score": 0.4, "epsilon_final": 0.1, "collision_free": True, "pick_success": True},
                               "b": {"epsilon_score": 1.0, "epsilon_final": 0.2, "collision_free": False, "pick_success": False}}}
    best = {**built, "parts": {"a": {"epsilon_score": 0.9, "epsilon_final": 0.2, "collision_free": True, "pick_success": True},
                               "b": {"epsilon_score": 1.0, "epsilon_final": 0.2, "collision_free": True, "pick_success": True}}}
    kinds = failure_kinds(base, best)
    assert kinds[0] == "part unheld: b" and kinds[1] == "collision: b"
    assert kinds[2].startswith("merge spoils contact: a (0.40") and len(kinds) == 3
    assert failure_kinds(best, best) == ["smaller epsilon gains spread over the parts"]
