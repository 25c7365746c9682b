"""Seconds per task of the references (beam_search, best_known) with the MuJoCo pick in the reward.

One task of each size (2-6 parts) of ``library:test`` on the v1 env (K = 4, lattice pair
features, ``simulate=True``); each policy's search (its ``reset``) is timed, wall and CPU, with a
cap per policy and task (``--cap`` s, SIGALRM: a search past it is reported as ``> cap``). Run it
from the tree to measure (``PYTHONPATH=TREE``), e.g. before and after a change::

    nice -n 19 python bench/bench_references.py --policies beam_search:8,best_known --cap 300 --json out.json
"""

from __future__ import annotations

import argparse
import json
import signal
import time


class _Cap(Exception):
    pass


def _alarm(signum, frame):
    raise _Cap()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policies", default="beam_search:8,best_known")
    ap.add_argument("--sizes", default="2,3,4,5,6")
    ap.add_argument("--cap", type=int, default=300)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from agents.policies import make_policy
    from agents.train import make_env, single_thread
    from envs import V1_DEFAULTS

    single_thread()
    env = make_env("library:test", {"k": V1_DEFAULTS["k"], "max_parts": V1_DEFAULTS["max_parts"],
                                    "pair_res_mm": V1_DEFAULTS["pair_res_mm"], "simulate": True})
    ts = env.unwrapped.task_set
    want = [int(s) for s in a.sizes.split(",")]
    picks: dict[int, int] = {}
    i = 0
    while len(picks) < len(want) and i < 400:
        n = len(ts.task(i).parts)
        if n in want and n not in picks:
            picks[n] = i
        i += 1
    signal.signal(signal.SIGALRM, _alarm)
    out = []
    for n in sorted(picks):
        env.reset(options={"task_index": picks[n]})  # the grasp stage outside the timings
        for name in a.policies.split(","):
            pol = make_policy(name, n_samples=8)
            env.reset(options={"task_index": picks[n]})
            t0, c0 = time.perf_counter(), time.process_time()
            signal.alarm(a.cap)
            try:
                pol.reset(env)
                capped = False
            except _Cap:
                capped = True
            finally:
                signal.alarm(0)
            row = {"n_parts": n, "task_index": picks[n], "policy": name, "wall_s": time.perf_counter() - t0,
                   "cpu_s": time.process_time() - c0, "capped": capped,
                   "designs_evaluated": None if capped else int(pol.designs_evaluated),
                   "designs_simulated": None if capped else int(getattr(pol, "designs_simulated", 0)),
                   "best_reward": None if capped else getattr(pol, "best_reward", None)}
            print(json.dumps(row), flush=True)
            out.append(row)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
