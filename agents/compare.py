"""``gafd compare``: every policy on the same tasks, in the same order; figures, table and plots.

Policies by name (:data:`agents.policies.POLICY_NAMES`); the searches take a budget in the name,
``ppo_search:4``, ``random_search:8`` (distinct designs scored) and ``beam_search:8`` (the
beam's width); a bare search name takes ``n_samples`` (``--samples``). For each task (one episode
per policy, in table order: the references last, so that they cannot warm the design cache for
the others' timings) it records the reward and its terms. The designs are memoised per task
across policies (the env's design cache): a design two policies build is built (and picked)
once, and counts in each policy's ``designs_evaluated``. ``best_known``'s value on a task is the
best over everything built on it: its own search's design, or another policy's where that is
better (:func:`best_of_task`), so it is never below any policy on a task. ``results.json``:

* ``policies[name]``: ``mean_reward``, ``ci95`` (BCa bootstrap of the mean, 2000 resamples,
  :mod:`agents.stats`; paired differences' CIs bootstrap the per-task differences),
  ``success_rate``, ``collision_free_rate``, ``mean_epsilon_final``, ``designs_evaluated`` (mean
  per task), ``seconds_per_task``, ``seconds_split_per_task`` (what the env spent on the designs
  it built afresh: ``build_s`` design builds, ``sim_geometry_s`` / ``sim_compile_s`` /
  ``sim_trial_s`` the MuJoCo pick's collision geometry, compile and trials, ``designs_built``),
  ``n_tasks``;
* ``tasks[i]``: index, name, parts, ``rewards`` (every policy's), the oracle's exactness;
* ``gap``: on the tasks the oracle searched exhaustively, baseline / ppo / oracle means and the
  fraction of the baseline-to-oracle gap the PPO closes;
* ``comparisons`` (all tasks) and ``comparisons_4_to_6_parts``: ``pairs["a - b"]``, the paired
  difference of ``ppo`` and ``random`` / ``baseline`` / ``paper_greedy``, and of each
  ``ppo_search:n`` and ``random_search:n`` (mean, BCa 95% CI of the per-task differences,
  ``excludes_0``, tasks won each way); ``share_of_best_known[policy]`` (mean reward / best
  known's mean, the paired difference and its CI, tasks at best known);
* ``groups[key][group]`` for ``key`` in ``n_parts``, ``family`` (the procedural family of each
  part, ``real`` for mesh files; a task counts in each family it holds) and ``gripper``: the tasks,
  each policy's mean reward, designs and seconds per task, and the comparisons there.
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents import repo_relative
from agents.stats import mean_ci
from gafd.errors import ConfigError, GafdError
from gafd.grasp_set import JAWS
from gafd.io import write_bytes_atomic, write_json_atomic

__all__ = ["CompareSetup", "ReplayPolicy", "TaskRunner", "WorkerSpec", "compare", "failure_kinds", "worker_runner"]

from agents.policies import POLICY_NAMES as ORDER  # noqa: E402  (table order)
from agents.policies import split_policy_name  # noqa: E402

#: policies compared against the baseline and the oracle in ``gap`` (``paper_greedy``, the paper's
#: one-shot rule, shows what the baseline's loop adds)
LEARNED = ("paper_greedy", "solo_greedy", "ppo", "ppo_search", "random", "random_search")


#: reward figures of built designs kept per process (the env's design cache, shared by every
#: policy's evaluation env): a best_known search builds up to 2000 designs of one task
DESIGN_CACHE_SIZE = 8192

#: the env's time totals (``MultiFunctionFingerEnv.timing_totals``) reported per episode
TIMING_KEYS = ("build_s", "sim_geometry_s", "sim_compile_s", "sim_trial_s", "designs_built")


def _episode(env, policy, index: int, save: str | None = None) -> dict[str, Any]:
    t0, c0 = time.perf_counter(), time.process_time()
    before = dict(getattr(env.unwrapped, "timing_totals", {}))
    opts: dict[str, Any] = {"task_index": index}
    if save is not None:
        opts["save_design"] = save
    obs, info = env.reset(options=opts)
    policy.reset(env)
    done, r, steps = False, 0.0, 0
    while not done:
        mask = env.unwrapped.action_masks()
        a = int(policy.predict(obs, mask))
        if not mask[a]:
            raise ConfigError(f"policy {policy.name} chose masked action {a}")
        obs, r, done, _, info = env.step(a)
        steps += 1
    parts = info.get("parts", {})
    eps = [p.get("epsilon_final") for p in parts.values() if p.get("epsilon_final") is not None]
    choice, left, right = env.unwrapped.decisions()
    return {
        "reward": float(r), "reward_epsilon": info["reward_epsilon"], "reward_collision_free": info["reward_collision_free"],
        "reward_success": info["reward_success"], "reward_penalty": info["reward_penalty"],
        "built": bool(info.get("built", False)), "success_rate": float(info.get("success_rate", 0.0)),
        "collision_free_rate": float(info.get("collision_free_rate", 0.0)),
        "epsilon_final": float(np.mean(eps)) if eps else 0.0, "steps": steps,
        "designs_evaluated": int(policy.designs_evaluated), "too_large": bool(policy.too_large),
        "designs_simulated": int(getattr(policy, "designs_simulated", 0)),
        "decisions": {"grasp_ranks": choice, "left": left, "right": right},
        "parts": {n: dict(p) for n, p in parts.items()}, "reasons": list(info.get("reasons", [])),
        "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0, "saved_design": info.get("saved_design"),
        "seconds_split": _timing_diff(before, getattr(env.unwrapped, "timing_totals", {})),
    }


def _timing_diff(before: dict, after: dict) -> dict[str, float]:
    """What an episode added to the env's time totals: design builds, pick geometry, compile, trials (s)."""
    return {k: float(after.get(k, 0.0)) - float(before.get(k, 0.0)) for k in TIMING_KEYS}


def _run_task(env, pols: dict, names: list[str], i: int) -> tuple[dict[str, Any], dict[str, dict]]:
    """Every policy on task ``i`` (the oracle last): the task's row and each policy's episode."""
    eps: dict[str, dict] = {}
    row: dict[str, Any] = {"index": int(i)}
    for n in names:
        eps[n] = _episode(env, pols[n], i)
    bk = best_known_label(names)
    if bk is not None:
        eps[bk] = best_of_task(eps, bk)
    for n in names:
        row.setdefault("rewards", {})[n] = eps[n]["reward"]
    t = env.unwrapped.task
    row.update({"name": t.name, "n_parts": len(t.parts), "parts": [p.name for p in t.parts], "description": t.description,
                "families": [part_family(p) for p in t.parts], "gripper": str(t.gripper)})
    if bk is not None:
        row["best_known_from"] = eps[bk].get("best_from", bk)
    if "oracle" in eps:
        row["oracle_exact"] = not eps["oracle"]["too_large"]
        row["oracle_designs"] = eps["oracle"]["designs_evaluated"]
        row["oracle_designs_simulated"] = eps["oracle"].get("designs_simulated", 0)
    row["decisions"] = {n: eps[n]["decisions"] for n in names}
    return row, eps


def part_family(part) -> str:
    """The family of a task's part (:class:`gafd.design_config.PartSpec`): its procedural shape's
    kind (``ball``, ``spur_gear``, ...), ``real`` for a part read from a mesh file."""
    shape = getattr(part, "shape", None)
    return str(shape.kind) if shape is not None else "real"


def best_known_label(names) -> str | None:
    """The compared name of the best_known policy (``best_known`` or ``best_known:N``), else None."""
    return next((n for n in names if base_name(n) == "best_known"), None)


def best_of_task(eps: dict[str, dict], label: str = "best_known") -> dict[str, Any]:
    """``best_known``'s episode of a task: its own search's, or the best other policy's design
    where that scored higher (every policy played the same task, so its design is a known design).

    The record is the winner's (reward, terms, decisions) with best_known's own
    ``designs_evaluated``, ``designs_simulated``, ``seconds`` and ``seconds_split``; ``best_from``
    names the policy whose design it is and ``search_reward`` keeps the search's own reward.
    Ties keep best_known's own design."""
    own = eps[label]
    best_name, best_r = label, own["reward"]
    for n, e in eps.items():
        if n != label and e["reward"] > best_r + 1e-12:
            best_name, best_r = n, e["reward"]
    out = dict(eps[best_name])
    for kk in ("designs_evaluated", "designs_simulated", "seconds", "cpu_seconds", "seconds_split", "too_large"):
        out[kk] = own[kk]
    out["best_from"] = best_name
    out["search_reward"] = own["reward"]
    return out


def _make_policies(policies, seed, checkpoint, max_designs, n_samples, trust_pickle=False) -> dict:
    from agents.policies import make_policy

    return {n: make_policy(n, seed=seed, checkpoint=checkpoint, max_designs=max_designs, n_samples=n_samples, trust_pickle=trust_pickle)
            for n in policies}


def base_name(label: str) -> str:
    """The policy of a compared name: ``"ppo_search:4"`` -> ``"ppo_search"``."""
    return split_policy_name(label)[0]


def table_order(labels) -> list[str]:
    """The compared names in table order: by policy (:data:`agents.policies.POLICY_NAMES`), then
    budget (a bare search name counts as its ``--samples``, listed before the budgeted ones)."""
    def key(label: str) -> tuple[int, int]:
        base, n = split_policy_name(label)
        return ORDER.index(base), -1 if n is None else n

    return sorted(labels, key=key)


def check_policy_names(policies: list[str], n_samples: int) -> list[str]:
    """The policy names as compared (stripped), checked: known names, budgets (NAME:N for
    ``ppo_search``, ``random_search``, ``beam_search``), no policy twice (``ppo_search`` and
    ``ppo_search:N`` with N = ``n_samples`` are the same policy). ConfigError otherwise."""
    names = [str(p).strip() for p in policies]
    seen: dict[tuple[str, int | None], str] = {}
    for label in names:
        base, n = split_policy_name(label)
        key = (base, n_samples if (n is None and base in ("ppo_search", "random_search", "beam_search")) else n)
        if key in seen:
            raise ConfigError(f"--policies lists a policy twice: {seen[key]!r} and {label!r}")
        seen[key] = label
    return names


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker process needs to build its own environment and policies (picklable, hashable).

    Attributes:
        policies: policy names, as given to :func:`compare`.
        tasks: the task-set spec.
        env_json: the environment settings, as JSON (``env_kw`` gives them back as a dict).
        seed, checkpoint, max_designs, n_samples, trust_pickle: as :func:`compare`'s arguments.
    """

    policies: tuple[str, ...]
    tasks: str
    env_json: str
    seed: int
    checkpoint: str | None
    max_designs: int
    n_samples: int
    trust_pickle: bool = False

    @property
    def env_kw(self) -> dict[str, Any]:
        """The environment settings."""
        return json.loads(self.env_json)


class TaskRunner:
    """Runs every policy on a task, with one environment and one set of policies it owns.

    :func:`compare` uses one in its own process (``jobs`` 1) or one per worker process, made once
    per process by :func:`worker_runner`.
    """

    def __init__(self, env, pols: dict, names: list[str]) -> None:
        self.env = env
        self.pols = pols
        self.names = names

    @classmethod
    def from_spec(cls, spec: WorkerSpec) -> "TaskRunner":
        """A runner with its own environment and policies, as ``spec`` describes them."""
        from agents.train import make_env

        pols = _make_policies(list(spec.policies), spec.seed, spec.checkpoint, spec.max_designs, spec.n_samples, spec.trust_pickle)
        return cls(make_env(spec.tasks, spec.env_kw, design_cache_size=DESIGN_CACHE_SIZE), pols, table_order(pols))

    def run(self, i: int) -> tuple[dict[str, Any], dict[str, dict]]:
        """Every policy on task ``i`` (the oracle last): the task's row and each policy's episode."""
        return _run_task(self.env, self.pols, self.names, i)


@functools.cache
def worker_runner(spec: WorkerSpec) -> TaskRunner:
    """The :class:`TaskRunner` of this worker process for ``spec`` (made on first use, then kept)."""
    from agents.train import single_thread

    single_thread()
    return TaskRunner.from_spec(spec)


def _init_worker(spec: WorkerSpec) -> None:
    worker_runner(spec)  # build the environment and policies when the pool starts


def _worker_task(spec: WorkerSpec, i: int) -> tuple[dict[str, Any], dict[str, dict]]:
    return worker_runner(spec).run(i)


def failure_kinds(base: dict[str, Any], best: dict[str, Any]) -> list[str]:
    """How the paper's decisions lose against a better design of the same task (episode records).

    Kinds, each naming the parts concerned: ``no finger built`` (the baseline's merge or body
    cannot be made), ``part unheld`` (a part the MuJoCo pick drops, or with no force closure left
    after the merge, that the better design holds), ``collision`` (a part the clash check fails
    that the better design passes), ``merge spoils contact`` (a part whose epsilon after the merge
    is below its own fingertip's by more than 5% and at least 0.05 below the better design's).
    """
    if not base.get("built") and best.get("built"):
        return ["no finger built (" + "; ".join(base.get("reasons", [])[:2])[:160] + ")"]
    out: list[str] = []
    bp, op = base.get("parts", {}), best.get("parts", {})
    unheld = [n for n, d in bp.items()
              if (d.get("pick_success") is False or (d.get("epsilon_final") is not None and d["epsilon_final"] <= 0))
              and (op.get(n, {}).get("pick_success") is not False and (op.get(n, {}).get("epsilon_final") or 0) > 0)]
    if unheld:
        out.append(f"part unheld: {', '.join(unheld)}")
    col = [n for n, d in bp.items() if d.get("collision_free") is False and op.get(n, {}).get("collision_free") is True]
    if col:
        out.append(f"collision: {', '.join(col)}")
    spoiled = [n for n, d in bp.items()
               if d.get("epsilon_score") is not None and d["epsilon_score"] < 0.95
               and (op.get(n, {}).get("epsilon_score") or 0.0) - d["epsilon_score"] >= 0.05 and n not in unheld]
    if spoiled:
        out.append("merge spoils contact: " + ", ".join(f"{n} ({bp[n]['epsilon_score']:.2f} of its own fingertip's epsilon vs {op[n]['epsilon_score']:.2f})" for n in spoiled))
    return out or ["smaller epsilon gains spread over the parts"]


def _plots(out: Path, names: list[str], per: dict[str, list[dict]], learning_curve: Path | None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2, 3.6))
    data = [[e["reward"] for e in per[n]] for n in names]
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), names)
    for i, d in enumerate(data):
        ax.scatter(np.full(len(d), i + 1) + np.random.default_rng(i).uniform(-0.12, 0.12, len(d)), d, s=8, alpha=0.5)
    ax.set_ylabel("episode reward")
    ax.set_title("reward per task")
    fig.tight_layout()
    fig.savefig(out / "reward_distribution.png", dpi=110)
    plt.close(fig)
    files.append("reward_distribution.png")
    learned = [n for n in per if base_name(n) in ("ppo", "ppo_search")][:3]
    if "baseline" in per and learned:
        b = np.array([e["reward"] for e in per["baseline"]])
        fig, ax = plt.subplots(figsize=(4.2, 4.2))
        lo, hi = float(b.min()), float(b.max())
        for name, mk in zip(learned, ("o", "^", "s")):
            p = np.array([e["reward"] for e in per[name]])
            ax.scatter(b, p, s=16, marker=mk, alpha=0.75, label=name)
            lo, hi = min(lo, float(p.min())), max(hi, float(p.max()))
        ax.plot([lo - 0.05, hi + 0.05], [lo - 0.05, hi + 0.05], "k--", lw=0.8)
        ax.set_xlabel("baseline reward")
        ax.set_ylabel("learned policy reward")
        ax.set_title("per task: baseline vs " + " / ".join(learned) + "\n(above the diagonal: the policy wins)", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "baseline_vs_ppo.png", dpi=110)
        plt.close(fig)
        files.append("baseline_vs_ppo.png")
    if learning_curve is not None and learning_curve.exists():
        import csv

        with open(learning_curve) as fh:
            rows = list(csv.DictReader(fh))
        fig, ax = plt.subplots(figsize=(5, 3.4))
        for src in sorted({r["source"] for r in rows}):
            xs = [int(r["timesteps"]) for r in rows if r["source"] == src]
            ys = [float(r["reward"]) for r in rows if r["source"] == src]
            ax.plot(xs, ys, marker="o", ms=3, label=src)
        ax.set_xlabel("timesteps")
        ax.set_ylabel("mean episode reward")
        ax.set_title("PPO learning curve")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "learning_curve.png", dpi=110)
        plt.close(fig)
        files.append("learning_curve.png")
    return files


def _fmt(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.3f}"


def _fmt_ci(c: list[float | None]) -> str:
    """A signed interval ``[-0.012, +0.034]``; ``n/a`` where none can be claimed (too few tasks)."""
    if any(v is None or not math.isfinite(v) for v in c):
        return "n/a"
    return f"[{c[0]:+.3f}, {c[1]:+.3f}]"


@dataclass
class CompareSetup:
    """What :func:`compare`'s setup phase decides: the policies, the environment and the tasks.

    Attributes:
        pols: policy name -> policy (this process's).
        names: the policy names in table order (the oracle last).
        env: the environment of this process.
        env_kw: its settings (the PPO checkpoint's, with ``k``, ``max_parts``, ``simulate`` overrides).
        task_indices: the tasks, in the order they are reported.
        ppo_name: the first PPO policy compared (``ppo`` or ``ppo_search``), else None.
        learning_curve: the PPO run's ``learning_curve.csv`` (None without a PPO policy).
    """

    pols: dict
    names: list[str]
    env: Any
    env_kw: dict[str, Any]
    task_indices: list[int]
    ppo_name: str | None
    learning_curve: Path | None
    #: tasks drawn but not compared: index -> why (a part the grasp stage cannot take, ...)
    skipped: dict[int, str] = field(default_factory=dict)


def _env_settings(pols: dict, k: int | None, max_parts: int | None, simulate: bool | None,
                  env_version: str | None = None) -> tuple[dict[str, Any], str | None, Path | None]:
    """``(env_kw, ppo_name, learning_curve)``: the checkpoint's environment settings with the overrides.

    Without a PPO policy the env is v0's compare default (K 4, 3 parts) or, with ``env_version``
    ``"v1"`` / ``"v2"``, that version's (:func:`envs.version_defaults`: K 4, 6 parts, lattice pair
    features; v2 the one-part design figures too). With one, the checkpoint's settings (its env
    version among them, :func:`envs.env_version`); ``env_version`` must then agree with it. The checkpoint's
    ``relative_reward`` is not taken: the comparison pays every policy the absolute reward."""
    env_kw: dict[str, Any] = {"k": 4, "max_parts": 3}
    if env_version not in (None, "v0", "v1", "v2"):
        raise ConfigError(f"--env-version must be v0, v1 or v2, got {env_version!r}")
    lc = None
    ppo_name = next((n for n in table_order(pols) if base_name(n) in ("ppo", "ppo_search")), None)
    if ppo_name is None and env_version in ("v1", "v2"):
        from envs import version_defaults

        env_kw.update({kk: v for kk, v in version_defaults(env_version).items() if kk in ("k", "max_parts", "pair_res_mm", "solo_features")})
    if ppo_name is not None:
        from envs import env_version as version_of

        meta = pols[ppo_name].meta
        env_kw.update({kk: v for kk, v in meta.get("env", {}).items()
                       if kk in ("k", "max_parts", "distinct_mm", "simulate", "clash", "reward", "pair_res_mm", "solo_features")})
        cp = Path(pols[ppo_name].path)
        lc = cp.parent / "learning_curve.csv"
        ck_version = version_of(env_kw)
        if env_version is not None and env_version != ck_version:
            raise ConfigError(f"--env-version {env_version}: the PPO checkpoint {cp} is a {ck_version} policy")
    if simulate is not None:
        env_kw["simulate"] = bool(simulate)
    for kk, v in (("k", k), ("max_parts", max_parts)):
        if v is not None:
            if ppo_name is not None and env_kw.get(kk) != v:
                raise ConfigError(f"--{kk.replace('_', '-')} {v} differs from the PPO checkpoint's {env_kw.get(kk)}")
            env_kw[kk] = v
    return env_kw, ppo_name, lc


def _task_indices(ts, episodes: int, seed: int, usable=None, skipped: dict[int, str] | None = None) -> list[int]:
    """The ``episodes`` task indices compared: distinct draws from an endless set, else a seeded
    sorted choice (every task, cycled, when there are fewer than ``episodes``); a set whose tasks
    are shuffled already (``shuffled``, the development parts) gives its first ``episodes``.

    ``usable(i)``: None when task ``i`` can be compared, else why not; on an endless or shuffled
    set an unusable task is replaced by the next draw (recorded in ``skipped``: index -> why), at
    most ``2 * episodes + 20`` of them (then ConfigError)."""
    size = len(ts)
    skipped = {} if skipped is None else skipped

    def ok(i: int) -> bool:
        why = usable(i) if usable is not None else None
        if why is not None:
            skipped[int(i)] = why
            if len(skipped) > 2 * episodes + 20:
                raise ConfigError(f"task set {ts.name!r}: {len(skipped)} tasks cannot be compared (e.g. task {i}: {why})")
        return why is None

    if size >= 2**31 - 1:
        rng = np.random.default_rng(seed)
        idx: list[int] = []
        draws = 0
        while len(idx) < episodes:
            draws += 1
            if draws > 1000 * (episodes + 1):
                raise ConfigError(f"task set {ts.name!r}: {len(idx)} distinct tasks that can be compared in {draws - 1} draws, {episodes} asked for")
            i = ts.sample_index(rng)
            if i not in idx and i not in skipped and ok(i):
                idx.append(i)
        return idx
    if getattr(ts, "shuffled", False):  # already in a seeded random order (the development parts): the first ones
        idx = []
        for i in range(size):
            if len(idx) == episodes:
                break
            if ok(i):
                idx.append(i)
        if not idx:
            raise ConfigError(f"task set {ts.name!r}: no task can be compared ({'; '.join(list(skipped.values())[:2])})")
        return [idx[j % len(idx)] for j in range(episodes)] if len(idx) < episodes else idx
    if episodes > size:
        return [i % size for i in range(episodes)]
    return [int(i) for i in np.sort(np.random.default_rng(seed).choice(size, episodes, replace=False))]


def _usable(env):
    """``usable(i)`` of :func:`_task_indices` for ``env``: task ``i`` loads (stages 1-2, kept in the
    env's cache for the episodes) and, on a generated set (``resample_infeasible``), every part has
    a grasp set: the rule by which the env's own draw replaces a task (:func:`envs.loading.draw_task`)."""
    resample = bool(getattr(env.unwrapped.task_set, "resample_infeasible", False))

    def usable(i: int) -> str | None:
        try:
            env.reset(options={"task_index": int(i)})
        except GafdError as e:
            return " ".join(str(e).split())[:200]
        if resample and not all(env.unwrapped.features.candidates):
            return "a part has no grasp set"
        return None

    return usable


def _setup(policies: list[str], tasks: str, *, episodes: int, seed: int, checkpoint, max_designs: int, k: int | None,
           max_parts: int | None, n_samples: int, simulate: bool | None, trust_pickle: bool,
           env_version: str | None = None) -> CompareSetup:
    """Setup phase: check the policy names, make the policies and the environment, choose the tasks."""
    from agents.train import make_env

    policies = check_policy_names(policies, n_samples)
    pols = _make_policies(policies, seed, checkpoint, max_designs, n_samples, trust_pickle)
    env_kw, ppo_name, lc = _env_settings(pols, k, max_parts, simulate, env_version)
    env = make_env(tasks, env_kw, design_cache_size=DESIGN_CACHE_SIZE)
    skipped: dict[int, str] = {}
    ts = env.task_set
    check = len(ts) >= 2**31 - 1 or getattr(ts, "shuffled", False)
    idx = _task_indices(ts, episodes, seed, _usable(env) if check else None, skipped)
    return CompareSetup(pols, table_order(pols), env, env_kw, idx, ppo_name, lc, skipped)


def _run_pool(setup: CompareSetup, spec: WorkerSpec, jobs: int, bar, ray: str | None = None) -> dict[int, tuple[dict, dict]]:
    """Pool phase: every task, here (``jobs`` 1 or one task), in ``jobs`` worker processes or as
    Ray tasks (``ray``: an ADDRESS, see :mod:`gafd.parallel`).

    Returns:
        position in ``setup.task_indices`` -> (the task's row, each policy's episode).
    """
    idx = setup.task_indices
    results: dict[int, tuple[dict, dict]] = {}
    if ray is None and (jobs == 1 or len(idx) == 1):
        runner = TaskRunner(setup.env, setup.pols, setup.names)
        for j, i in enumerate(idx):
            bar.set_postfix_str(f"task {i}")
            results[j] = runner.run(i)
            bar.update(1)
        return results
    from gafd.parallel import WorkerDied, run_tasks

    # a worker that dies is a bug, reported, not retried (the embree segfault that killed
    # workers in long runs is fixed at its cause: gafd.raycast)
    try:
        for j, res in run_tasks(_worker_task, [(spec, i) for i in idx], jobs=jobs, ray=ray,
                                initializer=_init_worker, initargs=(spec,)):
            results[j] = res
            bar.update(1)
    except WorkerDied as e:
        left = [idx[j] for j in range(len(idx)) if j not in results]
        raise GafdError(f"gafd compare: a worker died; tasks not finished: {left}") from e
    return results


def _policy_summary(n: str, es: list[dict], seed: int) -> dict[str, Any]:
    """One policy's figures over its episodes (``results.json`` ``policies[n]``)."""
    r = [e["reward"] for e in es]
    out: dict[str, Any] = {
        "mean_reward": float(np.mean(r)), "ci95": mean_ci(r, seed),
        "success_rate": float(np.mean([e["success_rate"] for e in es])),
        "collision_free_rate": float(np.mean([e["collision_free_rate"] for e in es])),
        "mean_epsilon_final": float(np.mean([e["epsilon_final"] for e in es])),
        "built_rate": float(np.mean([e["built"] for e in es])),
        "designs_evaluated": float(np.mean([e["designs_evaluated"] for e in es])),
        "designs_evaluated_total": int(sum(e["designs_evaluated"] for e in es)),
        "designs_simulated": float(np.mean([e.get("designs_simulated", 0) for e in es])),
        "seconds_per_task": float(np.mean([e["seconds"] for e in es])),
        "cpu_seconds_per_task": float(np.mean([e.get("cpu_seconds", 0.0) for e in es])),
        "seconds_split_per_task": {k: float(np.mean([e.get("seconds_split", {}).get(k, 0.0) for e in es])) for k in TIMING_KEYS},
        "n_tasks": len(es),
    }
    if n == "oracle":
        out["tasks_too_large"] = int(sum(e["too_large"] for e in es))
    if base_name(n) == "best_known":
        out["tasks_from_other_policies"] = {k: int(sum(e.get("best_from") == k for e in es))
                                            for k in sorted({e.get("best_from", n) for e in es}) if k != n}
    return out


def _gap(per: dict[str, list[dict]], seed: int) -> dict[str, Any]:
    """The baseline-to-oracle gap (on the tasks the oracle searched exhaustively) and every learned
    policy's difference from the baseline (``results.json`` ``gap``)."""
    gap: dict[str, Any] = {}
    if "oracle" in per and "baseline" in per:
        ex = [j for j, e in enumerate(per["oracle"]) if not e["too_large"]]
        gap["n_exact_tasks"] = len(ex)
        if ex:
            b = np.array([per["baseline"][j]["reward"] for j in ex])
            o = np.array([per["oracle"][j]["reward"] for j in ex])
            gap.update({"baseline": float(b.mean()), "oracle": float(o.mean()), "oracle_minus_baseline": float((o - b).mean()),
                        "tasks_baseline_below_oracle": int(np.sum(o - b > 1e-9))})
            oracle_designs = float(np.mean([per["oracle"][j]["designs_evaluated"] for j in ex]))
            gap["oracle_designs_per_task"] = oracle_designs
            gap["per_policy"] = {}
            for name in (n for n in per if base_name(n) in LEARNED):
                p = np.array([per[name][j]["reward"] for j in ex])
                d = o.mean() - b.mean()
                dev = float(np.mean([per[name][j]["designs_evaluated"] for j in ex]))
                st = {"mean": float(p.mean()), "minus_baseline": float((p - b).mean()),
                      "minus_baseline_ci95": mean_ci(p - b, seed),
                      "gap_closed": float((p.mean() - b.mean()) / d) if d > 1e-12 else None,
                      "over_oracle": float(p.mean() / o.mean()) if o.mean() != 0 else None,
                      "designs_per_task": dev, "designs_fraction_of_oracle": dev / oracle_designs if oracle_designs > 0 else None,
                      "tasks_better_than_baseline": int(np.sum(p - b > 1e-9)), "tasks_worse_than_baseline": int(np.sum(b - p > 1e-9)),
                      "tasks_equal_to_oracle": int(np.sum(np.abs(o - p) <= 1e-9))}
                gap["per_policy"][name] = st
                if name == "ppo":
                    gap.update({"ppo": st["mean"], "ppo_minus_baseline": st["minus_baseline"],
                                "ppo_minus_baseline_ci95": st["minus_baseline_ci95"], "gap_closed": st["gap_closed"],
                                "ppo_over_oracle": st["over_oracle"]})
    if "baseline" in per:
        gap["all_tasks"] = {}
        for name in (n for n in per if base_name(n) in LEARNED + ("oracle", "beam_search", "best_known")):
            dpb = np.array([a["reward"] - b["reward"] for a, b in zip(per[name], per["baseline"])])
            gap["all_tasks"][name] = {"minus_baseline": float(dpb.mean()), "minus_baseline_ci95": mean_ci(dpb, seed),
                                      "tasks_better": int(np.sum(dpb > 1e-9)), "tasks_worse": int(np.sum(dpb < -1e-9))}
            if name == "ppo":
                gap["all_tasks_ppo_minus_baseline"] = float(dpb.mean())
                gap["all_tasks_ppo_minus_baseline_ci95"] = mean_ci(dpb, seed)
    return gap


def _budget(label: str, n_samples: int) -> int | None:
    """The budget of a compared search (``--samples`` for a bare search name), else None."""
    base, n = split_policy_name(label)
    if base in ("ppo_search", "random_search", "beam_search"):
        return n_samples if n is None else n
    return None


def comparison_pairs(names: list[str], n_samples: int) -> list[tuple[str, str]]:
    """The paired comparisons ``(a, b)`` (a - b per task) of the compared names: every ``ppo``
    against ``random``, ``baseline`` (the paper's loop), ``paper_greedy`` (its one-shot rule) and
    ``solo_greedy`` (the one-shot rule on the slots whose one-part design is feasible);
    every ``ppo_search`` budget against ``random_search`` of the same budget."""
    pairs: list[tuple[str, str]] = []
    for a in names:
        ba = base_name(a)
        if ba == "ppo":
            pairs += [(a, b) for b in names if base_name(b) in ("random", "baseline", "paper_greedy", "solo_greedy")]
        elif ba == "ppo_search":
            pairs += [(a, b) for b in names if base_name(b) == "random_search" and _budget(b, n_samples) == _budget(a, n_samples)]
    return pairs


def _paired(a: np.ndarray, b: np.ndarray, seed: int) -> dict[str, Any]:
    """Paired figures of two policies' rewards on the same tasks (a - b per task)."""
    d = a - b
    ci = mean_ci(d, seed) if d.size else [math.nan, math.nan]
    ok = all(math.isfinite(v) for v in ci)
    return {"n_tasks": int(d.size), "mean_a": float(a.mean()) if d.size else None, "mean_b": float(b.mean()) if d.size else None,
            "mean_diff": float(d.mean()) if d.size else None, "ci95": ci,
            "excludes_0": bool(ok and (ci[0] > 0 or ci[1] < 0)),
            "a_better": int(np.sum(d > 1e-9)), "b_better": int(np.sum(d < -1e-9))}


def _share(p: np.ndarray, bk: np.ndarray, seed: int) -> dict[str, Any]:
    """A policy's share of best known on the same tasks: mean reward / best known's mean reward
    (None where that mean is not positive), the paired difference and its CI, tasks at best known."""
    if not p.size:
        return {"n_tasks": 0, "share": None, "minus_best_known": None, "minus_best_known_ci95": [math.nan, math.nan], "tasks_at_best_known": 0}
    m = float(bk.mean())
    return {"n_tasks": int(p.size), "share": float(p.mean()) / m if m > 1e-12 else None,
            "minus_best_known": float((p - bk).mean()), "minus_best_known_ci95": mean_ci(p - bk, seed),
            "tasks_at_best_known": int(np.sum(np.abs(p - bk) <= 1e-9))}


#: the task groups of the tables, and how a task's row names its groups (a task is in each family
#: it holds a part of: the family table counts a task once per distinct family)
GROUP_KEYS = ("n_parts", "family", "gripper")


def task_groups(rows: list[dict], key: str) -> dict[str, list[int]]:
    """Group name -> positions of the tasks in it, in task order (``key`` one of :data:`GROUP_KEYS`).

    ``n_parts`` and ``gripper`` partition the tasks; ``family`` puts a task in the group of each
    distinct family among its parts (``real`` for mesh files), so its groups overlap."""
    out: dict[str, list[int]] = {}
    for j, r in enumerate(rows):
        if key == "n_parts":
            gs = [str(r["n_parts"])]
        elif key == "gripper":
            gs = [str(r.get("gripper", "?"))]
        elif key == "family":
            gs = sorted(set(r.get("families", [])))
        else:
            raise ConfigError(f"unknown task group {key!r}: use {', '.join(GROUP_KEYS)}")
        for g in gs:
            out.setdefault(g, []).append(j)
    if key == "n_parts":
        return dict(sorted(out.items(), key=lambda kv: int(kv[0])))
    return dict(sorted(out.items()))


def _comparisons(per: dict[str, list[dict]], rows: list[dict], names: list[str], n_samples: int, seed: int,
                 subset: list[int] | None = None) -> dict[str, Any]:
    """The paired comparisons and every policy's share of best known, on the tasks ``subset``
    (positions; None: all): ``pairs["a - b"]`` (:func:`_paired`), ``share_of_best_known[name]``."""
    js = list(range(len(rows))) if subset is None else list(subset)
    R = {n: np.array([per[n][j]["reward"] for j in js], float) for n in names}
    out: dict[str, Any] = {"n_tasks": len(js), "pairs": {}}
    for a, b in comparison_pairs(names, n_samples):
        out["pairs"][f"{a} - {b}"] = {"a": a, "b": b, **_paired(R[a], R[b], seed)}
    bk = best_known_label(names)
    if bk is not None:
        out["share_of_best_known"] = {n: _share(R[n], R[bk], seed) for n in names}
    return out


def _groups(per: dict[str, list[dict]], rows: list[dict], names: list[str], n_samples: int, seed: int) -> dict[str, Any]:
    """``groups[key][group]``: the tasks of each group (:func:`task_groups`), every policy's mean
    reward, designs and seconds per task there, and the comparisons on those tasks."""
    out: dict[str, Any] = {}
    for key in GROUP_KEYS:
        out[key] = {}
        for g, js in task_groups(rows, key).items():
            out[key][g] = {
                "n_tasks": len(js), "task_positions": js,
                "policies": {n: {"mean_reward": float(np.mean([per[n][j]["reward"] for j in js])),
                                 "designs_evaluated": float(np.mean([per[n][j]["designs_evaluated"] for j in js])),
                                 "seconds_per_task": float(np.mean([per[n][j]["seconds"] for j in js]))} for n in names},
                **{kk: v for kk, v in _comparisons(per, rows, names, n_samples, seed, js).items() if kk != "n_tasks"},
            }
    return out


_TERMS = ("reward_epsilon", "reward_collision_free", "reward_success", "reward_penalty")


def _baseline_losses(per: dict[str, list[dict]], rows: list[dict]) -> list[dict]:
    """The tasks where the paper's rules lose against the oracle, largest loss first."""
    losers: list[dict] = []
    if not ("oracle" in per and "baseline" in per):
        return losers
    order = sorted(range(len(rows)), key=lambda j: per["baseline"][j]["reward"] - per["oracle"][j]["reward"])
    for j in order:
        dlt = per["oracle"][j]["reward"] - per["baseline"][j]["reward"]
        if dlt <= 1e-9:
            break
        base, orc = per["baseline"][j], per["oracle"][j]
        losers.append({"index": rows[j]["index"], "name": rows[j]["name"], "description": rows[j]["description"],
                       "baseline": base["reward"], "oracle": orc["reward"], "delta": dlt,
                       "baseline_terms": {kk: base[kk] for kk in _TERMS},
                       "oracle_terms": {kk: orc[kk] for kk in _TERMS},
                       "baseline_decisions": base["decisions"], "oracle_decisions": orc["decisions"],
                       "kinds": failure_kinds(base, orc),
                       "baseline_parts": base["parts"], "oracle_parts": orc["parts"]})
    return losers


def compare(policies: list[str], tasks: str, *, episodes: int = 20, seed: int = 0, out: str | Path = "compare-out",
            checkpoint: str | Path | None = None, max_designs: int = 256, k: int | None = None, max_parts: int | None = None,
            save_designs: int = 0, progress: bool = True, n_samples: int = 8, simulate: bool | None = None,
            jobs: int = 1, trust_pickle: bool = False, ray: str | None = None, env_version: str | None = None) -> dict[str, Any]:
    """Run the policies on the same ``episodes`` tasks of ``tasks``; write results.json/.md and plots.

    ``trust_pickle``: accept a stable-baselines3 zip as ``checkpoint`` (unpickled on load: it can
    run code; by default only GAFD's safe policy files are read, see :mod:`agents.checkpoint`).

    ``jobs`` > 1 runs tasks in that many worker processes (each with its own environment and
    policies); every policy's result on a task does not depend on which process ran it (the
    random policies are seeded per task), so the files are the same for any ``jobs``. ``ray``
    (a Ray ADDRESS, ``""`` for a local Ray; see :mod:`gafd.parallel`) runs them as Ray tasks
    instead, with the same results; ``jobs`` must then be 1.

    Phases: setup (:func:`_setup`), the tasks (:func:`_run_pool`), the summary
    (:func:`_policy_summary`, :func:`_gap`, :func:`_baseline_losses`) and the files.
    """
    from tqdm import tqdm

    from agents.train import single_thread

    from gafd.parallel import check_parallel_args

    check_parallel_args(jobs, ray)
    single_thread()
    setup = _setup(policies, tasks, episodes=episodes, seed=seed, checkpoint=checkpoint, max_designs=max_designs, k=k,
                   max_parts=max_parts, n_samples=n_samples, simulate=simulate, trust_pickle=trust_pickle, env_version=env_version)
    idx, names = setup.task_indices, setup.names
    spec = WorkerSpec(tuple(names), tasks, json.dumps(setup.env_kw), seed, None if checkpoint is None else str(checkpoint),
                      max_designs, n_samples, trust_pickle)
    bar = tqdm(total=len(idx), desc="gafd compare", unit="task", file=sys.stderr, disable=not progress)
    results = _run_pool(setup, spec, jobs, bar, ray)
    bar.close()

    per: dict[str, list[dict]] = {n: [] for n in names}
    rows = []
    for j in range(len(idx)):
        row, eps = results[j]
        for n in names:
            per[n].append(eps[n])
        rows.append(row)
    summary = {n: _policy_summary(n, per[n], seed) for n in names}
    gap = _gap(per, seed)
    comparisons = _comparisons(per, rows, names, n_samples, seed)
    big = [j for j, r in enumerate(rows) if r["n_parts"] >= 4]
    comparisons_4_6 = _comparisons(per, rows, names, n_samples, seed, big)
    groups = _groups(per, rows, names, n_samples, seed)

    outd = Path(out)
    outd.mkdir(parents=True, exist_ok=True)
    # the tasks where the paper's rules lose most against the oracle, with both designs exported
    losers = _baseline_losses(per, rows)
    for L in losers[: max(int(save_designs), 0)]:
        _save_pair(setup.env_kw, tasks, L, outd / "designs", setup.pols)
    files = _plots(outd, names, per, setup.learning_curve)
    ppo_name = setup.ppo_name
    res = {
        "tasks_spec": str(tasks), "task_set": setup.env.task_set.name, "episodes": len(idx), "seed": seed, "env": setup.env_kw,
        "policies": summary, "gap": gap, "comparisons": comparisons, "comparisons_4_to_6_parts": comparisons_4_6,
        "groups": groups, "tasks": rows, "skipped_tasks": {str(kk): v for kk, v in setup.skipped.items()}, "baseline_losses": losers, "plots": files,
        "checkpoint": repo_relative(setup.pols[ppo_name].path) if ppo_name is not None else None, "n_samples": n_samples, "max_designs": max_designs,
    }
    md = _markdown(res, names)
    res["markdown"] = md
    write_json_atomic(outd / "results.json", {k2: v for k2, v in res.items() if k2 != "markdown"})
    write_bytes_atomic(outd / "results.md", md.encode())
    return res


class ReplayPolicy:
    """Plays recorded decisions (``{"grasp_ranks": {part: rank}, "left": [...], "right": [...]}``)."""

    name = "replay"

    def __init__(self, decisions: dict) -> None:
        self.decisions = decisions
        self.designs_evaluated = 0
        self.too_large = False
        self._plan: list[int] = []

    def reset(self, env) -> None:
        u = env.unwrapped
        names = list(u.decisions()[0])
        d = self.decisions
        plan = [u.slot_ranks(i).index(int(d["grasp_ranks"][n])) if u.slot_ranks(i) else 0 for i, n in enumerate(names)]
        for jaw in JAWS:
            plan += [names.index(n) for n in d[jaw][:-1]]
        self._plan = plan

    def predict(self, obs, action_masks) -> int:
        return int(self._plan.pop(0))


def _save_step(design, folder: Path, L: dict, name: str) -> None:
    """``fingers.step`` of a saved design (the step extra); ``L["step"][name]``: its path or why not."""
    from gafd.export import STEP_EXTRA_HINT, write_fingers_step

    path = write_fingers_step(folder, design)
    if getattr(design, "fingers", None):
        L.setdefault("step", {})[name] = str(path) if path is not None else STEP_EXTRA_HINT


def _save_pair(env_kw: dict, tasks: str, L: dict, root: Path, pols: dict) -> None:
    """Export the baseline's and the oracle's design of one task, with a picture of each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agents.policies import BaselinePolicy
    from agents.train import make_env

    env = make_env(tasks, env_kw, render_mode="rgb_array")
    designs = {}
    for name, pol in (("baseline", BaselinePolicy()), ("oracle", ReplayPolicy(L["oracle_decisions"]))):
        d = root / f"task{L['index']}" / name
        try:
            e = _episode(env, pol, L["index"], save=str(d))
        except Exception as ex:  # export is a side show: record why it failed
            L.setdefault("export_errors", {})[name] = str(ex)
            continue
        designs[name] = env.unwrapped.design
        _save_step(designs[name], d, L, name)
        img = env.render()
        d.mkdir(parents=True, exist_ok=True)
        plt.imsave(d / "render.png", img)
        L.setdefault("pictures", {})[name] = str(d / "render.png")
        L.setdefault("exported", {})[name] = e["saved_design"]
        L.setdefault("rewards", {})[name] = e["reward"]
    if designs:
        from gafd.render import render_contact_maps

        f = render_contact_maps(designs, root / f"contacts_task{L['index']}.png",
                                f"{L['name']}: {L['description']}"[:140] + "\nwhere each part touches each merged fingertip (baseline vs oracle)")
        L["contact_picture"] = str(f)
    pics = L.get("pictures", {})
    if len(pics) == 2:
        fig, axes = plt.subplots(2, 1, figsize=(7, 6.4))
        for ax, name in zip(axes, ("baseline", "oracle")):
            ax.imshow(plt.imread(pics[name]))
            ax.set_axis_off()
            d = L[f"{name}_decisions"]
            ax.set_title(f"{name}: reward {L['rewards'][name]:.3f}; grasp ranks {list(d['grasp_ranks'].values())}, "
                         f"left {d['left']}, right {d['right']}", fontsize=7)
        fig.suptitle(f"{L['name']}: {L['description']}"[:140], fontsize=7)
        fig.tight_layout()
        f = root / f"baseline_vs_oracle_task{L['index']}.png"
        fig.savefig(f, dpi=120)
        plt.close(fig)
        L["comparison_picture"] = str(f)


def _pairs_lines(c: dict) -> list[str]:
    lines = []
    for key, p in c.get("pairs", {}).items():
        mark = " (excludes 0)" if p["excludes_0"] else ""
        lines.append(f"| {key} | {p['n_tasks']} | {_fmt(p['mean_a'])} | {_fmt(p['mean_b'])} | {_fmt(p['mean_diff'])} | "
                     f"{_fmt_ci(p['ci95'])}{mark} | {p['a_better']} / {p['b_better']} |")
    return lines


def _comparison_markdown(res: dict, names: list[str]) -> list[str]:
    """The paired comparisons (all tasks, 4-6 parts), the shares of best known and the group tables."""
    lines: list[str] = []
    head = ["| a - b | tasks | mean a | mean b | mean a - b | paired 95% CI | tasks a better / b better |", "|---|---|---|---|---|---|---|"]
    for title, key in (("all tasks", "comparisons"), ("tasks of 4-6 parts", "comparisons_4_to_6_parts")):
        c = res.get(key) or {}
        if c.get("pairs"):
            lines += ["", f"## Paired comparisons, {title} ({c['n_tasks']} tasks)", "", *head, *_pairs_lines(c)]
    sh = (res.get("comparisons") or {}).get("share_of_best_known")
    if sh:
        pct = lambda x: "n/a" if x is None else f"{100 * x:.1f}%"  # noqa: E731
        lines += ["", "## Share of best known (mean reward / best known's mean; paired difference per task)", "",
                  "| policy | share | policy - best known | paired 95% CI | tasks at best known |", "|---|---|---|---|---|"]
        for n in names:
            x = sh[n]
            lines.append(f"| {n} | {pct(x['share'])} | {_fmt(x['minus_best_known'])} | {_fmt_ci(x['minus_best_known_ci95'])} | {x['tasks_at_best_known']} |")
    for key, title in (("n_parts", "number of parts"), ("family", "part family (a task counts in each family it holds)"), ("gripper", "gripper")):
        gs = (res.get("groups") or {}).get(key) or {}
        if not gs:
            continue
        lines += ["", f"## By {title}: mean reward per task (share of best known)", "",
                  "| " + key + " | tasks | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
        for g, d in gs.items():
            cells = []
            for n in names:
                m = d["policies"][n]["mean_reward"]
                shv = (d.get("share_of_best_known") or {}).get(n, {}).get("share")
                cells.append(f"{m:.3f}" + (f" ({100 * shv:.0f}%)" if shv is not None else ""))
            lines.append(f"| {g} | {d['n_tasks']} | " + " | ".join(cells) + " |")
        pl = [f"| {g}: {k2} | {p['n_tasks']} | {_fmt(p['mean_a'])} | {_fmt(p['mean_b'])} | {_fmt(p['mean_diff'])} | {_fmt_ci(p['ci95'])}"
              f"{' (excludes 0)' if p['excludes_0'] else ''} | {p['a_better']} / {p['b_better']} |"
              for g, d in gs.items() for k2, p in d.get("pairs", {}).items()]
        if pl:
            lines += ["", f"Paired comparisons by {key}:", "", *head, *pl]
    return lines


def _markdown(res: dict, names: list[str]) -> str:
    s = res["policies"]
    lines = [f"# gafd compare: {res['task_set']} ({res['episodes']} tasks, seed {res['seed']}, env {res['env']})", "",
             "| policy | mean reward | 95% CI | collision-free | mean eps_final | success (pick) | built | designs / task | picks / task | s / task | CPU s / task |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in names:
        p = s[n]
        lines.append(f"| {n} | {_fmt(p['mean_reward'])} | [{_fmt(p['ci95'][0])}, {_fmt(p['ci95'][1])}] | {_fmt(p['collision_free_rate'])} | "
                     f"{p['mean_epsilon_final']:.4f} | {_fmt(p['success_rate'])} | {_fmt(p['built_rate'])} | {p['designs_evaluated']:.1f} | "
                     f"{p.get('designs_simulated', 0.0):.1f} | {p['seconds_per_task']:.2f} | {p.get('cpu_seconds_per_task', 0.0):.2f} |")
    lines += ["", "Time per task, s (designs built afresh; the pick split into collision geometry, MJCF compile and the trials):", "",
              "| policy | designs built | design build | pick geometry | compile | trials |", "|---|---|---|---|---|---|"]
    for n in names:
        t = s[n].get("seconds_split_per_task", {})
        lines.append(f"| {n} | {t.get('designs_built', 0.0):.1f} | {t.get('build_s', 0.0):.2f} | {t.get('sim_geometry_s', 0.0):.2f} | "
                     f"{t.get('sim_compile_s', 0.0):.2f} | {t.get('sim_trial_s', 0.0):.2f} |")
    g = res.get("gap") or {}
    if g:
        lines += ["", "## Baseline to oracle gap", ""]
        if "n_exact_tasks" in g:
            lines.append(f"- tasks searched exhaustively by the oracle: {g['n_exact_tasks']} of {res['episodes']} "
                         f"(the others are too large for it, more than 3 parts and more than {res['max_designs']} designs: "
                         f"the oracle plays the baseline there)")
        if "oracle_minus_baseline" in g:
            lines.append(f"- on those: baseline {g['baseline']:.3f}, oracle {g['oracle']:.3f} (gap {g['oracle_minus_baseline']:.3f}; "
                         f"baseline below the oracle on {g['tasks_baseline_below_oracle']} tasks)")
        pct = lambda x: ("%.1f%%" % (100 * x)) if x is not None else "n/a"  # noqa: E731
        for name, st in (g.get("per_policy") or {}).items():
            lines.append(f"- {name} {st['mean']:.3f}: {name} - baseline {st['minus_baseline']:+.3f} (paired 95% CI {_fmt_ci(st['minus_baseline_ci95'])}; "
                         f"better on {st['tasks_better_than_baseline']}, worse on {st['tasks_worse_than_baseline']}, equal to the oracle on "
                         f"{st['tasks_equal_to_oracle']}), gap closed {pct(st['gap_closed'])}, {name} / oracle {pct(st['over_oracle'])}, "
                         f"{st['designs_per_task']:.1f} designs per task = {pct(st['designs_fraction_of_oracle'])} of the oracle's {g['oracle_designs_per_task']:.1f}")
        for name, st in (g.get("all_tasks") or {}).items():
            lines.append(f"- all {res['episodes']} tasks: {name} - baseline {st['minus_baseline']:+.3f} (paired 95% CI {_fmt_ci(st['minus_baseline_ci95'])}; "
                         f"better on {st['tasks_better']}, worse on {st['tasks_worse']})")
    if res.get("baseline_losses"):
        lines += ["", "## Where the paper's rules lose (oracle - baseline, largest first)", "",
                  "| task | parts | baseline | oracle | delta | how the baseline loses | baseline eps / cf / pick | oracle eps / cf / pick | baseline decisions | oracle decisions |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for L in res["baseline_losses"][:8]:
            bt, ot = L["baseline_terms"], L["oracle_terms"]
            bd, od = L["baseline_decisions"], L["oracle_decisions"]
            f = lambda d: f"ranks {list(d['grasp_ranks'].values())}, L {d['left']}, R {d['right']}"  # noqa: E731
            lines.append(f"| {L['name']} | {L['description']} | {L['baseline']:.3f} | {L['oracle']:.3f} | {L['delta']:.3f} | "
                         f"{'; '.join(L.get('kinds', []))} | "
                         f"{bt['reward_epsilon']:.3f} / {bt['reward_collision_free']:.3f} / {bt.get('reward_success', 0.0):.3f} | "
                         f"{ot['reward_epsilon']:.3f} / {ot['reward_collision_free']:.3f} / {ot.get('reward_success', 0.0):.3f} | {f(bd)} | {f(od)} |")
        kinds: dict[str, int] = {}
        for L in res["baseline_losses"]:
            for kd in L.get("kinds", []):
                kind = kd.split(":")[0].split(" (")[0]
                kinds[kind] = kinds.get(kind, 0) + 1
        lines += ["", "Kinds of loss over all " + str(len(res["baseline_losses"])) + " tasks where the baseline is below the oracle: "
                  + ", ".join(f"{kd} {c}" for kd, c in sorted(kinds.items(), key=lambda x: -x[1]))]
        pics = [L for L in res["baseline_losses"] if L.get("comparison_picture")]
        if pics:
            lines += ["", "Baseline vs oracle designs (both exported as `gafd design` writes them, under `designs/task<N>/`):", ""]
            for L in pics:
                lines += [f"**{L['name']}** ({'; '.join(L.get('kinds', []))}):", "",
                          f"![baseline vs oracle, {L['name']}](designs/{Path(L['comparison_picture']).name})", ""]
                if L.get("contact_picture"):
                    lines += [f"![contact maps, {L['name']}](designs/{Path(L['contact_picture']).name})", ""]
    if res.get("skipped_tasks"):
        lines += ["", f"Tasks drawn but not compared ({len(res['skipped_tasks'])}, replaced by the next draw): "
                  + "; ".join(f"{kk}: {v}" for kk, v in list(res["skipped_tasks"].items())[:5])]
    lines += _comparison_markdown(res, names)
    lines += ["", "Per-task rewards: results.json (`tasks`).", ""]
    lines += [f"![{p}]({p})" for p in res["plots"]] + [""]
    return "\n".join(lines)
