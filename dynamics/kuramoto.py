"""`kuramoto`: controlled Kuramoto oscillators on a ring."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import ControlSystem
from .linear import _check_timing


class Kuramoto(ControlSystem):
    """Kuramoto phases on a ring of ``n`` oscillators (indices mod n):

        dθ_i/dt = ω + γ [sin(θ_{i-1} - θ_i) + sin(θ_{i+1} - θ_i)] + u_i

    State: the n phases in rad (all angle-valued); control: n frequency inputs in rad/s.
    Defaults n = 8, γ = 1, ω = 0, T = 15 intervals of dt = 0.1 s, RK4 with 10 substeps.
    Data: ``θ0 ~ N(0, I)``, ``u ~ N(0, 2 I)`` per interval (standard deviation √2).

    This follows the toolkit's system card (DESIGN), not the seed paper's public code, which
    advances each interval by one explicit Euler step of h = 0.01, draws ``θ0 ~ 0.1·N(0, 1)``
    and ``u ~ 0.1·N(0, 1)`` and stores the controls time-reversed. The vector field is the
    same, so the two differ in the interval and the data's scales, not in the dynamics.
    """

    name = "kuramoto"
    default_train_size = 20_000

    def __init__(self, n: int = 8, gamma: float = 1.0, omega: float = 0.0, dt: float = 0.1, horizon: int = 15) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise ValueError(f"kuramoto needs n >= 2 oscillators (an int); got n={n!r}")
        _check_timing(dt, horizon, 10)
        self.n, self.gamma, self.omega = int(n), float(gamma), float(omega)
        self.state_dim = self.control_dim = self.n
        self.dt, self.horizon = float(dt), int(horizon)
        self.angular = tuple(range(self.n))
        self.params = {"n": self.n, "gamma": self.gamma, "omega": self.omega, "dt": self.dt, "horizon": self.horizon}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f_i(θ, u) = ω + γ [sin(θ_{i-1} - θ_i) + sin(θ_{i+1} - θ_i)] + u_i`` (indices mod n), in rad/s:
        (B, n) from ``θ`` (B, n) and ``u`` (B, n) (namespace ``ns``)."""
        # d_i = sin(θ_{i+1} - θ_i); then sin(θ_{i-1} - θ_i) = -d_{i-1}: one sine per oscillator
        n = self.n
        d = ns.sin(ns.cat([y[:, 1:n], y[:, 0:1]]) - y)
        d_prev = ns.cat([d[:, n - 1 : n], d[:, 0 : n - 1]])
        return self.omega + self.gamma * (d - d_prev) + u

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.standard_normal((n, self.n))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.sqrt(2.0) * rng.standard_normal((n, self.horizon, self.n))
