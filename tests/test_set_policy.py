"""The permutation-invariant set policy (agents/set_policy.py): equivariance, masks, sizes, PPO, checkpoints."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from gymnasium import spaces  # noqa: E402

from agents.checkpoint import load_policy, save_policy  # noqa: E402
from agents.set_policy import SetActorCriticPolicy, observation_sizes  # noqa: E402
from gafd.candidates import ACTION_FEATURES, CANDIDATE_FEATURES, PART_FEATURES  # noqa: E402
from gafd.errors import ConfigError  # noqa: E402

FC, FP, FA = len(CANDIDATE_FEATURES), len(PART_FEATURES), len(ACTION_FEATURES)


def _space(N: int, K: int) -> spaces.Dict:
    A = max(N, K)
    shapes = {"candidates": N * K * FC, "parts": N * FP, "grasp_choice": N * K, "order": 2 * N * N, "phase": 3,
              "current": N, "action_mask": A, "action_features": A * FA}
    return spaces.Dict({k: spaces.Box(-1.0, 3.0, (n,), np.float32) for k, n in shapes.items()})


def _policy(N: int, K: int, seed: int = 0) -> SetActorCriticPolicy:
    torch.manual_seed(seed)
    p = SetActorCriticPolicy(_space(N, K), spaces.Discrete(max(N, K)), lambda _: 3e-4,
                             features_extractor_kwargs={"embed_dim": 16}, net_arch={"pi": [16], "vf": [16]})
    p.set_training_mode(False)
    return p


def _obs(rng: np.random.Generator, N: int, K: int, n: int, phase: int, placed: int = 0) -> dict[str, np.ndarray]:
    """A structurally valid observation: n of N parts, each with 1..K valid slots, a decision in
    ``phase`` (0 grasp for part ``placed``, 1/2 an order with ``placed`` parts placed)."""
    A = max(N, K)
    cand = np.zeros((N, K, FC), np.float32)
    parts = np.zeros((N, FP), np.float32)
    gc = np.zeros((N, K), np.float32)
    order = np.zeros((2, N, N), np.float32)
    slots = rng.integers(1, K + 1, n)
    for i in range(n):
        parts[i] = rng.random(FP)
        parts[i, 0] = 1.0
        cand[i, : slots[i]] = rng.random((slots[i], FC))
        cand[i, : slots[i], 0] = 1.0
    cur = np.zeros(N, np.float32)
    mask = np.zeros(A, bool)
    if phase == 0:
        for i in range(placed):
            gc[i, rng.integers(slots[i])] = 1.0
        cur[placed] = 1.0
        mask[: slots[placed]] = True
    else:
        for i in range(n):
            gc[i, rng.integers(slots[i])] = 1.0
        perm = rng.permutation(n)
        if phase == 2:
            order[0, np.arange(n), perm] = 1.0
        jaw = phase - 1
        left = rng.permutation(n)
        order[jaw, np.arange(placed), left[:placed]] = 1.0
        cur[placed] = 1.0
        mask[:n] = True
        mask[left[:placed]] = False
    ph = np.zeros(3, np.float32)
    ph[phase] = 1.0
    af = rng.random((A, FA)).astype(np.float32) * mask[:, None]
    return {"candidates": cand.ravel(), "parts": parts.ravel(), "grasp_choice": gc.ravel(), "order": order.ravel(),
            "phase": ph, "current": cur, "action_mask": mask.astype(np.float32), "action_features": af.ravel()}


def _logits_value(policy, obs, mask=None):
    with torch.no_grad():
        t, _ = policy.obs_to_tensor(obs)
        dist = policy.get_distribution(t, action_masks=None if mask is None else np.asarray(mask, bool)[None])
        logits = dist.distribution.logits.numpy()[0]
        value = policy.predict_values(t).numpy().ravel()[0]
    return logits, value


def _permute_parts(obs, perm, N, K):
    """The observation with part j of the result = part perm[j] of ``obs`` (order phases: actions are parts)."""
    A = max(N, K)
    o = {k: v.copy() for k, v in obs.items()}
    o["candidates"] = obs["candidates"].reshape(N, K, FC)[perm].ravel()
    o["parts"] = obs["parts"].reshape(N, FP)[perm].ravel()
    o["grasp_choice"] = obs["grasp_choice"].reshape(N, K)[perm].ravel()
    o["order"] = obs["order"].reshape(2, N, N)[:, :, perm].ravel()
    grasping = obs["phase"][0] == 1
    if grasping:
        o["current"] = obs["current"][perm]
    else:  # the actions are the parts: the mask and the action features move with them
        full = np.arange(A)
        full[:N] = perm
        o["action_mask"] = obs["action_mask"][full]
        o["action_features"] = obs["action_features"].reshape(A, FA)[full].ravel()
    return o


def _permute_slots(obs, sigma, N, K):
    """The observation with slot j of every part = slot sigma[j] (grasp phase: actions are slots)."""
    A = max(N, K)
    o = {k: v.copy() for k, v in obs.items()}
    o["candidates"] = obs["candidates"].reshape(N, K, FC)[:, sigma].ravel()
    o["grasp_choice"] = obs["grasp_choice"].reshape(N, K)[:, sigma].ravel()
    full = np.arange(A)
    full[:K] = sigma
    o["action_mask"] = obs["action_mask"][full]
    o["action_features"] = obs["action_features"].reshape(A, FA)[full].ravel()
    return o


N0, K0 = 5, 4
POL = _policy(N0, K0)


@settings(max_examples=25, deadline=None)
@given(perm=st.permutations(list(range(N0))), seed=st.integers(0, 10_000), phase=st.sampled_from([1, 2]), placed=st.integers(0, 3))
def test_order_phase_logits_follow_a_permutation_of_the_parts_and_the_value_does_not_change(perm, seed, phase, placed):
    rng = np.random.default_rng(seed)
    obs = _obs(rng, N0, K0, n=4, phase=phase, placed=placed)
    perm = np.array(perm)
    lo, vo = _logits_value(POL, obs)
    lp, vp = _logits_value(POL, _permute_parts(obs, perm, N0, K0))
    np.testing.assert_allclose(lp[:N0], lo[perm], rtol=1e-5, atol=1e-5)
    assert vp == pytest.approx(vo, abs=1e-5)
    # and it is not a constant: another observation scores the parts differently
    assert np.ptp(lo[:4]) > 1e-6


@settings(max_examples=25, deadline=None)
@given(sigma=st.permutations(list(range(K0))), perm=st.permutations(list(range(N0))), seed=st.integers(0, 10_000), part=st.integers(0, 3))
def test_grasp_phase_logits_follow_a_permutation_of_the_slots_and_ignore_one_of_the_parts(sigma, perm, seed, part):
    rng = np.random.default_rng(seed)
    obs = _obs(rng, N0, K0, n=4, phase=0, placed=part)
    obs["candidates"].reshape(N0, K0, FC)[:, :, 0] = np.repeat(obs["parts"].reshape(N0, FP)[:, :1], K0, 1)  # every slot valid
    sigma = np.array(sigma)
    lo, vo = _logits_value(POL, obs)
    ls, vs = _logits_value(POL, _permute_slots(obs, sigma, N0, K0))
    np.testing.assert_allclose(ls[:K0], lo[sigma], rtol=1e-5, atol=1e-5)
    assert vs == pytest.approx(vo, abs=1e-5)
    lp, vp = _logits_value(POL, _permute_parts(obs, np.array(perm), N0, K0))
    np.testing.assert_allclose(lp[:K0], lo[:K0], rtol=1e-5, atol=1e-5)  # the slots of the part being decided
    assert vp == pytest.approx(vo, abs=1e-5)


def test_masked_actions_have_zero_probability_and_are_never_chosen():
    rng = np.random.default_rng(3)
    for phase, placed in ((0, 1), (1, 2), (2, 0)):
        obs = _obs(rng, N0, K0, n=4, phase=phase, placed=placed)
        mask = obs["action_mask"].astype(bool)
        assert 0 < mask.sum() < mask.size
        logits, _ = _logits_value(POL, obs, mask)
        with torch.no_grad():
            t, _ = POL.obs_to_tensor(obs)
            probs = POL.get_distribution(t, action_masks=mask[None]).distribution.probs.numpy()[0]
        assert np.all(probs[~mask] == 0.0) and probs[mask].sum() == pytest.approx(1.0)
        assert np.all(logits[~mask] < -1e7)  # MaskableCategorical's "minus infinity"
        for s in range(20):
            a, _ = POL.predict(obs, action_masks=mask, deterministic=False)
            assert mask[int(a)]


def test_one_network_serves_any_number_of_parts_and_slots():
    """The weights do not depend on N or K: a policy built for N=3, K=4 loaded into one for N=6,
    K=8 gives the same logits on the same task padded further, and the same value."""
    small, big = _policy(3, 4, seed=1), _policy(6, 8, seed=2)
    assert sum(p.numel() for p in small.parameters()) == sum(p.numel() for p in big.parameters())
    big.load_state_dict(small.state_dict(), strict=True)
    rng = np.random.default_rng(7)
    for phase, placed in ((0, 1), (1, 1), (2, 0)):
        o3 = _obs(rng, 3, 4, n=3, phase=phase, placed=placed)
        o6 = {}
        o6["candidates"] = np.pad(o3["candidates"].reshape(3, 4, FC), ((0, 3), (0, 4), (0, 0))).ravel()
        o6["parts"] = np.pad(o3["parts"].reshape(3, FP), ((0, 3), (0, 0))).ravel()
        o6["grasp_choice"] = np.pad(o3["grasp_choice"].reshape(3, 4), ((0, 3), (0, 4))).ravel()
        o6["order"] = np.pad(o3["order"].reshape(2, 3, 3), ((0, 0), (0, 3), (0, 3))).ravel()
        o6["phase"] = o3["phase"]
        o6["current"] = np.pad(o3["current"], (0, 3))
        o6["action_mask"] = np.pad(o3["action_mask"], (0, 4))
        o6["action_features"] = np.pad(o3["action_features"].reshape(4, FA), ((0, 4), (0, 0))).ravel()
        m = o3["action_mask"].astype(bool)
        # with the masks: torch normalises logits over all actions, and the masked ones drop out
        l3, v3 = _logits_value(small, o3, m)
        l6, v6 = _logits_value(big, o6, o6["action_mask"])
        np.testing.assert_allclose(l6[:4][m], l3[m], rtol=1e-5, atol=1e-5)
        assert v6 == pytest.approx(v3, abs=1e-5)


def test_sizes_come_from_the_observation_space_and_bad_spaces_are_refused():
    assert observation_sizes(_space(6, 8)) == {"N": 6, "K": 8, "A": 8, "Fc": FC, "Fp": FP, "Fa": FA, "order": 1}
    sp = _space(3, 4)
    with pytest.raises(ConfigError, match="missing"):
        observation_sizes(spaces.Dict({k: v for k, v in sp.spaces.items() if k != "parts"}))
    with pytest.raises(ConfigError, match="actions"):
        SetActorCriticPolicy(sp, spaces.Discrete(7), lambda _: 3e-4)


def test_the_safe_checkpoint_saves_and_rebuilds_the_set_policy(tmp_path):
    pol = _policy(4, 3, seed=5)
    path = save_policy(pol, tmp_path / "set.pt", env={"k": 3, "max_parts": 4})
    lp = load_policy(path)
    assert type(lp.policy) is SetActorCriticPolicy and lp.spec["policy"]["class"] == "SetActorCriticPolicy"
    assert lp.spec["policy"]["features_extractor"] == {"class": "SetFeaturesExtractor", "kwargs": {"embed_dim": 16}}
    assert lp.env == {"k": 3, "max_parts": 4}
    rng = np.random.default_rng(11)
    for phase in (0, 1, 2):
        obs = _obs(rng, 4, 3, n=3, phase=phase, placed=1)
        la, va = _logits_value(pol, obs)
        lb, vb = _logits_value(lp.policy, obs)
        np.testing.assert_array_equal(la, lb)
        assert va == vb


@pytest.mark.slow
def test_maskable_ppo_learns_with_the_set_policy_on_the_env(tmp_path):
    """A few hundred MaskablePPO steps on the v0 env (case studies, K = 4, N = 3): the weights
    move, every action played is unmasked, and the trained policy round-trips the policy file
    and plays a whole episode."""
    from sb3_contrib import MaskablePPO

    from agents.policies import PPOPolicy
    from agents.train import make_env

    env = make_env("case_studies", {"k": 4, "max_parts": 3})
    model = MaskablePPO(SetActorCriticPolicy, env, n_steps=64, batch_size=32, n_epochs=2, seed=0, device="cpu",
                        policy_kwargs={"features_extractor_kwargs": {"embed_dim": 16}, "net_arch": {"pi": [16], "vf": [16]}})
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=192)
    after = model.policy.state_dict()
    assert model.num_timesteps >= 192
    assert any(not torch.equal(before[k], after[k]) for k in before)
    assert all(torch.isfinite(v).all() for v in after.values())
    path = save_policy(model.policy, tmp_path / "ppo_set.pt", env={"k": 4, "max_parts": 3})
    ppo = PPOPolicy.load(path)
    obs, _ = env.reset(options={"task_index": 1})
    ppo.reset(env)
    done = False
    while not done:
        mask = env.unwrapped.action_masks()
        a = ppo.predict(obs, mask)
        assert mask[a]
        obs, r, done, _, info = env.step(a)
    assert info["built"] in (True, False) and np.isfinite(r) and "invalid_action" not in info
