"""ICQ-MA (Yang et al., NeurIPS 2021, "Believe What You See: Implicit Constraint Approach for Offline MARL"), discrete, masked actions.

The form of ICQ's SMAC release, without its recurrent agents and TD(lambda):
no joint action is ever listed, so it runs on any number of agents. Per agent i:
a critic Q_i(o_i, .) with a target copy and a policy pi_i(a | o_i, m_i), a
softmax over the available actions m_i. Shared: a QMIX-style mixer on the
global state s with a target copy,
  Q_tot(s, a) = sum_i w_i(s) Q_i(o_i, a_i) + b(s),   w(s) = softmax over agents (w_i >= 0, sum_i w_i = 1).
Critic (SARSA-like, implicit constraint):
  y = r + gamma * (1 - done) * omega * Q_tot'(s', a'),   a' the dataset's next joint action,
  omega = batch-softmax(Q_tot'(s', a') / beta) * (number of rows) over the rows that have a
  next action; on an episode's last row (a time limit, no next action in the data)
  Q_i'(o'_i, a'_i) is replaced by E_{a ~ pi_i(o'_i, m'_i)} Q_i'(o'_i, a), omega = 1.
  Q_tot(s, a) <- y.
Actor (advantage-weighted behavior cloning, decomposed per agent):
  A_i = w_i(s) * (Q_i(o_i, a_i) - sum_a pi_i(a | o_i, m_i) Q_i(o_i, a))   (the exact baseline),
  loss_i = - mean over the batch of batch-softmax(A_i / alpha) * (rows) * log pi_i(a_i | o_i, m_i).
Acting: argmax of pi_i(. | o_i, m_i) over agent i's available actions; decentralized.

Departures from the release: MLP agents on the current observation (its
agents are recurrent; see `learners.cast_bcq_many_discrete` for why we keep
MLPs) and one-step targets in place of TD(lambda = 0.75), as in I-ICQ and the
continuous ICQ-MA. beta = 1000 and alpha = 0.1 are the release's SMAC settings.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, pick_device
from learners.common.config import build_config
from learners.common.discrete import action_counts, available_actions, valid_action_mask
from learners.common.encoding import ObservationEncoder, encode, encoded_dim, stack_actions
from learners.common.icq import batch_softmax_weights
from learners.common.networks import StackedMLP, adam_foreach, soft_update
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class ICQMADiscreteConfig:
    """Our network sizes (I-ICQ's) and the release's SMAC temperatures; both presets are these defaults (a sweep passes one)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    hidden: tuple[int, ...] = (64, 64)  # each agent's critic and policy
    mixer_hidden: tuple[int, ...] = (64,)  # the state network giving w(s) and b(s)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    beta: float = 1000.0  # critic temperature
    alpha: float = 0.1  # actor temperature
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.beta <= 0 or self.alpha <= 0:
            raise ValueError(f"beta and alpha must be positive, got {self.beta}, {self.alpha}")


class ICQMADiscrete(TorchLearner):
    name = "icq-ma"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(ICQMADiscreteConfig, preset, config)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(cfg.device)
        self.generator = torch.Generator().manual_seed(seed)  # initialisation only: the update draws nothing
        counts = action_counts(spec)
        self.valid = valid_action_mask(counts, self.device)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        n, width, hidden = len(self.agents), self.encoder.width, tuple(cfg.hidden)
        self.q = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.mixer = StackedMLP(1, encoded_dim(spec.state_space), tuple(cfg.mixer_hidden), n + 1, self.generator).to(self.device)
        self.mixer_target = copy.deepcopy(self.mixer)
        self.policy = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        params = [*self.q.parameters(), *self.mixer.parameters(), *self.policy.parameters()]
        self.optimizer = adam_foreach(params, cfg.lr)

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

    def _log_policy(self, obs: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
        """log pi_i(. | o_i, m_i), (N, rows, A): -inf at unavailable actions."""
        return torch.log_softmax(self.policy(obs).masked_fill(~available, float("-inf")), dim=-1)

    @staticmethod
    def _expected(log_pi: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """sum_a pi(a) Q(a), (N, rows); unavailable actions (pi = 0) contribute nothing."""
        return (log_pi.exp() * q.masked_fill(log_pi.isinf(), 0.0)).sum(dim=-1)

    # --- one update --------------------------------------------------------------
    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        actions, next_actions = stack_actions(self.agents, batch.actions), stack_actions(self.agents, batch.next_actions)  # (N, B)
        states, next_states = encode(self.spec.state_space, batch.states), encode(self.spec.state_space, batch.next_states)
        has_next = batch.has_next_action.bool()
        n, b = actions.shape
        available = available_actions(self.agents, batch.action_masks, self.valid, b)
        next_available = available_actions(self.agents, batch.next_action_masks, self.valid, b)

        with torch.no_grad():
            q_next = self.q_target(next_obs)  # (N, B, A)
            q_next_data = q_next.gather(2, next_actions.unsqueeze(-1)).squeeze(-1)
            q_next_policy = self._expected(self._log_policy(next_obs, next_available), q_next)  # the last rows' bootstrap
            w_next, b_next = self.mixing(next_states, self.mixer_target)
            q_tot_next = (w_next * torch.where(has_next, q_next_data, q_next_policy)).sum(dim=0) + b_next  # (B,)
            omega = batch_softmax_weights(q_tot_next / cfg.beta, has_next & (batch.not_done > 0))
            y = batch.rewards + cfg.gamma * batch.not_done * torch.where(has_next, omega * q_tot_next, q_tot_next)
        q_all = self.q(obs)
        q_taken = q_all.gather(2, actions.unsqueeze(-1)).squeeze(-1)  # (N, B)
        w, bias = self.mixing(states)
        q_tot = (w * q_taken).sum(dim=0) + bias
        critic_loss = (q_tot - y).square().mean()

        log_pi = self._log_policy(obs, available)
        with torch.no_grad():
            advantage = w * (q_taken - self._expected(log_pi, q_all))
            actor_weights = batch_softmax_weights(advantage / cfg.alpha, torch.ones_like(advantage, dtype=torch.bool))
        actor_loss = -(actor_weights * log_pi.gather(2, actions.unsqueeze(-1)).squeeze(-1)).mean(dim=-1).sum()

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
    def act(self, observations: Mapping[str, np.ndarray], action_masks: Mapping[str, np.ndarray] | None = None) -> dict[str, int]:
        """Agent i: argmax of pi_i(. | o_i, m_i), from o_i and its ``infos[agent]["action_mask"]`` alone."""
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        chosen = self._log_policy(obs, available_actions(self.agents, action_masks, self.valid, 1))[:, 0].argmax(dim=-1)
        return {agent: int(a) for agent, a in zip(self.agents, chosen.tolist(), strict=True)}
