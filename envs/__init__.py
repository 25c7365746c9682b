"""Gymnasium environments of GAFD.

Importing this package registers ``gafd/MultiFunctionFinger-v2``, ``-v1`` and ``-v0`` (entry point
:class:`envs.multifunction_finger.MultiFunctionFingerEnv`), so that::

    import gymnasium as gym
    import envs  # noqa: F401  (or rely on the ``gymnasium.envs`` entry point of the package)
    env = gym.make("gafd/MultiFunctionFinger-v1")   # part library, up to 6 parts, K = 4
    env = gym.make("gafd/MultiFunctionFinger-v0", task_set="case_studies")

v1 differs from v0 in its defaults (:data:`V1_DEFAULTS`): tasks of 2-6 parts from the part
library (``library:train``, prepared once by ``gafd library build``), K = 4 slots, and pair
features from the batched lattice merge (``pair_res_mm=1.0``), so the observation's pair-based
``action_features`` differ slightly from v0's exact ones. v0 keeps its published behaviour. v2 is
v1 with each slot's one-part design figures appended to its candidate row (:data:`V2_DEFAULTS`).

Modules: :mod:`envs.multifunction_finger` (the environment: reset, step, masks, observation,
reward), :mod:`envs.observation` (the episode state, observation space, observation and infos),
:mod:`envs.loading` (a task's stages 1-2 and features; drawing a task), :mod:`envs.tasks` (task
sets), :mod:`envs.cache` (its caches, one :class:`EnvCache` object), :mod:`envs.checks`
(constructor arguments, reset options and actions), :mod:`envs.outcome` (the final step's design,
figures and export), :mod:`envs.reward` (reward weights), :mod:`envs.render` (pictures),
:mod:`envs.errors` (``InvalidAction``); the candidate and pair features and the paper's order rule
are the library's (:mod:`gafd.candidates`). See ``docs/env.md``. The package never imports
``agents``; ``gafd`` never imports it.
"""

from __future__ import annotations

ENV_ID = "gafd/MultiFunctionFinger-v0"
ENV_ID_V1 = "gafd/MultiFunctionFinger-v1"
ENV_ID_V2 = "gafd/MultiFunctionFinger-v2"
#: the constructor arguments that ``gafd/MultiFunctionFinger-v1`` sets (any can be overridden in ``gym.make``)
V1_DEFAULTS: dict = {"task_set": "library:train", "max_parts": 6, "k": 4, "pair_res_mm": 1.0}
#: ``gafd/MultiFunctionFinger-v2``: v1's, and each slot's one-part design figures in the observation
V2_DEFAULTS: dict = {**V1_DEFAULTS, "solo_features": True}


def env_version(settings: dict) -> str:
    """The env version whose observation an env of these constructor ``settings`` has: ``"v2"``
    with ``solo_features``, ``"v1"`` with lattice pair shares (``pair_res_mm``), else ``"v0"``."""
    if settings.get("solo_features"):
        return "v2"
    return "v1" if settings.get("pair_res_mm") is not None else "v0"


def version_defaults(version: str) -> dict:
    """The constructor arguments a version sets besides v0's defaults (``task_set`` excluded)."""
    table = {"v0": {}, "v1": V1_DEFAULTS, "v2": V2_DEFAULTS}
    if version not in table:
        raise ValueError(f"unknown env version {version!r} (v0, v1, v2)")
    return {k: v for k, v in table[version].items() if k != "task_set"}

__all__ = ["ENV_ID", "ENV_ID_V1", "ENV_ID_V2", "V1_DEFAULTS", "V2_DEFAULTS", "MultiFunctionFingerEnv", "env_version",
           "register_envs", "version_defaults"]


def register_envs() -> None:
    """Register the GAFD environments with Gymnasium (idempotent; the ``gymnasium.envs`` entry point)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="envs.multifunction_finger:MultiFunctionFingerEnv",
            # no max_episode_steps: an episode has at most 3 * max_parts - 2 steps and ends itself
        )
    if ENV_ID_V1 not in registry:
        register(id=ENV_ID_V1, entry_point="envs.multifunction_finger:MultiFunctionFingerEnv", kwargs=dict(V1_DEFAULTS))
    if ENV_ID_V2 not in registry:
        register(id=ENV_ID_V2, entry_point="envs.multifunction_finger:MultiFunctionFingerEnv", kwargs=dict(V2_DEFAULTS))


def __getattr__(name: str):  # lazy: registering must not import the pipeline
    if name == "MultiFunctionFingerEnv":
        from envs.multifunction_finger import MultiFunctionFingerEnv

        return MultiFunctionFingerEnv
    raise AttributeError(name)


register_envs()
