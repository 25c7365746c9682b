"""``gafd compare`` for issue 15's comparison: budgeted policy names, paired comparisons, group
tables, best known never below a policy, the pick only where its bound can win, the development
parts as task sets and a v1 set-policy checkpoint."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.compare import (GROUP_KEYS, _comparisons, _groups, best_of_task, check_policy_names, comparison_pairs,
                            table_order, task_groups)
from agents.policies import split_policy_name
from agents.stats import mean_ci
from gafd.errors import ConfigError

from conftest import SKIP_REASON, WORKPIECES, fake_pick

ROOT = Path(__file__).resolve().parents[1]


def test_policy_names_take_budgets_and_bad_ones_are_refused():
    assert split_policy_name("ppo_search:4") == ("ppo_search", 4)
    assert split_policy_name("beam_search:8") == ("beam_search", 8)
    assert split_policy_name("random") == ("random", None)
    for bad, msg in (("ppo:4", "only"), ("random_search:0", ">= 1"), ("random_search:x", ">= 1"), ("nope:3", "unknown policy"),
                     ("baseline:2", "only")):
        with pytest.raises(ConfigError, match=msg):
            split_policy_name(bad)
    # a bare search name takes --samples: it is the same policy as NAME:samples
    with pytest.raises(ConfigError, match="twice"):
        check_policy_names(["random_search", "random_search:8"], 8)
    assert check_policy_names(["random_search", "random_search:4"], 8) == ["random_search", "random_search:4"]
    assert table_order(["best_known", "random_search:8", "ppo", "random_search:4", "baseline", "beam_search:8", "paper_greedy"]) == [
        "baseline", "paper_greedy", "ppo", "random_search:4", "random_search:8", "beam_search:8", "best_known"]
    pairs = comparison_pairs(["baseline", "paper_greedy", "ppo", "ppo_search:4", "ppo_search:8", "random", "random_search:4",
                              "random_search:8"], 8)
    assert set(pairs) == {("ppo", "baseline"), ("ppo", "paper_greedy"), ("ppo", "random"),
                          ("ppo_search:4", "random_search:4"), ("ppo_search:8", "random_search:8")}


def test_make_policy_reads_the_budget_from_the_name():
    from agents.policies import make_policy

    assert make_policy("random_search:3", n_samples=8).n_samples == 3
    assert make_policy("random_search", n_samples=5).n_samples == 5
    assert make_policy("beam_search:2").width == 2
    assert make_policy("best_known:300").budget == 300 and make_policy("best_known").budget == 2000


def _fake(rng: np.random.Generator, names: list[str], n_tasks: int):
    """Synthetic episodes and task rows (rewards only: what the summaries read)."""
    fams = ["ball", "box", "real", "spur_gear"]
    rows, per = [], {n: [] for n in names}
    for j in range(n_tasks):
        k = int(rng.integers(2, 7))
        rows.append({"index": j, "name": f"t{j}", "n_parts": k, "families": [fams[int(rng.integers(4))] for _ in range(k)],
                     "gripper": ["yumi", "robotiq"][int(rng.integers(2))]})
        for n in names:
            per[n].append({"reward": float(rng.normal()), "designs_evaluated": int(rng.integers(1, 9)), "seconds": float(rng.uniform(0, 2))})
    return per, rows


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.integers(3, 25))
def test_comparisons_are_paired_on_the_same_tasks(seed, n_tasks):
    names = ["baseline", "ppo", "random", "ppo_search:4", "random_search:4", "best_known"]
    per, rows = _fake(np.random.default_rng(seed), names, n_tasks)
    c = _comparisons(per, rows, names, 8, seed=3)
    R = {n: np.array([e["reward"] for e in per[n]]) for n in names}
    for key, (a, b) in (("ppo - random", ("ppo", "random")), ("ppo - baseline", ("ppo", "baseline")),
                        ("ppo_search:4 - random_search:4", ("ppo_search:4", "random_search:4"))):
        p = c["pairs"][key]
        d = R[a] - R[b]
        assert p["n_tasks"] == n_tasks and p["mean_diff"] == pytest.approx(d.mean())
        assert p["ci95"] == mean_ci(d, 3)  # the CI of the per-task differences, not of two separate means
        assert p["a_better"] + p["b_better"] <= n_tasks and p["a_better"] == int(np.sum(d > 1e-9))
        lo, hi = p["ci95"]
        assert p["excludes_0"] == bool(math.isfinite(lo) and (lo > 0 or hi < 0))
    sh = c["share_of_best_known"]["ppo"]
    assert sh["minus_best_known"] == pytest.approx((R["ppo"] - R["best_known"]).mean())
    if R["best_known"].mean() > 1e-12:
        assert sh["share"] == pytest.approx(R["ppo"].mean() / R["best_known"].mean())
    assert c["share_of_best_known"]["best_known"]["tasks_at_best_known"] == n_tasks


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 30))
def test_group_tables_sum_to_the_whole(seed, n_tasks):
    names = ["baseline", "ppo", "random"]
    per, rows = _fake(np.random.default_rng(seed), names, n_tasks)
    g = _groups(per, rows, names, 8, seed=0)
    assert set(g) == set(GROUP_KEYS)
    for key in ("n_parts", "gripper"):  # partitions: every task in exactly one group
        pos = sorted(j for d in g[key].values() for j in d["task_positions"])
        assert pos == list(range(n_tasks))
        for n in names:
            total = sum(d["n_tasks"] * d["policies"][n]["mean_reward"] for d in g[key].values())
            assert total == pytest.approx(sum(e["reward"] for e in per[n]))
    # families: a task is in the group of each distinct family it holds, once
    members = {j: {f for f, d in g["family"].items() if j in d["task_positions"]} for j in range(n_tasks)}
    assert members == {j: set(r["families"]) for j, r in enumerate(rows)}
    assert sum(d["n_tasks"] for d in g["family"].values()) == sum(len(set(r["families"])) for r in rows)
    assert list(task_groups(rows, "n_parts")) == sorted(task_groups(rows, "n_parts"), key=int)


def test_best_known_takes_a_better_design_of_another_policy_and_keeps_its_own_counts():
    eps = {"baseline": {"reward": 1.2, "designs_evaluated": 3, "decisions": "b"},
           "ppo": {"reward": 1.9, "designs_evaluated": 1, "decisions": "p"},
           "best_known": {"reward": 1.5, "designs_evaluated": 400, "designs_simulated": 7, "seconds": 9.0, "cpu_seconds": 8.0,
                          "seconds_split": {}, "too_large": False, "decisions": "k"}}
    bk = best_of_task(eps)
    assert bk["reward"] == 1.9 and bk["decisions"] == "p" and bk["best_from"] == "ppo" and bk["search_reward"] == 1.5
    assert bk["designs_evaluated"] == 400 and bk["seconds"] == 9.0
    eps["ppo"]["reward"] = 1.5  # a tie keeps best_known's own design
    assert best_of_task(eps)["best_from"] == "best_known"
    eps["best_known:300"] = eps.pop("best_known")  # with a budget in its name
    eps["ppo"]["reward"] = 1.7
    assert best_of_task(eps, "best_known:300")["best_from"] == "ppo"


def test_beam_search_picks_only_where_the_bound_can_win_and_finds_the_best_it_built(monkeypatch):
    """With the pick in the reward the beam steers by the no-pick reward; the answer must be the
    best, under the whole reward, of the designs it built (checked by picking every one of them),
    with fewer picks than designs (a fake, deterministic pick keeps this fast)."""
    import envs.multifunction_finger as mf
    from agents.search import BeamSearchPolicy, _Evaluator
    from agents.train import make_env

    calls: list[int] = []
    monkeypatch.setattr(mf, "simulate_design", fake_pick(calls))
    mf.clear_caches()
    env = make_env("case_studies", {"k": 4, "max_parts": 3, "simulate": True})
    env.reset(options={"task_index": 0})
    pol = BeamSearchPolicy(2)
    pol.reset(env)
    seqs = []
    ev = _Evaluator(pol._scorer, env.unwrapped)
    # the same beam again (memoised builds), then every design it built, picked
    from agents.search import beam_search

    beam_search(ev, 3 * env.unwrapped.n_parts - 2, 2)
    seqs = list(ev.memo)
    full = [pol._scorer.score(env.unwrapped, list(t))[0] for t in seqs]
    assert pol.designs_evaluated == len(seqs) >= 4
    assert 1 <= pol.designs_simulated < len(seqs)
    assert pol.best_reward == pytest.approx(max(full))
    r, done = 0.0, False
    obs, _ = env.reset(options={"task_index": 0})
    pol.reset(env)
    while not done:
        obs, r, done, _, info = env.step(pol.predict(obs, env.unwrapped.action_masks()))
    assert info["simulated"] and r == pytest.approx(max(full))
    mf.clear_caches()


def test_compare_best_known_is_never_below_a_policy_and_the_tables_are_written(tmp_path):
    from agents.compare import compare

    pols = ["baseline", "paper_greedy", "random", "random_search:2", "random_search:3", "beam_search:2", "best_known:50"]
    res = compare(pols, "case_studies", episodes=2, seed=1, out=tmp_path / "c", k=4, max_parts=3, progress=False, simulate=False)
    assert list(res["policies"]) == pols
    for t in res["tasks"]:
        for n in pols:
            assert t["rewards"]["best_known:50"] >= t["rewards"][n] - 1e-12, (t["name"], n)
        assert t["families"] and t["gripper"] == "yumi_smart_gripper" and t["best_known_from"] in pols
    assert res["policies"]["random_search:3"]["designs_evaluated"] <= 3 < res["policies"]["best_known:50"]["designs_evaluated"]
    assert set(res["comparisons"]["share_of_best_known"]) == set(pols)
    assert res["comparisons_4_to_6_parts"]["n_tasks"] == 0
    assert sum(d["n_tasks"] for d in res["groups"]["n_parts"].values()) == 2
    md = (tmp_path / "c" / "results.md").read_text()
    assert "## Share of best known" in md and "## By number of parts" in md and "| random_search:3 |" in md
    saved = json.loads((tmp_path / "c" / "results.json").read_text())
    assert saved["groups"]["gripper"]["yumi_smart_gripper"]["n_tasks"] == 2


def test_compare_cli_refuses_a_bad_budget_in_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gafd.cli", "compare", "--policies", "baseline,ppo_search:0", "--tasks", "case_studies",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and "ppo_search:0" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_dev_task_set_without_a_folder_is_a_clear_error(monkeypatch, tmp_path):
    from envs.tasks import DEV_PARTS_ENV, load_task_set

    monkeypatch.delenv(DEV_PARTS_ENV, raising=False)
    with pytest.raises(ConfigError, match="GAFD_DEV_PARTS"):
        load_task_set("dev:robotiq_2f_85")
    with pytest.raises(ConfigError, match="not found"):
        load_task_set(f"dev:robotiq_2f_85:{tmp_path / 'none'}")
    with pytest.raises(ConfigError, match="MANIFEST.tsv"):
        load_task_set(f"dev:robotiq_2f_85:{tmp_path}")
    with pytest.raises(ConfigError, match="unknown gripper|gripper"):
        load_task_set(f"dev:no_such_gripper:{tmp_path}")


def test_dev_task_sets_take_the_parts_that_fit_each_gripper_2_to_4_at_a_time_in_their_units(monkeypatch):
    if not (WORKPIECES / "MANIFEST.tsv").is_file():
        pytest.skip(SKIP_REASON)
    import csv
    from math import comb

    from envs.tasks import DEV_PARTS_ENV, load_task_set

    with (WORKPIECES / "MANIFEST.tsv").open(newline="") as fh:
        units = {r["file"]: r["unit_in_file"] for r in csv.DictReader(fh, delimiter="\t")}
    assert len(set(units.values())) > 1  # the files differ in units: one unit for the folder would be wrong
    monkeypatch.setenv(DEV_PARTS_ENV, str(WORKPIECES))
    robotiq = load_task_set("dev:robotiq_2f_85", max_parts=6)
    yumi = load_task_set(f"dev:yumi_smart_gripper:{WORKPIECES}", max_parts=6)
    for ts in (robotiq, yumi):
        m = len(ts.parts)
        assert len(ts) == comb(m, 2) + comb(m, 3) + comb(m, 4) and ts.max_parts == 4
        assert len(ts.parts) + len(ts.rejected) == len(units)
        tasks = [ts.task(i) for i in range(0, len(ts), max(len(ts) // 25, 1))]
        assert len({tuple(sorted(p.name for p in t.parts)) for t in tasks}) == len(tasks)  # distinct combinations
        for t in tasks:
            assert 2 <= len(t.parts) <= 4 and t.gripper == ts.gripper
            for p in t.parts:
                assert p.units == units[Path(p.file).name] and p.shape is None
    assert len(yumi.parts) < len(robotiq.parts)  # the 50 mm stroke leaves out the wide parts, with a reason
    assert any("stroke" in why for why in yumi.rejected.values())
    assert load_task_set("dev:robotiq_2f_85", max_parts=6).task(5) == robotiq.task(5)  # the same task in every load
    suite = load_task_set("dev:all", max_parts=6)  # every shipped gripper's, interleaved
    assert len(suite) == sum(len(t) for t in suite.sets) and len(suite.sets) + len(suite.skipped) == 3
    firsts = [suite.task(i).gripper for i in range(len(suite.sets))]
    assert sorted(firsts) == sorted(t.gripper for t in suite.sets)
    assert suite.task(0).parts == suite.sets[0].task(0).parts


def test_compare_reads_a_v1_set_policy_checkpoint_and_builds_the_v1_env(tmp_path):
    pytest.importorskip("sb3_contrib", reason="the RL extra (gafd[rl]) is not installed")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.checkpoint import save_policy
    from agents.compare import compare
    from agents.train import TrainConfig, make_env, make_model

    cfg = TrainConfig(env_version="v1", policy="set", env={"simulate": False, "relative_reward": True},
                      set_policy={"embed_dim": 8, "pi": [8], "vf": [8]})
    assert cfg.env.pair_res_mm == 1.0 and cfg.env.max_parts == 6
    env_kw = cfg.env.model_dump()
    model = make_model(cfg, DummyVecEnv([lambda: make_env("case_studies", env_kw)]))  # untrained: no update
    path = save_policy(model.policy, tmp_path / "ppo_gafd.pt", env=env_kw)
    res = compare(["paper_greedy", "ppo", "ppo_search:2", "random_search:2", "random"], "case_studies", episodes=2,
                  checkpoint=path, out=tmp_path / "c", progress=False)
    assert res["env"]["pair_res_mm"] == 1.0 and res["env"]["max_parts"] == 6 and res["env"]["k"] == 4
    assert "relative_reward" not in res["env"]  # every policy is paid the absolute reward
    assert set(res["comparisons"]["pairs"]) == {"ppo - paper_greedy", "ppo - random", "ppo_search:2 - random_search:2"}
    for t in res["tasks"]:
        assert t["rewards"]["ppo_search:2"] >= t["rewards"]["ppo"] - 1e-9  # the greedy design is its first proposal
    with pytest.raises(ConfigError, match="v1 policy"):
        compare(["ppo"], "case_studies", episodes=1, checkpoint=path, out=tmp_path / "d", progress=False, env_version="v0")


def test_a_drawn_task_that_cannot_be_compared_is_replaced_and_recorded():
    from agents.compare import _task_indices

    class Endless:
        name, size = "endless", 2**31 - 1

        def __len__(self):
            return self.size

        def sample_index(self, rng):
            return int(rng.integers(10))

    class Shuffled(Endless):
        size, shuffled = 6, True

    bad = {3: "box_42: no surface above the lowest fingertip height", 4: "a part has no grasp set"}
    for ts in (Endless(), Shuffled()):
        skipped: dict[int, str] = {}
        idx = _task_indices(ts, 4, 0, lambda i: bad.get(i), skipped)
        assert len(idx) == 4 == len(set(idx)) and not set(idx) & set(bad)
        assert set(skipped) <= set(bad) and all(skipped[i] == bad[i] for i in skipped)
    assert _task_indices(Shuffled(), 4, 0, lambda i: bad.get(i)) == [0, 1, 2, 5]
    with pytest.raises(ConfigError, match="cannot be compared|distinct tasks"):
        _task_indices(Endless(), 2, 0, lambda i: "never")
    with pytest.raises(ConfigError, match="cannot be compared|distinct tasks"):
        _task_indices(Endless(), 40, 0, lambda i: "never" if i == 0 else None)  # 9 usable of the 10 it can draw
