"""Write the model card (``agents/checkpoints/README.md``) from a checkpoint's files.

    python -m agents.model_card [--checkpoint agents/checkpoints] [--notes NOTES.md]

Reads ``ppo_gafd.json`` (training metadata), ``learning_curve.csv`` and every ``eval_*/results.json``
next to the checkpoint (written by ``gafd compare``), and writes ``README.md`` there: training
settings, seeds, wall time, versions, the validation curve and each evaluation's table, gap and
the tasks where the paper's rules lose. ``--notes`` appends a hand-written section (what is still
short). Every figure comes from those files.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

from agents import CHECKPOINT_DIR, DEFAULT_CHECKPOINT, repo_relative
from agents.stats import MIN_N
from gafd.io import write_bytes_atomic


def _eval_section(d: Path) -> list[str]:
    res = json.loads((d / "results.json").read_text())
    md = (d / "results.md").read_text().splitlines()
    # results.md's links are relative to its folder: make them relative to the card's
    body = [ln.replace("](", f"]({d.name}/") if ln.startswith("![") else ln for ln in md[1:]]
    saved = sum(1 for L in res.get("baseline_losses", []) if L.get("comparison_picture"))
    head = [f"### {res['task_set']} ({res['episodes']} tasks, seed {res['seed']}; `{d.name}/`)", "",
            f"Reproduce: `gafd compare --policies {','.join(res['policies'])} --tasks {res['tasks_spec']} "
            f"--episodes {res['episodes']} --seed {res['seed']} --samples {res.get('n_samples', 8)} --max-designs {res['max_designs']}"
            + (f" --save-designs {saved}" if saved else "") + _checkpoint_args(res) + " --out DIR`", ""]
    return head + body + [""]


def _checkpoint_args(res: dict) -> str:
    """The ``--checkpoint`` / ``--simulate`` a comparison needs to be reproduced: none for the default
    checkpoint (its own env settings apply), else the file and the pick setting it was run with."""
    ck = res.get("checkpoint")
    if ck == repo_relative(DEFAULT_CHECKPOINT):
        return ""
    return (f" --checkpoint {ck}" if ck is not None else "") + (" --simulate" if (res.get("env") or {}).get("simulate") else "")


def _policy_text(c: dict) -> str:
    if c.get("policy") == "set":
        sp = c.get("set_policy", {})
        return (f"`agents.set_policy.SetActorCriticPolicy` (DeepSets over parts and grasp slots, embed_dim {sp.get('embed_dim')}, "
                f"pi {sp.get('pi')}, vf {sp.get('vf')})")
    return f"`MultiInputPolicy`, net_arch {c['ppo']['net_arch']}"


def _ci_text(lo, hi) -> str:
    return "[n/a]" if lo is None or hi is None else f"[{lo:+.4f}, {hi:+.4f}]"


def _paired_validation(vj: dict, cp_dir: Path) -> list[str]:
    """The paired validation curve (``validation.json`` of the run) as a table, with last - first paired."""
    import numpy as np

    from agents.stats import mean_ci

    ev = vj.get("evaluations", [])
    out = [f"Paired validation (`validation.json`): the greedy policy minus the paper's baseline on the same "
           f"{len(vj.get('task_indices', []))} tasks of `{vj.get('task_set')}` (absolute reward, MuJoCo pick as in training; "
           f"baseline mean {np.mean(vj['baseline_rewards']):.4f}).", "",
           "| wall min | steps | phase | policy mean | policy - baseline | 95% CI | wins / losses |", "|---|---|---|---|---|---|---|"]
    for r in ev:
        out.append(f"| {r['wall_minutes']:.1f} | {r['timesteps']} | {r['phase']} | {r['policy_mean']:.4f} | {r['diff_mean']:+.4f} | "
                   f"{_ci_text(r['diff_ci_low'], r['diff_ci_high'])} | {r['wins']} / {r['losses']} |")
    if len(ev) >= 2 and ev[0].get("rewards") and len(ev[0]["rewards"]) == len(ev[-1]["rewards"]):
        d = np.asarray(ev[-1]["rewards"]) - np.asarray(ev[0]["rewards"])
        lo, hi = mean_ci(d, seed=0)
        out += ["", f"Last point minus first, paired on the same tasks: {d.mean():+.4f} {_ci_text(lo, hi)} "
                f"({int((d > 1e-9).sum())} tasks better, {int((d < -1e-9).sum())} worse)."]
    if (cp_dir / "validation.png").exists():
        out += ["", "![paired validation](validation.png)"]
    return out + [""]


def card(cp_dir: Path, notes: Path | None = None) -> str:
    meta = json.loads((cp_dir / "ppo_gafd.json").read_text())
    c = meta["config"]
    p = c["ppo"]
    v = meta["versions"]
    from envs import env_version

    version = meta.get("env_version") or env_version(meta.get("env", {}))
    lines = [
        f"# Model card: `ppo_gafd.pt` (MaskablePPO, gafd/MultiFunctionFinger-{version})", "",
        f"Load with `agents.policies.PPOPolicy.load(\"{repo_relative(cp_dir)}/ppo_gafd.pt\")`. The file holds only tensors and JSON "
        "(see `agents/checkpoint.py`): the policy's weights and the spec that rebuilds it, with the env settings it needs; "
        "nothing in it runs on load. `ppo_gafd.json` holds the training metadata (and the same `env`). `learning_curve.csv` "
        "is what `gafd compare` plots. This card is written by `python -m agents.model_card` from those files and the "
        "`eval_*/` folders.", "",
        "## Training", "", "| item | value |", "|---|---|",
        f"| algorithm | sb3-contrib MaskablePPO, {_policy_text(c)}, lr {p['learning_rate']}, n_steps {p['n_steps']} x "
        f"{c['n_envs']} envs, batch {p['batch_size']}, epochs {p['n_epochs']}, gamma {p['gamma']}, gae_lambda {p['gae_lambda']}, "
        f"ent_coef {p['ent_coef']}, clip {p['clip_range']} |",
        f"| task set / split | `{meta['train_tasks']}` (split train), each worker a disjoint slice: {c.get('shard_tasks', False)} |",
        (f"| validation | paired: the greedy policy vs the paper's baseline on the same {c['validation']['n_tasks']} fixed tasks of "
         f"`{c['validation']['tasks']}`, every {c['validation']['every_minutes']} min of wall time, at the start and at the end |"
         if c.get("validation") else
         f"| validation | `{meta['val_tasks']}`, {c['eval_episodes']} deterministic episodes every {c['eval_freq_steps']} steps |"),
        f"| warm start | {c.get('warm_start', 'none')} |",
        f"| environment | {meta['env']} |",
        f"| MuJoCo pick in the reward | from step {meta.get('pick_in_reward_from_step')} on (the first {c.get('pick_after_minutes', 0)} min "
        f"score designs without it); validation always with it |" if meta["env"].get("simulate") else "| MuJoCo pick in the reward | no |",
        f"| steps | {meta['timesteps']} (stopped by the wall-clock limit: {meta.get('stopped_by_wall_clock')}) |",
        f"| seed | {meta['seed']} (worker env seeds {meta['worker_seeds']}) |",
        f"| wall time | {meta.get('learn_wall_s', 0) / 60:.1f} min learning, {meta.get('total_wall_s', 0) / 60:.1f} min in all "
        f"(limit {c['max_wall_minutes']} min), 2-core machine |",
        f"| worker restarts | {len(meta.get('worker_restarts', []))}: {meta.get('worker_restarts', [])} |",
        f"| created | {meta['created']} |",
        "| versions | " + ", ".join(f"{k} {val}" for k, val in v.items() if k != "platform") + " |", "",
    ]
    lc = cp_dir / "learning_curve.csv"
    vj = cp_dir / "validation.json"
    if vj.exists():
        lines += _paired_validation(json.loads(vj.read_text()), cp_dir)
    elif lc.exists():
        with open(lc) as fh:
            rows = [r for r in csv.DictReader(fh) if r["source"] == "validation"]
        if rows:
            lines += ["Validation curve (mean reward of the deterministic validation episodes, MuJoCo pick included): "
                      + ", ".join(f"{r['timesteps']}: {float(r['reward']):.3f}" for r in rows) + ".", "",
                      "![learning curve](" + next((f"{d.name}/learning_curve.png" for d in sorted(cp_dir.glob("eval_*")) if (d / "learning_curve.png").exists()), "learning_curve.png") + ")", ""]
    lines += ["## Evaluation (`gafd compare`, tasks never seen in training)", "",
              "Policies: `baseline` (the paper's algorithm with its loop, Fig. 2, `gafd/loop.py`: on a collision, a part left "
              "without closure or a body that cannot be built, the offending part's grasp set is removed and the next best "
              "selected; one design per attempt), `paper_greedy` (the paper's one-shot rule: best-epsilon grasp sets, order by "
              "Ap, one design, no retry; the `baseline` of the evaluations before the loop), `ppo` (this checkpoint, greedy, one "
              "design per task), `ppo_search` (the greedy design plus designs sampled from this checkpoint's action distribution, "
              "the best by the environment's reward), `random`, `random_search` (the same number of uniformly random designs: "
              "the control for `ppo_search`), `oracle` (every design of the task; on a task with more designs than "
              "`--max-designs` it plays `paper_greedy`). 95% CIs are BCa bootstrap intervals (`scipy.stats.bootstrap`, "
              "2000 resamples, seeded; `agents/stats.py`) of the mean over tasks; CIs of differences are paired BCa "
              "bootstraps of the per-task differences. "
              f"Over fewer than {MIN_N} tasks no interval is claimed (n/a) unless the values are all equal.", ""]
    for d in sorted(cp_dir.glob("eval_*")):
        if (d / "results.json").exists():
            lines += _eval_section(d)
    if notes is not None:
        lines += [notes.read_text().rstrip(), ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(CHECKPOINT_DIR), help="folder with ppo_gafd.pt / .json and eval_*/")
    ap.add_argument("--notes", default=None, help="a Markdown file appended as is")
    args = ap.parse_args()
    d = Path(args.checkpoint)
    text = card(d, Path(args.notes) if args.notes else None)
    write_bytes_atomic(d / "README.md", text.encode())
    print(f"wrote {d / 'README.md'}")


if __name__ == "__main__":
    main()
