"""Turning per-agent observations and discrete actions into tensors.

Discrete and MultiDiscrete observations become (concatenated) one-hot vectors,
Box observations are flattened floats. Per-agent encodings are zero-padded to a
common width and stacked as (agents, batch, width), the layout of `StackedMLP`.

Where every agent's observation is Discrete or a 1-D MultiDiscrete with as many
parts as the others' (the grid world), `ObservationEncoder` writes every
agent's one-hot parts with one `scatter_` instead of a `one_hot` per part per
agent: the same 0/1 tensors from half the torch calls, a third where `views`
gives both layouts of one batch (at grid-world sizes a call costs more than its
arithmetic).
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


def _discrete_parts(space: spaces.Space) -> tuple[list[int], list[int]] | None:
    """(each part's lowest value, each part's size) of a Discrete or 1-D MultiDiscrete space as `encode` reads it; else None."""
    if isinstance(space, spaces.Discrete):
        return [int(space.start)], [int(space.n)]
    if isinstance(space, spaces.MultiDiscrete) and space.nvec.ndim == 1:
        return [0] * len(space.nvec), [int(n) for n in space.nvec]  # `encode` reads MultiDiscrete values from 0
    return None


class ObservationEncoder:
    """Encodes a dict of per-agent observation batches, stacked or joint."""

    def __init__(self, agents: list[str], observation_spaces: Mapping[str, spaces.Space], device: torch.device):
        self.agents = agents
        self.spaces = dict(observation_spaces)
        self.dims = [encoded_dim(self.spaces[a]) for a in agents]
        self.width = max(self.dims)
        self.joint_width = sum(self.dims)
        self.device = device
        self._one_hot = self._one_hot_layout()

    def _one_hot_layout(self) -> dict[str, torch.Tensor] | None:
        """Where `views` scatters each agent's one-hot parts (every agent Discrete/MultiDiscrete with equally many parts)."""
        parts = [_discrete_parts(self.spaces[a]) for a in self.agents]
        if any(p is None for p in parts) or len({len(p[0]) for p in parts}) != 1:
            return None
        low = torch.tensor([p[0] for p in parts], device=self.device).unsqueeze(1)  # (N, 1, parts)
        sizes = torch.tensor([p[1] for p in parts], device=self.device).unsqueeze(1)
        offsets = sizes.cumsum(dim=-1) - sizes  # part k's first column in its agent's encoding
        agent_start = torch.tensor(np.cumsum([0, *self.dims[:-1]]), device=self.device).view(-1, 1, 1)
        return {"low": low, "sizes": sizes, "offsets": offsets, "joint_offsets": offsets + agent_start}

    def _each(self, observations: Mapping[str, object]) -> list[torch.Tensor]:
        out = []
        for agent in self.agents:
            out.append(encode(self.spaces[agent], self._tensor(observations[agent])))
        return out

    def _tensor(self, x: object) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, device=self.device)

    def _scattered(self, observations: Mapping[str, object], joint: bool, stacked: bool) -> tuple[torch.Tensor | None, ...]:
        """(stacked, joint) by one scatter each: the one-hot parts of every agent at once (see `_one_hot_layout`)."""
        layout = self._one_hot
        low, sizes = layout["low"], layout["sizes"]
        n, parts = low.shape[0], low.shape[-1]
        xs = [self._tensor(observations[agent]).reshape(-1, parts) for agent in self.agents]
        values = torch.stack(xs).long() - low  # (N, B, parts), each part counted from 0
        rows = values.shape[1]
        if torch.div(values, sizes, rounding_mode="floor").any():  # 0 <= value < size everywhere, as `one_hot` demands
            bad = next(a for a, v, s in zip(self.agents, values, sizes, strict=True) if ((v < 0) | (v >= s)).any())
            raise ValueError(f"{bad}'s observations lie outside its observation space {self.spaces[bad]}")
        out_stacked = out_joint = None
        if stacked:
            out_stacked = torch.zeros(n, rows, self.width, device=self.device).scatter_(2, values + layout["offsets"], 1.0)
        if joint:
            where = (values + layout["joint_offsets"]).transpose(0, 1).reshape(rows, n * parts)
            out_joint = torch.zeros(rows, self.joint_width, device=self.device).scatter_(1, where, 1.0)
        return out_stacked, out_joint

    def stacked(self, observations: Mapping[str, object]) -> torch.Tensor:
        """(agents, batch, width), each agent's encoding zero-padded to the widest."""
        if self._one_hot is not None:
            return self._scattered(observations, joint=False, stacked=True)[0]
        parts = [torch.nn.functional.pad(e, (0, self.width - e.shape[-1])) for e in self._each(observations)]
        return torch.stack(parts)

    def joint(self, observations: Mapping[str, object]) -> torch.Tensor:
        """(batch, sum of widths): every agent's encoding side by side, for centralized critics."""
        if self._one_hot is not None:
            return self._scattered(observations, joint=True, stacked=False)[1]
        return torch.cat(self._each(observations), dim=-1)

    def views(self, observations: Mapping[str, object]) -> tuple[torch.Tensor, torch.Tensor]:
        """(`stacked`, `joint`) of the same observations, each agent's encoded once."""
        if self._one_hot is not None:
            return self._scattered(observations, joint=True, stacked=True)
        each = self._each(observations)
        return torch.stack([torch.nn.functional.pad(e, (0, self.width - e.shape[-1])) for e in each]), torch.cat(each, dim=-1)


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
