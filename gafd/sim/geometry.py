"""Collision geometry for the MuJoCo pick: convex pieces that keep cavities.

MuJoCo collides a mesh geom as its convex hull, so a finger with a conformal cavity loaded as one
mesh loses its cavity (the part would rest on the hull, ~cavity depth higher). This module turns a
mesh into a list of convex pieces that MuJoCo can collide exactly as pieces.

Designed fingers and parts (few pieces, fine only where the other body can reach):

* :func:`finger_geometry` cuts a finger by two planes (:func:`split_finger`): the ``front``
  region, on the part's side of a plane just behind the deepest point any part of the design
  reaches and below the parts' top, is a height field over the cut plane and is decomposed by
  :func:`heightfield_pieces` (0.4 mm); the ``back`` and ``top`` regions coarsely (1.5 mm, <= 8
  pieces; their hulls cannot leave their half-spaces, so they never fill a cavity);
* :func:`part_geometry`: a convex part is its hull, an extrusion (gear, rack, bracket) its exact
  :func:`prism_pieces`; anything else is cut by planes beside the fingers and decomposed by
  CoACD finely in the outer slabs, coarsely in between;
* :func:`merge_pieces` caps the number of pieces of any decomposition (``max_pieces``).

Whole meshes (:func:`collision_geometry`):

* a convex mesh (volume equal to its hull's volume within ``convex_rtol``, 1 % by default) is
  used as its own hull, one piece;
* anything else goes through an approximate convex decomposition (CoACD) with fast settings
  (:class:`DecompositionSettings`), cached on disk by a content hash of (vertices, faces,
  settings) under ``$GAFD_CACHE`` (default ``~/.cache/gafd``) in the ``coacd`` sub-folder; files
  are written atomically (temp file in the same folder, then ``os.replace``) so that concurrent
  runs never read a half-written cache entry. A damaged entry (truncated, bad CRC, not an npz,
  wrong arrays) reads as absent and is recomputed and rewritten; a cache folder that cannot be
  written (a file in its place, read-only) gives one warning and the run goes on without writing
  to it (:class:`DiskCache`).

CoACD normalises the mesh so that its largest bounding-box extent spans 2 units before it measures
concavity; its ``threshold`` is therefore a relative error. :class:`DecompositionSettings` takes an
absolute tolerance instead (``tolerance_mm``) and converts it per mesh:
``threshold = 2 * tolerance_mm / max_extent_mm`` (clipped to ``[min_threshold, max_threshold]``).
Measured on this machine (2 cores) for a 14 x 20 x 30 mm block with a 2 mm deep spherical cavity
(R = 20 mm), MCTS 20 iterations / 10 nodes / depth 2: threshold 0.3 keeps no cavity at all (one
piece, the hull); 0.05 -> 10 pieces, 0.75 mm error; 0.03 -> 18 pieces, 0.4 mm; 0.02 -> 28 pieces,
0.26 mm, ~1 s. The defaults (tolerance 0.4 mm -> threshold 0.027 for that block; MCTS 10
iterations / 5 nodes / depth 1) give 24 pieces in ~0.4 s for the 414-triangle block and 27-33
pieces in 0.5-1.2 s for a 4.7k-triangle one; a ball resting in the cavity sits 0.2-0.3 mm higher
than on the exact mesh (2 mm higher on the hull).

CoACD occasionally runs for minutes on an unlucky mesh (seen once in ~100 training episodes:
more than 4 minutes on one finger region) and a C call cannot be interrupted, so each run goes to a
helper process with a wall-clock limit, ``$GAFD_COACD_TIMEOUT_S`` (default 30 s; 0 runs CoACD in
this process, unbounded). On a timeout the helper is killed and the component is decomposed again
with a 3x coarser threshold, then, if that times out as well, replaced by its convex hull; each
fallback is warned about and counted in :data:`COACD_FALLBACKS`.

All lengths are millimetres (the library's unit); the scene builder converts to metres.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import threading
import time
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import ConfigError, WorkpieceError

__all__ = [
    "ConvexPieces",
    "DecompositionSettings",
    "DiskCache",
    "cache_dir",
    "cache_key",
    "collision_geometry",
    "convex_pieces_of_hull",
    "finger_geometry",
    "is_convex",
    "merge_pieces",
    "part_geometry",
    "prism_pieces",
    "read_entry",
    "split_finger",
]

_CACHE_VERSION = 2


@dataclass(frozen=True)
class DecompositionSettings:
    """Settings of the convex decomposition (CoACD) used for collision geometry.

    Attributes:
        tolerance_mm: allowed concavity error, mm; converted per mesh into CoACD's relative
            ``threshold = 2 * tolerance_mm / max_extent_mm``. Ignored when ``threshold`` is set.
        threshold: CoACD's relative concavity threshold; ``None`` (default) derives it from
            ``tolerance_mm``.
        min_threshold: lower clip of the derived threshold (smaller is slower: 0.015 -> ~3 s,
            0.01 -> ~25 s for a 400-triangle finger).
        max_threshold: upper clip of the derived threshold.
        preprocess_mode: CoACD's manifold pre-processing, ``"off"`` (fast; the mesh must be a
            closed volume), ``"on"`` or ``"auto"``.
        resolution: CoACD's sampling resolution for its Hausdorff concavity metric.
        mcts_iterations: Monte-Carlo tree search iterations per cut (CoACD default 150).
        mcts_nodes: MCTS child nodes per level (CoACD default 20).
        mcts_max_depth: MCTS depth (CoACD default 3).
        merge: whether CoACD merges pieces afterwards (slow; off).
        max_convex_hull: cap on the number of pieces (-1: no cap; only honoured with ``merge``).
        max_ch_vertex: cap on vertices per piece.
        seed: CoACD's random seed (same seed, same pieces).
        convex_rtol: a mesh whose volume is within this fraction of its hull's volume, and whose
            hull stays within ``tolerance_mm`` of it, is treated as convex and used as its hull,
            without decomposition (see :func:`is_convex`).
        rel_tolerance: if set, the tolerance is ``max(tolerance_mm, rel_tolerance * largest
            extent)`` (parts: a tolerance that scales with the part's size).
        max_pieces: cap on the number of pieces (``None``: none); above it, the pair of pieces
            whose merged hull adds the least volume is merged, repeatedly (:func:`merge_pieces`).
        prism: try the exact decomposition of an extrusion first (:func:`prism_pieces`).
    """

    tolerance_mm: float = 0.4
    threshold: float | None = None
    min_threshold: float = 0.015
    max_threshold: float = 0.3
    preprocess_mode: str = "off"
    resolution: int = 500
    mcts_iterations: int = 10
    mcts_nodes: int = 5
    mcts_max_depth: int = 1
    merge: bool = False
    max_convex_hull: int = -1
    max_ch_vertex: int = 64
    seed: int = 0
    convex_rtol: float = 0.01
    rel_tolerance: float | None = None
    max_pieces: int | None = 48
    prism: bool = True

    def __post_init__(self) -> None:
        if self.threshold is not None and not (0.0 < self.threshold <= 1.0):
            raise ConfigError(
                f"DecompositionSettings.threshold={self.threshold!r} must lie in (0, 1]; "
                "CoACD's useful range is 0.01-1 (smaller keeps more detail and is slower)."
            )
        if self.tolerance_mm <= 0.0:
            raise ConfigError(
                f"DecompositionSettings.tolerance_mm={self.tolerance_mm!r} must be > 0 mm."
            )
        if self.rel_tolerance is not None and not (0.0 < self.rel_tolerance < 1.0):
            raise ConfigError(
                f"DecompositionSettings.rel_tolerance={self.rel_tolerance!r} must lie in (0, 1) "
                "(a fraction of the mesh's largest extent), or be None."
            )
        if self.max_pieces is not None and self.max_pieces < 1:
            raise ConfigError(
                f"DecompositionSettings.max_pieces={self.max_pieces!r} must be >= 1 (or None: no cap)."
            )
        if self.preprocess_mode not in ("off", "on", "auto"):
            raise ConfigError(
                f"DecompositionSettings.preprocess_mode={self.preprocess_mode!r}: "
                "use 'off', 'on' or 'auto'."
            )

    def tolerance_for(self, mesh: trimesh.Trimesh) -> float:
        """Absolute tolerance for ``mesh``, mm: ``max(tolerance_mm, rel_tolerance * max extent)``."""
        if self.rel_tolerance is None:
            return float(self.tolerance_mm)
        return max(float(self.tolerance_mm), float(self.rel_tolerance) * float(np.max(mesh.extents)))

    def threshold_for(self, mesh: trimesh.Trimesh) -> float:
        """CoACD threshold for ``mesh`` (relative to its largest extent, see the module doc)."""
        if self.threshold is not None:
            return float(self.threshold)
        extent = float(np.max(mesh.extents))
        thr = 2.0 * self.tolerance_for(mesh) / max(extent, 1e-9)
        return float(np.clip(thr, self.min_threshold, self.max_threshold))


@dataclass
class ConvexPieces:
    """A mesh's collision geometry: convex pieces in the mesh's own frame, mm.

    Attributes:
        pieces: list of ``(V_i, 3)`` float64 vertex arrays, one per convex piece (each piece is
            the convex hull of its vertices).
        method: ``"hull"`` (mesh is convex, one piece) or ``"coacd"``.
        threshold: CoACD threshold used (``nan`` for ``"hull"``).
        build_time_s: wall time spent building (0 on an in-memory hit), s.
        cache_hit: whether the pieces came from the disk cache.
        key: content hash of (vertices, faces, settings).
        cache_file: the cache file (``None`` for hulls, which are not cached).
        regions: for a split finger (``method == "split"``), region name -> number of pieces.
    """

    pieces: list[np.ndarray]
    method: str
    threshold: float
    build_time_s: float
    cache_hit: bool
    key: str
    cache_file: Path | None = None
    regions: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def n_pieces(self) -> int:
        """Number of convex pieces."""
        return len(self.pieces)

    @property
    def n_vertices(self) -> int:
        """Total number of vertices over all pieces."""
        return int(sum(len(p) for p in self.pieces))

    def hull_meshes(self) -> list[trimesh.Trimesh]:
        """The pieces as closed convex trimesh meshes (mm)."""
        return [trimesh.Trimesh(vertices=p).convex_hull for p in self.pieces]


def cache_dir() -> Path:
    """Folder of the decomposition cache: ``$GAFD_CACHE/coacd`` or ``~/.cache/gafd/coacd``."""
    root = os.environ.get("GAFD_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "gafd"
    return base / "coacd"


def _settings_dict(settings: DecompositionSettings) -> dict:
    d = dataclasses.asdict(settings)
    d["_version"] = _CACHE_VERSION
    return d


def cache_key(mesh: trimesh.Trimesh, settings: DecompositionSettings) -> str:
    """SHA-256 hex digest of the mesh's vertices (float64), faces (int64) and ``settings``."""
    h = _mesh_hash(hashlib.sha256(), mesh)
    h.update(json.dumps(_settings_dict(settings), sort_keys=True).encode())
    return h.hexdigest()


def _mesh_hash(h, mesh: trimesh.Trimesh):
    """``h`` updated with the mesh's vertex and face arrays (float64 / int64) and their shapes."""
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    h.update(np.asarray(v.shape, dtype=np.int64).tobytes())
    h.update(v.tobytes())
    h.update(np.asarray(f.shape, dtype=np.int64).tobytes())
    h.update(f.tobytes())
    return h


def is_convex(mesh: trimesh.Trimesh, rtol: float = 0.01, tol_mm: float | None = 0.4) -> bool:
    """Whether ``mesh`` may collide as its convex hull.

    True when its volume is within ``rtol`` of its hull's volume AND either trimesh finds every
    edge convex (``mesh.is_convex``) or no point of the hull's surface lies farther than
    ``tol_mm`` from the mesh (checked on ~2000 evenly spread samples, deterministic). The second
    test catches small cavities on large meshes (a 2 mm deep cavity in a 100 mm finger changes
    the volume by < 1 %).

    Args:
        mesh: closed triangle mesh, mm.
        rtol: relative volume tolerance.
        tol_mm: largest allowed gap between hull and mesh, mm; ``None`` skips the sampling
            (then only trimesh's exact edge test can say True).
    """
    hull = mesh.convex_hull
    hull_volume = float(hull.volume)
    if hull_volume <= 0.0:
        return False
    if abs(hull_volume - abs(float(mesh.volume))) > rtol * hull_volume:
        return False
    if mesh.is_convex:
        return True
    if tol_mm is None:
        return False
    pts, _ = trimesh.sample.sample_surface_even(hull, 2000, seed=0)
    pts = np.concatenate([np.asarray(pts), hull.triangles_center, hull.vertices])
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
    return bool(np.max(dist) <= tol_mm)


def convex_pieces_of_hull(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    """One piece: the vertices of ``mesh``'s convex hull, ``[(V, 3)]``, mm."""
    return [np.asarray(mesh.convex_hull.vertices, dtype=np.float64).copy()]


_MEMO: dict[str, list[np.ndarray]] = {}
_MEMO_LOCK = threading.Lock()

#: what reading a damaged npz can raise: truncated or foreign files (BadZipFile, EOFError,
#: ValueError), a bad CRC (BadZipFile), a deflated member that does not inflate (zlib.error),
#: a missing array (KeyError), an unreadable path (OSError)
_READ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


def _save_atomic(path: Path, pieces: list[np.ndarray], meta: dict) -> None:
    """Write ``pieces`` to ``path`` (npz) atomically: temp file in the same folder + os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.asarray([len(p) for p in pieces], dtype=np.int64)
    verts = np.concatenate(pieces, axis=0) if pieces else np.zeros((0, 3))
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, counts=counts, vertices=verts, meta=np.asarray(json.dumps(meta)))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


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
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._unwritable: set[str] = set()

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
        return read_entry(path)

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
        return path

    def forget_unwritable(self) -> None:
        """Try folders that could not be written again."""
        with self._lock:
            self._unwritable.clear()


_DISK = DiskCache()


def _composite_key(kind: str, mesh: trimesh.Trimesh, params: dict) -> str:
    h = _mesh_hash(hashlib.sha256(kind.encode()), mesh)
    h.update(json.dumps(params | {"_version": _CACHE_VERSION}, sort_keys=True, default=str).encode())
    return kind + h.hexdigest()


def _composite_cached(key: str, build, use_cache: bool) -> ConvexPieces:
    """A composite result (split finger or part) from the memo / disk cache, else ``build()``."""
    t0 = time.perf_counter()
    path = _DISK.path(key)
    if use_cache:
        with _MEMO_LOCK:
            memo = _MEMO.get(key)
        if memo is not None:
            method, pieces, regions = memo
            return ConvexPieces([p.copy() for p in pieces], method, float("nan"),
                                time.perf_counter() - t0, True, key, path, dict(regions))
        entry = _DISK.read(key)
        if entry is not None and entry[0] and isinstance(entry[1].get("method"), str):
            pieces, meta = entry
            regions = meta.get("regions", {})
            regions = dict(regions) if isinstance(regions, dict) else {}
            with _MEMO_LOCK:
                _MEMO[key] = (meta["method"], pieces, regions)
            return ConvexPieces([p.copy() for p in pieces], meta["method"], float("nan"),
                                time.perf_counter() - t0, True, key, path, dict(regions))
    g = build()
    written = None
    if use_cache:
        written = _DISK.write(key, g.pieces, {"method": g.method, "regions": g.regions})
        with _MEMO_LOCK:
            _MEMO[key] = (g.method, [p.copy() for p in g.pieces], dict(g.regions))
    g.key, g.cache_file = key, written
    g.build_time_s = time.perf_counter() - t0
    return g


#: CoACD runs that hit the wall-clock limit: dicts (faces, threshold, what was used instead)
COACD_FALLBACKS: list[dict] = []
_HELPER = None
_HELPER_LOCK = threading.Lock()


def coacd_timeout_s() -> float:
    """Wall-clock limit of one CoACD run, s (``$GAFD_COACD_TIMEOUT_S``, default 30; 0: none)."""
    raw = os.environ.get("GAFD_COACD_TIMEOUT_S", "30")
    try:
        v = float(raw)
    except ValueError:
        raise ConfigError(f"GAFD_COACD_TIMEOUT_S must be a number of seconds, got {raw!r}") from None
    if not (v >= 0 and np.isfinite(v)):
        raise ConfigError(f"GAFD_COACD_TIMEOUT_S must be a finite number >= 0, got {raw!r}")
    return v


def _coacd_job(vertices: np.ndarray, faces: np.ndarray, kwargs: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """One CoACD run (in the helper process)."""
    import coacd

    coacd.set_log_level("error")
    out = coacd.run_coacd(coacd.Mesh(vertices, faces), **kwargs)
    return [(np.asarray(v, dtype=np.float64), np.asarray(f)) for v, f in out]


class _Helper:
    """A CoACD helper process (``_coacd_worker.py``) spoken to over pipes."""

    def __init__(self) -> None:
        import subprocess
        import sys

        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("_coacd_worker.py"))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")},
        )

    def run(self, payload: bytes, timeout: float):
        """The answer, or None when it did not come within ``timeout`` s."""
        import pickle
        import selectors
        import struct

        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(struct.pack("<Q", len(payload)) + payload)
        self.proc.stdin.flush()
        fd = self.proc.stdout.fileno()
        sel = selectors.DefaultSelector()
        sel.register(fd, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        buf = b""
        need = 8
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    return None
                chunk = os.read(fd, 1 << 20)
                if not chunk:
                    raise RuntimeError("the CoACD helper process died")
                buf += chunk
                if need == 8 and len(buf) >= 8:
                    need = 8 + struct.unpack("<Q", buf[:8])[0]
                if need > 8 and len(buf) >= need:
                    return pickle.loads(buf[8:need])
        finally:
            sel.close()

    def kill(self) -> None:
        try:
            self.proc.kill()
            self.proc.wait(timeout=5)
        except Exception:  # pragma: no cover
            pass
        for fh in (self.proc.stdin, self.proc.stdout):
            try:
                if fh is not None:
                    fh.close()
            except Exception:  # pragma: no cover
                pass


def _kill_helper() -> None:
    global _HELPER
    h, _HELPER = _HELPER, None
    if h is not None:
        h.kill()


def _coacd_bounded(vertices: np.ndarray, faces: np.ndarray, kwargs: dict, timeout: float):
    """CoACD with a wall-clock limit; None when it ran out of time (the helper is then killed)."""
    global _HELPER
    import pickle

    if timeout <= 0:
        return _coacd_job(vertices, faces, kwargs)
    payload = pickle.dumps((vertices, faces, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
    with _HELPER_LOCK:
        for attempt in range(2):
            if _HELPER is None or _HELPER.proc.poll() is not None:
                if _HELPER is None:
                    import atexit

                    atexit.register(_kill_helper)
                _HELPER = _Helper()
            try:
                ans = _HELPER.run(payload, timeout)
            except (RuntimeError, BrokenPipeError, OSError):  # the helper died: start a new one, once
                _kill_helper()
                if attempt:
                    raise
                continue
            if ans is None:
                _kill_helper()
                return None
            status, value = ans
            if status != "ok":
                raise RuntimeError(f"CoACD failed: {value}")
            return value
    return None  # pragma: no cover


def _run_coacd(mesh: trimesh.Trimesh, settings: DecompositionSettings, threshold: float):
    timeout = coacd_timeout_s()
    preprocess = settings.preprocess_mode
    if not mesh.is_volume and preprocess == "off":
        warnings.warn(
            "collision_geometry: the mesh is not a closed volume; running CoACD with "
            "preprocess_mode='on' (manifold remeshing) instead of 'off'.",
            stacklevel=3,
        )
        preprocess = "on"
    comps = mesh.split(only_watertight=False) if preprocess == "off" else [mesh]
    if len(comps) == 0:
        comps = [mesh]
    parts = []
    for comp in comps:  # one run per connected component (CoACD can blow up on several)
        if is_convex(comp, settings.convex_rtol, settings.tolerance_for(comp)):
            parts.append((np.asarray(comp.convex_hull.vertices), None))
            continue
        kw = dict(
            threshold=threshold, max_convex_hull=settings.max_convex_hull, preprocess_mode=preprocess,
            resolution=settings.resolution, mcts_nodes=settings.mcts_nodes, mcts_iterations=settings.mcts_iterations,
            mcts_max_depth=settings.mcts_max_depth, merge=settings.merge, max_ch_vertex=settings.max_ch_vertex,
            seed=settings.seed,
        )
        v, f = np.asarray(comp.vertices, dtype=np.float64), np.asarray(comp.faces, dtype=np.int64)
        got = _coacd_bounded(v, f, kw, timeout)
        used = f"coacd threshold {threshold:.4f}"
        if got is None:
            coarse = min(3.0 * threshold, 1.0)
            got = _coacd_bounded(v, f, {**kw, "threshold": coarse}, timeout)
            used = f"coacd threshold {coarse:.4f} (3x coarser)"
            if got is None:
                got = [(np.asarray(comp.convex_hull.vertices), None)]
                used = "the component's convex hull"
            COACD_FALLBACKS.append({"faces": int(len(f)), "threshold": float(threshold), "used": used, "timeout_s": timeout})
            warnings.warn(
                f"collision_geometry: CoACD ran past {timeout:g} s (GAFD_COACD_TIMEOUT_S) on a {len(f)}-face component "
                f"at threshold {threshold:.4f}; used {used} instead", stacklevel=3)
        parts.extend(got)
    pieces = []
    for v, _f in parts:
        v = np.asarray(v, dtype=np.float64)
        if len(v) < 4:
            continue
        # drop degenerate (flat) pieces: MuJoCo rejects meshes of ~zero volume
        ext = v.max(axis=0) - v.min(axis=0)
        if np.min(ext) < 1e-6 * max(np.max(ext), 1e-12):
            continue
        pieces.append(v)
    return pieces


def _hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull of (n, 3) points (0 when degenerate)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull, QhullError

    try:
        return np.asarray(points[ConvexHull(points).vertices], dtype=np.float64)
    except (QhullError, ValueError):
        return np.asarray(points, dtype=np.float64)


def merge_pieces(pieces: list[np.ndarray], max_pieces: int) -> list[np.ndarray]:
    """Cap the number of convex pieces by merging neighbours (greedy, deterministic).

    While there are more than ``max_pieces`` pieces, the pair of pieces whose axis-aligned boxes
    touch (or, failing that, any pair) and whose merged convex hull adds the least volume over
    the two pieces' own hulls is replaced by that hull. Merging fills the space between the two
    pieces, so it costs fidelity where it adds volume: it is a safety cap, not the way to get few
    pieces (set the tolerance instead).

    Args:
        pieces: list of (V_i, 3) vertex arrays, mm.
        max_pieces: largest number of pieces to return (>= 1).

    Returns:
        The merged list (the input order of the untouched pieces kept; merged pieces replace
        the lower index of the pair).
    """
    pieces = [np.asarray(p, dtype=np.float64) for p in pieces]
    if len(pieces) <= max_pieces:
        return pieces
    vols = [_hull_volume(p) for p in pieces]
    lo = np.array([p.min(axis=0) for p in pieces])
    hi = np.array([p.max(axis=0) for p in pieces])
    scale = float(np.max(hi.max(axis=0) - lo.min(axis=0)))
    gap = 1e-3 * scale
    alive = list(range(len(pieces)))
    cost: dict[tuple[int, int], float] = {}

    def touch(i: int, j: int) -> bool:
        return bool(np.all(lo[i] <= hi[j] + gap) and np.all(lo[j] <= hi[i] + gap))

    def pair_cost(i: int, j: int) -> float:
        return _hull_volume(np.concatenate([pieces[i], pieces[j]])) - vols[i] - vols[j]

    for a in range(len(alive)):
        for b in range(a + 1, len(alive)):
            i, j = alive[a], alive[b]
            if touch(i, j):
                cost[(i, j)] = pair_cost(i, j)
    while len(alive) > max_pieces:
        if not cost:  # nothing touches: merge the closest pair of centres
            c = {i: 0.5 * (lo[i] + hi[i]) for i in alive}
            best = min(((i, j) for a, i in enumerate(alive) for j in alive[a + 1:]),
                       key=lambda ij: (float(np.linalg.norm(c[ij[0]] - c[ij[1]])), ij))
        else:
            best = min(cost, key=lambda ij: (cost[ij], ij))
        i, j = best
        merged = _hull_vertices(np.concatenate([pieces[i], pieces[j]]))
        pieces[i] = merged
        vols[i] = _hull_volume(merged)
        lo[i], hi[i] = merged.min(axis=0), merged.max(axis=0)
        alive.remove(j)
        cost = {k: v for k, v in cost.items() if i not in k and j not in k}
        for k in alive:
            if k != i and touch(i, k):
                cost[(min(i, k), max(i, k))] = pair_cost(min(i, k), max(i, k))
    return [pieces[i] for i in alive]


def _area2(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull, QhullError

    try:
        return float(ConvexHull(points).volume)
    except (QhullError, ValueError):
        return 0.0


def prism_pieces(mesh: trimesh.Trimesh, *, angle_tol: float = 1e-4, max_candidates: int = 8) -> list[np.ndarray] | None:
    """Exact convex decomposition of an extrusion (a prism over any polygon, holes allowed).

    A mesh is an extrusion along a unit axis ``a`` when every face normal is parallel to ``a``
    (the two caps) or perpendicular to it (the walls) and every vertex lies on one of the two cap
    planes. Candidate axes are the normals of the largest faces. The top cap's triangles are
    merged greedily into convex polygons (two neighbouring polygons are merged when the convex
    hull of their union has their summed area, i.e. the union is convex; longest shared edges
    first, in the manner of Hertel-Mehlhorn); each polygon extruded between the caps is one
    piece. The pieces tile the solid exactly: gear teeth, slots and bores are kept.

    Returns:
        The pieces ((V_i, 3) vertex arrays, mm), or ``None`` when the mesh is not an extrusion
        (or the pieces' volume does not match the mesh's within 0.1 %).
    """
    n = np.asarray(mesh.face_normals, dtype=float)
    areas = np.asarray(mesh.area_faces, dtype=float)
    V = np.asarray(mesh.vertices, dtype=float)
    ext = float(np.max(mesh.extents))
    if len(n) < 8 or ext <= 0:
        return None
    cands: list[np.ndarray] = []
    for i in np.argsort(-areas, kind="stable"):
        a = n[i]
        if not np.all(np.isfinite(a)) or abs(np.linalg.norm(a) - 1.0) > 1e-3:
            continue
        if any(abs(float(a @ c)) > 1.0 - angle_tol for c in cands):
            continue
        cands.append(a)
        if len(cands) >= max_candidates:
            break
    for a in cands:
        d = n @ a
        cap = np.abs(d) > 1.0 - angle_tol
        if not np.all(cap | (np.abs(d) < angle_tol)):
            continue
        h = V @ a
        h0, h1 = float(h.min()), float(h.max())
        tol = 1e-4 * ext
        if h1 - h0 <= tol or not np.all((np.abs(h - h0) < tol) | (np.abs(h - h1) < tol)):
            continue
        top = np.nonzero(cap & (d > 0))[0]
        if len(top) == 0:
            continue
        # a basis of the cap plane
        e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(a, e1)
        tri = mesh.faces[top]
        uv = np.stack([V @ e1, V @ e2], axis=1)
        # shared vertices by rounded position (STL files repeat vertices)
        key = np.round(uv[tri.ravel()] / (1e-6 * ext)).astype(np.int64)
        _, vid = np.unique(key, axis=0, return_inverse=True)
        vid = vid.reshape(-1, 3)
        pts = uv[tri.ravel()].reshape(-1, 3, 2)
        d1, d2 = pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]
        tri_area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        keep = tri_area > 1e-12 * ext * ext
        edges: dict[tuple[int, int], list[int]] = {}
        for t in np.nonzero(keep)[0]:
            for k in range(3):
                e = (int(vid[t, k]), int(vid[t, (k + 1) % 3]))
                edges.setdefault((min(e), max(e)), []).append(int(t))
        vuv = np.zeros((int(vid.max()) + 1, 2))
        vuv[vid.ravel()] = pts.reshape(-1, 2)
        pairs = []
        for (p, q), ts in edges.items():
            if len(ts) == 2:
                L = float(np.linalg.norm(vuv[p] - vuv[q]))
                pairs.append((-L, p, q, ts[0], ts[1]))
        pairs.sort()
        parent = {int(t): int(t) for t in np.nonzero(keep)[0]}
        poly_pts = {t: pts[t] for t in parent}
        poly_area = {t: float(tri_area[t]) for t in parent}

        def find(t: int) -> int:
            while parent[t] != t:
                parent[t] = parent[parent[t]]
                t = parent[t]
            return t

        changed = True
        while changed:
            changed = False
            for _, _, _, t1, t2 in pairs:
                r1, r2 = find(t1), find(t2)
                if r1 == r2:
                    continue
                union = np.concatenate([poly_pts[r1], poly_pts[r2]])
                A = poly_area[r1] + poly_area[r2]
                if _area2(union) <= A * (1.0 + 1e-9) + 1e-12 * ext * ext:
                    r, o = min(r1, r2), max(r1, r2)
                    parent[o] = r
                    poly_pts[r] = union
                    poly_area[r] = A
                    del poly_pts[o], poly_area[o]
                    changed = True
        pieces = []
        for r in sorted(poly_pts):
            q = np.unique(np.round(poly_pts[r], 12), axis=0)
            base = q[:, :1] * e1 + q[:, 1:2] * e2
            pieces.append(np.concatenate([base + h0 * a, base + h1 * a]))
        vol = sum(poly_area.values()) * (h1 - h0)
        if abs(vol - abs(float(mesh.volume))) > 1e-3 * abs(float(mesh.volume)):
            continue
        return pieces
    return None


def collision_geometry(
    mesh: trimesh.Trimesh,
    settings: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
    force_decompose: bool = False,
) -> ConvexPieces:
    """Convex pieces of ``mesh`` (mm, the mesh's frame) that keep its cavities.

    In order: a convex mesh gives its hull (``method == "hull"``); an extrusion its exact
    decomposition (``"prism"``, :func:`prism_pieces`, when ``settings.prism``); anything else
    a CoACD decomposition (``"coacd"``). Pieces beyond ``settings.max_pieces`` are merged
    (:func:`merge_pieces`). Every result is memoised in-process by content hash; CoACD results
    are also written to the disk cache (hulls and prisms cost milliseconds).

    Args:
        mesh: a closed triangle mesh, mm.
        settings: decomposition settings (defaults: :class:`DecompositionSettings`).
        use_cache: read/write the disk cache (``cache_dir()``) and the in-process memo.
        force_decompose: decompose (prism or CoACD) even when the mesh is convex.

    Returns:
        :class:`ConvexPieces`.

    Raises:
        WorkpieceError: the mesh is empty or has no volume.
    """
    settings = settings or DecompositionSettings()
    if len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise WorkpieceError(
            "collision_geometry: the mesh is empty (no faces); pass a closed triangle mesh in mm."
        )
    t0 = time.perf_counter()
    key = cache_key(mesh, settings) + ("f" if force_decompose else "")
    threshold = settings.threshold_for(mesh)
    path = _DISK.path(key)
    if use_cache:
        with _MEMO_LOCK:
            memo = _MEMO.get(key)
        if memo is not None:
            method, pieces = memo
            return ConvexPieces(
                [p.copy() for p in pieces], method,
                threshold if method == "coacd" else float("nan"),
                time.perf_counter() - t0, True, key, path if method == "coacd" else None,
            )
        entry = _DISK.read(key)  # only non-convex, non-prism meshes are written to disk
        if entry is not None and entry[0]:
            loaded = entry[0]
            with _MEMO_LOCK:
                _MEMO[key] = ("coacd", loaded)
            return ConvexPieces(
                [p.copy() for p in loaded], "coacd", threshold,
                time.perf_counter() - t0, True, key, path,
            )

    def _memo(method: str, pieces: list[np.ndarray]) -> None:
        if use_cache:
            with _MEMO_LOCK:
                _MEMO[key] = (method, [p.copy() for p in pieces])

    if not force_decompose and is_convex(mesh, settings.convex_rtol, settings.tolerance_for(mesh)):
        pieces = convex_pieces_of_hull(mesh)
        _memo("hull", pieces)
        return ConvexPieces(pieces, "hull", float("nan"), time.perf_counter() - t0, False, key)
    if settings.prism:
        pieces = prism_pieces(mesh)
        if pieces is not None:
            if settings.max_pieces is not None:
                pieces = merge_pieces(pieces, settings.max_pieces)
            _memo("prism", pieces)
            return ConvexPieces(pieces, "prism", float("nan"), time.perf_counter() - t0, False, key)
    pieces = _run_coacd(mesh, settings, threshold)
    if not pieces:
        raise WorkpieceError(
            "collision_geometry: CoACD returned no usable convex piece; check that the mesh is "
            "a closed volume in mm (trimesh: mesh.is_volume)."
        )
    n_coacd = len(pieces)
    if settings.max_pieces is not None:
        pieces = merge_pieces(pieces, settings.max_pieces)
    written = None
    if use_cache:
        written = _DISK.write(key, pieces, {"threshold": threshold, "coacd_pieces": n_coacd,
                                            "settings": _settings_dict(settings)})
        _memo("coacd", pieces)
    return ConvexPieces(pieces, "coacd", threshold, time.perf_counter() - t0, False, key, written)


def heightfield_pieces(
    mesh: trimesh.Trimesh,
    axis_sign: float,
    base: float,
    tolerance_mm: float,
    *,
    min_patch_mm: float = 1.0,
) -> list[np.ndarray] | None:
    """Convex pieces of a height-field solid over the plane ``x = base`` (exact up to a tolerance).

    The solid must be ``{p: base <= s x_p <= s x_top(y, z)}`` with ``s = axis_sign`` (+1: it rises
    toward +x, the left finger's part side; -1: toward -x): every face that faces ``-s x`` lies
    on the base plane, and the prisms under the faces that face ``+s x`` add up to its volume
    (else ``None``: not a height field). A fingertip cut at a plane behind its deepest imprint is
    one. Its (y, z) footprint is split recursively into rectangles; the piece of a rectangle is
    the convex hull of its top faces (assigned by centroid) and their projections on the base.
    A rectangle is split again while that hull lies more than ``tolerance_mm`` outside the solid
    anywhere over its footprint (checked at the surface vertices: the height of the hull above
    the surface, or beside a cliff of the surface the distance to the solid, from ~0.1 mm
    surface samples) and it is larger than ``min_patch_mm``. Each split is taken, among cuts at
    1/4, 1/2, 3/4 of either side and along the surface's cliffs (steep faces), where the two
    halves' hulls waste the least volume. A spherical imprint of radius R needs patches of
    about ``sqrt(8 R tolerance)`` (a 2 mm ball cavity, R = 20 mm: ~9 pieces at 0.4 mm); the
    case-study fingertips (ball cavity plus rack-tooth slots) take 5-37 pieces, in ~0.2-1 s.

    Returns:
        List of (V_i, 3) vertex arrays (hull vertices, mm), or ``None``.
    """
    from scipy.spatial import ConvexHull, QhullError

    V = np.asarray(mesh.vertices, dtype=float)
    Fc = np.asarray(mesh.faces)
    nx = np.asarray(mesh.face_normals, dtype=float)[:, 0] * axis_sign
    h_all = axis_sign * V[:, 0]
    scale = float(np.max(mesh.extents))
    eps = 1e-6 * max(scale, 1.0)
    down = nx < -1e-6
    if np.any(down) and np.max(np.abs(h_all[Fc[down]] - axis_sign * base)) > 1e-4 * max(scale, 1.0):
        return None
    up = np.nonzero(nx > 1e-6)[0]
    if len(up) == 0:
        return None
    tri = V[Fc[up]]  # (m, 3, 3)
    h = axis_sign * tri[:, :, 0]  # (m, 3)
    hb = axis_sign * base
    yz = tri[:, :, 1:]
    e1, e2 = yz[:, 1] - yz[:, 0], yz[:, 2] - yz[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    vol = float(np.sum(area * (h.mean(axis=1) - hb)))
    if abs(vol - abs(float(mesh.volume))) > 5e-3 * abs(float(mesh.volume)):
        return None
    cen = yz.mean(axis=1)
    # surface vertices to check (unique), in (h, y, z)
    sv = np.unique(np.concatenate([h.reshape(-1, 1), yz.reshape(-1, 2)], axis=1).round(9), axis=0)

    pieces: list[np.ndarray] = []
    _tree: list = []

    def tree():
        """KD-tree of points sampled on the surface (~0.1 mm apart), built on first use."""
        if not _tree:
            from scipy.spatial import cKDTree

            n = int(min(200_000, max(1000, float(mesh.area) / 0.01)))
            pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
            _tree.append(cKDTree(np.concatenate([np.asarray(pts), V])))
        return _tree[0]

    def piece_of(idx: np.ndarray):
        top = np.concatenate([h[idx].reshape(-1, 1), yz[idx].reshape(-1, 2)], axis=1)
        bot = top.copy()
        bot[:, 0] = hb
        pts = np.unique(np.concatenate([top, bot]).round(9), axis=0)
        try:
            hull = ConvexHull(pts)
        except (QhullError, ValueError):
            return None, 0.0
        P = pts[hull.vertices]
        eq = hull.equations  # (a_h, a_y, a_z, e): inside when <= 0
        upper = eq[eq[:, 0] > 1e-9]
        lo, hi = pts[:, 1:].min(axis=0), pts[:, 1:].max(axis=0)
        m = np.all((sv[:, 1:] >= lo - eps) & (sv[:, 1:] <= hi + eps), axis=1)
        q = sv[m]
        if len(q) == 0 or len(upper) == 0:
            return P, 0.0
        # points inside the footprint: the hull's vertical extent at (y, z) is non-empty
        lower = eq[eq[:, 0] < -1e-9]
        side = eq[np.abs(eq[:, 0]) <= 1e-9]
        inside = np.ones(len(q), dtype=bool)
        if len(side):
            inside &= np.all(q[:, 1:] @ side[:, 1:3].T + side[:, 3] <= eps, axis=1)
        top_h = np.min(-(q[:, 1:] @ upper[:, 1:3].T + upper[:, 3]) / upper[:, 0], axis=1)
        if len(lower):
            bot_h = np.max(-(q[:, 1:] @ lower[:, 1:3].T + lower[:, 3]) / lower[:, 0], axis=1)
            inside &= bot_h <= top_h + eps
        gap = (top_h - q[:, 0])[inside]
        if not len(gap):
            return P, 0.0
        far = gap > tolerance_mm
        if np.any(far):  # beside a cliff the hull may be close to the solid sideways
            qi = q[inside][far]
            pts3 = np.column_stack([axis_sign * top_h[inside][far], qi[:, 1], qi[:, 2]])
            dist, _ = tree().query(pts3)
            gap[far] = np.minimum(gap[far], dist)
        return P, float(gap.max())

    prism_vol = area * (h.mean(axis=1) - hb)
    steep = nx[up] < 0.5  # faces of a cliff (more than 60 deg from the surface's axis)

    def excess(idx: np.ndarray) -> float:
        top = np.concatenate([h[idx].reshape(-1, 1), yz[idx].reshape(-1, 2)], axis=1)
        bot = top.copy()
        bot[:, 0] = hb
        try:
            return float(ConvexHull(np.concatenate([top, bot])).volume) - float(prism_vol[idx].sum())
        except (QhullError, ValueError):
            return 0.0

    def rec(idx: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        P, err = piece_of(idx)
        size = hi - lo
        if P is None:
            return
        if err <= tolerance_mm or len(idx) <= 1 or np.max(size) <= min_patch_mm:
            pieces.append(P)
            return
        # split where the two halves' hulls waste the least volume (cliffs of an imprint
        # are found this way), among a few cuts along y and z
        best = None
        st = idx[steep[idx]]
        for k in (0, 1):
            if size[k] <= min_patch_mm:
                continue
            cuts = list(lo[k] + np.array([0.25, 0.5, 0.75]) * size[k])
            if len(st):  # cliffs of the surface: cut along them
                c = np.unique(np.round(cen[st, k], 3))
                c = c[(c > lo[k] + 0.05 * size[k]) & (c < hi[k] - 0.05 * size[k])]
                if len(c) > 12:
                    c = c[np.linspace(0, len(c) - 1, 12).astype(int)]
                cuts.extend(c.tolist())
            for cut in cuts:
                a, b = idx[cen[idx, k] < cut], idx[cen[idx, k] >= cut]
                if len(a) == 0 or len(b) == 0:
                    continue
                cost = excess(a) + excess(b)
                if best is None or cost < best[0] - 1e-12:
                    best = (cost, k, cut, a, b)
        if best is None:
            pieces.append(P)
            return
        _, k, cut, a, b = best
        hi1, lo2 = hi.copy(), lo.copy()
        hi1[k] = cut
        lo2[k] = cut
        rec(a, lo, hi1)
        rec(b, lo2, hi)

    all_idx = np.arange(len(up))
    rec(all_idx, cen.min(axis=0), cen.max(axis=0))
    return [np.column_stack([axis_sign * P[:, 0], P[:, 1], P[:, 2]]) for P in pieces]


def split_finger(
    mesh: trimesh.Trimesh, jaw: int, contact_x_mm: float, top_z_mm: float | None
) -> dict[str, trimesh.Trimesh]:
    """Cut a finger into its contact region and the rest, by two planes (exact, manifold3d).

    Regions (empty ones are left out):

    * ``"top"``: ``z > top_z_mm`` (mounting plate, upper body); skipped when ``top_z_mm`` is None;
    * ``"front"``: ``z < top_z_mm`` and on the part's side of ``x = contact_x_mm`` (left finger,
      ``jaw = -1``: ``x > contact_x_mm``; right finger: ``x < contact_x_mm``): the fingertip
      surface and whatever else a part can reach;
    * ``"back"``: ``z < top_z_mm`` behind that plane.

    Each region lies in a convex slab of space (an intersection of half-spaces), so the convex
    hull of any of its pieces stays in that slab: a coarse decomposition of ``top`` or ``back``
    can never fill a cavity of ``front``.
    """
    from gafd.body import manifold_to_trimesh, trimesh_to_manifold

    m = trimesh_to_manifold(mesh)
    out: dict[str, trimesh.Trimesh] = {}
    if top_z_mm is not None:
        above, m = m.split_by_plane((0.0, 0.0, 1.0), float(top_z_mm))
        if not above.is_empty():
            out["top"] = manifold_to_trimesh(above)
    s = -1.0 if jaw > 0 else 1.0  # normal pointing from the finger toward the part
    front, back = m.split_by_plane((s, 0.0, 0.0), s * float(contact_x_mm))
    if not front.is_empty():
        out["front"] = manifold_to_trimesh(front)
    if not back.is_empty():
        out["back"] = manifold_to_trimesh(back)
    return out


def _heightfield_cached(
    mesh: trimesh.Trimesh, axis_sign: float, base: float, tolerance_mm: float, use_cache: bool
) -> tuple[list[np.ndarray] | None, bool, str]:
    """:func:`heightfield_pieces` through the memo and the disk cache: (pieces, hit, key)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps({"hf": [float(axis_sign), float(base), float(tolerance_mm)],
                         "_version": _CACHE_VERSION}).encode())
    key = "hf" + h.hexdigest()
    if use_cache:
        with _MEMO_LOCK:
            memo = _MEMO.get(key)
        if memo is not None:
            return [p.copy() for p in memo[1]] if memo[1] is not None else None, True, key
        entry = _DISK.read(key)
        if entry is not None and isinstance(entry[1].get("heightfield"), bool):
            loaded = entry[0]
            with _MEMO_LOCK:
                _MEMO[key] = ("heightfield", loaded or None)
            return ([p.copy() for p in loaded] or None), True, key
    pieces = heightfield_pieces(mesh, axis_sign, base, tolerance_mm)
    if use_cache:
        # an empty file records "not a height field"
        _DISK.write(key, pieces or [], {"heightfield": pieces is not None})
        with _MEMO_LOCK:
            _MEMO[key] = ("heightfield", [p.copy() for p in pieces] if pieces is not None else None)
    return pieces, False, key


def finger_geometry(
    mesh: trimesh.Trimesh,
    jaw: int,
    contact_x_mm: float,
    top_z_mm: float | None,
    fine: DecompositionSettings | None = None,
    coarse: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
) -> ConvexPieces:
    """Collision pieces of a finger: its contact region finely, the rest coarsely.

    The finger is cut by :func:`split_finger`. Each connected component of the ``front`` region
    becomes its hull if convex, else its :func:`heightfield_pieces` (tolerance
    ``fine.tolerance_mm``; a fingertip is a height field over the cut plane), else a CoACD
    decomposition with ``fine``; the front is then capped at ``fine.max_pieces``
    (:func:`merge_pieces`). ``back`` and ``top`` go through :func:`collision_geometry` with
    ``coarse`` (default 1.5 mm, at most 8 pieces each). Everything is cached (memo + disk).

    Returns:
        :class:`ConvexPieces` with ``method == "split"``, ``regions`` = pieces per region,
        ``threshold`` = nan (CoACD thresholds vary per region).
    """
    fine = fine or DecompositionSettings()
    coarse = coarse or DecompositionSettings(tolerance_mm=1.5, max_pieces=8)
    key = _composite_key("finger", mesh, {
        "jaw": int(jaw), "contact_x_mm": float(contact_x_mm),
        "top_z_mm": None if top_z_mm is None else float(top_z_mm),
        "fine": _settings_dict(fine), "coarse": _settings_dict(coarse)})
    return _composite_cached(
        key, lambda: _finger_geometry(mesh, jaw, contact_x_mm, top_z_mm, fine, coarse, use_cache), use_cache)


def _finger_geometry(mesh, jaw, contact_x_mm, top_z_mm, fine, coarse, use_cache) -> ConvexPieces:
    t0 = time.perf_counter()
    regions = split_finger(mesh, jaw, contact_x_mm, top_z_mm)
    pieces: list[np.ndarray] = []
    counts: dict[str, int] = {}
    keys: list[str] = []
    hits: list[bool] = []
    axis_sign = -1.0 if jaw > 0 else 1.0
    for name in ("front", "back", "top"):
        if name not in regions:
            continue
        if name != "front":
            g = collision_geometry(regions[name], coarse, use_cache=use_cache)
            pieces.extend(g.pieces)
            counts[name] = g.n_pieces
            keys.append(g.key)
            hits.append(g.cache_hit)
            continue
        front: list[np.ndarray] = []
        for comp in regions[name].split(only_watertight=False):
            if is_convex(comp, fine.convex_rtol, fine.tolerance_mm):
                front.extend(convex_pieces_of_hull(comp))
                continue
            hf, hit, key = _heightfield_cached(comp, axis_sign, contact_x_mm, fine.tolerance_mm, use_cache)
            if hf is not None:
                front.extend(hf)
                keys.append(key)
                hits.append(hit)
                continue
            g = collision_geometry(comp, fine, use_cache=use_cache)
            front.extend(g.pieces)
            keys.append(g.key)
            hits.append(g.cache_hit)
        if fine.max_pieces is not None:
            front = merge_pieces(front, fine.max_pieces)
        pieces.extend(front)
        counts[name] = len(front)
    if not pieces:
        raise WorkpieceError("finger_geometry: the finger is empty after the split; check the mesh and the planes.")
    key = hashlib.sha256("|".join(keys).encode()).hexdigest()
    return ConvexPieces(pieces, "split", float("nan"), time.perf_counter() - t0, bool(hits) and all(hits),
                        key, None, counts)


def part_geometry(
    mesh: trimesh.Trimesh,
    grasp_frame: np.ndarray,
    x_left_mm: float,
    x_right_mm: float,
    fine: DecompositionSettings | None = None,
    coarse: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
) -> ConvexPieces:
    """Collision pieces of a part (world frame): fine where the fingers can touch it, coarse between.

    A convex part is its hull and an extrusion its exact :func:`prism_pieces`, whatever the
    fingers. Otherwise the part is cut by the planes ``x = x_left_mm`` and ``x = x_right_mm`` of
    the gripper frame (``grasp_frame``: gripper -> world): the two outer slabs (``"left"``:
    ``x < x_left_mm``, ``"right"``: ``x > x_right_mm``), where the fingers reach, are
    decomposed finely: as a height field over the cut plane when they are one
    (:func:`heightfield_pieces`, ``fine.tolerance_for`` the slab), else by CoACD with ``fine``;
    the middle slab with ``coarse`` (its hulls stay between the planes, so they never fill what
    the fingers touch). The part's rest on the table does not depend on any of this: a body on a
    plane rests on its convex hull. When the slabs overlap the part is decomposed whole with
    ``fine``.

    Returns:
        :class:`ConvexPieces`; ``method`` is ``"hull"``, ``"prism"``, ``"coacd"`` (whole) or
        ``"split"`` (with ``regions``).
    """
    fine = fine or DecompositionSettings(rel_tolerance=0.01, max_pieces=24)
    coarse = coarse or DecompositionSettings(rel_tolerance=0.05, max_pieces=8)
    T = np.asarray(grasp_frame, dtype=float)
    key = _composite_key("part", mesh, {
        "frame": [round(float(v), 12) for v in T.ravel()], "x_left_mm": float(x_left_mm),
        "x_right_mm": float(x_right_mm), "fine": _settings_dict(fine), "coarse": _settings_dict(coarse)})
    return _composite_cached(
        key, lambda: _part_geometry(mesh, T, x_left_mm, x_right_mm, fine, coarse, use_cache), use_cache)


def _part_geometry(mesh, T, x_left_mm, x_right_mm, fine, coarse, use_cache) -> ConvexPieces:
    t0 = time.perf_counter()
    whole = dataclasses.replace(fine, max_pieces=None if fine.max_pieces is None else 2 * fine.max_pieces)
    if x_left_mm >= x_right_mm or is_convex(mesh, fine.convex_rtol, fine.tolerance_for(mesh)):
        return collision_geometry(mesh, whole, use_cache=use_cache)
    if fine.prism and prism_pieces(mesh) is not None:  # exact; collision_geometry memoises it
        return collision_geometry(mesh, whole, use_cache=use_cache)
    from gafd.body import manifold_to_trimesh, trimesh_to_manifold

    mesh_g = mesh.copy()
    mesh_g.apply_transform(np.linalg.inv(T))  # gripper frame: the cuts are x planes
    m = trimesh_to_manifold(mesh_g)
    upper, left = m.split_by_plane((1.0, 0.0, 0.0), float(x_left_mm))
    right, middle = upper.split_by_plane((1.0, 0.0, 0.0), float(x_right_mm))
    pieces: list[np.ndarray] = []
    counts: dict[str, int] = {}
    for name, reg, sign, base in (("left", left, -1.0, x_left_mm), ("middle", middle, 0.0, 0.0),
                                  ("right", right, 1.0, x_right_mm)):
        if reg.is_empty():
            continue
        region = manifold_to_trimesh(reg)
        if name == "middle":
            got = collision_geometry(region, coarse, use_cache=use_cache).pieces
        else:
            got = []
            for comp in region.split(only_watertight=False):
                if is_convex(comp, fine.convex_rtol, fine.tolerance_for(comp)):
                    got.extend(convex_pieces_of_hull(comp))
                    continue
                hf, _, _ = _heightfield_cached(comp, sign, base, fine.tolerance_for(comp), use_cache)
                got.extend(hf if hf is not None else collision_geometry(comp, fine, use_cache=use_cache).pieces)
            if fine.max_pieces is not None:
                got = merge_pieces(got, fine.max_pieces)
        counts[name] = len(got)
        pieces.extend(np.asarray(p, dtype=float) @ T[:3, :3].T + T[:3, 3] for p in got)
    return ConvexPieces(pieces, "split", float("nan"), time.perf_counter() - t0, False, "", None, counts)


def clear_memory_cache() -> None:
    """Forget the in-process memo and which cache folders could not be written (the disk cache stays)."""
    with _MEMO_LOCK:
        _MEMO.clear()
    _DISK.forget_unwritable()
