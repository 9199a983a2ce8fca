# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 7. Recovery of the New England 39-bus grid after a fault
#
# Ten generators in the classical swing model on the Kron-reduced network,
# `θ_i' = ω_i`, `M_i ω_i' = P_i − D_i ω_i − Σ_j E_i E_j (G_ij cos θ_ij + B_ij sin θ_ij) + u_i`,
# generator 1 the angle reference. A fault changes the network for a clearing time `τ`; when
# it is cleared the generators are out of step, `y0 = (δθ, ω)` at clearing. The task: bring
# every angle deviation and every frequency deviation `ω_i` back to zero in `t_f = 1.6 s`
# with the least injected energy `J = Σ_t dt ‖u_t‖²`.
#
# Compared: no control; the PID of the toolkit, tuned on the card's training data; a PD
# designed by hand for damping; the open-loop optimum of nonlinear MPC (`oracle`, CasADi and
# IPOPT on the true model) and its receding-horizon form (`nmpc`).
#
# Run: `python examples/07_swing39_recovery.py [--smoke] [--out FOLDER]`

# %%
import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import classical  # noqa: E402
import dynamics  # noqa: E402
from comparisons.plots import save_figure  # noqa: E402

torch.set_num_threads(1)
parser = argparse.ArgumentParser(description="Recovery of the 39-bus grid after a fault")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"
# smoke: a 0.4 s horizon, so that the receding-horizon NMPC re-solves only 8 times
system = dynamics.make("swing39", horizon=8) if args.smoke else dynamics.make("swing39")
n_tasks, n_receding, n_train = (2, 1, 50) if args.smoke else (8, 2, 200)
T, dt, k = system.horizon, system.dt, system.control_dim
tf = T * dt

# %% [markdown]
# ## The grid and its fault scenarios

# %%
print(f"swing39: generators 2–10 controlled (M = {k} inputs), state (δθ, ω) of dimension {system.state_dim}; "
      f"T = {T} × dt = {dt} s (t_f = {tf:g} s); power-flow residual at the equilibrium {system.power_flow_residual():.1e} p.u.")
print(f"inertia M_i = {', '.join(f'{m:.3f}' for m in system.M[1:])} s²/rad (p.u.), damping D_i = {system.D[1]:g} s/rad (p.u.)")
y0, yf = system.tasks(n_tasks, seed=0)
print(f"{n_tasks} fault tasks (clearing time τ ~ U(0.05, 0.2) s): at clearing max |δθ| = {np.abs(y0[:, :k]).max():.3f} rad, "
      f"max |ω| = {np.abs(y0[:, k:]).max():.3f} rad/s")
long = dynamics.make("swing39", horizon=200)
y_free = long.simulate(y0[:1], np.zeros((1, long.horizon, k)))
print(f"without control the swings persist: max |ω| over t = {long.horizon * dt - 1:g}…{long.horizon * dt:g} s "
      f"is still {np.abs(y_free[0, -20:, k:]).max():.3f} rad/s (first task)")

# %% [markdown]
# ## A PD designed for damping
#
# With the outputs `q = δθ` the toolkit's PID commands `v ≈ q''` and applies `u = G v`,
# `G = diag(M_i)`: `u_i,t = clip(M_i (−Kp δθ_i,t − Kd (δθ_i,t − δθ_i,t−1)/dt), ±u_limit)`
# (backward difference on the measured angles, 0 at t = 0; `u_limit` 10× the data's largest
# |u|). The difference quotient is the mean of `ω_i` over the last interval, so this is
# `u_i ≈ M_i (−Kp δθ_i − Kd ω_i)`: stiffness `Kp` and damping `Kd` per unit inertia. Asking
# for damping ratio `ζ = 0.7` and a 2 % settling time `4/(ζ ω_n)` of `0.9 t_f` gives
# `Kp = ω_n²`, `Kd = 2 ζ ω_n` (the network's own synchronising terms add to the stiffness).

# %%
data = system.dataset(n_train, seed=0)
zeta = 0.7
omega_n = 4.0 / (zeta * 0.9 * tf)
pd_gains = (omega_n**2, 0.0, 2 * zeta * omega_n)
controllers = {
    "no control": None,
    "pid (tuned on data)": classical.from_name("pid", system, preset=preset, seed=0),
    "PD (designed)": classical.PID(system, gains=pd_gains),
    "oracle (open-loop NMPC)": classical.from_name("oracle", system, preset=preset, seed=0),
}
results: dict[str, dict] = {}
for name, ctrl in controllers.items():
    if ctrl is None:
        t0 = time.perf_counter()
        u = np.zeros((n_tasks, T, k))
        info: dict = {}
    else:
        ctrl.fit(data)  # PID: tuning (or only the torque limit); NMPC: nothing
        t0 = time.perf_counter()
        plan = ctrl.plan(y0, yf)
        u, info = plan.u, plan.info
    results[name] = {**dynamics.evaluate(system, y0, yf, u), "u": u, "seconds": (time.perf_counter() - t0) / n_tasks, "info": info}
pid = controllers["pid (tuned on data)"]
print(f"pid tuned on {n_train} training trajectories: Kp = {pid.gains[0]:.3f} 1/s², Ki = {pid.gains[1]:.3f} 1/s³, Kd = {pid.gains[2]:.3f} 1/s "
      f"(G = diag({', '.join(f'{g:.3f}' for g in np.diag(pid.G))}))")
print(f"PD designed: ω_n = {omega_n:.3f} rad/s, ζ = {zeta}: Kp = {pd_gains[0]:.3f} 1/s², Kd = {pd_gains[2]:.3f} 1/s; "
      f"torque limit ±{controllers['PD (designed)'].u_limit[0]:.2f} p.u. (10× the data's largest |u|)")

# receding horizon on the first tasks: one NLP per step
t0 = time.perf_counter()
rh = classical.from_name("nmpc", system, preset=preset, seed=0).plan(y0[:n_receding], yf[:n_receding])
rh_seconds = (time.perf_counter() - t0) / n_receding
ev_rh = dynamics.evaluate(system, y0[:n_receding], yf[:n_receding], rh.u)
ol = results["oracle (open-loop NMPC)"]
print(f"nmpc (receding, {T} solves per task) on the first {n_receding} task(s): target loss {ev_rh['target_loss'].mean():.2e}, "
      f"energy {ev_rh['energy'].mean():.4f} p.u.²·s against the oracle's {ol['energy'][:n_receding].mean():.4f}; "
      f"max |u_nmpc − u_oracle| = {np.abs(rh.u - ol['u'][:n_receding]).max():.1e} p.u.; {rh_seconds:.2f} s per task "
      f"against {ol['seconds']:.2f} s")

print("method                     target loss            energy [p.u.²·s]   max |ω(t_f)| [rad/s]   plan time [s/task]")
j_star = ol["energy"]
se = lambda a: a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")  # noqa: E731
for name, r in results.items():
    tl = r["target_loss"]
    print(f"{name:25s}  {tl.mean():.2e} ± {se(tl):.1e}   {r['energy'].mean():10.4f}         {np.abs(r['y'][:, -1, k:]).max():10.2e}"
          f"             {r['seconds']:.3f}")
ok = sum(ol["info"]["success"])
print(f"oracle: IPOPT solved {ok}/{n_tasks}, {np.mean(ol['info']['iterations']):.1f} iterations per task; "
      f"PD uses {(results['PD (designed)']['energy'] / j_star).mean():.2f}× the oracle's energy")

# %% [markdown]
# ## Longer faults cost more to recover from
#
# `Swing39.fault_state(τ)` integrates the fault-on network from the equilibrium for `τ` s.

# %%
taus = np.array([0.1, 0.2]) if args.smoke else np.array([0.05, 0.1, 0.15, 0.2])
y0_tau = system.fault_state(taus)
oracle = controllers["oracle (open-loop NMPC)"]
sweep = {
    "no control": dynamics.evaluate(system, y0_tau, np.zeros_like(y0_tau), np.zeros((len(taus), T, k))),
    "PD (designed)": dynamics.evaluate(system, y0_tau, np.zeros_like(y0_tau), controllers["PD (designed)"].plan(y0_tau, np.zeros_like(y0_tau)).u),
    "oracle (open-loop NMPC)": dynamics.evaluate(system, y0_tau, np.zeros_like(y0_tau), oracle.plan(y0_tau, np.zeros_like(y0_tau)).u),
}
print("τ [s]   |ω| at clearing [rad/s]   oracle J* [p.u.²·s]   PD J [p.u.²·s]   uncontrolled target loss")
for i, tau in enumerate(taus):
    print(f"{tau:5.2f}   {np.abs(y0_tau[i, k:]).max():20.3f}   {sweep['oracle (open-loop NMPC)']['energy'][i]:16.4f}   "
          f"{sweep['PD (designed)']['energy'][i]:12.4f}   {sweep['no control']['target_loss'][i]:.3e}")
growth = np.polyfit(np.log(taus), np.log(sweep["oracle (open-loop NMPC)"]["energy"]), 1)[0]
print(f"J* grows like τ^{growth:.2f} over this range")

# %% [markdown]
# ## Figure: frequency deviations during the fault and after clearing

# %%
tau_show = float(taus[-1])
t_fault = np.linspace(0.0, tau_show, 21)
y_fault = system.fault_state(t_fault)  # states during the fault, from the equilibrium
t_after = np.arange(T + 1) * dt
fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
panels = [("no control", axes[0, 0]), ("PD (designed)", axes[0, 1]), ("oracle (open-loop NMPC)", axes[0, 2])]
lim = 1.1 * max(np.abs(sweep[n]["y"][-1, :, k:]).max() for n, _ in panels)
for name, ax in panels:
    ax.axvspan(-tau_show, 0.0, color="0.9", label=f"fault on ({tau_show:g} s)")
    for i in range(k):
        ax.plot(t_fault - tau_show, y_fault[:, k + i], color=f"C{i}", lw=1)
        ax.plot(t_after, sweep[name]["y"][-1, :, k + i], color=f"C{i}", lw=1.2, label=f"G{i + 2}" if name == "no control" else None)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("time from clearing t [s]")
    ax.set_ylabel("frequency deviation ω_i [rad/s]")
    ax.set_title(f"{name}: J = {sweep[name]['energy'][-1]:.3f} p.u.²·s", fontsize=10)
axes[0, 0].legend(fontsize=7, ncol=2, loc="lower left")
ax = axes[1, 0]
u_show = oracle.plan(y0_tau[-1:], np.zeros_like(y0_tau[-1:])).u[0]
for i in range(k):
    ax.step(t_after[:-1], u_show[:, i], where="post", color=f"C{i}", lw=1)
ax.set_xlabel("time from clearing t [s]")
ax.set_ylabel("injected power u_i [p.u.]")
ax.set_title(f"Oracle controls after a {tau_show:g} s fault")
ax = axes[1, 1]
for name, marker in (("oracle (open-loop NMPC)", "o"), ("PD (designed)", "s")):
    ax.plot(taus, sweep[name]["energy"], marker=marker, label=name)
ax.set_xlabel("fault clearing time τ [s]")
ax.set_ylabel("energy J [p.u.²·s]")
ax.set_title("Recovery energy against clearing time")
ax.legend(fontsize=8)
ax = axes[1, 2]
names = list(results)
vals = [max(results[n]["target_loss"].mean(), 1e-16) for n in names]
ax.bar(np.arange(len(names)), vals, color=[f"C{i}" for i in range(len(names))])
ax.set_yscale("log")
ax.set_xticks(np.arange(len(names)), ["none", "pid\n(tuned)", "PD\n(designed)", "oracle"])
ax.set_xlabel("method")
ax.set_ylabel("mean target loss [rad², (rad/s)²] (floor 1e-16)")
ax.set_title(f"{n_tasks} fault tasks: distance from synchrony at t_f")
fig.suptitle(f"New England 39-bus grid: frequency deviations of generators 2–10 during and after a {tau_show:g} s fault")
path = save_figure(fig, Path(args.out) / "07_swing39_recovery.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
