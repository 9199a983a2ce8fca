"""One registry of every method the harness can run, classical and learned.

`classical` and `sedc` never import each other; this module wires them together under the
command-line names of DESIGN section 3. Extra methods (a user's own controller, a test's
deliberately failing one) join with `register`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import dynamics

Factory = Callable[[dynamics.ControlSystem, str, int], Any]
Applies = Callable[[dynamics.ControlSystem], bool]


@dataclass(frozen=True)
class Method:
    """A named method: ``factory(system, preset, seed) -> controller``, where it applies
    (``applies(system)``) and its ``family``: ``"classical"``, ``"diffusion"``, ``"hybrid"``
    (SEDC warm-starting MPC), ``"reference"`` (``gradient-oracle``) or ``"extra"`` (added
    with `register`; ``all`` leaves the last two out)."""

    name: str
    factory: Factory
    applies: Applies
    family: str


_EXTRA: dict[str, Method] = {}


def _classical_methods() -> dict[str, Method]:
    import classical

    return {
        name: Method(
            name,
            (lambda system, preset, seed, _n=name: classical.from_name(_n, system, preset=preset, seed=seed)),
            (lambda system, _n=name: classical.applicable(_n, system)),
            "classical",
        )
        for name in classical.METHODS
    }


def _sedc_methods() -> dict[str, Method]:
    import sedc

    return {name: _diffusion_method(name) for name in sedc.names()}  # SEDC's configurations, then the peers


def _diffusion_method(name: str) -> Method:
    import sedc

    return Method(name, (lambda system, preset, seed, budget=None, _n=name: sedc.from_name(_n, system, preset=preset, seed=seed, budget=budget)),
                  (lambda system: True), "diffusion")


def _hybrid_methods() -> dict[str, Method]:
    import classical

    from .hybrid import FORMS, SEDCMPC

    def factory(system: dynamics.ControlSystem, preset: str, seed: int, budget: dict[str, Any] | None = None,
                _form: tuple[str, Any] = ("true", "auto")) -> Any:
        return SEDCMPC(system, model=_form[0], window=_form[1], preset=preset, seed=seed, budget=budget)

    return {name: Method(name, (lambda system, preset, seed, budget=None, _f=form: factory(system, preset, seed, budget, _f)),
                         (lambda system, _f=form: classical.applicable("nmpc" if _f[0] == "true" else "learned-mpc", system)), "hybrid")
            for name, form in FORMS.items()}


#: L-BFGS iterations per task of ``gradient-oracle`` by preset (smoke: a test's few; else the class default).
GRADIENT_ORACLE_ITERATIONS = {"smoke": 3}


def _reference_methods() -> dict[str, Method]:
    """``gradient-oracle``: `classical.GradientOracle`, the controls optimised by L-BFGS through
    the system's differentiable simulator (the true model), one task at a time. It applies to
    every system; ``all`` leaves it out (family ``reference``), because it costs a few
    simulations with their backward passes per iteration and task: name it."""
    import classical

    def factory(system: dynamics.ControlSystem, preset: str, seed: int) -> Any:
        return classical.GradientOracle(system, iterations=GRADIENT_ORACLE_ITERATIONS.get(preset, 50))

    return {"gradient-oracle": Method("gradient-oracle", factory, lambda system: True, "reference")}


def lookup(name: str) -> Method | None:
    """The method ``name``: a registered one, or a composed SEDC name such as
    ``sedc-paper+inverse+guidance`` (`sedc.from_name`); None if unknown."""
    reg = registry()
    if name in reg:
        return reg[name]
    import sedc

    return _diffusion_method(name) if sedc.is_name(name) else None


def registry() -> dict[str, Method]:
    """Every known method by CLI name: SEDC and its variants first, then the classical ones,
    then SEDC warm-starting MPC (`comparisons.hybrid`), then ``gradient-oracle``."""
    methods: dict[str, Method] = {}
    methods.update(_sedc_methods())
    methods.update(_classical_methods())
    methods.update(_hybrid_methods())  # sedc-mpc: SEDC's plan warm-starting MPC (comparisons.hybrid)
    methods.update(_reference_methods())  # gradient-oracle: L-BFGS through the simulator
    methods.update(_EXTRA)
    return methods


def register(name: str, factory: Factory, applies: Applies | None = None, family: str = "extra") -> None:
    """Add a method under ``name``: ``factory(system, preset, seed)`` returns an object with
    ``fit(data)`` and ``plan(y0, yf) -> dynamics.Plan``."""
    _EXTRA[name] = Method(name, factory, applies or (lambda system: True), family)


def unregister(name: str) -> None:
    """Remove a method added with `register` (no error if absent)."""
    _EXTRA.pop(name, None)


def resolve(spec: str | list[str], system: dynamics.ControlSystem) -> list[str]:
    """Method names from a comma-separated ``spec`` (or a list); ``all`` means every built-in
    method that applies to ``system`` except the reference family (``gradient-oracle``) and
    methods added with `register`, which are run by name. Unknown names raise ValueError listing the valid ones; a
    named method that does not apply to ``system`` raises ValueError too."""
    reg = registry()
    names = spec.split(",") if isinstance(spec, str) else list(spec)
    names = [n.strip() for n in names if n.strip()]
    if not names:
        raise ValueError(f"no methods given; expected 'all' or names from {', '.join(reg)}")
    out: list[str] = []
    for name in names:
        if name == "all":
            out += [n for n, m in reg.items() if m.family not in ("extra", "reference") and m.applies(system) and n not in out]
            continue
        method = lookup(name)
        if method is None:
            raise ValueError(f"unknown method {name!r}; expected 'all' or one of {', '.join(reg)} "
                             "(or sedc-paper+<addition>+…, see sedc.methods)")
        if not method.applies(system):
            raise ValueError(f"method {name!r} does not apply to system {system.name!r}")
        if name not in out:
            out.append(name)
    return out


def check_budget(budget: dict[str, Any] | None, preset: str = "cpu") -> dict[str, Any] | None:
    """Validate `sedc.SEDCConfig` overrides for the diffusion methods before anything trains:
    every key a field, every value of the field's kind (the config's own checks, e.g.
    ``learning_rate`` positive and finite), ``train_steps`` at least 1 (0 would plan with an
    untrained model), and a ``device`` that exists here (``cuda`` needs
    ``torch.cuda.is_available()``). Raises ValueError naming the field, what it expects and
    what came; returns the budget (None when empty)."""
    if not budget:
        return None
    import sedc

    budget = dict(budget)
    try:
        sedc.make_config(preset, **budget)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"budget: {exc}") from None
    steps = budget.get("train_steps")
    if steps is not None and steps < 1:
        raise ValueError(f"budget: train_steps must be at least 1 (0 plans with an untrained model); got {steps!r}")
    if "device" in budget:
        import torch

        device = budget["device"]
        try:
            dev = torch.device(device)
        except (TypeError, RuntimeError) as exc:
            raise ValueError(f"budget: device must be a torch device such as 'cpu' or 'cuda'; got {device!r} ({exc})") from None
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"budget: device={device!r} asks for a GPU, but torch finds no CUDA device here "
                             "(torch.cuda.is_available() is False); use device=cpu")
        if dev.type not in ("cpu", "cuda"):
            raise ValueError(f"budget: device must be 'cpu' or 'cuda'; got {device!r}")
    return budget


def build(name: str, system: dynamics.ControlSystem, preset: str = "cpu", seed: int = 0,
          budget: dict[str, Any] | None = None) -> Any:
    """The controller for method ``name`` on ``system``. ``budget``: `sedc.SEDCConfig` fields
    that replace the preset's in every diffusion method (`sedc.from_name`); the classical and
    extra methods ignore it."""
    method = lookup(name)
    if method is None:
        raise ValueError(f"unknown method {name!r}; expected one of {', '.join(registry())}")
    if budget and method.family in ("diffusion", "hybrid"):
        return method.factory(system, preset, seed, budget=budget)
    return method.factory(system, preset, seed)
