"""DDPM with x0-prediction (Ho et al. 2020), and the sampling loop with injected pieces.

Equations (k = 1..K in the paper, 0..K-1 as array indices here):

* (1) schedule: cosine ᾱ(s) = cos²(((s/K) + 0.008)/1.008 · π/2) / ᾱ(0) (Nichol & Dhariwal),
  β_k = 1 − ᾱ_k/ᾱ_{k−1} clipped to ≤ 0.999, α_k = 1 − β_k.
* (2) forward process, `Schedule.q_sample`: x^k = √ᾱ_k x0 + √(1 − ᾱ_k) ε, ε ~ N(0, I).
* (3) posterior mean, `Schedule.posterior`:
  μ = (√ᾱ_{k−1} β_k / (1 − ᾱ_k)) x̂0 + (√α_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k)) x^k.
* (4) posterior variance: Σ_k = β_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k).
* (5) guidance: the clean-trajectory estimate takes ``guidance_steps`` gradient steps on the
  cost, x̂0 ← x̂0 − λ ∇_{x̂0} J(x̂0), each with per-sample backtracking (λ halved, at most 8
  times, until J does not increase), before entering eq. (3). In the mean this reads
  μ ← μ − λ c_k ∇_{x̂0} J with c_k = √ᾱ_{k−1} β_k / (1 − ᾱ_k) the x̂0 coefficient of eq. (3)
  (c_0 = 1, so the last step is guided too). The last step (k = 0) may take more steps,
  ``final_guidance_steps``: no later denoising step pulls its result back towards the data,
  and steepest descent on an energy summed along the horizon converges slowly in its smooth
  (low-frequency) directions, so a few extra steps there buy most of the remaining decrease. The textbook form μ ← μ − λ Σ_k ∇_{x^k} J
  differentiates through the denoiser, whose Jacobian is small for a denoiser that leans on
  its condition (DMD), and Σ_0 = 0 leaves the final prediction unguided: on kuramoto it cut
  the energy by 13 % at its best λ and diverged beyond; the x̂0 form reaches the
  minimum-energy direction in a few steps and stays stable through the line search.
* (6) ancestral step: x^{k−1} = μ + √Σ_k z, z ~ N(0, I) (z = 0 at the last step).

`p_sample_loop` shows the whole reverse process in one function; the denoiser, the
conditioning (inpainting) and the guidance cost are passed in, as in Janner et al.'s
``p_sample_loop(..., sample_fn=...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch
from tqdm.auto import tqdm

Denoise = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
Condition = Callable[[torch.Tensor], torch.Tensor]
Cost = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Schedule:
    """Cosine DDPM schedule of ``K`` steps; tensors of shape ``(K,)`` (float32).

    ``alphas_cumprod_prev[k]`` is ᾱ_{k−1} with ᾱ_{−1} = 1.
    """

    betas: torch.Tensor
    alphas: torch.Tensor
    alphas_cumprod: torch.Tensor
    alphas_cumprod_prev: torch.Tensor

    @classmethod
    def cosine(cls, K: int, s: float = 0.008, device: str | torch.device = "cpu") -> "Schedule":
        """The cosine schedule, eq. (1)."""
        steps = torch.arange(K + 1, dtype=torch.float64) / K
        f = torch.cos((steps + s) / (1 + s) * math.pi / 2) ** 2
        abar = f / f[0]
        betas = (1 - abar[1:] / abar[:-1]).clamp(max=0.999)
        alphas = 1 - betas
        ac = torch.cumprod(alphas, 0)
        prev = torch.cat([torch.ones(1, dtype=torch.float64), ac[:-1]])
        cast = lambda t: t.to(device=device, dtype=torch.float32)  # noqa: E731
        return cls(cast(betas), cast(alphas), cast(ac), cast(prev))

    @property
    def K(self) -> int:
        """Number of diffusion steps."""
        return int(self.betas.shape[0])

    def q_sample(self, x0: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Forward process, eq. (2): ``x^k = √ᾱ_k x0 + √(1 − ᾱ_k) ε``; ``x0 (B, L, D)``, ``k (B,)``."""
        ac = self.alphas_cumprod[k][:, None, None]
        return ac.sqrt() * x0 + (1 - ac).sqrt() * noise

    def posterior(self, x0_hat: torch.Tensor, x_k: torch.Tensor, k: int) -> tuple[torch.Tensor, float]:
        """Posterior ``q(x^{k−1} | x^k, x̂0)``: mean, eq. (3), and variance Σ_k, eq. (4)."""
        beta, alpha = self.betas[k], self.alphas[k]
        ac, ac_prev = self.alphas_cumprod[k], self.alphas_cumprod_prev[k]
        coef_x0 = ac_prev.sqrt() * beta / (1 - ac)
        coef_xk = alpha.sqrt() * (1 - ac_prev) / (1 - ac)
        mean = coef_x0 * x0_hat + coef_xk * x_k
        variance = float(beta * (1 - ac_prev) / (1 - ac))
        return mean, variance


def guide(x0_hat: torch.Tensor, cost: Cost, scale: float, steps: int, condition: Condition) -> torch.Tensor:
    """Eq. (5): ``steps`` descent steps x̂0 ← x̂0 − λ ∇J(x̂0) with per-sample backtracking
    (λ halved up to 8 times until J(x̂0_new) ≤ J(x̂0)); the inpainted entries stay fixed."""
    x = x0_hat.detach()
    for _ in range(steps):
        with torch.enable_grad():
            xi = x.requires_grad_(True)
            J = cost(xi)
            g = torch.autograd.grad(J.sum(), xi)[0]
        x, J = x.detach(), J.detach()
        lam = torch.full_like(J, scale)
        with torch.no_grad():
            for _ in range(9):
                trial = condition(x - lam.view(-1, *[1] * (x.dim() - 1)) * g)
                worse = cost(trial) > J
                if not worse.any():
                    break
                lam = torch.where(worse, lam / 2, lam)
            lam = torch.where(worse, torch.zeros_like(lam), lam)  # no decrease found: keep x
            x = condition(x - lam.view(-1, *[1] * (x.dim() - 1)) * g)
    return x


def p_sample_loop(
    denoise: Denoise,
    schedule: Schedule,
    shape: tuple[int, ...],
    generator: torch.Generator,
    condition: Condition,
    cost: Cost | None = None,
    guidance_scale: float = 0.0,
    guidance_steps: int = 1,
    final_guidance_steps: int | None = None,
    device: str | torch.device = "cpu",
    progress: bool = False,
    init: torch.Tensor | None = None,
    start_step: int | None = None,
) -> torch.Tensor:
    """Reverse process from x^K ~ N(0, I) to x^0, with inpainting and energy guidance.

    Parameters
    ----------
    denoise : (x^k (B, L, D), k (B,)) -> x̂0 (B, L, D)
        The x0-predicting network, already bound to its condition.
    schedule : Schedule
    shape : (B, L, D)
    generator : torch.Generator
        Source of every noise draw (same generator state, same samples).
    condition : x -> x
        Inpainting: writes the known entries (start and target states) into a trajectory.
    cost : x̂0 -> (B,) or None
        Guidance cost J (differentiable); its gradient with respect to x^k steers the mean.
    guidance_scale : float
        λ in eq. (5); 0 switches guidance off.
    guidance_steps : int
        Gradient steps of eq. (5) per diffusion step.
    final_guidance_steps : int or None
        Gradient steps of eq. (5) at the last step k = 0; None: ``guidance_steps``.
    init, start_step : (B, L, D) tensor and int, or both None
        Partial reverse process (SDEdit-style, RDM's "replan with future context"): start from
        x^s = q_sample(init, s, z), eq. (2), with z drawn from ``generator``, and run the steps
        k = s, …, 0 only. None: the full process from x^K ~ N(0, I) (the same draws as before).

    Returns
    -------
    x^0 : (B, L, D), with the conditioned entries inpainted exactly.
    """
    guided = cost is not None and guidance_scale > 0
    if (init is None) != (start_step is None):
        raise ValueError("init and start_step go together: give both (partial sampling) or neither")
    top = schedule.K if start_step is None else int(start_step) + 1
    if not 1 <= top <= schedule.K:
        raise ValueError(f"start_step must lie in [0, {schedule.K - 1}]; got {start_step!r}")
    x = torch.randn(shape, generator=generator, device=device)  # x^K
    if init is not None:  # x^s = q_sample(init, s), eq. (2)
        x = schedule.q_sample(init, torch.full((shape[0],), top - 1, dtype=torch.long, device=device), x)
    x = condition(x)  # inpainted
    for k in tqdm(reversed(range(top)), total=top, desc="sampling", disable=not progress, leave=False):
        kk = torch.full((shape[0],), k, dtype=torch.long, device=device)
        with torch.no_grad():
            x0_hat = condition(denoise(x, kk))  # network's clean trajectory, inpainted
        if guided:
            n = guidance_steps if k > 0 or final_guidance_steps is None else final_guidance_steps
            x0_hat = guide(x0_hat, cost, guidance_scale, n, condition)  # eq. (5)
        mean, variance = schedule.posterior(x0_hat, x, k)  # eqs. (3), (4)
        noise = torch.randn(shape, generator=generator, device=device) if k > 0 else torch.zeros_like(x)
        x = condition(mean + math.sqrt(variance) * noise)  # eq. (6), then inpainting
    return x.detach()
