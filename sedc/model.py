"""`SEDC`: Sample-Efficient Diffusion-based Control (DSD + DMD + GSF) with the shared face.

    model = SEDC(system, preset="cpu", seed=0)       # or any SEDCConfig field as a keyword
    model.fit(system.dataset(2000, seed=0))          # diffusion + inverse model, then GSF
    plan = model.plan(y0, yf)                        # Plan(u (B,T,M), y_pred (B,T+1,N), info)

What it minimises. Training (`sedc.training`): for a trajectory x0 (standardized), a step
k ~ U{0..K−1} and ε ~ N(0, I), the x0-prediction loss ‖x0 − D(x^k, k, y0, yf)‖² with
x^k = q_sample(x0, k, ε) (start and target inpainted), plus with DSD the inverse-dynamics loss
‖u_t − f_φ(y_t, y_{t+1})‖² on every transition of the batch (standardized controls).
Planning: DDPM ancestral sampling (`sedc.diffusion.p_sample_loop`) with the start y0 and
target yf inpainted at every step and energy guidance (`sedc.guidance`: the paper's mean shift
or the toolkit's accelerated steps on x̂0) on J = Σ_t dt dx ‖u_t‖² (`dynamics.metrics.energy`)
divided by the training data's mean energy J_data. Where final guidance steps apply
(`SEDC.final_guidance_steps`), preset cpu samples the denoising steps unguided
and minimise J at the last step only, by per-sample L-BFGS over the feasible set
(``guidance_final_only``, ``guidance_final_method="lbfgs"``).

Execution (DESIGN section 5, `sedc.execution`): ``"open-loop"`` applies u_t = f_φ(ŷ_t, ŷ_{t+1})
from the generated states; ``"closed-loop"`` runs the plant (the system the model was built
with) and applies u_t = f_φ(y_t, ŷ_{t+1}) on the measured state y_t, so the inverse model's error
does not compound. Joint diffusion (``dsd=False``) reads the controls from the generated u
channels.

What the model knows of the plant: its training data, from which it estimates the actuation
structure its additions use (`sedc.actuation`: input rank, conditioning, control null space,
transition constraints), and GSF's rollouts of its own generated controls (`sedc.gsf`), the
only simulator calls of `fit`, counted in ``simulated_trajectories``. Open-loop `plan` never
touches the system; closed-loop `plan` steps it as its plant.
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

import dynamics
from dynamics import Plan, Trajectories
from dynamics.metrics import energy

from . import persistence
from .actuation import ActuationStructure
from .config import GSF_FIELDS, PLANNING_FIELDS, SAMPLING_FIELDS, SEDCConfig, check_execution, make_config, resolve_size, to_json_text
from .consistency import TransitionConstraints
from .denoiser import DMDDenoiser, SingleDenoiser, dmd_width
from .diffusion import Schedule, p_sample_loop
from .execution import ClosedLoop, check_tasks, energy_cost, out_of_range
from .gsf import run_gsf
from .inverse import (CONV_KINDS, FieldInverseDynamics, FrameInverseDynamics, InverseDynamics, feature_dim, field_features,
                      pair_features, resolve_inverse_model, transition_features)
from .training import fit_inverse_linear, optimise, train_inverse, validation_loss, VALIDATION_SEED

#: Least ``σ_min / σ_max`` of the data's input map for final guidance steps on a fully actuated
#: system without constraint projection (see `SEDC.final_guidance_steps`).
FINAL_STEPS_MIN_CONDITIONING = 0.1
#: Most entries of the dense constraint matrix G ((T·c) × ((T−1)·N), `sedc.consistency`) that
#: the consistency projection builds: the cards' underactuated systems need at most 2e5
#: (swing39: 288 × 558); the jellyfish's 3 072 constraints per step over 20 steps would need
#: 3.6e9, so there the projection is not applied.
CONSISTENCY_MAX_ENTRIES = 4_000_000


class SEDC:
    """The SEDC diffusion controller, its ablations and the diffusion peers (see module docs).

    Parameters
    ----------
    system : dynamics.ControlSystem
        The system to control; GSF simulates its generated controls in it and closed-loop
        execution runs it as the plant.
    preset : {"smoke", "cpu", "paper"}
        Base configuration (`sedc.config.PRESETS`), with the preset's budget for this system
        where it has one (`sedc.config.SYSTEM_BUDGETS`, keyed by ``system.name``).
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
        self.config: SEDCConfig = make_config(preset, system=system.name, **overrides)
        if self.config.device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={self.config.device!r} requested but CUDA is not available")
        self.system, self.preset, self.seed = system, preset, int(seed)
        self.device = torch.device(self.config.device)
        N, M, T = system.observation_dim, system.control_dim, system.horizon  # N: what the model sees
        self.N, self.M, self.T = N, M, T
        cfg = self.config
        self.channels = N if cfg.dsd else N + M
        self.width = dmd_width(N, self.channels, cfg.dmd_width, cfg.dmd_o2_budget)
        self.unet_base = resolve_size(cfg.unet_base, N, self.channels)
        self.schedule = Schedule.cosine(cfg.diffusion_steps, device=self.device)
        self.inverse_kind = resolve_inverse_model(cfg.inverse_model, system)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            if cfg.dmd:
                self.denoiser: torch.nn.Module = DMDDenoiser(self.channels, N, self.width, self.unet_base, cfg.unet_kernel,
                                                             cfg.linear_only, cfg.time_embedding)
            else:
                self.denoiser = SingleDenoiser(self.channels, N, self.unet_base, cfg.unet_kernel, cfg.time_embedding,
                                               resolve_size(cfg.cond_embedding, N, self.channels))
            if self.inverse_kind == "field-conv":
                self.feature_shape: tuple[int, ...] = (3, N)
                inverse: torch.nn.Module = FieldInverseDynamics(cfg.inverse_field_width)
            elif self.inverse_kind == "frame-conv":
                self.feature_shape = (2 * N,)
                inverse = FrameInverseDynamics(system.frames, N, M, cfg.inverse_field_width, cfg.inverse_hidden)
            elif self.inverse_kind == "features":
                self.feature_shape = (feature_dim(N, system.angular),)
                inverse = InverseDynamics(self.feature_shape[0], M, cfg.inverse_hidden, cfg.inverse_layers, closed_form=True,
                                          activation=cfg.inverse_activation)
            else:  # the paper's autoregressive MLP on (y_t, y_{t+1})
                self.feature_shape = (2 * N,)
                inverse = InverseDynamics(2 * N, M, cfg.inverse_hidden, cfg.inverse_layers, closed_form=False)
            self.inverse: torch.nn.Module | None = inverse if cfg.dsd else None
        for m in (self.denoiser, self.inverse):
            if m is not None:
                m.to(self.device)
        self.stats: dict[str, torch.Tensor] = {}
        self.actuation: ActuationStructure | None = None
        self.history: dict[str, Any] = {"train": {}, "gsf": []}
        self.simulated_trajectories = 0
        self.pool: Trajectories | None = None
        self.fitted = False
        self._constraints_cache: TransitionConstraints | None = None

    # ------------------------------------------------------------------ networks
    def modules(self) -> list[torch.nn.Module]:
        """The trained networks (denoiser, inverse model; a subclass may add more)."""
        return [m for m in (self.denoiser, self.inverse) if m is not None]

    def parameters(self) -> list[torch.nn.Parameter]:
        """Trainable parameters of `modules` (the inverse model's closed-form part is not)."""
        return [p for m in self.modules() for p in m.parameters() if p.requires_grad]

    def num_parameters(self) -> dict[str, int]:
        """Trainable parameters: ``{"denoiser", "inverse", "total"}`` (a subclass adds its own)."""
        count = lambda m: sum(p.numel() for p in m.parameters() if p.requires_grad) if m is not None else 0  # noqa: E731
        den, inv = count(self.denoiser), count(self.inverse)
        return {"denoiser": den, "inverse": inv, "total": den + inv}

    def snapshot(self) -> dict[str, torch.Tensor]:
        """A detached copy of every weight (`restore` puts it back)."""
        return {k: v.detach().clone() for k, v in self.state().items()}

    def state(self) -> dict[str, torch.Tensor]:
        """Every weight by name, ``"denoiser.…"`` and ``"inverse.…"``."""
        out = {f"denoiser.{k}": v for k, v in self.denoiser.state_dict().items()}
        if self.inverse is not None:
            out.update({f"inverse.{k}": v for k, v in self.inverse.state_dict().items()})
        return out

    def restore(self, state: dict[str, torch.Tensor]) -> None:
        """Load weights written by `state` / `snapshot`."""
        self.denoiser.load_state_dict({k[9:]: v for k, v in state.items() if k.startswith("denoiser.")})
        if self.inverse is not None:
            self.inverse.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("inverse.")})

    # ------------------------------------------------------------------ normalization
    def _fit_stats(self, data: Trajectories) -> None:
        """Per-component mean and standard deviation of states, controls and inverse-model
        features over the training trajectories, the data's mean energy J_data, and the
        actuation structure of the data (`sedc.actuation`)."""
        y = torch.as_tensor(data.y, dtype=torch.float64)
        u = torch.as_tensor(data.u, dtype=torch.float64)
        std = lambda a: a.reshape(-1, a.shape[-1]).std(0).clamp(min=1e-6)  # noqa: E731
        mean = lambda a: a.reshape(-1, a.shape[-1]).mean(0)  # noqa: E731
        if self.inverse_kind == "field-conv":  # one RMS scale per channel, no shift (see FieldInverseDynamics)
            f = field_features(y[:, :-1], y[:, 1:], self.system.dt).transpose(-2, -1).reshape(-1, 3)
            f_mean, f_std = torch.zeros(3, 1, dtype=torch.float64), f.pow(2).mean(0).sqrt().clamp(min=1e-6)[:, None]
        else:
            f = self._raw_features(y[:, :-1], y[:, 1:])
            f_mean, f_std = mean(f), std(f)
        self.stats = {
            "y_mean": mean(y), "y_std": std(y), "u_mean": mean(u), "u_std": std(u), "f_mean": f_mean, "f_std": f_std,
            "data_energy": torch.as_tensor(energy(data.u, self.system.dt, self.system.dx).mean(), dtype=torch.float64).reshape(1),
        }
        x = ((y - self.stats["y_mean"]) / self.stats["y_std"]).numpy()
        # the transition constraints' dense matrices only where `constraints` can use them
        fewest = self.N - min(self.M, self.N)
        self.actuation = ActuationStructure.estimate(x, data.u, dense=self.T * fewest * (self.T - 1) * self.N <= CONSISTENCY_MAX_ENTRIES)
        self._constraints_cache = None

    def _raw_features(self, y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        if self.inverse_kind == "field-conv":
            return field_features(y_t, y_next, self.system.dt)
        if self.inverse_kind == "features":
            return transition_features(y_t, y_next, self.system.angular, self.system.dt)
        return pair_features(y_t, y_next)

    def _s(self, name: str) -> torch.Tensor:
        return self.stats[name].to(device=self.device, dtype=torch.float32)

    def _norm_y(self, y: torch.Tensor) -> torch.Tensor:
        return (y - self._s("y_mean")) / self._s("y_std")

    def _denorm_y(self, y: torch.Tensor) -> torch.Tensor:
        return y * self._s("y_std") + self._s("y_mean")

    def standardize_u(self, u: torch.Tensor) -> torch.Tensor:
        """``(u − ū) / σ_u`` per control component."""
        return (u - self._s("u_mean")) / self._s("u_std")

    def _encode(self, y: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Trajectory ``x0 (B, T+1, D)``: standardized states, with DSD off also the
        standardized controls (zero-padded at t = T)."""
        x = self._norm_y(y)
        if self.config.dsd:
            return x
        un = self.standardize_u(u)
        return torch.cat([x, torch.cat([un, torch.zeros_like(un[:, :1])], dim=1)], dim=-1)

    def features(self, y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """Standardized inverse-model inputs ``(…, *feature_shape)`` of transitions ``(…, N)``."""
        return (self._raw_features(y_t, y_next) - self._s("f_mean")) / self._s("f_std")

    def _least_norm(self, u: torch.Tensor) -> torch.Tensor:
        """``u ← (I − N Nᵀ) u`` with ``least_norm`` and a `control_null_space` N; else ``u``."""
        null = self.control_null_space() if self.config.least_norm else None
        if null is None:
            return u
        n = torch.as_tensor(null, dtype=u.dtype, device=u.device)
        return u - (u @ n) @ n.T

    def inverse_controls(self, y_t: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``u_t = f_φ(y_t, y_{t+1})`` in physical units: ``(…, N), (…, N) -> (…, M)``, with
        the least-norm step when it applies."""
        u = self.inverse(self.features(y_t, y_next)) * self._s("u_std") + self._s("u_mean")
        return self._least_norm(u)

    def controls(self, x0: torch.Tensor) -> torch.Tensor:
        """Controls ``(B, T, M)`` (physical units) implied by a trajectory ``x (B, T+1, D)``."""
        if self.config.dsd:
            y = self._denorm_y(x0[..., : self.N])
            return self.inverse_controls(y[:, :-1], y[:, 1:])
        return self._least_norm(x0[:, :-1, self.N:] * self._s("u_std") + self._s("u_mean"))

    def _condition(self, y0n: torch.Tensor, yfn: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """Inpainting: ``x[:, 0, :N] ← y0``, ``x[:, T, :N] ← yf`` (standardized)."""
        N = self.N

        def condition(x: torch.Tensor) -> torch.Tensor:
            x = x.clone()
            x[:, 0, :N] = y0n
            x[:, -1, :N] = yfn
            return x

        return condition

    # ------------------------------------------------------------------ losses
    def losses(self, y: torch.Tensor, u: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(diffusion loss, inverse loss)`` on a batch (float32 tensors on the device).

        A convolutional inverse model (`CONV_KINDS`) costs far more per transition, so its loss
        takes n = ⌈``inverse_field_batch`` / T⌉ of the batch's B trajectories, rows ⌊j B / n⌋
        for j < n: spread over the batch, so that a batch made of parts (GSF's pool rows, then
        its generated rows; validation's trajectories, each repeated at every scored step)
        gives each part its share."""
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
        if self.inverse_kind in CONV_KINDS:  # a share of the batch, spread over it (see the docstring)
            n = min(-(-self.config.inverse_field_batch // self.T), y.shape[0])
            rows = torch.div(torch.arange(n, device=y.device) * y.shape[0], n, rounding_mode="floor")
            y, u = y[rows], u[rows]
        un = self.standardize_u(u)
        pred = self.inverse.teacher_forced(self.features(y[:, :-1], y[:, 1:]), un)
        return loss_diff, ((pred - un) ** 2).mean()

    def batch(self, data: Trajectories, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectories ``idx`` of ``data`` as float32 tensors on the device."""
        y = torch.as_tensor(data.y[idx], dtype=torch.float32, device=self.device)
        u = torch.as_tensor(data.u[idx], dtype=torch.float32, device=self.device)
        return y, u

    def draw(self, gen: torch.Generator, B: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Diffusion steps ``k (B,)`` and noise ``(B, T+1, D)`` of one training batch."""
        k = torch.randint(0, self.schedule.K, (B,), generator=gen, device=self.device)
        noise = torch.randn((B, self.T + 1, self.channels), generator=gen, device=self.device)
        return k, noise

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

    def fit(self, data: Trajectories, on_round: Callable[[int, "SEDC"], None] | None = None,
            start_from: "SEDC | None" = None) -> "SEDC":
        """Train on ``data`` (y (n, T+1, N), u (n, T, M)): ``train_steps`` joint steps of
        diffusion and inverse model, ``inverse_steps`` steps of the inverse model alone, then
        ``gsf_rounds`` rounds of GSF (`sedc.gsf`).

        A ``validation_fraction`` of the trajectories is held out (early stopping, reported
        losses, the inverse model's control error on true trajectories). ``on_round(r, model)``,
        if given, is called after the initial training (r = 0) and after each GSF round r.
        ``start_from``: a fitted model whose `initial_training_key` equals this one's (same
        data): its round-0 weights are taken instead of training them again, and only the GSF
        rounds run (the result is the same as training from scratch). Returns ``self``.
        """
        data = self._check_data(data)
        cfg = self.config
        t_start = time.perf_counter()
        train, val = self._split(data)
        self.simulated_trajectories = 0
        self.history = {"train": {}, "gsf": []}
        self._fit_stats(train)
        if start_from is not None:
            self._adopt_initial(start_from)
        else:
            linear_rms = fit_inverse_linear(self, train)
            gen = torch.Generator(device=self.device).manual_seed(self.seed)
            B = min(cfg.batch_size, len(train))

            def pick_train(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
                idx = torch.randint(0, len(train), (B,), generator=g, device=self.device).cpu().numpy()
                return self.batch(train, idx)

            out = optimise(self, pick_train, cfg.train_steps, cfg.learning_rate, gen, f"SEDC train {self.system.name}",
                           schedule=cfg.lr_schedule)
            inv_seconds = train_inverse(self, train, gen)
            vd, vi = validation_loss(self, val, self.seed + VALIDATION_SEED)
            self.history["train"] = {
                "inverse_seconds": inv_seconds, "inverse_linear_rms": linear_rms,
                "seconds": time.perf_counter() - t_start, "steps": out["steps"],
                "val_loss_diffusion": vd, "val_loss_inverse": vi, **self.inverse_error(val),
                "data_energy": float(self.stats["data_energy"][0]), "train_size": len(train), "val_size": len(val),
                "input_rank": self.input_rank, "input_conditioning": self.input_conditioning,
            }
        self.fitted = True
        self.pool = train
        if on_round is not None:
            on_round(0, self)
        run_gsf(self, train, val, on_round)
        self.history["fit_seconds"] = time.perf_counter() - t_start
        self.history["simulated_trajectories"] = self.simulated_trajectories
        return self

    def simulate(self, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The true system's observed rollout ``simulate_observed(y0, u)`` (the states
        themselves on every system but one that observes less), counted in
        ``simulated_trajectories``: GSF's rollout of the model's own generated controls, the
        only simulator use of `fit`."""
        self.simulated_trajectories += int(len(y0))
        return self.system.simulate_observed(y0, u)

    def inverse_error(self, data: Trajectories, simulate: bool = False) -> dict[str, float]:
        """Error of the inverse model alone on true trajectories (empty dict with DSD off):
        ``inverse_control_rmse``, RMS of f_φ(y_t, y_{t+1}) − u_t (least-norm step included);
        with ``simulate=True`` also ``inverse_open_loop_target_loss``, the mean target loss
        when the recovered controls are simulated in the system from y_0 against y_T (a
        diagnostic that calls the simulator, so `fit` leaves it out)."""
        if self.inverse is None:
            return {}
        data = data[: min(len(data), 1000)]
        with torch.no_grad():
            y = torch.as_tensor(data.y, dtype=torch.float32, device=self.device)
            u_hat = self.inverse_controls(y[:, :-1], y[:, 1:]).double().cpu().numpy()
        out = {"inverse_control_rmse": float(np.sqrt(np.mean((u_hat - data.u) ** 2)))}
        if simulate:
            from dynamics.metrics import target_loss

            y_sim = self.system.simulate_observed(np.asarray(data.starts, dtype=np.float64), u_hat)
            out["inverse_open_loop_target_loss"] = float(np.mean(target_loss(y_sim[:, -1], data.y[:, -1])))
        return out

    # ------------------------------------------------------------------ actuation structure (from the data)
    def _structure(self) -> ActuationStructure:
        if self.actuation is None:
            raise ValueError("the actuation structure is estimated from the training data: call fit(data) "
                             "or SEDC.load(folder) first")
        return self.actuation

    @property
    def input_rank(self) -> int:
        """r: state directions the data's controls move in one step (`sedc.actuation`;
        kuramoto 8 of 8, pendulum 1 of 2, swing39 9 of 18, rank_deficient 1 of 2)."""
        return self._structure().rank

    @property
    def input_conditioning(self) -> float:
        """σ_min/σ_max of the data model's input Jacobian when fully actuated, else 0."""
        return self._structure().conditioning

    @property
    def fully_actuated(self) -> bool:
        """Whether the data show the controls moving every state direction in one step (r = N)."""
        return self._structure().fully_actuated

    def control_null_space(self) -> np.ndarray | None:
        """Orthonormal control directions ``(M, M − r)`` that no transition of the data depends
        on (`sedc.actuation`; rank_deficient: (1, −1)/√2), or None."""
        return self._structure().null_space

    def constraints(self) -> TransitionConstraints | None:
        """The learned transition constraints of the ``N − input_rank`` unactuated directions
        (`sedc.consistency`), or None when the data show full actuation, ``consistency`` is off,
        or the dense constraint matrix would exceed `CONSISTENCY_MAX_ENTRIES` entries."""
        if not self.config.consistency:
            return None
        act = self._structure()
        count = self.N - act.rank
        if count == 0 or self.T * count * (self.T - 1) * self.N > CONSISTENCY_MAX_ENTRIES or not act.dense:
            return None
        if self._constraints_cache is None:
            V = torch.from_numpy(act.constraints_basis.copy())
            self._constraints_cache = TransitionConstraints(torch.from_numpy(act.A), torch.from_numpy(act.b), V, self.T)
        return self._constraints_cache

    def _projection(self) -> Callable[[torch.Tensor], torch.Tensor] | None:
        """What the sampler applies to each clean estimate: `constraints`' projection or None."""
        c = self.constraints()
        return None if c is None else c.project

    @property
    def final_guidance_steps(self) -> int | None:
        """Guidance steps at the last diffusion step: ``guidance_final_steps`` when the plan
        stays dynamically feasible while guidance moves it, else None (= ``guidance_steps``).

        Only for the ``"x0-fista"`` guidance with DSD. Feasible means: the data show full
        actuation with a well-conditioned input map (`input_conditioning` ≥
        `FINAL_STEPS_MIN_CONDITIONING`: the controls connect any two nearby consecutive states
        at a moderate cost, so the inverse model is meaningful wherever guidance moves the
        plan), or the plan is projected onto the learned transition constraints after every
        step (`constraints`). Burgers is fully actuated but, in its data, ill-conditioned;
        there final steps find states the inverse model maps to cheap controls the plant does
        not follow. Without either, descent steps after the last denoising leave the set of
        states the controls can connect and trade the target for energy the plant never saves.
        With DSD off (joint diffusion) no inverse model ties the controls to the states: the
        energy term's gradient acts on the control channels alone and the target on the
        states alone, so final steps would only shrink the controls; joint diffusion gets none."""
        cfg = self.config
        if cfg.guidance != "x0-fista" or not cfg.guidance_final_steps or not cfg.dsd:
            return None
        act = self._structure()
        well_actuated = act.fully_actuated and act.conditioning >= FINAL_STEPS_MIN_CONDITIONING
        if not (well_actuated or self._projection() is not None):
            return None
        return cfg.guidance_final_steps

    # ------------------------------------------------------------------ sampling
    def _denoise_fn(self, cond: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """The x0-predictor the sampler calls, ``(x^k (B, L, D), k (B,)) -> x̂0``, bound to the
        condition ``cond = [y0, yf]`` (standardized, ``(B, 2N)``); a subclass may combine several
        networks here (`sedc.DiffPhyCon`'s prior reweighting)."""
        return lambda x, k: self.denoiser(x, k, cond)

    def guidance_cost(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The guidance cost of a standardized plan for this model's guidance form
        (`sedc.execution.energy_cost`: J / J_data, or the paper's Σ u² for ``"paper"``)."""
        return energy_cost(self.controls, self.system, float(self.stats["data_energy"][0]), self.config.guidance)

    def sample(self, y0: np.ndarray, yf: np.ndarray, guidance_scale: float, seed: int,
               batch: int | None = None) -> torch.Tensor:
        """Generated trajectories ``x (B, T+1, D)`` (standardized) for tasks ``(B, N)`` each,
        ``batch`` tasks at a time (default ``plan_batch``)."""
        gen = torch.Generator(device=self.device).manual_seed(int(seed))
        batch = self.config.plan_batch if batch is None else int(batch)
        out = []
        for m in self.modules():
            m.eval()
        cost = self.guidance_cost()
        for s in range(0, y0.shape[0], batch):
            a = torch.as_tensor(y0[s : s + batch], dtype=torch.float32, device=self.device)
            b = torch.as_tensor(yf[s : s + batch], dtype=torch.float32, device=self.device)
            y0n, yfn = self._norm_y(a), self._norm_y(b)
            cond = torch.cat([y0n, yfn], dim=-1)
            out.append(p_sample_loop(
                denoise=self._denoise_fn(cond),
                schedule=self.schedule if not self.config.sampling_steps else self.schedule.respaced(self.config.sampling_steps),
                shape=(a.shape[0], self.T + 1, self.channels),
                generator=gen,
                condition=self._condition(y0n, yfn),
                cost=cost,
                guidance_scale=guidance_scale,
                guidance_steps=self.config.guidance_steps,
                final_guidance_steps=self.final_guidance_steps,
                guidance=self.config.guidance,
                device=self.device,
                progress=not self.config.quiet,
                project=self._projection(),
                final_method=self.config.guidance_final_method,
                final_only=self.config.guidance_final_only,
            ))
        for m in self.modules():
            m.train()
        return torch.cat(out)

    def _state_plan(self, x: torch.Tensor, y0: np.ndarray, yf: np.ndarray) -> np.ndarray:
        """The generated states ``(B, T+1, N)`` (float64, physical), start and target exact."""
        with torch.no_grad():
            y_pred = self._denorm_y(x[..., : self.N]).double().cpu().numpy()
        y_pred[:, 0], y_pred[:, -1] = y0, yf
        return y_pred

    def _open_loop_controls(self, x: torch.Tensor, y_pred: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            if not self.config.dsd:
                return self.controls(x).double().cpu().numpy()
            yp = torch.as_tensor(y_pred, dtype=torch.float32, device=self.device)
            return self.inverse_controls(yp[:, :-1], yp[:, 1:]).double().cpu().numpy()

    def generate_controls(self, y0: np.ndarray, yf: np.ndarray, guidance_scale: float, seed: int,
                          batch: int | None = None) -> np.ndarray:
        """Open-loop controls ``(B, T, M)`` for tasks ``(B, N)``, without touching the system
        (what GSF simulates)."""
        x = self.sample(y0, yf, guidance_scale, seed, batch)
        return self._open_loop_controls(x, self._state_plan(x, y0, yf))

    def plan(self, y0: Any, yf: Any, execution: str | None = None, guidance_scale: float | None = None,
             seed: int | None = None, plant: dynamics.Plant | dynamics.ControlSystem | None = None) -> Plan:
        """Controls steering each ``y0[b]`` to ``yf[b]`` over the horizon.

        Parameters
        ----------
        y0, yf : (B, N) and (B, observation_dim) arrays, tensors or nested lists
            Start states and targets (the target is a state on every system but one that
            observes less, `dynamics.ControlSystem.observe`; the model conditions on
            ``observe(y0)``).
        execution : "open-loop" | "closed-loop" | None
            Overrides the configured execution for this call.
        guidance_scale : float | None
            Overrides the configured λ for this call.
        seed : int | None
            Seed of the sampling noise (default: derived from the model seed, so a call is
            reproducible regardless of earlier calls).
        plant : dynamics.Plant | dynamics.ControlSystem | None
            What closed-loop execution runs in (default: the system the model was built
            with; same N, M, T). A `dynamics.Plant` adds noise, mismatch or an impulse; row b
            of the batch is its task b. Open loop ignores it.

        Returns
        -------
        Plan
            ``u (B, T, M)`` the applied controls (float64); ``y_pred (B, T+1, N)`` the generated
            state plan, with ``y_pred[:, 0] = y0`` and ``y_pred[:, T] = yf`` exactly; ``info``
            with ``energy`` per task, ``status`` per task (``"ok"``; ``"diverged: …"`` /
            ``"failed: …"`` when closed-loop execution drives the plant or the inverse model to
            non-finite values (`sedc.execution.ClosedLoop`); ``"failed: …"`` for non-finite
            sampled controls or a start or target far outside the training data, whose
            controls are 0), ``execution``, ``guidance_scale``, timings in seconds
            (``sample_seconds``, ``execution_seconds``, ``plan_seconds``), for closed loop
            ``y_executed`` and ``target_loss`` (the measured final states), the training and
            GSF ``history``, ``simulated_trajectories`` (GSF's rollouts during `fit`) and
            ``parameters`` (`num_parameters`). Open loop never calls the system.
        """
        if not self.fitted:
            raise ValueError("SEDC.plan needs a trained model: call fit(data) or SEDC.load(folder) first")
        execution = check_execution(execution if execution is not None else self.config.execution)
        plant = dynamics.as_plant(plant, self.system) if execution == "closed-loop" else None
        if execution == "closed-loop" and not self.config.dsd:
            raise ValueError("closed-loop execution tracks the state plan with the inverse model and needs dsd=True")
        lam = self.config.guidance_scale if guidance_scale is None else float(guidance_scale)
        if not lam >= 0 or not np.isfinite(lam):
            raise ValueError(f"guidance_scale must be a finite number >= 0; got {guidance_scale!r}")
        x0, yf = check_tasks(self.system, y0, yf)
        y0 = np.asarray(self.system.observe(x0))  # what the model sees of the start (x0 itself but on the jellyfish)
        t0 = time.perf_counter()
        far = out_of_range(*(((a - self.stats["y_mean"].numpy()) / self.stats["y_std"].numpy()) for a in (y0, yf)))
        status = ["ok"] * y0.shape[0]
        for i in np.flatnonzero(far):
            status[i] = ("failed: the start or target lies more than 1000 standard deviations of the training states "
                         "from their mean, outside what the model can represent")
        y0s, yfs = np.where(far[:, None], self.stats["y_mean"].numpy(), y0), np.where(far[:, None], self.stats["y_mean"].numpy(), yf)
        x = self.sample(y0s, yfs, lam, self.seed + 1 if seed is None else seed)
        t1 = time.perf_counter()
        y_pred = self._state_plan(x, y0, yf)
        info: dict[str, Any] = {}
        if execution == "open-loop":
            u = self._open_loop_controls(x, self._state_plan(x, y0s, yfs))
        else:
            loop = ClosedLoop(plant, x0)
            with torch.no_grad():
                for t in range(self.T):
                    a = torch.as_tensor(np.asarray(self.system.observe(loop.y)), dtype=torch.float32, device=self.device)
                    b = torch.as_tensor(y_pred[:, t + 1], dtype=torch.float32, device=self.device)
                    u_t = self.inverse_controls(a, b).double().cpu().numpy()
                    u_t[far] = 0.0
                    loop.apply(u_t, t)
            u, y_exec = loop.result()
            status = [s if s != "ok" else ls for s, ls in zip(status, loop.status)]
            info["y_executed"] = y_exec
        t2 = time.perf_counter()
        bad = ~np.isfinite(u).all(axis=(1, 2))
        for i in np.flatnonzero(bad & ~far):
            status[i] = "failed: the sampler produced non-finite controls (the model is not trained well enough for this task)"
        u[bad | far] = 0.0
        if "y_executed" in info:
            from dynamics.metrics import target_loss

            info["target_loss"] = target_loss(np.asarray(self.system.observe(info["y_executed"][:, -1])), yf)
        info.update(
            energy=energy(u, self.system.dt, self.system.dx), status=status, execution=execution, guidance_scale=lam,
            sample_seconds=t1 - t0, execution_seconds=t2 - t1, plan_seconds=time.perf_counter() - t0,
            history=self.history, simulated_trajectories=self.simulated_trajectories, parameters=self.num_parameters(),
        )
        return Plan(u=u, y_pred=y_pred, info=info)

    # ------------------------------------------------------------------ shared training
    def _key_extras(self) -> dict[str, Any]:
        """What a subclass adds to its training keys (its method name and own settings)."""
        return {}

    def _key(self, exclude: tuple[str, ...]) -> str:
        cfg = {k: v for k, v in self.config.to_json().items() if k not in exclude}
        blob = {"system": self.system.name, "params": self.system.params, "preset": self.preset, "seed": self.seed,
                "config": cfg}
        extras = self._key_extras()
        return to_json_text({**extras, "sedc": blob} if extras else blob)

    def training_key(self) -> str:
        """What `fit` learns from given data: the system, preset, seed and every config field
        except `sedc.config.PLANNING_FIELDS` (GSF samples open loop with a fixed batch, so
        execution and ``plan_batch`` never reach the weights). Two models with equal keys
        trained on the same data hold identical weights, so one may `adopt` the other's (the
        harness trains ``sedc`` and ``sedc-cl`` once)."""
        return self._key(PLANNING_FIELDS)

    def initial_training_key(self) -> str:
        """The `training_key` of what `fit` holds after its initial training (round 0, before
        any GSF round): planning, sampling and GSF fields left out (round 0 reads none of them).
        Models with equal initial keys on the same data share their round-0 weights: the
        harness gives one model's round-0 copy (`initial_copy`) to the others, as the weights
        of ``sedc-no-gsf`` or as the ``start_from`` of `fit` for a model that differs only in
        how it samples (the additions experiment)."""
        return self._key(PLANNING_FIELDS + SAMPLING_FIELDS + GSF_FIELDS)

    def initial_copy(self) -> "SEDC":
        """A copy of this model as it is now, relabelled ``gsf_rounds = 0``: called from
        ``fit``'s ``on_round(0, model)``, it is the model that ``fit`` with ``gsf_rounds = 0``
        returns. Weights, statistics and history are copied; the training pool and the system
        are shared, not copied."""
        if not self.fitted:
            raise ValueError("initial_copy needs a fitted SEDC model (call it from fit's on_round(0, model))")
        memo = {id(self.system): self.system}
        if self.pool is not None:
            memo[id(self.pool)] = self.pool
        twin = copy.deepcopy(self, memo)
        twin.config = dataclasses.replace(self.config, gsf_rounds=0)
        twin.history["fit_seconds"] = self.history["train"].get("seconds", 0.0)
        twin.history["simulated_trajectories"] = 0
        twin.simulated_trajectories = 0
        return twin

    def _adopt_initial(self, other: "SEDC") -> None:
        """Round-0 weights, statistics and training history of ``other`` (see `fit`)."""
        if not isinstance(other, SEDC) or not other.fitted or other.history["gsf"]:
            raise ValueError("start_from needs a fitted SEDC model before its GSF rounds (an initial_copy)")
        if other.initial_training_key() != self.initial_training_key():
            raise ValueError("start_from needs a model with the same initial_training_key (system, preset, seed and "
                             "the fields of the initial training)")
        self.restore({k: v.detach().clone() for k, v in other.state().items()})
        self.stats = {k: v.clone() for k, v in other.stats.items()}
        self.actuation = other.actuation
        self._constraints_cache = None
        self.history["train"] = json.loads(json.dumps(other.history["train"]))

    def adopt(self, other: "SEDC") -> "SEDC":
        """Take the trained weights, statistics and history of ``other``, a fitted model with
        the same `training_key`; this model keeps its own planning settings. Returns ``self``."""
        if not isinstance(other, SEDC) or not other.fitted:
            raise ValueError("adopt needs a fitted SEDC model")
        if other.training_key() != self.training_key():
            raise ValueError("adopt needs a model with the same training_key (system, preset, seed and training fields)")
        self.restore({k: v.detach().clone() for k, v in other.state().items()})
        self.stats = {k: v.clone() for k, v in other.stats.items()}
        self.actuation = other.actuation
        self._constraints_cache = None
        self.history = json.loads(json.dumps(other.history))
        self.simulated_trajectories = other.simulated_trajectories
        self.pool = other.pool
        self.fitted = True
        return self

    # ------------------------------------------------------------------ save / load
    #: The ``method`` entry of config.json: None for SEDC's configurations, a peer's name for a
    #: subclass (a folder is loaded only by the class that wrote it).
    METHOD_TAG: str | None = None

    def _meta(self) -> dict[str, Any]:
        """config.json's content (`sedc.persistence`); a subclass adds its own settings."""
        meta = {
            "format": persistence.FORMAT, "system": {"name": self.system.name, "params": self.system.params},
            "state_dim": self.N, "control_dim": self.M, "horizon": self.T, "preset": self.preset,
            "seed": self.seed, "config": self.config.to_json(), "history": self.history,
        }
        if self.METHOD_TAG is not None:
            meta["method"] = self.METHOD_TAG
        return meta

    @classmethod
    def _from_meta(cls, system: dynamics.ControlSystem, meta: dict[str, Any]) -> "SEDC":
        """An untrained model of the saved configuration (a subclass adds its own settings)."""
        return cls(system, preset=meta["preset"], seed=meta["seed"], **meta["config"])

    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``config.json`` (system, config, seed, history, the weights' SHA-256) and
        ``model.safetensors`` (weights, normalization statistics, actuation structure) into
        ``folder``, each atomically (`sedc.persistence.save`)."""
        if not self.fitted:
            raise ValueError("SEDC.save needs a trained model: call fit(data) first")
        return persistence.save(self, folder)

    @classmethod
    def load(cls, folder: str | os.PathLike, system: dynamics.ControlSystem | None = None) -> "SEDC":
        """Rebuild a model written by `save` (`sedc.persistence.load`). ``system`` defaults to
        ``dynamics.make(name, **params)`` from config.json; a given system must match the saved
        name, parameters and shapes, else ValueError. Never unpickles."""
        return persistence.load(cls, folder, system)

    def __repr__(self) -> str:
        c = self.config
        return (f"SEDC({self.system.name}, preset={self.preset!r}, seed={self.seed}, dsd={c.dsd}, dmd={c.dmd}, "
                f"linear_only={c.linear_only}, inverse_model={c.inverse_model!r}, guidance={c.guidance!r}, "
                f"gsf_rounds={c.gsf_rounds}, execution={c.execution!r})")
