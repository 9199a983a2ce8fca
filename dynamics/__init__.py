"""Shared dynamics: every system card, the control problem and the metrics.

>>> import dynamics
>>> system = dynamics.make("kuramoto", n=8, gamma=1.0)
>>> data = system.dataset(100, seed=0)          # Trajectories(y (100, 16, 8), u (100, 15, 8))
>>> y0, yf = system.tasks(10, seed=0)
>>> y = system.simulate(y0, data.u[:10])          # (10, 16, 8)

A system of your own subclasses `ControlSystem` and writes its ``rhs`` with the namespace of
`dynamics.ops`; ``dynamics.make("mypackage.mymodule:factory", **params)`` builds it like a
registered one (the command line's ``--system mypackage.mymodule:factory``).
"""

from __future__ import annotations

import importlib
import inspect
import math
from typing import Any, Callable

from . import ops
from .base import ControlSystem, cache_dir
from .burgers import Burgers
from .control import Controller, Plan
from .data import Trajectories
from .jellyfish import Jellyfish
from .kuramoto import Kuramoto
from .linear import LinearSystem, RankDeficient
from .metrics import energy, evaluate, target_loss
from .nonaffine import NonaffineMIMO
from .oscillator import CubicOscillator, LinearOscillator, PolynomialOscillator, QuadraticOscillator
from .pendulum import Pendulum
from .plant import Plant, as_plant
from .swing39 import Swing39

_REGISTRY: dict[str, Callable[..., ControlSystem]] = {
    "pendulum": Pendulum,
    "kuramoto": Kuramoto,
    "burgers": Burgers,
    "swing39": Swing39,
    "rank_deficient": RankDeficient,
    "nonaffine_mimo": NonaffineMIMO,
    "oscillator": LinearOscillator,
    "oscillator_quadratic": QuadraticOscillator,
    "oscillator_cubic": CubicOscillator,
}
#: Systems whose methods see an observation smaller than the solver state (`ControlSystem.observe`):
#: `make` builds them; `names` lists them only when asked, as the classical controllers (CasADi
#: models of the state, PID on the state) do not apply to them.
_OBSERVED: dict[str, Callable[..., ControlSystem]] = {"jellyfish": Jellyfish}


def names(observed: bool = False) -> list[str]:
    """Names of the registered systems whose state is what controllers see, in the order of
    DESIGN's system cards; with ``observed=True`` also those that observe less than their state
    (``jellyfish``), which only the learned methods plan on."""
    return [*_REGISTRY, *(_OBSERVED if observed else ())]


def _factory(name: str) -> Callable[..., ControlSystem]:
    return _REGISTRY[name] if name in _REGISTRY else _OBSERVED[name]


def parameters(name: str) -> dict[str, Any]:
    """Default parameters of system ``name`` (the keywords `make` accepts)."""
    _check_name(name)
    sig = inspect.signature(_factory(name))
    return {k: p.default for k, p in sig.parameters.items()}


def _check_name(name: str) -> None:
    if not isinstance(name, str) or (name not in _REGISTRY and name not in _OBSERVED):
        raise ValueError(f"unknown system {name!r}; expected one of {', '.join(names(observed=True))}, "
                         "or 'package.module:factory' for a system of your own")


def _check_params(params: dict[str, Any], who: str) -> None:
    """Numbers among ``params`` must be finite: a NaN coefficient would only surface later, as
    non-finite data or tasks."""
    for key, value in params.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isfinite(value):
            raise ValueError(f"parameter {key} of {who} must be a finite number; got {value!r}")


def _check_keywords(fn: Callable[..., Any], params: dict[str, Any], who: str) -> None:
    sig = inspect.signature(fn)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()):
        return
    valid = {k: p.default for k, p in sig.parameters.items()
             if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)}
    unknown = sorted(set(params) - set(valid))
    if unknown:
        shown = ", ".join(k if v is inspect.Parameter.empty else f"{k}={v!r}" for k, v in valid.items()) or "none"
        raise ValueError(f"unknown parameter(s) {', '.join(unknown)} for system {who}; valid parameters: {shown}")


def load_factory(spec: str) -> Callable[..., ControlSystem]:
    """The callable named by ``"package.module:factory"`` (a `ControlSystem` subclass or a
    function returning one); ValueError saying what could not be found."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"a system of your own is named 'package.module:factory'; got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"cannot import module {module_name!r} of system {spec!r} ({exc}); is its folder on "
                         "PYTHONPATH (or the current folder, with python -m)?") from None
    factory: Any = module
    for part in attr.split("."):
        if not hasattr(factory, part):
            public = sorted(n for n in dir(module) if not n.startswith("_"))
            raise ValueError(f"module {module_name!r} has no attribute {attr!r} for system {spec!r}; it defines "
                             f"{', '.join(public) or 'nothing public'}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise ValueError(f"{spec!r} must name a ControlSystem subclass or a function that returns one; "
                         f"got {type(factory).__name__}")
    return factory


def make(name: str, **params: Any) -> ControlSystem:
    """Build system ``name`` with card parameters overridden by ``params``.

    ``name`` is a registered name (`names`) or ``"package.module:factory"``: the factory (a
    `ControlSystem` subclass or a function returning one) is imported and called with
    ``params``, and the result checked with `ControlSystem.validate`. Raises ``ValueError``
    listing the valid names or parameters for anything unknown, and for a parameter that is a
    non-finite number.
    """
    if isinstance(name, str) and ":" in name:
        factory = load_factory(name)
        _check_keywords(factory, params, repr(name))
        _check_params(params, repr(name))
        system = factory(**params)
        if not isinstance(system, ControlSystem):
            raise ValueError(f"{name!r} must return a dynamics.ControlSystem; it returned {type(system).__name__}")
        return system.validate()
    _check_name(name)
    valid = parameters(name)
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(unknown)} for system {name!r}; "
            f"valid parameters: {', '.join(f'{k}={v!r}' for k, v in valid.items()) or 'none'}"
        )
    _check_params(params, repr(name))
    return _factory(name)(**params)


__all__ = [
    "Burgers", "ControlSystem", "Controller", "CubicOscillator", "Jellyfish", "Kuramoto", "LinearOscillator",
    "LinearSystem", "NonaffineMIMO", "Pendulum", "Plan", "Plant", "PolynomialOscillator",
    "QuadraticOscillator", "RankDeficient", "Swing39", "Trajectories", "cache_dir", "energy",
    "as_plant", "evaluate", "load_factory", "make", "names", "ops", "parameters", "target_loss",
]
