"""`SEDC`: Sample-Efficient Diffusion-based Control (DSD + DMD + GSF) with the shared face.

    model = SEDC(system, preset="cpu", seed=0)       # or any SEDCConfig field as a keyword
    model.fit(system.dataset(2000, seed=0))          # diffusion + inverse model, then GSF
    plan = model.plan(y0, yf)                        # Plan(u (B,T,M), y_pred (B,T+1,N), info)

What it minimises. Training: for a trajectory x0 (standardized), a step k ~ U{0..K−1} and
ε ~ N(0, I), the x0-prediction loss ‖x0 − D(x^k, k, y0, yf)‖² with x^k = q_sample(x0, k, ε)
(start and target inpainted), plus with DSD the inverse-dynamics loss
‖u_t − f_φ(y_t, y_{t+1})‖² on every transition of the batch (standardized controls).
Planning: DDPM ancestral sampling (`diffusion.p_sample_loop`) with the start y0 and target yf
inpainted at every step and energy guidance on the clean estimate, x̂0 ← x̂0 − λ ∇ J(u(x̂0)) / J_data
(eq. 5 of `sedc.diffusion`, which says why this form rather than ∇_{x^k}), where
J = Σ_t dt dx ‖u_t‖² (`dynamics.metrics.energy`) and J_data the training data's mean energy.

Execution (DESIGN section 5): ``"open-loop"`` applies u_t = f_φ(ŷ_t, ŷ_{t+1}) from the
generated states; ``"closed-loop"`` runs the plant (the system the model was built with) and
applies u_t = f_φ(y_t, ŷ_{t+1}) on the measured state y_t, so the inverse model's error does
not compound. Joint diffusion (``dsd=False``) reads the controls from the generated u channels.

GSF: for each of R rounds, draw start/target pairs (y_0, y_T) of pool trajectories, sample with
guidance, recover controls, simulate them in the true system, add the simulated (y, u) to the
pool (all of them, or those the filter accepts) and fine-tune until the validation loss stops
improving; energy and target loss of each round go to ``history``. Fine-tuning batches mix the
whole pool with the self-generated trajectories, whose share grows with the rounds
(`SEDC.gsf_share`: 1 − (1 − ``gsf_new_fraction``)^r). Early stopping watches the current
round's held-out generated trajectories (``gsf_validation="latest"``), or with ``"mixed"`` the
held-out generated trajectories of every round so far plus held-out data in the batches'
proportion. Validating on the data's trajectories alone would reject every step towards the
guided (lower-energy) distribution, which is the point of GSF.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

import dynamics
from dynamics import Plan, Trajectories
from dynamics.data import atomic_write
from dynamics.metrics import energy, target_loss

from .config import SEDCConfig, check_execution, make_config, to_json_text
from .denoiser import DMDDenoiser, SingleDenoiser, dmd_width
from .consistency import TransitionConstraints
from .diffusion import Schedule, p_sample_loop
from .inverse import FieldInverseDynamics, InverseDynamics, feature_dim, field_features, resolve_inverse_arch, transition_features

FORMAT = "sedc-1"
#: Least ``σ_min / σ_max`` of the input Jacobian for final guidance steps on a fully actuated
#: system without constraint projection (see `SEDC.final_guidance_steps`).
FINAL_STEPS_MIN_CONDITIONING = 0.1
_STATS = ("y_mean", "y_std", "u_mean", "u_std", "f_mean", "f_std", "data_energy", "trans_A", "trans_b", "trans_V")


def _to_numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array; got {type(x).__name__}") from exc


class SEDC:
    """The SEDC diffusion controller, its ablations and the diffusion peers (see module docs).

    Parameters
    ----------
    system : dynamics.ControlSystem
        The system to control; GSF simulates in it and closed-loop execution runs it as plant.
    preset : {"smoke", "cpu", "paper"}
        Base configuration (`sedc.config.PRESETS`).
    seed : int
        Seeds network initialisation, batches, diffusion noise and planning (same seed, same
        plans on the CPU).
    **overrides
        Any `SEDCConfig` field; an unknown name raises ValueError listing the valid fields.
    """

    def __init__(self, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0, **overrides: Any) -> None:
        if not isinstance(system, dynamics.ControlSystem):
            raise ValueError(f"system must be a dynamics.ControlSystem; got {type(system).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative int; got {seed!r}")
        self.config: SEDCConfig = make_config(preset, **overrides)
        if self.config.device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={self.config.device!r} requested but CUDA is not available")
        self.system, self.preset, self.seed = system, preset, int(seed)
        self.device = torch.device(self.config.device)
        N, M, T = system.state_dim, system.control_dim, system.horizon
        self.N, self.M, self.T = N, M, T
        self.channels = N if self.config.dsd else N + M
        self.width = dmd_width(N, self.channels, self.config.dmd_width, self.config.dmd_o2_budget)
        self.schedule = Schedule.cosine(self.config.diffusion_steps, device=self.device)
        cfg = self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            if cfg.dmd:
                self.denoiser: torch.nn.Module = DMDDenoiser(self.channels, N, self.width, cfg.unet_base, cfg.unet_kernel, cfg.linear_only)
            else:
                self.denoiser = SingleDenoiser(self.channels, N, cfg.unet_base, cfg.unet_kernel)
            self.inverse_arch = resolve_inverse_arch(cfg.inverse_arch, system)
            if self.inverse_arch == "conv":
                self.feature_shape: tuple[int, ...] = (3, N)
                inverse: torch.nn.Module = FieldInverseDynamics(cfg.inverse_field_width)
            else:
                self.feature_shape = (feature_dim(N, system.angular),)
                inverse = InverseDynamics(self.feature_shape[0], M, cfg.inverse_hidden, cfg.inverse_layers)
            self.inverse = inverse if cfg.dsd else None
        self.denoiser.to(self.device)
        if self.inverse is not None:
            self.inverse.to(self.device)
        self.stats: dict[str, torch.Tensor] = {}
        self.history: dict[str, Any] = {"train": {}, "gsf": []}
        self.fitted = False

    # ------------------------------------------------------------------ sizes
    def num_parameters(self) -> dict[str, int]:
        """Trainable parameters: ``{"denoiser", "inverse", "total"}``."""
        den = sum(p.numel() for p in self.denoiser.parameters())
        inv = sum(p.numel() for p in self.inverse.parameters()) if self.inverse is not None else 0
        return {"denoiser": den, "inverse": inv, "total": den + inv}

    def _modules(self) -> list[torch.nn.Module]:
        return [m for m in (self.denoiser, self.inverse) if m is not None]

    def _parameters(self) -> list[torch.nn.Parameter]:
        return [p for m in self._modules() for p in m.parameters()]

    # ------------------------------------------------------------------ normalization
    def _fit_stats(self, data: Trajectories) -> None:
        """Per-component mean and standard deviation of states, controls and inverse-model
        features over the training trajectories, and the data's mean energy J_data."""
        y = torch.as_tensor(data.y, dtype=torch.float64)
        u = torch.as_tensor(data.u, dtype=torch.float64)
        std = lambda a: a.reshape(-1, a.shape[-1]).std(0).clamp(min=1e-6)  # noqa: E731
        mean = lambda a: a.reshape(-1, a.shape[-1]).mean(0)  # noqa: E731
        if self.inverse_arch == "conv":  # one RMS scale per channel, no shift (see FieldInverseDynamics)
            f = field_features(y[:, :-1], y[:, 1:], self.system.dt).transpose(-2, -1).reshape(-1, 3)
            f_mean, f_std = torch.zeros(3, 1, dtype=torch.float64), f.pow(2).mean(0).sqrt().clamp(min=1e-6)[:, None]
        else:
            f = transition_features(y[:, :-1], y[:, 1:], self.system.angular, self.system.dt)
            f_mean, f_std = mean(f), std(f)
        self.stats = {
            "y_mean": mean(y), "y_std": std(y), "u_mean": mean(u), "u_std": std(u),
            "f_mean": f_mean, "f_std": f_std,
            "data_energy": torch.as_tensor(energy(data.u, self.system.dt, self.system.dx).mean(), dtype=torch.float64).reshape(1),
        }
        # all N residual directions, smallest variance first; `constraints` keeps N − input_rank
        A, b, V = TransitionConstraints.fit((y - self.stats["y_mean"]) / self.stats["y_std"], self.N)
        self.stats.update(trans_A=A, trans_b=b, trans_V=V)
        self._constraints_cache = None

    def _s(self, name: str) -> torch.Tensor:
        return self.stats[name].to(device=self.device, dtype=torch.float32)

    def _norm_y(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self._s("y_mean")) / self._s("y_std")

    def _denorm_y(self, y: torch.Tensor) -> torch.Tensor:
        return y * self._s("y_std") + self._s("y_mean")

    def _encode(self, y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Trajectory ``x0 (B, T+1, D)``: standardized states, with DSD off also the
        standardized controls (zero-padded at t = T)."""
        x = self._norm_y(y)
        if self.config.dsd:
            return x
        un = (u - self._s("u_mean")) / self._s("u_std")
        return torch.cat([x, torch.cat([un, torch.zeros_like(un[:, :1])], dim=1)], dim=-1)

    def _features(self, y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """Standardized inverse-model inputs ``(…, *feature_shape)`` of transitions ``(…, N)``."""
        if self.inverse_arch == "conv":
            f = field_features(y_t, y_next, self.system.dt)
        else:
            f = transition_features(y_t, y_next, self.system.angular, self.system.dt)
        return (f - self._s("f_mean")) / self._s("f_std")

    def _inverse(self, y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``u_t = f_φ(y_t, y_{t+1})`` in physical units: ``(…, N), (…, N) -> (…, M)``; with
        ``least_norm`` and a `control_null_space` N, ``u ← (I − N Nᵀ) u``."""
        u = self.inverse(self._features(y_t, y_next)) * self._s("u_std") + self._s("u_mean")
        if self.config.least_norm:
            null = self.control_null_space()
            if null is not None:
                n = torch.as_tensor(null, dtype=u.dtype, device=u.device)
                u = u - (u @ n) @ n.T
        return u

    def _controls(self, x0: torch.Tensor) -> torch.Tensor:
        """Controls ``(B, T, M)`` (physical units) implied by a trajectory ``x (B, T+1, D)``."""
        if self.config.dsd:
            y = self._denorm_y(x0)
            return self._inverse(y[:, :-1], y[:, 1:])
        return x0[:, :-1, self.N:] * self._s("u_std") + self._s("u_mean")

    def _condition(self, y0n: torch.Tensor, yfn: torch.Tensor):
        """Inpainting: ``x[:, 0, :N] ← y0``, ``x[:, T, :N] ← yf`` (standardized)."""
        N = self.N

        def condition(x: torch.Tensor) -> torch.Tensor:
            x = x.clone()
            x[:, 0, :N] = y0n
            x[:, -1, :N] = yfn
            return x

        return condition

    # ------------------------------------------------------------------ losses
    def _losses(self, y: torch.Tensor, u: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(diffusion loss, inverse loss)`` on a batch (float32 tensors on the device)."""
        x0 = self._encode(y, u)
        y0n, yfn = x0[:, 0, : self.N], x0[:, -1, : self.N]
        x_k = self._condition(y0n, yfn)(self.schedule.q_sample(x0, k, noise))
        x0_hat = self.denoiser(x_k, k, torch.cat([y0n, yfn], dim=-1))
        err = (x0_hat - x0) ** 2
        if not self.config.dsd:  # the padded control entry at t = T carries no information
            err = torch.cat([err[:, :, : self.N].flatten(1), err[:, :-1, self.N:].flatten(1)], dim=1)
        loss_diff = err.mean()
        if self.inverse is None:
            return loss_diff, torch.zeros((), device=self.device)
        if self.inverse_arch == "conv":  # the convolution costs N times more per transition: a share of the batch
            n = -(-self.config.inverse_field_batch // self.T)
            y, u = y[:n], u[:n]
        un = (u - self._s("u_mean")) / self._s("u_std")
        pred = self.inverse.teacher_forced(self._features(y[:, :-1], y[:, 1:]), un)
        return loss_diff, ((pred - un) ** 2).mean()

    def _batch(self, data: Trajectories, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        y = torch.as_tensor(data.y[idx], dtype=torch.float32, device=self.device)
        u = torch.as_tensor(data.u[idx], dtype=torch.float32, device=self.device)
        return y, u

    def _draw(self, gen: torch.Generator, B: int) -> tuple[torch.Tensor, torch.Tensor]:
        k = torch.randint(0, self.schedule.K, (B,), generator=gen, device=self.device)
        noise = torch.randn((B, self.T + 1, self.channels), generator=gen, device=self.device)
        return k, noise

    def _validation_loss(self, val: Trajectories, seed: int) -> tuple[float, float]:
        """Mean ``(diffusion, inverse)`` loss on up to 1024 validation trajectories with fixed
        steps and noise (comparable across calls)."""
        gen = torch.Generator(device=self.device).manual_seed(seed)
        idx = np.arange(min(len(val), 1024))
        for m in self._modules():
            m.eval()
        with torch.no_grad():
            tot_d = tot_i = 0.0
            for s in range(0, len(idx), 256):
                part = idx[s : s + 256]
                y, u = self._batch(val, part)
                k, noise = self._draw(gen, len(part))
                d, i = self._losses(y, u, k, noise)
                tot_d += float(d) * len(part)
                tot_i += float(i) * len(part)
        for m in self._modules():
            m.train()
        return tot_d / len(idx), tot_i / len(idx)

    def _optimise(self, pick: Any, steps: int, lr: float, gen: torch.Generator, desc: str,
                  val: Trajectories | None = None, eval_every: int = 0, patience: int = 0,
                  cosine: bool = True, losses: Callable[..., tuple[torch.Tensor, torch.Tensor]] | None = None,
                  params: list[torch.nn.Parameter] | None = None) -> dict[str, Any]:
        """Adam on ``loss_diff + loss_inv`` for up to ``steps`` batches from ``pick(gen)``;
        with ``val``, keep the best validation state and stop after ``patience`` checks
        without improvement (early stopping).

        ``losses(y, u, k, noise) -> (loss_a, loss_b)`` and ``params`` replace `_losses` and
        the model's parameters (a subclass trains an extra network on the same batches, as
        `sedc.DiffPhyCon` does its control prior); validation still uses `_losses`."""
        params = self._parameters() if params is None else params
        loss_fn = self._losses if losses is None else losses
        opt = torch.optim.Adam(params, lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1), eta_min=0.05 * lr) if cosine else None
        best, best_state, bad, done = float("inf"), None, 0, 0
        vseed = self.seed + 7919
        if val is not None:
            best = sum(self._validation_loss(val, vseed))
            best_state = self._snapshot()
        bar = tqdm(range(steps), desc=desc, disable=self.config.quiet, leave=False)
        for step in bar:
            y, u = pick(gen)
            k, noise = self._draw(gen, y.shape[0])
            ld, li = loss_fn(y, u, k, noise)
            opt.zero_grad(set_to_none=True)
            (ld + li).backward()
            torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip)
            opt.step()
            if sched is not None:
                sched.step()
            done = step + 1
            if step % 50 == 0:
                bar.set_postfix(diff=f"{ld.item():.3g}", inv=f"{li.item():.3g}")
            if val is not None and done % eval_every == 0:
                v = sum(self._validation_loss(val, vseed))
                if v < best:
                    best, best_state, bad = v, self._snapshot(), 0
                else:
                    bad += 1
                    if bad >= patience:
                        break
        if best_state is not None:
            self._restore(best_state)
        return {"steps": done, "best_val_loss": best if val is not None else None}

    def _snapshot(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self._state().items()}

    def _restore(self, state: dict[str, torch.Tensor]) -> None:
        self.denoiser.load_state_dict({k[9:]: v for k, v in state.items() if k.startswith("denoiser.")})
        if self.inverse is not None:
            self.inverse.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("inverse.")})

    def _state(self) -> dict[str, torch.Tensor]:
        out = {f"denoiser.{k}": v for k, v in self.denoiser.state_dict().items()}
        if self.inverse is not None:
            out.update({f"inverse.{k}": v for k, v in self.inverse.state_dict().items()})
        return out

    # ------------------------------------------------------------------ fit
    def _check_data(self, data: Trajectories) -> Trajectories:
        if not isinstance(data, Trajectories):
            raise ValueError(f"data must be dynamics.Trajectories; got {type(data).__name__}")
        want_y, want_u = (self.T + 1, self.N), (self.T, self.M)
        if data.y.shape[1:] != want_y or data.u.shape[1:] != want_u:
            raise ValueError(
                f"data for {self.system.name} must have y (n, {self.T + 1}, {self.N}) and u (n, {self.T}, {self.M}); "
                f"got y {data.y.shape} and u {data.u.shape}"
            )
        if len(data) < 2:
            raise ValueError(f"data must hold at least 2 trajectories (training and validation); got {len(data)}")
        if not (np.isfinite(data.y).all() and np.isfinite(data.u).all()):
            raise ValueError("data must be finite; got NaN or inf values")
        return data

    def _split(self, data: Trajectories) -> tuple[Trajectories, Trajectories]:
        """``(train, val)``: the seeded split of `fit`, ``validation_fraction`` held out (the
        same split on every call, so subclasses can reach the held-out trajectories again)."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(11,)))
        perm = rng.permutation(len(data))
        n_val = max(1, int(round(self.config.validation_fraction * len(data))))
        return data[np.sort(perm[n_val:])], data[np.sort(perm[:n_val])]

    def fit(self, data: Trajectories, on_round: Callable[[int, "SEDC"], None] | None = None) -> "SEDC":
        """Train on ``data`` (y (n, T+1, N), u (n, T, M)): ``train_steps`` joint steps of
        diffusion and inverse model, ``inverse_steps`` steps of the inverse model alone, then
        ``gsf_rounds`` rounds of GSF.

        A ``validation_fraction`` of the trajectories is held out (early stopping, reported
        losses, the inverse model's error on true trajectories). ``on_round(r, model)``, if
        given, is called after the initial training (r = 0) and after each GSF round r.
        Returns ``self``.
        """
        data = self._check_data(data)
        cfg = self.config
        t_start = time.perf_counter()
        train, val = self._split(data)
        self._fit_stats(train)
        linear_rms = self._fit_inverse_linear(train)
        gen = torch.Generator(device=self.device).manual_seed(self.seed)
        B = min(cfg.batch_size, len(train))

        def pick_train(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
            idx = torch.randint(0, len(train), (B,), generator=g, device=self.device).cpu().numpy()
            return self._batch(train, idx)

        out = self._optimise(pick_train, cfg.train_steps, cfg.learning_rate, gen, f"SEDC train {self.system.name}")
        inv_seconds = self._fit_inverse(train, gen)
        vd, vi = self._validation_loss(val, self.seed + 7919)
        self.history["train"] = {
            "inverse_seconds": inv_seconds, "inverse_linear_rms": linear_rms,
            "seconds": time.perf_counter() - t_start, "steps": out["steps"],
            "val_loss_diffusion": vd, "val_loss_inverse": vi, **self.inverse_error(val),
            "data_energy": float(self.stats["data_energy"][0]), "train_size": len(train), "val_size": len(val),
        }
        self.fitted = True
        self.pool = train
        if on_round is not None:
            on_round(0, self)
        self._gsf(train, val, gen, on_round)
        self.history["fit_seconds"] = time.perf_counter() - t_start
        return self

    def _fit_inverse_linear(self, train: Trajectories) -> float | None:
        """The inverse model's closed-form linear part (`InverseDynamics.fit_linear`) on every
        training transition, before any gradient step; returns its RMS residual in
        standardized control units (None without DSD)."""
        if self.inverse is None:
            return None
        y = torch.as_tensor(train.y, dtype=torch.float32, device=self.device)
        u = torch.as_tensor(train.u, dtype=torch.float32, device=self.device)
        feats = self._features(y[:, :-1], y[:, 1:]).reshape(-1, *self.feature_shape)
        un = ((u - self._s("u_mean")) / self._s("u_std")).reshape(-1, self.M)
        return self.inverse.fit_linear(feats, un)

    def _fit_inverse(self, train: Trajectories, gen: torch.Generator) -> float:
        """``inverse_steps`` Adam steps on ‖u_t − f_φ(y_t, y_{t+1})‖² alone, on batches of
        ``inverse_batch`` transitions drawn from all (trajectory, t) pairs; returns seconds."""
        cfg = self.config
        if self.inverse is None or cfg.inverse_steps == 0:
            return 0.0
        t0 = time.perf_counter()
        y = torch.as_tensor(train.y, dtype=torch.float32, device=self.device)
        u = torch.as_tensor(train.u, dtype=torch.float32, device=self.device)
        feats = self._features(y[:, :-1], y[:, 1:]).reshape(-1, *self.feature_shape)
        un = ((u - self._s("u_mean")) / self._s("u_std")).reshape(-1, self.M)
        params = list(self.inverse.parameters())
        opt = torch.optim.Adam(params, lr=cfg.inverse_learning_rate)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.inverse_steps, eta_min=0.01 * cfg.inverse_learning_rate)
        B = min(cfg.inverse_field_batch if self.inverse_arch == "conv" else cfg.inverse_batch, feats.shape[0])
        bar = tqdm(range(cfg.inverse_steps), desc=f"SEDC inverse model {self.system.name}", disable=cfg.quiet, leave=False)
        for step in bar:
            idx = torch.randint(0, feats.shape[0], (B,), generator=gen, device=self.device)
            loss = ((self.inverse.teacher_forced(feats[idx], un[idx]) - un[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            sched.step()
            if step % 100 == 0:
                bar.set_postfix(loss=f"{loss.item():.3g}")
        return time.perf_counter() - t0

    def inverse_error(self, data: Trajectories) -> dict[str, float]:
        """Error of the inverse model alone on true trajectories (empty dict with DSD off):
        ``inverse_control_rmse``, RMS of f_φ(y_t, y_{t+1}) − u_t; ``inverse_open_loop_target_loss``,
        mean target loss when the recovered controls are simulated from y_0 against y_T."""
        if self.inverse is None:
            return {}
        data = data[: min(len(data), 1000)]
        with torch.no_grad():
            y = torch.as_tensor(data.y, dtype=torch.float32, device=self.device)
            u_hat = self._inverse(y[:, :-1], y[:, 1:]).double().cpu().numpy()
        y_sim = self.system.simulate(data.y[:, 0], u_hat)
        return {
            "inverse_control_rmse": float(np.sqrt(np.mean((u_hat - data.u) ** 2))),
            "inverse_open_loop_target_loss": float(np.mean(target_loss(y_sim[:, -1], data.y[:, -1]))),
        }

    def gsf_share(self, round_index: int) -> float:
        """Share of self-generated trajectories in GSF round ``round_index``'s (1, 2, …)
        fine-tuning batches: ``f_r = 1 − (1 − f)^r`` with ``f = gsf_new_fraction``.

        With a fixed share the batches' mixture hardly moves once the first guided rounds are
        in the pool (later rounds add trajectories like those already there), and fine-tuning
        re-fits the same mixture: on the oscillator, preset cpu, the unguided J/J* went 9.61 →
        4.88 → 2.67 → 2.70 over rounds 0..3 with f = 0.5 fixed. The growing share keeps the
        random-control data in every batch (their (y0, yf) coverage) at a falling weight."""
        if round_index < 1:
            raise ValueError(f"round_index counts GSF rounds from 1; got {round_index!r}")
        return 1.0 - (1.0 - self.config.gsf_new_fraction) ** round_index

    def _gsf(self, train: Trajectories, val: Trajectories, gen: torch.Generator,
             on_round: Callable[[int, "SEDC"], None] | None = None) -> None:
        """Guided self-finetuning rounds (see the module docstring)."""
        cfg = self.config
        pool, new, new_val = train, None, None
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(12,)))
        for r in range(cfg.gsf_rounds):
            t0 = time.perf_counter()
            idx = rng.choice(len(pool), size=min(cfg.gsf_samples, len(pool)), replace=False)
            y0, yT = pool.y[idx, 0], pool.y[idx, -1]
            plan = self.plan(y0, yT, guidance_scale=cfg.gsf_guidance_scale, seed=self.seed + 1000 + r)
            with np.errstate(over="ignore", invalid="ignore"):  # diverging samples are dropped below
                y_sim = self.system.simulate(y0, plan.u)  # the true system's states, not the model's
            tl = target_loss(y_sim[:, -1], yT)
            J = energy(plan.u, self.system.dt, self.system.dx)
            keep = np.isfinite(y_sim).all(axis=(1, 2)) & np.isfinite(tl)
            if cfg.gsf_filter == "target-quantile" and keep.any():
                keep &= tl <= np.quantile(tl[keep], cfg.gsf_filter_quantile)
            record = {"round": r + 1, "energy": float(np.mean(J)), "target_loss": float(np.mean(tl)),
                      "generated": int(len(idx)), "accepted": int(keep.sum())}
            if keep.sum() >= 2:
                fresh = Trajectories(y_sim[keep], plan.u[keep])
                order = rng.permutation(len(fresh))
                n_val = max(1, int(round(cfg.validation_fraction * len(fresh))))
                fresh_val, fresh_train = fresh[np.sort(order[:n_val])], fresh[np.sort(order[n_val:])]
                pool = pool.concat(fresh_train)
                new = fresh_train if new is None else new.concat(fresh_train)
                new_val = fresh_val if new_val is None else new_val.concat(fresh_val)
                f = self.gsf_share(r + 1)  # the generated trajectories' share of batches and validation
                if cfg.gsf_validation == "latest":
                    val_pool = fresh_val
                else:  # every round's held-out generated trajectories plus data, in the batches' proportion
                    n_old = len(val) if f == 0 else min(len(val), int(round(len(new_val) * (1 - f) / f)))
                    val_pool = new_val.concat(val[np.arange(n_old)]) if n_old else new_val
                B = min(cfg.batch_size, len(pool))
                n_new = int(round(f * B))
                pool_now, new_now = pool, new

                def pick(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
                    a = torch.randint(0, len(pool_now), (B - n_new,), generator=g, device=self.device).cpu().numpy()
                    b = torch.randint(0, len(new_now), (n_new,), generator=g, device=self.device).cpu().numpy()
                    ya, ua = self._batch(pool_now, a)
                    yb, ub = self._batch(new_now, b)
                    return torch.cat([ya, yb]), torch.cat([ua, ub])

                out = self._optimise(pick, cfg.gsf_max_steps, cfg.gsf_learning_rate, gen, f"GSF round {r + 1}",
                                     val=val_pool, eval_every=cfg.gsf_eval_every, patience=cfg.gsf_patience, cosine=False)
                record.update(finetune_steps=out["steps"], best_val_loss=out["best_val_loss"])
            record.update(pool_size=len(pool), seconds=time.perf_counter() - t0)
            self.history["gsf"].append(record)
            self.pool = pool
            if on_round is not None:
                on_round(r + 1, self)
        self.pool = pool

    # ------------------------------------------------------------------ plan
    def _denoise_fn(self, cond: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """The x0-predictor the sampler calls, ``(x^k (B, L, D), k (B,)) -> x̂0``, bound to the
        condition ``cond = [y0, yf]`` (standardized, ``(B, 2N)``); a subclass may combine several
        networks here (`sedc.DiffPhyCon`'s prior reweighting)."""
        return lambda x, k: self.denoiser(x, k, cond)

    @property
    def final_guidance_steps(self) -> int | None:
        """Guidance steps at the last diffusion step: ``guidance_final_steps`` when the plan
        stays dynamically feasible while guidance moves it, else None (= ``guidance_steps``).

        Feasible means: DSD is on, the system is `fully_actuated` with a well-conditioned input
        map (`input_conditioning` ≥ `FINAL_STEPS_MIN_CONDITIONING`: the controls connect any two
        nearby consecutive states at a moderate cost, so the inverse model is meaningful
        wherever guidance moves the plan), or the plan is projected onto the learned
        transition constraints after every step (`constraints`). Burgers is fully actuated
        but ill-conditioned (0.012: forcing at high wavenumbers is damped within one
        interval); there 128 final steps let the descent find states the inverse model maps
        to cheap controls the plant does not follow: open-loop target loss 0.10 at energy
        0.082 against 3.0e-3 at 0.49 without them (closed loop 4.6e-5 against 6.0e-5;
        `python bench/sedc.py burgers --load FOLDER --set guidance_final_steps=128` against the
        default). Without either, descent steps after the last denoising leave the set of
        states the controls can connect and trade the target for energy the plant never saves (oscillator, N = 2, M = 1, open loop, no projection: 0 / 8 / 32 extra steps gave
        target loss 3.1e-4 / 8.4e-4 / 7.5e-3 at J/J* 1.57 / 1.14 / 0.50; with the projection,
        32 steps give target loss 3e-11 at J/J* 1.0001). With DSD off (joint diffusion) no
        inverse model ties the controls to the states: the controls are channels of the sample,
        the energy term's gradient acts on them alone and the target on the states alone, so
        final steps only shrink the controls (kuramoto, preset cpu, 128 steps: DiffPhyCon and
        AdaptDiffuser returned u ≈ 0, energy 8e-14, at zero control's target loss 0.115);
        joint diffusion gets none."""
        well_actuated = self.config.dsd and self.fully_actuated and self.input_conditioning >= FINAL_STEPS_MIN_CONDITIONING
        if not self.config.guidance_final_steps or not (well_actuated or self._projection() is not None):
            return None
        return self.config.guidance_final_steps

    @property
    def input_rank(self) -> int:
        """Numerical rank r of the one-step input Jacobian ``∂y_{t+1}/∂u_t`` (N × M, central
        differences, ε = 1e-4, float64) at the first transitions of the card's own
        random-control data, ``system.dataset(4, seed=0)``: the fewest singular values
        ``σ_i > 1e-6 σ_max`` over the four (kuramoto 8 of 8 with σ_min/σ_max = 0.82, burgers 128
        with 0.012; rank_deficient 1 of 2, σ ratio 1e-18; pendulum and oscillators 1 of 2)."""
        sv = self._input_svd()[0]
        return int((sv > 1e-6 * sv[:, :1]).sum(axis=1).min())

    @property
    def input_conditioning(self) -> float:
        """``σ_min / σ_max`` of the one-step input Jacobian, the smallest over the four points
        of `input_rank` (0 when M < N): kuramoto 0.82, burgers 0.012."""
        sv = self._input_svd()[0]
        return float((sv[:, -1] / sv[:, 0]).min()) if self.M >= self.N else 0.0

    def _probe_points(self) -> tuple[np.ndarray, np.ndarray]:
        """States ``(4, N)`` and controls ``(4, M)`` where the input Jacobian is probed: the first
        transitions of the card's own random-control data, ``system.dataset(4, seed=0)``."""
        d = self.system.dataset(4, seed=0)
        return d.y[:, 0], d.u[:, 0]

    def _input_svd(self) -> tuple[np.ndarray, np.ndarray]:
        """Singular values ``(4, min(M, N))`` and right singular vectors ``(4, M, M)`` (rows of
        Vᵀ) of ``∂y_{t+1}/∂u_t`` at the four `_probe_points`, computed once per model."""
        if getattr(self, "_input_sv", None) is None:
            N, M = self.N, self.M
            (y, u), eps = self._probe_points(), 1e-4
            Y = np.repeat(y, 2 * M, axis=0)
            U = np.repeat(u, 2 * M, axis=0).reshape(4, M, 2, M)
            for j in range(M):
                U[:, j, 0, j] += eps
                U[:, j, 1, j] -= eps
            out = self.system.step(Y, U.reshape(-1, M)).reshape(4, M, 2, N)
            jac = np.swapaxes((out[:, :, 0] - out[:, :, 1]) / (2 * eps), 1, 2)  # (4, N, M)
            _, self._input_sv, self._input_vt = np.linalg.svd(jac)
        return self._input_sv, self._input_vt

    def control_null_space(self) -> np.ndarray | None:
        """Orthonormal basis ``N (M, M − r)`` of the control directions the plant cannot see, or
        None where there are none that hold everywhere.

        With r = `input_rank`, the last M − r right singular vectors of the input Jacobian
        ``∂y_{t+1}/∂u_t`` at the four probe points of `input_rank` span its null space there.
        The basis is returned only when that null space is the same at all four points
        (projectors within 1e-6) and a finite move along it, u → u + N c with ‖c‖ = 1 control
        unit, leaves the step ``system.step(y, u)`` unchanged to 1e-9 relative: then no
        transition depends on ``Nᵀ u``. rank_deficient: N = (1, −1)/√2 (only u1 + u2 acts);
        nonaffine_mimo's null direction depends on u (u1² − u2²), so None; fully actuated or
        single-input systems: None."""
        if getattr(self, "_null_space", False) is not False:
            return self._null_space
        self._null_space = None
        vt = self._input_svd()[1]
        M, r = self.M, self.input_rank
        if r >= M:
            return None
        bases = np.swapaxes(vt[:, r:, :], 1, 2)  # (4, M, M - r)
        proj = bases @ np.swapaxes(bases, 1, 2)
        if np.abs(proj - proj[:1]).max() > 1e-6:
            return None
        basis = bases[0]
        y, u = self._probe_points()
        c = np.random.default_rng(0).standard_normal((4, M - r))
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        base = self.system.step(y, u)
        moved = self.system.step(y, u + c @ basis.T)
        if np.abs(moved - base).max() > 1e-9 * max(1.0, np.abs(base).max()):
            return None
        self._null_space = basis
        return basis

    @property
    def fully_actuated(self) -> bool:
        """Whether the controls move the state in every direction in one step: `input_rank` = N."""
        return self.input_rank == self.N

    def constraints(self) -> TransitionConstraints | None:
        """The learned transition constraints of the ``N − input_rank`` unactuated directions
        (`sedc.consistency`), or None when the system is fully actuated, ``consistency`` is off,
        DSD is off (joint diffusion would need its control channels projected too) or the
        model is untrained."""
        if not (self.config.consistency and self.config.dsd and self.stats):
            return None
        count = self.N - self.input_rank
        if count == 0:
            return None
        if getattr(self, "_constraints_cache", None) is None:
            st = self.stats
            self._constraints_cache = TransitionConstraints(st["trans_A"], st["trans_b"], st["trans_V"][:, :count], self.T)
        return self._constraints_cache

    def _projection(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        """What the sampler applies to each clean estimate: `constraints`' projection or None."""
        c = self.constraints()
        return None if c is None else c.project

    def sample(self, y0: np.ndarray, yf: np.ndarray, guidance_scale: float, seed: int) -> torch.Tensor:
        """Generated trajectories ``x (B, T+1, D)`` (standardized) for tasks ``(B, N)`` each."""
        gen = torch.Generator(device=self.device).manual_seed(int(seed))
        out = []
        for m in self._modules():
            m.eval()
        J_data = float(self.stats["data_energy"][0])

        def cost(x0_hat: torch.Tensor) -> torch.Tensor:
            return energy(self._controls(x0_hat), self.system.dt, self.system.dx) / J_data

        for s in range(0, y0.shape[0], self.config.plan_batch):
            a = torch.as_tensor(y0[s : s + self.config.plan_batch], dtype=torch.float32, device=self.device)
            b = torch.as_tensor(yf[s : s + self.config.plan_batch], dtype=torch.float32, device=self.device)
            y0n, yfn = self._norm_y(a), self._norm_y(b)
            cond = torch.cat([y0n, yfn], dim=-1)
            out.append(p_sample_loop(
                denoise=self._denoise_fn(cond),
                schedule=self.schedule,
                shape=(a.shape[0], self.T + 1, self.channels),
                generator=gen,
                condition=self._condition(y0n, yfn),
                cost=cost,
                guidance_scale=guidance_scale,
                guidance_steps=self.config.guidance_steps,
                final_guidance_steps=self.final_guidance_steps,
                device=self.device,
                progress=not self.config.quiet,
                project=self._projection(),
            ))
        for m in self._modules():
            m.train()
        return torch.cat(out)

    def plan(self, y0: Any, yf: Any, execution: str | None = None, guidance_scale: float | None = None,
             seed: int | None = None) -> Plan:
        """Controls steering each ``y0[b]`` to ``yf[b]`` over the horizon.

        Parameters
        ----------
        y0, yf : (B, N) arrays or tensors
            Start and target states.
        execution : "open-loop" | "closed-loop" | None
            Overrides the configured execution for this call.
        guidance_scale : float | None
            Overrides the configured λ for this call.
        seed : int | None
            Seed of the sampling noise (default: derived from the model seed, so a call is
            reproducible regardless of earlier calls).

        Returns
        -------
        Plan
            ``u (B, T, M)`` the applied controls (float64); ``y_pred (B, T+1, N)`` the generated
            state plan, with ``y_pred[:, 0] = y0`` and ``y_pred[:, T] = yf`` exactly; ``info``
            with ``target_loss`` and ``energy`` per task (``u`` simulated in the system the model
            was built with), ``status`` per task (``"ok"``; ``"diverged: …"`` when closed-loop
            execution drives the plant to non-finite states, after which the task's controls
            are 0 and its state frozen; ``"failed: …"`` for non-finite sampled controls, set to
            0), ``execution``, ``guidance_scale``, timings in seconds
            (``sample_seconds``, ``execution_seconds``, ``plan_seconds``), ``y_executed`` for
            closed loop, the training and GSF ``history``.
        """
        if not self.fitted:
            raise ValueError("SEDC.plan needs a trained model: call fit(data) or SEDC.load(folder) first")
        execution = check_execution(execution if execution is not None else self.config.execution)
        if execution == "closed-loop" and not self.config.dsd:
            raise ValueError("closed-loop execution tracks the state plan with the inverse model and needs dsd=True")
        lam = self.config.guidance_scale if guidance_scale is None else float(guidance_scale)
        if not lam >= 0:
            raise ValueError(f"guidance_scale must be >= 0; got {guidance_scale!r}")
        y0 = self.system.check_states(_to_numpy(y0, "y0"), "y0")
        yf = self.system.check_states(_to_numpy(yf, "yf"), "yf")
        if yf.shape[0] != y0.shape[0]:
            raise ValueError(f"yf has batch size {yf.shape[0]} but y0 has batch size {y0.shape[0]}")
        t0 = time.perf_counter()
        status = ["ok"] * y0.shape[0]
        dead = np.zeros(y0.shape[0], dtype=bool)
        x = self.sample(y0, yf, lam, self.seed + 1 if seed is None else seed)
        t1 = time.perf_counter()
        with torch.no_grad():
            y_pred = self._denorm_y(x[..., : self.N]).double().cpu().numpy()
            y_pred[:, 0], y_pred[:, -1] = y0, yf  # the inpainted entries, exactly
            info: dict[str, Any] = {}
            if not self.config.dsd:
                u = self._controls(x).double().cpu().numpy()
            elif execution == "open-loop":
                yp = torch.as_tensor(y_pred, dtype=torch.float32, device=self.device)
                u = self._inverse(yp[:, :-1], yp[:, 1:]).double().cpu().numpy()
            else:
                y, us, ys = y0, [], [y0]
                for t in range(self.T):
                    a = torch.as_tensor(y, dtype=torch.float32, device=self.device)
                    b = torch.as_tensor(y_pred[:, t + 1], dtype=torch.float32, device=self.device)
                    u_t = self._inverse(a, b).double().cpu().numpy()
                    u_t[dead] = 0.0  # a diverged task gets no further control
                    with np.errstate(all="ignore"):
                        y_next = self.system.step(y, np.nan_to_num(u_t, nan=0.0, posinf=0.0, neginf=0.0))
                    lost = ~dead & ~(np.isfinite(u_t).all(axis=1) & np.isfinite(y_next).all(axis=1))
                    for i in np.flatnonzero(lost):
                        status[i] = f"diverged: the plant state or control became non-finite at step {t}"
                    dead |= lost
                    y_next[dead] = y[dead]  # freeze diverged tasks at their last finite state
                    u_t[dead] = 0.0
                    y = y_next
                    us.append(u_t)
                    ys.append(y)
                u = np.stack(us, axis=1)
                info["y_executed"] = np.stack(ys, axis=1)
        t2 = time.perf_counter()
        bad = ~np.isfinite(u).all(axis=(1, 2))
        for i in np.flatnonzero(bad):
            status[i] = "failed: the sampler produced non-finite controls (the model is not trained well enough for this task)"
        u[bad] = 0.0
        with np.errstate(all="ignore"):
            y_sim = info.get("y_executed")
            if y_sim is None:
                y_sim = self.system.simulate(y0, u)
        info.update(
            target_loss=target_loss(y_sim[:, -1], yf), energy=energy(u, self.system.dt, self.system.dx),
            status=status,
            execution=execution, guidance_scale=lam, sample_seconds=t1 - t0, execution_seconds=t2 - t1,
            plan_seconds=time.perf_counter() - t0, history=self.history,
        )
        return Plan(u=u, y_pred=y_pred, info=info)

    # ------------------------------------------------------------------ shared training
    #: Config fields that only change planning, not what `fit` learns.
    PLANNING_FIELDS = ("execution", "guidance_scale", "plan_batch", "quiet")

    def training_key(self) -> str:
        """What `fit` learns from given data: the system, preset, seed and every config field
        except `PLANNING_FIELDS`. Two models with equal keys trained on the same data hold
        identical weights, so one may `adopt` the other's (the harness trains ``sedc`` and
        ``sedc-cl`` once)."""
        cfg = {k: v for k, v in self.config.to_json().items() if k not in self.PLANNING_FIELDS}
        return to_json_text({"system": self.system.name, "params": self.system.params, "preset": self.preset,
                             "seed": self.seed, "config": cfg})

    def initial_training_key(self) -> str:
        """The `training_key` of what `fit` holds after its initial training (round 0, before
        any GSF round): this model's key with ``gsf_rounds = 0``. The GSF rounds come last and
        draw from their own generators, so a model with ``gsf_rounds = 0`` (``sedc-no-gsf``)
        trained on the same data holds exactly the round-0 weights of one with GSF (``sedc``);
        the harness takes them from `initial_copy` instead of training twice."""
        cfg = self.config
        try:
            self.config = dataclasses.replace(cfg, gsf_rounds=0)
            return self.training_key()
        finally:
            self.config = cfg

    def initial_copy(self) -> "SEDC":
        """A copy of this model as it is now, relabelled ``gsf_rounds = 0`` (its key becomes
        `initial_training_key`): called from ``fit``'s ``on_round(0, model)``, it is the model
        that ``fit`` with ``gsf_rounds = 0`` returns. Weights, statistics and history are
        copied; the training pool and the system are shared, not copied."""
        if not self.fitted:
            raise ValueError("initial_copy needs a fitted SEDC model (call it from fit's on_round(0, model))")
        memo = {id(self.system): self.system}
        if getattr(self, "pool", None) is not None:
            memo[id(self.pool)] = self.pool
        twin = copy.deepcopy(self, memo)
        twin.config = dataclasses.replace(self.config, gsf_rounds=0)
        twin.history["fit_seconds"] = self.history["train"]["seconds"]
        return twin

    def adopt(self, other: "SEDC") -> "SEDC":
        """Take the trained weights, statistics and history of ``other``, a fitted model with
        the same `training_key`; this model keeps its own planning settings. Returns ``self``."""
        if not isinstance(other, SEDC) or not other.fitted:
            raise ValueError("adopt needs a fitted SEDC model")
        if other.training_key() != self.training_key():
            raise ValueError("adopt needs a model with the same training_key (system, preset, seed and training fields)")
        self._restore({k: v.detach().clone() for k, v in other._state().items()})
        self.stats = {k: v.clone() for k, v in other.stats.items()}
        self.history = json.loads(json.dumps(other.history))
        self.pool = getattr(other, "pool", None)
        self.fitted = True
        return self

    # ------------------------------------------------------------------ save / load
    def _meta(self) -> dict[str, Any]:
        return {
            "format": FORMAT, "system": {"name": self.system.name, "params": self.system.params},
            "state_dim": self.N, "control_dim": self.M, "horizon": self.T, "preset": self.preset,
            "seed": self.seed, "config": self.config.to_json(), "history": self.history,
        }

    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``config.json`` (system, config, seed, history) and ``model.safetensors``
        (weights and normalization statistics) into ``folder``, each atomically."""
        if not self.fitted:
            raise ValueError("SEDC.save needs a trained model: call fit(data) first")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self._state().items()}
        tensors.update({f"stats.{k}": v.detach().cpu().contiguous() for k, v in self.stats.items()})
        atomic_write(folder / "model.safetensors", lambda p: save_file(tensors, p))
        text = to_json_text(self._meta())
        atomic_write(folder / "config.json", lambda p: Path(p).write_text(text))
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike, system: dynamics.ControlSystem | None = None) -> "SEDC":
        """Rebuild a model written by `save`. ``system`` defaults to
        ``dynamics.make(name, **params)`` from config.json; a given system must match the saved
        name, parameters and shapes, else ValueError. Never unpickles."""
        folder = Path(folder)
        cfg_path, w_path = folder / "config.json", folder / "model.safetensors"
        if not cfg_path.exists() or not w_path.exists():
            raise ValueError(f"{folder} must hold config.json and model.safetensors written by SEDC.save")
        meta = json.loads(cfg_path.read_text())
        if meta.get("format") != FORMAT:
            raise ValueError(f"{cfg_path} has format {meta.get('format')!r}; expected {FORMAT!r}")
        saved = meta["system"]
        if system is None:
            if saved["name"] not in dynamics.names():
                raise ValueError(f"the model was trained on a hand-built system {saved['name']!r}; pass it as system=")
            system = dynamics.make(saved["name"], **saved["params"])
        shape = (system.state_dim, system.control_dim, system.horizon)
        want = (meta["state_dim"], meta["control_dim"], meta["horizon"])
        if system.name != saved["name"] or shape != want or json.loads(json.dumps(system.params)) != saved["params"]:
            raise ValueError(
                f"the weights in {folder} are for {saved['name']} {saved['params']} with (N, M, T) = {want}; "
                f"got {system.name} {system.params} with (N, M, T) = {shape}"
            )
        model = cls(system, preset=meta["preset"], seed=meta["seed"], **meta["config"])
        tensors = load_file(str(w_path), device=str(model.device))
        model.stats = {k[6:]: v.to(torch.float64) for k, v in tensors.items() if k.startswith("stats.")}
        model._constraints_cache = None
        weights = {k: v for k, v in tensors.items() if not k.startswith("stats.")}
        expected = model._state()
        bad = [k for k in expected if k not in weights or tuple(weights[k].shape) != tuple(expected[k].shape)]
        if bad or set(weights) != set(expected) or set(model.stats) != set(_STATS):
            raise ValueError(f"{w_path} does not match the saved configuration (mismatched tensors: {', '.join(bad[:5]) or 'extra keys'})")
        model._restore(weights)
        model.history = meta["history"]
        model.fitted = True
        return model

    def __repr__(self) -> str:
        c = self.config
        return (f"SEDC({self.system.name}, preset={self.preset!r}, seed={self.seed}, dsd={c.dsd}, dmd={c.dmd}, "
                f"linear_only={c.linear_only}, gsf_rounds={c.gsf_rounds}, execution={c.execution!r})")
