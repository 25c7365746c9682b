"""The one LRU type and the file fingerprint (gafd.cache)."""

from __future__ import annotations

import os
from collections import OrderedDict

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gafd.cache import LRUCache, file_fingerprint

_OPS = st.lists(st.tuples(st.sampled_from(["get", "put", "pop"]), st.integers(0, 6), st.integers()), max_size=60)


@settings(max_examples=150, deadline=None)
@given(maxsize=st.integers(0, 4), ops=_OPS)
def test_lru_matches_a_reference_model(maxsize: int, ops: list[tuple[str, int, int]]) -> None:
    cache: LRUCache[int, int] = LRUCache(maxsize, name="t")
    ref: OrderedDict[int, int] = OrderedDict()
    hits = misses = evictions = 0
    for op, k, v in ops:
        if op == "put":
            ref[k] = v
            ref.move_to_end(k)
            while len(ref) > maxsize:
                ref.popitem(last=False)
                evictions += 1
            assert cache.put(k, v) == v
        elif op == "get":
            if k in ref:
                hits += 1
                ref.move_to_end(k)
            else:
                misses += 1
            assert cache.get(k, -1) == ref.get(k, -1)
        else:
            assert cache.pop(k, -1) == ref.pop(k, -1)
        assert cache.keys() == list(ref)
    s = cache.stats()
    assert (s.size, s.maxsize, s.hits, s.misses, s.evictions) == (len(ref), maxsize, hits, misses, evictions)


def test_get_or_create_builds_once_and_counts() -> None:
    calls = []
    cache: LRUCache[str, int] = LRUCache(2)
    assert cache.get_or_create("a", lambda: calls.append(1) or 7) == (7, False)
    assert cache.get_or_create("a", lambda: calls.append(1) or 8) == (7, True)
    assert calls == [1]
    assert cache.stats().as_dict() == {"size": 1, "maxsize": 2, "hits": 1, "misses": 1, "evictions": 0}


def test_resize_evicts_and_clear_resets() -> None:
    cache: LRUCache[int, int] = LRUCache(3)
    for i in range(3):
        cache.put(i, i)
    cache.resize(1)
    assert cache.keys() == [2] and cache.stats().evictions == 2
    cache.clear()
    assert len(cache) == 0 and cache.stats().evictions == 0
    with pytest.raises(ValueError, match="maxsize"):
        LRUCache(-1)


def test_file_fingerprint_changes_with_the_file(tmp_path) -> None:
    f = tmp_path / "a.stl"
    assert file_fingerprint(f).endswith(":0:0")
    f.write_bytes(b"x")
    first = file_fingerprint(f)
    assert first.startswith(str(f.resolve())) and first.endswith(":1")
    f.write_bytes(b"xy")
    os.utime(f, ns=(1, 1))
    assert file_fingerprint(f) != first and file_fingerprint(f).endswith(":1:2")
