"""The ``gafd`` command line.

Every user mistake (a bad file, key, value or option) ends as one line on stderr and exit status 2;
"designed nothing, here is why" is not a mistake and exits 0.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from gafd.errors import GafdError
from gafd.parallel import add_ray_option

#: The units a part's mesh file may be stored in (``--units``, ``--part FILE:UNITS``); the same as
#: :class:`gafd.design_config.PartSpec`'s ``units`` (a test holds them equal; kept here so that
#: building the parser imports nothing heavy).
PART_UNITS = ("mm", "m", "cm", "inch")
#: Most displaced-start pick trials per part (``--robustness``); each is a MuJoCo pick.
MAX_ROBUSTNESS = 1000


class UsageError(GafdError):
    """A command-line option that is malformed, out of range or contradicts another."""


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (no usage block) and raise :class:`UsageError`,
    so that :func:`main` reports them like every other user mistake."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


def check_range(flag: str, value: float, lo: float | None = None, hi: float | None = None, *, above: float | None = None) -> None:
    """Refuse an option value that is not finite or lies outside ``[lo, hi]`` (either end may be
    left open; ``above`` is a strict lower bound instead of ``lo``).

    Raises:
        UsageError: naming the flag, the limits and the value.
    """
    import math

    if isinstance(value, float) and not math.isfinite(value):
        raise UsageError(f"{flag} must be a finite number, got {value}")
    low = f"at least {lo}" if lo is not None else f"more than {above}" if above is not None else None
    if lo is not None and hi is not None:
        want = f"from {lo} to {hi}"
    elif low is not None and hi is not None:
        want = f"{low} and at most {hi}"
    else:
        want = low or f"at most {hi}"
    if (lo is not None and value < lo) or (above is not None and value <= above) or (hi is not None and value > hi):
        raise UsageError(f"{flag} must be {want}, got {value}")


def check_seed(flag: str, value: int | None) -> None:
    """Refuse a seed outside :data:`gafd.design_config.SEED_RANGE` (None: not given)."""
    from gafd.design_config import SEED_RANGE

    if value is not None:
        check_range(flag, value, *SEED_RANGE)


def _add_part_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--units", default="mm", choices=PART_UNITS, help="unit the mesh file is stored in (default mm)")
    p.add_argument("--pose", type=int, default=0, help="stable pose index, most likely first (default 0)")
    p.add_argument("--gripper", default=None, help="shipped gripper name or YAML file (default yumi_smart_gripper)")
    p.add_argument("--finger-material", default=None, help="finger material (default pla_tpu_pad: PLA finger with a TPU contact skin)")
    p.add_argument("--part-material", default=None, help="part material (default aluminium)")
    p.add_argument("--multi-body", action="store_true", help="hold a mesh file of separate bodies as one rigid part (otherwise refused)")


def _cmd_rank(args: argparse.Namespace) -> int:
    from gafd.config import DEFAULT_FINGER_MATERIAL, DEFAULT_GRIPPER, DEFAULT_PART_MATERIAL, load_gripper, load_materials
    from gafd.design_config import N_POINTS_RANGE, TOP_RANGE
    from gafd.grasp import GraspParams, rank_grasps
    from gafd.io import check_output_file, write_json_atomic
    from gafd.workpiece import load_part

    check_range("--points", args.points, *N_POINTS_RANGE)
    check_range("--top", args.top, *TOP_RANGE)
    check_range("--pose", args.pose, 0)
    check_seed("--seed", args.seed)
    if args.json is not None:
        check_output_file(args.json, force=args.force, flag="--json")
    gripper = load_gripper(args.gripper or DEFAULT_GRIPPER)
    mats = load_materials()
    part = load_part(
        args.part, materials=mats, units=args.units, pose=args.pose,
        material=args.part_material or DEFAULT_PART_MATERIAL, allow_multiple_bodies=args.multi_body,
    )
    params = GraspParams(n_points=args.points, top=args.top, seed=args.seed, grasp_type=args.grasp_type)
    res = rank_grasps(part, gripper, mats, finger_material=args.finger_material or DEFAULT_FINGER_MATERIAL, params=params)
    data = res.to_dict()
    data["gripper"] = gripper.name
    data["part_file"] = str(args.part)
    data["mass_kg"] = part.mass_kg
    if part.notes:
        data["load_notes"] = part.notes
    print(
        f"{part.name}: {res.contact.model} contacts (mu {res.contact.mu:g}, k = {res.contact.k}), "
        f"{res.n_candidates} candidates, {res.n_feasible} feasible"
        + (f" (internal: {res.n_internal_candidates} candidates, {res.n_internal_feasible} feasible)" if res.n_internal_candidates else "")
        + f", {len(res.grasps)} ranked in {res.timing_s['total']:.3f} s"
    )
    for i, g in enumerate(res.grasps):
        kind = "internal" if g.internal else "external"
        print(f"  #{i + 1:<2d} {kind}  epsilon {g.epsilon:.5f}  opening {g.opening_mm:6.1f} mm  axis ({g.axis[0]:+.3f}, {g.axis[1]:+.3f})")
    if not res.grasps:
        for why in res.reasons.values():
            print(f"  - {why}")
    if args.json:
        write_json_atomic(args.json, data, force=args.force)
        print(f"wrote {args.json}")
    return 0


class _Progress:
    """One tqdm bar over the pipeline's stages (on stderr; only when stderr is a terminal, so a
    log or a pipe gets no carriage-return redraws)."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="gafd", unit="stage", disable=None if enabled else True, file=sys.stderr, leave=False)

    def __call__(self, stage: str) -> None:
        self.bar.set_description_str(stage)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _part_spec(item: str, args: argparse.Namespace):
    """The :class:`~gafd.design_config.PartSpec` of one ``--part FILE[:UNITS]``."""
    from pydantic import ValidationError

    from gafd.config import DEFAULT_PART_MATERIAL, format_validation_error
    from gafd.design_config import PartSpec

    path, units = item, args.units
    head, sep, tail = item.rpartition(":")
    if sep and tail in PART_UNITS:
        path, units = head, tail
    elif sep and head and not Path(item).exists() and Path(head).exists():
        raise UsageError(f"--part {item}: unknown units {tail!r}; use one of {', '.join(PART_UNITS)}")
    if not path.strip():
        raise UsageError(f"--part {item!r}: no file name; give --part FILE or --part FILE:UNITS")
    try:
        return PartSpec(name=Path(path).stem or "part", file=str(Path(path).resolve()), units=units, pose=args.pose,
                        material=args.part_material or DEFAULT_PART_MATERIAL, allow_multiple_bodies=args.multi_body)
    except ValidationError as e:
        raise UsageError(format_validation_error(e, f"--part {item}")) from None


def _design_config_from_args(args: argparse.Namespace):
    from gafd.design_config import DesignConfig, load_design_config

    if args.part:
        if args.config:
            raise UsageError("give either a CONFIG or --part files, not both")
        parts = [_part_spec(item, args) for item in args.part]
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
    from gafd.export import step_available
    from gafd.export_pool import ExportPool
    from gafd.io import check_output_dir

    check_range("--pose", args.pose, 0)
    check_range("--robustness", args.robustness, 0, MAX_ROBUSTNESS)
    if args.max_attempts is not None:
        from gafd.design_config import MAX_ATTEMPTS_RANGE

        check_range("--max-attempts", args.max_attempts, *MAX_ATTEMPTS_RANGE)
        if args.one_shot:
            raise UsageError("give either --one-shot or --max-attempts, not both (the one-shot rule builds one design)")
    cfg = _design_config_from_args(args)
    if args.out is None and (Path(cfg.name).name != cfg.name or cfg.name in (".", "..")):
        raise UsageError(f"the design name {cfg.name!r} is not a plain folder name, so it cannot name the default output folder: give --out")
    out = Path(args.out) if args.out is not None else Path("gafd-out") / cfg.name
    check_output_dir(out, force=args.force, flag="--out", marker="report.json")
    # the export's workers start now: they import OpenCascade and matplotlib while the design runs
    with ExportPool(step=not args.no_step and step_available(), pictures=True) as pool:
        return _design_and_write(args, cfg, out, pool)


def _design_and_write(args: argparse.Namespace, cfg, out: Path, pool) -> int:
    from gafd.export import write_design
    from gafd.pipeline import run_design
    from gafd.report import design_markdown

    bar = _Progress(total=len(cfg.parts) + 4, enabled=not args.quiet)
    try:
        design = run_design(cfg, progress=bar, policy="paper_greedy" if args.one_shot else None, max_attempts=args.max_attempts)
    finally:
        bar.close()
    report = design.report()
    if design.fingers:
        from gafd.printcheck import check_design

        t0 = time.perf_counter()
        report["print_check"] = check_design(design)
        report["print_check"]["time_s"] = round(time.perf_counter() - t0, 4)
    sims: dict = {}
    validate = None
    if args.validate and design.feasible:
        from gafd.validate import validate_folder

        def validate(folder: Path) -> None:
            # the pick test of the complete folder before it is committed (sim blocks in
            # report.json, PNG frames): if it fails, no folder is left behind
            sims.update(validate_folder(folder, robustness_trials=args.robustness, render=True))

    path = write_design(out, report=report, report_md=design_markdown(report), force=args.force, design=design,
                        finalize=validate, step=not args.no_step, pool=pool)
    for p in report["parts"]:
        if p["name"] in sims:
            p["sim"] = sims[p["name"]]
    t = report["timing_s"]
    attempts = report.get("attempts", [])
    if len(attempts) > 1:
        print(f"the paper's loop built {len(attempts)} designs ({report['loop']['stopped']}):")
        for a in attempts:
            choice = ", ".join(f"{n} #{i + 1}" for n, i in a["choices"].items())
            why = "feasible" if a["feasible"] else "; ".join(a["reasons"])
            print(f"  attempt {a['index'] + 1}: {choice}: {why}")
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

    check_range("--robustness", args.robustness, 0, MAX_ROBUSTNESS)
    res = validate_folder(Path(args.dir), robustness_trials=args.robustness, render=not args.no_render)
    for name, r in res.items():
        print(f"  {name:<16} success {r['success']}  slip {r['slip_mm']:.2f} mm  rotation {r['rotation_deg']:.1f} deg  "
              f"holding {r['holding_force_N']:.1f} N  robustness {r.get('robustness', {}).get('success_rate', float('nan')):.2f}")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    folder = Path(args.dir)
    page = folder / "report.html"
    if not folder.is_dir():
        raise UsageError(f"{folder} is not a folder: give a design folder written by gafd design")
    if not page.is_file():
        raise UsageError(f"{folder} has no report.html: give a folder written by gafd design (or run gafd validate {folder})")
    if args.serve is None:
        import webbrowser

        url = page.resolve().as_uri()
        if not webbrowser.open(url):
            print(f"no web browser found here; open {url} in one, or serve the folder with: gafd view {folder} --serve")
        else:
            print(f"opened {url}")
        return 0
    check_range("--serve", args.serve, 1, 65535)
    import functools
    import http.server

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    with http.server.ThreadingHTTPServer((args.host, int(args.serve)), handler) as srv:
        host, port = srv.server_address[:2]
        print(f"serving {folder} at http://{host}:{port}/report.html (Ctrl-C stops)", flush=True)
        try:
            srv.serve_forever()
        except KeyboardInterrupt:
            print("stopped")
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from gafd.batch import run_batch

    check_range("--jobs", args.jobs, 1)
    bars: list = []  # made at the first finished job, so that an error before any work is the only line

    def progress(done: int, total: int) -> None:
        if not bars:
            from tqdm import tqdm

            bars.append(tqdm(total=total, desc="gafd batch", unit="job", file=sys.stderr))
        bars[0].update(done - bars[0].n)

    try:
        res = run_batch(args.jobs_file, args.out, jobs=args.jobs, ray=args.ray, force=args.force, step=not args.no_step,
                        pictures=not args.no_pictures, progress=None if args.quiet else progress)
    finally:
        for b in bars:
            b.close()
    for r in res["jobs"]:
        print(f"  {r['name']:<24} " + (f"error: {r['error']}" if r["error"] else f"feasible {r['feasible']}  {len(r['parts'])} parts  "
                                        f"{r['time_s']:.1f} s  {r['folder']}"))
    print(f"{res['n_jobs']} jobs ({res['n_feasible']} feasible, {res['n_failed']} failed) in {res['seconds']:.1f} s; "
          f"summary: {Path(args.out) / 'batch.md'}")
    return 1 if res["n_failed"] else 0


def _cmd_cache(args: argparse.Namespace) -> int:
    from gafd.sim.diskcache import DiskCache

    mb = lambda b: f"{b / 2**20:.1f} MB"  # noqa: E731
    cache = DiskCache()
    if args.action == "info":
        st = cache.stats()
        print(f"path: {st.path}\nentries: {st.entries}\nsize: {mb(st.bytes)}\n"
              f"limit: {mb(st.limit_bytes)} (GAFD_CACHE_MAX_MB; least recently used entries are removed past it)")
        return 0
    if not args.yes:
        st = cache.stats()
        raise UsageError(f"clear removes {st.entries} entries ({mb(st.bytes)}) from {st.path}; pass --yes to do it")
    st = cache.clear()
    print(f"removed {st.entries} entries ({mb(st.bytes)}) from {st.path}")
    return 0


def _cmd_doctor(args: argparse.Namespace) -> int:
    from gafd.doctor import diagnose, doctor_lines
    from gafd.io import check_output_file, write_json_atomic

    check_range("--pose", args.pose, 0)
    if args.json is not None:
        check_output_file(args.json, force=args.force, flag="--json")
    if not Path(args.part).is_file():
        raise UsageError(f"{args.part}: no such file (give a part's mesh file)")
    d = diagnose(args.part, units=args.units, pose=args.pose, gripper=args.gripper, part_material=args.part_material,
                 finger_material=args.finger_material, allow_multiple_bodies=args.multi_body)
    for line in doctor_lines(d):
        print(line)
    if args.json:
        write_json_atomic(args.json, d, force=args.force)
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``gafd``."""
    ap = _Parser(prog="gafd", description="Automated multi-function finger design for parallel-jaw grippers")
    sub = ap.add_subparsers(dest="command", required=True)

    r = sub.add_parser("rank", help="rank the grasp sets of one part")
    r.add_argument("part", type=Path, help="mesh file (STL, OBJ, PLY, OFF, GLB/GLTF, 3MF; STEP with the step extra)")
    _add_part_options(r)
    r.add_argument("--points", type=int, default=300, help="points in the surface cloud, 10 to 5000 (default 300)")
    r.add_argument("--top", type=int, default=10, help="grasp sets to return, 1 to 100 (default 10)")
    r.add_argument("--seed", type=int, default=0, help="seed of the point cloud and the sampling, 0 to 2**32-1 (default 0)")
    r.add_argument("--grasp-type", default="auto", choices=("auto", "external", "internal"),
                   help="grasp sets to rank: both types in one list (auto, default), or external / internal only")
    r.add_argument("--json", type=Path, default=None, help="write the ranking as JSON here")
    r.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    r.set_defaults(func=_cmd_rank)

    d = sub.add_parser("design", help="design multi-function fingers (default: the paper's case study 1)")
    d.add_argument("config", nargs="?", default=None, help="design YAML or shipped case study name (default case_study_1)")
    d.add_argument("--part", action="append", default=[], metavar="FILE[:UNITS]", help="a part mesh, optionally with its units (rs_can.obj:m); repeat for several parts; instead of a CONFIG")
    _add_part_options(d)
    d.add_argument("--out", default=None, help="output folder (default ./gafd-out/<name>)")
    d.add_argument("--force", action="store_true", help="replace an existing output folder (one gafd design wrote: it holds report.json)")
    d.add_argument("--validate", action="store_true", help="also run the MuJoCo pick test of every part")
    d.add_argument("--robustness", type=int, default=8, help="displaced-start pick trials per part with --validate, 0 to 1000 (default 8)")
    d.add_argument("--one-shot", action="store_true", help="the paper's one-shot rule (policy paper_greedy): build the best-epsilon design only, no retry")
    d.add_argument("--max-attempts", type=int, default=None, help="most designs the paper's loop builds, 1 to 1000 (default: the config's loop.max_attempts, 20)")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.add_argument("--no-step", action="store_true", help="do not write fingers.step (written when the step extra is installed)")
    d.set_defaults(func=_cmd_design)

    b = sub.add_parser("batch", help="design many jobs (a YAML list of design configs) in parallel or on Ray; batch.json/batch.md")
    b.add_argument("jobs_file", metavar="JOBS.yaml", help="YAML list: design YAML paths, case-study names or inline design configs")
    b.add_argument("--out", required=True, help="batch folder: a design folder per job, batch.json, batch.md")
    b.add_argument("--force", action="store_true", help="replace an earlier batch in --out (a folder holding batch.json)")
    b.add_argument("--jobs", type=int, default=1, help="worker processes (jobs in parallel; same results for any number)")
    add_ray_option(b)
    b.add_argument("--no-step", action="store_true", help="do not write fingers.step")
    b.add_argument("--no-pictures", action="store_true", help="do not render the PNG pictures")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_cmd_batch)

    dr = sub.add_parser("doctor", help="why one part is easy or hard to grip: stroke, payload, poses, contact, grasp sets, body")
    dr.add_argument("part", type=Path, help="mesh file (STL, OBJ, PLY, OFF, GLB/GLTF, 3MF; STEP with the step extra)")
    _add_part_options(dr)
    dr.add_argument("--json", type=Path, default=None, help="also write the diagnosis as JSON here")
    dr.add_argument("--force", action="store_true", help="overwrite an existing --json file")
    dr.set_defaults(func=_cmd_doctor)

    v = sub.add_parser("validate", help="MuJoCo pick test of a design folder; adds a sim block per part to its report.json")
    v.add_argument("dir", help="a folder written by gafd design")
    v.add_argument("--robustness", type=int, default=8, help="displaced-start trials per part, 0 to 1000 (default 8)")
    v.add_argument("--no-render", action="store_true", help="no PNG frames")
    v.set_defaults(func=_cmd_validate)

    w = sub.add_parser("view", help="open a design folder's report.html in a web browser, or serve the folder")
    w.add_argument("dir", help="a folder written by gafd design")
    w.add_argument("--serve", type=int, nargs="?", const=8000, default=None, metavar="PORT",
                   help="serve the folder over HTTP instead (default port 8000), e.g. for a browser on another machine")
    w.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1: this machine only, reach it through an SSH tunnel; "
                        "0.0.0.0 serves every network the machine is on)")
    w.set_defaults(func=_cmd_view)


    c = sub.add_parser("cache", help="the collision-geometry cache on disk ($GAFD_CACHE, default ~/.cache/gafd): info, clear")
    c.add_argument("action", choices=("info", "clear"), help="info: folder, entries, size, limit; clear: remove every entry")
    c.add_argument("--yes", action="store_true", help="with clear: really remove the entries")
    c.set_defaults(func=_cmd_cache)

    _add_plugin_commands(sub)
    return ap


def _add_plugin_commands(sub: argparse._SubParsersAction) -> None:
    """Commands of packages built on gafd (the agents' train/compare): entry points in the group
    "gafd.commands", each a function taking the subparsers object. gafd itself never imports them.
    A plugin that cannot be loaded or fails to add its commands is one warning line on stderr;
    the other commands still work."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="gafd.commands"):
        try:
            ep.load()(sub)
        except Exception as e:  # a broken plugin must not break `gafd design`
            why = _one_line(f"{type(e).__name__}: {e}")[:300]
            print(f"gafd: warning: the command plugin {ep.name} ({ep.value}) cannot be loaded, its commands are "
                  f"unavailable: {why}", file=sys.stderr)


def _one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) made one space."""
    return " ".join(str(text).split())


def _user_message(e: BaseException) -> str:
    """What a user mistake says: a GafdError's message, a config's validation errors, or the
    file and reason of an OSError."""
    from pydantic import ValidationError

    if isinstance(e, ValidationError):
        from gafd.config import format_validation_error

        return format_validation_error(e, e.title)
    if isinstance(e, OSError) and e.filename is not None:
        names = f"{e.filename}" + (f" -> {e.filename2}" if e.filename2 is not None else "")
        return f"{names}: {e.strerror or e}"
    return str(e) or type(e).__name__


def _units_advice(args: argparse.Namespace, suggested: str) -> str:
    """How the user of this command gives the units a part's size suggests."""
    if args.command == "rank":
        return f"pass --units {suggested}"
    if getattr(args, "part", None):
        return f"pass --units {suggested} (or --part FILE:{suggested})"
    if getattr(args, "config", None):
        return f"set units: {suggested} for this part in {args.config}"
    return f"give the part's units as {suggested}"


class _WarningLog:
    """The warnings a command raises, each distinct text once, in order (a ``showwarning``)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.texts: dict[str, bool] = {}  # text -> is a UserWarning (something the user can act on)

    def __call__(self, message, category, filename, lineno, file=None, line=None) -> None:
        self.texts.setdefault(self.text(message), issubclass(category, UserWarning))

    def text(self, message: Warning | str) -> str:
        """One line; a units warning names this command's option instead of the Python argument."""
        from gafd.workpiece import UnitsWarning

        if isinstance(message, UnitsWarning) and message.suggested:
            return _one_line(f"{message.what}; {_units_advice(self.args, message.suggested)}")
        return _one_line(str(message))

    def user_warnings(self) -> list[str]:
        return [t for t, user in self.texts.items() if user]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gafd`` console script; returns the exit status.

    A user mistake (a :class:`GafdError`, a config's pydantic ``ValidationError``, an ``OSError``
    on a path the user gave, a bad option) prints ONE line on stderr, with the user warnings the
    command raised before it folded in, and returns 2. The warnings of a command that succeeds
    are printed after it, one line each. Any other exception is a bug and shows its traceback.
    """
    from pydantic import ValidationError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as e:
        print(_one_line(str(e)), file=sys.stderr)
        return 2
    except SystemExit as e:  # --help
        return e.code if isinstance(e.code, int) else 0
    log = _WarningLog(args)
    with warnings.catch_warnings():  # restores showwarning and the filters afterwards
        warnings.simplefilter("default")
        warnings.showwarning = log
        try:
            status = int(args.func(args) or 0)
        except BrokenPipeError:  # output piped into `head` and the like
            sys.stderr.close()
            return 0
        except (GafdError, ValidationError, OSError) as e:
            after = "".join(f"; warning: {t}" for t in log.user_warnings())
            print(_one_line(f"gafd {args.command}: error: {_user_message(e)}{after}"), file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("gafd: interrupted", file=sys.stderr)
            return 130
    for t in log.texts:
        print(f"gafd: warning: {t}", file=sys.stderr)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
