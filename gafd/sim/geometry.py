"""Collision geometry for the MuJoCo pick: convex pieces that keep cavities.

MuJoCo collides a mesh geom as its convex hull, so a finger with a conformal cavity loaded as one
mesh loses its cavity (the part would rest on the hull, ~cavity depth higher). This module turns a
mesh into a list of convex pieces that MuJoCo can collide exactly as pieces:

* a convex mesh (volume equal to its hull's volume within ``convex_rtol``, 1 % by default) is
  used as its own hull, one piece;
* anything else goes through an approximate convex decomposition (CoACD) with fast settings
  (:class:`DecompositionSettings`), cached on disk by a content hash of (vertices, faces,
  settings) under ``$GAFD_CACHE`` (default ``~/.cache/gafd``) in the ``coacd`` sub-folder; files
  are written atomically (temp file in the same folder, then ``os.replace``) so that concurrent
  runs never read a half-written cache entry.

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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import ConfigError, WorkpieceError

__all__ = [
    "ConvexPieces",
    "DecompositionSettings",
    "cache_dir",
    "cache_key",
    "collision_geometry",
    "convex_pieces_of_hull",
    "is_convex",
]

_CACHE_VERSION = 1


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
        if self.preprocess_mode not in ("off", "on", "auto"):
            raise ConfigError(
                f"DecompositionSettings.preprocess_mode={self.preprocess_mode!r}: "
                "use 'off', 'on' or 'auto'."
            )

    def threshold_for(self, mesh: trimesh.Trimesh) -> float:
        """CoACD threshold for ``mesh`` (relative to its largest extent, see the module doc)."""
        if self.threshold is not None:
            return float(self.threshold)
        extent = float(np.max(mesh.extents))
        thr = 2.0 * self.tolerance_mm / max(extent, 1e-9)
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
    """

    pieces: list[np.ndarray]
    method: str
    threshold: float
    build_time_s: float
    cache_hit: bool
    key: str
    cache_file: Path | None = None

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
    h = hashlib.sha256()
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    h.update(np.asarray(v.shape, dtype=np.int64).tobytes())
    h.update(v.tobytes())
    h.update(np.asarray(f.shape, dtype=np.int64).tobytes())
    h.update(f.tobytes())
    h.update(json.dumps(_settings_dict(settings), sort_keys=True).encode())
    return h.hexdigest()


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


def _load(path: Path) -> list[np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            counts = z["counts"]
            verts = z["vertices"]
    except (OSError, ValueError, KeyError, EOFError):
        return None  # unreadable or foreign file: rebuild (and overwrite atomically)
    if counts.sum() != len(verts):
        return None
    return [p.copy() for p in np.split(verts, np.cumsum(counts)[:-1])] if len(counts) else []


def _run_coacd(mesh: trimesh.Trimesh, settings: DecompositionSettings, threshold: float):
    import coacd

    coacd.set_log_level("error")
    preprocess = settings.preprocess_mode
    if not mesh.is_volume and preprocess == "off":
        warnings.warn(
            "collision_geometry: the mesh is not a closed volume; running CoACD with "
            "preprocess_mode='on' (manifold remeshing) instead of 'off'.",
            stacklevel=3,
        )
        preprocess = "on"
    cm = coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    parts = coacd.run_coacd(
        cm,
        threshold=threshold,
        max_convex_hull=settings.max_convex_hull,
        preprocess_mode=preprocess,
        resolution=settings.resolution,
        mcts_nodes=settings.mcts_nodes,
        mcts_iterations=settings.mcts_iterations,
        mcts_max_depth=settings.mcts_max_depth,
        merge=settings.merge,
        max_ch_vertex=settings.max_ch_vertex,
        seed=settings.seed,
    )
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


def collision_geometry(
    mesh: trimesh.Trimesh,
    settings: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
    force_decompose: bool = False,
) -> ConvexPieces:
    """Convex pieces of ``mesh`` (mm, the mesh's frame) that keep its cavities.

    Args:
        mesh: a closed triangle mesh, mm.
        settings: decomposition settings (defaults: :class:`DecompositionSettings`).
        use_cache: read/write the disk cache (``cache_dir()``) and the in-process memo.
        force_decompose: decompose even when the mesh is convex.

    Returns:
        :class:`ConvexPieces`. Convex meshes give their hull (one piece, not cached on disk: it
        costs milliseconds).

    Raises:
        WorkpieceError: the mesh is empty or has no volume.
    """
    settings = settings or DecompositionSettings()
    if len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise WorkpieceError(
            "collision_geometry: the mesh is empty (no faces); pass a closed triangle mesh in mm."
        )
    t0 = time.perf_counter()
    key = cache_key(mesh, settings)
    if not force_decompose and is_convex(mesh, settings.convex_rtol, settings.tolerance_mm):
        pieces = convex_pieces_of_hull(mesh)
        return ConvexPieces(pieces, "hull", float("nan"), time.perf_counter() - t0, False, key)
    threshold = settings.threshold_for(mesh)
    path = cache_dir() / f"{key}.npz"
    if use_cache:
        with _MEMO_LOCK:
            memo = _MEMO.get(key)
        if memo is not None:
            return ConvexPieces(
                [p.copy() for p in memo], "coacd", threshold, time.perf_counter() - t0, True, key, path
            )
        if path.exists():
            loaded = _load(path)
            if loaded is not None and loaded:
                with _MEMO_LOCK:
                    _MEMO[key] = loaded
                return ConvexPieces(
                    [p.copy() for p in loaded], "coacd", threshold,
                    time.perf_counter() - t0, True, key, path,
                )
    pieces = _run_coacd(mesh, settings, threshold)
    if not pieces:
        raise WorkpieceError(
            "collision_geometry: CoACD returned no usable convex piece; check that the mesh is "
            "a closed volume in mm (trimesh: mesh.is_volume)."
        )
    if use_cache:
        _save_atomic(path, pieces, {"threshold": threshold, "settings": _settings_dict(settings)})
        with _MEMO_LOCK:
            _MEMO[key] = [p.copy() for p in pieces]
    return ConvexPieces(pieces, "coacd", threshold, time.perf_counter() - t0, False, key,
                        path if use_cache else None)


def clear_memory_cache() -> None:
    """Forget the in-process memo (the disk cache stays)."""
    with _MEMO_LOCK:
        _MEMO.clear()
