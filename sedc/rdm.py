"""`RDM`: replanning with diffusion models (Zhou, Du, Zhang, Xu, Shen, Xiao, Yeung, Gan,
"Adaptive Online Replanning with Diffusion Models", NeurIPS 2023; the seed paper cites it as
Zhou et al. 2024), on the decision diffuser, with the shared face.

    model = RDM(system, preset="cpu", seed=0)       # any SEDCConfig or RDMConfig field as a keyword
    model.fit(system.dataset(2000, seed=0))         # decision diffuser + inverse model, then calibration
    plan = model.plan(y0, yf)                       # Plan(u (B,T,M), y_pred (B,T+1,N), info["replans"])

The planner (RDM's choice, Sec. 3 of the paper: a Decision Diffuser) is `sedc.SEDC` with
``dsd=True, dmd=False, gsf_rounds=0``: a temporal U-Net diffuses the T+1 standardized states
x = (y_0, …, y_T), start and target inpainted, with SEDC's energy guidance; the inverse model
f_φ(y_t, y_{t+1}) gives the controls. Training is offline: `fit` never calls the simulator.
Like every diffusion peer it comes in two forms (`sedc.METHODS`): ``rdm`` as the seed paper ran
it (the paper's inverse model, guidance and sizes) and ``rdm-toolkit`` with the toolkit's
planner (inverse model, guidance form and least-norm controls of ``sedc``; never the constraint
projection, see `RDM._projection`).

Execution, step by step in the plant the controller was built with (``system.step``; `plan`
takes ``plant=`` to run another one, e.g. a perturbed copy):

    u_t = f_φ(y_t, ŷ_{t+1})        y_t measured, ŷ the current plan
    y_{t+1} = plant.step(y_t, u_t)

then, while states remain to be planned (t + 2 ≤ T − 1), the likelihood of the remaining plan
given what was measured decides whether to replan.

Likelihood of a plan (RDM Sec. 3.1; released code ``calc_vlb``). Write the measured prefix into
the plan, x̃ = (y_0, …, y_{t+1}, ŷ_{t+2}, …, ŷ_{T−1}, yf) (standardized), and score the current
state and the remaining plan, the window W = {t+1, …, T−1}, by the diffusion loss:

    ℓ(x̃) = (1 / (|S| J)) Σ_{k∈S} Σ_{j<J} mean_{τ∈W, i<N} (D(x̃^{k,j}, k, [y0, yf]) − x̃)²_{τ,i},
    x̃^{k,j} = √ᾱ_k x̃ + √(1 − ᾱ_k) ε_j   with x_0 and x_T inpainted (as in training),

with fixed noises ε_j ~ N(0, I) drawn once from the model seed (deterministic) and a fixed set
S of small steps. RDM scores [current state, remaining plan] with only its conditioned first
entry noise-free, which is what its model saw in training; here the model was trained with x_0
and x_T inpainted, so those two stay clean and the measured prefix is noised like the rest (on a
prototype, keeping the whole prefix clean separated consistent from inconsistent plans no
better). For a fixed-variance DDPM the KL term of ``calc_vlb`` at step k is
c_k² ‖x̃ − x̂0‖² / (2 Σ_k), c_k the x̂0 coefficient of the posterior mean (eq. 3 of
`sedc.diffusion`), so ℓ is that KL up to a per-step constant. S follows the released code, which
evaluates steps 5, 10 and 15 of its 400: k = round(f K) for f ∈ {5, 10, 15}/400, at most K − 1,
duplicates dropped (K = 8: {0}; K = 50: {1, 2}; K = 128: {2, 3, 5}).

Thresholds. RDM sets its two thresholds by hand per task (0.004 and 0.001 on RLBench); here they
are calibrated at fit time, without the simulator, from the same loss on held-out true
trajectories (the validation split of `fit`) with a random measured prefix: ``replan_quantile``
(0.99) and ``context_quantile`` (0.95) of ℓ over up to 256 held-out trajectories ×
``calibration_prefixes`` prefix lengths. A plan whose remaining part is as likely as a true
trajectory seldom exceeds them; a plant that leaves the plan behind writes an inconsistent prefix
and ℓ rises above them.

Replanning (RDM Sec. 3.2, both of its modes). With the executed prefix y_0..y_{t+1} and the
target inpainted at every step:

* ℓ > threshold_replan: "replan from scratch": sample anew from x^K ~ N(0, I);
* threshold_context < ℓ ≤ threshold_replan: "replan with future context": noise the current
  plan x̃ to step s = round(``context_level`` K) (0.25: the released code's 100 of 400 steps) and
  run the reverse process from there (`sedc.diffusion.p_sample_loop` with ``init``).

RDM's own plan is a receding window whose executed part is shifted out; here the horizon is the
task's fixed T (the target sits at x_T), so the prefix is written in place instead. RDM's
periodic replanning every ``interval`` steps is left out: replanning here is likelihood-triggered
only. Tasks that replan at the same step are sampled together (noise from a generator seeded by
(seed, t, mode)). ``info["replans"]`` counts the replans of each task.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

import dynamics
from dynamics import Plan, Trajectories
from dynamics.metrics import energy, target_loss

from .config import field_names
from .diffusion import p_sample_loop
from .execution import ClosedLoop, check_tasks
from .model import SEDC


@dataclass(frozen=True)
class RDMConfig:
    """Settings of RDM's replanning (the planner's own settings are `sedc.SEDCConfig` fields)."""

    likelihood_levels: tuple[float, ...] = (5 / 400, 10 / 400, 15 / 400)
    """Diffusion steps of the likelihood estimate as fractions k/K (the released code's steps 5, 10, 15 of 400); k = round(f K), at most K - 1."""
    likelihood_noises: int = 4
    """Fixed noise draws per step in the likelihood estimate (seeded by the model seed)."""
    replan_quantile: float = 0.99
    """Quantile of the held-out true trajectories' likelihood loss above which RDM replans from scratch."""
    context_quantile: float = 0.95
    """Quantile above which RDM replans with future context (partial re-noising); at most replan_quantile."""
    context_level: float = 0.25
    """Step s/K to which the current plan is re-noised when replanning with future context (the released code's 100 of 400)."""
    calibration_prefixes: int = 4
    """Random measured-prefix lengths per held-out trajectory in the threshold calibration."""

    def __post_init__(self) -> None:
        levels = tuple(float(f) for f in self.likelihood_levels)
        if not levels or not all(0.0 < f < 1.0 for f in levels):
            raise ValueError(f"likelihood_levels must be fractions in (0, 1); got {self.likelihood_levels!r}")
        object.__setattr__(self, "likelihood_levels", levels)
        for name in ("likelihood_noises", "calibration_prefixes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int; got {v!r}")
        if not 0.0 < self.replan_quantile <= 1.0:
            raise ValueError(f"replan_quantile must lie in (0, 1]; got {self.replan_quantile!r}")
        if not 0.0 < self.context_quantile <= self.replan_quantile:
            raise ValueError(f"context_quantile must lie in (0, replan_quantile]; got {self.context_quantile!r}")
        if not 0.0 < self.context_level < 1.0:
            raise ValueError(f"context_level must lie in (0, 1); got {self.context_level!r}")

    def to_json(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        blob = dataclasses.asdict(self)
        blob["likelihood_levels"] = list(self.likelihood_levels)
        return blob

    @classmethod
    def from_json(cls, blob: dict[str, Any]) -> "RDMConfig":
        """Rebuild from `to_json`'s dict; unknown keys raise ValueError."""
        unknown = sorted(set(blob) - set(RDM_FIELDS))
        if unknown:
            raise ValueError(f"unknown RDMConfig field(s) {', '.join(unknown)}; valid fields: {', '.join(RDM_FIELDS)}")
        blob = dict(blob)
        if "likelihood_levels" in blob:
            blob["likelihood_levels"] = tuple(blob["likelihood_levels"])
        return cls(**blob)


#: Names of every `RDMConfig` field (keyword overrides of `RDM` that are not SEDCConfig fields).
RDM_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(RDMConfig))
#: The decision diffuser's SEDCConfig settings that RDM fixes (closed-loop: it tracks its plan).
_FIXED = {"dsd": True, "dmd": False, "linear_only": False, "gsf_rounds": 0, "execution": "closed-loop"}
_CAL_SIZE = 256


def _split_overrides(overrides: dict[str, Any], own: tuple[str, ...], fixed: dict[str, Any],
                     who: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(SEDCConfig overrides with fixed applied, the method's own fields)``; an unknown name
    or an override contradicting ``fixed`` raises ValueError naming what is valid."""
    unknown = sorted(set(overrides) - set(field_names()) - set(own))
    if unknown:
        raise ValueError(f"unknown {who} field(s) {', '.join(unknown)}; valid fields: {', '.join([*own, *field_names()])}")
    bad = {k: v for k, v in overrides.items() if k in fixed and v != fixed[k]}
    if bad:
        want = ", ".join(f"{k}={v!r}" for k, v in fixed.items())
        raise ValueError(f"{who} fixes {want}; got {', '.join(f'{k}={v!r}' for k, v in bad.items())}")
    mine = {k: v for k, v in overrides.items() if k in own}
    return {**{k: v for k, v in overrides.items() if k not in own}, **fixed}, mine


def _derived_seed(*key: int) -> int:
    """A 31-bit seed derived from integers (independent streams for independent draws)."""
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0] >> 1)


class RDM(SEDC):
    """RDM: a decision-diffuser plan executed step by step, replanned when the diffusion model
    finds the remaining plan unlikely given the measured states (see the module docstring).

    Parameters
    ----------
    system : dynamics.ControlSystem
        The system to control and the plant `plan` executes in.
    preset : {"smoke", "cpu", "paper"}
        Base configuration of the planner (`sedc.config.PRESETS`).
    seed : int
        Seeds training, the likelihood noises and every sampling draw.
    **overrides
        `SEDCConfig` fields (except the fixed ``dsd=True, dmd=False, linear_only=False,
        gsf_rounds=0, execution="closed-loop"``) and `RDMConfig` fields.
    """

    #: `SEDCConfig` fields this peer fixes (an override that contradicts one raises ValueError).
    FIXED = _FIXED

    def _projection(self) -> None:
        """No constraint projection: RDM replans with a measured prefix written in, which the
        endpoint-only projection of `sedc.consistency` does not hold fixed (so, on a system
        that is not fully actuated, no final guidance steps either)."""
        return None

    METHOD_TAG = "rdm"

    def __init__(self, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0, **overrides: Any) -> None:
        base, mine = _split_overrides(overrides, RDM_FIELDS, _FIXED, "RDM")
        super().__init__(system, preset=preset, seed=seed, **base)
        self.rdm = RDMConfig(**mine)
        self.calibration: dict[str, Any] | None = None
        self._noise_cache: torch.Tensor | None = None

    # ------------------------------------------------------------------ training (offline)
    def fit(self, data: Trajectories, on_round: Callable[[int, "SEDC"], None] | None = None) -> "RDM":
        """Train the decision diffuser and inverse model (`SEDC.fit`, no GSF, no simulator),
        then calibrate the replanning thresholds on the held-out split (`calibrate`). Returns ``self``."""
        super().fit(data, on_round)
        t0 = time.perf_counter()
        self.calibrate(self._split(self._check_data(data))[1])
        self.history["fit_seconds"] = self.history.get("fit_seconds", 0.0) + time.perf_counter() - t0
        return self

    def likelihood_steps(self) -> list[int]:
        """The steps S of the likelihood estimate: round(f K) for f in ``likelihood_levels``,
        at most K − 1, sorted, without duplicates."""
        K = self.schedule.K
        return sorted({min(int(round(f * K)), K - 1) for f in self.rdm.likelihood_levels})

    def _noises(self) -> torch.Tensor:
        """The fixed likelihood noises ε_j, ``(J, T+1, N)``, drawn once from the model seed."""
        if self._noise_cache is None:
            gen = torch.Generator(device=self.device).manual_seed(_derived_seed(self.seed, 41))
            self._noise_cache = torch.randn((self.rdm.likelihood_noises, self.T + 1, self.N), generator=gen, device=self.device)
        return self._noise_cache

    def likelihood_loss(self, x: torch.Tensor, prefix: torch.Tensor | int) -> torch.Tensor:
        """ℓ of the module docstring for standardized state plans ``x (B, T+1, N)`` whose first
        ``prefix`` entries (an int or ``(B,)`` ints, 2 ≤ prefix ≤ T − 1) are measured; returns
        ``(B,)`` (squared standardized units): the x0-prediction error averaged over the window
        W = {prefix − 1, …, T − 1} (the current measured state and the remaining plan), the
        noises ε_j and the steps S. As in training, only x_0 and x_T are inpainted."""
        B, L, N = x.shape
        J = self.rdm.likelihood_noises
        p = torch.as_tensor(prefix, device=self.device).long().reshape(-1).expand(B)
        tau = torch.arange(L, device=self.device)
        known = ((tau == 0) | (tau == L - 1))[None, :, None]  # (1, L, 1), inpainted as in training
        window = ((tau[None, :] >= p[:, None] - 1) & (tau[None, :] <= L - 2))[:, :, None]  # (B, L, 1)
        eps = self._noises()
        out = torch.zeros(B, device=self.device)
        chunk = max(1, self.config.plan_batch // J)
        self.denoiser.eval()
        with torch.no_grad():
            for s in range(0, B, chunk):
                xs, ws = x[s : s + chunk], window[s : s + chunk]
                b = xs.shape[0]
                xr, wr = xs.repeat_interleave(J, 0), ws.repeat_interleave(J, 0)  # (b J, L, ·), task-major
                er = eps.repeat(b, 1, 1)
                cond = torch.cat([xr[:, 0], xr[:, -1]], dim=-1)
                total = torch.zeros(b, device=self.device)
                for k in self.likelihood_steps():
                    kk = torch.full((b * J,), k, dtype=torch.long, device=self.device)
                    x_k = torch.where(known, xr, self.schedule.q_sample(xr, kk, er))  # eq. (2), x_0 and x_T clean
                    err = (self.denoiser(x_k, kk, cond) - xr) ** 2 * wr
                    total += (err.sum(dim=(1, 2)) / (wr.sum(dim=(1, 2)) * N).clamp(min=1)).view(b, J).mean(1)
                out[s : s + b] = total / len(self.likelihood_steps())
        self.denoiser.train()
        return out

    def calibrate(self, held_out: Trajectories) -> dict[str, Any]:
        """Thresholds from ℓ on held-out true trajectories (up to 256), each with
        ``calibration_prefixes`` measured-prefix lengths drawn uniformly from {2, …, T−1}
        (seeded): ``threshold_replan`` and ``threshold_context`` are the ``replan_quantile`` and
        ``context_quantile`` of those losses. With T < 3 nothing is ever left to replan and both
        are +inf. Stored in ``calibration`` and ``history["rdm"]``; returns the record."""
        if not self.fitted:
            raise ValueError("RDM.calibrate needs a trained model: call fit(data) first")
        cfg = self.rdm
        if self.T < 3:
            rec: dict[str, Any] = {"threshold_replan": float("inf"), "threshold_context": float("inf"), "calibration_size": 0}
        else:
            data = held_out[: min(len(held_out), _CAL_SIZE)]
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(42,)))
            p = rng.integers(2, self.T, size=(len(data), cfg.calibration_prefixes))  # prefix lengths in [2, T-1]
            y = torch.as_tensor(data.y, dtype=torch.float32, device=self.device)
            x = self._norm_y(y).repeat_interleave(cfg.calibration_prefixes, 0)
            losses = self.likelihood_loss(x, torch.as_tensor(p.reshape(-1), device=self.device)).double().cpu().numpy()
            rec = {
                "threshold_replan": float(np.quantile(losses, cfg.replan_quantile)),
                "threshold_context": float(np.quantile(losses, cfg.context_quantile)),
                "loss_median": float(np.median(losses)), "calibration_size": int(losses.size),
            }
        rec["steps"] = self.likelihood_steps()
        self.calibration = rec
        self.history["rdm"] = rec
        return rec

    # ------------------------------------------------------------------ plan
    def _replan(self, spliced: torch.Tensor, prefix: int, guidance_scale: float, seed: int,
                start_step: int | None) -> torch.Tensor:
        """New standardized plans ``(b, T+1, N)`` with the first ``prefix`` entries of
        ``spliced`` (the measured states) and the target inpainted at every step; from x^K
        (``start_step=None``, from scratch) or from ``spliced`` noised to ``start_step``."""
        gen = torch.Generator(device=self.device).manual_seed(seed)
        cost = self.guidance_cost()
        out = []
        self.denoiser.eval()
        for s in range(0, spliced.shape[0], self.config.plan_batch):
            known = spliced[s : s + self.config.plan_batch]

            def condition(x: torch.Tensor, known: torch.Tensor = known) -> torch.Tensor:
                x = x.clone()
                x[:, :prefix] = known[:, :prefix]
                x[:, -1] = known[:, -1]
                return x

            cond = torch.cat([known[:, 0], known[:, -1]], dim=-1)
            out.append(p_sample_loop(
                denoise=self._denoise_fn(cond), schedule=self.schedule, shape=tuple(known.shape), generator=gen,
                condition=condition, cost=cost, guidance_scale=guidance_scale, guidance_steps=self.config.guidance_steps,
                final_guidance_steps=self.final_guidance_steps, guidance=self.config.guidance,
                final_method=self.config.guidance_final_method, final_only=self.config.guidance_final_only,
                device=self.device, init=None if start_step is None else known, start_step=start_step,
            ))
        self.denoiser.train()
        return torch.cat(out)

    def plan(self, y0: Any, yf: Any, guidance_scale: float | None = None, seed: int | None = None,
             plant: dynamics.Plant | dynamics.ControlSystem | None = None) -> Plan:
        """Execute a decision-diffuser plan step by step with likelihood-triggered replanning.

        Parameters
        ----------
        y0, yf : (B, N) arrays or tensors
            Start and target states.
        guidance_scale : float | None
            Overrides the configured energy-guidance λ for this call (every sampling).
        seed : int | None
            Seed of the sampling noise (default: derived from the model seed).
        plant : dynamics.Plant | dynamics.ControlSystem | None
            What the plan executes in (default: the system the model was built with); same N,
            M, T. A `dynamics.Plant` adds noise, mismatch or an impulse; row b is its task b.

        Returns
        -------
        Plan
            ``u (B, T, M)`` the applied controls (float64); ``y_pred (B, T+1, N)`` the last plan
            of each task (its measured prefix, then the planned states, ``y_pred[:, T] = yf``);
            ``info``: ``replans`` (B,) ints, split into ``replans_from_scratch`` and
            ``replans_with_context``, ``likelihood_loss`` (B, T) (ℓ after each step, NaN where
            nothing was left to replan), ``thresholds``, ``y_executed`` (B, T+1, N) the measured
            states, ``target_loss`` and ``energy`` per task (in the plant), ``status`` per task
            (``"ok"``, or a sentence when the plant state became non-finite or the inverse model
            gave a non-finite control: `sedc.execution.ClosedLoop` then freezes the task and
            applies u = 0 from there on), ``guidance_scale``, timings in seconds, the training
            ``history``, ``simulated_trajectories`` (0: RDM trains offline), ``parameters``.
        """
        if not self.fitted or self.calibration is None:
            raise ValueError("RDM.plan needs a trained model: call fit(data) or RDM.load(folder) first")
        lam = self.config.guidance_scale if guidance_scale is None else float(guidance_scale)
        if not lam >= 0 or not np.isfinite(lam):
            raise ValueError(f"guidance_scale must be a finite number >= 0; got {guidance_scale!r}")
        plant = dynamics.as_plant(plant, self.system)
        y0, yf = check_tasks(self.system, y0, yf)
        B, T = y0.shape[0], self.T
        seed = self.seed + 1 if seed is None else int(seed)
        thr_replan, thr_context = self.calibration["threshold_replan"], self.calibration["threshold_context"]
        s_context = min(max(1, int(round(self.rdm.context_level * self.schedule.K))), self.schedule.K - 1)
        t0 = time.perf_counter()
        x = self.sample(y0, yf, lam, seed)  # the first plan, standardized (B, T+1, N)
        f32 = lambda a: torch.as_tensor(a, dtype=torch.float32, device=self.device)  # noqa: E731
        loop = ClosedLoop(plant, y0)
        scratch, context = np.zeros(B, dtype=int), np.zeros(B, dtype=int)
        ell = np.full((B, T), np.nan)
        sample_seconds = time.perf_counter() - t0
        for t in range(T):
            with torch.no_grad():
                u_t = self.inverse_controls(f32(loop.y), self._denorm_y(x[:, t + 1])).double().cpu().numpy()
            loop.apply(u_t, t)
            prefix = t + 2  # measured y_0..y_{t+1}
            if prefix > T - 1:
                continue  # nothing left to plan: u_{T-1} follows from y_{T-1} and yf
            x = x.clone()
            x[:, :prefix] = self._norm_y(f32(np.stack(loop.states, axis=1)))
            loss = self.likelihood_loss(x, prefix).double().cpu().numpy()
            ell[:, t] = loss
            t1 = time.perf_counter()
            for mode, fire, start in (("scratch", loss > thr_replan, None),
                                      ("context", (loss > thr_context) & (loss <= thr_replan), s_context)):
                idx = np.flatnonzero(fire & loop.live)
                if idx.size == 0:
                    continue
                rows = torch.as_tensor(idx, device=self.device)
                x[rows] = self._replan(x[rows], prefix, lam, _derived_seed(seed, t, 0 if mode == "scratch" else 1), start)
                (scratch if mode == "scratch" else context)[idx] += 1
            sample_seconds += time.perf_counter() - t1
        u, y_exec = loop.result()
        with torch.no_grad():
            y_pred = self._denorm_y(x).double().cpu().numpy()
        y_pred[:, : T], y_pred[:, -1] = y_exec[:, :T], yf  # measured states, exactly; the last plan's target
        info: dict[str, Any] = {
            "replans": scratch + context, "replans_from_scratch": scratch, "replans_with_context": context,
            "likelihood_loss": ell, "thresholds": {"replan": thr_replan, "context": thr_context},
            "y_executed": y_exec, "target_loss": target_loss(y_exec[:, -1], yf), "energy": energy(u, self.system.dt, self.system.dx),
            "status": loop.status, "execution": "rdm-replanning", "guidance_scale": lam,
            "sample_seconds": sample_seconds, "plan_seconds": time.perf_counter() - t0, "history": self.history,
            "simulated_trajectories": self.simulated_trajectories, "parameters": self.num_parameters(),
        }
        return Plan(u=u, y_pred=y_pred, info=info)

    # ------------------------------------------------------------------ shared training, save / load
    def _key_extras(self) -> dict[str, Any]:
        """The method and the RDM fields (the thresholds are fitted), so the harness never
        hands RDM an uncalibrated decision diffuser."""
        return {"method": "rdm", "rdm": self.rdm.to_json()}

    def adopt(self, other: "SEDC") -> "RDM":
        """Take the weights, statistics, history and calibration of a fitted RDM with the same
        `training_key`. Returns ``self``."""
        if not isinstance(other, RDM) or other.calibration is None:
            raise ValueError("RDM.adopt needs a fitted RDM model")
        super().adopt(other)
        self.calibration = dict(other.calibration)
        return self

    def _meta(self) -> dict[str, Any]:
        return {**super()._meta(), "rdm": self.rdm.to_json()}

    @classmethod
    def _from_meta(cls, system: dynamics.ControlSystem, meta: dict[str, Any]) -> "RDM":
        return cls(system, preset=meta["preset"], seed=meta["seed"], **meta["config"], **meta["rdm"])

    @classmethod
    def load(cls, folder: Any, system: dynamics.ControlSystem | None = None) -> "RDM":
        """Rebuild an RDM written by `save` (`SEDC.save`'s folder plus the RDM settings and the
        calibrated thresholds); a folder of another method raises ValueError."""
        model = super().load(folder, system)
        model.calibration = model.history.get("rdm")
        if model.calibration is None:
            raise ValueError(f"{Path(folder) / 'config.json'} has no RDM calibration; was it saved after fit?")
        return model

    def __repr__(self) -> str:
        return f"RDM({self.system.name}, preset={self.preset!r}, seed={self.seed}, {self.rdm})"
