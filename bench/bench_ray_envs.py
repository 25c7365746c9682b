"""Do training's env workers pay on Ray actors? Env steps/s: SubprocVecEnv vs one Ray actor per env.

Both run the shipped training config's workers (``configs/train/ppo.yaml``: its env settings, its
pool sharded per worker), step them in lock step as PPO's rollout does (one action per env, then
wait for all), with seeded random actions among the valid ones, untimed for ``--warmup`` seconds
(the caches of the first episodes), then for ``--seconds``, and print steps/s and episodes/s, in
the ``--order`` given (alternate them: the disk caches the first run fills serve the later ones).
Run: ``python bench/bench_ray_envs.py [--envs 2] [--seconds 45] [--order subproc,ray,ray,subproc]``
(the ray extra installed).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _actions(rng: np.random.Generator, masks: list[np.ndarray]) -> np.ndarray:
    return np.array([int(rng.choice(np.flatnonzero(m))) for m in masks])


def bench_subproc(cfg, seconds: float, seed: int, warmup: float = 0.0, rounds: int = 0) -> dict:
    """Steps/s of ``make_vec_env``'s SubprocVecEnv (the training workers)."""
    from agents.train import make_vec_env

    t0 = time.perf_counter()
    vec = make_vec_env(cfg, None, subprocesses=True)
    vec.seed(seed)
    vec.reset()
    masks = [np.asarray(m) for m in vec.env_method("action_masks")]
    start = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    for phase in ("warmup", "timed"):
        steps = episodes = 0
        reward = 0.0
        t0 = time.perf_counter()
        while (steps < rounds * cfg.n_envs) if rounds and phase == "timed" else time.perf_counter() - t0 < (warmup if phase == "warmup" else seconds):
            _, rs, dones, infos = vec.step(_actions(rng, masks))
            reward += float(np.sum(rs))
            steps += len(dones)
            episodes += int(dones.sum())
            masks = [np.asarray((vec.reset_infos[i] if d else infos[i])["action_mask"]) for i, d in enumerate(dones)]
    dt = time.perf_counter() - t0
    vec.close()
    return {"backend": "SubprocVecEnv", "start_s": start, "steps": steps, "episodes": episodes, "reward_sum": reward, "seconds": dt, "steps_per_s": steps / dt, "episodes_per_s": episodes / dt}


def bench_ray(cfg, seconds: float, seed: int, warmup: float = 0.0, rounds: int = 0) -> dict:
    """Steps/s of one Ray actor per env (each the same env as the SubprocVecEnv worker)."""
    import ray

    from agents.train import make_env, shard_task_set

    @ray.remote(num_cpus=1)
    class EnvActor:
        def __init__(self, spec, env_d, cache, seed):
            self.env = make_env(spec, env_d, design_cache_size=cache)
            _, info = self.env.reset(seed=seed)
            self.mask = info["action_mask"]

        def mask0(self):
            return self.mask

        def step(self, a):
            _, r, term, trunc, info = self.env.step(int(a))
            done = term or trunc
            if done:
                _, info = self.env.reset()
            return done, float(r), info["action_mask"]

    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=max(cfg.n_envs, 2), include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    env_d = cfg.env.model_dump()
    specs = [shard_task_set(cfg.train_tasks, cfg.env.max_parts, i, cfg.n_envs) if cfg.shard_tasks else cfg.train_tasks for i in range(cfg.n_envs)]
    actors = [EnvActor.remote(specs[i], env_d, cfg.design_cache_size, seed + i) for i in range(cfg.n_envs)]
    masks = [np.asarray(m) for m in ray.get([a.mask0.remote() for a in actors])]
    start = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    for phase in ("warmup", "timed"):
        steps = episodes = 0
        reward = 0.0
        t0 = time.perf_counter()
        while (steps < rounds * cfg.n_envs) if rounds and phase == "timed" else time.perf_counter() - t0 < (warmup if phase == "warmup" else seconds):
            out = ray.get([a.step.remote(x) for a, x in zip(actors, _actions(rng, masks))])
            steps += len(out)
            episodes += sum(d for d, _, _ in out)
            reward += float(sum(r for _, r, _ in out))
            masks = [np.asarray(m) for _, _, m in out]
    dt = time.perf_counter() - t0
    ray.shutdown()
    return {"backend": "ray actors", "start_s": start, "steps": steps, "episodes": episodes, "reward_sum": reward, "seconds": dt, "steps_per_s": steps / dt, "episodes_per_s": episodes / dt}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=2, help="env workers (default 2: the cores of the project machine)")
    ap.add_argument("--seconds", type=float, default=45.0, help="stepping time per backend")
    ap.add_argument("--warmup", type=float, default=15.0, help="untimed stepping first, seconds")
    ap.add_argument("--order", default="subproc,ray,ray,subproc", help="the runs, in order (subproc, ray)")
    ap.add_argument("--rounds", type=int, default=0,
                    help="time this many lock-step rounds (after no warm-up: use --warmup 0) instead of --seconds: both backends then run the same episodes")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from agents.train import load_train_config

    cfg, _ = load_train_config()
    cfg = cfg.model_copy(update={"n_envs": args.envs})
    rows = []
    for b in args.order.split(","):
        rows.append((bench_ray if b.strip() == "ray" else bench_subproc)(cfg, args.seconds, args.seed, args.warmup, args.rounds))
        print(json.dumps(rows[-1]), flush=True)
    rate = {b: float(np.mean([r["steps_per_s"] for r in rows if r["backend"] == b])) for b in ("SubprocVecEnv", "ray actors") if any(r["backend"] == b for r in rows)}
    if len(rate) == 2:
        print(json.dumps({"mean_steps_per_s": rate, "ray_over_subproc": rate["ray actors"] / rate["SubprocVecEnv"]}))


if __name__ == "__main__":
    main()
