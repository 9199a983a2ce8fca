"""Energy guidance of the reverse diffusion process, in the two forms `sedc.diffusion.p_sample_loop`
runs (`SEDCConfig.guidance`).

* ``"paper"``, the seed paper's guided mean (Algorithm 1): after the posterior mean of eq. (3) of
  `sedc.diffusion`,

      μ ← μ − λ Σ_k ∇_{x^k} J(f_φ(x̂0(x^k))),

  the gradient taken through the denoiser, Σ_k the posterior variance (eq. 4; Σ_0 = 0, so the
  last step is unguided). `mean_shift` computes it.
* ``"x0-fista"``, the toolkit's: the clean estimate x̂0 takes accelerated gradient steps on J
  before it enters eq. (3), `AcceleratedDescent`. In the mean this reads μ ← μ − λ c_k ∇_{x̂0} J
  with c_k = √ᾱ_{k−1} β_k / (1 − ᾱ_k) the x̂0 coefficient of eq. (3) (c_0 = 1, so the last step is
  guided too). Why this form: the denoiser's Jacobian ∂x̂0/∂x^k is small for a denoiser that
  leans on its condition (DMD), and Σ_0 = 0 leaves the final prediction unguided; the x̂0 form
  reaches the minimum-energy direction in a few steps and stays stable through its line search.
  The last step may take more steps (``final_steps``): no later denoising step pulls its result
  back towards the data, and steepest descent on an energy summed along the horizon converges
  slowly in its smooth (low-frequency) directions.

J is the energy of the controls the plan implies (`sedc.execution.energy_cost`): for
``"x0-fista"`` divided by the training data's mean energy (dimensionless, so one λ means the same
on every system); for ``"paper"`` the paper's own scale, Σ_t Σ_i u_t[i]² in physical units.
"""

from __future__ import annotations

from typing import Callable

import torch

Cost = Callable[[torch.Tensor], torch.Tensor]
Condition = Callable[[torch.Tensor], torch.Tensor]

#: Most halvings of the step per descent step (2^-40 ≈ 1e-12 of the starting step).
MAX_HALVINGS = 40


def mean_shift(x_k: torch.Tensor, clean_estimate: Callable[[torch.Tensor], torch.Tensor], cost: Cost,
               scale: float, variance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's guidance term: ``(x̂0, δ)`` with x̂0 = clean_estimate(x^k) (no gradient) and
    ``δ = −λ Σ_k ∇_{x^k} J(x̂0(x^k))``, which the caller adds to the posterior mean; ``x^k (B, L, D)``.
    With ``λ Σ_k = 0`` (the last step) δ is zero and no gradient is taken."""
    if scale * variance == 0.0:
        with torch.no_grad():
            x0 = clean_estimate(x_k)
        return x0, torch.zeros_like(x_k)
    with torch.enable_grad():
        xk = x_k.detach().requires_grad_(True)
        x0 = clean_estimate(xk)
        g = torch.autograd.grad(cost(x0).sum(), xk)[0]
    return x0.detach(), -(scale * variance) * g


class AcceleratedDescent:
    """Projected accelerated gradient descent on J, the ``"x0-fista"`` guidance: FISTA with
    backtracking and adaptive restart (Beck & Teboulle 2009; O'Donoghue & Candès 2015), one step
    size per sample, carried from one diffusion step to the next.

    Per sample and step: extrapolate ``y = x + ((t−1)/t⁺)(x − x_prev)``, take
    ``p = condition(y − λ∇J(y))`` with λ halved (at most `MAX_HALVINGS` times) until the
    quadratic upper model holds, ``J(p) ≤ J(y) + ⟨∇J(y), p − y⟩ + ‖p − y‖²/(2λ)``; if
    ``J(p) > J(x)`` keep x and drop the momentum (restart). Each step starts at
    ``λ = min(scale, 4 λ_prev)``, so λ follows the cost's curvature, which differs by orders of
    magnitude between systems (pendulum, dt = 0.01: about 2^-14 of λ = 1), without forty
    evaluations at every step. ``condition`` (inpainting, and the constraint projection when
    there is one) is applied after every step, so the inpainted entries stay fixed; J never
    increases.

    Parameters
    ----------
    cost : x̂0 (B, L, D) -> (B,)
        The guidance cost J (differentiable).
    scale : float
        The largest step λ (the guidance scale).
    condition : x -> x
        Applied to every iterate.
    """

    def __init__(self, cost: Cost, scale: float, condition: Condition) -> None:
        self.cost, self.scale, self.condition = cost, float(scale), condition
        self.step_size: torch.Tensor | None = None  # λ per sample, carried between calls

    def minimize(self, x0_hat: torch.Tensor, steps: int) -> torch.Tensor:
        """``steps`` descent steps from ``x0_hat (B, L, D)``; returns the last iterate."""
        cost, condition = self.cost, self.condition
        x = x0_hat.detach()
        lam = self.step_size
        if lam is None or lam.shape[0] != x.shape[0]:
            lam = torch.full((x.shape[0],), self.scale, device=x.device, dtype=x.dtype)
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
            lam = torch.clamp(4 * lam, max=self.scale)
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
        self.step_size = lam
        return x
