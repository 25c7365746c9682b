"""Helper processes that write a design's STEP file and pictures beside the main process.

``gafd design`` spends about as long after the design as on it: the STEP writer (importing
OpenCascade alone takes ~0.6-1 s) and five matplotlib pictures (~0.35 s importing matplotlib, then
~0.2-0.3 s each). None of that needs the main process, and on a machine with two cores the
second one idles while the design runs. An :class:`ExportPool` forks its workers when it is made,
before the design: each imports what its jobs need (OpenCascade for the STEP worker, matplotlib
and :mod:`gafd.render` for the picture workers) while the main process designs; after the
design the jobs run on the workers, beside the main process's own exports (STL, 3MF, GLB, HTML).
On a busy machine (no idle core besides the main process's, :func:`default_workers`) only the
STEP worker is forked and the pictures are drawn in the main process, as before: parallel
workers would win nothing there and each would import matplotlib again.

A job is a module-level function and picklable arguments (meshes travel as arrays, see
:func:`portable_mesh`); it returns a picklable value. The pool runs the jobs it has no worker for
in the calling process, when their result is asked for: with no ``fork`` (Windows) or no worker
the export is what it was, in one process. A worker that dies (killed, out of memory) has its
picture job run in the calling process instead; a STEP job's caller is told
(:class:`HelperDied`). A pool serves one export: :meth:`ExportPool.close` ends the workers (the
caller's ``with`` block, or :func:`gafd.export.write_design` when it is done).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ExportPool", "HelperDied", "HelperError", "HelperTimeout", "busy_cores", "default_workers",
           "mesh_from_portable", "portable_mesh"]

#: modules a worker imports before its first job, by what it is for
WARM_MODULES: dict[str, tuple[str, ...]] = {
    "step": ("OCP.BRep", "OCP.BRepBuilderAPI", "OCP.STEPControl", "OCP.TopoDS", "OCP.gp", "OCP.IFSelect", "OCP.Interface"),
    "picture": ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.collections", "gafd.render"),
}


class HelperError(RuntimeError):
    """A job raised in a worker: ``kind`` (the exception's type name), ``message``, ``trace``."""

    def __init__(self, kind: str, message: str, trace: str) -> None:
        super().__init__(f"{kind}: {message}\n(in an export helper process)\n{trace}")
        self.kind, self.message, self.trace = kind, message, trace


class HelperDied(RuntimeError):
    """The worker running a job ended without answering (``status``: its exit status)."""

    def __init__(self, status: int) -> None:
        super().__init__(f"the export helper process ended with status {status}")
        self.status = status


class HelperTimeout(RuntimeError):
    """A job ran longer than its ``timeout_s``; its worker was stopped."""


def busy_cores() -> float:
    """How many other tasks want a core now: the runnable tasks of ``/proc/loadavg`` (an
    instant's count, so the runs just before this one do not count) less this process; the
    1-minute load average where there is no ``/proc``."""
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
        return float(max(0, running - 1))
    except (OSError, ValueError, IndexError):
        try:
            return float(os.getloadavg()[0])
        except (OSError, AttributeError):
            return 0.0


def default_workers(step: bool) -> int:
    """How many workers :class:`ExportPool` forks by default.

    Two (a STEP-and-picture worker and a picture worker) when this process may use two cores or
    more and, besides the one it designs on, at least one is idle (:func:`busy_cores`): the jobs
    then run on cores that would otherwise wait. On a busy machine (or one core) parallel workers
    win nothing and each would import matplotlib again, so one: the STEP worker (``step``;
    OpenCascade holds the GIL, so it is a process either way), the pictures drawn by the caller;
    else none. 0 where ``os.fork`` is missing. The files written are the same whatever the count.
    """
    if not hasattr(os, "fork"):
        return 0
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    if cores >= 2 and cores - 1 - busy_cores() >= 1.0:
        return 2
    return 1 if step else 0


def portable_mesh(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices (n, 3), faces (m, 3), face_normals (m, 3))`` of a trimesh mesh: what a job
    sends to a worker instead of the mesh object (whose caches may hold what cannot be pickled)."""
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.asarray(mesh.face_normals)


def mesh_from_portable(data: tuple[np.ndarray, np.ndarray, np.ndarray]):
    """The mesh of :func:`portable_mesh` again (same vertices, faces and face normals)."""
    import trimesh

    v, f, n = data
    return trimesh.Trimesh(vertices=v, faces=f, face_normals=n, process=False)


@dataclass(eq=False)
class Job:
    """One submitted job: its function, arguments, what it needs (``"step"`` or ``"picture"``),
    its time limit, and, once done, its ``value`` or ``error``."""

    fn: Callable[..., Any]
    args: tuple
    kind: str
    timeout_s: float | None = None
    done: bool = False
    value: Any = None
    error: BaseException | None = None
    started: float | None = None


@dataclass(eq=False)
class _Worker:
    pid: int
    conn: Any  # multiprocessing.connection.Connection
    kinds: frozenset[str]
    job: Job | None = None
    status: int | None = None


@dataclass(eq=False)
class ExportPool:
    """Forked workers for the slow exports of one design (see the module docstring).

    Args:
        step: one worker imports OpenCascade for a STEP job (pass True only when the ``step``
            extra is installed and a STEP file will be written).
        pictures: the workers import matplotlib for picture jobs; False: picture jobs run in the
            calling process.
        workers: how many to fork (default :func:`default_workers`, by the idle cores); 0: every
            job runs in the calling process. With one worker and ``step``, that worker is the
            STEP worker only (the pictures are drawn in the calling process).
    """

    step: bool = False
    pictures: bool = True
    workers: int | None = None
    _workers: list[_Worker] = field(default_factory=list, init=False)
    _queue: list[Job] = field(default_factory=list, init=False)
    _closed: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        n = default_workers(self.step) if self.workers is None else int(self.workers)
        if not hasattr(os, "fork"):
            n = 0
        roles: list[frozenset[str]] = []
        for i in range(n):
            kinds = set()
            if i == 0 and self.step:
                kinds.add("step")
            if self.pictures and not (n == 1 and self.step):
                kinds.add("picture")
            if kinds:
                roles.append(frozenset(kinds))
        for kinds in roles:
            self._fork(kinds)

    # ---------------------------------------------------------------------------------- workers
    def _fork(self, kinds: frozenset[str]) -> None:
        from multiprocessing import Pipe

        mine, theirs = Pipe(duplex=True)
        pid = os.fork()
        if pid == 0:  # the worker: never returns into the caller's code
            code = 0
            try:
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
                mine.close()
                for w in self._workers:  # the other workers' pipe ends: theirs to close, not ours to hold
                    with contextlib.suppress(OSError):
                        w.conn.close()
                _serve(theirs, kinds)
            except BaseException:  # noqa: BLE001 - a worker leaves quietly, its caller notices
                code = 1
            finally:
                os._exit(code)
        theirs.close()
        self._workers.append(_Worker(pid, mine, kinds))

    def _reap(self, w: _Worker, kill: bool) -> None:
        if w.status is not None:
            return
        with contextlib.suppress(OSError):
            w.conn.close()
        if kill:
            with contextlib.suppress(OSError):
                os.kill(w.pid, signal.SIGKILL)
        try:
            _, st = os.waitpid(w.pid, 0)
            w.status = os.waitstatus_to_exitcode(st)
        except ChildProcessError:
            w.status = -1

    def _lost(self, w: _Worker) -> None:
        """``w`` answered nothing (EOF): reap it; its job runs here (a picture) or fails (STEP)."""
        self._reap(w, kill=True)
        job, w.job = w.job, None
        self._workers.remove(w)
        if job is not None:
            if job.kind == "picture":
                self._run_here(job)
            else:
                job.done, job.error = True, HelperDied(w.status if w.status is not None else -1)

    # ---------------------------------------------------------------------------------- jobs
    def submit(self, fn: Callable[..., Any], *args: Any, kind: str = "picture", timeout_s: float | None = None) -> Job:
        """Queue ``fn(*args)`` (``kind``: ``"step"`` or ``"picture"``); it starts at once on an
        idle worker that has what it needs, else when one is free, else (no such worker) in the
        calling process when :meth:`result` asks for it."""
        if self._closed:
            raise RuntimeError("ExportPool.submit: the pool is closed")
        job = Job(fn, args, kind, timeout_s)
        self._queue.append(job)
        self._dispatch()
        return job

    def _dispatch(self) -> None:
        for job in list(self._queue):
            idle = [w for w in self._workers if w.job is None and job.kind in w.kinds]
            if not idle:
                continue
            w = min(idle, key=lambda x: len(x.kinds))  # keep the STEP worker for a STEP job when another will do
            try:
                w.conn.send((job.fn, job.args))
            except (OSError, ValueError):
                self._lost(w)
                continue
            self._queue.remove(job)
            job.started, w.job = time.monotonic(), job

    def _run_here(self, job: Job) -> None:
        try:
            job.value = job.fn(*job.args)
        except Exception as e:  # noqa: BLE001 - handed to whoever asks for the result
            job.error = e
        job.done = True

    def result(self, job: Job) -> Any:
        """Wait for ``job`` and return its value.

        Raises:
            HelperError: it raised in a worker (the exception's type, message and traceback).
            HelperDied: its worker ended without answering (a STEP job; a picture job is run here).
            HelperTimeout: it ran past its ``timeout_s``; its worker was stopped.
            Exception: it raised when run in the calling process (as it was raised).
        """
        from multiprocessing.connection import wait

        while not job.done:
            self._dispatch()
            if job in self._queue and not any(job.kind in w.kinds for w in self._workers):
                self._queue.remove(job)
                self._run_here(job)
                break
            busy = {w.conn: w for w in self._workers if w.job is not None}
            if not busy:  # every able worker idle yet the job still queued: dispatch failed, run here
                if job in self._queue:
                    self._queue.remove(job)
                    self._run_here(job)
                continue
            limit = None
            mine = next((w for w in busy.values() if w.job is job), None)
            if mine is not None and job.timeout_s is not None and job.started is not None:
                limit = max(0.0, job.started + job.timeout_s - time.monotonic())
                if limit == 0.0:
                    self._reap(mine, kill=True)
                    self._workers.remove(mine)
                    mine.job = None
                    job.done, job.error = True, HelperTimeout(f"the job took more than {job.timeout_s:.0f} s and was stopped")
                    break
            for conn in wait(list(busy), timeout=limit):
                w = busy[conn]
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    self._lost(w)
                    continue
                done, w.job = w.job, None
                assert done is not None
                if msg[0] == "ok":
                    done.value = msg[1]
                else:
                    done.error = HelperError(*msg[1:])
                done.done = True
        if job.error is not None:
            raise job.error
        return job.value

    def close(self) -> None:
        """Stop the workers (at once: one still importing, or running a job nobody will ask
        for, has nothing to finish) and reap them. Idempotent."""
        self._closed = True
        self._queue.clear()
        for w in self._workers:
            self._reap(w, kill=True)
        self._workers.clear()

    def __enter__(self) -> ExportPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pids(self) -> Sequence[int]:
        """The process ids of the live workers."""
        return [w.pid for w in self._workers]


def _serve(conn, kinds: frozenset[str]) -> None:
    """A worker's loop: import what ``kinds`` needs, then run jobs until the pipe closes."""
    import importlib

    for kind in sorted(kinds):
        for mod in WARM_MODULES.get(kind, ()):
            with contextlib.suppress(ImportError):
                importlib.import_module(mod)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            msg: tuple = ("ok", fn(*args))
        except Exception as e:  # noqa: BLE001 - reported to the caller
            msg = ("err", type(e).__name__, str(e), traceback.format_exc())
        conn.send(msg)
