"""The ``gafd`` command line.

Every user mistake (a bad file, key, value or option) ends as one line on stderr and exit status 2;
"designed nothing, here is why" is not a mistake and exits 0.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from gafd.errors import GafdError


def _add_part_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--units", default="mm", choices=["mm", "m", "cm", "inch"], help="unit the mesh file is stored in (default mm)")
    p.add_argument("--pose", type=int, default=0, help="stable pose index, most likely first (default 0)")
    p.add_argument("--gripper", default=None, help="shipped gripper name or YAML file (default yumi_smart_gripper)")
    p.add_argument("--finger-material", default=None, help="finger material (default tpu_95a)")
    p.add_argument("--part-material", default=None, help="part material (default aluminium)")


def _cmd_rank(args: argparse.Namespace) -> int:
    from gafd.config import DEFAULT_FINGER_MATERIAL, DEFAULT_GRIPPER, DEFAULT_PART_MATERIAL, load_gripper, load_materials
    from gafd.grasp import GraspParams, rank_grasps
    from gafd.io import write_json_atomic
    from gafd.workpiece import load_part

    gripper = load_gripper(args.gripper or DEFAULT_GRIPPER)
    mats = load_materials()
    part = load_part(
        args.part, materials=mats, units=args.units, pose=args.pose,
        material=args.part_material or DEFAULT_PART_MATERIAL, gripper=gripper,
    )
    if args.points < 10:
        raise GafdError(f"--points must be at least 10, got {args.points}")
    if args.top < 1:
        raise GafdError(f"--top must be at least 1, got {args.top}")
    params = GraspParams(n_points=args.points, top=args.top, seed=args.seed)
    res = rank_grasps(part, gripper, mats, finger_material=args.finger_material or DEFAULT_FINGER_MATERIAL, params=params)
    data = res.to_dict()
    data["gripper"] = gripper.name
    data["part_file"] = str(args.part)
    data["mass_kg"] = part.mass_kg
    print(
        f"{part.name}: {res.contact.model} contacts (mu {res.contact.mu:g}, k = {res.contact.k}), "
        f"{res.n_candidates} candidates, {res.n_feasible} feasible, {len(res.grasps)} ranked "
        f"in {res.timing_s['total']:.3f} s"
    )
    for i, g in enumerate(res.grasps):
        print(f"  #{i + 1:<2d} epsilon {g.epsilon:.5f}  opening {g.opening_mm:6.1f} mm  axis ({g.axis[0]:+.3f}, {g.axis[1]:+.3f})")
    if res.n_feasible == 0 or not res.grasps:
        for why in res.reasons.values():
            print(f"  - {why}")
    if args.json:
        write_json_atomic(args.json, data)
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``gafd``."""
    ap = argparse.ArgumentParser(prog="gafd", description="Automated multi-function finger design for parallel-jaw grippers")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("rank", help="rank the grasp sets of one part")
    r.add_argument("part", type=Path, help="mesh file (STL, OBJ, PLY, OFF, GLB/GLTF, 3MF; STEP with the step extra)")
    _add_part_options(r)
    r.add_argument("--points", type=int, default=300, help="points in the surface cloud (default 300)")
    r.add_argument("--top", type=int, default=10, help="grasp sets to return (default 10)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--json", type=Path, default=None, help="write the ranking as JSON here")
    r.set_defaults(func=_cmd_rank)

    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gafd`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return int(args.func(args) or 0)
    except GafdError as e:
        print(f"gafd {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("gafd: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
