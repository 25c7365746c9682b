"""Simulated pick (MuJoCo): does a pair of designed fingers pick, hold and keep a part?

Public API::

    PickSetup, PickProtocol, PickResult      # inputs and outcome (mm, kg, N, s)
    simulate_pick(setup, protocol=None, *, displacement_mm=(0, 0), yaw_deg=0.0, render_dir=None)
    pick_robustness(setup, protocol=None, *, trials=8, max_shift_mm=2.0, max_yaw_deg=5.0, seed=0)
    build_scene / run_pick                   # build once, run many trials
    collision_geometry, DecompositionSettings  # convex pieces that keep cavities (disk-cached)

MuJoCo collides a mesh as its convex hull, so fingers and non-convex parts are collided as convex
pieces that keep their cavities, cached by content hash (see :mod:`gafd.sim.geometry`, the
choice; :mod:`gafd.sim.pieces`, :mod:`gafd.sim.coacd_runner`, :mod:`gafd.sim.diskcache`): a
designed finger (:class:`FingerCollision`, from :func:`gafd.pipeline.pick_setup` or
:mod:`gafd.validate`) finely only where the design's parts reach (an exact height-field
decomposition of the fingertip), the rest coarsely; a part as its hull, exactly as an extrusion,
or by CoACD finely beside the fingers and coarsely between them; a bare finger mesh by CoACD.

Importing this package sets ``MUJOCO_GL=egl`` (headless offscreen rendering) unless it is
already set, before MuJoCo is imported; rendering falls back to matplotlib when no GL works.
"""

from __future__ import annotations

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")

from gafd.sim.geometry import (  # noqa: E402
    ConvexPieces,
    DecompositionSettings,
    GeometryCache,
    cache_dir,
    cache_key,
    clear_memory_cache,
    collision_geometry,
    default_geometry_cache,
    finger_geometry,
    is_convex,
    part_geometry,
)
from gafd.sim.pick import PickResult, pick_report, pick_robustness, run_pick, simulate_pick  # noqa: E402
from gafd.sim.scene import PickScene, SceneGeometry, build_geometry, build_scene  # noqa: E402
from gafd.sim.setup import FingerCollision, PickProtocol, PickSetup, contact_zone  # noqa: E402

__all__ = [
    "ConvexPieces",
    "DecompositionSettings",
    "FingerCollision",
    "GeometryCache",
    "PickProtocol",
    "PickResult",
    "PickScene",
    "PickSetup",
    "SceneGeometry",
    "build_geometry",
    "build_scene",
    "cache_dir",
    "cache_key",
    "clear_memory_cache",
    "collision_geometry",
    "contact_zone",
    "default_geometry_cache",
    "finger_geometry",
    "is_convex",
    "part_geometry",
    "pick_report",
    "pick_robustness",
    "run_pick",
    "simulate_pick",
]
