"""Atomic file output: nothing half-written, nothing the user had overwritten unasked."""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from pydantic_core import to_jsonable_python

from gafd.errors import GafdError


def _jsonable_fallback(o: Any) -> Any:
    """What :func:`pydantic_core.to_jsonable_python` cannot take itself: numpy arrays and scalars
    (``np.float64`` is a float and needs none), objects with ``to_dict()``."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def json_safe(x: Any) -> Any:
    """A strict-JSON copy of ``x``: numpy to Python, non-finite floats (NaN, +-inf) to None, paths
    to text, tuples and sets to lists, mapping keys to text, objects with ``to_dict()`` to their
    dict (:func:`pydantic_core.to_jsonable_python`; the one conversion every JSON file goes
    through).

    Raises:
        pydantic_core.PydanticSerializationError: something in ``x`` has no JSON form.
    """
    return to_jsonable_python(x, fallback=_jsonable_fallback, inf_nan_mode="null")


def json_text(data: Any) -> str:
    """Strict JSON text of ``data`` (:func:`json_safe`, indent 2, a final newline): what every
    JSON file GAFD writes holds."""
    return json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n"


def file_slug(name: str) -> str:
    """``name`` (a part's) as a file-name stem: each run of characters other than letters, digits,
    ``_``, ``.`` and ``-`` becomes ``_``, leading and trailing dots and underscores go; ``part``
    when nothing is left (``grasp_<slug>.png``, ``sim_<slug>/``)."""
    s = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("._")
    return s or "part"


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
    return write_bytes_atomic(path, json_text(data).encode(), force=force)
