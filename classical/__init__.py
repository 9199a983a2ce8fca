"""Classical and model-based controllers, all with the face ``Ctrl(system).fit(data).plan(y0, yf)``.

* `MinimumEnergy` — analytic minimum-energy control of a `dynamics.LinearSystem` (Gramian).
* `PID` — per-channel PID on the controlled coordinates, tuned on training tasks.
* `LinearMPC` — QP through a linear(ized) model, cvxpy + OSQP.
* `NonlinearMPC` — CasADi multiple shooting on the true model, IPOPT (open-loop: the oracle).
* `LearnedMPC` — receding-horizon MPC through a residual MLP model fitted to data.
* `BehaviourCloning` — goal-conditioned policy regression with hindsight relabelling.
* `BPPO` — Behavior Proximal Policy Optimization from the offline data alone.
* `DataDrivenMinimumEnergy` — minimum-energy control from data matrices (Baggio et al. 2021);
  a library class, not a command-line method.
* `GradientOracle` — open-loop controls by L-BFGS through the true system's differentiable
  simulator (the reference of a system without a CasADi model, the jellyfish); a library
  class, not a command-line method.

`METHODS`, `applicable` and `from_name` map the command-line names to controllers:

=============  ==================================================================
``pid``         ``PID(system, preset, seed)`` (not for systems whose controls have no
                first-order effect at the origin: ``nonaffine_mimo``)
``min-energy``  ``MinimumEnergy(system)`` (`LinearSystem` only)
``linear-mpc``  ``LinearMPC(system, mode="receding", terminal="hard")`` (every full-state system)
``nmpc``        ``NonlinearMPC(system, mode="receding", preset, seed)`` (systems whose
                CasADi step is an SX expression, i.e. every ODE card; not ``burgers``,
                whose folded 1000-substep MX step makes one IPOPT iteration too costly to
                re-solve at each of its steps)
``oracle``      ``NonlinearMPC(system, mode="open-loop", preset, seed)`` (every full-state system)
``learned-mpc`` ``LearnedMPC(system, preset, seed)`` (every full-state system)
``bc``          ``BehaviourCloning(system, preset, seed)`` (every full-state system)
``bppo``        ``BPPO(system, preset, seed)`` (every full-state system)
=============  ==================================================================

None of them applies to an observed system (``jellyfish``, whose controllers see an observation
smaller than the solver state, `why_not`).

`BehaviourCloning` and `BPPO` are the learned-policy baselines of the seed paper's table; they
live here, beside `LearnedMPC`, because they import only `dynamics` and are not diffusion models.
"""

from __future__ import annotations

from typing import Any

from dynamics import ControlSystem, LinearSystem

from .data_driven import DataDrivenMinimumEnergy
from .gradient_oracle import GradientOracle
from .bc import BehaviourCloning
from .bppo import BPPO
from .learned_mpc import LearnedMPC, ResidualModel
from .linear_mpc import LinearMPC
from .minimum_energy import MinimumEnergy, continuous_gramian, discrete_gramian
from .nonlinear_mpc import NonlinearMPC
from .pid import PID

METHODS: tuple[str, ...] = ("pid", "min-energy", "linear-mpc", "nmpc", "oracle", "learned-mpc", "bc", "bppo")


def _check_method(name: str) -> None:
    if name not in METHODS:
        raise ValueError(f"unknown classical method {name!r}; expected one of {', '.join(METHODS)}")


def _sx_step(system: ControlSystem) -> bool:
    return bool(system.casadi_step().is_a("SXFunction"))


def why_not(name: str, system: ControlSystem) -> str | None:
    """``None`` if method ``name`` applies to ``system``, else a sentence saying why not."""
    _check_method(name)
    if system.observation_dim != system.state_dim:
        return (f"{name} needs the state and a model of it; {system.name} shows its controllers an observation "
                f"of {system.observation_dim} components of a {system.state_dim}-dimensional solver state")
    if name == "min-energy" and not isinstance(system, LinearSystem):
        return f"min-energy needs a LinearSystem; {system.name} is nonlinear"
    if name == "pid":
        try:
            PID(system)
        except ValueError as exc:
            return str(exc)
    if name == "nmpc" and not _sx_step(system):
        return (
            f"nmpc (receding NMPC) is impractical on {system.name}: its CasADi step is a folded MX map "
            "whose IPOPT iterations cost tens of seconds, and receding mode re-solves at every step; use oracle"
        )
    return None


def applicable(name: str, system: ControlSystem) -> bool:
    """Whether method ``name`` (one of `METHODS`) applies to ``system``; ValueError if unknown."""
    return why_not(name, system) is None


def from_name(name: str, system: ControlSystem, preset: str = "cpu", seed: int = 0) -> Any:
    """The controller that method ``name`` denotes, built for ``system``.

    Raises ``ValueError`` for an unknown name or a method that does not apply (see `why_not`).
    """
    reason = why_not(name, system)
    if reason is not None:
        raise ValueError(reason)
    if name == "pid":
        return PID(system, preset=preset, seed=seed)
    if name == "min-energy":
        return MinimumEnergy(system)
    if name == "linear-mpc":
        return LinearMPC(system, mode="receding", terminal="hard")
    if name == "nmpc":
        return NonlinearMPC(system, mode="receding", preset=preset, seed=seed)
    if name == "oracle":
        return NonlinearMPC(system, mode="open-loop", preset=preset, seed=seed)
    if name == "bc":
        return BehaviourCloning(system, preset=preset, seed=seed)
    if name == "bppo":
        return BPPO(system, preset=preset, seed=seed)
    return LearnedMPC(system, preset=preset, seed=seed)


__all__ = [
    "BPPO", "BehaviourCloning", "METHODS", "DataDrivenMinimumEnergy", "GradientOracle", "LearnedMPC", "LinearMPC", "MinimumEnergy", "NonlinearMPC", "PID", "ResidualModel",
    "applicable", "continuous_gramian", "discrete_gramian", "from_name", "why_not",
]
