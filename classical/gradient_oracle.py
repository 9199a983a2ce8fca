"""A true-model open-loop reference by gradient through the simulator (single shooting, L-BFGS)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from dynamics import ControlSystem, Plan, Trajectories
from dynamics.metrics import energy, target_loss

from ._common import as_numpy, check_system, prepare_controls


class GradientOracle:
    """Open-loop controls optimised through the true system's differentiable simulator.

    For each task ``(y0, yf)`` it minimises, over the controls ``u`` (T, M),

        L(u) = mean_i (observe(y_T(u))_i − yf_i)²  +  w · J(u) / J_ref,
        J(u) = Σ_t dt dx ‖u_t‖²,

    with ``y_T(u)`` the final state of ``system.simulate_observed(y0, u)`` in float64 torch
    (autograd through every solver step: single shooting), by `torch.optim.LBFGS` with a
    strong-Wolfe line search, from ``u_init`` (default zero). ``w = energy_weight`` (default
    0: the lowest target loss the true model reaches from the start, whatever the energy);
    ``J_ref`` is the training data's mean energy after `fit`, else 1. It is the reference of a
    system without a CasADi model (the jellyfish), where `NonlinearMPC`'s oracle cannot run:
    a local optimum from one start, run for at most ``iterations`` L-BFGS iterations (each a
    few simulations and their backward passes), so ``info`` reports how far it went.

    Parameters
    ----------
    system : dynamics.ControlSystem
        Any system whose ``simulate_observed`` accepts torch tensors (every card).
    energy_weight : float
        ``w`` above, ≥ 0.
    iterations : int
        Most L-BFGS iterations per task (``max_iter``); ``max_eval`` is 1.25 times that.
    history : int
        L-BFGS memory.
    tolerance : float
        Stop when the gradient's largest component falls below it (``tolerance_grad``).

    ``Plan.info``: ``status`` per task (``"ok"``; ``"failed: …"`` where the last objective was
    not finite); in every case the controls are the lowest-objective finite iterate seen, ``target_loss`` and ``energy`` per task (of
    the optimised controls, from the same simulator), ``objective`` (per task, the objective
    after each evaluation), ``evaluations`` per task, ``gradient_max`` (per task, the largest
    |∂L/∂u| at the last evaluation: how far from a stationary point it stopped), ``plan_seconds``. ``y_pred`` is the
    simulated observed trajectory.
    """

    def __init__(self, system: ControlSystem, energy_weight: float = 0.0, iterations: int = 50, history: int = 20,
                 tolerance: float = 1e-12) -> None:
        self.system = check_system(system, "GradientOracle")
        if not (isinstance(energy_weight, (int, float)) and np.isfinite(energy_weight) and energy_weight >= 0):
            raise ValueError(f"energy_weight must be a finite number >= 0; got {energy_weight!r}")
        for key, value in (("iterations", iterations), ("history", history)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{key} must be a positive int; got {value!r}")
        if not tolerance > 0:
            raise ValueError(f"tolerance must be positive; got {tolerance!r}")
        self.energy_weight, self.iterations, self.history, self.tolerance = float(energy_weight), int(iterations), int(history), float(tolerance)
        self.reference_energy = 1.0

    def fit(self, data: Trajectories) -> "GradientOracle":
        """Take ``J_ref``, the mean energy of the training controls (the only use of the data)."""
        if not isinstance(data, Trajectories):
            raise ValueError(f"fit needs dynamics.Trajectories; got {type(data).__name__}")
        J = float(np.mean(energy(np.asarray(data.u, dtype=np.float64), self.system.dt, self.system.dx)))
        self.reference_energy = J if J > 0 else 1.0
        return self

    def _objective(self, y0: torch.Tensor, yf: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        s = self.system
        yT = s.simulate_observed(y0, u)[:, -1]
        loss = ((yT - yf) ** 2).mean()
        if self.energy_weight:
            loss = loss + self.energy_weight * energy(u, s.dt, s.dx).sum() / self.reference_energy
        return loss

    def _solve(self, y0: torch.Tensor, yf: torch.Tensor, u0: np.ndarray) -> tuple[np.ndarray, list[float], str, float]:
        """One task: the best finite controls (T, M) seen, the objective at every evaluation,
        the status, and the largest gradient component at the last evaluation."""
        u = torch.tensor(u0, dtype=torch.float64, requires_grad=True)
        opt = torch.optim.LBFGS([u], lr=1.0, max_iter=self.iterations, max_eval=int(1.25 * self.iterations),
                                tolerance_grad=self.tolerance, tolerance_change=0.0, history_size=self.history,
                                line_search_fn="strong_wolfe")
        seen: list[float] = []
        best = [np.inf, u.detach().clone()]
        last_grad = [np.nan]

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = self._objective(y0, yf, u)
            value = float(loss.detach())
            seen.append(value)
            if np.isfinite(value) and value < best[0]:
                best[:] = [value, u.detach().clone()]
            loss.backward()
            last_grad[0] = float(u.grad.abs().max()) if u.grad is not None else np.nan
            return loss

        try:
            opt.step(closure)
            status = "ok" if np.isfinite(seen[-1]) else "failed: the objective became non-finite"
        except RuntimeError as exc:  # a solver error inside the line search
            status = f"failed: {exc}"
        return best[1][0].numpy(), seen, status, last_grad[0]

    def plan(self, y0: Any, yf: Any, u_init: Any = None) -> Plan:
        """Optimised controls ``(B, T, M)`` for starts ``y0`` (B, N) and targets ``yf``
        (B, observation_dim), one task at a time (see the class docstring)."""
        s = self.system
        x0 = as_numpy(s.check_states(y0, "y0"))
        target = as_numpy(s.check_observations(yf, "yf"))
        if target.shape[0] != x0.shape[0]:
            raise ValueError(f"yf has batch size {target.shape[0]} but y0 has batch size {x0.shape[0]}")
        B = x0.shape[0]
        u0 = np.zeros((B, s.horizon, s.control_dim)) if u_init is None else prepare_controls(s, u_init, B)
        start = time.perf_counter()
        controls, status, curves, evaluations, gradients = np.empty_like(u0), [], [], [], []
        for b in range(B):
            best, seen, state, grad = self._solve(torch.as_tensor(x0[b:b + 1]), torch.as_tensor(target[b:b + 1]), u0[b:b + 1])
            controls[b] = best
            status.append(state)
            curves.append(seen)
            evaluations.append(len(seen))
            gradients.append(grad)
        seconds = time.perf_counter() - start
        y = np.asarray(s.simulate_observed(x0, controls))
        info = {"status": status, "target_loss": target_loss(y[:, -1], target), "energy": energy(controls, s.dt, s.dx),
                "objective": curves, "evaluations": evaluations, "gradient_max": gradients, "plan_seconds": seconds}
        return Plan(u=controls, y_pred=y, info=info)
