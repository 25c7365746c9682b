"""Where the MuJoCo pick's time goes, as the env, ``gafd compare`` and ``gafd train`` report it,
and that training keeps the pick in its reward from the first step."""

from __future__ import annotations

import pytest


def test_env_splits_the_pick_time_into_geometry_compile_and_trials():
    from agents.compare import _timing_diff
    from envs.cache import EnvCache
    from envs.multifunction_finger import MultiFunctionFingerEnv

    # its own design cache: another test in this process may have built the same design already
    env = MultiFunctionFingerEnv("case_studies", simulate=True, cache=EnvCache())
    env.reset(options={"task_index": 0})
    done = False
    while not done:
        _, _, done, _, info = env.step(env.baseline_action())
    t = dict(env.timing_totals)
    assert t["designs_built"] == 1.0
    for k in ("sim_geometry_s", "sim_compile_s", "sim_trial_s"):
        assert t[k] > 0.0, k
        assert env.last_timing[k] == pytest.approx(t[k])
    # the split is part of the picks' wall time (which also holds the setups and the reports)
    assert t["sim_geometry_s"] + t["sim_compile_s"] + t["sim_trial_s"] <= t["sim_s"] + 1e-6
    # the same decisions again come from the design cache: nothing built, the totals unchanged
    env.reset(options={"task_index": 0})
    done = False
    while not done:
        _, _, done, _, info = env.step(env.baseline_action())
    assert env.timing_totals == t
    assert env.last_timing["cached"] == 1.0
    assert _timing_diff(t, env.timing_totals) == {k: 0.0 for k in _timing_diff(t, t)}


def test_training_config_has_the_pick_in_the_reward_from_the_first_step():
    from agents.train import load_train_config

    cfg, _ = load_train_config()
    assert cfg.env.simulate and cfg.pick_after_minutes == 0


@pytest.mark.slow
def test_case_study_pick_same_with_construction_and_mesh_geometry():
    """Case study 1: the pick with the fingers' pieces from their construction (the in-memory
    path) and with the finger meshes' pieces (the path of a design folder read back, ``gafd
    validate``) agree: same success, slip within 0.5 mm, holding force within 10 %."""
    import dataclasses

    from gafd.design_config import load_design_config
    from gafd.pipeline import pick_setup, run_design
    from gafd.sim import build_scene, run_pick

    design = run_design(load_design_config("case_study_1"))
    for name in design.parts:
        s = pick_setup(design, name)
        assert s.collision_left.pieces is not None
        mesh_path = dataclasses.replace(
            s, collision_left=dataclasses.replace(s.collision_left, pieces=None),
            collision_right=dataclasses.replace(s.collision_right, pieces=None))
        a = run_pick(build_scene(s))
        sa = build_scene(mesh_path)
        sa_geo = sa.geometry
        b = run_pick(sa)
        assert sa_geo.left.method == "split"  # the control: really the other geometry
        assert a.success and b.success, (name, a.failure, b.failure)
        assert abs(a.slip_mm - b.slip_mm) <= 0.5, (name, a.slip_mm, b.slip_mm)
        assert abs(a.holding_force_N - b.holding_force_N) <= 0.1 * b.holding_force_N, (name, a.holding_force_N, b.holding_force_N)
