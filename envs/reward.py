"""The reward weights of the decision environment (``configs/env/reward.yaml``); the reward
itself is :meth:`envs.multifunction_finger.MultiFunctionFingerEnv`'s (its manual's Rewards table)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from gafd.config import CONFIG_DIR, read_yaml, validate

__all__ = ["REWARD_FILE", "RewardWeights", "load_reward_weights"]

#: reward weights shipped with the environment
REWARD_FILE = CONFIG_DIR / "env" / "reward.yaml"


class RewardWeights(BaseModel):
    """Weights of the final reward (``configs/env/reward.yaml``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    epsilon: float = Field(default=1.0, ge=0)
    success: float = Field(default=1.0, ge=0)
    collision_free: float = Field(default=0.5, ge=0)
    infeasible_penalty: float = Field(default=1.0, ge=0)
    invalid_action_penalty: float = Field(default=1.0, ge=0)


def load_reward_weights(spec: str | Path | Mapping | RewardWeights | None = None) -> RewardWeights:
    """Reward weights from a YAML file, a mapping, or the shipped ``configs/env/reward.yaml``."""
    if isinstance(spec, RewardWeights):
        return spec
    if isinstance(spec, Mapping):
        return validate(RewardWeights, dict(spec), "reward weights")
    path = Path(spec) if spec is not None else REWARD_FILE
    return validate(RewardWeights, read_yaml(path), str(path))
