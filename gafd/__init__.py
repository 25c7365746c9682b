"""GAFD: Generic Automated (multi-function) Finger Design for parallel-jaw grippers.

Conventions (see DESIGN.md):

* Units: millimetres, kilograms, newtons, seconds, radians. Config keys in degrees end in ``_deg``.
* World frame: z up, the table is the plane z = 0, a part rests on it in one of its stable poses.
* Gripper frame: origin at the grasp centre (TCP), closing axis x (left jaw on -x, moving +x),
  approach axis z (the gripper comes down along -z, so +z points from the TCP to the gripper),
  jaw width along y.  For a top grasp the gripper frame's z is the world z.
* Arrays are float64 numpy; randomness takes a seed or ``numpy.random.Generator``.
"""

from __future__ import annotations

from gafd.errors import ConfigError, GafdError, InfeasibleDesign, WorkpieceError

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "GafdError",
    "InfeasibleDesign",
    "WorkpieceError",
    "__version__",
    "rank_grasps",
]


def __getattr__(name: str):  # lazy: keep `import gafd` cheap
    if name == "rank_grasps":
        from gafd.grasp import rank_grasps

        return rank_grasps
    raise AttributeError(name)
