"""The polynomial oscillator family ``x1' = x2, x2' = -x1 - 0.5 x2 + c x1^p + u``.

* `oscillator` (p = 1, c = 0 by default): linear for every ``c``, a `LinearSystem`.
* `oscillator_quadratic` (p = 2, c = 0.5) and `oscillator_cubic` (p = 3, c = 0.5).

T = 20 intervals of dt = 0.1 s, RK4 with 10 substeps. Data: ``x0 ~ U(-1, 1)^2`` and
``u ~ N(0, 1)`` per interval.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import ControlSystem
from .linear import LinearSystem, _check_timing


class LinearOscillator(LinearSystem):
    """`oscillator`: ``x1' = x2, x2' = -x1 - 0.5 x2 + c x1 + u`` (p = 1), i.e.
    ``A = [[0, 1], [c - 1, -0.5]]``, ``B = [[0], [1]]``; ``c = 0`` by default."""

    name = "oscillator"

    def __init__(self, c: float = 0.0, dt: float = 0.1, horizon: int = 20) -> None:
        super().__init__([[0.0, 1.0], [float(c) - 1.0, -0.5]], [[0.0], [1.0]], dt=dt, horizon=horizon)
        self.params = {"c": float(c), "dt": self.dt, "horizon": self.horizon}


class PolynomialOscillator(ControlSystem):
    """``x1' = x2``, ``x2' = -x1 - 0.5 x2 + c x1^p + u`` (state (x1, x2), one control).

    Parameters
    ----------
    p : int
        Power of the nonlinearity (2: quadratic, 3: cubic).
    c : float
        Its coefficient (0.5 on the cards).
    dt : float
        Control interval in seconds (RK4 with 10 substeps per interval).
    horizon : int
        Number of control intervals T.
    """

    state_dim, control_dim = 2, 1

    def __init__(self, p: int, c: float = 0.5, dt: float = 0.1, horizon: int = 20) -> None:
        _check_timing(dt, horizon, 10)
        self.p, self.c = int(p), float(c)
        self.dt, self.horizon = float(dt), int(horizon)
        self.params = {"p": self.p, "c": self.c, "dt": self.dt, "horizon": self.horizon}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f(x, u) = (x2, -x1 - 0.5 x2 + c x1^p + u)``: (B, 2) from ``x`` (B, 2), ``u`` (B, 1)."""
        x1, x2 = y[:, 0:1], y[:, 1:2]
        return ns.cat([x2, -x1 - 0.5 * x2 + self.c * x1**self.p + u[:, 0:1]])

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n, 2))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.standard_normal((n, self.horizon, 1))


class QuadraticOscillator(PolynomialOscillator):
    """`oscillator_quadratic`: ``x2' = -x1 - 0.5 x2 + c x1^2 + u``, ``c = 0.5``."""

    name = "oscillator_quadratic"

    def __init__(self, c: float = 0.5, dt: float = 0.1, horizon: int = 20) -> None:
        super().__init__(2, c, dt, horizon)
        del self.params["p"]  # fixed by the card: params rebuild it through make(name, **params)


class CubicOscillator(PolynomialOscillator):
    """`oscillator_cubic`: ``x2' = -x1 - 0.5 x2 + c x1^3 + u``, ``c = 0.5``."""

    name = "oscillator_cubic"

    def __init__(self, c: float = 0.5, dt: float = 0.1, horizon: int = 20) -> None:
        super().__init__(3, c, dt, horizon)
        del self.params["p"]  # fixed by the card: params rebuild it through make(name, **params)
