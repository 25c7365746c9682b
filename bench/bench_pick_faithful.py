"""Faithfulness and speed of variants of the simulated pick against the current one, same process.

Collects pick scenes from env episodes (``case_studies`` with the baseline and with random
masked actions, ``procedural:train`` with random masked actions; designs and parts as the env
builds them, ``simulate=True``), then runs each scene's trial with the current protocol and
with each variant, alternating, and prints per scene: success, slip (mm), holding force (N) of
both, the faithfulness rule (success equal, slip within 0.5 mm, holding force within 10 %)
and the CPU time ratio (``time.process_time``: the machine may be shared).

    python bench/bench_pick_faithful.py [--episodes 6] [--variants NAME ...] [--json out.json]

A variant is a change of the compiled model's options (``model.opt``: solver, line search, cone,
convex-collision iterations and tolerance, Jacobian) applied to a copy of the scene's model; see
``VARIANTS``. Measured 2026-12-15 on 26 scenes (shared 2-core machine): none is both faithful
and faster beyond noise (``pyramidal`` 0.47x CPU but faithful on 2/26; ``ls10`` 0.52x because
the parts drop and the trials stop early, 1/26; ``tol1e-6``, ``ccdit10``, ``lstol0.1``,
``lstol0.03``, ``cg`` break the rule somewhere; ``ccdtol1e-4``, ``ccdit20``, ``iter20``, ``ls30``,
``sparse`` are faithful at 0.95-1.0x).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

#: name -> {"opt": {model.opt field: value}} (applied to a copy of the compiled model)
VARIANTS: dict[str, dict] = {
    "tol1e-6": {"opt": {"tolerance": 1e-6}},
    "ccdtol1e-5": {"opt": {"ccd_tolerance": 1e-5}},
    "ccdit10": {"opt": {"ccd_iterations": 10}},
    "ls10": {"opt": {"ls_iterations": 10}},
    "cg": {"opt": {"solver": 1}},
    "iter20": {"opt": {"iterations": 20}},
    "ls20": {"opt": {"ls_iterations": 20}},
    "ls30": {"opt": {"ls_iterations": 30}},
    "lstol0.1": {"opt": {"ls_tolerance": 0.1}},
    "ccdtol1e-4": {"opt": {"ccd_tolerance": 1e-4}},
    "pyramidal": {"opt": {"cone": 0}},
    "sparse": {"opt": {"jacobian": 1}},
    "ccdit20": {"opt": {"ccd_iterations": 20}},
    "lstol0.03": {"opt": {"ls_tolerance": 0.03}},
}


def collect_scenes(episodes: int, seed: int = 0) -> list:
    """Pick scenes the env builds on ``episodes`` episodes per task set (see the module doc)."""
    import tempfile

    os.environ.setdefault("GAFD_CACHE", tempfile.mkdtemp(prefix="gafd-bench-faithful-"))
    import gafd.sim.pick as pick
    from envs.multifunction_finger import MultiFunctionFingerEnv

    scenes: list = []
    orig = pick.run_pick

    def keep(scene, *a, **k):
        scenes.append(scene)
        return orig(scene, *a, **k)

    pick.run_pick = keep
    try:
        rng = np.random.default_rng(seed)
        for task_set, policy in (("case_studies", "baseline"), ("case_studies", "random"), ("procedural:train", "random")):
            env = MultiFunctionFingerEnv(task_set, simulate=True)
            for i in range(episodes if policy == "random" else 2):
                env.reset(seed=int(rng.integers(1 << 30)), options={"task_index": i % 2} if task_set == "case_studies" else None)
                done = False
                while not done:
                    a = env.baseline_action() if policy == "baseline" else int(rng.choice(np.flatnonzero(env.action_masks())))
                    _, _, term, trunc, _ = env.step(a)
                    done = term or trunc
    finally:
        pick.run_pick = orig
    return scenes


def _variant_scene(scene, spec: dict):
    import mujoco

    if "opt" not in spec:
        return scene
    s = copy.copy(scene)
    s.model = copy.deepcopy(scene.model)
    for k, v in spec["opt"].items():
        if k in ("solver", "cone", "jacobian"):
            v = {"solver": mujoco.mjtSolver, "cone": mujoco.mjtCone, "jacobian": mujoco.mjtJacobian}[k](v)
        setattr(s.model.opt, k, v)
    return s


def _run(scene):
    from gafd.sim.pick import run_pick

    c = time.process_time()
    r = run_pick(scene)
    return r, time.process_time() - c


def faithful(a, b) -> tuple[bool, str]:
    """The rule: success equal, slip within 0.5 mm, holding force within 10 % (both lost: 0 = 0)."""
    why = []
    if a.success != b.success:
        why.append("success")
    if a.success and b.success and not abs(a.slip_mm - b.slip_mm) <= 0.5:
        why.append(f"slip {a.slip_mm:.2f}/{b.slip_mm:.2f}")
    fa, fb = a.holding_force_N, b.holding_force_N
    if not (abs(fa - fb) <= 0.1 * max(abs(fa), 1e-9) or (fa == 0 and fb == 0)):
        why.append(f"force {fa:.1f}/{fb:.1f}")
    return not why, ", ".join(why)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    scenes = collect_scenes(args.episodes)
    print(f"{len(scenes)} scenes; model.opt: tolerance {scenes[0].model.opt.tolerance}, ccd_tolerance "
          f"{scenes[0].model.opt.ccd_tolerance}, ccd_iterations {scenes[0].model.opt.ccd_iterations}, "
          f"ls_iterations {scenes[0].model.opt.ls_iterations}, iterations {scenes[0].model.opt.iterations}")
    out: dict = {}
    for name in args.variants:
        spec = VARIANTS[name]
        rows, t_base, t_var, n_ok = [], 0.0, 0.0, 0
        for sc in scenes:
            r0, c0 = _run(sc)
            r1, c1 = _run(_variant_scene(sc, spec))
            t_base += c0
            t_var += c1
            ok, why = faithful(r0, r1)
            n_ok += ok
            rows.append((sc.setup.part_name, r0.success, r0.slip_mm, r0.holding_force_N, r1.success, r1.slip_mm,
                         r1.holding_force_N, ok, why))
        print(f"\n{name}: faithful on {n_ok}/{len(scenes)}, CPU {t_var:.2f} s vs {t_base:.2f} s, ratio {t_var / t_base:.3f}")
        for row in rows:
            if not row[7]:
                print(f"   {row[0]:<24} {row[1]!s:5} {row[2]:6.2f} {row[3]:6.1f} | {row[4]!s:5} {row[5]:6.2f} {row[6]:6.1f}  {row[8]}")
        dslip = [abs(r[2] - r[5]) for r in rows if r[1] and r[4]]
        dforce = [abs(r[3] - r[6]) / max(r[3], 1e-9) for r in rows if r[3] > 0]
        print(f"   max |d slip| {max(dslip, default=0):.3f} mm, max |d force| {100 * max(dforce, default=0):.1f} %")
        out[name] = {"faithful": n_ok, "scenes": len(scenes), "cpu_ratio": t_var / t_base,
                     "max_dslip_mm": max(dslip, default=0.0), "max_dforce_rel": max(dforce, default=0.0)}
    if args.json:
        from gafd.io import write_json_atomic

        write_json_atomic(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
