"""I-ICQ: Implicit Constraint Q-learning (Yang et al., NeurIPS 2021) run independently per agent.

ICQ evaluates only actions found in the data. Per agent i, a critic Q_i(o_i, .)
with a target copy, and a policy pi_i(a | o_i):
  critic (SARSA-like, implicit constraint):
    y = r + gamma * (1 - done) * w * Q_i'(o'_i, a'_i),  a'_i the dataset's next action,
    w = batch-softmax(Q_i'(o'_i, a'_i) / beta) * (number of rows): exp(Q / beta) / Z
    with Z estimated over the batch; a time-limit end with no next action in the
    data bootstraps from E_{a ~ pi_i} Q_i'(o'_i, a) instead.
  actor (advantage-weighted behavior cloning):
    A = Q_i(o_i, a_i) - sum_a pi_i(a | o_i) Q_i(o_i, a)
    loss = - sum over the batch of batch-softmax(A / alpha) * log pi_i(a_i | o_i)
Acting: argmax of pi_i(. | o_i). Defaults beta = 1000, alpha = 0.1 are the
release's SMAC settings; the release's TD(lambda) over episodes is replaced by
one-step targets here.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from learners.common.base import TorchLearner, pick_device
from learners.common.discrete import action_counts, valid_action_mask
from learners.common.encoding import ObservationEncoder, stack_actions
from learners.common.icq import batch_softmax_weights
from learners.common.networks import StackedMLP, adam_foreach, soft_update
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class ICQDiscreteConfig:
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    beta: float = 1000.0  # critic temperature
    alpha: float = 0.1  # actor temperature
    device: str = "cpu"


class IndependentICQDiscrete(TorchLearner):
    name = "i-icq"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, **config: Any):
        self.config = cfg = ICQDiscreteConfig(**config)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(cfg.device)
        self.generator = torch.Generator().manual_seed(seed)
        counts = action_counts(spec)
        self.valid = valid_action_mask(counts, self.device)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        n, width, hidden = len(self.agents), self.encoder.width, tuple(cfg.hidden)
        self.q = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.policy = StackedMLP(n, width, hidden, max(counts), self.generator).to(self.device)
        self.optimizer = adam_foreach([*self.q.parameters(), *self.policy.parameters()], cfg.lr)

    def components(self) -> dict[str, Any]:
        return {"q": self.q, "q_target": self.q_target, "policy": self.policy, "optimizer": self.optimizer}

    def _policy_logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs).masked_fill(~self.valid.unsqueeze(1), float("-inf"))

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, next_obs = self.encoder.stacked(batch.observations), self.encoder.stacked(batch.next_observations)
        actions = stack_actions(self.agents, batch.actions)  # (N, B)
        next_actions = stack_actions(self.agents, batch.next_actions)
        has_next = batch.has_next_action.bool().unsqueeze(0).expand_as(actions)

        with torch.no_grad():
            q_next = self.q_target(next_obs)  # (N, B, A)
            q_next_data = q_next.gather(2, next_actions.unsqueeze(-1)).squeeze(-1)
            sarsa_rows = has_next & (batch.not_done > 0).unsqueeze(0)
            w = batch_softmax_weights(q_next_data / cfg.beta, sarsa_rows)
            expected = (torch.softmax(self._policy_logits(next_obs), dim=-1) * q_next.masked_fill(~self.valid.unsqueeze(1), 0)).sum(-1)
            bootstrap = torch.where(has_next, w * q_next_data, expected)
            y = batch.rewards + cfg.gamma * batch.not_done * bootstrap
        q_all = self.q(obs)
        q_taken = q_all.gather(2, actions.unsqueeze(-1)).squeeze(-1)
        critic_loss = F.mse_loss(q_taken, y, reduction="none").mean(dim=1).sum()

        logits = self._policy_logits(obs)
        log_pi = torch.log_softmax(logits, dim=-1)
        with torch.no_grad():
            pi = log_pi.exp()
            advantage = q_taken - (pi * q_all.masked_fill(~self.valid.unsqueeze(1), 0)).sum(-1)
            actor_w = batch_softmax_weights(advantage / cfg.alpha, torch.ones_like(advantage, dtype=torch.bool))
        actor_loss = -(actor_w * log_pi.gather(2, actions.unsqueeze(-1)).squeeze(-1)).mean(dim=1).sum()

        self.optimizer.zero_grad(set_to_none=True)
        (critic_loss + actor_loss).backward()
        self.optimizer.step()
        soft_update(self.q_target, self.q, cfg.tau)
        return {"critic_loss": critic_loss.detach(), "actor_loss": actor_loss.detach(), "q_mean": q_taken.mean().detach()}

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        obs = self.encoder.stacked({a: np.asarray(observations[a])[None] for a in self.agents})
        chosen = self._policy_logits(obs).argmax(dim=-1)[:, 0]
        return {agent: int(a) for agent, a in zip(self.agents, chosen.tolist(), strict=True)}
