"""Why PID ends where it does on a system: its tuned gains against doing nothing.

`classical.PID` is a set-point regulator: it pulls the measured outputs ``q = y[P]`` towards
``q(yf)`` and damps their rate. The toolkit's tasks are the end states of held-out data
trajectories, which need not be set-points the plant can hold (on the pendulum they are
states the falling pendulum passes through, with a velocity). This script fits PID exactly
as the main comparison does (``system.dataset(n, seed)`` with the main comparison's
default size, preset ``cpu``'s tuning grid) and prints

* the tuned ``ω, ζ, κ`` and gains, and where ``ω`` sits on the tuning grid
  ``[1/t_f, 1/dt]`` (at its lower end: the tuning wants less gain than the grid offers);
* the tuning cost ``mean[target_loss + ρ J]`` on the training tasks against zero control's;
* on the test tasks (``system.tasks(n, seed)``), target loss of PID and of zero control,
  each split into its per-state-component shares (``target_loss`` is the mean over
  components of ``(y_T - yf)²``, so the shares add up to it);
* the mean ``|yf|`` per component: how far the targets lie from a set-point at rest.

    python bench/pid_tuning.py                      # pendulum
    python bench/pid_tuning.py --system swing39 --tasks 50
"""

from __future__ import annotations

import argparse
import os
import sys

# This folder holds a file named like a package it measures: drop it from the import path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np

import dynamics
from classical.pid import PID, TUNING
from comparisons.executors import set_threads
from comparisons.experiments import default_train_size
from dynamics.metrics import evaluate


def shares(y_T: np.ndarray, yf: np.ndarray) -> np.ndarray:
    """Per-component share of the target loss: ``mean_b (y_T - yf)²[b, i] / N``, shape (N,)."""
    return ((y_T - yf) ** 2).mean(axis=0) / yf.shape[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--system", default="pendulum")
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch and BLAS threads (comparisons.executors.set_threads; default 1)")
    args = p.parse_args()
    set_threads(args.threads)

    s = dynamics.make(args.system)
    n = default_train_size(s, "cpu")
    data = s.dataset(n, seed=args.seed)
    pid = PID(s, preset="cpu", seed=args.seed).fit(data)
    tf = s.horizon * s.dt
    t = pid.tuned
    print(f"{args.system}: {n} training trajectories; tuned ω = {t['omega']:.3g} (grid [{1 / tf:.3g}, {1 / s.dt:.3g}]), "
          f"ζ = {t['zeta']:.3g}, κ = {t['kappa']:.3g}; gains Kp, Ki, Kd = {', '.join(f'{g:.3g}' for g in pid.gains)}")

    rng = np.random.default_rng(args.seed)  # the training tasks PID.fit drew
    idx = np.sort(rng.choice(len(data), size=min(TUNING["cpu"][0], len(data)), replace=False))
    zero_train = evaluate(s, data.y[idx, 0], data.y[idx, -1], np.zeros((len(idx), s.horizon, s.control_dim)))
    print(f"tuning cost on its {len(idx)} training tasks: PID {t['cost']:.3g}, zero control {zero_train['target_loss'].mean():.3g}")

    y0, yf = s.tasks(args.tasks, seed=args.seed)
    plan = pid.plan(y0, yf)
    ev = evaluate(s, y0, yf, plan.u)
    ev0 = evaluate(s, y0, yf, np.zeros((args.tasks, s.horizon, s.control_dim)))
    print(f"test tasks ({args.tasks}): target loss PID {ev['target_loss'].mean():.3g} at energy {ev['energy'].mean():.3g}; "
          f"zero control {ev0['target_loss'].mean():.3g}")
    width = min(s.state_dim, 8)
    print("per component (first " + str(width) + "):")
    print("  PID share      " + " ".join(f"{v:9.3g}" for v in shares(ev["y"][:, -1], yf)[:width]))
    print("  zero share     " + " ".join(f"{v:9.3g}" for v in shares(ev0["y"][:, -1], yf)[:width]))
    print("  mean |yf|      " + " ".join(f"{v:9.3g}" for v in np.abs(yf).mean(axis=0)[:width]))


if __name__ == "__main__":
    main()
