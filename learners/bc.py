"""Behavior cloning per agent: the floor every offline table needs.

Each agent i fits its own policy to its own part of the dataset's joint
actions, on its own observation (decentralized by construction):
  continuous: pi_i(o_i) = center + half-range * tanh(f_i(o_i)),  loss_i = E ||pi_i(o_i) - a_i||^2
              (mean over the real action dims; the deterministic BC of TD3+BC's and OMAR's tables);
  discrete:   a classifier, loss_i = cross-entropy(f_i(o_i), a_i); acting takes the argmax.
All agents' networks are one `StackedMLP`, one matmul per layer.

Defaults: CORL's BC (256-256, Adam lr 3e-4; its batch 256 is the training
loop's setting). Deviations: no observation normalization (CORL's BC normalizes
states; the benchmark's BC floor was registered and run without it) and no
"top-x%" return filtering (plain BC over the whole dataset, as OG-MARL's and
OMAR's BC rows).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from learners.common.base import TorchLearner, acting_inputs, network_inputs, pick_device, setup_continuous
from learners.common.config import build_config
from learners.common.discrete import action_counts, valid_action_mask
from learners.common.encoding import ObservationEncoder, stack_actions
from learners.common.networks import AMX_WIDTH, StackedMLP, adam
from learners.common.offline import per_agent_mse, squash, stacked_observations
from learners.common.precision import autocast
from learners.interface import LearnerSpec
from ma_offline_envs import TorchBatch


@dataclass(frozen=True)
class BCConfig:
    """CORL's BC settings (the "paper" preset); "cpu" is the same (already 256 wide)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"paper": {}, "cpu": {}}

    hidden: tuple[int, ...] = (256, 256)  # each agent's policy network
    lr: float = 3e-4
    bf16: bool | None = None  # None: where the hardware has fast bf16
    observations: str = "own"  # what every agent's networks read: "own" (o_i) or "state" (the global state, the release's)
    device: str = "auto"

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")


class BCContinuous(TorchLearner):
    name = "bc"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, preset: str = "paper", **config: Any):
        self.config = cfg = build_config(BCConfig, preset, config)
        init = setup_continuous(self, spec, seed, cfg)
        n, width, act_width = len(self.agents), self.encoder.width, self.actions.width
        self.policy = StackedMLP(n, width, tuple(cfg.hidden), act_width, init, pad_to=AMX_WIDTH).to(self.device)
        self.optimizer = adam(list(self.policy.parameters()), cfg.lr)

    def components(self) -> dict[str, Any]:
        return {"policy": self.policy, "optimizer": self.optimizer}

    def pi(self, obs: torch.Tensor) -> torch.Tensor:
        """(N, rows, W) observations -> (N, rows, W) actions inside each agent's box."""
        return squash(self.policy(obs).float(), self.actions)

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        batch = network_inputs(batch, self.config.observations)
        obs, actions = self.encoder.stacked(batch.observations), self.actions.stacked(batch.actions)
        with autocast(self.device, self.bf16):
            loss = per_agent_mse(self.pi(obs), actions, self.actions).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"bc_loss": loss.detach()}

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray], state: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Agent i: pi_i(o_i), on o_i alone."""
        observations = acting_inputs(observations, state, self.config.observations)
        with autocast(self.device, self.bf16):
            action = self.pi(stacked_observations(self, observations))
        return {agent: a.cpu().numpy() for agent, a in self.actions.split(action[:, 0]).items()}


@dataclass(frozen=True)
class BCDiscreteConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    device: str = "auto"


class BCDiscrete(TorchLearner):
    """Per-agent classifiers on the grid world (no presets, like the other discrete learners)."""

    name = "bc"
    decentralized = True

    def __init__(self, spec: LearnerSpec, seed: int = 0, hidden: tuple[int, ...] = (256, 256), lr: float = 3e-4, device: str = "auto"):
        self.config = BCDiscreteConfig(tuple(hidden), lr, device)
        self.spec, self.agents = spec, list(spec.agents)
        self.device = pick_device(device)
        init_seed, sample_seed = np.random.SeedSequence(seed).generate_state(2)
        self.generator = torch.Generator(device=self.device).manual_seed(int(sample_seed))  # unused: BC draws nothing
        self.counts = action_counts(spec)
        self.valid = valid_action_mask(self.counts, self.device).unsqueeze(1)  # (N, 1, A)
        self.encoder = ObservationEncoder(self.agents, spec.observation_spaces, self.device)
        init = torch.Generator().manual_seed(int(init_seed))
        self.policy = StackedMLP(len(self.agents), self.encoder.width, tuple(hidden), max(self.counts), init).to(self.device)
        self.optimizer = adam(list(self.policy.parameters()), lr)

    def components(self) -> dict[str, Any]:
        return {"policy": self.policy, "optimizer": self.optimizer}

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs).masked_fill(~self.valid, float("-inf"))

    def update(self, batch: TorchBatch) -> dict[str, torch.Tensor]:
        obs, actions = self.encoder.stacked(batch.observations), stack_actions(self.agents, batch.actions)  # (N, B, W), (N, B)
        log_probs = torch.log_softmax(self.logits(obs), dim=-1)
        loss = -log_probs.gather(2, actions.unsqueeze(-1)).mean(dim=(1, 2)).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"bc_loss": loss.detach()}

    @torch.no_grad()
    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, int]:
        best = self.logits(stacked_observations(self, observations))[:, 0].argmax(dim=-1)
        return {agent: int(best[i]) for i, agent in enumerate(self.agents)}
