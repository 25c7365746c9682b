"""Benchmark of ``gafd/MultiFunctionFinger-v0``: decision steps/s, episode times, cold reset.

Run: ``python bench/bench_env.py [--episodes 200] [--sim [--baseline]] [--profile N] [--json out.json]``. Threads are pinned to
one (``OMP_NUM_THREADS=1``, ``torch.set_num_threads(1)`` where torch is loaded) so the figures
are those of one core, as when the env shares a 2-core machine with a learner.

Figures (all wall-clock, this process):

* ``steps_per_s``: decision steps that are not the final one, caches warm (the unwrapped env,
  and through ``gymnasium.make`` with its wrappers);
* ``episode_ms``: a whole 2-part case-study episode (reset + 4 steps) with every cache warm
  (stage 1-2, candidate features and the built design), simulation off; ``episode_build_ms``:
  the same with the design built afresh (build_design + clash check: the design cache cleared);
* ``episode_sim_ms``: with the MuJoCo pick (``--sim``), each design built afresh (design cache
  and the fingers' construction pieces forgotten), the parts' collision geometry cached; split
  into the design build and the pick (geometry + compile + trials), and its CPU time
  (``episode_sim_cpu_ms``, ``time.process_time``: on a shared machine wall time is mostly
  waiting); ``--baseline`` adds the old
  path (finger meshes decomposed, cold) in the same run and the ratio;
* ``--profile N``: only N such episodes under cProfile (CPU clock): CPU ms per episode of the
  design build (merge, its epsilon hulls, bodies, clash, its exact volumes) and of the pick
  (finger pieces, scene build, compile, trials, ``mj_step``);
* ``reset_cold_s``: reset on a procedural task never seen (stage 1-2 and candidate features);
* ``pair_shares_ms_per_pair``: the pairwise merge shares behind ``action_features`` (case study
  1, every two candidates of the two parts, both orders), per ordered candidate pair, against
  ``merge_ms_per_pair``: :func:`gafd.multifunction.merge` of one such pair (16 pairs timed), and
  their ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _pin_threads() -> None:
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _episode(env, options=None, policy="baseline", rng=None):
    obs, info = env.reset(options=options)
    u = env.unwrapped
    done, total, steps = False, 0.0, 0
    while not done:
        if policy == "baseline":
            a = u.baseline_action()
        else:
            m = u.action_masks()
            a = int(rng.choice(np.flatnonzero(m)))
        obs, r, term, trunc, info = env.step(a)
        total += r
        steps += 1
        done = term or trunc
    return total, steps, info


def bench_steps(env, n: int = 20000) -> float:
    """Non-final decision steps per second: reset once, replay the first decision repeatedly."""
    u = env.unwrapped
    env.reset(options={"task_index": 0})
    # a 2-part episode has 3 non-final steps; time only those (restore the state by reset)
    t_steps, count = 0.0, 0
    while count < n:
        env.reset(options={"task_index": count % 2})
        for _ in range(3):
            a = u.baseline_action()
            t = time.perf_counter()
            env.step(a)
            t_steps += time.perf_counter() - t
            count += 1
        env.step(u.baseline_action())  # the final one, not timed
    return count / t_steps


def bench_sim_episodes(n: int, baseline: bool) -> dict[str, float]:
    """2-part case-study episodes with the MuJoCo pick, each design built afresh (the env's design
    cache and the fingers' construction pieces forgotten), the parts' collision geometry cached
    (two warm-up episodes): wall time and the env's split of it (design build, pick = finger
    and part geometry + compile + trials). With ``baseline``: the same with the finger meshes
    decomposed as before (``gafd.pipeline.finger_pieces`` disabled; their memo and disk entries
    are cold: a temporary cache folder)."""
    import tempfile

    os.environ["GAFD_CACHE"] = tempfile.mkdtemp(prefix="gafd-bench-env-")
    from envs.multifunction_finger import MultiFunctionFingerEnv
    from gafd.sim.geometry import default_geometry_cache

    memo = default_geometry_cache().memo

    def forget_fingers() -> None:
        for k in memo.keys():
            if str(k).startswith("construction-"):
                memo.pop(k)

    out: dict[str, float] = {}
    sim = MultiFunctionFingerEnv("case_studies", simulate=True)
    for i in range(2):  # the parts' geometry (and every stage-1 cache) warm
        _episode(sim, {"task_index": i})
    times, build, pick, cpu = [], [], [], []
    for i in range(n):
        sim.cache.designs.clear()
        forget_fingers()
        t, c = time.perf_counter(), time.process_time()
        _, _, info = _episode(sim, {"task_index": i % 2})
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        build.append(sim.last_timing.get("build_s", float("nan")))
        pick.append(sim.last_timing.get("sim_s", float("nan")))
    out["episode_sim_ms_median"] = 1000 * statistics.median(times)
    out["episode_sim_ms_max"] = 1000 * max(times)
    out["episode_sim_cpu_ms_median"] = 1000 * statistics.median(cpu)  # this process's CPU: less load-bound than wall
    out["episode_sim_build_ms_median"] = 1000 * statistics.median(build)
    out["episode_sim_pick_ms_median"] = 1000 * statistics.median(pick)
    if baseline:
        import gafd.pipeline as pipeline

        keep = pipeline.finger_pieces
        pipeline.finger_pieces = lambda finger: None  # the finger meshes are decomposed
        try:
            times = []
            for i in range(2):
                sim.cache.designs.clear()
                t = time.perf_counter()
                _episode(sim, {"task_index": i % 2})
                times.append(time.perf_counter() - t)
        finally:
            pipeline.finger_pieces = keep
        out["episode_sim_old_finger_geometry_ms_median"] = 1000 * statistics.median(times)
        out["episode_sim_old_over_new"] = out["episode_sim_old_finger_geometry_ms_median"] / out["episode_sim_ms_median"]
    return out


#: the 2-part episode's split (``--profile``): label -> (file suffix, function name) whose
#: cumulative CPU time per episode is reported (nested labels are parts of the one above)
_SPLIT = {
    "design build": ("gafd/pipeline.py", "build_design"),
    "  fingertips + merge": ("gafd/pipeline.py", "_merge_phase"),
    "    epsilon hulls (qhull 6-D)": ("gafd/quality.py", "hull_epsilon"),
    "  finger bodies": ("gafd/pipeline.py", "_bodies_phase"),
    "  clash check": ("gafd/pipeline.py", "_clash_phase"),
    "    exact volumes (manifold)": ("gafd/clash.py", "_volume_phase"),
    "pick (all parts)": ("gafd/pipeline.py", "simulate_design"),
    "  finger pieces (construction)": ("gafd/pick_setup.py", "finger_pieces"),
    "  scene build": ("gafd/sim/scene.py", "build_scene"),
    "    compile": ("gafd/sim/scene.py", "_compile"),
    "  trials": ("gafd/sim/pick.py", "run_pick"),
    "    mj_step": ("~", "<built-in method mujoco._functions.mj_step>"),
}


def sim_episode_split(n: int) -> dict[str, float]:
    """The 2-part case-study episode with the pick (as :func:`bench_sim_episodes`: each design
    built afresh, the parts' geometry warm) under cProfile with a CPU clock
    (``time.process_time``): CPU ms per episode of each entry of :data:`_SPLIT` and in all
    (``total``). The profiler adds its own overhead (most to Python-heavy code)."""
    import cProfile
    import pstats
    import tempfile

    os.environ["GAFD_CACHE"] = tempfile.mkdtemp(prefix="gafd-bench-env-")
    from envs.multifunction_finger import MultiFunctionFingerEnv
    from gafd.sim.geometry import default_geometry_cache

    memo = default_geometry_cache().memo
    sim = MultiFunctionFingerEnv("case_studies", simulate=True)
    for i in range(2):
        _episode(sim, {"task_index": i})
    prof = cProfile.Profile(time.process_time)
    for i in range(n):
        sim.cache.designs.clear()
        for k in memo.keys():
            if str(k).startswith("construction-"):
                memo.pop(k)
        prof.enable()
        _episode(sim, {"task_index": i % 2})
        prof.disable()
    stats = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tottime, cumtime, callers)
    out = {"total": 1000 * sum(v[2] for v in stats.values()) / n}
    for label, (suffix, name) in _SPLIT.items():
        cum = sum(v[3] for (f, _, fn), v in stats.items() if fn == name and f.replace(os.sep, "/").endswith(suffix))
        out[label] = 1000 * cum / n
    return out


def bench_v1(seconds: float, simulate: bool = True, seed: int = 0) -> dict[str, float]:
    """``gafd/MultiFunctionFinger-v1`` through ``gymnasium.make`` (``simulate`` as given), random
    masked actions, for ``seconds`` of this process's CPU time (``time.process_time``; the machine
    may be shared): decision steps per CPU-s, and per design built the env's split of the time
    (``timing_totals``: design build, pick geometry, compile, trials), CPU-s."""
    import gymnasium as gym

    import envs

    env = gym.make(envs.ENV_ID_V1, simulate=simulate)
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    steps, c0 = 0, time.process_time()
    while time.process_time() - c0 < seconds:
        a = int(rng.choice(np.flatnonzero(u.action_masks())))
        _, _, term, trunc, _ = env.step(a)
        steps += 1
        if term or trunc:
            env.reset(seed=int(rng.integers(1 << 30)))
    cpu = time.process_time() - c0
    tt = dict(u.timing_totals)
    n = max(tt.get("designs_built", 0.0), 1.0)
    key = "v1_sim" if simulate else "v1_nosim"
    out = {f"{key}_steps_per_cpu_s": steps / cpu, f"{key}_steps": float(steps),
           f"{key}_designs_built": tt.get("designs_built", 0.0)}
    for k in ("build_s", "sim_s", "sim_geometry_s", "sim_compile_s", "sim_trial_s"):
        if k in tt:
            out[f"{key}_{k}_per_design"] = tt[k] / n
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--cold", type=int, default=3, help="procedural cold resets to time")
    ap.add_argument("--sim", action="store_true", help="also time episodes with the MuJoCo pick")
    ap.add_argument("--sim-episodes", type=int, default=6, help="episodes with the pick to time")
    ap.add_argument("--baseline", action="store_true",
                    help="with --sim: also time the old finger geometry (the finger meshes decomposed, cold)")
    ap.add_argument("--v1", type=float, default=0.0, metavar="CPU_S",
                    help="only time gafd/MultiFunctionFinger-v1 with the pick, random masked actions, for CPU_S "
                         "CPU-seconds (and with --v1-nosim also without the pick)")
    ap.add_argument("--v1-nosim", action="store_true")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="only split N 2-part episodes with the pick by stage (cProfile, CPU ms per episode)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    _pin_threads()
    if args.profile > 0:
        out = sim_episode_split(args.profile)
        for k, v in out.items():
            print(f"{k:48s} {v:12.1f}")
        if args.json:
            from gafd.io import write_json_atomic

            write_json_atomic(args.json, out)
        return 0
    if args.v1 > 0:
        out = bench_v1(args.v1, True)
        if args.v1_nosim:
            out.update(bench_v1(args.v1, False))
        for k, v in out.items():
            print(f"{k:48s} {v:12.3f}")
        if args.json:
            from gafd.io import write_json_atomic

            write_json_atomic(args.json, out)
        return 0

    import gymnasium as gym

    import envs  # noqa: F401
    from envs.multifunction_finger import MultiFunctionFingerEnv

    out: dict[str, float] = {}
    raw = MultiFunctionFingerEnv("case_studies")
    made = gym.make(envs.ENV_ID, task_set="case_studies")
    for idx in (0, 1):  # warm every cache
        _episode(raw, {"task_index": idx})
    out["steps_per_s_unwrapped"] = bench_steps(raw, args.steps)
    out["steps_per_s_make"] = bench_steps(made, args.steps)

    times = []
    for i in range(args.episodes):
        t = time.perf_counter()
        _episode(raw, {"task_index": i % 2})
        times.append(time.perf_counter() - t)
    out["episode_ms_median"] = 1000 * statistics.median(times)
    out["episode_ms_max"] = 1000 * max(times)

    times = []
    for i in range(4):
        raw.cache.designs.clear()
        t = time.perf_counter()
        _episode(raw, {"task_index": i % 2})
        times.append(time.perf_counter() - t)
    out["episode_build_ms_median"] = 1000 * statistics.median(times)

    rng = np.random.default_rng(0)
    times = []
    for i in range(args.episodes):
        t = time.perf_counter()
        _episode(raw, {"task_index": i % 2}, policy="random", rng=rng)
        times.append(time.perf_counter() - t)
    out["random_episode_ms_median (design cache fills)"] = 1000 * statistics.median(times)

    if args.sim:
        out.update(bench_sim_episodes(args.sim_episodes, args.baseline))

    proc = MultiFunctionFingerEnv("procedural:train")
    times, parts = [], []
    for s in range(args.cold):
        t = time.perf_counter()
        proc.reset(seed=10_000 + s)
        times.append(time.perf_counter() - t)
        parts.append(proc.n_parts)
    out["reset_cold_s_median"] = statistics.median(times)
    out["reset_cold_s_max"] = max(times)
    out["reset_cold_parts_mean"] = float(np.mean(parts))

    from gafd.errors import InfeasibleDesign
    from gafd.multifunction import merge
    from gafd.candidates import pair_shares
    from gafd.pipeline import merge_params

    raw.reset(options={"task_index": 0})
    t_ = raw.features
    prepared = raw.prepared
    t = time.perf_counter()
    pair_shares(prepared, t_.names, t_.candidates, max_parts=raw.max_parts, k=raw.k)
    n_pairs = 2 * len(t_.candidates[0]) * len(t_.candidates[1])
    out["pair_shares_ms_per_pair"] = 1000 * (time.perf_counter() - t) / n_pairs
    a, b = t_.names
    base, per = merge_params(prepared, t_.names)
    meshes = {n: prepared.parts[n].part.mesh for n in (a, b)}
    times = []
    for i in range(16):
        sa, sb = t_.candidates[0][i % len(t_.candidates[0])], t_.candidates[1][(i // 2) % len(t_.candidates[1])]
        grasps = {a: prepared.parts[a].ranking.grasps[sa.rank], b: prepared.parts[b].ranking.grasps[sb.rank]}
        t = time.perf_counter()
        try:
            merge(meshes, grasps, [a, b], [a, b], base, per)
        except InfeasibleDesign:  # a pair that cannot share a jaw: not timed
            continue
        times.append(time.perf_counter() - t)
    out["merge_ms_per_pair"] = 1000 * statistics.median(times)
    out["merge_over_pair_shares"] = out["merge_ms_per_pair"] / out["pair_shares_ms_per_pair"]

    for k, v in out.items():
        print(f"{k:48s} {v:12.3f}")
    if args.json:
        from gafd.io import write_json_atomic

        write_json_atomic(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
