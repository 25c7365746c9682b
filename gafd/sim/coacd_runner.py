"""CoACD (approximate convex decomposition) run under a wall-clock limit, in a helper process.

CoACD occasionally runs for minutes on an unlucky mesh (seen once in ~100 training episodes: more
than 4 minutes on one finger region) and a C call cannot be interrupted, so each run goes to a
helper process (``_coacd_worker.py``) with a wall-clock limit, ``$GAFD_COACD_TIMEOUT_S`` (default
30 s; 0 runs CoACD in this process, unbounded). On a timeout the helper is killed and the
component is decomposed again with a 3x coarser threshold, then, if that times out as well,
replaced by its convex hull; each fallback is warned about and recorded by the
:class:`CoacdRunner` that ran it (:meth:`CoacdRunner.fallbacks`, the last ``max_fallbacks``).

The helper process belongs to a :class:`CoacdRunner`; :func:`default_coacd_runner` is the
process-wide one (its helper is killed at exit). All lengths are millimetres.

This module is not named ``coacd.py``: the worker runs as a script from this folder, where a
``coacd.py`` would shadow the ``coacd`` package it imports.
"""

from __future__ import annotations

import atexit
import functools
import os
import pickle
import selectors
import struct
import subprocess
import sys
import threading
import time
import warnings
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gafd.errors import ConfigError
from gafd.sim.decomposition import DecompositionSettings
from gafd.sim.pieces import is_convex

__all__ = ["CoacdRunner", "coacd_fallbacks", "coacd_timeout_s", "default_coacd_runner", "run_coacd"]

#: what one piece list from CoACD is: (vertices (V, 3) float64 mm, faces (F, 3) or None)
Parts = list[tuple[np.ndarray, "np.ndarray | None"]]


def coacd_timeout_s() -> float:
    """Wall-clock limit of one CoACD run, s (``$GAFD_COACD_TIMEOUT_S``, default 30; 0: none)."""
    raw = os.environ.get("GAFD_COACD_TIMEOUT_S", "30")
    try:
        v = float(raw)
    except ValueError:
        raise ConfigError(f"GAFD_COACD_TIMEOUT_S must be a number of seconds, got {raw!r}") from None
    if not (v >= 0 and np.isfinite(v)):
        raise ConfigError(f"GAFD_COACD_TIMEOUT_S must be a finite number >= 0, got {raw!r}")
    return v




def _coacd_in_process(vertices: np.ndarray, faces: np.ndarray, kwargs: dict[str, Any]) -> Parts:
    """One CoACD run in this process (unbounded)."""
    import coacd

    coacd.set_log_level("error")
    out = coacd.run_coacd(coacd.Mesh(vertices, faces), **kwargs)
    return [(np.asarray(v, dtype=np.float64), np.asarray(f)) for v, f in out]


class _HelperProcess:
    """A CoACD helper process (``_coacd_worker.py``) spoken to over pipes."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("_coacd_worker.py"))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")},
        )

    def alive(self) -> bool:
        """Whether the process is still running."""
        return self.proc.poll() is None

    def run(self, payload: bytes, timeout: float) -> Any:
        """The answer, or None when it did not come within ``timeout`` s."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(struct.pack("<Q", len(payload)) + payload)
        self.proc.stdin.flush()
        fd = self.proc.stdout.fileno()
        sel = selectors.DefaultSelector()
        sel.register(fd, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        buf = b""
        need = 8
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    return None
                chunk = os.read(fd, 1 << 20)
                if not chunk:
                    raise RuntimeError("the CoACD helper process died")
                buf += chunk
                if need == 8 and len(buf) >= 8:
                    need = 8 + struct.unpack("<Q", buf[:8])[0]
                if need > 8 and len(buf) >= need:
                    return pickle.loads(buf[8:need])
        finally:
            sel.close()

    def kill(self) -> None:
        """Kill the process and close its pipes."""
        try:
            self.proc.kill()
            self.proc.wait(timeout=5)
        except Exception:  # pragma: no cover
            pass
        for fh in (self.proc.stdin, self.proc.stdout):
            try:
                if fh is not None:
                    fh.close()
            except Exception:  # pragma: no cover
                pass


class CoacdRunner:
    """Runs CoACD with a wall-clock limit in a helper process it owns; records the fallbacks.

    The helper starts on the first bounded run and is reused; it is killed on a timeout (a fresh
    one serves the next run), by :meth:`close`, and at interpreter exit.

    Args:
        max_fallbacks: how many fallback records :meth:`fallbacks` keeps (the most recent).
    """

    def __init__(self, max_fallbacks: int = 256) -> None:
        if int(max_fallbacks) < 0:
            raise ConfigError(f"CoacdRunner: max_fallbacks must be >= 0, got {max_fallbacks}")
        self._lock = threading.Lock()
        self._helper: _HelperProcess | None = None
        self._atexit = False
        self._fallbacks: deque[dict[str, Any]] = deque(maxlen=int(max_fallbacks))
        self._n_fallbacks = 0

    def fallbacks(self) -> list[dict[str, Any]]:
        """The most recent runs that hit the limit: dicts (faces, threshold, used, timeout_s)."""
        with self._lock:
            return list(self._fallbacks)

    @property
    def n_fallbacks(self) -> int:
        """How many runs hit the limit since this runner was made (not bounded by ``max_fallbacks``)."""
        return self._n_fallbacks

    def close(self) -> None:
        """Kill the helper process, if any (a later run starts a new one)."""
        h, self._helper = self._helper, None
        if h is not None:
            h.kill()

    def run(self, vertices: np.ndarray, faces: np.ndarray, kwargs: dict[str, Any], timeout: float) -> Parts | None:
        """CoACD on one mesh with a wall-clock limit of ``timeout`` s (0: in this process, unbounded).

        Returns:
            CoACD's pieces, or ``None`` when it ran out of time (the helper is then killed).

        Raises:
            RuntimeError: CoACD failed, or the helper died twice in a row.
        """
        if timeout <= 0:
            return _coacd_in_process(vertices, faces, kwargs)
        payload = pickle.dumps((vertices, faces, kwargs), protocol=pickle.HIGHEST_PROTOCOL)
        with self._lock:
            for attempt in range(2):
                if self._helper is None or not self._helper.alive():
                    if not self._atexit:
                        atexit.register(self.close)
                        self._atexit = True
                    self._helper = _HelperProcess()
                try:
                    ans = self._helper.run(payload, timeout)
                except (RuntimeError, BrokenPipeError, OSError):  # the helper died: start a new one, once
                    self.close()
                    if attempt:
                        raise
                    continue
                if ans is None:
                    self.close()
                    return None
                status, value = ans
                if status != "ok":
                    raise RuntimeError(f"CoACD failed: {value}")
                return value
        return None  # pragma: no cover

    def decompose(self, mesh: trimesh.Trimesh, settings: DecompositionSettings, threshold: float) -> list[np.ndarray]:
        """CoACD pieces of ``mesh`` at ``threshold``, one run per connected component, mm.

        Convex components are their hulls; a run past :func:`coacd_timeout_s` falls back to a 3x
        coarser threshold, then to the component's hull (warned, recorded). Flat pieces (no
        volume: MuJoCo rejects them) are dropped.

        Returns:
            List of (V_i, 3) float64 vertex arrays (may be empty).
        """
        timeout = coacd_timeout_s()
        preprocess = settings.preprocess_mode
        if not mesh.is_volume and preprocess == "off":
            warnings.warn(
                "collision_geometry: the mesh is not a closed volume; running CoACD with "
                "preprocess_mode='on' (manifold remeshing) instead of 'off'.",
                stacklevel=3,
            )
            preprocess = "on"
        comps = mesh.split(only_watertight=False) if preprocess == "off" else [mesh]
        if len(comps) == 0:
            comps = [mesh]
        parts: Parts = []
        for comp in comps:  # one run per connected component (CoACD can blow up on several)
            if is_convex(comp, settings.convex_rtol, settings.tolerance_for(comp)):
                parts.append((np.asarray(comp.convex_hull.vertices), None))
                continue
            parts.extend(self._component(comp, settings, threshold, preprocess, timeout))
        return _solid_pieces(parts)

    def _component(self, comp: trimesh.Trimesh, settings: DecompositionSettings, threshold: float,
                   preprocess: str, timeout: float) -> Parts:
        """One non-convex component through CoACD, with the timeout fallbacks."""
        kw = dict(
            threshold=threshold, max_convex_hull=settings.max_convex_hull, preprocess_mode=preprocess,
            resolution=settings.resolution, mcts_nodes=settings.mcts_nodes, mcts_iterations=settings.mcts_iterations,
            mcts_max_depth=settings.mcts_max_depth, merge=settings.merge, max_ch_vertex=settings.max_ch_vertex,
            seed=settings.seed,
        )
        v, f = np.asarray(comp.vertices, dtype=np.float64), np.asarray(comp.faces, dtype=np.int64)
        got = self.run(v, f, kw, timeout)
        if got is not None:
            return got
        coarse = min(3.0 * threshold, 1.0)
        got = self.run(v, f, {**kw, "threshold": coarse}, timeout)
        used = f"coacd threshold {coarse:.4f} (3x coarser)"
        if got is None:
            got = [(np.asarray(comp.convex_hull.vertices), None)]
            used = "the component's convex hull"
        with self._lock:
            self._fallbacks.append(
                {"faces": int(len(f)), "threshold": float(threshold), "used": used, "timeout_s": timeout})
            self._n_fallbacks += 1
        warnings.warn(
            f"collision_geometry: CoACD ran past {timeout:g} s (GAFD_COACD_TIMEOUT_S) on a {len(f)}-face component "
            f"at threshold {threshold:.4f}; used {used} instead", stacklevel=4)
        return got


def _solid_pieces(parts: Parts) -> list[np.ndarray]:
    """The vertex arrays of ``parts`` that span a volume (>= 4 vertices, not flat)."""
    pieces = []
    for v, _f in parts:
        v = np.asarray(v, dtype=np.float64)
        if len(v) < 4:
            continue
        # drop degenerate (flat) pieces: MuJoCo rejects meshes of ~zero volume
        ext = v.max(axis=0) - v.min(axis=0)
        if np.min(ext) < 1e-6 * max(np.max(ext), 1e-12):
            continue
        pieces.append(v)
    return pieces


@functools.lru_cache(maxsize=1)
def default_coacd_runner() -> CoacdRunner:
    """The process-wide :class:`CoacdRunner` (made on first use)."""
    return CoacdRunner()


def run_coacd(mesh: trimesh.Trimesh, settings: DecompositionSettings, threshold: float,
              runner: CoacdRunner | None = None) -> list[np.ndarray]:
    """:meth:`CoacdRunner.decompose` with ``runner`` (default: :func:`default_coacd_runner`)."""
    return (runner or default_coacd_runner()).decompose(mesh, settings, threshold)


def coacd_fallbacks() -> list[dict[str, Any]]:
    """The recent fallbacks of the process-wide runner (see :meth:`CoacdRunner.fallbacks`)."""
    return default_coacd_runner().fallbacks()
