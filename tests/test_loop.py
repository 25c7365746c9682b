"""The paper's loop (gafd.loop, Fig. 2): remove the offending part's grasp set, select again."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import read_manifest, workpiece

from gafd.cli import main
from gafd.design_config import DesignConfig
from gafd.errors import ConfigError
from gafd.io import json_safe
from gafd.loop import offending_parts, own_offenders, paper_greedy, paper_loop
from gafd.pipeline import baseline_choices, build_design, prepare, run_design
from gafd.report import design_markdown

# Two jobs from configs/tasks/procedural_train.yaml (tasks 34 and 4; external grasps, as the
# procedural sets), written out so that they do not move when the task generator changes. On both
# the paper's first choice is not feasible (found by a scan with the widened body search of issue 13).
BODY_JOB = {  # both fingers 0.4-0.9 mm longer than the YuMi allows for the best-epsilon sets; the tall cylinder sets the length
    "name": "loop_body", "finger_material": "tpu_95a", "grasp": {"top": 24},
    "parts": [
        {"name": "ball", "shape": {"kind": "ball", "params": {"diameter": 34.0}}, "material": "pla", "pose": 2, "grasp_type": "external"},
        {"name": "tall", "shape": {"kind": "cylinder", "params": {"diameter": 24.0, "height": 80.0}}, "material": "steel", "pose": 1,
         "grasp_type": "external"},
    ],
}
CLASH_JOB = {  # the open left finger sweeps through the stepped shaft on its best-epsilon set
    "name": "loop_clash", "finger_material": "tpu_95a", "grasp": {"top": 24},
    "parts": [
        {"name": "cyl", "shape": {"kind": "cylinder", "params": {"diameter": 37.0, "height": 48.0}}, "material": "steel", "pose": 1,
         "grasp_type": "external"},
        {"name": "shaft", "shape": {"kind": "stepped_shaft", "params": {"diameters": [32.0, 17.0, 21.0], "lengths": [36.0, 33.0, 7.0]}},
         "material": "abs", "pose": 2, "grasp_type": "external"},
    ],
}


@pytest.fixture(scope="module")
def body_job():
    return prepare(DesignConfig.model_validate(BODY_JOB))


@pytest.fixture(scope="module")
def clash_job():
    return prepare(DesignConfig.model_validate(CLASH_JOB))


def _no_timings(rep: dict) -> dict:
    rep = json_safe(rep)
    rep.pop("timing_s", None)
    for p in rep.get("parts", []):
        p.get("clash", {}).get("info", {}).pop("time_s", None)
    return rep


def _check_attempts(res, names) -> None:
    """No combination twice, no removed grasp set selected again, combinations best first (by
    how many ranks down the lists they go), and every attempt but the last failed with reasons."""
    combos = [tuple(a.choices[n] for n in names) for a in res.attempts]
    assert len(set(combos)) == len(combos)
    for k, a in enumerate(res.attempts):
        assert set(a.removed) <= set(a.blamed) <= set(names)
        for b in res.attempts[k + 1:]:
            assert all(b.choices[n] != a.choices[n] for n in a.removed)
    assert all(not a.feasible and a.reasons for a in res.attempts[:-1])
    assert [sum(c) for c in combos] == sorted(sum(c) for c in combos)


def test_loop_finds_a_feasible_design_when_the_first_body_cannot_be_built(body_job) -> None:
    res = paper_loop(body_job)
    first = res.attempts[0]
    assert not first.feasible and any(r.startswith("finger body:") for r in first.reasons), first.reasons  # precondition
    assert first.choices == baseline_choices(body_job)[0]
    assert res.feasible and res.stopped == "feasible" and res.attempts[-1].feasible
    assert res.designs_evaluated == len(res.attempts) >= 2
    assert [a.index for a in res.attempts] == list(range(len(res.attempts)))
    _check_attempts(res, body_job.names)
    # the design returned is the last attempt's, as build_design makes it
    last = res.attempts[-1]
    again = build_design(body_job, last.choices)
    assert again.feasible and again.order == res.design.order == last.order
    assert {n: pd.grasp_index for n, pd in res.design.parts.items()} == last.choices


def test_a_collision_removes_only_the_colliding_parts_grasp_set(clash_job) -> None:
    res = paper_loop(clash_job)
    first = res.attempts[0]
    assert not first.feasible and any(r.startswith("shaft: collision") for r in first.reasons), first.reasons
    assert offending_parts(build_design(clash_job, first.choices)) == ["shaft"]
    assert first.removed == ["shaft"]
    assert res.feasible and res.attempts[-1].choices["cyl"] == 0
    _check_attempts(res, clash_job.names)


def test_the_bound_on_attempts_is_respected(body_job) -> None:
    full = paper_loop(body_job)
    n = full.designs_evaluated
    res = paper_loop(body_job, max_attempts=n - 1)
    assert res.designs_evaluated == n - 1 and res.stopped == "max_attempts" and not res.feasible
    assert [a.choices for a in res.attempts] == [a.choices for a in full.attempts[: n - 1]]
    # the design reported is the paper's first choice
    assert _no_timings(res.design.report()) == _no_timings(build_design(body_job).report())
    with pytest.raises(ConfigError, match="max_attempts"):
        paper_loop(body_job, max_attempts=0)


def test_exhausted_lists_give_infeasible_with_every_attempts_reason(clash_job) -> None:
    # the first pass alone (the second pass retries other orders: see the tests below)
    res = paper_loop(clash_job, candidates={n: [0, 1] for n in clash_job.names}, second_pass=False)
    assert res.stopped == "exhausted" and not res.feasible and res.designs_evaluated == 2
    assert all(not a.feasible and a.reasons and a.removed == ["shaft"] for a in res.attempts)
    rep = run_design(DesignConfig.model_validate({**CLASH_JOB, "grasp": {"top": 2}, "loop": {"second_pass": False}})).report()
    assert rep["feasible"] is False and rep["loop"]["stopped"] == "exhausted"
    assert rep["designs_evaluated"] == len(rep["attempts"]) == 2 and all(a["reasons"] for a in rep["attempts"])
    md = design_markdown(rep)
    assert "Designs evaluated: **2**" in md and "no grasp set left to try" in md
    assert "| 1 | cyl #1, shaft #1 |" in md and "| 2 | cyl #1, shaft #2 |" in md and "removed the grasp set of shaft" in md


def test_a_body_reason_naming_one_part_removes_its_set_and_one_naming_all_removes_none(body_job) -> None:
    # the finger length names the part that sets it: that part's set leaves its list
    res = paper_loop(body_job)
    first = res.attempts[0]
    assert first.blamed == ["tall"] and first.removed == ["tall"]
    assert res.feasible and all(a.choices["tall"] != 0 for a in res.attempts[1:])
    # a body reason naming every part is a failure of the parts together: nothing is removed
    d = build_design(body_job)
    d.finger_errors, d.finger_blame = {"left": "finger length: ..."}, {"left": ("ball", "tall")}
    assert offending_parts(d) == ["ball", "tall"] and own_offenders(d) == []
    d.finger_blame = {"left": ()}
    assert offending_parts(d) == ["ball", "tall"] and own_offenders(d) == []


def test_a_part_without_any_grasp_set_stops_at_once() -> None:
    cfg = DesignConfig.model_validate({"name": "wide", "parts": [{"name": "wide", "shape": {"kind": "box", "params": {"size_x": 90, "size_y": 90, "size_z": 20}}}]})
    res = paper_loop(prepare(cfg))
    assert res.designs_evaluated == 1 and res.stopped == "exhausted" and not res.feasible
    assert "no feasible grasp set" in res.attempts[0].reasons[0]


def test_paper_greedy_is_the_one_shot_design(body_job, clash_job) -> None:
    for job in (body_job, clash_job):
        g = paper_greedy(job)
        assert g.designs_evaluated == 1 and g.policy == "paper_greedy" and g.stopped == "one_shot"
        old = build_design(job, *baseline_choices(job))
        assert _no_timings(g.design.report()) == _no_timings(old.report())
    cfg = DesignConfig.model_validate({**BODY_JOB, "loop": {"policy": "paper_greedy"}})
    rep = run_design(cfg).report()
    assert rep["designs_evaluated"] == 1 and rep["loop"]["policy"] == "paper_greedy" and rep["feasible"] is False
    assert run_design(DesignConfig.model_validate(BODY_JOB), policy="paper_greedy").report()["designs_evaluated"] == 1


def test_config_bounds_and_cli_options(tmp_path, capsys) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="max_attempts"):
        DesignConfig.model_validate({**BODY_JOB, "loop": {"max_attempts": 0}})
    with pytest.raises(ValidationError, match="policy"):
        DesignConfig.model_validate({**BODY_JOB, "loop": {"policy": "best"}})
    assert main(["design", "--one-shot", "--max-attempts", "3", "--out", str(tmp_path / "o")]) == 2
    assert "--one-shot or --max-attempts" in capsys.readouterr().err
    assert main(["design", "--max-attempts", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-attempts must be from 1 to 1000" in err[0]


def test_cli_design_reports_the_attempts(tmp_path, capsys) -> None:
    cfg = tmp_path / "job.json"  # YAML is a superset of JSON
    cfg.write_text(json.dumps(BODY_JOB))
    out = tmp_path / "out"
    assert main(["design", str(cfg), "--out", str(out), "--quiet"]) == 0
    stdout = capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert rep["feasible"] is True and rep["designs_evaluated"] == len(rep["attempts"]) >= 2
    assert rep["attempts"][0]["feasible"] is False and rep["attempts"][0]["reasons"]
    assert f"the paper's loop built {rep['designs_evaluated']} designs (feasible)" in stdout
    assert "| 1 | ball #1, tall #1 |" in (out / "report.md").read_text()
    # gafd validate's reader takes the report with its attempts
    from gafd.validate import read_report

    assert read_report(out)["attempts"] == rep["attempts"]


def _pairs(res) -> list[tuple]:
    """(choices, left order, right order) of every attempt whose merge was made."""
    return [(tuple(sorted(a.choices.items())), tuple(a.order["left"]), tuple(a.order["right"])) for a in res.attempts if a.order]


def test_the_second_pass_retries_the_order_the_paper_rule_does_not_choose(clash_job) -> None:
    # with two sets per part the first pass ends without a design: the shaft collides with the
    # open left finger on both of its sets, in the paper's order (cyl first on both jaws)
    cand = {n: [0, 1] for n in clash_job.names}
    first = paper_loop(clash_job, candidates=cand, second_pass=False)
    res = paper_loop(clash_job, candidates=cand)
    n1 = first.designs_evaluated
    assert [a.to_dict() | {"seconds": 0} for a in res.attempts[:n1]] == [a.to_dict() | {"seconds": 0} for a in first.attempts]
    retries = res.attempts[n1:]
    assert retries and all(a.retry in ("order", "revisit") for a in retries) and not any(a.retry for a in res.attempts[:n1])
    assert res.feasible and res.stopped == "feasible" and res.designs_evaluated == len(res.attempts) == n1 + len(retries)
    last = res.attempts[-1]
    assert last.retry == "order" and last.choices == res.attempts[0].choices  # the head combination, another order
    assert last.order != res.attempts[0].order and res.design.order == last.order
    assert len(set(_pairs(res))) == len(_pairs(res))  # nothing built twice
    # only the other order builds: the paper's rule on the same sets collides, the retried order is feasible
    assert not build_design(clash_job, last.choices).feasible
    assert build_design(clash_job, last.choices, last.order["left"], last.order["right"]).feasible
    # the second pass spends what the first left of max_attempts, no more
    assert paper_loop(clash_job, candidates=cand, max_attempts=n1).designs_evaluated == n1
    # report.json lists each attempt with its order and what it retried; report.md says so
    rep = run_design(DesignConfig.model_validate({**CLASH_JOB, "grasp": {"top": 2}})).report()
    assert rep["feasible"] is True and rep["designs_evaluated"] == len(rep["attempts"]) == res.designs_evaluated
    assert rep["attempts"][-1]["retry"] == "order" and rep["attempts"][-1]["order"] == last.order
    assert "retry" not in rep["attempts"][0] and rep["order"] == last.order
    assert "(second pass: another order)" in design_markdown(rep)


def test_the_second_pass_revisits_a_set_a_finger_length_blame_removed(body_job) -> None:
    # the finger length names the tall cylinder: its only set leaves the list and the first pass
    # stops; the second pass builds the combinations it skipped, each order at most once
    cand = {"ball": [0, 1, 2, 3], "tall": [0]}
    first = paper_loop(body_job, candidates=cand, second_pass=False)
    assert first.designs_evaluated == 1 and first.attempts[0].removed == ["tall"] and first.stopped == "exhausted"
    res = paper_loop(body_job, candidates=cand)
    revisits = [a for a in res.attempts if a.retry == "revisit"]
    assert [a.choices for a in revisits] == [{"ball": i, "tall": 0} for i in (1, 2, 3)][: len(revisits)] and revisits
    assert all(a.order for a in res.attempts) and len(set(_pairs(res))) == len(_pairs(res))
    # a jaw's finger depends only on its own order: no pair with an order whose finger failed on those sets
    for a in res.attempts[1:]:
        for b in res.attempts[: a.index]:
            if b.choices == a.choices:
                for jaw in ("left", "right"):
                    if any(r.startswith(f"finger body: {jaw} finger") for r in b.reasons):
                        assert a.order[jaw] != b.order[jaw], (a.to_dict(), b.to_dict())
    assert res.designs_evaluated == len(res.attempts) <= 20
    short = paper_loop(body_job, candidates=cand, max_attempts=3)
    assert short.designs_evaluated == 3 and short.stopped == "max_attempts"
    assert [a.to_dict() | {"seconds": 0} for a in short.attempts] == [a.to_dict() | {"seconds": 0} for a in res.attempts[:3]]
    # the one-shot rule is untouched
    assert paper_greedy(body_job, candidates=cand).designs_evaluated == 1


@pytest.mark.slow
def test_the_second_pass_serves_a_real_pair_the_first_pass_cannot() -> None:
    # YuMi, angle block + rotor cap (bench/bench_feasibility.py): a finger-length reason names the
    # rotor cap on every set with the angle block's best; the feasible design needs the rotor
    # cap's best set, removed for good by the first pass
    cfg = DesignConfig.model_validate({"name": "block_cap", "gripper": "yumi_smart_gripper", "parts": [
        {"name": "tm_angle_block", "file": str(workpiece("tm_angle_block.stl")), "units": "inch"},
        {"name": "gripperz_rotorcap", "file": str(workpiece("gripperz_rotorcap.stl")), "units": "m"}]})
    job = prepare(cfg)
    first = paper_loop(job, second_pass=False)
    assert not first.feasible and first.stopped == "exhausted"
    removed = {a.choices["gripperz_rotorcap"] for a in first.attempts if "gripperz_rotorcap" in a.removed}
    res = paper_loop(job)
    assert res.feasible and res.attempts[-1].retry == "revisit" and res.designs_evaluated <= 20
    assert res.attempts[-1].choices["gripperz_rotorcap"] in removed
    assert [a.choices for a in res.attempts[: first.designs_evaluated]] == [a.choices for a in first.attempts]


def test_a_body_failure_blamed_on_one_part_removes_its_set_whatever_its_text_says(body_job, monkeypatch) -> None:
    # a synthetic job: every design with the ball's best set fails on a jaw opening whose reason
    # names the ball WITHOUT quotes (as the internal body's reason did); the body stage blames it
    # (Design.finger_blame). Matching names in the text, the loop blamed the parts together and
    # repeated this failure on every partner of the ball's best set (55 designs on a YuMi pair).
    import gafd.loop as loop_mod

    real = loop_mod.build_design

    def fake(prepared, choice, *args, **kw):
        d = real(prepared, choice, *args, **kw)
        if choice["ball"] == 0 and d.merged is not None:
            why = "left finger: jaw opening: for ball the mount face lies 25.20 mm from the TCP plane at the approach"
            d.fingers.clear()
            d.feasible, d.finger_errors, d.finger_blame = False, {"left": why}, {"left": ("ball",)}
            d.reasons[:] = [f"finger body: {why}"]
        return d

    monkeypatch.setattr(loop_mod, "build_design", fake)
    cand = {"ball": [0, 1, 2, 3], "tall": [0, 1, 2, 3]}
    res = paper_loop(body_job, candidates=cand, second_pass=False)
    first = res.attempts[0]
    assert first.blamed == ["ball"] and first.removed == ["ball"]
    jaw = [a for a in res.attempts if any("jaw opening: for ball" in r for r in a.reasons)]
    assert jaw == [first]  # the failure is not repeated: no later design uses the ball's best set
    assert all(a.choices["ball"] != 0 for a in res.attempts[1:])
    _check_attempts(res, body_job.names)
    # the same failure without a blame is one of the parts together: only the combination leaves
    monkeypatch.setattr(loop_mod, "build_design", lambda *a, **k: (lambda d: (d.finger_blame.clear(), d)[1])(fake(*a, **k)))
    res = paper_loop(body_job, candidates=cand, second_pass=False, max_attempts=3)
    assert res.attempts[0].removed == [] and res.attempts[0].blamed == ["ball", "tall"]


@pytest.mark.slow
def test_the_loop_serves_the_yumi_pair_whose_jaw_opening_reason_named_its_part_without_quotes() -> None:
    # YuMi, microtaur hip part + idler riser (bench/bench_feasibility.py): every design with the
    # hip part's best (external) set fails on the jaw opening at the approach, the riser held from
    # inside. Blamed on the parts together, the first pass repeated it 55 times and the job was served
    # at attempt 58; blamed on the part it names, the loop serves it within the default bound.
    from gafd.design_config import DEFAULT_MAX_ATTEMPTS

    units = {Path(r["file"]).stem: r["unit_in_file"] for r in read_manifest()}
    names = ["pb_fr12_h101", "tm_idler_riser"]
    cfg = DesignConfig.model_validate({"name": "hip_riser", "gripper": "yumi_smart_gripper", "parts": [
        {"name": n, "file": str(workpiece(f"{n}.stl")), "units": units[n]} for n in names]})
    job = prepare(cfg)
    res = paper_loop(job)
    assert res.feasible and res.designs_evaluated <= DEFAULT_MAX_ATTEMPTS, [a.reasons for a in res.attempts]
    first = res.attempts[0]
    assert any("jaw opening: for part 'pb_fr12_h101'" in r for r in first.reasons), first.reasons  # precondition
    assert first.blamed == first.removed == ["pb_fr12_h101"]
    # in the first pass no failure repeats on a set it was blamed on
    for a in res.attempts:
        if not a.retry:
            assert not any(b.choices[n] == a.choices[n] for b in res.attempts[a.index + 1:] if not b.retry for n in a.removed)
