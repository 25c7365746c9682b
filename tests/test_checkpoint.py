"""Policy checkpoints are data, not code (``agents.checkpoint``).

``tests/data/ppo_gafd_reference.npz`` was recorded with the old shipped SB3 zip
(``agents/checkpoints/ppo_gafd.zip``, loaded with ``MaskablePPO.load`` before it was converted
and removed): 87 observations and masks of the case studies and pool:test tasks 0, 3 and 7
(greedy and random episodes, ``simulate=False``), with the zip's deterministic action and masked
action probabilities for each. The shipped policy file must give the same.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from gymnasium import spaces as S  # noqa: E402

from agents import CHECKPOINT_DIR, DEFAULT_CHECKPOINT  # noqa: E402
from agents.checkpoint import (  # noqa: E402
    FORMAT, VERSION, convert_sb3_zip, is_sb3_zip, load_policy, save_policy, space_from_json, space_to_json,
)
from agents.policies import PPOPolicy, make_policy  # noqa: E402
from gafd.errors import CheckpointError, GafdError  # noqa: E402

REFERENCE = Path(__file__).resolve().parent / "data" / "ppo_gafd_reference.npz"


class Payload:
    """Unpickling this object runs code: it writes ``marker`` (what a crafted checkpoint would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('code ran')",))


def _reference():
    z = np.load(REFERENCE, allow_pickle=False)
    keys = [k[4:] for k in z.files if k.startswith("obs_")]
    obs = [{k: z["obs_" + k][i] for k in keys} for i in range(len(z["actions"]))]
    return obs, z["masks"], z["actions"], z["probs"]


def _actions_and_probs(policy, obs, masks):
    acts, probs = [], []
    for o, m in zip(obs, masks):
        a, _ = policy.predict(o, action_masks=m, deterministic=True)
        acts.append(int(np.asarray(a).reshape(())))
        with torch.no_grad():
            t, _ = policy.obs_to_tensor(o)
            probs.append(policy.get_distribution(t, action_masks=m[None]).distribution.probs.numpy().reshape(-1))
    return np.array(acts), np.array(probs)


def _one_line_error(e: BaseException) -> str:
    msg = str(e)
    assert "\n" not in msg and msg.strip() == msg and msg, repr(msg)
    return msg


@pytest.fixture(scope="module")
def shipped():
    return PPOPolicy.load(DEFAULT_CHECKPOINT)


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory, shipped):
    """A legitimate stable-baselines3 MaskablePPO zip holding the shipped policy's weights."""
    import gymnasium as gym
    from sb3_contrib import MaskablePPO

    pol = shipped.policy

    class Spaces(gym.Env):
        observation_space = pol.observation_space
        action_space = pol.action_space

        def reset(self, *, seed=None, options=None):  # pragma: no cover (never stepped)
            return self.observation_space.sample(), {}

        def step(self, action):  # pragma: no cover
            return self.observation_space.sample(), 0.0, True, False, {}

    model = MaskablePPO("MultiInputPolicy", Spaces(), n_steps=8, batch_size=8, policy_kwargs={"net_arch": [128, 128]}, device="cpu", seed=0)
    model.policy.load_state_dict(pol.state_dict())
    d = tmp_path_factory.mktemp("sb3")
    model.save(str(d / "old.zip"))
    (d / "old.json").write_text(json.dumps({"env": shipped.env_kwargs}))
    return d / "old.zip"


def _crafted_sb3_zip(legit: Path, out: Path, marker: Path) -> Path:
    """``legit`` with one more cloudpickled entry in its ``data`` that runs code when SB3 loads it."""
    import pickle

    with zipfile.ZipFile(legit) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    data = json.loads(entries["data"])
    data["learning_rate_schedule"] = {":type:": "<class 'function'>", ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(out, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)
    return out


def test_shipped_policy_file_predicts_the_actions_the_old_sb3_zip_predicted(shipped):
    assert DEFAULT_CHECKPOINT.suffix == ".pt" and not is_sb3_zip(DEFAULT_CHECKPOINT)
    assert not list(CHECKPOINT_DIR.glob("*.zip")), "the pickle-based SB3 zip is no longer shipped"
    obs, masks, actions, probs = _reference()
    got_a, got_p = _actions_and_probs(shipped.policy, obs, masks)
    np.testing.assert_array_equal(got_a, actions)
    np.testing.assert_allclose(got_p, probs, rtol=0, atol=1e-6)
    # and through PPOPolicy.predict (what gafd compare calls)
    assert [shipped.predict(o, m) for o, m in zip(obs, masks)] == actions.tolist()
    assert shipped.env_kwargs == json.loads((CHECKPOINT_DIR / "ppo_gafd.json").read_text())["env"]


def test_sb3_zip_with_a_pickle_payload_is_refused_without_running_it(sb3_zip, tmp_path):
    marker = tmp_path / "pwned"
    bad = _crafted_sb3_zip(sb3_zip, tmp_path / "ppo_gafd.zip", marker)
    for load in (lambda: PPOPolicy.load(bad), lambda: load_policy(bad), lambda: PPOPolicy.load(tmp_path),
                 lambda: make_policy("ppo_search", checkpoint=bad), lambda: convert_sb3_zip(bad, tmp_path / "x.pt")):
        with pytest.raises(CheckpointError) as ei:
            load()
        msg = _one_line_error(ei.value)
        assert "pickle" in msg and "--trust-pickle" in msg
        assert not marker.exists(), "loading a checkpoint ran code from it"
    assert not (tmp_path / "x.pt").exists()
    # the payload is live: the explicit opt-in unpickles it (which is why it is refused by default)
    with contextlib.suppress(CheckpointError):
        load_policy(bad, trust_pickle=True)
    assert marker.read_text() == "code ran"


def test_torch_file_with_a_pickle_payload_is_refused_without_running_it(shipped, tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "evil.pt"
    sd = shipped.policy.state_dict()
    torch.save({"format": FORMAT, "version": VERSION, "spec": "{}", "state_dict": sd, "hook": Payload(marker)}, bad)
    for load in (lambda: PPOPolicy.load(bad), lambda: load_policy(bad, trust_pickle=True)):
        with pytest.raises(CheckpointError, match="weights-only loader refused it") as ei:
            load()
        _one_line_error(ei.value)
        assert not marker.exists(), "loading a checkpoint ran code from it"
    torch.load(bad, weights_only=False)  # the payload is live
    assert marker.exists()


def test_cli_refuses_a_crafted_checkpoint_in_one_line_with_exit_2(sb3_zip, tmp_path):
    marker = tmp_path / "pwned"
    bad = _crafted_sb3_zip(sb3_zip, tmp_path / "crafted.zip", marker)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for args in (["compare", "--policies", "ppo", "--checkpoint", str(bad), "--tasks", "case_study_1", "--episodes", "1",
                  "--out", str(tmp_path / "cmp"), "--quiet"],
                 ["convert-checkpoint", str(bad), str(tmp_path / "crafted.pt")]):
        p = subprocess.run([sys.executable, "-m", "gafd.cli", *args], capture_output=True, text=True, timeout=180, env=env)
        assert p.returncode == 2, p.stderr[-2000:]
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "--trust-pickle" in lines[0] and "Traceback" not in p.stderr, p.stderr[-2000:]
        assert not marker.exists() and not (tmp_path / "cmp").exists() and not (tmp_path / "crafted.pt").exists()


def test_trust_pickle_reads_a_legitimate_sb3_zip_and_conversion_keeps_its_predictions(sb3_zip, tmp_path):
    obs, masks, actions, probs = _reference()
    with pytest.raises(CheckpointError, match="--trust-pickle"):
        PPOPolicy.load(sb3_zip)
    old = PPOPolicy.load(sb3_zip, trust_pickle=True)
    assert old.env_kwargs["k"] == 4 and old.env_kwargs["max_parts"] == 3
    np.testing.assert_array_equal(_actions_and_probs(old.policy, obs, masks)[0], actions)
    with pytest.raises(CheckpointError, match="trust-pickle"):
        convert_sb3_zip(sb3_zip, tmp_path / "new.pt")
    assert not (tmp_path / "new.pt").exists()
    dst = convert_sb3_zip(sb3_zip, tmp_path / "new.pt", trust_pickle=True)
    new = load_policy(dst)
    assert new.source_format == FORMAT and new.env == old.env_kwargs  # the env settings came from old.json
    got_a, got_p = _actions_and_probs(new.policy, obs, masks)
    np.testing.assert_array_equal(got_a, actions)
    np.testing.assert_allclose(got_p, probs, rtol=0, atol=1e-6)
    for k, v in old.policy.state_dict().items():
        assert torch.equal(v, new.policy.state_dict()[k]), k
    before = dst.read_bytes()
    with pytest.raises(CheckpointError, match="exists"):
        convert_sb3_zip(sb3_zip, dst, trust_pickle=True)
    assert dst.read_bytes() == before


@pytest.mark.slow
def test_cli_trust_pickle_converts_a_legitimate_sb3_zip(sb3_zip, tmp_path):
    dst = tmp_path / "cli.pt"
    p = subprocess.run([sys.executable, "-m", "gafd.cli", "convert-checkpoint", str(sb3_zip), str(dst), "--trust-pickle"],
                       capture_output=True, text=True, timeout=180, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == 0, p.stderr[-2000:]
    obs, masks, actions, _ = _reference()
    np.testing.assert_array_equal(_actions_and_probs(load_policy(dst).policy, obs, masks)[0], actions)


def _rewrite(src: Path, dst: Path, **change) -> Path:
    obj = torch.load(src, weights_only=True)
    spec = json.loads(obj["spec"])
    for k, v in change.pop("spec", {}).items():
        spec["policy"][k] = v
    obj["spec"] = json.dumps(spec)
    obj.update(change)
    torch.save(obj, dst)
    return dst


@pytest.mark.parametrize("case, match", [
    ("text", "not a GAFD policy file"),
    ("json", "not a GAFD policy file"),
    ("plain_tensor", "not a GAFD policy file"),
    ("version", "format version 99"),
    ("net_arch", "the spec.s architecture needs"),
    ("weights_missing", "do not match the architecture"),
    ("activation", "unknown activation"),
    ("spec_json", "not valid JSON"),
    ("nan", "NaN"),
])
def test_files_that_are_not_a_valid_policy_file_are_refused_in_one_line(case, match, tmp_path):
    f = tmp_path / "p.pt"
    if case == "text":
        f.write_text("not a checkpoint\n")
    elif case == "json":
        f.write_text(json.dumps({"format": FORMAT}))
    elif case == "plain_tensor":
        torch.save(torch.zeros(3), f)
    elif case == "version":
        _rewrite(DEFAULT_CHECKPOINT, f, version=99)
    elif case == "net_arch":
        _rewrite(DEFAULT_CHECKPOINT, f, spec={"net_arch": [64, 64]})
    elif case == "weights_missing":
        obj = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
        del obj["state_dict"]["value_net.bias"]
        torch.save(obj, f)
    elif case == "activation":
        _rewrite(DEFAULT_CHECKPOINT, f, spec={"activation_fn": "os.system"})
    elif case == "spec_json":
        _rewrite(DEFAULT_CHECKPOINT, f)
        obj = torch.load(f, weights_only=True)
        obj["spec"] = "{not json"
        torch.save(obj, f)
    elif case == "nan":
        obj = torch.load(DEFAULT_CHECKPOINT, weights_only=True)
        obj["state_dict"]["action_net.bias"][0] = float("nan")
        torch.save(obj, f)
    with pytest.raises(CheckpointError, match=match) as ei:
        PPOPolicy.load(f)
    assert isinstance(ei.value, GafdError)
    _one_line_error(ei.value)


def test_save_policy_round_trips_and_writes_atomically(shipped, tmp_path):
    out = save_policy(shipped.policy, tmp_path / "copy.pt", env={"k": 4, "max_parts": 3})
    assert [p.name for p in tmp_path.iterdir()] == ["copy.pt"]  # no temporary file left
    lp = load_policy(out)
    assert lp.env == {"k": 4, "max_parts": 3}
    assert lp.spec["observation_space"] == space_to_json(shipped.policy.observation_space)
    for k, v in shipped.policy.state_dict().items():
        assert torch.equal(v, lp.policy.state_dict()[k]), k


_bounds = st.one_of(st.floats(-1e6, 1e6, allow_nan=False, width=32), st.sampled_from([-np.inf, np.inf]))


@settings(max_examples=60, deadline=None)
@given(shape=st.lists(st.integers(1, 4), min_size=1, max_size=3), data=st.data(),
       dtype=st.sampled_from([np.float32, np.float64]), uniform=st.booleans(), n=st.integers(1, 9), start=st.integers(-3, 3))
def test_spaces_survive_json(shape, data, dtype, uniform, n, start):
    size = int(np.prod(shape))
    if uniform:
        lo = np.full(shape, data.draw(st.one_of(st.floats(-1e6, 0, width=32), st.just(-np.inf))))
    else:
        lo = np.array(data.draw(st.lists(_bounds, min_size=size, max_size=size)), dtype).reshape(shape)
    hi = np.where(np.isfinite(lo), lo + data.draw(st.floats(0, 1e3, width=32)), np.inf)
    box = S.Box(lo.astype(dtype), hi.astype(dtype), shape=tuple(shape), dtype=dtype)
    keys = data.draw(st.lists(st.sampled_from(["z", "a", "m", "b"]), min_size=1, max_size=4, unique=True))
    space = S.Dict([(k, box if i % 2 == 0 else S.Discrete(n, start=start)) for i, k in enumerate(keys)])
    back = space_from_json(json.loads(json.dumps(space_to_json(space), allow_nan=False)))
    assert list(back.spaces) == keys  # the order a features extractor concatenates in
    for k in keys:
        assert back[k] == space[k]
        if isinstance(space[k], S.Box):
            np.testing.assert_array_equal(back[k].low, space[k].low)
            np.testing.assert_array_equal(back[k].high, space[k].high)


@pytest.mark.slow
def test_gafd_train_writes_the_safe_policy_file(tmp_path):
    """A tiny run (8 steps) writes ppo_gafd.pt, which loads without --trust-pickle; its SB3 zip does not."""
    from agents.train import train

    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(
        "train_tasks: case_studies\nval_tasks: case_studies\nn_envs: 1\ntotal_timesteps: 8\nmax_wall_minutes: 5\n"
        "eval_freq_steps: 1000000\neval_episodes: 1\ncheckpoint_freq_steps: 1000000\n"
        "env: {k: 4, max_parts: 3, simulate: false}\nppo: {n_steps: 8, batch_size: 8, n_epochs: 1, net_arch: [16]}\n")
    run = train(cfg, out_dir=tmp_path / "runs")
    pol = PPOPolicy.load(run)
    assert pol.path == str(run / "ppo_gafd.pt") and pol.env_kwargs["k"] == 4 and pol.env_kwargs["simulate"] is False
    assert load_policy(run / "ppo_gafd.pt").spec["policy"]["net_arch"] == [16]
    with pytest.raises(CheckpointError, match="--trust-pickle"):
        PPOPolicy.load(run / "ppo_gafd_sb3.zip")
