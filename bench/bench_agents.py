"""Benchmark of the agents: time per decision (caches warm) and per task of each policy.

    OMP_NUM_THREADS=1 python bench/bench_agents.py [--tasks case_studies] [--oracle]

Prints, per policy, the mean time of one ``predict`` call and of one whole episode (design build
included; the design cache is warm after the first episode of a task, so the second and later
episodes of a deterministic policy measure the decisions alone).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="case_studies")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--oracle", action="store_true", help="also time the oracle (64 designs per 2-part task)")
    args = ap.parse_args()

    from agents import DEFAULT_CHECKPOINT
    from agents.policies import BaselinePolicy, OraclePolicy, PPOPolicy, RandomPolicy
    from agents.train import make_env

    env = make_env(args.tasks, {"k": 4, "max_parts": 3})
    pols = [BaselinePolicy(), RandomPolicy(0)]
    if DEFAULT_CHECKPOINT.exists():
        pols.append(PPOPolicy.load(DEFAULT_CHECKPOINT))
    if args.oracle:
        pols.append(OraclePolicy())
    n = len(env.unwrapped.task_set)
    for i in range(n):  # warm the task cache
        env.reset(options={"task_index": i})
    for p in pols:
        t_pred, n_pred, t_ep = 0.0, 0, []
        for e in range(args.episodes if p.name != "oracle" else n):
            t0 = time.perf_counter()
            obs, _ = env.reset(options={"task_index": e % n})
            p.reset(env)
            done = False
            while not done:
                m = env.unwrapped.action_masks()
                t1 = time.perf_counter()
                a = p.predict(obs, m)
                t_pred += time.perf_counter() - t1
                n_pred += 1
                obs, _, done, _, _ = env.step(a)
            t_ep.append(time.perf_counter() - t0)
        print(f"{p.name:9s} predict {1e3 * t_pred / max(n_pred, 1):8.3f} ms   episode mean {sum(t_ep) / len(t_ep):8.3f} s "
              f"(first {t_ep[0]:.3f} s, designs/episode {p.designs_evaluated})")


if __name__ == "__main__":
    main()
