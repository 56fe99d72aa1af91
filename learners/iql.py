"""IQL (Kostrikov, Nair & Levine, ICLR 2022, "Offline Reinforcement Learning with Implicit Q-Learning"), per agent.

Independent IQL (default): agent i learns from (o_i, a_i, r, o'_i) alone, with
twin critics Q_i^k(o_i, a_i) and their targets, a value network V_i(o_i) and a
Gaussian policy pi_i(a_i | o_i). Every loss evaluates dataset actions only:
  value (Eq. 5):    L_V = E[ L2^tau( min_k Q'^k_i(o_i, a_i) - V_i(o_i) ) ],  L2^tau(u) = |tau - 1(u < 0)| u^2
  critics (Eq. 6):  L_Q = E[ (r + gamma * (1 - done) * V_i(o'_i) - Q^k_i(o_i, a_i))^2 ]  (V_i without gradient)
  actor (Eq. 7):    L_pi = -E[ min(exp(beta * (min_k Q'^k_i(o_i, a_i) - V_i(o_i))), 100) * log pi_i(a_i | o_i) ]
  targets: Polyak averaging of the critics with tau_target.
`centralized=True` is the centralized-critic form: one Q^k(o, a) on the joint
observation and joint action and one V(o) on the joint observation; every
agent's actor is weighted by the team advantage A(o, a) = Q(o, a) - V(o). The
actors always see o_i alone: decentralized execution either way.
Acting: the mean of pi_i(o_i) (deterministic evaluation, as IQL's).

pi_i: mean = center + half-range * tanh(f_i(o_i)), a state-independent log std
(a parameter, clamped to [-20, 2]), as CORL's IQL for the MuJoCo tasks.
Defaults (the "paper" preset): the paper's MuJoCo locomotion settings, tau = 0.7,
beta = 3.0, 256-256 networks, Adam lr 3e-4, gamma 0.99, target tau 0.005, the
advantage weight clipped at 100 (its batch, 256, is the training loop's), and
its locomotion reward normalization: rewards times 1000 / (max - min episode
return of the dataset), from `LearnerSpec.return_range` (`return_span` = 1000;
0 leaves rewards as they are): beta's meaning depends on the rewards' scale,
and this is the scale its value was chosen at. "cpu" is the same.
Deviations: no cosine decay of the actor's learning rate (the learner does not
know the training budget at construction); observations not normalized; one
Adam over all networks with one backward pass (the three losses touch disjoint
parameters, so this equals three optimizers with the same learning rate).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from learners.common.base import TorchLearner, acting_inputs, network_inputs, setup_continuous
from learners.common.config import build_config
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.offline import expectile_loss, real_dims, squash, stacked_observations, twin
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class IQLConfig:
    """IQL's MuJoCo settings (the "paper" preset); "cpu" is the same (already 256 wide)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)  # the Q and V networks
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005  # target critics' Polyak rate
    expectile: float = 0.7  # IQL's tau in L2^tau
    beta: float = 3.0  # inverse temperature of the advantage weights
    max_weight: float = 100.0  # exp(beta A) is clipped here
    return_span: float = 1000.0  # rewards are scaled so that the data's episode returns span this much; 0: unscaled
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    centralized: bool = False  # Q(o, a) and V(o) on the joint observation and action
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile}")
        if self.beta < 0 or self.max_weight <= 0 or self.lr <= 0:
            raise ValueError("beta must be >= 0, max_weight and lr positive")
        if self.return_span < 0:
            raise ValueError(f"return_span must be >= 0 (0: rewards unscaled), got {self.return_span}")


def advantage_weights(advantage: torch.Tensor, beta: float, max_weight: float) -> torch.Tensor:
    """IQL's actor weights min(exp(beta * A), max_weight)."""
    return torch.exp(beta * advantage).clamp(max=max_weight)


def reward_scale(return_range: tuple[float, float] | None, return_span: float) -> float | None:
    """IQL's locomotion normalization: the factor that makes the data's episode returns span `return_span`
    (1 for a span of 0); None where the range is not known (a spec made without the data: it can act, not train)."""
    if return_span == 0:
        return 1.0
    if return_range is None:
        return None
    low, high = return_range
    if not high > low:
        raise ValueError(
            f"IQL cannot scale rewards by return_span / (max - min episode return): every episode returns {low}; pass return_span=0"
        )
    return return_span / (high - low)


class IQL(TorchLearner):
    name = "iql"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(IQLConfig, preset, config)
        self.reward_scale = reward_scale(spec.return_range, cfg.return_span)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        if cfg.centralized:
            self.members, obs_in, act_in = 1, self.encoder.joint_width, self.actions.joint_width
        else:
            self.members, obs_in, act_in = n, width, act_width
        m, critic_hidden = self.members, tuple(cfg.critic_hidden)
        # twin critics, head-major: member k * m + j is head k of member j
        self.q = StackedMLP(2 * m, obs_in + act_in, critic_hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.v = StackedMLP(m, obs_in, critic_hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.actor = StackedMLP(n, width, tuple(cfg.actor_hidden), act_width, init, pad_to=AMX_WIDTH).to(self.device)
        self.log_std = nn.Parameter(torch.zeros(n, 1, act_width, device=self.device))
        self.policy_parts = nn.ModuleDict({"actor": self.actor}).to(self.device)
        self.policy_parts.register_parameter("log_std", self.log_std)
        params = [*self.q.parameters(), *self.v.parameters(), *self.policy_parts.parameters()]
        self.optimizer = adam(params, cfg.lr)

    def components(self) -> dict[str, Any]:
        return {"q": self.q, "q_target": self.q_target, "v": self.v, "policy": self.policy_parts, "optimizer": self.optimizer}

    # --- pieces --------------------------------------------------------------------
    def views(self, batch: TorchBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The critics' observation, next observation and action, (members, B, width): each agent's, or the joint ones once."""
        if self.config.centralized:
            joint_actions = self.actions.joint(self.actions.stacked(batch.actions).transpose(0, 1))
            obs, next_obs = self.encoder.joint(batch.observations), self.encoder.joint(batch.next_observations)
            return obs.unsqueeze(0), next_obs.unsqueeze(0), joint_actions.unsqueeze(0)
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        return obs, next_obs, self.actions.stacked(batch.actions)

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        return squash(self.actor(obs).float(), self.actions)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(N, B): log pi_i(a_i | o_i) of a diagonal Gaussian over each agent's real dims."""
        log_std = self.log_std.clamp(self.config.log_std_min, self.config.log_std_max)
        z = (actions - self.mean(obs)) * torch.exp(-log_std)
        per_dim = -0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)
        return (per_dim * real_dims(self.actions)).sum(dim=-1)

    # --- one update ----------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        if self.reward_scale is None:
            raise ValueError(
                "IQL scales rewards by return_span / (max - min episode return) and its LearnerSpec has no return_range: "
                "build the spec with LearnerSpec.from_dataset(dataset), or pass return_span=0 to leave rewards unscaled"
            )
        batch = network_inputs(batch, self.config.observations)
        cfg, m = self.config, self.members
        obs, next_obs, actions = self.views(batch)
        with autocast(self.device, self.bf16):
            x = torch.cat([obs, actions], dim=-1)
            with torch.no_grad():
                q_target = twin(self.q_target, x, m).min(dim=0).values  # (m, B)
                next_v = self.v(next_obs)[..., 0]
                y = self.reward_scale * batch.rewards + cfg.gamma * batch.not_done * next_v
            v = self.v(obs)[..., 0]  # (m, B)
            value_loss = expectile_loss(q_target - v, cfg.expectile).mean(dim=-1).sum()
            q = twin(self.q, x, m)  # (2, m, B)
            critic_loss = (q - y).square().mean(dim=-1).sum()
            weights = advantage_weights(q_target - v.detach(), cfg.beta, cfg.max_weight)  # (m, B), broadcast over agents
            own_obs = self.encoder.stacked(batch.observations)
            log_prob = self.log_prob(own_obs, self.actions.stacked(batch.actions))  # (N, B)
            actor_loss = -(weights * log_prob).mean(dim=-1).sum()
        self.optimizer.zero_grad(set_to_none=True)
        (value_loss + critic_loss + actor_loss).backward()
        self.optimizer.step()
        soft_update(self.q_target, self.q, cfg.tau)
        return {
            "value_loss": value_loss.detach(),
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "v_mean": v.mean().detach(),
            "weight_mean": weights.mean(),
        }

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: the mean of pi_i(o_i), on o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        with autocast(self.device, self.bf16):
            action = self.mean(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}
