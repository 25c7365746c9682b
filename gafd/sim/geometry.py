"""Collision geometry for the MuJoCo pick: which piece builder serves which mesh, and the memo.

MuJoCo collides a mesh geom as its convex hull, so a finger with a conformal cavity loaded as one
mesh loses its cavity (the part would rest on the hull, ~cavity depth higher). This module turns a
body into a list of convex pieces that MuJoCo can collide exactly as pieces. No decomposition
search runs on the per-design path; the choice:

* a designed finger (:func:`construction_pieces`): its construction, the body's boxes
  (:func:`gafd.body.body_boxes`) and its fingertip's height field cut into prisms
  (:func:`~gafd.sim.pieces.grid_heightfield_pieces`, 0.3 mm, at most 48 pieces: the tolerance
  is raised until they fit); milliseconds, memoised by content;
* a finger known only as a mesh (:func:`finger_geometry`, a design folder read back): cut by two
  planes (:func:`~gafd.sim.pieces.split_finger`); the ``front`` region (what a part can reach) as
  the part sees it (:func:`jaw_view_pieces`), ``back`` and ``top`` their hulls (they cannot
  leave their half-spaces, so they never fill a cavity);
* a part (:func:`part_geometry`): convex -> hull, extrusion -> exact prism; else cut by planes
  beside the fingers, each outer slab as its jaw sees it (:func:`jaw_view_pieces`: a ray-cast
  grid height field, 0.2 mm, at most 24 pieces a side), the middle slab its hull;
* a whole mesh (:func:`collision_geometry`, e.g. a :class:`~gafd.sim.PickSetup` without
  collision recipes): convex -> hull; extrusion -> prism; anything else -> CoACD
  (:mod:`gafd.sim.coacd_runner`), written to the disk cache (:mod:`gafd.sim.diskcache`), capped
  at ``max_pieces`` (:func:`~gafd.sim.pieces.merge_pieces`).

Results are memoised in memory by content hash in a :class:`GeometryCache` (a bounded
:class:`~gafd.cache.LRUCache`, with the disk cache and the CoACD runner it uses) and, for CoACD,
height fields and composites, on disk. The functions use the process-wide
:func:`default_geometry_cache`; pass ``cache=`` to use another.

All lengths are millimetres (the library's unit); the scene builder converts to metres.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from collections.abc import Callable

import numpy as np
import trimesh

from gafd.cache import CacheStats, LRUCache
from gafd.errors import WorkpieceError
from gafd.grasp_set import JAWS
from gafd.sim.coacd_runner import CoacdRunner, coacd_fallbacks, coacd_timeout_s, default_coacd_runner, run_coacd
from gafd.sim.decomposition import ConvexPieces, DecompositionSettings
from gafd.sim.diskcache import (
    DiskCache,
    cache_dir,
    cache_key,
    composite_key,
    read_entry,
    settings_dict,
)
from gafd.sim.pieces import (
    convex_pieces_of_hull,
    grid_heightfield_pieces,
    heightfield_pieces,
    is_convex,
    merge_pieces,
    prism_pieces,
    split_finger,
)

__all__ = [
    "CoacdRunner",
    "ConvexPieces",
    "DecompositionSettings",
    "DiskCache",
    "GeometryCache",
    "cache_dir",
    "cache_key",
    "clear_memory_cache",
    "coacd_fallbacks",
    "coacd_timeout_s",
    "collision_geometry",
    "construction_pieces",
    "convex_pieces_of_hull",
    "default_geometry_cache",
    "finger_geometry",
    "grid_heightfield_pieces",
    "heightfield_pieces",
    "is_convex",
    "jaw_view_pieces",
    "merge_pieces",
    "part_geometry",
    "prism_pieces",
    "read_entry",
    "run_coacd",
    "split_finger",
]

#: a memo entry: (method, pieces or None for "not a height field", regions)
_Entry = tuple[str, "list[np.ndarray] | None", dict[str, int]]

_NAN = float("nan")


def _copies(pieces: list[np.ndarray]) -> list[np.ndarray]:
    return [p.copy() for p in pieces]


class GeometryCache:
    """What collision-geometry builds share: an in-memory memo, the disk cache, a CoACD runner.

    Pass one as ``cache=`` to :func:`collision_geometry`, :func:`finger_geometry` and
    :func:`part_geometry`; they use :func:`default_geometry_cache` otherwise.

    Args:
        memo_size: most results kept in memory (least recently used evicted beyond it).
        disk: the disk cache (default: a new :class:`~gafd.sim.diskcache.DiskCache`).
        coacd: the CoACD runner (default: :func:`~gafd.sim.coacd_runner.default_coacd_runner`).

    Attributes:
        memo: key -> (method, pieces, regions), the in-memory results.
        hulls: a piece's content digest -> its hull vertices (read-only (h, 3) array, mm) or
            ``None`` (a sliver), what a pick scene keeps of each piece
            (:func:`gafd.sim.scene.convex_vertices`): a part's pieces recur in every design's
            scenes, a design's finger pieces in each of its parts' scenes.
        disk: the disk cache.
        coacd: the CoACD runner.
    """

    def __init__(self, memo_size: int = 1024, *, disk: DiskCache | None = None,
                 coacd: CoacdRunner | None = None, hull_size: int = 8192) -> None:
        self.memo: LRUCache[str, _Entry] = LRUCache(memo_size, name="collision geometry")
        self.hulls: LRUCache[bytes, np.ndarray | None] = LRUCache(hull_size, name="collision piece hulls")
        self.disk = disk or DiskCache()
        self.coacd = coacd or default_coacd_runner()

    def stats(self) -> CacheStats:
        """Counters of the in-memory memo."""
        return self.memo.stats()

    def clear(self) -> None:
        """Forget the memos and which cache folders could not be written (the disk cache stays)."""
        self.memo.clear()
        self.hulls.clear()
        self.disk.forget_unwritable()


@functools.lru_cache(maxsize=1)
def default_geometry_cache() -> GeometryCache:
    """The process-wide :class:`GeometryCache` (made on first use; the default CoACD runner)."""
    return GeometryCache()


def clear_memory_cache() -> None:
    """Forget the default cache's memo and which cache folders could not be written (the disk cache stays)."""
    default_geometry_cache().clear()


def collision_geometry(
    mesh: trimesh.Trimesh,
    settings: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
    force_decompose: bool = False,
    cache: GeometryCache | None = None,
) -> ConvexPieces:
    """Convex pieces of ``mesh`` (mm, the mesh's frame) that keep its cavities.

    In order: a convex mesh gives its hull (``method == "hull"``); an extrusion its exact
    decomposition (``"prism"``, :func:`prism_pieces`, when ``settings.prism``); anything else
    a CoACD decomposition (``"coacd"``). Pieces beyond ``settings.max_pieces`` are merged
    (:func:`merge_pieces`). Every result is memoised in-process by content hash; CoACD results
    are also written to the disk cache (hulls and prisms are cheap to rebuild).

    Args:
        mesh: a closed triangle mesh, mm.
        settings: decomposition settings (defaults: :class:`DecompositionSettings`).
        use_cache: read/write the disk cache (``cache_dir()``) and the in-process memo.
        force_decompose: decompose (prism or CoACD) even when the mesh is convex.
        cache: the memo, disk cache and CoACD runner to use (default:
            :func:`default_geometry_cache`).

    Returns:
        :class:`ConvexPieces`.

    Raises:
        WorkpieceError: the mesh is empty or has no volume.
    """
    cache = cache or default_geometry_cache()
    settings = settings or DecompositionSettings()
    if len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        raise WorkpieceError(
            "collision_geometry: the mesh is empty (no faces); pass a closed triangle mesh in mm."
        )
    t0 = time.perf_counter()
    key = cache_key(mesh, settings) + ("f" if force_decompose else "")
    threshold = settings.threshold_for(mesh)
    if use_cache:
        hit = _whole_cached(cache, key, threshold, t0)
        if hit is not None:
            return hit

    def memo(method: str, pieces: list[np.ndarray]) -> None:
        if use_cache:
            cache.memo.put(key, (method, _copies(pieces), {}))

    if not force_decompose and is_convex(mesh, settings.convex_rtol, settings.tolerance_for(mesh)):
        pieces = convex_pieces_of_hull(mesh)
        memo("hull", pieces)
        return ConvexPieces(pieces, "hull", _NAN, time.perf_counter() - t0, False, key)
    if settings.prism:
        prism = prism_pieces(mesh)
        if prism is not None:
            if settings.max_pieces is not None:
                prism = merge_pieces(prism, settings.max_pieces)
            memo("prism", prism)
            return ConvexPieces(prism, "prism", _NAN, time.perf_counter() - t0, False, key)
    pieces = cache.coacd.decompose(mesh, settings, threshold)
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
        written = cache.disk.write(key, pieces, {"threshold": threshold, "coacd_pieces": n_coacd,
                                                "settings": settings_dict(settings)})
        memo("coacd", pieces)
    return ConvexPieces(pieces, "coacd", threshold, time.perf_counter() - t0, False, key, written)


def _whole_cached(cache: GeometryCache, key: str, threshold: float, t0: float) -> ConvexPieces | None:
    """A whole-mesh result from the memo or the disk (CoACD only), else ``None``."""
    path = cache.disk.path(key)
    memo = cache.memo.get(key)
    if memo is not None:
        method, pieces, _ = memo
        assert pieces is not None
        return ConvexPieces(
            _copies(pieces), method, threshold if method == "coacd" else _NAN,
            time.perf_counter() - t0, True, key, path if method == "coacd" else None,
        )
    entry = cache.disk.read(key)  # only non-convex, non-prism meshes are written to disk
    if entry is not None and entry[0]:
        loaded = entry[0]
        cache.memo.put(key, ("coacd", loaded, {}))
        return ConvexPieces(_copies(loaded), "coacd", threshold, time.perf_counter() - t0, True, key, path)
    return None


def _composite_cached(
    cache: GeometryCache, key: str, build: Callable[[], ConvexPieces], use_cache: bool
) -> ConvexPieces:
    """A composite result (split finger or part) from the memo / disk cache, else ``build()``."""
    t0 = time.perf_counter()
    path = cache.disk.path(key)
    if use_cache:
        memo = cache.memo.get(key)
        if memo is not None:
            method, pieces, regions = memo
            assert pieces is not None
            return ConvexPieces(_copies(pieces), method, _NAN, time.perf_counter() - t0, True, key, path,
                                dict(regions))
        entry = cache.disk.read(key)
        if entry is not None and entry[0] and isinstance(entry[1].get("method"), str):
            pieces, meta = entry
            regions = meta.get("regions", {})
            regions = dict(regions) if isinstance(regions, dict) else {}
            cache.memo.put(key, (meta["method"], pieces, regions))
            return ConvexPieces(_copies(pieces), meta["method"], _NAN, time.perf_counter() - t0, True, key,
                                path, dict(regions))
    g = build()
    written = None
    if use_cache:
        written = cache.disk.write(key, g.pieces, {"method": g.method, "regions": g.regions})
        cache.memo.put(key, (g.method, _copies(g.pieces), dict(g.regions)))
    g.key, g.cache_file = key, written
    g.build_time_s = time.perf_counter() - t0
    return g


def finger_geometry(
    mesh: trimesh.Trimesh,
    jaw: int,
    contact_x_mm: float,
    top_z_mm: float | None,
    fine: DecompositionSettings | None = None,
    coarse: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
    cache: GeometryCache | None = None,
) -> ConvexPieces:
    """Collision pieces of a finger: its contact region finely, the rest coarsely.

    For a finger known only as a mesh (a design folder read back); a designed finger's pieces come
    from its construction instead (:func:`construction_pieces`). The finger is cut by
    :func:`split_finger`. The ``front`` region (what a part can reach) becomes its hull if
    convex, else what the part sees of it (:func:`jaw_view_pieces` from the part's side:
    ray-cast grid height field, :data:`FINGERTIP_TOLERANCE_MM`, at most ``fine.max_pieces``);
    ``back`` and ``top`` their hulls (they stay behind / above what any part reaches, so they
    never fill a cavity). No decomposition search runs. Everything is cached (memo + disk).
    ``coarse`` is kept in the cache key for compatibility.

    Returns:
        :class:`ConvexPieces` with ``method == "split"``, ``regions`` = pieces per region,
        ``threshold`` = nan (CoACD thresholds vary per region).
    """
    cache = cache or default_geometry_cache()
    fine = fine or DecompositionSettings()
    coarse = coarse or DecompositionSettings(tolerance_mm=1.5, max_pieces=8)
    key = composite_key("finger", mesh, {
        "jaw": int(jaw), "contact_x_mm": float(contact_x_mm),
        "top_z_mm": None if top_z_mm is None else float(top_z_mm),
        "fine": settings_dict(fine), "coarse": settings_dict(coarse),
        "jaw_view": [FINGERTIP_TOLERANCE_MM, PART_GRID_MM, PART_GRID_NODES]})
    return _composite_cached(
        cache, key, lambda: _build_finger(cache, mesh, jaw, contact_x_mm, top_z_mm, fine, coarse, use_cache), use_cache)


def _build_finger(
    cache: GeometryCache, mesh: trimesh.Trimesh, jaw: int, contact_x_mm: float, top_z_mm: float | None,
    fine: DecompositionSettings, coarse: DecompositionSettings, use_cache: bool,
) -> ConvexPieces:
    t0 = time.perf_counter()
    regions = split_finger(mesh, jaw, contact_x_mm, top_z_mm)
    pieces: list[np.ndarray] = []
    counts: dict[str, int] = {}
    for name in ("front", "back", "top"):
        if name not in regions:
            continue
        reg = regions[name]
        if name == "front" and not is_convex(reg, fine.convex_rtol, fine.tolerance_mm):
            # what the part sees of the finger: rays from the part's side (the opposite jaw's view)
            b = np.asarray(reg.bounds)[:, 1:]
            got, _ = jaw_view_pieces(reg, -int(jaw), contact_x_mm, b, FINGERTIP_TOLERANCE_MM,
                                     max_pieces=fine.max_pieces)
        else:  # convex, or behind / above what any part reaches: its hull stays in its half-space
            got = convex_pieces_of_hull(reg)
        pieces.extend(got)
        counts[name] = len(got)
    if not pieces:
        raise WorkpieceError("finger_geometry: the finger is empty after the split; check the mesh and the planes.")
    return ConvexPieces(pieces, "split", _NAN, time.perf_counter() - t0, False, "", None, counts)


def part_geometry(
    mesh: trimesh.Trimesh,
    grasp_frame: np.ndarray,
    x_left_mm: float,
    x_right_mm: float,
    fine: DecompositionSettings | None = None,
    coarse: DecompositionSettings | None = None,
    *,
    use_cache: bool = True,
    cache: GeometryCache | None = None,
    internal: bool = False,
) -> ConvexPieces:
    """Collision pieces of a part (world frame): fine where the fingers can touch it, coarse between.

    ``internal``: the part is held from inside (the fingers are in its bore). The jaw view below
    sees the part from outside and fills what lies behind its outer surface, the bore included,
    so an internally held part is decomposed whole instead (:func:`collision_geometry`, as
    before the jaw view existed).

    A convex part is its hull and an extrusion its exact :func:`prism_pieces`, whatever the
    fingers. Otherwise the part is cut by the planes ``x = x_left_mm`` and ``x = x_right_mm`` of
    the gripper frame (``grasp_frame``: gripper -> world): each outer slab (``"left"``:
    ``x < x_left_mm``, ``"right"``: ``x > x_right_mm``), where its finger reaches, becomes the
    pieces of what that jaw sees of it (:func:`jaw_view_pieces`: ray cast on a grid, within
    :data:`PART_TOLERANCE_MM`, at most ``fine.max_pieces``); the middle slab, which no finger
    reaches, its hull (it stays between the planes, so it never fills what the fingers touch).
    No decomposition search runs, so the time is bounded on any part (ray casting and a grid
    split). The part's rest on the table does not depend on any of this: a body on a plane rests
    on its convex hull. When the slabs overlap, each jaw's slab is cut at their middle.
    ``coarse`` is kept in the cache key for compatibility; only ``fine``'s ``convex_rtol``,
    ``tolerance_for`` (the convexity test), ``prism`` and ``max_pieces`` are used.

    Returns:
        :class:`ConvexPieces`; ``method`` is ``"hull"``, ``"prism"``, ``"coacd"`` (whole) or
        ``"split"`` (with ``regions``).
    """
    cache = cache or default_geometry_cache()
    fine = fine or DecompositionSettings(rel_tolerance=0.01, max_pieces=24)
    coarse = coarse or DecompositionSettings(rel_tolerance=0.05, max_pieces=8)
    T = np.asarray(grasp_frame, dtype=float)
    whole = dataclasses.replace(fine, max_pieces=None if fine.max_pieces is None else 2 * fine.max_pieces)
    if internal:
        return collision_geometry(mesh, whole, use_cache=use_cache, cache=cache)
    simple = _hull_or_prism_part(cache, mesh, fine, whole, use_cache)
    if simple is not None:  # does not depend on the fingers: one entry per part, whatever the design
        return simple
    key = composite_key("part", mesh, {
        "frame": [round(float(v), 12) for v in T.ravel()], "x_left_mm": float(x_left_mm),
        "x_right_mm": float(x_right_mm), "fine": settings_dict(fine), "coarse": settings_dict(coarse),
        "jaw_view": [PART_TOLERANCE_MM, PART_GRID_MM, PART_GRID_NODES]})
    return _composite_cached(
        cache, key, lambda: _build_part(mesh, T, x_left_mm, x_right_mm, fine), use_cache)


def _hull_or_prism_part(cache: GeometryCache, mesh: trimesh.Trimesh, fine: DecompositionSettings,
                        whole: DecompositionSettings, use_cache: bool) -> ConvexPieces | None:
    """A part's pieces when it is convex (its hull) or an extrusion (its exact prisms): the
    :func:`collision_geometry` of the whole mesh, which does not depend on the fingers, so every
    design reuses it; ``None`` for a part to split at the fingers (that verdict memoised per mesh
    too, so a new design tests neither convexity nor extrusion again)."""
    key = cache_key(mesh, whole)
    verdict = "split-verdict-" + key
    if use_cache:
        got = cache.memo.get(key)
        if got is not None and got[0] in ("hull", "prism"):
            return collision_geometry(mesh, whole, use_cache=use_cache, cache=cache)
        if cache.memo.get(verdict) is not None:
            return None
    if is_convex(mesh, fine.convex_rtol, fine.tolerance_for(mesh)) or (fine.prism and prism_pieces(mesh) is not None):
        return collision_geometry(mesh, whole, use_cache=use_cache, cache=cache)
    if use_cache:
        cache.memo.put(verdict, ("split", None, {}))
    return None


def _tolerance_step(n: int, cap: int) -> float:
    """Factor to raise a height field's tolerance by when it gave ``n > cap`` pieces: the pieces
    of a curved surface cover about ``sqrt(8 R tol)`` each, so their number goes as ``1 / tol``
    (at least 1.25, at most 2 per try)."""
    return float(np.clip(n / max(cap, 1), 1.25, 2.0))


#: the part's collision pieces where a finger reaches: their tolerance (mm) and grid (mm, at most
#: :data:`PART_GRID_NODES` nodes a side), see :func:`jaw_view_pieces`
PART_TOLERANCE_MM = 0.2
PART_GRID_MM = 0.4
PART_GRID_NODES = 160


def jaw_view_pieces(
    mesh_g: trimesh.Trimesh,
    jaw: int,
    x_cut_mm: float,
    yz_bounds: np.ndarray,
    tolerance_mm: float = PART_TOLERANCE_MM,
    *,
    max_pieces: int | None = 24,
) -> tuple[list[np.ndarray], float]:
    """Convex pieces of a part's slab beyond ``x = x_cut_mm`` as the jaw ``jaw`` sees it (no search).

    One ray per node of a grid over ``yz_bounds`` (spacing :data:`PART_GRID_MM`, coarser so that
    no side has more than :data:`PART_GRID_NODES` nodes) is cast along the jaw's closing direction
    (:func:`gafd.fingertip.cast_part`); the solid between the first hit and the cut plane is a
    height field over that plane (zero where the ray misses the slab) and is cut into pieces by
    :func:`grid_heightfield_pieces` (each within ``tolerance_mm`` of it, except patches of two
    grid steps or less, taken whole: the outline is kept to two grid steps). What the jaw sees
    is kept; an undercut behind the first hit, which no finger moving along the closing axis
    reaches, is filled. At most ``max_pieces``: the tolerance grows by a quarter per try (at most
    7 tries, 4.8x in all) until they fit.

    Args:
        mesh_g: the part in the gripper frame, mm.
        jaw: ``JAWS["left"]`` (-1: the slab ``x < x_cut_mm``, seen from -x) or ``JAWS["right"]``
            (+1: ``x > x_cut_mm``, seen from +x).
        x_cut_mm: the cut plane, gripper frame, mm.
        yz_bounds: (2, 2) ``[[y_lo, z_lo], [y_hi, z_hi]]`` of the slab, mm.
        tolerance_mm: the pieces' tolerance, mm.
        max_pieces: cap on the number of pieces (``None``: none).

    Returns:
        (pieces, gripper frame, mm; the tolerance reached, mm).
    """
    from gafd.fingertip import cast_part

    lo, hi = np.asarray(yz_bounds, dtype=float)
    ext = np.maximum(hi - lo, 1e-6)
    res = max(PART_GRID_MM, float(ext.max()) / (PART_GRID_NODES - 1))
    n = np.maximum(np.ceil(ext / res).astype(int) + 1, 2)
    inset = 1e-3 * res  # rays exactly on the outline may miss it
    y = np.linspace(lo[0] + inset, hi[0] - inset, n[0])
    z = np.linspace(lo[1] + inset, hi[1] - inset, n[1])
    u_hit = cast_part(mesh_g, int(jaw), y, z).u_hit  # u = -jaw x
    u_cut = -float(jaw) * float(x_cut_mm)
    valid = np.isfinite(u_hit) & (u_hit < u_cut)
    h = np.where(valid, -u_hit, -u_cut)  # the height h = -u rises toward the jaw, from h = -u_cut
    if not valid.any():
        return [], float(tolerance_mm)
    tol = float(tolerance_mm)
    tries: dict = {}  # the cuts and hulls, shared by the tries (they do not depend on the tolerance)
    for _ in range(8):
        got = grid_heightfield_pieces(h, y, z, -u_cut, tol, cell_hull=True, min_patch_mm=2.0 * res, memo=tries)
        got = [P for P in got if float(P[:, 0].max()) > -u_cut + 1e-6]  # not the empty columns
        if max_pieces is None or len(got) <= max_pieces:
            break
        tol *= 1.25
    s = float(jaw)  # gripper x = -jaw u = jaw h
    return [np.column_stack([s * P[:, 0], P[:, 1], P[:, 2]]) for P in got], tol


def _build_part(mesh: trimesh.Trimesh, T: np.ndarray, x_left_mm: float, x_right_mm: float,
                fine: DecompositionSettings) -> ConvexPieces:
    t0 = time.perf_counter()
    # a part that is neither convex nor an extrusion (part_geometry tested it: _hull_or_prism_part)
    from gafd.body import manifold_to_trimesh, trimesh_to_manifold

    if x_left_mm >= x_right_mm:  # the fingers' reach overlaps: each jaw sees its half
        x_left_mm = x_right_mm = 0.5 * (x_left_mm + x_right_mm)
    mesh_g = mesh.copy()
    mesh_g.apply_transform(np.linalg.inv(T))  # gripper frame: the cuts are x planes
    m = trimesh_to_manifold(mesh_g)
    upper, left = m.split_by_plane((1.0, 0.0, 0.0), float(x_left_mm))
    right, middle = upper.split_by_plane((1.0, 0.0, 0.0), float(x_right_mm))
    pieces: list[np.ndarray] = []
    counts: dict[str, int] = {}
    for name, reg, jaw, cut in (("left", left, JAWS["left"], x_left_mm), ("middle", middle, 0, 0.0),
                                ("right", right, JAWS["right"], x_right_mm)):
        if reg.is_empty():
            continue
        region = manifold_to_trimesh(reg)
        if name == "middle":  # no finger reaches it: its hull stays between the planes
            got = convex_pieces_of_hull(region)
        else:
            b = np.asarray(region.bounds)[:, 1:]
            got, _ = jaw_view_pieces(mesh_g, jaw, cut, b, PART_TOLERANCE_MM, max_pieces=fine.max_pieces)
        counts[name] = len(got)
        pieces.extend(np.asarray(p, dtype=float) @ T[:3, :3].T + T[:3, 3] for p in got)
    return ConvexPieces(pieces, "split", _NAN, time.perf_counter() - t0, False, "", None, counts)


#: the default tolerance of a fingertip's construction pieces, mm (see :func:`construction_pieces`):
FINGERTIP_TOLERANCE_MM = 0.3


#: patches of a fingertip no larger than this (mm, both sides) are one piece, the hull of their nodes
MIN_PATCH_MM = 1.0


def construction_pieces(
    boxes: list[np.ndarray],
    fingertip,
    tolerance_mm: float = FINGERTIP_TOLERANCE_MM,
    *,
    max_pieces: int | None = 48,
    cache: GeometryCache | None = None,
) -> ConvexPieces:
    """A designed finger's collision pieces from its construction, with no decomposition.

    The body and plate are the boxes they were built from (:func:`gafd.body.body_boxes`; the
    bolt holes, in the plate where no part reaches, are left solid); the fingertip is its height
    field ``u in [u_base, surface(y, z)]`` cut into convex pieces by
    :func:`grid_heightfield_pieces` (each within ``tolerance_mm`` of the solid, except patches of
    at most :data:`MIN_PATCH_MM` on a side, taken whole: the cavity is kept). Memoised by
    content in ``cache``'s memo.

    Args:
        boxes: (2, 3) ``[lo, hi]`` gripper-frame corners of the body's boxes, mm.
        fingertip: the :class:`gafd.fingertip.Fingertip` the finger was built on (its ``jaw``,
            ``y``, ``z``, ``surface``, ``u_base``).
        tolerance_mm: how far a fingertip piece may lie above the surface, mm.
        max_pieces: most fingertip pieces (the fine decomposition's cap,
            :attr:`DecompositionSettings.max_pieces`); above it the tolerance is raised by the
            excess (x1.25 to x2 per try, at most 7 tries), so the pick's cost stays bounded
            (``None``: no cap).
        cache: the memo to use (default :func:`default_geometry_cache`).

    Returns:
        :class:`ConvexPieces` (gripper frame at the design position, mm), ``method ==
        "construction"``, ``regions`` = ``{"front": fingertip pieces, "back": body boxes}`` (the
        names of :func:`finger_geometry`'s regions).
    """
    cache = cache or default_geometry_cache()
    t0 = time.perf_counter()
    surface = np.ascontiguousarray(fingertip.surface, dtype=np.float64)
    y = np.ascontiguousarray(fingertip.y, dtype=np.float64)
    z = np.ascontiguousarray(fingertip.z, dtype=np.float64)
    B = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 2, 3))
    h = hashlib.sha256()
    for a in (surface, y, z, B, np.array([fingertip.u_base, fingertip.jaw, tolerance_mm,
                                          -1 if max_pieces is None else max_pieces], dtype=np.float64)):
        h.update(a.tobytes())
        h.update(str(a.shape).encode())
    key = "construction-" + h.hexdigest()
    memo = cache.memo.get(key)
    if memo is not None:
        method, pieces, regions = memo
        assert pieces is not None
        return ConvexPieces(_copies(pieces), method, _NAN, time.perf_counter() - t0, True, key, None, dict(regions))
    corner = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    body = [b[corner, [0, 1, 2]] for b in B]
    tol = float(tolerance_mm)
    tries: dict = {}  # the cuts and hulls, shared by the tries (they do not depend on the tolerance)
    for _ in range(8):  # at most max_pieces: the tolerance grows with the excess (bounded work)
        tip = grid_heightfield_pieces(surface, y, z, float(fingertip.u_base), tol, cell_hull=True,
                                     min_patch_mm=MIN_PATCH_MM, memo=tries)
        if max_pieces is None or len(tip) <= max_pieces:
            break
        tol *= _tolerance_step(len(tip), max_pieces)
    s = -float(fingertip.jaw)  # gripper x = -jaw * u
    tip = [np.column_stack([s * P[:, 0], P[:, 1], P[:, 2]]) for P in tip]
    pieces = body + tip
    regions = {"front": len(tip), "back": len(body)}
    cache.memo.put(key, ("construction", _copies(pieces), dict(regions)))
    return ConvexPieces(pieces, "construction", _NAN, time.perf_counter() - t0, False, key, None, regions)
