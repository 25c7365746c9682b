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
    "finger_geometry",
    "is_convex",
    "merge_pieces",
    "prism_pieces",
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
    max_pieces: int | None = 32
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
        tri_area = 0.5 * np.abs(np.cross(pts[:, 1] - pts[:, 0], pts[:, 2] - pts[:, 0]))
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
    path = cache_dir() / f"{key}.npz"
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
        if path.exists():  # only non-convex, non-prism meshes are written to disk
            loaded = _load(path)
            if loaded is not None and loaded:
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
    if use_cache:
        _save_atomic(path, pieces, {"threshold": threshold, "coacd_pieces": n_coacd,
                                    "settings": _settings_dict(settings)})
        _memo("coacd", pieces)
    return ConvexPieces(pieces, "coacd", threshold, time.perf_counter() - t0, False, key,
                        path if use_cache else None)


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

    The finger is cut by :func:`split_finger`; ``front`` goes through :func:`collision_geometry`
    with ``fine`` (default :class:`DecompositionSettings`: 0.4 mm), ``back`` and ``top`` with
    ``coarse`` (default 1.5 mm, at most 8 pieces each). Each region is cached on its own.

    Returns:
        :class:`ConvexPieces` with ``method == "split"``, ``regions`` = pieces per region,
        ``threshold`` = the front's CoACD threshold (nan when the front was convex).
    """
    fine = fine or DecompositionSettings()
    coarse = coarse or DecompositionSettings(tolerance_mm=1.5, max_pieces=8)
    t0 = time.perf_counter()
    regions = split_finger(mesh, jaw, contact_x_mm, top_z_mm)
    pieces: list[np.ndarray] = []
    counts: dict[str, int] = {}
    keys: list[str] = []
    hits, threshold = [], float("nan")
    for name in ("front", "back", "top"):
        if name not in regions:
            continue
        g = collision_geometry(regions[name], fine if name == "front" else coarse, use_cache=use_cache)
        pieces.extend(g.pieces)
        counts[name] = g.n_pieces
        keys.append(g.key)
        hits.append(g.cache_hit)
        if name == "front":
            threshold = g.threshold
    if not pieces:
        raise WorkpieceError("finger_geometry: the finger is empty after the split; check the mesh and the planes.")
    key = hashlib.sha256("|".join(keys).encode()).hexdigest()
    return ConvexPieces(pieces, "split", threshold, time.perf_counter() - t0, all(hits), key,
                        None, counts)


def clear_memory_cache() -> None:
    """Forget the in-process memo (the disk cache stays)."""
    with _MEMO_LOCK:
        _MEMO.clear()
