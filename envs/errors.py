"""Errors of the decision environments (an RL notion, not the pipeline's)."""

from __future__ import annotations

from gafd.errors import GafdError

__all__ = ["InvalidAction"]


class InvalidAction(GafdError):
    """An environment action that is masked or out of range, or a call out of turn (step before
    reset). A :class:`gafd.errors.GafdError`, so the CLI prints it as one line."""
