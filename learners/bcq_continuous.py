"""BCQ for continuous actions (Fujimoto et al. 2019), run on the joint MDP (BCQ) or per agent (I-BCQ).

Per member (the whole team as one agent, or each agent): a conditional VAE
G(a | o), a perturbation model xi(o, a) with a target copy, and twin critics
Q^k(o, a), k = 1, 2, with target copies.
  G   <- reconstruction + kl_weight * KL on (o, a)                         (as Eq. 3)
  y   = r + gamma * (1 - done) * max_j Q_lam'(o', a'_j),  a'_j = xi'(o', G sample), n of them,
        Q_lam = lam * min_k Q^k + (1 - lam) * max_k Q^k                     (as Eq. 10, lam = 0.75)
  Q^k(o, a) <- y, a per-row weight on the squared error when a subclass defines one (MABCQ)
  xi  <- maximize Q^1(o, xi(o, a~)), a~ ~ G(o)
Acting: the best of n perturbed samples of G(o) under Q^1.

I-BCQ (`joint_view=False`): agent i learns from (o_i, a_i, r, o'_i) alone, as
if the others were part of the environment; decentralized by construction.
BCQ (`joint_view=True`): one member over the joint observation and the joint
action, the centralized reference (it needs every observation to act).

As in CAST-BCQ, one backward pass: the actor's loss goes through the critic
with detached weights and through detached VAE samples.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, acting_inputs, network_inputs, setup_continuous
from learners.common.bcq import StackedPerturbation, StackedVAE
from learners.common.config import CPU_NETWORKS, build_config
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class BCQContinuousConfig:
    """Defaults: the release's network sizes (the "paper" preset) with BCQ's own Phi and lambda."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": dict(CPU_NETWORKS)}

    vae_hidden: tuple[int, ...] = (750, 750)
    latent_dim: int | None = None  # None: 2 x the member's action dimension
    kl_weight: float = 0.5
    log_std_min: float = -4.0
    log_std_max: float = 15.0
    latent_clip: float = 0.5
    actor_hidden: tuple[int, ...] = (400, 300)
    phi: float = 0.05  # BCQ's default
    critic_hidden: tuple[int, ...] = (400, 300)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    lam: float = 0.75  # BCQ's clipped double-Q weight
    target_candidates: int = 10
    act_candidates: int = 100
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam}")
        if self.target_candidates < 1 or self.act_candidates < 1:
            raise ValueError("target_candidates and act_candidates must be positive")
        if self.phi < 0 or self.lr <= 0:
            raise ValueError(f"phi must be >= 0 and lr > 0, got phi={self.phi}, lr={self.lr}")


class ContinuousBCQ(TorchLearner):
    """Shared by I-BCQ, BCQ and MABCQ; `joint_view` picks the view, `td_weights` the TD loss's row weights."""

    joint_view: bool
    config_class: ClassVar[type] = BCQContinuousConfig

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(self.config_class, preset, config)
        self.init_generator = setup_continuous(self, spec, seed, cfg)  # construction only (subclasses add networks)
        low, high = self.actions.low.cpu(), self.actions.high.cpu()
        if self.joint_view:
            self.members, obs_dim = 1, self.encoder.joint_width
            low, high = self.actions.joint(low.transpose(0, 1)).unsqueeze(0), self.actions.joint(high.transpose(0, 1)).unsqueeze(0)
            self.dim_counts = torch.tensor([float(self.actions.joint_width)], device=self.device)
        else:
            self.members, obs_dim = len(self.agents), self.encoder.width
            self.dim_counts = self.actions.dim_counts
        act_dim, m, init = low.shape[-1], self.members, self.init_generator
        self.latent_dim = cfg.latent_dim or 2 * act_dim
        self.vae = StackedVAE(
            m, obs_dim, low, high, tuple(cfg.vae_hidden), self.latent_dim,
            log_std_range=(cfg.log_std_min, cfg.log_std_max), latent_clip=cfg.latent_clip,
            execution_samples=cfg.act_candidates, generator=init,
        ).to(self.device)  # fmt: skip
        self.perturb = StackedPerturbation(m, obs_dim, low, high, tuple(cfg.actor_hidden), cfg.phi, init).to(self.device)
        self.perturb_target = copy.deepcopy(self.perturb)
        # twin critics, head-major: member k * m + j is head k of member j
        hidden = tuple(cfg.critic_hidden)
        self.critic = StackedMLP(2 * m, obs_dim + act_dim, hidden, 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        params = [*self.vae.parameters(), *self.perturb.parameters(), *self.critic.parameters()]
        self.optimizer = adam(params, cfg.lr)

    def components(self) -> dict[str, Any]:
        return {
            "vae": self.vae,
            "perturb": self.perturb,
            "perturb_target": self.perturb_target,
            "critic": self.critic,
            "critic_target": self.critic_target,
            "optimizer": self.optimizer,
        }

    def _view(self, observations: Mapping[str, Any]) -> torch.Tensor:
        """(members, batch, width): the joint observation once, or each agent's own."""
        if self.joint_view:
            return self.encoder.joint(observations).unsqueeze(0)
        return self.encoder.stacked(observations)

    def _actions(self, actions: Mapping[str, Any]) -> torch.Tensor:
        stacked = self.actions.stacked(actions)
        return self.actions.joint(stacked.transpose(0, 1)).unsqueeze(0) if self.joint_view else stacked

    def _twin(self, network: StackedMLP, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(2, members, rows): both critic heads of every member."""
        x = torch.cat([obs, actions], dim=-1)
        return network(x.repeat(2, 1, 1)).view(2, self.members, -1)

    def td_weights(
        self, batch: TorchBatch, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor, next_value: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Row weights (members, batch) of the TD loss and the loss of any network that makes them; BCQ: none."""
        return None, None

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
        cfg = self.config
        obs, next_obs, actions = self._view(batch.observations), self._view(batch.next_observations), self._actions(batch.actions)
        m, b, k, lam = self.members, actions.shape[1], cfg.target_candidates, cfg.lam
        with autocast(self.device, self.bf16):
            noise = torch.randn(m, b, self.latent_dim, generator=self.generator, device=self.device)
            vae_loss = self.vae.loss(obs, actions, noise, self.dim_counts, cfg.kl_weight)
            with torch.no_grad():
                next_rows = next_obs.repeat_interleave(k, dim=1)  # (m, B k, W)
                rows = torch.cat([next_rows, obs], dim=1)  # plus one proposal per o for the actor
                proposals = self.vae.decode(rows, self.vae.prior(m, rows.shape[1], self.generator))
                candidates = self.perturb_target(next_rows, proposals[:, : b * k])
                q_next = self._twin(self.critic_target, next_rows, candidates)
                q_next = lam * q_next.min(dim=0).values + (1 - lam) * q_next.max(dim=0).values  # (m, B k)
                next_value = q_next.view(m, b, k).max(dim=2).values
                y = batch.rewards + cfg.gamma * batch.not_done * next_value  # (m, B)
            weights, weight_model_loss = self.td_weights(batch, obs, actions, next_obs, next_value)
            q = self._twin(self.critic, obs, actions)  # (2, m, B)
            errors = (q - y).square()
            critic_loss = (errors if weights is None else weights * errors).mean(dim=-1).sum()
            perturbed = self.perturb(obs, proposals[:, b * k :])
            actor_value = self.critic(torch.cat([obs, perturbed], dim=-1), members=slice(0, m), frozen=True)
            actor_loss = -actor_value.mean(dim=1).sum()

        total = vae_loss + critic_loss + actor_loss
        if weight_model_loss is not None:
            total = total + weight_model_loss
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        soft_update(self.critic_target, self.critic, cfg.tau)
        soft_update(self.perturb_target, self.perturb, cfg.tau)
        metrics = {
            "vae_loss": vae_loss.detach(),
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_mean": q.mean().detach(),
        }
        if weight_model_loss is not None:
            metrics |= {"weight_model_loss": weight_model_loss.detach(), "td_weight_max": weights.max()}
        return metrics

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The best of n perturbed VAE samples under Q^1: per agent on o_i (I-BCQ), or jointly on o (BCQ)."""
        observations = acting_inputs(observations, state, self.config.observations)
        m, k = self.members, self.config.act_candidates
        obs = self._view({a: np.asarray(observations[a])[None] for a in self.agents}).expand(m, k, -1)
        with autocast(self.device, self.bf16):
            candidates = self.perturb(obs, self.vae.decode(obs, self.vae.execution_latents))
            values = self.critic(torch.cat([obs, candidates], dim=-1), members=slice(0, m)).squeeze(-1)  # (m, k)
        best = candidates[torch.arange(m, device=self.device), values.argmax(dim=1)]  # (m, width)
        parts = self.actions.split_joint(best[0]) if self.joint_view else self.actions.split(best)
        return {agent: a.cpu().numpy() for agent, a in parts.items()}


class IndependentBCQContinuous(ContinuousBCQ):
    """I-BCQ: continuous BCQ per agent on its own observation, all agents batched."""

    name = "i-bcq"
    decentralized = True
    joint_view = False


class CentralizedBCQContinuous(ContinuousBCQ):
    """BCQ on the joint MDP: the centralized reference (acts on all observations)."""

    name = "bcq"
    decentralized = False
    joint_view = True
