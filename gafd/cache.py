"""In-memory caches with an owner: one small LRU type and one file fingerprint.

Every cache in GAFD is an object that somebody owns and passes to whoever uses it (the
:class:`~gafd.pipeline.Preparer`, the environment's design cache, the collision-geometry memo);
no module keeps a cache in a module-level dict. Sizes are set and statistics read through the
object (:meth:`LRUCache.resize`, :meth:`LRUCache.stats`).
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

__all__ = ["CacheStats", "LRUCache", "file_fingerprint"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")

_MISSING = object()


@dataclass(frozen=True)
class CacheStats:
    """Counters of one :class:`LRUCache` since it was made (or last :meth:`LRUCache.clear`).

    Attributes:
        size: entries held now.
        maxsize: most entries held (the least recently used is evicted beyond it).
        hits: lookups that found their key.
        misses: lookups that did not.
        evictions: entries dropped to stay within ``maxsize``.
    """

    size: int
    maxsize: int
    hits: int
    misses: int
    evictions: int

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for reports and JSON)."""
        return {"size": self.size, "maxsize": self.maxsize, "hits": self.hits, "misses": self.misses, "evictions": self.evictions}


class LRUCache(Generic[K, V]):
    """A bounded mapping that evicts the least recently used entry; thread-safe.

    Args:
        maxsize: most entries kept (>= 0; 0 keeps nothing, every :meth:`get` misses).
        name: what the cache holds, for messages and stats.
    """

    def __init__(self, maxsize: int, *, name: str = "cache") -> None:
        if int(maxsize) < 0:
            raise ValueError(f"{name}: maxsize must be >= 0, got {maxsize}")
        self.name = name
        self._maxsize = int(maxsize)
        self._data: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.RLock()
        self._hits = self._misses = self._evictions = 0

    @property
    def maxsize(self) -> int:
        """Most entries kept."""
        return self._maxsize

    def resize(self, maxsize: int) -> None:
        """Change the bound; evicts the least recently used entries beyond it at once."""
        if int(maxsize) < 0:
            raise ValueError(f"{self.name}: maxsize must be >= 0, got {maxsize}")
        with self._lock:
            self._maxsize = int(maxsize)
            self._trim()

    def get(self, key: K, default: V | None = None) -> V | None:
        """The value stored under ``key`` (now the most recently used), else ``default``."""
        with self._lock:
            value = self._data.get(key, _MISSING)
            if value is _MISSING:
                self._misses += 1
                return default
            self._hits += 1
            self._data.move_to_end(key)
            return value  # type: ignore[return-value]

    def put(self, key: K, value: V) -> V:
        """Store ``value`` under ``key`` as the most recently used entry; returns ``value``."""
        with self._lock:
            self._data[key] = value
            self._data.move_to_end(key)
            self._trim()
        return value

    def get_or_create(self, key: K, make: Callable[[], V]) -> tuple[V, bool]:
        """``(value, hit)``: the cached value, or ``make()`` stored and returned (``hit`` False).

        ``make`` runs outside the lock, so two threads may both build a missing value; the last
        one stored wins (values of one key are interchangeable by contract).
        """
        with self._lock:
            value = self._data.get(key, _MISSING)
            if value is not _MISSING:
                self._hits += 1
                self._data.move_to_end(key)
                return value, True  # type: ignore[return-value]
            self._misses += 1
        return self.put(key, make()), False

    def pop(self, key: K, default: V | None = None) -> V | None:
        """Remove and return the entry under ``key`` (``default`` when absent)."""
        with self._lock:
            return self._data.pop(key, default)  # type: ignore[arg-type]

    def clear(self) -> None:
        """Forget every entry and reset the counters."""
        with self._lock:
            self._data.clear()
            self._hits = self._misses = self._evictions = 0

    def stats(self) -> CacheStats:
        """The counters now."""
        with self._lock:
            return CacheStats(len(self._data), self._maxsize, self._hits, self._misses, self._evictions)

    def keys(self) -> list[K]:
        """The keys, least recently used first (a copy)."""
        with self._lock:
            return list(self._data)

    def __contains__(self, key: object) -> bool:
        with self._lock:
            return key in self._data

    def __len__(self) -> int:
        with self._lock:
            return len(self._data)

    def __iter__(self) -> Iterator[K]:
        return iter(self.keys())

    def __repr__(self) -> str:
        s = self.stats()
        return f"LRUCache({self.name!r}, {s.size}/{s.maxsize}, hits={s.hits}, misses={s.misses})"

    def _trim(self) -> None:
        while len(self._data) > self._maxsize:
            self._data.popitem(last=False)
            self._evictions += 1


def file_fingerprint(path: str | os.PathLike[str]) -> str:
    """A key that changes when a file changes: ``"<resolved path>:<mtime_ns>:<size>"``.

    A missing or unreadable file gives ``"<resolved path>:0:0"`` (a cache keyed by it misses once
    the file appears, and the loader that runs next reports the missing file itself).
    """
    p = Path(path).expanduser()
    try:
        p = p.resolve()
    except (OSError, RuntimeError):
        pass
    try:
        st = p.stat()
    except OSError:
        return f"{p}:0:0"
    return f"{p}:{st.st_mtime_ns}:{st.st_size}"
