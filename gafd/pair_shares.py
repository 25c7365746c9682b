"""Pair shares of every two grasp candidates of a job in one batched pass (the v1 observation).

:func:`gafd.multifunction.pair_retention` gives, for part A merged first and part B after it on
one jaw, the share of each part's own-fingertip projected contact area Ap that the two-part
merge leaves. It casts both parts on A's face grid for every pair: ~20 ms per ordered pair at
the design resolution (0.4 mm), so a 6-part task with 4 slots per part (480 ordered slot pairs)
takes seconds. Here each candidate is cast ONCE per jaw on a fixed lattice of its gripper frame
(:func:`candidate_casts`: spacing ``res_mm``, 1 mm by default, wide enough for any face window
near the grasp centre), and the merges of all pairs run as array operations on windows cut from
those lattices (:func:`pair_shares_batched`). Differences from the exact figure: the face window
is centred on the lattice node nearest A's contact (at most ``res_mm / 2`` off), the grid is
coarser, and each share is taken against the candidate's own Ap on the same lattice (so a share
of an unchanged fingertip is exactly 1). The same steps as the merge otherwise: carve the blank
with A (the step rule), place B ``delta_mm`` beyond the surface at A's contact node, carve, apply
the floor rule, close each part until first touch, sum the touching nodes' areas.

Measured against ``pair_retention`` in ``tests/test_pair_shares.py`` (agreement) and
``bench/bench_env.py`` (time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import minimum_filter

from gafd.errors import InfeasibleDesign
from gafd.fingertip import FingertipParams, cast_part, jaw_contact, part_in_gripper_frame, table_z
from gafd.grasp_set import JAWS, GraspSet

__all__ = ["CandidateCasts", "candidate_casts", "pair_shares_batched"]

#: how far beyond half the face the lattice reaches (a contact centroid off the TCP), mm
LATTICE_MARGIN_MM = 8.0


@dataclass(frozen=True)
class CandidateCasts:
    """One grasp candidate's part cast on each jaw's lattice (gripper frame of its grasp).

    Attributes:
        u: (2, L, L) float32 jaw-local depth of the part along the jaw's closing direction at
            lattice node (y_i, z_k), inf where the ray misses, mm; jaw 0 left, 1 right.
        u_contact: (2,) jaw-local depth of the jaw's contact reference (NaN: no contact there), mm.
        c_yz: (2, 2) the jaw's contact centroid (y, z), gripper frame, mm (NaN: none).
        table_z: height of the table in the gripper frame, mm.
        res_mm: lattice spacing, mm; node i is at ``(i - (L - 1) / 2) * res_mm`` on both axes.
    """

    u: np.ndarray
    u_contact: np.ndarray
    c_yz: np.ndarray
    table_z: float
    res_mm: float


def lattice(fp: FingertipParams, res_mm: float) -> np.ndarray:
    """(L,) lattice node coordinates, mm, symmetric about 0."""
    half = 0.5 * max(fp.face_width_mm, fp.face_height_mm) + LATTICE_MARGIN_MM
    n = int(np.ceil(half / res_mm))
    return res_mm * np.arange(-n, n + 1, dtype=float)


def candidate_casts(mesh, grasp: GraspSet, fp: FingertipParams, res_mm: float = 1.0) -> CandidateCasts:
    """Cast a part (world frame, in its pose) on both jaws' lattices of a grasp's gripper frame.

    Args:
        mesh: the part mesh, world frame, mm.
        grasp: the candidate grasp.
        fp: fingertip parameters (face size sets the lattice extent).
        res_mm: lattice spacing, mm (> 0).
    """
    if not res_mm > 0:
        raise ValueError(f"res_mm must be > 0, got {res_mm}")
    g = lattice(fp, res_mm)
    mesh_g = part_in_gripper_frame(mesh, grasp)
    u = np.full((2, len(g), len(g)), np.inf, np.float32)
    u_c = np.full(2, np.nan)
    c_yz = np.full((2, 2), np.nan)
    for k, j in enumerate(JAWS.values()):
        try:
            c, uc = jaw_contact(grasp, j)
        except InfeasibleDesign:
            continue
        u[k] = cast_part(mesh_g, j, g, g).u_hit.astype(np.float32)
        u_c[k], c_yz[k] = uc, c
    return CandidateCasts(u, u_c, c_yz, table_z(grasp), float(res_mm))


def _carve(u: np.ndarray, cap: np.ndarray | float, res_mm: float, max_slope: float = 2.0) -> np.ndarray:
    """:func:`gafd.fingertip.carve_surface` on a batch (P, ny, nz)."""
    s = np.minimum(u, cap)
    low = minimum_filter(s, size=(1, 3, 3), mode="nearest")
    with np.errstate(invalid="ignore"):
        step = (s - low) > max_slope * res_mm
    return np.where(step, low, s)


def _touch_area(surface: np.ndarray, u: np.ndarray, w: np.ndarray, tol: float) -> np.ndarray:
    """(P,) area of the nodes where each part touches its surface after closing to first touch, mm^2."""
    gap = u - surface
    gap = np.where(np.isfinite(gap), gap, np.inf)
    adv = gap.reshape(len(gap), -1).min(axis=1)
    mask = gap <= (adv + tol)[:, None, None]
    area = (mask * w).reshape(len(gap), -1).sum(axis=1)
    return np.where(np.isfinite(adv), area, 0.0)


def pair_shares_batched(
    casts: Sequence[Sequence[CandidateCasts | None]], fp: FingertipParams, delta_mm: float, *,
    max_parts: int, k: int,
) -> np.ndarray:
    """(2, N, K, N, K, 2) float32 shares ``r[jaw, i, s, j, t, who]``: part i at slot s merged
    first, part j at slot t after it, who 0 = i's share of its own Ap, 1 = j's (0 padding and
    where the pair cannot share the jaw). The layout of :func:`gafd.candidates.pair_shares`.

    Args:
        casts: per part, per slot, its :class:`CandidateCasts` (None: a slot whose fingertips
            cannot be built), all on one lattice.
        fp: fingertip parameters (face, imprint, thickness, floor, tolerance, table clearance).
        delta_mm: the merge's placement gap, mm.
        max_parts, k: N and K of the output.
    """
    out = np.zeros((2, max_parts, k, max_parts, k, 2), np.float32)
    flat = [(i, s, c) for i, row in enumerate(casts) for s, c in enumerate(row) if c is not None]
    if not flat:
        return out
    res = flat[0][2].res_mm
    L = flat[0][2].u.shape[1]
    half = (L - 1) // 2
    hy = int(np.floor(fp.face_width_mm / (2 * res) + 0.5))
    hz = int(np.floor(fp.face_height_mm / (2 * res) + 0.5))
    part = np.array([i for i, _, _ in flat])
    slot = np.array([s for _, s, _ in flat])
    U = np.stack([c.u for _, _, c in flat])  # (C, 2, L, L)
    uc = np.stack([c.u_contact for _, _, c in flat])  # (C, 2)
    cyz = np.stack([c.c_yz for _, _, c in flat])  # (C, 2, 2)
    tz = np.array([c.table_z for _, _, c in flat])
    a_idx, b_idx = np.nonzero(part[:, None] != part[None, :])
    # the own-fingertip pairs (a, a) give each candidate's Ap on the same lattice
    own = np.arange(len(flat))
    A_all = np.concatenate([a_idx, own])
    B_all = np.concatenate([b_idx, own])
    wy = np.ones(2 * hy + 1)
    wz = np.ones(2 * hz + 1)
    wy[[0, -1]] = wz[[0, -1]] = 0.5
    w0 = np.outer(wy, wz) * res**2
    for k_jaw in range(2):
        ok = np.isfinite(uc[A_all, k_jaw]) & np.isfinite(uc[B_all, k_jaw])
        a, b = A_all[ok], B_all[ok]
        if len(a) == 0:
            continue
        cy = np.rint(cyz[a, k_jaw, 0] / res).astype(int) + half
        cz = np.rint(cyz[a, k_jaw, 1] / res).astype(int) + half
        rows = cy[:, None] + np.arange(-hy, hy + 1)  # (P, ny)
        cols = cz[:, None] + np.arange(-hz, hz + 1)  # (P, nz)
        inside = ((rows >= 0) & (rows < L))[:, :, None] & ((cols >= 0) & (cols < L))[:, None, :]
        rows_c, cols_c = np.clip(rows, 0, L - 1), np.clip(cols, 0, L - 1)
        Ua = U[a, k_jaw][np.arange(len(a))[:, None, None], rows_c[:, :, None], cols_c[:, None, :]]
        Ub = U[b, k_jaw][np.arange(len(a))[:, None, None], rows_c[:, :, None], cols_c[:, None, :]]
        z_node = (cols - half) * res  # (P, nz) gripper-frame z of each column
        z_min = np.maximum(tz[a], tz[b]) + fp.min_height_above_table_mm
        face = inside & (z_node >= (z_min[:, None] - 1e-9))[:, None, :]
        centre_ok = face[:, hy, hz]
        Ua = np.where(face, Ua, np.inf)
        Ub = np.where(face, Ub, np.inf)
        w = np.where(face, w0, 0.0)
        u_front = uc[a, k_jaw] + fp.imprint_mm
        u_base = u_front - fp.tip_thickness_mm
        s = _carve(Ua, u_front[:, None, None], res)
        shift = s[:, hy, hz] - uc[b, k_jaw] - delta_mm
        same = a == b
        sb = _carve(Ub + shift[:, None, None], np.inf, res)
        s = np.where(same[:, None, None], s, np.minimum(s, sb))
        s = np.maximum(s, (u_base + fp.min_floor_mm)[:, None, None])
        area_a = _touch_area(s, Ua, w, fp.contact_tol_mm)
        area_b = _touch_area(s, Ub, w, fp.contact_tol_mm)
        area_a = np.where(centre_ok, area_a, 0.0)
        area_b = np.where(centre_ok, area_b, 0.0)
        ap0 = np.zeros(len(flat))
        ap0[a[same]] = area_a[same]
        pa, pb = a[~same], b[~same]
        with np.errstate(invalid="ignore", divide="ignore"):
            ra = np.where(ap0[pa] > 0, area_a[~same] / ap0[pa], 0.0)
            rb = np.where(ap0[pb] > 0, area_b[~same] / ap0[pb], 0.0)
        out[k_jaw, part[pa], slot[pa], part[pb], slot[pb], 0] = np.clip(ra, 0.0, 1.0)
        out[k_jaw, part[pa], slot[pa], part[pb], slot[pb], 1] = np.clip(rb, 0.0, 1.0)
    return out
