"""Policies for ``gafd/MultiFunctionFinger-v0`` with one interface.

Every policy has ``reset(env)`` (called after ``env.reset()``, before the first decision; policies
that read the environment keep ``env.unwrapped``) and ``predict(obs, action_masks) -> int`` (one
unmasked action). After an episode, ``designs_evaluated`` says how many complete designs the
policy built to decide (1 for a policy that just acts; the oracle's enumeration count).

* :class:`BaselinePolicy` (``baseline``): the paper's algorithm, Fig. 2 with its loop
  (:func:`gafd.loop.paper_loop` over each part's distinct grasp slots, run at ``reset``): it
  plays the loop's final decisions; ``designs_evaluated`` counts the loop's attempts.
* :class:`PaperGreedyPolicy` (``paper_greedy``): the paper's one-shot rules (best-epsilon grasp
  slot; order by Ap, ties to the smaller As), i.e. the environment's ``baseline_action()``.
* :class:`RandomPolicy`: uniform over the unmasked actions, seeded.
* :class:`OraclePolicy`: exhaustive search over every grasp-slot choice and both subtraction
  orders of the current task, each complete design scored by the environment's own reward on a
  second environment with the same settings; falls back to the paper's one-shot rules (and says
  so in ``too_large``) when the task has more than ``max_designs`` designs.
* :class:`PPOPolicy`: a MaskablePPO (sb3-contrib) policy read from a safe policy file
  (:mod:`agents.checkpoint`), deterministic, with masks.
* :class:`SearchPolicy` (``ppo_search``, ``random_search``): proposes ``n_samples`` complete
  designs (for ``ppo_search``: the checkpoint's greedy decisions, then decisions sampled from its
  masked action distribution; for ``random_search``: uniform random decisions), scores each with
  the environment's own reward on a second environment, and plays the best. It evaluates at most
  ``n_samples`` designs per task, a small fraction of the oracle's enumeration; ``random_search``
  is the control that shows what the learned proposal distribution adds over blind sampling.

:func:`make_policy` also builds the references of :mod:`agents.search`: ``oracle`` (the exact
oracle up to 3 parts; ``oracle_enum`` is :class:`OraclePolicy`), ``beam_search`` and
``best_known``.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gafd.errors import ConfigError, GafdError

__all__ = ["BUDGET_POLICIES", "POLICY_NAMES", "BaselinePolicy", "PaperGreedyPolicy", "DesignScorer", "OraclePolicy", "PPOPolicy", "Policy", "RandomPolicy", "SearchPolicy", "SoloGreedyPolicy", "make_policy", "n_designs", "split_policy_name"]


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


class PaperGreedyPolicy(Policy):
    """The paper's one-shot decisions (deterministic): grasp slot 0, order by Ap with ties to
    smaller As (the environment's ``baseline_action()``); one design, no retry."""

    name = "paper_greedy"

    def __init__(self) -> None:
        super().__init__()
        self._env = None

    def reset(self, env) -> None:
        super().reset(env)
        self._env = env.unwrapped

    def predict(self, obs, action_masks) -> int:
        if self._env is None:
            raise GafdError(f"{type(self).__name__} needs reset(env) before predict()")
        return self._check(int(self._env.baseline_action()), action_masks, self.name)


class SoloGreedyPolicy(PaperGreedyPolicy):
    """The paper's one-shot rule on the slots whose one-part design is feasible (deterministic,
    one design): per part the best-epsilon slot whose design of that part alone is feasible
    (:data:`gafd.candidates.SOLO_FEATURES`, v2's observation; slot 0 when none is), then the
    paper's orders. A v0 / v1 env has no one-part figures: they are computed at ``reset``
    (:func:`gafd.candidates.solo_figures`, about 1 s per part). The one-part designs are features
    of the parts, computed once per part, so ``designs_evaluated`` counts the one task design."""

    name = "solo_greedy"

    def __init__(self) -> None:
        super().__init__()
        self._slots: list[int] = []

    def reset(self, env) -> None:
        super().reset(env)
        u = self._env
        tf = u.features
        if tf.solo_obs is not None:
            feasible = [tf.solo_obs[i, : len(c), 0] for i, c in enumerate(tf.candidates)]
        else:
            from gafd.candidates import solo_figures

            feasible = [solo_figures(u.prepared, n, c)[:, 0] for n, c in zip(tf.names, tf.candidates)]
        self._slots = [int(np.flatnonzero(f > 0.5)[0]) if (f > 0.5).any() else 0 for f in feasible]

    def predict(self, obs, action_masks) -> int:
        if self._env is None:
            raise GafdError("SoloGreedyPolicy needs reset(env) before predict()")
        u = self._env
        a = self._slots[u.position] if u.phase == "grasp" else int(u.baseline_action())
        return self._check(int(a), action_masks, self.name)


class BaselinePolicy(PaperGreedyPolicy):
    """The paper's algorithm with its loop (Fig. 2): at ``reset`` :func:`gafd.loop.paper_loop`
    runs on the task's prepared parts, each part's list being its distinct grasp slots (the
    ranks behind ``slot_ranks``, best epsilon first), with the environment's clash setting; the
    policy then plays the loop's final decisions (its feasible design, else the paper's first
    choice): the slot of each chosen grasp set, then the loop design's left and right orders.
    ``designs_evaluated`` is the number of designs the loop built; ``loop`` its
    :class:`gafd.loop.LoopResult`.

    Args:
        max_attempts: the loop's bound on designs per task (>= 1).
    """

    name = "baseline"

    def __init__(self, max_attempts: int | None = None) -> None:
        from gafd.design_config import DEFAULT_MAX_ATTEMPTS

        super().__init__()
        self.max_attempts = DEFAULT_MAX_ATTEMPTS if max_attempts is None else max_attempts
        if not isinstance(self.max_attempts, int) or isinstance(self.max_attempts, bool) or self.max_attempts < 1:
            raise ConfigError(f"baseline max_attempts must be an integer >= 1, got {max_attempts!r}")
        self.loop = None
        self._slots: list[int] = []

    def reset(self, env) -> None:
        from gafd.loop import paper_loop

        super().reset(env)
        u = self._env
        names = list(u.features.names)
        ranks = {n: u.slot_ranks(i) for i, n in enumerate(names)}
        self.loop = paper_loop(u.prepared, candidates=ranks, max_attempts=self.max_attempts, clash=u.clash)
        choice = self.loop.final.choices
        self._slots = [ranks[n].index(choice[n]) if ranks[n] else 0 for n in names]
        self.designs_evaluated = self.loop.designs_evaluated

    def predict(self, obs, action_masks) -> int:
        if self._env is None or self.loop is None:
            raise GafdError("BaselinePolicy needs reset(env) before predict()")
        u = self._env
        phase = u.phase
        if phase == "grasp":
            a = self._slots[u.position]
        else:
            order = self.loop.design.order.get(phase) if phase in ("left", "right") else None
            a = list(u.features.names).index(order[u.position]) if order else int(u.baseline_action())
        return self._check(int(a), action_masks, self.name)


def uniform_action(action_masks: np.ndarray, rng: np.random.Generator) -> int:
    """One action drawn uniformly from the unmasked ones."""
    valid = np.flatnonzero(np.asarray(action_masks, bool))
    return int(valid[int(rng.integers(valid.size))])


def task_seed(seed: int, env) -> list[int]:
    """A seed sequence for ``seed`` and the env's current task (stable across runs and processes)."""
    import zlib

    task = getattr(env.unwrapped, "task", None)
    return [int(seed), zlib.crc32(str(getattr(task, "name", "")).encode())]


class RandomPolicy(Policy):
    """Uniform over the unmasked actions; the same seed on the same task gives the same actions
    (the generator is re-seeded from the seed and the task's name on every ``reset``)."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)

    def reset(self, env) -> None:
        super().reset(env)
        self.rng = np.random.default_rng(task_seed(self.seed, env))

    def predict(self, obs, action_masks) -> int:
        return uniform_action(action_masks, self.rng)


def n_designs(env) -> int:
    """Number of distinct complete designs of the env's current task: prod(slots) x (n!)^2."""
    u = env.unwrapped
    n = u.n_parts
    slots = [max(len(u.slot_ranks(i)), 1) for i in range(n)]
    return int(math.prod(slots) * math.factorial(n) ** 2)


class DesignScorer:
    """Scores complete decision sequences with the environment's own reward.

    Holds a second :class:`~envs.multifunction_finger.MultiFunctionFingerEnv` with the settings of
    the environment being played (``k``, ``max_parts``, ``distinct_mm``, ``clash``, ``simulate``,
    reward weights), rebuilt when they change. Designs are cached by the environment module per
    decision tuple, so a design already built in this process is not built again.
    """

    def __init__(self) -> None:
        self._envs: dict[bool, Any] = {}
        self._sig = None
        #: whether the design last scored could be built
        self.last_built = False

    def env_for(self, u, simulate: bool | None = None):
        """The evaluation environment matching the unwrapped environment ``u`` (optionally with
        the MuJoCo pick switched on or off)."""
        from envs.multifunction_finger import MultiFunctionFingerEnv

        sim = u.simulate if simulate is None else bool(simulate)
        pair_res = getattr(u, "pair_res_mm", None)  # v1's lattice pair features: the observation a v1 policy reads
        solo = bool(getattr(u, "solo_features", False))  # v2's one-part design figures: what a v2 policy reads
        sig = (u.max_parts, u.k, u.distinct_mm, u.clash, u.weights, pair_res, solo)
        if self._sig != sig:
            self._envs, self._sig = {}, sig
        if sim not in self._envs:
            self._envs[sim] = MultiFunctionFingerEnv(
                u.task_set, max_parts=u.max_parts, k=u.k, distinct_mm=u.distinct_mm,
                simulate=sim, clash=u.clash, reward=u.weights, pair_res_mm=pair_res, solo_features=solo,
            )
        return self._envs[sim]

    def score(self, u, seq: list[int], simulate: bool | None = None) -> tuple[float, Any]:
        """(final reward, ``decisions()``) of playing ``seq`` on the task of ``u``."""
        ev = self.env_for(u, simulate)
        ev.reset(options={"task": u.task})
        r, done, info = 0.0, False, {}
        for a in seq:
            _, r, done, _, info = ev.step(int(a))
            if done:
                break
        if not done:
            raise GafdError(f"decision sequence {seq} does not finish an episode of {u.n_parts} parts")
        self.last_built = bool(info.get("built", False))
        return float(r), ev.decisions()

    def baseline_sequence(self, u) -> list[int]:
        """The paper's decisions on the task of ``u`` as an action sequence."""
        ev = self.env_for(u)
        ev.reset(options={"task": u.task})
        seq: list[int] = []
        done = False
        while not done:
            a = int(ev.baseline_action())
            seq.append(a)
            _, _, done, _, _ = ev.step(a)
        return seq


class OraclePolicy(Policy):
    """Exhaustive search: every grasp-slot combination x left order x right order.

    Each complete design is scored by stepping a second environment with the same settings
    (``k``, ``max_parts``, ``distinct_mm``, ``clash``, ``simulate``, reward weights) through the
    decisions on the same task; its reward is the environment's own. The best decision sequence
    (ties to the one enumerated first; the paper's decisions are enumerated first) is then played.
    Tasks with more than ``max_designs`` designs are not searched: the oracle plays the paper's
    one-shot rules (:class:`PaperGreedyPolicy`, no design built) and sets ``too_large``.

    With the MuJoCo pick in the reward (``simulate=True``) the search is exact but does not
    simulate every design: all designs are first built and scored without the pick (the pick term
    is ``success x pick rate``, between 0 and ``success``, and the other terms do not depend on
    it), then simulated in descending order of that score until no unsimulated design can beat the
    best simulated one even with every part picked (score + ``success`` <= best). Designs that
    cannot be built are never simulated (their reward is the infeasible penalty either way).
    ``designs_evaluated`` counts the designs built, ``designs_simulated`` those also picked.
    """

    name = "oracle"

    def __init__(self, max_designs: int = 256) -> None:
        super().__init__()
        if max_designs < 1:
            raise ConfigError(f"oracle max_designs must be >= 1, got {max_designs}")
        self.max_designs = int(max_designs)
        self._scorer = DesignScorer()
        self._plan: list[int] = []
        self._baseline = PaperGreedyPolicy()  # a task too large to search: the one-shot rule, no design built
        self.best_reward: float | None = None
        self.best_decisions: Any = None
        self.designs_simulated = 0

    def reset(self, env) -> None:
        super().reset(env)
        u = env.unwrapped
        self.designs_simulated = 0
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
        slots = [range(max(len(u.slot_ranks(i)), 1)) for i in range(n)]
        perms = list(itertools.permutations(range(n)))
        # the paper's decisions first, so that ties go to them
        seqs = [self._scorer.baseline_sequence(u)]
        for g in itertools.product(*slots):
            for lo in perms:
                for ro in perms:
                    seqs.append(list(g) + list(lo[:-1]) + list(ro[:-1]))
        uniq = [list(t) for t in dict.fromkeys(map(tuple, seqs))]  # enumeration order kept
        best_r, best_seq = -math.inf, None
        self.designs_simulated = 0
        if not u.simulate:
            for seq in uniq:
                r, dec = self._scorer.score(u, seq)
                if r > best_r:
                    best_r, best_seq, self.best_decisions = r, seq, dec
        else:
            bonus = float(u.weights.success)
            pre = []
            for i, seq in enumerate(uniq):
                r0, dec = self._scorer.score(u, seq, simulate=False)
                pre.append((r0, i, seq, dec, self._scorer.last_built))
            best_i = -1
            for r0, i, seq, dec, built in sorted(pre, key=lambda x: (-x[0], x[1])):
                if best_seq is not None and (r0 + bonus < best_r - 1e-12 or (r0 + bonus <= best_r + 1e-12 and i > best_i)):
                    break  # nothing left can beat the best (or tie it from an earlier slot), even with every part picked
                if built:
                    r, dec = self._scorer.score(u, seq)
                    self.designs_simulated += 1
                else:
                    r = r0
                # ties to the design enumerated first (the paper's decisions are first)
                if r > best_r + 1e-12 or (abs(r - best_r) <= 1e-12 and i < best_i):
                    best_r, best_seq, best_i, self.best_decisions = r, seq, i, dec
        self.designs_evaluated = len(uniq)
        self.best_reward = best_r
        self._plan = list(best_seq or [])

    def predict(self, obs, action_masks) -> int:
        if self.too_large:
            return self._baseline.predict(obs, action_masks)
        if not self._plan:
            raise GafdError("OraclePolicy: no plan left (call reset(env) after env.reset())")
        return self._check(self._plan.pop(0), action_masks, self.name)


class PPOPolicy(Policy):
    """A trained MaskablePPO policy (MultiInputPolicy), deterministic prediction with masks.

    Read from a GAFD policy file (:mod:`agents.checkpoint`: tensors and JSON, nothing that runs
    code); a stable-baselines3 zip only with ``trust_pickle=True``. ``policy`` is the rebuilt
    sb3-contrib policy module, ``meta`` the training metadata (the JSON file beside the checkpoint
    with its stem, as ``gafd train`` writes it; its ``env`` is the policy file's).
    """

    name = "ppo"

    def __init__(self, policy, meta: dict | None = None, path: str | None = None) -> None:
        super().__init__()
        self.policy = policy
        self.meta = meta or {}
        self.path = path

    @classmethod
    def load(cls, path: str | Path, *, trust_pickle: bool = False) -> "PPOPolicy":
        """The policy in ``path`` (a policy file, or a folder holding ``ppo_gafd.pt``).

        A stable-baselines3 zip (or a folder holding only ``ppo_gafd.zip``) is refused with a
        :class:`~gafd.errors.CheckpointError` unless ``trust_pickle`` (it is unpickled on load).
        """
        from agents.checkpoint import load_policy

        p = Path(path)
        if p.is_dir():
            p = next((p / n for n in ("ppo_gafd.pt", "ppo_gafd.zip") if (p / n).exists()), p / "ppo_gafd.pt")
        if not p.exists():
            raise ConfigError(f"PPO checkpoint {path} not found (train one with `gafd train`)")
        meta_path = p.with_suffix(".json")
        try:
            meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{meta_path}: not valid JSON ({' '.join(str(e).split())})") from None
        if not isinstance(meta, dict) or not isinstance(meta.get("env", {}), dict):
            raise ConfigError(f"{meta_path}: must be a JSON object whose 'env' is an object")
        lp = load_policy(p, trust_pickle=trust_pickle, env=meta.get("env"))
        if lp.source_format != "sb3-zip" and "env" in meta and lp.env != meta["env"]:
            raise ConfigError(f"{meta_path}'s env {meta['env']} differs from the env recorded in the policy file {p}: {lp.env}")
        meta = {**meta, "env": lp.env}
        return cls(lp.policy, meta, str(p))

    @property
    def env_kwargs(self) -> dict:
        """The environment settings the checkpoint was trained with (k, max_parts, ...)."""
        return dict(self.meta.get("env", {}))

    def reset(self, env) -> None:
        super().reset(env)
        want, got = self.policy.observation_space, env.observation_space
        if hasattr(want, "spaces") and hasattr(got, "spaces"):
            for key, sp in want.spaces.items():
                if key not in got.spaces or got.spaces[key].shape != sp.shape:
                    raise ConfigError(
                        f"PPO checkpoint {self.path} was trained for observation {key!r} of shape {sp.shape}, "
                        f"the environment gives {got.spaces[key].shape if key in got.spaces else 'none'}: "
                        f"make the environment with the checkpoint's settings {self.env_kwargs}"
                    )

    def predict(self, obs, action_masks) -> int:
        a, _ = self.policy.predict(obs, action_masks=np.asarray(action_masks, bool), deterministic=True)
        return self._check(int(np.asarray(a).reshape(())), action_masks, self.name)


class SearchPolicy(Policy):
    """Best of ``n_samples`` distinct proposed designs, each scored by the environment's own reward.

    ``proposer="ppo"``: the first proposal is the checkpoint's greedy (deterministic) decision
    sequence, the others are sampled step by step from its masked action distribution.
    ``proposer="random"``: every proposal is uniform over the unmasked actions. Samples are
    seeded by ``seed`` and the task (the same task gives the same proposals in every run).
    Proposals are drawn until ``n_samples`` distinct designs are scored or ``MAX_DRAWS_PER_SAMPLE
    * n_samples`` proposals are drawn (a peaked policy or a task with fewer designs repeats
    itself; a repeat costs no build, its outcome comes from the design cache, and is not
    counted). ``designs_evaluated`` counts the distinct designs scored, ``proposals_drawn`` the
    draws. Ties go to the earlier proposal (for ``ppo``: the greedy one).
    """

    #: the most proposals drawn per distinct design asked for
    MAX_DRAWS_PER_SAMPLE = 4

    def __init__(self, proposer: str = "ppo", n_samples: int = 8, *, seed: int = 0, ppo: "PPOPolicy | None" = None) -> None:
        super().__init__()
        if proposer not in ("ppo", "random"):
            raise ConfigError(f"search proposer must be 'ppo' or 'random', got {proposer!r}")
        if not (isinstance(n_samples, (int, np.integer)) and n_samples >= 1):
            raise ConfigError(f"search n_samples must be an integer >= 1, got {n_samples!r}")
        if proposer == "ppo" and ppo is None:
            raise ConfigError("ppo_search needs a PPO checkpoint (ppo=PPOPolicy.load(...))")
        self.name = f"{proposer}_search"
        self.proposer = proposer
        self.n_samples = int(n_samples)
        self.seed = int(seed)
        self.ppo = ppo
        self._scorer = DesignScorer()
        self._plan: list[int] = []
        self.best_reward: float | None = None
        self.rewards: list[float] = []
        self.proposals_drawn = 0

    @property
    def meta(self) -> dict:
        return self.ppo.meta if self.ppo is not None else {}

    @property
    def path(self) -> str | None:
        return self.ppo.path if self.ppo is not None else None

    def _probs(self, obs, mask: np.ndarray) -> np.ndarray:
        import torch

        pol = self.ppo.policy
        with torch.no_grad():
            t, _ = pol.obs_to_tensor(obs)
            dist = pol.get_distribution(t, action_masks=mask[None, :])
            p = dist.distribution.probs.cpu().numpy().reshape(-1).astype(float)
        p = np.where(mask, np.clip(p, 0.0, None), 0.0)
        s = p.sum()
        return p / s if s > 0 else mask / mask.sum()

    def _propose(self, u, rng: np.random.Generator, greedy: bool) -> tuple[list[int], float]:
        """One proposal played on the evaluation env: (its actions, its final reward)."""
        ev = self._scorer.env_for(u)
        obs, _ = ev.reset(options={"task": u.task})
        seq: list[int] = []
        r, done = 0.0, False
        while not done:
            mask = np.asarray(ev.action_masks(), bool)
            if self.proposer == "ppo" and greedy:
                a = self.ppo.predict(obs, mask)
            elif self.proposer == "ppo":
                a = int(rng.choice(mask.size, p=self._probs(obs, mask)))
            else:
                a = uniform_action(mask, rng)
            seq.append(int(a))
            obs, r, done, _, _ = ev.step(int(a))
        return seq, float(r)

    def reset(self, env) -> None:
        super().reset(env)
        u = env.unwrapped
        if self.ppo is not None:
            self.ppo.reset(env)
        rng = np.random.default_rng(task_seed(self.seed, env))
        seen: set[tuple] = set()
        best_r, best_seq = -math.inf, None
        self.rewards = []
        draws = 0
        while len(seen) < self.n_samples and draws < self.MAX_DRAWS_PER_SAMPLE * self.n_samples:
            seq, r = self._propose(u, rng, greedy=(draws == 0))
            draws += 1
            if tuple(seq) in seen:  # the same design again (its outcome came from the design cache)
                continue
            seen.add(tuple(seq))
            self.rewards.append(r)
            if r > best_r:
                best_r, best_seq = r, seq
        self.designs_evaluated = len(seen)
        self.proposals_drawn = draws
        self.best_reward = best_r
        self._plan = list(best_seq or [])

    def predict(self, obs, action_masks) -> int:
        if not self._plan:
            raise GafdError(f"{self.name}: no plan left (call reset(env) after env.reset())")
        return self._check(self._plan.pop(0), action_masks, self.name)


#: every policy name make_policy knows
POLICY_NAMES = ("baseline", "paper_greedy", "solo_greedy", "ppo", "ppo_search", "random", "random_search", "oracle", "oracle_enum", "beam_search", "best_known")
#: the policies that take a budget ``name:N`` (designs scored for the searches, the beam's width,
#: best_known's most designs built above its exact size)
BUDGET_POLICIES = ("ppo_search", "random_search", "beam_search", "best_known")


def split_policy_name(name: str) -> tuple[str, int | None]:
    """``(base name, budget)`` of a policy name: ``"ppo_search:4"`` -> ``("ppo_search", 4)``,
    ``"ppo"`` -> ``("ppo", None)``.

    Raises:
        ConfigError: an unknown base name, a budget on a policy that takes none, or a budget
            that is not an integer >= 1 (the message names the policy as given).
    """
    s = str(name).strip()
    base, sep, tail = s.partition(":")
    if base not in POLICY_NAMES:
        raise ConfigError(f"unknown policy {s!r}: use {', '.join(POLICY_NAMES)} ({', '.join(BUDGET_POLICIES)} also as NAME:N)")
    if not sep:
        return base, None
    if base not in BUDGET_POLICIES:
        raise ConfigError(f"policy {s!r}: only {', '.join(BUDGET_POLICIES)} take a budget NAME:N")
    if not tail.isdigit() or int(tail) < 1:
        raise ConfigError(f"policy {s!r}: the budget after ':' must be an integer >= 1")
    return base, int(tail)


def make_policy(name: str, *, seed: int = 0, checkpoint: str | Path | None = None, max_designs: int = 256,
                n_samples: int = 8, trust_pickle: bool = False) -> Policy:
    """A policy by name: baseline (the paper's loop), paper_greedy (its one-shot rules),
    solo_greedy (the one-shot rule on the slots whose one-part design is feasible), ppo,
    ppo_search, random, random_search, oracle (exact up to 3 parts), oracle_enum (enumerating),
    beam_search, best_known.

    ``oracle`` is the exact oracle of :mod:`agents.search` (every task of up to 3 parts, and larger
    ones with at most ``max_designs`` designs); ``oracle_enum`` the enumerating
    :class:`OraclePolicy` (tasks of at most ``max_designs`` designs); ``beam_search`` a beam of
    width ``n_samples``; ``best_known`` the exact oracle up to 3 parts, a wide beam and local
    search above. ``trust_pickle``: let ``ppo`` / ``ppo_search`` read a stable-baselines3 zip
    checkpoint (it is unpickled, which runs any code it carries; see :mod:`agents.checkpoint`).

    ``ppo_search:N``, ``random_search:N`` (N designs scored) and ``beam_search:N`` (width N) give
    the budget in the name (:func:`split_policy_name`); without one they take ``n_samples``.
    ``best_known:N``: at most N designs built above the exact oracle's 3 parts (default 2000)."""
    name, budget = split_policy_name(name)
    if budget is not None and name != "best_known":
        n_samples = budget
    if name == "baseline":
        return BaselinePolicy()
    if name == "paper_greedy":
        return PaperGreedyPolicy()
    if name == "solo_greedy":
        return SoloGreedyPolicy()
    if name == "random":
        return RandomPolicy(seed)
    if name == "oracle_enum":
        return OraclePolicy(max_designs=max_designs)
    if name in ("oracle", "beam_search", "best_known"):
        from agents import search

        if name == "oracle":
            return search.ExactOraclePolicy(max_designs=max_designs)
        if name == "beam_search":
            return search.BeamSearchPolicy(n_samples)
        return search.BestKnownPolicy() if budget is None else search.BestKnownPolicy(budget=budget)
    if name in ("ppo", "ppo_search"):
        from agents import DEFAULT_CHECKPOINT

        ppo = PPOPolicy.load(checkpoint or DEFAULT_CHECKPOINT, trust_pickle=trust_pickle)
        return ppo if name == "ppo" else SearchPolicy("ppo", n_samples, seed=seed, ppo=ppo)
    if name == "random_search":
        return SearchPolicy("random", n_samples, seed=seed)
    raise ConfigError(f"unknown policy {name!r}: use {', '.join(POLICY_NAMES)}")
