"""`swing39`: the New England 39-bus, 10-generator grid in the classical swing model."""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

import numpy as np

from .base import TASK_STREAM, ControlSystem
from .linear import _check_timing


def load_constants() -> dict[str, Any]:
    """The network constants shipped with the package (Susuki, Mezić, Hikihara 2011)."""
    with resources.files("dynamics").joinpath("data/new_england_39.json").open("r") as fh:
        return json.load(fh)


class Swing39(ControlSystem):
    """New England 39-bus grid, 10 generators, classical model, Kron-reduced network:

        θ_i' = ω_i
        M_i ω_i' = P_i - D_i ω_i - Σ_j E_i E_j (G_ij cos θ_ij + B_ij sin θ_ij) + u_i,
        θ_ij = θ_i - θ_j,   i = 2..10,

    with generator 1 the angle reference (θ_1 ≡ 0, ω_1 ≡ 0). Per-unit quantities on a
    100 MVA base; ω in rad/s relative to the synchronous frame, t in s.

    State (N = 18): deviations from the pre-fault equilibrium,
    ``(δθ_2, …, δθ_10, ω_2, …, ω_10)`` with ``θ_i = θ_i* + δθ_i``; control (M = 9): the
    injected power ``u_i`` of generators 2–10. The equilibrium θ* solves the power flow
    ``P_i = Σ_j E_i E_j (G_ij cos θ*_ij + B_ij sin θ*_ij)`` (Newton's method at
    construction, residual in `power_flow_residual`). T = 32 intervals of dt = 0.05 s, RK4
    with 10 substeps, on the pre-fault network.

    Tasks (the card's fault scenario): from the equilibrium, the fault-on network acts for a
    clearing time ``τ ~ U(0.05, 0.2)`` s with zero control (RK4, 40 equal steps of τ/40 ≤
    5 ms), then the pre-fault network is restored; ``y0`` is the state at clearing and
    ``yf = 0`` (back to synchrony at the equilibrium). Data: ``y0`` from the same fault
    scenarios, ``u ~ N(0, 0.5²)`` per interval.
    """

    name = "swing39"
    n_gen = 10
    fault_steps = 40

    def __init__(self, dt: float = 0.05, horizon: int = 32) -> None:
        _check_timing(dt, horizon, 10)
        self.dt, self.horizon = float(dt), int(horizon)
        self.params = {"dt": self.dt, "horizon": self.horizon}
        c = load_constants()
        self.M = np.asarray(c["M"], dtype=np.float64)
        self.D = np.asarray(c["D"], dtype=np.float64)
        self.P = np.asarray(c["P_mech"], dtype=np.float64)
        self.E = np.asarray(c["E"], dtype=np.float64)
        EE = np.outer(self.E, self.E)
        self._net = {
            key: (EE * np.asarray(c[f"Y_{key}"]["G"]), EE * np.asarray(c[f"Y_{key}"]["B"]))
            for key in ("prefault", "faulton", "postfault")
        }
        self.state_dim, self.control_dim = 2 * (self.n_gen - 1), self.n_gen - 1
        self.angular = tuple(range(self.n_gen - 1))
        self.theta_eq = self._solve_power_flow()

    # ------------------------------------------------------------------ network
    def electrical_power(self, theta: Any, ns: Any, network: str = "prefault") -> Any:
        """``P_e,i = Σ_j E_iE_j (G_ij cos θ_ij + B_ij sin θ_ij)`` for (B, 10) absolute angles."""
        KG, KB = self._net[network]
        c, s = ns.cos(theta), ns.sin(theta)
        KGt, KBt = ns.const(KG.T, theta), ns.const(KB.T, theta)
        Gc, Gs, Bc, Bs = ns.matmul(c, KGt), ns.matmul(s, KGt), ns.matmul(c, KBt), ns.matmul(s, KBt)
        return c * Gc + s * Gs + s * Bc - c * Bs

    def _solve_power_flow(self) -> np.ndarray:
        """Newton's method for θ*_2..10 with θ_1 = 0: ``P_i - P_e,i(θ*) = 0``, i = 2..10."""
        from .ops import NumpyOps

        KG, KB = self._net["prefault"]
        th = np.zeros(self.n_gen - 1)
        for _ in range(50):
            full = np.concatenate([[0.0], th])
            res = (self.P - self.electrical_power(full[None], NumpyOps)[0])[1:]
            if np.max(np.abs(res)) < 1e-13:
                break
            d = full[:, None] - full[None, :]
            # ∂P_e,i/∂θ_j (j ≠ i) = E_iE_j (G_ij sin θ_ij - B_ij cos θ_ij); diagonal = -Σ_{j≠i}
            J = KG * np.sin(d) - KB * np.cos(d)
            np.fill_diagonal(J, 0.0)
            np.fill_diagonal(J, -J.sum(axis=1))
            th = th + np.linalg.solve(J[1:, 1:], res)
        return th

    def power_flow_residual(self) -> float:
        """``max_i |P_i - P_e,i(θ*)|`` over generators 2–10 at the computed equilibrium (p.u.)."""
        from .ops import NumpyOps

        full = np.concatenate([[0.0], self.theta_eq])
        return float(np.max(np.abs((self.P - self.electrical_power(full[None], NumpyOps)[0])[1:])))

    # ------------------------------------------------------------------ dynamics
    def _field(self, y: Any, u: Any, ns: Any, network: str) -> Any:
        k = self.n_gen - 1
        dth, om = y[:, :k], y[:, k:]
        theta = ns.cat([dth[:, 0:1] * 0.0, dth + ns.const(self.theta_eq[None], y)])
        pe = self.electrical_power(theta, ns, network)[:, 1:]
        acc = (ns.const(self.P[None, 1:], y) - ns.const(self.D[None, 1:], y) * om - pe + u) / ns.const(self.M[None, 1:], y)
        return ns.cat([om, acc])

    def rhs(self, y: Any, u: Any, ns: Any) -> Any:
        """The swing equations on the pre-fault network (the controlled plant): dy/dt (B, 18)
        from the state ``y`` (B, 18: the 9 δθ in rad, then the 9 ω in rad/s) and the
        controls ``u`` (B, 9: mechanical power inputs of generators 2–10, p.u.)."""
        return self._field(y, u, ns, "prefault")

    # ------------------------------------------------------------------ fault scenarios
    def fault_state(self, tau: np.ndarray) -> np.ndarray:
        """States at clearing after fault-on intervals ``tau`` (B,) s, from the equilibrium.

        RK4 on the fault-on network with zero control, ``fault_steps`` steps of ``tau/40``.
        """
        from .ops import NumpyOps

        tau = np.asarray(tau, dtype=np.float64).reshape(-1)
        if tau.size == 0 or not np.all(np.isfinite(tau)) or np.any(tau < 0):
            raise ValueError(f"tau must be a non-empty array of non-negative seconds; got {tau!r}")
        y = np.zeros((tau.size, self.state_dim))
        u = np.zeros((tau.size, self.control_dim))
        h = (tau / self.fault_steps)[:, None]
        f = lambda z: self._field(z, u, NumpyOps, "faulton")  # noqa: E731
        for _ in range(self.fault_steps):
            k1 = f(y)
            k2 = f(y + 0.5 * h * k1)
            k3 = f(y + 0.5 * h * k2)
            k4 = f(y + h * k3)
            y = y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return y

    def _sample_initial(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.fault_state(rng.uniform(0.05, 0.2, size=n))

    def _sample_controls(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return 0.5 * rng.standard_normal((n, self.horizon, self.control_dim))

    def tasks(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``n`` fault-recovery tasks: ``y0`` the state at clearing (τ ~ U(0.05, 0.2) s),
        ``yf = 0`` (the pre-fault equilibrium); drawn from the task stream of ``seed``."""
        n = self._check_count(n)
        y0 = self._sample_initial(self._rng(seed, TASK_STREAM), n)
        return y0, np.zeros_like(y0)

