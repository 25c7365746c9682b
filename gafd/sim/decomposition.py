"""Settings and result of a collision-geometry build: :class:`DecompositionSettings`, :class:`ConvexPieces`.

CoACD normalises the mesh so that its largest bounding-box extent spans 2 units before it measures
concavity; its ``threshold`` is therefore a relative error. :class:`DecompositionSettings` takes an
absolute tolerance instead (``tolerance_mm``) and converts it per mesh:
``threshold = 2 * tolerance_mm / max_extent_mm`` (clipped to ``[min_threshold, max_threshold]``).
For a 14 x 20 x 30 mm block with a 2 mm deep spherical cavity (R = 20 mm), MCTS 20 iterations /
10 nodes / depth 2: threshold 0.3 keeps no cavity at all (one piece, the hull); 0.05 -> 10
pieces, 0.75 mm error; 0.03 -> 18 pieces, 0.4 mm; 0.02 -> 28 pieces, 0.26 mm. The defaults
(tolerance 0.4 mm -> threshold 0.027 for that block; MCTS 10 iterations / 5 nodes / depth 1) give
24 pieces for the 414-triangle block and 27-33 pieces for a 4.7k-triangle one; a ball resting in
the cavity sits 0.2-0.3 mm higher than on the exact mesh (2 mm higher on the hull). Build times
are measured by ``bench/bench_sim.py``.

All lengths are millimetres (the library's unit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import ConfigError

__all__ = ["ConvexPieces", "DecompositionSettings"]


@dataclass(frozen=True)
class DecompositionSettings:
    """Settings of the convex decomposition (CoACD) used for collision geometry.

    Attributes:
        tolerance_mm: allowed concavity error, mm; converted per mesh into CoACD's relative
            ``threshold = 2 * tolerance_mm / max_extent_mm``. Ignored when ``threshold`` is set.
        threshold: CoACD's relative concavity threshold; ``None`` (default) derives it from
            ``tolerance_mm``.
        min_threshold: lower clip of the derived threshold (smaller is slower).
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

