"""BCQ's two action models, per member and stacked (Fujimoto et al. 2019, "Off-Policy Deep RL without Exploration").

`StackedVAE`: a conditional VAE G(a | o) for each member (agent, or the whole
team), trained on the dataset's actions (Eq. 3 of Ma & Wu 2023):
  encoder (o, a) -> mean, log std of z (log std clamped to [-4, 15]),
  decoder (o, z) -> a = center + scale * tanh(.),
  loss = ||a - decoder(o, mean + std * eps)||^2 + kl_weight * KL(N(mean, std) || N(0, 1)).
Sampling decodes latents drawn from N(0, 1) and clipped to [-clip, clip], so
proposals stay where the data is dense.

`StackedPerturbation`: xi(o, a) in [-Phi, Phi] * scale, added to a proposal and
clamped to the action box; trained to increase a value (the actor).

Both take and return (members, rows, width) tensors; action bounds are
(members, 1, width) tensors, zero in padded slots (`BoxActions`), which pins
padded slots to 0.
"""

from __future__ import annotations

import torch
from torch import nn

from learners.common.networks import AMX_WIDTH, StackedMLP


class StackedVAE(nn.Module):
    """One conditional VAE per member (Eq. 3), evaluated together."""

    def __init__(
        self,
        members: int,
        obs_dim: int,
        low: torch.Tensor,
        high: torch.Tensor,
        hidden: tuple[int, ...],
        latent_dim: int,
        *,
        log_std_range: tuple[float, float],
        latent_clip: float,
        execution_samples: int,
        generator: torch.Generator,
    ):
        super().__init__()
        action_dim = low.shape[-1]
        self.latent_dim, self.latent_clip, self.log_std_range = latent_dim, latent_clip, log_std_range
        self.encoder = StackedMLP(members, obs_dim + action_dim, hidden, 2 * latent_dim, generator, pad_to=AMX_WIDTH)
        self.decoder = StackedMLP(members, obs_dim + latent_dim, hidden, action_dim, generator, pad_to=AMX_WIDTH)
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("scale", (high - low) / 2)
        # Execution decodes the same latent draws at every step, so acting is a deterministic
        # function of each agent's own observation; they are saved with the model.
        latents = torch.randn(members, execution_samples, latent_dim, generator=generator).clamp(-latent_clip, latent_clip)
        self.register_buffer("execution_latents", latents.to(low.device))

    def prior(self, members: int, rows: int, generator: torch.Generator) -> torch.Tensor:
        """(members, rows, latent) draws from N(0, 1) clipped to [-clip, clip] (BCQ's sampling)."""
        z = torch.randn(members, rows, self.latent_dim, generator=generator, device=self.center.device)
        return z.clamp_(-self.latent_clip, self.latent_clip)

    def decode(self, obs: torch.Tensor, latents: torch.Tensor) -> torch.Tensor:
        """Actions (members, rows, width) for observations and latents of the same rows."""
        out = self.decoder(torch.cat([obs, latents.to(obs.dtype)], dim=-1))
        return self.center + self.scale * torch.tanh(out.float())

    def loss(self, obs: torch.Tensor, actions: torch.Tensor, noise: torch.Tensor, dims: torch.Tensor, kl_weight: float) -> torch.Tensor:
        """Eq. 3 summed over members; each member's reconstruction error is a mean over its `dims` real action dims."""
        stats = self.encoder(torch.cat([obs, actions], dim=-1)).float()
        mean, log_std = stats.chunk(2, dim=-1)
        log_std = log_std.clamp(*self.log_std_range)
        std = log_std.exp()
        reconstruction = self.decode(obs, mean + std * noise)
        reconstruction_error = (reconstruction - actions).square().sum(-1).mean(-1) / dims  # (members,)
        kl = -0.5 * (1 + 2 * log_std - mean.square() - std.square()).mean(dim=(-2, -1))  # (members,)
        return (reconstruction_error + kl_weight * kl).sum()


class StackedPerturbation(nn.Module):
    """BCQ's perturbation model xi(o, a) per member: a + Phi * scale * tanh(f(o, a)), clamped to the box."""

    def __init__(
        self,
        members: int,
        obs_dim: int,
        low: torch.Tensor,
        high: torch.Tensor,
        hidden: tuple[int, ...],
        phi: float,
        generator: torch.Generator,
    ):
        super().__init__()
        self.phi = phi
        self.net = StackedMLP(members, obs_dim + low.shape[-1], hidden, low.shape[-1], generator, pad_to=AMX_WIDTH)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self.register_buffer("scale", (high - low) / 2)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Perturbed actions (float32: a perturbation of Phi = 0.001 is below bf16's resolution near 1)."""
        shift = self.phi * self.scale * torch.tanh(self.net(torch.cat([obs, actions.to(obs.dtype)], dim=-1)).float())
        return torch.maximum(torch.minimum(actions.float() + shift, self.high), self.low)
