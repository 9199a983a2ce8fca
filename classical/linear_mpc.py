"""Convex (linear-model) MPC with cvxpy and OSQP."""

from __future__ import annotations

import time
from importlib.metadata import version
from typing import Any

import cvxpy as cp
import numpy as np

from dynamics import ControlSystem, LinearSystem, Plan, Plant, Trajectories, as_plant

from ._common import Linearizer, check_system, prepare_tasks

_OK = ("optimal", "optimal_inaccurate")
#: OSQP's polishing option (renamed in OSQP 1.0)
_POLISH = "polishing" if int(version("osqp").split(".")[0]) >= 1 else "polish"


class LinearMPC:
    """Minimum-energy steering through a linear model, as a quadratic program (cvxpy + OSQP).

    Model: for a `LinearSystem`, its exact ZOH discretization ``y_{t+1} = A_d y_t + B_d u_t``.
    For a nonlinear system, the affine model ``y_{t+1} = A_d y_t + B_d u_t + c_d`` obtained by
    linearizing the vector field at the current state and zero control,
    ``f(y, u) ≈ f(y*, 0) + ∂f/∂y (y - y*) + ∂f/∂u u`` with ``y* = y0`` (open-loop) or
    ``y* = y_t`` the measured state (receding: successive linearization, one model per step),
    discretized exactly with zero-order hold (see `classical._common.Linearizer`).

    QP over the remaining ``H`` controls ``u = (u_t … u_{T-1})``, in condensed form
    ``y_T = Φ y_t + Γ u + γ``:

        minimise   Σ dt·dx ‖u_k‖²  [+ w_T · mean_i (y_T[i] - yf[i])²   if terminal="soft"]
        subject to y_T = yf                                           if terminal="hard"

    No bounds on states or controls. When ``yf`` is not reachable in the model (a shrinking
    receding horizon with ``H·M < N``, or an uncontrollable linearization such as
    ``nonaffine_mimo``'s at ``u = 0``, where ``∂f/∂u = 0``), the hard constraint asks for the
    closest reachable point, ``y_T = Φ y_t + Γ Γ⁺ d + γ`` (the least-squares terminal, as
    `MinimumEnergy`'s pseudo-inverse), and the status says ``"projected"``; if OSQP fails on
    the hard QP, the soft QP is solved instead (status ``"soft_fallback"``).

    Modes: ``"open-loop"`` (one QP per task; ``y_pred`` the linear model's prediction) and
    ``"receding"`` (re-solve at every step from the measured plant state, apply the first
    control to ``system``; ``y_pred`` the realised trajectory). For a `LinearSystem`, the
    hard-terminal open-loop QP is the `MinimumEnergy` problem.

    OSQP settings: ``eps_abs = eps_rel = 1e-10``, polishing on, ``max_iter = 200000``.

    ``Plan.info``: ``status`` per task (``"optimal"``, else the first of ``"projected"``,
    ``"soft_fallback"`` or an OSQP failure status among its steps), ``inexact_steps`` per task
    (steps that were projected, fell back or failed), ``solve_seconds`` per task.
    """

    def __init__(
        self,
        system: ControlSystem,
        mode: str = "open-loop",
        terminal: str = "hard",
        terminal_weight: float = 1e4,
    ) -> None:
        check_system(system, "LinearMPC")
        if mode not in ("open-loop", "receding"):
            raise ValueError(f"mode must be 'open-loop' or 'receding'; got {mode!r}")
        if terminal not in ("hard", "soft"):
            raise ValueError(f"terminal must be 'hard' or 'soft'; got {terminal!r}")
        if not terminal_weight > 0:
            raise ValueError(f"terminal_weight must be positive; got {terminal_weight!r}")
        self.system, self.mode, self.terminal = system, mode, terminal
        self.terminal_weight = float(terminal_weight)
        self._linear = isinstance(system, LinearSystem)
        if self._linear:
            Ad, Bd = system.discretize()
            self._exact = (Ad, Bd, np.zeros(system.state_dim))
        else:
            self._lin = Linearizer(system)

    def fit(self, data: Trajectories | None = None) -> "LinearMPC":
        """Model-based: nothing to learn; returns ``self``."""
        return self

    def model(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_d, B_d, c_d)`` of the model used from state ``y`` (N,)."""
        if self._linear:
            return self._exact
        return self._lin.discrete(y, np.zeros(self.system.control_dim))

    def _qp(self, y: np.ndarray, yf: np.ndarray, H: int, model: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, str, bool]:
        """Solve the condensed QP over ``H`` steps from ``y``; returns (u (H, M), status, soft)."""
        s = self.system
        Ad, Bd, cd = model
        N, M = s.state_dim, s.control_dim
        Gam = np.empty((N, H * M))
        P = Bd.copy()  # A_d^j B_d
        free = np.zeros(N)  # Σ_j A_d^j c_d
        Phi = np.eye(N)
        for j in range(H):
            k = H - 1 - j
            Gam[:, k * M : (k + 1) * M] = P
            free = free + Phi @ cd
            P = Ad @ P
            Phi = Ad @ Phi
        d = yf - Phi @ y - free
        u = cp.Variable(H * M)
        cost = s.dt * s.dx * cp.sum_squares(u)
        opts = dict(solver=cp.OSQP, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, **{_POLISH: True})
        if self.terminal == "hard":
            # the closest point of the model's reachable set: Γ Γ⁺ d (= d when reachable)
            d_reach = Gam @ np.linalg.lstsq(Gam, d, rcond=1e-12)[0]
            projected = bool(np.linalg.norm(d - d_reach) > 1e-9 * (1.0 + np.linalg.norm(d)))
            prob = cp.Problem(cp.Minimize(cost), [Gam @ u == d_reach])
            status = _solve(prob, opts)
            if status in _OK and u.value is not None and np.all(np.isfinite(u.value)):
                return u.value.reshape(H, M), ("projected" if projected else "optimal"), projected
        prob = cp.Problem(cp.Minimize(cost + (self.terminal_weight / N) * cp.sum_squares(Gam @ u - d)))
        status = _solve(prob, opts)
        if status in _OK and u.value is not None and np.all(np.isfinite(u.value)):
            return u.value.reshape(H, M), ("soft_fallback" if self.terminal == "hard" else "optimal"), self.terminal == "hard"
        return np.zeros((H, M)), status, True

    def plan(self, y0: Any, yf: Any, plant: Plant | ControlSystem | None = None) -> Plan:
        """Controls steering each ``y0[b]`` (B, N) to ``yf[b]`` (B, N); `Plan` with ``u`` (B, T, M).
        ``plant`` (receding mode): what the loop runs in (default the system; row b is its task b)."""
        y0, yf = prepare_tasks(self.system, y0, yf)
        plant = as_plant(plant, self.system)
        s = self.system
        B, T, N, M = y0.shape[0], s.horizon, s.state_dim, s.control_dim
        U = np.empty((B, T, M))
        Y = np.empty((B, T + 1, N))
        info: dict[str, list[Any]] = {"status": [], "inexact_steps": [], "solve_seconds": []}
        for b in range(B):
            start = time.perf_counter()
            status, soft_steps = "optimal", 0
            if self.mode == "open-loop":
                model = self.model(y0[b])
                U[b], status, soft = self._qp(y0[b], yf[b], T, model)
                Ad, Bd, cd = model
                Y[b, 0] = y0[b]
                for t in range(T):
                    Y[b, t + 1] = Ad @ Y[b, t] + Bd @ U[b, t] + cd
                soft_steps = int(soft)
            else:
                y = y0[b].copy()
                Y[b, 0] = y
                for t in range(T):
                    u, st, soft = self._qp(y, yf[b], T - t, self.model(y))
                    soft_steps += int(soft)
                    if status == "optimal" and st != "optimal":
                        status = st
                    U[b, t] = u[0]
                    with np.errstate(all="ignore"):
                        y = np.asarray(plant.step(y[None], u[0][None], t, [b]))[0]
                    if not np.all(np.isfinite(y)):
                        U[b, t:] = 0.0
                        Y[b, t + 1 :] = np.nan
                        status = "plant_diverged"
                        break
                    Y[b, t + 1] = y
            info["status"].append(status)
            info["inexact_steps"].append(soft_steps)
            info["solve_seconds"].append(time.perf_counter() - start)
        return Plan(u=U, y_pred=Y, info={**info, "mode": self.mode, "terminal": self.terminal})


def _solve(prob: cp.Problem, opts: dict[str, Any]) -> str:
    """Solve ``prob``; a solver error is a status, not an exception, except an interrupt.

    OSQP catches Ctrl-C (SIGINT) with a C-level handler of its own and stops with the status
    ``interrupted``, which cvxpy reports as a `cvxpy.error.SolverError`; that one is raised as
    `KeyboardInterrupt`, so that Ctrl-C stops the program instead of becoming a fallback plan."""
    try:
        prob.solve(**opts)
    except cp.error.SolverError as exc:
        if _interrupted(prob):
            raise KeyboardInterrupt("OSQP was interrupted (SIGINT)") from None
        return f"solver_error: {exc}"
    return str(prob.status)


def _interrupted(prob: cp.Problem) -> bool:
    """Whether OSQP's last solve of ``prob`` ended on an interrupt (cvxpy keeps OSQP's result
    in the problem's solver cache, status ``interrupted``)."""
    cached = getattr(prob, "_solver_cache", {}).get(cp.OSQP)
    info = getattr(cached[2], "info", None) if isinstance(cached, tuple) and len(cached) >= 3 else None
    return "interrupt" in str(getattr(info, "status", "")).lower()
