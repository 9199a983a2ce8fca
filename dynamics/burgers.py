"""`burgers`: the controlled viscous Burgers equation on (0, 1) with Dirichlet boundaries."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .ops import CasadiOps
from .base import ControlSystem
from .linear import _check_timing


class Burgers(ControlSystem):
    """1-D viscous Burgers equation with a distributed control field:

        y_t = -(1/2) (y²)_x + ν y_xx + u(t, x),   x ∈ (0, 1),   y(t, 0) = y(t, 1) = 0

    Discretization: ``nx = 128`` interior points ``x_i = i dx``, ``dx = 1/(nx+1)``; central
    differences ``(y²)_x ≈ (y_{i+1}² - y_{i-1}²) / (2 dx)`` and
    ``y_xx ≈ (y_{i+1} - 2 y_i + y_{i-1}) / dx²`` with zero ghost values; explicit Euler with
    ``substeps = 1000`` steps per control interval (time step ``dt / 1000 = 1e-4``; the
    diffusive number ``ν h / dx² ≈ 0.017`` is far inside Euler's stability bound 1/2).

    Defaults ν = 0.01, T = 10 intervals of dt = 0.1. The control is the field ``u_t(x_i)``
    (M = 128) and its energy uses the L2 norm on the domain, ``dx * sum_i u_t(x_i)²``.

    Data (DiffPhyCon's distribution): ``y0 = a1 g(x; μ1, σ1) + a2 g(x; μ2, σ2)`` with
    ``g = exp(-(x-μ)²/(2σ²))``, ``a1 ~ U(0, 2)``, ``μ1 ~ U(0.2, 0.4)``, ``a2 ~ U(-2, 0)``,
    ``μ2 ~ U(0.6, 0.8)``, ``σ ~ U(0.05, 0.15)``; controls
    ``u = sum_{k<8} a_k exp(-(x-b_k)²/(2 s_k²)) · 2 exp(-(t-c_k)²/(2 r_k²))`` at
    ``t = (t_idx + 1)/11``, ``a_0 ~ U(-1.5, 1.5)``, ``a_{k>=1} = Bernoulli(1/2) · U(-1.5, 1.5)``,
    ``b, c ~ U(0, 1)``, ``s, r = U(0.1, 0.4) / 2``.
    """

    name = "burgers"
    field = True
    default_train_size = 90_000

    def __init__(self, nu: float = 0.01, nx: int = 128, dt: float = 0.1, horizon: int = 10, substeps: int = 1000) -> None:
        _check_timing(dt, horizon, substeps)
        if isinstance(nx, bool) or not isinstance(nx, (int, np.integer)) or nx < 3:
            raise ValueError(f"burgers needs nx >= 3 grid points (an int); got nx={nx!r}")
        self.nu, self.nx = float(nu), int(nx)
        self.state_dim = self.control_dim = self.nx
        self.dt, self.horizon, self.substeps = float(dt), int(horizon), int(substeps)
        self.dx = 1.0 / (self.nx + 1)
        self.x = np.arange(1, self.nx + 1) * self.dx
        self.params = {"nu": self.nu, "nx": self.nx, "dt": self.dt, "horizon": self.horizon, "substeps": self.substeps}

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """``f(y, u) = -(y_{i+1}² - y_{i-1}²)/(4 dx) + ν (y_{i+1} - 2 y_i + y_{i-1})/dx² + u_i`` with zero
        ghost values: (B, nx) from ``y`` (B, nx) and ``u`` (B, nx) (namespace ``ns``)."""
        zero = y[:, 0:1] * 0.0
        left = ns.cat([zero, y[:, :-1]])  # y_{i-1}, with y_0 = 0
        right = ns.cat([y[:, 1:], zero])  # y_{i+1}, with y_{nx+1} = 0
        conv = (right * right - left * left) * (0.25 / self.dx)  # (1/2)(y²)_x
        diff = (right - 2.0 * y + left) * (self.nu / self.dx**2)
        return -conv + diff + u

    def _interval(self, y: Any, u: Any, ns: Any) -> Any:
        """``substeps`` explicit Euler steps ``y <- y + h f(y, u)`` with ``h = dt / substeps``."""
        if ns is CasadiOps:
            return self._casadi_interval()(y.T, u.T).T
        h = self.dt / self.substeps
        if isinstance(y, np.ndarray):
            return self._numpy_interval(y, u, h)
        for _ in range(self.substeps):
            y = y + h * self.rhs(y, u, ns)
        return y

    def _numpy_interval(self, y: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """The same Euler steps as `rhs`, written in place on a padded buffer (NumPy speed)."""
        B, n = y.shape
        yp = np.zeros((B, n + 2))
        yp[:, 1:-1] = y
        sq = np.empty((B, n + 2))
        f = np.empty((B, n))
        a, b = 0.25 / self.dx, self.nu / self.dx**2
        for _ in range(self.substeps):
            np.multiply(yp, yp, out=sq)
            np.subtract(sq[:, 2:], sq[:, :-2], out=f)
            f *= -a
            f += b * (yp[:, 2:] - 2.0 * yp[:, 1:-1] + yp[:, :-2])
            f += u
            f *= h
            yp[:, 1:-1] += f
        return yp[:, 1:-1].copy()

    def _casadi_interval(self) -> ca.Function:
        """One interval as a CasADi ``fold`` of the one-substep map (a small graph)."""
        if getattr(self, "_ca_interval", None) is None:
            y = ca.SX.sym("y", self.nx)
            u = ca.SX.sym("u", self.nx)
            h = self.dt / self.substeps
            one = ca.Function("burgers_substep", [y, u], [y + h * self.rhs(y.T, u.T, CasadiOps).T])
            folded = one.fold(self.substeps)
            ym = ca.MX.sym("y", self.nx)
            um = ca.MX.sym("u", self.nx)
            out = folded(ym, ca.repmat(um, 1, self.substeps))
            self._ca_interval = ca.Function("burgers_interval", [ym, um], [out])
        return self._ca_interval

    def casadi_step(self) -> ca.Function:
        """``(y (nx,1), u (nx,1)) -> y_next``: the 1000 Euler substeps folded (CasADi MX)."""
        y = ca.MX.sym("y", self.nx)
        u = ca.MX.sym("u", self.nx)
        return ca.Function("burgers_step", [y, u], [self._casadi_interval()(y, u)], ["y", "u"], ["y_next"])

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        x = self.x[None, :]
        a1, mu1, s1 = rng.uniform(0, 2, (n, 1)), rng.uniform(0.2, 0.4, (n, 1)), rng.uniform(0.05, 0.15, (n, 1))
        a2, mu2, s2 = rng.uniform(-2, 0, (n, 1)), rng.uniform(0.6, 0.8, (n, 1)), rng.uniform(0.05, 0.15, (n, 1))
        return a1 * np.exp(-((x - mu1) ** 2) / (2 * s1**2)) + a2 * np.exp(-((x - mu2) ** 2) / (2 * s2**2))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        K = 8
        a = rng.uniform(-1.5, 1.5, (n, K))
        a[:, 1:] *= rng.integers(0, 2, (n, K - 1))
        b, c = rng.uniform(0, 1, (n, K)), rng.uniform(0, 1, (n, K))
        s, r = 0.5 * rng.uniform(0.1, 0.4, (n, K)), 0.5 * rng.uniform(0.1, 0.4, (n, K))
        t = (np.arange(self.horizon) + 1.0) / 11.0
        space = np.exp(-((self.x[None, None, :] - b[:, :, None]) ** 2) / (2 * s[:, :, None] ** 2))  # (n, K, X)
        time = 2.0 * np.exp(-((t[None, None, :] - c[:, :, None]) ** 2) / (2 * r[:, :, None] ** 2))  # (n, K, T)
        return np.einsum("nk,nkt,nkx->ntx", a, time, space)
