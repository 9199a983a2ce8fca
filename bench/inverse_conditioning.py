"""Why SEDC's open-loop plans miss on a system: the state plan or the inverse model?

For one system (default the cubic oscillator of the DMD-order table), train SEDC (or load a
saved model), plan the tasks open loop and take the plan apart:

* **plan**: target loss and energy of the plan's controls, re-simulated in the true system.
* **feasibility of the state plan**: per transition, the control ``u*_t = argmin_u
  ‖F(ŷ_t, u) − ŷ_{t+1}‖²`` (Gauss-Newton on the true one-step map ``F``) and its residual.
  A residual near zero means the diffusion model's states are dynamically consistent, and
  re-simulating the ``u*`` shows what the plan would reach with an exact inverse.
* **inverse model on the plan**: RMS of ``f_φ(ŷ_t, ŷ_{t+1}) − u*_t``, against its RMS on true
  transitions drawn like the training data.
* **inverse gain per state component**: RMS control error when true next states
  ``y_{t+1}`` get a perturbation ``ε N(0, 1)`` on component ``i`` only, divided by ε, beside
  the true sensitivity ``‖∂y_{t+1,i}/∂u‖`` and the gain of the least-squares inverse
  ``‖(∂y_{t+1}/∂u)⁺ e_i‖``. A gain far above the least-squares one means the model reads the
  control off a component the control hardly moves: tiny inconsistencies of a generated
  plan in that component become large control errors.

    python bench/inverse_conditioning.py                                   # oscillator_cubic
    python bench/inverse_conditioning.py --system oscillator_quadratic
    python bench/inverse_conditioning.py --save runs/ic                    # keep the model
    python bench/inverse_conditioning.py --load runs/ic/oscillator_cubic   # plan only

Defaults: 2000 training trajectories, preset cpu with 1000 diffusion and 1200 inverse steps
and no GSF (a shorter training than the report's `dmd-order` unit, which trains at the full
preset with GSF), 50 tasks, seed 0.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# This folder holds a file named like a package it measures: drop it from the import path.
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import numpy as np
import torch

import dynamics
import sedc
from dynamics.metrics import energy, target_loss


def best_controls(system: dynamics.ControlSystem, y_t: np.ndarray, y_next: np.ndarray, u: np.ndarray,
                  iters: int = 8, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on ``min_u ‖F(y_t, u) − y_next‖²`` per transition, from ``u``.

    ``y_t, y_next (K, N)``, ``u (K, M)``; returns ``u* (K, M)`` and the squared residual ``(K,)``.
    The Jacobian ``∂F/∂u (K, N, M)`` comes from forward differences of step ``h``."""
    step = lambda v: system.simulate(y_t, v[:, None, :])[:, -1]  # noqa: E731
    u = u.astype(np.float64).copy()
    for _ in range(iters):
        f0 = step(u)
        r = f0 - y_next
        J = np.stack([(step(u + h * np.eye(u.shape[1])[j]) - f0) / h for j in range(u.shape[1])], axis=-1)
        JtJ = np.einsum("kni,knj->kij", J, J) + 1e-12 * np.eye(u.shape[1])
        u -= np.linalg.solve(JtJ, np.einsum("kni,kn->ki", J, r)[..., None])[..., 0]
    return u, ((step(u) - y_next) ** 2).sum(-1)


def inverse_controls(model: sedc.SEDC, y_t: np.ndarray, y_next: np.ndarray) -> np.ndarray:
    """``f_φ(y_t, y_{t+1})`` of ``model``: ``(K, N), (K, N) -> (K, M)`` in physical units."""
    with torch.no_grad():
        f = lambda a: torch.as_tensor(a, dtype=torch.float32, device=model.device)  # noqa: E731
        return model.inverse_controls(f(y_t), f(y_next)).double().cpu().numpy()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="oscillator_cubic")
    p.add_argument("--train-size", type=int, default=2000)
    p.add_argument("--tasks", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--eps", type=float, default=5e-5, help="state perturbation of the gain test [state units]")
    p.add_argument("--save", help="save the trained model in FOLDER/<system>")
    p.add_argument("--load", help="plan with the model saved in FOLDER instead of training")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    system = dynamics.make(args.system)
    y0, yf = system.tasks(args.tasks, seed=args.seed)
    if args.load:
        model = sedc.SEDC.load(args.load, system)
        print(f"{args.system}: model loaded from {args.load}")
    else:
        data = system.dataset(args.train_size, seed=args.seed)  # drawn before the clock: the seconds are training only
        t0 = time.perf_counter()
        model = sedc.SEDC(system, preset="cpu", seed=args.seed, train_steps=1000, inverse_steps=1200, gsf_rounds=0,
                          quiet=True).fit(data)
        print(f"{args.system}: trained on {args.train_size} trajectories in {time.perf_counter() - t0:.0f} s")
        if args.save:
            model.save(os.path.join(args.save, args.system))

    plan = model.plan(y0, yf, execution="open-loop")
    B, T, M = plan.u.shape
    N = system.state_dim
    tl = target_loss(system.simulate(y0, plan.u)[:, -1], yf)
    print(f"  plan (open loop, {B} tasks): target loss {tl.mean():.3g}, energy {energy(plan.u, system.dt, system.dx).mean():.3g}")

    yp = plan.y_pred
    y_t, y_next, u_plan = yp[:, :-1].reshape(-1, N), yp[:, 1:].reshape(-1, N), plan.u.reshape(-1, M)
    u_star, res = best_controls(system, y_t, y_next, u_plan)
    u_star = u_star.reshape(B, T, M)
    tl_star = target_loss(system.simulate(y0, u_star)[:, -1], yf)
    print(f"  state plan: least-squares residual per transition {res.mean():.3g} [state units²]; its exact controls "
          f"reach target loss {tl_star.mean():.3g} at energy {energy(u_star, system.dt, system.dx).mean():.3g}")

    data = system.dataset(1000, seed=args.seed + 1)
    d_t, d_next, d_u = data.y[:, :-1].reshape(-1, N), data.y[:, 1:].reshape(-1, N), data.u.reshape(-1, M)
    rms_data = np.sqrt(np.mean((inverse_controls(model, d_t, d_next) - d_u) ** 2))
    rms_plan = np.sqrt(np.mean((u_plan - u_star.reshape(-1, M)) ** 2))
    print(f"  inverse model: control RMS error {rms_plan:.3g} on the plan's transitions, {rms_data:.3g} on true "
          f"transitions drawn like the data ({rms_plan / rms_data:.3g}×)")

    rng = np.random.default_rng(args.seed)
    k = rng.choice(len(d_t), size=min(4000, len(d_t)), replace=False)
    base = inverse_controls(model, d_t[k], d_next[k])
    h = 1e-6
    sens = np.stack([(system.simulate(d_t[k], (d_u[k] + h * np.eye(M)[j])[:, None, :])[:, -1] - d_next[k]) / h
                     for j in range(M)], axis=-1)  # (K, N, M): ∂y_{t+1}/∂u
    for i in range(N):
        dy = np.zeros_like(d_next[k])
        dy[:, i] = args.eps * rng.standard_normal(len(k))
        gain = np.sqrt(np.mean((inverse_controls(model, d_t[k], d_next[k] + dy) - base) ** 2)) / args.eps
        s = np.sqrt(np.mean(np.sum(sens[:, i, :] ** 2, axis=-1)))
        ls = np.sqrt(np.mean(np.sum(np.linalg.pinv(sens)[:, :, i] ** 2, axis=-1)))
        print(f"  y[{i}]: inverse gain {gain:.3g} control units per state unit; the control moves y[{i}] by {s:.3g} per "
              f"control unit; the least-squares inverse (pinv of ∂y_(t+1)/∂u) has gain {ls:.3g}")

if __name__ == "__main__":
    main()
