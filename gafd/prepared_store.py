"""The prepared-part store on disk: stage 1-2 results (a posed part and its ranked grasp sets,
and its grasp candidates with their features and casts) kept across processes, keyed by the same content hash as the :class:`~gafd.pipeline.Preparer`'s
in-memory cache.

An entry is one ``<key>.npz`` holding only arrays and one JSON document (``allow_pickle=False``
on read): nothing in the store runs as code. The JSON names, for every object, a type from a
fixed list (:data:`STORED_TYPES`: the dataclasses the grasp stage returns, and a mesh as its
vertices and faces); any other type in a file is refused. The schema version
(:data:`SCHEMA`) is a hash of those classes' field names, so a change of any of them orphans
the old entries (they read as absent and are recomputed) instead of being read wrongly.

Files are written atomically (:func:`gafd.io.write_bytes_atomic`); a damaged entry (truncated,
bad CRC, not an npz, a JSON that does not fit the schema) reads as absent, with the damaged file
removed so it is rewritten. A folder that cannot be written gives one warning and the run goes on
without the store.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from gafd.candidates import Candidate, CandidateFeatures
from gafd.contact import ContactSpec
from gafd.grasp import RankResult
from gafd.grasp_set import GraspSet
from gafd.io import write_bytes_atomic
from gafd.pair_shares import CandidateCasts
from gafd.workpiece import Part, PointCloud

__all__ = ["SCHEMA", "STORED_TYPES", "PreparedStore", "default_store_dir", "decode", "encode", "module_digest"]

#: The types an entry may hold (besides JSON scalars, lists, dicts and numpy arrays).
STORED_TYPES: dict[str, type] = {
    c.__name__: c for c in (Part, RankResult, GraspSet, ContactSpec, PointCloud, Candidate, CandidateFeatures, CandidateCasts)
}


#: per stored class: (every field name, the names its __init__ takes)
_FIELDS: dict[type, tuple[frozenset[str], frozenset[str]]] = {
    c: (frozenset(f.name for f in dataclasses.fields(c)), frozenset(f.name for f in dataclasses.fields(c) if f.init))
    for c in STORED_TYPES.values()
}


def module_digest(module: Any) -> str:
    """A short hash of a module's source file (keys of values computed by its code, e.g. a
    generated shape's mesh hash, change when the code does)."""
    return hashlib.sha256(Path(module.__file__).read_bytes()).hexdigest()[:12]


def _schema() -> str:
    text = "|".join(f"{n}:{','.join(f.name for f in dataclasses.fields(c))}" for n, c in sorted(STORED_TYPES.items()))
    return hashlib.sha256(("prepared-store-2|" + text).encode()).hexdigest()[:12]


#: Version of the entry format: a hash of every stored class's field names.
SCHEMA = _schema()


def default_store_dir() -> Path:
    """``$GAFD_CACHE/prepared`` (default ``~/.cache/gafd/prepared``)."""
    root = os.environ.get("GAFD_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "gafd"
    return base / "prepared"


class _Encoder:
    """Turns a tree of stored objects into (JSON document, arrays)."""

    def __init__(self) -> None:
        #: dtype name -> the flat arrays of that dtype, in order (packed into one buffer each)
        self.parts: dict[str, list[np.ndarray]] = {}
        self.sizes: dict[str, int] = {}

    def array(self, a: np.ndarray) -> dict[str, Any]:
        if a.dtype.kind not in "biuf":
            raise TypeError(f"arrays of dtype {a.dtype} cannot be stored")
        dt = a.dtype.newbyteorder("<").str
        off = self.sizes.get(dt, 0)
        self.parts.setdefault(dt, []).append(np.ascontiguousarray(a, dtype=dt).ravel())
        self.sizes[dt] = off + a.size
        return {"__array__": [dt, off, list(a.shape)]}

    def buffers(self) -> dict[str, np.ndarray]:
        """One flat array per dtype (npz entry names ``b0``, ``b1``, ... listed in the document)."""
        return {dt: np.concatenate(v) if v else np.zeros(0, dt) for dt, v in self.parts.items()}

    def __call__(self, x: Any) -> Any:
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
            return int(x)
        if isinstance(x, (float, np.floating)):
            f = float(x)
            return f if np.isfinite(f) else {"__float__": repr(f)}
        if isinstance(x, np.ndarray):
            return self.array(x)
        if isinstance(x, trimesh.Trimesh):
            return {"__mesh__": [self.array(np.asarray(x.vertices, dtype=np.float64)), self.array(np.asarray(x.faces, dtype=np.int64))]}
        if isinstance(x, (list, tuple)):
            return {"__tuple__": [self(v) for v in x]} if isinstance(x, tuple) else [self(v) for v in x]
        if isinstance(x, dict):
            if not all(isinstance(k, str) for k in x):
                raise TypeError("only dicts with str keys can be stored")
            return {"__dict__": {k: self(v) for k, v in x.items()}}
        name = type(x).__name__
        if dataclasses.is_dataclass(x) and STORED_TYPES.get(name) is type(x):
            return {"__type__": name, "fields": {f.name: self(getattr(x, f.name)) for f in dataclasses.fields(x)}}
        raise TypeError(f"{type(x).__qualname__} cannot be stored")


def encode(obj: Any) -> bytes:
    """``obj`` (a tree of :data:`STORED_TYPES`, arrays, meshes and JSON values) as npz bytes."""
    enc = _Encoder()
    root = enc(obj)
    bufs = enc.buffers()
    names = {dt: f"b{i}" for i, dt in enumerate(bufs)}
    doc = {"schema": SCHEMA, "buffers": names, "root": root}
    buf = io.BytesIO()
    np.savez(buf, __doc__=np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8), **{names[dt]: b for dt, b in bufs.items()})
    return buf.getvalue()


def _decode(x: Any, arrays: Any) -> Any:
    if isinstance(x, list):
        return [_decode(v, arrays) for v in x]
    if not isinstance(x, dict):
        return x
    if "__array__" in x:
        dt, off, shape = x["__array__"]
        n = int(np.prod(shape, dtype=np.int64))
        flat = arrays[dt]
        if not (0 <= off and off + n <= len(flat)):
            raise ValueError("array reference out of its buffer")
        return flat[off: off + n].reshape(shape).copy()
    if "__float__" in x:
        return float(x["__float__"])
    if "__tuple__" in x:
        return tuple(_decode(v, arrays) for v in x["__tuple__"])
    if "__dict__" in x:
        return {k: _decode(v, arrays) for k, v in x["__dict__"].items()}
    if "__mesh__" in x:
        v, f = (_decode(a, arrays) for a in x["__mesh__"])
        return trimesh.Trimesh(vertices=v, faces=f, process=False)
    if "__type__" in x:
        cls = STORED_TYPES.get(x["__type__"])
        if cls is None:
            raise ValueError(f"type {x['__type__']!r} is not one the store holds")
        fields = {k: _decode(v, arrays) for k, v in x["fields"].items()}
        names, init_names = _FIELDS[cls]
        if fields.keys() != names:
            raise ValueError(f"{cls.__name__}: fields {sorted(fields)} do not match {sorted(names)}")
        init = {k: v for k, v in fields.items() if k in init_names}
        obj = cls(**init)
        for k, v in fields.items():
            if k not in init:
                object.__setattr__(obj, k, v)
        return obj
    raise ValueError(f"unexpected JSON object with keys {sorted(x)}")


def decode(data: bytes) -> Any:
    """The object :func:`encode` wrote. Raises ValueError on a file of another schema or a damaged one."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            doc = json.loads(bytes(z["__doc__"]).decode())
            if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
                raise ValueError("entry of another schema")
            arrays = {dt: z[name] for dt, name in doc["buffers"].items()}
            for dt, a in arrays.items():
                if a.dtype.str != dt or a.ndim != 1:
                    raise ValueError("buffer of the wrong dtype")
        return _decode(doc["root"], arrays)
    except (KeyError, TypeError, OSError, EOFError, zipfile.BadZipFile, zlib.error, UnicodeDecodeError) as e:
        raise ValueError(f"damaged entry: {type(e).__name__}: {e}") from e


class PreparedStore:
    """Prepared parts on disk, by content key (see :meth:`gafd.pipeline.Preparer.prepare_part`).

    Args:
        root: folder of the entries (default :func:`default_store_dir`); made on first write.

    Attributes:
        hits, misses, writes, damaged: counters since the store was made.
    """

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_store_dir()
        self.hits = self.misses = self.writes = self.damaged = 0
        self._writable = True

    def path(self, key: str) -> Path:
        """File of entry ``key``."""
        return self.root / f"{key}.npz"

    def get_value(self, key: str) -> Any | None:
        """The stored value of ``key``, or None when absent or damaged (a damaged file is removed)."""
        p = self.path(key)
        try:
            data = p.read_bytes()
        except OSError:
            self.misses += 1
            return None
        try:
            value = decode(data)
        except ValueError:  # damaged, another schema, or a type the store does not hold
            self._damaged(p)
            return None
        self.hits += 1
        return value

    def _damaged(self, p: Path) -> None:
        self.damaged += 1
        self.misses += 1
        try:
            p.unlink()
        except OSError:
            pass

    def put_value(self, key: str, value: Any) -> bool:
        """Store ``value`` (atomically); False (and one warning per store) when the folder cannot be written."""
        if not self._writable:
            return False
        try:
            write_bytes_atomic(self.path(key), encode(value))
        except OSError as e:
            self._writable = False
            warnings.warn(f"prepared-part store {self.root} cannot be written ({e.strerror or e}); going on without it", stacklevel=2)
            return False
        self.writes += 1
        return True

    def get(self, key: str) -> tuple[Part, RankResult] | None:
        """The stored (part, ranking) of ``key``, or None when absent or damaged (then removed)."""
        value = self.get_value(key)
        if value is None:
            return None
        if not (isinstance(value, list) and len(value) == 2 and isinstance(value[0], Part) and isinstance(value[1], RankResult)):
            self.hits -= 1
            self._damaged(self.path(key))
            return None
        return value[0], value[1]

    def put(self, key: str, part: Part, ranking: RankResult) -> bool:
        """Store a (part, ranking) entry; see :meth:`put_value`."""
        return self.put_value(key, [part, ranking])

    def __contains__(self, key: str) -> bool:
        return self.path(key).is_file()

    def info(self) -> dict[str, Any]:
        """``{"path", "entries", "bytes", "schema"}`` of the folder now."""
        files = list(self.root.glob("*.npz")) if self.root.is_dir() else []
        return {"path": str(self.root), "entries": len(files), "bytes": int(sum(f.stat().st_size for f in files)), "schema": SCHEMA}

    def stats(self) -> dict[str, int]:
        """The counters as a dict."""
        return {"hits": self.hits, "misses": self.misses, "writes": self.writes, "damaged": self.damaged}
