"""Policies for ``gafd/MultiFunctionFinger-v0`` with one interface.

Every policy has ``reset(env)`` (called after ``env.reset()``, before the first decision; policies
that read the environment keep ``env.unwrapped``) and ``predict(obs, action_masks) -> int`` (one
unmasked action). After an episode, ``designs_evaluated`` says how many complete designs the
policy built to decide (1 for a policy that just acts; the oracle's enumeration count).

* :class:`BaselinePolicy`: the paper's rules (best-epsilon grasp slot; order by Ap, ties to the
  smaller As), i.e. the environment's ``baseline_action()``.
* :class:`RandomPolicy`: uniform over the unmasked actions, seeded.
* :class:`OraclePolicy`: exhaustive search over every grasp-slot choice and both subtraction
  orders of the current task, each complete design scored by the environment's own reward on a
  second environment with the same settings; falls back to the baseline (and says so in
  ``too_large``) when the task has more than ``max_designs`` designs.
* :class:`PPOPolicy`: a MaskablePPO (sb3-contrib) checkpoint, deterministic, with masks.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gafd.errors import ConfigError, GafdError

__all__ = ["BaselinePolicy", "OraclePolicy", "PPOPolicy", "Policy", "RandomPolicy", "make_policy", "n_designs"]


class Policy:
    """Base class: ``reset(env)`` then ``predict(obs, action_masks)`` per step."""

    name = "policy"

    def __init__(self) -> None:
        self.designs_evaluated = 1
        self.too_large = False

    def reset(self, env) -> None:
        self.designs_evaluated = 1
        self.too_large = False

    def predict(self, obs: dict[str, np.ndarray], action_masks: np.ndarray) -> int:  # pragma: no cover
        raise NotImplementedError

    @staticmethod
    def _check(a: int, mask: np.ndarray, who: str) -> int:
        mask = np.asarray(mask, bool)
        if not (0 <= a < mask.size and mask[a]):
            raise GafdError(f"{who} chose action {a}, which is masked (valid: {np.flatnonzero(mask).tolist()})")
        return int(a)


class BaselinePolicy(Policy):
    """The paper's decisions (deterministic): grasp slot 0, order by Ap with ties to smaller As."""

    name = "baseline"

    def __init__(self) -> None:
        super().__init__()
        self._env = None

    def reset(self, env) -> None:
        super().reset(env)
        self._env = env.unwrapped

    def predict(self, obs, action_masks) -> int:
        if self._env is None:
            raise GafdError("BaselinePolicy needs reset(env) before predict()")
        return self._check(int(self._env.baseline_action()), action_masks, self.name)


class RandomPolicy(Policy):
    """Uniform over the unmasked actions; the same seed gives the same actions."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)

    def predict(self, obs, action_masks) -> int:
        valid = np.flatnonzero(np.asarray(action_masks, bool))
        return int(valid[int(self.rng.integers(valid.size))])


def n_designs(env) -> int:
    """Number of distinct complete designs of the env's current task: prod(slots) x (n!)^2."""
    u = env.unwrapped
    n = u.n_parts
    slots = [max(len(u.slot_ranks(i)), 1) for i in range(n)]
    return int(math.prod(slots) * math.factorial(n) ** 2)


class OraclePolicy(Policy):
    """Exhaustive search: every grasp-slot combination x left order x right order.

    Each complete design is scored by stepping a second environment with the same settings
    (``k``, ``max_parts``, ``distinct_mm``, ``clash``, ``simulate``, reward weights) through the
    decisions on the same task; its reward is the environment's own. The best decision sequence
    (ties to the one enumerated first; the paper's decisions are enumerated first) is then played.
    Tasks with more than ``max_designs`` designs are not searched: the oracle plays the baseline
    and sets ``too_large``.
    """

    name = "oracle"

    def __init__(self, max_designs: int = 256) -> None:
        super().__init__()
        if max_designs < 1:
            raise ConfigError(f"oracle max_designs must be >= 1, got {max_designs}")
        self.max_designs = int(max_designs)
        self._eval_env = None
        self._eval_sig = None
        self._plan: list[int] = []
        self._baseline = BaselinePolicy()
        self.best_reward: float | None = None
        self.best_decisions: Any = None

    def _evaluator(self, u):
        from envs.multifunction_finger import MultiFunctionFingerEnv

        sig = (u.max_parts, u.k, u.distinct_mm, u.simulate, u.clash, u.weights)
        if self._eval_env is None or self._eval_sig != sig:
            self._eval_env = MultiFunctionFingerEnv(
                u.task_set, max_parts=u.max_parts, k=u.k, distinct_mm=u.distinct_mm,
                simulate=u.simulate, clash=u.clash, reward=u.weights,
            )
            self._eval_sig = sig
        return self._eval_env

    def reset(self, env) -> None:
        super().reset(env)
        u = env.unwrapped
        self._plan = []
        self.best_reward = None
        self.best_decisions = None
        total = n_designs(env)
        if total > self.max_designs:
            self.too_large = True
            self.designs_evaluated = 0
            self._baseline.reset(env)
            return
        n = u.n_parts
        ev = self._evaluator(u)
        cfg = u.task
        slots = [range(max(len(u.slot_ranks(i)), 1)) for i in range(n)]
        perms = list(itertools.permutations(range(n)))
        # the paper's decisions first, so that ties go to them
        ev.reset(options={"task": cfg})
        base: list[int] = []
        done = False
        while not done:
            a = int(ev.baseline_action())
            base.append(a)
            _, _, done, _, _ = ev.step(a)
        best_r, best_seq, count = -math.inf, None, 0
        seqs = [base]
        for g in itertools.product(*slots):
            for lo in perms:
                for ro in perms:
                    seqs.append(list(g) + list(lo[:-1]) + list(ro[:-1]))
        seen = set()
        for seq in seqs:
            key = tuple(seq)
            if key in seen:
                continue
            seen.add(key)
            ev.reset(options={"task": cfg})
            r = 0.0
            done = False
            for a in seq:
                _, r, done, _, _ = ev.step(a)
                if done:
                    break
            count += 1
            if r > best_r:
                best_r, best_seq, self.best_decisions = float(r), seq, ev.decisions()
        self.designs_evaluated = count
        self.best_reward = best_r
        self._plan = list(best_seq or [])

    def predict(self, obs, action_masks) -> int:
        if self.too_large:
            return self._baseline.predict(obs, action_masks)
        if not self._plan:
            raise GafdError("OraclePolicy: no plan left (call reset(env) after env.reset())")
        return self._check(self._plan.pop(0), action_masks, self.name)


class PPOPolicy(Policy):
    """A trained MaskablePPO checkpoint (MultiInputPolicy), deterministic prediction with masks."""

    name = "ppo"

    def __init__(self, model, meta: dict | None = None, path: str | None = None) -> None:
        super().__init__()
        self.model = model
        self.meta = meta or {}
        self.path = path

    @classmethod
    def load(cls, path: str | Path) -> "PPOPolicy":
        from sb3_contrib import MaskablePPO

        p = Path(path)
        if p.is_dir():
            p = p / "ppo_gafd.zip"
        if not p.exists() and p.with_suffix(".zip").exists():
            p = p.with_suffix(".zip")
        if not p.exists():
            raise ConfigError(f"PPO checkpoint {path} not found (train one with `gafd train`)")
        model = MaskablePPO.load(str(p), device="cpu")
        meta_path = p.with_suffix(".json")
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        return cls(model, meta, str(p))

    @property
    def env_kwargs(self) -> dict:
        """The environment settings the checkpoint was trained with (k, max_parts, ...)."""
        return dict(self.meta.get("env", {}))

    def reset(self, env) -> None:
        super().reset(env)
        want, got = self.model.observation_space, env.observation_space
        if hasattr(want, "spaces") and hasattr(got, "spaces"):
            for key, sp in want.spaces.items():
                if key not in got.spaces or got.spaces[key].shape != sp.shape:
                    raise ConfigError(
                        f"PPO checkpoint {self.path} was trained for observation {key!r} of shape {sp.shape}, "
                        f"the environment gives {got.spaces[key].shape if key in got.spaces else 'none'}: "
                        f"make the environment with the checkpoint's settings {self.env_kwargs}"
                    )

    def predict(self, obs, action_masks) -> int:
        a, _ = self.model.predict(obs, action_masks=np.asarray(action_masks, bool), deterministic=True)
        return self._check(int(np.asarray(a).reshape(())), action_masks, self.name)


def make_policy(name: str, *, seed: int = 0, checkpoint: str | Path | None = None, max_designs: int = 256) -> Policy:
    """A policy by name: baseline, random, oracle, ppo."""
    if name == "baseline":
        return BaselinePolicy()
    if name == "random":
        return RandomPolicy(seed)
    if name == "oracle":
        return OraclePolicy(max_designs=max_designs)
    if name == "ppo":
        from agents import DEFAULT_CHECKPOINT

        return PPOPolicy.load(checkpoint or DEFAULT_CHECKPOINT)
    raise ConfigError(f"unknown policy {name!r}: use baseline, ppo, random, oracle")
