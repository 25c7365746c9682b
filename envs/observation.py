"""The decision episode's state and what is read of it: observation, masks' messages, infos.

Pure functions over a task's :class:`gafd.candidates.TaskFeatures` and an :class:`EpisodeState`
(the decisions so far); :class:`envs.multifunction_finger.MultiFunctionFingerEnv` changes the
state and calls them. Shapes: ``N`` = the most parts, ``K`` = grasp slots per part, ``A`` = the
size of the action space, ``max(K, N)``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from gafd.candidates import ACTION_FEATURES, CANDIDATE_FEATURES, PART_FEATURES, SOLO_FEATURES, TaskFeatures, action_features, paper_next

from envs.cache import LoadedTask, Outcome

__all__ = [
    "PHASES", "EpisodeState", "candidate_table", "decisions", "final_info", "masked_message", "observation",
    "observation_shapes", "observation_space", "step_info", "task_action_features",
]

#: the decision phases in episode order (``EpisodeState.phase`` indexes it; 3 = ended)
PHASES = ("grasp", "left", "right")


@dataclass
class EpisodeState:
    """The decisions of one episode so far.

    Attributes:
        phase: index into :data:`PHASES`; 3 once the episode has ended.
        pos: the part being decided (grasp phase) or the order position being filled.
        choice: the slot chosen per part (-1: not yet).
        orders: ``{"left": [...], "right": [...]}``, the part indices placed so far per finger.
        done: the episode has ended (or not started).
        g_choice: (N, K) float32 one-hot of the chosen slots (``obs["grasp_choice"]``).
        g_order: (2, N, N) float32 ``[jaw, position, part]`` (``obs["order"]``).
    """

    max_parts: int
    k: int
    phase: int = 0
    pos: int = 0
    choice: list[int] = field(default_factory=list)
    orders: dict[str, list[int]] = field(default_factory=lambda: {"left": [], "right": []})
    done: bool = True
    g_choice: np.ndarray = field(init=False)
    g_order: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.g_choice = np.zeros((self.max_parts, self.k), np.float32)
        self.g_order = np.zeros((2, self.max_parts, self.max_parts), np.float32)

    @property
    def phase_name(self) -> str:
        """``"grasp"``, ``"left"``, ``"right"`` or ``"done"``."""
        return PHASES[self.phase] if self.phase < 3 else "done"

    @property
    def jaw(self) -> str | None:
        """The finger whose order is being decided (None in the grasp phase or once ended)."""
        return PHASES[self.phase] if 1 <= self.phase <= 2 else None

    def apply(self, a: int, n: int) -> None:
        """Make the decision ``a`` (a valid action) of a task of ``n`` parts: choose the current
        part's slot or place part ``a`` next in the current finger's order; then place each
        order's last part by itself and move on (``phase`` 3 once every decision is made)."""
        if self.phase == 0:
            self.choice[self.pos] = a
            self.g_choice[self.pos, a] = 1.0
            self.pos += 1
            if self.pos == n:
                self.phase, self.pos = 1, 0
        else:
            self._place(a)
        while 1 <= self.phase <= 2:
            order = self.orders[PHASES[self.phase]]
            left = [i for i in range(n) if i not in order]
            if len(left) > 1:
                self.pos = len(order)
                return
            if left:
                self._place(left[0])
            self.phase += 1
            self.pos = 0

    def _place(self, a: int) -> None:
        order = self.orders[PHASES[self.phase]]
        self.g_order[self.phase - 1, len(order), a] = 1.0
        order.append(a)


def candidate_table(solo: bool = False) -> tuple[tuple[str, float, float], ...]:
    """(name, low, high) of each column of ``observation["candidates"]``: the candidate features,
    then (``solo``, v2) the one-part design figures."""
    return CANDIDATE_FEATURES + (SOLO_FEATURES if solo else ())


def observation_shapes(max_parts: int, k: int, n_actions: int, solo: bool = False) -> dict[str, tuple[int, ...]]:
    """The structured shape of each observation entry (the entries are flat, row-major);
    ``solo``: the candidates carry the one-part design figures too (v2)."""
    N, K = max_parts, k
    return {
        "candidates": (N, K, len(candidate_table(solo))), "parts": (N, len(PART_FEATURES)), "grasp_choice": (N, K),
        "order": (2, N, N), "phase": (3,), "current": (N,), "action_mask": (n_actions,),
        "action_features": (n_actions, len(ACTION_FEATURES)),
    }


def observation_space(shapes: dict[str, tuple[int, ...]]) -> spaces.Dict:
    """A ``Dict`` of flat float32 ``Box`` es: the feature tables' bounds, else [0, 1]."""
    def bounds(table, i):
        return np.array([f[i] for f in table], np.float32)

    cand = candidate_table(shapes["candidates"][-1] > len(CANDIDATE_FEATURES))
    lows = {"candidates": bounds(cand, 1), "parts": bounds(PART_FEATURES, 1)}
    highs = {"candidates": bounds(cand, 2), "parts": bounds(PART_FEATURES, 2)}
    return spaces.Dict({
        key: spaces.Box(
            np.asarray(np.broadcast_to(lows[key], shape) if key in lows else np.zeros(shape), np.float32).reshape(-1),
            np.asarray(np.broadcast_to(highs[key], shape) if key in highs else np.ones(shape), np.float32).reshape(-1),
            dtype=np.float32,
        )
        for key, shape in shapes.items()
    })


def task_action_features(tf: TaskFeatures | None, s: EpisodeState, n_actions: int, mask: np.ndarray,
                         paper_choice: int) -> np.ndarray:
    """(A, len(ACTION_FEATURES)) features of each action of the decision at hand (0 once ended)."""
    if tf is None or s.done or s.phase >= 3:
        return np.zeros((n_actions, len(ACTION_FEATURES)), np.float32)
    jaw = s.jaw
    return action_features(
        tf, n_actions=n_actions, jaw=jaw, position=s.pos, choice=s.choice,
        placed=s.orders[jaw] if jaw is not None else [], mask=mask, paper_choice=paper_choice,
    )


def observation(tf: TaskFeatures, s: EpisodeState, mask: np.ndarray, action_feats: np.ndarray,
                solo: bool = False) -> dict[str, np.ndarray]:
    """The observation dict (every entry a fresh flat float32 array: no two share memory);
    ``solo``: the candidates' rows end with the task's one-part design figures (v2)."""
    cands = tf.candidate_obs
    if solo:
        if tf.solo_obs is None:
            raise ValueError("the task's features have no one-part design figures (load it with solo_features=True)")
        cands = np.concatenate([cands, tf.solo_obs], -1)
    phase = np.zeros(3, np.float32)
    cur = np.zeros(s.max_parts, np.float32)
    if s.phase < 3 and not s.done:
        phase[s.phase] = 1.0
        cur[s.pos] = 1.0
    return {
        "candidates": cands.flatten(), "parts": tf.part_obs.flatten(),
        "grasp_choice": s.g_choice.flatten(), "order": s.g_order.flatten(), "phase": phase, "current": cur,
        "action_mask": mask.astype(np.float32), "action_features": action_feats.flatten(),
    }


def step_info(t: LoadedTask, s: EpisodeState, task_index: int, mask: np.ndarray) -> dict[str, Any]:
    """The info of every step: mask, phase, task, and the reward terms at 0."""
    return {
        "action_mask": mask, "phase": s.phase_name, "task": t.cfg.name, "task_index": int(task_index),
        "n_parts": len(t.features.names), "reward_epsilon": 0.0, "reward_success": 0.0,
        "reward_collision_free": 0.0, "reward_penalty": 0.0,
    }


def final_info(info: dict[str, Any], out: Outcome, terms: dict[str, float]) -> dict[str, Any]:
    """``info`` with the final step's reward ``terms`` and the outcome's figures (deep copies)."""
    info.update(terms)
    info.update({
        "built": out.built, "feasible": bool(out.feasible), "reasons": list(out.reasons),
        "epsilon_score": out.epsilon_score, "collision_free_rate": out.collision_free_rate,
        "success_rate": out.success_rate, "simulated": out.simulated,
        "parts": copy.deepcopy(out.per_part), "design": copy.deepcopy(out.report),
    })
    if out.sim is not None:
        info["sim"] = copy.deepcopy(out.sim)
    return info


def masked_message(tf: TaskFeatures, s: EpisodeState, a: int, mask: np.ndarray) -> str:
    """Why action ``a`` is masked now: the phase, the part or order position, the valid actions."""
    valid = [int(i) for i in np.flatnonzero(mask)]
    if s.phase == 0:
        name = tf.names[s.pos]
        ns = len(tf.candidates[s.pos])
        return (f"action {a} is masked: grasp phase, part {s.pos} ({name!r}) offers {ns} grasp slot(s); "
                f"valid actions are {valid}")
    jaw = PHASES[s.phase]
    placed = [tf.names[i] for i in s.orders[jaw]]
    what = f"part {a} ({tf.names[a]!r}) is already placed" if a < len(tf.names) else f"there is no part {a} (the task has {len(tf.names)})"
    return f"action {a} is masked: {jaw} finger order, position {len(placed)}: {what}; placed so far {placed}; valid actions are {valid}"


def decisions(tf: TaskFeatures, s: EpisodeState) -> tuple[dict[str, int], list[str], list[str]]:
    """(grasp choice as rank indices per part name, left order, right order) of the decisions so far."""
    choice = {}
    for i, n in enumerate(tf.names):
        c = s.choice[i] if i < len(s.choice) else -1
        choice[n] = tf.candidates[i][c].rank if c >= 0 and tf.candidates[i] else 0
    return choice, [tf.names[i] for i in s.orders["left"]], [tf.names[i] for i in s.orders["right"]]


def paper_decisions(tf: TaskFeatures, max_parts: int, k: int) -> tuple[dict[str, int], list[str], list[str]]:
    """The paper's one-shot decisions on a task as :func:`decisions` gives them: slot 0 (best
    epsilon) per part and each jaw's order by :func:`gafd.candidates.paper_next`."""
    s = EpisodeState(max_parts, k)
    s.choice = [0] * len(tf.names)
    for jaw in ("left", "right"):
        while len(s.orders[jaw]) < len(tf.names):
            s.orders[jaw].append(paper_next(tf, s.choice, jaw, s.orders[jaw]))
    return decisions(tf, s)
