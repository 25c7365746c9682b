"""The collision-geometry cache on disk: one ``<key>.npz`` per entry under :func:`cache_dir`.

Entries are keyed by a content hash of (vertices, faces, settings) (:func:`cache_key`, and
:func:`composite_key` / :func:`heightfield_key` for split fingers, parts and height fields) under
``$GAFD_CACHE`` (default ``~/.cache/gafd``) in the ``coacd`` sub-folder. Files are written
atomically (temp file in the same folder, then ``os.replace``) so that concurrent runs never read
a half-written entry. A damaged entry (truncated, bad CRC, not an npz, wrong arrays) reads as
absent and is recomputed and rewritten; a cache folder that cannot be written (a file in its
place, read-only) gives one warning and the run goes on without writing to it
(:class:`DiskCache`).

The folder is bounded: after a write, entries are removed least recently used first (a read
touches its entry) until the folder holds at most :func:`cache_limit_bytes`
(``$GAFD_CACHE_MAX_MB``, default :data:`DEFAULT_MAX_MB`). ``gafd cache info`` and
``gafd cache clear --yes`` show and empty it.

The file format and the keys are fixed by :data:`CACHE_VERSION`: changing either orphans every
entry already on disk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import re
import threading
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gafd.errors import ConfigError
from gafd.io import write_bytes_atomic
from gafd.sim.decomposition import DecompositionSettings

__all__ = [
    "CACHE_VERSION",
    "DEFAULT_MAX_MB",
    "CacheStats",
    "DiskCache",
    "cache_dir",
    "cache_limit_bytes",
    "cache_key",
    "composite_key",
    "heightfield_key",
    "read_entry",
    "settings_dict",
]

#: version of the keys and the file format (part of every key)
CACHE_VERSION = 2


def cache_dir() -> Path:
    """Folder of the decomposition cache: ``$GAFD_CACHE/coacd`` or ``~/.cache/gafd/coacd``."""
    root = os.environ.get("GAFD_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "gafd"
    return base / "coacd"


#: the size the cache folder is pruned to when ``$GAFD_CACHE_MAX_MB`` is not set, MB (2**20 bytes)
DEFAULT_MAX_MB = 2048.0
#: the file name of an entry (a key: an optional kind, then a SHA-256 hex digest)
_ENTRY_NAME = re.compile(r"^[a-z]*[0-9a-f]{64}\.npz$")


def cache_limit_bytes() -> int:
    """The most bytes of entries the cache folder keeps: ``$GAFD_CACHE_MAX_MB`` (a number of MB,
    2**20 bytes, >= 0; 0 keeps only the entry just written) or :data:`DEFAULT_MAX_MB`.

    Raises:
        ConfigError: ``$GAFD_CACHE_MAX_MB`` is not a finite number >= 0.
    """
    text = os.environ.get("GAFD_CACHE_MAX_MB", "").strip()
    if not text:
        return int(DEFAULT_MAX_MB * 2**20)
    try:
        mb = float(text)
    except ValueError:
        mb = float("nan")
    if not (mb >= 0 and mb != float("inf")):
        raise ConfigError(f"GAFD_CACHE_MAX_MB={text!r}: give the cache's size limit as a number of MB >= 0 (default {DEFAULT_MAX_MB:g})")
    return int(mb * 2**20)


@dataclasses.dataclass(frozen=True)
class CacheStats:
    """What the cache folder holds: ``path``, ``entries`` (files), ``bytes`` (their sizes) and
    ``limit_bytes`` (:func:`cache_limit_bytes`)."""

    path: Path
    entries: int
    bytes: int
    limit_bytes: int


def _entries(folder: Path) -> list[tuple[float, int, Path]]:
    """(last use: mtime, size, path) of every entry file in ``folder`` (none when it is absent)."""
    out: list[tuple[float, int, Path]] = []
    try:
        it = os.scandir(folder)
    except OSError:
        return out
    with it:
        for d in it:
            if not _ENTRY_NAME.match(d.name):
                continue
            try:
                st = d.stat(follow_symlinks=False)
            except OSError:  # removed meanwhile by another process
                continue
            out.append((st.st_mtime, st.st_size, Path(d.path)))
    return out


def settings_dict(settings: DecompositionSettings) -> dict[str, Any]:
    """``settings`` as the plain dict that keys and entries record (with the cache version)."""
    d = dataclasses.asdict(settings)
    d["_version"] = CACHE_VERSION
    return d


def cache_key(mesh: trimesh.Trimesh, settings: DecompositionSettings) -> str:
    """SHA-256 hex digest of the mesh's vertices (float64), faces (int64) and ``settings``."""
    h = _mesh_hash(hashlib.sha256(), mesh)
    h.update(json.dumps(settings_dict(settings), sort_keys=True).encode())
    return h.hexdigest()


def composite_key(kind: str, mesh: trimesh.Trimesh, params: dict[str, Any]) -> str:
    """Key of a composite result (``kind`` ``"finger"`` or ``"part"``): ``kind`` + SHA-256 hex."""
    h = _mesh_hash(hashlib.sha256(kind.encode()), mesh)
    h.update(json.dumps(params | {"_version": CACHE_VERSION}, sort_keys=True, default=str).encode())
    return kind + h.hexdigest()


def heightfield_key(mesh: trimesh.Trimesh, axis_sign: float, base: float, tolerance_mm: float) -> str:
    """Key of a height-field decomposition: ``"hf"`` + SHA-256 hex of the arrays and parameters."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps({"hf": [float(axis_sign), float(base), float(tolerance_mm)],
                         "_version": CACHE_VERSION}).encode())
    return "hf" + h.hexdigest()


def _mesh_hash(h, mesh: trimesh.Trimesh):
    """``h`` updated with the mesh's vertex and face arrays (float64 / int64) and their shapes."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    h.update(np.asarray(v.shape, dtype=np.int64).tobytes())
    h.update(v.tobytes())
    h.update(np.asarray(f.shape, dtype=np.int64).tobytes())
    h.update(f.tobytes())
    return h



#: what reading a damaged npz can raise: truncated or foreign files (BadZipFile, EOFError,
#: ValueError), a bad CRC (BadZipFile), a deflated member that does not inflate (zlib.error),
#: a missing array (KeyError), an unreadable path (OSError)
_READ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


def _save_atomic(path: Path, pieces: list[np.ndarray], meta: dict) -> None:
    """Write ``pieces`` to ``path`` (npz) atomically, with the user's file mode
    (:func:`gafd.io.write_bytes_atomic`: temp file in the same folder + os.replace)."""
    counts = np.asarray([len(p) for p in pieces], dtype=np.int64)
    verts = np.concatenate(pieces, axis=0) if pieces else np.zeros((0, 3))
    buf = io.BytesIO()
    np.savez(buf, counts=counts, vertices=verts, meta=np.asarray(json.dumps(meta)))
    write_bytes_atomic(path, buf.getvalue())


def read_entry(path: Path) -> tuple[list[np.ndarray], dict] | None:
    """The (pieces, meta) of a cache file, or ``None`` when it is absent or not a valid entry.

    Valid: an npz with ``counts`` (1-D integers, each >= 4: a convex piece has a volume),
    ``vertices`` (``(sum(counts), 3)`` finite floats, mm) and ``meta`` (a JSON object). Anything
    else (truncated, bad CRC, not an npz, wrong arrays, object arrays) reads as absent, so the
    caller recomputes the entry and rewrites it; a cache file is data and never runs as code.
    """
    try:
        # our own file object: numpy leaves the file open when the zip cannot be parsed
        with open(path, "rb") as fh:
            z = np.load(fh, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy array
                return None
            with z:
                counts = np.asarray(z["counts"])
                verts = np.asarray(z["vertices"])
                meta = json.loads(str(z["meta"][()]))
    except _READ_ERRORS:
        return None
    if (
        not isinstance(meta, dict)
        or counts.ndim != 1 or counts.dtype.kind not in "iu" or np.any(counts < 4)
        or verts.ndim != 2 or verts.shape[1] != 3 or verts.dtype.kind != "f"
        or int(counts.sum()) != len(verts) or not np.all(np.isfinite(verts))
    ):
        return None
    pieces = [p.astype(np.float64) for p in np.split(verts, np.cumsum(counts)[:-1])] if len(counts) else []
    return pieces, meta


class DiskCache:
    """The decomposition cache on disk: one ``<key>.npz`` per entry in :func:`cache_dir`.

    Reading never fails: a damaged entry reads as absent (:func:`read_entry`), so the caller
    recomputes it and :meth:`write` replaces it. A folder that cannot be written (a file in its
    place, read-only, full) gives one warning per folder and the run goes on without writing to
    it (entries already there are still read). The folder is looked up on every call
    (``$GAFD_CACHE`` may change between calls).

    Bounded: a read touches its entry (its mtime is its last use); a write that takes the folder
    past :func:`cache_limit_bytes` removes entries least recently used first until it fits
    (:meth:`prune`; the entry just written stays). The size is scanned on the first write to a
    folder, then counted up per write (other processes' writes are seen at the next prune).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._unwritable: set[str] = set()
        self._bytes: dict[str, int] = {}  # folder -> bytes of entries counted since its last scan

    def path(self, key: str) -> Path:
        """The file of entry ``key``."""
        return cache_dir() / f"{key}.npz"

    def read(self, key: str) -> tuple[list[np.ndarray], dict] | None:
        """(pieces, meta) of entry ``key``, or ``None`` when it is absent or damaged."""
        path = self.path(key)
        try:
            if not path.is_file():
                return None
        except OSError:
            return None
        entry = read_entry(path)
        if entry is not None:
            try:
                os.utime(path)  # its last use, for the pruning (atime is often not kept)
            except OSError:  # removed by another process, or a read-only folder
                pass
        return entry

    def write(self, key: str, pieces: list[np.ndarray], meta: dict) -> Path | None:
        """Write entry ``key`` atomically; its path, or ``None`` when the folder cannot be written."""
        path = self.path(key)
        folder = str(path.parent)
        with self._lock:
            if folder in self._unwritable:
                return None
        try:
            _save_atomic(path, pieces, meta)
        except OSError as e:
            with self._lock:
                first = folder not in self._unwritable
                self._unwritable.add(folder)
            if first:
                why = "it is not a folder" if path.parent.exists() and not path.parent.is_dir() else (e.strerror or str(e))
                warnings.warn(
                    f"the decomposition cache {folder} cannot be written ({why}); going on "
                    "without caching convex decompositions (set GAFD_CACHE to a writable folder)",
                    stacklevel=3,
                )
            return None
        self._after_write(path)
        return path

    def _after_write(self, path: Path) -> None:
        """Count the entry just written; prune the folder when it may be past the limit."""
        folder = str(path.parent)
        try:
            size = path.stat().st_size
        except OSError:
            return
        limit = cache_limit_bytes()
        with self._lock:
            if folder not in self._bytes:
                self._bytes[folder] = sum(s for _, s, _ in _entries(path.parent))
            else:
                self._bytes[folder] += size
            over = self._bytes[folder] > limit
        if over:
            self.prune(limit, keep=path)

    def prune(self, limit_bytes: int | None = None, *, keep: Path | None = None) -> int:
        """Remove entries, least recently used first, until the folder holds at most
        ``limit_bytes`` (default :func:`cache_limit_bytes`); ``keep`` is never removed.

        Returns:
            the number of entries removed.
        """
        limit = cache_limit_bytes() if limit_bytes is None else int(limit_bytes)
        folder = cache_dir()
        ents = sorted(_entries(folder), key=lambda e: (e[0], str(e[2])))
        total = sum(s for _, s, _ in ents)
        removed = 0
        for _, size, p in ents:
            if total <= limit:
                break
            if keep is not None and p == keep:
                continue
            try:
                p.unlink()
            except FileNotFoundError:  # another process pruned it first
                pass
            except OSError:
                continue
            total -= size
            removed += 1
        with self._lock:
            self._bytes[str(folder)] = total
        return removed

    def stats(self) -> CacheStats:
        """What the folder holds now (:class:`CacheStats`)."""
        ents = _entries(cache_dir())
        return CacheStats(cache_dir(), len(ents), sum(s for _, s, _ in ents), cache_limit_bytes())

    def clear(self) -> CacheStats:
        """Remove every entry (and no other file) from the folder; what was removed."""
        folder = cache_dir()
        n = b = 0
        for _, size, p in _entries(folder):
            try:
                p.unlink()
            except OSError:
                continue
            n, b = n + 1, b + size
        with self._lock:
            self._bytes.pop(str(folder), None)
        return CacheStats(folder, n, b, cache_limit_bytes())

    def forget_unwritable(self) -> None:
        """Try folders that could not be written again."""
        with self._lock:
            self._unwritable.clear()


