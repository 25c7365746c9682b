"""Failures whose first symptom comes from native code or the JSON parser still end in one line."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gafd.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("content", [b"\x00\xffjunk" * 300, b"ISO-10303-21;\nHEADER;\nbroken\n"])
def test_a_broken_step_file_is_one_line(tmp_path, content: bytes) -> None:
    pytest.importorskip("cascadio", reason="STEP needs the 'step' extra")
    f = tmp_path / "broken.step"
    f.write_bytes(content)
    p = _run("rank", str(f))
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1, p.stderr  # OpenCASCADE's own "Error: ..." line is not passed through
    assert "not a readable STEP file" in lines[0] and "converted.glb" not in lines[0]
    assert "Traceback" not in p.stderr + p.stdout


def test_a_report_nested_too_deeply_is_one_line(tmp_path) -> None:
    (tmp_path / "report.json").write_text("[" * 100_000 + "]" * 100_000)
    p = _run("validate", str(tmp_path))
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "nested too deeply" in p.stderr
