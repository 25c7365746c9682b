"""Benchmark of `gafd design` on the paper's case studies, stage by stage (no simulation).

Each case is run cold (fresh process caches: the grasp stage runs) and the export with pictures is
timed separately; the paper's CATIA times are printed beside ours.

    python bench/bench_design.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from gafd.design_config import load_design_config
from gafd.export import write_design
from gafd.pipeline import Preparer, run_design
from gafd.report import design_markdown

PAPER_S = {"case_study_1": 1670.0, "case_study_2": 1840.0}


def main(repeat: int) -> None:
    stages = ["grasp_stage", "fingertips", "bodies", "clash"]
    print(f"{'case':<14}" + "".join(f"{s:>12}" for s in stages) + f"{'design':>9}{'export':>9}{'total':>8}{'paper':>8}{'speed-up':>10}")
    for case in PAPER_S:
        rows = []
        for _ in range(repeat):
            cold = Preparer()  # fresh caches: the grasp stage runs
            t0 = time.perf_counter()
            d = run_design(load_design_config(case), preparer=cold)
            t_design = time.perf_counter() - t0
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                rep = d.report()
                write_design(Path(tmp) / case, report=rep, report_md=design_markdown(rep), design=d)
                t_export = time.perf_counter() - t
            assert d.feasible, d.reasons
            rows.append(([d.timing_s.get(s, 0.0) for s in stages], t_design, t_export))
        med = lambda xs: statistics.median(xs)  # noqa: E731
        st = [med([r[0][i] for r in rows]) for i in range(len(stages))]
        td, te = med([r[1] for r in rows]), med([r[2] for r in rows])
        total = td + te
        print(f"{case:<14}" + "".join(f"{v:>12.3f}" for v in st) + f"{td:>9.3f}{te:>9.3f}{total:>8.2f}{PAPER_S[case]:>8.0f}{PAPER_S[case] / total:>9.0f}x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    main(ap.parse_args().repeat)
