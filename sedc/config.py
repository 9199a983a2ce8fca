"""`SEDCConfig`: every setting of an SEDC model, a frozen dataclass saved as JSON.

Three presets fill it (`PRESETS`); keyword overrides replace single fields:

* ``smoke``: seconds; tiny networks and few steps, for tests and smoke runs.
* ``cpu``: minutes on a laptop CPU; sized for the kuramoto acceptance run (2000 trajectories,
  training including GSF within 15 minutes on two cores) and small enough for every system
  (pendulum with T = 128, burgers with N = M = 128).
* ``paper``: the seed paper's sizes (K = 128 diffusion steps, larger U-Nets, long training),
  meant for a GPU.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, fields
from typing import Any

#: The two execution modes (DESIGN section 5).
EXECUTIONS = ("open-loop", "closed-loop")
#: GSF filters: keep every simulated trajectory, or only those whose target loss lies at or
#: below the round's ``gsf_filter_quantile`` (AdaptDiffuser's self-evolution filter).
GSF_FILTERS = ("none", "target-quantile")
#: GSF validation sets: 'latest' (the current round's held-out generated trajectories: fine-tuning
#: runs while it fits the newest guided distribution better) or 'mixed' (held-out generated
#: trajectories of every round so far plus data trajectories, in the batches' proportion: in
#: the oscillator linear-check before the constraint projection existed, rounds 2 and 3 then
#: stopped at step 0 and J/J* went 1.57, 1.39, 1.39, 1.39).
GSF_VALIDATIONS = ("mixed", "latest")
#: Inverse-model architectures: 'auto' = 'conv' for a 1-D field system (`system.field`), else 'mlp'.
INVERSE_ARCHS = ("auto", "mlp", "conv")


@dataclass(frozen=True)
class SEDCConfig:
    """Settings of an `sedc.SEDC` model. Units: steps are optimiser steps, times in seconds."""

    dsd: bool = True
    """Decoupled state diffusion: diffuse the T+1 states only and recover controls with the inverse model; False diffuses [y, u] jointly."""
    dmd: bool = True
    """Dual-mode decomposition denoiser (O1 + O2); False uses one temporal U-Net conditioned on [y0, yf]."""
    linear_only: bool = False
    """With dmd=True, return only the linear mode O1 (the 'sedc-linear' ablation)."""
    dmd_width: int = 0
    """Width c of y_c = f_c([y0, yf]); 0 picks min(2N, 8, floor(sqrt(dmd_o2_budget / D))), D the diffused channels."""
    dmd_o2_budget: int = 1024
    """Upper bound on O2's output channels D * c^2 used by the automatic choice of c (keeps O2 small for large N)."""
    unet_base: int = 32
    """Base width of the temporal U-Nets; the levels have widths (1, 2, 4) x base."""
    unet_kernel: int = 5
    """Temporal kernel size of the U-Net convolutions (odd)."""
    diffusion_steps: int = 128
    """Number K of DDPM steps."""
    inverse_hidden: int = 256
    """Hidden width of the inverse dynamics model f_phi."""
    inverse_layers: int = 3
    """Hidden layers of the inverse model's feature trunk."""
    inverse_steps: int = 4000
    """Extra steps of the inverse model alone after the joint training (it is cheap next to the U-Nets and its error drives the target loss)."""
    inverse_batch: int = 2048
    """Transitions (y_t, y_t+1, u_t) per inverse-model step."""
    inverse_learning_rate: float = 1e-3
    """Adam learning rate of the inverse-model steps (cosine decay to 1 % of it)."""
    inverse_arch: str = "auto"
    """'mlp' (`sedc.InverseDynamics`, autoregressive over control components), 'conv' (`sedc.FieldInverseDynamics`, a convolution over the grid of a 1-D field system) or 'auto' (conv when `system.field`, else mlp)."""
    inverse_field_width: int = 16
    """Channels of the convolutional inverse model (inverse_arch 'conv')."""
    inverse_field_batch: int = 128
    """Transitions per inverse-model step of the convolutional inverse model (each holds N grid points), in place of inverse_batch."""
    train_steps: int = 4000
    """Optimiser steps of the initial training (diffusion and inverse model jointly)."""
    batch_size: int = 256
    """Trajectories per optimiser step (the inverse model sees all T transitions of each)."""
    learning_rate: float = 1e-3
    """Adam learning rate of the initial training (cosine decay to 5 % of it)."""
    grad_clip: float = 1.0
    """Gradient-norm clip of every optimiser step."""
    validation_fraction: float = 0.1
    """Fraction of the training trajectories held out for validation (early stopping in GSF, reported losses)."""
    guidance_scale: float = 1.0
    """Energy-guidance step lambda at planning; J enters divided by the training data's mean energy, so lambda is dimensionless."""
    guidance_steps: int = 2
    """Gradient steps on the clean-trajectory estimate per diffusion step (eq. 5 of sedc.diffusion), each with backtracking."""
    guidance_final_steps: int = 0
    """Gradient steps of eq. 5 at the last diffusion step k = 0, where no later denoising pulls the plan back; 0 means guidance_steps. Used with DSD on a fully actuated system, or when the plan is projected onto its transition constraints (`SEDC.final_guidance_steps` says why)."""
    consistency: bool = True
    """Project every clean estimate of a state plan onto the transition constraints learned from the data for the directions the controls cannot move (`sedc.consistency`); applies with DSD on a system that is not fully actuated, and lets the final guidance steps run there too."""
    least_norm: bool = True
    """With DSD on, drop the part of each recovered control that the plant cannot see: where the one-step input Jacobian ∂y_{t+1}/∂u_t has the same null space at every probe point (`SEDC.control_null_space`, e.g. rank_deficient's n = (1, −1)/√2), the inverse model's output u is replaced by (I − N Nᵀ) u. The states then follow unchanged and the energy cannot rise; it is the least-norm control for the transition. Joint diffusion (`dsd=False`) is left as it is, as in the paper's ablation, and so is `sedc.RDM`, which learns offline without the simulator probe."""
    gsf_rounds: int = 3
    """Rounds R of guided self-finetuning (0 disables GSF)."""
    gsf_samples: int = 500
    """Start/target pairs drawn from the pool and sampled with guidance per GSF round."""
    gsf_guidance_scale: float = 1.0
    """Guidance scale used when generating GSF trajectories."""
    gsf_max_steps: int = 1500
    """Most fine-tuning steps per GSF round."""
    gsf_eval_every: int = 100
    """Fine-tuning steps between validation checks."""
    gsf_patience: int = 3
    """Validation checks without improvement before a GSF round stops."""
    gsf_learning_rate: float = 3e-4
    """Adam learning rate of GSF fine-tuning."""
    gsf_new_fraction: float = 0.5
    """Share f of each fine-tuning batch drawn from the self-generated trajectories in GSF round 1 (the rest from the whole pool); round r draws f_r = 1 − (1 − f)^r (0.5, 0.75, 0.875, … for f = 0.5), so every round moves the fine-tuning target further towards the guided plans instead of re-fitting the same mixture (`SEDC.gsf_share`)."""
    gsf_validation: str = "latest"
    """Early-stopping set of GSF fine-tuning: 'mixed' or 'latest' (see `GSF_VALIDATIONS`)."""
    gsf_filter: str = "none"
    """Which simulated trajectories enter the pool: 'none' keeps all, 'target-quantile' keeps the best target losses."""
    gsf_filter_quantile: float = 0.5
    """Quantile of target loss accepted by the 'target-quantile' filter."""
    execution: str = "open-loop"
    """'open-loop' (u_t = f_phi(y_hat_t, y_hat_t+1), the paper's protocol) or 'closed-loop' (u_t = f_phi(y_t measured, y_hat_t+1))."""
    plan_batch: int = 512
    """Tasks sampled together in one call of the sampler."""
    device: str = "cpu"
    """Torch device of the networks ('cpu' or 'cuda')."""
    quiet: bool = False
    """Hide the tqdm progress bars."""

    def __post_init__(self) -> None:
        positive = ("unet_base", "diffusion_steps", "inverse_hidden", "inverse_layers", "batch_size",
                    "gsf_samples", "inverse_batch", "guidance_steps", "gsf_eval_every", "inverse_field_width", "inverse_field_batch", "gsf_patience", "plan_batch", "dmd_o2_budget")
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int; got {v!r}")
        for name in ("train_steps", "inverse_steps", "gsf_rounds", "gsf_max_steps", "dmd_width", "guidance_final_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be a non-negative int; got {v!r}")
        if self.unet_kernel % 2 != 1 or self.unet_kernel < 1:
            raise ValueError(f"unet_kernel must be odd and positive; got {self.unet_kernel!r}")
        for name in ("learning_rate", "inverse_learning_rate", "gsf_learning_rate", "grad_clip"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"{name} must be positive; got {getattr(self, name)!r}")
        for name in ("guidance_scale", "gsf_guidance_scale"):
            if not float(getattr(self, name)) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)!r}")
        for name in ("dsd", "dmd", "linear_only", "consistency", "least_norm", "quiet"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False; got {getattr(self, name)!r}")
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must lie in (0, 1); got {self.validation_fraction!r}")
        if not 0.0 <= self.gsf_new_fraction <= 1.0:
            raise ValueError(f"gsf_new_fraction must lie in [0, 1]; got {self.gsf_new_fraction!r}")
        if not 0.0 < self.gsf_filter_quantile <= 1.0:
            raise ValueError(f"gsf_filter_quantile must lie in (0, 1]; got {self.gsf_filter_quantile!r}")
        check_execution(self.execution)
        if self.inverse_arch not in INVERSE_ARCHS:
            raise ValueError(f"inverse_arch must be one of {INVERSE_ARCHS}; got {self.inverse_arch!r}")
        if self.gsf_validation not in GSF_VALIDATIONS:
            raise ValueError(f"gsf_validation must be one of {GSF_VALIDATIONS}; got {self.gsf_validation!r}")
        if self.gsf_filter not in GSF_FILTERS:
            raise ValueError(f"gsf_filter must be one of {GSF_FILTERS}; got {self.gsf_filter!r}")
        if self.linear_only and not self.dmd:
            raise ValueError("linear_only=True selects DMD's linear mode O1 and needs dmd=True")
        if self.execution == "closed-loop" and not self.dsd:
            raise ValueError("closed-loop execution tracks the state plan with the inverse model and needs dsd=True")

    def to_json(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, blob: dict[str, Any]) -> "SEDCConfig":
        """Rebuild from `to_json`'s dict; unknown keys raise ValueError."""
        _check_fields(blob)
        return cls(**blob)


def check_execution(execution: str) -> str:
    """Validate an execution mode name (see `EXECUTIONS`)."""
    if execution not in EXECUTIONS:
        raise ValueError(f"execution must be one of {EXECUTIONS}; got {execution!r}")
    return execution


def field_names() -> list[str]:
    """Names of every `SEDCConfig` field (the valid keyword overrides)."""
    return [f.name for f in fields(SEDCConfig)]


def _check_fields(overrides: dict[str, Any]) -> None:
    unknown = sorted(set(overrides) - set(field_names()))
    if unknown:
        raise ValueError(f"unknown SEDCConfig field(s) {', '.join(unknown)}; valid fields: {', '.join(field_names())}")


PRESETS: dict[str, dict[str, Any]] = {
    "smoke": dict(
        unet_base=8, diffusion_steps=8, inverse_hidden=32, inverse_layers=2, train_steps=30,
        inverse_steps=30, inverse_batch=256, guidance_steps=1,
        batch_size=32, gsf_rounds=1, gsf_samples=16, gsf_max_steps=10, gsf_eval_every=5,
        gsf_patience=1, plan_batch=64, dmd_o2_budget=256, quiet=True,
    ),
    "cpu": dict(
        unet_base=16, diffusion_steps=50, inverse_hidden=256, inverse_layers=3, train_steps=2500,
        inverse_steps=3000, inverse_batch=2048, batch_size=64, learning_rate=2e-3, guidance_scale=1.0,
        guidance_steps=4, guidance_final_steps=128, gsf_rounds=3, gsf_samples=300, gsf_guidance_scale=1.0, gsf_max_steps=400,
        gsf_eval_every=100, gsf_patience=2,
    ),
    "paper": dict(
        unet_base=64, diffusion_steps=128, inverse_hidden=512, inverse_layers=4, train_steps=100_000,
        inverse_steps=50_000, inverse_batch=8192, guidance_steps=4, guidance_final_steps=128, inverse_field_width=64,
        batch_size=256, learning_rate=2e-4, gsf_rounds=5, gsf_samples=2000, gsf_max_steps=20_000,
        gsf_eval_every=500, gsf_patience=5, gsf_learning_rate=1e-4,
    ),
}


def make_config(preset: str = "cpu", **overrides: Any) -> SEDCConfig:
    """Preset ``preset`` with ``overrides`` applied; unknown presets or fields raise ValueError."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    _check_fields(overrides)
    return SEDCConfig(**{**PRESETS[preset], **overrides})


def to_json_text(blob: dict[str, Any]) -> str:
    """Stable, human-readable JSON text."""
    return json.dumps(blob, indent=2, sort_keys=True)
