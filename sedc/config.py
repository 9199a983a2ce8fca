"""`SEDCConfig`: every setting of an SEDC model, a frozen dataclass saved as JSON.

Three presets fill it (`PRESETS`); keyword overrides replace single fields:

* ``smoke``: seconds; tiny networks and few steps, for tests and smoke runs.
* ``cpu``: the toolkit's sizes for a CPU for every system (pendulum with
  T = 128, burgers with N = M = 128).
* ``paper``: the seed paper's sizes (Appendix C): U-Net widths {1, 2, 4} × D (D the diffused
  channels per time step, N with DSD), time embedding 32, condition embedding N, batch 32,
  K = 128 diffusion steps, Adam with a step decay ×0.1, inverse model with 64 hidden units, and
  its long training; meant for a GPU.

Presets fix sizes and budgets, and a preset can give a system its own budget
(`SYSTEM_BUDGETS`: preset ``cpu`` trains kuramoto and the pendulum with shorter budgets and samples
kuramoto, the pendulum and burgers with 10 strided steps; docs/benchmarks.md gives what
`bench/speed.py` measured for each); the *method* (`sedc.METHODS`) fixes what the model does. The toolkit's additions to the
published method are named switches here (`sedc.methods.PAPER_VALUES` says which fields each one
owns): the inverse model (``inverse_model``), the guidance form
(``guidance``), the final guidance steps (``guidance_final_steps``), the consistency projection
(``consistency``), least-norm controls (``least_norm``) and GSF's batch mixture and early
stopping (``gsf_new_fraction``, ``gsf_validation``). ``sedc-paper`` turns all of them off.

Sizes that depend on the system are written symbolically and resolved when a model is built
(`resolve_size`): ``"N"`` is the state dimension, ``"D"`` the diffused channels per time step
(N with DSD, N + M for joint diffusion).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, fields
from typing import Any

#: The two execution modes (DESIGN section 5).
EXECUTIONS = ("open-loop", "closed-loop")
#: GSF filters: keep every simulated trajectory, or only those whose target loss lies at or
#: below the round's ``gsf_filter_quantile`` (AdaptDiffuser's self-evolution filter).
GSF_FILTERS = ("none", "target-quantile")
#: GSF validation sets: 'latest' (the current round's held-out generated trajectories: fine-tuning
#: runs while it fits the newest guided distribution better) or 'mixed' (held-out generated
#: trajectories of every round so far plus data trajectories, in the batches' proportion).
GSF_VALIDATIONS = ("mixed", "latest")
#: Inverse models: 'ar-mlp' (the paper's autoregressive MLP on the standardized pair
#: (y_t, y_{t+1})), 'features' (transition features, a closed-form least-squares part and an
#: autoregressive MLP on the residual, `sedc.inverse`), 'field-conv' (a convolution over the grid
#: of a 1-D field system), 'frame-conv' (a 2-D convolution over an observed image frame,
#: ``system.frames``: the jellyfish) and 'auto' ('frame-conv' for a system with frames,
#: 'field-conv' for a 1-D field system, else 'features'; `sedc.inverse.resolve_inverse_model`).
INVERSE_MODELS = ("auto", "ar-mlp", "features", "field-conv", "frame-conv")
#: Activations of the 'features' inverse model (`SEDCConfig.inverse_activation`).
INVERSE_ACTIVATIONS = ("relu", "silu")
#: Guidance forms: 'paper' shifts the posterior mean, μ ← μ − λ Σ_k ∇_{x^k} J(f_φ(x̂0(x^k)))
#: (the seed paper's guided mean); 'x0-fista' takes accelerated gradient steps on the clean
#: estimate x̂0 before the posterior (`sedc.guidance.AcceleratedDescent`).
GUIDANCES = ("paper", "x0-fista")
#: Optimisers of the final guidance steps (``guidance_final_method``): 'fista' (the accelerated
#: descent of the earlier steps, `sedc.guidance.AcceleratedDescent`) or 'lbfgs' (per-sample
#: L-BFGS on the same feasible set, `sedc.guidance.LimitedMemoryBFGS`).
FINAL_METHODS = ("fista", "lbfgs")
#: Learning-rate schedules of the initial training: 'cosine' (to 5 % of the rate) or 'step'
#: (×0.1 at half the steps: the paper's "step decay ×0.1"; it does not say when).
LR_SCHEDULES = ("cosine", "step")
#: Symbolic sizes (`resolve_size`).
SIZE_SYMBOLS = ("N", "D")


@dataclass(frozen=True)
class SEDCConfig:
    """Settings of an `sedc.SEDC` model. Units: steps are optimiser steps, times in seconds."""

    # ------------------------------------------------------------------ structure
    dsd: bool = True
    """Decoupled state diffusion: diffuse the T+1 states only and recover controls with the inverse model; False diffuses [y, u] jointly."""
    dmd: bool = True
    """Dual-mode decomposition denoiser (O1 + O2); False uses one temporal U-Net conditioned on [y0, yf]."""
    linear_only: bool = False
    """With dmd=True, return only the linear mode O1 (the 'sedc-linear' ablation)."""
    dmd_width: int | str = 0
    """Width c of y_c = f_c([y0, yf]): a positive int, 'N' (the paper's condition embedding of width N, at most floor(sqrt(dmd_o2_budget / D)) so that O2 stays bounded), or 0 for the toolkit's min(2N, 8, floor(sqrt(dmd_o2_budget / D)))."""
    dmd_o2_budget: int = 1024
    """Upper bound on O2's output channels D * c^2 used by the automatic choices of c (keeps O2 small for large N)."""
    unet_base: int | str = 32
    """Base width of the temporal U-Nets (levels (1, 2, 4) x base): a positive int or 'D' (the paper's widths {1, 2, 4} x D)."""
    unet_kernel: int = 5
    """Temporal kernel size of the U-Net convolutions (odd)."""
    time_embedding: int = 0
    """Width of the diffusion-step embedding (sinusoidal features and MLP output); 0: the toolkit's base features embedded to 4 x base."""
    cond_embedding: int | str = 0
    """Hidden width of the single U-Net's condition MLP on [y0, yf]: a positive int, 'N' (the paper's), or 0 for the step embedding's width."""
    diffusion_steps: int = 128
    """Number K of DDPM steps."""
    # ------------------------------------------------------------------ inverse model
    inverse_model: str = "auto"
    """Inverse dynamics model f_phi: one of `INVERSE_MODELS` (the toolkit's addition is 'features' / 'field-conv' / 'frame-conv'; the paper's is 'ar-mlp'; 'auto' picks by the system, `sedc.inverse.resolve_inverse_model`)."""
    inverse_hidden: int = 256
    """Hidden width of the MLP inverse models ('ar-mlp', 'features')."""
    inverse_layers: int = 3
    """Hidden layers of the MLP inverse models' trunk."""
    inverse_activation: str = "silu"
    """Activation of the toolkit's 'features' inverse model: 'silu' (x·sigmoid(x), whose units cannot die) or 'relu' (`sedc.InverseDynamics`; the README's SiLU-against-ReLU table compares them). The paper's 'ar-mlp' is ReLU."""
    inverse_steps: int = 4000
    """Extra steps of the inverse model alone after the joint training (the toolkit's; the paper trains it jointly only, 0)."""
    inverse_batch: int = 2048
    """Transitions (y_t, y_t+1, u_t) per inverse-model step."""
    inverse_learning_rate: float = 1e-3
    """Adam learning rate of the inverse-model steps (cosine decay to 1 % of it)."""
    inverse_field_width: int = 16
    """Channels of the convolutional inverse models ('field-conv'; 'frame-conv' doubles them at each of its three strides)."""
    inverse_field_batch: int = 128
    """Transitions per inverse-model step of the convolutional inverse models (each holds a whole field or frame), in place of inverse_batch; in the joint and GSF steps, the ⌈inverse_field_batch / T⌉ of each batch's trajectories that their loss takes, spread over the batch (`SEDC.losses`)."""
    # ------------------------------------------------------------------ training
    train_steps: int = 4000
    """Optimiser steps of the initial training (diffusion and inverse model jointly)."""
    batch_size: int = 256
    """Trajectories per optimiser step (the inverse model sees all T transitions of each)."""
    learning_rate: float = 1e-3
    """Adam learning rate of the initial training."""
    lr_schedule: str = "cosine"
    """Learning-rate schedule of the initial training: one of `LR_SCHEDULES`."""
    grad_clip: float = 1.0
    """Gradient-norm clip of every optimiser step."""
    validation_fraction: float = 0.1
    """Fraction of the training trajectories held out for validation (early stopping in GSF, reported losses)."""
    # ------------------------------------------------------------------ sampling
    guidance: str = "x0-fista"
    """Guidance form: one of `GUIDANCES` ('paper' is the published mean shift)."""
    guidance_scale: float = 1.0
    """Energy-guidance scale lambda at planning; J enters divided by the training data's mean energy, so lambda is dimensionless."""
    guidance_steps: int = 2
    """'x0-fista': accelerated gradient steps on the clean estimate per diffusion step (`sedc.guidance`); unused by 'paper' (one mean shift per step)."""
    guidance_final_steps: int = 0
    """'x0-fista': descent steps (L-BFGS: most iterations) at the last diffusion step k = 0, where no later denoising pulls the plan back; 0 means guidance_steps (no final steps). Used where the plan stays dynamically feasible while they move it (`SEDC.final_guidance_steps`)."""
    guidance_final_method: str = "fista"
    """'x0-fista' with final steps: their optimiser, one of `FINAL_METHODS` (guidance_final_steps counts its iterations)."""
    guidance_final_only: bool = False
    """'x0-fista' with final steps: sample the denoising steps k > 0 unguided and minimise the energy only at k = 0 (where final steps do not apply, every step stays guided)."""
    sampling_steps: int = 0
    """Diffusion steps the sampler runs (planning and GSF): 0 all K, else that many of them, evenly spaced (`sedc.Schedule.respaced`); RDM's replanning keeps all K."""
    consistency: bool = True
    """Project every clean estimate of a state plan onto the transition constraints learned from the data for the directions the controls cannot move (`sedc.consistency`); applies on a system that the data show not to be fully actuated."""
    least_norm: bool = True
    """Drop the part of each recovered control that the plant cannot see: where the data show a constant null space N of the one-step input map (`sedc.actuation`, e.g. rank_deficient's n = (1, −1)/√2), controls u become (I − N Nᵀ) u, leaving every transition unchanged and the energy no higher."""
    # ------------------------------------------------------------------ GSF
    gsf_rounds: int = 3
    """Rounds R of guided self-finetuning (0 disables GSF)."""
    gsf_samples: int = 500
    """Start/target pairs drawn from the pool and sampled with guidance per GSF round."""
    gsf_guidance_scale: float = 1.0
    """Guidance scale used when generating GSF trajectories."""
    gsf_max_steps: int = 1500
    """Most fine-tuning steps per GSF round."""
    gsf_eval_every: int = 100
    """Fine-tuning steps between validation checks (the last step of a round is checked too)."""
    gsf_patience: int = 3
    """Validation checks without improvement before a GSF round stops."""
    gsf_learning_rate: float = 5e-5
    """Adam learning rate of GSF fine-tuning (constant): the presets set it to the rate the initial training's schedule ends at, so fine-tuning goes on where training stopped (from a larger rate Adam's first steps undo part of the training, and early stopping then rejects the round)."""
    gsf_new_fraction: float = 0.5
    """Share f of each fine-tuning batch drawn from the self-generated trajectories in GSF round 1 (the rest from the whole pool); round r draws f_r = 1 − (1 − f)^r (`sedc.gsf.generated_share`). 0: batches drawn uniformly from the augmented pool (Algorithm 1)."""
    gsf_validation: str = "latest"
    """Early-stopping set of GSF fine-tuning: 'mixed' or 'latest' (see `GSF_VALIDATIONS`)."""
    gsf_filter: str = "none"
    """Which simulated trajectories enter the pool: 'none' keeps all, 'target-quantile' keeps the best target losses."""
    gsf_filter_quantile: float = 0.5
    """Quantile of target loss accepted by the 'target-quantile' filter."""
    # ------------------------------------------------------------------ planning
    execution: str = "open-loop"
    """'open-loop' (u_t = f_phi(y_hat_t, y_hat_t+1), the paper's protocol) or 'closed-loop' (u_t = f_phi(y_t measured, y_hat_t+1))."""
    plan_batch: int = 512
    """Tasks sampled together in one call of the sampler (planning only: GSF samples in batches of `sedc.gsf.GSF_BATCH`)."""
    device: str = "cpu"
    """Torch device of the networks ('cpu' or 'cuda')."""
    quiet: bool = False
    """Hide the tqdm progress bars."""

    def __post_init__(self) -> None:
        positive = ("diffusion_steps", "inverse_hidden", "inverse_layers", "batch_size", "gsf_samples", "inverse_batch",
                    "guidance_steps", "gsf_eval_every", "inverse_field_width", "inverse_field_batch", "gsf_patience",
                    "plan_batch", "dmd_o2_budget")
        for name in positive:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int; got {v!r}")
        for name in ("train_steps", "inverse_steps", "gsf_rounds", "gsf_max_steps", "guidance_final_steps", "time_embedding",
                     "sampling_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be a non-negative int; got {v!r}")
        _check_size("unet_base", self.unet_base, ("D",), zero=False)
        _check_size("dmd_width", self.dmd_width, ("N",), zero=True)
        _check_size("cond_embedding", self.cond_embedding, ("N",), zero=True)
        if self.time_embedding % 2:
            raise ValueError(f"time_embedding must be even (sin and cos features); got {self.time_embedding!r}")
        if self.unet_kernel % 2 != 1 or self.unet_kernel < 1:
            raise ValueError(f"unet_kernel must be odd and positive; got {self.unet_kernel!r}")
        for name in ("learning_rate", "inverse_learning_rate", "gsf_learning_rate", "grad_clip"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number; got {v!r}")
        for name in ("guidance_scale", "gsf_guidance_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0; got {v!r}")
        for name in ("dsd", "dmd", "linear_only", "consistency", "least_norm", "quiet", "guidance_final_only"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False; got {getattr(self, name)!r}")
        if not 0.0 < self.validation_fraction < 1.0:
            raise ValueError(f"validation_fraction must lie in (0, 1); got {self.validation_fraction!r}")
        if not 0.0 <= self.gsf_new_fraction <= 1.0:
            raise ValueError(f"gsf_new_fraction must lie in [0, 1]; got {self.gsf_new_fraction!r}")
        if not 0.0 < self.gsf_filter_quantile <= 1.0:
            raise ValueError(f"gsf_filter_quantile must lie in (0, 1]; got {self.gsf_filter_quantile!r}")
        if self.sampling_steps == 1 or self.sampling_steps > self.diffusion_steps:
            raise ValueError(f"sampling_steps must be 0 (all) or lie in [2, diffusion_steps = {self.diffusion_steps}]; "
                             f"got {self.sampling_steps!r}")
        check_execution(self.execution)
        for name, allowed in (("inverse_model", INVERSE_MODELS), ("inverse_activation", INVERSE_ACTIVATIONS), ("guidance", GUIDANCES), ("lr_schedule", LR_SCHEDULES),
                              ("guidance_final_method", FINAL_METHODS),
                              ("gsf_validation", GSF_VALIDATIONS), ("gsf_filter", GSF_FILTERS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}; got {getattr(self, name)!r}")
        if not isinstance(self.device, str) or not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'cpu' or 'cuda[:i]'; got {self.device!r}")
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


def _check_size(name: str, value: Any, symbols: tuple[str, ...], zero: bool) -> None:
    if isinstance(value, str):
        if value not in symbols:
            raise ValueError(f"{name} must be a positive int{' or 0' if zero else ''} or one of {symbols}; got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < (0 if zero else 1):
        raise ValueError(f"{name} must be a {'non-negative' if zero else 'positive'} int or one of {symbols}; got {value!r}")


#: Largest width that the size symbols "N" and "D" resolve to: burgers' D = 256 under joint
#: diffusion (N = M = 128), the largest of the vector cards, so that the paper's sizes
#: ({1, 2, 4} × D, condition embedding N) stay as published on every card but the jellyfish,
#: whose 3 073 observed components would make 12 292-channel convolutions (3 GB of weights).
SIZE_CAP = 256


def resolve_size(value: int | str, state_dim: int, channels: int) -> int:
    """A size field's value for a system: ints as they are, ``"N"`` the state (observation)
    dimension, ``"D"`` the diffused channels per time step, each at most `SIZE_CAP`."""
    if value == "N":
        return min(int(state_dim), SIZE_CAP)
    if value == "D":
        return min(int(channels), SIZE_CAP)
    return int(value)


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


#: Fields that never change what `fit` learns: planning settings (GSF always samples open loop,
#: in batches of `sedc.gsf.GSF_BATCH`, with ``gsf_guidance_scale``) and presentation.
PLANNING_FIELDS = ("execution", "guidance_scale", "plan_batch", "quiet")
#: Fields that change how plans are sampled, and so what GSF learns, but not the initial
#: training (round 0): models that differ only here share their round-0 weights.
SAMPLING_FIELDS = ("guidance", "guidance_steps", "guidance_final_steps", "guidance_final_method", "guidance_final_only",
                   "sampling_steps", "consistency", "least_norm")
#: GSF's own fields (round 0 does not read them).
GSF_FIELDS = tuple(f for f in field_names() if f.startswith("gsf_"))

#: The seed paper's sizes (preset ``paper`` and method ``sedc-paper``; Appendix C): U-Net widths
#: {1, 2, 4} × D, time embedding 32, condition embedding N, batch 32, K = 128, Adam with step
#: decay ×0.1, and sampling that runs all K steps. Its learning rate is not given: 1e-3 (Adam's
#: default) is the decision.
PAPER_SIZES: dict[str, Any] = dict(
    unet_base="D", time_embedding=32, cond_embedding="N", dmd_width="N", diffusion_steps=128, batch_size=32,
    lr_schedule="step", learning_rate=1e-3, sampling_steps=0,
)
#: The paper's inverse model: an autoregressive MLP with 64 hidden units (two hidden layers:
#: the paper gives the width, not the depth), trained jointly with the denoiser only.
PAPER_INVERSE: dict[str, Any] = dict(inverse_model="ar-mlp", inverse_hidden=64, inverse_layers=2, inverse_steps=0)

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
        guidance_steps=4, guidance_final_steps=128, guidance_final_method="lbfgs", guidance_final_only=True, gsf_rounds=3,
        gsf_samples=300, gsf_guidance_scale=1.0, gsf_max_steps=400,
        gsf_eval_every=100, gsf_patience=2, gsf_learning_rate=1e-4,
    ),
    "paper": dict(
        **PAPER_SIZES, inverse_hidden=64, inverse_layers=2, train_steps=100_000, inverse_steps=50_000, inverse_batch=8192,
        guidance_steps=4, guidance_final_steps=128, inverse_field_width=64, dmd_o2_budget=8192,
        gsf_rounds=5, gsf_samples=2000, gsf_max_steps=20_000, gsf_eval_every=500, gsf_patience=5, gsf_learning_rate=1e-4,
    ),
}


#: Budgets of a preset for one system, by preset and system name, on top of the preset's own
#: (`make_config` with ``system``). Preset ``cpu`` trains kuramoto and the pendulum for 1000
#: diffusion and 500 inverse-model steps and fine-tunes each GSF round for at most 100 steps on
#: 200 plans, and samples every system here with 10 of K's steps (`SEDCConfig.sampling_steps`);
#: burgers keeps the preset's training and takes 150 plans per round. What each entry gives up
#: against the full preset, as `bench/speed.py` measured it on 50 tasks, is in docs/benchmarks.md;
#: a system without an entry (swing39, the
#: oscillators, rank_deficient, nonaffine_mimo, the jellyfish, any new one) trains on the preset
#: as it stands. Pass the preset's values as overrides to train on its full budget.
SYSTEM_BUDGETS: dict[str, dict[str, dict[str, Any]]] = {
    "cpu": {
        "kuramoto": dict(train_steps=1000, inverse_steps=500, gsf_max_steps=100, gsf_samples=200, sampling_steps=10),
        "pendulum": dict(train_steps=1000, inverse_steps=500, gsf_max_steps=100, gsf_samples=200, sampling_steps=10),
        "burgers": dict(gsf_samples=150, sampling_steps=10),
    },
}


def make_config(preset: str = "cpu", system: str | None = None, **overrides: Any) -> SEDCConfig:
    """Preset ``preset`` ← the preset's budget for the system named ``system``
    (`SYSTEM_BUDGETS`; none when ``system`` is None or has no entry) ← ``overrides``; unknown
    presets or fields raise ValueError."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
    if system is not None and not isinstance(system, str):
        raise ValueError(f"system must be a system's name (str) or None; got {type(system).__name__}")
    _check_fields(overrides)
    budget = SYSTEM_BUDGETS.get(preset, {}).get(system, {}) if system is not None else {}
    return SEDCConfig(**{**PRESETS[preset], **budget, **overrides})


def to_json_text(blob: dict[str, Any]) -> str:
    """Stable, human-readable JSON text."""
    return json.dumps(blob, indent=2, sort_keys=True)
