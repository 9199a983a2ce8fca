# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 5. DMD's linear mode against the analytic minimum-energy control
#
# On a linear system the optimal control problem has a closed-form answer, so a learned
# controller can be checked exactly. For `y_{t+1} = A_d y_t + B_d u_t` (the damped oscillator,
# zero-order hold) the minimum-energy control from `y0` to `yf` is
# `u*_t = B_dᵀ (A_dᵀ)^{T−1−t} W⁻¹ (yf − A_d^T y0)` (`A_d^T` the T-th power of `A_d`, `A_dᵀ` its
# transpose) and its optimal state trajectory is linear in the boundary states:
# `y*_t = Φ_t y0 + Ψ_t yf`. SEDC's dual-mode decomposition
# (DMD) has a linear mode `O1 = C1 · y_c` with `y_c = f_c([y0, yf])` linear: a structure
# that can represent `y*` exactly. `sedc-linear` keeps O1 alone.
#
# The linear mode is trained on random trajectories (controls `u ~ N(0, 1)`, far from
# optimal), then guided self-finetuning (GSF) adds its own energy-guided, re-simulated plans
# to the data. After each round the test tasks are planned and compared with `u*`:
# `J/J*` (energy over the minimum) and `‖u − u*‖ / ‖u*‖`.
#
# Run: `python examples/05_linear_check.py [--smoke] [--out FOLDER]`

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
import sedc  # noqa: E402
from comparisons.plots import save_figure  # noqa: E402

torch.set_num_threads(1)
parser = argparse.ArgumentParser(description="DMD's linear mode against the analytic minimum-energy control")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"
n_train, n_tasks = (64, 3) if args.smoke else (300, 20)
# a cut-down cpu preset: about a minute on one core
small = {} if args.smoke else dict(
    unet_base=8, train_steps=400, diffusion_steps=20, inverse_steps=1000, inverse_batch=512,
    gsf_rounds=3, gsf_samples=128, gsf_max_steps=150, gsf_eval_every=50, gsf_patience=2, gsf_learning_rate=1e-3,
)

# %% [markdown]
# ## The analytic optimum and its linear structure
#
# With `W_t = Σ_{k<t} A_d^{t−1−k} B_d B_dᵀ (A_dᵀ)^{T−1−k}` the optimal states are
# `y*_t = A_d^t y0 + W_t W⁻¹ (yf − A_d^T y0)`, i.e. `Φ_t = A_d^t − W_t W⁻¹ A_d^T` and
# `Ψ_t = W_t W⁻¹`.

# %%
system = dynamics.make("oscillator")
T, dt = system.horizon, system.dt
Ad, Bd = system.discretize()
y0, yf = system.tasks(n_tasks, seed=0)
me = classical.MinimumEnergy(system).plan(y0, yf)
u_star, y_star, j_star = me.u, me.y_pred, system.energy(me.u)
W = me.info["gramian"]
Winv = np.linalg.inv(W)
AT = np.linalg.matrix_power(Ad, T)
Phi, Psi = [], []
for t in range(T + 1):
    Wt = sum(np.linalg.matrix_power(Ad, t - 1 - k) @ Bd @ Bd.T @ np.linalg.matrix_power(Ad.T, T - 1 - k) for k in range(t)) if t else np.zeros_like(W)
    Phi.append(np.linalg.matrix_power(Ad, t) - Wt @ Winv @ AT)
    Psi.append(Wt @ Winv)
y_lin = np.stack([y0 @ P.T + yf @ Q.T for P, Q in zip(Phi, Psi)], axis=1)
print(f"oscillator: A = {system.A.tolist()}, B = {system.B.tolist()}, T = {T}, dt = {dt} s; {n_tasks} test tasks")
print(f"minimum energy J* over the tasks: mean {j_star.mean():.4f} (m/s²)²·s, range [{j_star.min():.4f}, {j_star.max():.4f}]")
print(f"linear map y*_t = Φ_t y0 + Ψ_t yf reproduces the optimal states to {np.abs(y_lin - y_star).max():.1e} m "
      f"(Φ_T = {np.abs(Phi[-1]).max():.1e}, Ψ_T = I to {np.abs(Psi[-1] - np.eye(2)).max():.1e})")

# %% [markdown]
# ## Training DMD's linear mode, checking it after every GSF round

# %%
data = system.dataset(n_train, seed=0)
print(f"{len(data)} training trajectories, controls u ~ N(0, 1): mean energy {system.energy(data.u).mean():.3f} "
      f"(m/s²)²·s, {system.energy(data.u).mean() / j_star.mean():.1f}× the mean J* of the test tasks")
model = sedc.from_name("sedc-linear", system, preset=preset, seed=0, quiet=True, **small)
rounds: list[dict] = []


def check(round_index: int, m: sedc.SEDC) -> None:
    plan = m.plan(y0, yf)
    ev = dynamics.evaluate(system, y0, yf, plan.u)  # re-simulated in the true system
    err = np.linalg.norm((plan.u - u_star).reshape(n_tasks, -1), axis=1) / np.linalg.norm(u_star.reshape(n_tasks, -1), axis=1)
    serr = np.linalg.norm((plan.y_pred - y_star).reshape(n_tasks, -1), axis=1) / np.linalg.norm(y_star.reshape(n_tasks, -1), axis=1)
    ratio = ev["energy"] / j_star
    # the model's own distribution, sampled without energy guidance: what GSF fine-tunes
    free = dynamics.evaluate(system, y0, yf, m.plan(y0, yf, guidance_scale=0.0).u)["energy"] / j_star
    rounds.append({"round": round_index, "ratio": ratio, "err": err, "serr": serr, "tl": ev["target_loss"],
                   "u": plan.u, "y": ev["y"], "free": free, "seconds": time.perf_counter() - start})
    print(f"  round {round_index}: J/J* = {ratio.mean():.4f} ± {ratio.std(ddof=1) / np.sqrt(n_tasks):.4f} "
          f"(unguided {free.mean():.3f}), "
          f"‖u − u*‖/‖u*‖ = {err.mean():.3f}, ‖ŷ − y*‖/‖y*‖ = {serr.mean():.3f}, "
          f"target loss {ev['target_loss'].mean():.2e} (state units²), at {rounds[-1]['seconds']:.0f} s")


print(f"sedc-linear (O1 only, {model.num_parameters()['total']} parameters), GSF rounds: {model.config.gsf_rounds}, "
      f"{model.config.gsf_samples} guided plans each:")
model.fit(data, on_round=check)
for r in model.history["gsf"]:
    print(f"  GSF round {r['round']}: its own plans had mean energy {r['energy']:.4f}, target loss {r['target_loss']:.2e}; "
          f"{r.get('finetune_steps', 0)} fine-tuning steps, pool {r['pool_size']}")
first, last = rounds[0], rounds[-1]
print(f"from round 0 to round {last['round']}: J/J* {first['ratio'].mean():.4f} → {last['ratio'].mean():.4f}, "
      f"unguided {first['free'].mean():.3f} → {last['free'].mean():.3f}, "
      f"control error {first['err'].mean():.4f} → {last['err'].mean():.4f}")

# %% [markdown]
# ## Figure

# %%
k = int(np.argmax(j_star))  # the most demanding task
xs = [r["round"] for r in rounds]
se = lambda a: a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else 0.0  # noqa: E731
fig, axes = plt.subplots(2, 2, figsize=(11, 8))
ax = axes[0, 0]
ax.errorbar(xs, [r["ratio"].mean() for r in rounds], yerr=[se(r["ratio"]) for r in rounds], marker="o", capsize=3, label="sedc-linear (O1), guided")
ax.errorbar(xs, [r["free"].mean() for r in rounds], yerr=[se(r["free"]) for r in rounds], marker="s", capsize=3, label="the same model unguided (λ = 0)")
ax.axhline(1.0, color="k", ls=":", label="analytic optimum J/J* = 1")
ax.set_yscale("log")
ax.set_xticks(xs)
ax.set_xlabel("GSF round [count] (0 = before fine-tuning)")
ax.set_ylabel("mean energy ratio J / J* [-]")
ax.set_title("Energy against the minimum")
ax.legend(fontsize=8)
ax = axes[0, 1]
ax.errorbar(xs, [r["err"].mean() for r in rounds], yerr=[se(r["err"]) for r in rounds], marker="o", capsize=3, label="controls ‖u − u*‖/‖u*‖")
ax.errorbar(xs, [r["serr"].mean() for r in rounds], yerr=[se(r["serr"]) for r in rounds], marker="s", capsize=3, label="planned states ‖ŷ − y*‖/‖y*‖")
ax.set_xticks(xs)
ax.set_xlabel("GSF round [count] (0 = before fine-tuning)")
ax.set_ylabel("mean relative error [-]")
ax.set_title("Distance from the analytic solution")
ax.legend(fontsize=8)
t_u = np.arange(T) * dt
ax = axes[1, 0]
ax.step(t_u, u_star[k, :, 0], where="post", color="k", lw=2, label="analytic u*")
ax.step(t_u, first["u"][k, :, 0], where="post", color="C0", label="round 0")
ax.step(t_u, last["u"][k, :, 0], where="post", color="C1", label=f"round {last['round']}")
ax.set_xlabel("time t [s]")
ax.set_ylabel("control u [m/s²]")
ax.set_title(f"Controls, task {k}")
ax.legend(fontsize=8)
ax = axes[1, 1]
ax.plot(y_star[k, :, 0], y_star[k, :, 1], color="k", lw=2, label="analytic y*")
ax.plot(first["y"][k, :, 0], first["y"][k, :, 1], color="C0", marker=".", label="round 0 (re-simulated)")
ax.plot(last["y"][k, :, 0], last["y"][k, :, 1], color="C1", marker=".", label=f"round {last['round']} (re-simulated)")
ax.scatter([y0[k, 0]], [y0[k, 1]], marker="o", color="k", zorder=5, label="y0")
ax.scatter([yf[k, 0]], [yf[k, 1]], marker="x", color="k", zorder=5, label="yf")
ax.set_xlabel("position y1 [m]")
ax.set_ylabel("velocity y2 [m/s]")
ax.set_title(f"Phase plane, task {k}")
ax.legend(fontsize=8)
fig.suptitle(f"DMD's linear mode on the oscillator against the minimum-energy control ({len(data)} random trajectories)")
path = save_figure(fig, Path(args.out) / "05_linear_check.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
