"""Benchmark of the reference searches (agents/search.py) on 3-part tasks of the procedural test split.

Run: ``python bench/bench_search.py [--k 4] [--tasks 5] [--enumerate] [--json out.json]``. One
thread (``OMP_NUM_THREADS=1``). For each of the first ``--tasks`` tasks of ``procedural:test``
with 3 parts (``max_parts = 3``, K = ``--k``), one JSON line: the task, its number of designs,
and per policy its reward, CPU and wall seconds of ``reset`` (where the search happens) and
designs evaluated:

* ``baseline``: the paper's rule (what the enumerating oracle plays above ``max_designs``);
* ``beam1``, ``beam2``, ``beam4``: :class:`agents.search.BeamSearchPolicy` of width 1, 2, 4;
* ``oracle_exact``: :class:`agents.search.ExactOraclePolicy` (with its counters);
* with ``--enumerate``: ``oracle_enum_all``, the enumerating :class:`agents.policies.OraclePolicy`
  with no design limit (every design built: slow, ``prod(slots) x 36`` builds per task).

The beams run before the oracles, so that the oracle's builds do not warm their design cache.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    from agents.policies import BaselinePolicy, OraclePolicy, n_designs
    from agents.search import BeamSearchPolicy, ExactOraclePolicy
    from agents.train import make_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=4)
    ap.add_argument("--tasks", type=int, default=5)
    ap.add_argument("--enumerate", action="store_true", help="also the enumerating oracle without a design limit (slow)")
    ap.add_argument("--json", default=None, help="also write the rows to this file (a JSON list)")
    a = ap.parse_args(argv)
    env = make_env("procedural:test", {"k": a.k, "max_parts": 3})

    def play(pol, i):
        obs, _ = env.reset(options={"task_index": i})
        c, w = time.process_time(), time.perf_counter()
        pol.reset(env)
        c, w = time.process_time() - c, time.perf_counter() - w
        done, r = False, 0.0
        while not done:
            obs, r, done, _, _ = env.step(pol.predict(obs, env.unwrapped.action_masks()))
        return r, c, w

    rows = []
    for i in range(1000):
        if len(rows) >= a.tasks:
            break
        env.reset(options={"task_index": i})
        u = env.unwrapped
        if u.n_parts != 3:
            continue
        row = {"task": i, "name": u.task.name, "designs": n_designs(env), "slots": [len(c) for c in u.features.candidates]}
        pols = [("baseline", BaselinePolicy()), ("beam1", BeamSearchPolicy(1)), ("beam2", BeamSearchPolicy(2)),
                ("beam4", BeamSearchPolicy(4)), ("oracle_exact", ExactOraclePolicy())]
        if a.enumerate:
            pols.append(("oracle_enum_all", OraclePolicy(max_designs=10**9)))
        for name, pol in pols:
            r, c, w = play(pol, i)
            row[name] = {"reward": r, "cpu_s": round(c, 2), "wall_s": round(w, 2), "designs_evaluated": int(pol.designs_evaluated)}
            if isinstance(pol, ExactOraclePolicy):
                row[name].update({"designs_built": pol.designs_built, "epsilons": pol.epsilons, "jaw_merges": pol.merges,
                                  "bodies": pol.bodies, "clash_checks": pol.clash_checks})
        print(json.dumps(row), flush=True)
        rows.append(row)
    if a.json:
        from gafd.io import write_json_atomic

        write_json_atomic(a.json, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
