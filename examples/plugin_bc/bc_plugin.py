"""A third-party learner written only from learners/CONTRACT.md: per-agent behavior cloning.

Nothing here imports the toolkit's learner internals; it plugs in through the
entry point in this folder's pyproject.toml (``pip install -e examples/plugin_bc``)
and then works with `learners.make("bc-example", ...)`, `ma-offline train
bc-example ...`, the training loop's checkpoints and the evaluation harness.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces


class BehaviorCloning:
    """Each agent imitates its own dataset actions from its own observation (decentralized)."""

    decentralized = True

    def __init__(self, spec: Any, seed: int = 0, hidden: int = 64, lr: float = 1e-3):
        self.config = {"hidden": hidden, "lr": lr}  # recorded in the run's config.json
        self.agents = list(spec.agents)
        torch.manual_seed(seed)
        self.discrete = {a: isinstance(spec.action_spaces[a], spaces.Discrete) for a in self.agents}
        self.bounds = {a: (s.low, s.high) for a, s in spec.action_spaces.items() if isinstance(s, spaces.Box)}
        self.policies = torch.nn.ModuleDict()
        for agent in self.agents:
            inputs = int(np.prod(spec.observation_spaces[agent].shape))
            space = spec.action_spaces[agent]
            outputs = int(space.n) if self.discrete[agent] else int(np.prod(space.shape))
            self.policies[agent] = torch.nn.Sequential(torch.nn.Linear(inputs, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, outputs))
        self.optimizer = torch.optim.Adam(self.policies.parameters(), lr=lr)

    def update(self, batch: Any) -> dict[str, Any]:
        losses = []
        for agent in self.agents:
            out = self.policies[agent](batch.observations[agent].flatten(1))
            target = batch.actions[agent]
            loss = torch.nn.functional.cross_entropy(out, target) if self.discrete[agent] else ((out - target.flatten(1)) ** 2).mean()
            losses.append(loss)
        total = torch.stack(losses).sum()
        self.optimizer.zero_grad()
        total.backward()
        self.optimizer.step()
        return {"bc_loss": total.detach()}

    @torch.no_grad()
    def act(self, observations: dict[str, np.ndarray]) -> dict[str, Any]:
        actions = {}
        for agent in self.agents:
            out = self.policies[agent](torch.as_tensor(observations[agent], dtype=torch.float32).reshape(1, -1))[0]
            if self.discrete[agent]:
                actions[agent] = int(out.argmax())
            else:  # the environments refuse actions outside their box
                actions[agent] = np.clip(out.numpy(), *self.bounds[agent]).astype(np.float32)
        return actions

    def state_dict(self) -> dict[str, Any]:
        return {"policies": self.policies.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policies.load_state_dict(state["policies"])
        self.optimizer.load_state_dict(state["optimizer"])

    def save(self, path: str | Path) -> None:
        torch.save(self.state_dict(), path)

    def load(self, path: str | Path) -> None:
        self.load_state_dict(torch.load(path, weights_only=True))
