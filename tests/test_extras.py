"""The design-only install: `gafd design` / `gafd rank` never import the RL stack (the `rl` extra),
and the agents' commands without it are one line that says what to install."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gafd.cli import main

REPO = Path(__file__).resolve().parents[1]
RL = ("torch", "stable_baselines3", "sb3_contrib", "tensorboard")

_PROBE = """
import json, sys
from gafd.cli import main
status = main(sys.argv[1:])
print(json.dumps({"status": status, "rl": sorted(m for m in sys.modules if m.split(".")[0] in %r)}))
""" % (RL,)


@pytest.mark.parametrize("what", [pytest.param("design", marks=pytest.mark.slow), "rank"])
def test_design_and_rank_never_import_the_rl_stack(what, tmp_path):
    import trimesh

    if what == "design":
        argv = ["design", "case_study_1", "--out", str(tmp_path / "d"), "--quiet"]
    else:
        part = tmp_path / "box.stl"
        trimesh.creation.box((30, 30, 30)).export(part)
        argv = ["rank", str(part), "--points", "60", "--top", "2", "--json", str(tmp_path / "r.json")]
    p = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, timeout=240, cwd=REPO)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["status"] == 0 and out["rl"] == [], out


@pytest.mark.parametrize("argv, names", [
    (["train", "--timesteps", "1"], "gafd train"),
    (["compare", "--policies", "baseline,ppo", "--tasks", "case_study_1", "--episodes", "1"], "gafd compare --policies ppo"),
    (["convert-checkpoint", "x.zip", "--trust-pickle"], "gafd convert-checkpoint"),
])
def test_agents_commands_without_the_rl_extra_say_what_to_install(argv, names, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)  # as if not installed: find_spec gives None
    if argv[0] == "compare":
        argv = [*argv, "--out", str(tmp_path / "c")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{names} needs the rl extra (torch" in err and "install gafd[rl]" in err, err
    assert not (tmp_path / "c").exists()
