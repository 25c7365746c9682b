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
    p.add_argument("--finger-material", default=None, help="finger material (default pla_tpu_pad: PLA finger with a TPU contact skin)")
    p.add_argument("--part-material", default=None, help="part material (default aluminium)")
    p.add_argument("--multi-body", action="store_true", help="hold a mesh file of separate bodies as one rigid part (otherwise refused)")


def _cmd_rank(args: argparse.Namespace) -> int:
    from gafd.config import DEFAULT_FINGER_MATERIAL, DEFAULT_GRIPPER, DEFAULT_PART_MATERIAL, load_gripper, load_materials
    from gafd.grasp import GraspParams, rank_grasps
    from gafd.io import write_json_atomic
    from gafd.workpiece import load_part

    gripper = load_gripper(args.gripper or DEFAULT_GRIPPER)
    mats = load_materials()
    part = load_part(
        args.part, materials=mats, units=args.units, pose=args.pose,
        material=args.part_material or DEFAULT_PART_MATERIAL, allow_multiple_bodies=args.multi_body,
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
    if part.notes:
        data["load_notes"] = part.notes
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


class _Progress:
    """One tqdm bar over the pipeline's stages (on stderr)."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="gafd", unit="stage", disable=not enabled, file=sys.stderr, leave=False)

    def __call__(self, stage: str) -> None:
        self.bar.set_description_str(stage)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _design_config_from_args(args: argparse.Namespace):
    from gafd.design_config import DesignConfig, PartSpec, load_design_config

    if args.part:
        if args.config:
            raise GafdError("give either a CONFIG or --part files, not both")
        parts = []
        for item in args.part:
            path, _, units = item.rpartition(":") if item.rsplit(":", 1)[-1] in ("mm", "m", "cm", "inch") else (item, "", args.units)
            parts.append(PartSpec(name=Path(path).stem, file=str(Path(path).resolve()), units=units, pose=args.pose, material=args.part_material or "aluminium", allow_multiple_bodies=args.multi_body))
        names = [p.name for p in parts]
        if len(set(names)) != len(names):
            parts = [p.model_copy(update={"name": f"{p.name}_{i}"}) for i, p in enumerate(parts)]
        cfg = DesignConfig(name="_".join(p.name for p in parts)[:60], parts=parts)
    else:
        cfg = load_design_config(args.config or "case_study_1")
        if args.multi_body:
            cfg = cfg.model_copy(update={"parts": [p.model_copy(update={"allow_multiple_bodies": True}) for p in cfg.parts]})
    upd = {}
    if args.gripper:
        upd["gripper"] = args.gripper
    if args.finger_material:
        upd["finger_material"] = args.finger_material
    return cfg.model_copy(update=upd) if upd else cfg


def _cmd_design(args: argparse.Namespace) -> int:
    from gafd.export import write_design
    from gafd.pipeline import run_design
    from gafd.report import design_markdown

    cfg = _design_config_from_args(args)
    out = Path(args.out) if args.out else Path("gafd-out") / cfg.name
    if out.exists() and any(out.iterdir()) and not args.force:
        raise GafdError(f"{out} exists and is not empty; pass --force to replace it")
    bar = _Progress(total=len(cfg.parts) + 4, enabled=not args.quiet)
    try:
        design = run_design(cfg, progress=bar)
    finally:
        bar.close()
    report = design.report()
    sims: dict = {}
    validate = None
    if args.validate and design.feasible:
        from gafd.validate import validate_folder

        def validate(folder: Path) -> None:
            # the pick test of the complete folder before it is committed (sim blocks in
            # report.json, PNG frames): if it fails, no folder is left behind
            sims.update(validate_folder(folder, robustness_trials=args.robustness, render=True))

    path = write_design(out, report=report, report_md=design_markdown(report), force=args.force, design=design,
                        finalize=validate)
    for p in report["parts"]:
        if p["name"] in sims:
            p["sim"] = sims[p["name"]]
    t = report["timing_s"]
    if design.feasible:
        print(f"designed {cfg.name}: {len(cfg.parts)} parts, fingers in {path} ({t.get('total', 0):.2f} s)")
    else:
        what = f"only the {next(iter(design.fingers))} finger" if len(design.fingers) == 1 else "nothing"
        where = f", in {path}" if design.fingers else ""
        print(f"designed {what} for {cfg.name}{where} ({t.get('total', 0):.2f} s); reasons:")
        for r in design.reasons:
            print(f"  - {r}")
    for p in report["parts"]:
        if "epsilon_final" in p:
            line = (f"  {p['name']:<16} epsilon {p['grasp']['epsilon']:.4f} -> final {p['epsilon_final']:.4f}  "
                    f"Ap L/R {p['contact']['left']['Ap_mm2']:.0f}/{p['contact']['right']['Ap_mm2']:.0f} mm2  "
                    f"collision-free {p.get('collision_free')}")
            if "sim" in p:
                line += f"  pick {'ok' if p['sim']['success'] else 'FAILED'}"
            print(line)
    print(f"report: {path / 'report.md'}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from gafd.validate import validate_folder

    res = validate_folder(Path(args.dir), robustness_trials=args.robustness, render=not args.no_render)
    for name, r in res.items():
        print(f"  {name:<16} success {r['success']}  slip {r['slip_mm']:.2f} mm  rotation {r['rotation_deg']:.1f} deg  "
              f"holding {r['holding_force_N']:.1f} N  robustness {r.get('robustness', {}).get('success_rate', float('nan')):.2f}")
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

    d = sub.add_parser("design", help="design multi-function fingers (default: the paper's case study 1)")
    d.add_argument("config", nargs="?", default=None, help="design YAML or shipped case study name (default case_study_1)")
    d.add_argument("--part", action="append", default=[], metavar="FILE[:UNITS]", help="a part mesh, optionally with its units (rs_can.obj:m); repeat for several parts; instead of a CONFIG")
    _add_part_options(d)
    d.add_argument("--out", default=None, help="output folder (default ./gafd-out/<name>)")
    d.add_argument("--force", action="store_true", help="replace an existing output folder")
    d.add_argument("--validate", action="store_true", help="also run the MuJoCo pick test of every part")
    d.add_argument("--robustness", type=int, default=8, help="displaced-start pick trials per part with --validate (default 8)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_design)

    v = sub.add_parser("validate", help="MuJoCo pick test of a design folder; adds a sim block per part to its report.json")
    v.add_argument("dir", help="a folder written by gafd design")
    v.add_argument("--robustness", type=int, default=8, help="displaced-start trials per part (default 8)")
    v.add_argument("--no-render", action="store_true", help="no PNG frames")
    v.set_defaults(func=_cmd_validate)

    # Commands of packages built on gafd (the agents' train/compare): entry points in the group
    # "gafd.commands", each a function taking the subparsers object. gafd itself never imports them.
    from importlib.metadata import entry_points

    for ep in entry_points(group="gafd.commands"):
        ep.load()(sub)

    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gafd`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"gafd: warning: {msg}\n"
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
