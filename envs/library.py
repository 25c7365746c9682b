"""The part library: a finite set of procedural parts per split, prepared once, and tasks of 2 to
6 of them drawn from it.

A *library* (``kind: library`` task-set file, ``configs/tasks/library_<split>.yaml``; or the name
``library:train`` / ``library:validation`` / ``library:test``) holds ``shapes_per_family`` parts of
every family in ``kinds``, each a shape drawn on its split's cells of the size grid
(:func:`gafd.shapes.sample_shape_params`; the splits share no primary size, so they share no part),
with a material and a stable pose drawn as :class:`~envs.tasks.ProceduralTaskSet` draws them.
Entry ``j`` is the same part in every process (drawn by ``default_rng([seed, split, 1, j])``) and
is named ``<kind>_<j>``, so a part prepared once for one task is the same prepared part in every
other task (the :class:`~gafd.pipeline.Preparer` key includes the name).

Task ``i`` (drawn by ``default_rng([seed, split, 2, i])``) is ``n`` distinct entries with ``n``
uniform in ``n_parts``. With 320 entries and 2-6 parts there are far more distinct tasks than any
training run draws (:meth:`LibraryTaskSet.n_distinct_tasks`).

``gafd library build`` (:func:`build_library`) prepares every entry into a
:class:`gafd.prepared_store.PreparedStore` (on disk, by content hash) with a progress bar;
:meth:`LibraryTaskSet.preparer` hands the environment a :class:`~gafd.pipeline.Preparer` backed by
that store, so a reset on a prepared task reads its parts instead of running the grasp stage.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from gafd import shapes
from gafd.design_config import DesignConfig, PartSpec
from gafd.errors import ConfigError
from gafd.pipeline import Preparer, grasp_params
from gafd.prepared_store import PreparedStore, module_digest
from envs.tasks import _SPLIT_ID, ProceduralSpec, ProceduralTaskSet

__all__ = ["LibraryEntry", "LibrarySpec", "LibraryTaskSet", "build_library"]


class LibrarySpec(ProceduralSpec):
    """A ``kind: library`` task-set file (the fields of ``kind: procedural`` plus the library's)."""

    kind: Literal["library"] = "library"  # type: ignore[assignment]
    name: str = "library"
    n_parts: tuple[int, int] = (2, 6)
    shapes_per_family: int = Field(default=40, ge=1, le=10_000, description="parts of every family in the library")
    store: str | None = Field(default=None, description="folder of the prepared-part store (default $GAFD_CACHE/prepared)")


class LibraryEntry:
    """One part of the library: a shape, a material and a pose, with its stable name."""

    __slots__ = ("index", "spec", "label")

    def __init__(self, index: int, spec: PartSpec, label: str) -> None:
        self.index = index
        self.spec = spec
        self.label = label

    def __repr__(self) -> str:
        return f"LibraryEntry({self.index}, {self.spec.name}: {self.label})"


class LibraryTaskSet(ProceduralTaskSet):
    """Tasks of ``n_parts`` distinct parts drawn from a finite, per-split part library.

    Args:
        spec: the library's description.
        max_parts: the environment's largest number of parts (tasks draw at most this many).
    """

    resample_infeasible = True

    def __init__(self, spec: LibrarySpec, max_parts: int | None = None) -> None:
        super().__init__(spec, max_parts=max_parts)
        self.spec: LibrarySpec = self.spec  # type: ignore[assignment]
        if spec.name == "library":
            self.name = f"library:{spec.split}"
        self.n_entries = len(spec.kinds) * spec.shapes_per_family
        if self.n_entries < self.spec.n_parts[1]:
            raise ConfigError(f"task set {self.name!r}: {self.n_entries} library parts cannot fill a task of {self.spec.n_parts[1]}")
        self._entries: dict[int, LibraryEntry] = {}
        #: where the drawn entries are kept (the library's store: drawing one builds the shape and
        #: its stable poses, ~20-30 ms)
        self.entry_store: PreparedStore | None = self.store()

    # ------------------------------------------------------------------ entries

    def entry(self, j: int) -> LibraryEntry:
        """Library part ``j`` (0 <= j < n_entries): family ``j % len(kinds)``; drawn once, memoised."""
        if not 0 <= j < self.n_entries:
            raise ConfigError(f"task set {self.name!r}: library entry {j} out of range (0..{self.n_entries - 1})")
        hit = self._entries.get(j)
        if hit is not None:
            return hit
        store = self.entry_store
        key = self._entry_store_key(j) if store is not None else None
        if store is not None:
            v = store.get_value(key)  # type: ignore[arg-type]
            if isinstance(v, dict) and set(v) == {"spec", "label"}:
                try:
                    e = LibraryEntry(j, PartSpec.model_validate_json(v["spec"]), str(v["label"]))
                except ValueError:
                    e = None
                if e is not None:
                    self._entries[j] = e
                    return e
        sp = self.spec
        rng = np.random.default_rng([sp.seed, _SPLIT_ID[sp.split], 1, j])
        _, spec, label = self.draw_part(rng, lambda kind: f"{kind}_{j}", kind=str(sp.kinds[j % len(sp.kinds)]))
        e = LibraryEntry(j, spec, label)
        self._entries[j] = e
        if store is not None:
            store.put_value(key, {"spec": spec.model_dump_json(), "label": e.label})  # type: ignore[arg-type]
        return e

    def _entry_store_key(self, j: int) -> str:
        """Store key of entry ``j``'s draw: the library's description (not its name or store), ``j``
        and the source of the code that draws it (shapes, stable poses, the fit rule)."""
        import envs.tasks
        from gafd import workpiece

        d = self.spec.model_dump(exclude={"name", "description", "store"})
        digests = "|".join(module_digest(m) for m in (shapes, workpiece, envs.tasks, sys.modules[__name__]))
        return hashlib.sha256(f"library-entry|{json.dumps(d, sort_keys=True)}|{j}|{digests}".encode()).hexdigest()

    def entries(self) -> list[LibraryEntry]:
        """Every library part, in index order."""
        return [self.entry(j) for j in range(self.n_entries)]

    def task_entries(self, index: int) -> list[int]:
        """The library indices of task ``index``'s parts, in the task's order."""
        i = self._check_index(index)
        sp = self.spec
        rng = np.random.default_rng([sp.seed, _SPLIT_ID[sp.split], 2, i])
        n = int(rng.integers(sp.n_parts[0], sp.n_parts[1] + 1))
        return [int(j) for j in rng.choice(self.n_entries, size=n, replace=False)]

    def n_distinct_tasks(self) -> int:
        """Number of distinct part sets the library offers (sum over n of C(entries, n))."""
        lo, hi = self.spec.n_parts
        return int(sum(math.comb(self.n_entries, n) for n in range(lo, hi + 1)))

    def task(self, index: int) -> DesignConfig:
        i = self._check_index(index)
        hit = self._cache.get(i)
        if hit is not None:
            return hit
        es = [self.entry(j) for j in self.task_entries(i)]
        cfg = DesignConfig(
            name=f"{self.name}/{i}", description="; ".join(e.label for e in es), gripper=self.spec.gripper,
            finger_material=self.spec.finger_material, parts=[e.spec for e in es], **self._stages,
        )
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[i] = cfg
        return cfg

    # ------------------------------------------------------------------ preparation

    def store(self) -> PreparedStore:
        """The library's prepared-part store."""
        return PreparedStore(self.spec.store)

    def preparer(self, *, ranking_cache_size: int = 1024) -> Preparer:
        """A :class:`Preparer` backed by :meth:`store` (hand it to the environment)."""
        return Preparer(mesh_cache_size=ranking_cache_size, ranking_cache_size=ranking_cache_size, store=self.store())

    def _entry_job(self, j: int) -> tuple[PartSpec, DesignConfig]:
        e = self.entry(j)
        cfg = DesignConfig(name=f"{self.name}/entry/{j}", gripper=self.spec.gripper, finger_material=self.spec.finger_material,
                           parts=[e.spec], **self._stages)
        return e.spec, cfg

    def entry_key(self, j: int, preparer: Preparer) -> str:
        """The prepared-part key of library part ``j`` (as the environment's preparer computes it)."""
        spec, cfg = self._entry_job(j)
        return preparer.part_key(spec, self._gripper, self._materials, cfg.finger_material, grasp_params(cfg, self._gripper))

    def prepared_count(self) -> int:
        """How many library parts the store holds now."""
        preparer, store = self.preparer(ranking_cache_size=0), self.store()
        return sum(1 for j in range(self.n_entries) if self.entry_key(j, preparer) in store)

    def prepare_entry(self, j: int, preparer: Preparer, features: dict[str, Any] | None = None) -> bool:
        """Stage 1-2 of library part ``j`` into ``preparer`` (and its store); True if it was stored already.

        ``features``: also store the part's environment features, as an env with these arguments
        reads them (``k``, ``distinct_mm``, ``pair_res_mm``: its slots, their own-fingertip figures
        and, for lattice pair shares, their casts), so a reset on any task of the library reads
        everything from disk.
        """
        spec, cfg = self._entry_job(j)
        was = preparer.store is not None and self.entry_key(j, preparer) in preparer.store
        if not was:
            preparer.prepare_part(spec, self._gripper, self._materials, cfg.finger_material, grasp_params(cfg, self._gripper))
        if features is not None:
            from envs.cache import EnvCache
            from envs.loading import load_task

            load_task(EnvCache(task_size=0, candidate_size=0), cfg, max_parts=1, preparer=preparer, **features)
        return was


def _prepare_chunk(args: tuple[dict[str, Any], list[int], dict[str, Any] | None]) -> list[tuple[int, bool, str | None]]:
    """Worker: prepare the library entries ``js`` (returns (j, was stored, error))."""
    data, js, features = args
    lib = LibraryTaskSet(LibrarySpec.model_validate(data))
    preparer = lib.preparer(ranking_cache_size=0)
    out: list[tuple[int, bool, str | None]] = []
    for j in js:
        try:
            out.append((j, lib.prepare_entry(j, preparer, features), None))
        except Exception as e:  # noqa: BLE001 - reported per entry, the build goes on
            out.append((j, False, f"{type(e).__name__}: {e}"))
    return out


def build_library(lib: LibraryTaskSet, *, jobs: int = 1, progress: Callable[[int, int], None] | None = None,
                  entries: Iterable[int] | None = None, features: dict[str, Any] | None = None,
                  ray: str | None = None) -> dict[str, Any]:
    """Prepare every library part (or ``entries``) into the library's store.

    Args:
        lib: the library.
        jobs: worker processes (1: in this process).
        progress: called with (done, total) after each part.
        ray: a Ray ADDRESS (``""``: a local Ray; see :mod:`gafd.parallel`): the parts are prepared
            as Ray tasks instead (``jobs`` 1); the store must then be at the same path on every node.
        entries: library indices to prepare (default all).
        features: also store each part's environment features for an env with these arguments
            (``k``, ``distinct_mm``, ``pair_res_mm``; see :meth:`LibraryTaskSet.prepare_entry`).

    Returns:
        ``{"entries", "prepared", "already", "failed": {index: error}, "seconds", "store"}``.
    """
    js = list(range(lib.n_entries)) if entries is None else [int(j) for j in entries]
    t0 = time.perf_counter()
    done = already = 0
    failed: dict[int, str] = {}
    data = lib.spec.model_dump()
    chunks = [(data, [j], features) for j in js]

    def account(rows: list[tuple[int, bool, str | None]]) -> None:
        nonlocal done, already
        for j, was, err in rows:
            done += 1
            already += int(was)
            if err is not None:
                failed[j] = err
            if progress is not None:
                progress(done, len(js))

    if ray is None and jobs <= 1:
        for c in chunks:
            account(_prepare_chunk(c))
    else:
        from gafd.parallel import run_tasks

        for _, rows in run_tasks(_prepare_chunk, [(c,) for c in chunks], jobs=jobs, ray=ray, mp_context="spawn"):
            account(rows)
    return {
        "entries": len(js), "prepared": len(js) - already - len(failed), "already": already,
        "failed": {str(k): v for k, v in sorted(failed.items())}, "seconds": time.perf_counter() - t0,
        "store": lib.store().info(),
    }


def library_spec_path(split: str) -> Path:
    """The shipped library file of a split."""
    from envs.tasks import TASKS_DIR

    return TASKS_DIR / f"library_{split}.yaml"
