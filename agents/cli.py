"""``gafd train`` and ``gafd compare`` (registered through the ``gafd.commands`` entry point)."""

from __future__ import annotations

import argparse


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add the agents' subcommands to the ``gafd`` parser."""
    return None
