"""Data-driven minimum-energy control from data matrices (Baggio, Bassett, Pasqualetti 2021)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from dynamics import ControlSystem, Plan, Trajectories

from ._common import check_system, prepare_tasks


class DataDrivenMinimumEnergy:
    """Minimum-energy control of an unknown linear system, computed from experiments alone.

    From ``n`` recorded trajectories build the data matrices ``X_0 = [y_0^(j)]`` (N, n),
    ``X_T = [y_T^(j)]`` (N, n) and ``U = [vec(u^(j))]`` (T·M, n) (time-major). For a linear
    system every combination ``U α`` with ``X_0 α = y0`` and ``X_T α = yf`` steers ``y0`` to
    ``yf``; the controller solves

        minimise ‖U α‖²  subject to  [X_0; X_T] α = [y0; yf],

    i.e. (Baggio et al. 2021, eq. for the data-driven minimum-energy input)

        u = (I - U K (U K)⁺) U [X_0; X_T]⁺ [y0; yf],   K = a basis of ker [X_0; X_T].

    With ``n ≥ N + T·M`` generic experiments this equals the model-based minimum-energy control
    of the system that generated the data (`MinimumEnergy`, up to the data's integration error);
    with fewer it is the best control within the span of the data. No model of ``A``, ``B`` is
    formed. Pseudo-inverses drop singular values below ``rtol·σ_max``.

    ``Plan.info``: ``status`` per task (``"ok"``, or ``"outside_data"`` when ``[y0; yf]`` is not
    in the range of the data, so no data combination satisfies the constraint), ``n_data``,
    ``data_rank``, ``solve_seconds``. ``y_pred`` is None (there is no model).
    """

    def __init__(self, system: ControlSystem, rtol: float = 1e-10) -> None:
        self.system, self.rtol = check_system(system, "DataDrivenMinimumEnergy"), float(rtol)
        self._data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def fit(self, data: Trajectories) -> "DataDrivenMinimumEnergy":
        """Store the data matrices ``X_0``, ``X_T`` and ``U`` of ``data``; returns ``self``."""
        s = self.system
        if not isinstance(data, Trajectories):
            raise ValueError(f"fit needs dynamics.Trajectories; got {type(data).__name__}")
        if data.y.shape[1:] != (s.horizon + 1, s.state_dim) or data.u.shape[2] != s.control_dim:
            raise ValueError(f"data has y {data.y.shape}, u {data.u.shape}; expected (n, {s.horizon + 1}, {s.state_dim}) and (n, {s.horizon}, {s.control_dim})")
        X = np.concatenate([data.y[:, 0], data.y[:, -1]], axis=1).T  # (2N, n)
        U = data.u.reshape(len(data), -1).T  # (T·M, n)
        # ker X from the SVD; the projected least-norm solve below
        _, sv, Vt = np.linalg.svd(X, full_matrices=True)
        rank = int(np.sum(sv > self.rtol * sv[0]))
        K = Vt[rank:].T  # (n, n - rank)
        UK = U @ K
        P = np.eye(U.shape[0]) - UK @ np.linalg.pinv(UK, rcond=self.rtol) if K.shape[1] else np.eye(U.shape[0])
        self._data = (X, P @ U, U)
        self._rank = rank
        return self

    def plan(self, y0: Any, yf: Any) -> Plan:
        """Data-driven minimum-energy controls from ``y0`` (B, N) to ``yf`` (B, N)."""
        y0, yf = prepare_tasks(self.system, y0, yf)
        if self._data is None:
            raise RuntimeError("DataDrivenMinimumEnergy has no data: call fit(data) first")
        start = time.perf_counter()
        X, PU, _ = self._data
        rhs = np.concatenate([y0, yf], axis=1).T  # (2N, B)
        alpha = np.linalg.lstsq(X, rhs, rcond=self.rtol)[0]
        u = (PU @ alpha).T.reshape(y0.shape[0], self.system.horizon, self.system.control_dim)
        resid = np.linalg.norm(X @ alpha - rhs, axis=0) / np.maximum(np.linalg.norm(rhs, axis=0), 1e-300)
        seconds = time.perf_counter() - start
        info = {
            "status": ["ok" if r < 1e-8 else "outside_data" for r in resid],
            "n_data": X.shape[1],
            "data_rank": self._rank,
            "solve_seconds": [seconds / y0.shape[0]] * y0.shape[0],
        }
        return Plan(u=u, y_pred=None, info=info)
