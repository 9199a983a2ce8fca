"""Executing a plan: input checks, the guidance cost, and the closed loop in a plant.

Shared by `sedc.SEDC` (open- and closed-loop execution) and `sedc.RDM` (step-by-step execution
with replanning), so that both check tasks, cost plans and treat a diverging plant the same way.

Closed loop (DESIGN section 5): at each step the controller measures the plant's state
``y_t``, applies ``u_t`` and the plant advances, ``y_{t+1} = plant.step(y_t, u_t, t)`` (a
`dynamics.Plant`: the model's system, or a perturbed copy with noise, mismatch or an impulse,
indexed by task and step). A task whose
control or next state is non-finite gets a status sentence; its state is frozen at the last
finite value and its later controls are 0 (the control that made it diverge is kept, so a
re-simulation of the applied controls diverges as the plant did).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch

import dynamics
from dynamics.metrics import energy

#: Largest |standardized| start or target a model is asked to reach: beyond it the float32
#: networks are far outside anything they were trained on and the task is refused (status).
MAX_STANDARDIZED = 1e3


def to_numpy(x: Any, name: str) -> np.ndarray:
    """``x`` (array, tensor or nested list of numbers) as a float64 array; ValueError otherwise."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array; got {type(x).__name__}") from exc


def check_tasks(system: dynamics.ControlSystem, y0: Any, yf: Any) -> tuple[np.ndarray, np.ndarray]:
    """Start states ``(B, N)`` and targets ``(B, observation_dim)`` (the state itself unless the
    system observes less, `dynamics.ControlSystem.observe`), finite and of one batch size, as
    float64 arrays."""
    y0 = system.check_states(to_numpy(y0, "y0"), "y0")
    yf = system.check_observations(to_numpy(yf, "yf"), "yf")
    if yf.shape[0] != y0.shape[0]:
        raise ValueError(f"yf has batch size {yf.shape[0]} but y0 has batch size {y0.shape[0]}")
    return y0, yf


def out_of_range(y0n: np.ndarray, yfn: np.ndarray) -> np.ndarray:
    """``(B,)`` mask of tasks whose standardized start or target exceeds `MAX_STANDARDIZED`."""
    return (np.abs(y0n).max(axis=1) > MAX_STANDARDIZED) | (np.abs(yfn).max(axis=1) > MAX_STANDARDIZED)


def energy_cost(controls: Callable[[torch.Tensor], torch.Tensor], system: dynamics.ControlSystem,
                data_energy: float, form: str = "x0-fista") -> Callable[[torch.Tensor], torch.Tensor]:
    """The guidance cost of a plan ``x (B, T+1, D)``.

    ``form="x0-fista"`` (the toolkit's): ``J(controls(x)) / J_data``, J the energy
    Σ_t dt dx ‖u_t‖² (`dynamics.metrics.energy`) and J_data the training data's mean, so that
    one guidance scale means the same on every system. ``form="paper"``: the seed paper's
    energy as its reported figures show it, Σ_t Σ_i u_t[i]² in physical control units, without
    the dt and dx quadrature weights and unnormalised, so that its λ ∈ {0.1, 0.01, 0.001} acts
    on the scale it was chosen for."""
    if form == "paper":
        def cost(x: torch.Tensor) -> torch.Tensor:
            u = controls(x)
            return (u * u).flatten(1).sum(1)

        return cost

    def cost(x: torch.Tensor) -> torch.Tensor:
        return energy(controls(x), system.dt, system.dx) / data_energy

    return cost


class ClosedLoop:
    """Step-by-step execution of B tasks in ``plant`` (see the module docstring).

    Parameters
    ----------
    plant : dynamics.Plant | dynamics.ControlSystem
        Row ``b`` of the batch is task ``b`` of the plant (its noise and impulse).
    y0 : (B, N) array
        Measured start states.
    """

    def __init__(self, plant: dynamics.Plant | dynamics.ControlSystem, y0: np.ndarray) -> None:
        self.plant = plant if isinstance(plant, dynamics.Plant) else dynamics.Plant(plant)
        self.y = np.array(y0, dtype=np.float64)
        self.states, self.controls = [self.y.copy()], []
        self.status = ["ok"] * len(y0)
        self.live = np.ones(len(y0), dtype=bool)

    def apply(self, u_t: np.ndarray, t: int) -> np.ndarray:
        """Apply ``u_t (B, M)`` at step ``t``; returns the measured ``y_{t+1} (B, N)``."""
        u_t = np.array(u_t, dtype=np.float64)
        for b in np.flatnonzero(self.live & ~np.isfinite(u_t).all(axis=1)):
            self.status[b], self.live[b] = f"failed: the inverse model gave a non-finite control at step {t}", False
            u_t[b] = 0.0
        u_t[~self.live & ~np.isfinite(u_t).all(axis=1)] = 0.0
        y_new = self.y.copy()
        moving = self.live.copy()
        if moving.any():
            with np.errstate(all="ignore"):
                y_new[moving] = self.plant.step(self.y[moving], u_t[moving], t, np.flatnonzero(moving))
        for b in np.flatnonzero(moving & ~np.isfinite(y_new).all(axis=1)):
            self.status[b], self.live[b] = f"diverged: the plant state became non-finite at step {t + 1}", False
            y_new[b] = self.y[b]  # frozen at its last finite state
        u_t[~moving] = 0.0  # a task that stopped earlier gets no further control
        self.y = y_new
        self.states.append(y_new.copy())
        self.controls.append(u_t)
        return y_new

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """``(u (B, T, M), y (B, T+1, N))``: the applied controls and the measured states."""
        return np.stack(self.controls, axis=1), np.stack(self.states, axis=1)
