"""DDPM with x0-prediction (Ho et al. 2020), and the sampling loop with injected pieces.

Equations (k = 1..K in the paper, 0..K-1 as array indices here):

* (1) schedule: cosine ᾱ(s) = cos²(((s/K) + 0.008)/1.008 · π/2) / ᾱ(0) (Nichol & Dhariwal),
  β_k = 1 − ᾱ_k/ᾱ_{k−1} clipped to ≤ 0.999, α_k = 1 − β_k.
* (2) forward process, `Schedule.q_sample`: x^k = √ᾱ_k x0 + √(1 − ᾱ_k) ε, ε ~ N(0, I).
* (3) posterior mean, `Schedule.posterior`:
  μ = (√ᾱ_{k−1} β_k / (1 − ᾱ_k)) x̂0 + (√α_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k)) x^k.
* (4) posterior variance: Σ_k = β_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k).
* (5) guidance (`sedc.guidance`), one of two forms: ``"paper"``, the published mean shift
  μ ← μ − λ Σ_k ∇_{x^k} J(x̂0(x^k)) after eq. (3); or ``"x0-fista"``, accelerated gradient steps
  on J applied to the clean estimate x̂0 before eq. (3) (more of them at the last step k = 0
  with ``final_guidance_steps``).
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

from .guidance import AcceleratedDescent, LimitedMemoryBFGS, mean_shift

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
    steps: torch.Tensor | None = None
    """The denoiser's step index of each entry (a `respaced` schedule); None: entry k is step k."""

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

    def respaced(self, count: int) -> "Schedule":
        """The schedule on ``count`` of the K steps, evenly spaced and keeping the first and the
        last, k_i = round(i (K − 1) / (count − 1)) (Nichol & Dhariwal 2021's respacing): the same
        ᾱ at the kept steps, ᾱ'_i = ᾱ_{k_i}, and the betas that chain them,
        β'_i = 1 − ᾱ'_i / ᾱ'_{i−1} (ᾱ'_{−1} = 1); ``steps`` holds k_i for the denoiser. A
        DDPM trained on all K steps samples on the kept ones (eqs. (3), (4) and (6) with the
        primed quantities) in count/K of the denoiser calls. ``count`` ≥ K: this schedule."""
        K = self.K
        if isinstance(count, bool) or not isinstance(count, int) or count < 2:
            raise ValueError(f"respaced needs an int count >= 2; got {count!r}")
        if count >= K:
            return self
        idx = torch.unique(torch.round(torch.linspace(0, K - 1, count, dtype=torch.float64)).long())
        ac = self.alphas_cumprod.double().cpu()[idx]
        prev = torch.cat([torch.ones(1, dtype=torch.float64), ac[:-1]])
        betas = 1 - ac / prev
        dev = self.betas.device
        cast = lambda t: t.to(device=dev, dtype=torch.float32)  # noqa: E731
        return Schedule(cast(betas), cast(1 - betas), cast(ac), cast(prev), idx.to(dev))

    def network_step(self, k: int) -> int:
        """The denoiser's step index of entry ``k``."""
        return k if self.steps is None else int(self.steps[k])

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
        return mean, self.posterior_variance(k)

    def posterior_variance(self, k: int) -> float:
        """Σ_k = β_k (1 − ᾱ_{k−1}) / (1 − ᾱ_k), eq. (4) (Σ_0 = 0)."""
        return float(self.betas[k] * (1 - self.alphas_cumprod_prev[k]) / (1 - self.alphas_cumprod[k]))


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
    guidance: str = "x0-fista",
    device: str | torch.device = "cpu",
    progress: bool = False,
    init: torch.Tensor | None = None,
    start_step: int | None = None,
    project: Condition | None = None,
    final_method: str = "fista",
    final_only: bool = False,
) -> torch.Tensor:
    """Reverse process from x^K ~ N(0, I) to x^0, with inpainting and energy guidance.

    Parameters
    ----------
    denoise : (x^k (B, L, D), k (B,)) -> x̂0 (B, L, D)
        The x0-predicting network, already bound to its condition.
    schedule : Schedule
        The steps to run; a `Schedule.respaced` one runs its kept steps, the denoiser seeing
        their original indices.
    shape : (B, L, D)
    generator : torch.Generator
        Source of every noise draw (same generator state, same samples).
    condition : x -> x
        Inpainting: writes the known entries (start and target states) into a trajectory.
    cost : x̂0 -> (B,) or None
        Guidance cost J (differentiable).
    guidance_scale : float
        λ in eq. (5); 0 switches guidance off.
    guidance_steps : int
        ``"x0-fista"``: descent steps of eq. (5) per diffusion step.
    final_guidance_steps : int or None
        ``"x0-fista"``: descent steps at the last step k = 0; None: ``guidance_steps``.
    guidance : "paper" | "x0-fista"
        The form of eq. (5) (`sedc.guidance`).
    device : str or torch.device
        Where the noise is drawn and the process runs.
    progress : bool
        A tqdm bar over the diffusion steps.
    init, start_step : (B, L, D) tensor and int, or both None
        Partial reverse process (SDEdit-style, RDM's "replan with future context"): start from
        x^s = q_sample(init, s, z), eq. (2), with z drawn from ``generator``, and run the steps
        k = s, …, 0 only. None: the full process from x^K ~ N(0, I), x^K the generator's first draw.

    project : x -> x, or None
        Applied to every clean estimate x̂0 after inpainting and after each guidance step
        (`sedc.consistency`: the nearest plan that satisfies the learned transition
        constraints); it must keep the inpainted entries. None: no projection.
    final_method : "fista" | "lbfgs"
        How the ``final_guidance_steps`` at k = 0 descend (``"x0-fista"`` only): the
        accelerated steps of the other diffusion steps (`sedc.guidance.AcceleratedDescent`) or
        L-BFGS on the same objective (`sedc.guidance.LimitedMemoryBFGS`).
    final_only : bool
        With ``final_guidance_steps``: guide at k = 0 only, no descent steps at k > 0.

    Returns
    -------
    x^0 : (B, L, D), with the conditioned entries inpainted exactly.
    """
    guided = cost is not None and guidance_scale > 0
    if guidance not in ("paper", "x0-fista"):
        raise ValueError(f"guidance must be 'paper' or 'x0-fista'; got {guidance!r}")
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
    if final_method not in ("fista", "lbfgs"):
        raise ValueError(f"final_method must be 'fista' or 'lbfgs'; got {final_method!r}")
    descent = AcceleratedDescent(cost, guidance_scale, clean) if guided and guidance == "x0-fista" else None
    final = final_guidance_steps is not None and descent is not None
    if final and final_method == "lbfgs":
        final_descent: AcceleratedDescent | LimitedMemoryBFGS | None = LimitedMemoryBFGS(cost, guidance_scale, clean)
    else:
        final_descent = descent
    for k in tqdm(reversed(range(top)), total=top, desc="sampling", disable=not progress, leave=False):
        kk = torch.full((shape[0],), schedule.network_step(k), dtype=torch.long, device=device)
        estimate = lambda z: clean(denoise(z, kk))  # noqa: E731  network's clean trajectory, inpainted (and projected)
        shift = None
        if guided and guidance == "paper":
            x0_hat, shift = mean_shift(x, estimate, cost, guidance_scale, schedule.posterior_variance(k))  # eq. (5)
        else:
            with torch.no_grad():
                x0_hat = estimate(x)
            if k == 0 and final:
                x0_hat = final_descent.minimize(x0_hat, final_guidance_steps)  # eq. (5), the final steps
            elif descent is not None and not (final and final_only):
                x0_hat = descent.minimize(x0_hat, guidance_steps)  # eq. (5)
        mean, variance = schedule.posterior(x0_hat, x, k)  # eqs. (3), (4)
        if shift is not None:
            mean = mean + shift
        noise = torch.randn(shape, generator=generator, device=device) if k > 0 else torch.zeros_like(x)
        x = condition(mean + math.sqrt(variance) * noise)  # eq. (6), then inpainting
    return x.detach()
