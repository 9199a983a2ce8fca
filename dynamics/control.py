"""What every controller shares: the `Plan` result and the `Controller` protocol.

They live in `dynamics` so that `classical` and `sedc` both import them without importing
each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from .data import Trajectories


@dataclass
class Plan:
    """A controller's answer for ``B`` tasks.

    Attributes
    ----------
    u : (B, T, M) float64
        The controls actually applied (for a closed-loop controller, those its loop produced
        against the plant). Evaluation re-simulates these in the true system.
    y_pred : (B, T+1, N) float64 or None
        The states the controller reports with its controls, if any: an open-loop
        controller's forecast through its model, the trajectory a closed-loop controller's
        loop met in the plant (PID, receding `LinearMPC` / `NonlinearMPC`, `LearnedMPC`,
        BC, BPPO), or a diffusion model's generated plan. Evaluation never reads it.
    info : dict
        Per-method diagnostics: solver status per task, timings, iterations, ...
    """

    u: np.ndarray
    y_pred: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """The face of every controller: build with a system, ``fit(data)``, ``plan(y0, yf)``."""

    def fit(self, data: "Trajectories") -> "Controller":
        """Train on ``data`` (model-based controllers may ignore it); returns ``self``."""
        ...

    def plan(self, y0: np.ndarray, yf: np.ndarray) -> Plan:
        """Controls that steer each ``y0[b]`` (B, N) to ``yf[b]`` (B, N, or the system's
        ``observation_dim`` on an observed system) over the horizon: a `Plan` with ``u``
        (B, T, M). A closed-loop controller also takes ``plant`` (a `Plant` or
        `ControlSystem`, default the system it was built with) and runs its loop there."""
        ...
