"""Long run: thousands of finger designs built in one process (the Embree segfault check).

Run: ``python bench/bench_long_run.py [--designs 2000] [--tasks 4] [--hold 8] [--reserve-keys 0] [--json out.json]``.

Before :mod:`gafd.raycast`, every ray-traced mesh (a part, each finger) got an Embree device of its
own, and each device holds one of the process's 1024 POSIX thread-local keys until the garbage
collector frees the mesh; long oracle and training runs ran out of keys and died in a segfault
inside Embree. This script builds ``--designs`` designs (fingertips, merge, finger bodies and the
clash check: every ray cast of the pipeline) in one process, with random grasp choices and
subtraction orders over the paper's two case studies and ``--tasks - 2`` procedural training
tasks, keeping the last ``--hold`` designs alive (as the environment keeps its last built
designs), and prints every ``--every`` designs the wall time, the current and peak RSS and the
number of thread-local keys still free (Linux). ``--reserve-keys K`` takes K keys before the run
starts, so that a process short of keys is tried in minutes: with the old casts and 900 keys
reserved, the run segfaulted after 220-240 designs.

Exit status 0 when every design was built (feasible or not) and the free keys did not fall by more
than ``--max-key-drop`` (default 16) over the run; 1 otherwise.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import resource
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gafd.raycast import free_tls_keys  # noqa: E402


def reserve_tls_keys(n: int) -> list[int]:
    """Take ``n`` thread-local keys for the rest of the process (to run short of keys sooner)."""
    libc = ctypes.CDLL(None)
    keys = []
    for _ in range(n):
        k = ctypes.c_uint()
        if libc.pthread_key_create(ctypes.byref(k), None) != 0:
            break
        keys.append(k.value)
    return keys


def rss_mb() -> float:
    """Peak resident set size of this process, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def rss_now_mb() -> float | None:
    """Current resident set size of this process, MB (None off Linux)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", type=int, default=2000, help="designs to build in this process")
    ap.add_argument("--tasks", type=int, default=4, help="tasks: the 2 case studies, then procedural:train tasks")
    ap.add_argument("--hold", type=int, default=8, help="keep the last this many designs alive")
    ap.add_argument("--reserve-keys", type=int, default=0, help="thread-local keys to take before the run")
    ap.add_argument("--max-key-drop", type=int, default=16, help="largest allowed fall of the free keys")
    ap.add_argument("--every", type=int, default=100, help="print a line every this many designs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)

    from envs.tasks import load_task_set
    from gafd.design_config import load_design_config
    from gafd.pipeline import build_design, prepare

    held = reserve_tls_keys(a.reserve_keys) if a.reserve_keys > 0 else []
    cfgs = [load_design_config(c) for c in ("case_study_1", "case_study_2")][: a.tasks]
    train = load_task_set("procedural:train")
    cfgs += [train.task(i) for i in range(max(a.tasks - 2, 0))]
    t0 = time.perf_counter()
    preps = [prepare(c) for c in cfgs]
    prep_s = time.perf_counter() - t0
    rng = np.random.default_rng(a.seed)
    keys0 = free_tls_keys()
    print(f"{len(preps)} tasks prepared in {prep_s:.1f} s; {len(held)} keys reserved; free keys {keys0}; RSS {rss_mb():.0f} MB", flush=True)
    rows = []
    held_designs: list = []
    n_feasible = 0
    t1 = time.perf_counter()
    for n in range(1, a.designs + 1):
        p = preps[n % len(preps)]
        names = p.names
        choice = {k: int(rng.integers(max(min(8, len(p.parts[k].ranking.grasps)), 1))) for k in names}
        left, right = list(rng.permutation(names)), list(rng.permutation(names))
        d = build_design(p, choice, left, right, clash=True)
        n_feasible += bool(d.feasible)
        held_designs = (held_designs + [d])[-a.hold:] if a.hold > 0 else []
        if n % a.every == 0 or n == a.designs:
            now = rss_now_mb()
            row = {"designs": n, "wall_s": round(time.perf_counter() - t1, 1), "rss_mb": round(now, 1) if now is not None else None,
                   "peak_rss_mb": round(rss_mb(), 1), "free_keys": free_tls_keys()}
            rows.append(row)
            print(f"{n:6d} designs  {row['wall_s']:8.1f} s  RSS {row['rss_mb']} MB (peak {row['peak_rss_mb']})  free keys {row['free_keys']}", flush=True)
    wall = time.perf_counter() - t1
    keys1 = free_tls_keys()
    drop = (keys0 - keys1) if keys0 is not None and keys1 is not None else 0
    ok = drop <= a.max_key_drop
    out = {
        "designs": a.designs, "feasible": n_feasible, "tasks": [c.name for c in cfgs], "hold": a.hold, "prepare_s": prep_s,
        "wall_s": wall, "ms_per_design": 1000.0 * wall / max(a.designs, 1), "peak_rss_mb": rss_mb(),
        "reserved_keys": len(held), "free_keys_start": keys0, "free_keys_end": keys1, "ok": ok, "rows": rows,
    }
    print(f"built {a.designs} designs ({n_feasible} feasible) in {wall:.0f} s ({out['ms_per_design']:.0f} ms each) in one process; "
          f"peak RSS {out['peak_rss_mb']:.0f} MB; free keys {keys0} -> {keys1}: {'ok' if ok else 'LEAKING'}")
    if a.json:
        from gafd.io import write_json_atomic

        write_json_atomic(a.json, out)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
