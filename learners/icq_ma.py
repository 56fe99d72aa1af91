"""ICQ-MA (Yang et al., NeurIPS 2021, "Believe What You See: Implicit Constraint Approach for Offline MARL"), continuous actions.

ICQ evaluates only actions found in the data. Per agent i: a critic Q_i(o_i, a_i)
with a target copy and a Gaussian policy pi_i(a_i | o_i). Shared: a QMIX-style
mixer on the global state s with a target copy,
  Q_tot(s, a) = sum_i w_i(s) Q_i(o_i, a_i) + b(s),   w(s) = softmax over agents (w_i >= 0, sum_i w_i = 1).
Critic (SARSA-like, implicit constraint):
  y = r + gamma * (1 - done) * omega * Q_tot'(s', a'),   a' the dataset's next joint action,
  omega = batch-softmax(Q_tot'(s', a') / beta) * (number of rows): exp(Q / beta) / Z with Z
  estimated over the batch rows that have a next action, optionally scaled by
  `critic_weight_scale` and clipped at `critic_weight_clip`; on an episode's last row
  (a time limit, no next action in the data) a'_i = the mean action of pi_i(o'_i), omega = 1.
  Q_tot(s, a) <- y.
Actor (advantage-weighted behavior cloning, decomposed per agent):
  A_i = w_i(s) * (Q_i(o_i, a_i) - E_{a ~ pi_i(o_i)} Q_i(o_i, a)), the expectation over
  `baseline_samples` samples of pi_i,
  loss_i = - mean over the batch of batch-softmax(A_i / alpha) * (rows) * log pi_i(a_i | o_i).
Acting: the mean of pi_i(o_i), clamped to the action box; decentralized.

Adapted to continuous actions here: pi_i is a diagonal Gaussian (mean center +
scale * tanh(.), log std clamped to [-5, 2]) and the advantage's baseline is a
sample mean; the release's TD(lambda) over episodes is replaced by one-step
targets, as in I-ICQ.

Temperatures: the defaults are those of ICQ's own continuous-control (MuJoCo) code
(YiqinYang/ICQ, ICQ_softmax/main.py and its ICQ/icq.py): beta = alpha = 600, omega
halved (`critic_weight_scale`) and clipped at 1 (`critic_weight_clip`). The SMAC
release's beta = 1000, alpha = 0.1, unscaled and unclipped (the discrete ICQ-MA's
defaults; pass critic_weight_scale=1, critic_weight_clip=None) diverge at MuJoCo's
reward scale: where gamma * omega > 1 for the batch's best rows their targets feed
on themselves (omega near 1.07 on Hopper's returns-to-go; Q_tot reached 4.8e6 in
1e4 updates), and alpha = 0.1 puts nearly a whole batch's weight on one row. With
the defaults omega stays near 0.5 (an effective discount near 0.5) and the actor's
weights near 1, so the learner is close to behavior cloning on Hopper.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, acting_inputs, network_inputs, setup_continuous
from learners.common.config import build_config
from learners.common.encoding import encode, encoded_dim
from learners.common.icq import batch_softmax_weights
from learners.common.networks import AMX_WIDTH, StackedMLP, adam, soft_update
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class ICQMAConfig:
    """Defaults: the release's critic sizes (the "paper" preset) and ICQ's continuous-control temperatures and weights."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {"actor_hidden": (256, 256), "critic_hidden": (256, 256)}}

    actor_hidden: tuple[int, ...] = (400, 300)
    critic_hidden: tuple[int, ...] = (400, 300)
    mixer_hidden: tuple[int, ...] = (64,)  # the state hypernetwork giving w(s) and b(s)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    beta: float = 600.0  # critic temperature (ICQ's MuJoCo code; its SMAC release: 1000)
    alpha: float = 600.0  # actor temperature (ICQ's MuJoCo code; its SMAC release: 0.1)
    baseline_samples: int = 10  # samples of pi_i for E_pi Q_i in the advantage
    critic_weight_scale: float = 0.5  # omega's factor (ICQ's MuJoCo code; its SMAC release: 1)
    critic_weight_clip: float | None = 1.0  # omega's ceiling (ICQ's MuJoCo code; None, none, as its SMAC release)
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.beta <= 0 or self.alpha <= 0 or self.baseline_samples < 1:
            raise ValueError(
                f"beta and alpha must be positive and baseline_samples >= 1, got {self.beta}, {self.alpha}, {self.baseline_samples}"
            )
        if self.critic_weight_scale <= 0 or (self.critic_weight_clip is not None and self.critic_weight_clip <= 0):
            raise ValueError(
                f"critic_weight_scale and critic_weight_clip must be positive, got {self.critic_weight_scale}, {self.critic_weight_clip}"
            )


def advantage_weights(q_taken: torch.Tensor, baseline: torch.Tensor, mixing_weights: torch.Tensor, alpha: float) -> torch.Tensor:
    """The actor's weights (N, batch): batch-softmax(w_i(s) (Q_i(o_i, a_i) - E_pi Q_i(o_i, .)) / alpha), mean 1 per agent."""
    advantage = mixing_weights * (q_taken - baseline)
    return batch_softmax_weights(advantage / alpha, torch.ones_like(advantage, dtype=torch.bool))


class ICQMA(TorchLearner):
    name = "icq-ma"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(ICQMAConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        self.q = StackedMLP(n, width + act_width, tuple(cfg.critic_hidden), 1, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.mixer = StackedMLP(1, encoded_dim(spec.state_space), tuple(cfg.mixer_hidden), n + 1, init, fp32_output=True).to(self.device)
        self.mixer_target = copy.deepcopy(self.mixer)
        self.policy = StackedMLP(n, width, tuple(cfg.actor_hidden), 2 * act_width, init, fp32_output=True, pad_to=AMX_WIDTH).to(self.device)
        params = [*self.q.parameters(), *self.mixer.parameters(), *self.policy.parameters()]
        self.optimizer = adam(params, cfg.lr)
        self.center, self.scale = (self.actions.high + self.actions.low) / 2, (self.actions.high - self.actions.low) / 2

    def components(self) -> dict[str, Any]:
        return {
            "q": self.q,
            "q_target": self.q_target,
            "mixer": self.mixer,
            "mixer_target": self.mixer_target,
            "policy": self.policy,
            "optimizer": self.optimizer,
        }

    # --- pieces ----------------------------------------------------------------
    def mixing(self, states: torch.Tensor, network: StackedMLP | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """w(s) (N, batch), non-negative and summing to one over the agents, and b(s) (batch,)."""
        out = (network or self.mixer)(states)[0]  # (B, N + 1)
        return torch.softmax(out[:, :-1], dim=-1).T, out[:, -1]

    def _policy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean (inside the box) and log std of pi_i(. | o_i): (N, rows, W) each."""
        mean, log_std = self.policy(obs).chunk(2, dim=-1)
        return self.center + self.scale * torch.tanh(mean), log_std.clamp(self.config.log_std_min, self.config.log_std_max)

    def _log_prob(self, mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Diagonal-Gaussian log pi_i(a_i | o_i) over each agent's real action dims: (N, rows)."""
        z = (actions - mean) * torch.exp(-log_std)
        per_dim = -0.5 * z.square() - log_std - 0.5 * math.log(2 * math.pi)
        return (per_dim * (self.scale > 0)).sum(dim=-1)

    def _q(self, network: StackedMLP, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return network(torch.cat([obs, actions], dim=-1)).squeeze(-1)

    # --- one update --------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
        cfg = self.config
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        actions, next_actions = self.actions.stacked(batch.actions), self.actions.stacked(batch.next_actions)
        states = encode(self.spec.state_space, batch.states)
        next_states = encode(self.spec.state_space, batch.next_states)
        has_next = batch.has_next_action.bool()
        n, b, _ = actions.shape
        with autocast(self.device, self.bf16):
            with torch.no_grad():
                # the next joint action: the dataset's within an episode, the policy's mean on its last row
                next_mean, _ = self._policy(next_obs)
                a_next = torch.where(has_next.view(1, b, 1), next_actions, next_mean)
                w_next, b_next = self.mixing(next_states, self.mixer_target)
                q_tot_next = (w_next * self._q(self.q_target, next_obs, a_next)).sum(dim=0) + b_next  # (B,)
                omega = cfg.critic_weight_scale * batch_softmax_weights(q_tot_next / cfg.beta, has_next & (batch.not_done > 0))
                if cfg.critic_weight_clip is not None:
                    omega = omega.clamp(max=cfg.critic_weight_clip)
                y = batch.rewards + cfg.gamma * batch.not_done * torch.where(has_next, omega * q_tot_next, q_tot_next)
            q_i = self._q(self.q, obs, actions)  # (N, B)
            w, bias = self.mixing(states)
            q_tot = (w * q_i).sum(dim=0) + bias
            critic_loss = (q_tot - y).square().mean()

            mean, log_std = self._policy(obs)
            with torch.no_grad():
                k = cfg.baseline_samples
                noise = torch.randn(n, b, k, self.actions.width, generator=self.generator, device=self.device)
                samples = mean.detach().unsqueeze(2) + log_std.detach().exp().unsqueeze(2) * noise
                samples = torch.maximum(torch.minimum(samples, self.actions.high.unsqueeze(2)), self.actions.low.unsqueeze(2))
                baseline = self._q(self.q, obs.repeat_interleave(k, dim=1), samples.view(n, b * k, -1)).view(n, b, k).mean(dim=-1)
                actor_weights = advantage_weights(q_i.detach(), baseline, w.detach(), cfg.alpha)
            actor_loss = -(actor_weights * self._log_prob(mean, log_std, actions)).mean(dim=-1).sum()

        self.optimizer.zero_grad(set_to_none=True)
        (critic_loss + actor_loss).backward()
        self.optimizer.step()
        soft_update(self.q_target, self.q, cfg.tau)
        soft_update(self.mixer_target, self.mixer, cfg.tau)
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_tot_mean": q_tot.mean().detach(),
            "actor_weight_max": actor_weights.max(),
            "critic_weight_max": omega.max(),  # above 1 / gamma the largest targets feed on themselves (beta vs the Q scale)
        }

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: the mean of pi_i(o_i); uses o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        with autocast(self.device, self.bf16):
            mean, _ = self._policy(obs)
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(mean[:, 0]).items()}
