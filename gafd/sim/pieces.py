"""Convex-piece builders: hull, exact prism, height field, merge, and the finger's cut planes.

MuJoCo collides a mesh geom as its convex hull, so a body with a cavity is collided as a list of
convex pieces, each a ``(V_i, 3)`` float64 vertex array (the piece is the hull of its vertices).
The builders here are exact or bounded by a tolerance and need no cache:

* :func:`is_convex` / :func:`convex_pieces_of_hull`: a convex mesh is one piece, its hull;
* :func:`prism_pieces`: the exact decomposition of an extrusion (gear, rack, bracket);
* :func:`heightfield_pieces`: a solid mesh that is a height field over a plane, within a tolerance;
* :func:`grid_heightfield_pieces`: a height field given on a grid (a fingertip, or a part as a
  jaw sees it), within a tolerance, with no search and no mesh;
* :func:`merge_pieces`: caps the number of pieces of any decomposition;
* :func:`split_finger`: cuts a finger into its contact region and the rest.

Which builder serves which mesh is chosen in :mod:`gafd.sim.geometry`. All lengths are mm.
"""

from __future__ import annotations

import hashlib

import numpy as np
import trimesh

from gafd.grasp_set import JAWS

__all__ = [
    "convex_pieces_of_hull",
    "grid_heightfield_pieces",
    "heightfield_pieces",
    "is_convex",
    "merge_pieces",
    "prism_pieces",
    "split_finger",
]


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
    ext = float(np.max(mesh.extents))
    if len(n) < 8 or ext <= 0:
        return None
    for a in _extrusion_axes(n, areas, angle_tol, max_candidates):
        pieces = _prism_along(mesh, a, n, ext, angle_tol)
        if pieces is not None:
            return pieces
    return None


def _extrusion_axes(n: np.ndarray, areas: np.ndarray, angle_tol: float, max_candidates: int) -> list[np.ndarray]:
    """Candidate extrusion axes: the unit normals (F, 3) of the largest faces, no two parallel."""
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
    return cands


def _prism_along(mesh: trimesh.Trimesh, a: np.ndarray, n: np.ndarray, ext: float,
                 angle_tol: float) -> list[np.ndarray] | None:
    """The prism pieces of ``mesh`` extruded along unit axis ``a``, or ``None`` when it is not one."""
    V = np.asarray(mesh.vertices, dtype=float)
    d = n @ a
    cap = np.abs(d) > 1.0 - angle_tol
    if not np.all(cap | (np.abs(d) < angle_tol)):
        return None
    h = V @ a
    h0, h1 = float(h.min()), float(h.max())
    tol = 1e-4 * ext
    if h1 - h0 <= tol or not np.all((np.abs(h - h0) < tol) | (np.abs(h - h1) < tol)):
        return None
    top = np.nonzero(cap & (d > 0))[0]
    if len(top) == 0:
        return None
    # a basis of the cap plane
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    uv = np.stack([V @ e1, V @ e2], axis=1)
    poly_pts, poly_area = _convex_cap_polygons(uv, mesh.faces[top], ext)
    pieces = []
    for r in sorted(poly_pts):
        q = np.unique(np.round(poly_pts[r], 12), axis=0)
        base = q[:, :1] * e1 + q[:, 1:2] * e2
        pieces.append(np.concatenate([base + h0 * a, base + h1 * a]))
    vol = sum(poly_area.values()) * (h1 - h0)
    if abs(vol - abs(float(mesh.volume))) > 1e-3 * abs(float(mesh.volume)):
        return None
    return pieces


def _convex_cap_polygons(uv: np.ndarray, tri: np.ndarray, ext: float) -> tuple[dict[int, np.ndarray], dict[int, float]]:
    """The cap's triangles merged greedily into convex polygons (Hertel-Mehlhorn style).

    Args:
        uv: (V, 2) vertex coordinates in the cap plane, mm.
        tri: (T, 3) vertex indices of the cap's triangles.
        ext: the mesh's largest extent, mm (scales the tolerances).

    Returns:
        (polygon id -> its (k, 2) corner points (with repeats), polygon id -> its area mm^2).
    """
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
    while changed:  # longest shared edges first; merge while the union stays convex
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
    return poly_pts, poly_area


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
    case-study fingertips (ball cavity plus rack-tooth slots) take 5-37 pieces.

    Returns:
        List of (V_i, 3) vertex arrays (hull vertices, mm), or ``None``.
    """
    surface = _HeightField.of(mesh, axis_sign, base)
    if surface is None:
        return None
    return surface.decompose(tolerance_mm, min_patch_mm)


class _HeightField:
    """The top faces of a height-field solid in (h, y, z) coordinates, ``h = axis_sign * x``.

    Attributes:
        mesh: the solid, mm.
        axis_sign: +1 or -1 (see :func:`heightfield_pieces`).
        h: (m, 3) heights of the m top faces' corners, mm.
        hb: the base plane's height, mm.
        yz: (m, 3, 2) the corners' (y, z), mm.
        cen: (m, 2) the faces' (y, z) centroids, mm.
        sv: (k, 3) unique surface vertices (h, y, z), mm, where the tolerance is checked.
        prism_vol: (m,) volume of the prism under each face, mm^3.
        steep: (m,) whether a face is a cliff (more than 60 deg from the surface's axis).
        eps: length tolerance of the geometric tests, mm.
    """

    def __init__(self, mesh: trimesh.Trimesh, axis_sign: float, h: np.ndarray, hb: float, yz: np.ndarray,
                 area: np.ndarray, steep: np.ndarray, eps: float) -> None:
        self.mesh, self.axis_sign = mesh, axis_sign
        self.h, self.hb, self.yz = h, hb, yz
        self.cen = yz.mean(axis=1)
        # surface vertices to check (unique), in (h, y, z)
        self.sv = np.unique(np.concatenate([h.reshape(-1, 1), yz.reshape(-1, 2)], axis=1).round(9), axis=0)
        self.prism_vol = area * (h.mean(axis=1) - hb)
        self.steep = steep
        self.eps = eps
        self._tree = None

    @classmethod
    def of(cls, mesh: trimesh.Trimesh, axis_sign: float, base: float) -> _HeightField | None:
        """The height field of ``mesh`` over ``x = base``, or ``None`` when it is not one."""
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
        steep = nx[up] < 0.5  # faces of a cliff (more than 60 deg from the surface's axis)
        return cls(mesh, axis_sign, h, hb, yz, area, steep, eps)

    def tree(self):
        """KD-tree of points sampled on the surface (~0.1 mm apart), built on first use."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            mesh = self.mesh
            n = int(min(200_000, max(1000, float(mesh.area) / 0.01)))
            pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
            self._tree = cKDTree(np.concatenate([np.asarray(pts), np.asarray(mesh.vertices, dtype=float)]))
        return self._tree

    def _prism_points(self, idx: np.ndarray) -> np.ndarray:
        """The top corners of faces ``idx`` and their projections on the base, (2 * 3 n, 3) (h, y, z)."""
        top = np.concatenate([self.h[idx].reshape(-1, 1), self.yz[idx].reshape(-1, 2)], axis=1)
        bot = top.copy()
        bot[:, 0] = self.hb
        return np.concatenate([top, bot])

    def piece(self, idx: np.ndarray, tolerance_mm: float) -> tuple[np.ndarray | None, float]:
        """(hull vertices (V, 3) (h, y, z), how far the hull lies outside the solid, mm) of faces ``idx``."""
        from scipy.spatial import ConvexHull, QhullError

        eps, sv = self.eps, self.sv
        pts = np.unique(self._prism_points(idx).round(9), axis=0)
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
            pts3 = np.column_stack([self.axis_sign * top_h[inside][far], qi[:, 1], qi[:, 2]])
            dist, _ = self.tree().query(pts3)
            gap[far] = np.minimum(gap[far], dist)
        return P, float(gap.max())

    def excess(self, idx: np.ndarray) -> float:
        """Volume by which the hull of faces ``idx`` exceeds the solid under them, mm^3."""
        from scipy.spatial import ConvexHull, QhullError

        try:
            return float(ConvexHull(self._prism_points(idx)).volume) - float(self.prism_vol[idx].sum())
        except (QhullError, ValueError):
            return 0.0

    def best_cut(self, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, min_patch_mm: float):
        """The cut of rectangle ``[lo, hi]`` whose halves' hulls waste the least volume.

        Candidates: 1/4, 1/2, 3/4 of either side (longer than ``min_patch_mm``) and the cliffs'
        centroids along it (at most 12). Returns ``(cost, axis, cut, idx_a, idx_b)`` or ``None``.
        """
        cen = self.cen
        size = hi - lo
        best = None
        st = idx[self.steep[idx]]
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
                cost = self.excess(a) + self.excess(b)
                if best is None or cost < best[0] - 1e-12:
                    best = (cost, k, cut, a, b)
        return best

    def decompose(self, tolerance_mm: float, min_patch_mm: float) -> list[np.ndarray]:
        """Split the footprint recursively (see :func:`heightfield_pieces`); pieces in (x, y, z), mm."""
        pieces: list[np.ndarray] = []

        def rec(idx: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
            P, err = self.piece(idx, tolerance_mm)
            if P is None:
                return
            if err <= tolerance_mm or len(idx) <= 1 or np.max(hi - lo) <= min_patch_mm:
                pieces.append(P)
                return
            # split where the two halves' hulls waste the least volume (cliffs of an imprint
            # are found this way), among a few cuts along y and z
            best = self.best_cut(idx, lo, hi, min_patch_mm)
            if best is None:
                pieces.append(P)
                return
            _, k, cut, a, b = best
            hi1, lo2 = hi.copy(), lo.copy()
            hi1[k] = cut
            lo2[k] = cut
            rec(a, lo, hi1)
            rec(b, lo2, hi)

        cen = self.cen
        rec(np.arange(len(cen)), cen.min(axis=0), cen.max(axis=0))
        s = self.axis_sign
        return [np.column_stack([s * P[:, 0], P[:, 1], P[:, 2]]) for P in pieces]


def split_finger(
    mesh: trimesh.Trimesh, jaw: int, contact_x_mm: float, top_z_mm: float | None
) -> dict[str, trimesh.Trimesh]:
    """Cut a finger into its contact region and the rest, by two planes (exact, manifold3d).

    Regions (empty ones are left out):

    * ``"top"``: ``z > top_z_mm`` (mounting plate, upper body); skipped when ``top_z_mm`` is None;
    * ``"front"``: ``z < top_z_mm`` and on the part's side of ``x = contact_x_mm`` (left finger,
      ``jaw = JAWS["left"]`` = -1: ``x > contact_x_mm``; right finger: ``x < contact_x_mm``): the fingertip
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
    s = -1.0 if jaw == JAWS["right"] else 1.0  # normal pointing from the finger toward the part
    front, back = m.split_by_plane((s, 0.0, 0.0), s * float(contact_x_mm))
    if not front.is_empty():
        out["front"] = manifold_to_trimesh(front)
    if not back.is_empty():
        out["back"] = manifold_to_trimesh(back)
    return out




def grid_heightfield_pieces(
    surface: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    base: float,
    tolerance_mm: float,
    *,
    valid: np.ndarray | None = None,
    cell_hull: bool = False,
    min_patch_mm: float = 0.0,
    memo: dict | None = None,
) -> list[np.ndarray]:
    """Convex pieces of a gridded height field ``{(h, y, z): base <= h <= s(y, z)}`` (no search).

    ``s`` is the piecewise-linear surface through the nodes ``surface[i, j]`` at ``(y[i], z[j])``
    (each cell cut along its ``(i, j)-(i+1, j+1)`` diagonal, as :meth:`gafd.fingertip.Fingertip.to_mesh`
    does). A node rectangle becomes one piece, the convex hull of its nodes and its base corners
    (a box when it is flat within the tolerance), when that hull lies within ``tolerance_mm`` of
    the solid at every node: its height above the node, or, beside a cliff, a column within
    ``tolerance_mm`` sideways that rises to the hull's height (a distance bound; only when the
    tolerance is at least the grid step). Otherwise it is cut along the grid line whose two
    halves are fitted best by a plane each (least squares from summed-area tables: cliffs and
    creases are cut along), recursively. A rectangle no larger than ``min_patch_mm`` on both
    sides is taken whole; a single cell that still fails is its hull (``cell_hull``) or its two
    exact triangular prisms. The pieces tile the footprint and contain the solid; the tolerance
    is checked at the nodes (between nodes a hull can rise above the surface where the surface
    bends within a cell). A spherical cavity of radius R needs patches of about
    ``sqrt(8 R tolerance)``; the case-study fingertips (57 x 37-47 nodes, 0.4 mm) take 7-90
    pieces at 0.3 mm in 5-40 ms.

    Args:
        surface: (ny, nz) heights ``h`` of the nodes, mm (>= ``base`` where valid).
        y: (ny,) increasing node y, mm; z: (nz,) increasing node z, mm.
        base: the base plane's height, mm.
        tolerance_mm: largest allowed distance of a piece from the solid, mm (> 0).
        valid: optional (ny, nz) bool, the nodes where the solid exists; a cell with an invalid
            corner is left out, except its triangles whose three corners are valid.
        cell_hull: a single cell that fails the tolerance is one piece (its hull), not two.
        min_patch_mm: rectangles at most this large (mm, both sides) are taken whole.
        memo: a dict to pass to every try of a search over the tolerance on ONE height field
            (same surface, grid, base, valid, cell_hull, min_patch_mm; a dict filled for another
            field is cleared): the cuts, the hulls and their heights over the nodes do not
            depend on the tolerance, so a later try reuses them and computes only the
            rectangles it visits first. The pieces are those of a call without it.

    Returns:
        List of (V_i, 3) vertex arrays in (h, y, z), mm.
    """
    from scipy.spatial import ConvexHull, QhullError

    S = np.asarray(surface, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    ny, nz = S.shape
    ok = np.ones(S.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool) & np.isfinite(S)
    # prefix counts of invalid nodes (a rectangle is usable only when it has none)
    bad = np.zeros((ny + 1, nz + 1), dtype=np.int64)
    bad[1:, 1:] = np.cumsum(np.cumsum(~ok, axis=0), axis=1)
    Y, Z = np.meshgrid(y, z, indexing="ij")
    Sf = np.where(ok, S, base)
    pieces: list[np.ndarray] = []
    tol = float(tolerance_mm)
    if memo is not None:
        h = hashlib.sha256()
        for a in (S, y, z, ok, np.array([base, float(cell_hull), min_patch_mm])):
            h.update(np.ascontiguousarray(a).tobytes())
            h.update(str(a.shape).encode())
        if memo.get("field") != h.digest():
            memo.clear()
            memo["field"] = h.digest()
        hulls = memo.setdefault("hull", {})  # rect -> (lower bound (m, n), hull heights (m, n) or None, vertices)
        cuts = memo.setdefault("cut", {})  # rect -> (axis, local index)
    sums = memo.get("sums") if memo is not None else None
    if sums is None:
        sums = _PlaneSums(Sf, Y, Z)
        if memo is not None:
            memo["sums"] = sums

    # the highest column within ``tolerance_mm`` of each node (sideways): a piece point above a
    # node is within the tolerance of the solid when such a column reaches its height
    reach = None
    if len(y) > 1 and len(z) > 1:
        k = int(np.floor(tol / max(float(np.min(np.diff(y))), float(np.min(np.diff(z))), 1e-12) + 1e-9))
        if k >= 1:
            from scipy.ndimage import maximum_filter

            dy, dz = np.meshgrid(np.arange(-k, k + 1) * float(np.min(np.diff(y))),
                                 np.arange(-k, k + 1) * float(np.min(np.diff(z))), indexing="ij")
            reach = maximum_filter(np.where(ok, S, -np.inf), footprint=np.hypot(dy, dz) <= tol + 1e-9,
                                   mode="constant", cval=-np.inf)

    def n_bad(i0: int, i1: int, j0: int, j1: int) -> int:
        return int(bad[i1 + 1, j1 + 1] - bad[i0, j1 + 1] - bad[i1 + 1, j0] + bad[i0, j0])

    def prism(corners_yz: np.ndarray, top: np.ndarray) -> np.ndarray:
        k = len(corners_yz)
        return np.concatenate([np.column_stack([top, corners_yz]), np.column_stack([np.full(k, base), corners_yz])])

    def cell_triangles(i: int, j: int) -> None:
        a, b, c, d = (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)
        for tri in ((a, b, c), (a, c, d)):
            if all(ok[t] for t in tri):
                yz = np.array([[y[t[0]], z[t[1]]] for t in tri])
                pieces.append(prism(yz, np.array([S[t] for t in tri])))

    def cell_piece(i: int, j: int) -> np.ndarray:
        yz = np.array([[y[i], z[j]], [y[i + 1], z[j]], [y[i + 1], z[j + 1]], [y[i], z[j + 1]]])
        return prism(yz, np.array([S[i, j], S[i + 1, j], S[i + 1, j + 1], S[i, j + 1]]))

    def rect_hull(i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        yz = np.column_stack([Y[i0:i1 + 1, j0:j1 + 1].ravel(), Z[i0:i1 + 1, j0:j1 + 1].ravel()])
        top = np.column_stack([S[i0:i1 + 1, j0:j1 + 1].ravel(), yz])
        c = np.array([[base, y[i0], z[j0]], [base, y[i1], z[j0]], [base, y[i1], z[j1]], [base, y[i0], z[j1]]])
        return np.concatenate([top, c])

    def envelope_piece(i0: int, i1: int, j0: int, j1: int) -> np.ndarray | None:
        """The hull of a rectangle's nodes and base corners when it lies within the tolerance of
        the solid over every node (its height above the node, or beside a cliff the reach of a
        column, see ``reach``), else ``None``. A lower bound of the hull along the grid lines
        (:func:`_line_low`; along y first, then both: each a lower bound, so a rectangle the
        first rejects is rejected by both) rejects most failing rectangles before qhull; with
        ``memo``, the bound and the hull's height over each node are computed once per rectangle."""
        key = (i0, i1, j0, j1)
        r = S[i0:i1 + 1, j0:j1 + 1]
        rch = None if reach is None else reach[i0:i1 + 1, j0:j1 + 1]
        got = None if memo is None else hulls.get(key)
        if got is not None and got[1] is not None:  # the hull's heights are known
            return got[2] if _within(got[1], r, tol, rch, 1e-9) else None
        if got is None:
            low = _line_low(r, y[i0:i1 + 1], None)  # the bound along y alone
            if _within(low, r, tol + 1e-9, rch, 2e-9):
                low = _line_low(r, y[i0:i1 + 1], z[j0:j1 + 1], low)
        else:
            low = got[0]
        if not _within(low, r, tol + 1e-9, rch, 2e-9):  # the hull surely rises too far: no qhull
            if memo is not None:
                hulls[key] = (low, None, None)
            return None
        pts = rect_hull(i0, i1, j0, j1)
        n = r.size
        # a node no higher than the middle of its two neighbours along y or z is not a vertex
        # of the hull (it lies under their segment): leave it out of qhull's input
        drop = np.zeros(r.shape, dtype=bool)
        drop[1:-1, :] |= r[1:-1, :] <= 0.5 * (r[:-2, :] + r[2:, :])
        drop[:, 1:-1] |= r[:, 1:-1] <= 0.5 * (r[:, :-2] + r[:, 2:])
        keep = np.concatenate([~drop.ravel(), np.ones(4, dtype=bool)])
        try:
            hull = ConvexHull(pts[keep])
        except (QhullError, ValueError):
            env, verts = np.full(r.shape, -np.inf), pts
        else:
            eq = hull.equations
            upper = eq[eq[:, 0] > 1e-9]
            q = pts[:n]
            env = np.concatenate([np.min(-(q[lo:lo + 1024, 1:] @ upper[:, 1:3].T + upper[:, 3]) / upper[:, 0], axis=1)
                                  for lo in range(0, n, 1024)]).reshape(r.shape)
            verts = pts[keep][hull.vertices]
        if memo is not None:
            hulls[key] = (low, env, verts)
        return verts if _within(env, r, tol, rch, 1e-9) else None

    stack = [(0, ny - 1, 0, nz - 1)]
    while stack:
        i0, i1, j0, j1 = stack.pop()
        nb = n_bad(i0, i1, j0, j1)
        if nb == (i1 - i0 + 1) * (j1 - j0 + 1):
            continue  # nothing there
        if nb == 0:
            s = Sf[i0:i1 + 1, j0:j1 + 1]
            smin, smax = float(s.min()), float(s.max())
            if smax - smin <= tol:  # flat (within tolerance): a box
                plane = None
                err = smax - smin
            else:
                plane = envelope_piece(i0, i1, j0, j1)
                err = 0.0 if plane is not None else float("inf")
            if err <= tol:
                yz = np.array([[y[i0], z[j0]], [y[i1], z[j0]], [y[i1], z[j1]], [y[i0], z[j1]]])
                pieces.append(prism(yz, np.full(4, smax)) if plane is None else plane)
                continue
        if nb == 0 and y[i1] - y[i0] <= min_patch_mm + 1e-9 and z[j1] - z[j0] <= min_patch_mm + 1e-9:
            pieces.append(rect_hull(i0, i1, j0, j1))
            continue
        if i1 - i0 <= 1 and j1 - j0 <= 1:
            if nb == 0 and cell_hull:
                pieces.append(cell_piece(i0, j0))
            else:
                cell_triangles(i0, j0)
            continue
        cut = None if memo is None else cuts.get((i0, i1, j0, j1))
        if cut is None:
            cut = _best_cut(sums, Sf[i0:i1 + 1, j0:j1 + 1], ok[i0:i1 + 1, j0:j1 + 1], i0, i1, j0, j1,
                            float(y[i1] - y[i0]), float(z[j1] - z[j0]))
            if memo is not None:
                cuts[(i0, i1, j0, j1)] = cut
        axis, m = cut
        if axis == 0:
            stack.extend([(i0, i0 + m, j0, j1), (i0 + m, i1, j0, j1)])
        else:
            stack.extend([(i0, i1, j0, j0 + m), (i0, i1, j0 + m, j1)])
    return pieces


def _line_envelope(r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """A lower bound (m - 2, n) of the upper hull of the nodes ``(r[i, j], c[i])`` along axis 0,
    at the interior nodes ``i = 1 .. m - 2`` (``m >= 3``).

    At each interior node of a line (column of ``r``): the height at its position ``c[i]`` of the
    segment joining the highest node before it to the highest node after it (two hull points,
    so the hull's upper envelope passes there no lower).
    """
    m, n = r.shape
    k = np.arange(m)[:, None]
    left = np.maximum.accumulate(np.where(r >= np.maximum.accumulate(r, axis=0), k, 0), axis=0)  # last argmax of r[:i+1]
    rr = r[::-1]
    right = (m - 1) - np.maximum.accumulate(np.where(rr >= np.maximum.accumulate(rr, axis=0), k, 0), axis=0)[::-1]
    a, b = left[:-2], right[2:]  # strictly before / after the interior nodes 1..m-2
    flat = r.ravel()
    cols = np.arange(n)
    ha, hb = flat[a * n + cols], flat[b * n + cols]
    ca = c[a]
    return ha + (hb - ha) * (c[1:-1, None] - ca) / (c[b] - ca)


def _line_low(r: np.ndarray, cy: np.ndarray, cz: np.ndarray | None, low_y: np.ndarray | None = None) -> np.ndarray:
    """A lower bound (m, n) of the upper hull of the node rectangle ``r`` (heights (m, n) at
    ``cy`` x ``cz``, mm) over each node: :func:`_line_envelope` along both axes, the higher
    (``-inf`` on the rectangle's border, where neither applies). ``cz`` None: along y only;
    ``low_y``: that bound, already computed (it is not recomputed)."""
    m, n = r.shape
    if low_y is None:
        low = np.full(r.shape, -np.inf)
        if m >= 3:
            low[1:-1] = _line_envelope(r, cy)
    else:
        low = low_y.copy()
    if cz is not None and n >= 3:
        low[:, 1:-1] = np.maximum(low[:, 1:-1], _line_envelope(r.T, cz).T)
    return low


def _within(env: np.ndarray, r: np.ndarray, tol: float, reach: np.ndarray | None, eps: float) -> bool:
    """Whether a hull whose height over each node is ``env`` (or a lower bound of it) lies within
    ``tol`` of the solid at every node ``r``: no more than ``tol`` above it, or beside a cliff a
    column within the tolerance (``reach``, the highest column within ``tol`` sideways) rising
    to within ``eps`` of it (all (m, n), mm)."""
    far = env - r > tol
    if reach is not None:
        far &= reach < env - eps
    return not bool(far.any())


class _PlaneSums:
    """Summed-area tables of a gridded surface, to fit least-squares planes to node rectangles in O(1).

    For a rectangle of nodes, the plane ``s ~ c0 + c1 y + c2 z`` minimising the squared residuals
    and that sum (SSR) come from the rectangle's sums of ``1, y, z, y^2, yz, z^2, s, sy, sz, s^2``
    (coordinates taken about the grid's centre for conditioning).
    """

    def __init__(self, S: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> None:
        y = Y - Y.mean()
        z = Z - Z.mean()
        s = S - S.mean()
        terms = np.stack([np.ones_like(s), y, z, y * y, y * z, z * z, s, s * y, s * z, s * s])
        T = np.zeros((10, S.shape[0] + 1, S.shape[1] + 1))
        T[:, 1:, 1:] = terms.cumsum(axis=1).cumsum(axis=2)
        self.T = T

    def ssr(self, i0, i1, j0, j1) -> np.ndarray:
        """SSR of the best plane over node rectangles ``[i0, i1] x [j0, j1]`` (inclusive; arrays)."""
        T = self.T
        i0, i1, j0, j1 = (np.asarray(v, dtype=np.int64) for v in (i0, i1, j0, j1))
        t = T[:, i1 + 1, j1 + 1] - T[:, i0, j1 + 1] - T[:, i1 + 1, j0] + T[:, i0, j0]  # (10, K)
        n, sy, sz, yy, yz, zz, ss, sys_, szs, s2 = t
        # the symmetric 3x3 normal equations [[n, sy, sz], [sy, yy, yz], [sz, yz, zz]] c = (ss, sys, szs),
        # solved by cofactors (one vectorised pass over all K rectangles)
        a00, a01, a02, a11, a12, a22 = n + 1e-9, sy, sz, yy + 1e-9, yz, zz + 1e-9
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        det = a00 * c00 + a01 * c01 + a02 * c02
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        x0 = (c00 * ss + c01 * sys_ + c02 * szs) / det
        x1 = (c01 * ss + c11 * sys_ + c12 * szs) / det
        x2 = (c02 * ss + c12 * sys_ + c22 * szs) / det
        return np.maximum(s2 - (x0 * ss + x1 * sys_ + x2 * szs), 0.0)


def _best_cut(sums: _PlaneSums, s: np.ndarray, ok: np.ndarray, i0: int, i1: int, j0: int, j1: int,
              len_y: float, len_z: float) -> tuple[int, int]:
    """Where to cut the node rectangle ``[i0, i1] x [j0, j1]``: ``(axis, local node index)``.

    Of every grid line across it, the one whose two halves are fitted best by a plane each
    (least summed squared residuals, :class:`_PlaneSums`): a cliff's edge or a crease is cut
    along. A rectangle with missing nodes is cut where the solid starts or stops
    (:func:`_kink_cut`).
    """
    if not ok.all():
        return _kink_cut(s, ok, len_y, len_z)
    mi = np.arange(i0 + 1, i1)  # cuts across y (axis 0), then across z (axis 1)
    mj = np.arange(j0 + 1, j1)
    ki, kj = len(mi), len(mj)
    if ki + kj == 0:
        return _kink_cut(s, ok, len_y, len_z)
    fi = np.full(ki, 0)
    fj = np.full(kj, 0)
    c = sums.ssr(
        np.concatenate([fi + i0, mi, fj + i0, fj + i0]), np.concatenate([mi, fi + i1, fj + i1, fj + i1]),
        np.concatenate([fi + j0, fi + j0, fj + j0, mj]), np.concatenate([fi + j1, fi + j1, mj, fj + j1]))
    cost_i = c[:ki] + c[ki:2 * ki]
    cost_j = c[2 * ki:2 * ki + kj] + c[2 * ki + kj:]
    best, cost = None, np.inf
    if ki:
        k = int(np.argmin(cost_i))
        best, cost = (0, int(mi[k] - i0)), float(cost_i[k])
    if kj:
        k = int(np.argmin(cost_j))
        if best is None or float(cost_j[k]) < cost - 1e-12:
            best, cost = (1, int(mj[k] - j0)), float(cost_j[k])
    if best is None or cost <= 1e-12:
        return _kink_cut(s, ok, len_y, len_z)
    return best


def _kink_cut(s: np.ndarray, ok: np.ndarray, len_y: float, len_z: float) -> tuple[int, int]:
    """Where to cut a node rectangle of a height field: ``(axis, local node index)``.

    Along the grid line where the surface bends most (the largest summed second difference
    across the rectangle: a cliff's edge or a crease, where no plane fits both sides), or where
    the solid starts or stops (``ok`` changes); the middle of the longer side when the surface
    has no bend (a twisted cell).
    """
    n0, n1 = s.shape
    best = (-1.0, 0, 0)
    for axis, n in ((0, n0), (1, n1)):
        if n < 3:
            continue
        a = s if axis == 0 else s.T
        o = (ok if axis == 0 else ok.T).astype(np.float64)
        d2 = np.abs(a[2:] - 2.0 * a[1:-1] + a[:-2]).sum(axis=1)
        d2 += 1e6 * np.abs(o[2:] - 2.0 * o[1:-1] + o[:-2]).sum(axis=1)
        k = int(np.argmax(d2))
        if d2[k] > best[0] + 1e-12:
            best = (float(d2[k]), axis, k + 1)
    if best[0] > 1e-9:
        return best[1], best[2]
    if n1 < 3 or (n0 >= 3 and len_y >= len_z):
        return 0, (n0 - 1) // 2
    return 1, (n1 - 1) // 2
