"""SEDC warm-starting MPC: a diffusion plan as the initial guess and terminal reference.

`SEDCMPC` plans every task open loop with SEDC (``sedc.SEDC``, the `sedc` method), then runs a
receding-horizon MPC in closed loop from the measured state, seeded with that plan:

* the first solve starts from the plan's controls ``û`` (and, for the true-model MPC, its
  generated states ``ŷ`` as the shooting-state guess, in place of states interpolated from
  ``y0`` to ``yf``);
* with a ``window`` ``H``, each solve at step ``t`` covers only the intervals ``t … t+H-1`` and
  ends on the plan's state ``ŷ_{t+H}``: the plan's remaining path is the terminal reference of a
  shorter problem (``yf`` once ``t + H ≥ T``). Without a window each solve covers the whole
  remaining horizon to ``yf``, and the plan serves only as the warm start.

Two models: ``model="true"`` runs `classical.NonlinearMPC` in
receding mode on the nominal model (``nmpc``'s IPOPT, hard terminal), ``model="learned"`` runs
`classical.LearnedMPC` (``learned-mpc``'s residual MLP fitted to the same data, its L-BFGS).

Decisions named here: the window is ``ceil(T / 4)`` intervals by default (kuramoto 4 of 15,
pendulum 32 of 128), long enough for each solve to reach its reference in a controllable
system and short enough that a solve is a quarter of the full problem; ``window=None`` is the
warm start alone (method ``sedc-mpc-full``), which separates what the warm start does from
what the shorter problem does. The SEDC plan is computed once per task, from ``y0``; it is not
replanned. What the method knows of the plant: for ``model="learned"`` only the data (as
``sedc`` and ``learned-mpc``); for ``model="true"`` the nominal model, as ``nmpc``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

import dynamics

MODELS = ("true", "learned")


def default_window(system: dynamics.ControlSystem) -> int:
    """The default window ``ceil(T / 4)`` intervals of a system with horizon ``T``."""
    return max(1, math.ceil(system.horizon / 4))


class SEDCMPC:
    """SEDC's open-loop plan warm-starting receding-horizon MPC (module docstring).

    Parameters
    ----------
    system : dynamics.ControlSystem
        The nominal model; the default plant.
    model : "true" | "learned"
        The MPC's prediction model: the nominal true model (`classical.NonlinearMPC`) or the
        forward model fitted to the data (`classical.LearnedMPC`).
    window : int | None | "auto"
        Intervals per solve, ending on the plan's states; ``"auto"``: `default_window`; None:
        the whole remaining horizon (warm start only).
    preset, seed : str, int
        Of both parts.
    budget : dict, optional
        `sedc.SEDCConfig` fields replacing the preset's in the SEDC part.
    planner, mpc : optional
        Already built (or fitted) parts to use in place of building them; `fit` then fits
        only those that are not fitted yet.
    """

    def __init__(self, system: dynamics.ControlSystem, model: str = "true", window: int | str | None = "auto",
                 preset: str = "cpu", seed: int = 0, budget: dict[str, Any] | None = None,
                 planner: Any = None, mpc: Any = None) -> None:
        import classical
        import sedc

        if model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}; got {model!r}")
        if window == "auto":
            window = default_window(system)
        self.system, self.model, self.window = system, model, window
        self.preset, self.seed = preset, seed
        self.planner = planner if planner is not None else sedc.from_name("sedc", system, preset=preset, seed=seed, budget=budget)
        if mpc is None:
            if model == "true":
                mpc = classical.NonlinearMPC(system, mode="receding", preset=preset, seed=seed, window=window)
            else:
                mpc = classical.LearnedMPC(system, preset=preset, seed=seed, window=window)
        elif getattr(mpc, "window", None) != window:
            raise ValueError(f"mpc has window {getattr(mpc, 'window', None)!r}, expected {window!r}")
        self.mpc = mpc

    def fit(self, data: dynamics.Trajectories) -> "SEDCMPC":
        """Train SEDC on ``data`` (and, for ``model="learned"``, the MPC's forward model) unless
        already fitted; returns ``self``."""
        if not getattr(self.planner, "fitted", False):
            self.planner.fit(data)
        if self.model == "learned" and getattr(self.mpc, "model", None) is None:
            self.mpc.fit(data)
        return self

    def training_key(self) -> str:
        """The SEDC part's `sedc.SEDC.training_key`: the harness trains ``sedc`` and the
        ``sedc-mpc`` forms once (`harness.run_method`)."""
        return self.planner.training_key()

    def adopt(self, other: Any) -> "SEDCMPC":
        """Take the trained SEDC weights of ``other`` (an `sedc.SEDC` or an `SEDCMPC` with the same
        training key); returns ``self``."""
        self.planner.adopt(other.planner if isinstance(other, SEDCMPC) else other)
        return self

    def shared_model(self) -> Any:
        """What others may adopt from this method's training: the SEDC model."""
        return self.planner

    def fit_rest(self, data: dynamics.Trajectories) -> "SEDCMPC":
        """After `adopt`: fit what SEDC's training does not hold (the learned MPC's forward model)."""
        if self.model == "learned" and getattr(self.mpc, "model", None) is None:
            self.mpc.fit(data)
        return self

    def plan(self, y0: Any, yf: Any, plant: dynamics.Plant | dynamics.ControlSystem | None = None,
             diffusion_plan: dynamics.Plan | None = None) -> dynamics.Plan:
        """Closed-loop controls (B, T, M) from ``y0`` (B, N) towards ``yf`` (B, N) in ``plant``
        (default: the system; row b is the plant's task b).

        ``diffusion_plan``: SEDC's open-loop `Plan` of these tasks if already made (it does not
        depend on the plant); otherwise it is sampled here. ``info``: the MPC's (``status``,
        ``iterations``, ``solve_seconds`` …) plus ``sedc_seconds`` (the diffusion plan's time,
        per call) and ``window``."""
        start = time.perf_counter()
        p = diffusion_plan if diffusion_plan is not None else self.planner.plan(y0, yf, execution="open-loop")
        sedc_seconds = float(p.info.get("plan_seconds", time.perf_counter() - start)) if diffusion_plan is not None else time.perf_counter() - start
        u_plan, y_plan = np.array(p.u, dtype=np.float64), np.array(p.y_pred, dtype=np.float64)
        bad = ~(np.isfinite(u_plan).all(axis=(1, 2)) & np.isfinite(y_plan).all(axis=(1, 2)))
        if bad.any():  # a task SEDC could not plan: the MPC starts it cold (u = 0, states interpolated)
            y0n, yfn = (np.asarray(self.system.check_states(np.asarray(a, dtype=np.float64)), dtype=np.float64)
                        for a in (y0, yf))
            w = np.linspace(0.0, 1.0, self.system.horizon + 1)[None, :, None]
            u_plan[bad] = 0.0
            y_plan[bad] = ((1 - w) * y0n[:, None] + w * yfn[:, None])[bad]
        reference = y_plan if self.window is not None else None
        if self.model == "true":
            q = self.mpc.plan(y0, yf, u_init=u_plan, y_init=y_plan, reference=reference, plant=plant)
        else:
            q = self.mpc.plan(y0, yf, plant=plant, u_init=u_plan, reference=reference)
        info = dict(q.info)
        info.update(sedc_seconds=sedc_seconds, window=self.window, sedc_status=p.info.get("status"))
        return dynamics.Plan(u=q.u, y_pred=q.y_pred, info=info)

    def __repr__(self) -> str:
        return f"SEDCMPC({self.system.name}, model={self.model!r}, window={self.window!r}, preset={self.preset!r})"


#: Method names: (model, window) of each form.
FORMS: dict[str, tuple[str, str | None]] = {
    "sedc-mpc": ("true", "auto"),
    "sedc-mpc-full": ("true", None),
    "sedc-mpc-learned": ("learned", "auto"),
}
