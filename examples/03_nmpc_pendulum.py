# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 3. Nonlinear MPC on the pendulum with CasADi
#
# The pendulum `θ'' = (g/L) sin θ − (μ/L) θ' + u/(m L²)` is steered from `y0` to `yf` in
# `T = 128` intervals of `dt = 0.01 s` with the least energy `J = Σ_t dt u_t²`.
# `classical.NonlinearMPC` writes this as a nonlinear program over the controls and the
# shooting states (direct multiple shooting, the RK4 step of the simulator as the
# defect constraint, the target as a hard terminal constraint) and solves it with IPOPT.
#
# * open loop: one solve per task, the true-model optimum;
# * receding horizon: the problem is re-solved at every step from the measured state over
#   the remaining intervals, warm-started from the previous solution; only the first control
#   of each solve is applied.
#
# On a perfect model both give the same controls (Bellman's principle of optimality); the
# receding loop costs one solve per step. Its value shows when the model is wrong: here the
# controller's model is the nominal pendulum while the real one is heavier and has more
# friction.
#
# Run: `python examples/03_nmpc_pendulum.py [--smoke] [--out FOLDER]`

# %%
import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import classical  # noqa: E402
import dynamics  # noqa: E402
from comparisons.plots import save_figure  # noqa: E402

torch.set_num_threads(1)
parser = argparse.ArgumentParser(description="Nonlinear MPC on the pendulum with CasADi")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"
n_tasks = 3 if args.smoke else 20

# %% [markdown]
# ## Open loop against receding horizon on the true model

# %%
pendulum = dynamics.make("pendulum")
T, dt = pendulum.horizon, pendulum.dt
y0, yf = pendulum.tasks(n_tasks, seed=0)
oracle = classical.NonlinearMPC(pendulum, mode="open-loop", preset=preset)
receding = classical.NonlinearMPC(pendulum, mode="receding", preset=preset)
ol = oracle.plan(y0, yf)
rh = receding.plan(y0, yf)
ev_ol = dynamics.evaluate(pendulum, y0, yf, ol.u)
ev_rh = dynamics.evaluate(pendulum, y0, yf, rh.u)
t_ol, t_rh = np.array(ol.info["solve_seconds"]), np.array(rh.info["solve_seconds"])
print(f"pendulum: T = {T} intervals of dt = {dt} s; {n_tasks} test tasks of the card; IPOPT preset {preset} "
      f"(max_iter {oracle.max_iter})")
for name, plan, ev, ts in (("open loop", ol, ev_ol, t_ol), ("receding ", rh, ev_rh, t_rh)):
    ok = sum(plan.info["success"])
    print(f"  {name}: target loss {ev['target_loss'].mean():.2e} (max {ev['target_loss'].max():.1e}), "
          f"energy {ev['energy'].mean():.5f} N²m²s, solved {ok}/{n_tasks}, "
          f"IPOPT iterations {np.mean(plan.info['iterations']):.1f} per task, solve time {1e3 * ts.mean():.1f} ms per task")
gap = np.abs(rh.u - ol.u).max()
print(f"  max |u_receding − u_open-loop| = {gap:.2e} N m; energy ratio receding/open loop "
      f"{(ev_rh['energy'] / ev_ol['energy']).mean():.6f}")
print(f"  receding: {T} solves per task, {1e3 * t_rh.mean() / T:.2f} ms per solve, "
      f"{np.mean(rh.info['iterations']) / T:.3f} IPOPT iterations per solve (warm start); "
      f"{t_rh.mean() / t_ol.mean():.0f}× the open-loop time")

# %% [markdown]
# ## A wrong model: the real pendulum is heavier and has more friction
#
# `NonlinearMPC` builds its NLP from `system.casadi_step()` and, in receding mode, advances
# the plant with `system.step`. A plant object whose CasADi step is the nominal model's
# gives an MPC that plans with the nominal model and acts on the real pendulum.

# %%
true_params = {"m": 1.3, "mu": 0.3}


class RealPendulum(dynamics.Pendulum):
    """The real pendulum (``true_params``); its CasADi step is the nominal model's."""

    def __init__(self, model: dynamics.ControlSystem, **params: float) -> None:
        super().__init__(**params)
        self._model = model

    def casadi_step(self):  # the controller's model, not the plant
        return self._model.casadi_step()


real = RealPendulum(pendulum, **true_params)
plant = dynamics.make("pendulum", **true_params)
ev_ol_real = dynamics.evaluate(plant, y0, yf, ol.u)
rh_real = classical.NonlinearMPC(real, mode="receding", preset=preset).plan(y0, yf)
ev_rh_real = dynamics.evaluate(plant, y0, yf, rh_real.u)
ideal = classical.NonlinearMPC(plant, mode="open-loop", preset=preset).plan(y0, yf)
ev_ideal = dynamics.evaluate(plant, y0, yf, ideal.u)
print(f"real pendulum m = {true_params['m']} kg, μ = {true_params['mu']} (model: m = {pendulum.m} kg, μ = {pendulum.mu}):")
print(f"  open-loop plan of the nominal model: target loss {ev_ol_real['target_loss'].mean():.2e}, "
      f"energy {ev_ol_real['energy'].mean():.5f} N²m²s")
print(f"  receding horizon, nominal model    : target loss {ev_rh_real['target_loss'].mean():.2e}, "
      f"energy {ev_rh_real['energy'].mean():.5f} N²m²s")
print(f"  open loop with the true model      : target loss {ev_ideal['target_loss'].mean():.2e}, "
      f"energy {ev_ideal['energy'].mean():.5f} N²m²s (the reference)")
print(f"  receding horizon cuts the target loss by {ev_ol_real['target_loss'].mean() / ev_rh_real['target_loss'].mean():.0f}×")

# %% [markdown]
# ## Solve time against the number of shooting intervals
#
# The final time `t_f = 1.28 s` is kept and `dt = t_f / T` varied: the NLP has `(T + 1) N + T M`
# unknowns (the states at all T + 1 points and the controls of the T intervals: `3 T + 2` for
# the pendulum, N = 2, M = 1) and `(T + 2) N` equality constraints (start, T defects, target),
# and IPOPT's sparse factorisation keeps the time per iteration roughly linear in `T`.

# %%
horizons = [32, 64] if args.smoke else [32, 64, 128, 256, 512]
tf = T * dt
times, iters = [], []
for H in horizons:
    sys_h = dynamics.make("pendulum", dt=tf / H, horizon=H)
    p = classical.NonlinearMPC(sys_h, mode="open-loop", preset=preset).plan(y0, yf)
    times.append(float(np.mean(p.info["solve_seconds"])))
    iters.append(float(np.mean(p.info["iterations"])))
print("T      dt [s]     open-loop solve [ms]   IPOPT iterations")
for H, s_, it in zip(horizons, times, iters):
    print(f"{H:4d}   {tf / H:.5f}   {1e3 * s_:12.2f}          {it:6.1f}")
slope = np.polyfit(np.log(horizons), np.log(times), 1)[0]
print(f"log-log slope of solve time against T: {slope:.2f}")

# %% [markdown]
# ## Figure

# %%
k = int(np.argmax(ev_ol_real["target_loss"]))  # the task the wrong model misses most
t_u = np.arange(T) * dt
t_y = np.arange(T + 1) * dt
fig, axes = plt.subplots(2, 2, figsize=(11, 8))
ax = axes[0, 0]
ax.step(t_u, ol.u[k, :, 0], where="post", label="open loop (one solve)")
ax.step(t_u, rh.u[k, :, 0], where="post", ls="--", label=f"receding horizon ({T} solves)")
ax.set_xlabel("time t [s]")
ax.set_ylabel("torque u [N m]")
ax.set_title(f"True model, task {k}: the two controls coincide", fontsize=10)
ax.legend(fontsize=8)
ax = axes[0, 1]
for ev, label, ls in ((ev_ol_real, "open-loop plan of the nominal model", "-"),
                      (ev_rh_real, "receding horizon, nominal model", "--"),
                      (ev_ideal, "open loop, true model", ":")):
    ax.plot(t_y, ev["y"][k, :, 0], ls=ls, label=label)
ax.scatter([t_y[-1]], [yf[k, 0]], marker="x", color="k", zorder=5, label="target θ_f")
ax.set_xlabel("time t [s]")
ax.set_ylabel("angle from upright θ [rad]")
ax.set_title(f"Real pendulum (m = {true_params['m']} kg, μ = {true_params['mu']}), task {k}", fontsize=10)
ax.legend(fontsize=8)
ax = axes[1, 0]
idx = np.arange(n_tasks)
ax.bar(idx - 0.2, 1e3 * t_ol, 0.4, label="open loop")
ax.bar(idx + 0.2, 1e3 * t_rh, 0.4, label="receding horizon")
ax.set_yscale("log")
ax.set_ylim(0.5e3 * min(t_ol.min(), t_rh.min()), 3e3 * max(t_ol.max(), t_rh.max()))
ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
ax.set_xlabel("test task [index]")
ax.set_ylabel("solve time per task [ms]")
ax.set_title("IPOPT solve times (true model)")
ax.legend(fontsize=8)
ax = axes[1, 1]
ax.loglog(horizons, 1e3 * np.array(times), marker="o", label="open-loop solve")
ax.loglog(horizons, 1e3 * times[0] * np.array(horizons) / horizons[0], ls=":", color="gray", label="slope 1")
ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
ax.set_xticks(horizons, [str(h) for h in horizons])
ax.set_xlabel(f"shooting intervals T (t_f = {tf:g} s fixed) [-]")
ax.set_ylabel("mean solve time [ms]")
ax.set_title("Solve time against horizon length")
ax.legend(fontsize=8)
fig.suptitle("CasADi/IPOPT nonlinear MPC on the inverted pendulum")
path = save_figure(fig, Path(args.out) / "03_nmpc_pendulum.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
