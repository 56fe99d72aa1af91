"""OMAR (Pan, Huang, Ma & Xu, ICML 2022, "Plan Better Amid Conservatism: Offline Multi-Agent RL with Actor Rectification").

Independent learners with CQL-regularized critics and a rectified actor. Per
agent i: a deterministic actor pi_i(o_i) and twin critics Q^k_i(o_i, a_i), each
with a target copy, all agents batched.
  critic (TD3 without target smoothing, plus CQL(H) of Kumar et al. 2020):
      y = r + gamma * (1 - done) * min_k Q'^k_i(o'_i, pi'_i(o'_i))
      L_Q = sum_k E[(Q^k_i(o_i, a_i) - y)^2]
            + alpha * sum_k E[ T log sum_j exp((Q^k_i(o_i, a_j) - log p(a_j)) / T) - Q^k_i(o_i, a_i) ]
      over a_j: `cql_samples` each of uniform actions, pi_i(o_i) + noise and pi_i(o'_i) + noise
      (noise ~ N(0, 0.2^2)), each value corrected by its sampling log-density.
  actor rectification: a zeroth-order (CEM) search on Q^1_i(o_i, .) from
      N(mu, sigma^2): `iterations` rounds of `samples` draws, refit to the `elites`
      best (carried to the next round); a^_i = the better of the search's best and
      pi_i(o_i) under Q^1_i, without gradient.
      L_pi = coe * E||pi_i(o_i) - a^_i||^2 - (1 - coe) * E[Q^1_i(o_i, pi_i(o_i))] + 1e-3 * E||pi_i(o_i)||^2
  gradients clipped to norm 0.5 (critics, then actors, each stepped after its
  loss, as the release), targets Polyak-averaged with tau.
Acting: agent i takes pi_i(o_i); decentralized.

Defaults (the "paper" preset): OMAR's release for multi-agent MuJoCo
(ling-pan/OMAR, main.py and algorithms/maddpg.py): 256-256 networks, Adam lr
3e-4, gamma 0.99, tau 0.005, batch 256 (the training loop's), CQL temperature
1.0 with 10 samples of each kind and noise 0.2, CEM 2 iterations x 20 samples,
5 elites, mu 0, sigma 2.0. The release sets coe and alpha per dataset kind
(`RELEASE_PER_DATASET`, its HalfCheetah table): the defaults are its "medium"
pair, coe 0.7 and alpha 1.0; pass another pair with `--hyper`. "cpu" is the same.
Deviations: the release samples a separate batch for each agent, here all agents
learn from the same rows (one batched update); the release clips the norm of
each agent's twin critic together, here each head's (and each actor's) norm is
clipped on its own (stacked parameters hold all agents); CEM's mean and std are
in units of each agent's half-range around the box's center (the same numbers on
MuJoCo's [-1, 1] boxes); the uniform samples' density is the box's.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, acting_inputs, network_inputs, setup_continuous
from learners.common.config import build_config
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.offline import (
    actor_critic_components,
    cem_search,
    clip_grad_norm_per_member,
    conservative_gap,
    cql_samples,
    per_agent_mse,
    squash,
    stacked_observations,
    twin,
)
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch

# the release's (coe, cql_alpha) per HalfCheetah dataset kind (the env_config_map of its algorithms/maddpg.py)
RELEASE_PER_DATASET: dict[str, dict[str, float]] = {
    "random": {"coe": 1.0, "cql_alpha": 1.0},
    "medium-replay": {"coe": 0.9, "cql_alpha": 5.0},
    "medium": {"coe": 0.7, "cql_alpha": 1.0},
    "expert": {"coe": 0.5, "cql_alpha": 5.0},
}


@dataclass(frozen=True)
class OMARConfig:
    """The release's multi-agent MuJoCo values (the "paper" preset); "cpu" is the same (already 256 wide)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4  # actors and critics
    gamma: float = 0.99
    tau: float = 0.005
    cql_alpha: float = 1.0  # weight of the CQL term
    cql_temperature: float = 1.0  # T of the logsumexp
    cql_samples: int = 10  # of each kind: uniform, pi(o) + noise, pi(o') + noise
    cql_noise: float = 0.2  # std of the noise on the policy's actions, in half-ranges
    coe: float = 0.7  # OMAR's tau: weight of the imitation of the rectified action against -Q
    cem_iterations: int = 2
    cem_samples: int = 20
    cem_elites: int = 5
    cem_mu: float = 0.0  # initial mean, in half-ranges from the box's center
    cem_sigma: float = 2.0  # initial std, in half-ranges
    action_reg: float = 1e-3  # weight of E||pi(o)||^2
    grad_clip: float = 0.5
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if not 0.0 <= self.coe <= 1.0:
            raise ValueError(f"coe must be in [0, 1], got {self.coe}")
        if self.cem_elites < 2 or self.cem_samples < self.cem_elites or self.cem_iterations < 1:
            raise ValueError("need cem_iterations >= 1 and cem_samples >= cem_elites >= 2 (the elites' std needs two)")
        if self.cql_samples < 1 or self.cql_temperature <= 0 or self.cql_alpha < 0:
            raise ValueError("need cql_samples >= 1, cql_temperature > 0 and cql_alpha >= 0")


class OMAR(TorchLearner):
    name = "omar"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(OMARConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        self.actor = StackedMLP(n, width, tuple(cfg.actor_hidden), act_width, init, pad_to=AMX_WIDTH).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        # twin critics per agent, head-major: member k * N + i is head k of agent i
        hidden = tuple(cfg.critic_hidden)
        self.critic = StackedMLP(2 * n, width + act_width, hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_optimizer = adam(list(self.actor.parameters()), cfg.lr)
        self.critic_optimizer = adam(list(self.critic.parameters()), cfg.lr)

    def components(self) -> dict[str, Any]:
        return actor_critic_components(self)

    def pi(self, obs: torch.Tensor, network: StackedMLP | None = None) -> torch.Tensor:
        return squash((network or self.actor)(obs).float(), self.actions)

    def q1(self, obs: torch.Tensor, candidates: torch.Tensor, frozen: bool = True) -> torch.Tensor:
        """Q^1_i(o_i, a) for (N, B, k, W) candidate actions: (N, B, k)."""
        n, b, k, w = candidates.shape
        x = torch.cat([obs.unsqueeze(2).expand(-1, -1, k, -1), candidates], dim=-1).reshape(n, b * k, -1)
        return self.critic(x, members=slice(0, n), frozen=frozen).view(n, b, k)

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
        cfg, n = self.config, len(self.agents)
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        actions = self.actions.stacked(batch.actions)
        b = actions.shape[1]
        with autocast(self.device, self.bf16):
            with torch.no_grad():
                q_next = twin(self.critic_target, torch.cat([next_obs, self.pi(next_obs, self.actor_target)], dim=-1), n)
                y = batch.rewards + cfg.gamma * batch.not_done * q_next.min(dim=0).values  # (N, B)
                sampled, log_density = cql_samples(
                    self.pi(obs), self.pi(next_obs), cfg.cql_samples, cfg.cql_noise, self.actions, self.generator
                )
            q = twin(self.critic, torch.cat([obs, actions], dim=-1), n)  # (2, N, B)
            k = sampled.shape[2]
            x = torch.cat([obs.unsqueeze(2).expand(-1, -1, k, -1), sampled], dim=-1).reshape(n, b * k, -1)
            q_sampled = twin(self.critic, x, n).view(2, n, b, k) - log_density
            td_loss = (q - y).square().mean(dim=-1).sum()
            cql_loss = conservative_gap(q, q_sampled, cfg.cql_temperature).mean(dim=-1).sum()
            critic_loss = td_loss + cfg.cql_alpha * cql_loss
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        clip_grad_norm_per_member([self.critic], cfg.grad_clip)
        self.critic_optimizer.step()

        with autocast(self.device, self.bf16):
            policy_actions = self.pi(obs)  # (N, B, W)
            q_pi = self.q1(obs, policy_actions.unsqueeze(2))[..., 0]  # (N, B), gradient to the actor only
            with torch.no_grad():
                searched, searched_q = cem_search(
                    lambda a: self.q1(obs, a), b, self.actions, cfg.cem_mu, cfg.cem_sigma,
                    cfg.cem_iterations, cfg.cem_samples, cfg.cem_elites, self.generator,
                )  # fmt: skip
                better = (searched_q > q_pi).unsqueeze(-1)
                rectified = torch.where(better, searched, policy_actions)
            imitation = per_agent_mse(policy_actions, rectified, self.actions)
            regularizer = per_agent_mse(policy_actions, torch.zeros_like(policy_actions), self.actions)
            actor_loss = (cfg.coe * imitation - (1 - cfg.coe) * q_pi.mean(dim=-1) + cfg.action_reg * regularizer).sum()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        clip_grad_norm_per_member([self.actor], cfg.grad_clip)
        self.actor_optimizer.step()
        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.actor_target, self.actor, cfg.tau)
        return {
            "td_loss": td_loss.detach(),
            "cql_loss": cql_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_mean": q.mean().detach(),
            "rectified_share": better.float().mean(),
        }

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: pi_i(o_i), on o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        with autocast(self.device, self.bf16):
            action = self.pi(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}
