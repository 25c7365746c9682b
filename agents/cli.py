"""``gafd train``, ``gafd compare``, ``gafd convert-checkpoint`` and ``gafd library`` (registered through the ``gafd.commands`` entry point)."""

from __future__ import annotations

import argparse

from agents import require_rl
from gafd.errors import ConfigError
from gafd.parallel import add_ray_option, check_parallel_args


def _cmd_train(args: argparse.Namespace) -> int:
    require_rl("gafd train")
    from agents.train import load_train_config, train
    from gafd.cli import check_range, check_seed
    from gafd.io import check_output_dir

    if args.timesteps is not None:
        check_range("--timesteps", args.timesteps, 1)
    if args.max_minutes is not None:
        check_range("--max-minutes", args.max_minutes, above=0)
    check_seed("--seed", args.seed)
    out = args.out if args.out is not None else load_train_config(args.config)[0].out_dir
    check_output_dir(out, force=True, flag="--out" if args.out is not None else "the config's out_dir")
    run = train(args.config, out_dir=args.out, total_timesteps=args.timesteps, max_wall_minutes=args.max_minutes, seed=args.seed)
    print(f"model: {run / 'ppo_gafd.pt'}")
    return 0


def _cmd_convert(args: argparse.Namespace) -> int:
    require_rl("gafd convert-checkpoint", ("torch", "stable_baselines3", "sb3_contrib"))
    from agents.checkpoint import convert_sb3_zip

    dst = convert_sb3_zip(args.src, args.dst, trust_pickle=args.trust_pickle, force=args.force)
    print(f"wrote {dst}")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    from agents.compare import compare
    from gafd.cli import check_range, check_seed
    from gafd.design_config import TOP_RANGE
    from gafd.io import check_output_dir

    from agents.compare import check_policy_names

    names = [s.strip() for s in args.policies.split(",") if s.strip()]
    if not names:
        raise ConfigError("--policies is empty: give e.g. baseline,ppo,random,oracle")
    check_range("--samples", args.samples, 1)
    names = check_policy_names(names, args.samples)  # unknown names and budgets: one line before any work
    if any(n.startswith("ppo") for n in names):  # the other policies need no torch
        require_rl(f"gafd compare --policies {','.join(n for n in names if n.startswith('ppo'))}", ("torch", "stable_baselines3", "sb3_contrib"))
    check_range("--episodes", args.episodes, 1)
    check_range("--max-designs", args.max_designs, 1)
    check_range("--save-designs", args.save_designs, 0)
    check_range("--jobs", args.jobs, 1)
    check_parallel_args(args.jobs, args.ray)
    if args.k is not None:  # a part has at most TOP_RANGE[1] ranked grasp sets to fill the slots with
        check_range("--k", args.k, *TOP_RANGE)
    check_seed("--seed", args.seed)
    check_output_dir(args.out, force=args.force, flag="--out")
    res = compare(
        names, args.tasks, episodes=args.episodes, seed=args.seed, out=args.out, checkpoint=args.checkpoint,
        max_designs=args.max_designs, k=args.k, max_parts=args.max_parts, save_designs=args.save_designs,
        progress=not args.quiet, n_samples=args.samples, simulate=args.simulate, jobs=args.jobs,
        trust_pickle=args.trust_pickle, ray=args.ray, env_version=args.env_version,
    )
    print(res["markdown"])
    print(f"wrote {args.out}/results.json, results.md and plots")
    return 0


def _library(spec: str):
    from envs.library import LibraryTaskSet
    from envs.tasks import load_task_set

    lib = load_task_set(spec)
    if not isinstance(lib, LibraryTaskSet):
        raise ConfigError(f"{spec!r} is not a part library (give library:train, library:validation, library:test or a kind: library file)")
    return lib


def _cmd_library(args: argparse.Namespace) -> int:
    import json

    from gafd.cli import check_range

    lib = _library(args.library)
    if args.action == "info":
        store = lib.store()
        stored = lib.prepared_count() if args.count else None
        out = {"library": lib.name, "parts": lib.n_entries, "distinct_tasks": lib.n_distinct_tasks(),
               "n_parts": list(lib.spec.n_parts), "store": store.info(), "prepared": stored}
        print(json.dumps(out, indent=2))
        return 0
    check_range("--jobs", args.jobs, 1)
    check_parallel_args(args.jobs, args.ray)
    from tqdm import tqdm

    from envs.library import build_library

    from envs import V1_DEFAULTS

    features = None if args.no_features else {"k": args.k if args.k is not None else V1_DEFAULTS["k"], "distinct_mm": args.distinct_mm,
                                               "pair_res_mm": args.pair_res_mm if args.pair_res_mm is not None else V1_DEFAULTS["pair_res_mm"],
                                               "solo_features": not args.no_solo}
    if features is not None:
        check_range("--k", features["k"], 1, 100)
        check_range("--pair-res-mm", features["pair_res_mm"], 0.1, 5.0)
        check_range("--distinct-mm", features["distinct_mm"], 0.0)
    with tqdm(total=lib.n_entries, desc=f"preparing {lib.name}", unit="part", disable=args.quiet) as bar:
        res = build_library(lib, jobs=args.jobs, progress=lambda done, total: bar.update(done - bar.n), features=features, ray=args.ray)
    print(f"{lib.name}: {res['entries']} parts, {res['prepared']} prepared, {res['already']} already stored, "
          f"{len(res['failed'])} failed, {res['seconds']:.1f} s; store {res['store']['path']} "
          f"({res['store']['entries']} entries, {res['store']['bytes'] / 1e6:.1f} MB)")
    for j, err in res["failed"].items():
        print(f"  part {j}: {err}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add the agents' subcommands to the ``gafd`` parser."""
    p = sub.add_parser("train", help="train a MaskablePPO policy on the environment (configs/train/ppo.yaml)")
    p.add_argument("--config", default=None, help="training config YAML (default configs/train/ppo.yaml)")
    p.add_argument("--out", default=None, help="run folder parent (default: the config's out_dir, runs/ppo)")
    p.add_argument("--timesteps", type=int, default=None, help="override total_timesteps")
    p.add_argument("--max-minutes", type=float, default=None, help="override max_wall_minutes")
    p.add_argument("--seed", type=int, default=None, help="override the seed")
    p.set_defaults(func=_cmd_train)

    c = sub.add_parser("compare", help="run policies side by side on the same tasks; write results.json, results.md, plots")
    c.add_argument("--policies", default="baseline,ppo,random,oracle",
                   help="comma-separated: baseline (the paper's loop), paper_greedy (its one-shot rule), ppo, ppo_search[:N], random, "
                        "random_search[:N] (N designs, default --samples), oracle (exact up to 3 parts), oracle_enum (enumerates up to "
                        "--max-designs), beam_search[:N] (width N, default --samples), best_known[:N] (exact up to 3 parts, "
                        "else beam and local search of at most N designs, default 2000; never below another policy on a task)")
    c.add_argument("--tasks", default="configs/train/pool_test.yaml", help="task set (name, YAML file, folder:PATH, library:test, dev:GRIPPER[:PATH] the development parts that fit GRIPPER, "
                        "2-4 at a time, from PATH or $GAFD_DEV_PARTS)")
    c.add_argument("--episodes", type=int, default=20, help="number of tasks (one episode per policy each)")
    c.add_argument("--seed", type=int, default=0, help="seed of the task draw and of the random policy")
    c.add_argument("--out", required=True, help="output folder")
    c.add_argument("--force", action="store_true", help="write into an existing, non-empty --out (its results files are replaced)")
    c.add_argument("--checkpoint", default=None, help="PPO policy file (default agents/checkpoints/ppo_gafd.pt)")
    c.add_argument("--trust-pickle", action="store_true",
                   help="also accept a stable-baselines3 zip as --checkpoint: it is unpickled, which runs any code it holds (trusted files only)")
    c.add_argument("--max-designs", type=int, default=256, help="oracle_enum searches tasks with at most this many designs; oracle searches every task of up to 3 parts and larger ones with at most this many")
    c.add_argument("--k", type=int, default=None, help="grasp slots per part (default: the checkpoint's, else 4)")
    c.add_argument("--max-parts", type=int, default=None, help="max parts (default: the checkpoint's, else 3, v1: 6)")
    c.add_argument("--env-version", choices=["v0", "v1", "v2"], default=None,
                   help="the env's settings without a PPO checkpoint: v0 (K 4, 3 parts), v1 (gafd/MultiFunctionFinger-v1: K 4, 6 parts, "
                        "lattice pair features) or v2 (v1 and each slot's one-part design figures); with one, the checkpoint's (must agree)")
    c.add_argument("--save-designs", type=int, default=0, help="export baseline and oracle designs of the N tasks where the baseline loses most")
    c.add_argument("--samples", type=int, default=8, help="distinct designs scored per task by ppo_search / random_search (proposals are drawn until that many are distinct, at most 4x as many draws)")
    c.add_argument("--simulate", default=None, action=argparse.BooleanOptionalAction,
                   help="MuJoCo pick in the reward (default: the checkpoint's setting)")
    c.add_argument("--jobs", type=int, default=1, help="worker processes (tasks in parallel; same results for any number)")
    add_ray_option(c)
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_compare)

    lb = sub.add_parser("library", help="prepare a part library once (grasp stage of every part, stored on disk) or show its state")
    lb.add_argument("action", choices=["build", "info"], help="build: prepare every part not yet stored; info: sizes and the store")
    lb.add_argument("library", nargs="?", default="library:train", help="library:train|validation|test or a kind: library YAML file")
    lb.add_argument("--jobs", type=int, default=1, help="worker processes (build)")
    add_ray_option(lb)
    lb.add_argument("--count", action="store_true", help="info: count the parts already prepared (draws every part)")
    lb.add_argument("--k", type=int, default=None, help="build: grasp slots per part of the env features stored too (default: v1's, 4)")
    lb.add_argument("--distinct-mm", type=float, default=6.0, help="build: the env's distinctness of grasp sets, mm (default 6.0)")
    lb.add_argument("--pair-res-mm", type=float, default=None, help="build: lattice spacing of the pair features, mm (default: v1's, 1.0)")
    lb.add_argument("--no-features", action="store_true", help="build: store stages 1-2 only, not the env's per-part features")
    lb.add_argument("--no-solo", action="store_true", help="build: not the one-part design figures of each slot (v2 reads them; ~1 s per part)")
    lb.add_argument("--quiet", action="store_true", help="no progress bar")
    lb.set_defaults(func=_cmd_library)

    v = sub.add_parser("convert-checkpoint", help="convert a stable-baselines3 MaskablePPO zip into a safe GAFD policy file (.pt)")
    v.add_argument("src", help="the SB3 zip (e.g. a run's eval/best_model.zip); its env settings come from SRC's stem + .json if present")
    v.add_argument("dst", nargs="?", default=None, help="the policy file to write (default: SRC with the suffix .pt)")
    v.add_argument("--trust-pickle", action="store_true", help="required: reading the zip unpickles it, which runs any code it holds")
    v.add_argument("--force", action="store_true", help="replace an existing DST")
    v.set_defaults(func=_cmd_convert)
