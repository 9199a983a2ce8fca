"""The two shared metrics (DESIGN section 2), used by every controller and report.

* Target loss of a task: ``mean_i (y_T[i] - yf[i])**2`` (MSE over the N state components, or
  over the observation's where a system observes less than its state), with ``y_T`` from
  re-simulating the applied controls in the true system.
* Energy: ``J = sum_t dt * ||u_t||**2``; for a PDE field ``||u_t||**2 = sum_x dx * u_t(x)**2``.

Both accept NumPy arrays or torch tensors and return the same kind (differentiable in torch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .base import as_array

if TYPE_CHECKING:
    from .base import ControlSystem

Array = Any


def target_loss(y_T: Array, yf: Array) -> Array:
    """Per-task target loss ``mean_i (y_T[i] - yf[i])**2``: (B, N), (B, N) -> (B,)."""
    y_T, yf = as_array(y_T, "y_T"), as_array(yf, "yf")
    if tuple(y_T.shape) != tuple(yf.shape) or len(y_T.shape) != 2:
        raise ValueError(f"target_loss needs y_T and yf of equal shape (B, N); got {tuple(y_T.shape)} and {tuple(yf.shape)}")
    return ((y_T - yf) ** 2).mean(-1) if isinstance(y_T, torch.Tensor) else np.mean((np.asarray(y_T) - np.asarray(yf)) ** 2, axis=-1)


def energy(u: Array, dt: float, dx: float = 1.0) -> Array:
    """Per-task energy ``J = sum_t dt * dx * sum_i u[t, i]**2``: (B, T, M) -> (B,).

    ``dx`` is the spatial quadrature weight for a PDE control field (1 for ODEs).
    """
    u = as_array(u, "u")
    if len(u.shape) != 3:
        raise ValueError(f"energy needs u of shape (B, T, M); got {tuple(u.shape)}")
    if isinstance(u, torch.Tensor):
        return dt * dx * (u**2).sum(dim=(1, 2))
    return dt * dx * np.sum(np.asarray(u) ** 2, axis=(1, 2))


def evaluate(system: "ControlSystem", y0: Array, yf: Array, u: Array) -> dict[str, np.ndarray]:
    """Re-simulate ``u`` from ``y0`` in ``system`` and score it against ``yf``.

    Returns a dict of NumPy arrays: ``y`` (B, T+1, N), ``target_loss`` (B,), ``energy`` (B,).
    For a system that observes less than its state (`ControlSystem.observe`), ``yf`` and ``y``
    are observations (B, T+1, observation_dim) and the target loss compares ``observe(y_T)``.
    """
    y0, yf, u = (np.asarray(torch.as_tensor(a).detach().cpu()) if isinstance(a, torch.Tensor) else np.asarray(a, dtype=np.float64) for a in (y0, yf, u))
    system.check_observations(yf, "yf")
    y = system.simulate_observed(y0, u)
    return {"y": y, "target_loss": target_loss(y[:, -1], yf), "energy": energy(u, system.dt, system.dx)}
