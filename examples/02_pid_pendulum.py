# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 2. PID on the inverted pendulum
#
# `θ'' = (g/L) sin θ − (μ/L) θ' + u/(m L²)`, θ from upright (unstable), `u` a torque [N m]
# limited to ±`u_limit`. `classical.PID` tunes `Kp = ω², Kd = 2ζω, Ki = κω³` on training
# tasks by a grid search; gains placed by hand on the linearization
# `θ'' = (g/L) θ − (μ/L) θ' + u/(m L²)` then regulate the pendulum back to upright from
# growing initial angles: the linear design predicts recovery from every angle, the torque
# limit together with gravity's `sin θ` defeats the loop beyond a critical angle.
#
# Run: `python examples/02_pid_pendulum.py [--smoke] [--out FOLDER]`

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
parser = argparse.ArgumentParser(description="PID on the inverted pendulum")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"

# %% [markdown]
# ## Tuning on training tasks

# %%
pendulum = dynamics.make("pendulum")
g, L, m, mu = pendulum.g, pendulum.L, pendulum.m, pendulum.mu
data = pendulum.dataset(200 if args.smoke else 2000, seed=0)
t0 = time.perf_counter()
pid = classical.PID(pendulum, preset=preset, seed=0).fit(data)
tune_seconds = time.perf_counter() - t0
Kp, Ki, Kd = pid.gains
u_lim = float(pid.u_limit[0])
print(f"pendulum: g = {g} m/s², L = {L} m, m = {m} kg, μ = {mu}; T = {pendulum.horizon} steps of dt = {pendulum.dt} s")
print(f"PID tuned (preset {preset}) in {tune_seconds:.2f} s on {min(classical.pid.TUNING[preset][0], len(data))} "
      f"start/target pairs drawn from the {len(data)} training trajectories (which set the torque limit): "
      f"ω = {pid.tuned['omega']:.3f} rad/s, ζ = {pid.tuned['zeta']:.3f}, κ = {pid.tuned['kappa']:.3f}")
print(f"gains: Kp = {Kp:.3f} 1/s², Ki = {Ki:.3f} 1/s³, Kd = {Kd:.3f} 1/s (commanded θ'' = Kp e + Ki ∫e − Kd θ'; "
      f"u = {float(pid.G[0, 0]):.3f} · θ''); torque limit ±{u_lim:.3f} N m")
theta_hold = np.arcsin(min(1.0, u_lim / (m * g * L)))
print(f"largest angle the torque limit can hold against gravity: asin(u_lim/(m g L)) = {theta_hold:.3f} rad "
      f"({np.degrees(theta_hold):.1f}°); the linear model says u_lim/(m g L) = {u_lim / (m * g * L):.3f} rad")

# %% [markdown]
# ## Held-out tasks of the card

# %%
y0, yf = pendulum.tasks(10 if args.smoke else 100, seed=0)
plan = pid.plan(y0, yf)
ev = dynamics.evaluate(pendulum, y0, yf, plan.u)
print(f"{len(y0)} test tasks: target loss {ev['target_loss'].mean():.3e} ± {ev['target_loss'].std(ddof=1) / np.sqrt(len(y0)):.1e}, "
      f"energy {ev['energy'].mean():.3f} N²m²s, saturated in {plan.info['status'].count('saturated')} tasks, "
      f"loop time {1e3 * plan.info['solve_seconds'][0]:.3f} ms per task")

# %% [markdown]
# ## Designing the gains by pole placement on the linearization
#
# With `u = m L² v` and `v = Kp e + Ki ∫e − Kd θ'` (reference 0, `e = −θ`), the linearized
# closed loop has the characteristic polynomial `s³ + (Kd + μ/L) s² + (Kp − g/L) s + Ki`.
# Matching it with `(s² + 2ζω s + ω²)(s + p)` gives `Kd = 2ζω + p − μ/L`,
# `Kp = ω² + 2ζω p + g/L`, `Ki = ω² p`. The automatically tuned gains above fail the
# stability test `Kp > g/L` (the random start/target pairs of the card do not reward holding
# the pendulum up), so this part uses the designed gains.

# %%
omega, zeta, pole = 8.0, 0.7, 6.0
design = (omega**2 + 2 * zeta * omega * pole + g / L, omega**2 * pole, 2 * zeta * omega + pole - mu / L)
print(f"automatic tuning: Kp − g/L = {Kp - g / L:.3f} 1/s² ({'stable' if Kp > g / L and Kd + mu / L > 0 else 'unstable'} upright)")
print(f"pole placement (ω = {omega} rad/s, ζ = {zeta}, p = {pole} 1/s): Kp = {design[0]:.3f} 1/s², Ki = {design[1]:.3f} 1/s³, Kd = {design[2]:.3f} 1/s")
poles = np.roots([1.0, design[2] + mu / L, design[0] - g / L, design[1]])
print(f"closed-loop poles of the linearization: {', '.join(f'{z.real:.2f}{z.imag:+.2f}j' for z in poles)} 1/s")

# %% [markdown]
# ## Regulation to upright from growing angles
#
# Three plants under the designed gains: the linear design model without a torque limit, the
# pendulum without a limit (only `sin θ` differs) and the pendulum with the data's limit
# `±u_limit`. Overshoot = how far θ swings past upright, as a percentage of θ0; final error
# relative to θ0, `|θ_T| / θ0` after 1.28 s.

# %%
linearized = dynamics.LinearSystem([[0.0, 1.0], [g / L, -mu / L]], [[0.0], [1.0 / (m * L**2)]],
                                   dt=pendulum.dt, horizon=pendulum.horizon)
thetas = np.linspace(0.05, 1.5, 6 if args.smoke else 59)
Y0 = np.stack([thetas, np.zeros_like(thetas)], axis=1)
YF = np.zeros_like(Y0)
cases = {
    "linear model, no limit": (linearized, np.inf),
    "pendulum, no limit": (pendulum, np.inf),
    f"pendulum, ±{u_lim:.0f} N m": (pendulum, u_lim),
}
runs = {}
for name, (plant, limit) in cases.items():
    p = classical.PID(plant, gains=design, u_limit=limit).plan(Y0, YF)
    y = dynamics.evaluate(plant, Y0, YF, p.u)["y"]
    overshoot = 100 * np.maximum(0.0, -y[:, :, 0].min(axis=1)) / thetas
    runs[name] = {"y": y, "u": p.u, "final": np.abs(y[:, -1, 0]), "overshoot": overshoot, "peak_u": np.abs(p.u).max(axis=(1, 2))}
names = list(runs)
print(" θ0 [rad] | " + " | ".join(f"{n}: overshoot [%], |θ_T| [rad], max|u| [N m]" for n in names))
for i in range(0, len(thetas), max(1, len(thetas) // 10)):
    print(f"  {thetas[i]:.3f}  | " + " | ".join(
        f"{runs[n]['overshoot'][i]:6.1f} {runs[n]['final'][i]:10.2e} {runs[n]['peak_u'][i]:7.2f}" for n in names))
tol = 0.05
for name in names:
    bad = thetas[~(runs[name]["final"] <= tol * thetas)]
    if bad.size:
        print(f"{name}: misses upright (|θ_T| > {tol:g}·θ0) from θ0 = {bad.min():.3f} rad on")
    else:
        print(f"{name}: |θ_T| ≤ {tol:g}·θ0 for every θ0 up to {thetas[-1]:.2f} rad")

# %% [markdown]
# ## Figure

# %%
t = np.arange(pendulum.horizon + 1) * pendulum.dt
show = [int(np.argmin(np.abs(thetas - v))) for v in (0.1, 0.4, 0.6, 1.2)] if not args.smoke else [0, 2, 5]
limited = names[2]
fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
for j, i in enumerate(show):
    axes[0].plot(t, runs[limited]["y"][i, :, 0], color=f"C{j}", label=f"θ0 = {thetas[i]:.2f} rad")
    axes[0].plot(t, runs[names[0]]["y"][i, :, 0], color=f"C{j}", ls="--")
    axes[1].step(t[:-1], runs[limited]["u"][i, :, 0], where="post", color=f"C{j}")
axes[0].axhline(0, color="k", lw=0.5)
axes[0].set_ylim(-0.5, 1.6)
axes[0].set_xlabel("time t [s]")
axes[0].set_ylabel("angle from upright θ [rad]")
axes[0].set_title(f"θ(t): {limited} (solid), linear model (dashed)", fontsize=10)
axes[0].legend(fontsize=8)
axes[1].axhline(u_lim, color="gray", ls=":")
axes[1].axhline(-u_lim, color="gray", ls=":")
axes[1].set_xlabel("time t [s]")
axes[1].set_ylabel("torque u [N m]")
axes[1].set_title(f"PID torque, limit ±{u_lim:.2f} N m")
for name, ls in zip(names, ("--", "-.", "-")):
    axes[2].semilogy(thetas, np.maximum(runs[name]["final"] / thetas, 1e-12), ls=ls, marker=".", label=name)
axes[2].axvline(theta_hold, color="gray", ls=":", label="asin(u_lim / m g L)")
axes[2].axhline(tol, color="k", lw=0.5)
axes[2].set_xlabel("initial angle θ0 [rad]")
axes[2].set_ylabel("relative final error |θ_T| / θ0 [rad/rad]\n(log; below 1e-12 drawn at 1e-12)")
axes[2].set_title("Where the nonlinearity defeats the PID")
axes[2].legend(fontsize=8)
fig.suptitle(f"PID on the inverted pendulum (pole placement): Kp = {design[0]:.1f}, Ki = {design[1]:.1f}, Kd = {design[2]:.1f}")
path = save_figure(fig, Path(args.out) / "02_pid_pendulum.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
