"""Pieces shared by the discrete-action learners (BCQ's threshold, action masks, CAST-BCQ's subteams)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

import torch
from gymnasium import spaces

from learners.interface import LearnerSpec

# joint-action spaces up to this size are enumerated (CAST-BCQ's and centralized BCQ's discrete forms);
# larger ones (SMAX: 11^5 to 17^10) go to the learners that never list joint actions
MAX_JOINT_ACTIONS = 4096


def action_counts(spec: LearnerSpec) -> list[int]:
    counts = []
    for agent in spec.agents:
        space = spec.action_spaces[agent]
        if not isinstance(space, spaces.Discrete) or int(space.start) != 0:
            raise TypeError(f"this learner needs Discrete(n) actions starting at 0; {agent} has {space}")
        counts.append(int(space.n))
    return counts


def valid_action_mask(counts: list[int], device: torch.device) -> torch.Tensor:
    """(agents, max actions) bool: which padded action slots exist for each agent."""
    width = max(counts)
    return torch.arange(width, device=device).unsqueeze(0) < torch.tensor(counts, device=device).unsqueeze(1)


def available_actions(agents: list[str], masks: Mapping[str, Any] | None, valid: torch.Tensor, rows: int) -> torch.Tensor:
    """(agents, rows, max actions) bool: the actions available to each agent, within its valid slots.

    `masks`: a batch's `action_masks` / `next_action_masks` ((rows, n) per agent), or the
    environment's ``infos[agent]["action_mask"]`` at execution ((n,) per agent, rows = 1);
    None, or an agent missing from it, means every action of the space is available.
    """
    out = valid.unsqueeze(1).expand(-1, rows, -1).clone()
    for i, agent in enumerate(agents):
        mask = None if masks is None else masks.get(agent)
        if mask is not None:
            mask = torch.as_tensor(mask, device=valid.device).reshape(rows, -1).bool()
            out[i, :, : mask.shape[1]] &= mask
    return out


def bcq_allowed(logits: torch.Tensor, threshold: float) -> torch.Tensor:
    """Discrete BCQ's candidate set: actions whose probability is > threshold x the most likely one's."""
    probs = torch.softmax(logits, dim=-1)
    return probs / probs.max(dim=-1, keepdim=True).values > threshold


def masked_argmax(values: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    return values.masked_fill(~allowed, float("-inf")).argmax(dim=-1)


def masked_max(values: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    return values.masked_fill(~allowed, float("-inf")).max(dim=-1).values


def enumerate_subteams(n: int, samples: int, subteams: bool, device: torch.device) -> torch.Tensor | None:
    """(N, S, N) masks of every subset of agent i's teammates, when S = 2^(N-1) <= M = `samples`; else None (sample).

    Without `subteams` (the w/o ST ablation) only the empty subteam, (N, 1, N) all False.
    """
    if not subteams:
        return torch.zeros(n, 1, n, dtype=torch.bool, device=device)
    if 2 ** (n - 1) > samples:
        return None
    masks = torch.zeros(n, 2 ** (n - 1), n, dtype=torch.bool)
    for i in range(n):
        others = [j for j in range(n) if j != i]
        for s, chosen in enumerate(itertools.product([False, True], repeat=n - 1)):
            masks[i, s, others] = torch.tensor(chosen)
    return masks.to(device)


def subteam_masks(
    enumerated: torch.Tensor | None, n: int, samples: int, batch: int, generator: torch.Generator, device: torch.device
) -> torch.Tensor:
    """(N, M, batch, N): which of agent i's teammates are masked to the default action in Eq. 8.

    The enumeration where there is one, else M subsets per row drawn uniformly
    (each teammate in or out with probability 1/2; agent i never masks itself).
    """
    if enumerated is not None:
        s = enumerated.shape[1]
        return enumerated.unsqueeze(2).expand(n, s, batch, n)
    coins = torch.rand(n, samples, batch, n, generator=generator).to(device) < 0.5
    return coins & ~torch.eye(n, dtype=torch.bool, device=device).view(n, 1, 1, n)
