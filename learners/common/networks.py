"""Small networks shared by every learner.

`StackedMLP` holds one MLP per member (agent, or twin critic head) as stacked
weight tensors and runs all members in one batched matmul (`torch.baddbmm`).
Under bf16 autocast on CPU, with many rows, each layer of each member is one oneDNN
matmul with the bias and the ReLU applied as post-ops (`_FusedLinear`): a
batched matmul with a bias first copies the broadcast bias into its output and
a ReLU then reads and writes it again, which measured here 1.6-1.9x the time of
the fused call, on bit-identical results. `adam` and `soft_update` touch all
parameters of a learner in a few fused kernels instead of several per tensor.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from learners.common.precision import has_fast_bf16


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
        return _relu_backward(grad, y)


def _relu_backward(grad: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """grad where the 16-bit ReLU output y > 0, else 0, through the int16 bits (see `_HalfReLU`)."""
    keep = y.view(torch.int16).clamp_max(1).neg_()  # all bits set where y > 0, else 0
    return (grad.contiguous().view(torch.int16) & keep).view(grad.dtype)


class _FusedLinear(torch.autograd.Function):
    """One member's layer, x (rows, in) @ w (in, out) + b (out,), optionally ReLU, as one oneDNN call (CPU, bf16)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, relu: bool) -> torch.Tensor:
        y = torch.ops.mkldnn._linear_pointwise(x, w.T, b, "relu" if relu else "none", [], "")
        ctx.relu = relu
        ctx.save_for_backward(x, w, y if relu else None)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, w, y = ctx.saved_tensors
        if ctx.relu:
            grad = _relu_backward(grad, y)
        need_x, need_w, need_b, _ = ctx.needs_input_grad
        return grad @ w.T if need_x else None, x.T @ grad if need_w else None, grad.sum(0) if need_b else None, None


def _fused_bf16(x: torch.Tensor) -> bool:
    """Whether `StackedMLP` runs its layers as `_FusedLinear`: inside a bf16 autocast region on a CPU with native bf16.

    oneDNN has no bf16 inner-product primitive on CPUs without AVX512-BF16 or
    AMX (an AVX2-only AMD EPYC raises "could not create a primitive
    descriptor"), so forced bf16 there takes the batched-matmul path.
    """
    if x.device.type != "cpu" or not torch.is_autocast_enabled("cpu") or torch.get_autocast_dtype("cpu") != torch.bfloat16:
        return False
    return has_fast_bf16(x.device)


def relu_(x: torch.Tensor) -> torch.Tensor:
    """In-place ReLU; 16-bit floats on CPU take the fast path above."""
    if x.device.type == "cpu" and x.dtype in (torch.bfloat16, torch.float16):
        return _HalfReLU.apply(x)
    return torch.relu_(x)


# below this many rows the per-member calls of `_FusedLinear` cost more Python time than the fused call saves
# (cpu preset CAST-BCQ: 0.99-1.03x commit 07e5280 fused at every size, 1.12-1.20x fused from 2048 rows)
FUSED_MIN_ROWS = 2048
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
        if _fused_bf16(x) and x.shape[1] >= FUSED_MIN_ROWS:
            return self._fused_forward(x, members, frozen)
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

    def _fused_forward(self, x: torch.Tensor, members: slice | None, frozen: bool) -> torch.Tensor:
        """`forward` member by member with `_FusedLinear` (bf16); the fp32 last layer as one float32 matmul per member."""
        xs = x.to(torch.bfloat16).unbind(0)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if members is not None:
                w, b = w[members], b[members]
            if frozen:
                w, b = w.detach(), b.detach()
            if i == last and self.fp32_output:
                with torch.autocast("cpu", enabled=False):
                    return torch.stack([torch.addmm(bm[0], xm.float(), wm) for xm, wm, bm in zip(xs, w, b, strict=True)])
            w, b = w.to(torch.bfloat16), b.to(torch.bfloat16)
            xs = [_FusedLinear.apply(xm, wm, bm[0], i < last) for xm, wm, bm in zip(xs, w, b, strict=True)]
        return torch.stack(xs)


def adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one pass per tensor over parameter, gradient and both moments (deterministic)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def adam_foreach(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """`torch.optim.Adam(params, lr)` with the multi-tensor (foreach) implementation: the same numbers as its default.

    On CPU the default is the per-tensor loop, about ten Python-issued torch calls per parameter tensor
    and step; foreach runs the same elementwise operations on each tensor, in the same order, from one
    call per operation, so the parameters come out bit-identical (the discrete learners' recorded
    results predate it) in a tenth of the calls. The fused kernel (`adam`) rounds differently.
    """
    return torch.optim.Adam(params, lr=lr, foreach=True)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: target <- tau * source + (1 - tau) * target, all tensors in one foreach call."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
