"""The command line's handling of user mistakes: one line on stderr and exit status 2, checked
before any work; output paths; option ranges; warnings folded into the error line."""

from __future__ import annotations

import json
import typing
import warnings
from pathlib import Path

import pytest
import trimesh

from gafd import cli
from gafd.cli import PART_UNITS, main
from gafd.errors import GafdError, WorkpieceError
from gafd.io import check_output_dir, check_output_file

PROC = Path("/proc")


def _err_line(capsys) -> str:
    """The one stderr line of a failed command (fails the test when there are more or none)."""
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{err}"
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def box_stl(tmp_path_factory) -> Path:
    """A 30 mm cube (STL, mm)."""
    p = tmp_path_factory.mktemp("parts") / "box.stl"
    trimesh.creation.box((30, 30, 30)).export(p)
    return p


@pytest.fixture(scope="module")
def tiny_stl(tmp_path_factory) -> Path:
    """A 0.03 mm cube: a 30 mm cube stored in metres."""
    p = tmp_path_factory.mktemp("parts") / "tiny.stl"
    trimesh.creation.box((0.03, 0.03, 0.03)).export(p)
    return p


def test_part_units_are_the_part_specs():
    from gafd.design_config import PartSpec

    assert set(PART_UNITS) == set(typing.get_args(PartSpec.model_fields["units"].annotation))


# ----------------------------------------------------------------------------- option parsing


@pytest.mark.parametrize("argv, says", [
    (["rank", "x.stl", "--points", "abc"], "invalid int value: 'abc'"),
    (["rank"], "required: part"),
    (["rank", "x.stl", "--colour", "red"], "unrecognized arguments: --colour"),
    (["design", "--units", "km"], "invalid choice: 'km'"),
    (["nope"], "invalid choice: 'nope'"),
    ([], "required: command"),
])
def test_parse_errors_are_one_line(argv, says, capsys):
    assert main(argv) == 2
    line = _err_line(capsys)
    assert says in line and line.startswith("gafd")


@pytest.mark.parametrize("argv, says", [
    (["rank", "{part}", "--points", "100000"], "--points must be from 10 to 5000, got 100000"),
    (["rank", "{part}", "--points", "9"], "--points must be from 10 to 5000, got 9"),
    (["rank", "{part}", "--top", "0"], "--top must be from 1 to 100, got 0"),
    (["rank", "{part}", "--top", "101"], "--top must be from 1 to 100"),
    (["rank", "{part}", "--seed", "-1"], "--seed must be from 0 to 4294967295, got -1"),
    (["rank", "{part}", "--seed", str(2**40)], "--seed must be from 0 to 4294967295"),
    (["rank", "{part}", "--pose", "-1"], "--pose must be at least 0, got -1"),
    (["design", "--part", "{part}", "--pose", "-2"], "--pose must be at least 0, got -2"),
    (["design", "--robustness", "-1"], "--robustness must be from 0 to 1000, got -1"),
    (["design", "--robustness", "1000000"], "--robustness must be from 0 to 1000"),
    (["validate", "{part}", "--robustness", "-5"], "--robustness must be from 0 to 1000, got -5"),
    (["train", "--timesteps", "0"], "--timesteps must be at least 1, got 0"),
    (["train", "--max-minutes", "0"], "--max-minutes must be more than 0, got 0"),
    (["train", "--max-minutes", "nan"], "--max-minutes must be a finite number"),
    (["train", "--max-minutes", "inf"], "--max-minutes must be a finite number"),
    (["train", "--seed", "-3"], "--seed must be from 0 to 4294967295, got -3"),
    (["compare", "--out", "{tmp}/c", "--episodes", "0"], "--episodes must be at least 1, got 0"),
    (["compare", "--out", "{tmp}/c", "--samples", "-1"], "--samples must be at least 1, got -1"),
    (["compare", "--out", "{tmp}/c", "--max-designs", "0"], "--max-designs must be at least 1"),
    (["compare", "--out", "{tmp}/c", "--save-designs", "-1"], "--save-designs must be at least 0"),
    (["compare", "--out", "{tmp}/c", "--jobs", "0"], "--jobs must be at least 1, got 0"),
    (["compare", "--out", "{tmp}/c", "--k", "1000"], "--k must be from 1 to 100, got 1000"),
    (["compare", "--out", "{tmp}/c", "--seed", "-1"], "--seed must be from 0 to 4294967295"),
])
def test_numbers_out_of_range_are_refused_before_any_work(argv, says, tmp_path, capsys):
    # the part does not exist: the range check must come first, or the error would be about the file
    argv = [a.format(part=tmp_path / "missing.stl", tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    line = _err_line(capsys)
    assert says in line, line
    assert not (tmp_path / "c").exists()


# ----------------------------------------------------------------------------- --part


@pytest.mark.parametrize("item, says", [
    (":mm", "--part ':mm': no file name"),
    ("", "--part '': no file name"),
    ("{box}:km", "unknown units 'km'; use one of mm, m, cm, inch"),
])
def test_bad_part_options_are_one_line(item, says, box_stl, tmp_path, capsys):
    assert main(["design", "--part", item.format(box=box_stl), "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert says in _err_line(capsys)
    assert not (tmp_path / "o").exists()


def test_pose_beyond_the_stable_poses_is_one_line(box_stl, tmp_path, capsys):
    assert main(["rank", str(box_stl), "--pose", "99"]) == 2
    assert "pose 99 out of range: the part has 6 stable poses (0..5)" in _err_line(capsys)


def test_config_and_part_together_refused(box_stl, capsys):
    assert main(["design", "case_study_1", "--part", str(box_stl)]) == 2
    assert "either a CONFIG or --part" in _err_line(capsys)


def test_a_config_name_that_is_not_a_folder_name_needs_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "evil.yaml"
    cfg.write_text("name: ../../escape\nparts:\n  - {name: b, shape: {kind: ball, params: {diameter: 30}}}\n")
    assert main(["design", str(cfg), "--quiet"]) == 2
    assert "'../../escape' is not a plain folder name" in _err_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.yaml"]


# ----------------------------------------------------------------------------- units warning


def test_units_warning_then_error_is_one_line_naming_the_flag(tiny_stl, tmp_path, capsys):
    assert main(["rank", str(tiny_stl)]) == 2
    line = _err_line(capsys)
    assert line.startswith("gafd rank: error: tiny: no surface above")
    assert "looks like it was stored in metres; pass --units m" in line and "units='m'" not in line
    assert main(["design", "--part", str(tiny_stl), "--quiet", "--out", str(tmp_path / "o")]) == 2
    line = _err_line(capsys)
    assert "pass --units m (or --part FILE:m)" in line and "units='m'" not in line


def test_library_units_warning_names_the_argument(tiny_stl):
    from gafd.workpiece import UnitsWarning, load_mesh

    with pytest.warns(UnitsWarning, match=r"stored in metres: pass units='m'") as rec:
        load_mesh(tiny_stl)
    assert rec[0].message.suggested == "m"


def test_warnings_of_a_command_that_succeeds_are_printed_after_it(monkeypatch, capsys):
    from gafd.workpiece import UnitsWarning

    def fake_rank(args):
        warnings.warn(UnitsWarning("p.stl: the part is only 0.5 mm across; it looks like it was stored in metres", "m"))
        warnings.warn(UnitsWarning("p.stl: the part is only 0.5 mm across; it looks like it was stored in metres", "m"))
        print("ranked")
        return 0

    monkeypatch.setattr(cli, "_cmd_rank", fake_rank)
    assert main(["rank", "p.stl"]) == 0
    out, err = capsys.readouterr()
    assert out == "ranked\n"
    assert err == "gafd: warning: p.stl: the part is only 0.5 mm across; it looks like it was stored in metres; pass --units m\n"


@pytest.mark.parametrize("exc, says", [
    (WorkpieceError("p.stl: broken\nover two lines"), "gafd rank: error: p.stl: broken over two lines"),
    (FileNotFoundError(2, "No such file or directory", "/x/y.stl"), "gafd rank: error: /x/y.stl: No such file or directory"),
    (PermissionError(13, "Permission denied", "/root/z"), "gafd rank: error: /root/z: Permission denied"),
])
def test_user_errors_become_one_line(exc, says, monkeypatch, capsys):
    def fake_rank(args):
        warnings.warn("a first warning")
        raise exc

    monkeypatch.setattr(cli, "_cmd_rank", fake_rank)
    assert main(["rank", "p.stl"]) == 2
    assert _err_line(capsys) == f"{says}; warning: a first warning"


def test_a_config_validation_error_is_one_line(monkeypatch, capsys):
    from gafd.design_config import GraspStage

    def fake_rank(args):
        GraspStage(n_points="many")

    monkeypatch.setattr(cli, "_cmd_rank", fake_rank)
    assert main(["rank", "p.stl"]) == 2
    assert "GraspStage: n_points: Input should be a valid integer" in _err_line(capsys)


def test_a_bug_still_shows_its_traceback(monkeypatch):
    def fake_rank(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(cli, "_cmd_rank", fake_rank)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        main(["rank", "p.stl"])


# ----------------------------------------------------------------------------- output paths


def test_check_output_dir_rules(tmp_path, monkeypatch):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(GafdError, match="exists and is a file"):
        check_output_dir(f)
    with pytest.raises(GafdError, match=r"afile is a file, not a folder"):
        check_output_dir(f / "sub" / "deeper")
    with pytest.raises(GafdError, match="--out is empty"):
        check_output_dir("")
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_text("keep")
    with pytest.raises(GafdError, match="not empty; pass --force"):
        check_output_dir(full)
    assert check_output_dir(full, force=True) == full.resolve()  # no marker: written into
    with pytest.raises(GafdError, match=r"no report\.json"):
        check_output_dir(full, force=True, marker="report.json")
    (full / "report.json").write_text("{}")
    assert check_output_dir(full, force=True, marker="report.json") == full.resolve()
    monkeypatch.chdir(full)
    for cwd_like in (".", str(tmp_path)):
        with pytest.raises(GafdError, match="current folder"):
            check_output_dir(cwd_like, force=True, marker="report.json")
    assert check_output_dir(tmp_path / "new" / "deeper") == (tmp_path / "new" / "deeper").resolve()
    assert not (tmp_path / "new").exists(), "the check must not create anything"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".gafd-probe")] == []


def test_check_output_file_rules(tmp_path):
    with pytest.raises(GafdError, match="is a folder"):
        check_output_file(tmp_path)
    f = tmp_path / "r.json"
    f.write_text("{}")
    with pytest.raises(GafdError, match="exists; pass --force"):
        check_output_file(f)
    assert check_output_file(f, force=True) == f.resolve()
    with pytest.raises(GafdError, match=r"r\.json is a file, not a folder"):
        check_output_file(f / "x.json")
    with pytest.raises(GafdError, match="--json is empty"):
        check_output_file(" ")


@pytest.mark.skipif(not (PROC / "self").is_dir(), reason="needs a Linux /proc")
def test_output_under_proc_cannot_be_created(tmp_path, capsys):
    with pytest.raises(GafdError, match="cannot write in /proc"):
        check_output_dir("/proc/gafd-out")
    assert main(["design", "--quiet", "--out", "/proc/gafd-out"]) == 2
    assert "cannot write in /proc" in _err_line(capsys)
    assert main(["rank", str(tmp_path / "missing.stl"), "--json", "/proc/r.json"]) == 2
    assert "cannot write in /proc" in _err_line(capsys)


@pytest.mark.parametrize("argv, says", [
    (["design", "--quiet", "--out", "{file}"], "exists and is a file, not a folder"),
    (["design", "--quiet", "--out", "{file}/sub"], "is a file, not a folder, so nothing can be written under it"),
    (["design", "--quiet", "--out", "{full}"], "exists and is not empty; pass --force"),
    (["design", "--quiet", "--force", "--out", "{full}"], "no report.json"),
    (["rank", "{missing}", "--json", "{tmp}"], "is a folder: give a file name"),
    (["rank", "{missing}", "--json", "{file}/r.json"], "is a file, not a folder"),
    (["rank", "{missing}", "--json", "{file}"], "exists; pass --force to overwrite it"),
    (["compare", "--policies", "baseline", "--out", "{file}"], "exists and is a file, not a folder"),
    (["compare", "--policies", "baseline", "--out", "{full}"], "exists and is not empty; pass --force"),
    (["train", "--out", "{file}/runs"], "is a file, not a folder"),
])
def test_bad_output_paths_are_refused_before_any_work(argv, says, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep")
    full = tmp_path / "full"
    full.mkdir()
    (full / "mine.txt").write_text("keep")
    argv = [a.format(file=f, full=full, tmp=tmp_path, missing=tmp_path / "missing.stl") for a in argv]
    assert main(argv) == 2
    assert says in _err_line(capsys)
    assert f.read_text() == "keep" and (full / "mine.txt").read_text() == "keep"
    assert sorted(p.name for p in full.iterdir()) == ["mine.txt"]


def test_rank_json_needs_force_to_overwrite(box_stl, tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["rank", str(box_stl), "--points", "40", "--top", "2", "--json", str(out)]
    assert main(argv) == 0
    first = json.loads(out.read_text())
    assert first["n_feasible"] > 0 and 1 <= len(first["grasps"]) <= 2
    capsys.readouterr()
    out.write_text("mine")
    assert main(argv) == 2
    assert "pass --force" in _err_line(capsys)
    assert out.read_text() == "mine"
    assert main(argv + ["--force"]) == 0
    again = json.loads(out.read_text())
    assert again.pop("timing_s") and first.pop("timing_s")
    assert again == first


def test_a_broken_command_plugin_is_one_warning_line_not_a_broken_cli(monkeypatch, capsys):
    import importlib.metadata as md

    eps = [md.EntryPoint(name="agents", value="agents.cli:add_commands", group="gafd.commands"),
           md.EntryPoint(name="broken", value="no_such_gafd_plugin_module:add", group="gafd.commands"),
           md.EntryPoint(name="raises", value="gafd.errors:GafdError.no_such_attribute", group="gafd.commands")]
    monkeypatch.setattr(md, "entry_points", lambda group=None, **kw: [e for e in eps if e.group == group])
    assert main(["design", "--help"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 2, err
    assert "plugin broken (no_such_gafd_plugin_module:add)" in err[0] and "ModuleNotFoundError" in err[0]
    assert "plugin raises" in err[1] and "AttributeError" in err[1]
    assert main(["train", "--help"]) == 0  # the working plugin's commands are still there
