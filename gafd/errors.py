"""The one exception hierarchy of GAFD.

Every error a user can cause derives from :class:`GafdError`; its message says what was wrong,
in which file or key, and what to do. The CLI prints it as one line on stderr and exits with 2.
"""

from __future__ import annotations

from collections.abc import Iterable


class GafdError(Exception):
    """Base class of every error GAFD raises on purpose."""


class WorkpieceError(GafdError):
    """A part's mesh cannot be used: unreadable, open, degenerate, wrong units, too heavy..."""


class ConfigError(GafdError):
    """A configuration file or value is malformed or refers to something unknown."""


class InfeasibleDesign(GafdError):
    """No finger design satisfies the constraints (raised only where the caller asked for one).

    Attributes:
        parts: the parts the failure is blamed on, each at fault by itself (e.g. the part whose
            grip the jaw opening cannot reach, a part that alone needs a longer finger), as the
            stage that raised it found them; empty when it names no part or only the parts
            together. The design loop reads this (:func:`gafd.loop.offending_parts`), never the
            message text.
    """

    def __init__(self, *args: object, parts: Iterable[str] = ()) -> None:
        super().__init__(*args)
        self.parts: tuple[str, ...] = tuple(parts)


class CheckpointError(GafdError):
    """A policy checkpoint cannot be used: not GAFD's safe format (tensors and JSON), a pickle-based
    file refused without --trust-pickle, or weights that do not fit the architecture it describes."""


class MissingExtraError(GafdError):
    """A command needs packages of an optional extra that is not installed (``gafd[rl]``)."""
