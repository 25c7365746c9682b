"""The environment's caches as one object: prepared tasks, candidate features and built designs.

An :class:`EnvCache` is handed to :class:`envs.multifunction_finger.MultiFunctionFingerEnv`
(``cache=``); without one, every environment of the process shares :func:`default_env_cache`
(so that ``gymnasium.make`` and vector envs reuse each other's work).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from gafd.cache import LRUCache
from gafd.candidates import Candidate, TaskFeatures
from gafd.design_config import DesignConfig
from gafd.pipeline import Design, Prepared

__all__ = ["EnvCache", "LoadedTask", "Outcome", "default_env_cache"]


@dataclass(frozen=True)
class LoadedTask:
    """A prepared task with everything an episode reads (cached per task key)."""

    key: str
    cfg: DesignConfig
    prepared: Prepared
    features: TaskFeatures
    #: wall time of stages 1-2 and of the features, s
    prepare_s: float
    features_s: float


@dataclass
class Outcome:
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
    #: wall time of the design build and of the MuJoCo picks, s
    build_s: float
    sim_s: float = 0.0
    extra: dict = field(default_factory=dict)
    #: the picks' time split, s: ``sim_geometry_s`` (collision geometry), ``sim_compile_s`` (MJCF
    #: compile), ``sim_trial_s`` (the simulated trials); empty when not simulated
    sim_split_s: dict = field(default_factory=dict)


class EnvCache:
    """The caches of the decision environment, each a :class:`gafd.cache.LRUCache`.

    Args:
        task_size: prepared tasks (:class:`LoadedTask`) kept.
        candidate_size: per-part candidate lists kept.
        design_size: reward figures of built designs (:class:`Outcome` without its Design, a few
            kB each) kept.
        full_design_size: the last built :class:`Design` objects (several MB each) kept.
    """

    def __init__(self, *, task_size: int = 256, candidate_size: int = 1024, design_size: int = 1024, full_design_size: int = 8) -> None:
        self.tasks: LRUCache[str, LoadedTask] = LRUCache(task_size, name="env tasks")
        self.candidates: LRUCache[str, list[Candidate]] = LRUCache(candidate_size, name="env candidates")
        #: per part and lattice spacing, each slot's :class:`gafd.pair_shares.CandidateCasts` (v1 pair features)
        self.casts: LRUCache[str, list] = LRUCache(candidate_size, name="env candidate casts")
        self.designs: LRUCache[tuple, Outcome] = LRUCache(design_size, name="env designs")
        self.full_designs: LRUCache[tuple, Design] = LRUCache(full_design_size, name="env full designs")

    def _all(self) -> dict[str, LRUCache]:
        return {"tasks": self.tasks, "candidates": self.candidates, "casts": self.casts, "designs": self.designs,
                "full_designs": self.full_designs}

    def ensure_design_size(self, size: int) -> None:
        """Keep at least ``size`` reward figures (never shrinks: the cache may be shared)."""
        if int(size) > self.designs.maxsize:
            self.designs.resize(int(size))

    def clear(self) -> None:
        """Forget every cached task, candidate list and design."""
        for c in self._all().values():
            c.clear()

    def stats(self) -> dict[str, dict[str, int]]:
        """Counters of each cache (``size``, ``maxsize``, ``hits``, ``misses``, ``evictions``)."""
        return {name: c.stats().as_dict() for name, c in self._all().items()}


@functools.cache
def default_env_cache() -> EnvCache:
    """The process-wide :class:`EnvCache` that environments made without ``cache=`` share."""
    return EnvCache()
