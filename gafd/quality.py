"""Grasp quality: contact wrenches, the wrench-space convex hull and the Ferrari-Canny epsilon.

The wrench space is the L1 one (the sum of the contacts' normal forces is at most 1): the grasp
wrench space is the convex hull of the union of every contact's friction-cone edge wrenches.
Epsilon is the radius of the largest L2 ball about the origin inside that hull, i.e. the smallest
distance from the origin to a hull facet; it is 0 when the origin is not strictly inside (no force
or form closure).

Friction cones are m-edge pyramids inscribed in the Coulomb cone: each edge force has normal
component 1 and tangential component ``mu`` (as Dex-Net and GraspIt build them). Torques are
``(p - center) x f`` times ``torque_scale`` (1/mm): GAFD uses GraspIt's characteristic length,
``torque_scale = 1 / r_max`` with ``r_max`` the largest distance from the centre of mass to the
part's surface, so that forces and torques are both dimensionless and of the same magnitude.

Contact models (DESIGN.md): ``"frictionless"`` (one wrench per contact, along the normal),
``"hard"`` (point contact with friction: m cone edges) and ``"soft"`` (hard plus torsional
friction about the normal: two more wrenches ``(n, +-gamma n)`` with ``gamma = torsion_mm``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.spatial import ConvexHull, QhullError

ContactModel = Literal["frictionless", "hard", "soft"]

_RANK_TOL = 1e-9
_INSIDE_TOL = 1e-12
_QHULL_OPTIONS = ("Qt Q0", None)


def default_torsion_mm(mu: float, patch_radius_mm: float = 3.0) -> float:
    """Torsional friction coefficient of a soft contact, mm (torque per unit normal force).

    Uniform-pressure disc of radius ``a``: gamma = (2/3) mu a; Hertzian pressure: (3 pi / 16) mu a.
    GAFD takes the Hertzian value with ``a = patch_radius_mm``.
    """
    return 3.0 * np.pi / 16.0 * float(mu) * float(patch_radius_mm)


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents orthogonal to each unit normal.

    Args:
        normals: (..., 3) unit vectors.

    Returns:
        t1, t2: (..., 3) each; (t1, t2, n) is right-handed.
    """
    n = np.asarray(normals, dtype=float)
    # pick, per normal, the coordinate axis least aligned with it
    a = np.zeros_like(n)
    idx = np.argmin(np.abs(n), axis=-1)
    np.put_along_axis(a, idx[..., None], 1.0, axis=-1)
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    return t1, t2


def _reference_tangent(p: np.ndarray, n_in: np.ndarray, c: np.ndarray) -> np.ndarray:
    """One reference vector per grasp that moves with the grasp, (B, 3).

    The friction pyramids' first edge points along this vector's projection on each tangent plane,
    so that a rigid motion of the whole grasp (points, normals and centre) leaves epsilon
    unchanged. It is the candidate, among (p_i - p_0), the normals and (c - p_0), with the largest
    component orthogonal to the first contact's normal; for a configuration symmetric about
    that normal's line any perpendicular serves and one is taken from :func:`tangent_basis`.
    """
    a = n_in[:, 0, :]
    cand = np.concatenate([p - p[:, :1, :], n_in, (c - p[:, :1, :])], axis=1)  # (B, 2k+1, 3)
    orth = cand - np.einsum("bmi,bi->bm", cand, a)[:, :, None] * a[:, None, :]
    norms = np.linalg.norm(orth, axis=-1)
    best = norms.argmax(axis=1)
    ref = orth[np.arange(len(p)), best]
    scale = np.maximum(np.abs(cand).max(axis=(1, 2)), 1.0)
    degenerate = norms[np.arange(len(p)), best] < 1e-9 * scale
    if degenerate.any():
        ref[degenerate] = tangent_basis(a[degenerate])[0]
    return ref / np.linalg.norm(ref, axis=-1, keepdims=True)


def _covariant_basis(n_in: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent basis per contact from the grasp's reference vector, (B, k, 3) each."""
    r = np.broadcast_to(ref[:, None, :], n_in.shape)
    t1 = r - np.einsum("bki,bki->bk", r, n_in)[..., None] * n_in
    nrm = np.linalg.norm(t1, axis=-1)
    bad = nrm < 1e-9
    if bad.any():  # reference along this normal: fall back to the axis rule for that contact
        t1[bad] = tangent_basis(n_in[bad])[0]
        nrm = np.linalg.norm(t1, axis=-1)
    t1 = t1 / nrm[..., None]
    return t1, np.cross(n_in, t1)


def contact_wrenches(
    points: np.ndarray,
    normals: np.ndarray,
    mu: float,
    *,
    model: ContactModel,
    cone_edges: int = 8,
    torque_scale: float = 1.0,
    center: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    torsion_mm: float | None = None,
) -> np.ndarray:
    """The primitive contact wrenches of a batch of grasps.

    Args:
        points: (B, k, 3) contact points, mm.
        normals: (B, k, 3) OUTWARD unit surface normals at the contacts (the force acts along
            the inward normal, ``-normals``).
        mu: Coulomb friction coefficient (ignored for ``"frictionless"``).
        model: ``"frictionless"``, ``"hard"`` or ``"soft"``.
        cone_edges: m, edges of the friction pyramid.
        torque_scale: factor on torques, 1/mm.
        center: (3,) or (B, 3) point torques are taken about (the centre of mass), mm.
        torsion_mm: soft-finger torsional coefficient, mm; default :func:`default_torsion_mm`.

    Returns:
        (B, k * e, 6) wrenches [force, scaled torque], e = 1 (frictionless), m (hard), m + 2 (soft).
    """
    p = np.asarray(points, dtype=float)
    n_out = np.asarray(normals, dtype=float)
    if p.ndim != 3 or p.shape[-1] != 3 or n_out.shape != p.shape:
        raise ValueError(f"points and normals must both be (B, k, 3); got {p.shape} and {n_out.shape}")
    n_out = n_out / np.linalg.norm(n_out, axis=-1, keepdims=True)
    n_in = -n_out
    c = np.asarray(center, dtype=float)
    c = c.reshape((-1, 1, 3)) if c.ndim == 2 else c.reshape((1, 1, 3))
    r = p - c  # (B, k, 3)
    B, k, _ = p.shape
    if model == "frictionless":
        forces = n_in[:, :, None, :]  # (B, k, 1, 3)
        extra_torque = np.zeros_like(forces)
    elif model in ("hard", "soft"):
        if cone_edges < 3:
            raise ValueError(f"cone_edges must be >= 3, got {cone_edges}")
        t1, t2 = _covariant_basis(n_in, _reference_tangent(p, n_in, np.broadcast_to(c, (B, 1, 3))))
        ang = 2.0 * np.pi * np.arange(cone_edges) / cone_edges
        ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
        forces = n_in[:, :, None, :] + mu * (ca * t1[:, :, None, :] + sa * t2[:, :, None, :])
        extra_torque = np.zeros_like(forces)
        if model == "soft":
            g = default_torsion_mm(mu) if torsion_mm is None else float(torsion_mm)
            tors_f = np.repeat(n_in[:, :, None, :], 2, axis=2)
            tors_t = np.stack([g * n_in, -g * n_in], axis=2)
            forces = np.concatenate([forces, tors_f], axis=2)
            extra_torque = np.concatenate([extra_torque, tors_t], axis=2)
    else:
        raise ValueError(f"unknown contact model {model!r}: use 'frictionless', 'hard' or 'soft'")
    torques = np.cross(r[:, :, None, :], forces) + extra_torque
    w = np.concatenate([forces, torque_scale * torques], axis=-1)  # (B, k, e, 6)
    return w.reshape(B, -1, 6)


def full_rank(wrenches: np.ndarray, tol: float = _RANK_TOL) -> np.ndarray:
    """Whether each wrench set spans the 6-D wrench space.

    Args:
        wrenches: (B, M, 6).

    Returns:
        (B,) bool. Decided by the eigenvalues of W^T W relative to the largest: a rank-deficient
        set (two hard contacts, coplanar frictionless contacts) can never be closure.
    """
    w = np.asarray(wrenches, dtype=float)
    gram = np.einsum("bmi,bmj->bij", w, w)
    ev = np.linalg.eigvalsh(gram)
    return ev[:, 0] > tol * np.maximum(ev[:, -1], 1e-300)


def support_bound(wrenches: np.ndarray, directions: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Upper bound on epsilon: the smallest support value over the given unit directions.

    For a wrench hull that contains the origin, epsilon = min over unit u of h(u), with the support
    function h(u) = max_i u . w_i; any finite set of directions therefore bounds it from above.
    A bound <= 0 proves the origin is not strictly inside (epsilon 0).

    Args:
        wrenches: (B, M, 6).
        directions: (D, 6) unit directions (shared) or (B, D, 6) per grasp.

    Returns:
        bound (B,), and the index of the minimising direction (B,).
    """
    w = np.asarray(wrenches, dtype=float)
    u = np.asarray(directions, dtype=float)
    B = w.shape[0]
    bound = np.empty(B)
    arg = np.empty(B, dtype=np.int64)
    for s in range(0, B, chunk):
        ws = w[s : s + chunk]
        if u.ndim == 2:
            h = (ws.reshape(-1, 6) @ u.T).reshape(len(ws), -1, len(u)).max(axis=1)  # BLAS
        else:
            h = np.matmul(ws, np.swapaxes(u[s : s + chunk], 1, 2)).max(axis=1)
        arg[s : s + chunk] = h.argmin(axis=1)
        bound[s : s + chunk] = h.min(axis=1)
    return bound, arg


def _basic_directions(wrenches: np.ndarray) -> np.ndarray:
    """Per-grasp separating-direction guesses: -mean wrench, and +-each axis. (B, 13, 6)."""
    B = wrenches.shape[0]
    mean = wrenches.mean(axis=1)
    nrm = np.linalg.norm(mean, axis=1, keepdims=True)
    mean_dir = np.where(nrm > 0, -mean / np.maximum(nrm, 1e-300), 0.0)
    mean_dir[nrm[:, 0] == 0, 0] = 1.0
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    return np.concatenate([mean_dir[:, None, :], np.broadcast_to(axes, (B, 12, 6))], axis=1)


def hull_epsilon(wrenches: np.ndarray, n_facets: int = 1) -> tuple[float, np.ndarray | None]:
    """Exact epsilon of one wrench set by qhull, with the normals of its nearest facets.

    Args:
        wrenches: (M, 6).
        n_facets: how many of the nearest facets' normals to return.

    Returns:
        (epsilon, facet normals (<= n_facets, 6), nearest first, or None). Epsilon 0 and None where
        the set is not closure or the hull is degenerate (rank-deficient sets are never passed to
        qhull with a joggle).
    """
    hull = None
    # "Qt Q0" (triangulated, no facet merging) is ~4x faster than scipy's default options in 6-D
    # and gives the same facets on these inputs; on a precision error fall back to the default.
    for options in _QHULL_OPTIONS:
        try:
            hull = ConvexHull(wrenches, qhull_options=options) if options else ConvexHull(wrenches)
            break
        except (QhullError, ValueError):
            continue
    if hull is None:
        return 0.0, None
    eq = hull.equations  # normal . x + offset <= 0 inside
    dist = -eq[:, -1]
    if n_facets <= 1:
        near = np.array([int(np.argmin(dist))])
    else:
        near = np.argpartition(dist, min(n_facets, len(dist)) - 1)[:n_facets]
        near = near[np.argsort(dist[near])]
    if dist[near[0]] <= _INSIDE_TOL:
        return 0.0, None
    return float(dist[near[0]]), eq[near, :-1].copy()


def epsilon_from_wrenches(wrenches: np.ndarray, *, rank_tol: float = _RANK_TOL) -> np.ndarray:
    """Exact Ferrari-Canny epsilon of a batch of wrench sets.

    A vectorised rank test and a vectorised separating-direction test rule out most non-closure
    sets before any hull is built; qhull runs only for the rest.

    Args:
        wrenches: (B, M, 6).

    Returns:
        (B,) epsilon, 0 where not closure.
    """
    w = np.asarray(wrenches, dtype=float)
    eps = np.zeros(w.shape[0])
    ok = full_rank(w, rank_tol)
    if ok.any():
        idx = np.flatnonzero(ok)
        bound, _ = support_bound(w[idx], _basic_directions(w[idx]))
        idx = idx[bound > _INSIDE_TOL]
        for b in idx:
            eps[b] = hull_epsilon(w[b])[0]
    return eps


def ferrari_canny(
    points: np.ndarray,
    normals: np.ndarray,
    mu: float,
    *,
    model: ContactModel,
    cone_edges: int = 8,
    torque_scale: float = 1.0,
    center: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
    torsion_mm: float | None = None,
) -> np.ndarray:
    """Ferrari-Canny epsilon (L1 wrench space, L2 ball radius) of a batch of grasps.

    Args:
        points: (B, k, 3) contact points, mm (a single grasp (k, 3) is accepted too).
        normals: (B, k, 3) outward unit surface normals.
        mu: friction coefficient.
        model: ``"frictionless"``, ``"hard"`` or ``"soft"``.
        cone_edges: edges of the friction pyramid.
        torque_scale: factor on torques, 1/mm (GAFD uses 1 / r_max of the part).
        center: (3,) or (B, 3) torque reference (the centre of mass), mm.
        torsion_mm: soft-finger torsional coefficient, mm.

    Returns:
        (B,) epsilon (a float for a single grasp), 0 where the grasp is not force/form closure;
        rank-deficient and degenerate sets give 0, never an exception.
    """
    p = np.asarray(points, dtype=float)
    single = p.ndim == 2
    if single:
        p = p[None]
        normals = np.asarray(normals, dtype=float)[None]
    w = contact_wrenches(
        p, normals, mu, model=model, cone_edges=cone_edges, torque_scale=torque_scale,
        center=center, torsion_mm=torsion_mm,
    )
    eps = epsilon_from_wrenches(w)
    return float(eps[0]) if single else eps


def gaussian_directions(n: int, dim: int = 6, seed: int = 0) -> np.ndarray:
    """n random unit directions in R^dim, uniform on the sphere in distribution, (n, dim).

    Seeded standard-normal samples, each normalised to unit length (not a lattice: the name says
    what it draws).
    """
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, dim))
    return u / np.linalg.norm(u, axis=1, keepdims=True)
