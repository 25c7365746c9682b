"""Warm start of a MaskablePPO policy by behaviour cloning (BC) from a search teacher.

The teacher, per training task, is the better of the paper's baseline and ``random_search(n)``
(the best of ``n`` distinct uniformly drawn designs, each scored by the environment's own reward),
measured on the absolute reward. Its decisions, with the observations and masks met along them,
are the teacher data; :func:`behaviour_clone` then minimises the masked cross-entropy
``-log pi(a_teacher | obs)`` of the policy's action distribution with Adam. The value head is
not trained (PPO fits it within its first updates).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from gafd.errors import GafdError

__all__ = ["behaviour_clone", "cross_entropy", "teacher_data"]


def teacher_data(env, *, n_tasks: int, max_seconds: float | None = None, n_samples: int = 8, seed: int = 0) -> dict[str, Any]:
    """Teacher steps on tasks drawn from ``env``'s task set (seeded by ``seed``).

    Returns ``{"steps": [(obs, mask, action), ...], "tasks", "teacher_mean", "baseline_mean",
    "seconds"}`` (rewards absolute). Stops after ``n_tasks`` tasks or ``max_seconds``.
    """
    from agents.policies import SearchPolicy, make_policy
    from agents.validation import play

    base = make_policy("baseline")
    rs = SearchPolicy("random", n_samples, seed=seed)
    t0 = time.perf_counter()
    steps: list = []
    teacher, baseline = [], []
    env.reset(seed=seed)
    for t in range(n_tasks):
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
        if t:
            env.reset()
        task = env.unwrapped.task
        rec_b: list = []
        rec_s: list = []
        try:
            rb, _ = play(env, base, task=task, record=rec_b)
            r_s, _ = play(env, rs, task=task, record=rec_s)
        except GafdError:
            continue
        best = rec_s if r_s > rb else rec_b
        steps.extend(best)
        teacher.append(max(r_s, rb))
        baseline.append(rb)
    return {"steps": steps, "tasks": len(teacher), "teacher_mean": float(np.mean(teacher)) if teacher else float("nan"),
            "baseline_mean": float(np.mean(baseline)) if baseline else float("nan"), "seconds": time.perf_counter() - t0}


def _batch(policy, steps: list):
    import torch

    obs = {k: np.stack([s[0][k] for s in steps]) for k in steps[0][0]}
    t, _ = policy.obs_to_tensor(obs)
    masks = np.stack([s[1] for s in steps])
    acts = torch.as_tensor(np.asarray([s[2] for s in steps]), dtype=torch.long)
    return t, masks, acts


def cross_entropy(policy, steps: list) -> float:
    """Mean masked cross-entropy (nats) of ``policy``'s action distribution on the teacher steps."""
    import torch

    t, masks, acts = _batch(policy, steps)
    with torch.no_grad():
        return float(-policy.get_distribution(t, action_masks=masks).log_prob(acts).mean())


def behaviour_clone(policy, steps: list, *, epochs: int = 20, batch_size: int = 256, lr: float = 1e-3, seed: int = 0,
                    max_seconds: float | None = None) -> dict[str, Any]:
    """Fit ``policy`` (an sb3-contrib maskable policy) to the teacher ``steps`` by cross-entropy.

    Returns ``{"ce_before", "ce_after", "samples", "epochs", "seconds"}`` (nats per step).
    """
    import torch

    if not steps:
        raise GafdError("behaviour cloning: no teacher data (every teacher task failed)")
    t0 = time.perf_counter()
    ce0 = cross_entropy(policy, steps)
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    policy.set_training_mode(True)
    done = 0
    for _ in range(epochs):
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
        order = rng.permutation(len(steps))
        for s in range(0, len(steps), batch_size):
            t, masks, acts = _batch(policy, [steps[i] for i in order[s:s + batch_size]])
            loss = -policy.get_distribution(t, action_masks=masks).log_prob(acts).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        done += 1
    policy.set_training_mode(False)
    return {"ce_before": ce0, "ce_after": cross_entropy(policy, steps), "samples": len(steps), "epochs": done,
            "seconds": time.perf_counter() - t0}
