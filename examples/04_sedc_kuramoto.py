# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 4. SEDC on Kuramoto oscillators, against MPC and PID
#
# Eight phase oscillators on a ring, `θ_i' = γ [sin(θ_{i−1} − θ_i) + sin(θ_{i+1} − θ_i)] + u_i`,
# `γ = 1`, are steered from `θ(0) = y0` to `θ(t_f) = yf` in `T = 15` intervals of `0.1 s`.
# SEDC learns the control problem from a small set of random, non-optimal trajectories:
# a diffusion model generates the state trajectory between `y0` and `yf` (decoupled state
# diffusion), an inverse dynamics model `u_t = f_φ(y_t, y_{t+1})` reads off the controls,
# energy guidance `∇J` during sampling pushes towards cheap trajectories, and guided
# self-finetuning (GSF) retrains on its own simulated plans.
#
# The comparison: nonlinear MPC on the true model (receding horizon `nmpc` and the open-loop
# optimum `oracle`) and a PID tuned on the training tasks. Every method's controls are
# re-simulated in the true system by `dynamics.evaluate`. The sizes are cut down so that the
# whole script runs in about a minute on a laptop CPU; `python -m comparisons compare
# --system kuramoto --preset cpu` is the full-size run.
#
# Run: `python examples/04_sedc_kuramoto.py [--smoke] [--out FOLDER]`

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
import sedc  # noqa: E402
from comparisons.plots import save_figure  # noqa: E402

torch.set_num_threads(1)
parser = argparse.ArgumentParser(description="SEDC on Kuramoto oscillators, against MPC and PID")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"
n_train, n_tasks = (64, 3) if args.smoke else (300, 20)
# a cut-down cpu preset: ~1 minute of training on one core
small = {} if args.smoke else dict(
    train_steps=300, diffusion_steps=20, inverse_steps=1000, inverse_batch=512,
    gsf_rounds=1, gsf_samples=64, gsf_max_steps=60, gsf_eval_every=30, gsf_patience=1,
)

# %% [markdown]
# ## Data, training

# %%
system = dynamics.make("kuramoto")
data = system.dataset(n_train, seed=0)
y0, yf = system.tasks(n_tasks, seed=0)
data_energy = system.energy(data.u)
print(f"kuramoto: n = {system.n} oscillators, γ = {system.gamma} 1/s, T = {system.horizon} × dt = {system.dt} s; "
      f"{len(data)} training trajectories (random controls, mean energy {data_energy.mean():.2f} rad²/s), {n_tasks} test tasks")
model = sedc.SEDC(system, preset=preset, seed=0, quiet=True, **small)
t0 = time.perf_counter()
model.fit(data)
train_seconds = time.perf_counter() - t0
h = model.history["train"]
print(f"SEDC ({model.num_parameters()['total']} parameters, K = {model.config.diffusion_steps} diffusion steps, "
      f"sampled on {model.config.sampling_steps or model.config.diffusion_steps} of them) "
      f"trained in {train_seconds:.1f} s: {h['steps']} joint steps and {model.config.inverse_steps} of the inverse model alone, "
      f"validation diffusion loss {h['val_loss_diffusion']:.3f}, "
      f"inverse model RMSE {h['inverse_control_rmse']:.3f} rad/s on held-out true trajectories")
for r in model.history["gsf"]:
    print(f"  GSF round {r['round']}: {r['generated']} guided plans, mean energy {r['energy']:.3f} rad²/s, "
          f"target loss {r['target_loss']:.2e} rad², pool {r['pool_size']} trajectories, {r['seconds']:.1f} s")
    # best_step 0: no fine-tuning step beat the round's starting weights on its validation plans, so they were restored
    if "finetune_steps" not in r:  # fewer than two plans passed: nothing to fine-tune on
        continue
    print(f"    fine-tuned {r['finetune_steps']} steps, validation loss {r['val_loss_before']:.4f} -> {r['val_loss_after']:.4f}: "
          + (f"kept the weights of step {r['best_step']}" if r["best_step"] else "discarded, the weights before the round kept"))

# %% [markdown]
# ## Planning and scoring every method on the same tasks

# %%
results: dict[str, dict] = {}


def score(name: str, plan: dynamics.Plan, plan_seconds: float, fit_seconds: float) -> None:
    ev = dynamics.evaluate(system, y0, yf, plan.u)  # re-simulate the applied controls
    results[name] = {**ev, "plan_seconds": plan_seconds / n_tasks, "train_seconds": fit_seconds, "u": plan.u}


for execution, name in (("open-loop", "sedc"), ("closed-loop", "sedc-cl")):
    t0 = time.perf_counter()
    p = model.plan(y0, yf, execution=execution)
    score(name, p, time.perf_counter() - t0, train_seconds)
for name in ("nmpc", "oracle", "pid"):
    ctrl = classical.from_name(name, system, preset=preset, seed=0)
    t0 = time.perf_counter()
    ctrl.fit(data)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = ctrl.plan(y0, yf)
    score(name, p, time.perf_counter() - t0, fit_s)
j_star = results["oracle"]["energy"]
se = lambda a: a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")  # noqa: E731
print("method    target loss [rad²]      energy J [rad²/s]   J / J_oracle   train [s]   plan [s/task]")
for name, r in results.items():
    tl, en = r["target_loss"], r["energy"]
    print(f"{name:8s}  {tl.mean():.2e} ± {se(tl):.1e}   {en.mean():7.3f} ± {se(en):.3f}   {(en / j_star).mean():8.2f}"
          f"   {r['train_seconds']:8.2f}   {r['plan_seconds']:.4f}")

# %% [markdown]
# ## Energy guidance: the trade between reaching the target and saving energy
#
# The guidance scale `λ` weights `∇J` in the sampler (λ = 0: no guidance). Closed-loop
# execution tracks each generated plan on the measured state.

# %%
lams = [0.0, 1.0] if args.smoke else [0.0, 0.25, 0.5, 1.0, 2.0]
sweep = []
for lam in lams:
    p = model.plan(y0, yf, execution="closed-loop", guidance_scale=lam)
    ev = dynamics.evaluate(system, y0, yf, p.u)
    sweep.append((lam, float(ev["target_loss"].mean()), float(ev["energy"].mean()), float((ev["energy"] / j_star).mean())))
print("guidance λ   target loss [rad²]   energy [rad²/s]   J / J_oracle")
for lam, tl, en, ratio in sweep:
    print(f"{lam:9.2f}   {tl:16.2e}   {en:14.3f}   {ratio:10.2f}")

# %% [markdown]
# ## Figure

# %%
floor = 1e-10
k = int(np.argmax(results["sedc-cl"]["energy"] / j_star))  # the task where SEDC spends most above the optimum
t_y = np.arange(system.horizon + 1) * system.dt
fig, axes = plt.subplots(2, 2, figsize=(11.5, 8.5))
ax = axes[0, 0]
markers = {"sedc": "o", "sedc-cl": "s", "nmpc": "D", "oracle": "^", "pid": "v"}
for i, (name, r) in enumerate(results.items()):
    ax.scatter(np.maximum(r["energy"], floor), np.maximum(r["target_loss"], floor), s=12, alpha=0.5, color=f"C{i}", marker=markers[name])
    ax.scatter([r["energy"].mean()], [max(r["target_loss"].mean(), floor)], s=110 if name == "nmpc" else 60,
               color=f"C{i}", edgecolor="k", marker=markers[name], label=name)
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel("energy J = Σ dt ‖u_t‖² [rad²/s]")
ax.set_ylabel(f"target loss [rad²] (below {floor:g} drawn at {floor:g})")
ax.set_title("Per task (small) and mean (large markers)")
ax.legend(fontsize=8)
ax = axes[0, 1]
for i in range(system.n):
    ax.plot(t_y, results["sedc-cl"]["y"][k, :, i], color=f"C{i}", lw=1.2)
    ax.plot(t_y, results["oracle"]["y"][k, :, i], color=f"C{i}", lw=1, ls="--")
ax.scatter(np.full(system.n, t_y[-1]), yf[k], marker="x", color="k", zorder=5, label="target yf")
ax.set_xlabel("time t [s]")
ax.set_ylabel("phase θ_i [rad]")
ax.set_title(f"Task {k}: SEDC closed loop (solid), oracle (dashed)", fontsize=10)
ax.legend(fontsize=8)
ax = axes[1, 0]
for j, (lam, tl, en, _) in enumerate(sweep):
    ax.scatter([en], [tl], s=50, color="C1")
    ax.annotate(f"λ = {lam:g}", (en, tl), textcoords="offset points", xytext=(6, 4 - 12 * (j % 2)), fontsize=8)
ax.plot([s[2] for s in sweep], [s[1] for s in sweep], color="C1", lw=0.8)
ax.axvline(j_star.mean(), color="C3", ls=":", label="oracle energy J*")
ax.set_xscale("log")
ax.set_yscale("log")
ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
ax.margins(x=0.15, y=0.15)
ax.set_xlabel("mean energy J [rad²/s]")
ax.set_ylabel("mean target loss [rad²]")
ax.set_title("SEDC closed loop: energy guidance scale λ")
ax.legend(fontsize=8)
ax = axes[1, 1]
names = list(results)
x = np.arange(len(names))
trained = [n for n in names if n not in ("nmpc", "oracle")]  # model-based MPC has nothing to learn
ax.bar([names.index(n) - 0.2 for n in trained], [results[n]["train_seconds"] for n in trained], 0.4, label="fit / train (once)")
ax.bar(x + 0.2, [results[n]["plan_seconds"] for n in names], 0.4, label="plan (per task)")
for n in ("nmpc", "oracle"):
    ax.text(names.index(n) - 0.2, results[n]["plan_seconds"], "true model,\nno training", fontsize=7, ha="center", va="bottom", rotation=90)
ax.set_xticks(x, names)
ax.set_yscale("log")
ax.set_xlabel("method")
ax.set_ylabel("wall time [s]")
ax.set_title("Cost in time (one CPU thread)")
ax.legend(fontsize=8)
fig.suptitle(f"SEDC on kuramoto (n = {system.n}) from {len(data)} random trajectories, against MPC and PID")
path = save_figure(fig, Path(args.out) / "04_sedc_kuramoto.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
