"""Training of an `sedc.SEDC` model: the optimiser loop, validation, and the inverse model's own steps.

Losses (`SEDC.losses`): for a trajectory x0 (standardized), a step k ~ U{0..K−1} and
ε ~ N(0, I), the x0-prediction loss ‖x0 − D(x^k, k, y0, yf)‖² with x^k = q_sample(x0, k, ε)
(start and target inpainted), plus with DSD the inverse-dynamics loss ‖u_t − f_φ(y_t, y_{t+1})‖²
on the transitions of the batch (standardized controls, teacher-forced components).

`optimise` runs Adam on their sum with gradient-norm clipping and a learning-rate schedule
(`SEDCConfig.lr_schedule`: cosine to 5 % of the rate, or the paper's step decay ×0.1 at half
the steps; constant for GSF fine-tuning), optionally with early stopping on a validation set.
Adam runs in its ``fused`` form (one kernel for the whole update of every tensor; the same
update as the per-tensor loop that is PyTorch's default on the CPU, to float rounding) and the
clip in its ``foreach`` form (the same numbers), in less time. The clip bounds the global
gradient norm of every step, ``g ← g · min(1, grad_clip / ‖g‖₂)`` over all trained tensors.
`train_inverse` runs the toolkit's extra steps of the inverse model alone on every training
transition (``inverse_steps``; the paper trains it jointly only).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from dynamics import Trajectories

from .inverse import CONV_KINDS

if TYPE_CHECKING:  # pragma: no cover
    from .model import SEDC

Losses = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
#: Most validation trajectories per check (fixed steps and noise, so checks are comparable).
VALIDATION_CAP = 1024
#: Diffusion steps at which every validation trajectory is scored: a stratified grid
#: k_j = ⌊(j + ½) K / S⌋, j < S, each with its own fixed noise. One random k per trajectory, as
#: in training, made a GSF round's check on its few held-out trajectories vary by ±5 % between
#: checks, more than fine-tuning moved it, so early stopping undid the round.
VALIDATION_STEPS = 8
#: Offset of the validation seed from the model seed.
VALIDATION_SEED = 7919


def scheduler(opt: torch.optim.Optimizer, kind: str | None, steps: int, lr: float) -> Any:
    """The learning-rate schedule of `optimise`: ``"cosine"`` (to 5 % of ``lr`` at ``steps``),
    ``"step"`` (×0.1 after half the steps) or None (constant)."""
    if kind == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1), eta_min=0.05 * lr)
    if kind == "step":
        return torch.optim.lr_scheduler.StepLR(opt, step_size=max(steps // 2, 1), gamma=0.1)
    if kind is None:
        return None
    raise ValueError(f"unknown learning-rate schedule {kind!r}")


def validation_loss(model: "SEDC", val: Trajectories, seed: int, losses: Losses | None = None) -> tuple[float, float]:
    """Mean ``(diffusion, inverse)`` loss on up to `VALIDATION_CAP` trajectories of ``val``, each
    scored at the `VALIDATION_STEPS` stratified diffusion steps with noise drawn from ``seed``
    (the same draws on every call, so two calls compare weights, not draws)."""
    loss_fn = model.losses if losses is None else losses
    gen = torch.Generator(device=model.device).manual_seed(seed)
    K = model.schedule.K
    grid = torch.tensor(sorted({min(int((j + 0.5) * K / VALIDATION_STEPS), K - 1) for j in range(VALIDATION_STEPS)}),
                        device=model.device)
    idx = np.arange(min(len(val), VALIDATION_CAP))
    rows = np.repeat(idx, len(grid))
    ks = grid.repeat(len(idx))
    for m in model.modules():
        m.eval()
    with torch.no_grad():
        tot_d = tot_i = 0.0
        for s in range(0, len(rows), 256):
            part = rows[s : s + 256]
            y, u = model.batch(val, part)
            k = ks[s : s + 256]
            noise = torch.randn((len(part), model.T + 1, model.channels), generator=gen, device=model.device)
            d, i = loss_fn(y, u, k, noise)
            tot_d += float(d) * len(part)
            tot_i += float(i) * len(part)
    for m in model.modules():
        m.train()
    return tot_d / len(rows), tot_i / len(rows)


def optimise(model: "SEDC", pick: Callable[[torch.Generator], tuple[torch.Tensor, torch.Tensor]], steps: int, lr: float,
             gen: torch.Generator, desc: str, val: Trajectories | None = None, eval_every: int = 0, patience: int = 0,
             schedule: str | None = "cosine", losses: Losses | None = None,
             params: list[torch.nn.Parameter] | None = None) -> dict[str, Any]:
    """Adam on ``loss_a + loss_b`` for up to ``steps`` batches from ``pick(gen)``.

    With ``val``: the validation loss (`validation_loss`) is checked before the first step,
    every ``eval_every`` steps and after the last step (so ``steps`` below ``eval_every``
    still gets one check); the best state is kept and training stops after ``patience``
    checks without improvement (early stopping). ``losses(y, u, k, noise)`` and ``params``
    replace the model's losses and parameters (a subclass trains an extra network on the same
    batches, as `sedc.DiffPhyCon` does its control prior). Returns ``steps`` (taken),
    ``val_loss_before``, ``best_val_loss`` and ``best_step`` (0: nothing beat the starting
    weights, which are restored)."""
    params = model.parameters() if params is None else params
    loss_fn = model.losses if losses is None else losses
    opt = torch.optim.Adam(params, lr=lr, fused=True)
    sched = scheduler(opt, schedule, steps, lr)
    best = before = float("nan")
    best_state, bad, done, best_step = None, 0, 0, 0
    vseed = model.seed + VALIDATION_SEED
    if val is not None:
        best = before = sum(validation_loss(model, val, vseed, losses))
        best_state = model.snapshot()
    bar = tqdm(range(steps), desc=desc, disable=model.config.quiet, leave=False)
    for step in bar:
        y, u = pick(gen)
        k, noise = model.draw(gen, y.shape[0])
        la, lb = loss_fn(y, u, k, noise)
        opt.zero_grad(set_to_none=True)
        (la + lb).backward()
        torch.nn.utils.clip_grad_norm_(params, model.config.grad_clip, foreach=True)
        opt.step()
        if sched is not None:
            sched.step()
        done = step + 1
        if step % 50 == 0:
            bar.set_postfix(diff=f"{la.item():.3g}", inv=f"{lb.item():.3g}")
        if val is not None and (done % eval_every == 0 or done == steps):
            v = sum(validation_loss(model, val, vseed, losses))
            if v < best:
                best, best_state, bad, best_step = v, model.snapshot(), 0, done
            else:
                bad += 1
                if bad >= patience:
                    break
    if best_state is not None:
        model.restore(best_state)
    return {"steps": done, "val_loss_before": before if val is not None else None,
            "best_val_loss": best if val is not None else None, "best_step": best_step if val is not None else None}


def transitions(model: "SEDC", data: Trajectories) -> tuple[torch.Tensor, torch.Tensor]:
    """Every transition of ``data`` as standardized inverse-model inputs ``(n T, *feature_shape)``
    and standardized controls ``(n T, M)``, trajectory by trajectory."""
    y = torch.as_tensor(data.y, dtype=torch.float32, device=model.device)
    u = torch.as_tensor(data.u, dtype=torch.float32, device=model.device)
    feats = model.features(y[:, :-1], y[:, 1:]).reshape(-1, *model.feature_shape)
    un = model.standardize_u(u).reshape(-1, model.M)
    return feats, un


def fit_inverse_linear(model: "SEDC", train: Trajectories) -> float | None:
    """The inverse model's closed-form part (`sedc.InverseDynamics.fit_linear`) on every training
    transition, before any gradient step; its RMS residual (standardized control units), or
    None where the model has none (no DSD, the paper's AR-MLP, the field convolution)."""
    if model.inverse is None:
        return None
    return model.inverse.fit_linear(*transitions(model, train))


def train_inverse(model: "SEDC", train: Trajectories, gen: torch.Generator) -> float:
    """``inverse_steps`` Adam steps on ‖u_t − f_φ(y_t, y_{t+1})‖² alone (cosine decay to 1 % of
    ``inverse_learning_rate``), batches of ``inverse_batch`` (``inverse_field_batch`` for the
    convolutions) drawn from all (trajectory, t) pairs; returns seconds."""
    cfg = model.config
    if model.inverse is None or cfg.inverse_steps == 0:
        return 0.0
    t0 = time.perf_counter()
    feats, un = transitions(model, train)
    params = list(p for p in model.inverse.parameters() if p.requires_grad)
    opt = torch.optim.Adam(params, lr=cfg.inverse_learning_rate, fused=True)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.inverse_steps, eta_min=0.01 * cfg.inverse_learning_rate)
    B = min(cfg.inverse_field_batch if model.inverse_kind in CONV_KINDS else cfg.inverse_batch, feats.shape[0])
    bar = tqdm(range(cfg.inverse_steps), desc=f"SEDC inverse model {model.system.name}", disable=cfg.quiet, leave=False)
    for step in bar:
        idx = torch.randint(0, feats.shape[0], (B,), generator=gen, device=model.device)
        loss = ((model.inverse.teacher_forced(feats[idx], un[idx]) - un[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
        opt.step()
        sched.step()
        if step % 100 == 0:
            bar.set_postfix(loss=f"{loss.item():.3g}")
    return time.perf_counter() - t0
