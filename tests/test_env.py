"""Conformance of ``gafd/MultiFunctionFinger-v0`` (issue: the Gymnasium environment).

Cheap by design: the paper's two case studies (2 parts) and a small procedural set (boxes,
cylinders and hex nuts, 120-point clouds) keep stage 1-2 at well under a second per task; the
environment's caches (stage 1-2, candidate features, built designs) are shared by the tests of
this module.
"""

from __future__ import annotations

import dataclasses
import os
import warnings

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env, data_equivalence  # noqa: E402

import envs  # noqa: E402
from envs.cache import default_env_cache  # noqa: E402
from envs.errors import InvalidAction  # noqa: E402
from envs.multifunction_finger import ACTION_FEATURES, CANDIDATE_FEATURES, PART_FEATURES, MultiFunctionFingerEnv, load_reward_weights  # noqa: E402
from envs.tasks import ConfigTaskSet, FolderTaskSet, ProceduralSpec, ProceduralTaskSet, load_task_set, task_key  # noqa: E402
from gafd import shapes  # noqa: E402
from gafd.design_config import load_design_config  # noqa: E402
from gafd.errors import ConfigError  # noqa: E402

ID = envs.ENV_ID


def small_procedural(split: str = "train", n_parts=(2, 3), seed: int = 0) -> ProceduralTaskSet:
    """A cheap generated task set: three quick families, 120-point clouds."""
    spec = ProceduralSpec(
        name=f"small:{split}", split=split, seed=seed, n_parts=n_parts, kinds=["box", "cylinder", "hex_nut"],
        part_materials=["aluminium", "abs"], grasp={"n_points": 120, "top": 16},
    )
    return ProceduralTaskSet(spec)


def run_episode(env, rng=None, policy="random", options=None, seed=None):
    """Play one episode; returns (observations, rewards, infos, actions)."""
    u = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    O, R, I, A = [obs], [], [info], []
    done = False
    while not done:
        if policy == "baseline":
            a = u.baseline_action()
        else:
            a = int(rng.choice(np.flatnonzero(u.action_masks())))
        obs, r, term, trunc, info = env.step(a)
        assert not trunc
        O.append(obs)
        R.append(r)
        I.append(info)
        A.append(a)
        done = term
    return O, R, I, A


@pytest.fixture(scope="module")
def cs_env():
    return MultiFunctionFingerEnv("case_studies")


# ----------------------------------------------------------------------------- registration, API


def test_registered_and_spaces():
    envs.register_envs()  # idempotent
    assert ID in gym.registry
    env = gym.make(ID, task_set="case_studies")
    u = env.unwrapped
    assert isinstance(u, MultiFunctionFingerEnv)
    assert env.action_space == gym.spaces.Discrete(8)
    N, K = u.max_parts, u.k
    shapes_ = {k: int(np.prod(s)) for k, s in u.observation_shapes.items()}
    assert shapes_ == {"candidates": N * K * len(CANDIDATE_FEATURES), "parts": N * len(PART_FEATURES), "grasp_choice": N * K,
                       "order": 2 * N * N, "phase": 3, "current": N, "action_mask": 8,
                       "action_features": 8 * len(ACTION_FEATURES)}
    for key, box in env.observation_space.spaces.items():
        assert box.dtype == np.float32 and box.shape == (shapes_[key],)
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))
    env.close()


def test_check_env_gymnasium_and_sb3():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with pytest.warns(DeprecationWarning, match="out of date"):  # v1 and v2 exist: gymnasium says so, once
        env = gym.make(ID, task_set="case_studies", invalid_action="penalize")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)  # the checker's advice: the unwrapped env of gymnasium.make
        # and through the wrappers of gymnasium.make (passive checker, order enforcing)
        run_episode(env, np.random.default_rng(0), seed=3)
        env.close()
        sb3_check_env(MultiFunctionFingerEnv("case_studies", invalid_action="penalize", render_mode="rgb_array"), warn=True)


def test_bad_arguments():
    with pytest.raises(ConfigError, match="invalid_action"):
        MultiFunctionFingerEnv("case_studies", invalid_action="ignore")
    with pytest.raises(ConfigError, match="max_parts"):
        MultiFunctionFingerEnv("case_studies", max_parts=9)
    with pytest.raises(ConfigError, match="unknown task set"):
        MultiFunctionFingerEnv("no_such_tasks")
    env = MultiFunctionFingerEnv("case_studies", max_parts=1)
    with pytest.raises(ConfigError, match="max_parts=1"):
        env.reset(seed=0)
    env = MultiFunctionFingerEnv("case_studies")
    with pytest.raises(ConfigError, match="reset options"):
        env.reset(options={"tsak": 1})
    with pytest.raises(InvalidAction, match="reset"):
        env.step(0)


# ----------------------------------------------------------------------------- determinism


def test_determinism_same_seed_same_everything():
    a, b = MultiFunctionFingerEnv("case_studies"), MultiFunctionFingerEnv("case_studies")
    for seed in (0, 1, 7):
        ra, rb = np.random.default_rng(seed), np.random.default_rng(seed)
        ea, eb = run_episode(a, ra, seed=seed), run_episode(b, rb, seed=seed)
        assert ea[3] == eb[3]
        assert data_equivalence(ea[0], eb[0], exact=True)
        assert ea[1] == eb[1]
        assert data_equivalence(ea[2], eb[2], exact=True)


def test_different_seeds_different_tasks(cs_env):
    seen = set()
    for seed in range(12):
        cs_env.reset(seed=seed)
        seen.add(cs_env.task.name)
    assert seen == {"case_study_1", "case_study_2"}
    ts = small_procedural()
    rng_tasks = {task_key(ts.task(ts.sample_index(np.random.default_rng(s)))) for s in range(20)}
    assert len(rng_tasks) == 20


@pytest.mark.slow
def test_procedural_reset_seeds():
    env = MultiFunctionFingerEnv(small_procedural())
    keys = []
    for seed in (0, 1):
        obs, info = env.reset(seed=seed)
        keys.append(task_key(env.task))
        assert 2 <= env.n_parts <= 3 and all(env.features.candidates)
        O, R, I, A = run_episode(env, np.random.default_rng(seed), seed=seed)
        assert I[-1]["phase"] == "done"
    assert keys[0] != keys[1]
    fresh = MultiFunctionFingerEnv(small_procedural())  # same seed, fresh env: same task
    fresh.reset(seed=0)
    assert task_key(fresh.task) == keys[0]


def test_reset_does_not_leak(cs_env):
    obs0, info0 = MultiFunctionFingerEnv("case_studies").reset(seed=5)
    run_episode(cs_env, np.random.default_rng(0), seed=11)
    obs1, info1 = cs_env.reset(seed=5)
    assert data_equivalence(obs0, obs1, exact=True) and data_equivalence(info0, info1, exact=True)
    assert cs_env.design is None and cs_env.phase == "grasp"
    assert not obs1["grasp_choice"].any() and not obs1["order"].any()


# ----------------------------------------------------------------------------- masks and rewards


def test_random_masked_policy_200_episodes():
    """200 episodes of a random masked policy (K = 2 keeps the distinct designs, i.e. the builds, to 32)."""
    env = MultiFunctionFingerEnv("case_studies", k=2)
    rng = np.random.default_rng(0)
    w = env.weights
    for ep in range(200):
        O, R, I, A = run_episode(env, rng, seed=ep)
        assert len(A) == 3 * env.n_parts - 2
        for o in O:
            assert env.observation_space.contains(o)
        for r, info in zip(R, I[1:]):
            terms = info["reward_epsilon"] + info["reward_success"] + info["reward_collision_free"] + info["reward_penalty"]
            assert r == pytest.approx(terms, abs=1e-12)
        last = I[-1]
        assert last["phase"] == "done" and "design" in last
        assert -w.infeasible_penalty <= R[-1] <= w.epsilon + w.success + w.collision_free
        assert sum(R[:-1]) == 0.0


def test_random_masked_policy_full_k(cs_env):
    rng = np.random.default_rng(1)
    for ep in range(6):
        O, R, I, A = run_episode(cs_env, rng, seed=100 + ep)
        assert np.isfinite(R[-1])
        assert cs_env.observation_space.contains(O[-1])


def _masked_actions_raise(env, rng):
    """Step through one episode trying every masked action first (each must raise, state unchanged)."""
    obs, info = env.reset(seed=int(rng.integers(1000)))
    done = False
    while not done:
        mask = env.action_masks()
        assert mask.dtype == bool and mask.shape == (env.action_space.n,)
        assert np.array_equal(mask, info["action_mask"]) and np.array_equal(mask, obs["action_mask"].astype(bool))
        for a in np.flatnonzero(~mask):
            with pytest.raises(InvalidAction, match="masked"):
                env.step(int(a))
            assert np.array_equal(env.action_masks(), mask)
        for bad in (-1, env.action_space.n, 1.5, "x"):
            with pytest.raises(InvalidAction):
                env.step(bad)
        obs, r, done, _, info = env.step(int(rng.choice(np.flatnonzero(mask))))
    with pytest.raises(InvalidAction, match="ended"):
        env.step(0)


def test_masked_actions_raise():
    env = MultiFunctionFingerEnv("case_studies", invalid_action="raise")  # the default penalizes
    _masked_actions_raise(env, np.random.default_rng(2))


@pytest.mark.slow
def test_masked_actions_raise_three_parts():
    env = MultiFunctionFingerEnv(small_procedural(n_parts=(3, 3)), clash=False, invalid_action="raise")
    _masked_actions_raise(env, np.random.default_rng(3))
    assert env.n_parts == 3


def test_masked_action_penalized():
    env = MultiFunctionFingerEnv("case_studies", invalid_action="penalize")
    pen = env.weights.invalid_action_penalty
    env.reset(seed=0)
    env.step(0)
    env.step(0)  # the left order: part 0 first
    obs, r, term, trunc, info = env.step(int(np.flatnonzero(~env.action_masks())[0]))  # part 0 again, masked
    assert term and not trunc and r == -pen and info["reward_penalty"] == -pen and "invalid_action" in info
    assert env.observation_space.contains(obs)
    # out of the action space still raises
    env.reset(seed=0)
    with pytest.raises(InvalidAction):
        env.step(99)


def test_reward_weights(tmp_path):
    w = load_reward_weights()
    assert w.epsilon > 0 and w.infeasible_penalty > 0
    p = tmp_path / "r.yaml"
    p.write_text("epsilon: 2.0\nsuccess: 0.0\ncollision_free: 0.0\ninfeasible_penalty: 3.0\ninvalid_action_penalty: 1.0\n")
    env = MultiFunctionFingerEnv("case_studies", reward=p)
    O, R, I, A = run_episode(env, policy="baseline", options={"task_index": 1})
    last = I[-1]
    if last["built"]:
        assert R[-1] == pytest.approx(2.0 * last["epsilon_score"])
    else:
        assert R[-1] == -3.0
    with pytest.raises(ConfigError, match="unknown key"):
        MultiFunctionFingerEnv("case_studies", reward={"epsilonn": 1.0})


# ----------------------------------------------------------------------------- the baseline = gafd design


@pytest.mark.parametrize("name", ["case_study_1", "case_study_2"])
def test_baseline_reproduces_run_design(cs_env, name):
    from envs.outcome import clean_info
    from gafd.pipeline import LOOP_REPORT_KEYS, run_design

    O, R, I, A = run_episode(cs_env, policy="baseline", options={"task": load_design_config(name)})
    ref = run_design(load_design_config(name))
    assert ref.loop["designs_evaluated"] == 1  # the paper's loop needs one design on the case studies
    rep = clean_info({k: v for k, v in ref.report().items() if k not in LOOP_REPORT_KEYS})  # how it was chosen: not in the env's info
    assert I[-1]["design"] == rep
    assert I[-1]["feasible"] == ref.feasible and I[-1]["reasons"] == ref.reasons
    if ref.merged is not None:
        assert cs_env.design.order == ref.order
        # the observation's own-fingertip figures are the merge's "before" figures
        t = cs_env.features
        for i, n in enumerate(t.names):
            c = t.candidates[i][0]
            pr = cs_env.design.merged.parts[n]
            assert c.ap == (pr.ap_before["left"], pr.ap_before["right"])
            assert c.as_ == (pr.as_before["left"], pr.as_before["right"])
            assert c.epsilon_initial == pytest.approx(pr.epsilon_initial, rel=1e-12, abs=1e-15)


def test_slots_are_distinct(cs_env):
    cs_env.reset(options={"task_index": 0})
    for i, n in enumerate(cs_env.features.names):
        grasps = cs_env.prepared.parts[n].ranking.grasps
        ranks = cs_env.slot_ranks(i)
        assert ranks[0] == 0 and ranks == sorted(ranks) and 1 <= len(ranks) <= cs_env.k
        for a in range(len(ranks)):
            for b in range(a):
                ga, gb = grasps[ranks[a]], grasps[ranks[b]]
                dd = np.linalg.norm(ga.contacts[:, None] - gb.contacts[None], axis=-1)
                same = ga.jaw[:, None] == gb.jaw[None]
                assert not (np.where(same, dd, np.inf).min(axis=1) <= cs_env.distinct_mm).all()


# ----------------------------------------------------------------------------- vectorised


def _vec_masks_ok(masks, n, n_actions=5):
    """Masks of n sub-envs with K = 2 (so the action space is max(K, max_parts) = 5)."""
    masks = np.asarray(masks)
    assert masks.shape == (n, n_actions) and masks.dtype == bool and masks.any(axis=1).all()
    return masks


@pytest.mark.slow
def test_make_vec_async_with_masks():
    venv = gym.make_vec(ID, num_envs=2, vectorization_mode="async", task_set="case_studies", k=2)
    try:
        obs, info = venv.reset(seed=0)
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(12):
            masks = _vec_masks_ok(np.stack(venv.call("action_masks")), 2)
            assert np.array_equal(masks, info["action_mask"])
            actions = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
            obs, r, term, trunc, info = venv.step(actions)
            ends += int(term.sum())
        assert ends >= 2
    finally:
        venv.close()


@pytest.mark.slow
def test_sb3_subproc_vec_env_with_masks():
    from sb3_contrib.common.maskable.utils import get_action_masks
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = SubprocVecEnv([lambda: MultiFunctionFingerEnv("case_studies", k=2) for _ in range(2)])
    try:
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(12):
            masks = _vec_masks_ok(get_action_masks(venv), 2)
            obs, r, done, infos = venv.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
            ends += int(done.sum())
        assert ends >= 2
    finally:
        venv.close()


@pytest.mark.slow
def test_maskable_ppo_learns_a_few_steps():
    import torch
    from sb3_contrib import MaskablePPO

    torch.set_num_threads(1)
    model = MaskablePPO("MultiInputPolicy", MultiFunctionFingerEnv("case_studies", k=2), n_steps=16, batch_size=8, n_epochs=1, seed=0, device="cpu")
    model.learn(32)


# ----------------------------------------------------------------------------- simulation, render, export


def test_simulate_reward_term(monkeypatch):
    """The success term with a stand-in for the MuJoCo pick (the real one: test_simulated_episode)."""
    from envs import multifunction_finger as mf

    calls = []

    def fake(design, names=None, **kw):
        calls.append(design)
        return {n: {"success": n == "ball", "slip_mm": 0.1} for n in design.parts}

    monkeypatch.setattr(mf, "simulate_design", fake)

    default_env_cache().designs.clear()
    env = MultiFunctionFingerEnv("case_studies", simulate=True)
    O, R, I, A = run_episode(env, policy="baseline", options={"task_index": 1})
    last = I[-1]
    assert last["built"]  # case study 2 with the paper's decisions is a feasible design
    assert calls and last["simulated"] and last["success_rate"] == 0.5
    assert last["reward_success"] == pytest.approx(env.weights.success * 0.5)
    assert last["sim"]["ball"]["success"] is True
    default_env_cache().designs.clear()


def test_a_pick_scene_that_cannot_be_simulated_fails_that_part_only(monkeypatch):
    from envs import multifunction_finger as mf
    from gafd.errors import GafdError

    def fake(design, names=None, **kw):
        if names == ["ball"]:
            raise GafdError("MuJoCo rejected the pick scene of 'ball': mesh volume is too small")
        return {n: {"success": True} for n in names}

    monkeypatch.setattr(mf, "simulate_design", fake)
    default_env_cache().designs.clear()
    env = MultiFunctionFingerEnv("case_studies", simulate=True)
    with pytest.warns(UserWarning, match="could not be simulated"):
        O, R, I, A = run_episode(env, policy="baseline", options={"task_index": 1})
    last = I[-1]
    assert last["simulated"] and last["success_rate"] == 0.5
    assert last["sim"]["ball"]["success"] is False and "too small" in last["sim"]["ball"]["error"]
    assert last["parts"]["ball"]["pick_success"] is False
    default_env_cache().designs.clear()


@pytest.mark.slow
def test_simulated_episode():
    env = MultiFunctionFingerEnv("case_studies", simulate=True)
    O, R, I, A = run_episode(env, policy="baseline", options={"task_index": 0})
    last = I[-1]
    assert last["built"]  # case study 1 with the paper's decisions is a feasible design
    assert last["simulated"] and set(last["sim"]) == set(env.task.parts[i].name for i in range(2))
    assert last["success_rate"] == 1.0  # both parts are picked (measured: see agents/checkpoints/eval_case_studies)
    assert last["reward_success"] == pytest.approx(env.weights.success)


def test_render_rgb_array():
    env = MultiFunctionFingerEnv("case_studies", render_mode="rgb_array")
    assert MultiFunctionFingerEnv("case_studies").render() is None
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 0
    run_episode(env, policy="baseline", options={"task_index": 1})
    img2 = env.render()
    assert img2.dtype == np.uint8 and img2.shape[2] == 3


@pytest.mark.slow
def test_save_design(tmp_path):
    env = MultiFunctionFingerEnv("case_studies")
    out = tmp_path / "design"
    O, R, I, A = run_episode(env, policy="baseline", options={"task_index": 1, "save_design": str(out)})
    assert I[-1]["built"]
    assert I[-1]["saved_design"] == str(out)
    for f in ("finger_left.stl", "finger_right.stl", "report.json"):
        assert (out / f).is_file()


# ----------------------------------------------------------------------------- task sets


def test_task_sets_by_name(tmp_path):
    cs = load_task_set("case_studies")
    assert isinstance(cs, ConfigTaskSet) and [c.name for c in cs.configs] == ["case_study_1", "case_study_2"]
    for split in ("train", "validation", "test"):
        ts = load_task_set(f"procedural:{split}")
        assert isinstance(ts, ProceduralTaskSet) and ts.spec.split == split
    assert load_task_set("case_study_1").size == 1
    with pytest.raises(ConfigError, match="splits"):
        load_task_set("procedural:dev")
    with pytest.raises(ConfigError, match="not a folder"):
        load_task_set(f"folder:{tmp_path / 'nope'}")
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: procedural\nkinds: [teapot]\n")
    with pytest.raises(ConfigError, match="teapot"):
        load_task_set(bad)


def test_procedural_deterministic_and_within_gripper():
    a, b = small_procedural(), small_procedural()
    for i in (0, 5, 123456):
        assert a.task(i) == b.task(i)
    from gafd.config import load_gripper, load_materials

    g, m = load_gripper(a.spec.gripper), load_materials()
    for i in range(10):
        cfg = a.task(i)
        assert 2 <= len(cfg.parts) <= 3
        for p in cfg.parts:
            mesh = shapes.make_shape(p.shape.kind, **p.shape.params)
            assert shapes.part_width(p.shape.kind, p.shape.params) <= g.max_opening_mm
            assert mesh.volume * m.material(p.material).density_kg_mm3 <= g.payload_kg
            assert p.pose in (0, 1, 2)


def test_procedural_splits_share_no_parameters():
    seen = {}
    for split in ("train", "test"):
        ts = small_procedural(split, n_parts=(2, 2))
        vals = set()
        for i in range(15):
            for p in ts.task(i).parts:
                assert shapes.split_of(p.shape.kind, p.shape.params) == split
                vals.add((p.shape.kind, shapes.primary_value(p.shape.kind, p.shape.params)))
        seen[split] = vals
    assert not seen["train"] & seen["test"]


def test_folder_task_set(tmp_path):
    for name, kind, params in (("a_box", "box", {}), ("b_cyl", "cylinder", {"diameter": 20.0, "height": 30.0}), ("c_nut", "hex_nut", {})):
        shapes.make_shape(kind, **params).export(tmp_path / f"{name}.stl")
    (tmp_path / "notes.txt").write_text("not a mesh")
    ts = load_task_set(f"folder:{tmp_path}:mm", max_parts=3)
    assert isinstance(ts, FolderTaskSet) and len(ts.files) == 3
    for i in range(5):
        cfg = ts.task(i)
        assert 2 <= len(cfg.parts) <= 3 and all(p.file and p.units == "mm" for p in cfg.parts)
        assert cfg == ts.task(i)
    assert load_task_set(f"folder:{tmp_path}:cm").task(0).parts[0].units == "cm"
    spec = tmp_path / "mine.yaml"
    spec.write_text(f"kind: folder\npath: {tmp_path}\nmode: all\n")
    one = load_task_set(spec)
    assert one.size == 1 and [p.name for p in one.task(0).parts] == ["a_box", "b_cyl", "c_nut"]


@pytest.mark.slow
def test_folder_task_episode(tmp_path):
    shapes.make_shape("box", size_x=30.0, size_y=20.0, size_z=10.0).export(tmp_path / "box.stl")
    shapes.make_shape("cylinder", diameter=20.0, height=30.0).export(tmp_path / "cyl.stl")
    env = MultiFunctionFingerEnv(f"folder:{tmp_path}", max_parts=2)
    O, R, I, A = run_episode(env, np.random.default_rng(0), seed=0)
    assert env.n_parts == 2 and np.isfinite(R[-1])


def test_action_features_follow_the_decision(cs_env):
    """obs["action_features"]: the paper's decision is marked, masked actions are 0, and the order
    phase reads the pairwise merge shares of the chosen slots (gafd.multifunction.pair_retention)."""
    from gafd.fingertip import part_in_gripper_frame
    from gafd.multifunction import pair_retention
    from gafd.pipeline import merge_params

    obs, info = cs_env.reset(options={"task_index": 0})
    A, F = cs_env.n_actions, len(ACTION_FEATURES)
    t = cs_env.features
    prepared = cs_env.prepared
    while True:
        f = obs["action_features"].reshape(A, F)
        mask = info["action_mask"]
        assert (f[~mask] == 0).all() and ((0 <= f) & (f <= 1)).all()
        assert f[cs_env.baseline_action(), -1] == 1.0 and f[:, -1].sum() == 1.0
        if cs_env.phase == "left":  # two parts: one step, the main part; the other one comes after it
            names = t.names
            base, _ = merge_params(prepared, names)
            placed = [(part_in_gripper_frame(prepared.parts[n].part.mesh, g), g) for n, g in (
                (n, prepared.parts[n].ranking.grasps[t.candidates[i][cs_env.grasp_slots[i]].rank]) for i, n in enumerate(names))]
            for a in (0, 1):
                r = pair_retention(placed[a], [placed[1 - a]], base)
                assert f[a, 4] == f[a, 5] == 1.0  # nothing placed yet
                assert f[a, 6] == pytest.approx(r[0, 0, 0], abs=1e-6)  # a's share with the other after it
                assert f[a, 7] == pytest.approx(r[0, 0, 1], abs=1e-6)  # the other's share after a
            assert len({round(float(x), 6) for x in f[:2, 6]}) == 2  # the order matters here
        elif cs_env.phase == "grasp" and cs_env.position == 0:
            assert (f[mask, 2] == 1.0).all()  # nothing chosen yet
            assert f[0, 0] == 1.0  # slot 0 has the best epsilon
        if cs_env.phase == "done":
            break
        obs, _, done, _, info = cs_env.step(cs_env.baseline_action())
        if done:
            assert (obs["action_features"] == 0).all()
            break


def test_design_cache_keeps_reward_figures_only(cs_env):
    """A cached outcome holds no Design (several MB each); env.design rebuilds the same one."""
    def play():
        cs_env.reset(options={"task_index": 0})
        while True:
            _, r, done, _, info = cs_env.step(cs_env.baseline_action())
            if done:
                return r, info

    r1, info1 = play()
    d1 = cs_env.design
    designs = cs_env.cache.designs
    assert all(designs.get(key).design is None for key in designs.keys())
    cs_env.cache.full_designs.clear()
    r2, info2 = play()
    assert cs_env.last_timing["cached"] == 1.0 and r2 == r1 and info2["design"] == info1["design"]
    assert not cs_env.design_in_memory  # not kept: rebuilt on first access
    d2 = cs_env.design
    assert d2 is not None and d2 is not d1 and d2.feasible
    for jaw in ("left", "right"):
        assert d2.fingers[jaw].mesh.volume == pytest.approx(d1.fingers[jaw].mesh.volume, rel=1e-9)


# ----------------------------------------------------------------------------- caches and feature tables


def test_env_cache_is_an_object_the_env_is_handed():
    """An env with its own EnvCache fills that one, not the process-wide default; stats, sizes and
    clear_caches go through it."""
    from envs.cache import EnvCache

    own = EnvCache(design_size=4)
    env = MultiFunctionFingerEnv("case_studies", k=2, clash=False, cache=own, design_cache_size=16)
    shared = MultiFunctionFingerEnv("case_studies", k=2, clash=False)
    assert env.cache is own and shared.cache is default_env_cache()
    assert own.stats()["designs"]["maxsize"] == 16
    MultiFunctionFingerEnv("case_studies", k=2, cache=own, design_cache_size=8)
    assert own.stats()["designs"]["maxsize"] == 16  # it never shrinks (the cache may be shared)
    before = default_env_cache().stats()["tasks"]
    run_episode(env, policy="baseline", options={"task_index": 0})
    st = own.stats()
    assert st["tasks"]["size"] == 1 and st["candidates"]["size"] == env.n_parts and st["designs"]["size"] == 1
    assert default_env_cache().stats()["tasks"]["size"] == before["size"]
    run_episode(env, policy="baseline", options={"task_index": 0})
    assert own.stats()["designs"]["hits"] == 1 and env.last_timing["cached"] == 1.0
    env.clear_caches()
    assert all(s["size"] == 0 for s in own.stats().values())
    with pytest.raises(ConfigError, match="design_cache_size"):
        MultiFunctionFingerEnv("case_studies", design_cache_size=-1)


def test_feature_tables_are_named_fields():
    from gafd.candidates import (ACTION_INDEX, CANDIDATE_INDEX, PART_INDEX, ActionFeatures, CandidateFeatures,
                                 PartFeatures)

    for table, index, cls in ((CANDIDATE_FEATURES, CANDIDATE_INDEX, CandidateFeatures), (PART_FEATURES, PART_INDEX, PartFeatures),
                              (ACTION_FEATURES, ACTION_INDEX, ActionFeatures)):
        names = [f.name for f in dataclasses.fields(cls)]
        assert [t[0] for t in table] == names and [index[n] for n in names] == list(range(len(names)))
        assert all(lo < hi for _, lo, hi in table)
    assert len(CANDIDATE_FEATURES) == 16 and len(PART_FEATURES) == 12 and len(ACTION_FEATURES) == 10


def test_invalid_action_is_a_gafd_error():
    from gafd.errors import GafdError

    assert issubclass(InvalidAction, GafdError)
