"""Paired validation of a training run: the greedy policy vs the paper's baseline on FIXED tasks.

A validation on a handful of random tasks is swamped by task variance (issue 15: 12 episodes on
random tasks gave a flat curve). :class:`PairedValidation` plays the same ``n_tasks`` tasks
(indices ``0, 1, ...`` of the validation set; an index whose grasp stage fails is skipped and the
next one taken, so the set is fixed and of size ``n_tasks``) with the baseline once (cached in the
object) and with the policy at every evaluation, and reports the mean paired difference
``policy - baseline`` of the absolute reward (``info["reward_absolute"]`` when the environment
pays a relative reward) with its BCa interval (:func:`agents.stats.mean_ci`).

:class:`ValidationLog` keeps the evaluations of a run and writes them, atomically, as
``validation.csv`` / ``validation.json`` and the learning curve ``validation.png`` (the mean
difference against wall minutes and steps, with its CI band).
"""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from gafd.errors import ConfigError, GafdError
from gafd.io import write_bytes_atomic, write_json_atomic

__all__ = ["PairedValidation", "ValidationLog", "absolute_reward", "play"]


def absolute_reward(reward: float, info: dict) -> float:
    """The episode's absolute reward: ``info["reward_absolute"]`` where the env pays a relative one."""
    return float(info.get("reward_absolute", reward))


def play(env, policy, *, task_index: int | None = None, task=None, record: list | None = None) -> tuple[float, list[int]]:
    """One episode of ``policy`` (``reset(env)`` / ``predict(obs, mask)``) on a fixed task:
    ``(absolute final reward, actions)``. ``record``: a list that gets ``(obs, mask, action)`` of
    every step appended (the teacher data of behaviour cloning)."""
    opts = {"task_index": task_index} if task is None else {"task": task}
    obs, _ = env.reset(options=opts)
    policy.reset(env)
    r, done, info, seq = 0.0, False, {}, []
    while not done:
        mask = np.asarray(env.unwrapped.action_masks(), bool)
        a = int(policy.predict(obs, mask))
        if record is not None:
            record.append(({k: np.array(v, copy=True) for k, v in obs.items()}, mask, a))
        seq.append(a)
        obs, r, done, _, info = env.step(a)
    return absolute_reward(r, info), seq


class PairedValidation:
    """A fixed set of validation tasks with the baseline's rewards on them (computed once).

    Args:
        env: the validation environment (one env, design cache on, no rendering), made with the
            run's settings on the validation task set.
        n_tasks: how many tasks (>= 1; the training config asks for >= 100).
        baseline: the reference policy (default ``make_policy("baseline")``).
        max_skips: how many infeasible indices may be skipped before giving up.
        max_seconds: the baseline's episodes must end within this wall time (else a GafdError
            with the projected time, instead of a run that silently overruns its budget).
    """

    def __init__(self, env, n_tasks: int, *, baseline=None, max_skips: int | None = None, seed: int = 0,
                 max_seconds: float | None = None) -> None:
        from agents.policies import make_policy

        if n_tasks < 1:
            raise ConfigError(f"validation n_tasks must be >= 1, got {n_tasks}")
        self.env = env
        self.seed = int(seed)
        self.baseline = baseline if baseline is not None else make_policy("baseline")
        t0 = time.perf_counter()
        self.indices: list[int] = []
        self.baseline_rewards: list[float] = []
        self.skipped: list[int] = []
        limit = n_tasks + (n_tasks if max_skips is None else max_skips)
        i = 0
        while len(self.indices) < n_tasks:
            if i >= limit or i >= len(env.unwrapped.task_set):
                raise GafdError(f"paired validation: only {len(self.indices)} of {n_tasks} tasks of "
                                f"{env.unwrapped.task_set.name!r} could be loaded (skipped {len(self.skipped)})")
            spent = time.perf_counter() - t0
            if max_seconds is not None and spent > max_seconds:
                done = max(len(self.indices), 1)
                raise GafdError(f"paired validation: the baseline took {spent:.0f} s on {len(self.indices)} of {n_tasks} tasks "
                                f"(~{spent / done * n_tasks / 60:.0f} min for all, limit {max_seconds / 60:.0f} min); lower "
                                f"validation.n_tasks or make the episodes cheaper (env.simulate: false)")
            try:
                r, _ = play(env, self.baseline, task_index=i)
            except GafdError:  # a task whose grasp stage fails teaches nothing: take the next index
                self.skipped.append(i)
            else:
                self.indices.append(i)
                self.baseline_rewards.append(r)
            i += 1
        self.baseline_seconds = time.perf_counter() - t0

    def evaluate(self, policy) -> dict[str, Any]:
        """Play ``policy`` on every task; the paired summary (rewards per task included)."""
        from agents.stats import mean_ci

        t0 = time.perf_counter()
        rewards = [play(self.env, policy, task_index=i)[0] for i in self.indices]
        diff = np.asarray(rewards) - np.asarray(self.baseline_rewards)
        ci = mean_ci(diff, seed=self.seed)
        return {
            "n_tasks": len(self.indices), "policy_mean": float(np.mean(rewards)),
            "baseline_mean": float(np.mean(self.baseline_rewards)), "diff_mean": float(diff.mean()),
            "diff_ci_low": ci[0], "diff_ci_high": ci[1], "wins": int((diff > 1e-9).sum()), "losses": int((diff < -1e-9).sum()),
            "seconds": time.perf_counter() - t0, "rewards": [float(x) for x in rewards],
        }


class ValidationLog:
    """The evaluations of one run, written after each one to ``run/validation.{csv,json,png}``."""

    FIELDS = ("wall_minutes", "timesteps", "phase", "n_tasks", "policy_mean", "baseline_mean", "diff_mean",
              "diff_ci_low", "diff_ci_high", "wins", "losses", "seconds")

    def __init__(self, run: Path, validation: PairedValidation, meta: dict | None = None) -> None:
        self.run = Path(run)
        self.val = validation
        self.meta = dict(meta or {})
        self.rows: list[dict[str, Any]] = []

    def add(self, summary: dict[str, Any], *, wall_minutes: float, timesteps: int, phase: str = "ppo") -> dict[str, Any]:
        row = {"wall_minutes": float(wall_minutes), "timesteps": int(timesteps), "phase": phase,
               **{k: summary[k] for k in self.FIELDS if k in summary}, "rewards": summary.get("rewards", [])}
        self.rows.append(row)
        self.write()
        return row

    def write(self) -> None:
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=list(self.FIELDS), extrasaction="ignore")
        w.writeheader()
        w.writerows(self.rows)
        write_bytes_atomic(self.run / "validation.csv", buf.getvalue().encode())
        write_json_atomic(self.run / "validation.json", {
            **self.meta, "task_set": self.val.env.unwrapped.task_set.name, "task_indices": self.val.indices,
            "skipped_indices": self.val.skipped, "baseline_rewards": self.val.baseline_rewards,
            "baseline_seconds": self.val.baseline_seconds, "evaluations": self.rows,
        })
        self.plot()

    def plot(self) -> None:
        """``validation.png``: mean paired difference (policy - baseline) with its 95 % CI band."""
        if not self.rows:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = [r["wall_minutes"] for r in self.rows]
        m = [r["diff_mean"] for r in self.rows]
        lo = [r["diff_ci_low"] if r["diff_ci_low"] is not None and math.isfinite(r["diff_ci_low"]) else r["diff_mean"] for r in self.rows]
        hi = [r["diff_ci_high"] if r["diff_ci_high"] is not None and math.isfinite(r["diff_ci_high"]) else r["diff_mean"] for r in self.rows]
        fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
        ax.fill_between(x, lo, hi, alpha=0.25, label="95 % BCa CI")
        ax.plot(x, m, marker="o", label=f"greedy policy - baseline ({self.rows[-1]['n_tasks']} fixed tasks)")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel("wall-clock minutes")
        ax.set_ylabel("mean paired reward difference")
        ax.set_title("paired validation (learning curve)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        write_bytes_atomic(self.run / "validation.png", buf.getvalue())
