"""A permutation-invariant MaskablePPO policy for the decision environment (DeepSets).

The actions of ``gafd/MultiFunctionFinger`` are parts (order phases) and grasp slots (grasp
phase), so a policy should score each action from what it is, in the context of all parts and
candidates, and not from its index. :class:`SetActorCriticPolicy` (an sb3-contrib
``MaskableActorCriticPolicy``) does that:

1. :class:`SetFeaturesExtractor` embeds every part (its features, the features of the slot chosen
   for it, whether and where it is placed in each finger's order, whether it is the part being
   decided) and every candidate (its features, its part's features, whether it is chosen) with
   shared MLPs, pools them (masked mean and max over the present parts and the valid candidates:
   DeepSets) into a context with the phase, and builds one token per action: in the grasp phase
   the embedding of that slot of the part being decided, in an order phase the embedding of that
   part, plus an embedding of the action's own features (``observation["action_features"]``).
2. The actor (:class:`SetScoringHead`) scores every action token with one shared MLP on
   ``[token, context]``: the logits are equivariant to a permutation of the parts (order phases)
   or of the slots (grasp phase), and padding actions are masked by MaskablePPO's mask.
3. The critic reads the pooled context only: the value is invariant to both permutations.

All sizes (``N`` parts, ``K`` slots, feature widths, the number of actions) are read from the
observation space, so the same code serves ``max_parts`` up to 8 and any ``k``; the number of
weights does not depend on ``N`` or ``K``. Observation entries (flat, row-major, as the env's
``observation_shapes``): ``candidates`` (N, K, Fc), ``parts`` (N, Fp), ``grasp_choice`` (N, K),
``phase`` (3,), ``current`` (N,), ``action_features`` (A, Fa) and, optionally, ``order`` (2, N, N).

Checkpoints: :mod:`agents.checkpoint` knows both classes by name; the architecture's sizes are
the extractor's keyword arguments (``embed_dim``) and ``net_arch`` (``pi``: the scoring MLP's
hidden sizes, ``vf``: the critic's), so a policy file rebuilds the policy from JSON alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from gafd.errors import ConfigError

__all__ = ["SetActorCriticPolicy", "SetFeaturesExtractor", "SetScoringHead", "observation_sizes"]

#: observation entries the policy reads (``order`` is optional)
REQUIRED_KEYS = ("candidates", "parts", "grasp_choice", "phase", "current", "action_features")


def observation_sizes(space: spaces.Dict) -> dict[str, int]:
    """``N``, ``K``, ``A`` (actions) and the feature widths ``Fc``, ``Fp``, ``Fa`` of a decision
    environment's observation space (its entries are flat Boxes; see the module docstring).

    Raises:
        ConfigError: an entry is missing or the sizes do not fit together.
    """
    if not isinstance(space, spaces.Dict):
        raise ConfigError(f"the set policy needs a Dict observation space, got {type(space).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in space.spaces]
    if missing:
        raise ConfigError(f"the set policy needs observation entries {list(REQUIRED_KEYS)}; missing {missing}")
    size = {k: int(np.prod(space.spaces[k].shape)) for k in space.spaces}
    n = size["current"]
    if n < 1 or size["grasp_choice"] % n or size["parts"] % n:
        raise ConfigError(f"observation sizes do not fit: current {n}, grasp_choice {size['grasp_choice']}, parts {size['parts']}")
    k = size["grasp_choice"] // n
    a = int(np.prod(space.spaces["action_mask"].shape)) if "action_mask" in space.spaces else max(n, k)
    if k < 1 or size["candidates"] % (n * k) or size["action_features"] % a or size["phase"] != 3:
        raise ConfigError(f"observation sizes do not fit: N={n}, K={k}, candidates {size['candidates']}, "
                          f"action_features {size['action_features']} for {a} actions, phase {size['phase']}")
    if "order" in size and size["order"] != 2 * n * n:
        raise ConfigError(f"observation entry 'order' has {size['order']} values, N={n} needs {2 * n * n}")
    return {"N": n, "K": k, "A": a, "Fc": size["candidates"] // (n * k), "Fp": size["parts"] // n,
            "Fa": size["action_features"] // a, "order": int("order" in size)}


def _mlp(sizes: list[int], act: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        layers.append(act())
    return nn.Sequential(*layers)


def _masked_pool(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """[mean, max] over axis 1 of ``x`` (B, S, d) where ``m`` (B, S) is 1; zeros where none is."""
    w = m.unsqueeze(-1)
    cnt = w.sum(1).clamp(min=1.0)
    mean = (x * w).sum(1) / cnt
    mx = torch.where(w > 0, x, torch.full_like(x, -1e9)).max(1).values
    mx = torch.where(m.sum(1, keepdim=True) > 0, mx, torch.zeros_like(mx))
    return torch.cat([mean, mx], -1)


class SetFeaturesExtractor(BaseFeaturesExtractor):
    """DeepSets encoder of the parts and candidates; outputs ``[action tokens (A x embed_dim), context]``.

    Args:
        observation_space: the env's Dict observation space (sizes are read from it).
        embed_dim: width of every embedding (part, candidate, action token, context).
    """

    def __init__(self, observation_space: spaces.Dict, embed_dim: int = 64) -> None:
        sz = observation_sizes(observation_space)
        if not (isinstance(embed_dim, int) and embed_dim >= 1):
            raise ConfigError(f"embed_dim must be an integer >= 1, got {embed_dim!r}")
        d = int(embed_dim)
        super().__init__(observation_space, features_dim=sz["A"] * d + d)
        self.sizes = sz
        self.embed_dim = d
        act = nn.ReLU
        n_part_in = sz["Fp"] + sz["Fc"] + 1 + 4 * sz["order"] + 1
        self.part_net = _mlp([n_part_in, d, d], act)
        self.cand_net = _mlp([sz["Fc"] + sz["Fp"] + 1, d, d], act)
        self.action_net = _mlp([sz["Fa"], d, d], act)
        self.context_net = _mlp([4 * d + 3 + 1, d, d], act)
        self.token_net = _mlp([3 * d + 3, d, d], act)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        s = self.sizes
        N, K, A = s["N"], s["K"], s["A"]
        B = obs["parts"].shape[0]
        parts = obs["parts"].reshape(B, N, s["Fp"])
        cands = obs["candidates"].reshape(B, N, K, s["Fc"])
        gc = obs["grasp_choice"].reshape(B, N, K)
        phase = obs["phase"].reshape(B, 3)
        cur = obs["current"].reshape(B, N)
        af = obs["action_features"].reshape(B, A, s["Fa"])
        present = parts[..., 0]  # PART_FEATURES[0] is "present"
        valid = cands[..., 0]  # CANDIDATE_FEATURES[0] is "valid"
        n_present = present.sum(1, keepdim=True).clamp(min=1.0)
        grasping = phase[:, :1]
        chosen = torch.einsum("bnk,bnkf->bnf", gc, cands)
        has_choice = gc.sum(-1, keepdim=True)
        part_in = [parts, chosen, has_choice]
        if s["order"]:
            order = obs["order"].reshape(B, 2, N, N)  # [jaw, position, part]
            pos = torch.arange(N, dtype=order.dtype, device=order.device).view(1, 1, N, 1)
            placed = order.sum(2)  # (B, 2, N)
            where = (order * pos).sum(2) / n_present.unsqueeze(1)  # position / parts
            part_in += [placed.transpose(1, 2), where.transpose(1, 2)]
        part_in.append((cur * grasping).unsqueeze(-1))  # the part being decided (grasp phase only)
        pe = self.part_net(torch.cat(part_in, -1)) * present.unsqueeze(-1)  # (B, N, d)
        ce_in = torch.cat([cands, parts.unsqueeze(2).expand(B, N, K, s["Fp"]), gc.unsqueeze(-1)], -1)
        ce = self.cand_net(ce_in) * valid.unsqueeze(-1)  # (B, N, K, d)
        # the order position being filled, as a share of the parts (order phases), permutation-free
        position = (cur * torch.arange(N, dtype=cur.dtype, device=cur.device)).sum(1, keepdim=True) / n_present
        position = position * (1.0 - grasping)
        ctx = self.context_net(torch.cat([
            _masked_pool(pe, present), _masked_pool(ce.reshape(B, N * K, -1), valid.reshape(B, N * K)), phase, position,
        ], -1))  # (B, d)
        d = self.embed_dim
        slot_tok = torch.einsum("bn,bnkd->bkd", cur * grasping, ce)  # slots of the part being decided
        tok = torch.zeros(B, A, d, dtype=pe.dtype, device=pe.device)
        tok[:, :K] = tok[:, :K] + slot_tok
        tok[:, :N] = tok[:, :N] + pe * (1.0 - grasping).unsqueeze(-1)
        tok = torch.cat([tok, self.action_net(af), ctx.unsqueeze(1).expand(B, A, d), phase.unsqueeze(1).expand(B, A, 3)], -1)
        tok = self.token_net(tok)  # (B, A, d)
        return torch.cat([tok.reshape(B, A * d), ctx], -1)


class SetScoringHead(nn.Module):
    """The actor and critic on :class:`SetFeaturesExtractor`'s output.

    ``forward_actor``: one logit per action from the shared MLP on ``[token, context]``, (B, A).
    ``forward_critic``: an MLP on the context only, (B, vf[-1]).
    """

    def __init__(self, n_actions: int, embed_dim: int, pi: list[int], vf: list[int], act: type[nn.Module]) -> None:
        super().__init__()
        self.n_actions, self.embed_dim = int(n_actions), int(embed_dim)
        self.score = nn.Sequential(_mlp([2 * embed_dim, *pi], act), nn.Linear(([2 * embed_dim] + list(pi))[-1], 1))
        self.value = _mlp([embed_dim, *vf], act)
        self.latent_dim_pi = self.n_actions
        self.latent_dim_vf = ([embed_dim] + list(vf))[-1]

    def _split(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        A, d = self.n_actions, self.embed_dim
        return f[:, : A * d].reshape(-1, A, d), f[:, A * d:]

    def forward_actor(self, f: torch.Tensor) -> torch.Tensor:
        tok, ctx = self._split(f)
        x = torch.cat([tok, ctx.unsqueeze(1).expand_as(tok)], -1)
        return self.score(x).squeeze(-1)

    def forward_critic(self, f: torch.Tensor) -> torch.Tensor:
        return self.value(self._split(f)[1])

    def forward(self, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(f), self.forward_critic(f)


class SetActorCriticPolicy(MaskableActorCriticPolicy):
    """MaskablePPO policy with per-action scoring on a DeepSets encoding (see the module docstring).

    Use: ``MaskablePPO(SetActorCriticPolicy, env, policy_kwargs={"features_extractor_kwargs":
    {"embed_dim": 64}, "net_arch": {"pi": [64], "vf": [64]}})``. The action logits come straight
    from the scoring head (no ``Linear`` over the action index); the value from the context.
    """

    def __init__(self, observation_space, action_space, lr_schedule, net_arch: Any = None, activation_fn=nn.Tanh,
                 *args: Any, features_extractor_class=SetFeaturesExtractor, features_extractor_kwargs: dict | None = None,
                 share_features_extractor: bool = True, **kwargs: Any) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ConfigError(f"the set policy needs a Discrete action space, got {type(action_space).__name__}")
        n_act = observation_sizes(observation_space)["A"]
        if int(action_space.n) != n_act:
            raise ConfigError(f"the action space has {action_space.n} actions, the observation describes {n_act}")
        if not share_features_extractor:
            raise ConfigError("the set policy shares its features extractor between actor and critic")
        if net_arch is None:
            net_arch = {"pi": [64], "vf": [64]}
        super().__init__(observation_space, action_space, lr_schedule, net_arch, activation_fn, *args,
                         features_extractor_class=features_extractor_class,
                         features_extractor_kwargs=features_extractor_kwargs,
                         share_features_extractor=True, **kwargs)

    def _build_mlp_extractor(self) -> None:
        arch = self.net_arch
        if isinstance(arch, list):
            pi, vf = list(arch), list(arch)
        else:
            pi, vf = list(arch.get("pi", [])), list(arch.get("vf", []))
        fe = self.features_extractor
        self.mlp_extractor = SetScoringHead(int(self.action_space.n), fe.embed_dim, pi, vf, self.activation_fn)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        # the head's scores are the logits: no Linear mixing the actions (it would not be equivariant)
        self.action_net = nn.Identity()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
