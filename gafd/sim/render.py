"""Frames of a simulated pick: MuJoCo's offscreen renderer, or a matplotlib picture as a fallback.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported;
``gafd.sim`` sets ``MUJOCO_GL=egl`` (headless) unless the variable is already set. If no OpenGL
context can be made, the frames are drawn with matplotlib from the collision meshes at the same
instants (``backend == "matplotlib"``). Rendering never raises into the pick: failures are
reported in :meth:`FrameRecorder.report`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gafd.grasp_set import JAWS

__all__ = ["FrameRecorder"]


class FrameRecorder:
    """Writes PNG frames of a pick scene at named instants.

    Args:
        scene: the :class:`~gafd.sim.scene.PickScene` being simulated.
        out_dir: folder for ``{name}.png`` files (created).
    """

    def __init__(self, scene, out_dir: Path) -> None:
        self.scene = scene
        self.out_dir = Path(out_dir)
        self.files: list[str] = []
        self.errors: list[str] = []
        self.backend: str | None = None
        self._renderer = None
        self._camera = None
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.errors.append(f"cannot create {self.out_dir}: {exc}")
            self.backend = "none"

    # ------------------------------------------------------------------ mujoco
    def _mujoco_renderer(self):
        import mujoco

        w, h = self.scene.protocol.render_size
        renderer = mujoco.Renderer(self.scene.model, height=int(h), width=int(w))
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance = max(0.12, 3.5 * float(np.max(self.scene.setup.part_mesh.extents)) * 1e-3)
        ygrip = self.scene.R_grasp[:, 1]
        cam.azimuth = float(np.degrees(np.arctan2(-ygrip[1], -ygrip[0])))  # look along gripper +y
        cam.elevation = -20.0
        return renderer, cam

    def capture(self, name: str, data) -> None:
        """Write ``{name}.png`` of the current state of ``data`` (never raises)."""
        if self.backend == "none":
            return
        path = self.out_dir / f"{name}.png"
        if self.backend in (None, "mujoco"):
            try:
                if self._renderer is None:
                    self._renderer, self._camera = self._mujoco_renderer()
                # follow the gripper: look at the TCP (base body origin), slightly above it
                self._camera.lookat[:] = data.xpos[self.scene.ids["base_body"]] + np.array(
                    [0.0, 0.0, 0.01])
                self._renderer.update_scene(data, camera=self._camera)
                img = self._renderer.render()
                from PIL import Image

                Image.fromarray(img).save(path)
                self.backend = "mujoco"
                self.files.append(str(path))
                return
            except Exception as exc:  # no GL context, etc.
                self.errors.append(f"mujoco renderer ({os.environ.get('MUJOCO_GL', '?')}): {exc}")
                self.backend = "matplotlib"
                self._renderer = None
        try:
            self._matplotlib(path, data)
            self.files.append(str(path))
        except Exception as exc:
            self.errors.append(f"matplotlib: {exc}")
            self.backend = "none"

    # ------------------------------------------------------------------ fallback
    def _matplotlib(self, path: Path, data) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        sc = self.scene
        fig = plt.figure(figsize=(5, 4), dpi=96)
        ax = fig.add_subplot(projection="3d")
        pb, bb = sc.ids["part_body"], sc.ids["base_body"]
        colors = {"part": (0.85, 0.55, 0.2, 0.8), "finger": (0.3, 0.5, 0.85, 0.8)}
        # part pieces: body pose from data (xpos m, xmat)
        Rp = data.xmat[pb].reshape(3, 3)
        tp = data.xpos[pb] * 1e3
        pts = []
        for v in sc.geometry.part.hull_meshes():
            tri = (v.vertices - sc.com_mm) @ Rp.T + tp
            ax.add_collection3d(Poly3DCollection(tri[v.faces], facecolor=colors["part"], linewidths=0))
            pts.append(tri)
        Rb = data.xmat[bb].reshape(3, 3)
        tb = data.xpos[bb] * 1e3
        for side, jaw in JAWS.items():
            sign = float(-jaw)  # the jaw's closing direction along gripper x
            q = data.qpos[sc.ids[f"jaw_{side}_qpos"]] * 1e3
            geo = getattr(sc.geometry, side)
            for v in geo.hull_meshes():
                loc = v.vertices + np.array([sign * q, 0.0, 0.0])
                tri = loc @ Rb.T + tb
                ax.add_collection3d(Poly3DCollection(tri[v.faces], facecolor=colors["finger"],
                                                     linewidths=0))
                pts.append(tri)
        allp = np.concatenate(pts)
        c = 0.5 * (allp.min(0) + allp.max(0))
        r = 0.5 * float(np.max(allp.max(0) - allp.min(0))) + 5.0
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(max(0.0, c[2] - r), max(0.0, c[2] - r) + 2 * r)
        ax.set_xlabel("x mm")
        ax.set_ylabel("y mm")
        ax.set_zlabel("z mm")
        ax.set_title(path.stem)
        fig.savefig(path)
        plt.close(fig)

    def report(self) -> dict:
        """``{"backend": "mujoco" | "matplotlib" | "none", "gl": MUJOCO_GL, "files", "error"}``."""
        if self._renderer is not None:
            try:
                self._renderer.close()
            except Exception:
                pass
            self._renderer = None
        return {
            "backend": self.backend or "none",
            "gl": os.environ.get("MUJOCO_GL"),
            "files": list(self.files),
            "error": "; ".join(self.errors) if self.errors else None,
        }
