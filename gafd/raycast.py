"""First-hit ray casts on triangle meshes, every Embree scene on one device per process.

GAFD casts rays in three places: the fingertip height fields (:func:`gafd.fingertip.cast_part`),
the clash check's descent and closing rays (:mod:`gafd.clash`) and the grasp stage's visibility
test (:mod:`gafd.grasp`). They all go through :func:`mesh_scene`, not through trimesh's
``mesh.ray``, for this reason:

embreex (the Embree binding trimesh uses) builds every scene on an Embree *device* of its own
(``EmbreeScene()`` calls ``rtcNewDevice``), and each Embree device takes one of the process's
POSIX thread-local storage keys (``pthread_key_create``; glibc has 1024, ``PTHREAD_KEYS_MAX``)
until it is released. trimesh keeps the scene in ``mesh.ray``, which is in a reference cycle with
the mesh, so a scene and its key come back only when Python's cyclic garbage collector next sweeps
the generation the mesh has reached; in a process whose caches hold many objects the oldest
generation is swept rarely, and cached parts keep their scenes (and keys) alive anyway (one key
per part of every task in the environment's task cache of 256). Building designs one after
another, the free keys fell by 0.4-0.75 per design until a full collection (measured); when they
ran out, ``rtcNewDevice`` failed ("pthread_key_create failed") and returned NULL, embreex does not
check it, and the next ``rtcNewGeometry`` dereferenced it: the segfault of long oracle, compare
and training runs (``bench/bench_long_run.py --reserve-keys 900`` brings it within a few hundred
designs). Here every scene is built on the one device of the process (Embree's intended use: a
scene costs no key), so neither the number of scenes alive nor the timing of the garbage
collector matters.

Precision: Embree works in float32. As trimesh does, vertices and ray origins are shifted to the
mesh's bounding-box corner and scaled to a box of diagonal 100 before the cast, and hit points are
recomputed in float64 from the hit triangle's plane.

Without embreex (platforms other than x86_64) the same calls run trimesh's numpy/rtree ray
tracer (slower).
"""

from __future__ import annotations

import functools
import os
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike

try:  # embreex is a dependency on x86_64 only
    from embreex import rtcore as _rtcore
    from embreex import rtcore_scene as _rtcore_scene
    from embreex.mesh_construction import TriangleMesh as _EmbreeTriangleMesh
except ImportError:  # pragma: no cover - exercised only where embreex is not installed
    _rtcore = None

__all__ = ["HAS_EMBREE", "RayScene", "embree_device", "free_tls_keys", "mesh_scene"]

#: whether the casts run on Embree (embreex installed) or on trimesh's numpy ray tracer
HAS_EMBREE = _rtcore is not None

#: attribute of a :class:`trimesh.Trimesh` holding its cached ``(hash(mesh), RayScene)``
_ATTR = "gafd_ray_scene"


@functools.lru_cache(maxsize=None)
def _device_of_process(pid: int) -> Any:
    # keyed by pid: a forked child builds its own device and never touches (nor releases) the
    # one it inherited, whose worker threads do not exist in the child
    return _rtcore.EmbreeDevice()


def embree_device() -> Any:
    """The Embree device of this process (an ``embreex.rtcore.EmbreeDevice``), created on first use.

    One device serves every scene of the process: it is the process's one Embree resource, made
    once and never changed (an ``EmbreeScene`` built on it keeps it alive).

    Raises:
        RuntimeError: embreex is not installed.
    """
    if not HAS_EMBREE:
        raise RuntimeError("embreex is not installed: ray casts use trimesh's numpy ray tracer")
    return _device_of_process(os.getpid())


class RayScene:
    """First-hit ray queries on one fixed triangle mesh.

    The vertices and faces are copied in, so the scene never changes; it holds no reference to
    the mesh it was made from (no reference cycle: it is freed with its last user).

    Args:
        vertices: (V, 3) vertex positions, mm.
        faces: (F, 3) vertex indices of each triangle.
        face_normals: (F, 3) unit normals used for the hit points; default computed from the
            vertices (pass ``mesh.face_normals`` to get exactly trimesh's hit points).

    Raises:
        ValueError: wrong shapes, non-finite vertices or a face index out of range.
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike, face_normals: ArrayLike | None = None) -> None:
        v = np.array(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.array(faces, dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(v).all():
            raise ValueError("RayScene: vertices must be finite")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError(f"RayScene: face indices must lie in 0..{len(v) - 1}, got {f.min()}..{f.max()}")
        if face_normals is None:
            tri = v[f]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            ln = np.linalg.norm(n, axis=1, keepdims=True)
            face_normals = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
        fn = np.array(face_normals, dtype=np.float64).reshape(-1, 3)
        if fn.shape != f.shape:
            raise ValueError(f"RayScene: face_normals has shape {fn.shape}, faces {f.shape}")
        self.vertices = v
        self.faces = f
        self.face_normals = fn
        for a in (v, f, fn):
            a.flags.writeable = False
        # the same frame as trimesh's embree wrapper: bounding-box corner at 0, diagonal 100
        lo = v.min(axis=0) if len(v) else np.zeros(3)
        diag = float(np.linalg.norm(v.max(axis=0) - lo)) if len(v) else 0.0
        self._origin = lo
        self._scale = 100.0 / diag if diag > 1e-8 else 1.0
        self._scene: Any = None

    @classmethod
    def of(cls, mesh: trimesh.Trimesh) -> "RayScene":
        """A scene of ``mesh`` (its vertices, faces and face normals), not cached: see :func:`mesh_scene`."""
        return cls(mesh.vertices, mesh.faces, mesh.face_normals)

    def __len__(self) -> int:
        """Number of triangles."""
        return len(self.faces)

    # the scene is immutable: copies share it; a pickle carries the mesh and rebuilds the BVH
    def __copy__(self) -> "RayScene":
        return self

    def __deepcopy__(self, memo: dict) -> "RayScene":
        return self

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_scene"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    def _backend(self) -> Any:
        if self._scene is None:
            if HAS_EMBREE:
                scene = _rtcore_scene.EmbreeScene(device=embree_device())
                scaled = ((self.vertices - self._origin) * self._scale).astype(np.float32)
                _EmbreeTriangleMesh(scene=scene, vertices=scaled, indices=self.faces.astype(np.int32))
                # commit now (embreex commits lazily on the first query, which is not thread-safe)
                scene.run(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
            else:
                from trimesh.ray.ray_triangle import RayMeshIntersector

                scene = RayMeshIntersector(trimesh.Trimesh(self.vertices, self.faces, face_normals=self.face_normals, process=False))
            self._scene = scene
        return self._scene

    @staticmethod
    def _rays(origins: ArrayLike, directions: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        o = np.array(origins, dtype=np.float64).reshape(-1, 3)
        d = np.broadcast_to(np.asarray(directions, dtype=np.float64), o.shape)
        ln = np.linalg.norm(d, axis=1)
        if not (np.isfinite(o).all() and np.isfinite(ln).all() and (ln > 0).all()):
            raise ValueError("RayScene: ray origins and directions must be finite, directions non-zero")
        return o, d / ln[:, None]

    def first(self, origins: ArrayLike, directions: ArrayLike) -> np.ndarray:
        """Index of the first triangle each ray hits.

        Args:
            origins: (n, 3) ray origins, mm.
            directions: (n, 3) or (3,) ray directions (any non-zero length).

        Returns:
            (n,) int64 face index, -1 where the ray hits nothing.

        Raises:
            ValueError: a non-finite origin or direction, or a zero direction.
        """
        o, d = self._rays(origins, directions)
        if len(o) == 0 or len(self.faces) == 0:
            return np.full(len(o), -1, dtype=np.int64)
        scene = self._backend()
        if HAS_EMBREE:
            tri = scene.run(((o - self._origin) * self._scale).astype(np.float32), d.astype(np.float32))
        else:
            tri = scene.intersects_first(o, d)
        return np.asarray(tri, dtype=np.int64)

    def any(self, origins: ArrayLike, directions: ArrayLike) -> np.ndarray:
        """(n,) bool: whether each ray hits the mesh (arguments as :meth:`first`)."""
        return self.first(origins, directions) >= 0

    def first_hits(self, origins: ArrayLike, directions: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The first hit of each ray that hits, as trimesh's ``intersects_location(multiple_hits=False)``.

        Args:
            origins, directions: as :meth:`first`.

        Returns:
            ``(index_ray (m,), index_tri (m,), locations (m, 3))``: the rays that hit (ascending),
            the triangle each hits and the hit point in float64 from that triangle's plane, mm.
            A ray (nearly) parallel to the plane of the triangle it hit is left out, as trimesh does.
        """
        o, d = self._rays(origins, directions)
        tri = self.first(o, d)
        ray = np.flatnonzero(tri >= 0)
        t = tri[ray]
        loc, valid = trimesh.intersections.planes_lines(
            plane_origins=self.vertices[self.faces[t, 0]], plane_normals=self.face_normals[t],
            line_origins=o[ray], line_directions=d[ray],
        )
        return ray[valid], t[valid], np.asarray(loc, dtype=np.float64).reshape(-1, 3)


def mesh_scene(mesh: trimesh.Trimesh) -> RayScene:
    """The :class:`RayScene` of ``mesh``, built once and kept on the mesh until its data change.

    The scene is stored in the mesh's ``gafd_ray_scene`` attribute with the mesh's content hash;
    a mesh whose vertices or faces changed since gets a new one. A copy of the mesh
    (``mesh.copy()``) starts without it.
    """
    key = hash(mesh)
    cached = mesh.__dict__.get(_ATTR)
    if cached is not None and cached[0] == key:
        return cached[1]
    scene = RayScene.of(mesh)
    setattr(mesh, _ATTR, (key, scene))
    return scene


def free_tls_keys() -> int | None:
    """How many POSIX thread-local keys this process can still create (glibc: 1024 in all).

    A diagnostic for the leak this module prevents (each Embree device holds one key); ``None``
    off Linux. It creates keys until the C library refuses, counts them and deletes them again.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None)
    keys = []
    while True:
        k = ctypes.c_uint()
        if libc.pthread_key_create(ctypes.byref(k), None) != 0:
            break
        keys.append(k.value)
    for k in keys:
        libc.pthread_key_delete(k)
    return len(keys)
