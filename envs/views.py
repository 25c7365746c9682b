"""Read-only views of a decision episode's state, mixed into
:class:`envs.multifunction_finger.MultiFunctionFingerEnv` (its public properties: the task, its
stage 1-2 output and features, the decisions so far, the built design); the env keeps reset,
step, masks, observation and reward."""

from __future__ import annotations

from typing import TYPE_CHECKING

from gafd.candidates import TaskFeatures
from gafd.design_config import DesignConfig
from gafd.pipeline import Design, Prepared, build_design

from envs import observation as ob
from envs.cache import LoadedTask
from envs.errors import InvalidAction

if TYPE_CHECKING:
    from envs.cache import Outcome
    from envs.observation import EpisodeState

__all__ = ["EpisodeViews"]


class EpisodeViews:
    """The env's episode views; the env sets ``_task``, ``_s``, ``_task_index``, ``_outcome``, ``clash``."""

    _task: LoadedTask | None
    _s: "EpisodeState"
    _task_index: int
    _outcome: "Outcome | None"
    clash: bool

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
        """The design built on the final step (None before); one from the reward cache is rebuilt
        here on first access (same decisions and geometry, without the pick results)."""
        out = self._outcome
        if out is not None and out.design is None:
            out.design = build_design(self._require_task().prepared, *self.decisions(), clash=self.clash)
        return None if out is None else out.design

    @property
    def n_parts(self) -> int:
        return 0 if self._task is None else len(self._task.features.names)

    @property
    def phase(self) -> str:
        """``"grasp"``, ``"left"``, ``"right"`` or ``"done"``."""
        return self._s.phase_name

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
        return self._s.pos

    @property
    def grasp_slots(self) -> list[int]:
        """The slot chosen for each part so far (-1: not chosen yet)."""
        return list(self._s.choice)

    @property
    def design_in_memory(self) -> bool:
        """Whether the final step's Design is held (one from the reward cache is not until :attr:`design`)."""
        return self._outcome is not None and self._outcome.design is not None

    def slot_ranks(self, part: int | str) -> list[int]:
        """Rank indices (into ``prepared.parts[name].ranking.grasps``) behind a part's slots."""
        t = self._require_task()
        i = t.features.names.index(part) if isinstance(part, str) else int(part)
        return [c.rank for c in t.features.candidates[i]]

    def decisions(self) -> tuple[dict[str, int], list[str], list[str]]:
        """(grasp choice as rank indices, left order, right order) of the decisions so far."""
        return ob.decisions(self._require_task().features, self._s)

    def _require_task(self) -> LoadedTask:
        if self._task is None:
            raise InvalidAction("the environment has no task yet: call reset() first")
        return self._task
