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
      lambda_i per row, `lambda_weights`:
        "uniform" (default): lambda_i = 1 / N, the release's default (its README's "tau = 0").
        "softmin": lambda_i(s) = softmin_i(cf_tau * log(pi_i(a_i | o_i) / mu_i(a_i | s))) at a_i = pi_i(o_i),
          = exp(-cf_tau r_i) / sum_j exp(-cf_tau r_j), r_i the log-ratio, without gradient (the release's
          --cf_weight, get_cf_weight): the agent whose action the data supports least weighs least.
          log pi_i = the density of N(pi_i(o_i), (cql_noise * h_i)^2) at its center (h_i the half-range),
          a constant, as the release (a deterministic actor has no density of its own);
          log mu_i = the importance-sampling estimate log (1/L) sum_l p(a_i | s, z_l) p(z_l) / q(z_l | s, a_i)
          of a behavior VAE per agent (StackedVAE), L = `behavior_samples`, decoder std sqrt(kl_weight / 4),
          trained alongside, one step per update on the batch's (s, a_i):
          L_mu = sum_i E||a_i - dec_i(s, z)||^2 + kl_weight * KL(q_i(z | s, a_i) || N(0, 1)).
  actor, every `critic_updates_per_actor` critic updates, counterfactual too:
      L_pi = -mean_i E[Q^1(s, (a_-i, pi_i(o_i)))] + 1e-3 * sum_i E||pi_i(o_i)||^2
  gradients clipped to norm 0.5; the targets are Polyak-averaged with tau after each actor update.
Acting: agent i takes pi_i(o_i); decentralized.

Defaults (the "paper" preset): the release's multi-agent MuJoCo settings
(thu-rllab/CFCQL, continuous/): 256-256 networks, Adam lr 3e-4, gamma 0.99,
tau 0.005, batch 256 (the training loop's), 5 critic updates per actor update,
target noise 0.05, CQL temperature 1.0 with 10 samples of each kind, noise 0.2,
alpha 1.0 (the release's HalfCheetah "medium" value; its table: random 0.1,
medium-replay 0.4, medium 1.0, expert 1.7). "cpu" is the same. Softmin's
behavior VAE: the release's train_vae.py (750-750, lr 1e-4, beta 0.5, latent
2 x action dim) and get_cf_weight (20 importance samples, cf_tau 1.0).
Deviations: lambda_i is uniform by default, as the release. Softmin is read
from the release's code (softmin over agents of cf_tau * log(pi_i / mu_i));
the paper's own equation for it was not checked here. The release's behavior
model is one VAE on (s, joint action) pretrained for 1e5 steps, its per-agent
log mu_i the shared-latent estimate with only agent i's part of the decoder
likelihood; here each agent has its own VAE on (s, a_i), trained alongside
the critic from the first update (its early weights follow an untrained
density). log pi_i counts each agent's own action dims and box (the release:
equal dims, [-1, 1]). The release draws 4 extra
batches for its extra critic updates inside one call; here every `update` is
one critic update on its batch and the actor steps on every 5th. The release
adds a 1e-5 uniform jitter to the others' dataset actions; omitted. Norms are
clipped per stacked member (each critic head, each agent's actor).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import acting_inputs, network_inputs, setup_continuous
from learners.common.bcq import StackedVAE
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
    real_dims,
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
    # lambda_i: "uniform" (1 / N, the release's default, its tau = 0) or "softmin" (its --cf_weight, below)
    lambda_weights: str = "uniform"
    cf_tau: float = 1.0  # softmin's temperature (the release's cf_tau); 0 gives uniform weights
    # softmin's behavior model, the release's train_vae.py values: a VAE per agent on (s, a_i)
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_latent_dim: int | None = None  # None: 2 x the widest agent's action dimension
    behavior_lr: float = 1e-4
    behavior_kl_weight: float = 0.5  # also sets the decoder's std in the density estimate, sqrt(weight / 4)
    behavior_samples: int = 20  # importance samples per density estimate
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.cql_samples < 1 or self.cql_temperature <= 0 or self.cql_alpha < 0:
            raise ValueError("need cql_samples >= 1, cql_temperature > 0 and cql_alpha >= 0")
        if self.critic_updates_per_actor < 1:
            raise ValueError(f"critic_updates_per_actor must be >= 1, got {self.critic_updates_per_actor}")
        if self.lambda_weights not in ("uniform", "softmin"):
            raise ValueError(f"lambda_weights must be 'uniform' or 'softmin', got {self.lambda_weights!r}")
        if self.cf_tau < 0 or self.behavior_samples < 1 or self.behavior_kl_weight <= 0:
            raise ValueError("need cf_tau >= 0, behavior_samples >= 1 and behavior_kl_weight > 0")


SOFTMIN_FIELDS = (
    "lambda_weights",
    "cf_tau",
    "behavior_hidden",
    "behavior_latent_dim",
    "behavior_lr",
    "behavior_kl_weight",
    "behavior_samples",
)


def counterfactual_actions(dataset: torch.Tensor, replacements: torch.Tensor) -> torch.Tensor:
    """(N, B, k, N, W): for agent i (dim 0), the dataset's joint action with only agent i's part replaced.

    `dataset` (N, B, W) per-agent actions, `replacements` (N, B, k, W) agent i's k candidates.
    """
    n, b, k, w = replacements.shape
    joint = dataset.transpose(0, 1).reshape(1, b, 1, n, w).expand(n, b, k, n, w).clone()
    index = torch.arange(n, device=dataset.device)
    joint[index, :, :, index] = replacements
    return joint


def counterfactual_weights(log_ratio: torch.Tensor, cf_tau: float) -> torch.Tensor:
    """lambda (N, B): softmin over agents (dim 0) of cf_tau * log(pi_i / mu_i), per row; sums to 1 over agents.

    The agent whose action is least likely under the behavior policy, relative to its own policy's
    density, gets the smallest weight (the release's get_cf_weight); cf_tau = 0 gives 1 / N.
    """
    return torch.softmax(-cf_tau * log_ratio, dim=0)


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
        self.softmin = cfg.lambda_weights == "softmin"
        if self.softmin:  # built last: "uniform" draws nothing more from the generators than before
            low, high = self.actions.low.cpu(), self.actions.high.cpu()
            self.behavior_latent = cfg.behavior_latent_dim or 2 * act_width
            self.behavior = StackedVAE(
                n, encoded_dim(spec.state_space), low, high, tuple(cfg.behavior_hidden), self.behavior_latent,
                log_std_range=(-4.0, 15.0), latent_clip=0.5, execution_samples=1, generator=init,
            ).to(self.device)  # fmt: skip
            self.behavior_optimizer = adam(list(self.behavior.parameters()), cfg.behavior_lr)
            # log pi_i(pi_i(o_i)): the density of the CQL samples' noise N(pi_i(o_i), (cql_noise * h_i)^2) at its center
            scale = half_range(self.actions)[:, 0]
            log_scale = torch.where(scale > 0, scale, torch.ones_like(scale)).log().sum(dim=-1)
            self.log_pi = (-self.actions.dim_counts * math.log(cfg.cql_noise * math.sqrt(2 * math.pi)) - log_scale).view(n, 1)
        self.updates = 0
        self.held = {"actor_loss": torch.zeros((), device=self.device)}

    def _config_record(self) -> dict[str, Any]:
        """Without softmin's fields under "uniform": checkpoints saved before `lambda_weights` existed still load."""
        record = super()._config_record()
        return record if self.softmin else {k: v for k, v in record.items() if k not in SOFTMIN_FIELDS}

    def components(self) -> dict[str, Any]:
        parts = actor_critic_components(self)
        if self.softmin:
            parts |= {"behavior": self.behavior, "behavior_optimizer": self.behavior_optimizer}
        return parts

    def pi(self, obs: torch.Tensor, network: StackedMLP | None = None) -> torch.Tensor:
        return squash((network or self.actor)(obs).float(), self.actions)

    def q_input(self, states: torch.Tensor, per_agent: torch.Tensor) -> torch.Tensor:
        """(..., state + joint action) from states (rows, S) broadcast over `per_agent`'s leading dims (..., rows, N, W)."""
        joint = self.actions.joint(per_agent)
        return torch.cat([states.expand(*joint.shape[:-1], -1), joint], dim=-1)

    @torch.no_grad()
    def lambda_weights(self, states: torch.Tensor, policy_actions: torch.Tensor) -> torch.Tensor:
        """(N, B) counterfactual weights without gradient: softmin_i(cf_tau * (log pi_i - log mu_i(pi_i(o_i) | s)))."""
        n, b = policy_actions.shape[:2]
        noise = torch.randn(n, b, self.config.behavior_samples, self.behavior_latent, generator=self.generator, device=self.device)
        condition = states.unsqueeze(0).expand(n, -1, -1)
        decoder_std = math.sqrt(self.config.behavior_kl_weight / 4)
        log_mu = self.behavior.log_density(condition, policy_actions, noise, real_dims(self.actions), decoder_std)
        return counterfactual_weights(self.log_pi - log_mu, self.config.cf_tau)

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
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
                policy_now = self.pi(obs)
                sampled, log_density = cql_samples(
                    policy_now, self.pi(next_obs), cfg.cql_samples, cfg.cql_noise, self.actions, self.generator
                )
                k = sampled.shape[2]
                candidates = counterfactual_actions(actions, sampled)  # (N, B, k, N, W)
                weights = self.lambda_weights(states, policy_now) if self.softmin else None  # (N, B)
            q = twin(self.critic, self.q_input(states, actions.transpose(0, 1)), 1)[:, 0]  # (2, B)
            x = self.q_input(states.unsqueeze(1), candidates).reshape(n * b * k, -1)
            q_sampled = self.critic(x).view(2, n, b, k) - log_density  # agent i's candidates, the others' data
            gaps = conservative_gap(q.unsqueeze(1), q_sampled, cfg.cql_temperature)  # (2, N, B)
            if weights is None:
                cql_loss = gaps.mean(dim=1).mean(dim=-1).sum()  # lambda_i = 1 / N
            else:
                cql_loss = (gaps * weights).sum(dim=1).mean(dim=-1).sum()
            td_loss = (q - y).square().mean(dim=-1).sum()
            critic_loss = td_loss + cfg.cql_alpha * cql_loss
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        clip_grad_norm_per_member([self.critic], cfg.grad_clip)
        self.critic_optimizer.step()
        metrics = {"td_loss": td_loss.detach(), "cql_loss": cql_loss.detach(), "q_mean": q.mean().detach()}
        if self.softmin:
            metrics |= {"behavior_loss": self.update_behavior(states, actions), "lambda_max": weights.max(dim=0).values.mean()}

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

    def update_behavior(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """One step of every agent's behavior VAE on the batch's (s, a_i) (BCQ's Eq. 3 loss, the release's train_vae.py)."""
        n, b = actions.shape[:2]
        noise = torch.randn(n, b, self.behavior_latent, generator=self.generator, device=self.device)
        with autocast(self.device, self.bf16):
            loss = self.behavior.loss(
                states.unsqueeze(0).expand(n, -1, -1), actions, noise, self.actions.dim_counts, self.config.behavior_kl_weight
            )
        self.behavior_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.behavior_optimizer.step()
        return loss.detach()

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: pi_i(o_i), on o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        with autocast(self.device, self.bf16):
            action = self.pi(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}
