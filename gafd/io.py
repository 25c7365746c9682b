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


def _nearest_existing(p: Path) -> Path:
    """``p`` or its closest ancestor that exists (a broken link counts as existing)."""
    q = p
    while not os.path.lexists(q) and q != q.parent:
        q = q.parent
    return q


def _check_creatable(p: Path, flag: str, given: str | Path) -> None:
    """Raise unless ``p`` (a file or folder to write) can be created: the nearest existing
    ancestor of ``p`` must be a folder in which something can actually be made, and so must ``p``
    itself when it is an existing folder. Probed with a temporary folder: permission bits lie
    for root and on virtual file systems such as /proc."""
    base = _nearest_existing(p.parent)
    if not base.is_dir():
        raise GafdError(f"{flag} {given}: {base} is a file, not a folder, so nothing can be written under it")
    for folder in (base, p) if p.is_dir() else (base,):
        try:
            probe = tempfile.mkdtemp(prefix=".gafd-probe-", dir=folder)
        except OSError as e:
            raise GafdError(f"{flag} {given}: cannot write in {folder} ({e.strerror or e})") from None
        os.rmdir(probe)


def check_output_dir(path: str | Path, *, force: bool = False, flag: str = "--out", marker: str | None = None) -> Path:
    """Check, before any work is done, that the output folder ``path`` can be written.

    Args:
        path: the folder a command will write (created with its parents when missing).
        force: an existing non-empty folder may be replaced (or, without ``marker``, written into).
        flag: the option that gave ``path``, named in the messages.
        marker: a file that every folder this command writes holds (``report.json``): with
            ``force``, a non-empty folder without it is still refused, so that ``--force`` never
            replaces a folder of other things (the current folder, a home folder).

    Returns:
        ``path`` made absolute.

    Raises:
        GafdError: an empty path; ``path`` is a file or lies under one; it cannot be created (no
            permission, a read-only or virtual file system); it exists, is not empty and
            ``force`` is false; with ``marker``: it is not a folder this command wrote, or it is
            the current folder or one holding it.
    """
    if not str(path).strip():
        raise GafdError(f"{flag} is empty: give a folder")
    p = Path(path).resolve()
    if os.path.lexists(p) and not p.is_dir():
        raise GafdError(f"{flag} {path}: exists and is a file, not a folder: choose another path")
    _check_creatable(p, flag, path)
    if p.is_dir() and any(p.iterdir()):
        if not force:
            raise GafdError(f"{flag} {path}: exists and is not empty; pass --force to replace it, or choose another folder")
        if marker is not None:
            cwd = Path.cwd().resolve()
            if p == cwd or p in cwd.parents:
                raise GafdError(f"{flag} {path}: is the current folder or holds it; --force will not replace it")
            if not (p / marker).is_file():
                raise GafdError(f"{flag} {path}: holds files this command did not write (no {marker}); "
                                f"--force replaces only such a folder: choose another path")
    return p


def check_output_file(path: str | Path, *, force: bool = False, flag: str = "--json") -> Path:
    """Check, before any work is done, that the file ``path`` can be written.

    Raises:
        GafdError: an empty path; ``path`` is a folder or lies under a file; it cannot be created;
            it exists and ``force`` is false.
    """
    if not str(path).strip():
        raise GafdError(f"{flag} is empty: give a file name")
    p = Path(path).resolve()
    if p.is_dir():
        raise GafdError(f"{flag} {path}: is a folder: give a file name")
    if os.path.lexists(p) and not force:
        raise GafdError(f"{flag} {path}: exists; pass --force to overwrite it")
    _check_creatable(p, flag, path)
    return p


def user_file_mode() -> int:
    """The mode a new file gets from ``open()`` under the current umask (0644 under umask 022)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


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
        os.fchmod(fd, user_file_mode())  # mkstemp makes 0600: give the file the mode open() would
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
