"""The diffusion methods by command-line name (DESIGN section 3), and the published SEDC beside
the toolkit's.

**Two forms of every method.** ``sedc-paper`` is SEDC as published (the seed paper's
Algorithm 1 and Appendix C); ``sedc`` is the toolkit's best configuration. They differ by the
named additions of `ADDITIONS`, each a group of `SEDCConfig` fields whose paper values
`PAPER_VALUES` gives:

* ``inverse``: the inverse model: the paper's autoregressive MLP (64 hidden, ReLU, on
  (y_t, y_{t+1}), trained jointly only) → transition features, a closed-form least-squares part
  and a wider trunk trained on for ``inverse_steps`` (``field-conv`` on a 1-D field,
  ``frame-conv`` on an observed image frame);
* ``guidance``: the paper's mean shift with λ from {0.1, 0.01, 0.001} (`paper_guidance_scale`)
  → accelerated steps on the clean estimate (``x0-fista``, λ = the preset's);
* ``projection``: the consistency projection onto the transition constraints learned from the data;
* ``final-steps``: guidance steps at the last diffusion step (``guidance_final_steps``, where
  the plan stays feasible, `SEDC.final_guidance_steps`); with preset cpu's
  ``guidance_final_only`` and ``guidance_final_method="lbfgs"`` this moves the guidance there:
  L-BFGS on x̂0 at k = 0 and no descent at the earlier steps, so the row measures both;
* ``least-norm``: least-norm controls on a constant control null space seen in the data;
* ``gsf``: GSF batches with a growing share of generated trajectories and early stopping on the
  latest round's (Algorithm 1: uniform batches from the augmented pool, validation on held-out
  data and generated trajectories);
* ``sizes``: the preset's network sizes, schedule and sampling steps in place of the paper's
  (U-Net widths {1, 2, 4} × D, time embedding 32, condition embedding N, K = 128, batch 32, Adam
  with step decay ×0.1, learning rate 1e-3, sampling through all K steps).

``sedc-paper+a+b…`` is the published method with additions a, b, … (any subset, in any order);
with all of them it is ``sedc``. Under preset ``cpu`` the published method keeps its architecture
and trains the preset's (fewer) steps (``train_steps``, GSF's rounds and samples, with the
system's own budget where `sedc.config.SYSTEM_BUDGETS` gives one, as every method does); preset
``smoke`` also keeps its own K (`SMOKE_KEEPS`), for tests.

**Peers**, each as the seed paper ran it (the paper's inverse model, guidance and sizes) and,
with the suffix ``-toolkit``, with the toolkit's planner (every addition that applies):
``decision-diffuser`` (states + inverse dynamics, one U-Net, no GSF; Ajay et al.), ``diffuser``
(joint state–control diffusion, one U-Net, no GSF; Janner et al.), ``adaptdiffuser`` (joint, one
U-Net, self-evolution keeping the generated trajectories a target-loss filter accepts; Liang et
al.), ``rdm`` (`sedc.RDM`) and ``diffphycon`` (`sedc.DiffPhyCon`). A peer shares with ``sedc``
(resp. ``sedc-paper``) everything but what its name says: the decision diffuser is SEDC
without DMD and GSF, the diffuser without DSD, DMD and GSF.

**Ablations** of ``sedc`` (the paper's): ``sedc-no-dsd`` (joint diffusion, every other addition
that still applies: the projection of the state channels, least-norm on the control channels;
no final steps, which on a joint plan only shrink the controls), ``sedc-no-dmd`` (one U-Net),
``sedc-no-gsf``, ``sedc-linear`` (DMD's O1 only). ``sedc-no-dsd`` and ``sedc-no-dmd`` widen their
U-Nets to within 10 % of ``sedc``'s trainable parameters (`match_parameters`), as the paper does.

**Closed loop**: ``<method>-cl`` for any method with DSD is the same model executed closed loop
(``sedc-cl``, ``sedc-paper-cl``, ``decision-diffuser-cl``, …); it shares its training.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any, Callable

import dynamics

from .config import PAPER_INVERSE, PAPER_SIZES, _check_fields
from .diffphycon import DiffPhyCon
from .model import SEDC
from .rdm import RDM

#: The toolkit's additions to the published method, in the order the additions experiment adds them.
ADDITIONS = ("inverse", "guidance", "projection", "final-steps", "least-norm", "gsf", "sizes")
#: λ of the paper's guidance is chosen from this set (the paper's).
PAPER_GUIDANCE_SCALES = (0.1, 0.01, 0.001)


def paper_guidance_scale(system: dynamics.ControlSystem) -> float:
    """λ of ``sedc-paper``'s mean-shift guidance on ``system``, from the paper's set
    {0.1, 0.01, 0.001}: the value chosen per system on training data
    (``sedc/data/paper_guidance.json``, made by ``python bench/paper_guidance.py``; unknown
    systems: its ``default``)."""
    table = json.loads(resources.files("sedc").joinpath("data/paper_guidance.json").read_text())
    return float(table.get(system.name, table["default"]))


def _paper_guidance(system: dynamics.ControlSystem) -> dict[str, Any]:
    lam = paper_guidance_scale(system)
    return {"guidance": "paper", "guidance_scale": lam, "gsf_guidance_scale": lam}


#: The paper's value of every field an addition owns (a dict, or a function of the system).
PAPER_VALUES: dict[str, dict[str, Any] | Callable[[dynamics.ControlSystem], dict[str, Any]]] = {
    "inverse": PAPER_INVERSE,
    "guidance": _paper_guidance,
    "projection": {"consistency": False},
    "final-steps": {"guidance_final_steps": 0},
    "least-norm": {"least_norm": False},
    "gsf": {"gsf_new_fraction": 0.0, "gsf_validation": "mixed"},
    "sizes": PAPER_SIZES,
}


def paper_overrides(system: dynamics.ControlSystem, additions: tuple[str, ...] = ()) -> dict[str, Any]:
    """`SEDCConfig` overrides of ``sedc-paper`` with ``additions`` turned on: the paper's values
    of every addition not in ``additions`` (`PAPER_VALUES`); the preset's values for the rest."""
    unknown = sorted(set(additions) - set(ADDITIONS))
    if unknown:
        raise ValueError(f"unknown addition(s) {', '.join(unknown)}; expected any of {', '.join(ADDITIONS)}")
    out: dict[str, Any] = {}
    for name in ADDITIONS:
        if name not in additions:
            values = PAPER_VALUES[name]
            out.update(values(system) if callable(values) else values)
    return out


#: SEDC's own configurations: (base form, the method's structural overrides).
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "sedc": ("toolkit", {}),
    "sedc-paper": ("paper", {}),
    "sedc-no-dsd": ("toolkit", {"dsd": False}),
    "sedc-no-dmd": ("toolkit", {"dmd": False}),
    "sedc-no-gsf": ("toolkit", {"gsf_rounds": 0}),
    "sedc-linear": ("toolkit", {"linear_only": True}),
    "decision-diffuser": ("paper", {"dmd": False, "gsf_rounds": 0}),
    "decision-diffuser-toolkit": ("toolkit", {"dmd": False, "gsf_rounds": 0}),
    "diffuser": ("paper", {"dsd": False, "dmd": False, "gsf_rounds": 0}),
    "diffuser-toolkit": ("toolkit", {"dsd": False, "dmd": False, "gsf_rounds": 0}),
    "adaptdiffuser": ("paper", {"dsd": False, "dmd": False, "gsf_filter": "target-quantile"}),
    "adaptdiffuser-toolkit": ("toolkit", {"dsd": False, "dmd": False, "gsf_filter": "target-quantile"}),
}
#: Diffusion peers with their own classes, by command-line name: (class, base form).
PEERS: dict[str, tuple[type[SEDC], str]] = {
    "rdm": (RDM, "paper"), "rdm-toolkit": (RDM, "toolkit"),
    "diffphycon": (DiffPhyCon, "paper"), "diffphycon-toolkit": (DiffPhyCon, "toolkit"),
}
#: Ablations widened to ``sedc``'s trainable parameters (within `PARAMETER_TOLERANCE`).
MATCHED = ("sedc-no-dsd", "sedc-no-dmd")
PARAMETER_TOLERANCE = 0.10


def names() -> list[str]:
    """The named methods: `METHODS`, their closed-loop ``-cl`` forms where they have DSD, then
    `PEERS`. `from_name` also takes ``sedc-paper+<addition>+…`` (see the module docstring)."""
    out = []
    for name, (_, own) in METHODS.items():
        out.append(name)
        if own.get("dsd", True):
            out.append(f"{name}-cl")
    return [*out, *PEERS]


def _parse(name: str) -> tuple[str, tuple[str, ...], bool]:
    """``(base method, additions, closed loop)`` of a method name; ValueError if unknown."""
    closed = name.endswith("-cl") and name not in METHODS and name not in PEERS
    core = name[:-3] if closed else name
    base, *adds = core.split("+")
    if adds and base != "sedc-paper":
        raise ValueError(f"additions (+…) apply to sedc-paper only; got {name!r}")
    if base not in METHODS and base not in PEERS:
        raise ValueError(f"unknown SEDC method {name!r}; expected one of {', '.join(names())} "
                         f"or sedc-paper+<addition>+… with additions from {', '.join(ADDITIONS)}")
    if len(set(adds)) != len(adds) or not set(adds) <= set(ADDITIONS):
        raise ValueError(f"{name!r}: additions must be distinct names from {', '.join(ADDITIONS)}")
    if closed and (base in PEERS or not METHODS[base][1].get("dsd", True)):
        raise ValueError(f"{name!r}: closed-loop execution needs a method with DSD (an inverse model)")
    return base, tuple(adds), closed


def is_name(name: str) -> bool:
    """Whether `from_name` accepts ``name``."""
    try:
        _parse(name)
    except ValueError:
        return False
    return True


#: Fields of the paper's sizes that preset ``smoke`` keeps its own values of, so that tests of
#: the published forms stay seconds long (K = 128 with gradient guidance through the denoiser
#: at every step is most of a smoke run's time).
SMOKE_KEEPS = ("diffusion_steps",)


def _form(form: str, system: dynamics.ControlSystem, preset: str, additions: tuple[str, ...] = ()) -> dict[str, Any]:
    if form != "paper":
        return {}
    out = paper_overrides(system, additions)
    return {k: v for k, v in out.items() if k not in SMOKE_KEEPS} if preset == "smoke" else out


def count_parameters(system: dynamics.ControlSystem, preset: str, **overrides: Any) -> int:
    """Trainable parameters of ``SEDC(system, preset, **overrides)`` (networks built, not trained)."""
    return SEDC(system, preset=preset, **overrides).num_parameters()["total"]


def match_parameters(system: dynamics.ControlSystem, preset: str, reference: dict[str, Any], own: dict[str, Any]) -> dict[str, Any]:
    """``unet_base`` for the configuration ``reference ∪ own`` whose trainable parameters come
    nearest to those of ``reference`` (bisection over the base width: the count grows with it);
    returns ``{"unet_base": b}``."""
    target = count_parameters(system, preset, **reference)
    cfg = {**reference, **own}
    count = lambda b: count_parameters(system, preset, **{**cfg, "unet_base": b})  # noqa: E731
    lo, hi = 1, 8
    while count(hi) < target:
        hi *= 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if count(mid) < target else (lo, mid)
    best = min((lo, hi), key=lambda b: abs(count(b) - target))
    return {"unet_base": best}


def from_name(name: str, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0,
              budget: dict[str, Any] | None = None, **overrides: Any) -> SEDC:
    """Build the method ``name`` (see the module docstring): an `SEDC`, `RDM` or `DiffPhyCon`.

    The config is preset ← the system's budget of the preset (`sedc.config.SYSTEM_BUDGETS`) ←
    ``budget`` ← the method's form (the paper's values, for the published
    forms) ← the method's own settings ← ``overrides``. ``budget`` holds `SEDCConfig` fields that
    replace the preset's for every method, except where the method fixes the field itself (a
    report uses it to shorten training); ``overrides`` replace anything. ``sedc-no-dsd`` and
    ``sedc-no-dmd`` choose ``unet_base`` to match ``sedc``'s parameter count under the same
    budget, unless ``overrides`` set it."""
    budget = dict(budget or {})
    _check_fields(budget)
    base, additions, closed = _parse(name)
    if base in PEERS:
        cls, form = PEERS[base]
        fixed = getattr(cls, "FIXED", {})
        cfg = {**{k: v for k, v in {**budget, **_form(form, system, preset)}.items() if k not in fixed}, **overrides}
        return cls(system, preset=preset, seed=seed, **cfg)
    form, own = METHODS[base]
    own = {**own, **({"execution": "closed-loop"} if closed else {})}
    common = {**{k: v for k, v in budget.items() if k not in own}, **_form(form, system, preset, additions)}
    cfg = {**common, **own, **overrides}
    if base in MATCHED and "unet_base" not in overrides:
        cfg.update(match_parameters(system, preset, common, {k: v for k, v in own.items() if k != "execution"}))
    return SEDC(system, preset=preset, seed=seed, **cfg)
