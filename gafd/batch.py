"""``gafd batch JOBS.yaml --out DIR``: many design jobs, in parallel (``--jobs N``) or on Ray (``--ray``).

JOBS.yaml is a YAML list; each item is one design job:

* a string: a design YAML (relative to JOBS.yaml's folder) or a shipped case-study name;
* a mapping: a design config written inline (as in a design YAML; part files relative to JOBS.yaml's folder).

Every job is checked before any work (a bad item is one ConfigError naming the item). Each job's
design folder is ``DIR/<job name>`` (what ``gafd design`` writes); ``DIR/batch.json`` and
``DIR/batch.md`` summarise them: per job the folder, whether the design is feasible, its reasons,
the designs the paper's loop built, every part's epsilon, final epsilon and clash verdict, the seconds, or the error of a job that
failed (the other jobs go on). A job's result does not depend on where it ran, so ``--jobs`` and
``--ray`` write the same figures (the seconds aside).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gafd.design_config import DesignConfig, design_config_from_data, load_design_config
from gafd.errors import ConfigError, GafdError

__all__ = ["BATCH_FIGURES", "batch_markdown", "load_jobs", "run_batch", "run_job"]

#: the row keys that are the same for any backend (``time_s`` is not)
BATCH_FIGURES = ("name", "folder", "feasible", "reasons", "designs_evaluated", "parts", "error")


def load_jobs(path: str | Path) -> list[DesignConfig]:
    """The design jobs of a JOBS.yaml (see the module docstring), checked.

    Raises:
        ConfigError: the file is missing or not a non-empty list; an item is neither a string nor a
            mapping, names no design config, is not a valid one; two jobs share a name, or a name
            is not a plain folder name.
    """
    from gafd.config import read_yaml

    p = Path(path)
    data = read_yaml(p)
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{p}: expected a non-empty YAML list of design jobs (config paths, case-study names or inline configs), "
                          f"got {type(data).__name__ if data is not None else 'nothing'}")
    jobs: list[DesignConfig] = []
    seen: dict[str, int] = {}
    for i, item in enumerate(data, 1):
        where = f"{p}: job {i}"
        if isinstance(item, str):
            rel = p.parent / item
            try:
                cfg = load_design_config(rel if rel.exists() or item.endswith((".yaml", ".yml")) else item)
            except ConfigError as e:
                raise ConfigError(f"{where}: {e}") from None
        elif isinstance(item, dict):
            cfg = design_config_from_data(item, where, p.parent)
        else:
            raise ConfigError(f"{where}: expected a config path, a case-study name or an inline design config, got {type(item).__name__}")
        for part in cfg.parts:
            if part.file is not None and not Path(part.file).is_file():
                raise ConfigError(f"{where} ({cfg.name}): part {part.name!r}: {part.file}: no such file")
        if Path(cfg.name).name != cfg.name or cfg.name in (".", "..") or cfg.name.startswith("."):
            raise ConfigError(f"{where}: the design name {cfg.name!r} is not a plain folder name; set name: in the job")
        if cfg.name in seen:
            raise ConfigError(f"{where}: the design name {cfg.name!r} is also job {seen[cfg.name]}'s; each job needs its own name (its folder)")
        seen[cfg.name] = i
        jobs.append(cfg)
    return jobs


def run_job(cfg: DesignConfig, out: str, step: bool = True, pictures: bool = True) -> dict[str, Any]:
    """Design one job into the new folder ``out`` (what ``gafd design`` writes); its summary row.

    A job that fails with a :class:`GafdError` (an unreadable part, say) is a row with ``error``.
    """
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # the workers share the cores
    from gafd.export import write_design
    from gafd.pipeline import run_design
    from gafd.printcheck import check_design
    from gafd.report import design_markdown

    t0 = time.perf_counter()
    row: dict[str, Any] = {"name": cfg.name, "folder": Path(out).name, "feasible": False, "reasons": [], "designs_evaluated": None,
                           "parts": [], "error": None}
    try:
        design = run_design(cfg)
        report = design.report()
        if design.fingers:
            report["print_check"] = check_design(design)
        write_design(out, report=report, report_md=design_markdown(report), design=design, pictures=pictures, step=step)
    except GafdError as e:
        row.update(folder=None, error=" ".join(str(e).split()))
    else:
        row.update(feasible=bool(design.feasible), reasons=list(design.reasons), designs_evaluated=report.get("designs_evaluated"),
                   parts=[{"name": p["name"], "epsilon": p.get("grasp", {}).get("epsilon"), "epsilon_final": p.get("epsilon_final"),
                           "collision_free": p.get("collision_free")} for p in report["parts"]])
    row["time_s"] = round(time.perf_counter() - t0, 3)
    return row


def _fmt(x: Any) -> str:
    return "n/a" if x is None else f"{x:.4f}"


def batch_markdown(res: dict[str, Any]) -> str:
    """``batch.md``: one table row per job."""
    lines = [f"# gafd batch: {res['jobs_file']}", "",
             f"{res['n_jobs']} jobs, {res['n_feasible']} feasible, {res['n_failed']} failed; backend {res['backend']}; "
             f"{res['seconds']:.1f} s", "",
             "| job | feasible | parts | min epsilon final | collision-free | s | folder / error |", "|---|---|---|---|---|---|---|"]
    for r in res["jobs"]:
        eps = [p["epsilon_final"] for p in r["parts"] if p["epsilon_final"] is not None]
        cf = [p["collision_free"] for p in r["parts"] if p["collision_free"] is not None]
        where = r["folder"] if r["error"] is None else f"error: {r['error']}"
        lines.append(f"| {r['name']} | {r['feasible']} | {len(r['parts'])} | {_fmt(min(eps)) if eps else 'n/a'} | "
                     f"{all(cf) if cf else 'n/a'} | {r['time_s']:.1f} | {where} |")
    return "\n".join(lines) + "\n"


def run_batch(jobs_file: str | Path, out: str | Path, *, jobs: int = 1, ray: str | None = None, force: bool = False,
              step: bool = True, pictures: bool = True, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Design every job of ``jobs_file`` into ``out/<name>``; write ``out/batch.json`` and ``batch.md``.

    Args:
        jobs_file: the JOBS.yaml.
        out: the batch folder (new, or with ``force`` one ``gafd batch`` wrote: it holds batch.json).
        jobs, ray: worker processes, or a Ray ADDRESS (see :mod:`gafd.parallel`).
        step, pictures: write ``fingers.step`` / the PNG pictures in each design folder.
        progress: called with (done, total) after each job.

    Returns:
        ``{"jobs_file", "backend", "n_jobs", "n_feasible", "n_failed", "seconds", "jobs": [row per job, in file order]}``.

    Raises:
        ConfigError: a bad JOBS file, ``--jobs`` / ``--ray`` or output folder (before any work).
    """
    import shutil

    from gafd.io import check_output_dir, write_bytes_atomic, write_json_atomic
    from gafd.parallel import check_parallel_args, run_tasks

    check_parallel_args(jobs, ray)
    cfgs = load_jobs(jobs_file)
    root = check_output_dir(out, force=force, flag="--out", marker="batch.json")
    for c in cfgs:  # with --force: the design folders of the earlier batch are replaced
        if (root / c.name).is_dir():
            shutil.rmtree(root / c.name)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: dict[int, dict] = {}
    for j, row in run_tasks(run_job, [(c, str(root / c.name), step, pictures) for c in cfgs], jobs=jobs, ray=ray,
                            mp_context="spawn"):
        rows[j] = row
        if progress is not None:
            progress(len(rows), len(cfgs))
    ordered = [rows[j] for j in range(len(cfgs))]
    res = {"jobs_file": str(jobs_file), "backend": "ray" if ray is not None else f"jobs={jobs}", "n_jobs": len(cfgs),
           "n_feasible": sum(r["feasible"] for r in ordered), "n_failed": sum(r["error"] is not None for r in ordered),
           "seconds": round(time.perf_counter() - t0, 3), "jobs": ordered}
    write_json_atomic(root / "batch.json", res)
    write_bytes_atomic(root / "batch.md", batch_markdown(res).encode())
    return res
