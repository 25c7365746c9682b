"""Tests of gafd.export (atomic design folder) and gafd.render (pictures without a display)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

import gafd.render
from gafd.body import build_finger
from gafd.config import load_gripper, load_materials
from gafd.errors import GafdError
from gafd.export import write_design
from gafd.fingertip import build_fingertip, part_in_gripper_frame
from gafd.grasp_set import GraspSet

from conftest import ball_fingers
from gafd.render import decimate, render_finger_png, render_grasp_png

R = 20.0


def antipodal_grasp(center, half_width: float, axis=(1.0, 0.0, 0.0)) -> GraspSet:
    return GraspSet.antipodal(center, half_width, axis, epsilon=0.1)




@pytest.fixture(scope="module")
def design(ball, ball_grasp, ball_g):
    built = ball_fingers(ball, ball_grasp, ball_g, gripper="robotiq_2f_85")
    f = {"left": built[-1], "right": built[1]}
    fingers = {k: v.mesh for k, v in f.items()}
    small = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    scenes = {
        "ball": {"part": ball_g, "left": fingers["left"], "right": fingers["right"]},
        "small ball/odd name": {"part": small, "fingers": {"left": fingers["left"], "right": fingers["right"]}},
    }
    report = {"fingers": {k: v.to_dict() for k, v in f.items()}, "eps": np.float64(0.25), "nan": float("nan"),
              "arr": np.arange(3)}
    return {"fingers": fingers, "scenes": scenes, "report": report}


def write(design, out, **kw):
    return write_design(out, fingers=design["fingers"], scenes=design["scenes"], report=design["report"],
                        report_md="# Finger design\n\nTwo fingers.\n", **kw)


@pytest.fixture(scope="module")
def written(design, tmp_path_factory):
    out = tmp_path_factory.mktemp("designs") / "d1"
    return write(design, out)


def test_all_files_exist(written):
    rep = json.loads((written / "report.json").read_text())
    for name in ["finger_left.stl", "finger_right.stl", "fingers.3mf", "scene.glb", "report.json", "report.md"]:
        assert (written / name).is_file() and name in rep["files"]
    assert rep["pictures"] == ["finger_left.png", "finger_right.png", "grasp_ball.png", "grasp_small_ball_odd_name.png"]
    for p in rep["pictures"]:
        data = (written / p).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    md = (written / "report.md").read_text()
    assert md.startswith("# Finger design")
    for p in rep["pictures"]:
        assert f"]({p})" in md
    # no leftovers next to the folder
    assert [x.name for x in written.parent.iterdir()] == [written.name]


def test_stl_is_binary_and_watertight(written, design):
    for k in ("left", "right"):
        path = written / f"finger_{k}.stl"
        data = path.read_bytes()
        (n,) = struct.unpack("<I", data[80:84])
        assert n == len(design["fingers"][k].faces) and len(data) == 84 + 50 * n  # binary layout
        m = trimesh.load(path)
        assert m.is_watertight and m.is_volume
        assert m.volume == pytest.approx(design["fingers"][k].volume, rel=1e-4)  # float32 vertices


def test_3mf_has_two_bodies(written):
    s = trimesh.load(written / "fingers.3mf")
    assert isinstance(s, trimesh.Scene) and len(s.geometry) == 2
    assert all(g.is_volume for g in s.geometry.values())


def test_glb_scene_has_every_part_apart(written):
    s = trimesh.load(written / "scene.glb")
    names = set(s.graph.nodes_geometry)
    for p in ("ball", "small ball/odd name"):
        assert {f"{p}/part", f"{p}/finger_left", f"{p}/finger_right"} <= names
    spans = {}
    for node in s.graph.nodes_geometry:
        T, geom = s.graph[node]
        m = s.geometry[geom].copy()
        m.apply_transform(T)
        part = node.rsplit("/", 1)[0]
        lo, hi = spans.get(part, (np.inf, -np.inf))
        spans[part] = (min(lo, m.bounds[0, 1]), max(hi, m.bounds[1, 1]))
    (a_lo, a_hi), (b_lo, b_hi) = spans["ball"], spans["small ball/odd name"]
    assert a_hi < b_lo or b_hi < a_lo  # the arrangements do not overlap along y
    rep = json.loads((written / "report.json").read_text())
    assert set(rep["scene_offsets_mm"]) == {"ball", "small ball/odd name"}


def test_report_json_is_strict(written):
    text = (written / "report.json").read_text()
    rep = json.loads(text)
    assert "NaN" not in text and rep["nan"] is None
    assert rep["eps"] == 0.25 and rep["arr"] == [0, 1, 2]
    assert rep["fingers"]["left"]["guideline"]["jaw"] == "left"


def test_existing_folder_needs_force(design, tmp_path):
    out = tmp_path / "d"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(GafdError, match="--force"):
        write(design, out, pictures=False)
    assert (out / "old.txt").read_text() == "old"
    write(design, out, pictures=False, force=True)
    assert not (out / "old.txt").exists() and (out / "finger_left.stl").is_file()
    assert json.loads((out / "report.json").read_text())["pictures"] == []
    assert not list(out.glob("*.png"))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d"]


def test_empty_folder_is_fine(design, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert write(design, out, pictures=False) == out
    assert (out / "report.md").is_file()


def test_failure_leaves_old_folder_and_no_temp(design, tmp_path, monkeypatch):
    out = tmp_path / "d"
    out.mkdir()
    (out / "old.txt").write_text("old")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(gafd.render, "render_grasp_png", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write(design, out, force=True)
    assert sorted(x.name for x in out.iterdir()) == ["old.txt"]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d"]  # no temp folder behind
    # a fresh folder is not created either
    with pytest.raises(RuntimeError):
        write(design, tmp_path / "new")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["d"]


def test_bad_inputs(design, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(GafdError, match="not a folder"):
        write(design, f, pictures=False)
    with pytest.raises(GafdError, match="right"):
        write_design(tmp_path / "x", fingers={"left": design["fingers"]["left"]}, scenes={}, report={}, report_md="")
    with pytest.raises(GafdError, match="part"):
        write_design(tmp_path / "y", fingers=design["fingers"], scenes={"p": {"left": 1, "right": 2}}, report={},
                     report_md="", pictures=False)
    assert not (tmp_path / "y").exists()


def test_pictures_are_quick_and_need_no_display(design, tmp_path, monkeypatch):
    import time

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setenv("MPLBACKEND", "TkAgg")  # ignored: the Agg canvas is used directly
    m = design["fingers"]["left"]
    t = time.perf_counter()
    render_finger_png(m, tmp_path / "f.png", "left")
    render_grasp_png(design["fingers"], design["scenes"]["ball"]["part"], tmp_path / "g.png", "ball")
    assert time.perf_counter() - t < 6.0  # ~0.3-0.7 s each on the reference machine
    assert (tmp_path / "f.png").stat().st_size > 5000 and (tmp_path / "g.png").stat().st_size > 5000
    d = decimate(m, 2000)
    assert len(d.faces) <= 2000 and len(d.faces) > 100


def test_design_object_and_refused_design(design, tmp_path):
    """A pipeline-like object (fingers with .mesh, parts, placed(name)); and one with no fingers."""

    class _F:
        def __init__(self, mesh):
            self.mesh = mesh

    class _Design:
        def __init__(self, fingers):
            self.fingers = fingers
            self.parts = {"ball": None}

        def placed(self, name):
            e = design["scenes"][name]
            return {"part": e["part"], "finger_left": e["left"], "finger_right": e["right"]}

    ok = _Design({k: _F(m) for k, m in design["fingers"].items()})
    out = write_design(tmp_path / "a", design=ok, report={"x": 1}, report_md="# a", pictures=False)
    assert trimesh.load(out / "finger_right.stl").is_volume
    assert set(trimesh.load(out / "scene.glb").graph.nodes_geometry) >= {"ball/part", "ball/finger_left"}
    refused = write_design(tmp_path / "b", design=_Design({}), report={"feasible": False}, report_md="# none")
    assert sorted(x.name for x in refused.iterdir()) == ["report.json", "report.md"]
    assert json.loads((refused / "report.json").read_text())["pictures"] == []
    with pytest.raises(GafdError, match="not both"):
        write_design(tmp_path / "c", design=ok, fingers=design["fingers"], report={}, report_md="")


# ------------------------------------------------------------------------------ one finger missing
@pytest.mark.parametrize("built", [("left", "right"), ("left",), ("right",), ()], ids=["both", "left", "right", "none"])
def test_any_set_of_built_fingers_is_exported_and_the_rest_reported(design, tmp_path, built):
    missing = {k: f"the {k} body clashes (test)" for k in ("left", "right") if k not in built}
    fingers = {k: design["fingers"][k] for k in built}
    scenes = {"ball": {"part": design["scenes"]["ball"]["part"], **fingers}} if built else {}
    out = write_design(tmp_path / "d", fingers=fingers, scenes=scenes, report={"feasible": not missing},
                       report_md="# d\n", pictures=True, missing=missing)
    names = {x.name for x in out.iterdir()}
    for k in ("left", "right"):
        assert (f"finger_{k}.stl" in names) == (k in built)
        assert (f"finger_{k}.png" in names) == (k in built)
    rep = json.loads((out / "report.json").read_text())
    assert rep.get("missing_fingers", {}) == missing
    md = (out / "report.md").read_text()
    for k, why in missing.items():
        assert f"**{k}** finger (finger_{k}.stl) not built: {why}" in md
    assert ("## Missing fingers" in md) == bool(missing)
    if built:
        assert len(trimesh.load(out / "fingers.3mf").geometry) == len(built)
        nodes = set(trimesh.load(out / "scene.glb").graph.nodes_geometry)
        assert nodes == {"ball/part"} | {f"ball/finger_{k}" for k in built}
        assert "grasp_ball.png" in names
    else:
        assert names == {"report.json", "report.md"}


def test_a_missing_finger_needs_a_reason(design, tmp_path):
    with pytest.raises(GafdError, match="missing"):
        write_design(tmp_path / "x", fingers={"left": design["fingers"]["left"]}, scenes={}, report={}, report_md="")
    with pytest.raises(GafdError, match="also said missing"):
        write_design(tmp_path / "y", fingers=design["fingers"], scenes={}, report={}, report_md="", missing={"left": "no"})
    with pytest.raises(GafdError, match="unknown finger"):
        write_design(tmp_path / "z", fingers={"left": design["fingers"]["left"]}, scenes={}, report={}, report_md="",
                     missing={"middle": "no"})
    assert sorted(x.name for x in tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------ finalize
def test_a_failing_finalize_commits_nothing(design, tmp_path):
    seen = []

    def fail(folder):
        seen.append(sorted(x.name for x in folder.iterdir()))
        (folder / "sim_ball").mkdir()  # what a pick test would add, then it fails
        raise GafdError("the pick test failed")

    with pytest.raises(GafdError, match="pick test"):
        write(design, tmp_path / "new", pictures=False, finalize=fail)
    assert "report.json" in seen[0] and "finger_left.stl" in seen[0]  # called on the complete folder
    assert sorted(x.name for x in tmp_path.iterdir()) == []
    old = tmp_path / "old"
    old.mkdir()
    (old / "keep.txt").write_text("mine")
    with pytest.raises(GafdError):
        write(design, old, pictures=False, force=True, finalize=fail)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["old"]
    assert sorted(x.name for x in old.iterdir()) == ["keep.txt"]

    def add(folder):
        (folder / "extra.txt").write_text("from finalize")

    write(design, old, pictures=False, force=True, finalize=add)
    assert (old / "extra.txt").read_text() == "from finalize" and not (old / "keep.txt").exists()


# ------------------------------------------------------------------------------ stale temporary folders
def _dead_pid() -> int:
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _our_temp_name(design, tmp_path) -> str:
    """The name write_design gives its temporary folder in this process (seen from finalize)."""
    names = []
    write(design, tmp_path / "probe", pictures=False, finalize=lambda folder: names.append(folder.name))
    import shutil

    shutil.rmtree(tmp_path / "probe")
    return names[0]


def test_temporary_folder_names_carry_host_and_pid(design, tmp_path):
    import os
    import re

    name = _our_temp_name(design, tmp_path)
    m = re.fullmatch(r"\.probe\.tmp-([0-9a-f]{6})-([0-9]+)-([0-9a-f]{8})", name)
    assert m and int(m[2]) == os.getpid(), name


def test_stale_temporary_folders_are_removed_and_live_ones_kept(design, tmp_path):
    import os
    import time

    import gafd.export as ex

    host = _our_temp_name(design, tmp_path).split("-")[1]
    other = "000000" if host != "000000" else "111111"
    dead, me, parent_pid = _dead_pid(), os.getpid(), os.getppid()
    old_t = time.time() - 2 * ex.STALE_TEMP_AGE_S
    layout = {  # name -> (mtime or None, removed?)
        f".d.tmp-{host}-{dead}-0123abcd": (None, True),           # killed export on this host
        f".other.tmp-{host}-{dead}-0123abcd": (None, True),       # of another design in the same parent
        f".d.tmp-{host}-{me}-89abcdef": (old_t, False),           # this process: never
        f".d.tmp-{host}-{parent_pid}-89abcdef": (old_t, False),   # a live process: never, however old
        ".d.tmp-0123abcd": (old_t, True),                          # older naming, untouched for long
        ".d.tmp-456789ab": (None, False),                          # older naming, fresh
        f".d.tmp-{other}-{dead}-0123abcd": (None, False),          # another host, fresh
        f".e.tmp-{other}-{dead}-0123abcd": (old_t, True),          # another host, untouched for long
        f".keep.old-{host}-{dead}-0123abcd": (None, True),         # moved-aside old design, replacement exists
        ".d.tmp-nothex!!": (old_t, False),                         # not our pattern
        ".d.tmpx-0123abcd": (old_t, False),
        "d.tmp-0123abcd": (old_t, False),                          # not hidden: not ours
    }
    for name, (mtime, _) in layout.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "finger_left.stl").write_bytes(b"x")
        if mtime is not None:
            os.utime(tmp_path / name, (mtime, mtime))
    (tmp_path / "keep").mkdir()
    file_like = tmp_path / f".f.tmp-{host}-{dead}-0123abcd"
    file_like.write_text("a file, not a folder of ours")
    write(design, tmp_path / "d", pictures=False)
    left = {x.name for x in tmp_path.iterdir()}
    for name, (_, removed) in layout.items():
        assert (name not in left) == removed, name
    assert {"d", "keep", file_like.name} <= left


def test_a_moved_aside_design_without_replacement_is_kept_with_a_warning(design, tmp_path):
    host = _our_temp_name(design, tmp_path).split("-")[1]
    aside = tmp_path / f".mine.old-{host}-{_dead_pid()}-0123abcd"
    aside.mkdir()
    (aside / "report.json").write_text("{}")
    with pytest.warns(UserWarning, match="rename it back"):
        write(design, tmp_path / "d", pictures=False)
    assert (aside / "report.json").is_file()


def test_a_killed_export_leaves_a_temp_folder_that_the_next_export_removes(design, tmp_path):
    import os
    import signal
    import subprocess
    import sys

    script = (
        "import sys, time, trimesh\n"
        "from gafd.export import write_design\n"
        "f = {k: trimesh.creation.box(extents=[5, 20, 30]) for k in ('left', 'right')}\n"
        "write_design(sys.argv[1], fingers=f, scenes={}, report={}, report_md='# x', pictures=False,\n"
        "             finalize=lambda tmp: (print('ready', flush=True), time.sleep(120)))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(gafd.render.__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "killed")], stdout=subprocess.PIPE, env=env, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    temps = [x for x in tmp_path.iterdir() if x.name.startswith(".killed.tmp-")]
    assert len(temps) == 1 and (temps[0] / "report.json").is_file()
    assert f"-{proc.pid}-" in temps[0].name  # the owner's pid is in the name
    assert not (tmp_path / "killed").exists()
    write(design, tmp_path / "next", pictures=False)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["next"]


def test_atomic_writes_get_the_users_normal_file_mode(tmp_path):
    """mkstemp creates 0600 files; what GAFD publishes must be readable like any file the user writes."""
    import os

    from gafd.io import write_bytes_atomic, write_json_atomic

    old = os.umask(0o022)
    try:
        a = write_json_atomic(tmp_path / "r.json", {"x": 1})
        b = write_bytes_atomic(tmp_path / "b.bin", b"x")
        assert (a.stat().st_mode & 0o777) == 0o644
        assert (b.stat().st_mode & 0o777) == 0o644
        os.umask(0o027)
        c = write_json_atomic(tmp_path / "c.json", {"x": 1})
        assert (c.stat().st_mode & 0o777) == 0o640
    finally:
        os.umask(old)
