"""``gafd/MultiFunctionFinger-v1``: library tasks, lattice pair features, the relative reward."""

from __future__ import annotations


import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.cache import EnvCache
from envs.multifunction_finger import MultiFunctionFingerEnv
from envs.tasks import load_task_set
from gafd.errors import ConfigError

from conftest import tiny_library as _tiny_library


def _play(env, rng, policy=None):
    obs, info = env.reset(seed=int(rng.integers(1 << 30)))
    done = False
    while not done:
        a = policy(env) if policy else int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, r, done, _, info = env.step(a)
    return r, info


@pytest.mark.filterwarnings("ignore:.*is out of date")
def test_v1_is_registered_with_its_defaults():
    spec = gym.spec(envs.ENV_ID_V1)
    assert spec.kwargs == envs.V1_DEFAULTS
    env = gym.make(envs.ENV_ID_V1, task_set="case_studies")
    u = env.unwrapped
    assert (u.max_parts, u.k, u.pair_res_mm, u.relative_reward) == (6, 4, 1.0, False)
    # v0 keeps its published defaults
    v0 = gym.make(envs.ENV_ID, task_set="case_studies").unwrapped
    assert (v0.max_parts, v0.k, v0.pair_res_mm) == (5, 8, None)


@pytest.mark.parametrize("bad", [0.0, -1.0, 10.0, float("nan"), "1", True])
def test_pair_res_mm_is_checked(bad):
    with pytest.raises(ConfigError, match="pair_res_mm"):
        MultiFunctionFingerEnv("case_studies", pair_res_mm=bad)


def test_relative_reward_is_checked():
    with pytest.raises(ConfigError, match="relative_reward"):
        MultiFunctionFingerEnv("case_studies", relative_reward="yes")


def test_library_env_reads_its_store_and_gives_the_same_observation(tmp_path):
    f = _tiny_library(tmp_path)
    env = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, cache=EnvCache())
    assert env.preparer is not None and env.preparer.store is not None
    obs, _ = env.reset(seed=1)
    n_parts = env.n_parts
    # a fresh process' view: new caches, same store on disk -> no grasp stage, same observation
    again = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, cache=EnvCache())
    obs2, _ = again.reset(seed=1)
    st = again.preparer.store.stats()
    assert st["misses"] == 0 and st["hits"] == 4 * n_parts  # mesh hash, part+ranking, candidates, casts per part
    for key in obs:
        assert np.array_equal(obs[key], obs2[key]), key


def test_lattice_pair_features_follow_the_exact_ones():
    exact = MultiFunctionFingerEnv("case_studies", max_parts=3, k=4, cache=EnvCache())
    lattice = MultiFunctionFingerEnv("case_studies", max_parts=3, k=4, pair_res_mm=0.5, cache=EnvCache())
    for idx in range(2):
        a, _ = exact.reset(options={"task_index": idx})
        b, _ = lattice.reset(options={"task_index": idx})
        for key in ("candidates", "parts", "action_mask"):
            assert np.array_equal(a[key], b[key]), key
        pe, pl = exact.features.pairs, lattice.features.pairs
        used = (pe > 0) | (pl > 0)
        assert used.sum() > 10
        assert np.abs(pe - pl)[used].mean() < 0.08
        assert np.corrcoef(pe[used], pl[used])[0, 1] > 0.85


def test_relative_reward_is_the_gain_over_the_paper(tmp_path):
    env = MultiFunctionFingerEnv("case_studies", max_parts=3, k=4, pair_res_mm=1.0, relative_reward=True, cache=EnvCache())
    rng = np.random.default_rng(0)
    for _ in range(3):
        r, info = _play(env, rng)
        assert r == pytest.approx(info["reward_absolute"] - info["reward_paper"])
    # the paper's own decisions gain nothing over the paper
    r, info = _play(env, rng, policy=lambda e: e.baseline_action())
    assert r == pytest.approx(0.0, abs=1e-12) and info["reward_paper"] == pytest.approx(info["reward_absolute"])


@pytest.mark.slow
def test_v1_passes_check_env_with_default_arguments(tmp_path, monkeypatch):
    import warnings

    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no checker warning ...
        warnings.filterwarnings("ignore", message=".*is out of date.*")  # ... but v2 is the latest version
        env = gym.make(envs.ENV_ID_V1).unwrapped
        check_env(env)
