"""``gafd/MultiFunctionFinger-v0``: the GAFD pipeline's design decisions as a Gymnasium episode.

See :class:`MultiFunctionFingerEnv` (its docstring is the manual). The candidate, part and action
features come from :mod:`gafd.candidates`, the caches are an :class:`envs.cache.EnvCache`, the
pictures :mod:`envs.render`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field

from gafd.candidates import (
    ACTION_FEATURES, CANDIDATE_FEATURES, EPS_SCALE, EPS_SCALE_FINGERTIP, PART_FEATURES, TaskFeatures,
    action_features, candidate_key, part_candidates, task_features,
)
from gafd.config import CONFIG_DIR, read_yaml, validate
from gafd.design_config import DesignConfig
from gafd.errors import ConfigError, GafdError
from gafd.export import write_design
from gafd.multifunction import paper_order
from gafd.pipeline import Design, Prepared, Preparer, build_design, prepare, simulate_design
from gafd.report import design_markdown

from envs.cache import EnvCache, LoadedTask, Outcome, default_env_cache
from envs.checks import action_index, check_reset_options
from envs.errors import InvalidAction
from envs.outcome import build_outcome
from envs.render import render_episode
from envs.tasks import TaskSet, load_task_set, task_key

__all__ = [
    "ACTION_FEATURES", "CANDIDATE_FEATURES", "EPS_SCALE", "EPS_SCALE_FINGERTIP", "PART_FEATURES", "InvalidAction",
    "MultiFunctionFingerEnv", "RewardWeights", "clear_caches", "load_reward_weights",
]

#: reward weights shipped with the environment
REWARD_FILE = CONFIG_DIR / "env" / "reward.yaml"
PHASES = ("grasp", "left", "right")
_FC = len(CANDIDATE_FEATURES)
_FP = len(PART_FEATURES)
_FA = len(ACTION_FEATURES)


class RewardWeights(BaseModel):
    """Weights of the final reward (``configs/env/reward.yaml``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    epsilon: float = Field(default=1.0, ge=0)
    success: float = Field(default=1.0, ge=0)
    collision_free: float = Field(default=0.5, ge=0)
    infeasible_penalty: float = Field(default=1.0, ge=0)
    invalid_action_penalty: float = Field(default=1.0, ge=0)


def load_reward_weights(spec: str | Path | Mapping | RewardWeights | None = None) -> RewardWeights:
    """Reward weights from a YAML file, a mapping, or the shipped ``configs/env/reward.yaml``."""
    if isinstance(spec, RewardWeights):
        return spec
    if isinstance(spec, Mapping):
        return validate(RewardWeights, dict(spec), "reward weights")
    path = Path(spec) if spec is not None else REWARD_FILE
    return validate(RewardWeights, read_yaml(path), str(path))



def clear_caches() -> None:
    """Forget the cached tasks, candidate features and built designs of the process-wide
    :func:`envs.cache.default_env_cache` (an environment with its own cache: ``env.clear_caches()``)."""
    default_env_cache().clear()


class MultiFunctionFingerEnv(gym.Env):
    r"""
    ## Description

    One episode designs one pair of multi-function fingers for a parallel-jaw gripper with the
    GAFD pipeline (GAFD 2.0, DESIGN.md): the agent makes the design decisions the paper makes by
    rule. On reset a *task* is drawn: 1 to ``max_parts`` parts (meshes or generated shapes), each
    in a stable pose, for one gripper and finger material. The data-arrangement and grasp stages
    run for every part (cached by content hash: mesh, pose, gripper, materials and every
    grasp-stage parameter) and give each part its ranked grasp sets. Then the agent decides, one
    decision per step:

    1. for each part in turn, which of its top-``K`` distinct grasp sets to use;
    2. the subtraction order of the **left** finger: the main fingertip first, then each next
       part (the last part is forced and takes no step);
    3. the subtraction order of the **right** finger, the same way.

    The step that makes the last decision builds the fingertips, merges them (paper Fig. 2),
    builds the finger bodies, runs the clash check and, with ``simulate=True``, the MuJoCo pick
    of every part, pays the reward and ends the episode. The paper's own decisions (grasp slot 0,
    the best epsilon; order by Ap, ties to the smaller As) are :meth:`baseline_action`.

    ## Action Space

    ``Discrete(max(K, max_parts))``, with a mask (:meth:`action_masks`, ``info["action_mask"]``,
    ``observation["action_mask"]``):

    | Phase | Action ``a`` means | Valid where |
    |-------|--------------------|-------------|
    | grasp (one step per part) | use the part's grasp slot ``a`` (slot 0 = best epsilon) | ``a`` < number of distinct grasp sets of the part (only ``a = 0`` when it has none) |
    | left, right (``n - 1`` steps each) | the part with task index ``a`` comes next in this finger's order (first = main fingertip) | ``a`` < n and the part is not placed yet |

    An episode of ``n`` parts has ``3n - 2`` steps. Every action inside the space is accepted:
    by default (``invalid_action="penalize"``) a masked action ends the episode at once with
    reward ``-invalid_action_penalty`` (see Rewards and Episode End), so that
    ``gymnasium.utils.env_checker.check_env`` and other callers of ``action_space.sample()``
    never fail; ``invalid_action="raise"`` (for debugging a policy) raises
    :class:`envs.errors.InvalidAction` instead and leaves the state unchanged. An action outside
    the space (a float, even ``2.0``; a string; an array of shape other than ``()``; an integer
    outside ``0..max(K, N) - 1``; and a bool, which Python counts as an int) is a programming
    error and always raises :class:`envs.errors.InvalidAction` naming what it got and the
    allowed range. Python ints, numpy integer scalars and 0-d integer arrays are accepted.

    ## Observation Space

    A ``Dict`` of ``float32`` ``Box`` es with finite bounds (``N = max_parts``, padding is 0). Each
    entry is a flat 1-D vector (what stable-baselines3's ``MultiInputPolicy`` expects), row-major
    over the structured shape below (``env.observation_shapes``): ``obs["candidates"].reshape(N,
    K, 16)[part, slot, feature]``.

    | Key | Structured shape | Content |
    |-----|-------|---------|
    | ``candidates`` | (N, K, 16) | per part and grasp slot: valid, epsilon (relative to the part's best, and absolute / 0.1), own-fingertip epsilon (relative), own fingertip buildable, opening / largest opening, grasp centre relative to the centre of mass (x, y over r_max; height over part height), closing-axis cos / sin, own-fingertip Ap and As per jaw / jaw face area, contacts / 7 (:data:`CANDIDATE_FEATURES`) |
    | ``parts`` | (N, 12) | present, mass / payload, height / finger length, posed extents / largest opening, slots / K, contact model one-hot, mu / 2, best own-fingertip epsilon / 0.5 (:data:`PART_FEATURES`) |
    | ``grasp_choice`` | (N, K) | one-hot of the slot chosen for each part so far |
    | ``order`` | (2, N, N) | ``order[jaw, position, part]`` = 1 where the part is placed at that position of the left (0) / right (1) finger's order |
    | ``phase`` | (3,) | one-hot: grasp, left order, right order (all 0 once the episode has ended) |
    | ``current`` | (N,) | one-hot: the part being decided (grasp phase) or the order position being filled |
    | ``action_mask`` | (max(K, N),) | 1 where the action is valid now |
    | ``action_features`` | (max(K, N), 10) | what each action of the decision at hand does (:data:`ACTION_FEATURES`, 0 for masked actions): in the grasp phase the slot's epsilon (relative) and how well it merges with the slots chosen so far and with the best slots of the parts still to choose; in an order phase the share of contact the placed parts and the candidate keep, and the candidate and the unplaced parts keep if it comes next, its Ap; in every phase a 1 on the paper's decision |

    The own-fingertip features (Ap, As, epsilon) come from building each candidate's fingertips
    alone, once per part and candidate (cached); they are exactly the figures the paper's order
    rule and the epsilon normaliser use.

    The pairwise figures behind ``action_features`` come from
    :func:`gafd.multifunction.pair_retention` on every two candidates of two parts (both orders,
    both jaws): the exact two-part merge's Ap after / Ap before, without epsilon, 0.1-0.3 s
    per task of 2-3 parts and K = 4 (cached with the task). With three or more parts they are
    a pairwise view of the merge, not the merge itself.

    ## Rewards

    Zero on every step but the last. On the last step (weights from ``configs/env/reward.yaml``
    or the ``reward`` argument), ``reward = reward_epsilon + reward_success +
    reward_collision_free + reward_penalty``, each term in ``info``:

    | Term | Value |
    |------|-------|
    | ``reward_epsilon`` | ``epsilon`` x mean over parts of clip(epsilon_final / best own-fingertip epsilon among the part's slots, 0, 1) |
    | ``reward_success`` | ``success`` x MuJoCo pick success rate (0 when ``simulate=False``) |
    | ``reward_collision_free`` | ``collision_free`` x fraction of parts the clash check passes (0 when ``clash=False``) |
    | ``reward_penalty`` | ``-infeasible_penalty`` when no finger can be built (a part without a grasp set, a merge or body that cannot be made; the other terms are then 0), ``-invalid_action_penalty`` on a masked action (``invalid_action="penalize"``, the default; the other terms are then 0 and no design is built), else 0 |

    ## Starting State

    A task drawn uniformly from the task set with the environment's ``np_random`` (or given in
    ``reset(options={"task": cfg})`` / ``{"task_index": i}``); for generated task sets a task with
    a part that has no feasible grasp set is replaced by the next draw. No decision is made yet;
    the phase is "grasp" for the first part.

    ## Episode End

    Terminated on the step of the last decision, or on a masked action with
    ``invalid_action="penalize"`` (the default). Never truncated (an episode has at most
    ``3 max_parts - 2`` steps). After a masked action the final ``info`` holds
    ``invalid_action`` (why: the action, the phase, the part or order position and the valid
    actions), ``reasons`` (``[invalid_action]``), ``built = feasible = False``, ``reward_penalty
    = -invalid_action_penalty``, the other reward terms 0, and ``phase = "done"``; nothing is
    built and nothing is saved. Otherwise the final ``info`` holds ``design`` (the
    ``report.json`` content, figures only, no timings), ``feasible``, ``reasons``, ``built``, ``epsilon_score``, ``collision_free_rate``,
    ``success_rate``, ``simulated`` and, with ``options={"save_design": DIR}`` on reset,
    ``saved_design`` (the folder, written as ``gafd design`` writes it).

    ## Arguments

    ``gymnasium.make("gafd/MultiFunctionFinger-v0", task_set="case_studies", ...)``:

    | Parameter | Type | Default | Description |
    |-----------|------|---------|-------------|
    | ``task_set`` | str, TaskSet, DesignConfig or list | ``"procedural:train"`` | ``"case_studies"``, ``"procedural:train"`` / ``validation`` / ``test``, ``"folder:PATH[:UNITS]"``, a YAML file (see :mod:`envs.tasks`) |
    | ``max_parts`` | int | 5 | N, the most parts in a task (fixes the observation shapes) |
    | ``k`` | int | 8 | K, grasp slots per part |
    | ``distinct_mm`` | float | 6.0 | a ranked grasp set whose contacts all lie within this of a better one's is not offered |
    | ``simulate`` | bool | False | run the MuJoCo pick on the final step (``gafd.pipeline.simulate_design``); switch it later with ``set_simulate`` |
    | ``clash`` | bool | True | run the clash check on the final step |
    | ``reward`` | path or mapping | ``configs/env/reward.yaml`` | reward weights (:class:`RewardWeights`) |
    | ``invalid_action`` | ``"penalize"`` or ``"raise"`` | ``"penalize"`` | what a masked action does: end the episode with ``-invalid_action_penalty``, or raise :class:`envs.errors.InvalidAction` (debugging) |
    | ``render_mode`` | ``None`` or ``"rgb_array"`` | None | ``"rgb_array"``: side views of every part with its chosen grasp, and the fingers once built |
    | ``cache`` | :class:`envs.cache.EnvCache` or None | None | the tasks, candidates and designs cache; None: the process-wide :func:`envs.cache.default_env_cache` |
    | ``design_cache_size`` | int or None | None | keep at least this many designs' reward figures in ``cache`` (it never shrinks: it may be shared) |
    | ``preparer`` | ``gafd.pipeline.Preparer`` or None | None | the stage 1-2 cache handed to ``gafd.pipeline.prepare`` (None: the pipeline's default) |

    ## Version History

    * v0: initial version (grasp slot per part, then left and right subtraction orders; reward
      from the merged fingers' epsilon, the clash check and optionally the MuJoCo pick).
    * v0 (update): ``action_features`` added to the observation (the pairwise merge shares);
      checkpoints trained on the older observation do not load.
    * v0 (contract fix): every action inside the action space is accepted. The default of
      ``invalid_action`` is now ``"penalize"`` (was ``"raise"``, which made ``check_env`` with
      the default arguments fail whenever ``action_space.sample()`` drew a masked action); a
      masked action ends the episode with ``-invalid_action_penalty`` and ``info["invalid_action"]``.
      Actions outside the space (floats such as ``2.0``, shape-``(1,)`` arrays, lists) and bad
      reset options (a ``task_index`` that is not an integer in range, a non-path
      ``save_design``, an unknown key, ``task`` with ``task_index``) raise a clear
      :class:`envs.errors.InvalidAction` / :class:`gafd.errors.ConfigError` before any state
      changes. Observation, action space and reward of valid episodes are unchanged.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        task_set: str | Path | TaskSet | DesignConfig | list = "procedural:train",
        *,
        max_parts: int = 5,
        k: int = 8,
        distinct_mm: float = 6.0,
        simulate: bool = False,
        clash: bool = True,
        reward: str | Path | Mapping | RewardWeights | None = None,
        invalid_action: str = "penalize",
        render_mode: str | None = None,
        cache: EnvCache | None = None,
        design_cache_size: int | None = None,
        preparer: Preparer | None = None,
    ) -> None:
        if not (isinstance(max_parts, (int, np.integer)) and 1 <= int(max_parts) <= 8):
            raise ConfigError(f"max_parts must be an integer in 1..8 (a design has at most 8 parts), got {max_parts!r}")
        if not (isinstance(k, (int, np.integer)) and int(k) >= 1):
            raise ConfigError(f"k (grasp slots per part) must be an integer >= 1, got {k!r}")
        if not (isinstance(distinct_mm, (int, float)) and math.isfinite(distinct_mm) and distinct_mm >= 0):
            raise ConfigError(f"distinct_mm must be a finite number >= 0, got {distinct_mm!r}")
        if invalid_action not in ("raise", "penalize"):
            raise ConfigError(f"invalid_action must be 'raise' or 'penalize', got {invalid_action!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.max_parts = int(max_parts)
        self.k = int(k)
        self.distinct_mm = float(distinct_mm)
        self.simulate = bool(simulate)
        self.clash = bool(clash)
        self.invalid_action = invalid_action
        self.render_mode = render_mode
        self.weights = load_reward_weights(reward)
        self.task_set = load_task_set(task_set, max_parts=self.max_parts)
        if design_cache_size is not None and not (isinstance(design_cache_size, (int, np.integer)) and int(design_cache_size) >= 0):
            raise ConfigError(f"design_cache_size must be an integer >= 0 or None, got {design_cache_size!r}")
        self.cache = cache if cache is not None else default_env_cache()
        if design_cache_size is not None:
            self.cache.ensure_design_size(int(design_cache_size))
        self.preparer = preparer
        self.n_actions = max(self.k, self.max_parts)
        N, K = self.max_parts, self.k
        lo_c = np.array([f[1] for f in CANDIDATE_FEATURES], np.float32)
        hi_c = np.array([f[2] for f in CANDIDATE_FEATURES], np.float32)
        lo_p = np.array([f[1] for f in PART_FEATURES], np.float32)
        hi_p = np.array([f[2] for f in PART_FEATURES], np.float32)
        #: structured shape of each observation entry (the entries themselves are flat 1-D vectors,
        #: row-major, as stable-baselines3 expects: ``obs["candidates"].reshape(N, K, 16)``)
        self.observation_shapes: dict[str, tuple[int, ...]] = {
            "candidates": (N, K, _FC), "parts": (N, _FP), "grasp_choice": (N, K), "order": (2, N, N),
            "phase": (3,), "current": (N,), "action_mask": (self.n_actions,),
            "action_features": (self.n_actions, _FA),
        }
        lows = {"candidates": np.broadcast_to(lo_c, (N, K, _FC)), "parts": np.broadcast_to(lo_p, (N, _FP))}
        highs = {"candidates": np.broadcast_to(hi_c, (N, K, _FC)), "parts": np.broadcast_to(hi_p, (N, _FP))}
        self.observation_space = spaces.Dict({
            key: spaces.Box(
                np.asarray(lows.get(key, np.zeros(shape)), np.float32).reshape(-1),
                np.asarray(highs.get(key, np.ones(shape)), np.float32).reshape(-1),
                dtype=np.float32,
            )
            for key, shape in self.observation_shapes.items()
        })
        self.action_space = spaces.Discrete(self.n_actions)
        #: wall time summed over the designs this env built (not those from its cache), s:
        #: ``build_s``, ``sim_s`` and its split (``sim_geometry_s``, ``sim_compile_s``,
        #: ``sim_trial_s``), and ``designs_built``
        self.timing_totals: dict[str, float] = {}
        self._task: LoadedTask | None = None
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self._phase = 0  # index into PHASES; 3 = ended
        self._pos = 0
        self._choice: list[int] = []
        self._orders: dict[str, list[int]] = {"left": [], "right": []}
        self._done = True
        self._outcome: Outcome | None = None
        self._task_index = -1
        self._save_dir: Path | None = None
        self._saved: str | None = None
        self._steps = 0
        self._g_choice = np.zeros((self.max_parts, self.k), np.float32)
        self._g_order = np.zeros((2, self.max_parts, self.max_parts), np.float32)
        self.last_timing: dict[str, float] = {}

    def set_simulate(self, simulate: bool) -> None:
        """Switch the MuJoCo pick in the reward on or off (from the next final step on); what a
        vector env's ``env_method("set_simulate", flag)`` calls, e.g. to train first without it."""
        self.simulate = bool(simulate)

    @property
    def task(self) -> DesignConfig | None:
        """The current task's design config (None before the first reset)."""
        return None if self._task is None else self._task.cfg

    @property
    def prepared(self) -> Prepared | None:
        """The current task's stage 1-2 output (ranked grasp sets per part)."""
        return None if self._task is None else self._task.prepared

    @property
    def design(self) -> Design | None:
        """The design built on the final step (None before). A design that came from the reward
        cache is rebuilt here (same decisions, same geometry; without the MuJoCo pick results)."""
        out = self._outcome
        if out is None:
            return None
        if out.design is None:
            t = self._require_task()
            choice, left, right = self.decisions()
            out.design = build_design(t.prepared, choice, left, right, clash=self.clash)
        return out.design

    @property
    def n_parts(self) -> int:
        return 0 if self._task is None else len(self._task.features.names)

    @property
    def phase(self) -> str:
        """``"grasp"``, ``"left"``, ``"right"`` or ``"done"``."""
        return PHASES[self._phase] if self._phase < 3 else "done"

    @property
    def task_index(self) -> int:
        """The current task's index in the task set (-1 for a task given in the reset options)."""
        return self._task_index

    @property
    def features(self) -> TaskFeatures | None:
        """The current task's candidates and feature tables (:class:`gafd.candidates.TaskFeatures`)."""
        return None if self._task is None else self._task.features

    @property
    def position(self) -> int:
        """The part being decided (grasp phase) or the order position being filled."""
        return self._pos

    @property
    def grasp_slots(self) -> list[int]:
        """The slot chosen for each part so far (-1: not chosen yet)."""
        return list(self._choice)

    @property
    def design_in_memory(self) -> bool:
        """Whether the final step's Design object is held (a design from the reward cache is not:
        :attr:`design` rebuilds it on first access)."""
        return self._outcome is not None and self._outcome.design is not None

    def clear_caches(self) -> None:
        """Forget the cached tasks, candidate features and built designs of this environment's
        cache (shared with every environment using the same :class:`envs.cache.EnvCache`)."""
        self.cache.clear()

    def slot_ranks(self, part: int | str) -> list[int]:
        """Rank indices (into ``prepared.parts[name].ranking.grasps``) behind a part's slots."""
        t = self._require_task()
        i = t.features.names.index(part) if isinstance(part, str) else int(part)
        return [c.rank for c in t.features.candidates[i]]

    def _require_task(self) -> LoadedTask:
        if self._task is None:
            raise InvalidAction("the environment has no task yet: call reset() first")
        return self._task

    # ------------------------------------------------------------------ task preparation

    def _prepare(self, cfg: DesignConfig) -> Prepared:
        # the one call of the pipeline's stages 1-2 (cached in the preparer this env was handed)
        return prepare(cfg, preparer=self.preparer)

    def _load_task(self, cfg: DesignConfig) -> LoadedTask:
        if len(cfg.parts) > self.max_parts:
            raise ConfigError(f"task {cfg.name!r} has {len(cfg.parts)} parts, more than this environment's max_parts={self.max_parts}")
        key = task_key(cfg) + f"|k={self.k}|d={self.distinct_mm}"
        hit = self.cache.tasks.get(key)
        if hit is not None:
            return hit
        t0 = time.perf_counter()
        prepared = self._prepare(cfg)
        t1 = time.perf_counter()
        cands = [
            self.cache.candidates.get_or_create(
                candidate_key(cfg, n, k=self.k, distinct_mm=self.distinct_mm),
                lambda n=n: part_candidates(prepared, n, k=self.k, distinct_mm=self.distinct_mm),
            )[0]
            for n in prepared.names
        ]
        features = task_features(prepared, cands, max_parts=self.max_parts, k=self.k)
        task = LoadedTask(key, cfg, prepared, features, t1 - t0, time.perf_counter() - t1)
        return self.cache.tasks.put(key, task)

    def _action_features(self) -> np.ndarray:
        """(n_actions, len(ACTION_FEATURES)) features of each action of the decision at hand."""
        t = self._task
        if t is None or self._done or self._phase >= 3:
            return np.zeros((self.n_actions, _FA), np.float32)
        jaw = None if self._phase == 0 else PHASES[self._phase]
        return action_features(
            t.features, n_actions=self.n_actions, jaw=jaw, position=self._pos, choice=self._choice,
            placed=self._orders[jaw] if jaw is not None else [], mask=self._mask(),
            paper_choice=self.baseline_action(),
        )

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a task, run stages 1-2 (cached) and start the decisions.

        Options:
            task: a :class:`DesignConfig`, or the name / path of a design config, to use instead of
                drawing one.
            task_index: the index of the task in the task set to use (an integer, Python or numpy,
                in ``0..len(task_set) - 1``; not with ``task``).
            save_design: a folder (str or path); on the final step the design is written there as
                ``gafd design`` writes it (``info["saved_design"]``).

        An option whose value is None counts as not given. A bad option raises
        :class:`gafd.errors.ConfigError` naming it and what it accepts, before the seed or the
        state changes.
        """
        t0 = time.perf_counter()
        options, cfg, index = check_reset_options(options, self.task_set)
        super().reset(seed=seed)
        self._reset_state()
        if cfg is not None:
            task = self._load_task(cfg)
        else:
            task = None
            tries = 20 if self.task_set.resample_infeasible else 1
            last: Exception | None = None
            for _ in range(tries):
                index = self.task_set.sample_index(self.np_random)
                try:
                    task = self._load_task(self.task_set.task(index))
                except GafdError as e:  # e.g. a generated part the grasp stage cannot take
                    if tries == 1:
                        raise
                    last = e
                    continue
                if tries == 1 or all(task.features.candidates):
                    break
            if task is None:
                raise ConfigError(f"task set {self.task_set.name!r}: no usable task in {tries} draws ({last})")
        self._task = task
        self._task_index = index
        self._choice = [-1] * len(task.features.names)
        self._done = False
        if "save_design" in options:
            self._save_dir = Path(options["save_design"])
        self.last_timing = {"reset_s": time.perf_counter() - t0}
        return self._obs(), self._info()

    def step(self, action):
        task = self._require_task()
        if self._done:
            raise InvalidAction("the episode has ended: call reset() before step()")
        a = action_index(action, self.n_actions)
        mask = self._mask()
        if not mask[a]:
            msg = self._masked_message(a, mask)
            if self.invalid_action == "raise":
                raise InvalidAction(msg)
            self._done = True
            self._phase = 3
            info = self._info()
            pen = -float(self.weights.invalid_action_penalty)
            info.update({"reward_penalty": pen, "invalid_action": msg, "built": False, "feasible": False, "reasons": [msg]})
            return self._obs(), pen, True, False, info
        self._steps += 1
        n = len(task.features.names)
        if self._phase == 0:
            self._choice[self._pos] = a
            self._g_choice[self._pos, a] = 1.0
            self._pos += 1
            if self._pos == n:
                self._phase, self._pos = 1, 0
        else:
            self._place(a)
        self._force_last()
        if self._phase < 3:
            return self._obs(), 0.0, False, False, self._info()
        return self._finish()

    def _place(self, a: int) -> None:
        jaw = PHASES[self._phase]
        order = self._orders[jaw]
        self._g_order[self._phase - 1, len(order), a] = 1.0
        order.append(a)

    def _force_last(self) -> None:
        n = len(self._task.features.names) if self._task is not None else 0
        while 1 <= self._phase <= 2:
            order = self._orders[PHASES[self._phase]]
            left = [i for i in range(n) if i not in order]
            if len(left) > 1:
                self._pos = len(order)
                return
            if left:
                self._place(left[0])
            self._phase += 1
            self._pos = 0

    def _masked_message(self, a: int, mask: np.ndarray) -> str:
        t = self._task
        valid = [int(i) for i in np.flatnonzero(mask)]
        if self._phase == 0:
            name = t.features.names[self._pos]
            ns = len(t.features.candidates[self._pos])
            return (f"action {a} is masked: grasp phase, part {self._pos} ({name!r}) offers {ns} grasp slot(s); "
                    f"valid actions are {valid}")
        jaw = PHASES[self._phase]
        placed = [t.features.names[i] for i in self._orders[jaw]]
        what = f"part {a} ({t.features.names[a]!r}) is already placed" if a < len(t.features.names) else f"there is no part {a} (the task has {len(t.features.names)})"
        return f"action {a} is masked: {jaw} finger order, position {len(placed)}: {what}; placed so far {placed}; valid actions are {valid}"

    def _mask(self) -> np.ndarray:
        m = np.zeros(self.n_actions, bool)
        t = self._task
        if t is None or self._done:
            m[0] = True  # never all-masked (a vector env's auto-reset step ignores the action)
            return m
        if self._phase == 0:
            ns = len(t.features.candidates[self._pos])
            m[: max(ns, 1)] = True
        else:
            n = len(t.features.names)
            m[:n] = True
            m[self._orders[PHASES[self._phase]]] = False
        return m

    def action_masks(self) -> np.ndarray:
        """Boolean mask of the valid actions now (what sb3-contrib's MaskablePPO calls)."""
        return self._mask()

    def _obs(self) -> dict[str, np.ndarray]:
        t = self._task
        N = self.max_parts
        phase = np.zeros(3, np.float32)
        cur = np.zeros(N, np.float32)
        if self._phase < 3 and not self._done:
            phase[self._phase] = 1.0
            cur[self._pos] = 1.0
        return {
            "candidates": t.features.candidate_obs.flatten(),  # flatten() copies: no two observations share memory
            "parts": t.features.part_obs.flatten(),
            "grasp_choice": self._g_choice.flatten(),
            "order": self._g_order.flatten(),
            "phase": phase,
            "current": cur,
            "action_mask": self._mask().astype(np.float32),
            "action_features": self._action_features().flatten(),
        }

    def _info(self) -> dict[str, Any]:
        t = self._task
        return {
            "action_mask": self._mask(),
            "phase": self.phase,
            "task": t.cfg.name,
            "task_index": int(self._task_index),
            "n_parts": len(t.features.names),
            "reward_epsilon": 0.0,
            "reward_success": 0.0,
            "reward_collision_free": 0.0,
            "reward_penalty": 0.0,
        }

    # ------------------------------------------------------------------ the final step

    def decisions(self) -> tuple[dict[str, int], list[str], list[str]]:
        """(grasp choice as rank indices, left order, right order) of the decisions so far."""
        t = self._require_task()
        choice = {}
        for i, n in enumerate(t.features.names):
            s = self._choice[i] if i < len(self._choice) else -1
            choice[n] = t.features.candidates[i][s].rank if s >= 0 and t.features.candidates[i] else 0
        return choice, [t.features.names[i] for i in self._orders["left"]], [t.features.names[i] for i in self._orders["right"]]

    def _finish(self):
        t = self._task
        t0 = time.perf_counter()
        choice, left, right = self.decisions()
        key = (t.key, tuple(choice[n] for n in t.features.names), tuple(left), tuple(right), self.clash, self.simulate)
        out = self.cache.designs.get(key)
        cached = out is not None
        if out is None:
            out = build_outcome(t, choice, left, right, clash=self.clash, simulate=simulate_design if self.simulate else None)
            for k, v in {"build_s": out.build_s, "sim_s": out.sim_s, "designs_built": 1.0, **out.sim_split_s}.items():
                self.timing_totals[k] = self.timing_totals.get(k, 0.0) + float(v)
            self.cache.designs.put(key, dataclasses.replace(out, design=None))
            if out.design is not None:
                self.cache.full_designs.put(key, out.design)
        else:
            out = dataclasses.replace(out, design=self.cache.full_designs.get(key))
        self._outcome = out
        self._done = True
        self._phase = 3
        w = self.weights
        if out.built:
            r_eps = w.epsilon * out.epsilon_score
            r_suc = w.success * out.success_rate if out.simulated else 0.0
            r_cf = w.collision_free * out.collision_free_rate if self.clash else 0.0
            r_pen = 0.0
        else:
            r_eps = r_suc = r_cf = 0.0
            r_pen = -float(w.infeasible_penalty)
        reward = float(r_eps + r_suc + r_cf + r_pen)
        info = self._info()
        info.update({
            "reward_epsilon": float(r_eps), "reward_success": float(r_suc),
            "reward_collision_free": float(r_cf), "reward_penalty": float(r_pen),
            "built": out.built, "feasible": bool(out.feasible), "reasons": list(out.reasons),
            "epsilon_score": out.epsilon_score, "collision_free_rate": out.collision_free_rate,
            "success_rate": out.success_rate, "simulated": out.simulated,
            "parts": copy.deepcopy(out.per_part), "design": copy.deepcopy(out.report),
        })
        if out.sim is not None:
            info["sim"] = copy.deepcopy(out.sim)
        if self._save_dir is not None:
            self._saved = str(self._export(self.design, self._save_dir))
            info["saved_design"] = self._saved
        self.last_timing.update({"final_s": time.perf_counter() - t0, "build_s": out.build_s, "sim_s": out.sim_s, "cached": float(cached),
                                 **out.sim_split_s})
        return self._obs(), reward, True, False, info

    def _export(self, design: Design, out_dir: Path) -> Path:
        """Write the design as ``gafd design`` does (fingers, 3MF, GLB, report.json, report.md)."""
        report = design.report()
        return Path(write_design(out_dir, design=design, report=report, report_md=design_markdown(report), force=True))

    # ------------------------------------------------------------------ baseline

    def baseline_action(self) -> int:
        """The paper's decision now: grasp slot 0 (best epsilon); order by own-fingertip Ap, ties to smaller As."""
        t = self._require_task()
        if self._done:
            return 0
        if self._phase == 0:
            return 0
        jaw = PHASES[self._phase]
        j = 0 if jaw == "left" else 1
        ap_as = {}
        for i, n in enumerate(t.features.names):
            c = t.features.candidates[i][self._choice[i]] if t.features.candidates[i] else None
            ap_as[n] = (c.ap[j], c.as_[j]) if c is not None else (0.0, 0.0)
        order = paper_order(ap_as)
        placed = set(self._orders[jaw])
        for n in order:
            i = t.features.names.index(n)
            if i not in placed:
                return i
        return 0  # pragma: no cover

    # ------------------------------------------------------------------ rendering

    def render(self):
        """``rgb_array``: an HxWx3 uint8 picture; one side view per part (gripper frame of its
        chosen grasp, or of its best one before the choice) with the contacts, and both fingers once
        the design is built (:func:`envs.render.render_episode`). ``None`` render mode: returns None."""
        if self.render_mode is None:
            return None
        return render_episode(self._task, self._choice, self.design)

    def close(self) -> None:
        pass
