"""Policies for the GAFD environment: the paper's baseline, random, an exhaustive oracle, MaskablePPO.

``agents`` sits on top of ``envs`` (configs -> gafd -> envs -> agents); nothing below imports it.
"""

import importlib.util
from pathlib import Path

#: the shipped MaskablePPO policy, a safe policy file (tensors and JSON, see ``agents.checkpoint``;
#: ``gafd train`` writes one like it; see its README.md)
CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "ppo_gafd.pt"
#: training config shipped with the repository
TRAIN_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train" / "ppo.yaml"



def repo_relative(path: str | Path) -> str:
    """``path`` relative to the repository root when it lies inside it (as run files record it)."""
    root = Path(__file__).resolve().parents[1]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)


#: the packages of the ``rl`` extra the agents' commands import (torch, SB3, sb3-contrib, TensorBoard)
RL_MODULES = ("torch", "stable_baselines3", "sb3_contrib", "tensorboard")


def require_rl(command: str, modules: tuple[str, ...] = RL_MODULES) -> None:
    """Refuse ``command`` in one line when a package of the ``rl`` extra is missing (looked up, not
    imported).

    Raises:
        gafd.errors.MissingExtraError: naming the missing packages and the install command.
    """
    from gafd.errors import MissingExtraError

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtraError(f"{command} needs the rl extra ({', '.join(missing)} not installed): "
                                f"install gafd[rl] (pip install -c constraints.txt -e \".[rl]\")")
