# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 1. Minimum-energy control of a linear system
#
# The damped oscillator `dy/dt = A y + B u`, `A = [[0, 1], [-1, -0.5]]`, `B = [[0], [1]]`,
# is steered from `y0` to `yf` in `t_f = T dt = 2 s` with the least energy
# `J = Σ_t dt ‖u_t‖²`. The reachability Gramian `W` gives the control, its minimum energy
# `J* = dt dᵀ W⁻¹ d` (`d = yf − A_d^T y0`, with `A_d^T` the T-th power of `A_d`, T = 20 the
# number of intervals; `ᵀ` marks a transpose) and, from its eigenvalues, the bounds
# `dt ‖d‖² / λ_max ≤ J* ≤ dt ‖d‖² / λ_min`. The continuous-time textbook solution (Gramian
# by Van Loan's block exponential) is compared with the exact zero-order-hold one.
#
# Run: `python examples/01_minimum_energy.py [--smoke] [--out FOLDER]`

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
parser = argparse.ArgumentParser(description="Minimum-energy control of a linear system")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()

# %% [markdown]
# ## The system and its two Gramians

# %%
system = dynamics.make("oscillator")
T, dt = system.horizon, system.dt
Ad, Bd = system.discretize()
W = classical.discrete_gramian(Ad, Bd, T)
Wc, Phi = classical.continuous_gramian(system.A, system.B, T * dt)
lam = np.linalg.eigvalsh(W)
lam_c = np.linalg.eigvalsh(Wc)
print(f"oscillator: A = {system.A.tolist()}, B = {system.B.tolist()}, T = {T}, dt = {dt} s, t_f = {T * dt:g} s")
print(f"discrete (ZOH) Gramian W = Σ A_d^k B_d B_dᵀ (A_dᵀ)^k: eigenvalues {lam[0]:.5g}, {lam[1]:.5g} "
      f"(condition number {lam[1] / lam[0]:.1f})")
print(f"continuous Gramian W_c(t_f) = ∫ e^(Aτ) B Bᵀ e^(Aᵀτ) dτ: eigenvalues {lam_c[0]:.5g}, {lam_c[1]:.5g}")
print(f"W / dt against W_c (B_d ≈ B dt, so W ≈ dt W_c): ‖W/dt − W_c‖ / ‖W_c‖ = {np.linalg.norm(W / dt - Wc) / np.linalg.norm(Wc):.3g}")

# %% [markdown]
# ## Steering one task, both ways
#
# From rest at `y0 = (1, 0)` to `yf = (0, 0)`. The continuous-time control is held on each
# interval at its midpoint value; re-simulating it in the system shows how far it misses.

# %%
y0 = np.array([[1.0, 0.0]])
yf = np.array([[0.0, 0.0]])
zoh = classical.MinimumEnergy(system, mode="discrete").plan(y0, yf)
cont = classical.MinimumEnergy(system, mode="continuous").plan(y0, yf)
ev_zoh = dynamics.evaluate(system, y0, yf, zoh.u)
ev_cont = dynamics.evaluate(system, y0, yf, cont.u)
d = yf[0] - Phi @ y0[0]
bound_lo, bound_hi = dt * d @ d / lam[1], dt * d @ d / lam[0]
print(f"task y0 = {y0[0].tolist()} -> yf = {yf[0].tolist()}: ‖d‖ = {np.linalg.norm(d):.4f}")
print(f"  ZOH-exact    : J* (Gramian) = {zoh.info['energy_pred'][0]:.5f}, J (re-simulated u) = {ev_zoh['energy'][0]:.5f}, "
      f"target loss {ev_zoh['target_loss'][0]:.2e}, solve {1e3 * zoh.info['solve_seconds'][0]:.2f} ms")
print(f"  continuous   : J_c (Gramian) = {cont.info['energy_pred'][0]:.5f}, J (held u) = {ev_cont['energy'][0]:.5f}, "
      f"target loss {ev_cont['target_loss'][0]:.2e}")
print(f"  energy bounds from the eigenvalues: {bound_lo:.5f} ≤ J* ≤ {bound_hi:.5f}")

# %% [markdown]
# ## The bounds over all directions of `d`
#
# `J*(d) = dt dᵀ W⁻¹ d` on the unit circle `‖d‖ = 1` sweeps between the two bounds: the
# cheap direction is the Gramian's top eigenvector, the expensive one its bottom eigenvector.

# %%
phi = np.linspace(0, np.pi, 13 if args.smoke else 181)
D = np.stack([np.cos(phi), np.sin(phi)], axis=1)
J_dir = dt * np.einsum("bi,ij,bj->b", D, np.linalg.inv(W), D)
print(f"unit-norm targets: J* ranges over [{J_dir.min():.5f}, {J_dir.max():.5f}]; "
      f"bounds dt/λ_max = {dt / lam[1]:.5f}, dt/λ_min = {dt / lam[0]:.5f}")

# %% [markdown]
# ## Continuous time against zero-order hold as dt shrinks
#
# With `t_f = 2 s` fixed, the held continuous control approaches the ZOH optimum at rate
# `O(dt²)`: halving `dt` divides the gap by about four.

# %%
dts = [0.2, 0.1, 0.05] if args.smoke else [0.4, 0.2, 0.1, 0.05, 0.025, 0.0125]
gaps, misses = [], []
for h in dts:
    sys_h = dynamics.LinearSystem(system.A, system.B, dt=h, horizon=int(round(T * dt / h)))
    u_d = classical.MinimumEnergy(sys_h, mode="discrete").plan(y0, yf).u
    u_c = classical.MinimumEnergy(sys_h, mode="continuous").plan(y0, yf).u
    gaps.append(float(np.max(np.abs(u_c - u_d))))
    misses.append(float(dynamics.evaluate(sys_h, y0, yf, u_c)["target_loss"][0]))
print("dt [s]   max|u_cont − u_zoh|   target loss of held continuous u")
for h, g, m in zip(dts, gaps, misses):
    print(f"{h:7.4f}   {g:18.3e}   {m:12.3e}")
rates = np.log2(np.array(gaps[:-1]) / np.array(gaps[1:]))
print(f"observed order of convergence (log2 of successive ratios): {', '.join(f'{r:.2f}' for r in rates)}")

# %% [markdown]
# ## Figure

# %%
t_u = np.arange(T) * dt
t_y = np.arange(T + 1) * dt
fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
ax = axes[0, 0]
ax.step(t_u, zoh.u[0, :, 0], where="post", label="ZOH-exact (discrete Gramian)")
ax.step(t_u, cont.u[0, :, 0], where="post", ls="--", label="continuous-time, held at midpoints")
ax.set_xlabel("time t [s]")
ax.set_ylabel("control u [N/kg = m/s²]")
ax.set_title("Minimum-energy control")
ax.legend(fontsize=8)
ax = axes[0, 1]
ax.plot(ev_zoh["y"][0, :, 0], ev_zoh["y"][0, :, 1], marker=".", label="ZOH-exact")
ax.plot(ev_cont["y"][0, :, 0], ev_cont["y"][0, :, 1], ls="--", label="continuous, held")
ax.scatter([y0[0, 0]], [y0[0, 1]], color="k", marker="o", label="y0", zorder=5)
ax.scatter([yf[0, 0]], [yf[0, 1]], color="k", marker="x", label="yf", zorder=5)
ax.set_xlabel("position y1 [m]")
ax.set_ylabel("velocity y2 [m/s]")
ax.set_title("Re-simulated trajectory (phase plane)")
ax.legend(fontsize=8)
ax = axes[1, 0]
ax.plot(np.degrees(phi), J_dir, label="J*(d), ‖d‖ = 1")
ax.axhline(dt / lam[1], color="C2", ls=":", label="lower bound dt/λ_max")
ax.axhline(dt / lam[0], color="C3", ls=":", label="upper bound dt/λ_min")
ax.set_xlabel("direction of d = yf − A_d^T y0 [degrees]")
ax.set_ylabel("minimum energy J* [(m/s²)² · s]")
ax.set_title("Energy bounds from the Gramian's eigenvalues")
ax.legend(fontsize=8)
ax = axes[1, 1]
ax.loglog(dts, gaps, marker="o", label="max |u_cont − u_zoh|")
ax.loglog(dts, gaps[-1] * (np.array(dts) / dts[-1]) ** 2, ls=":", color="gray", label="slope 2 (O(dt²))")
ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
ax.set_xticks(dts, [f"{h:g}" for h in dts])
ax.set_xlabel("control interval dt [s]")
ax.set_ylabel("control gap [m/s²]")
ax.set_title("Continuous time → ZOH as dt → 0")
ax.legend(fontsize=8)
fig.suptitle("Minimum-energy steering of the damped oscillator, t_f = 2 s")
path = save_figure(fig, Path(args.out) / "01_minimum_energy.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
