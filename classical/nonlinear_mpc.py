"""CasADi nonlinear MPC on the true model (multiple shooting, IPOPT)."""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from dynamics import ControlSystem, Plan, Plant, Trajectories, as_plant, energy, target_loss

from ._common import check_preset, check_seed, check_system, interrupts_kept, prepare_controls, prepare_path, prepare_tasks

#: IPOPT iteration cap per solve for each preset: SX models (ODE cards), MX models (burgers).
MAX_ITER = {"smoke": 30, "cpu": 300, "paper": 3000}
MAX_ITER_MX = {"smoke": 2, "cpu": 10, "paper": 100}


class NonlinearMPC:
    """Minimum-energy steering of ``y_{t+1} = F(y_t, u_t)`` (``F = system.casadi_step()``, the
    exact scheme of `simulate`) by direct multiple shooting and IPOPT.

    Each solve is the NLP over controls ``U = (u_0 … u_{T-1})`` and shooting states
    ``Y = (y_0 … y_T)``:

        minimise    Σ_t dt·dx ‖u_t‖²  [+ w_T · mean_i (y_T[i] - yf[i])²   if terminal="soft"]
        subject to  y_0 = y0,  y_{t+1} = F(y_t, u_t)  (t < T),
                    y_T = yf                          if terminal="hard" (default).

    No bounds on states or controls. Modes:

    * ``mode="open-loop"``: one solve per task over the whole horizon; the true-model optimum
      ("oracle"), against which data-driven methods are measured. ``y_pred`` is the solver's
      shooting-state trajectory (the true model's prediction of its own plan).
    * ``mode="receding"``: at every step ``t`` the problem from the measured state ``y_t`` over
      the remaining ``T - t`` intervals (shrinking horizon, fixed final time) is re-solved,
      primal-warm-started from the previous solution, its first control is applied to
      ``system`` (the plant) and the plant advances with `ControlSystem.step`. ``y_pred`` is
      the realised closed-loop trajectory. One NLP serves every step: a stage-activity
      parameter ``a_s ∈ {0, 1}`` turns the stages already passed into ``y_{s+1} = y_s``; their
      controls then act on nothing, so the cost sets them to zero. A failed re-solve keeps the
      previous plan (still the best available) and records the status. ``plan(..., plant=)``
      runs the loop in another plant than the model (a `dynamics.Plant` with noise, parameter
      mismatch or an impulse): the NLP keeps the model ``system``, the measured state comes
      from the plant.
    * ``window=H`` (receding only; needs ``plan(..., reference=ŷ)``, a state path (B, T+1, N)
      such as a diffusion plan): each re-solve at step ``t`` covers only the intervals
      ``t … t+H-1`` and ends on the reference, ``y_{t+H} = ŷ_{t+H}`` (hard) or penalised towards
      it (soft); once ``t + H ≥ T`` it ends on ``yf``. The same NLP serves: the stages after the
      window are inactive too (``a_s = 0``), so ``Y_T = Y_{t+H}`` carries the terminal
      condition. The path is the terminal reference of a shorter problem.

    Initial guess (both modes, first solve): ``u_init`` if given to `plan` (any plan, e.g.
    another method's), with the states ``y_init`` if given, else states simulated from
    ``u_init`` in the model; otherwise ``u = 10⁻³·ξ`` (``ξ`` standard
    normal from ``seed``; the small perturbation avoids the stationary point ``u = 0`` of
    systems whose inputs enter quadratically, such as ``nonaffine_mimo``) and states
    interpolated linearly from ``y0`` to ``yf``.

    IPOPT options: ``tol = 1e-10``, ``acceptable_tol = 1e-7``, ``max_iter`` from the preset
    (smoke 30, cpu 300, paper 3000; for MX models smoke 2, cpu 10, paper 100), exact Hessian for SX models (every ODE card; the NLP is
    kept as an MX graph that maps the SX step and its derivatives over the stages, far quicker
    to build than expanding it), the limited-memory (L-BFGS) Hessian for MX models
    (``burgers``, whose step folds 1000 Euler substeps and whose exact Hessian is too costly;
    there an IPOPT iteration is dominated by the 10 stage Jacobians through 1000 substeps
    each), MUMPS, no output.

    A failed solve does not raise: its IPOPT return status is recorded and the better (by the
    objective, re-simulated in ``system``) of the solver's last iterate and the initial guess
    is returned; a non-finite iterate is never returned.

    ``Plan.info``: ``status`` (per task, IPOPT's return status; for receding, the first
    non-success status among its steps or ``"Solve_Succeeded"``), ``success`` (per task),
    ``iterations`` (per task, summed over the receding steps), ``solve_seconds`` (per task),
    ``objective`` (per task, of the open-loop solve or of the first receding solve).

    Parameters
    ----------
    system : ControlSystem
        The true model and plant.
    mode : "open-loop" | "receding"
    terminal : "hard" | "soft"
    terminal_weight : float
        ``w_T`` of the soft terminal penalty (ignored for ``"hard"``).
    preset : "smoke" | "cpu" | "paper"
        Sets the IPOPT iteration cap (`MAX_ITER`, `MAX_ITER_MX`).
    seed : int
        Seed of the initial-guess perturbation.
    max_iter : int, optional
        Overrides the preset's iteration cap.
    window : int, optional
        Receding mode: intervals per re-solve, ending on `plan`'s ``reference`` (see above);
        None (default) solves the whole remaining horizon.
    """

    def __init__(
        self,
        system: ControlSystem,
        mode: str = "open-loop",
        terminal: str = "hard",
        terminal_weight: float = 1e4,
        preset: str = "cpu",
        seed: int = 0,
        max_iter: int | None = None,
        window: int | None = None,
    ) -> None:
        if mode not in ("open-loop", "receding"):
            raise ValueError(f"mode must be 'open-loop' or 'receding'; got {mode!r}")
        if terminal not in ("hard", "soft"):
            raise ValueError(f"terminal must be 'hard' or 'soft'; got {terminal!r}")
        if not terminal_weight > 0:
            raise ValueError(f"terminal_weight must be positive; got {terminal_weight!r}")
        self.system, self.mode, self.terminal = check_system(system, "NonlinearMPC"), mode, terminal
        self.terminal_weight = float(terminal_weight)
        self.preset, self.seed = check_preset(preset), check_seed(seed)
        self._max_iter = None if max_iter is None else int(max_iter)
        if window is not None and (isinstance(window, bool) or not isinstance(window, (int, np.integer)) or not 1 <= window <= system.horizon):
            raise ValueError(f"window must be an int in 1..{system.horizon} (the horizon) or None; got {window!r}")
        if window is not None and mode != "receding":
            raise ValueError("window needs mode='receding'")
        self.window = None if window is None else int(window)
        self._solver: Any = None

    # ------------------------------------------------------------------ NLP
    def _build(self) -> None:
        s = self.system
        N, M, T = s.state_dim, s.control_dim, s.horizon
        F = s.casadi_step()
        is_sx = F.is_a("SXFunction")
        self.max_iter = self._max_iter if self._max_iter is not None else (MAX_ITER if is_sx else MAX_ITER_MX)[self.preset]
        U = ca.MX.sym("U", M, T)
        Y = ca.MX.sym("Y", N, T + 1)
        p = ca.MX.sym("p", 2 * N + T)
        y0, yf, a = p[:N], p[N : 2 * N], p[2 * N :]
        Ynext = F.map(T)(Y[:, :T], U)
        A = ca.repmat(a.T, N, 1)
        g = [Y[:, 0] - y0, ca.vec(Y[:, 1:] - (A * Ynext + (1 - A) * Y[:, :T]))]
        J = s.dt * s.dx * ca.sumsqr(U)
        if self.terminal == "hard":
            g.append(Y[:, T] - yf)
        else:
            J = J + self.terminal_weight * ca.sumsqr(Y[:, T] - yf) / N
        nlp = {"x": ca.vertcat(ca.vec(U), ca.vec(Y)), "p": p, "f": J, "g": ca.vertcat(*g)}
        opts = {
            "print_time": False,
            "expand": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "tol": 1e-10,
                "acceptable_tol": 1e-7,
                "max_iter": self.max_iter,
                "hessian_approximation": "exact" if is_sx else "limited-memory",
            },
        }
        self._solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self._ng = int(nlp["g"].shape[0])

    def fit(self, data: Trajectories | None = None) -> "NonlinearMPC":
        """Model-based (the true model): nothing to learn; returns ``self``."""
        return self

    def _solve(self, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, dict[str, Any], float]:
        with interrupts_kept():  # IPOPT swallows Ctrl-C: raise it here instead of returning its point
            sol = self._solver(x0=x0, p=p, lbg=0.0, ubg=0.0)
        stats = self._solver.stats()
        return np.asarray(sol["x"]).ravel(), stats, float(sol["f"])

    def _split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.system
        M, N, T = s.control_dim, s.state_dim, s.horizon
        return x[: M * T].reshape(T, M), x[M * T :].reshape(T + 1, N)

    def _pack(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.concatenate([u.ravel(), y.ravel()])

    def _score(self, y0: np.ndarray, yf: np.ndarray, u: np.ndarray) -> float:
        """The NLP objective of ``u`` re-simulated in the plant (terminal violation weighted)."""
        if not np.all(np.isfinite(u)):
            return np.inf
        y = self.system.simulate(y0[None], u[None])
        if not np.all(np.isfinite(y)):
            return np.inf
        w = self.terminal_weight
        return float(energy(u[None], self.system.dt, self.system.dx)[0] + w * target_loss(y[:, -1], yf[None])[0])

    def _initial(self, y0: np.ndarray, yf: np.ndarray, u_init: np.ndarray | None, y_init: np.ndarray | None,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        s = self.system
        T = s.horizon
        if u_init is not None:
            y = y_init.copy() if y_init is not None else s.simulate(y0[None], u_init[None])[0]
            if np.all(np.isfinite(y)):
                y[0] = y0
                return u_init.copy(), y
        u = 1e-3 * rng.standard_normal((T, s.control_dim))
        w = np.linspace(0.0, 1.0, T + 1)[:, None]
        return u, (1 - w) * y0[None] + w * yf[None]

    # ------------------------------------------------------------------ plan
    def plan(self, y0: Any, yf: Any, u_init: Any = None, y_init: Any = None, reference: Any = None,
             plant: Plant | ControlSystem | None = None) -> Plan:
        """Controls steering each ``y0[b]`` (B, N) to ``yf[b]`` (B, N).

        ``u_init`` (B, T, M), optional: warm start from any plan; ``y_init`` (B, T+1, N),
        optional (with ``u_init``): its states as the first solve's shooting-state guess.
        ``reference`` (B, T+1, N): the path a ``window``-ed receding solve ends on. ``plant``
        (receding mode): what the loop runs in (default: the system; row b is the plant's task
        b). Returns `Plan` with ``u`` (B, T, M) float64 (for receding, the controls applied in
        closed loop).
        """
        y0, yf = prepare_tasks(self.system, y0, yf)
        B = y0.shape[0]
        s = self.system
        T, N, M = s.horizon, s.state_dim, s.control_dim
        if u_init is not None:
            u_init = prepare_controls(self.system, u_init, B)
        if y_init is not None:
            if u_init is None:
                raise ValueError("y_init needs u_init (the states of the controls it guesses)")
            y_init = prepare_path(y_init, (B, T + 1, N), "y_init")
        if self.window is not None:
            if reference is None:
                raise ValueError(f"window={self.window} needs plan(..., reference=) with a state path of shape {(B, T + 1, N)}")
            reference = prepare_path(reference, (B, T + 1, N), "reference")
        elif reference is not None:
            raise ValueError("reference needs window=H (the intervals a re-solve covers before it)")
        plant = as_plant(plant, s)
        if self._solver is None:
            self._build()
        rng = np.random.default_rng(self.seed)
        U = np.empty((B, T, M))
        Yp = np.empty((B, T + 1, N))
        info: dict[str, list[Any]] = {"status": [], "success": [], "iterations": [], "solve_seconds": [], "objective": []}
        for b in range(B):
            u0, y_guess = self._initial(y0[b], yf[b], None if u_init is None else u_init[b], None if y_init is None else y_init[b], rng)
            start = time.perf_counter()
            if self.mode == "open-loop":
                u, y, st = self._open_loop(y0[b], yf[b], u0, y_guess)
            else:
                u, y, st = self._receding(y0[b], yf[b], u0, y_guess, plant.tasks([b]), None if reference is None else reference[b])
            info["solve_seconds"].append(time.perf_counter() - start)
            U[b], Yp[b] = u, y
            for key in ("status", "success", "iterations", "objective"):
                info[key].append(st[key])
        return Plan(u=U, y_pred=Yp, info={**info, "mode": self.mode, "terminal": self.terminal, "window": self.window})

    def _params(self, y: np.ndarray, yf: np.ndarray, t: int, end: int | None = None) -> np.ndarray:
        """NLP parameters: start ``y``, terminal target ``yf`` and stage activity ``a_s = [t ≤ s < end]``."""
        steps = np.arange(self.system.horizon)
        a = ((steps >= t) & (steps < (self.system.horizon if end is None else end))).astype(float)
        return np.concatenate([y, yf, a])

    def _open_loop(self, y0: np.ndarray, yf: np.ndarray, u0: np.ndarray, y_guess: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        x, stats, f = self._solve(self._pack(u0, y_guess), self._params(y0, yf, 0))
        u, y = self._split(x)
        if not stats["success"] and self._score(y0, yf, u0) < self._score(y0, yf, u):
            u, y = u0, self.system.simulate(y0[None], u0[None])[0]
        if not np.all(np.isfinite(u)):
            u, y = u0, self.system.simulate(y0[None], u0[None])[0]
        st = {"status": stats["return_status"], "success": bool(stats["success"]), "iterations": int(stats["iter_count"]), "objective": f}
        return u, y, st

    def _receding(self, y0: np.ndarray, yf: np.ndarray, u0: np.ndarray, y_guess: np.ndarray, plant: Plant,
                  reference: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        s = self.system
        T = s.horizon
        u_plan, y_plan = u0.copy(), y_guess.copy()
        y = y0.copy()
        applied = np.empty((T, s.control_dim))
        realised = np.empty((T + 1, s.state_dim))
        realised[0] = y
        status, ok, iters, first_f = "Solve_Succeeded", True, 0, np.nan
        for t in range(T):
            y_plan[: t + 1] = y
            u_plan[:t] = 0.0
            end, target = T, yf
            if self.window is not None and reference is not None and t + self.window < T:
                end, target = t + self.window, reference[t + self.window]
                y_plan[end:] = y_plan[end]  # the inactive stages after the window hold the terminal state
            x, stats, f = self._solve(self._pack(u_plan, y_plan), self._params(y, target, t, end))
            iters += int(stats["iter_count"])
            if t == 0:
                first_f = f
            u_new, y_new = self._split(x)
            if stats["success"] and np.all(np.isfinite(x)):
                u_plan, y_plan = u_new, y_new
                if end < T:  # beyond the window, keep the reference's path as the next guess
                    u_plan[end:], y_plan[end + 1 :] = u0[end:], reference[end + 1 :]
            elif t == 0 and end == T and self._score(y0, yf, u_new) < self._score(y0, yf, u_plan):
                u_plan, y_plan = u_new, y_new
            # otherwise keep the previous (shifted) plan: the best controls available
            if not stats["success"] and ok:
                status, ok = stats["return_status"], False
            if not np.all(np.isfinite(u_plan[t])):
                u_plan[t] = 0.0
            applied[t] = u_plan[t]
            with np.errstate(all="ignore"):
                y = np.asarray(plant.step(y[None], applied[t][None], t))[0]
            if not np.all(np.isfinite(y)):
                applied[t:] = 0.0
                realised[t + 1 :] = np.nan
                status, ok = "plant_diverged", False
                break
            realised[t + 1] = y
        return applied, realised, {"status": status, "success": ok, "iterations": iters, "objective": first_f}

