"""`nonaffine_mimo`: a two-input system whose inputs enter non-affinely."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import ControlSystem
from .linear import _check_timing


class NonaffineMIMO(ControlSystem):
    """``x1' = -x1 + x2``, ``x2' = sin x1 - 0.5 x2 + u1² - u2²``.

    The controls act only through ``u1² - u2²`` (not control-affine; the sign of each input
    is invisible). T = 20 intervals of dt = 0.1 s, RK4 with 10 substeps.
    Data: ``x0 ~ U(-1, 1)^2``, ``u ~ U(-1, 1)^2`` per interval.
    """

    name = "nonaffine_mimo"
    state_dim, control_dim = 2, 2

    def __init__(self, dt: float = 0.1, horizon: int = 20) -> None:
        _check_timing(dt, horizon, 10)
        self.dt, self.horizon = float(dt), int(horizon)
        self.params = {"dt": self.dt, "horizon": self.horizon}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f(x, u) = (-x1 + x2, sin x1 - 0.5 x2 + u1² - u2²)``: (B, 2) from ``x`` (B, 2), ``u`` (B, 2)."""
        x1, x2 = y[:, 0:1], y[:, 1:2]
        return ns.cat([-x1 + x2, ns.sin(x1) - 0.5 * x2 + u[:, 0:1] ** 2 - u[:, 1:2] ** 2])

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, 2))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, self.horizon, 2))
