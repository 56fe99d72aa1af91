"""MA-TD3+BC: TD3+BC (Fujimoto & Gu, NeurIPS 2021, "A Minimalist Approach to Offline RL") with a centralized critic.

Decentralized actors pi_i(o_i), deterministic, squashed into each agent's box,
with target copies; twin centralized critics Q^k(o, a) on the joint observation
o = (o_1, ..., o_N) and the joint action a = (a_1, ..., a_N), with target copies
(centralized training, decentralized execution, as in OMAR's and OG-MARL's
MA-TD3+BC baselines).
  target smoothing (TD3):  a'_i = clip(pi'_i(o'_i) + clip(eps, -c, c) * h_i, box),  eps ~ N(0, sigma^2), h_i the half-range
  critic:                  y = r + gamma * (1 - done) * min_k Q'^k(o', a'),  Q^k(o, a) <- y
  actor, every d updates (TD3+BC's objective with its lambda):
      lambda = alpha / mean_batch |Q^1(o, pi(o))|   (no gradient through lambda)
      loss   = -lambda * mean_batch Q^1(o, pi_1(o_1), ..., pi_N(o_N)) + sum_i mean ||pi_i(o_i) - a_i||^2
  targets: Polyak averaging with tau after each actor update.
Acting: agent i takes pi_i(o_i); decentralized.

Defaults (the "paper" preset): TD3+BC's own, alpha = 2.5, sigma = 0.2, c = 0.5,
d = 2, 256-256 networks, Adam lr 3e-4, gamma 0.99, tau 0.005 (its batch, 256, is
the training loop's setting: the toolkit's "cpu" preset), and its state
normalization, one of TD3+BC's two changes to TD3: every agent's o_i (and o'_i,
and at execution) becomes (o_i - mean) / (std + 1e-3) with the dataset's
feature-wise moments (`LearnerSpec.observation_moments`; the state's with
observations="state"; `normalize_observations=False` turns it off). "cpu" is
the same. Deviations: the Q term uses every agent's current policy action at
once (the joint policy's deterministic gradient, MADDPG-style) and one lambda
for the team, the BC term is a sum of per-agent MSEs.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import acting_inputs, network_inputs, setup_continuous
from learners.common.config import build_config
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.offline import (
    CountingLearner,
    ObservationNormalizer,
    actor_critic_components,
    clamp,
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
class MATD3BCConfig:
    """TD3+BC's values (the "paper" preset); "cpu" is the same (already 256 wide)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha: float = 2.5  # TD3+BC's weight of the Q term against BC
    policy_noise: float = 0.2  # target smoothing noise, in units of the half-range
    noise_clip: float = 0.5
    policy_freq: int = 2  # actor and target updates every this many critic updates
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    normalize_observations: bool = True  # TD3+BC's (x - mean) / (std + 1e-3) with the data's moments
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.alpha < 0 or self.policy_noise < 0 or self.noise_clip < 0:
            raise ValueError("alpha, policy_noise and noise_clip must be non-negative")
        if self.policy_freq < 1 or self.actor_lr <= 0 or self.critic_lr <= 0:
            raise ValueError("policy_freq must be >= 1 and the learning rates positive")


def td3bc_actor_loss(q: torch.Tensor, bc: torch.Tensor, alpha: float) -> torch.Tensor:
    """-lambda * mean Q + BC with lambda = alpha / mean |Q| (detached): TD3+BC's normalized objective."""
    lam = alpha / q.abs().mean().detach()
    return -lam * q.mean() + bc


class MATD3BC(CountingLearner):
    name = "matd3bc"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(MATD3BCConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        self.actor = StackedMLP(n, width, tuple(cfg.actor_hidden), act_width, init, pad_to=AMX_WIDTH).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        joint_in = self.encoder.joint_width + self.actions.joint_width
        self.critic = StackedMLP(2, joint_in, tuple(cfg.critic_hidden), 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_optimizer = adam(list(self.actor.parameters()), cfg.actor_lr)
        self.critic_optimizer = adam(list(self.critic.parameters()), cfg.critic_lr)
        self.normalizer = ObservationNormalizer(spec, cfg.observations).to(self.device) if cfg.normalize_observations else None
        self.updates = 0
        self.held = {k: torch.zeros((), device=self.device) for k in ("actor_loss", "bc_loss")}

    def components(self) -> dict[str, Any]:
        return actor_critic_components(self) | ({"normalizer": self.normalizer} if self.normalizer is not None else {})

    def pi(self, obs: torch.Tensor, network: StackedMLP | None = None) -> torch.Tensor:
        return squash((network or self.actor)(obs).float(), self.actions)

    def q_input(self, joint_obs: torch.Tensor, stacked_actions: torch.Tensor) -> torch.Tensor:
        """(B, joint obs + joint action) from the joint observation and (N, B, W) stacked actions."""
        return torch.cat([joint_obs, self.actions.joint(stacked_actions.transpose(0, 1))], dim=-1)

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
        if self.normalizer is not None:
            batch = self.normalizer.normalized_batch(batch)
        cfg = self.config
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        joint_obs, joint_next = self.encoder.joint(batch.observations), self.encoder.joint(batch.next_observations)
        actions = self.actions.stacked(batch.actions)
        with autocast(self.device, self.bf16):
            with torch.no_grad():
                eps = torch.randn(actions.shape, generator=self.generator, device=self.device) * cfg.policy_noise
                smoothed = self.pi(next_obs, self.actor_target) + eps.clamp(-cfg.noise_clip, cfg.noise_clip) * half_range(self.actions)
                q_next = twin(self.critic_target, self.q_input(joint_next, clamp(smoothed, self.actions)), 1)
                y = batch.rewards + cfg.gamma * batch.not_done * q_next.min(dim=0).values[0]  # (B,)
            q = twin(self.critic, self.q_input(joint_obs, actions), 1)[:, 0]  # (2, B)
            critic_loss = (q - y).square().mean(dim=-1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        metrics = {"critic_loss": critic_loss.detach(), "q_mean": q.mean().detach()}

        self.updates += 1
        if self.updates % cfg.policy_freq == 0:
            with autocast(self.device, self.bf16):
                policy_actions = self.pi(obs)
                q_pi = self.critic(self.q_input(joint_obs, policy_actions), members=slice(0, 1), frozen=True)[0, :, 0]
                bc = per_agent_mse(policy_actions, actions, self.actions).sum()
                actor_loss = td3bc_actor_loss(q_pi, bc, cfg.alpha)
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_optimizer.step()
            soft_update(self.critic_target, self.critic, cfg.tau)
            soft_update(self.actor_target, self.actor, cfg.tau)
            self.held = {"actor_loss": actor_loss.detach(), "bc_loss": bc.detach()}
        return metrics | self.held

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: pi_i(o_i), on o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        if self.normalizer is not None:
            observations = self.normalizer(observations)
        with autocast(self.device, self.bf16):
            action = self.pi(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}
