"""The one exception hierarchy of GAFD.

Every error a user can cause derives from :class:`GafdError`; its message says what was wrong,
in which file or key, and what to do. The CLI prints it as one line on stderr and exits with 2.
"""

from __future__ import annotations


class GafdError(Exception):
    """Base class of every error GAFD raises on purpose."""


class WorkpieceError(GafdError):
    """A part's mesh cannot be used: unreadable, open, degenerate, wrong units, too heavy..."""


class ConfigError(GafdError):
    """A configuration file or value is malformed or refers to something unknown."""


class InfeasibleDesign(GafdError):
    """No finger design satisfies the constraints (raised only where the caller asked for one)."""


class CheckpointError(GafdError):
    """A policy checkpoint cannot be used: not GAFD's safe format (tensors and JSON), a pickle-based
    file refused without --trust-pickle, or weights that do not fit the architecture it describes."""


class MissingExtraError(GafdError):
    """A command needs packages of an optional extra that is not installed (``gafd[rl]``)."""
