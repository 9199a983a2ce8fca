"""`BehaviourCloning`: a goal-conditioned policy regressed on hindsight-relabelled data."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dynamics import ControlSystem, Plan, Plant, Trajectories

from . import _policy
from ._common import check_data, check_preset, check_seed, check_system, prepare_tasks


@dataclass(frozen=True)
class BCConfig:
    """Settings of `BehaviourCloning`. Steps are optimiser steps."""

    hidden: int = 256
    """Width of the policy MLP's hidden layers."""
    layers: int = 3
    """Number of hidden layers of the policy MLP."""
    relabel: str = "future"
    """Goal relabelling: "final" (each trajectory's final state) or "future" (final state mixed with later states of the same trajectory)."""
    final_fraction: float = 0.5
    """With relabel="future": fraction of regression pairs whose goal is the final state (the rest: a uniformly drawn later state)."""
    batch_size: int = 512
    """Relabelled (state, goal, control) rows per optimiser step."""
    learning_rate: float = 1e-3
    """Adam learning rate (cosine decay to 5 % of it over max_steps)."""
    max_steps: int = 8000
    """Upper bound on optimiser steps (early stopping usually ends training first)."""
    eval_every: int = 200
    """Steps between two validation evaluations."""
    patience: int = 8
    """Evaluations without a validation improvement before training stops."""
    validation_fraction: float = 0.1
    """Fraction of the trajectories held out for early stopping and the policy's std."""
    validation_rows: int = 20000
    """At most this many final-goal rows of the held-out trajectories are evaluated."""


#: The three presets: "smoke" (tiny, for tests), "cpu" (the toolkit's sizes for one CPU core),
#: "paper" (BPPO's released behaviour-cloning network, 2 x 1024,
#: learning rate 1e-4, for a GPU).
PRESETS: dict[str, BCConfig] = {
    "smoke": BCConfig(hidden=64, layers=2, batch_size=256, max_steps=300, eval_every=50, patience=3),
    "cpu": BCConfig(),
    "paper": BCConfig(hidden=1024, layers=2, learning_rate=1e-4, max_steps=200_000, eval_every=1000, patience=20),
}


def make_config(defaults: Any, presets: dict[str, Any], preset: str, config: Any, overrides: dict[str, Any]) -> Any:
    """The config of ``preset`` (or ``config``) with ``overrides`` replacing single fields;
    unknown field names raise ValueError listing the valid ones."""
    check_preset(preset)
    base = presets[preset] if config is None else config
    if not isinstance(base, type(defaults)):
        raise ValueError(f"config must be a {type(defaults).__name__}; got {type(base).__name__}")
    valid = [f.name for f in dataclasses.fields(base)]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ValueError(f"unknown setting(s) {', '.join(unknown)}; valid settings: {', '.join(valid)}")
    return dataclasses.replace(base, **overrides)


class BehaviourCloning:
    """Goal-conditioned behaviour cloning (Pomerleau 1988, ALVINN: a network regressed onto
    recorded control actions), with hindsight goal relabelling.

    Policy: ``u_t = π(y_t, yf, k)`` with ``k = T - t`` control intervals to go (equivalently the
    time ``t / T`` of a task that starts at 0). Inputs are the `GoalEncoder` features (state,
    goal, their difference, angular components as sin/cos, ``k / T``), standardised with the
    training pairs' statistics; outputs are standardised controls.

    Objective (regression on relabelled data ``D``; ``z = (u - mean_u) / std_u``):

        minimise_θ  E_{(i, t, s) ~ D} ‖ μ_θ(y_{i,t}, y_{i,s}, s - t) − z_{i,t} ‖²

    over pairs ``t < s`` of one trajectory. ``relabel="final"`` uses ``s = T``: each
    trajectory's final state is its goal, which is exactly how test tasks are drawn (start and
    end of a random trajectory). ``relabel="future"`` (default) also uses later intermediate
    states ``y_s`` as goals with ``k = s - t`` intervals left: valid because every system is
    autonomous, it multiplies the distinct training pairs by ``(T + 1) / 2`` and contains the
    one-step inverse-dynamics pairs (``k = 1``); half the rows keep ``s = T`` so that the task
    distribution stays well represented.

    Training: Adam with cosine learning-rate decay, minibatches drawn with the seed; early
    stopping on the mean squared (standardised) control error of the held-out trajectories'
    final-goal rows; the best validation weights are kept. The Gaussian spread used by `BPPO`
    is the maximum-likelihood one given the mean, ``σ_j = RMS`` of the validation residuals.

    ``plan`` runs the mean policy closed loop in ``plant`` (default the system this controller
    was built with; ``plant.step(y_t, u_t, t)``), all tasks in one batch; ``Plan.y_pred`` holds
    the visited states.
    Controls are in the system's units, energy and target loss as in `dynamics.metrics`.

    ``Plan.info``: ``status`` per task, ``plan_seconds``, and ``training`` (steps, best and
    final validation MSE, baseline MSE of the constant mean control, rows, relabelling,
    ``train_seconds``).
    """

    def __init__(self, system: ControlSystem, preset: str = "cpu", seed: int = 0, config: BCConfig | None = None, **overrides: Any) -> None:
        self.system = check_system(system, "BehaviourCloning")
        self.seed = check_seed(seed)
        self.preset = preset
        self.config: BCConfig = make_config(BCConfig(), PRESETS, preset, config, overrides)
        if self.config.relabel not in _policy.RELABELS:
            raise ValueError(f"unknown relabel {self.config.relabel!r}; expected one of {', '.join(_policy.RELABELS)}")
        self.policy: _policy.GaussianPolicy | None = None
        self.diagnostics: dict[str, Any] = {}

    # ------------------------------------------------------------------ training
    def fit(self, data: Trajectories) -> "BehaviourCloning":
        """Fit the policy by regression on ``data`` (y (n, T+1, N), u (n, T, M)); no simulator
        calls. Returns ``self``."""
        start = time.perf_counter()
        data = check_data(self.system, data, "BehaviourCloning.fit")
        cfg = self.config
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))
        train, val = _policy.split_trajectories(len(data), cfg.validation_fraction, rng)
        T = data.u.shape[1]

        def rows(i: np.ndarray, t: np.ndarray, s: np.ndarray) -> dict[str, torch.Tensor]:
            b = _policy.relabel_batch(data.y, data.u, i, t, s)
            return {k: torch.as_tensor(v, dtype=torch.float32) for k, v in b.items()}

        stats = rows(*_policy.sample_pairs(train, T, 20000, rng, cfg.relabel, cfg.final_fraction))
        valid = rows(*_policy.final_pairs(val, T, cfg.validation_rows, rng))

        def build() -> _policy.GaussianPolicy:
            enc = _policy.GoalEncoder(self.system, stats["state"], stats["goal"], stats["remaining"])
            ctl = _policy.Standardizer(torch.as_tensor(data.u[train].reshape(-1, data.u.shape[2]), dtype=torch.float32))
            return _policy.GaussianPolicy(enc, ctl, cfg.hidden, cfg.layers)

        policy = _policy.seeded(self.seed, build)
        opt = torch.optim.Adam(policy.net.parameters(), lr=cfg.learning_rate)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(k, cfg.max_steps) / cfg.max_steps)))
        x_val = policy.encoder(valid["state"], valid["goal"], valid["remaining"])
        z_val = policy.controls(valid["control"])

        def val_mse() -> float:
            with torch.no_grad():
                return float(((policy.mean(x_val) - z_val) ** 2).mean())

        best, best_state, bad, step = val_mse(), copy_state(policy), 0, 0
        history = [best]
        for step in range(1, cfg.max_steps + 1):
            b = rows(*_policy.sample_pairs(train, T, cfg.batch_size, rng, cfg.relabel, cfg.final_fraction))
            x = policy.encoder(b["state"], b["goal"], b["remaining"])
            loss = ((policy.mean(x) - policy.controls(b["control"])) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            if step % cfg.eval_every == 0 or step == cfg.max_steps:
                v = val_mse()
                history.append(v)
                if v < best:
                    best, best_state, bad = v, copy_state(policy), 0
                else:
                    bad += 1
                    if bad >= cfg.patience:
                        break
        policy.load_state_dict(best_state)
        with torch.no_grad():
            resid = policy.mean(x_val) - z_val
            policy.log_std.copy_(torch.log(resid.pow(2).mean(0).sqrt().clamp_min(1e-3)))
        for p in policy.parameters():
            p.requires_grad_(False)
        self.policy = policy
        self.diagnostics = {
            "steps": int(step),
            "validation_mse": float(best),
            "validation_mse_history": [float(h) for h in history],
            "constant_baseline_mse": float((z_val**2).mean()),
            "policy_std": [float(s) for s in policy.log_std.exp()],
            "relabel": cfg.relabel,
            "train_trajectories": int(len(train)),
            "validation_rows": int(len(z_val)),
            "train_seconds": time.perf_counter() - start,
        }
        return self

    # ------------------------------------------------------------------ planning
    def plan(self, y0: Any, yf: Any, plant: Plant | ControlSystem | None = None) -> Plan:
        """Closed-loop controls steering ``y0`` (B, N) towards ``yf`` (B, N) in T intervals:
        ``u_t = μ(y_t, yf, T - t)``, ``y_{t+1} = plant.step(y_t, u_t, t)`` (``plant``: default the
        system). Returns `Plan` with ``u`` (B, T, M) and the visited states ``y_pred`` (B, T+1, N)."""
        if self.policy is None:
            raise ValueError("BehaviourCloning.plan needs a fitted policy; call fit(data) first")
        return run_policy(self.system, self.policy, y0, yf, {"training": self.diagnostics}, plant)


def copy_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A detached copy of ``module``'s state dict (to restore the best weights later)."""
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def run_policy(system: ControlSystem, policy: _policy.GaussianPolicy, y0: Any, yf: Any, info: dict[str, Any],
               plant: Plant | ControlSystem | None = None) -> Plan:
    """Validate the tasks, run ``policy`` closed loop in ``plant`` (default ``system``; see
    `_policy.closed_loop`) and wrap it as a `Plan` whose info adds ``status`` per task and
    ``plan_seconds`` to ``info``."""
    y0, yf = prepare_tasks(system, y0, yf)
    start = time.perf_counter()
    u, y, status = _policy.closed_loop(system, policy, y0, yf, plant)
    return Plan(u, y, {**info, "status": status, "plan_seconds": time.perf_counter() - start})
