"""Benchmark of the grasp stage (issue: foundation and grasp stage).

Prints, for the paper's case-study parts and real parts from ../shared/data/workpieces:
the time to rank the top 10 grasp sets from a 300-point cloud (cold: first call in the process;
warm: median of the next runs), how many exact hulls the bound-and-prune search built, and the
candidates; then ferrari_canny on 10,000 three-contact hard-finger grasps against a plain
per-grasp scipy ConvexHull loop over the same wrenches, in the same process.

    python bench/bench_grasp.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from gafd import shapes
from gafd.config import load_gripper, load_materials
from gafd.grasp import GraspParams, rank_grasps
from gafd.quality import contact_wrenches, ferrari_canny
from gafd.workpiece import load_part, make_part

WORKPIECES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "workpieces"


def bench_rank(repeat: int) -> None:
    mats = load_materials()
    g = load_gripper("yumi_smart_gripper")
    parts = [
        make_part(shapes.ball(40.0), name="ball_40mm", material="aluminium", materials=mats),
        make_part(shapes.rack_gear(), name="rack_gear_pose0", material="aluminium", materials=mats, pose=0),
        make_part(shapes.rack_gear(), name="rack_gear_pose2", material="aluminium", materials=mats, pose=2),
    ]
    for f, u in (("rs_lemon.stl", "m"), ("tm_angle_block.stl", "inch"), ("pb_diff_motor_cover.stl", "mm")):
        if (WORKPIECES / f).exists():
            parts.append(load_part(WORKPIECES / f, materials=mats, units=u, material="abs"))
    print(f"{'part':<22}{'contacts':>9}{'cands':>8}{'feasible':>9}{'hulls':>7}{'cold s':>8}{'warm s':>8}  best eps")
    for finger in ("tpu_95a", "pla"):
        for part in parts:
            times, res = [], None
            for r in range(repeat + 1):
                t = time.perf_counter()
                res = rank_grasps(part, g, mats, finger_material=finger, params=GraspParams(n_points=300, top=10, seed=r))
                times.append(time.perf_counter() - t)
            assert res is not None
            warm = statistics.median(times[1:]) if repeat else float("nan")
            print(
                f"{part.name:<22}{res.contact.model:>9}{res.n_candidates:>8}{res.n_feasible:>9}{int(res.stats.get('hulls', 0)):>7}"
                f"{times[0]:>8.3f}{warm:>8.3f}  {res.grasps[0].epsilon if res.grasps else 0:.5f}"
            )


def bench_brute_force() -> None:
    """Pruned ranking against exact epsilon for every feasible candidate (same process, same part)."""
    from gafd.contact import contact_model
    from gafd.grasp import _generate, _local_frames
    from gafd.quality import epsilon_from_wrenches
    from gafd.workpiece import point_cloud

    mats = load_materials()
    g = load_gripper("yumi_smart_gripper")
    part = make_part(shapes.ball(40.0), name="ball_40mm", material="aluminium", materials=mats)
    params = GraspParams(n_points=300, top=10)
    t = time.perf_counter()
    res = rank_grasps(part, g, mats, params=params)
    t_pruned = time.perf_counter() - t
    t = time.perf_counter()
    spec = contact_model(mats.mu("pla_tpu_pad", "aluminium"))
    rng = np.random.default_rng(params.seed)
    cloud = point_cloud(part, params.n_points, min_height_mm=g.finger_clearance_mm + params.min_tip_below_mm, seed=rng)
    cand, *_ = _generate(part, cloud, spec, g, params, rng)
    R = _local_frames(cand.axis)
    lp = np.einsum("bji,bkj->bki", R, cloud.points[cand.idx] - part.center_mass)
    ln = np.einsum("bji,bkj->bki", R, cloud.normals[cand.idx])
    w = contact_wrenches(lp, ln, spec.mu, model=spec.model, torque_scale=1 / part.r_max, torsion_mm=spec.torsion_mm)
    eps = epsilon_from_wrenches(w)
    t_brute = time.perf_counter() - t
    print(
        f"\nranking the 40 mm ball (soft, 300 points, {len(w)} feasible): pruned {t_pruned:.3f} s "
        f"({int(res.stats['hulls'])} hulls) vs brute force {t_brute:.3f} s (every hull) = x{t_brute / t_pruned:.1f}; "
        f"best {res.grasps[0].epsilon:.5f} vs true best {eps.max():.5f}"
    )


def bench_epsilon(n: int = 10_000) -> None:
    rng = np.random.default_rng(0)
    R = 20.0
    v = rng.standard_normal((n, 3, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    t = time.perf_counter()
    eps = ferrari_canny(R * v, v, 0.5, model="hard", torque_scale=1 / R)
    t_batched = time.perf_counter() - t
    w = contact_wrenches(R * v, v, 0.5, model="hard", torque_scale=1 / R)
    t = time.perf_counter()
    ref = np.zeros(n)
    for b in range(n):
        try:
            d = -ConvexHull(w[b]).equations[:, -1]
            ref[b] = max(d.min(), 0.0)
        except Exception:
            ref[b] = 0.0
    t_loop = time.perf_counter() - t
    print(
        f"\nferrari_canny, {n} hard 3-contact grasps ({(eps > 0).mean():.0%} closure): "
        f"{n / t_batched:,.0f} grasps/s batched vs {n / t_loop:,.0f} grasps/s plain scipy loop "
        f"(x{t_loop / t_batched:.1f}); max |difference| {np.abs(eps - ref).max():.1e}"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    bench_rank(a.repeat)
    bench_brute_force()
    bench_epsilon()
