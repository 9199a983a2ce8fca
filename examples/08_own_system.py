# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 8. A system of your own: the Van der Pol oscillator with a saturating actuator
#
# Writing a system takes one class: subclass `dynamics.ControlSystem`, set its sizes, write
# the vector field `rhs(y, u, ns)` once with the math namespace `ns` (`dynamics.ops`: `ns.sin`,
# `ns.tanh`, `ns.exp`, `ns.cat`, ...) and say how training data are drawn. The same `rhs`
# then runs batched in NumPy and torch (simulation, datasets, learned models) and as a CasADi
# expression (the NMPC's model), so every controller of the toolkit works on it. Here:
#
#     x1' = x2,    x2' = μ (1 − x1²) x2 − x1 + a tanh(u / a)
#
# a Van der Pol oscillator (μ = 1: a stable limit cycle around an unstable origin) driven
# through an actuator that saturates smoothly at ±a. PID, the true-model optimum (the
# "oracle", `classical.NonlinearMPC` open loop) and SEDC learn or solve it from scratch.
#
# Run: `python examples/08_own_system.py [--smoke] [--out FOLDER] [--seed S]`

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
from comparisons.plots import method_styles, plot_plan, save_figure  # noqa: E402

torch.set_num_threads(1)
parser = argparse.ArgumentParser(description="A system of your own: Van der Pol with a saturating actuator")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figures (default: the current folder)")
parser.add_argument("--seed", type=int, default=0, help="SEDC's model seed (default 0; the data, tasks and other methods keep seed 0)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"

# %% [markdown]
# ## The system: one class
#
# `rhs` receives `y` of shape (B, N) and `u` of shape (B, M) and returns dy/dt of shape (B, N).
# Columns are sliced as `y[:, 0:1]` (2-D, so that they join again with `ns.cat`); every
# function goes through `ns`, never `np`, so that torch and CasADi see it too. `params`
# holds the keyword arguments that rebuild the system (results files record it).


# %%
class VanDerPol(dynamics.ControlSystem):
    """Van der Pol oscillator with a smoothly saturating actuator:

        x1' = x2,   x2' = μ (1 − x1²) x2 − x1 + a tanh(u / a)

    State (x1, x2) (position, velocity; dimensionless), one control u (a force, saturating at
    ±a). T = 30 intervals of dt = 0.1 s (3 s), RK4 with 10 substeps.
    Data: ``x0 ~ U(−2, 2)²``, ``u ~ N(0, 1)`` per interval.
    """

    name = "van_der_pol"
    state_dim, control_dim = 2, 1
    horizon, dt = 30, 0.1

    def __init__(self, mu: float = 1.0, a: float = 0.5) -> None:
        if not a > 0:
            raise ValueError(f"van_der_pol needs an actuator limit a > 0; got a={a!r}")
        self.mu, self.a = float(mu), float(a)
        self.params = {"mu": self.mu, "a": self.a}

    def rhs(self, y, u, ns):
        x1, x2 = y[:, 0:1], y[:, 1:2]
        force = self.a * ns.tanh(u[:, 0:1] / self.a)
        return ns.cat([x2, self.mu * (1.0 - x1**2) * x2 - x1 + force])

    def _sample_initial(self, rng, n):
        return rng.uniform(-2.0, 2.0, size=(n, 2))

    def _sample_controls(self, rng, n):
        return rng.standard_normal((n, self.horizon, 1))


system = VanDerPol().validate()  # checks the sizes and the shape of rhs
print(f"{system!r}: N = {system.state_dim}, M = {system.control_dim}, T = {system.horizon} × dt = {system.dt} s")

# %% [markdown]
# ## One rhs, three backends
#
# The NumPy simulator, the torch simulator (differentiable) and the CasADi step the MPC
# optimises must be the same model: compare them on random states and controls.

# %%
rng = np.random.default_rng(0)
y_test, u_test = rng.uniform(-2, 2, (5, 2)), rng.normal(0, 2, (5, 1))
step_np = system.step(y_test, u_test)
step_torch = system.step(torch.tensor(y_test), torch.tensor(u_test)).numpy()
F = system.casadi_step()
step_ca = np.stack([np.asarray(F(y, u)).ravel() for y, u in zip(y_test, u_test)])
print(f"one control interval, max |NumPy − torch| = {np.abs(step_np - step_torch).max():.1e}, "
      f"max |NumPy − CasADi| = {np.abs(step_np - step_ca).max():.1e}")
for name in ("sin", "tanh", "exp", "sqrt", "abs"):
    x = np.linspace(0.1, 2.0, 5)[None]
    f_np, f_t = getattr(dynamics.ops.NumpyOps, name), getattr(dynamics.ops.TorchOps, name)
    f_ca = getattr(dynamics.ops.CasadiOps, name)
    diff = max(np.abs(f_np(x) - f_t(torch.tensor(x)).numpy()).max(), np.abs(f_np(x) - np.asarray(f_ca(x))).max())
    print(f"  ns.{name}: NumPy, torch and CasADi agree to {diff:.0e}")


# %% [markdown]
# ## The shape check
#
# A common slip: returning only the acceleration, shape (B, 1), for N = 2 states. NumPy would
# broadcast it into both derivatives and simulate other dynamics without a word; the toolkit
# refuses it.

# %%
class Forgetful(VanDerPol):
    def rhs(self, y, u, ns):
        x1, x2 = y[:, 0:1], y[:, 1:2]
        return self.mu * (1.0 - x1**2) * x2 - x1 + u[:, 0:1]  # forgot x1' = x2


try:
    Forgetful().simulate(y_test, np.zeros((5, 30, 1)))
except ValueError as exc:
    print(f"refused: {exc}")

# %% [markdown]
# ## Data and tasks, then three controllers
#
# Training data: random controls from random starts; test tasks: start and end of held-out
# random trajectories (`system.tasks`). PID tunes its gains on training tasks; the oracle
# solves min Σ dt u² subject to the true dynamics and y_T = y_f (IPOPT); SEDC learns a
# diffusion model of state trajectories and an inverse dynamics model from the data alone.

# %%
n_train, n_tasks = (64, 3) if args.smoke else (400, 20)
data = system.dataset(n_train, seed=0)
y0, yf = system.tasks(n_tasks, seed=0)
print(f"{n_train} training trajectories (mean energy {system.energy(data.u).mean():.2f}), {n_tasks} test tasks")
# A cut-down preset cpu, about a minute on one core. Its GSF round fine-tunes for at most 60 steps
# (preset cpu: up to 400 at learning rate 1e-4), so it takes a larger step, 3e-4, and keeps going
# through one validation check without improvement (patience 2): at 1e-4 and patience 1 the
# round's weights were rejected at its first check on model seed 0 and changed little on seeds 1, 2.
small = {} if args.smoke else dict(train_steps=300, diffusion_steps=20, inverse_steps=600, inverse_batch=512,
                                   gsf_rounds=1, gsf_samples=32, gsf_max_steps=60, gsf_eval_every=30, gsf_patience=2,
                                   gsf_learning_rate=3e-4)
controllers = {
    "pid": classical.PID(system, preset=preset, seed=0),
    "oracle": classical.NonlinearMPC(system, mode="open-loop", preset=preset, seed=0),
    "sedc": sedc.SEDC(system, preset="smoke" if args.smoke else "cpu", seed=args.seed, quiet=True, **small),
}
plans, scores, times = {}, {}, {}
for name, ctrl in controllers.items():
    t0 = time.perf_counter()
    ctrl.fit(data)
    t1 = time.perf_counter()
    plans[name] = ctrl.plan(y0, yf)
    times[name] = (t1 - t0, time.perf_counter() - t1)
    scores[name] = dynamics.evaluate(system, y0, yf, plans[name].u)  # re-simulated in the true system
t0 = time.perf_counter()
plans["sedc-cl"] = controllers["sedc"].plan(y0, yf, execution="closed-loop")
times["sedc-cl"] = (times["sedc"][0], time.perf_counter() - t0)
scores["sedc-cl"] = dynamics.evaluate(system, y0, yf, plans["sedc-cl"].u)
for r in (r for r in controllers["sedc"].history["gsf"] if "finetune_steps" in r):  # best_step 0: discarded
    print(f"SEDC's GSF round {r['round']}: {r['generated']} plans, fine-tuned {r['finetune_steps']} steps, validation loss "
          f"{r['val_loss_before']:.4f} -> {r['val_loss_after']:.4f}: "
          + (f"kept the weights of step {r['best_step']}" if r["best_step"] else "discarded, the weights before the round kept"))
j_star = scores["oracle"]["energy"]
print("method    target loss         energy J      J / J_oracle   fit [s]   plan [s]")
for name, ev in scores.items():
    print(f"{name:8s}  {ev['target_loss'].mean():.3e}   {ev['energy'].mean():10.4f}   {(ev['energy'] / j_star).mean():10.2f}"
          f"   {times[name][0]:7.2f}   {times[name][1]:7.2f}")
peak = np.abs(plans["oracle"].u).max() / system.a
print(f"the oracle's largest control is {peak:.2f} a, where the actuator gives tanh({peak:.2f}) / {peak:.2f} = "
      f"{np.tanh(peak) / peak:.2f} of a linear one's force: the optimum bends its controls to the saturation")

# %% [markdown]
# ## Figures
#
# `comparisons.plots.plot_plan` draws any controller's plan, states re-simulated from `y0`
# beside the controls (one panel per component). The example's own figure adds the phase
# plane with the free limit cycle (u = 0).

# %%
out = Path(args.out)
plot_plan(system, plans, y0, yf, task=0, path=out / "08_own_system_plan.png")
cycle = system.simulate(np.array([[0.5, 0.0]]), np.zeros((1, 400 if not args.smoke else 120, 1)))[0]
styles = method_styles(list(plans))
t = np.arange(system.horizon + 1) * system.dt
fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
axes[0].plot(cycle[:, 0], cycle[:, 1], color="0.7", lw=1, label="u = 0 from (0.5, 0): onto the limit cycle")
for name in plans:
    y = scores[name]["y"][0]
    axes[0].plot(y[:, 0], y[:, 1], label=name, **styles[name])
    axes[1].plot(t, y[:, 0], label=name, **styles[name])
    u = plans[name].u[0, :, 0]
    axes[2].step(t, np.append(u, u[-1]), where="post", label=name, **styles[name])
for ax in axes[:2]:
    ax.scatter(*(yf[0] if ax is axes[0] else (t[-1], yf[0, 0])), marker="x", color="k", s=50, zorder=100, label="target")
axes[0].scatter(*y0[0], marker="o", color="k", s=25, zorder=100, label="start")
axes[0].set_xlabel("position x1 [1]")
axes[0].set_ylabel("velocity x2 [1/s]")
axes[0].set_title("phase plane, task 0")
axes[1].set_xlabel("time t [s]")
axes[1].set_ylabel("position x1 [1]")
axes[1].set_title("x1(t), re-simulated")
axes[2].axhline(system.a, color="0.6", ls=":", lw=1, label="u = ±a")
axes[2].axhline(-system.a, color="0.6", ls=":", lw=1)
axes[2].set_xlabel("time t [s]")
axes[2].set_ylabel("control u [force units]")
axes[2].set_title(f"applied controls (force a·tanh(u/a) saturates at ±{system.a:g})")
axes[0].legend(fontsize=8)
fig.suptitle(f"Van der Pol (μ = {system.mu:g}) with a tanh actuator: PID, oracle and SEDC on a system written from scratch")
path = save_figure(fig, out / "08_own_system.png")
print(f"figures: {path}, {out / '08_own_system_plan.png'}   ({time.perf_counter() - start:.1f} s)")
