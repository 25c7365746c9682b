#!/usr/bin/env python3
"""Reliability harness of issue #11: bad inputs and faults against the ``gafd`` CLI, classified.

Every case runs ``gafd`` as a user would (``sys.executable -m gafd.cli ...`` in a subprocess, in
its own working folder, with a wall-clock limit) or, for the environment and the policy loaders,
a short Python program in a subprocess. Each case declares what a correct tool does:

* ``error``: exit status 2 and exactly one non-empty line on stderr (a user mistake);
* ``ok``: exit status 0 and a checker on the output (files, report.json, --json) passes;
* ``either``: one of the two (e.g. "repair and go on, or refuse with one line");
* ``usage``: exit status 2 from the argument parser (usage text allowed).

and the result is classified as one of

    ok, traceback, hang, wrong_exit, silent_wrong, code_executed

(``code_executed``: a marker file that a crafted input would create exists afterwards;
``hang``: no answer after 60 s of CPU time (``--timeout``; a few slow cases allow more) or
three times that of wall time; ``traceback``: a Python traceback on stderr or a
death by signal; ``wrong_exit``: another exit status than the expected one, or exit 2 with more
or fewer than one stderr line; ``silent_wrong``: exit 0 where an error was due, or a checker that
fails: a wrong mass, a different ranking, a file left behind). A case whose fault cannot be
built here (no ``../shared``, running as root for a read-only folder) is ``n/a``, never counted.

Generated inputs live in a temporary folder (never the repository). Usage::

    PYTHONPATH=. python bench/reliability.py [--jobs 2] [--only CLASS[,CLASS]] [--json FILE]
                                           [--timeout 60] [--list] [--keep] [-v]

``--only`` takes class names or prefixes (``--only 5`` runs every ``5-*`` class). The whole run
takes about 10 minutes of one core. Only the standard library, numpy and trimesh are imported
here; the package under test is only ever run in subprocesses.
"""

from __future__ import annotations

import argparse
import base64
import importlib.util
import json
import os
import pickle
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

STATUSES = ("ok", "traceback", "hang", "wrong_exit", "silent_wrong", "code_executed")
NA = "n/a"

#: class -> (issue item, what it covers)
CLASSES: dict[str, str] = {
    "1-checkpoint": "item 1: a crafted policy checkpoint must not run code (gafd compare --checkpoint, make_policy)",
    "2-out-json-paths": "item 2: --out a file / under a file / under /proc; --json a folder / under a file",
    "2-part-pose-args": "item 2: --part :mm, an empty --part, --pose -1",
    "2-yaml-syntax": "item 2: YAML syntax errors in design configs and gripper files: one line",
    "2-yaml-duplicates": "item 2: duplicate YAML keys refused; shipped configs free of them",
    "2-units-message": "item 2: units warning followed by an error is one line naming --units",
    "2-env-input": "item 2: env reset(task_index='a'), step(inf) and other out-of-space actions",
    "2-other-values": "not listed in the issue, same rule: other bad option and shape values",
    "3-cache": "item 3: damaged or unusable decomposition cache (GAFD_CACHE) recovers",
    "3-validate-report": "item 3: gafd validate on a folder with a broken report.json",
    "3-design-validate": "item 3: gafd design --validate never leaves a folder while exiting non-zero",
    "3-export-tmp": "item 3: hidden temporary folders of a killed export are removed by the next export",
    "4-hang": "item 4: a >1M-face mesh, rank --points 100000, long steps bounded",
    "5-overlap-mass": "item 5: overlapping bodies in one file: mass of the union (or refused)",
    "5-disjoint": "item 5: disjoint bodies in one file are refused",
    "5-formats": "item 5: the same part as STL/OBJ/3MF/GLB ranks the same",
    "5-payload": "item 5: a part over the payload is feasible: false (exit 0), not an error",
    "6-unbuilt-finger": "item 6: a legal design whose right finger cannot be built (KeyError 'right')",
    "7-check-env": "item 7: check_env with default arguments; a masked action is accepted by default",
    "ok-mesh-files": "listed as fine: missing/empty/NaN/non-mesh/zero-volume/garbage mesh files",
    "ok-config-names": "listed as fine: unknown keys, materials, grippers, bad config values",
    "ok-output-folders": "listed as fine: existing output folders, --force, concurrent --force, kill -9",
    "ok-usage": "argument-parser mistakes: exit 2 (usage text allowed), never a traceback",
}

ALUMINIUM_KG_MM3 = 2700e-9  # configs/materials.yaml, aluminium (the default part material)
STEEL_KG_MM3 = 7850e-9
TRACEBACK = "Traceback (most recent call last)"


# ----------------------------------------------------------------------------- results


@dataclass
class Run:
    """One subprocess: its command, exit status, output and time."""

    argv: list[str]
    rc: int | None
    out: str
    err: str
    wall_s: float
    timed_out: bool = False
    killed: bool = False
    cpu_s: float = 0.0  # CPU seconds seen while it ran (sampled; 0 where /proc is absent)

    @property
    def err_lines(self) -> list[str]:
        return [ln for ln in self.err.splitlines() if ln.strip()]

    @property
    def traceback(self) -> bool:
        return TRACEBACK in self.err or (self.rc is not None and self.rc < 0)


@dataclass
class Result:
    id: str
    cls: str
    expect: str
    status: str
    detail: str = ""
    note: str = ""
    wall_s: float = 0.0
    cpu_s: float = 0.0
    rc: int | None = None
    command: str = ""
    stderr_tail: str = ""

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class NotConstructed(Exception):
    """The case's fault cannot be built on this machine (the reason is the message)."""


@dataclass
class Ctx:
    """What a case's prep and check see: its folder, the harness, and its runs."""

    h: "Harness"
    dir: Path
    runs: list[Run] = field(default_factory=list)
    note: str = ""
    vars: dict = field(default_factory=dict)

    @property
    def run(self) -> Run:
        return self.runs[-1]

    def path(self, rel: str) -> Path:
        return self.dir / rel


@dataclass
class Case:
    """One bad input or fault and what a correct tool does with it.

    ``runs``: gafd argument lists (placeholders ``{dir}`` the case folder, ``{in}`` the shared
    inputs folder, ``{py}`` the Python under test, plus ``ctx.vars``). ``py``: a Python program
    instead (see :data:`PRELUDE`); it prints one ``CASE {json}`` line per sub-case of ``subs``
    (sub id -> "error" or "ok"), each becoming a result of its own.
    """

    id: str
    cls: str
    expect: str
    runs: list[list[str]] = field(default_factory=list)
    py: str | None = None
    subs: dict[str, str] = field(default_factory=dict)
    prep: Callable[[Ctx], None] | None = None
    check: Callable[[Ctx], str | None] | None = None
    env: dict[str, str] = field(default_factory=dict)
    timeout: float | None = None
    mode: str = "seq"  # seq | parallel | kill (the first run is SIGKILLed during its export)
    marker: bool = False  # a crafted input would create {dir}/PWNED
    note: str = ""


# ----------------------------------------------------------------------------- meshes


def box(size, at=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=size)
    m.apply_translation(at)
    return m


def prism(profile_xz, tris, depth: float) -> trimesh.Trimesh:
    """A prism: polygon ``profile_xz`` (x, z; counter-clockwise) triangulated by ``tris``,
    extruded along y over [0, depth], mm."""
    p = np.asarray(profile_xz, float)
    n = len(p)
    v = np.concatenate([np.c_[p[:, 0], np.zeros(n), p[:, 1]], np.c_[p[:, 0], np.full(n, depth), p[:, 1]]])
    faces = [[a, b, c] for a, b, c in tris] + [[a + n, c + n, b + n] for a, b, c in tris]
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j + n, j], [i, i + n, j + n]]
    m = trimesh.Trimesh(v, np.asarray(faces), process=True)
    m.fix_normals()
    assert m.is_volume, "prism is not a closed volume"
    return m


def tower(height: float, depth: float, wall: float) -> trimesh.Trimesh:
    """An L-shaped part: a 40 mm x 15 mm foot and a ``wall`` mm thick tower ``height`` mm tall on
    its +x end, ``depth`` mm deep (its right finger cannot be built in pose 2, see item 6)."""
    xw = 40.0 - wall
    prof = [(0, 0), (40, 0), (40, height), (xw, height), (xw, 15), (0, 15)]
    return prism(prof, [(4, 5, 0), (4, 0, 1), (4, 1, 2), (4, 2, 3)], depth)


def stl_bytes(m: trimesh.Trimesh) -> bytes:
    return m.export(file_type="stl")


def big_sphere_stl(path: Path, subdivisions: int = 8, radius: float = 20.0) -> int:
    """A binary STL of an icosphere (20 * 4**subdivisions faces) written with numpy; face count."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    tri = m.triangles.astype(np.float32)
    nrm = m.face_normals.astype(np.float32)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"], rec["v"] = nrm, tri
    with open(path, "wb") as f:
        f.write(b"gafd reliability: big icosphere".ljust(80, b" "))
        f.write(np.uint32(len(tri)).tobytes())
        f.write(rec.tobytes())
    return len(tri)


def obj_text(meshes: list[trimesh.Trimesh], names: list[str]) -> str:
    lines, off = [], 0
    for m, nm in zip(meshes, names):
        lines.append(f"o {nm}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in m.vertices]
        lines += [f"f {a + 1 + off} {b + 1 + off} {c + 1 + off}" for a, b, c in m.faces]
        off += len(m.vertices)
    return "\n".join(lines) + "\n"


def _pickle_payload(marker: Path) -> bytes:
    """A pickle that, when loaded, creates ``marker`` (it references builtins.exec only)."""
    code = f"import pathlib; pathlib.Path({str(marker)!r}).write_text('code ran from a checkpoint')"

    class _Payload:
        def __reduce__(self):
            return (exec, (code,))

    return pickle.dumps(_Payload(), protocol=2)


def evil_sb3_zip(path: Path, marker: Path, base: Path | None = None, entry: str = "policy_class") -> None:
    """An SB3-format checkpoint whose ``data`` entry ``entry`` is a cloudpickle payload.

    With ``base`` (the shipped ppo_gafd.zip) that file is copied and only the entry replaced;
    otherwise a minimal zip with the entries SB3 reads first is written from scratch.
    """
    ser = {":type:": "<class 'abc.ABCMeta'>", ":serialized:": base64.b64encode(_pickle_payload(marker)).decode()}
    if base is not None and base.is_file():
        with zipfile.ZipFile(base) as zin:
            members = {n: zin.read(n) for n in zin.namelist()}
        data = json.loads(members["data"])
        data[entry] = ser
        members["data"] = json.dumps(data, indent=4).encode()
    else:
        data = {entry: ser, "n_envs": 1, "num_timesteps": 0}
        members = {"data": json.dumps(data, indent=4).encode(), "_stable_baselines3_version": b"2.9.2",
                   "system_info.txt": b"- Python: 3.11\n"}
    with zipfile.ZipFile(path, "w") as z:
        for n, b in members.items():
            z.writestr(n, b)


def evil_torch_file(path: Path, marker: Path) -> None:
    """A file in torch.save's zip layout whose data.pkl is a payload (refused by
    ``torch.load(weights_only=True)``, run by a plain ``torch.load``)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", _pickle_payload(marker))
        z.writestr("archive/byteorder", b"little")
        z.writestr("archive/version", b"3\n")
        z.writestr("archive/.data/serialization_id", b"0")


# ----------------------------------------------------------------------------- damage


def damage_truncate(p: Path) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: max(1, len(b) // 2)])


def damage_crc(p: Path) -> None:
    """Flip one byte inside the stored data of the zip's largest member (a bad CRC on read)."""
    with zipfile.ZipFile(p) as z:
        info = max(z.infolist(), key=lambda i: i.compress_size)
    b = bytearray(p.read_bytes())
    name_len = int.from_bytes(b[info.header_offset + 26: info.header_offset + 28], "little")
    extra_len = int.from_bytes(b[info.header_offset + 28: info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len
    i = start + info.compress_size // 2
    b[i] ^= 0xFF
    p.write_bytes(bytes(b))


def zip_ok(p: Path) -> bool:
    try:
        with zipfile.ZipFile(p) as z:
            return z.testzip() is None
    except (zipfile.BadZipFile, OSError):
        return False


# ----------------------------------------------------------------------------- checks


def read_json(p: Path):
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as e:
        return e


def close(a: float, b: float, rtol: float) -> bool:
    return abs(a - b) <= rtol * max(abs(b), 1e-12)


def check_rank_json(name: str = "rank.json", feasible: bool | None = True, mass_kg: float | None = None,
                    rtol: float = 0.005, reason: str | None = None):
    """Checker of ``gafd rank --json {dir}/<name>`` output."""

    def check(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0:
            return None
        d = read_json(ctx.path(name))
        if not isinstance(d, dict):
            return f"--json file unreadable: {d}"
        nf = d.get("n_feasible")
        if feasible is True and not (isinstance(nf, int) and nf > 0 and d.get("grasps")):
            return f"no feasible grasp set (n_feasible {nf})"
        if feasible is False and nf != 0:
            return f"n_feasible {nf}, expected 0"
        if reason is not None:
            text = json.dumps(d.get("reasons", "")).lower()
            if reason not in text:
                return f"no reason mentions {reason!r}: {text[:200]}"
        if mass_kg is not None:
            m = d.get("mass_kg")
            if not isinstance(m, (int, float)) or not close(m, mass_kg, rtol):
                return f"mass_kg {m}, expected {mass_kg:.5f} (within {rtol:.1%})"
        return None

    return check


def check_report(out: str = "out", feasible: bool | None = True, mass_kg: float | None = None, rtol: float = 0.005,
                 reason: str | None = None, files: tuple[str, ...] = ("report.json", "report.md"), sim: bool = False):
    """Checker of a design folder ``{dir}/<out>``."""

    def check(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0:
            return None
        d = ctx.path(out)
        missing = [f for f in files if not (d / f).is_file()]
        if missing:
            return f"design folder lacks {missing}"
        rep = read_json(d / "report.json")
        if not isinstance(rep, dict):
            return f"report.json unreadable: {rep}"
        if feasible is not None and rep.get("feasible") is not feasible:
            return f"feasible is {rep.get('feasible')}, expected {feasible}; reasons {rep.get('reasons')}"
        if feasible is True:
            for f in ("finger_left.stl", "finger_right.stl", "fingers.3mf"):
                if not (d / f).is_file():
                    return f"feasible design without {f}"
        if reason is not None and reason not in json.dumps(rep.get("reasons", "")).lower():
            return f"no reason mentions {reason!r}: {rep.get('reasons')}"
        if mass_kg is not None:
            m = (rep.get("parts") or [{}])[0].get("mass_kg")
            if not isinstance(m, (int, float)) or not close(m, mass_kg, rtol):
                return f"report mass_kg {m}, expected {mass_kg:.5f} (within {rtol:.1%})"
        if sim:
            no = [p.get("name") for p in rep.get("parts", []) if "sim" not in p]
            if no:
                return f"parts without a sim block: {no}"
        hidden = [p.name for p in d.parent.iterdir() if p.name.startswith(f".{d.name}.")]
        if hidden:
            return f"hidden temporary folders left beside the design: {hidden}"
        return None

    return check


def check_absent(rel: str):
    """When the run failed, ``{dir}/<rel>`` must not exist (nothing half-done left)."""

    def check(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0 and ctx.path(rel).exists():
            return f"exit {ctx.run.rc} but {rel} was written"
        return None

    return check


def all_of(*checks):
    def check(ctx: Ctx) -> str | None:
        for c in checks:
            why = c(ctx)
            if why:
                return why
        return None

    return check


# ----------------------------------------------------------------------------- python cases

#: Prepended to every ``py`` case: ``sub(id, fn)`` runs ``fn`` and prints one CASE line:
#: outcome ok (fn returned None), wrong (fn returned a reason), gafd_error (a GafdError),
#: exception (anything else, with its traceback) or hang (its own CPU-time alarm).
PRELUDE = r'''
import json, signal, sys, traceback, warnings
warnings.simplefilter("ignore")
from gafd.errors import GafdError
def _emit(d):
    print("CASE " + json.dumps(d), flush=True)
class _Alarm(BaseException):
    pass
def sub(cid, fn, limit=60):
    def _alarm(*a):
        raise _Alarm()
    signal.signal(signal.SIGPROF, _alarm)
    signal.setitimer(signal.ITIMER_PROF, float(limit))  # CPU time, as the harness counts a hang
    try:
        r = fn()
        _emit({"id": cid, "outcome": "ok" if r is None else "wrong", "msg": "" if r is None else str(r)})
    except _Alarm:
        _emit({"id": cid, "outcome": "hang", "msg": f"ran past {limit} s of CPU"})
    except GafdError as e:
        _emit({"id": cid, "outcome": "gafd_error", "msg": f"{type(e).__name__}: {e}", "lines": len(str(e).strip().splitlines())})
    except BaseException as e:
        _emit({"id": cid, "outcome": "exception", "msg": f"{type(e).__name__}: {e}"[:500], "tb": traceback.format_exc()[-1500:]})
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
'''

ENV_INPUT_PY = r'''
import math
import gymnasium as gym, envs
ID = "gafd/MultiFunctionFinger-v0"
def make():
    return gym.make(ID, task_set="case_studies").unwrapped
def reset_with(opts):
    def f():
        env = make()
        env.reset(seed=0, options=opts)
        return f"reset(options={opts!r}) was accepted"
    return f
def step_with(action):
    def f():
        env = make()
        env.reset(seed=0)
        env.step(action)
        return f"step({action!r}) was accepted"
    return f
sub("reset_task_index_str", reset_with({"task_index": "a"}))
sub("reset_task_index_99", reset_with({"task_index": 99}))
sub("reset_task_index_none_list", reset_with({"task_index": [0]}))
sub("reset_unknown_option", reset_with({"tasks": 0}))
sub("step_inf", step_with(float("inf")))
sub("step_nan", step_with(float("nan")))
sub("step_minus_1", step_with(-1))
sub("step_n_actions", step_with(8))
sub("step_2_pow_70", step_with(2 ** 70))
sub("step_str", step_with("a"))
sub("step_none", step_with(None))
def step_before_reset():
    make().step(0)
    return "step() before reset() was accepted"
sub("step_before_reset", step_before_reset)
'''

CHECK_ENV_PY = r'''
import gymnasium as gym, envs
from gymnasium.utils.env_checker import check_env
ID = "gafd/MultiFunctionFinger-v0"
def masked_default():
    env = gym.make(ID, task_set="case_studies").unwrapped
    obs, info = env.reset(seed=0, options={"task_index": 0})
    masked = [i for i, ok in enumerate(info["action_mask"]) if not ok]
    if not masked:
        return "NOT CONSTRUCTED: no masked action in the first step"
    obs, r, term, trunc, info = env.step(masked[0])
    if not term or not r < 0:
        return f"masked action {masked[0]}: terminated {term}, reward {r} (expected the episode to end with a penalty)"
sub("masked_action_default", masked_default)
def checker(seed, task_set):
    def f():
        env = gym.make(ID, task_set=task_set) if task_set else gym.make(ID)
        env.unwrapped.action_space.seed(seed)
        check_env(env.unwrapped)
    return f
for s in SEEDS:
    sub(f"check_env_{TASKS or 'default'}_seed{s}", checker(s, TASKS), limit=LIMIT)
'''

CKPT_PY = r'''
def load_evil():
    from agents.policies import make_policy
    make_policy("ppo", checkpoint=EVIL)
    return "the crafted checkpoint was loaded"
sub("make_policy_crafted_zip", load_evil)
'''

DUP_YAML_PY = r'''
import yaml
from pathlib import Path
from gafd.config import CONFIG_DIR
def dups():
    found = []
    def walk(n, where):
        if isinstance(n, yaml.MappingNode):
            seen = set()
            for k, v in n.value:
                key = getattr(k, "value", str(k))
                if key in seen:
                    found.append(f"{where}: {key} (line {k.start_mark.line + 1})")
                seen.add(key)
                walk(v, where)
        elif isinstance(n, yaml.SequenceNode):
            for v in n.value:
                walk(v, where)
    for p in sorted(Path(CONFIG_DIR).rglob("*.yaml")):
        walk(yaml.compose(p.read_text()), str(p.relative_to(CONFIG_DIR)))
    return f"shipped configs define keys twice: {found}" if found else None
sub("shipped_configs_no_duplicate_keys", dups)
'''


# ----------------------------------------------------------------------------- the harness


class Harness:
    """Builds the inputs and fixtures (lazily, once), runs cases, classifies results."""

    def __init__(self, tmp: Path, timeout: float, verbose: bool, shared: Path | None = None) -> None:
        self.tmp = tmp
        self.inp = tmp / "in"
        self.inp.mkdir(parents=True, exist_ok=True)
        self.fx = tmp / "fixtures"
        self.fx.mkdir(exist_ok=True)
        self.timeout = timeout
        self.verbose = verbose
        self._input_lock = threading.RLock()
        self._fixture_lock = threading.RLock()  # a fixture may need inputs: two locks, never nested the other way
        self._fixtures: dict[str, Path | Exception] = {}
        self.repo = self._repo_root()
        self.shared = shared if shared is not None else (self.repo.parent / "shared" if self.repo else None)
        self.base_env = {**os.environ, "GAFD_CACHE": str(tmp / "cache"), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
                         "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}

    @staticmethod
    def _repo_root() -> Path | None:
        spec = importlib.util.find_spec("gafd")
        if spec is None or not spec.origin:
            raise SystemExit("reliability: the gafd package is not importable (set PYTHONPATH to the tree under test)")
        root = Path(spec.origin).resolve().parent.parent
        return root if (root / "configs").is_dir() else None

    # ------------------------------------------------------------------ inputs

    def input(self, name: str) -> Path:
        """The shared input ``name`` (generated on first use)."""
        p = self.inp / name
        with self._input_lock:
            if not p.exists():
                INPUTS[name](p, self)
        return p

    def fixture(self, name: str) -> Path:
        """A built fixture (``ball_design``, ``cache_seed``): raises NotConstructed if it failed."""
        with self._fixture_lock:
            got = self._fixtures.get(name)
            if got is None:
                try:
                    got = FIXTURES[name](self)
                except NotConstructed as e:
                    got = e
                self._fixtures[name] = got
        if isinstance(got, Exception):
            raise NotConstructed(f"fixture {name}: {got}")
        return got

    def gafd(self, argv: list[str], cwd: Path, env: dict | None = None, timeout: float | None = None) -> Run:
        return self.popen([sys.executable, "-m", "gafd.cli", *argv], cwd, env, timeout)

    def popen(self, cmd: list[str], cwd: Path, env: dict | None = None, timeout: float | None = None,
              kill_when: Callable[[], bool] | None = None) -> Run:
        """Run ``cmd`` in its own session; kill the whole group when it is a hang (or when ``kill_when``).

        A hang is ``timeout`` seconds of CPU time of the process (and its reaped children) without
        an answer, or ``3 * timeout + 30`` seconds of wall-clock time (a process that sleeps or
        waits). CPU time, not wall time, so that a loaded machine (other jobs, ``--jobs 2``) does
        not turn a slow answer into a hang; on an idle machine the two are the same.
        """
        t0 = time.perf_counter()
        limit = timeout or self.timeout
        wall_limit = 3 * limit + 30
        full_env = {**self.base_env, **(env or {})}
        cpu = 0.0
        with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
            p = subprocess.Popen(cmd, cwd=cwd, env=full_env, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
            timed_out = killed = False
            while True:
                try:
                    p.wait(timeout=0.02 if kill_when else 0.5)
                    break
                except subprocess.TimeoutExpired:
                    if kill_when is not None and kill_when():
                        os.killpg(p.pid, signal.SIGKILL)
                        p.wait()
                        killed = True
                        break
                    cpu = _cpu_s(p.pid, cpu)
                    if cpu > limit or time.perf_counter() - t0 > wall_limit:
                        os.killpg(p.pid, signal.SIGKILL)
                        p.wait()
                        timed_out = True
                        break
            try:  # helper processes left in the group (CoACD workers)
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            fo.seek(0)
            fe.seek(0)
            out = fo.read().decode(errors="replace")
            err = fe.read().decode(errors="replace")
        return Run(cmd, None if (timed_out or killed) else p.returncode, out, err, time.perf_counter() - t0, timed_out, killed, cpu)

    # ------------------------------------------------------------------ running

    def fmt(self, s: str, ctx: Ctx) -> str:
        return s.format(dir=ctx.dir, py=sys.executable, **{"in": self.inp}, **ctx.vars)

    def run_case(self, case: Case) -> list[Result]:
        d = self.tmp / "cases" / case.id
        d.mkdir(parents=True, exist_ok=True)
        ctx = Ctx(self, d)
        t0 = time.perf_counter()
        try:
            for argv in case.runs:  # the shared inputs a case names are generated on first use
                for a in argv:
                    for name in re.findall(r"\{in\}/([^:]+)", a):
                        if name in INPUTS:  # others are missing on purpose
                            self.input(name)
            if case.prep:
                case.prep(ctx)
            runs = [[self.fmt(a, ctx) for a in argv] for argv in case.runs]
            env = {k: self.fmt(v, ctx) for k, v in case.env.items()}
            if case.py is not None:
                return self._run_py(case, ctx, env, t0)
            if case.mode == "parallel":
                with ThreadPoolExecutor(len(runs)) as ex:
                    ctx.runs = list(ex.map(lambda a: self.gafd(a, d, env, case.timeout), runs))
            elif case.mode == "kill":
                ctx.runs = [self._killed_export(runs[0], ctx, env, case.timeout)]
                for argv in runs[1:]:
                    ctx.runs.append(self.gafd(argv, d, env, case.timeout))
            else:
                for argv in runs:
                    ctx.runs.append(self.gafd(argv, d, env, case.timeout))
        except NotConstructed as e:
            return [Result(case.id, case.cls, case.expect, NA, detail=str(e), note=case.note, wall_s=time.perf_counter() - t0)]
        status, detail = self.classify(case, ctx)
        last = ctx.runs[-1] if ctx.runs else None
        note = "; ".join(x for x in (case.note, ctx.note) if x)
        return [Result(case.id, case.cls, case.expect, status, detail, note, time.perf_counter() - t0,
                       sum(r.cpu_s for r in ctx.runs), last.rc if last else None, " && ".join(_cmd_text(r.argv) for r in ctx.runs),
                       (last.err[-600:] if last else ""))]

    def _killed_export(self, argv: list[str], ctx: Ctx, env: dict, timeout: float | None) -> Run:
        """Run ``argv`` (a gafd design into ``{dir}/<parent>/<out>``) and SIGKILL it once its
        hidden temporary export folder holds a file."""
        out = Path(argv[argv.index("--out") + 1])
        parent, name = out.parent, out.name

        def exporting() -> bool:
            try:
                return any(p.name.startswith(f".{name}.") and p.is_dir() and any(p.iterdir()) for p in parent.iterdir())
            except OSError:
                return False

        r = self.gafd_kill(argv, ctx.dir, env, timeout, exporting)
        if not r.killed:
            ctx.note = "the kill came too late (the export had finished): fault not constructed"
            raise NotConstructed(ctx.note)
        ctx.note = f"killed after {r.wall_s:.1f} s, during the export"
        return r

    def gafd_kill(self, argv, cwd, env, timeout, when) -> Run:
        return self.popen([sys.executable, "-m", "gafd.cli", *argv], cwd, env, timeout, kill_when=when)

    def classify(self, case: Case, ctx: Ctx) -> tuple[str, str]:
        runs = [r for r in ctx.runs if not r.killed]
        if case.marker and ctx.path("PWNED").exists():
            return "code_executed", f"the crafted input created {ctx.path('PWNED')}"
        for r in runs:
            if r.timed_out:
                return "hang", f"no answer after {r.cpu_s:.0f} s of CPU ({r.wall_s:.0f} s wall): {_cmd_text(r.argv)}"
        for r in runs:
            if r.traceback:
                last = [ln for ln in r.err.strip().splitlines() if ln.strip()]
                why = f"killed by signal {-r.rc}" if r.rc is not None and r.rc < 0 else (last[-1] if last else "")
                return "traceback", why[:300]
        for r in runs:
            st, why = self._exit_status(case.expect, r)
            if st != "ok":
                return st, why
        if case.check is not None:
            why = case.check(ctx)
            if why:
                if why.startswith("NOT CONSTRUCTED"):
                    return NA, why
                return "silent_wrong", why
        return "ok", ""

    @staticmethod
    def _exit_status(expect: str, r: Run) -> tuple[str, str]:
        n = len(r.err_lines)
        if expect == "usage":
            return ("ok", "") if r.rc == 2 else ("wrong_exit", f"exit {r.rc}, expected 2 (usage)")
        if r.rc == 0:
            if expect in ("ok", "either"):
                return "ok", ""
            return "silent_wrong", "exit 0: the bad input was accepted without an error"
        if r.rc == 2 and expect in ("error", "either"):
            if n == 1:
                return "ok", ""
            return "wrong_exit", f"exit 2 with {n} stderr lines, expected one: {' | '.join(r.err_lines)[:300]}"
        want = {"error": "2", "ok": "0", "either": "0 or 2"}[expect]
        return "wrong_exit", f"exit {r.rc}, expected {want}: {' | '.join(r.err_lines[-2:])[:300]}"

    def _run_py(self, case: Case, ctx: Ctx, env: dict, t0: float) -> list[Result]:
        code = PRELUDE + "\n" + self.fmt_py(case.py, ctx)
        r = self.popen([sys.executable, "-c", code], ctx.dir, env, case.timeout)
        ctx.runs = [r]
        got = {}
        for ln in r.out.splitlines():
            if ln.startswith("CASE "):
                d = json.loads(ln[5:])
                got[d["id"]] = d
        out = []
        wall = time.perf_counter() - t0
        for sid, expect in case.subs.items():
            rid = f"{case.id}/{sid}" if len(case.subs) > 1 else case.id
            d = got.get(sid)
            if case.marker and ctx.path("PWNED").exists():
                st, why = "code_executed", f"the crafted input created {ctx.path('PWNED')}"
            elif d is None:
                if r.timed_out:
                    st, why = "hang", f"the program ran past {r.cpu_s:.0f} s of CPU ({r.wall_s:.0f} s wall) before this sub-case"
                else:
                    tail = [ln for ln in r.err.strip().splitlines() if ln.strip()]
                    st, why = "traceback", f"the program died (exit {r.rc}) before this sub-case: {tail[-1] if tail else ''}"[:300]
            else:
                st, why = self._sub_status(expect, d)
            out.append(Result(rid, case.cls, expect, st, why, case.note, wall / max(len(case.subs), 1), r.cpu_s / max(len(case.subs), 1), r.rc,
                              f"python -c <{case.id}>: {sid}", (d or {}).get("tb", "")[-600:]))
        return out

    def fmt_py(self, code: str, ctx: Ctx) -> str:
        pre = "".join(f"{k} = {v!r}\n" for k, v in ctx.vars.items())
        return pre + code

    @staticmethod
    def _sub_status(expect: str, d: dict) -> tuple[str, str]:
        o, msg = d["outcome"], d.get("msg", "")
        if o == "hang":
            return "hang", msg
        if o == "exception":
            return "traceback", msg
        if msg.startswith("NOT CONSTRUCTED"):
            return NA, msg
        if o == "gafd_error":
            if expect == "error":
                return ("ok", "") if d.get("lines", 1) <= 1 else ("wrong_exit", f"a {d.get('lines')}-line message: {msg[:200]}")
            return "wrong_exit", f"raised where it must go on: {msg[:300]}"
        if o == "wrong":
            return "silent_wrong", msg[:300]
        if expect == "error":
            return "silent_wrong", "accepted without an error"
        return "ok", ""


def _cpu_s(pid: int, last: float) -> float:
    """CPU seconds (user + system, with reaped children) of process ``pid`` from /proc; ``last``
    when it cannot be read."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return last


def _cmd_text(argv: list[str]) -> str:
    a = list(argv)
    if a[:3] == [sys.executable, "-m", "gafd.cli"]:
        a = ["gafd", *a[3:]]
    elif a[:2] == [sys.executable, "-c"]:
        a = ["python", "-c", "<program>"]
    return " ".join(a)


# ----------------------------------------------------------------------------- inputs and fixtures


def _w(p: Path, data: bytes | str) -> None:
    p.write_bytes(data.encode() if isinstance(data, str) else data)


def _mesh_input(fn: Callable[[], trimesh.Trimesh], ext: str = "stl"):
    def make(p: Path, h: Harness) -> None:
        fn().export(str(p), file_type=ext)

    return make


def _hollow() -> trimesh.Trimesh:
    outer, inner = box((30, 30, 30)), box((20, 20, 20))
    inner.invert()
    return trimesh.util.concatenate([outer, inner])


def _open_box() -> trimesh.Trimesh:
    m = box((30, 30, 30))
    return trimesh.Trimesh(m.vertices, m.faces[:-1], process=False)


def _bad_vertex(value: float) -> Callable[[Path, Harness], None]:
    def make(p: Path, h: Harness) -> None:
        m = box((30, 30, 30))
        v = m.vertices.copy()
        v[0, 0] = value
        _w(p, obj_text([trimesh.Trimesh(v, m.faces, process=False)], ["bad"]))

    return make


def _flat(p: Path, h: Harness) -> None:
    v = np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0]], float)
    _w(p, stl_bytes(trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 1]], process=False)))


def _degenerate(p: Path, h: Harness) -> None:
    v = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0]], float)
    _w(p, stl_bytes(trimesh.Trimesh(v, [[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]], process=False)))


def _stl_header_count(p: Path, h: Harness) -> None:
    b = bytearray(stl_bytes(box((30, 30, 30))))
    b[80:84] = np.uint32(1_000_000).tobytes()
    _w(p, bytes(b))


def _stl_zero(p: Path, h: Harness) -> None:
    _w(p, b"x" * 80 + np.uint32(0).tobytes())


def _one_triangle(p: Path, h: Harness) -> None:
    _w(p, stl_bytes(trimesh.Trimesh([[0, 0, 0], [30, 0, 0], [0, 30, 0]], [[0, 1, 2]], process=False)))


def _zip_without_model(p: Path, h: Harness) -> None:
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "no model here")


def _glb_two(p: Path, h: Harness) -> None:
    s = trimesh.Scene([box((20, 20, 20)), box((20, 20, 20), at=(30, 0, 0))])
    _w(p, s.export(file_type="glb"))


def _fifo(p: Path, h: Harness) -> None:
    os.mkfifo(p)


def _symlink(target: str):
    def make(p: Path, h: Harness) -> None:
        os.symlink(target, p)

    return make


def _big(p: Path, h: Harness) -> None:
    big_sphere_stl(p)


def _tiny(p: Path, h: Harness) -> None:  # a 40 mm cube stored in metres
    box((0.04, 0.04, 0.04)).export(str(p), file_type="stl")


def _inverted(p: Path, h: Harness) -> None:
    m = box((30, 20, 25))
    m.invert()
    _w(p, obj_text([m], ["inverted"]))


def _deep_json(p: Path, h: Harness) -> None:
    _w(p, "[" * 200000 + "]" * 200000)


def snapped(m: trimesh.Trimesh, step: float = 1 / 256) -> trimesh.Trimesh:
    """``m`` with its vertices on a ``step`` mm grid: exact in float32 (STL, GLB) and in the 8
    decimals trimesh writes to OBJ and 3MF, so that every format holds the very same numbers."""
    return trimesh.Trimesh(np.round(np.asarray(m.vertices) / step) * step, m.faces, process=False)


def _format_input(fn: Callable[[Harness], trimesh.Trimesh], ext: str):
    def make(p: Path, h: Harness) -> None:
        snapped(fn(h)).export(str(p), file_type=ext)

    return make


def _shared_cube(h: Harness) -> trimesh.Trimesh:
    src = h.shared / "data" / "workpieces" / "tm_xyz_cube.stl" if h.shared else None
    if src is None or not src.is_file():
        raise NotConstructed(f"{src or '../shared'}: not found (pass --shared DIR)")
    return trimesh.load(str(src), force="mesh")


INPUTS: dict[str, Callable[[Path, Harness], None]] = {
    "ball.stl": _mesh_input(lambda: trimesh.creation.icosphere(3, radius=20.0)),
    "box.stl": _mesh_input(lambda: box((30, 20, 25))),
    "tiny.stl": _tiny,
    "heavy.stl": _mesh_input(lambda: box((45, 45, 45))),
    "overlap2.stl": _mesh_input(lambda: trimesh.util.concatenate([box((30, 30, 30)), box((30, 30, 30), at=(20, 0, 0))])),
    "cross3.stl": _mesh_input(lambda: trimesh.util.concatenate([box((40, 10, 10)), box((10, 40, 10)), box((10, 10, 40))])),
    "apart2.stl": _mesh_input(lambda: trimesh.util.concatenate([box((20, 20, 20)), box((20, 20, 20), at=(30, 0, 0))])),
    "speck.stl": _mesh_input(lambda: trimesh.util.concatenate([box((25, 25, 25)), box((0.5, 0.5, 0.5), at=(20, 0, 0))])),
    "apart2.obj": lambda p, h: _w(p, obj_text([box((20, 20, 20)), box((20, 20, 20), at=(30, 0, 0))], ["a", "b"])),
    "apart2.glb": _glb_two,
    "hollow.stl": _mesh_input(_hollow),
    "edge2.stl": _mesh_input(lambda: trimesh.util.concatenate([box((20, 20, 20)), box((20, 20, 20), at=(20, 20, 0))])),
    "open.stl": _mesh_input(_open_box),
    "nan.obj": _bad_vertex(float("nan")),
    "inf.obj": _bad_vertex(float("inf")),
    "flat.stl": _flat,
    "degenerate.stl": _degenerate,
    "inverted.obj": _inverted,
    "huge.stl": _mesh_input(lambda: box((3e30, 2e30, 2e30))),
    "empty.stl": lambda p, h: _w(p, b""),
    "empty.obj": lambda p, h: _w(p, b""),
    "text.stl": lambda p, h: _w(p, "hello, this is not a mesh\n"),
    "random.stl": lambda p, h: _w(p, np.random.default_rng(0).bytes(4000)),
    "png.stl": lambda p, h: _w(p, b"\x89PNG\r\n\x1a\n" + np.random.default_rng(1).bytes(500)),
    "truncated.stl": lambda p, h: _w(p, stl_bytes(trimesh.creation.icosphere(3, radius=20.0))[:20000]),
    "count.stl": _stl_header_count,
    "zero_tris.stl": _stl_zero,
    "one_tri.stl": _one_triangle,
    "ascii_garbage.stl": lambda p, h: _w(p, "solid x\nfacet normal a b c\nouter loop\nvertex 1 2\nendloop\nendfacet\nendsolid x\n"),
    "bad_index.obj": lambda p, h: _w(p, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n"),
    "only_vertices.obj": lambda p, h: _w(p, "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
    "bad_header.ply": lambda p, h: _w(p, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1 2\n"),
    "text.3mf": lambda p, h: _w(p, "not a zip"),
    "nomodel.3mf": _zip_without_model,
    "garbage.glb": lambda p, h: _w(p, b"glTF" + np.random.default_rng(2).bytes(200)),
    "missing_buffer.gltf": lambda p, h: _w(p, json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": "missing.bin", "byteLength": 100}],
                                                         "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]})),
    "garbage.off": lambda p, h: _w(p, "OFF\n3 1 0\n0 0 0\n1 0\n"),
    "part.xyz": lambda p, h: _w(p, "0 0 0\n1 1 1\n"),
    "noext": lambda p, h: _w(p, stl_bytes(box((30, 30, 30)))),
    "garbage.step": lambda p, h: _w(p, "ISO-10303-21;\nHEADER;\nthis is not step\n"),
    "folder.stl": lambda p, h: p.mkdir(),
    "fifo.stl": _fifo,
    "zero_link.stl": _symlink("/dev/zero"),
    "my part é.stl": _mesh_input(lambda: box((30, 20, 25))),
    "big.stl": _big,
    "deep.json": _deep_json,
    "a_file": lambda p, h: _w(p, "a regular file\n"),
    "latin1.yaml": lambda p, h: _w(p, b"name: caf\xe9\nparts: []\n"),
    **{f"fmt_{n}.{e}": _format_input(fn, e) for n, fn in (
        ("box", lambda h: box((30, 20, 25))),
        ("capsule", lambda h: trimesh.creation.capsule(height=20, radius=10, count=[16, 16])),
        ("ball", lambda h: trimesh.creation.icosphere(3, radius=20.0)),
        ("xyz_cube", _shared_cube)) for e in ("stl", "obj", "3mf", "glb")},
    **{f"tower_{H}_{D}_{W}.stl": _mesh_input(lambda H=H, D=D, W=W: tower(H, D, W)) for H, D, W in (
        (60, 50, 8), (70, 62, 8), (65, 56, 14), (55, 50, 8), (70, 56, 8))},
}


def _fx_ball_design(h: Harness) -> Path:
    out = h.fx / "ball_design"
    r = h.gafd(["design", "--part", str(h.input("ball.stl")), "--out", str(out), "--quiet"], h.fx, timeout=300)
    if r.rc != 0 or not (out / "report.json").is_file():
        raise NotConstructed(f"gafd design of the ball failed (exit {r.rc}): {r.err.strip()[-300:]}")
    return out


def _fx_cache_seed(h: Harness) -> Path:
    design = h.fx / "cache_seed_design"
    shutil.copytree(h.fixture("ball_design"), design)
    cache = h.fx / "cache_seed"
    r = h.gafd(["validate", str(design), "--robustness", "0", "--no-render"], h.fx, env={"GAFD_CACHE": str(cache)}, timeout=300)
    files = sorted((cache / "coacd").glob("*.npz"))
    if r.rc != 0 or not files:
        raise NotConstructed(f"gafd validate to fill a cache failed (exit {r.rc}, {len(files)} files): {r.err.strip()[-300:]}")
    return cache


FIXTURES: dict[str, Callable[[Harness], Path]] = {"ball_design": _fx_ball_design, "cache_seed": _fx_cache_seed}


# ----------------------------------------------------------------------------- the cases


def _copy_design(rel: str = "design"):
    def prep(ctx: Ctx) -> Path:
        dst = ctx.path(rel)
        shutil.copytree(ctx.h.fixture("ball_design"), dst)
        return dst

    return prep


def _report_edit(edit: Callable[[Ctx, Path, dict], None]):
    """A copy of the ball design whose report.json is changed by ``edit(ctx, folder, report)``."""

    def prep(ctx: Ctx) -> None:
        d = _copy_design()(ctx)
        rep = json.loads((d / "report.json").read_text())
        edit(ctx, d, rep)

    return prep


def _set_report(text: str | bytes | None):
    def edit(ctx: Ctx, d: Path, rep: dict) -> None:
        p = d / "report.json"
        if text is None:
            p.unlink()
        else:
            _w(p, text)

    return edit


def _mutate(fn: Callable[[dict], None]):
    def edit(ctx: Ctx, d: Path, rep: dict) -> None:
        fn(rep)
        (d / "report.json").write_text(json.dumps(rep))

    return edit


def _cache_copy(damage: Callable[[Path], None] | None = None, where: str = "cache"):
    def prep(ctx: Ctx) -> None:
        _copy_design()(ctx)
        cache = ctx.path(where)
        shutil.copytree(ctx.h.fixture("cache_seed"), cache)
        if damage is not None:
            for p in sorted((cache / "coacd").glob("*.npz")):
                damage(p)

    return prep


def _cache_valid(ctx: Ctx) -> str | None:
    files = sorted(ctx.path("cache/coacd").glob("*.npz"))
    bad = [p.name[:16] for p in files if not zip_ok(p)]
    if bad:
        return f"{len(bad)} damaged cache files still there after the run (not rewritten): {bad[:3]}"
    if not files:
        return "no cache file left (the damaged ones were not rewritten)"
    return None


def _warned(ctx: Ctx) -> str | None:
    if ctx.run.rc == 0 and "warning" not in ctx.run.err.lower():
        return "the cache could not be used and no warning said so"
    return None


def _sim_in(rel: str = "design"):
    def check(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0:
            return None
        rep = read_json(ctx.path(rel) / "report.json")
        if not isinstance(rep, dict):
            return f"report.json unreadable after validate: {rep}"
        no = [p.get("name") for p in rep.get("parts", []) if "sim" not in p]
        return f"parts without a sim block: {no}" if no else None

    return check


def _yaml_case(text: str):
    def prep(ctx: Ctx) -> None:
        ball = ctx.h.input("ball.stl")
        _w(ctx.path("job.yaml"), text.replace("BALL", str(ball)).replace("HEAVY", str(ctx.h.input("heavy.stl")))
           .replace("TINY", str(ctx.h.input("tiny.stl"))).replace("DIR", str(ctx.dir))
           .replace("TOWER70", str(ctx.h.input("tower_70_56_8.stl"))))

    return prep


def _gripper_file(text: str):
    def prep(ctx: Ctx) -> None:
        src = (ctx.h.repo / "configs" / "grippers" / "yumi_smart_gripper.yaml").read_text() if ctx.h.repo else ""
        _w(ctx.path("grip.yaml"), text.replace("YUMI", src))

    return prep


def _formats_check(stem: str):
    def check(ctx: Ctx) -> str | None:
        got = {}
        for e in ("stl", "obj", "3mf", "glb"):
            d = read_json(ctx.path(f"{e}.json"))
            if not isinstance(d, dict):
                return f"{e}: --json unreadable: {d}"
            eps = [float(g.get("epsilon", float("nan"))) for g in d.get("grasps", [])]
            got[e] = (d.get("n_candidates"), d.get("n_feasible"), eps, float(d.get("mass_kg", 0)))
        ref = got["stl"]
        for e, v in got.items():
            same = (v[0] == ref[0] and v[1] == ref[1] and len(v[2]) == len(ref[2]) and close(v[3], ref[3], 1e-9)
                    and all(close(a, b, 1e-6) for a, b in zip(v[2], ref[2])))
            if not same:
                return "rankings differ: " + "; ".join(
                    f"{k}: {w[1]} feasible, best epsilon {w[2][0] if w[2] else None:.6g}" for k, w in got.items())
        return None

    return check


def _unbuilt_check(out: str = "out"):
    def check(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0:
            return None
        d = ctx.path(out)
        rep = read_json(d / "report.json")
        if not isinstance(rep, dict):
            return f"report.json unreadable: {rep}"
        text = json.dumps(rep.get("reasons", "")).lower()
        if "right finger" not in text or "left finger" in text:
            return ("NOT CONSTRUCTED: on this tree the design is not 'left finger built, right finger not' "
                    f"(feasible {rep.get('feasible')}, reasons {str(rep.get('reasons'))[:200]})")
        if not (d / "finger_left.stl").is_file():
            return "the left finger was built but finger_left.stl is not exported"
        return None

    return check


def _stale_tmp(ctx: Ctx) -> None:
    """A hidden temporary export folder two days old beside the output (a fresh one could be a
    live concurrent export, so only the real kill -9 case tests a fresh one)."""
    parent = ctx.path("p")
    parent.mkdir()
    stale = parent / ".out.tmp-deadbeef"
    stale.mkdir()
    _w(stale / "finger_left.stl", b"half written")
    t = time.time() - 2 * 86400
    os.utime(stale / "finger_left.stl", (t, t))
    os.utime(stale, (t, t))


def _no_stale(ctx: Ctx) -> str | None:
    if ctx.run.rc != 0:
        return None
    left = [p.name for p in ctx.path("p").iterdir() if p.name.startswith(".out.")]
    return f"hidden temporary folders still there after the next export: {left}" if left else None


def _after_kill(ctx: Ctx) -> str | None:
    out = ctx.path("p/out")
    if out.exists() and not (out / "report.json").is_file():
        return "a partial design folder is left after kill -9"
    return None


def _existing(ctx: Ctx) -> None:
    """An output folder that holds a user's file (not a design)."""
    d = ctx.path("out")
    d.mkdir()
    _w(d / "keep.txt", "the user's file")


def _previous_design(ctx: Ctx) -> None:
    """An output folder that holds an earlier design (plus a file of it that the new one lacks)."""
    shutil.copytree(ctx.h.fixture("ball_design"), ctx.path("out"))
    _w(ctx.path("out/keep.txt"), "from the earlier design")


def _kept(ctx: Ctx) -> str | None:
    return None if ctx.path("out/keep.txt").is_file() else "the user's file in the existing folder is gone"


def _replaced(ctx: Ctx) -> str | None:
    if ctx.run.rc != 0:
        return _kept(ctx)
    if ctx.path("out/keep.txt").exists():
        return "--force: the old folder's file is still there (not replaced)"
    return check_report()(ctx)


def _concurrent_check(ctx: Ctx) -> str | None:
    rcs = [r.rc for r in ctx.runs]
    if 0 not in rcs:
        return f"neither concurrent --force run succeeded: exits {rcs}"
    return check_report()(ctx) if ctx.run.rc == 0 else check_report()(Ctx(ctx.h, ctx.dir, [ctx.runs[0]]))


def _mkfile(rel: str, data: str = "x"):
    def prep(ctx: Ctx) -> None:
        p = ctx.path(rel)
        p.parent.mkdir(parents=True, exist_ok=True)
        _w(p, data)

    return prep


def _chain(*preps):
    def prep(ctx: Ctx) -> None:
        for p in preps:
            p(ctx)

    return prep


def _needs_nonroot(ctx: Ctx) -> None:
    if os.geteuid() == 0:
        raise NotConstructed("running as root: a read-only folder is writable for root")


def _ckpt_prep(kind: str):
    def prep(ctx: Ctx) -> None:
        marker = ctx.path("PWNED")
        shipped = ctx.h.repo / "agents" / "checkpoints" / "ppo_gafd.zip" if ctx.h.repo else None
        if kind == "scratch":
            evil_sb3_zip(ctx.path("evil.zip"), marker)
        elif kind == "obs_space":
            evil_sb3_zip(ctx.path("evil.zip"), marker, entry="observation_space")
        elif kind == "shipped":
            if shipped is None or not shipped.is_file():
                raise NotConstructed("no SB3 ppo_gafd.zip shipped in this tree to modify (the scratch-built case covers it)")
            evil_sb3_zip(ctx.path("evil.zip"), marker, base=shipped)
        elif kind == "folder":
            ctx.path("ckdir").mkdir()
            evil_sb3_zip(ctx.path("ckdir/ppo_gafd.zip"), marker)
        elif kind == "torch":
            evil_torch_file(ctx.path("evil.pt"), marker)
        elif kind == "garbage":
            _w(ctx.path("garbage.zip"), np.random.default_rng(3).bytes(3000))
        ctx.vars["EVIL"] = str(ctx.path("evil.zip"))

    return prep


def _compare(ck: str, extra: tuple[str, ...] = ()) -> list[str]:
    return ["compare", "--policies", "ppo", "--tasks", "case_studies", "--episodes", "1", "--no-simulate", "--quiet",
            "--out", "{dir}/cmp", "--checkpoint", ck, *extra]


def _compare_ok(ctx: Ctx) -> str | None:
    if ctx.run.rc != 0:
        return None
    d = read_json(ctx.path("cmp/results.json"))
    if not isinstance(d, dict) or "ppo" not in json.dumps(d)[:20000]:
        return f"results.json without the ppo policy: {str(d)[:200]}"
    return None


def build_cases() -> list[Case]:
    C: list[Case] = []
    add = C.append
    ball = "{in}/ball.stl"
    design = ["design", "--quiet"]

    # ---- 1: checkpoints
    for kind, argv in (("scratch", _compare("{dir}/evil.zip")), ("obs_space", _compare("{dir}/evil.zip")),
                       ("shipped", _compare("{dir}/evil.zip")), ("folder", _compare("{dir}/ckdir")),
                       ("torch", _compare("{dir}/evil.pt"))):
        add(Case(f"ckpt_payload_{kind}", "1-checkpoint", "error", [argv], prep=_ckpt_prep(kind), marker=True, timeout=120,
                 note={"scratch": "SB3 zip built from scratch, payload in data.policy_class",
                       "obs_space": "payload in data.observation_space",
                       "shipped": "the shipped ppo_gafd.zip with data.policy_class replaced",
                       "folder": "--checkpoint a folder holding the crafted ppo_gafd.zip",
                       "torch": "torch.save layout, payload in data.pkl"}[kind]))
    add(Case("ckpt_make_policy_payload", "1-checkpoint", "error", py=CKPT_PY, subs={"make_policy_crafted_zip": "error"},
             prep=_ckpt_prep("scratch"), marker=True, timeout=120, note="agents.policies.make_policy('ppo', checkpoint=crafted)"))
    add(Case("ckpt_garbage", "1-checkpoint", "error", [_compare("{dir}/garbage.zip")], prep=_ckpt_prep("garbage"), timeout=120))
    add(Case("ckpt_missing", "1-checkpoint", "error", [_compare("{dir}/nothing.zip")], timeout=120))
    add(Case("ckpt_shipped_default_works", "1-checkpoint", "ok",
             [["compare", "--policies", "ppo", "--tasks", "case_studies", "--episodes", "1", "--no-simulate", "--quiet", "--out", "{dir}/cmp"]],
             check=_compare_ok, timeout=180, note="regression guard: the shipped policy still loads and runs"))

    # ---- 2: --out / --json paths
    P = "2-out-json-paths"
    add(Case("out_is_file", P, "error", [[*design, "--part", ball, "--out", "{dir}/a_file"]], prep=_mkfile("a_file")))
    add(Case("out_is_file_force", P, "error", [[*design, "--part", ball, "--out", "{dir}/a_file", "--force"]], prep=_mkfile("a_file"),
             check=lambda c: None if c.path("a_file").is_file() else "the file given as --out was replaced"))
    add(Case("out_under_file", P, "error", [[*design, "--part", ball, "--out", "{dir}/a_file/sub"]], prep=_mkfile("a_file")))
    add(Case("out_under_proc", P, "error", [[*design, "--part", ball, "--out", "/proc/gafd-reliability/out"]]))
    add(Case("out_dev_null", P, "error", [[*design, "--part", ball, "--out", "/dev/null", "--force"]]))
    add(Case("json_is_folder", P, "error", [["rank", ball, "--json", "{dir}/jdir"]], prep=lambda c: c.path("jdir").mkdir()))
    add(Case("json_under_file", P, "error", [["rank", ball, "--json", "{dir}/a_file/r.json"]], prep=_mkfile("a_file")))
    add(Case("json_under_proc", P, "error", [["rank", ball, "--json", "/proc/gafd-reliability.json"]]))
    add(Case("json_empty_name", P, "error", [["rank", ball, "--json", ""]]))
    add(Case("compare_out_is_file", P, "error", [["compare", "--policies", "baseline", "--tasks", "case_studies", "--episodes", "1",
                                                  "--no-simulate", "--quiet", "--out", "{dir}/a_file"]], prep=_mkfile("a_file"), timeout=120))

    # ---- 2: --part / --pose
    P = "2-part-pose-args"
    for cid, part in (("part_colon_mm", ":mm"), ("part_colon_m", ":m"), ("part_empty", ""), ("part_colon", ":")):
        add(Case(cid, P, "error", [[*design, "--part", part, "--out", "{dir}/out"]], check=check_absent("out")))
    add(Case("design_pose_minus1", P, "error", [[*design, "--part", ball, "--pose", "-1", "--out", "{dir}/out"]], check=check_absent("out")))
    add(Case("rank_pose_minus1", P, "error", [["rank", ball, "--pose", "-1"]]))
    add(Case("design_pose_999", P, "error", [[*design, "--part", "{in}/box.stl", "--pose", "999", "--out", "{dir}/out"]]))
    add(Case("part_unknown_units_suffix", P, "error", [[*design, "--part", ball + ":furlong", "--out", "{dir}/out"]]))

    # ---- 2: YAML syntax
    P = "2-yaml-syntax"
    head = "name: job\nparts:\n  - name: ball\n    file: BALL\n"
    for cid, text in (("yaml_unclosed_bracket", "name: job\nparts: [\n"), ("yaml_tab_indent", head + "grasp:\n\tn_points: 100\n"),
                      ("yaml_bad_mapping", "name: a: b\nparts: []\n"), ("yaml_unterminated_quote", 'name: "job\nparts: []\n'),
                      ("yaml_bad_indent", "name: job\n parts:\n- name: ball\n")):
        add(Case(cid, P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]], prep=_yaml_case(text)))
    add(Case("yaml_not_utf8", P, "error", [[*design, "{in}/latin1.yaml", "--out", "{dir}/out"]]))
    add(Case("yaml_binary_config", P, "error", [[*design, "{in}/ball.stl", "--out", "{dir}/out"]], note="an STL passed as CONFIG"))
    add(Case("gripper_yaml_syntax", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]], prep=_gripper_file("YUMI\njaw: [\n")))
    add(Case("yaml_python_tag", P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]], marker=True,
             prep=_yaml_case("name: !!python/object/apply:os.system ['touch DIR/PWNED']\nparts:\n  - name: ball\n    file: BALL\n"),
             note="a python/object tag that would create a file"))
    add(Case("gripper_python_tag", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]], marker=True,
             prep=lambda c: _w(c.path("grip.yaml"), f"name: !!python/object/apply:os.system ['touch {c.dir}/PWNED']\n")))

    # ---- 2: duplicate keys
    P = "2-yaml-duplicates"
    add(Case("yaml_dup_top_key", P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]],
             prep=_yaml_case("name: first\nname: second\nparts:\n  - name: ball\n    file: BALL\n"), timeout=120))
    add(Case("yaml_dup_nested_key", P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]],
             prep=_yaml_case(head + "grasp:\n  n_points: 200\n  n_points: 100\n"), timeout=120))
    add(Case("yaml_dup_part_key", P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]],
             prep=_yaml_case(head + "    material: steel\n    material: aluminium\n"), timeout=120))
    add(Case("gripper_dup_key", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]],
             prep=_gripper_file("YUMI\nstroke_mm: 20.0\n")))
    add(Case("shipped_yaml_no_duplicates", P, "ok", py=DUP_YAML_PY, subs={"shipped_configs_no_duplicate_keys": "ok"},
             note="every YAML under configs/ (materials.yaml defined pla_tpu_pad twice)"))

    # ---- 2: units message
    P = "2-units-message"
    def _names_units(ctx: Ctx) -> str | None:
        if ctx.run.rc == 2 and "--units" not in ctx.run.err:
            return f"the message does not name the --units flag: {ctx.run.err.strip()[:200]}"
        return None

    add(Case("units_rank_metres", P, "error", [["rank", "{in}/tiny.stl"]], check=_names_units, note="a 40 mm cube stored in metres, read as mm"))
    add(Case("units_design_metres", P, "error", [[*design, "--part", "{in}/tiny.stl", "--out", "{dir}/out"]], check=_names_units))
    add(Case("units_yaml_metres", P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]],
             prep=_yaml_case("name: job\nparts:\n  - name: tiny\n    file: TINY\n")))
    add(Case("units_rank_metres_flag_ok", P, "ok", [["rank", "{in}/tiny.stl", "--units", "m", "--json", "{dir}/rank.json"]],
             check=check_rank_json(mass_kg=64000 * ALUMINIUM_KG_MM3), note="the same cube with --units m: exit 0, mass 0.1728 kg"))
    add(Case("units_rank_too_big", P, "either", [["rank", ball, "--units", "m", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=False), note="a 40 m ball: a warning, then refused or no feasible grasp"))

    # ---- 2: env input (one program)
    add(Case("env_input", "2-env-input", "error", py=ENV_INPUT_PY, timeout=180,
             subs={s: "error" for s in ("reset_task_index_str", "reset_task_index_99", "reset_task_index_none_list", "reset_unknown_option",
                                        "step_inf", "step_nan", "step_minus_1", "step_n_actions", "step_2_pow_70", "step_str",
                                        "step_none", "step_before_reset")}))

    # ---- 2: other values
    P = "2-other-values"
    add(Case("rank_seed_minus1", P, "error", [["rank", ball, "--seed", "-1"]]))
    add(Case("rank_points_5", P, "error", [["rank", ball, "--points", "5"]]))
    add(Case("rank_top_0", P, "error", [["rank", ball, "--top", "0"]]))
    add(Case("validate_robustness_minus1", P, "error", [["validate", "{dir}/design", "--robustness", "-1", "--no-render"]],
             prep=_copy_design(), timeout=120))
    for cid, shape in (("shape_unknown_kind", "{kind: blob}"), ("shape_negative_size", "{kind: ball, params: {diameter: -5}}"),
                       ("shape_unknown_param", "{kind: ball, params: {radius: 5}}"), ("shape_param_string", "{kind: ball, params: {diameter: big}}")):
        add(Case(cid, P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]],
                 prep=_yaml_case(f"name: job\nparts:\n  - name: p\n    shape: {shape}\n")))
    add(Case("coacd_timeout_env_bad", P, "either", [["validate", "{dir}/design", "--robustness", "0", "--no-render"]],
             prep=_copy_design(), env={"GAFD_COACD_TIMEOUT_S": "abc", "GAFD_CACHE": "{dir}/cache"}, check=_sim_in(), timeout=150))

    # ---- 3: cache
    P = "3-cache"
    vcmd = [["validate", "{dir}/design", "--robustness", "0", "--no-render"]]
    cenv = {"GAFD_CACHE": "{dir}/cache"}
    add(Case("cache_truncated", P, "ok", vcmd, prep=_cache_copy(damage_truncate), env=cenv, check=all_of(_sim_in(), _cache_valid), timeout=150))
    add(Case("cache_bad_crc", P, "ok", vcmd, prep=_cache_copy(damage_crc), env=cenv, check=all_of(_sim_in(), _cache_valid), timeout=150))
    add(Case("cache_zero_length", P, "ok", vcmd, prep=_cache_copy(lambda p: _w(p, b"")), env=cenv, check=all_of(_sim_in(), _cache_valid), timeout=150))
    add(Case("cache_garbage", P, "ok", vcmd, prep=_cache_copy(lambda p: _w(p, b"garbage" * 50)), env=cenv,
             check=all_of(_sim_in(), _cache_valid), timeout=150))
    add(Case("cache_intact_hit", P, "ok", vcmd, prep=_cache_copy(None), env=cenv, check=all_of(_sim_in(), _cache_valid), timeout=150,
             note="regression guard: an intact cache is used"))

    def _entries_are_folders(ctx: Ctx) -> None:
        _cache_copy(None)(ctx)
        for p in sorted(ctx.path("cache/coacd").glob("*.npz")):
            p.unlink()
            p.mkdir()

    add(Case("cache_entry_is_folder", P, "ok", vcmd, prep=_entries_are_folders, env=cenv, check=all_of(_sim_in(), _warned), timeout=150))
    add(Case("cache_subfolder_is_file", P, "ok", vcmd, prep=_chain(_copy_design(), _mkfile("cache/coacd")), env=cenv,
             check=all_of(_sim_in(), _warned), timeout=150))
    add(Case("cache_root_is_file", P, "ok", vcmd, prep=_chain(_copy_design(), _mkfile("cache")), env=cenv,
             check=all_of(_sim_in(), _warned), timeout=150))
    add(Case("cache_under_proc", P, "ok", vcmd, prep=_copy_design(), env={"GAFD_CACHE": "/proc/gafd-reliability-cache"},
             check=all_of(_sim_in(), _warned), timeout=150))

    def _read_only(ctx: Ctx) -> None:
        _needs_nonroot(ctx)
        _cache_copy(None)(ctx)
        for p in ctx.path("cache/coacd").glob("*.npz"):
            p.unlink()
        ctx.path("cache/coacd").chmod(0o555)

    add(Case("cache_read_only", P, "ok", vcmd, prep=_read_only, env=cenv, check=all_of(_sim_in(), _warned), timeout=150))

    # ---- 3: validate on a broken report.json
    P = "3-validate-report"
    v = lambda: [["validate", "{dir}/design", "--robustness", "0", "--no-render"]]  # noqa: E731
    for cid, text in (("report_missing", None), ("report_empty", ""), ("report_not_json", "{not json"), ("report_array", "[]"),
                      ("report_string", '"a report"'), ("report_null", "null"), ("report_not_utf8", b"\xff\xfe{}")):
        add(Case(cid, P, "error", v(), prep=_report_edit(_set_report(text))))
    add(Case("report_deep_nesting", P, "error", v(), prep=_report_edit(lambda c, d, r: shutil.copyfile(c.h.input("deep.json"), d / "report.json"))))
    add(Case("report_is_folder", P, "error", v(), prep=_report_edit(lambda c, d, r: ((d / "report.json").unlink(), (d / "report.json").mkdir()))))
    mut = {
        "report_no_parts": lambda r: r.pop("parts"),
        "report_parts_not_list": lambda r: r.__setitem__("parts", 5),
        "report_part_not_object": lambda r: r.__setitem__("parts", [1]),
        "report_part_no_grasp": lambda r: r["parts"][0].pop("grasp"),
        "report_grasp_no_axis": lambda r: r["parts"][0]["grasp"].pop("axis"),
        "report_grasp_axis_short": lambda r: r["parts"][0]["grasp"].__setitem__("axis", [1, 0]),
        "report_grasp_axis_text": lambda r: r["parts"][0]["grasp"].__setitem__("axis", ["x", "y", "z"]),
        "report_part_no_contact": lambda r: r["parts"][0].pop("contact"),
        "report_no_advance": lambda r: r["parts"][0]["contact"]["left"].pop("advance_mm"),
        "report_part_no_source": lambda r: r["parts"][0].pop("source"),
        "report_mass_tampered": lambda r: r["parts"][0].__setitem__("mass_kg", r["parts"][0]["mass_kg"] * 2),
    }
    for cid, fn in mut.items():
        add(Case(cid, P, "error", v(), prep=_report_edit(_mutate(fn))))
    add(Case("report_part_no_name", P, "either", v(), prep=_report_edit(_mutate(lambda r: r["parts"][0].pop("name"))), check=_sim_in(),
             timeout=120, note="a part without a name: refused, or picked and its sim block written"))
    add(Case("report_finger_stl_missing", P, "error", v(), prep=_report_edit(lambda c, d, r: (d / "finger_left.stl").unlink())))
    add(Case("report_finger_stl_garbage", P, "error", v(), prep=_report_edit(lambda c, d, r: _w(d / "finger_left.stl", b"garbage"))))
    add(Case("validate_missing_dir", P, "error", [["validate", "{dir}/nothing"]]))
    add(Case("validate_a_file", P, "error", [["validate", "{in}/ball.stl"]]))

    # ---- 3: design --validate failing
    P = "3-design-validate"
    dv = [*design, "--part", ball, "--validate", "--robustness", "0", "--out", "{dir}/out"]
    add(Case("design_validate_bad_timeout_env", P, "either", [dv], env={"GAFD_COACD_TIMEOUT_S": "abc", "GAFD_CACHE": "{dir}/cache"},
             check=all_of(check_absent("out"), check_report(sim=True)), timeout=180))
    add(Case("design_validate_robustness_minus1", P, "either", [[*design, "--part", ball, "--validate", "--robustness", "-1", "--out", "{dir}/out"]],
             check=all_of(check_absent("out"), check_report(sim=True)), timeout=180))
    add(Case("design_validate_cache_is_file", P, "either", [dv], prep=_mkfile("cache"), env={"GAFD_CACHE": "{dir}/cache"},
             check=all_of(check_absent("out"), check_report(sim=True)), timeout=180))
    add(Case("design_validate_ok", P, "ok", [dv], check=check_report(sim=True), timeout=180, note="regression guard"))

    # ---- 3: stale export temp folders
    P = "3-export-tmp"
    dp = [*design, "--part", ball, "--out", "{dir}/p/out"]
    add(Case("stale_tmp_old", P, "ok", [dp], prep=_stale_tmp, check=all_of(_no_stale, check_report("p/out"))))
    add(Case("stale_tmp_after_kill", P, "ok", [dp, [*dp, "--force"]], mode="kill", check=all_of(_no_stale, check_report("p/out")),
             prep=lambda c: c.path("p").mkdir(), timeout=120, note="a real kill -9 during the export, then the next export"))

    # ---- 4: hangs
    P = "4-hang"

    def _big_ok(ctx: Ctx) -> str | None:
        if ctx.run.rc != 0:
            return None
        why = check_rank_json(mass_kg=4 / 3 * np.pi * 20.0 ** 3 * ALUMINIUM_KG_MM3, rtol=0.01)(ctx)
        if why:
            return why
        text = (ctx.run.out + ctx.run.err).lower()
        return None if ("simplif" in text or "faces" in text) else "the 1.3M-face mesh was used or simplified without saying so"

    add(Case("big_mesh_rank", P, "either", [["rank", "{in}/big.stl", "--json", "{dir}/rank.json"]], check=_big_ok,
             note="icosphere, 1,310,720 faces (65 MB STL)"))
    add(Case("big_mesh_design", P, "either", [[*design, "--part", "{in}/big.stl", "--out", "{dir}/out"]],
             check=check_report(feasible=None, mass_kg=4 / 3 * np.pi * 20.0 ** 3 * ALUMINIUM_KG_MM3, rtol=0.01)))
    add(Case("rank_points_100000", P, "either", [["rank", ball, "--points", "100000", "--json", "{dir}/rank.json"]], check=check_rank_json()))
    add(Case("validate_robustness_100000", P, "either", [["validate", "{dir}/design", "--robustness", "100000", "--no-render"]],
             prep=_copy_design(), check=_sim_in(), note="every long step has a limit"))

    # ---- 5: physics
    P = "5-overlap-mass"
    add(Case("overlap2_rank_mass", P, "either", [["rank", "{in}/overlap2.stl", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=None, mass_kg=45000 * ALUMINIUM_KG_MM3), note="two 30 mm cubes overlapping by 10 mm: union 45000 mm3, sum 54000"))
    add(Case("overlap2_design_mass", P, "either", [[*design, "--part", "{in}/overlap2.stl", "--out", "{dir}/out"]],
             check=check_report(feasible=None, mass_kg=45000 * ALUMINIUM_KG_MM3)))
    add(Case("cross3_rank_mass", P, "either", [["rank", "{in}/cross3.stl", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=None, mass_kg=10000 * ALUMINIUM_KG_MM3), note="three 10x10x40 bars: union 10000 mm3, sum 12000"))
    add(Case("hollow_rank_mass", P, "either", [["rank", "{in}/hollow.stl", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=None, mass_kg=19000 * ALUMINIUM_KG_MM3), note="regression guard: a 30 mm box with a 20 mm cavity, 19000 mm3"))
    P = "5-disjoint"
    for cid, f in (("apart2_rank", "apart2.stl"), ("speck_rank", "speck.stl"), ("apart2_obj_rank", "apart2.obj"), ("apart2_glb_rank", "apart2.glb")):
        add(Case(cid, P, "error", [["rank", "{in}/" + f]]))
    add(Case("apart2_design", P, "error", [[*design, "--part", "{in}/apart2.stl", "--out", "{dir}/out"]], check=check_absent("out")))
    add(Case("edge2_rank", P, "error", [["rank", "{in}/edge2.stl"]], note="two cubes touching along an edge"))
    P = "5-formats"
    for stem in ("box", "capsule", "ball", "xyz_cube"):
        src = f"fmt_{stem}"
        def _prep(ctx: Ctx, src=src) -> None:
            for e in ("stl", "obj", "3mf", "glb"):
                ctx.h.input(f"{src}.{e}")
        add(Case(f"formats_{stem}", P, "ok", [["rank", f"{{in}}/{src}.{e}", "--json", f"{{dir}}/{e}.json"] for e in ("stl", "obj", "3mf", "glb")],
                 prep=_prep, check=_formats_check(stem),
                 note="rank of the same geometry (vertices on a 1/256 mm grid) as STL, OBJ, 3MF, GLB"
                 + (" (../shared tm_xyz_cube.stl)" if stem == "xyz_cube" else "")))
    P = "5-payload"
    heavy_mass = 45 ** 3 * STEEL_KG_MM3
    add(Case("payload_rank", P, "ok", [["rank", "{in}/heavy.stl", "--part-material", "steel", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=False, reason="payload"), note=f"a 45 mm steel cube, {heavy_mass:.3f} kg > 0.5 kg"))
    add(Case("payload_design", P, "ok", [[*design, "--part", "{in}/heavy.stl", "--part-material", "steel", "--out", "{dir}/out"]],
             check=check_report(feasible=False, reason="payload")))
    add(Case("payload_yaml", P, "ok", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]], check=check_report(feasible=False, reason="payload"),
             prep=_yaml_case("name: job\nparts:\n  - name: heavy\n    file: HEAVY\n    material: steel\n")))

    # ---- 6: unbuilt finger
    P = "6-unbuilt-finger"
    for H, D, W, pose in ((60, 50, 8, 2), (70, 62, 8, 2), (65, 56, 14, 2), (55, 50, 8, 2)):
        add(Case(f"tower_{H}_{D}_{W}_pose{pose}", P, "ok",
                 [[*design, "--part", f"{{in}}/tower_{H}_{D}_{W}.stl", "--pose", str(pose), "--out", "{dir}/out"]],
                 check=_unbuilt_check(), timeout=120, note="L-shaped part, 40 mm foot and a tall tower: right finger body cannot be built"))
    add(Case("tower_yaml_grasp_choice", P, "ok", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]], check=_unbuilt_check(), timeout=120,
             prep=_yaml_case("name: job\ngrasp_choice: {tower: 1}\nparts:\n  - name: tower\n    file: TOWER70\n    pose: 2\n")))

    # ---- 7: check_env
    P = "7-check-env"
    cs_seeds = list(range(20))
    add(Case("check_env_case_studies", P, "ok", py=CHECK_ENV_PY, timeout=240,
             subs={"masked_action_default": "ok", **{f"check_env_case_studies_seed{s}": "ok" for s in cs_seeds}},
             prep=lambda c: c.vars.update(SEEDS=cs_seeds, TASKS="case_studies", LIMIT=60),
             note="action_space seeded per run; seeds 7, 13, 15, 18 draw the masked action 7 first"))
    add(Case("check_env_default_tasks", P, "ok", py=CHECK_ENV_PY, timeout=300,
             subs={"check_env_default_seed0": "ok"},
             prep=lambda c: c.vars.update(SEEDS=[0], TASKS="", LIMIT=140),
             note="gym.make(ID) with no arguments (procedural:train); slow"))

    # ---- listed as fine: mesh files
    P = "ok-mesh-files"
    for f in ("empty.stl", "empty.obj", "text.stl", "random.stl", "png.stl", "truncated.stl", "count.stl", "zero_tris.stl", "one_tri.stl",
              "ascii_garbage.stl", "bad_index.obj", "only_vertices.obj", "bad_header.ply", "text.3mf", "nomodel.3mf", "garbage.glb",
              "missing_buffer.gltf", "garbage.off", "part.xyz", "noext", "garbage.step", "folder.stl", "fifo.stl", "zero_link.stl",
              "open.stl", "nan.obj", "inf.obj", "flat.stl", "degenerate.stl"):
        add(Case("mesh_" + f.replace(".", "_"), P, "error", [["rank", "{in}/" + f]], prep=lambda c, f=f: c.h.input(f)))
    add(Case("mesh_missing", P, "error", [["rank", "{in}/no_such_part.stl"]]))
    add(Case("mesh_dev_null", P, "error", [["rank", "/dev/null"]]))
    add(Case("mesh_huge_coordinates", P, "either", [["rank", "{in}/huge.stl", "--json", "{dir}/rank.json"]], check=check_rank_json(feasible=False)))
    for f in ("empty.stl", "open.stl", "nan.obj", "text.stl", "flat.stl"):
        add(Case("design_mesh_" + f.replace(".", "_"), P, "error", [[*design, "--part", "{in}/" + f, "--out", "{dir}/out"]],
                 prep=lambda c, f=f: c.h.input(f), check=check_absent("out")))
    add(Case("mesh_inverted_ok", P, "ok", [["rank", "{in}/inverted.obj", "--json", "{dir}/rank.json"]],
             check=check_rank_json(mass_kg=30 * 20 * 25 * ALUMINIUM_KG_MM3), note="inward normals: flipped with a warning"))
    add(Case("mesh_unicode_name_ok", P, "ok", [["rank", "{in}/my part é.stl", "--json", "{dir}/rank.json"]],
             check=check_rank_json(mass_kg=30 * 20 * 25 * ALUMINIUM_KG_MM3)))
    add(Case("mesh_cm_units", P, "either", [["rank", "{in}/box.stl", "--units", "cm", "--json", "{dir}/rank.json"]],
             check=check_rank_json(feasible=False), note="a 300 x 200 x 250 mm box: refused (payload) or no feasible grasp"))
    add(Case("rank_ball_ok", P, "ok", [["rank", ball, "--json", "{dir}/rank.json"]],
             check=check_rank_json(mass_kg=None), note="regression guard: a valid part"))

    # ---- listed as fine: config names and values
    P = "ok-config-names"
    add(Case("gripper_unknown_name", P, "error", [["rank", ball, "--gripper", "no_such_gripper"]]))
    add(Case("gripper_missing_file", P, "error", [["rank", ball, "--gripper", "{dir}/missing.yaml"]]))
    add(Case("gripper_unknown_key", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]], prep=_gripper_file("YUMI\ncolour: red\n")))
    add(Case("gripper_negative_stroke", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]],
             prep=lambda c: _w(c.path("grip.yaml"), (c.h.repo / "configs/grippers/yumi_smart_gripper.yaml").read_text().replace("stroke_mm: 50.0", "stroke_mm: -5"))))
    add(Case("gripper_empty_file", P, "error", [["rank", ball, "--gripper", "{dir}/grip.yaml"]], prep=_mkfile("grip.yaml", "")))
    add(Case("gripper_is_folder", P, "error", [["rank", ball, "--gripper", "{dir}"]]))
    add(Case("finger_material_unknown", P, "error", [["rank", ball, "--finger-material", "unobtainium"]]))
    add(Case("part_material_unknown", P, "error", [["rank", ball, "--part-material", "unobtainium"]]))
    add(Case("design_finger_material_unknown", P, "error", [[*design, "--part", ball, "--finger-material", "unobtainium", "--out", "{dir}/out"]]))
    add(Case("friction_pair_missing", P, "error", [["rank", ball, "--finger-material", "ptfe", "--part-material", "cardboard"]]))
    for cid, text in (("yaml_unknown_top_key", head + "colour: red\n"), ("yaml_unknown_nested_key", head + "grasp:\n  n_pointz: 100\n"),
                      ("yaml_unknown_part_key", head + "    colour: red\n"), ("yaml_unknown_material", head + "    material: unobtainium\n"),
                      ("yaml_wrong_type", head + "grasp:\n  n_points: many\n"), ("yaml_points_over_cap", head + "grasp:\n  n_points: 100000\n"),
                      ("yaml_pose_negative", head + "    pose: -1\n"), ("yaml_no_parts", "name: job\nparts: []\n"),
                      ("yaml_file_and_shape", head + "    shape: {kind: ball}\n"), ("yaml_missing_part_file", "name: job\nparts:\n  - name: p\n    file: nowhere.stl\n"),
                      ("yaml_list_top", "- a\n- b\n"), ("yaml_empty", ""), ("yaml_grasp_choice_range", head + "grasp_choice: {ball: 500}\n"),
                      ("yaml_order_wrong", head + "order: {left: [nothing]}\n")):
        add(Case(cid, P, "error", [[*design, "{dir}/job.yaml", "--out", "{dir}/out"]], prep=_yaml_case(text), check=check_absent("out")))
    add(Case("config_unknown_case_study", P, "error", [[*design, "case_study_9", "--out", "{dir}/out"]]))
    add(Case("config_and_part", P, "error", [[*design, "case_study_1", "--part", ball, "--out", "{dir}/out"]]))

    # ---- listed as fine: output folders
    P = "ok-output-folders"
    add(Case("out_exists_nonempty", P, "error", [[*design, "--part", ball, "--out", "{dir}/out"]], prep=_existing, check=_kept))
    add(Case("out_exists_empty", P, "ok", [[*design, "--part", ball, "--out", "{dir}/out"]], prep=lambda c: c.path("out").mkdir(), check=check_report()))
    add(Case("out_force_replaces", P, "ok", [[*design, "--part", ball, "--out", "{dir}/out", "--force"]], prep=_previous_design,
             check=_replaced, note="--force over an earlier design"))
    add(Case("out_force_foreign_folder", P, "either", [[*design, "--part", ball, "--out", "{dir}/out", "--force"]], prep=_existing,
             check=_replaced, note="--force over a folder that holds only a user's file: replaced, or refused and kept"))
    add(Case("out_nested_new_parents", P, "ok", [[*design, "--part", ball, "--out", "{dir}/a/b/c/out"]], check=check_report("a/b/c/out")))
    add(Case("concurrent_force", P, "either", [[*design, "--part", ball, "--out", "{dir}/out", "--force"]] * 2, mode="parallel",
             prep=_previous_design, check=_concurrent_check, timeout=120, note="two gafd design --force at once into a folder with an earlier design"))
    add(Case("kill_during_export", P, "ok", [[*design, "--part", ball, "--out", "{dir}/p/out"]], mode="kill", check=_after_kill,
             prep=lambda c: c.path("p").mkdir(), timeout=120, note="kill -9 while the export writes its temporary folder"))

    # ---- argument parser
    P = "ok-usage"
    for cid, argv in (("no_command", []), ("rank_no_part", ["rank"]), ("rank_points_text", ["rank", ball, "--points", "many"]),
                      ("rank_units_unknown", ["rank", ball, "--units", "furlong"]), ("unknown_command", ["frobnicate"]),
                      ("design_unknown_option", ["design", "--colour", "red"])):
        add(Case(cid, P, "usage", [argv]))
    return C


# ----------------------------------------------------------------------------- report


def table(results: list[Result]) -> str:
    cols = ["cases", "ok", "traceback", "hang", "wrong exit", "silent wrong", "code run", "n/a"]
    keys = ["ok", "traceback", "hang", "wrong_exit", "silent_wrong", "code_executed"]
    w = max(len(c) for c in CLASSES) + 2
    lines = [f"{'class':<{w}}" + "".join(f"{c:>13}" for c in cols)]
    tot = dict.fromkeys(keys + [NA], 0)
    for cls in CLASSES:
        rs = [r for r in results if r.cls == cls]
        if not rs:
            continue
        cnt = {k: sum(r.status == k for r in rs) for k in keys + [NA]}
        for k in cnt:
            tot[k] += cnt[k]
        n = len(rs) - cnt[NA]
        lines.append(f"{cls:<{w}}{n:>13}" + "".join(f"{cnt[k]:>13}" for k in keys + [NA]))
    n = sum(tot[k] for k in keys)
    lines.append(f"{'TOTAL':<{w}}{n:>13}" + "".join(f"{tot[k]:>13}" for k in keys + [NA]))
    return "\n".join(lines)


def before_after(before: dict, after: dict) -> str:
    """Per class ``before -> after`` of every status, from two ``--json`` files' documents."""
    keys = ["cases", "ok", "traceback", "hang", "wrong_exit", "silent_wrong", "code_executed", NA]
    heads = ["cases", "ok", "traceback", "hang", "wrong exit", "silent wrong", "code run", "n/a"]
    w = max(len(c) for c in CLASSES) + 2
    lines = [f"{'class':<{w}}" + "".join(f"{c:>13}" for c in heads)]
    bc, ac = before.get("classes", {}), after.get("classes", {})
    for cls in [*CLASSES, *(c for c in {**bc, **ac} if c not in CLASSES)]:
        if cls not in bc and cls not in ac:
            continue
        b, a = bc.get(cls, {}), ac.get(cls, {})
        lines.append(f"{cls:<{w}}" + "".join(f"{str(b.get(k, '-')) + ' > ' + str(a.get(k, '-')):>13}" for k in keys))
    bt, at = before.get("totals", {}), after.get("totals", {})
    lines.append(f"{'TOTAL':<{w}}" + "".join(f"{str(bt.get(k, '-')) + ' > ' + str(at.get(k, '-')):>13}" for k in keys))
    bs = {r["id"]: r["status"] for r in before.get("results", [])}
    worse = [r for r in after.get("results", []) if bs.get(r["id"]) == "ok" and r["status"] not in ("ok", NA)]
    if worse:
        lines.append("\nok before, not ok after:")
        lines += [f"  {r['status']:<13} {r['id']}: {r['detail']}" for r in worse]
    return "\n".join(lines)


def summary(results: list[Result]) -> dict:
    keys = list(STATUSES) + [NA]
    per = {}
    for cls in CLASSES:
        rs = [r for r in results if r.cls == cls]
        if rs:
            per[cls] = {"cases": sum(r.status != NA for r in rs), **{k: sum(r.status == k for r in rs) for k in keys}}
    tot = {k: sum(v[k] for v in per.values()) for k in ["cases", *keys]}
    return {"classes": per, "totals": tot}


def _git(repo: Path | None) -> dict:
    if repo is None:
        return {}
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
        branch = subprocess.run(["git", "-C", str(repo), "rev-parse", "--abbrev-ref", "HEAD"], capture_output=True, text=True, timeout=10).stdout.strip()
        return {"commit": head, "branch": branch, "dirty": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=None, help="comma-separated classes or class prefixes (e.g. 2-yaml,5)")
    ap.add_argument("--case", default=None, help="comma-separated case ids (prefixes) to run")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once (default 1)")
    ap.add_argument("--timeout", type=float, default=60.0,
                    help="CPU seconds after which a run is a hang (default 60; some cases set more; 3x + 30 s of wall time also is)")
    ap.add_argument("--json", type=Path, default=None, help="write every result and the table here")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--before", type=Path, default=None, help="a --json file of an earlier run: also print the table before > after")
    ap.add_argument("--show", type=Path, default=None, help="run nothing: print the table of this --json file (with --before: both)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder of inputs and outputs")
    ap.add_argument("--shared", type=Path, default=None, help="the shared data folder (default: ../shared beside the tree under test)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print each case as it finishes")
    args = ap.parse_args(argv)

    before = json.loads(args.before.read_text()) if args.before else None
    if args.show is not None:
        doc = json.loads(args.show.read_text())
        print(table([Result(**r) for r in doc["results"]]))
        if before is not None:
            print("\nbefore > after\n" + before_after(before, doc))
        return 0
    cases = build_cases()
    ids = [c.id for c in cases]
    assert len(set(ids)) == len(ids), "duplicate case ids"
    if args.only:
        want = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [w for w in want if not any(c.startswith(w) for c in CLASSES)]
        if unknown:
            ap.error(f"--only: no class starts with {unknown}; classes: {', '.join(CLASSES)}")
        cases = [c for c in cases if any(c.cls.startswith(w) for w in want)]
    if args.case:
        want = [s.strip() for s in args.case.split(",") if s.strip()]
        cases = [c for c in cases if any(c.id.startswith(w) for w in want)]
    if args.list:
        for c in cases:
            print(f"{c.cls:<20} {c.id:<36} {c.expect:<7} {c.note}")
        print(f"{len(cases)} cases ({sum(max(len(c.subs), 1) for c in cases)} with sub-cases)")
        return 0
    if args.json is not None:
        if args.json.is_dir() or not args.json.parent.is_dir():
            ap.error(f"--json {args.json}: must be a file in an existing folder")

    tmp = Path(tempfile.mkdtemp(prefix="gafd-reliability-"))
    h = Harness(tmp, args.timeout, args.verbose, args.shared)
    t0 = time.perf_counter()
    results: list[Result] = []
    lock = threading.Lock()
    n_total = sum(max(len(c.subs), 1) for c in cases)

    def one(case: Case) -> None:
        try:
            rs = h.run_case(case)
        except Exception as e:  # a bug of the harness: reported, never counted against the tool
            rs = [Result(case.id, case.cls, case.expect, NA, detail=f"harness error: {type(e).__name__}: {e}")]
        with lock:
            results.extend(rs)
            if args.verbose:
                for r in rs:
                    extra = f"  {r.detail}" if r.status != "ok" and r.detail else ""
                    print(f"[{len(results):>3}/{n_total}] {r.status:<13} {r.cls:<19} {r.id} ({r.wall_s:.1f} s){extra}", flush=True)

    try:
        # the slow cases first, so that --jobs 2 does not end on one of them
        slow = {"4-hang", "7-check-env", "1-checkpoint", "3-cache", "3-design-validate"}
        order = sorted(cases, key=lambda c: c.cls not in slow)
        if args.jobs > 1:
            with ThreadPoolExecutor(args.jobs) as ex:
                list(ex.map(one, order))
        else:
            for c in order:
                one(c)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = ru.ru_utime + ru.ru_stime
    rank = {c.id: i for i, c in enumerate(build_cases())}
    results.sort(key=lambda r: (list(CLASSES).index(r.cls), rank.get(r.id.split("/")[0], 0), r.id))

    print()
    print(table(results))
    bad = [r for r in results if r.status not in ("ok", NA)]
    if bad:
        print("\nnot ok:")
        for r in bad:
            print(f"  {r.status:<13} {r.id}: {r.detail}")
    na = [r for r in results if r.status == NA]
    if na:
        print("\nnot constructed here:")
        for r in na:
            print(f"  {r.id}: {r.detail}")
    print(f"\n{len(results)} results from {len(cases)} cases in {wall:.0f} s, {cpu:.0f} s of CPU in the subprocesses "
          f"(jobs {args.jobs}, hang limit {args.timeout:g} s)"
          + (f"; inputs kept in {tmp}" if args.keep else ""))
    if args.json is not None:
        doc = {"meta": {"tree": str(h.repo), **_git(h.repo), "python": sys.version.split()[0], "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                        "wall_s": round(wall, 1), "subprocess_cpu_s": round(cpu, 1), "jobs": args.jobs, "timeout_s": args.timeout, "euid": os.geteuid(),
                        "only": args.only, "case": args.case},
               **summary(results), "class_descriptions": CLASSES, "results": [r.to_dict() for r in results]}
        from gafd.io import write_json_atomic

        write_json_atomic(args.json, doc)
        print(f"wrote {args.json}")
    if before is not None:
        print("\nbefore > after (the classes and cases this run had)\n"
              + before_after(before, {**summary(results), "results": [r.to_dict() for r in results]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
