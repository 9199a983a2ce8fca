"""MPC through a learned residual forward model (torch, batched over tasks)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import torch
from torch import nn

from dynamics import ControlSystem, Plan, Plant, Trajectories, as_plant

from ._common import advance, check_data, check_preset, check_seed, check_system, prepare_controls, prepare_path, prepare_tasks

#: Preset sizes: hidden width, training-epoch cap, L-BFGS iterations (first solve, replans),
#: replanning period as a fraction of the horizon.
PRESETS = {
    "smoke": {"width": 32, "epochs": 3, "iters": (15, 5), "replan_fraction": 1 / 4},
    "cpu": {"width": 128, "epochs": 60, "iters": (100, 20), "replan_fraction": 1 / 16},
    "paper": {"width": 256, "epochs": 400, "iters": (300, 50), "replan_fraction": 0.0},
}


class ResidualModel(nn.Module):
    """One-interval forward model ``ŷ_{t+1} = y_t + μ_Δ + σ_Δ ⊙ MLP(φ(y_t), (u_t - μ_u)/σ_u)``.

    ``φ`` embeds angle-valued components (``system.angular``) as ``(sin, cos)`` and
    standardizes the others; the MLP has two hidden layers of ``width`` SiLU units (smooth,
    so that the planner's gradients through it are well behaved). Normalization statistics
    come from the training split and are buffers of the module.
    """

    def __init__(self, N: int, M: int, angular: tuple[int, ...], width: int) -> None:
        super().__init__()
        self.angular = list(angular)
        self.linear_idx = [i for i in range(N) if i not in set(angular)]
        n_in = len(self.linear_idx) + 2 * len(self.angular) + M
        self.net = nn.Sequential(nn.Linear(n_in, width), nn.SiLU(), nn.Linear(width, width), nn.SiLU(), nn.Linear(width, N))
        for name, size in (("y_mu", N), ("y_sd", N), ("u_mu", M), ("u_sd", M), ("d_mu", N), ("d_sd", N)):
            self.register_buffer(name, torch.zeros(size) if name.endswith("mu") else torch.ones(size))

    def forward(self, y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``ŷ_{t+1} = y + μ_Δ + σ_Δ ⊙ MLP(φ(y), (u - μ_u)/σ_u)`` (the class's equation): the next
        states (B, N) from states ``y`` (B, N) and controls ``u`` (B, M), in the system's units."""
        feats = [((y - self.y_mu) / self.y_sd)[:, self.linear_idx]]
        if self.angular:
            a = y[:, self.angular]
            feats += [torch.sin(a), torch.cos(a)]
        feats.append((u - self.u_mu) / self.u_sd)
        return y + self.d_mu + self.d_sd * self.net(torch.cat(feats, dim=-1))

    def rollout(self, y0: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """(B, N), (B, H, M) -> (B, H+1, N) predicted states."""
        ys = [y0]
        for t in range(u.shape[1]):
            ys.append(self(ys[-1], u[:, t]))
        return torch.stack(ys, dim=1)


class LearnedMPC:
    """Receding-horizon MPC through a residual MLP model fitted to data (`ResidualModel`).

    **fit(data)**: the trajectories are split (seeded) into 80 % training, 10 % validation
    (early stopping) and 10 % test (the held-out one-step error); every transition
    ``(y_t, u_t, y_{t+1})`` of a split is a sample. The model minimises the mean squared
    standardized residual ``‖(y_{t+1} - y_t - μ_Δ)/σ_Δ - MLP(·)‖²`` with Adam (learning rate
    1e-3, batches of 512, float32), for at most the preset's epochs, keeping the weights of the
    best validation epoch and stopping after 10 epochs without improvement.
    ``one_step_error`` = mean over test transitions and components of ``(ŷ_{t+1} - y_{t+1})²``
    (state units²); ``one_step_error_rel`` divides it by the mean variance of ``y_{t+1} - y_t``.

    **plan(y0, yf)**: every ``k`` steps (``k = max(1, ceil(T · replan_fraction))``, preset
    smoke T/4, cpu T/16, paper every step) the controls over the remaining ``H = T - t``
    intervals are optimised through the model (float64), for all tasks at once:

        minimise over u_t … u_{T-1}:  Σ_tasks [ w_T · mean_i (ŷ_T[i] - yf[i])² + Σ_k dt·dx ‖u_k‖² ]

    with ``w_T = terminal_weight`` (default 1e4), each control bounded to a trust region of 3 ×
    the largest ``|u|`` of its channel in the training data (the model is not trusted far
    outside the data) through the smooth reparametrisation ``u = c tanh(z / c)``, by L-BFGS
    on ``z`` (strong-Wolfe line search; preset iterations for the first solve and for each
    warm-started replan, which starts from the shifted previous plan; the first starts from
    ``u = 0``, or from ``u_init`` when given, clipped into the trust region). The tasks of one
    call are summed into one objective and share the line search, so a task's plan can depend
    slightly on the other tasks of its batch; a batch-size-one call gives each task its own
    solve. The planned controls are applied to the plant (``system``, or ``plan(...,
    plant=)``, e.g. a `dynamics.Plant` with noise or mismatch) and the plant's measured state
    starts the next replan. ``Plan.u`` is what was applied; ``y_pred`` is the realised
    closed-loop trajectory; ``info["y_forecast"]`` the model's forecast of the first plan;
    ``info["status"]`` per task ``"ok"`` / ``"plant_diverged"``; ``info["one_step_error"]``
    (held out); ``iterations`` (the L-BFGS iterations of the call's solves, which the batch
    shares); ``solve_seconds``.

    With ``window=H`` and ``plan(..., reference=ŷ)`` (a state path, e.g. a diffusion plan) a
    solve at step ``t`` covers only ``u_t … u_{t+H-1}`` and its terminal term targets ``ŷ_{t+H}``
    in place of ``yf`` (``yf`` once ``t + H ≥ T``); the controls beyond the window keep their
    previous values (the warm start's, shifted) until a window reaches them.

    ``seed`` fixes the split, the initial weights and the batch order: same seed, same plans.
    """

    def __init__(
        self,
        system: ControlSystem,
        preset: str = "cpu",
        seed: int = 0,
        terminal_weight: float = 1e4,
        width: int | None = None,
        epochs: int | None = None,
        window: int | None = None,
    ) -> None:
        self.system = check_system(system, "LearnedMPC")
        self.preset, self.seed = check_preset(preset), check_seed(seed)
        cfg = dict(PRESETS[preset])
        if width is not None:
            cfg["width"] = int(width)
        if epochs is not None:
            cfg["epochs"] = int(epochs)
        self.config = cfg
        self.terminal_weight = float(terminal_weight)
        if window is not None and (isinstance(window, bool) or not isinstance(window, (int, np.integer)) or not 1 <= window <= system.horizon):
            raise ValueError(f"window must be an int in 1..{system.horizon} (the horizon) or None; got {window!r}")
        self.window = None if window is None else int(window)
        self.model: ResidualModel | None = None
        self.one_step_error = math.nan
        self.one_step_error_rel = math.nan

    # ------------------------------------------------------------------ training
    def fit(self, data: Trajectories) -> "LearnedMPC":
        """Train the forward model on ``data`` (needs at least 3 trajectories); returns ``self``."""
        s = self.system
        data = check_data(s, data, "LearnedMPC.fit")
        if len(data) < 3:
            raise ValueError(f"LearnedMPC.fit needs at least 3 trajectories (train/validation/test); got {len(data)}")
        rng = np.random.default_rng(self.seed)
        perm = rng.permutation(len(data))
        n_val = n_test = max(1, len(data) // 10)
        test, val, train = perm[:n_test], perm[n_test : n_test + n_val], perm[n_test + n_val :]

        def transitions(idx: np.ndarray) -> tuple[torch.Tensor, ...]:
            y, u = data.y[idx], data.u[idx]
            return tuple(torch.as_tensor(a.reshape(-1, a.shape[-1]), dtype=torch.float32) for a in (y[:, :-1], u, y[:, 1:]))

        tr, va, te = transitions(train), transitions(val), transitions(test)
        torch_gen = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            model = ResidualModel(s.state_dim, s.control_dim, s.angular, self.config["width"])
        d = tr[2] - tr[0]
        for name, val_ in (("y_mu", tr[0].mean(0)), ("y_sd", tr[0].std(0)), ("u_mu", tr[1].mean(0)), ("u_sd", tr[1].std(0)), ("d_mu", d.mean(0)), ("d_sd", d.std(0))):
            if name.endswith("sd"):
                val_ = torch.where(val_ > 1e-8, val_, torch.ones_like(val_))
            getattr(model, name).copy_(val_)
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)

        def loss_of(batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            y, u, y1 = batch
            return (((model(y, u) - y1) / model.d_sd) ** 2).mean()

        best, best_state, bad = math.inf, None, 0
        n = tr[0].shape[0]
        for _ in range(self.config["epochs"]):
            model.train()
            order = torch.randperm(n, generator=torch_gen)
            for i in range(0, n, 512):
                j = order[i : i + 512]
                opt.zero_grad()
                loss = loss_of(tuple(a[j] for a in tr))
                loss.backward()
                opt.step()
            model.eval()
            with torch.no_grad():
                v = float(loss_of(va))
            if v < best:
                best, best_state, bad = v, {k: t.clone() for k, t in model.state_dict().items()}, 0
            else:
                bad += 1
                if bad >= 10:
                    break
        if best_state is not None:
            model.load_state_dict(best_state)
        model = model.double().eval()
        for p in model.parameters():
            p.requires_grad_(False)
        with torch.no_grad():
            y, u, y1 = (a.double() for a in te)
            err = ((model(y, u) - y1) ** 2).mean()
            self.one_step_error = float(err)
            self.one_step_error_rel = float(err / (y1 - y).var(0).mean().clamp_min(1e-300))
        self.validation_loss = best
        self.u_bound = torch.as_tensor(3.0 * np.maximum(np.abs(data.u).max(axis=(0, 1)), 1e-12))
        self.model = model
        return self

    # ------------------------------------------------------------------ planning
    def _optimise(self, y: torch.Tensor, yf: torch.Tensor, u: torch.Tensor, iters: int) -> torch.Tensor:
        assert self.model is not None
        s = self.system
        c = self.u_bound
        z = (c * torch.atanh((u / c).clamp(-0.999999, 0.999999))).requires_grad_(True)
        opt = torch.optim.LBFGS([z], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe", tolerance_grad=1e-12, tolerance_change=1e-15, history_size=20)

        def closure() -> torch.Tensor:
            opt.zero_grad()
            u = c * torch.tanh(z / c)
            yT = self.model.rollout(y, u)[:, -1]
            J = self.terminal_weight * ((yT - yf) ** 2).mean(-1) + s.dt * s.dx * (u**2).sum(dim=(1, 2))
            total = J.sum()
            total.backward()
            return total

        opt.step(closure)
        self._iterations += int(opt.state[opt._params[0]].get("n_iter", 0))
        out = (c * torch.tanh(z / c)).detach()
        return torch.where(torch.isfinite(out), out, torch.zeros_like(out))

    def plan(self, y0: Any, yf: Any, plant: Plant | ControlSystem | None = None, u_init: Any = None,
             reference: Any = None) -> Plan:
        """Closed-loop receding-horizon control from ``y0`` (B, N) towards ``yf`` (B, N) in
        ``plant`` (default: the system; row b is the plant's task b). ``u_init`` (B, T, M),
        optional: the first solve's starting controls (default 0), e.g. another method's plan.
        ``reference`` (B, T+1, N): the path a ``window``-ed solve ends on (needed with ``window``)."""
        y0, yf = prepare_tasks(self.system, y0, yf)
        plant = as_plant(plant, self.system)
        shape = (y0.shape[0], self.system.horizon + 1, self.system.state_dim)
        if self.window is not None:
            if reference is None:
                raise ValueError(f"window={self.window} needs plan(..., reference=) with a state path of shape {shape}")
            reference = prepare_path(reference, shape, "reference")
        elif reference is not None:
            raise ValueError("reference needs window=H (the intervals a solve covers before it)")
        if self.model is None:
            raise RuntimeError("LearnedMPC has no model: call fit(data) first")
        s = self.system
        B, T, M = y0.shape[0], s.horizon, s.control_dim
        k = max(1, math.ceil(T * self.config["replan_fraction"]))
        first, later = self.config["iters"]
        start = time.perf_counter()
        self._iterations = 0
        yf_t = torch.as_tensor(yf)
        y = y0.copy()
        U = np.zeros((B, T, M))
        Y = np.empty((B, T + 1, s.state_dim))
        Y[:, 0] = y
        alive = np.ones(B, dtype=bool)
        u_plan = torch.zeros((B, T, M), dtype=torch.float64)
        if u_init is not None:
            u_plan = torch.as_tensor(prepare_controls(s, u_init, B))
            u_plan = torch.maximum(torch.minimum(u_plan, 0.999 * self.u_bound), -0.999 * self.u_bound)
        forecast = None
        t = 0
        while t < T:
            h, target = T - t, yf_t
            if self.window is not None and t + self.window < T:
                h, target = self.window, torch.as_tensor(reference[:, t + self.window])
            u_win = self._optimise(torch.as_tensor(y), target, u_plan[:, :h], first if t == 0 else later)
            u_plan = torch.cat([u_win, u_plan[:, h:]], dim=1)
            if forecast is None:
                with torch.no_grad():
                    forecast = self.model.rollout(torch.as_tensor(y0), u_plan).numpy()
            n_apply = min(k, h)
            for j in range(n_apply):
                u = np.where(alive[:, None], u_plan[:, j].numpy(), 0.0)
                U[:, t + j] = u
                y, ok = advance(plant, y, u, t + j)
                alive &= ok
                Y[:, t + j + 1] = np.where(alive[:, None], y, np.nan)
            u_plan = u_plan[:, n_apply:]
            t += n_apply
        seconds = time.perf_counter() - start
        info = {
            "status": ["ok" if a else "plant_diverged" for a in alive],
            "one_step_error": self.one_step_error,
            "one_step_error_rel": self.one_step_error_rel,
            "y_forecast": forecast,
            "replan_every": k,
            "iterations": [self._iterations] * B,  # L-BFGS iterations of the batch's shared solves
            "solve_seconds": [seconds / B] * B,
        }
        return Plan(u=U, y_pred=Y, info=info)
