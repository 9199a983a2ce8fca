"""The analytic minimum-energy controller of a linear system."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.linalg

from dynamics import LinearSystem, Plan, Trajectories

from ._common import check_system, prepare_tasks


def discrete_gramian(Ad: np.ndarray, Bd: np.ndarray, T: int) -> np.ndarray:
    """Finite-horizon discrete reachability Gramian ``W = Σ_{k=0}^{T-1} A_d^k B_d B_dᵀ (A_dᵀ)^k``."""
    W = np.zeros((Ad.shape[0], Ad.shape[0]))
    P = Bd.copy()
    for _ in range(T):
        W += P @ P.T
        P = Ad @ P
    return W


def continuous_gramian(A: np.ndarray, B: np.ndarray, tf: float) -> tuple[np.ndarray, np.ndarray]:
    """``(W(tf), e^{A tf})`` with ``W(tf) = ∫_0^tf e^{Aτ} B Bᵀ e^{Aᵀτ} dτ`` (Van Loan 1978).

    ``expm([[-A, B Bᵀ], [0, Aᵀ]] tf) = [[·, F12], [0, F22]]`` gives ``F22 = e^{Aᵀ tf}`` and
    ``W = F22ᵀ F12``. Valid for any ``A``, stable or not (unlike python-control's ``gram``,
    which needs a stable ``A`` and the infinite horizon).
    """
    n = A.shape[0]
    blk = np.zeros((2 * n, 2 * n))
    blk[:n, :n], blk[:n, n:], blk[n:, n:] = -A, B @ B.T, A.T
    E = scipy.linalg.expm(blk * tf)
    F12, F22 = E[:n, n:], E[n:, n:]
    W = F22.T @ F12
    return 0.5 * (W + W.T), F22.T


def _pinv_solve(W: np.ndarray, d: np.ndarray, rtol: float) -> tuple[np.ndarray, int]:
    """``W⁺ d`` for symmetric PSD ``W`` (columns of ``d``), eigenvalues below ``rtol·λ_max`` dropped."""
    lam, Q = np.linalg.eigh(0.5 * (W + W.T))
    keep = lam > rtol * max(lam.max(), 0.0)
    inv = np.zeros_like(lam)
    inv[keep] = 1.0 / lam[keep]
    return Q @ (inv[:, None] * (Q.T @ d)), int(keep.sum())


class MinimumEnergy:
    """Minimum-energy steering of a `LinearSystem` ``dy/dt = A y + B u`` from ``y0`` to ``yf``.

    ``mode="discrete"`` (default) solves exactly, for the ZOH-discretized system
    ``y_{t+1} = A_d y_t + B_d u_t``,

        minimise  J = Σ_t dt ‖u_t‖²   subject to   y_T = yf,

    whose solution is ``u_t = B_dᵀ (A_dᵀ)^{T-1-t} W⁺ (yf - A_d^T y0)`` with the discrete Gramian
    ``W = Σ_{k<T} A_d^k B_d B_dᵀ (A_dᵀ)^k``, and the minimum ``J* = dt · dᵀ W⁺ d``,
    ``d = yf - A_d^T y0``. ``W⁺`` is the pseudo-inverse (eigenvalues below ``rtol·λ_max``
    dropped): when ``W`` is singular this is the least-norm control reaching the closest
    reachable point; when ``B`` is rank deficient (``rank_deficient``) the least-norm split
    follows from ``B_dᵀ`` (there ``u1 = u2``).

    ``mode="continuous"`` is the textbook continuous-time form on ``[0, t_f]``, ``t_f = T dt``:
    ``u(t) = Bᵀ e^{Aᵀ(t_f - t)} W_c⁻¹ (yf - e^{A t_f} y0)`` with
    ``W_c = ∫_0^{t_f} e^{Aτ}BBᵀe^{Aᵀτ}dτ`` (Van Loan), held on each interval at its midpoint
    value ``u((t + 1/2) dt)``; it tends to the discrete solution as ``dt → 0`` at rate
    ``O(dt²)``, and its predicted energy is ``dᵀ W_c⁺ d``.

    Units: controls in the units of ``B``'s columns, energy in control² · s. ``fit`` ignores
    its data. Works for unstable ``A``. Torch inputs are accepted and converted to NumPy.

    ``Plan.info``: ``status`` (per task ``"ok"``, or ``"unreachable"`` when ``yf`` lies outside
    the reachable set), ``energy_pred`` (B,) the Gramian's energy, ``gramian`` (N, N),
    ``gramian_rank``, ``solve_seconds``. ``y_pred`` is the exact discrete (or, for the
    continuous mode, the ZOH-simulated) trajectory of the linear model.
    """

    def __init__(self, system: LinearSystem, mode: str = "discrete", rtol: float = 1e-12) -> None:
        check_system(system, "MinimumEnergy", linear=True)
        if mode not in ("discrete", "continuous"):
            raise ValueError(f"mode must be 'discrete' or 'continuous'; got {mode!r}")
        self.system, self.mode, self.rtol = system, mode, float(rtol)
        self.Ad, self.Bd = system.discretize()
        T = system.horizon
        if mode == "discrete":
            self.gramian = discrete_gramian(self.Ad, self.Bd, T)
            self.transition = np.linalg.matrix_power(self.Ad, T)
        else:
            self.gramian, self.transition = continuous_gramian(system.A, system.B, T * system.dt)

    def fit(self, data: Trajectories | None = None) -> "MinimumEnergy":
        """Model-based: nothing to learn; returns ``self``."""
        return self

    def controls(self, y0: np.ndarray, yf: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """``(u (B, T, M), energy_pred (B,), residual (B,), rank)`` for NumPy tasks (B, N):
        with d = yf − A_d^T y0 (the matrix power) and λ = W⁺ d, ``energy_pred`` = dᵀλ (times dt
        for the discrete Gramian), ``residual`` = ‖W λ − d‖ / ‖d‖ (0 for a reachable d; the
        caller marks a task unreachable above its tolerance) and ``rank`` the rank of W used."""
        s = self.system
        T, dt = s.horizon, s.dt
        d = (yf - y0 @ self.transition.T).T  # (N, B)
        lam, rank = _pinv_solve(self.gramian, d, self.rtol)  # W⁺ d, (N, B)
        energy_pred = np.einsum("nb,nb->b", d, lam) * (1.0 if self.mode == "continuous" else dt)
        residual = np.linalg.norm(self.gramian @ lam - d, axis=0) / np.maximum(np.linalg.norm(d, axis=0), 1e-300)
        u = np.empty((y0.shape[0], T, s.control_dim))
        if self.mode == "discrete":
            P = self.Bd.T.copy()  # B_dᵀ (A_dᵀ)^k, k = T-1-t
            for t in range(T - 1, -1, -1):
                u[:, t] = (P @ lam).T
                P = P @ self.Ad.T
        else:
            for t in range(T):
                tau = (T - t - 0.5) * dt  # t_f - t_mid
                u[:, t] = (s.B.T @ scipy.linalg.expm(s.A.T * tau) @ lam).T
        return u, energy_pred, residual, rank

    def plan(self, y0: Any, yf: Any) -> Plan:
        """Minimum-energy controls steering each ``y0[b]`` (B, N) to ``yf[b]`` (B, N).

        Returns `Plan` with ``u`` (B, T, M) float64.
        """
        y0, yf = prepare_tasks(self.system, y0, yf)
        start = time.perf_counter()
        u, energy_pred, residual, rank = self.controls(y0, yf)
        y = np.empty((y0.shape[0], self.system.horizon + 1, self.system.state_dim))
        y[:, 0] = y0
        for t in range(self.system.horizon):
            y[:, t + 1] = y[:, t] @ self.Ad.T + u[:, t] @ self.Bd.T
        seconds = time.perf_counter() - start
        status = ["ok" if r < 1e-6 else "unreachable" for r in residual]
        info = {
            "status": status,
            "energy_pred": energy_pred,
            "gramian": self.gramian.copy(),
            "gramian_rank": rank,
            "mode": self.mode,
            "solve_seconds": [seconds / y0.shape[0]] * y0.shape[0],
        }
        return Plan(u=u, y_pred=y, info=info)
