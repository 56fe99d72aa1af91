"""Small networks shared by every learner.

`StackedMLP` holds one MLP per member (agent, or twin critic head) as stacked
weight tensors and runs all members in one batched matmul (`torch.baddbmm`):
no Python loop over agents in the update. `adam` and `soft_update` touch all
parameters of a learner in a few fused kernels instead of several per tensor.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class _HalfReLU(torch.autograd.Function):
    """In-place ReLU of a 16-bit float tensor through its int16 bits: negative <=> sign bit set <=> negative int16.

    On CPU, aten's bf16 ReLU (and its backward) converts every element to
    float32 and back; clamping the raw bits is about 10x faster and exact.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        x.view(torch.int16).clamp_min_(0)
        ctx.mark_dirty(x)
        ctx.save_for_backward(x)
        return x

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        if grad.dtype != y.dtype:
            return torch.ops.aten.threshold_backward(grad, y, 0)
        keep = y.view(torch.int16).clamp_max(1).neg_()  # all bits set where y > 0, else 0
        return (grad.contiguous().view(torch.int16) & keep).view(grad.dtype)


def relu_(x: torch.Tensor) -> torch.Tensor:
    """In-place ReLU; 16-bit floats on CPU take the fast path above."""
    if x.device.type == "cpu" and x.dtype in (torch.bfloat16, torch.float16):
        return _HalfReLU.apply(x)
    return torch.relu_(x)


AMX_WIDTH = 32  # bf16 elements per AMX tile row: hidden widths that are multiples of it run up to ~1.4x faster


class StackedMLP(nn.Module):
    """`members` independent MLPs in_dim -> hidden... -> out_dim (ReLU between layers), evaluated together.

    Input (members, batch, in_dim) -> output (members, batch, out_dim). A 2-D
    input (batch, in_dim) is shared by every member (twin critics on one input).

    `pad_to` rounds every hidden width up to a multiple of it with units whose
    weights in and out and bias are zero (AMX-friendly shapes: 750 -> 768,
    400 -> 416, 300 -> 320 with `AMX_WIDTH`). The network is the same function:
    a padded unit's output is ReLU(0) = 0, every gradient reaching its
    parameters is 0, so Adam never moves them. The real units are initialised
    exactly as without padding.

    `fp32_output` computes the last layer outside any autocast region, in
    float32: values whose differences matter (critics: TD targets, Eq. 8's
    differences) keep float32 resolution under bf16 mixed precision.
    """

    def __init__(
        self,
        members: int,
        in_dim: int,
        hidden: tuple[int, ...],
        out_dim: int,
        generator: torch.Generator | None = None,
        fp32_output: bool = False,
        pad_to: int = 1,
    ):
        super().__init__()
        sizes = [in_dim, *hidden, out_dim]
        padded = [in_dim, *(-(-h // pad_to) * pad_to for h in hidden), out_dim]
        self.members = members
        self.fp32_output = fp32_output
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default initialisation
            w = torch.zeros(members, padded[layer], padded[layer + 1])
            b = torch.zeros(members, 1, padded[layer + 1])
            w[:, :fan_in, :fan_out].uniform_(-bound, bound, generator=generator)
            b[:, :, :fan_out].uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor, members: slice | None = None, frozen: bool = False) -> torch.Tensor:
        """Run every member, or only `members` (a slice of them) on a matching input.

        `frozen` uses detached weights: gradients reach the input only, which is
        how an actor's loss goes through a critic without computing (and then
        discarding) the critic's weight gradients.
        """
        count = self.members if members is None else len(range(*members.indices(self.members)))
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(count, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if members is not None:  # parameters themselves otherwise: autocast casts each once per region
                w, b = w[members], b[members]
            if frozen:
                w, b = w.detach(), b.detach()
            if i < last:
                x = relu_(torch.baddbmm(b, x, w))
            elif self.fp32_output:
                with torch.autocast(x.device.type, enabled=False):
                    x = torch.baddbmm(b, x.float(), w)
            else:
                x = torch.baddbmm(b, x, w)
        return x


def adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one pass per tensor over parameter, gradient and both moments (deterministic)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- tau * source + (1 - tau) * target, all tensors in one foreach call."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
