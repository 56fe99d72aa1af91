"""Turning per-agent observations and discrete actions into tensors.

Discrete and MultiDiscrete observations become (concatenated) one-hot vectors,
Box observations are flattened floats. Per-agent encodings are zero-padded to a
common width and stacked as (agents, batch, width), the layout of `StackedMLP`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from gymnasium import spaces


def encoded_dim(space: spaces.Space) -> int:
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.sum(space.nvec))
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape))
    raise TypeError(
        f"the learners encode Discrete, MultiDiscrete and Box observations, not {space}: "
        "flatten them before recording (e.g. supersuit.flatten_v0 or gymnasium.spaces.flatten)"
    )


def encode(space: spaces.Space, x: torch.Tensor) -> torch.Tensor:
    """(batch, ...) raw observations -> (batch, encoded_dim) floats."""
    if isinstance(space, spaces.Discrete):
        return torch.nn.functional.one_hot((x.long() - int(space.start)).reshape(-1), int(space.n)).float()
    if isinstance(space, spaces.MultiDiscrete):
        parts = [torch.nn.functional.one_hot(x[:, i].long(), int(n)).float() for i, n in enumerate(space.nvec.reshape(-1))]
        return torch.cat(parts, dim=-1)
    return x.reshape(x.shape[0], -1).float()


class ObservationEncoder:
    """Encodes a dict of per-agent observation batches, stacked or joint."""

    def __init__(self, agents: list[str], observation_spaces: Mapping[str, spaces.Space], device: torch.device):
        self.agents = agents
        self.spaces = dict(observation_spaces)
        self.dims = [encoded_dim(self.spaces[a]) for a in agents]
        self.width = max(self.dims)
        self.joint_width = sum(self.dims)
        self.device = device

    def _each(self, observations: Mapping[str, object]) -> list[torch.Tensor]:
        out = []
        for agent in self.agents:
            x = torch.as_tensor(
                np.asarray(observations[agent]) if not torch.is_tensor(observations[agent]) else observations[agent], device=self.device
            )
            out.append(encode(self.spaces[agent], x))
        return out

    def stacked(self, observations: Mapping[str, object]) -> torch.Tensor:
        """(agents, batch, width), each agent's encoding zero-padded to the widest."""
        parts = [torch.nn.functional.pad(e, (0, self.width - e.shape[-1])) for e in self._each(observations)]
        return torch.stack(parts)

    def joint(self, observations: Mapping[str, object]) -> torch.Tensor:
        """(batch, sum of widths): every agent's encoding side by side, for centralized critics."""
        return torch.cat(self._each(observations), dim=-1)


class JointActions:
    """Mixed-radix indexing of joint discrete actions: (a_1, ..., a_N) <-> one index."""

    def __init__(self, action_counts: list[int], device: torch.device):
        self.counts = torch.tensor(action_counts, device=device)
        self.size = int(np.prod(action_counts))
        radix = torch.ones(len(action_counts), dtype=torch.long, device=device)
        for i in range(len(action_counts) - 2, -1, -1):
            radix[i] = radix[i + 1] * action_counts[i + 1]
        self.radix = radix
        # table[j, i]: agent i's action in joint action j
        self.table = (torch.arange(self.size, device=device).unsqueeze(1) // radix) % self.counts

    def index(self, actions: torch.Tensor) -> torch.Tensor:
        """(..., agents) per-agent actions -> (...) joint index."""
        return (actions.long() * self.radix).sum(-1)

    def allowed(self, per_agent_allowed: torch.Tensor) -> torch.Tensor:
        """(agents, batch, max actions) bool -> (batch, joint size) bool: every agent's part allowed."""
        n_agents, batch, _ = per_agent_allowed.shape
        picks = self.table.T.unsqueeze(1).expand(n_agents, batch, self.size)
        return per_agent_allowed.gather(2, picks).all(dim=0)


def stack_actions(agents: list[str], actions: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Dict of (batch,) discrete actions -> (agents, batch) long tensor."""
    return torch.stack([actions[a].long().reshape(-1) for a in agents])


class BoxActions:
    """Continuous (Box) actions of every agent: stacked and zero-padded, or joint.

    Stacked: (agents, batch, width), each agent's action zero-padded to the
    widest, the layout of `StackedMLP`; the bounds are padded with zeros, so a
    padded slot is pinned to 0 by clamping. Joint: (batch, sum of dims), every
    agent's action side by side, for centralized critics.
    """

    def __init__(self, agents: list[str], action_spaces: Mapping[str, spaces.Space], device: torch.device):
        bad = {a: action_spaces[a] for a in agents if not isinstance(action_spaces[a], spaces.Box)}
        if bad:
            raise TypeError(f"this learner needs Box (continuous) actions; got {bad}")
        self.agents = agents
        self.dims = [int(np.prod(action_spaces[a].shape)) for a in agents]
        self.width = max(self.dims)
        self.joint_width = sum(self.dims)
        self.device = device
        low = np.zeros((len(agents), 1, self.width), dtype=np.float32)
        high = np.zeros_like(low)
        for i, a in enumerate(agents):
            low[i, 0, : self.dims[i]] = np.asarray(action_spaces[a].low, dtype=np.float32).reshape(-1)
            high[i, 0, : self.dims[i]] = np.asarray(action_spaces[a].high, dtype=np.float32).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError("continuous learners need bounded action spaces (BCQ squashes actions into the box)")
        self.low = torch.as_tensor(low, device=device)  # (N, 1, W)
        self.high = torch.as_tensor(high, device=device)
        self.dim_counts = torch.tensor(self.dims, dtype=torch.float32, device=device)  # (N,)
        valid = torch.arange(self.width).unsqueeze(0) < torch.tensor(self.dims).unsqueeze(1)  # (N, W)
        # flat positions of the real dims in (agents * width), None when nothing is padded
        self.joint_index = None if self.joint_width == len(agents) * self.width else valid.reshape(-1).nonzero().squeeze(1).to(device)

    def stacked(self, actions: Mapping[str, object]) -> torch.Tensor:
        """Dict of (batch, dim_i) actions -> (agents, batch, width) float32."""
        parts = []
        for agent, dim in zip(self.agents, self.dims, strict=True):
            x = actions[agent]
            x = torch.as_tensor(x if torch.is_tensor(x) else np.asarray(x), device=self.device, dtype=torch.float32)
            parts.append(torch.nn.functional.pad(x.reshape(x.shape[0], dim), (0, self.width - dim)))
        return torch.stack(parts)

    def joint(self, per_agent: torch.Tensor) -> torch.Tensor:
        """(..., agents, width) -> (..., sum of dims): the real dims of every agent, agent by agent."""
        flat = per_agent.reshape(*per_agent.shape[:-2], -1)
        return flat if self.joint_index is None else flat.index_select(-1, self.joint_index)

    def split(self, per_agent: torch.Tensor) -> dict[str, torch.Tensor]:
        """(agents, width) -> {agent: (dim_i,)}: drop the padding."""
        return {agent: per_agent[i, :dim] for i, (agent, dim) in enumerate(zip(self.agents, self.dims, strict=True))}

    def split_joint(self, joint: torch.Tensor) -> dict[str, torch.Tensor]:
        """(sum of dims,) -> {agent: (dim_i,)}."""
        return dict(zip(self.agents, torch.split(joint, self.dims, dim=-1), strict=True))
