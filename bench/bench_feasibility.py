"""Share of 2- and 3-part jobs of real parts that get a feasible design (issue 13, item 3).

Jobs: the development parts in ``../shared/data/workpieces`` (units from its MANIFEST.tsv) taken
two at a time (all pairs) and three at a time (a fixed seeded sample), with each shipped gripper
(``configs/grippers/*.yaml``). Per job:

* (a) ``one-shot``: the paper's one-shot choice (best epsilon per part, order by Ap then As),
  :func:`gafd.pipeline.build_design` with its defaults;
* (b) ``loop``: the paper's retry loop, ``gafd.loop.paper_loop(prepared, max_attempts=...)``
  when that module is importable (``n/a`` otherwise); (b1) ``pass 1``: its first pass alone (the
  attempts before the second pass's order retries and revisits, read from the same run);
* (c) ``best``: the best of every grasp-set and order combination (the top ``K`` ranked grasp sets
  per part x every subtraction order per finger, main part first), searched until the first
  feasible design; at most ``--max-builds`` designs per job (a job that reaches the cap without
  one counts as infeasible and is tallied as ``capped``). The default, 80, is the whole search
  for a pair at K = 4 (16 grasp choices x 5 order pairs: the paper's rule, or one of 2 x 2 explicit
  orders), so (c) is exact for pairs; for triples (64 choices x 37 order pairs) a capped job is a
  lower bound.

Each part is prepared once per gripper (one :class:`gafd.pipeline.Preparer`). The reasons of the
one-shot designs (and of the last tried combination for jobs (c) cannot serve) are tallied by
their text before the first number, with part names replaced by ``<part>``.

    nice -n 10 python bench/bench_feasibility.py [--triples 10] [--k 4] [--max-builds 80] [--json FILE]
    nice -n 10 python bench/bench_feasibility.py --rerun-body-failures BEFORE.json --json AFTER.json
    nice -n 19 python bench/bench_feasibility.py --triples 15 --best-from BEFORE.json --json AFTER.json  # (c) kept

``--rerun-body-failures`` runs only the jobs an earlier run lost on a finger body: after a change of
the body generator that keeps every body its configured search finds (gafd/body.py), the other
jobs cannot change (they fail before the bodies, or keep their bodies), so a before/after table
is the earlier one with those rows replaced.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import random
import re
import statistics
import sys
import time
import warnings
from collections import Counter
from pathlib import Path

from gafd.design_config import DEFAULT_MAX_ATTEMPTS, DesignConfig, PartSpec
from gafd.errors import GafdError
from gafd.io import write_json_atomic
from gafd.pipeline import Prepared, Preparer, build_design, prepare

ROOT = Path(__file__).resolve().parents[1]
WORKPIECES = ROOT.parent / "shared" / "data" / "workpieces"
GRIPPERS = sorted(p.stem for p in (ROOT / "configs" / "grippers").glob("*.yaml"))

try:  # loop13's paper loop; the column is n/a without it
    from gafd.loop import paper_loop  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - depends on the branch
    paper_loop = None


def manifest_parts(folder: Path = WORKPIECES) -> list[tuple[str, Path, str]]:
    """(name, path, units) of every part listed in the folder's MANIFEST.tsv."""
    rows = list(csv.DictReader((folder / "MANIFEST.tsv").open(), delimiter="\t"))
    out = []
    for r in rows:
        p = folder / r["file"]
        if p.exists():
            out.append((Path(r["file"]).stem, p, r["unit_in_file"]))
    return out


def reason_key(text: str, names: list[str]) -> str:
    """The reason's text before the first number, part names replaced by ``<part>``."""
    for n in sorted(names, key=len, reverse=True):
        text = text.replace(n, "<part>")
    return re.split(r"\d", text, maxsplit=1)[0].strip()


def _orders(names: list[str]) -> list[list[str]]:
    """Every subtraction order of one finger (each part may be the main one)."""
    return [list(p) for p in itertools.permutations(names)]


def best_combination(prepared: Prepared, k: int, max_builds: int):
    """(feasible, builds, capped, last design) of the search over grasp choices x orders."""
    names = prepared.names
    ranges = [range(max(1, min(k, len(prepared.parts[n].ranking.grasps)))) for n in names]
    orders = [None] + _orders(names) if len(names) > 1 else [None]
    builds, last = 0, None
    for choice in itertools.product(*ranges):
        gc = dict(zip(names, choice))
        for ol in orders:
            for or_ in orders:
                if (ol is None) != (or_ is None):
                    continue  # the paper's order (None) for both, or an explicit pair
                if builds >= max_builds:
                    return False, builds, True, last
                last = build_design(prepared, gc, ol, or_)
                builds += 1
                if last.feasible:
                    return True, builds, False, last
                if any("no feasible grasp set" in r for r in last.reasons):
                    return False, builds, False, last  # no choice helps a part without grasps
    return False, builds, False, last


def run_loop(prepared: Prepared, max_attempts: int):
    """The paper's loop's :class:`gafd.loop.LoopResult`, or None when gafd.loop is not there."""
    if paper_loop is None:
        return None
    return paper_loop(prepared, max_attempts=max_attempts)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--triples", type=int, default=10, help="seeded sample of 3-part jobs per gripper (0: none, -1: all)")
    ap.add_argument("--pairs", type=int, default=-1, help="seeded sample of pairs per gripper (-1: all)")
    ap.add_argument("--k", type=int, default=4, help="grasp sets per part in the best-combination search")
    ap.add_argument("--max-builds", type=int, default=80, help="most designs per job in the best-combination search")
    ap.add_argument("--max-attempts", type=int, default=DEFAULT_MAX_ATTEMPTS,
                    help=f"the paper loop's attempt limit (default {DEFAULT_MAX_ATTEMPTS}, gafd design's)")
    ap.add_argument("--grasp-type", choices=["auto", "external", "internal"], default="auto",
                    help="every part's grasp_type (auto: internal and external sets in one list; external: "
                         "the figures before internal grasps)")
    ap.add_argument("--grippers", default=",".join(GRIPPERS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shard", default="0/1", metavar="I/N",
                    help="run every N-th job from the I-th (0-based) of each gripper's list, to split a run over processes")
    ap.add_argument("--no-best", action="store_true", help="skip (c)")
    ap.add_argument("--best-from", type=Path, default=None, metavar="JSON",
                    help="take (c) from an earlier --json run (same grippers, parts, k and max-builds: (c) does not "
                         "depend on the loop) instead of searching again; each row says whether its one-shot agrees")
    ap.add_argument("--json", type=Path, default=None, help="write every job's figures here")
    ap.add_argument("--rerun-body-failures", type=Path, default=None, metavar="JSON",
                    help="only the jobs of an earlier --json run (same grippers) that failed on a finger body "
                         "(the others do not reach the body generator or keep its first search's result)")
    a = ap.parse_args(argv)
    if not (WORKPIECES / "MANIFEST.tsv").exists():
        print(f"no workpieces at {WORKPIECES}", file=sys.stderr)
        raise SystemExit(2)
    parts = manifest_parts()
    rng = random.Random(a.seed)
    pairs = list(itertools.combinations(parts, 2))
    triples = list(itertools.combinations(parts, 3))
    if a.pairs >= 0:
        pairs = rng.sample(pairs, min(a.pairs, len(pairs)))
    triples = triples if a.triples < 0 else rng.sample(triples, min(a.triples, len(triples)))
    jobs = [list(j) for j in pairs + triples]
    si, sn = (int(x) for x in a.shard.split("/"))
    if not 0 <= si < sn:
        ap.error(f"--shard {a.shard}: I must be in 0..N-1")
    jobs = jobs[si::sn]
    grippers = [g for g in a.grippers.split(",") if g]
    only: set[tuple[str, tuple[str, ...]]] | None = None
    if a.rerun_body_failures is not None:
        import json

        old = json.loads(a.rerun_body_failures.read_text())["jobs"]
        only = {(r["gripper"], tuple(r["parts"])) for r in old if not r.get("one_shot") and any(
            "finger body:" in x for x in r.get("one_shot_reasons", []) + r.get("best_reasons", []))}
    best_from = None
    if a.best_from is not None:
        import json

        best_from = {(r["gripper"], tuple(r["parts"])): r for r in json.loads(a.best_from.read_text())["jobs"]}
    preparer = Preparer(ranking_cache_size=4096)
    rows: list[dict] = []
    reasons: Counter[str] = Counter()
    reasons_c: Counter[str] = Counter()
    reasons_b: Counter[str] = Counter()
    t0 = time.perf_counter()
    n_all = len(jobs) * len(grippers)
    for gi, g in enumerate(grippers):
        for ji, job in enumerate(jobs):
            names = [n for n, _, _ in job]
            if only is not None and (g, tuple(names)) not in only:
                continue
            cfg = DesignConfig(name="bench_" + "_".join(names), gripper=g,
                               parts=[PartSpec(name=n, file=str(p), units=u, grasp_type=a.grasp_type) for n, p, u in job])
            row: dict = {"gripper": g, "parts": names, "n": len(names)}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    pr = prepare(cfg, preparer=preparer)
                    d = build_design(pr)
                    row["one_shot"] = bool(d.feasible)
                    row["one_shot_reasons"] = list(d.reasons)
                    reasons.update({reason_key(r, names) for r in d.reasons})
                    lr = run_loop(pr, a.max_attempts)
                    row["loop"] = None if lr is None else bool(lr.feasible)
                    if lr is not None:
                        row["loop_designs"], row["loop_stopped"] = lr.designs_evaluated, lr.stopped
                        # the first pass alone (gafd.loop: its attempts are the first ones, the second
                        # pass's are marked ``retry``)
                        first = [at for at in lr.attempts if not getattr(at, "retry", "")]
                        row["loop_first_pass"] = any(at.feasible for at in first)
                        row["loop_first_pass_designs"] = len(first)
                        if lr.feasible and getattr(lr.final, "retry", ""):
                            row["loop_found_by"] = lr.final.retry
                        if not lr.feasible:
                            row["loop_reasons"] = list(lr.design.reasons)
                            row["loop_last_reasons"] = list(lr.attempts[-1].reasons)
                            reasons_b.update({reason_key(r, names) for r in lr.attempts[-1].reasons})
                    if best_from is not None:
                        old_row = best_from.get((g, tuple(names)), {})
                        row["best"] = old_row.get("best")
                        row["best_capped"] = bool(old_row.get("best_capped"))
                        row["best_from"] = str(a.best_from)
                        row["one_shot_as_before"] = old_row.get("one_shot") == row["one_shot"]
                    elif a.no_best:
                        row["best"] = None
                    elif d.feasible:
                        row["best"], row["best_builds"], row["best_capped"] = True, 0, False
                    else:
                        ok, nb, capped, last = best_combination(pr, a.k, a.max_builds)
                        row["best"], row["best_builds"], row["best_capped"] = ok, nb, capped
                        if not ok and last is not None:
                            row["best_reasons"] = list(last.reasons)
                            reasons_c.update({reason_key(r, names) for r in last.reasons})
                except GafdError as e:
                    row.update(one_shot=False, loop=None if paper_loop is None else False, best=False, error=str(e))
                    reasons.update({reason_key(str(e), names)})
            rows.append(row)
            if a.json is not None:  # partial figures survive an interrupted run
                write_json_atomic(a.json, {"partial": True, "jobs": rows})
            done = gi * len(jobs) + ji + 1
            el = time.perf_counter() - t0
            print(f"\r[{done}/{n_all}] {g} {'+'.join(names)[:60]:<60} {el:6.0f} s, ~{el / done * (n_all - done):5.0f} s left",
                  end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    table = summarise(rows, grippers)
    print_table(table, reasons, reasons_c, time.perf_counter() - t0, reasons_b)
    out = {"grippers": grippers, "k": a.k, "max_builds": a.max_builds, "max_attempts": a.max_attempts,
           "grasp_type": a.grasp_type, "seed": a.seed, "table": table,
           "reasons_one_shot": dict(reasons.most_common()), "reasons_best": dict(reasons_c.most_common()),
           "reasons_loop_last": dict(reasons_b.most_common()),
           "loop_available": paper_loop is not None, "wall_s": time.perf_counter() - t0, "jobs": rows}
    if a.json is not None:
        write_json_atomic(a.json, out)
    return out


def summarise(rows: list[dict], grippers: list[str]) -> list[dict]:
    """Per gripper and job size: jobs, feasible counts of (a), (b), (c), and capped searches."""
    out = []
    for g in grippers:
        for n in sorted({r["n"] for r in rows}):
            rs = [r for r in rows if r["gripper"] == g and r["n"] == n]
            if not rs:
                continue
            cnt = lambda key: None if any(r.get(key) is None for r in rs) else sum(bool(r[key]) for r in rs)  # noqa: E731
            nd = [int(r["loop_designs"]) for r in rs if "loop_designs" in r]
            out.append({"gripper": g, "n_parts": n, "jobs": len(rs), "one_shot": cnt("one_shot"),
                        "loop_first_pass": cnt("loop_first_pass") if all("loop_first_pass" in r for r in rs) else None,
                        "loop": cnt("loop"),
                        "best": cnt("best"), "capped": sum(bool(r.get("best_capped")) for r in rs),
                        "best_not_loop": sum(bool(r.get("best")) and r.get("loop") is False for r in rs),
                        "loop_designs_mean": round(sum(nd) / len(nd), 2) if nd else None,
                        "loop_designs_median": statistics.median(nd) if nd else None,
                        "loop_designs_max": max(nd) if nd else None,
                        "loop_designs_served_mean": (lambda v: round(sum(v) / len(v), 2) if v else None)(
                            [int(r["loop_designs"]) for r in rs if r.get("loop")])})
    return out


def print_table(table: list[dict], reasons: Counter, reasons_c: Counter, wall: float,
                reasons_b: Counter | None = None) -> None:
    def pct(v, n):
        return "n/a" if v is None else f"{v}/{n} {100 * v / n:.0f}%"

    print(f"{'gripper':<22}{'parts':>6}{'jobs':>6}{'(a) one-shot':>16}{'(b1) pass 1':>16}{'(b) loop':>16}{'(c) best':>16}{'capped':>8}"
          f"{'c not b':>8}{'loop designs mean/max':>24}")
    for t in table:
        n = t["jobs"]
        print(f"{t['gripper']:<22}{t['n_parts']:>6}{n:>6}{pct(t['one_shot'], n):>16}{pct(t.get('loop_first_pass'), n):>16}{pct(t['loop'], n):>16}"
              f"{pct(t['best'], n):>16}{t['capped']:>8}{t.get('best_not_loop', 0):>8}"
              f"{str(t.get('loop_designs_mean')) + ' / ' + str(t.get('loop_designs_max')):>24}")
    print("\ncommonest reasons, one-shot (jobs with the reason):")
    for k, v in reasons.most_common(12):
        print(f"{v:>5}  {k}")
    if reasons_c:
        print("\ncommonest reasons where (c) found nothing (last combination tried):")
        for k, v in reasons_c.most_common(8):
            print(f"{v:>5}  {k}")
    if reasons_b:
        print("\ncommonest reasons where (b) found nothing (its last attempt):")
        for k, v in reasons_b.most_common(8):
            print(f"{v:>5}  {k}")
    print(f"\nwall {wall:.0f} s")


if __name__ == "__main__":
    main()
