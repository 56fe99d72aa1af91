"""Discrete BCQ (Fujimoto et al. 2019), run independently per agent (I-BCQ) or on the joint MDP (BCQ).

Per member (an agent, or the whole team as one agent): a behavior-cloning
classifier G(a | o), a Q network and its target copy.
  G <- cross-entropy on (o, a)
  a* = argmax over {a' : G(a'|o') / max G(.|o') > threshold} of Q(o', a')
  y  = r + gamma * (1 - done) * Q'(o', a*)           (double-DQN style)
  Q(o, a) <- y   (Huber loss, mean over the batch; a per-row weight on it when a subclass defines one: MABCQ)
Acting: argmax of Q(o, .) over the thresholded actions.

Action masks (SMAX): where the batch has `action_masks` / `next_action_masks`,
G's softmax, the threshold and the argmax run over the available actions only
(at o for G, at o' for a*), and `act` takes the environment's masks
(``infos[agent]["action_mask"]``); without masks every action of the space is
available. I-BCQ never lists joint actions, so it runs on any number of agents;
centralized BCQ enumerates them and refuses more than `MAX_JOINT_ACTIONS`;
its joint action is available where every agent's part is.

I-BCQ (`joint=False`): agent i learns from (o_i, a_i, r, o'_i) alone, as if the
others were part of the environment; decentralized by construction.
BCQ (`joint=True`): one member over the joint observation and the joint
action: the centralized reference, the best a BCQ-style learner can do on the
data, but it needs every agent's observation to act (not decentralized).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from learners.common.base import TorchLearner, pick_device
from learners.common.config import build_config
from learners.common.discrete import MAX_JOINT_ACTIONS, action_counts, available_actions, bcq_allowed, masked_argmax, valid_action_mask
from learners.common.encoding import JointActions, ObservationEncoder, stack_actions
from learners.common.networks import StackedMLP, adam_foreach, soft_update
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class DiscreteBCQConfig:
    """Our settings; both presets are these defaults (a sweep passes one; it sets only the training batch)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    hidden: tuple[int, ...] = (64, 64)
    lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    threshold: float = 0.3
    device: str = "cpu"


class DiscreteBCQ(TorchLearner):
    """Shared by I-BCQ, centralized BCQ and MABCQ; `joint_view` picks the view, `td_weights` the TD loss's row weights."""

    joint_view: bool
    config_class: ClassVar[type] = DiscreteBCQConfig

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(self.config_class, preset, config)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(cfg.device)
        self.generator = torch.Generator().manual_seed(seed)
        counts = action_counts(spec)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        self.agent_valid = valid_action_mask(counts, self.device)  # (N, A): each agent's action slots
        if self.joint_view:
            if math.prod(counts) > MAX_JOINT_ACTIONS:
                raise ValueError(f"centralized BCQ enumerates joint actions: {math.prod(counts)} exceed {MAX_JOINT_ACTIONS}")
            self.joint = JointActions(counts, self.device)
            members, width, n_actions = 1, self.encoder.joint_width, self.joint.size
            self.valid = torch.ones(1, n_actions, dtype=torch.bool, device=self.device)
        else:
            members, width, n_actions = len(self.agents), self.encoder.width, max(counts)
            self.valid = self.agent_valid
        self.bc = StackedMLP(members, width, tuple(cfg.hidden), n_actions, self.generator).to(self.device)
        self.q = StackedMLP(members, width, tuple(cfg.hidden), n_actions, self.generator).to(self.device)
        self.q_target = copy.deepcopy(self.q)
        self.optimizer = adam_foreach([*self.bc.parameters(), *self.q.parameters()], cfg.lr)

    def components(self) -> dict[str, Any]:
        return {"bc": self.bc, "q": self.q, "q_target": self.q_target, "optimizer": self.optimizer}

    def _view(self, observations: Mapping[str, Any]) -> torch.Tensor:
        """(members, batch, width): the joint observation once, or each agent's own."""
        if self.joint_view:
            return self.encoder.joint(observations).unsqueeze(0)
        return self.encoder.stacked(observations)

    def _available(self, masks: Mapping[str, Any] | None, rows: int) -> torch.Tensor:
        """(members, rows, actions): the valid actions, only the available ones where masks are given."""
        if masks is None:
            return self.valid.unsqueeze(1).expand(-1, rows, -1)
        available = available_actions(self.agents, masks, self.agent_valid, rows)  # (N, rows, A)
        return self.joint.allowed(available).unsqueeze(0) if self.joint_view else available

    def _allowed(self, obs: torch.Tensor, available: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.bc(obs).masked_fill(~available, float("-inf"))
        return bcq_allowed(logits, self.config.threshold) & available, logits

    def td_weights(
        self, batch: TorchBatch, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor, next_value: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Row weights (members, batch) of the TD loss and the loss of any network that makes them; BCQ: none."""
        return None, None

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        cfg = self.config
        obs, next_obs = self._view(batch.observations), self._view(batch.next_observations)
        actions = stack_actions(self.agents, batch.actions)  # (N, B)
        if self.joint_view:
            actions = self.joint.index(actions.T).unsqueeze(0)  # (1, B)
        members, b = actions.shape

        _, logits = self._allowed(obs, self._available(batch.action_masks, b))
        bc_loss = F.cross_entropy(logits.reshape(members * b, -1), actions.reshape(-1))
        with torch.no_grad():
            allowed_next, _ = self._allowed(next_obs, self._available(batch.next_action_masks, b))
            best_next = masked_argmax(self.q(next_obs), allowed_next)  # (members, B)
            next_value = self.q_target(next_obs).gather(2, best_next.unsqueeze(-1)).squeeze(-1)
            y = batch.rewards + cfg.gamma * batch.not_done * next_value
        weights, weight_model_loss = self.td_weights(batch, obs, actions, next_obs, next_value)
        q_taken = self.q(obs).gather(2, actions.unsqueeze(-1)).squeeze(-1)
        errors = F.smooth_l1_loss(q_taken, y, reduction="none")
        q_loss = (errors if weights is None else weights * errors).mean(dim=1).sum()

        total = bc_loss + q_loss if weight_model_loss is None else bc_loss + q_loss + weight_model_loss
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        soft_update(self.q_target, self.q, cfg.tau)
        metrics = {"bc_loss": bc_loss.detach(), "q_loss": q_loss.detach(), "q_mean": q_taken.mean().detach()}
        if weights is not None:
            metrics |= {"td_weight_max": weights.max()}
        if weight_model_loss is not None:
            metrics |= {"weight_model_loss": weight_model_loss.detach()}
        return metrics

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], action_masks: Mapping[str, np.ndarray] | None = None) -> dict[str, int]:
        """Argmax of Q(o, .) over the thresholded available actions (`action_masks`: ``infos[agent]["action_mask"]``)."""
        obs = self._view({a: np.asarray(observations[a])[None] for a in self.agents})
        allowed, _ = self._allowed(obs, self._available(action_masks, 1))
        chosen = masked_argmax(self.q(obs), allowed)[:, 0]
        if self.joint_view:
            chosen = self.joint.table[chosen[0]]
        return {agent: int(a) for agent, a in zip(self.agents, chosen.tolist(), strict=True)}


class IndependentBCQDiscrete(DiscreteBCQ):
    """I-BCQ: discrete BCQ per agent on its own observation."""

    name = "i-bcq"
    decentralized = True
    joint_view = False


class CentralizedBCQDiscrete(DiscreteBCQ):
    """BCQ on the joint MDP: the centralized reference (acts on all observations)."""

    name = "bcq"
    decentralized = False
    joint_view = True
