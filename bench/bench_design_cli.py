"""Wall time of the whole `gafd design` command on the paper's case studies, phase by phase.

Each run is what a user types (``gafd design CASE``, every default output: STL, 3MF, GLB, STEP,
report.json/md/html, pictures) in a fresh process and a fresh output folder. Per run it records
the process wall and CPU time (user + sys of the child) and, from the run's ``report.json``:

* ``prepare``: the grasp stage (``timing_s.grasp_stage``, parts loaded and ranked);
* ``design``: fingertips + bodies + clash (``timing_s``), ``print_check`` (its ``time_s``);
* the export phases (``exports.timing_s``, when the tree writes them): ``meshes`` (STL, 3MF,
  GLB), ``pictures`` (the PNGs), ``step_wait`` (waiting for the STEP writer after the pictures),
  ``html``, ``reports`` (report.md), ``total``; ``step`` is the STEP writer's own wall
  (``exports.step.time_s``; it runs beside the pictures); ``workers``: the export's helper
  processes (:func:`gafd.export_pool.default_workers`: 2 with an idle core, else 1);
* ``rest``: the process wall minus all of the above (interpreter start, imports at start,
  config loading, argument checks, the commit rename, exit).

``--trees`` runs the same command from several source trees (e.g. a ``git archive`` of the
commit before a change, and this tree), alternating run by run so that both see the same machine
load; ``startup`` is the wall of ``gafd --help`` from each tree (interpreter + the CLI's imports).
The files written are compared between trees by name and, for the files whose bytes do not
depend on the clock, by SHA-256 (``fingers.step`` carries a time stamp and the reports their
timings: compared by size; ``fingers.3mf`` by its model with the random UUIDs taken out).

    nice -n 19 python bench/bench_design_cli.py [--repeat 5] [--trees BASE_DIR,.] [--json FILE]

The result is printed as a table of medians and written as JSON (default
``bench/results/design_cli_<date>.json``). The machine's load average is recorded before each run.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ("case_study_1", "case_study_2")
#: files whose bytes carry the time they were written (compared by size only)
CLOCKED = {"fingers.step", "report.json", "report.md", "report.html"}
PHASES = ("wall", "cpu", "rest", "prepare", "design", "print_check", "meshes", "pictures", "step", "step_wait", "html", "reports", "export",
          "workers")


def _run(cmd: list[str], tree: Path, cwd: Path) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, child CPU s, result) of one command with ``tree`` first on PYTHONPATH."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    before = os.times()
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return wall, cpu, res


def _digest(folder: Path) -> dict[str, str]:
    """file name -> SHA-256 (or ``size:N`` for a clocked file) of every file in ``folder``."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.name in CLOCKED:
            out[p.name] = f"size:{p.stat().st_size}"
        elif p.suffix == ".3mf":  # a zip whose model carries a random p:UUID per object and item
            with zipfile.ZipFile(p) as z:
                text = b"".join(re.sub(rb'p:UUID="[^"]*"', b"", z.read(n)) for n in sorted(z.namelist()))
            out[p.name] = hashlib.sha256(text).hexdigest()
        else:
            out[p.name] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def one_run(tree: Path, case: str) -> dict:
    """One ``gafd design CASE`` from ``tree`` in a fresh folder: phases (s), files, load."""
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="gafd-bench-") as tmp:
        out = Path(tmp) / case
        wall, cpu, res = _run([sys.executable, "-m", "gafd.cli", "design", case, "--out", str(out), "--quiet"], tree, Path(tmp))
        if res.returncode != 0:
            raise SystemExit(f"gafd design {case} from {tree} failed ({res.returncode}): {res.stderr.strip()[-500:]}")
        rep = json.loads((out / "report.json").read_text())
        files = _digest(out)
    t = rep.get("timing_s", {})
    ex = rep.get("exports", {}) or {}
    et = ex.get("timing_s", {}) or {}
    row = {"wall": wall, "cpu": cpu, "load1": load, "prepare": t.get("grasp_stage"),
           "design": sum(t.get(k, 0.0) for k in ("fingertips", "bodies", "clash")),
           "print_check": (rep.get("print_check") or {}).get("time_s"),
           "step": (ex.get("step") or {}).get("time_s")}
    for k in ("meshes", "pictures", "step_wait", "html", "reports", "workers"):
        row[k] = et.get(k)
    row["export"] = et.get("total")
    inside = t.get("total", 0.0) + (row["print_check"] or 0.0) + (row["export"] or 0.0)
    row["rest"] = wall - inside if row["export"] is not None else None
    row["files"] = files
    return row


def startup(tree: Path) -> float:
    """Wall of ``gafd --help`` from ``tree``, s."""
    with tempfile.TemporaryDirectory(prefix="gafd-bench-") as tmp:
        wall, _, res = _run([sys.executable, "-m", "gafd.cli", "--help"], tree, Path(tmp))
    if res.returncode != 0:
        raise SystemExit(f"gafd --help from {tree} failed: {res.stderr.strip()[-300:]}")
    return wall


def _med(xs: list) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def main(repeat: int, trees: list[Path], json_path: Path | None, cases: tuple[str, ...] = CASES) -> dict:
    runs: dict[str, dict[str, list[dict]]] = {str(t): {c: [] for c in cases} for t in trees}
    starts: dict[str, list[float]] = {str(t): [] for t in trees}
    for tree in trees:  # warm the OS file cache and the on-disk caches once per tree
        for case in cases:
            one_run(tree, case)
    for i in range(repeat):
        for case in cases:
            for tree in trees if i % 2 == 0 else trees[::-1]:  # alternate the order run by run
                runs[str(tree)][case].append(one_run(tree, case))
        for tree in trees:
            starts[str(tree)].append(startup(tree))
    head = f"{'tree':<28}{'case':<14}" + "".join(f"{p:>10}" for p in PHASES) + f"{'load1':>7}"
    print(f"medians of {repeat} runs, s (wall: the whole command; cpu: its user + sys)")
    print(head)
    summary: dict = {}
    for tree in trees:
        for case in cases:
            rows = runs[str(tree)][case]
            med = {p: _med([r[p] for r in rows]) for p in PHASES}
            med["load1"] = _med([r["load1"] for r in rows])
            med["wall_min"] = min(r["wall"] for r in rows)
            med["wall_max"] = max(r["wall"] for r in rows)
            summary.setdefault(str(tree), {})[case] = med
            print(f"{str(tree)[-27:]:<28}{case:<14}" + "".join(f"{'-' if med[p] is None else format(med[p], '.2f'):>10}" for p in PHASES)
                  + f"{med['load1']:>7.2f}")
        summary[str(tree)]["startup"] = _med(starts[str(tree)])
        print(f"{str(tree)[-27:]:<28}{'gafd --help':<14}{summary[str(tree)]['startup']:>10.2f}")
    diffs: dict = {}
    if len(trees) > 1:
        ref = str(trees[0])
        for tree in trees[1:]:
            for case in cases:
                a, b = runs[ref][case][0]["files"], runs[str(tree)][case][0]["files"]
                d = {n: [a.get(n), b.get(n)] for n in sorted(set(a) | set(b)) if a.get(n) != b.get(n)}
                diffs[f"{tree} vs {ref}: {case}"] = d
                print(f"files of {case}, {tree} vs {ref}: " + ("the same" if not d else
                      "differ: " + ", ".join(f"{n} ({x} -> {y})" if (x or "").startswith("size") or x is None or y is None else n
                                              for n, (x, y) in d.items())))
    result = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "cpus": os.cpu_count(), "repeat": repeat, "trees": [str(t) for t in trees],
              "summary": summary, "file_diffs": diffs,
              "runs": {t: {c: [{k: v for k, v in r.items() if k != "files"} for r in rs] for c, rs in cs.items()}
                       for t, cs in runs.items()}}
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = json_path.with_name(f".{json_path.name}.tmp")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, json_path)
        print(f"wrote {json_path}")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per case and tree (after one warm-up run each)")
    ap.add_argument("--trees", default=str(ROOT), help="comma-separated source trees (first: the reference)")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / f"design_cli_{datetime.date.today().isoformat()}.json")
    a = ap.parse_args()
    main(a.repeat, [Path(t).resolve() for t in a.trees.split(",")], a.json, tuple(a.cases.split(",")))
