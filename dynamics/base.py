"""The `ControlSystem` base class: batched zero-order-hold simulation with RK4.

Conventions (DESIGN section 2): states ``y`` are ``(B, T+1, N)`` with ``y[:, 0] = y0``,
controls ``u`` are ``(B, T, M)`` and ``u[:, t]`` is held constant on
``[t*dt, (t+1)*dt)``. ODE systems advance each interval with ``substeps`` equal classical
RK4 steps of length ``h = dt / substeps``:

    k1 = f(y, u), k2 = f(y + h/2 k1, u), k3 = f(y + h/2 k2, u), k4 = f(y + h k3, u)
    y <- y + h/6 (k1 + 2 k2 + 2 k3 + k4)

Simulation runs in float64. NumPy in gives NumPy out; a torch tensor in (either argument)
gives a float64 tensor out on the same device, differentiable with autograd.
"""

from __future__ import annotations

import abc
import hashlib
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import torch

from ._backend import CasadiOps, NumpyOps, TorchOps
from .data import Trajectories

Array = Any  # numpy.ndarray or torch.Tensor

#: Spawn keys of the two disjoint random streams drawn by `dataset` and `tasks`.
DATA_STREAM, TASK_STREAM = 0, 1


def cache_dir() -> Path:
    """Folder for cached datasets: ``$SEDC_CACHE_DIR``, else ``$XDG_CACHE_HOME/sedc-toolkit``,
    else ``~/.cache/sedc-toolkit``."""
    if os.environ.get("SEDC_CACHE_DIR"):
        return Path(os.environ["SEDC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sedc-toolkit"


def _is_torch(*xs: Any) -> bool:
    return any(isinstance(x, torch.Tensor) for x in xs)


def _check_finite(name: str, x: Array) -> None:
    finite = torch.isfinite(x).all().item() if isinstance(x, torch.Tensor) else np.isfinite(x).all()
    if not finite:
        raise ValueError(f"{name} must be finite; got NaN or inf values")


class ControlSystem(abc.ABC):
    """Base class of every controlled system ``dy/dt = f(y, u)``.

    Subclasses set ``name``, ``state_dim``, ``control_dim``, ``horizon``, ``dt``, ``substeps``,
    ``angular`` and ``params`` (the keyword arguments that rebuild them through
    `dynamics.make`), and implement

    * ``rhs(y, u, ns)``: the vector field on ``(B, N)``, ``(B, M)`` arrays with the array
      namespace ``ns`` (see `dynamics._backend`); written once for NumPy, torch and CasADi;
    * ``_sample_initial(rng, n)`` and ``_sample_controls(rng, n)``: the data distribution.

    Attributes
    ----------
    dx : float
        Quadrature weight of the control norm in the energy: the grid spacing for a PDE field,
        1 for ODEs, so ``J = sum_t dt * dx * sum_i u_t[i]**2``.
    angular : tuple of int
        Indices of angle-valued state components (learned models embed them as sin/cos).
    field : bool
        True when state and control are one scalar field sampled on a uniform 1-D grid, state
        and control component i at the same point, with zero boundary values (learned models
        may then use convolutions over the grid, e.g. SEDC's inverse model).
    """

    name: ClassVar[str] = "system"
    state_dim: int
    control_dim: int
    horizon: int
    dt: float
    substeps: int = 10
    dx: float = 1.0
    angular: tuple[int, ...] = ()
    field: bool = False
    params: dict[str, Any]

    # ------------------------------------------------------------------ dynamics
    @abc.abstractmethod
    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """Vector field ``f(y, u)`` on ``(B, N)``, ``(B, M)`` arrays (namespace ``ns``)."""

    def _interval(self, y: Any, u: Any, ns: Any) -> Any:
        """Advance one control interval ``dt`` under the held control ``u`` (RK4 substeps)."""
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            k1 = self.rhs(y, u, ns)
            k2 = self.rhs(y + (0.5 * h) * k1, u, ns)
            k3 = self.rhs(y + (0.5 * h) * k2, u, ns)
            k4 = self.rhs(y + h * k3, u, ns)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y

    # ------------------------------------------------------------------ validation
    def check_states(self, y0: Array, name: str = "y0") -> Array:
        """Validate a (B, N) batch of finite states; raises ValueError naming what was expected."""
        shape = tuple(y0.shape) if hasattr(y0, "shape") else np.shape(y0)
        if len(shape) != 2 or shape[1] != self.state_dim:
            raise ValueError(
                f"{name} must have shape (B, {self.state_dim}) for {self.name} "
                f"(batch first, state_dim={self.state_dim}); got shape {shape}"
            )
        if shape[0] < 1:
            raise ValueError(f"{name} must hold at least one task; got shape {shape}")
        _check_finite(name, y0)
        return y0

    def check_controls(self, u: Array, batch: int | None = None, name: str = "u") -> Array:
        """Validate a (B, T, M) batch of finite controls (batch ``batch`` if given)."""
        shape = tuple(u.shape) if hasattr(u, "shape") else np.shape(u)
        if len(shape) != 3 or shape[2] != self.control_dim or shape[1] < 1:
            raise ValueError(
                f"{name} must have shape (B, T, {self.control_dim}) for {self.name} "
                f"(T >= 1 control intervals, control_dim={self.control_dim}); got shape {shape}"
            )
        if batch is not None and shape[0] != batch:
            raise ValueError(f"{name} has batch size {shape[0]} but y0 has batch size {batch}")
        _check_finite(name, u)
        return u

    @staticmethod
    def _convert(*xs: Array) -> tuple[list[Any], Any, bool]:
        """Cast to float64 NumPy, or to float64 torch when any input is a tensor."""
        if _is_torch(*xs):
            dev = next(x.device for x in xs if isinstance(x, torch.Tensor))
            out = [torch.as_tensor(x, dtype=torch.float64, device=dev) for x in xs]
            return out, TorchOps, True
        return [np.asarray(x, dtype=np.float64) for x in xs], NumpyOps, False

    # ------------------------------------------------------------------ public API
    def simulate(self, y0: Array, u: Array) -> Array:
        """Simulate ``B`` trajectories under zero-order-hold controls.

        Parameters
        ----------
        y0 : (B, N) array or tensor
            Initial states.
        u : (B, T, M) array or tensor
            Controls, ``u[:, t]`` held on ``[t*dt, (t+1)*dt)``; any ``T >= 1``.

        Returns
        -------
        (B, T+1, N) states in float64, of the input's kind, with ``y[:, 0] = y0``.
        """
        y0 = self.check_states(y0)
        u = self.check_controls(u, batch=y0.shape[0])
        (y, u), ns, is_torch = self._convert(y0, u)
        states = [y]
        for t in range(u.shape[1]):
            y = self._interval(y, u[:, t], ns)
            states.append(y)
        return torch.stack(states, dim=1) if is_torch else np.stack(states, axis=1)

    def step(self, y: Array, u: Array) -> Array:
        """Advance ``(B, N)`` states one control interval under ``(B, M)`` held controls."""
        y = self.check_states(y, "y")
        shape = tuple(u.shape) if hasattr(u, "shape") else np.shape(u)
        if shape != (y.shape[0], self.control_dim):
            raise ValueError(
                f"u must have shape ({y.shape[0]}, {self.control_dim}) for one step of "
                f"{self.name}; got shape {shape}"
            )
        _check_finite("u", u)
        (y, u), ns, _ = self._convert(y, u)
        return self._interval(y, u, ns)

    def casadi_step(self) -> ca.Function:
        """CasADi function ``(y (N,1), u (M,1)) -> y_next (N,1)``: one control interval with
        the same scheme and the same right-hand side as `simulate`."""
        y = ca.SX.sym("y", self.state_dim)
        u = ca.SX.sym("u", self.control_dim)
        y_next = self._interval(y.T, u.T, CasadiOps).T
        return ca.Function(f"{self.name}_step", [y, u], [y_next], ["y", "u"], ["y_next"])

    def energy(self, u: Array) -> Array:
        """Control energy per task, ``J = sum_t dt * dx * ||u_t||^2``; (B, T, M) -> (B,)."""
        from .metrics import energy

        return energy(u, self.dt, self.dx)

    # ------------------------------------------------------------------ data
    @abc.abstractmethod
    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``(n, N)`` initial states of the data distribution."""

    @abc.abstractmethod
    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``(n, T, M)`` controls of the data distribution."""

    def _rng(self, seed: int, stream: int) -> np.random.Generator:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative int; got {seed!r}")
        return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(stream,)))

    @staticmethod
    def _check_count(n: int) -> int:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive int; got {n!r}")
        return int(n)

    def _random_trajectories(self, rng: np.random.Generator, n: int) -> Trajectories:
        y0 = self._sample_initial(rng, n)
        u = self._sample_controls(rng, n)
        return Trajectories(self.simulate(y0, u), u)

    def cache_key(self, kind: str, n: int, seed: int) -> str:
        """File name of a cached dataset: system, parameters, size and seed."""
        blob = json.dumps({"name": self.name, "params": self.params}, sort_keys=True, default=float)
        digest = hashlib.sha256(blob.encode()).hexdigest()[:12]
        return f"{self.name}-{digest}-{kind}-n{n}-seed{seed}.npz"

    def dataset(self, n: int, seed: int = 0, cache: bool = True) -> Trajectories:
        """``n`` training trajectories from the card's data distribution.

        Drawn from the data stream of ``seed`` (disjoint from the task stream), simulated in
        this system, and cached on disk (see `cache_dir`) keyed by system, parameters, ``n``
        and ``seed``; ``cache=False`` neither reads nor writes the cache.
        """
        n = self._check_count(n)
        path = cache_dir() / self.cache_key("data", n, int(seed))
        if cache and path.exists():
            data = Trajectories.load(path)
            if data.y.shape[1:] == (self.horizon + 1, self.state_dim):
                return data
        data = self._random_trajectories(self._rng(seed, DATA_STREAM), n)
        if cache:
            data.save(path)
        return data

    def tasks(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``n`` test tasks ``(y0, yf)``, each ``(n, N)``: the start and end states of held-out
        random trajectories drawn from the task stream of ``seed`` (disjoint from `dataset`)."""
        n = self._check_count(n)
        traj = self._random_trajectories(self._rng(seed, TASK_STREAM), n)
        return traj.y[:, 0].copy(), traj.y[:, -1].copy()

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"
