"""sedc: SEDC (Sample-Efficient Diffusion-based Control), its ablations and diffusion peers.

>>> import dynamics, sedc
>>> system = dynamics.make("kuramoto")
>>> model = sedc.SEDC(system, preset="cpu", seed=0).fit(system.dataset(2000, seed=0))
>>> plan = model.plan(*system.tasks(50, seed=0))
>>> model = sedc.from_name("sedc-cl", system)        # by the command-line names of DESIGN section 3

Methods (`METHODS`, the command-line names, mapped to `SEDCConfig` overrides):

* ``sedc``: DSD + DMD + GSF, open-loop execution (the paper's protocol).
* ``sedc-cl``: the same, closed-loop execution (tracks the state plan on the measured state).
* ``sedc-no-dsd`` / ``sedc-no-dmd`` / ``sedc-no-gsf``: one component removed.
* ``sedc-linear``: DMD's linear mode O1 only.
* ``decision-diffuser``: states + inverse dynamics, one U-Net, no GSF (Ajay et al.).
* ``diffuser``: joint state-control diffusion, one U-Net, no GSF (Janner et al.).
* ``adaptdiffuser``: joint, one U-Net, self-evolution that keeps only the generated
  trajectories whose target loss passes a quantile filter (Liang et al.).

Diffusion peers with their own classes (`PEERS`, command-line name -> class; each takes
``(system, preset, seed, **overrides)`` like `SEDC`, trains offline and has the shared face):

* ``rdm``: `RDM`, replanning with diffusion models (Zhou et al.): a decision-diffuser plan
  executed step by step in the plant, replanned (from scratch or from the current plan's future)
  when the diffusion loss of the remaining plan, with the measured states written in, exceeds
  thresholds calibrated on held-out true trajectories.
* ``diffphycon``: `DiffPhyCon` (Wei et al.): joint state-control diffusion with a second,
  prior model of the controls, sampled with prior reweighting
  ε = ε_joint − (1 − β) η_k ε_prior and SEDC's energy guidance, y0 and yf inpainted.

`names()` lists every name `from_name` accepts.
"""

from __future__ import annotations

from typing import Any

import dynamics

from .config import PRESETS, SEDCConfig, _check_fields, field_names, make_config
from .denoiser import DMDDenoiser, SingleDenoiser, dmd_width
from .diffphycon import DiffPhyCon, DiffPhyConConfig, prior_weight_schedule
from .diffusion import Schedule, p_sample_loop
from .inverse import FieldInverseDynamics, InverseDynamics, field_features, transition_features
from .model import SEDC
from .rdm import RDM, RDMConfig
from .unet import TemporalUNet

METHODS: dict[str, dict[str, Any]] = {
    "sedc": {},
    "sedc-cl": {"execution": "closed-loop"},
    "sedc-no-dsd": {"dsd": False},
    "sedc-no-dmd": {"dmd": False},
    "sedc-no-gsf": {"gsf_rounds": 0},
    "sedc-linear": {"linear_only": True},
    "decision-diffuser": {"dsd": True, "dmd": False, "gsf_rounds": 0},
    "diffuser": {"dsd": False, "dmd": False, "gsf_rounds": 0},
    "adaptdiffuser": {"dsd": False, "dmd": False, "gsf_filter": "target-quantile"},
}


#: Diffusion peers with their own classes, by command-line name.
PEERS: dict[str, type[SEDC]] = {"rdm": RDM, "diffphycon": DiffPhyCon}


def names() -> list[str]:
    """Every method name `from_name` accepts: `METHODS`, then `PEERS`."""
    return [*METHODS, *PEERS]


def from_name(name: str, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0,
              budget: dict[str, Any] | None = None, **overrides: Any) -> SEDC:
    """Build the method ``name``: an `SEDC` with the `METHODS` overrides (then ``overrides``),
    or the `PEERS` class with ``overrides``.

    ``budget`` holds `SEDCConfig` fields that replace the preset's for every method, except
    where the method fixes the field itself (``gsf_rounds`` of ``sedc-no-gsf`` stays 0; a
    peer's ``FIXED`` fields stay): the config is preset ← budget ← the method's own ←
    ``overrides``. A report uses it to shorten training on its costliest tables."""
    budget = dict(budget or {})
    _check_fields(budget)
    if name in PEERS:
        cls = PEERS[name]
        fixed = getattr(cls, "FIXED", {})
        return cls(system, preset=preset, seed=seed, **{**{k: v for k, v in budget.items() if k not in fixed}, **overrides})
    if name not in METHODS:
        raise ValueError(f"unknown SEDC method {name!r}; expected one of {', '.join(names())}")
    own = METHODS[name]
    return SEDC(system, preset=preset, seed=seed, **{**{k: v for k, v in budget.items() if k not in own}, **own, **overrides})


__all__ = [
    "DMDDenoiser", "DiffPhyCon", "DiffPhyConConfig", "FieldInverseDynamics", "InverseDynamics", "METHODS", "PEERS", "PRESETS",
    "RDM", "RDMConfig", "SEDC", "SEDCConfig", "Schedule", "SingleDenoiser", "TemporalUNet", "dmd_width",
    "field_names", "from_name", "make_config", "names", "p_sample_loop", "prior_weight_schedule",
    "field_features", "transition_features",
]
