"""Checks of what callers hand the environment: constructor arguments, reset options and actions."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from gafd.design_config import DesignConfig, load_design_config
from gafd.errors import ConfigError

from envs.errors import InvalidAction
from envs.tasks import TaskSet

__all__ = ["action_index", "check_env_args", "check_reset_options"]


def check_env_args(*, max_parts: Any, k: Any, distinct_mm: Any, invalid_action: Any, render_mode: Any,
                   render_modes: list[str], design_cache_size: Any, pair_res_mm: Any = None, relative_reward: Any = False,
                   solo_features: Any = False) -> None:
    """The environment's constructor arguments, or a ConfigError naming the first bad one and
    what it accepts (see the ``Arguments`` table of :class:`envs.multifunction_finger.MultiFunctionFingerEnv`)."""
    if not (isinstance(max_parts, (int, np.integer)) and 1 <= int(max_parts) <= 8):
        raise ConfigError(f"max_parts must be an integer in 1..8 (a design has at most 8 parts), got {max_parts!r}")
    if not (isinstance(k, (int, np.integer)) and int(k) >= 1):
        raise ConfigError(f"k (grasp slots per part) must be an integer >= 1, got {k!r}")
    if not (isinstance(distinct_mm, (int, float)) and math.isfinite(distinct_mm) and distinct_mm >= 0):
        raise ConfigError(f"distinct_mm must be a finite number >= 0, got {distinct_mm!r}")
    if invalid_action not in ("raise", "penalize"):
        raise ConfigError(f"invalid_action must be 'raise' or 'penalize', got {invalid_action!r}")
    if render_mode is not None and render_mode not in render_modes:
        raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    if design_cache_size is not None and not (isinstance(design_cache_size, (int, np.integer)) and int(design_cache_size) >= 0):
        raise ConfigError(f"design_cache_size must be an integer >= 0 or None, got {design_cache_size!r}")
    if pair_res_mm is not None and not (isinstance(pair_res_mm, (int, float)) and not isinstance(pair_res_mm, bool)
                                        and math.isfinite(pair_res_mm) and 0.1 <= pair_res_mm <= 5.0):
        raise ConfigError(f"pair_res_mm must be None (exact pair shares) or a spacing in 0.1..5 mm, got {pair_res_mm!r}")
    if not isinstance(relative_reward, (bool, np.bool_)):
        raise ConfigError(f"relative_reward must be True or False, got {relative_reward!r}")
    if not isinstance(solo_features, (bool, np.bool_)):
        raise ConfigError(f"solo_features must be True or False, got {solo_features!r}")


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
