"""Benchmark of the simulated pick (gafd.sim).

Prints, for a 40 mm ball (0.05 kg) held by two fingers with a 2 mm spherical cavity:
collision geometry build time cold (empty cache) and warm (disk cache hit), model compile time,
one trial's wall time (median over ``--trials``), its simulated time and real-time factor.
Then, for every part of the case studies (designed fingers, ``run_design``): the collision
geometry (pieces per finger region, part method) and its build time cold / warm (disk cache) /
in-memory, and the trial wall time (median), simulated time and real-time factor. With
``--coacd``: CoACD's pieces, error and time per threshold on a 14 x 20 x 30 mm block with a 2 mm
deep spherical cavity (the figures :mod:`gafd.sim.decomposition` quotes without their times).
With ``--part-per-design REV``: only a seen part's collision geometry for new designs (moved
cut planes), this tree against ``gafd/sim/geometry.py`` at ``REV``. With ``--scene-build REV``: only the scene building time (``build_scene`` with the geometry
given) of this tree against ``gafd/sim/scene.py`` at git revision ``REV``, in the same process.

    python bench/bench_sim.py [--trials 5] [--sdf] [--no-case-studies] [--coacd] [--parts] [--scene-build REV]

Per case-study design it also times the fingers' collision pieces from their construction
(:func:`gafd.sim.geometry.construction_pieces`) against the old decomposition of the finger
meshes (:func:`gafd.sim.geometry.finger_geometry`, cold) in the same process; ``--parts`` times
the part collision geometry cold on every dev part and reports the worst; ``--scene-build REV``
only times ``build_scene`` against ``scene.py`` at git REV (same process, alternating).

Runs on one core (MuJoCo steps single-threaded); the cache goes to a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import trimesh  # noqa: E402


def fixtures():
    """(part, left finger, right finger, grasp frame): the ball and cavity fingers, mm."""
    r = 20.0
    ball = trimesh.creation.icosphere(subdivisions=3, radius=r)
    ball.apply_translation([0.0, 0.0, r])
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)

    def block(x0, x1):
        b = trimesh.creation.box(extents=[x1 - x0, 20.0, 30.0])
        b.apply_translation([(x0 + x1) / 2.0, 0.0, 0.0])
        return b.difference(sphere, engine="manifold")

    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, r]
    return ball, block(-32.0, -18.0), block(18.0, 32.0), T


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--part-per-design", default=None, metavar="REV",
                    help="only time a seen part's geometry for new designs against geometry.py at git REV")
    ap.add_argument("--sdf", action="store_true", help="also time collision='sdf' (slow)")
    ap.add_argument("--no-case-studies", action="store_true", help="only the ball fixture")
    ap.add_argument("--coacd", action="store_true", help="also time CoACD per threshold on a cavity block")
    ap.add_argument("--parts", action="store_true",
                    help="part collision geometry cold on every dev part (../shared/data/workpieces)")
    ap.add_argument("--scene-build", metavar="REV", help="only time build_scene against scene.py at git REV")
    args = ap.parse_args()
    if args.part_per_design:
        with tempfile.TemporaryDirectory() as tmp:
            os.environ["GAFD_CACHE"] = tmp
            part_per_design(args.part_per_design, max(args.trials, 5))
        return
    if args.scene_build:
        scene_build(args.scene_build, max(args.trials, 3), not args.no_case_studies)
        return

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["GAFD_CACHE"] = tmp
        from gafd.sim import (PickProtocol, PickSetup, build_geometry, build_scene,
                              clear_memory_cache, run_pick)

        ball, left, right, T = fixtures()
        setup = PickSetup(part_mesh=ball, part_mass_kg=0.05, finger_left=left,
                          finger_right=right, grasp_frame=T)
        protocol = PickProtocol()
        print(f"fingers: {len(left.faces)} + {len(right.faces)} triangles; "
              f"part: {len(ball.faces)} triangles")
        s = protocol.decomposition
        print(f"decomposition: coacd tolerance {s.tolerance_mm} mm -> threshold per mesh, "
              f"preprocess {s.preprocess_mode}, resolution {s.resolution}, mcts_iterations "
              f"{s.mcts_iterations}, mcts_nodes {s.mcts_nodes}, depth {s.mcts_max_depth}, "
              f"merge {s.merge}")
        clear_memory_cache()
        t0 = time.perf_counter()
        geo = build_geometry(setup, protocol)
        cold = time.perf_counter() - t0
        clear_memory_cache()
        t0 = time.perf_counter()
        geo_warm = build_geometry(setup, protocol)
        warm = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_geometry(setup, protocol)
        memo = time.perf_counter() - t0
        summ = geo.summary()
        print(f"geometry: {summ['left_pieces']} + {summ['right_pieces']} finger pieces "
              f"(threshold {summ['left_threshold']:.3g}), part {summ['part_method']} "
              f"({summ['part_pieces']} piece)")
        print(f"geometry build: cold {cold:.3f} s, warm (disk cache hit, "
              f"{geo_warm.cache_hits} hits) {warm * 1e3:.1f} ms, in-memory {memo * 1e3:.2f} ms")
        scene = build_scene(setup, protocol, geo)
        print(f"model compile: {scene.compile_time_s * 1e3:.1f} ms "
              f"(ngeom {scene.model.ngeom}, timestep {protocol.timestep_s * 1e3:g} ms)")
        run_pick(scene)  # warm-up
        results = [run_pick(scene) for _ in range(args.trials)]
        walls = [r.wall_time_s for r in results]
        r = results[0]
        wall = statistics.median(walls)
        print(f"trial: success {r.success}, slip {r.slip_mm:.2f} mm, rotation "
              f"{r.rotation_deg:.2f} deg, holding force {r.holding_force_N:.1f} N")
        print(f"trial wall time: median {wall:.3f} s (min {min(walls):.3f}, max {max(walls):.3f}) "
              f"over {len(walls)} trials; simulated {r.sim_time_s:.2f} s "
              f"({int(round(r.sim_time_s / protocol.timestep_s))} steps); real-time factor "
              f"{r.sim_time_s / wall:.1f}x; {wall / r.sim_time_s * protocol.timestep_s * 1e6:.0f} "
              "us/step")
        nopull = [run_pick(scene, PickProtocol(pull=False)).wall_time_s for _ in range(args.trials)]
        print(f"trial without pull: median {statistics.median(nopull):.3f} s")
        if args.sdf:
            p_sdf = PickProtocol(collision="sdf")
            t0 = time.perf_counter()
            sc = build_scene(setup, p_sdf)
            tc = time.perf_counter() - t0
            rs = run_pick(sc)
            print(f"sdf: compile {tc:.2f} s, trial {rs.wall_time_s:.3f} s, success {rs.success}, "
                  f"slip {rs.slip_mm:.2f} mm, rotation {rs.rotation_deg:.1f} deg")
        if args.coacd:
            coacd_thresholds()
        if not args.no_case_studies:
            case_studies(args.trials)
        if args.parts:
            dev_parts()


def coacd_thresholds() -> None:
    """CoACD on the cavity block: pieces and wall time per threshold (uncached, in this process)."""
    from gafd.sim import DecompositionSettings, collision_geometry

    box = trimesh.creation.box((14.0, 20.0, 30.0))
    ball = trimesh.creation.icosphere(3, 20.0).apply_translation((0.0, 0.0, 33.0))
    block = trimesh.boolean.difference([box, ball], engine="manifold")
    print(f"\ncoacd on a {len(block.faces)}-triangle cavity block (14 x 20 x 30 mm, 2 mm cavity)")
    runs = [(f"threshold {t:g}, mcts 20/10/2", DecompositionSettings(
        threshold=t, mcts_iterations=20, mcts_nodes=10, mcts_max_depth=2, max_pieces=None, prism=False))
        for t in (0.3, 0.05, 0.03, 0.02)]
    runs.append(("defaults (tolerance 0.4 mm)", DecompositionSettings(max_pieces=None, prism=False)))
    for label, s in runs:
        t0 = time.perf_counter()
        g = collision_geometry(block, s, use_cache=False, force_decompose=True)
        print(f"  {label}: threshold {g.threshold:.3g}, {g.n_pieces} pieces, {time.perf_counter() - t0:.2f} s")


def finger_construction_vs_decomposition(design) -> None:
    """Per finger of ``design``: its collision pieces from the construction (body boxes + fingertip
    height field, a fresh memo: a new design) against the old path in the same process
    (:func:`gafd.sim.geometry.finger_geometry` on the finger mesh, memo and disk cold)."""
    from gafd.pick_setup import finger_pieces
    from gafd.pipeline import pick_setup
    from gafd.sim.geometry import GeometryCache, construction_pieces, finger_geometry
    from gafd.body import body_boxes

    setup = pick_setup(design, next(iter(design.parts)))
    tot_new = tot_cpu = tot_old = 0.0
    for side, f in design.fingers.items():
        c = getattr(setup, f"collision_{side}")
        t0, c0 = time.perf_counter(), time.process_time()
        new = construction_pieces(body_boxes(f.params, f.fingertip), f.fingertip, cache=GeometryCache())
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        t0 = time.perf_counter()
        old = finger_geometry(c.mesh, c.jaw, c.contact_x_mm, c.top_z_mm, cache=GeometryCache(), use_cache=False)
        t_old = time.perf_counter() - t0
        tot_new, tot_cpu, tot_old = tot_new + wall, tot_cpu + cpu, tot_old + t_old
        print(f"  finger {side:<5} construction {new.n_pieces} pieces {new.regions}: {wall * 1e3:.1f} ms "
              f"(cpu {cpu * 1e3:.1f} ms); mesh path (finger_geometry, as for a design folder) {old.n_pieces} pieces {old.regions}: "
              f"{t_old:.2f} s")
    assert finger_pieces(design.fingers["left"]) is not None
    print(f"  finger geometry per new design: construction {tot_new * 1e3:.1f} ms (cpu {tot_cpu * 1e3:.1f} ms) "
          f"vs the mesh path {tot_old:.2f} s: {tot_old / max(tot_new, 1e-9):.0f}x")


def dev_parts() -> None:
    """Part collision geometry, cold (a fresh memo, no disk cache), for every dev part: method,
    pieces per slab and time, the grasp frame at the part's box centre, the fingers' reach 8 mm
    deep at each side; the worst reported."""
    import csv

    from gafd.sim.geometry import GeometryCache, part_geometry
    from gafd.workpiece import load_mesh

    folder = Path(__file__).resolve().parents[2] / "shared" / "data" / "workpieces"
    if not (folder / "MANIFEST.tsv").is_file():
        print(f"\ndev parts: {folder} not found, skipped")
        return
    print("\ndev parts: part collision geometry cold (jaw view where the fingers reach, hull between)")
    worst = (0.0, "")
    with open(folder / "MANIFEST.tsv") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    for r in rows:
        mesh = load_mesh(folder / r["file"], r["unit_in_file"], allow_multiple_bodies=True)
        mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
        c = mesh.bounds.mean(axis=0)
        T = np.eye(4)
        T[:3, 3] = c
        xl, xr = mesh.bounds[0, 0] - c[0] + 8.0, mesh.bounds[1, 0] - c[0] - 8.0
        t0, c0 = time.perf_counter(), time.process_time()
        g = part_geometry(mesh, T, xl, xr, cache=GeometryCache(), use_cache=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        worst = max(worst, (wall, r["file"]))
        print(f"  {r['file']:<26} {len(mesh.faces):>6} faces: {g.method:<6} {g.n_pieces:>3} pieces "
              f"{g.regions}; {wall:.2f} s (cpu {cpu:.2f} s)")
    print(f"  worst: {worst[1]} {worst[0]:.2f} s")


def case_studies(trials: int) -> None:
    """Trial time, real-time factor and geometry build cold/warm for the case-study parts."""
    from gafd.design_config import load_design_config
    from gafd.pipeline import pick_setup, run_design
    from gafd.sim import PickProtocol, build_geometry, build_scene, clear_memory_cache, run_pick

    protocol = PickProtocol()
    print("\ncase studies (designed fingers; geometry: contact region finely, the rest coarsely)")
    for cs in ("case_study_1", "case_study_2"):
        t0 = time.perf_counter()
        design = run_design(load_design_config(cs))
        print(f"{cs}: design {time.perf_counter() - t0:.2f} s, feasible {design.feasible}")
        finger_construction_vs_decomposition(design)
        for name in design.parts:
            setup = pick_setup(design, name)
            t0 = time.perf_counter()
            geo = build_geometry(setup, protocol)  # cold for the first part (fingers shared)
            cold = time.perf_counter() - t0
            clear_memory_cache()
            t0 = time.perf_counter()
            build_geometry(setup, protocol)
            warm = time.perf_counter() - t0
            t0 = time.perf_counter()
            build_geometry(setup, protocol)
            memo = time.perf_counter() - t0
            g = geo.summary()
            scene = build_scene(setup, protocol, geo)
            run_pick(scene)  # warm-up
            rs = [run_pick(scene) for _ in range(trials)]
            walls = [r.wall_time_s for r in rs]
            wall = statistics.median(walls)
            r = rs[0]
            print(f"  {name:<10} part {g['part_method']} ({g['part_pieces']} pieces), fingers "
                  f"L {g['left_pieces']} {g['left_regions']} R {g['right_pieces']} {g['right_regions']}")
            print(f"  {'':<10} geometry build: {cold:.2f} s ({geo.cache_hits} cache hits), warm "
                  f"(disk) {warm * 1e3:.0f} ms, in-memory {memo * 1e3:.1f} ms; compile "
                  f"{scene.compile_time_s * 1e3:.0f} ms")
            print(f"  {'':<10} trial: success {r.success}, slip {r.slip_mm:.2f} mm, rotation "
                  f"{r.rotation_deg:.2f} deg, holding {r.holding_force_N:.1f} N; wall median "
                  f"{wall:.3f} s (min {min(walls):.3f}, max {max(walls):.3f}), simulated "
                  f"{r.sim_time_s:.2f} s, real-time factor {r.sim_time_s / wall:.1f}x")


def _module_at(rev: str, rel: str, name: str):
    """``rel`` (a module file of this repository) as it was at git revision ``rev``, loaded as ``name``."""
    import importlib.util
    import subprocess

    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:{rel}"], capture_output=True,
                         text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / f"{name}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def part_per_design(rev: str, designs: int) -> None:
    """CPU time of a part's collision geometry for a new design (the fingers' cut planes moved,
    the part seen before), this tree's :func:`gafd.sim.geometry.part_geometry` against
    ``gafd/sim/geometry.py`` at ``rev``, in the same process, alternating, each with its own
    cache (memo warm from the first design; the disk cache a temporary folder each): a ball (hull), a
    slotted block (extrusion) and a block with spherical dimples (split at the fingers)."""
    from gafd.sim import geometry as now

    then = _module_at(rev, "gafd/sim/geometry.py", "geometry_at_rev")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_sim_speed import _dimpled_block, _slot_block

    print(f"part geometry per new design, CPU median of {designs} designs (first, cold, left out): "
          f"this tree vs geometry.py at {rev}")
    for label, part in (("ball (hull)", trimesh.creation.icosphere(subdivisions=3, radius=20.0)),
                        ("slotted block (prism)", _slot_block()), ("dimpled block (split)", _dimpled_block())):
        T = np.eye(4)
        T[:3, 3] = part.bounds.mean(axis=0)
        res = {}
        caches = {"now": now.GeometryCache(), "then": then.GeometryCache()}
        folders = {k: tempfile.mkdtemp(prefix=f"gafd-bench-{k}-") for k in caches}  # no disk hits across
        for i in range(designs + 1):
            for key, mod in (("now", now), ("then", then)):
                os.environ["GAFD_CACHE"] = folders[key]
                c0 = time.process_time()
                g = mod.part_geometry(part, T, -8.0 - 0.05 * i, 8.0 + 0.05 * i, cache=caches[key])
                if i:
                    res.setdefault(key, []).append(time.process_time() - c0)
                res.setdefault(key + "_pieces", g.pieces)
        same = len(res["now_pieces"]) == len(res["then_pieces"]) and all(
            np.array_equal(a, b) for a, b in zip(res["now_pieces"], res["then_pieces"]))
        a, b = statistics.median(res["now"]), statistics.median(res["then"])
        print(f"  {label:<24} {a * 1e3:7.2f} ms vs {b * 1e3:7.2f} ms, ratio {a / max(b, 1e-12):.3f}; "
              f"pieces identical: {same}")


def _scene_module_at(rev: str):
    """``gafd/sim/scene.py`` as it was at git revision ``rev``, loaded as a module of its own."""
    import importlib.util
    import subprocess

    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:gafd/sim/scene.py"], capture_output=True,
                         text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "scene_at_rev.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("scene_at_rev", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["scene_at_rev"] = mod
    spec.loader.exec_module(mod)
    return mod


def scene_build(rev: str, reps: int, with_case_studies: bool) -> None:
    """Median ``build_scene`` time (geometry given: the scene and its compile only) of this tree
    and of ``scene.py`` at ``rev``, alternating, for the cavity-ball fixture and the case-study
    parts; and the ratio."""
    from gafd.sim import PickProtocol, PickSetup, build_geometry
    from gafd.sim import scene as now

    then = _scene_module_at(rev)
    protocol = PickProtocol()
    ball, left, right, T = fixtures()
    cases = [("cavity ball", PickSetup(part_mesh=ball, part_mass_kg=0.05, finger_left=left, finger_right=right, grasp_frame=T))]
    if with_case_studies:
        from gafd.design_config import load_design_config
        from gafd.pipeline import pick_setup, run_design

        for cs in ("case_study_1", "case_study_2"):
            d = run_design(load_design_config(cs))
            cases += [(f"{cs} {n}", pick_setup(d, n)) for n in d.parts]
    print(f"scene build (geometry given), median of {reps}: this tree (MjSpec) vs scene.py at {rev}")
    total_now = total_then = 0.0
    for label, setup in cases:
        geo = build_geometry(setup, protocol)
        t_now, t_then = [], []
        for _ in range(reps):
            for mod, times in ((now, t_now), (then, t_then)):
                t0 = time.perf_counter()
                sc = mod.build_scene(setup, protocol, geo)
                times.append(time.perf_counter() - t0)
        a, b = statistics.median(t_now), statistics.median(t_then)
        total_now, total_then = total_now + a, total_then + b
        print(f"  {label:<26} ngeom {sc.model.ngeom:>3}: {a * 1e3:7.1f} ms vs {b * 1e3:7.1f} ms, ratio {a / b:.2f}")
    print(f"  {'all':<26}            {total_now * 1e3:7.1f} ms vs {total_then * 1e3:7.1f} ms, ratio {total_now / total_then:.2f}")


if __name__ == "__main__":
    main()
