"""The simulated pick protocol: settle, descend, close, lift, hold, shake, pull.

Entry points: :func:`simulate_pick` (one trial), :func:`pick_robustness` (success rate over
randomly displaced starts), :func:`run_pick` (one trial on an already built :class:`PickScene`).

Judging (see :class:`~gafd.sim.setup.PickProtocol`): the part's pose is measured relative to the
fingers (the gripper base frame moved to the midpoint of the two jaws); the reference is the pose at
the end of ``grip`` (jaws closed and settled). ``slip_mm`` is the largest displacement of the part's
centre of mass from that reference and ``rotation_deg`` the largest rotation, over lift, hold and
the shakes; the pick succeeds when both stay within ``success_slip_mm`` / ``success_rot_deg`` AND
the part was gripped where the fingers were designed to grip it: at the grasp reference its centre
of mass lies within ``success_slip_mm`` of its designed position relative to the fingers and its
orientation within ``success_rot_deg`` of the designed one (``grasp_error_mm`` /
``grasp_error_deg``; ``PickProtocol.judge_grasp_offset``). A part held firmly but 10 mm off the
designed grasp is not a success of the designed fingers.
``holding_force_N`` is the downward pull (beyond gravity) at which the part, after the shakes,
slips ``pull_slip_mm`` (or rotates ``success_rot_deg``) relative to the fingers; 0 when the part
was already lost, ``pull_max_N`` (with ``phases['pull']['capped']``) when it never slipped.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gafd.errors import ConfigError
from gafd.sim.scene import MM, PickScene, SceneGeometry, build_scene
from gafd.sim.setup import G, PickProtocol, PickSetup

__all__ = ["PickResult", "pick_report", "pick_robustness", "run_pick", "simulate_pick"]

_JUDGED = ("lift", "hold", "shake_x", "shake_y", "shake_z")
#: steps between the slip checks inside a judged phase (``stop_on_failure``: a phase ends at the
#: first check past a tolerance; 25 steps = 50 ms at the default timestep)
_WATCH_STEPS = 25
_FRAMES = {"descend": "approach", "grip": "closed", "lift": "lifted", "shake_z": "after_shake"}


@dataclass
class PickResult:
    """Outcome of one simulated pick.

    Attributes:
        success: the part was gripped within the tolerances of its designed grasp pose and stayed
            within them relative to the fingers through lift, hold and shake.
        slip_mm: largest displacement of the part's centre of mass relative to the fingers over the
            judged phases (those that ran), mm.
        rotation_deg: largest rotation relative to the fingers over the judged phases, deg.
        holding_force_N: downward pull beyond gravity at which the held part slips, N (0 if lost
            before the pull, ``nan`` if no pull was run).
        approach_contact: a finger touched the part or the table before closing started.
        phases: per phase ``{"t_start_s", "t_end_s", "slip_mm", "rotation_deg", ...}``; slip and
            rotation are maxima within the phase, relative to the grasp reference (for ``pull``,
            relative to the pull's start); skipped phases have ``{"skipped": True}``.
        sim_time_s: simulated time, s.
        wall_time_s: wall time of the simulation (stepping and judging; not the scene build), s.
        build_time_s: wall time of building the collision geometry and compiling the model, s
            (0 when the scene was passed in).
        displacement_mm: (dx, dy) start displacement of the part in the gripper frame, mm.
        yaw_deg: start yaw of the part about the vertical through its centre of mass, deg.
        grasp_offset_mm: (3,) part centre of mass relative to the fingers at the grasp reference,
            minus its designed position, mm (how far off the design the part was gripped).
        render: ``{"backend", "files", "error"}`` when frames were requested, else ``None``.
        grasp_error_mm: norm of ``grasp_offset_mm``, mm (nan if the grip never happened).
        grasp_error_deg: rotation of the part at the grasp reference from its designed
            orientation, deg.
        failure: why the pick failed (``None`` on success): ``"gripped off the designed grasp
            ..."``, ``"slipped in <phase> ..."``.
    """

    success: bool
    slip_mm: float
    rotation_deg: float
    holding_force_N: float
    approach_contact: bool
    phases: dict[str, dict]
    sim_time_s: float
    wall_time_s: float
    build_time_s: float = 0.0
    displacement_mm: tuple[float, float] = (0.0, 0.0)
    yaw_deg: float = 0.0
    grasp_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    render: dict | None = None
    grasp_error_mm: float = float("nan")
    grasp_error_deg: float = float("nan")
    failure: str | None = None

    def to_dict(self) -> dict:
        """Plain JSON-able dict of every field."""
        d = dataclasses.asdict(self)
        d["displacement_mm"] = [float(v) for v in self.displacement_mm]
        d["grasp_offset_mm"] = [float(v) for v in self.grasp_offset_mm]
        return d


# ----------------------------------------------------------------------------- trajectories
def _cosine(p0: float, p1: float, n: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cosine move p0 -> p1 over n steps: (pos, vel, acc), each (n,), SI units."""
    T = n * dt
    t = (np.arange(n) + 1.0) * dt
    s = 0.5 * (1.0 - np.cos(np.pi * t / T))
    ds = 0.5 * np.pi / T * np.sin(np.pi * t / T)
    dds = 0.5 * (np.pi / T) ** 2 * np.cos(np.pi * t / T)
    h = p1 - p0
    return p0 + h * s, h * ds, h * dds


@dataclass
class _Phase:
    name: str
    base_pos: np.ndarray  # (n, 3) m, gripper frame offsets of the base joints
    base_vel: np.ndarray  # (n, 3) m/s
    base_acc: np.ndarray  # (n, 3) m/s^2
    jaw: np.ndarray  # (n,) jaw position target, m (+ closes)

    @property
    def n(self) -> int:
        return len(self.jaw)


def _steps(seconds: float, dt: float) -> int:
    return max(1, int(round(seconds / dt))) if seconds > 0 else 0


def _phases(protocol: PickProtocol, setup: PickSetup) -> list[_Phase]:
    p, dt = protocol, protocol.timestep_s
    h0 = p.approach_height_mm * MM
    hl = p.lift_mm * MM
    # approach and grip targets of the jaw joints (+ closes): an internal grasp starts closed and opens
    j_open = -setup.grip_sign * setup.open_clearance_mm * MM
    j_closed = setup.grip_sign * setup.stroke_mm / 4.0 * MM
    out: list[_Phase] = []

    def hold_at(name, n, pos, jaw):
        P = np.tile(np.asarray(pos, dtype=float), (n, 1))
        out.append(_Phase(name, P, np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, jaw)))

    def move_z(name, n, z0, z1, jaw):
        z, v, a = _cosine(z0, z1, n, dt)
        P, V, A = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        P[:, 2], V[:, 2], A[:, 2] = z, v, a
        out.append(_Phase(name, P, V, A, np.full(n, jaw)))

    hold_at("settle", _steps(p.settle_s, dt), (0, 0, h0), j_open)
    move_z("descend", _steps(p.descend_s, dt), h0, 0.0, j_open)
    n = _steps(p.close_s, dt)
    jaw = j_open + (j_closed - j_open) * (np.arange(n) + 1.0) / n
    out.append(_Phase("close", np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), jaw))
    hold_at("grip", _steps(p.grip_s, dt), (0, 0, 0), j_closed)
    move_z("lift", _steps(p.lift_s, dt), 0.0, hl, j_closed)
    hold_at("hold", _steps(p.hold_s, dt), (0, 0, hl), j_closed)
    for axis, name in enumerate(("shake_x", "shake_y", "shake_z")):
        A = p.shake_amplitude_mm[axis] * MM
        f = p.shake_freq_hz[axis]
        if A <= 0 or p.shake_cycles <= 0:
            continue
        n = _steps(p.shake_cycles / f, dt)
        t = (np.arange(n) + 1.0) * dt
        w = 2.0 * np.pi * f
        P, V, Acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        P[:, 2] = hl
        P[:, axis] += A * (1.0 - np.cos(w * t))
        V[:, axis] = A * w * np.sin(w * t)
        Acc[:, axis] = A * w * w * np.cos(w * t)
        out.append(_Phase(name, P, V, Acc, np.full(n, j_closed)))
    return out


# ----------------------------------------------------------------------------- judging
def _rel_pose(scene: PickScene, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Part pose relative to the fingers from recorded qpos rows.

    Args:
        Q: (n, nq) qpos history.

    Returns:
        ``(pos_mm, quat)``: (n, 3) part centre of mass in the finger frame (gripper axes, origin
        at the TCP when the base is at the grasp pose), mm; (n, 4) world quaternions (w, x, y, z).
    """
    ids = scene.ids
    pq, bq = ids["part_qpos"], ids["base_qpos"]
    p_world = Q[:, pq:pq + 3] / MM
    rel = (p_world - scene.tcp_mm) @ scene.R_grasp - Q[:, bq:bq + 3] / MM
    rel[:, 0] -= 0.5 * (Q[:, ids["jaw_left_qpos"]] - Q[:, ids["jaw_right_qpos"]]) / MM
    return rel, Q[:, pq + 3:pq + 7]


def _slip(rel: np.ndarray, quat: np.ndarray, rel0: np.ndarray, quat0: np.ndarray):
    """(n,) displacement (mm) and rotation (deg) from the reference pose."""
    d = np.linalg.norm(rel - rel0, axis=1)
    c = np.clip(np.abs(quat @ quat0) / np.linalg.norm(quat, axis=1) / np.linalg.norm(quat0), 0.0, 1.0)
    return d, np.degrees(2.0 * np.arccos(c))


# ----------------------------------------------------------------------------- running
def _initial_state(scene: PickScene, data, displacement_mm, yaw_deg, h0, j_open) -> None:
    import mujoco

    model, ids = scene.model, scene.ids
    mujoco.mj_resetData(model, data)
    pq = ids["part_qpos"]
    d = np.asarray(displacement_mm, dtype=float)
    pos = scene.com_mm + scene.R_grasp[:, 0] * d[0] + scene.R_grasp[:, 1] * d[1]
    data.qpos[pq:pq + 3] = pos * MM
    yaw = math.radians(yaw_deg)
    data.qpos[pq + 3:pq + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    bq = ids["base_qpos"]
    data.qpos[bq:bq + 3] = (0.0, 0.0, h0)
    data.qpos[ids["jaw_left_qpos"]] = j_open
    data.qpos[ids["jaw_right_qpos"]] = j_open
    mujoco.mj_forward(model, data)


def _contact_hit(data, finger: np.ndarray, target: np.ndarray) -> bool:
    """Whether any active contact pairs a finger geom with a target geom."""
    n = data.ncon
    if n == 0:
        return False
    g = data.contact.geom[:n]
    a, b = g[:, 0], g[:, 1]
    return bool(np.any((finger[a] & target[b]) | (finger[b] & target[a])))


class _PickRun:
    """One pick trial while it runs: the model's state, the trajectory ``Q`` and the verdicts.

    The phases of a trial, in order: :meth:`scripted_phases` (settle, descend, close, grip, lift,
    hold, shakes; slip judged against the pose at the end of ``grip``), :meth:`grasp_verdict`
    (the gripped pose against the designed one), :meth:`pull_test` (a rising downward force).
    """

    def __init__(self, scene: PickScene, p: PickProtocol, displacement_mm: tuple[float, float], yaw_deg: float,
                 render_dir: Path | str | None) -> None:
        import mujoco

        self.scene, self.p = scene, p
        self.model, self.ids = scene.model, scene.ids
        self.dt = p.timestep_s
        self.data = mujoco.MjData(self.model)
        self.phases = _phases(p, scene.setup)
        self.m_moving = p.base_mass_kg + 2.0 * p.jaw_mass_kg
        j_open = -scene.setup.grip_sign * scene.setup.open_clearance_mm * MM
        _initial_state(scene, self.data, displacement_mm, yaw_deg, p.approach_height_mm * MM, j_open)
        self.n_pull = _steps(p.pull_max_N / p.pull_rate_N_per_s, self.dt) if p.pull else 0
        n_total = sum(ph.n for ph in self.phases) + self.n_pull
        self.Q = np.empty((n_total + 1, self.model.nq))  # qpos after each step, row 0 the start
        self.Q[0] = self.data.qpos
        self.k = 1  # next row of Q
        self.finger = scene.finger_geom
        self.target = scene.part_geom.copy()
        self.target[scene.table_geom] = True
        self.recorder = None
        if render_dir is not None:
            from gafd.sim.render import FrameRecorder

            self.recorder = FrameRecorder(scene, Path(render_dir))
        self.approach_contact = False
        self.info: dict[str, dict] = {}
        self.ref: tuple[np.ndarray, np.ndarray] | None = None  # (rel (3,) mm, quat (4,)) after grip
        self.failed = False
        self.failure: str | None = None

    # ------------------------------------------------------------------ scripted phases
    def scripted_phases(self) -> None:
        """Run the scripted phases, judging slip after ``grip``; fills ``info``."""
        for ph in self.phases:
            if self.failed and self.p.stop_on_failure and ph.name in _JUDGED:
                self.info[ph.name] = {"skipped": True}
                continue
            watch = self.p.stop_on_failure and self.ref is not None and ph.name in _JUDGED
            k0 = self._step_phase(ph, watch)
            self.info[ph.name] = {"t_start_s": (k0 - 1) * self.dt, "t_end_s": (self.k - 1) * self.dt}
            if self.k - k0 < ph.n:
                self.info[ph.name]["stopped_early"] = True
            if ph.name == "grip":
                rel, quat = _rel_pose(self.scene, self.Q[self.k - 1:self.k])
                self.ref = (rel[0], quat[0])
            if self.ref is not None and ph.name != "close":
                self._judge_slip(ph.name, k0)
            if ph.name.startswith("shake"):
                self._shake_accel(ph.name, k0)
            if self.recorder is not None and ph.name in _FRAMES:
                self.recorder.capture(_FRAMES[ph.name], self.data)
        self.info.setdefault("settle", {})["approach_contact"] = self.approach_contact

    def _step_phase(self, ph: _Phase, watch: bool = False) -> int:
        """Step through ``ph``'s commands (recording ``Q``, watching approach contact); its first row.

        With ``watch`` (a judged phase, the grasp reference taken), the slip is checked every
        :data:`_WATCH_STEPS` steps and the phase ends at the first check past
        ``success_slip_mm`` / ``success_rot_deg``: the pick has failed there whatever follows
        (the verdict, the failing phase and the holding force, 0, are those of the whole phase;
        only that phase's ``slip_mm`` / ``rotation_deg`` maxima stop at the check)."""
        import mujoco

        ids, ctrl, step, model, data = self.ids, self.data.ctrl, mujoco.mj_step, self.model, self.data
        a_p, a_v, a_ff = ids["act_base_p"], ids["act_base_v"], ids["act_base_ff"]
        C = np.zeros((ph.n, model.nu))
        C[:, a_p:a_p + 3] = ph.base_pos
        C[:, a_v:a_v + 3] = ph.base_vel
        C[:, a_ff:a_ff + 3] = ph.base_acc * self.m_moving
        C[:, ids["act_grip_left"]] = ph.jaw
        C[:, ids["act_grip_right"]] = ph.jaw
        k0 = k = self.k
        Q = self.Q
        check = ph.name in ("settle", "descend")
        for i in range(ph.n):
            ctrl[:] = C[i]
            step(model, data)
            Q[k] = data.qpos
            k += 1
            if check and not self.approach_contact:
                self.approach_contact = _contact_hit(data, self.finger, self.target)
            if watch and (i + 1) % _WATCH_STEPS == 0 and self._past_tolerance(k - _WATCH_STEPS, k):
                break
        self.k = k
        return k0

    def _past_tolerance(self, a: int, b: int) -> bool:
        """Whether the part's slip or rotation over rows ``a:b`` of ``Q`` passes the success
        tolerances (the test of :meth:`_judge_slip`)."""
        assert self.ref is not None
        rel, quat = _rel_pose(self.scene, self.Q[a:b])
        s, r = _slip(rel, quat, *self.ref)
        return bool(s.max() > self.p.success_slip_mm or r.max() > self.p.success_rot_deg)

    def _judge_slip(self, name: str, k0: int) -> None:
        """Slip and rotation over rows ``k0:k`` against the reference; a judged phase may fail."""
        assert self.ref is not None
        p = self.p
        rel, quat = _rel_pose(self.scene, self.Q[k0:self.k])
        s, r = _slip(rel, quat, *self.ref)
        self.info[name]["slip_mm"] = float(s.max())
        self.info[name]["rotation_deg"] = float(r.max())
        if name in _JUDGED and (s.max() > p.success_slip_mm or r.max() > p.success_rot_deg):
            if not self.failed:
                self.failure = (f"slipped in {name}: {s.max():.2f} mm, {r.max():.2f} deg relative "
                                "to the fingers")
            self.failed = True

    def _shake_accel(self, name: str, k0: int) -> None:
        """Measured and commanded peak acceleration of a shake phase, g."""
        axis = "xyz".index(name[-1])
        bq = self.ids["base_qpos"] + axis
        x = self.Q[k0 - 1:self.k, bq]
        acc = np.diff(x, 2) / (self.dt * self.dt) if len(x) > 2 else np.zeros(1)
        self.info[name]["peak_accel_g"] = float(np.max(np.abs(acc)) / G)
        self.info[name]["commanded_peak_accel_g"] = float(self.p.shake_peak_accel_g[axis])

    # ------------------------------------------------------------------ verdicts
    def grasp_verdict(self) -> tuple[tuple[float, float, float], float, float, bool]:
        """(grasp offset (3,) mm, error mm, error deg, off the designed grasp) of the gripped pose."""
        grasp_offset = (0.0, 0.0, 0.0)
        g_err_mm = g_err_deg = float("nan")
        ref, p, scene = self.ref, self.p, self.scene
        if ref is not None:
            designed = (scene.com_mm - scene.tcp_mm) @ scene.R_grasp
            grasp_offset = tuple(float(v) for v in (ref[0] - designed))
            g_err_mm = float(np.linalg.norm(ref[0] - designed))
            q = np.asarray(ref[1], dtype=float)
            g_err_deg = float(np.degrees(2.0 * np.arccos(np.clip(abs(q[0]) / np.linalg.norm(q), 0.0, 1.0))))
            self.info["grip"]["grasp_error_mm"] = g_err_mm
            self.info["grip"]["grasp_error_deg"] = g_err_deg
        off_grasp = p.judge_grasp_offset and ref is not None and (
            g_err_mm > p.success_slip_mm or g_err_deg > p.success_rot_deg)
        if off_grasp and self.failure is None:
            self.failure = (f"gripped off the designed grasp: {g_err_mm:.2f} mm, {g_err_deg:.2f} deg from the "
                            "designed pose relative to the fingers")
        if ref is None:
            self.failure = "no grip phase ran"
        return grasp_offset, g_err_mm, g_err_deg, bool(off_grasp)

    def pull_test(self) -> float:
        """The pull test after the scripted phases: the holding force, N (nan without a pull)."""
        p, info = self.p, self.info
        if not p.pull:
            return float("nan")
        if self.failed:
            info["pull"] = {"skipped": True, "force_N": 0.0, "reason": "part lost before the pull"}
            return 0.0
        import mujoco

        ids, data, model, Q, dt = self.ids, self.data, self.model, self.Q, self.dt
        step = mujoco.mj_step
        pb = ids["part_body"]
        a_p = ids["act_base_p"]
        Cp = np.zeros(model.nu)
        Cp[a_p:a_p + 3] = (0.0, 0.0, p.lift_mm * MM)
        Cp[ids["act_grip_left"]] = Cp[ids["act_grip_right"]] = self.phases[-1].jaw[-1]
        data.ctrl[:] = Cp
        k = self.k
        rel0, quat0 = _rel_pose(self.scene, Q[k - 1:k])
        rel0, quat0 = rel0[0], quat0[0]
        k0 = k
        n_pull = self.n_pull
        forces = p.pull_rate_N_per_s * (np.arange(n_pull) + 1.0) * dt
        slipped_at = -1
        chunk = max(1, int(round(0.01 / dt)))
        for i in range(n_pull):
            data.xfrc_applied[pb, 2] = -forces[i]
            step(model, data)
            Q[k] = data.qpos
            k += 1
            if (i + 1) % chunk == 0 or i == n_pull - 1:
                a = k - min(chunk, i + 1)
                rel, quat = _rel_pose(self.scene, Q[a:k])
                s, r = _slip(rel, quat, rel0, quat0)
                bad = np.nonzero((s > p.pull_slip_mm) | (r > p.success_rot_deg))[0]
                if len(bad):
                    slipped_at = (a - k0) + int(bad[0])
                    break
        self.k = k
        data.xfrc_applied[pb, :] = 0.0
        rel, quat = _rel_pose(self.scene, Q[k0:k])
        s, r = _slip(rel, quat, rel0, quat0)
        capped = slipped_at < 0
        holding = float(p.pull_max_N if capped else forces[max(slipped_at - 1, 0)])
        info["pull"] = {
            "t_start_s": (k0 - 1) * dt, "t_end_s": (k - 1) * dt, "force_N": holding,
            "capped": capped, "slip_mm": float(s.max()), "rotation_deg": float(r.max()),
            "total_with_gravity_N": holding + self.scene.setup.part_mass_kg * G,
        }
        return holding


def run_pick(
    scene: PickScene,
    protocol: PickProtocol | None = None,
    *,
    displacement_mm: tuple[float, float] = (0.0, 0.0),
    yaw_deg: float = 0.0,
    render_dir: Path | str | None = None,
) -> PickResult:
    """Run one pick trial on a built scene (see :func:`simulate_pick`).

    ``protocol`` defaults to the scene's; only its timing/judging fields may differ from the
    scene's (contact and actuator parameters are compiled into the model).
    """
    p = protocol or scene.protocol
    p.validate()
    if p.timestep_s != scene.protocol.timestep_s:
        raise ConfigError(
            "run_pick: protocol.timestep_s differs from the scene's; rebuild the scene "
            "(build_scene) with this protocol."
        )
    t_wall0 = time.perf_counter()
    run = _PickRun(scene, p, displacement_mm, yaw_deg, render_dir)
    run.scripted_phases()
    info = run.info
    judged = [info[n] for n in _JUDGED if n in info and "slip_mm" in info[n]]
    slip = max((d["slip_mm"] for d in judged), default=float("nan"))
    rot = max((d["rotation_deg"] for d in judged), default=float("nan"))
    grasp_offset, g_err_mm, g_err_deg, off_grasp = run.grasp_verdict()
    success = bool(judged) and not run.failed and not off_grasp
    holding = run.pull_test()
    render = run.recorder.report() if run.recorder is not None else None
    return PickResult(
        success=success,
        slip_mm=float(slip),
        rotation_deg=float(rot),
        holding_force_N=float(holding),
        approach_contact=bool(run.approach_contact),
        phases=info,
        sim_time_s=(run.k - 1) * p.timestep_s,
        wall_time_s=time.perf_counter() - t_wall0,
        displacement_mm=(float(displacement_mm[0]), float(displacement_mm[1])),
        yaw_deg=float(yaw_deg),
        grasp_offset_mm=grasp_offset,
        render=render,
        grasp_error_mm=g_err_mm,
        grasp_error_deg=g_err_deg,
        failure=None if success else run.failure,
    )


def simulate_pick(
    setup: PickSetup,
    protocol: PickProtocol | None = None,
    *,
    displacement_mm: tuple[float, float] = (0.0, 0.0),
    yaw_deg: float = 0.0,
    render_dir: Path | str | None = None,
    geometry: SceneGeometry | None = None,
) -> PickResult:
    """Simulate one pick of ``setup``'s part with its fingers (MuJoCo).

    Args:
        setup: part (world frame, mm), fingers (gripper frame at the grasp, mm), grasp frame and
            gripper parameters.
        protocol: phases, tolerances and contact parameters (defaults: :class:`PickProtocol`).
        displacement_mm: (dx, dy) start displacement of the part from its designed pose along the
            gripper x (closing axis) and y axes, mm.
        yaw_deg: start rotation of the part about the vertical through its centre of mass, deg.
        render_dir: if given, PNG frames (approach, closed, lifted, after_shake) are written
            there; rendering problems are reported in ``result.render``, never raised.
        geometry: pre-built collision geometry (else built, through the disk cache).

    Returns:
        :class:`PickResult`; ``build_time_s`` holds the geometry + compile time.
    """
    protocol = protocol or PickProtocol()
    scene = build_scene(setup, protocol, geometry)
    result = run_pick(scene, protocol, displacement_mm=displacement_mm, yaw_deg=yaw_deg,
                      render_dir=render_dir)
    result.build_time_s = scene.build_time_s
    return result


def pick_report(
    setup: PickSetup,
    protocol: PickProtocol,
    *,
    render_dir: Path | str | None = None,
    robustness_trials: int = 0,
    seed: int = 0,
) -> dict:
    """The ``sim`` block of one part in a design report: one pick, the scene's geometry and,
    with ``robustness_trials``, the displaced-start trials (the scene is built once).

    Returns:
        The :class:`PickResult` as a dict, plus ``geometry`` (piece counts, build and compile
        time) and, when ``robustness_trials``, ``robustness`` (:func:`pick_robustness` without
        ``results``, which go to ``robustness["trials_detail"]``).
    """
    scene = build_scene(setup, protocol)
    result = run_pick(scene, protocol, render_dir=render_dir)
    result.build_time_s = scene.build_time_s
    res = result.to_dict()
    res["geometry"] = scene.geometry.summary() | {"compile_time_s": scene.compile_time_s}
    if robustness_trials:
        rob = pick_robustness(setup, protocol, trials=robustness_trials, seed=seed, scene=scene)
        res["robustness"] = {k: v for k, v in rob.items() if k != "results"}
        res["robustness"]["trials_detail"] = rob["results"]
    return res


def pick_robustness(
    setup: PickSetup,
    protocol: PickProtocol | None = None,
    *,
    trials: int = 8,
    max_shift_mm: float = 2.0,
    max_yaw_deg: float = 5.0,
    seed: int | np.random.Generator = 0,
    pull: bool = False,
    scene: PickScene | None = None,
) -> dict:
    """Success rate of the pick when the part starts displaced from its designed pose.

    Each trial draws a shift uniformly in the disc of radius ``max_shift_mm`` (gripper x-y plane)
    and a yaw uniformly in ``[-max_yaw_deg, max_yaw_deg]``; the scene is built once.
    Deterministic for a given seed.

    Args:
        setup, protocol: as :func:`simulate_pick`.
        trials: number of trials.
        max_shift_mm: largest start shift, mm.
        max_yaw_deg: largest start yaw, deg.
        seed: seed or ``numpy.random.Generator``.
        pull: also run the pull test in each trial (slower).
        scene: an already built scene of ``setup`` and ``protocol`` (else built here).

    Returns:
        ``{"success_rate", "n_success", "trials", "max_shift_mm", "max_yaw_deg", "seed",
        "build_time_s", "wall_time_s", "results": [ {displacement_mm, yaw_deg, success, slip_mm,
        rotation_deg, holding_force_N, approach_contact, grasp_error_mm, grasp_error_deg,
        failure}, ... ]}``.
    """
    if trials < 1:
        raise ConfigError(f"pick_robustness: trials={trials!r} must be >= 1.")
    if max_shift_mm < 0 or max_yaw_deg < 0:
        raise ConfigError("pick_robustness: max_shift_mm and max_yaw_deg must be >= 0.")
    protocol = protocol or PickProtocol()
    run_protocol = dataclasses.replace(protocol, pull=pull)
    t0 = time.perf_counter()
    if scene is None:
        scene = build_scene(setup, protocol)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    r = max_shift_mm * np.sqrt(rng.random(trials))
    phi = 2.0 * np.pi * rng.random(trials)
    shifts = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    yaws = max_yaw_deg * (2.0 * rng.random(trials) - 1.0)
    rows = []
    for d, yaw in zip(shifts, yaws):
        res = run_pick(scene, run_protocol, displacement_mm=(float(d[0]), float(d[1])),
                       yaw_deg=float(yaw))
        rows.append({
            "displacement_mm": [float(d[0]), float(d[1])], "yaw_deg": float(yaw),
            "success": res.success, "slip_mm": res.slip_mm, "rotation_deg": res.rotation_deg,
            "holding_force_N": res.holding_force_N, "approach_contact": res.approach_contact,
            "grasp_error_mm": res.grasp_error_mm, "grasp_error_deg": res.grasp_error_deg,
            "failure": res.failure,
        })
    n_ok = sum(int(x["success"]) for x in rows)
    return {
        "success_rate": n_ok / trials, "n_success": n_ok, "trials": trials,
        "max_shift_mm": float(max_shift_mm), "max_yaw_deg": float(max_yaw_deg),
        "seed": seed if isinstance(seed, int) else None,
        "build_time_s": scene.build_time_s, "wall_time_s": time.perf_counter() - t0,
        "results": rows,
    }
