"""agents.train without training: the recorded seeds, the thread limit, the run files."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("sb3_contrib", reason="the RL extra (gafd[rl]) is not installed")

from agents.train import EnvSettings, TrainConfig, make_env, make_model, make_vec_env, single_thread, worker_seeds  # noqa: E402


def _rng_state(env) -> dict:
    return env.unwrapped.np_random.bit_generator.state


def test_recorded_worker_seeds_reproduce_the_first_episodes():
    """The vec env made as train makes it, under the model train makes, starts each worker's first
    episode as a fresh environment reset with the seed ppo_gafd.json records for it."""
    cfg = TrainConfig(seed=7, train_tasks="case_studies", n_envs=2, shard_tasks=False, env=EnvSettings(k=4, max_parts=3))
    venv = make_vec_env(cfg, None, subprocesses=False)
    try:
        model = make_model(cfg, venv)
        obs = model.env.reset()  # what model.learn() does first
        seeds = worker_seeds(cfg.seed, cfg.n_envs)
        assert seeds != [cfg.seed + 1000 * i for i in range(cfg.n_envs)]  # not what the record used to say
        for i, s in enumerate(seeds):
            fresh = make_env(cfg.train_tasks, cfg.env, design_cache_size=cfg.design_cache_size)
            o, _ = fresh.reset(seed=s)
            worker = venv.envs[i]
            assert _rng_state(fresh) == _rng_state(worker), f"worker {i}: seed {s} is not the seed it was reset with"
            assert fresh.unwrapped.task.name == worker.unwrapped.task.name
            for key, v in o.items():
                np.testing.assert_array_equal(np.asarray(obs[key][i]), np.asarray(v), err_msg=f"worker {i}, {key}")
            fresh.close()
    finally:
        venv.close()


def test_single_thread_limits_the_loaded_blas_libraries():
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=2):
        single_thread()
        info = threadpool_info()
        assert info and all(p["num_threads"] == 1 for p in info if p["user_api"] == "blas"), info


def test_run_files_are_strict_json_with_the_recorded_seeds(tmp_path):
    from agents.train import write_run_files

    cfg = TrainConfig(seed=3, n_envs=3)

    class Model:
        num_timesteps = np.int64(12)

    write_run_files(tmp_path, Model(), cfg, tmp_path / "ppo.yaml", learn_wall_s=float("nan"))
    meta = json.loads((tmp_path / "ppo_gafd.json").read_text())
    assert meta["worker_seeds"] == [3, 4, 5] and meta["timesteps"] == 12 and meta["learn_wall_s"] is None
    assert (tmp_path / "learning_curve.csv").read_text().splitlines() == ["timesteps,source,reward"]
