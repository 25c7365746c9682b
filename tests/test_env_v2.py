"""``gafd/MultiFunctionFinger-v2``: each slot's one-part design figures in the observation."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.cache import EnvCache
from envs.multifunction_finger import MultiFunctionFingerEnv
from gafd.candidates import CANDIDATE_FEATURES, SOLO_FEATURES
from gafd.errors import ConfigError

from conftest import tiny_library as _tiny_library
from gafd.pipeline import build_design

NC, NS = len(CANDIDATE_FEATURES), len(SOLO_FEATURES)


def test_v2_is_registered_with_its_defaults_and_versions_are_told_apart():
    assert gym.spec(envs.ENV_ID_V2).kwargs == envs.V2_DEFAULTS
    u = gym.make(envs.ENV_ID_V2, task_set="case_studies").unwrapped
    assert (u.max_parts, u.k, u.pair_res_mm, u.solo_features) == (6, 4, 1.0, True)
    assert u.observation_shapes["candidates"] == (6, 4, NC + NS)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is out of date")  # v1 is out of date now (only that warning)
        v1 = gym.make(envs.ENV_ID_V1, task_set="case_studies").unwrapped
    assert v1.observation_shapes["candidates"] == (6, 4, NC) and not v1.solo_features
    assert [envs.env_version(s) for s in ({}, envs.V1_DEFAULTS, envs.V2_DEFAULTS)] == ["v0", "v1", "v2"]
    assert envs.version_defaults("v2")["solo_features"] is True and "task_set" not in envs.version_defaults("v1")


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_solo_features_is_checked(bad):
    with pytest.raises(ConfigError, match="solo_features"):
        MultiFunctionFingerEnv("case_studies", solo_features=bad)


def test_solo_figures_are_the_one_part_designs(tmp_path):
    env = MultiFunctionFingerEnv(str(_tiny_library(tmp_path)), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    obs, _ = env.reset(seed=3)
    cands = obs["candidates"].reshape(3, 4, NC + NS)
    prep, tf = env.prepared, env.features
    assert np.array_equal(cands[..., :NC], tf.candidate_obs)  # v1's columns unchanged
    solo = cands[..., NC:]
    seen = set()
    for i, n in enumerate(tf.names):
        sub = dataclasses.replace(prep, parts={n: prep.parts[n]})
        for s, c in enumerate(tf.candidates[i]):
            d = build_design(sub, {n: c.rank}, [n], [n], clash=True)
            assert solo[i, s, 0] == float(d.feasible), (n, s)
            if d.feasible:
                assert solo[i, s, 1] == 1.0 and solo[i, s, 3] == 1.0 and 0.0 < solo[i, s, 2] <= 1.0
            seen.add(bool(d.feasible))
        assert not solo[i, len(tf.candidates[i]):].any()  # padding slots are 0
    assert not solo[len(tf.names):].any()  # padding parts are 0
    assert True in seen


def test_solo_figures_are_read_from_the_store(tmp_path, monkeypatch):
    f = _tiny_library(tmp_path)
    env = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    obs, _ = env.reset(seed=1)

    def boom(*a, **k):
        raise AssertionError("solo figures recomputed although stored")

    monkeypatch.setattr("envs.loading.solo_figures", boom)
    again = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    obs2, _ = again.reset(seed=1)
    for key in obs:
        assert np.array_equal(obs[key], obs2[key]), key


@pytest.mark.slow
def test_v2_passes_check_env_with_default_arguments(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the latest version: no deprecation, no checker warning
        check_env(gym.make(envs.ENV_ID_V2).unwrapped)


def test_the_search_policies_score_on_an_env_with_the_same_observation():
    pytest.importorskip("sb3_contrib", reason="the RL extra (gafd[rl]) is not installed")
    from agents.policies import DesignScorer

    u = MultiFunctionFingerEnv("case_studies", max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    ev = DesignScorer().env_for(u)
    assert ev.solo_features and ev.observation_space == u.observation_space


def _solo_calls(monkeypatch) -> list:
    """Wrap ``solo_figures`` as envs.loading calls it: the list of (prepared, part, value) it returned."""
    import envs.loading

    real, calls = envs.loading.solo_figures, []

    def counted(prepared, name, cands):
        v = real(prepared, name, cands)
        calls.append((prepared, name, v))
        return v

    monkeypatch.setattr(envs.loading, "solo_figures", counted)
    return calls


def test_a_bad_stored_solo_entry_is_recomputed_not_read(tmp_path, monkeypatch):
    from gafd.prepared_store import PreparedStore

    f = _tiny_library(tmp_path)
    calls = _solo_calls(monkeypatch)
    put, solo_keys = PreparedStore.put_value, set()

    def spy_put(self, key, value):
        if any(value is c[2] for c in calls):
            solo_keys.add(key)
        return put(self, key, value)

    monkeypatch.setattr(PreparedStore, "put_value", spy_put)
    env = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    obs, _ = env.reset(seed=1)
    n_parts = len(env.features.names)
    assert len(calls) == n_parts and len(solo_keys) == n_parts

    get = PreparedStore.get_value
    damages = {"shape": lambda v: v[:-1] if len(v) > 1 else np.zeros((2, NS)), "nan": lambda v: np.full_like(v, np.nan),
               "above": lambda v: v + 2.0, "not an array": lambda v: v.tolist()}
    for i, (what, bad) in enumerate(damages.items()):
        def damaged_get(self, key, bad=bad):
            v = get(self, key)
            return bad(v) if key in solo_keys and v is not None else v

        monkeypatch.setattr(PreparedStore, "get_value", damaged_get)
        again = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
        obs2, _ = again.reset(seed=1)
        assert len(calls) == (i + 2) * n_parts, what  # every damaged entry recomputed
        assert np.array_equal(obs["candidates"], obs2["candidates"]), what
        assert again.observation_space.contains(obs2), what


def test_solo_figures_follow_the_body_parameters(tmp_path, monkeypatch):
    """The one-part designs are built with the task's body parameters: a task that differs only in
    them gets its own figures (memory and store), not those of the first."""
    f = _tiny_library(tmp_path)
    calls = _solo_calls(monkeypatch)
    env = MultiFunctionFingerEnv(str(f), max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    cfg = env.task_set.task(0)
    env.reset(seed=0, options={"task": cfg})
    n = len(cfg.parts)
    assert len(calls) == n
    thick = cfg.model_copy(update={"body": cfg.body.model_copy(update={"thickness_mm": cfg.body.thickness_mm + 4.0})})
    env.reset(seed=0, options={"task": thick})
    assert len(calls) == 2 * n
    assert all(c[0].config.body.thickness_mm == thick.body.thickness_mm for c in calls[n:])
    env.reset(seed=0, options={"task": cfg})  # the first task again: from the env's caches
    assert len(calls) == 2 * n


def test_library_build_stores_the_solo_figures_a_v2_reset_reads(tmp_path):
    from envs.library import build_library
    from envs.tasks import load_task_set

    lib = load_task_set(str(_tiny_library(tmp_path)))
    res = build_library(lib, entries=range(3), features={"k": 4, "distinct_mm": 6.0, "pair_res_mm": 1.0, "solo_features": True})
    assert not res["failed"]
    cfg = lib.task(0).model_copy(update={"parts": [lib.entry(j).spec for j in range(2)]})
    env = MultiFunctionFingerEnv(lib, max_parts=3, k=4, pair_res_mm=1.0, solo_features=True, cache=EnvCache())
    env.reset(seed=0, options={"task": cfg})
    st = env.preparer.store.stats()
    assert st["misses"] == 0 and st["writes"] == 0 and st["hits"] == 5 * env.n_parts  # mesh hash, part, slots, casts, solo


@pytest.mark.parametrize("solo", [False, True])
def test_envs_of_two_max_parts_sharing_a_cache_each_get_their_own_padding(tmp_path, solo):
    """The loaded task is padded to max_parts: one env's padding is not served to another's."""
    f, cache = str(_tiny_library(tmp_path)), EnvCache()
    small = MultiFunctionFingerEnv(f, max_parts=3, k=4, pair_res_mm=1.0, solo_features=solo, cache=cache)
    large = MultiFunctionFingerEnv(f, max_parts=5, k=4, pair_res_mm=1.0, solo_features=solo, cache=cache)
    for env in (small, large, small):
        obs, _ = env.reset(seed=2, options={"task_index": 0})
        assert env.observation_space.contains(obs), env.max_parts
        assert env.features.candidate_obs.shape[0] == env.max_parts
