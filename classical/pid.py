"""Per-channel PID with anti-windup and derivative on the measurement."""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from dynamics import ControlSystem, LinearSystem, Plan, Plant, Trajectories, as_plant, energy, target_loss

from ._common import Linearizer, advance, check_data, check_preset, check_seed, check_system, prepare_tasks

#: Tuning sizes per preset: (training tasks, ω grid points, ζ values, κ values).
TUNING = {"smoke": (4, 4, (0.0, 0.7), (0.0,)), "cpu": (16, 7, (0.0, 0.35, 0.7, 1.0, 1.5), (0.0, 0.05, 0.2)), "paper": (64, 11, (0.0, 0.35, 0.7, 1.0, 1.5), (0.0, 0.02, 0.05, 0.1, 0.2))}


def _check_gains(gains: Any) -> tuple[float, float, float]:
    """``(Kp, Ki, Kd)``: three finite numbers >= 0, else ValueError naming what came."""
    try:
        values = tuple(float(g) for g in gains)
    except (TypeError, ValueError):
        raise ValueError(f"PID gains must be (Kp, Ki, Kd), three finite numbers >= 0; got {gains!r}") from None
    if len(values) != 3 or not all(np.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"PID gains must be (Kp, Ki, Kd), three finite numbers >= 0; got {gains!r}")
    return values  # type: ignore[return-value]


def _check_limit(u_limit: Any, M: int) -> np.ndarray:
    """A positive limit (a number or one per control; ``inf`` for none) as an (M,) array."""
    try:
        lim = np.broadcast_to(np.asarray(u_limit, dtype=float), (M,)).copy()
    except (TypeError, ValueError):
        raise ValueError(f"PID u_limit must be a positive number or {M} of them (inf: no limit); got {u_limit!r}") from None
    if np.isnan(lim).any() or (lim <= 0).any():
        raise ValueError(f"PID u_limit must be a positive number or {M} of them (inf: no limit); got {u_limit!r}")
    return lim


class PID:
    """Discrete PID on the controlled coordinates, tuned on training tasks.

    **Structure** (fixed at construction from the linearization of ``f`` at the origin,
    ``A_c = ∂f/∂y``, ``B_c = ∂f/∂u`` at ``y = 0, u = 0``, an equilibrium of every card):
    the actuated state components are the rows of ``B_c`` that are not zero.

    * If every component is actuated (``kuramoto``, ``burgers``), the measured outputs are the
      whole state, ``q = y``, and the loop commands a rate ``v ≈ dq/dt``, realised as
      ``u = G v`` with ``G = B_c⁺``.
    * Otherwise (``pendulum``, the oscillators, ``swing39``, ``rank_deficient``) the outputs
      are the unactuated "position" components ``q = y[P]``, whose second derivative the
      controls drive through the actuated "velocity" components: ``q̈ ≈ K B_c[R] u`` with
      ``K = A_c[P, R]``; the loop commands ``v ≈ q̈`` and ``u = G v``, ``G = (K B_c[R])⁺``
      (least norm, so ``rank_deficient`` gets ``u1 = u2``).

    A system whose controls do not act at the origin to first order (``nonaffine_mimo``,
    where they enter as ``u1² - u2²``) raises ``ValueError``: a linear feedback cannot steer it.

    **Law** at step ``t`` (per output channel ``j``, reference ``r = q(yf)``, ``e = r - q_t``):

        I_j ← I_j + dt e_j            (only while no control saturates: conditional integration)
        v_j = Kp e_j + Ki I_j - Kd (q_t,j - q_{t-1,j}) / dt     (derivative on the measurement;
                                                                  0 at t = 0)
        u_t = clip(G v, -u_limit, u_limit)

    ``u_limit`` (per control) defaults to 10 × the largest ``|u|`` in the training data.

    **Tuning** (`fit`, on training tasks only: ``y0 = data.y[i, 0]``, ``yf = data.y[i, -1]``
    for ``n`` rows drawn with ``seed``): gains are parametrised by a natural frequency ``ω``, a
    damping ``ζ`` and an integral ratio ``κ`` — second-order outputs
    ``Kp = ω², Kd = 2ζω, Ki = κω³``; first-order outputs ``Kp = ω, Kd = ζ, Ki = κω²`` — and
    chosen by a coarse-to-fine grid search minimising, over the closed-loop runs of the
    training tasks in ``system``,

        mean_tasks [ target_loss(y_T, yf) + ρ · J(u) ],   ρ = ``energy_weight`` (default 1e-3).

    The coarse grid has ``ω`` log-spaced on ``[1/t_f, 1/dt]`` (``t_f = T dt``) and the preset's
    ``ζ``, ``κ`` values; the fine grid multiplies the best ``ω`` and ``ζ`` by
    ``2^{-1/2}, 1, 2^{1/2}``. Preset sizes (tasks, ω points, ζ values, κ values): smoke (4, 4,
    2, 1), cpu (16, 7, 5, 3), paper (64, 11, 5, 5). Gains may instead be given as
    ``gains=(Kp, Ki, Kd)``, three finite numbers >= 0, and `fit` then only sets ``u_limit``.
    Bad input (other gains, a non-positive ``u_limit``, training data with NaN, a python-control
    model in place of a `dynamics.ControlSystem`) raises ``ValueError`` at once.

    ``plan`` runs the loop against ``system`` (the plant; ``plan(..., plant=)`` runs it in another,
    e.g. a `dynamics.Plant` with noise or mismatch): ``Plan.u`` (B, T, M) the applied
    controls, ``y_pred`` (B, T+1, N) the realised trajectory; ``info``: ``status`` per task
    (``"ok"``, ``"saturated"`` when the limit was hit, ``"plant_diverged"``), ``gains``,
    ``solve_seconds``.
    """

    def __init__(
        self,
        system: ControlSystem,
        gains: tuple[float, float, float] | None = None,
        u_limit: float | np.ndarray | None = None,
        energy_weight: float = 1e-3,
        preset: str = "cpu",
        seed: int = 0,
    ) -> None:
        self.system = check_system(system, "PID")
        self.preset, self.seed = check_preset(preset), check_seed(seed)
        if isinstance(energy_weight, bool) or not isinstance(energy_weight, (int, float)) or not np.isfinite(energy_weight) or energy_weight < 0:
            raise ValueError(f"PID energy_weight must be a finite number >= 0; got {energy_weight!r}")
        self.energy_weight = float(energy_weight)
        self.gains = None if gains is None else _check_gains(gains)
        self.u_limit = None if u_limit is None else _check_limit(u_limit, system.control_dim)
        N, M = system.state_dim, system.control_dim
        if isinstance(system, LinearSystem):
            A, B = system.A, system.B
        else:
            _, A, B = Linearizer(system).continuous(np.zeros(N), np.zeros(M))
        scale = np.abs(B).max()
        if not scale > 0:
            raise ValueError(
                f"PID cannot act on {system.name}: the controls have no first-order effect at the origin "
                "(∂f/∂u = 0, e.g. inputs entering quadratically); use NonlinearMPC"
            )
        act = np.abs(B).max(axis=1) > 1e-9 * scale
        if act.all():
            self.order, self.outputs = 1, np.arange(N)
            self.G = np.linalg.pinv(B)
        else:
            self.order, self.outputs = 2, np.flatnonzero(~act)
            KB = A[np.ix_(~act, act)] @ B[act]
            if not np.abs(KB).max() > 1e-9 * scale:
                raise ValueError(f"PID cannot act on {system.name}: the controls do not reach the unactuated coordinates at relative degree 2")
            self.G = np.linalg.pinv(KB)

    # ------------------------------------------------------------------ loop
    def _gains(self, omega: np.ndarray, zeta: np.ndarray, kappa: np.ndarray) -> np.ndarray:
        if self.order == 2:
            return np.stack([omega**2, kappa * omega**3, 2 * zeta * omega], axis=-1)
        return np.stack([omega, kappa * omega**2, zeta], axis=-1)

    def _loop(self, y0: np.ndarray, yf: np.ndarray, K: np.ndarray, plant: Plant | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closed loop for rows ``y0``, ``yf`` (B, N) with per-row gains ``K`` (B, 3) in ``plant``
        (default: the system)."""
        s = self.system
        plant = as_plant(plant, s)
        B, T = y0.shape[0], s.horizon
        lim = self.u_limit if self.u_limit is not None else np.full(s.control_dim, np.inf)
        r = yf[:, self.outputs]
        integ = np.zeros_like(r)
        y = y0.copy()
        q_prev = y[:, self.outputs].copy()
        U = np.zeros((B, T, s.control_dim))
        Y = np.empty((B, T + 1, s.state_dim))
        Y[:, 0] = y
        sat = np.zeros(B, dtype=bool)
        alive = np.ones(B, dtype=bool)
        kp, ki, kd = K[:, 0:1], K[:, 1:2], K[:, 2:3]
        for t in range(T):
            q = y[:, self.outputs]
            e = r - q
            deriv = (q - q_prev) / s.dt
            trial = integ + s.dt * e
            v = kp * e + ki * trial - kd * deriv
            u_raw = v @ self.G.T
            saturating = np.any(np.abs(u_raw) > lim, axis=1)
            integ = np.where(saturating[:, None], integ, trial)
            v = kp * e + ki * integ - kd * deriv
            u = np.clip(v @ self.G.T, -lim, lim)
            u[~alive] = 0.0
            sat |= saturating
            U[:, t] = u
            q_prev = q
            y, ok = advance(plant, y, u, t)
            alive &= ok
            Y[:, t + 1] = np.where(alive[:, None], y, np.nan)
        return U, Y, np.stack([sat, ~alive], axis=1)

    def _cost(self, U: np.ndarray, Y: np.ndarray, yf: np.ndarray) -> np.ndarray:
        with np.errstate(all="ignore"):
            c = target_loss(Y[:, -1], yf) + self.energy_weight * energy(U, self.system.dt, self.system.dx)
        return np.where(np.isfinite(c), c, np.inf)

    def _search(self, y0: np.ndarray, yf: np.ndarray, cands: list[tuple[float, float, float]]) -> tuple[tuple[float, float, float], float]:
        n = y0.shape[0]
        C = np.asarray(cands)
        K = np.repeat(self._gains(C[:, 0], C[:, 1], C[:, 2]), n, axis=0)
        U, Y, _ = self._loop(np.tile(y0, (len(C), 1)), np.tile(yf, (len(C), 1)), K)
        cost = self._cost(U, Y, np.tile(yf, (len(C), 1))).reshape(len(C), n).mean(axis=1)
        best = int(np.argmin(cost))
        return cands[best], float(cost[best])

    # ------------------------------------------------------------------ API
    def fit(self, data: Trajectories) -> "PID":
        """Set ``u_limit`` from ``data`` and, unless gains were given, tune them on its tasks."""
        data = check_data(self.system, data, "PID.fit", full_horizon=True)
        s = self.system
        if self.u_limit is None:
            self.u_limit = 10.0 * np.abs(data.u).max(axis=(0, 1))
            self.u_limit[self.u_limit == 0] = np.inf
        self.tuning_cost = None
        if self.gains is None:
            n_tasks, n_omega, zetas, kappas = TUNING[self.preset]
            rng = np.random.default_rng(self.seed)
            idx = np.sort(rng.choice(len(data), size=min(n_tasks, len(data)), replace=False))
            y0, yf = data.y[idx, 0], data.y[idx, -1]
            tf = s.horizon * s.dt
            omegas = np.geomspace(1.0 / tf, 1.0 / s.dt, n_omega)
            best, _ = self._search(y0, yf, list(itertools.product(omegas, zetas, kappas)))
            f = (2 ** -0.5, 1.0, 2**0.5)
            fine = [(best[0] * a, best[1] * b, best[2]) for a in f for b in f]
            best, cost = self._search(y0, yf, fine)
            self.tuned = {"omega": best[0], "zeta": best[1], "kappa": best[2], "cost": cost}
            self.gains = tuple(float(g) for g in self._gains(*(np.asarray([v]) for v in best))[0])
        return self

    def plan(self, y0: Any, yf: Any, plant: Plant | ControlSystem | None = None) -> Plan:
        """Run the PID loop from each ``y0[b]`` (B, N) towards ``yf[b]`` (B, N) in the plant
        (``plant``, default the system; row b is the plant's task b)."""
        y0, yf = prepare_tasks(self.system, y0, yf)
        plant = as_plant(plant, self.system)
        if self.gains is None:
            raise RuntimeError("PID has no gains: call fit(data) first or pass gains=(Kp, Ki, Kd)")
        start = time.perf_counter()
        K = np.tile(np.asarray(self.gains, dtype=float), (y0.shape[0], 1))
        U, Y, flags = self._loop(y0, yf, K, plant)
        seconds = time.perf_counter() - start
        status = ["plant_diverged" if dead else ("saturated" if sat else "ok") for sat, dead in flags]
        info = {"status": status, "gains": {"Kp": self.gains[0], "Ki": self.gains[1], "Kd": self.gains[2]}, "solve_seconds": [seconds / y0.shape[0]] * y0.shape[0]}
        return Plan(u=U, y_pred=Y, info=info)
