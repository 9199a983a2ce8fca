"""`BPPO`: Behavior Proximal Policy Optimization (Zhuang et al. 2023) on offline trajectories."""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from dynamics import ControlSystem, Plan, Plant, Trajectories

from . import _policy
from ._common import check_data, check_seed, check_system
from .bc import BCConfig, BehaviourCloning, make_config, run_policy


@dataclass(frozen=True)
class BPPOConfig:
    """Settings of `BPPO` (the behaviour-cloning stage has its own `BCConfig`). Steps are
    optimiser steps; rewards are in units of the data's mean trajectory energy."""

    target_tolerance: float = 1e-3
    """Target loss, relative to the data's mean final-state variance, that costs as much as the data's mean energy: sets the weight λ of the terminal reward."""
    q_hidden: int = 256
    """Width of the Q network's hidden layers."""
    q_layers: int = 3
    """Hidden layers of the Q network."""
    q_steps: int = 6000
    """Optimiser steps of the Q evaluation of the behaviour policy."""
    q_learning_rate: float = 3e-4
    """Adam learning rate of the Q network (cosine decay to 5 % of it over q_steps)."""
    q_batch_size: int = 512
    """Transitions per Q step."""
    tau: float = 0.05
    """Polyak rate of the target Q network (BPPO: 0.05)."""
    target_update_every: int = 2
    """Q steps between target-network updates (BPPO: 2)."""
    goal_noise: float = 0.05
    """Std of the Gaussian goal perturbation, relative to each state component's std in the data."""
    goal_noise_fraction: float = 0.5
    """Fraction of Q-training transitions whose relabelled goal is perturbed (so that Q sees goals the recorded controls miss)."""
    value_samples: int = 8
    """Actions drawn from the behaviour policy per state for V(s) = E_{a~π_β} Q(s, a)."""
    ppo_steps: int = 1000
    """Policy-improvement steps (BPPO: 1000)."""
    ppo_learning_rate: float = 1e-4
    """Adam learning rate of the improved policy (BPPO: 1e-4)."""
    ppo_batch_size: int = 512
    """States per improvement step (BPPO: 512)."""
    clip_ratio: float = 0.25
    """Initial PPO clip ε (BPPO: 0.25)."""
    clip_decay: float = 0.96
    """Per-step decay factor of ε during the first decay_steps steps (BPPO: 0.96)."""
    lr_decay: float = 0.96
    """Learning-rate factor every 2 steps during the first decay_steps steps (BPPO: 0.96)."""
    decay_steps: int = 200
    """Steps during which ε and the learning rate decay (BPPO: 200)."""
    omega: float = 0.9
    """Asymmetric advantage weight: ω for A > 0, 1 - ω otherwise (BPPO: 0.9)."""
    entropy_weight: float = 0.0
    """Weight of the policy entropy bonus (BPPO: 0)."""
    grad_clip: float = 0.5
    """Gradient-norm clip of each improvement step (BPPO: 0.5)."""
    evaluation_rows: int = 5000
    """At most this many held-out (state, final goal) rows for the offline performance estimate."""


#: "smoke": tiny, for tests; "cpu": the toolkit's sizes for one CPU core; "paper": BPPO's released network sizes (Q 2 x 1024, learning rate 1e-4), for a GPU.
PRESETS: dict[str, BPPOConfig] = {
    "smoke": BPPOConfig(q_hidden=64, q_layers=2, q_steps=200, q_batch_size=256, ppo_steps=30, ppo_batch_size=256, value_samples=4, evaluation_rows=500),
    "cpu": BPPOConfig(),
    "paper": BPPOConfig(q_hidden=1024, q_layers=2, q_steps=200_000, q_learning_rate=1e-4),
}


def clipped_surrogate(ratio: torch.Tensor, advantage: torch.Tensor, clip: float) -> torch.Tensor:
    """PPO's clipped objective per sample (Schulman et al. 2017, eq. 7), the objective of BPPO's policy step:

        L = min( r A,  clip(r, 1 - ε, 1 + ε) A ),    r = π(a|s) / π_k(a|s),

    elementwise on equal-shaped ``ratio`` and ``advantage``; maximised by the policy update."""
    return torch.minimum(ratio * advantage, ratio.clamp(1.0 - clip, 1.0 + clip) * advantage)


def weighted_advantage(advantage: torch.Tensor, omega: float) -> torch.Tensor:
    """BPPO's asymmetric advantage weighting: ``ω A`` where ``A > 0`` and ``(1 - ω) A`` elsewhere."""
    return torch.where(advantage > 0, omega * advantage, (1.0 - omega) * advantage)


def accept(candidate: float, incumbent: float) -> bool:
    """BPPO's replacement rule: the improved policy replaces the behaviour policy ``π_k`` only
    when its offline performance estimate is strictly higher than ``π_k``'s."""
    return bool(candidate > incumbent)


class QNetwork(nn.Module):
    """``Q(x, z)``: an MLP on goal-conditioned features ``x`` (B, F) and standardised controls
    ``z`` (B, M); returns (B,) returns-to-go in units of the data's mean energy."""

    def __init__(self, features: int, controls: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = _policy.mlp(features + controls, hidden, layers, 1)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``Q(x, z)`` (B,) for features (B, F) and standardised controls (B, M)."""
        return self.net(torch.cat([x, z], dim=1)).squeeze(1)


class BPPO:
    """Behavior Proximal Policy Optimization (Zhuang, Lei, Liu, Wang, Guo; ICLR 2023) for
    goal-reaching control, trained on the offline trajectories only.

    Reward of a task (y0 → g over T intervals), in units of the data's mean energy ``Ē``:

        r_t = −dt·dx·‖u_t‖² / Ē   (t < T),      terminal  −λ·target_loss(y_T, g) / Ē,

    i.e. the return is ``−(J + λ L) / Ē`` with ``J`` the energy and ``L`` the target loss of
    `dynamics.metrics`; ``λ = Ē / (target_tolerance · v̄)`` with ``v̄`` the mean over components of
    the variance of the data's final states, so a target loss of ``target_tolerance · v̄`` costs
    as much as the data's mean energy. Undiscounted (finite horizon); the intervals left
    ``k = T - t`` are a policy and Q input.

    Stages (BPPO's Algorithm 1):

    1. **Behaviour policy** ``π̂_β``: `BehaviourCloning` (hindsight-relabelled regression), made a
       Gaussian with the validation residuals' std (BPPO fits a Gaussian by likelihood; this
       is the maximum-likelihood std given the regressed mean).
    2. **Q of π̂_β** by TD on the data: for a recorded transition ``(y_t, u_t, y_{t+1})`` with a
       relabelled goal ``g`` and ``k`` intervals left,
       ``Q(y_t, u_t; g, k) ← r + [k > 1] Q̄(y_{t+1}, μ_β(y_{t+1}, g, k−1); g, k−1)``,
       with a Polyak target network ``Q̄`` (τ = 0.05 every 2 steps, as BPPO). BPPO uses SARSA,
       bootstrapping with the dataset's next action; here the next action is the behaviour
       policy's, because the recorded actions come from an uninformed data-collection policy,
       not from the goal-conditioned π̂_β (on a hindsight goal the two coincide in
       expectation). Goals are the hindsight ones of `BehaviourCloning`; a fraction
       ``goal_noise_fraction`` is perturbed by ``goal_noise`` state stds so that Q also sees
       recorded controls that miss their goal. Transitions do not depend on the goal, so every
       relabelled goal gives a valid TD sample.
    3. **Value** ``V(s) = E_{a~π̂_β} Q(s, a)`` by ``value_samples`` draws (BPPO regresses V on the
       data's Monte-Carlo returns, which here would be the returns of the data-collection
       policy, not of π̂_β).
    4. **Improvement** from ``π_0 = π̂_β`` (BPPO keeps Q and V of π̂_β fixed for every k):
       maximise ``E_{s~D, a~π_k} [min(r A, clip(r, 1±ε) A)]``, ``r = π/π_k``,
       ``A = Q(s, a) − V(s)`` normalised per batch and weighted by ω (`weighted_advantage`),
       Adam with gradient clip 0.5, ε and the learning rate decayed during the first 200 steps
       (BPPO's released settings: ε = 0.25·0.96^step, learning rate 1e-4·0.96^(step/2),
       ω = 0.9, 1000 steps, batch 512, no entropy bonus). After every step the offline
       estimate ``Ĵ(π) = mean_{s ∈ D_val} Q(s, μ_π(s))`` over held-out (state, final goal) rows
       decides (`accept`): ``π_k ← π`` only when ``Ĵ`` improves on ``π_k``'s; BPPO's released code
       uses simulator rollouts there, which offline training forbids.

    Caveat: the acceptance estimate uses the same ``Q`` that the step ascends, so errors of ``Q``
    (hindsight goals make recorded controls look perfect, and the terminal cost is sharp when
    λ is large) can be accepted as improvements; ``Plan.info["training"]`` reports the
    estimates and the TD losses so that this can be checked against re-simulated scores.

    ``fit`` never calls the simulator. ``plan`` runs the mean of the last accepted ``π_k``
    closed loop in ``plant`` (default the system this controller was built with;
    ``plant.step(y_t, u_t, t)``), batched over tasks.

    ``Plan.info``: ``status`` per task, ``plan_seconds``, ``training`` (the BC diagnostics under
    ``"bc"``; ``target_weight`` λ, ``energy_scale`` Ē, the Q TD losses, ``J_behaviour`` and
    ``J_final`` offline estimates, ``accepted_steps``, ``train_seconds``).
    """

    def __init__(
        self,
        system: ControlSystem,
        preset: str = "cpu",
        seed: int = 0,
        config: BPPOConfig | None = None,
        bc_config: BCConfig | None = None,
        **overrides: Any,
    ) -> None:
        self.system = check_system(system, "BPPO")
        self.seed = check_seed(seed)
        self.preset = preset
        self.config: BPPOConfig = make_config(BPPOConfig(), PRESETS, preset, config, overrides)
        self.bc = BehaviourCloning(system, preset=preset, seed=self.seed, config=bc_config)
        self.policy: _policy.GaussianPolicy | None = None
        self.q: QNetwork | None = None
        self.diagnostics: dict[str, Any] = {}

    # ------------------------------------------------------------------ offline estimate
    @staticmethod
    def offline_estimate(policy: _policy.GaussianPolicy, q: QNetwork, x: torch.Tensor) -> float:
        """``Ĵ(π) = mean_s Q(s, μ_π(s))`` over feature rows ``x`` (B, F): BPPO's offline
        performance estimate of the deterministic (mean) policy."""
        with torch.no_grad():
            return float(q(x, policy.mean(x)).mean())

    # ------------------------------------------------------------------ training
    def fit(self, data: Trajectories) -> "BPPO":
        """Behaviour cloning, Q evaluation and clipped policy improvement on ``data`` (y (n, T+1, N),
        u (n, T, M)) only; no simulator calls. Returns ``self``."""
        start = time.perf_counter()
        data = check_data(self.system, data, "BPPO.fit")
        cfg, bcfg = self.config, self.bc.config
        self.bc.fit(data)
        beta = self.bc.policy
        assert beta is not None
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))
        train, val = _policy.split_trajectories(len(data), bcfg.validation_fraction, rng)  # same split as BC
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1,)))
        gen = torch.Generator().manual_seed(self.seed)
        T = data.u.shape[1]
        dt, dx = self.system.dt, self.system.dx
        e_ref = float(np.mean(dt * dx * (data.u[train] ** 2).sum(axis=(1, 2)))) or 1.0
        l_tol = cfg.target_tolerance * float(data.y[train, -1].var(axis=0).mean()) or cfg.target_tolerance
        lam = e_ref / l_tol
        y_std = data.y[train].reshape(-1, data.y.shape[2]).std(axis=0)

        def f32(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(a, dtype=torch.float32)

        def transitions(size: int, traj: np.ndarray) -> tuple[torch.Tensor, ...]:
            i, t, s = _policy.sample_pairs(traj, T, size, rng, bcfg.relabel, bcfg.final_fraction)
            b = _policy.relabel_batch(data.y, data.u, i, t, s)
            g = b["goal"].copy()
            noisy = rng.random(size) < cfg.goal_noise_fraction
            g[noisy] += cfg.goal_noise * y_std * rng.standard_normal((int(noisy.sum()), g.shape[1]))
            k = b["remaining"]
            r = -dt * dx * (b["control"] ** 2).sum(1) / e_ref
            r -= (k == 1) * ((b["next_state"] - g) ** 2).mean(1) / l_tol
            return f32(b["state"]), f32(b["control"]), f32(b["next_state"]), f32(g), f32(k), f32(r)

        # ---- stage 2: Q of the behaviour policy by TD with its next action
        q = _policy.seeded(self.seed + 1, lambda: QNetwork(beta.encoder.dim, self.system.control_dim, cfg.q_hidden, cfg.q_layers))
        q_bar = _policy.frozen_copy(q)
        opt = torch.optim.Adam(q.parameters(), lr=cfg.q_learning_rate)
        q_sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * min(k, cfg.q_steps) / cfg.q_steps)))

        def td_loss(batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            y, u, y1, g, k, r = batch
            with torch.no_grad():
                x1 = beta.encoder(y1, g, (k - 1).clamp_min(1))
                boot = q_bar(x1, beta.mean(x1))
                target = r + (k > 1).float() * boot
            return ((q(beta.encoder(y, g, k), beta.controls(u)) - target) ** 2).mean()

        losses = []
        for step in range(1, cfg.q_steps + 1):
            loss = td_loss(transitions(cfg.q_batch_size, train))
            opt.zero_grad()
            loss.backward()
            opt.step()
            q_sched.step()
            losses.append(loss.item())
            if step % cfg.target_update_every == 0:
                with torch.no_grad():
                    for p, pb in zip(q.parameters(), q_bar.parameters()):
                        pb.mul_(1.0 - cfg.tau).add_(cfg.tau * p)
        q = _policy.frozen_copy(q)

        # ---- stage 4: clipped improvement against π_k with offline acceptance
        ev = _policy.relabel_batch(data.y, data.u, *_policy.final_pairs(val, T, cfg.evaluation_rows, rng))
        x_eval = beta.encoder(f32(ev["state"]), f32(ev["goal"]), f32(ev["remaining"]))
        pi = copy.deepcopy(beta)
        for p in pi.parameters():
            p.requires_grad_(True)
        pi_k = _policy.frozen_copy(pi)
        popt = torch.optim.Adam(pi.parameters(), lr=cfg.ppo_learning_rate, eps=1e-5)
        sched = torch.optim.lr_scheduler.StepLR(popt, step_size=2, gamma=cfg.lr_decay)
        j_best = j_beta = self.offline_estimate(pi_k, q, x_eval)
        accepted: list[int] = []
        estimates: list[float] = []
        clip = cfg.clip_ratio
        for step in range(1, cfg.ppo_steps + 1):
            if step <= cfg.decay_steps:
                clip *= cfg.clip_decay
            i, t, s = _policy.sample_pairs(train, T, cfg.ppo_batch_size, rng, bcfg.relabel, bcfg.final_fraction)
            b = _policy.relabel_batch(data.y, data.u, i, t, s)
            with torch.no_grad():
                x = beta.encoder(f32(b["state"]), f32(b["goal"]), f32(b["remaining"]))
                a = pi_k.sample(x, gen)
                logp_old = pi_k.log_prob(x, a)
                xs = x.repeat(cfg.value_samples, 1)
                v = q(xs, beta.sample(xs, gen)).view(cfg.value_samples, -1).mean(0)
                adv = q(x, a) - v
                adv = weighted_advantage((adv - adv.mean()) / (adv.std() + 1e-8), cfg.omega)
            ratio = (pi.log_prob(x, a) - logp_old).exp()
            loss = -(clipped_surrogate(ratio, adv, clip).mean() + cfg.entropy_weight * pi.entropy())
            popt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(pi.parameters(), cfg.grad_clip)
            popt.step()
            if step <= cfg.decay_steps:
                sched.step()
            j = self.offline_estimate(pi, q, x_eval)
            estimates.append(j)
            if accept(j, j_best):
                j_best, pi_k = j, _policy.frozen_copy(pi)
                accepted.append(step)

        self.policy, self.q = pi_k, q
        with torch.no_grad():
            val_td = float(td_loss(transitions(min(4096, 8 * cfg.q_batch_size), val)))
        self.diagnostics = {
            "bc": self.bc.diagnostics,
            "target_weight": lam,
            "energy_scale": e_ref,
            "target_tolerance_abs": l_tol,
            "q_td_loss": float(np.mean(losses[-100:])) if losses else float("nan"),
            "q_td_loss_validation": val_td,
            "J_behaviour": j_beta,
            "J_final": j_best,
            "offline_estimates": estimates,
            "accepted_steps": accepted,
            "n_accepted": len(accepted),
            "train_seconds": time.perf_counter() - start,
        }
        return self

    # ------------------------------------------------------------------ planning
    def plan(self, y0: Any, yf: Any, plant: Plant | ControlSystem | None = None) -> Plan:
        """Closed-loop controls of the improved policy's mean, ``u_t = μ_π(y_t, yf, T - t)``,
        against ``plant`` (default the system); `Plan` with ``u`` (B, T, M) and visited states (B, T+1, N)."""
        if self.policy is None:
            raise ValueError("BPPO.plan needs a fitted policy; call fit(data) first")
        return run_policy(self.system, self.policy, y0, yf, {"training": self.diagnostics}, plant)
