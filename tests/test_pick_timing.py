"""Where the MuJoCo pick's time goes, as the env, ``gafd compare`` and ``gafd train`` report it,
and that training keeps the pick in its reward from the first step."""

from __future__ import annotations

import pytest


def test_env_splits_the_pick_time_into_geometry_compile_and_trials():
    from agents.compare import _timing_diff
    from envs.multifunction_finger import MultiFunctionFingerEnv

    env = MultiFunctionFingerEnv("case_studies", simulate=True)
    env.reset(options={"task_index": 0})
    done = False
    while not done:
        _, _, done, _, info = env.step(env.baseline_action())
    t = dict(env.timing_totals)
    assert t["designs_built"] == 1.0
    for k in ("sim_geometry_s", "sim_compile_s", "sim_trial_s"):
        assert t[k] > 0.0, k
        assert env.last_timing[k] == pytest.approx(t[k])
    # the split is part of the picks' wall time (which also holds the setups and the reports)
    assert t["sim_geometry_s"] + t["sim_compile_s"] + t["sim_trial_s"] <= t["sim_s"] + 1e-6
    # the same decisions again come from the design cache: nothing built, the totals unchanged
    env.reset(options={"task_index": 0})
    done = False
    while not done:
        _, _, done, _, info = env.step(env.baseline_action())
    assert env.timing_totals == t
    assert env.last_timing["cached"] == 1.0
    assert _timing_diff(t, env.timing_totals) == {k: 0.0 for k in _timing_diff(t, t)}


def test_training_config_has_the_pick_in_the_reward_from_the_first_step():
    from agents.train import load_train_config

    cfg, _ = load_train_config()
    assert cfg.env.simulate and cfg.pick_after_minutes == 0
