"""Fuzz: the ``gafd`` command line on broken meshes, broken configs and bad output paths.

Every case ends in exit status 2 with exactly ONE line on stderr (never a traceback), or in exit
status 0 with a correct result, within a time limit. The generated cases (hypothesis) run
``gafd.cli.main`` in this process; a handful of fixed cases run the real command as a
subprocess (``sys.executable -m gafd.cli``).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gafd.cli import main
from gafd.config import CONFIG_DIR
from gafd.workpiece import MESH_FORMATS

#: wall-clock limit of one in-process case, s (each takes well under a second unloaded)
CASE_LIMIT_S = 30.0
#: wall-clock limit of one subprocess case, s (interpreter start and imports included)
SUBPROCESS_LIMIT_S = 90.0

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

#: the YuMi smart gripper's widest opening (min_opening_mm + stroke_mm), mm
YUMI_MAX_OPENING = 50.0


# ----------------------------------------------------------------------------- helpers


class CaseTimeout(BaseException):
    """A case ran past its limit (a BaseException, so no ``except Exception`` can swallow it)."""


@contextlib.contextmanager
def time_limit(seconds: float, what: str):
    """Interrupt the block after ``seconds`` (SIGALRM; no limit where there is none)."""
    if not hasattr(signal, "setitimer"):  # pragma: no cover - not on Linux
        yield
        return

    def _expired(signum, frame):
        raise CaseTimeout(f"{what} ran past {seconds} s")

    old = signal.signal(signal.SIGALRM, _expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_main(argv: list[str], limit: float = CASE_LIMIT_S) -> tuple[int, str, str, float]:
    """``gafd.cli.main(argv)`` with stdout and stderr captured: (status, stdout, stderr, seconds).
    A case that runs past ``limit`` fails the test (a hang must not hang the suite)."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), time_limit(limit, f"gafd {' '.join(argv)}"):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue(), time.perf_counter() - t0


def run_cli(argv: list[str], cwd: Path) -> tuple[int, str, str, float]:
    """The real command in a subprocess: (status, stdout, stderr, seconds)."""
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-m", "gafd.cli", *argv], capture_output=True, text=True, cwd=cwd,
                           timeout=SUBPROCESS_LIMIT_S, env={**os.environ, "OMP_NUM_THREADS": "1"})
    except subprocess.TimeoutExpired:  # pragma: no cover - the failure this guards against
        pytest.fail(f"gafd {' '.join(argv)} ran past {SUBPROCESS_LIMIT_S} s")
    return p.returncode, p.stdout, p.stderr, time.perf_counter() - t0


def assert_outcome(rc: int, out: str, err: str, seconds: float, limit: float = CASE_LIMIT_S) -> str | None:
    """Exit 2 with one ``gafd CMD: error: ...`` line on stderr (returned), or exit 0 (None)."""
    assert "Traceback" not in err, err
    assert seconds < limit, f"took {seconds:.1f} s (limit {limit} s)"
    if rc == 0:
        return None
    assert rc == 2, f"exit status {rc}\nstdout: {out[-2000:]}\nstderr: {err[-2000:]}"
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}:\n{err}"
    assert re.match(r"^gafd( \w+)?: error: \S", lines[0]), lines[0]
    return lines[0]


def assert_rank_result(out: str, json_path: Path, stem: str, top: int) -> None:
    """A ranking that exited 0 is a correct one: the printed summary and the JSON agree, the
    grasps are sorted by epsilon, at most ``top``, and every one fits the gripper's opening."""
    assert out.startswith(f"{stem}: "), out
    data = json.loads(json_path.read_text())
    assert data["part"] == stem and data["gripper"] == "yumi_smart_gripper"
    eps = [g["epsilon"] for g in data["grasps"]]
    assert len(eps) <= top and data["n_feasible"] >= len(eps)
    assert all(e > 0 for e in eps) and eps == sorted(eps, reverse=True)
    assert all(0 < g["opening_mm"] <= YUMI_MAX_OPENING + 1e-6 for g in data["grasps"])
    assert f"{len(eps)} ranked" in out.splitlines()[0]
    assert data["mass_kg"] > 0


def _rank_argv(part: Path, json_path: Path) -> list[str]:
    return ["rank", str(part), "--points", "12", "--top", "2", "--json", str(json_path)]


# ----------------------------------------------------------------------------- broken meshes


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box((30.0, 24.0, 20.0))


_MUTATIONS = st.one_of(
    st.tuples(st.just("scale"), st.sampled_from([1e-9, 1e-4, 1e-3, 0.02, 1.0, 1.0, 60.0, 1e3, 1e6, 1e15, 1e300])),
    st.tuples(st.just("translate"), st.sampled_from([1e3, 1e8, 1e16, 1e300])),
    st.tuples(st.just("drop_faces"), st.integers(1, 11)),
    st.tuples(st.just("keep_faces"), st.integers(0, 2)),
    st.tuples(st.just("duplicate_faces"), st.integers(1, 4)),
    st.tuples(st.just("flip_faces"), st.integers(1, 12)),
    st.tuples(st.just("bad_vertex"), st.sampled_from([np.nan, np.inf, -np.inf])),
    st.tuples(st.just("jitter"), st.sampled_from([0.5, 5.0, 50.0])),
    st.tuples(st.just("collapse"), st.sampled_from([0, 1, 2])),
)


def _mutate(mesh: trimesh.Trimesh, mutation: tuple, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    v, f = np.array(mesh.vertices, dtype=float), np.array(mesh.faces)
    kind, arg = mutation
    if kind == "scale":
        v = v * arg
    elif kind == "translate":
        v = v + arg
    elif kind == "drop_faces":
        f = np.delete(f, rng.choice(len(f), size=arg, replace=False), axis=0)
    elif kind == "keep_faces":
        f = f[:arg]
    elif kind == "duplicate_faces":
        f = np.vstack([f, f[rng.choice(len(f), size=arg, replace=False)]])
    elif kind == "flip_faces":
        sel = rng.choice(len(f), size=arg, replace=False)
        f[sel] = f[sel][:, ::-1]
    elif kind == "bad_vertex":
        v[rng.integers(len(v)), rng.integers(3)] = arg
    elif kind == "jitter":
        v = v + rng.normal(scale=arg, size=v.shape)
    elif kind == "collapse":  # a flat part: every vertex on one plane
        v[:, arg] = 0.0
    return v, f


def _write_mesh(path: Path, v: np.ndarray, f: np.ndarray, fmt: str) -> None:
    m = trimesh.Trimesh(v, f, process=False, validate=False)
    if fmt == "stl_ascii":
        path.write_text(trimesh.exchange.stl.export_stl_ascii(m))
    elif fmt == "obj":  # by hand: the exporter drops non-finite vertices silently
        path.write_text("".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in v)
                        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    else:
        data = m.export(file_type=fmt)
        path.write_bytes(data.encode() if isinstance(data, str) else data)


FORMATS = ["stl", "stl_ascii", "obj", "ply", "off", "glb", "3mf"]


@FUZZ
@given(mutation=_MUTATIONS, fmt=st.sampled_from(FORMATS), seed=st.integers(0, 2**16),
       misnamed=st.sampled_from([None, None, None, "stl", "obj", "ply", "glb", "3mf"]))
@example(mutation=("jitter", 50.0), fmt="stl", seed=0, misnamed=None)  # self-intersecting: the pose search looped forever
@example(mutation=("scale", 1e-9), fmt="stl", seed=0, misnamed=None)
@example(mutation=("translate", 1e300), fmt="obj", seed=0, misnamed=None)
@example(mutation=("scale", 1.0), fmt="obj", seed=0, misnamed="stl")  # OBJ text in a .stl file
def test_rank_on_a_broken_mesh_is_one_line_or_a_correct_ranking(mutation, fmt, seed, misnamed):
    rng = np.random.default_rng(seed)
    v, f = _mutate(_box(), mutation, rng)
    ext = misnamed or ("stl" if fmt.startswith("stl") else fmt)
    with tempfile.TemporaryDirectory() as d:
        part, js = Path(d) / f"part.{ext}", Path(d) / "rank.json"
        with np.errstate(all="ignore"):
            _write_mesh(part, v, f, fmt)
        rc, out, err, s = run_main(_rank_argv(part, js))
        line = assert_outcome(rc, out, err, s)
        if line is None:
            assert_rank_result(out, js, "part", top=2)
        else:
            assert "part" in line and not js.exists()
    if misnamed is None and (mutation in (("scale", 1.0), ("translate", 1e3)) or mutation[0] == "flip_faces"):
        assert rc == 0, err  # a sound box, wherever it is and however its faces are wound


_HEADERS = [b"", b"solid fuzz\n", b"ply\nformat ascii 1.0\nelement vertex 3\n", b"OFF\n99999999 99999999 0\n",
            b"glTF\x02\x00\x00\x00", b"PK\x03\x04", b"v 1 2 3\nv 1 2\nf 1 2 3 4\n", b"\x00" * 84, b"{\"asset\": {}}"]


@FUZZ
@given(head=st.sampled_from(_HEADERS), body=st.binary(max_size=2048),
       ext=st.sampled_from([*MESH_FORMATS, ".txt", ".yaml", ".STL", ""]))
def test_rank_on_junk_bytes_is_one_line(head, body, ext):
    with tempfile.TemporaryDirectory() as d:
        part = Path(d) / f"junk{ext}"
        part.write_bytes(head + body)
        rc, out, err, s = run_main(["rank", str(part), "--points", "12", "--top", "1"])
        line = assert_outcome(rc, out, err, s)
        assert line is not None and "junk" in line, (rc, out)


# ----------------------------------------------------------------------------- broken configs


def _design_base() -> dict:
    return {
        "name": "fuzz",
        "gripper": "yumi_smart_gripper",
        "finger_material": "pla_tpu_pad",
        "parts": [{"name": "ball", "shape": {"kind": "ball", "params": {"diameter": 30.0}}, "material": "abs", "pose": 0}],
        "grasp": {"n_points": 100, "top": 4, "seed": 0},
        "fingertip": {"res_mm": 0.5},
        "body": {"thickness_mm": 8.0},
    }


#: (key path, values that key must refuse): every one is invalid whatever else the config says
BAD_VALUES: dict[str, list] = {
    "name": ["", 5, [1], {"a": 1}, None],
    "parts": [[], "ball", 3, [{}], None],
    "parts.0.pose": [-1, "first", 1.5, [0]],
    "parts.0.units": ["km", 3, "MM"],
    "parts.0.file": ["ball.stl"],  # a part with both a file and a shape
    "parts.0.name": ["", 7],
    "grasp.n_points": [9, 5001, 10**9, -1, "many", 2.5, ".inf"],
    "grasp.top": [0, 101, "all"],
    "grasp.seed": [-1, 2**32, "s"],
    "grasp.max_facing_angle_deg": [0, 90, -5, "steep", float("nan")],
    "grasp.tolerance": [1, -0.1],
    "fingertip.res_mm": [0.05, 1.5, 0, "fine"],
    "fingertip.face_width_mm": [0, -1, float("inf")],
    "body.thickness_mm": [0, -3, "thick", float("inf")],
    "grasp_choice": [{"nope": 0}, "x", [1]],
    "order.left": [["nope"], ["ball", "ball"], "ball"],
}
_SECTIONS = ["", "parts.0", "parts.0.shape", "grasp", "fingertip", "body", "order"]


def _known_keys() -> set[str]:
    from gafd import design_config as dc

    models = (dc.DesignConfig, dc.PartSpec, dc.ShapeSpec, dc.GraspStage, dc.FingertipStage, dc.BodyStage, dc.OrderSpec)
    return {k for m in models for k in m.model_fields}


_KNOWN_KEYS = _known_keys()


def _set(d: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
    d[keys[-1]] = value


def _dump(data: dict) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


_SYNTAX_BREAKERS = ["key: [unclosed", "\tkey: 1", "a: b: c", "'unterminated", "  - : :", "{{", "}"]


@st.composite
def broken_design_config(draw) -> tuple[str, str]:
    """(YAML text of a design config with one defect, what the error must mention)."""
    data = _design_base()
    kind = draw(st.sampled_from(["bad_value", "unknown_key", "duplicate_key", "syntax"]))
    if kind == "bad_value":
        key = draw(st.sampled_from(sorted(BAD_VALUES)))
        _set(data, key, draw(st.sampled_from(BAD_VALUES[key])))
        return _dump(data), key.split(".")[-1] if key != "parts.0.file" else "exactly one of"
    if kind == "unknown_key":
        section = draw(st.sampled_from(_SECTIONS))
        key = draw(st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=3, max_size=8).filter(
            lambda k: k not in _KNOWN_KEYS))
        _set(data, f"{section}.{key}" if section else key, draw(st.integers(0, 9)))
        return _dump(data), "unknown key"
    lines = _dump(data).splitlines()
    if kind == "duplicate_key":
        entries = [i for i, line in enumerate(lines) if re.match(r"^\s*[a-z_]+: \S", line)]
        i = draw(st.sampled_from(entries))
        key = lines[i].strip().split(":")[0]
        lines.insert(i + 1, lines[i])
        return "\n".join(lines) + "\n", f"duplicate key '{key}' at line {i + 2} (first at line {i + 1})"
    at = draw(st.integers(0, len(lines)))
    lines.insert(at, draw(st.sampled_from(_SYNTAX_BREAKERS)))
    return "\n".join(lines) + "\n", "not valid YAML at line"


def test_the_unbroken_design_config_is_valid():
    """The base of the generated configs is sound, so each defect is what a case tests."""
    from gafd.design_config import DesignConfig

    assert DesignConfig.model_validate(yaml.safe_load(_dump(_design_base()))).parts[0].name == "ball"


@settings(FUZZ, max_examples=200)
@given(case=broken_design_config())
def test_design_on_a_broken_config_is_one_line_naming_the_file(case):
    text, says = case
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "job.yaml"
        cfg.write_text(text)
        rc, out, err, s = run_main(["design", str(cfg), "--quiet", "--out", str(Path(d) / "out")])
        line = assert_outcome(rc, out, err, s, limit=10.0)
        assert line is not None, f"a broken config was accepted:\n{text}"
        assert "job.yaml" in line and says in line, (line, text)
        assert not (Path(d) / "out").exists()


@FUZZ
@given(text=st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_design_on_arbitrary_text_is_one_line(text):
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "any.yaml"
        cfg.write_bytes(text.encode("utf-8", "surrogatepass"))
        rc, out, err, s = run_main(["design", str(cfg), "--quiet", "--out", str(Path(d) / "out")])
        line = assert_outcome(rc, out, err, s, limit=10.0)
        assert line is not None and "any.yaml" in line


GRIPPER_BAD: dict[str, list] = {
    "stroke_mm": [0, -1, "wide", None],
    "payload_kg": [0, "heavy"],
    "grip_force.min_N": [1000],  # above default_N and max_N
    "jaw.holes": [[], "four"],
    "jaw.face_width_mm": [0],
    "max_finger_length_mm": [-5, float("nan")],
}


@FUZZ
@given(key=st.sampled_from(sorted(GRIPPER_BAD)), pick=st.integers(0, 3), extra=st.booleans())
def test_rank_with_a_broken_gripper_file_is_one_line_naming_it(key, pick, extra):
    data = yaml.safe_load((CONFIG_DIR / "grippers" / "yumi_smart_gripper.yaml").read_text())
    values = GRIPPER_BAD[key]
    _set(data, key, values[pick % len(values)])
    if extra:
        data["colour"] = "red"
    with tempfile.TemporaryDirectory() as d:
        g = Path(d) / f"grip_{key}_{pick}_{extra}.yaml"  # a name per case: loaded grippers are cached by path
        g.write_text(_dump(data))
        rc, out, err, s = run_main(["rank", str(Path(d) / "missing.stl"), "--gripper", str(g)])
        line = assert_outcome(rc, out, err, s, limit=10.0)
        assert line is not None and g.name in line and key.split(".")[-1] in line, line


# ----------------------------------------------------------------------------- the real command


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz_cli")
    box = _box()
    box.export(d / "box.stl")
    (d / "empty.stl").write_bytes(b"")
    (d / "junk.stl").write_bytes(np.random.default_rng(0).bytes(3000))
    v, f = _mutate(box, ("bad_vertex", np.nan), np.random.default_rng(0))
    _write_mesh(d / "nan.obj", v, f, "obj")
    v, f = _mutate(box, ("drop_faces", 1), np.random.default_rng(0))
    _write_mesh(d / "open.stl", v, f, "stl")
    (d / "box.txt").write_bytes(box.export(file_type="stl"))
    tiny = box.copy()
    tiny.apply_scale(1e-3)
    tiny.export(d / "tiny.stl")
    (d / "syntax.yaml").write_text("name: x\nparts:\n  - {name: b, shape: {kind: ball\n")
    (d / "dup.yaml").write_text("name: x\nparts:\n  - {name: b, shape: {kind: ball}}\nname: y\n")
    (d / "afile").write_text("keep")
    return d


SUBPROCESS_CASES = {
    "empty mesh": (["rank", "empty.stl"], "empty.stl: empty file"),
    "binary junk": (["rank", "junk.stl"], "junk.stl"),
    "NaN vertex": (["rank", "nan.obj"], "nan.obj: 1 vertices have NaN or infinite coordinates"),
    "open mesh": (["rank", "open.stl"], "open (boundary) edges"),
    "wrong extension": (["rank", "box.txt"], "unsupported file type '.txt'"),
    "metres passed as mm": (["rank", "tiny.stl"], "pass --units m"),
    "points beyond the limit": (["rank", "box.stl", "--points", "100000"], "--points must be from 10 to 5000"),
    "json is a folder": (["rank", "box.stl", "--json", "."], "is a folder"),
    "YAML syntax error": (["design", "syntax.yaml", "--quiet", "--out", "o"], "syntax.yaml: not valid YAML at line 4"),
    "duplicate YAML key": (["design", "dup.yaml", "--quiet", "--out", "o"], "duplicate key 'name' at line 4 (first at line 1)"),
    "out under a file": (["design", "--quiet", "--out", "afile/out"], "afile is a file, not a folder"),
    "out under /proc": (["design", "--quiet", "--out", "/proc/gafd-out"], "cannot write in /proc"),
}


@pytest.mark.parametrize("case", list(SUBPROCESS_CASES))
def test_the_real_command_refuses_in_one_line(case, files):
    argv, says = SUBPROCESS_CASES[case]
    if "/proc/gafd-out" in argv and not Path("/proc/self").is_dir():
        pytest.skip("needs a Linux /proc")
    rc, out, err, s = run_cli(argv, files)
    line = assert_outcome(rc, out, err, s, limit=SUBPROCESS_LIMIT_S)
    assert line is not None and says in line, (rc, err)
    assert not (files / "o").exists() and (files / "afile").read_text() == "keep"


def test_the_real_command_ranks_a_sound_part(files, tmp_path):
    js = tmp_path / "r.json"
    rc, out, err, s = run_cli(_rank_argv(files / "box.stl", js), files)
    assert assert_outcome(rc, out, err, s, limit=SUBPROCESS_LIMIT_S) is None, err
    assert err == ""
    assert_rank_result(out, js, "box", top=2)
