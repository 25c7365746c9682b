"""``gafd/MultiFunctionFinger-v2`` (and ``-v1``, ``-v0``): the GAFD pipeline's design decisions as a Gymnasium episode.

See :class:`MultiFunctionFingerEnv` (its docstring is the manual; the long notes are
``docs/env.md``). The candidate, part and action features come from :mod:`gafd.candidates`, the
observation and infos from :mod:`envs.observation`, the episode's read-only properties from :mod:`envs.views`, the task from :mod:`envs.loading`, the final
step's design and figures from :mod:`envs.outcome`, the caches are an :class:`envs.cache.EnvCache`,
the pictures :mod:`envs.render`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gafd.candidates import (
    ACTION_FEATURES, CANDIDATE_FEATURES, EPS_SCALE, EPS_SCALE_FINGERTIP, PART_FEATURES, paper_next,
)
from gafd.design_config import DesignConfig
from gafd.pipeline import Preparer, simulate_design

from envs import observation as ob
from envs.cache import EnvCache, LoadedTask, Outcome, default_env_cache
from envs.checks import action_index, check_env_args, check_reset_options
from envs.errors import InvalidAction
from envs.loading import draw_task, load_task
from envs.observation import PHASES, EpisodeState
from envs.outcome import add_timing, cached_outcome, export_design
from envs.render import render_episode
from envs.reward import REWARD_FILE, RewardWeights, load_reward_weights
from envs.tasks import TaskSet, load_task_set
from envs.views import EpisodeViews

__all__ = [
    "ACTION_FEATURES", "CANDIDATE_FEATURES", "EPS_SCALE", "EPS_SCALE_FINGERTIP", "PART_FEATURES", "PHASES",
    "REWARD_FILE", "InvalidAction", "MultiFunctionFingerEnv", "RewardWeights", "clear_caches", "load_reward_weights",
]


def clear_caches() -> None:
    """Forget the cached tasks, candidate features and built designs of the process-wide
    :func:`envs.cache.default_env_cache` (an environment with its own cache: ``env.clear_caches()``)."""
    default_env_cache().clear()


class MultiFunctionFingerEnv(EpisodeViews, gym.Env):
    r"""
    ## Description

    One episode designs one pair of multi-function fingers with the GAFD pipeline. Reset draws a
    task (1 to ``max_parts`` posed parts, a gripper, a material) and runs stages 1-2 (cached);
    then one decision per step: (1) each part's grasp slot (one of its top-``K`` distinct grasp
    sets), (2) the left finger's subtraction order (main fingertip first, the last part forced),
    (3) the right finger's. The last decision builds, merges, clash-checks and (``simulate``)
    picks the design and pays the reward. The paper's decisions: :meth:`baseline_action`. Longer
    notes: ``docs/env.md``.

    ## Action Space

    ``Discrete(max(K, max_parts))`` with a mask (:meth:`action_masks`, ``info`` and
    ``observation["action_mask"]``); ``3n - 2`` steps for ``n`` parts:

    | Phase | Action ``a`` means | Valid where |
    |-------|--------------------|-------------|
    | grasp (one step per part) | use the part's grasp slot ``a`` (slot 0 = best epsilon) | ``a`` < the part's distinct grasp sets (only ``a = 0`` when it has none) |
    | left, right (``n - 1`` steps each) | part ``a`` (task index) comes next in this finger's order | ``a`` < n and not placed yet |

    A masked action ends the episode with ``-invalid_action_penalty`` (``invalid_action=
    "penalize"``, the default) or raises :class:`envs.errors.InvalidAction` (``"raise"``); an
    action outside the space (float, bool, string, array of shape other than ``()``, out of range)
    always raises InvalidAction.

    ## Observation Space

    A ``Dict`` of flat float32 ``Box`` es with finite bounds (``N = max_parts``, padding 0),
    row-major over ``env.observation_shapes``: ``obs["candidates"].reshape(N, K, 16)`` (v2,
    ``solo_features``: ``(N, K, 20)``).

    | Key | Shape | Content |
    |-----|-------|---------|
    | ``candidates`` | (N, K, 16); v2: (N, K, 20) | per part and slot: :data:`CANDIDATE_FEATURES` (valid, epsilon, own-fingertip epsilon / Ap / As, opening, grasp centre, closing axis, contacts); v2 (``solo_features``) then :data:`gafd.candidates.SOLO_FEATURES` (the one-part design with that slot: feasible, built, epsilon score, collision-free; each in [0, 1]) |
    | ``parts`` | (N, 12) | :data:`PART_FEATURES` (present, mass, height, extents, slots, contact model, mu, best own-fingertip epsilon) |
    | ``grasp_choice`` | (N, K) | one-hot of the slot chosen per part so far |
    | ``order`` | (2, N, N) | ``[jaw, position, part]`` = 1 where placed (left 0, right 1) |
    | ``phase`` | (3,) | one-hot grasp / left / right (all 0 once ended) |
    | ``current`` | (N,) | one-hot: the part being decided or the order position being filled |
    | ``action_mask`` | (max(K, N),) | 1 where the action is valid now |
    | ``action_features`` | (max(K, N), 10) | :data:`ACTION_FEATURES` of each action now (0 where masked): pairwise merge shares, Ap, a 1 on the paper's decision |

    ## Rewards

    0 on every step but the last; then the sum of four terms (weights :class:`RewardWeights`,
    ``configs/env/reward.yaml``), each in ``info``:

    | Term | Value |
    |------|-------|
    | ``reward_epsilon`` | ``epsilon`` x mean over parts of clip(epsilon_final / best own-fingertip epsilon of the part's slots, 0, 1) |
    | ``reward_success`` | ``success`` x MuJoCo pick success rate (0 without ``simulate``) |
    | ``reward_collision_free`` | ``collision_free`` x fraction of parts passing the clash check (0 without ``clash``) |
    | ``reward_penalty`` | ``-infeasible_penalty`` when no finger can be built, ``-invalid_action_penalty`` on a masked action (other terms 0), else 0 |

    ## Starting State

    A task drawn uniformly with ``np_random`` (or given: :meth:`reset`'s options; a generated task
    with a part without grasp sets is redrawn); phase "grasp", first part.

    ## Episode End

    Terminated on the last decision or a masked action (penalize); never truncated. Final
    ``info``: ``design`` (``report.json`` figures, no timings), ``feasible``, ``reasons``,
    ``built``, ``epsilon_score``, ``collision_free_rate``, ``success_rate``, ``simulated``,
    ``parts``, ``sim`` (simulated) and ``saved_design`` (reset option ``save_design``). After a
    masked action: ``invalid_action`` (why), ``reasons``, ``built = feasible = False``.

    ## Arguments

    | Parameter | Default | Description |
    |-----------|---------|-------------|
    | ``task_set`` | ``"procedural:train"`` | ``"case_studies"``, ``"procedural:SPLIT"``, ``"folder:PATH[:UNITS]"``, a YAML file, TaskSet, DesignConfig or list (:mod:`envs.tasks`) |
    | ``max_parts``, ``k`` | 5, 8 (v1, v2: 6, 4) | N (1..8) and K: the most parts, the grasp slots per part (fix the shapes) |
    | ``distinct_mm`` | 6.0 | a grasp set whose contacts all lie within this of a better one's is not offered |
    | ``simulate``, ``clash`` | False, True | MuJoCo pick (:meth:`set_simulate`) and clash check on the final step |
    | ``reward`` | None | reward weights: path, mapping or :class:`RewardWeights` (None: the shipped file) |
    | ``invalid_action`` | ``"penalize"`` | or ``"raise"`` (debugging) |
    | ``render_mode`` | None | ``"rgb_array"``: a side view per part with its grasp, and the fingers once built |
    | ``cache``, ``design_cache_size`` | None | an :class:`envs.cache.EnvCache` (None: the process-wide one); keep at least this many designs' figures in it |
    | ``preparer`` | None | the ``gafd.pipeline.Preparer`` of stages 1-2 (None: a part library's store-backed one, else the pipeline's default) |
    | ``pair_res_mm`` | None (v1: 1.0) | None: exact pair merge shares; a spacing (mm): the batched lattice shares of :mod:`gafd.pair_shares` |
    | ``relative_reward`` | False | pay the reward minus that of the paper's one-shot design on the same task (cached per task; ``info["reward_absolute"]``, ``info["reward_paper"]``) |
    | ``solo_features`` | False (v2: True) | each candidate row ends with the 4 :data:`gafd.candidates.SOLO_FEATURES`: the design of that part alone with that slot (feasible, built, epsilon score, collision-free; computed once per part and stored) |

    ## Version History

    * v0: grasp slot per part, then left and right orders; reward from the merged epsilon, the
      clash check and optionally the pick. Within v0 (``docs/env.md``): ``action_features`` added;
      every action inside the space accepted; the module split (observation, reward unchanged).
    * v1: the defaults ``task_set="library:train"`` (2-6 parts from the prepared part library),
      ``max_parts=6``, ``k=4``, ``pair_res_mm=1.0`` (batched lattice pair shares: the pair-based
      action features differ from v0's by ~0.03 on average); the ``relative_reward`` option.
    * v2: v1 with ``solo_features=True``: ``candidates`` is (N, K, 20), each slot's row ending with
      its one-part design figures (whether the part alone with that grasp set can be built,
      clash-free, and the epsilon kept), so that a one-design policy can see what the paper's loop
      learns only from failed attempts.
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
        pair_res_mm: float | None = None,
        relative_reward: bool = False,
        solo_features: bool = False,
    ) -> None:
        check_env_args(max_parts=max_parts, k=k, distinct_mm=distinct_mm, invalid_action=invalid_action,
                       render_mode=render_mode, render_modes=self.metadata["render_modes"],
                       design_cache_size=design_cache_size, pair_res_mm=pair_res_mm, relative_reward=relative_reward,
                       solo_features=solo_features)
        self.solo_features = bool(solo_features)
        self.pair_res_mm = None if pair_res_mm is None else float(pair_res_mm)
        self.relative_reward = bool(relative_reward)
        self.max_parts, self.k, self.distinct_mm = int(max_parts), int(k), float(distinct_mm)
        self.simulate, self.clash = bool(simulate), bool(clash)
        self.invalid_action = invalid_action
        self.render_mode = render_mode
        self.weights = load_reward_weights(reward)
        self.task_set = load_task_set(task_set, max_parts=self.max_parts)
        self.cache = cache if cache is not None else default_env_cache()
        if design_cache_size is not None:
            self.cache.ensure_design_size(int(design_cache_size))
        # a part library hands its store-backed preparer (prepared parts read from disk)
        self.preparer = preparer if preparer is not None else getattr(self.task_set, "preparer", lambda: None)()
        self.n_actions = max(self.k, self.max_parts)
        #: structured shape of each observation entry (the entries are flat 1-D vectors, row-major)
        self.observation_shapes: dict[str, tuple[int, ...]] = ob.observation_shapes(self.max_parts, self.k, self.n_actions, solo=self.solo_features)
        self.observation_space = ob.observation_space(self.observation_shapes)
        self.action_space = spaces.Discrete(self.n_actions)
        #: wall time summed over the designs this env built (not those from its cache), s:
        #: ``build_s``, ``sim_s`` and its split (``sim_geometry_s``, ``sim_compile_s``,
        #: ``sim_trial_s``), and ``designs_built``
        self.timing_totals: dict[str, float] = {}
        self._task: LoadedTask | None = None
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self._s = EpisodeState(self.max_parts, self.k)
        self._outcome: Outcome | None = None
        self._task_index = -1
        self._save_dir: Path | None = None
        self.last_timing: dict[str, float] = {}

    def set_simulate(self, simulate: bool) -> None:
        """Switch the MuJoCo pick in the reward on or off from the next final step on (what a
        vector env's ``env_method("set_simulate", flag)`` calls)."""
        self.simulate = bool(simulate)

    def clear_caches(self) -> None:
        """Forget the tasks, candidates and designs of this environment's (maybe shared) cache."""
        self.cache.clear()

    def _load_task(self, cfg: DesignConfig) -> LoadedTask:
        return load_task(self.cache, cfg, max_parts=self.max_parts, k=self.k, distinct_mm=self.distinct_mm,
                         preparer=self.preparer, pair_res_mm=self.pair_res_mm, solo_features=self.solo_features)

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a task, run stages 1-2 (cached) and start the decisions.

        Options (a value of None counts as not given): ``task`` (a :class:`DesignConfig` or the
        name / path of a design config, instead of a draw), ``task_index`` (an integer in
        ``0..len(task_set) - 1``; not with ``task``), ``save_design`` (a folder: the final step
        writes the design there as ``gafd design`` does, ``info["saved_design"]``). A bad option
        raises :class:`gafd.errors.ConfigError` naming it, before the seed or the state changes.
        """
        t0 = time.perf_counter()
        options, cfg, index = check_reset_options(options, self.task_set)
        super().reset(seed=seed)
        self._reset_state()
        if cfg is not None:
            task = self._load_task(cfg)
        else:
            task, index = draw_task(self.task_set, self.np_random, self._load_task)
        self._task, self._task_index = task, index
        self._s.choice = [-1] * len(task.features.names)
        self._s.done = False
        if "save_design" in options:
            self._save_dir = Path(options["save_design"])
        self.last_timing = {"reset_s": time.perf_counter() - t0}
        return self._obs(), self._info()

    def step(self, action):
        task = self._require_task()
        s = self._s
        if s.done:
            raise InvalidAction("the episode has ended: call reset() before step()")
        a = action_index(action, self.n_actions)
        mask = self._mask()
        if not mask[a]:
            msg = ob.masked_message(task.features, s, a, mask)
            if self.invalid_action == "raise":
                raise InvalidAction(msg)
            s.done, s.phase = True, 3
            pen = -float(self.weights.invalid_action_penalty)
            info = self._info()
            info.update({"reward_penalty": pen, "invalid_action": msg, "built": False, "feasible": False, "reasons": [msg]})
            return self._obs(), pen, True, False, info
        s.apply(a, len(task.features.names))
        if s.phase < 3:
            return self._obs(), 0.0, False, False, self._info()
        return self._finish()

    def _mask(self) -> np.ndarray:
        m = np.zeros(self.n_actions, bool)
        t, s = self._task, self._s
        if t is None or s.done:
            m[0] = True  # never all-masked (a vector env's auto-reset step ignores the action)
        elif s.phase == 0:
            m[: max(len(t.features.candidates[s.pos]), 1)] = True
        else:
            m[: len(t.features.names)] = True
            m[s.orders[PHASES[s.phase]]] = False
        return m

    def action_masks(self) -> np.ndarray:
        """Boolean mask of the valid actions now (what sb3-contrib's MaskablePPO calls)."""
        return self._mask()

    def _obs(self) -> dict[str, np.ndarray]:
        mask = self._mask()
        feats = ob.task_action_features(self.features, self._s, self.n_actions, mask, self.baseline_action())
        return ob.observation(self._task.features, self._s, mask, feats, solo=self.solo_features)

    def _info(self) -> dict[str, Any]:
        return ob.step_info(self._task, self._s, self._task_index, self._mask())

    def _reward(self, out: Outcome) -> dict[str, float]:
        """The final step's reward terms (see Rewards)."""
        w = self.weights
        if not out.built:
            return {"reward_epsilon": 0.0, "reward_success": 0.0, "reward_collision_free": 0.0,
                    "reward_penalty": float(-float(w.infeasible_penalty))}
        return {
            "reward_epsilon": float(w.epsilon * out.epsilon_score),
            "reward_success": float(w.success * out.success_rate if out.simulated else 0.0),
            "reward_collision_free": float(w.collision_free * out.collision_free_rate if self.clash else 0.0),
            "reward_penalty": 0.0,
        }

    def _finish(self):
        t0 = time.perf_counter()
        t, s = self._task, self._s
        out, cached = cached_outcome(self.cache, t, *self.decisions(), clash=self.clash,
                                     simulate=simulate_design if self.simulate else None)
        if not cached:
            add_timing(self.timing_totals, out)
        self._outcome = out
        s.done, s.phase = True, 3
        terms = self._reward(out)
        reward = float(sum(terms.values()))
        info = ob.final_info(self._info(), out, terms)
        if self.relative_reward:
            paper_out, _ = cached_outcome(self.cache, t, *self.paper_decisions(), clash=self.clash,
                                          simulate=simulate_design if self.simulate else None)
            paper = float(sum(self._reward(paper_out).values()))
            info.update({"reward_absolute": reward, "reward_paper": paper})
            reward -= paper
        if self._save_dir is not None:
            info["saved_design"] = str(export_design(self.design, self._save_dir))
        self.last_timing.update({"final_s": time.perf_counter() - t0, "build_s": out.build_s, "sim_s": out.sim_s, "cached": float(cached),
                                 **out.sim_split_s})
        return self._obs(), reward, True, False, info

    # ------------------------------------------------------------------ baseline, rendering

    def paper_decisions(self) -> tuple[dict[str, int], list[str], list[str]]:
        """The paper's one-shot decisions on the current task (:func:`envs.observation.paper_decisions`):
        what ``relative_reward`` measures against."""
        return ob.paper_decisions(self._require_task().features, self.max_parts, self.k)

    def baseline_action(self) -> int:
        """The paper's decision now: grasp slot 0 (best epsilon); order by own-fingertip Ap, ties
        to the smaller As (:func:`gafd.candidates.paper_next`)."""
        t, s = self._require_task(), self._s
        if s.done or s.phase == 0:
            return 0
        return paper_next(t.features, s.choice, s.jaw, s.orders[s.jaw])

    def render(self):
        """``rgb_array``: an HxWx3 uint8 picture (:func:`envs.render.render_episode`): one side view
        per part with its chosen (or best) grasp and contacts, and both fingers once built; else None."""
        if self.render_mode is None:
            return None
        return render_episode(self._task, self._s.choice, self.design)
