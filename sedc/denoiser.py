"""Denoisers ``x̂0 = D(x^k, k, y0, yf)`` predicting the clean trajectory (x0-prediction).

* `DMDDenoiser`, the dual-mode decomposition (DESIGN section 5), on ``x`` of shape
  ``(B, L, D)`` with the condition ``[y0, yf]`` (both standardized, ``(B, 2N)``)::

      y_c = f_c([y0, yf])                      linear, no bias, width c     (B, c)
      C1  = UNet1(x^k, k)                                                   (B, L, D c)
      O1  = reshape(C1)[b, t, d, :] · y_c[b]                                (B, L, D)
      C2  = UNet2([x^k, C1], k)                                             (B, L, D c c)
      O2  = y_c[b]ᵀ · reshape(C2)[b, t, d] · y_c[b]                         (B, L, D)
      x̂0  = O1 + O2            (O1 alone with ``linear_only=True``)

  For fixed ``(x^k, k)`` the mode O1 is exactly linear and O2 exactly quadratic in ``y_c``,
  hence in ``[y0, yf]``. O2's output has ``D c²`` channels; for large ``D`` (burgers has
  ``D = 128``) ``c`` is chosen small so that ``D c² ≤ dmd_o2_budget`` (see `dmd_width`).
* `SingleDenoiser`: one temporal U-Net whose step embedding is conditioned on ``[y0, yf]``
  (the "w/o DMD" ablation and the peers).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .unet import TemporalUNet


def dmd_width(state_dim: int, channels: int, requested: int | str = 0, o2_budget: int = 1024) -> int:
    """Width ``c`` of ``y_c``: ``requested`` if a positive int; ``"N"`` (the paper's condition
    embedding of width N): ``min(N, floor(sqrt(o2_budget / D)))``; 0: the toolkit's
    ``min(2N, 8, floor(sqrt(o2_budget / D)))``. Both automatic rules are at least 1 and bound O2's
    output channels ``D c²`` by ``o2_budget`` (kuramoto D = 8: c = 8; burgers D = 128: c = 2)."""
    bound = int(math.isqrt(max(o2_budget // channels, 1)))
    if requested == "N":
        return max(1, min(state_dim, bound))
    if isinstance(requested, int) and requested > 0:
        return requested
    return max(1, min(2 * state_dim, 8, bound))


class DMDDenoiser(nn.Module):
    """Dual-mode decomposition denoiser, ``x̂0 = O1 + O2`` (see the module docstring).

    Parameters
    ----------
    channels : int
        Diffused channels ``D`` per time step (N for DSD, N + M for joint diffusion).
    state_dim : int
        ``N``; the condition ``[y0, yf]`` has ``2N`` entries.
    width : int
        ``c``, the width of ``y_c``.
    base, kernel, time_embedding : int
        U-Net sizes (`TemporalUNet`).
    linear_only : bool
        Return O1 alone (O2's U-Net is then not built).
    """

    def __init__(self, channels: int, state_dim: int, width: int, base: int, kernel: int, linear_only: bool = False,
                 time_embedding: int = 0) -> None:
        super().__init__()
        self.D, self.c, self.linear_only = channels, width, linear_only
        self.f_c = nn.Linear(2 * state_dim, width, bias=False)
        self.unet1 = TemporalUNet(channels, channels * width, base, kernel, time_embedding=time_embedding)
        self.unet2 = None if linear_only else TemporalUNet(channels + channels * width, channels * width * width, base, kernel,
                                                           time_embedding=time_embedding)

    def modes(self, x: torch.Tensor, k: torch.Tensor, y_c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(O1, O2)`` for a given ``y_c`` (B, c); O2 is None with ``linear_only``."""
        B, L, D = x.shape
        C1 = self.unet1(x, k)  # (B, L, D c)
        O1 = torch.einsum("bldc,bc->bld", C1.reshape(B, L, D, self.c), y_c)
        if self.unet2 is None:
            return O1, None
        # O2 folded through UNet2's output convolution (weight W (D c², w), bias b): with
        # s = y_c ⊗ y_c (B, c²), O2[b, l, d] = Σ_w Q[b, d, w] h[b, l, w] + Σ_ij s[b, ij] b[d, ij],
        # Q = s · W, so C2's D c² channels are never formed (the same function as the einsum of the
        # module docstring, to float rounding).
        h = self.unet2.last_features(torch.cat([x, C1], dim=-1), k)  # (B, L, w)
        last = self.unet2.final[1]
        s = (y_c[:, :, None] * y_c[:, None, :]).reshape(B, -1)  # (B, c²)
        Q = torch.einsum("bk,dkw->bdw", s, last.weight[:, :, 0].reshape(D, self.c * self.c, -1))  # (B, D, w)
        O2 = torch.bmm(h, Q.transpose(1, 2)) + (s @ last.bias.reshape(D, -1).t())[:, None, :]
        return O1, O2

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``x̂0``: ``x^k (B, L, D)``, ``k (B,)``, ``cond = [y0, yf] (B, 2N) -> (B, L, D)``."""
        O1, O2 = self.modes(x, k, self.f_c(cond))
        return O1 if O2 is None else O1 + O2


class SingleDenoiser(nn.Module):
    """One temporal U-Net ``x̂0 = UNet(x^k, k | [y0, yf])`` (the "w/o DMD" denoiser)."""

    def __init__(self, channels: int, state_dim: int, base: int, kernel: int, time_embedding: int = 0,
                 cond_hidden: int = 0) -> None:
        super().__init__()
        self.unet = TemporalUNet(channels, channels, base, kernel, cond_dim=2 * state_dim, time_embedding=time_embedding,
                                 cond_hidden=cond_hidden)

    def forward(self, x: torch.Tensor, k: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``x̂0``: ``x^k (B, L, D)``, ``k (B,)``, ``cond (B, 2N) -> (B, L, D)``."""
        return self.unet(x, k, cond)
