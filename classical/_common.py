"""Helpers shared by the classical controllers: task validation, presets, linearization."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg
import torch

from dynamics import ControlSystem, LinearSystem, Plant, Trajectories
from dynamics.ops import CasadiOps

PRESETS = ("smoke", "cpu", "paper")


def check_preset(preset: str) -> str:
    """Validate a preset name: ``"smoke"`` (seconds), ``"cpu"`` (minutes) or ``"paper"``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    return preset


def check_system(system: Any, who: str, linear: bool = False) -> Any:
    """Validate the ``system`` a controller is built for: a `dynamics.ControlSystem` (a
    `dynamics.LinearSystem` when ``linear``). A python-control model (``StateSpace``,
    ``TransferFunction``) gets the fix in the message: wrap it with
    ``dynamics.LinearSystem.from_statespace``, which also fixes the control interval and
    horizon that python-control's models do not carry."""
    if type(system).__module__.split(".")[0] == "control":
        raise ValueError(
            f"{who} needs a dynamics.{'LinearSystem' if linear else 'ControlSystem'}; got a python-control "
            f"{type(system).__name__}. Wrap it first: dynamics.LinearSystem.from_statespace(sys, dt=..., horizon=...) "
            "(continuous time; for a discrete-time model dynamics.LinearSystem.from_discrete(sys.A, sys.B, dt=sys.dt))"
        )
    kind = LinearSystem if linear else ControlSystem
    if not isinstance(system, kind):
        raise ValueError(f"{who} needs a dynamics.{kind.__name__}; got {type(system).__name__}"
                         + (f" {getattr(system, 'name', '')!r}. Use NonlinearMPC for nonlinear systems." if linear and isinstance(system, ControlSystem) else ""))
    return system


def check_data(system: ControlSystem, data: Any, who: str = "fit", full_horizon: bool = False) -> Trajectories:
    """Validate a training set for ``system``: a `Trajectories` with finite ``y`` (n, T+1, N)
    and ``u`` (n, T, M), ``N`` and ``M`` those of the system (and ``T`` its horizon when
    ``full_horizon``). Raises ValueError naming what was expected and what came."""
    if not isinstance(data, Trajectories):
        raise ValueError(f"{who} needs a dynamics.Trajectories (y (n, T+1, N), u (n, T, M)); got {type(data).__name__}")
    T = system.horizon if full_horizon else data.u.shape[1]
    if data.y.shape[1:] != (T + 1, system.state_dim) or data.u.shape[1:] != (T, system.control_dim):
        want = f"(n, {T + 1}, {system.state_dim}) and (n, {T}, {system.control_dim})" if full_horizon else \
            f"state_dim {system.state_dim} and control_dim {system.control_dim}"
        raise ValueError(f"{who}: data for {system.name} must have {want}; got y {data.y.shape} and u {data.u.shape}")
    bad = ~(np.isfinite(data.y).all(axis=(1, 2)) & np.isfinite(data.u).all(axis=(1, 2)))
    if bad.any():
        raise ValueError(f"{who}: training data must be finite; got NaN or inf values in {int(bad.sum())} of {len(data)} "
                         f"trajectories (first: row {int(np.flatnonzero(bad)[0])})")
    return data


def check_seed(seed: int) -> int:
    """Validate a non-negative integer seed."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative int; got {seed!r}")
    return int(seed)


def as_numpy(x: Any) -> np.ndarray:
    """A float64 NumPy copy of an array or tensor."""
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().to(torch.float64).numpy().copy()
    return np.array(x, dtype=np.float64)


def prepare_tasks(system: ControlSystem, y0: Any, yf: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``y0``, ``yf`` (both (B, N), finite, equal batch; arrays, tensors or lists) and
    return float64 NumPy."""
    y0 = system.check_states(y0, "y0")
    yf = system.check_states(yf, "yf")
    y0, yf = as_numpy(y0), as_numpy(yf)
    if y0.shape != yf.shape:
        raise ValueError(f"y0 and yf must have the same shape (B, {system.state_dim}); got {y0.shape} and {yf.shape}")
    return y0, yf


def prepare_controls(system: ControlSystem, u: Any, batch: int, name: str = "u_init") -> np.ndarray:
    """Validate a (B, T, M) warm start for ``batch`` tasks over the full horizon."""
    u = system.check_controls(u, batch=batch, name=name)
    u = as_numpy(u)
    if u.shape[1] != system.horizon:
        raise ValueError(f"{name} must span the horizon T={system.horizon}; got shape {u.shape}")
    return u


def prepare_path(x: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    """A finite float64 state path of ``shape``; ValueError naming what came otherwise."""
    x = np.array(x, dtype=np.float64)
    if x.shape != shape or not np.isfinite(x).all():
        raise ValueError(f"{name} must be a finite state path of shape {shape}; got shape {x.shape}"
                         + ("" if x.shape != shape else " with non-finite values"))
    return x


def advance(plant: Plant, y: np.ndarray, u: np.ndarray, t: int, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Interval ``t`` of the plant for rows ``y`` (B, N) under ``u`` (B, M); ``rows`` names the
    plant's tasks (default: all, in order; `dynamics.Plant`).

    Returns ``(y_next, alive)``: rows whose next state is not finite (a diverging closed loop)
    keep their current state and are flagged ``alive = False`` instead of raising.
    """
    alive = np.all(np.isfinite(u), axis=1)
    u = np.where(alive[:, None], u, 0.0)
    with np.errstate(all="ignore"):
        y_next = np.asarray(plant.step(y, u, t, rows))
    alive &= np.all(np.isfinite(y_next), axis=1) & (np.abs(y_next).max(axis=1) < 1e12)
    return np.where(alive[:, None], y_next, y), alive


@contextlib.contextmanager
def interrupts_kept() -> Iterator[None]:
    """Run a native solver call so that Ctrl-C (SIGINT) and SIGTERM still stop the program.

    IPOPT (through CasADi) runs Python's signal handler inside the solve, catches the
    `KeyboardInterrupt` it raises and returns an unconverged point with the status
    ``NonIpopt_Exception_Thrown``; the caller would take that point for a plan. Inside this
    block each Python-level handler of SIGINT and SIGTERM is wrapped: the wrapper calls the
    handler as before (its exception still stops the solver at once) and keeps the exception;
    when the block ends, the kept exception (the very object, e.g. the command line's
    ``Terminated``) is raised again, so the interrupt reaches the caller exactly once. A handler
    that returns without raising behaves as before. Outside the main thread (where Python runs
    no signal handler) the block changes nothing. Solvers that install a C-level handler of
    their own (OSQP) never call Python's and need their status checked instead
    (`linear_mpc._solve`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    kept: list[BaseException] = []
    previous: dict[int, Any] = {}

    def wrapper(signum: int, frame: Any) -> None:
        try:
            previous[signum](signum, frame)
        except BaseException as exc:
            kept.append(exc)
            raise

    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            previous[sig] = handler
            signal.signal(sig, wrapper)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if kept:
        raise kept[0]


class Linearizer:
    """Affine, exactly discretized model of ``dy/dt = f(y, u)`` around a point ``(y*, u*)``.

    The vector field is linearized, ``f(y, u) ≈ f(y*, u*) + A_c (y - y*) + B_c (u - u*)`` with
    ``A_c = ∂f/∂y``, ``B_c = ∂f/∂u`` (CasADi automatic differentiation of ``system.rhs``), and the
    affine ODE is discretized with zero-order hold over one interval ``dt`` (Van Loan block
    exponential), giving ``y_{t+1} = A_d y_t + B_d u_t + c_d``. For a `LinearSystem` this is
    exactly its ZOH discretization with ``c_d = 0``.
    """

    def __init__(self, system: ControlSystem) -> None:
        self.system = system
        n, m = system.state_dim, system.control_dim
        y = ca.SX.sym("y", n)
        u = ca.SX.sym("u", m)
        f = system.rhs(y.T, u.T, CasadiOps)
        system.check_rhs_shape(f, y.T)
        f = f.T
        self._f = ca.Function("f_lin", [y, u], [f, ca.jacobian(f, y), ca.jacobian(f, u)])

    def continuous(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f(y, u) (N,), A_c (N, N), B_c (N, M))`` at one point ``y`` (N,), ``u`` (M,)."""
        f, A, B = self._f(y, u)
        return np.asarray(f).ravel(), np.asarray(A), np.asarray(B)

    def discrete(self, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_d (N, N), B_d (N, M), c_d (N,))`` of the ZOH-discretized affine model at ``(y, u)``."""
        f0, A, B = self.continuous(y, u)
        n, m = A.shape[0], B.shape[1]
        blk = np.zeros((n + m + 1, n + m + 1))
        blk[:n, :n], blk[:n, n : n + m] = A, B
        blk[:n, -1] = f0 - A @ y - B @ u
        E = scipy.linalg.expm(blk * self.system.dt)
        return E[:n, :n], E[:n, n : n + m], E[:n, -1]
