"""DDPM with x0-prediction (Ho et al. 2020), and the sampling loop with injected pieces.

Equations (k = 1..K in the paper, 0..K-1 as array indices here):

* (1) schedule: cosine ᾱ(s) = cos²(((s/K) + 0.008)/1.008 · π/2) / ᾱ(0) (Nichol & Dhariwal),
  β_k = 1 − ᾱ_k/ᾱ_{k−1} clipped to ≤ 0.999, α_k = 1 − β_k.
* (2) forward process, `Schedule.q_sample`: x^k = √ᾱ_k x0 + √(1 − ᾱ_k) ε, ε ~ N(0, I).
* (3) posterior mean, `Schedule.posterior`:
  μ = (√ᾱ_{k−1} β_k / (1 − ᾱ_k)) x̂0 + (√α_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k)) x^k.
* (4) posterior variance: Σ_k = β_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k).
* (5) guidance: the clean-trajectory estimate takes ``guidance_steps`` gradient steps on the
  cost, x̂0 ← x̂0 − λ ∇_{x̂0} J(x̂0), each with per-sample backtracking (λ ≤ the guidance
  scale, halved until J does not increase, carried from step to step: `guide`), before
  entering eq. (3). In the mean this reads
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


#: Most halvings of the guidance step per descent step (2^-40 ≈ 1e-12 of the starting step).
MAX_HALVINGS = 40


def guide(x0_hat: torch.Tensor, cost: Cost, scale: float, steps: int, condition: Condition,
          lam: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. (5): ``steps`` accelerated projected-gradient steps on J (FISTA with backtracking and
    adaptive restart; Beck & Teboulle 2009, O'Donoghue & Candès 2015); ``condition`` (inpainting,
    and the constraint projection when there is one) is applied after every step, so the
    inpainted entries stay fixed. Returns ``(x̂0, λ)``.

    Per sample: extrapolate ``y = x + ((t−1)/t⁺)(x − x_prev)``, take ``p = condition(y − λ∇J(y))``
    with λ halved (at most `MAX_HALVINGS` times) until the quadratic upper model holds,
    ``J(p) ≤ J(y) + ⟨∇J(y), p − y⟩ + ‖p − y‖²/(2λ)``; if ``J(p) > J(x)`` keep x and drop the
    momentum (restart). Each step starts at ``λ = min(scale, 4 λ_prev)`` (``λ_prev`` the
    sample's last step, `lam`; ``scale`` when None), so λ follows the cost's curvature, which
    differs by orders of magnitude between systems (pendulum, dt = 0.01: about 2^-14 of
    λ = 1), without forty evaluations at every step. J never increases. With the constraint
    projection and 128 final steps the linear oscillator's plans reach the minimum energy,
    J/J* = 1.0000 (`python -m comparisons linear-check --system oscillator`)."""
    x = x0_hat.detach()
    lam = torch.full((x.shape[0],), float(scale), device=x.device, dtype=x.dtype) if lam is None else lam
    shape = (-1, *[1] * (x.dim() - 1))
    with torch.no_grad():
        J_x = cost(x)
    x_prev, t = x, torch.ones_like(lam)
    for _ in range(steps):
        t_next = (1 + torch.sqrt(1 + 4 * t * t)) / 2
        y = condition(x + ((t - 1) / t_next).view(shape) * (x - x_prev))  # Nesterov extrapolation
        with torch.enable_grad():
            yi = y.detach().requires_grad_(True)
            J = cost(yi)
            g = torch.autograd.grad(J.sum(), yi)[0]
        y, J = y.detach(), J.detach()
        lam = torch.clamp(4 * lam, max=float(scale))
        with torch.no_grad():
            for _ in range(MAX_HALVINGS + 1):
                trial = condition(y - lam.view(shape) * g)
                J_trial = cost(trial)
                d = (trial - y).flatten(1)
                bound = J + (g.flatten(1) * d).sum(1) + (d * d).sum(1) / (2 * lam)  # quadratic upper model
                worse = ~(J_trial <= bound)
                if not worse.any():
                    break
                lam = torch.where(worse, lam / 2, lam)
            new = torch.where(worse.view(shape), y, trial)
            J_new = torch.where(worse, J, J_trial)
            restart = ~(J_new <= J_x)  # adaptive restart: no decrease against x, drop the momentum
            new = torch.where(restart.view(shape), x, new)
            J_new = torch.where(restart, J_x, J_new)
            x_prev, x, J_x = x, new, J_new
            t = torch.where(restart, torch.ones_like(t), t_next)
    return x, lam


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
    project: Condition | None = None,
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

    project : x -> x, or None
        Applied to every clean estimate x̂0 after inpainting and after each guidance step
        (`sedc.consistency`: the nearest plan that satisfies the learned transition
        constraints); it must keep the inpainted entries. None: no projection.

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
    clean = condition if project is None else (lambda z: project(condition(z)))
    lam = None  # per-sample guidance step, carried from step to step (see `guide`)
    for k in tqdm(reversed(range(top)), total=top, desc="sampling", disable=not progress, leave=False):
        kk = torch.full((shape[0],), k, dtype=torch.long, device=device)
        with torch.no_grad():
            x0_hat = clean(denoise(x, kk))  # network's clean trajectory, inpainted (and projected)
        if guided:
            n = guidance_steps if k > 0 or final_guidance_steps is None else final_guidance_steps
            x0_hat, lam = guide(x0_hat, cost, guidance_scale, n, clean, lam)  # eq. (5)
        mean, variance = schedule.posterior(x0_hat, x, k)  # eqs. (3), (4)
        noise = torch.randn(shape, generator=generator, device=device) if k > 0 else torch.zeros_like(x)
        x = condition(mean + math.sqrt(variance) * noise)  # eq. (6), then inpainting
    return x.detach()
