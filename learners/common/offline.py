"""Small pieces shared by the actor-critic baselines (BC, MA-TD3+BC, IQL, OMAR, CFCQL).

Everything works on the stacked layout of `StackedMLP`: (agents, batch, width),
each agent's observation and action zero-padded to the widest. `BoxActions`
pads the bounds with zeros, so a padded action slot is pinned to 0 by
`squash` and `clamp`, and `real_dims` (1 on an agent's real dims, 0 on
padding) keeps it out of every loss.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch

from learners.common.base import TorchLearner
from learners.common.encoding import BoxActions
from learners.common.networks import StackedMLP

ACTOR_CRITIC = ("actor", "actor_target", "critic", "critic_target", "actor_optimizer", "critic_optimizer")


def actor_critic_components(learner: Any) -> dict[str, Any]:
    """The checkpointed parts of a learner with an actor, a critic, their targets and their optimizers."""
    return {name: getattr(learner, name) for name in ACTOR_CRITIC}


def squash(raw: torch.Tensor, actions: BoxActions) -> torch.Tensor:
    """center + half-range * tanh(raw): (N, rows, W) network outputs -> actions inside each agent's box."""
    center, scale = (actions.high + actions.low) / 2, (actions.high - actions.low) / 2
    return center + scale * torch.tanh(raw)


def clamp(x: torch.Tensor, actions: BoxActions) -> torch.Tensor:
    """(N, rows, W) or (N, rows, k, W) clamped to each agent's box."""
    low, high = actions.low, actions.high
    if x.dim() == 4:
        low, high = low.unsqueeze(2), high.unsqueeze(2)
    return torch.maximum(torch.minimum(x, high), low)


def half_range(actions: BoxActions) -> torch.Tensor:
    """(N, 1, W): (high - low) / 2, 0 on padded dims (TD3's max_action, per dim)."""
    return (actions.high - actions.low) / 2


def real_dims(actions: BoxActions) -> torch.Tensor:
    """(N, 1, W) float: 1 on each agent's real action dims, 0 on padding."""
    return (actions.high > actions.low).float()


def per_agent_mse(x: torch.Tensor, y: torch.Tensor, actions: BoxActions) -> torch.Tensor:
    """(N,): each agent's mean squared error over the batch and its real dims (torch's mse_loss, per agent)."""
    mask = real_dims(actions)
    return ((x - y).square() * mask).sum(dim=(1, 2)) / (x.shape[1] * actions.dim_counts)


def log_uniform_density(actions: BoxActions) -> torch.Tensor:
    """(N,): log of the uniform density on each agent's box, -sum log(high - low) over its real dims."""
    width = (actions.high - actions.low)[:, 0]
    return -torch.where(width > 0, width, torch.ones_like(width)).log().sum(dim=-1)


def gaussian_log_density(noise: torch.Tensor, std: float, dims: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """log N(noise; 0, std^2 I) over the real dims: noise (..., W), mask broadcastable to it, dims the count per row."""
    return -0.5 * (noise.square() * mask).sum(dim=-1) / std**2 - dims * math.log(std * math.sqrt(2 * math.pi))


def twin(network: StackedMLP, x: torch.Tensor, members: int) -> torch.Tensor:
    """(2, members, rows): both heads of twin critics stored head-major (member k * members + j is head k of j)."""
    if x.dim() == 2:
        return network(x).view(2, members, -1)
    return network(x.repeat(2, 1, 1)).view(2, members, -1)


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """IQL's asymmetric L2, |tau - 1(u < 0)| u^2 elementwise, for u = Q - V (Kostrikov et al. 2022, Eq. 5)."""
    weight = torch.where(diff > 0, expectile, 1 - expectile)
    return weight * diff.square()


def clip_grad_norm_per_member(modules: Iterable[StackedMLP], max_norm: float) -> None:
    """torch's clip_grad_norm_ for each member of each stacked network on its own (each agent's network, each head).

    The releases clip every agent's networks separately; the stacked parameters
    hold all agents, so the norm is taken over each member's slice.
    """
    for module in modules:
        grads = [p.grad for p in module.parameters() if p.grad is not None]
        if not grads:
            continue
        squares = torch.stack([g.square().flatten(1).sum(dim=1) for g in grads]).sum(dim=0)  # (members,)
        factor = (max_norm / (squares.sqrt() + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(factor.view(-1, *([1] * (g.dim() - 1))))


def stacked_observations(learner: Any, observations: Mapping[str, Any]) -> torch.Tensor:
    """(N, 1, W): one unbatched observation per agent (arrays, as `act` receives them, or tensors)."""
    rows = {a: observations[a] for a in learner.agents}
    return learner.encoder.stacked({a: x[None] if torch.is_tensor(x) else np.asarray(x)[None] for a, x in rows.items()})


class ObservationNormalizer(torch.nn.Module):
    """TD3+BC's state normalization, (x - mean) / (std + eps) feature-wise, of what each agent's networks read.

    The data's moments (`LearnerSpec.observation_moments`, or `state_moments` where
    the networks read the global state) are buffers, so a checkpoint carries them and a
    learner rebuilt without the data (`learners.load_run`) acts as it was trained.
    `known` stays False until moments arrive, from the spec or a checkpoint.
    """

    def __init__(self, spec: Any, source: str, eps: float = 1e-3):
        super().__init__()
        self.agents = list(spec.agents)
        if source == "own":
            moments, shapes = spec.observation_moments, {a: spec.observation_spaces[a].shape for a in self.agents}
        else:
            state = spec.state_moments
            moments, shapes = (
                None if state is None else dict.fromkeys(self.agents, state),
                dict.fromkeys(self.agents, spec.state_space.shape),
            )
        for i, agent in enumerate(self.agents):
            mean, std = moments[agent] if moments is not None else (np.zeros(shapes[agent]), np.ones(shapes[agent]) - eps)
            self.register_buffer(f"mean{i}", torch.as_tensor(np.asarray(mean), dtype=torch.float32))
            self.register_buffer(f"scale{i}", torch.as_tensor(np.asarray(std) + eps, dtype=torch.float32))
        self.register_buffer("known", torch.tensor(moments is not None))

    def forward(self, observations: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        device = self.known.device
        return {
            agent: (torch.as_tensor(observations[agent], dtype=torch.float32, device=device) - getattr(self, f"mean{i}"))
            / getattr(self, f"scale{i}")
            for i, agent in enumerate(self.agents)
        }

    def normalized_batch(self, batch: Any) -> Any:
        """The batch with o_i and o'_i normalized; refuses where the moments are unknown (training on them would be wrong)."""
        if not bool(self.known):
            raise ValueError(
                "this learner normalizes observations with the data's moments and its LearnerSpec has none: build the spec "
                "with LearnerSpec.from_dataset(dataset), or pass normalize_observations=False"
            )
        return dataclasses.replace(batch, observations=self(batch.observations), next_observations=self(batch.next_observations))


class CountingLearner(TorchLearner):
    """`TorchLearner` that counts its updates (delayed actor updates) and checkpoints the count.

    `held` keeps the metrics of the last delayed step, reported by every update
    in between (the logged columns stay the same) and saved with the count.
    """

    updates: int = 0
    held: dict[str, torch.Tensor]

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["updates"] = self.updates
        state["held"] = {k: v.detach().cpu() for k, v in self.held.items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.updates = int(state["updates"])
        self.held = {k: v.to(self.device) for k, v in state["held"].items()}


def conservative_gap(q_data: torch.Tensor, q_sampled: torch.Tensor, temperature: float = 1.0) -> torch.Tensor:
    """CQL's regularizer per row: T * logsumexp_j(Q(o, a_j) / T) - Q(o, a_data) (CQL(H), Kumar et al. 2020).

    `q_sampled` (..., samples) holds the sampled actions' values already corrected
    by their log-density (importance sampling, as CQL's release), `q_data` (...)
    the dataset action's. Positive where the sampled actions look better than the
    data's: minimizing it pushes their values down and the data's up.
    """
    return temperature * torch.logsumexp(q_sampled / temperature, dim=-1) - q_data


def cql_samples(
    policy_now: torch.Tensor, policy_next: torch.Tensor, count: int, noise_std: float, actions: BoxActions, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """The actions CQL's logsumexp runs over, per agent and row, with their log-densities (OMAR's and CFCQL's releases).

    `count` of each: uniform in the box; pi_i(o_i) + noise; pi_i(o'_i) + noise,
    noise ~ N(0, (noise_std * half-range)^2), clamped to the box (the density is the
    unclamped one, as the releases). Inputs (N, B, W) without gradient;
    returns samples (N, B, 3 count, W) and log-densities (N, B, 3 count).
    """
    n, b, w = policy_now.shape
    device, mask, scale = policy_now.device, real_dims(actions), half_range(actions)
    uniform = torch.rand(n, b, count, w, generator=generator, device=device)
    uniform = actions.low.unsqueeze(2) + (actions.high - actions.low).unsqueeze(2) * uniform
    eps = torch.randn(n, b, 2 * count, w, generator=generator, device=device) * noise_std * mask.unsqueeze(2)
    centers = torch.cat([policy_now.unsqueeze(2).expand(-1, -1, count, -1), policy_next.unsqueeze(2).expand(-1, -1, count, -1)], dim=2)
    noisy = clamp(centers + eps * scale.unsqueeze(2), actions)
    dims = actions.dim_counts.view(n, 1, 1)
    log_scale = torch.where(scale > 0, scale, torch.ones_like(scale)).log().sum(dim=-1, keepdim=True)  # (N, 1, 1)
    log_noisy = gaussian_log_density(eps, noise_std, dims, mask.unsqueeze(2)) - log_scale
    log_uniform = log_uniform_density(actions).view(n, 1, 1).expand(n, b, count)
    return torch.cat([uniform, noisy], dim=2), torch.cat([log_uniform, log_noisy], dim=2)


def cem_search(
    q_fn: Any,
    rows: int,
    actions: BoxActions,
    mu: float,
    sigma: float,
    iterations: int,
    samples: int,
    elites: int,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """OMAR's zeroth-order search (Pan et al. 2022): cross-entropy iterations on a diagonal Gaussian per agent and row.

    Starts at N(center + mu * h, (sigma * h)^2) (h the half-range), draws `samples`
    actions clamped to the box, keeps the `elites` best under `q_fn` (together
    with the previous iteration's elites), refits mean and std to them. Returns the
    best action found and its value: (N, rows, W) and (N, rows). `q_fn` maps
    (N, rows, k, W) actions to (N, rows, k) values.
    """
    n, w = len(actions.dims), actions.width
    device, scale = actions.low.device, half_range(actions)
    center = (actions.high + actions.low) / 2
    mean = (center + mu * scale).expand(n, rows, w)
    std = (sigma * scale).expand(n, rows, w)
    kept_actions = kept_values = None
    for _ in range(iterations):
        eps = torch.randn(n, rows, samples, w, generator=generator, device=device)
        drawn = clamp(mean.unsqueeze(2) + std.unsqueeze(2) * eps, actions)
        values = q_fn(drawn)
        if kept_actions is not None:
            drawn, values = torch.cat([drawn, kept_actions], dim=2), torch.cat([values, kept_values], dim=2)
        kept_values, index = values.topk(elites, dim=2)
        kept_actions = drawn.gather(2, index.unsqueeze(-1).expand(-1, -1, -1, w))
        mean, std = kept_actions.mean(dim=2), kept_actions.std(dim=2)
    best = values.argmax(dim=2, keepdim=True)
    return drawn.gather(2, best.unsqueeze(-1).expand(-1, -1, -1, w)).squeeze(2), values.gather(2, best).squeeze(2)
