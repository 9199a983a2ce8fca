# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 6. The rank-deficient system: why the least-norm control splits u1 = u2
#
# `dy/dt = A y + B u` with `A = [[0, 1], [−1, −0.5]]` and `B = [[0, 0], [1, 1]]`: both inputs
# push the same velocity, so only `u1 + u2` acts. `B` has rank 1 and a null space spanned by
# `n = (1, −1)/√2`; any control `u + c n` moves the state exactly as `u` does. Splitting
# `u = (u·r) r + (u·n) n` with `r = (1, 1)/√2`, the energy `‖u‖² = (u·r)² + (u·n)²` is least
# when the null-space part is zero: the minimum-energy control lies in the range of `Bᵀ`,
# i.e. `u1 = u2`. The system is still controllable (`[B, AB]` has rank 2): the rank
# deficiency is in the inputs, not in what can be reached.
#
# A learned controller sees data whose controls `u ~ N(0, I)` have a null-space part as
# large as the useful one. With decoupled state diffusion (DSD), SEDC generates states only
# and an inverse model `f_φ(y_t, y_{t+1})` regresses the controls: since the transition fixes
# only `u1 + u2`, least squares learns the conditional mean `E[u | u1 + u2 = s] = (s/2, s/2)`:
# the least-norm split, without being told, on true transitions. On generated states the
# network part of the inverse model still leaks some null-space control, so SEDC also drops
# the control directions the plant cannot see (`least_norm`, on by default: the null space of
# the one-step input map that the training data show, here `n`); the run shows DSD with and
# without it. Joint diffusion of
# `[y, u]` (`dsd=False`) instead samples the whole control distribution, null-space part
# included.
#
# Run: `python examples/06_rank_deficient.py [--smoke] [--out FOLDER]`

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
parser = argparse.ArgumentParser(description="The rank-deficient system: least-norm split and what DSD learns")
parser.add_argument("--smoke", action="store_true", help="tiny sizes: runs in seconds (used by the tests)")
parser.add_argument("--out", default=".", help="folder for the figure (default: the current folder)")
args, _ = parser.parse_known_args()
start = time.perf_counter()
preset = "smoke" if args.smoke else "cpu"
n_train, n_tasks = (64, 3) if args.smoke else (300, 20)
# a cut-down cpu preset without GSF: about half a minute per model on one core
small = {} if args.smoke else dict(unet_base=8, train_steps=300, diffusion_steps=20, inverse_steps=800, inverse_batch=512, gsf_rounds=0)

# %% [markdown]
# ## The input matrix, its null space and the Gramian

# %%
system = dynamics.make("rank_deficient")
T, dt = system.horizon, system.dt
A, B = system.A, system.B
_, sv, Vt = np.linalg.svd(B)
rank_B = int((sv > 1e-12 * sv.max()).sum())
r_dir, n_dir = Vt[0], Vt[1]  # range of Bᵀ and null space of B (unit vectors)
n_dir = n_dir * np.sign(n_dir[0])
r_dir = r_dir * np.sign(r_dir[0])
ctrb = np.hstack([B, A @ B])
me_ctrl = classical.MinimumEnergy(system)
y0, yf = system.tasks(n_tasks, seed=0)
me = me_ctrl.plan(y0, yf)
u_star, j_star = me.u, system.energy(me.u)
lam_W = np.linalg.eigvalsh(me.info["gramian"])
print(f"rank_deficient: A = {A.tolist()}, B = {B.tolist()}, T = {T}, dt = {dt} s")
print(f"singular values of B: {', '.join(f'{s:.4f}' for s in sv)} → rank(B) = {rank_B}; "
      f"null space n = ({n_dir[0]:.4f}, {n_dir[1]:.4f}), range of Bᵀ r = ({r_dir[0]:.4f}, {r_dir[1]:.4f}); B n = {np.abs(B @ n_dir).max():.1e}")
print(f"rank [B, AB] = {np.linalg.matrix_rank(ctrb)} (controllable); ZOH Gramian eigenvalues {lam_W[0]:.5f}, {lam_W[1]:.5f} "
      f"(rank {me.info['gramian_rank']})")

# %% [markdown]
# ## The least-norm control
#
# The exact solution `u*_t = B_dᵀ (A_dᵀ)^{T−1−t} W⁻¹ d` is a multiple of `B_dᵀ`'s rows, whose
# two entries are equal. Putting the whole force on `u1` (`u = (u1 + u2, 0)`) moves the
# state identically and costs twice the energy; adding `α·|u*|` along `n` costs
# `J*(1 + α²)` when the added part has the norm of `u*`.

# %%
ev_star = dynamics.evaluate(system, y0, yf, u_star)
u_one = np.stack([u_star.sum(-1), np.zeros_like(u_star[..., 0])], axis=-1)
ev_one = dynamics.evaluate(system, y0, yf, u_one)
print(f"minimum-energy control on {n_tasks} tasks: max |u1 − u2| = {np.abs(u_star[..., 0] - u_star[..., 1]).max():.1e}, "
      f"mean J* = {j_star.mean():.4f} (control units)²·s, target loss {ev_star['target_loss'].mean():.1e} (state units²)")
print(f"all of it on u1: identical states (max |Δy| = {np.abs(ev_one['y'] - ev_star['y']).max():.1e}), "
      f"energy ratio J / J* = {(ev_one['energy'] / j_star).mean():.4f}")
alphas = np.linspace(-1.5, 1.5, 7 if args.smoke else 61)
null_part = np.linalg.norm(u_star, axis=-1, keepdims=True) * n_dir  # |u*_t| along n at every t
J_alpha = np.array([system.energy(u_star + a * null_part).mean() for a in alphas]) / j_star.mean()
miss_alpha = max(float(dynamics.evaluate(system, y0, yf, u_star + a * null_part)["target_loss"].max()) for a in alphas[:: max(1, len(alphas) // 6)])
print(f"adding α|u*| n: J/J* from {J_alpha.min():.4f} (α = {alphas[np.argmin(J_alpha)]:+.2f}) to {J_alpha.max():.4f} (|α| = {alphas.max():.1f}); "
      f"target loss stays ≤ {miss_alpha:.1e}")

# %% [markdown]
# ## What SEDC learns, with DSD and without

# %%
data = system.dataset(n_train, seed=0)


def split(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Energies of the range part (u·r) r and the null-space part (u·n) n, per task."""
    return dt * ((u @ r_dir) ** 2).sum(-1), dt * ((u @ n_dir) ** 2).sum(-1)


jr_data, jn_data = split(data.u)
print(f"{len(data)} training trajectories, u ~ N(0, I): null-space share of the energy "
      f"{(jn_data / (jr_data + jn_data)).mean():.3f}, corr(u1, u2) = {np.corrcoef(data.u[..., 0].ravel(), data.u[..., 1].ravel())[0, 1]:+.3f}")
floor = np.sqrt(np.mean(((data.u[..., 0] - data.u[..., 1]) / 2) ** 2))
runs = {"min-energy": {"u": u_star, "ev": ev_star}}
VARIANTS = (("SEDC, DSD (inverse model)", dict(dsd=True)),
            ("SEDC, DSD, least_norm=False", dict(dsd=True, least_norm=False)),
            ("SEDC, joint [y, u] (dsd=False)", dict(dsd=False)))
for label, switches in VARIANTS:
    dsd = switches["dsd"]
    t0 = time.perf_counter()
    model = sedc.SEDC(system, preset=preset, seed=0, quiet=True, **switches, **small).fit(data)
    fit_s = time.perf_counter() - t0
    plan = model.plan(y0, yf)
    ev = dynamics.evaluate(system, y0, yf, plan.u)
    runs[label] = {"u": plan.u, "ev": ev, "fit_seconds": fit_s}
    extra = ""
    if dsd and switches.get("least_norm", True):
        print(f"{label}: control null space the plant cannot see, read from the training data: {model.control_null_space()[:, 0].round(4)}")
    if dsd:
        h = model.history["train"]
        extra = (f"; inverse model RMSE {h['inverse_control_rmse']:.3f} on the true transitions of the {h['val_size']} "
                 f"held-out trajectories, against the unidentifiable part √mean(((u1 − u2)/2)²) = {floor:.3f} over all "
                 f"{len(data)} training trajectories (√(1/2) ≈ 0.707 for the distribution)")
    print(f"{label}: trained in {fit_s:.1f} s{extra}")
print("method                            J / J*    null-space share of J   mean |u1 − u2|   corr(u1, u2)   target loss")
print(f"{'(training data)':32s}  {'':7s}   {(jn_data / (jr_data + jn_data)).mean():18.4f}   {np.abs(data.u[..., 0] - data.u[..., 1]).mean():14.4f}   "
      f"{np.corrcoef(data.u[..., 0].ravel(), data.u[..., 1].ravel())[0, 1]:+12.4f}")
for label, r in runs.items():
    u = r["u"]
    jr, jn = split(u)
    r["jr"], r["jn"] = jr, jn
    corr = np.corrcoef(u[..., 0].ravel(), u[..., 1].ravel())[0, 1]
    print(f"{label:32s}  {(r['ev']['energy'] / j_star).mean():7.3f}   {(jn / (jr + jn)).mean():18.4f}   "
          f"{np.abs(u[..., 0] - u[..., 1]).mean():14.4f}   {corr:+12.4f}   {r['ev']['target_loss'].mean():.2e}")

# %% [markdown]
# ## Figure

# %%
k = int(np.argmax(j_star))
t_u = np.arange(T) * dt
fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
ax = axes[0, 0]
ax.step(t_u, u_star[k, :, 0], where="post", lw=3, alpha=0.5, label="u1 (least norm)")
ax.step(t_u, u_star[k, :, 1], where="post", ls="--", label="u2 (least norm)")
ax.step(t_u, u_one[k, :, 0], where="post", ls=":", color="k", label="u1 alone = u1 + u2 (same states, 2× energy)")
ax.set_xlabel("time t [s]")
ax.set_ylabel("control u [control units]")
ax.set_title(f"Minimum-energy control, task {k}: u1 = u2")
ax.legend(fontsize=8)
ax = axes[0, 1]
ax.plot(alphas, J_alpha, lw=2, label="J(u* + α|u*| n) / J*, re-computed")
ax.plot(alphas[::5], 1 + alphas[::5] ** 2, ls="none", marker="o", color="k", ms=4, label="1 + α²")
ax.set_xlabel("null-space amount α [-]")
ax.set_ylabel("energy ratio J / J* [-]")
ax.set_title("Null-space controls cost energy and do nothing")
ax.legend(fontsize=8)
ax = axes[1, 0]
ax.scatter(data.u[:50, :, 0].ravel(), data.u[:50, :, 1].ravel(), s=4, color="lightgray", label="training data")
ax.scatter(u_star[..., 0].ravel(), u_star[..., 1].ravel(), s=30, color="C0", label="min-energy")
for label, color in (("SEDC, joint [y, u] (dsd=False)", "C2"), ("SEDC, DSD, least_norm=False", "C3"), ("SEDC, DSD (inverse model)", "C1")):
    ax.scatter(runs[label]["u"][..., 0].ravel(), runs[label]["u"][..., 1].ravel(), s=8, alpha=0.7, color=color, label=label)
lim = 1.1 * max(np.abs(u_star).max(), *(np.abs(r["u"]).max() for r in runs.values()))
ax.plot([-lim, lim], [-lim, lim], color="k", lw=0.8, ls="--", label="u1 = u2 (range of Bᵀ)")
ax.set_xlim(-lim, lim)
ax.set_ylim(-lim, lim)
ax.set_xlabel("u1 [control units]")
ax.set_ylabel("u2 [control units]")
ax.set_title("The split of the controls, all tasks and steps")
ax.legend(fontsize=7, loc="upper left")
ax = axes[1, 1]
labels = list(runs)
x = np.arange(len(labels))
jr_m = np.array([runs[lb]["jr"].mean() for lb in labels])
jn_m = np.array([runs[lb]["jn"].mean() for lb in labels])
ax.bar(x, jr_m, 0.6, label="range part (u·r)², acts on the state")
ax.bar(x, jn_m, 0.6, bottom=jr_m, label="null-space part (u·n)², wasted")
ax.set_xticks(x, ["min-energy", "SEDC\nDSD", "SEDC DSD\nno least norm", "SEDC\njoint"])
ax.set_xlabel("method")
ax.set_ylabel("mean energy J [(control units)²·s]")
ax.set_title("Where the energy goes")
ax.legend(fontsize=8)
fig.suptitle("rank_deficient: only u1 + u2 acts; least norm splits u1 = u2")
path = save_figure(fig, Path(args.out) / "06_rank_deficient.png")
print(f"figure: {path}   ({time.perf_counter() - start:.1f} s)")
