"""An episode's task: stages 1-2 and the candidate features of a design config, through an
:class:`envs.cache.EnvCache`; and drawing a usable task from a task set."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable

import numpy as np

from gafd.candidates import SOLO_FEATURES, Candidate, candidate_key, part_candidates, solo_figures, task_features
from gafd.design_config import DesignConfig
from gafd.errors import ConfigError, GafdError
from gafd.pair_shares import candidate_casts, pair_shares_batched
from gafd.pipeline import Prepared, Preparer, default_preparer, grasp_params, merge_params, prepare
from gafd.prepared_store import SCHEMA, module_digest

from envs.cache import EnvCache, LoadedTask
from envs.tasks import TaskSet, task_key

__all__ = ["draw_task", "lattice_pairs", "load_task"]


def _stored_key(preparer: Preparer, prepared: Prepared, name: str, what: str) -> str:
    """Disk-store key of a per-part figure: the prepared part's content key, what, the schema."""
    cfg, pp = prepared.config, prepared.parts[name]
    part_key = preparer.part_key(pp.spec, prepared.gripper, prepared.materials, cfg.finger_material, grasp_params(cfg, prepared.gripper))
    return hashlib.sha256(f"{part_key}|{what}|{cfg.fingertip.model_dump_json()}|{SCHEMA}".encode()).hexdigest()


def _through_store(preparer: Preparer, prepared: Prepared, name: str, what: str, make: Callable[[], object]):
    """``make()``, read from / written to the preparer's disk store when it has one."""
    store = preparer.store
    if store is None:
        return make()
    key = _stored_key(preparer, prepared, name, what)
    value = store.get_value(key)
    if value is None:
        value = make()
        store.put_value(key, value)
    return value


def _candidates(cache: EnvCache, preparer: Preparer, cfg: DesignConfig, prepared: Prepared, n: str, k: int, distinct_mm: float) -> list[Candidate]:
    what = f"candidates|k={k}|d={distinct_mm}"
    return cache.candidates.get_or_create(
        candidate_key(cfg, n, k=k, distinct_mm=distinct_mm),
        lambda: _through_store(preparer, prepared, n, what, lambda: part_candidates(prepared, n, k=k, distinct_mm=distinct_mm)),
    )[0]


def _solo_code_digest() -> str:
    """A hash of the code a one-part design runs (stored solo figures are recomputed when it changes)."""
    import gafd.body
    import gafd.body_internal
    import gafd.candidates
    import gafd.clash
    import gafd.fingertip
    import gafd.grasp_set
    import gafd.multifunction
    import gafd.pipeline
    import gafd.quality
    import gafd.raycast
    import gafd.workpiece

    # every gafd module build_design's figures come from (quality: the merged epsilon; raycast:
    # the clash check; workpiece: the merge's contact sampling)
    mods = (gafd.body, gafd.body_internal, gafd.candidates, gafd.clash, gafd.fingertip, gafd.grasp_set, gafd.multifunction,
            gafd.pipeline, gafd.quality, gafd.raycast, gafd.workpiece)
    return hashlib.sha256("|".join(module_digest(m) for m in mods).encode()).hexdigest()[:12]


def _solo(cache: EnvCache, preparer: Preparer, cfg: DesignConfig, prepared: Prepared, n: str, cands: list[Candidate],
          k: int, distinct_mm: float, digest: str) -> np.ndarray:
    """Part ``n``'s one-part design figures per slot (:func:`gafd.candidates.solo_figures`), cached
    per part in memory and in the preparer's disk store (``digest``: :func:`_solo_code_digest`; the
    key also holds the body parameters the one-part design is built with; a stored value of another
    shape, not finite or outside the features' bounds is recomputed)."""
    body = cfg.body.model_dump_json()
    what = f"solo|k={k}|d={distinct_mm}|code={digest}|body={body}"
    shape = (len(cands), len(SOLO_FEATURES))
    lo, hi = (np.array([f[i] for f in SOLO_FEATURES]) for i in (1, 2))

    def make() -> np.ndarray:
        store = preparer.store
        key = _stored_key(preparer, prepared, n, what) if store is not None else None
        value = store.get_value(key) if store is not None else None
        if (isinstance(value, np.ndarray) and value.shape == shape and np.issubdtype(value.dtype, np.number)
                and np.isfinite(value).all() and bool(((value >= lo) & (value <= hi)).all())):
            return value.astype(np.float32)
        value = solo_figures(prepared, n, cands)
        if store is not None:
            store.put_value(key, value)
        return value

    return cache.candidates.get_or_create(candidate_key(cfg, n, k=k, distinct_mm=distinct_mm) + f"|solo|{digest}|{body}", make)[0]


def lattice_pairs(cache: EnvCache, preparer: Preparer, prepared: Prepared, cands: list[list[Candidate]], *,
                  max_parts: int, k: int, distinct_mm: float, res_mm: float) -> np.ndarray:
    """(2, N, K, N, K, 2) pair shares of the batched lattice method (:mod:`gafd.pair_shares`), each
    slot's casts cached per part (and in the preparer's disk store)."""
    base, _ = merge_params(prepared, prepared.names)
    casts = []
    for n, row in zip(prepared.names, cands):
        pp = prepared.parts[n]

        def make(pp=pp, row=row):
            return [candidate_casts(pp.part.mesh, pp.ranking.grasps[c.rank], base.fingertip, res_mm) if c.fingertip_ok else None for c in row]

        what = f"casts|k={k}|d={distinct_mm}|res={res_mm}"
        key = candidate_key(prepared.config, n, k=k, distinct_mm=distinct_mm) + f"|casts|{res_mm}"
        casts.append(cache.casts.get_or_create(key, lambda n=n, make=make, what=what: _through_store(preparer, prepared, n, what, make))[0])
    return pair_shares_batched(casts, base.fingertip, base.delta_mm, max_parts=max_parts, k=k)


def load_task(cache: EnvCache, cfg: DesignConfig, *, max_parts: int, k: int, distinct_mm: float,
              preparer: Preparer | None, pair_res_mm: float | None = None, solo_features: bool = False) -> LoadedTask:
    """The :class:`LoadedTask` of ``cfg`` (cached per task key, ``max_parts`` (the padding),
    ``k``, ``distinct_mm``, the pair method and ``solo_features``): the pipeline's stages 1-2 (:func:`gafd.pipeline.prepare` with ``preparer``), each
    part's top-``k`` distinct slots and the task's feature tables padded to ``max_parts``. With a
    preparer that has a disk store (:class:`gafd.prepared_store.PreparedStore`), the slots and
    their casts are read from it too.

    Args:
        pair_res_mm: None: exact pair shares (:func:`gafd.candidates.pair_shares`, v0); a spacing
            in mm: the batched lattice shares at that spacing (:func:`lattice_pairs`, v1).
        solo_features: also the one-part design figures of every slot (``TaskFeatures.solo_obs``, v2).

    Raises:
        ConfigError: the task has more than ``max_parts`` parts.
    """
    if len(cfg.parts) > max_parts:
        raise ConfigError(f"task {cfg.name!r} has {len(cfg.parts)} parts, more than this environment's max_parts={max_parts}")
    key = task_key(cfg) + f"|n={max_parts}|k={k}|d={distinct_mm}" + ("" if pair_res_mm is None else f"|lattice={pair_res_mm}") + ("|solo" if solo_features else "")
    hit = cache.tasks.get(key)
    if hit is not None:
        return hit
    preparer = preparer if preparer is not None else default_preparer()
    t0 = time.perf_counter()
    prepared = prepare(cfg, preparer=preparer)
    t1 = time.perf_counter()
    cands = [_candidates(cache, preparer, cfg, prepared, n, k, distinct_mm) for n in prepared.names]
    pairs = None
    if pair_res_mm is not None:
        pairs = lattice_pairs(cache, preparer, prepared, cands, max_parts=max_parts, k=k, distinct_mm=distinct_mm, res_mm=pair_res_mm)
    solo = None
    if solo_features:
        digest = _solo_code_digest()
        solo = [_solo(cache, preparer, cfg, prepared, n, c, k, distinct_mm, digest) for n, c in zip(prepared.names, cands)]
    features = task_features(prepared, cands, max_parts=max_parts, k=k, pairs=pairs, solo=solo)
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
