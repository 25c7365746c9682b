"""Warm start of a MaskablePPO policy by behaviour cloning (BC) from a search teacher.

The teacher, per training task, is a named policy (the paper's baseline, or the one-design
``solo_greedy`` rule of v2), replaced where the paper's loop or ``random_search(n)`` (the best of
``n`` distinct uniformly drawn designs, each scored by the environment's own reward) is clearly
better, measured on the absolute reward. Its decisions, with the observations and masks met along them,
are the teacher data; :func:`behaviour_clone` then minimises the masked cross-entropy
``-log pi(a_teacher | obs)`` of the policy's action distribution with Adam. The value head is
not trained (PPO fits it within its first updates).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from gafd.errors import GafdError

__all__ = ["behaviour_clone", "cross_entropy", "departures", "teacher_data", "teacher_data_parallel", "teacher_shard"]


def teacher_data(env, *, n_tasks: int, max_seconds: float | None = None, n_samples: int = 8, seed: int = 0,
                 margin: float = 0.0, teacher: str = "baseline", imitation_seconds: float = 0.0) -> dict[str, Any]:
    """Teacher steps on tasks drawn from ``env``'s task set (seeded by ``seed``).

    The teacher plays ``teacher`` (``"baseline"``: the paper's loop, its final decisions;
    ``"solo_greedy"``: the one-shot rule on the slots whose one-part design is feasible, a
    one-design policy whose decisions the v2 observation explains); the paper's loop (when it is
    not the teacher) and ``random_search(n_samples)`` replace it on a task only where the best of
    them is better by more than ``margin`` (reward units). ``n_samples = 0``: no random search.

    ``imitation_seconds``: after the scored tasks, this long more tasks on which only the
    teacher's decisions are recorded (no design built, no alternative tried: ~20 tasks/s instead
    of ~0.2 with scoring); for a deterministic one-design teacher such as ``solo_greedy``, whose
    decisions follow from the observation, this is many more examples of the same rule.

    Returns ``{"steps": [(obs, mask, action), ...], "tasks", "teacher_mean", "baseline_mean",
    "replaced", "imitated_tasks", "scored_seconds", "seconds"}`` (rewards absolute, of the scored
    tasks; ``baseline_mean`` is the loop's; ``replaced``: tasks where an alternative replaced the
    teacher). The scored tasks stop after ``n_tasks`` or ``max_seconds``.
    """
    from agents.policies import SearchPolicy, make_policy
    from agents.validation import play

    first = make_policy(teacher)
    others = ([] if teacher == "baseline" else [make_policy("baseline")])
    if n_samples > 0:
        others.append(SearchPolicy("random", n_samples, seed=seed))
    t0 = time.perf_counter()
    steps: list = []
    chosen, baseline = [], []
    replaced = 0
    env.reset(seed=seed)
    for t in range(n_tasks):
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
        if t:
            env.reset()
        task = env.unwrapped.task
        try:
            rec: list = []
            r0, _ = play(env, first, task=task, record=rec)
            best, best_rec, r_base = r0, rec, (r0 if teacher == "baseline" else None)
            for p in others:
                rec_p: list = []
                r = play(env, p, task=task, record=rec_p)[0]
                if p.name == "baseline":
                    r_base = r
                if r > r0 + margin and r > best:
                    best, best_rec = r, rec_p
        except GafdError:
            continue
        replaced += int(best_rec is not rec)
        steps.extend(best_rec)
        chosen.append(best)
        baseline.append(r_base)
    scored_s = time.perf_counter() - t0
    n_imitated = 0
    t1 = time.perf_counter()
    while imitation_seconds > 0 and time.perf_counter() - t1 < imitation_seconds:
        obs, _ = env.reset()
        try:
            steps.extend(_decisions_only(env, first, obs))
        except GafdError:
            continue
        n_imitated += 1
    return {"steps": steps, "tasks": len(chosen), "teacher_mean": float(np.mean(chosen)) if chosen else float("nan"),
            "baseline_mean": float(np.mean(baseline)) if baseline else float("nan"), "replaced": replaced,
            "imitated_tasks": n_imitated, "scored_seconds": scored_s, "seconds": time.perf_counter() - t0}


def _decisions_only(env, policy, obs) -> list:
    """``(obs, mask, action)`` of every decision of ``policy`` on the env's current task (just
    reset, its observation ``obs``), without the final step, which would build the design: a
    deterministic one-design teacher's decisions need no reward. The env is left mid-episode."""
    u = env.unwrapped
    policy.reset(env)
    n = 3 * u.n_parts - 2
    rec: list = []
    for i in range(n):
        mask = np.asarray(u.action_masks(), bool)
        a = int(policy.predict(obs, mask))
        rec.append(({k: np.array(v, copy=True) for k, v in obs.items()}, mask, a))
        if i < n - 1:
            obs, _, done, _, _ = env.step(a)
            if done:
                raise GafdError(f"the episode ended after {i + 1} of {n} decisions")
    return rec


def teacher_shard(task_spec: str, env_settings: dict, n_tasks: int, max_seconds: float | None, n_samples: int,
                  seed: int, margin: float = 0.0, teacher: str = "baseline", imitation_seconds: float = 0.0) -> dict[str, Any]:
    """:func:`teacher_data` on a fresh env of ``task_spec`` with ``env_settings`` (a worker's share)."""
    from agents.train import make_env

    env = make_env(task_spec, env_settings)
    try:
        return teacher_data(env, n_tasks=n_tasks, max_seconds=max_seconds, n_samples=n_samples, seed=seed, margin=margin,
                            teacher=teacher, imitation_seconds=imitation_seconds)
    finally:
        env.close()


def teacher_data_parallel(task_spec: str, env_settings: dict, *, n_tasks: int, max_seconds: float | None,
                          n_samples: int = 8, seed: int = 0, jobs: int = 1, margin: float = 0.0,
                          teacher: str = "baseline", imitation_seconds: float = 0.0) -> dict[str, Any]:
    """:func:`teacher_data` over ``jobs`` worker processes, worker ``i`` seeded ``seed + 1000 i`` (its own
    task draws), ``n_tasks`` split between them; the steps concatenated in worker order (deterministic
    for a given ``jobs`` up to where ``max_seconds`` cuts each worker)."""
    from gafd.parallel import run_tasks

    share = [n_tasks // jobs + (1 if i < n_tasks % jobs else 0) for i in range(jobs)]
    args = [(task_spec, env_settings, share[i], max_seconds, n_samples, seed + 1000 * i, margin, teacher, imitation_seconds)
            for i in range(jobs) if share[i]]
    parts: dict[int, dict] = dict(run_tasks(teacher_shard, args, jobs=jobs))
    out = [parts[i] for i in sorted(parts)]
    n = sum(o["tasks"] for o in out)

    def wmean(key: str) -> float:
        vals = [(o[key], o["tasks"]) for o in out if o["tasks"]]
        return float(sum(v * w for v, w in vals) / n) if n else float("nan")

    return {"steps": [s for o in out for s in o["steps"]], "tasks": n, "teacher_mean": wmean("teacher_mean"),
            "baseline_mean": wmean("baseline_mean"), "replaced": sum(o["replaced"] for o in out),
            "imitated_tasks": sum(o["imitated_tasks"] for o in out),
            "seconds": max(o["seconds"] for o in out), "workers": len(out)}


def departures(steps: list) -> np.ndarray:
    """(len(steps),) bool: the teacher's action differs from the paper's decision at that step
    (the action whose ``paper_choice`` feature is 1 in ``observation["action_features"]``)."""
    from gafd.candidates import ACTION_FEATURES, ACTION_INDEX

    fa, j = len(ACTION_FEATURES), ACTION_INDEX["paper_choice"]
    out = np.zeros(len(steps), bool)
    for i, (obs, _, a) in enumerate(steps):
        col = np.asarray(obs["action_features"]).reshape(-1, fa)[:, j]
        out[i] = col.max() > 0.5 and int(col.argmax()) != int(a)
    return out


def _batch(policy, steps: list, departure_weight: float = 1.0):
    import torch

    obs = {k: np.stack([s[0][k] for s in steps]) for k in steps[0][0]}
    t, _ = policy.obs_to_tensor(obs)
    masks = np.stack([s[1] for s in steps])
    acts = torch.as_tensor(np.asarray([s[2] for s in steps]), dtype=torch.long)
    w = np.where(departures(steps), float(departure_weight), 1.0) if departure_weight != 1.0 else np.ones(len(steps))
    return t, masks, acts, torch.as_tensor(w, dtype=torch.float32)


def _loss(policy, batch):  # -> torch.Tensor (torch is imported where it is used)
    t, masks, acts, w = batch
    logp = policy.get_distribution(t, action_masks=masks).log_prob(acts)
    return -(w * logp).sum() / w.sum()


def cross_entropy(policy, steps: list, departure_weight: float = 1.0) -> float:
    """Mean masked cross-entropy (nats) of ``policy``'s action distribution on the teacher steps
    (``departure_weight``: the weight of the steps where the teacher departs from the paper's
    decision, :func:`departures`; the others weigh 1)."""
    import torch

    with torch.no_grad():
        return float(_loss(policy, _batch(policy, steps, departure_weight)))


def behaviour_clone(policy, steps: list, *, epochs: int = 20, batch_size: int = 256, lr: float = 1e-3, seed: int = 0,
                    max_seconds: float | None = None, holdout: float = 0.0, departure_weight: float = 1.0) -> dict[str, Any]:
    """Fit ``policy`` (an sb3-contrib maskable policy) to the teacher ``steps`` by cross-entropy.

    ``holdout`` (0 to 0.5): that share of the steps (drawn with ``seed``) is kept out of the fit; the
    epoch with the lowest held-out cross-entropy is kept (early stopping), so the policy is not fitted
    to the teacher's few tasks beyond what carries over. Under 10 steps nothing is held out.
    ``departure_weight`` (>= 1): the steps where the teacher departs from the paper's decision
    weigh this much in the loss and in the held-out figure (they are few, and they are what the
    teacher knows that the paper's rule does not). Returns ``{"ce_before", "ce_after",
    "ce_holdout_before", "ce_holdout_after", "best_epoch", "samples", "holdout_samples", "epochs",
    "seconds"}`` (nats per step; the holdout figures None without a holdout).
    """
    import copy

    import torch

    if not steps:
        raise GafdError("behaviour cloning: no teacher data (every teacher task failed)")
    if not 0.0 <= holdout <= 0.5:
        raise GafdError(f"behaviour cloning: holdout must be within [0, 0.5], got {holdout!r}")
    if not departure_weight >= 1.0:
        raise GafdError(f"behaviour cloning: departure_weight must be >= 1, got {departure_weight!r}")
    dw = float(departure_weight)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(steps))
    n_hold = int(round(holdout * len(steps))) if len(steps) >= 10 else 0
    held = [steps[i] for i in perm[:n_hold]]
    fit = [steps[i] for i in perm[n_hold:]]
    ce0 = cross_entropy(policy, fit, dw)
    ceh0 = cross_entropy(policy, held, dw) if held else None
    best = (ceh0, 0, copy.deepcopy(policy.state_dict())) if held else None
    opt = torch.optim.Adam(policy.parameters(), lr=lr)
    policy.set_training_mode(True)
    done = 0
    for _ in range(epochs):
        if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
            break
        order = rng.permutation(len(fit))
        for s in range(0, len(fit), batch_size):
            loss = _loss(policy, _batch(policy, [fit[i] for i in order[s:s + batch_size]], dw))
            opt.zero_grad()
            loss.backward()
            opt.step()
        done += 1
        if best is not None:
            policy.set_training_mode(False)
            ceh = cross_entropy(policy, held, dw)
            policy.set_training_mode(True)
            if ceh < best[0]:
                best = (ceh, done, copy.deepcopy(policy.state_dict()))
    policy.set_training_mode(False)
    if best is not None:
        policy.load_state_dict(best[2])
    return {"ce_before": ce0, "ce_after": cross_entropy(policy, fit, dw), "ce_holdout_before": ceh0,
            "ce_holdout_after": None if best is None else best[0], "best_epoch": done if best is None else best[1],
            "samples": len(fit), "holdout_samples": len(held), "epochs": done, "departure_weight": dw,
            "departures": int(departures(fit).sum()), "seconds": time.perf_counter() - t0}
