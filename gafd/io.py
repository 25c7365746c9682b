"""Atomic file output: nothing half-written, nothing the user had overwritten unasked."""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from gafd.errors import GafdError


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_safe(x: Any) -> Any:
    """A strict-JSON copy: numpy to Python, non-finite floats to None, paths to text,
    objects with ``to_dict()`` to their dict."""
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "to_dict"):
        return json_safe(x.to_dict())
    return x


def to_json(data: Any) -> str:
    """JSON text of ``data`` (numpy arrays and scalars allowed)."""
    return json.dumps(data, indent=2, default=_default, allow_nan=True)


def write_bytes_atomic(path: str | Path, data: bytes, *, force: bool = True) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``.

    Raises:
        GafdError: ``path`` exists and ``force`` is False.
    """
    p = Path(path)
    if p.exists() and not force:
        raise GafdError(f"{p} exists; pass --force to overwrite it")
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def write_json_atomic(path: str | Path, data: Any, *, force: bool = True) -> Path:
    """Write ``data`` as strict JSON (non-finite floats as null) atomically (see
    :func:`write_bytes_atomic`)."""
    text = json.dumps(json_safe(data), indent=2, allow_nan=False)
    return write_bytes_atomic(path, (text + "\n").encode(), force=force)
