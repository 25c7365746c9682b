"""gafd.export_pool: the forked workers of `gafd design`'s export write the same files, fail loudly,
and leave no process behind."""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import zipfile
from pathlib import Path

import pytest

import gafd.render
from gafd.export import read_step_solids, step_available, write_design
from gafd.export_pool import ExportPool, HelperDied, HelperError, HelperTimeout, mesh_from_portable, portable_mesh

needs_fork = pytest.mark.skipif(not hasattr(os, "fork"), reason="the export workers are forked (no os.fork here)")


@pytest.fixture(scope="module")
def design():
    from gafd.design_config import load_design_config
    from gafd.pipeline import run_design

    d = run_design(load_design_config("case_study_1"))
    assert d.feasible and d.merged is not None
    return d


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _files(folder: Path) -> dict[str, str]:
    """name -> digest of the bytes that do not depend on the clock or on chance."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.name in ("report.json", "fingers.step"):  # timings; the STEP header's time stamp
            continue
        data = p.read_bytes()
        if p.name == "report.md":
            data = re.sub(rb"Timing: [^\n]*", b"", data)
        if p.suffix == ".3mf":
            with zipfile.ZipFile(p) as z:
                data = b"".join(re.sub(rb'p:UUID="[^"]*"', b"", z.read(n)) for n in sorted(z.namelist()))
        out[p.name] = hashlib.sha256(data).hexdigest()
    return out


def _boom(*a, **k):
    raise RuntimeError("disk full")


def _die_unless(pid: int) -> str:
    if os.getpid() != pid:
        os._exit(3)
    return "here"


@needs_fork
def test_workers_run_the_jobs_and_close_reaps_them():
    with ExportPool(step=False, pictures=True, workers=2) as pool:
        pids = list(pool.pids)
        assert len(pids) == 2 and os.getpid() not in pids
        jobs = [pool.submit(os.getpid) for _ in range(4)]
        ran = {pool.result(j) for j in jobs}
        assert ran <= set(pids) and os.getpid() not in ran
    assert not pool.pids and all(_gone(p) for p in pids)
    with pytest.raises(RuntimeError, match="closed"):
        pool.submit(os.getpid)


def test_without_workers_the_jobs_run_here():
    pool = ExportPool(step=True, pictures=True, workers=0)
    assert pool.pids == [] and pool.result(pool.submit(os.getpid, kind="step")) == os.getpid()
    with pytest.raises(RuntimeError, match="disk full"):  # raised as it was
        pool.result(pool.submit(_boom))
    pool.close()


@needs_fork
def test_a_job_that_raises_dies_or_overruns_is_told():
    with ExportPool(step=True, pictures=True, workers=2) as pool:
        with pytest.raises(HelperError, match="disk full") as e:
            pool.result(pool.submit(_boom))
        assert e.value.kind == "RuntimeError" and "_boom" in e.value.trace
        # a picture job whose worker dies is run here instead; a STEP job's caller is told
        assert pool.result(pool.submit(_die_unless, os.getpid())) == "here"
        with pytest.raises(HelperDied) as died:
            pool.result(pool.submit(_die_unless, os.getpid(), kind="step"))
        assert died.value.status == 3
    with ExportPool(step=True, pictures=False, workers=1) as pool:
        (pid,) = pool.pids
        t = time.monotonic()
        with pytest.raises(HelperTimeout):
            pool.result(pool.submit(time.sleep, 30.0, kind="step", timeout_s=0.5))
        assert time.monotonic() - t < 10.0 and _gone(pid)


@needs_fork
@pytest.mark.parametrize(("cores", "busy", "step", "n"), [
    (2, 0.0, True, 2), (2, 0.0, False, 2), (16, 12.0, True, 2),  # an idle core: the pictures get workers
    (2, 1.0, True, 1), (2, 3.0, False, 0),  # a busy machine: the STEP worker only
    (1, 0.0, True, 1), (1, 0.0, False, 0),  # one core
])
def test_the_workers_follow_the_idle_cores(monkeypatch, cores, busy, step, n):
    from gafd import export_pool

    assert export_pool.busy_cores() >= 0.0
    monkeypatch.setattr(export_pool.os, "sched_getaffinity", lambda pid: set(range(cores)))
    monkeypatch.setattr(export_pool, "busy_cores", lambda: busy)
    assert export_pool.default_workers(step) == n


def test_a_mesh_travels_as_arrays(design):
    m = design.fingers["left"].mesh
    back = mesh_from_portable(portable_mesh(m))
    assert (back.vertices == m.vertices).all() and (back.faces == m.faces).all()
    assert (back.face_normals == m.face_normals).all()


@needs_fork
def test_the_pool_writes_the_same_files_as_one_process(design, tmp_path):
    rep = design.report()
    step = step_available()
    one = write_design(tmp_path / "one", report=rep, report_md="# d\n", design=design, step=step)
    pool = ExportPool(step=step, pictures=True, workers=2)
    pids = list(pool.pids)
    two = write_design(tmp_path / "two", report=rep, report_md="# d\n", design=design, step=step, pool=pool)
    assert pids and all(_gone(p) for p in pids)  # write_design closed the pool
    a, b = _files(one), _files(two)
    assert a == b and {"contacts.png", "finger_left.png", "grasp_ball.png", "report.html", "scene.glb"} <= set(a)
    ra, rb = (json.loads((d / "report.json").read_text()) for d in (one, two))
    assert ra["files"] == rb["files"] and ra["pictures"] == rb["pictures"]
    assert ra["pictures"] == ["finger_left.png", "finger_right.png", "grasp_ball.png", "grasp_rack_gear.png", "contacts.png"]
    t = rb["exports"]["timing_s"]
    assert {"meshes", "pictures", "step_wait", "reports", "html", "total"} <= set(t)
    assert t["total"] >= t["pictures"] >= 0.0
    assert t["workers"] == 2 and ra["exports"]["timing_s"]["workers"] == (1 if step else 0)
    if step:
        assert "fingers.step" in rb["files"]
        for s1, s2 in zip(read_step_solids(one / "fingers.step"), read_step_solids(two / "fingers.step")):
            assert s1 == s2


@needs_fork
def test_a_picture_that_fails_in_a_worker_fails_the_export(design, tmp_path, monkeypatch):
    monkeypatch.setattr(gafd.render, "render_grasp_png", _boom)  # before the fork: the workers have it too
    pool = ExportPool(step=False, pictures=True, workers=2)
    pids = list(pool.pids)
    with pytest.raises(HelperError, match="disk full"):
        write_design(tmp_path / "d", report=design.report(), report_md="# d\n", design=design, pool=pool)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no temporary folder, no design
    assert all(_gone(p) for p in pids)


@needs_fork
@pytest.mark.slow
def test_gafd_design_on_two_workers_writes_every_output(tmp_path, monkeypatch, capfd):
    from gafd import export_pool
    from gafd.cli import main

    monkeypatch.setattr(export_pool, "default_workers", lambda step: 2)  # as on an idle machine with two cores
    out = tmp_path / "cs1"
    assert main(["design", "case_study_1", "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["exports"]["timing_s"]["workers"] == 2
    want = {"finger_left.stl", "finger_right.stl", "fingers.3mf", "scene.glb", "report.json", "report.md", "report.html",
            "finger_left.png", "finger_right.png", "grasp_ball.png", "grasp_rack_gear.png", "contacts.png"}
    want |= {"fingers.step"} if step_available() else set()
    assert set(rep["files"]) == want and {p.name for p in out.iterdir()} == want
    assert all((out / p).stat().st_size > 1000 for p in want)
    assert "designed case_study_1" in capfd.readouterr().out
