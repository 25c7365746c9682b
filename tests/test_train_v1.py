"""agents.train on gafd/MultiFunctionFinger-v1: the v1 config, a tiny run with the set policy and
the paired validation, the paired validation itself, behaviour cloning (no real training)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sb3_contrib", reason="the RL extra (gafd[rl]) is not installed")

from agents import TRAIN_CONFIG  # noqa: E402
from agents.train import EnvSettings, TrainConfig, load_train_config, make_env, make_model  # noqa: E402


@pytest.fixture(scope="module")
def tiny_library(tmp_path_factory) -> Path:
    """A 2-part library of 2 parts (one task, 64 designs) with its own prepared-part store."""
    tmp = tmp_path_factory.mktemp("lib")
    f = tmp / "tiny.yaml"
    f.write_text(
        "kind: library\nname: tiny\nsplit: train\nn_parts: [2, 2]\nshapes_per_family: 1\nkinds: [ball, box]\n"
        f"part_materials: [abs]\nstore: {tmp / 'store'}\ngrasp: {{n_points: 120, top: 4}}\n"
    )
    return f


def _env(lib: Path, **kw):
    return make_env(str(lib), EnvSettings(max_parts=2, k=4, pair_res_mm=1.0, simulate=False, **kw))


def test_v1_config_loads_with_the_v1_settings():
    cfg, _ = load_train_config(TRAIN_CONFIG.parent / "ppo_v1.yaml")
    assert cfg.env_version == "v1" and cfg.policy == "set"
    assert (cfg.env.max_parts, cfg.env.k, cfg.env.pair_res_mm, cfg.env.relative_reward) == (6, 4, 1.0, True)
    assert cfg.env.simulate and cfg.pick_after_minutes == 0
    assert cfg.validation is not None and cfg.validation.n_tasks >= 100 and cfg.validation.tasks == "library:validation"
    assert cfg.train_tasks == "library:train"
    # a 60-minute run: learning stops early enough for the final validation and files
    assert cfg.max_wall_minutes + cfg.validation.every_minutes <= 60


def test_v1_defaults_fill_what_the_config_leaves_out():
    from envs import V1_DEFAULTS

    c = TrainConfig(env_version="v1", env={"simulate": False})
    assert (c.env.max_parts, c.env.k, c.env.pair_res_mm) == (V1_DEFAULTS["max_parts"], V1_DEFAULTS["k"], V1_DEFAULTS["pair_res_mm"])
    assert TrainConfig(env_version="v1", env={"max_parts": 4}).env.max_parts == 4
    assert TrainConfig().env.pair_res_mm is None  # v0 unchanged
    with pytest.raises(ValueError):
        TrainConfig(policy="transformer")


def test_paired_validation_of_the_baseline_against_itself_is_zero(tiny_library):
    from agents.policies import make_policy
    from agents.validation import PairedValidation

    env = _env(tiny_library, relative_reward=True)
    val = PairedValidation(env, 3)
    assert len(val.indices) == 3 and len(val.baseline_rewards) == 3
    s = val.evaluate(make_policy("baseline"))
    assert s["diff_mean"] == 0.0 and s["diff_ci_low"] == 0.0 and s["diff_ci_high"] == 0.0
    # the absolute reward, not the relative one (which is 0 for the baseline by construction)
    assert s["policy_mean"] == pytest.approx(s["baseline_mean"]) and abs(s["baseline_mean"]) > 1e-6
    r = val.evaluate(make_policy("random", seed=1))
    assert r["n_tasks"] == 3 and r["diff_mean"] == pytest.approx(r["policy_mean"] - r["baseline_mean"])


def test_behaviour_cloning_lowers_the_cross_entropy_on_its_teacher_data(tiny_library):
    from agents.warm_start import behaviour_clone, cross_entropy, teacher_data

    env = _env(tiny_library)
    data = teacher_data(env, n_tasks=2, n_samples=3, seed=0)
    assert data["tasks"] == 2 and data["teacher_mean"] >= data["baseline_mean"] - 1e-9
    assert len(data["steps"]) == 2 * 4  # 3n - 2 decisions per 2-part episode
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = TrainConfig(policy="set", set_policy={"embed_dim": 16, "pi": [16], "vf": [16]}, n_envs=1)
    model = make_model(cfg, DummyVecEnv([lambda: _env(tiny_library)]))
    before = cross_entropy(model.policy, data["steps"])
    fit = behaviour_clone(model.policy, data["steps"], epochs=30, lr=3e-3)
    assert fit["ce_before"] == pytest.approx(before)
    assert fit["ce_after"] < 0.7 * fit["ce_before"]
    assert cross_entropy(model.policy, data["steps"]) == pytest.approx(fit["ce_after"])


def test_parallel_teacher_gives_each_worker_its_own_draws_and_holdout_stops_early(tiny_library):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.warm_start import behaviour_clone, cross_entropy, teacher_data_parallel

    es = EnvSettings(max_parts=2, k=4, pair_res_mm=1.0, simulate=False).model_dump()
    one = teacher_data_parallel(str(tiny_library), es, n_tasks=3, max_seconds=None, n_samples=3, seed=0, jobs=1)
    two = teacher_data_parallel(str(tiny_library), es, n_tasks=3, max_seconds=None, n_samples=3, seed=0, jobs=2)
    assert one["tasks"] == two["tasks"] == 3 and two["workers"] == 2
    assert len(one["steps"]) == len(two["steps"]) == 3 * 4
    # worker 0 of two plays the first 2 of the same seeded draws as the single worker
    assert all(a[2] == b[2] for a, b in zip(one["steps"][:8], two["steps"][:8]))
    cfg = TrainConfig(policy="set", set_policy={"embed_dim": 16, "pi": [16], "vf": [16]}, n_envs=1)
    model = make_model(cfg, DummyVecEnv([lambda: _env(tiny_library)]))
    steps = two["steps"] * 4  # 48 steps: a 25 % holdout of 12
    fit = behaviour_clone(model.policy, steps, epochs=6, lr=3e-3, holdout=0.25)
    assert fit["holdout_samples"] == 12 and fit["samples"] == 36
    assert fit["ce_holdout_after"] <= fit["ce_holdout_before"] and 0 <= fit["best_epoch"] <= 6
    # the kept weights are the best epoch's: their held-out figure is what the fit reports
    perm = np.random.default_rng(0).permutation(len(steps))
    held = [steps[i] for i in perm[:12]]
    assert cross_entropy(model.policy, held) == pytest.approx(fit["ce_holdout_after"], rel=1e-5)
    with pytest.raises(Exception, match="holdout"):
        behaviour_clone(model.policy, steps, holdout=0.9)


@pytest.mark.slow
def test_tiny_v1_run_writes_a_set_policy_checkpoint_and_the_paired_validation(tiny_library, tmp_path):
    from agents.checkpoint import load_policy
    from agents.policies import PPOPolicy
    from agents.set_policy import SetActorCriticPolicy
    from agents.train import train

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(
        f"env_version: v1\ntrain_tasks: {tiny_library}\nval_tasks: {tiny_library}\n"
        "env: {max_parts: 2, simulate: false, relative_reward: true}\npolicy: set\n"
        "set_policy: {embed_dim: 16, pi: [16], vf: [16]}\n"
        f"validation: {{tasks: {tiny_library}, n_tasks: 3, every_minutes: 100}}\nn_envs: 1\ntotal_timesteps: 64\n"
        f"ppo: {{n_steps: 32, batch_size: 32, n_epochs: 1}}\nout_dir: {tmp_path / 'runs'}\n"
    )
    run = train(cfg)
    lp = load_policy(run / "ppo_gafd.pt")
    assert isinstance(lp.policy, SetActorCriticPolicy)
    assert lp.env["pair_res_mm"] == 1.0 and lp.env["max_parts"] == 2
    assert PPOPolicy.load(run).env_kwargs == lp.env  # what gafd compare reads
    v = json.loads((run / "validation.json").read_text())
    assert [e["phase"] for e in v["evaluations"]] == ["start", "end"]
    last = v["evaluations"][-1]
    assert last["timesteps"] >= 64 and last["n_tasks"] == 3 and len(v["task_indices"]) == 3
    assert last["diff_ci_low"] <= last["diff_mean"] <= last["diff_ci_high"]
    assert last["diff_mean"] == pytest.approx(np.mean(last["rewards"]) - np.mean(v["baseline_rewards"]))
    assert (run / "validation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (run / "validation.csv").read_text().splitlines()[0].startswith("wall_minutes,timesteps,phase")
    meta = json.loads((run / "ppo_gafd.json").read_text())
    assert meta["policy"] == "set" and meta["env_version"] == "v1" and len(meta["validation_seconds"]) == 2
    lc = (run / "learning_curve.csv").read_text().splitlines()
    assert lc[1:3] == [f"0,validation,{v['evaluations'][0]['policy_mean']}", f"{last['timesteps']},validation,{last['policy_mean']}"]


def test_paired_validation_refuses_a_baseline_over_its_time_limit(tiny_library):
    from agents.validation import PairedValidation
    from gafd.errors import GafdError

    with pytest.raises(GafdError, match="paired validation: the baseline took .* lower validation.n_tasks"):
        PairedValidation(_env(tiny_library), 5, max_seconds=1e-9)


def test_validation_simulate_overrides_the_training_env(tiny_library, tmp_path):
    from agents.train import make_validation

    cfg = TrainConfig(env_version="v1", env={"max_parts": 2, "simulate": True},
                      validation={"tasks": str(tiny_library), "n_tasks": 1, "simulate": False})
    log = make_validation(cfg, tmp_path)
    assert log.val.env.unwrapped.simulate is False and cfg.env.simulate is True
    assert log.meta["env"]["simulate"] is False and len(log.val.indices) == 1


def test_v2_config_and_defaults_carry_the_solo_features(tiny_library):
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg, _ = load_train_config(TRAIN_CONFIG.parent / "ppo_v2.yaml")
    assert cfg.env_version == "v2" and cfg.env.solo_features and cfg.env.pair_res_mm == 1.0 and cfg.policy == "set"
    assert cfg.max_wall_minutes + cfg.validation.every_minutes <= 61
    assert TrainConfig(env_version="v2", env={"simulate": False}).env.solo_features
    assert not TrainConfig(env_version="v1").env.solo_features
    # the set policy reads the wider candidate rows from the observation space
    tc = TrainConfig(policy="set", set_policy={"embed_dim": 16, "pi": [16], "vf": [16]}, n_envs=1)
    model = make_model(tc, DummyVecEnv([lambda: _env(tiny_library, solo_features=True)]))
    assert model.policy.features_extractor.sizes["Fc"] == 20
    env = _env(tiny_library, solo_features=True)
    obs, info = env.reset(seed=0)
    a, _ = model.predict(obs, action_masks=info["action_mask"], deterministic=True)
    assert info["action_mask"][int(a)]


def test_solo_greedy_takes_the_first_slot_whose_one_part_design_is_feasible(tiny_library):
    from agents.policies import make_policy
    from agents.validation import play
    from agents.warm_start import teacher_data

    env = _env(tiny_library, solo_features=True)
    pol = make_policy("solo_greedy")
    r, seq = play(env, pol, task_index=0)
    tf = env.unwrapped.features
    for i, c in enumerate(tf.candidates):
        ok = tf.solo_obs[i, : len(c), 0] > 0.5
        assert seq[i] == (int(np.flatnonzero(ok)[0]) if ok.any() else 0)
    # the same rule on an env without the figures (v1): computed at reset, same decisions
    r1, seq1 = play(_env(tiny_library), make_policy("solo_greedy"), task_index=0)
    assert seq1 == seq and r1 == pytest.approx(r)
    # the teacher: solo_greedy, replaced only where the loop or random search is better by the margin
    data = teacher_data(env, n_tasks=2, n_samples=3, seed=0, teacher="solo_greedy", margin=0.0)
    assert data["tasks"] == 2 and len(data["steps"]) == 2 * 4 and 0 <= data["replaced"] <= 2
    assert data["teacher_mean"] >= data["baseline_mean"] - 1e-9


def test_departure_weight_weighs_the_steps_that_leave_the_paper(tiny_library):
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.warm_start import cross_entropy, departures, teacher_data

    env = _env(tiny_library)
    data = teacher_data(env, n_tasks=2, n_samples=6, seed=0, teacher="baseline", margin=0.0)
    steps = data["steps"]
    paper = teacher_data(env, n_tasks=2, n_samples=0, seed=0)["steps"]
    assert not departures(paper).any()  # the loop's one-shot tasks: no departure from the paper's decisions
    # a step whose action is moved off the paper's decision is a departure; on it, it is not
    from gafd.candidates import ACTION_FEATURES, ACTION_INDEX

    obs, mask, a = steps[0]
    paper_a = int(np.asarray(obs["action_features"]).reshape(-1, len(ACTION_FEATURES))[:, ACTION_INDEX["paper_choice"]].argmax())
    assert mask.sum() > 1  # the first grasp decision of the tiny task offers several slots
    other = int(np.flatnonzero(mask & (np.arange(len(mask)) != paper_a))[0])
    assert not departures([(obs, mask, paper_a)])[0]
    moved = [(obs, mask, other)] + steps[1:]
    dep = departures(moved)
    assert dep[0]
    cfg = TrainConfig(policy="set", set_policy={"embed_dim": 16, "pi": [16], "vf": [16]}, n_envs=1)
    model = make_model(cfg, DummyVecEnv([lambda: _env(tiny_library)]))
    t = model.policy
    per = []
    for s in moved:
        o, _ = t.obs_to_tensor({k: v[None] for k, v in s[0].items()})
        with torch.no_grad():
            per.append(-float(t.get_distribution(o, action_masks=s[1][None]).log_prob(torch.tensor([s[2]]))))
    w = np.where(dep, 5.0, 1.0)
    assert cross_entropy(t, moved, 5.0) == pytest.approx(float((w * per).sum() / w.sum()), rel=1e-5)
    assert cross_entropy(t, moved) == pytest.approx(float(np.mean(per)), rel=1e-5)


def test_decision_only_teacher_tasks_record_the_teachers_decisions_without_a_build(tiny_library):
    from agents.policies import make_policy
    from agents.validation import play
    from agents.warm_start import teacher_data

    env = _env(tiny_library, solo_features=True)
    u = env.unwrapped
    built = u.timing_totals.get("designs_built", 0)
    data = teacher_data(env, n_tasks=0, n_samples=0, seed=0, teacher="solo_greedy", imitation_seconds=1.0)
    assert data["tasks"] == 0 and data["imitated_tasks"] >= 2
    assert u.timing_totals.get("designs_built", 0) == built  # no design was built for them
    assert len(data["steps"]) == 4 * data["imitated_tasks"]  # 3n - 2 decisions of each 2-part task
    # each recorded episode is solo_greedy's: its actions replay to the same decisions
    _, seq = play(env, make_policy("solo_greedy"), task_index=0)
    assert [s[2] for s in data["steps"][:4]] == seq  # the one task of this library


def test_compare_rebuilds_the_v2_env_of_a_v2_checkpoint_and_refuses_another_version(tiny_library, tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.checkpoint import save_policy
    from agents.compare import compare
    from agents.policies import PPOPolicy
    from gafd.errors import ConfigError

    cfg = TrainConfig(env_version="v2", policy="set", env={"simulate": False}, set_policy={"embed_dim": 8, "pi": [8], "vf": [8]})
    env_kw = cfg.env.model_dump()
    model = make_model(cfg, DummyVecEnv([lambda: make_env(str(tiny_library), env_kw)]))  # untrained: no update
    path = save_policy(model.policy, tmp_path / "ppo_gafd.pt", env=env_kw)
    assert PPOPolicy.load(path).env_kwargs["solo_features"] is True
    res = compare(["solo_greedy", "ppo"], str(tiny_library), episodes=1, checkpoint=path, out=tmp_path / "c", progress=False)
    assert res["env"]["solo_features"] is True and res["env"]["pair_res_mm"] == 1.0 and res["env"]["max_parts"] == 6
    assert "ppo - solo_greedy" in res["comparisons"]["pairs"]
    for bad in ("v1", "v0"):
        with pytest.raises(ConfigError, match="v2 policy"):
            compare(["ppo"], str(tiny_library), episodes=1, checkpoint=path, out=tmp_path / bad, progress=False, env_version=bad)
