"""``gafd/MultiFunctionFinger-v0``: the GAFD pipeline's design decisions as a Gymnasium episode.

See :class:`MultiFunctionFingerEnv` (its docstring is the manual).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import math
import os
import time
import warnings
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field

from gafd.config import CONFIG_DIR, read_yaml, validate
from gafd.design_config import DesignConfig, load_design_config
from gafd.errors import ConfigError, GafdError, InvalidAction
from gafd.fingertip import fingertip_pair
from gafd.multifunction import contact_epsilon as _mf_epsilon  # the epsilon merge() reports (epsilon_initial)
from gafd.multifunction import jaw_contacts_after, pair_retention, paper_order
from gafd.fingertip import part_in_gripper_frame
from gafd.pipeline import Design, Prepared, build_design, prepare, simulate_design
from gafd.pipeline import merge_params as _pipeline_merge_params  # the exact parameters build_design uses

from envs.tasks import TaskSet, load_task_set, task_key

__all__ = ["ACTION_FEATURES", "CANDIDATE_FEATURES", "PART_FEATURES", "MultiFunctionFingerEnv", "RewardWeights", "clear_caches"]

#: reward weights shipped with the environment
REWARD_FILE = CONFIG_DIR / "env" / "reward.yaml"
#: grasp-stage (point-contact) epsilon values are divided by this before clipping to [0, 1]
EPS_SCALE = 0.1
#: own-fingertip epsilon values (on the fingertip's contact patches) are divided by this
EPS_SCALE_FINGERTIP = 0.5
PHASES = ("grasp", "left", "right")
JAWS = ("left", "right")

#: (name, low, high) of each per-candidate feature, in order (observation["candidates"][..., j])
CANDIDATE_FEATURES: tuple[tuple[str, float, float], ...] = (
    ("valid", 0.0, 1.0),                   # 1 where the slot holds a grasp set
    ("epsilon_rel", 0.0, 1.0),             # grasp-stage epsilon / the part's best among its slots
    ("epsilon", 0.0, 1.0),                 # grasp-stage epsilon / EPS_SCALE, clipped
    ("epsilon_initial_rel", 0.0, 1.0),     # epsilon on its own fingertips / the part's best
    ("fingertip_ok", 0.0, 1.0),            # its own fingertips could be built
    ("opening", 0.0, 1.0),                 # jaw opening / gripper's largest opening
    ("center_x", -1.0, 1.0),               # grasp centre minus the centre of mass, x / r_max
    ("center_y", -1.0, 1.0),               # ... y / r_max
    ("center_z", 0.0, 1.0),                # grasp centre height / part height
    ("axis_cos", -1.0, 1.0),               # closing axis direction (world xy)
    ("axis_sin", -1.0, 1.0),
    ("ap_left", 0.0, 1.0),                 # own-fingertip projected contact area / jaw face area
    ("ap_right", 0.0, 1.0),
    ("as_left", 0.0, 2.0),                 # own-fingertip true contact area / jaw face area, clipped
    ("as_right", 0.0, 2.0),
    ("n_contacts", 0.0, 1.0),              # contacts in the set / 7
)
#: (name, low, high) of each per-part feature (observation["parts"][..., j])
PART_FEATURES: tuple[tuple[str, float, float], ...] = (
    ("present", 0.0, 1.0),                 # 1 for the task's parts, 0 for padding
    ("mass", 0.0, 1.0),                    # mass / gripper payload
    ("height", 0.0, 2.0),                  # height / gripper's max finger length, clipped
    ("extent_x", 0.0, 3.0),                # posed bounding box / largest opening, clipped
    ("extent_y", 0.0, 3.0),
    ("extent_z", 0.0, 3.0),
    ("n_slots", 0.0, 1.0),                 # grasp sets offered / K
    ("model_frictionless", 0.0, 1.0),      # contact model one-hot
    ("model_hard", 0.0, 1.0),
    ("model_soft", 0.0, 1.0),
    ("mu", 0.0, 1.0),                      # friction coefficient / 2, clipped
    ("epsilon_best", 0.0, 1.0),            # best own-fingertip epsilon / EPS_SCALE_FINGERTIP, clipped
)
#: (name, low, high) of each per-action feature of the decision at hand (observation
#: ["action_features"][a, j]): what taking action ``a`` now does, from the pairwise merge figures
#: (:func:`gafd.multifunction.pair_retention`: the share of a part's own-fingertip Ap that a
#: two-part merge leaves). "keep(x -> y)" is the mean of both parts' shares when y's cavity is
#: merged after x's; "best" the larger of the two orders; shares and keeps are per jaw.
#: Features of the other phase, and of masked actions, are 0.
ACTION_FEATURES: tuple[tuple[str, float, float], ...] = (
    ("grasp_epsilon_rel", 0.0, 1.0),       # grasp phase: slot a's epsilon / the part's best
    ("grasp_epsilon_initial_rel", 0.0, 1.0),  # ... its own-fingertip epsilon / the part's best
    ("grasp_with_chosen", 0.0, 1.0),       # ... mean over jaws of min over parts already chosen of best keep
    ("grasp_with_rest", 0.0, 1.0),         # ... the same over parts still to choose, each at its best slot
    ("order_placed_keep", 0.0, 1.0),       # order phase: min share the placed parts keep if part a comes next
    ("order_self_keep", 0.0, 1.0),         # ... min share part a keeps after the placed parts
    ("order_self_before_rest", 0.0, 1.0),  # ... min share part a keeps with each unplaced part after it
    ("order_rest_after_self", 0.0, 1.0),   # ... min share each unplaced part keeps after part a
    ("order_ap", 0.0, 1.0),                # ... part a's own-fingertip Ap on this jaw / jaw face area
    ("paper_choice", 0.0, 1.0),            # 1 for the paper's decision now (baseline_action)
)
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


# ----------------------------------------------------------------------------- caches

_TASKS: OrderedDict[str, "_Task"] = OrderedDict()
_CANDIDATES: OrderedDict[str, list["_Candidate"]] = OrderedDict()
_DESIGNS: OrderedDict[tuple, "_Outcome"] = OrderedDict()  # reward figures only (a few kB each)
_FULL_DESIGNS: OrderedDict[tuple, Design] = OrderedDict()  # the last built Design objects (MBs each)
_TASK_CACHE_SIZE = 256
_CAND_CACHE_SIZE = 1024
_DESIGN_CACHE_SIZE = 1024
_FULL_DESIGN_CACHE_SIZE = 8


def clear_caches() -> None:
    """Forget the environment's cached tasks, candidate features and built designs."""
    _TASKS.clear()
    _CANDIDATES.clear()
    _DESIGNS.clear()
    _FULL_DESIGNS.clear()


def _put(cache: OrderedDict, key, value, size: int) -> None:
    cache[key] = value
    cache.move_to_end(key)
    while len(cache) > size:
        cache.popitem(last=False)


#: wall-clock figures dropped from infos (they differ run to run; infos must be deterministic)
_TIMING_KEYS = frozenset({"timing_s", "time_s", "wall_time_s", "build_time_s", "wall_s"})


def _clean(x: Any) -> Any:
    """JSON-ready copy: numpy to Python, non-finite floats to None, no wall-clock timings
    (so that the same decisions give equal infos in every run)."""
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items() if k not in _TIMING_KEYS}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if x is None or isinstance(x, str):
        return x
    if hasattr(x, "to_dict"):
        return _clean(x.to_dict())
    return str(x)


@dataclass
class _Candidate:
    """One grasp slot of a part: a ranked grasp set and its own-fingertip figures."""

    rank: int
    epsilon: float
    epsilon_initial: float
    ap: tuple[float, float]
    as_: tuple[float, float]
    fingertip_ok: bool
    features: np.ndarray


@dataclass
class _Task:
    """A prepared task with everything the episode reads: slots, features, normalisers."""

    key: str
    cfg: DesignConfig
    prepared: Prepared
    names: list[str]
    candidates: list[list[_Candidate]]
    eps_best: list[float]
    cand_obs: np.ndarray
    part_obs: np.ndarray
    prepare_s: float
    features_s: float
    #: (2, N, K, N, K, 2) pair shares r[jaw, i, s, j, t, who] of :func:`pair_retention` for part i
    #: at slot s merged first and part j at slot t after it (who 0: i's share, 1: j's share)
    pairs: np.ndarray
    #: (2, N, K, N, K) the better of the two orders of each slot pair, of the mean of both shares
    pair_best: np.ndarray


@dataclass
class _Outcome:
    """A built design's reward figures (cached per decision tuple) and, while it is among the last
    few built, the :class:`Design` itself (a cached outcome keeps only the figures: a Design with
    its meshes, fingertips and clash samples takes several MB)."""

    design: Design | None
    built: bool
    feasible: bool
    reasons: list[str]
    epsilon_score: float
    collision_free_rate: float
    success_rate: float
    simulated: bool
    per_part: dict[str, dict]
    report: dict
    sim: dict | None
    build_s: float
    sim_s: float = 0.0
    extra: dict = field(default_factory=dict)


def own_fingertip_figures(mesh, grasp, mp) -> tuple[tuple[float, float], tuple[float, float], float]:
    """((Ap left, right), (As left, right), epsilon_initial) of one grasp on its own fingertips.

    The same computation as :func:`gafd.multifunction.merge` does for ``ap_before``, ``as_before``
    and ``epsilon_initial`` (its fingertips do not depend on the other parts), without the merge.
    """
    tol, npts = mp.fingertip.contact_tol_mm, int(mp.n_contacts_per_jaw)
    left, right = fingertip_pair(mesh, grasp, mp.fingertip)
    bl = jaw_contacts_after(left, left.part, grasp, tol=tol, n_points=npts)  # type: ignore[arg-type]
    br = jaw_contacts_after(right, right.part, grasp, tol=tol, n_points=npts)  # type: ignore[arg-type]
    e0 = float(_mf_epsilon(mesh, bl, br, mp))
    return (
        (float(left.projected_area_mm2()), float(right.projected_area_mm2())),
        (float(left.true_area_mm2()), float(right.true_area_mm2())),
        e0 if math.isfinite(e0) else 0.0,
    )


def _distinct(grasps: list, dist_mm: float, k: int) -> list[int]:
    """Rank indices of up to k grasp sets, best first, none a near-copy of a better one.

    A candidate is dropped when every one of its contacts lies within ``dist_mm`` of a contact of
    an already kept (better) set on the same jaw (the grasp stage's own rule, with a larger
    distance: the stage's default 3 mm is below the point spacing of its cloud on most parts).
    """
    kept: list[int] = []
    for i, g in enumerate(grasps):
        if dist_mm > 0:
            dup = False
            for j in kept:
                o = grasps[j]
                dd = np.linalg.norm(g.contacts[:, None, :] - o.contacts[None, :, :], axis=-1)
                same = g.jaw[:, None] == o.jaw[None, :]
                if (np.where(same, dd, np.inf).min(axis=1) <= dist_mm).all():
                    dup = True
                    break
            if dup:
                continue
        kept.append(i)
        if len(kept) >= k:
            break
    return kept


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
    :class:`gafd.errors.InvalidAction` instead and leaves the state unchanged. An action outside
    the space (a float, even ``2.0``; a string; an array of shape other than ``()``; an integer
    outside ``0..max(K, N) - 1``; and a bool, which Python counts as an int) is a programming
    error and always raises :class:`gafd.errors.InvalidAction` naming what it got and the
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
    | ``invalid_action`` | ``"penalize"`` or ``"raise"`` | ``"penalize"`` | what a masked action does: end the episode with ``-invalid_action_penalty``, or raise :class:`gafd.errors.InvalidAction` (debugging) |
    | ``render_mode`` | ``None`` or ``"rgb_array"`` | None | ``"rgb_array"``: side views of every part with its chosen grasp, and the fingers once built |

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
      :class:`gafd.errors.InvalidAction` / :class:`gafd.errors.ConfigError` before any state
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
        self.n_actions = max(self.k, self.max_parts)
        N, K = self.max_parts, self.k
        lo_c = np.array([f[1] for f in CANDIDATE_FEATURES], np.float32)
        hi_c = np.array([f[2] for f in CANDIDATE_FEATURES], np.float32)
        lo_p = np.array([f[1] for f in PART_FEATURES], np.float32)
        hi_p = np.array([f[2] for f in PART_FEATURES], np.float32)
        self._lo_c, self._hi_c, self._lo_p, self._hi_p = lo_c, hi_c, lo_p, hi_p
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
        self._task: _Task | None = None
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self._phase = 0  # index into PHASES; 3 = ended
        self._pos = 0
        self._choice: list[int] = []
        self._orders: dict[str, list[int]] = {"left": [], "right": []}
        self._done = True
        self._outcome: _Outcome | None = None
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
        return 0 if self._task is None else len(self._task.names)

    @property
    def phase(self) -> str:
        """``"grasp"``, ``"left"``, ``"right"`` or ``"done"``."""
        return PHASES[self._phase] if self._phase < 3 else "done"

    def slot_ranks(self, part: int | str) -> list[int]:
        """Rank indices (into ``prepared.parts[name].ranking.grasps``) behind a part's slots."""
        t = self._require_task()
        i = t.names.index(part) if isinstance(part, str) else int(part)
        return [c.rank for c in t.candidates[i]]

    def _require_task(self) -> _Task:
        if self._task is None:
            raise InvalidAction("the environment has no task yet: call reset() first")
        return self._task

    # ------------------------------------------------------------------ task preparation

    def _candidate_key(self, cfg: DesignConfig, name: str) -> str:
        spec = next(p for p in cfg.parts if p.name == name)
        h = hashlib.sha256()
        h.update(spec.model_dump_json().encode())
        for part in (cfg.gripper, cfg.finger_material, cfg.grasp.model_dump_json(), cfg.fingertip.model_dump_json()):
            h.update(b"|" + str(part).encode())
        if spec.file is not None:
            p = Path(spec.file)
            st = p.stat() if p.exists() else None
            h.update(f"|{p.resolve()}:{st.st_mtime_ns if st else 0}:{st.st_size if st else 0}".encode())
        h.update(f"|k={self.k}|d={self.distinct_mm}".encode())
        return h.hexdigest()

    def _candidates(self, prepared: Prepared, name: str, key: str) -> list[_Candidate]:
        hit = _CANDIDATES.get(key)
        if hit is not None:
            _CANDIDATES.move_to_end(key)
            return hit
        pp = prepared.parts[name]
        grasps = pp.ranking.grasps
        ranks = _distinct(grasps, self.distinct_mm, self.k)
        _, per = _pipeline_merge_params(prepared, [name])
        mp = per[name]
        part = pp.part
        com = part.center_mass
        rmax = max(part.r_max, 1e-9)
        height = max(part.height_mm, 1e-9)
        face = float(prepared.config.fingertip.face_width_mm * prepared.config.fingertip.face_height_mm)
        max_open = float(prepared.gripper.max_opening_mm)
        eps_top = max((grasps[r].epsilon for r in ranks), default=0.0)
        out: list[_Candidate] = []
        for r in ranks:
            g = grasps[r]
            try:
                ap, as_, e0 = own_fingertip_figures(part.mesh, g, mp)
                ok = True
            except GafdError:
                ap, as_, e0, ok = (0.0, 0.0), (0.0, 0.0), 0.0, False
            ax = np.asarray(g.axis, float)
            nh = math.hypot(ax[0], ax[1]) or 1.0
            c = np.asarray(g.center, float) - com
            f = np.array([
                1.0, g.epsilon / eps_top if eps_top > 0 else 0.0, g.epsilon / EPS_SCALE, 0.0, float(ok),
                g.opening_mm / max_open, c[0] / rmax, c[1] / rmax, float(g.center[2]) / height,
                ax[0] / nh, ax[1] / nh, ap[0] / face, ap[1] / face, as_[0] / face, as_[1] / face, g.k / 7.0,
            ])
            out.append(_Candidate(r, float(g.epsilon), e0 if math.isfinite(e0) else 0.0, ap, as_, ok, f))
        best0 = max((c.epsilon_initial for c in out), default=0.0)
        for c in out:
            c.features[3] = c.epsilon_initial / best0 if best0 > 0 else 0.0
            c.features[:] = np.clip(c.features, self._lo_c, self._hi_c)
        _put(_CANDIDATES, key, out, _CAND_CACHE_SIZE)
        return out

    def _load_task(self, cfg: DesignConfig) -> _Task:
        if len(cfg.parts) > self.max_parts:
            raise ConfigError(f"task {cfg.name!r} has {len(cfg.parts)} parts, more than this environment's max_parts={self.max_parts}")
        key = task_key(cfg) + f"|k={self.k}|d={self.distinct_mm}"
        hit = _TASKS.get(key)
        if hit is not None:
            _TASKS.move_to_end(key)
            return hit
        t0 = time.perf_counter()
        prepared = prepare(cfg)
        t1 = time.perf_counter()
        names = prepared.names
        cands = [self._candidates(prepared, n, self._candidate_key(cfg, n)) for n in names]
        N, K = self.max_parts, self.k
        cand_obs = np.zeros((N, K, _FC), np.float32)
        part_obs = np.zeros((N, _FP), np.float32)
        g = prepared.gripper
        eps_best = []
        for i, n in enumerate(names):
            for s, c in enumerate(cands[i]):
                cand_obs[i, s] = c.features
            pp = prepared.parts[n]
            ext = np.ptp(np.asarray(pp.part.mesh.bounds), axis=0)
            model = pp.ranking.contact.model
            best0 = max((c.epsilon_initial for c in cands[i]), default=0.0)
            eps_best.append(best0)
            f = np.array([
                1.0, pp.part.mass_kg / g.payload_kg, pp.part.height_mm / g.max_finger_length_mm,
                ext[0] / g.max_opening_mm, ext[1] / g.max_opening_mm, ext[2] / g.max_opening_mm,
                len(cands[i]) / K, float(model == "frictionless"), float(model == "hard"), float(model == "soft"),
                pp.ranking.contact.mu / 2.0, best0 / EPS_SCALE_FINGERTIP,
            ])
            part_obs[i] = np.clip(f, self._lo_p, self._hi_p)
        pairs = self._pair_shares(prepared, names, cands)
        keep = 0.5 * (pairs[..., 0] + pairs[..., 1])  # (2, N, K, N, K)
        pair_best = np.maximum(keep, keep.transpose(0, 3, 4, 1, 2))  # either order
        t2 = time.perf_counter()
        task = _Task(key, cfg, prepared, names, cands, eps_best, cand_obs, part_obs, t1 - t0, t2 - t1, pairs, pair_best)
        _put(_TASKS, key, task, _TASK_CACHE_SIZE)
        return task

    def _pair_shares(self, prepared: Prepared, names: list[str], cands: list[list[_Candidate]]) -> np.ndarray:
        """(2, N, K, N, K, 2) pairwise merge shares of every two candidates of two parts (0 padding)."""
        N, K = self.max_parts, self.k
        out = np.zeros((2, N, K, N, K, 2), np.float32)
        base, _ = _pipeline_merge_params(prepared, names)
        placed = []
        for i, n in enumerate(names):
            pp = prepared.parts[n]
            row = []
            for c in cands[i]:
                g = pp.ranking.grasps[c.rank]
                row.append((part_in_gripper_frame(pp.part.mesh, g), g) if c.fingertip_ok else None)
            placed.append(row)
        for i in range(len(names)):
            for j in range(len(names)):
                if i == j:
                    continue
                later = [(t, x) for t, x in enumerate(placed[j]) if x is not None]
                if not later:
                    continue
                for s, first in enumerate(placed[i]):
                    if first is None:
                        continue
                    r = pair_retention(first, [x for _, x in later], base, [cands[j][t].ap for t, _ in later], cands[i][s].ap)
                    out[:, i, s, j, [t for t, _ in later]] = r
        return out

    def _action_features(self) -> np.ndarray:
        """(n_actions, len(ACTION_FEATURES)) features of each action of the decision at hand."""
        f = np.zeros((self.n_actions, _FA), np.float32)
        t = self._task
        if t is None or self._done or self._phase >= 3:
            return f
        R = t.pairs
        n = len(t.names)
        mask = self._mask()
        if self._phase == 0:
            p = self._pos
            ns = len(t.candidates[p])
            if ns == 0:
                return f
            best = t.pair_best
            f[:ns, 0] = t.cand_obs[p, :ns, 1]
            f[:ns, 1] = t.cand_obs[p, :ns, 3]
            chosen = [q for q in range(p) if t.candidates[q]]
            rest = [q for q in range(p + 1, n) if t.candidates[q]]
            if chosen:
                v = np.stack([best[:, p, :ns, q, self._choice[q]] for q in chosen], -1)  # (2, ns, q)
                f[:ns, 2] = v.min(-1).mean(0)
            else:
                f[:ns, 2] = 1.0
            if rest:
                v = np.stack([best[:, p, :ns, q, : len(t.candidates[q])].max(-1) for q in rest], -1)
                f[:ns, 3] = v.min(-1).mean(0)
            else:
                f[:ns, 3] = 1.0
        else:
            k = self._phase - 1
            placed = self._orders[PHASES[self._phase]]
            c = [max(x, 0) for x in self._choice]
            for a in range(n):
                if not mask[a]:
                    continue
                rest = [r for r in range(n) if r != a and r not in placed]
                f[a, 4] = min((R[k, q, c[q], a, c[a], 0] for q in placed), default=1.0)
                f[a, 5] = min((R[k, q, c[q], a, c[a], 1] for q in placed), default=1.0)
                f[a, 6] = min((R[k, a, c[a], r, c[r], 0] for r in rest), default=1.0)
                f[a, 7] = min((R[k, a, c[a], r, c[r], 1] for r in rest), default=1.0)
                if t.candidates[a]:
                    f[a, 8] = t.cand_obs[a, c[a], 11 + k]
        f[self.baseline_action(), 9] = 1.0
        return f * mask[:, None]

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
        options, cfg, index = self._check_options(options)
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
                if tries == 1 or all(task.candidates):
                    break
            if task is None:
                raise ConfigError(f"task set {self.task_set.name!r}: no usable task in {tries} draws ({last})")
        self._task = task
        self._task_index = index
        self._choice = [-1] * len(task.names)
        self._done = False
        if "save_design" in options:
            self._save_dir = Path(options["save_design"])
        self.last_timing = {"reset_s": time.perf_counter() - t0}
        return self._obs(), self._info()

    def _check_options(self, options: Any) -> tuple[dict[str, Any], DesignConfig | None, int]:
        """(the reset options without their None values, the task they name or None, its index in
        the task set or -1), or a ConfigError naming the option and what it accepts; called before
        anything of the environment's state changes."""
        if options is None:
            return {}, None, -1
        if not isinstance(options, Mapping):
            raise ConfigError(f"reset options must be a dict (keys: task, task_index, save_design) or None, got {type(options).__name__} {options!r:.60}")
        unknown = [k for k in options if k not in ("task", "task_index", "save_design")]
        if unknown:
            raise ConfigError(f"reset options {', '.join(sorted(map(repr, unknown)))} unknown; allowed: task, task_index, save_design")
        out = {k: v for k, v in options.items() if v is not None}
        if "task" in out and "task_index" in out:
            raise ConfigError("reset options task and task_index both given: give one of them")
        if "save_design" in out and not isinstance(out["save_design"], (str, os.PathLike)):
            v = out["save_design"]
            raise ConfigError(f"reset option save_design must be a folder path (str or os.PathLike), got {type(v).__name__} {v!r:.60}")
        cfg, index = None, -1
        if "task" in out:
            cfg = out["task"]
            if not isinstance(cfg, (DesignConfig, str, os.PathLike)):
                raise ConfigError(f"reset option task must be a DesignConfig or the name / path of a design config, got {type(cfg).__name__} {cfg!r:.60}")
            if not isinstance(cfg, DesignConfig):
                cfg = load_design_config(cfg)
        elif "task_index" in out:
            cfg = self.task_set.task(out["task_index"])  # checks the type and range (ConfigError)
            index = int(out["task_index"])
        return out, cfg, index

    def step(self, action):
        task = self._require_task()
        if self._done:
            raise InvalidAction("the episode has ended: call reset() before step()")
        a = self._action_int(action)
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
        n = len(task.names)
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
        n = len(self._task.names) if self._task is not None else 0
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

    def _action_int(self, action) -> int:
        """``action`` as an int in 0..n_actions-1, or InvalidAction saying what it was.

        Accepted: a Python int, a numpy integer scalar of any width (signed or not) or a 0-d
        integer array, in range; that is every member of ``Discrete(n_actions)`` but ``True`` /
        ``False`` (a bool is an int to Python, never a meant action). Floats (even 2.0), strings,
        arrays of another shape and out-of-range integers raise.
        """
        n = self.n_actions
        space = f"the action space Discrete({n}) (an integer in 0..{n - 1})"
        if isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer):
            action = action[()]
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            what = (f"an array of shape {action.shape} and dtype {action.dtype}" if isinstance(action, np.ndarray)
                    else f"{type(action).__name__} {action!r:.60}")
            raise InvalidAction(f"action must be one integer of {space}, got {what}")
        a = int(action)
        if not 0 <= a < n:
            raise InvalidAction(f"action {a!r:.60} is outside {space}")
        return a

    def _masked_message(self, a: int, mask: np.ndarray) -> str:
        t = self._task
        valid = [int(i) for i in np.flatnonzero(mask)]
        if self._phase == 0:
            name = t.names[self._pos]
            ns = len(t.candidates[self._pos])
            return (f"action {a} is masked: grasp phase, part {self._pos} ({name!r}) offers {ns} grasp slot(s); "
                    f"valid actions are {valid}")
        jaw = PHASES[self._phase]
        placed = [t.names[i] for i in self._orders[jaw]]
        what = f"part {a} ({t.names[a]!r}) is already placed" if a < len(t.names) else f"there is no part {a} (the task has {len(t.names)})"
        return f"action {a} is masked: {jaw} finger order, position {len(placed)}: {what}; placed so far {placed}; valid actions are {valid}"

    def _mask(self) -> np.ndarray:
        m = np.zeros(self.n_actions, bool)
        t = self._task
        if t is None or self._done:
            m[0] = True  # never all-masked (a vector env's auto-reset step ignores the action)
            return m
        if self._phase == 0:
            ns = len(t.candidates[self._pos])
            m[: max(ns, 1)] = True
        else:
            n = len(t.names)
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
            "candidates": t.cand_obs.flatten(),  # flatten() copies: no two observations share memory
            "parts": t.part_obs.flatten(),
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
            "n_parts": len(t.names),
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
        for i, n in enumerate(t.names):
            s = self._choice[i] if i < len(self._choice) else -1
            choice[n] = t.candidates[i][s].rank if s >= 0 and t.candidates[i] else 0
        return choice, [t.names[i] for i in self._orders["left"]], [t.names[i] for i in self._orders["right"]]

    def _finish(self):
        t = self._task
        t0 = time.perf_counter()
        choice, left, right = self.decisions()
        key = (t.key, tuple(choice[n] for n in t.names), tuple(left), tuple(right), self.clash, self.simulate)
        out = _DESIGNS.get(key)
        cached = out is not None
        if out is None:
            out = self._build(t, choice, left, right)
            _put(_DESIGNS, key, dataclasses.replace(out, design=None), _DESIGN_CACHE_SIZE)
            _put(_FULL_DESIGNS, key, out.design, _FULL_DESIGN_CACHE_SIZE)
        else:
            _DESIGNS.move_to_end(key)
            out = dataclasses.replace(out, design=_FULL_DESIGNS.get(key))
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
        self.last_timing.update({"final_s": time.perf_counter() - t0, "build_s": out.build_s, "sim_s": out.sim_s, "cached": float(cached)})
        return self._obs(), reward, True, False, info

    def _build(self, t: _Task, choice: dict[str, int], left: list[str], right: list[str]) -> _Outcome:
        t0 = time.perf_counter()
        design = build_design(t.prepared, choice, left, right, clash=self.clash)
        build_s = time.perf_counter() - t0
        built = design.merged is not None and all(j in design.fingers for j in JAWS)
        per_part: dict[str, dict] = {}
        eps_scores, cf = [], []
        for i, n in enumerate(t.names):
            d: dict[str, Any] = {"grasp_rank": int(choice[n])}
            if design.merged is not None:
                pr = design.merged.parts[n]
                ef = float(pr.epsilon_final) if math.isfinite(pr.epsilon_final) else 0.0
                best = max(t.eps_best[i], float(pr.epsilon_initial) if math.isfinite(pr.epsilon_initial) else 0.0)
                score = min(max(ef / best, 0.0), 1.0) if best > 0 else 0.0
                d.update({"epsilon_final": ef, "epsilon_best": best, "epsilon_score": score})
                eps_scores.append(score)
            pd = design.parts.get(n)
            if pd is not None and pd.clash is not None:
                d["collision_free"] = bool(pd.clash.collision_free)
                cf.append(float(pd.clash.collision_free))
            per_part[n] = d
        n = max(len(t.names), 1)
        sim_out, sim_s, success = None, 0.0, 0.0
        simulated = False
        if self.simulate and built:
            ts = time.perf_counter()
            sims = {}
            for name in t.names:  # one part at a time: a scene MuJoCo rejects fails that part's pick only
                try:
                    sims.update(simulate_design(design, [name]))
                except GafdError as e:
                    warnings.warn(f"{t.cfg.name}: the MuJoCo pick of {name!r} could not be simulated ({e}); counted as not picked", stacklevel=2)
                    sims[name] = {"success": False, "error": str(e)}
            sim_s = time.perf_counter() - ts
            design.sim = sims
            sim_out = {}
            for name, res in dict(sims).items():
                ok = bool(res["success"] if isinstance(res, Mapping) else res.success)
                sim_out[name] = _clean(res.to_dict() if hasattr(res, "to_dict") else res) if not isinstance(res, bool) else {"success": ok}
                if isinstance(sim_out[name], dict):
                    sim_out[name]["success"] = ok
                per_part.setdefault(name, {})["pick_success"] = ok
                success += float(ok)
            success /= n
            simulated = True
        report = design.report()
        report.pop("timing_s", None)
        return _Outcome(
            design=design, built=built, feasible=bool(design.feasible), reasons=list(design.reasons),
            epsilon_score=float(sum(eps_scores) / n) if built else 0.0,
            collision_free_rate=float(sum(cf) / n) if built else 0.0,
            success_rate=float(success), simulated=simulated, per_part=_clean(per_part),
            report=_clean(report), sim=sim_out, build_s=build_s, sim_s=sim_s,
        )

    def _export(self, design: Design, out_dir: Path) -> Path:
        """Write the design as ``gafd design`` does (fingers, 3MF, GLB, report.json, report.md)."""
        from gafd.export import write_design

        report = design.report()
        try:
            from gafd.report import design_markdown  # type: ignore[import-not-found]

            md = design_markdown(report)
        except ImportError:
            md = f"# {report.get('name', 'design')}\n\nfeasible: {report.get('feasible')}\n"
        params = inspect.signature(write_design).parameters
        if "design" in params:
            return Path(write_design(out_dir, design=design, report=report, report_md=md, force=True))
        if not all(j in design.fingers for j in JAWS):
            raise GafdError(f"save_design: no finger was built ({'; '.join(design.reasons)}); nothing to write to {out_dir}")
        fingers = {j: design.fingers[j].mesh for j in JAWS}
        scenes = {}
        for n in design.prepared.names:
            pl = design.placed(n)
            scenes[n] = {"part": pl["part"], "left": pl["finger_left"], "right": pl["finger_right"]}
        return Path(write_design(out_dir, fingers=fingers, scenes=scenes, report=report, report_md=md, force=True))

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
        for i, n in enumerate(t.names):
            c = t.candidates[i][self._choice[i]] if t.candidates[i] else None
            ap_as[n] = (c.ap[j], c.as_[j]) if c is not None else (0.0, 0.0)
        order = paper_order(ap_as)
        placed = set(self._orders[jaw])
        for n in order:
            i = t.names.index(n)
            if i not in placed:
                return i
        return 0  # pragma: no cover

    # ------------------------------------------------------------------ rendering

    def render(self):
        """``rgb_array``: an HxWx3 uint8 picture; one side view per part (gripper frame of its
        chosen grasp, or of its best one before the choice) with the contacts, and both fingers once
        the design is built. ``None`` render mode: returns None."""
        if self.render_mode is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import PolyCollection
        from matplotlib.figure import Figure

        from gafd.fingertip import part_in_gripper_frame
        from gafd.render import decimate

        t = self._task
        n = 1 if t is None else len(t.names)
        fig = Figure(figsize=(2.6 * n, 2.8), dpi=80)
        canvas = FigureCanvasAgg(fig)
        right, up, toward = np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0])
        colors = {"part": (0.62, 0.64, 0.68), "left": (0.20, 0.45, 0.80), "right": (0.90, 0.50, 0.15)}
        for i in range(n):
            ax = fig.add_subplot(1, n, i + 1)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
            if t is None:
                ax.set_title("no task (call reset)", fontsize=8)
                continue
            name = t.names[i]
            pp = t.prepared.parts[name]
            items = []
            title = name
            design = self.design
            if design is not None and design.merged is not None and all(j in design.fingers for j in JAWS) and name in design.parts:
                pl = design.placed(name)
                items = [(pl["part"], colors["part"]), (pl["finger_left"], colors["left"]), (pl["finger_right"], colors["right"])]
                eps = design.merged.parts[name].epsilon_final
                title += f"\neps_final {eps:.3f}"
                grasp = design.parts[name].grasp
            else:
                s = self._choice[i] if i < len(self._choice) and self._choice[i] >= 0 else 0
                grasp = pp.ranking.grasps[t.candidates[i][s].rank] if t.candidates[i] else None
                mesh = part_in_gripper_frame(pp.part.mesh, grasp) if grasp is not None else pp.part.mesh
                items = [(mesh, colors["part"])]
                title += f"\nslot {s}" + ("" if self._choice[i] >= 0 else " (not chosen)") if grasp is not None else "\nno grasp set"
            P, D, C = [], [], []
            for mesh, col in items:
                m = decimate(mesh, 1500)
                tri = np.asarray(m.triangles)
                P.append(np.stack([tri @ right, tri @ up], axis=-1))
                D.append((tri @ toward).mean(1))
                light = np.abs(np.asarray(m.face_normals) @ np.array([0.2, -0.8, 0.35]) / np.linalg.norm([0.2, -0.8, 0.35]))
                C.append(np.clip(np.asarray(col)[None, :] * (0.35 + 0.65 * light)[:, None], 0, 1))
            P, D, C = np.concatenate(P), np.concatenate(D), np.concatenate(C)
            o = np.argsort(D)
            ax.add_collection(PolyCollection(P[o], facecolors=C[o], edgecolors=C[o] * 0.7, linewidths=0.1))
            if grasp is not None and (design is None or design.merged is None):
                T = np.linalg.inv(grasp.gripper_frame())
                cg = np.asarray(grasp.contacts) @ T[:3, :3].T + T[:3, 3]
                ax.scatter(cg[:, 0], cg[:, 2], s=12, c=["tab:blue" if j < 0 else "tab:orange" for j in grasp.jaw], zorder=5)
            lo, hi = P.reshape(-1, 2).min(0), P.reshape(-1, 2).max(0)
            pad = 0.05 * float(np.max(hi - lo) or 1.0)
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_title(title, fontsize=7)
        fig.tight_layout()
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        pass
