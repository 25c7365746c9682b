"""Checks of what callers hand the environment: reset options and actions."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from gafd.design_config import DesignConfig, load_design_config
from gafd.errors import ConfigError

from envs.errors import InvalidAction
from envs.tasks import TaskSet

__all__ = ["action_index", "check_reset_options"]


def check_reset_options(options: Any, task_set: TaskSet) -> tuple[dict[str, Any], DesignConfig | None, int]:
    """(the reset options without their None values, the task they name or None, its index in
    the task set or -1), or a ConfigError naming the option and what it accepts; called before
    anything of the environment's state changes."""
    if options is None:
        return {}, None, -1
    if not isinstance(options, Mapping):
        raise ConfigError(f"reset options must be a dict (keys: task, task_index, save_design) or None, got {type(options).__name__} {options!r:.60}")
    unknown = [k for k in options if k not in ("task", "task_index", "save_design")]
    if unknown:
        raise ConfigError(f"reset options {', '.join(sorted(map(repr, unknown)))} unknown; allowed: task, task_index, save_design")
    out = {k: v for k, v in options.items() if v is not None}
    if "task" in out and "task_index" in out:
        raise ConfigError("reset options task and task_index both given: give one of them")
    if "save_design" in out and not isinstance(out["save_design"], (str, os.PathLike)):
        v = out["save_design"]
        raise ConfigError(f"reset option save_design must be a folder path (str or os.PathLike), got {type(v).__name__} {v!r:.60}")
    cfg, index = None, -1
    if "task" in out:
        cfg = out["task"]
        if not isinstance(cfg, (DesignConfig, str, os.PathLike)):
            raise ConfigError(f"reset option task must be a DesignConfig or the name / path of a design config, got {type(cfg).__name__} {cfg!r:.60}")
        if not isinstance(cfg, DesignConfig):
            cfg = load_design_config(cfg)
    elif "task_index" in out:
        cfg = task_set.task(out["task_index"])  # checks the type and range (ConfigError)
        index = int(out["task_index"])
    return out, cfg, index


def action_index(action: Any, n: int) -> int:
    """``action`` as an int in 0..n-1 (``n``: the size of ``Discrete(n)``), or InvalidAction saying what it was.

    Accepted: a Python int, a numpy integer scalar of any width (signed or not) or a 0-d
    integer array, in range; that is every member of ``Discrete(n_actions)`` but ``True`` /
    ``False`` (a bool is an int to Python, never a meant action). Floats (even 2.0), strings,
    arrays of another shape and out-of-range integers raise.
    """
    space = f"the action space Discrete({n}) (an integer in 0..{n - 1})"
    if isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer):
        action = action[()]
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        what = (f"an array of shape {action.shape} and dtype {action.dtype}" if isinstance(action, np.ndarray)
                else f"{type(action).__name__} {action!r:.60}")
        raise InvalidAction(f"action must be one integer of {space}, got {what}")
    a = int(action)
    if not 0 <= a < n:
        raise InvalidAction(f"action {a!r:.60} is outside {space}")
    return a
