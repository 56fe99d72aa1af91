"""CFCQL (Shao, Qu, Chen, Ji & Zhang, NeurIPS 2023, "Counterfactual Conservative Q Learning for Offline MARL").

A centralized critic made conservative one agent at a time. Deterministic
actors pi_i(o_i) with target copies; twin critics Q^k(s, a) on the global state
s and the joint action a, with target copies.
  critic: y = r + gamma * (1 - done) * min_k Q'^k(s', a'),  a'_i = clip(pi'_i(o'_i) + N(0, 0.05^2), box)
      L_Q = sum_k E[(Q^k(s, a) - y)^2] + alpha * sum_k E[ sum_i lambda_i * CQL_i^k(s, a) ]
      CQL_i^k = T log sum_j exp((Q^k(s, (a_-i, a_i^j)) - log p(a_i^j)) / T) - Q^k(s, a)
      the counterfactual part: only agent i's action is replaced by the sampled a_i^j (uniform,
      pi_i(o_i) + noise, pi_i(o'_i) + noise, `cql_samples` each, noise 0.2), the others keep the
      dataset's a_-i, so the penalty grows with one agent's deviation, not with the joint one's.
      lambda_i = 1 / N (uniform).
  actor, every `critic_updates_per_actor` critic updates, counterfactual too:
      L_pi = -mean_i E[Q^1(s, (a_-i, pi_i(o_i)))] + 1e-3 * sum_i E||pi_i(o_i)||^2
  gradients clipped to norm 0.5; the targets are Polyak-averaged with tau after each actor update.
Acting: agent i takes pi_i(o_i); decentralized.

Defaults (the "paper" preset): the release's multi-agent MuJoCo settings
(thu-rllab/CFCQL, continuous/): 256-256 networks, Adam lr 3e-4, gamma 0.99,
tau 0.005, batch 256 (the training loop's), 5 critic updates per actor update,
target noise 0.05, CQL temperature 1.0 with 10 samples of each kind, noise 0.2,
alpha 1.0 (the release's HalfCheetah "medium" value; its table: random 0.1,
medium-replay 0.4, medium 1.0, expert 1.7). "cpu" is the same.
Deviations: lambda_i is uniform, the release's default; the paper's weights
lambda_i = softmin_i(cf_tau * log(pi_i / mu_i)) need a behavior density mu
from a separately pretrained VAE, not built here. The release draws 4 extra
batches for its extra critic updates inside one call; here every `update` is
one critic update on its batch and the actor steps on every 5th. The release
adds a 1e-5 uniform jitter to the others' dataset actions; omitted. Norms are
clipped per stacked member (each critic head, each agent's actor).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import setup_continuous
from learners.common.config import build_config
from learners.common.encoding import encode, encoded_dim
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.offline import (
    CountingLearner,
    actor_critic_components,
    clamp,
    clip_grad_norm_per_member,
    conservative_gap,
    cql_samples,
    half_range,
    per_agent_mse,
    squash,
    stacked_observations,
    twin,
)
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class CFCQLConfig:
    """The release's multi-agent MuJoCo values (the "paper" preset); "cpu" is the same (already 256 wide)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    target_noise: float = 0.05  # std of the noise on the target actions, in half-ranges
    cql_alpha: float = 1.0
    cql_temperature: float = 1.0
    cql_samples: int = 10  # of each kind: uniform, pi_i(o_i) + noise, pi_i(o'_i) + noise
    cql_noise: float = 0.2
    critic_updates_per_actor: int = 5  # the release's ca_ratio
    action_reg: float = 1e-3
    grad_clip: float = 0.5
    bf16: bool | None = None  # None: where the hardware has fast bf16
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.cql_samples < 1 or self.cql_temperature <= 0 or self.cql_alpha < 0:
            raise ValueError("need cql_samples >= 1, cql_temperature > 0 and cql_alpha >= 0")
        if self.critic_updates_per_actor < 1:
            raise ValueError(f"critic_updates_per_actor must be >= 1, got {self.critic_updates_per_actor}")


def counterfactual_actions(dataset: torch.Tensor, replacements: torch.Tensor) -> torch.Tensor:
    """(N, B, k, N, W): for agent i (dim 0), the dataset's joint action with only agent i's part replaced.

    `dataset` (N, B, W) per-agent actions, `replacements` (N, B, k, W) agent i's k candidates.
    """
    n, b, k, w = replacements.shape
    joint = dataset.transpose(0, 1).reshape(1, b, 1, n, w).expand(n, b, k, n, w).clone()
    index = torch.arange(n, device=dataset.device)
    joint[index, :, :, index] = replacements
    return joint


class CFCQL(CountingLearner):
    name = "cfcql"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(CFCQLConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        self.actor = StackedMLP(n, width, tuple(cfg.actor_hidden), act_width, init, pad_to=AMX_WIDTH).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        critic_in = encoded_dim(spec.state_space) + self.actions.joint_width
        self.critic = StackedMLP(2, critic_in, tuple(cfg.critic_hidden), 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_optimizer = adam(list(self.actor.parameters()), cfg.lr)
        self.critic_optimizer = adam(list(self.critic.parameters()), cfg.lr)
        self.updates = 0
        self.held = {"actor_loss": torch.zeros((), device=self.device)}

    def components(self) -> dict[str, Any]:
        return actor_critic_components(self)

    def pi(self, obs: torch.Tensor, network: StackedMLP | None = None) -> torch.Tensor:
        return squash((network or self.actor)(obs).float(), self.actions)

    def q_input(self, states: torch.Tensor, per_agent: torch.Tensor) -> torch.Tensor:
        """(..., state + joint action) from states (rows, S) broadcast over `per_agent`'s leading dims (..., rows, N, W)."""
        joint = self.actions.joint(per_agent)
        return torch.cat([states.expand(*joint.shape[:-1], -1), joint], dim=-1)

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg, n = self.config, len(self.agents)
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        states, next_states = encode(self.spec.state_space, batch.states), encode(self.spec.state_space, batch.next_states)
        actions = self.actions.stacked(batch.actions)  # (N, B, W)
        b = actions.shape[1]
        with autocast(self.device, self.bf16):
            with torch.no_grad():
                eps = torch.randn(actions.shape, generator=self.generator, device=self.device) * cfg.target_noise
                next_actions = clamp(self.pi(next_obs, self.actor_target) + eps * half_range(self.actions), self.actions)
                q_next = twin(self.critic_target, self.q_input(next_states, next_actions.transpose(0, 1)), 1)
                y = batch.rewards + cfg.gamma * batch.not_done * q_next.min(dim=0).values[0]  # (B,)
                sampled, log_density = cql_samples(
                    self.pi(obs), self.pi(next_obs), cfg.cql_samples, cfg.cql_noise, self.actions, self.generator
                )
                k = sampled.shape[2]
                candidates = counterfactual_actions(actions, sampled)  # (N, B, k, N, W)
            q = twin(self.critic, self.q_input(states, actions.transpose(0, 1)), 1)[:, 0]  # (2, B)
            x = self.q_input(states.unsqueeze(1), candidates).reshape(n * b * k, -1)
            q_sampled = self.critic(x).view(2, n, b, k) - log_density  # agent i's candidates, the others' data
            gaps = conservative_gap(q.unsqueeze(1), q_sampled, cfg.cql_temperature)  # (2, N, B)
            cql_loss = gaps.mean(dim=1).mean(dim=-1).sum()  # lambda_i = 1 / N
            td_loss = (q - y).square().mean(dim=-1).sum()
            critic_loss = td_loss + cfg.cql_alpha * cql_loss
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        clip_grad_norm_per_member([self.critic], cfg.grad_clip)
        self.critic_optimizer.step()
        metrics = {"td_loss": td_loss.detach(), "cql_loss": cql_loss.detach(), "q_mean": q.mean().detach()}

        self.updates += 1
        if self.updates % cfg.critic_updates_per_actor == 0:
            with autocast(self.device, self.bf16):
                policy_actions = self.pi(obs)  # (N, B, W)
                mixed = counterfactual_actions(actions, policy_actions.unsqueeze(2))[:, :, 0]  # (N, B, N, W)
                q_pi = self.critic(self.q_input(states, mixed).reshape(n * b, -1), members=slice(0, 1), frozen=True)
                regularizer = per_agent_mse(policy_actions, torch.zeros_like(policy_actions), self.actions).sum()
                actor_loss = -q_pi.mean() + cfg.action_reg * regularizer
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            clip_grad_norm_per_member([self.actor], cfg.grad_clip)
            self.actor_optimizer.step()
            soft_update(self.critic_target, self.critic, cfg.tau)
            soft_update(self.actor_target, self.actor, cfg.tau)
            self.held = {"actor_loss": actor_loss.detach()}
        return metrics | self.held

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Agent i: pi_i(o_i), on o_i alone."""
        with autocast(self.device, self.bf16):
            action = self.pi(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}
