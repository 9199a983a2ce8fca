"""`pendulum`: the damped inverted pendulum, θ measured from upright."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import ControlSystem
from .linear import _check_timing


class Pendulum(ControlSystem):
    """Inverted pendulum with viscous damping, θ = 0 upright (unstable equilibrium):

        θ'' = (g / L) sin θ - (μ / L) θ' + u / (m L²)

    State (θ [rad], θ' [rad/s]); control u a torque [N m]. Defaults g = 9.81 m/s², L = 1 m,
    m = 1 kg, μ = 0.1 m/s (μ / L the damping rate in 1/s), T = 128 intervals of dt = 0.01 s, RK4 with 10 substeps.
    Data: ``θ0, θ'0 ~ U(-1, 1)``, ``u ~ U(-0.5, 0.5)`` per interval.
    """

    name = "pendulum"
    state_dim, control_dim = 2, 1
    angular = (0,)
    default_train_size = 90_000

    def __init__(self, g: float = 9.81, L: float = 1.0, m: float = 1.0, mu: float = 0.1, dt: float = 0.01, horizon: int = 128) -> None:
        _check_timing(dt, horizon, 10)
        if L <= 0 or m <= 0:
            raise ValueError(f"pendulum needs L > 0 and m > 0; got L={L!r}, m={m!r}")
        self.g, self.L, self.m, self.mu = float(g), float(L), float(m), float(mu)
        self.dt, self.horizon = float(dt), int(horizon)
        self.params = {"g": self.g, "L": self.L, "m": self.m, "mu": self.mu, "dt": self.dt, "horizon": self.horizon}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f(y, u) = (θ', (g/L) sin θ - (μ/L) θ' + u/(m L²))`` in (rad/s, rad/s²): (B, 2) from
        ``y = (θ, θ')`` (B, 2) and the torque ``u`` (B, 1) in N m."""
        th, om = y[:, 0:1], y[:, 1:2]
        acc = (self.g / self.L) * ns.sin(th) - (self.mu / self.L) * om + u[:, 0:1] / (self.m * self.L**2)
        return ns.cat([om, acc])

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, 2))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-0.5, 0.5, size=(n, self.horizon, 1))
