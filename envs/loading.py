"""An episode's task: stages 1-2 and the candidate features of a design config, through an
:class:`envs.cache.EnvCache`; and drawing a usable task from a task set."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from gafd.candidates import candidate_key, part_candidates, task_features
from gafd.design_config import DesignConfig
from gafd.errors import ConfigError, GafdError
from gafd.pipeline import Preparer, prepare

from envs.cache import EnvCache, LoadedTask
from envs.tasks import TaskSet, task_key

__all__ = ["draw_task", "load_task"]


def load_task(cache: EnvCache, cfg: DesignConfig, *, max_parts: int, k: int, distinct_mm: float,
              preparer: Preparer | None) -> LoadedTask:
    """The :class:`LoadedTask` of ``cfg`` (cached per task key, ``k`` and ``distinct_mm``): the
    pipeline's stages 1-2 (:func:`gafd.pipeline.prepare` with ``preparer``), each part's top-``k``
    distinct slots and the task's feature tables padded to ``max_parts``.

    Raises:
        ConfigError: the task has more than ``max_parts`` parts.
    """
    if len(cfg.parts) > max_parts:
        raise ConfigError(f"task {cfg.name!r} has {len(cfg.parts)} parts, more than this environment's max_parts={max_parts}")
    key = task_key(cfg) + f"|k={k}|d={distinct_mm}"
    hit = cache.tasks.get(key)
    if hit is not None:
        return hit
    t0 = time.perf_counter()
    prepared = prepare(cfg, preparer=preparer)
    t1 = time.perf_counter()
    cands = [
        cache.candidates.get_or_create(
            candidate_key(cfg, n, k=k, distinct_mm=distinct_mm),
            lambda n=n: part_candidates(prepared, n, k=k, distinct_mm=distinct_mm),
        )[0]
        for n in prepared.names
    ]
    features = task_features(prepared, cands, max_parts=max_parts, k=k)
    return cache.tasks.put(key, LoadedTask(key, cfg, prepared, features, t1 - t0, time.perf_counter() - t1))


def draw_task(task_set: TaskSet, rng: np.random.Generator, load: Callable[[DesignConfig], LoadedTask]) -> tuple[LoadedTask, int]:
    """(a task drawn uniformly from ``task_set`` with ``rng`` and loaded with ``load``, its index).

    For a set with ``resample_infeasible`` (generated tasks) a task that fails to load or has a
    part without a grasp set is replaced by the next draw, up to 20 draws (then ConfigError);
    otherwise the first draw is returned and its errors are raised.
    """
    tries = 20 if task_set.resample_infeasible else 1
    task, index, last = None, -1, None
    for _ in range(tries):
        index = task_set.sample_index(rng)
        try:
            task = load(task_set.task(index))
        except GafdError as e:  # e.g. a generated part the grasp stage cannot take
            if tries == 1:
                raise
            last = e
            continue
        if tries == 1 or all(task.features.candidates):
            break
    if task is None:
        raise ConfigError(f"task set {task_set.name!r}: no usable task in {tries} draws ({last})")
    return task, index
