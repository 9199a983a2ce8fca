"""Guided self-finetuning (GSF, the seed paper's Algorithm 1) of a fitted `sedc.SEDC` model.

For each of R rounds:

1. draw start/target pairs (y_0, y_T) of ``gsf_samples`` pool trajectories;
2. sample plans for them with energy guidance (``gsf_guidance_scale``), always open loop and in
   batches of `GSF_BATCH` whatever the model's planning settings (``execution``,
   ``plan_batch``), so that what GSF learns depends on training settings only;
3. simulate the recovered controls from y_0 in the true system: the only use of the simulator
   in `fit` (counted in ``model.simulated_trajectories``);
4. add the simulated (y, u), all of them or those the filter accepts, to the pool, holding a
   ``validation_fraction`` of them out (at least `MIN_VALIDATION`);
5. fine-tune (Adam, ``gsf_learning_rate``, constant) while the validation loss decreases:
   checks every ``gsf_eval_every`` steps and after the last, stop after ``gsf_patience``
   checks without improvement, keep the best weights.

Batches: with ``gsf_new_fraction`` f = 0 they are drawn uniformly from the augmented pool
(Algorithm 1); with f > 0 (the toolkit's) a share f_r = 1 − (1 − f)^r of round r's batch comes
from the self-generated trajectories (`generated_share`), so each round moves the fine-tuning
target further towards the guided plans. Early stopping watches ``gsf_validation``: the
current round's held-out generated trajectories ('latest', the toolkit's) or every round's plus
held-out data in the batches' proportion ('mixed'). Validated on data alone, every step
towards the guided (cheaper) distribution looks worse.

GSF draws from generators of its own (seeded from the model seed), not from the initial
training's, so a model that adopts another's round-0 weights (`SEDC.fit` with ``start_from``)
runs exactly the rounds it would have run after training them itself.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from dynamics import Trajectories
from dynamics.metrics import energy, target_loss

from .training import optimise

if TYPE_CHECKING:  # pragma: no cover
    from .model import SEDC

#: Tasks GSF samples together (fixed: sampling batches change the noise draws).
GSF_BATCH = 256
#: Fewest held-out generated trajectories per round (when a round accepts enough).
MIN_VALIDATION = 16


def generated_share(new_fraction: float, round_index: int) -> float:
    """Share of self-generated trajectories in GSF round ``round_index``'s (1, 2, …) batches:
    ``f_r = 1 − (1 − f)^r`` with ``f = new_fraction``.

    With a fixed share the batches' mixture hardly moves once the first guided rounds are in
    the pool (later rounds add trajectories like those already there), and fine-tuning
    re-fits the same mixture. The growing share keeps the random-control data in every batch
    (their (y0, yf) coverage) at a falling weight."""
    if round_index < 1:
        raise ValueError(f"round_index counts GSF rounds from 1; got {round_index!r}")
    return 1.0 - (1.0 - new_fraction) ** round_index


def _derived_seed(*key: int) -> int:
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0] >> 1)


def run_gsf(model: "SEDC", train: Trajectories, val: Trajectories,
            on_round: Callable[[int, "SEDC"], None] | None = None) -> None:
    """The GSF rounds of the module docstring on a fitted ``model``; appends one record per
    round to ``model.history["gsf"]`` (mean energy and target loss of the round's accepted
    plans, simulated in the true system: the rollouts the filter keeps, not all generated ones,
    nan where none is kept; generated and accepted counts, fine-tuning steps, validation loss before and after,
    ``best_step`` (0: fine-tuning did not beat the round's starting weights), pool size,
    seconds) and leaves the pool in ``model.pool``."""
    cfg = model.config
    system = model.system
    pool, new, new_val = train, None, None
    rng = np.random.default_rng(np.random.SeedSequence(model.seed, spawn_key=(12,)))
    gen = torch.Generator(device=model.device).manual_seed(_derived_seed(model.seed, 13))
    for r in range(cfg.gsf_rounds):
        t0 = time.perf_counter()
        idx = rng.choice(len(pool), size=min(cfg.gsf_samples, len(pool)), replace=False)
        y0, yT = pool.y[idx, 0], pool.y[idx, -1]
        x0 = np.asarray(pool.starts[idx], dtype=np.float64)  # the full start states the simulator needs (y0 itself but on the jellyfish)
        u = model.generate_controls(y0, yT, cfg.gsf_guidance_scale, seed=model.seed + 1000 + r, batch=GSF_BATCH)
        finite = np.isfinite(u).all(axis=(1, 2))
        u = np.where(finite[:, None, None], u, 0.0)
        with np.errstate(over="ignore", invalid="ignore"):  # diverging rollouts are dropped below
            y_sim = model.simulate(x0, u)  # the true system's states, not the model's
        tl = target_loss(y_sim[:, -1], yT)
        J = energy(u, system.dt, system.dx)
        keep = finite & np.isfinite(y_sim).all(axis=(1, 2)) & np.isfinite(tl)
        if cfg.gsf_filter == "target-quantile" and keep.any():
            keep &= tl <= np.quantile(tl[keep], cfg.gsf_filter_quantile)
        record: dict[str, Any] = {"round": r + 1, "energy": float(np.mean(J[keep])) if keep.any() else float("nan"),
                                  "target_loss": float(np.mean(tl[keep])) if keep.any() else float("nan"),
                                  "generated": int(len(idx)), "accepted": int(keep.sum())}
        if keep.sum() >= 2:
            fresh = Trajectories(y_sim[keep], u[keep], None if pool.x0 is None else x0[keep])
            order = rng.permutation(len(fresh))
            n_val = min(len(fresh) - 1, max(MIN_VALIDATION, int(round(cfg.validation_fraction * len(fresh)))))
            fresh_val, fresh_train = fresh[np.sort(order[:n_val])], fresh[np.sort(order[n_val:])]
            pool = pool.concat(fresh_train)
            new = fresh_train if new is None else new.concat(fresh_train)
            new_val = fresh_val if new_val is None else new_val.concat(fresh_val)
            f = generated_share(cfg.gsf_new_fraction, r + 1)
            if cfg.gsf_validation == "latest":
                val_pool = fresh_val
            else:  # every round's held-out generated trajectories plus data, in the batches' proportion
                share = f if f > 0 else len(new) / len(pool)
                n_old = min(len(val), int(round(len(new_val) * (1 - share) / share)))
                val_pool = new_val.concat(val[np.arange(n_old)]) if n_old else new_val
            B = min(cfg.batch_size, len(pool))
            n_new = int(round(f * B))
            pool_now, new_now = pool, new

            def pick(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
                a = torch.randint(0, len(pool_now), (B - n_new,), generator=g, device=model.device).cpu().numpy()
                b = torch.randint(0, len(new_now), (n_new,), generator=g, device=model.device).cpu().numpy()
                ya, ua = model.batch(pool_now, a)
                yb, ub = model.batch(new_now, b)
                return torch.cat([ya, yb]), torch.cat([ua, ub])

            out = optimise(model, pick, cfg.gsf_max_steps, cfg.gsf_learning_rate, gen, f"GSF round {r + 1}",
                           val=val_pool, eval_every=cfg.gsf_eval_every, patience=cfg.gsf_patience, schedule=None)
            record.update(finetune_steps=out["steps"], val_loss_before=out["val_loss_before"],
                          val_loss_after=out["best_val_loss"], best_step=out["best_step"], validation_size=len(val_pool))
        record.update(pool_size=len(pool), seconds=time.perf_counter() - t0)
        model.history["gsf"].append(record)
        model.pool = pool
        if on_round is not None:
            on_round(r + 1, model)
    model.pool = pool
