"""Temporal 1-D U-Net over trajectories ``(B, L, C)`` for any length ``L``.

Residual blocks of Conv1d - GroupNorm - Mish (twice), with the diffusion-step embedding
(sinusoidal, then an MLP) added between the two convolutions, as in Janner et al.'s Diffuser.
Level widths are ``(1, 2, 4) x base``; two stride-2 downsamplings mean the length is padded
with zeros at the end to the next multiple of 4 and the output is cropped back to ``L``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

#: Width multipliers of the U-Net levels.
LEVELS = (1, 2, 4)


def sinusoidal_embedding(k: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer position encoding of the diffusion step: ``(B,) -> (B, dim)``,
    ``[sin(k w_j), cos(k w_j)]`` with ``w_j = 10000^(-j / (h - 1))``, ``h = ⌈dim / 2⌉`` (the
    last cosine dropped when ``dim`` is odd)."""
    half = -(-dim // 2)
    w = torch.exp(-math.log(10000.0) * torch.arange(half, device=k.device, dtype=torch.float32) / max(half - 1, 1))
    arg = k.float()[:, None] * w[None]
    return torch.cat([arg.sin(), arg.cos()], dim=-1)[:, :dim]


class _ClosedFormMish(torch.autograd.Function):
    """Mish with one exponential; see `mish`."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        n = x.clamp(max=MISH_THRESHOLD).exp_()
        t = n.add(2).mul_(n)
        t = t.div_(t + 2)
        ctx.save_for_backward(x, t)
        return t * x

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        x, t = ctx.saved_tensors
        return t.square().neg_().add_(1).mul_(torch.sigmoid(x)).mul_(x).add_(t).mul_(grad)


#: Past this input Mish's exponential is held (``tanh(softplus(x)) = 1`` in float32 there).
MISH_THRESHOLD = 20.0


def mish(x: torch.Tensor) -> torch.Tensor:
    """Mish, ``x · tanh(softplus(x))``, in closed form: ``x · w / (w + 2)`` with
    ``w = n (n + 2)``, ``n = exp(min(x, 20))`` (exact, as ``tanh(log(1 + n)) = ((1 + n)² − 1) /
    ((1 + n)² + 1)``), any shape, float32 or float64. One exponential and no logarithm, where
    `torch.nn.functional.mish` evaluates softplus and tanh; the same function to float rounding.
    The backward pass is the analytic derivative ``t + x σ(x) (1 − t²)``, ``t = w / (w + 2)``
    (saved by the forward pass), not autograd through the elementwise kernels. First
    derivatives only (no ``create_graph``); `python bench/train_step.py SYSTEM --mish` times
    it against torch's kernel."""
    return _ClosedFormMish.apply(x)


class Mish(nn.Module):
    """`mish` as a module (no parameters), in place of `torch.nn.Mish`: ``(…) -> (…)``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``mish(x)``, the shape of ``x``."""
        return mish(x)


def _groups(channels: int) -> int:
    return math.gcd(8, channels)


class ConvBlock(nn.Module):
    """Conv1d - GroupNorm - Mish on ``(B, C, L)``."""

    def __init__(self, c_in: int, c_out: int, kernel: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2)
        self.norm = nn.GroupNorm(_groups(c_out), c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``Mish(GroupNorm(Conv1d(x)))``: (B, c_out, L) from ``x`` (B, c_in, L)."""
        return mish(self.norm(self.conv(x)))


class ResidualBlock(nn.Module):
    """``h = Block(x) + Linear(emb)``; ``out = Block(h) + Conv1x1(x)`` on ``(B, C, L)``."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, kernel: int) -> None:
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel)
        self.block2 = ConvBlock(c_out, c_out, kernel)
        self.emb = nn.Sequential(Mish(), nn.Linear(emb_dim, c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """``Block2(Block1(x) + Linear(Mish(emb))) + skip(x)``: (B, c_out, L) from ``x`` (B, c_in, L) and
        the step embedding ``emb`` (B, E)."""
        h = self.block1(x) + self.emb(emb)[:, :, None]
        return self.block2(h) + self.skip(x)


class TemporalUNet(nn.Module):
    """Temporal U-Net ``(x (B, L, C_in), k (B,), cond (B, C_cond) | None) -> (B, L, C_out)``.

    Parameters
    ----------
    c_in, c_out : int
        Input and output channels (per time step).
    base : int
        Base width; level widths ``(1, 2, 4) x base``.
    kernel : int
        Odd temporal kernel size.
    cond_dim : int
        Size of an optional conditioning vector (0: none), embedded by an MLP and added to the
        step embedding.
    time_embedding : int
        Width E of the step embedding: ``E`` sinusoidal features through an MLP E → 4E → E (the
        paper's E = 32). 0: ``base`` sinusoidal features through an MLP to ``4·base`` (Janner
        et al.'s Diffuser).
    cond_hidden : int
        Hidden width of the condition MLP (cond_dim → cond_hidden → step-embedding width); 0: the
        step embedding's width.
    """

    def __init__(self, c_in: int, c_out: int, base: int = 32, kernel: int = 5, cond_dim: int = 0,
                 time_embedding: int = 0, cond_hidden: int = 0) -> None:
        super().__init__()
        widths = [base * m for m in LEVELS]
        self.base, self.cond_dim = base, cond_dim
        if time_embedding:
            self.features, emb_dim = time_embedding, time_embedding
            self.step_mlp = nn.Sequential(nn.Linear(time_embedding, 4 * time_embedding), Mish(), nn.Linear(4 * time_embedding, emb_dim))
        else:
            self.features, emb_dim = base, 4 * base
            self.step_mlp = nn.Sequential(nn.Linear(base, emb_dim), Mish(), nn.Linear(emb_dim, emb_dim))
        hidden = cond_hidden or emb_dim
        self.cond_mlp = (
            nn.Sequential(nn.Linear(cond_dim, hidden), Mish(), nn.Linear(hidden, emb_dim)) if cond_dim else None
        )
        self.down = nn.ModuleList()
        c = c_in
        for i, w in enumerate(widths):
            self.down.append(nn.ModuleList([
                ResidualBlock(c, w, emb_dim, kernel),
                ResidualBlock(w, w, emb_dim, kernel),
                nn.Conv1d(w, w, 3, stride=2, padding=1) if i < len(widths) - 1 else nn.Identity(),
            ]))
            c = w
        self.mid = nn.ModuleList([ResidualBlock(c, c, emb_dim, kernel), ResidualBlock(c, c, emb_dim, kernel)])
        self.up = nn.ModuleList()
        for i in reversed(range(len(widths) - 1)):
            w_hi, w = widths[i + 1], widths[i]
            self.up.append(nn.ModuleList([
                nn.ConvTranspose1d(w_hi, w_hi, 4, stride=2, padding=1),
                ResidualBlock(w_hi + w, w, emb_dim, kernel),
                ResidualBlock(w, w, emb_dim, kernel),
            ]))
        self.final = nn.Sequential(ConvBlock(widths[0], widths[0], kernel), nn.Conv1d(widths[0], c_out, 1))
        self.multiple = 2 ** (len(widths) - 1)

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        """The network's output (B, L, C_out) for ``x`` (B, L, C_in) at diffusion steps ``k`` (B,),
        conditioned on ``cond`` (B, C_cond) when built with ``cond_dim > 0``: ``L`` is padded to a
        multiple of 4 for the two down-samplings and cropped back."""
        return self.final[1](self._trunk(x, k, cond))[:, :, : x.shape[1]].transpose(1, 2)

    def last_features(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        """The last features (B, L, base), before the output's 1 × 1 convolution ``final[1]``
        (weight ``(C_out, base, 1)``, bias ``(C_out,)``): ``forward(x) = last_features(x) @ W[:, :, 0]ᵀ + b``."""
        return self._trunk(x, k, cond)[:, :, : x.shape[1]].transpose(1, 2)

    def _trunk(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        """Everything before ``final[1]``: (B, base, L + pad)."""
        B, L, _ = x.shape
        pad = (-L) % self.multiple
        h = F.pad(x.transpose(1, 2), (0, pad))  # (B, C, L + pad)
        emb = self.step_mlp(sinusoidal_embedding(k, self.features).to(x.dtype))
        if self.cond_mlp is not None:
            if cond is None:
                raise ValueError("this TemporalUNet was built with cond_dim > 0 and needs cond (B, cond_dim)")
            emb = emb + self.cond_mlp(cond)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, emb), emb)
            skips.append(h)
            h = down(h)
        skips.pop()  # the deepest level feeds the middle blocks directly
        for res in self.mid:
            h = res(h, emb)
        for upsample, res1, res2 in self.up:
            h = upsample(h)
            h = res2(res1(torch.cat([h, skips.pop()], dim=1), emb), emb)
        return self.final[0](h)
