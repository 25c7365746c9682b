"""The disk cache's size limit (least recently used entries go first) and `gafd cache`."""

from __future__ import annotations

import os

import numpy as np
import pytest

from gafd.cli import main
from gafd.errors import ConfigError
from gafd.sim.diskcache import DEFAULT_MAX_MB, DiskCache, cache_dir, cache_limit_bytes


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE", str(tmp_path / "c"))
    monkeypatch.delenv("GAFD_CACHE_MAX_MB", raising=False)
    return DiskCache()


def _key(i: int) -> str:
    return f"part{i:064x}"


def _write(cache: DiskCache, i: int, t: float) -> int:
    """Entry i, last used at time t (s since the epoch); its size in bytes."""
    piece = np.random.default_rng(i).normal(size=(8, 3))
    p = cache.write(_key(i), [piece], {"i": i})
    assert p is not None
    os.utime(p, (t, t))
    return p.stat().st_size


def _names() -> set[str]:
    return {p.stem for p in cache_dir().glob("*.npz")}


def test_a_write_past_the_limit_keeps_the_newest_entries_within_it(cache, monkeypatch):
    size = max(_write(cache, i, 1000.0 + i) for i in range(6))  # 6 entries, entry 5 the newest
    monkeypatch.setenv("GAFD_CACHE_MAX_MB", str(3.5 * size / 2**20))  # room for 3
    _write(cache, 6, 2000.0)  # the seventh takes the folder past the limit
    assert _names() == {_key(i) for i in (4, 5, 6)}
    st = cache.stats()
    assert st.entries == 3 and st.bytes <= st.limit_bytes == cache_limit_bytes()


def test_a_read_counts_as_a_use(cache, monkeypatch):
    size = max(_write(cache, i, 1000.0 + i) for i in range(4))
    assert cache.read(_key(0)) is not None  # the oldest, now the most recently used
    monkeypatch.setenv("GAFD_CACHE_MAX_MB", str(2.5 * size / 2**20))
    assert cache.prune() == 2
    assert _names() == {_key(0), _key(3)}


def test_the_entry_just_written_stays_even_over_the_limit(cache, monkeypatch):
    _write(cache, 0, 1000.0)
    monkeypatch.setenv("GAFD_CACHE_MAX_MB", "0")
    _write(cache, 1, 2000.0)
    assert _names() == {_key(1)}


def test_only_entries_are_removed(cache):
    _write(cache, 0, 1000.0)
    other = cache_dir() / "notes.txt"
    other.write_text("mine")
    assert cache.prune(0) == 1 and other.read_text() == "mine"


@pytest.mark.parametrize("bad", ["abc", "-1", "inf", "nan"])
def test_a_bad_limit_is_refused_naming_the_variable(bad, monkeypatch):
    monkeypatch.setenv("GAFD_CACHE_MAX_MB", bad)
    with pytest.raises(ConfigError, match="GAFD_CACHE_MAX_MB"):
        cache_limit_bytes()
    assert main(["cache", "info"]) == 2


def test_gafd_cache_info_and_clear(cache, capsys):
    sizes = [_write(cache, i, 1000.0 + i) for i in range(3)]
    (cache_dir() / "keep.me").write_text("x")
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert f"path: {cache_dir()}" in out and "entries: 3" in out
    assert f"size: {sum(sizes) / 2**20:.1f} MB" in out and f"limit: {DEFAULT_MAX_MB:.1f} MB" in out
    assert main(["cache", "clear"]) == 2  # not without --yes
    err = capsys.readouterr().err.strip()
    assert "--yes" in err and "3 entries" in err and len(err.splitlines()) == 1
    assert len(_names()) == 3
    assert main(["cache", "clear", "--yes"]) == 0
    assert "removed 3 entries" in capsys.readouterr().out
    assert _names() == set() and (cache_dir() / "keep.me").exists()


def test_entries_get_the_users_normal_file_mode(cache):
    old = os.umask(0o022)
    try:
        piece = np.random.default_rng(0).normal(size=(8, 3))
        p = cache.write(_key(9), [piece], {})
    finally:
        os.umask(old)
    assert p is not None and (p.stat().st_mode & 0o777) == 0o644  # not mkstemp's 0600
    assert cache.read(_key(9)) is not None
