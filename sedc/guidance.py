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
  slowly in its smooth (low-frequency) directions. `LimitedMemoryBFGS` takes those final steps
  in the toolkit's presets (``guidance_final_method="lbfgs"``): its curvature pairs capture the
  smooth directions, and it reaches the minimum of J over the feasible set in a fraction of the
  evaluations. With ``guidance_final_only`` the steps k > 0 run unguided and only the final
  steps minimise J, from the unguided sample: where J has one minimum over the feasible set
  (a linear system; nearly so where the inverse model is nearly linear), guiding earlier steps
  changes only the starting point of that minimisation, not its result, and costs most of the
  planning time.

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
#: Curvature pairs (s, y) each sample keeps in `LimitedMemoryBFGS`.
LBFGS_HISTORY = 30
#: `LimitedMemoryBFGS` stops a sample once an iteration lowers J by at most this many units of
#: J's floating-point rounding (relative machine epsilon), or its line search fails.
ROUNDING = 4
#: Armijo constant of `LimitedMemoryBFGS`'s line search: accept J(x + t d) ≤ J(x) + c₁ t ⟨∇J, d⟩.
ARMIJO = 1e-4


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


def value_and_grad(cost: Cost, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J(x), ∇J(x))`` of a per-sample cost at ``x (B, L, D)``: ``(B,)`` detached and ``(B, L, D)``."""
    with torch.enable_grad():
        xi = x.detach().requires_grad_(True)
        J = cost(xi)
        g = torch.autograd.grad(J.sum(), xi)[0]
    return J.detach(), g


class AcceleratedDescent:
    """Projected accelerated gradient descent on J, the ``"x0-fista"`` guidance: FISTA with
    backtracking and adaptive restart (Beck & Teboulle 2009; O'Donoghue & Candès 2015), one step
    size per sample, carried from one diffusion step to the next.

    Per sample and step: extrapolate ``y = x + ((t−1)/t⁺)(x − x_prev)``, take
    ``p = condition(y − λ∇J(y))`` with λ halved (at most `MAX_HALVINGS` times) until the
    quadratic upper model holds, ``J(p) ≤ J(y) + ⟨∇J(y), p − y⟩ + ‖p − y‖²/(2λ)``; if
    ``J(p) > J(x)`` keep x and drop the momentum (restart). Each step starts at
    ``λ = min(scale, 4 λ_prev)``, so λ follows the cost's curvature, which differs by orders of
    magnitude between systems, without forty
    evaluations at every step. After the first trial, J is evaluated again only on the samples
    whose trial failed: J must be per sample (J(x)[b] depends on x[b] alone), as the energy of a
    plan's controls is, so a sample needing many halvings does not make the whole batch pay. ``condition`` (inpainting, and the constraint projection when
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
            J, g = value_and_grad(cost, y)
            y = y.detach()
            lam = torch.clamp(4 * lam, max=self.scale)
            with torch.no_grad():
                trial = condition(y - lam.view(shape) * g)
                J_trial = cost(trial)
                worse = ~(J_trial <= self._bound(J, g, trial, y, lam))
                for _ in range(MAX_HALVINGS):
                    if not worse.any():
                        break
                    lam = torch.where(worse, lam / 2, lam)
                    rows = worse.nonzero().squeeze(1)  # only the samples that failed are tried again
                    trial = torch.where(worse.view(shape), condition(y - lam.view(shape) * g), trial)
                    J_trial[rows] = cost(trial[rows])
                    worse[rows] = ~(J_trial[rows] <= self._bound(J[rows], g[rows], trial[rows], y[rows], lam[rows]))
                else:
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

    @staticmethod
    def _bound(J: torch.Tensor, g: torch.Tensor, trial: torch.Tensor, y: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
        """The quadratic upper model ``J(y) + ⟨∇J(y), p − y⟩ + ‖p − y‖²/(2λ)`` at ``p = trial``, per sample."""
        d = (trial - y).flatten(1)
        return J + (g.flatten(1) * d).sum(1) + (d * d).sum(1) / (2 * lam)


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-sample inner product of two ``(B, …)`` tensors: ``(B,)``."""
    return (a * b).flatten(1).sum(1)


class LimitedMemoryBFGS:
    """Per-sample L-BFGS on J over the affine set that ``condition`` projects onto: the final
    guidance steps with ``guidance_final_method="lbfgs"``.

    ``condition`` (inpainting, then the constraint projection when there is one) is the
    orthogonal projection onto an affine set; its linear part ``P(v) = condition(v) −
    condition(0)`` projects onto the set's directions. Each iteration takes the two-loop
    recursion's direction (Nocedal & Wright 2006, Algorithm 7.4) on projected gradients
    ``P ∇J``,

        d = −P H ∇J,   H from the last `LBFGS_HISTORY` pairs s = x⁺ − x, y = P∇J(x⁺) − P∇J(x),
        H₀ = (sᵀy / yᵀy) I  (first iteration: min(scale, 1/‖∇J‖₁) I),

    and a backtracking (Armijo, c₁ = `ARMIJO`) line search from t = 1, halving t at most
    `MAX_HALVINGS` times; a sample whose search fails keeps its iterate. A sample stops once an
    iteration lowers J by at most `ROUNDING` units of its rounding, ``4 ε |J|`` (ε the machine
    epsilon of its dtype), or its search fails: further steps cost evaluations and move nothing
    J can resolve. A pair with
    ``sᵀy ≤ 10⁻¹⁰ ‖s‖‖y‖`` is not stored. Everything is per sample (its own memory, step and
    line search), so a task's plan does not depend on the tasks sampled beside it;
    `torch.optim.LBFGS` would share one line search and one memory across the batch. J must be
    per sample (J(x)[b] depends on x[b] alone). The iterates stay in the set and J never
    increases. Steepest descent (`AcceleratedDescent`) converges slowly in the smooth directions
    of an energy summed along a long horizon; the curvature pairs capture them.

    Parameters
    ----------
    cost : x̂0 (B, L, D) -> (B,)
        The guidance cost J (differentiable).
    scale : float
        Largest first step (the guidance scale λ).
    condition : x -> x
        The affine projection every iterate satisfies.
    """

    def __init__(self, cost: Cost, scale: float, condition: Condition) -> None:
        self.cost, self.scale, self.condition = cost, float(scale), condition

    def minimize(self, x0_hat: torch.Tensor, steps: int) -> torch.Tensor:
        """``steps`` L-BFGS iterations from ``condition(x0_hat) (B, L, D)``; returns the last iterate."""
        cost, clean = self.cost, self.condition
        x = clean(x0_hat.detach())
        shape = (-1, *[1] * (x.dim() - 1))
        origin = clean(torch.zeros_like(x))
        P = lambda v: clean(v) - origin  # noqa: E731  the set's directions
        f, g = value_and_grad(self.cost, x)
        g = P(g)
        gamma = torch.clamp(1.0 / g.abs().flatten(1).sum(1).clamp(min=1e-30), max=self.scale)
        memory: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        done = torch.zeros_like(f, dtype=torch.bool)
        with torch.no_grad():
            for _ in range(steps):
                if done.all():
                    break
                q, alphas = g.clone(), []
                for s, y, rho in reversed(memory):
                    a = rho * _dot(s, q)
                    alphas.append(a)
                    q = q - a.view(shape) * y
                r = gamma.view(shape) * q
                for (s, y, rho), a in zip(memory, reversed(alphas)):
                    r = r + (a - rho * _dot(y, r)).view(shape) * s
                d = -P(r)
                slope = _dot(g, d)
                uphill = ~(slope < 0)  # not a descent direction (numerical breakdown): steepest descent
                d = torch.where(uphill.view(shape), -gamma.view(shape) * g, d)
                slope = torch.where(uphill, _dot(g, d), slope)
                t = torch.ones_like(f)
                trial = clean(x + d)
                f_t, g_t = value_and_grad(self.cost, trial)
                worse = ~(f_t <= f + ARMIJO * t * slope) & ~done
                halved = torch.zeros_like(worse)
                for _ in range(MAX_HALVINGS):
                    if not worse.any():
                        break
                    t = torch.where(worse, t / 2, t)
                    halved |= worse
                    rows = worse.nonzero().squeeze(1)
                    trial = torch.where(worse.view(shape), clean(x + t.view(shape) * d), trial)
                    f_t[rows] = cost(trial[rows])
                    worse[rows] = ~(f_t[rows] <= f[rows] + ARMIJO * t[rows] * slope[rows])
                redo = (halved & ~worse).nonzero().squeeze(1)
                if redo.numel():
                    g_t[redo] = value_and_grad(self.cost, trial[redo])[1]
                keep = (worse | done).view(shape)
                x_new = torch.where(keep, x, trial)
                f_new = torch.where(worse | done, f, f_t)
                done |= f - f_new <= ROUNDING * torch.finfo(f.dtype).eps * f.abs()  # converged to J's rounding
                g_new = torch.where(keep, g, P(g_t))
                s, y = x_new - x, g_new - g
                sy = _dot(s, y)
                valid = sy > 1e-10 * torch.sqrt(_dot(s, s) * _dot(y, y))
                rho = torch.where(valid, 1.0 / torch.where(valid, sy, torch.ones_like(sy)), torch.zeros_like(sy))
                zero = ~valid.view(shape)
                memory.append((s.masked_fill(zero, 0.0), y.masked_fill(zero, 0.0), rho))
                if len(memory) > LBFGS_HISTORY:
                    memory.pop(0)
                gamma = torch.where(valid, sy / _dot(y, y).clamp(min=1e-30), gamma)
                x, f, g = x_new, f_new, g_new
        return x
