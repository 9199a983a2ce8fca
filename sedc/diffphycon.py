"""`DiffPhyCon`: diffusion physical-systems control with prior reweighting (Wei, Hu, Feng, Feng,
Du, Zhang, Wang, Wang, Ma, Wu, "DiffPhyCon: A Generative Approach to Control Complex Physical
Systems", NeurIPS 2024), with the shared face.

    model = DiffPhyCon(system, preset="cpu", seed=0)   # any SEDCConfig field, prior_beta, prior_schedule
    model.fit(system.dataset(2000, seed=0))            # joint model p(y, u), then the prior p(u | y0, yf)
    plan = model.plan(y0, yf)                          # Plan(u (B,T,M), y_pred (B,T+1,N), info)

Two diffusion models, both x0-predicting DDPMs on standardized trajectories (`sedc.diffusion`):

* the joint model p(y, u | y0, yf): `sedc.SEDC` with ``dsd=False, dmd=False, gsf_rounds=0``
  (the ``diffuser`` configuration), one temporal U-Net on x = [y, u] (B, T+1, N+M), the control
  channel zero-padded at t = T; trained exactly as ``diffuser`` is (same seed, same weights);
* the prior p(u | y0, yf): a second temporal U-Net (`sedc.SingleDenoiser`, the same size) on the
  control channels only, conditioned on [y0, yf]. The released code trains its prior on the
  joint layout with the intermediate states zeroed, "p(w | u0, uT)"; here the U-Net sees only
  the control channels and the condition carries y0 and yf, the same information. Loss:
  ‖u0 − D_prior(u^k, k, [y0, yf])‖² over t < T, with the batches, step count and learning rate
  of the joint model's training (its own seeded stream).

Sampling (DDPM ancestral, `sedc.diffusion.p_sample_loop`) with the prior reweighting of the
paper (Sec. 3.3): sample from p(y, u) p(u)^{β−1}, i.e. on the control channels

    ε = ε_joint − (1 − β) η_k ε_prior,      ε_· = (x^k − √ᾱ_k x̂0_·) / √(1 − ᾱ_k),

converted back to the clean estimate the sampler uses, x̂0 = (x^k − √(1 − ᾱ_k) ε) / √ᾱ_k,
which is exactly

    x̂0[u] = x̂0_joint[u] + (1 − β) η_k (x^k[u] / √ᾱ_k − x̂0_prior),     x̂0[y] = x̂0_joint[y].

At β = 1 the added term is 0 · (finite) = 0, so the samples are bit-for-bit those of the plain
joint model on the same noise. β (``prior_beta``): the released Burgers scripts use 1.5 (full
observation, partial control), 2.5 (partial observation, full control) and 0.9 (partial both);
the systems here are fully observed, so the default is the fully observed setting's 1.5.
η_k (``prior_schedule``): the released code's ``w_scheduler sigmoid_flip``, the betas of a
1000-step sigmoid schedule (start −3, end 3, τ = 1) read backwards, η = β^sig_{999 − t}, here at
the same fraction of the chain, t = round(k · 999 / (K − 1)): ≈ 3e-4 at the noisiest step,
rising to 0.999 at the last; ``"constant"`` gives η_k = 1 (the paper's formula as written).

Conditioning and guidance: y0 and yf are inpainted into x at every step (the released code's
``is_condition_u0`` and ``is_condition_uT``), and the energy guidance is SEDC's, on the clean
estimate, x̂0 ← x̂0 − λ ∇J(u(x̂0)) / J_data (eq. 5 of `sedc.diffusion`); the target term of
DiffPhyCon's objective vanishes because yf is inpainted. Controls are read from the generated
u channels, open loop. `fit` never calls the simulator.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, fields
from typing import Any, Callable

import numpy as np
import torch

import dynamics
from dynamics import Trajectories

from .config import resolve_size
from .denoiser import SingleDenoiser
from .model import SEDC
from .rdm import _derived_seed, _split_overrides
from .training import optimise

#: The two weight schedules η_k of the prior term.
PRIOR_SCHEDULES = ("sigmoid-flip", "constant")


@dataclass(frozen=True)
class DiffPhyConConfig:
    """Settings of DiffPhyCon's prior reweighting (the networks' settings are `sedc.SEDCConfig` fields)."""

    prior_beta: float = 1.5
    """β of ε = ε_joint − (1 − β) η_k ε_prior; 1 is the plain joint model (released Burgers scripts: 1.5 full observation, 2.5 and 0.9 partial)."""
    prior_schedule: str = "sigmoid-flip"
    """η_k: 'sigmoid-flip' (the released code's w_scheduler) or 'constant' (η_k = 1)."""

    def __post_init__(self) -> None:
        if isinstance(self.prior_beta, bool) or not isinstance(self.prior_beta, (int, float)) or not math.isfinite(self.prior_beta):
            raise ValueError(f"prior_beta must be a finite number; got {self.prior_beta!r}")
        object.__setattr__(self, "prior_beta", float(self.prior_beta))
        if self.prior_schedule not in PRIOR_SCHEDULES:
            raise ValueError(f"prior_schedule must be one of {PRIOR_SCHEDULES}; got {self.prior_schedule!r}")

    def to_json(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, blob: dict[str, Any]) -> "DiffPhyConConfig":
        """Rebuild from `to_json`'s dict; unknown keys raise ValueError."""
        unknown = sorted(set(blob) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown DiffPhyConConfig field(s) {', '.join(unknown)}; valid fields: prior_beta, prior_schedule")
        return cls(**blob)


#: Names of every `DiffPhyConConfig` field.
DIFFPHYCON_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(DiffPhyConConfig))
_FIXED = {"dsd": False, "dmd": False, "linear_only": False, "gsf_rounds": 0, "execution": "open-loop"}


def prior_weight_schedule(K: int, kind: str = "sigmoid-flip") -> torch.Tensor:
    """η_k for k = 0..K−1, ``(K,)`` float64 (see the module docstring): ``"sigmoid-flip"``
    reads the betas of a 1000-step sigmoid schedule (start −3, end 3, τ = 1) backwards at
    t = round(k · 999 / (K − 1)); ``"constant"`` is all ones."""
    if kind not in PRIOR_SCHEDULES:
        raise ValueError(f"prior_schedule must be one of {PRIOR_SCHEDULES}; got {kind!r}")
    if kind == "constant":
        return torch.ones(K, dtype=torch.float64)
    n, start, end, tau = 1000, -3.0, 3.0, 1.0
    s = torch.linspace(0, 1, n + 1, dtype=torch.float64)
    v_start, v_end = (torch.sigmoid(torch.tensor(v / tau, dtype=torch.float64)) for v in (start, end))
    abar = (-torch.sigmoid((s * (end - start) + start) / tau) + v_end) / (v_end - v_start)
    betas = (1 - abar[1:] / abar[:-1]).clamp(0, 0.999)
    t = torch.round(torch.arange(K, dtype=torch.float64) * (n - 1) / max(K - 1, 1)).long()
    return betas[n - 1 - t]


class DiffPhyCon(SEDC):
    """DiffPhyCon: joint state-control diffusion with a control prior and prior reweighting
    (see the module docstring).

    Parameters
    ----------
    system : dynamics.ControlSystem
    preset : {"smoke", "cpu", "paper"}
        Base configuration of both networks (`sedc.config.PRESETS`).
    seed : int
        Seeds both networks' initialisation and training, and the sampling noise.
    **overrides
        `SEDCConfig` fields (except the fixed ``dsd=False, dmd=False, linear_only=False,
        gsf_rounds=0, execution="open-loop"``), ``prior_beta`` and ``prior_schedule``.
    """

    #: `SEDCConfig` fields this peer fixes (an override that contradicts one raises ValueError).
    FIXED = _FIXED

    def __init__(self, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0, **overrides: Any) -> None:
        base, mine = _split_overrides(overrides, DIFFPHYCON_FIELDS, _FIXED, "DiffPhyCon")
        super().__init__(system, preset=preset, seed=seed, **base)
        self.dpc = DiffPhyConConfig(**mine)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(_derived_seed(self.seed, 31))
            cfg = self.config
            self.prior = SingleDenoiser(self.M, self.N, self.unet_base, cfg.unet_kernel, cfg.time_embedding,
                                        resolve_size(cfg.cond_embedding, self.N, self.channels)).to(self.device)

    METHOD_TAG = "diffphycon"

    def modules(self) -> list[torch.nn.Module]:
        """The joint model and the prior."""
        return [*super().modules(), self.prior]

    def num_parameters(self) -> dict[str, int]:
        """Trainable parameters: ``{"denoiser", "prior", "inverse", "total"}``."""
        base = super().num_parameters()
        prior = sum(p.numel() for p in self.prior.parameters() if p.requires_grad)
        return {"denoiser": base["denoiser"], "prior": prior, "inverse": base["inverse"], "total": base["total"] + prior}

    # ------------------------------------------------------------------ training
    def _prior_losses(self, y: torch.Tensor, u: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(prior loss, 0)``: ‖u0 − D_prior(u^k, k, [y0, yf])‖² over t < T (standardized), u^k
        = q_sample(u0, k, ε) with the control part of the batch's noise."""
        x0 = self._encode(y, u)
        u0 = x0[..., self.N:]
        cond = torch.cat([x0[:, 0, : self.N], x0[:, -1, : self.N]], dim=-1)
        u_hat = self.prior(self.schedule.q_sample(u0, k, noise[..., self.N:]), k, cond)
        return ((u_hat - u0)[:, :-1] ** 2).mean(), torch.zeros((), device=self.device)

    def fit(self, data: Trajectories, on_round: Callable[[int, "SEDC"], None] | None = None) -> "DiffPhyCon":
        """Train the joint model (`SEDC.fit` with the ``diffuser`` settings), then the prior on
        the same training split (``train_steps`` Adam steps, cosine decay); no simulator.
        Returns ``self``."""
        super().fit(data, on_round)
        cfg = self.config
        t0 = time.perf_counter()
        train, val = self._split(self._check_data(data))
        gen = torch.Generator(device=self.device).manual_seed(_derived_seed(self.seed, 32))
        B = min(cfg.batch_size, len(train))

        def pick(g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
            idx = torch.randint(0, len(train), (B,), generator=g, device=self.device).cpu().numpy()
            return self.batch(train, idx)

        out = optimise(self, pick, cfg.train_steps, cfg.learning_rate, gen, f"DiffPhyCon prior {self.system.name}",
                       losses=self._prior_losses, params=list(self.prior.parameters()), schedule=cfg.lr_schedule)
        self.history["prior"] = {"steps": out["steps"], "val_loss": self._prior_validation(val),
                                 "seconds": time.perf_counter() - t0}
        self.history["fit_seconds"] = self.history.get("fit_seconds", 0.0) + time.perf_counter() - t0
        return self

    def _prior_validation(self, val: Trajectories) -> float:
        """Mean prior loss on up to 1024 held-out trajectories, fixed steps and noise."""
        gen = torch.Generator(device=self.device).manual_seed(_derived_seed(self.seed, 33))
        val = val[: min(len(val), 1024)]
        with torch.no_grad():
            y, u = self.batch(val, np.arange(len(val)))
            k, noise = self.draw(gen, len(val))
            return float(self._prior_losses(y, u, k, noise)[0])

    # ------------------------------------------------------------------ sampling
    def _denoise_fn(self, cond: torch.Tensor) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        """The reweighted clean estimate of the module docstring: on the control channels
        x̂0 = x̂0_joint + (1 − β) η_k (x^k / √ᾱ_k − x̂0_prior), the states as the joint model has them;
        ``(x^k (B, T+1, N+M), k (B,)) -> (B, T+1, N+M)``."""
        N = self.N
        w = ((1.0 - self.dpc.prior_beta) * prior_weight_schedule(self.schedule.K, self.dpc.prior_schedule)).to(
            device=self.device, dtype=torch.float32)
        sqrt_ab = self.schedule.alphas_cumprod.sqrt()

        def denoise(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            x0 = self.denoiser(x, k, cond)
            u_prior = self.prior(x[..., N:], k, cond)
            c, a = w[k].view(-1, 1, 1), sqrt_ab[k].view(-1, 1, 1)
            out = x0.clone()
            out[..., N:] = x0[..., N:] + c * (x[..., N:] / a - u_prior)
            return out

        return denoise

    # ------------------------------------------------------------------ shared training, save / load
    def state(self) -> dict[str, torch.Tensor]:
        """`SEDC.state` plus the prior's weights (``"prior.…"``)."""
        return {**super().state(), **{f"prior.{k}": v for k, v in self.prior.state_dict().items()}}

    def restore(self, state: dict[str, torch.Tensor]) -> None:
        """Load weights written by `state`."""
        super().restore(state)
        self.prior.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("prior.")})

    def _key_extras(self) -> dict[str, Any]:
        """The method (β and η only change sampling, so a β sweep may share one training)."""
        return {"method": "diffphycon"}

    def adopt(self, other: "SEDC") -> "DiffPhyCon":
        """Take the joint and prior weights, statistics and history of a fitted DiffPhyCon with
        the same `training_key`; this model keeps its β and η. Returns ``self``."""
        if not isinstance(other, DiffPhyCon):
            raise ValueError("DiffPhyCon.adopt needs a fitted DiffPhyCon model")
        return super().adopt(other)

    def _meta(self) -> dict[str, Any]:
        return {**super()._meta(), "diffphycon": self.dpc.to_json()}

    @classmethod
    def _from_meta(cls, system: dynamics.ControlSystem, meta: dict[str, Any]) -> "DiffPhyCon":
        return cls(system, preset=meta["preset"], seed=meta["seed"], **meta["config"], **meta["diffphycon"])

    def __repr__(self) -> str:
        return f"DiffPhyCon({self.system.name}, preset={self.preset!r}, seed={self.seed}, {self.dpc})"
