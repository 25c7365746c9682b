"""``gafd train``: MaskablePPO on a fixed pool of procedural ``train``-split tasks.

The run writes, under ``out_dir/<timestamp>/``: TensorBoard logs (``tb/``), one Monitor CSV per
worker (``monitor/``), the periodic evaluation on the validation pool (``eval/evaluations.npz``
and ``eval/best_model.zip``), checkpoints (``checkpoints/``), the final policy ``ppo_gafd.pt``
(the safe format of :mod:`agents.checkpoint`: tensors and JSON) with its metadata
``ppo_gafd.json`` (config, seeds, library versions, wall time, steps, ``workers_time_split_s``: the
workers' design builds, pick geometry, compile and trials, s) and ``learning_curve.csv``
(what ``gafd compare`` plots). ``ppo_gafd_sb3.zip`` is the whole final model in
stable-baselines3's format (optimizer state included) for resuming training; it and the other
SB3 zips of the run (``eval/best_model.zip``, ``checkpoints/``) are pickles, read by GAFD's
loaders only with ``--trust-pickle`` (``gafd convert-checkpoint`` turns one into a ``.pt``).

``gafd/MultiFunctionFinger-v1`` (``configs/train/ppo_v1.yaml``): ``env_version: v1`` fills the env
settings the config leaves out from ``envs.V1_DEFAULTS`` (6 parts, K = 4, lattice pair features);
task sets are named (``library:train``; workers share the library's prepared-part store on disk);
``policy: set`` trains :class:`agents.set_policy.SetActorCriticPolicy` (sizes in ``set_policy``);
``validation`` replaces SB3's evaluation by the paired validation of :mod:`agents.validation`
(greedy policy vs the baseline on fixed tasks, before learning, every ``every_minutes`` of wall
time between rollouts, and at the end: ``validation.csv`` / ``.json`` / ``.png``); ``warm_start: bc``
clones a teacher (:mod:`agents.warm_start`) before PPO. ``max_wall_minutes`` counts from the start
of the run (validation baseline and warm start included); the final validation follows it.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gafd.config import read_yaml, validate
from gafd.errors import ConfigError, GafdError
from gafd.io import write_bytes_atomic, write_json_atomic

__all__ = [
    "BCSettings", "EnvSettings", "PPOSettings", "SetPolicySettings", "TrainConfig", "ValidationSettings", "load_train_config", "make_env", "make_model", "make_vec_env", "shard_task_set",
    "single_thread", "train", "versions", "worker_seeds", "write_run_files",
]


class EnvSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    k: int = Field(default=4, ge=1)
    max_parts: int = Field(default=3, ge=1, le=8)
    distinct_mm: float = Field(default=6.0, ge=0)
    simulate: bool = False
    clash: bool = True
    reward: Any = None
    #: None: exact pair shares (v0); a spacing in mm: the batched lattice shares (v1: 1.0)
    pair_res_mm: float | None = Field(default=None, ge=0.1, le=5.0)
    #: pay the reward minus the paper's design's on the same task (``info["reward_absolute"]`` keeps the absolute one)
    relative_reward: bool = False
    #: each slot's one-part design figures in the observation (v2)
    solo_features: bool = False


class SetPolicySettings(BaseModel):
    """The sizes of :class:`agents.set_policy.SetActorCriticPolicy` (``policy: set``)."""

    model_config = ConfigDict(extra="forbid")

    embed_dim: int = Field(default=64, ge=4)
    pi: list[int] = Field(default_factory=lambda: [64])
    vf: list[int] = Field(default_factory=lambda: [64])


class ValidationSettings(BaseModel):
    """Paired validation on a fixed task set (:mod:`agents.validation`), on wall-clock intervals."""

    model_config = ConfigDict(extra="forbid")

    tasks: str = "library:validation"
    n_tasks: int = Field(default=100, ge=1)
    every_minutes: float = Field(default=10.0, gt=0)
    #: also evaluate before the first update (the curve's first point: the untrained or warm-started policy)
    at_start: bool = True
    #: None: the env's ``simulate`` (the MuJoCo pick in the validation reward as in training); false: no pick
    #: in the validation episodes (several times cheaper while the pick is slow; the curve then omits the pick term)
    simulate: bool | None = None
    #: the baseline's episodes on the fixed tasks (once per run) must end within this (a clear error otherwise)
    max_baseline_minutes: float = Field(default=15.0, gt=0)


class BCSettings(BaseModel):
    """Behaviour cloning before PPO (``warm_start: bc``; :mod:`agents.warm_start`)."""

    model_config = ConfigDict(extra="forbid")

    teacher_tasks: int = Field(default=400, ge=1)
    teacher_seconds: float = Field(default=600.0, gt=0)
    #: random_search(n_samples) designs per teacher task; 0: the teacher is the paper's baseline alone
    n_samples: int = Field(default=8, ge=0)
    #: random_search replaces the baseline's decisions on a task only when better by more than this
    teacher_margin: float = Field(default=0.0, ge=0.0)
    #: the teacher's own policy: the paper's loop (``baseline``) or the one-design rule on the slots
    #: whose one-part design is feasible (``solo_greedy``, needs nothing but v2's figures)
    teacher: Literal["baseline", "solo_greedy"] = "baseline"
    #: weight of the teacher steps that depart from the paper's decision (:func:`agents.warm_start.behaviour_clone`)
    departure_weight: float = Field(default=1.0, ge=1.0)
    #: after the scored teacher tasks, this many seconds (per worker) of tasks where only the teacher's
    #: decisions are recorded, no design built (for a deterministic one-design teacher: solo_greedy)
    imitation_seconds: float = Field(default=0.0, ge=0.0)
    #: the cloning's own time bound (epochs stop there; None: all epochs). Counts in max_wall_minutes.
    fit_seconds: float | None = Field(default=None, gt=0)
    epochs: int = Field(default=20, ge=1)
    lr: float = Field(default=1e-3, gt=0)
    batch_size: int = Field(default=256, ge=1)
    #: the teacher's env scores designs with the MuJoCo pick (None: as the training env). False: the teacher
    #: ranks designs without it (about 3x cheaper; PPO then trains with the pick)
    teacher_simulate: bool | None = None
    #: worker processes that play the teacher (each its own task draws)
    teacher_jobs: int = Field(default=1, ge=1)
    #: share of the teacher steps held out for early stopping (:func:`agents.warm_start.behaviour_clone`)
    holdout: float = Field(default=0.0, ge=0.0, le=0.5)


class PPOSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    learning_rate: float = Field(default=3e-4, gt=0)
    n_steps: int = Field(default=256, ge=8)
    batch_size: int = Field(default=128, ge=8)
    n_epochs: int = Field(default=8, ge=1)
    gamma: float = Field(default=1.0, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, gt=0, le=1)
    ent_coef: float = Field(default=0.01, ge=0)
    clip_range: float = Field(default=0.2, gt=0)
    net_arch: list[int] = Field(default_factory=lambda: [128, 128])


class TrainConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    seed: int = 0
    train_tasks: str = "pool_train.yaml"
    val_tasks: str = "pool_validation.yaml"
    #: v1 / v2: the env settings not given in ``env`` take ``envs.V1_DEFAULTS`` (max_parts 6, k 4,
    #: pair_res_mm 1.0) / ``envs.V2_DEFAULTS`` (v1's and solo_features)
    env_version: Literal["v0", "v1", "v2"] = "v0"
    env: EnvSettings = Field(default_factory=EnvSettings)
    #: mlp: SB3's MultiInputPolicy (``ppo.net_arch``); set: the permutation-invariant SetActorCriticPolicy
    policy: Literal["mlp", "set"] = "mlp"
    set_policy: SetPolicySettings = Field(default_factory=SetPolicySettings)
    #: paired validation (replaces the SB3 evaluation on ``val_tasks`` when given)
    validation: ValidationSettings | None = None
    warm_start: Literal["none", "bc"] = "none"
    bc: BCSettings = Field(default_factory=BCSettings)
    design_cache_size: int = Field(default=8192, ge=16)
    n_envs: int = Field(default=2, ge=1, le=16)
    #: give each worker a disjoint slice of a finite task pool (task i to worker i % n_envs), so that
    #: each task's grasp stage runs in one process only instead of in every worker
    shard_tasks: bool = True
    total_timesteps: int = Field(default=200_000, ge=1)
    max_wall_minutes: float = Field(default=38.0, gt=0)
    #: with ``env.simulate``: the first this many minutes of learning score designs without the
    #: MuJoCo pick (several times faster), then the pick joins the reward for the rest of the run;
    #: 0 keeps the pick in from the start. The validation curve always uses ``env`` as given.
    pick_after_minutes: float = Field(default=0.0, ge=0)
    eval_freq_steps: int = Field(default=4096, ge=1)
    eval_episodes: int = Field(default=20, ge=1)
    checkpoint_freq_steps: int = Field(default=16384, ge=1)
    out_dir: str = "runs/ppo"
    ppo: PPOSettings = Field(default_factory=PPOSettings)

    @model_validator(mode="after")
    def _v1_defaults(self) -> "TrainConfig":
        if self.env_version != "v0":
            from envs import version_defaults

            given = self.env.model_fields_set
            upd = {k: v for k, v in version_defaults(self.env_version).items() if k not in given}
            if upd:
                object.__setattr__(self, "env", self.env.model_copy(update=upd))
        return self


def _resolve(spec: str, base: Path) -> str:
    p = Path(spec)
    if not p.is_absolute() and (base / p).exists():
        return str((base / p).resolve())
    return spec


def load_train_config(path: str | Path | None = None) -> tuple[TrainConfig, Path]:
    """The training config (``configs/train/ppo.yaml`` by default), task paths resolved."""
    from agents import TRAIN_CONFIG

    p = Path(path) if path is not None else TRAIN_CONFIG
    if not p.is_file():
        raise ConfigError(f"training config {p} not found")
    cfg = validate(TrainConfig, read_yaml(p), str(p))
    upd: dict[str, Any] = {"train_tasks": _resolve(cfg.train_tasks, p.parent), "val_tasks": _resolve(cfg.val_tasks, p.parent)}
    if cfg.validation is not None:
        upd["validation"] = cfg.validation.model_copy(update={"tasks": _resolve(cfg.validation.tasks, p.parent)})
    cfg = cfg.model_copy(update=upd)
    return cfg, p


def versions() -> dict[str, str]:
    """Versions of the libraries a run depends on."""
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("gafd", "gymnasium", "stable-baselines3", "sb3-contrib", "torch", "numpy", "mujoco", "trimesh", "manifold3d"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "absent"
    return out


def single_thread() -> None:
    """One BLAS / OpenMP / torch thread in this process (the workers of a run share the cores).

    The BLAS libraries numpy and scipy load are limited through :func:`threadpoolctl.threadpool_limits`
    (an environment variable set after numpy is imported would not reach them); torch, where it is
    installed, through ``torch.set_num_threads``.
    """
    import numpy  # noqa: F401  (load the BLAS libraries so that the limit reaches them)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    try:
        import torch
    except ImportError:  # the design-only install (no ``rl`` extra)
        return
    torch.set_num_threads(1)


def worker_seeds(seed: int, n_envs: int) -> list[int]:
    """The seeds the training workers' environments get on their first reset.

    ``MaskablePPO(seed=seed)`` seeds its vec env (``VecEnv.seed``: ``seed + i`` for worker ``i``),
    which overrides any reset seed the workers were made with; :func:`train` relies on that and
    records these (``worker_seeds`` in ``ppo_gafd.json``).
    """
    return [int(seed) + i for i in range(n_envs)]


def make_env(task_spec: str, env: EnvSettings | dict, *, design_cache_size: int | None = None, monitor: str | None = None, **extra):
    """A ``MultiFunctionFingerEnv`` on ``task_spec`` with the given settings (optionally in a Monitor)."""
    single_thread()
    import envs.multifunction_finger as mf

    es = env if isinstance(env, EnvSettings) else EnvSettings(**env)
    e = mf.MultiFunctionFingerEnv(task_spec, **es.model_dump(), design_cache_size=design_cache_size, **extra)
    if monitor is not None:
        from stable_baselines3.common.monitor import Monitor

        e = Monitor(e, monitor, info_keywords=("reward_epsilon", "reward_collision_free"))
    return e


def shard_task_set(task_spec: str, max_parts: int, worker: int, n_workers: int):
    """Tasks ``worker, worker + n_workers, ...`` of a finite task set (the set itself when infinite or too small)."""
    from envs.tasks import ConfigTaskSet, load_task_set

    ts = load_task_set(task_spec, max_parts=max_parts)
    if n_workers <= 1 or len(ts) >= 2**31 - 1 or len(ts) < n_workers:
        return task_spec
    cs = ConfigTaskSet([ts.task(i) for i in range(worker, len(ts), n_workers)], name=f"{ts.name}[{worker}::{n_workers}]")
    cs.resample_infeasible = ts.resample_infeasible  # a generated task the grasp stage cannot take is redrawn as before
    return cs


def _env_fn(task_spec, env: dict, cache: int, monitor: str | None, seed: int | None = None):
    """A factory of one environment; ``seed``: reset it with this seed when made (the evaluation
    env, which no model seeds; the training workers are seeded by the model, see :func:`worker_seeds`)."""
    def _f():
        e = make_env(task_spec, env, design_cache_size=cache, monitor=monitor)
        if seed is not None:
            e.reset(seed=seed)
        return e

    return _f


def make_vec_env(cfg: "TrainConfig", monitor_dir: Path | None, *, subprocesses: bool | None = None):
    """The training workers of ``cfg`` as a vec env (a SubprocVecEnv for ``n_envs`` > 1 unless
    ``subprocesses`` is False), each on its slice of the pool with ``shard_tasks``; unseeded until the
    model seeds it (:func:`worker_seeds`)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    env_d = cfg.env.model_dump()
    specs = [shard_task_set(cfg.train_tasks, cfg.env.max_parts, i, cfg.n_envs) if cfg.shard_tasks else cfg.train_tasks
             for i in range(cfg.n_envs)]
    fns = [_env_fn(specs[i], env_d, cfg.design_cache_size, None if monitor_dir is None else str(monitor_dir / str(i)))
           for i in range(cfg.n_envs)]
    sub = cfg.n_envs > 1 if subprocesses is None else subprocesses
    return SubprocVecEnv(fns) if sub else DummyVecEnv(fns)


def make_model(cfg: "TrainConfig", venv, tensorboard_log: str | None = None):
    """The MaskablePPO of ``cfg`` on ``venv``, seeded with ``cfg.seed`` (which seeds ``venv``)."""
    from sb3_contrib import MaskablePPO

    p = cfg.ppo
    if cfg.policy == "set":
        from agents.set_policy import SetActorCriticPolicy

        sp = cfg.set_policy
        policy: Any = SetActorCriticPolicy
        kwargs = {"net_arch": {"pi": list(sp.pi), "vf": list(sp.vf)}, "features_extractor_kwargs": {"embed_dim": sp.embed_dim}}
    else:
        policy, kwargs = "MultiInputPolicy", {"net_arch": list(p.net_arch)}
    return MaskablePPO(
        policy, venv, learning_rate=p.learning_rate, n_steps=p.n_steps, batch_size=p.batch_size,
        n_epochs=p.n_epochs, gamma=p.gamma, gae_lambda=p.gae_lambda, ent_coef=p.ent_coef, clip_range=p.clip_range,
        policy_kwargs=kwargs, tensorboard_log=tensorboard_log, seed=cfg.seed, device="cpu", verbose=0,
    )


def _evaluate(val_log, model, t_start: float, phase: str = "ppo", env: dict | None = None) -> dict:
    """One paired validation of ``model``'s greedy policy, logged (and printed on one line); with
    ``env`` (the training env settings) the policy is also saved to ``run/validated/step_N_PHASE.pt``."""
    from agents.policies import PPOPolicy

    pol = PPOPolicy(model.policy)
    was = model.policy.training
    model.policy.set_training_mode(False)
    try:
        row = val_log.add(val_log.val.evaluate(pol), wall_minutes=(time.perf_counter() - t_start) / 60,
                          timesteps=int(model.num_timesteps), phase=phase)
    finally:
        model.policy.set_training_mode(was)
    if env is not None:  # each validated policy kept (safe format), so a run's best point can be shipped
        from agents.checkpoint import save_policy

        save_policy(model.policy, val_log.run / "validated" / f"step_{row['timesteps']:07d}_{phase}.pt", env=env)
    print(f"\ngafd train: validation at {row['wall_minutes']:.1f} min, step {row['timesteps']}: policy - baseline "
          f"{row['diff_mean']:+.4f} [{row['diff_ci_low']:+.4f}, {row['diff_ci_high']:+.4f}] on {row['n_tasks']} tasks "
          f"({row['seconds']:.0f} s)", file=sys.stderr)
    return row


def _callbacks(cfg: TrainConfig, run: Path, eval_env, total: int, t_start: float, t_learn0: float | None = None, val_log=None):
    from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from tqdm import tqdm

    t_learn0 = t_start if t_learn0 is None else t_learn0

    class Progress(BaseCallback):
        """tqdm bar over the timesteps; stops training at the wall-clock limit."""

        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.last = 0
            self.stopped_by_time = False
            self.pick_pending = bool(cfg.env.simulate and cfg.pick_after_minutes > 0)
            self.pick_from_step = 0 if not self.pick_pending else None

        def _on_training_start(self) -> None:
            if self.bar is not None:
                self.bar.close()
            self.last = self.model.num_timesteps
            self.bar = tqdm(total=total, initial=self.last, desc="gafd train", unit="step", file=sys.stderr, mininterval=2.0, dynamic_ncols=True)

        def _on_step(self) -> bool:
            n = self.num_timesteps
            self.bar.update(n - self.last)
            self.last = n
            buf = self.model.ep_info_buffer
            if buf and n % 64 < cfg.n_envs:
                import numpy as np

                self.bar.set_postfix(ep_rew=f"{np.mean([e['r'] for e in buf]):.3f}", refresh=False)
            if self.pick_pending and time.perf_counter() - t_learn0 > cfg.pick_after_minutes * 60:
                self.training_env.env_method("set_simulate", True)
                self.pick_pending = False
                self.pick_from_step = int(n)
                print(f"\ngafd train: the MuJoCo pick joins the reward at step {n}", file=sys.stderr)
            if time.perf_counter() - t_start > cfg.max_wall_minutes * 60:
                self.stopped_by_time = True
                return False
            return True

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()
                self.bar = None

    class Validation(BaseCallback):
        """Paired validation every ``validation.every_minutes`` of wall time (between rollouts)."""

        def __init__(self) -> None:
            super().__init__()
            self.last = time.perf_counter()

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            if time.perf_counter() - self.last >= cfg.validation.every_minutes * 60:
                _evaluate(val_log, self.model, t_start, env=cfg.env.model_dump())
                self.last = time.perf_counter()

    prog = Progress()
    cbs: list = [prog]
    if val_log is not None:
        cbs.append(Validation())
    else:
        cbs.append(MaskableEvalCallback(
            eval_env, n_eval_episodes=cfg.eval_episodes, eval_freq=max(cfg.eval_freq_steps // cfg.n_envs, 1),
            log_path=str(run / "eval"), best_model_save_path=str(run / "eval"), deterministic=True, verbose=0,
        ))
    cbs.append(CheckpointCallback(save_freq=max(cfg.checkpoint_freq_steps // cfg.n_envs, 1), save_path=str(run / "checkpoints"), name_prefix="ppo"))
    return CallbackList(cbs), prog


def make_validation(cfg: TrainConfig, run: Path):
    """The run's :class:`agents.validation.ValidationLog` (its baseline rewards computed now)."""
    from agents.validation import PairedValidation, ValidationLog

    v = cfg.validation
    es = cfg.env if v.simulate is None else cfg.env.model_copy(update={"simulate": v.simulate})
    env = make_env(v.tasks, es, design_cache_size=cfg.design_cache_size)
    return ValidationLog(run, PairedValidation(env, v.n_tasks, seed=cfg.seed, max_seconds=v.max_baseline_minutes * 60),
                         meta={"every_minutes": v.every_minutes, "env": es.model_dump()})


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def warm_start_bc(cfg: TrainConfig, model, t_start: float) -> dict:
    """Behaviour cloning of ``model.policy`` from the teacher on training tasks (:mod:`agents.warm_start`)."""
    from agents.warm_start import behaviour_clone, teacher_data_parallel

    b = cfg.bc
    es = cfg.env if b.teacher_simulate is None else cfg.env.model_copy(update={"simulate": b.teacher_simulate})
    data = teacher_data_parallel(cfg.train_tasks, es.model_dump(), n_tasks=b.teacher_tasks, max_seconds=b.teacher_seconds,
                                 n_samples=b.n_samples, seed=cfg.seed + 7, jobs=b.teacher_jobs, margin=b.teacher_margin,
                                 teacher=b.teacher, imitation_seconds=b.imitation_seconds)
    fit = behaviour_clone(model.policy, data["steps"], epochs=b.epochs, batch_size=b.batch_size, lr=b.lr, seed=cfg.seed,
                          holdout=b.holdout, departure_weight=b.departure_weight, max_seconds=b.fit_seconds)
    out = {**{k: v for k, v in data.items() if k != "steps"}, "teacher_steps": len(data["steps"]), "bc": fit}
    print(f"gafd train: behaviour cloning on {data['tasks']} teacher tasks + {data.get('imitated_tasks', 0)} decision-only tasks "
          f"({data['seconds']:.0f} s; {data.get('replaced', 0)} replaced by the loop or random search; teacher "
          f"{data['teacher_mean']:.3f} vs baseline {data['baseline_mean']:.3f}): cross-entropy "
          f"{fit['ce_before']:.3f} -> {fit['ce_after']:.3f} (held out: {_num(fit['ce_holdout_before'])} -> {_num(fit['ce_holdout_after'])}, "
          f"epoch {fit['best_epoch']} of {fit['epochs']}) in {fit['seconds']:.0f} s", file=sys.stderr)
    return out


def _kill(venv) -> None:
    """Stop the workers of a SubprocVecEnv whose pipes are broken (one worker died mid-step)."""
    for proc in getattr(venv, "processes", []):
        if proc.is_alive():
            proc.terminate()
        proc.join(timeout=5)
    venv.closed = True


def write_run_files(run: Path, model, cfg: "TrainConfig", cfg_path: Path, **extra) -> None:
    """learning_curve.csv and ppo_gafd.json of a run (also used to ship a checkpoint of a run)."""
    import torch

    rows = _learning_curve(run)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=["timesteps", "source", "reward"])
    w.writeheader()
    w.writerows(rows)
    write_bytes_atomic(run / "learning_curve.csv", buf.getvalue().encode())
    from agents import repo_relative as rel

    conf = cfg.model_dump()
    conf.update(train_tasks=rel(cfg.train_tasks), val_tasks=rel(cfg.val_tasks))
    meta = {
        "env": cfg.env.model_dump(), "train_tasks": rel(cfg.train_tasks), "val_tasks": rel(cfg.val_tasks),
        "config_file": rel(cfg_path), "config": conf,
        "seed": cfg.seed, "worker_seeds": worker_seeds(cfg.seed, cfg.n_envs),
        "timesteps": int(model.num_timesteps), "torch_threads": torch.get_num_threads(), "versions": versions(),
        "created": time.strftime("%Y-%m-%d %H:%M:%S"), **extra,
    }
    write_json_atomic(run / "ppo_gafd.json", meta)


def _learning_curve(run: Path) -> list[dict]:
    """Rows (timesteps, source, reward) from the eval file and the Monitor CSVs."""
    import numpy as np

    rows: list[dict] = []
    f = run / "eval" / "evaluations.npz"
    if f.exists():
        d = np.load(f)
        for t, r in zip(d["timesteps"], d["results"]):
            rows.append({"timesteps": int(t), "source": "validation", "reward": float(np.mean(r))})
    vf = run / "validation.json"
    if vf.exists():  # the paired validation: the greedy policy's mean absolute reward on the fixed tasks
        for e in json.loads(vf.read_text()).get("evaluations", []):
            rows.append({"timesteps": int(e["timesteps"]), "source": "validation", "reward": float(e["policy_mean"])})
    eps: list[tuple[float, float, float]] = []
    for m in sorted((run / "monitor").glob("*.monitor.csv")):
        with open(m) as fh:
            head = fh.readline()
            try:
                t0 = float(json.loads(head.lstrip("#"))["t_start"])
            except Exception:
                t0 = 0.0
            for row in csv.DictReader(fh):
                eps.append((t0 + float(row["t"]), float(row["r"]), float(row["l"])))
    eps.sort()
    steps, win = 0, []
    for i, (_, r, l) in enumerate(eps):
        steps += int(l)
        win.append(r)
        if (i + 1) % 200 == 0:
            rows.append({"timesteps": steps, "source": "train_mean_last_200", "reward": float(np.mean(win[-200:]))})
    return rows


def train(config: str | Path | None = None, *, out_dir: str | Path | None = None, total_timesteps: int | None = None,
          max_wall_minutes: float | None = None, seed: int | None = None) -> Path:
    """Run one training; returns the run folder (holding ``ppo_gafd.pt``)."""
    single_thread()
    cfg, cfg_path = load_train_config(config)
    upd = {k: v for k, v in {"total_timesteps": total_timesteps, "max_wall_minutes": max_wall_minutes, "seed": seed}.items() if v is not None}
    if upd:
        cfg = cfg.model_copy(update=upd)
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv

    t_start = time.perf_counter()
    run = Path(out_dir or cfg.out_dir) / time.strftime("%Y%m%d-%H%M%S")
    (run / "monitor").mkdir(parents=True, exist_ok=True)
    env_d = cfg.env.model_dump()
    # fail early (in this process) on a bad task set or env setting
    make_env(cfg.train_tasks, env_d).close()
    set_random_seed(cfg.seed)
    venv = make_vec_env(cfg, run / "monitor")
    if cfg.env.simulate and cfg.pick_after_minutes > 0:
        venv.env_method("set_simulate", False)
    model = make_model(cfg, venv, tensorboard_log=str(run / "tb"))
    val_log, eval_env, extra = None, None, {}
    if cfg.validation is not None:
        val_log = make_validation(cfg, run)
        extra["validation_baseline_s"] = val_log.val.baseline_seconds
        print(f"gafd train: paired validation on {len(val_log.val.indices)} tasks of {cfg.validation.tasks} "
              f"(baseline {val_log.val.baseline_seconds:.0f} s)", file=sys.stderr)
    else:
        eval_env = DummyVecEnv([_env_fn(cfg.val_tasks, env_d, cfg.design_cache_size, None, cfg.seed + 99)])
    if val_log is not None and cfg.validation.at_start:
        _evaluate(val_log, model, t_start, phase="start", env=env_d)  # the untrained policy: the curve's first point
    if cfg.warm_start == "bc":
        extra["warm_start"] = warm_start_bc(cfg, model, t_start)
        if val_log is not None and cfg.validation.at_start:
            _evaluate(val_log, model, t_start, phase="after_bc", env=env_d)
    t_learn = time.perf_counter()
    cbs, prog = _callbacks(cfg, run, eval_env, cfg.total_timesteps, t_start, t_learn, val_log)
    try:
        model.learn(total_timesteps=cfg.total_timesteps, callback=cbs, tb_log_name="ppo")
    except (EOFError, BrokenPipeError, ConnectionResetError) as e:
        # a worker that dies is a bug, reported, not respawned (the embree segfault that killed
        # workers in long runs is fixed at its cause: gafd.raycast)
        _kill(venv)  # close() would wait forever on the surviving workers' pipes
        raise GafdError(f"gafd train: a training worker process died at step {model.num_timesteps} ({type(e).__name__}); "
                        f"checkpoints so far are in {run / 'checkpoints'}") from e
    learn_s = time.perf_counter() - t_learn
    from agents.checkpoint import save_policy

    save_policy(model.policy, run / "ppo_gafd.pt", env=env_d)
    model.save(str(run / "ppo_gafd_sb3.zip"))  # for resuming only: a pickle (see the module docstring)
    # where the workers' time went (designs they built: build, pick geometry, compile, trials)
    totals: dict[str, float] = {}
    for t in venv.env_method("get_wrapper_attr", "timing_totals"):
        for k, v in t.items():
            totals[k] = totals.get(k, 0.0) + float(v)
    venv.close()
    if val_log is not None:
        if not val_log.rows or val_log.rows[-1]["timesteps"] != int(model.num_timesteps):
            _evaluate(val_log, model, t_start, phase="end", env=env_d)
        extra["validation_seconds"] = [r["seconds"] for r in val_log.rows]
    write_run_files(
        run, model, cfg, cfg_path, env=env_d, stopped_by_wall_clock=prog.stopped_by_time,
        learn_wall_s=learn_s, total_wall_s=time.perf_counter() - t_start,
        pick_in_reward_from_step=prog.pick_from_step, workers_time_split_s=totals, env_version=cfg.env_version, policy=cfg.policy, **extra,
    )
    print(f"trained {model.num_timesteps} steps in {learn_s / 60:.1f} min; wrote {run}", file=sys.stderr)
    return run
